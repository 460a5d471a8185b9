//! The batch engine: N environments stepped together.
//!
//! # Layout
//! The integrator state lives in [`LANES`]-wide blocks (struct of arrays inside a block, so
//! the RK4 and the wave recursion vectorise across envs); everything per-env that is not on
//! the hot path (RNG, obstacle state, statistics, outputs) lives in one slot per env. A
//! batch of N envs has ⌈N/8⌉ blocks; unused lanes of the last block hold an inert state.
//! Every env's arithmetic is independent of its lane, its block and the thread that runs
//! it, so results are bit-identical for any batch size, batch split and thread count.
//!
//! # One control step of one env
//! 1. The action a ∈ [-1, 1]² (clipped if outside) becomes a pair-angle command a·max; in
//!    `project` mode it is projected into the shield interval announced in the previous
//!    observation (see [`crate::obstacles`]).
//! 2. RK4 over `substeps` substeps of h = dt/substeps integrates the ship and its passive
//!    twin. Each fin pair's angle follows the rate-limited servo
//!    δ(τ) = δ₀ + clamp(cmd − δ₀, −r τ, r τ) inside the step (δ = cmd at once without a
//!    rate limit). The wave slope α_m and the uncertainty f are advanced as phasors rotated
//!    by e^{iωh/2} (no trigonometric function per step).
//! 3. Violation (penetration) is checked at every substep end while an obstacle is at its
//!    fin; reward, termination, truncation, the next encounter, the shield interval for the
//!    next command, the observation and the info follow.
//!
//! # Autoreset
//! [`AutoresetMode`] follows Gymnasium ≥ 1.1: `NextStep` resets an ended env on the next
//! call to `step` (ignoring its action and returning reward 0, not terminated, not
//! truncated); `SameStep` resets it within the step that ended it, keeping the final
//! observation and info; `Disabled` never resets by itself (stepping an ended env is an
//! error; reset it with a mask).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::config::{sea_state_params, Config, ConstraintMode, Spectrum, KNOT_M_S};
use crate::error::EnvError;
use crate::geometry::own_angle;
use crate::obstacles::{Encounter, ObstacleModel};
use crate::waves::{SeaParams, WaveComponent, WaveDraw};

/// Envs per block (SIMD lanes of the integrator).
pub const LANES: usize = 8;
const L: usize = LANES;

/// Length of one observation.
pub const OBS_DIM: usize = 11;
/// Length of one action.
pub const ACT_DIM: usize = 2;

/// Names of the observation entries, in order (units in the names; see [`obs`]).
pub const OBS_NAMES: [&str; OBS_DIM] = [
    "roll_rad",
    "roll_rate_rad_s",
    "fin_front_rad",
    "fin_rear_rad",
    "allowed_front_lo_rad",
    "allowed_front_hi_rad",
    "allowed_rear_lo_rad",
    "allowed_rear_hi_rad",
    "time_to_encounter_s",
    "encounter_active",
    "speed_m_s",
];

/// Indices of the observation entries.
pub mod obs {
    /// Roll angle φ, rad, in [-π, π] (positive = starboard down).
    pub const ROLL: usize = 0;
    /// Roll rate φ̇, rad/s, clipped to [-π, π].
    pub const ROLL_RATE: usize = 1;
    /// Actual front pair angle, rad, in [-max, max].
    pub const FIN_FRONT: usize = 2;
    /// Actual rear pair angle, rad, in [-max, max].
    pub const FIN_REAR: usize = 3;
    /// Lower end of the front pair's allowed interval for the next command, rad.
    pub const FRONT_LO: usize = 4;
    /// Upper end of the front pair's allowed interval, rad.
    pub const FRONT_HI: usize = 5;
    /// Lower end of the rear pair's allowed interval, rad.
    pub const REAR_LO: usize = 6;
    /// Upper end of the rear pair's allowed interval, rad.
    pub const REAR_HI: usize = 7;
    /// Time until the announced encounter starts, s, in [0, horizon]: the horizon when none
    /// is announced, 0 while one is in progress.
    pub const TIME_TO_ENCOUNTER: usize = 8;
    /// 1 while an obstacle is at a fin, else 0.
    pub const ENCOUNTER_ACTIVE: usize = 9;
    /// Ship speed, m/s, in [0, 40 kn].
    pub const SPEED: usize = 10;
}

/// Largest speed the observation space allows, m/s (40 kn, the config's limit).
pub const MAX_SPEED_M_S: f64 = 40.0 * KNOT_M_S;

/// When ended environments are reset (Gymnasium's `AutoresetMode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AutoresetMode {
    /// Reset on the step after the one that ended the episode (Gymnasium's default).
    NextStep,
    /// Reset in the step that ended the episode; the final observation and info are kept.
    SameStep,
    /// Never reset automatically; use [`BatchEnv::reset`] with a mask.
    Disabled,
}

/// Seeds for [`BatchEnv::reset`].
#[derive(Clone, Copy, Debug)]
pub enum Seeds<'a> {
    /// No new seed: every env continues its own stream (an env that was never seeded is
    /// seeded from the operating system's entropy).
    Continue,
    /// Env i gets seed `base + i` (as Gymnasium's vector envs do).
    Base(u64),
    /// One optional seed per env.
    PerEnv(&'a [Option<u64>]),
}

/// Statistics of a finished episode. The roll statistics (RR, RMS, std, max) cover the step
/// ends after `sim.warmup_s` (the decay of the initial roll), or the whole episode if it
/// ended within the warm-up; the other fields cover the whole episode.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeStats {
    /// Roll reduction RR = 1 − σφ/σφ,passive (σ: standard deviation of the roll at the step
    /// ends after the warm-up). If the passive twin did not move: 0 if the ship did not
    /// either, −∞ otherwise. (No value is NaN, so that infos compare equal.)
    pub roll_reduction: f64,
    /// Root mean square of the roll, rad.
    pub roll_rms_rad: f64,
    /// Standard deviation of the roll, rad.
    pub roll_std_rad: f64,
    /// Root mean square of the passive twin's roll, rad.
    pub passive_roll_rms_rad: f64,
    /// Standard deviation of the passive twin's roll, rad.
    pub passive_roll_std_rad: f64,
    /// Largest |roll|, rad.
    pub max_abs_roll_rad: f64,
    /// Number of steps.
    pub length: u64,
    /// Sum of rewards.
    pub episode_return: f64,
    /// Steps with a violation (penetration > 0).
    pub violation_steps: u64,
    /// Largest penetration depth, m.
    pub max_violation_m: f64,
    /// Steps whose command was changed by clipping or by the shield (either pair).
    pub clipped_steps: u64,
    /// Total fin travel of both pairs, rad.
    pub fin_travel_rad: f64,
}

