//! Closed loops in Rust: a [`Policy`] drives a [`BatchEnv`] with no Python in between.
//!
//! The policy sees exactly what an agent sees (the float32 observation) and its actions are
//! rounded to float32 (see [`crate::write_action`]), so a Python loop calling the same policy
//! through `predict` reproduces these runs bit for bit.

use finstab_core::{
    obs, AutoresetMode, BatchEnv, Config, EnvError, EpisodeParams, EpisodeStats, Seeds, ACT_DIM,
    OBS_DIM,
};

use crate::{Cancel, Policy};
use finstab_core::error::{try_reserve, try_vec};

/// Most episodes one [`evaluate`] call records (envs × episodes): 2²⁴ ≈ 16.8 M (≈ 3 GB of
/// records).
pub const MAX_EPISODE_RECORDS: usize = 1 << 24;

/// Most env-steps one [`rollout`] records (envs × steps): 2²⁴ ≈ 16.8 M (≈ 2.3 GB of signals).
pub const MAX_ROLLOUT_RECORDS: usize = 1 << 24;

/// The number of records of a [`rollout`] of `steps` steps over `num_envs` envs, or the
/// error that refuses it (over [`MAX_ROLLOUT_RECORDS`]).
pub fn rollout_records(num_envs: usize, steps: usize) -> Result<usize, EnvError> {
    records(num_envs, steps, MAX_ROLLOUT_RECORDS, "steps")
}

/// `a × b` if it is at most `limit`, else an error naming `argument`.
fn records(a: usize, b: usize, limit: usize, argument: &'static str) -> Result<usize, EnvError> {
    a.checked_mul(b)
        .filter(|&n| n <= limit)
        .ok_or_else(|| EnvError::InvalidArgument {
            argument,
            message: format!(
                "{b} per env × {a} envs is more than the limit of {limit} records per call"
            ),
        })
}

/// One finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeRecord {
    /// The env that ran it.
    pub env: usize,
    /// Its index among that env's episodes (0 = the first).
    pub episode: usize,
    /// Whether it ended by termination (capsize or contact) rather than truncation.
    pub terminated: bool,
    /// Its statistics.
    pub stats: EpisodeStats,
    /// The parameters drawn for it.
    pub params: EpisodeParams,
}

/// Runs `episodes` episodes on every env (env i seeded `seed + i`, later episodes continuing
/// its stream) and returns them in the order they finished, then by env. The policy's actions
/// are the commands: a config's residual control is ignored (the built-in policies are the
/// references a residual policy is compared with).
pub fn evaluate(
    configs: &[Config],
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    num_threads: usize,
) -> Result<Vec<EpisodeRecord>, EnvError> {
    evaluate_cancellable(
        configs,
        policy,
        episodes,
        seed,
        num_threads,
        &Cancel::never(),
    )
}

/// [`evaluate`] that stops with [`EnvError::Interrupted`] once `cancel` is cancelled
/// (checked at every step). The policy's controller states are then those of the
/// interrupted episodes (reset its envs before using it again).
pub fn evaluate_cancellable(
    configs: &[Config],
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    num_threads: usize,
    cancel: &Cancel,
) -> Result<Vec<EpisodeRecord>, EnvError> {
    let configs = commands_as_given(configs);
    let mut env = BatchEnv::with_configs(&configs, AutoresetMode::SameStep, num_threads)?;
    evaluate_env_cancellable(&mut env, policy, episodes, seed, cancel)
}

/// [`evaluate`] on an existing batch (in `SameStep` mode).
pub fn evaluate_env(
    env: &mut BatchEnv,
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
) -> Result<Vec<EpisodeRecord>, EnvError> {
    evaluate_env_cancellable(env, policy, episodes, seed, &Cancel::never())
}

