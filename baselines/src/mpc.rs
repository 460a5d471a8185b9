//! A receding-horizon controller with wave preview: what knowing the next H seconds of the
//! sea buys a controller of these fins.
//!
//! At every `replan_steps`-th step the controller reads the ship's state from the
//! observation (roll, roll rate, the two pair angles), takes the wave slope α_m and the
//! uncertainty f over the next `horizon_s` seconds from the episode's recorded inputs (an
//! idealised wave radar: the exact coming wave moment, no further), and solves the bound's
//! problem over that window ([`crate::bound`]: the env's exact dynamics, the angle box, the
//! allowed intervals the shield will announce, the rate limit), with a terminal cost on the
//! roll energy left at the horizon's end: J = mean square roll over the window +
//! `terminal_s`/dt × (φ_N² + (φ̇_N/ω_n)²)/n, ω_n = √(C1/I) the natural roll frequency. It plays
//! the plan's commands until the next re-plan, warm-starting each solve from the previous
//! plan.
//!
//! It knows the episode's exact model (the hull with its spread) and its obstacle schedule,
//! like the bound; unlike the bound it sees the waves only `horizon_s` ahead and closes the
//! loop on the observed state. With an unbounded horizon it tends to the bound. With
//! [`MpcOptions::uncertainty_preview`] off it plans with f = 0 (the wave radar alone, what a
//! policy with `observation.wave_preview_s` but not `observation.uncertainty_preview` sees)
//! and meets the true f only through the states it observes.
//!
//! With the config's radar error (`observation.wave_preview_error`,
//! [`finstab_core::env::sensors`]) its wave preview is the radar's forecast rather than the
//! recorded wave: α̂ = (1 − ε²) α_m + ε √(1 − ε²) w at every RK4 stage, ε the error model's at
//! the stage's lead and w the env's own error sea (the same forecast as the observation's
//! preview at its samples, tested), so that "what a real radar buys" is measured beside what
//! an exact one buys. It reads the ship's state from the observation as measured (with the
//! sensors' noise and latency when configured), carrying a late measurement to the present
//! through the commands it sent since, on its model.

use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use finstab_core::engine::threads::ProcessPool;
use finstab_core::env::sensors::{preview_error_rms, radar_error_sea};
use finstab_core::inputs::{record, EpisodeInputs};
use finstab_core::waves::slope_at;
use finstab_core::{obs, AutoresetMode, BatchEnv, Config, EnvError, Seeds, OBS_DIM};

use crate::bound::{action_for, sqp, thread_pool, BoundError, Problem};
use crate::gains::{Gains, GainsError};
use crate::{Cancel, Policy};

/// Options of [`Mpc`]; [`Default`] holds every default. Like the bound's, they are its
/// "gains" for the command line and Python.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct MpcOptions {
    /// Preview horizon H, s. Default 5, valid (0, 60].
    #[schemars(range(max = 60.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "s"))]
    pub horizon_s: f64,
    /// Steps between re-plans. Default 2, valid 1–100.
    #[schemars(range(min = 1, max = 100))]
    pub replan_steps: usize,
    /// SQP iterations per plan (warm-started). Default 4, valid 1–100.
    #[schemars(range(min = 1, max = 100))]
    pub max_iterations: usize,
    /// Weight of the roll energy at the horizon's end, as seconds of roll (see the
    /// [module docs](self)). Default 2, valid [0, 600].
    #[schemars(range(min = 0.0, max = 600.0), extend("x-unit" = "s"))]
    pub terminal_s: f64,
    /// ρ of the bound's regulariser. Default 1e-7, valid [0, 1].
    #[schemars(range(min = 0.0, max = 1.0))]
    pub regularization: f64,
    /// Threads planning a batch's envs (0 = rayon's default: `RAYON_NUM_THREADS`, else every
    /// core; always a pool of the MPC's own, see the [crate docs](crate)). Default 0, valid
    /// 0–[`finstab_core::MAX_THREADS`].
    #[schemars(range(max = finstab_core::MAX_THREADS))]
    pub num_threads: usize,
    /// Whether the plans know the model uncertainty f over the horizon (true) or take f = 0
    /// (false: the wave preview alone). Default true; `uncertainty_preview` 1 or 0 in the
    /// gains.
    pub uncertainty_preview: bool,
}

