"""Ray RLlib scale-out: finstab's own batch inside every EnvRunner (RLlib's vector entry
point, no SyncVectorEnv), the runners' seed blocks, a CLI training run whose policy loads in
`evaluate`, `plot` and `curves` beside an SB3 run and is evaluated on the SB3 runs' held-out
episodes, SAC, and a run on a two-node Ray cluster (both nodes on this machine, loopback only)
with one EnvRunner on each node. Every Ray here is local and shut down at the end of its
test; the runs are a few thousand steps."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

# Loopback only: Ray resolves 127.0.0.1 to the machine's address unless told it is not in a
# cluster of machines (read when ray is imported; the test cluster's nodes still join).
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
# Every test here needs Ray: scripts/test.sh runs them in its RLlib venv (conftest.py).
pytestmark = pytest.mark.rllib

import gymnasium as gym  # noqa: E402

from finstab.__main__ import main  # noqa: E402
from finstab.rl import EVAL_SEED  # noqa: E402
from finstab.rl import rllib  # noqa: E402
from finstab.vector import FinStabVectorEnv  # noqa: E402

SHORT = 'preset = "train"\n[sim]\nepisode_s = 20.0\nwarmup_s = 5.0\n'
#: A CI-sized PPO: 1024-step iterations, one short epoch.
SMALL_PPO = ["train_batch_size_per_learner=1024", "minibatch_size=256", "num_epochs=2"]


@pytest.fixture(scope="module")
def short_config(tmp_path_factory) -> str:
    p = tmp_path_factory.mktemp("cfg") / "short.toml"
    p.write_text(SHORT)
    return str(p)


def test_runner_seeds_give_each_runner_its_own_block() -> None:
    assert rllib.runner_seeds(10, 0, 3) == [10, 11, 12]
    assert rllib.runner_seeds(10, 2, 3) == [16, 17, 18]
    blocks = [set(rllib.runner_seeds(0, k, 8)) for k in range(5)]
    assert len(set().union(*blocks)) == 40, "blocks overlap"
    assert max(max(b) for b in blocks) < EVAL_SEED
    env = rllib.RunnerSeeds(FinStabVectorEnv(3, "train", info="episode"), base_seed=10)
    obs, _ = env.reset(seed=12)  # RLlib's seed of EnvRunner 2: 10 + 2
    ref = FinStabVectorEnv(3, "train", info="episode")
    assert np.array_equal(obs, ref.reset(seed=16)[0])
    assert env.runner_index == 2
    a = np.zeros((3, 2), np.float32)
    for _ in range(4):
        assert np.array_equal(env.step(a)[0], ref.step(a)[0])
    assert env.env_steps == 12 and env.step_s > 0
    # Unseeded resets pass through (the streams go on); a seed below the run's is an error.
    env.reset()
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=9)


def test_env_runner_steps_the_native_vector_env_with_its_seeds() -> None:
    """RLlib's SingleAgentEnvRunner, configured as `train` configures it, builds finstab's
    FinStabVectorEnv through the vector entry point (no SyncVectorEnv of single envs) and
    resets it with its block of seeds."""
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
    from ray.tune.registry import register_env

    register_env(rllib.ENV_NAME, rllib.env_creator)
    hp = rllib.hyperparams("ppo")
    hp["normalize_observations"] = False  # the filter rewrites the observations stored in episodes
    cfg = rllib.build_config("ppo", hp, {"config": "train", "seed": 5}, 5, 2, 3)
    runner = SingleAgentEnvRunner(config=cfg, worker_index=2)
    try:
        assert type(runner.env.unwrapped) is FinStabVectorEnv
        assert isinstance(runner.env.unwrapped, gym.vector.VectorEnv) and runner.env.num_envs == 3
        assert not isinstance(runner.env.unwrapped, gym.vector.SyncVectorEnv)
        episodes = runner.sample(num_timesteps=30, random_actions=True)
        first = np.stack([e.get_observations(0) for e in episodes[:3]])
        assert np.array_equal(first, FinStabVectorEnv(3, "train").reset(seed=5 + 2 * 3)[0])
        w = rllib._wrapper(runner.env)
        assert w is not None and w.runner_index == 2 and w.env_steps == 30
    finally:
        runner.stop()


def test_env_creator_takes_an_empty_or_flat_env_config() -> None:
    """`register_env(name, rllib.env_creator)` with no env_config, or a flat one."""
    env = rllib.env_creator({"num_envs": 2})
    assert env.num_envs == 2 and env.unwrapped.config(0) == FinStabVectorEnv(1).config(0)
    env = rllib.env_creator({"sea_state": 6, "speed_kn": 9, "num_envs": 3})
    assert env.unwrapped.config(2)["waves"]["sea_state"] == 6 and env.unwrapped.config(0)["ship"]["speed_kn"] == 9
    env = rllib.env_creator({"config": "train", "speed_kn": 9, "seed": 4})
    assert env.unwrapped.config(0)["preset"] == "train" and env.base_seed == 4
    # The env_config is read as the env class reads it (issue 39): a bad key is a bad value
    # of that mapping, named.
    with pytest.raises(ValueError, match="unknown config key `bogus`"):
        rllib.env_creator({"bogus": 1})


def test_hyperparameters_and_bad_arguments(tmp_path) -> None:
    for algo in rllib.ALGOS:
        hp = rllib.hyperparams(algo)
        assert {"n_timesteps", "num_env_runners", "num_envs_per_env_runner", "training", "model"} <= set(hp)
    with pytest.raises(ValueError, match="algo"):
        rllib.hyperparams("td3")
    for kw, match in ((dict(num_env_runners=-1), "num_env_runners"), (dict(envs_per_runner=0), "envs_per_runner"),
                      (dict(eval_episodes=0), "eval_episodes")):
        with pytest.raises(ValueError, match=match):
            rllib.train("ppo", 100, "train", tmp_path, **kw)
    # An env_config without `config` is the default configuration (issue 27); a key that is
    # not a configuration key is refused naming it.
    with pytest.raises(ValueError, match="unknown config key `bogus`"):
        rllib.env_creator({"num_envs": 2, "bogus": 1})
    # build_config checks its env_config in the driver, before any EnvRunner exists.
    with pytest.raises(ValueError, match="unknown config key `bogus`"):
        rllib.build_config("ppo", rllib.hyperparams("ppo"), {"config": "train", "bogus": 1}, 0, 1, 1)
    with pytest.raises(SystemExit):
        main(["train", "--algo", "td3", "--backend", "rllib", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["train", "--algo", "ppo", "--num-env-runners", "2", "--out", str(tmp_path)])  # sb3: no runners
    with pytest.raises(ValueError, match="RLlib"):
        rllib.RLlibPolicy(tmp_path)
    # An address that is not HOST:PORT, or where nothing listens, is refused at once (Ray itself
    # would retry for minutes), before any Ray starts.
    import socket
    import time

    import ray

    with pytest.raises(ValueError, match="address"):
        rllib.train("ppo", 100, "train", tmp_path, address="no-port")
    with socket.socket() as s:  # a free port on loopback, closed again: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t = time.perf_counter()
    with pytest.raises(ConnectionError, match="address"):
        rllib.train("ppo", 100, "train", tmp_path, address=f"127.0.0.1:{port}")
    assert time.perf_counter() - t < rllib.CONNECT_TIMEOUT_S + 5
    assert not ray.is_initialized()
    assert main(["train", "--algo", "ppo", "--backend", "rllib", "--address", f"127.0.0.1:{port}",
                 "--out", str(tmp_path)]) == 2  # the message, not a traceback


def _filter(dim: int) -> Any:
    from finstab.rl._rllib_filter import ExactMeanStdFilter

    f = ExactMeanStdFilter()  # spaces after construction, as RLlib's pipelines set them
    f.input_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    f.input_observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
    f._init_new_filters()
    return f


def test_observation_filter_merges_env_runners_exactly() -> None:
    """Two EnvRunners' filters, merged after every iteration and broadcast back as RLlib does:
    the merged statistics are those of every observation seen (RLlib 2.61's own merge drifts
    toward a zero mean)."""
    rng = np.random.default_rng(0)
    local, runners = _filter(3), [_filter(3), _filter(3)]
    merged = local.merge_states([r.get_state() for r in runners])  # at setup: nothing seen yet
    assert local._filters[None].running_stats.num_pushes == 0
    seen = []
    for it in range(5):
        states = []
        for k, r in enumerate(runners):
            x = rng.normal([5.0, -1.0, 0.0], [2.0, 0.1, 30.0], (200 + 150 * it + 50 * k, 3)).astype(np.float32)
            for row in x:
                r._filters[None](row, update=True)
            seen.append(x)
            states.append(r.get_state())
        merged = local.merge_states(states)
        for r in runners:
            r.set_state(merged)
        everything = np.concatenate(seen).astype(np.float64)
        rs = local._filters[None].running_stats
        assert rs.num_pushes == len(everything)
        np.testing.assert_allclose(rs.mean, everything.mean(0), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(rs.std, everything.std(0, ddof=1), rtol=1e-6)
    # A restarted runner (fresh statistics) adds its samples whole.
    fresh = _filter(3)
    x = rng.normal(0.0, 1.0, (100, 3)).astype(np.float32)
    for row in x:
        fresh._filters[None](row, update=True)
    local.merge_states([fresh.get_state()])
    everything = np.concatenate(seen + [x]).astype(np.float64)
    np.testing.assert_allclose(local._filters[None].running_stats.mean, everything.mean(0), rtol=1e-10, atol=1e-12)


def test_policy_normalizes_as_the_filter_does() -> None:
    """RLlibPolicy's normalisation of an observation (from the saved statistics) is the
    filter's, bit for bit, clipping included."""
    f = _filter(11)
    obs = FinStabVectorEnv(64, "train").reset(seed=0)[0]
    for row in obs:
        f._filters[None](row, update=True)
    stats = rllib.filter_stats(f)
    assert stats is not None
    stats = json.loads(json.dumps(stats))  # as policy.json keeps it
    probe = np.concatenate([obs, 1e3 * obs[:4]])  # some beyond the clip
    want = np.stack([f._filters[None](row, update=False) for row in probe])
    got = rllib.normalize(probe, stats)
    assert got.dtype == np.float32 and np.array_equal(got, want)
    assert np.abs(got).max() == 10.0


