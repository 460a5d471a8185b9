//! The server as a trust boundary: what a request declares never decides an allocation; a
//! malformed request costs its stream one error answer; world builds are bounded, named and
//! off the serving threads; a client that stops reading loses its world like an idle one;
//! shutdown ends every stream at once, saying so; TLS files are checked at start. Every test
//! talks to the server on loopback, every wait bounded.

use crate::common;

use std::collections::HashMap;
use std::time::{Duration, Instant};

use common::*;
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::tensor::Payload;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::{tensor, Code, ServerConfig};

fn with_shape(mut t: Tensor, shape: &[i32]) -> Tensor {
    t.shape = shape.to_vec();
    t
}

fn one(name: &str, t: Tensor) -> HashMap<String, Tensor> {
    [(name.to_string(), t)].into_iter().collect()
}

/// Every tensor a request may carry, each of one element declaring `shape`, with the field
/// its refusal must name.
fn declared(world: &str, shape: &[i32]) -> Vec<(Req, &'static str)> {
    let s = |t: Tensor| with_shape(t, shape);
    let create =
        |settings: HashMap<String, Tensor>| Req::CreateWorld(CreateWorldRequest { settings });
    let mut with_n = one("num_envs", int(4));
    with_n.insert("config_index".into(), s(tensor::int64s(vec![0], &[])));
    let mut seeds = one("seeds", tensor::uint64s(vec![1; 4], &[4]));
    seeds.insert("seeds_present".into(), s(tensor::bools(vec![true], &[])));
    let action = |uid: u64, t: Tensor| {
        Req::Step(StepRequest {
            actions: [(uid, s(t))].into_iter().collect(),
            requested_observations: vec![1],
        })
    };
    vec![
        (
            create(one("num_envs", s(tensor::int64s(vec![4], &[])))),
            "num_envs",
        ),
        (
            create(one("seed", s(tensor::uint64s(vec![1], &[])))),
            "seed",
        ),
        (
            create(one("shared", s(tensor::bools(vec![true], &[])))),
            "shared",
        ),
        (create(one("config", s(string("realistic")))), "config"),
        (
            create(one("autoreset_mode", s(string("next_step")))),
            "autoreset_mode",
        ),
        (create(with_n), "config_index"),
        (
            Req::Reset(ResetRequest {
                settings: one("seed", s(tensor::int64s(vec![1], &[]))),
            }),
            "seed",
        ),
        (
            Req::Reset(ResetRequest {
                settings: one("seeds", s(tensor::int64s(vec![1], &[]))),
            }),
            "seeds",
        ),
        (
            Req::Reset(ResetRequest { settings: seeds }),
            "seeds_present",
        ),
        (
            Req::ResetWorld(ResetWorldRequest {
                world_name: world.into(),
                settings: one("reset_mask", s(tensor::bools(vec![true], &[]))),
            }),
            "reset_mask",
        ),
        (
            Req::JoinWorld(JoinWorldRequest {
                world_name: world.into(),
                settings: one("float64_actions", s(tensor::bools(vec![true], &[]))),
            }),
            "float64_actions",
        ),
        (action(1, tensor::floats(vec![0.5], &[])), "action"),
        (action(2, tensor::doubles(vec![0.5], &[])), "action_f64"),
    ]
}

async fn observation(c: &mut Client, actions: Vec<f64>, obs: u64) -> Vec<f32> {
    let n = actions.len() / 2;
    let Resp::Step(r) = c
        .call(Req::Step(StepRequest {
            actions: [(2, tensor::doubles(actions, &[n, 2]))]
                .into_iter()
                .collect(),
            requested_observations: vec![obs],
        }))
        .await
    else {
        panic!("step")
    };
    match &r.observations[&obs].payload {
        Some(Payload::Floats(a)) => a.array.clone(),
        _ => panic!("observation"),
    }
}

fn world_settings() -> HashMap<String, Tensor> {
    let mut s = one("num_envs", int(4));
    s.insert("seed".into(), int(3));
    s
}