impl Default for MpcOptions {
    fn default() -> Self {
        MpcOptions {
            horizon_s: 5.0,
            replan_steps: 2,
            max_iterations: 4,
            terminal_s: 2.0,
            regularization: 1e-7,
            num_threads: 0,
            uncertainty_preview: true,
        }
    }
}

impl Gains for MpcOptions {
    const SETS: &'static [&'static str] = &["default"];

    fn for_preset(_preset: &str) -> Self {
        MpcOptions::default()
    }

    fn named(name: &str, _preset: &str) -> Option<Self> {
        (name == "default").then(MpcOptions::default)
    }
}

/// One env's controller state.
#[derive(Clone, Debug, Default)]
struct Lane {
    inputs: Option<EpisodeInputs>,
    /// With the config's radar error (`observation.wave_preview_error`): the error sea w
    /// at every half substep of the episode, and the plans' window (the forecast filled in
    /// per plan).
    radar: Option<Radar>,
    /// Control steps of the sensors' latency (`observation.latency_steps`).
    latency: usize,
    /// With latency: the commands sent at every step of the episode, rad.
    sent: Vec<[f64; 2]>,
    plan: Plan,
    step: usize,
}

/// A receding-horizon plan (of [`Mpc`] and [`crate::observer::MpcObserver`]): the commands
/// from step `from` on, rad, and the solves that failed.
#[derive(Clone, Debug, Default)]
pub(crate) struct Plan {
    from: usize,
    u: Vec<[f64; 2]>,
    /// Plans whose solve failed (the previous plan was kept).
    pub(crate) failures: usize,
}

impl Plan {
    /// Whether step `k` needs a new plan: none yet, or `replan_steps` of it played.
    pub(crate) fn stale(&self, k: usize, replan_steps: usize) -> bool {
        self.u.is_empty() || k - self.from >= replan_steps.min(self.u.len())
    }

    /// Solves `pb` for the steps from `k` on, warm-started from the rest of the current
    /// plan (then its last command held): the solution becomes the plan; a failed solve is
    /// counted and the old plan kept; a cancelled one changes nothing (the caller drops
    /// this step's actions).
    pub(crate) fn solve(
        &mut self,
        pb: &Problem<'_>,
        k: usize,
        max_iterations: usize,
        cancel: &Cancel,
    ) {
        let skip = (k - self.from).min(self.u.len());
        match sqp(pb, &self.u[skip..], max_iterations, 1e-6, cancel) {
            Ok(r) => {
                self.u = r.u;
                self.from = k;
            }
            Err(BoundError::Env(EnvError::Interrupted)) => {}
            Err(_) => self.failures += 1,
        }
    }

    /// The plan's command for step `k` (rad), or `hold` past its end.
    pub(crate) fn command(&self, k: usize, hold: [f64; 2]) -> [f64; 2] {
        self.u.get(k - self.from).copied().unwrap_or(hold)
    }

    /// Forgets the plan (a new episode), keeping the count of failures.
    pub(crate) fn clear(&mut self) {
        self.u.clear();
        self.from = 0;
    }

    /// Whether there is a plan.
    pub(crate) fn is_empty(&self) -> bool {
        self.u.is_empty()
    }

    /// The step the plan starts at.
    pub(crate) fn from(&self) -> usize {
        self.from
    }
}

/// The terminal weights of a window of `n` steps of `dt_s` seconds: `terminal_s` seconds of
/// the roll energy φ² + φ̇²/ω_n² (ω_n² = `omega2`, 1/s²; see the [module docs](self)).
pub(crate) fn terminal_weights(terminal_s: f64, dt_s: f64, n: usize, omega2: f64) -> [f64; 2] {
    let w = terminal_s / dt_s / n as f64;
    [w, if omega2 > 0.0 { w / omega2 } else { 0.0 }]
}