@pytest.fixture(scope="module")
def ppo_run(short_config, tmp_path_factory) -> Path:
    """A CI-sized RLlib PPO run through the CLI: two EnvRunners of 4 envs, 4096 steps."""
    out = tmp_path_factory.mktemp("rllib") / "rllib_ppo"
    assert main(["train", "--algo", "ppo", "--backend", "rllib", "--timesteps", "4096", "--config", short_config,
                 "--num-env-runners", "2", "--envs-per-runner", "4", "--eval-episodes", "4", "--seed", "3",
                 "--out", str(out), "--no-progress", "--hyperparams", *SMALL_PPO]) == 0
    return out


@pytest.mark.slow
def test_cli_run_writes_what_an_sb3_run_writes(ppo_run, short_config) -> None:
    for f in ("run.json", "evaluations.npz", "policy/policy.json", "best_policy/policy.json", "checkpoint"):
        assert (ppo_run / f).exists(), f
    run = json.loads((ppo_run / "run.json").read_text())
    assert run["backend"] == "rllib" and run["algo"] == "ppo" and run["vectorize_mode"] == "vector_entry_point"
    assert run["timesteps"] >= 4096 and run["iterations"] == 4 and run["n_envs"] == 8
    # Both EnvRunners sampled, each its own seed block, through finstab's batch.
    runners = sorted(run["env_runners"], key=lambda r: r["index"])
    assert [r["index"] for r in runners] == [1, 2]
    assert [r["runner_index_from_seed"] for r in runners] == [1, 2]
    assert all(r["env_steps"] >= 2048 and r["num_envs"] == 4 and r["step_s"] > 0 for r in runners)
    assert 0 < run["env_share"] < 1 and run["env_steps_per_s"] > 0
    ev = np.load(ppo_run / "evaluations.npz")
    assert ev["results"].shape == (len(ev["timesteps"]), 4) and np.all(np.isfinite(ev["results"]))
    assert run["eval_mean_return"] == pytest.approx(ev["results"].mean(axis=1).tolist())
    assert all(np.isfinite(x["wall_s"]) for x in run["iteration_log"])
    # finstab's episode statistics reach RLlib's metrics once episodes end (200-step episodes,
    # 128 steps per env and iteration: none in the first).
    rr = [x.get("roll_reduction") for x in run["iteration_log"]]
    assert rr[0] is None and any(v is not None for v in rr) and all(v is None or v < 1 for v in rr), rr
    # The filter's statistics travel with the policy.
    meta = json.loads((ppo_run / "policy" / "policy.json").read_text())
    assert meta["obs_filter"]["count"] > 4096 // 2 and len(meta["obs_filter"]["mean"]) == 11


