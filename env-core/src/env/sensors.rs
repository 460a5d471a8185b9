//! Sensors beyond the plain observation, off by default: a history of past observations, a
//! wave preview (exact, or with a radar's error), optionally with the uncertainty's preview,
//! and the measurement noise and latency of the ship's sensors
//! ([`crate::config::ObservationConfig`]'s `history_steps`, `wave_preview_s`,
//! `wave_preview_error`, `uncertainty_preview`, `*_noise_std_*`, `latency_steps`).
//!
//! # Layout of an observation with sensors
//! | entries | what |
//! |---|---|
//! | `0 .. 11` | the current observation ([`super::observation`]), so that every controller reading the plain layout works unchanged |
//! | `11·k .. 11·(k+1)`, k = 1..=K | the observation of k steps ago (newest first) |
//! | `11·(K+1) + j`, j = 0..P−1 | α_m(t + j·Δ), rad: the effective wave slope now and every Δ = `wave_preview_spacing_s` up to `wave_preview_s` ahead |
//! | `11·(K+1) + P + j`, j = 0..P−1 | f(t + j·Δ), rad/s²: the model uncertainty at the same times (`uncertainty_preview` only) |
//! | the last 5 (`sea_statistics` only) | the episode's sea statistics [`SEA_NAMES`]: Hs (m), T0 (s), heading (rad), slope factor r, JONSWAP γ |
//!
//! K = `history_steps`; P = `wave_preview_s / wave_preview_spacing_s + 1` when the preview is
//! on, else 0. The frames are newest first, the reverse of Gymnasium's
//! `FrameStackObservation` and SB3's `VecFrameStack` (oldest first): reshaped to
//! `(K + 1, 11)` and reversed along the first axis, the history equals theirs over the
//! plain env (tested), with `history_padding = "reset"` for Gymnasium's default padding and
//! `"zero"` for SB3's.
//!
//! # The sea statistics
//! With `sea_statistics` the row ends with the episode's drawn sea parameters (those of
//! [`crate::EpisodeParams`]), written at the reset and constant until the next: what a
//! ship's wave estimator or a forecast gives, and what `mpc-observer` reads of the sea beside
//! the spectrum family (the config's `waves.spectrum`), so that a learned policy can be given
//! the same information as that controller. They are exact (as `mpc-observer`'s) and never
//! carry the waves' components or phases.
//!
//! # Measurement noise and latency
//! With `roll_noise_std_deg`, `roll_rate_noise_std_deg_s`, `fin_angle_noise_std_deg` or
//! `latency_steps`, the ship's entries of every frame (roll, roll rate, front and rear fin
//! angle: entries 0–3) are measured: the true values of `latency_steps` control steps ago
//! (the reset values until the episode is that old), plus white Gaussian noise of the
//! configured standard deviations, rounded to float32 and clipped to the entries' bounds.
//! The other entries (the shield's allowed intervals, the encounter warning, the speed) are
//! exact and current: they come from the shield's own state, not from a sensor. The history
//! holds the measured frames. Every controller that reads the observation, the reference
//! controller of residual control included, sees the measured values; the reward, the
//! infos, the episode statistics and the physics use the true state.
//!
//! The noise is drawn from a random stream of its own: stream [`SENSOR_STREAM`] of the
//! ChaCha8 generator seeded with the env's seed (the physics uses stream 0), restarted by a
//! seeded reset and continued by every other, so that a seeded episode's ship, waves and
//! obstacles are bit-identical with and without noise (tested), and the noise does not
//! depend on the batch's size, split or thread count. Each measured frame draws four
//! standard normals from it, in entry order, whether or not a deviation is 0; the final
//! observation of `SameStep` mode is measured before the reset's.
//!
//! # The radar's error
//! With `wave_preview_error`, the preview is that of a real deterministic sea-wave
//! prediction: its sample at lead τ is
//! α̂(t + τ) = (1 − ε²) α_m(t + τ) + ε √(1 − ε²) w(t + τ), ε = [`preview_error_rms`]`(τ)`,
//! where w is an independent sea of the same spectrum (the episode's wave components with
//! phases drawn from the sensor stream at the episode's start). Since w and α_m have the
//! same variance σ² and are independent, the error α_m − α̂ has rms ε σ, is uncorrelated
//! with α̂, and α̂ has variance (1 − ε²) σ²: the shape of an optimal (Wiener) predictor's
//! forecast, which shrinks towards 0 as its information fades, rather than a noisy one
//! that keeps the sea's full energy. The forecast of one instant is refined as it
//! approaches (its ε falls with the lead), and is a smooth function of time, as a sea is.
//!
//! # The preview
//! An idealised wave radar: the env's own wave, known exactly ahead (what a deterministic
//! sea-wave prediction would give at best). Each env keeps the values α_m at the next
//! `wave_preview_s / dt_s` control-step times in a ring and a copy of its wave phasors
//! `wave_preview_s` ahead, rotated by one control step per step (the same phasor recursion as
//! the kernel's, [`crate::waves`]); a reset evaluates the ring directly. The values agree
//! with direct evaluation ([`crate::waves::slope_at`]) to ~1e-15 rad before the rounding to
//! float32 (tested). Results with it must be reported apart from those without: a real ship
//! does not know its sea this well.
//!
//! With `uncertainty_preview` the preview also carries f(t) = A sin(ω t), the paper's model
//! uncertainty, at the same times, evaluated directly (A the episode's amplitude, ω
//! `uncertainty.frequency_rad_s`, t the episode's time). That is the rest of what the `mpc`
//! controller previews and the bound knows; no sensor could measure it, so it is a yardstick
//! of what the wave preview alone misses, reported apart again.

