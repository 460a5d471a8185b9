//! Typed errors. Every variant names the field, argument or env it is about, so that a
//! front end can turn it into a message a user can act on (`ValueError` / `TypeError` in
//! Python).

use thiserror::Error;

/// A configuration could not be parsed, merged or validated.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// The text is not valid TOML or JSON, or a value has the wrong type.
    ///
    /// `field` is the dotted path of the offending key (`"waves.hs_m"`), empty when the
    /// error is about the document as a whole.
    #[error("{}{message}", field_prefix(field))]
    Parse {
        /// Dotted path of the key, e.g. `"fins.max_rate_deg_s"`; empty for the whole document.
        field: String,
        /// What was wrong, as the parser said it.
        message: String,
    },
    /// A key that the schema does not have.
    #[error("unknown config key `{field}`{}", expected_suffix(expected))]
    UnknownField {
        /// Dotted path of the unknown key.
        field: String,
        /// Keys that are allowed at that place.
        expected: Vec<String>,
    },
    /// A value outside its valid range, or inconsistent with another value.
    #[error("{field}: {message}")]
    Invalid {
        /// Dotted path of the offending key, e.g. `"sim.dt_s"`.
        field: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// A preset name that does not exist.
    #[error("unknown preset `{name}` (known presets: {})", known.join(", "))]
    UnknownPreset {
        /// The name that was asked for.
        name: String,
        /// The names that exist.
        known: Vec<String>,
    },
    /// A configuration file could not be read.
    #[error("cannot read config file `{path}`: {message}")]
    Io {
        /// The path that was asked for.
        path: String,
        /// The operating system's message.
        message: String,
    },
}

fn field_prefix(field: &str) -> String {
    if field.is_empty() || field == "." {
        String::new()
    } else {
        format!("{field}: ")
    }
}

fn expected_suffix(expected: &[String]) -> String {
    if expected.is_empty() {
        String::new()
    } else {
        format!(" (expected one of: {})", expected.join(", "))
    }
}

impl ConfigError {
    /// Shorthand for [`ConfigError::Invalid`].
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        ConfigError::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The dotted path of the field the error is about (empty if none).
    pub fn field(&self) -> &str {
        match self {
            ConfigError::Parse { field, .. }
            | ConfigError::UnknownField { field, .. }
            | ConfigError::Invalid { field, .. } => field,
            ConfigError::UnknownPreset { .. } | ConfigError::Io { .. } => "",
        }
    }
}