/// Runs `act` on every env's lane and observation row (`OBS_DIM` values each) on `pool`'s
/// `threads` threads (on the calling thread alone if they cannot be created), writing each
/// env's two actions; once `cancel` is cancelled the envs not done yet are skipped (their
/// actions left as they were).
pub(crate) fn act_lanes<L: Send>(
    pool: &mut Pool,
    threads: usize,
    lanes: &mut [L],
    obs_rows: &[f32],
    actions: &mut [f64],
    cancel: &Cancel,
    act: impl Fn(&mut L, &[f32]) -> [f64; 2] + Sync,
) {
    let one = |((lane, a), row): ((&mut L, &mut [f64]), &[f32])| {
        if !cancel.is_cancelled() {
            a.copy_from_slice(&act(lane, row));
        }
    };
    match pool.current(threads) {
        Ok(p) => p.install(|| {
            lanes
                .par_iter_mut()
                .zip(actions.par_chunks_mut(2))
                .zip(obs_rows.par_chunks(OBS_DIM))
                .for_each(one)
        }),
        Err(_) => lanes
            .iter_mut()
            .zip(actions.chunks_mut(2))
            .zip(obs_rows.chunks(OBS_DIM))
            .for_each(one),
    }
}

/// A batch of one env on `cfg`, reset with `seed`: its first episode, for what a controller
/// reads of it at `prepare` (the drawn parameters, the wave components).
pub(crate) fn first_episode(cfg: &Config, seed: u64) -> Result<BatchEnv, EnvError> {
    let mut env = BatchEnv::new(1, cfg, AutoresetMode::Disabled, 1)?;
    env.reset(Seeds::Base(seed), None)?;
    Ok(env)
}

/// What an MPC planning on a radar with error needs: the error sea and the error model.
#[derive(Clone, Debug)]
struct Radar {
    /// w at every half substep of the episode (as `EpisodeInputs::alpha_rad`), rad.
    w: Vec<f64>,
    /// The observation config (its error model, [`preview_error_rms`]).
    observation: finstab_core::config::ObservationConfig,
    /// The plans' window: the episode's constants, with the forecast as its wave.
    window: EpisodeInputs,
}

impl Radar {
    /// The radar of the first episode of an env on `cfg` reset with `seed` whose recorded
    /// inputs are `inp`: the env's own error sea ([`radar_error_sea`]).
    fn new(cfg: &Config, seed: u64, inp: &EpisodeInputs) -> Result<Radar, EnvError> {
        let sea = radar_error_sea(first_episode(cfg, seed)?.wave_components(0), seed);
        let h = inp.dt_s / inp.half_steps() as f64;
        let w = (0..inp.alpha_rad.len())
            .map(|j| slope_at(&sea, j as f64 * h))
            .collect();
        let mut window = inp.clone();
        window.steps = 0;
        window.alpha_rad.clear();
        window.uncertainty_rad_s2.clear();
        window.allowed_rad.clear();
        Ok(Radar {
            w,
            observation: cfg.observation.clone(),
            window,
        })
    }

    /// Fills the window with the radar's forecast at step `k` over `n` steps: α̂ =
    /// (1 − ε²) α + ε √(1 − ε²) w at every half substep, ε of its lead; f and the allowed
    /// intervals as recorded.
    fn fill(&mut self, inp: &EpisodeInputs, k: usize, n: usize) {
        let n2 = inp.half_steps();
        let h = inp.dt_s / n2 as f64;
        let (j0, len) = (k * n2, n * n2 + 1);
        let win = &mut self.window;
        win.steps = n;
        win.alpha_rad.clear();
        win.alpha_rad.extend((0..len).map(|j| {
            let e = preview_error_rms(&self.observation, j as f64 * h);
            let keep = 1.0 - e * e;
            keep * inp.alpha_rad[j0 + j] + e * keep.sqrt() * self.w[j0 + j]
        }));
        win.uncertainty_rad_s2.clear();
        win.uncertainty_rad_s2
            .extend_from_slice(&inp.uncertainty_rad_s2[j0..j0 + len]);
        win.allowed_rad.clear();
        win.allowed_rad
            .extend_from_slice(&inp.allowed_rad[k..k + n]);
    }
}

