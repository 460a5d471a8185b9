//! `mpc-observer`: the receding-horizon controller of [`crate::mpc`] without clairvoyance.
//!
//! It never reads an episode's recorded inputs. What it uses is what a ship has:
//! - the observation (with the sensors' noise and latency when the config has them,
//!   [`finstab_core::env::sensors`]): roll, roll rate, the shield's allowed intervals;
//! - the nominal model of the hull and fins ([`crate::nominal`]: the configured coefficients,
//!   without the per-episode spread) at the ship's speed;
//! - the sea's *statistics* of the episode: spectrum family, Hs, T0, JONSWAP γ, heading,
//!   slope factor and speed (what a ship's wave estimator or a forecast gives), read at
//!   [`MpcObserver::prepare`] from the episode's drawn parameters, never its wave components
//!   or phases;
//! - its sensors' datasheet (the configured noise and latency) and its own past commands.
//!
//! # The observer
//! The lumped disturbance d(t) (rad/s²: the wave moment −C1 α_m / I, the paper's
//! uncertainty f, and whatever the nominal model misses) is modelled as the sum of M
//! damped oscillators driven by white noise (the linear wave models of dynamic positioning,
//! e.g. Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2011, §10.2.1,
//! here a bank of them): mode k, p̈ + 2ζ_k ω_k ṗ + ω_k² p = σ_k w, with d = Σ p_k. The modes
//! are fitted to the episode's disturbance spectrum, (C1/I)² (r sin β)² S_α at the encounter
//! frequency |ω − ω² U cos β / g|, over the band [`FIT_BAND`] × ω_p (the sea's, not the
//! simulator's [`omega_min_factor`, `omega_max_factor`]: a model of the sea, not of its
//! discretisation), split into M bands of equal variance: ω_k the band's mean frequency,
//! ζ_k = √3 × its standard deviation / ω_k (the half-power width of a resonator equal to the
//! band's width), σ_k² = 4 ζ_k ω_k³ × its variance (the resonator's output variance equals
//! the band's). [`disturbance_modes`] fits them.
//!
//! An extended Kalman filter estimates roll, roll rate and the 2M mode states from the
//! measured roll and roll rate: the prediction is the env's own RK4 of the nominal hull
//! ([`EpisodeInputs::roll_step`]) with the mode bank's mean disturbance over the step and
//! the fins' servo run from the controller's own commands, linearised by finite differences
//! (roll and rate) and through the disturbance at mid-step (the modes); the measurement noise
//! is the configured one times `measurement_noise_factor` (4: the filter trusts noisy
//! measurements less than their datasheet; floored at the float32 observation's rounding),
//! the process noise the modes' and `model_noise_rad_s2` on the roll acceleration. With
//! `latency_steps` = L the filter runs L steps behind (the measurement at step k is of step
//! k − L) and its estimate is carried to the present through the last L commands.
//!
//! # The plan
//! The forecast of d over the horizon is the mode bank's mean (each mode a damped
//! oscillation from its estimated state); the plan is the bound's SQP
//! ([`crate::bound`]) on the nominal model with that forecast as the disturbance, the
//! allowed intervals of now held over the horizon (the shield's future is not observed
//! beyond its warning), and [`crate::mpc`]'s terminal cost. Every input is known at the
//! time of the step, so the controller is causal: an episode whose waves change after t gets
//! the same commands before t (tested).
//!
//! The defaults (128 modes over the band [`FIT_BAND`], a damping floor of 0.002, a 1.5 s
//! horizon, 5 s of terminal roll) were chosen by measurement; the alternatives tried (fewer
//! modes, a split weighted by the roll's response, planning on the slow modes only, other
//! bands and horizons) and what each gave are in the manual's *Without clairvoyance*.
//! `cargo run --release -p finstab-baselines --example observer` runs it beside rbf-coop and
//! the bound.

use finstab_core::config::Config;
use finstab_core::fins::NUM_PAIRS;
use finstab_core::inputs::EpisodeInputs;
use finstab_core::ship::{pair_moment_coef, Hull};
use finstab_core::{obs, EpisodeParams};
use nalgebra::{DMatrix, DVector, Matrix2};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::bound::{action_for, BoundError, Problem};
use crate::gains::{Gains, GainsError};
use crate::mpc::{act_lanes, first_episode, terminal_weights, Plan, Pool};
use crate::{Cancel, Policy};

