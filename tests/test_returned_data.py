"""Nothing a front end returns is shared between two calls.

Users keep what an env returns (replay and rollout buffers), so every mutable object of a
call's observation, info, rewards and flags must be new: Gymnasium >= 1.4's ``check_env``
(``check_returned_data_not_reused``) and its passive checker refuse an env that hands out
the same array or dict twice. Checked here for every front end, in-process and on a server,
across reset, steps, the episode ends of every autoreset mode and a second reset: with
Gymnasium's own ``data_shares_objects`` and with an identity walk of our own, which also
looks inside lists (SB3's infos) and at objects Gymnasium's walk ignores.
"""

from __future__ import annotations

import atexit
import itertools
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import passive_env_checker
from gymnasium.utils.env_checker import check_env

from finstab import FinStabEnv, FinStabVectorEnv
from finstab.sb3 import FinStabVecEnv

#: Short episodes, so that every sequence below crosses episode ends.
STEPS = 3
SMOKE = {"config": "smoke", "max_episode_steps": STEPS}

_SERVER: Any = None


def _address() -> str:
    global _SERVER
    if _SERVER is None:
        from finstab._core import Server

        _SERVER = Server(address="127.0.0.1:0")
        atexit.register(_SERVER.shutdown)
    return str(_SERVER.address)


def _where(remote: bool) -> dict[str, Any]:
    return {"address": _address()} if remote else {}


_IMMUTABLE = (int, float, bool, complex, str, bytes, type(None), np.generic)


