"""Snapshots that travel: ``get_state()`` pickles, deep-copies and turns into versioned bytes;
a state restored in another process (or read back from disk) continues bit for bit; a state
that does not fit the env, or bytes that are not a state, are refused with a ValueError
naming what is wrong, and the env is unchanged."""

from __future__ import annotations

import copy
import json
import multiprocessing
import pickle
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import busy_config
from finstab import FinStabEnv, FinStabVectorEnv
from finstab._core import CoreState

# Short episodes, obstacles, random seas: the continuations cross autoresets, so the envs'
# random streams must have travelled too.
BUSY = busy_config()


def _front_ends() -> list[Any]:
    from finstab.sb3 import FinStabVecEnv

    envs: list[Any] = [FinStabEnv(BUSY), FinStabVecEnv(3, BUSY)]
    envs += [FinStabVectorEnv(3, BUSY, autoreset_mode=m) for m in ("next_step", "same_step")]
    return envs


def _reset(env: Any, seed: int) -> None:
    from finstab.sb3 import FinStabVecEnv

    if isinstance(env, FinStabVecEnv):
        env.seed(seed)
        env.reset()
    else:
        env.reset(seed=seed)


def _actions(n: int, k: int) -> np.ndarray:
    j = np.arange(n * 2, dtype=np.float64).reshape(n, 2)
    return np.sin(0.37 * (7 * k + j))


def _step(env: Any, k: int) -> Any:
    if isinstance(env, FinStabEnv):
        out = env.step(_actions(1, k)[0])
        # A single env does not reset itself: the next episode continues its stream.
        return (out, env.reset()) if out[2] or out[3] else out
    return env.step(_actions(env.num_envs, k))


def _run(env: Any, start: int, steps: int) -> list[Any]:
    return [_step(env, k) for k in range(start, start + steps)]


def _same(a: Any, b: Any) -> bool:
    """Bit for bit, through tuples, lists, dicts and arrays (NaN equal to NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype != b.dtype or a.shape != b.shape:
            return False
        if a.dtype == object:
            return all(_same(x, y) for x, y in zip(a.ravel(), b.ravel()))
        return a.tobytes() == b.tobytes()
    if isinstance(a, (tuple, list)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        # SB3's monitor record {"r", "l", "t"}: "t" is wall-clock time, not the simulation's.
        keys = [k for k in a if not (k == "t" and a.keys() == {"r", "l", "t"})]
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in keys)
    if isinstance(a, float) and isinstance(b, float):
        return np.float64(a).tobytes() == np.float64(b).tobytes()
    return bool(a == b)


def test_a_state_pickles_deep_copies_and_round_trips_its_bytes() -> None:
    for env in _front_ends():
        name = type(env).__name__
        _reset(env, 4)
        _run(env, 0, 37)
        state = env.get_state()
        want = _run(env, 100, 90)
        data = state.to_bytes()
        assert isinstance(data, bytes) and data[:8] == b"FINSTABS"
        twins = {
            "pickle": pickle.loads(pickle.dumps(state)),
            "pickle protocol 2": pickle.loads(pickle.dumps(state, protocol=2)),
            "deepcopy": copy.deepcopy(state),
            "copy": copy.copy(state),
            "CoreState(bytes)": CoreState(data),
            "from_bytes(bytearray)": CoreState.from_bytes(bytearray(data)),
        }
        for how, twin in twins.items():
            assert isinstance(twin, CoreState)
            assert twin.to_bytes() == data, f"{name}, {how}: other bytes"
            env.set_state(twin)
            assert all(_same(x, y) for x, y in zip(_run(env, 100, 90), want)), f"{name}, {how}"
        # A copy is independent of what happens to the env afterwards.
        env.set_state(state)
        _run(env, 0, 5)
        assert state.to_bytes() == data


def test_a_state_describes_itself() -> None:
    env = FinStabVectorEnv(3, BUSY, autoreset_mode="same_step")
    env.reset(seed=1)
    s = env.get_state()
    assert (s.num_envs, s.autoreset_mode) == (3, "same_step")
    assert s.config_fingerprint.startswith("fnv1a64:") and len(s.config_fingerprint) == 24
    assert json.loads(s.config_json(2)) == env.config(2)
    with pytest.raises(ValueError, match="index: 3 is out of range for 3 envs"):
        s.config_json(3)
    assert repr(s) == "CoreState(num_envs=3, autoreset_mode='same_step')"
    assert CoreState.FORMAT_VERSION == 3
    data = s.to_bytes()
    # The prelude as documented: magic, format version, CRC-32 (zlib's) of the rest.
    assert data[:8] == b"FINSTABS"
    assert int.from_bytes(data[8:12], "little") == CoreState.FORMAT_VERSION
    assert int.from_bytes(data[12:16], "little") == zlib.crc32(data[16:])
    # The same configs give the same fingerprint; another config another one.
    assert FinStabVectorEnv(3, BUSY).get_state().config_fingerprint == s.config_fingerprint
    assert FinStabVectorEnv(3).get_state().config_fingerprint != s.config_fingerprint
    # The configs travel with the state: an env built from them takes it.
    other = FinStabVectorEnv(3, json.loads(s.config_json(0)), autoreset_mode="same_step")
    other.set_state(CoreState(data))


def _continue_in_worker(args: tuple[Any, CoreState, int, int]) -> list[Any]:
    """In a spawned process: build the env from its arguments, restore the state, step."""
    kind, state, start, steps = args
    env = FinStabEnv(BUSY) if kind == "single" else FinStabVectorEnv(3, BUSY, autoreset_mode=kind)
    env.reset(seed=12345)  # somewhere else entirely first
    env.set_state(state)
    return _run(env, start, steps)


@pytest.mark.parametrize("kind", ["single", "same_step", "next_step"])
def test_a_state_continues_bit_for_bit_in_another_process(kind: str) -> None:
    env = FinStabEnv(BUSY) if kind == "single" else FinStabVectorEnv(3, BUSY, autoreset_mode=kind)
    env.reset(seed=9)
    _run(env, 0, 41)
    state = env.get_state()
    want = _run(env, 200, 150)  # 150 steps of 6 s episodes: autoresets draw new episodes
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        got = pool.apply_async(_continue_in_worker, ((kind, state, 200, 150),)).get(timeout=240)
    assert len(got) == len(want)
    assert all(_same(x, y) for x, y in zip(got, want))


def test_a_state_stored_on_disk_is_read_back_by_a_new_interpreter(tmp_path: Path) -> None:
    env = FinStabVectorEnv(3, BUSY, autoreset_mode="same_step")
    env.reset(seed=5)
    _run(env, 0, 20)
    path = tmp_path / "state.bin"
    path.write_bytes(env.get_state().to_bytes())
    obs = np.stack([_step(env, k)[0] for k in range(50, 110)])
    code = textwrap.dedent(
        f"""
        import sys, json
        import numpy as np
        from finstab import FinStabVectorEnv
        from finstab._core import CoreState
        state = CoreState.from_bytes(open({str(path)!r}, "rb").read())
        env = FinStabVectorEnv(3, json.loads(state.config_json(0)), autoreset_mode=state.autoreset_mode)
        env.set_state(state)
        obs = []
        for k in range(50, 110):
            j = np.arange(6, dtype=np.float64).reshape(3, 2)
            obs.append(env.step(np.sin(0.37 * (7 * k + j)))[0])
        sys.stdout.buffer.write(np.stack(obs).tobytes())
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=240)
    assert r.returncode == 0, r.stderr.decode()
    assert r.stdout == obs.tobytes()


