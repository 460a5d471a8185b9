"""The environment server (``finstab-server``, dm_env_rpc v1 on gRPC), on loopback only,
every wait bounded:

- the protocol's own compliance suite (``dm_env_rpc.v1.compliance``) and its ``dm_env``
  adaptor run unchanged against it;
- the front ends with ``address=`` give bit-identical results to the in-process ones;
- security: tokens, private worlds, limits named in refusals, loopback by default;
- faults: bad requests leave the world as it was, a disconnect frees its worlds, a panic
  poisons one world only, garbage on the port harms nobody, idle connections are dropped;
- concurrency: 8 clients × 256 envs at once, each exactly its local trajectories;
- ``python -m finstab serve``: the first line, graceful SIGTERM.
"""

from __future__ import annotations

import atexit
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import dm_env
import grpc
import numpy as np
import pytest
from dm_env_rpc.v1 import compliance, dm_env_adaptor, dm_env_rpc_pb2 as pb, error, tensor_utils
from dm_env_rpc.v1 import connection as dm_connection

from conftest import action_sequence, assert_array_identical, assert_info_equal, busy_config
from finstab import FinStabEnv, FinStabVectorEnv
from finstab._core import Server
from finstab.experiments import signals

#: The bound of every wait here, s: generous, for a busy machine (the waits end at once when
#: all is well; latencies are measured by `bench --signals` and the benchmark, not here).
TIMEOUT_S = 60.0

# One server for the module (started on first use, on a free loopback port).
_SERVER: Server | None = None


def server() -> Server:
    global _SERVER
    if _SERVER is None:
        _SERVER = Server(address="127.0.0.1:0", test_hooks=True)
        atexit.register(_SERVER.shutdown)
    return _SERVER


def connect(address: str | None = None, metadata: Any = None) -> dm_connection.Connection:
    channel = grpc.insecure_channel(address or server().address)
    grpc.channel_ready_future(channel).result(timeout=TIMEOUT_S)
    return dm_connection.Connection(channel, metadata=metadata)


def settings(**kw: Any) -> dict[str, pb.Tensor]:
    return {k: tensor_utils.pack_tensor(v) for k, v in kw.items()}


def wait_for(pred: Any, what: str) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > TIMEOUT_S:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


# --- the protocol's compliance suite -------------------------------------------------------


class _Conn:
    def setUp(self) -> None:  # noqa: N802 (unittest's name)
        super().setUp()  # type: ignore[misc]
        self._c = connect()

    def tearDown(self) -> None:  # noqa: N802
        try:
            super().tearDown()  # type: ignore[misc]
        finally:
            self._c.close()

    @property
    def connection(self) -> dm_connection.Connection:
        return self._c


class TestCreateDestroyWorld(_Conn, compliance.CreateDestroyWorld):
    @property
    def required_world_settings(self) -> dict[str, pb.Tensor]:
        return {}

    @property
    def invalid_world_settings(self) -> dict[str, pb.Tensor]:
        return settings(
            config="no-such-preset", num_envs=0, autoreset_mode="sometimes", seed=-1, bogus=1
        )

    @property
    def has_multiple_world_support(self) -> bool:
        return True


class _World(_Conn):
    world_settings: dict[str, Any] = {"seed": 7}

    def setUp(self) -> None:  # noqa: N802
        super().setUp()
        self._w = self._c.send(pb.CreateWorldRequest(settings=settings(**self.world_settings))).world_name

    @property
    def world_name(self) -> str:
        return self._w


class TestJoinLeaveWorld(_World, compliance.JoinLeaveWorld):
    @property
    def invalid_join_settings(self) -> dict[str, pb.Tensor]:
        return settings(bogus=1, float64_actions=1)


class TestReset(_World, compliance.Reset):
    def join_world(self) -> pb.ActionObservationSpecs:
        return self._c.send(pb.JoinWorldRequest(world_name=self._w)).specs


class TestResetWorld(_World, compliance.ResetWorld):
    pass


class TestStep(_World, compliance.Step):
    def setUp(self) -> None:  # noqa: N802
        super().setUp()
        self._specs = self._c.send(pb.JoinWorldRequest(world_name=self._w)).specs

    @property
    def specs(self) -> pb.ActionObservationSpecs:
        return self._specs


class TestStepBatchWorld(TestStep):
    """The same suite on a 3-env world (leading dimension 3)."""

    world_settings = {"seed": 7, "num_envs": 3, "autoreset_mode": "same_step"}


# The compliance suite's wrong-dtype test fills a float64 spec's maximum into narrower types.
@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
class TestStepFloat64Actions(TestStep):
    """The same suite for a stream that joined with ``float64_actions`` (its spec lists
    ``action`` and ``action_f64``), on a 3-env world."""

    world_settings = {"seed": 7, "num_envs": 3}

    def setUp(self) -> None:  # noqa: N802
        _World.setUp(self)
        self._specs = self._c.send(
            pb.JoinWorldRequest(world_name=self._w, settings=settings(float64_actions=True))
        ).specs
        assert sorted(s.name for s in self._specs.actions.values()) == ["action", "action_f64"]


# --- dm_env ------------------------------------------------------------------------------


def test_dm_env_adaptor_runs_episodes_on_a_one_env_world() -> None:
    c = connect()
    name = c.send(pb.CreateWorldRequest(settings=settings(config='preset = "realistic"\n[sim]\nepisode_s = 2.0\n', seed=3))).world_name
    specs = c.send(pb.JoinWorldRequest(world_name=name)).specs
    env = dm_env_adaptor.DmEnvAdaptor(c, specs, requested_observations=["observation", "roll_rad", "terminated", "truncated"])
    assert env.action_spec()["action"].shape == (2,)
    assert env.observation_spec()["observation"].shape == (11,)
    for episode in range(2):
        ts = env.reset()
        assert ts.step_type == dm_env.StepType.FIRST
        n = 0
        while not ts.last():
            ts = env.step({"action": np.array([0.3, -0.2], np.float32)})
            n += 1
            assert np.isfinite(ts.reward)
            assert ts.observation["observation"].shape == (11,)
        # 2 s of 0.1 s steps, ended by the time limit: truncation, discount 1.
        assert n == 20, episode
        assert bool(ts.observation["truncated"]) and not bool(ts.observation["terminated"])
        assert ts.discount == 1.0
    # After the last step, a step without reset starts the next episode (dm_env's rule).
    ts = env.step({"action": np.zeros(2, np.float32)})
    assert ts.step_type == dm_env.StepType.FIRST
    c.send(pb.DestroyWorldRequest(world_name=name))
    c.close()


