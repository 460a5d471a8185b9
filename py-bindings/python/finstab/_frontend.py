"""What the three front ends (:class:`~finstab.FinStabEnv`, :class:`~finstab.FinStabVectorEnv`,
``finstab.sb3.FinStabVecEnv``) share: the spaces, the render options, argument checks, and the
observation's layout by name."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces as gym_spaces

from finstab import _core

#: Episode length in steps of the default (``realistic``) configuration; the registered
#: ``finstab/FinStab-v0`` uses it as ``max_episode_steps``.
DEFAULT_EPISODE_STEPS = 2000

#: The render modes of every front end. ``"human"`` is not offered: it needs a display
#: server; wrap an ``rgb_array`` env in ``gymnasium.wrappers.HumanRendering`` (pygame) to
#: watch it in a window.
RENDER_MODES = ["rgb_array"]

#: Index of each observation entry by name (``_core.OBS_NAMES``).
OBS_INDEX: dict[str, int] = {name: i for i, name in enumerate(_core.OBS_NAMES)}
#: The observed allowed intervals [front lo, front hi, rear lo, rear hi], as a slice of an
#: observation.
ALLOWED = slice(OBS_INDEX["allowed_front_lo_rad"], OBS_INDEX["allowed_rear_hi_rad"] + 1)


def spaces(core: _core.CoreBatch) -> tuple[gym_spaces.Box, gym_spaces.Box]:
    """The observation and action space of one env of a batch."""
    low, high = core.observation_bounds()
    obs = gym_spaces.Box(low=low, high=high, dtype=np.float32)
    act = gym_spaces.Box(low=-1.0, high=1.0, shape=(_core.ACT_DIM,), dtype=np.float32)
    return obs, act


def check_render_mode(render_mode: str | None, modes: list[str]) -> None:
    """ValueError unless ``render_mode`` is None or one of ``modes``."""
    if render_mode is not None and render_mode not in modes:
        hint = (
            " ('human' needs a display: use render_mode='rgb_array' with "
            "gymnasium.wrappers.HumanRendering, which gymnasium.make(..., "
            "render_mode='human') applies by itself)"
            if render_mode == "human"
            else ""
        )
        raise ValueError(
            f"render_mode: {render_mode!r} is not supported (supported: {modes}){hint}"
        )


def check_render_size(width: Any, height: Any) -> tuple[int, int]:
    """The frame size, px, or a TypeError/ValueError naming the argument and its range."""
    for name, v, lo in (
        ("render_width_px", width, _core.RENDER_MIN_WIDTH_PX),
        ("render_height_px", height, _core.RENDER_MIN_HEIGHT_PX),
    ):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name}: expected an int, got {type(v).__name__}")
        if not lo <= v <= _core.RENDER_MAX_SIZE_PX:
            raise ValueError(f"{name}: {v} px is outside [{lo}, {_core.RENDER_MAX_SIZE_PX}]")
    return int(width), int(height)


def render_fps(dt_s: float) -> int | float:
    """Frames per second of real time: one frame per control step."""
    fps = 1.0 / dt_s
    return int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps


def check_num_envs(num_envs: Any) -> int:
    """``num_envs`` as an int >= 1, or a TypeError/ValueError naming it."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
        raise TypeError(f"num_envs: expected an int, got {type(num_envs).__name__}")
    if num_envs < 1:
        raise ValueError(f"num_envs: {num_envs} must be >= 1")
    return int(num_envs)
