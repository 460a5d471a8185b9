//! The exogenous inputs of one episode: everything its trajectory depends on besides the
//! fin commands, recorded ahead of time for a solver that knows the future (the
//! clairvoyant bound of `finstab-baselines`).
//!
//! An episode of env `i` seeded `s` is fixed, before any action, by its seed: the drawn
//! parameters (hull spread, speed, initial roll), the wave slope α_m and the uncertainty f
//! at every RK4 stage time, and the obstacle encounters, hence each pair's allowed interval
//! at every step. None of these depends on the actions (the random stream draws the
//! encounters at times fixed by the schedule, not by the ship's motion), so
//! [`record`] computes them with the env's own code: the same reset, the same phasor
//! recursion, the same shield intervals, in the same floating-point operations. Integrating
//! [`EpisodeInputs::roll_step`]'s equations with these inputs and any command sequence gives
//! the env's roll for that sequence, bit for bit in the tests of `finstab-baselines`.

use crate::config::Config;
use crate::env::episode::EpisodeParams;
use crate::env::observation::OBS_DIM;
use crate::env::{reset_lane, Cold, Consts, Hot, LaneMut};
use crate::error::{try_vec, EnvError};
use crate::fins::NUM_PAIRS;
use crate::kernel::{fill_slopes, rotate_phasor, Block, Simd};
use crate::obstacles::Encounter;
use crate::shield;
use crate::waves::{bank_len, init_bank};

/// Longest episode [`record`] records, steps (2²⁴: 10⁶ s at the default dt).
pub const MAX_RECORDED_STEPS: usize = 1 << 24;

/// The exogenous inputs of one episode (see the [module docs](self)), in SI.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeInputs {
    /// Control step dt, s.
    pub dt_s: f64,
    /// RK4 substeps per control step.
    pub substeps: u32,
    /// Steps recorded (the episode length, `sim.episode_s / sim.dt_s`).
    pub steps: usize,
    /// `sim.warmup_s`: the statistics (and the bound's cost) cover the steps ending after
    /// it, s.
    pub warmup_s: f64,
    /// Capsize angle, rad.
    pub capsize_rad: f64,
    /// Mechanical fin limit, rad.
    pub max_angle_rad: f64,
    /// Fin rate limit, rad/s (+∞ without one).
    pub rate_rad_s: f64,
    /// Stall angle of the effective angle of attack, rad.
    pub stall_rad: f64,
    /// 1 / I of this episode's hull (with its spread), 1/(kg·m²).
    pub inv_inertia: f64,
    /// B1, N·m·s/rad.
    pub b1: f64,
    /// B2, N·m·s²/rad².
    pub b2: f64,
    /// C1, N·m/rad.
    pub c1: f64,
    /// C2, N·m/rad³.
    pub c2: f64,
    /// C3, N·m/rad⁵.
    pub c3: f64,
    /// A pair's roll moment per rad of effective angle at this speed, N·m/rad.
    pub pair_gain_nm_per_rad: f64,
    /// l_f / v: the effective angle's roll-rate term per rad/s, s.
    pub lift_lag_s: f64,
    /// Roll at t = 0, rad.
    pub initial_roll_rad: f64,
    /// Roll rate at t = 0, rad/s.
    pub initial_roll_rate_rad_s: f64,
    /// α_m at every half substep, rad: index j is t = j·h/2 (h = dt / substeps), so
    /// control step k covers `[k·2·substeps, (k+1)·2·substeps]`; `steps·2·substeps + 1`
    /// values.
    pub alpha_rad: Vec<f64>,
    /// The uncertainty f at the same times, rad/s².
    pub uncertainty_rad_s2: Vec<f64>,
    /// The shield's interval of each pair for the command of step k, rad (`[-max, max]`
    /// where no obstacle is announced or present).
    pub allowed_rad: Vec<[(f64, f64); NUM_PAIRS]>,
    /// Whether the shield projects commands (`project` mode).
    pub project: bool,
    /// The episode's drawn parameters.
    pub params: EpisodeParams,
    /// The encounters that were announced or present during the episode.
    pub encounters: Vec<Encounter>,
}

