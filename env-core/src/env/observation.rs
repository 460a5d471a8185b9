//! The observation: its layout, its bounds, and writing it.
//!
//! | index | name | unit | bounds |
//! |---|---|---|---|
//! | 0 | `roll_rad`: roll angle φ (positive: starboard down) | rad | [-π, π] |
//! | 1 | `roll_rate_rad_s`: roll rate φ̇ | rad/s | [-π, π] (clipped) |
//! | 2 | `fin_front_rad`: actual front pair angle | rad | [-max, max] |
//! | 3 | `fin_rear_rad`: actual rear pair angle | rad | [-max, max] |
//! | 4, 5 | `allowed_front_lo_rad`, `allowed_front_hi_rad`: the front pair's allowed interval for the next command | rad | [-max, max] |
//! | 6, 7 | `allowed_rear_lo_rad`, `allowed_rear_hi_rad`: the rear pair's | rad | [-max, max] |
//! | 8 | `time_to_encounter_s`: until the announced encounter starts (horizon if none, 0 while on) | s | [0, horizon] |
//! | 9 | `encounter_active`: an obstacle is at a fin | 0/1 | [0, 1] |
//! | 10 | `speed_m_s`: ship speed | m/s | [0, 40 kn] |
//!
//! max = `fins.max_angle_deg` in rad; horizon = `observation.encounter_horizon_s`. The
//! allowed intervals are the shield's, narrowed at obstacle ends
//! ([`crate::shield::observed_interval`]). Every value is rounded to float32 and clipped to
//! the bounds.

use crate::config::{Config, KNOT_M_S};
use crate::obstacles::Encounter;

/// Length of one plain observation (the whole observation without the sensors of
/// [`super::sensors`]; with them, [`super::sensors::observation_dim`]).
pub const OBS_DIM: usize = 11;

/// Names of the observation entries, in order (units in the names; see [`obs`]).
pub const OBS_NAMES: [&str; OBS_DIM] = [
    "roll_rad",
    "roll_rate_rad_s",
    "fin_front_rad",
    "fin_rear_rad",
    "allowed_front_lo_rad",
    "allowed_front_hi_rad",
    "allowed_rear_lo_rad",
    "allowed_rear_hi_rad",
    "time_to_encounter_s",
    "encounter_active",
    "speed_m_s",
];

/// Indices of the observation entries.
pub mod obs {
    /// Roll angle φ, rad, in [-π, π] (positive = starboard down).
    pub const ROLL: usize = 0;
    /// Roll rate φ̇, rad/s, clipped to [-π, π].
    pub const ROLL_RATE: usize = 1;
    /// Actual front pair angle, rad, in [-max, max].
    pub const FIN_FRONT: usize = 2;
    /// Actual rear pair angle, rad, in [-max, max].
    pub const FIN_REAR: usize = 3;
    /// Lower end of the front pair's allowed interval for the next command, rad (narrowed by
    /// [`crate::shield::OBS_INTERVAL_MARGIN_RAD`] at an obstacle's end).
    pub const FRONT_LO: usize = 4;
    /// Upper end of the front pair's allowed interval, rad.
    pub const FRONT_HI: usize = 5;
    /// Lower end of the rear pair's allowed interval, rad.
    pub const REAR_LO: usize = 6;
    /// Upper end of the rear pair's allowed interval, rad.
    pub const REAR_HI: usize = 7;
    /// Time until the announced encounter starts, s, in [0, horizon]: the horizon when none
    /// is announced, 0 while one is in progress.
    pub const TIME_TO_ENCOUNTER: usize = 8;
    /// 1 while an obstacle is at a fin, else 0.
    pub const ENCOUNTER_ACTIVE: usize = 9;
    /// Ship speed, m/s, in [0, 40 kn].
    pub const SPEED: usize = 10;
    /// Where each pair's allowed interval [lo, hi] is: `[(FRONT_LO, FRONT_HI), (REAR_LO,
    /// REAR_HI)]`.
    pub const ALLOWED: [(usize, usize); 2] = [(FRONT_LO, FRONT_HI), (REAR_LO, REAR_HI)];
}

/// Largest speed the observation space allows, m/s (40 kn, the config's limit).
pub const MAX_SPEED_M_S: f64 = 40.0 * KNOT_M_S;

/// Bounds of one plain observation of a config (see [`obs`]); the whole observation's, with
/// the sensors, are [`super::sensors::observation_bounds`].
pub fn frame_bounds(cfg: &Config) -> ([f32; OBS_DIM], [f32; OBS_DIM]) {
    let m = cfg.fins.max_angle_deg.to_radians() as f32;
    let pi = std::f32::consts::PI;
    let h = cfg.observation.encounter_horizon_s as f32;
    let low = [-pi, -pi, -m, -m, -m, -m, -m, -m, 0.0, 0.0, 0.0];
    let high = [pi, pi, m, m, m, m, m, m, h, 1.0, MAX_SPEED_M_S as f32];
    (low, high)
}

/// The encounter entries at time `t` (s): time to the encounter (s, in [0, `horizon_s`])
/// and whether it is active.
pub(crate) fn encounter_entries(
    encounter: Option<&Encounter>,
    t: f64,
    horizon_s: f64,
) -> (f64, bool) {
    let Some(e) = encounter else {
        return (horizon_s, false);
    };
    let active = e.active_at(t);
    let tte = if active {
        0.0
    } else if e.warning_at(t) {
        (e.start_s - t).clamp(0.0, horizon_s)
    } else {
        horizon_s
    };
    (tte, active)
}

/// Writes one observation: each value rounded to float32 and clipped to its bounds.
#[inline]
pub(crate) fn write(
    row: &mut [f32],
    values: [f64; OBS_DIM],
    low: &[f32; OBS_DIM],
    high: &[f32; OBS_DIM],
) {
    let mut out = [0.0f32; OBS_DIM];
    for i in 0..OBS_DIM {
        let x = values[i] as f32;
        out[i] = if x < low[i] {
            low[i]
        } else if x > high[i] {
            high[i]
        } else {
            x
        };
    }
    row.copy_from_slice(&out);
}
