//! [`ServerConfig`]: every setting of the server, declared once on its field: its doc
//! comment (the first sentence is the flag's help), its default (`Default`), and its range in
//! one `#[schemars]` attribute, as the env's configuration keys are
//! (`finstab_core::config::settings_of`). From the declaration come the range checks
//! ([`ServerConfig::check`]), the binary's flags ([`ServerConfig::command`]: `--max-envs` is
//! `max_envs`, …), `python -m finstab serve`'s flags and `Server`'s keywords (both through
//! `finstab._core.server_settings_json`), and the manual's table (checked by a test).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::OnceLock;

use finstab_core::config::Setting;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::ServerError;

/// The settings of a server. `Default` holds every default; [`ServerConfig::check`] the
/// rules.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// Where to listen, `HOST:PORT` (default `127.0.0.1:50051`; port 0 takes a free port).
    /// A non-loopback host needs `token_file`.
    pub address: String,
    /// A file whose content (trimmed) is the token every stream must present as gRPC
    /// metadata `authorization: Bearer <token>` (default none: no token asked, loopback
    /// only). At least 16 bytes.
    pub token_file: Option<PathBuf>,
    /// Most envs in one world (default 65 536; 1 – 2^20).
    #[schemars(range(min = 1, max = finstab_core::MAX_ENVS))]
    pub max_envs: usize,
    /// Most worlds one dm_env_rpc connection — one stream — may own at a time (default 16).
    /// gRPC may carry several streams on one TCP connection (a process's channels to one
    /// address share it), each counted on its own; what one client may own over all its
    /// streams is `max_worlds_per_client`.
    #[schemars(range(min = 1, max = 1 << 16))]
    pub max_worlds_per_connection: usize,
    /// Most worlds on the server at a time (default 256).
    #[schemars(range(min = 1, max = 1 << 20))]
    pub max_worlds: usize,
    /// Most envs over all worlds at a time (default 262 144, about 2.7 GB of state).
    #[schemars(range(min = 1, max = 1 << 28))]
    pub max_envs_total: usize,
    /// Most memory all worlds may hold together, bytes (default 0 = half the machine's
    /// memory: the least of its physical memory, its control group's limit and the
    /// process's address-space limit; at most 2^50). A world's memory is computed from its
    /// settings before anything of it is built ([`crate::world::footprint`]: its batch, its
    /// spec and its answers), and a CreateWorld beyond what is left is refused at once with
    /// `RESOURCE_EXHAUSTED` naming this limit and the setting that makes the world large.
    #[schemars(range(min = 0, max = 1u64 << 50), extend("x-unit" = "bytes"))]
    pub max_memory_bytes: u64,
    /// Most memory one world may hold, bytes (default 0 = a quarter of
    /// `max_memory_bytes`; at most 2^50): a CreateWorld beyond it is refused at once, as for
    /// `max_memory_bytes`.
    #[schemars(range(min = 0, max = 1u64 << 50), extend("x-unit" = "bytes"))]
    pub max_world_bytes: u64,
    /// Most streams one client may have open at a time (default 0 = no quota beyond
    /// `max_streams`; at most 65 536). A client is its peer address: with `token_file`
    /// every client presents the same token, which tells nobody apart.
    #[schemars(range(min = 0, max = 1 << 16))]
    pub max_streams_per_client: usize,
    /// Most worlds one client may own at a time, over all its streams (default 0 = no quota
    /// beyond `max_worlds`; at most 2^20).
    #[schemars(range(min = 0, max = 1 << 20))]
    pub max_worlds_per_client: usize,
    /// Most envs one client's worlds may hold together (default 0 = no quota beyond
    /// `max_envs_total`; at most 2^28).
    #[schemars(range(min = 0, max = 1 << 28))]
    pub max_envs_per_client: usize,
    /// Most bytes one client's worlds may hold together, as `max_memory_bytes` counts them
    /// (default 0 = no quota beyond `max_memory_bytes`; at most 2^50).
    #[schemars(range(min = 0, max = 1u64 << 50), extend("x-unit" = "bytes"))]
    pub max_memory_bytes_per_client: u64,
    /// Largest request the server reads, bytes (default 16 MiB; 1 KiB – 1 GiB): larger ones
    /// are refused with an error naming this limit (the stream stays usable up to
    /// [`ServerConfig::transport_limit_bytes`], beyond which the transport ends the stream). Every request is also checked,
    /// before it is decoded, against what its fields may hold (see [`crate::inbound`]).
    #[schemars(range(min = 1024, max = 1 << 30), extend("x-unit" = "bytes"))]
    pub max_message_bytes: usize,
    /// Largest configuration text of a world, bytes (default 1 MiB, finstab-core's
    /// `MAX_CONFIG_BYTES`).
    #[schemars(range(min = 16, max = 1 << 30), extend("x-unit" = "bytes"))]
    pub max_config_bytes: usize,
    /// Answers a stream may have queued for a client that does not read them (default
    /// 16; 1 – 65 536): beyond it the server stops reading that stream's requests (flow
    /// control) until the client catches up.
    #[schemars(range(min = 1, max = 1 << 16))]
    pub max_in_flight: usize,
    /// Bytes of answers a stream may have queued for a client that does not read them
    /// (default 32 MiB; 64 KiB – 2 GiB): as `max_in_flight`, counted in bytes (an answer
    /// larger than this is queued alone).
    #[schemars(range(min = 64 << 10, max = 2usize << 30), extend("x-unit" = "bytes"))]
    pub max_queued_answer_bytes: usize,
    /// Most connections open at a time (default 1024; 1 – 65 536), and never more than the
    /// process's descriptor limit leaves room for (two descriptors each, besides
    /// [`crate::serve::FD_RESERVE`] kept for the server's own files and the accept of a
    /// connection it refuses): a connection beyond it is closed as soon as it is accepted.
    #[schemars(range(min = 1, max = 1 << 16))]
    pub max_connections: usize,
    /// Most connections from one peer address at a time (default 64; 1 – 65 536): one
    /// beyond it is closed as soon as it is accepted, so that one client cannot take the
    /// connections every other needs.
    #[schemars(range(min = 1, max = 1 << 16))]
    pub max_connections_per_peer: usize,
    /// A connection that has not made its first request this long after it was accepted,
    /// s — its TLS handshake and HTTP/2 preface included — is closed (default 10; > 0, at
    /// most 600).
    #[schemars(range(max = 600.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "s"))]
    pub handshake_timeout_s: f64,
    /// Most streams open at a time, over all connections (default 64; 1 – 65 536): a
    /// stream beyond it is refused with `RESOURCE_EXHAUSTED` naming this limit.
    #[schemars(range(min = 1, max = 1 << 16))]
    pub max_streams: usize,
    /// A stream that makes no progress for this long, s — no request arrives, or its
    /// client reads no answer — is ended and its worlds freed (default 600; 0 = never;
    /// at most 1e7).
    #[schemars(range(min = 0.0, max = 1e7), extend("x-unit" = "s"))]
    pub idle_timeout_s: f64,
    /// Costly worlds built at a time (CreateWorld: its batch built on threads of its own,
    /// never on the threads that serve requests); default 0 = half the cores, at least 1;
    /// at most 1024. Besides them one quick builder reads every CreateWorld's settings and
    /// builds the cheap worlds itself (`finstab_server::service::QUICK_BUILD_WORK`).
    #[schemars(range(min = 0, max = 1024))]
    pub max_concurrent_builds: usize,
    /// CreateWorld requests that may wait in the builders' queue (default 64; 1 – 65 536),
    /// besides the one next in line (tower's buffer hands one request to its worker ahead
    /// of the queue): one beyond is refused at once with `RESOURCE_EXHAUSTED` naming this
    /// limit.
    #[schemars(range(min = 1, max = 1 << 16))]
    pub max_queued_builds: usize,
    /// How long a CreateWorld may wait for its builder and be built, s (default 60; > 0,
    /// at most 1e6): beyond it the request is refused with `DEADLINE_EXCEEDED` naming this
    /// limit (a build that already started is cancelled: it stops within about 50 ms).
    #[schemars(range(max = 1e6), extend("exclusiveMinimum" = 0.0, "x-unit" = "s"))]
    pub build_timeout_s: f64,
    /// Worker threads of a large world's batch (default 0 = one per core; worlds below
    /// finstab-core's `MIN_PARALLEL_ENVS` envs always step on one thread).
    #[schemars(range(min = 0, max = finstab_core::MAX_THREADS))]
    pub threads: usize,
    /// PEM certificate chain for TLS (with `tls_key`; default none: plain TCP).
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for TLS (with `tls_cert`).
    pub tls_key: Option<PathBuf>,
    /// Test hooks (a world setting that makes it panic): off, and only for the test suite.
    #[schemars(extend("x-hidden" = true))]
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
            max_memory_bytes: 0,
            max_world_bytes: 0,
            max_streams_per_client: 0,
            max_worlds_per_client: 0,
            max_envs_per_client: 0,
            max_memory_bytes_per_client: 0,
            max_message_bytes: 16 << 20,
            max_config_bytes: finstab_core::config::MAX_CONFIG_BYTES as usize,
            max_in_flight: 16,
            max_queued_answer_bytes: 32 << 20,
            max_connections: 1024,
            max_connections_per_peer: 64,
            handshake_timeout_s: 10.0,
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

