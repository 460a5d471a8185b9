//! A PID controller on the roll angle, the paper's comparison:
//! δ = k_p φ + k_i ∫φ dt + k_d φ̇ (a positive pair angle makes a negative roll moment, so
//! positive gains oppose the roll), the integral clamped to ±`i_limit` (anti-windup), the
//! command held in each pair's allowed interval (like the `avoid` mode). With the sensors'
//! latency it reads the late measurement carried to the present ([`crate::latency`]).

use finstab_core::Config;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::latency::Carry;
use crate::{distribute, row, write_action, Mode, Policy};

/// PID gains; each gain's range is declared on its field ([`crate::gains`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain, rad of pair angle per rad of roll. Any finite value.
    pub kp: f64,
    /// Integral gain, rad per (rad·s). Any finite value.
    #[schemars(extend("x-unit" = "1/s"))]
    pub ki: f64,
    /// Derivative gain, rad per (rad/s). Any finite value.
    #[schemars(extend("x-unit" = "s"))]
    pub kd: f64,
    /// Clamp of the integral ∫φ dt, rad·s. Valid [0, inf).
    #[schemars(range(min = 0.0), extend("x-unit" = "rad·s"))]
    pub i_limit: f64,
    /// Whether the controller carries late measurements to the present
    /// ([`crate::latency`]) when the config has `observation.latency_steps` > 0. Acts only
    /// with latency. Default true in every set (key `latency_compensation`, 1 or 0).
    pub latency_compensation: bool,
}

impl PidGains {
    /// Gains for the `realistic` presets (20°/s rate limit), tuned by the same search as the
    /// RBF gains (`cargo run --release -p finstab-baselines --example tune -- pid`): k_p, k_i,
    /// k_d over a grid with k_p ≥ 0 on the `train` preset. Neither the proportional nor the
    /// integral term helped (k_p = k_i = 0 won): with fins this weak the best linear law is
    /// pure roll-rate feedback, saturating most of the time.
    pub const TUNED_REALISTIC: PidGains = PidGains {
        kp: 0.0,
        ki: 0.0,
        kd: 16.0,
        i_limit: 0.5,
        latency_compensation: true,
    };

    /// Gains for the `paper` preset (no rate limit), tuned the same way on that preset
    /// (`... --example tune -- pid paper`); the search ends in the grid's corner (more gain is
    /// always better without a rate limit and with fins this strong). The paper prints no PID
    /// gains: these are ours, for its preset.
    pub const TUNED_PAPER: PidGains = PidGains {
        kp: 16.0,
        ki: 0.0,
        kd: 64.0,
        i_limit: 0.5,
        latency_compensation: true,
    };

    /// The gains for a preset.
    pub fn for_preset(preset: &str) -> PidGains {
        if preset == "paper" {
            PidGains::TUNED_PAPER
        } else {
            PidGains::TUNED_REALISTIC
        }
    }
}

/// PID over a batch.
#[derive(Clone, Debug)]
pub struct Pid {
    gains: PidGains,
    dt: Vec<f64>,
    max: Vec<f64>,
    integral: Vec<f64>,
    carry: Carry,
    last_rate: Vec<Option<f64>>,
}

impl Pid {
    /// One PID per env.
    pub fn new(configs: &[Config], gains: PidGains) -> Self {
        Pid {
            gains,
            dt: configs.iter().map(|c| c.sim.dt_s).collect(),
            max: configs
                .iter()
                .map(|c| c.fins.max_angle_deg.to_radians())
                .collect(),
            integral: vec![0.0; configs.len()],
            carry: Carry::new(configs, gains.latency_compensation),
            last_rate: vec![None; configs.len()],
        }
    }

    /// The gains.
    pub fn gains(&self) -> PidGains {
        self.gains
    }
}

impl Policy for Pid {
    fn num_envs(&self) -> usize {
        self.integral.len()
    }

    fn reset_env(&mut self, i: usize) {
        self.integral[i] = 0.0;
        self.last_rate[i] = None;
    }

    fn act(&mut self, obs_all: &[f32], actions: &mut [f64]) {
        let g = self.gains;
        for i in 0..self.integral.len() {
            let o = row(obs_all, i);
            let (phi, rate) = self.carry.measured(i, o, &mut self.last_rate[i]);
            self.integral[i] = (self.integral[i] + phi * self.dt[i]).clamp(-g.i_limit, g.i_limit);
            let u = g.kp * phi + g.ki * self.integral[i] + g.kd * rate;
            let pair = distribute(Mode::Avoid, u, o, self.max[i]);
            write_action(pair, self.max[i], &mut actions[2 * i..2 * i + 2]);
        }
    }
}
