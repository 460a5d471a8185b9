"""Each client library used as its own documentation uses it (issue 27): Gymnasium's
``max_episode_steps`` through every path that passes it on, info values that TorchRL's,
SB3's and Gymnasium's own readers take, SB3's checker with its render check, configuration
mappings with flat keys (RLlib's ``env_config``), and the short-episode preset that makes a
quick run log episodes. RLlib itself: ``tests/test_rllib.py``; the manual's client matrix
(``docs/clients.md``) names the tests of every client, checked by ``tests/test_docs.py``."""

from __future__ import annotations

import numpy as np
import pytest

import gymnasium as gym
from finstab import FinStabEnv, FinStabVectorEnv

ID = "finstab/FinStab-v0"


def _episode_length(env) -> tuple[int, dict]:
    """Steps until the first episode ends, and that step's info."""
    env.reset(seed=0)
    n = 0
    while True:
        n += 1
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        if terminated or truncated:
            return n, info


def _vector_episode_length(env) -> tuple[int, dict]:
    env.reset(seed=0)
    a = np.zeros((env.num_envs, 2), np.float32)
    n = 0
    while True:
        n += 1
        _, _, terminated, truncated, info = env.step(a)
        if np.any(terminated | truncated):
            env.close()
            return n, info


@pytest.mark.parametrize("steps", [30, 2500])
def test_gymnasium_make_sets_the_episode_length(steps) -> None:
    """gym.make(..., max_episode_steps=N): the env's own episode is N steps (shorter or
    longer than the configuration's 2000), its statistics come at step N, and the spec, the
    TimeLimit and the env agree."""
    env = gym.make(ID, max_episode_steps=steps)
    assert env.spec.max_episode_steps == env.unwrapped.max_episode_steps == steps
    n, info = _episode_length(env)
    assert n == steps and info["episode_length"] == steps and "roll_reduction" in info
    # The spec recreates the same env (gym.make(env.spec)).
    again = gym.make(env.spec)
    assert again.unwrapped.max_episode_steps == steps
    # Gymnasium's -1 (no TimeLimit) keeps the configuration's length, and says so.
    plain = gym.make(ID, max_episode_steps=-1, episode_s=3.0)
    assert not isinstance(plain, gym.wrappers.TimeLimit)
    assert plain.spec.max_episode_steps == plain.unwrapped.max_episode_steps == 30


@pytest.mark.parametrize("mode", ["sync", "async", "vector_entry_point"])
def test_make_vec_sets_the_episode_length_in_every_mode(mode) -> None:
    env = gym.make_vec(ID, num_envs=2, vectorization_mode=mode, max_episode_steps=40)
    n, info = _vector_episode_length(env)
    assert n == 40 and info["_roll_reduction"].all()


def test_a_length_the_configuration_cannot_take_is_refused_by_make() -> None:
    with pytest.raises(ValueError, match="max_episode_steps: 100000000 steps"):
        gym.make(ID, max_episode_steps=100_000_000)


def test_sb3_make_vec_env_passes_the_episode_length_on() -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(ID, n_envs=2, env_kwargs={"max_episode_steps": 25})
    venv.reset()
    for k in range(25):
        _, _, dones, infos = venv.step(np.zeros((2, 2), np.float32))
        assert dones.all() == (k == 24), k
    assert infos[0]["TimeLimit.truncated"] and infos[0]["episode"]["l"] == 25
    assert infos[0]["episode_length"] == 25


def test_torchrl_gym_env_with_max_episode_steps_and_an_info_reader() -> None:
    """TorchRL's documented pattern: GymEnv(id, max_episode_steps=N) and
    set_info_dict_reader(default_info_dict_reader([...])) over scalar, flag, integer and
    array info keys; the values arrive with their dtypes."""
    pytest.importorskip("torchrl")
    import torch
    from torchrl.envs import GymEnv
    from torchrl.envs.libs.gym import default_info_dict_reader
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(ID, max_episode_steps=30)
    env.set_info_dict_reader(default_info_dict_reader(["roll_rad", "obstacle_active", "obstacle_fin", "clipped"]))
    td = env.rollout(100, break_when_any_done=True)
    assert td.shape == (30,) and bool(td["next", "truncated"][-1])
    assert td["next", "roll_rad"].dtype == torch.float64
    assert td["next", "obstacle_active"].dtype == torch.bool
    assert td["next", "obstacle_fin"].dtype == torch.int64
    assert td["next", "clipped"].shape == (30, 2)
    assert np.all(np.isfinite(td["next", "roll_rad"].numpy()))
    # The specs TorchRL reads off the info (a reader without keys, or auto_register_info_dict)
    # pass its own checker. (A reader given keys but no spec declares float32 scalars, which
    # check_env_specs compares against the real dtypes: pass spec= there.)
    for register in (lambda e: e.set_info_dict_reader(default_info_dict_reader()),
                     lambda e: e.auto_register_info_dict()):
        env = GymEnv(ID, max_episode_steps=30)
        register(env)
        check_env_specs(env)
        td = env.rollout(5)
        assert td["next", "obstacle_center_m"].shape == (5, 3)
        assert td["next", "obstacle_fin"].dtype == torch.int64