def _mutables(x: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    """Every mutable object reachable from ``x`` (containers included), with its path."""
    if isinstance(x, _IMMUTABLE):
        return
    if isinstance(x, tuple):
        for i, v in enumerate(x):
            yield from _mutables(v, f"{path}[{i}]")
        return
    yield path, x
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _mutables(v, f"{path}[{k!r}]")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _mutables(v, f"{path}[{i}]")
    elif isinstance(x, np.ndarray) and x.dtype == object:
        for i, v in enumerate(x.flat):
            yield from _mutables(v, f"{path}.flat[{i}]")


def assert_nothing_shared(calls: list[tuple[str, Any]]) -> None:
    """No two calls' results share a mutable object or an array's memory (the results are
    all alive here, so no id is reused)."""
    assert len(calls) >= 4
    seen = [(name, list(_mutables(result))) for name, result in calls]
    for (n1, m1), (n2, m2) in itertools.combinations(seen, 2):
        ids = {id(o): p for p, o in m1}
        for p, o in m2:
            assert id(o) not in ids, f"{n1}{ids[id(o)]} is {n2}{p}"
        a1 = [(p, o) for p, o in m1 if isinstance(o, np.ndarray) and o.dtype != object]
        a2 = [(p, o) for p, o in m2 if isinstance(o, np.ndarray) and o.dtype != object]
        for (p1, x), (p2, y) in itertools.product(a1, a2):
            assert not np.shares_memory(x, y), f"{n1}{p1} shares memory with {n2}{p2}"
    # Gymnasium's own walk, on what it walks (observations and infos), where it has one (1.4).
    shares = getattr(passive_env_checker, "data_shares_objects", None)
    if shares is not None:
        for (n1, r1), (n2, r2) in itertools.combinations(calls, 2):
            assert not shares(r1, r2), f"{n1} and {n2} share an object (Gymnasium)"


def _single_calls(env: FinStabEnv) -> list[tuple[str, Any]]:
    calls: list[tuple[str, Any]] = [("reset", env.reset(seed=1))]
    a = np.zeros(2, np.float32)
    for k in range(STEPS + 2):
        r = env.step(a)
        calls.append((f"step {k}", r))
        if r[2] or r[3]:
            calls.append((f"reset after step {k}", env.reset()))
    calls.append(("second reset(seed)", env.reset(seed=1)))
    calls.append(("step after it", env.step(a)))
    return calls


@pytest.mark.parametrize("remote", [False, True], ids=["local", "remote"])
def test_single_env(remote: bool) -> None:
    env = FinStabEnv(**SMOKE, **_where(remote))
    assert_nothing_shared(_single_calls(env))
    # Episode statistics on the last step (the info grows): still nothing shared.
    env.close()


@pytest.mark.parametrize("remote", [False, True], ids=["local", "remote"])
@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
def test_vector_env_in_every_autoreset_mode(mode: str, remote: bool) -> None:
    n = 3
    env = FinStabVectorEnv(n, autoreset_mode=mode, **SMOKE, **_where(remote))
    calls: list[tuple[str, Any]] = [("reset", env.reset(seed=1))]
    a = np.zeros((n, 2), np.float32)
    finals = 0
    for k in range(2 * STEPS + 2):
        r = env.step(a)
        calls.append((f"step {k}", r))
        finals += "final_obs" in r[4]
        ended = r[2] | r[3]
        if mode == "disabled" and ended.any():
            calls.append((f"reset_mask after step {k}", env.reset(options={"reset_mask": ended})))
    calls.append(("second reset(seed)", env.reset(seed=1)))
    assert (finals > 0) == (mode == "same_step")
    assert_nothing_shared(calls)
    env.close()


@pytest.mark.parametrize("remote", [False, True], ids=["local", "remote"])
@pytest.mark.parametrize("step_info", [False, True])
def test_sb3_vec_env(step_info: bool, remote: bool) -> None:
    n = 2
    env = FinStabVecEnv(n, step_info=step_info, **SMOKE, **_where(remote))
    env.seed(1)
    # reset_infos is an attribute, one list whose entry i is env i's info of its last reset
    # (as in SB3's DummyVecEnv): each reset puts a new info there.
    calls: list[tuple[str, Any]] = [("reset", (env.reset(), tuple(env.reset_infos)))]
    a = np.zeros((n, 2), np.float32)
    for k in range(2 * STEPS + 1):
        r = env.step(a)
        calls.append((f"step {k}", (r, tuple(i for i, d in zip(env.reset_infos, r[2]) if d))))
    assert any("terminal_observation" in i for _, ((*_, infos), _) in calls[1:] for i in infos)
    calls.append(("second reset", (env.reset(), tuple(env.reset_infos))))
    assert_nothing_shared(calls)
    env.close()


@pytest.mark.parametrize("remote", [False, True], ids=["local", "remote"])
def test_gymnasium_check_env_passes_on_the_newest_checks(remote: bool) -> None:
    # check_env (check_returned_data_not_reused among its checks since Gymnasium 1.4) with
    # warnings as errors, with and without rendering.
    # (Rendering is in-process only: a remote env refuses it.)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("finstab/FinStab-v0", **_where(remote)).unwrapped, skip_render_check=True)
        if not remote:
            env = gym.make("finstab/FinStab-v0", render_mode="rgb_array", **SMOKE)
            check_env(env.unwrapped, skip_render_check=False)


def _no_warnings(run: Callable[[], None]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run()


def test_make_and_sync_make_vec_under_the_passive_checker_warn_nothing() -> None:
    # gymnasium.make wraps the env in its passive checker (data reuse among its checks since
    # Gymnasium 1.4), and so does every sub-env of a sync make_vec.
    def make() -> None:
        env = gym.make("finstab/FinStab-v0", sea_state=6, speed_kn=15)
        env.reset(seed=0)
        for _ in range(3):
            env.step(env.action_space.sample())

    def make_vec() -> None:
        env = gym.make_vec("finstab/FinStab-v0", num_envs=2, vectorization_mode="sync", **SMOKE)
        env.reset(seed=0)
        for _ in range(2 * STEPS):
            _, _, _, _, info = env.step(env.action_space.sample())
        # The flags still batch as bool arrays, not object arrays.
        assert info["obstacle_active"].dtype == np.bool_
        assert info["obstacle_warning"].dtype == np.bool_

    _no_warnings(make)
    _no_warnings(make_vec)


def test_the_info_flags_are_new_0d_bool_arrays() -> None:
    # What TorchRL's info readers (they ask .dtype) and SyncVectorEnv (it batches by dtype)
    # need, and a new object every time.
    env = FinStabEnv(**SMOKE)
    _, i0 = env.reset(seed=0)
    *_, i1 = env.step(np.zeros(2, np.float32))
    for k in ("obstacle_active", "obstacle_warning"):
        for i in (i0, i1):
            assert isinstance(i[k], np.ndarray) and i[k].shape == () and i[k].dtype == np.bool_
        assert i0[k] is not i1[k]
        i1[k][()] = True  # the user's to change
        assert env.step(np.zeros(2, np.float32))[4][k] is not i1[k]