/// An operation on a [`crate::BatchEnv`] was refused. Unless the variant says otherwise,
/// the environment's state is exactly as it was before the call.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnvError {
    /// The configuration was rejected.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// An argument has the wrong length.
    #[error("{argument}: expected {expected} values, got {got}")]
    Length {
        /// Name of the argument (`"actions"`, `"seeds"`, `"mask"`, `"configs"`).
        argument: &'static str,
        /// The length that was expected.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// An action is NaN or infinite.
    #[error("actions[{env}, {index}] is not finite ({value})")]
    NonFiniteAction {
        /// Env (row) of the bad action.
        env: usize,
        /// Component (column) of the bad action: 0 = front pair, 1 = rear pair.
        index: usize,
        /// The value that was passed.
        value: f64,
    },
    /// `step` was called before the first `reset`.
    #[error("step() called before reset(): call reset() first")]
    NotReset,
    /// In `AutoresetMode::Disabled`, an env that has ended was stepped again without a reset.
    #[error(
        "env {env} has ended (terminated or truncated) and autoreset is disabled: \
         reset it with reset(mask) before stepping it again"
    )]
    EpisodeEnded {
        /// The env that needs a reset.
        env: usize,
    },
    /// A reset mask selects no env.
    #[error("mask: selects no env (at least one entry must be true)")]
    EmptyMask,
    /// The envs of a batch differ in a field that must be shared (array shapes, spaces).
    #[error(
        "configs[{env}].{field} differs from configs[0].{field}: every env of a batch must share it"
    )]
    IncompatibleConfig {
        /// Index of the first env that differs.
        env: usize,
        /// Dotted path of the field that must be shared.
        field: &'static str,
    },
    /// The physics produced a non-finite state (this is a bug or an absurd configuration).
    /// The env is marked as needing a reset; other envs completed the step.
    #[error("env {env}: the state became non-finite at t = {time_s} s (roll = {roll_rad} rad)")]
    NonFiniteState {
        /// The env whose state blew up.
        env: usize,
        /// Simulation time of the failure, s.
        time_s: f64,
        /// The roll angle that was computed, rad.
        roll_rad: f64,
    },
    /// An argument has a value outside its valid range.
    #[error("{argument}: {message}")]
    InvalidArgument {
        /// Name of the argument (`"width"`, `"height"`).
        argument: &'static str,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// An env index is out of range.
    #[error("{argument}: env index {index} is out of range for {num_envs} envs")]
    IndexOutOfRange {
        /// Name of the argument (`"indices"`).
        argument: &'static str,
        /// The index that was passed.
        index: usize,
        /// Number of envs of the batch.
        num_envs: usize,
    },
    /// `render` was called before the first `reset`.
    #[error("render() called before reset(): call reset() first")]
    RenderBeforeReset,
    /// A thread pool could not be created.
    #[error("num_threads: cannot create a thread pool: {0}")]
    ThreadPool(String),
    /// The memory an argument asks for could not be allocated (the state is unchanged).
    #[error("{argument}: cannot allocate {bytes} bytes ({what})")]
    OutOfMemory {
        /// The argument whose size asked for it (`"num_envs"`, `"indices"`, `"steps"` …).
        argument: &'static str,
        /// How much was asked for, bytes.
        bytes: usize,
        /// What the memory was for.
        what: &'static str,
    },
    /// The state was put into an env of another shape (`set_state`).
    #[error("state: {0}")]
    IncompatibleState(String),
    /// A snapshot ([`crate::engine::snapshot`]) could not be read from its bytes, or does not
    /// fit the batch it was put into.
    #[error(transparent)]
    State(#[from] StateError),
    /// A long computation (a closed-loop run, a solve) was cancelled before it finished
    /// (`finstab_baselines::Cancel`); its partial results are dropped.
    #[error("interrupted: the computation was cancelled before it finished")]
    Interrupted,
}

/// A snapshot of a batch ([`crate::engine::snapshot::Snapshot`]) could not be read from its
/// bytes, or does not fit the batch it was put into. Every message starts with `state:`, then
/// names the field (or the part of the bytes) that is wrong; the batch is unchanged.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum StateError {
    /// The bytes are shorter than the fixed prelude of a state.
    #[error("state: truncated: {len} bytes, fewer than the {min}-byte prelude of a finstab state")]
    Truncated {
        /// Number of bytes given.
        len: usize,
        /// Length of the prelude (magic, format version, checksum).
        min: usize,
    },
    /// The bytes do not start with the magic of a finstab state.
    #[error("state: not a finstab state (the bytes do not start with {expected})")]
    BadMagic {
        /// The magic, as text.
        expected: String,
    },
    /// The state was written in a format version this build does not read.
    #[error(
        "state: format_version: {found} {}, this finstab reads version {supported}",
        if found > supported { "is newer than this finstab (restore it with a finstab at least as new as the one that wrote it)" } else { "is not a version of the format" }
    )]
    Version {
        /// The version in the bytes.
        found: u32,
        /// The version this build reads (and writes).
        supported: u32,
    },
    /// The checksum does not match: the bytes were changed or cut short.
    #[error("state: checksum: the {len} bytes do not match their checksum (they were changed or cut short)")]
    Checksum {
        /// Number of bytes given.
        len: usize,
    },
    /// The state could not be encoded (a bug: encoding into memory does not fail otherwise).
    #[error("state: cannot encode it: {message}")]
    Encode {
        /// The encoder's message.
        message: String,
    },
    /// A part of the bytes could not be decoded.
    #[error("state: {part}: cannot decode it: {message}")]
    Decode {
        /// `"header"` or `"payload"`.
        part: &'static str,
        /// The decoder's message (it names the missing or unexpected field).
        message: String,
    },
    /// The bytes decode, but to an inconsistent state (its parts do not fit its configs).
    #[error("state: {field}: {message}")]
    Invalid {
        /// What is inconsistent (`"hot"`, `"engine.blocks"`, `"configs[0]"` …).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The state does not fit the batch it was put into.
    #[error("state: {field}: {message}")]
    Mismatch {
        /// What differs: `"num_envs"`, `"autoreset_mode"`, `"config"` (the message names the
        /// env and the key) or `"residual"`.
        field: String,
        /// How it differs, the state's value first.
        message: String,
    },
}

/// Reserves room for `n` more elements in `v`, or returns [`EnvError::OutOfMemory`] naming
/// `argument` if it cannot be allocated (instead of aborting the process).
pub fn try_reserve<T>(
    v: &mut Vec<T>,
    n: usize,
    argument: &'static str,
    what: &'static str,
) -> Result<(), EnvError> {
    v.try_reserve_exact(n).map_err(|_| EnvError::OutOfMemory {
        argument,
        bytes: n.saturating_mul(std::mem::size_of::<T>()),
        what,
    })
}

/// A vector of `n` copies of `value`, or [`EnvError::OutOfMemory`] naming `argument` if it
/// cannot be allocated (instead of aborting the process).
pub fn try_vec<T: Clone>(
    n: usize,
    value: T,
    argument: &'static str,
    what: &'static str,
) -> Result<Vec<T>, EnvError> {
    let mut v = Vec::new();
    try_reserve(&mut v, n, argument, what)?;
    v.resize(n, value);
    Ok(v)
}
