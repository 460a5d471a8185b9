//! `Server`: a finstab server run inside this process (`python -m finstab serve`, and the
//! tests), the GIL released while it serves.

use std::time::Duration;

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A finstab server running inside this process (`python -m finstab serve`, and the
/// tests): it serves on threads of its own; `serve_forever` waits with the GIL released.
#[pyclass(module = "finstab._core")]
pub(crate) struct Server {
    running: Option<finstab_server::Running>,
    /// The process that started it (after `os.fork()` the child has no serving thread).
    pid: u32,
}

impl Drop for Server {
    fn drop(&mut self) {
        if std::process::id() != self.pid {
            // A forked child: the serving thread and its sockets are the parent's; joining
            // a thread that is not in this process would hang.
            std::mem::forget(self.running.take());
        }
    }
}

impl Server {
    fn in_this_process(&self) -> PyResult<()> {
        if std::process::id() != self.pid {
            return Err(PyRuntimeError::new_err(format!(
                "this server runs in process {} (it was started before os.fork()): a forked \
                 child cannot use or stop it",
                self.pid
            )));
        }
        Ok(())
    }
}

fn server_err(e: finstab_server::ServerError) -> PyErr {
    use finstab_server::ServerError as E;
    let msg = e.to_string();
    match e {
        E::Invalid { .. } => PyValueError::new_err(msg),
        E::Bind { .. } | E::File { .. } => PyOSError::new_err(msg),
        E::Transport(_) => PyRuntimeError::new_err(msg),
    }
}

/// Every server setting as declared (`finstab_server::config::settings_json`), as JSON text:
/// what `python -m finstab serve` makes its flags from.
#[pyfunction]
pub(crate) fn server_settings_json() -> String {
    finstab_server::config::settings_json().to_string()
}

#[pymethods]
impl Server {
    /// Starts a server (the settings are `ServerConfig`'s fields, read by their declared
    /// types; None = the default) and returns once it listens.
    #[new]
    #[pyo3(signature = (**settings))]
    fn new(py: Python<'_>, settings: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let mut map = serde_json::Map::new();
        for (k, v) in settings.into_iter().flatten() {
            let name: String = k.extract()?;
            if v.is_none() {
                continue;
            }
            let Some(s) = finstab_server::config::settings()
                .iter()
                .find(|s| s.path == name)
            else {
                let known: Vec<&str> = finstab_server::config::settings()
                    .iter()
                    .map(|s| s.path.as_str())
                    .collect();
                return Err(PyTypeError::new_err(format!(
                    "unexpected keyword {name:?}; the settings are {}",
                    known.join(", ")
                )));
            };
            let type_name = || {
                v.get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            };
            let value = match s.kind.as_str() {
                // Each number is read naming its keyword; the ranges are the server's own
                // checks (which name the command-line flag).
                "integer" => serde_json::Value::from(crate::args::int_arg(
                    &v,
                    &name,
                    0,
                    i128::from(u32::MAX) << 16,
                )? as u64),
                "number" => {
                    if v.is_instance_of::<pyo3::types::PyBool>() {
                        return Err(PyTypeError::new_err(format!(
                            "{name}: expected a number, got a bool"
                        )));
                    }
                    let x: f64 = v.extract().map_err(|_| {
                        PyTypeError::new_err(format!(
                            "{name}: expected a number, got {}",
                            type_name()
                        ))
                    })?;
                    serde_json::Number::from_f64(x)
                        .map_or(serde_json::Value::Null, serde_json::Value::Number)
                }
                "boolean" => serde_json::Value::from(v.extract::<bool>().map_err(|_| {
                    PyTypeError::new_err(format!("{name}: expected a bool, got {}", type_name()))
                })?),
                _ => {
                    let path: std::path::PathBuf = v.extract().map_err(|_| {
                        PyTypeError::new_err(format!(
                            "{name}: expected a str or a path, got {}",
                            type_name()
                        ))
                    })?;
                    let text = path.to_str().ok_or_else(|| {
                        PyValueError::new_err(format!("{name}: {path:?} is not valid UTF-8"))
                    })?;
                    serde_json::Value::from(text)
                }
            };
            map.insert(name, value);
        }
        let cfg = finstab_server::ServerConfig::from_value(&serde_json::Value::Object(map))
            .map_err(server_err)?;
        let running = py
            .detach(|| finstab_server::start(cfg))
            .map_err(server_err)?;
        Ok(Server {
            running: Some(running),
            pid: std::process::id(),
        })
    }

    /// The address it listens on, as HOST:PORT (with port 0 asked, the port it got).
    #[getter]
    fn address(&self) -> PyResult<String> {
        self.running
            .as_ref()
            .map(|r| r.local_addr.to_string())
            .ok_or_else(|| PyRuntimeError::new_err("the server is shut down"))
    }

    /// Counts (every field of `finstab_server::service::Stats`, by name): worlds, envs,
    /// connections (streams open), unauthenticated (streams refused for their token),
    /// streams_refused (at `max_streams`), builds_running, sockets (TCP connections open),
    /// sockets_cap, sockets_refused (at `max_connections`), sockets_refused_per_peer (at
    /// `max_connections_per_peer`), handshakes_timed_out.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self
            .running
            .as_ref()
            .ok_or_else(|| PyRuntimeError::new_err("the server is shut down"))?
            .stats();
        let d = PyDict::new(py);
        if let Ok(serde_json::Value::Object(fields)) = serde_json::to_value(s) {
            for (k, v) in fields {
                d.set_item(k, v.as_u64().unwrap_or(0))?;
            }
        }
        Ok(d)
    }

    /// Whether it serves.
    #[getter]
    fn serving(&self) -> bool {
        self.running.as_ref().is_some_and(|r| r.is_serving())
    }

    /// Stops it gracefully (open streams end, worlds are freed); twice is fine.
    fn shutdown(&mut self, py: Python<'_>) -> PyResult<()> {
        self.in_this_process()?;
        match self.running.take() {
            Some(mut r) => py.detach(|| r.shutdown()).map_err(server_err),
            None => Ok(()),
        }
    }

    /// Serves until a signal (Ctrl-C → KeyboardInterrupt, or whatever a Python signal
    /// handler raises), then shuts down and re-raises it. The GIL is released in between
    /// the signal checks (every 50 ms).
    fn serve_forever(&mut self, py: Python<'_>) -> PyResult<()> {
        loop {
            let serving = self.serving();
            if !serving {
                return self.shutdown(py);
            }
            py.detach(|| std::thread::sleep(Duration::from_millis(50)));
            if let Err(e) = py.check_signals() {
                self.shutdown(py)?;
                return Err(e);
            }
        }
    }

    /// The server itself (`with Server(...) as s:`).
    fn __enter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    /// Shuts the server down at the end of a `with` block.
    fn __exit__(
        &mut self,
        py: Python<'_>,
        _t: &Bound<'_, PyAny>,
        _v: &Bound<'_, PyAny>,
        _tb: &Bound<'_, PyAny>,
    ) -> PyResult<bool> {
        self.shutdown(py)?;
        Ok(false)
    }
}
