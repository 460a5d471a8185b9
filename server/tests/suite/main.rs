//! finstab-server's integration tests as one test binary (one link instead of one per file):
//! the action spec a stream is given (`actions`), the server against the in-process batch,
//! TLS and the binary (`serve`), the trust boundary (`boundary`), the stall guard (`stall`)
//! and the protocol fuzz smoke (`fuzz`). The two that measure time or load the machine run
//! alone ([`common::alone`]); the others share it.
//! `cargo test -p finstab-server --test suite MODULE::` runs one.

mod actions;
mod boundary;

mod common;
mod connections;
mod fuzz;
mod serve;
mod stall;
