//! The long run of the protocol fuzzer (`tests/suite/common/fuzz.rs`) against a `finstab-server`
//! process on loopback: random well-formed and malformed requests of every kind and chaos
//! streams, checking after every batch that the server lives, serves a fresh client, and
//! that a world matches its twin. Reports the requests sent, the crashes (0), and the
//! server's memory before and after.
//!
//! ```sh
//! cargo build --release -p finstab-server
//! cargo run --release -p finstab-server --example fuzz -- [SECONDS] [SEED]
//! ```
//! (defaults 600 s, seed 1; `FINSTAB_SERVER_BINARY=PATH` runs it against another binary). The smoke in the test suite is `tests/suite/fuzz.rs`.

#[path = "../tests/suite/common/mod.rs"]
mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::{rss_mb, spawn_server_process};
use finstab_server::ServerConfig;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let seconds: f64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(600.0);
    let seed: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let (mut child, addr) = spawn_server_process(&["--idle-timeout-s", "60"]);
    let pid = child.id();
    let rss0 = rss_mb(pid);
    let limit = ServerConfig::default().transport_limit_bytes();
    let t0 = Instant::now();
    let mut total = common::fuzz::Report::default();
    let mut failure = None;
    let mut round = 0u64;
    // Rounds of 60 s, each with a fresh seed, so that a failure names a short reproducer.
    while t0.elapsed().as_secs_f64() < seconds {
        let left = (seconds - t0.elapsed().as_secs_f64()).clamp(1.0, 60.0);
        let s = seed.wrapping_mul(1_000_003).wrapping_add(round);
        let alive = || {
            std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .map(|st| !st.contains(") Z"))
                .unwrap_or(false)
        };
        match common::fuzz::run(addr, s, Duration::from_secs_f64(left), 200, limit, alive).await {
            Ok(r) => {
                total.requests += r.requests;
                total.refused += r.refused;
                total.accepted += r.accepted;
                total.chaos += r.chaos;
                total.batches += r.batches;
                println!(
                    "round {round} (seed {s}): {} requests, {} refused, {} accepted, {} chaos streams, {} batches; server RSS {:.0} MB",
                    r.requests, r.refused, r.accepted, r.chaos, r.batches, rss_mb(pid)
                );
            }
            Err(e) => {
                failure = Some(format!("round {round} (seed {s}): {e}"));
                break;
            }
        }
        round += 1;
    }
    let crashed = child.try_wait().ok().flatten();
    let rss1 = rss_mb(pid);
    let _ = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let status = child.wait().expect("wait");
    println!(
        "\n{:.0} s: {} requests sent ({} fuzzed refused, {} fuzzed accepted and mirrored, {} chaos streams), {} batches checked",
        t0.elapsed().as_secs_f64(),
        total.requests,
        total.refused,
        total.accepted,
        total.chaos,
        total.batches
    );
    println!(
        "crashes: {}; server RSS {rss0:.0} MB at start, {rss1:.0} MB at the end; exit on SIGTERM: {status}",
        usize::from(crashed.is_some())
    );
    if let Some(f) = failure {
        println!("FAILED: {f}");
        std::process::exit(1);
    }
}
