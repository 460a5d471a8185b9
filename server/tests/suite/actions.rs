//! The action spec a stream is given (issue 27, item 7): by default the one action `action`,
//! so that a generic dm_env agent — which fills every key of its action spec, e.g. with
//! `spec.generate_value()` — is served; `action_f64` only in the spec of a stream that joined
//! with `float64_actions = true` (finstab's own clients), where sending both is refused
//! naming the fix. On loopback, every wait bounded.

use crate::common;

use std::collections::HashMap;

use common::*;
use finstab_server::proto::dm_env_rpc::v1::environment_request::Payload as Req;
use finstab_server::proto::dm_env_rpc::v1::environment_response::Payload as Resp;
use finstab_server::proto::dm_env_rpc::v1::tensor::Payload;
use finstab_server::proto::dm_env_rpc::v1::tensor_spec::value::Payload as Bound;
use finstab_server::proto::dm_env_rpc::v1::*;
use finstab_server::{tensor, Code, ServerConfig};
use rand::{RngExt, SeedableRng};

/// A world of `num_envs` envs of 2 s episodes (20 steps).
fn settings(num_envs: i64, shared: bool) -> HashMap<String, Tensor> {
    [
        (
            "config".to_string(),
            string("preset = \"realistic\"\n[sim]\nepisode_s = 2.0\n"),
        ),
        ("num_envs".to_string(), int(num_envs)),
        ("seed".to_string(), int(11)),
        ("shared".to_string(), tensor::bools(vec![shared], &[])),
    ]
    .into_iter()
    .collect()
}

/// A spec's scalar bound (the server declares one value, broadcast over the shape).
fn bound(v: &Option<tensor_spec::Value>) -> Option<f64> {
    match v.as_ref()?.payload.as_ref()? {
        Bound::Floats(a) => a.array.first().map(|&x| f64::from(x)),
        Bound::Doubles(a) => a.array.first().copied(),
        _ => None,
    }
}

/// A tensor filling `spec` as a generic agent would: every element `pick(lo, hi)` (the
/// declared bounds, or None), in the spec's dtype and shape.
fn fill(spec: &TensorSpec, pick: &mut impl FnMut(Option<f64>, Option<f64>) -> f64) -> Tensor {
    let dims: Vec<usize> = spec.shape.iter().map(|&d| d as usize).collect();
    let n: usize = dims.iter().product();
    let (lo, hi) = (bound(&spec.min), bound(&spec.max));
    let values: Vec<f64> = (0..n).map(|_| pick(lo, hi)).collect();
    match DataType::try_from(spec.dtype) {
        Ok(DataType::Float) => tensor::floats(values.iter().map(|&x| x as f32).collect(), &dims),
        Ok(DataType::Double) => tensor::doubles(values, &dims),
        d => panic!("{}: an action of dtype {d:?}", spec.name),
    }
}

/// Every action of `specs`, each filled by `pick`.
fn every_action(
    specs: &ActionObservationSpecs,
    pick: &mut impl FnMut(Option<f64>, Option<f64>) -> f64,
) -> HashMap<u64, Tensor> {
    specs
        .actions
        .iter()
        .map(|(&u, s)| (u, fill(s, pick)))
        .collect()
}

async fn step(c: &mut Client, actions: HashMap<u64, Tensor>, obs: u64) -> Resp {
    c.call(Req::Step(StepRequest {
        actions,
        requested_observations: vec![obs],
    }))
    .await
}

fn names(specs: &ActionObservationSpecs) -> Vec<(u64, &str)> {
    let mut v: Vec<(u64, &str)> = specs
        .actions
        .iter()
        .map(|(&u, s)| (u, s.name.as_str()))
        .collect();
    v.sort_unstable();
    v
}

