//! The batch engine: N environments stepped together.
//!
//! # Layout
//! The integrator state lives in [`LANES`]-wide blocks (struct of arrays inside a block, so
//! the RK4 and the wave recursion vectorise across envs; see [`crate::kernel`]); batches of
//! fewer than 8 envs use blocks of one env. Per env, the state touched at every step (shield
//! interval, encounter, statistics, outputs) is kept apart from the state touched at resets
//! (RNG, drawn parameters, final observation), and the info is computed on demand from the
//! state. Unused lanes of the last block hold an inert state. Every env's arithmetic is
//! independent of its lane, its block, the instruction set and the thread that runs it, so
//! results are bit-identical for any batch size, batch split, SIMD level and thread count.
//!
//! # Threads
//! From [`MIN_PARALLEL_ENVS`] envs on, with more than one thread, the batch is cut into one
//! contiguous part per thread; the calling thread steps the first part and rayon workers the
//! others.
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

use crate::config::{sea_state_params, Config, ConstraintMode, Spectrum, KNOT_M_S};
use crate::error::EnvError;
use crate::geometry::own_angle;
use crate::kernel::{fin_at, integrate, Block, Simd};
use crate::obstacles::{Encounter, ObstacleModel};
use crate::waves::{SeaParams, WaveComponent, WaveDraw};

/// Envs per block (SIMD lanes of the integrator) in batches of 8 envs or more; smaller
/// batches use blocks of one env.
pub const LANES: usize = 8;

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
    /// Lower end of the front pair's allowed interval for the next command, rad (narrowed by
    /// [`super::OBS_INTERVAL_MARGIN_RAD`] at an obstacle's end).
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

/// How much the observed allowed interval is narrower than the shield's at the ends an
/// obstacle sets, rad (1e-6 rad = 0.00006°: float32 rounding of the observation and of the
/// action is ~1e-8 rad).
pub const OBS_INTERVAL_MARGIN_RAD: f64 = 1e-6;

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
    /// Whether the shield projects commands (`project` mode).
    project: bool,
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
            project: cfg.constraint.mode == ConstraintMode::Project,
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

/// Running sums of a signal (the shifted-data algorithm: sums of x − x₀ with x₀ the first
/// sample, so no cancellation for a large mean and no division per sample).
#[derive(Clone, Copy, Debug, Default)]
struct Moments {
    n: u64,
    shift: f64,
    sum: f64,
    sum_d2: f64,
    sumsq: f64,
}

