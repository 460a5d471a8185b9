//! Python bindings of finstab (`finstab._core`): a thin layer over `finstab-core`.
//!
//! - Errors of the core map to `ValueError` (bad values, shapes, lengths, config) with the
//!   core's message, which names the field or argument; wrong Python types raise
//!   `TypeError` (pyo3's conversions).
//! - A Rust panic never unwinds into Python: every call into the core runs under
//!   `catch_unwind`; a panic becomes a `RuntimeError` and poisons the batch (every later
//!   call raises until `reset`).
//! - The GIL is released while the batch steps.
#![warn(missing_docs)]

mod policy;

use std::panic::{catch_unwind, AssertUnwindSafe};

use numpy::ndarray::{Array1, Array2, Array4};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray4, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use finstab_core::{
    AutoresetMode, BatchEnv, Config, EnvError, EpisodeStats, Seeds, StepInfo, ACT_DIM, OBS_DIM,
    OBS_NAMES,
};

fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn env_err(e: EnvError) -> PyErr {
    match e {
        EnvError::NonFiniteState { .. } | EnvError::ThreadPool(_) => {
            PyRuntimeError::new_err(e.to_string())
        }
        other => value_err(other),
    }
}

fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic".to_string()
    }
}

/// Names of the built-in presets.
#[pyfunction]
fn presets() -> Vec<&'static str> {
    finstab_core::PRESETS.to_vec()
}

/// The configuration of a preset (default `realistic`) as JSON text.
#[pyfunction]
#[pyo3(signature = (preset=None))]
fn default_config_json(preset: Option<&str>) -> PyResult<String> {
    let c = Config::preset(preset.unwrap_or("realistic")).map_err(value_err)?;
    Ok(c.to_value().to_string())
}

/// Validates a configuration given as JSON text (overrides merged into its `preset`) and
/// returns the complete configuration as JSON text.
#[pyfunction]
fn resolve_config_json(text: &str) -> PyResult<String> {
    let c = Config::from_json_str(text).map_err(value_err)?;
    Ok(c.to_value().to_string())
}

/// Reads a TOML or JSON configuration file and returns the complete configuration as JSON.
#[pyfunction]
fn load_config_json(path: &str) -> PyResult<String> {
    let c = Config::load(path).map_err(value_err)?;
    Ok(c.to_value().to_string())
}

/// A configuration as TOML text.
#[pyfunction]
fn config_json_to_toml(text: &str) -> PyResult<String> {
    let c = Config::from_json_str(text).map_err(value_err)?;
    Ok(c.to_toml_string())
}

fn fin_geometry(config: &str) -> PyResult<(finstab_core::geometry::FinGeometry, f64)> {
    let c = Config::from_json_str(config).map_err(value_err)?;
    Ok((
        finstab_core::geometry::FinGeometry::from_config(&c.fins),
        c.fins.max_angle_deg.to_radians(),
    ))
}

/// The exact safe interval (rad) of a fin's own angle for a sphere (`center` in the fin
/// frame, m; `radius`, m) under a configuration's fin geometry and angle limit; None if no
/// angle is safe.
#[pyfunction]
fn safe_interval(config: &str, center: [f64; 3], radius: f64) -> PyResult<Option<(f64, f64)>> {
    let (g, max) = fin_geometry(config)?;
    if !(radius.is_finite() && radius > 0.0) || center.iter().any(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(
            "center/radius: must be finite, radius > 0",
        ));
    }
    Ok(g.allowed_interval(center, radius, max))
}

/// The paper's closed form (15) for the same sphere, rad (None outside arcsin's domain).
#[pyfunction]
fn paper_closed_form(config: &str, center: [f64; 3], radius: f64) -> PyResult<Option<f64>> {
    let (g, _) = fin_geometry(config)?;
    let (a, alpha, d) = finstab_core::geometry::paper_closed_form_inputs(&g, center);
    Ok(finstab_core::geometry::paper_closed_form_bound(
        a, alpha, radius, d,
    ))
}

