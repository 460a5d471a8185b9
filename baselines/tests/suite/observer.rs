//! `mpc-observer`, the receding-horizon controller without clairvoyance: its disturbance
//! model splits the configured sea's spectrum and keeps its variance; its filter recovers
//! the disturbance from the measured motion; it is causal (an episode whose waves change
//! after t gets the same commands before t, with and without sensor noise); it beats
//! rbf-coop, stays below the bound and keeps clear of obstacles; its options are checked by
//! name.

use finstab_baselines::bound::{self, BoundOptions};
use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::observer::{disturbance_modes, MpcObserver, ObserverOptions, FIT_BAND};
use finstab_baselines::{runner, GainRequest, GainsError, Mode, Policy};
use finstab_core::inputs::{record, EpisodeInputs};
use finstab_core::waves::SeaParams;
use finstab_core::{AutoresetMode, BatchEnv, Config, Sampled, Seeds, OBS_DIM};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

fn short(episode_s: f64) -> Config {
    let mut c = Config::default();
    c.sim.episode_s = episode_s;
    c.obstacles.enabled = false;
    c
}

fn rr(recs: &[runner::EpisodeRecord]) -> Vec<f64> {
    let mut v: Vec<(usize, f64)> = recs
        .iter()
        .map(|r| (r.env, r.stats.roll_reduction))
        .collect();
    v.sort_by_key(|p| p.0);
    v.into_iter().map(|p| p.1).collect()
}

#[test]
fn the_modes_split_the_configured_spectrum_and_keep_its_variance() {
    let cfg = Config::default();
    let params = {
        let mut env = BatchEnv::new(1, &cfg, AutoresetMode::Disabled, 1).unwrap();
        env.reset(Seeds::Base(0), None).unwrap();
        *env.episode_params(0)
    };
    // The disturbance variance by an independent quadrature (Simpson, 20 001 points): beam
    // sea, so the encounter frequency is the wave frequency.
    let sea = SeaParams {
        spectrum: cfg.waves.spectrum,
        hs_m: params.hs_m,
        t0_s: params.t0_s,
        gamma: params.jonswap_gamma,
    };
    let g = cfg.sim.gravity_m_s2;
    let gain = cfg.ship.c1_value(g) / cfg.ship.inertia_kg_m2 * params.slope_factor;
    let (lo, hi) = (FIT_BAND.0 * sea.omega_peak(), FIT_BAND.1 * sea.omega_peak());
    let n = 20_000;
    let h = (hi - lo) / n as f64;
    let want: f64 = (0..=n)
        .map(|i| {
            let w = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            w * sea.slope_density(lo + i as f64 * h, g)
        })
        .sum::<f64>()
        * h
        / 3.0
        * gain
        * gain;
    for m in [1, 4, 128] {
        let modes = disturbance_modes(&cfg, &params, m);
        assert_eq!(modes.len(), m);
        let total: f64 = modes.iter().map(|x| x.variance).sum();
        assert!(
            (total / want - 1.0).abs() < 1e-3,
            "{m} modes: {total} vs {want}"
        );
        assert!(modes
            .windows(2)
            .all(|w| w[0].omega_rad_s < w[1].omega_rad_s));
        // Equal shares of the variance.
        for x in &modes {
            assert!(
                (x.variance / (total / m as f64) - 1.0).abs() < 0.05,
                "{x:?}"
            );
        }
    }
    // The disturbance's rms is the wave moment's: C1 α_m / I of a sea-state-5 sea.
    let rms = want.sqrt();
    assert!(rms > 0.02 && rms < 0.06, "{rms} rad/s²");
    // A calm sea has no modes.
    let mut calm = cfg.clone();
    calm.waves.spectrum = finstab_core::config::Spectrum::None;
    assert!(disturbance_modes(&calm, &params, 8).is_empty());
}

#[test]
fn each_modes_discretisation_keeps_its_stationary_variance() {
    let cfg = Config::default();
    let params = {
        let mut env = BatchEnv::new(1, &cfg, AutoresetMode::Disabled, 1).unwrap();
        env.reset(Seeds::Base(1), None).unwrap();
        *env.episode_params(0)
    };
    for m in disturbance_modes(&cfg, &params, 16) {
        // The oscillator driven by white noise of intensity σ² has the stationary
        // covariance diag(σ²/(4ζω³), σ²/(4ζω)): it must be a fixed point of P = Φ P Φᵀ + Q.
        let w = m.omega_rad_s;
        let p = nalgebra::Matrix2::new(m.variance, 0.0, 0.0, m.variance * w * w);
        let phi = m.transition(0.1);
        let next = phi * p * phi.transpose() + m.noise(0.1);
        let err = (next - p).abs().max() / p.abs().max();
        assert!(err < 1e-6, "{m:?}: {err}");
        // Φ(t) Φ(s) = Φ(t + s).
        let e = (m.transition(0.03) * m.transition(0.07) - phi).abs().max();
        assert!(e < 1e-12, "{e}");
    }
}