use std::f64::consts::FRAC_PI_2;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::config::{Config, HistoryPadding, ObservationConfig};
use crate::kernel::rotate_phasor;
use crate::waves::{slope_at, WaveComponent};

use super::observation::{frame_bounds, OBS_DIM, OBS_NAMES};

/// Bound of every preview entry, rad: α_m is clipped to [−π/2, π/2] (a slope beyond it has
/// no meaning; real seas stay far inside).
pub const PREVIEW_BOUND_RAD: f32 = FRAC_PI_2 as f32;

/// Bound of every uncertainty-preview entry, rad/s²: the largest valid
/// `uncertainty.amplitude_rad_s2` ([`crate::config::MAX_UNCERTAINTY_RAD_S2`]).
pub const UNCERTAINTY_BOUND_RAD_S2: f32 = crate::config::MAX_UNCERTAINTY_RAD_S2 as f32;

/// The sensors' random stream: stream `SENSOR_STREAM` of the ChaCha8 generator seeded with
/// the env's seed (the env's physics uses stream 0).
pub const SENSOR_STREAM: u64 = 0x7365_6e73_6f72_7321; // "sensors!"

/// Entries of the sea statistics ([`crate::config::ObservationConfig::sea_statistics`]).
pub const SEA_DIM: usize = 5;

/// Names of the sea statistics' entries, in order (units in the names).
pub const SEA_NAMES: [&str; SEA_DIM] = [
    "sea_hs_m",
    "sea_t0_s",
    "sea_heading_rad",
    "sea_slope_factor",
    "sea_jonswap_gamma",
];

/// The sea statistics' entries of an episode: Hs (m), T0 (s), heading (rad), slope factor,
/// JONSWAP γ, in [`SEA_NAMES`]' order.
pub fn sea_entries(p: &crate::EpisodeParams) -> [f64; SEA_DIM] {
    [
        p.hs_m,
        p.t0_s,
        p.heading_deg.to_radians(),
        p.slope_factor,
        p.jonswap_gamma,
    ]
}

/// Bounds of the sea statistics' entries: the valid ranges of the config keys they are
/// drawn from ([`crate::config::HS_RANGE_M`] …, the heading's in rad).
pub fn sea_bounds() -> ([f32; SEA_DIM], [f32; SEA_DIM]) {
    use crate::config::{
        HEADING_RANGE_DEG, HS_RANGE_M, JONSWAP_GAMMA_RANGE, SLOPE_FACTOR_RANGE, T0_RANGE_S,
    };
    let h = (
        HEADING_RANGE_DEG.0.to_radians(),
        HEADING_RANGE_DEG.1.to_radians(),
    );
    let r = [
        HS_RANGE_M,
        T0_RANGE_S,
        h,
        SLOPE_FACTOR_RANGE,
        JONSWAP_GAMMA_RANGE,
    ];
    (r.map(|x| x.0 as f32), r.map(|x| x.1 as f32))
}

/// Entries of a frame that the ship's sensors measure: roll, roll rate, front and rear fin
/// angle (0–3).
pub const MEASURED: usize = 4;

/// The relative rms error ε(τ) of a wave preview with the radar's error at lead `lead_s`
/// (s): min(1, ε₀ + (1 − ε₀)(τ/τ_h)^p), with ε₀ = `wave_preview_error_rms`, τ_h =
/// `wave_preview_error_horizon_s` and p = `wave_preview_error_exponent` of `o`; 0 for any
/// lead when `wave_preview_error` is off. The shape is the literature's for deterministic
/// sea-wave prediction: a floor set by how well the radar measures the sea, then a growth
/// to 1 at the edge of the predictable zone, beyond which no wave that reaches the ship
/// has been observed (see the manual's *Sensors* for the sources).
pub fn preview_error_rms(o: &ObservationConfig, lead_s: f64) -> f64 {
    if !o.wave_preview_error {
        return 0.0;
    }
    let e0 = o.wave_preview_error_rms;
    let x = (lead_s.max(0.0) / o.wave_preview_error_horizon_s).powf(o.wave_preview_error_exponent);
    (e0 + (1.0 - e0) * x).min(1.0)
}

