//! The fin geometry for Python: the exact safe interval of a fin's own angle for a sphere,
//! the paper's closed form (15) beside it, and a sphere placed to touch a fin at an angle.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use finstab_core::geometry::{self, Edge, FinGeometry};
use finstab_core::Config;

use crate::guard::config_err;

fn fin_geometry(config: &str) -> PyResult<(FinGeometry, f64)> {
    let c = Config::from_json_str(config).map_err(config_err)?;
    Ok((
        FinGeometry::from_config(&c.fins),
        c.fins.max_angle_deg.to_radians(),
    ))
}

fn check_sphere(center: &[f64; 3], radius: f64) -> PyResult<()> {
    if !(radius.is_finite() && radius > 0.0) || center.iter().any(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(
            "center/radius: must be finite, radius > 0",
        ));
    }
    Ok(())
}

/// The exact safe interval (rad) of a fin's own angle for a sphere (`center` in the fin
/// frame, m; `radius`, m) under a configuration's fin geometry and angle limit; None if no
/// angle is safe.
#[pyfunction]
pub(crate) fn safe_interval(
    config: &str,
    center: [f64; 3],
    radius: f64,
) -> PyResult<Option<(f64, f64)>> {
    let (g, max) = fin_geometry(config)?;
    check_sphere(&center, radius)?;
    Ok(g.allowed_interval(center, radius, max))
}

/// The paper's closed form (15) for the same sphere, rad (None outside arcsin's domain).
#[pyfunction]
pub(crate) fn paper_closed_form(
    config: &str,
    center: [f64; 3],
    radius: f64,
) -> PyResult<Option<f64>> {
    let (g, _) = fin_geometry(config)?;
    let (a, alpha, d) = geometry::paper_closed_form_inputs(&g, center);
    Ok(geometry::paper_closed_form_bound(a, alpha, radius, d))
}

/// The sphere centre (fin frame, m) that the fin first touches at own angle `contact_rad`
/// (see `finstab_core::geometry::place_sphere`); `edge`: "leading" or "trailing".
#[pyfunction]
#[pyo3(signature = (config, contact_rad, radius, upper=true, edge="leading", y_frac=0.5, tilt=0.0))]
pub(crate) fn place_sphere(
    config: &str,
    contact_rad: f64,
    radius: f64,
    upper: bool,
    edge: &str,
    y_frac: f64,
    tilt: f64,
) -> PyResult<[f64; 3]> {
    let (g, _) = fin_geometry(config)?;
    let e = match edge {
        "leading" => Edge::Leading,
        "trailing" => Edge::Trailing,
        _ => {
            return Err(PyValueError::new_err(format!(
                "edge: {edge:?} is not 'leading' or 'trailing'"
            )))
        }
    };
    Ok(geometry::place_sphere(
        &g,
        upper,
        e,
        contact_rad,
        radius,
        y_frac,
        tilt,
    ))
}
