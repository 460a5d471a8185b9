//! `CoreBatch`: the handle every Python front end holds on a [`BatchEnv`].

use numpy::ndarray::{Array1, Array2, Array4};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray4, PyArrayDescrMethods, PyReadonlyArray1,
    PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::pybacked::PyBackedBytes;
use pyo3::types::{PyBool, PyByteArray, PyBytes, PyDict, PyInt, PyList, PyTuple};

use finstab_core::{
    AutoresetMode, BatchEnv, EnvError, Seeds, Snapshot, ACT_DIM, MAX_ENVS, MAX_THREADS,
};

use crate::config::parse_configs;
use crate::guard::{env_err, unguarded_call, Exclusive, Guard};
use crate::info::{batch_vector_info, params_schema, record_dict, step_info_dict};

/// Actions from Python: a float64 or float32 numpy array (float32, the action space's dtype,
/// widens to f64 exactly: the same values as converting it in numpy first).
pub(crate) enum ActionArray<'py> {
    /// float64.
    F64(PyReadonlyArrayDyn<'py, f64>),
    /// float32.
    F32(PyReadonlyArrayDyn<'py, f32>),
}

impl<'a, 'py> FromPyObject<'a, 'py> for ActionArray<'py> {
    type Error = PyErr;

    // The dtype is looked at first: a failed typed extraction builds an error message,
    // which costs more than a step of one env.
    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        let py = obj.py();
        if let Ok(arr) = obj.cast::<PyUntypedArray>() {
            if !arr.is_aligned() {
                // ndarray reads only aligned data: read an aligned copy (numpy's `copy`).
                let copy = arr.call_method0("copy")?;
                if copy.cast::<PyUntypedArray>().is_ok_and(|c| c.is_aligned()) {
                    return ActionArray::extract(copy.as_borrowed());
                }
                return Err(PyTypeError::new_err("expected an aligned array"));
            }
            let dt = arr.dtype();
            if dt.is_equiv_to(&numpy::dtype::<f64>(py)) {
                return Ok(ActionArray::F64(obj.extract()?));
            }
            if dt.is_equiv_to(&numpy::dtype::<f32>(py)) {
                return Ok(ActionArray::F32(obj.extract()?));
            }
            return Err(PyTypeError::new_err(format!(
                "expected a float64 or float32 array, got dtype {dt}"
            )));
        }
        Err(PyTypeError::new_err(format!(
            "expected a float64 or float32 numpy array, got {}",
            type_name(&obj.to_owned())
        )))
    }
}

impl ActionArray<'_> {
    /// The values in C order, if the array has shape `shape` (else a ValueError naming
    /// `what` and both shapes).
    pub(crate) fn values(&self, shape: &[usize], what: &str) -> PyResult<Vec<f64>> {
        let got = match self {
            ActionArray::F64(a) => a.shape().to_vec(),
            ActionArray::F32(a) => a.shape().to_vec(),
        };
        if got != shape {
            let want = match shape {
                [d] => format!("({d},)"),
                _ => format!(
                    "({})",
                    shape
                        .iter()
                        .map(usize::to_string)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            };
            return Err(PyValueError::new_err(format!(
                "{what}: expected shape {want}, got {got:?}"
            )));
        }
        Ok(match self {
            ActionArray::F64(a) => match a.as_slice() {
                Ok(s) => s.to_vec(),
                Err(_) => a.as_array().iter().copied().collect(),
            },
            ActionArray::F32(a) => match a.as_slice() {
                Ok(s) => s.iter().map(|&x| f64::from(x)).collect(),
                Err(_) => a.as_array().iter().map(|&x| f64::from(x)).collect(),
            },
        })
    }
}

/// Seeds from Python: None, an int (env i gets seed + i) or a list of int-or-None.
pub(crate) enum PySeeds {
    Continue,
    Base(u64),
    PerEnv(Vec<Option<u64>>),
}

fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// An integer argument in `[lo, hi]`: a `TypeError` for a non-integer (bools included), a
/// `ValueError` naming the argument and the range for any integer outside it, however large.
pub(crate) fn int_arg(v: &Bound<'_, PyAny>, what: &str, lo: i128, hi: i128) -> PyResult<i128> {
    let is_int = v.is_instance_of::<PyInt>() || v.hasattr("__index__")?;
    if v.is_instance_of::<PyBool>() || !is_int {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected an int, got {}",
            type_name(v)
        )));
    }
    let out_of_range = || {
        PyValueError::new_err(format!(
            "{what}: {} is outside the valid range [{lo}, {hi}]",
            v.str().map(|s| s.to_string()).unwrap_or_default()
        ))
    };
    let i: i128 = v.extract().map_err(|_| out_of_range())?;
    if i < lo || i > hi {
        return Err(out_of_range());
    }
    Ok(i)
}

/// A seed: an integer in [0, 2**64) (TypeError / ValueError naming `what` otherwise).
pub(crate) fn seed_arg(v: &Bound<'_, PyAny>, what: &str) -> PyResult<u64> {
    if v.is_instance_of::<PyBool>() || !(v.is_instance_of::<PyInt>() || v.hasattr("__index__")?) {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected an int or None, got {}",
            type_name(v)
        )));
    }
    let i = int_arg(v, what, 0, i128::from(u64::MAX)).map_err(|_| {
        PyValueError::new_err(format!(
            "{what}: {} is not a seed (an integer in [0, 2**64))",
            v.str().map(|s| s.to_string()).unwrap_or_default()
        ))
    })?;
    Ok(i as u64)
}

/// Reads `seed` (None, an int, or a list or tuple of int-or-None), naming it in errors.
pub(crate) fn parse_seeds(seed: Option<&Bound<'_, PyAny>>) -> PyResult<PySeeds> {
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
                Some(seed_arg(&item, &format!("seed[{i}]"))?)
            });
        }
        return Ok(PySeeds::PerEnv(out));
    }
    if let Ok(t) = s.cast::<PyTuple>() {
        let l = PyList::new(s.py(), t.iter())?;
        return parse_seeds(Some(l.as_any()));
    }
    Ok(PySeeds::Base(seed_arg(s, "seed")?))
}

/// A snapshot of a batch's whole state (`CoreBatch.get_state`), to put back with
/// `set_state` into that batch or one built the same way, in this process or another: it
/// pickles and deep-copies, and `to_bytes` / `CoreState(data)` (or `CoreState.from_bytes`)
/// turn it into versioned bytes and back ([`finstab_core::engine::snapshot`] gives the
/// format).
#[pyclass(module = "finstab._core", frozen)]
pub(crate) struct CoreState {
    snap: Snapshot,
}

/// The bytes of a `bytes` or `bytearray` argument named `what` (TypeError otherwise).
fn bytes_arg(data: &Bound<'_, PyAny>, what: &str) -> PyResult<PyBackedBytes> {
    if data.is_instance_of::<PyBytes>() || data.is_instance_of::<PyByteArray>() {
        return data.extract().map_err(PyErr::from);
    }
    Err(PyTypeError::new_err(format!(
        "{what}: expected bytes or bytearray (from CoreState.to_bytes), got {}",
        type_name(data)
    )))
}

impl CoreState {
    fn decode(py: Python<'_>, data: &Bound<'_, PyAny>) -> PyResult<CoreState> {
        let bytes = bytes_arg(data, "data")?;
        let snap = unguarded_call(py, "state decoder", || {
            Snapshot::from_bytes(&bytes).map_err(env_err)
        })?;
        Ok(CoreState { snap })
    }
}

#[pymethods]
impl CoreState {
    /// The version of the bytes' format this build writes and reads.
    #[classattr]
    const FORMAT_VERSION: u32 = finstab_core::engine::snapshot::FORMAT_VERSION;

