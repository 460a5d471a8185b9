//! Irregular long-crested waves and the effective wave slope α_m(t).
//!
//! α_m(t) = r · sin β · Σ_i a_i k_i sin(ω_e,i t + ε_i), with
//! - a_i = √(2 S(ω_i) Δω) the amplitude of component i of the elevation spectrum S,
//! - k_i = ω_i²/g its wave number (deep water), so a_i k_i is its slope amplitude,
//! - ω_e,i = ω_i − ω_i² U cos β / g its encounter frequency at ship speed U and heading β
//!   (β = 90° beam sea, 0° following, 180° head sea),
//! - ε_i a uniform random phase and ω_i uniform at random inside the i-th of `components`
//!   equal bins of [ω_min, ω_max] = [`omega_min_factor`, `omega_max_factor`] × ω_p.
//!
//! The slope spectrum is therefore S_α(ω) = (ω⁴/g²) S(ω) (times r² sin² β), and the
//! variance of α_m is Σ (a_i k_i)²/2 ≈ ∫ S_α dω over the band.
//!
//! # The phasor bank
//! The engine advances α_m without a trigonometric function per step: each component is a
//! phasor z_i = a_i k_i r sin β · e^{i(ω_e,i t + ε_i)}, whose imaginary part is the
//! component's slope, rotated by e^{i ω_e,i h/2} every half substep (h = dt / substeps, the
//! RK4 stage times). The phasors of a block of `L` envs ([`crate::kernel`]) live in one
//! slice of `bank_len` values: four planes of `components × L` values (real part,
//! imaginary part, rotation's real part, rotation's imaginary part), component-major and
//! lanes innermost (index `i·L + l` in a plane), so that one line of the recursion is one
//! vector operation over the lanes. `init_bank` makes every lane inert (zero phasor,
//! rotation 1); `draw_into_bank` draws an episode's components into one lane.
//!
//! [`omega_min_factor`]: crate::config::WaveConfig::omega_min_factor
//! [`omega_max_factor`]: crate::config::WaveConfig::omega_max_factor

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::config::Spectrum;

/// (2π)⁴: with it the ITTC spectrum in the modal period T0 reads A = (5/16)(2π)⁴ Hs²/T0⁴
/// ≈ 487 Hs²/T0⁴ and B = (5/4)(2π)⁴/T0⁴ ≈ 1949/T0⁴.
const TWO_PI_4: f64 = (2.0 * PI) * (2.0 * PI) * (2.0 * PI) * (2.0 * PI);

/// Parameters of one sea for one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeaParams {
    /// Spectrum family.
    pub spectrum: Spectrum,
    /// Significant wave height, m.
    pub hs_m: f64,
    /// Modal period, s.
    pub t0_s: f64,
    /// JONSWAP peak enhancement γ (ignored for ITTC).
    pub gamma: f64,
}

impl SeaParams {
    /// Peak frequency ω_p = 2π/T0, rad/s.
    pub fn omega_peak(&self) -> f64 {
        2.0 * PI / self.t0_s
    }

    /// One-sided elevation spectral density S(ω), m²·s/rad.
    ///
    /// ITTC (modified Pierson–Moskowitz, modal period T0): S = A ω⁻⁵ exp(−B ω⁻⁴) with
    /// A = (5/16)(2π)⁴ Hs²/T0⁴ and B = (5/4)(2π)⁴/T0⁴, so that ∫S dω = Hs²/16.
    /// JONSWAP: the ITTC shape × γ^exp(−(ω−ω_p)²/(2σ²ω_p²)) (σ = 0.07 below the peak, 0.09
    /// above) × (1 − 0.287 ln γ), the normalisation that keeps Hs to within a few percent.
    pub fn density(&self, omega: f64) -> f64 {
        if omega <= 0.0 || self.hs_m <= 0.0 {
            return 0.0;
        }
        match self.spectrum {
            Spectrum::None => 0.0,
            Spectrum::Ittc => self.ittc(omega),
            Spectrum::Jonswap => {
                let wp = self.omega_peak();
                let sigma = if omega <= wp { 0.07 } else { 0.09 };
                let r = (-(omega - wp).powi(2) / (2.0 * sigma * sigma * wp * wp)).exp();
                (1.0 - 0.287 * self.gamma.ln()) * self.ittc(omega) * self.gamma.powf(r)
            }
        }
    }

