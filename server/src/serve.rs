//! Starting and stopping a server: [`start`] binds the address (errors are reported before
//! it returns), serves on a runtime of its own in a background thread, and returns a
//! [`Running`] handle to read its address and counts and to shut it down gracefully.

use std::net::{SocketAddr, TcpListener};
use std::sync::Arc;
use std::thread::JoinHandle;

use std::time::Duration;

use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;

use crate::config::ServerConfig;
use crate::connection::Io;
use crate::error::ServerError;
use crate::service::{EnvironmentService, Shared, Stats};

/// A server that is serving (see [`start`]).
pub struct Running {
    /// The address it listens on (the port it got, for port 0).
    pub local_addr: SocketAddr,
    shared: Arc<Shared>,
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

    /// Stops accepting, ends the open streams (each with `UNAVAILABLE`: the server is
    /// shutting down), waits for the serving thread; the worlds are freed. It returns within
    /// [`SHUTDOWN_GRACE_S`]. Calling it twice is fine.
    pub fn shutdown(&mut self) -> Result<(), ServerError> {
        self.shared.stop();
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

/// Reads and checks the TLS certificate chain and key before serving, so that a bad file is
/// refused at start naming the file and the cause (tonic's own check only says "transport
/// error").
fn tls_identity(
    cert: &std::path::Path,
    key: &std::path::Path,
) -> Result<tonic::transport::Identity, ServerError> {
    use rustls_pki_types::pem::PemObject;
    use rustls_pki_types::{CertificateDer, PrivateKeyDer};
    let (cert_pem, key_pem) = (read("--tls-cert", cert)?, read("--tls-key", key)?);
    let invalid =
        |setting: &'static str, path: &std::path::Path, what: String| ServerError::Invalid {
            setting,
            message: format!("{}: {what}", path.display()),
        };
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(&cert_pem)
        .collect::<Result<_, _>>()
        .map_err(|e| {
            invalid(
                "--tls-cert",
                cert,
                format!("not a PEM certificate chain ({e})"),
            )
        })?;
    if certs.is_empty() {
        return Err(invalid(
            "--tls-cert",
            cert,
            "no certificate in it (expected PEM `-----BEGIN CERTIFICATE-----` sections)".into(),
        ));
    }
    let private = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|e| {
        invalid(
            "--tls-key",
            key,
            format!("no PEM private key in it (PKCS#8, PKCS#1 or SEC1) ({e})"),
        )
    })?;
    // The key must load (ring, as tonic's TLS serves with) and belong to the chain's first
    // certificate.
    let signing = rustls::crypto::ring::sign::any_supported_type(&private).map_err(|e| {
        invalid(
            "--tls-key",
            key,
            format!("not a usable private key (RSA, ECDSA or Ed25519) ({e})"),
        )
    })?;
    rustls::sign::CertifiedKey::new(certs, signing)
        .keys_match()
        .map_err(|e| {
            invalid(
                "--tls-key",
                key,
                format!(
                    "does not belong to the first certificate of --tls-cert {} ({e})",
                    cert.display()
                ),
            )
        })?;
    Ok(tonic::transport::Identity::from_pem(cert_pem, key_pem))
}

/// HTTP/2 flow-control window of a stream, bytes (the clients use the same).
pub const STREAM_WINDOW_BYTES: u32 = 8 << 20;
/// HTTP/2 flow-control window of a connection, bytes.
pub const CONNECTION_WINDOW_BYTES: u32 = 16 << 20;
/// Largest header block a client may send, bytes (its token is the only header of note).
pub const MAX_HEADER_LIST_BYTES: u32 = 16 << 10;

/// How long a graceful shutdown may take, s. Every stream is ended at once (with
/// `UNAVAILABLE`: the server is shutting down); connections are given
/// [`SHUTDOWN_DRAIN_S`] to close, then cut (a synchronous client that is not reading never
/// answers HTTP/2's closing ping; a client may be stalling a TLS handshake); work still
/// running on blocking threads (a build, a large step) is given the rest, then left to end
/// with the process.
pub const SHUTDOWN_GRACE_S: f64 = 1.0;

/// How long connections are given to close after their streams ended, s (see
/// [`SHUTDOWN_GRACE_S`]).
pub const SHUTDOWN_DRAIN_S: f64 = 0.5;

async fn stopped(mut rx: watch::Receiver<bool>) {
    let _ = rx.wait_for(|&s| s).await;
}

/// Descriptors the connections' budget leaves to the server's own files (its token and
/// TLS files, the runtime's, a blocking thread's) and to the accept of a connection it
/// refuses: `--max-connections` is capped at (the process's soft `RLIMIT_NOFILE` − this) / 2.
pub const FD_RESERVE: usize = 64;

/// The most connections the server admits: `max_connections`, and no more than the
/// process's descriptor limit leaves room for (two per connection, [`FD_RESERVE`] kept),
/// at least 1.
pub fn connection_cap(max_connections: usize) -> usize {
    let limit = rlimit::getrlimit(rlimit::Resource::NOFILE).map_or(u64::MAX, |(soft, _)| soft);
    let room = usize::try_from(limit)
        .unwrap_or(usize::MAX)
        .saturating_sub(FD_RESERVE)
        / 2;
    max_connections.min(room).max(1)
}

/// Whether an accept failed for want of a resource (descriptors, buffers, memory): the
/// listener backs off instead of spinning on it.
fn out_of_resources(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::EMFILE | libc::ENFILE | libc::ENOBUFS | libc::ENOMEM)
    )
}