/// The band the disturbance modes are fitted over, × ω_p = 2π/T0.
pub const FIT_BAND: (f64, f64) = (0.2, 6.0);

/// Frequencies of the spectrum's quadrature over [`FIT_BAND`].
const FIT_POINTS: usize = 4000;

/// Options of [`MpcObserver`]; [`Default`] holds every default (its "gains" for the command
/// line and Python).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ObserverOptions {
    /// Planning horizon, s. Default 1.5, valid (0, 60].
    #[schemars(range(max = 60.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "s"))]
    pub horizon_s: f64,
    /// Steps between re-plans. Default 1, valid 1–100.
    #[schemars(range(min = 1, max = 100))]
    pub replan_steps: usize,
    /// SQP iterations per plan (warm-started). Default 4, valid 1–100.
    #[schemars(range(min = 1, max = 100))]
    pub max_iterations: usize,
    /// Weight of the roll energy at the horizon's end, as seconds of roll
    /// ([`crate::mpc`]). Default 5, valid [0, 600].
    #[schemars(range(min = 0.0, max = 600.0), extend("x-unit" = "s"))]
    pub terminal_s: f64,
    /// ρ of the bound's regulariser. Default 1e-7, valid [0, 1].
    #[schemars(range(min = 0.0, max = 1.0))]
    pub regularization: f64,
    /// Threads planning a batch's envs (0 = every core, see [`crate::mpc`]). Default 0,
    /// valid 0–[`finstab_core::MAX_THREADS`].
    #[schemars(range(max = finstab_core::MAX_THREADS))]
    pub num_threads: usize,
    /// Oscillator modes of the disturbance model, M. Default 128, valid 1–256.
    #[schemars(range(min = 1, max = 256))]
    pub modes: usize,
    /// Standard deviation of the roll acceleration the nominal model misses, per control
    /// step (the filter's process noise on the roll rate: `model_noise_rad_s2` × dt),
    /// rad/s². Default 0.002, valid [0, 1].
    #[schemars(range(min = 0.0, max = 1.0), extend("x-unit" = "rad/s²"))]
    pub model_noise_rad_s2: f64,
    /// Factor on the configured measurement noise variances that the filter assumes (R =
    /// factor × σ² for roll and roll rate; with exact sensors R stays at the float32 floor and
    /// the factor does nothing). Above 1 the filter trusts the measured motion less than the
    /// sensors' datasheet says: the margin for what the nominal model and the disturbance
    /// model cannot explain in it. Default 4 (chosen by measurement, see the manual's
    /// *Without clairvoyance*), valid [0.01, 100].
    #[schemars(range(min = 0.01, max = 100.0))]
    pub measurement_noise_factor: f64,
}

impl Default for ObserverOptions {
    fn default() -> Self {
        ObserverOptions {
            horizon_s: 1.5,
            replan_steps: 1,
            max_iterations: 4,
            terminal_s: 5.0,
            regularization: 1e-7,
            num_threads: 0,
            modes: 128,
            model_noise_rad_s2: 0.002,
            measurement_noise_factor: 4.0,
        }
    }
}

impl Gains for ObserverOptions {
    const SETS: &'static [&'static str] = &["default"];

    fn for_preset(_preset: &str) -> Self {
        ObserverOptions::default()
    }

    fn named(name: &str, _preset: &str) -> Option<Self> {
        (name == "default").then(ObserverOptions::default)
    }
}

/// One oscillator mode of the disturbance model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mode {
    /// Natural frequency ω_k, rad/s.
    pub omega_rad_s: f64,
    /// Damping ratio ζ_k, in [`MODE_ZETA`].
    pub zeta: f64,
    /// Variance of the mode's output p_k, (rad/s²)².
    pub variance: f64,
}

impl Mode {
    /// The state transition over `t` seconds of p̈ + 2ζω ṗ + ω² p = 0, state (p, ṗ).
    pub fn transition(&self, t: f64) -> Matrix2<f64> {
        let w = self.omega_rad_s;
        let a = self.zeta * w;
        let wd = w * (1.0 - self.zeta * self.zeta).sqrt();
        let e = (-a * t).exp();
        let (s, c) = (wd * t).sin_cos();
        Matrix2::new(
            e * (c + a / wd * s),
            e * s / wd,
            -e * w * w / wd * s,
            e * (c - a / wd * s),
        )
    }