impl EpisodeInputs {
    /// Half substeps per control step (`2 · substeps`).
    pub fn half_steps(&self) -> usize {
        2 * self.substeps as usize
    }

    /// Time at the end of step `k` (0-based), s, computed as the env computes it.
    pub fn step_end_s(&self, k: usize) -> f64 {
        (k + 1) as f64 * self.dt_s
    }

    /// Whether the roll at the end of step `k` counts in the statistics (ends after the
    /// warm-up).
    pub fn counts(&self, k: usize) -> bool {
        self.step_end_s(k) > self.warmup_s
    }

    /// The pair angles τ into step (s) after a step that starts at `start` (rad) with
    /// commands `cmd` (rad): the env's rate-limited servo.
    pub fn fin_at<T: RollScalar>(
        &self,
        start: [T; NUM_PAIRS],
        cmd: [T; NUM_PAIRS],
        tau: f64,
    ) -> [T; 2] {
        let travel = if self.rate_rad_s.is_infinite() {
            f64::INFINITY
        } else {
            self.rate_rad_s * tau
        };
        [0, 1].map(|p| start[p] + (cmd[p] - start[p]).clamp_select(-travel, travel))
    }

    /// The pair-angle commands (rad) the env makes of action `action` at step `k`:
    /// clipped to [-1, 1], scaled by the limit, projected into the allowed interval in
    /// `project` mode.
    pub fn command(&self, k: usize, action: [f64; NUM_PAIRS]) -> [f64; NUM_PAIRS] {
        [0, 1].map(|p| {
            shield::command(
                action[p],
                self.max_angle_rad,
                self.allowed_rad[k][p],
                self.project,
            )
            .0
        })
    }

    /// The ship's roll over control step `k` from `state` with the fins at `start` (rad)
    /// commanded to `cmd` (rad, after [`EpisodeInputs::command`]): the env's RK4, its
    /// stage times and its order of operations (the kernel's, one lane). Returns the state
    /// at the step's end. Generic over the number type, so that a solver can run it on
    /// dual numbers for its Jacobians ([`RollScalar`]); on `f64` it is the env's
    /// arithmetic, bit for bit.
    pub fn roll_step<T: RollScalar>(
        &self,
        k: usize,
        state: (T, T),
        start: [T; NUM_PAIRS],
        cmd: [T; NUM_PAIRS],
    ) -> (T, T) {
        let c = T::constant;
        let n2 = self.half_steps();
        let j0 = k * n2;
        let h = self.dt_s / self.substeps as f64;
        let tau = |j: usize| {
            if j == n2 {
                self.dt_s
            } else {
                self.dt_s * j as f64 / n2 as f64
            }
        };
        let acc = |x: T, v: T, j: usize, d: [T; 2]| {
            let x2 = x * x;
            let restoring = x * (c(self.c1) + x2 * (c(self.c2) + x2 * c(self.c3)));
            let damping = v * (c(self.b1) + c(self.b2) * v.abs());
            let mut m = -damping - restoring - c(self.c1) * c(self.alpha_rad[j0 + j]);
            let induced = v * c(self.lift_lag_s);
            let ef = (d[0] + induced).clamp_select(-self.stall_rad, self.stall_rad);
            let er = (d[1] + induced).clamp_select(-self.stall_rad, self.stall_rad);
            m = m - c(self.pair_gain_nm_per_rad) * (ef + er);
            m * c(self.inv_inertia) + c(self.uncertainty_rad_s2[j0 + j])
        };
        let (mut x, mut v) = state;
        let (half, sixth) = (c(0.5 * h), c(h / 6.0));
        let (two, full) = (c(2.0), c(h));
        for s in 0..self.substeps as usize {
            let j = 2 * s;
            let d = [j, j + 1, j + 2].map(|i| self.fin_at(start, cmd, tau(i)));
            let k1x = v;
            let k1v = acc(x, v, j, d[0]);
            let k2x = v + half * k1v;
            let k2v = acc(x + half * k1x, k2x, j + 1, d[1]);
            let k3x = v + half * k2v;
            let k3v = acc(x + half * k2x, k3x, j + 1, d[1]);
            let k4x = v + full * k3v;
            let k4v = acc(x + full * k3x, k4x, j + 2, d[2]);
            x = x + sixth * (k1x + two * k2x + two * k3x + k4x);
            v = v + sixth * (k1v + two * k2v + two * k3v + k4v);
        }
        (x, v)
    }
}