def test_termination_gives_discount_zero() -> None:
    c = connect()
    cfg = 'preset = "realistic"\n[sim]\ncapsize_deg = 3.0\n[initial]\nroll_rad = 0.03\n'
    name = c.send(pb.CreateWorldRequest(settings=settings(config=cfg, seed=1))).world_name
    specs = c.send(pb.JoinWorldRequest(world_name=name)).specs
    env = dm_env_adaptor.DmEnvAdaptor(c, specs)
    ts = env.reset()
    for _ in range(2000):
        ts = env.step({"action": np.zeros(2, np.float32)})
        if ts.last():
            break
    assert ts.last() and bool(ts.observation["terminated"]) and ts.discount == 0.0
    c.close()


# --- a generic dm_env agent: every key of action_spec() --------------------------------------


def _generic_action(env: dm_env.Environment, rng: np.random.Generator | None) -> dict[str, np.ndarray]:
    """What a generic dm_env agent sends: a value for every key of ``action_spec()``, from
    ``generate_value()`` or uniform within the bounds."""
    if rng is None:
        return {k: s.generate_value() for k, s in env.action_spec().items()}
    return {
        k: rng.uniform(s.minimum, s.maximum, s.shape).astype(s.dtype)
        for k, s in env.action_spec().items()
    }


@pytest.mark.parametrize("num_envs", [1, 3])
def test_a_generic_dm_env_agent_fills_every_key_of_the_action_spec(num_envs: int) -> None:
    """Issue 27, item 7: the default action spec has one action, so an agent that fills
    every key of it steps (over episode ends), and commands exactly what finstab's
    in-process batch does with the same actions."""
    c = connect()
    cfg = {"preset": "realistic", "sim": {"episode_s": 2.0}}
    env, world = dm_env_adaptor.create_and_join_world(
        c, {"config": json.dumps(cfg), "seed": 4, "num_envs": num_envs}, {}, requested_observations=["observation"]
    )
    spec = env.action_spec()
    assert list(spec) == ["action"]
    a = spec["action"]
    assert isinstance(a, dm_env.specs.BoundedArray) and a.dtype == np.float32
    assert a.shape == ((2,) if num_envs == 1 else (num_envs, 2))
    assert np.all(a.minimum == -1.0) and np.all(a.maximum == 1.0)
    local = FinStabVectorEnv(num_envs, cfg)
    local.reset(seed=4)
    local.reset()  # the adaptor's reset continues the world's streams, as this does
    rng = np.random.default_rng(0)
    ts = env.reset()
    assert ts.first()
    firsts = 0
    for t in range(50):  # 20-step episodes: two episode ends
        action = _generic_action(env, None if t % 2 else rng)
        ts = env.step(action)
        obs = ts.observation["observation"]
        assert obs.shape == ((11,) if num_envs == 1 else (num_envs, 11)) and np.all(np.isfinite(obs))
        firsts += ts.first()
        if num_envs > 1:  # a batch world autoresets inside, as the vector env
            want = local.step(action["action"].reshape(num_envs, 2))[0]
            assert_array_identical(obs, want)
    if num_envs == 1:  # the dm_env rule: a step after the last one starts an episode
        assert firsts == 2, firsts
    local.close()
    env.close()
    c.send(pb.DestroyWorldRequest(world_name=world))
    c.close()


def test_float64_actions_are_opted_into_at_join_and_both_actions_are_refused_naming_it() -> None:
    """``float64_actions=True`` at JoinWorld adds ``action_f64`` (float64, no bounds) to
    that stream's spec, for unrounded commands (out of range too: the env clips them);
    filling every key of that spec sends both actions, which is refused naming the setting,
    and the stream steps on; a stream that did not opt in is told how to."""
    c = connect()
    env, world = dm_env_adaptor.create_and_join_world(
        c, {"seed": 4, "shared": True}, {"float64_actions": True}, requested_observations=["observation"]
    )
    spec = env.action_spec()
    assert sorted(spec) == ["action", "action_f64"]
    f = spec["action_f64"]
    assert f.dtype == np.float64 and f.shape == (2,) and not isinstance(f, dm_env.specs.BoundedArray)
    env.reset()
    for x in (0.1, 1.5, -3.0):
        ts = env.step({"action_f64": np.array([x, -x])})
        assert np.all(np.isfinite(ts.observation["observation"]))
    with pytest.raises(error.DmEnvRpcError, match="send action or action_f64, not both.*float64_actions"):
        env.step(_generic_action(env, None))
    env.step({"action": np.array([0.2, 0.2], np.float32)})
    # Another stream on the shared world, without the setting: the default spec.
    other = connect()
    specs = other.send(pb.JoinWorldRequest(world_name=world)).specs
    assert [s.name for s in specs.actions.values()] == ["action"]
    other.send(pb.StepRequest())
    with pytest.raises(error.DmEnvRpcError, match=r"UID 2 \(action_f64\) is not in this.*float64_actions = true"):
        other.send(pb.StepRequest(actions={2: tensor_utils.pack_tensor(np.array([0.5, 0.5]))}))
    other.close()
    env.close()
    c.send(pb.DestroyWorldRequest(world_name=world))
    c.close()


# --- the front ends, remote vs in-process --------------------------------------------------


def _pair(cls: Any, *args: Any, **kw: Any) -> tuple[Any, Any]:
    return cls(*args, **kw), cls(*args, address=server().address, **kw)


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
@pytest.mark.parametrize("info", ["all", "episode"])
@pytest.mark.parametrize("num_envs", [1, 5])
def test_vector_env_is_bit_identical_remotely(mode: str, info: str, num_envs: int) -> None:
    local, remote = _pair(FinStabVectorEnv, num_envs, busy_config(), autoreset_mode=mode, info=info)
    o1, i1 = local.reset(seed=11)
    o2, i2 = remote.reset(seed=11)
    assert_array_identical(o1, o2, "reset obs")
    assert_info_equal(i1, i2, "reset info")
    acts = action_sequence(num_envs, 200, seed=num_envs).astype(np.float64)
    acts[::7] *= 1.0 + 1e-9  # float64 values that float32 would round: must arrive unrounded
    ended = 0
    for t, a in enumerate(acts):
        r1 = local.step(a)
        r2 = remote.step(a)
        for k, (x, y) in enumerate(zip(r1[:4], r2[:4])):
            assert_array_identical(np.asarray(x), np.asarray(y), f"step {t} output {k}")
        assert_info_equal(r1[4], r2[4], f"step {t} info")
        ended += int(np.sum(r1[2] | r1[3]))
    assert ended >= 3  # autoresets were exercised
    # Partial reset with a mask and per-env seeds.
    mask = np.zeros(num_envs, bool)
    mask[0] = True
    seeds = [5] + [None] * (num_envs - 1)
    o1, i1 = local.reset(seed=seeds, options={"reset_mask": mask})
    o2, i2 = remote.reset(seed=seeds, options={"reset_mask": mask})
    assert_array_identical(o1, o2, "masked reset obs")
    assert_info_equal(i1, i2, "masked reset info")
    local.close()
    remote.close()


