//! The `dm_env_rpc.v1.Environment` service: one task per stream, requests answered in
//! order, worlds in a registry shared by every stream, each stream's worlds freed when it
//! ends.
//!
//! What a stream may cost the others is bounded:
//! - streams: at most `--max-streams` open at once (a semaphore's permits; tower's
//!   concurrency limit counts request futures, which for a stream end when its answers
//!   start, not when it closes);
//! - the serving threads: a request's own work runs there only when it is small (a world of
//!   at most [`crate::world::INLINE_ENVS`] envs); larger worlds step, reset and answer on blocking
//!   threads, and every CreateWorld (its configurations parsed, its batch built) goes through
//!   the builders: tower's load-shed, timeout, buffer and concurrency-limit layers in front of
//!   blocking threads (`--max-concurrent-builds`, `--max-queued-builds`, `--build-timeout-s`),
//!   first the quick builder (one thread: the settings read, the memory budgets checked, a
//!   cheap world built, see [`QUICK_BUILD_WORK`]), then for a costly world the builders; a
//!   build nobody waits for any more is cancelled;
//! - memory: a world's bytes are computed from its settings before it is built
//!   ([`crate::world::footprint`]) and budgeted (`--max-world-bytes`, `--max-memory-bytes`);
//! - memory: requests are checked before decoding ([`crate::inbound`]); answers queued for a
//!   client that does not read them are bounded in number and bytes (`--max-in-flight`,
//!   `--max-queued-answer-bytes`);
//! - time: a stream that makes no progress — no request comes, or no answer is read — for
//!   `--idle-timeout-s` is ended and its worlds freed;
//! - shutdown: every stream is ended at once with `UNAVAILABLE` ("the server is shutting
//!   down"), whatever it was waiting for.

use std::collections::HashMap;
use std::convert::Infallible;
use std::net::IpAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use prost::Message;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use tokio::sync::{mpsc, watch, OwnedSemaphorePermit, Semaphore};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};
use tower::util::{BoxCloneSyncService, ServiceExt};
use tower::BoxError;

use crate::config::ServerConfig;
use crate::error::{Code, RequestError};
use crate::inbound::{Inbound, Limits};
use crate::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use crate::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use crate::proto::dm_env_rpc::v1::*;
use crate::proto::google::rpc::Status as RpcStatus;
use crate::world::{parse_create, parse_join, JoinSettings, Sequence, World, WorldHandle};

/// Counts the server keeps (for tests and monitoring; Python's `Server.stats()` has every
/// field, by name).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Stats {
    /// Worlds alive.
    pub worlds: usize,
    /// Envs over all worlds (and those being built).
    pub envs: usize,
    /// Bytes the worlds alive and being built hold, as computed from their settings
    /// ([`crate::world::footprint`]).
    pub memory_bytes: u64,
    /// The most they may hold together (`--max-memory-bytes`, resolved), bytes.
    pub memory_budget_bytes: u64,
    /// Clients (peer addresses) holding a stream or a world.
    pub clients: usize,
    /// Streams open.
    pub connections: usize,
    /// Streams refused for a missing or wrong token.
    pub unauthenticated: u64,
    /// Streams refused at `--max-streams` or `--max-streams-per-client`.
    pub streams_refused: u64,
    /// Worlds being built now (at most `--max-concurrent-builds`, also while a build whose
    /// request timed out finishes).
    pub builds_running: usize,
    /// TCP connections open (admitted by the connections' budget).
    pub sockets: usize,
    /// The most connections admitted at a time: `--max-connections`, capped by the
    /// descriptor limit ([`crate::serve::connection_cap`]).
    pub sockets_cap: usize,
    /// Connections closed at accept: the server's budget (`--max-connections`) reached.
    pub sockets_refused: u64,
    /// Connections closed at accept: their peer's budget (`--max-connections-per-peer`)
    /// reached.
    pub sockets_refused_per_peer: u64,
    /// Connections closed for making no request within `--handshake-timeout-s`.
    pub handshakes_timed_out: u64,
}

struct Registry {
    worlds: HashMap<String, Arc<WorldHandle>>,
    /// Envs of the worlds alive and of those being built.
    envs: usize,
    /// Worlds alive and being built.
    count: usize,
    /// Bytes the worlds alive and being built hold ([`crate::world::footprint`]).
    bytes: u64,
    /// What each client holds (the clients holding something).
    clients: HashMap<IpAddr, Usage>,
    connections: usize,
    unauthenticated: u64,
    streams_refused: u64,
}

/// What one client (a peer address) holds: the per-client quotas count it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Usage {
    streams: usize,
    worlds: usize,
    envs: usize,
    bytes: u64,
}

impl Registry {
    /// Gives back the place of a world of `client` of `envs` envs holding `bytes` bytes.
    fn release(&mut self, client: IpAddr, envs: usize, bytes: u64) {
        self.envs -= envs;
        self.bytes -= bytes;
        self.count -= 1;
        self.client_mut(client, |u| {
            u.worlds -= 1;
            u.envs -= envs;
            u.bytes -= bytes;
        });
    }

    /// Changes what `client` holds; forgets a client that holds nothing.
    fn client_mut(&mut self, client: IpAddr, f: impl FnOnce(&mut Usage)) {
        let u = self.clients.entry(client).or_default();
        f(u);
        if *u == Usage::default() {
            self.clients.remove(&client);
        }
    }