/// The sphere centre (fin frame, m) that the fin first touches at own angle `contact_rad`
/// (see `finstab_core::geometry::place_sphere`); `edge`: "leading" or "trailing".
#[pyfunction]
#[pyo3(signature = (config, contact_rad, radius, upper=true, edge="leading", y_frac=0.5, tilt=0.0))]
fn place_sphere(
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
        "leading" => finstab_core::geometry::Edge::Leading,
        "trailing" => finstab_core::geometry::Edge::Trailing,
        _ => {
            return Err(PyValueError::new_err(format!(
                "edge: {edge:?} is not 'leading' or 'trailing'"
            )))
        }
    };
    Ok(finstab_core::geometry::place_sphere(
        &g,
        upper,
        e,
        contact_rad,
        radius,
        y_frac,
        tilt,
    ))
}

fn parse_mode(mode: &str) -> PyResult<AutoresetMode> {
    match mode.to_ascii_lowercase().replace(['-', ' '], "_").as_str() {
        "next_step" | "nextstep" => Ok(AutoresetMode::NextStep),
        "same_step" | "samestep" => Ok(AutoresetMode::SameStep),
        "disabled" => Ok(AutoresetMode::Disabled),
        _ => Err(PyValueError::new_err(format!(
            "autoreset_mode: unknown mode {mode:?} (expected 'next_step', 'same_step' or 'disabled')"
        ))),
    }
}

fn mode_name(m: AutoresetMode) -> &'static str {
    match m {
        AutoresetMode::NextStep => "next_step",
        AutoresetMode::SameStep => "same_step",
        AutoresetMode::Disabled => "disabled",
    }
}

/// Seeds from Python: None, an int (env i gets seed + i) or a list of int-or-None.
enum PySeeds {
    Continue,
    Base(u64),
    PerEnv(Vec<Option<u64>>),
}

fn seed_value(v: &Bound<'_, PyAny>, what: &str) -> PyResult<u64> {
    if v.is_instance_of::<pyo3::types::PyBool>() {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected an int, got a bool"
        )));
    }
    let i: i128 = v.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "{what}: expected an int or None, got {}",
            type_name(v)
        ))
    })?;
    u64::try_from(i).map_err(|_| {
        PyValueError::new_err(format!(
            "{what}: {i} is not a seed (an integer in [0, 2**64))"
        ))
    })
}

fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

fn parse_seeds(seed: Option<&Bound<'_, PyAny>>) -> PyResult<PySeeds> {
    let Some(s) = seed else {
        return Ok(PySeeds::Continue);
    };
    if s.is_none() {
        return Ok(PySeeds::Continue);
    }
    if let Ok(list) = s.cast::<PyList>() {
        let mut out = Vec::with_capacity(list.len());
        for (i, item) in list.iter().enumerate() {
            out.push(if item.is_none() {
                None
            } else {
                Some(seed_value(&item, &format!("seed[{i}]"))?)
            });
        }
        return Ok(PySeeds::PerEnv(out));
    }
    if let Ok(t) = s.cast::<pyo3::types::PyTuple>() {
        let l = PyList::new(s.py(), t.iter())?;
        return parse_seeds(Some(l.as_any()));
    }
    Ok(PySeeds::Base(seed_value(s, "seed")?))
}

/// A batch of finstab environments stepped in Rust (the handle the Python classes hold).
#[pyclass(module = "finstab._core")]
struct CoreBatch {
    env: BatchEnv,
    poisoned: Option<String>,
    /// Renderers kept between `render` calls (one per thread).
    renderers: Vec<finstab_core::render::Renderer>,
}

impl CoreBatch {
    /// Runs `f` on the core with the GIL released, turning a panic into a RuntimeError and
    /// poisoning the batch.
    fn run<T: Send>(
        &mut self,
        py: Python<'_>,
        f: impl FnOnce(&mut BatchEnv) -> Result<T, EnvError> + Send,
    ) -> PyResult<T> {
        if let Some(p) = &self.poisoned {
            return Err(PyRuntimeError::new_err(format!(
                "this batch is unusable after an internal error ({p}); create a new one"
            )));
        }
        let env = &mut self.env;
        let r = py.detach(|| catch_unwind(AssertUnwindSafe(|| f(env))));
        match r {
            Ok(res) => res.map_err(env_err),
            Err(p) => {
                let msg = panic_message(p);
                self.poisoned = Some(msg.clone());
                Err(PyRuntimeError::new_err(format!(
                    "internal error in the finstab core: {msg}"
                )))
            }
        }
    }