@pytest.mark.parametrize("num_envs", [1, 3])
def test_sensors_are_served(num_envs: int) -> None:
    cfg = busy_config()
    cfg["observation"] = {"history_steps": 2, "wave_preview_s": 1.0}
    local, remote = _pair(FinStabVectorEnv, num_envs, cfg, autoreset_mode="same_step")
    assert remote.single_observation_space == local.single_observation_space
    assert local.single_observation_space.shape == (3 * 11 + 3,)
    o1, _ = local.reset(seed=4)
    o2, _ = remote.reset(seed=4)
    assert_array_identical(o1, o2, "reset obs")
    for t, a in enumerate(action_sequence(num_envs, 120, seed=2).astype(np.float64)):
        r1, r2 = local.step(a), remote.step(a)
        for k, (x, y) in enumerate(zip(r1[:4], r2[:4])):
            assert_array_identical(np.asarray(x), np.asarray(y), f"step {t} output {k}")
        assert_info_equal(r1[4], r2[4], f"step {t} info")
    local.close()
    remote.close()


def test_residual_control_is_refused_by_name() -> None:
    cfg = busy_config()
    cfg["residual"] = {"policy": "rbf-coop"}
    with pytest.raises(ValueError, match=r"residual\.policy: residual control is not served"):
        FinStabVectorEnv(2, cfg, address=server().address)


def test_disabled_mode_and_reset_masks_match() -> None:
    local, remote = _pair(FinStabVectorEnv, 3, busy_config(), autoreset_mode="disabled")
    for env in (local, remote):
        env.reset(seed=2)
    for t, a in enumerate(action_sequence(3, 120, seed=4)):
        r1, r2 = local.step(a), remote.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            assert_array_identical(np.asarray(x), np.asarray(y), f"step {t}")
        assert_info_equal(r1[4], r2[4], f"step {t} info")
        done = r1[2] | r1[3]
        if done.any():
            o1, i1 = local.reset(options={"reset_mask": done})
            o2, i2 = remote.reset(options={"reset_mask": done})
            assert_array_identical(o1, o2)
            assert_info_equal(i1, i2)


def test_single_env_is_bit_identical_remotely() -> None:
    local, remote = _pair(FinStabEnv, busy_config())
    for episode in range(3):
        o1, i1 = local.reset(seed=episode)
        o2, i2 = remote.reset(seed=episode)
        assert_array_identical(o1, o2)
        assert_info_equal(dict(i1), dict(i2))
        for a in action_sequence(1, 400, seed=episode)[:, 0]:
            r1, r2 = local.step(a), remote.step(a)
            assert_array_identical(r1[0], r2[0])
            assert r1[1:4] == r2[1:4]
            assert_info_equal(dict(r1[4]), dict(r2[4]))
            if r1[2] or r1[3]:
                break
        else:
            raise AssertionError("no episode end")


def test_sb3_vec_env_is_bit_identical_remotely() -> None:
    from finstab.sb3 import FinStabVecEnv

    local, remote = _pair(FinStabVecEnv, 4, busy_config(), step_info=True)
    local.seed(3)
    remote.seed(3)
    assert_array_identical(local.reset(), remote.reset())
    for t, a in enumerate(action_sequence(4, 150, seed=9)):
        r1, r2 = local.step(a), remote.step(a)
        for x, y in zip(r1[:3], r2[:3]):
            assert_array_identical(np.asarray(x), np.asarray(y), f"step {t}")
        for d1, d2 in zip(r1[3], r2[3]):
            d1, d2 = dict(d1), dict(d2)
            for d in (d1, d2):
                if "episode" in d:
                    d["episode"] = {k: v for k, v in d["episode"].items() if k != "t"}  # wall clock
            assert set(d1) == set(d2), t
            for k in d1:
                if isinstance(d1[k], dict):
                    assert d1[k] == d2[k], (t, k)
                else:
                    assert_array_identical(np.asarray(d1[k]), np.asarray(d2[k]), f"step {t} {k}")


def test_remote_front_end_refuses_what_the_protocol_does_not_carry() -> None:
    env = FinStabVectorEnv(2, address=server().address, render_mode="rgb_array")
    env.reset(seed=0)
    local_state = FinStabVectorEnv(2).get_state()  # snapshots stay in-process envs' (docs)
    for call in (env.render, env.get_state, lambda: env.set_state(local_state), lambda: env.episode_params(0),
                 lambda: env.encounter(0)):
        with pytest.raises(NotImplementedError, match="server"):
            call()
    with pytest.raises(ValueError, match="token: given without an address"):
        FinStabVectorEnv(2, token="x" * 20)
    env.close()
    env.close()
    from gymnasium.error import ClosedEnvironmentError

    with pytest.raises(ClosedEnvironmentError):
        env.step(np.zeros((2, 2)))


def test_remote_single_env_close_ends_its_world_and_reset_opens_a_new_one() -> None:
    """Gymnasium's single envs stay usable after close(); a remote one's close() still frees
    the server's world, so the next reset() opens a new world with the same arguments."""
    from gymnasium.error import ClosedEnvironmentError

    env, local = FinStabEnv(address=server().address, speed_kn=15), FinStabEnv(speed_kn=15)
    env.reset(seed=2)
    env.close()
    assert env._core.closed
    with pytest.raises(ClosedEnvironmentError, match="reset"):
        env.step(np.zeros(2))
    o1, _ = env.reset(seed=3)
    o2, _ = local.reset(seed=3)
    assert_array_identical(o1, o2, "reset after close")
    for a in action_sequence(1, 20, seed=5):
        assert_array_identical(env.step(a[0])[0], local.step(a[0])[0], "step after reopen")
    env.close()
    env.close()


# --- security ------------------------------------------------------------------------------


def test_non_loopback_address_needs_a_token() -> None:
    with pytest.raises(ValueError, match="--token-file"):
        Server(address="0.0.0.0:0")
    with pytest.raises(ValueError, match="--address"):
        Server(address="localhost")


