//! Residual control: the batch's command is rbf-coop's plus the scaled action, computed in
//! Rust inside the step, bit for bit what a loop over the plain env does by hand, through
//! autoresets, thread counts and snapshots; without its reference the batch refuses to step.

use finstab_baselines::rbf::{RbfSmc, RbfSmcGains};
use finstab_baselines::{residual, GainRequest, Gains, Mode, Policy};
use finstab_core::config::ResidualPolicy;
use finstab_core::{AutoresetMode, BatchEnv, Config, EnvError, Sampled, Seeds, ACT_DIM};

fn busy() -> Config {
    let mut c = Config::preset("train").unwrap();
    c.sim.episode_s = 8.0;
    c.obstacles.mean_gap_s = Sampled::Range(0.0, 5.0);
    c.sim.capsize_deg = 15.0;
    c.initial.roll_rad = Sampled::Range(-0.2, 0.2);
    c.waves.sea_state = Some(finstab_core::SampledInt::Range(5, 6));
    c
}

fn residual_cfg(scale: f64) -> Config {
    let mut c = busy();
    c.residual.policy = ResidualPolicy::RbfCoop;
    c.residual.action_scale = scale;
    c
}

fn agent(i: usize, k: usize) -> [f64; 2] {
    let x = ((i * 31 + k * 17) % 41) as f64 / 20.0 - 1.0;
    let y = ((i * 13 + k * 29) % 37) as f64 / 18.0 - 1.0;
    [x, y]
}

#[test]
fn command_is_the_reference_plus_the_scaled_action() {
    let n = 4;
    let scale = 0.3;
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        let mut env = BatchEnv::new(n, &residual_cfg(scale), mode, 1).unwrap();
        assert!(residual::attach(&mut env).unwrap());
        let mut plain = BatchEnv::new(n, &busy(), mode, 1).unwrap();
        let gains = RbfSmcGains::resolve(&GainRequest::Preset, "train").unwrap();
        let mut rbf = RbfSmc::new(&vec![busy(); n], Mode::Cooperative, gains);
        env.reset(Seeds::Base(21), None).unwrap();
        plain.reset(Seeds::Base(21), None).unwrap();
        let mut ends = 0;
        let (mut a, mut u) = (vec![0.0; n * ACT_DIM], vec![0.0; n * ACT_DIM]);
        for k in 0..500 {
            for i in 0..n {
                a[i * 2..i * 2 + 2].copy_from_slice(&agent(i, k));
            }
            rbf.act(plain.observations(), &mut u);
            for (c, x) in u.iter_mut().zip(&a) {
                *c = (*c + scale * x).clamp(-1.0, 1.0);
            }
            env.step(&a).unwrap();
            plain.step(&u).unwrap();
            for i in 0..n {
                if plain.was_reset(i) {
                    rbf.reset_env(i);
                }
                if plain.terminated(i) || plain.truncated(i) {
                    ends += 1;
                }
                assert_eq!(
                    env.observation(i),
                    plain.observation(i),
                    "{mode:?} step {k} env {i}"
                );
                assert_eq!(env.reward(i).to_bits(), plain.reward(i).to_bits());
                assert_eq!(format!("{:?}", env.info(i)), format!("{:?}", plain.info(i)));
            }
        }
        assert!(ends >= 8, "{ends} episode ends");
    }
}

#[test]
fn zero_action_is_rbf_coop() {
    // With zero actions the residual env's episode statistics are rbf-coop's in the runner.
    let n = 3;
    let mut env = BatchEnv::new(n, &residual_cfg(0.5), AutoresetMode::SameStep, 1).unwrap();
    residual::attach(&mut env).unwrap();
    let mut passive = finstab_baselines::Passive::new(n);
    let with_zero = finstab_baselines::runner::evaluate_env(&mut env, &mut passive, 2, 5).unwrap();
    let gains = RbfSmcGains::resolve(&GainRequest::Preset, "train").unwrap();
    let mut rbf = RbfSmc::new(&vec![busy(); n], Mode::Cooperative, gains);
    let direct = finstab_baselines::runner::evaluate(&vec![busy(); n], &mut rbf, 2, 5, 1).unwrap();
    assert_eq!(with_zero.len(), direct.len());
    for (x, y) in with_zero.iter().zip(&direct) {
        assert_eq!(format!("{:?}", x.stats), format!("{:?}", y.stats));
    }
    // The runner plays a built-in policy's actions as commands, residual section or not.
    let gains = RbfSmcGains::resolve(&GainRequest::Preset, "train").unwrap();
    let mut rbf = RbfSmc::new(&vec![busy(); n], Mode::Cooperative, gains);
    let ignored =
        finstab_baselines::runner::evaluate(&vec![residual_cfg(0.5); n], &mut rbf, 2, 5, 1)
            .unwrap();
    for (x, y) in ignored.iter().zip(&direct) {
        assert_eq!(format!("{:?}", x.stats), format!("{:?}", y.stats));
    }
}