@pytest.mark.slow
def test_the_curve_is_the_sb3_runs_held_out_yardstick(ppo_run, short_config) -> None:
    """The last point of the curve is the final policy on the held-out episodes of the SB3
    runs: SB3's evaluate_policy on FinStabVecEnv seeded EVAL_SEED gives the same returns."""
    from stable_baselines3.common.evaluation import evaluate_policy

    from finstab._config import base_config
    from finstab.sb3 import FinStabVecEnv

    pol = rllib.RLlibPolicy(ppo_run / "policy")
    ev = np.load(ppo_run / "evaluations.npz")
    cfg = base_config(short_config, None)
    env = FinStabVecEnv(4, cfg)
    env.seed(EVAL_SEED)
    rets, _ = evaluate_policy(pol, env, n_eval_episodes=4, deterministic=True, return_episode_rewards=True)
    assert np.sort(rets) == pytest.approx(np.sort(ev["results"][-1]), rel=1e-5)
    again, _ = rllib.held_out_returns(pol, cfg, 4)
    assert np.array_equal(again, np.asarray(ev["results"][-1]))  # deterministic
    # The policy acts in [-1, 1] on single observations and batches alike.
    obs = FinStabVectorEnv(3, cfg).reset(seed=0)[0]
    a = pol(obs)
    assert a.shape == (3, 2) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    # (to float32 rounding: torch's matrix products round differently for other batch sizes)
    np.testing.assert_allclose(pol(obs[0]), a[0], rtol=0, atol=1e-6)


