//! The built-in controllers by name: one parser for the kinds (`rbf`, `pid`, `passive`,
//! `bound`), the RBF modes, and the command-line names that combine them (`rbf-coop`,
//! `rbf-avoid`, `rbf`, `pid`, `passive`: the feedback controllers of [`POLICY_NAMES`]; and
//! [`BOUND_NAME`], the clairvoyant bound, which is not a feedback policy: it plays the
//! solved commands of a seeded episode), and [`AnyPolicy`], a built controller of any kind.

use finstab_core::Config;

use crate::bound::{Bound, BoundError, BoundOptions};
use crate::gains::{GainRequest, Gains, GainsError};
use crate::mpc::{Mpc, MpcOptions};
use crate::observer::{MpcObserver, ObserverOptions};
use crate::pid::{Pid, PidGains};
use crate::rbf::{RbfSmc, RbfSmcGains};
use crate::{Cancel, Mode, Passive, Policy};

/// A kind of controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// The adaptive RBF sliding-mode controller ([`RbfSmc`]).
    Rbf,
    /// The PID ([`Pid`]).
    Pid,
    /// Fins held at zero ([`Passive`]).
    Passive,
    /// The clairvoyant bound ([`Bound`]).
    Bound,
    /// The receding-horizon controller with wave preview ([`Mpc`]).
    Mpc,
    /// The receding-horizon controller with an observer, without preview
    /// ([`MpcObserver`]).
    Observer,
}

impl Kind {
    /// Every kind.
    pub const ALL: [Kind; 6] = [
        Kind::Rbf,
        Kind::Pid,
        Kind::Passive,
        Kind::Bound,
        Kind::Mpc,
        Kind::Observer,
    ];

    /// `"rbf"`, `"pid"`, `"passive"`, `"bound"`, `"mpc"` or `"mpc-observer"`.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Rbf => "rbf",
            Kind::Pid => "pid",
            Kind::Passive => "passive",
            Kind::Bound => "bound",
            Kind::Mpc => "mpc",
            Kind::Observer => OBSERVER_NAME,
        }
    }

    /// Parses a kind's name.
    pub fn parse(s: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.name() == s)
    }

    /// The kind's gains as declared ([`Gains::settings_json`]: one object per key, in
    /// order); empty for passive fins, which have none.
    pub fn gain_settings_json(self) -> serde_json::Value {
        match self {
            Kind::Rbf => RbfSmcGains::settings_json(),
            Kind::Pid => PidGains::settings_json(),
            Kind::Passive => serde_json::Value::Array(Vec::new()),
            Kind::Bound => BoundOptions::settings_json(),
            Kind::Mpc => MpcOptions::settings_json(),
            Kind::Observer => ObserverOptions::settings_json(),
        }
    }
}

/// The command-line names of the built-in policies, with the kind and mode each means.
pub const POLICY_NAMES: [(&str, Kind, Mode); 5] = [
    ("rbf-coop", Kind::Rbf, Mode::Cooperative),
    ("rbf-avoid", Kind::Rbf, Mode::Avoid),
    ("rbf", Kind::Rbf, Mode::Rbf),
    ("pid", Kind::Pid, Mode::Avoid),
    ("passive", Kind::Passive, Mode::Rbf),
];

/// The command-line name of the clairvoyant bound ([`Kind::Bound`]).
pub const BOUND_NAME: &str = "bound";

/// The command-line name of the receding-horizon controller with preview ([`Kind::Mpc`]).
pub const MPC_NAME: &str = "mpc";

/// The command-line name of the receding-horizon controller with an observer
/// ([`Kind::Observer`]).
pub const OBSERVER_NAME: &str = "mpc-observer";

/// The kind and mode of a command-line policy name (see [`POLICY_NAMES`]).
pub fn parse_policy_name(name: &str) -> Option<(Kind, Mode)> {
    POLICY_NAMES
        .iter()
        .find(|(n, _, _)| *n == name)
        .map(|&(_, k, m)| (k, m))
}

/// A built controller of any kind.
#[derive(Clone, Debug)]
pub enum AnyPolicy {
    /// RBF-SMC.
    Rbf(RbfSmc),
    /// PID.
    Pid(Pid),
    /// Passive.
    Passive(Passive),
    /// The clairvoyant bound (its options are its "gains").
    Bound(Bound),
    /// The receding-horizon controller with preview (its options are its "gains").
    Mpc(Mpc),
    /// The receding-horizon controller with an observer (its options are its "gains").
    Observer(MpcObserver),
}