#[test]
fn identical_for_any_thread_count_and_after_a_snapshot() {
    let n = 600;
    let run = |threads: usize| {
        let mut env =
            BatchEnv::new(n, &residual_cfg(0.5), AutoresetMode::NextStep, threads).unwrap();
        residual::attach(&mut env).unwrap();
        env.reset(Seeds::Base(3), None).unwrap();
        let mut a = vec![0.0; n * ACT_DIM];
        let mut out = Vec::new();
        for k in 0..100 {
            for i in 0..n {
                a[i * 2..i * 2 + 2].copy_from_slice(&agent(i, k));
            }
            env.step(&a).unwrap();
            if k == 50 {
                // A copy continues exactly as the original (the reference's state included).
                let mut copy = env.try_clone().unwrap();
                let mut orig = env.try_clone().unwrap();
                for kk in 0..30 {
                    for i in 0..n {
                        a[i * 2..i * 2 + 2].copy_from_slice(&agent(i, kk));
                    }
                    copy.step(&a).unwrap();
                    orig.step(&a).unwrap();
                    assert_eq!(copy.observations(), orig.observations());
                }
            }
            out.extend(env.observations().iter().map(|v| v.to_bits()));
        }
        out
    };
    let want = run(1);
    assert!(want == run(2), "2 threads differ");
}

#[test]
fn a_snapshot_through_bytes_carries_the_references_state() {
    // The paper's gains adapt the RBF weights (γ finite): the reference has a state to carry;
    // with latency also the last measured roll rate of its latency compensation.
    for latency in [0, 1] {
        snapshot_round_trip(latency);
    }
}

fn snapshot_round_trip(latency: u32) {
    let n = 3;
    let mut cfg = Config::preset("paper").unwrap();
    cfg.sim.episode_s = 8.0;
    cfg.residual.policy = ResidualPolicy::RbfCoop;
    cfg.residual.action_scale = 0.4;
    cfg.observation.latency_steps = latency;
    let steps = |env: &mut BatchEnv, from: usize, count: usize| {
        let mut a = vec![0.0; n * ACT_DIM];
        let mut out = Vec::new();
        for k in from..from + count {
            for i in 0..n {
                a[i * 2..i * 2 + 2].copy_from_slice(&agent(i, k));
            }
            env.step(&a).unwrap();
            out.extend(env.observations().iter().map(|v| v.to_bits()));
        }
        out
    };
    let mut env = BatchEnv::new(n, &cfg, AutoresetMode::SameStep, 1).unwrap();
    residual::attach(&mut env).unwrap();
    env.reset(Seeds::Base(8), None).unwrap();
    steps(&mut env, 0, 40);
    let bytes = env.snapshot().to_bytes().unwrap();
    let want = steps(&mut env, 40, 120);
    let snap = finstab_core::Snapshot::from_bytes(&bytes).unwrap();
    let mut other = BatchEnv::new(n, &cfg, AutoresetMode::SameStep, 2).unwrap();
    // Without its reference the batch cannot take the reference's state.
    let err = other.restore(&snap).unwrap_err().to_string();
    assert!(err.starts_with("state: residual: "), "{err}");
    residual::attach(&mut other).unwrap();
    other.reset(Seeds::Base(1), None).unwrap();
    other.restore(&snap).unwrap();
    assert!(steps(&mut other, 40, 120) == want);
}

#[test]
fn without_its_reference_the_batch_refuses_to_step() {
    let mut env = BatchEnv::new(2, &residual_cfg(0.5), AutoresetMode::NextStep, 1).unwrap();
    assert_eq!(env.residual_policy(), Some(ResidualPolicy::RbfCoop));
    assert!(!env.has_reference());
    env.reset(Seeds::Base(0), None).unwrap();
    let before = env.observations().to_vec();
    match env.step(&[0.0; 4]) {
        Err(EnvError::InvalidArgument { argument, .. }) => assert_eq!(argument, "residual.policy"),
        other => panic!("expected a refusal, got {other:?}"),
    }
    assert_eq!(env.observations(), &before[..]);
    // A plain config has nothing to attach; a reference cannot be set on it.
    let mut plain = BatchEnv::new(2, &busy(), AutoresetMode::NextStep, 1).unwrap();
    assert!(!residual::attach(&mut plain).unwrap());
    let r = residual::reference(&[residual_cfg(0.5), residual_cfg(0.5)])
        .unwrap()
        .unwrap();
    assert!(matches!(
        plain.set_reference(r),
        Err(EnvError::InvalidArgument {
            argument: "reference",
            ..
        })
    ));
    // The scale is validated by name.
    let mut c = residual_cfg(0.0);
    assert_eq!(c.validate().unwrap_err().field(), "residual.action_scale");
    c.residual.action_scale = 2.5;
    assert_eq!(c.validate().unwrap_err().field(), "residual.action_scale");
    // The reference must be the same across a batch.
    match BatchEnv::with_configs(&[busy(), residual_cfg(0.5)], AutoresetMode::NextStep, 1) {
        Err(EnvError::IncompatibleConfig { field, .. }) => assert_eq!(field, "residual.policy"),
        Err(e) => panic!("unexpected {e}"),
        Ok(_) => panic!("accepted"),
    }
}