def test_token_is_required_and_checked(tmp_path: Any) -> None:
    token = "s3cret-token-0123456789"
    f = tmp_path / "token"
    f.write_text(token + "\n")
    short = tmp_path / "short"
    short.write_text("abc")
    with pytest.raises(ValueError, match="at least 16 bytes"):
        Server(address="127.0.0.1:0", token_file=str(short))
    with Server(address="127.0.0.1:0", token_file=str(f)) as s:
        for bad in (None, "wrong-token-0123456789"):
            with pytest.raises(PermissionError, match="authorization"):
                FinStabVectorEnv(2, address=s.address, token=bad)
            md = None if bad is None else [("authorization", f"Bearer {bad}")]
            c = connect(s.address, metadata=md)
            with pytest.raises(grpc.RpcError) as e:
                c.send(pb.CreateWorldRequest())
            assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
            c.close()
        assert s.stats()["worlds"] == 0 and s.stats()["unauthenticated"] >= 4
        env = FinStabVectorEnv(2, address=s.address, token=token)
        env.reset(seed=1)
        env.step(np.zeros((2, 2)))
        assert s.stats()["worlds"] == 1
        env.close()


def test_worlds_are_private_unless_shared() -> None:
    a, b = connect(), connect()
    private = a.send(pb.CreateWorldRequest()).world_name
    shared = a.send(pb.CreateWorldRequest(settings=settings(shared=True))).world_name
    assert len(private) >= 32 and private != shared
    for req in (
        pb.JoinWorldRequest(world_name=private),
        pb.ResetWorldRequest(world_name=private),
        pb.DestroyWorldRequest(world_name=private),
    ):
        with pytest.raises(error.DmEnvRpcError, match="no world"):
            b.send(req)
    b.send(pb.JoinWorldRequest(world_name=shared))
    b.send(pb.StepRequest())
    b.send(pb.StepRequest(actions={1: tensor_utils.pack_tensor(np.zeros(2, np.float32))}))
    with pytest.raises(error.DmEnvRpcError, match="only its creator"):
        b.send(pb.DestroyWorldRequest(world_name=shared))
    a.send(pb.DestroyWorldRequest(world_name=shared))
    a.close()
    b.close()


def test_limits_are_named_in_refusals() -> None:
    with Server(
        address="127.0.0.1:0", max_envs=8, max_worlds_per_connection=2, max_worlds=3,
        max_envs_total=12, max_config_bytes=100, max_message_bytes=2048,
    ) as s:
        c = connect(s.address)
        for kw, flag in (({"num_envs": 9}, "--max-envs"), ({"config": "x" * 101}, "--max-config-bytes")):
            with pytest.raises(error.DmEnvRpcError, match=flag):
                c.send(pb.CreateWorldRequest(settings=settings(**kw)))
        c.send(pb.CreateWorldRequest(settings=settings(num_envs=8)))
        with pytest.raises(error.DmEnvRpcError, match="--max-envs-total"):
            c.send(pb.CreateWorldRequest(settings=settings(num_envs=5)))
        w = c.send(pb.CreateWorldRequest(settings=settings(num_envs=2))).world_name
        with pytest.raises(error.DmEnvRpcError, match="--max-worlds-per-connection"):
            c.send(pb.CreateWorldRequest())
        d = connect(s.address)
        d.send(pb.CreateWorldRequest())
        with pytest.raises(error.DmEnvRpcError, match="--max-worlds = 3"):
            d.send(pb.CreateWorldRequest())
        # An oversize request is refused with the limit's name, and the stream stays usable.
        c.send(pb.JoinWorldRequest(world_name=w))
        c.send(pb.StepRequest())
        big = tensor_utils.pack_tensor(np.zeros(1000, np.float64))
        with pytest.raises(error.DmEnvRpcError, match="--max-message-bytes"):
            c.send(pb.StepRequest(actions={2: big}))
        c.send(pb.StepRequest())
        c.close()
        d.close()


# --- faults ----------------------------------------------------------------------------------


def test_bad_requests_change_nothing() -> None:
    """Every bad request gets an error and the world is exactly as its twin that never saw
    one; the stream stays usable."""
    bad_conn, twin_conn = connect(), connect()
    uids: dict[str, int] = {}
    for c in (bad_conn, twin_conn):
        w = c.send(pb.CreateWorldRequest(settings=settings(num_envs=2, seed=5))).world_name
        join = settings(float64_actions=True)  # so that action_f64 (UID 2) is in the spec
        specs = c.send(pb.JoinWorldRequest(world_name=w, settings=join)).specs
        uids = {s.name: u for u, s in specs.observations.items()}
        c.send(pb.StepRequest())
    want = [uids["observation"], uids["reward"], uids["roll_rad"]]
    f32 = lambda a: tensor_utils.pack_tensor(np.asarray(a, np.float32))  # noqa: E731
    bad_requests = [
        pb.StepRequest(actions={99: f32(np.zeros((2, 2)))}),
        pb.StepRequest(actions={1: tensor_utils.pack_tensor(np.zeros((2, 2)))}),  # float64 on FLOAT
        pb.StepRequest(actions={1: f32(np.zeros((3, 2)))}),
        pb.StepRequest(actions={1: f32([[np.nan, 0], [0, 0]])}),
        pb.StepRequest(actions={2: tensor_utils.pack_tensor(np.array([[np.inf, 0], [0, 0]]))}),
        pb.StepRequest(actions={1: f32([[1.5, 0], [0, 0]])}),
        pb.StepRequest(requested_observations=[10_000]),
        pb.StepRequest(actions={1: pb.Tensor(floats=pb.Tensor.FloatArray(array=[0.0] * 3), shape=[2, 2])}),
        pb.StepRequest(actions={1: f32(np.zeros((2, 2))), 2: tensor_utils.pack_tensor(np.zeros((2, 2)))}),
        pb.ResetRequest(settings=settings(reset_mask=np.array([True]))),
        pb.ResetRequest(settings=settings(bogus=1)),
        pb.JoinWorldRequest(world_name="another"),
    ]
    rng = np.random.default_rng(0)
    for k, req in enumerate(bad_requests):
        with pytest.raises(error.DmEnvRpcError):
            bad_conn.send(req)
        a = {1: f32(rng.uniform(-1, 1, (2, 2)))}
        r1 = bad_conn.send(pb.StepRequest(actions=a, requested_observations=want))
        r2 = twin_conn.send(pb.StepRequest(actions=a, requested_observations=want))
        assert r1 == r2, f"after bad request {k}"
    fresh = connect()
    with pytest.raises(error.DmEnvRpcError, match="JoinWorld first"):
        fresh.send(pb.StepRequest())
    # An empty request (no payload), sent below the dm_env_rpc client's API.
    from dm_env_rpc.v1 import dm_env_rpc_pb2_grpc

    channel = grpc.insecure_channel(server().address)
    answers = dm_env_rpc_pb2_grpc.EnvironmentStub(channel).Process(
        iter([pb.EnvironmentRequest(), pb.EnvironmentRequest(create_world=pb.CreateWorldRequest())]),
        timeout=TIMEOUT_S,
    )
    first, second = list(answers)
    assert first.WhichOneof("payload") == "error" and "empty" in first.error.message
    assert second.WhichOneof("payload") == "create_world"
    channel.close()
    for c in (bad_conn, twin_conn, fresh):
        c.close()


