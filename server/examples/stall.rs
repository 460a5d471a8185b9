//! The stall benchmark of issue 26: a 1-env Step's latency on a `finstab-server` process,
//! alone and while other clients send worst-case configurations within every limit (the
//! costliest texts to read packed into the largest messages, and the largest valid world;
//! see `tests/suite/common/attack.rs`), then the time the server takes to exit on SIGTERM during
//! the attack.
//!
//! ```sh
//! cargo build --release -p finstab-server
//! cargo run --release -p finstab-server --example stall -- [SECONDS] [ATTACKERS]
//! ```
//! (defaults 20 s, 3 attacking streams; `FINSTAB_SERVER_BINARY=PATH` measures another binary). The guard in the test suite is `tests/suite/stall.rs`.

#[path = "../tests/suite/common/mod.rs"]
mod common;

use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::ServerConfig;

/// Median, 99th percentile and maximum, ms.
fn summary(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] * 1e3;
    (at(0.5), at(0.99), at(1.0))
}

async fn steps(addr: std::net::SocketAddr, seconds: f64) -> Vec<f64> {
    attack::victim_steps(addr, Duration::from_secs_f64(seconds))
        .await
        .iter()
        .map(Duration::as_secs_f64)
        .collect()
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let seconds: f64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let attackers: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    let (mut child, addr) = spawn_server_process(&[]);
    let pid = child.id();
    let cfg = ServerConfig::default();
    println!(
        "finstab-server (pid {pid}, default settings) on {addr}; {attackers} attacking streams"
    );
    let rss0 = rss_mb(pid);
    let alone = summary(steps(addr, seconds / 2.0).await);

    let requests = Arc::new(attack::requests(&cfg));
    let stop = Arc::new(AtomicBool::new(false));
    let counts: Arc<Vec<(AtomicU64, AtomicU64)>> = Arc::new(
        (0..requests.len())
            .map(|_| (AtomicU64::new(0), AtomicU64::new(0)))
            .collect(),
    );
    let mut tasks = Vec::new();
    for k in 0..attackers {
        let (requests, stop, counts) = (
            Arc::clone(&requests),
            Arc::clone(&stop),
            Arc::clone(&counts),
        );
        tasks.push(tokio::spawn(async move {
            let mut c = Client::connect(addr).await;
            let mut i = k;
            while !stop.load(Ordering::Relaxed) {
                let j = i % requests.len();
                i += 1;
                if c.tx.send(requests[j].1.clone()).await.is_err() {
                    break;
                }
                let Ok(Some(answer)) = c.rx.message().await else {
                    break;
                };
                match answer.payload {
                    Some(Resp::CreateWorld(w)) => {
                        counts[j].0.fetch_add(1, Ordering::Relaxed);
                        let d = encode(Req::DestroyWorld(DestroyWorldRequest {
                            world_name: w.world_name,
                        }));
                        if c.tx.send(d).await.is_err() || c.rx.message().await.is_err() {
                            break;
                        }
                    }
                    _ => {
                        counts[j].1.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }));
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let attacked = summary(steps(addr, seconds).await);
    let rss1 = rss_mb(pid);
    let t0 = Instant::now();
    let _ = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let status = loop {
        if let Ok(Some(s)) = child.try_wait() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            break child.wait().expect("wait");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let exit_s = t0.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    for t in tasks {
        let _ = tokio::time::timeout(Duration::from_secs(5), t).await;
    }
    println!("\n1-env Step round trip, ms     median      p99      max");
    println!(
        "alone                   {:>12.3} {:>8.3} {:>8.1}",
        alone.0, alone.1, alone.2
    );
    println!(
        "during the attack       {:>12.3} {:>8.3} {:>8.1}",
        attacked.0, attacked.1, attacked.2
    );
    println!("\nworst-case requests answered (built / refused):");
    for (j, (name, bytes)) in requests.iter().enumerate() {
        println!(
            "  {name:<20} {:>6.1} MB: {} / {}",
            bytes.len() as f64 / 1e6,
            counts[j].0.load(Ordering::Relaxed),
            counts[j].1.load(Ordering::Relaxed)
        );
    }
    println!("\nserver RSS {rss0:.0} MB before the attack, {rss1:.0} MB during it");
    println!(
        "SIGTERM during the attack: exited in {exit_s:.2} s ({status}); documented bound {} s",
        finstab_server::serve::SHUTDOWN_GRACE_S
    );
    println!(
        "goal: worst latency under 100 ms during the attack: {}",
        if attacked.2 < 100.0 { "met" } else { "NOT met" }
    );
}