impl Moments {
    #[inline]
    fn push(&mut self, x: f64) {
        if self.n == 0 {
            self.shift = x;
        }
        self.n += 1;
        let d = x - self.shift;
        self.sum += d;
        self.sum_d2 += d * d;
        self.sumsq += x * x;
    }
    /// The samples pushed after the snapshot `pre` was taken.
    fn since(&self, pre: &Moments) -> Moments {
        Moments {
            n: self.n - pre.n,
            shift: self.shift,
            sum: self.sum - pre.sum,
            sum_d2: self.sum_d2 - pre.sum_d2,
            sumsq: self.sumsq - pre.sumsq,
        }
    }
    fn std(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            let n = self.n as f64;
            let m = self.sum / n;
            (self.sum_d2 / n - m * m).max(0.0).sqrt()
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

/// Episode statistics being accumulated.
#[derive(Clone, Copy, Debug, Default)]
struct Accum {
    /// Whole episode.
    roll: Moments,
    passive: Moments,
    /// Snapshot at the end of the warm-up (empty until then).
    pre_roll: Moments,
    pre_passive: Moments,
    warm_done: bool,
    /// Largest |roll| after the warm-up, and over the whole episode.
    max_abs_roll: f64,
    all_max_abs_roll: f64,
    ret: f64,
    violation_steps: u64,
    max_violation: f64,
    clipped_steps: u64,
    travel: f64,
}

impl Accum {
    fn stats(&self, length: u64) -> EpisodeStats {
        let (roll_m, passive_m, max_abs) = if self.warm_done && self.roll.n > self.pre_roll.n {
            (
                self.roll.since(&self.pre_roll),
                self.passive.since(&self.pre_passive),
                self.max_abs_roll,
            )
        } else {
            (self.roll, self.passive, self.all_max_abs_roll)
        };
        let sp = passive_m.std();
        EpisodeStats {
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
            length,
            episode_return: self.ret,
            violation_steps: self.violation_steps,
            max_violation_m: self.max_violation,
            clipped_steps: self.clipped_steps,
            fin_travel_rad: self.travel,
        }
    }
}

/// Per-env state touched at every step (kept small: the batch streams through it).
#[derive(Clone, Debug)]
struct Hot {
    cfg: u32,
    next_sched: u32,
    step: u64,
    started: bool,
    ended: bool,
    // Outputs of the last call.
    was_reset: bool,
    has_final: bool,
    terminated: bool,
    truncated: bool,
    clipped: [bool; 2],
    reward: f64,
    violation: f64,
    /// Commands after clipping and the shield, rad.
    cmd: [f64; 2],
    /// Shield interval of each pair for the next command, rad.
    allowed: [(f64, f64); 2],
    encounter: Option<Encounter>,
    acc: Accum,
}

impl Hot {
    fn new(cfg: usize) -> Self {
        Hot {
            cfg: cfg as u32,
            next_sched: 0,
            step: 0,
            started: false,
            ended: false,
            was_reset: false,
            has_final: false,
            terminated: false,
            truncated: false,
            clipped: [false; 2],
            reward: 0.0,
            violation: 0.0,
            cmd: [0.0; 2],
            allowed: [(0.0, 0.0); 2],
            encounter: None,
            acc: Accum::default(),
        }
    }
}

/// Per-env state touched at resets and episode ends only.
#[derive(Clone, Debug)]
struct Cold {
    rng: ChaCha8Rng,
    seeded: bool,
    ep: EpisodeParams,
    /// The episode's wave components (overwritten at every reset, never reallocated).
    components: Vec<WaveComponent>,
    final_obs: [f32; OBS_DIM],
    final_info: StepInfo,
}

impl Cold {
    fn new() -> Self {
        Cold {
            rng: ChaCha8Rng::seed_from_u64(0),
            seeded: false,
            ep: EpisodeParams::default(),
            components: Vec::new(),
            final_obs: [0.0; OBS_DIM],
            final_info: StepInfo::default(),
        }
    }
}

/// N environments in one batch (see the module docs).
pub struct BatchEnv {
    n: usize,
    statics: Vec<EnvStatic>,
    engine: Engine,
    hot: Vec<Hot>,
    cold: Vec<Cold>,
    obs: Vec<f32>,
    mode: AutoresetMode,
    components: usize,
    simd: Simd,
    threads: usize,
    pool: Option<rayon::ThreadPool>,
    /// One result per part of a parallel step (allocated with the pool, not per step).
    parts: Vec<PartResult>,
    /// Moving average of how late the workers start, in envs (see `step_lanes`).
    lateness: f64,
    started: bool,
}

/// Below this many envs a batch is stepped on the calling thread (the hand-off to the
/// worker threads costs more than it saves).
pub const MIN_PARALLEL_ENVS: usize = 512;

/// Everything a lane function needs that is shared by the batch.
#[derive(Clone, Copy)]
struct Shared<'a> {
    statics: &'a [EnvStatic],
    mode: AutoresetMode,
    components: usize,
    simd: Simd,
}

/// The integrator state, in blocks of `L` envs.
struct Lanes<const L: usize> {
    blocks: Vec<Block<L>>,
    /// Wave phasors, per block: re, im, rotation re, rotation im (`components × L` each).
    waves: Vec<f64>,
}

impl<const L: usize> Lanes<L> {
    fn new(n: usize, components: usize) -> Self {
        let nblocks = n.div_ceil(L);
        let mut waves = vec![0.0; nblocks * 4 * components * L];
        // Inert rotation (1 + 0i) everywhere.
        for b in 0..nblocks {
            let base = b * 4 * components * L;
            for v in &mut waves[base + 2 * components * L..base + 3 * components * L] {
                *v = 1.0;
            }
        }
        Lanes {
            blocks: vec![Block::inert(); nblocks],
            waves,
        }
    }