/// The issue's example (a one-element `num_envs` declaring `[1 << 20, 1 << 20]` aborted the
/// server) and every other member of its class: each refused with INVALID_ARGUMENT naming
/// the field, in microseconds, without the memory; the world is as its twin.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn declared_shapes_never_decide_an_allocation() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig::default());
    let mut c = Client::connect(server.local_addr).await;
    let mut twin = Client::connect(server.local_addr).await;
    let (world, specs) = c
        .create_join_with(world_settings(), float64_actions())
        .await;
    twin.create_join_with(world_settings(), float64_actions())
        .await;
    let obs = uid(&specs, "observation");
    let a = vec![0.3, -0.2, 0.1, 0.0, -0.5, 0.5, 0.9, -0.9];
    assert_eq!(
        observation(&mut c, a.clone(), obs).await,
        observation(&mut twin, a.clone(), obs).await
    );
    let peak = peak_rss_bytes();
    let mut slowest = Duration::ZERO;
    let mut refused = 0;
    for shape in [
        &[1 << 20, 1 << 20][..],
        &[i32::MAX, i32::MAX, i32::MAX],
        &[-1, 1 << 30],
        &[1 << 16, 1 << 16, 1 << 16, 1 << 16],
        &[65_536 * 4],
    ] {
        for (req, field) in declared(&world, shape) {
            let t0 = Instant::now();
            let r = c.call(req).await;
            slowest = slowest.max(t0.elapsed());
            let (code, msg) = refusal(&r).unwrap_or_else(|| panic!("{field} {shape:?}: {r:?}"));
            assert_eq!(code, Code::InvalidArgument as i32, "{field}: {msg}");
            assert!(msg.starts_with(field), "{field} {shape:?}: {msg}");
            refused += 1;
        }
    }
    assert_eq!(refused, 65);
    assert!(
        slowest < Duration::from_millis(100),
        "the slowest refusal took {slowest:?}"
    );
    let grown = peak_rss_bytes().saturating_sub(peak);
    assert!(grown < 64 << 20, "peak memory grew by {grown} bytes");
    for k in 0..5 {
        let a: Vec<f64> = (0..8).map(|i| ((i + k) % 5) as f64 / 4.0 - 0.5).collect();
        assert_eq!(
            observation(&mut c, a.clone(), obs).await,
            observation(&mut twin, a, obs).await
        );
    }
    server.shutdown().unwrap();
}

/// A packed array of `n` one-byte varints as tensor field `field` (Int64Array etc.).
fn packed_tensor(field: u8, n: usize) -> Vec<u8> {
    let mut inner = vec![0x0a];
    prost::encoding::encode_varint(n as u64, &mut inner);
    inner.extend(std::iter::repeat_n(1u8, n));
    wrap(field << 3 | 2, &inner)
}

fn wrap(tag: u8, body: &[u8]) -> Vec<u8> {
    let mut v = vec![tag];
    prost::encoding::encode_varint(body.len() as u64, &mut v);
    v.extend_from_slice(body);
    v
}

