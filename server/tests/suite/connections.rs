//! Connections as a budget (issue 41.1): a connection that makes no request is closed after
//! `--handshake-timeout-s` (plain TCP, a bare HTTP/2 preface, a TLS port never sent a
//! ClientHello); one peer address holds at most `--max-connections-per-peer`; at
//! `--max-connections` a new connection takes the place of the oldest still in its
//! handshake; and at the process's descriptor limit the server neither spins nor dies. Every
//! client on loopback (127.0.0.2 and 127.0.0.3 play other machines), every wait bounded.

use crate::common;

use std::collections::HashMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::{Duration, Instant};

use common::*;
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::{Code, Running, ServerConfig};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

/// A TCP connection to `server` from the loopback address `from` (127.0.0.x).
async fn tcp_from(from: [u8; 4], server: SocketAddr) -> TcpStream {
    let s = TcpSocket::new_v4().expect("socket");
    s.bind(SocketAddr::new(IpAddr::V4(Ipv4Addr::from(from)), 0))
        .expect("bind a loopback source");
    s.connect(server).await.expect("connect")
}

/// Whether the server closes `s` within `within` (a read returns end of file or an error).
async fn closed_within(s: &mut TcpStream, within: Duration) -> bool {
    let mut buf = [0u8; 256];
    let deadline = Instant::now() + within;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, s.read(&mut buf)).await {
            Err(_) => return false,
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            Ok(Ok(_)) => continue, // the server's SETTINGS frame: keep reading
        }
    }
}

/// A stream from the loopback address `from`, and a world created and joined on it.
async fn client_from(from: [u8; 4], server: SocketAddr) -> Result<Client, String> {
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{server}"))
        .map_err(|e| e.to_string())?
        .local_address(Some(IpAddr::V4(Ipv4Addr::from(from))))
        .connect_timeout(Duration::from_secs(5))
        .connect()
        .await
        .map_err(|e| format!("connect: {e}"))?;
    let mut c = Client::open(ch).await.map_err(|s| format!("open: {s}"))?;
    let settings = [("num_envs".to_string(), int(2))].into_iter().collect();
    match c
        .call(Req::CreateWorld(CreateWorldRequest { settings }))
        .await
    {
        Resp::CreateWorld(w) => {
            let r = c
                .call(Req::JoinWorld(JoinWorldRequest {
                    world_name: w.world_name,
                    settings: HashMap::new(),
                }))
                .await;
            match r {
                Resp::JoinWorld(_) => Ok(c),
                r => Err(format!("join: {r:?}")),
            }
        }
        r => Err(format!("create: {r:?}")),
    }
}

