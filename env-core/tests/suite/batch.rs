//! The batch engine: bit-identical results across batch sizes, batch splits and thread
//! counts; a batch env equals single envs seeded s + i; the three autoreset modes; bad
//! input is refused with typed errors and leaves the state unchanged.

use crate::common;

use common::{action, snapshot, Snapshot};
use finstab_core::{AutoresetMode, BatchEnv, Config, EnvError, Sampled, Seeds, ACT_DIM, OBS_DIM};

/// A config with everything random and short episodes (many autoresets), and obstacles
/// often.
fn busy() -> Config {
    let mut c = Config::preset("train").unwrap();
    c.sim.episode_s = 15.0;
    c.obstacles.mean_gap_s = Sampled::Range(0.0, 5.0);
    c.uncertainty.hull_spread = 0.1;
    c.initial.roll_rad = Sampled::Range(-0.3, 0.3);
    c.sim.capsize_deg = 20.0; // some episodes capsize (terminate) rather than truncate
    c.waves.sea_state = Some(finstab_core::SampledInt::Range(5, 6));
    c.waves.slope_factor = Sampled::Range(1.0, 2.0);
    c
}

fn run(
    env: &mut BatchEnv,
    first: usize,
    steps: usize,
    range: std::ops::Range<usize>,
) -> Vec<Snapshot> {
    let n = env.num_envs();
    let mut a = vec![0.0; n * ACT_DIM];
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        for i in 0..n {
            action(first + i, k, &mut a[i * ACT_DIM..(i + 1) * ACT_DIM]);
        }
        env.step(&a).unwrap();
        out.push(snapshot(env, range.clone()));
    }
    out
}

#[test]
fn identical_for_any_thread_count_and_batch_split() {
    let c = busy();
    let steps = 400;
    let mut reference = BatchEnv::new(100, &c, AutoresetMode::NextStep, 1).unwrap();
    reference.reset(Seeds::Base(123), None).unwrap();
    let want = run(&mut reference, 0, steps, 0..100);
    // Autoresets and terminations happened.
    assert!(want.iter().any(|s| s.terminated.iter().any(|&t| t)));
    assert!(want.iter().any(|s| s.truncated.iter().any(|&t| t)));
    for threads in [2, 3, 0] {
        let mut env = BatchEnv::new(100, &c, AutoresetMode::NextStep, threads).unwrap();
        env.reset(Seeds::Base(123), None).unwrap();
        let got = run(&mut env, 0, steps, 0..100);
        assert!(got == want, "{threads} threads differ");
    }
    // The same envs as the tail of a batch of 37 starting at env 63.
    let mut tail = BatchEnv::new(37, &c, AutoresetMode::NextStep, 2).unwrap();
    tail.reset(Seeds::Base(123 + 63), None).unwrap();
    let got = run(&mut tail, 63, steps, 0..37);
    for (g, w) in got.iter().zip(&want) {
        let w = Snapshot {
            obs: w.obs[63 * OBS_DIM..].to_vec(),
            reward: w.reward[63..].to_vec(),
            terminated: w.terminated[63..].to_vec(),
            truncated: w.truncated[63..].to_vec(),
            info: w.info[63..].to_vec(),
            finals: w.finals[63..].to_vec(),
        };
        assert!(*g == w);
    }
}

