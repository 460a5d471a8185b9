//! The shield: the fins' safe region as a hard action constraint (`project` mode).
//!
//! # The allowed interval over time
//! For the pair whose fin has an encounter ([`crate::obstacles`]) with own safe interval
//! mapped to the pair angle [lo, hi] ([`crate::fins`]), the interval a command issued at
//! time t is projected into is
//! - `[lo - r·τ, hi + r·τ] ∩ [-max, max]` with τ = max(0, t_s − t − dt) during the warning,
//! - `[lo, hi]` while the obstacle is there (t ∈ [t_s − dt, t_e)),
//! - `[-max, max]` otherwise,
//!
//! where r is the fin rate limit. The bound moves by exactly r·dt per step, which the
//! rate-limited fin can always follow; hence when the encounter starts the fin is inside
//! [lo, hi] whatever the commands were (given a warning ≥ 2·max/r + dt, checked by the
//! config validation). Without a rate limit the interval is the full range until the step
//! before the encounter.
//!
//! # Projection
//! An action a ∈ [-1, 1] (clipped if outside) becomes the pair-angle command a·max, then, in
//! `project` mode, the command is clamped into the pair's allowed interval ([`command`]).
//! The `penalize` and `terminate` modes leave the command as it is: contact is measured and
//! penalised instead.
//!
//! # The observed interval
//! The observation reports each pair's allowed interval narrowed by
//! [`OBS_INTERVAL_MARGIN_RAD`] at the ends an obstacle sets (the mechanical ends stay exact,
//! [`observed_interval`]), so that a command read from the float32 observation and sent back
//! as a float32 action is always inside the exact interval: what keeps an obstacle-aware
//! policy clear without the shield.

use crate::fins::NUM_PAIRS;
use crate::obstacles::Encounter;

/// How much the observed allowed interval is narrower than the shield's at the ends an
/// obstacle sets, rad (1e-6 rad = 0.00006°: float32 rounding of the observation and of the
/// action is ~1e-8 rad).
pub const OBS_INTERVAL_MARGIN_RAD: f64 = 1e-6;

impl Encounter {
    /// The shield's interval for the pair angle of a command issued at time `t` (s) with
    /// control step `dt_s`, rate limit `rate` (rad/s, may be infinite) and mechanical
    /// limit `max` (rad). See the [module docs](crate::shield).
    pub fn shield_interval(&self, t: f64, dt_s: f64, rate: f64, max: f64) -> (f64, f64) {
        if t < self.warn_s || t >= self.end_s {
            return (-max, max);
        }
        let (lo, hi) = self.pair_interval;
        let tau = self.start_s - t - dt_s;
        // Times are multiples of dt computed in floating point: treat a remainder below
        // 1e-9·dt as zero (closing a hair early, never late).
        if tau <= 1e-9 * dt_s {
            return (lo, hi);
        }
        if rate.is_infinite() {
            return (-max, max);
        }
        ((lo - rate * tau).max(-max), (hi + rate * tau).min(max))
    }
}

/// The allowed pair-angle intervals [front, rear] (rad) for a command issued at time `t`
/// (s), given the current or next encounter: the full range `[-max, max]` for a pair
/// without an announced or present obstacle.
#[inline]
pub fn allowed_intervals(
    encounter: Option<&Encounter>,
    t: f64,
    dt_s: f64,
    rate: f64,
    max: f64,
) -> [(f64, f64); NUM_PAIRS] {
    let mut allowed = [(-max, max); NUM_PAIRS];
    if let Some(e) = encounter {
        if e.active_at(t) || e.warning_at(t) {
            allowed[e.pair()] = e.shield_interval(t, dt_s, rate, max);
        }
    }
    allowed
}