/// The default spec has the one action `action` (float32, bounds −1 to 1): an agent that
/// sends every action of its spec, at the lower bound (dm_env's `generate_value()`) or at
/// random within the bounds, steps a 1-env and a 3-env world, over episode ends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_generic_agent_filling_every_action_of_the_default_spec_steps() {
    let _machine = common::shared().await;
    let mut server = server(ServerConfig::default());
    let mut c = Client::connect(server.local_addr).await;
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(27);
    for n in [1usize, 3] {
        let (world, specs) = c.create_join(settings(n as i64, false)).await;
        assert_eq!(names(&specs), [(1, "action")], "{n} envs");
        let a = &specs.actions[&1];
        assert_eq!(a.dtype, DataType::Float as i32);
        let want: Vec<i32> = if n == 1 { vec![2] } else { vec![n as i32, 2] };
        assert_eq!(a.shape, want);
        assert_eq!((bound(&a.min), bound(&a.max)), (Some(-1.0), Some(1.0)));
        let (obs, last) = (uid(&specs, "observation"), uid(&specs, "episode.ended"));
        let mut ended = 0;
        for t in 0..50 {
            let actions = if t % 2 == 0 {
                every_action(&specs, &mut |lo, _| lo.unwrap_or(0.0))
            } else {
                every_action(&specs, &mut |lo, hi| {
                    r.random_range(lo.unwrap_or(-1.0)..=hi.unwrap_or(1.0))
                })
            };
            let answer = c
                .call(Req::Step(StepRequest {
                    actions,
                    requested_observations: vec![obs, last],
                }))
                .await;
            let Resp::Step(r) = answer else {
                panic!("{n} envs, step {t}: {answer:?}")
            };
            let Some(Payload::Bools(e)) = &r.observations[&last].payload else {
                panic!("episode.ended")
            };
            ended += e.array.iter().filter(|&&x| x).count();
        }
        // Steps 1-20 and 22-41 (the first of a sequence and the autoreset ignore theirs).
        assert_eq!(ended, 2 * n, "{n} envs: episodes ended");
        // A Reset answers the same spec.
        let Resp::Reset(reset) = c
            .call(Req::Reset(ResetRequest {
                settings: HashMap::new(),
            }))
            .await
        else {
            panic!("reset")
        };
        assert_eq!(reset.specs.as_ref().map(names), Some(vec![(1, "action")]));
        c.call(Req::LeaveWorld(LeaveWorldRequest {})).await;
        c.call(Req::DestroyWorld(DestroyWorldRequest { world_name: world }))
            .await;
    }
    server.shutdown().unwrap();
}

/// `float64_actions = true` adds `action_f64` (UID 2, float64, no bounds) to that stream's
/// spec only — on a `shared` world another stream keeps the default — and lets it send
/// float64 actions, out of range too (clipped by the env); sending both is refused naming
/// the setting; a stream that did not opt in is told to; bad join settings are named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn float64_actions_are_a_join_setting_of_the_stream() {
    let _machine = common::shared().await;
    let mut server = server(ServerConfig::default());
    let mut a = Client::connect(server.local_addr).await;
    let mut b = Client::connect(server.local_addr).await;
    let n = 2;
    let (world, a_specs) = a
        .create_join_with(settings(n, true), float64_actions())
        .await;
    assert_eq!(names(&a_specs), [(1, "action"), (2, "action_f64")]);
    let f = &a_specs.actions[&2];
    assert_eq!(f.dtype, DataType::Double as i32);
    assert_eq!(f.shape, [2, 2]);
    assert!(f.min.is_none() && f.max.is_none());
    let join = |settings: HashMap<String, Tensor>| {
        Req::JoinWorld(JoinWorldRequest {
            world_name: world.clone(),
            settings,
        })
    };
    // Bad join settings are named, and change nothing.
    for (s, want) in [
        (
            [("float64_actions".to_string(), int(1))]
                .into_iter()
                .collect(),
            "float64_actions: expected dtype BOOL",
        ),
        (
            [("float64".to_string(), tensor::bools(vec![true], &[]))]
                .into_iter()
                .collect(),
            "settings: unknown join setting \"float64\" (known: float64_actions)",
        ),
    ] {
        let r = b.call(join(s)).await;
        let (code, msg) = refusal(&r).unwrap_or_else(|| panic!("{r:?}"));
        assert_eq!(code, Code::InvalidArgument as i32, "{msg}");
        assert!(msg.starts_with(want), "{msg}");
    }
    let Resp::JoinWorld(j) = b.call(join(HashMap::new())).await else {
        panic!("join")
    };
    let b_specs = j.specs.expect("specs");
    assert_eq!(names(&b_specs), [(1, "action")]);
    assert_eq!(b_specs.observations, a_specs.observations);
    let obs = uid(&a_specs, "observation");
    let doubles = |x: f64| tensor::doubles(vec![x, -x, x, -x], &[2, 2]);
    let floats = |x: f32| tensor::floats(vec![x, -x, x, -x], &[2, 2]);
    // The first step of each stream's sequence ignores its actions.
    for c in [&mut a, &mut b] {
        assert!(matches!(step(c, HashMap::new(), obs).await, Resp::Step(_)));
    }
    // The opted-in stream: float64 actions, out of range too; a generic agent filling its
    // spec sends both and is refused naming the setting.
    for x in [0.25, 1.5] {
        let r = step(&mut a, [(2, doubles(x))].into_iter().collect(), obs).await;
        assert!(matches!(r, Resp::Step(_)), "{x}: {r:?}");
    }
    let both = every_action(&a_specs, &mut |_, _| 0.0);
    assert_eq!(both.len(), 2);
    let r = step(&mut a, both, obs).await;
    let (code, msg) = refusal(&r).unwrap_or_else(|| panic!("{r:?}"));
    assert_eq!(code, Code::InvalidArgument as i32, "{msg}");
    assert!(
        msg.starts_with("actions: send action or action_f64, not both")
            && msg.contains("float64_actions"),
        "{msg}"
    );
    // The other stream: the float32 action; action_f64 is not in its spec, and the refusal
    // says how to get it.
    let r = step(&mut b, [(1, floats(0.5))].into_iter().collect(), obs).await;
    assert!(matches!(r, Resp::Step(_)), "{r:?}");
    for actions in [
        [(2, doubles(0.5))].into_iter().collect::<HashMap<_, _>>(),
        [(1, floats(0.5)), (2, doubles(0.5))].into_iter().collect(),
    ] {
        let r = step(&mut b, actions, obs).await;
        let (code, msg) = refusal(&r).unwrap_or_else(|| panic!("{r:?}"));
        assert_eq!(code, Code::NotFound as i32, "{msg}");
        assert!(
            msg.starts_with("actions: UID 2 (action_f64) is not in this stream's action spec")
                && msg.contains("float64_actions = true"),
            "{msg}"
        );
    }
    let r = step(&mut b, [(1, floats(1.5))].into_iter().collect(), obs).await;
    let (_, msg) = refusal(&r).unwrap_or_else(|| panic!("{r:?}"));
    assert!(msg.contains("float64_actions = true"), "{msg}");
    // Reset answers each stream its own spec.
    for (c, want) in [
        (&mut a, vec![(1, "action"), (2, "action_f64")]),
        (&mut b, vec![(1, "action")]),
    ] {
        let Resp::Reset(reset) = c
            .call(Req::Reset(ResetRequest {
                settings: HashMap::new(),
            }))
            .await
        else {
            panic!("reset")
        };
        assert_eq!(reset.specs.as_ref().map(names), Some(want));
    }
    // The setting is the stream's join: leave, join without it, and action_f64 is gone.
    a.call(Req::LeaveWorld(LeaveWorldRequest {})).await;
    let Resp::JoinWorld(j) = a.call(join(HashMap::new())).await else {
        panic!("join")
    };
    assert_eq!(j.specs.as_ref().map(names), Some(vec![(1, "action")]));
    server.shutdown().unwrap();
}

