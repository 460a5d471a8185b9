"""The edges, as an adversarial user finds them: sizes beyond the documented limits, files
that are not files, configurations that would be read wrongly, values that do not name
their key, lifecycle (close, copies, snapshots), blown-up envs, and clients used the way their
own documentation says (TorchRL, SB3's logging). Each test is a class of problem, with the
examples the issue found."""

from __future__ import annotations

import copy
import json
import os
import pickle
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import finstab
from finstab import FinStabEnv, FinStabVectorEnv, _core
from finstab.baselines import PidPolicy, RbfSmcPolicy, make_policy

# --- sizes -----------------------------------------------------------------------------


def test_sizes_beyond_the_limits_are_refused_before_anything_is_built() -> None:
    with pytest.raises(ValueError, match=r"num_envs: .* \[1, 1048576\]"):
        FinStabVectorEnv(2**31)  # no 16 GB list of configurations first
    with pytest.raises(ValueError, match="num_envs"):
        FinStabVectorEnv(10**7)
    env = FinStabVectorEnv(2, render_mode="rgb_array")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="indices"):
        env.render_frames([0] * 10**6)
    big = FinStabVectorEnv(1000, render_mode="rgb_array", render_width_px=4096, render_height_px=4096)
    big.reset(seed=0)
    with pytest.raises(ValueError, match=r"indices: 1000 frames of 4096 × 4096 px"):
        big.render()
    p = PidPolicy(2)
    with pytest.raises(ValueError, match="episodes"):
        p.evaluate(episodes=10**15)
    for steps in (10**12, 2**62, 10**40):
        with pytest.raises(ValueError, match="steps"):
            p.rollout(steps=steps)
    with pytest.raises(ValueError, match="num_threads"):
        FinStabVectorEnv(2, num_threads=10**6)
    with pytest.raises(ValueError, match="num_threads"):
        FinStabVectorEnv(2, num_threads=-1)
    with pytest.raises(ValueError, match="num_threads"):
        env.num_threads = 5000
    with pytest.raises(ValueError, match="num_threads"):
        p.evaluate(num_threads=-1)


