//! The batch engine: N environments stepped together ([`BatchEnv`]).
//!
//! # Layout
//! The integrator state lives in [`LANES`]-wide blocks (struct of arrays inside a block, so
//! the RK4 and the wave recursion vectorise across envs; see [`crate::kernel`]); batches of
//! fewer than 8 envs use blocks of one env ([`lanes`]). Per env, the state touched at every
//! step is kept apart from the state touched at resets ([`crate::env`]), and the info is
//! computed on demand from the state. Unused lanes of the last block hold an inert state.
//! Every env's arithmetic is independent of its lane, its block, the instruction set and the
//! thread that runs it, so results are bit-identical for any batch size, batch split, SIMD
//! level and thread count.
//!
//! # Threads
//! See [`threads`]: from [`MIN_PARALLEL_ENVS`] envs on the batch is cut into one part per
//! thread, the calling thread stepping the first.
//!
//! # Autoreset
//! [`AutoresetMode`] follows Gymnasium ≥ 1.1: `NextStep` resets an ended env on the next
//! call to `step` (ignoring its action and returning reward 0, not terminated, not
//! truncated); `SameStep` resets it within the step that ended it, keeping the final
//! observation and info; `Disabled` never resets by itself (stepping an ended env is an
//! error; reset it with a mask).
//!
//! # Seeds
//! [`Seeds::Base`] gives env i the seed `base + i`, as Gymnasium's vector envs do, so a
//! batch equals single envs seeded `base + i` (see [`crate::env::episode`] for the streams).

pub mod footprint;
pub mod lanes;
pub mod residual;
pub mod snapshot;
pub mod threads;

use crate::config::Config;
use crate::env::columns::Columns;
use crate::env::episode::EpisodeParams;
use crate::env::info::{Fields, StepInfo};
use crate::env::observation::OBS_DIM;
use crate::env::sensors::{sea_entries, Event, Layout, NewEpisode, Sensors};
use crate::env::{Cold, Consts, Hot, ACT_DIM};
use crate::error::{try_reserve, try_vec, EnvError};
use crate::kernel::Simd;
use crate::obstacles::Encounter;
use crate::waves::WaveComponent;

pub use footprint::{Footprint, Term};
use lanes::{Chunk, Engine, Lanes, Shared};
use residual::{Reference, Residual};
pub use snapshot::Snapshot;
use threads::Threads;
pub use threads::{MAX_THREADS, MIN_PARALLEL_ENVS};

/// Envs per block (SIMD lanes of the integrator) in batches of 8 envs or more; smaller
/// batches use blocks of one env.
pub const LANES: usize = 8;

/// Most envs in one batch: 2²⁰ = 1 048 576 (about 6 KB each with 64 wave components, so
/// ≈ 6 GB at the limit). Larger batches are refused before anything is allocated; a batch
/// within the limit whose memory cannot be allocated is refused with
/// [`EnvError::OutOfMemory`] instead of aborting the process.
pub const MAX_ENVS: usize = 1 << 20;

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

impl AutoresetMode {
    /// Every mode, in Gymnasium's order.
    pub const ALL: [AutoresetMode; 3] = [
        AutoresetMode::NextStep,
        AutoresetMode::SameStep,
        AutoresetMode::Disabled,
    ];

    /// The mode's name: `"next_step"`, `"same_step"` or `"disabled"`.
    pub fn name(self) -> &'static str {
        match self {
            AutoresetMode::NextStep => "next_step",
            AutoresetMode::SameStep => "same_step",
            AutoresetMode::Disabled => "disabled",
        }
    }

    /// Parses a mode's name, ignoring case, `_`, `-` and spaces (so Gymnasium's enum values
    /// `"NextStep"`, `"SameStep"`, `"Disabled"` are read too).
    pub fn parse(text: &str) -> Result<AutoresetMode, EnvError> {
        let key: String = text
            .chars()
            .filter(|c| !matches!(c, '_' | '-' | ' '))
            .flat_map(char::to_lowercase)
            .collect();
        AutoresetMode::ALL
            .into_iter()
            .find(|m| m.name().replace('_', "") == key)
            .ok_or_else(|| EnvError::InvalidArgument {
                argument: "autoreset_mode",
                message: format!(
                    "unknown mode {text:?} (expected 'next_step', 'same_step' or 'disabled')"
                ),
            })
    }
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

