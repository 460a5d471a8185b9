"""The sensors: ``observation.history_steps`` equals Gymnasium's ``FrameStackObservation``
and SB3's ``VecFrameStack`` over the plain env (frames newest first, so reversed), the wave
preview is the coming wave (each sample reappears exactly as time passes), spaces follow the
config, the checkers pass, and the reference controllers read the plain part."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import FrameStackObservation

from conftest import action_sequence, assert_python_loop_is_the_rust_evaluation, busy_config
from finstab import FinStabEnv, FinStabVectorEnv
from finstab._core import OBS_DIM


def with_sensors(**keys: Any) -> dict[str, Any]:
    c = busy_config()
    c["observation"] = dict(keys)
    return c


def newest_first(stacked: np.ndarray, frames: int) -> np.ndarray:
    """A frame stack (oldest first, as Gymnasium and SB3 keep it) in finstab's order."""
    lead = stacked.shape[:-1]
    return stacked.reshape(*lead, frames, OBS_DIM)[..., ::-1, :].reshape(*lead, frames * OBS_DIM)


def test_history_equals_frame_stack_observation() -> None:
    k = 3
    ours = FinStabEnv(config=with_sensors(history_steps=k))
    theirs = FrameStackObservation(FinStabEnv(config=busy_config()), stack_size=k + 1)
    assert ours.observation_space.shape == ((k + 1) * OBS_DIM,)
    acts = action_sequence(1, 500, seed=3)[:, 0]
    o1, _ = ours.reset(seed=5)
    o2, _ = theirs.reset(seed=5)
    resets = 0
    for t, a in enumerate(acts):
        np.testing.assert_array_equal(o1, newest_first(np.asarray(o2).reshape(-1), k + 1), f"step {t}")
        assert o1 in ours.observation_space
        o1, r1, te1, tr1, _ = ours.step(a)
        o2, r2, te2, tr2, _ = theirs.step(a)
        assert (r1, te1, tr1) == (r2, te2, tr2)
        if te1 or tr1:
            np.testing.assert_array_equal(o1, newest_first(np.asarray(o2).reshape(-1), k + 1))
            o1, _ = ours.reset()
            o2, _ = theirs.reset()
            resets += 1
    assert resets >= 5


def test_history_equals_vec_frame_stack_with_zero_padding() -> None:
    from stable_baselines3.common.vec_env import VecFrameStack

    from finstab.sb3 import FinStabVecEnv

    n, k = 4, 2
    ours = FinStabVecEnv(n, with_sensors(history_steps=k, history_padding="zero"))
    theirs = VecFrameStack(FinStabVecEnv(n, busy_config()), n_stack=k + 1)
    assert ours.observation_space.shape == ((k + 1) * OBS_DIM,)
    ours.seed(9)
    theirs.seed(9)
    o1, o2 = ours.reset(), theirs.reset()
    np.testing.assert_array_equal(o1, newest_first(o2, k + 1))
    ends = 0
    for t, a in enumerate(action_sequence(n, 300, seed=4)):
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = theirs.step(a)
        np.testing.assert_array_equal(o1, newest_first(o2, k + 1), f"step {t}")
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for i in np.flatnonzero(d1):
            np.testing.assert_array_equal(
                i1[i]["terminal_observation"],
                newest_first(i2[i]["terminal_observation"], k + 1),
                f"terminal observation, step {t}, env {i}",
            )
            ends += 1
    assert ends >= 10