    fn check_env_index(&self, i: usize) -> PyResult<()> {
        if i >= self.env.num_envs() {
            return Err(PyValueError::new_err(format!(
                "index: {i} is out of range for {} envs",
                self.env.num_envs()
            )));
        }
        Ok(())
    }

    fn obs_array<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        let n = self.env.num_envs();
        let a = Array2::from_shape_vec((n, OBS_DIM), self.env.observations().to_vec())
            .unwrap_or_else(|_| Array2::zeros((n, OBS_DIM)));
        a.into_pyarray(py)
    }
}

fn step_info_dict<'py>(py: Python<'py>, info: &StepInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("time_s", info.time_s)?;
    d.set_item("roll_rad", info.roll_rad)?;
    d.set_item("roll_rate_rad_s", info.roll_rate_rad_s)?;
    d.set_item("passive_roll_rad", info.passive_roll_rad)?;
    d.set_item("passive_roll_rate_rad_s", info.passive_roll_rate_rad_s)?;
    d.set_item("wave_moment_nm", info.wave_moment_nm)?;
    d.set_item(
        "fin_angle_rad",
        PyArray1::from_slice(py, &info.fin_angle_rad),
    )?;
    d.set_item(
        "fin_command_rad",
        PyArray1::from_slice(py, &info.fin_command_rad),
    )?;
    d.set_item("clipped", PyArray1::from_slice(py, &info.clipped))?;
    d.set_item("violation_m", info.violation_m)?;
    d.set_item("obstacle_active", info.obstacle_active)?;
    d.set_item("obstacle_warning", info.obstacle_warning)?;
    d.set_item("obstacle_radius_m", info.obstacle_radius_m)?;
    d.set_item(
        "obstacle_center_m",
        PyArray1::from_slice(py, &info.obstacle_center_m),
    )?;
    d.set_item("obstacle_fin", i64::from(info.obstacle_fin))?;
    d.set_item("obstacle_fin_angle_rad", info.obstacle_fin_angle_rad)?;
    d.set_item("clearance_m", info.clearance_m)?;
    if let Some(e) = &info.episode {
        add_episode(&d, e)?;
    }
    Ok(d)
}

fn add_episode(d: &Bound<'_, PyDict>, e: &EpisodeStats) -> PyResult<()> {
    d.set_item("roll_reduction", e.roll_reduction)?;
    d.set_item("roll_rms_rad", e.roll_rms_rad)?;
    d.set_item("roll_std_rad", e.roll_std_rad)?;
    d.set_item("passive_roll_rms_rad", e.passive_roll_rms_rad)?;
    d.set_item("passive_roll_std_rad", e.passive_roll_std_rad)?;
    d.set_item("max_abs_roll_rad", e.max_abs_roll_rad)?;
    d.set_item("episode_length", e.length as i64)?;
    d.set_item("episode_return", e.episode_return)?;
    d.set_item("violation_steps", e.violation_steps as i64)?;
    d.set_item("max_violation_m", e.max_violation_m)?;
    d.set_item("clipped_steps", e.clipped_steps as i64)?;
    d.set_item("fin_travel_rad", e.fin_travel_rad)?;
    Ok(())
}

/// Builds a Gymnasium vector info (dict of arrays with `_key` masks) from per-env infos;
/// `rows[i]` is None for envs that contribute nothing (their entries are 0, as in
/// Gymnasium). One pass over the envs fills every array.
fn vector_info<'py>(
    py: Python<'py>,
    rows: &[Option<&StepInfo>],
    into: &Bound<'py, PyDict>,
    per_step: bool,
) -> PyResult<()> {
    if !rows.iter().any(Option::is_some) {
        return Ok(());
    }
    if per_step {
        per_step_info(py, rows, into)?;
    }
    episode_info(py, rows, into)
}

