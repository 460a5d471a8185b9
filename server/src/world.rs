//! A world: one [`BatchEnv`] with its catalog, the settings it was created with, and the
//! sequence rule of the protocol (the first step of a sequence ignores its actions). A
//! stream's place in that sequence is its own [`Sequence`]; a [`WorldHandle`] is how the
//! registry and the streams hold a world.

use std::collections::HashMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

use finstab_core::{
    AutoresetMode, BatchEnv, Config, EpisodeStats, FieldKind, Fields, Footprint, Seeds, StepInfo,
    Term, ACT_DIM, MIN_PARALLEL_ENVS,
};

use crate::catalog::{Catalog, Columns, Item, ACTION_F64_UID, ACTION_UID};
use crate::config::ServerConfig;
use crate::error::{Code, RequestError};
use crate::proto::dm_env_rpc::v1::{DataType, EnvironmentStateType, StepResponse, Tensor};
use crate::tensor;

/// What CreateWorld's settings ask for.
#[derive(Clone, Debug)]
pub struct WorldSettings {
    /// The distinct configurations.
    pub configs: Vec<Config>,
    /// Env i uses `configs[index[i]]`.
    pub index: Vec<u32>,
    /// Seed of env 0 (env i gets seed + i); None = the operating system's entropy.
    pub seed: Option<u64>,
    /// The autoreset mode.
    pub mode: AutoresetMode,
    /// Other connections may join, step and reset the world.
    pub shared: bool,
    /// Test hook: panic at this step.
    pub panic_at_step: Option<u64>,
    /// Test hook: the build takes this many more milliseconds (a slow build).
    pub build_sleep_ms: Option<u64>,
}

/// The settings CreateWorld accepts.
pub const CREATE_SETTINGS: [&str; 6] = [
    "config",
    "config_index",
    "num_envs",
    "seed",
    "autoreset_mode",
    "shared",
];

/// What JoinWorld's settings ask for: how this stream talks to the world it joins (its own,
/// whoever else has joined a `shared` world).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct JoinSettings {
    /// The stream's action spec also lists `action_f64` (DOUBLE, unrounded: what finstab's
    /// own clients send for bit-identical results), and its steps may send it. Off by
    /// default, so that the default spec has exactly one action (see [`crate::catalog`]).
    pub float64_actions: bool,
}

/// The settings JoinWorld accepts.
pub const JOIN_SETTINGS: [&str; 1] = ["float64_actions"];

/// Reads JoinWorld's settings (every refusal names the setting).
pub fn parse_join(settings: &HashMap<String, Tensor>) -> Result<JoinSettings, RequestError> {
    for name in settings.keys() {
        if !JOIN_SETTINGS.contains(&name.as_str()) {
            return Err(RequestError::invalid(format!(
                "settings: unknown join setting {name:?} (known: {})",
                JOIN_SETTINGS.join(", ")
            )));
        }
    }
    Ok(JoinSettings {
        float64_actions: settings
            .get("float64_actions")
            .map(|t| tensor::bool_scalar(t, "float64_actions"))
            .transpose()?
            .unwrap_or(false),
    })
}

const PANIC_SETTING: &str = "_test_panic_at_step";
const BUILD_SLEEP_SETTING: &str = "_test_build_sleep_ms";

fn parse_config(text: &str, k: usize) -> Result<Config, RequestError> {
    let t = text.trim();
    let what = format!("config[{k}]");
    let r = if finstab_core::PRESETS.contains(&t) {
        Config::preset(t)
    } else if t.starts_with('{') {
        Config::from_json_str(t)
    } else {
        Config::from_toml_str(t)
    };
    r.map_err(|e| RequestError::invalid(format!("{what}: {e}")))
}

fn u64_setting(t: &Tensor, what: &str) -> Result<u64, RequestError> {
    let v = tensor::int_scalar(t, what)?;
    u64::try_from(v)
        .map_err(|_| RequestError::invalid(format!("{what}: {v} is outside [0, 2^64 - 1]")))
}