    fn lane(&self, i: usize) -> (&Block<L>, usize) {
        (&self.blocks[i / L], i % L)
    }
}

/// Blocks of one env for small batches (no wasted lanes), of [`LANES`] otherwise.
enum Engine {
    One(Lanes<1>),
    Wide(Lanes<LANES>),
}

impl BatchEnv {
    /// `num_envs` envs sharing one validated config.
    pub fn new(
        num_envs: usize,
        config: &Config,
        mode: AutoresetMode,
        num_threads: usize,
    ) -> Result<Self, EnvError> {
        if num_envs == 0 {
            return Err(EnvError::Length {
                argument: "num_envs",
                expected: 1,
                got: 0,
            });
        }
        let configs = vec![config.clone(); num_envs];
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
        // Share statics between identical configs (consecutive duplicates are the rule).
        let mut statics: Vec<EnvStatic> = Vec::new();
        let mut hot = Vec::with_capacity(configs.len());
        for (k, c) in configs.iter().enumerate() {
            let idx = if k > 0 && configs[k - 1] == *c {
                hot.last().map_or(0, |h: &Hot| h.cfg as usize)
            } else {
                match statics.iter().position(|s| &s.cfg == c) {
                    Some(i) => i,
                    None => {
                        statics.push(EnvStatic::new(c));
                        statics.len() - 1
                    }
                }
            };
            hot.push(Hot::new(idx));
        }
        let n = configs.len();
        let components = c0.waves.components as usize;
        let engine = if n < LANES {
            Engine::One(Lanes::new(n, components))
        } else {
            Engine::Wide(Lanes::new(n, components))
        };
        let mut env = BatchEnv {
            n,
            statics,
            engine,
            hot,
            cold: (0..n).map(|_| Cold::new()).collect(),
            obs: vec![0.0; n * OBS_DIM],
            mode,
            components,
            simd: Simd::detect(),
            threads: 1,
            pool: None,
            parts: Vec::new(),
            lateness: 0.0,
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
        // The calling thread steps one part of the batch itself: the pool holds the others.
        self.pool = if threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads - 1)
                    .thread_name(|i| format!("finstab-{i}"))
                    .build()
                    .map_err(|e| EnvError::ThreadPool(e.to_string()))?,
            )
        } else {
            None
        };
        self.threads = threads;
        self.parts = vec![PartResult::default(); threads];
        self.lateness = 0.0;
        Ok(())
    }

    /// The kernel's instruction-set level (detected at construction).
    pub fn simd(&self) -> Simd {
        self.simd
    }

    /// Chooses the kernel's instruction-set level; it must be one of [`Simd::available`].
    /// Results do not depend on it (tested).
    pub fn set_simd(&mut self, simd: Simd) -> Result<(), EnvError> {
        if !Simd::available().contains(&simd) {
            return Err(EnvError::ThreadPool(format!(
                "{simd:?} is not supported by this CPU"
            )));
        }
        self.simd = simd;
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

    fn st(&self, i: usize) -> &EnvStatic {
        &self.statics[self.hot[i].cfg as usize]
    }

    /// The config of env `i`.
    pub fn config(&self, i: usize) -> &Config {
        &self.st(i).cfg
    }

    /// Observation-space bounds (shared by all envs).
    pub fn observation_bounds(&self) -> ([f32; OBS_DIM], [f32; OBS_DIM]) {
        (self.statics[0].obs_low, self.statics[0].obs_high)
    }

    /// Episode length in steps (truncation).
    pub fn max_episode_steps(&self) -> u64 {
        self.statics[0].max_steps
    }

    fn shared(
        statics: &[EnvStatic],
        mode: AutoresetMode,
        components: usize,
        simd: Simd,
    ) -> Shared<'_> {
        Shared {
            statics,
            mode,
            components,
            simd,
        }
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
        let sh = Self::shared(&self.statics, self.mode, self.components, self.simd);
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
            let (hot, cold) = (&mut self.hot[i], &mut self.cold[i]);
            let row = &mut self.obs[i * OBS_DIM..(i + 1) * OBS_DIM];
            match &mut self.engine {
                Engine::One(lanes) => reset_in(&sh, lanes, i, hot, cold, row, seed),
                Engine::Wide(lanes) => reset_in(&sh, lanes, i, hot, cold, row, seed),
            }
            hot.reward = 0.0;
            hot.terminated = false;
            hot.truncated = false;
            hot.has_final = false;
        }
        self.started = self.hot.iter().all(|s| s.started);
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
            if let Some(i) = self.hot.iter().position(|s| s.ended) {
                return Err(EnvError::EpisodeEnded { env: i });
            }
        }
        let sh = Self::shared(&self.statics, self.mode, self.components, self.simd);
        let pool = if self.n >= MIN_PARALLEL_ENVS {
            self.pool.as_ref()
        } else {
            None
        };
        let (hot, cold, obs) = (&mut self.hot, &mut self.cold, &mut self.obs);
        let parts = &mut self.parts[..];
        let late = &mut self.lateness;
        match &mut self.engine {
            Engine::One(l) => step_lanes(&sh, l, hot, cold, obs, actions, pool, parts, late),
            Engine::Wide(l) => step_lanes(&sh, l, hot, cold, obs, actions, pool, parts, late),
        }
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
        self.hot[i].reward
    }

    /// Whether env `i` terminated in the last step.
    pub fn terminated(&self, i: usize) -> bool {
        self.hot[i].terminated
    }

    /// Whether env `i` was truncated in the last step.
    pub fn truncated(&self, i: usize) -> bool {
        self.hot[i].truncated
    }

    /// Whether env `i` was reset by the last call (by `reset`, or by an autoreset in `step`:
    /// its observation and info are then those of the new episode).
    pub fn was_reset(&self, i: usize) -> bool {
        self.hot[i].was_reset
    }

    /// Info of env `i` for the last call (computed from the env's state on demand).
    pub fn info(&self, i: usize) -> StepInfo {
        let st = self.st(i);
        match &self.engine {
            Engine::One(lanes) => {
                let (b, l) = lanes.lane(i);
                compute_info(st, b, l, &self.hot[i])
            }
            Engine::Wide(lanes) => {
                let (b, l) = lanes.lane(i);
                compute_info(st, b, l, &self.hot[i])
            }
        }
    }

    /// `SameStep` mode: the final observation and info of env `i` if its episode ended in the
    /// last step.
    pub fn final_step(&self, i: usize) -> Option<(&[f32], &StepInfo)> {
        let c = &self.cold[i];
        self.hot[i]
            .has_final
            .then_some((&c.final_obs[..], &c.final_info))
    }

    /// Whether env `i` has ended and awaits a reset (`NextStep`: it will reset on the next
    /// step; `Disabled`: it must be reset by mask).
    pub fn needs_reset(&self, i: usize) -> bool {
        self.hot[i].ended
    }

    /// The drawn parameters of env `i`'s current episode.
    pub fn episode_params(&self, i: usize) -> &EpisodeParams {
        &self.cold[i].ep
    }

    /// Time of env `i`, s.
    pub fn time_s(&self, i: usize) -> f64 {
        self.hot[i].step as f64 * self.st(i).dt
    }

    /// Steps of env `i`'s current episode.
    pub fn elapsed_steps(&self, i: usize) -> u64 {
        self.hot[i].step
    }

    /// The wave components of env `i`'s current episode: α_m(t) = Σ slope_amp·sin(ω_e t + phase)
    /// (see [`crate::waves::slope_at`]).
    pub fn wave_components(&self, i: usize) -> &[WaveComponent] {
        &self.cold[i].components
    }

    /// The allowed pair-angle intervals [front, rear] the shield enforces on env `i`'s next
    /// command, rad (exact; the observation reports them narrowed by
    /// [`OBS_INTERVAL_MARGIN_RAD`] at obstacle-set ends).
    pub fn allowed_intervals(&self, i: usize) -> [(f64, f64); 2] {
        self.hot[i].allowed
    }

    /// Whether env `i` has been reset at least once.
    pub fn env_started(&self, i: usize) -> bool {
        self.hot[i].started
    }

    /// Worker threads of the batch's pool (the calling thread excluded), if any.
    #[cfg(feature = "render")]
    pub(crate) fn pool(&self) -> Option<&rayon::ThreadPool> {
        self.pool.as_ref()
    }

    /// The current or next encounter of env `i`, if one has been drawn.
    pub fn encounter(&self, i: usize) -> Option<&Encounter> {
        self.hot[i].encounter.as_ref()
    }
}