/// The radar's error sea w of an episode whose wave is `components`: the same components
/// with phases 2π·u drawn from `rng`, one uniform u per component, in order.
pub fn error_sea_from(components: &[WaveComponent], rng: &mut ChaCha8Rng) -> Vec<WaveComponent> {
    components
        .iter()
        .map(|c| WaveComponent {
            phase: std::f64::consts::TAU * rng.random::<f64>(),
            ..*c
        })
        .collect()
}

/// The radar's error sea of the first episode of an env reset with `seed` whose wave is
/// `components` ([`error_sea_from`] on the sensor stream, [`SENSOR_STREAM`], of that seed:
/// what the env's preview uses with `wave_preview_error`).
pub fn radar_error_sea(components: &[WaveComponent], seed: u64) -> Vec<WaveComponent> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(SENSOR_STREAM);
    error_sea_from(components, &mut rng)
}

/// What a config's sensors need beside the [`Layout`]: the noise, the bounds of the
/// measured entries, the radar's error at each preview sample.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SenseParams {
    /// Noise standard deviations of the measured entries: rad, rad/s, rad, rad.
    pub noise_std: [f64; MEASURED],
    /// Bounds of the measured entries ([`frame_bounds`]).
    pub low: [f32; MEASURED],
    pub high: [f32; MEASURED],
    /// ε at each preview sample, j·spacing ahead; empty when the preview is exact.
    pub preview_eps: Vec<f64>,
}

impl SenseParams {
    /// Of a validated config.
    pub fn of(cfg: &Config) -> SenseParams {
        let o = &cfg.observation;
        let (lo, hi) = frame_bounds(cfg);
        let lay = Layout::of(cfg);
        let fin = o.fin_angle_noise_std_deg.to_radians();
        SenseParams {
            noise_std: [
                o.roll_noise_std_deg.to_radians(),
                o.roll_rate_noise_std_deg_s.to_radians(),
                fin,
                fin,
            ],
            low: [lo[0], lo[1], lo[2], lo[3]],
            high: [hi[0], hi[1], hi[2], hi[3]],
            preview_eps: if lay.radar_error {
                (0..lay.preview)
                    .map(|j| preview_error_rms(o, (j * lay.spacing_steps) as f64 * cfg.sim.dt_s))
                    .collect()
            } else {
                Vec::new()
            },
        }
    }
}

/// The shape of a config's observation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layout {
    /// Observations per row: the current one and `history_steps` past ones.
    pub frames: usize,
    /// Preview samples per row and previewed signal (0 without a preview).
    pub preview: usize,
    /// Whether the uncertainty f is previewed beside α_m.
    pub uncertainty: bool,
    /// Control steps between two preview samples.
    pub spacing_steps: usize,
    /// What fills the history after a reset.
    pub padding: HistoryPadding,
    /// Whether the ship's entries carry measurement noise.
    pub noise: bool,
    /// Control steps of latency of the ship's entries.
    pub latency: usize,
    /// Whether the preview has the radar's error (only with a preview).
    pub radar_error: bool,
    /// Whether the row ends with the sea statistics ([`SEA_NAMES`]).
    pub sea: bool,
}

impl Layout {
    /// The layout of a validated config.
    pub fn of(cfg: &Config) -> Layout {
        let o = &cfg.observation;
        let (preview, spacing_steps) = if o.wave_preview_s > 0.0 {
            let spacings = (o.wave_preview_s / o.wave_preview_spacing_s).round() as usize;
            let steps = (o.wave_preview_spacing_s / cfg.sim.dt_s).round() as usize;
            (spacings + 1, steps.max(1))
        } else {
            (0, 1)
        };
        Layout {
            frames: 1 + o.history_steps as usize,
            preview,
            uncertainty: o.uncertainty_preview && preview > 0,
            spacing_steps,
            padding: o.history_padding,
            noise: o.roll_noise_std_deg > 0.0
                || o.roll_rate_noise_std_deg_s > 0.0
                || o.fin_angle_noise_std_deg > 0.0,
            latency: o.latency_steps as usize,
            radar_error: o.wave_preview_error && preview > 0,
            sea: o.sea_statistics,
        }
    }

    /// Whether the ship's entries are measured (noise or latency).
    pub fn measured(&self) -> bool {
        self.noise || self.latency > 0
    }

    /// Whether an env needs a sensor stream and state ([`Meter`]).
    fn metered(&self) -> bool {
        self.measured() || self.radar_error
    }

    /// Length of one observation.
    pub fn dim(&self) -> usize {
        self.sea_start() + if self.sea { SEA_DIM } else { 0 }
    }

    /// Where the sea statistics start (the end of the preview).
    pub fn sea_start(&self) -> usize {
        self.frames * OBS_DIM + self.preview_len()
    }

    /// Entries of the preview: P samples of α_m, and P of f with the uncertainty preview.
    pub fn preview_len(&self) -> usize {
        if self.uncertainty {
            2 * self.preview
        } else {
            self.preview
        }
    }