/// Per-step signals of one env (what the Python front ends put in `info`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    /// Simulation time, s.
    pub time_s: f64,
    /// Roll angle, rad.
    pub roll_rad: f64,
    /// Roll rate, rad/s.
    pub roll_rate_rad_s: f64,
    /// Roll of the passive twin (same hull, no fins, same waves and uncertainty), rad.
    pub passive_roll_rad: f64,
    /// Roll rate of the passive twin, rad/s.
    pub passive_roll_rate_rad_s: f64,
    /// Wave roll moment acting on the ship, −C1·α_m, N·m.
    pub wave_moment_nm: f64,
    /// Actual pair angles [front, rear], rad.
    pub fin_angle_rad: [f64; 2],
    /// Commanded pair angles after clipping and the shield [front, rear], rad.
    pub fin_command_rad: [f64; 2],
    /// Whether the command was changed by clipping the action to [-1, 1] or by the shield.
    pub clipped: [bool; 2],
    /// Largest penetration of the obstacle into its fin during the step, m (0 = none).
    pub violation_m: f64,
    /// Whether an obstacle is at its fin now.
    pub obstacle_active: bool,
    /// Whether an encounter is announced but not started.
    pub obstacle_warning: bool,
    /// Radius of the announced or present obstacle, m (0 if none).
    pub obstacle_radius_m: f64,
    /// Its centre in its fin's frame, m (zeros if none).
    pub obstacle_center_m: [f64; 3],
    /// Its fin (0 front port, 1 front starboard, 2 rear port, 3 rear starboard; -1 if none).
    pub obstacle_fin: i8,
    /// That fin's own angle (leading edge up positive), rad (0 if none).
    pub obstacle_fin_angle_rad: f64,
    /// Clearance between that fin and the obstacle now, m (+∞ if none; negative =
    /// penetration).
    pub clearance_m: f64,
    /// Statistics of the episode, present on the step that ends it.
    pub episode: Option<EpisodeStats>,
}

impl Default for StepInfo {
    fn default() -> Self {
        StepInfo {
            time_s: 0.0,
            roll_rad: 0.0,
            roll_rate_rad_s: 0.0,
            passive_roll_rad: 0.0,
            passive_roll_rate_rad_s: 0.0,
            wave_moment_nm: 0.0,
            fin_angle_rad: [0.0; 2],
            fin_command_rad: [0.0; 2],
            clipped: [false; 2],
            violation_m: 0.0,
            obstacle_active: false,
            obstacle_warning: false,
            obstacle_radius_m: 0.0,
            obstacle_center_m: [0.0; 3],
            obstacle_fin: -1,
            obstacle_fin_angle_rad: 0.0,
            clearance_m: f64::INFINITY,
            episode: None,
        }
    }
}

/// The quantities drawn at the start of an episode.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeParams {
    /// Ship speed, kn.
    pub speed_kn: f64,
    /// Ship speed, m/s.
    pub speed_m_s: f64,
    /// Sea state (3–6), or 0 when Hs/T0 were given directly.
    pub sea_state: i64,
    /// Significant wave height, m.
    pub hs_m: f64,
    /// Modal period, s.
    pub t0_s: f64,
    /// Heading, deg (90 = beam sea).
    pub heading_deg: f64,
    /// Effective slope factor r.
    pub slope_factor: f64,
    /// JONSWAP γ.
    pub jonswap_gamma: f64,
    /// Initial roll, rad.
    pub initial_roll_rad: f64,
    /// Initial roll rate, rad/s.
    pub initial_roll_rate_rad_s: f64,
    /// Amplitude of the uncertainty f, rad/s².
    pub uncertainty_amplitude_rad_s2: f64,
    /// Factors applied to the nominal [I, B1, B2, C1, C2, C3] (1 without spread).
    pub hull_factors: [f64; 6],
}

/// Static (not sampled) parameters of one config.
#[derive(Clone, Debug)]
struct EnvStatic {
    cfg: Config,
    dt: f64,
    substeps: u32,
    max_steps: u64,
    capsize_rad: f64,
    g: f64,
    max_angle: f64,
    rate: f64,
    stall: f64,
    /// ½ ρ A C_Lα l_f × 2 fins: pair moment per rad per (m/s)², N·m·s²/(m²·rad).
    pair_coef: f64,
    arm: f64,
    /// Nominal [I, B1, B2, C1, C2, C3].
    hull: [f64; 6],
    obstacles: ObstacleModel,
    horizon: f64,
    obs_low: [f32; OBS_DIM],
    obs_high: [f32; OBS_DIM],
}

impl EnvStatic {
    fn new(cfg: &Config) -> Self {
        let f = &cfg.fins;
        let g = cfg.sim.gravity_m_s2;
        let max_angle = f.max_angle_deg.to_radians();
        let horizon = cfg.observation.encounter_horizon_s;
        let (obs_low, obs_high) = observation_bounds(cfg);
        EnvStatic {
            cfg: cfg.clone(),
            dt: cfg.sim.dt_s,
            substeps: cfg.sim.substeps,
            max_steps: cfg.episode_steps(),
            capsize_rad: cfg.sim.capsize_deg.to_radians(),
            g,
            max_angle,
            rate: f.max_rate_deg_s.rad_per_s(),
            stall: f.stall_deg.to_radians(),
            pair_coef: 2.0
                * 0.5
                * f.water_density_kg_m3
                * f.area_m2
                * f.lift_slope_per_rad
                * f.arm_m,
            arm: f.arm_m,
            hull: [
                cfg.ship.inertia_kg_m2,
                cfg.ship.b1,
                cfg.ship.b2,
                cfg.ship.c1_value(g),
                cfg.ship.c2,
                cfg.ship.c3,
            ],
            obstacles: ObstacleModel::new(cfg),
            horizon,
            obs_low,
            obs_high,
        }
    }
}

