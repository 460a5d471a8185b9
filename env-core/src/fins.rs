//! The fins: their numbering, the mapping between a fin's own angle and its pair's angle,
//! the rate-limited servo, and the stall of the lift.
//!
//! # Numbering
//! Four identical fins in two pairs: 0 front port, 1 front starboard, 2 rear port, 3 rear
//! starboard ([`FRONT_PORT`] … [`REAR_STARBOARD`]). Pair 0 is the front pair, pair 1 the rear.
//!
//! # Pair angle and own angle
//! The two fins of a pair move antisymmetrically. The **pair angle** δ_p (what the action
//! commands and the observation reports) is the starboard fin's own angle; the port fin's own
//! angle is −δ_p. A fin's **own angle** is positive when its leading edge goes up (the frame
//! of [`crate::geometry`]). A positive pair angle makes a roll moment towards port.
//!
//! # Servo
//! Within a control step of length dt, a pair's angle follows its command at the rate limit
//! r: δ(τ) = δ₀ + clamp(cmd − δ₀, −r τ, r τ) for τ ∈ [0, dt] (δ = cmd at once without a rate
//! limit, the `paper` preset).
//!
//! # Stall
//! The effective angle of attack δ + φ̇ l_f / v is held within ±α_stall: the lift stays
//! constant beyond the stall angle (DESIGN §2, the moment (2)).

/// Number of fins.
pub const NUM_FINS: usize = 4;
/// Number of fin pairs (front, rear): the length of an action.
pub const NUM_PAIRS: usize = 2;
/// Fins per pair.
pub const FINS_PER_PAIR: usize = 2;
/// Index of the front port fin.
pub const FRONT_PORT: u8 = 0;
/// Index of the front starboard fin.
pub const FRONT_STARBOARD: u8 = 1;
/// Index of the rear port fin.
pub const REAR_PORT: u8 = 2;
/// Index of the rear starboard fin.
pub const REAR_STARBOARD: u8 = 3;
/// The fins' names, by index.
pub const FIN_NAMES: [&str; NUM_FINS] = [
    "front port",
    "front starboard",
    "rear port",
    "rear starboard",
];

/// The pair of fin `fin`: 0 front, 1 rear.
#[inline]
pub fn pair_of(fin: u8) -> usize {
    usize::from(fin / 2)
}

/// Whether fin `fin` is a starboard fin.
#[inline]
pub fn is_starboard(fin: u8) -> bool {
    fin % 2 == 1
}

/// The own angle of a fin for a given pair angle (rad): the pair angle for a starboard fin,
/// its negative for a port fin.
#[inline]
pub fn own_angle(pair_angle: f64, starboard: bool) -> f64 {
    if starboard {
        pair_angle
    } else {
        -pair_angle
    }
}

/// Maps a fin's own angle interval (rad) to its pair's angle interval. `starboard` says
/// which fin of the pair the interval belongs to. The map is its own inverse, so it also
/// maps a pair interval to a fin's own interval.
#[inline]
pub fn own_to_pair_interval(own: (f64, f64), starboard: bool) -> (f64, f64) {
    if starboard {
        own
    } else {
        (-own.1, -own.0)
    }
}

/// `x` clamped to `[lo, hi]` by comparisons, never `maxnum`/`minnum` (whose choice between
/// ±0 is left to the back end): the same bits on every target and SIMD level.
#[inline(always)]
pub(crate) fn clamp_select(x: f64, lo: f64, hi: f64) -> f64 {
    let y = if x < lo { lo } else { x };
    if y > hi {
        hi
    } else {
        y
    }
}

/// The servo: the pair angle τ into a step that started at `start` (rad) with command
/// `cmd` (rad), where `travel` = r·τ is the largest travel so far (rad; +∞ without a rate
/// limit).
#[inline(always)]
pub(crate) fn servo(start: f64, cmd: f64, travel: f64) -> f64 {
    start + clamp_select(cmd - start, -travel, travel)
}

/// The effective angle of attack (rad) after the stall: held within ±`stall` (rad).
#[inline(always)]
pub(crate) fn stalled(effective: f64, stall: f64) -> f64 {
    clamp_select(effective, -stall, stall)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbering_and_mapping() {
        assert_eq!(pair_of(FRONT_PORT), 0);
        assert_eq!(pair_of(FRONT_STARBOARD), 0);
        assert_eq!(pair_of(REAR_PORT), 1);
        assert_eq!(pair_of(REAR_STARBOARD), 1);
        assert!(is_starboard(FRONT_STARBOARD) && !is_starboard(REAR_PORT));
        assert_eq!(own_to_pair_interval((-0.3, 0.1), true), (-0.3, 0.1));
        assert_eq!(own_to_pair_interval((-0.3, 0.1), false), (-0.1, 0.3));
        assert_eq!(
            own_to_pair_interval(own_to_pair_interval((-0.3, 0.1), false), false),
            (-0.3, 0.1)
        );
        assert_eq!(own_angle(0.2, false), -0.2);
        assert_eq!(own_angle(0.2, true), 0.2);
    }

    #[test]
    fn servo_follows_at_the_rate_limit() {
        assert_eq!(servo(0.0, 0.3, 0.1), 0.1);
        assert_eq!(servo(0.0, -0.3, 0.1), -0.1);
        assert_eq!(servo(0.2, 0.25, 0.1), 0.25);
        assert_eq!(servo(0.2, -0.3, f64::INFINITY), -0.3);
        assert_eq!(stalled(0.5, 0.4), 0.4);
        assert_eq!(stalled(-0.5, 0.4), -0.4);
        assert_eq!(stalled(0.1, 0.4), 0.1);
    }
}
