//! A protocol fuzzer of the server, on loopback: random well-formed and malformed requests
//! of every kind (every request type, every dtype, broadcast and huge and negative shapes,
//! wrong types, invalid UTF-8, byte-level mutations of valid requests), interleaved with
//! good requests on one stream whose world has a twin on another stream that sees only what
//! the first stream's world accepted (its world name swapped for the twin's); chaos streams
//! (garbage, oversize messages, abrupt disconnects, raw TCP junk) and chaos connections
//! (half-open, slow, abandoned and reset handshakes, up to 256 held open) beside them. After each
//! batch it checks that the server lives, answers a fresh client, and that the world and its
//! twin are bit-identical.
//!
//! The smoke in the test suite is `tests/suite/fuzz.rs`; the long run, against a server process, is
//! `cargo run --release -p finstab-server --example fuzz -- SECONDS` (docs/serving.md).
#![allow(dead_code)]

use std::collections::HashMap;
use std::io::Write;
use std::time::{Duration, Instant};

use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::tensor as pt;
use finstab_server::proto::dm_env_rpc::v1::tensor::Payload;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::tensor;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{encode, uid, Client};

/// What a run did.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// Requests sent (all streams).
    pub requests: u64,
    /// Fuzzed requests the server refused with an error answer.
    pub refused: u64,
    /// Fuzzed requests it accepted (mirrored to the twin).
    pub accepted: u64,
    /// Chaos streams and connections opened (dropped, broken, fed garbage, half-open,
    /// stalled or reset).
    pub chaos: u64,
    /// Batches checked (server alive, a fresh client served, world ≡ twin).
    pub batches: u64,
}

/// Replaced in encoded requests by bytes that are not UTF-8 (4 bytes, as `§§` is).
const MARK: &str = "§§";
const NOT_UTF8: [u8; 4] = [0xff, 0xfe, 0xc3, 0x28];

const NAMES: [&str; 15] = [
    "config",
    "config_index",
    "num_envs",
    "seed",
    "seeds",
    "seeds_present",
    "reset_mask",
    "autoreset_mode",
    "shared",
    "float64_actions",
    "bogus",
    "",
    MARK,
    "_test_panic_at_step",
    "_test_build_sleep_ms",
];

fn dims(r: &mut ChaCha8Rng) -> Vec<i32> {
    const D: [i32; 12] = [
        -2,
        -1,
        0,
        1,
        2,
        3,
        4,
        5,
        1 << 20,
        i32::MAX,
        i32::MIN,
        1 << 30,
    ];
    let n = r.random_range(0..5);
    (0..n).map(|_| D[r.random_range(0..D.len())]).collect()
}

fn floats(r: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n)
        .map(|_| match r.random_range(0..8) {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => -1e300,
            3 => 1.5,
            _ => r.random_range(-1.0..1.0),
        })
        .collect()
}

/// A random tensor of any dtype and shape.
fn any_tensor(r: &mut ChaCha8Rng) -> Tensor {
    let n = match r.random_range(0..20) {
        0 => r.random_range(100..3000),
        _ => r.random_range(0..9),
    };
    let mut t = match r.random_range(0..11) {
        0 => tensor::floats(floats(r, n).iter().map(|&x| x as f32).collect(), &[]),
        1 => tensor::doubles(floats(r, n), &[]),
        2 => tensor::int64s((0..n).map(|_| r.random_range(-5..70_000)).collect(), &[]),
        3 => tensor::uint64s((0..n).map(|_| r.random()).collect(), &[]),
        4 => tensor::bools((0..n).map(|_| r.random()).collect(), &[]),
        5 => tensor::strings(
            (0..n)
                .map(|_| {
                    [
                        "realistic",
                        "train",
                        "next_step",
                        "same_step",
                        "{",
                        MARK,
                        "[sim]\ndt_s = 0",
                    ][r.random_range(0..7)]
                    .to_string()
                })
                .collect(),
            &[],
        ),
        6 => Tensor {
            payload: Some(Payload::Int8s(pt::Int8Array {
                array: random_bytes(r, n),
            })),
            shape: vec![],
        },
        7 => Tensor {
            payload: Some(Payload::Uint8s(pt::Uint8Array {
                array: random_bytes(r, n),
            })),
            shape: vec![],
        },
        8 => Tensor {
            payload: Some(Payload::Int32s(pt::Int32Array {
                array: (0..n).map(|_| r.random()).collect(),
            })),
            shape: vec![],
        },
        9 => Tensor {
            payload: Some(Payload::Protos(pt::ProtoArray {
                array: (0..n.min(3))
                    .map(|_| prost_types::Any {
                        type_url: MARK.into(),
                        value: vec![1, 2, 3],
                    })
                    .collect(),
            })),
            shape: vec![],
        },
        _ => Tensor {
            payload: None,
            shape: vec![],
        },
    };
    t.shape = if r.random_bool(0.5) {
        vec![n as i32]
    } else {
        dims(r)
    };
    t
}

