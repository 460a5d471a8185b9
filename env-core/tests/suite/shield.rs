//! The shield: in `project` mode no action sequence can make a fin touch an obstacle, over
//! random configurations (rate limits, angle limits, warning times, step sizes, encounter
//! streams) and random or adversarial action sequences. In `penalize` and `terminate`
//! modes, the same adversarial sequences do touch, and are penalised or terminated.

use finstab_core::config::{ConstraintMode, Placement};
use finstab_core::{AutoresetMode, BatchEnv, Config, RateLimit, Sampled, Seeds, ACT_DIM};
use proptest::prelude::*;

#[derive(Clone, Debug)]
struct Case {
    rate_deg_s: Option<f64>,
    max_deg: f64,
    dt_s: f64,
    substeps: u32,
    extra_warning_s: f64,
    gap_s: f64,
    placement: Placement,
    policy: u8,
    seed: u64,
}

fn config(case: &Case, mode: ConstraintMode) -> Config {
    let mut c = Config::default();
    c.constraint.mode = mode;
    c.fins.max_angle_deg = case.max_deg;
    c.fins.max_rate_deg_s = match case.rate_deg_s {
        Some(r) => RateLimit::DegPerS(r),
        None => RateLimit::Unlimited,
    };
    c.sim.dt_s = case.dt_s;
    c.sim.substeps = case.substeps;
    c.sim.episode_s = 600.0 * case.dt_s; // 600 steps: several autoresets per run
    c.sim.capsize_deg = 90.0;
    let min_warning = finstab_core::config::min_warning_s(&c);
    let w = min_warning + case.extra_warning_s;
    // Warning times spread over [minimum, minimum + extra].
    c.obstacles.warning_s = Sampled::Range(min_warning, w.max(min_warning));
    c.obstacles.mean_gap_s = Sampled::Fixed(case.gap_s);
    c.obstacles.duration_s = Sampled::Range(0.5, 4.0);
    c.obstacles.bound_deg = Sampled::Range(
        -0.5f64.max(-case.max_deg + 0.1),
        (case.max_deg - 0.1).min(7.0),
    );
    c.obstacles.placement = case.placement;
    c
}

