//! `CorePolicy`: the reference controllers of `finstab-baselines` and their Rust closed
//! loops, for Python; also the clairvoyant bound (kind `bound`), which is solved per seeded
//! episode (`prepare`) before it plays.

use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict};

use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::runner::{self, Exploration, Recording, Trajectory};
use finstab_baselines::{Cancel, GainRequest, Mode};
use finstab_core::error::try_vec;
use finstab_core::{Config, ACT_DIM, MAX_THREADS, OBS_DIM};

/// An optional integer argument in `[lo, hi]` (`default` when None).
fn opt_int(
    v: Option<&Bound<'_, PyAny>>,
    what: &str,
    lo: i128,
    hi: i128,
    default: i128,
) -> PyResult<i128> {
    match v {
        Some(v) if !v.is_none() => int_arg(v, what, lo, hi),
        _ => Ok(default),
    }
}

use crate::args::int_arg;
use crate::config::parse_configs;
use crate::guard::{bound_err, env_err, gains_err, Exclusive, Guard, Stop};
use crate::info::{info_schema, params_schema, stats_schema, Columns};

/// A controller kind's name ([`Kind::name`]), or an error naming `kind` and every kind.
fn kind_arg(kind: &str) -> PyResult<Kind> {
    Kind::parse(kind).ok_or_else(|| {
        let names: Vec<String> = Kind::ALL
            .iter()
            .map(|k| format!("'{}'", k.name()))
            .collect();
        PyValueError::new_err(format!("kind: {kind:?} is not one of {}", names.join(", ")))
    })
}

/// A controller kind's gains as declared (`finstab_baselines::Kind::gain_settings_json`), as
/// JSON text: a list of `{path, description, unit, valid, kind, nullable, default, ...}` in the
/// keys' order; empty for `passive`.
#[pyfunction]
pub(crate) fn gain_settings_json(kind: &str) -> PyResult<String> {
    Ok(kind_arg(kind)?.gain_settings_json().to_string())
}

/// The gains argument: None, a set's name, or a dict of overrides (None or ±inf = inf).
fn gain_request(gains: Option<&Bound<'_, PyAny>>) -> PyResult<GainRequest> {
    let Some(g) = gains.filter(|g| !g.is_none()) else {
        return Ok(GainRequest::Preset);
    };
    if let Ok(name) = g.extract::<String>() {
        return Ok(GainRequest::Named(name));
    }
    let Ok(d) = g.cast::<PyDict>() else {
        return Err(PyTypeError::new_err(format!(
            "gains: expected None, a gain set's name or a dict, got {}",
            g.get_type().name()?
        )));
    };
    let mut over = Vec::with_capacity(d.len());
    for (k, v) in d.iter() {
        let key: String = k
            .extract()
            .map_err(|_| PyTypeError::new_err("gains: keys must be strings"))?;
        let type_name = v.get_type().name()?.to_string();
        let value = if v.is_none() {
            f64::INFINITY
        } else if v.is_instance_of::<PyBool>() || type_name == "bool_" {
            return Err(PyTypeError::new_err(format!(
                "gains.{key}: expected a number or None, got {type_name}"
            )));
        } else {
            let x: f64 = v.extract().map_err(|_| {
                PyTypeError::new_err(format!(
                    "gains.{key}: expected a number or None, got {type_name}"
                ))
            })?;
            if x.is_infinite() {
                f64::INFINITY
            } else {
                x
            }
        };
        over.push((key, value));
    }
    Ok(GainRequest::Overrides(over))
}

/// A reference controller over a batch of envs (finstab-baselines).
///
/// Its controller is [`Exclusive`]: a call from a second thread while one runs raises the
/// `RuntimeError` that names the policy (`owner`) and the concurrent use. The long calls
/// (`evaluate`, `rollout`, `prepare`, the MPC's `predict`) stop on Ctrl-C (see
/// [`Guard::call_interruptible`]); an interrupted call leaves the policy usable with every
/// env's controller state reset (as by `reset()`) and what `prepare` had prepared before.
#[pyclass(module = "finstab._core", frozen)]
pub struct CorePolicy {
    configs: Vec<Config>,
    kind: Kind,
    state: Exclusive<PolicyState>,
}