    /// Whether the observation is the plain one (no history, no preview, exact and current
    /// measurements, no sea statistics).
    pub fn is_plain(&self) -> bool {
        self.frames == 1 && self.preview == 0 && !self.measured() && !self.sea
    }

    /// Control steps the preview looks ahead (0 without one).
    pub fn lead_steps(&self) -> usize {
        self.preview.saturating_sub(1) * self.spacing_steps
    }
}

/// The observation length of a config: 11 without sensors.
pub fn observation_dim(cfg: &Config) -> usize {
    Layout::of(cfg).dim()
}

/// The names of a config's observation entries, in order: [`OBS_NAMES`], then
/// `"<name>[t-k]"` for the history (k = 1..=K), then `"wave_slope_rad[t+<s>s]"` for the
/// preview and `"uncertainty_rad_s2[t+<s>s]"` for the uncertainty's, then [`SEA_NAMES`]
/// with the sea statistics.
pub fn observation_names(cfg: &Config) -> Vec<String> {
    let lay = Layout::of(cfg);
    let mut out = Vec::with_capacity(lay.dim());
    out.extend(OBS_NAMES.iter().map(|s| s.to_string()));
    for k in 1..lay.frames {
        out.extend(OBS_NAMES.iter().map(|s| format!("{s}[t-{k}]")));
    }
    let spacing = cfg.observation.wave_preview_spacing_s;
    for j in 0..lay.preview {
        out.push(format!("wave_slope_rad[t+{}s]", j as f64 * spacing));
    }
    if lay.uncertainty {
        for j in 0..lay.preview {
            out.push(format!("uncertainty_rad_s2[t+{}s]", j as f64 * spacing));
        }
    }
    if lay.sea {
        out.extend(SEA_NAMES.iter().map(|s| s.to_string()));
    }
    out
}

/// Bounds of a config's observation space: the plain bounds
/// ([`super::observation::frame_bounds`]) for every frame, ±[`PREVIEW_BOUND_RAD`] for the
/// wave preview, ±[`UNCERTAINTY_BOUND_RAD_S2`] for the uncertainty's, [`sea_bounds`] for
/// the sea statistics.
pub fn observation_bounds(cfg: &Config) -> (Vec<f32>, Vec<f32>) {
    let lay = Layout::of(cfg);
    let (lo, hi) = frame_bounds(cfg);
    let mut low = Vec::with_capacity(lay.dim());
    let mut high = Vec::with_capacity(lay.dim());
    for _ in 0..lay.frames {
        low.extend_from_slice(&lo);
        high.extend_from_slice(&hi);
    }
    let waves = lay.frames * OBS_DIM + lay.preview;
    low.resize(waves, -PREVIEW_BOUND_RAD);
    high.resize(waves, PREVIEW_BOUND_RAD);
    low.resize(lay.sea_start(), -UNCERTAINTY_BOUND_RAD_S2);
    high.resize(lay.sea_start(), UNCERTAINTY_BOUND_RAD_S2);
    if lay.sea {
        let (lo, hi) = sea_bounds();
        low.extend_from_slice(&lo);
        high.extend_from_slice(&hi);
    }
    (low, high)
}

/// One env's wave preview: α_m at the next `lead + 1` control-step times, and the phasors
/// `lead` steps ahead; the env's step and its uncertainty (for the uncertainty preview); with
/// the radar's error, the same of its error sea w.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub(crate) struct Preview {
    /// α_m at steps `s, s + 1, …, s + lead` (s the env's step), from position `head` on.
    ring: Vec<f64>,
    head: usize,
    /// Phasors at step `s + lead`: real parts, imaginary parts, rotation by one control
    /// step (real, imaginary), component by component.
    re: Vec<f64>,
    im: Vec<f64>,
    rot_re: Vec<f64>,
    rot_im: Vec<f64>,
    /// The env's step in its episode.
    step: u64,
    /// The episode's uncertainty f = A sin(ω t): (A rad/s², ω rad/s).
    unc: (f64, f64),
    /// Control step, s.
    dt_s: f64,
    /// The radar's error sea w at the ring's times, and its phasors (the rotations are
    /// α_m's); empty when the preview is exact.
    err_ring: Vec<f64>,
    err_re: Vec<f64>,
    err_im: Vec<f64>,
}

/// Fills `ring` with the slope of `components` at steps `step ..= step + lead` and sets
/// `re`, `im` to its phasors at step `step + lead`.
fn start_sea(
    components: &[WaveComponent],
    step: u64,
    dt_s: f64,
    lead: usize,
    ring: &mut Vec<f64>,
    re: &mut Vec<f64>,
    im: &mut Vec<f64>,
) {
    ring.clear();
    ring.extend((0..=lead).map(|m| slope_at(components, (step + m as u64) as f64 * dt_s)));
    let t = (step + lead as u64) as f64 * dt_s;
    re.clear();
    im.clear();
    for c in components {
        let (s, co) = (c.omega_e * t + c.phase).sin_cos();
        re.push(c.slope_amp * co);
        im.push(c.slope_amp * s);
    }
}

