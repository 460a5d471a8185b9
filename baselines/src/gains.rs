//! Gain sets of the controllers: by name, the preset's default, or a preset's default with
//! some gains overridden, each checked against its valid range. The Python bindings and the
//! command line go through here, so that the names, keys and ranges exist once.
//!
//! | controller | sets | keys |
//! |---|---|---|
//! | RBF-SMC | `paper` (the paper's published gains), `tuned` (tuned on the `realistic` presets) | `c` > 0, `eta` ≥ 0, `delta` > 0, `gamma` > 0 (∞: no adaptation), `width` > 0, `latency_compensation` 0 or 1 |
//! | PID | `paper` (tuned on the `paper` preset: the paper prints no PID gains), `realistic` (tuned on the `realistic` presets), `tuned` (the one for the preset) | `kp`, `ki`, `kd`, `i_limit`, finite; `latency_compensation` 0 or 1 |
//!
//! `latency_compensation` (default 1 in every set) carries measurements that the sensors'
//! latency made late to the present ([`crate::latency`]); it acts only with latency.
//!
//! Without a name, each controller takes the set for its config's preset: the paper's
//! gains (RBF) or those tuned on it (PID) for `paper`, the `realistic` ones otherwise.

use thiserror::Error;

use crate::pid::PidGains;
use crate::rbf::RbfSmcGains;

/// A gain set was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GainsError {
    /// A name that is not a gain set of the controller.
    #[error("gains: unknown gain set {name:?} (expected {})", expected.join(", "))]
    UnknownSet {
        /// The name asked for.
        name: String,
        /// The names that exist.
        expected: &'static [&'static str],
    },
    /// An override of a gain the controller does not have.
    #[error("gains: unknown key {key:?} (expected {})", expected.join(", "))]
    UnknownKey {
        /// The key.
        key: String,
        /// The controller's keys.
        expected: &'static [&'static str],
    },
    /// A gain outside its valid range.
    #[error("gains.{key}: {value} is out of range (valid: {valid})")]
    OutOfRange {
        /// The gain's key.
        key: &'static str,
        /// Its value.
        value: f64,
        /// The valid range.
        valid: &'static str,
    },
}

/// What gains a controller should use.
#[derive(Clone, Debug, PartialEq, Default)]
pub enum GainRequest {
    /// The default set for the config's preset.
    #[default]
    Preset,
    /// A set by name.
    Named(String),
    /// The preset's default set with these gains replaced (key, value; +∞ where a key allows
    /// it, e.g. `gamma`).
    Overrides(Vec<(String, f64)>),
}

/// A controller's gains, as named sets and keyed values with valid ranges.
pub trait Gains: Copy + Sized {
    /// The names of the sets.
    const SETS: &'static [&'static str];
    /// The keys, in order.
    const KEYS: &'static [&'static str];

    /// The default set for a preset.
    fn for_preset(preset: &str) -> Self;
    /// A set by name (the preset decides `tuned` where a controller has one per preset).
    fn named(name: &str, preset: &str) -> Option<Self>;
    /// The value of a key (one of [`Gains::KEYS`]).
    fn get(&self, key: &str) -> Option<f64>;
    /// Sets a key; false if the controller has no such key.
    fn set(&mut self, key: &str, value: f64) -> bool;
    /// Checks every gain against its valid range.
    fn validate(&self) -> Result<(), GainsError>;
    /// Checks a value before [`Gains::set`] stores it, for keys whose type cannot hold a
    /// bad value for [`Gains::validate`] to find (a flag given as 0 or 1). Default: every
    /// value passes.
    fn check_value(_key: &str, _value: f64) -> Result<(), GainsError> {
        Ok(())
    }

    /// The gains a request asks for, validated.
    fn resolve(request: &GainRequest, preset: &str) -> Result<Self, GainsError> {
        let g = match request {
            GainRequest::Preset => Self::for_preset(preset),
            GainRequest::Named(name) => {
                Self::named(name, preset).ok_or_else(|| GainsError::UnknownSet {
                    name: name.clone(),
                    expected: Self::SETS,
                })?
            }
            GainRequest::Overrides(over) => {
                let mut g = Self::for_preset(preset);
                for (k, v) in over {
                    Self::check_value(k, *v)?;
                    if !g.set(k, *v) {
                        return Err(GainsError::UnknownKey {
                            key: k.clone(),
                            expected: Self::KEYS,
                        });
                    }
                }
                g
            }
        };
        g.validate().map_err(|e| as_given(e, request))?;
        Ok(g)
    }

    /// The gains as (key, value) pairs, in the order of [`Gains::KEYS`].
    fn table(&self) -> Vec<(&'static str, f64)> {
        Self::KEYS
            .iter()
            .map(|&k| (k, self.get(k).unwrap_or(f64::NAN)))
            .collect()
    }
}

