//! Episode statistics: streaming moments of the roll of the ship and of its passive twin,
//! and the other sums of an episode, turned into [`EpisodeStats`] when it ends.

use serde::{Deserialize, Serialize};

use crate::env::info::{FieldVisitor, Fields};

/// Statistics of a finished episode. The roll statistics (RR, RMS, std, max) cover the step
/// ends after `sim.warmup_s` (the decay of the initial roll), or the whole episode if it
/// ended within the warm-up; the other fields cover the whole episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// Roll reduction RR = 1 − σφ/σφ,passive (σ: standard deviation of the roll at the step
    /// ends after the warm-up). If the passive twin did not move: 0 if the ship did not
    /// either, −∞ otherwise. (No value is NaN, so that infos compare equal.)
    pub roll_reduction: f64,
    /// Root mean square of the roll, rad.
    pub roll_rms_rad: f64,
    /// Standard deviation of the roll, rad.
    pub roll_std_rad: f64,
    /// Root mean square of the passive twin's roll, rad.
    pub passive_roll_rms_rad: f64,
    /// Standard deviation of the passive twin's roll, rad.
    pub passive_roll_std_rad: f64,
    /// Largest |roll|, rad.
    pub max_abs_roll_rad: f64,
    /// Number of steps.
    pub length: u64,
    /// Sum of rewards.
    pub episode_return: f64,
    /// Steps with a violation (penetration > 0).
    pub violation_steps: u64,
    /// Largest penetration depth, m.
    pub max_violation_m: f64,
    /// Steps whose command was changed by clipping or by the shield (either pair).
    pub clipped_steps: u64,
    /// Total fin travel of both pairs, rad.
    pub fin_travel_rad: f64,
}

impl crate::env::info::FieldsMut for EpisodeStats {
    fn visit_mut<S: crate::env::info::FieldSink>(&mut self, s: &mut S) {
        use crate::env::info::int_through;
        s.float("roll_reduction", &mut self.roll_reduction);
        s.float("roll_rms_rad", &mut self.roll_rms_rad);
        s.float("roll_std_rad", &mut self.roll_std_rad);
        s.float("passive_roll_rms_rad", &mut self.passive_roll_rms_rad);
        s.float("passive_roll_std_rad", &mut self.passive_roll_std_rad);
        s.float("max_abs_roll_rad", &mut self.max_abs_roll_rad);
        int_through(s, "episode_length", &mut self.length);
        s.float("episode_return", &mut self.episode_return);
        int_through(s, "violation_steps", &mut self.violation_steps);
        s.float("max_violation_m", &mut self.max_violation_m);
        int_through(s, "clipped_steps", &mut self.clipped_steps);
        s.float("fin_travel_rad", &mut self.fin_travel_rad);
    }
}

impl Fields for EpisodeStats {
    /// The fields under their info keys (`length` is `episode_length`).
    fn visit<V: FieldVisitor>(&self, v: &mut V) {
        v.float("roll_reduction", self.roll_reduction);
        v.float("roll_rms_rad", self.roll_rms_rad);
        v.float("roll_std_rad", self.roll_std_rad);
        v.float("passive_roll_rms_rad", self.passive_roll_rms_rad);
        v.float("passive_roll_std_rad", self.passive_roll_std_rad);
        v.float("max_abs_roll_rad", self.max_abs_roll_rad);
        v.int("episode_length", self.length as i64);
        v.float("episode_return", self.episode_return);
        v.int("violation_steps", self.violation_steps as i64);
        v.float("max_violation_m", self.max_violation_m);
        v.int("clipped_steps", self.clipped_steps as i64);
        v.float("fin_travel_rad", self.fin_travel_rad);
    }
}

/// Running sums of a signal (the shifted-data algorithm: sums of x − x₀ with x₀ the first
/// sample, so no cancellation for a large mean and no division per sample).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub(crate) struct Moments {
    n: u64,
    shift: f64,
    sum: f64,
    sum_d2: f64,
    sumsq: f64,
}

impl Moments {
    #[inline]
    fn push(&mut self, x: f64) {
        if self.n == 0 {
            self.shift = x;
        }
        self.n += 1;
        let d = x - self.shift;
        self.sum += d;
        self.sum_d2 += d * d;
        self.sumsq += x * x;
    }
    /// The samples pushed after the snapshot `pre` was taken.
    fn since(&self, pre: &Moments) -> Moments {
        Moments {
            n: self.n - pre.n,
            shift: self.shift,
            sum: self.sum - pre.sum,
            sum_d2: self.sum_d2 - pre.sum_d2,
            sumsq: self.sumsq - pre.sumsq,
        }
    }
    fn std(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            let n = self.n as f64;
            let m = self.sum / n;
            (self.sum_d2 / n - m * m).max(0.0).sqrt()
        }
    }
    fn rms(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.sumsq / self.n as f64).sqrt()
        }
    }
}

