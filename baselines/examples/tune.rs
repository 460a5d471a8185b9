//! The documented gain search for the `realistic` presets.
//!
//! `cargo run --release -p finstab-baselines --example tune [-- rbf|pid [preset] [quick]]`
//!
//! Episodes of the chosen preset (default `train`: random speed 8–18 kn, sea state 3–6,
//! heading 45–135°, random initial state, Poisson obstacles). Objective: mean roll reduction
//! (1 − σφ/σφ,passive) over the episodes, RBF in cooperative mode. Three disjoint seed sets:
//! the grid is scored on 32 training episodes (env seeds 0–31), its best five on 64
//! validation episodes (seeds 1000–1063), the best of those is chosen and reported on 64
//! test episodes (seeds 2000–2063). For the RBF it also reports the adaptation study: the best
//! gains for each γ, and the chosen gains with the paper's γ = 0.4. The PID grid keeps
//! k_p ≥ 0 (a conventional design that never weakens the ship's own stability).
use finstab_baselines::pid::{Pid, PidGains};
use finstab_baselines::rbf::{RbfSmc, RbfSmcGains};
use finstab_baselines::runner::evaluate;
use finstab_baselines::{Mode, Policy};
use finstab_core::Config;

/// (mean RR, worst RR, mean fin-rate use): the fin-rate use is the mean |δ̇| of both pairs
/// as a fraction of the rate limit.
fn score3(
    cfg: &Config,
    n: usize,
    seed: u64,
    make: &dyn Fn(&[Config]) -> Box<dyn Policy>,
) -> (f64, f64, f64) {
    let cfgs = vec![cfg.clone(); n];
    let mut p = make(&cfgs);
    let r = evaluate(&cfgs, p.as_mut(), 1, seed, 0).unwrap();
    let rr: Vec<f64> = r.iter().map(|e| e.stats.roll_reduction).collect();
    let mean = rr.iter().sum::<f64>() / rr.len() as f64;
    let worst = rr.iter().copied().fold(f64::INFINITY, f64::min);
    let rate = cfg.fins.max_rate_deg_s.rad_per_s();
    let use_: f64 = r
        .iter()
        .map(|e| e.stats.fin_travel_rad / (2.0 * e.stats.length as f64 * cfg.sim.dt_s * rate))
        .sum::<f64>()
        / r.len() as f64;
    (mean, worst, use_)
}

fn score(
    cfg: &Config,
    n: usize,
    seed: u64,
    make: &dyn Fn(&[Config]) -> Box<dyn Policy>,
) -> (f64, f64) {
    let (m, w, _) = score3(cfg, n, seed, make);
    (m, w)
}

