//! Fuzz of in-range configurations: any configuration that validation accepts must step
//! without the state becoming non-finite, whatever the actions. Cases: perturbations of
//! every numeric key of every preset (scaled by 10^±6, sign flips, fresh magnitudes), several
//! keys at once. `FINSTAB_FUZZ_CASES` sets the number of cases (default 400, a CI smoke;
//! `FINSTAB_FUZZ_CASES=20000 cargo test --release -p finstab-core --test suite config_fuzz::` for a
//! long run).

use finstab_core::{AutoresetMode, BatchEnv, Config, EnvError, Seeds, ACT_DIM, PRESETS};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

/// Dotted paths of the numeric leaves of a configuration value.
fn numeric_paths(v: &Value, path: &str, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}/{k}")
                };
                numeric_paths(x, &p, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                numeric_paths(x, &format!("{path}/{i}"), out);
            }
        }
        Value::Number(_) => out.push(path.to_string()),
        _ => {}
    }
}

fn cases() -> usize {
    std::env::var("FINSTAB_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(400)
}

#[test]
fn accepted_configurations_never_blow_up() {
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let (mut accepted, mut refused) = (0usize, 0usize);
    for case in 0..cases() {
        let preset = PRESETS[rng.random_range(0..PRESETS.len())];
        let mut v = Config::preset(preset).unwrap().to_value();
        let mut paths = Vec::new();
        numeric_paths(&v, "", &mut paths);
        let k = rng.random_range(1..=4usize);
        let mut changed = Vec::new();
        for _ in 0..k {
            let p = &paths[rng.random_range(0..paths.len())];
            let slot = v.pointer_mut(&format!("/{p}")).unwrap();
            let old = slot.as_f64().unwrap_or(1.0);
            let new = match rng.random_range(0..8u32) {
                0 => old * 10f64.powf(rng.random_range(-6.0..6.0)),
                1 => -old * 10f64.powf(rng.random_range(-1.0..1.0)),
                2 => 10f64.powf(rng.random_range(-12.0..12.0)),
                3 | 4 => old * 10f64.powf(rng.random_range(-1.0..1.0)),
                _ => old * rng.random_range(0.5..2.0),
            };
            *slot = if slot.is_u64() || slot.is_i64() {
                Value::from(new.round().clamp(-1e15, 1e15) as i64)
            } else {
                Value::from(new)
            };
            changed.push(format!("{p} = {new:e}"));
        }
        let Ok(cfg) = Config::from_value(&v) else {
            refused += 1;
            continue;
        };
        accepted += 1;
        let steps = (cfg.episode_steps() as usize).min(300);
        let mut env = BatchEnv::new(2, &cfg, AutoresetMode::SameStep, 1).unwrap();
        env.reset(Seeds::Base(case as u64), None).unwrap();
        let mut a = vec![0.0; 2 * ACT_DIM];
        for _ in 0..steps {
            for x in a.iter_mut() {
                *x = rng.random_range(-1.5..1.5);
            }
            if let Err(e) = env.step(&a) {
                assert!(
                    !matches!(e, EnvError::NonFiniteState { .. }),
                    "case {case} ({preset}: {}): {e}",
                    changed.join(", ")
                );
                panic!("case {case}: {e}");
            }
        }
        assert!(env.observations().iter().all(|x| x.is_finite()));
    }
    eprintln!("config fuzz: {accepted} accepted, {refused} refused");
    // The fuzz means something only if a fair share of the cases pass validation.
    assert!(
        accepted * 5 >= cases(),
        "accepted {accepted}, refused {refused}"
    );
}