/// What one step adds to the statistics.
#[derive(Clone, Copy, Debug)]
pub(crate) struct StepRecord {
    /// Time at the step's end, s.
    pub t_s: f64,
    /// `sim.warmup_s`, s.
    pub warmup_s: f64,
    /// Roll at the step's end, rad.
    pub roll_rad: f64,
    /// The passive twin's roll, rad.
    pub passive_roll_rad: f64,
    /// The step's reward.
    pub reward: f64,
    /// Penetration depth, m (0 = no contact).
    pub violation_m: f64,
    /// Whether either pair's command was changed by clipping or the shield.
    pub clipped: bool,
    /// Fin travel of both pairs in the step, rad.
    pub travel_rad: f64,
}

/// Episode statistics being accumulated.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub(crate) struct Accumulator {
    /// Whole episode.
    roll: Moments,
    passive: Moments,
    /// Snapshot at the end of the warm-up (empty until then).
    pre_roll: Moments,
    pre_passive: Moments,
    warm_done: bool,
    /// Largest |roll| after the warm-up, and over the whole episode.
    max_abs_roll: f64,
    all_max_abs_roll: f64,
    ret: f64,
    violation_steps: u64,
    max_violation: f64,
    clipped_steps: u64,
    travel: f64,
}

impl Accumulator {
    /// Adds one step.
    #[inline]
    pub fn push(&mut self, s: &StepRecord) {
        if s.t_s > s.warmup_s {
            if !self.warm_done {
                self.pre_roll = self.roll;
                self.pre_passive = self.passive;
                self.warm_done = true;
            }
            self.max_abs_roll = self.max_abs_roll.max(s.roll_rad.abs());
        }
        self.roll.push(s.roll_rad);
        self.passive.push(s.passive_roll_rad);
        self.all_max_abs_roll = self.all_max_abs_roll.max(s.roll_rad.abs());
        self.ret += s.reward;
        if s.violation_m > 0.0 {
            self.violation_steps += 1;
        }
        self.max_violation = self.max_violation.max(s.violation_m);
        if s.clipped {
            self.clipped_steps += 1;
        }
        self.travel += s.travel_rad;
    }

    /// The statistics of the episode so far, `length` steps long.
    pub fn stats(&self, length: u64) -> EpisodeStats {
        let (roll_m, passive_m, max_abs) = if self.warm_done && self.roll.n > self.pre_roll.n {
            (
                self.roll.since(&self.pre_roll),
                self.passive.since(&self.pre_passive),
                self.max_abs_roll,
            )
        } else {
            (self.roll, self.passive, self.all_max_abs_roll)
        };
        let sp = passive_m.std();
        EpisodeStats {
            roll_reduction: if sp > 0.0 {
                1.0 - roll_m.std() / sp
            } else if roll_m.std() == 0.0 {
                0.0
            } else {
                f64::NEG_INFINITY
            },
            roll_rms_rad: roll_m.rms(),
            roll_std_rad: roll_m.std(),
            passive_roll_rms_rad: passive_m.rms(),
            passive_roll_std_rad: sp,
            max_abs_roll_rad: max_abs,
            length,
            episode_return: self.ret,
            violation_steps: self.violation_steps,
            max_violation_m: self.max_violation,
            clipped_steps: self.clipped_steps,
            fin_travel_rad: self.travel,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_match_a_two_pass_computation() {
        let xs: Vec<f64> = (0..1000).map(|i| 1e3 + (i as f64 * 0.37).sin()).collect();
        let mut m = Moments::default();
        for &x in &xs {
            m.push(x);
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        assert!((m.std() - var.sqrt()).abs() < 1e-9);
        let rms = (xs.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        assert!((m.rms() - rms).abs() < 1e-9);
    }

    #[test]
    fn roll_reduction_covers_the_steps_after_the_warm_up() {
        let mut a = Accumulator::default();
        for k in 1..=100 {
            let t = k as f64 * 0.1;
            // Large roll during the warm-up, then the ship rolls half as much as its twin.
            let x = (t * 3.0).sin();
            let (roll, passive) = if t <= 5.0 {
                (10.0 * x, x)
            } else {
                (0.5 * x, x)
            };
            a.push(&StepRecord {
                t_s: t,
                warmup_s: 5.0,
                roll_rad: roll,
                passive_roll_rad: passive,
                reward: -1.0,
                violation_m: 0.0,
                clipped: k % 2 == 0,
                travel_rad: 0.01,
            });
        }
        let s = a.stats(100);
        assert!(
            (s.roll_reduction - 0.5).abs() < 1e-12,
            "{}",
            s.roll_reduction
        );
        assert_eq!(s.clipped_steps, 50);
        assert_eq!(s.episode_return, -100.0);
        assert!(s.max_abs_roll_rad <= 0.5);
    }
}
