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
        // Ended envs are frozen: reset them silently (their records stay invalid).
        let ended: Vec<bool> = (0..n).map(|i| env.needs_reset(i)).collect();
        if ended.iter().any(|&e| e) {
            env.reset(Seeds::Continue, Some(&ended))?;
        }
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