/// Bounds of the observation space of a config (see [`obs`]).
pub fn observation_bounds(cfg: &Config) -> ([f32; OBS_DIM], [f32; OBS_DIM]) {
    let m = cfg.fins.max_angle_deg.to_radians() as f32;
    let pi = std::f32::consts::PI;
    let h = cfg.observation.encounter_horizon_s as f32;
    let low = [-pi, -pi, -m, -m, -m, -m, -m, -m, 0.0, 0.0, 0.0];
    let high = [pi, pi, m, m, m, m, m, m, h, 1.0, MAX_SPEED_M_S as f32];
    (low, high)
}

/// Hot integrator state of [`LANES`] envs.
#[derive(Clone, Debug)]
struct Block {
    roll: [f64; L],
    rate: [f64; L],
    proll: [f64; L],
    prate: [f64; L],
    /// Actual pair angles at the start of the step (updated to its end).
    fin: [[f64; L]; 2],
    /// Pair angles at the start of the current step.
    fin_prev: [[f64; L]; 2],
    /// Commands of the current step.
    cmd: [[f64; L]; 2],
    /// α_m now.
    alpha: [f64; L],
    /// f now, and its phasor and rotation.
    unc: [f64; L],
    unc_re: [f64; L],
    unc_im: [f64; L],
    unc_rot_re: [f64; L],
    unc_rot_im: [f64; L],
    inv_i: [f64; L],
    b1: [f64; L],
    b2: [f64; L],
    c1: [f64; L],
    c2: [f64; L],
    c3: [f64; L],
    /// Pair moment per rad of effective angle, N·m/rad.
    gain: [f64; L],
    /// l_f / v, s.
    lv: [f64; L],
    stall: [f64; L],
    rate_lim: [f64; L],
    unlimited: [bool; L],
}

impl Block {
    fn inert() -> Self {
        Block {
            roll: [0.0; L],
            rate: [0.0; L],
            proll: [0.0; L],
            prate: [0.0; L],
            fin: [[0.0; L]; 2],
            fin_prev: [[0.0; L]; 2],
            cmd: [[0.0; L]; 2],
            alpha: [0.0; L],
            unc: [0.0; L],
            unc_re: [0.0; L],
            unc_im: [0.0; L],
            unc_rot_re: [1.0; L],
            unc_rot_im: [0.0; L],
            inv_i: [1.0; L],
            b1: [0.0; L],
            b2: [0.0; L],
            c1: [1.0; L],
            c2: [0.0; L],
            c3: [0.0; L],
            gain: [0.0; L],
            lv: [0.0; L],
            stall: [1.0; L],
            rate_lim: [0.0; L],
            unlimited: [false; L],
        }
    }
}

/// Running mean and variance (Welford).
#[derive(Clone, Copy, Debug, Default)]
struct Moments {
    n: u64,
    mean: f64,
    m2: f64,
    sumsq: f64,
}

impl Moments {
    fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
        self.sumsq += x * x;
    }
    fn std(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.m2 / self.n as f64).max(0.0).sqrt()
        }
    }
    fn rms(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.sumsq / self.n as f64).sqrt()
        }
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct Accum {
    /// After the warm-up.
    roll: Moments,
    passive: Moments,
    max_abs_roll: f64,
    /// Over the whole episode (used if it ends within the warm-up).
    all_roll: Moments,
    all_passive: Moments,
    all_max_abs_roll: f64,
    ret: f64,
    violation_steps: u64,
    max_violation: f64,
    clipped_steps: u64,
    travel: f64,
}

/// Everything per env that is not on the integrator's hot path.
#[derive(Clone, Debug)]
struct Slot {
    rng: ChaCha8Rng,
    seeded: bool,
    started: bool,
    cfg: usize,
    ep: EpisodeParams,
    step: u64,
    time_s: f64,
    encounter: Option<Encounter>,
    next_sched: usize,
    allowed: [(f64, f64); 2],
    /// The episode's wave components (overwritten at every reset, never reallocated).
    components: Vec<WaveComponent>,
    acc: Accum,
    ended: bool,
    // Outputs of the last call.
    reward: f64,
    terminated: bool,
    truncated: bool,
    was_reset: bool,
    info: StepInfo,
    has_final: bool,
    final_obs: [f32; OBS_DIM],
    final_info: StepInfo,
}

impl Slot {
    fn new(cfg: usize) -> Self {
        Slot {
            rng: ChaCha8Rng::seed_from_u64(0),
            seeded: false,
            started: false,
            cfg,
            ep: EpisodeParams::default(),
            step: 0,
            time_s: 0.0,
            encounter: None,
            next_sched: 0,
            allowed: [(0.0, 0.0); 2],
            components: Vec::new(),
            acc: Accum::default(),
            ended: false,
            reward: 0.0,
            terminated: false,
            truncated: false,
            was_reset: false,
            info: StepInfo::default(),
            has_final: false,
            final_obs: [0.0; OBS_DIM],
            final_info: StepInfo::default(),
        }
    }
}

/// N environments in one batch (see the module docs).
pub struct BatchEnv {
    n: usize,
    statics: Vec<EnvStatic>,
    blocks: Vec<Block>,
    slots: Vec<Slot>,
    waves: Vec<f64>,
    obs: Vec<f32>,
    mode: AutoresetMode,
    components: usize,
    threads: usize,
    pool: Option<rayon::ThreadPool>,
    /// Blocks per parallel task.
    chunk_blocks: usize,
    /// Below this many blocks the batch is stepped on the calling thread.
    min_parallel_blocks: usize,
    started: bool,
}

/// Everything a lane function needs that is shared by the batch.
#[derive(Clone, Copy)]
struct Shared<'a> {
    statics: &'a [EnvStatic],
    mode: AutoresetMode,
    components: usize,
}

impl BatchEnv {
    /// `num_envs` envs sharing one validated config.
    pub fn new(
        num_envs: usize,
        config: &Config,
        mode: AutoresetMode,
        num_threads: usize,
    ) -> Result<Self, EnvError> {
        let configs = vec![config.clone(); num_envs.max(1)];
        if num_envs == 0 {
            return Err(EnvError::Length {
                argument: "num_envs",
                expected: 1,
                got: 0,
            });
        }
        BatchEnv::with_configs(&configs, mode, num_threads)
    }

