//! The network: `RemoteBatch`, a batch run in a world on a finstab server (the same methods
//! as `CoreBatch` for the front ends, answers decoded into the core's own records so that
//! the infos are built by the same encoders), and `Server`, a server run inside this
//! process (the GIL released while it serves).

use std::collections::HashMap;
use std::time::Duration;

use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1};
use pyo3::exceptions::{
    PyConnectionError, PyLookupError, PyNotImplementedError, PyOSError, PyPermissionError,
    PyRuntimeError, PyTimeoutError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use tokio::sync::mpsc;

use finstab_core::{AutoresetMode, Config, EpisodeStats, FieldSink, FieldsMut, StepInfo, ACT_DIM};
use finstab_server::proto::dm_env_rpc::v1::environment_client::EnvironmentClient;
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::tensor::Payload;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::tensor as tz;

use crate::batch::{parse_seeds, ActionArray, PySeeds};
use crate::config::parse_configs;
use crate::guard::Exclusive;
use crate::info::{batch_vector_info, step_info_dict, Source};

/// The exception for a refusal of the server (`google.rpc.Status`) or a transport failure.
fn status_err(code: i32, message: &str) -> PyErr {
    let msg = format!("server: {message}");
    match code {
        3 | 9 | 11 => PyValueError::new_err(msg), // INVALID_ARGUMENT, FAILED_PRECONDITION, OUT_OF_RANGE
        5 => PyLookupError::new_err(msg),         // NOT_FOUND
        7 | 16 => PyPermissionError::new_err(msg), // PERMISSION_DENIED, UNAUTHENTICATED
        8 => PyValueError::new_err(msg),          // RESOURCE_EXHAUSTED: names the limit
        4 => PyTimeoutError::new_err(msg),        // DEADLINE_EXCEEDED
        12 => PyNotImplementedError::new_err(msg), // UNIMPLEMENTED
        14 | 1 => PyConnectionError::new_err(msg), // UNAVAILABLE, CANCELLED
        _ => PyRuntimeError::new_err(msg),
    }
}

/// Most seconds a remote call may wait (`timeout_s`): about 31 years, beyond which
/// `Duration` and the runtime's timers stop being meaningful.
pub(crate) const MAX_TIMEOUT_S: f64 = 1e9;

/// The exception for a status that ended a stream (not an answer of the protocol): the
/// server's own (shutting down, an idle stream dropped, a limit) by its code, and a lost
/// connection (h2 and transport failures, which arrive as UNKNOWN, INTERNAL or CANCELLED)
/// as a `ConnectionError` that says so.
fn stream_ended_err(s: &tonic::Status, address: &str) -> PyErr {
    use tonic::Code as C;
    let msg = s.message();
    match s.code() {
        C::Unknown | C::Internal | C::Cancelled | C::Aborted | C::DataLoss => {
            PyConnectionError::new_err(format!(
                "server: the connection to {address} was lost ({}: {msg})",
                s.code().description()
            ))
        }
        c => status_err(c as i32, msg),
    }
}

/// One stream to a server, driven by a runtime of its own (calls block, with the GIL
/// released by the caller, checking Python's signals every [`SIGNAL_CHECK`]).
///
/// A stream's answers come in the order of its requests, without identifiers: a request
/// whose answer did not arrive (a timeout, an interrupt, a transport failure) leaves the
/// stream out of step, so the stream is then **broken**: every later call is refused with
/// the reason, and the caller closes it (the server frees its worlds). A stream is used only
/// by the process that opened it: after `os.fork()` the child's calls are refused (the
/// connection is the parent's) and the child never touches it, not even to close it.
struct Stream {
    /// None once broken (the connection is dropped at once, so the server frees its worlds).
    io: Option<Io>,
    timeout: Duration,
    address: String,
    pid: u32,
    broken: Option<String>,
    /// The last call was interrupted by a signal (its error is the signal handler's).
    interrupted: bool,
}

/// The connection of a [`Stream`].
struct Io {
    rt: tokio::runtime::Runtime,
    tx: mpsc::Sender<EnvironmentRequest>,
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

/// Longest wait for the server when a batch is closed.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(2);

/// How often a waiting call checks Python's signals (Ctrl-C).
const SIGNAL_CHECK: Duration = Duration::from_millis(100);

/// Waits for `fut` at most `timeout`, checking Python's signals every [`SIGNAL_CHECK`]
/// (from the main thread; elsewhere signals are the main thread's business). `Err(Some)`:
/// a signal handler raised; `Err(None)`: the timeout passed.
fn wait<F: std::future::Future>(
    rt: &tokio::runtime::Runtime,
    timeout: Duration,
    fut: F,
) -> Result<F::Output, Option<PyErr>> {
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
            // While the interpreter finalizes (a batch closed by the garbage collector at
            // exit) there are no signals to check.
            Err(_) => Python::try_attach(|py| py.check_signals())
                .unwrap_or(Ok(()))
                .map_err(Some)?,
        }
    }
}

