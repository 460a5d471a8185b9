"""FinStabVectorEnv: bit-for-bit equal to gymnasium's SyncVectorEnv over FinStabEnv in every
autoreset mode, Gymnasium's vector wrappers, make_vec, per-env configs, bad input and
threads."""

from __future__ import annotations

import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from conftest import action_sequence, assert_array_identical, assert_info_equal, busy_config
from finstab import FinStabEnv, FinStabVectorEnv


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_equals_sync_vector_env_bit_for_bit(mode) -> None:
    n, steps = 7, 400
    cfg = busy_config()
    ours = FinStabVectorEnv(n, cfg, autoreset_mode=mode, num_threads=2)
    ref = SyncVectorEnv([lambda: FinStabEnv(cfg) for _ in range(n)], autoreset_mode=mode)
    assert ours.single_observation_space == ref.single_observation_space
    assert ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    o1, i1 = ours.reset(seed=1000)
    o2, i2 = ref.reset(seed=1000)
    assert_array_identical(o1, o2, "reset obs")
    assert_info_equal(i1, i2, "reset info")
    actions = action_sequence(n, steps, seed=1)
    ends = 0
    for k in range(steps):
        r1 = ours.step(actions[k])
        r2 = ref.step(actions[k])
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), r1[:4], r2[:4]):
            assert_array_identical(x, y, f"step {k} {name}")
        assert_info_equal(r1[4], r2[4], f"step {k} info")
        ends += int(r1[2].sum() + r1[3].sum())
    assert ends > 3 * n  # many autoresets, terminations and truncations
    # A second reset with a list of seeds.
    seeds = [5, None, 7, 8, None, 10, 11]
    o1, i1 = ours.reset(seed=seeds)
    o2, i2 = ref.reset(seed=seeds)
    assert_array_identical(o1, o2)
    assert_info_equal(i1, i2)


def test_disabled_mode_with_reset_mask_equals_sync() -> None:
    n = 4
    cfg = dict(busy_config(), sim={"episode_s": 3.0, "capsize_deg": 20.0})
    ours = FinStabVectorEnv(n, cfg, autoreset_mode=AutoresetMode.DISABLED)
    ref = SyncVectorEnv([lambda: FinStabEnv(cfg) for _ in range(n)], autoreset_mode=AutoresetMode.DISABLED)
    ours.reset(seed=3)
    ref.reset(seed=3)
    done = np.zeros(n, bool)
    rng = np.random.default_rng(0)
    for k in range(200):
        if done.any():
            opts = {"reset_mask": done.copy()}
            r1 = ours.reset(options=opts)
            r2 = ref.reset(options={"reset_mask": done.copy()})
            assert_array_identical(r1[0], r2[0])
            assert_info_equal(r1[1], r2[1])
        a = rng.uniform(-1, 1, (n, 2))
        r1 = ours.step(a)
        r2 = ref.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            assert_array_identical(x, y, f"step {k}")
        assert_info_equal(r1[4], r2[4])
        done = r1[2] | r1[3]
    with pytest.raises(ValueError, match="ended"):
        while not (done := ours.step(np.zeros((n, 2)))[3]).any():
            pass
        ours.step(np.zeros((n, 2)))


@pytest.mark.parametrize(
    "mask, exc",
    [
        ([True, False], TypeError),
        (np.array([True]), ValueError),
        (np.array([1, 0]), TypeError),
        (np.array([False, False]), ValueError),
    ],
)
def test_reset_mask_is_validated_like_gymnasium(mask, exc) -> None:
    env = FinStabVectorEnv(2, autoreset_mode="disabled")
    env.reset(seed=0)
    with pytest.raises(exc, match="reset_mask"):
        env.reset(options={"reset_mask": mask})


