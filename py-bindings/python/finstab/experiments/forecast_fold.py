"""A policy without preview from a policy with it: a learned wave forecaster folded into a
wave-preview PPO policy (docs/learning.md, "The wave preview alone, and memory").

The forecaster is a ridge regression from the last K observations (``observation.history_steps``
= K, the plain 11 entries of each) to the 5 s wave preview (α_m now and every 0.5 s ahead), fitted
on the `train` preset's episodes: round 0 driven by the preview policy with the true preview,
every later round by the policy with the forecast so far (the preview's labels are the
episode's own waves, valid whatever drives the ship). A ridge forecast is affine in the
observation, and so is the preview policy's VecNormalize, so the two fold exactly into the
first layers of a PPO ``MlpPolicy`` over the history alone: the result is a ``model.zip``,
``vecnormalize.pkl`` and ``run.json`` that ``evaluate``, ``plot`` and ``train -i`` take like a
trained model. The fold is checked against the composite (forecast, then the preview policy)
over 8 fresh episodes before it is saved (exact up to float32 wherever the preview policy's
own input clip does not act; the steps where it acts are counted).

    python -m finstab.experiments.forecast_fold SOURCE_DIR OUT_DIR [--history 64] [--envs 128]
        [--rounds 4] [--ridge 1e-4] [--seed 50000]

SOURCE_DIR holds a PPO ``model.zip`` and ``vecnormalize.pkl`` trained on ``preview5.toml``
(``ppo_preview5_wide_2m4`` of learn_vs_reference.sh). About a minute on one core.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecNormalize

from finstab import FinStabVectorEnv
from finstab._config import base_config
from finstab.sb3 import FinStabVecEnv

PLAIN = 11  # entries of the plain observation
PREVIEW_CONFIG = Path(__file__).resolve().parent / "configs" / "preview5.toml"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("source", type=Path, help="a wave-preview PPO run (model.zip, vecnormalize.pkl)")
    p.add_argument("out", type=Path)
    p.add_argument("--history", type=int, default=64, help="past observations the forecaster reads (1-64)")
    p.add_argument("--envs", type=int, default=128, help="episodes per round")
    p.add_argument("--rounds", type=int, default=4, help="fitting rounds (the first driven by the true preview)")
    p.add_argument("--ridge", type=float, default=1e-4, help="ridge weight on standardised features")
    p.add_argument("--seed", type=int, default=50_000, help="round r's env i: seed + 10000 r + i")
    a = p.parse_args()
    torch.set_num_threads(1)

    cfg_prev = base_config(str(PREVIEW_CONFIG))
    cfg_data = json.loads(json.dumps(cfg_prev))
    cfg_data["observation"]["history_steps"] = a.history
    cfg_hist = json.loads(json.dumps(cfg_data))
    cfg_hist["observation"]["wave_preview_s"] = 0.0
    dim = PLAIN * (a.history + 1)  # the history policy's observation

    src = PPO.load(a.source / "model.zip", device="cpu")
    src_shape, data_shape = src.observation_space.shape, FinStabVectorEnv(1, cfg_data).single_observation_space.shape
    assert src_shape is not None and data_shape is not None
    n_prev = src_shape[0] - PLAIN
    if data_shape[0] != dim + n_prev:
        raise SystemExit(f"source: {a.source} was not trained on {PREVIEW_CONFIG.name}")
    src_vn = VecNormalize.load(str(a.source / "vecnormalize.pkl"), FinStabVecEnv(1, cfg_prev))
    src_vn.training = False

    def src_act(plain_and_preview: np.ndarray) -> np.ndarray:
        return src.predict(src_vn.normalize_obs(plain_and_preview.astype(np.float32)), deterministic=True)[0]

    def design(obs: np.ndarray) -> np.ndarray:
        """The forecaster's input: the history part of a row, then a constant 1."""
        return np.hstack([obs[:, :dim].astype(np.float64), np.ones((len(obs), 1))])

    # Sums of [x, 1][x, 1]ᵀ and [x, 1] yᵀ over every round's samples, for the ridge fit.
    sxx = np.zeros((dim + 1, dim + 1))
    sxy = np.zeros((dim + 1, n_prev))
    syy = np.zeros(n_prev)
    w = None
    t0 = time.perf_counter()
    for r in range(a.rounds):
        env = FinStabVectorEnv(a.envs, cfg_data)
        obs, _ = env.reset(seed=a.seed + 10_000 * r)
        alive = np.ones(a.envs, bool)
        sq_err = np.zeros(n_prev)
        count = 0
        bx, by = [], []
        while alive.any():
            x1 = design(obs)
            y = obs[:, dim:].astype(np.float64)
            bx.append(x1[alive])
            by.append(y[alive])
            preview = y if w is None else x1 @ w
            if w is not None:
                sq_err += ((preview - y) ** 2)[alive].sum(axis=0)
                count += int(alive.sum())
            obs, _, term, trunc, _ = env.step(src_act(np.hstack([obs[:, :PLAIN], preview])))
            alive &= ~(term | trunc)
            if len(bx) == 20 or not alive.any():
                x, yy = np.vstack(bx), np.vstack(by)
                sxx += x.T @ x
                sxy += x.T @ yy
                syy += (yy ** 2).sum(axis=0)
                bx, by = [], []
        env.close()
        n = sxx[-1, -1]
        mean, ym = sxx[-1, :-1] / n, sxy[-1] / n
        cov = sxx[:-1, :-1] / n - np.outer(mean, mean)
        var = np.maximum(np.diag(cov), 0.0)
        sd = np.sqrt(var)
        keep = sd > 1e-9
        corr = cov[np.ix_(keep, keep)] / np.outer(sd[keep], sd[keep])
        cxy = (sxy[:-1] / n - np.outer(mean, ym))[keep] / sd[keep, None]
        beta = np.linalg.solve(corr + a.ridge * np.eye(len(corr)), cxy)
        w = np.zeros((dim + 1, n_prev))
        w[:-1][keep] = beta / sd[keep, None]
        w[-1] = ym - mean @ w[:-1]
        line = f"round {r}: {int(n)} samples, {time.perf_counter() - t0:.0f} s"
        if count:
            rms = np.sqrt(syy / n - ym ** 2)
            line += ("; rms error of the forecast that drove it, by lead (rad, the preview's rms "
                     f"{rms.mean():.4f}): " + " ".join(f"{v:.4f}" for v in np.sqrt(sq_err / count)))
        print(line, flush=True)
    assert w is not None
    m, v = mean, var  # the statistics of x over every round's samples (the last fit's)

    # The fold. The history policy normalises x by the data's statistics: x = m + s·z. The
    # preview policy's input is u = Sᵀx + s0 (the plain entries, then the forecast), normalised
    # as (u − μ) / σ, into its first layers A·(…) + c: so A' = (A / σ) Sᵀ diag(s) and
    # c' = c + (A / σ)(Sᵀ m + s0 − μ).
    # No clip on the history's normalisation: entries almost constant on the data (the
    # allowed intervals, the encounter entries) would be clipped where the composite is not.
    # The reward statistics are the source's, for a `train -i` from the fold.
    venv = VecNormalize(FinStabVecEnv(1, cfg_hist), gamma=src_vn.gamma, clip_obs=np.inf,
                        norm_reward=src_vn.norm_reward, clip_reward=src_vn.clip_reward)
    rms, src_rms = venv.obs_rms, src_vn.obs_rms
    assert isinstance(rms, RunningMeanStd) and isinstance(src_rms, RunningMeanStd)  # a Box observation's
    rms.mean, rms.var, rms.count = m, v, n
    venv.ret_rms = src_vn.ret_rms
    s = np.sqrt(v + venv.epsilon)
    mu, sigma = src_rms.mean, np.sqrt(src_rms.var + src_vn.epsilon)
    sel = np.zeros((dim, PLAIN + n_prev))
    sel[:PLAIN, :PLAIN] = np.eye(PLAIN)
    sel[:, PLAIN:] = w[:-1]
    s0 = np.concatenate([np.zeros(PLAIN), w[-1]])
    arch = src.policy.net_arch
    model = PPO("MlpPolicy", venv, device="cpu", seed=a.seed,
                policy_kwargs={"log_std_init": -1.0, "net_arch": arch, "activation_fn": src.policy.activation_fn})
    state = model.policy.state_dict()
    src_state = src.policy.state_dict()
    for k, val in src_state.items():
        first = k in ("mlp_extractor.policy_net.0.weight", "mlp_extractor.value_net.0.weight")
        if first:
            big_a = val.double().numpy() / sigma
            bias = k.replace("weight", "bias")
            state[k] = torch.as_tensor((big_a @ sel.T) * s, dtype=torch.float32)
            c = src_state[bias].double().numpy()
            state[bias] = torch.as_tensor(c + big_a @ (sel.T @ m + s0 - mu), dtype=torch.float32)
        elif k not in ("mlp_extractor.policy_net.0.bias", "mlp_extractor.value_net.0.bias"):
            state[k] = val.clone()
    model.policy.load_state_dict(state)

    # The check: the folded policy against forecast-then-preview-policy over whole fresh
    # episodes (obstacle encounters included), driven by the fold. The two differ only where
    # the source's own clip of its normalised input (± clip_obs) acts: counted, not hidden.
    env = FinStabVectorEnv(8, cfg_data)
    obs, _ = env.reset(seed=a.seed - 1)
    alive = np.ones(8, bool)
    err, clipped, steps = 0.0, 0, 0
    while alive.any():
        u = np.hstack([obs[:, :PLAIN], design(obs) @ w])
        want = src_act(u)
        got = model.predict(venv.normalize_obs(obs[:, :dim]), deterministic=True)[0]
        at_clip = (np.abs((u - mu) / sigma) > src_vn.clip_obs).any(axis=1)
        exact = alive & ~at_clip
        if exact.any():
            err = max(err, float(np.abs(want - got)[exact].max()))
        clipped += int((alive & at_clip).sum())
        steps += int(alive.sum())
        obs, _, term, trunc, _ = env.step(got)
        alive &= ~(term | trunc)
    if err > 1e-4:
        raise SystemExit(f"the fold does not reproduce the composite: max action error {err:.2e}")
    print(f"fold check over {steps} steps of 8 episodes: max action error {err:.1e} where the source's input "
          f"clip does not act; it acts in {clipped} steps ({100 * clipped / steps:.2f} %)")
    a.out.mkdir(parents=True, exist_ok=True)
    model.save(a.out / "model.zip")
    venv.save(str(a.out / "vecnormalize.pkl"))
    np.save(a.out / "forecast.npy", w)
    (a.out / "run.json").write_text(json.dumps({
        "algo": "ppo", "method": "forecast_fold", "source": str(a.source), "history_steps": a.history,
        "envs": a.envs, "rounds": a.rounds, "ridge": a.ridge, "seed": a.seed, "fold_error": err,
        "fold_check_steps": steps, "fold_check_source_clipped_steps": clipped,
        "wall_s": time.perf_counter() - t0, "config": cfg_hist}, indent=1))
    print(f"model in {a.out.resolve()}")


if __name__ == "__main__":
    main()