/// The observation the env gives of a state without obstacles (its layout, float32), with
/// the measured entries' noise `noise` added.
fn observe(inp: &EpisodeInputs, s: [f64; 4], noise: [f64; 4]) -> [f32; OBS_DIM] {
    let m = inp.max_angle_rad as f32;
    let pi = std::f32::consts::PI;
    [
        ((s[0] + noise[0]) as f32).clamp(-pi, pi),
        ((s[1] + noise[1]) as f32).clamp(-pi, pi),
        ((s[2] + noise[2]) as f32).clamp(-m, m),
        ((s[3] + noise[3]) as f32).clamp(-m, m),
        -m,
        m,
        -m,
        m,
        10.0,
        0.0,
        inp.params.speed_m_s as f32,
    ]
}

/// A closed loop of `policy` on the world `inp` (the env's own arithmetic,
/// [`EpisodeInputs::roll_step`]), with measurement noise of standard deviation `noise_std`
/// (rad, rad/s, rad, rad) from a stream of its own: the actions and the roll at every step.
fn closed_loop(
    inp: &EpisodeInputs,
    policy: &mut dyn Policy,
    noise_std: [f64; 4],
) -> (Vec<[f64; 2]>, Vec<f64>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    let mut s = [inp.initial_roll_rad, inp.initial_roll_rate_rad_s, 0.0, 0.0];
    policy.reset_env(0);
    let (mut actions, mut roll) = (Vec::new(), Vec::new());
    for k in 0..inp.steps {
        let n: [f64; 4] = std::array::from_fn(|j| {
            let z: f64 = StandardNormal.sample(&mut rng);
            noise_std[j] * z
        });
        let row = observe(inp, s, n);
        let mut a = [0.0; 2];
        policy.act(&row, &mut a);
        actions.push(a);
        let cmd = inp.command(k, a);
        let (x, v) = inp.roll_step(k, (s[0], s[1]), [s[2], s[3]], cmd);
        let f = inp.fin_at([s[2], s[3]], cmd, inp.dt_s);
        s = [x, v, f[0], f[1]];
        roll.push(x);
    }
    (actions, roll)
}

#[test]
fn it_is_causal_waves_changed_after_t_leave_the_commands_before_t() {
    let mut cfg = short(40.0);
    let seed = 7;
    let world = record(&cfg, seed).unwrap();
    // The closed loop is the env's: the same roll as the env run with the controller.
    let mut ob = MpcObserver::new(std::slice::from_ref(&cfg), ObserverOptions::default()).unwrap();
    ob.prepare(seed).unwrap();
    let (_, roll) = closed_loop(&world, &mut ob, [0.0; 4]);
    ob.prepare(seed).unwrap();
    let env =
        runner::rollout(std::slice::from_ref(&cfg), &mut ob, 200, seed, 1, |_, _| {}).unwrap();
    assert_eq!(
        &env.roll_rad[..200],
        &roll[..200],
        "the closed loop is not the env's"
    );

    // The waves after t = 20 s replaced by another sea's.
    let other = record(&cfg, seed + 1000).unwrap();
    let t_step = 200;
    let n2 = world.half_steps();
    let mut changed = world.clone();
    changed.alpha_rad[t_step * n2 + 1..].copy_from_slice(&other.alpha_rad[t_step * n2 + 1..]);
    let noise = [
        0.05f64.to_radians(),
        0.05f64.to_radians(),
        0.1f64.to_radians(),
        0.1f64.to_radians(),
    ];
    for (std, what) in [([0.0; 4], "exact"), (noise, "noisy")] {
        cfg.observation.roll_noise_std_deg = if what == "exact" { 0.0 } else { 0.05 };
        cfg.observation.roll_rate_noise_std_deg_s = cfg.observation.roll_noise_std_deg;
        let run = |inp: &EpisodeInputs| {
            let mut ob =
                MpcObserver::new(std::slice::from_ref(&cfg), ObserverOptions::default()).unwrap();
            ob.prepare(seed).unwrap();
            closed_loop(inp, &mut ob, std).0
        };
        let (a, b) = (run(&world), run(&changed));
        // The action of step k is decided on the observation after step k − 1: the first
        // step whose observation sees the change is t_step + 1.
        assert_eq!(
            a[..=t_step],
            b[..=t_step],
            "{what}: the commands before t changed"
        );
        assert_ne!(
            a[t_step + 1..],
            b[t_step + 1..],
            "{what}: the change went unseen"
        );
    }
}