/// Reads CreateWorld's settings (every refusal names the setting or the limit).
pub fn parse_create(
    settings: &HashMap<String, Tensor>,
    cfg: &ServerConfig,
) -> Result<WorldSettings, RequestError> {
    for name in settings.keys() {
        let hook = cfg.test_hooks && (name == PANIC_SETTING || name == BUILD_SLEEP_SETTING);
        if !CREATE_SETTINGS.contains(&name.as_str()) && !hook {
            return Err(RequestError::invalid(format!(
                "settings: unknown setting {name:?} (known: {})",
                CREATE_SETTINGS.join(", ")
            )));
        }
    }
    let n = match settings.get("num_envs") {
        None => 1,
        Some(t) => {
            let v = tensor::int_scalar(t, "num_envs")?;
            if v < 1 {
                return Err(RequestError::invalid(format!(
                    "num_envs: {v} is less than 1"
                )));
            }
            if v > cfg.max_envs as i128 {
                return Err(RequestError::limit(
                    &format!("num_envs: {v} envs in one world"),
                    "--max-envs",
                    cfg.max_envs,
                ));
            }
            v as usize
        }
    };
    let texts: Vec<String> = match settings.get("config") {
        None => vec!["realistic".to_string()],
        Some(t) => tensor::string_values(t, "config", n)?.to_vec(),
    };
    if texts.is_empty() || texts.len() > n {
        return Err(RequestError::invalid(format!(
            "config: {} texts for {n} envs (give 1 to {n})",
            texts.len()
        )));
    }
    for (k, t) in texts.iter().enumerate() {
        if t.len() > cfg.max_config_bytes {
            return Err(RequestError::limit(
                &format!("config[{k}]: {} bytes of configuration text", t.len()),
                "--max-config-bytes",
                cfg.max_config_bytes,
            ));
        }
    }
    let configs = texts
        .iter()
        .enumerate()
        .map(|(k, t)| parse_config(t, k))
        .collect::<Result<Vec<_>, _>>()?;
    let index: Vec<u32> = match settings.get("config_index") {
        Some(t) => {
            let v = tensor::int_values(t, "config_index", n)?;
            v.iter()
                .map(|&x| {
                    if (0..configs.len() as i128).contains(&x) {
                        Ok(x as u32)
                    } else {
                        Err(RequestError::invalid(format!(
                            "config_index: {x} is not the index of one of the {} config texts",
                            configs.len()
                        )))
                    }
                })
                .collect::<Result<_, _>>()?
        }
        None if configs.len() == 1 => vec![0; n],
        None if configs.len() == n => (0..n as u32).collect(),
        None => {
            return Err(RequestError::invalid(format!(
                "config_index: needed with {} config texts for {n} envs",
                configs.len()
            )))
        }
    };
    let seed = settings
        .get("seed")
        .map(|t| u64_setting(t, "seed"))
        .transpose()?;
    if let Some(s) = seed {
        if s.checked_add(n as u64 - 1).is_none() {
            return Err(RequestError::invalid(format!(
                "seed: {s} + num_envs - 1 overflows 64 bits"
            )));
        }
    }
    let mode = match settings.get("autoreset_mode") {
        None => AutoresetMode::NextStep,
        Some(t) => {
            let m = tensor::string_scalar(t, "autoreset_mode")?;
            AutoresetMode::parse(m)
                .map_err(|e| RequestError::invalid(format!("autoreset_mode: {e}")))?
        }
    };
    let shared = settings
        .get("shared")
        .map(|t| tensor::bool_scalar(t, "shared"))
        .transpose()?
        .unwrap_or(false);
    let panic_at_step = match settings.get(PANIC_SETTING) {
        Some(t) if cfg.test_hooks => Some(u64_setting(t, PANIC_SETTING)?),
        _ => None,
    };
    Ok(WorldSettings {
        configs,
        index,
        seed,
        mode,
        shared,
        panic_at_step,
        build_sleep_ms: match settings.get(BUILD_SLEEP_SETTING) {
            Some(t) if cfg.test_hooks => Some(u64_setting(t, BUILD_SLEEP_SETTING)?),
            _ => None,
        },
    })
}

/// One world (see the module docs).
pub struct World {
    /// Its name (unguessable: 128 random bits).
    pub name: String,
    env: BatchEnv,
    /// The actions, observations and their specs.
    pub catalog: Arc<Catalog>,
    mode: AutoresetMode,
    /// Counts the resets (Reset, ResetWorld): a stream whose [`Sequence`] saw an older
    /// count starts a new sequence at its next step.
    epoch: u64,
    /// Small and cheap enough to run on the stream's task (see [`INLINE_MAX_NS`]).
    inline: bool,
    infos: Vec<StepInfo>,
    actions: Vec<f64>,
    /// Set when a step panicked: every later request on the world is refused.
    pub poisoned: Option<String>,
    steps: u64,
    panic_at_step: Option<u64>,
}

/// What a world's catalog holds beside its bounds (the specs' names, shapes and UIDs),
/// bytes: measured at about 35 kB by this crate's `tests/footprint.rs`.
const CATALOG_BYTES: u64 = 48 << 10;

/// Bytes one info field takes per env in an answer: 8 per value (f64, i64; a flag is
/// counted as wide).
fn field_bytes(kind: FieldKind) -> u64 {
    match kind {
        FieldKind::Float | FieldKind::Int | FieldKind::Flag | FieldKind::IntOrNone => 8,
        FieldKind::Floats(k) | FieldKind::Flags(k) => 8 * k as u64,
    }
}

