//! # finstab-core
//!
//! The simulator of finstab: a ship's nonlinear roll with two pairs of active fin
//! stabilisers, under random irregular waves and random obstacle encounters, with the fins'
//! safe region enforced as a hard action constraint. No Python here: the batch engine
//! ([`BatchEnv`]) serves every front end.
//!
//! ## Model (equation numbers are those of the source paper)
//! Roll (1)/(3)/(27), in SI:
//!
//! I φ̈ + B1 φ̇ + B2 |φ̇| φ̇ + C1 φ + C2 φ³ + C3 φ⁵ = −C1 α_m(t) − Σ_pairs M_p + I f(t)
//!
//! with the moment of a pair (two fins, (2)) M_p = 2 · ½ ρ v² A_f C_Lα · clamp(δ_p + φ̇ l_f / v,
//! ±α_stall) · l_f, where δ_p is the pair angle (the starboard fin's own angle; the port fin
//! moves antisymmetrically), v the ship speed, and the lift is held constant beyond stall.
//! f(t) = A sin(ω t) is the paper's model uncertainty (A = 0.02 rad/s², ω = 1 rad/s). Each
//! env also integrates a passive twin (the same hull without fins) under the same waves and
//! uncertainty, so every episode reports its roll reduction exactly.
//!
//! Units: see [`config`] for the two readings of the paper's hull coefficients (`realistic`
//! = printed × g, the default; `paper` = as printed, with the SI fin moment).
//!
//! ## Where each concept lives
//! | concept | module |
//! |---|---|
//! | configuration: schema, defaults, presets, validation | [`config`], [`sampled`] |
//! | typed errors | [`error`] |
//! | hull and fin coefficients (shared with the controllers' nominal model) | [`ship`] |
//! | fin numbering, own/pair angles, servo (rate limit), stall | [`fins`] |
//! | wave spectra, the draw of a sea, the phasor bank | [`waves`] |
//! | the integrator: blocks of lanes, RK4, SIMD dispatch | [`kernel`] |
//! | fin cuboid, exact safe interval, sphere placement, the paper's closed form | [`geometry`] |
//! | encounters: arrivals, spheres, contact | [`obstacles`] |
//! | the shield: the allowed interval over time, projection, observed interval | [`shield`] |
//! | one env's MDP: reset and step of a lane | [`mod@env`] |
//! | seeding and the quantities drawn per episode | [`env::episode`] |
//! | reward, termination, truncation | [`env::reward`] |
//! | observation layout and bounds | [`env::observation`] |
//! | episode statistics (roll reduction …) | [`env::stats`] |
//! | the info and the field lists every encoder uses | [`env::info`] |
//! | an episode's exogenous inputs, recorded ahead (for the clairvoyant bound) | [`inputs`] |
//! | the batch: API, autoreset, seeds | [`engine`] |
//! | blocks of lanes, one pass over a chunk of envs | [`engine::lanes`] |
//! | splitting a step over threads | [`engine::threads`] |
//! | snapshots of a batch's state, and their bytes | [`engine::snapshot`] |
//! | `rgb_array` frames (feature `render`) | `render` |
//!
//! ## Example
//! ```
//! use finstab_core::{AutoresetMode, BatchEnv, Config, Seeds, OBS_DIM};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let cfg = Config::from_toml_str("preset = \"ss6\"\n[ship]\nspeed_kn = [8, 18]\n")?;
//! let mut env = BatchEnv::new(1024, &cfg, AutoresetMode::SameStep, 0)?; // 0 = all cores
//! env.reset(Seeds::Base(42), None)?;
//! let actions = vec![0.0; 1024 * 2];
//! env.step(&actions)?;
//! let obs: &[f32] = env.observations(); // 1024 × 11
//! assert_eq!(obs.len(), 1024 * OBS_DIM);
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

pub mod config;
pub mod engine;
pub mod env;
pub mod error;
pub mod fins;
pub mod geometry;
pub mod inputs;
pub mod kernel;
pub mod obstacles;
#[cfg(feature = "render")]
pub mod render;
pub mod sampled;
mod serde_lanes;
pub mod shield;
pub mod ship;
pub mod validate;
pub mod waves;

pub use config::{Config, PRESETS};
pub use engine::residual::Reference;
pub use engine::{
    AutoresetMode, BatchEnv, Footprint, Seeds, Snapshot, Term, LANES, MAX_ENVS, MAX_THREADS,
    MIN_PARALLEL_ENVS,
};
pub use env::columns::{Column, Columns, RowsMut};
pub use env::episode::EpisodeParams;
pub use env::info::{FieldKind, FieldSink, FieldSpec, FieldVisitor, Fields, FieldsMut, StepInfo};
pub use env::observation::{frame_bounds, obs, MAX_SPEED_M_S, OBS_DIM, OBS_NAMES};
pub use env::sensors::{
    observation_bounds, observation_dim, observation_names, preview_error_rms, sea_bounds,
    sea_entries, SEA_DIM, SEA_NAMES, SENSOR_STREAM,
};
pub use env::stats::EpisodeStats;
pub use env::ACT_DIM;
pub use error::{ConfigError, EnvError, StateError};
pub use kernel::Simd;
pub use sampled::{RateLimit, Sampled, SampledInt};
pub use shield::OBS_INTERVAL_MARGIN_RAD;

/// The names of the batch module before the split into [`engine`] and [`mod@env`], kept so that
/// code written against them still builds.
pub mod batch {
    pub use crate::engine::{AutoresetMode, BatchEnv, Seeds, LANES, MIN_PARALLEL_ENVS};
    pub use crate::env::episode::EpisodeParams;
    pub use crate::env::info::StepInfo;
    pub use crate::env::observation::{frame_bounds, obs, MAX_SPEED_M_S, OBS_DIM, OBS_NAMES};
    pub use crate::env::sensors::{observation_bounds, observation_dim, observation_names};
    pub use crate::env::stats::EpisodeStats;
    pub use crate::env::ACT_DIM;
    pub use crate::shield::OBS_INTERVAL_MARGIN_RAD;
}

/// The crate version.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
