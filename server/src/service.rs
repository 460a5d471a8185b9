//! The `dm_env_rpc.v1.Environment` service: one task per stream, requests answered in
//! order, worlds in a registry shared by every stream, each stream's worlds freed when it
//! ends.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use prost::Message;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::config::ServerConfig;
use crate::error::{Code, RequestError};
use crate::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use crate::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use crate::proto::dm_env_rpc::v1::environment_server::Environment;
use crate::proto::dm_env_rpc::v1::*;
use crate::proto::google::rpc::Status as RpcStatus;
use crate::world::{parse_create, World};

/// Worlds below this many envs step on the stream's task; larger ones on a blocking thread
/// (so that a long step does not hold up other streams' tasks).
const INLINE_STEP_ENVS: usize = 64;

/// Counts the server keeps (for tests and monitoring).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Worlds alive.
    pub worlds: usize,
    /// Envs over all worlds.
    pub envs: usize,
    /// Streams open.
    pub connections: usize,
    /// Streams refused for a missing or wrong token.
    pub unauthenticated: u64,
}

struct Registry {
    worlds: HashMap<String, Arc<Mutex<World>>>,
    /// Envs of the worlds alive and of those being built.
    envs: usize,
    /// Worlds alive and being built.
    count: usize,
    connections: usize,
    unauthenticated: u64,
}