#[test]
fn batch_env_equals_single_envs_seeded_s_plus_i() {
    let c = busy();
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        let n = 13;
        let steps = 500;
        let mut batch = BatchEnv::new(n, &c, mode, 2).unwrap();
        batch.reset(Seeds::Base(77), None).unwrap();
        let first = snapshot(&batch, 0..n);
        let got = run(&mut batch, 0, steps, 0..n);
        for i in 0..n {
            let mut single = BatchEnv::new(1, &c, mode, 1).unwrap();
            single.reset(Seeds::Base(77 + i as u64), None).unwrap();
            let s0 = snapshot(&single, 0..1);
            assert_eq!(s0.obs, first.obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            let mut a = [0.0; ACT_DIM];
            for (k, g) in got.iter().enumerate() {
                action(i, k, &mut a);
                single.step(&a).unwrap();
                let s = snapshot(&single, 0..1);
                assert_eq!(
                    s.obs,
                    g.obs[i * OBS_DIM..(i + 1) * OBS_DIM],
                    "{mode:?} env {i} step {k}"
                );
                assert_eq!(s.reward[0], g.reward[i]);
                assert_eq!(s.terminated[0], g.terminated[i]);
                assert_eq!(s.truncated[0], g.truncated[i]);
                assert_eq!(s.info[0], g.info[i]);
                assert_eq!(s.finals[0], g.finals[i]);
            }
        }
    }
}

#[test]
fn per_env_configs_run_side_by_side() {
    let a = busy();
    let mut b = busy();
    b.ship.speed_kn = Sampled::Fixed(9.0);
    b.waves.sea_state = Some(finstab_core::SampledInt::Fixed(3));
    let mut env = BatchEnv::with_configs(
        &[a.clone(), b.clone(), a.clone()],
        AutoresetMode::NextStep,
        1,
    )
    .unwrap();
    env.reset(Seeds::Base(5), None).unwrap();
    assert_eq!(env.episode_params(1).speed_kn, 9.0);
    assert_eq!(env.episode_params(1).sea_state, 3);
    // Env 2 is the same as env 2 of a homogeneous batch.
    let mut h = BatchEnv::new(3, &a, AutoresetMode::NextStep, 1).unwrap();
    h.reset(Seeds::Base(5), None).unwrap();
    let x = run(&mut env, 0, 200, 2..3);
    let y = run(&mut h, 0, 200, 2..3);
    assert!(x == y);
    // Shape-defining fields must agree.
    let mut bad = busy();
    bad.waves.components = 32;
    match BatchEnv::with_configs(&[a, bad], AutoresetMode::NextStep, 1) {
        Err(EnvError::IncompatibleConfig {
            env: 1,
            field: "waves.components",
        }) => {}
        other => panic!("{:?}", other.err()),
    }
}

/// Steps env 0 of a 1-env batch with a fixed action until its episode ends.
fn run_to_end(env: &mut BatchEnv) -> usize {
    for k in 1..100_000 {
        env.step(&[0.3, -0.2]).unwrap();
        if env.terminated(0) || env.truncated(0) {
            return k;
        }
    }
    panic!("episode did not end");
}

#[test]
fn next_step_autoreset_semantics() {
    let mut c = busy();
    c.initial.roll_rad = Sampled::Fixed(0.1);
    c.sim.capsize_deg = 90.0;
    let mut env = BatchEnv::new(1, &c, AutoresetMode::NextStep, 1).unwrap();
    env.reset(Seeds::Base(1), None).unwrap();
    let k = run_to_end(&mut env);
    assert_eq!(
        k as u64,
        c.episode_steps(),
        "truncated at the episode length"
    );
    assert!(env.truncated(0) && !env.terminated(0));
    assert!(env.info(0).episode.is_some());
    assert!(env.needs_reset(0));
    // The next step resets (its action ignored): reward 0, not done, t = 0.
    env.step(&[1.0, 1.0]).unwrap();
    assert!(env.was_reset(0));
    assert_eq!(env.reward(0), 0.0);
    assert!(!env.terminated(0) && !env.truncated(0));
    assert_eq!(env.info(0).time_s, 0.0);
    assert_eq!(env.info(0).fin_angle_rad, [0.0, 0.0]);
    let after = snapshot(&env, 0..1);
    // It is the same new episode as a manual reset of a Disabled env on the same stream.
    let mut d = BatchEnv::new(1, &c, AutoresetMode::Disabled, 1).unwrap();
    d.reset(Seeds::Base(1), None).unwrap();
    run_to_end(&mut d);
    assert!(matches!(
        d.step(&[0.0, 0.0]),
        Err(EnvError::EpisodeEnded { env: 0 })
    ));
    d.reset(Seeds::Continue, Some(&[true])).unwrap();
    let manual = snapshot(&d, 0..1);
    assert_eq!(after.obs, manual.obs);
    assert_eq!(after.info, manual.info);
}

