//! The edge between Python and the core: every call into Rust runs here, with the GIL
//! released, under `catch_unwind`, and every error of the core becomes the Python exception
//! its variant calls for.
//!
//! - Bad values, shapes, lengths, configs and gains: `ValueError` with the core's message,
//!   which names the field or argument. Wrong Python types: `TypeError` (pyo3's conversions
//!   and the bindings' own checks).
//! - Memory that an argument's size asks for and that cannot be allocated: `MemoryError`
//!   naming the argument (sizes are also checked against documented limits first).
//! - A state that became non-finite (the physics blew up), a thread pool that could not be
//!   created, or a panic (a bug): `RuntimeError`. A panic also **poisons** the object it
//!   happened in (a batch, a policy): every later call that would change it (`reset` and
//!   `step` included) or draw it raises; create a new one. Reading its last outputs still
//!   works.
//!
//! Two more edges of the process around a call:
//!
//! - **Threads** ([`Exclusive`]): an object's state sits behind a lock that is only ever
//!   *tried*. A call from a second Python thread while one runs (with the GIL released) gets
//!   a `RuntimeError` naming the object and the concurrent use, at once and without any
//!   change; it never waits (no deadlock with the GIL) and never sees a half-done state.
//! - **Signals** ([`Guard::call_interruptible`]): a long call (a closed loop, a bound's or
//!   MPC's solve) runs on a helper thread while the calling thread waits, running Python's
//!   signal handlers every [`SIGNAL_POLL`]. When one raises (`KeyboardInterrupt` on Ctrl-C)
//!   the work is cancelled ([`finstab_baselines::Cancel`]), waited for (it stops within
//!   ~0.1 s) and the handler's exception is raised.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Mutex, MutexGuard, TryLockError};
use std::time::Duration;