    /// One env per config. The configs may differ in everything but the fields that fix
    /// array shapes and spaces: `sim.dt_s`, `sim.substeps`, `sim.episode_s`,
    /// `waves.components`, `fins.max_angle_deg`, `observation.encounter_horizon_s`.
    ///
    /// `num_threads`: 0 = one per core, 1 = always on the calling thread.
    pub fn with_configs(
        configs: &[Config],
        mode: AutoresetMode,
        num_threads: usize,
    ) -> Result<Self, EnvError> {
        if configs.is_empty() {
            return Err(EnvError::Length {
                argument: "configs",
                expected: 1,
                got: 0,
            });
        }
        for c in configs {
            c.validate()?;
        }
        let c0 = &configs[0];
        for (i, c) in configs.iter().enumerate().skip(1) {
            let checks: [(&'static str, bool); 6] = [
                ("sim.dt_s", c.sim.dt_s == c0.sim.dt_s),
                ("sim.substeps", c.sim.substeps == c0.sim.substeps),
                ("sim.episode_s", c.sim.episode_s == c0.sim.episode_s),
                (
                    "waves.components",
                    c.waves.components == c0.waves.components,
                ),
                (
                    "fins.max_angle_deg",
                    c.fins.max_angle_deg == c0.fins.max_angle_deg,
                ),
                (
                    "observation.encounter_horizon_s",
                    c.observation.encounter_horizon_s == c0.observation.encounter_horizon_s,
                ),
            ];
            if let Some((field, _)) = checks.iter().find(|(_, ok)| !ok) {
                return Err(EnvError::IncompatibleConfig { env: i, field });
            }
        }
        // Share statics between identical configs.
        let mut statics: Vec<EnvStatic> = Vec::new();
        let mut slots = Vec::with_capacity(configs.len());
        for c in configs {
            let idx = match statics.iter().position(|s| &s.cfg == c) {
                Some(i) => i,
                None => {
                    statics.push(EnvStatic::new(c));
                    statics.len() - 1
                }
            };
            slots.push(Slot::new(idx));
        }
        let n = configs.len();
        let nblocks = n.div_ceil(L);
        let components = c0.waves.components as usize;
        let mut waves = vec![0.0; nblocks * 4 * components * L];
        // Inert rotation (1 + 0i) everywhere.
        for b in 0..nblocks {
            let base = b * 4 * components * L;
            for v in &mut waves[base + 2 * components * L..base + 3 * components * L] {
                *v = 1.0;
            }
        }
        let mut env = BatchEnv {
            n,
            statics,
            blocks: vec![Block::inert(); nblocks],
            slots,
            waves,
            obs: vec![0.0; n * OBS_DIM],
            mode,
            components,
            threads: 1,
            pool: None,
            chunk_blocks: 1,
            min_parallel_blocks: 8,
            started: false,
        };
        env.set_num_threads(num_threads)?;
        Ok(env)
    }

    /// Sets the number of worker threads (0 = one per core, 1 = the calling thread only).
    /// Results do not depend on it.
    pub fn set_num_threads(&mut self, num_threads: usize) -> Result<(), EnvError> {
        let threads = if num_threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            num_threads
        };
        self.pool = if threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(|i| format!("finstab-{i}"))
                    .build()
                    .map_err(|e| EnvError::ThreadPool(e.to_string()))?,
            )
        } else {
            None
        };
        self.threads = threads;
        let nblocks = self.blocks.len();
        self.chunk_blocks = (nblocks / (threads * 4)).clamp(1, 64);
        Ok(())
    }

    /// Number of worker threads.
    pub fn num_threads(&self) -> usize {
        self.threads
    }

    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.n
    }

    /// The autoreset mode.
    pub fn autoreset_mode(&self) -> AutoresetMode {
        self.mode
    }

    /// The config of env `i`.
    pub fn config(&self, i: usize) -> &Config {
        &self.statics[self.slots[i].cfg].cfg
    }

    /// Observation-space bounds (shared by all envs).
    pub fn observation_bounds(&self) -> ([f32; OBS_DIM], [f32; OBS_DIM]) {
        (self.statics[0].obs_low, self.statics[0].obs_high)
    }

    /// Episode length in steps (truncation).
    pub fn max_episode_steps(&self) -> u64 {
        self.statics[0].max_steps
    }

    /// Resets envs: all of them, or those selected by `mask`. Fails without any change if
    /// an argument is malformed.
    pub fn reset(&mut self, seeds: Seeds<'_>, mask: Option<&[bool]>) -> Result<(), EnvError> {
        let n = self.n;
        if let Some(m) = mask {
            if m.len() != n {
                return Err(EnvError::Length {
                    argument: "mask",
                    expected: n,
                    got: m.len(),
                });
            }
            if !m.iter().any(|&b| b) {
                return Err(EnvError::EmptyMask);
            }
        }
        match seeds {
            Seeds::PerEnv(s) if s.len() != n => {
                return Err(EnvError::Length {
                    argument: "seeds",
                    expected: n,
                    got: s.len(),
                })
            }
            Seeds::Base(b) if b.checked_add(n as u64 - 1).is_none() => {
                return Err(EnvError::Length {
                    argument: "seed (seed + num_envs - 1 overflows 64 bits)",
                    expected: n,
                    got: n,
                })
            }
            _ => {}
        }
        let sh = Shared {
            statics: &self.statics,
            mode: self.mode,
            components: self.components,
        };
        let wlen = 4 * self.components * L;
        for i in 0..n {
            if let Some(m) = mask {
                if !m[i] {
                    continue;
                }
            }
            let seed = match seeds {
                Seeds::Continue => None,
                Seeds::Base(b) => Some(b + i as u64),
                Seeds::PerEnv(s) => s[i],
            };
            let (bi, l) = (i / L, i % L);
            let slot = &mut self.slots[i];
            reset_lane(
                &sh,
                &mut self.blocks[bi],
                &mut self.waves[bi * wlen..(bi + 1) * wlen],
                l,
                slot,
                &mut self.obs[i * OBS_DIM..(i + 1) * OBS_DIM],
                seed,
            );
            slot.reward = 0.0;
            slot.terminated = false;
            slot.truncated = false;
            slot.has_final = false;
        }
        self.started = self.slots.iter().all(|s| s.started);
        Ok(())
    }

    /// Steps every env with `actions` (row-major, `num_envs × 2`, each in [-1, 1]; values
    /// outside are clipped and flagged). Fails without any change if the actions are
    /// malformed or non-finite, if an env was never reset, or (`Disabled` mode) if an ended
    /// env is stepped.
    pub fn step(&mut self, actions: &[f64]) -> Result<(), EnvError> {
        if actions.len() != self.n * ACT_DIM {
            return Err(EnvError::Length {
                argument: "actions",
                expected: self.n * ACT_DIM,
                got: actions.len(),
            });
        }
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction {
                env: k / ACT_DIM,
                index: k % ACT_DIM,
                value: actions[k],
            });
        }
        if !self.started {
            return Err(EnvError::NotReset);
        }
        if self.mode == AutoresetMode::Disabled {
            if let Some(i) = self.slots.iter().position(|s| s.ended) {
                return Err(EnvError::EpisodeEnded { env: i });
            }
        }
        let sh = Shared {
            statics: &self.statics,
            mode: self.mode,
            components: self.components,
        };
        let wlen = 4 * self.components * L;
        let nblocks = self.blocks.len();
        let result = match &self.pool {
            Some(pool) if nblocks >= self.min_parallel_blocks => {
                let cb = self.chunk_blocks;
                let blocks = &mut self.blocks;
                let slots = &mut self.slots;
                let waves = &mut self.waves;
                let obs = &mut self.obs;
                pool.install(|| {
                    blocks
                        .par_chunks_mut(cb)
                        .zip(slots.par_chunks_mut(cb * L))
                        .zip(waves.par_chunks_mut(cb * wlen))
                        .zip(obs.par_chunks_mut(cb * L * OBS_DIM))
                        .zip(actions.par_chunks(cb * L * ACT_DIM))
                        .enumerate()
                        .map(|(ci, ((((b, s), w), o), a))| {
                            step_chunk(&sh, ci * cb * L, b, s, w, o, a)
                        })
                        .reduce(|| Ok(()), |x, y| x.and(y))
                })
            }
            _ => step_chunk(
                &sh,
                0,
                &mut self.blocks,
                &mut self.slots,
                &mut self.waves,
                &mut self.obs,
                actions,
            ),
        };
        result
    }

    /// Observations of all envs, row-major `num_envs × OBS_DIM`.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Observation of env `i`.
    pub fn observation(&self, i: usize) -> &[f32] {
        &self.obs[i * OBS_DIM..(i + 1) * OBS_DIM]
    }

    /// Reward of env `i` in the last step.
    pub fn reward(&self, i: usize) -> f64 {
        self.slots[i].reward
    }

    /// Whether env `i` terminated in the last step.
    pub fn terminated(&self, i: usize) -> bool {
        self.slots[i].terminated
    }

    /// Whether env `i` was truncated in the last step.
    pub fn truncated(&self, i: usize) -> bool {
        self.slots[i].truncated
    }

    /// Whether env `i` was reset by the last call (by `reset`, or by an autoreset in `step`:
    /// its observation and info are then those of the new episode).
    pub fn was_reset(&self, i: usize) -> bool {
        self.slots[i].was_reset
    }

    /// Info of env `i` for the last call.
    pub fn info(&self, i: usize) -> &StepInfo {
        &self.slots[i].info
    }

    /// `SameStep` mode: the final observation and info of env `i` if its episode ended in the
    /// last step.
    pub fn final_step(&self, i: usize) -> Option<(&[f32], &StepInfo)> {
        let s = &self.slots[i];
        s.has_final.then_some((&s.final_obs[..], &s.final_info))
    }

    /// Whether env `i` has ended and awaits a reset (`NextStep`: it will reset on the next
    /// step; `Disabled`: it must be reset by mask).
    pub fn needs_reset(&self, i: usize) -> bool {
        self.slots[i].ended
    }

    /// The drawn parameters of env `i`'s current episode.
    pub fn episode_params(&self, i: usize) -> &EpisodeParams {
        &self.slots[i].ep
    }

    /// Time of env `i`, s.
    pub fn time_s(&self, i: usize) -> f64 {
        self.slots[i].time_s
    }

    /// Steps of env `i`'s current episode.
    pub fn elapsed_steps(&self, i: usize) -> u64 {
        self.slots[i].step
    }

    /// The wave components of env `i`'s current episode: α_m(t) = Σ slope_amp·sin(ω_e t + phase)
    /// (see [`crate::waves::slope_at`]).
    pub fn wave_components(&self, i: usize) -> &[WaveComponent] {
        &self.slots[i].components
    }

    /// The current or next encounter of env `i`, if one has been drawn.
    pub fn encounter(&self, i: usize) -> Option<&Encounter> {
        self.slots[i].encounter.as_ref()
    }
}