/// Rotates the phasors `re`, `im` one control step on and returns the new sum of their
/// imaginary parts (the slope `lead` steps ahead).
fn advance_sea(re: &mut [f64], im: &mut [f64], rot_re: &[f64], rot_im: &[f64]) -> f64 {
    let mut sum = 0.0;
    for i in 0..re.len() {
        let (a, b) = rotate_phasor(re[i], im[i], rot_re[i], rot_im[i]);
        re[i] = a;
        im[i] = b;
        sum += b;
    }
    sum
}

impl Preview {
    /// Starts the preview of an episode whose wave is `components`, at step `step` (control
    /// step `dt_s`, s), `lead` steps ahead; with the radar's error sea `error` (the
    /// components with other phases) if given.
    /// `unc` = (A rad/s², ω rad/s) of its uncertainty f = A sin(ω t).
    fn start(
        &mut self,
        components: &[WaveComponent],
        error: Option<&[WaveComponent]>,
        unc: (f64, f64),
        step: u64,
        dt_s: f64,
        lead: usize,
    ) {
        start_sea(
            components,
            step,
            dt_s,
            lead,
            &mut self.ring,
            &mut self.re,
            &mut self.im,
        );
        self.head = 0;
        self.step = step;
        self.unc = unc;
        self.dt_s = dt_s;
        self.rot_re.clear();
        self.rot_im.clear();
        for c in components {
            let (rs, rc) = (c.omega_e * dt_s).sin_cos();
            self.rot_re.push(rc);
            self.rot_im.push(rs);
        }
        match error {
            Some(w) => start_sea(
                w,
                step,
                dt_s,
                lead,
                &mut self.err_ring,
                &mut self.err_re,
                &mut self.err_im,
            ),
            None => {
                self.err_ring.clear();
                self.err_re.clear();
                self.err_im.clear();
            }
        }
    }

    /// Whether the buffers fit `components` wave components, a lead of `lead` steps and the
    /// radar's error or not (empty before the first reset), for snapshots read from bytes;
    /// what is wrong if not.
    pub(crate) fn check_shape(
        &self,
        components: usize,
        lead: usize,
        radar_error: bool,
    ) -> Result<(), String> {
        let phasors = [&self.re, &self.im, &self.rot_re, &self.rot_im];
        let errs = [&self.err_ring, &self.err_re, &self.err_im];
        if self.ring.is_empty()
            && phasors.iter().all(|v| v.is_empty())
            && errs.iter().all(|v| v.is_empty())
        {
            return Ok(());
        }
        if self.ring.len() != lead + 1 || self.head >= self.ring.len() {
            return Err(format!(
                "a ring of {} samples at {}, {} samples expected",
                self.ring.len(),
                self.head,
                lead + 1
            ));
        }
        if phasors.iter().any(|v| v.len() != components) {
            return Err(format!("phasors of other than {components} components"));
        }
        let (ring, phasors) = if radar_error {
            (lead + 1, components)
        } else {
            (0, 0)
        };
        if self.err_ring.len() != ring
            || self.err_re.len() != phasors
            || self.err_im.len() != phasors
        {
            return Err(format!(
                "an error sea of {} samples and {} phasors, {ring} and {phasors} expected",
                self.err_ring.len(),
                self.err_re.len()
            ));
        }
        Ok(())
    }

    /// Moves the preview one control step on.
    fn advance(&mut self) {
        let len = self.ring.len();
        self.ring[self.head] = advance_sea(&mut self.re, &mut self.im, &self.rot_re, &self.rot_im);
        if !self.err_ring.is_empty() {
            self.err_ring[self.head] = advance_sea(
                &mut self.err_re,
                &mut self.err_im,
                &self.rot_re,
                &self.rot_im,
            );
        }
        self.head = (self.head + 1) % len;
        self.step += 1;
    }

    /// Writes the samples every `spacing` steps from now into `out` (float32, clipped): α_m,
    /// or its forecast with the radar's error `eps` (ε of each sample; empty when exact).
    fn write(&self, out: &mut [f32], spacing: usize, eps: &[f64]) {
        let len = self.ring.len();
        for (j, o) in out.iter_mut().enumerate() {
            let k = (self.head + j * spacing) % len;
            let alpha = self.ring[k];
            let x = match (eps.get(j), self.err_ring.get(k)) {
                (Some(&e), Some(&w)) => {
                    let keep = 1.0 - e * e;
                    keep * alpha + e * keep.sqrt() * w
                }
                _ => alpha,
            };
            *o = (x as f32).clamp(-PREVIEW_BOUND_RAD, PREVIEW_BOUND_RAD);
        }
    }