/// A request that is malformed, not UTF-8, or holds more than its fields may hold costs one
/// error answer naming the cause; the stream reads on, the world is as its twin.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_requests_cost_one_answer_and_the_stream_reads_on() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig::default());
    let mut c = Client::connect(server.local_addr).await;
    let mut twin = Client::connect(server.local_addr).await;
    let (world, specs) = c
        .create_join_with(world_settings(), float64_actions())
        .await;
    twin.create_join_with(world_settings(), float64_actions())
        .await;
    let obs = uid(&specs, "observation");
    let join = |name: &[u8]| wrap(0x12, &wrap(0x0a, name));
    let entry =
        |key: &[u8], value: &[u8]| wrap(0x0a, &[wrap(0x0a, key), wrap(0x12, value)].concat());
    let config = |text: &[u8]| wrap(0x52, &wrap(0x0a, text));
    let many_entries: Vec<u8> = std::iter::repeat_n([0x0a_u8, 0x00], 100_000)
        .flatten()
        .collect();
    let mut many_uids = vec![0x12];
    prost::encoding::encode_varint(1_000_000, &mut many_uids);
    many_uids.extend(std::iter::repeat_n(1u8, 1_000_000));
    let huge_tensor = entry(b"seeds", &packed_tensor(8, 10_000_000));
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (
            b"\xff\xff\xff\xff".to_vec(),
            "request: not a valid protobuf message",
        ),
        (
            join(b"world-\xff"),
            "join_world.world_name: not valid UTF-8",
        ),
        (
            wrap(0x2a, &wrap(0x0a, b"w\xc3")),
            "reset_world.world_name: not valid UTF-8",
        ),
        (
            wrap(0x3a, &wrap(0x0a, b"\xe2\x82")),
            "destroy_world.world_name: not valid UTF-8",
        ),
        (
            wrap(0x0a, &entry(b"con\xfefig", &config(b"x"))),
            "create_world.settings: a setting name: not valid UTF-8",
        ),
        (
            wrap(0x0a, &entry(b"config", &config(b"r\xe9aliste"))),
            "config: string 0: not valid UTF-8",
        ),
        (
            wrap(0x7a, &wrap(0x0a, b"type.\xff")),
            "extension.type_url: not valid UTF-8",
        ),
        (
            wrap(0x0a, &many_entries),
            "create_world.settings: more than 64 entries",
        ),
        (
            wrap(0x1a, &many_uids),
            "requested_observations: more than 4096 UIDs",
        ),
        (wrap(0x22, &huge_tensor), "seeds: more than 131072 values"),
        (
            join(&vec![b'w'; 5000]),
            "join_world.world_name: 5000 bytes (at most 1024)",
        ),
        (vec![0x0b], "request: not a valid protobuf message (groups"),
        (
            wrap(0x1a, b"\x0a\x05abc"),
            "step: not a valid protobuf message",
        ),
        (
            vec![0u8; 20 << 20],
            "request: 20971520 bytes: the limit --max-message-bytes",
        ),
    ];
    for (bytes, want) in cases {
        let r = c.raw(bytes).await;
        let (code, msg) = refusal(&r).unwrap_or_else(|| panic!("{want}: {r:?}"));
        let limit = want.contains("--max-message-bytes");
        let code_want = if limit {
            Code::ResourceExhausted
        } else {
            Code::InvalidArgument
        };
        assert_eq!(code, code_want as i32, "{msg}");
        assert!(msg.starts_with(want), "want {want:?}, got {msg:?}");
        let a = vec![0.25; 8];
        assert_eq!(
            observation(&mut c, a.clone(), obs).await,
            observation(&mut twin, a, obs).await,
            "after {want}"
        );
    }
    // Beyond the transport's own limit the stream ends; the server serves the others.
    c.send_raw(vec![0u8; 40 << 20]).await;
    assert!(c.answer().await.is_err());
    let a = vec![0.5; 8];
    observation(&mut twin, a, obs).await;
    drop(c);
    let _ = world;
    wait_for("the broken stream's world to be freed", || {
        server.stats().worlds == 1
    })
    .await;
    server.shutdown().unwrap();
}

/// CreateWorld goes through the builders: at most --max-concurrent-builds at once, at most
/// --max-queued-builds queued besides the one next in line (one more is refused at once,
/// naming the flag), none longer
/// than --build-timeout-s (refused naming it; its reservation is held until the build ends);
/// and a slow build never delays another stream's step.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn world_builds_are_bounded_named_and_off_the_serving_threads() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig {
        max_concurrent_builds: 1,
        max_queued_builds: 1,
        build_timeout_s: 0.6,
        ..ServerConfig::default()
    });
    let addr = server.local_addr;
    let mut stepper = Client::connect(addr).await;
    let (_, specs) = stepper.create_join(HashMap::new()).await;
    let obs = uid(&specs, "observation");
    let slow = |ms: i64| {
        let mut s = one("_test_build_sleep_ms", int(ms));
        s.insert("num_envs".into(), int(3));
        encode(Req::CreateWorld(CreateWorldRequest { settings: s }))
    };
    let (mut a, mut b, mut q, mut c) = (
        Client::connect(addr).await,
        Client::connect(addr).await,
        Client::connect(addr).await,
        Client::connect(addr).await,
    );
    a.send_raw(slow(400)).await; // building
    tokio::time::sleep(Duration::from_millis(50)).await;
    b.send_raw(slow(0)).await; // next in line
    tokio::time::sleep(Duration::from_millis(50)).await;
    q.send_raw(slow(0)).await; // queued
    tokio::time::sleep(Duration::from_millis(50)).await;
    let t0 = Instant::now();
    let r = c.raw(slow(0)).await;
    assert!(t0.elapsed() < Duration::from_millis(100));
    let (code, msg) = refusal(&r).expect("refused");
    assert_eq!(code, Code::ResourceExhausted as i32);
    assert!(msg.contains("--max-queued-builds = 1"), "{msg}");
    // Meanwhile a 1-env step is served at once.
    for _ in 0..20 {
        let t0 = Instant::now();
        let Resp::Step(_) = stepper
            .call(Req::Step(StepRequest {
                actions: HashMap::new(),
                requested_observations: vec![obs],
            }))
            .await
        else {
            panic!("step")
        };
        assert!(t0.elapsed() < Duration::from_millis(100));
    }
    for x in [&mut a, &mut b, &mut q] {
        let r = x.answer().await.unwrap().unwrap().payload.unwrap();
        assert!(matches!(r, Resp::CreateWorld(_)), "{r:?}");
    }
    // A build that outlasts --build-timeout-s.
    let t0 = Instant::now();
    let r = c.raw(slow(1500)).await;
    let waited = t0.elapsed();
    let (code, msg) = refusal(&r).expect("refused");
    assert_eq!(code, Code::DeadlineExceeded as i32, "{msg}");
    assert!(msg.contains("--build-timeout-s = 0.6 s"), "{msg}");
    assert!(waited < Duration::from_millis(1000), "{waited:?}");
    assert_eq!(
        server.stats().envs,
        1 + 3 * 3 + 3,
        "the late build still holds its envs"
    );
    wait_for("the late build to give its envs back", || {
        server.stats().envs == 10
    })
    .await;
    assert_eq!(server.stats().worlds, 4);
    server.shutdown().unwrap();
}