def test_disconnect_frees_the_worlds() -> None:
    s = Server(address="127.0.0.1:0")
    before = s.stats()
    env = FinStabVectorEnv(1000, address=s.address)
    env.reset(seed=0)
    env.step(np.zeros((1000, 2)))
    assert s.stats()["envs"] == before["envs"] + 1000
    c = connect(s.address)
    c.send(pb.CreateWorldRequest(settings=settings(num_envs=300)))
    c.close()  # no DestroyWorld: the connection just goes away
    del env  # nor close(): the stream is dropped with the object
    import gc

    gc.collect()
    wait_for(lambda: s.stats()["envs"] == before["envs"], "the worlds to be freed")
    assert s.stats()["worlds"] == before["worlds"]
    s.shutdown()


def test_a_panic_poisons_one_world_only() -> None:
    c, other = connect(), connect()
    w = c.send(pb.CreateWorldRequest(settings=settings(_test_panic_at_step=3))).world_name
    c.send(pb.JoinWorldRequest(world_name=w))
    ow = other.send(pb.CreateWorldRequest()).world_name
    other.send(pb.JoinWorldRequest(world_name=ow))
    c.send(pb.StepRequest())
    c.send(pb.StepRequest())
    c.send(pb.StepRequest())
    with pytest.raises(error.DmEnvRpcError, match="poisoned"):
        c.send(pb.StepRequest())
    with pytest.raises(error.DmEnvRpcError, match="poisoned"):
        c.send(pb.StepRequest())
    for _ in range(3):
        other.send(pb.StepRequest())
    c.send(pb.DestroyWorldRequest(world_name=w))
    c.send(pb.CreateWorldRequest())  # the stream itself is fine
    c.close()
    other.close()


def test_garbage_on_the_port_harms_nobody() -> None:
    host, port = server().address.rsplit(":", 1)
    for junk in (b"\x00" * 64, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n", os.urandom(4096),
                 b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + os.urandom(512)):
        with socket.create_connection((host, int(port)), timeout=TIMEOUT_S) as sock:
            sock.sendall(junk)
            sock.settimeout(2.0)
            try:
                sock.recv(1024)
            except (TimeoutError, ConnectionError, OSError):
                pass
    env = FinStabVectorEnv(2, address=server().address)
    env.reset(seed=1)
    env.step(np.zeros((2, 2)))
    env.close()


def test_idle_connections_are_dropped() -> None:
    with Server(address="127.0.0.1:0", idle_timeout_s=0.3) as s:
        c = connect(s.address)
        c.send(pb.CreateWorldRequest(settings=settings(num_envs=10)))
        assert s.stats()["envs"] == 10
        time.sleep(0.8)
        wait_for(lambda: s.stats()["envs"] == 0, "the idle connection's worlds to be freed")
        with pytest.raises((grpc.RpcError, error.DmEnvRpcError)):
            c.send(pb.CreateWorldRequest())
        c.close()


# --- concurrency ---------------------------------------------------------------------------


def test_eight_clients_at_once_get_their_own_trajectories() -> None:
    n, steps = 256, 40
    cfg = busy_config()

    def run(k: int, address: str | None) -> list[np.ndarray]:
        env = FinStabVectorEnv(n, cfg, address=address, info="episode", num_threads=1)
        obs, _ = env.reset(seed=1000 * k)
        out = [obs]
        for a in action_sequence(n, steps, seed=k):
            out.append(env.step(a)[0])
        env.close()
        return out

    t0 = time.monotonic()
    with ThreadPoolExecutor(8) as pool:
        remote = list(pool.map(lambda k: run(k, server().address), range(8)))
    assert time.monotonic() - t0 < 120
    for k in range(8):
        local = run(k, None)
        for t, (x, y) in enumerate(zip(local, remote[k])):
            assert_array_identical(x, y, f"client {k} step {t}")


# --- the command line ----------------------------------------------------------------------


def test_pipelined_requests_are_answered_in_order_under_flow_control() -> None:
    """A client that sends many requests before reading any answer: the server stops
    reading when --max-in-flight answers are queued, then catches up; nothing is lost or
    reordered."""
    from dm_env_rpc.v1 import dm_env_rpc_pb2_grpc

    with Server(address="127.0.0.1:0", max_in_flight=2) as s:
        channel = grpc.insecure_channel(s.address)
        stub = dm_env_rpc_pb2_grpc.EnvironmentStub(channel)
        create = pb.EnvironmentRequest(create_world=pb.CreateWorldRequest(settings=settings(seed=3, shared=True)))
        done = threading.Event()

        def owner() -> Any:
            yield create
            done.wait(TIMEOUT_S)  # the owner's stream stays open (its world lives as long)

        answers = stub.Process(owner(), timeout=TIMEOUT_S)
        name = next(iter(answers)).create_world.world_name

        def requests() -> Any:
            yield pb.EnvironmentRequest(join_world=pb.JoinWorldRequest(world_name=name))
            for k in range(200):
                a = np.full(2, (k % 20) / 20.0, np.float32)
                yield pb.EnvironmentRequest(step=pb.StepRequest(
                    actions={1: tensor_utils.pack_tensor(a)}, requested_observations=[2]))

        # The first stream (which owns the world) stays open while a second one pipelines.
        stream = stub.Process(requests(), timeout=TIMEOUT_S)
        time.sleep(0.5)  # the server has stopped reading: 2 answers queued, the rest waits
        got = list(stream)
        assert len(got) == 201 and got[0].WhichOneof("payload") == "join_world"
        assert all(g.WhichOneof("payload") == "step" for g in got[1:])
        local = FinStabVectorEnv(1, autoreset_mode="next_step")
        local.reset(seed=3)
        for k, g in enumerate(got[2:], start=1):
            r = local.step(np.full((1, 2), (k % 20) / 20.0, np.float32))[1][0]
            assert tensor_utils.unpack_tensor(g.step.observations[2]) == r, k
        done.set()
        channel.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_cli_serve_prints_its_address_and_stops_on_a_signal(sig: int) -> None:
    p, address = signals.serve_process("--max-envs", "64")
    try:
        assert address.startswith("127.0.0.1:") and int(address.rsplit(":", 1)[1]) > 0
        env = FinStabVectorEnv(2, address=address)
        env.reset(seed=0)
        with pytest.raises(ValueError, match="--max-envs"):
            FinStabVectorEnv(65, address=address)
        env.close()
        p.send_signal(sig)
        _, err = p.communicate(timeout=TIMEOUT_S)
        assert p.returncode == 0, err
        assert err.strip().splitlines()[-1] == "stopped", err
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()


