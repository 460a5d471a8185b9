//! What the server's integration tests share: a server on loopback, and a client that sends
//! raw request bytes (well-formed or not) on one stream of the server's own client
//! ([`finstab_server::client`]) and reads the answers, every wait bounded.
#![allow(dead_code)]

use std::collections::HashMap;
use std::time::{Duration, Instant};

use bytes::Bytes;
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::{Running, ServerConfig};
use tokio::sync::mpsc;
use tonic::Status;

/// The machine, as the tests of one binary share it: the tests that measure time or load both
/// cores (the stall guard, the fuzz smoke) hold it alone, every other test holds it shared, so
/// that a timed test never runs beside a load and the light ones still run side by side.
static MACHINE: std::sync::LazyLock<tokio::sync::RwLock<()>> =
    std::sync::LazyLock::new(|| tokio::sync::RwLock::new(()));

/// Waits until no other test runs and holds the machine until the guard drops.
pub async fn alone() -> tokio::sync::RwLockWriteGuard<'static, ()> {
    MACHINE.write().await
}

/// Waits until no test holds the machine alone; holds it shared until the guard drops.
pub async fn shared() -> tokio::sync::RwLockReadGuard<'static, ()> {
    MACHINE.read().await
}

/// [`shared`] for a test that runs outside an async runtime.
pub fn shared_blocking() -> tokio::sync::RwLockReadGuard<'static, ()> {
    MACHINE.blocking_read()
}

/// How long any answer may take in a test.
pub const WAIT: Duration = Duration::from_secs(10);

/// A server on a free loopback port with `cfg`'s other settings (test hooks on).
pub fn server(cfg: ServerConfig) -> Running {
    finstab_server::start(ServerConfig {
        address: "127.0.0.1:0".into(),
        test_hooks: true,
        ..cfg
    })
    .expect("start")
}

/// One stream to a server.
pub struct Client {
    pub tx: mpsc::Sender<Bytes>,
    pub rx: tonic::Streaming<EnvironmentResponse>,
}

/// A channel to `addr`.
pub async fn channel(addr: std::net::SocketAddr) -> tonic::transport::Channel {
    tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("uri")
        .connect()
        .await
        .expect("connect")
}

impl Client {
    /// Opens a stream on `ch` (`Err`: the server refused the stream): the client's own
    /// stream ([`finstab_server::client::open`]), with room for 64 pipelined requests.
    pub async fn open(ch: tonic::transport::Channel) -> Result<Client, Status> {
        let (tx, rx) = finstab_server::client::open(ch, None, 64).await?;
        Ok(Client { tx, rx })
    }

    /// A stream to the server at `addr`.
    pub async fn connect(addr: std::net::SocketAddr) -> Client {
        Client::open(channel(addr).await).await.expect("a stream")
    }

    /// Sends `bytes` (not waiting for the answer).
    pub async fn send_raw(&mut self, bytes: impl Into<Bytes>) {
        self.tx.send(bytes.into()).await.expect("send");
    }

    /// The next answer (`Err`: the stream ended with this status; `Ok(None)`: it ended).
    pub async fn answer(&mut self) -> Result<Option<EnvironmentResponse>, Status> {
        tokio::time::timeout(WAIT, self.rx.message())
            .await
            .expect("an answer in time")
    }

    /// Sends `bytes` and returns the answer's payload.
    pub async fn raw(&mut self, bytes: impl Into<Bytes>) -> Resp {
        self.send_raw(bytes).await;
        self.answer()
            .await
            .expect("the stream goes on")
            .expect("an answer")
            .payload
            .expect("a payload")
    }

    /// Sends `bytes` and returns the answer's payload, or why there is none (the stream
    /// ended, no answer in time).
    pub async fn try_raw(&mut self, bytes: impl Into<Bytes>) -> Result<Resp, String> {
        self.tx
            .send(bytes.into())
            .await
            .map_err(|_| "the stream is closed".to_string())?;
        match tokio::time::timeout(WAIT, self.rx.message()).await {
            Err(_) => Err(format!("no answer in {WAIT:?}")),
            Ok(Err(s)) => Err(format!("the stream ended: {s}")),
            Ok(Ok(None)) => Err("the stream ended".into()),
            Ok(Ok(Some(m))) => m.payload.ok_or_else(|| "an empty answer".to_string()),
        }
    }

    /// Sends a request and returns the answer's payload.
    pub async fn call(&mut self, p: Req) -> Resp {
        self.raw(encode(p)).await
    }