#[test]
fn same_step_autoreset_keeps_the_final_observation() {
    let mut c = busy();
    c.initial.roll_rad = Sampled::Fixed(0.1);
    c.sim.capsize_deg = 90.0;
    let mut same = BatchEnv::new(1, &c, AutoresetMode::SameStep, 1).unwrap();
    let mut next = BatchEnv::new(1, &c, AutoresetMode::NextStep, 1).unwrap();
    same.reset(Seeds::Base(2), None).unwrap();
    next.reset(Seeds::Base(2), None).unwrap();
    let k = run_to_end(&mut next);
    for _ in 1..k {
        same.step(&[0.3, -0.2]).unwrap();
        assert!(same.final_step(0).is_none());
    }
    same.step(&[0.3, -0.2]).unwrap();
    assert!(same.truncated(0));
    assert!(same.was_reset(0));
    let (fo, fi) = same.final_step(0).unwrap();
    assert_eq!(fo, next.observation(0));
    assert_eq!(format!("{fi:?}"), format!("{:?}", next.info(0)));
    assert_eq!(same.reward(0), next.reward(0));
    // Its observation is already the new episode's first one.
    next.step(&[0.0, 0.0]).unwrap();
    assert_eq!(same.observation(0), next.observation(0));
    assert!(!same.needs_reset(0));
}

#[test]
fn disabled_mode_resets_only_the_masked_envs() {
    let mut c = busy();
    c.initial.roll_rad = Sampled::Fixed(0.1);
    c.sim.capsize_deg = 90.0;
    let mut env = BatchEnv::new(3, &c, AutoresetMode::Disabled, 1).unwrap();
    env.reset(Seeds::Base(10), None).unwrap();
    let steps = c.episode_steps() as usize;
    for _ in 0..steps {
        env.step(&[0.0; 6]).unwrap();
    }
    assert!((0..3).all(|i| env.truncated(i) && env.needs_reset(i)));
    let before = snapshot(&env, 0..3);
    assert!(matches!(
        env.step(&[0.0; 6]),
        Err(EnvError::EpisodeEnded { env: 0 })
    ));
    assert!(
        snapshot(&env, 0..3) == before,
        "a refused step changes nothing"
    );
    env.reset(
        Seeds::PerEnv(&[None, Some(99), None]),
        Some(&[false, true, false]),
    )
    .unwrap();
    assert!(env.needs_reset(0) && !env.needs_reset(1) && env.needs_reset(2));
    assert!(env.was_reset(1));
    let mut fresh = BatchEnv::new(1, &c, AutoresetMode::Disabled, 1).unwrap();
    fresh.reset(Seeds::Base(99), None).unwrap();
    assert_eq!(env.observation(1), fresh.observation(0));
    assert_eq!(
        env.observation(0),
        &before.obs[..OBS_DIM]
            .iter()
            .map(|b| f32::from_bits(*b))
            .collect::<Vec<_>>()[..]
    );
}