/// The first key that every env of a batch must share (array shapes, spaces, the step's
/// arithmetic: the keys declared `x-batch = "shared"`, [`crate::config::shared_keys`]; see
/// [`BatchEnv::with_configs`]) in which `c` differs from `c0`.
fn unshared_field(c: &Config, c0: &Config) -> Option<&'static str> {
    if c == c0 {
        return None;
    }
    let (v, v0) = (c.to_value(), c0.to_value());
    crate::config::shared_keys().find(|k| {
        let p = crate::config::pointer(k);
        v.pointer(&p) != v0.pointer(&p)
    })
}

/// N environments in one batch (see the module docs).
pub struct BatchEnv {
    n: usize,
    /// The distinct configs' constants (consecutive duplicates share one).
    consts: Vec<Consts>,
    engine: Engine,
    hot: Vec<Hot>,
    cold: Vec<Cold>,
    /// The plain observations, `n × OBS_DIM` (the whole ones without sensors).
    obs: Vec<f32>,
    /// History and preview ([`crate::env::sensors`]), if the config asks for them.
    sensors: Option<Sensors>,
    /// Residual control ([`residual`]), if the config asks for it.
    residual: Option<Residual>,
    mode: AutoresetMode,
    components: usize,
    simd: Simd,
    threads: Threads,
    started: bool,
}

impl BatchEnv {
    /// `num_envs` envs (at most [`MAX_ENVS`]) sharing one validated config.
    pub fn new(
        num_envs: usize,
        config: &Config,
        mode: AutoresetMode,
        num_threads: usize,
    ) -> Result<Self, EnvError> {
        let index = try_vec(num_envs, 0u32, "num_envs", "the envs' config indices")?;
        BatchEnv::with_shared_configs(std::slice::from_ref(config), &index, mode, num_threads)
    }

    /// One env per config (at most [`MAX_ENVS`]). The configs may differ in everything but
    /// the keys that fix array shapes, spaces and the step's arithmetic for the whole batch:
    /// those declared `x-batch = "shared"` ([`crate::config::shared_keys`], listed with the
    /// other keys in the manual's configuration reference). A config that differs in one is
    /// refused naming it.
    ///
    /// `num_threads`: 0 = one per core, 1 = always on the calling thread; at most
    /// [`MAX_THREADS`].
    pub fn with_configs(
        configs: &[Config],
        mode: AutoresetMode,
        num_threads: usize,
    ) -> Result<Self, EnvError> {
        // Consecutive duplicates (the rule) share one entry.
        let mut distinct: Vec<Config> = Vec::new();
        let mut index = Vec::new();
        try_reserve(
            &mut index,
            configs.len(),
            "configs",
            "the envs' config indices",
        )?;
        for (k, c) in configs.iter().enumerate() {
            if k == 0 || configs[k - 1] != *c {
                distinct.push(c.clone());
            }
            index.push((distinct.len() - 1) as u32);
        }
        BatchEnv::with_shared_configs(&distinct, &index, mode, num_threads)
    }

