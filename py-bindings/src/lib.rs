//! Python bindings of finstab (`finstab._core`): a thin layer over `finstab-core`.
//!
//! Errors of the core map to `ValueError` (bad values, lengths, config) and `TypeError`
//! (wrong types, raised by pyo3's conversions); a Rust panic becomes a Python exception.
#![warn(missing_docs)]

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use finstab_core::{AutoresetMode, BatchEnv, Config, EnvError, Seeds, ACT_DIM, OBS_DIM};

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

/// A batch of finstab environments stepped in Rust.
#[pyclass(module = "finstab._core")]
struct CoreBatch {
    env: BatchEnv,
}

#[pymethods]
impl CoreBatch {
    /// `configs`: one JSON text per env (complete or overrides of a preset).
    #[new]
    #[pyo3(signature = (configs, autoreset_mode="next_step", num_threads=0))]
    fn new(configs: Vec<String>, autoreset_mode: &str, num_threads: usize) -> PyResult<Self> {
        let mode = parse_mode(autoreset_mode)?;
        let cfgs = configs
            .iter()
            .enumerate()
            .map(|(i, t)| {
                Config::from_json_str(t).map_err(|e| value_err(format!("configs[{i}]: {e}")))
            })
            .collect::<PyResult<Vec<_>>>()?;
        let env = BatchEnv::with_configs(&cfgs, mode, num_threads).map_err(env_err)?;
        Ok(CoreBatch { env })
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

    /// Resets every env (env i gets `seed + i` if `seed` is an int). Returns the observations.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let seeds = seed.map_or(Seeds::Continue, Seeds::Base);
        self.env.reset(seeds, None).map_err(env_err)?;
        self.observations(py)
    }

    /// Steps every env with `actions` (shape `(num_envs, 2)`, float64). Returns
    /// `(obs, rewards, terminated, truncated)`.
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
        let shape = actions.shape();
        if shape != [n, ACT_DIM] {
            return Err(PyValueError::new_err(format!(
                "actions: expected shape ({n}, {ACT_DIM}), got {shape:?}"
            )));
        }
        let a: Vec<f64> = actions.as_array().iter().copied().collect();
        let env = &mut self.env;
        py.detach(|| env.step(&a)).map_err(env_err)?;
        let obs = self.observations(py)?;
        let r: Vec<f64> = (0..n).map(|i| self.env.reward(i)).collect();
        let te: Vec<bool> = (0..n).map(|i| self.env.terminated(i)).collect();
        let tr: Vec<bool> = (0..n).map(|i| self.env.truncated(i)).collect();
        Ok((
            obs,
            PyArray1::from_vec(py, r),
            PyArray1::from_vec(py, te),
            PyArray1::from_vec(py, tr),
        ))
    }

    /// Current observations, shape `(num_envs, 11)`, float32.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let flat = PyArray1::from_slice(py, self.env.observations());
        flat.reshape([self.env.num_envs(), OBS_DIM])
    }

    /// Episode statistics of env `i` if its episode ended in the last step, else None.
    fn episode_stats<'py>(
        &self,
        py: Python<'py>,
        i: usize,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        if i >= self.env.num_envs() {
            return Err(PyValueError::new_err(format!(
                "i: {i} is out of range for {} envs",
                self.env.num_envs()
            )));
        }
        let info = match self.env.final_step(i) {
            Some((_, info)) => info,
            None => self.env.info(i),
        };
        let Some(e) = info.episode else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        d.set_item("roll_reduction", e.roll_reduction)?;
        d.set_item("roll_rms_rad", e.roll_rms_rad)?;
        d.set_item("passive_roll_rms_rad", e.passive_roll_rms_rad)?;
        d.set_item("max_abs_roll_rad", e.max_abs_roll_rad)?;
        d.set_item("length", e.length)?;
        d.set_item("episode_return", e.episode_return)?;
        d.set_item("violation_steps", e.violation_steps)?;
        d.set_item("max_violation_m", e.max_violation_m)?;
        Ok(Some(d))
    }
}

/// The compiled core of finstab.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", finstab_core::VERSION)?;
    m.add_function(wrap_pyfunction!(presets, m)?)?;
    m.add_function(wrap_pyfunction!(default_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(load_config_json, m)?)?;
    m.add_class::<CoreBatch>()?;
    Ok(())
}
