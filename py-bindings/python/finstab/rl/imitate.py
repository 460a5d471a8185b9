"""Imitation of a receding-horizon controller by DAgger (``python -m finstab imitate``).

A learned policy with the same information as its teacher could in principle act as the
teacher does; whether a learner's shortfall is a lack of information or of optimisation is what
this answers. DAgger (Ross, Gordon and Bagnell, 2011): round 0 rolls out the expert itself
and records its actions; every later round rolls out the policy fitted so far and records
what the expert would have done in the states the policy reached; the policy is refitted on
all the rounds' data by least squares (its mean action against the expert's). Every round
plays seeded episodes (env i of round r: seed ``seed + 1000 r + i``, the first episode of its
config). The experts:

- ``mpc`` and ``mpc-wave`` (:class:`finstab.baselines.MpcPolicy`, with and without the
  uncertainty's preview) re-plan from the observed state every ``replan_steps`` steps, so
  their label is valid in any state the policy reaches. They read the episode's recorded
  future, so their student needs the preview to follow.
- ``mpc-observer`` (:class:`finstab.baselines.MpcObserverPolicy`), the controller without
  clairvoyance: its actions depend only on the (measured) observations and its own past
  commands, and it is told the commands the policy sends (``sent``), so that its filter
  follows the fins they move and its label is what it would do in the policy's place. A
  student with a long enough history (``observation.history_steps`` 64, 6.4 s) has all the
  information the teacher has: see the manual's *Imitating mpc-observer*.

The policy is a stable-baselines3 PPO ``MlpPolicy`` (log std −1, as ``ppo.yml``'s) behind
``VecNormalize`` statistics of the recorded observations, saved as ``model.zip`` and
``vecnormalize.pkl`` with a ``run.json``: ``evaluate``, ``plot`` and ``train -i`` (PPO from
it) take it as they take a trained PPO model. Its value function is not trained.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, cast

import numpy as np

from finstab._config import ResolvedConfig

__all__ = ["imitate", "teacher_options"]


def _rollout(
    cfg: ResolvedConfig,
    episodes: int,
    seed: int,
    expert_name: str,
    expert_options: dict[str, Any],
    act: Any | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode per env (env i seeded ``seed + i``), driven by the expert (``act`` None)
    or by ``act`` (observations → actions): the observations, the expert's actions in them
    and the episodes' roll reductions. ``expert_name``: ``mpc-observer`` or an ``mpc``
    (``expert_options`` its options)."""
    from finstab import FinStabVectorEnv
    from finstab.baselines import MPC_OBSERVER, MpcObserverPolicy, MpcPolicy

    env = FinStabVectorEnv(episodes, cfg)
    obs, _ = env.reset(seed=seed)
    expert: MpcPolicy | MpcObserverPolicy = (
        MpcObserverPolicy(episodes, cfg, seed=seed, options=expert_options) if expert_name == MPC_OBSERVER
        else MpcPolicy(episodes, cfg, seed=seed, options=expert_options))
    alive = np.ones(episodes, bool)
    rr = np.full(episodes, np.nan)
    xs, ys = [], []
    while alive.any():
        a_exp = np.asarray(expert.predict(obs)[0], np.float32)
        xs.append(obs[alive].copy())
        ys.append(a_exp[alive].copy())
        a = a_exp if act is None else np.asarray(act(obs), np.float32)
        if isinstance(expert, MpcObserverPolicy) and act is not None:
            expert.sent(np.clip(a, -1.0, 1.0))  # its filter follows the fins the policy moves
        obs, _, terminated, truncated, info = env.step(a)
        ended = (terminated | truncated) & alive
        for i in np.flatnonzero(ended):
            rr[i] = info["roll_reduction"][i]
        alive &= ~ended
    env.close()
    return np.concatenate(xs), np.concatenate(ys), rr


