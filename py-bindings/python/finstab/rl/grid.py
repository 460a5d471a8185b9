"""The held-out evaluation grid every evaluation and training run shares: sea states 3–6 ×
speeds 8–18 kn × obstacles off/on, on seeds from :data:`EVAL_SEED`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from finstab import default_config

__all__ = ["EVAL_SEED", "SEA_STATES", "SPEEDS_KN", "conditions", "env_configs"]

SEA_STATES = (3, 4, 5, 6)
SPEEDS_KN = (8.0, 10.0, 12.0, 14.0, 16.0, 18.0)
#: Seeds of the evaluation episodes (env i of an evaluation batch gets EVAL_SEED + i); the
#: training envs use the run's seed (default 0) + i, far from these.
EVAL_SEED = 1_000_000


def conditions(obstacles: Sequence[bool] = (False, True)) -> list[tuple[int, float, bool]]:
    """The evaluation grid: (sea state, speed in kn, obstacles on)."""
    return [(ss, kn, ob) for ob in obstacles for ss in SEA_STATES for kn in SPEEDS_KN]


def env_configs(grid: list[tuple[int, float, bool]], episodes: int) -> list[dict[str, Any]]:
    """Per-env overrides for ``episodes`` episodes of every condition of ``grid``, in order."""
    # The sea state sets Hs and T0; fixing them at the defaults keeps the random stream
    # (a range would be drawn) the same whatever the base configuration says of them.
    waves = default_config()["waves"]
    return [
        {"waves": {"sea_state": ss, "hs_m": waves["hs_m"], "t0_s": waves["t0_s"]}, "ship": {"speed_kn": kn},
         "obstacles": {"enabled": ob}}
        for (ss, kn, ob) in grid
        for _ in range(episodes)
    ]