/// The number type [`EpisodeInputs::roll_step`] computes in: `f64` (the env's arithmetic)
/// or a solver's dual numbers (value and derivatives). The non-smooth operations are the
/// env's: `abs` and a clamp by compare-and-select on the value (the bounds are constants,
/// so a clamped result has zero derivative).
pub trait RollScalar:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Neg<Output = Self>
{
    /// A constant.
    fn constant(x: f64) -> Self;
    /// The value.
    fn value(self) -> f64;
    /// |self|.
    fn abs(self) -> Self;
    /// `self` clamped to `[lo, hi]` as the env clamps ([`crate::fins`]: `lo` if below,
    /// then `hi` if above).
    fn clamp_select(self, lo: f64, hi: f64) -> Self;
}

impl RollScalar for f64 {
    #[inline(always)]
    fn constant(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn value(self) -> f64 {
        self
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn clamp_select(self, lo: f64, hi: f64) -> Self {
        crate::fins::clamp_select(self, lo, hi)
    }
}

/// Records the exogenous inputs of the first episode of an env on `config` reset with
/// `seed` (what env `i` of a batch reset with seed `s` runs when `seed = s + i`).
pub fn record(config: &Config, seed: u64) -> Result<EpisodeInputs, EnvError> {
    config.validate()?;
    let k = Consts::new(config);
    let steps = usize::try_from(k.max_steps)
        .ok()
        .filter(|&n| n <= MAX_RECORDED_STEPS)
        .ok_or_else(|| EnvError::InvalidArgument {
            argument: "config (sim.episode_s)",
            message: format!(
                "{} steps is more than the {MAX_RECORDED_STEPS} steps one recording holds",
                k.max_steps
            ),
        })?;
    let components = config.waves.components as usize;
    let mut block = Block::<1>::inert();
    let mut bank = try_vec(bank_len(components, 1), 0.0, "config", "the wave phasors")?;
    init_bank(&mut bank, components, 1);
    let mut hot = Hot::new(0);
    let mut cold = Cold::new(components)?;
    let mut row = [0.0f32; OBS_DIM];
    reset_lane(
        &k,
        LaneMut {
            block: &mut block,
            bank: &mut bank,
            lane: 0,
            hot: &mut hot,
            cold: &mut cold,
            row: &mut row,
        },
        Some(seed),
    );
    let n2 = 2 * k.substeps as usize;
    let what = "the episode's inputs";
    let mut slopes = try_vec(steps * n2, [0.0f64; 1], "config (sim.episode_s)", what)?;
    fill_slopes(Simd::detect(), &mut bank, components, &mut slopes);
    let mut alpha = try_vec(steps * n2 + 1, 0.0, "config (sim.episode_s)", what)?;
    alpha[0] = block.alpha[0];
    for (a, s) in alpha[1..].iter_mut().zip(&slopes) {
        *a = s[0];
    }
    let mut unc = try_vec(steps * n2 + 1, 0.0, "config (sim.episode_s)", what)?;
    unc[0] = block.unc[0];
    let (mut re, mut im) = (block.unc_re[0], block.unc_im[0]);
    for f in unc[1..].iter_mut() {
        (re, im) = rotate_phasor(re, im, block.unc_rot_re[0], block.unc_rot_im[0]);
        *f = im;
    }
    // The encounters and shield intervals, in the order of the env's step: the interval of
    // the command of step k is the one observed at its start (`env::observe`), the
    // encounter advances at the step's end (`env::finish_step`).
    let mut allowed = try_vec(
        steps,
        [(0.0, 0.0); NUM_PAIRS],
        "config (sim.episode_s)",
        what,
    )?;
    let mut encounters: Vec<Encounter> = Vec::new();
    for (step, a) in allowed.iter_mut().enumerate() {
        let t = step as f64 * k.dt;
        *a = shield::allowed_intervals(hot.encounter.as_ref(), t, k.dt, k.rate, k.max_angle);
        if let Some(e) = hot.encounter {
            if (e.warning_at(t) || e.active_at(t)) && encounters.last() != Some(&e) {
                encounters.push(e);
            }
        }
        let t_end = (step + 1) as f64 * k.dt;
        k.obstacles.advance(
            &mut cold.rng,
            &mut hot.encounter,
            &mut hot.next_schedule_index,
            t_end,
        );
    }
    Ok(EpisodeInputs {
        dt_s: k.dt,
        substeps: k.substeps,
        steps,
        warmup_s: config.sim.warmup_s,
        capsize_rad: k.capsize_rad,
        max_angle_rad: k.max_angle,
        rate_rad_s: k.rate,
        stall_rad: block.stall[0],
        inv_inertia: block.inv_i[0],
        b1: block.b1[0],
        b2: block.b2[0],
        c1: block.c1[0],
        c2: block.c2[0],
        c3: block.c3[0],
        pair_gain_nm_per_rad: block.gain[0],
        lift_lag_s: block.lv[0],
        initial_roll_rad: block.roll[0],
        initial_roll_rate_rad_s: block.rate[0],
        alpha_rad: alpha,
        uncertainty_rad_s2: unc,
        allowed_rad: allowed,
        project: k.project,
        params: cold.params,
        encounters,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{AutoresetMode, BatchEnv, Seeds};

    /// The env's own trajectory under a command sequence equals the recorded inputs
    /// integrated with [`EpisodeInputs::roll_step`], bit for bit, with obstacles on.
    fn replay_matches(cfg: &Config, seed: u64) {
        let inputs = record(cfg, seed).unwrap();
        let mut env = BatchEnv::new(1, cfg, AutoresetMode::Disabled, 1).unwrap();
        env.reset(Seeds::Base(seed), None).unwrap();
        assert_eq!(*env.episode_params(0), inputs.params);
        let (mut state, mut fin) = (
            (inputs.initial_roll_rad, inputs.initial_roll_rate_rad_s),
            [0.0; 2],
        );
        for k in 0..inputs.steps {
            let t = k as f64 * 0.013;
            let action = [(t * 1.3).sin() * 1.2, (t * 0.7).cos() * 0.9];
            env.step(&action).unwrap();
            let cmd = inputs.command(k, action);
            state = inputs.roll_step(k, state, fin, cmd);
            fin = inputs.fin_at(fin, cmd, inputs.dt_s);
            let info = env.info(0);
            assert_eq!(info.roll_rad, state.0, "step {k}");
            assert_eq!(info.fin_command_rad, cmd, "step {k}");
            assert_eq!(info.fin_angle_rad, fin, "step {k}");
            if env.terminated(0) {
                break;
            }
        }
    }

    #[test]
    fn the_recorded_inputs_reproduce_the_env() {
        let mut cfg = Config::default();
        cfg.sim.episode_s = 120.0;
        replay_matches(&cfg, 3);
        cfg.obstacles.mean_gap_s = crate::Sampled::Fixed(15.0);
        replay_matches(&cfg, 11);
        let paper = Config::preset("paper").unwrap();
        replay_matches(&paper, 0);
    }

    #[test]
    fn inputs_have_their_lengths_and_the_encounters() {
        let mut cfg = Config::default();
        cfg.obstacles.mean_gap_s = crate::Sampled::Fixed(10.0);
        let r = record(&cfg, 5).unwrap();
        assert_eq!(r.steps, 2000);
        assert_eq!(r.alpha_rad.len(), 2000 * 4 + 1);
        assert_eq!(r.uncertainty_rad_s2.len(), r.alpha_rad.len());
        assert!(!r.encounters.is_empty());
        assert!(r.allowed_rad.iter().any(|a| a[0].1 < r.max_angle_rad
            || a[1].1 < r.max_angle_rad
            || a[0].0 > -r.max_angle_rad
            || a[1].0 > -r.max_angle_rad));
        assert!(r.counts(200) && !r.counts(198));
    }
}