/// `e` with the value as the request gave it when it is about an overridden key: a count
/// ([`count`]) stores a value it cannot hold (2.5, −1, 10¹²) as a sentinel that the range
/// check refuses, and the error must name what was given, not the sentinel.
fn as_given(e: GainsError, request: &GainRequest) -> GainsError {
    match (e, request) {
        (GainsError::OutOfRange { key, value, valid }, GainRequest::Overrides(over)) => {
            let given = over.iter().rev().find(|(k, _)| k == key).map(|(_, v)| *v);
            GainsError::OutOfRange {
                key,
                value: given.unwrap_or(value),
                valid,
            }
        }
        (e, _) => e,
    }
}

/// A count option read from a float: the integer if `value` is one in 0–10⁹, else a value
/// (`usize::MAX`) that every range check refuses.
pub(crate) fn count(value: f64) -> usize {
    if value.fract() == 0.0 && (0.0..=1e9).contains(&value) {
        value as usize
    } else {
        usize::MAX
    }
}

pub(crate) fn check(
    key: &'static str,
    value: f64,
    ok: bool,
    valid: &'static str,
) -> Result<(), GainsError> {
    if ok {
        Ok(())
    } else {
        Err(GainsError::OutOfRange { key, value, valid })
    }
}

/// A flag given as a gain's value: 0 or 1 (`valid` says what each means).
pub(crate) fn check_flag(
    key: &'static str,
    value: f64,
    valid: &'static str,
) -> Result<(), GainsError> {
    check(key, value, value == 0.0 || value == 1.0, valid)
}

/// The feedback controllers' [`Gains::check_value`]: their flag `latency_compensation`.
fn check_latency_flag(key: &str, value: f64) -> Result<(), GainsError> {
    match key {
        "latency_compensation" => check_flag(
            "latency_compensation",
            value,
            "0 (read late measurements as they are) or 1 (carry them to the present)",
        ),
        _ => Ok(()),
    }
}

impl Gains for RbfSmcGains {
    const SETS: &'static [&'static str] = &["paper", "tuned"];
    const KEYS: &'static [&'static str] = &[
        "c",
        "eta",
        "delta",
        "gamma",
        "width",
        "latency_compensation",
    ];

    fn for_preset(preset: &str) -> Self {
        RbfSmcGains::for_preset(preset)
    }
    fn named(name: &str, _preset: &str) -> Option<Self> {
        match name {
            "paper" => Some(RbfSmcGains::PAPER),
            "tuned" => Some(RbfSmcGains::TUNED),
            _ => None,
        }
    }
    fn get(&self, key: &str) -> Option<f64> {
        Some(match key {
            "c" => self.c,
            "eta" => self.eta,
            "delta" => self.delta,
            "gamma" => self.gamma,
            "width" => self.width,
            "latency_compensation" => f64::from(u8::from(self.latency_compensation)),
            _ => return None,
        })
    }
    fn set(&mut self, key: &str, value: f64) -> bool {
        let slot = match key {
            "c" => &mut self.c,
            "eta" => &mut self.eta,
            "delta" => &mut self.delta,
            "gamma" => &mut self.gamma,
            "width" => &mut self.width,
            "latency_compensation" => {
                self.latency_compensation = value != 0.0;
                return true;
            }
            _ => return false,
        };
        *slot = value;
        true
    }
    fn check_value(key: &str, value: f64) -> Result<(), GainsError> {
        check_latency_flag(key, value)
    }
    fn validate(&self) -> Result<(), GainsError> {
        let fin = f64::is_finite;
        check(
            "c",
            self.c,
            fin(self.c) && self.c > 0.0,
            "finite, > 0 (1/s)",
        )?;
        check(
            "eta",
            self.eta,
            fin(self.eta) && self.eta >= 0.0,
            "finite, >= 0 (rad/s²)",
        )?;
        check(
            "delta",
            self.delta,
            fin(self.delta) && self.delta > 0.0,
            "finite, > 0 (rad/s)",
        )?;
        check(
            "gamma",
            self.gamma,
            self.gamma > 0.0,
            "> 0, or inf for no adaptation",
        )?;
        check(
            "width",
            self.width,
            fin(self.width) && self.width > 0.0,
            "finite, > 0",
        )
    }
}

