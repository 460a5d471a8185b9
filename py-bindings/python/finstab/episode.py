"""One episode of any policy, recorded step by step, with optional rgb_array frames.

A *policy* is a reference-policy name (``"rbf-coop"``, ``"pid"``, ``"passive"`` …, see
:func:`finstab.baselines.make_policy`; ``"bound"``, the clairvoyant bound of the episode) or the path of a saved SB3 model (``.zip``; its
``vecnormalize.pkl`` beside it is applied). The record has the layout of
``policy.rollout()`` (arrays of shape ``(1, steps[, k])``), so :mod:`finstab.plots` draws
either.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from finstab import _core
from finstab._frontend import ALLOWED
from finstab.policies import Predict, policy_config, policy_label, predictor

__all__ = ["moments", "policy_label", "predictor", "record", "save_png"]

_KEYS_1 = ("time_s", "roll_rad", "passive_roll_rad", "wave_moment_nm", "violation_m")
_KEYS_B = ("obstacle_active", "obstacle_warning")


def record(
    policy: str | Predict,
    config: Any = None,
    seed: int = 0,
    steps: int | None = None,
    frame_steps: Sequence[int] = (),
    render_size: tuple[int, int] = (_core.RENDER_WIDTH_PX, _core.RENDER_HEIGHT_PX),
) -> dict[str, Any]:
    """Runs one episode (seed ``seed``) of ``policy`` and returns the record (the keys of
    ``policy.rollout()``: ``time_s``, ``roll_rad``, ``passive_roll_rad``, ``fin_angle_rad``
    (…, 2), ``fin_command_rad`` (…, 2), ``allowed_rad`` (…, 4, the observed intervals),
    ``wave_moment_nm``, ``violation_m``, ``obstacle_active``, ``obstacle_warning``,
    ``valid``) plus ``frames``: {step: uint8 (H, W, 3)} after each step of ``frame_steps``
    (0-based; step -1 = after the reset)."""
    from finstab.vector import FinStabVectorEnv

    env_config = policy_config(policy, config) if isinstance(policy, str) else config  # its sensors
    env = FinStabVectorEnv(1, env_config, autoreset_mode="disabled", info="all", num_threads=1,
                           render_width_px=render_size[0], render_height_px=render_size[1])
    predict = predictor(policy, config, seed=seed) if isinstance(policy, str) else policy
    n = env.max_episode_steps if steps is None else int(steps)
    rec: dict[str, Any] = {k: np.zeros((1, n)) for k in _KEYS_1}
    rec.update({k: np.zeros((1, n), bool) for k in _KEYS_B})
    rec["fin_angle_rad"] = np.zeros((1, n, 2))
    rec["fin_command_rad"] = np.zeros((1, n, 2))
    rec["allowed_rad"] = np.zeros((1, n, 4))
    rec["valid"] = np.zeros((1, n), bool)
    want = set(int(s) for s in frame_steps)
    frames: dict[int, np.ndarray] = {}
    obs, _ = env.reset(seed=seed)
    if -1 in want:
        frames[-1] = env.render_frames([0])[0]
    for k in range(n):
        action = predict(obs)
        obs, _, term, trunc, info = env.step(np.asarray(action, dtype=np.float32).reshape(1, 2))
        for key in _KEYS_1 + _KEYS_B:
            rec[key][0, k] = info[key][0]
        rec["fin_angle_rad"][0, k] = info["fin_angle_rad"][0]
        rec["fin_command_rad"][0, k] = info["fin_command_rad"][0]
        rec["allowed_rad"][0, k] = obs[0, ALLOWED]
        rec["valid"][0, k] = True
        if k in want:
            frames[k] = env.render_frames([0])[0]
        if term[0] or trunc[0]:
            break
    rec["frames"] = frames
    return rec


def moments(rec: dict[str, Any], warmup_s: float | None = None) -> dict[str, int]:
    """Steps worth a picture: the middle of the first obstacle warning, a moment into the
    first encounter, and the largest roll after ``warmup_s`` (s; default: the default
    configuration's ``sim.warmup_s``) (those that exist)."""
    if warmup_s is None:
        from finstab import default_config

        warmup_s = float(default_config()["sim"]["warmup_s"])
    v = rec["valid"][0]
    out: dict[str, int] = {}
    for name, key in (("warning", "obstacle_warning"), ("encounter", "obstacle_active")):
        on = (rec[key][0] & v).astype(int)
        edges = np.flatnonzero(np.diff(np.r_[0, on, 0]))
        if edges.size:
            a, b = int(edges[0]), int(edges[1])  # the first window [a, b)
            out[name] = (a + b) // 2 if name == "warning" else min(b - 1, a + 5)
    late = v & (rec["time_s"][0] >= warmup_s)
    if not late.any():
        late = v
    out["max_roll"] = int(np.argmax(np.where(late, np.abs(rec["roll_rad"][0]), -1.0)))
    return out


def save_png(frame: np.ndarray, path: str | Path) -> Path:
    """Writes an (H, W, 3) uint8 frame as PNG (matplotlib)."""
    from finstab.plots import pyplot

    plt = pyplot()
    path = Path(path)
    plt.imsave(path, frame)
    return path