/// The per-step signals of [`vector_info`].
fn per_step_info<'py>(
    py: Python<'py>,
    rows: &[Option<&StepInfo>],
    into: &Bound<'py, PyDict>,
) -> PyResult<()> {
    let n = rows.len();
    const F: usize = 11; // scalar float signals
    let mut fl = vec![0.0f64; F * n];
    let mut fin = Array2::<f64>::zeros((n, 2));
    let mut cmd = Array2::<f64>::zeros((n, 2));
    let mut clipped = Array2::<bool>::from_elem((n, 2), false);
    let mut center = Array2::<f64>::zeros((n, 3));
    let mut active = vec![false; n];
    let mut warning = vec![false; n];
    let mut ofin = vec![0i64; n];
    let mut present = vec![false; n];
    for (i, r) in rows.iter().enumerate() {
        let Some(r) = r else { continue };
        present[i] = true;
        let v = [
            r.time_s,
            r.roll_rad,
            r.roll_rate_rad_s,
            r.passive_roll_rad,
            r.passive_roll_rate_rad_s,
            r.wave_moment_nm,
            r.violation_m,
            r.obstacle_radius_m,
            r.obstacle_fin_angle_rad,
            r.clearance_m,
            0.0,
        ];
        for (k, x) in v.iter().enumerate() {
            fl[k * n + i] = *x;
        }
        for p in 0..2 {
            fin[[i, p]] = r.fin_angle_rad[p];
            cmd[[i, p]] = r.fin_command_rad[p];
            clipped[[i, p]] = r.clipped[p];
        }
        for k in 0..3 {
            center[[i, k]] = r.obstacle_center_m[k];
        }
        active[i] = r.obstacle_active;
        warning[i] = r.obstacle_warning;
        ofin[i] = i64::from(r.obstacle_fin);
    }
    let col = |k: usize| PyArray1::from_slice(py, &fl[k * n..(k + 1) * n]);
    macro_rules! put {
        ($k:expr, $v:expr) => {{
            into.set_item($k, $v)?;
            into.set_item(concat!("_", $k), PyArray1::from_slice(py, &present))?;
        }};
    }
    put!("time_s", col(0));
    put!("roll_rad", col(1));
    put!("roll_rate_rad_s", col(2));
    put!("passive_roll_rad", col(3));
    put!("passive_roll_rate_rad_s", col(4));
    put!("wave_moment_nm", col(5));
    put!("fin_angle_rad", fin.into_pyarray(py));
    put!("fin_command_rad", cmd.into_pyarray(py));
    put!("clipped", clipped.into_pyarray(py));
    put!("violation_m", col(6));
    put!("obstacle_active", PyArray1::from_vec(py, active));
    put!("obstacle_warning", PyArray1::from_vec(py, warning));
    put!("obstacle_radius_m", col(7));
    put!("obstacle_center_m", center.into_pyarray(py));
    put!("obstacle_fin", PyArray1::from_vec(py, ofin));
    put!("obstacle_fin_angle_rad", col(8));
    put!("clearance_m", col(9));
    Ok(())
}

/// The episode statistics of [`vector_info`], for the envs whose row carries them.
fn episode_info<'py>(
    py: Python<'py>,
    rows: &[Option<&StepInfo>],
    into: &Bound<'py, PyDict>,
) -> PyResult<()> {
    let ep: Vec<Option<&EpisodeStats>> = rows
        .iter()
        .map(|r| r.and_then(|r| r.episode.as_ref()))
        .collect();
    let ep_mask: Vec<bool> = ep.iter().map(Option::is_some).collect();
    if ep_mask.iter().any(|&m| m) {
        let emask = || PyArray1::from_slice(py, &ep_mask);
        let ef = |get: &dyn Fn(&EpisodeStats) -> f64| -> Bound<'py, PyArray1<f64>> {
            let v: Vec<f64> = ep.iter().map(|e| e.map_or(0.0, get)).collect();
            v.into_pyarray(py)
        };
        let ei = |get: &dyn Fn(&EpisodeStats) -> u64| -> Bound<'py, PyArray1<i64>> {
            let v: Vec<i64> = ep.iter().map(|e| e.map_or(0, |e| get(e) as i64)).collect();
            v.into_pyarray(py)
        };
        macro_rules! put_ep {
            ($k:expr, $v:expr) => {{
                into.set_item($k, $v)?;
                into.set_item(concat!("_", $k), emask())?;
            }};
        }
        put_ep!("roll_reduction", ef(&|e| e.roll_reduction));
        put_ep!("roll_rms_rad", ef(&|e| e.roll_rms_rad));
        put_ep!("roll_std_rad", ef(&|e| e.roll_std_rad));
        put_ep!("passive_roll_rms_rad", ef(&|e| e.passive_roll_rms_rad));
        put_ep!("passive_roll_std_rad", ef(&|e| e.passive_roll_std_rad));
        put_ep!("max_abs_roll_rad", ef(&|e| e.max_abs_roll_rad));
        put_ep!("episode_length", ei(&|e| e.length));
        put_ep!("episode_return", ef(&|e| e.episode_return));
        put_ep!("violation_steps", ei(&|e| e.violation_steps));
        put_ep!("max_violation_m", ef(&|e| e.max_violation_m));
        put_ep!("clipped_steps", ei(&|e| e.clipped_steps));
        put_ep!("fin_travel_rad", ef(&|e| e.fin_travel_rad));
    }
    Ok(())
}

