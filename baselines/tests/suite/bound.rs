//! The clairvoyant bound: its commands replayed in the env give its predicted roll,
//! different starts converge to the same optimum, and it is far better than the reference.

use finstab_baselines::bound::{self, Bound, BoundError, BoundOptions, BoundSolution};
use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::runner;
use finstab_baselines::{GainRequest, Mode, Policy};
use finstab_core::inputs::record;
use finstab_core::{Config, Sampled, OBS_DIM};

fn opts() -> BoundOptions {
    BoundOptions {
        num_threads: 1,
        ..BoundOptions::default()
    }
}

/// A shorter episode than the default's 200 s, so that the tests stay quick.
fn short(obstacles: bool) -> Config {
    let mut c = Config::default();
    c.sim.episode_s = 80.0;
    c.obstacles.enabled = obstacles;
    if obstacles {
        c.obstacles.mean_gap_s = Sampled::Fixed(12.0);
    }
    c
}

fn rbf_coop(cfg: &Config) -> AnyPolicy {
    AnyPolicy::new(
        Kind::Rbf,
        std::slice::from_ref(cfg),
        Mode::Cooperative,
        &GainRequest::Preset,
    )
    .unwrap()
}

#[test]
fn replaying_the_commands_in_the_env_gives_the_predicted_roll() {
    let mut paper = Config::preset("paper").unwrap();
    paper.sim.episode_s = 140.0; // past its scheduled encounter (125–132 s)
    for (cfg, seed) in [(short(true), 4u64), (short(false), 9), (paper, 1)] {
        let mut b = Bound::new(std::slice::from_ref(&cfg), opts()).unwrap();
        b.prepare(seed).unwrap();
        let sol = b.solutions()[0].clone();
        let steps = sol.roll_rad.len();
        let t = runner::rollout(
            std::slice::from_ref(&cfg),
            &mut b,
            steps,
            seed,
            1,
            |_, _| {},
        )
        .unwrap();
        let worst = (0..steps)
            .map(|k| (t.roll_rad[k] - sol.roll_rad[k]).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-6,
            "seed {seed}: replay differs by {worst:e} rad"
        );
        // In fact bit for bit: the prediction runs the env's own arithmetic.
        assert_eq!(t.roll_rad, sol.roll_rad, "seed {seed}");
        assert!(t.valid.iter().all(|&v| v), "the episode ended early");
        assert!(t.violation_m.iter().all(|&v| v == 0.0));
        assert_eq!(t.fin_command_rad, sol.commands_rad);
        // The commands respect every allowed interval and the rate limit: the shield never
        // had to move them and the fins reach each one within its step.
        let inp = record(&cfg, seed).unwrap();
        assert!(inp.encounters.len() > 1 || cfg.preset == "paper" || !cfg.obstacles.enabled);
        let mut prev = [0.0; 2];
        for (k, c) in sol.commands_rad.iter().enumerate() {
            for p in 0..2 {
                let (lo, hi) = inp.allowed_rad[k][p];
                assert!(c[p] >= lo && c[p] <= hi, "step {k} pair {p}");
                if inp.rate_rad_s.is_finite() {
                    // To float32 rounding of the actions (~1e-8 rad).
                    let over = (c[p] - prev[p]).abs() - inp.rate_rad_s * inp.dt_s;
                    assert!(
                        over <= 1e-7,
                        "step {k} pair {p}: {over:e} rad over the rate limit"
                    );
                }
                assert!(
                    (t.fin_angle_rad[k][p] - c[p]).abs() < 1e-6,
                    "step {k} pair {p}"
                );
            }
            prev = *c;
        }
    }
}

