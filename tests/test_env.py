"""FinStabEnv: Gymnasium's and SB3's checkers, the configuration forms, the info, and bad
input (clear exceptions, state unchanged)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import finstab
from finstab import FinStabEnv


def test_gymnasium_check_env_is_clean() -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("finstab/FinStab-v0").unwrapped, skip_render_check=True)
    check_env(FinStabEnv(config="paper"), skip_render_check=True)


def test_sb3_check_env_is_clean() -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(FinStabEnv(), warn=True)


def test_spaces_and_first_observation() -> None:
    env = FinStabEnv()
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert env.observation_space.shape == (11,) and env.observation_space.dtype == np.float32
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (11,)
    assert env.observation_space.contains(obs)
    assert obs[0] == np.float32(0.2)  # the paper's initial roll
    assert info["time_s"] == 0.0 and info["obstacle_fin"] in (-1, 0, 1, 2, 3)
    assert np.isclose(obs[10], 12 * 1852 / 3600)


def test_step_returns_gymnasium_types_and_info() -> None:
    env = FinStabEnv()
    env.reset(seed=0)
    obs, r, term, trunc, info = env.step(np.array([0.5, -0.5], np.float32))
    assert isinstance(r, float) and isinstance(term, bool) and isinstance(trunc, bool)
    for key in ("roll_rad", "passive_roll_rad", "wave_moment_nm", "violation_m", "clearance_m"):
        assert isinstance(info[key], float), key
    for key, shape in (("fin_angle_rad", (2,)), ("fin_command_rad", (2,)), ("obstacle_center_m", (3,))):
        assert info[key].shape == shape and info[key].dtype == np.float64
    assert info["clipped"].dtype == bool
    assert info["time_s"] == pytest.approx(0.1)
    # The fin moves at most 20°/s · 0.1 s towards its command.
    assert np.allclose(np.abs(info["fin_angle_rad"]), np.deg2rad(2.0))
    assert np.allclose(info["fin_command_rad"], [np.deg2rad(10.0), -np.deg2rad(10.0)], atol=1e-7)


def test_episode_truncates_with_statistics() -> None:
    env = FinStabEnv(episode_s=5.0)
    env.reset(seed=1)
    for k in range(50):
        obs, r, term, trunc, info = env.step(np.zeros(2))
        assert trunc == (k == 49) and not term
    for key in ("roll_reduction", "roll_rms_rad", "passive_roll_rms_rad", "episode_length"):
        assert key in info
    assert info["episode_length"] == 50
    with pytest.raises(ValueError, match="ended"):
        env.step(np.zeros(2))
    env.reset()
    env.step(np.zeros(2))


def test_config_forms_and_overrides(tmp_path) -> None:
    assert FinStabEnv().config["preset"] == "realistic"
    assert FinStabEnv("paper").config["fins"]["max_rate_deg_s"] == "unlimited"
    assert FinStabEnv({"preset": "ss4"}).config["waves"]["sea_state"] == 4
    p = tmp_path / "c.toml"
    p.write_text('preset = "ss6"\n[ship]\nspeed_kn = [9, 18]\n')
    c = FinStabEnv(p).config
    assert c["waves"]["sea_state"] == 6 and c["ship"]["speed_kn"] == [9.0, 18.0]
    c = FinStabEnv("paper", speed_kn=15, constraint_mode="penalize", obstacles_enabled=False).config
    assert c["ship"]["speed_kn"] == 15.0 and c["constraint"]["mode"] == "penalize"
    assert not c["obstacles"]["enabled"] and c["sim"]["dt_s"] == 0.01
    c = FinStabEnv(speed_kn=np.float64(10.0), components=np.int64(80)).config
    assert c["waves"]["components"] == 80
    assert FinStabEnv(max_episode_steps=30).max_episode_steps == 30
    p2 = tmp_path / "c.json"
    p2.write_text(json.dumps({"sim": {"episode_s": 10.0}}))
    assert FinStabEnv(str(p2)).max_episode_steps == 100


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"config": {"waves": {"hs": 2.0}}}, ValueError, r"waves\.hs"),
        ({"config": {"bogus": {}}}, ValueError, "bogus"),
        ({"config": {"sim": {"dt_s": 0}}}, ValueError, r"sim\.dt_s"),
        ({"config": {"ship": {"speed_kn": "fast"}}}, ValueError, r"ship\.speed_kn"),
        ({"config": "stormy"}, ValueError, "neither a preset"),
        ({"config": 12}, TypeError, "config"),
        ({"speed_kn": 99}, ValueError, r"ship\.speed_kn"),
        ({"spead_kn": 12}, TypeError, "spead_kn"),
        ({"max_episode_steps": 0}, ValueError, "max_episode_steps"),
        ({"render_mode": "human"}, ValueError, "render_mode"),
        ({"warning_s": 0.5}, ValueError, r"obstacles\.warning_s"),
        ({"config": {"obstacles": {"radius_m": [0.4, 0.1]}}}, ValueError, r"obstacles\.radius_m"),
    ],
)
def test_bad_configuration_names_the_problem(kwargs, exc, match) -> None:
    with pytest.raises(exc, match=match):
        FinStabEnv(**kwargs)


def _twin_pair():
    a, b = FinStabEnv(), FinStabEnv()
    a.reset(seed=5)
    b.reset(seed=5)
    for _ in range(10):
        a.step(np.array([0.3, 0.1]))
        b.step(np.array([0.3, 0.1]))
    return a, b


@pytest.mark.parametrize(
    "action, exc, match",
    [
        (np.array([np.nan, 0.0]), ValueError, "not finite"),
        (np.array([0.0, np.inf]), ValueError, "not finite"),
        (np.array([0.0, 0.0, 0.0]), ValueError, "shape"),
        (np.zeros((1, 2)), ValueError, "shape"),
        (np.array(["a", "b"]), TypeError, "dtype"),
        (np.array([1 + 1j, 0]), TypeError, "dtype"),
        ([[0.0], [1.0, 2.0]], TypeError, "action"),
        ({"a": 1}, TypeError, "dtype"),
    ],
)
def test_bad_actions_raise_and_change_nothing(action, exc, match) -> None:
    a, b = _twin_pair()
    with pytest.raises(exc, match=match):
        a.step(action)
    ra = a.step(np.array([-0.4, 0.9]))
    rb = b.step(np.array([-0.4, 0.9]))
    assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4]


@pytest.mark.parametrize(
    "seed, exc",
    [(-1, ValueError), (2**64, ValueError), (1.5, TypeError), ("x", TypeError), (True, TypeError)],
)
def test_bad_seeds_raise(seed, exc) -> None:
    a, b = _twin_pair()
    with pytest.raises(exc, match="seed"):
        a.reset(seed=seed)
    assert np.array_equal(a.step(np.zeros(2))[0], b.step(np.zeros(2))[0])


def test_reset_options_are_checked() -> None:
    env = FinStabEnv()
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"initial_roll": 0.1})
    env.reset(options={})


def test_seeding_is_deterministic_and_continues() -> None:
    a, b = FinStabEnv("train"), FinStabEnv("train")
    a.reset(seed=42)
    b.reset(seed=42)
    for _ in range(20):
        ra, rb = a.step(np.array([0.2, -0.1])), b.step(np.array([0.2, -0.1]))
        assert np.array_equal(ra[0], rb[0]) and ra[1] == rb[1]
    p1 = a.episode_params()
    a.reset()  # no seed: the stream continues, a new episode
    p2 = a.episode_params()
    assert p1["speed_kn"] != p2["speed_kn"]
    a.reset(seed=42)  # reseeding reproduces the first episode
    assert a.episode_params()["speed_kn"] == p1["speed_kn"]
    c = FinStabEnv("train")
    c.reset(seed=43)
    assert c.episode_params()["speed_kn"] != p1["speed_kn"]


def test_panic_becomes_an_exception_and_poisons() -> None:
    core = finstab._core.CoreBatch([json.dumps({})], "next_step", 1)
    with pytest.raises(RuntimeError, match="deliberate test panic"):
        core._panic_for_tests()
    with pytest.raises(RuntimeError, match="unusable"):
        core.step(np.zeros((1, 2)))


def test_registration_and_make() -> None:
    env = gym.make("finstab/FinStab-v0")
    # Registered without max_episode_steps (no TimeLimit): the env truncates at its
    # configuration's length, which its spec reports.
    assert not isinstance(env, gym.wrappers.TimeLimit)
    assert env.spec.max_episode_steps == env.unwrapped.max_episode_steps == 2000
    env.reset(seed=0)
    paper = gym.make("finstab/FinStabPaper-v0")
    assert paper.spec.max_episode_steps == paper.unwrapped.max_episode_steps == 20000
    assert paper.unwrapped.config["preset"] == "paper"
    import subprocess
    import sys

    code = (
        "import gymnasium as gym; e = gym.make('finstab:finstab/FinStab-v0'); "
        "o, _ = e.reset(seed=0); print(type(e.unwrapped).__name__, o.shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "FinStabEnv (11,)"