def test_memory_that_cannot_be_allocated_is_a_memory_error_not_an_abort() -> None:
    code = textwrap.dedent(
        """
        import resource
        import finstab
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
        try:
            finstab.FinStabVectorEnv(finstab._core.MAX_ENVS, num_threads=1)
        except MemoryError as e:
            print("MemoryError", e)
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("MemoryError num_envs"), r.stdout + r.stderr[-2000:]


# --- files -----------------------------------------------------------------------------


def test_special_and_large_files_are_refused_without_reading(tmp_path) -> None:
    fifo = tmp_path / "cfg.toml"
    os.mkfifo(fifo)
    code = f"import finstab\ntry:\n    finstab.FinStabEnv({str(fifo)!r})\nexcept ValueError as e:\n    print(e)\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "not a regular file" in r.stdout, r.stdout + r.stderr
    with pytest.raises(ValueError, match="not a regular file"):
        FinStabEnv("/dev/zero")
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (_core.MAX_CONFIG_BYTES + 1))
    with pytest.raises(ValueError, match="limit"):
        finstab.load_config(big)


# --- configurations read as meant ------------------------------------------------------


@pytest.mark.parametrize(
    "config, field",
    [
        ({"constraint": ["penalize"]}, "constraint"),
        ({"sim": [1, 2]}, "sim"),
        ({"sim": (1, 2)}, "sim"),
        ({"obstacles": {"arrivals": "schedule", "schedule": [[30, 5]]}}, r"obstacles\.schedule\[0\]"),
    ],
)
def test_sections_given_as_lists_are_refused(config, field) -> None:
    with pytest.raises(ValueError, match=rf"{field}: expected a table"):
        FinStabEnv(config)


def test_toml_and_json_files_are_read_strictly(tmp_path) -> None:
    t = tmp_path / "c.toml"
    t.write_text("obstacles = [false]\n")
    with pytest.raises(ValueError, match="obstacles: expected a table"):
        FinStabEnv(t)
    j = tmp_path / "c.json"
    j.write_text('{"sim": {"dt_s": 0.1, "dt_s": 0.05}}')
    with pytest.raises(ValueError, match=r"duplicate key `sim\.dt_s`"):
        FinStabEnv(j)


def test_a_preset_in_env_configs_is_applied() -> None:
    env = FinStabVectorEnv(2, "realistic", env_configs=[None, {"preset": "ss6"}])
    assert env.config(0)["waves"]["sea_state"] is None
    assert env.config(1)["preset"] == "ss6" and env.config(1)["waves"]["sea_state"] == 6
    # Keys of `config` and the keyword overrides still apply over the env's preset.
    env = FinStabVectorEnv(2, {"ship": {"speed_kn": 9.0}}, env_configs=[None, {"preset": "ss3"}], heading_deg=60.0)
    c = env.config(1)
    assert (c["preset"], c["waves"]["sea_state"], c["ship"]["speed_kn"], c["waves"]["heading_deg"]) == ("ss3", 3, 9.0, 60.0)
    # A preset that changes a shared field is refused, by name.
    with pytest.raises(ValueError, match=r"sim\.dt_s"):
        FinStabVectorEnv(2, env_configs=[None, {"preset": "paper"}])


def test_registered_ids_follow_the_configurations_episode_length() -> None:
    for mode in ("vector_entry_point", "sync"):
        env = gym.make_vec("finstab/FinStab-v0", num_envs=2, vectorization_mode=mode, episode_s=12.0)
        env.reset(seed=0)
        for k in range(120):
            _, _, term, trunc, _ = env.step(np.zeros((2, 2), np.float32))
            assert bool(trunc.any()) == (k == 119) and not term.any(), (mode, k)
        env.close()
    env = gym.make("finstab/FinStab-v0", episode_s=300.0)
    env.reset(seed=0)
    for k in range(3000):
        _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
        if trunc or term:
            break
    assert k == 2999 and trunc
    assert gym.make_vec("finstab/FinStab-v0", num_envs=1, max_episode_steps=50).unwrapped.max_episode_steps == 50


def test_two_keyword_names_for_one_key_are_refused() -> None:
    with pytest.raises(TypeError, match=r"'speed_kn' and 'ship_speed_kn' both set ship\.speed_kn"):
        FinStabEnv(speed_kn=10.0, ship_speed_kn=12.0)


# --- errors that name the key and its range ---------------------------------------------


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), 10**400, 1e308 * 10])
@pytest.mark.parametrize("key, field", [("dt_s", "sim.dt_s"), ("speed_kn", "ship.speed_kn"), ("hs_m", "waves.hs_m"),
                                        ("penalty", "constraint.penalty"), ("c3", "ship.c3")])
def test_non_finite_and_huge_numbers_name_the_key_and_range(key, field, value) -> None:
    with pytest.raises(ValueError, match=rf"{field}: .*(valid: .*)") as e:
        FinStabEnv(**{key: value})
    assert "JSON" not in str(e.value)


@pytest.mark.parametrize("value", [1j, object(), {1, 2j}, b"x"])
def test_values_of_other_types_name_the_key(value) -> None:
    with pytest.raises(TypeError, match=r"sim\.dt_s"):
        FinStabEnv(dt_s=value)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"dt_s": 5e-324}, ValueError, r"sim\.dt_s: .*valid range \[0\.0001, 1\]"),
        ({"max_episode_steps": 10**400}, ValueError, r"max_episode_steps: .*\[1, 2\*\*63 - 1\]"),
        ({"max_episode_steps": 10**9}, ValueError, r"max_episode_steps: .*sim\.episode_s"),
        ({"num_threads": -1}, ValueError, r"num_threads: -1 is outside the valid range \[0, 1024\]"),
        ({"num_threads": 2.0}, TypeError, "num_threads"),
        ({"c3": -1e15}, ValueError, r"ship\.c3: .*restoring"),
        ({"inertia_kg_m2": 1e-300}, ValueError, r"ship\.inertia_kg_m2: .*natural roll period"),
        ({"b1": 1e14}, ValueError, r"ship\.b1: .*damping ratio"),
    ],
)
def test_bad_arguments_name_themselves(kwargs, exc, match) -> None:
    with pytest.raises(exc, match=match):
        FinStabEnv(**kwargs)


@pytest.mark.parametrize("seed", [2**64, 2**127, 2**200, -1])
def test_seeds_out_of_range_are_value_errors(seed) -> None:
    env = FinStabVectorEnv(2)
    with pytest.raises(ValueError, match=r"seed.*\[0, 2\*\*64\)"):
        env.reset(seed=seed)
    with pytest.raises(ValueError, match=r"seed\[1\]"):
        env.reset(seed=[0, seed])
    with pytest.raises((ValueError, TypeError), match="seed"):
        FinStabEnv().reset(seed=seed)


def test_unknown_keywords_read_like_pythons_own() -> None:
    with pytest.raises(TypeError, match=r"FinStabEnv\.__init__\(\) got an unexpected keyword argument 'frameskip'"):
        FinStabEnv(frameskip=1)
    with pytest.raises(TypeError, match=r"FinStabVectorEnv\.__init__\(\) got an unexpected keyword argument"):
        FinStabVectorEnv(2, frameskip=1)


# --- policies ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", finstab.baselines.POLICIES)
@pytest.mark.parametrize("preset", ["realistic", "paper"])
def test_policies_give_finite_actions_for_the_whole_observation_space(name, preset) -> None:
    env = FinStabEnv(preset)
    p = make_policy(name, 1, preset)
    space = env.observation_space
    space.seed(3)
    samples = [space.sample() for _ in range(300)] + [np.zeros(11, np.float32), space.low, space.high]
    for o in samples:
        a, _ = p.predict(o)
        assert a.dtype == np.float32 and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0), (name, o, a)


def test_rbf_at_zero_speed_is_finite() -> None:
    a, _ = RbfSmcPolicy(1).predict(np.zeros(11, np.float32))
    assert np.all(np.isfinite(a))


# --- lifecycle ---------------------------------------------------------------------------


def _front_ends():
    from finstab.sb3 import FinStabVecEnv

    return [FinStabEnv(), FinStabVectorEnv(3), FinStabVecEnv(3)]


def _step(env, a=0.3):
    if isinstance(env, FinStabEnv):
        return env.step(np.array([a, -a]))
    n = env.num_envs
    return env.step(np.full((n, 2), a))


def _reset(env, seed):
    from finstab.sb3 import FinStabVecEnv

    if isinstance(env, FinStabVecEnv):
        env.seed(seed)
        return env.reset()
    return env.reset(seed=seed)


def test_step_after_close_raises_and_double_close_is_fine() -> None:
    """The vector front ends raise Gymnasium's ClosedEnvironmentError after close(); the
    single env follows Gymnasium's convention for single envs (close() releases rendering
    resources and the env stays usable: SB3's check_env renders, closes and steps on)."""
    from gymnasium.error import ClosedEnvironmentError

    for env in _front_ends():
        _reset(env, 0)
        env.close()
        env.close()
        if isinstance(env, FinStabEnv):
            assert not env._core.closed
            continue
        with pytest.raises(ClosedEnvironmentError, match="closed"):
            _step(env)
        with pytest.raises(ClosedEnvironmentError):
            _reset(env, 0)
        assert env._core.closed


def test_single_env_after_close_continues_bit_for_bit() -> None:
    from stable_baselines3.common.env_checker import check_env

    a, b = FinStabEnv(render_mode="rgb_array"), FinStabEnv(render_mode="rgb_array")
    for env in (a, b):
        env.reset(seed=4)
        _step(env)
    first = a.render()
    a.close()  # frees the renderer, keeps the simulation
    a.close()
    for k in range(30):
        assert _same(_step(a, 0.01 * k), _step(b, 0.01 * k)), k
    assert np.array_equal(a.render(), b.render())
    assert first.shape == a.render().shape
    a.close()
    assert a.reset(seed=7)[0].tolist() == b.reset(seed=7)[0].tolist()
    # SB3's checker closes the env after its render check and steps on.
    check_env(FinStabEnv(render_mode="rgb_array"), skip_render_check=False)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return bool(np.array_equal(a, b, equal_nan=True))
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a if k != "episode")
    return a == b or (a != a and b != b)


