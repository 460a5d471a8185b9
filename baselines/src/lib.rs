//! # finstab-baselines
//!
//! Reference controllers for finstab, as batch policies that map observations to actions
//! (so the same code runs in Rust closed loops and behind Python's SB3-style `predict`):
//!
//! - [`rbf::RbfSmc`]: the source paper's adaptive RBF sliding-mode controller, (6)–(12) and
//!   (20)–(26), with its obstacle modes `rbf` (mode 1), `avoid` (mode 2, (18)) and
//!   `cooperative` (mode 3, (27));
//! - [`pid::Pid`]: a PID on the roll angle (the paper's comparison);
//! - [`Passive`]: fins held at zero;
//! - [`residual`]: the reference controllers of residual control, attached to a batch;
//! - [`latency`]: how the feedback controllers carry late measurements to the present;
//!
//! and a closed-loop [`runner`] that steps a [`finstab_core::BatchEnv`] under a policy without
//! Python in the loop (evaluation, sweeps, trajectories for the paper's figures). Gain sets,
//! their keys and valid ranges: [`gains`]; the controllers by name: [`catalog`]. The long
//! calls (closed loops, the bound's solves, the MPC) can be cancelled from another thread:
//! [`cancel`].
//!
//! # Threads and `fork`
//! The bound and the MPC solve on their own rayon pools, never on rayon's global pool (whose
//! threads do not survive `fork()` and which cannot be rebuilt): `num_threads` 0 builds a pool
//! of rayon's default size (`RAYON_NUM_THREADS`, else one thread per core). A pool built by
//! another process (the parent of a forked child) is rebuilt before use
//! ([`finstab_core::engine::threads::ProcessPool`]), so every call works after `fork()`.
#![warn(missing_docs)]

pub mod bound;
pub mod cancel;
pub mod catalog;
pub mod gains;
pub mod latency;
pub mod mpc;
pub mod nominal;
pub mod observer;
pub mod pid;
pub mod rbf;
pub mod residual;
pub mod runner;

pub use cancel::Cancel;
pub use catalog::{AnyPolicy, Kind};
pub use gains::{GainRequest, Gains, GainsError};

use finstab_core::obs;
use finstab_core::OBS_DIM;

/// A stateful batch policy over `num_envs` envs.
pub trait Policy: Send {
    /// Number of envs the policy serves.
    fn num_envs(&self) -> usize;
    /// Forgets env `i`'s controller state (adaptive weights, integrators): call it at the
    /// start of every episode, before the first action.
    fn reset_env(&mut self, i: usize);
    /// Actions of every env from their observations: `obs` is row-major `num_envs × 11`,
    /// `actions` row-major `num_envs × 2` (each in [-1, 1]).
    fn act(&mut self, obs: &[f32], actions: &mut [f64]);
    /// [`Policy::act`] inside a computation that may be cancelled: a policy whose `act` is
    /// long (the MPC plans every env) checks `cancel` while it works and, once it is
    /// cancelled, may leave actions unwritten and env states half-advanced (the caller drops
    /// them and resets the envs). Default: `act`.
    fn act_cancellable(&mut self, obs: &[f32], actions: &mut [f64], cancel: &Cancel) {
        let _ = cancel;
        self.act(obs, actions);
    }
}

/// Fins held at zero.
#[derive(Clone, Debug)]
pub struct Passive {
    n: usize,
}

impl Passive {
    /// A passive policy for `num_envs` envs.
    pub fn new(num_envs: usize) -> Self {
        Passive { n: num_envs }
    }
}

impl Policy for Passive {
    fn num_envs(&self) -> usize {
        self.n
    }
    fn reset_env(&mut self, _i: usize) {}
    fn act(&mut self, _obs: &[f32], actions: &mut [f64]) {
        actions.fill(0.0);
    }
}

/// How a controller treats the obstacle-constrained fin pair (the paper's modes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Mode 1: both pairs get the controller's command; obstacles are ignored (in `project`
    /// mode the env's shield still projects the command).
    Rbf,
    /// Mode 2, (18): each pair's command is held within its allowed interval; the lost moment
    /// is not made up.
    Avoid,
    /// Mode 3, (27): as `Avoid`, and the other pair takes up the lost moment within its own
    /// allowed interval, so that the sum of the pair angles (the total fin moment) is kept.
    Cooperative,
}

impl Mode {
    /// Every mode.
    pub const ALL: [Mode; 3] = [Mode::Rbf, Mode::Avoid, Mode::Cooperative];

    /// Parses a mode's [`Mode::name`] (or `"coop"` for cooperative).
    pub fn parse(s: &str) -> Option<Mode> {
        match s {
            "coop" => Some(Mode::Cooperative),
            s => Mode::ALL.into_iter().find(|m| m.name() == s),
        }
    }

    /// The name [`Mode::parse`] reads: `"rbf"`, `"avoid"` or `"cooperative"`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Rbf => "rbf",
            Mode::Avoid => "avoid",
            Mode::Cooperative => "cooperative",
        }
    }
}

/// `x` clamped to `[lo, hi]`; an inverted interval (lo > hi, which no env observation has
/// but a sample of the observation space may) is read as its midpoint, as the env collapses
/// an empty observed interval.
fn clamp_to(x: f64, lo: f64, hi: f64) -> f64 {
    if lo <= hi {
        x.clamp(lo, hi)
    } else {
        0.5 * (lo + hi)
    }
}