/// [`evaluate_env`] that stops with [`EnvError::Interrupted`] once `cancel` is cancelled
/// (checked at every step; the batch is then in the middle of its episodes).
pub fn evaluate_env_cancellable(
    env: &mut BatchEnv,
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    cancel: &Cancel,
) -> Result<Vec<EpisodeRecord>, EnvError> {
    let n = env.num_envs();
    check(policy, n)?;
    let total = records(n, episodes, MAX_EPISODE_RECORDS, "episodes")?;
    let mut out = Vec::new();
    try_reserve(&mut out, total, "episodes", "the episode records")?;
    env.reset(Seeds::Base(seed), None)?;
    for i in 0..n {
        policy.reset_env(i);
    }
    let mut params: Vec<EpisodeParams> = (0..n).map(|i| *env.episode_params(i)).collect();
    let mut done = vec![0usize; n];
    let mut actions = vec![0.0; n * ACT_DIM];
    let mut obs = env.plain_observations().to_vec();
    while done.iter().any(|&d| d < episodes) {
        cancel.check()?;
        policy.act_cancellable(&obs, &mut actions, cancel);
        cancel.check()?;
        env.step(&actions)?;
        for i in 0..n {
            if let Some((_, info)) = env.final_step(i) {
                if done[i] < episodes {
                    if let Some(stats) = info.episode {
                        out.push(EpisodeRecord {
                            env: i,
                            episode: done[i],
                            terminated: env.terminated(i),
                            stats,
                            params: params[i],
                        });
                    }
                }
                done[i] += 1;
                params[i] = *env.episode_params(i);
                policy.reset_env(i);
            }
        }
        obs.copy_from_slice(env.plain_observations());
    }
    Ok(out)
}

/// Per-step signals of one closed-loop run of `steps` steps (no autoreset: a run stops
/// recording an env once its episode ends), row-major `[env][step]`.
#[derive(Clone, Debug, Default)]
pub struct Trajectory {
    /// Number of envs.
    pub num_envs: usize,
    /// Number of steps recorded per env.
    pub steps: usize,
    /// Time at each step end, s.
    pub time_s: Vec<f64>,
    /// Roll, rad.
    pub roll_rad: Vec<f64>,
    /// Passive twin's roll, rad.
    pub passive_roll_rad: Vec<f64>,
    /// Actual pair angles [front, rear], rad.
    pub fin_angle_rad: Vec<[f64; 2]>,
    /// Commanded pair angles after the shield, rad.
    pub fin_command_rad: Vec<[f64; 2]>,
    /// Allowed intervals for the next command [front lo, front hi, rear lo, rear hi], rad.
    pub allowed_rad: Vec<[f64; 4]>,
    /// Wave moment, N·m.
    pub wave_moment_nm: Vec<f64>,
    /// Penetration depth, m.
    pub violation_m: Vec<f64>,
    /// Whether an obstacle is at its fin.
    pub obstacle_active: Vec<bool>,
    /// Whether an encounter was announced but not yet at its fin.
    pub obstacle_warning: Vec<bool>,
    /// Whether the env's episode was still running at that step.
    pub valid: Vec<bool>,
}

/// Runs every env for `steps` steps from a reset with `seed` (env i: `seed + i`) and records
/// its signals (residual control ignored, as in [`evaluate`]). `on_step` is called after every step with the policy (to record controller
/// state).
pub fn rollout<P: Policy + ?Sized>(
    configs: &[Config],
    policy: &mut P,
    steps: usize,
    seed: u64,
    num_threads: usize,
    on_step: impl FnMut(usize, &P),
) -> Result<Trajectory, EnvError> {
    rollout_cancellable(
        configs,
        policy,
        steps,
        seed,
        num_threads,
        &Cancel::never(),
        on_step,
    )
}