#[test]
fn seeding_is_reproducible_and_continues_streams() {
    let c = busy();
    let mut a = BatchEnv::new(2, &c, AutoresetMode::NextStep, 1).unwrap();
    let mut b = BatchEnv::new(2, &c, AutoresetMode::NextStep, 1).unwrap();
    a.reset(Seeds::Base(4), None).unwrap();
    b.reset(Seeds::Base(4), None).unwrap();
    assert_eq!(a.observations(), b.observations());
    // A reset without a seed continues the stream: a new episode, the same in both.
    a.reset(Seeds::Continue, None).unwrap();
    b.reset(Seeds::Continue, None).unwrap();
    assert_eq!(a.observations(), b.observations());
    assert_ne!(a.episode_params(0), b.episode_params(1));
    let mut c2 = BatchEnv::new(2, &c, AutoresetMode::NextStep, 1).unwrap();
    c2.reset(Seeds::Base(5), None).unwrap();
    assert_ne!(c2.episode_params(0), a.episode_params(0));
    // Unseeded envs draw from the OS: two batches differ.
    let mut u1 = BatchEnv::new(1, &c, AutoresetMode::NextStep, 1).unwrap();
    let mut u2 = BatchEnv::new(1, &c, AutoresetMode::NextStep, 1).unwrap();
    u1.reset(Seeds::Continue, None).unwrap();
    u2.reset(Seeds::Continue, None).unwrap();
    assert_ne!(u1.episode_params(0), u2.episode_params(0));
}

#[test]
fn bad_input_is_refused_and_changes_nothing() {
    let c = busy();
    let mut env = BatchEnv::new(2, &c, AutoresetMode::NextStep, 1).unwrap();
    assert!(matches!(env.step(&[0.0; 4]), Err(EnvError::NotReset)));
    let mut twin = BatchEnv::new(2, &c, AutoresetMode::NextStep, 1).unwrap();
    env.reset(Seeds::Base(8), None).unwrap();
    twin.reset(Seeds::Base(8), None).unwrap();
    for _ in 0..30 {
        env.step(&[0.2, 0.1, -0.3, 0.4]).unwrap();
        twin.step(&[0.2, 0.1, -0.3, 0.4]).unwrap();
    }
    let before = snapshot(&env, 0..2);
    let bad: [&[f64]; 5] = [
        &[0.0, f64::NAN, 0.0, 0.0],
        &[0.0, 0.0, f64::INFINITY, 0.0],
        &[0.0, 0.0, 0.0, f64::NEG_INFINITY],
        &[0.0; 3],
        &[0.0; 6],
    ];
    for a in bad {
        let e = env.step(a).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("actions"), "{msg}");
        assert!(snapshot(&env, 0..2) == before);
    }
    match env.step(&[0.0, f64::NAN, 0.0, 0.0]) {
        Err(EnvError::NonFiniteAction {
            env: 0, index: 1, ..
        }) => {}
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        env.reset(Seeds::PerEnv(&[Some(1)]), None),
        Err(EnvError::Length {
            argument: "seeds",
            ..
        })
    ));
    assert!(matches!(
        env.reset(Seeds::Base(1), Some(&[true])),
        Err(EnvError::Length {
            argument: "mask",
            ..
        })
    ));
    assert!(matches!(
        env.reset(Seeds::Base(1), Some(&[false, false])),
        Err(EnvError::EmptyMask)
    ));
    assert!(env.reset(Seeds::Base(u64::MAX), None).is_err());
    assert!(snapshot(&env, 0..2) == before);
    // The next valid step equals that of the twin that never saw the bad calls.
    env.step(&[0.5, 0.5, 0.5, 0.5]).unwrap();
    twin.step(&[0.5, 0.5, 0.5, 0.5]).unwrap();
    assert!(snapshot(&env, 0..2) == snapshot(&twin, 0..2));
    // Bad configs are typed errors naming the field.
    let mut bad = busy();
    bad.sim.dt_s = 0.0;
    match BatchEnv::new(1, &bad, AutoresetMode::NextStep, 1) {
        Err(EnvError::Config(e)) => assert_eq!(e.field(), "sim.dt_s"),
        other => panic!("{:?}", other.err()),
    }
    assert!(BatchEnv::new(0, &c, AutoresetMode::NextStep, 1).is_err());
}