    /// Intensity σ² of the white noise that drives the mode to its variance, (rad/s²)²·s⁻³.
    pub fn drive(&self) -> f64 {
        4.0 * self.zeta * self.omega_rad_s.powi(3) * self.variance
    }

    /// The covariance the noise adds to (p, ṗ) over `t` seconds: σ² ∫₀ᵗ Φ(τ) e₂ e₂ᵀ Φ(τ)ᵀ dτ
    /// (Simpson's rule on 64 intervals).
    pub fn noise(&self, t: f64) -> Matrix2<f64> {
        let n = 64;
        let h = t / n as f64;
        let mut q = Matrix2::zeros();
        for i in 0..=n {
            let w = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            let p = self.transition(i as f64 * h);
            let col = p.column(1);
            q += w * col * col.transpose();
        }
        q * (self.drive() * h / 3.0)
    }
}

/// The disturbance modes of an episode on `cfg` drawn as `params` (see the
/// [module docs](self)): `modes` oscillators of equal variance; none in a calm sea.
pub fn disturbance_modes(cfg: &Config, params: &EpisodeParams, modes: usize) -> Vec<Mode> {
    let sea = params.sea(cfg);
    let g = cfg.sim.gravity_m_s2;
    let hull = Hull::from_config(cfg);
    let beta = params.heading_deg.to_radians();
    let scale = (hull.c1 / hull.inertia_kg_m2 * params.slope_factor * beta.sin()).powi(2);
    let wp = sea.omega_peak();
    let (lo, hi) = (FIT_BAND.0 * wp, FIT_BAND.1 * wp);
    let dw = (hi - lo) / FIT_POINTS as f64;
    let mut pts: Vec<(f64, f64)> = (0..FIT_POINTS)
        .map(|i| {
            let w = lo + (i as f64 + 0.5) * dw;
            let we = (w - w * w * params.speed_m_s * beta.cos() / g).abs();
            (we, scale * sea.slope_density(w, g) * dw)
        })
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = pts.iter().map(|p| p.1).sum();
    if !(total > 0.0 && total.is_finite()) || modes == 0 {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(modes);
    let (mut acc, mut start) = (0.0, 0);
    for (i, p) in pts.iter().enumerate() {
        acc += p.1;
        let last = i + 1 == pts.len();
        if (out.len() + 1 < modes && acc >= total * (out.len() + 1) as f64 / modes as f64) || last {
            if let Some(m) = mode_of(&pts[start..=i]) {
                out.push(m);
            }
            start = i + 1;
        }
    }
    out
}

/// The mode of a band of (encounter frequency, variance) points.
fn mode_of(band: &[(f64, f64)]) -> Option<Mode> {
    let v: f64 = band.iter().map(|p| p.1).sum();
    if v <= 0.0 {
        return None;
    }
    let m = band.iter().map(|p| p.0 * p.1).sum::<f64>() / v;
    let s = (band.iter().map(|p| (p.0 - m).powi(2) * p.1).sum::<f64>() / v).sqrt();
    let omega = m.max(MIN_MODE_OMEGA_RAD_S);
    Some(Mode {
        omega_rad_s: omega,
        zeta: (3f64.sqrt() * s / omega).clamp(MODE_ZETA.0, MODE_ZETA.1),
        variance: v,
    })
}

/// Lowest mode frequency, rad/s (following seas bring encounter frequencies near 0).
const MIN_MODE_OMEGA_RAD_S: f64 = 0.05;

/// Range of the modes' damping ratios.
pub const MODE_ZETA: (f64, f64) = (0.002, 0.7);

/// Everything of one env's episode the controller works with: the nominal model at the
/// episode's speed, the disturbance modes and their discretisation.
#[derive(Clone, Debug)]
struct Model {
    /// One step of the nominal model (alpha 0, the disturbance filled in per step).
    one: EpisodeInputs,
    /// The plan's window (its length, the forecast and the intervals filled per plan).
    window: EpisodeInputs,
    modes: Vec<Mode>,
    /// Per mode: the transition over one control step, over half a substep, and over half a
    /// control step (the linearisation's mid-step).
    step: Vec<Matrix2<f64>>,
    half_sub: Vec<Matrix2<f64>>,
    mid: Vec<Matrix2<f64>>,
    /// The process noise over one step: of the roll rate, (rad/s)², and of each mode.
    q_rate: f64,
    q_modes: Vec<Matrix2<f64>>,
    /// Measurement noise variances of roll and roll rate, rad², (rad/s)².
    r: [f64; 2],
    /// Control steps of measurement latency.
    latency: usize,
    /// ω_n² = C1 / I of the nominal hull, 1/s².
    omega2: f64,
    /// The prediction's n × n work matrix.
    scratch: DMatrix<f64>,
}

/// Smallest measurement standard deviation the filter assumes: the float32 observation's
/// rounding near a roll of 1 rad, rad (or rad/s).
const MIN_MEASUREMENT_STD: f64 = 1e-7;

impl Model {
    fn new(cfg: &Config, params: &EpisodeParams, opts: &ObserverOptions) -> Model {
        let hull = Hull::from_config(cfg);
        let v = params.speed_m_s;
        let f = &cfg.fins;
        let substeps = cfg.sim.substeps;
        let dt = cfg.sim.dt_s;
        let n2 = 2 * substeps as usize;
        let inputs = |steps: usize| EpisodeInputs {
            dt_s: dt,
            substeps,
            steps,
            warmup_s: 0.0,
            capsize_rad: cfg.sim.capsize_deg.to_radians(),
            max_angle_rad: f.max_angle_deg.to_radians(),
            rate_rad_s: f.max_rate_deg_s.rad_per_s(),
            stall_rad: f.stall_deg.to_radians(),
            inv_inertia: 1.0 / hull.inertia_kg_m2,
            b1: hull.b1,
            b2: hull.b2,
            c1: hull.c1,
            c2: hull.c2,
            c3: hull.c3,
            pair_gain_nm_per_rad: pair_moment_coef(f) * v * v,
            lift_lag_s: if v > 0.0 { f.arm_m / v } else { 0.0 },
            initial_roll_rad: 0.0,
            initial_roll_rate_rad_s: 0.0,
            alpha_rad: vec![0.0; steps * n2 + 1],
            uncertainty_rad_s2: vec![0.0; steps * n2 + 1],
            allowed_rad: vec![[(0.0, 0.0); NUM_PAIRS]; steps],
            project: cfg.constraint.mode == finstab_core::config::ConstraintMode::Project,
            params: *params,
            encounters: Vec::new(),
        };
        let modes = disturbance_modes(cfg, params, opts.modes);
        let o = &cfg.observation;
        // The configured standard deviation scaled by √factor, floored at the float32
        // rounding (so that exact sensors keep the floor whatever the factor).
        let k = opts.measurement_noise_factor.sqrt();
        let std = |x: f64| (k * x.to_radians()).max(MIN_MEASUREMENT_STD);
        Model {
            one: inputs(1),
            window: inputs(0),
            step: modes.iter().map(|md| md.transition(dt)).collect(),
            half_sub: modes
                .iter()
                .map(|md| md.transition(dt / n2 as f64))
                .collect(),
            mid: modes.iter().map(|md| md.transition(0.5 * dt)).collect(),
            q_rate: (opts.model_noise_rad_s2 * dt).powi(2),
            q_modes: modes.iter().map(|md| md.noise(dt)).collect(),
            modes,
            r: [
                std(o.roll_noise_std_deg).powi(2),
                std(o.roll_rate_noise_std_deg_s).powi(2),
            ],
            latency: o.latency_steps as usize,
            omega2: hull.c1 / hull.inertia_kg_m2,
            scratch: DMatrix::zeros(0, 0),
        }
    }

    fn dim(&self) -> usize {
        2 + 2 * self.modes.len()
    }

    /// The pair commands (rad) the env makes of action `a` under the intervals `allowed`
    /// (the shield's, [`finstab_core::shield::command`]).
    fn command(&self, a: [f64; 2], allowed: [(f64, f64); 2]) -> [f64; 2] {
        let (max, project) = (self.window.max_angle_rad, self.window.project);
        [0, 1].map(|p| finstab_core::shield::command(a[p], max, allowed[p], project).0)
    }

    /// Writes the mean disturbance at every half substep of `steps` steps from the mode
    /// states of `x` (entries 2..) into `out` (`steps · 2 · substeps + 1` values).
    fn forecast(&self, x: &DVector<f64>, out: &mut [f64]) {
        out.fill(0.0);
        for (k, t) in self.half_sub.iter().enumerate() {
            let mut s = nalgebra::Vector2::new(x[2 + 2 * k], x[3 + 2 * k]);
            for o in out.iter_mut() {
                *o += s[0];
                s = t * s;
            }
        }
    }

    /// The roll state after one step from `(roll, rate)` with the fins at `fins` commanded
    /// to `cmd`, under the disturbance `d` (half-substep values) plus `shift`.
    fn roll(
        &mut self,
        state: (f64, f64),
        fins: [f64; 2],
        cmd: [f64; 2],
        d: &[f64],
        shift: f64,
    ) -> (f64, f64) {
        for (u, &x) in self.one.uncertainty_rad_s2.iter_mut().zip(d) {
            *u = x + shift;
        }
        self.one.roll_step(0, state, fins, cmd)
    }

    /// The mean state after one step with command `cmd` (rad, after the shield), and the
    /// fins after it.
    fn propagate_mean(&mut self, x: &mut DVector<f64>, fins: &mut [f64; 2], cmd: [f64; 2]) {
        let n = self.one.uncertainty_rad_s2.len();
        let mut d = vec![0.0; n];
        self.forecast(x, &mut d);
        let (r, v) = self.roll((x[0], x[1]), *fins, cmd, &d, 0.0);
        self.advance_modes(x);
        x[0] = r;
        x[1] = v;
        *fins = self.one.fin_at(*fins, cmd, self.one.dt_s);
    }

    fn advance_modes(&self, x: &mut DVector<f64>) {
        for (k, t) in self.step.iter().enumerate() {
            let s = t * nalgebra::Vector2::new(x[2 + 2 * k], x[3 + 2 * k]);
            x[2 + 2 * k] = s[0];
            x[3 + 2 * k] = s[1];
        }
    }

    /// The EKF's prediction over one step with command `cmd`. The covariance update
    /// F P Fᵀ + Q uses F's structure (a 2 × 2 roll block, a rank-one coupling of the roll to
    /// the modes, 2 × 2 blocks of the modes): O(n²) for n states.
    fn predict(
        &mut self,
        x: &mut DVector<f64>,
        p: &mut DMatrix<f64>,
        fins: &mut [f64; 2],
        cmd: [f64; 2],
    ) {
        let len = self.one.uncertainty_rad_s2.len();
        let mut d = vec![0.0; len];
        self.forecast(x, &mut d);
        let (r0, v0) = (x[0], x[1]);
        let base = self.roll((r0, v0), *fins, cmd, &d, 0.0);
        let er = 1e-6 * r0.abs().max(1e-3);
        let ev = 1e-6 * v0.abs().max(1e-3);
        let ed = 1e-6;
        let dr = self.roll((r0 + er, v0), *fins, cmd, &d, 0.0);
        let dv = self.roll((r0, v0 + ev), *fins, cmd, &d, 0.0);
        let dd = self.roll((r0, v0), *fins, cmd, &d, ed);
        // F = [[A, jd cᵀ], [0, D]]: A the roll's Jacobian, jd its derivative in a constant
        // disturbance, c the mid-step disturbance's gradient in the modes' states, D the
        // modes' transitions.
        let a = Matrix2::new(
            (dr.0 - base.0) / er,
            (dv.0 - base.0) / ev,
            (dr.1 - base.1) / er,
            (dv.1 - base.1) / ev,
        );
        let jd = [(dd.0 - base.0) / ed, (dd.1 - base.1) / ed];
        let n = self.dim();
        let modes = self.modes.len();
        let c: Vec<f64> = self
            .mid
            .iter()
            .flat_map(|m| [m[(0, 0)], m[(0, 1)]])
            .collect();
        // Y = F P (every entry is written).
        let mut y = std::mem::take(&mut self.scratch);
        if y.shape() != (n, n) {
            y = DMatrix::zeros(n, n);
        }
        for j in 0..n {
            let cp: f64 = (0..2 * modes).map(|i| c[i] * p[(2 + i, j)]).sum();
            for i in 0..2 {
                y[(i, j)] = a[(i, 0)] * p[(0, j)] + a[(i, 1)] * p[(1, j)] + jd[i] * cp;
            }
            for (k, t) in self.step.iter().enumerate() {
                let r = 2 + 2 * k;
                let (p0, p1) = (p[(r, j)], p[(r + 1, j)]);
                y[(r, j)] = t[(0, 0)] * p0 + t[(0, 1)] * p1;
                y[(r + 1, j)] = t[(1, 0)] * p0 + t[(1, 1)] * p1;
            }
        }
        // P' = Y Fᵀ + Q.
        for i in 0..n {
            let yc: f64 = (0..2 * modes).map(|m| y[(i, 2 + m)] * c[m]).sum();
            for col in 0..2 {
                p[(i, col)] = y[(i, 0)] * a[(col, 0)] + y[(i, 1)] * a[(col, 1)] + yc * jd[col];
            }
            for (k, t) in self.step.iter().enumerate() {
                let r = 2 + 2 * k;
                let (y0, y1) = (y[(i, r)], y[(i, r + 1)]);
                p[(i, r)] = y0 * t[(0, 0)] + y1 * t[(0, 1)];
                p[(i, r + 1)] = y0 * t[(1, 0)] + y1 * t[(1, 1)];
            }
        }
        self.scratch = y;
        p[(1, 1)] += self.q_rate;
        for (k, q) in self.q_modes.iter().enumerate() {
            let r = 2 + 2 * k;
            for i in 0..2 {
                for j in 0..2 {
                    p[(r + i, r + j)] += q[(i, j)];
                }
            }
        }
        self.advance_modes(x);
        x[0] = base.0;
        x[1] = base.1;
        *fins = self.one.fin_at(*fins, cmd, self.one.dt_s);
    }

    /// The EKF's update with measured roll and roll rate `y`: P − K S Kᵀ, kept symmetric.
    fn update(&self, x: &mut DVector<f64>, p: &mut DMatrix<f64>, y: [f64; 2]) {
        let n = self.dim();
        let s = Matrix2::new(
            p[(0, 0)] + self.r[0],
            p[(0, 1)],
            p[(1, 0)],
            p[(1, 1)] + self.r[1],
        );
        let Some(si) = s.try_inverse() else {
            return;
        };
        // K = P Hᵀ S⁻¹ (n × 2); P Hᵀ is P's first two columns.
        let k: Vec<[f64; 2]> = (0..n)
            .map(|i| {
                let (a, b) = (p[(i, 0)], p[(i, 1)]);
                [
                    a * si[(0, 0)] + b * si[(1, 0)],
                    a * si[(0, 1)] + b * si[(1, 1)],
                ]
            })
            .collect();
        let innov = [y[0] - x[0], y[1] - x[1]];
        for i in 0..n {
            x[i] += k[i][0] * innov[0] + k[i][1] * innov[1];
        }
        // P − K (H P): H P is P's first two rows.
        let hp: Vec<[f64; 2]> = (0..n).map(|j| [p[(0, j)], p[(1, j)]]).collect();
        for j in 0..n {
            for i in 0..n {
                p[(i, j)] -= k[i][0] * hp[j][0] + k[i][1] * hp[j][1];
            }
        }
        for j in 0..n {
            for i in 0..j {
                let m = 0.5 * (p[(i, j)] + p[(j, i)]);
                p[(i, j)] = m;
                p[(j, i)] = m;
            }
        }
    }
}

/// One env's controller state.
#[derive(Clone, Debug, Default)]
struct Lane {
    model: Option<Model>,
    /// The filter's state (roll, rate, the modes) and covariance at step `filter_step`.
    x: DVector<f64>,
    p: DMatrix<f64>,
    /// The fins at the filter's step, rad (the servo run from the commands).
    fins: [f64; 2],
    filter_step: usize,
    /// The commands sent at every step of the episode, rad (after the shield).
    commands: Vec<[f64; 2]>,
    /// The allowed intervals of the last step's observation, rad.
    allowed: [(f64, f64); 2],
    /// The current plan.
    plan: Plan,
    step: usize,
}

/// The controller over a batch: env i's model and sea statistics are those of the first
/// episode of its config reset with seed `seed + i` ([`MpcObserver::prepare`]).
#[derive(Clone, Debug)]
pub struct MpcObserver {
    configs: Vec<Config>,
    opts: ObserverOptions,
    seed: Option<u64>,
    lanes: Vec<Lane>,
    pool: Pool,
}

impl MpcObserver {
    /// A controller over one env per config; it acts (with fins at zero) only after
    /// [`MpcObserver::prepare`].
    pub fn new(configs: &[Config], opts: ObserverOptions) -> Result<MpcObserver, GainsError> {
        Gains::validate(&opts)?;
        Ok(MpcObserver {
            configs: configs.to_vec(),
            opts,
            seed: None,
            lanes: vec![Lane::default(); configs.len()],
            pool: Pool::default(),
        })
    }

    /// Reads the sea statistics of the first episode of every env (env i seeded
    /// `seed + i`): its drawn parameters (Hs, T0, heading, speed …), not its waves.
    pub fn prepare(&mut self, seed: u64) -> Result<(), BoundError> {
        self.prepare_cancellable(seed, &Cancel::never())
    }

    /// [`MpcObserver::prepare`] that stops with [`finstab_core::EnvError::Interrupted`] once
    /// `cancel` is cancelled, keeping what it had prepared before.
    pub fn prepare_cancellable(&mut self, seed: u64, cancel: &Cancel) -> Result<(), BoundError> {
        self.pool.current(self.opts.num_threads)?;
        let mut lanes = Vec::with_capacity(self.configs.len());
        for (i, cfg) in self.configs.iter().enumerate() {
            cancel.check()?;
            let params = *first_episode(cfg, seed.wrapping_add(i as u64))?.episode_params(0);
            lanes.push(Lane {
                model: Some(Model::new(cfg, &params, &self.opts)),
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
    pub fn options(&self) -> &ObserverOptions {
        &self.opts
    }

    /// Plans that failed to solve (the previous plan was played), over every env.
    pub fn failures(&self) -> usize {
        self.lanes.iter().map(|l| l.plan.failures).sum()
    }

    /// Env `i`'s last forecast of the disturbance d (rad/s²) at every half substep of its
    /// last plan's window, and the episode step the plan was made at.
    pub fn last_forecast(&self, i: usize) -> Option<(usize, &[f64])> {
        let l = self.lanes.get(i)?;
        let m = l.model.as_ref()?;
        (!l.plan.is_empty()).then_some((l.plan.from(), &m.window.uncertainty_rad_s2[..]))
    }

    /// The disturbance modes of env `i`'s prepared episode.
    pub fn modes(&self, i: usize) -> Option<&[Mode]> {
        self.lanes
            .get(i)
            .and_then(|l| l.model.as_ref())
            .map(|m| &m.modes[..])
    }

    fn act_one(opts: &ObserverOptions, lane: &mut Lane, row: &[f32], cancel: &Cancel) -> [f64; 2] {
        let Some(model) = lane.model.as_mut() else {
            return [0.0; 2];
        };
        let k = lane.step;
        lane.step += 1;
        let y = [f64::from(row[obs::ROLL]), f64::from(row[obs::ROLL_RATE])];
        if k == 0 {
            let dim = model.dim();
            lane.x = DVector::zeros(dim);
            lane.x[0] = y[0];
            lane.x[1] = y[1];
            lane.p = DMatrix::zeros(dim, dim);
            lane.p[(0, 0)] = model.r[0];
            lane.p[(1, 1)] = model.r[1];
            for (j, md) in model.modes.iter().enumerate() {
                lane.p[(2 + 2 * j, 2 + 2 * j)] = md.variance;
                lane.p[(3 + 2 * j, 3 + 2 * j)] = md.variance * md.omega_rad_s.powi(2);
            }
            lane.fins = [
                f64::from(row[obs::FIN_FRONT]),
                f64::from(row[obs::FIN_REAR]),
            ];
            lane.filter_step = 0;
            lane.commands.clear();
            lane.plan.clear();
        } else if k > model.latency {
            // The measurement of step k − L: the filter moves from k − L − 1 to it.
            let cmd = lane.commands[lane.filter_step];
            model.predict(&mut lane.x, &mut lane.p, &mut lane.fins, cmd);
            lane.filter_step += 1;
            model.update(&mut lane.x, &mut lane.p, y);
        }
        // The estimate carried to now through the commands since the filter's step.
        let mut x = lane.x.clone();
        let mut fins = lane.fins;
        for j in lane.filter_step..k {
            let cmd = lane.commands[j];
            model.propagate_mean(&mut x, &mut fins, cmd);
        }
        let allowed = [
            (f64::from(row[obs::FRONT_LO]), f64::from(row[obs::FRONT_HI])),
            (f64::from(row[obs::REAR_LO]), f64::from(row[obs::REAR_HI])),
        ];
        if lane.plan.stale(k, opts.replan_steps) {
            let w = &mut model.window;
            let n = ((opts.horizon_s / w.dt_s).round() as usize).max(1);
            let n2 = w.half_steps();
            w.steps = n;
            w.alpha_rad.resize(n * n2 + 1, 0.0);
            w.uncertainty_rad_s2.resize(n * n2 + 1, 0.0);
            w.allowed_rad.clear();
            w.allowed_rad.resize(n, allowed);
            let mut d = std::mem::take(&mut w.uncertainty_rad_s2);
            model.forecast(&x, &mut d);
            let w = &mut model.window;
            w.uncertainty_rad_s2 = d;
            let terminal = terminal_weights(opts.terminal_s, w.dt_s, n, model.omega2);
            let start = [x[0], x[1], fins[0], fins[1]];
            let pb = Problem::window(w, 0, n, start, terminal, opts.regularization);
            lane.plan.solve(&pb, k, opts.max_iterations, cancel);
        }
        let c = lane.plan.command(k, fins);
        let a = action_for(c, model.window.max_angle_rad, allowed);
        // The command the env makes of it, for the servo model.
        lane.commands.push(model.command(a, allowed));
        lane.allowed = allowed;
        a
    }

    /// Tells the controller the actions (fractions of the fin limit, `num_envs × 2`) that
    /// were sent in the last step in place of its own (another policy driving, as in
    /// DAgger): its servo model then follows the fins those actions moved. Envs it has not
    /// acted on since their reset are left alone. Fails, changing nothing, if the length is
    /// not `num_envs × 2` or an action is not finite.
    pub fn set_sent(&mut self, actions: &[f64]) -> Result<(), BoundError> {
        let n = self.lanes.len();
        if actions.len() != 2 * n {
            return Err(BoundError::InvalidArgument {
                argument: "actions",
                message: format!(
                    "expected {} values ({n} envs × 2), got {}",
                    2 * n,
                    actions.len()
                ),
            });
        }
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(BoundError::InvalidArgument {
                argument: "actions",
                message: format!("actions[{}][{}] is not finite", k / 2, k % 2),
            });
        }
        for (lane, a) in self.lanes.iter_mut().zip(actions.chunks_exact(2)) {
            let Some(m) = lane.model.as_ref() else {
                continue;
            };
            if let Some(last) = lane.commands.last_mut() {
                *last = m.command([a[0], a[1]], lane.allowed);
            }
        }
        Ok(())
    }
}

impl Policy for MpcObserver {
    fn num_envs(&self) -> usize {
        self.configs.len()
    }
    fn reset_env(&mut self, i: usize) {
        let l = &mut self.lanes[i];
        l.step = 0;
        l.plan.clear();
        l.commands.clear();
    }
    fn act(&mut self, obs_rows: &[f32], actions: &mut [f64]) {
        self.act_cancellable(obs_rows, actions, &Cancel::never());
    }

    /// Plans every env on the controller's pool (on the calling thread alone if its threads
    /// cannot be created); once `cancel` is cancelled the envs not planned yet are skipped.
    fn act_cancellable(&mut self, obs_rows: &[f32], actions: &mut [f64], cancel: &Cancel) {
        let opts = self.opts;
        act_lanes(
            &mut self.pool,
            opts.num_threads,
            &mut self.lanes,
            obs_rows,
            actions,
            cancel,
            |lane, row| MpcObserver::act_one(&opts, lane, row, cancel),
        );
    }
}