/// [`rollout`] that stops with [`EnvError::Interrupted`] once `cancel` is cancelled
/// (checked at every step). The policy's controller states are then those of the
/// interrupted episodes (reset its envs before using it again).
pub fn rollout_cancellable<P: Policy + ?Sized>(
    configs: &[Config],
    policy: &mut P,
    steps: usize,
    seed: u64,
    num_threads: usize,
    cancel: &Cancel,
    mut on_step: impl FnMut(usize, &P),
) -> Result<Trajectory, EnvError> {
    let n = configs.len();
    check(policy, n)?;
    let len = records(n, steps, MAX_ROLLOUT_RECORDS, "steps")?;
    let configs = commands_as_given(configs);
    let mut env = BatchEnv::with_configs(&configs, AutoresetMode::Disabled, num_threads)?;
    env.reset(Seeds::Base(seed), None)?;
    for i in 0..n {
        policy.reset_env(i);
    }
    let mut t = Trajectory {
        num_envs: n,
        steps,
        ..Trajectory::default()
    };
    let (a, w) = ("steps", "the recorded signals");
    t.time_s = try_vec(len, 0.0, a, w)?;
    t.roll_rad = try_vec(len, 0.0, a, w)?;
    t.passive_roll_rad = try_vec(len, 0.0, a, w)?;
    t.fin_angle_rad = try_vec(len, [0.0; 2], a, w)?;
    t.fin_command_rad = try_vec(len, [0.0; 2], a, w)?;
    t.allowed_rad = try_vec(len, [0.0; 4], a, w)?;
    t.wave_moment_nm = try_vec(len, 0.0, a, w)?;
    t.violation_m = try_vec(len, 0.0, a, w)?;
    t.obstacle_active = try_vec(len, false, a, w)?;
    t.obstacle_warning = try_vec(len, false, a, w)?;
    t.valid = try_vec(len, false, a, w)?;
    let mut actions = vec![0.0; n * ACT_DIM];
    let mut obs = env.plain_observations().to_vec();
    let mut running = vec![true; n];
    for k in 0..steps {
        if !running.iter().any(|&r| r) {
            break;
        }
        cancel.check()?;
        policy.act_cancellable(&obs, &mut actions, cancel);
        cancel.check()?;
        reset_ended(&mut env)?; // (their records stay invalid)
        env.step(&actions)?;
        on_step(k, policy);
        for (i, run) in running.iter_mut().enumerate() {
            if !*run {
                continue;
            }
            let j = i * steps + k;
            let info = env.info(i);
            let o = env.observation(i);
            t.time_s[j] = info.time_s;
            t.roll_rad[j] = info.roll_rad;
            t.passive_roll_rad[j] = info.passive_roll_rad;
            t.fin_angle_rad[j] = info.fin_angle_rad;
            t.fin_command_rad[j] = info.fin_command_rad;
            t.allowed_rad[j] =
                [obs::FRONT_LO, obs::FRONT_HI, obs::REAR_LO, obs::REAR_HI].map(|k| f64::from(o[k]));
            t.wave_moment_nm[j] = info.wave_moment_nm;
            t.violation_m[j] = info.violation_m;
            t.obstacle_active[j] = info.obstacle_active;
            t.obstacle_warning[j] = info.obstacle_warning;
            t.valid[j] = true;
            if env.terminated(i) || env.truncated(i) {
                *run = false;
            }
        }
        obs.copy_from_slice(env.plain_observations());
    }
    debug_assert_eq!(obs.len(), n * OBS_DIM);
    Ok(t)
}

/// Resets the envs of a `Disabled`-mode batch whose episode has ended, silently (continuing
/// their streams), so that the batch can step: a closed loop that records one episode per env
/// keeps stepping them, frozen, until every env's episode has ended.
fn reset_ended(env: &mut BatchEnv) -> Result<(), EnvError> {
    let ended: Vec<bool> = (0..env.num_envs()).map(|i| env.needs_reset(i)).collect();
    if ended.iter().any(|&e| e) {
        env.reset(Seeds::Continue, Some(&ended))?;
    }
    Ok(())
}

fn check<P: Policy + ?Sized>(policy: &P, n: usize) -> Result<(), EnvError> {
    if policy.num_envs() != n {
        return Err(EnvError::Length {
            argument: "policy (num_envs)",
            expected: n,
            got: policy.num_envs(),
        });
    }
    Ok(())
}

/// `configs` without residual control: the runner plays a policy's actions as the commands
/// (the built-in policies are the references; a residual config's `residual` section is
/// ignored here, as is done for every reference row beside a residual-trained policy).
fn commands_as_given(configs: &[Config]) -> Vec<Config> {
    configs
        .iter()
        .map(|c| {
            let mut c = c.clone();
            c.residual.policy = finstab_core::config::ResidualPolicy::None;
            c
        })
        .collect()
}

/// The random stream of the exploration noise of [`record_cancellable`]: stream `NOISE_STREAM` of the
/// ChaCha8 generator seeded with the episode's seed (the env's own draws use stream 0 of the
/// same seed), so an episode's noise depends on its seed alone, not on the batch it ran in.
pub const NOISE_STREAM: u64 = 0x6e6f_6973_6520_6578; // "noise ex"

/// The generator of the exploration noise of the episode seeded `seed` (see
/// [`NOISE_STREAM`]): each step draws two standard normals from it, front pair first.
pub fn noise_rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    let mut g = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    g.set_stream(NOISE_STREAM);
    g
}