/// Resets env `i` of a block engine.
fn reset_in<const L: usize>(
    sh: &Shared<'_>,
    lanes: &mut Lanes<L>,
    i: usize,
    hot: &mut Hot,
    cold: &mut Cold,
    row: &mut [f32],
    seed: Option<u64>,
) {
    let wlen = 4 * sh.components * L;
    let (bi, l) = (i / L, i % L);
    reset_lane(
        sh,
        &mut lanes.blocks[bi],
        &mut lanes.waves[bi * wlen..(bi + 1) * wlen],
        l,
        hot,
        cold,
        row,
        seed,
    );
}

/// Steps every env of a block engine. With a pool, the batch is cut into one contiguous part
/// per thread: the calling thread steps the first part itself while the pool's workers step
/// the others (one hand-off per worker and step; the caller is never idle). A worker that was
/// asleep starts late (waking a thread costs tens of µs on a VM), so the caller's part is
/// made larger by the workers' measured lateness, in envs (`lateness`, a moving average).
/// The split only decides which thread computes which env: results do not depend on it.
#[allow(clippy::too_many_arguments)]
fn step_lanes<const L: usize>(
    sh: &Shared<'_>,
    lanes: &mut Lanes<L>,
    hot: &mut [Hot],
    cold: &mut [Cold],
    obs: &mut [f32],
    actions: &[f64],
    pool: Option<&rayon::ThreadPool>,
    parts: &mut [PartResult],
    lateness: &mut f64,
) -> Result<(), EnvError> {
    let wlen = 4 * sh.components * L;
    let Some(pool) = pool else {
        return step_chunk(
            sh,
            0,
            &mut lanes.blocks,
            hot,
            cold,
            &mut lanes.waves,
            obs,
            actions,
        );
    };
    let nblocks = lanes.blocks.len();
    let t = parts.len().max(1);
    // Blocks of the caller's part and of each worker's.
    let shift = (*lateness / L as f64).round() as usize;
    let caller = ((nblocks + (t - 1) * shift).div_ceil(t)).clamp(1, nblocks);
    let worker = (nblocks - caller).div_ceil(t - 1).max(1);
    for p in parts.iter_mut() {
        *p = PartResult::default();
    }
    let t0 = std::time::Instant::now();
    let mut caller_time = 0.0;
    let mut caller_envs = 0usize;
    pool.in_place_scope(|scope| {
        let (mut b, mut h, mut c, mut w, mut o, mut a) = (
            &mut lanes.blocks[..],
            hot,
            cold,
            &mut lanes.waves[..],
            obs,
            actions,
        );
        let mut res = &mut parts[..];
        let mut env0 = 0;
        let mut mine = None;
        while !b.is_empty() && !res.is_empty() {
            let nb = if mine.is_none() { caller } else { worker }.min(b.len());
            let ne = (nb * L).min(h.len());
            let (b0, b1) = b.split_at_mut(nb);
            let (h0, h1) = h.split_at_mut(ne);
            let (c0, c1) = c.split_at_mut(ne);
            let (w0, w1) = w.split_at_mut(nb * wlen);
            let (o0, o1) = o.split_at_mut(ne * OBS_DIM);
            let (a0, a1) = a.split_at(ne * ACT_DIM);
            let (r0, r1) = res.split_first_mut().expect("non-empty");
            if mine.is_none() {
                mine = Some((env0, b0, h0, c0, w0, o0, a0, r0));
            } else {
                scope.spawn(move |_| {
                    r0.start_s = t0.elapsed().as_secs_f64();
                    r0.used = true;
                    r0.result = step_chunk(sh, env0, b0, h0, c0, w0, o0, a0);
                });
            }
            env0 += ne;
            (b, h, c, w, o, a, res) = (b1, h1, c1, w1, o1, a1, r1);
        }
        if let Some((e, b, h, c, w, o, a, r)) = mine {
            let s = std::time::Instant::now();
            r.used = true;
            r.result = step_chunk(sh, e, b, h, c, w, o, a);
            caller_time = s.elapsed().as_secs_f64();
            caller_envs = h.len();
        }
    });
    // Update the lateness estimate (in envs of the caller's measured speed).
    let late: Vec<f64> = parts
        .iter()
        .skip(1)
        .filter(|p| p.used)
        .map(|p| p.start_s)
        .collect();
    if !late.is_empty() && caller_envs > 0 && caller_time > 0.0 {
        let per_env = caller_time / caller_envs as f64;
        let mean = late.iter().sum::<f64>() / late.len() as f64;
        let target = (mean / per_env).min(hot_len_cap(nblocks * L, t));
        *lateness = 0.8 * *lateness + 0.2 * target;
    }
    // The first error in env order (the parts are in env order).
    parts
        .iter()
        .find(|r| r.result.is_err())
        .map_or(Ok(()), |r| r.result.clone())
}