def test_copies_and_snapshots_continue_bit_for_bit() -> None:
    for env in _front_ends():
        name = type(env).__name__
        _reset(env, 11)
        for _ in range(7):
            _step(env, 0.7)
        deep, shallow = copy.deepcopy(env), copy.copy(env)
        snap = env.get_state()
        want = [_step(env, 0.1 * k) for k in range(30)]
        for twin in (deep, shallow):
            got = [_step(twin, 0.1 * k) for k in range(30)]
            assert all(_same(x, y) for x, y in zip(got, want)), name
        env.set_state(snap)
        again = [_step(env, 0.1 * k) for k in range(30)]
        assert all(_same(x, y) for x, y in zip(again, want)), name
        assert shallow._core is not env._core and deep._core is not env._core
        with pytest.raises(TypeError, match="cannot be pickled"):
            pickle.dumps(env)
        other = FinStabEnv("paper") if isinstance(env, FinStabEnv) else type(env)(5)
        with pytest.raises(ValueError, match="state"):
            other.set_state(snap)


def test_a_blown_up_env_recovers_in_both_autoreset_modes() -> None:
    for mode in ("next_step", "same_step"):
        env = FinStabVectorEnv(3, autoreset_mode=mode)
        env.reset(seed=2)
        env.step(np.zeros((3, 2)))
        env._core._corrupt_for_tests(1)
        with pytest.raises(RuntimeError, match="env 1: the state became non-finite"):
            env.step(np.zeros((3, 2)))
        obs, _, _, _, _ = env.step(np.zeros((3, 2)))
        assert np.all(np.isfinite(obs))
        for _ in range(5):
            obs, *_ = env.step(np.zeros((3, 2)))
        assert np.all(np.isfinite(obs)), mode