/// A float64 action equal to a float32 one steps the world exactly as the float32 action
/// does (the opt-in changes the encoding, not the command).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_float64_action_commands_what_the_same_float32_action_commands() {
    let _machine = common::shared().await;
    let mut server = server(ServerConfig::default());
    let mut f64s = Client::connect(server.local_addr).await;
    let mut f32s = Client::connect(server.local_addr).await;
    let (_, specs) = f64s
        .create_join_with(settings(3, false), float64_actions())
        .await;
    f32s.create_join(settings(3, false)).await;
    let obs = uid(&specs, "observation");
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for t in 0..30 {
        let a: Vec<f32> = (0..6).map(|_| r.random_range(-1.0f32..=1.0)).collect();
        let (x, y) = if t == 0 {
            (HashMap::new(), HashMap::new())
        } else {
            (
                [(
                    2,
                    tensor::doubles(a.iter().map(|&v| f64::from(v)).collect(), &[3, 2]),
                )]
                .into_iter()
                .collect(),
                [(1, tensor::floats(a, &[3, 2]))].into_iter().collect(),
            )
        };
        let (Resp::Step(x), Resp::Step(y)) =
            (step(&mut f64s, x, obs).await, step(&mut f32s, y, obs).await)
        else {
            panic!("step {t}")
        };
        assert_eq!(x.observations, y.observations, "step {t}");
    }
    server.shutdown().unwrap();
}