/// A client that sends Steps but reads no answer loses its world after the idle timeout,
/// as an idle client does (idle = no progress in reading).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_reads_nothing_loses_its_world_after_the_idle_timeout() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig {
        idle_timeout_s: 1.0,
        ..ServerConfig::default()
    });
    let mut c = Client::connect(server.local_addr).await;
    let (_, specs) = c.create_join(one("num_envs", int(4096))).await;
    let all: Vec<u64> = specs.observations.keys().copied().collect();
    let step = encode(Req::Step(StepRequest {
        actions: HashMap::new(),
        requested_observations: all,
    }));
    let t0 = Instant::now();
    // Pipelined steps whose answers (megabytes each) nobody reads.
    for _ in 0..64 {
        if c.tx.try_send(step.clone()).is_err() {
            break;
        }
    }
    wait_for("the unread stream's world to be freed", || {
        server.stats().worlds == 0
    })
    .await;
    let took = t0.elapsed();
    assert!(took > Duration::from_millis(900), "{took:?}");
    assert!(took < Duration::from_secs(5), "{took:?}");
    assert_eq!(server.stats().envs, 0);
    server.shutdown().unwrap();
}

/// Shutdown ends every stream at once with UNAVAILABLE ("the server is shutting down"),
/// whatever it was waiting for, and returns within SHUTDOWN_GRACE_S.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_ends_every_stream_at_once_saying_so() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig::default());
    let mut idle = Client::connect(server.local_addr).await;
    idle.create_join(HashMap::new()).await;
    let mut building = Client::connect(server.local_addr).await;
    building
        .send_raw(encode(Req::CreateWorld(CreateWorldRequest {
            settings: one("_test_build_sleep_ms", int(5000)),
        })))
        .await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let t0 = Instant::now();
    let stop = tokio::task::spawn_blocking(move || server.shutdown());
    for c in [&mut idle, &mut building] {
        let e = c.answer().await.expect_err("the stream ends with a status");
        assert_eq!(e.code(), tonic::Code::Unavailable, "{e}");
        assert!(e.message().contains("the server is shutting down"), "{e}");
    }
    stop.await.unwrap().unwrap();
    let took = t0.elapsed().as_secs_f64();
    assert!(
        took < finstab_server::serve::SHUTDOWN_GRACE_S + 0.2,
        "{took} s"
    );
}