    /// Writes the episode's f = A sin(ω t) at the same times as [`Preview::write`]'s samples
    /// into `out` (float32, clipped).
    fn write_uncertainty(&self, out: &mut [f32], spacing: usize) {
        let (amp, omega) = self.unc;
        for (j, o) in out.iter_mut().enumerate() {
            let t = (self.step + (j * spacing) as u64) as f64 * self.dt_s;
            let x = (amp * (omega * t).sin()) as f32;
            *o = x.clamp(-UNCERTAINTY_BOUND_RAD_S2, UNCERTAINTY_BOUND_RAD_S2);
        }
    }

    /// Writes the preview's entries of a row (`out`: the row after its frames).
    fn write_all(&self, out: &mut [f32], lay: &Layout, eps: &[f64]) {
        let (waves, rest) = out.split_at_mut(lay.preview);
        self.write(waves, lay.spacing_steps, eps);
        if lay.uncertainty {
            self.write_uncertainty(rest, lay.spacing_steps);
        }
    }
}

/// One env's sensor stream and the ship's measurements of the last `latency + 1` steps.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct Meter {
    /// The sensor stream ([`SENSOR_STREAM`]).
    rng: ChaCha8Rng,
    /// Whether the stream was ever started (seeded, or from entropy).
    seeded: bool,
    /// The true measured entries of the last `latency + 1` steps, the oldest at `head`.
    delay: Vec<[f32; MEASURED]>,
    head: usize,
}

impl Default for Meter {
    fn default() -> Self {
        Meter {
            rng: ChaCha8Rng::seed_from_u64(0),
            seeded: false,
            delay: Vec::new(),
            head: 0,
        }
    }
}

impl Meter {
    /// Starts an episode: restarts the stream from `seed` (continues it without one),
    /// and fills the delay line with the reset frame.
    fn start(&mut self, seed: Option<u64>, frame: &[f32], latency: usize) {
        let fresh = seed.is_some() || !self.seeded;
        super::episode::seed_stream(&mut self.rng, &mut self.seeded, seed);
        if fresh {
            self.rng.set_stream(SENSOR_STREAM);
        }
        let now = head_of(frame);
        self.delay.clear();
        self.delay.resize(latency + 1, now);
        self.head = 0;
    }

    /// The radar's error sea of an episode: `components` with phases drawn from the stream
    /// ([`error_sea_from`]).
    fn error_sea(&mut self, components: &[WaveComponent]) -> Vec<WaveComponent> {
        error_sea_from(components, &mut self.rng)
    }

    /// Records this step's true `frame` (`push`: false at a reset, whose frame is already
    /// the whole delay line) and returns its measured version.
    fn measure(
        &mut self,
        frame: &[f32],
        push: bool,
        lay: &Layout,
        p: &SenseParams,
    ) -> [f32; OBS_DIM] {
        let mut out = [0.0f32; OBS_DIM];
        out.copy_from_slice(frame);
        if push {
            let len = self.delay.len();
            self.delay[self.head] = head_of(frame);
            self.head = (self.head + 1) % len;
        }
        let past = self.delay[self.head];
        for j in 0..MEASURED {
            let mut x = past[j];
            if lay.noise {
                let z: f64 = self.rng.sample(StandardNormal);
                x = (f64::from(x) + p.noise_std[j] * z) as f32;
            }
            out[j] = x.clamp(p.low[j], p.high[j]);
        }
        out
    }

    /// Whether the delay line fits `latency` (empty before the first reset), for snapshots
    /// read from bytes.
    pub(crate) fn check_shape(&self, latency: usize) -> Result<(), String> {
        if self.delay.is_empty() {
            return Ok(());
        }
        if self.delay.len() != latency + 1 || self.head >= self.delay.len() {
            return Err(format!(
                "a delay line of {} frames at {}, {} expected",
                self.delay.len(),
                self.head,
                latency + 1
            ));
        }
        Ok(())
    }
}

/// The measured entries of a frame.
fn head_of(frame: &[f32]) -> [f32; MEASURED] {
    [frame[0], frame[1], frame[2], frame[3]]
}

/// What one env's sensors need of a new episode.
pub(crate) struct NewEpisode<'a> {
    /// Its wave.
    pub components: &'a [WaveComponent],
    /// Its uncertainty f = A sin(ω t): (A rad/s², ω rad/s).
    pub uncertainty: (f64, f64),
    /// Its sea statistics ([`sea_entries`]).
    pub sea: [f64; SEA_DIM],
}

/// What one env's sensors need from the step or reset that just happened.
pub(crate) struct Event<'a> {
    /// The env's new plain observation (true values).
    pub frame: &'a [f32],
    /// The new episode, if the env was reset (its step is then `step`).
    pub reset: Option<NewEpisode<'a>>,
    /// The seed of a seeded reset (restarts the sensor stream).
    pub seed: Option<u64>,
    /// The final plain observation of an episode that ended and was reset in this step
    /// (`SameStep` mode).
    pub final_frame: Option<&'a [f32]>,
    /// The env's step in its (new) episode.
    pub step: u64,
    /// Control step, s.
    pub dt_s: f64,
    /// The env's config's sensor parameters.
    pub sense: &'a SenseParams,
}

