"""Training with Ray RLlib (``python -m finstab train --backend rllib``), on one machine or a
Ray cluster, with finstab's own Rust batch inside every EnvRunner.

How finstab enters RLlib: RLlib's own hook for a Gymnasium vector entry point. The env is
registered with :func:`ray.tune.registry.register_env` under :data:`ENV_NAME` (its creator,
:func:`env_creator`, returns a :class:`~finstab.vector.FinStabVectorEnv`), and the EnvRunners
are configured with ``gym_env_vectorize_mode="vector_entry_point"``: RLlib's
``SingleAgentEnvRunner`` then calls the creator once with ``num_envs`` =
``num_envs_per_env_runner`` and steps the returned vector env as it is, with no
``SyncVectorEnv`` of single envs in between. The only layer finstab adds is
:class:`RunnerSeeds`, a ``VectorWrapper`` that gives every EnvRunner its own block of seeds.

Seeds: RLlib resets EnvRunner k's vector env once, with seed ``seed + k`` (k = the runner's
worker index: 1 … K for the remote EnvRunners, 0 for the local one when there are none).
:class:`RunnerSeeds` turns that into ``seed + k·N``, so env i of EnvRunner k runs the
episode stream seeded ``seed + k·N + i`` (N = envs per runner): distinct across runners,
reproducible, and far below the held-out evaluation seeds (:data:`~finstab.rl.grid.EVAL_SEED`
+ i) that every run is evaluated on.

A run writes what an SB3 run writes, so that ``curves``, ``evaluate`` and ``plot`` take it:
``run.json``, ``evaluations.npz`` (the same 16 held-out episodes, deterministic actions),
``policy/`` and ``best_policy/`` (the RLModule, the observation filter's statistics and
``policy.json``: load with :class:`RLlibPolicy`, or pass the directory as a policy name), and
``checkpoint/`` (the whole Algorithm, ``Algorithm.from_checkpoint``).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from finstab._config import ResolvedConfig
from finstab.rl.grid import EVAL_SEED

__all__ = [
    "ALGOS",
    "CONNECT_TIMEOUT_S",
    "ENV_NAME",
    "RLlibPolicy",
    "RunnerSeeds",
    "build_config",
    "env_creator",
    "filter_stats",
    "held_out_returns",
    "hyperparams",
    "hyperparams_file",
    "is_policy_dir",
    "normalize",
    "runner_seeds",
    "train",
]

#: The RLlib algorithms ``train --backend rllib`` offers.
ALGOS = ("ppo", "sac")
#: The name under which :func:`train` registers :func:`env_creator` with Ray Tune's registry.
ENV_NAME = "finstab-rllib"
#: The file that marks a policy directory written by :func:`train`.
POLICY_FILE = "policy.json"


def hyperparams_file() -> Path:
    """The RLlib hyperparameter file (``finstab/data/hyperparams/rllib.yml``)."""
    return Path(__file__).parents[1] / "data" / "hyperparams" / "rllib.yml"


def hyperparams(algo: str) -> dict[str, Any]:
    """The hyperparameters of ``algo`` (one of :data:`ALGOS`) in :func:`hyperparams_file`."""
    import yaml

    if algo not in ALGOS:
        raise ValueError(f"algo: {algo!r} is not one of {', '.join(ALGOS)} (the RLlib backend's)")
    return dict(yaml.safe_load(hyperparams_file().read_text())[algo])


def runner_seeds(seed: int, runner_index: int, num_envs: int) -> list[int]:
    """The seeds of EnvRunner ``runner_index``'s envs in a run seeded ``seed``:
    ``seed + runner_index·num_envs + i`` for i < ``num_envs``."""
    return [seed + runner_index * num_envs + i for i in range(num_envs)]


class RunnerSeeds(gym.vector.VectorWrapper):  # type: ignore[misc, unused-ignore]
    """Gives an EnvRunner's vector env its own block of seeds, and counts its steps.

    RLlib resets EnvRunner k with seed ``base_seed + k``; this maps a seeded reset to
    ``base_seed + k·num_envs`` (env i then gets ``base_seed + k·num_envs + i``, see
    :func:`runner_seeds`). Unseeded resets pass through. ``env_steps`` (vector steps ×
    ``num_envs``) and ``step_s`` (seconds inside the env's ``step``) are read by
    :func:`train` for its throughput and the env's share of an iteration."""

    def __init__(self, env: gym.vector.VectorEnv[Any, Any, Any], base_seed: int) -> None:
        super().__init__(env)
        self.base_seed = int(base_seed)
        #: The runner index k read off the last seeded reset (None before one).
        self.runner_index: int | None = None
        #: Env steps taken (vector steps × num_envs).
        self.env_steps = 0
        #: Seconds spent in the wrapped env's ``step``.
        self.step_s = 0.0

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None) -> Any:
        """Resets; an int ``seed`` (RLlib's ``base_seed + k``) becomes this runner's block."""
        if isinstance(seed, (int, np.integer)):
            k = int(seed) - self.base_seed
            if k < 0:
                raise ValueError(f"seed: {seed} is below the run's seed {self.base_seed} (RLlib gives seed + k)")
            self.runner_index = k
            seed = runner_seeds(self.base_seed, k, self.num_envs)[0]
        return self.env.reset(seed=seed, options=options)  # type: ignore[arg-type, unused-ignore]

    def step(self, actions: Any) -> Any:
        """Steps the wrapped env, counting steps and time."""
        t0 = time.perf_counter()
        out = self.env.step(actions)
        self.step_s += time.perf_counter() - t0
        self.env_steps += self.num_envs
        return out