    /// What `client` holds.
    fn usage(&self, client: IpAddr) -> Usage {
        self.clients.get(&client).copied().unwrap_or_default()
    }
}

/// Refuses when a client's `used` plus `more` passes its `quota` (0: none), naming the flag.
fn quota(
    what: &str,
    used: usize,
    more: usize,
    quota: usize,
    flag: &str,
) -> Result<(), RequestError> {
    if quota != 0 && used.saturating_add(more) > quota {
        return Err(RequestError::limit(
            &format!("{what} (this client, its peer address, holds {used})"),
            flag,
            quota,
        ));
    }
    Ok(())
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic never happens while a registry lock is held (worlds are stepped under their
    // own lock, inside catch_unwind), so a poisoned lock still holds consistent data.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A world being built: its envs and its place count in the registry until it is added
/// (`commit`) or dropped (the build failed, or nobody waits for it any more).
pub struct Reservation {
    registry: Arc<Mutex<Registry>>,
    client: IpAddr,
    envs: usize,
    bytes: u64,
    committed: bool,
}

impl Reservation {
    fn commit(mut self) {
        self.committed = true;
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        if !self.committed {
            lock(&self.registry).release(self.client, self.envs, self.bytes);
        }
    }
}

/// Bytes as a reader takes them in: `14.4 MB`, `3.72 GB` (decimal units).
pub fn bytes_text(b: u64) -> String {
    const UNITS: [&str; 5] = ["kB", "MB", "GB", "TB", "PB"];
    if b < 1000 {
        return format!("{b} B");
    }
    let mut v = b as f64 / 1000.0;
    let mut u = 0;
    while v >= 999.95 && u + 1 < UNITS.len() {
        v /= 1000.0;
        u += 1;
    }
    format!("{v:.1} {}", UNITS[u])
}

/// The refusal of a world that would hold more than `budget` bytes (`flag` the limit;
/// `held` the bytes other worlds hold already and whose they are, for a shared budget):
/// says what the world would hold, its largest part and the setting that drives it.
fn memory_refusal(
    f: &finstab_core::Footprint,
    flag: &str,
    budget: u64,
    held: Option<(u64, &str)>,
) -> RequestError {
    let total = f.total_bytes();
    let part = match f.largest() {
        Some(t) => format!(
            "; the largest part, {}, is {}, which {} drives",
            bytes_text(t.bytes),
            t.what,
            t.driver
        ),
        None => String::new(),
    };
    let beside = match held {
        Some((h, whose)) => format!(" beside the {} {whose} hold", bytes_text(h)),
        None => String::new(),
    };
    RequestError::new(
        Code::ResourceExhausted,
        format!(
            "CreateWorld: the world would hold {} ({} envs × {}{part}){beside}: the limit \
             {flag} = {} ({budget} bytes) is reached",
            bytes_text(total),
            f.num_envs,
            bytes_text(f.bytes_per_env()),
            bytes_text(budget),
        ),
    )
}

/// A world built, with its reservation.
pub struct Built {
    world: World,
    shared: bool,
    reservation: Reservation,
}

/// What a build gives back: the world, or (from the quick builder) the settings and the
/// reservation of a world too costly for it, for the builders.
pub enum Outcome {
    /// The world, built.
    Built(Box<Built>),
    /// A world whose work ([`finstab_core::Footprint::work`]) is more than
    /// [`QUICK_BUILD_WORK`]: the builders build it.
    Costly(Box<crate::world::WorldSettings>, Reservation),
}

/// Builds of at most this work ([`finstab_core::Footprint::work`], wave-component
/// evaluations: about 0.1 s) run on the quick builder as soon as their settings are read;
/// costlier ones go on to the builders (`--max-concurrent-builds`), so that they never
/// make a cheap build wait.
pub const QUICK_BUILD_WORK: u64 = 8_000_000;

/// A build's work, given the flag that cancels it.
type BuildFn = Box<dyn FnOnce(&AtomicBool) -> Result<Outcome, RequestError> + Send + 'static>;

/// A build: parse CreateWorld's settings, reserve the world's place, build it; skipped if
/// it starts after its deadline (its request was refused already).
pub struct Job {
    run: BuildFn,
    deadline: std::time::Instant,
}

/// Sets its flag when dropped: the builders' future holds it, so a build whose request
/// timed out (tower's timeout drops the future) or whose stream ended is told to stop.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// The builders (see the module docs).
type Builders = BoxCloneSyncService<Job, Result<Outcome, RequestError>, BoxError>;

/// tower's layers queue, shed and time out the requests; the builds run on a pool of
/// exactly `concurrent_builds` threads. A build whose request timed out, or whose stream
/// ended, is cancelled (its future drops a [`CancelOnDrop`]): it stops at its next check
/// ([`World::build`]), and until then it still counts among the builds running.
fn builders(
    cfg: &ServerConfig,
    threads: usize,
    name: &'static str,
    running: Arc<std::sync::atomic::AtomicUsize>,
) -> Result<Builders, crate::ServerError> {
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(move |i| format!("{name}-{i}"))
            .build()
            .map_err(|e| {
                crate::ServerError::Transport(format!("cannot start the builders: {e}"))
            })?,
    );
    let svc = tower::ServiceBuilder::new()
        .load_shed()
        .timeout(Duration::from_secs_f64(cfg.build_timeout_s))
        .buffer(cfg.max_queued_builds)
        .concurrency_limit(threads)
        .service_fn(move |job: Job| {
            let (pool, running) = (Arc::clone(&pool), Arc::clone(&running));
            async move {
                let (tx, rx) = tokio::sync::oneshot::channel();
                let cancel = Arc::new(AtomicBool::new(false));
                let _guard = CancelOnDrop(Arc::clone(&cancel));
                pool.spawn(move || {
                    running.fetch_add(1, Ordering::SeqCst);
                    let r = if std::time::Instant::now() >= job.deadline {
                        Err(RequestError::new(
                            Code::DeadlineExceeded,
                            "CreateWorld: its deadline passed before a builder was free",
                        ))
                    } else {
                        let run = job.run;
                        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&cancel)))
                            .unwrap_or_else(|_| {
                                Err(RequestError::new(
                                    Code::Internal,
                                    "CreateWorld: the build panicked",
                                ))
                            })
                    };
                    running.fetch_sub(1, Ordering::SeqCst);
                    let _ = tx.send(r);
                });
                Ok::<_, Infallible>(rx.await.unwrap_or_else(|_| {
                    Err(RequestError::new(
                        Code::Internal,
                        "CreateWorld: the builder ended",
                    ))
                }))
            }
        });
    Ok(BoxCloneSyncService::new(svc))
}