#[pymethods]
impl CoreBatch {
    /// `configs`: one JSON text per env (a complete configuration, or overrides of the
    /// preset named by its `preset` key). `autoreset_mode`: "next_step", "same_step" or
    /// "disabled". `num_threads`: 0 = one per core, 1 = the calling thread.
    #[new]
    #[pyo3(signature = (configs, autoreset_mode="next_step", num_threads=0))]
    fn new(configs: Vec<String>, autoreset_mode: &str, num_threads: usize) -> PyResult<Self> {
        let mode = parse_mode(autoreset_mode)?;
        if configs.is_empty() {
            return Err(PyValueError::new_err("num_envs: must be at least 1"));
        }
        let mut cfgs: Vec<Config> = Vec::with_capacity(configs.len());
        for (i, t) in configs.iter().enumerate() {
            // Identical texts (the usual case) are parsed once.
            if i > 0 && configs[i] == configs[i - 1] {
                let prev = cfgs[i - 1].clone();
                cfgs.push(prev);
                continue;
            }
            let c = Config::from_json_str(t).map_err(|e| {
                if configs.len() == 1 {
                    value_err(e)
                } else {
                    value_err(format!("config of env {i}: {e}"))
                }
            })?;
            cfgs.push(c);
        }
        let env = catch_unwind(AssertUnwindSafe(|| {
            BatchEnv::with_configs(&cfgs, mode, num_threads)
        }))
        .map_err(|p| PyRuntimeError::new_err(format!("internal error: {}", panic_message(p))))?
        .map_err(env_err)?;
        Ok(CoreBatch {
            env,
            poisoned: None,
            renderers: Vec::new(),
        })
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }

    /// Truncation length, steps.
    #[getter]
    fn max_episode_steps(&self) -> u64 {
        self.env.max_episode_steps()
    }

