//! A stable checksum of everything a batch lets a user observe over a long run with
//! autoresets: observations, rewards, terminations, truncations, resets, infos, final
//! observations and infos, drawn episode parameters and encounters. Shared by the
//! `checksum` test (which pins the values) and the `checksum` example (which prints them).
//!
//! The hash is FNV-1a 64 over bit patterns and over `Debug` text (exact for f64: the
//! shortest round-trip form), so it does not depend on the standard library's hasher.
#![allow(dead_code)]

use finstab_core::config::Arrivals;
use finstab_core::{AutoresetMode, BatchEnv, Config, Sampled, SampledInt, Seeds, ACT_DIM};

/// FNV-1a, 64 bits.
pub struct Fnv(u64);

impl Fnv {
    pub fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    pub fn bytes(&mut self, b: &[u8]) {
        for x in b {
            self.0 ^= u64::from(*x);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    pub fn u64(&mut self, x: u64) {
        self.bytes(&x.to_le_bytes());
    }
    pub fn text(&mut self, s: &str) {
        self.bytes(s.as_bytes());
    }
    pub fn finish(&self) -> u64 {
        self.0
    }
}

/// The scenarios of the checksum: (name, config, number of envs).
pub fn scenarios() -> Vec<(&'static str, Config, usize)> {
    let busy = |preset: &str| {
        let mut c = Config::preset(preset).expect("preset");
        c.sim.episode_s = 30.0;
        c.obstacles.enabled = true;
        c.obstacles.arrivals = Arrivals::Poisson;
        c.obstacles.mean_gap_s = Sampled::Range(0.0, 4.0);
        c.uncertainty.hull_spread = 0.1;
        c
    };
    let mut capsize = busy("train");
    capsize.sim.capsize_deg = 20.0; // terminations as well as truncations
    capsize.waves.sea_state = Some(SampledInt::Range(5, 6));
    capsize.waves.slope_factor = Sampled::Range(1.0, 2.0);
    capsize.initial.roll_rad = Sampled::Range(-0.3, 0.3);
    let mut penalize = busy("realistic");
    penalize.constraint.mode = finstab_core::config::ConstraintMode::Penalize;
    let mut paper = busy("paper");
    paper.sim.episode_s = 4.0; // dt 0.01 s: 400 steps, so that this run resets too
    let mut terminate = busy("ss6");
    terminate.constraint.mode = finstab_core::config::ConstraintMode::Terminate;
    vec![
        ("train", busy("train"), 37),
        ("paper", paper, 3),
        ("realistic", busy("realistic"), 1),
        ("capsize", capsize, 600),
        ("penalize", penalize, 9),
        ("terminate", terminate, 17),
    ]
}

/// Steps of a scenario's run: fewer for the large batch (which crosses the size from which a
/// batch is split over threads).
pub fn steps_for(num_envs: usize) -> usize {
    if num_envs >= 512 {
        700
    } else {
        1500
    }
}

/// The action of env `i` at step `k` (values outside [-1, 1] included).
pub fn action(i: usize, k: usize) -> f64 {
    (((i * 7919 + k * 104729) % 2001) as f64 / 1000.0 - 1.0) * 1.2
}

/// Runs `steps` steps of `n` envs of `cfg` seeded from 11 and returns the checksum. The
/// observations, rewards and flags enter at every step; the info every 4th step and at
/// every episode end and reset (the rest of the info is a function of the state that the
/// next observations carry).
pub fn run(cfg: &Config, n: usize, mode: AutoresetMode, threads: usize, steps: usize) -> u64 {
    let mut env = BatchEnv::new(n, cfg, mode, threads).expect("batch");
    env.reset(Seeds::Base(11), None).expect("reset");
    let mut h = Fnv::new();
    let mut a = vec![0.0; n * ACT_DIM];
    for i in 0..n {
        h.text(&format!(
            "{:?}{:?}",
            env.episode_params(i),
            env.encounter(i)
        ));
    }
    for k in 0..steps {
        if mode == AutoresetMode::Disabled {
            let mask: Vec<bool> = (0..n).map(|i| env.needs_reset(i)).collect();
            if mask.iter().any(|&m| m) {
                env.reset(Seeds::Continue, Some(&mask))
                    .expect("masked reset");
            }
        }
        for (j, x) in a.iter_mut().enumerate() {
            *x = action(j, k);
        }
        env.step(&a).expect("step");
        for i in 0..n {
            for v in env.observation(i) {
                h.u64(u64::from(v.to_bits()));
            }
            h.u64(env.reward(i).to_bits());
            h.u64(
                u64::from(env.terminated(i))
                    | u64::from(env.truncated(i)) << 1
                    | u64::from(env.was_reset(i)) << 2
                    | u64::from(env.needs_reset(i)) << 3,
            );
            if k % 4 == 0 || env.terminated(i) || env.truncated(i) || env.was_reset(i) {
                h.text(&format!("{:?}", env.info(i)));
            }
            if let Some((o, info)) = env.final_step(i) {
                for v in o {
                    h.u64(u64::from(v.to_bits()));
                }
                h.text(&format!("{info:?}"));
            }
            if env.was_reset(i) {
                h.text(&format!("{:?}", env.episode_params(i)));
            }
            if k % 4 == 0 {
                h.text(&format!("{:?}", env.encounter(i)));
            }
        }
    }
    h.finish()
}
