//! A world's memory, measured by a counting allocator, against
//! [`finstab_server::world::footprint`]: computed from CreateWorld's settings alone, it must
//! bound what the world holds and what its JoinWorld and Step answers take at their peak
//! (built and encoded, every observation and info requested), and not by much (within
//! 25 % plus the batch's fixed set-up allowance and 64 kB). One test function: the
//! allocator counts the whole process, so nothing may run beside it.

use std::collections::HashMap;

use finstab_core::engine::footprint::SETUP_ALLOWANCE_BYTES;
use finstab_server::proto::dm_env_rpc::v1::Tensor;
use finstab_server::tensor as tz;
use finstab_server::world::{footprint, parse_create, parse_join, Sequence, World};
use finstab_server::ServerConfig;
use prost::Message;

#[path = "../../env-core/tests/common/counting.rs"]
mod counting;

#[global_allocator]
static COUNTING: counting::Counting = counting::Counting;

fn settings(config: &str, n: usize) -> HashMap<String, Tensor> {
    let mut s = HashMap::new();
    s.insert(
        "config".to_string(),
        tz::strings(vec![config.to_string()], &[]),
    );
    s.insert("num_envs".to_string(), tz::int64s(vec![n as i64], &[]));
    s.insert("seed".to_string(), tz::int64s(vec![3], &[]));
    s
}

#[test]
fn the_world_footprint_bounds_what_a_world_and_its_answers_take() {
    let cfg = ServerConfig {
        threads: 1,
        ..ServerConfig::default()
    };
    let cases: &[(&str, usize)] = &[
        ("{}", 1),
        ("{}", 5),
        ("{}", 300),
        (r#"{"observation": {"history_steps": 64}}"#, 20),
        (
            r#"{"preset": "sensors-realistic", "observation": {"wave_preview_s": 20}}"#,
            12,
        ),
        (
            r#"{"sim": {"dt_s": 0.0001}, "observation": {"wave_preview_s": 60,
                "wave_preview_spacing_s": 0.0001, "history_steps": 64, "uncertainty_preview": true}}"#,
            2,
        ),
    ];
    for &(text, n) in cases {
        let s = parse_create(&settings(text, n), &cfg).expect("valid settings");
        let f = footprint(&s);
        let join = parse_join(&HashMap::new()).expect("no join settings");
        let base = counting::start();
        {
            let mut w = World::new("w".into(), s, 1).expect("a world");
            let spec = w.catalog.specs(true).encode_to_vec();
            drop(spec);
            let all: Vec<u64> = w.catalog.entries.iter().map(|e| e.uid).collect();
            let mut seq = Sequence::joined(&w);
            let actions = HashMap::new();
            for _ in 0..3 {
                let answer = w.step(&mut seq, join, &actions, &all).expect("a step");
                drop(answer.encode_to_vec());
            }
            let held = counting::live() - base;
            let peak = counting::peak() - base;
            let est = f.total_bytes() as i64;
            if std::env::var_os("FOOTPRINT_PROBE").is_some() {
                println!(
                    "{text} × {n}: est {est} held {held} peak {peak} obs {}",
                    f.observation_bytes()
                );
                continue;
            }
            assert!(
                est >= peak,
                "{text} × {n}: footprint {est} B < peak {peak} B (held {held}): {f:#?}"
            );
            let slack = SETUP_ALLOWANCE_BYTES as i64 + (64 << 10);
            assert!(
                est <= peak + peak / 4 + slack,
                "{text} × {n}: footprint {est} B ≫ peak {peak} B: {f:#?}"
            );
        }
    }
}