/// What a [`CorePolicy`] changes.
struct PolicyState {
    policy: AnyPolicy,
    guard: Guard,
}

impl PolicyState {
    /// The outcome of an interruptible call: an interrupted one first forgets every env's
    /// controller state (which it may have left half-advanced).
    fn settle<T>(&mut self, r: Result<T, Stop>) -> PyResult<T> {
        if let Err(Stop::Interrupted(_)) = &r {
            let p = self.policy.policy();
            for i in 0..p.num_envs() {
                p.reset_env(i);
            }
        }
        r.map_err(PyErr::from)
    }
}

impl CorePolicy {
    /// The controller, or the error of a concurrent call from another thread.
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, PolicyState>> {
        self.state.lock()
    }
}

#[pymethods]
impl CorePolicy {
    /// `kind`: "rbf", "pid", "passive", "bound", "mpc" or "mpc-observer"; `configs`: one JSON config per env (the
    /// nominal model and limits the controller knows; the bound: the episodes it solves);
    /// `mode` (rbf): "rbf", "avoid" or "cooperative"; `gains`: None (the preset's), a set's
    /// name, or a dict of overrides (the bound: its solver options). `owner`: the Python
    /// class's name, which errors name (default `CorePolicy`).
    #[new]
    #[pyo3(signature = (kind, configs, mode="cooperative", gains=None, index=None, *, owner="CorePolicy"))]
    fn new(
        kind: &str,
        configs: Vec<String>,
        mode: &str,
        gains: Option<&Bound<'_, PyAny>>,
        index: Option<numpy::PyReadonlyArray1<'_, u32>>,
        owner: &str,
    ) -> PyResult<Self> {
        let k = kind_arg(kind)?;
        let m = Mode::parse(mode).ok_or_else(|| {
            let names: Vec<String> = Mode::ALL
                .iter()
                .map(|m| format!("'{}'", m.name()))
                .collect();
            PyValueError::new_err(format!("mode: {mode:?} is not one of {}", names.join(", ")))
        })?;
        let request = gain_request(gains)?;
        let distinct = parse_configs(&configs)?;
        let cfgs: Vec<Config> = match index {
            None => distinct,
            Some(ix) => {
                let ix = ix.as_array();
                if ix.len() > finstab_core::MAX_ENVS {
                    return Err(PyValueError::new_err(format!(
                        "num_envs: {} envs is more than the limit of {}",
                        ix.len(),
                        finstab_core::MAX_ENVS
                    )));
                }
                let mut out = Vec::with_capacity(ix.len());
                for &k in ix.iter() {
                    let c = distinct.get(k as usize).ok_or_else(|| {
                        PyValueError::new_err(format!(
                            "index: {k} is out of range for {} configs",
                            distinct.len()
                        ))
                    })?;
                    out.push(c.clone());
                }
                out
            }
        };
        let policy = AnyPolicy::new(k, &cfgs, m, &request).map_err(gains_err)?;
        Ok(CorePolicy {
            configs: cfgs,
            kind: k,
            state: Exclusive::new(
                owner,
                "policy",
                PolicyState {
                    policy,
                    guard: Guard::default(),
                },
            ),
        })
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> usize {
        self.configs.len()
    }

    /// "rbf", "pid", "passive", "bound", "mpc" or "mpc-observer".
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind.name()
    }