#[test]
fn capsize_terminates_with_the_penalty() {
    let mut c = busy();
    c.initial.roll_rad = Sampled::Fixed(0.68);
    c.initial.roll_rate_rad_s = Sampled::Fixed(0.5);
    c.sim.capsize_deg = 40.0;
    let mut env = BatchEnv::new(1, &c, AutoresetMode::NextStep, 1).unwrap();
    env.reset(Seeds::Base(0), None).unwrap();
    env.step(&[0.0, 0.0]).unwrap();
    assert!(env.terminated(0) && !env.truncated(0));
    assert!(env.reward(0) < -c.reward.capsize_penalty);
    let e = env.info(0).episode.unwrap();
    assert_eq!(e.length, 1);
}

#[test]
fn observations_stay_inside_their_bounds() {
    let c = busy();
    let mut env = BatchEnv::new(16, &c, AutoresetMode::SameStep, 1).unwrap();
    env.reset(Seeds::Base(3), None).unwrap();
    let (lo, hi) = env.observation_bounds();
    let mut a = vec![0.0; 32];
    for k in 0..1000 {
        for i in 0..16 {
            action(i, k, &mut a[i * 2..i * 2 + 2]);
        }
        env.step(&a).unwrap();
        for i in 0..16 {
            for (j, v) in env.observation(i).iter().enumerate() {
                assert!(
                    v.is_finite() && *v >= lo[j] && *v <= hi[j],
                    "obs[{j}] = {v}"
                );
            }
            let o = env.observation(i);
            assert!(
                o[4] <= o[5] && o[6] <= o[7],
                "allowed intervals are ordered"
            );
        }
    }
}