/// Pair angles (rad) for a desired common pair angle `u` (rad) under a mode, given one
/// observation row. The mechanical limit is `max` (rad). A NaN `u` is read as 0; the result
/// is finite for every finite observation (and [`write_action`] keeps the action in
/// [-1, 1]).
pub fn distribute(mode: Mode, u: f64, o: &[f32], max: f64) -> [f64; 2] {
    let u = if u.is_nan() { 0.0 } else { u.clamp(-max, max) };
    let iv = [
        (f64::from(o[obs::FRONT_LO]), f64::from(o[obs::FRONT_HI])),
        (f64::from(o[obs::REAR_LO]), f64::from(o[obs::REAR_HI])),
    ];
    match mode {
        Mode::Rbf => [u, u],
        Mode::Avoid => [clamp_to(u, iv[0].0, iv[0].1), clamp_to(u, iv[1].0, iv[1].1)],
        Mode::Cooperative => {
            // Keep δ_front + δ_rear = 2u as far as both intervals allow.
            let f = clamp_to(u, iv[0].0, iv[0].1);
            let r = clamp_to(2.0 * u - f, iv[1].0, iv[1].1);
            let f = clamp_to(2.0 * u - r, iv[0].0, iv[0].1);
            [f, r]
        }
    }
}

/// Writes pair angles (rad) as an action row: fractions of `max`, rounded to float32 (the
/// precision of the action space, so that Rust and Python closed loops agree bit for bit);
/// always finite and within [-1, 1].
pub fn write_action(pair: [f64; 2], max: f64, out: &mut [f64]) {
    for p in 0..2 {
        let a = pair[p] / max;
        let a = if a.is_nan() { 0.0 } else { a.clamp(-1.0, 1.0) };
        out[p] = f64::from(a as f32);
    }
}

/// The observation row of env `i`.
pub fn row(obs: &[f32], i: usize) -> &[f32] {
    &obs[i * OBS_DIM..(i + 1) * OBS_DIM]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs_with(front: (f32, f32), rear: (f32, f32)) -> [f32; OBS_DIM] {
        let mut o = [0.0f32; OBS_DIM];
        o[obs::FRONT_LO] = front.0;
        o[obs::FRONT_HI] = front.1;
        o[obs::REAR_LO] = rear.0;
        o[obs::REAR_HI] = rear.1;
        o
    }

    #[test]
    fn mode_names_round_trip() {
        for m in [Mode::Rbf, Mode::Avoid, Mode::Cooperative] {
            assert_eq!(Mode::parse(m.name()), Some(m));
        }
    }

    #[test]
    fn modes_distribute_the_command() {
        let m = 0.35;
        let o = obs_with((-0.35, 0.05), (-0.35, 0.35));
        assert_eq!(distribute(Mode::Rbf, 0.2, &o, m), [0.2, 0.2]);
        let a = distribute(Mode::Avoid, 0.2, &o, m);
        assert!((a[0] - 0.05).abs() < 1e-7 && a[1] == 0.2);
        let c = distribute(Mode::Cooperative, 0.2, &o, m);
        assert!((c[0] - 0.05).abs() < 1e-7 && (c[1] - 0.35).abs() < 1e-7);
        // The rear pair cannot take up more than its limit.
        let c = distribute(Mode::Cooperative, 0.3, &o, m);
        assert!((c[1] - 0.35).abs() < 1e-7);
        // Constraint on the rear pair: the front takes up the loss.
        let o = obs_with((-0.35, 0.35), (-0.1, 0.35));
        let c = distribute(Mode::Cooperative, -0.2, &o, m);
        assert!((c[1] + 0.1).abs() < 1e-7 && (c[0] + 0.3).abs() < 1e-7);
        // Mechanical limit.
        assert_eq!(distribute(Mode::Rbf, 9.0, &o, m), [m, m]);
    }

    #[test]
    fn every_observation_gives_finite_actions_in_range() {
        // Inverted and out-of-range intervals (possible in samples of the observation space).
        let m = 0.35;
        let o = obs_with((0.3, -0.3), (0.5, 0.4));
        for mode in [Mode::Rbf, Mode::Avoid, Mode::Cooperative] {
            for u in [0.0, 0.2, -9.0, f64::INFINITY, f64::NAN] {
                let p = distribute(mode, u, &o, m);
                assert!(p.iter().all(|x| x.is_finite()), "{mode:?} {u}: {p:?}");
                let mut a = [0.0; 2];
                write_action(p, m, &mut a);
                assert!(a.iter().all(|x| x.is_finite() && x.abs() <= 1.0));
            }
        }
        assert_eq!(distribute(Mode::Avoid, 0.2, &o, m)[0], 0.0);
    }

    #[test]
    fn actions_are_float32_fractions() {
        let mut a = [0.0; 2];
        write_action([0.1, -1.0], 0.35, &mut a);
        assert_eq!(a[0], f64::from((0.1f64 / 0.35) as f32));
        assert_eq!(a[1], -1.0);
    }
}

/// The code blocks of the manual's Rust page (`docs/rust.md`), compiled and run as doctests
/// (here, where both crates are in scope).
#[cfg(doctest)]
#[doc = include_str!("../../docs/rust.md")]
pub struct ManualExamples;