#[test]
fn it_beats_rbf_coop_stays_below_the_bound_and_keeps_clear_of_obstacles() {
    let seed = 40;
    let mut cfg = short(60.0);
    cfg.obstacles.enabled = true;
    cfg.obstacles.mean_gap_s = Sampled::Fixed(15.0);
    let cfgs = vec![cfg; 2];
    let mut rbf =
        AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset).unwrap();
    let r_ref = rr(&runner::evaluate(&cfgs, rbf.policy(), 1, seed, 1).unwrap());
    let r_bound = rr(&bound::evaluate(&cfgs, &BoundOptions::default(), seed, 1).unwrap());
    let mut ob = AnyPolicy::new(
        Kind::Observer,
        &cfgs,
        Mode::Cooperative,
        &GainRequest::Preset,
    )
    .unwrap();
    assert!(ob.is_seeded());
    ob.prepare(seed).unwrap();
    let recs = runner::evaluate(&cfgs, ob.policy(), 1, seed, 1).unwrap();
    let r = rr(&recs);
    for (i, e) in recs.iter().enumerate() {
        assert_eq!(e.stats.violation_steps, 0, "env {i} touched an obstacle");
        assert!(r[i] <= r_bound[i] + 1e-3, "env {i} above the bound");
        assert!(
            r[i] > r_ref[i] + 0.05,
            "env {i}: {} vs rbf-coop {}",
            r[i],
            r_ref[i]
        );
    }
    assert!(ob.gains().iter().any(|(k, v)| *k == "modes" && *v == 128.0));
}

/// `configs` with the `sensors-realistic` preset's noise and latency.
fn with_realistic_sensors(configs: &[Config]) -> Vec<Config> {
    configs
        .iter()
        .map(|c| {
            let mut v = c.to_value();
            v["preset"] = "sensors-realistic".into();
            for k in [
                "roll_noise_std_deg",
                "roll_rate_noise_std_deg_s",
                "fin_angle_noise_std_deg",
                "latency_steps",
                "wave_preview_error",
            ] {
                v["observation"][k] = Config::preset("sensors-realistic").unwrap().to_value()
                    ["observation"][k]
                    .clone();
            }
            Config::from_value(&v).unwrap()
        })
        .collect()
}

/// mpc-observer's roll reductions on `cfgs` (env i seeded `seed + i`).
fn observer_rr(cfgs: &[Config], opts: ObserverOptions, seed: u64) -> Vec<f64> {
    let mut ob = MpcObserver::new(cfgs, opts).unwrap();
    ob.prepare(seed).unwrap();
    rr(&runner::evaluate(cfgs, &mut ob, 1, seed, 1).unwrap())
}

#[test]
fn realistic_sensors_cost_it_little_on_a_short_episode() {
    let seed = 50;
    let exact = vec![short(60.0); 2];
    let noisy = with_realistic_sensors(&exact);
    let out: Vec<Vec<f64>> = [&exact, &noisy]
        .into_iter()
        .map(|cfgs| observer_rr(cfgs, ObserverOptions::default(), seed))
        .collect();
    for i in 0..2 {
        // A few points at most (the manual's tables measure it on 16 full episodes).
        assert!(out[1][i] > out[0][i] - 0.1, "env {i}: {:?}", out);
        assert!(out[1][i] != out[0][i]);
    }
}

