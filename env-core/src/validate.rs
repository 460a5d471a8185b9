//! Validation of a configuration, and the loaders that validate.
//!
//! Above both the configuration types ([`crate::config`], plain data with each key's range
//! declared once) and the physics ([`crate::geometry`], [`crate::ship`], [`crate::fins`]),
//! which read neither this module nor each other's checks: a configuration is valid when
//! every value is in its declared range, the rules that relate keys hold
//! (`config::check_rules`), and the physical rules hold: the roll dynamics make sense and can
//! be integrated with the configured step, and every scheduled obstacle with an explicit
//! centre can be cleared by some fin angle within the mechanical limit.

use std::path::Path;

use serde_json::Value;

use crate::config::{
    self, json_value, load_value, toml_value, Arrivals, Config, KNOT_M_S, MAX_DAMPING_RATIO,
    MAX_QUADRATIC_DAMPING_RATIO, MAX_RATE_TIMES_SUBSTEP, NATURAL_PERIOD_RANGE_S,
};
use crate::error::ConfigError;
use crate::fins::NUM_FINS;
use crate::geometry::FinGeometry;
use crate::ship::fin_moment_coef;

impl Config {
    /// Builds and validates a configuration from a JSON-like value: a table whose optional
    /// `preset` key names the base preset and whose other keys override it (see
    /// [`Config::merged`]), then [`Config::validate`].
    pub fn from_value(value: &Value) -> Result<Config, ConfigError> {
        let cfg = Config::merged(value)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Parses TOML text (see [`Config::from_value`]).
    pub fn from_toml_str(text: &str) -> Result<Config, ConfigError> {
        Config::from_value(&toml_value(text)?)
    }

    /// Parses JSON text (see [`Config::from_value`]); a key given twice is refused.
    pub fn from_json_str(text: &str) -> Result<Config, ConfigError> {
        Config::from_value(&json_value(text)?)
    }

    /// Reads a `.toml` or `.json` file (by extension; anything else is tried as TOML): a
    /// regular file of at most [`config::MAX_CONFIG_BYTES`] (checked before reading).
    pub fn load(path: impl AsRef<Path>) -> Result<Config, ConfigError> {
        Config::from_value(&load_value(path)?)
    }

    /// Checks every value against its declared range, the rules that relate keys, and the
    /// physical rules (the module docs).
    pub fn validate(&self) -> Result<(), ConfigError> {
        config::check_rules(self)?;
        check_dynamics(self)?;
        check_clearance(self)
    }
}

/// Every scheduled encounter with an explicit centre leaves some fin angle within the
/// mechanical limit that clears it.
fn check_clearance(c: &Config) -> Result<(), ConfigError> {
    let o = &c.obstacles;
    if o.arrivals != Arrivals::Schedule {
        return Ok(());
    }
    let geo = FinGeometry::from_config(&c.fins);
    let max_angle_rad = c.fins.max_angle_deg.to_radians();
    for (i, e) in o.schedule.iter().enumerate() {
        if let Some(cen) = e.center_m {
            if geo
                .allowed_interval(cen, e.radius_m, max_angle_rad)
                .is_none()
            {
                return Err(ConfigError::invalid(
                    format!("obstacles.schedule[{i}].center_m"),
                    "no fin angle within the mechanical limit clears this obstacle",
                ));
            }
        }
    }
    Ok(())
}

/// Checks that the roll dynamics make physical sense and can be integrated with the
/// configured step: a righting (positive) restoring moment C1 φ + C2 φ³ + C3 φ⁵ for
/// 0 < |φ| ≤ capsize, a natural period in [`NATURAL_PERIOD_RANGE_S`], damping ratios below
/// [`MAX_DAMPING_RATIO`] and [`MAX_QUADRATIC_DAMPING_RATIO`], and the fastest rate of the
/// dynamics (the restoring stiffness at any roll up to capsize, the damping of the hull and of
/// the fins' roll-rate-induced lift at the highest speed) times the RK4 substep below
/// [`MAX_RATE_TIMES_SUBSTEP`], for the nominal hull and its per-episode spread.
fn check_dynamics(c: &Config) -> Result<(), ConfigError> {
    let sh = &c.ship;
    let cap = c.sim.capsize_deg.to_radians();
    let x_max = cap * cap;
    let spread = c.uncertainty.hull_spread.clamp(0.0, 0.5);
    let (lo, hi) = (1.0 - spread, 1.0 + spread);
    let inertia = sh.inertia_kg_m2;
    let c1 = sh.c1_value(c.sim.gravity_m_s2);
    // The restoring curve divided by φ, q(x) = C1 + C2 x + C3 x² with x = φ², must stay > 0
    // on [0, cap²] for every spread of the coefficients: check it at the worst corners.
    for f1 in [lo, hi] {
        for f2 in [lo, hi] {
            for f3 in [lo, hi] {
                let (a, b, cc) = (c1 * f1, sh.c2 * f2, sh.c3 * f3);
                let q = |x: f64| a + x * (b + x * cc);
                let mut xs = vec![x_max];
                if cc != 0.0 {
                    let v = -b / (2.0 * cc);
                    if v > 0.0 && v < x_max {
                        xs.push(v);
                    }
                }
                if xs.iter().any(|&x| q(x).is_nan() || q(x) <= 0.0) {
                    return Err(ConfigError::invalid(
                        "ship.c3",
                        format!(
                            "with C1 = {c1}, C2 = {}, C3 = {} (and the hull spread {spread}) the \
                             restoring moment C1 φ + C2 φ³ + C3 φ⁵ is not righting (positive) for \
                             every roll up to the capsize angle {} deg",
                            sh.c2, sh.c3, c.sim.capsize_deg
                        ),
                    ));
                }
            }
        }
    }
    let period = 2.0 * std::f64::consts::PI * (inertia / c1).sqrt();
    let (pmin, pmax) = NATURAL_PERIOD_RANGE_S;
    if !(period >= pmin && period <= pmax) {
        return Err(ConfigError::invalid(
            "ship.inertia_kg_m2",
            format!(
                "the natural roll period 2π √(I / C1) = {period} s (I = {inertia}, C1 = {c1}) is \
                 outside [{pmin}, {pmax}] s"
            ),
        ));
    }
    let critical = 2.0 * (inertia * c1).sqrt();
    let zeta = sh.b1 / critical;
    if zeta.is_nan() || zeta > MAX_DAMPING_RATIO {
        return Err(ConfigError::invalid(
            "ship.b1",
            format!("the damping ratio B1 / (2 √(I C1)) = {zeta} is more than {MAX_DAMPING_RATIO}"),
        ));
    }
    let zeta2 = sh.b2 * std::f64::consts::PI / critical;
    if zeta2.is_nan() || zeta2 > MAX_QUADRATIC_DAMPING_RATIO {
        return Err(ConfigError::invalid(
            "ship.b2",
            format!(
                "the quadratic damping ratio B2 π / (2 √(I C1)) = {zeta2} is more than \
                 {MAX_QUADRATIC_DAMPING_RATIO}"
            ),
        ));
    }
    // Fastest rates, with the spread at its worst (I low, the rest high).
    let i_min = inertia * lo;
    let stiff_max = [0.0, x_max]
        .iter()
        .map(|&x| (c1 + 3.0 * sh.c2.abs() * x + 5.0 * sh.c3.abs() * x * x) * hi)
        .fold(0.0, f64::max);
    let omega = (stiff_max / i_min).sqrt();
    let f = &c.fins;
    let v_max = c.ship.speed_kn.max() * KNOT_M_S;
    let fin_damping = NUM_FINS as f64 * fin_moment_coef(f) * v_max * f.arm_m;
    let damping_rate = ((sh.b1 + sh.b2 * std::f64::consts::PI) * hi + fin_damping) / i_min;
    let h = c.sim.dt_s / c.sim.substeps.max(1) as f64;
    for (field, rate, what) in [
        ("sim.substeps", omega, "the fastest restoring frequency"),
        (
            "sim.substeps",
            damping_rate,
            "the fastest damping rate (hull and fins)",
        ),
    ] {
        if (rate * h).is_nan() || rate * h > MAX_RATE_TIMES_SUBSTEP {
            return Err(ConfigError::invalid(
                field,
                format!(
                    "{what}, {rate} 1/s, times the RK4 substep dt / substeps = {h} s is {}, more \
                     than {MAX_RATE_TIMES_SUBSTEP}: use more substeps or a shorter dt_s (or a \
                     physically sensible hull)",
                    rate * h
                ),
            ));
        }
    }
    Ok(())
}