/// Longest pause of the accept loop after an accept that failed for want of resources.
pub const ACCEPT_BACKOFF_MAX: Duration = Duration::from_secs(1);

/// Accepts connections into `tx` until the server stops: each admitted by `shared.gate`
/// (one it refuses — the server's or its peer's budget reached — is closed at once and
/// counted in `shared`'s stats), each closed if it has made no request after `handshake` (its watchdog holds
/// it weakly), and a pause that doubles up to [`ACCEPT_BACKOFF_MAX`] after an accept that
/// failed for want of descriptors or memory (which then frees itself, the budget holding
/// the connections below the limit).
async fn accept_loop(
    listener: tokio::net::TcpListener,
    tx: mpsc::Sender<std::io::Result<Io>>,
    shared: Arc<Shared>,
    stop: watch::Receiver<bool>,
) {
    let (gate, handshake) = (
        Arc::clone(&shared.gate),
        Duration::from_secs_f64(shared.cfg.handshake_timeout_s),
    );
    let mut backoff = Duration::from_millis(5);
    loop {
        let accepted = tokio::select! {
            r = listener.accept() => r,
            () = stopped(stop.clone()) => return,
        };
        match accepted {
            Ok((tcp, peer)) => {
                backoff = Duration::from_millis(5);
                let slot = match gate.admit(peer.ip()) {
                    Ok(slot) => slot,
                    Err(why) => {
                        shared.connection_refused(why);
                        drop(tcp);
                        continue;
                    }
                };
                let Ok(io) = Io::new(tcp, Some(slot)) else {
                    continue;
                };
                gate.pending(io.connection());
                let watch = io.connection().downgrade();
                let cut = Arc::clone(&shared);
                tokio::spawn(async move {
                    tokio::time::sleep(handshake).await;
                    if let Some(c) = watch.upgrade() {
                        if !c.greeted() {
                            cut.handshake_timed_out();
                            c.cut();
                        }
                    }
                });
                if tx.send(Ok(io)).await.is_err() {
                    return;
                }
            }
            Err(e) if out_of_resources(&e) => {
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(ACCEPT_BACKOFF_MAX);
            }
            // A connection that failed before it was accepted (reset, aborted): only it.
            Err(_) => {}
        }
    }
}

/// Checks `cfg`, binds its address and starts serving in a background thread.
pub fn start(cfg: ServerConfig) -> Result<Running, ServerError> {
    let addr = cfg.check()?;
    let token = cfg.token()?;
    let tls = match (&cfg.tls_cert, &cfg.tls_key) {
        (Some(c), Some(k)) => Some(tls_identity(c, k)?),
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
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("finstab-server")
        .build()
        .map_err(|e| ServerError::Transport(format!("cannot start the runtime: {e}")))?;
    // The builders' queue is a task of the serving runtime.
    let shared = {
        let _in_runtime = runtime.enter();
        Arc::new(Shared::new(cfg, token)?)
    };
    let service = EnvironmentService::new(Arc::clone(&shared));
    // Large answers (a 4096-env world's infos are ~1 MB) must not wait for HTTP/2 window
    // updates: the windows are sized for them.
    let mut builder = tonic::transport::Server::builder()
        .initial_stream_window_size(Some(STREAM_WINDOW_BYTES))
        .initial_connection_window_size(Some(CONNECTION_WINDOW_BYTES))
        .http2_max_header_list_size(Some(MAX_HEADER_LIST_BYTES))
        // A peer that no longer answers HTTP/2 pings is dropped (a dead machine, a cut
        // network: TCP alone would keep its streams until the idle timeout).
        .http2_keepalive_interval(Some(std::time::Duration::from_secs(60)))
        .http2_keepalive_timeout(Some(std::time::Duration::from_secs(20)));
    if let Some(id) = tls {
        builder = builder
            .tls_config(tonic::transport::ServerTlsConfig::new().identity(id))
            .map_err(|e| {
                ServerError::Transport(format!("--tls-cert/--tls-key: {}", crate::error::chain(&e)))
            })?;
    }
    let stop_rx = shared.stop_receiver();
    let accepting = Arc::clone(&shared);
    let thread = std::thread::Builder::new()
        .name("finstab-server".into())
        .spawn(move || {
            let r = runtime.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener)
                    .map_err(|e| ServerError::Transport(e.to_string()))?;
                // The accept loop admits each connection within the budget, with no Nagle
                // delay (the builder's own setting applies only to its own listener),
                // wrapped so that the server can cut it.
                let (tx, rx) = mpsc::channel(1);
                tokio::spawn(accept_loop(listener, tx, accepting, stop_rx.clone()));
                let incoming = ReceiverStream::new(rx);
                let serve = builder
                    .add_service(service)
                    .serve_with_incoming_shutdown(incoming, stopped(stop_rx.clone()));
                let cut = async {
                    stopped(stop_rx).await;
                    tokio::time::sleep(std::time::Duration::from_secs_f64(SHUTDOWN_DRAIN_S)).await;
                };
                tokio::select! {
                    r = serve => r.map_err(|e| ServerError::Transport(crate::error::chain(&e))),
                    () = cut => Ok(()),
                }
            });
            // Tasks still running (connections that were cut, work on blocking threads)
            // are dropped or left to the process.
            runtime.shutdown_timeout(std::time::Duration::from_secs_f64(
                SHUTDOWN_GRACE_S - SHUTDOWN_DRAIN_S,
            ));
            r
        })
        .map_err(|e| ServerError::Transport(format!("cannot start the serving thread: {e}")))?;
    Ok(Running {
        local_addr,
        shared,
        thread: Some(thread),
    })
}
