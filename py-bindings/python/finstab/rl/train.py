"""Training stable-baselines3 agents on finstab (``python -m finstab train``).

SB3 (PPO, SAC, TD3, or sb3-contrib's RecurrentPPO as ``ppo_lstm``) on :class:`finstab.sb3.FinStabVecEnv` with ``VecNormalize`` (saved with
the model), an evaluation on held-out seeds (the same episodes at every evaluation) that keeps
the best model, TensorBoard logs, SB3's progress bar and checkpoints. Hyperparameters:
``finstab/data/hyperparams/{ppo,sac,td3,ppo_lstm}.yml`` (RL Baselines3 Zoo's format).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from finstab._config import ResolvedConfig
from finstab.policies import ALGOS, algo_class
from finstab.rl.grid import EVAL_SEED

__all__ = ["ENV_ID", "EXTRA", "SCHEDULED", "check_overrides", "check_trained_agent", "hyperparams", "hyperparams_file",
           "schedules", "train"]


#: The env id under which the hyperparameter files hold their entry (RL Zoo's format).
ENV_ID = "finstab/FinStab-v0"


def hyperparams_file(algo: str) -> Path:
    """The hyperparameter file of ``algo`` (``finstab/data/hyperparams/{algo}.yml``, in RL
    Baselines3 Zoo's format: ``python -m rl_zoo3.train --algo ALGO --env finstab/FinStab-v0
    --gym-packages finstab -conf FILE`` reads it as it is)."""
    if algo not in ALGOS:
        raise ValueError(f"algo: {algo!r} is not one of {', '.join(ALGOS)}")
    return Path(__file__).parents[1] / "data" / "hyperparams" / f"{algo}.yml"


def hyperparams(algo: str) -> dict[str, Any]:
    """The hyperparameters of ``algo`` (its entry for ``finstab/FinStab-v0`` in
    :func:`hyperparams_file`)."""
    import yaml

    data = yaml.safe_load(hyperparams_file(algo).read_text())
    return dict(data[ENV_ID])


#: The hyperparameters that may be RL Baselines3 Zoo's linear schedules, ``"lin_<value>"``.
SCHEDULED = ("learning_rate", "clip_range", "clip_range_vf")


def schedules(hp: dict[str, Any]) -> dict[str, Any]:
    """``hp`` with RL Baselines3 Zoo's schedules made functions: ``"lin_<value>"`` for
    :data:`SCHEDULED` keys decays linearly from ``value`` at the start to 0 at the end of
    training (SB3's ``progress_remaining`` × value), as ``rl_zoo3.train`` reads the same
    file."""
    out = dict(hp)
    for key in SCHEDULED:
        v = out.get(key)
        if isinstance(v, str):
            if not v.startswith("lin_"):
                raise ValueError(f"hyperparams: {key} {v!r} is neither a number nor 'lin_<value>'")
            try:
                start = float(v[len("lin_"):])
            except ValueError:
                raise ValueError(f"hyperparams: {key} {v!r}: 'lin_' must be followed by a number") from None

            def linear(progress_remaining: float, start: float = start) -> float:
                return progress_remaining * start

            out[key] = linear
    return out


_OFF_POLICY = ("learning_starts", "train_freq", "gradient_steps", "n_steps", "batch_size")
#: Per algorithm, the hyperparameters that may be overridden though its file leaves them at SB3's defaults.
EXTRA: dict[str, tuple[str, ...]] = {"ppo": ("n_steps", "batch_size"), "ppo_lstm": ("n_steps", "batch_size"),
                                     "sac": _OFF_POLICY, "td3": _OFF_POLICY}
#: Hyperparameters that count something (at least 1).
_COUNTS = ("n_envs", "n_timesteps", "n_steps", "batch_size", "n_epochs", "buffer_size", "train_freq")


def _policy_kwargs(text: str) -> dict[str, Any]:
    """RL Zoo's ``policy_kwargs`` string (``"dict(net_arch=[64, 64])"``) as a dict."""
    try:
        value = eval(text, {"dict": dict})  # RL-Zoo convention
    except Exception as e:  # noqa: BLE001 - whatever the user's expression raises
        raise ValueError(f"policy_kwargs {text!r} is not a dict(...) expression ({type(e).__name__}: {e})") from None
    if not isinstance(value, dict):
        raise ValueError(f"policy_kwargs {text!r} is not a dict(...) expression")
    return value


def _integral(v: Any) -> bool:
    """Whether ``v`` is an integer (an int, or a float with an integer value; not a bool)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    return isinstance(v, int) or (math.isfinite(v) and v == int(v))


def check_overrides(algo: str, overrides: dict[str, Any], what: str = "hyperparams") -> dict[str, Any]:
    """``overrides`` of ``algo``'s hyperparameters, checked (integer values written as floats,
    ``1.0e+6``, made ints), or a ValueError starting with ``what``: every key a
    hyperparameter of the file (or of :data:`EXTRA` ``[algo]``), every value of the file's type (counts
    positive integers, other integers integers, floats finite numbers or ``lin_<value>`` for
    :data:`SCHEDULED`, flags booleans), ``policy_kwargs`` a ``dict(...)`` string or a dict,
    ``noise_type`` ``normal``. Quick: nothing is built."""
    from finstab import _core

    hp = hyperparams(algo)
    out = dict(overrides)
    for k, v in overrides.items():
        if k not in hp and k not in EXTRA[algo]:
            raise ValueError(f"{what}: {k!r} is not a hyperparameter of {algo} ({', '.join(hp)})")
        default = hp.get(k, 0)
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        hint = ""
        if isinstance(v, str):
            try:
                float(v)
                hint = f" (YAML reads {v} as text: write it with a decimal point, e.g. 1.0e-3)"
            except ValueError:
                pass
        if k in _COUNTS or (isinstance(default, int) and not isinstance(default, bool)):
            if not _integral(v) or (k in _COUNTS and v < 1):
                kind = "a positive integer" if k in _COUNTS else "an integer"
                raise ValueError(f"{what}: {k}: {v!r} is not {kind}{hint}")
            if k == "n_envs" and v > _core.MAX_ENVS:
                raise ValueError(f"{what}: n_envs: {v} is above the maximum, {_core.MAX_ENVS}")
            out[k] = int(v)
        elif k == "policy_kwargs":
            if isinstance(v, str):
                try:
                    _policy_kwargs(v)
                except ValueError as e:
                    raise ValueError(f"{what}: {e}") from None
            elif not isinstance(v, dict):
                raise ValueError(f"{what}: policy_kwargs: {v!r} is neither a dict nor a dict(...) string")
        elif k == "noise_type":
            if str(v).strip() != "normal":
                raise ValueError(f"{what}: noise_type {v!r} is not supported (only 'normal')")
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                raise ValueError(f"{what}: {k}: {v!r} is not a boolean (true or false)")
        elif isinstance(default, float):
            if k in SCHEDULED and isinstance(v, str) and not hint:
                try:
                    schedules({k: v})
                except ValueError as e:
                    raise ValueError(f"{what}: {str(e).removeprefix('hyperparams: ')}") from None
            elif not number or not math.isfinite(v):
                raise ValueError(f"{what}: {k}: {v!r} is not a finite number{hint}"
                                 + (" or 'lin_<value>'" if k in SCHEDULED and not hint else ""))
        elif isinstance(default, str) and not isinstance(v, str):
            raise ValueError(f"{what}: {k}: {v!r} is not a string")
    return out


def check_trained_agent(trained_agent: str | Path, algo: str, overrides: dict[str, Any] | None = None,
                        what: str = "trained_agent") -> tuple[Path, Path | None]:
    """The saved model to continue as ``algo`` (``train``'s ``trained_agent``) and its
    ``VecNormalize`` statistics (None where there are none), or a ValueError starting with
    ``what``: a file that is not a valid SB3 model zip, a model of another algorithm (by its
    ``run.json``), no statistics where the hyperparameters (with ``overrides``) normalise.
    Quick: the model is not loaded."""
    from finstab.policies import check_model_zip, model_files, read_run

    src = Path(trained_agent)
    try:
        if src.suffix != ".zip":
            raise ValueError(f"{src} is not a saved model (.zip)")
        check_model_zip(src)
        src_vn, src_run = model_files(src)
        trained_algo = read_run(src_run).get("algo") if src_run is not None else None
    except ValueError as e:
        raise ValueError(f"{what}: {e}") from None
    if trained_algo is not None and trained_algo != algo:
        raise ValueError(f"{what}: {src} is a {trained_algo} model, not {algo}")
    normalize = bool({**hyperparams(algo), **(overrides or {})}.get("normalize", True))
    if normalize and src_vn is None:
        raise ValueError(
            f"{what}: no VecNormalize statistics for {src} (vecnormalize.pkl beside it, or "
            "PREFIX_vecnormalize_N_steps.pkl beside a checkpoint); the hyperparameters normalise")
    return src, src_vn


class _HeldOutEval:
    """An ``EvalCallback`` that re-seeds its env before every evaluation, so that each
    evaluation runs the same held-out episodes (SB3's would continue the streams)."""

    @staticmethod
    def make(eval_env: Any, seed: int, **kwargs: Any) -> Any:
        from stable_baselines3.common.callbacks import EvalCallback

        class HeldOutEval(EvalCallback):
            def _on_step(self) -> bool:
                if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
                    self.eval_env.seed(seed)
                return bool(super()._on_step())

        return HeldOutEval(eval_env, **kwargs)


def train(
    algo: str,
    timesteps: int | None,
    config: Any,
    out: str | Path,
    seed: int = 0,
    constraint: str | None = None,
    eval_episodes: int = 16,
    evaluations: int = 20,
    progress_bar: bool = True,
    tensorboard: bool = True,
    checkpoints: int = 5,
    verbose: int = 0,
    overrides: dict[str, Any] | None = None,
    trained_agent: str | Path | None = None,
    torch_threads: int | None = 1,
) -> dict[str, Any]:
    """Trains ``algo`` and writes ``model.zip``, ``best_model.zip``, ``vecnormalize.pkl``,
    ``run.json`` (settings, wall time, final evaluation), ``evaluations.npz``, ``tb/`` and
    ``checkpoints/`` to ``out``. ``overrides`` replace entries of the hyperparameter file.

    ``trained_agent``: continue from a saved model of the same algorithm (``model.zip``,
    ``best_model.zip`` or a checkpoint, as RL Zoo's ``--trained-agent``): its weights and its
    ``VecNormalize`` statistics (found by :func:`finstab.policies.model_files`; required when
    normalising) are loaded, its network architecture is kept (``policy_kwargs`` is not
    read), and the other hyperparameters, schedules included, apply afresh over
    ``timesteps``. The config must give the observation the model was trained on.

    ``torch_threads``: torch's intra-op threads while training (default 1, the fastest for
    networks of this size: an SAC update here is several times slower on torch's default of
    one thread per core; None keeps torch's setting). Restored when training ends."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab.sb3 import FinStabVecEnv

    hp = hyperparams(algo)
    hp.update(check_overrides(algo, overrides or {}))
    if timesteps is not None and timesteps < 1:
        raise ValueError(f"timesteps: {timesteps} must be at least 1")
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes: {eval_episodes} must be at least 1")
    if torch_threads is not None and (isinstance(torch_threads, bool) or not isinstance(torch_threads, int)
                                      or torch_threads < 1):
        raise ValueError(f"torch_threads: {torch_threads!r} must be a positive int or None")
    src: Path | None = None
    src_vn: Path | None = None
    if trained_agent is not None:
        src, src_vn = check_trained_agent(trained_agent, algo, overrides)
    n_envs = int(hp.pop("n_envs"))
    total = int(timesteps if timesteps is not None else hp.pop("n_timesteps"))
    hp.pop("n_timesteps", None)
    normalize = bool(hp.pop("normalize", True))
    noise_type = hp.pop("noise_type", None)
    noise_std = hp.pop("noise_std", None)
    hp.pop("env_kwargs", None)  # RL Zoo's env arguments: here `config` gives them
    policy = hp.pop("policy")
    if "policy_kwargs" in hp and isinstance(hp["policy_kwargs"], str):
        hp["policy_kwargs"] = _policy_kwargs(hp["policy_kwargs"])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = ResolvedConfig.of(config, constraint)  # once: the envs below take this value
    # FinStabVecEnv's infos carry Monitor's "episode" entry: SB3 logs rollout/ep_rew_mean and
    # evaluates whole episodes with it, no VecMonitor needed.
    env: Any = FinStabVecEnv(n_envs, cfg)
    env.seed(seed)
    eval_env: Any = FinStabVecEnv(eval_episodes, cfg)
    if normalize:
        if src is not None and src_vn is not None:
            env = VecNormalize.load(str(src_vn), env)
            env.training = True
        else:
            env = VecNormalize(env, gamma=hp.get("gamma", 0.99))
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    if noise_type is not None:
        if str(noise_type).strip() != "normal":
            raise ValueError(f"hyperparams: noise_type {noise_type!r} is not supported (only 'normal')")
        hp["action_noise"] = NormalActionNoise(np.zeros(2), float(noise_std) * np.ones(2))
    if "learning_starts" in hp:
        hp["learning_starts"] = min(int(hp["learning_starts"]), max(0, total // 4))
    cls = algo_class(algo)
    common: dict[str, Any] = {
        "seed": seed,
        "verbose": verbose,
        "device": "cpu",
        "tensorboard_log": str(out / "tb") if tensorboard else None,
    }
    if src is None:
        model = cls(policy, env, **common, **schedules(hp))
    else:
        # As RL Zoo: the saved architecture; the rest of the hyperparameters replace the saved.
        kept = {k: v for k, v in schedules(hp).items() if k != "policy_kwargs"}
        try:
            model = cls.load(src, env=env, **common, **kept)
        except Exception as e:  # noqa: BLE001 - SB3 raises whatever the mismatch trips over
            raise ValueError(f"trained_agent: cannot continue {src} as {algo} on this config ({e})") from None
    per_eval = max(1, total // max(1, evaluations) // n_envs)
    callbacks = [
        _HeldOutEval.make(
            eval_env,
            EVAL_SEED,
            n_eval_episodes=eval_episodes,
            eval_freq=per_eval,
            best_model_save_path=str(out),
            log_path=str(out),
            deterministic=True,
            verbose=0,
        )
    ]
    if checkpoints > 0:
        callbacks.append(
            CheckpointCallback(
                save_freq=max(1, total // checkpoints // n_envs),
                save_path=str(out / "checkpoints"),
                name_prefix=algo,
                save_vecnormalize=normalize,
            )
        )
    threads_before = torch.get_num_threads()
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    t0 = time.perf_counter()
    try:
        model.learn(total_timesteps=total, callback=CallbackList(callbacks), progress_bar=progress_bar,
                    tb_log_name=algo)
    finally:
        wall = time.perf_counter() - t0
        torch.set_num_threads(threads_before)
    model.save(out / "model.zip")
    if normalize:
        env.save(str(out / "vecnormalize.pkl"))
    ev = np.load(out / "evaluations.npz") if (out / "evaluations.npz").exists() else None
    info = {
        "algo": algo,
        "timesteps": int(model.num_timesteps),
        "wall_s": wall,
        "seed": seed,
        "n_envs": n_envs,
        "config": cfg.to_dict(),
        "hyperparams": {k: (repr(v) if not isinstance(v, (int, float, str, bool)) else v) for k, v in hp.items()},
        "normalize": normalize,
        "torch_threads": torch_threads,
        "trained_agent": None if src is None else str(src),
        "eval_timesteps": [] if ev is None else ev["timesteps"].tolist(),
        "eval_mean_return": [] if ev is None else ev["results"].mean(axis=1).tolist(),
    }
    (out / "run.json").write_text(json.dumps(info, indent=1))
    return info
