//! The hostile-load probe of issue 41: a victim client steps a 1-env world every 5 ms on a
//! `finstab-server` process while one attack runs beside it. Per attack it reports the
//! victim's steps (median, 99th percentile, worst), how long a new client takes to connect
//! and create a 1-env world, the server's resident memory (now and its peak), and whether
//! the server is still alive; then the goals of the issue, met or not.
//!
//! ```sh
//! cargo build --release -p finstab-server
//! cargo run --release -p finstab-server --example hostile -- [ATTACK ...] [--seconds S]
//! ```
//! Attacks (default: all, in this order):
//! - `idle-sockets`: 10 000 TCP connections that never send anything (the probe raises its
//!   descriptor limit to the hard limit first; the server inherits it);
//! - `slow-handshakes`: 500 connections that send half the HTTP/2 preface and stall, and are
//!   expected to be closed by the server at `--handshake-timeout-s`;
//! - `build-flood`: one client keeps the builders busy with costly but legal worlds (4 envs
//!   of 1024 wave components previewed 60 s ahead at 1 ms: seconds each);
//! - `memory-bomb`: a client asks again and again for 256 envs of a configuration at the edge
//!   of every range (~62 MB per env by its footprint).
//!
//! Last, SIGTERM while a world of 4096 costly envs is in the middle of a reset of several
//! seconds: the server must exit within its documented bound (`SHUTDOWN_GRACE_S`).
//!
//! `FINSTAB_SERVER_BINARY=PATH` probes another binary. Run it alone on the machine.

#[path = "../tests/suite/common/mod.rs"]
mod common;

use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::*;

/// The victim's period, and the goals of the issue.
const PERIOD: Duration = Duration::from_millis(5);
const WORST_STEP_GOAL_MS: f64 = 100.0;
const NEW_CLIENT_GOAL_S: f64 = 2.0;

const BOMB: &str = r#"{"sim": {"dt_s": 0.0001}, "observation": {"wave_preview_s": 60,
    "wave_preview_spacing_s": 0.0001, "history_steps": 64, "uncertainty_preview": true}}"#;
const COSTLY: &str = r#"{"waves": {"components": 1024}, "sim": {"dt_s": 0.001, "substeps": 1},
    "observation": {"wave_preview_s": 60, "wave_preview_spacing_s": 0.1}}"#;

/// A victim stepping a 1-env world every [`PERIOD`] until `stop`: its step round trips.
async fn victim(addr: SocketAddr, stop: Arc<AtomicBool>) -> Vec<f64> {
    let mut c = Client::connect(addr).await;
    let (_, specs) = c.create_join(HashMap::new()).await;
    let step = encode(Req::Step(StepRequest {
        actions: HashMap::new(),
        requested_observations: vec![uid(&specs, "observation")],
    }));
    let mut took = Vec::new();
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let t0 = Instant::now();
        match tokio::time::timeout(Duration::from_secs(30), c.try_raw(step.clone())).await {
            Ok(Ok(Resp::Step(_))) => took.push(t0.elapsed().as_secs_f64() * 1e3),
            other => {
                eprintln!("victim: step failed: {other:?}");
                took.push(f64::INFINITY);
                break;
            }
        }
        next += PERIOD;
        tokio::time::sleep_until(next.into()).await;
    }
    took
}

/// Seconds a new client takes to connect and create a 1-env world (None: it failed or took
/// more than 30 s).
async fn new_client(addr: SocketAddr) -> Option<f64> {
    let t0 = Instant::now();
    let r = tokio::time::timeout(Duration::from_secs(30), async {
        let ch = tokio::time::timeout(Duration::from_secs(30), async {
            tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
                .ok()?
                .connect()
                .await
                .ok()
        })
        .await
        .ok()??;
        let mut c = Client::open(ch).await.ok()?;
        match c
            .try_raw(encode(Req::CreateWorld(CreateWorldRequest {
                settings: HashMap::new(),
            })))
            .await
        {
            Ok(Resp::CreateWorld(_)) => Some(()),
            other => {
                eprintln!("new client: {other:?}");
                None
            }
        }
    })
    .await;
    match r {
        Ok(Some(())) => Some(t0.elapsed().as_secs_f64()),
        _ => None,
    }
}

/// Median, 99th percentile, worst, ms.
fn summary(mut v: Vec<f64>) -> (f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99), at(1.0))
}

/// One attack: what it holds while the victim steps.
enum Held {
    /// The sockets, and when to look which the server closed.
    Sockets(Vec<std::net::TcpStream>, Instant),
    Task(tokio::task::JoinHandle<(u64, u64)>, Arc<AtomicBool>),
}

fn world_settings(config: &str, n: i64) -> HashMap<String, Tensor> {
    [
        ("config".to_string(), string(config)),
        ("num_envs".to_string(), int(n)),
    ]
    .into_iter()
    .collect()
}

