//! The source paper's adaptive RBF sliding-mode controller, (6)–(12) and (20)–(26).
//!
//! With e = φ_d − φ (φ_d = 0) and the nominal model ẍ = f0(x) + b0·u + f + d (5):
//!
//! - sliding surface s = ė + c·e (c > 0);
//! - RBF network f̂ = Ŵᵀh(x), x = (e, ė), five Gaussian nodes
//!   h_j = exp(−‖x − c_j‖² / (2 b²)) with centres c_j = (κ_j, κ_j), κ = −1, −0.5, 0, 0.5, 1,
//!   width b = 1 (the paper's (20) prints the exponent without its minus sign; a Gaussian
//!   kernel needs it), initial weights 0;
//! - control (12) with the boundary layer (26):
//!   u = (−f0 − f̂ + φ̈_d + c·ė + η·sat(s/Δ)) / b0;
//! - adaptive law (24): Ŵ̇ = −s·h(x)/γ, integrated with one explicit Euler step per control
//!   step.
//!
//! Substituting u into (7) gives ṡ = −(f − f̂) − d − η sat(s/Δ) (9), and with
//! V = ½s² + ½γ W̃ᵀW̃ (22) the law (24) cancels the W̃ term of V̇ (23), leaving
//! V̇ = −s(ε + d) − η|s| outside the boundary layer (25): s is driven into |s| ≤ Δ when
//! η > |ε + d|, and Ŵ stays bounded. The signs above were checked against this derivation
//! and the env's model (a positive pair angle makes a negative roll moment, so b0 < 0);
//! `tests/suite/lyapunov.rs` checks the argument numerically.
//!
//! Obstacle modes ([`crate::Mode`]): the command u goes to both pairs (`rbf`), or each pair is
//! held in its allowed interval (`avoid`, (18)), or the other pair takes up the lost moment
//! (`cooperative`, (27)).
//!
//! With the sensors' latency the law reads the late measurement carried to the present
//! ([`crate::latency`], gain `latency_compensation`); without latency it reads the
//! observation as it is.

use finstab_core::obs;
use finstab_core::Config;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::latency::Carry;
use crate::nominal::Nominal;
use crate::{distribute, row, write_action, Mode, Policy};

/// Gains of the RBF sliding-mode controller; each gain's range is declared on its field
/// ([`crate::gains`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RbfSmcGains {
    /// Sliding-surface slope c, 1/s. Paper: 15. Valid (0, inf).
    #[schemars(extend("exclusiveMinimum" = 0.0, "x-unit" = "1/s"))]
    pub c: f64,
    /// Switching gain η, rad/s². Paper: 12. Valid [0, inf).
    #[schemars(range(min = 0.0), extend("x-unit" = "rad/s²"))]
    pub eta: f64,
    /// Boundary-layer thickness Δ of sat(s/Δ), rad/s. Paper: 1.2. Valid (0, inf).
    #[schemars(extend("exclusiveMinimum" = 0.0, "x-unit" = "rad/s"))]
    pub delta: f64,
    /// Adaptation constant γ of (24) (rate 1/γ); `f64::INFINITY` (None in Python, null in
    /// JSON) switches adaptation off. Paper: 0.40. Valid (0, inf].
    #[serde(with = "crate::gains::infinity_as_null")]
    #[schemars(with = "Option<f64>", extend("exclusiveMinimum" = 0.0))]
    pub gamma: f64,
    /// Width b of the Gaussian nodes. Paper: 1.0. Valid (0, inf).
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub width: f64,
    /// Whether the controller carries late measurements to the present
    /// ([`crate::latency`]) when the config has `observation.latency_steps` > 0. Acts only
    /// with latency. Default true in every set (key `latency_compensation`, 1 or 0).
    pub latency_compensation: bool,
}

impl RbfSmcGains {
    /// The paper's gains: c = 15, η = 12, Δ = 1.2, γ = 0.40, b = 1 (for the `paper` preset).
    pub const PAPER: RbfSmcGains = RbfSmcGains {
        c: 15.0,
        eta: 12.0,
        delta: 1.2,
        gamma: 0.40,
        width: 1.0,
        latency_compensation: true,
    };