def env_creator(ctx: Mapping[str, Any]) -> gym.vector.VectorEnv[Any, Any, Any]:
    """RLlib's env creator: ``ctx`` (the run's ``env_config``, plus ``num_envs`` from RLlib)
    holds ``config`` (the env configuration, anything :class:`~finstab.vector.FinStabVectorEnv`
    takes; default None, the default configuration; ``ctx``'s other keys override it by their
    keyword names, as :class:`~finstab.vector.FinStabVectorEnv`'s keyword arguments), ``seed`` (the run's seed; default 0) and
    optionally ``num_threads`` (the batch's threads, default 1: an EnvRunner is one process on
    one CPU). So ``register_env(name, env_creator)`` works with or without an ``env_config``.
    Returns ``RunnerSeeds(FinStabVectorEnv(num_envs, config, info="episode"))``. Also gives
    torch one thread in the EnvRunner's process (small networks run far faster so)."""
    from finstab.vector import FinStabVectorEnv

    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - RLlib's torch stack needs it anyway
        pass
    # The rest of ctx is a configuration mapping, read as the env class reads RLlib's
    # env_config (finstab._config._base).
    mapping = {"num_threads": 1, **{k: v for k, v in ctx.items() if k not in ("num_envs", "seed")}}
    env = FinStabVectorEnv(int(ctx.get("num_envs", 1)), mapping, info="episode")
    return RunnerSeeds(env, int(ctx.get("seed", 0)))


def _obs_filter(env: Any = None, spaces: Any = None, device: Any = None) -> Any:
    """The env-to-module connector of a run with ``normalize_observations``: RLlib's
    ``MeanStdFilter`` with an exact merge across EnvRunners
    (:class:`finstab.rl._rllib_filter.ExactMeanStdFilter`; RLlib's own merge drifts)."""
    from finstab.rl._rllib_filter import ExactMeanStdFilter

    return ExactMeanStdFilter()


def _on_episode_end(*, episode: Any, metrics_logger: Any = None, **kwargs: Any) -> None:
    """Logs the episode statistics finstab reports at an episode's end (roll reduction, roll
    RMS, violations, clipped steps) into RLlib's metrics under ``finstab/``."""
    infos = episode.get_infos(-1)
    if metrics_logger is None or not isinstance(infos, Mapping):
        return
    for key in ("roll_reduction", "roll_rms_rad", "violation_steps", "clipped_steps"):
        if key in infos:
            metrics_logger.log_value(f"finstab/{key}", float(infos[key]), reduce="mean", window=100)


def _wrapper(env: Any) -> RunnerSeeds | None:
    """The :class:`RunnerSeeds` inside an EnvRunner's env (RLlib wraps it once more)."""
    while env is not None:
        if isinstance(env, RunnerSeeds):
            return env
        env = getattr(env, "env", None)
    return None


def _runner_report(runner: Any) -> dict[str, Any]:
    """What an EnvRunner did: its index, node, host, env steps and seconds in ``step``."""
    import ray

    w = _wrapper(getattr(runner, "env", None))
    return {
        "index": int(runner.worker_index),
        "node_id": ray.get_runtime_context().get_node_id(),
        "hostname": socket.gethostname(),
        "pid": os.getpid(),
        "num_envs": 0 if w is None else int(w.num_envs),
        "env_steps": 0 if w is None else int(w.env_steps),
        "step_s": 0.0 if w is None else float(w.step_s),
        "runner_index_from_seed": None if w is None else w.runner_index,
    }