/// What every stream shares.
pub struct Shared {
    /// The settings.
    pub cfg: ServerConfig,
    /// What a request may hold.
    pub limits: Arc<Limits>,
    token: Option<String>,
    registry: Arc<Mutex<Registry>>,
    names: Mutex<ChaCha20Rng>,
    next_conn: AtomicU64,
    streams: Arc<Semaphore>,
    /// One thread: reads every CreateWorld's settings, and builds the cheap worlds.
    quick: Builders,
    /// `--max-concurrent-builds` threads: build the costly worlds.
    builders: Builders,
    builds_running: Arc<std::sync::atomic::AtomicUsize>,
    stop: watch::Sender<bool>,
    /// The connections' budget the accept loop admits by.
    pub gate: Arc<crate::connection::Gate>,
    sockets_refused: AtomicU64,
    sockets_refused_per_peer: AtomicU64,
    handshakes_timed_out: AtomicU64,
}

impl Shared {
    /// The shared state of a server with settings `cfg` and token `token`. Must be called
    /// inside the runtime that will serve (the builders' queue runs on it).
    pub fn new(cfg: ServerConfig, token: Option<String>) -> Result<Self, crate::ServerError> {
        let rng = ChaCha20Rng::try_from_rng(&mut rand::rngs::SysRng).map_err(|e| {
            crate::ServerError::Transport(format!("no entropy for world names: {e}"))
        })?;
        let running = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        Ok(Shared {
            limits: Arc::new(Limits::new(&cfg)),
            token,
            registry: Arc::new(Mutex::new(Registry {
                worlds: HashMap::new(),
                envs: 0,
                count: 0,
                bytes: 0,
                clients: HashMap::new(),
                connections: 0,
                unauthenticated: 0,
                streams_refused: 0,
            })),
            names: Mutex::new(rng),
            next_conn: AtomicU64::new(1),
            streams: Arc::new(Semaphore::new(cfg.max_streams)),
            quick: builders(&cfg, 1, "finstab-quick-build", Arc::clone(&running))?,
            builders: builders(
                &cfg,
                cfg.concurrent_builds(),
                "finstab-build",
                Arc::clone(&running),
            )?,
            builds_running: running,
            stop: watch::channel(false).0,
            gate: crate::connection::Gate::new(
                crate::serve::connection_cap(cfg.max_connections),
                cfg.max_connections_per_peer,
            ),
            sockets_refused: AtomicU64::new(0),
            sockets_refused_per_peer: AtomicU64::new(0),
            handshakes_timed_out: AtomicU64::new(0),
            cfg,
        })
    }