/// Every setting as its field declares it (`finstab_core::config::Setting`), in the
/// schema's (alphabetical) order.
pub fn settings() -> &'static [Setting] {
    static SETTINGS: OnceLock<Vec<Setting>> = OnceLock::new();
    SETTINGS.get_or_init(|| finstab_core::config::settings_of(schema()))
}

/// The JSON Schema of [`ServerConfig`] (schemars).
fn schema() -> &'static Value {
    static SCHEMA: OnceLock<Value> = OnceLock::new();
    SCHEMA.get_or_init(|| {
        serde_json::to_value(schemars::schema_for!(ServerConfig)).unwrap_or(Value::Null)
    })
}

/// [`settings`] as JSON for Python (`_core.server_settings_json`): the env config's
/// fields (`finstab_core::config::settings_json_of`) plus `flag`, `help` and `hidden`.
pub fn settings_json() -> Value {
    let mut v = finstab_core::config::settings_json_of(settings());
    if let Value::Array(items) = &mut v {
        for (item, s) in items.iter_mut().zip(settings()) {
            if let Value::Object(m) = item {
                m.insert("flag".into(), Value::from(flag(&s.path)));
                m.insert("help".into(), Value::from(help(s)));
                m.insert("hidden".into(), Value::from(hidden(s)));
            }
        }
    }
    v
}