#[test]
fn unprepared_or_bad_options_are_refused_by_name() {
    let cfgs = vec![short(10.0)];
    for (bad, key) in [
        (
            ObserverOptions {
                horizon_s: 0.0,
                ..ObserverOptions::default()
            },
            "horizon_s",
        ),
        (
            ObserverOptions {
                modes: 0,
                ..ObserverOptions::default()
            },
            "modes",
        ),
        (
            ObserverOptions {
                modes: 257,
                ..ObserverOptions::default()
            },
            "modes",
        ),
        (
            ObserverOptions {
                model_noise_rad_s2: -1.0,
                ..ObserverOptions::default()
            },
            "model_noise_rad_s2",
        ),
        (
            ObserverOptions {
                measurement_noise_factor: 0.0,
                ..ObserverOptions::default()
            },
            "measurement_noise_factor",
        ),
        (
            ObserverOptions {
                measurement_noise_factor: f64::NAN,
                ..ObserverOptions::default()
            },
            "measurement_noise_factor",
        ),
    ] {
        match MpcObserver::new(&cfgs, bad) {
            Err(GainsError::OutOfRange { key: k, .. }) => assert_eq!(k, key),
            other => panic!("{key}: {other:?}"),
        }
    }
    // Unprepared, it holds the fins at zero.
    let mut ob = MpcObserver::new(&cfgs, ObserverOptions::default()).unwrap();
    assert_eq!(ob.seed(), None);
    let mut a = [1.0; 2];
    ob.act(&[0.1f32; OBS_DIM], &mut a);
    assert_eq!(a, [0.0; 2]);
}

#[test]
fn told_what_another_policy_sent_its_filter_follows_the_ship() {
    // rbf-coop drives; mpc-observer labels every state (DAgger's expert). Told the actions
    // sent, its estimate of the disturbance stays the truth's; left to believe its own, it
    // drifts.
    let cfg = short(60.0);
    let seed = 3;
    let truth = {
        let inp = record(&cfg, seed).unwrap();
        let n2 = inp.half_steps();
        (0..inp.steps)
            .map(|k| {
                let j = k * n2;
                -inp.c1 * inp.inv_inertia * inp.alpha_rad[j] + inp.uncertainty_rad_s2[j]
            })
            .collect::<Vec<f64>>()
    };
    let r2 = |told: bool| {
        let cfgs = vec![cfg.clone()];
        let mut ob = MpcObserver::new(&cfgs, ObserverOptions::default()).unwrap();
        ob.prepare(seed).unwrap();
        let mut rbf =
            AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset).unwrap();
        let mut env = BatchEnv::new(1, &cfg, AutoresetMode::Disabled, 1).unwrap();
        env.reset(Seeds::Base(seed), None).unwrap();
        ob.reset_env(0);
        rbf.policy().reset_env(0);
        let (mut se, mut ss) = (0.0, 0.0);
        for (k, &d) in truth.iter().enumerate().take(truth.len() - 1) {
            let (mut label, mut a) = ([0.0; 2], [0.0; 2]);
            ob.act(env.plain_observations(), &mut label);
            rbf.policy().act(env.plain_observations(), &mut a);
            if told {
                ob.set_sent(&a).unwrap();
            }
            if let Some((from, f)) = ob.last_forecast(0) {
                if from == k && k > 100 {
                    se += (f[0] - d).powi(2);
                    ss += d * d;
                }
            }
            env.step(&a).unwrap();
        }
        1.0 - se / ss
    };
    let (told, untold) = (r2(true), r2(false));
    assert!(told > 0.99, "told: R² {told}");
    assert!(untold < told - 0.05, "untold: R² {untold} vs told {told}");
    // Bad input is refused by name, changing nothing.
    let mut ob = MpcObserver::new(std::slice::from_ref(&cfg), ObserverOptions::default()).unwrap();
    for bad in [vec![0.0; 3], vec![f64::NAN, 0.0]] {
        match ob.set_sent(&bad) {
            Err(finstab_baselines::bound::BoundError::InvalidArgument { argument, .. }) => {
                assert_eq!(argument, "actions")
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn the_measurement_noise_factor_acts_only_on_noisy_sensors() {
    // With exact sensors the filter's R stays at the float32 floor whatever the factor:
    // bit-identical episodes. With noisy ones the factor changes what it does.
    let seed = 60;
    let exact = vec![short(20.0); 2];
    let noisy = with_realistic_sensors(&exact);
    let factor = |f: f64| ObserverOptions {
        measurement_noise_factor: f,
        ..ObserverOptions::default()
    };
    let bits = |v: Vec<f64>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(observer_rr(&exact, factor(1.0), seed)),
        bits(observer_rr(&exact, factor(4.0), seed))
    );
    assert_ne!(
        bits(observer_rr(&noisy, factor(1.0), seed)),
        bits(observer_rr(&noisy, factor(4.0), seed))
    );
}