fn step_chunk(
    sh: &Shared<'_>,
    first_env: usize,
    blocks: &mut [Block],
    slots: &mut [Slot],
    waves: &mut [f64],
    obs: &mut [f32],
    actions: &[f64],
) -> Result<(), EnvError> {
    let wlen = 4 * sh.components * L;
    let mut result = Ok(());
    let substeps = sh.statics[0].substeps;
    let dt = sh.statics[0].dt;
    for (bi, block) in blocks.iter_mut().enumerate() {
        let lo = bi * L;
        let hi = (lo + L).min(slots.len());
        let lane_slots = &mut slots[lo..hi];
        let w = &mut waves[bi * wlen..(bi + 1) * wlen];
        let mut pending = [false; L];
        for (l, slot) in lane_slots.iter_mut().enumerate() {
            slot.was_reset = false;
            slot.has_final = false;
            if slot.ended && sh.mode == AutoresetMode::NextStep {
                pending[l] = true;
                continue;
            }
            let st = &sh.statics[slot.cfg];
            let k = (lo + l) * ACT_DIM;
            for p in 0..2 {
                let a = actions[k + p];
                let ac = a.clamp(-1.0, 1.0);
                let raw = ac * st.max_angle;
                let cmd = if st.cfg.constraint.mode == ConstraintMode::Project {
                    raw.clamp(slot.allowed[p].0, slot.allowed[p].1)
                } else {
                    raw
                };
                block.cmd[p][l] = cmd;
                slot.info.clipped[p] = ac != a || cmd != raw;
                slot.info.fin_command_rad[p] = cmd;
            }
        }
        block.fin_prev = block.fin;
        integrate(block, w, sh.components, substeps, dt);
        for (l, slot) in lane_slots.iter_mut().enumerate() {
            let env = first_env + lo + l;
            let row = &mut obs[(lo + l) * OBS_DIM..(lo + l + 1) * OBS_DIM];
            if pending[l] {
                reset_lane(sh, block, w, l, slot, row, None);
                slot.reward = 0.0;
                slot.terminated = false;
                slot.truncated = false;
                continue;
            }
            if let Err(e) = post_lane(sh, block, w, l, slot, row, env) {
                if result.is_ok() {
                    result = Err(e);
                }
            }
        }
    }
    result
}

