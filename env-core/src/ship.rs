//! The ship's roll coefficients from a configuration: the hull of the roll equation
//! (1)/(3) and the fins' lift moment (2), in SI.
//!
//! I φ̈ + B1 φ̇ + B2 |φ̇| φ̇ + C1 φ + C2 φ³ + C3 φ⁵ = −C1 α_m − Σ_pairs M_p + I f,
//!
//! with M_p = [`crate::fins::FINS_PER_PAIR`] · k_fin · v² ·
//! stall(δ_p + φ̇ l_f / v) the moment of pair p and k_fin = ½ ρ A_f C_Lα l_f
//! ([`fin_moment_coef`]). The env integrates it (with the per-episode hull spread, and a
//! passive twin without fins); the controllers of `finstab-baselines` use the same
//! coefficients, without the spread, as their nominal model. Units and the two readings
//! of the paper's hull numbers: [`crate::config`].

use crate::config::{Config, FinConfig};
use crate::fins::FINS_PER_PAIR;

/// The hull's roll coefficients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hull {
    /// Roll inertia including added inertia I = I_x + ΔI_x, kg·m².
    pub inertia_kg_m2: f64,
    /// Linear damping B1, N·m·s/rad.
    pub b1: f64,
    /// Quadratic damping B2, N·m·s²/rad².
    pub b2: f64,
    /// Linear restoring C1, N·m/rad (also the wave moment's factor: −C1·α_m).
    pub c1: f64,
    /// Cubic restoring C2, N·m/rad³.
    pub c2: f64,
    /// Quintic restoring C3, N·m/rad⁵.
    pub c3: f64,
}

impl Hull {
    /// The nominal hull of a configuration (no per-episode spread).
    pub fn from_config(c: &Config) -> Self {
        Hull {
            inertia_kg_m2: c.ship.inertia_kg_m2,
            b1: c.ship.b1,
            b2: c.ship.b2,
            c1: c.ship.c1_value(c.sim.gravity_m_s2),
            c2: c.ship.c2,
            c3: c.ship.c3,
        }
    }

    /// [I, B1, B2, C1, C2, C3], in the order of
    /// [`EpisodeParams::hull_factors`](crate::EpisodeParams::hull_factors).
    pub fn coefficients(&self) -> [f64; 6] {
        [
            self.inertia_kg_m2,
            self.b1,
            self.b2,
            self.c1,
            self.c2,
            self.c3,
        ]
    }
}

/// One fin's roll moment per rad of effective angle of attack per (m/s)² of ship speed,
/// k_fin = ½ ρ A_f C_Lα l_f, N·m·s²/(m²·rad).
pub fn fin_moment_coef(f: &FinConfig) -> f64 {
    0.5 * f.water_density_kg_m3 * f.area_m2 * f.lift_slope_per_rad * f.arm_m
}

/// A pair's roll moment per rad of effective angle per (m/s)², N·m·s²/(m²·rad):
/// [`FINS_PER_PAIR`] × [`fin_moment_coef`].
pub fn pair_moment_coef(f: &FinConfig) -> f64 {
    FINS_PER_PAIR as f64 * fin_moment_coef(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coefficients_follow_the_config() {
        let c = Config::default();
        let h = Hull::from_config(&c);
        assert_eq!(h.c1, c.ship.displacement_kg * 9.81 * c.ship.gm_m);
        // ½ · 1025 · 4 · 2.6 · 4.5 per fin.
        assert!((fin_moment_coef(&c.fins) - 0.5 * 1025.0 * 4.0 * 2.6 * 4.5).abs() < 1e-9);
        assert_eq!(pair_moment_coef(&c.fins), 2.0 * fin_moment_coef(&c.fins));
    }
}
