//! Sensors beyond the plain observation, off by default: a history of past observations and
//! a wave preview, optionally with the uncertainty's preview
//! ([`crate::config::ObservationConfig`]'s `history_steps`, `wave_preview_s`,
//! `uncertainty_preview`).
//!
//! # Layout of an observation with sensors
//! | entries | what |
//! |---|---|
//! | `0 .. 11` | the current observation ([`super::observation`]), so that every controller reading the plain layout works unchanged |
//! | `11·k .. 11·(k+1)`, k = 1..=K | the observation of k steps ago (newest first) |
//! | `11·(K+1) + j`, j = 0..P−1 | α_m(t + j·Δ), rad: the effective wave slope now and every Δ = `wave_preview_spacing_s` up to `wave_preview_s` ahead |
//! | `11·(K+1) + P + j`, j = 0..P−1 | f(t + j·Δ), rad/s²: the model uncertainty at the same times (`uncertainty_preview` only) |
//!
//! K = `history_steps`; P = `wave_preview_s / wave_preview_spacing_s + 1` when the preview is
//! on, else 0. The frames are newest first, the reverse of Gymnasium's
//! `FrameStackObservation` and SB3's `VecFrameStack` (oldest first): reshaped to
//! `(K + 1, 11)` and reversed along the first axis, the history equals theirs over the
//! plain env (tested), with `history_padding = "reset"` for Gymnasium's default padding and
//! `"zero"` for SB3's.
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

use serde::{Deserialize, Serialize};

use crate::config::{Config, HistoryPadding};
use crate::kernel::rotate_phasor;
use crate::waves::{slope_at, WaveComponent};

use super::observation::{frame_bounds, OBS_DIM, OBS_NAMES};

/// Bound of every preview entry, rad: α_m is clipped to [−π/2, π/2] (a slope beyond it has
/// no meaning; real seas stay far inside).
pub const PREVIEW_BOUND_RAD: f32 = FRAC_PI_2 as f32;

/// Bound of every uncertainty-preview entry, rad/s²: the largest valid
/// `uncertainty.amplitude_rad_s2` ([`crate::config::MAX_UNCERTAINTY_RAD_S2`]).
pub const UNCERTAINTY_BOUND_RAD_S2: f32 = crate::config::MAX_UNCERTAINTY_RAD_S2 as f32;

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
        }
    }

    /// Length of one observation.
    pub fn dim(&self) -> usize {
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

    /// Whether the observation is the plain one (no history, no preview).
    pub fn is_plain(&self) -> bool {
        self.frames == 1 && self.preview == 0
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
/// preview and `"uncertainty_rad_s2[t+<s>s]"` for the uncertainty's.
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
    out
}

/// Bounds of a config's observation space: the plain bounds
/// ([`super::observation::frame_bounds`]) for every frame, ±[`PREVIEW_BOUND_RAD`] for the
/// wave preview, ±[`UNCERTAINTY_BOUND_RAD_S2`] for the uncertainty's.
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
    low.resize(lay.dim(), -UNCERTAINTY_BOUND_RAD_S2);
    high.resize(lay.dim(), UNCERTAINTY_BOUND_RAD_S2);
    (low, high)
}

/// One env's wave preview: α_m at the next `lead + 1` control-step times, and the phasors
/// `lead` steps ahead; the env's step and its uncertainty (for the uncertainty preview).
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
}

impl Preview {
    /// Starts the preview of an episode whose wave is `components`, at step `step` (control
    /// step `dt_s`, s), `lead` steps ahead.
    /// `unc` = (A rad/s², ω rad/s) of its uncertainty f = A sin(ω t).
    fn start(
        &mut self,
        components: &[WaveComponent],
        unc: (f64, f64),
        step: u64,
        dt_s: f64,
        lead: usize,
    ) {
        self.ring.clear();
        self.ring
            .extend((0..=lead).map(|m| slope_at(components, (step + m as u64) as f64 * dt_s)));
        self.head = 0;
        self.step = step;
        self.unc = unc;
        self.dt_s = dt_s;
        let t = (step + lead as u64) as f64 * dt_s;
        self.re.clear();
        self.im.clear();
        self.rot_re.clear();
        self.rot_im.clear();
        for c in components {
            let (s, co) = (c.omega_e * t + c.phase).sin_cos();
            self.re.push(c.slope_amp * co);
            self.im.push(c.slope_amp * s);
            let (rs, rc) = (c.omega_e * dt_s).sin_cos();
            self.rot_re.push(rc);
            self.rot_im.push(rs);
        }
    }