fn random_bytes(r: &mut ChaCha8Rng, n: usize) -> Vec<u8> {
    let mut v = vec![0u8; n];
    r.fill_bytes(&mut v);
    v
}

fn settings(r: &mut ChaCha8Rng) -> HashMap<String, Tensor> {
    let n = r.random_range(0..5);
    (0..n)
        .map(|_| {
            (
                NAMES[r.random_range(0..NAMES.len())].to_string(),
                any_tensor(r),
            )
        })
        .collect()
}

/// A random request (before byte-level mutation); `world` is the fuzzed stream's world.
fn any_request(r: &mut ChaCha8Rng, world: &str) -> Option<Req> {
    let name = |r: &mut ChaCha8Rng| match r.random_range(0..4) {
        0 => world.to_string(),
        1 => format!("world-{MARK}"),
        2 => String::new(),
        _ => "world-0000000000000000ffffffffffffffff".into(),
    };
    Some(match r.random_range(0..10) {
        0 => Req::CreateWorld(CreateWorldRequest {
            settings: settings(r),
        }),
        1 => Req::JoinWorld(JoinWorldRequest {
            world_name: name(r),
            settings: settings(r),
        }),
        2..=4 => Req::Step(StepRequest {
            actions: (0..r.random_range(0..3))
                .map(|_| (r.random_range(0..4), any_tensor(r)))
                .collect(),
            requested_observations: (0..r.random_range(0..6))
                .map(|_| r.random_range(0..200))
                .collect(),
        }),
        5 => Req::Reset(ResetRequest {
            settings: settings(r),
        }),
        6 => Req::ResetWorld(ResetWorldRequest {
            world_name: name(r),
            settings: settings(r),
        }),
        7 => Req::DestroyWorld(DestroyWorldRequest {
            world_name: name(r),
        }),
        8 => Req::Extension(prost_types::Any {
            type_url: MARK.into(),
            value: vec![0; 3],
        }),
        _ => return None,
    })
}

/// The bytes of a fuzzed request: encoded, the marks made invalid UTF-8, and sometimes
/// mutated (bit flips, cut, spliced, bytes inserted or removed).
fn fuzzed(r: &mut ChaCha8Rng, world: &str) -> Vec<u8> {
    let mut b = match any_request(r, world) {
        Some(p) => encode(p).to_vec(),
        None => prost::Message::encode_to_vec(&EnvironmentRequest { payload: None }),
    };
    let mark = MARK.as_bytes();
    let mut k = 0;
    while k + mark.len() <= b.len() {
        if &b[k..k + mark.len()] == mark {
            b[k..k + mark.len()].copy_from_slice(&NOT_UTF8);
            k += mark.len();
        } else {
            k += 1;
        }
    }
    if r.random_bool(0.4) && !b.is_empty() {
        for _ in 0..r.random_range(1..4) {
            let at = r.random_range(0..b.len().max(1));
            match r.random_range(0..5) {
                0 if at < b.len() => b[at] ^= 1 << r.random_range(0..8),
                1 => b.truncate(at),
                2 => b.insert(at.min(b.len()), r.random()),
                3 if at < b.len() => {
                    b.remove(at);
                }
                _ => {
                    let other = encode(Req::LeaveWorld(LeaveWorldRequest {}));
                    b.splice(at.min(b.len())..at.min(b.len()), other.iter().copied());
                }
            }
        }
    }
    b
}

