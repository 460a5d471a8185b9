//! A client of the server, usable from Rust: what finstab's Python front ends
//! (`FinStabVectorEnv(..., address=...)`), the server's own tests and its examples talk
//! through.
//!
//! - [`RawCodec`] and [`open`]: one dm_env_rpc stream on a channel, carrying request bytes
//!   as they are (well-formed or not: the tests send malformed ones) and decoding answers.
//! - [`Stream`]: one stream used by blocking calls, each waiting at most its timeout for the
//!   answer, and the stream kept **in step**: a stream's answers come in the order of its
//!   requests, without identifiers, so a request whose answer did not arrive (a timeout, an
//!   interrupt, a transport failure) leaves it out of step; it is then broken, and every later
//!   call is refused with the reason. A stream is used only by the process that opened it
//!   (after `fork()` the child's calls are refused and it never touches the connection).
//! - [`World`]: a world created and joined on one stream, reset and stepped, its answers
//!   decoded into the core's own records ([`Last`]): the same values as an in-process
//!   [`finstab_core::BatchEnv`] holds, bit for bit.
//!
//! Every wait also runs a check of the caller's (`check`), every [`SIGNAL_CHECK`]: the Python
//! bindings run Python's signal handlers there, so that Ctrl-C ends a wait; its error comes
//! back as [`ClientError::Interrupted`].

use std::collections::HashMap;
use std::time::Duration;