def test_vector_env_same_step_final_obs_carries_the_history() -> None:
    k = 2
    env = FinStabVectorEnv(
        3, with_sensors(history_steps=k), autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    plain = FinStabVectorEnv(
        3, busy_config(), autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    assert env.single_observation_space.shape == ((k + 1) * OBS_DIM,)
    o, _ = env.reset(seed=1)
    p, _ = plain.reset(seed=1)
    past = [p, p, p]
    finals = 0
    for a in action_sequence(3, 200, seed=5):
        o, *_, info = env.step(a)
        p, *_, pinfo = plain.step(a)
        np.testing.assert_array_equal(o[:, :OBS_DIM], p)
        for i in range(3):
            if pinfo.get("_final_obs", np.zeros(3, bool))[i]:
                want = np.concatenate([pinfo["final_obs"][i], past[0][i], past[1][i]])
                np.testing.assert_array_equal(info["final_obs"][i], want)
                np.testing.assert_array_equal(o[i], np.tile(p[i], k + 1))
                finals += 1
            else:
                want = np.concatenate([p[i], past[0][i], past[1][i]])
                np.testing.assert_array_equal(o[i], want)
        # The past of the next step: this step's observations (the new episode's first
        # for envs that were reset, which then fills their whole history).
        reset = pinfo.get("_final_obs", np.zeros(3, bool))
        past = [p.copy(), np.where(reset[:, None], p, past[0])]
    assert finals >= 3


def test_preview_samples_reappear_as_time_passes() -> None:
    h, spacing = 3.0, 0.5
    env = FinStabVectorEnv(2, with_sensors(wave_preview_s=h, wave_preview_spacing_s=spacing))
    p = int(h / spacing) + 1
    assert env.single_observation_space.shape == (OBS_DIM + p,)
    names = env._core.observation_names()
    assert names[OBS_DIM:] == [f"wave_slope_rad[t+{j * spacing:g}s]" for j in range(p)]
    obs, _ = env.reset(seed=2)
    history, ended = [obs], [np.zeros(2, bool)]
    for a in action_sequence(2, 150, seed=6):
        obs, _, term, trunc, _ = env.step(a)
        assert env.observation_space.contains(obs)
        history.append(obs)
        ended.append(term | trunc)
    lag = int(spacing / 0.1)  # control steps per spacing
    checked = 0
    for t in range(len(history) - lag):
        for i in range(2):
            # Within one episode, the sample j·Δ ahead at t is the sample (j − 1)·Δ ahead
            # at t + Δ, exactly (an episode that ends at u resets at u + 1).
            if any(ended[u][i] for u in range(t, t + lag)):
                continue
            np.testing.assert_array_equal(
                history[t][i, OBS_DIM + 1 :], history[t + lag][i, OBS_DIM : OBS_DIM + p - 1]
            )
            checked += 1
    assert checked > 150
    # A real sea, not zeros.
    assert np.abs(np.stack(history)[..., OBS_DIM:]).max() > 1e-3


def test_uncertainty_preview_is_f_at_the_previews_times() -> None:
    h, spacing = 2.0, 0.5
    cfg = with_sensors(wave_preview_s=h, uncertainty_preview=True)
    cfg["uncertainty"]["amplitude_rad_s2"] = [0.01, 0.05]
    env = FinStabVectorEnv(2, cfg)
    p = int(h / spacing) + 1
    assert env.single_observation_space.shape == (OBS_DIM + 2 * p,)
    names = env._core.observation_names()
    assert names[OBS_DIM + p :] == [f"uncertainty_rad_s2[t+{j * spacing:g}s]" for j in range(p)]
    assert env.single_observation_space.high[-1] == 1.0
    obs, _ = env.reset(seed=4)
    omega, dt = 1.0, 0.1  # uncertainty.frequency_rad_s, sim.dt_s
    steps, ended = np.zeros(2, int), np.zeros(2, bool)
    amps = set()
    for a in action_sequence(2, 200, seed=1):
        obs, _, term, trunc, _ = env.step(a)
        assert env.observation_space.contains(obs)
        steps = np.where(ended, 0, steps + 1)  # NextStep: an ended episode resets next step
        ended = term | trunc
        for i in range(2):
            amp = env._core.episode_params(i)["uncertainty_amplitude_rad_s2"]
            amps.add(amp)
            want = amp * np.sin(omega * (steps[i] * dt + spacing * np.arange(p)))
            np.testing.assert_allclose(obs[i, OBS_DIM + p :], want.astype(np.float32), atol=2e-8)
    assert len(amps) > 4  # every episode its own amplitude
    # The wave preview is unchanged by it.
    wave_only = FinStabVectorEnv(2, with_sensors(wave_preview_s=h))
    o2, _ = wave_only.reset(seed=4)
    o1, _ = env.reset(seed=4)
    np.testing.assert_array_equal(o1[:, : OBS_DIM + p], o2)


SEA_NAMES = ["sea_hs_m", "sea_t0_s", "sea_heading_rad", "sea_slope_factor", "sea_jonswap_gamma"]


def test_sea_statistics_are_the_episodes_drawn_sea() -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    from finstab._config import base_config
    from finstab.policies import policy_config

    cfg = with_sensors(wave_preview_s=1.0, sea_statistics=True)
    env = FinStabVectorEnv(3, cfg)
    plain = FinStabVectorEnv(3, with_sensors(wave_preview_s=1.0))
    d0 = plain.single_observation_space.shape[0]
    assert env.single_observation_space.shape == (d0 + 5,)
    assert env._core.observation_names()[d0:] == SEA_NAMES
    space = env.single_observation_space
    assert (space.low[d0:].tolist(), space.high[d0:2 + d0].tolist()) == (
        [0.0, 2.0, np.float32(-2 * np.pi), 0.0, 1.0], [20.0, 30.0])
    obs, _ = env.reset(seed=2)
    o0, _ = plain.reset(seed=2)
    seas = set()
    for a in action_sequence(3, 150, seed=3):
        obs, *_ = env.step(a)
        o0, *_ = plain.step(a)
        assert env.observation_space.contains(obs)
        np.testing.assert_array_equal(obs[:, :d0], o0)  # the rest is unchanged
        for i in range(3):
            p = env._core.episode_params(i)
            want = [p["hs_m"], p["t0_s"], np.radians(p["heading_deg"]), p["slope_factor"], p["jonswap_gamma"]]
            np.testing.assert_array_equal(obs[i, d0:], np.float32(want))
            seas.add(tuple(want))
    assert len(seas) > 3  # each episode its own sea
    check_env(FinStabEnv(config=cfg), skip_render_check=True)
    sb3_check_env(FinStabEnv(config=cfg), warn=True)
    with pytest.raises(ValueError, match=r"observation\.sea_statistics"):
        FinStabEnv(config={"observation": {"sea_statistics": 1.5}})
    # A policy trained with them is evaluated with them.
    trained = base_config("train")
    trained["observation"]["sea_statistics"] = True
    assert policy_config_from(trained, policy_config)["observation"]["sea_statistics"] is True


def policy_config_from(trained: dict[str, Any], policy_config: Any) -> Any:
    import json
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "run.json").write_text(json.dumps({"algo": "ppo", "config": trained}))
        return policy_config(str(Path(tmp) / "model.zip"), "realistic")


def test_checkers_pass_with_sensors() -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    cfg = with_sensors(history_steps=2, wave_preview_s=2.0, uncertainty_preview=True)
    check_env(FinStabEnv(config=cfg), skip_render_check=True)
    sb3_check_env(FinStabEnv(config=cfg), warn=True)


def test_reference_controllers_read_the_plain_part() -> None:
    from finstab.baselines import make_policy

    cfg = with_sensors(history_steps=3, wave_preview_s=2.0)
    env = FinStabVectorEnv(2, cfg)
    plain = FinStabVectorEnv(2, busy_config())
    pol = make_policy("rbf-coop", config=cfg, num_envs=2)
    ref = make_policy("rbf-coop", config=busy_config(), num_envs=2)
    o, _ = env.reset(seed=3)
    p, _ = plain.reset(seed=3)
    for _ in range(100):
        a, _ = pol.predict(o)
        b, _ = ref.predict(p)
        np.testing.assert_array_equal(a, b)
        o, *_ = env.step(a)
        p, *_ = plain.step(b)
        np.testing.assert_array_equal(o[:, :OBS_DIM], p)
    with pytest.raises(ValueError, match="expected shape"):
        pol.predict(p)


@pytest.mark.parametrize(
    ("keys", "field"),
    [
        ({"history_steps": 65}, "observation.history_steps"),
        ({"history_padding": "edge"}, "observation.history_padding"),
        ({"wave_preview_s": 5.0, "wave_preview_spacing_s": 0.25}, "observation.wave_preview_spacing_s"),
        ({"wave_preview_s": 1.2}, "observation.wave_preview_s"),
        ({"wave_preview_s": -1.0}, "observation.wave_preview_s"),
        ({"uncertainty_preview": True}, "observation.uncertainty_preview"),
    ],
)
def test_bad_sensor_keys_name_the_key(keys: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        FinStabEnv(config={"observation": keys})


def test_sensors_are_off_by_default() -> None:
    env = FinStabEnv()
    assert env.observation_space.shape == (OBS_DIM,)
    assert len(env._core.observation_names()) == OBS_DIM


# --- residual control -----------------------------------------------------------------------


def residual_config(scale: float = 0.5) -> dict[str, Any]:
    c = busy_config()
    c["residual"] = {"policy": "rbf-coop", "action_scale": scale}
    return c


@pytest.mark.parametrize("measured", [False, True])
def test_residual_command_is_rbf_coop_plus_the_scaled_action(measured: bool) -> None:
    """With measurement noise and latency the reference reads the measured observation,
    as a policy does."""
    from finstab.baselines import make_policy

    n, scale = 3, 0.4
    sensors = {"roll_noise_std_deg": 0.5, "roll_rate_noise_std_deg_s": 0.5, "latency_steps": 1} if measured else {}
    base = busy_config() | {"observation": sensors}
    env = FinStabVectorEnv(n, residual_config(scale) | {"observation": sensors})
    plain = FinStabVectorEnv(n, base)
    ref = make_policy("rbf-coop", config=base, num_envs=n)
    o, _ = env.reset(seed=8)
    p, _ = plain.reset(seed=8)
    starts = np.ones(n, bool)
    resetting = np.zeros(n, bool)
    ends = 0
    for a in action_sequence(n, 300, seed=9).clip(-1, 1):
        u, _ = ref.predict(p, episode_start=starts)
        command = np.clip(u.astype(np.float64) + scale * a.astype(np.float64), -1.0, 1.0)
        o, r, te, tr, info = env.step(a)
        p, r2, te2, tr2, info2 = plain.step(command)
        np.testing.assert_array_equal(o, p)
        np.testing.assert_array_equal(r, r2)
        np.testing.assert_array_equal(info["fin_command_rad"], info2["fin_command_rad"])
        np.testing.assert_array_equal(info["clipped"], info2["clipped"])
        # NextStep: an env that ended resets on the next step (its command ignored, the
        # reference acting on the final observation as on any other), and its reference
        # restarts on the reset observation that step returns.
        starts = resetting
        resetting = te | tr
        ends += int(resetting.sum())
    assert ends >= 5


def test_residual_zero_action_scores_like_rbf_coop() -> None:
    from finstab.baselines import make_policy
    from finstab.sb3 import FinStabVecEnv

    cfg = residual_config()
    cfg["sim"] = {"episode_s": 30.0}
    env = FinStabVecEnv(2, cfg)
    env.seed(4)
    env.reset()
    rr: dict[int, float] = {}
    while len(rr) < 2:
        _, _, done, infos = env.step(np.zeros((2, 2), np.float32))
        for i in np.flatnonzero(done):
            rr.setdefault(int(i), infos[i]["roll_reduction"])
    base = busy_config()
    base["sim"] = {"episode_s": 30.0}
    want = make_policy("rbf-coop", config=base, num_envs=2).evaluate(episodes=1, seed=4)
    for e, x in zip(want["env"], want["roll_reduction"]):
        assert rr[int(e)] == x


def test_residual_keys_are_validated_and_read_from_kwargs() -> None:
    with pytest.raises(ValueError, match=r"residual\.action_scale"):
        FinStabEnv(config={"residual": {"policy": "rbf-coop", "action_scale": 0.0}})
    with pytest.raises(ValueError, match=r"residual\.policy"):
        FinStabEnv(config={"residual": {"policy": "pid"}})
    env = FinStabEnv(config=residual_config(), residual_action_scale=1.0)
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    assert env.unwrapped.config["residual"] == {"policy": "rbf-coop", "action_scale": 1.0}


def test_trained_policies_run_on_their_runs_sensors_and_residual(tmp_path: Any) -> None:
    import json

    from finstab._config import base_config
    from finstab.policies import policy_config

    run = tmp_path / "run"
    run.mkdir()
    trained = base_config("train")
    trained["observation"]["history_steps"] = 4
    trained["residual"]["policy"] = "rbf-coop"
    (run / "run.json").write_text(json.dumps({"algo": "ppo", "config": trained}))
    cfg = policy_config(str(run / "model.zip"), "realistic")
    assert cfg["observation"]["history_steps"] == 4
    assert cfg["residual"]["policy"] == "rbf-coop"
    assert cfg["ship"] == base_config("realistic")["ship"]  # the rest is the evaluation's
    # The reference policies and runs without sensors keep the configuration as given.
    assert policy_config("rbf-coop", "realistic") == "realistic"
    (run / "run.json").write_text(json.dumps({"algo": "ppo", "config": base_config("train")}))
    assert policy_config(str(run / "model.zip"), "realistic") == "realistic"


def test_evaluate_on_the_default_sea_only() -> None:
    from finstab.rl import evaluate

    res = evaluate(["pid"], "realistic", episodes=2, grid="default", bound=False)
    assert [(r["policy"], r["sea_state"], r["speed_kn"], r["obstacles"]) for r in res["rows"]] == [
        ("pid", 5, 12.0, False)
    ]
    assert len(res["rows"][0]["rr"]) == 2
    with pytest.raises(ValueError, match="grid"):
        evaluate(["pid"], "realistic", grid="coarse", bound=False)


def test_the_shipped_experiment_configs_are_valid() -> None:
    """Every config of finstab.experiments.CONFIGS (scripts/learn_vs_reference.sh's runs, installed
    with the package) builds an env."""
    from finstab.experiments import CONFIGS

    configs = sorted(CONFIGS.glob("*.toml"))
    assert len(configs) >= 10
    for path in configs:
        env = FinStabVectorEnv(1, str(path))
        obs, _ = env.reset(seed=0)
        assert obs.shape == (1, len(env._core.observation_names())), path.name
        env.close()


# --- sensors as a ship has them: noise, latency, the radar's error --------------------------


def measured_config(**extra: Any) -> dict[str, Any]:
    c = busy_config()
    c["observation"] = {
        "roll_noise_std_deg": 0.5,
        "roll_rate_noise_std_deg_s": 0.5,
        "fin_angle_noise_std_deg": 0.3,
        "latency_steps": 2,
        **extra,
    }
    return c


def test_noise_and_latency_change_the_observation_only() -> None:
    n = 3
    env = FinStabVectorEnv(n, measured_config(wave_preview_s=2.0, wave_preview_error=True))
    exact = FinStabVectorEnv(n, with_sensors(wave_preview_s=2.0))
    o, _ = env.reset(seed=12)
    p, _ = exact.reset(seed=12)
    ends = 0
    for t, a in enumerate(action_sequence(n, 300, seed=1)):
        # The shield's intervals, the encounter warning and the speed are exact and current.
        np.testing.assert_array_equal(o[:, 4:OBS_DIM], p[:, 4:OBS_DIM])
        assert (o[:, :4] != p[:, :4]).all(axis=1).all(), f"step {t}"
        assert (o[:, OBS_DIM:] != p[:, OBS_DIM:]).any(), f"step {t}: the radar's error"
        assert o in env.observation_space
        o, r, te, tr, info = env.step(a)
        p, r2, te2, tr2, info2 = exact.step(a)
        # The physics: the true roll, the passive twin, rewards, ends.
        np.testing.assert_array_equal(r, r2)
        np.testing.assert_array_equal(te, te2)
        np.testing.assert_array_equal(tr, tr2)
        for k in ("roll_rad", "passive_roll_rad", "wave_moment_nm", "fin_angle_rad"):
            np.testing.assert_array_equal(info[k], info2[k], k)
        ends += int((te | tr).sum())
    assert ends >= 5


def test_the_rust_loop_and_a_python_loop_see_the_same_measured_ship() -> None:
    """The reference controllers in Rust (``evaluate``) read the observation as measured,
    exactly what ``predict`` gets through the Python env."""
    from finstab.baselines import make_policy

    cfg = measured_config()
    cfg["sim"]["episode_s"] = 20.0
    cfg["sim"]["capsize_deg"] = 45.0
    n = 2
    want = assert_python_loop_is_the_rust_evaluation("rbf-coop", cfg, n, seed=30)
    # And the noise matters to it: exact sensors give other episodes.
    exact = make_policy("rbf-coop", config=busy_config() | {"sim": cfg["sim"]}, num_envs=n)
    assert list(exact.evaluate(episodes=1, seed=30)["roll_reduction"]) != list(want["roll_reduction"])


@pytest.mark.parametrize("cls", ["rbf", "pid"])
def test_the_feedback_controllers_carry_late_measurements_to_the_present(cls: str) -> None:
    """With latency rbf-coop and PID carry the measurement to the present by default
    (``latency_compensation`` 1); 0 reads it as it is. Without latency the flag changes
    nothing, bit for bit."""
    from finstab.baselines import PidPolicy, RbfSmcPolicy

    make = RbfSmcPolicy if cls == "rbf" else PidPolicy
    exact = {"preset": "realistic", "sim": {"episode_s": 60.0}, "obstacles": {"enabled": False}}
    late = exact | {"observation": {"latency_steps": 1}}
    n = 4

    def rr(cfg: dict[str, Any], on: int | None) -> np.ndarray:
        gains = None if on is None else {"latency_compensation": on}
        return make(n, cfg, gains=gains).evaluate(episodes=1, seed=5)["roll_reduction"]

    np.testing.assert_array_equal(rr(exact, 0), rr(exact, 1))
    np.testing.assert_array_equal(rr(late, None), rr(late, 1))
    assert make(1, late).gains["latency_compensation"] == 1.0
    assert make(1, late, gains={"latency_compensation": 0}).gains["latency_compensation"] == 0.0
    base, on, off = rr(exact, 1).mean(), rr(late, 1).mean(), rr(late, 0).mean()
    assert off < base - 0.02 and base - on < 0.5 * (base - off), (base, on, off)


def test_checkers_pass_with_realistic_sensors_and_a_radar() -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    cfg = {"preset": "sensors-realistic", "observation": {"wave_preview_s": 5.0, "history_steps": 1}}
    check_env(FinStabEnv(config=cfg), skip_render_check=True)
    sb3_check_env(FinStabEnv(config=cfg), warn=True)
    env = FinStabEnv(config="sensors-realistic")
    assert env.observation_space.shape == (OBS_DIM,)
    ob = env.unwrapped.config["observation"]
    assert (ob["latency_steps"], ob["roll_noise_std_deg"], ob["wave_preview_error"]) == (1, 0.05, True)


def test_measurement_keys_are_read_from_kwargs() -> None:
    env = FinStabEnv(observation_latency_steps=3, observation_roll_noise_std_deg=0.1)
    ob = env.unwrapped.config["observation"]
    assert (ob["latency_steps"], ob["roll_noise_std_deg"]) == (3, 0.1)
    # A seeded reset replays the noise (Gymnasium's determinism).
    a, _ = env.reset(seed=4)
    b, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("keys", "field"),
    [
        ({"roll_noise_std_deg": -0.1}, "observation.roll_noise_std_deg"),
        ({"roll_rate_noise_std_deg_s": 60.0}, "observation.roll_rate_noise_std_deg_s"),
        ({"fin_angle_noise_std_deg": 11.0}, "observation.fin_angle_noise_std_deg"),
        ({"latency_steps": 51}, "observation.latency_steps"),
        ({"latency_steps": -1}, "observation.latency_steps"),
        ({"wave_preview_error_rms": 1.1}, "observation.wave_preview_error_rms"),
        ({"wave_preview_error_horizon_s": 0.0}, "observation.wave_preview_error_horizon_s"),
        ({"wave_preview_error_exponent": 20.0}, "observation.wave_preview_error_exponent"),
        ({"wave_preview_error": "yes"}, "observation.wave_preview_error"),
    ],
)
def test_bad_measurement_keys_name_the_key(keys: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        FinStabEnv(config={"observation": keys})