    /// A connection was closed at accept, for `why`.
    pub fn connection_refused(&self, why: crate::connection::Refused) {
        let c = match why {
            crate::connection::Refused::Peer => &self.sockets_refused_per_peer,
            crate::connection::Refused::Cap => &self.sockets_refused,
        };
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// A connection was closed for making no request in time.
    pub fn handshake_timed_out(&self) {
        self.handshakes_timed_out.fetch_add(1, Ordering::Relaxed);
    }

    /// The current counts.
    pub fn stats(&self) -> Stats {
        let r = lock(&self.registry);
        Stats {
            worlds: r.worlds.len(),
            envs: r.envs,
            memory_bytes: r.bytes,
            clients: r.clients.len(),
            memory_budget_bytes: self.cfg.memory_budget_bytes(),
            connections: r.connections,
            unauthenticated: r.unauthenticated,
            streams_refused: r.streams_refused,
            builds_running: self.builds_running.load(Ordering::SeqCst),
            sockets: self.gate.open(),
            sockets_cap: self.gate.cap(),
            sockets_refused: self.sockets_refused.load(Ordering::Relaxed),
            sockets_refused_per_peer: self.sockets_refused_per_peer.load(Ordering::Relaxed),
            handshakes_timed_out: self.handshakes_timed_out.load(Ordering::Relaxed),
        }
    }

    /// Tells every stream that the server is shutting down: each ends with `UNAVAILABLE`.
    pub fn stop(&self) {
        self.stop.send_replace(true);
    }

    /// A receiver of the stop signal (true once [`Shared::stop`] was called).
    pub fn stop_receiver(&self) -> watch::Receiver<bool> {
        self.stop.subscribe()
    }

    fn authorized<T>(&self, req: &Request<T>) -> bool {
        let Some(token) = &self.token else {
            return true;
        };
        let want = format!("Bearer {token}");
        let got = req
            .metadata()
            .get("authorization")
            .map(|v| v.as_bytes())
            .unwrap_or_default();
        // Constant time in the token's content.
        let mut diff = u8::from(got.len() != want.len());
        for (k, b) in want.bytes().enumerate() {
            diff |= b ^ got.get(k).copied().unwrap_or(0);
        }
        diff == 0
    }

    fn new_name(&self) -> String {
        let mut r = lock(&self.names);
        format!("world-{:016x}{:016x}", r.next_u64(), r.next_u64())
    }
}

/// The world a stream has joined, its place in the world's sequence, and what it asked for
/// when it joined (its action spec).
struct Joined {
    world: Arc<WorldHandle>,
    seq: Sequence,
    join: JoinSettings,
}

/// One stream's state: its id, the worlds it owns and the one it has joined. Dropping it
/// (the stream ended, however) destroys its worlds.
struct Conn {
    id: u64,
    /// The client: its peer address.
    client: IpAddr,
    shared: Arc<Shared>,
    owned: Vec<String>,
    joined: Option<Joined>,
}

impl Drop for Conn {
    fn drop(&mut self) {
        let mut r = lock(&self.shared.registry);
        let mut gone = Vec::new();
        for name in self.owned.drain(..) {
            if let Some(w) = r.worlds.remove(&name) {
                r.release(w.client, w.num_envs, w.bytes);
                gone.push(w);
            }
        }
        r.connections -= 1;
        r.client_mut(self.client, |u| u.streams -= 1);
        drop(r);
        let destroy = move || {
            for w in gone {
                w.destroy("destroyed: its owner's connection ended");
            }
        };
        // Large worlds are freed off the serving threads.
        match tokio::runtime::Handle::try_current() {
            Ok(rt) => drop(rt.spawn_blocking(destroy)),
            Err(_) => destroy(),
        }
    }
}

fn error_response(e: RequestError) -> EnvironmentResponse {
    EnvironmentResponse {
        payload: Some(Resp::Error(RpcStatus {
            code: e.code as i32,
            message: e.message,
            details: Vec::new(),
        })),
    }
}

/// An answer: a payload to encode, or one encoded already (off the serving threads).
pub enum Answer {
    /// To be encoded on the stream's task (small answers).
    Payload(Resp),
    /// Encoded on a blocking thread (the answers of large worlds).
    Encoded(bytes::Bytes),
}

/// The encoding of an answer.
pub fn encode_answer(p: Resp) -> bytes::Bytes {
    EnvironmentResponse { payload: Some(p) }
        .encode_to_vec()
        .into()
}

/// Runs `f` on the world of `h` and returns its answer (and `T`): on the stream's task for
/// a small, cheap world (measured: see [`WorldHandle::inline`]), else on a blocking thread,
/// which also encodes the answer (a large world's answers are megabytes, and its lock may be
/// held for a while by another stream).
async fn on_world<T: Send + 'static>(
    h: Arc<WorldHandle>,
    f: impl FnOnce(&mut World) -> Result<(Resp, T), RequestError> + Send + 'static,
) -> Result<(Answer, T), RequestError> {
    if h.inline() {
        let t0 = std::time::Instant::now();
        let r = {
            let mut g = h.lock()?;
            f(&mut g)
        };
        h.took(u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX));
        r.map(|(p, t)| (Answer::Payload(p), t))
    } else {
        tokio::task::spawn_blocking(move || {
            let r = {
                let mut g = h.lock()?;
                f(&mut g)
            };
            r.map(|(p, t)| (Answer::Encoded(encode_answer(p)), t))
        })
        .await
        .map_err(|e| RequestError::new(Code::Internal, format!("world: {e}")))?
    }
}

impl Conn {
    fn world(&self, name: &str) -> Result<Arc<WorldHandle>, RequestError> {
        let r = lock(&self.shared.registry);
        let w = r
            .worlds
            .get(name)
            .cloned()
            .ok_or_else(|| RequestError::not_found(format!("world_name: no world {name:?}")))?;
        drop(r);
        if w.owner != self.id && !w.shared {
            // The same answer as for a world that does not exist: names are not probed.
            return Err(RequestError::not_found(format!(
                "world_name: no world {name:?}"
            )));
        }
        Ok(w)
    }

    fn joined(&mut self) -> Result<&mut Joined, RequestError> {
        self.joined
            .as_mut()
            .ok_or_else(|| RequestError::precondition("no world joined: send JoinWorld first"))
    }