/// The first Step of a sequence (after JoinWorld, after a Reset) ignores its actions, but
/// refuses a bad value of an action of the stream's spec as every later step does (issue
/// 41.5): NaN, a string, a wrong shape, out of bounds are each INVALID_ARGUMENT, and the
/// refused request changes nothing (the next step is still the sequence's first). A UID
/// outside the spec is ignored on the first step, as dm_env_rpc's compliance suite requires
/// (`test_first_step_actions_are_ignored`), and refused on every later one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_first_step_of_a_sequence_checks_its_actions_like_any_other() {
    let _machine = common::shared().await;
    let mut server = server(ServerConfig::default());
    let mut c = Client::connect(server.local_addr).await;
    let (world, specs) = c.create_join(settings(3, false)).await;
    let obs = uid(&specs, "observation");
    let bad: Vec<(&str, HashMap<u64, Tensor>, Code)> = vec![
        (
            "NaN",
            [(1, tensor::floats(vec![f32::NAN; 6], &[3, 2]))].into(),
            Code::InvalidArgument,
        ),
        (
            "a string",
            [(1, string("left"))].into(),
            Code::InvalidArgument,
        ),
        (
            "a wrong shape",
            [(1, tensor::floats(vec![0.0; 4], &[2, 2]))].into(),
            Code::InvalidArgument,
        ),
        (
            "out of bounds",
            [(1, tensor::floats(vec![2.0; 6], &[3, 2]))].into(),
            Code::InvalidArgument,
        ),
    ];
    // UIDs outside the stream's spec: ignored on the first step only.
    let outside: Vec<HashMap<u64, Tensor>> = vec![
        [(99, tensor::floats(vec![0.0; 6], &[3, 2]))].into(),
        [(2, tensor::doubles(vec![0.0; 6], &[3, 2]))].into(), // action_f64, not asked for
    ];
    // A reference world of the same settings, never sent a bad step.
    let mut r = Client::connect(server.local_addr).await;
    r.create_join(settings(3, false)).await;
    let reseed = || ResetRequest {
        settings: [("seed".to_string(), int(5))].into_iter().collect(),
    };
    for when in ["after JoinWorld", "after Reset"] {
        for (what, actions, code) in &bad {
            let answer = step(&mut c, actions.clone(), obs).await;
            let (got, message) =
                refusal(&answer).unwrap_or_else(|| panic!("{when}: {what} accepted: {answer:?}"));
            assert_eq!(got, *code as i32, "{when}: {what}: {message}");
        }
        // Nothing changed: the next step is the sequence's first (it ignores its actions,
        // here one outside the spec), and the next one steps as the reference world's does.
        let push: HashMap<u64, Tensor> = [(1, tensor::floats(vec![1.0; 6], &[3, 2]))].into();
        for k in 0..2 {
            let mine = if k == 0 {
                outside[0].clone()
            } else {
                push.clone()
            };
            let (Resp::Step(mine), Resp::Step(theirs)) = (
                step(&mut c, mine, obs).await,
                step(&mut r, push.clone(), obs).await,
            ) else {
                panic!("{when}: step {k}")
            };
            assert_eq!(
                mine.observations[&obs], theirs.observations[&obs],
                "{when}: step {k}"
            );
        }
        for actions in &outside {
            let answer = step(&mut c, actions.clone(), obs).await;
            let (got, _) = refusal(&answer).unwrap_or_else(|| panic!("{when}: {answer:?}"));
            assert_eq!(got, Code::NotFound as i32, "{when}: a later step");
        }
        for x in [&mut c, &mut r] {
            let Resp::Reset(_) = x.call(Req::Reset(reseed())).await else {
                panic!("reset")
            };
        }
    }
    c.call(Req::DestroyWorld(DestroyWorldRequest { world_name: world }))
        .await;
    server.shutdown().unwrap();
}

/// A stream joined to a `shared` world that its owner destroyed is told the world no longer
/// exists (FAILED_PRECONDITION, naming it), not that it is poisoned: nothing failed (issue 41.5).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shared_world_its_owner_destroyed_is_gone_not_poisoned() {
    let _machine = common::shared().await;
    let mut server = server(ServerConfig::default());
    let mut owner = Client::connect(server.local_addr).await;
    let mut guest = Client::connect(server.local_addr).await;
    let (world, _) = owner.create_join(settings(1, true)).await;
    let Resp::JoinWorld(_) = guest
        .call(Req::JoinWorld(JoinWorldRequest {
            world_name: world.clone(),
            settings: HashMap::new(),
        }))
        .await
    else {
        panic!("join")
    };
    let Resp::Step(_) = guest.call(Req::Step(StepRequest::default())).await else {
        panic!("step")
    };
    owner.call(Req::LeaveWorld(LeaveWorldRequest {})).await;
    let Resp::DestroyWorld(_) = owner
        .call(Req::DestroyWorld(DestroyWorldRequest {
            world_name: world.clone(),
        }))
        .await
    else {
        panic!("destroy")
    };
    for req in [
        Req::Step(StepRequest::default()),
        Req::Reset(ResetRequest {
            settings: HashMap::new(),
        }),
    ] {
        let r = guest.call(req).await;
        let (code, message) = refusal(&r).unwrap_or_else(|| panic!("{r:?}"));
        assert_eq!(code, Code::FailedPrecondition as i32, "{message}");
        assert!(
            message.contains(&world) && message.contains("no longer exists"),
            "{message}"
        );
        assert!(!message.contains("poisoned"), "{message}");
    }
    server.shutdown().unwrap();
}