/// The command-line flag of a setting (`max_envs` → `--max-envs`); `"settings"` for none.
pub fn flag(path: &str) -> &'static str {
    static FLAGS: OnceLock<Vec<(String, String)>> = OnceLock::new();
    let flags = FLAGS.get_or_init(|| {
        settings()
            .iter()
            .map(|s| (s.path.clone(), format!("--{}", s.path.replace('_', "-"))))
            .collect()
    });
    flags
        .iter()
        .find(|(p, _)| p == path)
        .map_or("settings", |(_, f)| f.as_str())
}

/// A flag's help: the first sentence of the setting's doc comment without the default and
/// range it states in words, then the declared range and the default.
fn help(s: &Setting) -> String {
    let text = s.description.replace('\n', " ");
    let mut first = text
        .split(". ")
        .next()
        .unwrap_or(&text)
        .trim_end_matches('.');
    for cut in [" (default", "; default", ": beyond", ": larger", " (with"] {
        if let Some(i) = first.find(cut) {
            first = &first[..i];
        }
    }
    let d = serde_json::to_value(ServerConfig::default()).unwrap_or(Value::Null);
    let default = match d.get(&s.path) {
        Some(Value::Null) | None => "none".to_string(),
        Some(Value::String(t)) => t.clone(),
        Some(v) => v.to_string(),
    };
    match s.range_text() {
        Some(r) => format!("{first} (valid {r}; default {default})"),
        None => format!("{first} (default {default})"),
    }
}