def build_config(algo: str, hp: Mapping[str, Any], env_config: Mapping[str, Any], seed: int, num_env_runners: int,
                 envs_per_runner: int) -> Any:
    """The RLlib ``AlgorithmConfig`` of a run (see :func:`train`). ``env_config`` is checked
    here, by building one env of it as every EnvRunner will (:func:`env_creator`), so that a
    bad key is finstab's error naming it, raised in the driver, not an EnvRunner's failure
    that RLlib's driver shows as an ``IndexError``."""
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    env_creator({**env_config, "num_envs": 1}).close()

    config_class: Any
    if algo == "ppo":
        from ray.rllib.algorithms.ppo import PPOConfig

        config_class = PPOConfig
    elif algo == "sac":
        from ray.rllib.algorithms.sac import SACConfig

        config_class = SACConfig
    else:
        raise ValueError(f"algo: {algo!r} is not one of {', '.join(ALGOS)} (the RLlib backend's)")
    runners: dict[str, Any] = {
        "num_env_runners": num_env_runners,
        "num_envs_per_env_runner": envs_per_runner,
        "gym_env_vectorize_mode": "vector_entry_point",
        "num_cpus_per_env_runner": 1,
    }
    if hp.get("normalize_observations", True):
        runners["env_to_module_connector"] = _obs_filter
    return (
        config_class()
        .environment(env=ENV_NAME, env_config=dict(env_config))
        .env_runners(**runners)
        .training(**dict(hp.get("training", {})))
        .rl_module(model_config=DefaultModelConfig(**dict(hp.get("model", {}))))
        .callbacks(on_episode_end=_on_episode_end)
        .debugging(seed=seed)
    )


def held_out_returns(predict: Any, config: Any, episodes: int = 16, seed: int = EVAL_SEED) -> tuple[np.ndarray, np.ndarray]:
    """The undiscounted return and length of ``episodes`` episodes (env i seeded ``seed + i``,
    one episode each; the episodes SB3 runs evaluate on) under ``predict`` (observations →
    actions, deterministic)."""
    from finstab.vector import FinStabVectorEnv

    env = FinStabVectorEnv(episodes, config, autoreset_mode="disabled", info="episode")
    try:
        obs, _ = env.reset(seed=seed)
        ret = np.zeros(episodes)
        length = np.zeros(episodes, dtype=np.int64)
        done = np.zeros(episodes, bool)
        while not done.all():
            a = np.clip(np.asarray(predict(obs), dtype=np.float32).reshape(episodes, 2), -1.0, 1.0)
            obs, r, term, trunc, _ = env.step(a)
            ret += np.where(done, 0.0, r)
            length += ~done
            done |= term | trunc
        return ret, length
    finally:
        env.close()


class RLlibPolicy:
    """A policy saved by :func:`train` (``OUT/policy`` or ``OUT/best_policy``): its RLModule
    behind the observation filter's statistics, acting deterministically. Callable on a
    (num_envs, 11) float32 observation; ``predict`` has SB3's signature."""

    def __init__(self, path: str | Path) -> None:
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(path)
        if not is_policy_dir(path):
            raise ValueError(f"policy: {path} is not a policy directory of an RLlib run (no {POLICY_FILE})")
        #: ``policy.json``: algo, observation filter, the run's configuration.
        self.meta: dict[str, Any] = json.loads((path / POLICY_FILE).read_text())
        self.module = RLModule.from_checkpoint(str((path / "module").resolve()))
        self._stats: dict[str, Any] | None = self.meta.get("obs_filter")

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the module saw it in training (:func:`normalize` with the
        saved filter statistics)."""
        return normalize(obs, self._stats)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch

        x = self.normalize(obs)
        batch = x.reshape(-1, x.shape[-1])
        with torch.no_grad():
            out = self.module.forward_inference({"obs": torch.from_numpy(batch)})
            dist: Any = self.module.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
            if hasattr(dist, "low") and hasattr(dist, "high"):
                # SAC's squashed Gaussian: its to_deterministic() returns the mean before the
                # tanh; the deterministic action is the squashed mean, as in training.
                t = torch.tanh(dist.loc)
                a = np.asarray(((t + 1.0) / 2.0) * (dist.high - dist.low) + dist.low, dtype=np.float32)
            else:
                a = np.asarray(dist.to_deterministic().sample(), dtype=np.float32)
        actions: np.ndarray = np.clip(a, -1.0, 1.0).reshape(*x.shape[:-1], -1)
        return actions

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """SB3's ``predict``: (actions, None); always deterministic."""
        return self(observation), None