/// A client asking for `settings` again and again (destroying what it gets): (built,
/// refused).
fn flood(addr: SocketAddr, settings: HashMap<String, Tensor>) -> Held {
    let stop = Arc::new(AtomicBool::new(false));
    let s = Arc::clone(&stop);
    let task = tokio::spawn(async move {
        let mut c = Client::connect(addr).await;
        let create = encode(Req::CreateWorld(CreateWorldRequest { settings }));
        let (mut built, mut refused) = (0, 0);
        while !s.load(Ordering::Relaxed) {
            match c.try_raw(create.clone()).await {
                Ok(Resp::CreateWorld(w)) => {
                    built += 1;
                    let _ = c
                        .try_raw(encode(Req::DestroyWorld(DestroyWorldRequest {
                            world_name: w.world_name,
                        })))
                        .await;
                }
                Ok(other) => {
                    if refused == 0 {
                        eprintln!("flood: first refusal: {other:?}");
                    }
                    refused += 1
                }
                Err(_) => break,
            }
        }
        (built, refused)
    });
    Held::Task(task, stop)
}

/// A TCP connection to `addr` from one of 200 loopback addresses (127.0.1.1 – 127.0.1.200,
/// in turn): a distributed attacker, which the server's per-peer limit alone cannot stop,
/// apart from the victim and the new client (127.0.0.1).
fn attacker_socket(addr: SocketAddr) -> std::io::Result<std::net::TcpStream> {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let k = NEXT.fetch_add(1, Ordering::Relaxed) % 200;
    let s = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None)?;
    let from = SocketAddr::from(([127, 0, 1, 1 + k as u8], 0));
    s.bind(&from.into())?;
    s.connect_timeout(&addr.into(), Duration::from_secs(2))?;
    Ok(s.into())
}

fn start(attack: &str, addr: SocketAddr) -> Held {
    match attack {
        "idle-sockets" => {
            let mut v = Vec::new();
            for _ in 0..10_000 {
                match attacker_socket(addr) {
                    Ok(s) => v.push(s),
                    Err(e) => {
                        eprintln!("idle-sockets: stopped at {} sockets: {e}", v.len());
                        break;
                    }
                }
            }
            Held::Sockets(v, Instant::now())
        }
        "slow-handshakes" => {
            let mut v = Vec::new();
            for _ in 0..500 {
                if let Ok(mut s) = attacker_socket(addr) {
                    let _ = s.write_all(b"PRI * HTTP/2.0\r\n");
                    v.push(s);
                }
            }
            // Past the server's handshake deadline (default --handshake-timeout-s).
            let deadline = finstab_server::ServerConfig::default().handshake_timeout_s + 2.0;
            Held::Sockets(v, Instant::now() + Duration::from_secs_f64(deadline))
        }
        "build-flood" => flood(addr, world_settings(COSTLY, 4)),
        "memory-bomb" => flood(addr, world_settings(BOMB, 256)),
        other => panic!(
            "unknown attack {other:?} (idle-sockets, slow-handshakes, build-flood, memory-bomb)"
        ),
    }
}

