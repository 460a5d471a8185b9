//! The Lyapunov argument of the RBF sliding-mode controller, checked numerically on the model
//! where its assumptions hold (the `paper` preset: fins strong enough not to stay saturated,
//! no rate limit): the sliding variable reaches the boundary layer |s| ≤ Δ and stays there,
//! and the adaptive weights stay bounded over a long run. Also: no NaN when the fins saturate
//! for good (the paper's gains on the `realistic` preset).

use finstab_baselines::rbf::{RbfSmc, RbfSmcGains};
use finstab_baselines::{Mode, Policy};
use finstab_core::{AutoresetMode, BatchEnv, Config, Sampled, Seeds, ACT_DIM};

/// Runs `steps` steps and returns per-step (time, s, ‖Ŵ‖).
fn run(cfg: &Config, gains: RbfSmcGains, n: usize, steps: usize) -> Vec<Vec<(f64, f64, f64)>> {
    let cfgs = vec![cfg.clone(); n];
    let mut env = BatchEnv::with_configs(&cfgs, AutoresetMode::Disabled, 0).unwrap();
    env.reset(Seeds::Base(0), None).unwrap();
    let mut p = RbfSmc::new(&cfgs, Mode::Rbf, gains);
    let mut a = vec![0.0; n * ACT_DIM];
    let mut out = vec![Vec::with_capacity(steps); n];
    for _ in 0..steps {
        p.act(env.observations(), &mut a);
        assert!(a.iter().all(|x| x.is_finite()));
        env.step(&a).unwrap();
        for (i, o) in out.iter_mut().enumerate() {
            let st = p.state(i);
            let w = st.weights.iter().map(|w| w * w).sum::<f64>().sqrt();
            assert!(st.s.is_finite() && w.is_finite() && st.u.is_finite());
            o.push((env.info(i).time_s, st.s, w));
        }
    }
    out
}

#[test]
fn sliding_variable_reaches_and_stays_in_the_boundary_layer() {
    for kn in [9.0, 18.0] {
        let mut c = Config::preset("paper").unwrap();
        c.ship.speed_kn = Sampled::Fixed(kn);
        c.obstacles.enabled = false;
        let g = RbfSmcGains::PAPER;
        let runs = run(&c, g, 4, 20_000);
        for r in &runs {
            // It starts outside the layer (e = −0.2 rad: s = −3 rad/s).
            assert!(r[0].1.abs() > g.delta);
            // While the fins saturate in the initial decay the reaching condition cannot hold,
            // so s may cross the layer's edge a few times; then it stays inside for good.
            let last_out = r
                .iter()
                .rposition(|x| x.1.abs() > g.delta)
                .expect("starts outside");
            let t_in = r[last_out + 1].0;
            assert!(
                t_in < 15.0,
                "{kn} kn: s stays in the boundary layer only from {t_in} s"
            );
            // Inside the layer, the waves keep s far smaller than Δ.
            let tail = r[r.len() / 2..]
                .iter()
                .map(|x| x.1.abs())
                .fold(0.0, f64::max);
            assert!(
                tail < 0.1 * g.delta,
                "{kn} kn: |s| up to {tail} in steady state"
            );
        }
    }
}

#[test]
fn adaptive_weights_stay_bounded_over_a_long_run() {
    let mut c = Config::preset("paper").unwrap();
    c.obstacles.enabled = false;
    c.sim.episode_s = 2000.0; // 200 000 steps of 0.01 s
    c.uncertainty.amplitude_rad_s2 = Sampled::Fixed(0.2); // ten times the paper's
    let runs = run(&c, RbfSmcGains::PAPER, 2, 200_000);
    for r in &runs {
        let half = r.len() / 2;
        let first = r[..half].iter().map(|x| x.2).fold(0.0, f64::max);
        let second = r[half..].iter().map(|x| x.2).fold(0.0, f64::max);
        assert!(first > 0.0, "the weights adapt");
        assert!(second < 100.0, "‖Ŵ‖ = {second}");
        // No drift: the second half does not exceed the first by more than a few percent.
        assert!(
            second <= 1.05 * first + 1e-9,
            "‖Ŵ‖ grows: {first} then {second}"
        );
    }
}

#[test]
fn no_nan_when_the_fins_saturate() {
    // The paper's gains on the realistic hull saturate the fins almost always; the paper's γ
    // then winds the weights up, but nothing becomes NaN and the actions stay in range.
    let mut c = Config::default();
    c.sim.episode_s = 1000.0;
    let runs = run(&c, RbfSmcGains::PAPER, 3, 10_000);
    for r in &runs {
        assert!(r.iter().all(|x| x.1.is_finite() && x.2.is_finite()));
    }
}