def test_single_env_info_values_have_the_vector_dtypes() -> None:
    """The single env's info: numbers as numpy scalars of the vector info's dtypes (still
    Python floats for float64), flags as 0-d bool arrays; Gymnasium's SyncVectorEnv batches
    them into exactly the arrays FinStabVectorEnv gives."""
    env = FinStabEnv()
    _, info = env.reset(seed=1)
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert type(info["roll_rad"]) is np.float64 and isinstance(info["roll_rad"], float)
    assert type(info["obstacle_fin"]) is np.int64
    assert isinstance(info["obstacle_active"], np.ndarray) and info["obstacle_active"].shape == ()
    assert info["obstacle_active"].dtype == np.bool_
    # A new array for every flag and call (Gymnasium >= 1.4 refuses shared data): the user's.
    assert info["obstacle_active"].flags.writeable and info["obstacle_active"].flags.owndata
    assert bool(info["obstacle_active"]) is False and info["obstacle_active"] is not info["obstacle_warning"]
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    sync = gym.vector.SyncVectorEnv([lambda: FinStabEnv() for _ in range(2)])
    ours = FinStabVectorEnv(2)
    for v in (sync, ours):
        v.reset(seed=1)
    _, _, _, _, i1 = sync.step(np.zeros((2, 2), np.float32))
    _, _, _, _, i2 = ours.step(np.zeros((2, 2), np.float32))
    assert i1.keys() == i2.keys()
    for k in i2:
        assert np.asarray(i1[k]).dtype == np.asarray(i2[k]).dtype, k
        assert np.array_equal(i1[k], i2[k]), k


def test_sb3_check_env_with_its_render_check() -> None:
    """SB3's checker renders, closes the env and goes on stepping it (Gymnasium's single
    envs stay usable after close)."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    check_env(FinStabEnv(render_mode="rgb_array"), warn=True, skip_render_check=False)
    check_env(gym.make(ID, render_mode="rgb_array").unwrapped, skip_render_check=False)


def test_a_config_mapping_takes_flat_keys_and_the_constructors_keywords() -> None:
    """RLlib hands an env class its whole env_config as one dict: flat configuration keys
    (the keyword names) and the constructor's own keywords are read from it."""
    env = FinStabEnv({"sea_state": 6, "speed_kn": 15, "max_episode_steps": 20, "render_mode": "rgb_array"})
    assert env.config["waves"]["sea_state"] == 6 and env.config["ship"]["speed_kn"] == 15
    assert env.max_episode_steps == 20 and env.render_mode == "rgb_array"
    ref = FinStabEnv(sea_state=6, speed_kn=15, max_episode_steps=20)
    assert env.config == ref.config
    nested = FinStabEnv({"preset": "ss6", "ship": {"speed_kn": 15}, "constraint_mode": "penalize"})
    assert nested.config["constraint"]["mode"] == "penalize" and nested.config["waves"]["sea_state"] == 6
    vec = FinStabVectorEnv(2, {"sea_state": 4, "info": "episode", "max_episode_steps": 30})
    assert vec.config(1)["waves"]["sea_state"] == 4 and vec.max_episode_steps == 30
    # RLlib's EnvContext is a dict with attributes.
    from finstab._rllib import creator

    assert creator({}, {"speed_kn": 9}).config["ship"]["speed_kn"] == 9
    assert creator({"config": "paper"}, {}).config["preset"] == "paper"
    assert creator({"config": "paper"}, {"speed_kn": 9}).config["preset"] == "paper"
    v = creator({}, {"speed_kn": 9, "num_envs": 3})
    assert isinstance(v, FinStabVectorEnv) and v.num_envs == 3
    # The class path (RLlib calls FinStabEnv(env_config)) takes what the id path takes: the
    # constructors' keywords with `config`, overridden by flat keys beside it.
    ctx = {"config": "smoke", "max_episode_steps": 7, "speed_kn": 9}
    by_class, by_id = FinStabEnv(ctx), creator({}, ctx)
    assert by_class.config == by_id.config == FinStabEnv("smoke", max_episode_steps=7, speed_kn=9).config
    assert by_class.max_episode_steps == by_id.max_episode_steps == 7
    assert FinStabVectorEnv(2, ctx).config(1) == by_class.config
    with pytest.raises(ValueError, match="'config' and 'preset' both"):
        FinStabEnv({"config": "smoke", "preset": "paper"})


@pytest.mark.parametrize(
    "config, kwargs, match",
    [
        ({"sea_state": 6, "waves": {"sea_state": 5}}, {}, "'sea_state' and 'waves'"),
        ({"sea_state": 6, "waves_sea_state": 6}, {}, "keys 'sea_state' and 'waves_sea_state'"),
        ({"hs": 1.0}, {}, "unknown config key `hs`.*did you mean hs_m"),
        ({"max_episode_steps": 20}, {"max_episode_steps": 30}, "max_episode_steps given both"),
        ({"speed_kn": 99}, {}, "speed_kn"),
    ],
)
def test_a_config_mapping_refuses_what_is_ambiguous_or_wrong(config, kwargs, match) -> None:
    with pytest.raises((TypeError, ValueError), match=match):
        FinStabEnv(config, **kwargs)


