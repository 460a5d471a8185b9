//! Starting and stopping a server: [`start`] binds the address (errors are reported before
//! it returns), serves on a runtime of its own in a background thread, and returns a
//! [`Running`] handle to read its address and counts and to shut it down gracefully.

use std::net::{SocketAddr, TcpListener};
use std::sync::Arc;
use std::thread::JoinHandle;

use tokio::sync::watch;
use tokio_stream::wrappers::TcpListenerStream;
use tokio_stream::StreamExt;

use crate::config::ServerConfig;
use crate::error::ServerError;
use crate::proto::dm_env_rpc::v1::environment_server::EnvironmentServer;
use crate::service::{Service, Shared, Stats};

/// A server that is serving (see [`start`]).
pub struct Running {
    /// The address it listens on (the port it got, for port 0).
    pub local_addr: SocketAddr,
    shared: Arc<Shared>,
    stop: Option<watch::Sender<bool>>,
    thread: Option<JoinHandle<Result<(), ServerError>>>,
}

impl Running {
    /// The current counts (worlds, envs, connections).
    pub fn stats(&self) -> Stats {
        self.shared.stats()
    }

    /// Whether it still serves (false once the serving thread has ended).
    pub fn is_serving(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops accepting, ends the open streams, waits for the serving thread; the worlds
    /// are freed. Connections that do not close within [`SHUTDOWN_GRACE_S`] (a client that
    /// stalls a TLS handshake, say) are cut. Calling it twice is fine.
    pub fn shutdown(&mut self) -> Result<(), ServerError> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(true);
        }
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| ServerError::Transport("the serving thread panicked".into()))?,
            None => Ok(()),
        }
    }

    /// Blocks until the server stops (it stops by itself only on a transport failure).
    pub fn wait(&mut self) -> Result<(), ServerError> {
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| ServerError::Transport("the serving thread panicked".into()))?,
            None => Ok(()),
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

fn read(setting: &'static str, path: &std::path::Path) -> Result<Vec<u8>, ServerError> {
    std::fs::read(path).map_err(|source| ServerError::File {
        setting,
        path: path.display().to_string(),
        source,
    })
}

/// HTTP/2 flow-control window of a stream, bytes (the clients use the same).
pub const STREAM_WINDOW_BYTES: u32 = 8 << 20;
/// HTTP/2 flow-control window of a connection, bytes.
pub const CONNECTION_WINDOW_BYTES: u32 = 16 << 20;

/// How long a graceful shutdown waits for open connections to close before it cuts them, s.
pub const SHUTDOWN_GRACE_S: f64 = 3.0;

async fn stopped(mut rx: watch::Receiver<bool>) {
    while !*rx.borrow() {
        if rx.changed().await.is_err() {
            return;
        }
    }
}

/// Checks `cfg`, binds its address and starts serving in a background thread.
pub fn start(cfg: ServerConfig) -> Result<Running, ServerError> {
    let addr = cfg.check()?;
    let token = cfg.token()?;
    let tls = match (&cfg.tls_cert, &cfg.tls_key) {
        (Some(c), Some(k)) => Some(tonic::transport::Identity::from_pem(
            read("--tls-cert", c)?,
            read("--tls-key", k)?,
        )),
        _ => None,
    };
    let listener = TcpListener::bind(addr).map_err(|source| ServerError::Bind {
        address: cfg.address.clone(),
        source,
    })?;
    listener
        .set_nonblocking(true)
        .map_err(|e| ServerError::Transport(e.to_string()))?;
    let local_addr = listener
        .local_addr()
        .map_err(|e| ServerError::Transport(e.to_string()))?;
    // The transport's own limit is 4× the request limit, so that a request somewhat over
    // the limit is read and refused with an error naming the limit (the stream stays usable).
    let transport_limit = cfg.max_message_bytes.saturating_mul(4);
    let shared = Arc::new(Shared::new(cfg, token)?);
    let service = EnvironmentServer::new(Service {
        shared: Arc::clone(&shared),
    })
    .max_decoding_message_size(transport_limit)
    .max_encoding_message_size(usize::MAX);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("finstab-server")
        .build()
        .map_err(|e| ServerError::Transport(format!("cannot start the runtime: {e}")))?;
    // Large answers (a 4096-env world's infos are ~1 MB) must not wait for HTTP/2 window
    // updates: the windows are sized for them.
    let mut builder = tonic::transport::Server::builder()
        .initial_stream_window_size(Some(STREAM_WINDOW_BYTES))
        .initial_connection_window_size(Some(CONNECTION_WINDOW_BYTES));
    if let Some(id) = tls {
        builder = builder
            .tls_config(tonic::transport::ServerTlsConfig::new().identity(id))
            .map_err(|e| ServerError::Transport(format!("--tls-cert/--tls-key: {e}")))?;
    }
    let (stop, stop_rx) = watch::channel(false);
    let thread = std::thread::Builder::new()
        .name("finstab-server".into())
        .spawn(move || {
            let r = runtime.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener)
                    .map_err(|e| ServerError::Transport(e.to_string()))?;
                // Small answers must leave at once (no Nagle delay): nodelay on every
                // accepted socket (the builder's own setting applies only to its own listener).
                let incoming = TcpListenerStream::new(listener).map(|s| {
                    s.inspect(|s| {
                        let _ = s.set_nodelay(true);
                    })
                });
                let serve = builder
                    .add_service(service)
                    .serve_with_incoming_shutdown(incoming, stopped(stop_rx.clone()));
                let cut = async {
                    stopped(stop_rx).await;
                    tokio::time::sleep(std::time::Duration::from_secs_f64(SHUTDOWN_GRACE_S)).await;
                };
                tokio::select! {
                    r = serve => r.map_err(|e| ServerError::Transport(e.to_string())),
                    () = cut => Ok(()),
                }
            });
            // Tasks still running (connections that were cut) are dropped here.
            runtime.shutdown_timeout(std::time::Duration::from_secs(1));
            r
        })
        .map_err(|e| ServerError::Transport(format!("cannot start the serving thread: {e}")))?;
    Ok(Running {
        local_addr,
        shared,
        stop: Some(stop),
        thread: Some(thread),
    })
}