fn swap_name(b: &[u8], from: &str, to: &str) -> Vec<u8> {
    let (f, t) = (from.as_bytes(), to.as_bytes());
    let mut out = b.to_vec();
    if f.len() == t.len() {
        let mut k = 0;
        while k + f.len() <= out.len() {
            if &out[k..k + f.len()] == f {
                out[k..k + f.len()].copy_from_slice(t);
                k += f.len();
            } else {
                k += 1;
            }
        }
    }
    out
}

/// The comparable part of an answer: its kind, the error code, and a Step's tensors.
fn comparable(r: &Resp) -> String {
    match r {
        Resp::Error(s) => format!("error {}", s.code),
        Resp::Step(s) => {
            let mut keys: Vec<_> = s.observations.keys().collect();
            keys.sort();
            let tensors: Vec<String> = keys
                .iter()
                .map(|k| format!("{k}:{:?}", s.observations[k]))
                .collect();
            format!("step {} {}", s.state, tensors.join(";"))
        }
        Resp::CreateWorld(_) => "create".into(),
        // Specs are maps (no order): the kind is enough, both worlds have the same shape.
        Resp::JoinWorld(_) => "join".into(),
        Resp::Reset(_) => "reset".into(),
        other => format!("{other:?}"),
    }
}

/// The fuzzed stream and its twin.
struct Pair {
    f: Client,
    g: Client,
    w: String,
    t: String,
    obs: u64,
}

async fn pair(addr: std::net::SocketAddr, seed: i64) -> Pair {
    let s = || -> HashMap<String, Tensor> {
        [
            ("num_envs".to_string(), tensor::int64s(vec![4], &[])),
            ("seed".to_string(), tensor::int64s(vec![seed], &[])),
        ]
        .into_iter()
        .collect()
    };
    let mut f = Client::connect(addr).await;
    let mut g = Client::connect(addr).await;
    // float64 actions: the good steps send action_f64 (UID 2), out of range too.
    let (w, specs) = f.create_join_with(s(), super::float64_actions()).await;
    let (t, _) = g.create_join_with(s(), super::float64_actions()).await;
    Pair {
        f,
        g,
        w,
        t,
        obs: uid(&specs, "observation"),
    }
}

/// Sends `b` on both streams of `p` (the twin's with its own world's name); their answers
/// must agree.
async fn both(p: &mut Pair, b: &[u8], report: &mut Report) -> Result<Resp, String> {
    let on_g = swap_name(b, &p.w, &p.t);
    report.requests += 2;
    let x = p.f.try_raw(b.to_vec()).await?;
    let y = p.g.try_raw(on_g).await?;
    let (cx, cy) = (comparable(&x), comparable(&y));
    if cx != cy {
        return Err(format!(
            "the world and its twin differ:\n{cx:.300}\n{cy:.300}"
        ));
    }
    Ok(x)
}

fn good_step(r: &mut ChaCha8Rng, obs: u64) -> Vec<u8> {
    let a: Vec<f64> = (0..8).map(|_| r.random_range(-1.2..1.2)).collect();
    encode(Req::Step(StepRequest {
        actions: [(2, tensor::doubles(a, &[4, 2]))].into_iter().collect(),
        requested_observations: vec![obs, 2, 4, 5],
    }))
    .to_vec()
}

/// Raw connections the chaos keeps open a while (half-open, stalled in their handshake),
/// at most this many: the oldest is dropped when a new one comes.
const HELD: usize = 256;

/// The HTTP/2 client preface.
const PREFACE: &[u8] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";

/// An empty HTTP/2 SETTINGS frame (what a client sends after its preface).
const SETTINGS: [u8; 9] = [0, 0, 0, 4, 0, 0, 0, 0, 0];

/// A raw TCP connection to `addr` from one of 50 loopback addresses (127.0.3.1 – 50, in
/// turn): chaos from other machines than the fuzzer's own streams (127.0.0.1), so that the
/// connections it holds never take the per-peer budget those need.
fn raw(addr: std::net::SocketAddr) -> std::io::Result<std::net::TcpStream> {
    static NEXT: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);
    let k = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed) % 50;
    let s = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None)?;
    s.bind(&std::net::SocketAddr::from(([127, 0, 3, 1 + k], 0)).into())?;
    s.connect(&addr.into())?;
    Ok(s.into())
}