    async fn handle(&mut self, req: EnvironmentRequest) -> Result<Answer, RequestError> {
        let payload = |p: Resp| Ok(Answer::Payload(p));
        match req.payload {
            None => Err(RequestError::invalid("request: empty (no payload)")),
            Some(Req::CreateWorld(c)) => payload(Resp::CreateWorld(self.create(c).await?)),
            Some(Req::JoinWorld(j)) => {
                let join = parse_join(&j.settings)?;
                if self.joined.is_some() {
                    return Err(RequestError::precondition(
                        "JoinWorld: this stream has joined a world already: send LeaveWorld first",
                    ));
                }
                let w = self.world(&j.world_name)?;
                let (answer, seq) = on_world(Arc::clone(&w), move |g| {
                    let specs = g.catalog.specs(join.float64_actions);
                    Ok((
                        Resp::JoinWorld(JoinWorldResponse { specs: Some(specs) }),
                        Sequence::joined(g),
                    ))
                })
                .await?;
                self.joined = Some(Joined {
                    world: w,
                    seq,
                    join,
                });
                Ok(answer)
            }
            Some(Req::Step(s)) => {
                let j = self.joined()?;
                let (mut seq, join, w) = (j.seq, j.join, Arc::clone(&j.world));
                let (answer, seq) = on_world(w, move |g| {
                    let r = g.step(&mut seq, join, &s.actions, &s.requested_observations)?;
                    Ok((Resp::Step(r), seq))
                })
                .await?;
                self.joined()?.seq = seq;
                Ok(answer)
            }
            Some(Req::Reset(r)) => {
                let j = self.joined()?;
                let (join, w) = (j.join, Arc::clone(&j.world));
                let (answer, ()) = on_world(w, move |g| {
                    g.reset(&r.settings)?;
                    let specs = g.catalog.specs(join.float64_actions);
                    Ok((Resp::Reset(ResetResponse { specs: Some(specs) }), ()))
                })
                .await?;
                Ok(answer)
            }
            Some(Req::ResetWorld(r)) => {
                let w = self.world(&r.world_name)?;
                let (answer, ()) = on_world(w, move |g| {
                    g.reset(&r.settings)?;
                    Ok((Resp::ResetWorld(ResetWorldResponse {}), ()))
                })
                .await?;
                Ok(answer)
            }
            Some(Req::LeaveWorld(_)) => {
                self.joined = None;
                payload(Resp::LeaveWorld(LeaveWorldResponse {}))
            }
            Some(Req::DestroyWorld(d)) => {
                let w = self.world(&d.world_name)?;
                if w.owner != self.id {
                    return Err(RequestError::new(
                        Code::PermissionDenied,
                        format!("world_name: {:?} is shared with this stream but only its creator may destroy it", d.world_name),
                    ));
                }
                if self
                    .joined
                    .as_ref()
                    .is_some_and(|j| Arc::ptr_eq(&j.world, &w))
                {
                    self.joined = None;
                }
                let removed = {
                    let mut r = lock(&self.shared.registry);
                    let removed = r.worlds.remove(&d.world_name).is_some();
                    if removed {
                        r.release(w.client, w.num_envs, w.bytes);
                    }
                    removed
                };
                self.owned.retain(|n| n != &d.world_name);
                if removed {
                    if w.inline() {
                        w.destroy("destroyed");
                    } else {
                        // Its memory is freed off the serving threads.
                        let _ = tokio::task::spawn_blocking(move || w.destroy("destroyed")).await;
                    }
                }
                payload(Resp::DestroyWorld(DestroyWorldResponse {}))
            }
            Some(Req::Extension(_)) => Err(RequestError::new(
                Code::Unimplemented,
                "extension: finstab serves no protocol extensions",
            )),
        }
    }