use bytes::{BufMut, Bytes};
use finstab_core::{AutoresetMode, Config, EpisodeStats, FieldSink, FieldsMut, StepInfo, ACT_DIM};
use prost::Message;
use tokio::sync::mpsc;
use tonic::codec::{DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::Status;

use crate::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use crate::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use crate::proto::dm_env_rpc::v1::tensor::Payload;
use crate::proto::dm_env_rpc::v1::*;
use crate::tensor as tz;

/// Sends request bytes as they are (a client encodes them with [`prost::Message`]; a test
/// sends malformed ones) and decodes each answer.
#[derive(Clone, Copy, Debug, Default)]
pub struct RawCodec;

/// The encoder of [`RawCodec`].
#[derive(Debug, Default)]
pub struct RawEncoder;

impl Encoder for RawEncoder {
    type Item = Bytes;
    type Error = Status;
    fn encode(&mut self, item: Bytes, dst: &mut EncodeBuf<'_>) -> Result<(), Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

/// The decoder of [`RawCodec`].
#[derive(Debug, Default)]
pub struct AnswerDecoder;

impl Decoder for AnswerDecoder {
    type Item = EnvironmentResponse;
    type Error = Status;
    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<Self::Item>, Status> {
        EnvironmentResponse::decode(buf)
            .map(Some)
            .map_err(|e| Status::internal(e.to_string()))
    }
}

impl tonic::codec::Codec for RawCodec {
    type Encode = Bytes;
    type Decode = EnvironmentResponse;
    type Encoder = RawEncoder;
    type Decoder = AnswerDecoder;
    fn encoder(&mut self) -> RawEncoder {
        RawEncoder
    }
    fn decoder(&mut self) -> AnswerDecoder {
        AnswerDecoder
    }
}

/// The sending and the receiving half of one stream (see [`open`]).
pub type Halves = (mpsc::Sender<Bytes>, tonic::Streaming<EnvironmentResponse>);

/// Opens one `Process` stream on `channel`, with the `authorization` metadata `token` if
/// given (`Err`: the server refused the stream, with its status). `queue`: requests that
/// may wait to be sent.
pub async fn open(
    channel: tonic::transport::Channel,
    token: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
    queue: usize,
) -> Result<Halves, Status> {
    let mut grpc = tonic::client::Grpc::new(channel).max_decoding_message_size(usize::MAX);
    grpc.ready()
        .await
        .map_err(|e| Status::unavailable(e.to_string()))?;
    let (tx, rx) = mpsc::channel::<Bytes>(queue);
    let path =
        tonic::codegen::http::uri::PathAndQuery::from_static("/dm_env_rpc.v1.Environment/Process");
    let mut req = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
    if let Some(t) = token {
        req.metadata_mut().insert("authorization", t);
    }
    let resp = grpc.streaming(req, path, RawCodec).await?;
    Ok((tx, resp.into_inner()))
}

/// A request's bytes on the wire.
pub fn encode(payload: Req) -> Bytes {
    EnvironmentRequest {
        payload: Some(payload),
    }
    .encode_to_vec()
    .into()
}

/// How a client's call failed. `I` is the error of the caller's check (see the module
/// docs). The messages are what the Python front ends raise, by the kind of exception the
/// variant names.
#[derive(Debug, thiserror::Error)]
pub enum ClientError<I> {
    /// The caller's check failed while a call waited (Ctrl-C): its error. The stream is
    /// broken (out of step).
    #[error("interrupted")]
    Interrupted(I),
    /// The server's answer to the request was an error status: its `google.rpc` code and
    /// message (the stream stays in step).
    #[error("server: {message}")]
    Refused {
        /// The status code (`google.rpc.Code`).
        code: i32,
        /// The server's message.
        message: String,
    },
    /// An argument that cannot be used (Python: `ValueError`).
    #[error("{0}")]
    Value(String),
    /// A file that cannot be read (Python: `OSError`).
    #[error("{0}")]
    Os(String),
    /// No connection, or the stream is closed or lost (Python: `ConnectionError`).
    #[error("{0}")]
    Connection(String),
    /// No answer within the timeout (Python: `TimeoutError`).
    #[error("{0}")]
    Timeout(String),
    /// Anything else: a protocol violation, a forked child's call (Python: `RuntimeError`).
    #[error("{0}")]
    Runtime(String),
    /// The batch refuses the call as the in-process batch would.
    #[error(transparent)]
    Env(#[from] finstab_core::EnvError),
}

/// The error of a status that ended a stream (not an answer of the protocol): the
/// server's own (shutting down, an idle stream dropped, a limit) by its code, and a lost
/// connection (h2 and transport failures, which arrive as UNKNOWN, INTERNAL or CANCELLED)
/// as a `Connection` error that says so.
fn stream_ended<I>(s: &Status, address: &str) -> ClientError<I> {
    use tonic::Code as C;
    let msg = s.message();
    match s.code() {
        C::Unknown | C::Internal | C::Cancelled | C::Aborted | C::DataLoss => {
            ClientError::Connection(format!(
                "server: the connection to {address} was lost ({}: {msg})",
                s.code().description()
            ))
        }
        c => ClientError::Refused {
            code: c as i32,
            message: msg.to_string(),
        },
    }
}

/// Most seconds a call may wait (`timeout_s`): about 31 years, beyond which `Duration`
/// and the runtime's timers stop being meaningful.
pub const MAX_TIMEOUT_S: f64 = 1e9;

/// Longest wait for the server when a world is closed.
pub const CLOSE_TIMEOUT: Duration = Duration::from_secs(2);

/// How often a waiting call runs the caller's check.
pub const SIGNAL_CHECK: Duration = Duration::from_millis(100);

/// Waits for `fut` at most `timeout`, running `check` every [`SIGNAL_CHECK`]. `Err(Some)`:
/// `check` failed; `Err(None)`: the timeout passed.
fn wait<F: std::future::Future, I>(
    rt: &tokio::runtime::Runtime,
    timeout: Duration,
    check: &mut dyn FnMut() -> Result<(), I>,
    fut: F,
) -> Result<F::Output, Option<I>> {
    let deadline = std::time::Instant::now() + timeout;
    let mut fut = std::pin::pin!(fut);
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        if left.is_zero() {
            return Err(None);
        }
        let slice = left.min(SIGNAL_CHECK);
        // The timer is made inside the runtime (it needs the runtime's clock).
        match rt.block_on(async { tokio::time::timeout(slice, fut.as_mut()).await }) {
            Ok(v) => return Ok(v),
            Err(_) => check().map_err(Some)?,
        }
    }
}

/// Where and how to connect.
#[derive(Clone, Debug)]
pub struct Connect {
    /// `HOST:PORT`, or `https://HOST:PORT` for TLS.
    pub address: String,
    /// The server's token (sent as `authorization: Bearer TOKEN`).
    pub token: Option<String>,
    /// The CA certificate file (PEM) that signed the server's certificate (TLS).
    pub tls_ca: Option<String>,
    /// How long to wait for the connection and for each answer, s. Valid (0,
    /// [`MAX_TIMEOUT_S`]].
    pub timeout_s: f64,
}

/// One stream to a server, driven by a runtime of its own (see the module docs).
pub struct Stream {
    /// None once broken (the connection is dropped at once, so the server frees its worlds).
    io: Option<Io>,
    timeout: Duration,
    address: String,
    pid: u32,
    broken: Option<String>,
    /// The last call was cut short by the caller's check.
    interrupted: bool,
}

/// The connection of a [`Stream`].
struct Io {
    rt: tokio::runtime::Runtime,
    tx: mpsc::Sender<Bytes>,
    rx: tonic::Streaming<EnvironmentResponse>,
}

impl Drop for Stream {
    fn drop(&mut self) {
        if std::process::id() != self.pid {
            // A forked child: the connection (the runtime's sockets) belongs to the parent.
            // Leave it alone rather than close or write anything.
            std::mem::forget(self.io.take());
        }
    }
}

impl Connect {
    /// Refuses a `timeout_s` outside (0, [`MAX_TIMEOUT_S`]].
    pub fn check_timeout<I>(&self) -> Result<(), ClientError<I>> {
        let t = self.timeout_s;
        if t.is_finite() && t > 0.0 && t <= MAX_TIMEOUT_S {
            Ok(())
        } else {
            Err(ClientError::Value(format!(
                "timeout_s: {t} is not a number of seconds in (0, {MAX_TIMEOUT_S:e}]"
            )))
        }
    }
}

impl Stream {
    /// Connects and opens a stream (waiting at most `c.timeout_s`).
    pub fn connect<I>(
        c: &Connect,
        check: &mut dyn FnMut() -> Result<(), I>,
    ) -> Result<Self, ClientError<I>> {
        c.check_timeout()?;
        let (address, timeout_s) = (c.address.as_str(), c.timeout_s);
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| ClientError::Runtime(format!("runtime: {e}")))?;
        let timeout = Duration::from_secs_f64(timeout_s);
        let (scheme, host) = match address.strip_prefix("https://") {
            Some(h) => ("https", h),
            None => ("http", address.strip_prefix("http://").unwrap_or(address)),
        };
        let uri = format!("{scheme}://{host}");
        let mut ep = tonic::transport::Endpoint::from_shared(uri)
            .map_err(|e| {
                ClientError::Value(format!("address: {address:?} is not HOST:PORT ({e})"))
            })?
            .connect_timeout(timeout)
            .tcp_nodelay(true)
            .initial_stream_window_size(crate::serve::STREAM_WINDOW_BYTES)
            .initial_connection_window_size(crate::serve::CONNECTION_WINDOW_BYTES);
        if scheme == "https" {
            let mut tls = tonic::transport::ClientTlsConfig::new();
            if let Some(ca) = &c.tls_ca {
                let pem =
                    std::fs::read(ca).map_err(|e| ClientError::Os(format!("tls_ca: {ca}: {e}")))?;
                tls = tls.ca_certificate(tonic::transport::Certificate::from_pem(pem));
            }
            let domain = host.rsplit_once(':').map_or(host, |(h, _)| h);
            tls = tls.domain_name(domain.to_string());
            ep = ep
                .tls_config(tls)
                .map_err(|e| ClientError::Value(format!("tls_ca: {e}")))?;
        }
        let token = match &c.token {
            Some(t) => Some(format!("Bearer {t}").parse().map_err(|_| {
                ClientError::Value(
                    "token: not printable ASCII (gRPC metadata carries visible ASCII only)".into(),
                )
            })?),
            None => None,
        };
        let (tx, rx) = wait(&rt, timeout, check, async {
            let channel = ep.connect().await.map_err(|e| {
                ClientError::Connection(format!(
                    "address: cannot connect to {address} ({})",
                    crate::error::chain(&e)
                ))
            })?;
            open(channel, token, 4)
                .await
                .map_err(|s| match stream_ended(&s, address) {
                    // A TLS server answers a plaintext HTTP/2 preface with garbage (to h2: a
                    // protocol error): say what the likely cause is.
                    ClientError::Connection(m) if scheme == "http" => {
                        ClientError::Connection(format!(
                            "{m}; if the server serves TLS (its --tls-cert), connect with \
                     address=\"https://{host}\""
                        ))
                    }
                    e => e,
                })
        })
        .map_err(|e| match e {
            Some(i) => ClientError::Interrupted(i),
            None => {
                ClientError::Timeout(format!("server: no answer from {address} in {timeout_s} s"))
            }
        })??;
        Ok(Stream {
            io: Some(Io { rt, tx, rx }),
            timeout,
            address: address.to_string(),
            pid: std::process::id(),
            broken: None,
            interrupted: false,
        })
    }

    /// Marks the stream broken (`why`) and drops its connection.
    pub fn brake(&mut self, why: String) {
        self.broken = Some(why);
        self.io = None;
    }

    /// Whether the stream may still be used from this process (its reason if not).
    pub fn usable<I>(&self) -> Result<(), ClientError<I>> {
        if std::process::id() != self.pid {
            return Err(ClientError::Runtime(format!(
                "server: this batch's connection to {} belongs to process {} (it was created \
                 before os.fork()): a forked child cannot use it; create a new env in the child",
                self.address, self.pid
            )));
        }
        match &self.broken {
            Some(why) => Err(ClientError::Connection(format!(
                "server: this batch's stream to {} is closed: {why}; create a new batch",
                self.address
            ))),
            None => Ok(()),
        }
    }

    /// Whether the last call was cut short by the caller's check.
    pub fn interrupted(&self) -> bool {
        self.interrupted
    }

    /// Sends one request and waits for its answer. A failure other than the server's
    /// answer to the request (an error status in the stream, which keeps it in step)
    /// breaks the stream (see [`Stream`]).
    pub fn call<I>(
        &mut self,
        payload: Req,
        check: &mut dyn FnMut() -> Result<(), I>,
    ) -> Result<Resp, ClientError<I>> {
        self.usable()?;
        let timeout = self.timeout;
        let Some(Io { rt, tx, rx }) = self.io.as_mut() else {
            return Err(ClientError::Connection(
                "server: the stream is closed".into(),
            ));
        };
        // Broken until the answer arrives: a call cut short in any way (a panic included)
        // leaves the stream refused, never reused out of step.
        self.broken = Some("a call did not complete".into());
        self.interrupted = false;
        let address = self.address.clone();
        let secs = timeout.as_secs_f64();
        let r = wait(rt, timeout, check, async {
            tx.send(encode(payload)).await.map_err(|_| {
                (
                    ClientError::Connection(format!("server: the stream to {address} is closed")),
                    "the server closed it".to_string(),
                )
            })?;
            match rx.message().await {
                Err(s) => Err((
                    stream_ended(&s, &address),
                    format!("it ended: {}", s.message()),
                )),
                Ok(None) => Err((
                    ClientError::Connection(format!("server: the stream to {address} ended")),
                    "the server ended it".to_string(),
                )),
                Ok(Some(m)) => Ok(m),
            }
        });
        let answer = match r {
            Ok(Ok(m)) => {
                self.broken = None;
                m
            }
            Ok(Err((e, why))) => {
                self.brake(why);
                return Err(e);
            }
            Err(Some(interrupt)) => {
                self.interrupted = true;
                self.brake(
                    "a call was interrupted before its answer arrived (the stream would be out \
                     of step)"
                        .into(),
                );
                return Err(ClientError::Interrupted(interrupt));
            }
            Err(None) => {
                self.brake(format!(
                    "no answer came in {secs} s (timeout_s): the request may have been carried \
                     out, and a late answer would be taken for the next one's"
                ));
                return Err(ClientError::Timeout(format!(
                    "server: no answer from {address} in {secs} s (timeout_s); the batch's \
                     stream is out of step, so it is closed and its world freed: create a new \
                     batch"
                )));
            }
        };
        match answer.payload {
            Some(Resp::Error(s)) => Err(ClientError::Refused {
                code: s.code,
                message: s.message,
            }),
            Some(p) => Ok(p),
            None => {
                self.brake("the server sent an empty answer".into());
                Err(ClientError::Runtime("server: an empty answer".into()))
            }
        }
    }

    /// Marks the stream broken by an answer of the wrong kind (a protocol violation).
    pub fn wrong_answer<I>(&mut self, want: &str) -> ClientError<I> {
        self.brake(format!(
            "the server sent an answer that is not a {want} answer"
        ));
        ClientError::Runtime(format!("server: not a {want} answer"))
    }
}

/// The UIDs a client uses, found by name in the specs.
struct Uids {
    observation: u64,
    reward: u64,
    terminated: u64,
    truncated: u64,
    was_reset: u64,
    needs_reset: u64,
    final_present: u64,
    final_observation: u64,
    episode_ended: u64,
    final_episode_ended: u64,
    info: Vec<u64>,
    episode: Vec<u64>,
    final_info: Vec<u64>,
    final_episode: Vec<u64>,
    action_f64: u64,
}

impl Uids {
    fn new<I>(specs: &ActionObservationSpecs) -> Result<Self, ClientError<I>> {
        let obs: HashMap<&str, u64> = specs
            .observations
            .iter()
            .map(|(&u, s)| (s.name.as_str(), u))
            .collect();
        let get = |name: &str| -> Result<u64, ClientError<I>> {
            obs.get(name).copied().ok_or_else(|| {
                ClientError::Runtime(format!(
                    "server: it serves no observation {name:?} (another finstab version?)"
                ))
            })
        };
        let fields = |prefix: &str, names: &[&str]| -> Result<Vec<u64>, ClientError<I>> {
            names.iter().map(|n| get(&format!("{prefix}{n}"))).collect()
        };
        let info_names: Vec<&str> = <StepInfo as finstab_core::Fields>::schema()
            .iter()
            .map(|f| f.name)
            .collect();
        let stats_names: Vec<&str> = <EpisodeStats as finstab_core::Fields>::schema()
            .iter()
            .map(|f| f.name)
            .collect();
        let action_f64 = specs
            .actions
            .iter()
            .find(|(_, s)| s.name == "action_f64")
            .map(|(&u, _)| u)
            .ok_or_else(|| {
                ClientError::Runtime(
                    "server: its action spec has no \"action_f64\" although this client \
                     joined with float64_actions = true (another finstab version?)"
                        .into(),
                )
            })?;
        Ok(Uids {
            observation: get("observation")?,
            reward: get("reward")?,
            terminated: get("terminated")?,
            truncated: get("truncated")?,
            was_reset: get("was_reset")?,
            needs_reset: get("needs_reset")?,
            final_present: get("final.present")?,
            final_observation: get("final.observation")?,
            episode_ended: get("episode.ended")?,
            final_episode_ended: get("final.episode.ended")?,
            info: fields("", &info_names)?,
            episode: fields("episode.", &stats_names)?,
            final_info: fields("final.", &info_names)?,
            final_episode: fields("final.episode.", &stats_names)?,
            action_f64,
        })
    }

    /// What to request: everything an in-process batch answers (`per_step`: the per-step
    /// info signals too; `finals`: the final observations and infos, which only `same_step`
    /// mode has).
    fn requested(&self, per_step: bool, finals: bool) -> Vec<u64> {
        let mut v = vec![
            self.observation,
            self.reward,
            self.terminated,
            self.truncated,
            self.was_reset,
            self.needs_reset,
            self.episode_ended,
        ];
        v.extend(&self.episode);
        if per_step {
            v.extend(&self.info);
        }
        if finals {
            v.extend([
                self.final_present,
                self.final_observation,
                self.final_episode_ended,
            ]);
            v.extend(&self.final_episode);
            if per_step {
                v.extend(&self.final_info);
            }
        }
        v
    }
}

/// A column of an answer.
#[derive(Clone, Copy)]
enum Col<'a> {
    F(&'a [f64]),
    I(&'a [i64]),
    B(&'a [bool]),
}

fn col(t: Option<&Tensor>) -> Option<Col<'_>> {
    match t?.payload.as_ref()? {
        Payload::Doubles(a) => Some(Col::F(&a.array)),
        Payload::Int64s(a) => Some(Col::I(&a.array)),
        Payload::Bools(a) => Some(Col::B(&a.array)),
        _ => None,
    }
}

/// Writes row `row` of the columns into a record (fields without a column stay as they
/// are; a column too short for the row is a protocol error, reported after the walk).
struct Rows<'a> {
    cols: &'a [Option<Col<'a>>],
    k: usize,
    row: usize,
    bad: Option<usize>,
}

impl<'a> Rows<'a> {
    /// Writes this row's values of the next field into `v` (`get` picks the column's
    /// values if it has the field's type). A field without a column is left as it is.
    fn write<T: Copy + 'a>(&mut self, v: &mut [T], get: impl Fn(Col<'a>) -> Option<&'a [T]>) {
        let (k, w) = (self.k, v.len());
        self.k += 1;
        let Some(c) = self.cols.get(k).copied().flatten() else {
            return;
        };
        match get(c).and_then(|c| c.get(self.row * w..(self.row + 1) * w)) {
            Some(x) => v.copy_from_slice(x),
            None => self.bad = Some(k),
        }
    }
}