#[test]
fn starts_from_passive_asymmetric_and_rbf_coop_fins_reach_the_same_optimum() {
    let cfg = short(false);
    let seed = 3;
    let inp = record(&cfg, seed).unwrap();
    let from_zero = bound::solve_inputs(&inp, None, &opts()).unwrap();
    // The two pairs as independent variables, started far apart: they meet at the
    // symmetric optimum (the regulariser's unique choice between interchangeable pairs).
    let apart: Vec<[f64; 2]> = (0..inp.steps).map(|_| [0.15, -0.15]).collect();
    let from_apart = bound::solve_inputs(&inp, Some(&apart), &opts()).unwrap();
    // rbf-coop's own fin trajectory as the start.
    let mut rbf = rbf_coop(&cfg);
    let t = runner::rollout(
        std::slice::from_ref(&cfg),
        rbf.policy(),
        inp.steps,
        seed,
        1,
        |_, _| {},
    )
    .unwrap();
    let from_rbf = bound::solve_inputs(&inp, Some(&t.fin_angle_rad), &opts()).unwrap();
    let rbf_ms = t.roll_rad[200..].iter().map(|x| x * x).sum::<f64>() / (inp.steps - 200) as f64;
    let split = |s: &BoundSolution| {
        s.commands_rad
            .iter()
            .map(|c| (c[0] - c[1]).abs())
            .fold(0.0, f64::max)
    };
    for s in [&from_zero, &from_apart, &from_rbf] {
        assert!(s.converged, "{} iterations", s.iterations);
        let rel = (s.objective - from_zero.objective).abs() / from_zero.objective;
        assert!(
            rel < 1e-4,
            "J {} vs {}: {rel:e}",
            s.objective,
            from_zero.objective
        );
        assert!(split(s) < 1e-6, "the pairs differ by {} rad", split(s));
        // Far below the reference: the bound's mean square roll is a fraction of rbf-coop's.
        assert!(s.mean_square_roll_rad2 < 0.4 * rbf_ms);
        assert!(s.objective < s.initial_objective || s.objective <= from_zero.objective);
    }
    assert!(split(&apart_solution_start(&apart)) > 0.29);
}

fn apart_solution_start(apart: &[[f64; 2]]) -> BoundSolution {
    BoundSolution {
        commands_rad: apart.to_vec(),
        actions: Vec::new(),
        roll_rad: Vec::new(),
        initial_roll_rad: 0.0,
        mean_square_roll_rad2: 0.0,
        objective: 0.0,
        initial_objective: 0.0,
        iterations: 0,
        converged: false,
        solve_s: 0.0,
    }
}

#[test]
fn the_bound_is_above_rbf_coop_on_every_episode() {
    let cfg = short(true);
    let cfgs = vec![cfg.clone(); 3];
    let b = bound::evaluate(&cfgs, &opts(), 20, 1).unwrap();
    let mut rbf =
        AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset).unwrap();
    let r = runner::evaluate(&cfgs, rbf.policy(), 1, 20, 1).unwrap();
    for (x, y) in b.iter().zip(&r) {
        assert_eq!(x.env, y.env);
        assert_eq!(x.params, y.params);
        assert!(
            x.stats.roll_reduction > y.stats.roll_reduction + 0.1,
            "env {}: bound {} vs rbf-coop {}",
            x.env,
            x.stats.roll_reduction,
            y.stats.roll_reduction
        );
        assert_eq!(x.stats.violation_steps, 0);
        assert_eq!(x.stats.clipped_steps, 0);
    }
}

#[test]
fn a_mismatched_episode_and_bad_options_are_errors() {
    let cfg = short(false);
    let mut b = Bound::new(std::slice::from_ref(&cfg), opts()).unwrap();
    let obs = vec![0.0f32; OBS_DIM];
    assert!(matches!(
        b.check(&obs),
        Err(BoundError::InvalidArgument {
            argument: "seed",
            ..
        })
    ));
    b.prepare(5).unwrap();
    // The observation of a different episode (another seed): refused at its first step.
    let mut env =
        finstab_core::BatchEnv::new(1, &cfg, finstab_core::AutoresetMode::Disabled, 1).unwrap();
    env.reset(finstab_core::Seeds::Base(6), None).unwrap();
    // The initial roll is the same in every episode of this config: the first step shows.
    b.check(env.observations()).unwrap();
    let mut a = [0.0; 2];
    let mut refused = None;
    for _ in 0..20 {
        b.act(env.observations(), &mut a);
        env.step(&a).unwrap();
        if let Err(e) = b.check(env.observations()) {
            refused = Some(e.to_string());
            break;
        }
    }
    let e = refused.expect("another seed's episode passed the check");
    assert!(e.contains("seed 5"), "{e}");
    env.reset(finstab_core::Seeds::Base(5), None).unwrap();
    b.reset_env(0);
    for k in 0..50 {
        b.check(env.observations()).unwrap();
        b.act(env.observations(), &mut a);
        assert_eq!(a, b.solutions()[0].actions[k]);
        env.step(&a).unwrap();
    }
    for bad in [
        BoundOptions {
            max_iterations: 0,
            ..opts()
        },
        BoundOptions {
            tolerance: 0.0,
            ..opts()
        },
        BoundOptions {
            regularization: f64::NAN,
            ..opts()
        },
        BoundOptions {
            num_threads: 1 << 20,
            ..opts()
        },
    ] {
        assert!(matches!(
            Bound::new(std::slice::from_ref(&cfg), bad),
            Err(finstab_baselines::GainsError::OutOfRange { .. })
        ));
    }
    let mut c = short(false);
    c.sim.warmup_s = 1e5;
    assert!(bound::solve(&c, 0, &opts()).is_err());
}