/// What a world of `s` will hold, bytes, computed from its settings before anything of it
/// is built: its batch ([`Footprint::of`], measured by finstab-core's `tests/footprint.rs`)
/// and the world's own buffers: its actions, its observation spec (the bounds, one row per
/// env) and that spec encoded for JoinWorld and Reset, and one Step answer with every
/// observation and info, built and encoded (measured by this crate's `tests/footprint.rs`).
/// What a stream queues for a client that does not read is budgeted apart
/// (`--max-queued-answer-bytes`).
pub fn footprint(s: &WorldSettings) -> Footprint {
    let mut f = Footprint::of(&s.configs, &s.index);
    let batch = f.total_bytes();
    let n = s.index.len() as u64;
    let obs = f.observation_bytes();
    let rows = f.obs_driver;
    let fields: u64 = StepInfo::schema()
        .iter()
        .chain(EpisodeStats::schema().iter())
        .map(|s| field_bytes(s.kind))
        .sum();
    // Reward, discount, the step types, the episode flags and the fields' masks, per env.
    let scalars = 128;
    f.terms.push(Term {
        what: "the world's catalog (its specs' names and metadata)",
        driver: "num_envs",
        bytes: CATALOG_BYTES,
    });
    f.terms.push(Term {
        what: "the actions",
        driver: "num_envs",
        bytes: n.saturating_mul((ACT_DIM * std::mem::size_of::<f64>()) as u64),
    });
    f.terms.push(Term {
        what: "the observation spec's bounds (a row per env, in the catalog and its specs)",
        driver: rows,
        bytes: obs.saturating_mul(4),
    });
    // Transients: at the build, the copy of a small batch that is timed once; later, a
    // JoinWorld's specs and a step's answer, built and encoded (they may overlap: a join
    // does not wait for the world's lock). The larger of the two counts.
    let copy = if s.index.len() <= INLINE_ENVS {
        batch
    } else {
        0
    };
    let answers = obs.saturating_mul(4).saturating_add(
        obs.saturating_add(n.saturating_mul(fields + scalars))
            .saturating_mul(2),
    );
    f.terms.push(if copy > answers {
        Term {
            what: "a copy of the batch, timed once at the build (small worlds only)",
            driver: "num_envs",
            bytes: copy,
        }
    } else {
        Term {
            what: "the specs' answer to JoinWorld and a step's answer, built and encoded",
            driver: rows,
            bytes: answers,
        }
    });
    f.terms.push(Term {
        what: "the last step's infos and statistics",
        driver: "num_envs",
        bytes: n.saturating_mul(
            (std::mem::size_of::<StepInfo>() + std::mem::size_of::<EpisodeStats>()) as u64,
        ),
    });
    f
}

fn poisoned_err(name: &str, why: &str) -> RequestError {
    RequestError::new(
        Code::Internal,
        format!("world {name:?} is poisoned ({why}): destroy it and create a new one"),
    )
}

/// A world that was destroyed (by its owner's DestroyWorld, or its owner's connection
/// ending) while this stream was joined to it: nothing failed, the world is gone.
fn destroyed_err(name: &str, why: &str) -> RequestError {
    RequestError::precondition(format!(
        "world {name:?} no longer exists ({why}): join or create another world"
    ))
}

/// A stream's place in the sequence of a world it has joined: protocol state that belongs
/// to the stream (another stream joining, stepping or resetting the same `shared` world
/// never changes it, except that a reset starts a new sequence for every stream).
#[derive(Clone, Copy, Debug)]
pub struct Sequence {
    /// The next step starts a sequence (its actions are ignored): after JoinWorld, and
    /// after this stream was sent `TERMINATED`.
    first: bool,
    /// This stream was sent `TERMINATED` by a 1-env world (the dm_env rule).
    terminated_sent: bool,
    /// The world's reset count this stream has seen.
    epoch: u64,
}

impl Sequence {
    /// A stream that has just joined `w`: its next step starts a sequence.
    pub fn joined(w: &World) -> Self {
        Sequence {
            first: true,
            terminated_sent: false,
            epoch: w.epoch,
        }
    }
}

/// Worlds of more envs than this are stepped, reset and answered on blocking threads, never
/// on the threads that serve requests.
pub const INLINE_ENVS: usize = 64;

/// A smaller world runs on the stream's task only if one step and one reset of it take less
/// than this, ns (measured on a copy when it is built: its configuration may make a step of
/// a few envs expensive — many substeps, wave components, a long preview).
pub const INLINE_MAX_NS: u64 = 250_000;

/// A world whose operation on the stream's task took longer than this, ns, runs on blocking
/// threads from then on.
pub const INLINE_DEMOTE_NS: u64 = 2_000_000;

/// How the registry and the streams hold a world: what any request may read without the
/// world's lock (name, owner, size, where its work runs), whether it was destroyed, and the
/// world under its lock.
pub struct WorldHandle {
    /// Its name.
    pub name: String,
    /// The stream that created it.
    pub owner: u64,
    /// The client (peer address) whose quotas it counts in.
    pub client: std::net::IpAddr,
    /// Whether other streams may join, step and reset it.
    pub shared: bool,
    /// Number of envs.
    pub num_envs: usize,
    /// The bytes it holds of the server's memory budget (its settings' [`footprint`], as
    /// reserved before it was built).
    pub bytes: u64,
    inline: AtomicBool,
    destroyed: OnceLock<String>,
    world: Mutex<Option<World>>,
}