fn col_f(c: Col<'_>) -> Option<&[f64]> {
    match c {
        Col::F(a) => Some(a),
        _ => None,
    }
}

fn col_i(c: Col<'_>) -> Option<&[i64]> {
    match c {
        Col::I(a) => Some(a),
        _ => None,
    }
}

fn col_b(c: Col<'_>) -> Option<&[bool]> {
    match c {
        Col::B(a) => Some(a),
        _ => None,
    }
}

impl FieldSink for Rows<'_> {
    fn float(&mut self, _: &'static str, v: &mut f64) {
        self.write(std::slice::from_mut(v), col_f);
    }
    fn int(&mut self, _: &'static str, v: &mut i64) {
        self.write(std::slice::from_mut(v), col_i);
    }
    fn flag(&mut self, _: &'static str, v: &mut bool) {
        self.write(std::slice::from_mut(v), col_b);
    }
    fn int_or_none(&mut self, name: &'static str, v: &mut Option<i64>) {
        let mut x = v.unwrap_or(0);
        self.int(name, &mut x);
        *v = (x != 0).then_some(x);
    }
    fn floats(&mut self, _: &'static str, v: &mut [f64]) {
        self.write(v, col_f);
    }
    fn flags(&mut self, _: &'static str, v: &mut [bool]) {
        self.write(v, col_b);
    }
}

