//! The reference controllers and the Rust closed-loop runner, for Python.

use std::panic::{catch_unwind, AssertUnwindSafe};

use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use serde_json::Value;

use finstab_baselines::pid::{Pid, PidGains};
use finstab_baselines::rbf::{RbfSmc, RbfSmcGains};
use finstab_baselines::runner::{self, Trajectory};
use finstab_baselines::{Mode, Passive, Policy};
use finstab_core::{Config, ACT_DIM, OBS_DIM};

use crate::{env_err, panic_message, value_err};

enum Kind {
    Rbf(RbfSmc),
    Pid(Pid),
    Passive(Passive),
}

impl Kind {
    fn policy(&mut self) -> &mut dyn Policy {
        match self {
            Kind::Rbf(p) => p,
            Kind::Pid(p) => p,
            Kind::Passive(p) => p,
        }
    }
}

fn gain(v: &Value, key: &str, default: f64) -> PyResult<f64> {
    match v.get(key) {
        None => Ok(default),
        Some(Value::Null) => Ok(f64::INFINITY),
        Some(x) => x.as_f64().ok_or_else(|| {
            PyValueError::new_err(format!("gains.{key}: expected a number, got {x}"))
        }),
    }
}

fn check_keys(v: &Value, allowed: &[&str]) -> PyResult<()> {
    if let Some(m) = v.as_object() {
        for k in m.keys() {
            if !allowed.contains(&k.as_str()) {
                return Err(PyValueError::new_err(format!(
                    "gains: unknown key {k:?} (expected {})",
                    allowed.join(", ")
                )));
            }
        }
        Ok(())
    } else {
        Err(PyValueError::new_err(
            "gains: expected a dict, 'paper' or 'tuned'",
        ))
    }
}

fn rbf_gains(spec: Option<&str>, preset: &str) -> PyResult<RbfSmcGains> {
    match spec {
        None => Ok(RbfSmcGains::for_preset(preset)),
        Some("paper") => Ok(RbfSmcGains::PAPER),
        Some("tuned") => Ok(RbfSmcGains::TUNED),
        Some(text) => {
            let v: Value = serde_json::from_str(text).map_err(|_| {
                PyValueError::new_err(format!(
                    "gains: unknown gain set {text:?} (expected 'paper', 'tuned' or a dict)"
                ))
            })?;
            check_keys(&v, &["c", "eta", "delta", "gamma", "width"])?;
            let base = RbfSmcGains::for_preset(preset);
            let g = RbfSmcGains {
                c: gain(&v, "c", base.c)?,
                eta: gain(&v, "eta", base.eta)?,
                delta: gain(&v, "delta", base.delta)?,
                gamma: gain(&v, "gamma", base.gamma)?,
                width: gain(&v, "width", base.width)?,
            };
            for (k, x, ok) in [
                ("c", g.c, g.c.is_finite() && g.c > 0.0),
                ("eta", g.eta, g.eta.is_finite() && g.eta >= 0.0),
                ("delta", g.delta, g.delta.is_finite() && g.delta > 0.0),
                ("gamma", g.gamma, g.gamma > 0.0),
                ("width", g.width, g.width.is_finite() && g.width > 0.0),
            ] {
                if !ok {
                    return Err(PyValueError::new_err(format!(
                        "gains.{k}: {x} is out of range"
                    )));
                }
            }
            Ok(g)
        }
    }
}

fn pid_gains(spec: Option<&str>, preset: &str) -> PyResult<PidGains> {
    match spec {
        None | Some("tuned") => Ok(PidGains::for_preset(preset)),
        Some("paper") => Ok(PidGains::PAPER),
        Some("realistic") => Ok(PidGains::REALISTIC),
        Some(text) => {
            let v: Value = serde_json::from_str(text)
                .map_err(|_| PyValueError::new_err(format!("gains: unknown gain set {text:?}")))?;
            check_keys(&v, &["kp", "ki", "kd", "i_limit"])?;
            let base = PidGains::for_preset(preset);
            let g = PidGains {
                kp: gain(&v, "kp", base.kp)?,
                ki: gain(&v, "ki", base.ki)?,
                kd: gain(&v, "kd", base.kd)?,
                i_limit: gain(&v, "i_limit", base.i_limit)?,
            };
            for (k, x) in [
                ("kp", g.kp),
                ("ki", g.ki),
                ("kd", g.kd),
                ("i_limit", g.i_limit),
            ] {
                if !x.is_finite() {
                    return Err(PyValueError::new_err(format!(
                        "gains.{k}: {x} is not finite"
                    )));
                }
            }
            Ok(g)
        }
    }
}

