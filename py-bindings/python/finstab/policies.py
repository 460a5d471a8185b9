"""Policies by name: the built-in reference controllers (``rbf-coop``, ``pid``, ``passive``
…, see :func:`finstab.baselines.make_policy`), saved stable-baselines3 models (the path
of a ``.zip``, with the ``vecnormalize.pkl`` beside it applied, or a checkpoint of ``train``
with the statistics saved with it) and policies of RLlib runs (a
``policy/`` or ``best_policy/`` directory of ``train --backend rllib``, see
:class:`finstab.rl.rllib.RLlibPolicy`) and offline-RL policies (a d3rlpy ``.d3`` of
``finstab offline``, see :mod:`finstab.rl.offline`), behind one function from observations
to actions."""

from __future__ import annotations

import json
import re
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from finstab._config import SETTINGS
from finstab.baselines import POLICIES, SEEDED, make_policy

__all__ = ["ALGOS", "POLICIES", "SEEDED", "SENSOR_KEYS", "Predict", "algo_class", "check_model_zip", "check_policy",
           "d3rlpy_predictor", "is_d3rlpy_policy", "is_rllib_policy", "load_model", "model_files", "model_predictor", "policy_config", "policy_label", "predictor",
           "read_run"]

# A checkpoint of `train` (SB3's CheckpointCallback): OUT/checkpoints/PREFIX_N_steps.zip.
_CHECKPOINT = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip$")


def model_files(path: str | Path) -> tuple[Path | None, Path | None]:
    """The ``VecNormalize`` statistics and the ``run.json`` of a saved SB3 model (None where
    there is none): beside it for ``model.zip`` and ``best_model.zip``; for a checkpoint of
    ``train`` (``OUT/checkpoints/PREFIX_N_steps.zip``), the statistics saved with it
    (``PREFIX_vecnormalize_N_steps.pkl``) and ``OUT/run.json`` (written when the run ends)."""
    path = Path(path)
    m = _CHECKPOINT.match(path.name)
    if m:
        vn = path.with_name(f"{m['prefix']}_vecnormalize_{m['steps']}_steps.pkl")
        run = (path.parent.parent if path.parent.name == "checkpoints" else path.parent) / "run.json"
    else:
        vn, run = path.with_name("vecnormalize.pkl"), path.with_name("run.json")
    return (vn if vn.is_file() else None), (run if run.is_file() else None)