def test_cli_serve_refuses_a_public_address_without_token() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "finstab", "serve", "--address", "0.0.0.0:0"],
        capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 2 and "--token-file" in r.stderr


# --- the boundary: answers never reach the wrong request, the process around the client ------


# A server in a process of its own (so that it can be paused), from the signal benchmark.
_serve_process, _pause, _stop = signals.serve_process, signals.pause, signals.stop


def _texts(num_envs: int) -> tuple[list[str], np.ndarray]:
    import json

    return [json.dumps(busy_config())], np.zeros(num_envs, np.uint32)


def test_a_timeout_closes_the_stream_instead_of_pairing_a_late_answer() -> None:
    """The issue's case: a server paused past ``timeout_s`` and resumed made every later
    step return the previous step's answer. Now the timed-out call breaks the stream: every
    later call says so (30 of 30), none returns an answer, and a new batch is in step."""
    from finstab._core import CoreBatch, RemoteBatch

    p, address = _serve_process()
    try:
        texts, index = _texts(4)
        remote = RemoteBatch(address, texts, "next_step", index, timeout_s=1.0)
        local = CoreBatch(texts, "next_step", 1, index)
        assert_array_identical(remote.reset(seed=3), local.reset(seed=3))
        acts = action_sequence(4, 40, seed=1).astype(np.float64)
        for a in acts[:5]:
            assert_array_identical(remote.step(a)[0], local.step(a)[0])
        _pause(p)
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match="out of step, so it is closed"):
            remote.step(acts[5])
        assert 0.9 < time.monotonic() - t0 < TIMEOUT_S  # it waited its 1 s, then gave up
        p.send_signal(signal.SIGCONT)
        time.sleep(0.3)  # the late answer would arrive now
        for a in acts[6:36]:
            with pytest.raises(ConnectionError, match="no answer came in 1 s"):
                remote.step(a)
        with pytest.raises(ConnectionError, match="closed"):
            remote.reset(seed=3)
        remote.close()
        fresh = RemoteBatch(address, texts, "next_step", index, timeout_s=1.0)
        twin = CoreBatch(texts, "next_step", 1, index)
        assert_array_identical(fresh.reset(seed=9), twin.reset(seed=9))
        for a in acts[:10]:
            for x, y in zip(fresh.step(a), twin.step(a)):
                assert_array_identical(np.asarray(x), np.asarray(y))
        fresh.close()
    finally:
        _stop(p)


def test_the_front_ends_take_tls_ca_and_timeout_s(tmp_path: Any) -> None:
    """Every front end passes ``tls_ca`` (a private CA's PEM: the server's certificate is
    trusted through it, and refused without it) and ``timeout_s`` (a stopped server gives
    ``TimeoutError`` after it, not after 60 s) to its remote batch (issue 41.5); both are
    refused, by name, without an address."""
    trustme = pytest.importorskip("trustme")
    from finstab.sb3 import FinStabVecEnv

    ca = trustme.CA()
    leaf = ca.issue_cert("localhost")
    ca_pem, cert_pem, key_pem = tmp_path / "ca.pem", tmp_path / "cert.pem", tmp_path / "key.pem"
    ca.cert_pem.write_to_path(str(ca_pem))
    cert_pem.write_bytes(b"".join(p.bytes() for p in leaf.cert_chain_pems))
    leaf.private_key_pem.write_to_path(str(key_pem))
    with Server(address="127.0.0.1:0", tls_cert=str(cert_pem), tls_key=str(key_pem)) as s:
        https = f"https://localhost:{s.address.rsplit(':', 1)[1]}"
        local = FinStabVectorEnv(2, "smoke")
        remote = FinStabVectorEnv(2, "smoke", address=https, tls_ca=ca_pem, timeout_s=5.0)
        assert_array_identical(remote.reset(seed=4)[0], local.reset(seed=4)[0])
        a = np.full((2, 2), 0.3, np.float32)
        assert_array_identical(remote.step(a)[0], local.step(a)[0])
        remote.close()
        single = FinStabEnv("smoke", address=https, tls_ca=str(ca_pem))
        assert_array_identical(single.reset(seed=4)[0], FinStabEnv("smoke").reset(seed=4)[0])
        single.close()
        vec = FinStabVecEnv(2, "smoke", address=https, tls_ca=ca_pem)
        vec.seed(4)
        vec.reset()
        vec.close()
        with pytest.raises(ConnectionError):  # the private CA is not among the system's roots
            FinStabVectorEnv(1, "smoke", address=https, timeout_s=5.0)
        # Plaintext to the TLS port: refused, saying to connect with https:// (or, if the
        # server's TLS layer waits for more, no answer in the timeout).
        plain = https.removeprefix("https://")
        with pytest.raises((ConnectionError, TimeoutError)) as refused:
            FinStabVectorEnv(1, "smoke", address=plain, timeout_s=5.0)
        if refused.type is ConnectionError:
            assert f'address="https://{plain}"' in str(refused.value), refused.value
    for make in (lambda **kw: FinStabVectorEnv(1, "smoke", **kw), lambda **kw: FinStabEnv("smoke", **kw),
                 lambda **kw: FinStabVecEnv(1, "smoke", **kw)):
        for kw in ({"tls_ca": str(ca_pem)}, {"timeout_s": 1.0}):
            with pytest.raises(ValueError, match=f"{next(iter(kw))}: given without an address"):
                make(**kw)
    p, address = _serve_process()
    try:
        env = FinStabVectorEnv(2, "smoke", address=address, timeout_s=1.0)
        env.reset(seed=0)
        _pause(p)
        t0 = time.monotonic()
        with pytest.raises(TimeoutError):
            env.step(np.zeros((2, 2), np.float32))
        assert time.monotonic() - t0 < TIMEOUT_S / 2  # its 1 s, not the default 60 s
        p.send_signal(signal.SIGCONT)
    finally:
        _stop(p)


def test_timeout_s_is_checked() -> None:
    from finstab._core import RemoteBatch

    texts, index = _texts(1)
    for bad in (1e20, 0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="timeout_s"):
            RemoteBatch(server().address, texts, "next_step", index, timeout_s=bad)