    /// The autoreset mode ("next_step", "same_step" or "disabled").
    #[getter]
    fn autoreset_mode(&self) -> &'static str {
        mode_name(self.env.autoreset_mode())
    }

    /// Worker threads.
    #[getter]
    fn num_threads(&self) -> usize {
        self.env.num_threads()
    }

    /// Sets the worker threads (0 = one per core). Results do not depend on it.
    #[setter]
    fn set_num_threads(&mut self, n: usize) -> PyResult<()> {
        self.env.set_num_threads(n).map_err(env_err)
    }

    /// Names of the observation entries.
    #[staticmethod]
    fn observation_names() -> Vec<&'static str> {
        OBS_NAMES.to_vec()
    }

    /// `(low, high)` bounds of one observation, float32.
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        let (lo, hi) = self.env.observation_bounds();
        (PyArray1::from_slice(py, &lo), PyArray1::from_slice(py, &hi))
    }

    /// The complete configuration of env `index` as JSON text.
    fn config_json(&self, index: usize) -> PyResult<String> {
        self.check_env_index(index)?;
        Ok(self.env.config(index).to_value().to_string())
    }

    /// Resets every env, or those selected by `mask` (bool array of length num_envs).
    /// `seed`: None (continue each env's stream), an int (env i gets seed + i) or a list of
    /// int-or-None. Returns the observations of all envs, shape (num_envs, 11), float32.
    #[pyo3(signature = (seed=None, mask=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<&Bound<'py, PyAny>>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let seeds = parse_seeds(seed)?;
        let mask: Option<Vec<bool>> = mask.map(|m| m.as_array().iter().copied().collect());
        self.run(py, move |env| {
            let s = match &seeds {
                PySeeds::Continue => Seeds::Continue,
                PySeeds::Base(b) => Seeds::Base(*b),
                PySeeds::PerEnv(v) => Seeds::PerEnv(v),
            };
            env.reset(s, mask.as_deref())
        })?;
        self.poisoned = None;
        Ok(self.obs_array(py))
    }

    /// Steps every env. `actions`: float64 array of shape (num_envs, 2). Returns
    /// `(obs float32 (n, 11), rewards float64 (n,), terminated bool (n,), truncated bool (n,))`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let n = self.env.num_envs();
        let view = actions.as_array();
        if view.shape() != [n, ACT_DIM] {
            return Err(PyValueError::new_err(format!(
                "actions: expected shape ({n}, {ACT_DIM}), got {:?}",
                view.shape()
            )));
        }
        let a: Vec<f64> = match view.as_slice() {
            Some(s) => s.to_vec(),
            None => view.iter().copied().collect(),
        };
        self.run(py, move |env| env.step(&a))?;
        let obs = self.obs_array(py);
        // One pass over the envs for the three outputs.
        let mut r = vec![0.0f64; n];
        let mut te = vec![false; n];
        let mut tr = vec![false; n];
        for i in 0..n {
            r[i] = self.env.reward(i);
            te[i] = self.env.terminated(i);
            tr[i] = self.env.truncated(i);
        }
        let (r, te, tr) = (Array1::from(r), Array1::from(te), Array1::from(tr));
        Ok((
            obs,
            r.into_pyarray(py),
            te.into_pyarray(py),
            tr.into_pyarray(py),
        ))
    }

    /// Steps a one-env batch. `action`: float64 array of shape (2,). Returns
    /// `(obs float32 (11,), reward, terminated, truncated, info dict)`.
    #[allow(clippy::type_complexity)]
    fn step_single<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        if self.env.num_envs() != 1 {
            return Err(PyValueError::new_err(
                "step_single: the batch has more than one env",
            ));
        }
        let view = action.as_array();
        if view.shape() != [ACT_DIM] {
            return Err(PyValueError::new_err(format!(
                "action: expected shape ({ACT_DIM},), got {:?}",
                view.shape()
            )));
        }
        let a = [view[0], view[1]];
        self.run(py, move |env| env.step(&a))?;
        let obs = PyArray1::from_slice(py, self.env.observation(0));
        let info = step_info_dict(py, &self.env.info(0))?;
        Ok((
            obs,
            self.env.reward(0),
            self.env.terminated(0),
            self.env.truncated(0),
            info,
        ))
    }

    /// Whether each env was reset by the last call, bool array (num_envs,).
    fn was_reset<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        let v: Array1<bool> = (0..self.env.num_envs())
            .map(|i| self.env.was_reset(i))
            .collect();
        v.into_pyarray(py)
    }

    /// Whether each env has ended and awaits a reset, bool array (num_envs,).
    fn needs_reset<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        let v: Array1<bool> = (0..self.env.num_envs())
            .map(|i| self.env.needs_reset(i))
            .collect();
        v.into_pyarray(py)
    }

    /// The info dict of env `index` for the last call (Python scalars and small arrays).
    fn env_info<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        self.check_env_index(index)?;
        step_info_dict(py, &self.env.info(index))
    }

    /// `SameStep` mode: `(final_obs (11,), final_info dict)` of env `index` if its episode
    /// ended in the last step, else None.
    #[allow(clippy::type_complexity)]
    fn env_final<'py>(
        &self,
        py: Python<'py>,
        index: usize,
    ) -> PyResult<Option<(Bound<'py, PyArray1<f32>>, Bound<'py, PyDict>)>> {
        self.check_env_index(index)?;
        match self.env.final_step(index) {
            Some((o, info)) => Ok(Some((
                PyArray1::from_slice(py, o),
                step_info_dict(py, info)?,
            ))),
            None => Ok(None),
        }
    }

    /// The Gymnasium vector info of the last call: a dict of arrays with `_key` masks, for
    /// the envs selected by `mask` (all if None). In `same_step` mode it also holds
    /// `final_obs` (object array) and `final_info` (nested dict of arrays) for the envs whose
    /// episode ended. `per_step=False` leaves out the per-step signals (only the episode
    /// statistics, and the final observations).
    #[pyo3(signature = (mask=None, per_step=true))]
    fn vector_info<'py>(
        &self,
        py: Python<'py>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
        per_step: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = self.env.num_envs();
        let sel: Vec<bool> = match &mask {
            Some(m) => m.as_array().iter().copied().collect(),
            None => vec![true; n],
        };
        if sel.len() != n {
            return Err(PyValueError::new_err(format!(
                "mask: expected {n} values, got {}",
                sel.len()
            )));
        }
        let d = PyDict::new(py);
        let finals: Vec<Option<(&[f32], &StepInfo)>> = (0..n)
            .map(|i| if sel[i] { self.env.final_step(i) } else { None })
            .collect();
        if finals.iter().any(Option::is_some) {
            let kw = PyDict::new(py);
            kw.set_item("dtype", "object")?;
            let objarr = py
                .import("numpy")?
                .call_method("full", (n, py.None()), Some(&kw))?;
            let fmask: Vec<bool> = finals.iter().map(Option::is_some).collect();
            for (i, f) in finals.iter().enumerate() {
                if let Some((o, _)) = f {
                    objarr.set_item(i, PyArray1::from_slice(py, o))?;
                }
            }
            d.set_item("final_obs", objarr)?;
            d.set_item("_final_obs", PyArray1::from_slice(py, &fmask))?;
            let fi = PyDict::new(py);
            let rows: Vec<Option<&StepInfo>> = finals.iter().map(|f| f.map(|(_, i)| i)).collect();
            vector_info(py, &rows, &fi, per_step)?;
            d.set_item("final_info", fi)?;
            d.set_item("_final_info", PyArray1::from_slice(py, &fmask))?;
        }
        let owned: Vec<Option<StepInfo>> = if per_step {
            (0..n)
                .map(|i| if sel[i] { Some(self.env.info(i)) } else { None })
                .collect()
        } else {
            // Only the envs whose episode just ended carry anything.
            (0..n)
                .map(|i| {
                    let ended = self.env.terminated(i) || self.env.truncated(i);
                    if sel[i] && ended && !self.env.was_reset(i) {
                        Some(self.env.info(i))
                    } else {
                        None
                    }
                })
                .collect()
        };
        let rows: Vec<Option<&StepInfo>> = owned.iter().map(Option::as_ref).collect();
        vector_info(py, &rows, &d, per_step)?;
        Ok(d)
    }

    /// RGB frames of the envs `indices` (all if None): uint8 array (k, height, width, 3);
    /// `width`/`height` in px (None: 600 × 400). Drawn with the GIL released, on the
    /// batch's threads when there are several.
    #[pyo3(signature = (indices=None, width=None, height=None))]
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        indices: Option<Vec<usize>>,
        width: Option<u32>,
        height: Option<u32>,
    ) -> PyResult<Bound<'py, PyArray4<u8>>> {
        let width = width.unwrap_or(finstab_core::render::DEFAULT_WIDTH_PX);
        let height = height.unwrap_or(finstab_core::render::DEFAULT_HEIGHT_PX);
        let idx: Vec<usize> = indices.unwrap_or_else(|| (0..self.env.num_envs()).collect());
        let k = idx.len();
        let cache = &mut self.renderers;
        let data = {
            let env = &self.env;
            if let Some(p) = &self.poisoned {
                return Err(PyRuntimeError::new_err(format!(
                    "this batch is unusable after an internal error ({p}); create a new one"
                )));
            }
            py.detach(|| {
                catch_unwind(AssertUnwindSafe(|| {
                    env.render_with(&idx, width, height, cache)
                }))
            })
            .map_err(|p| {
                cache.clear();
                PyRuntimeError::new_err(format!(
                    "internal error in the finstab renderer: {}",
                    panic_message(p)
                ))
            })?
            .map_err(env_err)?
        };
        let a = Array4::from_shape_vec((k, height as usize, width as usize, 3), data)
            .map_err(|e| PyRuntimeError::new_err(format!("render: {e}")))?;
        Ok(a.into_pyarray(py))
    }

    /// The parameters drawn for env `index`'s current episode, as a dict.
    fn episode_params<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        self.check_env_index(index)?;
        let p = self.env.episode_params(index);
        let d = PyDict::new(py);
        d.set_item("speed_kn", p.speed_kn)?;
        d.set_item("speed_m_s", p.speed_m_s)?;
        d.set_item(
            "sea_state",
            if p.sea_state == 0 {
                None
            } else {
                Some(p.sea_state)
            },
        )?;
        d.set_item("hs_m", p.hs_m)?;
        d.set_item("t0_s", p.t0_s)?;
        d.set_item("heading_deg", p.heading_deg)?;
        d.set_item("slope_factor", p.slope_factor)?;
        d.set_item("jonswap_gamma", p.jonswap_gamma)?;
        d.set_item("initial_roll_rad", p.initial_roll_rad)?;
        d.set_item("initial_roll_rate_rad_s", p.initial_roll_rate_rad_s)?;
        d.set_item(
            "uncertainty_amplitude_rad_s2",
            p.uncertainty_amplitude_rad_s2,
        )?;
        d.set_item("hull_factors", PyArray1::from_slice(py, &p.hull_factors))?;
        Ok(d)
    }

    /// The current or next encounter of env `index` as a dict, or None.
    fn encounter<'py>(
        &self,
        py: Python<'py>,
        index: usize,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.check_env_index(index)?;
        let Some(e) = self.env.encounter(index) else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        d.set_item("fin", e.fin)?;
        d.set_item("warn_s", e.warn_s)?;
        d.set_item("start_s", e.start_s)?;
        d.set_item("end_s", e.end_s)?;
        d.set_item("radius_m", e.radius_m)?;
        d.set_item("center_m", PyArray1::from_slice(py, &e.center_m))?;
        d.set_item("own_interval_rad", (e.own_interval.0, e.own_interval.1))?;
        d.set_item("pair_interval_rad", (e.pair_interval.0, e.pair_interval.1))?;
        Ok(Some(d))
    }

    /// Test hook: panics inside the core's guard (to check that a panic becomes a Python
    /// exception and poisons the batch).
    fn _panic_for_tests(&mut self, py: Python<'_>) -> PyResult<()> {
        self.run(py, |_| -> Result<(), EnvError> {
            panic!("deliberate test panic")
        })
    }
}

/// The compiled core of finstab.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", finstab_core::VERSION)?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("ACT_DIM", ACT_DIM)?;
    {
        use finstab_core::render as r;
        m.add("RENDER_WIDTH_PX", r::DEFAULT_WIDTH_PX)?;
        m.add("RENDER_HEIGHT_PX", r::DEFAULT_HEIGHT_PX)?;
        m.add("RENDER_MIN_WIDTH_PX", r::MIN_WIDTH_PX)?;
        m.add("RENDER_MIN_HEIGHT_PX", r::MIN_HEIGHT_PX)?;
        m.add("RENDER_MAX_SIZE_PX", r::MAX_SIZE_PX)?;
    }
    m.add_function(wrap_pyfunction!(presets, m)?)?;
    m.add_function(wrap_pyfunction!(default_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(load_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(config_json_to_toml, m)?)?;
    m.add_function(wrap_pyfunction!(safe_interval, m)?)?;
    m.add_function(wrap_pyfunction!(paper_closed_form, m)?)?;
    m.add_function(wrap_pyfunction!(place_sphere, m)?)?;
    m.add_class::<CoreBatch>()?;
    m.add_class::<policy::CorePolicy>()?;
    Ok(())
}