def teacher_options(config: Any, expert: str, expert_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """The options :func:`imitate`'s teacher ``expert`` runs with on ``config``:
    ``expert_options`` over its defaults (for ``mpc`` and ``mpc-wave`` ``replan_steps`` 1,
    and ``uncertainty_preview`` set by the expert). Raises ValueError naming ``expert`` or
    the bad option (``gains.KEY``) before anything long runs."""
    from finstab.baselines import MPC, MPC_OBSERVER, MPC_WAVE, MpcObserverPolicy, MpcPolicy

    if expert not in (MPC, MPC_WAVE, MPC_OBSERVER):
        raise ValueError(f"expert: {expert!r} is not one of {MPC!r}, {MPC_WAVE!r}, {MPC_OBSERVER!r}")
    if "uncertainty_preview" in (expert_options or {}):
        raise ValueError("expert_options: uncertainty_preview is set by expert ('mpc' previews f, 'mpc-wave' not)")
    cfg = ResolvedConfig.of(config)
    if expert == MPC_OBSERVER:
        opts = dict(expert_options or {})
        MpcObserverPolicy(1, cfg, options=opts)  # its options checked (by name) first
    else:
        opts = {"replan_steps": 1, **(expert_options or {}),
                **({"uncertainty_preview": 0} if expert == MPC_WAVE else {})}
        MpcPolicy(1, cfg, options=opts)  # its options checked (by name) before anything is imported or written
    return opts


def imitate(
    config: Any,
    out: str | Path,
    episodes: int = 32,
    rounds: int = 3,
    seed: int = 0,
    expert: str = "mpc",
    expert_options: dict[str, Any] | None = None,
    hidden: tuple[int, ...] = (256, 256),
    epochs: int = 40,
    batch_size: int = 512,
    learning_rate: float = 1e-3,
    verbose: int = 1,
) -> dict[str, Any]:
    """DAgger with ``mpc`` as the expert on ``config``, which must give the policy the wave
    preview or a history (``observation.wave_preview_s`` or ``observation.history_steps``
    > 0): ``mpc`` previews the waves and the uncertainty itself, and a policy without the
    preview learns the expectation of ``mpc``'s action given the motion it remembers.
    ``expert``: ``"mpc"``, ``"mpc-wave"`` (``mpc`` planning with the wave preview alone,
    f taken as 0: a teacher whose actions depend only on what a wave-preview policy sees), or
    ``"mpc-observer"`` (the controller without clairvoyance: a teacher whose actions depend
    only on the observations; told the actions the policy sends, so that its filter follows
    the fins they move).
    ``episodes``
    per round, ``rounds`` rounds (the first the expert's own), ``expert_options``: the
    :class:`~finstab.baselines.MpcPolicy` options (default ``replan_steps`` 1: a fresh plan
    from every state). Writes ``model.zip``, ``vecnormalize.pkl`` and ``run.json`` (with the
    per-round roll reductions of the rollouts: round 0 the expert's, then the policy's) to
    ``out`` and returns the run's record."""

    if episodes < 1 or rounds < 1 or epochs < 1 or batch_size < 1:
        raise ValueError(f"episodes, rounds, epochs, batch_size: must be ≥ 1, got {episodes}, {rounds}, {epochs}, "
                         f"{batch_size}")
    cfg = ResolvedConfig.of(config)  # once: every step below takes this value
    ob = cfg.to_dict()["observation"]
    if not ob["wave_preview_s"] and not ob["history_steps"]:
        raise ValueError("config: observation.wave_preview_s and observation.history_steps are both 0; the policy "
                         "would neither see what mpc previews nor remember the motion to infer it from")
    opts = teacher_options(cfg, expert, expert_options)
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab.sb3 import FinStabVecEnv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # a small network: one thread is fastest
    torch.manual_seed(seed)
    venv = VecNormalize(FinStabVecEnv(1, cfg), gamma=0.98)
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu",
                policy_kwargs={"log_std_init": -1.0, "net_arch": {"pi": list(hidden), "vf": list(hidden)}})
    policy = model.policy
    params = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    opt = torch.optim.Adam(params, lr=learning_rate)
    rng = np.random.default_rng(seed)

    def normalize(x: np.ndarray) -> np.ndarray:
        return np.asarray(venv.normalize_obs(x), np.float32)

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(model.predict(normalize(obs), deterministic=True)[0], np.float32)

    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    record: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for r in range(rounds):
        t = time.perf_counter()
        x, y, rr = _rollout(cfg, episodes, seed + 1000 * r, expert, opts, None if r == 0 else act)
        xs.append(x)
        ys.append(y)
        rollout_s = time.perf_counter() - t
        data_x, data_y = np.concatenate(xs), np.concatenate(ys)
        # The normalisation of all the data so far, then a least-squares fit of the mean action.
        rms = cast(RunningMeanStd, venv.obs_rms)
        rms.mean = data_x.mean(axis=0).astype(np.float64)
        rms.var = data_x.var(axis=0).astype(np.float64)
        rms.count = float(len(data_x))
        xt = torch.as_tensor(normalize(data_x))
        yt = torch.as_tensor(data_y)
        t = time.perf_counter()
        losses = []
        for _ in range(epochs):
            order = torch.as_tensor(rng.permutation(len(xt)))
            total = 0.0
            for k in range(0, len(xt), batch_size):
                idx = order[k:k + batch_size]
                features = cast(torch.Tensor, policy.extract_features(xt[idx]))
                mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
                loss = torch.mean((mean - yt[idx]) ** 2)
                opt.zero_grad()
                loss.backward()  # type: ignore[no-untyped-call]
                opt.step()
                total += loss.item() * len(idx)
            losses.append(total / len(xt))
        rec: dict[str, Any] = {"round": r, "driver": expert if r == 0 else "policy", "samples": int(len(data_x)),
               "roll_reduction_mean": float(np.nanmean(rr)), "rollout_s": rollout_s,
               "fit_s": time.perf_counter() - t, "loss_first": losses[0], "loss_last": losses[-1]}
        record.append(rec)
        if verbose:
            print(f"round {r} ({rec['driver']}): roll reduction {100 * rec['roll_reduction_mean']:.1f} %, "
                  f"{rec['samples']} samples, loss {losses[0]:.4f} -> {losses[-1]:.4f}, "
                  f"{rollout_s:.0f} s rollout + {rec['fit_s']:.0f} s fit", flush=True)
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    info = {
        "algo": "ppo",
        "method": "dagger",
        "expert": expert,
        "expert_options": opts,
        "episodes": episodes,
        "rounds": record,
        "seed": seed,
        "hidden": list(hidden),
        "epochs": epochs,
        "batch_size": batch_size,
        "learning_rate": learning_rate,
        "wall_s": time.perf_counter() - t0,
        "config": cfg.to_dict(),
    }
    (out / "run.json").write_text(json.dumps(info, indent=1))
    return info