@pytest.mark.slow
def test_rllib_policy_loads_in_evaluate_plot_and_curves(ppo_run, short_config, tmp_path) -> None:
    pol = str(ppo_run / "policy")
    ev = tmp_path / "eval"
    assert main(["evaluate", "--policy", pol, "rbf-coop", "--config", short_config, "--episodes", "1",
                 "--out", str(ev)]) == 0
    text = (ev / "evaluation.md").read_text()
    assert "rllib_ppo/policy" in text and "rbf-coop" in text
    png = tmp_path / "ep.png"
    assert main(["plot", "--policy", pol, "rbf-coop", "--config", short_config, "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    # One figure with an SB3 run beside it, against rbf-coop, PID and passive.
    sb3 = tmp_path / "sb3_ppo"
    assert main(["train", "--algo", "ppo", "--timesteps", "1024", "--config", short_config, "--out", str(sb3),
                 "--no-progress", "--no-tensorboard", "--eval-episodes", "4",
                 "--hyperparams", "n_envs=4", "n_steps=256", "batch_size=256"]) == 0
    curves = tmp_path / "curves.png"
    from finstab.rl import learning_curves

    res = learning_curves([ppo_run, sb3], curves)
    assert curves.stat().st_size > 10_000
    assert res["runs"]["rllib_ppo"]["backend"] == "rllib" and res["runs"]["sb3_ppo"]["backend"] == "sb3"
    refs = res["references"]["project"]
    assert set(refs) == {"bound", "rbf-coop", "pid", "passive"}
    assert refs["bound"] > refs["rbf-coop"] > refs["passive"], refs
    for run in res["runs"].values():
        gap = (run["mean_return"][-1] - refs["rbf-coop"]) / (refs["bound"] - refs["rbf-coop"])
        assert run["gap_closed_last"] == pytest.approx(gap), run


@pytest.mark.slow
def test_the_rllib_extra_runs_the_scaling_pages_next_steps(ppo_run, short_config, tmp_path) -> None:
    """docs/scaling.md: after `pip install ".[rllib]"` alone, its `evaluate`, `plot` and
    `curves` of an RLlib run work (evaluate goes through finstab.sb3, and all three draw)."""
    from conftest import run_with_only_extras

    pol = str(ppo_run / "policy")
    for args in (["evaluate", "--policy", "rbf-coop", pol, "--config", short_config, "--episodes", "1",
                  "--no-bound", "--out", "eval"],
                 ["plot", "--policy", pol, "rbf-coop", "--config", short_config, "--out", "ep.png"],
                 ["curves", str(ppo_run), "--out", "curves.png"]):
        run = run_with_only_extras(["rllib"], args, cwd=tmp_path)
        assert run.returncode == 0, f"{args[0]}: {run.stderr}"
    assert (tmp_path / "eval" / "evaluation.md").is_file()
    assert (tmp_path / "ep.png").stat().st_size > 10_000 and (tmp_path / "curves.png").stat().st_size > 10_000


@pytest.mark.slow
def test_sac_trains_a_few_steps(short_config, tmp_path) -> None:
    info = rllib.train("sac", 600, short_config, tmp_path, seed=1, num_env_runners=0, envs_per_runner=4,
                       eval_episodes=2, checkpoint=False,
                       overrides={"num_steps_sampled_before_learning_starts": 200, "train_batch_size_per_learner": 64,
                                  "training_intensity": 4})
    assert info["timesteps"] >= 600 and info["algo"] == "sac"
    assert np.all(np.isfinite(info["eval_mean_return"])) and len(info["eval_mean_return"]) >= 1
    a = rllib.RLlibPolicy(tmp_path / "policy")(np.zeros((2, 11), np.float32))
    assert a.shape == (2, 2) and np.all(np.abs(a) <= 1)


@pytest.mark.slow
def test_two_node_cluster_places_one_env_runner_on_each_node(short_config, tmp_path) -> None:
    """A Ray cluster of two nodes (Ray's own test cluster, both on this machine, on
    loopback, one CPU each): two EnvRunners, one per node, both sample; two iterations whose
    results are finite and logged; the cluster is shut down."""
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "node_ip_address": "127.0.0.1",
                                                            "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        cluster.wait_for_nodes()
        assert cluster.address.startswith("127.0.0.1:")
        info: dict[str, Any] = rllib.train(
            "ppo", 2048, short_config, tmp_path, seed=4, num_env_runners=2, envs_per_runner=4,
            address=cluster.address, eval_episodes=2, evaluations=2, checkpoint=False,
            overrides={"train_batch_size_per_learner": 1024, "minibatch_size": 256, "num_epochs": 1},
        )
        assert not ray.is_initialized(), "train leaves a cluster it joined"
        nodes = {r["node_id"] for r in info["env_runners"]}
        assert len(nodes) == 2, info["env_runners"]
        assert all(r["env_steps"] >= 1024 for r in info["env_runners"])
        assert info["iterations"] == 2 and info["timesteps"] >= 2048
        assert np.all(np.isfinite(info["eval_mean_return"]))
        assert (tmp_path / "run.json").exists() and (tmp_path / "evaluations.npz").exists()
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()


_REGISTERED = """
import sys
{first}
from ray.tune.registry import ENV_CREATOR, _global_registry
{second}
print(all(_global_registry.contains(ENV_CREATOR, i) for i in ("finstab/FinStab-v0", "finstab/FinStabPaper-v0")))
"""


@pytest.mark.parametrize("order", ["finstab first", "ray first"])
def test_importing_finstab_registers_its_ids_with_rllib(order) -> None:
    """The plain ids reach RLlib's registry whichever of finstab and Ray the driver imports
    first (after Ray's registry: at once; before it: through wrapt's post-import hook)."""
    import subprocess
    import sys

    first, second = ("import finstab", "") if order == "finstab first" else ("", "import finstab")
    code = _REGISTERED.format(first=first, second=second)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.stdout.strip() == "True", r.stderr[-2000:]


_USER_SCRIPT = """
import os, sys
import finstab  # the driver imports finstab; RLlib's EnvRunner processes never do
import ray
from ray.rllib.algorithms.ppo import PPOConfig
from finstab import FinStabEnv

ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
out = []
# Flat configuration keys, and the constructors' own keywords with `config` (the smoke
# preset's 200-step episodes): the same env_config on the id path and the class path.
runs = [(env, env_config, batch) for env_config, batch in (({"sea_state": 6, "max_episode_steps": 50}, 200),
                                                            ({"config": "smoke"}, 400))
        for env in ("finstab/FinStab-v0", FinStabEnv)]
for env, env_config, batch in runs:
    cfg = (PPOConfig().environment(env, env_config=env_config)
           .env_runners(num_env_runners=1, num_envs_per_env_runner=2)
           .training(train_batch_size_per_learner=batch, minibatch_size=100, num_epochs=1))
    algo = cfg.build_algo()
    r = algo.train()["env_runners"]
    out.append((int(r["num_episodes"]), float(r["episode_len_mean"])))
    algo.stop()
ray.shutdown()
print(out)
"""


@pytest.mark.slow
def test_rllib_trains_on_the_plain_id_and_the_env_class_with_a_flat_env_config() -> None:
    """RLlib's own documented patterns, in a user's script: `.environment("finstab/FinStab-v0",
    env_config=...)` (the EnvRunner, another process, builds it from RLlib's registry) and
    `.environment(FinStabEnv, env_config=...)`, each with flat configuration keys and with
    `{"config": "smoke"}` (the constructors' keywords, issue 39): every run's episodes have
    the env_config's length (it reaches the env) on a remote EnvRunner."""
    import subprocess
    import sys

    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0", OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-c", _USER_SCRIPT], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().splitlines()[-1] == "[(4, 50.0), (4, 50.0), (2, 200.0), (2, 200.0)]", r.stdout[-2000:]