    /// Envs whose configs are `configs[index[i]]` (one env per entry of `index`, at most
    /// [`MAX_ENVS`]): a large batch of few distinct configs without a copy per env. The
    /// configs must agree on the fields listed at [`BatchEnv::with_configs`].
    pub fn with_shared_configs(
        configs: &[Config],
        index: &[u32],
        mode: AutoresetMode,
        num_threads: usize,
    ) -> Result<Self, EnvError> {
        let n = index.len();
        if n == 0 {
            return Err(EnvError::Length {
                argument: "num_envs",
                expected: 1,
                got: 0,
            });
        }
        if n > MAX_ENVS {
            return Err(EnvError::InvalidArgument {
                argument: "num_envs",
                message: format!("{n} envs is more than the limit of {MAX_ENVS}"),
            });
        }
        if let Some(&bad) = index.iter().find(|&&k| k as usize >= configs.len()) {
            return Err(EnvError::IndexOutOfRange {
                argument: "index",
                index: bad as usize,
                num_envs: configs.len(),
            });
        }
        for c in configs {
            c.validate()?;
        }
        let c0 = &configs[index[0] as usize];
        let mut seen = vec![false; configs.len()];
        for (i, &k) in index.iter().enumerate() {
            if std::mem::replace(&mut seen[k as usize], true) {
                continue;
            }
            if let Some(field) = unshared_field(&configs[k as usize], c0) {
                return Err(EnvError::IncompatibleConfig { env: i, field });
            }
        }
        let threads = Threads::new(num_threads)?;
        // Equal configs share one set of constants.
        let mut consts: Vec<Consts> = Vec::new();
        let mut slot: Vec<Option<u32>> = vec![None; configs.len()];
        let mut hot = try_vec(n, Hot::new(0), "num_envs", "the envs' per-step state")?;
        for (h, &k) in hot.iter_mut().zip(index) {
            let idx = match slot[k as usize] {
                Some(i) => i,
                None => {
                    let c = &configs[k as usize];
                    let i = match consts.iter().position(|s| &s.cfg == c) {
                        Some(i) => i,
                        None => {
                            consts.push(Consts::new(c));
                            consts.len() - 1
                        }
                    } as u32;
                    slot[k as usize] = Some(i);
                    i
                }
            };
            h.consts_index = idx;
        }
        let components = c0.waves.components as usize;
        let substeps = c0.sim.substeps;
        let engine = if n < LANES {
            Engine::One(Lanes::new(n, components, substeps)?)
        } else {
            Engine::Wide(Lanes::new(n, components, substeps)?)
        };
        let mut cold = Vec::new();
        try_reserve(&mut cold, n, "num_envs", "the envs' per-episode state")?;
        for _ in 0..n {
            cold.push(Cold::new(components)?);
        }
        Ok(BatchEnv {
            n,
            consts,
            engine,
            hot,
            cold,
            obs: try_vec(n * OBS_DIM, 0.0, "num_envs", "the observations")?,
            sensors: Sensors::new(n, Layout::of(c0))?,
            residual: match c0.residual.policy {
                crate::config::ResidualPolicy::None => None,
                crate::config::ResidualPolicy::RbfCoop => Some(Residual {
                    scale: index
                        .iter()
                        .map(|&k| configs[k as usize].residual.action_scale)
                        .collect(),
                    reference: None,
                    commands: try_vec(n * ACT_DIM, 0.0, "num_envs", "the residual commands")?,
                }),
            },
            mode,
            components,
            simd: Simd::detect(),
            threads,
            started: false,
        })
    }