/// Whether a setting is kept off the command line and the docs (`x-hidden`: the test hooks).
fn hidden(s: &Setting) -> bool {
    schema()
        .pointer(&format!("/properties/{}/x-hidden", s.path))
        .and_then(Value::as_bool)
        == Some(true)
}

/// The memory this process may use, bytes: the least of the machine's physical memory,
/// its control group's limit (a container's) and the process's address-space limit
/// (`RLIMIT_AS`), read once (sysinfo, rlimit). 1 GiB if none can be read.
pub fn machine_memory_bytes() -> u64 {
    static BYTES: OnceLock<u64> = OnceLock::new();
    *BYTES.get_or_init(|| {
        let mut least = u64::MAX;
        if let Ok(mut sys) = sysinfo::System::new() {
            sys.refresh_memory();
            if sys.total_memory() > 0 {
                least = least.min(sys.total_memory());
            }
            if let Some(c) = sys.cgroup_limits() {
                if c.total_memory > 0 {
                    least = least.min(c.total_memory);
                }
            }
        }
        if let Ok((soft, _)) = rlimit::Resource::AS.get() {
            if soft != rlimit::INFINITY && soft > 0 {
                least = least.min(soft);
            }
        }
        if least == u64::MAX {
            1 << 30
        } else {
            least
        }
    })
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
        let value = serde_json::to_value(self).map_err(|e| invalid("settings", e.to_string()))?;
        finstab_core::config::check_settings(settings(), &value).map_err(|e| match e {
            finstab_core::ConfigError::Invalid { field, message } => invalid(flag(&field), message),
            other => invalid("settings", other.to_string()),
        })?;
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return Err(invalid(
                "--tls-cert",
                "--tls-cert and --tls-key go together".into(),
            ));
        }
        Ok(addr)
    }

    /// Settings given as JSON (keys the fields; absent ones keep their default), checked
    /// ([`ServerConfig::check`]); an unknown key or a value of the wrong type is refused
    /// naming its flag.
    pub fn from_value(value: &Value) -> Result<ServerConfig, ServerError> {
        let cfg: ServerConfig = serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            let message = e.inner().to_string();
            match message.strip_prefix("unknown field `") {
                Some(rest) => {
                    let name = rest.split('`').next().unwrap_or(rest);
                    let known: Vec<&str> = settings()
                        .iter()
                        .filter(|s| !hidden(s))
                        .map(|s| s.path.as_str())
                        .collect();
                    ServerError::Invalid {
                        setting: "settings",
                        message: format!(
                            "unknown setting {name:?}; the settings are {}",
                            known.join(", ")
                        ),
                    }
                }
                None => ServerError::Invalid {
                    setting: flag(&path),
                    message,
                },
            }
        })?;
        cfg.check()?;
        Ok(cfg)
    }

    /// The binary's command line, one flag per setting (but the test hooks): `--max-envs`
    /// for `max_envs`, its help the first sentence of the field's doc comment and its
    /// default. [`ServerConfig::from_matches`] reads it back.
    pub fn command() -> clap::Command {
        let mut cmd = clap::Command::new("finstab-server")
            .version(env!("CARGO_PKG_VERSION"))
            .about("Serve finstab environments over the network (dm_env_rpc v1 on gRPC).");
        for s in settings().iter().filter(|s| !hidden(s)) {
            cmd = cmd.arg(
                clap::Arg::new(s.path.as_str())
                    .long(flag(&s.path).trim_start_matches("--"))
                    .value_name(match s.kind.as_str() {
                        "integer" => "N",
                        "number" => "X",
                        _ => "TEXT",
                    })
                    .help(help(s))
                    .num_args(1),
            );
        }
        cmd
    }

    /// The settings given on a command line made by [`ServerConfig::command`], checked.
    pub fn from_matches(m: &clap::ArgMatches) -> Result<ServerConfig, ServerError> {
        let mut map = serde_json::Map::new();
        for s in settings().iter().filter(|s| !hidden(s)) {
            let Some(text) = m.get_one::<String>(s.path.as_str()) else {
                continue;
            };
            let bad = |what: &str| ServerError::Invalid {
                setting: flag(&s.path),
                message: format!("expected {what}, got {text:?}"),
            };
            let v = match s.kind.as_str() {
                "integer" => Value::from(text.parse::<u64>().map_err(|_| bad("a whole number"))?),
                "number" => {
                    let x = text.parse::<f64>().map_err(|_| bad("a number"))?;
                    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
                }
                "boolean" => Value::from(text.parse::<bool>().map_err(|_| bad("true or false"))?),
                _ => Value::from(text.clone()),
            };
            map.insert(s.path.clone(), v);
        }
        ServerConfig::from_value(&Value::Object(map))
    }

    /// Worlds built at a time: `max_concurrent_builds`, or half the cores (at least 1)
    /// for 0.
    pub fn concurrent_builds(&self) -> usize {
        match self.max_concurrent_builds {
            0 => std::thread::available_parallelism().map_or(1, |n| (n.get() / 2).max(1)),
            n => n,
        }
    }

    /// The memory all worlds may hold, bytes: `max_memory_bytes`, or for 0 half of
    /// [`machine_memory_bytes`].
    pub fn memory_budget_bytes(&self) -> u64 {
        match self.max_memory_bytes {
            0 => machine_memory_bytes() / 2,
            b => b,
        }
    }

    /// The memory one world may hold, bytes: `max_world_bytes`, or for 0 a quarter of
    /// [`ServerConfig::memory_budget_bytes`]; never more than that.
    pub fn world_budget_bytes(&self) -> u64 {
        let all = self.memory_budget_bytes();
        match self.max_world_bytes {
            0 => all / 4,
            b => b.min(all),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_is_the_declaration() {
        let cmd = ServerConfig::command();
        let longs: Vec<&str> = cmd.get_arguments().filter_map(|a| a.get_long()).collect();
        assert!(longs.contains(&"max-envs") && longs.contains(&"tls-key"));
        assert!(
            !longs.contains(&"test-hooks"),
            "the test hooks are not a flag"
        );
        let m = ServerConfig::command()
            .try_get_matches_from([
                "finstab-server",
                "--max-envs",
                "8",
                "--idle-timeout-s",
                "2.5",
            ])
            .unwrap();
        let c = ServerConfig::from_matches(&m).unwrap();
        assert_eq!((c.max_envs, c.idle_timeout_s), (8, 2.5));
        assert_eq!(c.max_streams, ServerConfig::default().max_streams);
    }

    #[test]
    fn ranges_and_keys_name_the_flag() {
        let err = |v: serde_json::Value| ServerConfig::from_value(&v).unwrap_err().to_string();
        let e = err(serde_json::json!({"max_envs": 0}));
        assert_eq!(e, "--max-envs: 0 is outside the valid range [1, 1048576]");
        let e = err(serde_json::json!({"build_timeout_s": 0.0}));
        assert!(
            e.starts_with("--build-timeout-s: 0 is outside the valid range (0, 1e6] s"),
            "{e}"
        );
        let e = err(serde_json::json!({"max_streams": "8"}));
        assert!(e.starts_with("--max-streams: invalid type"), "{e}");
        let e = err(serde_json::json!({"max_env": 8}));
        assert!(
            e.contains("unknown setting \"max_env\"") && e.contains("max_envs"),
            "{e}"
        );
        let c = ServerConfig {
            idle_timeout_s: f64::NAN,
            ..ServerConfig::default()
        };
        assert!(c
            .check()
            .unwrap_err()
            .to_string()
            .starts_with("--idle-timeout-s: is not a finite"));
        assert_eq!(flag("max_queued_answer_bytes"), "--max-queued-answer-bytes");
    }
}