/// The MPC's threads, built on first use (a clone builds its own; a forked child rebuilds
/// them).
#[derive(Debug, Default)]
pub(crate) struct Pool(Option<ProcessPool>);

impl Clone for Pool {
    fn clone(&self) -> Self {
        Pool(None)
    }
}

impl Pool {
    /// The pool of `threads` threads (built now if there is none, rebuilt in a forked child).
    pub(crate) fn current(&mut self, threads: usize) -> Result<&rayon::ThreadPool, BoundError> {
        let p = match &mut self.0 {
            Some(p) => p,
            none => none.insert(thread_pool(threads)?),
        };
        Ok(p.current()?)
    }
}

/// The receding-horizon controller over a batch: env i runs the first episode of its config
/// reset with seed `seed + i` ([`Mpc::prepare`]), with the waves previewed `horizon_s` ahead.
#[derive(Clone, Debug)]
pub struct Mpc {
    configs: Vec<Config>,
    opts: MpcOptions,
    seed: Option<u64>,
    lanes: Vec<Lane>,
    pool: Pool,
}

impl Mpc {
    /// A controller over one env per config; nothing is recorded until [`Mpc::prepare`].
    pub fn new(configs: &[Config], opts: MpcOptions) -> Result<Mpc, GainsError> {
        Gains::validate(&opts)?;
        Ok(Mpc {
            configs: configs.to_vec(),
            opts,
            seed: None,
            lanes: vec![Lane::default(); configs.len()],
            pool: Pool::default(),
        })
    }

    /// Records the first episode of every env (env i seeded `seed + i`), whose waves it
    /// previews.
    pub fn prepare(&mut self, seed: u64) -> Result<(), BoundError> {
        self.prepare_cancellable(seed, &Cancel::never())
    }

    /// [`Mpc::prepare`] that stops with [`EnvError::Interrupted`] once `cancel` is
    /// cancelled (checked before each env's recording); the controller then keeps what it
    /// had prepared before.
    pub fn prepare_cancellable(&mut self, seed: u64, cancel: &Cancel) -> Result<(), BoundError> {
        self.pool.current(self.opts.num_threads)?;
        let mut lanes = Vec::with_capacity(self.configs.len());
        for (i, cfg) in self.configs.iter().enumerate() {
            cancel.check()?;
            let s = seed.wrapping_add(i as u64);
            let mut inputs = record(cfg, s)?;
            if !self.opts.uncertainty_preview {
                // The plans' model without f: the env still integrates it.
                inputs.uncertainty_rad_s2.fill(0.0);
            }
            let radar = if cfg.observation.wave_preview_error {
                Some(Radar::new(cfg, s, &inputs)?)
            } else {
                None
            };
            lanes.push(Lane {
                inputs: Some(inputs),
                radar,
                latency: cfg.observation.latency_steps as usize,
                ..Lane::default()
            });
        }
        self.lanes = lanes;
        self.seed = Some(seed);
        Ok(())
    }

    /// The seed of the prepared episodes.
    pub fn seed(&self) -> Option<u64> {
        self.seed
    }

    /// The options.
    pub fn options(&self) -> &MpcOptions {
        &self.opts
    }

    /// Plans that failed to solve (the previous plan was played), over every env.
    pub fn failures(&self) -> usize {
        self.lanes.iter().map(|l| l.plan.failures).sum()
    }