/// Fin angle of pair `p`, lane `l` at time `tau` into the step.
#[inline(always)]
fn fin_at(b: &Block, p: usize, l: usize, tau: f64) -> f64 {
    let lim = if b.unlimited[l] {
        f64::INFINITY
    } else {
        b.rate_lim[l] * tau
    };
    let d0 = b.fin_prev[p][l];
    d0 + (b.cmd[p][l] - d0).max(-lim).min(lim)
}

/// Roll acceleration of the ship (with fins) or of the passive twin (`gain = 0`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn accel(
    x: f64,
    v: f64,
    alpha: f64,
    f: f64,
    df: f64,
    dr: f64,
    b: &Block,
    l: usize,
    with_fins: bool,
) -> f64 {
    let x2 = x * x;
    let restoring = x * (b.c1[l] + x2 * (b.c2[l] + x2 * b.c3[l]));
    let damping = v * (b.b1[l] + b.b2[l] * v.abs());
    let mut m = -damping - restoring - b.c1[l] * alpha;
    if with_fins {
        let induced = v * b.lv[l];
        let st = b.stall[l];
        let ef = (df + induced).max(-st).min(st);
        let er = (dr + induced).max(-st).min(st);
        m -= b.gain[l] * (ef + er);
    }
    m * b.inv_i[l] + f
}

/// Rotates all wave phasors of a block by their half-substep rotation and returns the new
/// α_m per lane.
#[inline(always)]
fn rotate_waves(w: &mut [f64], k: usize) -> [f64; L] {
    let (re, rest) = w.split_at_mut(k * L);
    let (im, rest) = rest.split_at_mut(k * L);
    let (rr, ri) = rest.split_at(k * L);
    let mut acc = [0.0; L];
    for (((re, im), rr), ri) in re
        .chunks_exact_mut(L)
        .zip(im.chunks_exact_mut(L))
        .zip(rr.chunks_exact(L))
        .zip(ri.chunks_exact(L))
    {
        for l in 0..L {
            let a = re[l];
            let b = im[l];
            let nr = a * rr[l] - b * ri[l];
            let ni = a * ri[l] + b * rr[l];
            re[l] = nr;
            im[l] = ni;
            acc[l] += ni;
        }
    }
    acc
}

#[inline(always)]
fn rotate_unc(b: &mut Block) -> [f64; L] {
    let mut out = [0.0; L];
    for (l, o) in out.iter_mut().enumerate() {
        let a = b.unc_re[l];
        let c = b.unc_im[l];
        let nr = a * b.unc_rot_re[l] - c * b.unc_rot_im[l];
        let ni = a * b.unc_rot_im[l] + c * b.unc_rot_re[l];
        b.unc_re[l] = nr;
        b.unc_im[l] = ni;
        *o = ni;
    }
    out
}

/// RK4 over one control step for every lane of a block.
fn integrate(b: &mut Block, w: &mut [f64], k: usize, substeps: u32, dt: f64) {
    let n2 = 2 * substeps as usize;
    let h = dt / substeps as f64;
    let half = 0.5 * h;
    let tau = |j: usize| {
        if j == n2 {
            dt
        } else {
            dt * j as f64 / n2 as f64
        }
    };
    let mut a0 = b.alpha;
    let mut f0 = b.unc;
    for s in 0..substeps as usize {
        let am = rotate_waves(w, k);
        let fm = rotate_unc(b);
        let ae = rotate_waves(w, k);
        let fe = rotate_unc(b);
        let (t0, tm, te) = (tau(2 * s), tau(2 * s + 1), tau(2 * s + 2));
        for l in 0..L {
            let d0 = [fin_at(b, 0, l, t0), fin_at(b, 1, l, t0)];
            let dm = [fin_at(b, 0, l, tm), fin_at(b, 1, l, tm)];
            let de = [fin_at(b, 0, l, te), fin_at(b, 1, l, te)];
            // Ship with fins.
            let (x, v) = (b.roll[l], b.rate[l]);
            let k1x = v;
            let k1v = accel(x, v, a0[l], f0[l], d0[0], d0[1], b, l, true);
            let k2x = v + half * k1v;
            let k2v = accel(x + half * k1x, k2x, am[l], fm[l], dm[0], dm[1], b, l, true);
            let k3x = v + half * k2v;
            let k3v = accel(x + half * k2x, k3x, am[l], fm[l], dm[0], dm[1], b, l, true);
            let k4x = v + h * k3v;
            let k4v = accel(x + h * k3x, k4x, ae[l], fe[l], de[0], de[1], b, l, true);
            b.roll[l] = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
            b.rate[l] = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
            // Passive twin.
            let (x, v) = (b.proll[l], b.prate[l]);
            let k1x = v;
            let k1v = accel(x, v, a0[l], f0[l], 0.0, 0.0, b, l, false);
            let k2x = v + half * k1v;
            let k2v = accel(x + half * k1x, k2x, am[l], fm[l], 0.0, 0.0, b, l, false);
            let k3x = v + half * k2v;
            let k3v = accel(x + half * k2x, k3x, am[l], fm[l], 0.0, 0.0, b, l, false);
            let k4x = v + h * k3v;
            let k4v = accel(x + h * k3x, k4x, ae[l], fe[l], 0.0, 0.0, b, l, false);
            b.proll[l] = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
            b.prate[l] = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        }
        a0 = ae;
        f0 = fe;
    }
    b.alpha = a0;
    b.unc = f0;
    for l in 0..L {
        b.fin[0][l] = fin_at(b, 0, l, dt);
        b.fin[1][l] = fin_at(b, 1, l, dt);
    }
}

