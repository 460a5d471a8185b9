"""Turning the ``config=`` argument and keyword overrides into per-env JSON configurations."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from finstab import _core

def loads(text: str) -> dict[str, Any]:
    """A JSON object as a dict."""
    v = json.loads(text)
    if not isinstance(v, dict):
        raise TypeError("expected a JSON object")
    return v


_SECTIONS: dict[str, dict[str, Any]] = {
    k: v for k, v in loads(_core.default_config_json(None)).items() if isinstance(v, dict)
}
#: Keyword override name -> (section, key). Every key is reachable as ``key`` (all leaf names
#: are unique) and as ``section_key``.
OVERRIDES: dict[str, tuple[str, str]] = {}
for _sec, _keys in _SECTIONS.items():
    for _k in _keys:
        OVERRIDES[_k] = (_sec, _k)
        OVERRIDES[f"{_sec}_{_k}"] = (_sec, _k)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (tuple, set)):
        return list(o)
    raise TypeError(f"config: value {o!r} of type {type(o).__name__} is not a number, string, list or dict")


def _base(config: Any) -> dict[str, Any]:
    """The user's config as a (partial) dict."""
    if config is None:
        return {}
    if isinstance(config, Mapping):
        return dict(config)
    if isinstance(config, (str, os.PathLike)):
        text = os.fspath(config)
        if text in _core.presets():
            return {"preset": text}
        if os.path.exists(text) or text.endswith((".toml", ".json")):
            return loads(_core.load_config_json(text))
        raise ValueError(
            f"config: {text!r} is neither a preset ({', '.join(_core.presets())}) nor a "
            "TOML/JSON file"
        )
    raise TypeError(
        f"config: expected a preset name, a path, a dict or None, got {type(config).__name__}"
    )


def overrides_to_dict(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Keyword overrides (``speed_kn=15``, ``constraint_mode="penalize"``) as a nested dict."""
    out: dict[str, Any] = {}
    for name, value in overrides.items():
        if name not in OVERRIDES:
            close = [k for k in OVERRIDES if name in k or k in name][:5]
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise TypeError(f"unknown keyword argument {name!r}: not a configuration key{hint}")
        sec, key = OVERRIDES[name]
        out.setdefault(sec, {})[key] = value
    return out


def resolve(
    config: Any,
    overrides: Mapping[str, Any],
    max_episode_steps: int | None = None,
    env_configs: Sequence[Mapping[str, Any] | None] | None = None,
    num_envs: int = 1,
) -> list[str]:
    """Complete, validated JSON configurations, one per env."""
    layers = [dumps(_base(config)), dumps(overrides_to_dict(overrides))]
    text = _core.resolve_config_layers_json(layers)
    if max_episode_steps is not None:
        if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)):
            raise TypeError(f"max_episode_steps: expected an int, got {type(max_episode_steps).__name__}")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps: {max_episode_steps} must be >= 1")
        dt = loads(text)["sim"]["dt_s"]
        text = _core.resolve_config_layers_json([text, dumps({"sim": {"episode_s": int(max_episode_steps) * dt}})])
    if env_configs is None:
        return [text] * num_envs
    if len(env_configs) != num_envs:
        raise ValueError(f"env_configs: expected {num_envs} entries, got {len(env_configs)}")
    out = []
    for i, extra in enumerate(env_configs):
        if not extra:
            out.append(text)
            continue
        if not isinstance(extra, Mapping):
            raise TypeError(f"env_configs[{i}]: expected a dict or None, got {type(extra).__name__}")
        try:
            out.append(_core.resolve_config_layers_json([text, dumps(extra)]))
        except ValueError as e:
            raise ValueError(f"env_configs[{i}]: {e}") from None
    return out


def resolve_layers(*layers: Mapping[str, Any]) -> dict[str, Any]:
    """Configuration layers (dicts, each deep-merged over the ones before it, in Rust) as one
    complete, validated configuration."""
    return loads(_core.resolve_config_layers_json([dumps(layer) for layer in layers]))


def dumps(config: Mapping[str, Any]) -> str:
    """A (partial) configuration as JSON text (numpy scalars and arrays as numbers and lists)."""
    return json.dumps(config, default=_json_default)


def as_actions(actions: Any, shape: tuple[int, ...], name: str = "actions") -> np.ndarray:
    """Actions as a C-contiguous float64 array of the given shape, or a clear error."""
    if isinstance(actions, np.ndarray) and actions.dtype == np.float64 and actions.shape == shape:
        return np.ascontiguousarray(actions)
    try:
        arr = np.asarray(actions)
    except Exception as e:  # ragged lists and the like
        raise TypeError(f"{name}: cannot be converted to a float array ({e})") from None
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def base_config(config: Any, constraint: str | None = None) -> dict[str, Any]:
    """The complete configuration of ``config`` (a preset name, a path, a dict or None), with
    ``constraint.mode`` replaced by ``constraint`` if given (validated)."""
    layers: list[Mapping[str, Any]] = [_base(config)]
    if constraint is not None:
        layers.append({"constraint": {"mode": constraint}})
    return resolve_layers(*layers)
