//! [`ServerConfig`]: every setting of the server, its default and its limits. The binary's
//! flags and `python -m finstab serve`'s flags are these fields (`--max-envs` is
//! `max_envs`, …).

use std::net::SocketAddr;
use std::path::PathBuf;

use crate::error::ServerError;

/// The settings of a server. `Default` holds every default; [`ServerConfig::check`] the
/// rules.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerConfig {
    /// Where to listen, `HOST:PORT` (default `127.0.0.1:50051`; port 0 takes a free port).
    /// A non-loopback host needs `token_file`.
    pub address: String,
    /// A file whose content (trimmed) is the token every stream must present as gRPC
    /// metadata `authorization: Bearer <token>` (default none: no token asked, loopback
    /// only). At least 16 bytes.
    pub token_file: Option<PathBuf>,
    /// Most envs in one world (default 65 536; 1 – 2^20).
    pub max_envs: usize,
    /// Most worlds one connection may own at a time (default 16).
    pub max_worlds_per_connection: usize,
    /// Most worlds on the server at a time (default 256).
    pub max_worlds: usize,
    /// Most envs over all worlds at a time (default 262 144, about 2.7 GB of state).
    pub max_envs_total: usize,
    /// Largest request the server reads, bytes (default 64 MiB): larger ones are refused
    /// with an error naming this limit (the stream stays usable up to 4× the limit, beyond
    /// which the stream itself is ended).
    pub max_message_bytes: usize,
    /// Largest configuration text of a world, bytes (default 1 MiB, finstab-core's
    /// `MAX_CONFIG_BYTES`).
    pub max_config_bytes: usize,
    /// Answers a stream may have queued for a client that does not read them (default
    /// 16): beyond it the server stops reading that stream's requests (flow control) until
    /// the client catches up.
    pub max_in_flight: usize,
    /// A connection with no request for this long is dropped and its worlds freed, s
    /// (default 600; 0 = never).
    pub idle_timeout_s: f64,
    /// Worker threads of a large world's batch (default 0 = one per core; worlds below
    /// finstab-core's `MIN_PARALLEL_ENVS` envs always step on one thread).
    pub threads: usize,
    /// PEM certificate chain for TLS (with `tls_key`; default none: plain TCP).
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for TLS (with `tls_cert`).
    pub tls_key: Option<PathBuf>,
    /// Test hooks (a world setting that makes it panic): off, and only for the test suite.
    pub test_hooks: bool,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            address: "127.0.0.1:50051".into(),
            token_file: None,
            max_envs: 65_536,
            max_worlds_per_connection: 16,
            max_worlds: 256,
            max_envs_total: 262_144,
            max_message_bytes: 64 << 20,
            max_config_bytes: finstab_core::config::MAX_CONFIG_BYTES as usize,
            max_in_flight: 16,
            idle_timeout_s: 600.0,
            threads: 0,
            tls_cert: None,
            tls_key: None,
            test_hooks: false,
        }
    }
}

/// The smallest token accepted, bytes.
pub const MIN_TOKEN_BYTES: usize = 16;

impl ServerConfig {
    /// Checks every setting; the error names the flag.
    pub fn check(&self) -> Result<SocketAddr, ServerError> {
        let invalid = |setting, message: String| ServerError::Invalid { setting, message };
        let addr: SocketAddr = self.address.parse().map_err(|e| {
            invalid(
                "--address",
                format!(
                    "{:?} is not HOST:PORT with an IP address ({e})",
                    self.address
                ),
            )
        })?;
        if !addr.ip().is_loopback() && self.token_file.is_none() {
            return Err(invalid(
                "--address",
                format!(
                    "{addr} is not a loopback address: listening beyond this machine needs \
                     --token-file (and, across untrusted networks, --tls-cert/--tls-key)"
                ),
            ));
        }
        let ranges: [(&'static str, usize, usize, usize); 7] = [
            ("--max-envs", self.max_envs, 1, finstab_core::MAX_ENVS),
            (
                "--max-worlds-per-connection",
                self.max_worlds_per_connection,
                1,
                1 << 16,
            ),
            ("--max-worlds", self.max_worlds, 1, 1 << 20),
            ("--max-envs-total", self.max_envs_total, 1, 1 << 28),
            ("--max-message-bytes", self.max_message_bytes, 1024, 1 << 30),
            ("--max-config-bytes", self.max_config_bytes, 16, 1 << 30),
            ("--max-in-flight", self.max_in_flight, 1, 1 << 16),
        ];
        for (flag, v, lo, hi) in ranges {
            if !(lo..=hi).contains(&v) {
                return Err(invalid(flag, format!("{v} is outside [{lo}, {hi}]")));
            }
        }
        if self.threads > finstab_core::MAX_THREADS {
            return Err(invalid(
                "--threads",
                format!(
                    "{} is outside [0, {}]",
                    self.threads,
                    finstab_core::MAX_THREADS
                ),
            ));
        }
        if !(self.idle_timeout_s.is_finite() && (0.0..=1e7).contains(&self.idle_timeout_s)) {
            return Err(invalid(
                "--idle-timeout-s",
                format!("{} s is outside [0, 1e7] (0 = never)", self.idle_timeout_s),
            ));
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return Err(invalid(
                "--tls-cert",
                "--tls-cert and --tls-key go together".into(),
            ));
        }
        Ok(addr)
    }

    /// The token of `token_file`, if any (read and trimmed; at least
    /// [`MIN_TOKEN_BYTES`]).
    pub fn token(&self) -> Result<Option<String>, ServerError> {
        let Some(path) = &self.token_file else {
            return Ok(None);
        };
        let text = std::fs::read_to_string(path).map_err(|source| ServerError::File {
            setting: "--token-file",
            path: path.display().to_string(),
            source,
        })?;
        let token = text.trim().to_string();
        if token.len() < MIN_TOKEN_BYTES
            || token.chars().any(|c| c.is_whitespace() || c.is_control())
        {
            return Err(ServerError::Invalid {
                setting: "--token-file",
                message: format!(
                    "the token must be at least {MIN_TOKEN_BYTES} bytes of printable text \
                     without spaces (got {} bytes)",
                    token.len()
                ),
            });
        }
        Ok(Some(token))
    }
}