fn serve(cfg: ServerConfig) -> Running {
    server(cfg)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_connection_that_makes_no_request_is_closed_after_the_handshake_timeout() {
    let _machine = common::shared().await;
    let mut server = serve(ServerConfig {
        handshake_timeout_s: 0.5,
        ..ServerConfig::default()
    });
    let addr = server.local_addr;
    // Silent; a bare HTTP/2 preface (and its SETTINGS) and nothing more; a partial preface.
    let mut silent = tcp_from([127, 0, 0, 1], addr).await;
    let mut preface = tcp_from([127, 0, 0, 1], addr).await;
    preface
        .write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\x00\x00\x00\x04\x00\x00\x00\x00\x00")
        .await
        .unwrap();
    let mut partial = tcp_from([127, 0, 0, 1], addr).await;
    partial.write_all(b"PRI * HT").await.unwrap();
    // A client that makes its request at once and then idles past the timeout keeps working.
    let mut good = client_from([127, 0, 0, 1], addr).await.expect("a client");
    let t0 = Instant::now();
    for (what, s) in [
        ("silent", &mut silent),
        ("preface", &mut preface),
        ("partial", &mut partial),
    ] {
        assert!(closed_within(s, WAIT).await, "{what} still open");
    }
    let took = t0.elapsed();
    assert!(
        took >= Duration::from_millis(300),
        "{took:?}: closed before the timeout"
    );
    tokio::time::sleep(Duration::from_millis(700)).await;
    let Resp::Step(_) = good.call(Req::Step(StepRequest::default())).await else {
        panic!("the client that made a request was cut")
    };
    let st = server.stats();
    assert!(st.handshakes_timed_out >= 3, "{st:?}");
    server.shutdown().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tls_port_closes_a_connection_that_never_sends_its_client_hello() {
    let _machine = common::shared().await;
    let (cert, key, _) = self_signed("hs");
    let dir = cert.parent().map(std::path::Path::to_path_buf).unwrap();
    let mut server = serve(ServerConfig {
        handshake_timeout_s: 0.5,
        tls_cert: Some(cert),
        tls_key: Some(key),
        ..ServerConfig::default()
    });
    let mut silent = tcp_from([127, 0, 0, 1], server.local_addr).await;
    assert!(
        closed_within(&mut silent, WAIT).await,
        "a silent TLS connection still open"
    );
    assert!(server.stats().handshakes_timed_out >= 1);
    server.shutdown().unwrap();
    let _ = std::fs::remove_dir_all(dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_peer_cannot_take_the_connections_every_other_needs() {
    let _machine = common::shared().await;
    let mut server = serve(ServerConfig {
        max_connections: 12,
        max_connections_per_peer: 4,
        handshake_timeout_s: 60.0,
        ..ServerConfig::default()
    });
    let addr = server.local_addr;
    // 10 silent connections from one address: 4 are kept, 6 closed at once.
    let mut flood = Vec::new();
    for _ in 0..10 {
        flood.push(tcp_from([127, 0, 0, 1], addr).await);
    }
    let mut closed = 0;
    for s in &mut flood {
        closed += usize::from(closed_within(s, Duration::from_millis(500)).await);
    }
    assert_eq!(closed, 6, "{:?}", server.stats());
    assert_eq!(server.stats().sockets_refused_per_peer, 6);
    // Another machine connects, creates a world and steps.
    let mut other = client_from([127, 0, 0, 2], addr)
        .await
        .expect("another peer");
    let Resp::Step(_) = other.call(Req::Step(StepRequest::default())).await else {
        panic!("step")
    };
    // Silent connections from two more machines fill the budget (12): a new client from a
    // fourth takes the place of the oldest still in its handshake, and works.
    let mut more = Vec::new();
    for from in [[127, 0, 0, 3], [127, 0, 0, 4]] {
        for _ in 0..4 {
            more.push(tcp_from(from, addr).await);
        }
    }
    let t0 = Instant::now();
    let mut late = client_from([127, 0, 0, 5], addr)
        .await
        .expect("a client at the budget");
    assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
    let Resp::Step(_) = late.call(Req::Step(StepRequest::default())).await else {
        panic!("step at the budget")
    };
    let Resp::Step(_) = other.call(Req::Step(StepRequest::default())).await else {
        panic!("the first client was cut: it had made its requests")
    };
    let st = server.stats();
    assert!(
        st.sockets <= st.sockets_cap + finstab_server::connection::MAX_OVERDRAFT,
        "{st:?}"
    );
    assert_eq!(st.sockets_cap, 12);
    // The oldest silent connection (the flood's first kept one) was the one replaced.
    assert!(closed_within(&mut flood[0], Duration::from_secs(2)).await);
    server.shutdown().unwrap();
}

/// At the budget, a connection whose client has sent something (its handshake under way)
/// is closed only when no silent one is left: a client that began its handshake before a
/// flood of silent connections from many machines survives it, the silent ones take each
/// other's places, and once only speaking ones are left the oldest of those goes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_connection_that_speaks_outlives_a_flood_of_silent_ones() {
    let _machine = common::shared().await;
    let mut server = serve(ServerConfig {
        max_connections: 8,
        handshake_timeout_s: 60.0,
        ..ServerConfig::default()
    });
    let addr = server.local_addr;
    // Half an HTTP/2 preface: it has spoken, and made no request.
    let mut speaking = tcp_from([127, 0, 0, 2], addr).await;
    speaking.write_all(b"PRI * HTTP/2.0\r\n").await.unwrap();
    wait_for("the server to read it", || server.stats().sockets == 1).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    // 40 silent connections from 20 addresses: the budget (8) is filled and each new one
    // replaces an older silent one (up to MAX_OVERDRAFT admitted beyond it while those
    // close).
    let mut silent = Vec::new();
    for k in 0..40u8 {
        silent.push(tcp_from([127, 0, 1, 1 + k % 20], addr).await);
    }
    let mut closed = 0;
    for s in &mut silent {
        closed += usize::from(closed_within(s, Duration::from_millis(300)).await);
    }
    let overdraft = finstab_server::connection::MAX_OVERDRAFT;
    assert!(
        closed >= 40 - 7 - overdraft,
        "{closed} closed: {:?}",
        server.stats()
    );
    assert!(
        server.stats().sockets <= 8 + overdraft,
        "{:?}",
        server.stats()
    );
    assert!(
        !closed_within(&mut speaking, Duration::from_millis(300)).await,
        "the connection that spoke was closed for a silent one"
    );
    // Only speaking connections left: the next ones replace the oldest of them.
    drop(silent);
    wait_for("the silent ones to close", || server.stats().sockets == 1).await;
    let mut later = Vec::new();
    for k in 0..8u8 {
        let mut s = tcp_from([127, 0, 2, 1 + k], addr).await;
        s.write_all(b"PRI * HTTP/2.0\r\n").await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
        later.push(s);
    }
    assert!(closed_within(&mut speaking, Duration::from_secs(2)).await);
    server.shutdown().unwrap();
}

fn envs(n: i64) -> HashMap<String, Tensor> {
    [("num_envs".to_string(), int(n))].into_iter().collect()
}

/// A CreateWorld of `n` envs on `c`'s stream.
async fn create(c: &mut Client, n: i64) -> Resp {
    c.call(Req::CreateWorld(CreateWorldRequest { settings: envs(n) }))
        .await
}

/// Per-client quotas (a client is its peer address: 127.0.0.2 and 127.0.0.3 play two
/// machines): one client's streams, worlds, envs and memory stop at its quotas, each
/// refusal naming its flag, while the other client still gets what the server has; what a
/// client held comes back when its stream ends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn per_client_quotas_hold_between_two_clients() {
    let _machine = common::shared().await;
    let s = finstab_server::world::parse_create(&envs(4), &ServerConfig::default()).unwrap();
    let four = finstab_server::world::footprint(&s).total_bytes();
    let mut server = serve(ServerConfig {
        max_streams_per_client: 2,
        max_worlds_per_client: 3,
        max_envs_per_client: 10,
        max_memory_bytes_per_client: 4 * four,
        ..ServerConfig::default()
    });
    let addr = server.local_addr;
    let (a, b) = ([127, 0, 0, 2], [127, 0, 0, 3]);
    // Streams: a's third is refused naming the quota; b still opens two.
    let mut a1 = client_from(a, addr).await.expect("a's first stream");
    let _a2 = client_from(a, addr).await.expect("a's second stream");
    let Err(e) = client_from(a, addr).await else {
        panic!("a's third stream was opened")
    };
    assert!(e.contains("--max-streams-per-client = 2"), "{e}");
    let mut b1 = client_from(b, addr).await.expect("b's first stream");
    let _b2 = client_from(b, addr).await.expect("b's second stream");
    // (client_from made one 2-env world on each stream.) Worlds: a owns 2; its third is
    // allowed, its fourth refused.
    assert!(matches!(create(&mut a1, 1).await, Resp::CreateWorld(_)));
    let r = create(&mut a1, 1).await;
    let (code, msg) = refusal(&r).expect("a's fourth world refused");
    assert_eq!(code, Code::ResourceExhausted as i32);
    assert!(msg.contains("--max-worlds-per-client = 3"), "{msg}");
    // Envs: b holds 4 (two 2-env worlds); 7 more would pass its 10.
    let r = create(&mut b1, 7).await;
    let (_, msg) = refusal(&r).expect("b's envs beyond its quota refused");
    assert!(msg.contains("--max-envs-per-client = 10"), "{msg}");
    // Memory: a 4-env world fits b's bytes (4 × a 4-env world's) beside its two; a world
    // of costlier envs, within every other quota, does not.
    assert!(matches!(create(&mut b1, 4).await, Resp::CreateWorld(_)));
    let mut c = client_from([127, 0, 0, 4], addr)
        .await
        .expect("a third client");
    let costly = |n: i64| -> HashMap<String, Tensor> {
        let mut m = envs(n);
        m.insert(
            "config".into(),
            string(
                r#"{"sim": {"dt_s": 0.01, "substeps": 1},
                    "observation": {"wave_preview_s": 60, "wave_preview_spacing_s": 0.01}}"#,
            ),
        );
        m
    };
    let s = finstab_server::world::parse_create(&costly(6), &ServerConfig::default()).unwrap();
    let big = finstab_server::world::footprint(&s).total_bytes();
    assert!(big > 4 * four, "{big} vs 4 × {four}");
    let r = c
        .call(Req::CreateWorld(CreateWorldRequest {
            settings: costly(6),
        }))
        .await;
    let (_, msg) = refusal(&r).expect("c's costly world refused");
    assert!(
        msg.contains("--max-memory-bytes-per-client") && msg.contains("this client's worlds"),
        "{msg}"
    );
    assert_eq!(server.stats().clients, 3);
    drop(c);
    // a's streams end: its quota is back, and b is untouched.
    drop(a1);
    drop(_a2);
    wait_for("a's and c's streams to end", || server.stats().clients == 1).await;
    let mut a3 = client_from(a, addr)
        .await
        .expect("a's stream after its others ended");
    assert!(matches!(create(&mut a3, 1).await, Resp::CreateWorld(_)));
    let Resp::Step(_) = b1.call(Req::Step(StepRequest::default())).await else {
        panic!("b's step")
    };
    server.shutdown().unwrap();
}

/// The server binary under a descriptor limit of 256 (the budget: (256 − 64) / 2 = 96),
/// sent 400 silent connections: it stays alive, uses little CPU while they are held (no
/// accept loop spinning on `EMFILE`), and serves a new client once they are gone.
#[test]
fn at_the_descriptor_limit_the_server_neither_spins_nor_dies() {
    let _machine = common::shared_blocking();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_finstab-server"));
    cmd.args([
        "--address",
        &format!("127.0.0.1:{port}"),
        "--max-connections-per-peer",
        "65536",
        "--handshake-timeout-s",
        "600",
    ])
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::null());
    // SAFETY: setrlimit is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut cmd, || {
            rlimit::setrlimit(rlimit::Resource::NOFILE, 256, 256)
        });
    }
    let mut child = cmd.spawn().expect("the server binary");
    let addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let result = rt.block_on(async {
        let t0 = Instant::now();
        while TcpStream::connect(addr).await.is_err() {
            assert!(t0.elapsed() < WAIT, "the server did not start");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let mut held = Vec::new();
        for _ in 0..400 {
            if let Ok(s) = TcpStream::connect(addr).await {
                held.push(s);
            }
        }
        let cpu0 = cpu_s(child.id());
        tokio::time::sleep(Duration::from_secs(2)).await;
        let spent = cpu_s(child.id()) - cpu0;
        let mut open = 0;
        for s in &mut held {
            open += usize::from(!closed_within(s, Duration::from_millis(20)).await);
        }
        drop(held);
        tokio::time::sleep(Duration::from_millis(200)).await;
        let served = client_from([127, 0, 0, 2], addr).await;
        (spent, open, served.map(|_| ()))
    });
    let alive = child.try_wait().unwrap().is_none();
    let _ = child.kill();
    let _ = child.wait();
    let (spent, open, served) = result;
    assert!(alive, "the server died");
    assert!(
        open <= 96 + 16,
        "{open} connections open under a budget of 96"
    );
    assert!(
        spent < 1.0,
        "{spent} s of CPU in 2 s with its connections held: it spins"
    );
    served.expect("a client after the flood");
}

/// User + system CPU time of process `pid`, s (Linux `/proc/PID/stat`).
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = [11, 12]
        .iter()
        .filter_map(|&i| fields.get(i).and_then(|x| x.parse::<f64>().ok()))
        .sum();
    ticks / 100.0 // USER_HZ
}