    /// A state from the bytes of `to_bytes` (ValueError naming what is wrong: not a state,
    /// another format version, damaged or truncated bytes, an inconsistent state).
    #[new]
    fn new(py: Python<'_>, data: &Bound<'_, PyAny>) -> PyResult<CoreState> {
        CoreState::decode(py, data)
    }

    /// The same as `CoreState(data)`.
    #[staticmethod]
    fn from_bytes(py: Python<'_>, data: &Bound<'_, PyAny>) -> PyResult<CoreState> {
        CoreState::decode(py, data)
    }

    /// The state as bytes: magic, format version, checksum, then a header naming the number
    /// of envs, the autoreset mode and the configs' fingerprint, then the payload (the
    /// configs and the state). The same state gives the same bytes.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let snap = &self.snap;
        let v = unguarded_call(py, "state encoder", || snap.to_bytes().map_err(env_err))?;
        Ok(PyBytes::new(py, &v))
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> usize {
        self.snap.num_envs()
    }

    /// The autoreset mode of the batch it was taken of.
    #[getter]
    fn autoreset_mode(&self) -> &'static str {
        self.snap.autoreset_mode().name()
    }

    /// The fingerprint of the envs' configs (`fnv1a64:` and 16 hex digits): two batches
    /// have the same one exactly when their envs' configs are the same.
    #[getter]
    fn config_fingerprint(&self, py: Python<'_>) -> PyResult<String> {
        let snap = &self.snap;
        unguarded_call(py, "state", || snap.config_fingerprint().map_err(env_err))
    }

    /// The complete configuration of env `index` as JSON text (to build an env it fits).
    fn config_json(&self, index: usize) -> PyResult<String> {
        match self.snap.config(index) {
            Some(c) => Ok(c.to_value().to_string()),
            None => Err(PyValueError::new_err(format!(
                "index: {index} is out of range for {} envs",
                self.snap.num_envs()
            ))),
        }
    }

    /// Pickling: `CoreState(self.to_bytes())`.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let bytes = slf.get().to_bytes(slf.py())?;
        Ok((slf.get_type().into_any(), (bytes,)))
    }

    /// An independent copy (`copy.copy` and `copy.deepcopy` both give one; no bytes).
    fn __copy__(&self, py: Python<'_>) -> PyResult<CoreState> {
        let snap = &self.snap;
        let copy = unguarded_call(py, "state", || Ok(snap.clone()))?;
        Ok(CoreState { snap: copy })
    }

    /// See `__copy__`.
    fn __deepcopy__(&self, py: Python<'_>, _memo: &Bound<'_, PyAny>) -> PyResult<CoreState> {
        self.__copy__(py)
    }

    fn __repr__(&self) -> String {
        format!(
            "CoreState(num_envs={}, autoreset_mode='{}')",
            self.snap.num_envs(),
            self.snap.autoreset_mode().name()
        )
    }
}

/// A batch of finstab environments stepped in Rust (the handle the Python classes hold).
///
/// Its state is [`Exclusive`]: a call from a second thread while one runs (the GIL released)
/// raises the `RuntimeError` that names the front end (`owner`) and the concurrent use.
#[pyclass(module = "finstab._core", frozen)]
pub(crate) struct CoreBatch {
    state: Exclusive<BatchState>,
}

/// What a [`CoreBatch`] holds.
struct BatchState {
    /// None once closed.
    env: Option<BatchEnv>,
    guard: Guard,
    /// Renderers kept between `render` calls (one per thread).
    renderers: Vec<finstab_core::render::Renderer>,
}

fn closed_err() -> PyErr {
    PyRuntimeError::new_err("this batch is closed: create a new one")
}