/// TLS files are checked at start: a file without a certificate, a key that is not the
/// certificate's, a file that is no key; each refusal names the flag and the file.
#[test]
fn tls_files_are_checked_at_start_by_name() {
    let _machine = crate::common::shared_blocking();
    let dir = std::env::temp_dir().join(format!("finstab-tls-check-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mine = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let other = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let file = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let cert = file("cert.pem", &mine.cert.pem());
    let key = file("key.pem", &mine.signing_key.serialize_pem());
    let wrong = file("other.pem", &other.signing_key.serialize_pem());
    let junk = file("junk.pem", "not a certificate\n");
    let start = |c: &std::path::Path, k: &std::path::Path| {
        finstab_server::start(ServerConfig {
            address: "127.0.0.1:0".into(),
            tls_cert: Some(c.to_path_buf()),
            tls_key: Some(k.to_path_buf()),
            ..ServerConfig::default()
        })
        .map(|_| ())
        .map_err(|e| e.to_string())
    };
    let e = start(&junk, &key).unwrap_err();
    assert!(
        e.starts_with("--tls-cert: ") && e.contains("junk.pem: no certificate in it"),
        "{e}"
    );
    let e = start(&cert, &wrong).unwrap_err();
    assert!(
        e.starts_with("--tls-key: ")
            && e.contains("other.pem: does not belong to the first certificate"),
        "{e}"
    );
    let e = start(&cert, &cert).unwrap_err();
    assert!(
        e.starts_with("--tls-key: ") && e.contains("cert.pem: no PEM private key"),
        "{e}"
    );
    start(&cert, &key).expect("a matching pair serves");
    let _ = std::fs::remove_dir_all(dir);
}

/// Streams beyond --max-streams are refused naming it, and counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_beyond_the_limit_are_refused_by_name() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig {
        max_streams: 3,
        ..ServerConfig::default()
    });
    let ch = channel(server.local_addr).await;
    let mut open = Vec::new();
    for _ in 0..3 {
        let mut c = Client::open(ch.clone()).await.expect("a stream");
        c.create_join(HashMap::new()).await;
        open.push(c);
    }
    let refused = match Client::open(ch.clone()).await {
        Err(s) => s,
        Ok(mut c) => {
            c.send_raw(encode(Req::LeaveWorld(LeaveWorldRequest {})))
                .await;
            c.answer().await.expect_err("refused")
        }
    };
    assert_eq!(refused.code(), tonic::Code::ResourceExhausted);
    assert!(refused.message().contains("--max-streams = 3"), "{refused}");
    assert_eq!(server.stats().streams_refused, 1);
    open.pop();
    wait_for("the closed stream to be counted out", || {
        server.stats().connections == 2
    })
    .await;
    let mut c = Client::open(ch).await.expect("a stream again");
    c.create_join(HashMap::new()).await;
    server.shutdown().unwrap();
}

/// A client that half-closes its stream with answers queued and reads none of them (its
/// stream's task ends, its answers would stay in the transport) has its connection cut after
/// the idle timeout: its place among --max-streams comes back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_ended_with_unread_answers_is_cut_after_the_idle_timeout() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig {
        idle_timeout_s: 1.0,
        max_streams: 1,
        ..ServerConfig::default()
    });
    let addr = server.local_addr;
    let mut c = Client::connect(addr).await;
    let (_, specs) = c.create_join(one("num_envs", int(4096))).await;
    let all: Vec<u64> = specs.observations.keys().copied().collect();
    let step = encode(Req::Step(StepRequest {
        actions: HashMap::new(),
        requested_observations: all,
    }));
    for _ in 0..8 {
        let _ = c.tx.try_send(step.clone());
    }
    let Client { tx, rx } = c;
    drop(tx); // half-close; the answers are never read
    let t0 = Instant::now();
    let mut again = None;
    while again.is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(8),
            "the stream's place never came back"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
        if let Ok(mut n) = Client::open(channel(addr).await).await {
            let r = n
                .try_raw(encode(Req::CreateWorld(CreateWorldRequest::default())))
                .await;
            if matches!(r, Ok(Resp::CreateWorld(_))) {
                again = Some(n);
            }
        }
    }
    assert!(
        t0.elapsed() > Duration::from_millis(800),
        "{:?}",
        t0.elapsed()
    );
    drop(rx);
    server.shutdown().unwrap();
}