    /// Whether the buffers fit `components` wave components and a lead of `lead` steps
    /// (empty before the first reset), for snapshots read from bytes; what is wrong if not.
    pub(crate) fn check_shape(&self, components: usize, lead: usize) -> Result<(), String> {
        let phasors = [&self.re, &self.im, &self.rot_re, &self.rot_im];
        if self.ring.is_empty() && phasors.iter().all(|v| v.is_empty()) {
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
        Ok(())
    }

    /// Moves the preview one control step on.
    fn advance(&mut self) {
        let mut sum = 0.0;
        for i in 0..self.re.len() {
            let (a, b) = rotate_phasor(self.re[i], self.im[i], self.rot_re[i], self.rot_im[i]);
            self.re[i] = a;
            self.im[i] = b;
            sum += b;
        }
        let len = self.ring.len();
        self.ring[self.head] = sum;
        self.head = (self.head + 1) % len;
        self.step += 1;
    }

    /// Writes the samples every `spacing` steps from now into `out` (float32, clipped).
    fn write(&self, out: &mut [f32], spacing: usize) {
        let len = self.ring.len();
        for (j, o) in out.iter_mut().enumerate() {
            let x = self.ring[(self.head + j * spacing) % len] as f32;
            *o = x.clamp(-PREVIEW_BOUND_RAD, PREVIEW_BOUND_RAD);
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
    fn write_all(&self, out: &mut [f32], lay: &Layout) {
        let (waves, rest) = out.split_at_mut(lay.preview);
        self.write(waves, lay.spacing_steps);
        if lay.uncertainty {
            self.write_uncertainty(rest, lay.spacing_steps);
        }
    }
}

/// What one env's sensors need from the step or reset that just happened.
pub(crate) struct Event<'a> {
    /// The env's new plain observation.
    pub frame: &'a [f32],
    /// The new episode's wave and its uncertainty f = A sin(ω t), (A rad/s², ω rad/s), if
    /// the env was reset (its step is then `step`).
    pub reset: Option<(&'a [WaveComponent], (f64, f64))>,
    /// The final plain observation of an episode that ended and was reset in this step
    /// (`SameStep` mode).
    pub final_frame: Option<&'a [f32]>,
    /// The env's step in its (new) episode.
    pub step: u64,
    /// Control step, s.
    pub dt_s: f64,
}

/// One env's sensor state and rows: its observation row, its final-observation row
/// (`SameStep` mode) and its preview.
pub(crate) struct EnvSensors<'a> {
    pub row: &'a mut [f32],
    pub final_row: &'a mut [f32],
    /// `None` without a preview.
    pub preview: Option<&'a mut Preview>,
}

impl EnvSensors<'_> {
    /// Brings the rows up to date after `ev`.
    pub fn update(&mut self, lay: &Layout, ev: &Event<'_>) {
        if let Some(fin) = ev.final_frame {
            // The old episode's last observation: its history moved on, its preview one step
            // further (the preview still holds the old episode's wave).
            self.final_row.copy_from_slice(self.row);
            shift_in(self.final_row, lay, fin);
            if let Some(p) = self.preview.as_deref_mut() {
                p.advance();
                p.write_all(&mut self.final_row[lay.frames * OBS_DIM..], lay);
            }
        }
        match ev.reset {
            Some((components, uncertainty)) => {
                let hist = &mut self.row[..lay.frames * OBS_DIM];
                hist[..OBS_DIM].copy_from_slice(ev.frame);
                for k in 1..lay.frames {
                    let dst = &mut hist[k * OBS_DIM..(k + 1) * OBS_DIM];
                    match lay.padding {
                        HistoryPadding::Reset => dst.copy_from_slice(ev.frame),
                        HistoryPadding::Zero => dst.fill(0.0),
                    }
                }
                if let Some(p) = self.preview.as_deref_mut() {
                    p.start(components, uncertainty, ev.step, ev.dt_s, lay.lead_steps());
                }
            }
            None => {
                shift_in(self.row, lay, ev.frame);
                if let Some(p) = self.preview.as_deref_mut() {
                    p.advance();
                }
            }
        }
        if let Some(p) = self.preview.as_deref() {
            p.write_all(&mut self.row[lay.frames * OBS_DIM..], lay);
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
        Ok(Some(Sensors {
            layout,
            rows: try_vec(total, 0.0, "num_envs", "the observations")?,
            finals: try_vec(total, 0.0, "num_envs", "the final observations")?,
            previews,
        }))
    }

    /// Env `i`'s sensor state.
    pub fn env(&mut self, i: usize) -> EnvSensors<'_> {
        let d = self.layout.dim();
        EnvSensors {
            row: &mut self.rows[i * d..(i + 1) * d],
            final_row: &mut self.finals[i * d..(i + 1) * d],
            preview: self.previews.get_mut(i),
        }
    }

    /// Every env's sensor state, for [`EnvSensors::update`].
    pub fn envs(&mut self) -> Vec<EnvSensors<'_>> {
        let dim = self.layout.dim();
        let mut previews = self.previews.iter_mut();
        self.rows
            .chunks_exact_mut(dim)
            .zip(self.finals.chunks_exact_mut(dim))
            .map(|(row, final_row)| EnvSensors {
                row,
                final_row,
                preview: previews.next(),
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
        p.start(&comps, (0.0, 1.0), 0, dt, lead);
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
