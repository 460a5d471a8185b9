//! finstab as an environment server: the dm_env_rpc v1 protocol (DeepMind's
//! agent–environment protocol: one bidirectional gRPC stream per client) served with tonic,
//! each world one [`finstab_core::BatchEnv`].
//!
//! - [`start`] a server with a [`ServerConfig`] (every setting, its default and its limit);
//!   the binary `finstab-server` and `python -m finstab serve` take the same flags.
//! - A world is created with the settings `config` (a preset name, or TOML or JSON text;
//!   several texts with `config_index` for per-env configurations), `num_envs` (default 1),
//!   `seed` (env i gets seed + i), `autoreset_mode` (`next_step`, `same_step`, `disabled`)
//!   and `shared` (default false: only the creating stream may use it). Its actions and
//!   observations are listed in [`catalog`].
//! - A stream joins a world with the setting `float64_actions` (default false): the default
//!   action spec has the one action `action` (float32, bounds −1 to 1), so that a generic
//!   dm_env agent filling every key of it works; with `float64_actions = true` the stream's
//!   spec also lists `action_f64` (float64, unrounded), which finstab's own clients send.
//! - A 1-env world in `next_step` or `disabled` mode follows dm_env: an ended episode is
//!   reported as `TERMINATED` (discount 0 if it terminated, 1 if it was truncated), and the
//!   next step starts a new episode (its actions ignored). Larger worlds and `same_step`
//!   worlds autoreset inside and stay `RUNNING`, as Gymnasium's vector envs do.
//! - The first step after JoinWorld, Reset or ResetWorld ignores its actions and returns
//!   the current observations (the protocol's rule); the values of the actions of the
//!   stream's spec are checked all the same.
//! - Security: loopback unless a token is set; the token is checked before anything else;
//!   world names are 128 random bits and a world is visible only to its creator unless
//!   `shared`; every limit is a setting, and a refusal names it. Connections are a budget
//!   ([`connection::Gate`]: per peer address and for the server, within the descriptor
//!   limit), and one that makes no request within `--handshake-timeout-s` is closed.
#![warn(missing_docs)]

pub mod catalog;
pub mod client;
pub mod config;
pub mod connection;
pub mod error;
pub mod inbound;
pub mod serve;
pub mod service;
pub mod tensor;
pub mod world;

pub use config::ServerConfig;
pub use error::{Code, RequestError, ServerError};
pub use serve::{start, Running};
pub use service::Stats;

/// The protocol's messages and the service, generated from `proto/` by tonic's prost build.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod proto {
    /// `dm_env_rpc.v1`.
    pub mod dm_env_rpc {
        /// Version 1 of the protocol.
        pub mod v1 {
            tonic::include_proto!("dm_env_rpc.v1");
        }
    }
    /// `google.rpc`.
    pub mod google {
        /// `google.rpc.Status`.
        pub mod rpc {
            tonic::include_proto!("google.rpc");
        }
    }
}
