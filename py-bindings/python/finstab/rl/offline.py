"""Offline RL from a finstab Minari dataset with d3rlpy (``python -m finstab offline``).

A ship's first learned stabiliser is trained from the logs of the controller it replaces:
the dataset of :func:`finstab.dataset.create` (its ``finstab`` metadata gives the
configuration) is turned into a d3rlpy ``MDPDataset`` (:func:`finstab.dataset.to_arrays`:
one episode after another, truncation as a timeout, termination as a terminal) and one of
d3rlpy's algorithms learns a policy from it, without touching the env:

- ``bc``: behaviour cloning (deterministic, mean-squared error): the controller's own policy
  as well as a network fits it, the baseline every offline learner is measured against;
- ``td3+bc``: TD3 with a behaviour-cloning term (Fujimoto and Gu, 2021; ``alpha`` 2.5);
- ``iql``: implicit Q-learning (Kostrikov, Nair and Levine, 2022; expectile 0.7,
  temperature 3);
- ``cql``: conservative Q-learning on SAC (Kumar et al., 2020).

Observations are standardised (d3rlpy's ``StandardObservationScaler``, fitted on the
dataset). The result is ``OUT/policy.d3`` (d3rlpy's ``save``, reloaded with
``d3rlpy.load_learnable``) with ``OUT/run.json`` beside it (the dataset, its
configuration, the algorithm and its hyperparameters, the wall time), and d3rlpy's logs in
``OUT/logs``. ``python -m finstab evaluate OUT/policy.d3`` evaluates it on the held-out
episodes, beside rbf-coop and the bound, as any other policy.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ALGOS", "load_dataset", "train_offline"]

#: The offline algorithms (d3rlpy's): behaviour cloning, TD3+BC, IQL and CQL.
ALGOS = ("bc", "td3+bc", "iql", "cql")


def _d3rlpy() -> Any:
    try:
        import d3rlpy
    except ImportError:
        raise ImportError("finstab offline needs d3rlpy: pip install 'finstab[offline]'") from None
    return d3rlpy


def load_dataset(dataset: str, root: str | Path | None = None) -> Any:
    """The local Minari dataset ``dataset`` (an id; ``root``: Minari's dataset root, default
    ``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``), or a ValueError naming it. Never
    downloads."""
    from finstab.dataset import _datasets_root, _minari

    minari = _minari()
    with _datasets_root(root):
        local = minari.list_local_datasets()
        if dataset not in local:
            known = ", ".join(sorted(local)) or "none"
            raise ValueError(f"dataset: {dataset!r} is not a local Minari dataset (local: {known}); build it with "
                             f"`python -m finstab dataset`")
        return minari.load_dataset(dataset)


def _algo(d3rlpy: Any, algo: str, batch_size: int, gamma: float, learning_rate: float | None) -> Any:
    from d3rlpy.preprocessing import StandardObservationScaler

    scaler = StandardObservationScaler()
    common = {"batch_size": batch_size, "observation_scaler": scaler}
    a = d3rlpy.algos
    if algo == "bc":
        return a.BCConfig(**common, **({"learning_rate": learning_rate} if learning_rate else {}))
    lr = {"actor_learning_rate": learning_rate, "critic_learning_rate": learning_rate} if learning_rate else {}
    if algo == "td3+bc":
        return a.TD3PlusBCConfig(**common, gamma=gamma, **lr)
    if algo == "iql":
        return a.IQLConfig(**common, gamma=gamma, **lr)
    return a.CQLConfig(**common, gamma=gamma, **lr)


def train_offline(
    dataset: str,
    out: str | Path,
    algo: str = "iql",
    steps: int = 100_000,
    seed: int = 0,
    batch_size: int = 256,
    gamma: float = 0.99,
    learning_rate: float | None = None,
    action: str = "actions",
    observation: str = "dataset",
    root: str | Path | None = None,
    verbose: int = 1,
) -> dict[str, Any]:
    """Trains ``algo`` (one of :data:`ALGOS`) for ``steps`` gradient steps on the local
    Minari dataset ``dataset`` and writes ``policy.d3`` and ``run.json`` to ``out`` (see
    the module docs). ``action``: the dataset's ``actions`` (what the behaviour policy sent)
    or ``shielded_action`` (the command after the shield). ``observation``: ``"dataset"``
    (the recorded observation) or ``"plain"`` (its first :data:`finstab._core.OBS_DIM`
    entries: a dataset recorded with a wave preview or a history, learned without them; the
    run's configuration then has neither). ``learning_rate`` None: d3rlpy's default. One
    torch thread (a small network). Returns the run's record."""
    if algo not in ALGOS:
        raise ValueError(f"algo: {algo!r} is not one of {', '.join(ALGOS)}")
    if steps < 1 or batch_size < 1:
        raise ValueError(f"steps, batch_size: must be ≥ 1, got {steps}, {batch_size}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma: must be in [0, 1], got {gamma}")
    if observation not in ("dataset", "plain"):
        raise ValueError(f"observation: {observation!r} is not 'dataset' or 'plain'")
    if action not in ("actions", "shielded_action", "behaviour_action"):
        raise ValueError(f"action: {action!r} is not 'actions', 'shielded_action' or 'behaviour_action'")
    ds = load_dataset(dataset, root)
    meta = ds.storage.metadata.get("finstab")
    if not isinstance(meta, dict) or "config" not in meta:
        raise ValueError(f"dataset: {dataset!r} has no finstab metadata (not written by `finstab dataset`)")
    d3rlpy = _d3rlpy()
    import torch

    from finstab.dataset import to_arrays

    torch.set_num_threads(1)  # a small network: one thread is fastest
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arr = to_arrays(ds, action)
    config = meta["config"]
    if observation == "plain":
        from finstab import _core
        from finstab._config import base_config
        from finstab.policies import SENSOR_KEYS

        arr["observations"] = np.ascontiguousarray(arr["observations"][:, : _core.OBS_DIM])
        default = base_config(None)["observation"]
        config = base_config(config)
        config["observation"].update({k: default[k] for k in SENSOR_KEYS})
    mdp = d3rlpy.dataset.MDPDataset(
        observations=arr["observations"], actions=arr["actions"], rewards=arr["rewards"].astype(np.float32),
        terminals=arr["terminals"].astype(np.float32), timeouts=arr["timeouts"].astype(np.float32),
        action_space=d3rlpy.ActionSpace.CONTINUOUS,
    )
    d3rlpy.seed(seed)
    learner = _algo(d3rlpy, algo, batch_size, gamma, learning_rate).create(device="cpu:0")
    start = time.perf_counter()
    learner.fit(
        mdp, n_steps=steps, n_steps_per_epoch=min(steps, 10_000), experiment_name=algo.replace("+", "_"),
        with_timestamp=False, logger_adapter=d3rlpy.logging.FileAdapterFactory(root_dir=str(out / "logs")),
        show_progress=verbose > 0, save_interval=10**9,
    )
    seconds = time.perf_counter() - start
    learner.save(str(out / "policy.d3"))
    run = {
        "algo": f"d3rlpy-{algo}",
        "dataset": dataset,
        "dataset_episodes": int(ds.total_episodes),
        "dataset_steps": int(ds.total_steps),
        "behaviour": [p["name"] for p in meta.get("policies", [])],
        "action": action,
        "observation": observation,
        "steps": steps,
        "batch_size": batch_size,
        "gamma": gamma,
        "learning_rate": learning_rate,
        "seed": seed,
        "seconds": round(seconds, 1),
        "d3rlpy": d3rlpy.__version__,
        "config": config,
    }
    (out / "run.json").write_text(json.dumps(run, indent=2) + "\n")
    if verbose:
        print(f"offline {algo}: {steps} steps on {dataset} in {seconds:.0f} s -> {out / 'policy.d3'}")
    return run