impl Stream {
    fn connect(
        address: &str,
        token: Option<&str>,
        tls_ca: Option<&str>,
        timeout_s: f64,
    ) -> PyResult<Self> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| PyRuntimeError::new_err(format!("runtime: {e}")))?;
        let timeout = Duration::from_secs_f64(timeout_s);
        let (scheme, host) = match address.strip_prefix("https://") {
            Some(h) => ("https", h),
            None => ("http", address.strip_prefix("http://").unwrap_or(address)),
        };
        let uri = format!("{scheme}://{host}");
        let mut ep = tonic::transport::Endpoint::from_shared(uri.clone())
            .map_err(|e| {
                PyValueError::new_err(format!("address: {address:?} is not HOST:PORT ({e})"))
            })?
            .connect_timeout(timeout)
            .tcp_nodelay(true)
            .initial_stream_window_size(finstab_server::serve::STREAM_WINDOW_BYTES)
            .initial_connection_window_size(finstab_server::serve::CONNECTION_WINDOW_BYTES);
        if scheme == "https" {
            let mut tls = tonic::transport::ClientTlsConfig::new();
            if let Some(ca) = tls_ca {
                let pem = std::fs::read(ca)
                    .map_err(|e| PyOSError::new_err(format!("tls_ca: {ca}: {e}")))?;
                tls = tls.ca_certificate(tonic::transport::Certificate::from_pem(pem));
            }
            let domain = host.rsplit_once(':').map_or(host, |(h, _)| h);
            tls = tls.domain_name(domain.to_string());
            ep = ep
                .tls_config(tls)
                .map_err(|e| PyValueError::new_err(format!("tls_ca: {e}")))?;
        }
        let token = match token {
            Some(t) => Some(
                format!("Bearer {t}")
                    .parse::<tonic::metadata::MetadataValue<_>>()
                    .map_err(|_| {
                        PyValueError::new_err(
                            "token: not printable ASCII (gRPC metadata carries visible ASCII only)",
                        )
                    })?,
            ),
            None => None,
        };
        let timed_out = || {
            PyTimeoutError::new_err(format!("server: no answer from {address} in {timeout_s} s"))
        };
        let (tx, rx) = wait(&rt, timeout, async {
            let channel = ep.connect().await.map_err(|e| {
                PyConnectionError::new_err(format!(
                    "address: cannot connect to {address} ({})",
                    chain(&e)
                ))
            })?;
            let mut client = EnvironmentClient::new(channel)
                .max_decoding_message_size(usize::MAX)
                .max_encoding_message_size(usize::MAX);
            let (tx, rx) = mpsc::channel::<EnvironmentRequest>(4);
            let mut req = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
            if let Some(t) = token {
                req.metadata_mut().insert("authorization", t);
            }
            let resp = client
                .process(req)
                .await
                .map_err(|s| stream_ended_err(&s, address))?;
            Ok::<_, PyErr>((tx, resp.into_inner()))
        })
        .map_err(|e| e.unwrap_or_else(timed_out))??;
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
    fn brake(&mut self, why: String) {
        self.broken = Some(why);
        self.io = None;
    }

    /// Whether the stream may still be used from this process (its reason if not).
    fn usable(&self) -> PyResult<()> {
        if std::process::id() != self.pid {
            return Err(PyRuntimeError::new_err(format!(
                "server: this batch's connection to {} belongs to process {} (it was created \
                 before os.fork()): a forked child cannot use it; create a new env in the child",
                self.address, self.pid
            )));
        }
        match &self.broken {
            Some(why) => Err(PyConnectionError::new_err(format!(
                "server: this batch's stream to {} is closed: {why}; create a new batch",
                self.address
            ))),
            None => Ok(()),
        }
    }

    /// Sends one request and waits for its answer. A failure other than the server's
    /// answer to the request (an error status in the stream, which keeps it in step)
    /// breaks the stream (see [`Stream`]).
    fn call(&mut self, payload: Req) -> PyResult<Resp> {
        self.usable()?;
        let timeout = self.timeout;
        let Some(Io { rt, tx, rx }) = self.io.as_mut() else {
            return Err(PyConnectionError::new_err("server: the stream is closed"));
        };
        // Broken until the answer arrives: a call cut short in any way (a panic included)
        // leaves the stream refused, never reused out of step.
        self.broken = Some("a call did not complete".into());
        self.interrupted = false;
        let address = self.address.clone();
        let secs = timeout.as_secs_f64();
        let r = wait(rt, timeout, async {
            tx.send(EnvironmentRequest {
                payload: Some(payload),
            })
            .await
            .map_err(|_| {
                (
                    PyConnectionError::new_err(format!(
                        "server: the stream to {address} is closed"
                    )),
                    "the server closed it".to_string(),
                )
            })?;
            match rx.message().await {
                Err(s) => Err((
                    stream_ended_err(&s, &address),
                    format!("it ended: {}", s.message()),
                )),
                Ok(None) => Err((
                    PyConnectionError::new_err(format!("server: the stream to {address} ended")),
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
                return Err(interrupt);
            }
            Err(None) => {
                self.brake(format!(
                    "no answer came in {secs} s (timeout_s): the request may have been carried \
                     out, and a late answer would be taken for the next one's"
                ));
                return Err(PyTimeoutError::new_err(format!(
                    "server: no answer from {address} in {secs} s (timeout_s); the batch's \
                     stream is out of step, so it is closed and its world freed: create a new \
                     batch"
                )));
            }
        };
        match answer.payload {
            Some(Resp::Error(s)) => Err(status_err(s.code, &s.message)),
            Some(p) => Ok(p),
            None => {
                self.brake("the server sent an empty answer".into());
                Err(PyRuntimeError::new_err("server: an empty answer"))
            }
        }
    }

    /// Marks the stream broken by an answer of the wrong kind (a protocol violation).
    fn wrong_answer(&mut self, want: &str) -> PyErr {
        self.brake(format!(
            "the server sent an answer that is not a {want} answer"
        ));
        PyRuntimeError::new_err(format!("server: not a {want} answer"))
    }
}

/// An error with its sources, `a: b: c` (tonic's transport errors say only "transport
/// error" on their own).
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(x) = src {
        s.push_str(": ");
        s.push_str(&x.to_string());
        src = x.source();
    }
    s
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
    fn new(specs: &ActionObservationSpecs) -> PyResult<Self> {
        let obs: HashMap<&str, u64> = specs
            .observations
            .iter()
            .map(|(&u, s)| (s.name.as_str(), u))
            .collect();
        let get = |name: &str| -> PyResult<u64> {
            obs.get(name).copied().ok_or_else(|| {
                PyRuntimeError::new_err(format!(
                    "server: it serves no observation {name:?} (another finstab version?)"
                ))
            })
        };
        let fields = |prefix: &str, names: &[&str]| -> PyResult<Vec<u64>> {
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
                PyRuntimeError::new_err(
                    "server: its action spec has no \"action_f64\" although this client \
                     joined with float64_actions = true (another finstab version?)",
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

    /// What to request: everything a `CoreBatch` answers (`per_step`: the per-step info
    /// signals too; `finals`: the final observations and infos, which only `same_step`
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

fn fill<T: FieldsMut>(r: &mut T, cols: &[Option<Col<'_>>], row: usize) -> PyResult<()> {
    let mut s = Rows {
        cols,
        k: 0,
        row,
        bad: None,
    };
    r.visit_mut(&mut s);
    match s.bad {
        Some(k) => Err(PyRuntimeError::new_err(format!(
            "server: a malformed answer (field {k} of a record)"
        ))),
        None => Ok(()),
    }
}

/// The last answer of the world, as a `BatchEnv` would hold it.
#[derive(Default)]
struct Last {
    obs: Vec<f32>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    was_reset: Vec<bool>,
    needs_reset: Vec<bool>,
    infos: Vec<StepInfo>,
    finals: Vec<Option<(Vec<f32>, StepInfo)>>,
    n: usize,
}

impl Last {
    /// The answer of a batch that has not been reset: zeros, as the in-process batch has.
    fn before_reset(n: usize, obs_dim: usize) -> Self {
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

impl Source for Last {
    fn num_envs(&self) -> usize {
        self.n
    }
    fn info(&self, i: usize) -> StepInfo {
        self.infos[i]
    }
    fn final_step(&self, i: usize) -> Option<(&[f32], &StepInfo)> {
        self.finals[i].as_ref().map(|(o, f)| (&o[..], f))
    }
    fn has_episode(&self, i: usize) -> bool {
        self.infos[i].episode.is_some()
    }
}

fn decode(s: &StepResponse, u: &Uids, n: usize, obs_dim: usize) -> PyResult<Last> {
    let o = &s.observations;
    let bad = |what: &str| PyRuntimeError::new_err(format!("server: a malformed answer ({what})"));
    let floats = |uid: u64, w: usize, what: &str| -> PyResult<Vec<f32>> {
        match o.get(&uid).and_then(|t| t.payload.as_ref()) {
            Some(Payload::Floats(a)) if a.array.len() == n * w => Ok(a.array.clone()),
            _ => Err(bad(what)),
        }
    };
    let bools = |uid: u64, what: &str| -> PyResult<Vec<bool>> {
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

/// The state of a [`RemoteBatch`] (the logic of its methods).
pub(crate) struct Remote {
    stream: Option<Stream>,
    world: String,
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
    num_threads: usize,
    address: String,
}

fn closed_err() -> PyErr {
    PyRuntimeError::new_err("this batch is closed: create a new one")
}

fn not_served(what: &str) -> PyErr {
    PyNotImplementedError::new_err(format!(
        "{what}: not available on a batch that runs on a server (the protocol carries \
         actions and observations only); run the env in-process for it"
    ))
}

impl Remote {
    fn stream(&mut self) -> PyResult<&mut Stream> {
        self.stream.as_mut().ok_or_else(closed_err)
    }

    fn n(&self) -> usize {
        self.index.len()
    }

    /// One Step (actions None: the first step of a sequence), decoded into `last`.
    fn step_world(&mut self, py: Python<'_>, actions: Option<Vec<f64>>) -> PyResult<()> {
        let n = self.n();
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
        let stream = self.stream.as_mut().ok_or_else(closed_err)?;
        let resp = py.detach(|| stream.call(req))?;
        let Resp::Step(s) = resp else {
            return Err(stream.wrong_answer("Step"));
        };
        let (uids, obs_dim) = (&self.uids, self.bounds.0.len());
        match py.detach(|| decode(&s, uids, n, obs_dim)) {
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

    fn obs_array<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let a = Array2::from_shape_vec((self.n(), self.bounds.0.len()), self.last.obs.clone())
            .map_err(|e| PyRuntimeError::new_err(format!("observation: {e}")))?;
        Ok(a.into_pyarray(py))
    }

    /// Refuses a step the in-process batch would refuse: before the first reset, and (the
    /// server's 1-env dm_env rule would reset it) a 1-env batch in `disabled` mode whose
    /// episode ended.
    fn check_steppable(&self) -> PyResult<()> {
        if !self.started {
            return Err(crate::guard::env_err(finstab_core::EnvError::NotReset));
        }
        if self.n() == 1
            && self.mode == AutoresetMode::Disabled
            && self.last.needs_reset.first() == Some(&true)
        {
            return Err(crate::guard::env_err(
                finstab_core::EnvError::EpisodeEnded { env: 0 },
            ));
        }
        Ok(())
    }

    fn check_index(&self, i: usize) -> PyResult<()> {
        let n = self.n();
        if i >= n {
            return Err(PyValueError::new_err(format!(
                "index: {i} is out of range for {n} envs"
            )));
        }
        Ok(())
    }
}

/// Refuses non-finite actions here, with the core's own error (the state stays unchanged,
/// nothing is sent).
fn check_finite(a: &[f64]) -> PyResult<()> {
    match a.iter().position(|x| !x.is_finite()) {
        Some(k) => Err(crate::guard::env_err(
            finstab_core::EnvError::NonFiniteAction {
                env: k / ACT_DIM,
                index: k % ACT_DIM,
                value: a[k],
            },
        )),
        None => Ok(()),
    }
}

/// Reset's seed settings for `seed` (read as `CoreBatch.reset` reads it).
fn seeds_settings(seed: Option<&Bound<'_, PyAny>>, n: usize) -> PyResult<HashMap<String, Tensor>> {
    let mut s = HashMap::new();
    match parse_seeds(seed)? {
        PySeeds::Continue => {}
        PySeeds::Base(b) => {
            s.insert("seed".into(), tz::uint64s(vec![b], &[]));
        }
        PySeeds::PerEnv(v) => {
            if v.len() != n {
                return Err(PyValueError::new_err(format!(
                    "seed: expected {n} seeds, got {}",
                    v.len()
                )));
            }
            let present = v.iter().map(Option::is_some).collect();
            let values = v.iter().map(|x| x.unwrap_or(0)).collect();
            s.insert("seeds".into(), tz::uint64s(values, &[n]));
            s.insert("seeds_present".into(), tz::bools(present, &[n]));
        }
    }
    Ok(s)
}

impl Remote {
    /// Connects to the server at `address` (`HOST:PORT`, or `https://HOST:PORT` for TLS
    /// with the CA certificate file `tls_ca`), creates a world of the configurations
    /// `configs` (JSON texts; env i uses `configs[index[i]]`) in `autoreset_mode` and joins
    /// it. `token`: the server's token. `per_step`: request the per-step info signals too.
    /// `timeout_s`: how long to wait for an answer.
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        address: &str,
        configs: Vec<String>,
        autoreset_mode: &str,
        index: Option<PyReadonlyArray1<'_, u32>>,
        token: Option<String>,
        per_step: bool,
        num_threads: usize,
        tls_ca: Option<String>,
        timeout_s: f64,
    ) -> PyResult<Self> {
        let mode = AutoresetMode::parse(autoreset_mode).map_err(crate::guard::env_err)?;
        if !(timeout_s.is_finite() && timeout_s > 0.0 && timeout_s <= MAX_TIMEOUT_S) {
            return Err(PyValueError::new_err(format!(
                "timeout_s: {timeout_s} is not a number of seconds in (0, {MAX_TIMEOUT_S:e}]"
            )));
        }
        let index: Vec<u32> = match index {
            Some(ix) => ix.as_array().iter().copied().collect(),
            None => (0..configs.len() as u32).collect(),
        };
        let cfgs = parse_configs(&configs)?;
        if index.is_empty() || index.iter().any(|&i| i as usize >= cfgs.len()) {
            return Err(PyValueError::new_err(
                "index: every entry must name one of the configs",
            ));
        }
        // The same checks as in-process (shared shapes), before anything is sent.
        finstab_core::BatchEnv::with_shared_configs(&cfgs, &index[..1], mode, 1)
            .map_err(crate::guard::env_err)?;
        let n = index.len();
        let mut stream =
            py.detach(|| Stream::connect(address, token.as_deref(), tls_ca.as_deref(), timeout_s))?;
        let texts: Vec<String> = cfgs.iter().map(|c| c.to_value().to_string()).collect();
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
        let world =
            match py.detach(|| stream.call(Req::CreateWorld(CreateWorldRequest { settings })))? {
                Resp::CreateWorld(c) => c.world_name,
                _ => return Err(stream.wrong_answer("CreateWorld")),
            };
        // float64 actions, so that a remote batch is bit-identical to the in-process one
        // (the default action spec has only the float32 `action`).
        let join = Req::JoinWorld(JoinWorldRequest {
            world_name: world.clone(),
            settings: [("float64_actions".to_string(), tz::bools(vec![true], &[]))]
                .into_iter()
                .collect(),
        });
        let specs = match py.detach(|| stream.call(join))? {
            Resp::JoinWorld(j) => j.specs.unwrap_or_default(),
            _ => return Err(stream.wrong_answer("JoinWorld")),
        };
        let uids = Uids::new(&specs)?;
        let requested = uids.requested(per_step, mode == AutoresetMode::SameStep);
        let bounds = finstab_core::observation_bounds(&cfgs[0]);
        let last = Last::before_reset(n, bounds.0.len());
        Ok(Remote {
            stream: Some(stream),
            world,
            uids,
            requested,
            configs: cfgs,
            index,
            mode,
            bounds,
            last,
            started: false,
            num_threads,
            address: address.to_string(),
        })
    }

    /// The world's name on the server.
    fn world_name(&self) -> &str {
        &self.world
    }

    /// The server's address.
    fn address(&self) -> &str {
        &self.address
    }

    /// Number of envs.
    fn num_envs(&self) -> usize {
        self.n()
    }

    /// Truncation length, steps.
    fn max_episode_steps(&self) -> u64 {
        self.configs[0].episode_steps()
    }

    /// The autoreset mode.
    fn autoreset_mode(&self) -> &'static str {
        self.mode.name()
    }

    /// Worker threads asked for (the server decides: its `threads` setting).
    fn num_threads(&self) -> usize {
        self.num_threads
    }

    /// Records the threads asked for (no effect: the server decides).
    fn set_num_threads(&mut self, n: &Bound<'_, PyAny>) -> PyResult<()> {
        self.num_threads =
            crate::batch::int_arg(n, "num_threads", 0, finstab_core::MAX_THREADS as i128)? as usize;
        Ok(())
    }

    /// Whether `close` was called.
    fn closed(&self) -> bool {
        self.stream.is_none()
    }

    /// Destroys the world and closes the stream; closing twice is fine. It waits at most
    /// [`CLOSE_TIMEOUT`] for the server (closing the stream frees the world anyway); only
    /// an interrupt (Ctrl-C) is raised.
    fn close(&mut self, py: Python<'_>) -> PyResult<()> {
        if let Some(mut s) = self.stream.take() {
            if s.usable().is_ok() {
                let req = Req::DestroyWorld(DestroyWorldRequest {
                    world_name: self.world.clone(),
                });
                s.timeout = s.timeout.min(CLOSE_TIMEOUT);
                // Only an interrupt is raised (told apart without touching the error: close
                // also runs while the interpreter finalizes).
                if let Err(e) = py.detach(|| s.call(req)) {
                    if s.interrupted {
                        return Err(e);
                    }
                }
            }
        }
        Ok(())
    }

    /// `(low, high)` bounds of one observation, float32.
    #[allow(clippy::type_complexity)]
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        (
            PyArray1::from_slice(py, &self.bounds.0),
            PyArray1::from_slice(py, &self.bounds.1),
        )
    }

    /// The complete configuration of env `index` as JSON text.
    fn config_json(&self, index: usize) -> PyResult<String> {
        self.check_index(index)?;
        Ok(self.configs[self.index[index] as usize]
            .to_value()
            .to_string())
    }

    /// As `CoreBatch.reset`: a Reset of the world, then its first step.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<&Bound<'py, PyAny>>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.n();
        let mut settings = seeds_settings(seed, n)?;
        if let Some(m) = mask {
            let m: Vec<bool> = m.as_array().iter().copied().collect();
            settings.insert("reset_mask".into(), tz::bools(m, &[n]));
        }
        let stream = self.stream()?;
        match py.detach(|| stream.call(Req::Reset(ResetRequest { settings })))? {
            Resp::Reset(_) => {}
            _ => return Err(stream.wrong_answer("Reset")),
        }
        self.step_world(py, None)?;
        self.started = true;
        self.obs_array(py)
    }

    /// As `CoreBatch.step`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: ActionArray<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let n = self.n();
        let a = actions.values(&[n, ACT_DIM], "actions")?;
        check_finite(&a)?;
        self.check_steppable()?;
        self.step_world(py, Some(a))?;
        let l = &self.last;
        Ok((
            self.obs_array(py)?,
            Array1::from(l.reward.clone()).into_pyarray(py),
            Array1::from(l.terminated.clone()).into_pyarray(py),
            Array1::from(l.truncated.clone()).into_pyarray(py),
        ))
    }

    /// As `CoreBatch.step_single`.
    #[allow(clippy::type_complexity)]
    fn step_single<'py>(
        &mut self,
        py: Python<'py>,
        action: ActionArray<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        if self.n() != 1 {
            return Err(PyValueError::new_err(
                "step_single: the batch has more than one env",
            ));
        }
        let a = action.values(&[ACT_DIM], "action")?;
        check_finite(&a)?;
        self.check_steppable()?;
        self.step_world(py, Some(a))?;
        let l = &self.last;
        Ok((
            PyArray1::from_slice(py, &l.obs),
            l.reward[0],
            l.terminated[0],
            l.truncated[0],
            step_info_dict(py, &l.infos[0])?,
        ))
    }

    /// As `CoreBatch.was_reset`.
    fn was_reset<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        PyArray1::from_slice(py, &self.last.was_reset)
    }

    /// As `CoreBatch.needs_reset`.
    fn needs_reset<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        PyArray1::from_slice(py, &self.last.needs_reset)
    }

    /// As `CoreBatch.env_info`.
    fn env_info<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        self.check_index(index)?;
        step_info_dict(py, &self.last.infos[index])
    }

    /// As `CoreBatch.env_final`.
    #[allow(clippy::type_complexity)]
    fn env_final<'py>(
        &self,
        py: Python<'py>,
        index: usize,
    ) -> PyResult<Option<(Bound<'py, PyArray1<f32>>, Bound<'py, PyDict>)>> {
        self.check_index(index)?;
        match self.last.final_step(index) {
            Some((o, info)) => Ok(Some((
                PyArray1::from_slice(py, o),
                step_info_dict(py, info)?,
            ))),
            None => Ok(None),
        }
    }

    /// As `CoreBatch.vector_info`.
    fn vector_info<'py>(
        &mut self,
        py: Python<'py>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
        per_step: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let sel: Option<Vec<bool>> = mask.map(|m| m.as_array().iter().copied().collect());
        batch_vector_info(py, &self.last, sel.as_deref(), per_step)
    }

    /// Not served.
    fn render(
        &self,
        indices: Option<Vec<usize>>,
        width: Option<u32>,
        height: Option<u32>,
    ) -> PyResult<()> {
        let _ = (indices, width, height);
        Err(not_served("render"))
    }

    /// Not served.
    fn episode_params(&self, index: usize) -> PyResult<()> {
        let _ = index;
        Err(not_served("episode_params"))
    }

    /// Not served.
    fn encounter(&self, index: usize) -> PyResult<()> {
        let _ = index;
        Err(not_served("encounter"))
    }

    /// Not served.
    fn get_state(&self) -> PyResult<()> {
        Err(not_served("get_state"))
    }

    /// Not served.
    fn set_state(&self, state: &Bound<'_, PyAny>) -> PyResult<()> {
        let _ = state;
        Err(not_served("set_state"))
    }

    /// Not served (a copy would need the world's state).
    fn __copy__(&self) -> PyResult<()> {
        Err(not_served("copy"))
    }

    /// Not served.
    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> PyResult<()> {
        Err(not_served("deepcopy"))
    }
}

