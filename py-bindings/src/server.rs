//! `Server`: a finstab server run inside this process (`python -m finstab serve`, and the
//! tests), the GIL released while it serves.

use std::time::Duration;

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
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

#[pymethods]
impl Server {
    /// Starts a server (the settings are `ServerConfig`'s fields; None = its default) and
    /// returns once it listens.
    #[new]
    #[pyo3(signature = (address=None, token_file=None, max_envs=None, max_worlds_per_connection=None, max_worlds=None, max_envs_total=None, max_message_bytes=None, max_config_bytes=None, max_in_flight=None, max_queued_answer_bytes=None, max_streams=None, idle_timeout_s=None, max_concurrent_builds=None, max_queued_builds=None, build_timeout_s=None, threads=None, tls_cert=None, tls_key=None, test_hooks=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        address: Option<String>,
        token_file: Option<std::path::PathBuf>,
        max_envs: Option<&Bound<'_, PyAny>>,
        max_worlds_per_connection: Option<&Bound<'_, PyAny>>,
        max_worlds: Option<&Bound<'_, PyAny>>,
        max_envs_total: Option<&Bound<'_, PyAny>>,
        max_message_bytes: Option<&Bound<'_, PyAny>>,
        max_config_bytes: Option<&Bound<'_, PyAny>>,
        max_in_flight: Option<&Bound<'_, PyAny>>,
        max_queued_answer_bytes: Option<&Bound<'_, PyAny>>,
        max_streams: Option<&Bound<'_, PyAny>>,
        idle_timeout_s: Option<&Bound<'_, PyAny>>,
        max_concurrent_builds: Option<&Bound<'_, PyAny>>,
        max_queued_builds: Option<&Bound<'_, PyAny>>,
        build_timeout_s: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
        tls_cert: Option<std::path::PathBuf>,
        tls_key: Option<std::path::PathBuf>,
        test_hooks: bool,
    ) -> PyResult<Self> {
        let d = finstab_server::ServerConfig::default();
        // Each number is read naming its keyword; the ranges are the server's own checks
        // (which name the command-line flag).
        let count = |v: Option<&Bound<'_, PyAny>>, name: &str, default: usize| -> PyResult<usize> {
            match v {
                None => Ok(default),
                Some(v) => {
                    Ok(crate::args::int_arg(v, name, 0, i128::from(u32::MAX) << 16)? as usize)
                }
            }
        };
        let seconds = |v: Option<&Bound<'_, PyAny>>, name: &str, default: f64| -> PyResult<f64> {
            match v {
                None => Ok(default),
                Some(v) if v.is_instance_of::<pyo3::types::PyBool>() => {
                    Err(pyo3::exceptions::PyTypeError::new_err(format!(
                        "{name}: expected seconds, got a bool"
                    )))
                }
                Some(v) => v.extract::<f64>().map_err(|_| {
                    pyo3::exceptions::PyTypeError::new_err(format!(
                        "{name}: expected a number of seconds, got {}",
                        v.get_type()
                            .name()
                            .map(|n| n.to_string())
                            .unwrap_or_default()
                    ))
                }),
            }
        };
        let cfg = finstab_server::ServerConfig {
            address: address.unwrap_or(d.address),
            token_file,
            max_envs: count(max_envs, "max_envs", d.max_envs)?,
            max_worlds_per_connection: count(
                max_worlds_per_connection,
                "max_worlds_per_connection",
                d.max_worlds_per_connection,
            )?,
            max_worlds: count(max_worlds, "max_worlds", d.max_worlds)?,
            max_envs_total: count(max_envs_total, "max_envs_total", d.max_envs_total)?,
            max_message_bytes: count(max_message_bytes, "max_message_bytes", d.max_message_bytes)?,
            max_config_bytes: count(max_config_bytes, "max_config_bytes", d.max_config_bytes)?,
            max_in_flight: count(max_in_flight, "max_in_flight", d.max_in_flight)?,
            max_queued_answer_bytes: count(
                max_queued_answer_bytes,
                "max_queued_answer_bytes",
                d.max_queued_answer_bytes,
            )?,
            max_streams: count(max_streams, "max_streams", d.max_streams)?,
            idle_timeout_s: seconds(idle_timeout_s, "idle_timeout_s", d.idle_timeout_s)?,
            max_concurrent_builds: count(
                max_concurrent_builds,
                "max_concurrent_builds",
                d.max_concurrent_builds,
            )?,
            max_queued_builds: count(max_queued_builds, "max_queued_builds", d.max_queued_builds)?,
            build_timeout_s: seconds(build_timeout_s, "build_timeout_s", d.build_timeout_s)?,
            threads: count(threads, "threads", d.threads)?,
            tls_cert,
            tls_key,
            test_hooks,
        };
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

    /// Counts: worlds, envs, connections (streams open), unauthenticated (streams refused
    /// for their token), streams_refused (at `max_streams`).
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self
            .running
            .as_ref()
            .ok_or_else(|| PyRuntimeError::new_err("the server is shut down"))?
            .stats();
        let d = PyDict::new(py);
        d.set_item("worlds", s.worlds)?;
        d.set_item("envs", s.envs)?;
        d.set_item("connections", s.connections)?;
        d.set_item("unauthenticated", s.unauthenticated)?;
        d.set_item("streams_refused", s.streams_refused)?;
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