    fn ittc(&self, omega: f64) -> f64 {
        let t4 = self.t0_s.powi(4);
        let a = 5.0 / 16.0 * TWO_PI_4 * self.hs_m * self.hs_m / t4;
        let b = 5.0 / 4.0 * TWO_PI_4 / t4;
        let w4 = omega.powi(4);
        a / (w4 * omega) * (-b / w4).exp()
    }

    /// Slope spectral density S_α(ω) = (ω⁴/g²) S(ω), rad²·s/rad (before r² sin² β).
    pub fn slope_density(&self, omega: f64, g: f64) -> f64 {
        omega.powi(4) / (g * g) * self.density(omega)
    }
}

/// One sampled wave component.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WaveComponent {
    /// Wave frequency ω_i, rad/s.
    pub omega: f64,
    /// Encounter frequency ω_e,i, rad/s (may be negative in following seas).
    pub omega_e: f64,
    /// Slope amplitude r sin β a_i k_i, rad.
    pub slope_amp: f64,
    /// Phase ε_i, rad.
    pub phase: f64,
}

/// Everything needed to build the components of one episode's sea.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WaveDraw {
    /// The sea.
    pub sea: SeaParams,
    /// Heading β, rad.
    pub heading_rad: f64,
    /// Ship speed U, m/s.
    pub speed_m_s: f64,
    /// Effective slope factor r.
    pub slope_factor: f64,
    /// ω_min / ω_p.
    pub omega_min_factor: f64,
    /// ω_max / ω_p.
    pub omega_max_factor: f64,
    /// Gravity, m/s².
    pub g: f64,
}

impl WaveDraw {
    /// Component `i` of `n`, given its two uniform draws `u_freq` (position in its bin) and
    /// `u_phase` (phase / 2π), both in [0, 1).
    pub fn component(&self, i: usize, n: usize, u_freq: f64, u_phase: f64) -> WaveComponent {
        let wp = self.sea.omega_peak();
        let lo = self.omega_min_factor * wp;
        let hi = self.omega_max_factor * wp;
        let dw = (hi - lo) / n as f64;
        let omega = lo + (i as f64 + u_freq) * dw;
        let amp = (2.0 * self.sea.density(omega) * dw).sqrt();
        let k = omega * omega / self.g;
        let (sb, cb) = self.heading_rad.sin_cos();
        WaveComponent {
            omega,
            omega_e: omega - omega * omega * self.speed_m_s * cb / self.g,
            slope_amp: self.slope_factor * sb * amp * k,
            phase: 2.0 * PI * u_phase,
        }
    }
}

/// α_m(t) evaluated directly from components (the reference for the phasor recursion the
/// batch engine uses).
pub fn slope_at(components: &[WaveComponent], t: f64) -> f64 {
    components
        .iter()
        .map(|c| c.slope_amp * (c.omega_e * t + c.phase).sin())
        .sum()
}

/// Control steps of α_m computed ahead per pass over a block's phasor bank.
pub const SLOPE_BLOCK_STEPS: usize = 32;

/// Length of the phasor bank of a block of `lanes` envs with `components` components.
pub(crate) fn bank_len(components: usize, lanes: usize) -> usize {
    4 * components * lanes
}

/// Makes every lane of a bank inert: zero phasors, rotation 1 + 0i.
pub(crate) fn init_bank(bank: &mut [f64], components: usize, lanes: usize) {
    let plane = components * lanes;
    bank.fill(0.0);
    for v in &mut bank[2 * plane..3 * plane] {
        *v = 1.0;
    }
}

/// The four planes of a bank: (re, im) mutable, (rotation re, rotation im).
#[inline(always)]
pub(crate) fn bank_planes(
    bank: &mut [f64],
    components: usize,
    lanes: usize,
) -> (&mut [f64], &mut [f64], &[f64], &[f64]) {
    let plane = components * lanes;
    let (re, rest) = bank.split_at_mut(plane);
    let (im, rest) = rest.split_at_mut(plane);
    let (rr, ri) = rest.split_at(plane);
    (re, im, rr, ri)
}

/// One lane of a block's phasor bank.
pub(crate) struct BankLane<'a> {
    /// The block's bank ([`bank_len`] values).
    pub bank: &'a mut [f64],
    /// Lanes of the block.
    pub lanes: usize,
    /// The lane.
    pub lane: usize,
}