    /// Gains tuned for the `realistic` presets (20°/s rate limit) by the search of
    /// `cargo run --release -p finstab-baselines --example tune` (README, "Reference
    /// controllers"): 1536 sets of (c, η, Δ, γ) scored on 32 training episodes of the `train`
    /// preset, the best five re-scored on 64 validation episodes, the best of those kept.
    /// Adaptation is off (γ = ∞): every finite γ scored worse (the paper's γ = 0.4 winds up
    /// under fin saturation and amplifies the roll).
    pub const TUNED: RbfSmcGains = RbfSmcGains {
        c: 2.0,
        eta: 0.02,
        delta: 0.02,
        gamma: f64::INFINITY,
        width: 1.0,
        latency_compensation: true,
    };

    /// The default gains for a preset: paper gains for `paper`, tuned gains otherwise.
    pub fn for_preset(preset: &str) -> RbfSmcGains {
        if preset == "paper" {
            RbfSmcGains::PAPER
        } else {
            RbfSmcGains::TUNED
        }
    }
}

/// The slowest speed the controller's nominal model is evaluated at, m/s: half of 1 kn, the
/// slowest speed a config allows (observations of a zero speed, possible in samples of the
/// observation space, would make b0 = 0).
pub const MIN_MODEL_SPEED_M_S: f64 = 0.5 * finstab_core::config::KNOT_M_S;

/// RBF centres per input.
pub const CENTRES: [f64; 5] = [-1.0, -0.5, 0.0, 0.5, 1.0];

/// The controller's state of one env.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RbfState {
    /// Adaptive weights Ŵ.
    pub weights: [f64; 5],
    /// Sliding variable s at the last step, rad/s.
    pub s: f64,
    /// Network output f̂ at the last step, rad/s².
    pub f_hat: f64,
    /// Unconstrained command u at the last step, rad.
    pub u: f64,
    /// The roll rate measured at the last step, rad/s, for the latency compensation
    /// ([`crate::latency`]; `None` before the episode's first step or without latency).
    pub last_rate_rad_s: Option<f64>,
}

impl RbfState {
    /// Number of values of [`RbfState::to_values`].
    pub const VALUES: usize = 9;

    /// The state as values: the weights, then s, f̂, u and the last measured roll rate (NaN
    /// for none).
    pub fn to_values(&self) -> [f64; Self::VALUES] {
        let w = self.weights;
        let last = self.last_rate_rad_s.unwrap_or(f64::NAN);
        [
            w[0], w[1], w[2], w[3], w[4], self.s, self.f_hat, self.u, last,
        ]
    }

    /// The state of [`RbfState::to_values`]' values (missing values read as 0, a missing
    /// or NaN last roll rate as none).
    pub fn from_values(v: &[f64]) -> RbfState {
        let at = |k: usize| v.get(k).copied().unwrap_or(0.0);
        RbfState {
            weights: [at(0), at(1), at(2), at(3), at(4)],
            s: at(5),
            f_hat: at(6),
            u: at(7),
            last_rate_rad_s: v.get(8).copied().filter(|r| !r.is_nan()),
        }
    }
}

/// The adaptive RBF sliding-mode controller over a batch.
#[derive(Clone, Debug)]
pub struct RbfSmc {
    gains: RbfSmcGains,
    mode: Mode,
    nominal: Vec<Nominal>,
    carry: Carry,
    state: Vec<RbfState>,
}

impl RbfSmc {
    /// One controller per env, each with its env's nominal model.
    pub fn new(configs: &[Config], mode: Mode, gains: RbfSmcGains) -> Self {
        RbfSmc {
            gains,
            mode,
            nominal: configs.iter().map(Nominal::from_config).collect(),
            carry: Carry::new(configs, gains.latency_compensation),
            state: vec![RbfState::default(); configs.len()],
        }
    }