/// The largest lateness worth compensating: the caller never takes more than all but one
/// block per worker.
fn hot_len_cap(n: usize, threads: usize) -> f64 {
    (n as f64) * (threads as f64 - 1.0) / threads as f64
}

/// The outcome of one part of a parallel step.
#[derive(Clone, Debug)]
struct PartResult {
    result: Result<(), EnvError>,
    /// When the part started, s after the step began (the caller's is 0).
    start_s: f64,
    used: bool,
}

impl Default for PartResult {
    fn default() -> Self {
        PartResult {
            result: Ok(()),
            start_s: 0.0,
            used: false,
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn step_chunk<const L: usize>(
    sh: &Shared<'_>,
    first_env: usize,
    blocks: &mut [Block<L>],
    hot: &mut [Hot],
    cold: &mut [Cold],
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
        let hi = (lo + L).min(hot.len());
        let lane_hot = &mut hot[lo..hi];
        let w = &mut waves[bi * wlen..(bi + 1) * wlen];
        let mut pending = [false; L];
        for (l, h) in lane_hot.iter_mut().enumerate() {
            h.was_reset = false;
            h.has_final = false;
            if h.ended && sh.mode == AutoresetMode::NextStep {
                pending[l] = true;
                continue;
            }
            let st = &sh.statics[h.cfg as usize];
            let k = (lo + l) * ACT_DIM;
            let project = st.project;
            for p in 0..2 {
                let a = actions[k + p];
                let ac = a.clamp(-1.0, 1.0);
                let raw = ac * st.max_angle;
                let cmd = if project {
                    raw.clamp(h.allowed[p].0, h.allowed[p].1)
                } else {
                    raw
                };
                block.cmd[p][l] = cmd;
                h.clipped[p] = ac != a || cmd != raw;
                h.cmd[p] = cmd;
            }
        }
        block.fin_prev = block.fin;
        integrate(sh.simd, block, w, sh.components, substeps, dt);
        for (l, h) in lane_hot.iter_mut().enumerate() {
            let env = first_env + lo + l;
            let c = &mut cold[lo + l];
            let row = &mut obs[(lo + l) * OBS_DIM..(lo + l + 1) * OBS_DIM];
            if pending[l] {
                reset_lane(sh, block, w, l, h, c, row, None);
                h.reward = 0.0;
                h.terminated = false;
                h.truncated = false;
                continue;
            }
            if let Err(e) = post_lane(sh, block, w, l, h, c, row, env) {
                if result.is_ok() {
                    result = Err(e);
                }
            }
        }
    }
    result
}

/// Draws a new episode for lane `l` and writes its first observation and info.
#[allow(clippy::too_many_arguments)]
fn reset_lane<const L: usize>(
    sh: &Shared<'_>,
    b: &mut Block<L>,
    w: &mut [f64],
    l: usize,
    hot: &mut Hot,
    cold: &mut Cold,
    row: &mut [f32],
    seed: Option<u64>,
) {
    match seed {
        Some(s) => {
            cold.rng = ChaCha8Rng::seed_from_u64(s);
            cold.seeded = true;
        }
        None if !cold.seeded => {
            cold.rng = ChaCha8Rng::try_from_rng(&mut rand::rngs::SysRng)
                .unwrap_or_else(|_| ChaCha8Rng::seed_from_u64(entropy_fallback()));
            cold.seeded = true;
        }
        None => {}
    }
    let st = &sh.statics[hot.cfg as usize];
    let c = &st.cfg;
    let rng = &mut cold.rng;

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
    cold.ep = EpisodeParams {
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
    b.speed[l] = speed;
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
    cold.components.resize(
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
        cold.components[i] = comp;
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
    hot.step = 0;
    hot.acc = Accum::default();
    hot.ended = false;
    hot.started = true;
    hot.was_reset = true;
    hot.next_sched = 0;
    hot.encounter = None;
    hot.clipped = [false; 2];
    hot.cmd = [0.0; 2];
    hot.violation = 0.0;
    if let Some((e, next)) = st.obstacles.next(rng, 0.0, 0) {
        hot.encounter = Some(e);
        hot.next_sched = next as u32;
    }
    finish_observation(st, b, l, hot, row, 0.0);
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
#[allow(clippy::too_many_arguments)]
fn post_lane<const L: usize>(
    sh: &Shared<'_>,
    b: &mut Block<L>,
    w: &mut [f64],
    l: usize,
    hot: &mut Hot,
    cold: &mut Cold,
    row: &mut [f32],
    env: usize,
) -> Result<(), EnvError> {
    let st = &sh.statics[hot.cfg as usize];
    let c = &st.cfg;
    let t_old = hot.step as f64 * st.dt;
    hot.step += 1;
    let t = hot.step as f64 * st.dt;
    let (roll, rate, proll, prate) = (b.roll[l], b.rate[l], b.proll[l], b.prate[l]);
    if !(roll.is_finite() && rate.is_finite() && proll.is_finite() && prate.is_finite()) {
        hot.ended = true;
        hot.terminated = true;
        hot.truncated = false;
        hot.reward = 0.0;
        return Err(EnvError::NonFiniteState {
            env,
            time_s: t,
            roll_rad: roll,
        });
    }

    // Violation at every substep end while the obstacle is at its fin.
    let mut violation: f64 = 0.0;
    if let Some(e) = &hot.encounter {
        if e.end_s > t_old && e.start_s <= t {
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
    }

    // Reward.
    let r = &c.reward;
    let q = roll / r.roll_ref_rad;
    let mut reward = -r.roll_weight * (q * q);
    let mut travel = 0.0;
    let mut rate_term = 0.0;
    for p in 0..2 {
        let d = b.fin[p][l] - b.fin_prev[p][l];
        travel += d.abs();
        let dn = d / st.max_angle;
        rate_term += dn * dn;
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
    let truncated = !terminated && hot.step >= st.max_steps;

    // Statistics.
    let acc = &mut hot.acc;
    if t > c.sim.warmup_s {
        if !acc.warm_done {
            acc.pre_roll = acc.roll;
            acc.pre_passive = acc.passive;
            acc.warm_done = true;
        }
        acc.max_abs_roll = acc.max_abs_roll.max(roll.abs());
    }
    acc.roll.push(roll);
    acc.passive.push(proll);
    acc.all_max_abs_roll = acc.all_max_abs_roll.max(roll.abs());
    acc.ret += reward;
    if contact {
        acc.violation_steps += 1;
    }
    acc.max_violation = acc.max_violation.max(violation);
    if hot.clipped[0] || hot.clipped[1] {
        acc.clipped_steps += 1;
    }
    acc.travel += travel;

    // Next encounter once the current one is over.
    while let Some(e) = hot.encounter {
        if !e.over_at(t) {
            break;
        }
        hot.encounter = None;
        if let Some((ne, next)) = st
            .obstacles
            .next(&mut cold.rng, e.end_s, hot.next_sched as usize)
        {
            hot.encounter = Some(ne);
            hot.next_sched = next as u32;
        }
    }

    hot.reward = reward;
    hot.terminated = terminated;
    hot.truncated = truncated;
    hot.violation = violation;
    finish_observation(st, b, l, hot, row, t);
    if terminated || truncated {
        hot.ended = true;
        if sh.mode == AutoresetMode::SameStep {
            cold.final_obs.copy_from_slice(row);
            cold.final_info = compute_info(st, b, l, hot);
            reset_lane(sh, b, w, l, hot, cold, row, None);
            hot.has_final = true;
        }
    }
    Ok(())
}

/// Shield intervals and observation of lane `l` at time `t`.
fn finish_observation<const L: usize>(
    st: &EnvStatic,
    b: &Block<L>,
    l: usize,
    hot: &mut Hot,
    row: &mut [f32],
    t: f64,
) {
    let m = st.max_angle;
    let mut allowed = [(-m, m); 2];
    let mut tte = st.horizon;
    let mut active = false;
    if let Some(e) = &hot.encounter {
        active = e.active_at(t);
        if active || e.warning_at(t) {
            allowed[e.pair()] = e.shield_interval(t, st.dt, st.rate, m);
            tte = if active {
                0.0
            } else {
                (e.start_s - t).clamp(0.0, st.horizon)
            };
        }
    }
    hot.allowed = allowed;
    // The observed interval is the shield's shrunk by OBS_INTERVAL_MARGIN_RAD at the ends an
    // obstacle sets (the mechanical ends stay exact), so that a command read from the
    // float32 observation and sent back as a float32 action is always inside the exact
    // interval — what keeps an obstacle-aware policy clear without the shield.
    let shrink = |(lo, hi): (f64, f64)| {
        let lo = if lo > -m {
            lo + OBS_INTERVAL_MARGIN_RAD
        } else {
            lo
        };
        let hi = if hi < m {
            hi - OBS_INTERVAL_MARGIN_RAD
        } else {
            hi
        };
        if lo <= hi {
            (lo, hi)
        } else {
            let mid = 0.5 * (lo + hi);
            (mid, mid)
        }
    };
    let seen = [shrink(allowed[0]), shrink(allowed[1])];
    let vals = [
        b.roll[l],
        b.rate[l],
        b.fin[0][l],
        b.fin[1][l],
        seen[0].0,
        seen[0].1,
        seen[1].0,
        seen[1].1,
        tte,
        if active { 1.0 } else { 0.0 },
        b.speed[l],
    ];
    for (i, (o, v)) in row.iter_mut().zip(vals).enumerate() {
        let x = v as f32;
        let lo = st.obs_low[i];
        let hi = st.obs_high[i];
        *o = if x < lo {
            lo
        } else if x > hi {
            hi
        } else {
            x
        };
    }
}

/// The info of lane `l` from its state (see [`StepInfo`]).
fn compute_info<const L: usize>(st: &EnvStatic, b: &Block<L>, l: usize, hot: &Hot) -> StepInfo {
    let t = hot.step as f64 * st.dt;
    let mut info = StepInfo {
        time_s: t,
        roll_rad: b.roll[l],
        roll_rate_rad_s: b.rate[l],
        passive_roll_rad: b.proll[l],
        passive_roll_rate_rad_s: b.prate[l],
        wave_moment_nm: -b.c1[l] * b.alpha[l],
        fin_angle_rad: [b.fin[0][l], b.fin[1][l]],
        fin_command_rad: hot.cmd,
        clipped: hot.clipped,
        violation_m: hot.violation,
        ..StepInfo::default()
    };
    if let Some(e) = &hot.encounter {
        let active = e.active_at(t);
        let warning = e.warning_at(t);
        if active || warning {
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
        }
    }
    if (hot.terminated || hot.truncated) && !hot.was_reset {
        info.episode = Some(hot.acc.stats(hot.step));
    }
    info
}