/// A world of few envs whose configuration makes a step expensive (many substeps and wave
/// components, a long wave preview) is measured when built and runs on blocking threads:
/// while two streams step such worlds without pause, a 1-env world's steps on a third
/// stream never wait for one of their steps (on the serving threads they would wait behind
/// whole steps).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn small_but_costly_worlds_run_off_the_serving_threads() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig::default());
    let addr = server.local_addr;
    let heavy = r#"{"sim": {"substeps": 100}, "waves": {"components": 1024}}"#;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut slowest_heavy = Duration::ZERO;
    let mut stepping = Vec::new();
    for _ in 0..2 {
        let mut settings = one("config", string(heavy));
        settings.insert("num_envs".into(), int(64));
        let mut h = Client::connect(addr).await;
        let (_, hspecs) = h.create_join(settings).await;
        let hstep = encode(Req::Step(StepRequest {
            actions: HashMap::new(),
            requested_observations: vec![uid(&hspecs, "observation")],
        }));
        for _ in 0..3 {
            let t0 = Instant::now();
            h.raw(hstep.clone()).await;
            slowest_heavy = slowest_heavy.max(t0.elapsed());
        }
        let stop = std::sync::Arc::clone(&stop);
        stepping.push(tokio::spawn(async move {
            let mut n = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                h.raw(hstep.clone()).await;
                n += 1;
            }
            n
        }));
    }
    let mut light = Client::connect(addr).await;
    let (_, specs) = light.create_join(HashMap::new()).await;
    let step = encode(Req::Step(StepRequest {
        actions: HashMap::new(),
        requested_observations: vec![uid(&specs, "observation")],
    }));
    let mut worst = Duration::ZERO;
    let t_end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < t_end {
        let t0 = Instant::now();
        light.raw(step.clone()).await;
        worst = worst.max(t0.elapsed());
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let mut heavy_steps = 0;
    for s in stepping {
        heavy_steps += s.await.unwrap();
    }
    eprintln!(
        "a costly 64-env step takes up to {slowest_heavy:?}; {heavy_steps} of them meanwhile; \
         a 1-env step's worst {worst:?}"
    );
    assert!(
        slowest_heavy > Duration::from_millis(8),
        "not costly: {slowest_heavy:?}"
    );
    assert!(heavy_steps > 10);
    assert!(
        worst < slowest_heavy / 2 && worst < Duration::from_millis(100),
        "{worst:?}"
    );
    server.shutdown().unwrap();
}

/// Builds whose requests time out are cancelled: a build that would take a minute stops
/// (the builders are idle again long before it would end), never more than
/// --max-concurrent-builds run at once, and the ones that start after their deadline are
/// skipped.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn timed_out_builds_never_exceed_the_concurrency_limit() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig {
        max_concurrent_builds: 1,
        build_timeout_s: 0.2,
        ..ServerConfig::default()
    });
    let addr = server.local_addr;
    let slow = encode(Req::CreateWorld(CreateWorldRequest {
        settings: one("_test_build_sleep_ms", int(60_000)),
    }));
    let mut clients = Vec::new();
    for _ in 0..4 {
        let mut c = Client::connect(addr).await;
        c.send_raw(slow.clone()).await;
        clients.push(c);
    }
    let t0 = Instant::now();
    let mut most = 0;
    while t0.elapsed() < Duration::from_millis(1500) {
        most = most.max(server.stats().builds_running);
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    for c in &mut clients {
        let r = c.answer().await.unwrap().unwrap().payload.unwrap();
        let (code, msg) = refusal(&r).expect("refused");
        assert_eq!(code, Code::DeadlineExceeded as i32, "{msg}");
    }
    assert_eq!(most, 1, "builds ran at once: {most}");
    wait_for("the builds to end", || server.stats().builds_running == 0).await;
    assert_eq!(server.stats().envs, 0);
    server.shutdown().unwrap();
}

fn sized_world(config: &str, n: i64) -> HashMap<String, Tensor> {
    [
        ("config".to_string(), string(config)),
        ("num_envs".to_string(), int(n)),
    ]
    .into_iter()
    .collect()
}

/// The bytes a world of these settings would hold (what the server budgets).
fn world_bytes(settings: &HashMap<String, Tensor>) -> u64 {
    let s = finstab_server::world::parse_create(settings, &ServerConfig::default()).unwrap();
    finstab_server::world::footprint(&s).total_bytes()
}

