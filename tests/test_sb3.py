"""finstab.sb3.FinStabVecEnv: bit-for-bit equal to SB3's DummyVecEnv over FinStabEnv, the SB3
wrappers (VecNormalize with save/load, VecMonitor, VecFrameStack), and the algorithms."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC, TD3  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import (  # noqa: E402
    DummyVecEnv,
    VecFrameStack,
    VecMonitor,
    VecNormalize,
)
from stable_baselines3.common.vec_env.util import obs_space_info  # noqa: E402,F401

from conftest import action_sequence, assert_array_identical, busy_config  # noqa: E402
from finstab import FinStabEnv  # noqa: E402
from finstab.sb3 import FinStabVecEnv  # noqa: E402


def _compare_infos(a: dict, b: dict, where: str) -> None:
    assert set(a) == set(b), f"{where}: {sorted(set(a) ^ set(b))}"
    for k in a:
        x, y = a[k], b[k]
        if k == "episode":  # Monitor's: return and length exactly, wall time apart
            assert set(x) == set(y) == {"r", "l", "t"}, where
            assert (x["r"], x["l"]) == (y["r"], y["l"]) and type(x["l"]) is type(y["l"]), f"{where}: {x} vs {y}"
            continue
        if isinstance(x, np.ndarray):
            assert_array_identical(x, y, f"{where}[{k}]")
        else:
            assert type(x) is type(y) and (x == y or (x != x and y != y)), f"{where}[{k}]: {x!r} vs {y!r}"


def test_equals_dummy_vec_env_bit_for_bit() -> None:
    n, steps = 5, 400
    cfg = busy_config()
    ours = FinStabVecEnv(n, cfg, step_info=True, num_threads=2)
    # Monitor-wrapped, as SB3 users wrap their envs: FinStabVecEnv gives its "episode" info.
    ref = DummyVecEnv([lambda: Monitor(FinStabEnv(cfg)) for _ in range(n)])
    assert ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    ours.seed(77)
    ref.seed(77)
    assert_array_identical(ours.reset(), ref.reset(), "reset")
    for i in range(n):
        _compare_infos(ours.reset_infos[i], ref.reset_infos[i], f"reset_infos[{i}]")
    actions = action_sequence(n, steps, seed=2)
    dones = 0
    for k in range(steps):
        o1, r1, d1, i1 = ours.step(actions[k])
        o2, r2, d2, i2 = ref.step(actions[k])
        assert_array_identical(o1, o2, f"step {k} obs")
        assert_array_identical(r1, r2, f"step {k} rewards")
        assert_array_identical(d1, d2, f"step {k} dones")
        for i in range(n):
            _compare_infos(i1[i], i2[i], f"step {k} infos[{i}]")
            if d1[i]:
                _compare_infos(ours.reset_infos[i], ref.reset_infos[i], f"step {k} reset_infos[{i}]")
        dones += int(d1.sum())
    assert dones > 3 * n


def test_default_infos_hold_what_sb3_needs() -> None:
    env = FinStabVecEnv(3, busy_config())
    env.reset()
    seen = 0
    for _ in range(120):
        obs, rew, dones, infos = env.step(np.zeros((3, 2), np.float32))
        assert rew.dtype == np.float32 and dones.dtype == bool
        assert len({id(info) for info in infos}) == 3  # a dict of its own for every env
        for i, info in enumerate(infos):
            assert "TimeLimit.truncated" in info
            if dones[i]:
                seen += 1
                assert info["terminal_observation"].shape == (11,)
                assert "roll_reduction" in info and "roll_rms_rad" in info
                assert info["episode"]["l"] == info["episode_length"]
                assert info["episode"]["r"] == round(info["episode_return"], 6)
                assert not np.array_equal(info["terminal_observation"], obs[i])
            else:
                assert set(info) == {"TimeLimit.truncated"}
    assert seen >= 3


def test_seed_and_options_apply_to_the_next_reset_only() -> None:
    a = FinStabVecEnv(2, "train")
    b = FinStabVecEnv(2, "train")
    a.seed(5)
    b.seed(5)
    assert np.array_equal(a.reset(), b.reset())
    # The seeds were used once: a further reset continues the streams (a new episode).
    o1 = a.reset()
    assert a.env_method("episode_params")[0] != b.env_method("episode_params")[0]
    del o1
    a.set_options({"nope": 1})
    with pytest.raises(ValueError, match="options"):
        a.reset()


def test_attr_and_method_access() -> None:
    env = FinStabVecEnv(3, "paper")
    env.reset()
    assert env.get_attr("render_mode") == [None, None, None]
    assert env.get_attr("max_episode_steps", indices=[1]) == [20000]
    assert env.get_attr("config", 0)[0]["preset"] == "paper"
    env.set_attr("tag", "x", indices=[0, 2])
    assert env.get_attr("tag", [0, 2]) == ["x", "x"]
    assert len(env.env_method("episode_params")) == 3
    # The infos carry Monitor's "episode" entry natively.
    assert env.env_is_wrapped(Monitor) == [True, True, True]
    assert env.env_is_wrapped(VecNormalize) == [False, False, False]
    with pytest.warns(UserWarning):
        assert env.get_images() == [None, None, None]
    with pytest.raises(AttributeError):
        env.get_attr("no_such_attribute")


def test_bad_actions_raise_and_change_nothing() -> None:
    a, b = FinStabVecEnv(2), FinStabVecEnv(2)
    a.seed(1)
    b.seed(1)
    a.reset()
    b.reset()
    for act, exc in [(np.full((2, 2), np.inf), ValueError), (np.zeros((3, 2)), ValueError), (np.array([["a", "b"]] * 2), TypeError)]:
        with pytest.raises(exc, match="actions"):
            a.step(act)
    x = a.step(np.full((2, 2), 0.5))
    y = b.step(np.full((2, 2), 0.5))
    assert np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])


def test_wrappers_and_vecnormalize_save_load(tmp_path) -> None:
    # VecMonitor on top still works (it says that it replaces the native episode info).
    with pytest.warns(UserWarning, match="Monitor"):
        venv = VecFrameStack(VecMonitor(FinStabVecEnv(4, busy_config())), n_stack=3)
    norm = VecNormalize(venv, gamma=0.99)
    obs = norm.reset()
    assert obs.shape == (4, 33)
    episodes = 0
    for _ in range(150):
        obs, rew, dones, infos = norm.step(np.random.default_rng(0).uniform(-1, 1, (4, 2)))
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        for info in infos:
            if "episode" in info:
                episodes += 1
                assert info["terminal_observation"].shape == (33,)
    assert episodes >= 4
    path = tmp_path / "vecnormalize.pkl"
    norm.save(str(path))
    with pytest.warns(UserWarning, match="Monitor"):
        stack = VecFrameStack(VecMonitor(FinStabVecEnv(4, busy_config())), n_stack=3)
    loaded = VecNormalize.load(str(path), stack)
    assert np.allclose(loaded.obs_rms.mean, norm.obs_rms.mean)
    assert np.allclose(loaded.ret_rms.var, norm.ret_rms.var)
    loaded.reset()
    loaded.step(np.zeros((4, 2)))


@pytest.mark.slow
def test_ppo_learns_for_a_few_thousand_steps() -> None:
    env = VecNormalize(FinStabVecEnv(8, "realistic", obstacles_enabled=True), gamma=0.99)
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=256, n_epochs=4, seed=0, verbose=0, device="cpu")
    model.learn(total_timesteps=4096)
    obs = env.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (8, 2) and np.isfinite(actions).all()


@pytest.mark.parametrize("algo", [SAC, TD3])
def test_off_policy_algorithms_run(algo) -> None:
    env = FinStabVecEnv(2, "realistic")
    model = algo("MlpPolicy", env, learning_starts=64, buffer_size=2000, batch_size=64, seed=0, verbose=0, device="cpu")
    model.learn(total_timesteps=300)
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (2, 2)
