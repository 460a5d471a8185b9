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
    /// Largest request the server reads, bytes (default 16 MiB; 1 KiB – 1 GiB): larger ones
    /// are refused with an error naming this limit (the stream stays usable up to
    /// [`ServerConfig::transport_limit_bytes`], beyond which the transport ends the stream). Every request is also checked,
    /// before it is decoded, against what its fields may hold (see [`crate::inbound`]).
    pub max_message_bytes: usize,
    /// Largest configuration text of a world, bytes (default 1 MiB, finstab-core's
    /// `MAX_CONFIG_BYTES`).
    pub max_config_bytes: usize,
    /// Answers a stream may have queued for a client that does not read them (default
    /// 16; 1 – 65 536): beyond it the server stops reading that stream's requests (flow
    /// control) until the client catches up.
    pub max_in_flight: usize,
    /// Bytes of answers a stream may have queued for a client that does not read them
    /// (default 32 MiB; 64 KiB – 2 GiB): as `max_in_flight`, counted in bytes (an answer
    /// larger than this is queued alone).
    pub max_queued_answer_bytes: usize,
    /// Most streams open at a time, over all connections (default 64; 1 – 65 536): a
    /// stream beyond it is refused with `RESOURCE_EXHAUSTED` naming this limit.
    pub max_streams: usize,
    /// A stream that makes no progress for this long, s — no request arrives, or its
    /// client reads no answer — is ended and its worlds freed (default 600; 0 = never;
    /// at most 1e7).
    pub idle_timeout_s: f64,
    /// Worlds built at a time (CreateWorld: its configurations parsed and its batch built,
    /// on threads of their own, never on the threads that serve requests); default 0 =
    /// half the cores, at least 1; at most 1024.
    pub max_concurrent_builds: usize,
    /// CreateWorld requests that may wait in the builders' queue (default 64; 1 – 65 536),
    /// besides the one next in line (tower's buffer hands one request to its worker ahead
    /// of the queue): one beyond is refused at once with `RESOURCE_EXHAUSTED` naming this
    /// limit.
    pub max_queued_builds: usize,
    /// How long a CreateWorld may wait for its builder and be built, s (default 60; > 0,
    /// at most 1e6): beyond it the request is refused with `DEADLINE_EXCEEDED` naming this
    /// limit (a build that already started finishes on its thread and is discarded).
    pub build_timeout_s: f64,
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
            max_message_bytes: 16 << 20,
            max_config_bytes: finstab_core::config::MAX_CONFIG_BYTES as usize,
            max_in_flight: 16,
            max_queued_answer_bytes: 32 << 20,
            max_streams: 64,
            idle_timeout_s: 600.0,
            max_concurrent_builds: 0,
            max_queued_builds: 64,
            build_timeout_s: 60.0,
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
        let ranges: [(&'static str, usize, usize, usize); 11] = [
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
            (
                "--max-queued-answer-bytes",
                self.max_queued_answer_bytes,
                64 << 10,
                2 << 30,
            ),
            ("--max-streams", self.max_streams, 1, 1 << 16),
            (
                "--max-concurrent-builds",
                self.max_concurrent_builds,
                0,
                1024,
            ),
            ("--max-queued-builds", self.max_queued_builds, 1, 1 << 16),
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
        if !(self.build_timeout_s.is_finite()
            && self.build_timeout_s > 0.0
            && self.build_timeout_s <= 1e6)
        {
            return Err(invalid(
                "--build-timeout-s",
                format!("{} s is outside (0, 1e6]", self.build_timeout_s),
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

    /// Worlds built at a time: `max_concurrent_builds`, or half the cores (at least 1)
    /// for 0.
    pub fn concurrent_builds(&self) -> usize {
        match self.max_concurrent_builds {
            0 => std::thread::available_parallelism().map_or(1, |n| (n.get() / 2).max(1)),
            n => n,
        }
    }

    /// The largest request the transport reads (twice `max_message_bytes`, or 1 MiB more
    /// if that is larger): a request between the two is read and refused with an error
    /// naming `--max-message-bytes`, the stream staying usable; a larger one ends the stream.
    pub fn transport_limit_bytes(&self) -> usize {
        let m = self.max_message_bytes;
        m.saturating_mul(2).max(m.saturating_add(1 << 20))
    }

    /// The token of `token_file`, if any (read and trimmed; at least
    /// [`MIN_TOKEN_BYTES`] of printable ASCII, what gRPC metadata can carry).
    pub fn token(&self) -> Result<Option<String>, ServerError> {
        let Some(path) = &self.token_file else {
            return Ok(None);
        };
        let bytes = std::fs::read(path).map_err(|source| ServerError::File {
            setting: "--token-file",
            path: path.display().to_string(),
            source,
        })?;
        let invalid = |message: String| ServerError::Invalid {
            setting: "--token-file",
            message: format!("{}: {message}", path.display()),
        };
        let text = std::str::from_utf8(&bytes).map_err(|_| {
            invalid("the token is not text (it must be printable ASCII, as gRPC metadata)".into())
        })?;
        let token = text.trim();
        // A client sends the token as gRPC metadata, which carries visible ASCII only: a
        // token with other characters could never be matched.
        if let Some((k, c)) = token.char_indices().find(|&(_, c)| !c.is_ascii_graphic()) {
            return Err(invalid(format!(
                "character {:?} at byte {k} is not printable ASCII (a token is visible ASCII \
                 without spaces: it travels as gRPC metadata)",
                c
            )));
        }
        if token.len() < MIN_TOKEN_BYTES {
            return Err(invalid(format!(
                "the token must be at least {MIN_TOKEN_BYTES} bytes of printable ASCII (got {} \
                 bytes)",
                token.len()
            )));
        }
        Ok(Some(token.to_string()))
    }
}