    /// The gains.
    pub fn gains(&self) -> RbfSmcGains {
        self.gains
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The state of env `i`.
    pub fn state(&self, i: usize) -> &RbfState {
        &self.state[i]
    }

    /// Sets the state of env `i` (for snapshots of a batch under residual control).
    pub fn set_state(&mut self, i: usize, state: RbfState) {
        self.state[i] = state;
    }

    /// The Gaussian node outputs h(x) for x = (e, ė).
    pub fn nodes(&self, e: f64, de: f64) -> [f64; 5] {
        let k = 1.0 / (2.0 * self.gains.width * self.gains.width);
        CENTRES.map(|c| (-((e - c) * (e - c) + (de - c) * (de - c)) * k).exp())
    }

    /// The pair command u (rad) of env `i` for roll `phi` (rad), roll rate `rate` (rad/s) and
    /// speed `v` (m/s), updating its adaptive weights.
    pub fn control(&mut self, i: usize, phi: f64, rate: f64, v: f64) -> f64 {
        let g = self.gains;
        let n = self.nominal[i];
        let e = -phi;
        let de = -rate;
        let s = de + g.c * e;
        let h = self.nodes(e, de);
        let state = &mut self.state[i];
        let f_hat: f64 = state.weights.iter().zip(&h).map(|(w, h)| w * h).sum();
        let sat = (s / g.delta).clamp(-1.0, 1.0);
        let u = (-n.f0(phi, rate, v) - f_hat + g.c * de + g.eta * sat) / n.b0(v);
        if g.gamma.is_finite() {
            let k = n.dt_s * s / g.gamma;
            for (w, h) in state.weights.iter_mut().zip(&h) {
                *w -= k * h;
            }
        }
        state.s = s;
        state.f_hat = f_hat;
        state.u = u;
        u
    }
}

impl Policy for RbfSmc {
    fn num_envs(&self) -> usize {
        self.state.len()
    }

    fn reset_env(&mut self, i: usize) {
        self.state[i] = RbfState::default();
    }

    fn act(&mut self, obs_all: &[f32], actions: &mut [f64]) {
        for i in 0..self.state.len() {
            let o = row(obs_all, i);
            let (phi, rate) = self
                .carry
                .measured(i, o, &mut self.state[i].last_rate_rad_s);
            // The nominal model divides by the fins' effectiveness ∝ v²: below half the
            // slowest configurable speed (which no env observes) it is held there.
            let v = f64::from(o[obs::SPEED]).max(MIN_MODEL_SPEED_M_S);
            let u = self.control(i, phi, rate, v);
            let max = self.nominal[i].max_angle_rad;
            let pair = distribute(self.mode, u, o, max);
            write_action(pair, max, &mut actions[2 * i..2 * i + 2]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nodes_are_gaussians_peaking_at_their_centres() {
        let c = RbfSmc::new(&[Config::default()], Mode::Rbf, RbfSmcGains::PAPER);
        let h = c.nodes(0.5, 0.5);
        assert_eq!(h[3], 1.0);
        assert!(h[2] < 1.0 && h[4] < 1.0 && (h[2] - h[4]).abs() < 1e-15);
    }

    #[test]
    fn control_opposes_the_roll() {
        // Positive roll (starboard down) needs a negative moment: a positive pair angle.
        let mut c = RbfSmc::new(
            &[Config::preset("paper").unwrap()],
            Mode::Rbf,
            RbfSmcGains::PAPER,
        );
        let v = 6.0;
        assert!(c.control(0, 0.05, 0.0, v) > 0.0);
        c.reset_env(0);
        assert!(c.control(0, 0.0, 0.05, v) > 0.0);
        c.reset_env(0);
        assert!(c.control(0, -0.05, -0.05, v) < 0.0);
    }

    #[test]
    fn adaptation_moves_against_s() {
        let mut c = RbfSmc::new(&[Config::default()], Mode::Rbf, RbfSmcGains::PAPER);
        c.control(0, 0.1, 0.0, 6.0); // e = −0.1, s = −1.5 < 0: Ŵ grows along h
        assert!(c.state(0).weights.iter().all(|&w| w > 0.0));
        let mut off = RbfSmc::new(
            &[Config::default()],
            Mode::Rbf,
            RbfSmcGains {
                gamma: f64::INFINITY,
                ..RbfSmcGains::PAPER
            },
        );
        off.control(0, 0.1, 0.0, 6.0);
        assert_eq!(off.state(0).weights, [0.0; 5]);
    }
}
