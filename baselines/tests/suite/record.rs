//! The recorder of datasets (`runner::record_cancellable`): its episodes are those of
//! `evaluate` with the same seeds, each episode's data depends on its seed alone (not on the
//! batch it ran in), the exploration noise changes only the actions (never the waves or the
//! passive twin), and its arrays are consistent with one another.

use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::runner::{self, Exploration, Recording};
use finstab_baselines::{Cancel, GainRequest, Mode};
use finstab_core::{Column, Config, EnvError, Fields, Sampled, StepInfo, ACT_DIM};

fn short() -> Config {
    let mut c = Config::preset("train").unwrap();
    c.sim.episode_s = 20.0;
    c.sim.warmup_s = 5.0;
    c.obstacles.mean_gap_s = Sampled::Fixed(8.0);
    c
}

fn rbf(n: usize) -> (Vec<Config>, AnyPolicy) {
    let cfgs = vec![short(); n];
    let p = AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset).unwrap();
    (cfgs, p)
}

fn rec(n: usize, seed: u64, noise_std: f64, wanted: Option<&[bool]>) -> Recording {
    let (cfgs, mut p) = rbf(n);
    runner::record_cancellable(
        &cfgs,
        p.policy(),
        seed,
        Exploration { noise_std },
        wanted,
        1,
        &Cancel::never(),
    )
    .unwrap()
}

fn column(r: &Recording, name: &str) -> Vec<f64> {
    let k = StepInfo::schema()
        .iter()
        .position(|f| f.name == name)
        .unwrap();
    match r.infos.clone().take(k) {
        Some(Column::Float { values, .. }) => values,
        other => panic!("{name}: {other:?}"),
    }
}

/// Env `i`'s slice of a `[env][step][w]` array of `steps` steps.
fn env_of<T: Copy>(v: &[T], i: usize, steps: usize, w: usize) -> Vec<T> {
    v[i * steps * w..(i + 1) * steps * w].to_vec()
}

#[test]
fn episodes_are_those_of_evaluate_with_the_same_seeds() {
    let r = rec(4, 17, 0.0, None);
    let (cfgs, mut p) = rbf(4);
    let e = runner::evaluate(&cfgs, p.policy(), 1, 17, 1).unwrap();
    let mut e = e;
    e.sort_by_key(|x| x.env);
    for (a, b) in r.episodes.iter().zip(&e) {
        assert_eq!(a.stats, b.stats);
        assert_eq!(a.params, b.params);
        assert_eq!(a.terminated, b.terminated);
    }
    for i in 0..4 {
        let len = r.lengths[i];
        assert_eq!(len as u64, r.episodes[i].stats.length);
        let ret: f64 = r.rewards[i * r.steps..i * r.steps + len].iter().sum();
        assert!((ret - r.episodes[i].stats.episode_return).abs() <= 1e-9 * ret.abs().max(1.0));
        assert!(r.truncations[i * r.steps + len - 1] || r.terminations[i * r.steps + len - 1]);
        // Without noise the sent action is the policy's.
        assert_eq!(
            env_of(&r.actions, i, r.steps, ACT_DIM),
            env_of(&r.behaviour_actions, i, r.steps, ACT_DIM)
        );
    }
    assert!(
        r.encounters.iter().any(|&k| k > 0),
        "the short episodes meet obstacles"
    );
}

#[test]
fn an_episode_depends_on_its_seed_alone_not_on_its_batch() {
    let all = rec(4, 100, 0.2, None);
    let part = rec(2, 102, 0.2, None); // episodes 2 and 3 of `all`
    let (s, d) = (all.steps, all.obs_dim);
    for (i, j) in [(2, 0), (3, 1)] {
        assert_eq!(
            env_of(&all.actions, i, s, 2),
            env_of(&part.actions, j, s, 2)
        );
        assert_eq!(
            env_of(&all.rewards, i, s, 1),
            env_of(&part.rewards, j, s, 1)
        );
        assert_eq!(
            env_of(&all.observations, i, s + 1, d),
            env_of(&part.observations, j, s + 1, d)
        );
        assert_eq!(all.episodes[i].stats, part.episodes[j].stats);
    }
}

#[test]
fn noise_changes_the_actions_only_not_the_sea_or_the_passive_twin() {
    let clean = rec(3, 5, 0.0, None);
    let noisy = rec(3, 5, 0.3, None);
    assert_eq!(
        column(&clean, "passive_roll_rad"),
        column(&noisy, "passive_roll_rad")
    );
    assert_eq!(clean.episodes[0].params, noisy.episodes[0].params);
    assert_ne!(clean.actions, noisy.actions);
    let s = noisy.steps;
    for i in 0..3 {
        for k in 0..noisy.lengths[i] * ACT_DIM {
            let (a, b) = (
                noisy.actions[i * s * 2 + k],
                noisy.behaviour_actions[i * s * 2 + k],
            );
            assert!((-1.0..=1.0).contains(&a));
            assert!((a - b).abs() < 2.0);
        }
    }
    // The noise's standard deviation is what was asked (unclipped steps).
    let diffs: Vec<f64> = (0..noisy.lengths[0] * 2)
        .map(|k| f64::from(noisy.actions[k]) - f64::from(noisy.behaviour_actions[k]))
        .filter(|d| d.abs() > 0.0)
        .collect();
    let sd = (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64).sqrt();
    assert!((0.2..0.35).contains(&sd), "noise sd {sd}");
}

#[test]
fn chosen_info_fields_and_bad_arguments() {
    let schema = StepInfo::schema();
    let wanted: Vec<bool> = schema.iter().map(|f| f.name == "roll_rad").collect();
    let r = rec(2, 9, 0.0, Some(&wanted));
    let roll = column(&r, "roll_rad");
    assert_eq!(roll.len(), 2 * (r.steps + 1));
    // Row 0 of each env is its reset's roll (the drawn initial roll).
    assert_eq!(roll[0], r.episodes[0].params.initial_roll_rad);
    let k = schema.iter().position(|f| f.name == "clearance_m").unwrap();
    assert!(r.infos.clone().take(k).is_none());
    let (cfgs, mut p) = rbf(2);
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        let e = runner::record_cancellable(
            &cfgs,
            p.policy(),
            0,
            Exploration { noise_std: bad },
            None,
            1,
            &Cancel::never(),
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                EnvError::InvalidArgument {
                    argument: "noise",
                    ..
                }
            ),
            "{e}"
        );
    }
    let cancel = Cancel::new();
    cancel.cancel();
    let e = runner::record_cancellable(
        &cfgs,
        p.policy(),
        0,
        Exploration::default(),
        None,
        1,
        &cancel,
    );
    assert!(matches!(e, Err(EnvError::Interrupted)));
}

#[test]
fn exploration_noise_is_the_noise_record_adds() {
    let r = rec(3, 40, 0.25, None);
    let z = runner::exploration_noise(40, 3, r.steps).unwrap();
    for i in 0..3 {
        for k in 0..r.lengths[i] * ACT_DIM {
            let j = i * r.steps * ACT_DIM + k;
            let beh = f64::from(r.behaviour_actions[j]);
            assert_eq!(r.actions[j], (beh + 0.25 * z[j]).clamp(-1.0, 1.0) as f32);
        }
    }
}