    /// Sets the number of threads (0 = one per core, 1 = the calling thread only; at most
    /// [`MAX_THREADS`]). Results do not depend on it. On an error nothing changes.
    pub fn set_num_threads(&mut self, num_threads: usize) -> Result<(), EnvError> {
        self.threads = Threads::new(num_threads)?;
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
            return Err(EnvError::InvalidArgument {
                argument: "simd",
                message: format!("{simd:?} is not supported by this CPU"),
            });
        }
        self.simd = simd;
        Ok(())
    }

    /// Number of threads (the calling thread included).
    pub fn num_threads(&self) -> usize {
        self.threads.count()
    }

    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.n
    }

    /// The autoreset mode.
    pub fn autoreset_mode(&self) -> AutoresetMode {
        self.mode
    }

    fn consts_of(&self, i: usize) -> &Consts {
        &self.consts[self.hot[i].consts_index as usize]
    }

    /// The config of env `i`.
    pub fn config(&self, i: usize) -> &Config {
        &self.consts_of(i).cfg
    }

    /// Observation-space bounds (shared by all envs), [`BatchEnv::obs_dim`] values each.
    pub fn observation_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        crate::env::sensors::observation_bounds(&self.consts[0].cfg)
    }

    /// Length of one observation: [`OBS_DIM`] without sensors, more with a history or a
    /// wave preview ([`crate::env::sensors`]).
    pub fn obs_dim(&self) -> usize {
        self.sensors.as_ref().map_or(OBS_DIM, |s| s.layout.dim())
    }

    /// The names of the observation's entries ([`crate::env::sensors::observation_names`]).
    pub fn observation_names(&self) -> Vec<String> {
        crate::env::sensors::observation_names(&self.consts[0].cfg)
    }

    /// Episode length in steps (truncation).
    pub fn max_episode_steps(&self) -> u64 {
        self.consts[0].max_steps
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
            consts: &self.consts,
            mode: self.mode,
            components: self.components,
            simd: self.simd,
        };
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
                Engine::One(lanes) => lanes.reset(&sh, i, hot, cold, row, seed),
                Engine::Wide(lanes) => lanes.reset(&sh, i, hot, cold, row, seed),
            }
            hot.reward = 0.0;
            hot.terminated = false;
            hot.truncated = false;
            hot.has_final = false;
            if let Some(sensors) = &mut self.sensors {
                let lay = sensors.layout;
                let k = &self.consts[hot.consts_index as usize];
                let ev = Event {
                    frame: &*row,
                    reset: Some(NewEpisode {
                        components: &cold.components,
                        uncertainty: k.uncertainty(&cold.params),
                        sea: sea_entries(&cold.params),
                    }),
                    seed,
                    final_frame: None,
                    step: hot.step,
                    dt_s: k.dt,
                    sense: &k.sense,
                };
                sensors.env(i).update(&lay, &ev);
            }
            if let Some(r) = self.residual.as_mut().and_then(|r| r.reference.as_mut()) {
                r.reset_env(i);
            }
        }
        self.started = self.hot.iter().all(|s| s.started);
        Ok(())
    }

    /// The reference policy of residual control (`residual.policy`), `None` when off.
    pub fn residual_policy(&self) -> Option<crate::config::ResidualPolicy> {
        // The batch's configs agree on it (checked at construction).
        self.residual
            .as_ref()
            .map(|_| self.consts[0].cfg.residual.policy)
    }

    /// Whether residual control is on and its reference controller attached.
    pub fn has_reference(&self) -> bool {
        self.residual
            .as_ref()
            .is_some_and(|r| r.reference.is_some())
    }

    /// Attaches the reference controller of residual control (`finstab_baselines`'
    /// `residual::attach` builds the one `residual.policy` names), replacing any before; its
    /// state is reset for every env. Fails without any change if the config has no residual
    /// control or the controller serves another number of envs.
    pub fn set_reference(&mut self, mut reference: Box<dyn Reference>) -> Result<(), EnvError> {
        let n = self.n;
        let Some(r) = self.residual.as_mut() else {
            return Err(EnvError::InvalidArgument {
                argument: "reference",
                message: "the config has no residual control (residual.policy is \"none\")".into(),
            });
        };
        if reference.num_envs() != n {
            return Err(EnvError::Length {
                argument: "reference",
                expected: n,
                got: reference.num_envs(),
            });
        }
        for i in 0..n {
            reference.reset_env(i);
        }
        r.reference = Some(reference);
        Ok(())
    }

    /// Brings the sensors' rows up to date after a step, on the batch's threads.
    fn sense_step(&mut self) {
        let Some(sensors) = &mut self.sensors else {
            return;
        };
        let lay = sensors.layout;
        let (hot, cold, obs, consts) = (&self.hot, &self.cold, &self.obs, &self.consts);
        let mut envs = sensors.envs();
        self.threads.for_each_part(&mut envs, |first, part| {
            for (j, e) in part.iter_mut().enumerate() {
                let i = first + j;
                let (h, c) = (&hot[i], &cold[i]);
                let k = &consts[h.consts_index as usize];
                let ev = Event {
                    frame: &obs[i * OBS_DIM..(i + 1) * OBS_DIM],
                    reset: h.was_reset.then(|| NewEpisode {
                        components: &c.components[..],
                        uncertainty: k.uncertainty(&c.params),
                        sea: sea_entries(&c.params),
                    }),
                    seed: None,
                    final_frame: h.has_final.then_some(&c.final_obs[..]),
                    step: h.step,
                    dt_s: k.dt,
                    sense: &k.sense,
                };
                e.update(&lay, &ev);
            }
        });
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
        if let Some(r) = &self.residual {
            if r.reference.is_none() {
                return Err(EnvError::InvalidArgument {
                    argument: "residual.policy",
                    message: "residual control needs its reference controller: attach it with \
                              finstab_baselines::residual::attach (the Python front ends \
                              do; the server does not serve residual control)"
                        .into(),
                });
            }
        }
        // Residual control: the reference's commands plus the scaled actions.
        let mut residual = self.residual.take();
        // The reference reads the observation as measured (noise, latency) when it is.
        let actions = match residual.as_mut() {
            Some(r) => r.commands(self.plain_observations(), actions),
            None => actions,
        };
        let result = self.step_checked(actions);
        if let Some(r) = residual.as_mut().and_then(|r| r.reference.as_mut()) {
            for i in (0..self.n).filter(|&i| self.hot[i].was_reset) {
                r.reset_env(i);
            }
        }
        self.residual = residual;
        result
    }

    /// [`BatchEnv::step`] after its checks, with the final commands.
    fn step_checked(&mut self, actions: &[f64]) -> Result<(), EnvError> {
        let sh = Shared {
            consts: &self.consts,
            mode: self.mode,
            components: self.components,
            simd: self.simd,
        };
        let (hot, cold, obs) = (&mut self.hot[..], &mut self.cold[..], &mut self.obs[..]);
        let threads = &mut self.threads;
        let result = match &mut self.engine {
            Engine::One(l) => threads.step(
                &sh,
                Chunk {
                    first_env: 0,
                    blocks: &mut l.blocks,
                    banks: &mut l.banks,
                    slopes: &mut l.slopes,
                    cursors: &mut l.cursors,
                    hot,
                    cold,
                    obs,
                    actions,
                },
            ),
            Engine::Wide(l) => threads.step(
                &sh,
                Chunk {
                    first_env: 0,
                    blocks: &mut l.blocks,
                    banks: &mut l.banks,
                    slopes: &mut l.slopes,
                    cursors: &mut l.cursors,
                    hot,
                    cold,
                    obs,
                    actions,
                },
            ),
        };
        // The envs that did not fail completed the step: their sensors follow.
        self.sense_step();
        result
    }

    /// Observations of all envs, row-major `num_envs × obs_dim` ([`BatchEnv::obs_dim`]; its
    /// first [`OBS_DIM`] entries are always the plain observation).
    pub fn observations(&self) -> &[f32] {
        match &self.sensors {
            Some(s) => &s.rows,
            None => &self.obs,
        }
    }

    /// Observation of env `i` ([`BatchEnv::obs_dim`] values).
    pub fn observation(&self, i: usize) -> &[f32] {
        let d = self.obs_dim();
        &self.observations()[i * d..(i + 1) * d]
    }

    /// The plain observations of all envs, row-major `num_envs × OBS_DIM` (without the
    /// sensors' history and preview; as measured, with the sensors' noise and latency, when
    /// they are on: the first [`OBS_DIM`] entries of every row of
    /// [`BatchEnv::observations`]).
    pub fn plain_observations(&self) -> &[f32] {
        self.sensors
            .as_ref()
            .and_then(Sensors::measured_frames)
            .unwrap_or(&self.obs)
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
        let k = self.consts_of(i);
        match &self.engine {
            Engine::One(lanes) => {
                let (b, l) = lanes.lane(i);
                crate::env::info::compute(k, b, l, &self.hot[i])
            }
            Engine::Wide(lanes) => {
                let (b, l) = lanes.lane(i);
                crate::env::info::compute(k, b, l, &self.hot[i])
            }
        }
    }

    /// The infos of the last call as columns (one array per [`StepInfo`] field, or per
    /// chosen field with `wanted`, one flag per field of [`StepInfo::schema`]): row `i` is
    /// env `i`'s info if `select` is None or `select[i]`, else zeros. Computed and written on
    /// the batch's threads for large batches: the same values as pushing
    /// [`BatchEnv::info`] row by row.
    pub fn info_columns(&self, select: Option<&[bool]>, wanted: Option<&[bool]>) -> Columns {
        static SCHEMA: std::sync::OnceLock<Vec<crate::FieldSpec>> = std::sync::OnceLock::new();
        let schema = SCHEMA.get_or_init(StepInfo::schema);
        let mut cols = Columns::zeroed(schema, wanted, self.n);
        let mut parts = cols.rows_mut(self.threads.part_len(self.n));
        self.threads.run_parts(&mut parts, |w| {
            for i in w.range() {
                if select.is_none_or(|s| s.get(i).copied().unwrap_or(false)) {
                    w.set(i, &self.info(i));
                }
            }
        });
        drop(parts);
        cols
    }

    /// `SameStep` mode: the final observation and info of env `i` if its episode ended in the
    /// last step.
    pub fn final_step(&self, i: usize) -> Option<(&[f32], &StepInfo)> {
        let c = &self.cold[i];
        let obs = match &self.sensors {
            Some(s) => {
                let d = s.layout.dim();
                &s.finals[i * d..(i + 1) * d]
            }
            None => &c.final_obs[..],
        };
        self.hot[i].has_final.then_some((obs, &c.final_info))
    }

    /// Whether env `i` has ended and awaits a reset (`NextStep`: it will reset on the next
    /// step; `Disabled`: it must be reset by mask).
    pub fn needs_reset(&self, i: usize) -> bool {
        self.hot[i].ended
    }

    /// The drawn parameters of env `i`'s current episode.
    pub fn episode_params(&self, i: usize) -> &EpisodeParams {
        &self.cold[i].params
    }

    /// Time of env `i`, s.
    pub fn time_s(&self, i: usize) -> f64 {
        self.hot[i].step as f64 * self.consts_of(i).dt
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
    /// [`crate::shield::OBS_INTERVAL_MARGIN_RAD`] at obstacle-set ends).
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
        self.threads.pool()
    }

    /// The current or next encounter of env `i`, if one has been drawn.
    pub fn encounter(&self, i: usize) -> Option<&Encounter> {
        self.hot[i].encounter.as_ref()
    }

    /// A copy of the batch: the whole state, random streams included, so that the copy and
    /// the original continue identically (a snapshot for planners). The copy gets its own
    /// threads (the same number). [`BatchEnv::snapshot`] copies the state alone (no threads),
    /// and its [`Snapshot`] turns into bytes for another process or a file.
    pub fn try_clone(&self) -> Result<BatchEnv, EnvError> {
        Ok(BatchEnv {
            n: self.n,
            consts: self.consts.clone(),
            engine: self.engine.clone(),
            hot: self.hot.clone(),
            cold: self.cold.clone(),
            obs: self.obs.clone(),
            sensors: self.sensors.clone(),
            residual: self.residual.clone(),
            mode: self.mode,
            components: self.components,
            simd: self.simd,
            threads: Threads::new(self.threads.count())?,
            started: self.started,
        })
    }

    /// Puts the state of `other` (a [`BatchEnv::try_clone`] of this batch, or of a batch with
    /// the same number of envs, configs and autoreset mode) into this one, keeping this one's
    /// threads. Fails without any change if the shapes differ.
    pub fn set_state_from(&mut self, other: &BatchEnv) -> Result<(), EnvError> {
        if other.n != self.n {
            return Err(EnvError::IncompatibleState(format!(
                "it has {} envs, this batch {}",
                other.n, self.n
            )));
        }
        if other.mode != self.mode {
            return Err(EnvError::IncompatibleState(format!(
                "its autoreset mode is {}, this batch's {}",
                other.mode.name(),
                self.mode.name()
            )));
        }
        if let Some(i) = (0..self.n).find(|&i| other.config(i) != self.config(i)) {
            return Err(EnvError::IncompatibleState(format!(
                "the config of env {i} differs"
            )));
        }
        self.consts = other.consts.clone();
        self.engine = other.engine.clone();
        self.hot = other.hot.clone();
        self.cold = other.cold.clone();
        self.obs = other.obs.clone();
        self.sensors = other.sensors.clone();
        self.residual = other.residual.clone();
        self.started = other.started;
        Ok(())
    }

    /// Test hook: makes the batch's thread pool look built by another process, as after
    /// `fork()` in the child (the tests of the fallback to the calling thread and of the
    /// rebuild use it).
    #[doc(hidden)]
    pub fn pretend_forked_for_tests(&mut self) {
        self.threads.pretend_forked_for_tests();
    }

    /// Test hook: makes env `i`'s roll non-finite, so that its next step fails as a blown-up
    /// integration would (the tests of the recovery use it).
    #[doc(hidden)]
    pub fn corrupt_state_for_tests(&mut self, i: usize) {
        match &mut self.engine {
            Engine::One(l) => l.blocks[i].roll[0] = f64::NAN,
            Engine::Wide(l) => l.blocks[i / LANES].roll[i % LANES] = f64::NAN,
        }
    }
}