    /// Creates a world with `settings` and joins it (the default action spec: `action`).
    pub async fn create_join(
        &mut self,
        settings: HashMap<String, Tensor>,
    ) -> (String, ActionObservationSpecs) {
        self.create_join_with(settings, HashMap::new()).await
    }

    /// Creates a world with `settings` and joins it with `join` (e.g. [`float64_actions`]).
    pub async fn create_join_with(
        &mut self,
        settings: HashMap<String, Tensor>,
        join: HashMap<String, Tensor>,
    ) -> (String, ActionObservationSpecs) {
        let Resp::CreateWorld(c) = self
            .call(Req::CreateWorld(CreateWorldRequest { settings }))
            .await
        else {
            panic!("create")
        };
        let Resp::JoinWorld(j) = self
            .call(Req::JoinWorld(JoinWorldRequest {
                world_name: c.world_name.clone(),
                settings: join,
            }))
            .await
        else {
            panic!("join")
        };
        (c.world_name, j.specs.expect("specs"))
    }
}

/// JoinWorld's settings that add `action_f64` (UID 2, float64) to the stream's action spec:
/// what a test that sends float64 actions joins with.
pub fn float64_actions() -> HashMap<String, Tensor> {
    [(
        "float64_actions".to_string(),
        finstab_server::tensor::bools(vec![true], &[]),
    )]
    .into_iter()
    .collect()
}

pub use finstab_server::client::encode;

/// The refusal in an answer: (code, message).
pub fn refusal(r: &Resp) -> Option<(i32, &str)> {
    match r {
        Resp::Error(s) => Some((s.code, s.message.as_str())),
        _ => None,
    }
}

/// The UID of the observation `name`.
pub fn uid(specs: &ActionObservationSpecs, name: &str) -> u64 {
    *specs
        .observations
        .iter()
        .find(|(_, s)| s.name == name)
        .expect(name)
        .0
}

/// A self-signed certificate for `localhost` written as `cert.pem` and `key.pem` into a new
/// directory of the temp dir named after `tag`: (certificate file, key file, certificate PEM).
pub fn self_signed(tag: &str) -> (std::path::PathBuf, std::path::PathBuf, String) {
    let dir = std::env::temp_dir().join(format!("finstab-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, ck.cert.pem()).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    (cert, key, ck.cert.pem())
}

/// Waits until `pred` holds (at most [`WAIT`]).
pub async fn wait_for(what: &str, mut pred: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !pred() {
        assert!(t0.elapsed() < WAIT, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// This process's peak resident memory, bytes (Linux: `VmHWM`).
pub fn peak_rss_bytes() -> u64 {
    rss_field("VmHWM:")
}

/// This process's resident memory, bytes (Linux: `VmRSS`).
pub fn rss_bytes() -> u64 {
    rss_field("VmRSS:")
}

fn rss_field(name: &str) -> u64 {
    status_bytes("self", name)
}

/// A field of `/proc/PID/status` in bytes (`VmRSS:`, `VmHWM:`; `pid` a number or "self"),
/// 0 if it cannot be read.
pub fn status_bytes(pid: &str, name: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(name))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|k| k.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// The resident memory of process `pid`, MB (`VmRSS`).
pub fn rss_mb(pid: u32) -> f64 {
    status_bytes(&pid.to_string(), "VmRSS:") as f64 / (1024.0 * 1024.0)
}

/// A `finstab-server` process listening on 127.0.0.1:0 with `args` (the binary
/// `FINSTAB_SERVER_BINARY`, or the release build beside the running example), and the
/// address it prints. What the long-run examples measure.
pub fn spawn_server_process(args: &[&str]) -> (std::process::Child, std::net::SocketAddr) {
    use std::io::BufRead;
    let exe = std::env::current_exe().expect("exe");
    let binary = std::env::var_os("FINSTAB_SERVER_BINARY")
        .map(std::path::PathBuf::from)
        .or_else(|| {
            exe.parent()
                .and_then(|p| p.parent())
                .map(|p| p.join("finstab-server"))
        })
        .filter(|p| p.exists())
        .expect("build the server first: cargo build --release -p finstab-server");
    let mut child = std::process::Command::new(&binary)
        .args(["--address", "127.0.0.1:0"])
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn the server");
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("its first line");
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .and_then(|a| a.parse().ok())
        .expect("listening on HOST:PORT");
    (child, addr)
}

/// Settings of one string.
pub fn string(v: &str) -> Tensor {
    finstab_server::tensor::strings(vec![v.into()], &[])
}

/// Settings of one integer.
pub fn int(v: i64) -> Tensor {
    finstab_server::tensor::int64s(vec![v], &[])
}

pub mod attack;
pub mod fuzz;
