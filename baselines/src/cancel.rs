//! Cancelling long computations.
//!
//! A [`Cancel`] token is handed to the `*_cancellable` variants of the long calls: the closed
//! loops ([`crate::runner::evaluate_cancellable`], [`crate::runner::rollout_cancellable`]),
//! the bound's solves ([`crate::bound::Bound::prepare_cancellable`]) and the MPC
//! ([`crate::mpc::Mpc::prepare_cancellable`], its plans in
//! [`crate::Policy::act_cancellable`]). They check it between units of work of well under
//! 100 ms each: a step of the batch, an SQP iteration, an interior-point iteration of
//! Clarabel (its termination callback), one env's plan or recording. Once it is cancelled
//! they return [`EnvError::Interrupted`] (in [`crate::bound::BoundError::Env`] for the bound
//! and the MPC) and drop their partial results: what they would have changed is either left
//! as it was (a bound's or an MPC's prepared episodes) or documented at the function.
//!
//! The token is a shared flag, not a callback, so that Clarabel's `'static` termination
//! callback can hold a clone of it and any thread can set it (the Python bindings set it
//! from the thread that runs Python's signal handlers, on Ctrl-C). The plain functions
//! (without `_cancellable`) use [`Cancel::never`], which allocates nothing and is never set.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use finstab_core::EnvError;

/// A cancellation token: clones share one flag; [`Cancel::cancel`] on any of them stops
/// every computation that checks one (see the [module docs](self)).
#[derive(Clone, Debug)]
pub struct Cancel(Option<Arc<AtomicBool>>);

impl Default for Cancel {
    /// A token that can be cancelled ([`Cancel::new`]).
    fn default() -> Self {
        Cancel::new()
    }
}

impl Cancel {
    /// A token that can be cancelled, not cancelled yet.
    pub fn new() -> Self {
        Cancel(Some(Arc::new(AtomicBool::new(false))))
    }

    /// A token that is never cancelled ([`Cancel::cancel`] does nothing on it).
    pub const fn never() -> Self {
        Cancel(None)
    }

    /// Asks every computation checking this token (or a clone of it) to stop.
    pub fn cancel(&self) {
        if let Some(f) = &self.0 {
            f.store(true, Ordering::Relaxed);
        }
    }

    /// Whether [`Cancel::cancel`] was called.
    #[inline]
    pub fn is_cancelled(&self) -> bool {
        self.0.as_ref().is_some_and(|f| f.load(Ordering::Relaxed))
    }

    /// `Err(EnvError::Interrupted)` once cancelled.
    #[inline]
    pub fn check(&self) -> Result<(), EnvError> {
        if self.is_cancelled() {
            Err(EnvError::Interrupted)
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_flag_and_never_stays_clear() {
        let c = Cancel::new();
        let d = c.clone();
        assert!(!d.is_cancelled() && d.check().is_ok());
        c.cancel();
        assert!(d.is_cancelled());
        assert!(matches!(d.check(), Err(EnvError::Interrupted)));
        let n = Cancel::never();
        n.cancel();
        assert!(!n.is_cancelled() && n.check().is_ok());
    }
}
