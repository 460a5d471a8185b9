"""finstab: ship roll with active fin stabilisers, irregular waves and obstacle avoidance.

The simulator is written in Rust (``finstab._core``); this package holds thin adapters:

- :class:`FinStabEnv` — a ``gymnasium.Env``;
- :class:`FinStabVectorEnv` — a ``gymnasium.vector.VectorEnv`` stepping every env in Rust;
- ``finstab.sb3.FinStabVecEnv`` — a stable-baselines3 ``VecEnv`` (needs the ``sb3`` extra);
- :func:`default_config`, :func:`load_config`, :func:`presets`, :func:`resolve_config`.

Importing the package registers ``finstab/FinStab-v0`` (and ``finstab/FinStabPaper-v0``, the
``paper`` preset) with Gymnasium, so ``gymnasium.make("finstab/FinStab-v0")`` and
``gymnasium.make_vec(...)`` work, as does ``gymnasium.make("finstab:finstab/FinStab-v0")``
without an import.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium

from finstab import _core, _rllib
from finstab._config import ResolvedConfig, dumps, loads
from finstab.env import FinStabEnv
from finstab.vector import FinStabVectorEnv

__version__: str = _core.__version__

__all__ = [
    "FinStabEnv",
    "FinStabVectorEnv",
    "ResolvedConfig",
    "__version__",
    "default_config",
    "load_config",
    "presets",
    "resolve_config",
]


def presets() -> list[str]:
    """Names of the built-in configuration presets."""
    return list(_core.presets())


def default_config(preset: str | None = None) -> dict[str, Any]:
    """The complete configuration of a preset (default ``"realistic"``) as a dict."""
    return loads(_core.default_config_json(preset))


def resolve_config(config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Validates a (partial) configuration dict and returns the complete one.

    The optional ``"preset"`` key names the preset the other keys override. Unknown keys and
    out-of-range values raise ``ValueError`` naming the field.
    """
    return loads(_core.resolve_config_json(dumps(config or {})))


def load_config(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Reads a TOML or JSON configuration file and returns the complete configuration."""
    return loads(_core.load_config_json(os.fspath(path)))


def _register() -> None:
    # No max_episode_steps: every front end truncates at its configuration's own episode
    # length (sim.episode_s / sim.dt_s), so a TimeLimit from the registry could only repeat
    # it or, for a longer episode, cut it silently (and make_vec would pass it on as the
    # episode length, overriding the configuration).
    if "finstab/FinStab-v0" in gymnasium.registry:
        return
    gymnasium.register(
        id="finstab/FinStab-v0",
        entry_point="finstab.env:FinStabEnv",
        vector_entry_point="finstab.vector:FinStabVectorEnv",
    )
    gymnasium.register(
        id="finstab/FinStabPaper-v0",
        entry_point="finstab.env:FinStabEnv",
        vector_entry_point="finstab.vector:FinStabVectorEnv",
        kwargs={"config": "paper"},
    )


_register()
# RLlib's registry too (now if Ray's registry is imported, else when it is): the plain id
# then works in RLlib's EnvRunners, which never import finstab themselves.
_rllib.install()
