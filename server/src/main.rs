//! `finstab-server`: serves finstab worlds over dm_env_rpc (gRPC). Prints
//! `listening on HOST:PORT` as its first line, then serves until Ctrl-C or SIGTERM.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use finstab_server::ServerConfig;

/// Serve finstab environments over the network (dm_env_rpc v1 on gRPC).
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// HOST:PORT to listen on (port 0 = any free port; a non-loopback host needs --token-file).
    #[arg(long, default_value_t = ServerConfig::default().address)]
    address: String,
    /// File holding the token clients must send (gRPC metadata `authorization: Bearer …`).
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Most envs in one world.
    #[arg(long, default_value_t = ServerConfig::default().max_envs)]
    max_envs: usize,
    /// Most worlds on the server.
    #[arg(long, default_value_t = ServerConfig::default().max_worlds)]
    max_worlds: usize,
    /// Most worlds one connection may own.
    #[arg(long, default_value_t = ServerConfig::default().max_worlds_per_connection)]
    max_worlds_per_connection: usize,
    /// Most envs over all worlds.
    #[arg(long, default_value_t = ServerConfig::default().max_envs_total)]
    max_envs_total: usize,
    /// Largest request, bytes.
    #[arg(long, default_value_t = ServerConfig::default().max_message_bytes)]
    max_message_bytes: usize,
    /// Largest configuration text, bytes.
    #[arg(long, default_value_t = ServerConfig::default().max_config_bytes)]
    max_config_bytes: usize,
    /// Answers queued per stream before the server stops reading it.
    #[arg(long, default_value_t = ServerConfig::default().max_in_flight)]
    max_in_flight: usize,
    /// Bytes of answers queued per stream before the server stops reading it.
    #[arg(long, default_value_t = ServerConfig::default().max_queued_answer_bytes)]
    max_queued_answer_bytes: usize,
    /// Most streams open at once.
    #[arg(long, default_value_t = ServerConfig::default().max_streams)]
    max_streams: usize,
    /// End a stream that makes no progress (no request, no answer read) this long, s (0 = never).
    #[arg(long, default_value_t = ServerConfig::default().idle_timeout_s)]
    idle_timeout_s: f64,
    /// Worlds built at once, off the serving threads (0 = half the cores).
    #[arg(long, default_value_t = ServerConfig::default().max_concurrent_builds)]
    max_concurrent_builds: usize,
    /// CreateWorld requests that may wait for a builder.
    #[arg(long, default_value_t = ServerConfig::default().max_queued_builds)]
    max_queued_builds: usize,
    /// Longest wait for a builder plus build, s.
    #[arg(long, default_value_t = ServerConfig::default().build_timeout_s)]
    build_timeout_s: f64,
    /// Threads of a large world (0 = one per core).
    #[arg(long, default_value_t = ServerConfig::default().threads)]
    threads: usize,
    /// PEM certificate chain (TLS, with --tls-key).
    #[arg(long)]
    tls_cert: Option<PathBuf>,
    /// PEM private key (TLS, with --tls-cert).
    #[arg(long)]
    tls_key: Option<PathBuf>,
}

fn main() -> ExitCode {
    let a = Args::parse();
    let cfg = ServerConfig {
        address: a.address,
        token_file: a.token_file,
        max_envs: a.max_envs,
        max_worlds_per_connection: a.max_worlds_per_connection,
        max_worlds: a.max_worlds,
        max_envs_total: a.max_envs_total,
        max_message_bytes: a.max_message_bytes,
        max_config_bytes: a.max_config_bytes,
        max_in_flight: a.max_in_flight,
        max_queued_answer_bytes: a.max_queued_answer_bytes,
        max_streams: a.max_streams,
        idle_timeout_s: a.idle_timeout_s,
        max_concurrent_builds: a.max_concurrent_builds,
        max_queued_builds: a.max_queued_builds,
        build_timeout_s: a.build_timeout_s,
        threads: a.threads,
        tls_cert: a.tls_cert,
        tls_key: a.tls_key,
        test_hooks: false,
    };
    let mut server = match finstab_server::start(cfg) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("finstab-server: {e}");
            return ExitCode::from(2);
        }
    };
    println!("listening on {}", server.local_addr);
    let signals = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build();
    let Ok(rt) = signals else {
        eprintln!("finstab-server: cannot wait for signals");
        return ExitCode::FAILURE;
    };
    rt.block_on(async {
        let ctrl_c = tokio::signal::ctrl_c();
        #[cfg(unix)]
        {
            let mut term =
                match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                    Ok(t) => t,
                    Err(_) => return ctrl_c.await.unwrap_or(()),
                };
            tokio::select! {
                _ = ctrl_c => {},
                _ = term.recv() => {},
            }
        }
        #[cfg(not(unix))]
        let _ = ctrl_c.await;
    });
    match server.shutdown() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("finstab-server: {e}");
            ExitCode::FAILURE
        }
    }
}
