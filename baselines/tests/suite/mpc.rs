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
        assert!(p.gains().contains(&("uncertainty_preview", good)));
    }
}
