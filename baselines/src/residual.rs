//! Residual control's reference controllers ([`finstab_core::config::ResidualConfig`]):
//! [`attach`] gives a batch whose config asks for residual control the controller it names,
//! so that each step's command is the reference's plus the scaled action.

use finstab_core::config::{Config, ResidualPolicy};
use finstab_core::engine::residual::Reference;
use finstab_core::{BatchEnv, EnvError};

use crate::rbf::{RbfSmc, RbfSmcGains, RbfState};
use crate::{GainRequest, Gains, Mode, Policy};

/// A [`Policy`] as the batch's [`Reference`].
#[derive(Clone)]
struct AsReference<P>(P);

impl<P: Policy + FlatState + Clone + Sync + 'static> Reference for AsReference<P> {
    fn num_envs(&self) -> usize {
        self.0.num_envs()
    }

    fn reset_env(&mut self, i: usize) {
        self.0.reset_env(i)
    }

    fn act(&mut self, obs: &[f32], commands: &mut [f64]) {
        self.0.act(obs, commands)
    }

    fn box_clone(&self) -> Box<dyn Reference> {
        Box::new(self.clone())
    }

    fn state_len(&self) -> usize {
        self.0.state_len()
    }

    fn save_state(&self) -> Vec<f64> {
        self.0.save_state()
    }

    fn load_state(&mut self, state: &[f64]) {
        self.0.load_state(state)
    }
}

/// The state of a policy serving as a [`Reference`], as plain values (for the batch's
/// snapshots).
trait FlatState {
    /// Number of values.
    fn state_len(&self) -> usize;
    /// The state.
    fn save_state(&self) -> Vec<f64>;
    /// Puts back a state of [`FlatState::save_state`] (`state_len` values).
    fn load_state(&mut self, state: &[f64]);
}

impl FlatState for RbfSmc {
    fn state_len(&self) -> usize {
        self.num_envs() * RbfState::VALUES
    }

    fn save_state(&self) -> Vec<f64> {
        (0..self.num_envs())
            .flat_map(|i| self.state(i).to_values())
            .collect()
    }

    fn load_state(&mut self, state: &[f64]) {
        for (i, v) in state.chunks_exact(RbfState::VALUES).enumerate() {
            self.set_state(i, RbfState::from_values(v));
        }
    }
}

/// The reference controller `residual.policy` names for envs of `configs` (one per env),
/// `None` for `none`.
pub fn reference(configs: &[Config]) -> Result<Option<Box<dyn Reference>>, EnvError> {
    let Some(first) = configs.first() else {
        return Ok(None);
    };
    match first.residual.policy {
        ResidualPolicy::None => Ok(None),
        ResidualPolicy::RbfCoop => {
            let gains = RbfSmcGains::resolve(&GainRequest::Preset, &first.preset).map_err(|e| {
                EnvError::InvalidArgument {
                    argument: "residual.policy",
                    message: format!("the rbf-coop gains of preset {:?}: {e}", first.preset),
                }
            })?;
            Ok(Some(Box::new(AsReference(RbfSmc::new(
                configs,
                Mode::Cooperative,
                gains,
            )))))
        }
    }
}

/// Attaches to `env` the reference controller its config's `residual.policy` names (nothing
/// without residual control). Returns whether one was attached.
pub fn attach(env: &mut BatchEnv) -> Result<bool, EnvError> {
    if env.residual_policy().is_none() {
        return Ok(false);
    }
    let configs: Vec<Config> = (0..env.num_envs()).map(|i| env.config(i).clone()).collect();
    match reference(&configs)? {
        Some(r) => {
            env.set_reference(r)?;
            Ok(true)
        }
        None => Ok(false),
    }
}
