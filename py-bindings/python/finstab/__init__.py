"""finstab: ship roll with active fin stabilisers, irregular waves and obstacle avoidance.

The simulator is written in Rust (``finstab._core``); this package holds the thin Python
adapters. See the README for the model, the configuration and the examples.
"""

from __future__ import annotations

import json
from typing import Any

from finstab import _core

__version__: str = _core.__version__

__all__ = ["__version__", "default_config", "load_config", "presets", "resolve_config"]


def presets() -> list[str]:
    """Names of the built-in configuration presets."""
    return list(_core.presets())


def default_config(preset: str | None = None) -> dict[str, Any]:
    """The complete configuration of a preset (default ``"realistic"``) as a dict."""
    return json.loads(_core.default_config_json(preset))


def resolve_config(config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Validates a (partial) configuration dict and returns the complete one.

    The optional ``"preset"`` key names the preset the other keys override. Unknown keys and
    out-of-range values raise ``ValueError`` naming the field.
    """
    return json.loads(_core.resolve_config_json(json.dumps(config or {})))


def load_config(path: str) -> dict[str, Any]:
    """Reads a TOML or JSON configuration file and returns the complete configuration."""
    return json.loads(_core.load_config_json(str(path)))