/// A batch run in a world on a finstab server: the methods of `CoreBatch` that the front
/// ends use, with the same results bit for bit. Snapshots, rendering, `episode_params`
/// and `encounter` are not served (NotImplementedError). One thread at a time: a call made
/// while another thread's call runs is refused, naming the front end (`owner`).
#[pyclass(module = "finstab._core", frozen)]
pub(crate) struct RemoteBatch {
    state: Exclusive<Remote>,
}

#[pymethods]
impl RemoteBatch {
    /// Connects to the server at `address` (`HOST:PORT`, or `https://HOST:PORT` for TLS
    /// with the CA certificate file `tls_ca`), creates a world of the configurations
    /// `configs` (JSON texts; env i uses `configs[index[i]]`) in `autoreset_mode` and joins
    /// it. `token`: the server's token. `per_step`: request the per-step info signals too.
    /// `timeout_s`: how long to wait for an answer, s (0 < `timeout_s` ≤ 1e9). `owner`: the
    /// class the user sees, named in the error of a concurrent use.
    #[new]
    #[pyo3(signature = (address, configs, autoreset_mode="next_step", index=None, token=None, per_step=true, num_threads=0, tls_ca=None, timeout_s=60.0, *, owner="RemoteBatch"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        address: &str,
        configs: Vec<String>,
        autoreset_mode: &str,
        index: Option<PyReadonlyArray1<'_, u32>>,
        token: Option<String>,
        per_step: bool,
        num_threads: usize,
        tls_ca: Option<String>,
        timeout_s: f64,
        owner: &str,
    ) -> PyResult<Self> {
        let r = Remote::new(
            py,
            address,
            configs,
            autoreset_mode,
            index,
            token,
            per_step,
            num_threads,
            tls_ca,
            timeout_s,
        )?;
        Ok(RemoteBatch {
            state: Exclusive::new(owner, "env", r),
        })
    }

    /// The world's name on the server.
    #[getter]
    fn world_name(&self) -> PyResult<String> {
        Ok(self.state.lock()?.world_name().to_string())
    }

    /// The server's address.
    #[getter]
    fn address(&self) -> PyResult<String> {
        Ok(self.state.lock()?.address().to_string())
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        Ok(self.state.lock()?.num_envs())
    }

    /// Truncation length, steps.
    #[getter]
    fn max_episode_steps(&self) -> PyResult<u64> {
        Ok(self.state.lock()?.max_episode_steps())
    }

    /// The autoreset mode.
    #[getter]
    fn autoreset_mode(&self) -> PyResult<&'static str> {
        Ok(self.state.lock()?.autoreset_mode())
    }

    /// Worker threads asked for (the server decides: its `threads` setting).
    #[getter]
    fn num_threads(&self) -> PyResult<usize> {
        Ok(self.state.lock()?.num_threads())
    }

    /// Records the threads asked for (no effect: the server decides).
    #[setter]
    fn set_num_threads(&self, n: &Bound<'_, PyAny>) -> PyResult<()> {
        self.state.lock()?.set_num_threads(n)
    }

    /// Whether `close` was called.
    #[getter]
    fn closed(&self) -> PyResult<bool> {
        Ok(self.state.lock()?.closed())
    }

    /// Destroys the world and closes the stream; closing twice is fine (see `Remote::close`).
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        self.state.lock()?.close(py)
    }

    /// `(low, high)` bounds of one observation, float32.
    #[allow(clippy::type_complexity)]
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>)> {
        Ok(self.state.lock()?.observation_bounds(py))
    }

    /// The complete configuration of env `index` as JSON text.
    fn config_json(&self, index: usize) -> PyResult<String> {
        self.state.lock()?.config_json(index)
    }

    /// As `CoreBatch.reset`: a Reset of the world, then its first step.
    #[pyo3(signature = (seed=None, mask=None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<&Bound<'py, PyAny>>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        self.state.lock()?.reset(py, seed, mask)
    }

    /// As `CoreBatch.step`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: ActionArray<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        self.state.lock()?.step(py, actions)
    }

    /// As `CoreBatch.step_single`.
    #[allow(clippy::type_complexity)]
    fn step_single<'py>(
        &self,
        py: Python<'py>,
        action: ActionArray<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        self.state.lock()?.step_single(py, action)
    }

    /// As `CoreBatch.was_reset`.
    fn was_reset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        Ok(self.state.lock()?.was_reset(py))
    }

    /// As `CoreBatch.needs_reset`.
    fn needs_reset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        Ok(self.state.lock()?.needs_reset(py))
    }

    /// As `CoreBatch.env_info`.
    fn env_info<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        self.state.lock()?.env_info(py, index)
    }

    /// As `CoreBatch.env_final`.
    #[allow(clippy::type_complexity)]
    fn env_final<'py>(
        &self,
        py: Python<'py>,
        index: usize,
    ) -> PyResult<Option<(Bound<'py, PyArray1<f32>>, Bound<'py, PyDict>)>> {
        self.state.lock()?.env_final(py, index)
    }

    /// As `CoreBatch.vector_info`.
    #[pyo3(signature = (mask=None, per_step=true))]
    fn vector_info<'py>(
        &self,
        py: Python<'py>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
        per_step: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.state.lock()?.vector_info(py, mask, per_step)
    }

    /// Not served.
    #[pyo3(signature = (indices=None, width=None, height=None))]
    fn render(
        &self,
        indices: Option<Vec<usize>>,
        width: Option<u32>,
        height: Option<u32>,
    ) -> PyResult<()> {
        self.state.lock()?.render(indices, width, height)
    }

    /// Not served.
    fn episode_params(&self, index: usize) -> PyResult<()> {
        self.state.lock()?.episode_params(index)
    }

    /// Not served.
    fn encounter(&self, index: usize) -> PyResult<()> {
        self.state.lock()?.encounter(index)
    }

    /// Not served.
    fn get_state(&self) -> PyResult<()> {
        self.state.lock()?.get_state()
    }

    /// Not served.
    fn set_state(&self, state: &Bound<'_, PyAny>) -> PyResult<()> {
        self.state.lock()?.set_state(state)
    }

    /// Not served (a copy would need the world's state).
    fn __copy__(&self) -> PyResult<()> {
        self.state.lock()?.__copy__()
    }

    /// Not served.
    fn __deepcopy__(&self, memo: &Bound<'_, PyAny>) -> PyResult<()> {
        self.state.lock()?.__deepcopy__(memo)
    }
}

