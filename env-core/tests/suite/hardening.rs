//! Bad input at the core's edges: configurations that would be read wrongly or not at all,
//! sizes beyond the documented limits, a blown-up env's recovery, and snapshots.

use crate::common;

use finstab_core::config::{self, MAX_CONFIG_BYTES};
use finstab_core::{
    AutoresetMode, BatchEnv, Config, ConfigError, EnvError, Seeds, ACT_DIM, MAX_ENVS, MAX_THREADS,
};
use serde_json::json;

fn field_of(v: serde_json::Value) -> String {
    Config::from_value(&v).unwrap_err().field().to_string()
}

#[test]
fn sections_and_entries_given_as_lists_are_refused() {
    assert_eq!(field_of(json!({"constraint": ["penalize"]})), "constraint");
    assert_eq!(field_of(json!({"sim": [1, 2]})), "sim");
    assert_eq!(
        field_of(json!({"obstacles": {"arrivals": "schedule", "schedule": [[30, 5]]}})),
        "obstacles.schedule[0]"
    );
    let e = Config::from_toml_str("obstacles = [false]\n").unwrap_err();
    assert_eq!(e.field(), "obstacles", "{e}");
    assert!(e.to_string().contains("by key, never by position"), "{e}");
    // Lists where the schema has lists still work.
    Config::from_value(&json!({"obstacles": {"fins": [0, 1]}, "ship": {"speed_kn": [8, 12]}}))
        .unwrap();
}