/// The command (rad) of one pair from its action (a fraction of `max`, rad): clipped to
/// [-1, 1], scaled, and with `project` clamped into `allowed`. Returns the command and
/// whether clipping or the shield changed it.
#[inline]
pub fn command(action: f64, max: f64, allowed: (f64, f64), project: bool) -> (f64, bool) {
    let clipped = action.clamp(-1.0, 1.0);
    let raw = clipped * max;
    let cmd = if project {
        raw.clamp(allowed.0, allowed.1)
    } else {
        raw
    };
    (cmd, clipped != action || cmd != raw)
}

/// The interval the observation reports for an allowed interval (rad): narrowed by
/// [`OBS_INTERVAL_MARGIN_RAD`] at the ends inside the mechanical range `[-max, max]`,
/// collapsed to its midpoint if that leaves nothing.
#[inline]
pub fn observed_interval((lo, hi): (f64, f64), max: f64) -> (f64, f64) {
    let lo = if lo > -max {
        lo + OBS_INTERVAL_MARGIN_RAD
    } else {
        lo
    };
    let hi = if hi < max {
        hi - OBS_INTERVAL_MARGIN_RAD
    } else {
        hi
    };
    if lo <= hi {
        (lo, hi)
    } else {
        let mid = 0.5 * (lo + hi);
        (mid, mid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encounter() -> Encounter {
        Encounter {
            fin: 1,
            warn_s: 10.0,
            start_s: 15.0,
            end_s: 20.0,
            radius_m: 0.2,
            center_m: [0.0; 3],
            own_interval: (-0.35, 0.05),
            pair_interval: (-0.35, 0.05),
        }
    }

    #[test]
    fn shield_interval_closes_at_the_rate_limit() {
        let e = encounter();
        let (dt, r, m) = (0.1, 20f64.to_radians(), 20f64.to_radians());
        assert_eq!(e.shield_interval(9.9, dt, r, m), (-m, m));
        assert_eq!(e.shield_interval(10.0, dt, r, m), (-m, m));
        let (_, hi) = e.shield_interval(14.5, dt, r, m);
        assert!((hi - (0.05 + r * 0.4)).abs() < 1e-12, "{hi}");
        assert_eq!(e.shield_interval(14.0, dt, r, m).1, m);
        assert_eq!(e.shield_interval(14.9, dt, r, m), (-0.35, 0.05));
        assert_eq!(e.shield_interval(19.9, dt, r, m), (-0.35, 0.05));
        assert_eq!(e.shield_interval(20.0, dt, r, m), (-m, m));
        assert_eq!(e.shield_interval(14.0, dt, f64::INFINITY, m), (-m, m));
    }

    #[test]
    fn allowed_intervals_constrain_only_the_encounters_pair() {
        let e = encounter();
        let m = 20f64.to_radians();
        let a = allowed_intervals(Some(&e), 17.0, 0.1, 0.35, m);
        assert_eq!(a, [(-0.35, 0.05), (-m, m)]);
        assert_eq!(allowed_intervals(None, 17.0, 0.1, 0.35, m), [(-m, m); 2]);
        assert_eq!(allowed_intervals(Some(&e), 5.0, 0.1, 0.35, m), [(-m, m); 2]);
    }

    #[test]
    fn commands_are_clipped_and_projected() {
        let m = 0.35;
        assert_eq!(command(0.5, m, (-m, m), true), (0.175, false));
        assert_eq!(command(2.0, m, (-m, m), true), (m, true));
        assert_eq!(command(0.5, m, (-m, 0.1), true), (0.1, true));
        assert_eq!(command(0.5, m, (-m, 0.1), false), (0.175, false));
    }

    #[test]
    fn the_observed_interval_is_narrower_at_obstacle_ends_only() {
        let m = 0.35;
        assert_eq!(observed_interval((-m, m), m), (-m, m));
        let (lo, hi) = observed_interval((-m, 0.1), m);
        assert_eq!(lo, -m);
        assert_eq!(hi, 0.1 - OBS_INTERVAL_MARGIN_RAD);
        let (lo, hi) = observed_interval((0.1, 0.1), m);
        assert_eq!((lo, hi), (0.1, 0.1));
    }
}