def test_bad_actions_and_seeds_change_nothing() -> None:
    a = FinStabVectorEnv(3)
    b = FinStabVectorEnv(3)
    a.reset(seed=9)
    b.reset(seed=9)
    bad = [
        (np.full((3, 2), np.nan), ValueError),
        (np.zeros((2, 2)), ValueError),
        (np.zeros((3, 3)), ValueError),
        (np.zeros(6), ValueError),
        (np.array([["x", "y"]] * 3), TypeError),
    ]
    for act, exc in bad:
        with pytest.raises(exc, match="actions"):
            a.step(act)
    for seed, exc in [([1, 2], ValueError), (-5, ValueError), ([1, "a", 3], TypeError)]:
        with pytest.raises(exc, match="seed"):
            a.reset(seed=seed)
    x = a.step(np.full((3, 2), 0.25))
    y = b.step(np.full((3, 2), 0.25))
    for u, v in zip(x[:4], y[:4]):
        assert_array_identical(u, v)


def test_make_vec_in_every_mode_gives_the_same_episodes() -> None:
    results = {}
    for mode in ("sync", "async", "vector_entry_point"):
        env = gym.make_vec("finstab/FinStab-v0", num_envs=3, vectorization_mode=mode, config="train")
        obs, _ = env.reset(seed=21)
        traj = [obs]
        for k in range(30):
            obs, *_ = env.step(np.full((3, 2), 0.1 * (k % 5) - 0.2, np.float32))
            traj.append(obs)
        results[mode] = np.stack(traj)
        env.close()
    assert isinstance(gym.make_vec("finstab/FinStab-v0", num_envs=2), FinStabVectorEnv)
    assert np.array_equal(results["sync"], results["vector_entry_point"])
    assert np.array_equal(results["async"], results["vector_entry_point"])
    v = gym.make_vec("finstab/FinStab-v0", num_envs=2)
    assert v.max_episode_steps == 2000
    assert v.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP


def test_vector_wrappers() -> None:
    from gymnasium.wrappers.vector import NormalizeObservation, RecordEpisodeStatistics

    env = RecordEpisodeStatistics(NormalizeObservation(FinStabVectorEnv(4, busy_config())))
    env.reset(seed=0)
    episodes = 0
    for _ in range(200):
        obs, r, te, tr, info = env.step(env.action_space.sample())
        assert np.isfinite(obs).all()
        if "episode" in info:
            episodes += int(info["_episode"].sum())
            assert "roll_reduction" in info
    assert episodes >= 4


def test_per_env_configs() -> None:
    env = FinStabVectorEnv(
        3, "realistic", env_configs=[None, {"ship": {"speed_kn": 18.0}}, {"waves": {"sea_state": 3}}]
    )
    env.reset(seed=0)
    assert env.episode_params(0)["speed_kn"] == 12.0
    assert env.episode_params(1)["speed_kn"] == 18.0
    assert env.episode_params(2)["sea_state"] == 3
    with pytest.raises(ValueError, match=r"configs\[1\]\.waves\.components"):
        FinStabVectorEnv(2, env_configs=[None, {"waves": {"components": 32}}])
    with pytest.raises(ValueError, match="env_configs"):
        FinStabVectorEnv(2, env_configs=[None])


def _other_value(path: str, default: object) -> object:
    """A valid value of ``path`` other than its default (for the keys of a shared check)."""
    special = {
        "sim.dt_s": 0.05,
        "sim.episode_s": 100.0,
        "observation.history_padding": "zero",
        "residual.policy": "rbf-coop",
        "observation.wave_preview_spacing_s": 1.0,
        "uncertainty.hull_spread": 0.1,
    }
    if path in special:
        return special[path]
    if isinstance(default, bool):
        return not default
    if isinstance(default, int):
        return default + 1
    assert isinstance(default, float), (path, default)
    return default * 0.5 if default else 1.0


def test_every_declared_shared_key_must_agree_and_only_those() -> None:
    """The keys a batch must share are those declared ``x-batch = "shared"`` in Rust: each is
    refused naming it when one env differs, and a key that is not shared may differ."""
    from finstab._config import SETTINGS

    shared = [p for p, s in SETTINGS.items() if s["shared"]]
    assert {"sim.dt_s", "waves.components", "observation.history_steps", "residual.policy"} <= set(shared)
    base = {"observation": {"wave_preview_s": 2.0}}  # the preview's keys need it on
    for path in shared:
        section, key = path.split(".")
        if path == "observation.wave_preview_s":
            value: object = 4.0
        else:
            value = _other_value(path, SETTINGS[path]["default"])
        other = {section: {key: value}}
        if section == "observation":
            other["observation"] = {**base["observation"], key: value}
        with pytest.raises(ValueError, match=rf"configs\[1\]\.{section}\.{key}"):
            FinStabVectorEnv(2, base, env_configs=[None, other])
    # Not shared: per-env speed, sea, hull spread, reward weights and the radar's error model.
    for path in ["ship.speed_kn", "waves.hs_m", "uncertainty.hull_spread", "reward.roll_weight",
                 "observation.wave_preview_error_rms"]:
        assert not SETTINGS[path]["shared"], path
        section, key = path.split(".")
        FinStabVectorEnv(2, base, env_configs=[None, {section: {key: _other_value(path, SETTINGS[path]["default"])}}])


