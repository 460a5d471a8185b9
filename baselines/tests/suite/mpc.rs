//! The receding-horizon controller with preview: between rbf-coop and the bound, more
//! preview buys more, and it keeps clear of obstacles.

use finstab_baselines::bound::{self, BoundOptions};
use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::mpc::{Mpc, MpcOptions};
use finstab_baselines::{runner, GainRequest, GainsError, Mode};
use finstab_core::{Config, Sampled};

fn short() -> Config {
    let mut c = Config::default();
    c.sim.episode_s = 60.0;
    c.obstacles.mean_gap_s = Sampled::Fixed(15.0);
    c
}

fn rr(recs: &[runner::EpisodeRecord]) -> Vec<f64> {
    recs.iter().map(|r| r.stats.roll_reduction).collect()
}

#[test]
fn preview_buys_roll_reduction_between_the_reference_and_the_bound() {
    let cfgs = vec![short(); 2];
    let seed = 30;
    let mut rbf =
        AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset).unwrap();
    let r_ref = rr(&runner::evaluate(&cfgs, rbf.policy(), 1, seed, 1).unwrap());
    let r_bound = rr(&bound::evaluate(&cfgs, &BoundOptions::default(), seed, 1).unwrap());
    let mut shares = Vec::new();
    for h in [1.0, 5.0] {
        let opts = MpcOptions {
            horizon_s: h,
            ..MpcOptions::default()
        };
        let mut mpc = Mpc::new(&cfgs, opts).unwrap();
        mpc.prepare(seed).unwrap();
        let recs = runner::evaluate(&cfgs, &mut mpc, 1, seed, 1).unwrap();
        assert_eq!(mpc.failures(), 0);
        let r = rr(&recs);
        for (i, e) in recs.iter().enumerate() {
            assert_eq!(e.stats.violation_steps, 0, "H = {h}: env {i} touched");
            assert_eq!(e.stats.clipped_steps, 0, "H = {h}: env {i} was clipped");
            assert!(r[i] <= r_bound[i] + 1e-3, "H = {h}: above the bound");
        }
        let share: f64 = (0..2)
            .map(|i| (r[i] - r_ref[i]) / (r_bound[i] - r_ref[i]))
            .sum::<f64>()
            / 2.0;
        shares.push(share);
    }
    // 1 s of preview is already above the reference; 5 s close most of the gap.
    assert!(shares[0] > 0.0 && shares[1] > shares[0], "{shares:?}");
    assert!(shares[1] > 0.8, "{shares:?}");
}

#[test]
fn unprepared_or_bad_options_are_refused() {
    let cfgs = vec![short()];
    for bad in [
        MpcOptions {
            horizon_s: 0.0,
            ..MpcOptions::default()
        },
        MpcOptions {
            replan_steps: 0,
            ..MpcOptions::default()
        },
        MpcOptions {
            terminal_s: f64::NAN,
            ..MpcOptions::default()
        },
    ] {
        assert!(matches!(
            Mpc::new(&cfgs, bad),
            Err(GainsError::OutOfRange { .. })
        ));
    }
    let m = Mpc::new(&cfgs, MpcOptions::default()).unwrap();
    assert!(!m.is_prepared() && m.seed().is_none());
}

#[test]
fn without_the_uncertainty_preview_mpc_plans_with_f_zero() {
    let cfgs = vec![short(); 2];
    let seed = 31;
    let run = |cfgs: &[Config], preview_f: bool| {
        let opts = MpcOptions {
            uncertainty_preview: preview_f,
            ..MpcOptions::default()
        };
        let mut mpc = Mpc::new(cfgs, opts).unwrap();
        mpc.prepare(seed).unwrap();
        let recs = runner::evaluate(cfgs, &mut mpc, 1, seed, 1).unwrap();
        assert_eq!(mpc.failures(), 0);
        recs
    };
    let mut rbf =
        AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset).unwrap();
    let r_ref = rr(&runner::evaluate(&cfgs, rbf.policy(), 1, seed, 1).unwrap());
    let with_f = rr(&run(&cfgs, true));
    let without_f = rr(&run(&cfgs, false));
    for i in 0..2 {
        // f is over a third of the wave's roll acceleration: not knowing it costs, the wave
        // preview still pays.
        assert!(
            without_f[i] < with_f[i],
            "env {i}: {without_f:?} vs {with_f:?}"
        );
        assert!(
            without_f[i] > r_ref[i] + 0.05,
            "env {i}: {without_f:?} vs {r_ref:?}"
        );
    }
    // Where f is 0 anyway, the two plan the same episodes, bit for bit.
    let mut calm = cfgs.clone();
    for c in &mut calm {
        c.uncertainty.amplitude_rad_s2 = Sampled::Fixed(0.0);
    }
    let a = run(&calm, true);
    let b = run(&calm, false);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.stats, y.stats);
    }
}

#[test]
fn the_uncertainty_flag_is_zero_or_one() {
    let ask = |v: f64| {
        AnyPolicy::new(
            Kind::Mpc,
            &[short()],
            Mode::Cooperative,
            &GainRequest::Overrides(vec![("uncertainty_preview".into(), v)]),
        )
    };
    for bad in [0.5, 2.0, f64::NAN] {
        match ask(bad) {
            Err(e) => assert!(e.to_string().contains("uncertainty_preview"), "{e}"),
            Ok(_) => panic!("{bad} accepted"),
        }
    }
    for good in [0.0, 1.0] {
        let p = ask(good).unwrap();
        assert!(p
            .gains()
            .contains(&("uncertainty_preview".to_string(), good)));
    }
}