# --- clients out of the box --------------------------------------------------------------


def test_torchrl_gym_env() -> None:
    torchrl = pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv

    env = GymEnv("finstab/FinStab-v0")
    td = env.reset()
    assert tuple(td["observation"].shape) == (11,)
    td = env.rand_step(td)
    assert tuple(td["next", "observation"].shape) == (11,)
    del torchrl


def test_the_module_qualified_id_works_in_a_fresh_interpreter() -> None:
    # What RLlib's remote EnvRunners do with a string id: gymnasium.make in a process that
    # never imported finstab. Gymnasium >= 1.0 has no plugin mechanism, so the plain id needs
    # the "module:" prefix there (README, "Gymnasium").
    code = "import gymnasium as gym; e = gym.make('finstab:finstab/FinStab-v0'); print(e.reset(seed=0)[0].shape)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "(11,)", r.stderr[-1000:]


def test_sb3_logs_episode_statistics_without_vecmonitor() -> None:
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    from finstab.sb3 import FinStabVecEnv

    torch.set_num_threads(1)
    model = PPO("MlpPolicy", FinStabVecEnv(4, episode_s=5.0), n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert len(model.ep_info_buffer) >= 4
    assert all(set(e) == {"r", "l", "t"} and e["l"] == 50 for e in model.ep_info_buffer)


@pytest.mark.slow
def test_rl_zoo_trains_with_the_shipped_hyperparameter_file(tmp_path) -> None:
    """RL Baselines3 Zoo's documented usage with the file finstab ships, shortened."""
    pytest.importorskip("rl_zoo3")
    from finstab.rl import hyperparams_file

    # The smoke preset's 200-step episodes (README): a short run logs ep_rew_mean.
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "finstab/FinStab-v0",
           "--gym-packages", "finstab", "-conf", str(hyperparams_file("ppo")), "-n", "512",
           "--env-kwargs", "config:'smoke'",
           "--hyperparams", "n_envs:2", "n_steps:128", "batch_size:128", "n_epochs:1",
           "--eval-freq", "-1", "-f", str(tmp_path), "--seed", "0", "--device", "cpu"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert list(tmp_path.glob("ppo/finstab-FinStab-v0_1/finstab-FinStab-v0.zip")), r.stdout[-2000:]
    assert "ep_rew_mean" in r.stdout, r.stdout[-2000:]


def test_json_written_configs_round_trip(tmp_path) -> None:
    # What the Python side sends to Rust is plain JSON (numpy values included).
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"ship": {"speed_kn": 10}}))
    env = FinStabEnv(p, hs_m=np.float32(2.5), initial_roll_rad=np.array([0.1, 0.2]))
    assert env.config["ship"]["speed_kn"] == 10.0 and env.config["initial"]["roll_rad"] == [0.1, 0.2]


def test_a_constructor_that_raises_leaves_nothing_broken_behind(monkeypatch) -> None:
    """A front end whose constructor refuses its arguments is collected quietly: its
    finaliser (Gymnasium's close on deletion) does not raise on the half-built object."""
    import gc

    from finstab.sb3 import FinStabVecEnv

    seen: list[object] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u))
    for make in (lambda: FinStabVectorEnv(0), lambda: FinStabEnv(config="no-such-preset"),
                 lambda: FinStabVecEnv(0)):
        with pytest.raises(ValueError):
            make()
        gc.collect()
    assert not seen, [getattr(u, "exc_value", u) for u in seen]
