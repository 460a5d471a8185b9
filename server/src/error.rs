//! Errors of the server: one request refused ([`RequestError`], sent back as a
//! `google.rpc.Status` in the stream, which stays open), and the server failing to start
//! ([`ServerError`]).

use thiserror::Error;

/// gRPC status codes (`google.rpc.Code`) the server answers with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Code {
    /// The operation was cancelled: a build nobody waits for any more (`CANCELLED`, 1).
    Cancelled = 1,
    /// A request's content is malformed or out of range (`INVALID_ARGUMENT`, 3).
    InvalidArgument = 3,
    /// A request waited longer than a limit allows, e.g. a CreateWorld for a builder
    /// (`DEADLINE_EXCEEDED`, 4).
    DeadlineExceeded = 4,
    /// An unknown world or UID (`NOT_FOUND`, 5).
    NotFound = 5,
    /// A world belongs to another connection (`PERMISSION_DENIED`, 7).
    PermissionDenied = 7,
    /// A limit was reached (`RESOURCE_EXHAUSTED`, 8).
    ResourceExhausted = 8,
    /// The request does not fit the stream's state, e.g. a step before joining a world
    /// (`FAILED_PRECONDITION`, 9).
    FailedPrecondition = 9,
    /// The request is not implemented (`UNIMPLEMENTED`, 12).
    Unimplemented = 12,
    /// A world failed inside (a panic): it is poisoned (`INTERNAL`, 13).
    Internal = 13,
}

/// One request refused: the stream answers it with this status and stays usable; the
/// worlds are unchanged.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
#[error("{message}")]
pub struct RequestError {
    /// The status code.
    pub code: Code,
    /// What was wrong, naming the setting, tensor, UID or limit.
    pub message: String,
}

impl RequestError {
    /// A refusal with `code` and `message`.
    pub fn new(code: Code, message: impl Into<String>) -> Self {
        RequestError {
            code,
            message: message.into(),
        }
    }
    /// `INVALID_ARGUMENT`.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(Code::InvalidArgument, message)
    }
    /// `NOT_FOUND`.
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(Code::NotFound, message)
    }
    /// `FAILED_PRECONDITION`.
    pub fn precondition(message: impl Into<String>) -> Self {
        Self::new(Code::FailedPrecondition, message)
    }
    /// `RESOURCE_EXHAUSTED`, naming the limit (its flag) and its value.
    pub fn limit(what: &str, flag: &str, value: impl std::fmt::Display) -> Self {
        Self::new(
            Code::ResourceExhausted,
            format!("{what}: the limit {flag} = {value} is reached"),
        )
    }
}

impl From<finstab_core::EnvError> for RequestError {
    fn from(e: finstab_core::EnvError) -> Self {
        use finstab_core::EnvError as E;
        let code = match &e {
            E::OutOfMemory { .. } => Code::ResourceExhausted,
            E::NotReset | E::EpisodeEnded { .. } => Code::FailedPrecondition,
            E::NonFiniteState { .. } => Code::Internal,
            _ => Code::InvalidArgument,
        };
        RequestError::new(code, e.to_string())
    }
}

impl From<finstab_core::ConfigError> for RequestError {
    fn from(e: finstab_core::ConfigError) -> Self {
        RequestError::invalid(format!("config: {e}"))
    }
}

/// The server could not start (or failed while serving).
#[derive(Debug, Error)]
pub enum ServerError {
    /// A setting of [`crate::ServerConfig`] is invalid (names the setting).
    #[error("{setting}: {message}")]
    Invalid {
        /// The setting (its command-line flag).
        setting: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The address could not be bound.
    #[error("--address {address}: cannot listen ({source})")]
    Bind {
        /// The address.
        address: String,
        /// The error of the operating system.
        source: std::io::Error,
    },
    /// A file (token, certificate, key) could not be read.
    #[error("{setting} {path}: {source}")]
    File {
        /// The setting naming the file.
        setting: &'static str,
        /// Its path.
        path: String,
        /// The error of the operating system.
        source: std::io::Error,
    },
    /// The transport (TLS set-up, the runtime) failed.
    #[error("server: {0}")]
    Transport(String),
}

/// An error with its sources, `a: b: c` (tonic's transport errors say only "transport
/// error" on their own).
pub fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(x) = src {
        s.push_str(": ");
        s.push_str(&x.to_string());
        src = x.source();
    }
    s
}