    /// The gains as a dict (empty for passive); the RBF's also carries its mode.
    fn gains<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let st = self.lock()?;
        let d = PyDict::new(py);
        for (k, v) in st.policy.gains() {
            d.set_item(k, v)?;
        }
        if let AnyPolicy::Rbf(p) = &st.policy {
            d.set_item("mode", p.mode().name())?;
        }
        Ok(d)
    }

    /// Forgets the controller state of every env, or of those in `mask`.
    #[pyo3(signature = (mask=None))]
    fn reset(&self, mask: Option<PyReadonlyArray1<'_, bool>>) -> PyResult<()> {
        let mut st = self.lock()?;
        st.guard.check()?;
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
        let p = st.policy.policy();
        for (i, r) in m.iter().enumerate() {
            if *r {
                p.reset_env(i);
            }
        }
        Ok(())
    }

    /// Actions (float32, shape (n, 2)) for observations of shape (n, 11); envs with
    /// `episode_start` True are reset first. The MPC's (which plans every env) stops on
    /// Ctrl-C.
    #[pyo3(signature = (obs, episode_start=None))]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        episode_start: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.configs.len();
        let v = obs.as_array();
        // With sensors the observation is longer; its first OBS_DIM entries are the plain
        // observation the controllers read.
        let d = finstab_core::observation_dim(&self.configs[0]);
        if v.shape() != [n, d] {
            return Err(PyValueError::new_err(format!(
                "observation: expected shape ({n}, {d}), got {:?}",
                v.shape()
            )));
        }
        let mut o: Vec<f32> = Vec::with_capacity(n * OBS_DIM);
        for row in v.rows() {
            o.extend(row.iter().take(OBS_DIM).copied());
        }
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
        let mut st = self.lock()?;
        let st = &mut *st;
        let p = &mut st.policy;
        let mut work = move |cancel: &Cancel| {
            if let Some(s) = &starts {
                let pol = p.policy();
                for (i, r) in s.iter().enumerate() {
                    if *r {
                        pol.reset_env(i);
                    }
                }
            }
            if let AnyPolicy::Bound(b) = p {
                b.check(&o).map_err(bound_err)?;
            }
            if let AnyPolicy::Mpc(m) = p {
                if !m.is_prepared() {
                    return Err(PyValueError::new_err(
                        "seed: the mpc previews the waves of seeded episodes: prepare it \
                             with the seed of the envs' reset (env i seeded seed + i) first",
                    ));
                }
            }
            if let AnyPolicy::Observer(m) = p {
                if m.seed().is_none() {
                    return Err(PyValueError::new_err(
                        "seed: mpc-observer reads the sea statistics of seeded episodes: \
                             prepare it with the seed of the envs' reset (env i seeded seed + \
                             i) first",
                    ));
                }
            }
            let mut a = vec![0.0f64; n * ACT_DIM];
            p.policy().act_cancellable(&o, &mut a, cancel);
            Ok(a)
        };
        let a = if matches!(self.kind, Kind::Mpc | Kind::Observer) {
            let r = st
                .guard
                .call_interruptible(py, "controller", |e: PyErr| e, work);
            st.settle(r)?
        } else {
            st.guard.call(
                py,
                "controller",
                |e: PyErr| e,
                move || work(&Cancel::never()),
            )?
        };
        let out: Vec<f32> = a.iter().map(|x| *x as f32).collect();
        let arr = Array2::from_shape_vec((n, ACT_DIM), out)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// Controller state: RBF `weights` (n, 5), `s`, `f_hat`, `u` (n,); PID and passive none.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let st = self.lock()?;
        let d = PyDict::new(py);
        let n = self.configs.len();
        if let AnyPolicy::Rbf(p) = &st.policy {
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
        Ok(d)
    }

    /// The bound and the mpc: records (the bound: and solves) the first episode of every env
    /// (env i seeded `seed + i`), so that `predict` plays it; other kinds: TypeError.
    fn prepare(&self, py: Python<'_>, seed: &Bound<'_, PyAny>) -> PyResult<()> {
        let seed = int_arg(seed, "seed", 0, i128::from(u64::MAX))? as u64;
        let mut st = self.lock()?;
        if !st.policy.is_seeded() {
            return Err(PyTypeError::new_err(format!(
                "prepare: only the bound, the mpc and mpc-observer play seeded episodes, not a {} policy",
                self.kind.name()
            )));
        }
        let st = &mut *st;
        let p = &mut st.policy;
        let r = st
            .guard
            .call_interruptible(py, "policy", bound_err, move |c| {
                p.prepare_cancellable(seed, c)
            });
        st.settle(r)
    }

    /// mpc-observer only: the actions (shape (n, 2)) sent to the envs in the last step in
    /// place of its own (another policy driving, as in DAgger), so that its model of the
    /// fins follows them; other kinds: TypeError.
    fn sent(&self, actions: PyReadonlyArray2<'_, f32>) -> PyResult<()> {
        let a: Vec<f64> = actions.as_array().iter().map(|&x| f64::from(x)).collect();
        let n = self.configs.len();
        if actions.as_array().shape() != [n, ACT_DIM] {
            return Err(PyValueError::new_err(format!(
                "actions: expected shape ({n}, {ACT_DIM}), got {:?}",
                actions.as_array().shape()
            )));
        }
        let mut st = self.lock()?;
        let AnyPolicy::Observer(m) = &mut st.policy else {
            return Err(PyTypeError::new_err(format!(
                "sent: a {} policy does not follow the commands of another",
                self.kind.name()
            )));
        };
        m.set_sent(&a).map_err(bound_err)
    }

    /// The bound only: per env, its solve's `objective`, `mean_square_roll_rad2`,
    /// `initial_objective`, `iterations`, `converged`, `solve_s` and `seed` (empty arrays
    /// before `prepare`); other kinds: TypeError.
    fn bound_solutions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let st = self.lock()?;
        let AnyPolicy::Bound(b) = &st.policy else {
            return Err(PyTypeError::new_err(format!(
                "bound_solutions: a {} policy is not the bound",
                self.kind.name()
            )));
        };
        let sols = b.solutions();
        let f = |g: fn(&finstab_baselines::bound::BoundSolution) -> f64| {
            PyArray1::from_vec(py, sols.iter().map(g).collect())
        };
        let d = PyDict::new(py);
        d.set_item("objective", f(|s| s.objective))?;
        d.set_item("mean_square_roll_rad2", f(|s| s.mean_square_roll_rad2))?;
        d.set_item("initial_objective", f(|s| s.initial_objective))?;
        d.set_item("iterations", f(|s| s.iterations as f64))?;
        d.set_item("solve_s", f(|s| s.solve_s))?;
        d.set_item(
            "converged",
            PyArray1::from_vec(py, sols.iter().map(|s| s.converged).collect()),
        )?;
        d.set_item("seed", b.seed())?;
        Ok(d)
    }

    /// Runs `episodes` episodes per env in Rust (env i seeded `seed + i`) on the policy's
    /// configs and returns per-episode arrays: `env`, `episode`, `terminated`, every
    /// episode statistic and every drawn episode parameter. Stops on Ctrl-C.
    #[pyo3(signature = (episodes=None, seed=None, num_threads=None))]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        episodes: Option<&Bound<'py, PyAny>>,
        seed: Option<&Bound<'py, PyAny>>,
        num_threads: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let limit = (runner::MAX_EPISODE_RECORDS / self.configs.len().max(1)).max(1);
        let episodes = opt_int(episodes, "episodes", 1, limit as i128, 1)? as usize;
        let seed = opt_int(seed, "seed", 0, i128::from(u64::MAX), 0)? as u64;
        let num_threads = opt_int(num_threads, "num_threads", 0, MAX_THREADS as i128, 0)? as usize;
        let cfgs = &self.configs;
        let mut st = self.lock()?;
        let st = &mut *st;
        let p = &mut st.policy;
        if p.is_seeded() && episodes != 1 {
            return Err(PyValueError::new_err(format!(
                "episodes: the {} plays each env's first episode, recorded from its seed; \
                 evaluate one episode per env (got {episodes}), with more envs for more episodes",
                p.kind().name()
            )));
        }
        let r = st
            .guard
            .call_interruptible(py, "controller", bound_err, move |c| {
                p.prepare_cancellable(seed, c)?;
                Ok(runner::evaluate_cancellable(
                    cfgs,
                    p.policy(),
                    episodes,
                    seed,
                    num_threads,
                    c,
                )?)
            });
        let res = st.settle(r)?;
        let d = PyDict::new(py);
        let env: Vec<i64> = res.iter().map(|e| e.env as i64).collect();
        let episode: Vec<i64> = res.iter().map(|e| e.episode as i64).collect();
        let terminated: Vec<bool> = res.iter().map(|e| e.terminated).collect();
        d.set_item("env", PyArray1::from_vec(py, env))?;
        d.set_item("episode", PyArray1::from_vec(py, episode))?;
        d.set_item("terminated", PyArray1::from_vec(py, terminated))?;
        let mut stats = Columns::new(stats_schema(py), res.len());
        let mut params = Columns::new(params_schema(py), res.len());
        for e in &res {
            stats.push(&e.stats);
            params.push(&e.params);
        }
        stats.put(&d, None)?;
        params.put(&d, None)?;
        Ok(d)
    }

    /// Runs every env for `steps` steps (one episode, env i seeded `seed + i`) in Rust and
    /// returns the per-step signals as arrays of shape (n, steps[, k]); for the RBF also
    /// `s` and `weights_norm`. Stops on Ctrl-C.
    #[pyo3(signature = (steps, seed=None, num_threads=None))]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        steps: &Bound<'py, PyAny>,
        seed: Option<&Bound<'py, PyAny>>,
        num_threads: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let cfgs = &self.configs;
        let n = cfgs.len();
        let limit = (runner::MAX_ROLLOUT_RECORDS / n.max(1)).max(1);
        let steps = int_arg(steps, "steps", 1, limit as i128)? as usize;
        let seed = opt_int(seed, "seed", 0, i128::from(u64::MAX), 0)? as u64;
        let num_threads = opt_int(num_threads, "num_threads", 0, MAX_THREADS as i128, 0)? as usize;
        runner::rollout_records(n, steps).map_err(env_err)?;
        let mut st = self.lock()?;
        let st = &mut *st;
        let policy = &mut st.policy;
        let r = st
            .guard
            .call_interruptible(py, "controller", bound_err, move |c: &Cancel| {
                let (a, w) = ("steps", "the controller's signals");
                let mut s_trace = try_vec(n * steps, 0.0, a, w)?;
                let mut w_trace = try_vec(n * steps, 0.0, a, w)?;
                let traj = match policy {
                    AnyPolicy::Rbf(p) => runner::rollout_cancellable(
                        cfgs,
                        p,
                        steps,
                        seed,
                        num_threads,
                        c,
                        |k, pol| {
                            for i in 0..n {
                                let st = pol.state(i);
                                s_trace[i * steps + k] = st.s;
                                w_trace[i * steps + k] =
                                    st.weights.iter().map(|w| w * w).sum::<f64>().sqrt();
                            }
                        },
                    ),
                    other => {
                        // The bound and the mpc record (and solve) their episodes first.
                        other.prepare_cancellable(seed, c)?;
                        runner::rollout_cancellable(
                            cfgs,
                            other.policy(),
                            steps,
                            seed,
                            num_threads,
                            c,
                            |_, _| {},
                        )
                    }
                }?;
                Ok((traj, s_trace, w_trace))
            });
        let (traj, s_trace, w_trace): (Trajectory, Vec<f64>, Vec<f64>) = st.settle(r)?;
        let d = PyDict::new(py);
        let shape = (n, steps);
        let bad = |e: numpy::ndarray::ShapeError| PyValueError::new_err(e.to_string());
        let a2 = |v: Vec<f64>| Array2::from_shape_vec(shape, v).map(|a| a.into_pyarray(py));
        d.set_item("time_s", a2(traj.time_s).map_err(bad)?)?;
        d.set_item("roll_rad", a2(traj.roll_rad).map_err(bad)?)?;
        d.set_item("passive_roll_rad", a2(traj.passive_roll_rad).map_err(bad)?)?;
        d.set_item("wave_moment_nm", a2(traj.wave_moment_nm).map_err(bad)?)?;
        d.set_item("violation_m", a2(traj.violation_m).map_err(bad)?)?;
        let flat2 = |v: &[[f64; 2]]| v.iter().flat_map(|x| *x).collect::<Vec<f64>>();
        let flat4 = |v: &[[f64; 4]]| v.iter().flat_map(|x| *x).collect::<Vec<f64>>();
        d.set_item(
            "fin_angle_rad",
            Array3::from_shape_vec((n, steps, 2), flat2(&traj.fin_angle_rad))
                .map_err(bad)?
                .into_pyarray(py),
        )?;
        d.set_item(
            "fin_command_rad",
            Array3::from_shape_vec((n, steps, 2), flat2(&traj.fin_command_rad))
                .map_err(bad)?
                .into_pyarray(py),
        )?;
        d.set_item(
            "allowed_rad",
            Array3::from_shape_vec((n, steps, 4), flat4(&traj.allowed_rad))
                .map_err(bad)?
                .into_pyarray(py),
        )?;
        let b2 = |v: Vec<bool>| Array2::from_shape_vec(shape, v).map(|a| a.into_pyarray(py));
        d.set_item("obstacle_active", b2(traj.obstacle_active).map_err(bad)?)?;
        d.set_item("obstacle_warning", b2(traj.obstacle_warning).map_err(bad)?)?;
        d.set_item("valid", b2(traj.valid).map_err(bad)?)?;
        if self.kind == Kind::Rbf {
            d.set_item("s", a2(s_trace).map_err(bad)?)?;
            d.set_item("weights_norm", a2(w_trace).map_err(bad)?)?;
        }
        Ok(d)
    }

    /// Runs one episode per env (env i seeded `seed + i`) in Rust and records it step by
    /// step, for datasets: `observations` (n, T + 1, obs_dim) float32 (after the reset and
    /// every step), `actions` (n, T, 2) float32 (sent: the policy's plus Gaussian noise of
    /// standard deviation `noise`, in action units, clipped to [-1, 1]),
    /// `behaviour_actions` (n, T, 2) (the policy's own), `rewards` (n, T), `terminations`
    /// and `truncations` (n, T), `lengths` (n,), `encounters` (n,), `infos` (the chosen
    /// info keys, `info`: None for all; rows env × (T + 1) + step) and `episodes` (the
    /// per-episode statistics and drawn parameters, `terminated`). T is the episode length;
    /// entries past an env's length are zeros. Stops on Ctrl-C.
    #[pyo3(signature = (seed=None, noise=None, info=None, num_threads=None))]
    fn record<'py>(
        &self,
        py: Python<'py>,
        seed: Option<&Bound<'py, PyAny>>,
        noise: Option<f64>,
        info: Option<Vec<String>>,
        num_threads: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let seed = opt_int(seed, "seed", 0, i128::from(u64::MAX), 0)? as u64;
        let num_threads = opt_int(num_threads, "num_threads", 0, MAX_THREADS as i128, 0)? as usize;
        let exploration = Exploration {
            noise_std: noise.unwrap_or(0.0),
        };
        exploration.check().map_err(env_err)?; // (before a seeded policy prepares)
        let schema = info_schema(py);
        let wanted: Option<Vec<bool>> = match &info {
            None => None,
            Some(keys) => {
                for k in keys {
                    if !schema.specs.iter().any(|f| f.name == k) {
                        let known: Vec<&str> = schema.specs.iter().map(|f| f.name).collect();
                        return Err(PyValueError::new_err(format!(
                            "info: {k:?} is not an info key; the keys are {}",
                            known.join(", ")
                        )));
                    }
                }
                Some(
                    schema
                        .specs
                        .iter()
                        .map(|f| keys.iter().any(|k| k == f.name))
                        .collect(),
                )
            }
        };
        let cfgs = &self.configs;
        let mut st = self.lock()?;
        let st = &mut *st;
        let p = &mut st.policy;
        let w = wanted.as_deref();
        let r = st
            .guard
            .call_interruptible(py, "controller", bound_err, move |c| {
                p.prepare_cancellable(seed, c)?;
                Ok(runner::record_cancellable(
                    cfgs,
                    p.policy(),
                    seed,
                    exploration,
                    w,
                    num_threads,
                    c,
                )?)
            });
        let rec: Recording = st.settle(r)?;
        let (n, t, dim) = (rec.num_envs, rec.steps, rec.obs_dim);
        let d = PyDict::new(py);
        put_array(&d, "observations", &[n, t + 1, dim], rec.observations)?;
        put_array(&d, "actions", &[n, t, ACT_DIM], rec.actions)?;
        put_array(
            &d,
            "behaviour_actions",
            &[n, t, ACT_DIM],
            rec.behaviour_actions,
        )?;
        put_array(&d, "rewards", &[n, t], rec.rewards)?;
        put_array(&d, "terminations", &[n, t], rec.terminations)?;
        put_array(&d, "truncations", &[n, t], rec.truncations)?;
        let lengths: Vec<i64> = rec.lengths.iter().map(|&l| l as i64).collect();
        d.set_item("lengths", PyArray1::from_vec(py, lengths))?;
        let enc: Vec<i64> = rec.encounters.iter().map(|&k| k as i64).collect();
        d.set_item("encounters", PyArray1::from_vec(py, enc))?;
        let infos = PyDict::new(py);
        Columns::filled(schema, rec.infos, n * (t + 1)).put(&infos, None)?;
        d.set_item("infos", infos)?;
        let eps = PyDict::new(py);
        let terminated: Vec<bool> = rec.episodes.iter().map(|e| e.terminated).collect();
        eps.set_item("terminated", PyArray1::from_vec(py, terminated))?;
        let mut stats = Columns::new(stats_schema(py), n);
        let mut params = Columns::new(params_schema(py), n);
        for e in &rec.episodes {
            stats.push(&e.stats);
            params.push(&e.params);
        }
        stats.put(&eps, None)?;
        params.put(&eps, None)?;
        d.set_item("episodes", eps)?;
        Ok(d)
    }
}