fn parse_gains(s: &str) -> Option<RbfSmcGains> {
    let get = |k: &str| -> Option<f64> {
        let i = s.find(&format!("{k}="))? + k.len() + 1;
        s[i..].split_whitespace().next()?.parse().ok()
    };
    Some(RbfSmcGains {
        c: get("c")?,
        eta: get("eta")?,
        delta: get("delta")?,
        gamma: get("gamma")?,
        ..RbfSmcGains::TUNED
    })
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let which = args.first().map(String::as_str).unwrap_or("rbf");
    let preset = args.get(1).map(String::as_str).unwrap_or("train");
    let quick = args.iter().any(|a| a == "quick");
    let cfg = Config::preset(preset).unwrap();
    let (n_train, n_test) = if quick { (8, 8) } else { (32, 64) };
    type Maker = Box<dyn Fn(&[Config]) -> Box<dyn Policy>>;
    let mut grid: Vec<(String, Maker)> = Vec::new();
    if which == "rbf" {
        let cs: &[f64] = if quick {
            &[0.5, 1.0, 15.0]
        } else {
            &[0.1, 0.25, 0.5, 0.75, 1.0, 2.0, 5.0, 15.0]
        };
        let etas: &[f64] = if quick {
            &[0.05, 12.0]
        } else {
            &[0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 12.0]
        };
        let deltas: &[f64] = if quick {
            &[0.1, 1.2]
        } else {
            &[0.01, 0.02, 0.05, 0.1, 0.3, 1.2]
        };
        let gammas: &[f64] = if quick {
            &[0.4]
        } else {
            &[0.4, 4.0, 40.0, f64::INFINITY]
        };
        for &c in cs {
            for &eta in etas {
                for &delta in deltas {
                    for &gamma in gammas {
                        let g = RbfSmcGains {
                            c,
                            eta,
                            delta,
                            gamma,
                            ..RbfSmcGains::TUNED
                        };
                        grid.push((
                            format!("c={c:<5} eta={eta:<5} delta={delta:<5} gamma={gamma:<5}"),
                            Box::new(move |cf: &[Config]| {
                                Box::new(RbfSmc::new(cf, Mode::Cooperative, g)) as Box<dyn Policy>
                            }),
                        ));
                    }
                }
            }
        }
    } else {
        let kps: &[f64] = if quick {
            &[0.5, 2.0]
        } else {
            &[0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0]
        }; // k_p >= 0
        let kis: &[f64] = if quick { &[0.0] } else { &[0.0, 0.1, 0.5] };
        let kds: &[f64] = if quick {
            &[1.0, 4.0]
        } else {
            &[0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0]
        };
        for &kp in kps {
            for &ki in kis {
                for &kd in kds {
                    let g = PidGains {
                        kp,
                        ki,
                        kd,
                        i_limit: 0.5,
                        ..PidGains::TUNED_REALISTIC
                    };
                    grid.push((
                        format!("kp={kp:<5} ki={ki:<5} kd={kd:<5}"),
                        Box::new(move |cf: &[Config]| Box::new(Pid::new(cf, g)) as Box<dyn Policy>),
                    ));
                }
            }
        }
    }
    let t = std::time::Instant::now();
    let scored: Vec<(f64, f64, f64)> = grid
        .iter()
        .map(|(_, make)| score3(&cfg, n_train, 0, make.as_ref()))
        .collect();
    let mut results: Vec<(f64, f64, usize)> = scored
        .iter()
        .enumerate()
        .map(|(k, s)| (s.0, s.1, k))
        .collect();
    results.sort_by(|a, b| b.0.partial_cmp(&a.0).unwrap());
    println!(
        "{which} on preset {preset}: {} gain sets x {n_train} training episodes ({:.1} s)",
        grid.len(),
        t.elapsed().as_secs_f64()
    );
    println!(
        "{:<48} {:>9} {:>9} {:>9} {:>6}",
        "gains (top 5 on training)", "train RR", "train min", "valid RR", "use"
    );
    let mut shortlist = Vec::new();
    for &(m, w, k) in results.iter().take(5) {
        let (vm, _) = score(&cfg, n_test, 1000, grid[k].1.as_ref());
        println!(
            "{:<48} {:>8.1}% {:>8.1}% {:>8.1}% {:>6.2}",
            grid[k].0,
            100.0 * m,
            100.0 * w,
            100.0 * vm,
            scored[k].2
        );
        shortlist.push((vm, k));
    }
    let chosen = shortlist
        .iter()
        .max_by(|a, b| a.0.partial_cmp(&b.0).unwrap())
        .unwrap()
        .1;
    let (tm, tw, tu) = score3(&cfg, n_test, 2000, grid[chosen].1.as_ref());
    println!(
        "chosen (best validation RR of the five): {}\n  test RR {:.1}% (worst episode {:.1}%), fin-rate use {:.2}",
        grid[chosen].0,
        100.0 * tm,
        100.0 * tw,
        tu
    );
    if which == "rbf" {
        println!("adaptation: best on training for each gamma, on the test seeds:");
        for gamma in ["gamma=0.4 ", "gamma=4 ", "gamma=40 ", "gamma=inf"] {
            if let Some(&(m, _, k)) = results.iter().find(|r| grid[r.2].0.contains(gamma)) {
                let (tm, tw) = score(&cfg, n_test, 2000, grid[k].1.as_ref());
                println!(
                    "  {:<48} train {:>6.1}%  test {:>6.1}% (worst {:>6.1}%)",
                    grid[k].0,
                    100.0 * m,
                    100.0 * tm,
                    100.0 * tw
                );
            }
        }
        // The chosen gains with adaptation switched on at the paper's rate, and the paper's gains.
        let mut g = RbfSmcGains::TUNED;
        if let Some(c) = parse_gains(&grid[chosen].0) {
            g = c;
        }
        for (name, gg) in [
            (
                "chosen gains, gamma = 0.4 (paper's rate)",
                RbfSmcGains { gamma: 0.4, ..g },
            ),
            (
                "paper gains (c=15, eta=12, delta=1.2, gamma=0.4)",
                RbfSmcGains::PAPER,
            ),
        ] {
            let (tm, tw) = score(&cfg, n_test, 2000, &move |cf: &[Config]| {
                Box::new(RbfSmc::new(cf, Mode::Cooperative, gg)) as Box<dyn Policy>
            });
            println!(
                "  {name:<48}               test {:>6.1}% (worst {:>6.1}%)",
                100.0 * tm,
                100.0 * tw
            );
        }
    }
    println!("worst five on training:");
    for &(m, w, k) in results.iter().rev().take(5) {
        println!("{:<50} {:>9.1}% {:>9.1}%", grid[k].0, 100.0 * m, 100.0 * w);
    }
}