def check_model_zip(path: str | Path) -> Path:
    """``path`` as a Path if it is a saved SB3 model: an existing file, a zip archive with
    SB3's ``data`` entry (JSON); else a ValueError naming the file (``x.zip: no such file``,
    ``x.zip: not a file``, ``x.zip: not a valid SB3 model zip (...)``). Checked before SB3's
    ``load``, which tries ``x.zip.zip`` for a missing ``x.zip`` and names that."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: no such file")
    if not path.is_file():
        raise ValueError(f"{path}: not a file")
    try:
        with zipfile.ZipFile(path) as archive:
            if "data" not in archive.namelist():
                raise ValueError(f"{path}: not a valid SB3 model zip (no 'data' entry)")
            json.loads(archive.read("data"))
    except (zipfile.BadZipFile, UnicodeDecodeError, json.JSONDecodeError, RuntimeError, NotImplementedError) as e:
        raise ValueError(f"{path}: not a valid SB3 model zip ({e})") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror or e})") from None
    return path


def read_run(run_file: Path) -> dict[str, Any]:
    """The ``run.json`` of a run as a dict, or a ValueError naming the file."""
    try:
        run = json.loads(run_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{run_file}: not a readable run record ({e})") from None
    if not isinstance(run, dict):
        raise ValueError(f"{run_file}: not a run record (a JSON object)")
    return run

#: The ``observation`` keys that shape the observation (the sensors): a trained policy's env
#: must have its training values. Declared in Rust (``x-shapes-observation`` on the field,
#: ``_config.SETTINGS``).
SENSOR_KEYS = tuple(
    path.split(".", 1)[1]
    for path, s in SETTINGS.items()
    if s["shapes_observation"] and path.startswith("observation.")
)

#: The SB3 algorithms ``train`` offers and saved models are loaded as (``ppo_lstm``:
#: sb3-contrib's ``RecurrentPPO``, under RL Baselines3 Zoo's name).
ALGOS = ("ppo", "sac", "td3", "ppo_lstm")

#: A function from a (num_envs, obs_dim) float32 observation (obs_dim = 11 without sensors) to a (num_envs, 2) action.
Predict = Callable[[np.ndarray], np.ndarray]


def algo_class(algo: str) -> Any:
    """The SB3 class of ``algo`` (one of :data:`ALGOS`; ``ppo_lstm`` is sb3-contrib's
    ``RecurrentPPO``)."""
    if algo not in ALGOS:
        raise ValueError(f"algo: {algo!r} is not one of {', '.join(ALGOS)}")
    if algo == "ppo_lstm":
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO
    from stable_baselines3 import PPO, SAC, TD3

    classes: dict[str, Any] = {"ppo": PPO, "sac": SAC, "td3": TD3}
    return classes[algo]


def model_predictor(model: Any, normalize: Callable[[Any], Any] | None = None) -> Predict:
    """The deterministic :data:`Predict` of a loaded SB3 model, behind ``normalize`` (a
    ``VecNormalize``'s ``normalize_obs``) if given. A recurrent model (``RecurrentPPO``)
    carries its LSTM state from call to call, starting fresh at the first call: feed it one
    episode per env from its start, in order (as the reference policies)."""
    norm: Callable[[Any], Any] = normalize if normalize is not None else (lambda obs: obs)
    if not _is_recurrent(model):
        return lambda obs: np.asarray(model.predict(norm(obs), deterministic=True)[0])
    memory: dict[str, Any] = {"state": None, "start": None}

    def predict(obs: np.ndarray) -> np.ndarray:
        n = np.asarray(obs).shape[0]
        start = memory["start"] if memory["start"] is not None else np.ones(n, bool)
        action, memory["state"] = model.predict(
            norm(obs), state=memory["state"], episode_start=start, deterministic=True
        )
        memory["start"] = np.zeros(n, bool)
        return np.asarray(action)

    return predict


def _is_recurrent(model: Any) -> bool:
    """Whether a loaded model keeps a recurrent state (sb3-contrib's ``RecurrentPPO``)."""
    return hasattr(model.policy, "lstm_actor")


def load_model(path: str | Path) -> tuple[Any, Path | None, dict[str, Any]]:
    """A saved model (``model.zip``, ``best_model.zip`` or a checkpoint), the path of its
    ``VecNormalize`` statistics (or None) and its ``run.json`` (or {}): see
    :func:`model_files`."""
    path = check_model_zip(path)
    vn, run_file = model_files(path)
    run = read_run(run_file) if run_file is not None else {}
    algo = run.get("algo")
    classes = [algo] if algo else list(ALGOS)
    last: Exception | None = None
    for a in classes:
        try:
            model = algo_class(a).load(path, device="cpu")
            break
        except Exception as e:  # noqa: BLE001 - try the next class
            last = e
    else:
        raise ValueError(f"policy: cannot load {path} as a PPO, SAC, TD3 or RecurrentPPO model ({last})")
    return model, vn, run


def d3rlpy_predictor(path: str | Path) -> Predict:
    """The :data:`Predict` of a saved d3rlpy policy (``d3rlpy.load_learnable``, on the CPU,
    one torch thread): its greedy action, float32."""
    try:
        import d3rlpy
        import torch
    except ImportError:
        raise ImportError(f"policy: {path} is a d3rlpy policy; pip install 'finstab[offline]'") from None
    torch.set_num_threads(1)
    learner = d3rlpy.load_learnable(str(path), device="cpu:0")
    return lambda obs: np.asarray(learner.predict(np.ascontiguousarray(obs, dtype=np.float32)), np.float32)


def is_rllib_policy(name: str) -> bool:
    """Whether ``name`` is the policy directory of an RLlib run
    (:func:`finstab.rl.rllib.is_policy_dir`)."""
    from finstab.rl.rllib import is_policy_dir  # here: finstab.rl imports this module

    return name not in POLICIES and name not in SEEDED and is_policy_dir(name)


def is_d3rlpy_policy(name: str) -> bool:
    """Whether ``name`` names a d3rlpy policy (a ``.d3`` file of ``finstab offline``)."""
    return name.endswith(".d3")


def check_policy(name: str, what: str = "policy") -> None:
    """A ValueError starting with ``what`` (the argument's name) unless ``name`` is a
    policy :func:`predictor` takes: a built-in name, an RLlib policy directory or a saved
    SB3 model (:func:`check_model_zip`, and its ``run.json`` if there is one, readable).
    Quick: nothing is loaded."""
    if name in POLICIES or name in SEEDED or is_rllib_policy(name):
        return
    if is_d3rlpy_policy(name):
        if not Path(name).is_file():
            raise ValueError(f"{what}: {name}: no such file")
        beside = Path(name).with_name("run.json")
        if beside.is_file():
            try:
                read_run(beside)
            except ValueError as e:
                raise ValueError(f"{what}: {e}") from None
        return
    if not name.endswith(".zip"):
        hint = ""
        if (Path(name) / "model.zip").is_file():
            hint = f"; did you mean {Path(name) / 'model.zip'}?"
        elif (Path(name) / "policy").is_dir():
            hint = f"; did you mean {Path(name) / 'policy'}?"
        raise ValueError(f"{what}: {name!r} is neither one of {', '.join(POLICIES + SEEDED)}, a model .zip, a "
                         f"d3rlpy .d3 nor an RLlib policy directory (OUT/policy of `train --backend rllib`){hint}")
    try:
        run_file = model_files(check_model_zip(name))[1]
        if run_file is not None:
            read_run(run_file)
    except ValueError as e:
        raise ValueError(f"{what}: {e}") from None


def policy_label(name: str) -> str:
    """A short label: the name, or ``dir/file.zip`` for a model, ``run/policy`` for an RLlib
    policy directory."""
    p = Path(name)
    return f"{p.parent.name}/{p.name}" if p.suffix in (".zip", ".d3") or is_rllib_policy(name) else name


def policy_config(name: str, config: Any) -> Any:
    """The configuration to run policy ``name`` on: ``config`` with the sensor keys
    (:data:`SENSOR_KEYS`) and the ``residual`` section of the run a trained policy comes from
    (its ``run.json``: beside an SB3 model or above its ``checkpoints/``, or above an RLlib
    ``policy/`` directory), so that
    its observation has the shape it was trained on and its action the meaning; ``config``
    itself for the reference policies and for runs with neither."""
    if name in POLICIES or name in SEEDED:
        return config
    if name.endswith(".zip"):
        run_file = model_files(name)[1]
    else:  # beside a d3rlpy policy, above an RLlib policy directory
        run_file = Path(name).with_name("run.json") if is_d3rlpy_policy(name) else Path(name).parent / "run.json"
    if run_file is None or not run_file.is_file():
        return config
    from finstab._config import base_config

    trained = read_run(run_file).get("config", {})
    default = base_config(None)
    seen = trained.get("observation", {})
    sensors = {k: seen[k] for k in SENSOR_KEYS if k in seen and seen[k] != default["observation"][k]}
    residual = trained.get("residual", default["residual"])
    if not sensors and residual == default["residual"]:
        return config
    out = base_config(config)
    out["observation"].update(sensors)
    out["residual"] = dict(residual)
    return out


def predictor(name: str, config: Any, num_envs: int = 1, seed: int | None = None) -> Predict:
    """A function from a (num_envs, obs_dim) float32 observation to a (num_envs, 2) action for
    policy ``name`` (a reference-policy name, an SB3 model path, with its ``VecNormalize``
    statistics if saved beside it, or an RLlib run's policy directory, behind its
    observation filter) on ``config``. Reference policies keep per-env state: feed it the
    observations of one episode per env, in order. ``bound`` and ``mpc``
    (:class:`~finstab.baselines.BoundPolicy`, :class:`~finstab.baselines.MpcPolicy`) need the
    ``seed`` the envs are reset with (env i: ``seed + i``): they play those episodes."""
    if name in SEEDED:
        if seed is None:
            raise ValueError(f"seed: the {name} plays seeded episodes; give the seed the envs are reset with")
        seeded = make_policy(name, num_envs, config, seed=seed)
        return lambda obs: np.asarray(seeded.predict(obs)[0])
    if name in POLICIES:
        pol = make_policy(name, num_envs, config)
        return lambda obs: np.asarray(pol.predict(obs)[0])
    if is_rllib_policy(name):
        from finstab.rl.rllib import RLlibPolicy

        return RLlibPolicy(name)
    check_policy(name)
    if is_d3rlpy_policy(name):
        return d3rlpy_predictor(name)
    model, vn_path, _ = load_model(name)
    if vn_path is None:
        return model_predictor(model)
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab.sb3 import FinStabVecEnv

    vn = VecNormalize.load(str(vn_path), FinStabVecEnv(num_envs, policy_config(name, config)))
    vn.training = False
    return model_predictor(model, vn.normalize_obs)