/// Keeps `s` open among the `held` connections (dropping the oldest beyond [`HELD`]).
fn hold(held: &mut std::collections::VecDeque<std::net::TcpStream>, s: std::net::TcpStream) {
    if held.len() >= HELD {
        held.pop_front();
    }
    held.push_back(s);
}

/// A stream or a connection that misbehaves at the transport: garbage, an oversize
/// message, a stream dropped mid-request or mid-answer, raw TCP junk; and at the
/// connection's level: a connection half-closed after its preface (kept open), a preface
/// sent a byte at a time then abandoned, a handshake cut short and kept open, a connection
/// reset (RST) at once or after its preface.
async fn chaos(
    addr: std::net::SocketAddr,
    r: &mut ChaCha8Rng,
    limit: usize,
    report: &mut Report,
    held: &mut std::collections::VecDeque<std::net::TcpStream>,
) {
    report.chaos += 1;
    match r.random_range(0..9) {
        5 => {
            // Half-open: the preface and settings, then the client's side shut for writing.
            if let Ok(mut s) = raw(addr) {
                let _ = s.write_all(PREFACE);
                let _ = s.write_all(&SETTINGS);
                let _ = s.shutdown(std::net::Shutdown::Write);
                hold(held, s);
            }
        }
        6 => {
            // Slow: the preface a byte at a time, then abandoned (dropped or kept).
            if let Ok(mut s) = raw(addr) {
                let upto = r.random_range(1..=PREFACE.len());
                for b in &PREFACE[..upto] {
                    if s.write_all(std::slice::from_ref(b)).is_err() {
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(r.random_range(0..3))).await;
                }
                if r.random_bool(0.5) {
                    hold(held, s);
                }
            }
        }
        7 => {
            // A handshake cut short (part of the preface, or the preface and part of a
            // frame header) and kept open.
            if let Ok(mut s) = raw(addr) {
                let mut bytes = PREFACE.to_vec();
                bytes.extend_from_slice(&SETTINGS);
                let upto = r.random_range(0..bytes.len());
                let _ = s.write_all(&bytes[..upto]);
                hold(held, s);
            }
        }
        8 => {
            // Reset: SO_LINGER 0, so that closing sends RST, at once or after the preface.
            if let Ok(mut s) = raw(addr) {
                if r.random_bool(0.5) {
                    let _ = s.write_all(PREFACE);
                    let _ = s.write_all(&SETTINGS);
                }
                let _ = socket2::SockRef::from(&s).set_linger(Some(Duration::ZERO));
                drop(s);
            }
        }
        0 => {
            let c = Client::connect(addr).await;
            for _ in 0..r.random_range(1..5) {
                let mut junk = vec![0u8; r.random_range(0..300)];
                r.fill_bytes(&mut junk);
                report.requests += 1;
                let _ = c.tx.send(junk.into()).await;
            }
            // dropped without reading its answers
        }
        1 => {
            let mut c = Client::connect(addr).await;
            report.requests += 1;
            let _ = c.tx.send(vec![0u8; limit + 1].into()).await;
            let _ = tokio::time::timeout(Duration::from_secs(5), c.answer()).await;
        }
        2 => {
            let mut c = Client::connect(addr).await;
            let mut s = HashMap::new();
            s.insert("num_envs".to_string(), tensor::int64s(vec![600], &[]));
            c.create_join(s).await;
            report.requests += 3;
            let step = encode(Req::Step(StepRequest {
                actions: HashMap::new(),
                requested_observations: (1..60).collect(),
            }));
            for _ in 0..r.random_range(1..8) {
                let _ = c.tx.try_send(step.clone());
            }
            // gone mid-answer
        }
        3 => {
            if let Ok(mut s) = std::net::TcpStream::connect(addr) {
                let mut junk = vec![0u8; r.random_range(1..2000)];
                r.fill_bytes(&mut junk);
                if r.random_bool(0.5) {
                    junk.splice(0..0, b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n".iter().copied());
                }
                let _ = s.write_all(&junk);
            }
        }
        _ => {
            // A stream opened and dropped before any request.
            drop(Client::connect(addr).await);
        }
    }
}

/// A fresh client is served: create, join, step, destroy.
async fn fresh(addr: std::net::SocketAddr) -> Result<(), String> {
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .map_err(|e| e.to_string())?
        .connect()
        .await
        .map_err(|e| format!("a fresh client cannot connect: {e}"))?;
    let mut c = Client::open(ch)
        .await
        .map_err(|e| format!("a fresh client's stream is refused: {e}"))?;
    let bad = |what: &str, r: Resp| format!("a fresh client's {what}: {r:?}");
    let w = match c
        .try_raw(encode(Req::CreateWorld(CreateWorldRequest {
            settings: HashMap::new(),
        })))
        .await?
    {
        Resp::CreateWorld(w) => w.world_name,
        r => return Err(bad("CreateWorld", r)),
    };
    let specs = match c
        .try_raw(encode(Req::JoinWorld(JoinWorldRequest {
            world_name: w.clone(),
            settings: HashMap::new(),
        })))
        .await?
    {
        Resp::JoinWorld(j) => j.specs.unwrap_or_default(),
        r => return Err(bad("JoinWorld", r)),
    };
    let obs = uid(&specs, "observation");
    let step = encode(Req::Step(StepRequest {
        actions: HashMap::new(),
        requested_observations: vec![obs],
    }));
    match c.try_raw(step).await? {
        Resp::Step(_) => {}
        r => return Err(bad("Step", r)),
    }
    match c
        .try_raw(encode(Req::DestroyWorld(DestroyWorldRequest {
            world_name: w,
        })))
        .await?
    {
        Resp::DestroyWorld(_) => Ok(()),
        r => Err(bad("DestroyWorld", r)),
    }
}

/// Runs batches of `per_batch` requests on the server at `addr` until `budget` has passed
/// (at least one batch); `alive` says whether the server still runs (its process, for a
/// run against a process). Fails with a description of the first divergence.
pub async fn run(
    addr: std::net::SocketAddr,
    seed: u64,
    budget: Duration,
    per_batch: usize,
    transport_limit: usize,
    alive: impl Fn() -> bool,
) -> Result<Report, String> {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let mut report = Report::default();
    let t0 = Instant::now();
    let mut p = pair(addr, 1).await;
    let mut held = std::collections::VecDeque::new();
    while report.batches == 0 || t0.elapsed() < budget {
        for _ in 0..per_batch {
            match r.random_range(0..10) {
                0..=2 => {
                    let b = good_step(&mut r, p.obs);
                    both(&mut p, &b, &mut report).await?;
                }
                3 => {
                    let s = encode(Req::Reset(ResetRequest {
                        settings: [(
                            "seed".to_string(),
                            tensor::int64s(vec![r.random_range(0..100)], &[]),
                        )]
                        .into_iter()
                        .collect(),
                    }))
                    .to_vec();
                    both(&mut p, &s, &mut report).await?;
                }
                4 => chaos(addr, &mut r, transport_limit, &mut report, &mut held).await,
                _ => {
                    let b = fuzzed(&mut r, &p.w);
                    report.requests += 1;
                    let x = p.f.try_raw(b.clone()).await.map_err(|e| {
                        format!("a fuzzed request broke its stream ({e}): {b:02x?}")
                    })?;
                    if matches!(x, Resp::Error(_)) {
                        report.refused += 1;
                    } else {
                        // Accepted: the twin gets the same request.
                        report.accepted += 1;
                        report.requests += 1;
                        let y = p.g.try_raw(swap_name(&b, &p.w, &p.t)).await?;
                        if comparable(&x) != comparable(&y) {
                            return Err(format!(
                                "an accepted request answered differently on the twin:\n{:.300}\n{:.300}",
                                comparable(&x),
                                comparable(&y)
                            ));
                        }
                        if matches!(x, Resp::DestroyWorld(_) | Resp::LeaveWorld(_)) {
                            // The pair's worlds are gone or left: a new pair.
                            p = pair(addr, r.random_range(0..1000)).await;
                        }
                    }
                }
            }
        }
        if !alive() {
            return Err("the server process died".into());
        }
        fresh(addr).await?;
        // The world and its twin agree after a good step.
        let b = good_step(&mut r, p.obs);
        match both(&mut p, &b, &mut report).await? {
            Resp::Step(_) => {}
            other => {
                // Not joined any more (an accepted JoinWorld/LeaveWorld sequence): a new pair.
                let _ = other;
                p = pair(addr, r.random_range(0..1000)).await;
            }
        }
        report.batches += 1;
    }
    Ok(report)
}
