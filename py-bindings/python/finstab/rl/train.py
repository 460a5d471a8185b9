"""Training stable-baselines3 agents on finstab (``python -m finstab train``).

SB3 (PPO, SAC, TD3, or sb3-contrib's RecurrentPPO as ``ppo_lstm``) on :class:`finstab.sb3.FinStabVecEnv` with ``VecNormalize`` (saved with
the model), an evaluation on held-out seeds (the same episodes at every evaluation) that keeps
the best model, TensorBoard logs, SB3's progress bar and checkpoints. Hyperparameters:
``finstab/data/hyperparams/{ppo,sac,td3,ppo_lstm}.yml`` (RL Baselines3 Zoo's format).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from finstab._config import base_config
from finstab.policies import ALGOS, algo_class
from finstab.rl.grid import EVAL_SEED

__all__ = ["ENV_ID", "SCHEDULED", "hyperparams", "hyperparams_file", "schedules", "train"]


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
) -> dict[str, Any]:
    """Trains ``algo`` and writes ``model.zip``, ``best_model.zip``, ``vecnormalize.pkl``,
    ``run.json`` (settings, wall time, final evaluation), ``evaluations.npz``, ``tb/`` and
    ``checkpoints/`` to ``out``. ``overrides`` replace entries of the hyperparameter file.

    ``trained_agent``: continue from a saved model of the same algorithm (``model.zip``,
    ``best_model.zip`` or a checkpoint, as RL Zoo's ``--trained-agent``): its weights and its
    ``VecNormalize`` statistics (found by :func:`finstab.policies.model_files`; required when
    normalising) are loaded, its network architecture is kept (``policy_kwargs`` is not
    read), and the other hyperparameters, schedules included, apply afresh over
    ``timesteps``. The config must give the observation the model was trained on."""
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab.sb3 import FinStabVecEnv

    hp = hyperparams(algo)
    for k, v in (overrides or {}).items():
        if k not in hp and k not in ("learning_starts", "train_freq", "gradient_steps", "n_steps", "batch_size"):
            raise ValueError(f"hyperparams: {k!r} is not a hyperparameter of {algo} ({', '.join(hp)})")
        hp[k] = v
    n_envs = int(hp.pop("n_envs"))
    total = int(timesteps if timesteps is not None else hp.pop("n_timesteps"))
    hp.pop("n_timesteps", None)
    normalize = bool(hp.pop("normalize", True))
    noise_type = hp.pop("noise_type", None)
    noise_std = hp.pop("noise_std", None)
    hp.pop("env_kwargs", None)  # RL Zoo's env arguments: here `config` gives them
    policy = hp.pop("policy")
    if "policy_kwargs" in hp and isinstance(hp["policy_kwargs"], str):
        hp["policy_kwargs"] = eval(hp["policy_kwargs"], {"dict": dict})  # RL-Zoo convention
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = base_config(config, constraint)
    # FinStabVecEnv's infos carry Monitor's "episode" entry: SB3 logs rollout/ep_rew_mean and
    # evaluates whole episodes with it, no VecMonitor needed.
    env: Any = FinStabVecEnv(n_envs, cfg)
    env.seed(seed)
    eval_env: Any = FinStabVecEnv(eval_episodes, cfg)
    src: Path | None = None
    src_vn: Path | None = None
    if trained_agent is not None:
        from finstab.policies import model_files

        src = Path(trained_agent)
        if src.suffix != ".zip" or not src.is_file():
            raise ValueError(f"trained_agent: {src} is not a saved model (.zip)")
        src_vn, src_run = model_files(src)
        trained_algo = json.loads(src_run.read_text()).get("algo") if src_run is not None else None
        if trained_algo is not None and trained_algo != algo:
            raise ValueError(f"trained_agent: {src} is a {trained_algo} model, not {algo}")
        if normalize and src_vn is None:
            raise ValueError(
                f"trained_agent: no VecNormalize statistics for {src} (vecnormalize.pkl beside it, or "
                "PREFIX_vecnormalize_N_steps.pkl beside a checkpoint); the hyperparameters normalise")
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
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=CallbackList(callbacks), progress_bar=progress_bar, tb_log_name=algo)
    wall = time.perf_counter() - t0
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
        "config": cfg,
        "hyperparams": {k: (repr(v) if not isinstance(v, (int, float, str, bool)) else v) for k, v in hp.items()},
        "normalize": normalize,
        "trained_agent": None if src is None else str(src),
        "eval_timesteps": [] if ev is None else ev["timesteps"].tolist(),
        "eval_mean_return": [] if ev is None else ev["results"].mean(axis=1).tolist(),
    }
    (out / "run.json").write_text(json.dumps(info, indent=1))
    return info