#[test]
fn duplicate_keys_are_refused() {
    let e = Config::from_json_str(r#"{"sim": {"dt_s": 0.1, "dt_s": 0.05}}"#).unwrap_err();
    assert!(e.to_string().contains("duplicate key `sim.dt_s`"), "{e}");
    let e = Config::from_toml_str("[sim]\ndt_s = 0.1\ndt_s = 0.05\n").unwrap_err();
    assert!(e.to_string().contains("invalid TOML"), "{e}");
}

#[test]
fn special_and_large_files_are_refused_before_reading() {
    let dir = std::env::temp_dir().join(format!("finstab-hardening-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("cfg.toml");
    let _ = std::fs::remove_file(&fifo);
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if made.map(|s| s.success()).unwrap_or(false) {
        // Reading a FIFO would block forever: the check comes first.
        let e = Config::load(&fifo).unwrap_err();
        assert!(matches!(e, ConfigError::Io { .. }), "{e}");
        assert!(e.to_string().contains("not a regular file"), "{e}");
    }
    let e = Config::load("/dev/zero").unwrap_err();
    assert!(e.to_string().contains("not a regular file"), "{e}");
    let big = dir.join("big.toml");
    std::fs::write(&big, vec![b'#'; MAX_CONFIG_BYTES as usize + 1]).unwrap();
    let e = Config::load(&big).unwrap_err();
    assert!(e.to_string().contains("limit"), "{e}");
    assert!(Config::load(&dir)
        .unwrap_err()
        .to_string()
        .contains("regular"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn degenerate_in_range_values_are_refused_by_the_physics_checks() {
    for (v, field) in [
        (json!({"sim": {"dt_s": 5e-324}}), "sim.dt_s"),
        (json!({"ship": {"c3": -1e15}}), "ship.c3"),
        (
            json!({"ship": {"inertia_kg_m2": 1e-300}}),
            "ship.inertia_kg_m2",
        ),
        (json!({"ship": {"b1": 1e15}}), "ship.b1"),
        (json!({"ship": {"b2": 1e15}}), "ship.b2"),
        (
            json!({"sim": {"dt_s": 1.0, "substeps": 1, "episode_s": 200.0}}),
            "sim.substeps",
        ),
    ] {
        assert_eq!(field_of(v.clone()), field, "{v}");
    }
}

#[test]
fn type_errors_state_the_valid_range() {
    let e = Config::from_value(&json!({"sim": {"dt_s": null}})).unwrap_err();
    assert_eq!(e.field(), "sim.dt_s");
    assert!(e.to_string().contains("valid:"), "{e}");
    let r = config::valid_range("sim.dt_s").unwrap();
    assert!(r.contains("[0.0001, 1]"), "{r}");
    assert!(config::valid_range("waves.hs_m").unwrap().contains("20"));
    assert_eq!(config::valid_range("no.such"), None);
}

#[test]
fn sizes_beyond_the_limits_are_refused_before_allocating() {
    let c = Config::default();
    let e = BatchEnv::new(MAX_ENVS + 1, &c, AutoresetMode::NextStep, 1)
        .err()
        .unwrap();
    assert!(
        matches!(
            e,
            EnvError::InvalidArgument {
                argument: "num_envs",
                ..
            }
        ),
        "{e}"
    );
    let e = BatchEnv::new(1, &c, AutoresetMode::NextStep, MAX_THREADS + 1)
        .err()
        .unwrap();
    assert!(
        matches!(
            e,
            EnvError::InvalidArgument {
                argument: "num_threads",
                ..
            }
        ),
        "{e}"
    );
    let mut env = BatchEnv::new(2, &c, AutoresetMode::NextStep, 1).unwrap();
    assert!(env.set_num_threads(10_000_000).is_err());
    assert_eq!(env.num_threads(), 1);
    env.reset(Seeds::Base(0), None).unwrap();
    #[cfg(feature = "render")]
    {
        let e = env.render(&vec![0; 1_000_000], 600, 400).unwrap_err();
        assert!(
            matches!(
                e,
                EnvError::InvalidArgument {
                    argument: "indices",
                    ..
                }
            ),
            "{e}"
        );
    }
}

#[test]
fn a_blown_up_env_recovers_in_every_autoreset_mode() {
    let c = Config::default();
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        let mut env = BatchEnv::new(3, &c, mode, 1).unwrap();
        env.reset(Seeds::Base(4), None).unwrap();
        let a = vec![0.1; 3 * ACT_DIM];
        env.step(&a).unwrap();
        env.corrupt_state_for_tests(1);
        let e = env.step(&a).unwrap_err();
        assert!(matches!(e, EnvError::NonFiniteState { env: 1, .. }), "{e}");
        // The next step works and env 1 is in a new episode; the others went on.
        env.step(&a).unwrap();
        assert!(
            env.elapsed_steps(1) <= 1,
            "{mode:?}: {}",
            env.elapsed_steps(1)
        );
        assert_eq!(env.elapsed_steps(0), 3);
        for _ in 0..10 {
            env.step(&a).unwrap();
        }
        assert!(env.observations().iter().all(|x| x.is_finite()));
    }
    let mut env = BatchEnv::new(2, &c, AutoresetMode::Disabled, 1).unwrap();
    env.reset(Seeds::Base(4), None).unwrap();
    env.corrupt_state_for_tests(0);
    assert!(env.step(&[0.0; 4]).is_err());
    assert!(env.needs_reset(0));
    assert!(matches!(
        env.step(&[0.0; 4]),
        Err(EnvError::EpisodeEnded { env: 0 })
    ));
    env.reset(Seeds::Continue, Some(&[true, false])).unwrap();
    env.step(&[0.0; 4]).unwrap();
}

#[test]
fn a_snapshot_continues_bit_for_bit() {
    let c = common::calm("train", 0.02);
    let mut c = c;
    c.obstacles.enabled = true;
    c.sim.episode_s = 5.0;
    let mut env = BatchEnv::new(9, &c, AutoresetMode::SameStep, 1).unwrap();
    env.reset(Seeds::Base(8), None).unwrap();
    let mut a = vec![0.0; 9 * ACT_DIM];
    let run = |env: &mut BatchEnv, a: &mut Vec<f64>, k0: usize| {
        let mut out = Vec::new();
        for k in k0..k0 + 120 {
            for i in 0..9 {
                common::action(i, k, &mut a[i * ACT_DIM..(i + 1) * ACT_DIM]);
            }
            env.step(a).unwrap();
            out.push(common::snapshot(env, 0..9));
        }
        out
    };
    run(&mut env, &mut a, 0);
    let snap = env.try_clone().unwrap();
    let first = run(&mut env, &mut a, 120);
    let mut copy = snap.try_clone().unwrap();
    assert!(run(&mut copy, &mut a, 120) == first, "the copy differs");
    env.set_state_from(&snap).unwrap();
    assert!(
        run(&mut env, &mut a, 120) == first,
        "the restored batch differs"
    );
    let other = BatchEnv::new(3, &c, AutoresetMode::SameStep, 1).unwrap();
    assert!(matches!(
        env.set_state_from(&other),
        Err(EnvError::IncompatibleState(_))
    ));
}

/// The texts that made reading superlinear (a long key over a long list; deep keys over a
/// long list; TOML's slow shapes): each is refused, naming the limit, in far less than a
/// second (it took 17 s before paths were built only on error).
#[test]
fn hostile_configuration_texts_are_refused_quickly_naming_the_limit() {
    use finstab_core::config::{MAX_CONFIG_ELEMENTS, MAX_KEY_BYTES};
    let mib = MAX_CONFIG_BYTES as usize;
    let list = |prefix: &str, suffix: &str| {
        let mut s = prefix.to_string();
        while s.len() < mib - suffix.len() - 2 {
            s.push_str("0,");
        }
        s.push('0');
        s.push_str(suffix);
        s
    };
    let long_key = "k".repeat(mib / 2);
    let deep_key = "a".repeat(MAX_KEY_BYTES);
    let mut deep_json = String::new();
    for _ in 0..100 {
        deep_json.push_str(&format!("{{\"{deep_key}\":"));
    }
    let deep_json = list(&format!("{deep_json}["), &format!("]{}", "}".repeat(100)));
    let mut dotted = String::new();
    while dotted.len() < mib - 40 {
        dotted.push_str(&format!("k{}.a.b.c.d.e.f.g = 1\n", dotted.len()));
    }
    let cases: Vec<(&str, String, String)> = vec![
        (
            "json",
            list(&format!("{{\"{long_key}\": ["), "]}"),
            format!("keys are at most {MAX_KEY_BYTES} bytes"),
        ),
        (
            "json",
            deep_json,
            format!("more than {MAX_CONFIG_ELEMENTS} values"),
        ),
        (
            "json",
            list("{\"sim\": {\"x\": [", "]}}"),
            format!("more than {MAX_CONFIG_ELEMENTS} values"),
        ),
        (
            "toml",
            list(&format!("{long_key} = ["), "]\n"),
            "too much structure".into(),
        ),
        ("toml", dotted, "too much structure".into()),
        (
            "toml",
            format!(
                "[{deep_key}b]\n{}",
                (0..1000).map(|i| format!("z{i} = 1\n")).collect::<String>()
            ),
            format!("keys are at most {MAX_KEY_BYTES} bytes"),
        ),
    ];
    for (kind, text, want) in cases {
        assert!(text.len() as u64 <= MAX_CONFIG_BYTES);
        let t0 = std::time::Instant::now();
        let e = match kind {
            "json" => Config::from_json_str(&text),
            _ => Config::from_toml_str(&text),
        }
        .unwrap_err();
        let dt = t0.elapsed().as_secs_f64();
        let m = e.to_string();
        assert!(m.contains(&want), "{kind}: {}", &m[..m.len().min(300)]);
        assert!(m.len() < 1000, "{kind}: a {} byte message", m.len());
        assert!(dt < 1.0, "{kind}: {dt} s to refuse {} bytes", text.len());
    }
}

/// Large configurations that are legitimate still load: thousands of scheduled encounters,
/// in JSON and in TOML.
#[test]
fn long_schedules_are_still_read() {
    let n = 2000;
    let entries: Vec<serde_json::Value> = (0..n)
        .map(|i| json!({"start_s": 10.0 + 10.0 * i as f64, "duration_s": 3.5, "fin": 1, "radius_m": 0.25}))
        .collect();
    let v = json!({"sim": {"episode_s": 10.0 * (n + 2) as f64},
                   "obstacles": {"arrivals": "schedule", "schedule": entries}});
    let c = Config::from_json_str(&v.to_string()).unwrap();
    assert_eq!(c.obstacles.schedule.len(), n);
    let toml = c.to_toml_string();
    assert_eq!(Config::from_toml_str(&toml).unwrap(), c);
}