impl AnyPolicy {
    /// A controller of `kind` over one env per config (the preset of `configs[0]` decides
    /// the default gains); `mode` is the RBF's (the others ignore it).
    pub fn new(
        kind: Kind,
        configs: &[Config],
        mode: Mode,
        gains: &GainRequest,
    ) -> Result<AnyPolicy, GainsError> {
        let preset = configs.first().map_or("realistic", |c| c.preset.as_str());
        Ok(match kind {
            Kind::Rbf => AnyPolicy::Rbf(RbfSmc::new(
                configs,
                mode,
                RbfSmcGains::resolve(gains, preset)?,
            )),
            Kind::Pid => AnyPolicy::Pid(Pid::new(configs, PidGains::resolve(gains, preset)?)),
            Kind::Passive => AnyPolicy::Passive(Passive::new(configs.len())),
            Kind::Bound => {
                let opts = BoundOptions::resolve(gains, preset)?;
                AnyPolicy::Bound(Bound::new(configs, opts)?)
            }
            Kind::Mpc => AnyPolicy::Mpc(Mpc::new(configs, MpcOptions::resolve(gains, preset)?)?),
            Kind::Observer => AnyPolicy::Observer(MpcObserver::new(
                configs,
                ObserverOptions::resolve(gains, preset)?,
            )?),
        })
    }

    /// The kind.
    pub fn kind(&self) -> Kind {
        match self {
            AnyPolicy::Rbf(_) => Kind::Rbf,
            AnyPolicy::Pid(_) => Kind::Pid,
            AnyPolicy::Passive(_) => Kind::Passive,
            AnyPolicy::Bound(_) => Kind::Bound,
            AnyPolicy::Mpc(_) => Kind::Mpc,
            AnyPolicy::Observer(_) => Kind::Observer,
        }
    }

    /// The gains as (key, value) pairs (none for passive; the solver's options for the
    /// bound).
    pub fn gains(&self) -> Vec<(String, f64)> {
        match self {
            AnyPolicy::Rbf(p) => p.gains().table(),
            AnyPolicy::Pid(p) => p.gains().table(),
            AnyPolicy::Passive(_) => Vec::new(),
            AnyPolicy::Bound(b) => b.options().table(),
            AnyPolicy::Mpc(m) => m.options().table(),
            AnyPolicy::Observer(m) => m.options().table(),
        }
    }

    /// The controller as a [`Policy`].
    pub fn policy(&mut self) -> &mut dyn Policy {
        match self {
            AnyPolicy::Rbf(p) => p,
            AnyPolicy::Pid(p) => p,
            AnyPolicy::Passive(p) => p,
            AnyPolicy::Bound(p) => p,
            AnyPolicy::Mpc(p) => p,
            AnyPolicy::Observer(p) => p,
        }
    }

    /// Whether the policy plays seeded episodes (the bound, the MPC, the MPC with an
    /// observer), which [`AnyPolicy::prepare`] must prepare first.
    pub fn is_seeded(&self) -> bool {
        matches!(
            self,
            AnyPolicy::Bound(_) | AnyPolicy::Mpc(_) | AnyPolicy::Observer(_)
        )
    }

    /// The bound and the MPC: records (and, the bound, solves) the first episode of every
    /// env (env i seeded `seed + i`); the MPC with an observer: reads their sea statistics
    /// (not their waves); the feedback controllers: nothing.
    pub fn prepare(&mut self, seed: u64) -> Result<(), BoundError> {
        self.prepare_cancellable(seed, &Cancel::never())
    }

    /// [`AnyPolicy::prepare`] that stops with [`finstab_core::EnvError::Interrupted`] once
    /// `cancel` is cancelled, keeping what was prepared before.
    pub fn prepare_cancellable(&mut self, seed: u64, cancel: &Cancel) -> Result<(), BoundError> {
        match self {
            AnyPolicy::Bound(b) => b.prepare_cancellable(seed, cancel),
            AnyPolicy::Mpc(m) => m.prepare_cancellable(seed, cancel),
            AnyPolicy::Observer(m) => m.prepare_cancellable(seed, cancel),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse() {
        for k in Kind::ALL {
            assert_eq!(Kind::parse(k.name()), Some(k));
        }
        assert_eq!(
            parse_policy_name("rbf-coop"),
            Some((Kind::Rbf, Mode::Cooperative))
        );
        assert_eq!(parse_policy_name("nope"), None);
        let p = AnyPolicy::new(
            Kind::Pid,
            &[Config::default()],
            Mode::Avoid,
            &GainRequest::Preset,
        )
        .unwrap();
        assert_eq!(p.kind(), Kind::Pid);
        assert_eq!(p.gains().len(), 5);
    }
}
