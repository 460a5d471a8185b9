//! The server end to end over loopback, with a tonic client: the binary's first line and
//! its graceful SIGTERM, the refusal of a public address without a token, TLS, and a world's
//! trajectory against the same `BatchEnv` run in-process (bit for bit).

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use finstab_core::{AutoresetMode, BatchEnv, Config, Seeds, OBS_DIM};
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::tensor::Payload;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::{tensor, ServerConfig};

type Stream = finstab_server::client::Halves;

/// A stream of the server's own client on `channel`.
async fn open(channel: tonic::transport::Channel) -> Stream {
    finstab_server::client::open(channel, None, 4)
        .await
        .expect("process")
}

async fn call(s: &mut Stream, p: Req) -> Resp {
    s.0.send(finstab_server::client::encode(p))
        .await
        .expect("send");
    let m = tokio::time::timeout(Duration::from_secs(10), s.1.message())
        .await
        .expect("an answer in time")
        .expect("a message")
        .expect("not the end");
    m.payload.expect("a payload")
}

async fn create_join(
    s: &mut Stream,
    settings: HashMap<String, Tensor>,
    join: HashMap<String, Tensor>,
) -> ActionObservationSpecs {
    let Resp::CreateWorld(c) = call(s, Req::CreateWorld(CreateWorldRequest { settings })).await
    else {
        panic!("create")
    };
    let Resp::JoinWorld(j) = call(
        s,
        Req::JoinWorld(JoinWorldRequest {
            world_name: c.world_name,
            settings: join,
        }),
    )
    .await
    else {
        panic!("join")
    };
    j.specs.expect("specs")
}

fn uid(specs: &ActionObservationSpecs, name: &str) -> u64 {
    *specs
        .observations
        .iter()
        .find(|(_, s)| s.name == name)
        .expect(name)
        .0
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_world_steps_exactly_as_the_batch_in_process() {
    let _machine = crate::common::shared().await;
    let mut server = finstab_server::start(ServerConfig {
        address: "127.0.0.1:0".into(),
        ..ServerConfig::default()
    })
    .expect("start");
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{}", server.local_addr))
        .unwrap()
        .connect()
        .await
        .expect("connect");
    let mut s = open(ch).await;
    let n = 4usize;
    let toml = "preset = \"train\"\n[sim]\nepisode_s = 3.0\n";
    let settings: HashMap<String, Tensor> = [
        (
            "config".to_string(),
            tensor::strings(vec![toml.into()], &[1]),
        ),
        ("num_envs".to_string(), tensor::int64s(vec![n as i64], &[])),
        ("seed".to_string(), tensor::int64s(vec![42], &[])),
        (
            "autoreset_mode".to_string(),
            tensor::strings(vec!["same_step".into()], &[1]),
        ),
    ]
    .into_iter()
    .collect();
    // float64 actions (as finstab's own client sends them): bit for bit.
    let specs = create_join(&mut s, settings, crate::common::float64_actions()).await;
    let (obs, rew, roll) = (
        uid(&specs, "observation"),
        uid(&specs, "reward"),
        uid(&specs, "roll_rad"),
    );
    let cfg = Config::from_toml_str(toml).unwrap();
    let mut local = BatchEnv::new(n, &cfg, AutoresetMode::SameStep, 1).unwrap();
    local.reset(Seeds::Base(42), None).unwrap();
    let mut ended = 0;
    for t in 0..80 {
        let a: Vec<f64> = (0..2 * n)
            .map(|k| ((t * 7 + k * 3) % 11) as f64 / 5.0 - 1.0)
            .collect();
        let mut actions = HashMap::new();
        if t > 0 {
            local.step(&a).unwrap();
            actions.insert(2, tensor::doubles(a.clone(), &[n, 2]));
        }
        let Resp::Step(r) = call(
            &mut s,
            Req::Step(StepRequest {
                actions,
                requested_observations: vec![obs, rew, roll],
            }),
        )
        .await
        else {
            panic!("step {t}")
        };
        assert_eq!(r.state, EnvironmentStateType::Running as i32);
        let Some(Payload::Floats(o)) = &r.observations[&obs].payload else {
            panic!()
        };
        assert_eq!(o.array.len(), n * OBS_DIM);
        assert_eq!(&o.array[..], local.observations(), "step {t}");
        let Some(Payload::Doubles(rw)) = &r.observations[&rew].payload else {
            panic!()
        };
        let Some(Payload::Doubles(rl)) = &r.observations[&roll].payload else {
            panic!()
        };
        for i in 0..n {
            assert_eq!(rw.array[i].to_bits(), local.reward(i).to_bits());
            assert_eq!(rl.array[i].to_bits(), local.info(i).roll_rad.to_bits());
            ended += usize::from(local.terminated(i) || local.truncated(i));
        }
    }
    assert!(ended >= n, "episodes ended: {ended}");
    assert_eq!(server.stats().worlds, 1);
    drop(s);
    let t0 = Instant::now();
    while server.stats().worlds != 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the world is not freed"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server.shutdown().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_clients_that_trust_its_certificate() {
    let _machine = crate::common::shared().await;
    let (cert, key, pem) = crate::common::self_signed("tls");
    let dir = cert.parent().map(std::path::Path::to_path_buf).unwrap();
    let mut server = finstab_server::start(ServerConfig {
        address: "127.0.0.1:0".into(),
        tls_cert: Some(cert.clone()),
        tls_key: Some(key.clone()),
        ..ServerConfig::default()
    })
    .expect("start with TLS");
    let port = server.local_addr.port();
    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(pem))
        .domain_name("localhost");
    let ch = tonic::transport::Endpoint::from_shared(format!("https://127.0.0.1:{port}"))
        .unwrap()
        .tls_config(tls)
        .unwrap()
        .connect()
        .await
        .expect("TLS connect");
    let mut s = open(ch).await;
    let specs = create_join(&mut s, HashMap::new(), HashMap::new()).await;
    assert!(specs.observations.len() > 40);
    // A plain-text client gets nothing from a TLS server: an error, or no answer at all.
    let plain = async {
        let ch = tonic::transport::Endpoint::from_shared(format!("http://127.0.0.1:{port}"))
            .unwrap()
            .connect()
            .await?;
        finstab_server::client::open(ch, None, 1)
            .await
            .map(|_| ())
            .map_err(|e| Box::new(e) as Box<dyn std::error::Error>)
    };
    let served = matches!(
        tokio::time::timeout(Duration::from_secs(3), plain).await,
        Ok(Ok(()))
    );
    assert!(!served, "a plain-text client was served by a TLS server");
    server.shutdown().unwrap();
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_binary_prints_its_address_and_stops_on_sigterm() {
    let _machine = crate::common::shared_blocking();
    let mut child = Command::new(env!("CARGO_BIN_EXE_finstab-server"))
        .args(["--address", "127.0.0.1:0", "--max-envs", "32"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .expect(&line)
        .to_string();
    assert!(
        addr.starts_with("127.0.0.1:") && !addr.ends_with(":0"),
        "{addr}"
    );
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            assert!(s.success(), "exit status {s}");
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no graceful stop");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn the_binary_refuses_a_public_address_without_a_token() {
    let _machine = crate::common::shared_blocking();
    let out = Command::new(env!("CARGO_BIN_EXE_finstab-server"))
        .args(["--address", "0.0.0.0:0"])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--token-file"), "{err}");
}
