//! The reward and the episode's end.
//!
//! r = −w_roll (φ/φ_ref)² − w_rate Σ_pairs (Δδ/δ_max)² − constraint term − capsize penalty
//! − w_shield Σ_pairs ((a·δ_max − δ_cmd)/δ_max)² (`reward.*`; the last term, 0 by default,
//! is added in the step's finish from the command the shield moved), where Δδ is a
//! pair's travel in the step. The constraint term is 0 in
//! `project` mode, `constraint.penalty` × penetration depth (m) in `penalize` mode and
//! `constraint.penalty` at a contact in `terminate` mode.
//!
//! Terminated: |φ| > `sim.capsize_deg`, or a contact in `terminate` mode. Truncated: the
//! episode's last step (`sim.episode_s / sim.dt_s`) when not terminated.

use crate::config::ConstraintMode;
use crate::env::Consts;
use crate::fins::NUM_PAIRS;

/// The outcome of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Outcome {
    /// The reward.
    pub reward: f64,
    /// Whether the episode terminated.
    pub terminated: bool,
    /// Whether it was truncated.
    pub truncated: bool,
    /// Fin travel of both pairs in the step, rad.
    pub travel_rad: f64,
}

/// The outcome of a step that ended (step number `step`, from 1) with roll `roll_rad`,
/// pair angles `fin` after `fin_prev` before, and penetration `violation_m` (m).
pub(crate) fn outcome(
    k: &Consts,
    roll_rad: f64,
    fin: [f64; NUM_PAIRS],
    fin_prev: [f64; NUM_PAIRS],
    violation_m: f64,
    step: u64,
) -> Outcome {
    let c = &k.cfg;
    let r = &c.reward;
    let q = roll_rad / r.roll_ref_rad;
    let mut reward = -r.roll_weight * (q * q);
    let mut travel = 0.0;
    let mut rate_term = 0.0;
    for p in 0..NUM_PAIRS {
        let d = fin[p] - fin_prev[p];
        travel += d.abs();
        let dn = d / k.max_angle;
        rate_term += dn * dn;
    }
    reward -= r.fin_rate_weight * rate_term;
    let capsized = roll_rad.abs() > k.capsize_rad;
    let contact = violation_m > 0.0;
    match c.constraint.mode {
        ConstraintMode::Project => {}
        ConstraintMode::Penalize => reward -= c.constraint.penalty * violation_m,
        ConstraintMode::Terminate => {
            if contact {
                reward -= c.constraint.penalty;
            }
        }
    }
    if capsized {
        reward -= r.capsize_penalty;
    }
    let terminated = capsized || (contact && c.constraint.mode == ConstraintMode::Terminate);
    let truncated = !terminated && step >= k.max_steps;
    Outcome {
        reward,
        terminated,
        truncated,
        travel_rad: travel,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Config;

    #[test]
    fn reward_terms() {
        let mut c = Config::default();
        c.constraint.mode = ConstraintMode::Penalize;
        let k = Consts::new(&c);
        let o = outcome(&k, 0.1, [0.0; 2], [0.0; 2], 0.0, 1);
        assert!((o.reward + 1.0).abs() < 1e-12);
        assert!(!o.terminated && !o.truncated);
        let o = outcome(&k, 0.0, [0.0; 2], [0.0; 2], 0.01, 1);
        assert!((o.reward + c.constraint.penalty * 0.01).abs() < 1e-12);
        let o = outcome(&k, 1.0, [0.0; 2], [0.0; 2], 0.0, 1);
        assert!(o.terminated && o.reward < -c.reward.capsize_penalty);
        let o = outcome(&k, 0.0, [0.1, -0.1], [0.0; 2], 0.0, k.max_steps);
        assert!(o.truncated && (o.travel_rad - 0.2).abs() < 1e-15);
    }
}