/// One env's sensor state and rows: its observation row, its final-observation row
/// (`SameStep` mode), its preview and its meter.
pub(crate) struct EnvSensors<'a> {
    pub row: &'a mut [f32],
    pub final_row: &'a mut [f32],
    /// `None` without a preview.
    pub preview: Option<&'a mut Preview>,
    /// `None` without noise, latency or the radar's error.
    pub meter: Option<&'a mut Meter>,
    /// The current frame as measured (`None` unless the ship's entries are measured).
    pub frame: Option<&'a mut [f32]>,
}

impl EnvSensors<'_> {
    /// The measured version of `frame` (itself without noise and latency).
    fn measure(
        &mut self,
        frame: &[f32],
        push: bool,
        lay: &Layout,
        p: &SenseParams,
    ) -> [f32; OBS_DIM] {
        match self.meter.as_deref_mut() {
            Some(m) if lay.measured() => m.measure(frame, push, lay, p),
            _ => {
                let mut out = [0.0f32; OBS_DIM];
                out.copy_from_slice(frame);
                out
            }
        }
    }

    /// Brings the rows up to date after `ev`.
    pub fn update(&mut self, lay: &Layout, ev: &Event<'_>) {
        let eps = &ev.sense.preview_eps[..];
        if let Some(fin) = ev.final_frame {
            // The old episode's last observation: its history moved on, its preview one step
            // further (the preview still holds the old episode's wave).
            let fin = self.measure(fin, true, lay, ev.sense);
            self.final_row.copy_from_slice(self.row);
            shift_in(self.final_row, lay, &fin);
            if let Some(p) = self.preview.as_deref_mut() {
                p.advance();
                p.write_all(
                    &mut self.final_row[lay.frames * OBS_DIM..lay.sea_start()],
                    lay,
                    eps,
                );
            }
        }
        match ev.reset {
            Some(NewEpisode {
                components,
                uncertainty,
                sea,
            }) => {
                let mut error = None;
                if let Some(m) = self.meter.as_deref_mut() {
                    m.start(ev.seed, ev.frame, lay.latency);
                    if lay.radar_error {
                        error = Some(m.error_sea(components));
                    }
                }
                let frame = self.measure(ev.frame, false, lay, ev.sense);
                if let Some(f) = self.frame.as_deref_mut() {
                    f.copy_from_slice(&frame);
                }
                let hist = &mut self.row[..lay.frames * OBS_DIM];
                hist[..OBS_DIM].copy_from_slice(&frame);
                for k in 1..lay.frames {
                    let dst = &mut hist[k * OBS_DIM..(k + 1) * OBS_DIM];
                    match lay.padding {
                        HistoryPadding::Reset => dst.copy_from_slice(&frame),
                        HistoryPadding::Zero => dst.fill(0.0),
                    }
                }
                if lay.sea {
                    let (lo, hi) = sea_bounds();
                    let out = &mut self.row[lay.sea_start()..];
                    for (j, o) in out.iter_mut().enumerate() {
                        *o = (sea[j] as f32).clamp(lo[j], hi[j]);
                    }
                }
                if let Some(p) = self.preview.as_deref_mut() {
                    p.start(
                        components,
                        error.as_deref(),
                        uncertainty,
                        ev.step,
                        ev.dt_s,
                        lay.lead_steps(),
                    );
                }
            }
            None => {
                let frame = self.measure(ev.frame, true, lay, ev.sense);
                if let Some(f) = self.frame.as_deref_mut() {
                    f.copy_from_slice(&frame);
                }
                shift_in(self.row, lay, &frame);
                if let Some(p) = self.preview.as_deref_mut() {
                    p.advance();
                }
            }
        }
        if let Some(p) = self.preview.as_deref() {
            p.write_all(
                &mut self.row[lay.frames * OBS_DIM..lay.sea_start()],
                lay,
                eps,
            );
        }
    }
}

/// Moves a row's history one step back and puts `frame` in front.
fn shift_in(row: &mut [f32], lay: &Layout, frame: &[f32]) {
    let n = lay.frames * OBS_DIM;
    row.copy_within(0..n - OBS_DIM, OBS_DIM);
    row[..OBS_DIM].copy_from_slice(frame);
}

/// The sensors of a batch whose layout is not the plain one: every env's observation row
/// and final-observation row, and its preview.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct Sensors {
    pub layout: Layout,
    /// Observations, `num_envs × dim`.
    pub rows: Vec<f32>,
    /// Final observations of `SameStep` mode, `num_envs × dim`.
    pub finals: Vec<f32>,
    /// One per env (empty without a preview).
    pub previews: Vec<Preview>,
    /// One per env (empty without noise, latency or the radar's error).
    pub meters: Vec<Meter>,
    /// The current plain frames as measured, `num_envs × OBS_DIM` (empty unless the ship's
    /// entries are measured).
    pub frames: Vec<f32>,
}