def test_threads_step_concurrently_and_release_the_gil() -> None:
    big = FinStabVectorEnv(2048, num_threads=1)
    small = FinStabVectorEnv(2048, num_threads=1)
    big.reset(seed=0)
    small.reset(seed=0)
    a = np.zeros((2048, 2))
    steps = 40

    # While one thread steps the core, the interpreter keeps running Python code.
    ticks = 0
    stop = threading.Event()

    def count() -> None:
        nonlocal ticks
        while not stop.is_set():
            ticks += 1

    counter = threading.Thread(target=count)
    counter.start()
    t0 = time.perf_counter()
    for _ in range(steps):
        big._core.step(a)
    elapsed = time.perf_counter() - t0
    stop.set()
    counter.join()
    assert ticks > 1000, f"the counter thread barely ran ({ticks}) during {elapsed:.2f} s of stepping"

    # Two envs stepped from two threads give the same results as stepped in turn.
    out = {}

    def run(name: str, env: FinStabVectorEnv) -> None:
        o = None
        for _ in range(steps):
            o = env.step(a)[0]
        out[name] = o

    threads = [threading.Thread(target=run, args=(k, e)) for k, e in (("big", big), ("small", small))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ref = FinStabVectorEnv(2048, num_threads=1)
    ref.reset(seed=0)
    for _ in range(2 * steps):
        o = ref.step(a)[0]
    assert np.array_equal(out["big"], o)
    ref2 = FinStabVectorEnv(2048, num_threads=1)
    ref2.reset(seed=0)
    for _ in range(steps):
        o2 = ref2.step(a)[0]
    assert np.array_equal(out["small"], o2)


def test_thread_count_does_not_change_results() -> None:
    outs = []
    for threads in (1, 2, 0):
        env = FinStabVectorEnv(300, busy_config(), num_threads=threads)
        env.reset(seed=4)
        acts = action_sequence(300, 60, seed=3)
        for k in range(60):
            o = env.step(acts[k])[0]
        outs.append(o)
    assert np.array_equal(outs[0], outs[1]) and np.array_equal(outs[0], outs[2])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_info_episode_keeps_exactly_the_episode_part(mode) -> None:
    n, steps = 6, 200
    cfg = busy_config()
    full = FinStabVectorEnv(n, cfg, autoreset_mode=mode)
    lean = FinStabVectorEnv(n, cfg, autoreset_mode=mode, info="episode")
    full.reset(seed=3)
    _, i0 = lean.reset(seed=3)
    assert i0 == {}
    episode_keys = {
        "roll_reduction", "roll_rms_rad", "roll_std_rad", "passive_roll_rms_rad", "passive_roll_std_rad",
        "max_abs_roll_rad", "episode_length", "episode_return", "violation_steps", "max_violation_m",
        "clipped_steps", "fin_travel_rad",
    }
    keep = episode_keys | {f"_{k}" for k in episode_keys}
    actions = action_sequence(n, steps, seed=5)
    ends = 0
    for k in range(steps):
        a = full.step(actions[k])
        b = lean.step(actions[k])
        for x, y in zip(a[:4], b[:4]):
            assert_array_identical(x, y)
        want = {key: v for key, v in a[4].items() if key in keep}
        if "final_info" in a[4]:
            want["final_obs"] = a[4]["final_obs"]
            want["_final_obs"] = a[4]["_final_obs"]
            want["final_info"] = {key: v for key, v in a[4]["final_info"].items() if key in keep}
            want["_final_info"] = a[4]["_final_info"]
        assert_info_equal(b[4], want, f"step {k}")
        ends += int((a[2] | a[3]).sum())
    assert ends > n
    with pytest.raises(ValueError, match="info"):
        FinStabVectorEnv(1, info="some")


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_large_batch_info_is_built_on_threads_with_the_same_values(mode) -> None:
    """From 512 envs on, the info columns are written on the batch's threads: the info is
    the same on 1 and 2 threads, and each env's row equals its own info."""
    n, steps = 600, 170
    cfg = busy_config()
    envs = [FinStabVectorEnv(n, cfg, autoreset_mode=mode, num_threads=t) for t in (1, 2)]
    infos = [e.reset(seed=17)[1] for e in envs]
    assert_info_equal(infos[0], infos[1], "reset")
    actions = action_sequence(n, steps, seed=8)
    ends = 0
    for k in range(steps):
        outs = [e.step(actions[k]) for e in envs]
        assert_info_equal(outs[0][4], outs[1][4], f"step {k}")
        ends += int(outs[0][2].sum() + outs[0][3].sum())
        info = outs[1][4]
        for i in (0, 299, 300, 301, n - 1):  # both threads' parts
            own = envs[1]._core.env_info(i)
            for key, v in own.items():
                assert info[f"_{key}"][i]
                assert np.array_equal(np.asarray(info[key][i]), np.asarray(v)), (k, i, key)
    assert ends > 200  # autoresets in both threads' parts


def test_large_batch_reset_mask_info_has_zeros_outside_the_mask() -> None:
    n = 600
    env = FinStabVectorEnv(n, busy_config(), autoreset_mode=AutoresetMode.DISABLED, num_threads=2)
    env.reset(seed=2)
    mask = np.zeros(n, dtype=bool)
    mask[::7] = True
    mask[400:420] = True
    _, info = env.reset(options={"reset_mask": mask})
    assert np.array_equal(info["_roll_rad"], mask)
    assert np.all(info["roll_rad"][~mask] == 0.0)
    for i in np.flatnonzero(mask)[::11]:
        assert info["roll_rad"][i] == env._core.env_info(int(i))["roll_rad"]


def test_float32_actions_are_read_as_their_float64_values() -> None:
    """float32 (the action space's dtype) goes to the core without a copy in numpy; the
    results equal those of the same actions widened to float64 first, also when the array
    is not contiguous."""
    n, steps = 5, 120
    cfg = busy_config()
    a32 = action_sequence(n, steps, seed=4)
    runs = []
    for kind in ("f32", "f64", "strided", "unaligned"):
        env = FinStabVectorEnv(n, cfg)
        env.reset(seed=6)
        out = []
        for k in range(steps):
            if kind == "f32":
                a = a32[k]
            elif kind == "f64":
                a = a32[k].astype(np.float64)
            elif kind == "strided":
                a = np.repeat(a32[k], 2, axis=1)[:, ::2]
                assert a.dtype == np.float32 and not a.flags.c_contiguous
            else:
                a = np.frombuffer(b"\0" + a32[k].tobytes(), np.float32, offset=1).reshape(n, 2)
                assert not a.flags.aligned
            out.append(env.step(a)[:4])
        runs.append(out)
    for k in range(steps):
        for x, *others in zip(*(r[k] for r in runs)):
            for y in others:
                assert_array_identical(x, y, f"step {k}")
    one32, one64 = FinStabEnv(cfg), FinStabEnv(cfg)
    one32.reset(seed=3)
    one64.reset(seed=3)
    for k in range(steps):
        x = one32.step(a32[k][0])
        y = one64.step(a32[k][0].astype(np.float64))
        assert_array_identical(x[0], y[0], f"step {k}")
        assert x[1:4] == y[1:4]
        if x[2] or x[3]:
            one32.reset()
            one64.reset()
    # The core itself names what it takes.
    two = FinStabVectorEnv(2)
    core = two._core
    core.reset(0, None)
    with pytest.raises(TypeError, match="float64 or float32"):
        core.step(np.zeros((2, 2), dtype=np.int64))
    with pytest.raises(TypeError, match="float64 or float32"):
        core.step([[0.0, 0.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match=r"actions: expected shape \(2, 2\)"):
        core.step(np.zeros((3, 2), dtype=np.float32))