use pyo3::exceptions::{PyKeyboardInterrupt, PyMemoryError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use finstab_baselines::bound::BoundError;
use finstab_baselines::{Cancel, GainsError};
use finstab_core::{ConfigError, EnvError};

/// The exception for an error of the core. Exhaustive on purpose: a new variant must be
/// given its exception here.
pub(crate) fn env_err(e: EnvError) -> PyErr {
    let msg = e.to_string();
    match e {
        EnvError::Config(_)
        | EnvError::Length { .. }
        | EnvError::NonFiniteAction { .. }
        | EnvError::NotReset
        | EnvError::EpisodeEnded { .. }
        | EnvError::EmptyMask
        | EnvError::IncompatibleConfig { .. }
        | EnvError::InvalidArgument { .. }
        | EnvError::IndexOutOfRange { .. }
        | EnvError::RenderBeforeReset
        | EnvError::IncompatibleState(_)
        | EnvError::State(_) => PyValueError::new_err(msg),
        EnvError::NonFiniteState { .. } | EnvError::ThreadPool(_) => PyRuntimeError::new_err(msg),
        EnvError::OutOfMemory { .. } => PyMemoryError::new_err(msg),
        // Only a cancelled call returns it, and that call raises the signal handler's
        // exception instead (see `Guard::call_interruptible`).
        EnvError::Interrupted => PyKeyboardInterrupt::new_err(msg),
    }
}

/// The exception for a refusal of the server (`google.rpc.Status`, its message after
/// `server: `).
pub(crate) fn status_err(code: i32, message: &str) -> PyErr {
    use pyo3::exceptions::{
        PyConnectionError, PyLookupError, PyNotImplementedError, PyPermissionError, PyTimeoutError,
    };
    let msg = format!("server: {message}");
    match code {
        3 | 9 | 11 => PyValueError::new_err(msg), // INVALID_ARGUMENT, FAILED_PRECONDITION, OUT_OF_RANGE
        5 => PyLookupError::new_err(msg),         // NOT_FOUND
        7 | 16 => PyPermissionError::new_err(msg), // PERMISSION_DENIED, UNAUTHENTICATED
        8 => PyValueError::new_err(msg),          // RESOURCE_EXHAUSTED: names the limit
        4 => PyTimeoutError::new_err(msg),        // DEADLINE_EXCEEDED
        12 => PyNotImplementedError::new_err(msg), // UNIMPLEMENTED
        14 | 1 => PyConnectionError::new_err(msg), // UNAVAILABLE, CANCELLED
        _ => PyRuntimeError::new_err(msg),
    }
}

/// The exception for an error of a client of the server (a batch in a world there): the
/// kind its variant names. Exhaustive on purpose, as [`env_err`].
pub(crate) fn client_err(e: finstab_server::client::ClientError<PyErr>) -> PyErr {
    use finstab_server::client::ClientError as E;
    use pyo3::exceptions::{PyConnectionError, PyOSError, PyTimeoutError};
    match e {
        E::Interrupted(e) => e,
        E::Refused { code, message } => status_err(code, &message),
        E::Value(m) => PyValueError::new_err(m),
        E::Os(m) => PyOSError::new_err(m),
        E::Connection(m) => PyConnectionError::new_err(m),
        E::Timeout(m) => PyTimeoutError::new_err(m),
        E::Runtime(m) => PyRuntimeError::new_err(m),
        E::Env(e) => env_err(e),
    }
}

/// Python's signal handlers, run from a wait with the GIL released (a client's check):
/// the handler's exception (`KeyboardInterrupt` on Ctrl-C). While the interpreter
/// finalizes (a batch closed by the garbage collector at exit) there are none to run.
pub(crate) fn python_signals() -> PyResult<()> {
    Python::try_attach(|py| py.check_signals()).unwrap_or(Ok(()))
}

/// The exception for a configuration error (always a `ValueError` naming the key).
pub(crate) fn config_err(e: ConfigError) -> PyErr {
    match e {
        ConfigError::Parse { .. }
        | ConfigError::UnknownField { .. }
        | ConfigError::Invalid { .. }
        | ConfigError::UnknownPreset { .. }
        | ConfigError::Io { .. } => PyValueError::new_err(e.to_string()),
    }
}

/// The exception for an error of the clairvoyant bound: its recording or replay (the core's
/// mapping), its options (`ValueError`), a bad argument (`ValueError`), a QP solver failure
/// (`RuntimeError`).
pub(crate) fn bound_err(e: BoundError) -> PyErr {
    match e {
        BoundError::Env(e) => env_err(e),
        BoundError::Options(g) => gains_err(g),
        BoundError::InvalidArgument { .. } => PyValueError::new_err(e.to_string()),
        BoundError::Solver { .. } => PyRuntimeError::new_err(e.to_string()),
    }
}

/// The exception for a refused gain set (a `ValueError` naming the gain).
pub(crate) fn gains_err(e: GainsError) -> PyErr {
    match e {
        GainsError::UnknownSet { .. }
        | GainsError::UnknownKey { .. }
        | GainsError::OutOfRange { .. } => PyValueError::new_err(e.to_string()),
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

/// Runs `f` without the GIL and catches a panic, turning it into a `RuntimeError` that
/// says it happened in `what`. Use [`Guard`] for objects that must be poisoned by a panic.
pub(crate) fn unguarded_call<T: Send>(
    py: Python<'_>,
    what: &str,
    f: impl FnOnce() -> PyResult<T> + Send,
) -> PyResult<T> {
    match py.detach(|| catch_unwind(AssertUnwindSafe(f))) {
        Ok(r) => r,
        Err(p) => Err(PyRuntimeError::new_err(format!(
            "internal error in the finstab {what}: {}",
            panic_message(p)
        ))),
    }
}

/// How often a waiting [`Guard::call_interruptible`] runs Python's signal handlers.
pub(crate) const SIGNAL_POLL: Duration = Duration::from_millis(50);

/// Stack of the helper thread of an interruptible call, bytes (the size of a main thread's
/// on Linux: the work ran on the calling thread before).
const HELPER_STACK_BYTES: usize = 8 << 20;

/// How an interruptible call ended early.
pub(crate) enum Stop {
    /// It failed: the exception of its error (or of a panic).
    Failed(PyErr),
    /// A signal handler raised this exception while it ran (`KeyboardInterrupt` on
    /// Ctrl-C); the work was cancelled and its results dropped.
    Interrupted(PyErr),
}

impl From<Stop> for PyErr {
    fn from(s: Stop) -> PyErr {
        match s {
            Stop::Failed(e) | Stop::Interrupted(e) => e,
        }
    }
}

/// Runs `f` on a helper thread while this thread waits with the GIL released, re-attaching
/// every [`SIGNAL_POLL`] to run Python's signal handlers (they run on the main thread only;
/// on another thread this just waits). When a handler raises, the token given to `f` is
/// cancelled and `f` is waited for. Returns `f`'s outcome (a panic caught) and the handler's
/// exception, if one raised.
fn run_interruptible<T: Send>(
    py: Python<'_>,
    f: impl FnOnce(&Cancel) -> T + Send,
) -> PyResult<(std::thread::Result<T>, Option<PyErr>)> {
    let cancel = Cancel::new();
    let waiter = std::thread::current();
    std::thread::scope(|scope| {
        let token = &cancel;
        let job = move || {
            let r = catch_unwind(AssertUnwindSafe(|| f(token)));
            waiter.unpark();
            r
        };
        let handle = std::thread::Builder::new()
            .name("finstab-call".into())
            .stack_size(HELPER_STACK_BYTES)
            .spawn_scoped(scope, job)
            .map_err(|e| {
                PyRuntimeError::new_err(format!("cannot start the thread of a long call: {e}"))
            })?;
        let join =
            |h: std::thread::ScopedJoinHandle<'_, std::thread::Result<T>>| h.join().and_then(|r| r);
        loop {
            // A spurious wake-up only costs one more look.
            py.detach(|| std::thread::park_timeout(SIGNAL_POLL));
            if handle.is_finished() {
                return Ok((join(handle), None));
            }
            if let Err(e) = py.check_signals() {
                cancel.cancel();
                let outcome = py.detach(|| join(handle));
                return Ok((outcome, Some(e)));
            }
        }
    })
}

/// An object's state behind a lock that is only ever tried (see the [module docs](self)):
/// [`Exclusive::lock`] gives it, or, while another thread is inside one of the object's
/// calls, the `RuntimeError` that names the object and the concurrent use.
///
/// Usage: a `#[pyclass(frozen)]` holding an `Exclusive<State>`; every method starts with
/// `let mut st = self.state.lock()?;` and keeps `st` for the whole call, the parts without
/// the GIL included.
pub(crate) struct Exclusive<T> {
    /// The class the user sees, e.g. `FinStabVectorEnv`.
    owner: String,
    /// What it is, e.g. `env`, `policy`.
    noun: &'static str,
    state: Mutex<T>,
}

impl<T> Exclusive<T> {
    /// `state`, owned by an object the user knows as `owner`, an `noun` (`env`, `policy`).
    pub fn new(owner: impl Into<String>, noun: &'static str, state: T) -> Self {
        Exclusive {
            owner: owner.into(),
            noun,
            state: Mutex::new(state),
        }
    }

    /// The state, or the error of a concurrent use (never a wait). A panic that unwound
    /// while the state was held does not lock it out: the [`Guard`] inside decides.
    pub fn lock(&self) -> PyResult<MutexGuard<'_, T>> {
        match self.state.try_lock() {
            Ok(g) => Ok(g),
            Err(TryLockError::Poisoned(p)) => Ok(p.into_inner()),
            Err(TryLockError::WouldBlock) => Err(self.busy_error()),
        }
    }

    /// The name of the class the user sees.
    pub fn owner(&self) -> &str {
        &self.owner
    }

    /// The `RuntimeError` of a call made while another thread is inside one.
    pub fn busy_error(&self) -> PyErr {
        let a = if self.noun.starts_with(['a', 'e', 'i', 'o', 'u']) {
            "an"
        } else {
            "a"
        };
        PyRuntimeError::new_err(format!(
            "{}: already in use by another thread (one of its calls is still running); {a} {} \
             must not be used from two threads at once: give each thread its own {}, or \
             serialise the calls with a lock",
            self.owner, self.noun, self.noun
        ))
    }
}

/// The poison flag of one Python-visible object and the guarded calls into it.
#[derive(Debug, Default)]
pub(crate) struct Guard {
    poisoned: Option<String>,
}

impl Guard {
    /// Refuses calls once a panic has poisoned the object.
    pub fn check(&self) -> PyResult<()> {
        match &self.poisoned {
            Some(p) => Err(PyRuntimeError::new_err(format!(
                "this object is unusable after an internal error ({p}); create a new one"
            ))),
            None => Ok(()),
        }
    }

    /// Runs `f` (refused when poisoned) without the GIL; a panic poisons the object and
    /// becomes a `RuntimeError`, an error of `f` the exception it maps to.
    pub fn call<T: Send, E: Send>(
        &mut self,
        py: Python<'_>,
        what: &str,
        map_err: impl FnOnce(E) -> PyErr,
        f: impl FnOnce() -> Result<T, E> + Send,
    ) -> PyResult<T> {
        self.check()?;
        match py.detach(|| catch_unwind(AssertUnwindSafe(f))) {
            Ok(r) => r.map_err(map_err),
            Err(p) => Err(self.poison(what, p)),
        }
    }

    /// Poisons the object with the panic `p` that happened in `what`; returns its error.
    fn poison(&mut self, what: &str, p: Box<dyn std::any::Any + Send>) -> PyErr {
        let msg = panic_message(p);
        self.poisoned = Some(msg.clone());
        PyRuntimeError::new_err(format!("internal error in the finstab {what}: {msg}"))
    }

    /// [`Guard::call`] for a long call that Ctrl-C must stop: `f` runs on a helper thread
    /// with a cancellation token while this thread runs Python's signal handlers every
    /// [`SIGNAL_POLL`]; when one raises, `f` is cancelled and waited for, and the result is
    /// [`Stop::Interrupted`] with the handler's exception (whatever `f` returned). A panic
    /// poisons the object as in [`Guard::call`]. Costs a thread start (~50 µs): only for
    /// calls that can run for long.
    pub fn call_interruptible<T: Send, E: Send>(
        &mut self,
        py: Python<'_>,
        what: &str,
        map_err: impl FnOnce(E) -> PyErr,
        f: impl FnOnce(&Cancel) -> Result<T, E> + Send,
    ) -> Result<T, Stop> {
        self.check().map_err(Stop::Failed)?;
        let (outcome, interrupt) = run_interruptible(py, f).map_err(Stop::Failed)?;
        let result = match outcome {
            Ok(r) => r.map_err(map_err),
            Err(p) => Err(self.poison(what, p)),
        };
        match interrupt {
            Some(e) => Err(Stop::Interrupted(e)),
            None => result.map_err(Stop::Failed),
        }
    }
}