/// Draws the `components.len()` components of one episode's sea (two uniform draws per
/// component from `rng`, in component order: position in its bin, phase), with zero
/// amplitudes when `calm` (the `none` spectrum, which keeps the stream aligned), and writes
/// them into a lane of a bank as phasors rotating by half a substep `substep_s` (s).
/// Returns α_m at t = 0, rad.
pub(crate) fn draw_into_bank<R: rand::Rng + ?Sized>(
    draw: &WaveDraw,
    calm: bool,
    rng: &mut R,
    components: &mut [WaveComponent],
    to: BankLane<'_>,
    substep_s: f64,
) -> f64 {
    use rand::RngExt;
    let k = components.len();
    let BankLane { bank, lanes, lane } = to;
    let plane = k * lanes;
    let mut alpha = 0.0;
    for (i, slot) in components.iter_mut().enumerate() {
        let u_f: f64 = rng.random();
        let u_p: f64 = rng.random();
        let mut comp = draw.component(i, k, u_f, u_p);
        if calm {
            comp.slope_amp = 0.0;
        }
        *slot = comp;
        let amp = comp.slope_amp;
        let (sp, cp) = comp.phase.sin_cos();
        let (sr, cr) = (comp.omega_e * 0.5 * substep_s).sin_cos();
        let at = i * lanes + lane;
        bank[at] = amp * cp;
        bank[plane + at] = amp * sp;
        bank[2 * plane + at] = cr;
        bank[3 * plane + at] = sr;
        alpha += amp * sp;
    }
    alpha
}

#[cfg(test)]
mod tests {
    use super::*;

    fn integrate(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
        // Composite Simpson.
        let h = (b - a) / n as f64;
        let mut s = f(a) + f(b);
        for i in 1..n {
            let x = a + h * i as f64;
            s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(x);
        }
        s * h / 3.0
    }

    #[test]
    fn ittc_has_the_right_variance_and_peak() {
        let sea = SeaParams {
            spectrum: Spectrum::Ittc,
            hs_m: 3.3,
            t0_s: 9.7,
            gamma: 3.3,
        };
        let m0 = integrate(|w| sea.density(w), 0.05, 20.0, 200_000);
        assert!((m0 - 3.3f64.powi(2) / 16.0).abs() / m0 < 1e-4, "{m0}");
        // The peak is at ω_p = 2π/T0.
        let wp = sea.omega_peak();
        assert!(sea.density(wp) > sea.density(wp * 0.98));
        assert!(sea.density(wp) > sea.density(wp * 1.02));
        // The printed constants (487, 1949) are the exact ones rounded.
        assert!((5.0 / 16.0 * TWO_PI_4 - 487.0).abs() < 0.1);
        assert!((5.0 / 4.0 * TWO_PI_4 - 1949.0).abs() < 1.0);
    }

    #[test]
    fn jonswap_keeps_hs_within_a_few_percent() {
        let sea = SeaParams {
            spectrum: Spectrum::Jonswap,
            hs_m: 3.3,
            t0_s: 9.7,
            gamma: 3.3,
        };
        let m0 = integrate(|w| sea.density(w), 0.05, 20.0, 200_000);
        let hs = 4.0 * m0.sqrt();
        assert!((hs - 3.3).abs() / 3.3 < 0.03, "{hs}");
        let ittc = SeaParams {
            spectrum: Spectrum::Ittc,
            ..sea
        };
        assert!(sea.density(sea.omega_peak()) > 1.5 * ittc.density(sea.omega_peak()));
    }

    #[test]
    fn encounter_frequency_follows_heading() {
        let sea = SeaParams {
            spectrum: Spectrum::Ittc,
            hs_m: 3.0,
            t0_s: 9.0,
            gamma: 1.0,
        };
        let mut d = WaveDraw {
            sea,
            heading_rad: PI / 2.0,
            speed_m_s: 6.0,
            slope_factor: 1.0,
            omega_min_factor: 0.5,
            omega_max_factor: 3.0,
            g: 9.81,
        };
        let beam = d.component(10, 64, 0.5, 0.0);
        assert!((beam.omega_e - beam.omega).abs() < 1e-12);
        d.heading_rad = PI; // head sea: higher encounter frequency, no roll excitation
        let head = d.component(10, 64, 0.5, 0.0);
        assert!(head.omega_e > head.omega);
        assert!(head.slope_amp.abs() < 1e-12);
        d.heading_rad = 0.0;
        let fol = d.component(10, 64, 0.5, 0.0);
        assert!(fol.omega_e < fol.omega);
    }
}