impl Gains for PidGains {
    const SETS: &'static [&'static str] = &["paper", "realistic", "tuned"];
    const KEYS: &'static [&'static str] = &["kp", "ki", "kd", "i_limit", "latency_compensation"];

    fn for_preset(preset: &str) -> Self {
        PidGains::for_preset(preset)
    }
    fn named(name: &str, preset: &str) -> Option<Self> {
        match name {
            "paper" => Some(PidGains::TUNED_PAPER),
            "realistic" => Some(PidGains::TUNED_REALISTIC),
            "tuned" => Some(PidGains::for_preset(preset)),
            _ => None,
        }
    }
    fn get(&self, key: &str) -> Option<f64> {
        Some(match key {
            "kp" => self.kp,
            "ki" => self.ki,
            "kd" => self.kd,
            "i_limit" => self.i_limit,
            "latency_compensation" => f64::from(u8::from(self.latency_compensation)),
            _ => return None,
        })
    }
    fn set(&mut self, key: &str, value: f64) -> bool {
        let slot = match key {
            "kp" => &mut self.kp,
            "ki" => &mut self.ki,
            "kd" => &mut self.kd,
            "i_limit" => &mut self.i_limit,
            "latency_compensation" => {
                self.latency_compensation = value != 0.0;
                return true;
            }
            _ => return false,
        };
        *slot = value;
        true
    }
    fn check_value(key: &str, value: f64) -> Result<(), GainsError> {
        check_latency_flag(key, value)
    }
    fn validate(&self) -> Result<(), GainsError> {
        check("kp", self.kp, self.kp.is_finite(), "finite")?;
        check("ki", self.ki, self.ki.is_finite(), "finite")?;
        check("kd", self.kd, self.kd.is_finite(), "finite")?;
        check(
            "i_limit",
            self.i_limit,
            self.i_limit.is_finite() && self.i_limit >= 0.0,
            "finite, >= 0 (rad·s)",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_resolve_to_validated_gains() {
        let p = RbfSmcGains::resolve(&GainRequest::Preset, "paper");
        assert_eq!(p, Ok(RbfSmcGains::PAPER));
        let t = RbfSmcGains::resolve(&GainRequest::Named("tuned".into()), "paper");
        assert_eq!(t, Ok(RbfSmcGains::TUNED));
        let o = RbfSmcGains::resolve(
            &GainRequest::Overrides(vec![("c".into(), 3.0), ("gamma".into(), f64::INFINITY)]),
            "realistic",
        )
        .unwrap();
        assert_eq!(
            (o.c, o.gamma, o.eta),
            (3.0, f64::INFINITY, RbfSmcGains::TUNED.eta)
        );
        let bad = RbfSmcGains::resolve(&GainRequest::Overrides(vec![("c".into(), -1.0)]), "x");
        assert!(matches!(bad, Err(GainsError::OutOfRange { key: "c", .. })));
        let nan = PidGains::resolve(&GainRequest::Overrides(vec![("kd".into(), f64::NAN)]), "x");
        assert!(matches!(nan, Err(GainsError::OutOfRange { key: "kd", .. })));
        // A count that is not one is named as given, not as the sentinel it is stored as.
        for (v, shown) in [
            (2.5, "2.5"),
            (-1.0, "-1"),
            (1e26, "100000000000000000000000000"),
        ] {
            let over = GainRequest::Overrides(vec![("replan_steps".into(), v)]);
            let e = crate::mpc::MpcOptions::resolve(&over, "x").unwrap_err();
            let want =
                format!("gains.replan_steps: {shown} is out of range (valid: an integer in 1–100)");
            assert_eq!(e.to_string(), want);
        }
        let key = PidGains::resolve(&GainRequest::Overrides(vec![("c".into(), 1.0)]), "x");
        assert!(matches!(key, Err(GainsError::UnknownKey { .. })));
        let set = PidGains::resolve(&GainRequest::Named("nope".into()), "x");
        assert!(set
            .unwrap_err()
            .to_string()
            .contains("paper, realistic, tuned"));
        assert_eq!(
            PidGains::resolve(&GainRequest::Named("tuned".into()), "paper"),
            Ok(PidGains::TUNED_PAPER)
        );
    }

    #[test]
    fn tables_list_every_key() {
        let t = RbfSmcGains::PAPER.table();
        assert_eq!(t.len(), 6);
        assert_eq!(t[5], ("latency_compensation", 1.0));
        assert_eq!(t[0], ("c", 15.0));
        assert_eq!(PidGains::TUNED_REALISTIC.table()[2], ("kd", 16.0));
    }
}
