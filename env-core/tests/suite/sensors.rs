//! The sensors (`observation.history_steps`, `observation.wave_preview_s`): the history is
//! the plain env's past observations (newest first, padded as configured, through every
//! autoreset mode, with the final observations of `SameStep`), the preview is the episode's
//! wave ahead, both bit-identical for any thread count and batch split; the plain
//! observation stays the first 11 entries; bad keys are refused by name.

use crate::common;

use common::{actions, snapshot, split_run};
use finstab_core::config::HistoryPadding;
use finstab_core::waves::slope_at;
use finstab_core::{
    observation_bounds, observation_dim, observation_names, AutoresetMode, BatchEnv, Config,
    EnvError, Sampled, Seeds, OBS_DIM,
};

/// Short episodes (many autoresets), some capsizes, obstacles often.
fn busy() -> Config {
    let mut c = Config::preset("train").unwrap();
    c.sim.episode_s = 6.0;
    c.obstacles.mean_gap_s = Sampled::Range(0.0, 5.0);
    c.initial.roll_rad = Sampled::Range(-0.2, 0.2);
    c.sim.capsize_deg = 15.0;
    c.waves.sea_state = Some(finstab_core::SampledInt::Range(5, 6));
    c.waves.slope_factor = Sampled::Range(1.0, 2.0);
    c
}

fn with_sensors(mut c: Config, k: u32, padding: HistoryPadding, preview_s: f64) -> Config {
    c.observation.history_steps = k;
    c.observation.history_padding = padding;
    c.observation.wave_preview_s = preview_s;
    c
}

/// The history a frame stack over the plain env would hold, newest first: the last `k + 1`
/// plain observations of the current episode, padded with the first one (`Reset`) or zeros.
fn stacked(episode: &[Vec<f32>], k: usize, padding: HistoryPadding) -> Vec<f32> {
    let mut out = Vec::new();
    for back in 0..=k {
        if back < episode.len() {
            out.extend_from_slice(&episode[episode.len() - 1 - back]);
        } else {
            match padding {
                HistoryPadding::Reset => out.extend_from_slice(&episode[0]),
                HistoryPadding::Zero => out.extend(std::iter::repeat_n(0.0, OBS_DIM)),
            }
        }
    }
    out
}

#[test]
fn history_is_the_plain_envs_past_in_every_autoreset_mode() {
    let n = 5;
    let k = 3;
    for padding in [HistoryPadding::Reset, HistoryPadding::Zero] {
        for mode in AutoresetMode::ALL {
            let plain_cfg = busy();
            let cfg = with_sensors(busy(), k as u32, padding, 0.0);
            let mut plain = BatchEnv::new(n, &plain_cfg, mode, 1).unwrap();
            let mut env = BatchEnv::new(n, &cfg, mode, 1).unwrap();
            assert_eq!(env.obs_dim(), (k + 1) * OBS_DIM);
            plain.reset(Seeds::Base(7), None).unwrap();
            env.reset(Seeds::Base(7), None).unwrap();
            let mut episodes: Vec<Vec<Vec<f32>>> = (0..n)
                .map(|i| vec![plain.observation(i).to_vec()])
                .collect();
            let (mut ends, mut finals) = (0, 0);
            for step in 0..400 {
                if mode == AutoresetMode::Disabled {
                    let ended: Vec<bool> = (0..n).map(|i| plain.needs_reset(i)).collect();
                    if ended.iter().any(|&e| e) {
                        plain.reset(Seeds::Continue, Some(&ended)).unwrap();
                        env.reset(Seeds::Continue, Some(&ended)).unwrap();
                        for i in (0..n).filter(|&i| ended[i]) {
                            episodes[i] = vec![plain.observation(i).to_vec()];
                        }
                    }
                }
                let a = actions(n, step);
                plain.step(&a).unwrap();
                env.step(&a).unwrap();
                for (i, episode) in episodes.iter_mut().enumerate() {
                    let frame = plain.observation(i).to_vec();
                    if let Some((fin, _)) = plain.final_step(i) {
                        // SameStep: the old episode's last observation, then the new one's first.
                        episode.push(fin.to_vec());
                        let (got, _) = env.final_step(i).expect("a final observation");
                        assert_eq!(got, stacked(episode, k, padding), "final, env {i}");
                        finals += 1;
                        *episode = vec![frame];
                    } else if plain.was_reset(i) {
                        *episode = vec![frame];
                    } else {
                        episode.push(frame);
                    }
                    if plain.terminated(i) || plain.truncated(i) {
                        ends += 1;
                    }
                    assert_eq!(
                        env.observation(i),
                        &stacked(episode, k, padding)[..],
                        "{mode:?} {padding:?} step {step} env {i}"
                    );
                    // Everything else is the plain env's.
                    assert_eq!(env.reward(i).to_bits(), plain.reward(i).to_bits());
                    assert_eq!(format!("{:?}", env.info(i)), format!("{:?}", plain.info(i)));
                }
            }
            assert!(ends > 20, "{mode:?}: only {ends} episode ends");
            assert_eq!(finals > 0, mode == AutoresetMode::SameStep);
        }
    }
}