/// A world's memory is computed from its settings before anything is built: one larger
/// than --max-world-bytes is refused at once (the issue's memory bomb: every setting
/// within its range, ~60 MB per env), naming the limit and the setting that makes it large;
/// worlds beyond --max-memory-bytes together are refused naming that limit; the budget is
/// given back when a world goes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn worlds_beyond_the_memory_budgets_are_refused_before_they_are_built() {
    let _machine = crate::common::shared().await;
    const BOMB: &str = r#"{"sim": {"dt_s": 0.0001}, "observation": {"wave_preview_s": 60,
        "wave_preview_spacing_s": 0.0001, "history_steps": 64, "uncertainty_preview": true}}"#;
    let plain = sized_world("{}", 1000);
    let one_world = world_bytes(&plain);
    let mut server = server(ServerConfig {
        max_memory_bytes: one_world * 5 / 2,
        max_world_bytes: one_world * 2,
        ..ServerConfig::default()
    });
    let mut c = Client::connect(server.local_addr).await;
    // The bomb: refused by the world's budget, with nothing built (a build of 256 such
    // envs takes minutes and 16 GB).
    let t0 = Instant::now();
    let r = c
        .call(Req::CreateWorld(CreateWorldRequest {
            settings: sized_world(BOMB, 256),
        }))
        .await;
    let (code, msg) = refusal(&r).expect("refused");
    assert_eq!(code, Code::ResourceExhausted as i32, "{msg}");
    for part in [
        "--max-world-bytes",
        "256 envs",
        "observation.wave_preview_s / observation.wave_preview_spacing_s",
    ] {
        assert!(msg.contains(part), "{part:?} not in {msg}");
    }
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
    assert_eq!((server.stats().envs, server.stats().memory_bytes), (0, 0));
    // Two plain worlds fit, a third does not, by the server's budget.
    let mut names = Vec::new();
    for _ in 0..2 {
        let Resp::CreateWorld(w) = c
            .call(Req::CreateWorld(CreateWorldRequest {
                settings: plain.clone(),
            }))
            .await
        else {
            panic!("create")
        };
        names.push(w.world_name);
    }
    assert_eq!(server.stats().memory_bytes, 2 * one_world);
    assert_eq!(server.stats().memory_budget_bytes, one_world * 5 / 2);
    let r = c
        .call(Req::CreateWorld(CreateWorldRequest {
            settings: plain.clone(),
        }))
        .await;
    let (code, msg) = refusal(&r).expect("refused");
    assert_eq!(code, Code::ResourceExhausted as i32, "{msg}");
    assert!(
        msg.contains("--max-memory-bytes") && msg.contains("beside the"),
        "{msg}"
    );
    assert_eq!(server.stats().memory_bytes, 2 * one_world);
    // A world destroyed gives its bytes back.
    let r = c
        .call(Req::DestroyWorld(DestroyWorldRequest {
            world_name: names.pop().unwrap(),
        }))
        .await;
    assert!(matches!(r, Resp::DestroyWorld(_)), "{r:?}");
    assert_eq!(server.stats().memory_bytes, one_world);
    let r = c
        .call(Req::CreateWorld(CreateWorldRequest { settings: plain }))
        .await;
    assert!(matches!(r, Resp::CreateWorld(_)), "{r:?}");
    drop(c);
    wait_for("the stream's worlds to go", || {
        server.stats().memory_bytes == 0
    })
    .await;
    server.shutdown().unwrap();
}

/// A costly build never makes a cheap one wait: every CreateWorld's settings are read by
/// the quick builder, which builds the cheap worlds itself and hands the costly ones to the
/// builders. With the only builder busy with a world that takes a minute, another client's
/// 1-env world is built (while that build still runs); when the costly build's stream ends,
/// its build is cancelled.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_costly_build_never_makes_a_cheap_one_wait() {
    let _machine = crate::common::shared().await;
    let mut server = server(ServerConfig {
        max_concurrent_builds: 1,
        ..ServerConfig::default()
    });
    let addr = server.local_addr;
    let mut costly = Client::connect(addr).await;
    costly
        .send_raw(encode(Req::CreateWorld(CreateWorldRequest {
            settings: one("_test_build_sleep_ms", int(60_000)),
        })))
        .await;
    wait_for("the costly build to start", || {
        server.stats().builds_running == 1
    })
    .await;
    let mut cheap = Client::connect(addr).await;
    for _ in 0..3 {
        let r = cheap
            .call(Req::CreateWorld(CreateWorldRequest {
                settings: sized_world("{}", 4),
            }))
            .await;
        assert!(matches!(r, Resp::CreateWorld(_)), "{r:?}");
    }
    assert_eq!(
        server.stats().builds_running,
        1,
        "the costly build ended early"
    );
    assert_eq!(server.stats().worlds, 3);
    drop(costly);
    wait_for("the costly build to be cancelled", || {
        server.stats().builds_running == 0
    })
    .await;
    server.shutdown().unwrap();
}