#[test]
fn with_the_configs_radar_error_it_plans_on_the_observations_forecast() {
    use finstab_core::{AutoresetMode, BatchEnv, Seeds, ACT_DIM, OBS_DIM};
    let mut cfg = short();
    cfg.obstacles.enabled = false;
    cfg.observation.wave_preview_s = 5.0;
    cfg.observation.wave_preview_error = true;
    let seed = 12;
    let cfgs = vec![cfg.clone(); 2];
    let mut mpc = Mpc::new(&cfgs, MpcOptions::default()).unwrap();
    mpc.prepare(seed).unwrap();
    // The env's own preview, step by step, equals the MPC's forecast at its samples.
    let mut env = BatchEnv::new(2, &cfg, AutoresetMode::Disabled, 1).unwrap();
    env.reset(Seeds::Base(seed), None).unwrap();
    let n2 = 2 * cfg.sim.substeps as usize;
    let mut checked = 0;
    for k in 0..300 {
        for i in 0..2 {
            let want = mpc.preview(i, k, 50).unwrap();
            let row = env.observation(i);
            for j in 0..11 {
                let got = row[OBS_DIM + j];
                let w = want[j * 5 * n2] as f32;
                assert!(
                    (got - w).abs() <= f32::EPSILON * w.abs().max(1e-6),
                    "step {k} env {i} sample {j}: {got} vs {w}"
                );
                checked += 1;
            }
        }
        env.step(&[0.1; 2 * ACT_DIM]).unwrap();
    }
    assert_eq!(checked, 300 * 2 * 11);
    // The forecast is not the wave.
    let mut exact_cfg = cfg.clone();
    exact_cfg.observation.wave_preview_error = false;
    let mut exact = Mpc::new(&[exact_cfg.clone()], MpcOptions::default()).unwrap();
    exact.prepare(seed).unwrap();
    assert_ne!(exact.preview(0, 100, 50), mpc.preview(0, 100, 50));
    // An error model of ε = 0 plans as the exact radar, bit for bit.
    let mut zero = cfg.clone();
    zero.observation.wave_preview_error_rms = 0.0;
    zero.observation.wave_preview_error_horizon_s = 600.0;
    zero.observation.wave_preview_error_exponent = 10.0;
    let mut a = Mpc::new(&[zero.clone()], MpcOptions::default()).unwrap();
    a.prepare(seed).unwrap();
    let ra = runner::evaluate(&[zero], &mut a, 1, seed, 1).unwrap();
    let re = runner::evaluate(&[exact_cfg], &mut exact, 1, seed, 1).unwrap();
    assert_eq!(
        ra[0].stats.roll_reduction.to_bits(),
        re[0].stats.roll_reduction.to_bits()
    );
    // With the error it does worse than with the exact radar, still better than rbf-coop.
    let r_err = rr(&runner::evaluate(&cfgs, &mut mpc, 1, seed, 1).unwrap());
    let mut ex2 = Mpc::new(&vec![exact_cfg_clone(&cfg); 2], MpcOptions::default()).unwrap();
    ex2.prepare(seed).unwrap();
    let r_ex =
        rr(&runner::evaluate(&vec![exact_cfg_clone(&cfg); 2], &mut ex2, 1, seed, 1).unwrap());
    let mut rbf =
        AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset).unwrap();
    let r_ref = rr(&runner::evaluate(&cfgs, rbf.policy(), 1, seed, 1).unwrap());
    for i in 0..2 {
        assert!(
            r_err[i] < r_ex[i],
            "env {i}: {} vs exact {}",
            r_err[i],
            r_ex[i]
        );
        assert!(
            r_err[i] > r_ref[i],
            "env {i}: {} vs rbf-coop {}",
            r_err[i],
            r_ref[i]
        );
    }
}

fn exact_cfg_clone(c: &Config) -> Config {
    let mut c = c.clone();
    c.observation.wave_preview_error = false;
    c
}

#[test]
fn a_late_measurement_is_carried_to_the_present_through_the_commands_sent() {
    // One step of latency costs the MPC little: it predicts the state from the commands it
    // sent since the measurement (planning from the stale state instead cost it about 35
    // points on the default sea).
    let mut cfg = short();
    cfg.obstacles.enabled = false;
    let mut late = cfg.clone();
    late.observation.latency_steps = 2;
    let seed = 5;
    let run = |c: &Config| {
        let cfgs = vec![c.clone(); 2];
        let mut mpc = Mpc::new(&cfgs, MpcOptions::default()).unwrap();
        mpc.prepare(seed).unwrap();
        rr(&runner::evaluate(&cfgs, &mut mpc, 1, seed, 1).unwrap())
    };
    let (now, then) = (run(&cfg), run(&late));
    for i in 0..2 {
        assert!(
            then[i] > now[i] - 0.05,
            "env {i}: {} late vs {} now",
            then[i],
            now[i]
        );
        assert!(then[i] != now[i]);
    }
}