/// Puts `values` into `d` under `key` as a numpy array of shape `shape` (row-major), without
/// a copy.
fn put_array<T: numpy::Element>(
    d: &Bound<'_, PyDict>,
    key: &str,
    shape: &[usize],
    values: Vec<T>,
) -> PyResult<()> {
    let a = numpy::ndarray::ArrayD::from_shape_vec(shape, values)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    d.set_item(key, a.into_pyarray(d.py()))
}

/// The standard normals of the exploration noise of `record` for `num_envs` episodes seeded
/// `seed + i`, `steps` steps each, as float64 (num_envs, steps, 2): a Python loop adding
/// `noise ×` them to its actions reproduces `record`'s noisy actions bit for bit.
#[pyfunction]
pub(crate) fn exploration_noise<'py>(
    py: Python<'py>,
    seed: &Bound<'py, PyAny>,
    num_envs: &Bound<'py, PyAny>,
    steps: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, numpy::PyArray3<f64>>> {
    let seed = int_arg(seed, "seed", 0, i128::from(u64::MAX))? as u64;
    let n = int_arg(num_envs, "num_envs", 0, runner::MAX_ROLLOUT_RECORDS as i128)? as usize;
    let steps = int_arg(steps, "steps", 0, runner::MAX_ROLLOUT_RECORDS as i128)? as usize;
    let z = py
        .detach(|| runner::exploration_noise(seed, n, steps))
        .map_err(env_err)?;
    Ok(Array3::from_shape_vec((n, steps, ACT_DIM), z)
        .map_err(|e| PyValueError::new_err(e.to_string()))?
        .into_pyarray(py))
}