/// Ends an attack; says what became of it.
async fn end(held: Held) -> String {
    match held {
        Held::Sockets(v, look) => {
            tokio::time::sleep_until(look.into()).await;
            // Those the server closed read end-of-file (or an error) once what it sent (its
            // HTTP/2 settings) is drained.
            let mut closed = 0;
            for mut s in v {
                let _ = s.set_read_timeout(Some(Duration::from_millis(1)));
                let mut b = [0u8; 1024];
                loop {
                    match s.read(&mut b) {
                        Ok(0) => {
                            closed += 1;
                            break;
                        }
                        Ok(_) => continue,
                        Err(e)
                            if e.kind() == std::io::ErrorKind::WouldBlock
                                || e.kind() == std::io::ErrorKind::TimedOut =>
                        {
                            break
                        }
                        Err(_) => {
                            closed += 1;
                            break;
                        }
                    }
                }
            }
            format!("{closed} of its sockets closed by the server")
        }
        Held::Task(task, stop) => {
            stop.store(true, Ordering::Relaxed);
            match tokio::time::timeout(Duration::from_secs(120), task).await {
                Ok(Ok((b, r))) => format!("its requests: {b} built, {r} refused"),
                _ => "its client did not end".into(),
            }
        }
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let mut attacks: Vec<String> = Vec::new();
    let mut seconds = 10.0;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--seconds" {
            seconds = args
                .next()
                .and_then(|s| s.parse().ok())
                .expect("--seconds S");
        } else {
            attacks.push(a);
        }
    }
    if attacks.is_empty() {
        attacks = [
            "idle-sockets",
            "slow-handshakes",
            "build-flood",
            "memory-bomb",
        ]
        .map(String::from)
        .to_vec();
    }
    // Room for 10 000 sockets here and in the server (which inherits the limit).
    if let Ok((_, hard)) = rlimit::Resource::NOFILE.get() {
        let _ = rlimit::Resource::NOFILE.set(hard.min(1 << 20), hard);
    }
    let (mut child, addr) = spawn_server_process(&[]);
    let pid = child.id();
    println!("finstab-server (pid {pid}, default settings) on {addr}");
    let mut rows = Vec::new();
    let mut met_all = true;
    for attack in std::iter::once("alone".to_string()).chain(attacks) {
        let stop = Arc::new(AtomicBool::new(false));
        let victim_task = tokio::spawn(victim(addr, Arc::clone(&stop)));
        tokio::time::sleep(Duration::from_millis(300)).await;
        let t0 = Instant::now();
        let held = (attack != "alone").then(|| start(&attack, addr));
        let setup_s = t0.elapsed().as_secs_f64();
        tokio::time::sleep(Duration::from_secs_f64(seconds / 2.0)).await;
        let fresh = new_client(addr).await;
        let rest = (seconds / 2.0 - fresh.unwrap_or(0.0)).max(0.5);
        tokio::time::sleep(Duration::from_secs_f64(rest)).await;
        let rss = rss_mb(pid);
        let fate = match held {
            Some(h) => end(h).await,
            None => String::new(),
        };
        stop.store(true, Ordering::Relaxed);
        let steps = victim_task.await.unwrap_or_default();
        let n = steps.len();
        let (med, p99, worst) = summary(steps);
        let alive = matches!(child.try_wait(), Ok(None));
        let met =
            worst < WORST_STEP_GOAL_MS && fresh.is_some_and(|s| s < NEW_CLIENT_GOAL_S) && alive;
        if attack != "alone" {
            met_all &= met;
        }
        rows.push(format!(
            "{attack:<16} {n:>6} {med:>8.2} {p99:>8.2} {worst:>8.1} {:>10} {rss:>8.0} {:>6} {}  ({:.1} s to mount; {fate})",
            fresh.map_or("failed".to_string(), |s| format!("{s:.3}")),
            if alive { "yes" } else { "NO" },
            if met { "met" } else { "NOT met" },
            setup_s,
        ));
        if !alive {
            break;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let peak = status_bytes(&pid.to_string(), "VmHWM:") as f64 / (1024.0 * 1024.0);
    // SIGTERM under load: a client resets a world of 4096 costly envs (each reset takes
    // seconds) again and again; the server is told to stop in the middle of one.
    let exit_s = if matches!(child.try_wait(), Ok(None)) {
        let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
        let loader = tokio::spawn(async move {
            let mut c = Client::connect(addr).await;
            let config =
                r#"{"waves": {"components": 1024}, "observation": {"wave_preview_s": 10}}"#;
            let Resp::CreateWorld(w) = c
                .call(Req::CreateWorld(CreateWorldRequest {
                    settings: world_settings(config, 4096),
                }))
                .await
            else {
                return;
            };
            let Resp::JoinWorld(_) = c
                .call(Req::JoinWorld(JoinWorldRequest {
                    world_name: w.world_name,
                    settings: HashMap::new(),
                }))
                .await
            else {
                return;
            };
            let reset = encode(Req::Reset(ResetRequest {
                settings: HashMap::new(),
            }));
            c.send_raw(reset.clone()).await;
            let _ = ready_tx.send(());
            while let Ok(Some(_)) = c.answer().await {
                c.send_raw(reset.clone()).await;
            }
        });
        match tokio::time::timeout(Duration::from_secs(120), ready_rx).await {
            Ok(Ok(())) => {
                tokio::time::sleep(Duration::from_millis(500)).await;
                let t0 = Instant::now();
                let _ = Command::new("kill")
                    .args(["-TERM", &pid.to_string()])
                    .status();
                let exit = loop {
                    if let Ok(Some(_)) = child.try_wait() {
                        break t0.elapsed().as_secs_f64();
                    }
                    if t0.elapsed() > Duration::from_secs(30) {
                        break f64::INFINITY;
                    }
                    std::thread::sleep(Duration::from_millis(2));
                };
                loader.abort();
                exit
            }
            _ => {
                eprintln!("sigterm: the 4096-env world was not built");
                f64::NAN
            }
        }
    } else {
        f64::NAN
    };
    println!(
        "\nattack           steps  median ms   p99 ms  worst ms  new client s  RSS MB alive  goal (worst < {WORST_STEP_GOAL_MS} ms, new client < {NEW_CLIENT_GOAL_S} s, alive)"
    );
    for r in rows {
        println!("{r}");
    }
    let bound = finstab_server::serve::SHUTDOWN_GRACE_S;
    println!(
        "\nSIGTERM while a 4096-env world resets: exited in {exit_s:.2} s (documented bound {bound} s: {})",
        if exit_s <= bound { "met" } else { "NOT met" }
    );
    met_all &= exit_s <= bound;
    println!("server peak RSS {peak:.0} MB; every goal met: {met_all}");
    let _ = child.kill();
    let _ = child.wait();
}