fn fill<T: FieldsMut, I>(
    r: &mut T,
    cols: &[Option<Col<'_>>],
    row: usize,
) -> Result<(), ClientError<I>> {
    let mut s = Rows {
        cols,
        k: 0,
        row,
        bad: None,
    };
    r.visit_mut(&mut s);
    match s.bad {
        Some(k) => Err(ClientError::Runtime(format!(
            "server: a malformed answer (field {k} of a record)"
        ))),
        None => Ok(()),
    }
}

/// The last answer of a world, as a [`finstab_core::BatchEnv`] would hold it after the
/// same call.
#[derive(Clone, Debug, Default)]
pub struct Last {
    /// Every env's observation, row-major (`n` × the observation's length).
    pub obs: Vec<f32>,
    /// Rewards.
    pub reward: Vec<f64>,
    /// Episodes that terminated.
    pub terminated: Vec<bool>,
    /// Episodes that were truncated.
    pub truncated: Vec<bool>,
    /// Envs reset by the call.
    pub was_reset: Vec<bool>,
    /// Envs that have ended and await a reset.
    pub needs_reset: Vec<bool>,
    /// Infos (with the episode statistics where an episode ended).
    pub infos: Vec<StepInfo>,
    /// `same_step` mode: the final observation and info where an episode ended.
    pub finals: Vec<Option<(Vec<f32>, StepInfo)>>,
    /// Number of envs.
    pub n: usize,
}

impl Last {
    /// The answer of a batch that has not been reset: zeros, as the in-process batch has.
    pub fn before_reset(n: usize, obs_dim: usize) -> Self {
        Last {
            obs: vec![0.0; n * obs_dim],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            was_reset: vec![false; n],
            needs_reset: vec![false; n],
            infos: vec![StepInfo::default(); n],
            finals: vec![None; n],
            n,
        }
    }
}

fn decode<I>(s: &StepResponse, u: &Uids, n: usize, obs_dim: usize) -> Result<Last, ClientError<I>> {
    let o = &s.observations;
    let bad = |what: &str| ClientError::Runtime(format!("server: a malformed answer ({what})"));
    let floats = |uid: u64, w: usize, what: &str| -> Result<Vec<f32>, ClientError<I>> {
        match o.get(&uid).and_then(|t| t.payload.as_ref()) {
            Some(Payload::Floats(a)) if a.array.len() == n * w => Ok(a.array.clone()),
            _ => Err(bad(what)),
        }
    };
    let bools = |uid: u64, what: &str| -> Result<Vec<bool>, ClientError<I>> {
        match col(o.get(&uid)) {
            Some(Col::B(a)) if a.len() == n => Ok(a.to_vec()),
            _ => Err(bad(what)),
        }
    };
    let reward = match col(o.get(&u.reward)) {
        Some(Col::F(a)) if a.len() == n => a.to_vec(),
        _ => return Err(bad("reward")),
    };
    let info_cols: Vec<Option<Col<'_>>> = u.info.iter().map(|k| col(o.get(k))).collect();
    let stats_cols: Vec<Option<Col<'_>>> = u.episode.iter().map(|k| col(o.get(k))).collect();
    let finfo_cols: Vec<Option<Col<'_>>> = u.final_info.iter().map(|k| col(o.get(k))).collect();
    let fstats_cols: Vec<Option<Col<'_>>> = u.final_episode.iter().map(|k| col(o.get(k))).collect();
    let ended = bools(u.episode_ended, "episode.ended")?;
    // Without finals requested (modes other than same_step), no env has one.
    let finals_sent = o.contains_key(&u.final_present);
    let (fpresent, fended, fobs) = if finals_sent {
        (
            bools(u.final_present, "final.present")?,
            bools(u.final_episode_ended, "final.episode.ended")?,
            floats(u.final_observation, obs_dim, "final.observation")?,
        )
    } else {
        (vec![false; n], vec![false; n], Vec::new())
    };
    let mut infos = vec![StepInfo::default(); n];
    let mut finals = Vec::with_capacity(n);
    for i in 0..n {
        fill(&mut infos[i], &info_cols, i)?;
        if ended[i] {
            let mut e = EpisodeStats::default();
            fill(&mut e, &stats_cols, i)?;
            infos[i].episode = Some(e);
        }
        if fpresent[i] {
            let mut fi = StepInfo::default();
            fill(&mut fi, &finfo_cols, i)?;
            if fended[i] {
                let mut e = EpisodeStats::default();
                fill(&mut e, &fstats_cols, i)?;
                fi.episode = Some(e);
            }
            finals.push(Some((fobs[i * obs_dim..(i + 1) * obs_dim].to_vec(), fi)));
        } else {
            finals.push(None);
        }
    }
    Ok(Last {
        obs: floats(u.observation, obs_dim, "observation")?,
        reward,
        terminated: bools(u.terminated, "terminated")?,
        truncated: bools(u.truncated, "truncated")?,
        was_reset: bools(u.was_reset, "was_reset")?,
        needs_reset: bools(u.needs_reset, "needs_reset")?,
        infos,
        finals,
        n,
    })
}

/// The seeds of a reset, as [`finstab_core::Seeds`] takes them (owned).
#[derive(Clone, Debug)]
pub enum Seeds {
    /// Each env continues its random stream.
    Continue,
    /// Env i gets seed + i.
    Base(u64),
    /// A seed per env (None: that env continues its stream).
    PerEnv(Vec<Option<u64>>),
}

/// Refuses non-finite actions, with the core's own error (nothing is sent).
fn check_finite<I>(a: &[f64]) -> Result<(), ClientError<I>> {
    match a.iter().position(|x| !x.is_finite()) {
        Some(k) => Err(ClientError::Env(finstab_core::EnvError::NonFiniteAction {
            env: k / ACT_DIM,
            index: k % ACT_DIM,
            value: a[k],
        })),
        None => Ok(()),
    }
}

/// A world on a server, created and joined on a stream of its own: a batch whose every
/// answer is decoded into [`Last`] (see the module docs).
pub struct World {
    /// None once closed.
    stream: Option<Stream>,
    name: String,
    uids: Uids,
    requested: Vec<u64>,
    configs: Vec<Config>,
    index: Vec<u32>,
    mode: AutoresetMode,
    /// Observation bounds, one value per entry.
    bounds: (Vec<f32>, Vec<f32>),
    last: Last,
    /// A reset has been answered (a step before it is refused, as in-process).
    started: bool,
    address: String,
}

fn closed<I>() -> ClientError<I> {
    ClientError::Runtime("this batch is closed: create a new one".into())
}

impl World {
    /// Connects as `c` says, creates a world of `configs` (env i uses `configs[index[i]]`) in
    /// `mode`, and joins it with float64 actions (so that the batch is bit-identical to the
    /// in-process one). `per_step`: request the per-step info signals too. The
    /// configurations are checked as the in-process batch checks them before anything is
    /// sent.
    pub fn create<I>(
        c: &Connect,
        configs: Vec<Config>,
        index: Vec<u32>,
        mode: AutoresetMode,
        per_step: bool,
        check: &mut dyn FnMut() -> Result<(), I>,
    ) -> Result<World, ClientError<I>> {
        c.check_timeout()?;
        if index.is_empty() || index.iter().any(|&i| i as usize >= configs.len()) {
            return Err(ClientError::Value(
                "index: every entry must name one of the configs".into(),
            ));
        }
        // The same checks as in-process (shared shapes), before anything is sent.
        finstab_core::BatchEnv::with_shared_configs(&configs, &index[..1], mode, 1)?;
        let n = index.len();
        let mut stream = Stream::connect(c, check)?;
        let texts: Vec<String> = configs.iter().map(|c| c.to_value().to_string()).collect();
        let ntexts = texts.len();
        let mut settings = HashMap::new();
        settings.insert("config".to_string(), tz::strings(texts, &[ntexts]));
        settings.insert(
            "config_index".to_string(),
            tz::int64s(index.iter().map(|&i| i64::from(i)).collect(), &[n]),
        );
        settings.insert("num_envs".to_string(), tz::int64s(vec![n as i64], &[]));
        settings.insert(
            "autoreset_mode".to_string(),
            tz::strings(vec![mode.name().to_string()], &[1]),
        );
        let name = match stream.call(Req::CreateWorld(CreateWorldRequest { settings }), check)? {
            Resp::CreateWorld(c) => c.world_name,
            _ => return Err(stream.wrong_answer("CreateWorld")),
        };
        // float64 actions, so that a remote batch is bit-identical to the in-process one
        // (the default action spec has only the float32 `action`).
        let join = Req::JoinWorld(JoinWorldRequest {
            world_name: name.clone(),
            settings: [("float64_actions".to_string(), tz::bools(vec![true], &[]))]
                .into_iter()
                .collect(),
        });
        let specs = match stream.call(join, check)? {
            Resp::JoinWorld(j) => j.specs.unwrap_or_default(),
            _ => return Err(stream.wrong_answer("JoinWorld")),
        };
        let uids = Uids::new(&specs)?;
        let requested = uids.requested(per_step, mode == AutoresetMode::SameStep);
        let bounds = finstab_core::observation_bounds(&configs[0]);
        let last = Last::before_reset(n, bounds.0.len());
        Ok(World {
            stream: Some(stream),
            name,
            uids,
            requested,
            configs,
            index,
            mode,
            bounds,
            last,
            started: false,
            address: c.address.clone(),
        })
    }

    fn stream<I>(&mut self) -> Result<&mut Stream, ClientError<I>> {
        self.stream.as_mut().ok_or_else(closed)
    }

    /// The world's name on the server.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The server's address.
    pub fn address(&self) -> &str {
        &self.address
    }

    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.index.len()
    }

    /// The autoreset mode.
    pub fn autoreset_mode(&self) -> AutoresetMode {
        self.mode
    }

    /// The configuration of env `i` (`i` < [`World::num_envs`]).
    pub fn config(&self, i: usize) -> &Config {
        &self.configs[self.index[i] as usize]
    }

    /// Observation bounds `(low, high)`, one value per entry.
    pub fn observation_bounds(&self) -> &(Vec<f32>, Vec<f32>) {
        &self.bounds
    }

    /// The last answer.
    pub fn last(&self) -> &Last {
        &self.last
    }

    /// Whether [`World::close`] was called.
    pub fn closed(&self) -> bool {
        self.stream.is_none()
    }

    /// One Step (actions None: the first step of a sequence), decoded into `last`.
    fn step_world<I>(
        &mut self,
        actions: Option<Vec<f64>>,
        check: &mut dyn FnMut() -> Result<(), I>,
    ) -> Result<(), ClientError<I>> {
        let n = self.num_envs();
        let dims: Vec<usize> = if n == 1 {
            vec![ACT_DIM]
        } else {
            vec![n, ACT_DIM]
        };
        let mut map = HashMap::new();
        if let Some(a) = actions {
            map.insert(self.uids.action_f64, tz::doubles(a, &dims));
        }
        let req = Req::Step(StepRequest {
            actions: map,
            requested_observations: self.requested.clone(),
        });
        let stream = self.stream.as_mut().ok_or_else(closed)?;
        let Resp::Step(s) = stream.call(req, check)? else {
            return Err(stream.wrong_answer("Step"));
        };
        match decode(&s, &self.uids, n, self.bounds.0.len()) {
            Ok(last) => {
                self.last = last;
                Ok(())
            }
            Err(e) => {
                // The world has moved on without this batch seeing where: out of step.
                stream.brake("the server sent a malformed Step answer".into());
                Err(e)
            }
        }
    }

    /// A Reset of the world (the envs selected by `mask`, all if None), then its first
    /// step, as the in-process batch's reset.
    pub fn reset<I>(
        &mut self,
        seeds: &Seeds,
        mask: Option<Vec<bool>>,
        check: &mut dyn FnMut() -> Result<(), I>,
    ) -> Result<(), ClientError<I>> {
        let n = self.num_envs();
        let mut settings = HashMap::new();
        match seeds {
            Seeds::Continue => {}
            Seeds::Base(b) => {
                settings.insert("seed".into(), tz::uint64s(vec![*b], &[]));
            }
            Seeds::PerEnv(v) => {
                if v.len() != n {
                    return Err(ClientError::Value(format!(
                        "seed: expected {n} seeds, got {}",
                        v.len()
                    )));
                }
                let present = v.iter().map(Option::is_some).collect();
                let values = v.iter().map(|x| x.unwrap_or(0)).collect();
                settings.insert("seeds".into(), tz::uint64s(values, &[n]));
                settings.insert("seeds_present".into(), tz::bools(present, &[n]));
            }
        }
        if let Some(m) = mask {
            settings.insert("reset_mask".into(), tz::bools(m, &[n]));
        }
        let stream = self.stream()?;
        match stream.call(Req::Reset(ResetRequest { settings }), check)? {
            Resp::Reset(_) => {}
            _ => return Err(stream.wrong_answer("Reset")),
        }
        self.step_world(None, check)?;
        self.started = true;
        Ok(())
    }

    /// A Step with `actions` (n × 2, row-major), as the in-process batch's step: refused
    /// before the first reset, with non-finite actions, and (the server's 1-env dm_env rule
    /// would reset it) for a 1-env batch in `disabled` mode whose episode ended.
    pub fn step<I>(
        &mut self,
        actions: Vec<f64>,
        check: &mut dyn FnMut() -> Result<(), I>,
    ) -> Result<(), ClientError<I>> {
        check_finite(&actions)?;
        if !self.started {
            return Err(finstab_core::EnvError::NotReset.into());
        }
        if self.num_envs() == 1
            && self.mode == AutoresetMode::Disabled
            && self.last.needs_reset.first() == Some(&true)
        {
            return Err(finstab_core::EnvError::EpisodeEnded { env: 0 }.into());
        }
        self.step_world(Some(actions), check)
    }

    /// Destroys the world and closes the stream; closing twice is fine. It waits at most
    /// [`CLOSE_TIMEOUT`] for the server (closing the stream frees the world anyway); only
    /// an interrupt is returned.
    pub fn close<I>(&mut self, check: &mut dyn FnMut() -> Result<(), I>) -> Result<(), I> {
        if let Some(mut s) = self.stream.take() {
            if s.usable::<I>().is_ok() {
                let req = Req::DestroyWorld(DestroyWorldRequest {
                    world_name: self.name.clone(),
                });
                s.timeout = s.timeout.min(CLOSE_TIMEOUT);
                if let Err(ClientError::Interrupted(i)) = s.call(req, check) {
                    return Err(i);
                }
            }
        }
        Ok(())
    }
}