/// Draws a new episode for lane `l` and writes its first observation and info.
fn reset_lane(
    sh: &Shared<'_>,
    b: &mut Block,
    w: &mut [f64],
    l: usize,
    slot: &mut Slot,
    row: &mut [f32],
    seed: Option<u64>,
) {
    match seed {
        Some(s) => {
            slot.rng = ChaCha8Rng::seed_from_u64(s);
            slot.seeded = true;
        }
        None if !slot.seeded => {
            slot.rng = ChaCha8Rng::try_from_rng(&mut rand::rngs::SysRng)
                .unwrap_or_else(|_| ChaCha8Rng::seed_from_u64(entropy_fallback()));
            slot.seeded = true;
        }
        None => {}
    }
    let st = &sh.statics[slot.cfg];
    let c = &st.cfg;
    let rng = &mut slot.rng;

    // Draw order is part of the reproducibility contract: keep it.
    let speed_kn = c.ship.speed_kn.sample(rng);
    let ss = c.waves.sea_state.map(|s| s.sample(rng));
    let mut hs = c.waves.hs_m.sample(rng);
    let mut t0 = c.waves.t0_s.sample(rng);
    if let Some((h, t)) = ss.and_then(sea_state_params) {
        hs = h;
        t0 = t;
    }
    let heading_deg = c.waves.heading_deg.sample(rng);
    let slope_factor = c.waves.slope_factor.sample(rng);
    let gamma = c.waves.jonswap_gamma.sample(rng);
    let roll0 = c.initial.roll_rad.sample(rng);
    let rate0 = c.initial.roll_rate_rad_s.sample(rng);
    let unc_amp = c.uncertainty.amplitude_rad_s2.sample(rng);
    let spread = c.uncertainty.hull_spread;
    let mut factors = [1.0; 6];
    for f in &mut factors {
        let u: f64 = rng.random();
        *f = 1.0 + spread * (2.0 * u - 1.0);
    }
    let speed = speed_kn * KNOT_M_S;
    slot.ep = EpisodeParams {
        speed_kn,
        speed_m_s: speed,
        sea_state: ss.unwrap_or(0),
        hs_m: hs,
        t0_s: t0,
        heading_deg,
        slope_factor,
        jonswap_gamma: gamma,
        initial_roll_rad: roll0,
        initial_roll_rate_rad_s: rate0,
        uncertainty_amplitude_rad_s2: unc_amp,
        hull_factors: factors,
    };

    // Hull, fins.
    let hull: [f64; 6] = std::array::from_fn(|i| st.hull[i] * factors[i]);
    b.inv_i[l] = 1.0 / hull[0];
    b.b1[l] = hull[1];
    b.b2[l] = hull[2];
    b.c1[l] = hull[3];
    b.c2[l] = hull[4];
    b.c3[l] = hull[5];
    b.gain[l] = st.pair_coef * speed * speed;
    b.lv[l] = st.arm / speed;
    b.stall[l] = st.stall;
    b.unlimited[l] = st.rate.is_infinite();
    b.rate_lim[l] = if st.rate.is_finite() { st.rate } else { 0.0 };

    // Waves: phasors z_i = A_i e^{iε_i}, rotated by e^{iω_e h/2} per half substep.
    let k = sh.components;
    let h = st.dt / st.substeps as f64;
    let draw = WaveDraw {
        sea: SeaParams {
            spectrum: c.waves.spectrum,
            hs_m: hs,
            t0_s: t0,
            gamma,
        },
        heading_rad: heading_deg.to_radians(),
        speed_m_s: speed,
        slope_factor,
        omega_min_factor: c.waves.omega_min_factor,
        omega_max_factor: c.waves.omega_max_factor,
        g: st.g,
    };
    let mut alpha = 0.0;
    slot.components.resize(
        k,
        WaveComponent {
            omega: 0.0,
            omega_e: 0.0,
            slope_amp: 0.0,
            phase: 0.0,
        },
    );
    for i in 0..k {
        let u_f: f64 = rng.random();
        let u_p: f64 = rng.random();
        let mut comp = draw.component(i, k, u_f, u_p);
        if c.waves.spectrum == Spectrum::None {
            comp.slope_amp = 0.0;
        }
        slot.components[i] = comp;
        let amp = comp.slope_amp;
        let (sp, cp) = comp.phase.sin_cos();
        let (sr, cr) = (comp.omega_e * 0.5 * h).sin_cos();
        w[i * L + l] = amp * cp;
        w[k * L + i * L + l] = amp * sp;
        w[2 * k * L + i * L + l] = cr;
        w[3 * k * L + i * L + l] = sr;
        alpha += amp * sp;
    }
    b.alpha[l] = alpha;
    let (su, cu) = (c.uncertainty.frequency_rad_s * 0.5 * h).sin_cos();
    b.unc_re[l] = unc_amp;
    b.unc_im[l] = 0.0;
    b.unc_rot_re[l] = cu;
    b.unc_rot_im[l] = su;
    b.unc[l] = 0.0;

    // State.
    b.roll[l] = roll0;
    b.rate[l] = rate0;
    b.proll[l] = roll0;
    b.prate[l] = rate0;
    for p in 0..2 {
        b.fin[p][l] = 0.0;
        b.fin_prev[p][l] = 0.0;
        b.cmd[p][l] = 0.0;
    }
    slot.step = 0;
    slot.time_s = 0.0;
    slot.acc = Accum::default();
    slot.ended = false;
    slot.started = true;
    slot.was_reset = true;
    slot.next_sched = 0;
    slot.encounter = None;
    if let Some((e, next)) = st.obstacles.next(rng, 0.0, 0) {
        slot.encounter = Some(e);
        slot.next_sched = next;
    }
    slot.info = StepInfo::default();
    finish_observation(st, b, l, slot, row, 0.0);
}

fn entropy_fallback() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    h.finish()
}