impl CoreBatch {
    /// A handle on `env` (None: closed) for the front end `owner`.
    fn with_env(owner: &str, env: Option<BatchEnv>) -> Self {
        CoreBatch {
            state: Exclusive::new(
                owner,
                "env",
                BatchState {
                    env,
                    guard: Guard::default(),
                    renderers: Vec::new(),
                },
            ),
        }
    }

    /// The state, or the error of a concurrent call from another thread.
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, BatchState>> {
        self.state.lock()
    }
}

impl BatchState {
    fn env(&self) -> PyResult<&BatchEnv> {
        self.env.as_ref().ok_or_else(closed_err)
    }

    fn check_env_index(&self, i: usize) -> PyResult<()> {
        let n = self.env()?.num_envs();
        if i >= n {
            return Err(PyValueError::new_err(format!(
                "index: {i} is out of range for {n} envs"
            )));
        }
        Ok(())
    }

    fn obs_array<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let env = self.env()?;
        let n = env.num_envs();
        let d = env.obs_dim();
        let a = Array2::from_shape_vec((n, d), env.observations().to_vec())
            .unwrap_or_else(|_| Array2::zeros((n, d)));
        Ok(a.into_pyarray(py))
    }

    /// Runs `f` on the batch under the guard (refused when closed or poisoned).
    fn call<T: Send>(
        &mut self,
        py: Python<'_>,
        f: impl FnOnce(&mut BatchEnv) -> Result<T, EnvError> + Send,
    ) -> PyResult<T> {
        let env = self.env.as_mut().ok_or_else(closed_err)?;
        self.guard.call(py, "core", env_err, move || f(env))
    }
}

#[pymethods]
impl CoreBatch {
    /// `configs`: JSON texts (complete configurations, or overrides of the preset named by
    /// their `preset` key): one per env, or, with `index`, the distinct ones, env i using
    /// `configs[index[i]]` (no copy per env). `autoreset_mode`: "next_step", "same_step" or
    /// "disabled". `num_threads`: 0 = one per core, 1 = the calling thread, at most
    /// `MAX_THREADS`. At most `MAX_ENVS` envs. `owner`: the front end's class name, which
    /// errors name (default `CoreBatch`).
    #[new]
    #[pyo3(signature = (configs, autoreset_mode="next_step", num_threads=None, index=None, *, owner="CoreBatch"))]
    fn new(
        py: Python<'_>,
        configs: Vec<String>,
        autoreset_mode: &str,
        num_threads: Option<&Bound<'_, PyAny>>,
        index: Option<PyReadonlyArray1<'_, u32>>,
        owner: &str,
    ) -> PyResult<Self> {
        let mode = AutoresetMode::parse(autoreset_mode).map_err(env_err)?;
        let threads = match num_threads {
            Some(t) => int_arg(t, "num_threads", 0, MAX_THREADS as i128)? as usize,
            None => 0,
        };
        let index: Vec<u32> = match index {
            Some(ix) => {
                if ix.len() > MAX_ENVS {
                    return Err(PyValueError::new_err(format!(
                        "num_envs: {} envs is more than the limit of {MAX_ENVS}",
                        ix.len()
                    )));
                }
                ix.as_array().iter().copied().collect()
            }
            None => {
                if configs.len() > MAX_ENVS {
                    return Err(PyValueError::new_err(format!(
                        "num_envs: {} envs is more than the limit of {MAX_ENVS}",
                        configs.len()
                    )));
                }
                (0..configs.len() as u32).collect()
            }
        };
        let cfgs = parse_configs(&configs)?;
        let env = unguarded_call(py, "core", || {
            let mut env =
                BatchEnv::with_shared_configs(&cfgs, &index, mode, threads).map_err(env_err)?;
            // Residual control's reference controller, computed in Rust inside each step.
            finstab_baselines::residual::attach(&mut env).map_err(env_err)?;
            Ok(env)
        })?;
        Ok(CoreBatch::with_env(owner, Some(env)))
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        let st = self.lock()?;
        Ok(st.env()?.num_envs())
    }

