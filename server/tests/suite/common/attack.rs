//! Worst-case configurations within every limit of a default server: the costliest texts
//! to read (TOML dotted keys at the structure bound, JSON with deep keys over the longest
//! list the value bound allows, a long valid schedule) packed into CreateWorld requests of
//! the largest message, and the largest valid world. Used by the stall test and the
//! `stall` benchmark.
#![allow(dead_code)]

use std::collections::HashMap;

use bytes::Bytes;
use finstab_core::config::{MAX_CONFIG_BYTES, MAX_CONFIG_ELEMENTS, MAX_KEY_BYTES};
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::{tensor, ServerConfig};

/// A TOML text of dotted keys with just under [`MAX_CONFIG_ELEMENTS`] structural marks (the
/// slowest shape for the TOML parser per mark: ~20 µs a line).
pub fn toml_dotted_keys() -> String {
    let mut s = String::new();
    let mut i = 0;
    // 8 marks a line: 7 dots and an `=`.
    while (i + 1) * 8 < MAX_CONFIG_ELEMENTS {
        s.push_str(&format!("k{i}.a.b.c.d.e.f.g = 1\n"));
        i += 1;
    }
    s
}

/// A JSON text of 100 nested [`MAX_KEY_BYTES`]-byte keys over a list of as many values as
/// the value bound leaves (what used to take 17 s: a path was built per value).
pub fn json_deep_keys() -> String {
    let key = "a".repeat(MAX_KEY_BYTES);
    let depth = 100;
    let mut s = String::new();
    for _ in 0..depth {
        s.push_str(&format!("{{\"{key}\":"));
    }
    s.push('[');
    let n = MAX_CONFIG_ELEMENTS - depth - 2;
    for k in 0..n {
        if k > 0 {
            s.push(',');
        }
        s.push('0');
    }
    s.push(']');
    s.push_str(&"}".repeat(depth));
    assert!(s.len() as u64 <= MAX_CONFIG_BYTES);
    s
}

/// A valid configuration with a long schedule of encounters (it parses, validates and is
/// built).
pub fn json_long_schedule() -> String {
    let n = 3000;
    let entries: Vec<String> = (0..n)
        .map(|i| {
            format!(
                "{{\"start_s\": {}, \"duration_s\": 3.5, \"fin\": {}, \"radius_m\": 0.25}}",
                10.0 + 10.0 * i as f64,
                i % 4
            )
        })
        .collect();
    format!(
        "{{\"sim\": {{\"episode_s\": {}}}, \"obstacles\": {{\"arrivals\": \"schedule\", \
         \"schedule\": [{}]}}}}",
        10.0 * (n + 2) as f64,
        entries.join(", ")
    )
}

/// CreateWorld requests of `texts` (as many copies as fit the default message limit, one
/// per env).
pub fn create_with(text: &str, cfg: &ServerConfig) -> Bytes {
    let room = cfg.max_message_bytes - 4096;
    let copies = (room / text.len()).clamp(1, cfg.max_envs);
    let mut settings = HashMap::new();
    settings.insert(
        "config".to_string(),
        tensor::strings(vec![text.to_string(); copies], &[copies]),
    );
    settings.insert(
        "num_envs".to_string(),
        tensor::int64s(vec![copies as i64], &[]),
    );
    super::encode(Req::CreateWorld(CreateWorldRequest { settings }))
}

/// The largest valid world: `max_envs` envs of the default configuration.
pub fn create_largest(cfg: &ServerConfig) -> Bytes {
    let mut settings = HashMap::new();
    settings.insert(
        "num_envs".to_string(),
        tensor::int64s(vec![cfg.max_envs as i64], &[]),
    );
    super::encode(Req::CreateWorld(CreateWorldRequest { settings }))
}

/// Every worst-case request, named.
pub fn requests(cfg: &ServerConfig) -> Vec<(&'static str, Bytes)> {
    vec![
        ("toml-dotted-keys", create_with(&toml_dotted_keys(), cfg)),
        ("json-deep-keys", create_with(&json_deep_keys(), cfg)),
        (
            "json-long-schedule",
            create_with(&json_long_schedule(), cfg),
        ),
        ("largest-world", create_largest(cfg)),
    ]
}

/// The victim of an attack: a client of its own with a default 1-env world, stepping it for
/// `duration`; every step's round trip, in order.
pub async fn victim_steps(
    addr: std::net::SocketAddr,
    duration: std::time::Duration,
) -> Vec<std::time::Duration> {
    use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
    let mut victim = super::Client::connect(addr).await;
    let (_, specs) = victim.create_join(HashMap::new()).await;
    let step = super::encode(Req::Step(StepRequest {
        actions: HashMap::new(),
        requested_observations: vec![super::uid(&specs, "observation")],
    }));
    let mut took = Vec::new();
    let end = std::time::Instant::now() + duration;
    while std::time::Instant::now() < end {
        let t0 = std::time::Instant::now();
        let r = victim.raw(step.clone()).await;
        assert!(matches!(r, Resp::Step(_)), "{r:?}");
        took.push(t0.elapsed());
    }
    took
}
