//! The nominal roll model a controller knows: the state-space form (4)–(5),
//! ẍ = f0(x) + b0·u + f + d, from an env's configuration (its nominal hull, without the
//! per-episode spread, [`finstab_core::ship`]: the same coefficients the env integrates) and
//! the ship speed it observes.

use finstab_core::fins::NUM_FINS;
use finstab_core::ship::{fin_moment_coef, Hull};
use finstab_core::Config;

/// Nominal hull and fin coefficients of one env.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Nominal {
    /// 1 / (I_x + ΔI_x), 1/(kg·m²).
    pub inv_i: f64,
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
    /// 4 fins × ½ ρ A_f C_Lα l_f: the fins' roll moment per rad of common pair angle per
    /// (m/s)², N·m·s²/(m²·rad).
    pub fins4: f64,
    /// Fin moment arm l_f, m.
    pub arm_m: f64,
    /// Control step, s.
    pub dt_s: f64,
    /// Mechanical fin limit, rad.
    pub max_angle_rad: f64,
}

impl Nominal {
    /// From a validated configuration.
    pub fn from_config(c: &Config) -> Self {
        let f = &c.fins;
        let hull = Hull::from_config(c);
        Nominal {
            inv_i: 1.0 / hull.inertia_kg_m2,
            b1: hull.b1,
            b2: hull.b2,
            c1: hull.c1,
            c2: hull.c2,
            c3: hull.c3,
            fins4: NUM_FINS as f64 * fin_moment_coef(f),
            arm_m: f.arm_m,
            dt_s: c.sim.dt_s,
            max_angle_rad: f.max_angle_deg.to_radians(),
        }
    }

    /// b0 = ∂φ̈/∂u at speed `v` (m/s): the roll acceleration per rad of common pair angle,
    /// 1/s² (negative: a positive pair angle rolls the ship to port).
    pub fn b0(&self, v: f64) -> f64 {
        -self.fins4 * v * v * self.inv_i
    }

    /// f0(φ, φ̇) at speed `v`: the nominal roll acceleration with the fins at zero (the hull's
    /// damping and restoring terms and the fins' roll-rate-induced lift), rad/s².
    pub fn f0(&self, phi: f64, rate: f64, v: f64) -> f64 {
        let p2 = phi * phi;
        let restoring = phi * (self.c1 + p2 * (self.c2 + p2 * self.c3));
        let damping = rate * (self.b1 + self.b2 * rate.abs());
        let induced = self.fins4 * v * self.arm_m * rate; // 4K' (φ̇ l_f / v), K' ∝ v²
        -(restoring + damping + induced) * self.inv_i
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coefficients_match_the_paper_at_12_kn() {
        let n = Nominal::from_config(&Config::preset("paper").unwrap());
        let v = 12.0 * finstab_core::config::KNOT_M_S;
        // 4 · ½ · 1025 · v² · 4 · 2.6 · 4.5 / 3.4383e6 ≈ 1.06 /s².
        assert!((n.b0(v) + 1.063).abs() < 0.01, "{}", n.b0(v));
        // Linear restoring term: −C1/I φ = −0.487 φ.
        assert!((n.f0(1e-3, 0.0, v) / 1e-3 + 0.4874).abs() < 1e-3);
        let r = Nominal::from_config(&Config::default());
        assert!((r.b0(v) / n.b0(v) - 1.0 / 9.81).abs() < 1e-9);
    }
}