    /// The wave env `i`'s plan at step `k` sees over `n` steps, at every half substep, rad:
    /// the episode's recorded α_m, or, with the config's radar error
    /// (`observation.wave_preview_error`), the radar's forecast, the same as the
    /// observation's preview at its samples. `None` before [`Mpc::prepare`] or past the
    /// episode's end.
    pub fn preview(&mut self, i: usize, k: usize, n: usize) -> Option<Vec<f64>> {
        let lane = self.lanes.get_mut(i)?;
        let inp = lane.inputs.as_ref()?;
        if k + n > inp.steps {
            return None;
        }
        let n2 = inp.half_steps();
        Some(match lane.radar.as_mut() {
            Some(r) => {
                r.fill(inp, k, n);
                r.window.alpha_rad.clone()
            }
            None => inp.alpha_rad[k * n2..=(k + n) * n2].to_vec(),
        })
    }

    /// Whether [`Mpc::prepare`] was called.
    pub fn is_prepared(&self) -> bool {
        self.seed.is_some()
    }

    fn plan(opts: &MpcOptions, lane: &mut Lane, row: &[f32], cancel: &Cancel) -> [f64; 2] {
        let Some(inp) = lane.inputs.as_ref() else {
            return [0.0; 2];
        };
        let k = lane.step;
        lane.step += 1;
        if k >= inp.steps {
            return [0.0; 2];
        }
        if lane.plan.stale(k, opts.replan_steps) {
            let n = ((opts.horizon_s / inp.dt_s).round() as usize).clamp(1, inp.steps - k);
            let mut start = [obs::ROLL, obs::ROLL_RATE, obs::FIN_FRONT, obs::FIN_REAR]
                .map(|j| f64::from(row[j]));
            // With the sensors' latency the measured state is `latency` steps old (the reset
            // state until the episode is that old): carried to now through the commands sent
            // since, on the plans' model.
            for (j, &c) in lane
                .sent
                .iter()
                .enumerate()
                .skip(k.saturating_sub(lane.latency))
            {
                let fins = [start[2], start[3]];
                let (x, v) = inp.roll_step(j, (start[0], start[1]), fins, c);
                let f = inp.fin_at(fins, c, inp.dt_s);
                start = [x, v, f[0], f[1]];
            }
            let omega2 = inp.c1 * inp.inv_inertia;
            let terminal = terminal_weights(opts.terminal_s, inp.dt_s, n, omega2);
            let pb = match lane.radar.as_mut() {
                Some(r) => {
                    r.fill(inp, k, n);
                    Problem::window(&r.window, 0, n, start, terminal, opts.regularization)
                }
                None => Problem::window(inp, k, n, start, terminal, opts.regularization),
            };
            lane.plan.solve(&pb, k, opts.max_iterations, cancel);
        }
        let c = lane.plan.command(
            k,
            [
                f64::from(row[obs::FIN_FRONT]),
                f64::from(row[obs::FIN_REAR]),
            ],
        );
        let a = action_for(c, inp.max_angle_rad, inp.allowed_rad[k]);
        if lane.latency > 0 {
            lane.sent.push(inp.command(k, a));
        }
        a
    }
}

impl Policy for Mpc {
    fn num_envs(&self) -> usize {
        self.configs.len()
    }
    fn reset_env(&mut self, i: usize) {
        let l = &mut self.lanes[i];
        l.step = 0;
        l.plan.clear();
        l.sent.clear();
    }
    fn act(&mut self, obs_rows: &[f32], actions: &mut [f64]) {
        self.act_cancellable(obs_rows, actions, &Cancel::never());
    }

    /// Plans every env on the MPC's pool (on the calling thread alone if its threads cannot
    /// be created); once `cancel` is cancelled the envs not planned yet are skipped (their
    /// actions left as they were, their step not advanced).
    fn act_cancellable(&mut self, obs_rows: &[f32], actions: &mut [f64], cancel: &Cancel) {
        let opts = self.opts;
        act_lanes(
            &mut self.pool,
            opts.num_threads,
            &mut self.lanes,
            obs_rows,
            actions,
            cancel,
            |lane, row| Mpc::plan(&opts, lane, row, cancel),
        );
    }
}