/// A reference controller over a batch of envs (finstab-baselines).
#[pyclass(module = "finstab._core")]
pub struct CorePolicy {
    kind: Kind,
    configs: Vec<Config>,
    name: &'static str,
}

#[pymethods]
impl CorePolicy {
    /// `kind`: "rbf", "pid" or "passive"; `configs`: one JSON config per env (the nominal
    /// model and limits the controller knows); `mode` (rbf): "rbf", "avoid" or
    /// "cooperative"; `gains`: None (the preset's), "paper", "tuned", or a JSON dict.
    #[new]
    #[pyo3(signature = (kind, configs, mode="cooperative", gains=None))]
    fn new(kind: &str, configs: Vec<String>, mode: &str, gains: Option<&str>) -> PyResult<Self> {
        if configs.is_empty() {
            return Err(PyValueError::new_err("num_envs: must be at least 1"));
        }
        let cfgs = configs
            .iter()
            .map(|t| Config::from_json_str(t).map_err(value_err))
            .collect::<PyResult<Vec<_>>>()?;
        let preset = cfgs[0].preset.clone();
        let (k, name) = match kind {
            "rbf" => {
                let m = Mode::parse(mode).ok_or_else(|| {
                    PyValueError::new_err(format!(
                        "mode: {mode:?} is not one of 'rbf', 'avoid', 'cooperative'"
                    ))
                })?;
                (
                    Kind::Rbf(RbfSmc::new(&cfgs, m, rbf_gains(gains, &preset)?)),
                    "rbf",
                )
            }
            "pid" => (
                Kind::Pid(Pid::new(&cfgs, pid_gains(gains, &preset)?)),
                "pid",
            ),
            "passive" => (Kind::Passive(Passive::new(cfgs.len())), "passive"),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "kind: {kind:?} is not one of 'rbf', 'pid', 'passive'"
                )))
            }
        };
        Ok(CorePolicy {
            kind: k,
            configs: cfgs,
            name,
        })
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> usize {
        self.configs.len()
    }

    /// "rbf", "pid" or "passive".
    #[getter]
    fn kind(&self) -> &'static str {
        self.name
    }

    /// The gains as a dict (empty for passive); the RBF's also carries its mode.
    fn gains<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        match &self.kind {
            Kind::Rbf(p) => {
                let g = p.gains();
                d.set_item("c", g.c)?;
                d.set_item("eta", g.eta)?;
                d.set_item("delta", g.delta)?;
                d.set_item("gamma", g.gamma)?;
                d.set_item("width", g.width)?;
                d.set_item("mode", p.mode().name())?;
            }
            Kind::Pid(p) => {
                let g = p.gains();
                d.set_item("kp", g.kp)?;
                d.set_item("ki", g.ki)?;
                d.set_item("kd", g.kd)?;
                d.set_item("i_limit", g.i_limit)?;
            }
            Kind::Passive(_) => {}
        }
        Ok(d)
    }

    /// Forgets the controller state of every env, or of those in `mask`.
    #[pyo3(signature = (mask=None))]
    fn reset(&mut self, mask: Option<PyReadonlyArray1<'_, bool>>) -> PyResult<()> {
        let n = self.configs.len();
        let m: Vec<bool> = match mask {
            Some(m) => m.as_array().iter().copied().collect(),
            None => vec![true; n],
        };
        if m.len() != n {
            return Err(PyValueError::new_err(format!(
                "mask: expected {n} values, got {}",
                m.len()
            )));
        }
        let p = self.kind.policy();
        for (i, r) in m.iter().enumerate() {
            if *r {
                p.reset_env(i);
            }
        }
        Ok(())
    }

    /// Actions (float32, shape (n, 2)) for observations of shape (n, 11); envs with
    /// `episode_start` True are reset first.
    #[pyo3(signature = (obs, episode_start=None))]
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        episode_start: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.configs.len();
        let v = obs.as_array();
        if v.shape() != [n, OBS_DIM] {
            return Err(PyValueError::new_err(format!(
                "observation: expected shape ({n}, {OBS_DIM}), got {:?}",
                v.shape()
            )));
        }
        let o: Vec<f32> = v.iter().copied().collect();
        if let Some(k) = o.iter().position(|x| !x.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "observation[{}, {}] is not finite",
                k / OBS_DIM,
                k % OBS_DIM
            )));
        }
        let starts: Option<Vec<bool>> =
            episode_start.map(|e| e.as_array().iter().copied().collect());
        if let Some(s) = &starts {
            if s.len() != n {
                return Err(PyValueError::new_err(format!(
                    "episode_start: expected {n} values, got {}",
                    s.len()
                )));
            }
        }
        let mut a = vec![0.0f64; n * ACT_DIM];
        let p = self.kind.policy();
        catch_unwind(AssertUnwindSafe(|| {
            if let Some(s) = &starts {
                for (i, r) in s.iter().enumerate() {
                    if *r {
                        p.reset_env(i);
                    }
                }
            }
            p.act(&o, &mut a);
        }))
        .map_err(|e| PyRuntimeError::new_err(format!("internal error: {}", panic_message(e))))?;
        let out: Vec<f32> = a.iter().map(|x| *x as f32).collect();
        let arr = Array2::from_shape_vec((n, ACT_DIM), out).map_err(value_err)?;
        Ok(arr.into_pyarray(py))
    }

    /// Controller state: RBF `weights` (n, 5), `s`, `f_hat`, `u` (n,); PID `integral` (n,).
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let n = self.configs.len();
        match &self.kind {
            Kind::Rbf(p) => {
                let mut w = Array2::<f64>::zeros((n, 5));
                let mut s = Array1::<f64>::zeros(n);
                let mut f = Array1::<f64>::zeros(n);
                let mut u = Array1::<f64>::zeros(n);
                for i in 0..n {
                    let st = p.state(i);
                    for j in 0..5 {
                        w[[i, j]] = st.weights[j];
                    }
                    s[i] = st.s;
                    f[i] = st.f_hat;
                    u[i] = st.u;
                }
                d.set_item("weights", w.into_pyarray(py))?;
                d.set_item("s", s.into_pyarray(py))?;
                d.set_item("f_hat", f.into_pyarray(py))?;
                d.set_item("u", u.into_pyarray(py))?;
            }
            Kind::Pid(_) | Kind::Passive(_) => {}
        }
        Ok(d)
    }

    /// Runs `episodes` episodes per env in Rust (env i seeded `seed + i`) on the policy's
    /// configs and returns per-episode arrays.
    #[pyo3(signature = (episodes=1, seed=0, num_threads=0))]
    fn evaluate<'py>(
        &mut self,
        py: Python<'py>,
        episodes: usize,
        seed: u64,
        num_threads: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        if episodes == 0 {
            return Err(PyValueError::new_err("episodes: must be at least 1"));
        }
        let cfgs = self.configs.clone();
        let p = self.kind.policy();
        let res = py
            .detach(|| {
                catch_unwind(AssertUnwindSafe(|| {
                    runner::evaluate(&cfgs, p, episodes, seed, num_threads)
                }))
            })
            .map_err(|e| PyRuntimeError::new_err(format!("internal error: {}", panic_message(e))))?
            .map_err(env_err)?;
        let d = PyDict::new(py);
        macro_rules! col {
            ($name:expr, $t:ty, $f:expr) => {{
                let v: Vec<$t> = res.iter().map($f).collect();
                d.set_item($name, PyArray1::from_vec(py, v))?;
            }};
        }
        col!("env", i64, |e| e.env as i64);
        col!("episode", i64, |e| e.episode as i64);
        col!("terminated", bool, |e| e.terminated);
        col!("roll_reduction", f64, |e| e.stats.roll_reduction);
        col!("roll_rms_rad", f64, |e| e.stats.roll_rms_rad);
        col!("roll_std_rad", f64, |e| e.stats.roll_std_rad);
        col!("passive_roll_rms_rad", f64, |e| e
            .stats
            .passive_roll_rms_rad);
        col!("max_abs_roll_rad", f64, |e| e.stats.max_abs_roll_rad);
        col!("episode_length", i64, |e| e.stats.length as i64);
        col!("episode_return", f64, |e| e.stats.episode_return);
        col!("violation_steps", i64, |e| e.stats.violation_steps as i64);
        col!("max_violation_m", f64, |e| e.stats.max_violation_m);
        col!("clipped_steps", i64, |e| e.stats.clipped_steps as i64);
        col!("fin_travel_rad", f64, |e| e.stats.fin_travel_rad);
        col!("speed_kn", f64, |e| e.params.speed_kn);
        col!("sea_state", i64, |e| e.params.sea_state);
        col!("hs_m", f64, |e| e.params.hs_m);
        col!("t0_s", f64, |e| e.params.t0_s);
        col!("heading_deg", f64, |e| e.params.heading_deg);
        Ok(d)
    }

    /// Runs every env for `steps` steps (one episode, env i seeded `seed + i`) in Rust and
    /// returns the per-step signals as arrays of shape (n, steps[, k]); for the RBF also
    /// `s` and `weights_norm`.
    #[pyo3(signature = (steps, seed=0, num_threads=0))]
    fn rollout<'py>(
        &mut self,
        py: Python<'py>,
        steps: usize,
        seed: u64,
        num_threads: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        let cfgs = self.configs.clone();
        let n = cfgs.len();
        let mut s_trace = vec![0.0; n * steps];
        let mut w_trace = vec![0.0; n * steps];
        let kind = &mut self.kind;
        let traj: Trajectory = py
            .detach(|| {
                catch_unwind(AssertUnwindSafe(|| match kind {
                    Kind::Rbf(p) => {
                        runner::rollout(&cfgs, p, steps, seed, num_threads, |k, pol| {
                            for i in 0..n {
                                let st = pol.state(i);
                                s_trace[i * steps + k] = st.s;
                                w_trace[i * steps + k] =
                                    st.weights.iter().map(|w| w * w).sum::<f64>().sqrt();
                            }
                        })
                    }
                    Kind::Pid(p) => runner::rollout(&cfgs, p, steps, seed, num_threads, |_, _| {}),
                    Kind::Passive(p) => {
                        runner::rollout(&cfgs, p, steps, seed, num_threads, |_, _| {})
                    }
                }))
            })
            .map_err(|e| PyRuntimeError::new_err(format!("internal error: {}", panic_message(e))))?
            .map_err(env_err)?;
        let d = PyDict::new(py);
        let shape = (n, steps);
        let a2 = |v: Vec<f64>| Array2::from_shape_vec(shape, v).map(|a| a.into_pyarray(py));
        d.set_item("time_s", a2(traj.time_s).map_err(value_err)?)?;
        d.set_item("roll_rad", a2(traj.roll_rad).map_err(value_err)?)?;
        d.set_item(
            "passive_roll_rad",
            a2(traj.passive_roll_rad).map_err(value_err)?,
        )?;
        d.set_item(
            "wave_moment_nm",
            a2(traj.wave_moment_nm).map_err(value_err)?,
        )?;
        d.set_item("violation_m", a2(traj.violation_m).map_err(value_err)?)?;
        let flat2 = |v: &[[f64; 2]]| v.iter().flat_map(|x| *x).collect::<Vec<f64>>();
        let flat4 = |v: &[[f64; 4]]| v.iter().flat_map(|x| *x).collect::<Vec<f64>>();
        d.set_item(
            "fin_angle_rad",
            numpy::ndarray::Array3::from_shape_vec((n, steps, 2), flat2(&traj.fin_angle_rad))
                .map_err(value_err)?
                .into_pyarray(py),
        )?;
        d.set_item(
            "fin_command_rad",
            numpy::ndarray::Array3::from_shape_vec((n, steps, 2), flat2(&traj.fin_command_rad))
                .map_err(value_err)?
                .into_pyarray(py),
        )?;
        d.set_item(
            "allowed_rad",
            numpy::ndarray::Array3::from_shape_vec((n, steps, 4), flat4(&traj.allowed_rad))
                .map_err(value_err)?
                .into_pyarray(py),
        )?;
        let b2 = |v: Vec<bool>| Array2::from_shape_vec(shape, v).map(|a| a.into_pyarray(py));
        d.set_item(
            "obstacle_active",
            b2(traj.obstacle_active).map_err(value_err)?,
        )?;
        d.set_item(
            "obstacle_warning",
            b2(traj.obstacle_warning).map_err(value_err)?,
        )?;
        d.set_item("valid", b2(traj.valid).map_err(value_err)?)?;
        if matches!(self.kind, Kind::Rbf(_)) {
            d.set_item("s", a2(s_trace).map_err(value_err)?)?;
            d.set_item("weights_norm", a2(w_trace).map_err(value_err)?)?;
        }
        Ok(d)
    }
}