/// A finstab server running inside this process (`python -m finstab serve`, and the
/// tests): it serves on threads of its own; `serve_forever` waits with the GIL released.
#[pyclass(module = "finstab._core")]
pub(crate) struct Server {
    running: Option<finstab_server::Running>,
    /// The process that started it (after `os.fork()` the child has no serving thread).
    pid: u32,
}

impl Drop for Server {
    fn drop(&mut self) {
        if std::process::id() != self.pid {
            // A forked child: the serving thread and its sockets are the parent's; joining
            // a thread that is not in this process would hang.
            std::mem::forget(self.running.take());
        }
    }
}

impl Server {
    fn in_this_process(&self) -> PyResult<()> {
        if std::process::id() != self.pid {
            return Err(PyRuntimeError::new_err(format!(
                "this server runs in process {} (it was started before os.fork()): a forked \
                 child cannot use or stop it",
                self.pid
            )));
        }
        Ok(())
    }
}

fn server_err(e: finstab_server::ServerError) -> PyErr {
    use finstab_server::ServerError as E;
    let msg = e.to_string();
    match e {
        E::Invalid { .. } => PyValueError::new_err(msg),
        E::Bind { .. } | E::File { .. } => PyOSError::new_err(msg),
        E::Transport(_) => PyRuntimeError::new_err(msg),
    }
}

