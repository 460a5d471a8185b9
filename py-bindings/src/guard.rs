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

use std::panic::{catch_unwind, AssertUnwindSafe};

use pyo3::exceptions::{PyMemoryError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use finstab_baselines::bound::BoundError;
use finstab_baselines::GainsError;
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
        | EnvError::IncompatibleState(_) => PyValueError::new_err(msg),
        EnvError::NonFiniteState { .. } | EnvError::ThreadPool(_) => PyRuntimeError::new_err(msg),
        EnvError::OutOfMemory { .. } => PyMemoryError::new_err(msg),
    }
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
            Err(p) => {
                let msg = panic_message(p);
                self.poisoned = Some(msg.clone());
                Err(PyRuntimeError::new_err(format!(
                    "internal error in the finstab {what}: {msg}"
                )))
            }
        }
    }
}
