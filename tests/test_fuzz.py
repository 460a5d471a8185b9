"""Property-based fuzz of the Python edge (hypothesis): actions, configurations and
lifecycle. Whatever is thrown at it, finstab either works or raises the documented exception
(ValueError / TypeError / MemoryError naming what is wrong, ClosedEnvironmentError after
close), never another exception, a crash or a silently changed state.

CI runs a short smoke; ``FINSTAB_FUZZ_EXAMPLES=2000 python -m pytest tests/test_fuzz.py``
runs a long fuzz.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from finstab import FinStabEnv, FinStabVectorEnv, _core  # noqa: E402
from finstab._config import OVERRIDES  # noqa: E402

EXAMPLES = int(os.environ.get("FINSTAB_FUZZ_EXAMPLES", "60"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.integers(min_value=-5, max_value=100),
    st.sampled_from([0, 1, -1, 0.5, 1e-300, 5e-324, 1e308, 10**400]),
)
values = st.one_of(
    numbers,
    st.lists(numbers, max_size=3),
    st.text(max_size=8),
    st.booleans(),
    st.none(),
    st.sampled_from([1j, object(), (1, 2), {"a": 1}, [[1, 2]], b"x", "unlimited", "penalize"]),
)


_SECTION_KEY = re.compile(r"\b(sim|ship|fins|waves|obstacles|constraint|reward|initial|uncertainty|observation)\.\w+")


def _named(e: Exception, keys: list[str]) -> bool:
    """Whether the error names one of ``keys`` or a configuration key (a cross-field rule
    may name the other key of the pair)."""
    text = str(e)
    return any(k in text for k in keys) or bool(_SECTION_KEY.search(text))


@FUZZ
@given(st.dictionaries(st.sampled_from(sorted(OVERRIDES)), values, min_size=1, max_size=3))
def test_configuration_keywords_work_or_name_the_key(kw) -> None:
    try:
        env = FinStabEnv(**kw)
    except (ValueError, TypeError) as e:
        keys = []
        for name in kw:
            sec, key = OVERRIDES[name]
            keys += [name, f"{sec}.{key}", sec]
        assert _named(e, keys), (kw, e)
        return
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and math.isfinite(r)
        if term or trunc:
            env.reset()


sections = st.sampled_from(["sim", "ship", "fins", "waves", "obstacles", "constraint", "reward", "initial"])


@FUZZ
@given(st.dictionaries(sections, st.one_of(values, st.dictionaries(st.text(max_size=12), values, max_size=2)), max_size=3))
def test_configuration_dicts_work_or_name_the_key(cfg) -> None:
    try:
        FinStabEnv(cfg)
    except (ValueError, TypeError) as e:
        assert _named(e, list(cfg) + ["config"]), (cfg, e)


actions = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=5),
    st.lists(st.floats(min_value=-3, max_value=3), min_size=2, max_size=2),
    st.sampled_from([None, "ab", [[1, 2]], [1j, 2], object(), np.zeros((2, 2)), np.array([1, 2], np.int8)]),
)


@FUZZ
@given(st.lists(actions, min_size=1, max_size=6))
def test_actions_step_or_raise_leaving_the_state_unchanged(seq) -> None:
    a, b = FinStabEnv(), FinStabEnv()
    a.reset(seed=9)
    b.reset(seed=9)
    for act in seq:
        try:
            out = a.step(act)
        except (ValueError, TypeError) as e:
            assert "action" in str(e), e
            continue
        want = b.step(np.asarray(act, dtype=np.float64))
        assert np.array_equal(out[0], want[0]) and out[1] == want[1]
    # After all the refused actions the twins are still in step.
    x, y = a.step([0.2, 0.2]), b.step([0.2, 0.2])
    assert np.array_equal(x[0], y[0])


ops = st.sampled_from(["reset", "reset_seed", "reset_list", "reset_mask", "step", "step_bad", "copy", "snapshot",
                       "snapshot_bytes", "restore", "render", "close", "threads"])


@FUZZ
@given(st.lists(ops, min_size=1, max_size=12), st.integers(min_value=-(2**65), max_value=2**65))
def test_lifecycle_sequences_only_raise_documented_errors(seq, seed) -> None:
    from gymnasium.error import ClosedEnvironmentError

    env = FinStabVectorEnv(3, render_mode="rgb_array", episode_s=2.0, autoreset_mode="disabled")
    snap = None
    for op in seq:
        try:
            if op == "reset":
                env.reset()
            elif op == "reset_seed":
                env.reset(seed=seed)
            elif op == "reset_list":
                env.reset(seed=[seed, None, 1])
            elif op == "reset_mask":
                env.reset(options={"reset_mask": np.array([True, False, True])})
            elif op == "step":
                env.step(np.zeros((3, 2)))
            elif op == "step_bad":
                env.step(np.full((3, 2), np.nan))
            elif op == "copy":
                import copy

                env = copy.deepcopy(env)
            elif op == "snapshot":
                snap = env.get_state()
            elif op == "snapshot_bytes":
                snap = _core.CoreState(env.get_state().to_bytes())
            elif op == "restore" and snap is not None:
                env.set_state(snap)
            elif op == "render":
                env.render_frames([0, 2])
            elif op == "close":
                env.close()
            elif op == "threads":
                env.num_threads = abs(seed) % 3000
        except ClosedEnvironmentError:
            assert env._core.closed
        except (ValueError, TypeError) as e:
            assert str(e), op
    if not env._core.closed:
        env.close()


_STATE_ENV = {"episode_s": 2.0, "obstacles_enabled": True, "mean_gap_s": 0.0}


@FUZZ
@given(st.lists(st.tuples(st.integers(min_value=0), st.integers(min_value=0, max_value=255)), min_size=1,
                max_size=4), st.booleans())
def test_damaged_state_bytes_are_refused_or_restore_into_an_env_that_stays_usable(edits, fix_checksum) -> None:
    # Bytes edited anywhere: refused (ValueError), whatever the edit. With the checksum
    # recomputed over the edit (a forgery, not damage) the checks of the decoded state refuse
    # most; one that passes restores, and the env then works or raises documented errors.
    import zlib

    env = FinStabVectorEnv(3, autoreset_mode="same_step", **_STATE_ENV)
    env.reset(seed=1)
    env.step(np.zeros((3, 2)))
    good = env.get_state().to_bytes()
    data = bytearray(good)
    for at, value in edits:
        data[at % len(data)] = value
    if fix_checksum:
        data[12:16] = zlib.crc32(bytes(data[16:])).to_bytes(4, "little")
    try:
        state = _core.CoreState(bytes(data))
    except ValueError as e:
        assert str(e).startswith("state: "), e
        assert bytes(data) != good or fix_checksum
        return
    try:
        env.set_state(state)
    except ValueError as e:
        assert str(e).startswith("state: "), e
        return
    for _ in range(3):
        try:
            env.step(np.zeros((3, 2)))
        except (ValueError, RuntimeError) as e:
            assert str(e), e


def test_the_limits_are_exported() -> None:
    assert _core.MAX_ENVS == 2**20 and _core.MAX_THREADS == 1024
    assert _core.RENDER_MAX_BYTES == 2**30 and _core.MAX_CONFIG_BYTES == 2**20
    assert _core.MAX_EPISODE_RECORDS == _core.MAX_ROLLOUT_RECORDS == 2**24