#[test]
fn episode_statistics_skip_the_warm_up() {
    let mut c = Config::default();
    c.obstacles.enabled = false;
    c.sim.episode_s = 60.0;
    for warmup in [0.0, 20.0, 100.0] {
        c.sim.warmup_s = warmup;
        let mut env = BatchEnv::new(1, &c, AutoresetMode::Disabled, 1).unwrap();
        env.reset(Seeds::Base(3), None).unwrap();
        let (mut roll, mut passive) = (Vec::new(), Vec::new());
        loop {
            env.step(&[0.2, 0.2]).unwrap();
            let i = env.info(0);
            // Warm-up longer than the episode: everything counts.
            if i.time_s > warmup || warmup >= c.sim.episode_s {
                roll.push(i.roll_rad);
                passive.push(i.passive_roll_rad);
            }
            if env.truncated(0) {
                break;
            }
        }
        let std = |x: &[f64]| {
            let m = x.iter().sum::<f64>() / x.len() as f64;
            (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
        };
        let e = env.info(0).episode.unwrap();
        assert!((e.roll_std_rad - std(&roll)).abs() < 1e-12, "{warmup}");
        assert!((e.passive_roll_std_rad - std(&passive)).abs() < 1e-12);
        assert!((e.roll_reduction - (1.0 - std(&roll) / std(&passive))).abs() < 1e-12);
        let rms = (roll.iter().map(|v| v * v).sum::<f64>() / roll.len() as f64).sqrt();
        assert!((e.roll_rms_rad - rms).abs() < 1e-12);
        assert_eq!(e.length, 600);
    }
}

#[test]
fn identical_for_every_instruction_set_level() {
    // The kernel is compiled for baseline x86-64, AVX2 and AVX-512 and picked at run time;
    // every level this CPU has must give the same bits.
    let c = busy();
    let levels = finstab_core::Simd::available();
    let mut reference: Option<Vec<Snapshot>> = None;
    for simd in levels {
        let mut env = BatchEnv::new(20, &c, AutoresetMode::SameStep, 1).unwrap();
        env.set_simd(simd).unwrap();
        env.reset(Seeds::Base(31), None).unwrap();
        let got = run(&mut env, 0, 300, 0..20);
        match &reference {
            None => reference = Some(got),
            Some(r) => assert!(*r == got, "{simd:?} differs from the baseline kernel"),
        }
    }
}

/// `info_columns` on the batch's threads writes exactly what pushing `info(i)` row by row
/// gives, for every thread count, with a selection and with chosen fields, through
/// autoresets (episode ends in the rows of every thread's part).
#[test]
fn info_columns_equal_the_infos_row_by_row_on_any_thread_count() {
    use finstab_core::{Columns, Fields, StepInfo, MIN_PARALLEL_ENVS};
    let n = MIN_PARALLEL_ENVS + 37;
    let fields = StepInfo::schema();
    let select: Vec<bool> = (0..n).map(|i| i % 3 != 1).collect();
    let wanted: Vec<bool> = (0..fields.len()).map(|k| k % 2 == 0).collect();
    let mut envs: Vec<BatchEnv> = [1, 2, 3]
        .iter()
        .map(|&t| {
            let mut e = BatchEnv::new(n, &busy(), AutoresetMode::NextStep, t).unwrap();
            e.reset(Seeds::Base(21), None).unwrap();
            e
        })
        .collect();
    let mut a = vec![0.0; n * ACT_DIM];
    let mut ended = 0;
    for k in 0..120 {
        for i in 0..n {
            action(i, k, &mut a[i * ACT_DIM..(i + 1) * ACT_DIM]);
        }
        for e in envs.iter_mut() {
            e.step(&a).unwrap();
        }
        let e0 = &envs[0];
        ended += (0..n)
            .filter(|&i| e0.terminated(i) || e0.truncated(i))
            .count();
        let mut all = Columns::new(&fields, None, n);
        let mut some = Columns::new(&fields, Some(&wanted), n);
        for (i, &sel) in select.iter().enumerate() {
            let info = e0.info(i);
            all.push(&info);
            if sel {
                some.push(&info);
            } else {
                some.push_zeros();
            }
        }
        let (all, some) = (all.into_columns(), some.into_columns());
        for e in &envs {
            assert_eq!(e.info_columns(None, None).into_columns(), all, "step {k}");
            let got = e.info_columns(Some(&select), Some(&wanted));
            assert_eq!(got.rows(), n);
            assert_eq!(got.into_columns(), some, "step {k}, selected");
        }
    }
    assert!(ended > 20, "only {ended} episode ends");
}

/// After `fork()` the child's batch must not hand work to the parent's threads (they do not
/// exist there): the read-only paths run on the calling thread, the next step builds a new
/// pool, and results stay bit-identical to a batch that never forked. (The real fork is
/// tested from Python, `tests/test_process.py`.)
#[test]
fn a_batch_whose_pool_another_process_built_works_and_stays_identical() {
    use finstab_core::MIN_PARALLEL_ENVS;
    let n = MIN_PARALLEL_ENVS + 37;
    let make = || {
        let mut e = BatchEnv::new(n, &busy(), AutoresetMode::NextStep, 2).unwrap();
        e.reset(Seeds::Base(5), None).unwrap();
        e
    };
    let (mut plain, mut forked) = (make(), make());
    let want_a = run(&mut plain, 0, 10, 0..n);
    let got_a = run(&mut forked, 0, 10, 0..n);
    assert!(got_a == want_a);
    forked.pretend_forked_for_tests();
    // Before the next step: the infos on the calling thread alone.
    assert_eq!(
        forked.info_columns(None, None).into_columns(),
        plain.info_columns(None, None).into_columns()
    );
    #[cfg(feature = "render")]
    assert_eq!(
        forked.render(&[0, 1, 2, 3], 480, 320).unwrap(),
        plain.render(&[0, 1, 2, 3], 480, 320).unwrap()
    );
    // The step rebuilds the pool; then both go on alike.
    let want_b = run(&mut plain, 10, 200, 0..n);
    let got_b = run(&mut forked, 10, 200, 0..n);
    assert!(got_b == want_b);
    assert_eq!(forked.num_threads(), 2);
}
