//! Latency compensation of the feedback controllers ([`crate::rbf::RbfSmc`],
//! [`crate::pid::Pid`]).
//!
//! With `observation.latency_steps` = L > 0 the observation's roll and roll rate are those of
//! L control steps ago. A controller that knows its sensors' datasheet (as `mpc` and
//! `mpc-observer` do) carries the late measurement to the present before its law reads it: at
//! a constant roll acceleration a, estimated from the last two measured roll rates,
//!
//! - τ = L · dt (s), a = (φ̇ₘ − φ̇ₘ⁻) / dt (rad/s²; 0 at the first step of an episode),
//! - φ ≈ φₘ + τ φ̇ₘ + ½ τ² a, φ̇ ≈ φ̇ₘ + τ a.
//!
//! Without latency the measurement passes unchanged, bit for bit: the controllers' results on
//! every configuration without latency do not depend on the flag. Chosen by measurement on
//! the 16 held-out default-sea episodes with the `sensors-realistic` preset (0.1 s of latency
//! and the sensors' noise): rbf-coop 47.5 % without it, 50.5 % with it (51.3 % with exact
//! sensors); carrying the roll alone (φₘ + τ φ̇ₘ) gave 47.8 %. The carried rate holds the
//! difference of two readings, τ a = L (φ̇ₘ − φ̇ₘ⁻): the gyro's noise (0.05 °/s rms on each
//! reading) enters it L times over and √2 larger; at one step it costs rbf-coop 0.4 points
//! (50.9 % with the latency alone).

use finstab_core::{obs, Config};

/// The carry of each env of a batch: its latency and control step (the last measured roll
/// rate is the controller's state, passed to [`Carry::carry`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Carry {
    /// Control steps carried per env: `observation.latency_steps`, or 0 with the
    /// compensation off.
    steps: Vec<u32>,
    /// Control step per env, s.
    dt_s: Vec<f64>,
}

impl Carry {
    /// The carry of envs of `configs` (one per env); with `on` false (the gain
    /// `latency_compensation` 0) it passes every measurement unchanged.
    pub fn new(configs: &[Config], on: bool) -> Self {
        Carry {
            steps: configs
                .iter()
                .map(|c| if on { c.observation.latency_steps } else { 0 })
                .collect(),
            dt_s: configs.iter().map(|c| c.sim.dt_s).collect(),
        }
    }

    /// Whether env `i`'s measurements are late and carried (L > 0, compensation on).
    pub fn is_late(&self, i: usize) -> bool {
        self.steps.get(i).is_some_and(|&l| l > 0)
    }

    /// The roll (rad) and roll rate (rad/s) of env `i`'s observation row `o`, carried to the
    /// present ([`Carry::carry`]).
    pub fn measured(&self, i: usize, o: &[f32], last_rate: &mut Option<f64>) -> (f64, f64) {
        let (phi, rate) = (f64::from(o[obs::ROLL]), f64::from(o[obs::ROLL_RATE]));
        self.carry(i, phi, rate, last_rate)
    }

    /// Env `i`'s measured roll `phi` (rad) and roll rate `rate` (rad/s) carried to the present,
    /// with `last_rate` the roll rate it measured at the previous step (`None` at an
    /// episode's first step), which it replaces by `rate`. Without latency: `(phi, rate)`
    /// unchanged, and `last_rate` untouched.
    pub fn carry(&self, i: usize, phi: f64, rate: f64, last_rate: &mut Option<f64>) -> (f64, f64) {
        if !self.is_late(i) {
            return (phi, rate);
        }
        let dt = self.dt_s[i];
        let tau = f64::from(self.steps[i]) * dt;
        let accel = last_rate.map_or(0.0, |r| (rate - r) / dt);
        *last_rate = Some(rate);
        let carried = (
            phi + tau * rate + 0.5 * tau * tau * accel,
            rate + tau * accel,
        );
        // A non-finite difference (measurements at the float32 edge) falls back on the
        // measurement itself.
        if carried.0.is_finite() && carried.1.is_finite() {
            carried
        } else {
            (phi, rate)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn late(steps: u32) -> Carry {
        let mut c = Config::default();
        c.observation.latency_steps = steps;
        Carry::new(&[c], true)
    }

    #[test]
    fn without_latency_the_measurement_passes_unchanged() {
        let c = late(0);
        let mut last = None;
        assert_eq!(c.carry(0, 0.1, -0.2, &mut last), (0.1, -0.2));
        assert_eq!(last, None);
        assert!(!c.is_late(0) && !c.is_late(5));
        let mut c = Config::default();
        c.observation.latency_steps = 2;
        let off = Carry::new(&[c], false);
        assert_eq!(off.carry(0, 0.1, -0.2, &mut last), (0.1, -0.2));
        assert!(!off.is_late(0) && last.is_none());
    }

    #[test]
    fn a_constant_acceleration_is_carried_exactly() {
        // φ(t) = φ0 + v0 t + ½ a t²: measured L steps late, the carry recovers the present.
        let (phi0, v0, a) = (0.01, 0.05, -0.3);
        let dt = Config::default().sim.dt_s;
        for steps in [1, 3] {
            let c = late(steps);
            let mut last = None;
            let state = |t: f64| (phi0 + v0 * t + 0.5 * a * t * t, v0 + a * t);
            let mut got = (0.0, 0.0);
            for k in 0..10 {
                let (p, r) = state(k as f64 * dt);
                got = c.carry(0, p, r, &mut last);
            }
            let want = state((9 + steps) as f64 * dt);
            assert!((got.0 - want.0).abs() < 1e-12, "{steps}: {got:?} {want:?}");
            assert!((got.1 - want.1).abs() < 1e-12, "{steps}: {got:?} {want:?}");
        }
    }

    #[test]
    fn the_first_step_assumes_no_acceleration() {
        let c = late(2);
        let mut last = None;
        let dt = Config::default().sim.dt_s;
        let (p, r) = c.carry(0, 0.0, 0.1, &mut last);
        assert_eq!(last, Some(0.1));
        assert!((p - 0.2 * dt).abs() < 1e-15 && r == 0.1);
        let (p, r) = c.carry(0, f64::MAX, f64::MAX, &mut last);
        assert_eq!((p, r), (f64::MAX, f64::MAX));
    }
}
