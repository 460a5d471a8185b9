//! The reference controllers against each other, as the paper's comparisons (and the issue
//! that asked for them) expect, on seeded episodes.

use finstab_baselines::pid::{Pid, PidGains};
use finstab_baselines::rbf::{RbfSmc, RbfSmcGains};
use finstab_baselines::runner::{evaluate, rollout};
use finstab_baselines::{Mode, Passive, Policy};
use finstab_core::config::ConstraintMode;
use finstab_core::{Config, Sampled};

fn mean_rr(cfg: &Config, n: usize, make: impl Fn(&[Config]) -> Box<dyn Policy>) -> Vec<f64> {
    let cfgs = vec![cfg.clone(); n];
    let mut p = make(&cfgs);
    evaluate(&cfgs, p.as_mut(), 1, 100, 0)
        .unwrap()
        .iter()
        .map(|e| e.stats.roll_reduction)
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn realistic_sea_state_5_rbf_beats_pid_beats_passive() {
    let c = Config::preset("ss5").unwrap(); // 12 kn, beam sea, Poisson obstacles
    let n = 8;
    let rbf = mean_rr(&c, n, |cf| {
        Box::new(RbfSmc::new(cf, Mode::Cooperative, RbfSmcGains::TUNED))
    });
    let pid = mean_rr(&c, n, |cf| {
        Box::new(Pid::new(cf, PidGains::TUNED_REALISTIC))
    });
    let passive = mean_rr(&c, n, |cf| Box::new(Passive::new(cf.len())));
    eprintln!(
        "SS5 12 kn: rbf {:.3} pid {:.3} passive {:.3}",
        mean(&rbf),
        mean(&pid),
        mean(&passive)
    );
    assert!(mean(&rbf) > mean(&pid), "rbf {:?} pid {:?}", rbf, pid);
    assert!(mean(&pid) > mean(&passive));
    // Neither amplifies the roll in any episode.
    assert!(rbf.iter().chain(&pid).all(|&r| r > 0.0));
    // The paper's gains do, on this hull with a 20°/s rate limit (README: why).
    let paper = mean_rr(&c, n, |cf| {
        Box::new(RbfSmc::new(cf, Mode::Cooperative, RbfSmcGains::PAPER))
    });
    assert!(mean(&paper) < 0.0);
}

#[test]
fn paper_preset_rbf_above_90_percent_and_pid_below_it() {
    for kn in [9.0, 12.0, 15.0, 18.0] {
        let mut c = Config::preset("paper").unwrap();
        c.ship.speed_kn = Sampled::Fixed(kn);
        c.obstacles.enabled = false;
        let n = 4;
        let rbf = mean(&mean_rr(&c, n, |cf| {
            Box::new(RbfSmc::new(cf, Mode::Cooperative, RbfSmcGains::PAPER))
        }));
        let pid = mean(&mean_rr(&c, n, |cf| {
            Box::new(Pid::new(cf, PidGains::TUNED_PAPER))
        }));
        eprintln!("paper {kn} kn: rbf {rbf:.4} pid {pid:.4}");
        assert!(rbf > 0.90, "{kn} kn: {rbf}");
        assert!(pid < rbf, "{kn} kn: pid {pid} rbf {rbf}");
    }
}

/// Time for |roll| to stay below `band` rad in a calm-sea decay from 0.2 rad, s.
fn settling_time(cfg: &Config, p: &mut dyn Policy, band: f64) -> f64 {
    let t = rollout(
        std::slice::from_ref(cfg),
        p,
        cfg.episode_steps() as usize,
        0,
        1,
        |_, _| {},
    )
    .unwrap();
    let last = t.roll_rad.iter().rposition(|r| r.abs() > band).unwrap_or(0);
    t.time_s[last]
}

#[test]
fn calm_sea_decay_settles_faster_under_rbf_than_pid() {
    // The paper's claim, in the paper's regime (its initial state, hull and fin authority).
    // On the realistic hull the tuned PD settles faster (README: the RBF's f0 term cancels the
    // hull's own restoring moment, which weak fins cannot afford in a large decay).
    let mut c = Config::preset("paper").unwrap();
    c.waves.spectrum = finstab_core::config::Spectrum::None;
    c.obstacles.enabled = false;
    c.uncertainty.amplitude_rad_s2 = Sampled::Fixed(0.0);
    let cf = std::slice::from_ref(&c);
    let band = 0.2 * 0.02; // 2 % of the initial roll
    let rbf = settling_time(
        &c,
        &mut RbfSmc::new(cf, Mode::Cooperative, RbfSmcGains::PAPER),
        band,
    );
    let pid = settling_time(&c, &mut Pid::new(cf, PidGains::TUNED_PAPER), band);
    let passive = settling_time(&c, &mut Passive::new(1), band);
    eprintln!("paper: 2 % settling rbf {rbf:.2} s, pid {pid:.2} s, passive {passive:.2} s");
    assert!(rbf < pid, "rbf {rbf} s, pid {pid} s");
    assert!(rbf < passive);
}

/// The paper's encounter (125–132 s, front starboard fin) with bound `bound_deg`, in
/// `penalize` mode (no shield): per-mode (violation steps, roll std during 125–133 s, roll std
/// 132–140 s).
fn encounter(mode: Mode, bound_deg: f64, kn: f64) -> (u64, f64, f64) {
    let mut c = Config::preset("paper").unwrap();
    c.constraint.mode = ConstraintMode::Penalize;
    c.ship.speed_kn = Sampled::Fixed(kn);
    c.obstacles.schedule[0].bound_deg = Some(bound_deg);
    let cf = std::slice::from_ref(&c);
    let mut p = RbfSmc::new(cf, mode, RbfSmcGains::PAPER);
    let t = rollout(cf, &mut p, c.episode_steps() as usize, 0, 1, |_, _| {}).unwrap();
    let viol = t.violation_m.iter().filter(|v| **v > 0.0).count() as u64;
    let std_in = |a: f64, b: f64| {
        let x: Vec<f64> = t
            .time_s
            .iter()
            .zip(&t.roll_rad)
            .filter(|(tt, _)| **tt > a && **tt <= b)
            .map(|(_, r)| *r)
            .collect();
        let m = x.iter().sum::<f64>() / x.len() as f64;
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
    };
    (viol, std_in(125.0, 133.0), std_in(132.0, 140.0))
}

#[test]
fn obstacle_modes_on_the_papers_encounter() {
    for (bound, kn) in [(0.5, 12.0), (1.0, 15.0), (2.0, 9.0)] {
        let (v_rbf, _, _) = encounter(Mode::Rbf, bound, kn);
        let (v_avoid, in_avoid, after_avoid) = encounter(Mode::Avoid, bound, kn);
        let (v_coop, in_coop, after_coop) = encounter(Mode::Cooperative, bound, kn);
        eprintln!(
            "bound {bound}° {kn} kn: violations rbf {v_rbf} avoid {v_avoid} coop {v_coop}; \
             roll std during avoid {:.4}° coop {:.4}°, after avoid {:.4}° coop {:.4}°",
            in_avoid.to_degrees(),
            in_coop.to_degrees(),
            after_avoid.to_degrees(),
            after_coop.to_degrees()
        );
        assert!(v_rbf > 0, "mode rbf ignores the obstacle and touches it");
        assert_eq!(v_avoid, 0);
        assert_eq!(v_coop, 0);
        assert!(
            in_coop < in_avoid,
            "cooperation recovers the roll reduction during the encounter"
        );
        assert!(after_coop <= after_avoid, "and after it");
    }
}

#[test]
fn why_the_papers_gains_fail_on_the_realistic_hull() {
    // SS5 beam sea at 12 kn, no obstacles. The paper's gains make the controller a relay on
    // s ≈ −15 φ (its command is ~100× the fin limit): a fin moment in phase with the roll
    // *angle*. With the 20°/s rate limit a full reversal takes 2 s, a lag of ~80° at the
    // roll period, which turns that moment into negative damping; and under permanent
    // saturation the adaptive law (γ = 0.4) integrates the saturation error (windup).
    // Removing either cause helps, removing both helps more, and neither is needed with the
    // tuned gains.
    let run = |rate: bool, gamma: f64| {
        let mut c = Config::default();
        c.obstacles.enabled = false;
        if !rate {
            c.fins.max_rate_deg_s = finstab_core::RateLimit::Unlimited;
        }
        let g = RbfSmcGains {
            gamma,
            ..RbfSmcGains::PAPER
        };
        mean(&mean_rr(&c, 8, |cf| {
            Box::new(RbfSmc::new(cf, Mode::Rbf, g))
        }))
    };
    let both = run(true, 0.4);
    let no_adapt = run(true, f64::INFINITY);
    let no_rate = run(false, 0.4);
    let neither = run(false, f64::INFINITY);
    let mut c = Config::default();
    c.obstacles.enabled = false;
    let tuned = mean(&mean_rr(&c, 8, |cf| {
        Box::new(RbfSmc::new(cf, Mode::Rbf, RbfSmcGains::TUNED))
    }));
    eprintln!(
        "paper gains on the realistic hull: {both:.3} (as is), {no_adapt:.3} (no adaptation), \
         {no_rate:.3} (no rate limit), {neither:.3} (neither); tuned {tuned:.3}"
    );
    assert!(
        both < 0.0 && no_adapt < 0.0,
        "the paper's gains amplify the roll here"
    );
    assert!(no_adapt > both && no_rate > both);
    assert!(neither > no_adapt && neither > no_rate && neither > 0.0);
    assert!(tuned > neither);
}

#[test]
fn latency_compensation_recovers_most_of_what_latency_costs() {
    // rbf-coop and PID on the realistic hull with 0.1 s of latency: carrying the late
    // measurement to the present (the default) wins back most of what the latency costs; the
    // flag changes nothing without latency (bit-identical episodes).
    let mut exact = Config::default();
    exact.obstacles.enabled = false;
    exact.sim.episode_s = 120.0;
    let mut late = exact.clone();
    late.observation.latency_steps = 1;
    // The controller `name` with the flag `on`.
    let make = |name: &'static str, on: bool| {
        move |cf: &[Config]| -> Box<dyn Policy> {
            if name == "pid" {
                let g = PidGains {
                    latency_compensation: on,
                    ..PidGains::TUNED_REALISTIC
                };
                Box::new(Pid::new(cf, g))
            } else {
                let g = RbfSmcGains {
                    latency_compensation: on,
                    ..RbfSmcGains::TUNED
                };
                Box::new(RbfSmc::new(cf, Mode::Cooperative, g))
            }
        }
    };
    let n = 8;
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for name in ["rbf-coop", "pid"] {
        let rr = |cfg: &Config, on: bool| mean_rr(cfg, n, make(name, on));
        let base = rr(&exact, true);
        assert_eq!(
            bits(&base),
            bits(&rr(&exact, false)),
            "{name}: the flag acts without latency"
        );
        let (on, off) = (rr(&late, true), rr(&late, false));
        let (b, on, off) = (mean(&base), mean(&on), mean(&off));
        assert!(off < b - 0.02, "{name}: latency costs {b} -> {off}");
        assert!(
            b - on < 0.4 * (b - off),
            "{name}: exact {b}, compensated {on}, late {off}"
        );
    }
}