impl Sensors {
    /// The sensors of `n` envs of layout `layout` (`None` for the plain layout).
    pub fn new(n: usize, layout: Layout) -> Result<Option<Sensors>, crate::error::EnvError> {
        use crate::error::try_vec;
        if layout.is_plain() {
            return Ok(None);
        }
        let dim = layout.dim();
        let total = n.saturating_mul(dim);
        let previews = if layout.preview > 0 {
            try_vec(n, Preview::default(), "num_envs", "the wave previews")?
        } else {
            Vec::new()
        };
        let meters = if layout.metered() {
            try_vec(n, Meter::default(), "num_envs", "the sensor streams")?
        } else {
            Vec::new()
        };
        let frames = if layout.measured() {
            try_vec(n * OBS_DIM, 0.0, "num_envs", "the measured observations")?
        } else {
            Vec::new()
        };
        Ok(Some(Sensors {
            layout,
            rows: try_vec(total, 0.0, "num_envs", "the observations")?,
            finals: try_vec(total, 0.0, "num_envs", "the final observations")?,
            previews,
            meters,
            frames,
        }))
    }

    /// Env `i`'s sensor state.
    pub fn env(&mut self, i: usize) -> EnvSensors<'_> {
        let d = self.layout.dim();
        EnvSensors {
            row: &mut self.rows[i * d..(i + 1) * d],
            final_row: &mut self.finals[i * d..(i + 1) * d],
            preview: self.previews.get_mut(i),
            meter: self.meters.get_mut(i),
            frame: self.frames.get_mut(i * OBS_DIM..(i + 1) * OBS_DIM),
        }
    }

    /// The current plain frames as measured, `num_envs × OBS_DIM`, if the ship's entries
    /// are measured with noise or latency.
    pub fn measured_frames(&self) -> Option<&[f32]> {
        self.layout.measured().then_some(&self.frames[..])
    }

    /// Every env's sensor state, for [`EnvSensors::update`].
    pub fn envs(&mut self) -> Vec<EnvSensors<'_>> {
        let dim = self.layout.dim();
        let mut previews = self.previews.iter_mut();
        let mut meters = self.meters.iter_mut();
        let mut frames = self.frames.chunks_exact_mut(OBS_DIM);
        self.rows
            .chunks_exact_mut(dim)
            .zip(self.finals.chunks_exact_mut(dim))
            .map(|(row, final_row)| EnvSensors {
                row,
                final_row,
                preview: previews.next(),
                meter: meters.next(),
                frame: frames.next(),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(k: u32, h: f64) -> Config {
        let mut c = Config::default();
        c.observation.history_steps = k;
        c.observation.wave_preview_s = h;
        c
    }

    #[test]
    fn layout_and_names() {
        let c = cfg(2, 5.0);
        let lay = Layout::of(&c);
        assert_eq!(lay.frames, 3);
        assert_eq!(lay.preview, 11);
        assert_eq!(lay.spacing_steps, 5);
        assert_eq!(lay.lead_steps(), 50);
        assert_eq!(lay.dim(), 3 * OBS_DIM + 11);
        let names = observation_names(&c);
        assert_eq!(names.len(), lay.dim());
        assert_eq!(names[0], "roll_rad");
        assert_eq!(names[OBS_DIM], "roll_rad[t-1]");
        assert_eq!(names[3 * OBS_DIM], "wave_slope_rad[t+0s]");
        assert_eq!(names[3 * OBS_DIM + 1], "wave_slope_rad[t+0.5s]");
        assert_eq!(
            names.last().map(String::as_str),
            Some("wave_slope_rad[t+5s]")
        );
        let (lo, hi) = observation_bounds(&c);
        assert_eq!(lo.len(), lay.dim());
        assert_eq!(&lo[OBS_DIM..2 * OBS_DIM], &lo[..OBS_DIM]);
        assert_eq!(hi[lay.dim() - 1], PREVIEW_BOUND_RAD);
        assert!(Layout::of(&Config::default()).is_plain());
        assert_eq!(observation_dim(&Config::default()), OBS_DIM);
    }

    #[test]
    fn preview_follows_direct_evaluation() {
        let comps: Vec<WaveComponent> = (0..16)
            .map(|i| WaveComponent {
                omega: 0.3 + 0.05 * i as f64,
                omega_e: 0.25 + 0.07 * i as f64,
                slope_amp: 0.01 / (1.0 + i as f64),
                phase: 0.4 * i as f64,
            })
            .collect();
        let (dt, lead) = (0.1, 50);
        let mut p = Preview::default();
        p.start(&comps, None, (0.0, 1.0), 0, dt, lead);
        for s in 0..3000u64 {
            for m in [0usize, 1, 25, 50] {
                let want = slope_at(&comps, (s + m as u64) as f64 * dt);
                let got = p.ring[(p.head + m) % p.ring.len()];
                assert!((got - want).abs() < 1e-13, "step {s} +{m}: {got} vs {want}");
            }
            p.advance();
        }
    }
}