/// Book-keeping after the integration of one lane.
fn post_lane(
    sh: &Shared<'_>,
    b: &mut Block,
    w: &mut [f64],
    l: usize,
    slot: &mut Slot,
    row: &mut [f32],
    env: usize,
) -> Result<(), EnvError> {
    let st = &sh.statics[slot.cfg];
    let c = &st.cfg;
    let t_old = slot.time_s;
    slot.step += 1;
    let t = slot.step as f64 * st.dt;
    slot.time_s = t;
    let (roll, rate, proll, prate) = (b.roll[l], b.rate[l], b.proll[l], b.prate[l]);
    if !(roll.is_finite() && rate.is_finite() && proll.is_finite() && prate.is_finite()) {
        slot.ended = true;
        slot.terminated = true;
        slot.truncated = false;
        slot.reward = 0.0;
        return Err(EnvError::NonFiniteState {
            env,
            time_s: t,
            roll_rad: roll,
        });
    }

    // Violation at every substep end while the obstacle is at its fin.
    let mut violation: f64 = 0.0;
    if let Some(e) = &slot.encounter {
        let h = st.dt / st.substeps as f64;
        let geo = st.obstacles.geometry();
        for j in 1..=st.substeps {
            let tau = if j == st.substeps {
                st.dt
            } else {
                h * j as f64
            };
            if e.active_at(t_old + tau) {
                let own = own_angle(fin_at(b, e.pair(), l, tau), e.starboard());
                violation = violation.max(-geo.clearance(e.center_m, e.radius_m, own));
            }
        }
    }

    // Reward.
    let r = &c.reward;
    let mut reward = -r.roll_weight * (roll / r.roll_ref_rad).powi(2);
    let mut travel = 0.0;
    let mut rate_term = 0.0;
    for p in 0..2 {
        let d = b.fin[p][l] - b.fin_prev[p][l];
        travel += d.abs();
        rate_term += (d / st.max_angle).powi(2);
    }
    reward -= r.fin_rate_weight * rate_term;
    let capsized = roll.abs() > st.capsize_rad;
    let contact = violation > 0.0;
    match c.constraint.mode {
        ConstraintMode::Project => {}
        ConstraintMode::Penalize => reward -= c.constraint.penalty * violation,
        ConstraintMode::Terminate => {
            if contact {
                reward -= c.constraint.penalty;
            }
        }
    }
    if capsized {
        reward -= r.capsize_penalty;
    }
    let terminated = capsized || (contact && c.constraint.mode == ConstraintMode::Terminate);
    let truncated = !terminated && slot.step >= st.max_steps;

    // Statistics.
    let acc = &mut slot.acc;
    if t > c.sim.warmup_s {
        acc.roll.push(roll);
        acc.passive.push(proll);
        acc.max_abs_roll = acc.max_abs_roll.max(roll.abs());
    }
    acc.all_roll.push(roll);
    acc.all_passive.push(proll);
    acc.all_max_abs_roll = acc.all_max_abs_roll.max(roll.abs());
    acc.ret += reward;
    if contact {
        acc.violation_steps += 1;
    }
    acc.max_violation = acc.max_violation.max(violation);
    if slot.info.clipped[0] || slot.info.clipped[1] {
        acc.clipped_steps += 1;
    }
    acc.travel += travel;

    // Next encounter once the current one is over.
    while let Some(e) = slot.encounter {
        if !e.over_at(t) {
            break;
        }
        slot.encounter = None;
        if let Some((ne, next)) = st.obstacles.next(&mut slot.rng, e.end_s, slot.next_sched) {
            slot.encounter = Some(ne);
            slot.next_sched = next;
        }
    }

    slot.reward = reward;
    slot.terminated = terminated;
    slot.truncated = truncated;
    slot.info.violation_m = violation;
    finish_observation(st, b, l, slot, row, t);
    if terminated || truncated {
        let a = &slot.acc;
        let (roll_m, passive_m, max_abs) = if a.roll.n > 0 {
            (a.roll, a.passive, a.max_abs_roll)
        } else {
            (a.all_roll, a.all_passive, a.all_max_abs_roll)
        };
        let sp = passive_m.std();
        slot.info.episode = Some(EpisodeStats {
            roll_reduction: if sp > 0.0 {
                1.0 - roll_m.std() / sp
            } else if roll_m.std() == 0.0 {
                0.0
            } else {
                f64::NEG_INFINITY
            },
            roll_rms_rad: roll_m.rms(),
            roll_std_rad: roll_m.std(),
            passive_roll_rms_rad: passive_m.rms(),
            passive_roll_std_rad: sp,
            max_abs_roll_rad: max_abs,
            length: slot.step,
            episode_return: a.ret,
            violation_steps: a.violation_steps,
            max_violation_m: a.max_violation,
            clipped_steps: a.clipped_steps,
            fin_travel_rad: a.travel,
        });
        slot.ended = true;
        if sh.mode == AutoresetMode::SameStep {
            slot.final_obs.copy_from_slice(row);
            slot.final_info = slot.info;
            reset_lane(sh, b, w, l, slot, row, None);
            slot.has_final = true;
        }
    }
    Ok(())
}

/// Shield intervals, info and observation of lane `l` at time `t`.
fn finish_observation(
    st: &EnvStatic,
    b: &Block,
    l: usize,
    slot: &mut Slot,
    row: &mut [f32],
    t: f64,
) {
    let m = st.max_angle;
    let mut allowed = [(-m, m); 2];
    let info = &mut slot.info;
    info.obstacle_active = false;
    info.obstacle_warning = false;
    info.obstacle_radius_m = 0.0;
    info.obstacle_center_m = [0.0; 3];
    info.obstacle_fin = -1;
    info.obstacle_fin_angle_rad = 0.0;
    info.clearance_m = f64::INFINITY;
    let mut tte = st.horizon;
    if let Some(e) = &slot.encounter {
        let active = e.active_at(t);
        let warning = e.warning_at(t);
        if active || warning {
            allowed[e.pair()] = e.shield_interval(t, st.dt, st.rate, m);
            let own = own_angle(b.fin[e.pair()][l], e.starboard());
            info.obstacle_active = active;
            info.obstacle_warning = warning;
            info.obstacle_radius_m = e.radius_m;
            info.obstacle_center_m = e.center_m;
            info.obstacle_fin = e.fin as i8;
            info.obstacle_fin_angle_rad = own;
            info.clearance_m = st
                .obstacles
                .geometry()
                .clearance(e.center_m, e.radius_m, own);
            tte = if active {
                0.0
            } else {
                (e.start_s - t).clamp(0.0, st.horizon)
            };
        }
    }
    slot.allowed = allowed;
    info.time_s = t;
    info.roll_rad = b.roll[l];
    info.roll_rate_rad_s = b.rate[l];
    info.passive_roll_rad = b.proll[l];
    info.passive_roll_rate_rad_s = b.prate[l];
    info.wave_moment_nm = -b.c1[l] * b.alpha[l];
    info.fin_angle_rad = [b.fin[0][l], b.fin[1][l]];
    if slot.step == 0 {
        info.fin_command_rad = [0.0; 2];
        info.clipped = [false; 2];
        info.violation_m = 0.0;
    }
    info.episode = None;
    let vals = [
        b.roll[l],
        b.rate[l],
        b.fin[0][l],
        b.fin[1][l],
        allowed[0].0,
        allowed[0].1,
        allowed[1].0,
        allowed[1].1,
        tte,
        if info.obstacle_active { 1.0 } else { 0.0 },
        slot.ep.speed_m_s,
    ];
    for (i, (o, v)) in row.iter_mut().zip(vals).enumerate() {
        *o = (v as f32).clamp(st.obs_low[i], st.obs_high[i]);
    }
}
