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
//! Waves: [`waves`]. Obstacles, the safe interval and the shield: [`geometry`],
//! [`obstacles`]. Batch engine, observation, reward, autoreset: [`batch`]. Frames
//! (`rgb_array`, feature `render`): `render`.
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

pub mod batch;
pub mod config;
pub mod error;
pub mod geometry;
pub mod kernel;
pub mod obstacles;
#[cfg(feature = "render")]
pub mod render;
pub mod sampled;
pub mod waves;

pub use batch::{
    observation_bounds, AutoresetMode, BatchEnv, EpisodeParams, EpisodeStats, Seeds, StepInfo,
    ACT_DIM, LANES, OBS_DIM, OBS_NAMES,
};
pub use config::{Config, PRESETS};
pub use error::{ConfigError, EnvError};
pub use kernel::Simd;
pub use sampled::{RateLimit, Sampled, SampledInt};

/// The crate version.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