_CHILD_SCRIPT = """
import os, sys
import numpy as np
from finstab import FinStabVectorEnv
address = sys.argv[1]
env = FinStabVectorEnv(4, "realistic", address=address)
local = FinStabVectorEnv(4, "realistic")
for e in (env, local):
    e.reset(seed=1)
    e.step(np.zeros((4, 2)))
pid = os.fork()
if pid == 0:
    code = 4
    try:
        env.step(np.zeros((4, 2)))
    except RuntimeError as e:
        code = 0 if "os.fork()" in str(e) and "create a new env in the child" in str(e) else 3
    env.close()  # never touches the parent's connection
    child = FinStabVectorEnv(2, "realistic", address=address)  # a new env works in the child
    child.reset(seed=0)
    child.close()
    os._exit(code)
_, status = os.waitpid(pid, 0)
assert os.waitstatus_to_exitcode(status) == 0, os.waitstatus_to_exitcode(status)
for _ in range(20):
    a = np.full((4, 2), 0.5)
    r, l = env.step(a), local.step(a)
    assert np.array_equal(r[0], l[0]) and np.array_equal(r[1], l[1])
env.close()
print("ok")
"""


def test_a_remote_env_is_refused_in_a_forked_child_and_the_parent_stays_in_step() -> None:
    """After ``os.fork()`` the child's step used to advance the parent's world silently."""
    r = subprocess.run([sys.executable, "-c", _CHILD_SCRIPT, server().address],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_ctrl_c_interrupts_a_remote_call_waiting_on_a_stopped_server() -> None:
    """A remote call waiting for a paused server (60 s before) ends on Ctrl-C, sent once its
    request is in the server's socket (no clock: the latency is ``bench --signals``'), and
    the batch then says its stream was closed by the interrupt."""
    r = signals.ctrl_c_remote_wait()
    assert r["interrupted"], (r["stdout"], r["stderr"])
    assert r["closed"], (r["stdout"], r["stderr"])


def test_a_server_shutting_down_tells_its_clients_so() -> None:
    """Clients used to see "h2 protocol error"; now a ConnectionError saying the server is
    shutting down, and the shutdown ends, even with a client that is not reading (it never
    answers HTTP/2's closing ping; the shutdown's 1 s is `bench --signals`' to measure)."""
    with Server(address="127.0.0.1:0") as s:
        env = FinStabVectorEnv(2, address=s.address)
        env.reset(seed=0)
        env.step(np.zeros((2, 2)))
        t0 = time.monotonic()
        s.shutdown()
        assert time.monotonic() - t0 < TIMEOUT_S
        with pytest.raises(ConnectionError, match="shutting down"):
            env.step(np.zeros((2, 2)))
        with pytest.raises(ConnectionError, match="closed"):
            env.step(np.zeros((2, 2)))
        env.close()


def test_invalid_utf8_is_refused_by_name_and_the_stream_stays_usable() -> None:
    """Invalid UTF-8 in a world name or a string setting used to end the whole stream with
    INTERNAL; each is now refused with INVALID_ARGUMENT naming the field."""
    channel = grpc.insecure_channel(server().address)
    grpc.channel_ready_future(channel).result(timeout=TIMEOUT_S)
    process = channel.stream_stream("/dm_env_rpc.v1.Environment/Process",
                                    request_serializer=lambda b: b,
                                    response_deserializer=pb.EnvironmentResponse.FromString)

    def raw(req: pb.EnvironmentRequest, text: str) -> bytes:
        b = req.SerializeToString()
        assert text.encode() in b
        return b.replace(text.encode(), b"\xff" * len(text.encode()))

    bad_join = raw(pb.EnvironmentRequest(join_world=pb.JoinWorldRequest(world_name="world-é")), "é")
    bad_config = raw(pb.EnvironmentRequest(create_world=pb.CreateWorldRequest(
        settings={"config": tensor_utils.pack_tensor("réaliste")})), "é")
    good = pb.EnvironmentRequest(create_world=pb.CreateWorldRequest()).SerializeToString()
    answers = list(process(iter([bad_join, bad_config, good]), timeout=TIMEOUT_S))
    assert [a.WhichOneof("payload") for a in answers] == ["error", "error", "create_world"]
    assert answers[0].error.code == 3 and answers[0].error.message.startswith(
        "join_world.world_name: not valid UTF-8"), answers[0].error.message
    assert answers[1].error.code == 3 and answers[1].error.message.startswith(
        "config: string 0: not valid UTF-8"), answers[1].error.message
    channel.close()


def test_a_second_streams_join_does_not_drop_the_first_streams_action() -> None:
    """Protocol state belongs to the stream: another stream's JoinWorld on a ``shared``
    world used to reset the first stream's "first step ignores its actions" flag."""
    a, b, c = connect(), connect(), connect()
    w = a.send(pb.CreateWorldRequest(settings=settings(seed=5, shared=True))).world_name
    twin = c.send(pb.CreateWorldRequest(settings=settings(seed=5))).world_name
    specs = a.send(pb.JoinWorldRequest(world_name=w)).specs
    c.send(pb.JoinWorldRequest(world_name=twin))
    obs = next(u for u, s in specs.observations.items() if s.name == "observation")
    act = next(u for u, s in specs.actions.items() if s.name == "action")

    def step(conn: dm_connection.Connection, x: float) -> np.ndarray:
        t = tensor_utils.pack_tensor(np.array([x, -x], np.float32))
        r = conn.send(pb.StepRequest(actions={act: t}, requested_observations=[obs]))
        return tensor_utils.unpack_tensor(r.observations[obs])

    for x in (0.0, 0.5):  # the first step of each sequence ignores its action
        assert np.array_equal(step(a, x), step(c, x))
    b.send(pb.JoinWorldRequest(world_name=w))  # joins the world a is stepping
    for x in (0.9, -0.7, 0.3):
        assert np.array_equal(step(a, x), step(c, x))
    for conn in (a, b, c):
        conn.close()


def test_bad_tls_files_and_tokens_are_refused_at_start_by_name(tmp_path: Any) -> None:
    """A bad TLS file used to fail with a bare "transport error"; a token that gRPC metadata
    cannot carry used to be accepted at start."""
    junk = tmp_path / "junk.pem"
    junk.write_text("not a certificate\n")
    with pytest.raises(ValueError, match="--tls-cert: .*junk.pem: no certificate in it"):
        Server(address="127.0.0.1:0", tls_cert=str(junk), tls_key=str(junk))
    # A key that does not match its certificate: server/tests/suite/boundary.rs (rcgen).
    token = tmp_path / "token"
    token.write_text("ключ-доступа-0123456789")
    with pytest.raises(ValueError, match="--token-file: .*printable ASCII"):
        Server(address="127.0.0.1:0", token_file=str(token))


def test_streams_are_capped_by_name() -> None:
    with Server(address="127.0.0.1:0", max_streams=2) as s:
        a, b = connect(s.address), connect(s.address)
        a.send(pb.CreateWorldRequest())
        b.send(pb.CreateWorldRequest())
        c = connect(s.address)
        with pytest.raises(grpc.RpcError) as e:
            c.send(pb.CreateWorldRequest())
        assert e.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "--max-streams = 2" in e.value.details()
        assert s.stats()["streams_refused"] == 1
        a.close()
        wait_for(lambda: s.stats()["connections"] == 1, "the closed stream to be counted out")
        d = connect(s.address)
        d.send(pb.CreateWorldRequest())
        for x in (b, c, d):
            x.close()


def test_two_threads_on_one_remote_env_get_the_named_error_and_stay_in_step() -> None:
    """A remote batch is one stream: two threads stepping it at once would interleave its
    requests and answers. The second is refused at once, naming the front end; the
    world stays in step (as a local twin stepped the same number of times)."""
    import re

    n = 64
    env = FinStabVectorEnv(n, address=server().address)
    env.reset(seed=7)
    a = np.full((n, 2), -0.3, np.float32)
    errors: list[BaseException] = []
    start = threading.Barrier(2)

    def run() -> None:
        start.wait()
        for _ in range(150):
            try:
                env.step(a)
            except BaseException as e:  # noqa: BLE001 - every error is checked below
                errors.append(e)

    ts = [threading.Thread(target=run) for _ in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(timeout=60)
        assert not t.is_alive(), "a thread hung"
    assert errors, "the two threads never overlapped"
    for e in errors:
        assert isinstance(e, RuntimeError) and re.match(
            r"FinStabVectorEnv: already in use by another thread", str(e)), repr(e)
    steps = int(round(env._core.env_info(0)["time_s"] / env.config()["sim"]["dt_s"]))
    twin = FinStabVectorEnv(n)
    twin.reset(seed=7)
    for _ in range(steps):
        twin.step(a)
    for _ in range(3):
        got, want = env.step(a), twin.step(a)
        for g, w in zip(got[:4], want[:4]):
            assert_array_identical(np.asarray(g), np.asarray(w))
    env.close()


def test_server_settings_from_python_are_checked_naming_the_keyword() -> None:
    for kw, exc, name in (
        ({"max_envs": -5}, ValueError, "max_envs"),
        ({"max_streams": 2**90}, ValueError, "max_streams"),
        ({"max_worlds": "8"}, TypeError, "max_worlds"),
        ({"idle_timeout_s": "x"}, TypeError, "idle_timeout_s"),
        ({"build_timeout_s": True}, TypeError, "build_timeout_s"),
        ({"max_streams": 0}, ValueError, "--max-streams"),
        ({"build_timeout_s": float("nan")}, ValueError, "--build-timeout-s"),
        ({"max_env": 8}, TypeError, 'unexpected keyword "max_env"; the settings are address, '),
        ({"token_file": 5}, TypeError, "token_file: expected a str or a path"),
    ):
        with pytest.raises(exc, match=name):
            Server(address="127.0.0.1:0", **kw)


def test_server_settings_are_declared_once() -> None:
    """Every ``ServerConfig`` field is a keyword of ``Server`` (and of its stub); every
    public one a flag of ``finstab serve`` whose help states the declared range, and a row of
    the manual's table."""
    import ast
    import json
    from pathlib import Path

    from finstab import _core
    from finstab.__main__ import build_parser
    from finstab.server import server_settings

    declared = json.loads(_core.server_settings_json())
    names = [s["path"] for s in declared]
    assert {"address", "max_envs", "idle_timeout_s", "tls_key", "test_hooks"} <= set(names)
    # The stub's keywords.
    tree = ast.parse((Path(_core.__file__).parent / "_core.pyi").read_text())
    cls = next(c for c in tree.body if isinstance(c, ast.ClassDef) and c.name == "Server")
    new = next(f for f in cls.body if isinstance(f, ast.FunctionDef) and f.name == "__new__")
    assert sorted(a.arg for a in new.args.kwonlyargs) == sorted(names)
    # The CLI's flags, and their help from the declaration.
    serve = build_parser()._subparsers._group_actions[0].choices["serve"]  # type: ignore[union-attr]
    flags = {a.option_strings[0]: a for a in serve._actions if a.option_strings and a.dest != "help"}
    public = server_settings()
    assert sorted(flags) == sorted(s["flag"] for s in public)
    for s in public:
        assert flags[s["flag"]].help == s["help"] and s["flag"] == "--" + s["path"].replace("_", "-")
        if s["valid"]:
            assert s["valid"] in s["help"], s
    # The manual's table: one row per public setting.
    text = (Path(__file__).resolve().parents[1] / "docs" / "serving.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| `--")]
    documented = {f.strip("` ") for line in rows for f in line.split("|")[1].split("(")[0].split(",")}
    assert documented == {s["flag"] for s in public}


def test_a_remote_batch_refuses_what_the_in_process_batch_refuses() -> None:
    """Before its first reset a remote batch answers as the in-process one (default infos,
    a step refused); a 1-env batch in ``disabled`` mode refuses a step after its episode
    ended (the server's 1-env dm_env rule would start a new one)."""
    import json

    from finstab._core import CoreBatch, RemoteBatch

    texts = [json.dumps({"sim": {"episode_s": 0.5}})]
    for mode in ("next_step", "disabled"):
        remote = RemoteBatch(server().address, texts, mode, np.zeros(1, np.uint32))
        local = CoreBatch(texts, mode, 1, np.zeros(1, np.uint32))
        assert remote.env_info(0).keys() == local.env_info(0).keys()
        assert remote.env_final(0) is None and local.env_final(0) is None
        for b in (remote, local):
            with pytest.raises(ValueError, match="before reset"):
                b.step(np.zeros((1, 2)))
        assert_array_identical(remote.reset(seed=1), local.reset(seed=1))
        for _ in range(5):
            for x, y in zip(remote.step(np.zeros((1, 2))), local.step(np.zeros((1, 2)))):
                assert_array_identical(np.asarray(x), np.asarray(y))
        if mode == "disabled":
            for b in (remote, local):
                with pytest.raises(ValueError, match="ended"):
                    b.step(np.zeros((1, 2)))
        remote.close()


_FORKED_SERVER = """
import os, sys
from finstab._core import Server
s = Server(address="127.0.0.1:0")
pid = os.fork()
if pid == 0:
    try:
        s.shutdown()
        os._exit(3)
    except RuntimeError as e:
        code = 0 if "os.fork()" in str(e) else 4
    del s  # must not join the parent's serving thread
    sys.exit(code)
_, status = os.waitpid(pid, 0)
assert os.waitstatus_to_exitcode(status) == 0, os.waitstatus_to_exitcode(status)
s.shutdown()
print("ok")
"""


def test_a_server_in_a_forked_child_is_left_to_its_parent() -> None:
    r = subprocess.run([sys.executable, "-c", _FORKED_SERVER], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