    async fn create(&mut self, c: CreateWorldRequest) -> Result<CreateWorldResponse, RequestError> {
        let shared = Arc::clone(&self.shared);
        let cfg = &shared.cfg;
        if self.owned.len() >= cfg.max_worlds_per_connection {
            return Err(RequestError::limit(
                "CreateWorld: worlds of this stream (a dm_env_rpc connection)",
                "--max-worlds-per-connection",
                cfg.max_worlds_per_connection,
            ));
        }
        let name = shared.new_name();
        let deadline = std::time::Instant::now() + Duration::from_secs_f64(cfg.build_timeout_s);
        let job = {
            let (name, registry, cfg) = (name.clone(), Arc::clone(&shared.registry), cfg.clone());
            let client = self.client;
            let run = Box::new(move |cancel: &AtomicBool| {
                // Parsing the configurations is part of the build: it never runs on the
                // serving threads.
                let s = parse_create(&c.settings, &cfg)?;
                let n = s.index.len();
                let footprint = crate::world::footprint(&s);
                let bytes = footprint.total_bytes();
                if bytes > cfg.world_budget_bytes() {
                    return Err(memory_refusal(
                        &footprint,
                        "--max-world-bytes",
                        cfg.world_budget_bytes(),
                        None,
                    ));
                }
                let reservation = {
                    let mut r = lock(&registry);
                    let budget = cfg.memory_budget_bytes();
                    if r.bytes.saturating_add(bytes) > budget {
                        return Err(memory_refusal(
                            &footprint,
                            "--max-memory-bytes",
                            budget,
                            Some((r.bytes, "the server's worlds")),
                        ));
                    }
                    if r.count >= cfg.max_worlds {
                        return Err(RequestError::limit(
                            "CreateWorld: worlds on the server",
                            "--max-worlds",
                            cfg.max_worlds,
                        ));
                    }
                    let u = r.usage(client);
                    quota(
                        "CreateWorld: worlds",
                        u.worlds,
                        1,
                        cfg.max_worlds_per_client,
                        "--max-worlds-per-client",
                    )?;
                    quota(
                        &format!("num_envs: {n} more envs"),
                        u.envs,
                        n,
                        cfg.max_envs_per_client,
                        "--max-envs-per-client",
                    )?;
                    if cfg.max_memory_bytes_per_client > 0
                        && u.bytes.saturating_add(bytes) > cfg.max_memory_bytes_per_client
                    {
                        return Err(memory_refusal(
                            &footprint,
                            "--max-memory-bytes-per-client",
                            cfg.max_memory_bytes_per_client,
                            Some((u.bytes, "this client's worlds (its peer address)")),
                        ));
                    }
                    if r.envs + n > cfg.max_envs_total {
                        return Err(RequestError::limit(
                            &format!(
                                "num_envs: {n} more envs beside the {} on the server",
                                r.envs
                            ),
                            "--max-envs-total",
                            cfg.max_envs_total,
                        ));
                    }
                    r.envs += n;
                    r.bytes += bytes;
                    r.count += 1;
                    r.client_mut(client, |u| {
                        u.worlds += 1;
                        u.envs += n;
                        u.bytes += bytes;
                    });
                    Reservation {
                        registry: Arc::clone(&registry),
                        client,
                        envs: n,
                        bytes,
                        committed: false,
                    }
                };
                // (A test's slow build counts as costly: it stands for one.)
                if footprint.work > QUICK_BUILD_WORK || s.build_sleep_ms.is_some() {
                    return Ok(Outcome::Costly(Box::new(s), reservation));
                }
                build(name, s, cfg.threads, reservation, cancel)
            });
            Job { run, deadline }
        };
        let built = match submit(&shared.quick, job, cfg, 1).await? {
            Outcome::Built(b) => *b,
            Outcome::Costly(s, reservation) => {
                let (name, threads) = (name.clone(), cfg.threads);
                let job = Job {
                    run: Box::new(move |cancel: &AtomicBool| {
                        build(name, *s, threads, reservation, cancel)
                    }),
                    deadline,
                };
                let builds = submit(&shared.builders, job, cfg, cfg.concurrent_builds());
                match tokio::time::timeout_at(deadline.into(), builds).await {
                    Ok(Ok(Outcome::Built(b))) => *b,
                    Ok(Ok(Outcome::Costly(..))) => {
                        return Err(RequestError::new(
                            Code::Internal,
                            "CreateWorld: a builder handed the world back",
                        ))
                    }
                    Ok(Err(e)) => return Err(e),
                    Err(_) => return Err(build_timed_out(cfg, cfg.concurrent_builds())),
                }
            }
        };
        let handle = Arc::new(WorldHandle::new(
            built.world,
            self.id,
            self.client,
            built.reservation.bytes,
            built.shared,
        ));
        lock(&shared.registry).worlds.insert(name.clone(), handle);
        built.reservation.commit();
        self.owned.push(name.clone());
        Ok(CreateWorldResponse { world_name: name })
    }
}

/// Builds the world of `s` with its `reservation` ([`World::build`]).
fn build(
    name: String,
    s: crate::world::WorldSettings,
    threads: usize,
    reservation: Reservation,
    cancel: &AtomicBool,
) -> Result<Outcome, RequestError> {
    let shared = s.shared;
    let world = World::build(name, s, threads, cancel)?;
    Ok(Outcome::Built(Box::new(Built {
        world,
        shared,
        reservation,
    })))
}

/// The refusal of a CreateWorld not built in time by `threads` builders.
fn build_timed_out(cfg: &ServerConfig, threads: usize) -> RequestError {
    RequestError::new(
        Code::DeadlineExceeded,
        format!(
            "CreateWorld: not built within --build-timeout-s = {} s (the server's {threads} \
             builder(s) for worlds like this one are busy with other worlds)",
            cfg.build_timeout_s,
        ),
    )
}

/// Runs `job` on `builders` (of `threads` threads); a full queue and a timeout are refused
/// naming their limits.
async fn submit(
    builders: &Builders,
    job: Job,
    cfg: &ServerConfig,
    threads: usize,
) -> Result<Outcome, RequestError> {
    match builders.clone().oneshot(job).await {
        Ok(r) => r,
        Err(e) if e.is::<tower::load_shed::error::Overloaded>() => Err(RequestError::limit(
            "CreateWorld: world builds waiting for a builder",
            "--max-queued-builds",
            cfg.max_queued_builds,
        )),
        Err(e) if e.is::<tower::timeout::error::Elapsed>() => Err(build_timed_out(cfg, threads)),
        Err(e) => Err(RequestError::new(
            Code::Internal,
            format!("CreateWorld: {e}"),
        )),
    }
}

/// An answer queued for the client (encoded), with the bytes it holds of the stream's
/// budget.
type Queued = (Result<bytes::Bytes, Status>, Option<OwnedSemaphorePermit>);

/// The stream of answers: the budget an answer holds is released as tonic takes it; the
/// stream's place among `--max-streams` is held as long as its answers can still be sent.
pub type Answers = Pin<Box<dyn Stream<Item = Result<bytes::Bytes, Status>> + Send>>;

/// What a stream's read ended with.
enum Read {
    Message(Inbound),
    End,
    Failed(Status),
    Idle,
}