/// What every stream shares.
pub struct Shared {
    /// The settings.
    pub cfg: ServerConfig,
    token: Option<String>,
    registry: Mutex<Registry>,
    names: Mutex<ChaCha20Rng>,
    next_conn: AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic never happens while a registry lock is held (worlds are stepped under their
    // own lock, inside catch_unwind), so a poisoned lock still holds consistent data.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    /// The shared state of a server with settings `cfg` and token `token`.
    pub fn new(cfg: ServerConfig, token: Option<String>) -> Result<Self, crate::ServerError> {
        let rng = ChaCha20Rng::try_from_rng(&mut rand::rngs::SysRng).map_err(|e| {
            crate::ServerError::Transport(format!("no entropy for world names: {e}"))
        })?;
        Ok(Shared {
            cfg,
            token,
            registry: Mutex::new(Registry {
                worlds: HashMap::new(),
                envs: 0,
                count: 0,
                connections: 0,
                unauthenticated: 0,
            }),
            names: Mutex::new(rng),
            next_conn: AtomicU64::new(1),
        })
    }

    /// The current counts.
    pub fn stats(&self) -> Stats {
        let r = lock(&self.registry);
        Stats {
            worlds: r.worlds.len(),
            envs: r.envs,
            connections: r.connections,
            unauthenticated: r.unauthenticated,
        }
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

/// One stream's state: its id, the worlds it owns and the one it has joined. Dropping it
/// (the stream ended, however) destroys its worlds.
struct Conn {
    id: u64,
    shared: Arc<Shared>,
    owned: Vec<String>,
    joined: Option<Arc<Mutex<World>>>,
}

impl Drop for Conn {
    fn drop(&mut self) {
        let mut r = lock(&self.shared.registry);
        for name in self.owned.drain(..) {
            if let Some(w) = r.worlds.remove(&name) {
                let n = lock(&w).num_envs();
                r.envs -= n;
                r.count -= 1;
                lock(&w).poisoned = Some("destroyed: its owner's connection ended".into());
            }
        }
        r.connections -= 1;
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

impl Conn {
    fn world(&self, name: &str) -> Result<Arc<Mutex<World>>, RequestError> {
        let r = lock(&self.shared.registry);
        let w = r
            .worlds
            .get(name)
            .cloned()
            .ok_or_else(|| RequestError::not_found(format!("world_name: no world {name:?}")))?;
        drop(r);
        let g = lock(&w);
        if g.owner != self.id && !g.shared {
            // The same answer as for a world that does not exist: names are not probed.
            return Err(RequestError::not_found(format!(
                "world_name: no world {name:?}"
            )));
        }
        drop(g);
        Ok(w)
    }

    fn joined(&self) -> Result<Arc<Mutex<World>>, RequestError> {
        self.joined
            .clone()
            .ok_or_else(|| RequestError::precondition("no world joined: send JoinWorld first"))
    }

    async fn handle(&mut self, req: EnvironmentRequest) -> Result<Resp, RequestError> {
        let cfg = &self.shared.cfg;
        let len = req.encoded_len();
        if len > cfg.max_message_bytes {
            return Err(RequestError::limit(
                &format!("request: {len} bytes"),
                "--max-message-bytes",
                cfg.max_message_bytes,
            ));
        }
        match req.payload {
            None => Err(RequestError::invalid("request: empty (no payload)")),
            Some(Req::CreateWorld(c)) => self.create(c).await.map(Resp::CreateWorld),
            Some(Req::JoinWorld(j)) => {
                if let Some(name) = j.settings.keys().next() {
                    return Err(RequestError::invalid(format!(
                        "settings: unknown join setting {name:?} (JoinWorld takes none)"
                    )));
                }
                if self.joined.is_some() {
                    return Err(RequestError::precondition(
                        "JoinWorld: this stream has joined a world already: send LeaveWorld first",
                    ));
                }
                let w = self.world(&j.world_name)?;
                let specs = {
                    let mut g = lock(&w);
                    g.check()?;
                    g.start_sequence();
                    g.catalog.specs.clone()
                };
                self.joined = Some(w);
                Ok(Resp::JoinWorld(JoinWorldResponse { specs: Some(specs) }))
            }
            Some(Req::Step(s)) => {
                let w = self.joined()?;
                let big = lock(&w).num_envs() > INLINE_STEP_ENVS;
                let run = move || lock(&w).step(&s.actions, &s.requested_observations);
                let r = if big {
                    tokio::task::spawn_blocking(run)
                        .await
                        .map_err(|e| RequestError::new(Code::Internal, format!("step: {e}")))?
                } else {
                    run()
                };
                r.map(Resp::Step)
            }
            Some(Req::Reset(r)) => {
                let w = self.joined()?;
                let mut g = lock(&w);
                g.reset(&r.settings)?;
                Ok(Resp::Reset(ResetResponse {
                    specs: Some(g.catalog.specs.clone()),
                }))
            }
            Some(Req::ResetWorld(r)) => {
                let w = self.world(&r.world_name)?;
                lock(&w).reset(&r.settings)?;
                Ok(Resp::ResetWorld(ResetWorldResponse {}))
            }
            Some(Req::LeaveWorld(_)) => {
                self.joined = None;
                Ok(Resp::LeaveWorld(LeaveWorldResponse {}))
            }
            Some(Req::DestroyWorld(d)) => {
                let w = self.world(&d.world_name)?;
                if lock(&w).owner != self.id {
                    return Err(RequestError::new(
                        Code::PermissionDenied,
                        format!("world_name: {:?} is shared with this stream but only its creator may destroy it", d.world_name),
                    ));
                }
                if self.joined.as_ref().is_some_and(|j| Arc::ptr_eq(j, &w)) {
                    self.joined = None;
                }
                let mut r = lock(&self.shared.registry);
                if r.worlds.remove(&d.world_name).is_some() {
                    let mut g = lock(&w);
                    r.envs -= g.num_envs();
                    r.count -= 1;
                    g.poisoned = Some("destroyed".into());
                }
                drop(r);
                self.owned.retain(|n| n != &d.world_name);
                Ok(Resp::DestroyWorld(DestroyWorldResponse {}))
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
        let s = parse_create(&c.settings, cfg)?;
        let n = s.index.len();
        if self.owned.len() >= cfg.max_worlds_per_connection {
            return Err(RequestError::limit(
                "CreateWorld: worlds of this connection",
                "--max-worlds-per-connection",
                cfg.max_worlds_per_connection,
            ));
        }
        {
            let mut r = lock(&shared.registry);
            if r.count >= cfg.max_worlds {
                return Err(RequestError::limit(
                    "CreateWorld: worlds on the server",
                    "--max-worlds",
                    cfg.max_worlds,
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
            r.count += 1;
        }
        let name = shared.new_name();
        let (id, threads) = (self.id, cfg.threads);
        let built = {
            let name = name.clone();
            tokio::task::spawn_blocking(move || World::new(name, id, s, threads))
                .await
                .map_err(|e| RequestError::new(Code::Internal, format!("CreateWorld: {e}")))
                .and_then(|r| r)
        };
        let mut r = lock(&shared.registry);
        match built {
            Ok(w) => {
                r.worlds.insert(name.clone(), Arc::new(Mutex::new(w)));
                drop(r);
                self.owned.push(name.clone());
                Ok(CreateWorldResponse { world_name: name })
            }
            Err(e) => {
                r.envs -= n;
                r.count -= 1;
                Err(e)
            }
        }
    }
}

/// The service (cheap to clone: it holds the shared state).
#[derive(Clone)]
pub struct Service {
    /// The state every stream shares.
    pub shared: Arc<Shared>,
}

#[tonic::async_trait]
impl Environment for Service {
    type ProcessStream = ReceiverStream<Result<EnvironmentResponse, Status>>;

    async fn process(
        &self,
        request: Request<Streaming<EnvironmentRequest>>,
    ) -> Result<Response<Self::ProcessStream>, Status> {
        let shared = Arc::clone(&self.shared);
        if !shared.authorized(&request) {
            lock(&shared.registry).unauthenticated += 1;
            return Err(Status::unauthenticated(
                "authorization: missing or wrong token (send gRPC metadata \
                 'authorization: Bearer <token>')",
            ));
        }
        let mut inbound = request.into_inner();
        let (tx, rx) = mpsc::channel(shared.cfg.max_in_flight);
        lock(&shared.registry).connections += 1;
        let mut conn = Conn {
            id: shared.next_conn.fetch_add(1, Ordering::Relaxed),
            shared: Arc::clone(&shared),
            owned: Vec::new(),
            joined: None,
        };
        let idle = shared.cfg.idle_timeout_s;
        tokio::spawn(async move {
            loop {
                let next = if idle > 0.0 {
                    match tokio::time::timeout(Duration::from_secs_f64(idle), inbound.message())
                        .await
                    {
                        Ok(m) => m,
                        Err(_) => {
                            let _ = tx
                                .send(Err(Status::deadline_exceeded(format!(
                                    "idle: no request for {idle} s (--idle-timeout-s): the \
                                     connection is dropped and its worlds freed"
                                ))))
                                .await;
                            break;
                        }
                    }
                } else {
                    inbound.message().await
                };
                let req = match next {
                    Ok(Some(r)) => r,
                    Ok(None) => break,
                    Err(status) => {
                        // Undecodable or oversize beyond the transport's limit: the stream ends.
                        let _ = tx.send(Err(status)).await;
                        break;
                    }
                };
                let resp = match conn.handle(req).await {
                    Ok(p) => EnvironmentResponse { payload: Some(p) },
                    Err(e) => error_response(e),
                };
                if tx.send(Ok(resp)).await.is_err() {
                    break; // the client is gone
                }
            }
            drop(conn);
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}