impl WorldHandle {
    /// The handle of `w`, created by stream `owner` of `client`, holding `bytes` of the
    /// memory budget.
    pub fn new(w: World, owner: u64, client: std::net::IpAddr, bytes: u64, shared: bool) -> Self {
        WorldHandle {
            name: w.name.clone(),
            owner,
            client,
            shared,
            num_envs: w.num_envs(),
            bytes,
            inline: AtomicBool::new(w.inline),
            destroyed: OnceLock::new(),
            world: Mutex::new(Some(w)),
        }
    }

    /// Whether its operations run on the stream's task (a small, cheap world) rather than
    /// a blocking thread.
    pub fn inline(&self) -> bool {
        self.inline.load(Ordering::Relaxed)
    }

    /// An operation on the stream's task took `ns`: a slow one moves the world's work to
    /// blocking threads for good.
    pub fn took(&self, ns: u64) {
        if ns > INLINE_DEMOTE_NS {
            self.inline.store(false, Ordering::Relaxed);
        }
    }

    /// Marks it destroyed (`why`): every later request on it is refused. Its memory is
    /// freed now if nobody is using it, else when the request using it ends.
    pub fn destroy(&self, why: &str) {
        let _ = self.destroyed.set(why.to_string());
        if let Ok(mut g) = self.world.try_lock() {
            g.take();
        }
    }

    /// The world, locked, if it is usable (not destroyed, not poisoned).
    pub fn lock(&self) -> Result<WorldGuard<'_>, RequestError> {
        let mut g = self.world.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(why) = self.destroyed.get() {
            g.take();
            return Err(destroyed_err(&self.name, why));
        }
        match g.as_ref() {
            Some(w) => w.check()?,
            None => return Err(destroyed_err(&self.name, "destroyed")),
        }
        Ok(WorldGuard {
            world: g,
            destroyed: &self.destroyed,
        })
    }
}

/// A locked, usable world. If the world was destroyed while it was in use, the guard frees
/// it when it drops.
pub struct WorldGuard<'a> {
    world: MutexGuard<'a, Option<World>>,
    destroyed: &'a OnceLock<String>,
}

impl Drop for WorldGuard<'_> {
    fn drop(&mut self) {
        if self.destroyed.get().is_some() {
            self.world.take();
        }
    }
}

impl std::ops::Deref for WorldGuard<'_> {
    type Target = World;
    fn deref(&self) -> &World {
        // WorldHandle::lock returns a guard only over Some, and only drop takes it.
        self.world.as_ref().unwrap_or_else(|| unreachable!())
    }
}

impl std::ops::DerefMut for WorldGuard<'_> {
    fn deref_mut(&mut self) -> &mut World {
        self.world.as_mut().unwrap_or_else(|| unreachable!())
    }
}