def _fingerprint(env: Any) -> bytes:
    """The env's whole state, to check that a refused call changed nothing."""
    data: bytes = env.get_state().to_bytes()
    return data


def test_a_state_that_does_not_fit_is_refused_and_the_env_is_unchanged() -> None:
    src = FinStabVectorEnv(3, BUSY)
    src.reset(seed=3)
    _run(src, 0, 4)
    state = src.get_state()
    slower = copy.deepcopy(BUSY)
    slower["ship"] = {"speed_kn": 9.0}
    cases = [
        (FinStabVectorEnv(4, BUSY), r"^state: num_envs: the state is of 3 envs, this batch has 4$"),
        (
            FinStabVectorEnv(3, BUSY, autoreset_mode="same_step"),
            r"^state: autoreset_mode: the state's is next_step, this batch's same_step$",
        ),
        (
            FinStabVectorEnv(3, slower),
            r"^state: config: env 0's config differs at ship\.speed_kn: \[8\.0,18\.0\] in the state, 9\.0 in this batch$",
        ),
        (FinStabEnv(BUSY), r"^state: num_envs: the state is of 3 envs, this batch has 1$"),
    ]
    for env, msg in cases:
        env.reset(seed=8)
        _run(env, 0, 3)
        before = _fingerprint(env)
        for s in (state, pickle.loads(pickle.dumps(state))):
            with pytest.raises(ValueError, match=msg):
                env.set_state(s)
            assert _fingerprint(env) == before
        # It still steps as it would have.
        twin = copy.deepcopy(env)
        assert all(_same(x, y) for x, y in zip(_run(env, 10, 5), _run(twin, 10, 5)))
    # A single env's state (autoreset disabled) does not fit a vector env of one.
    single = FinStabEnv(BUSY)
    single.reset(seed=0)
    one = FinStabVectorEnv(1, BUSY)
    with pytest.raises(ValueError, match="state: autoreset_mode: the state's is disabled"):
        one.set_state(single.get_state())


class _PickledState:
    """Pickles as a state whose bytes are ``data`` would (``CoreState.__reduce__``)."""

    def __init__(self, data: bytes) -> None:
        self.data = data

    def __reduce__(self) -> tuple[Any, tuple[bytes]]:
        return CoreState, (self.data,)


def test_bytes_that_are_not_a_fitting_state_are_refused() -> None:
    env = FinStabVectorEnv(2, BUSY)
    env.reset(seed=0)
    good = env.get_state().to_bytes()
    future = bytearray(good)
    future[8:12] = (CoreState.FORMAT_VERSION + 1).to_bytes(4, "little")
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0x01
    cases = [
        (b"", "state: truncated: 0 bytes"),
        (good[:10], "state: truncated: 10 bytes"),
        (b"\x80\x04 a pickle, not a state", "state: not a finstab state"),
        (good[:-1], "state: checksum"),
        (good[: len(good) // 2], "state: checksum"),
        (good + b"\0", "state: checksum"),
        (bytes(flipped), "state: checksum"),
        (bytes(future), "state: format_version: 4 is newer than this finstab"),
    ]
    before = _fingerprint(env)
    for data, msg in cases:
        with pytest.raises(ValueError, match=msg):
            CoreState.from_bytes(data)
        with pytest.raises(ValueError, match=msg):
            CoreState(data)
        # A damaged pickle of a state is refused in the same words when it is loaded.
        with pytest.raises(ValueError, match=msg):
            pickle.loads(pickle.dumps(_PickledState(data)))
    assert _fingerprint(env) == before
    for bad in (123, "FINSTABS", memoryview(good), None):
        with pytest.raises(TypeError, match="data: expected bytes or bytearray"):
            CoreState.from_bytes(bad)
    with pytest.raises(TypeError, match="state: expected a snapshot from get_state"):
        env.set_state(good)  # bytes, not a CoreState
    assert _fingerprint(env) == before
