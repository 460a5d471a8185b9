"""Analyses of learned policies: learning curves against the reference controllers, and a
policy's behaviour as a linear feedback (``python -m finstab curves``, ``evaluate``)."""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from finstab._config import ResolvedConfig, base_config
from finstab.baselines import POLICIES, SEEDED, make_policy
from finstab.policies import policy_config, predictor, read_run
from finstab.rl.grid import EVAL_SEED, SPEEDS_KN

__all__ = ["GAP_REFERENCE", "feedback_fit", "feedback_table", "gap_closed", "learning_curves", "read_run_dir",
           "reference_returns"]

#: The reference the share of the gap to the bound is measured from.
GAP_REFERENCE = "rbf-coop"


def gap_closed(value: Any, reference: Any, bound: Any) -> np.ndarray:
    """The share of the gap between the reference and the bound that a policy closes,
    elementwise: ``(value - reference) / (bound - reference)`` (0: the reference's, 1: the
    bound's; NaN where the bound is not above the reference). For roll reductions episode by
    episode (:func:`finstab.rl.evaluate`) or mean returns (:func:`learning_curves`)."""
    gap = np.asarray(bound, float) - np.asarray(reference, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(gap > 0, (np.asarray(value, float) - reference) / gap, np.nan)


def reference_returns(config: dict[str, Any], episodes: int, names: Sequence[str] = ("rbf-coop", "pid", "passive"),
                      seed: int = EVAL_SEED) -> dict[str, float]:
    """The mean undiscounted return of built-in policies on the held-out episodes that
    :func:`train` evaluates on (``episodes`` envs of ``config``, env i seeded ``seed + i``,
    one episode each): the reference lines of :func:`learning_curves`."""
    return {n: float(np.mean(make_policy(n, episodes, config).evaluate(episodes=1, seed=seed)["episode_return"]))
            for n in names}


def read_run_dir(run_dir: str | Path) -> dict[str, Any]:
    """What :func:`learning_curves` draws of a finished ``train`` run (SB3 or RLlib): its
    ``run.json`` and ``evaluations.npz`` read, or a ValueError naming the directory or the
    file and what is wrong with it (missing, not a directory, unreadable, not a run's)."""
    d = Path(run_dir)
    if not d.exists():
        raise ValueError(f"{d}: no such directory")
    if not d.is_dir():
        raise ValueError(f"{d}: not a directory")
    if not (d / "evaluations.npz").is_file() or not (d / "run.json").is_file():
        raise ValueError(f"{d}: no evaluations.npz and run.json (not a finished `train` run)")
    run = read_run(d / "run.json")
    try:
        mode = run["config"]["constraint"]["mode"]
        fields = {"algo": run["algo"], "backend": run.get("backend", "sb3"), "mode": mode, "config": run["config"],
                  "wall_s": float(run["wall_s"]), "timesteps": int(run["timesteps"])}
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{d / 'run.json'}: not a `train` run's record (its {e} is missing or wrong)") from None
    try:
        base_config(run["config"])  # the references run on it
    except (TypeError, ValueError) as e:
        raise ValueError(f"{d / 'run.json'}: its config: {e}") from None
    try:
        with np.load(d / "evaluations.npz") as ev:
            steps, results = np.asarray(ev["timesteps"]), np.asarray(ev["results"], float)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{d / 'evaluations.npz'}: not a readable evaluations file ({type(e).__name__}: {e})") from None
    if results.ndim != 2 or results.shape[0] != steps.shape[0] or results.size == 0:
        raise ValueError(f"{d / 'evaluations.npz'}: no evaluations (results of shape {results.shape})")
    return {**fields, "steps": steps.tolist(), "mean_return": results.mean(axis=1).tolist(),
            "episodes": int(results.shape[1])}


def learning_curves(run_dirs: Sequence[str | Path], out: str | Path,
                    references: Sequence[str] = ("bound", "rbf-coop", "pid", "passive")) -> dict[str, Any]:
    """Plots the held-out evaluation return of training runs (their ``evaluations.npz``;
    SB3 and RLlib runs alike, labelled with their backend) against environment steps, one
    panel per constraint mode, with the return of the ``references`` on the same episodes as
    horizontal lines (``bound``: the clairvoyant bound's commands, the least roll after the
    warm-up; its return, which also counts the warm-up's roll that it leaves alone, is not
    the best return: ``mpc`` returns more; ``mpc`` and ``mpc-wave``, the
    receding-horizon controller with 5 s of preview, plan the same seeded episodes; any name
    of :func:`finstab.baselines.make_policy`). Returns, per run, the steps,
    the mean returns, the wall time and, with ``bound`` and ``rbf-coop`` among the
    references, ``gap_closed_last``/``gap_closed_best``: the share of the return gap between
    rbf-coop and the bound closed by the last and the best evaluation; per mode the
    reference returns."""
    from finstab.plots import grid_figure

    known = POLICIES + SEEDED
    bad = [n for n in references if n not in known]
    if bad:
        raise ValueError(f"references: {', '.join(map(repr, bad))} not among {', '.join(known)}")
    runs: dict[str, dict[str, Any]] = {}
    for d in map(Path, run_dirs):
        try:
            runs[d.name] = read_run_dir(d)
        except ValueError as e:
            raise ValueError(f"run_dirs: {e}") from None
    refs: dict[str, dict[str, float]] = {}
    panels = []
    for mode in dict.fromkeys(r["mode"] for r in runs.values()):
        mine = {k: r for k, r in runs.items() if r["mode"] == mode}
        first = next(iter(mine.values()))
        refs[mode] = reference_returns(first["config"], first["episodes"], references)
        if "bound" in refs[mode] and GAP_REFERENCE in refs[mode]:
            lo, hi = refs[mode][GAP_REFERENCE], refs[mode]["bound"]
            for r in mine.values():
                for key, ret in (("gap_closed_last", r["mean_return"][-1]), ("gap_closed_best", max(r["mean_return"]))):
                    share = float(gap_closed(ret, lo, hi))
                    r[key] = None if np.isnan(share) else share
        styles = (":", "-.", "--", (0, (5, 1)), (0, (1, 3)), (0, (8, 2, 1, 2)))
        named = {"bound": (0, (3, 1, 1, 1, 1, 1))}  # the bound's dash-dot-dot stands apart
        others = [(n, v) for n, v in refs[mode].items() if n not in named]
        panels.append({
            "title": f"constraint mode {mode}: held-out return ({first['episodes']} episodes)",
            "lines": [(np.array(r["steps"]), np.array(r["mean_return"]), f"{k} ({r['backend']}, {r['wall_s'] / 60:.0f} min)", "-o")
                      for k, r in mine.items()],
            "hlines": [(v, n, styles[j % len(styles)]) for j, (n, v) in enumerate(others)]
                      + [(v, f"{n} (clairvoyant)", named[n]) for n, v in refs[mode].items() if n in named],
        })
    title = "Learning curves against the reference controllers" + (" and the bound" if "bound" in references else "")
    grid_figure(panels, out, title, "mean episode return",
                ncols=min(2, len(panels)), xlabel="environment steps")
    return {"runs": runs, "references": refs}


def feedback_fit(policy: str, config: Any = "realistic", speeds_kn: Sequence[float] = SPEEDS_KN,
                 sea_states: Sequence[int] = (4, 5, 6), seed: int = EVAL_SEED) -> list[dict[str, Any]]:
    """What a policy does, as a linear feedback: one obstacle-free episode per (sea state,
    speed), and per speed a least-squares fit of the front pair's command (before the
    shield, in rad) on roll and roll rate, δ ≈ k_p φ + k_d φ̇, over the steps after the
    warm-up where the command is not saturated. Returns per speed ``kp`` (rad/rad),
    ``kd_s`` (rad per rad/s, i.e. s), ``r2`` (of the fit), ``saturated`` (fraction of steps
    with ``|action|`` ≥ 0.999), ``mean_abs_action`` and ``pair_correlation`` (front vs rear
    command, all steps). The PID of ``finstab.baselines`` is k_p = 0, k_d = 16 s exactly."""
    from finstab.vector import FinStabVectorEnv

    resolved = ResolvedConfig.of(config).with_layers({"obstacles": {"enabled": False}})
    base = resolved.to_dict()
    grid = [(ss, kn) for ss in sea_states for kn in speeds_kn]
    env_cfgs = [{"waves": {"sea_state": ss}, "ship": {"speed_kn": float(kn)}} for ss, kn in grid]
    n = len(grid)
    env = FinStabVectorEnv(n, policy_config(policy, resolved), autoreset_mode="disabled", env_configs=env_cfgs)
    predict = predictor(policy, resolved, num_envs=n)
    obs, _ = env.reset(seed=seed)
    skip = int(round(base["sim"]["warmup_s"] / base["sim"]["dt_s"]))
    xs, acts = [], []
    for k in range(env.max_episode_steps):
        a = np.clip(np.asarray(predict(obs), dtype=np.float64).reshape(n, 2), -1.0, 1.0)
        if k >= skip:
            xs.append(obs[:, :2].astype(np.float64))
            acts.append(a)
        obs, _, term, trunc, _ = env.step(a.astype(np.float32))
        if np.any(term | trunc):
            break
    x = np.stack(xs, 1)  # (env, step, [phi, phidot])
    act = np.stack(acts, 1)  # (env, step, pair)
    lim = np.deg2rad(base["fins"]["max_angle_deg"])
    rows = []
    for kn in speeds_kn:
        idx = [i for i, g in enumerate(grid) if g[1] == kn]
        xi, ai = x[idx].reshape(-1, 2), act[idx].reshape(-1, 2)
        free = np.abs(ai[:, 0]) < 0.999
        delta = lim * ai[free, 0]
        if free.sum() < 3 or np.var(delta) == 0.0:
            coef, r2 = np.zeros(2), float("nan")
        else:
            coef = np.linalg.lstsq(xi[free], delta, rcond=None)[0]
            r2 = float(1.0 - np.var(delta - xi[free] @ coef) / np.var(delta))
        same = np.std(ai[:, 0]) > 0 and np.std(ai[:, 1]) > 0
        rows.append({"speed_kn": float(kn), "kp": float(coef[0]), "kd_s": float(coef[1]), "r2": r2,
                     "saturated": float(1.0 - free.mean()), "mean_abs_action": float(np.abs(ai[:, 0]).mean()),
                     "pair_correlation": float(np.corrcoef(ai[:, 0], ai[:, 1])[0, 1]) if same else float("nan")})
    return rows


def feedback_table(fits: dict[str, list[dict[str, Any]]]) -> str:
    """A markdown table of :func:`feedback_fit` results, one column group per policy."""
    names = list(fits)
    L = ["Each policy as a linear feedback δ ≈ k_p φ + k_d φ̇ of the front pair's command, fitted per speed over "
         "the unsaturated steps of obstacle-free episodes in sea states 4–6 (R² of the fit; sat: fraction of "
         "saturated commands).", "",
         "| speed (kn) | " + " | ".join(f"{n}: k_d (s), k_p, R², sat" for n in names) + " |",
         "|---|" + "---|" * len(names)]
    for j, row in enumerate(next(iter(fits.values()))):
        cells = []
        for n in names:
            r = fits[n][j]
            cells.append(f"{r['kd_s']:.1f}, {round(r['kp'], 2) + 0.0:+.2f}, {r['r2']:.2f}, {100 * r['saturated']:.0f} %")
        L.append(f"| {row['speed_kn']:g} | " + " | ".join(cells) + " |")
    return "\n".join(L)
