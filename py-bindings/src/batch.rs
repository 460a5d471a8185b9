//! `CoreBatch`: the one handle every Python front end holds on a batch, in this process
//! (a [`BatchEnv`]) or in a world on a finstab server (a [`World`] of
//! [`finstab_server::client`]): the same methods, the same results bit for bit. Snapshots,
//! rendering, `episode_params` and `encounter` need the state itself, so a batch on a server
//! does not serve them (`NotImplementedError`).

use numpy::ndarray::{Array1, Array2, Array4};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray4, PyReadonlyArray1};
use pyo3::exceptions::{PyNotImplementedError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::pybacked::PyBackedBytes;
use pyo3::types::{PyByteArray, PyBytes, PyDict};

use finstab_core::{
    AutoresetMode, BatchEnv, Config, EnvError, Snapshot, ACT_DIM, MAX_ENVS, MAX_THREADS,
};
use finstab_server::client::{Connect, World};

use crate::args::{int_arg, parse_seeds, type_name, ActionArray};
use crate::config::parse_configs;
use crate::guard::{client_err, env_err, python_signals, unguarded_call, Exclusive, Guard};
use crate::info::{batch_vector_info, params_schema, record_dict, step_info_dict, Source};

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

/// A batch of finstab environments (the handle the Python classes hold): in this process,
/// or, built with `address`, in a world on a finstab server.
///
/// Its state is [`Exclusive`]: a call from a second thread while one runs (the GIL released)
/// raises the `RuntimeError` that names the front end (`owner`) and the concurrent use.
#[pyclass(module = "finstab._core", frozen)]
pub(crate) struct CoreBatch {
    state: Exclusive<Backend>,
}

/// Where a [`CoreBatch`]'s envs run. (One per batch object, moved never: the variants'
/// sizes do not matter.)
#[allow(clippy::large_enum_variant)]
enum Backend {
    /// In this process.
    Local(Local),
    /// In a world on a server.
    Remote(Remote),
}

/// A batch in this process.
struct Local {
    /// None once closed.
    env: Option<BatchEnv>,
    guard: Guard,
    /// Renderers kept between `render` calls (one per thread).
    renderers: Vec<finstab_core::render::Renderer>,
}

/// A batch in a world on a server.
struct Remote {
    world: World,
    /// The threads asked for (the server decides: its `threads` setting).
    num_threads: usize,
}

fn closed_err() -> PyErr {
    PyRuntimeError::new_err("this batch is closed: create a new one")
}

fn not_served(what: &str) -> PyErr {
    PyNotImplementedError::new_err(format!(
        "{what}: not available on a batch that runs on a server (the protocol carries \
         actions and observations only); run the env in-process for it"
    ))
}

impl CoreBatch {
    /// A handle on `env` (None: closed) for the front end `owner`.
    fn local(owner: &str, env: Option<BatchEnv>) -> Self {
        let local = Local {
            env,
            guard: Guard::default(),
            renderers: Vec::new(),
        };
        CoreBatch {
            state: Exclusive::new(owner, "env", Backend::Local(local)),
        }
    }

    /// The state, or the error of a concurrent call from another thread.
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, Backend>> {
        self.state.lock()
    }
}

impl Local {
    fn env(&self) -> PyResult<&BatchEnv> {
        self.env.as_ref().ok_or_else(closed_err)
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

impl Backend {
    /// What the envs hold after the last call (refused once closed).
    fn view(&self) -> PyResult<&dyn Source> {
        match self {
            Backend::Local(l) => Ok(l.env()?),
            Backend::Remote(r) if r.world.closed() => Err(closed_err()),
            Backend::Remote(r) => Ok(r.world.last()),
        }
    }

    fn num_envs(&self) -> PyResult<usize> {
        Ok(self.view()?.num_envs())
    }

    /// The configuration of env `i`.
    fn config(&self, i: usize) -> PyResult<&Config> {
        let n = self.num_envs()?;
        if i >= n {
            return Err(PyValueError::new_err(format!(
                "index: {i} is out of range for {n} envs"
            )));
        }
        Ok(match self {
            Backend::Local(l) => l.env()?.config(i),
            Backend::Remote(r) => r.world.config(i),
        })
    }

    /// The in-process batch, for what needs its state (`what` names the call).
    fn local(&mut self, what: &str) -> PyResult<&mut Local> {
        match self {
            Backend::Local(l) => Ok(l),
            Backend::Remote(_) => Err(not_served(what)),
        }
    }

    fn obs_array<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let v = self.view()?;
        let (n, obs) = (v.num_envs(), v.observations());
        let d = obs.len() / n.max(1);
        let a = Array2::from_shape_vec((n, d), obs.to_vec())
            .map_err(|e| PyRuntimeError::new_err(format!("observation: {e}")))?;
        Ok(a.into_pyarray(py))
    }

    /// Steps every env with `a` (n × 2, row-major).
    fn step(&mut self, py: Python<'_>, a: Vec<f64>) -> PyResult<()> {
        match self {
            Backend::Local(l) => l.call(py, move |env| env.step(&a)),
            Backend::Remote(r) => {
                let world = &mut r.world;
                py.detach(|| world.step(a, &mut python_signals))
                    .map_err(client_err)
            }
        }
    }
}

/// The environments of `configs` and `index`, as [`CoreBatch::new`] reads them: at most
/// `MAX_ENVS`.
fn env_index(configs: &[String], index: Option<PyReadonlyArray1<'_, u32>>) -> PyResult<Vec<u32>> {
    let n = index
        .as_ref()
        .map_or(configs.len(), |ix| ix.as_array().len());
    if n > MAX_ENVS {
        return Err(PyValueError::new_err(format!(
            "num_envs: {n} envs is more than the limit of {MAX_ENVS}"
        )));
    }
    Ok(match index {
        Some(ix) => ix.as_array().iter().copied().collect(),
        None => (0..configs.len() as u32).collect(),
    })
}

#[pymethods]
impl CoreBatch {
    /// `configs`: JSON texts (complete configurations, or overrides of the preset named by
    /// their `preset` key): one per env, or, with `index`, the distinct ones, env i using
    /// `configs[index[i]]` (no copy per env). `autoreset_mode`: "next_step", "same_step" or
    /// "disabled". `num_threads`: 0 = one per core, 1 = the calling thread, at most
    /// `MAX_THREADS`. At most `MAX_ENVS` envs. `owner`: the front end's class name, which
    /// errors name (default `CoreBatch`).
    ///
    /// With `address` (`HOST:PORT`, or `https://HOST:PORT` for TLS with the CA certificate
    /// file `tls_ca`) the batch is a world created and joined on the finstab server there.
    /// `token`: the server's token. `per_step`: request the per-step info signals too.
    /// `timeout_s`: how long to wait for an answer, s (0 < `timeout_s` ≤ 1e9; default 60).
    /// `num_threads` is then only recorded (the server decides).
    #[new]
    #[pyo3(signature = (configs, autoreset_mode="next_step", num_threads=None, index=None, *, owner="CoreBatch", address=None, token=None, per_step=true, tls_ca=None, timeout_s=60.0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        configs: Vec<String>,
        autoreset_mode: &str,
        num_threads: Option<&Bound<'_, PyAny>>,
        index: Option<PyReadonlyArray1<'_, u32>>,
        owner: &str,
        address: Option<String>,
        token: Option<String>,
        per_step: bool,
        tls_ca: Option<String>,
        timeout_s: f64,
    ) -> PyResult<Self> {
        let mode = AutoresetMode::parse(autoreset_mode).map_err(env_err)?;
        let threads = match num_threads {
            Some(t) => int_arg(t, "num_threads", 0, MAX_THREADS as i128)? as usize,
            None => 0,
        };
        let Some(address) = address else {
            let index = env_index(&configs, index)?;
            let cfgs = parse_configs(&configs)?;
            let env = unguarded_call(py, "core", || {
                let mut env =
                    BatchEnv::with_shared_configs(&cfgs, &index, mode, threads).map_err(env_err)?;
                // Residual control's reference controller, computed in Rust inside each step.
                finstab_baselines::residual::attach(&mut env).map_err(env_err)?;
                Ok(env)
            })?;
            return Ok(CoreBatch::local(owner, Some(env)));
        };
        let connect = Connect {
            address,
            token,
            tls_ca,
            timeout_s,
        };
        connect.check_timeout().map_err(client_err)?;
        let index = env_index(&configs, index)?;
        let cfgs = parse_configs(&configs)?;
        let world = py
            .detach(|| World::create(&connect, cfgs, index, mode, per_step, &mut python_signals))
            .map_err(client_err)?;
        let remote = Remote {
            world,
            num_threads: threads,
        };
        Ok(CoreBatch {
            state: Exclusive::new(owner, "env", Backend::Remote(remote)),
        })
    }

    /// The server's address, or None for a batch in this process.
    #[getter]
    fn address(&self) -> PyResult<Option<String>> {
        Ok(match &*self.lock()? {
            Backend::Local(_) => None,
            Backend::Remote(r) => Some(r.world.address().to_string()),
        })
    }

    /// The world's name on the server, or None for a batch in this process.
    #[getter]
    fn world_name(&self) -> PyResult<Option<String>> {
        Ok(match &*self.lock()? {
            Backend::Local(_) => None,
            Backend::Remote(r) => Some(r.world.name().to_string()),
        })
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        self.lock()?.num_envs()
    }

    /// Truncation length, steps.
    #[getter]
    fn max_episode_steps(&self) -> PyResult<u64> {
        Ok(match &*self.lock()? {
            Backend::Local(l) => l.env()?.max_episode_steps(),
            Backend::Remote(r) => r.world.config(0).episode_steps(),
        })
    }

    /// The autoreset mode ("next_step", "same_step" or "disabled").
    #[getter]
    fn autoreset_mode(&self) -> PyResult<&'static str> {
        Ok(match &*self.lock()? {
            Backend::Local(l) => l.env()?.autoreset_mode().name(),
            Backend::Remote(r) => r.world.autoreset_mode().name(),
        })
    }

    /// Worker threads (on a server: the threads asked for; the server decides).
    #[getter]
    fn num_threads(&self) -> PyResult<usize> {
        Ok(match &*self.lock()? {
            Backend::Local(l) => l.env()?.num_threads(),
            Backend::Remote(r) => r.num_threads,
        })
    }

    /// Sets the worker threads (0 = one per core, at most `MAX_THREADS`). Results do not
    /// depend on it. On a server it is only recorded.
    #[setter]
    fn set_num_threads(&self, py: Python<'_>, n: &Bound<'_, PyAny>) -> PyResult<()> {
        let mut st = self.lock()?;
        let n = int_arg(n, "num_threads", 0, MAX_THREADS as i128)? as usize;
        match &mut *st {
            Backend::Local(l) => l.call(py, move |env| env.set_num_threads(n)),
            Backend::Remote(r) => {
                r.num_threads = n;
                Ok(())
            }
        }
    }

    /// Whether `close` was called.
    #[getter]
    fn closed(&self) -> PyResult<bool> {
        Ok(match &*self.lock()? {
            Backend::Local(l) => l.env.is_none(),
            Backend::Remote(r) => r.world.closed(),
        })
    }

    /// Frees the batch (its memory and threads; on a server, destroys the world and closes
    /// the stream, waiting at most 2 s for the server, which frees the world anyway). Every
    /// later call but `close` and `closed` raises; closing twice is fine. Only an interrupt
    /// (Ctrl-C) is raised.
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        match &mut *self.lock()? {
            Backend::Local(l) => {
                l.env = None;
                l.renderers.clear();
                Ok(())
            }
            Backend::Remote(r) => {
                let world = &mut r.world;
                py.detach(|| world.close(&mut python_signals))
            }
        }
    }

    /// Frees the renderers kept between `render` calls (their frame buffers); the batch
    /// stays usable and the next `render` makes new ones.
    fn release_renderers(&self) -> PyResult<()> {
        if let Backend::Local(l) = &mut *self.lock()? {
            l.renderers = Vec::new();
        }
        Ok(())
    }

    /// Names of the observation entries (`OBS_NAMES`, then the sensors' history and
    /// preview entries if the config has them).
    fn observation_names(&self) -> PyResult<Vec<String>> {
        Ok(finstab_core::observation_names(self.lock()?.config(0)?))
    }

    /// `(low, high)` bounds of one observation, float32.
    #[allow(clippy::type_complexity)]
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>)> {
        let (lo, hi) = finstab_core::observation_bounds(self.lock()?.config(0)?);
        Ok((PyArray1::from_slice(py, &lo), PyArray1::from_slice(py, &hi)))
    }

    /// The complete configuration of env `index` as JSON text.
    fn config_json(&self, index: usize) -> PyResult<String> {
        Ok(self.lock()?.config(index)?.to_value().to_string())
    }

    /// Resets every env, or those selected by `mask` (bool array of length num_envs).
    /// `seed`: None (continue each env's stream), an int (env i gets seed + i) or a list of
    /// int-or-None. Returns the observations of all envs, shape (num_envs, obs_dim), float32.
    /// On a server: a Reset of the world, then its first step.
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
        match &mut *st {
            Backend::Local(l) => l.call(py, move |env| env.reset(seeds.core(), mask.as_deref()))?,
            Backend::Remote(r) => {
                let (world, seeds) = (&mut r.world, seeds.client());
                py.detach(|| world.reset(&seeds, mask, &mut python_signals))
                    .map_err(client_err)?
            }
        }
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
        let n = st.num_envs()?;
        let a = actions.values(&[n, ACT_DIM], "actions")?;
        st.step(py, a)?;
        let obs = st.obs_array(py)?;
        let v = st.view()?;
        // One pass over the envs for the three outputs.
        let mut r = vec![0.0f64; n];
        let mut te = vec![false; n];
        let mut tr = vec![false; n];
        for i in 0..n {
            r[i] = v.reward(i);
            te[i] = v.terminated(i);
            tr[i] = v.truncated(i);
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
        if st.num_envs()? != 1 {
            return Err(PyValueError::new_err(
                "step_single: the batch has more than one env",
            ));
        }
        let a = action.values(&[ACT_DIM], "action")?;
        st.step(py, a)?;
        let v = st.view()?;
        let obs = PyArray1::from_slice(py, v.observations());
        let info = step_info_dict(py, &v.info(0))?;
        Ok((obs, v.reward(0), v.terminated(0), v.truncated(0), info))
    }

    /// Whether each env was reset by the last call, bool array (num_envs,).
    fn was_reset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let st = self.lock()?;
        let v = st.view()?;
        let a: Array1<bool> = (0..v.num_envs()).map(|i| v.was_reset(i)).collect();
        Ok(a.into_pyarray(py))
    }

    /// Whether each env has ended and awaits a reset, bool array (num_envs,).
    fn needs_reset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let st = self.lock()?;
        let v = st.view()?;
        let a: Array1<bool> = (0..v.num_envs()).map(|i| v.needs_reset(i)).collect();
        Ok(a.into_pyarray(py))
    }

    /// The info dict of env `index` for the last call (Python scalars and small arrays).
    fn env_info<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        let st = self.lock()?;
        st.config(index)?;
        step_info_dict(py, &st.view()?.info(index))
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
        st.config(index)?;
        match st.view()?.final_step(index) {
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
        let sel: Option<Vec<bool>> = mask.map(|m| m.as_array().iter().copied().collect());
        batch_vector_info(py, st.view()?, sel.as_deref(), per_step)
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
        let st = st.local("render")?;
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
        let mut st = self.lock()?;
        st.config(index)?;
        let env = st.local("episode_params")?.env()?;
        record_dict(py, env.episode_params(index), params_schema(py))
    }

    /// The current or next encounter of env `index` as a dict, or None.
    fn encounter<'py>(
        &self,
        py: Python<'py>,
        index: usize,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        let mut st = self.lock()?;
        st.config(index)?;
        let Some(e) = st.local("encounter")?.env()?.encounter(index) else {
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
        let mut st = self.lock()?;
        let st = st.local("get_state")?;
        st.guard.check()?;
        let env = st.env()?;
        let snap = unguarded_call(py, "core", || Ok(env.snapshot()))?;
        Ok(CoreState { snap })
    }

    /// Restores a snapshot of `get_state` (of this batch or one with the same number of
    /// envs, configs and autoreset mode, here or in another process; ValueError naming what
    /// differs, and no change, otherwise).
    fn set_state(&self, py: Python<'_>, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let mut st = self.lock()?;
        let st = st.local("set_state")?;
        let state = state.cast::<CoreState>().map_err(|_| {
            PyTypeError::new_err(format!(
                "state: expected a CoreState from get_state(), got {}",
                type_name(state)
            ))
        })?;
        let src = &state.get().snap;
        st.call(py, move |env| env.restore(src))
    }

    /// A full copy (`copy.copy` and `copy.deepcopy` both give one): the same state, its own
    /// memory and threads (a closed batch's copy is closed). Not served on a server (a copy
    /// would need the world's state).
    fn __copy__(&self, py: Python<'_>) -> PyResult<CoreBatch> {
        let mut st = self.lock()?;
        let st = st.local("copy")?;
        st.guard.check()?;
        let owner = self.state.owner();
        let Some(env) = st.env.as_ref() else {
            return Ok(CoreBatch::local(owner, None));
        };
        let copy = unguarded_call(py, "core", || env.try_clone().map_err(env_err))?;
        Ok(CoreBatch::local(owner, Some(copy)))
    }

    /// See `__copy__`.
    fn __deepcopy__(&self, py: Python<'_>, _memo: &Bound<'_, PyAny>) -> PyResult<CoreBatch> {
        self.__copy__(py)
    }

    /// Test hook: panics inside the core's guard (to check that a panic becomes a Python
    /// exception and poisons the batch).
    fn _panic_for_tests(&self, py: Python<'_>) -> PyResult<()> {
        let mut st = self.lock()?;
        st.local("_panic_for_tests")?
            .call(py, |_| -> Result<(), EnvError> {
                panic!("deliberate test panic")
            })
    }

    /// Test hook: makes env `index`'s state non-finite (its next step fails as a blown-up
    /// integration would).
    fn _corrupt_for_tests(&self, py: Python<'_>, index: usize) -> PyResult<()> {
        let mut st = self.lock()?;
        st.config(index)?;
        st.local("_corrupt_for_tests")?.call(py, move |env| {
            env.corrupt_state_for_tests(index);
            Ok(())
        })
    }
}

/// `RemoteBatch(address, configs, ...)`: a [`CoreBatch`] in a world on the server at
/// `address` (the earlier class's signature, kept for its callers).
#[pyfunction]
#[pyo3(name = "RemoteBatch", signature = (address, configs, autoreset_mode="next_step", index=None, token=None, per_step=true, num_threads=None, tls_ca=None, timeout_s=60.0, *, owner="RemoteBatch"))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn remote_batch(
    py: Python<'_>,
    address: String,
    configs: Vec<String>,
    autoreset_mode: &str,
    index: Option<PyReadonlyArray1<'_, u32>>,
    token: Option<String>,
    per_step: bool,
    num_threads: Option<&Bound<'_, PyAny>>,
    tls_ca: Option<String>,
    timeout_s: f64,
    owner: &str,
) -> PyResult<CoreBatch> {
    CoreBatch::new(
        py,
        configs,
        autoreset_mode,
        num_threads,
        index,
        owner,
        Some(address),
        token,
        per_step,
        tls_ca,
        timeout_s,
    )
}