    /// Truncation length, steps.
    #[getter]
    fn max_episode_steps(&self) -> PyResult<u64> {
        let st = self.lock()?;
        Ok(st.env()?.max_episode_steps())
    }

    /// The autoreset mode ("next_step", "same_step" or "disabled").
    #[getter]
    fn autoreset_mode(&self) -> PyResult<&'static str> {
        let st = self.lock()?;
        Ok(st.env()?.autoreset_mode().name())
    }

    /// Worker threads.
    #[getter]
    fn num_threads(&self) -> PyResult<usize> {
        let st = self.lock()?;
        Ok(st.env()?.num_threads())
    }

    /// Sets the worker threads (0 = one per core, at most `MAX_THREADS`). Results do not
    /// depend on it.
    #[setter]
    fn set_num_threads(&self, py: Python<'_>, n: &Bound<'_, PyAny>) -> PyResult<()> {
        let mut st = self.lock()?;
        let n = int_arg(n, "num_threads", 0, MAX_THREADS as i128)? as usize;
        st.call(py, move |env| env.set_num_threads(n))
    }

    /// Whether `close` was called.
    #[getter]
    fn closed(&self) -> PyResult<bool> {
        Ok(self.lock()?.env.is_none())
    }

    /// Frees the batch (its memory and threads). Every later call but `close` and `closed`
    /// raises; closing twice is fine.
    fn close(&self) -> PyResult<()> {
        let mut st = self.lock()?;
        st.env = None;
        st.renderers.clear();
        Ok(())
    }

    /// Frees the renderers kept between `render` calls (their frame buffers); the batch
    /// stays usable and the next `render` makes new ones.
    fn release_renderers(&self) -> PyResult<()> {
        self.lock()?.renderers = Vec::new();
        Ok(())
    }

    /// Names of the observation entries (`OBS_NAMES`, then the sensors' history and
    /// preview entries if the config has them).
    fn observation_names(&self) -> PyResult<Vec<String>> {
        let st = self.lock()?;
        Ok(st.env()?.observation_names())
    }

    /// `(low, high)` bounds of one observation, float32.
    #[allow(clippy::type_complexity)]
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>)> {
        let st = self.lock()?;
        let (lo, hi) = st.env()?.observation_bounds();
        Ok((PyArray1::from_slice(py, &lo), PyArray1::from_slice(py, &hi)))
    }

    /// The complete configuration of env `index` as JSON text.
    fn config_json(&self, index: usize) -> PyResult<String> {
        let st = self.lock()?;
        st.check_env_index(index)?;
        Ok(st.env()?.config(index).to_value().to_string())
    }

    /// Resets every env, or those selected by `mask` (bool array of length num_envs).
    /// `seed`: None (continue each env's stream), an int (env i gets seed + i) or a list of
    /// int-or-None. Returns the observations of all envs, shape (num_envs, obs_dim), float32.
    #[pyo3(signature = (seed=None, mask=None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<&Bound<'py, PyAny>>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let mut st = self.lock()?;
        let seeds = parse_seeds(seed)?;
        let mask: Option<Vec<bool>> = mask.map(|m| m.as_array().iter().copied().collect());
        st.call(py, move |env| {
            let s = match &seeds {
                PySeeds::Continue => Seeds::Continue,
                PySeeds::Base(b) => Seeds::Base(*b),
                PySeeds::PerEnv(v) => Seeds::PerEnv(v),
            };
            env.reset(s, mask.as_deref())
        })?;
        st.obs_array(py)
    }

    /// Steps every env. `actions`: float64 or float32 array of shape (num_envs, 2). Returns
    /// `(obs float32 (n, 11), rewards float64 (n,), terminated bool (n,), truncated bool (n,))`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: ActionArray<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let mut st = self.lock()?;
        let n = st.env()?.num_envs();
        let a = actions.values(&[n, ACT_DIM], "actions")?;
        st.call(py, move |env| env.step(&a))?;
        let obs = st.obs_array(py)?;
        let env = st.env()?;
        // One pass over the envs for the three outputs.
        let mut r = vec![0.0f64; n];
        let mut te = vec![false; n];
        let mut tr = vec![false; n];
        for i in 0..n {
            r[i] = env.reward(i);
            te[i] = env.terminated(i);
            tr[i] = env.truncated(i);
        }
        let (r, te, tr) = (Array1::from(r), Array1::from(te), Array1::from(tr));
        Ok((
            obs,
            r.into_pyarray(py),
            te.into_pyarray(py),
            tr.into_pyarray(py),
        ))
    }

    /// Steps a one-env batch. `action`: float64 or float32 array of shape (2,). Returns
    /// `(obs float32 (11,), reward, terminated, truncated, info dict)`.
    #[allow(clippy::type_complexity)]
    fn step_single<'py>(
        &self,
        py: Python<'py>,
        action: ActionArray<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        let mut st = self.lock()?;
        if st.env()?.num_envs() != 1 {
            return Err(PyValueError::new_err(
                "step_single: the batch has more than one env",
            ));
        }
        let a = action.values(&[ACT_DIM], "action")?;
        st.call(py, move |env| env.step(&a))?;
        let env = st.env()?;
        let obs = PyArray1::from_slice(py, env.observation(0));
        let info = step_info_dict(py, &env.info(0))?;
        Ok((
            obs,
            env.reward(0),
            env.terminated(0),
            env.truncated(0),
            info,
        ))
    }

    /// Whether each env was reset by the last call, bool array (num_envs,).
    fn was_reset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let st = self.lock()?;
        let env = st.env()?;
        let v: Array1<bool> = (0..env.num_envs()).map(|i| env.was_reset(i)).collect();
        Ok(v.into_pyarray(py))
    }

    /// Whether each env has ended and awaits a reset, bool array (num_envs,).
    fn needs_reset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let st = self.lock()?;
        let env = st.env()?;
        let v: Array1<bool> = (0..env.num_envs()).map(|i| env.needs_reset(i)).collect();
        Ok(v.into_pyarray(py))
    }

    /// The info dict of env `index` for the last call (Python scalars and small arrays).
    fn env_info<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        let st = self.lock()?;
        st.check_env_index(index)?;
        step_info_dict(py, &st.env()?.info(index))
    }

    /// `SameStep` mode: `(final_obs (11,), final_info dict)` of env `index` if its episode
    /// ended in the last step, else None.
    #[allow(clippy::type_complexity)]
    fn env_final<'py>(
        &self,
        py: Python<'py>,
        index: usize,
    ) -> PyResult<Option<(Bound<'py, PyArray1<f32>>, Bound<'py, PyDict>)>> {
        let st = self.lock()?;
        st.check_env_index(index)?;
        match st.env()?.final_step(index) {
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
        let st = self.lock()?;
        let env = st.env.as_ref().ok_or_else(closed_err)?;
        let sel: Option<Vec<bool>> = mask.map(|m| m.as_array().iter().copied().collect());
        batch_vector_info(py, env, sel.as_deref(), per_step)
    }

    /// RGB frames of the envs `indices` (all if None): uint8 array (k, height, width, 3);
    /// `width`/`height` in px (None: 600 × 400). Drawn with the GIL released, on the
    /// batch's threads when there are several. At most `RENDER_MAX_BYTES` per call.
    #[pyo3(signature = (indices=None, width=None, height=None))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        indices: Option<Vec<usize>>,
        width: Option<u32>,
        height: Option<u32>,
    ) -> PyResult<Bound<'py, PyArray4<u8>>> {
        let mut st = self.lock()?;
        let width = width.unwrap_or(finstab_core::render::DEFAULT_WIDTH_PX);
        let height = height.unwrap_or(finstab_core::render::DEFAULT_HEIGHT_PX);
        let idx: Vec<usize> = match indices {
            Some(i) => i,
            None => (0..st.env()?.num_envs()).collect(),
        };
        let k = idx.len();
        // A panic while drawing cannot corrupt the batch (drawing only reads it): it is
        // refused like any error, and the renderers, which it may have left half-drawn,
        // are dropped.
        st.guard.check()?;
        let st = &mut *st;
        let env = st.env.as_ref().ok_or_else(closed_err)?;
        let cache = &mut st.renderers;
        let data = unguarded_call(py, "renderer", || {
            env.render_with(&idx, width, height, cache).map_err(env_err)
        })
        .inspect_err(|_| st.renderers.clear())?;
        let a = Array4::from_shape_vec((k, height as usize, width as usize, 3), data)
            .map_err(|e| PyRuntimeError::new_err(format!("render: {e}")))?;
        Ok(a.into_pyarray(py))
    }

    /// The parameters drawn for env `index`'s current episode, as a dict.
    fn episode_params<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        let st = self.lock()?;
        st.check_env_index(index)?;
        record_dict(py, st.env()?.episode_params(index), params_schema(py))
    }

    /// The current or next encounter of env `index` as a dict, or None.
    fn encounter<'py>(
        &self,
        py: Python<'py>,
        index: usize,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        let st = self.lock()?;
        st.check_env_index(index)?;
        let Some(e) = st.env()?.encounter(index) else {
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

    /// A snapshot of the whole state (every env, random streams included): `set_state`
    /// puts it back, and the batch then continues bit for bit as it would have from here.
    fn get_state(&self, py: Python<'_>) -> PyResult<CoreState> {
        let st = self.lock()?;
        st.guard.check()?;
        let env = st.env()?;
        let snap = unguarded_call(py, "core", || Ok(env.snapshot()))?;
        Ok(CoreState { snap })
    }

    /// Restores a snapshot of `get_state` (of this batch or one with the same number of
    /// envs, configs and autoreset mode, here or in another process; ValueError naming what
    /// differs, and no change, otherwise).
    fn set_state(&self, py: Python<'_>, state: &Bound<'_, CoreState>) -> PyResult<()> {
        let mut st = self.lock()?;
        let src = &state.get().snap;
        st.call(py, move |env| env.restore(src))
    }

    /// A full copy (`copy.copy` and `copy.deepcopy` both give one): the same state, its own
    /// memory and threads (a closed batch's copy is closed).
    fn __copy__(&self, py: Python<'_>) -> PyResult<CoreBatch> {
        let st = self.lock()?;
        st.guard.check()?;
        let owner = self.state.owner();
        let Some(env) = st.env.as_ref() else {
            return Ok(CoreBatch::with_env(owner, None));
        };
        let copy = unguarded_call(py, "core", || env.try_clone().map_err(env_err))?;
        Ok(CoreBatch::with_env(owner, Some(copy)))
    }

    /// See `__copy__`.
    fn __deepcopy__(&self, py: Python<'_>, _memo: &Bound<'_, PyAny>) -> PyResult<CoreBatch> {
        self.__copy__(py)
    }

    /// Test hook: panics inside the core's guard (to check that a panic becomes a Python
    /// exception and poisons the batch).
    fn _panic_for_tests(&self, py: Python<'_>) -> PyResult<()> {
        let mut st = self.lock()?;
        st.call(py, |_| -> Result<(), EnvError> {
            panic!("deliberate test panic")
        })
    }

    /// Test hook: makes env `index`'s state non-finite (its next step fails as a blown-up
    /// integration would).
    fn _corrupt_for_tests(&self, py: Python<'_>, index: usize) -> PyResult<()> {
        let mut st = self.lock()?;
        st.check_env_index(index)?;
        st.call(py, move |env| {
            env.corrupt_state_for_tests(index);
            Ok(())
        })
    }
}