def is_policy_dir(path: str | Path) -> bool:
    """Whether ``path`` is a policy directory written by :func:`train`."""
    return (Path(path) / POLICY_FILE).is_file()


def _filter_state(algo: Any) -> dict[str, Any] | None:
    """The merged observation-filter statistics of the run (the local EnvRunner's copy,
    which RLlib syncs from all EnvRunners after every iteration), or None without one."""
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    pipeline = getattr(algo.env_runner, "_env_to_module", None)
    for c in getattr(pipeline, "connectors", []):
        if isinstance(c, MeanStdFilter):
            return filter_stats(c)
    return None


def filter_stats(connector: Any) -> dict[str, Any] | None:
    """The statistics of a ``MeanStdFilter`` connector as ``policy.json`` keeps them: mean
    (float64), std (float32, as the filter uses it; exact in JSON), clip and count; None
    before it has seen an observation."""
    if connector._filters is None:
        return None
    f = connector._filters[None]
    rs = f.running_stats
    return {"mean": np.asarray(rs.mean, np.float64).tolist(),
            "std": np.asarray(rs.std, np.float32).astype(np.float64).tolist(),
            "clip": f.clip, "count": int(rs.num_pushes)}


def normalize(obs: np.ndarray, stats: Mapping[str, Any] | None) -> np.ndarray:
    """``obs`` as RLlib's ``MeanStdFilter`` with ``stats`` (:func:`filter_stats`) and no
    update turns it, operation for operation and dtype for dtype: ``clip((obs − mean) / (std
    + 1e-6), ±clip)`` with the mean in float64 and the std in float32, cast to float32."""
    x = np.asarray(obs, dtype=np.float32)
    if stats is None:
        return x
    y = (x - np.asarray(stats["mean"], np.float64)) / (np.asarray(stats["std"], np.float32) + 1e-6)
    if stats.get("clip"):
        y = np.clip(y, -stats["clip"], stats["clip"])
    out: np.ndarray = y.astype(np.float32)
    return out


def _save_policy(algo: Any, path: Path, meta: dict[str, Any]) -> RLlibPolicy:
    """Writes the learner's current module and the filter statistics to ``path``."""
    import shutil

    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    # The local EnvRunner's module, with the learner's latest weights (synced again here so
    # that what is saved is what the learner holds).
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)
    algo.get_module().save_to_path(str((path / "module").resolve()))
    (path / POLICY_FILE).write_text(json.dumps({**meta, "obs_filter": _filter_state(algo)}, indent=1))
    return RLlibPolicy(path)


def _init_ray(address: str | None, num_env_runners: int, verbose: int) -> bool:
    """Starts a local Ray (loopback, no dashboard) or joins ``address`` ("auto" or
    HOST:PORT of a running cluster's head). Returns whether this call started Ray."""
    import ray

    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    kw: dict[str, Any] = {"log_to_driver": verbose > 0, "logging_level": "INFO" if verbose > 0 else "ERROR"}
    if address is None:
        # The EnvRunners ask one logical CPU each; a local run may have more runners than cores.
        ray.init(num_cpus=max(os.cpu_count() or 1, num_env_runners), include_dashboard=False,
                 _node_ip_address="127.0.0.1", **kw)
    else:
        _check_reachable(address)
        try:
            ray.init(address=address, **kw)
        except ConnectionError as e:
            raise ConnectionError(f"address: cannot join the Ray cluster at {address!r} ({e})") from e
    return True


#: Seconds :func:`train` waits for the TCP port of a cluster's head before giving up
#: (Ray itself would retry for minutes).
CONNECT_TIMEOUT_S = 10.0


def _check_reachable(address: str) -> None:
    """Refuses, within :data:`CONNECT_TIMEOUT_S`, a HOST:PORT address whose port does not
    accept connections ("auto" is left to Ray, which fails at once without a cluster)."""
    if address == "auto" or address.startswith("ray://"):
        return
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"address: {address!r} is not 'auto' or HOST:PORT (the head's GCS port, 6379 by default)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ConnectionError(f"address: nothing accepts connections at {address} within {CONNECT_TIMEOUT_S:g} s "
                              f"(is `ray start --head` running there, and the port open?): {e}") from e