def test_the_smoke_preset_makes_a_quick_sb3_run_log_episodes() -> None:
    """With the default 2000-step episodes a few thousand steps over many envs end no
    episode (no ep_rew_mean); the `smoke` preset's 200-step episodes do."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    assert FinStabEnv("smoke").max_episode_steps == 200
    torch.set_num_threads(1)
    venv = make_vec_env(ID, n_envs=4, env_kwargs={"config": "smoke"}, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=256, n_epochs=1, seed=0, device="cpu")
    model.learn(1024)
    # SB3's ep_rew_mean is the mean of ep_info_buffer (empty: not logged at all).
    assert len(model.ep_info_buffer) >= 4 and all(e["l"] == 200 for e in model.ep_info_buffer)


_SUBPROC_SCRIPT = """
import numpy as np
import finstab  # the script imports finstab; SB3's worker processes re-import this script
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv, VecNormalize

if __name__ == "__main__":
    venv = VecNormalize(make_vec_env("finstab/FinStab-v0", n_envs=2, vec_env_cls=SubprocVecEnv,
                                     env_kwargs={"max_episode_steps": 20}))
    venv.seed(3)
    venv.reset()
    for k in range(20):
        obs, _, dones, infos = venv.step(np.zeros((2, 2), np.float32))
        assert dones.all() == (k == 19), k
    assert all(i["TimeLimit.truncated"] for i in infos) and np.all(np.isfinite(obs))
    assert infos[0]["terminal_observation"].shape == (11,) and infos[0]["episode"]["l"] == 20
    venv.close()
    print("ok")
"""


@pytest.mark.slow
def test_sb3_subproc_vec_env_under_vec_normalize(tmp_path) -> None:
    """SB3's SubprocVecEnv (worker processes) over the registered id, under VecNormalize, in
    a user's script as SB3's docs write it: the episode ends at the env's length with SB3's
    terminal observation and TimeLimit flag."""
    pytest.importorskip("stable_baselines3")
    import subprocess
    import sys

    script = tmp_path / "subproc.py"
    script.write_text(_SUBPROC_SCRIPT)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert r.stdout.strip() == "ok", r.stderr[-3000:]


_PARALLEL_SCRIPT = """
import finstab  # the script imports finstab; TorchRL's spawned workers re-import this script
from torchrl.envs import GymEnv, ParallelEnv

if __name__ == "__main__":
    par = ParallelEnv(2, lambda: GymEnv("finstab/FinStab-v0", max_episode_steps=10))
    td = par.rollout(10)
    assert td.shape == (2, 10) and bool(td["next", "truncated"][:, -1].all())
    par.close()
    print("ok")
"""


@pytest.mark.slow
def test_torchrl_gym_wrapper_and_parallel_env(tmp_path) -> None:
    """TorchRL's GymWrapper over the env object, and ParallelEnv (worker processes) over the
    registered id in a user's script as TorchRL's docs write it."""
    pytest.importorskip("torchrl")
    import os
    import subprocess
    import sys

    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    wrapped = GymWrapper(FinStabEnv(max_episode_steps=10))
    check_env_specs(wrapped)
    assert wrapped.rollout(20, break_when_any_done=True).shape == (10,)
    script = tmp_path / "parallel.py"
    script.write_text(_PARALLEL_SCRIPT)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, RL_WARNINGS="0"))
    assert r.stdout.strip().splitlines()[-1:] == ["ok"], r.stderr[-3000:]


def _cleanrl_make_env(env_id: str, gamma: float = 0.99):
    """The make_env of CleanRL's ppo_continuous_action.py on its branch gym-v1.1 (commit
    d32feb38, the one that runs on Gymnasium 1.x), with short episodes (max_episode_steps)."""

    def thunk():
        env = gym.make(env_id, max_episode_steps=30)
        env = gym.wrappers.FlattenObservation(env)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        env = gym.wrappers.TransformReward(env, lambda reward: np.clip(reward, -10, 10))
        return env

    return thunk


def test_a_cleanrl_style_loop() -> None:
    """CleanRL's loop: a SyncVectorEnv (CleanRL's SameModelSyncVectorEnv is not on PyPI) of
    wrapped single envs, the episode returns read from RecordEpisodeStatistics' `episode`
    info with its `_episode` mask."""
    envs = gym.vector.SyncVectorEnv([_cleanrl_make_env(ID) for _ in range(2)])
    assert isinstance(envs.single_action_space, gym.spaces.Box)
    envs.reset(seed=1)
    rng = np.random.default_rng(0)
    lengths = []
    for _ in range(65):
        action = rng.uniform(-1, 1, size=envs.action_space.shape).astype(np.float32)
        _, _, terminations, truncations, infos = envs.step(action)
        if "episode" in infos:
            lengths += [int(infos["episode"]["l"][i]) for i in np.where(infos["_episode"])[0]]
    envs.close()
    assert lengths == [30, 30, 30, 30]