/// How queueing an answer ended.
enum Queue {
    Queued,
    /// The client is gone.
    Gone,
    /// The client read nothing for the idle timeout.
    Stuck,
}

impl Shared {
    /// Serves one stream (see the module docs); `conn` cuts its connection.
    pub async fn process(
        self: Arc<Self>,
        request: Request<Streaming<Inbound>>,
    ) -> Result<Response<Answers>, Status> {
        if !self.authorized(&request) {
            lock(&self.registry).unauthenticated += 1;
            return Err(Status::unauthenticated(
                "authorization: missing or wrong token (send gRPC metadata \
                 'authorization: Bearer <token>')",
            ));
        }
        let Ok(permit) = Arc::clone(&self.streams).try_acquire_owned() else {
            lock(&self.registry).streams_refused += 1;
            return Err(Status::resource_exhausted(format!(
                "streams: {} streams are open: the limit --max-streams = {} is reached",
                self.cfg.max_streams, self.cfg.max_streams
            )));
        };
        let cut = crate::connection::Connection::of(request.extensions());
        let client = cut
            .as_ref()
            .and_then(|c| c.peer())
            .or_else(|| request.remote_addr().map(|a| a.ip()))
            .unwrap_or(IpAddr::V4(std::net::Ipv4Addr::UNSPECIFIED));
        {
            let mut r = lock(&self.registry);
            let used = r.usage(client).streams;
            if let Err(e) = quota(
                "streams",
                used,
                1,
                self.cfg.max_streams_per_client,
                "--max-streams-per-client",
            ) {
                r.streams_refused += 1;
                return Err(Status::resource_exhausted(e.message));
            }
            r.connections += 1;
            r.client_mut(client, |u| u.streams += 1);
        }
        if let Some(c) = &cut {
            c.greet(); // past its handshake: the handshake's watchdog leaves it alone
        }
        let inbound = request.into_inner();
        let (tx, rx) = mpsc::channel::<Queued>(self.cfg.max_in_flight);
        let conn = Conn {
            id: self.next_conn.fetch_add(1, Ordering::Relaxed),
            client,
            shared: Arc::clone(&self),
            owned: Vec::new(),
            joined: None,
        };
        tokio::spawn(serve_stream(conn, inbound, tx, cut));
        let answers = ReceiverStream::new(rx).map(move |(answer, _budget)| {
            let _place = &permit;
            answer
        });
        Ok(Response::new(Box::pin(answers)))
    }
}

fn shutting_down() -> Status {
    Status::unavailable(
        "server: the server is shutting down: this stream is closed and its worlds are freed",
    )
}

/// The stream's next message, or why there is none.
async fn read_next(inbound: &mut Streaming<Inbound>, idle: Option<Duration>) -> Read {
    let r = match idle {
        Some(d) => match tokio::time::timeout(d, inbound.message()).await {
            Ok(m) => m,
            Err(_) => return Read::Idle,
        },
        None => inbound.message().await,
    };
    match r {
        Ok(Some(m)) => Read::Message(m),
        Ok(None) => Read::End,
        Err(s) => Read::Failed(s),
    }
}

/// Queues `answer` holding `size` bytes of `budget`.
async fn queue_answer(
    tx: &mpsc::Sender<Queued>,
    budget: Arc<Semaphore>,
    answer: bytes::Bytes,
    idle: Option<Duration>,
    max: usize,
) -> Queue {
    let size = u32::try_from(answer.len().clamp(1, max)).unwrap_or(u32::MAX);
    let queue = async move {
        let permit = budget.acquire_many_owned(size).await.ok();
        if tx.send((Ok(answer), permit)).await.is_ok() {
            Queue::Queued
        } else {
            Queue::Gone
        }
    };
    match idle {
        Some(d) => tokio::time::timeout(d, queue).await.unwrap_or(Queue::Stuck),
        None => queue.await,
    }
}

/// Waits until the client has taken every queued answer (the whole budget is back), at
/// most `idle`; false if it has not.
async fn drained(budget: &Semaphore, max: usize, idle: Option<Duration>) -> bool {
    let all = u32::try_from(max).unwrap_or(u32::MAX);
    match idle {
        Some(d) => tokio::time::timeout(d, budget.acquire_many(all))
            .await
            .is_ok(),
        None => true,
    }
}