#[test]
fn preview_is_the_episodes_wave_ahead() {
    let n = 3;
    let mut cfg = with_sensors(busy(), 0, HistoryPadding::Reset, 5.0);
    cfg.observation.wave_preview_spacing_s = 0.5;
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        let mut env = BatchEnv::new(n, &cfg, mode, 1).unwrap();
        assert_eq!(env.obs_dim(), OBS_DIM + 11);
        env.reset(Seeds::Base(3), None).unwrap();
        let mut worst: f64 = 0.0;
        let mut checked = 0;
        for step in 0..300 {
            env.step(&actions(n, step)).unwrap();
            for i in 0..n {
                let row = env.observation(i);
                let t = env.time_s(i);
                let comps = env.wave_components(i);
                for j in 0..11 {
                    let want = slope_at(comps, t + j as f64 * 0.5) as f32;
                    let got = row[OBS_DIM + j];
                    // One float32 rounding apart at most.
                    let tol = f32::EPSILON * want.abs().max(1e-6);
                    worst = worst.max(((got - want).abs() / tol) as f64);
                    assert!(
                        (got - want).abs() <= tol,
                        "step {step} env {i} +{j}: {got} vs {want}"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 9000);
        assert!(worst <= 1.0);
        // The wave is a real sea (not zero).
        let row = env.observation(0);
        assert!(row[OBS_DIM..].iter().any(|v| v.abs() > 1e-3));
    }
}

#[test]
fn final_observation_equals_next_steps_last_one() {
    // One env in SameStep and in NextStep mode with the same actions: NextStep shows the
    // ended episode's last observation (history and preview included) and resets on the next
    // step, ignoring its action; SameStep keeps that observation as the final one.
    let mut cfg = with_sensors(busy(), 1, HistoryPadding::Reset, 2.0);
    cfg.observation.wave_preview_spacing_s = 1.0;
    let mut same = BatchEnv::new(1, &cfg, AutoresetMode::SameStep, 1).unwrap();
    let mut next = BatchEnv::new(1, &cfg, AutoresetMode::NextStep, 1).unwrap();
    same.reset(Seeds::Base(11), None).unwrap();
    next.reset(Seeds::Base(11), None).unwrap();
    let mut seen = 0;
    for step in 0..400 {
        let a = actions(1, step);
        next.step(&a).unwrap();
        if next.was_reset(0) {
            // SameStep reset in the step before: both are at the new episode's start.
            assert_eq!(same.observation(0), next.observation(0), "step {step}");
            continue;
        }
        same.step(&a).unwrap();
        match same.final_step(0) {
            Some((fin, _)) => {
                assert_eq!(fin, next.observation(0), "step {step}");
                seen += 1;
            }
            None => assert_eq!(same.observation(0), next.observation(0), "step {step}"),
        }
    }
    assert!(seen > 5, "{seen} episode ends");
}

#[test]
fn identical_for_any_thread_count_and_batch_split() {
    let cfg = with_sensors(busy(), 2, HistoryPadding::Zero, 3.0);
    let n = 1024; // parallel sensors from 512 envs on
    let run = |threads: usize, lo: usize, count: usize| split_run(&cfg, threads, lo, count);
    let want = run(1, 0, n);
    assert!(want == run(2, 0, n), "2 threads differ");
    assert!(want == run(0, 0, n), "all cores differ");
    // The same envs as the tail of a batch of 600 starting at env 424.
    assert!(want == run(2, n - 600, 600), "a batch split differs");
}

#[test]
fn spaces_and_names_follow_the_config() {
    let cfg = with_sensors(Config::default(), 4, HistoryPadding::Reset, 5.0);
    let d = 5 * OBS_DIM + 11;
    assert_eq!(observation_dim(&cfg), d);
    assert_eq!(observation_names(&cfg).len(), d);
    let env = BatchEnv::new(2, &cfg, AutoresetMode::NextStep, 1).unwrap();
    assert_eq!(env.obs_dim(), d);
    let (lo, hi) = env.observation_bounds();
    assert_eq!((lo.len(), hi.len()), (d, d));
    assert_eq!((lo.clone(), hi.clone()), observation_bounds(&cfg));
    let mut env = env;
    env.reset(Seeds::Base(0), None).unwrap();
    for step in 0..300 {
        env.step(&actions(2, step)).unwrap();
        assert_eq!(env.observations().len(), 2 * d);
        for (k, v) in env.observations().iter().enumerate() {
            assert!(
                *v >= lo[k % d] && *v <= hi[k % d],
                "entry {} out of bounds",
                k % d
            );
        }
    }
    // The plain layout is unchanged.
    let plain = Config::default();
    assert_eq!(observation_dim(&plain), OBS_DIM);
    assert_eq!(observation_bounds(&plain).0.len(), OBS_DIM);
}

#[test]
fn bad_sensor_keys_are_refused_by_name() {
    let field_of = |c: &Config| match c.validate() {
        Err(finstab_core::ConfigError::Invalid { field, .. }) => field,
        other => panic!("expected an invalid field, got {other:?}"),
    };
    let mut c = Config::default();
    c.observation.history_steps = 65;
    assert_eq!(field_of(&c), "observation.history_steps");
    let mut c = Config::default();
    c.observation.wave_preview_s = -1.0;
    assert_eq!(field_of(&c), "observation.wave_preview_s");
    let mut c = Config::default();
    c.observation.wave_preview_s = 5.0;
    c.observation.wave_preview_spacing_s = 0.25; // 2.5 control steps
    assert_eq!(field_of(&c), "observation.wave_preview_spacing_s");
    let mut c = Config::default();
    c.observation.wave_preview_s = 1.2; // 2.4 spacings
    assert_eq!(field_of(&c), "observation.wave_preview_s");
    // Spacing is not checked against dt while the preview is off.
    let mut c = Config::default();
    c.observation.wave_preview_spacing_s = 0.25;
    assert!(c.validate().is_ok());
    // Shapes must agree across a batch.
    let a = Config::default();
    let b = with_sensors(Config::default(), 1, HistoryPadding::Reset, 0.0);
    match BatchEnv::with_configs(&[a, b], AutoresetMode::NextStep, 1) {
        Err(EnvError::IncompatibleConfig { env, field }) => {
            assert_eq!((env, field), (1, "observation.history_steps"));
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("accepted"),
    }
}

#[test]
fn snapshots_carry_the_sensors() {
    let cfg = with_sensors(busy(), 2, HistoryPadding::Reset, 2.0);
    let mut env = BatchEnv::new(3, &cfg, AutoresetMode::NextStep, 1).unwrap();
    env.reset(Seeds::Base(5), None).unwrap();
    for step in 0..30 {
        env.step(&actions(3, step)).unwrap();
    }
    let mut copy = env.try_clone().unwrap();
    for step in 30..90 {
        let a = actions(3, step);
        env.step(&a).unwrap();
        copy.step(&a).unwrap();
        assert!(snapshot(&env, 0..3) == snapshot(&copy, 0..3), "step {step}");
    }
}

#[test]
fn shield_weight_penalises_how_far_the_shield_moved_the_command() {
    let n = 4;
    let plain_cfg = busy();
    let mut cfg = busy();
    cfg.reward.shield_weight = 10.0;
    let mut plain = BatchEnv::new(n, &plain_cfg, AutoresetMode::NextStep, 1).unwrap();
    let mut env = BatchEnv::new(n, &cfg, AutoresetMode::NextStep, 1).unwrap();
    plain.reset(Seeds::Base(2), None).unwrap();
    env.reset(Seeds::Base(2), None).unwrap();
    let max = cfg.fins.max_angle_deg.to_radians();
    let mut moved_steps = 0;
    for step in 0..600 {
        let a = actions(n, step);
        plain.step(&a).unwrap();
        env.step(&a).unwrap();
        for i in 0..n {
            assert_eq!(env.observation(i), plain.observation(i));
            if env.was_reset(i) {
                assert_eq!(env.reward(i), 0.0);
                continue;
            }
            let cmd = env.info(i).fin_command_rad;
            let mut excess = 0.0;
            for p in 0..2 {
                let m = (a[i * 2 + p].clamp(-1.0, 1.0) * max - cmd[p]) / max;
                excess += m * m;
            }
            if excess > 0.0 {
                moved_steps += 1;
            }
            let want = plain.reward(i) - 10.0 * excess;
            assert!(
                (env.reward(i) - want).abs() <= 1e-12 * want.abs().max(1.0),
                "step {step} env {i}"
            );
        }
    }
    assert!(moved_steps > 50, "{moved_steps} steps with a projection");
}

#[test]
fn uncertainty_preview_is_the_kernels_uncertainty_ahead() {
    // The recorded inputs hold f as the kernel integrates it (its phasor, at every half
    // substep): the preview's samples are those values ahead, to float32 rounding.
    let mut cfg = Config::preset("train").unwrap();
    cfg.uncertainty.amplitude_rad_s2 = Sampled::Range(0.01, 0.05);
    cfg.observation.wave_preview_s = 5.0;
    cfg.observation.uncertainty_preview = true;
    let (n, p) = (3, 11);
    let mut env = BatchEnv::new(n, &cfg, AutoresetMode::NextStep, 1).unwrap();
    assert_eq!(env.obs_dim(), OBS_DIM + 2 * p);
    env.reset(Seeds::Base(40), None).unwrap();
    let rec: Vec<_> = (0..n)
        .map(|i| finstab_core::inputs::record(&cfg, 40 + i as u64).unwrap())
        .collect();
    let half = rec[0].half_steps();
    let steps = env.max_episode_steps() as usize;
    let mut checked = 0;
    for step in 0..(steps - 60) {
        if step > 0 {
            env.step(&actions(n, step)).unwrap();
        }
        for (i, r) in rec.iter().enumerate() {
            let s = env.elapsed_steps(i) as usize;
            assert_eq!(s, step);
            let row = env.observation(i);
            for j in 0..p {
                let want = r.uncertainty_rad_s2[(s + 5 * j) * half] as f32;
                let got = row[OBS_DIM + p + j];
                let tol = f32::EPSILON * want.abs().max(1e-6);
                assert!(
                    (got - want).abs() <= tol,
                    "step {step} env {i} +{j}: {got} vs {want}"
                );
                checked += 1;
            }
            // The wave preview stays where it was.
            let t = env.time_s(i);
            let want = slope_at(env.wave_components(i), t + 0.5) as f32;
            assert!((row[OBS_DIM + 1] - want).abs() <= f32::EPSILON * want.abs().max(1e-6));
        }
    }
    assert!(checked > 50_000);
    // Each episode has its own amplitude.
    let amps: Vec<f64> = (0..n)
        .map(|i| env.episode_params(i).uncertainty_amplitude_rad_s2)
        .collect();
    assert!(amps[0] != amps[1] && amps[1] != amps[2]);
}

#[test]
fn uncertainty_preview_follows_every_episode() {
    // Through autoresets (NextStep and SameStep, whose final observations keep the ended
    // episode's uncertainty): f = A sin(ω t) at the preview's times, A the episode's own.
    let mut cfg = with_sensors(busy(), 1, HistoryPadding::Reset, 2.0);
    cfg.uncertainty.amplitude_rad_s2 = Sampled::Range(0.01, 0.05);
    cfg.observation.uncertainty_preview = true;
    let omega = cfg.uncertainty.frequency_rad_s;
    let (n, p) = (3, 5);
    let base = 2 * OBS_DIM + p;
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        let mut env = BatchEnv::new(n, &cfg, mode, 1).unwrap();
        env.reset(Seeds::Base(9), None).unwrap();
        let mut amp = vec![0.0; n];
        let (mut resets, mut finals) = (0, 0);
        for step in 0..800 {
            let before: Vec<(f64, f64)> = (0..n)
                .map(|i| {
                    (
                        env.episode_params(i).uncertainty_amplitude_rad_s2,
                        env.time_s(i),
                    )
                })
                .collect();
            env.step(&actions(n, step)).unwrap();
            for i in 0..n {
                let a = env.episode_params(i).uncertainty_amplitude_rad_s2;
                if env.was_reset(i) {
                    resets += 1;
                    assert_ne!(a, amp[i], "a new episode draws its amplitude");
                }
                amp[i] = a;
                let t = env.time_s(i);
                for j in 0..p {
                    let want = (a * (omega * (t + j as f64 * 0.5)).sin()) as f32;
                    let got = env.observation(i)[base + j];
                    assert!((got - want).abs() <= 2e-8, "step {step} env {i} +{j}");
                }
                if let Some((fin, _)) = env.final_step(i) {
                    // The ended episode's last observation, one step after `before`.
                    let (a0, t0) = before[i];
                    let want = (a0 * (omega * (t0 + 0.1)).sin()) as f32;
                    assert!(
                        (fin[base] - want).abs() <= 2e-8,
                        "final, step {step} env {i}"
                    );
                    finals += 1;
                }
            }
        }
        assert!(resets > 20, "{resets} resets");
        assert_eq!(finals > 0, mode == AutoresetMode::SameStep);
    }
}

#[test]
fn uncertainty_preview_keys_names_and_bounds() {
    let mut c = with_sensors(Config::default(), 0, HistoryPadding::Reset, 1.0);
    c.observation.uncertainty_preview = true;
    assert_eq!(observation_dim(&c), OBS_DIM + 6);
    let names = observation_names(&c);
    assert_eq!(names[OBS_DIM + 2], "wave_slope_rad[t+1s]");
    assert_eq!(names[OBS_DIM + 3], "uncertainty_rad_s2[t+0s]");
    assert_eq!(names[OBS_DIM + 5], "uncertainty_rad_s2[t+1s]");
    let (lo, hi) = observation_bounds(&c);
    assert_eq!(hi[OBS_DIM + 2], std::f32::consts::FRAC_PI_2);
    assert_eq!((lo[OBS_DIM + 3], hi[OBS_DIM + 5]), (-1.0, 1.0));
    // It needs the wave preview, and a batch's configs agree on it.
    let mut off = Config::default();
    off.observation.uncertainty_preview = true;
    match off.validate() {
        Err(finstab_core::ConfigError::Invalid { field, .. }) => {
            assert_eq!(field, "observation.uncertainty_preview")
        }
        other => panic!("expected an invalid field, got {other:?}"),
    }
    let mut wave_only = c.clone();
    wave_only.observation.uncertainty_preview = false;
    match BatchEnv::with_configs(&[c, wave_only], AutoresetMode::NextStep, 1) {
        Err(EnvError::IncompatibleConfig { env, field }) => {
            assert_eq!((env, field), (1, "observation.uncertainty_preview"));
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("accepted"),
    }
}

#[test]
fn sea_statistics_are_each_episodes_drawn_parameters_and_change_nothing_else() {
    use finstab_core::{sea_bounds, sea_entries, SEA_DIM, SEA_NAMES};
    let n = 4;
    let mut base = with_sensors(busy(), 2, HistoryPadding::Reset, 1.0);
    base.observation.uncertainty_preview = true;
    base.observation.roll_noise_std_deg = 0.05;
    base.observation.latency_steps = 1;
    base.waves.heading_deg = Sampled::Range(30.0, 150.0);
    let mut cfg = base.clone();
    cfg.observation.sea_statistics = true;
    let d0 = observation_dim(&base);
    let d = observation_dim(&cfg);
    assert_eq!(d, d0 + SEA_DIM);
    let names = observation_names(&cfg);
    assert_eq!(names[..d0], observation_names(&base)[..]);
    assert_eq!(names[d0..], SEA_NAMES.map(String::from)[..]);
    let (lo, hi) = observation_bounds(&cfg);
    let (slo, shi) = sea_bounds();
    assert_eq!((&lo[d0..], &hi[d0..]), (&slo[..], &shi[..]));
    assert_eq!((slo[0], shi[0], slo[1], shi[1]), (0.0, 20.0, 2.0, 30.0));
    for mode in AutoresetMode::ALL {
        let mut with = BatchEnv::new(n, &cfg, mode, 1).unwrap();
        let mut without = BatchEnv::new(n, &base, mode, 1).unwrap();
        with.reset(Seeds::Base(7), None).unwrap();
        without.reset(Seeds::Base(7), None).unwrap();
        let (mut finals, mut resets) = (0, 0);
        let mut last: Vec<[f64; SEA_DIM]> = (0..n)
            .map(|i| sea_entries(with.episode_params(i)))
            .collect();
        for step in 0..400 {
            let a = actions(n, step);
            if mode == AutoresetMode::Disabled {
                let ended: Vec<bool> = (0..n).map(|i| with.needs_reset(i)).collect();
                if ended.iter().any(|&e| e) {
                    with.reset(Seeds::Continue, Some(&ended)).unwrap();
                    without.reset(Seeds::Continue, Some(&ended)).unwrap();
                }
            }
            with.step(&a).unwrap();
            without.step(&a).unwrap();
            for (i, last) in last.iter_mut().enumerate() {
                let (o, o0) = (with.observation(i), without.observation(i));
                // Everything else is bit for bit the observation without them.
                assert_eq!(&o[..d0], o0, "{mode:?} step {step} env {i}");
                let want = sea_entries(with.episode_params(i));
                let got: Vec<f64> = o[d0..].iter().map(|&x| f64::from(x)).collect();
                let want32: Vec<f64> = want.iter().map(|&x| f64::from(x as f32)).collect();
                assert_eq!(got, want32, "{mode:?} step {step} env {i}");
                if want != *last {
                    resets += 1;
                }
                if let Some((fin, _)) = with.final_step(i) {
                    // The ended episode's final observation keeps its own statistics.
                    let old: Vec<f64> = last.iter().map(|&x| f64::from(x as f32)).collect();
                    let f: Vec<f64> = fin[d0..].iter().map(|&x| f64::from(x)).collect();
                    assert_eq!(f, old, "{mode:?} step {step} env {i}");
                    finals += 1;
                }
                *last = want;
            }
        }
        assert!(resets > 10, "{mode:?}: {resets} new seas");
        assert_eq!(finals > 0, mode == AutoresetMode::SameStep, "{mode:?}");
    }
    // The heading is in rad; a batch's configs agree on the key.
    let p = {
        let mut e = BatchEnv::new(1, &cfg, AutoresetMode::NextStep, 1).unwrap();
        e.reset(Seeds::Base(3), None).unwrap();
        (*e.episode_params(0), e.observation(0)[d0 + 2])
    };
    assert_eq!(p.1, p.0.heading_deg.to_radians() as f32);
    match BatchEnv::with_configs(&[cfg.clone(), base.clone()], AutoresetMode::NextStep, 1) {
        Err(EnvError::IncompatibleConfig { env: 1, field }) => {
            assert_eq!(field, "observation.sea_statistics")
        }
        other => panic!("{:?}", other.err()),
    }
    // A snapshot through bytes carries them, through the new seas of later resets.
    let mut env = BatchEnv::new(n, &cfg, AutoresetMode::SameStep, 1).unwrap();
    env.reset(Seeds::Base(11), None).unwrap();
    for step in 0..50 {
        env.step(&actions(n, step)).unwrap();
    }
    let bytes = env.snapshot().to_bytes().unwrap();
    let mut copy = BatchEnv::new(n, &cfg, AutoresetMode::SameStep, 1).unwrap();
    copy.restore(&finstab_core::Snapshot::from_bytes(&bytes).unwrap())
        .unwrap();
    assert_eq!(copy.observations(), env.observations());
    for step in 50..250 {
        let a = actions(n, step);
        env.step(&a).unwrap();
        copy.step(&a).unwrap();
        assert_eq!(copy.observations(), env.observations(), "step {step}");
    }
    // On their own they make the observation 16 entries.
    let mut only = Config::default();
    only.observation.sea_statistics = true;
    assert_eq!(observation_dim(&only), OBS_DIM + SEA_DIM);
    let mut e = BatchEnv::new(2, &only, AutoresetMode::NextStep, 1).unwrap();
    e.reset(Seeds::Base(0), None).unwrap();
    e.step(&actions(2, 0)).unwrap();
    assert_eq!(&e.observation(1)[OBS_DIM..OBS_DIM + 2], &[3.3f32, 9.7][..]);
}