#[pymethods]
impl Server {
    /// Starts a server (the settings are `ServerConfig`'s fields; None = its default) and
    /// returns once it listens.
    #[new]
    #[pyo3(signature = (address=None, token_file=None, max_envs=None, max_worlds_per_connection=None, max_worlds=None, max_envs_total=None, max_message_bytes=None, max_config_bytes=None, max_in_flight=None, max_queued_answer_bytes=None, max_streams=None, idle_timeout_s=None, max_concurrent_builds=None, max_queued_builds=None, build_timeout_s=None, threads=None, tls_cert=None, tls_key=None, test_hooks=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        address: Option<String>,
        token_file: Option<std::path::PathBuf>,
        max_envs: Option<&Bound<'_, PyAny>>,
        max_worlds_per_connection: Option<&Bound<'_, PyAny>>,
        max_worlds: Option<&Bound<'_, PyAny>>,
        max_envs_total: Option<&Bound<'_, PyAny>>,
        max_message_bytes: Option<&Bound<'_, PyAny>>,
        max_config_bytes: Option<&Bound<'_, PyAny>>,
        max_in_flight: Option<&Bound<'_, PyAny>>,
        max_queued_answer_bytes: Option<&Bound<'_, PyAny>>,
        max_streams: Option<&Bound<'_, PyAny>>,
        idle_timeout_s: Option<&Bound<'_, PyAny>>,
        max_concurrent_builds: Option<&Bound<'_, PyAny>>,
        max_queued_builds: Option<&Bound<'_, PyAny>>,
        build_timeout_s: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
        tls_cert: Option<std::path::PathBuf>,
        tls_key: Option<std::path::PathBuf>,
        test_hooks: bool,
    ) -> PyResult<Self> {
        let d = finstab_server::ServerConfig::default();
        // Each number is read naming its keyword; the ranges are the server's own checks
        // (which name the command-line flag).
        let count = |v: Option<&Bound<'_, PyAny>>, name: &str, default: usize| -> PyResult<usize> {
            match v {
                None => Ok(default),
                Some(v) => {
                    Ok(crate::batch::int_arg(v, name, 0, i128::from(u32::MAX) << 16)? as usize)
                }
            }
        };
        let seconds = |v: Option<&Bound<'_, PyAny>>, name: &str, default: f64| -> PyResult<f64> {
            match v {
                None => Ok(default),
                Some(v) if v.is_instance_of::<pyo3::types::PyBool>() => {
                    Err(pyo3::exceptions::PyTypeError::new_err(format!(
                        "{name}: expected seconds, got a bool"
                    )))
                }
                Some(v) => v.extract::<f64>().map_err(|_| {
                    pyo3::exceptions::PyTypeError::new_err(format!(
                        "{name}: expected a number of seconds, got {}",
                        v.get_type()
                            .name()
                            .map(|n| n.to_string())
                            .unwrap_or_default()
                    ))
                }),
            }
        };
        let cfg = finstab_server::ServerConfig {
            address: address.unwrap_or(d.address),
            token_file,
            max_envs: count(max_envs, "max_envs", d.max_envs)?,
            max_worlds_per_connection: count(
                max_worlds_per_connection,
                "max_worlds_per_connection",
                d.max_worlds_per_connection,
            )?,
            max_worlds: count(max_worlds, "max_worlds", d.max_worlds)?,
            max_envs_total: count(max_envs_total, "max_envs_total", d.max_envs_total)?,
            max_message_bytes: count(max_message_bytes, "max_message_bytes", d.max_message_bytes)?,
            max_config_bytes: count(max_config_bytes, "max_config_bytes", d.max_config_bytes)?,
            max_in_flight: count(max_in_flight, "max_in_flight", d.max_in_flight)?,
            max_queued_answer_bytes: count(
                max_queued_answer_bytes,
                "max_queued_answer_bytes",
                d.max_queued_answer_bytes,
            )?,
            max_streams: count(max_streams, "max_streams", d.max_streams)?,
            idle_timeout_s: seconds(idle_timeout_s, "idle_timeout_s", d.idle_timeout_s)?,
            max_concurrent_builds: count(
                max_concurrent_builds,
                "max_concurrent_builds",
                d.max_concurrent_builds,
            )?,
            max_queued_builds: count(max_queued_builds, "max_queued_builds", d.max_queued_builds)?,
            build_timeout_s: seconds(build_timeout_s, "build_timeout_s", d.build_timeout_s)?,
            threads: count(threads, "threads", d.threads)?,
            tls_cert,
            tls_key,
            test_hooks,
        };
        let running = py
            .detach(|| finstab_server::start(cfg))
            .map_err(server_err)?;
        Ok(Server {
            running: Some(running),
            pid: std::process::id(),
        })
    }

    /// The address it listens on, as HOST:PORT (with port 0 asked, the port it got).
    #[getter]
    fn address(&self) -> PyResult<String> {
        self.running
            .as_ref()
            .map(|r| r.local_addr.to_string())
            .ok_or_else(|| PyRuntimeError::new_err("the server is shut down"))
    }

    /// Counts: worlds, envs, connections (streams open), unauthenticated (streams refused
    /// for their token), streams_refused (at `max_streams`).
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self
            .running
            .as_ref()
            .ok_or_else(|| PyRuntimeError::new_err("the server is shut down"))?
            .stats();
        let d = PyDict::new(py);
        d.set_item("worlds", s.worlds)?;
        d.set_item("envs", s.envs)?;
        d.set_item("connections", s.connections)?;
        d.set_item("unauthenticated", s.unauthenticated)?;
        d.set_item("streams_refused", s.streams_refused)?;
        Ok(d)
    }

    /// Whether it serves.
    #[getter]
    fn serving(&self) -> bool {
        self.running.as_ref().is_some_and(|r| r.is_serving())
    }

    /// Stops it gracefully (open streams end, worlds are freed); twice is fine.
    fn shutdown(&mut self, py: Python<'_>) -> PyResult<()> {
        self.in_this_process()?;
        match self.running.take() {
            Some(mut r) => py.detach(|| r.shutdown()).map_err(server_err),
            None => Ok(()),
        }
    }

    /// Serves until a signal (Ctrl-C → KeyboardInterrupt, or whatever a Python signal
    /// handler raises), then shuts down and re-raises it. The GIL is released in between
    /// the signal checks (every 50 ms).
    fn serve_forever(&mut self, py: Python<'_>) -> PyResult<()> {
        loop {
            let serving = self.serving();
            if !serving {
                return self.shutdown(py);
            }
            py.detach(|| std::thread::sleep(Duration::from_millis(50)));
            if let Err(e) = py.check_signals() {
                self.shutdown(py)?;
                return Err(e);
            }
        }
    }

    /// The server itself (`with Server(...) as s:`).
    fn __enter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    /// Shuts the server down at the end of a `with` block.
    fn __exit__(
        &mut self,
        py: Python<'_>,
        _t: &Bound<'_, PyAny>,
        _v: &Bound<'_, PyAny>,
        _tb: &Bound<'_, PyAny>,
    ) -> PyResult<bool> {
        self.shutdown(py)?;
        Ok(false)
    }
}