def train(
    algo: str,
    timesteps: int | None,
    config: Any,
    out: str | Path,
    seed: int = 0,
    constraint: str | None = None,
    num_env_runners: int | None = None,
    envs_per_runner: int | None = None,
    address: str | None = None,
    eval_episodes: int = 16,
    evaluations: int = 20,
    overrides: Mapping[str, Any] | None = None,
    checkpoint: bool = True,
    verbose: int = 0,
) -> dict[str, Any]:
    """Trains ``algo`` (``ppo`` or ``sac``) with RLlib and writes ``run.json``,
    ``evaluations.npz``, ``policy/``, ``best_policy/`` and ``checkpoint/`` to ``out``.

    ``num_env_runners`` EnvRunners (default: the hyperparameter file's; 0 = sample in the
    driver) each step ``envs_per_runner`` envs of ``config`` in one native
    :class:`~finstab.vector.FinStabVectorEnv`; ``address`` joins a running Ray cluster ("auto"
    or HOST:PORT), else a local Ray is started on loopback. ``evaluations`` times during the
    run (and at its end) the policy is evaluated deterministically on the ``eval_episodes``
    held-out episodes of the SB3 runs (seeds ``EVAL_SEED + i``). ``overrides`` replace keys of
    the hyperparameter file's ``training`` section (RLlib's names). The run ends at the first
    iteration boundary at or after ``timesteps`` env steps (PPO: whole train batches).
    Raises ``ValueError`` for a bad argument (naming it) and ``ConnectionError`` for a
    cluster that cannot be reached (within :data:`CONNECT_TIMEOUT_S`)."""
    import ray

    hp = hyperparams(algo)
    training = dict(hp.get("training", {}))
    for k, v in (overrides or {}).items():
        training[k] = v
    hp["training"] = training
    k_runners = int(hp["num_env_runners"] if num_env_runners is None else num_env_runners)
    n_envs = int(hp["num_envs_per_env_runner"] if envs_per_runner is None else envs_per_runner)
    if k_runners < 0:
        raise ValueError(f"num_env_runners: {k_runners} is negative")
    if n_envs < 1:
        raise ValueError(f"envs_per_runner: {n_envs} must be at least 1")
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes: {eval_episodes} must be at least 1")
    total = int(timesteps if timesteps is not None else hp["n_timesteps"])
    if total < 1:
        raise ValueError(f"timesteps: {total} must be at least 1")
    if seed < 0 or seed + (k_runners + 1) * n_envs > EVAL_SEED:
        raise ValueError(f"seed: {seed} with {k_runners} EnvRunners x {n_envs} envs reaches the held-out evaluation "
                         f"seeds (the training seeds run to seed + (K+1)·N - 1 and must stay below {EVAL_SEED})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = ResolvedConfig.of(config, constraint)  # once; Ray gets its dict (another process re-reads it)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    from ray.tune.registry import register_env

    started = _init_ray(address, k_runners, verbose)
    try:
        register_env(ENV_NAME, env_creator)
        algo_cfg = build_config(algo, hp, {"config": cfg.to_dict(), "seed": seed}, seed, k_runners, n_envs)
        trainer = algo_cfg.build_algo()
        try:
            _set_log_std(trainer, hp.get("log_std_init"))
            return _loop(trainer, algo, hp, cfg, out, seed, total, k_runners, n_envs, eval_episodes, evaluations,
                         checkpoint, verbose)
        finally:
            trainer.stop()
    finally:
        if started:
            ray.shutdown()


def _log_std_setter(value: float) -> Any:
    """A function for ``LearnerGroup.foreach_learner`` that sets the policy's free log std."""

    def fill(learner: Any) -> bool:
        import torch

        params = dict(learner.module["default_policy"].named_parameters())
        if "pi.log_std" not in params:
            return False
        with torch.no_grad():
            params["pi.log_std"].fill_(value)
        return True

    return fill


def _set_log_std(trainer: Any, value: float | None) -> None:
    """Sets the free log std of the policy (PPO's Gaussian) to ``value`` on every learner and
    sends the weights to the EnvRunners."""
    if value is None:
        return
    done = trainer.learner_group.foreach_learner(_log_std_setter(float(value)))
    if not all(getattr(r, "get", lambda r=r: r)() for r in done):
        raise ValueError("hyperparams: log_std_init needs the model's free log std (model: free_log_std: true)")
    trainer.env_runner_group.sync_weights(from_worker_or_learner_group=trainer.learner_group, inference_only=True)


def _loop(trainer: Any, algo: str, hp: dict[str, Any], cfg: ResolvedConfig, out: Path, seed: int, total: int,
          k_runners: int, n_envs: int, eval_episodes: int, evaluations: int, checkpoint: bool,
          verbose: int) -> dict[str, Any]:
    """The training iterations with their held-out evaluations; writes the run's files."""
    import ray

    meta = {"backend": "rllib", "algo": algo, "config": cfg.to_dict(), "seed": seed}
    # Evaluations after the iterations that cross each 1/evaluations of the budget, and at the end.
    eval_every = max(1, total // max(1, evaluations))
    next_eval = eval_every
    steps_hist: list[int] = []
    results: list[list[float]] = []
    lengths: list[list[int]] = []
    best = -math.inf
    iters: list[dict[str, Any]] = []
    sampled = 0
    t0 = time.perf_counter()
    it = 0
    stalled = 0
    while sampled < total:
        ti = time.perf_counter()
        r = trainer.train()
        it += 1
        wall_i = time.perf_counter() - ti
        before = sampled
        runners_r = r.get("env_runners", {})
        sampled = int(runners_r.get("num_env_steps_sampled_lifetime", sampled) or sampled)
        stalled = stalled + 1 if sampled <= before else 0
        if stalled >= 10:
            raise RuntimeError(f"RLlib reported no new env steps in 10 iterations (at {sampled}): "
                               "are the EnvRunners alive?")
        # finstab's episode statistics (see _on_episode_end): nested or flat, by RLlib version.
        nested = runners_r.get("finstab") if isinstance(runners_r.get("finstab"), Mapping) else {}
        flat = {k.split("/", 1)[1]: v for k, v in runners_r.items() if isinstance(k, str) and k.startswith("finstab/")}
        # (None in iterations in which no episode ended)
        fin = {k: _num(v) for k, v in {**nested, **flat}.items() if isinstance(v, (int, float))}
        iters.append({"iteration": it, "env_steps": sampled, "wall_s": wall_i,
                      "episode_return_mean": _num(runners_r.get("episode_return_mean")), **fin})
        if sampled >= next_eval or sampled >= total:
            while next_eval <= sampled:
                next_eval += eval_every
            pol = _save_policy(trainer, out / "policy", meta)
            ret, length = held_out_returns(pol, cfg, eval_episodes)
            steps_hist.append(sampled)
            results.append(ret.tolist())
            lengths.append(length.tolist())
            if ret.mean() > best:
                best = float(ret.mean())
                _save_policy(trainer, out / "best_policy", meta)
            np.savez(out / "evaluations.npz", timesteps=np.array(steps_hist), results=np.array(results),
                     ep_lengths=np.array(lengths))
            if verbose:
                print(f"iteration {it}: {sampled} env steps, held-out mean return {ret.mean():.1f}", flush=True)
    wall = time.perf_counter() - t0
    if k_runners > 0:
        runners = trainer.env_runner_group.foreach_env_runner(_runner_report, local_env_runner=False)
    else:
        runners = [_runner_report(trainer.env_runner)]
    if checkpoint:
        trainer.save_to_path(str((out / "checkpoint").resolve()))
    sample_s = sum(x["step_s"] for x in runners)
    info = {
        **meta,
        "timesteps": sampled,
        "wall_s": wall,
        "iterations": it,
        "num_env_runners": k_runners,
        "envs_per_runner": n_envs,
        "n_envs": n_envs * max(1, k_runners),
        "vectorize_mode": "vector_entry_point",
        "env_class": "finstab.vector.FinStabVectorEnv",
        "hyperparams": hp,
        "normalize": bool(hp.get("normalize_observations", True)),
        "ray_version": ray.__version__,
        "env_runners": runners,
        "env_steps_per_s": sampled / wall if wall > 0 else float("nan"),
        # Seconds inside the env's step, per runner, over the run's wall time (runners sample
        # in parallel: the mean over runners).
        "env_share": (sample_s / max(1, len(runners))) / wall if wall > 0 else float("nan"),
        "iteration_log": iters,
        "eval_timesteps": steps_hist,
        "eval_mean_return": [float(np.mean(x)) for x in results],
    }
    (out / "run.json").write_text(json.dumps(info, indent=1))
    return info


def _num(x: Any) -> float | None:
    """A float, or None for a missing or non-finite metric."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None
