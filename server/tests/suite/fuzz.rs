//! A short smoke of the protocol fuzzer (`tests/suite/common/fuzz.rs`) against a server in this
//! process: thousands of random well-formed and malformed requests and chaos streams; the
//! server lives, serves a fresh client after every batch, its world matches a twin that
//! saw only what it accepted, and no world or stream is left behind. The long run is the
//! `fuzz` example (docs/serving.md).

use crate::common;

use std::time::Duration;

use common::*;
use finstab_server::ServerConfig;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_protocol_fuzzer_finds_nothing() {
    let _machine = crate::common::alone().await;
    let cfg = ServerConfig {
        idle_timeout_s: 30.0,
        ..ServerConfig::default()
    };
    let limit = cfg.transport_limit_bytes();
    let mut server = server(cfg);
    let addr = server.local_addr;
    let rss0 = rss_bytes();
    let report = fuzz::run(addr, 26, Duration::from_secs(8), 200, limit, || true)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "{report:?}; test process RSS {} -> {} MB",
        rss0 >> 20,
        rss_bytes() >> 20
    );
    assert!(report.batches >= 2 && report.requests > 1000, "{report:?}");
    assert!(report.refused > 100 && report.accepted > 0, "{report:?}");
    assert!(server.is_serving());
    // Every chaos stream is gone; only the fuzzer's last pair of worlds may remain.
    tokio::time::sleep(Duration::from_millis(200)).await;
    wait_for("chaos streams to be freed", || {
        server.stats().connections <= 2
    })
    .await;
    server.shutdown().unwrap();
    assert_eq!(server.stats().worlds, 0);
}