async fn serve_stream(
    mut conn: Conn,
    mut inbound: Streaming<Inbound>,
    tx: mpsc::Sender<Queued>,
    cut: Option<crate::connection::Connection>,
) {
    let shared = Arc::clone(&conn.shared);
    let cfg = &shared.cfg;
    let idle = (cfg.idle_timeout_s > 0.0).then(|| Duration::from_secs_f64(cfg.idle_timeout_s));
    let max = cfg.max_queued_answer_bytes;
    let budget = Arc::new(Semaphore::new(max));
    // A receiver subscribed after `stop` was sent still sees the value.
    let stop = shared.stop.subscribe();
    let stopping = |stop: &watch::Receiver<bool>| {
        let mut stop = stop.clone();
        async move {
            let _ = stop.wait_for(|&s| s).await;
        }
    };
    // Whether, once the stream ends, its client must still take its queued answers within
    // the idle timeout (else its connection is cut: a client that reads nothing holds the
    // memory of its answers).
    let mut drain = true;
    loop {
        let read = read_next(&mut inbound, idle);
        let read = tokio::select! {
            biased;
            () = stopping(&stop) => {
                let _ = tx.try_send((Err(shutting_down()), None));
                drain = false;
                break;
            }
            r = read => r,
        };
        let msg = match read {
            Read::Message(m) => m,
            Read::End => break,
            Read::Failed(status) => {
                // Beyond the transport's limit, or the transport failed: the stream ends.
                let _ = tx.try_send((Err(status), None));
                break;
            }
            Read::Idle => {
                let _ = tx.try_send((
                    Err(Status::deadline_exceeded(format!(
                        "idle: no request for {} s (--idle-timeout-s): the stream is ended and \
                         its worlds freed",
                        cfg.idle_timeout_s
                    ))),
                    None,
                ));
                break;
            }
        };
        let answer = match msg {
            Inbound::Refused(e) => error_response(e).encode_to_vec().into(),
            Inbound::Request(req) => {
                let handled = tokio::select! {
                    biased;
                    () = stopping(&stop) => {
                        let _ = tx.try_send((Err(shutting_down()), None));
                        drain = false;
                        break;
                    }
                    // The client is gone (it reset the stream: its answers' receiver is
                    // dropped): the request is dropped too, which cancels a build.
                    () = tx.closed() => {
                        drain = false;
                        break;
                    }
                    r = conn.handle(req) => r,
                };
                match handled {
                    Ok(Answer::Payload(p)) => encode_answer(p),
                    Ok(Answer::Encoded(b)) => b,
                    Err(e) => error_response(e).encode_to_vec().into(),
                }
            }
        };
        // Queue the answer within the stream's budget; a client that reads nothing for the
        // idle timeout loses its connection, as an idle one loses its stream.
        let queued = queue_answer(&tx, Arc::clone(&budget), answer, idle, max);
        let queued = tokio::select! {
            biased;
            () = stopping(&stop) => {
                let _ = tx.try_send((Err(shutting_down()), None));
                drain = false;
                break;
            }
            q = queued => q,
        };
        match queued {
            Queue::Queued => {}
            Queue::Gone => {
                drain = false;
                break;
            }
            Queue::Stuck => {
                if let Some(c) = &cut {
                    c.cut();
                }
                drain = false;
                break;
            }
        }
    }
    // The worlds are freed at once; the answers still queued must be taken in time.
    drop(conn);
    if drain && !drained(&budget, max, idle).await {
        if let Some(c) = &cut {
            c.cut();
        }
    }
}

/// The service as tonic serves it: `/dm_env_rpc.v1.Environment/Process` with finstab's
/// codec ([`crate::inbound::Codec`]), written out rather than generated because the
/// generated server's codec must decode to `EnvironmentRequest` and ends a stream on any
/// decoding error.
#[derive(Clone)]
pub struct EnvironmentService {
    shared: Arc<Shared>,
}

impl EnvironmentService {
    /// The service of `shared`.
    pub fn new(shared: Arc<Shared>) -> Self {
        EnvironmentService { shared }
    }
}

/// The protocol's service name.
pub const SERVICE_NAME: &str = "dm_env_rpc.v1.Environment";

impl tonic::server::NamedService for EnvironmentService {
    const NAME: &'static str = SERVICE_NAME;
}

struct ProcessSvc(Arc<Shared>);

impl tonic::codegen::Service<Request<Streaming<Inbound>>> for ProcessSvc {
    type Response = Response<Answers>;
    type Error = Status;
    type Future = tonic::codegen::BoxFuture<Response<Answers>, Status>;
    fn poll_ready(
        &mut self,
        _cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), Status>> {
        std::task::Poll::Ready(Ok(()))
    }
    fn call(&mut self, request: Request<Streaming<Inbound>>) -> Self::Future {
        Box::pin(Arc::clone(&self.0).process(request))
    }
}

impl<B> tonic::codegen::Service<tonic::codegen::http::Request<B>> for EnvironmentService
where
    B: tonic::codegen::Body + Send + 'static,
    B::Error: Into<tonic::codegen::StdError> + Send + 'static,
{
    type Response = tonic::codegen::http::Response<tonic::body::Body>;
    type Error = Infallible;
    type Future = tonic::codegen::BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(
        &mut self,
        _cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), Self::Error>> {
        std::task::Poll::Ready(Ok(()))
    }

    fn call(&mut self, req: tonic::codegen::http::Request<B>) -> Self::Future {
        let shared = Arc::clone(&self.shared);
        if req.uri().path() == "/dm_env_rpc.v1.Environment/Process" {
            Box::pin(async move {
                let limit = shared.cfg.transport_limit_bytes();
                let codec = crate::inbound::Codec::new(Arc::clone(&shared.limits));
                let mut grpc = tonic::server::Grpc::new(codec)
                    .apply_max_message_size_config(Some(limit), Some(usize::MAX));
                Ok(grpc.streaming(ProcessSvc(shared), req).await)
            })
        } else {
            Box::pin(async move {
                let mut response =
                    tonic::codegen::http::Response::new(tonic::body::Body::default());
                let headers = response.headers_mut();
                headers.insert(
                    Status::GRPC_STATUS,
                    (tonic::Code::Unimplemented as i32).into(),
                );
                headers.insert(
                    tonic::codegen::http::header::CONTENT_TYPE,
                    tonic::metadata::GRPC_CONTENT_TYPE,
                );
                Ok(response)
            })
        }
    }
}
