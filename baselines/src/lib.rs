//! # finstab-baselines
//!
//! Reference controllers for finstab (the paper's adaptive RBF sliding-mode cooperative
//! controller, PID and passive baselines) and a closed-loop runner. Filled in by the
//! reference-controller work; the crate exists now so that the workspace layout is final.
#![warn(missing_docs)]

/// The version of the simulator core these controllers are built against.
pub fn core_version() -> &'static str {
    finstab_core::VERSION
}