/// The standard normals [`record_cancellable`] draws for the exploration noise of `num_envs`
/// episodes seeded `seed + i`, `steps` steps each: `[env][step][2]` (what a loop outside
/// Rust adds to reproduce its noisy actions bit for bit).
pub fn exploration_noise(seed: u64, num_envs: usize, steps: usize) -> Result<Vec<f64>, EnvError> {
    use rand_distr::{Distribution, StandardNormal};
    let len = records(num_envs, steps, MAX_ROLLOUT_RECORDS, "steps")?;
    let mut out = try_vec(len * ACT_DIM, 0.0, "steps", "the exploration noise")?;
    for (i, row) in out
        .chunks_mut((steps * ACT_DIM).max(1))
        .enumerate()
        .take(num_envs)
    {
        let mut g = noise_rng(seed.wrapping_add(i as u64));
        for z in row.iter_mut() {
            *z = StandardNormal.sample(&mut g);
        }
    }
    Ok(out)
}

/// Gaussian exploration on a behaviour policy's actions ([`record_cancellable`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Exploration {
    /// Standard deviation of the noise added to each action component, in action units
    /// (the action is the command / the angle limit, in [-1, 1]); 0 (default) = none.
    /// The noisy action is clipped to [-1, 1] and rounded to float32. Valid: finite, ≥ 0.
    pub noise_std: f64,
}

impl Exploration {
    /// `Ok` if the noise's standard deviation is valid (finite, ≥ 0), else the error naming
    /// the argument `noise`.
    pub fn check(&self) -> Result<(), EnvError> {
        let std = self.noise_std;
        if std.is_finite() && std >= 0.0 {
            return Ok(());
        }
        Err(EnvError::InvalidArgument {
            argument: "noise",
            message: format!(
                "the standard deviation of the exploration noise must be finite and ≥ 0 \
                 (action units), got {std}"
            ),
        })
    }
}

/// Every env's first episode of a [`record_cancellable`] call, step by step, row-major `[env][step]`
/// (entries beyond an env's [`Recording::lengths`] are zeros).
#[derive(Clone, Debug)]
pub struct Recording {
    /// Number of envs (episodes).
    pub num_envs: usize,
    /// Steps held per env (the episode length; an episode that terminates early is shorter).
    pub steps: usize,
    /// Observation width (the env's observation, with its history and preview).
    pub obs_dim: usize,
    /// Each episode's number of steps.
    pub lengths: Vec<usize>,
    /// The observations after the reset and after every step, `[env][step + 1][obs_dim]`.
    pub observations: Vec<f32>,
    /// The actions sent to the env (with the exploration noise), `[env][step][2]`.
    pub actions: Vec<f32>,
    /// The behaviour policy's actions before the noise, `[env][step][2]`.
    pub behaviour_actions: Vec<f32>,
    /// Rewards, `[env][step]`.
    pub rewards: Vec<f64>,
    /// Whether the step terminated the episode, `[env][step]`.
    pub terminations: Vec<bool>,
    /// Whether the step truncated the episode, `[env][step]`.
    pub truncations: Vec<bool>,
    /// The info after the reset and after every step (the chosen fields), rows
    /// `env × (steps + 1) + step`.
    pub infos: finstab_core::Columns,
    /// Number of obstacle encounters that reached their fin in each episode.
    pub encounters: Vec<u64>,
    /// Each episode's statistics and drawn parameters, in env order.
    pub episodes: Vec<EpisodeRecord>,
}

