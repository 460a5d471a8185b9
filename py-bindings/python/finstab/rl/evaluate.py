"""Evaluating policies on held-out episodes (``python -m finstab evaluate``).

Every policy (the built-in ones, run in Rust, or saved models) on the same held-out episodes:
sea states 3–6 × speeds 8–18 kn × obstacles off/on; written as markdown tables, a CSV, JSON
and plots (:mod:`finstab.rl.report`). Beside them, on the same episodes, the clairvoyant
bound (:class:`finstab.baselines.BoundPolicy`) and each policy's share of the gap between
rbf-coop and the bound that it closes, episode by episode.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from finstab import _core
from finstab._config import ResolvedConfig
from finstab.baselines import BOUND, POLICIES, SEEDED, make_policy
from finstab.episode import record
from finstab.policies import policy_config, policy_label, predictor
from finstab.rl.analysis import GAP_REFERENCE, feedback_fit, feedback_table, gap_closed
from finstab.rl.grid import EVAL_SEED, conditions, env_configs
from finstab.rl.report import write

__all__ = ["DEFAULT_SEA", "GRIDS", "evaluate"]

#: The evaluation grids: the full one and the default sea alone.
GRIDS = ("full", "default")
#: The default sea's condition: (sea state, speed in kn, obstacles on).
DEFAULT_SEA = (5, 12.0, False)

def _run_policy(name: str, base: ResolvedConfig, env_cfgs: list[dict[str, Any]], seed: int) -> dict[str, np.ndarray]:
    """One episode per env (env i seeded ``seed + i``): per-episode statistics."""
    n = len(env_cfgs)
    if name in POLICIES or name in SEEDED:
        r = make_policy(name, n, base, env_configs=env_cfgs).evaluate(episodes=1, seed=seed)
        order = np.argsort(r["env"], kind="stable")
        return {k: v[order] for k, v in r.items()}
    from finstab.sb3 import FinStabVecEnv

    predict = predictor(name, base, num_envs=n)  # the model, behind its VecNormalize statistics
    env = FinStabVecEnv(n, policy_config(name, base), env_configs=env_cfgs)  # with its sensors
    env.seed(seed)
    obs: Any = env.reset()  # VecEnvObs: step() returns the wider type
    done = np.zeros(n, bool)
    keys = _core.EPISODE_KEYS
    out: dict[str, np.ndarray] = {k: np.zeros(n) for k in keys}
    while not done.all():
        actions = predict(obs)
        obs, _, dones, infos = env.step(actions)
        for i in np.flatnonzero(dones & ~done):
            for k in keys:
                out[k][i] = infos[i][k]
        done |= dones
    return out


def evaluate(
    policies: Sequence[str],
    config: Any = "realistic",
    episodes: int = 2,
    seed: int = EVAL_SEED,
    out: str | Path | None = None,
    constraint: str | None = None,
    obstacles: Sequence[bool] = (False, True),
    bound: bool = True,
    grid: str = "full",
) -> dict[str, Any]:
    """Evaluates every policy on the same episodes: ``episodes`` per (sea state, speed,
    obstacles) condition. With ``bound`` (default) the clairvoyant bound and rbf-coop run
    too (if not listed) and every row carries ``gap_closed``, each episode's share of the gap
    between rbf-coop and the bound (:func:`gap_closed`). Writes ``evaluation.md``,
    ``summary.md`` (:func:`comparison`), ``evaluation.csv``, ``evaluation.json`` (the rows
    with every episode's roll reduction, the configuration and :func:`summary`),
    ``evaluation_rr_by_sea_state.png``, ``evaluation_episode.png`` and ``feedback_fit.md``
    (:func:`feedback_fit` of every feedback policy but passive) to ``out`` if given; returns
    the per-condition rows. ``grid``: ``"full"`` (sea states 3–6 × 8–18 kn × ``obstacles``)
    or ``"default"`` (the default sea only: sea state 5, 12 kn, obstacles off)."""
    resolved = ResolvedConfig.of(config, constraint)  # once: every layer below takes this value
    base = resolved.to_dict()
    if grid not in GRIDS:
        raise ValueError(f"grid: {grid!r} is not one of {', '.join(GRIDS)}")
    cells = conditions(obstacles) if grid == "full" else [DEFAULT_SEA]
    cfgs = env_configs(cells, episodes)
    dt = base["sim"]["dt_s"]
    rate = base["fins"]["max_rate_deg_s"]
    names = list(dict.fromkeys(policies))
    if bound:
        names += [n for n in (GAP_REFERENCE, BOUND) if n not in names]
    results = {name: _run_policy(name, resolved, cfgs, seed) for name in names}
    rows = []
    for name in names:
        r = results[name]
        label = policy_label(name)
        for c, (ss, kn, ob) in enumerate(cells):
            sl = slice(c * episodes, (c + 1) * episodes)
            length_s = r["episode_length"][sl] * dt
            travel_deg_s = np.rad2deg(r["fin_travel_rad"][sl]) / (2 * length_s)  # per pair
            row = {
                "policy": label,
                "sea_state": ss,
                "speed_kn": kn,
                "obstacles": ob,
                "episodes": episodes,
                "rr": r["roll_reduction"][sl].tolist(),
                "roll_rms_deg": float(np.mean(np.rad2deg(r["roll_rms_rad"][sl]))),
                "max_roll_deg": float(np.max(np.rad2deg(r["max_abs_roll_rad"][sl]))),
                "fin_travel_deg_s": float(np.mean(travel_deg_s)),
                "rate_use": float(np.mean(travel_deg_s / rate)) if isinstance(rate, (int, float)) else float("nan"),
                "violation_steps": int(np.sum(r["violation_steps"][sl])),
                "clipped_steps": int(np.sum(r["clipped_steps"][sl])),
            }
            if bound:
                share = gap_closed(r["roll_reduction"][sl], results[GAP_REFERENCE]["roll_reduction"][sl],
                                   results[BOUND]["roll_reduction"][sl])
                row["gap_closed"] = [None if np.isnan(x) else float(x) for x in share]
            rows.append(row)
    res = {"rows": rows, "config": base, "episodes": episodes, "seed": seed,
           "gap_reference": GAP_REFERENCE if bound else None}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write(res, out)
        _plot_one(policies, resolved, cells, cfgs, episodes, seed, out / "evaluation_episode.png")
        fits = {policy_label(name): feedback_fit(name, resolved, seed=seed) for name in policies
                if name != "passive" and name not in SEEDED}
        if fits:
            (out / "feedback_fit.md").write_text(feedback_table(fits) + "\n")
    return res


def _plot_one(policies: Sequence[str], base: ResolvedConfig, grid: list[tuple[int, float, bool]],
              cfgs: list[dict[str, Any]], episodes: int, seed: int, path: Path) -> None:
    """Plots the first evaluated episode of sea state 5 at 12 kn (with obstacles if they
    were evaluated) under every policy, with the plotting code of ``plot``."""
    try:
        from finstab.plots import plot_episode
    except ImportError:  # pragma: no cover
        return
    pick = [c for c, g in enumerate(grid) if g[:2] == (5, 12.0)]
    if not pick:
        return
    c = pick[-1]  # obstacles on come after off in the grid
    j = c * episodes
    cfg = base.with_layers(cfgs[j])
    runs = {policy_label(name): record(name, cfg, seed=seed + j) for name in policies}
    ss, kn, ob = grid[c]
    plot_episode(runs, path, title=f"evaluation episode: sea state {ss}, {kn:g} kn, obstacles {'on' if ob else 'off'}, "
                 f"seed {seed + j}", window=(0.0, 100.0))
