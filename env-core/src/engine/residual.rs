//! Residual control ([`crate::config::ResidualConfig`]): the batch asks a reference
//! controller for its commands from the plain observations, adds the scaled actions and steps
//! with the sum. The controller is attached from outside the core (`finstab_baselines`'
//! `residual::attach`), since the core knows no controller.

/// A reference controller the batch consults at every step of residual control: the
/// shape of `finstab_baselines`' `Policy`, plus a copy for snapshots.
pub trait Reference: Send + Sync {
    /// Number of envs it serves (the batch's).
    fn num_envs(&self) -> usize;
    /// Forgets env `i`'s state: the batch calls it whenever env `i` starts an episode.
    fn reset_env(&mut self, i: usize);
    /// Commands of every env (row-major `num_envs × 2`, fractions of the mechanical limit in
    /// [-1, 1]) from their plain observations (row-major `num_envs × OBS_DIM`).
    fn act(&mut self, obs: &[f32], commands: &mut [f64]);
    /// A copy with the same state (for [`super::BatchEnv::try_clone`]).
    fn box_clone(&self) -> Box<dyn Reference>;
    /// Length of [`Reference::save_state`]'s state, values (0 for a controller without
    /// state).
    fn state_len(&self) -> usize;
    /// The controller's state (everything of it that `act` reads or changes besides its
    /// inputs), as [`Reference::state_len`] values, for [`super::BatchEnv::snapshot`].
    fn save_state(&self) -> Vec<f64>;
    /// Puts back a state of [`Reference::save_state`] (of this controller or one built the
    /// same way); the batch has checked that `state.len()` is [`Reference::state_len`].
    fn load_state(&mut self, state: &[f64]);
}

/// The residual part of a batch: its reference (once attached) and its command buffer.
pub(crate) struct Residual {
    /// Action scale of each env's config.
    pub scale: Vec<f64>,
    pub reference: Option<Box<dyn Reference>>,
    pub commands: Vec<f64>,
}

impl Clone for Residual {
    fn clone(&self) -> Self {
        Residual {
            scale: self.scale.clone(),
            reference: self.reference.as_ref().map(|r| r.box_clone()),
            commands: self.commands.clone(),
        }
    }
}

impl Residual {
    /// The commands for `actions`: the reference's from `obs` plus the scaled actions,
    /// saturated at the mechanical limit ±1 (in `self.commands`), so that the env's `clipped`
    /// flag keeps meaning the shield's projections. The reference must be attached.
    pub fn commands(&mut self, obs: &[f32], actions: &[f64]) -> &[f64] {
        if let Some(r) = self.reference.as_mut() {
            r.act(obs, &mut self.commands);
        }
        for (k, (c, a)) in self.commands.iter_mut().zip(actions).enumerate() {
            *c = (*c + self.scale[k / crate::env::ACT_DIM] * a).clamp(-1.0, 1.0);
        }
        &self.commands
    }
}