/// Actions of env `i` at step `k` for a policy: 0 uniform random, 1 always towards +1,
/// 2 always −1, 3 bang-bang with a period, 4 chase the obstacle side given in the
/// observation (command just beyond the allowed interval).
fn act(policy: u8, i: usize, k: usize, obs: &[f32], rng: &mut u64) -> [f64; 2] {
    let mut next = || {
        *rng ^= *rng << 13;
        *rng ^= *rng >> 7;
        *rng ^= *rng << 17;
        (*rng >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    match policy {
        0 => [next() * 1.2, next() * 1.2],
        1 => [1.0, 1.0],
        2 => [-1.0, -1.0],
        3 => {
            let s = if ((k + 7 * i) / 9) % 2 == 0 {
                1.0
            } else {
                -1.0
            };
            [s, -s]
        }
        _ => {
            // Push beyond the tighter end of each pair's allowed interval.
            let f = |lo: f32, hi: f32| if hi.abs() < lo.abs() { 1.5 } else { -1.5 };
            [f(obs[4], obs[5]), f(obs[6], obs[7])]
        }
    }
}

/// Runs `n` envs for `steps` steps; returns (max violation, number of active-obstacle steps,
/// terminations by contact, steps with contact).
fn run(c: &Config, case: &Case, n: usize, steps: usize) -> (f64, usize, usize, usize) {
    let mut env = BatchEnv::new(n, c, AutoresetMode::NextStep, 1).unwrap();
    env.reset(Seeds::Base(case.seed), None).unwrap();
    let mut a = vec![0.0; n * ACT_DIM];
    let mut rng = case.seed | 1;
    let (mut worst, mut active, mut terms, mut contacts) = (0.0f64, 0, 0, 0);
    for k in 0..steps {
        for i in 0..n {
            let o = env.observation(i);
            let x = act(case.policy, i, k, o, &mut rng);
            a[i * 2] = x[0];
            a[i * 2 + 1] = x[1];
        }
        env.step(&a).unwrap();
        for i in 0..n {
            let info = env.info(i);
            if env.was_reset(i) {
                continue;
            }
            worst = worst.max(info.violation_m);
            if info.violation_m > 0.0 {
                contacts += 1;
            }
            if info.obstacle_active {
                active += 1;
                if c.constraint.mode == ConstraintMode::Project {
                    assert!(
                        info.clearance_m > 0.0,
                        "{case:?}: clearance {} at step {k}",
                        info.clearance_m
                    );
                }
            }
            if env.terminated(i) && info.violation_m > 0.0 {
                terms += 1;
            }
        }
    }
    (worst, active, terms, contacts)
}

fn case_strategy() -> impl Strategy<Value = Case> {
    (
        prop_oneof![3 => (5.0f64..60.0).prop_map(Some), 1 => Just(None)],
        10.0f64..30.0,
        prop_oneof![Just(0.05f64), Just(0.1), Just(0.2)],
        1u32..4,
        0.0f64..3.0,
        0.0f64..4.0,
        prop_oneof![
            Just(Placement::Random),
            Just(Placement::Upper),
            Just(Placement::Lower)
        ],
        0u8..5,
        any::<u64>(),
    )
        .prop_map(
            |(
                rate_deg_s,
                max_deg,
                dt_s,
                substeps,
                extra_warning_s,
                gap_s,
                placement,
                policy,
                seed,
            )| Case {
                rate_deg_s,
                max_deg,
                dt_s,
                substeps,
                extra_warning_s,
                gap_s,
                placement,
                policy,
                seed,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, .. ProptestConfig::default() })]

    #[test]
    fn project_mode_never_touches(case in case_strategy()) {
        let c = config(&case, ConstraintMode::Project);
        let (worst, active, _, _) = run(&c, &case, 4, 1500);
        prop_assert_eq!(worst, 0.0);
        // The case exercised encounters.
        prop_assert!(active > 0);
    }
}

fn adversarial() -> Case {
    Case {
        rate_deg_s: Some(20.0),
        max_deg: 20.0,
        dt_s: 0.1,
        substeps: 2,
        extra_warning_s: 0.0,
        gap_s: 2.0,
        placement: Placement::Random,
        policy: 4,
        seed: 3,
    }
}

#[test]
fn without_the_shield_the_same_actions_touch() {
    let case = adversarial();
    let (w, _, _, contacts) = run(&config(&case, ConstraintMode::Project), &case, 8, 3000);
    assert_eq!(w, 0.0);
    assert_eq!(contacts, 0);
    let (w, _, terms, contacts) = run(&config(&case, ConstraintMode::Penalize), &case, 8, 3000);
    assert!(w > 0.0 && contacts > 10, "penalize: {w} {contacts}");
    assert_eq!(terms, 0);
    let (_, _, terms, _) = run(&config(&case, ConstraintMode::Terminate), &case, 8, 3000);
    assert!(terms > 3, "terminate: {terms}");
}

#[test]
fn penalties_are_applied() {
    let case = adversarial();
    for mode in [ConstraintMode::Penalize, ConstraintMode::Terminate] {
        let mut c = config(&case, mode);
        c.reward.roll_weight = 0.0;
        c.reward.fin_rate_weight = 0.0;
        c.constraint.penalty = 1000.0;
        let mut env = BatchEnv::new(1, &c, AutoresetMode::Disabled, 1).unwrap();
        env.reset(Seeds::Base(9), None).unwrap();
        let mut seen = false;
        for k in 0..5000 {
            let o = env.observation(0).to_vec();
            let mut r = 1;
            env.step(&act(4, 0, k, &o, &mut r)).unwrap();
            let v = env.info(0).violation_m;
            match mode {
                ConstraintMode::Penalize => assert!((env.reward(0) + 1000.0 * v).abs() < 1e-9),
                _ => {
                    if v > 0.0 {
                        assert!(env.terminated(0));
                        assert_eq!(env.reward(0), -1000.0);
                        seen = true;
                        break;
                    }
                    assert_eq!(env.reward(0), 0.0);
                }
            }
            seen |= v > 0.0;
            if env.needs_reset(0) {
                env.reset(Seeds::Continue, None).unwrap();
            }
        }
        assert!(seen, "{mode:?}");
    }
}

#[test]
fn commands_at_the_observed_bound_are_safe_without_the_shield() {
    // An obstacle-aware policy reads the allowed interval from the float32 observation and
    // commands its tighter end (as a float32 action). In `penalize` mode nothing projects the
    // command, yet it never touches: the observed interval is narrowed by a margin that covers
    // the float32 rounding.
    let mut case = adversarial();
    case.gap_s = 0.5;
    for placement in [Placement::Upper, Placement::Lower] {
        case.placement = placement;
        let c = config(&case, ConstraintMode::Penalize);
        let max = c.fins.max_angle_deg.to_radians();
        let n = 16;
        let mut env = BatchEnv::new(n, &c, AutoresetMode::NextStep, 1).unwrap();
        env.reset(Seeds::Base(5), None).unwrap();
        let mut a = vec![0.0; n * ACT_DIM];
        let (mut active, mut worst) = (0, 0.0f64);
        for _ in 0..6000 {
            for i in 0..n {
                let o = env.observation(i);
                for p in 0..2 {
                    let (lo, hi) = (o[4 + 2 * p] as f64, o[5 + 2 * p] as f64);
                    let target = if hi.abs() < lo.abs() { hi } else { lo };
                    a[i * 2 + p] = f64::from((target / max) as f32);
                }
            }
            env.step(&a).unwrap();
            for i in 0..n {
                let info = env.info(i);
                worst = worst.max(info.violation_m);
                active += usize::from(info.obstacle_active);
            }
        }
        assert!(active > 1000);
        assert_eq!(worst, 0.0, "{placement:?}");
    }
}