/// How long one step and one reset of a copy of `env` take, ns (the larger; the faster of
/// two tries each, so that the first touch of the copy's memory does not count).
fn probe_ns(env: &BatchEnv) -> u64 {
    let Ok(mut copy) = env.try_clone() else {
        return u64::MAX;
    };
    let zeros = vec![0.0; env.num_envs() * ACT_DIM];
    let mut best = [u64::MAX; 2];
    for _ in 0..2 {
        let t0 = std::time::Instant::now();
        if copy.step(&zeros).is_err() {
            return u64::MAX;
        }
        let step = t0.elapsed();
        let t0 = std::time::Instant::now();
        if copy.reset(Seeds::Continue, None).is_err() {
            return u64::MAX;
        }
        let reset = t0.elapsed();
        for (b, d) in best.iter_mut().zip([step, reset]) {
            *b = (*b).min(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        }
    }
    best[0].max(best[1])
}

impl World {
    /// Builds the world of `s` (and resets it with its seed).
    pub fn new(name: String, s: WorldSettings, threads: usize) -> Result<Self, RequestError> {
        World::build(name, s, threads, &AtomicBool::new(false))
    }

    /// [`World::new`], stopped with `CANCELLED` as soon as `cancel` is set (nobody waits
    /// for the world any more: its request timed out or its stream ended): checked before
    /// the batch is allocated, after, and between the resets of its envs (in chunks of a
    /// few milliseconds' work), so that a costly build gives its builder and its memory
    /// back within about 50 ms.
    pub fn build(
        name: String,
        s: WorldSettings,
        threads: usize,
        cancel: &AtomicBool,
    ) -> Result<Self, RequestError> {
        let cancelled = || -> Result<(), RequestError> {
            if cancel.load(Ordering::Relaxed) {
                Err(RequestError::new(
                    Code::Cancelled,
                    "CreateWorld: the build was cancelled (its request timed out or its stream ended)",
                ))
            } else {
                Ok(())
            }
        };
        if let Some(ms) = s.build_sleep_ms {
            let until =
                std::time::Instant::now() + std::time::Duration::from_millis(ms.min(60_000));
            while std::time::Instant::now() < until {
                cancelled()?;
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
        }
        cancelled()?;
        let n = s.index.len();
        let threads = if n < MIN_PARALLEL_ENVS { 1 } else { threads };
        let mut env = BatchEnv::with_shared_configs(&s.configs, &s.index, s.mode, threads)?;
        cancelled()?;
        if env.residual_policy().is_some() {
            // The reference controllers live in finstab-baselines, which the server does not
            // link: refuse rather than step without one.
            return Err(finstab_core::EnvError::InvalidArgument {
                argument: "residual.policy",
                message: "residual control is not served: run the env in-process".into(),
            }
            .into());
        }
        let seeds = match s.seed {
            Some(b) => Seeds::Base(b),
            None => Seeds::Continue,
        };
        // Envs reset independently (each from its own seed or stream), so resetting them
        // chunk by chunk is the same as at once: the chunks grow while they stay quick.
        let (mut first, mut chunk) = (0, 1usize);
        let mut mask = vec![false; n];
        while first < n {
            cancelled()?;
            let last = (first + chunk).min(n);
            if first == 0 && last == n {
                env.reset(seeds, None)?;
            } else {
                mask[first..last].fill(true);
                let t0 = std::time::Instant::now();
                env.reset(seeds, Some(&mask))?;
                mask[first..last].fill(false);
                if t0.elapsed() < std::time::Duration::from_millis(10) {
                    chunk = chunk.saturating_mul(2);
                }
            }
            first = last;
        }
        cancelled()?;
        let inline = n <= INLINE_ENVS && probe_ns(&env) < INLINE_MAX_NS;
        let catalog = Arc::new(Catalog::new(n, &env.observation_bounds()));
        Ok(World {
            name,
            env,
            catalog,
            mode: s.mode,
            epoch: 0,
            inline,
            infos: Vec::new(),
            actions: vec![0.0; n * ACT_DIM],
            poisoned: None,
            steps: 0,
            panic_at_step: s.panic_at_step,
        })
    }

    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.env.num_envs()
    }

    /// Refuses a poisoned world.
    pub fn check(&self) -> Result<(), RequestError> {
        match &self.poisoned {
            Some(why) => Err(poisoned_err(&self.name, why)),
            None => Ok(()),
        }
    }

    /// The 1-env dm_env rule applies (an ended episode is reported as TERMINATED and the
    /// next step starts a new one): 1-env worlds in `next_step` or `disabled` mode.
    fn sequence_rule(&self) -> bool {
        self.catalog.single && self.mode != AutoresetMode::SameStep
    }

    /// Reset / ResetWorld with `settings` (`seed`: one integer, env i gets seed + i;
    /// `seeds`: one per env, with `seeds_present` marking which are given; `reset_mask`:
    /// the envs to reset). The next step of every stream joined to it ignores its actions
    /// and returns the reset's observations.
    pub fn reset(&mut self, settings: &HashMap<String, Tensor>) -> Result<(), RequestError> {
        self.check()?;
        let n = self.num_envs();
        const KNOWN: [&str; 4] = ["seed", "seeds", "seeds_present", "reset_mask"];
        for name in settings.keys() {
            if !KNOWN.contains(&name.as_str()) {
                return Err(RequestError::invalid(format!(
                    "settings: unknown reset setting {name:?} (known: {})",
                    KNOWN.join(", ")
                )));
            }
        }
        let mask = settings
            .get("reset_mask")
            .map(|t| tensor::bool_values(t, "reset_mask", n))
            .transpose()?;
        let per_env: Option<Vec<Option<u64>>> = match settings.get("seeds") {
            None => None,
            Some(t) => {
                let v = tensor::int_values(t, "seeds", n)?;
                let present = match settings.get("seeds_present") {
                    Some(p) => tensor::bool_values(p, "seeds_present", n)?,
                    None => vec![true; n],
                };
                let mut out = Vec::with_capacity(n);
                for (k, (&s, &p)) in v.iter().zip(&present).enumerate() {
                    out.push(if p {
                        Some(u64::try_from(s).map_err(|_| {
                            RequestError::invalid(format!(
                                "seeds[{k}]: {s} is outside [0, 2^64 - 1]"
                            ))
                        })?)
                    } else {
                        None
                    });
                }
                Some(out)
            }
        };
        let base = settings
            .get("seed")
            .map(|t| u64_setting(t, "seed"))
            .transpose()?;
        if base.is_some() && per_env.is_some() {
            return Err(RequestError::invalid("seed: give seed or seeds, not both"));
        }
        let seeds = match (&base, &per_env) {
            (Some(b), _) => Seeds::Base(*b),
            (None, Some(s)) => Seeds::PerEnv(s),
            (None, None) => Seeds::Continue,
        };
        self.guarded(|w| w.env.reset(seeds, mask.as_deref()))??;
        self.epoch += 1;
        Ok(())
    }

    /// Runs `f` on the world, poisoning it if `f` panics.
    fn guarded<T>(&mut self, f: impl FnOnce(&mut World) -> T) -> Result<T, RequestError> {
        match catch_unwind(AssertUnwindSafe(|| f(self))) {
            Ok(v) => Ok(v),
            Err(p) => {
                let why = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".into());
                self.poisoned = Some(format!("a step panicked: {why}"));
                Err(poisoned_err(
                    &self.name,
                    self.poisoned.as_deref().unwrap_or(""),
                ))
            }
        }
    }

    /// Reads the actions of a step request into `self.actions` (unchanged on error): the
    /// actions of the stream's spec only (`action_f64` with `join.float64_actions`).
    fn read_actions(
        &mut self,
        join: JoinSettings,
        actions: &HashMap<u64, Tensor>,
    ) -> Result<(), RequestError> {
        match self.parse_actions(join, actions, false)? {
            Some(values) => self.actions.copy_from_slice(&values),
            // No action: the fins are commanded to 0 (centred).
            None => self.actions.fill(0.0),
        }
        Ok(())
    }

    /// The actions of a Step request, checked (the UIDs of the stream's action spec, one of
    /// them, its shape, finite, in bounds for float32), or None if it sends none; nothing
    /// changes. The `first` step of a sequence, whose actions are ignored, is checked the
    /// same for the actions of the stream's spec; other UIDs it ignores, as dm_env_rpc's
    /// compliance suite requires.
    fn parse_actions(
        &self,
        join: JoinSettings,
        actions: &HashMap<u64, Tensor>,
        first: bool,
    ) -> Result<Option<Vec<f64>>, RequestError> {
        let n = self.num_envs();
        let want_dims: Vec<usize> = self.catalog.dims(ACT_DIM);
        let mut chosen: Option<(&Tensor, DataType, &str)> = None;
        for (&uid, t) in actions {
            let in_spec = uid == ACTION_UID || (uid == ACTION_F64_UID && join.float64_actions);
            if first && !in_spec {
                // dm_env_rpc's own compliance suite (`test_first_step_actions_are_ignored`)
                // sends the first step an action of a UID no spec has and requires it to be
                // ignored: the protocol's rule for the first step, kept for the UIDs.
                continue;
            }
            let (dt, name) = match uid {
                ACTION_UID => (DataType::Float, "action"),
                ACTION_F64_UID if join.float64_actions => (DataType::Double, "action_f64"),
                ACTION_F64_UID => {
                    return Err(RequestError::not_found(format!(
                        "actions: UID {ACTION_F64_UID} (action_f64) is not in this stream's \
                         action spec (known: {ACTION_UID} action): join the world with the \
                         setting float64_actions = true to send float64 actions"
                    )))
                }
                _ => {
                    let known = if join.float64_actions {
                        format!("{ACTION_UID} action, {ACTION_F64_UID} action_f64")
                    } else {
                        format!("{ACTION_UID} action")
                    };
                    return Err(RequestError::not_found(format!(
                        "actions: no action has UID {uid} (known: {known})"
                    )));
                }
            };
            if chosen.is_some() {
                return Err(RequestError::invalid(
                    "actions: send action or action_f64, not both (this stream joined with \
                     float64_actions = true, which adds action_f64 to its action spec as an \
                     alternative to action; an agent that fills every action of its spec \
                     joins without it)",
                ));
            }
            chosen = Some((t, dt, name));
        }
        let Some((t, dt, name)) = chosen else {
            return Ok(None);
        };
        let values = tensor::real_values(t, dt, name, &want_dims)?;
        debug_assert_eq!(values.len(), n * ACT_DIM);
        if let Some(k) = values.iter().position(|x| !x.is_finite()) {
            return Err(RequestError::invalid(format!(
                "{name}[{}, {}]: {} is not finite",
                k / ACT_DIM,
                k % ACT_DIM,
                values[k]
            )));
        }
        if dt == DataType::Float {
            if let Some(k) = values.iter().position(|x| !(-1.0..=1.0).contains(x)) {
                let how = if join.float64_actions {
                    "send action_f64"
                } else {
                    "join with float64_actions = true and send action_f64"
                };
                return Err(RequestError::invalid(format!(
                    "{name}[{}, {}]: {} is outside its bounds [-1, 1] ({how} to have \
                     out-of-range commands clipped by the env)",
                    k / ACT_DIM,
                    k % ACT_DIM,
                    values[k]
                )));
            }
        }
        Ok(Some(values))
    }

    /// One Step of the stream whose place in the sequence is `seq` and which joined with
    /// `join`: checks the request, advances the world (or starts the stream's sequence) and
    /// encodes the requested observations. On error the world and `seq` are unchanged.
    pub fn step(
        &mut self,
        seq: &mut Sequence,
        join: JoinSettings,
        actions: &HashMap<u64, Tensor>,
        requested: &[u64],
    ) -> Result<StepResponse, RequestError> {
        self.check()?;
        // The requested UIDs first (deduplicated, in order), so a bad one changes nothing.
        let mut uids: Vec<u64> =
            Vec::with_capacity(requested.len().min(self.catalog.entries.len()));
        let mut seen = vec![false; self.catalog.entries.len() + 1];
        for &uid in requested {
            if self.catalog.entry(uid).is_none() {
                return Err(RequestError::not_found(format!(
                    "requested_observations: no observation has UID {uid}"
                )));
            }
            // UIDs are dense from 1 (the catalog's rule).
            let k = uid as usize;
            if !seen[k] {
                seen[k] = true;
                uids.push(uid);
            }
        }
        let mut next = *seq;
        if next.epoch != self.epoch {
            // A reset (by this stream or another) started a new sequence.
            next = Sequence::joined(self);
        }
        if next.first {
            // Its actions are ignored, but a bad value of an action of the stream's spec is
            // refused as on any other step (UIDs outside the spec are ignored: see
            // `parse_actions`).
            self.parse_actions(join, actions, true)?;
            next.first = false;
            let ended = self.env.needs_reset(0);
            if self.sequence_rule() && next.terminated_sent && ended {
                // A new sequence after an ended one.
                match self.mode {
                    AutoresetMode::NextStep => {
                        self.actions.fill(0.0);
                        let a = std::mem::take(&mut self.actions);
                        let r = self.guarded(|w| w.env.step(&a));
                        self.actions = a;
                        r??;
                    }
                    _ => self.guarded(|w| w.env.reset(Seeds::Continue, None))??,
                }
            }
            next.terminated_sent = false;
        } else {
            self.read_actions(join, actions)?;
            self.steps += 1;
            let panic_now = self.panic_at_step == Some(self.steps);
            let a = std::mem::take(&mut self.actions);
            let r = self.guarded(|w| {
                if panic_now {
                    panic!("test hook: panic at step {}", w.steps);
                }
                w.env.step(&a)
            });
            self.actions = a;
            r??;
        }
        let mut state = EnvironmentStateType::Running;
        if self.sequence_rule() && (self.env.terminated(0) || self.env.truncated(0)) {
            state = EnvironmentStateType::Terminated;
            next.terminated_sent = true;
            next.first = true;
        }
        *seq = next;
        let observations = self.encode(&uids);
        Ok(StepResponse {
            state: state as i32,
            observations,
        })
    }

    /// The tensors of `uids`.
    fn encode(&mut self, uids: &[u64]) -> HashMap<u64, Tensor> {
        let cat = Arc::clone(&self.catalog);
        let n = self.num_envs();
        let env = &self.env;
        let items: Vec<Item> = uids
            .iter()
            .filter_map(|&u| cat.entry(u))
            .map(|e| e.item)
            .collect();
        let nf = cat.info_fields.len();
        let ns = cat.stats_fields.len();
        let mut want_info = vec![false; nf];
        let mut want_stats = vec![false; ns];
        let mut want_finfo = vec![false; nf];
        let mut want_fstats = vec![false; ns];
        for it in &items {
            match *it {
                Item::Info(k) => want_info[k] = true,
                Item::Episode(k) => want_stats[k] = true,
                Item::FinalInfo(k) => want_finfo[k] = true,
                Item::FinalEpisode(k) => want_fstats[k] = true,
                _ => {}
            }
        }
        let need_episodes = items
            .iter()
            .any(|it| matches!(it, Item::Episode(_) | Item::EpisodeEnded));
        if need_episodes {
            // The statistics exist only where an episode ended in this call.
            self.infos.clear();
            self.infos.extend((0..n).map(|i| {
                if env.terminated(i) || env.truncated(i) {
                    env.info(i)
                } else {
                    StepInfo::default()
                }
            }));
        }
        let infos = &self.infos;
        // The per-step infos: computed and written on the batch's threads.
        let mut info_cols = if want_info.iter().any(|&w| w) {
            Columns::filled(env.info_columns(None, Some(&want_info)))
        } else {
            Columns::new(&cat.info_fields, &want_info, n)
        };
        let mut stats_cols = Columns::new(&cat.stats_fields, &want_stats, n);
        let mut finfo_cols = Columns::new(&cat.info_fields, &want_finfo, n);
        let mut fstats_cols = Columns::new(&cat.stats_fields, &want_fstats, n);
        if !stats_cols.is_empty() {
            for i in infos {
                match &i.episode {
                    Some(e) => stats_cols.push(e),
                    None => stats_cols.push_zeros(),
                }
            }
        }
        if !finfo_cols.is_empty() || !fstats_cols.is_empty() {
            for i in 0..n {
                match env.final_step(i) {
                    Some((_, fi)) => {
                        finfo_cols.push(fi);
                        match &fi.episode {
                            Some(e) => fstats_cols.push(e),
                            None => fstats_cols.push_zeros(),
                        }
                    }
                    None => {
                        finfo_cols.push_zeros();
                        fstats_cols.push_zeros();
                    }
                }
            }
        }
        let scalar = cat.dims(1);
        let per_env = |f: &dyn Fn(usize) -> bool| -> Tensor {
            tensor::bools((0..n).map(f).collect(), &scalar)
        };
        let mut out = HashMap::with_capacity(uids.len());
        for (&uid, it) in uids.iter().zip(&items) {
            let t = match *it {
                Item::Observation => {
                    tensor::floats(env.observations().to_vec(), &cat.dims(env.obs_dim()))
                }
                Item::Reward => tensor::doubles((0..n).map(|i| env.reward(i)).collect(), &scalar),
                Item::Discount => tensor::doubles(
                    (0..n)
                        .map(|i| if env.terminated(i) { 0.0 } else { 1.0 })
                        .collect(),
                    &scalar,
                ),
                Item::Terminated => per_env(&|i| env.terminated(i)),
                Item::Truncated => per_env(&|i| env.truncated(i)),
                Item::WasReset => per_env(&|i| env.was_reset(i)),
                Item::NeedsReset => per_env(&|i| env.needs_reset(i)),
                Item::EpisodeEnded => per_env(&|i| infos[i].episode.is_some()),
                Item::FinalPresent => per_env(&|i| env.final_step(i).is_some()),
                Item::FinalEpisodeEnded => per_env(&|i| {
                    env.final_step(i)
                        .is_some_and(|(_, fi)| fi.episode.is_some())
                }),
                Item::FinalObservation => {
                    let d = env.obs_dim();
                    let mut v = Vec::with_capacity(n * d);
                    for i in 0..n {
                        match env.final_step(i) {
                            Some((o, _)) => v.extend_from_slice(o),
                            None => v.resize(v.len() + d, 0.0),
                        }
                    }
                    tensor::floats(v, &cat.dims(d))
                }
                Item::Info(k) => info_cols.take(k, &cat).unwrap_or_default(),
                Item::Episode(k) => stats_cols.take(k, &cat).unwrap_or_default(),
                Item::FinalInfo(k) => finfo_cols.take(k, &cat).unwrap_or_default(),
                Item::FinalEpisode(k) => fstats_cols.take(k, &cat).unwrap_or_default(),
            };
            out.insert(uid, t);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-env figures docs/serving.md quotes ("Memory is a budget") are the
    /// footprint's, for worlds of 1024 envs.
    #[test]
    fn the_manuals_memory_figures_are_the_footprints() {
        let docs = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/serving.md"),
        )
        .unwrap()
        .replace("\n  ", " ");
        let per_env = |config: &str| {
            let mut m = HashMap::new();
            m.insert(
                "config".to_string(),
                crate::tensor::strings(vec![config.into()], &[]),
            );
            m.insert(
                "num_envs".to_string(),
                crate::tensor::int64s(vec![1024], &[]),
            );
            let s = parse_create(&m, &ServerConfig::default()).unwrap();
            (
                crate::service::bytes_text(footprint(&s).bytes_per_env()),
                crate::service::bytes_text(Footprint::of(&s.configs, &s.index).bytes_per_env()),
            )
        };
        let (world, batch) = per_env("{}");
        let quoted = format!("the default configuration about {world} ({batch} of it the batch)");
        assert!(docs.contains(&quoted), "{quoted}");
        let (world, _) = per_env(r#"{"observation": {"history_steps": 64}}"#);
        let quoted = format!("with a 64-step history about {world}");
        assert!(docs.contains(&quoted), "{quoted}");
        let (world, _) = per_env(
            r#"{"sim": {"dt_s": 0.0001}, "observation": {"wave_preview_s": 60,
                "wave_preview_spacing_s": 0.0001, "history_steps": 64, "uncertainty_preview": true}}"#,
        );
        let quoted = format!("uncertainty preview) about {world}");
        assert!(docs.contains(&quoted), "{quoted}");
    }

    fn small_world() -> World {
        let s = parse_create(&HashMap::new(), &ServerConfig::default()).unwrap();
        World::new("world-test".into(), s, 1).unwrap()
    }

    /// Where a world's work runs is measured when it is built: a small default world on the
    /// stream's task, a world of few envs whose steps are costly on blocking threads.
    #[test]
    fn costly_small_worlds_are_not_inline() {
        assert!(small_world().inline);
        let mut settings = HashMap::new();
        settings.insert(
            "config".to_string(),
            tensor::strings(
                vec![r#"{"sim": {"substeps": 100}, "waves": {"components": 1024}}"#.into()],
                &[],
            ),
        );
        settings.insert("num_envs".to_string(), tensor::int64s(vec![64], &[]));
        let s = parse_create(&settings, &ServerConfig::default()).unwrap();
        let w = World::new("world-heavy".into(), s, 1).unwrap();
        assert!(!w.inline);
    }

    /// A world destroyed while a request uses it is freed when that request ends, not
    /// only by a later request.
    #[test]
    fn a_world_destroyed_in_use_is_freed_when_its_use_ends() {
        let h = WorldHandle::new(
            small_world(),
            1,
            std::net::Ipv4Addr::LOCALHOST.into(),
            0,
            true,
        );
        let g = h.lock().unwrap();
        h.destroy("destroyed");
        drop(g);
        assert!(h.world.lock().unwrap().is_none());
        assert!(h.lock().is_err());
    }
}
