//! The guard of issue 26's goal: while other clients send worst-case configurations within
//! every limit (the costliest texts to read, packed into the largest messages, and the
//! largest valid world), a 1-env Step's worst latency stays under 100 ms, and shutdown
//! still returns within its documented time. The benchmark with the numbers is
//! `cargo run --release -p finstab-server --example stall` (docs/serving.md).

use crate::common;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::ServerConfig;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn worst_case_configurations_do_not_stall_another_clients_steps() {
    let _machine = crate::common::alone().await;
    let cfg = ServerConfig::default();
    let mut server = server(cfg.clone());
    let addr = server.local_addr;
    let requests = Arc::new(attack::requests(&cfg));
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let mut attackers = Vec::new();
    for k in 0..3 {
        let (requests, stop, sent) = (Arc::clone(&requests), Arc::clone(&stop), Arc::clone(&sent));
        attackers.push(tokio::spawn(async move {
            let mut c = Client::connect(addr).await;
            let mut i = k;
            while !stop.load(Ordering::Relaxed) {
                let (_, bytes) = &requests[i % requests.len()];
                i += 1;
                if c.tx.send(bytes.clone()).await.is_err() {
                    break;
                }
                sent.fetch_add(1, Ordering::Relaxed);
                let Ok(Some(answer)) = c.rx.message().await else {
                    break;
                };
                if let Some(Resp::CreateWorld(w)) = answer.payload {
                    let destroy = encode(Req::DestroyWorld(DestroyWorldRequest {
                        world_name: w.world_name,
                    }));
                    if c.tx.send(destroy).await.is_err() || c.rx.message().await.is_err() {
                        break;
                    }
                }
            }
        }));
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let took = attack::victim_steps(addr, Duration::from_secs(5)).await;
    let (steps, worst) = (took.len(), took.iter().copied().max().unwrap_or_default());
    let attacks = sent.load(Ordering::Relaxed);
    eprintln!(
        "{steps} 1-env steps, worst {:.1} ms, while {attacks} worst-case requests were sent",
        worst.as_secs_f64() * 1e3
    );
    assert!(attacks >= 3, "the attack ran ({attacks} requests)");
    assert!(
        worst < Duration::from_millis(100),
        "a 1-env step took {worst:?} during the attack"
    );
    // Shutdown during the attack, within its documented time.
    let t0 = Instant::now();
    tokio::task::spawn_blocking(move || server.shutdown())
        .await
        .unwrap()
        .unwrap();
    let took = t0.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    assert!(
        took < finstab_server::serve::SHUTDOWN_GRACE_S + 0.2,
        "shutdown took {took} s during the attack"
    );
    for a in attackers {
        let _ = tokio::time::timeout(WAIT, a).await;
    }
}