/// Runs one episode on every env (env i seeded `seed + i`, as [`evaluate`] and a
/// `FinStabVectorEnv` reset with `seed`) and records it step by step: the observations, the
/// actions sent (the policy's, plus `exploration`'s noise), the policy's own actions, the
/// rewards, terminations, truncations, the info fields chosen by `wanted` (one flag per
/// field of [`finstab_core::Fields::schema`] of `StepInfo`; None: all) after the reset and after every
/// step, and each episode's statistics. The residual control of a config is ignored, as in
/// [`evaluate`]. Stops with [`EnvError::Interrupted`] once `cancel` is cancelled.
pub fn record_cancellable(
    configs: &[Config],
    policy: &mut dyn Policy,
    seed: u64,
    exploration: Exploration,
    wanted: Option<&[bool]>,
    num_threads: usize,
    cancel: &Cancel,
) -> Result<Recording, EnvError> {
    use rand_distr::{Distribution, StandardNormal};

    let n = configs.len();
    check(policy, n)?;
    exploration.check()?;
    let std = exploration.noise_std;
    let configs = commands_as_given(configs);
    let mut env = BatchEnv::with_configs(&configs, AutoresetMode::Disabled, num_threads)?;
    let schema = <finstab_core::StepInfo as finstab_core::Fields>::schema();
    let steps = usize::try_from(env.max_episode_steps()).unwrap_or(usize::MAX);
    let rows = records(n, steps.saturating_add(1), MAX_ROLLOUT_RECORDS, "episodes")?;
    let d = env.obs_dim();
    let (a, w) = ("episodes", "the recorded episodes");
    let obs_len = rows.checked_mul(d).ok_or(EnvError::InvalidArgument {
        argument: a,
        message: "too many observations".into(),
    })?;
    let mut r = Recording {
        num_envs: n,
        steps,
        obs_dim: d,
        lengths: vec![0; n],
        observations: try_vec(obs_len, 0.0, a, w)?,
        actions: try_vec(n * steps * ACT_DIM, 0.0, a, w)?,
        behaviour_actions: try_vec(n * steps * ACT_DIM, 0.0, a, w)?,
        rewards: try_vec(n * steps, 0.0, a, w)?,
        terminations: try_vec(n * steps, false, a, w)?,
        truncations: try_vec(n * steps, false, a, w)?,
        infos: finstab_core::Columns::zeroed(&schema, wanted, rows),
        encounters: vec![0; n],
        episodes: Vec::with_capacity(n),
    };
    env.reset(Seeds::Base(seed), None)?;
    for i in 0..n {
        policy.reset_env(i);
    }
    let params: Vec<EpisodeParams> = (0..n).map(|i| *env.episode_params(i)).collect();
    let mut rngs: Vec<rand_chacha::ChaCha8Rng> = (0..n)
        .map(|i| noise_rng(seed.wrapping_add(i as u64)))
        .collect();
    let mut stats: Vec<Option<(EpisodeStats, bool)>> = vec![None; n];
    let mut active = vec![false; n];
    {
        let mut rows_w = r.infos.rows_mut(0);
        let mut writer = rows_w.first_mut();
        for (i, act) in active.iter_mut().enumerate() {
            r.observations[i * (steps + 1) * d..][..d].copy_from_slice(env.observation(i));
            let info = env.info(i);
            *act = info.obstacle_active;
            if let Some(wr) = writer.as_mut() {
                wr.set(i * (steps + 1), &info);
            }
        }
    }
    let mut actions = vec![0.0; n * ACT_DIM];
    let mut obs = env.plain_observations().to_vec();
    let mut running = vec![true; n];
    for k in 0..steps {
        if !running.iter().any(|&x| x) {
            break;
        }
        cancel.check()?;
        policy.act_cancellable(&obs, &mut actions, cancel);
        cancel.check()?;
        for i in 0..n {
            if !running[i] {
                continue; // (its action is not recorded, and its noise stream not drawn)
            }
            let j = (i * steps + k) * ACT_DIM;
            for p in 0..ACT_DIM {
                let beh = actions[i * ACT_DIM + p];
                r.behaviour_actions[j + p] = beh as f32;
                if std > 0.0 {
                    let z: f64 = StandardNormal.sample(&mut rngs[i]);
                    let a = (beh + std * z).clamp(-1.0, 1.0);
                    actions[i * ACT_DIM + p] = f64::from(a as f32);
                }
                r.actions[j + p] = actions[i * ACT_DIM + p] as f32;
            }
        }
        reset_ended(&mut env)?; // (their records are not written)
        env.step(&actions)?;
        let mut rows_w = r.infos.rows_mut(0);
        let mut writer = rows_w.first_mut();
        for i in 0..n {
            if !running[i] {
                continue;
            }
            let j = i * steps + k;
            r.observations[(i * (steps + 1) + k + 1) * d..][..d]
                .copy_from_slice(env.observation(i));
            r.rewards[j] = env.reward(i);
            r.terminations[j] = env.terminated(i);
            r.truncations[j] = env.truncated(i);
            let info = env.info(i);
            if info.obstacle_active && !active[i] {
                r.encounters[i] += 1;
            }
            active[i] = info.obstacle_active;
            if let Some(wr) = writer.as_mut() {
                wr.set(i * (steps + 1) + k + 1, &info);
            }
            r.lengths[i] = k + 1;
            if env.terminated(i) || env.truncated(i) {
                running[i] = false;
                stats[i] = info.episode.map(|s| (s, env.terminated(i)));
            }
        }
        obs.copy_from_slice(env.plain_observations());
    }
    for (i, s) in stats.into_iter().enumerate() {
        let (stats, terminated) = s.ok_or_else(|| EnvError::InvalidArgument {
            argument: "episodes",
            message: format!("env {i}'s episode did not end within its {steps} steps"),
        })?;
        r.episodes.push(EpisodeRecord {
            env: i,
            episode: 0,
            terminated,
            stats,
            params: params[i],
        });
    }
    Ok(r)
}
