"""Turning the ``config=`` argument, keyword overrides and per-env overrides into validated
JSON configurations (merged and validated in Rust), with errors that name the key.

A configuration is resolved once, at the edge (a constructor, a command, a public function),
into a :class:`ResolvedConfig`: an immutable, hashable, picklable value that holds the
complete configuration's JSON. Every layer below takes that value as its ``config`` and
reads it without resolving it again (no JSON round trip through Rust)."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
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


@functools.lru_cache(maxsize=1024)
def _merged(layers: tuple[str, ...]) -> str:
    """JSON layers merged and validated in Rust, remembered: the per-env layers of an
    evaluation grid over one resolved configuration are merged once for all its policies (a
    refused merge raises, and is not remembered)."""
    return _core.resolve_config_layers_json(list(layers))


def _merge(*layers: Mapping[str, Any] | ResolvedConfig) -> str:
    """Layers (dicts, or a :class:`ResolvedConfig` as its JSON) merged in Rust, each over the
    ones before it: the complete configuration's JSON text."""
    return _merged(tuple(dumps(layer) for layer in layers))


@dataclasses.dataclass(frozen=True)
class ResolvedConfig:
    """A complete, validated configuration: the value every layer passes down.

    Made once from whatever a user gives (:meth:`of`: a preset name, a TOML/JSON path, a
    dict, None, or a ResolvedConfig, which is returned as it is); immutable, hashable and
    equal by its canonical JSON (Rust's serialisation of the complete configuration),
    picklable (for subprocess vector envs and Ray). Every function that takes ``config=``
    takes one, and reads it without resolving it again. :meth:`to_dict` is a fresh, mutable
    copy; :meth:`with_layers` a new value with (partial) layers merged over this one."""

    #: The complete configuration as JSON text.
    json: str

    @classmethod
    def of(cls, config: Any = None, constraint: str | None = None) -> ResolvedConfig:
        """``config`` resolved (merged over its preset and validated in Rust), with
        ``constraint.mode`` set to ``constraint`` if given. A ResolvedConfig without a
        constraint to set is returned as it is."""
        if isinstance(config, ResolvedConfig):
            return config if constraint is None else config.with_layers({"constraint": {"mode": constraint}})
        layers = [_base(config)]
        if constraint is not None:
            layers.append({"constraint": {"mode": constraint}})
        return cls(_merge(*layers))

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a new dict (a copy: changing it changes nothing here)."""
        return loads(self.json)

    def with_layers(self, *layers: Mapping[str, Any]) -> ResolvedConfig:
        """A new value: these (partial) layers merged over this configuration, validated."""
        if not layers:
            return self
        return ResolvedConfig(_merge(self, *layers))

    def __repr__(self) -> str:
        d = self.to_dict()
        return f"ResolvedConfig(preset={d.get('preset')!r}, constraint={d['constraint']['mode']!r})"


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

#: Every configuration key as its Rust field declares it (``config::settings``), by dotted
#: path: ``description``, ``unit``, ``valid`` (the range's text or None), ``shared`` (every
#: env of a batch must agree), ``shapes_observation``, ``sampled``, ``nullable``, ``default``.
SETTINGS: dict[str, dict[str, Any]] = {s["path"]: s for s in json.loads(_core.config_settings_json())}

#: Largest integer a configuration value may be (JSON numbers beyond it lose precision).
_MAX_INT = 2**63 - 1


def _range_hint(path: str) -> str:
    r = _core.config_valid_range(path) if path else None
    return f" (valid: {r})" if r else ""


def _plain(value: Any, path: str) -> Any:
    """A configuration value as plain JSON types (numpy scalars and arrays, tuples and sets
    as numbers and lists), or a ValueError/TypeError naming the key ``path``: non-finite and
    huge numbers, and values of other types, are refused here rather than as unreadable JSON."""
    where = path or "config"
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: keys must be strings, got {type(k).__name__} {k!r}")
            out[k] = _plain(v, f"{path}.{k}" if path else k)
        return out
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple, set)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        if abs(value) > _MAX_INT:
            raise ValueError(
                f"{where}: an integer of {value.bit_length()} bits is too large a number{_range_hint(path)}"
            )
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{where}: {value} is not a finite number{_range_hint(path)}")
        return value
    raise TypeError(
        f"{where}: expected a number, a string, a bool, a list or a dict, got "
        f"{type(value).__name__} {value!r}{_range_hint(path)}"
    )


def dumps(config: Mapping[str, Any] | ResolvedConfig) -> str:
    """A (partial) configuration as JSON text (see :func:`_plain` for what is refused); a
    :class:`ResolvedConfig`'s own."""
    if isinstance(config, ResolvedConfig):
        return config.json
    return json.dumps(_plain(config, ""))


def nested(config: Mapping[str, Any], owner: str = "FinStabEnv") -> dict[str, Any]:
    """A configuration mapping as a nested layer. Its sections (``{"waves": {"hs_m": 5}}``)
    and ``preset`` stay as they are; keys by their keyword names, flat (``sea_state``,
    ``waves_hs_m``: what RLlib's ``env_config`` and other flat dicts hold), move into their
    sections. A key set both ways, or by two names, is refused naming both. ``fins`` is the
    section when its value is a mapping, else ``obstacles.fins``."""
    out: dict[str, Any] = {}
    flat: dict[str, Any] = {}
    for k, v in config.items():
        if isinstance(k, str) and k in OVERRIDES and not (k in _SECTIONS and isinstance(v, Mapping)):
            flat[k] = v
        elif isinstance(k, str) and k != "preset" and k not in _SECTIONS:
            close = [n for n in OVERRIDES if k in n or n in k][:5]
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ValueError(
                f"unknown config key `{k}` (expected a section: preset, {', '.join(_SECTIONS)}; or a "
                f"key by its keyword name, such as sea_state or speed_kn{hint})"
            )
        else:  # a section or `preset` (their contents are checked in Rust)
            out[k] = v
    if not flat:
        return out
    seen: dict[tuple[str, str], str] = {}
    for name in flat:
        if OVERRIDES[name] in seen:
            sec, key = OVERRIDES[name]
            raise ValueError(f"config: keys {seen[OVERRIDES[name]]!r} and {name!r} both set {sec}.{key}")
        seen[OVERRIDES[name]] = name
    for sec, keys in overrides_to_dict(flat, owner).items():
        section = out.get(sec, {})
        if not isinstance(section, Mapping):
            raise TypeError(f"config: {sec!r} must be a dict (it is a section), got {type(section).__name__}")
        for key in keys:
            if key in section:
                name = next(n for n in flat if OVERRIDES[n] == (sec, key))
                raise ValueError(f"config: {name!r} and {sec!r}: {{{key!r}: ...}} both set {sec}.{key}")
        out[sec] = {**section, **keys}
    return out


def _base(config: Any) -> dict[str, Any]:
    """The user's config as a (partial) dict: a layer, not yet merged into its preset.

    A mapping with a ``config`` key holds the constructors' keyword arguments, as an
    RLlib ``env_config`` does on the id path (``{"config": "smoke", "sea_state": 6}``):
    ``config`` is the configuration (a preset name, a path, a dict) and the other keys
    override it by their keyword names, as ``FinStabEnv("smoke", sea_state=6)``."""
    if config is None:
        return {}
    if isinstance(config, ResolvedConfig):
        return config.to_dict()
    if isinstance(config, Mapping) and "config" in config:
        rest = {k: v for k, v in config.items() if k != "config"}
        if "preset" in rest:
            raise ValueError("config: keys 'config' and 'preset' both choose the base configuration")
        return resolve_layers(_base(config["config"]), nested(rest))
    if isinstance(config, Mapping):
        return nested(config)
    if isinstance(config, (str, os.PathLike)):
        text = os.fspath(config)
        if text in _core.presets():
            return {"preset": text}
        if os.path.exists(text) or text.endswith((".toml", ".json")):
            return loads(_core.load_config_layer_json(text))
        raise ValueError(
            f"config: {text!r} is neither a preset ({', '.join(_core.presets())}) nor a "
            "TOML/JSON file"
        )
    raise TypeError(
        f"config: expected a preset name, a path, a dict or None, got {type(config).__name__}"
    )


def overrides_to_dict(overrides: Mapping[str, Any], owner: str = "FinStabEnv") -> dict[str, Any]:
    """Keyword overrides (``speed_kn=15``, ``constraint_mode="penalize"``) as a nested dict.

    An unknown name raises Python's own ``TypeError`` wording (``owner.__init__() got an
    unexpected keyword argument 'name'``), which clients that probe optional keywords (such
    as TorchRL's ``frameskip``) recognise; two names for the same key are refused."""
    out: dict[str, Any] = {}
    given: dict[tuple[str, str], str] = {}
    for name, value in overrides.items():
        if name not in OVERRIDES:
            close = [k for k in OVERRIDES if name in k or k in name][:5]
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise TypeError(
                f"{owner}.__init__() got an unexpected keyword argument '{name}' (not a "
                f"configuration key{hint})"
            )
        sec, key = OVERRIDES[name]
        if (sec, key) in given:
            raise TypeError(
                f"{owner}.__init__(): keyword arguments '{given[(sec, key)]}' and '{name}' both "
                f"set {sec}.{key}"
            )
        given[(sec, key)] = name
        out.setdefault(sec, {})[key] = value
    return out


def constructor_keys(
    config: Any, given: dict[str, Any], defaults: Mapping[str, Any], owner: str
) -> tuple[Any, dict[str, Any]]:
    """A front end's own keyword arguments (``render_mode``, ``max_episode_steps`` …) taken out
    of a configuration mapping that holds them beside configuration keys (RLlib hands an env
    class its whole ``env_config`` as ``config``). Returns the mapping without them and the
    keywords ``given`` with them applied; a keyword passed both ways with different values is
    refused naming both. Other ``config`` values pass through unchanged."""
    if not isinstance(config, Mapping) or not any(k in defaults for k in config):
        return config, given
    out = dict(given)
    for k in defaults:
        if k in config:
            if given[k] != defaults[k] and given[k] != config[k]:
                raise TypeError(
                    f"{owner}.__init__(): {k} given both as a keyword argument ({given[k]!r}) and in "
                    f"config ({config[k]!r})"
                )
            out[k] = config[k]
    return {k: v for k, v in config.items() if k not in defaults}, out


def check_max_episode_steps(max_episode_steps: Any) -> int:
    """``max_episode_steps`` as an int >= 1 (the episode length ``sim.episode_s`` = steps ×
    ``sim.dt_s`` is then validated in Rust), or a TypeError/ValueError naming it."""
    if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)):
        raise TypeError(f"max_episode_steps: expected an int, got {type(max_episode_steps).__name__}")
    n = int(max_episode_steps)
    if not 1 <= n <= _MAX_INT:
        raise ValueError(f"max_episode_steps: {n} is outside [1, 2**63 - 1]")
    return n


def resolve(
    config: Any,
    overrides: Mapping[str, Any],
    max_episode_steps: int | None = None,
    env_configs: Sequence[Mapping[str, Any] | None] | None = None,
    num_envs: int = 1,
    owner: str = "FinStabEnv",
) -> tuple[list[str], np.ndarray]:
    """Validated JSON configurations: the distinct ones and, per env, the index of its own
    (no copy per env, whatever ``num_envs``).

    Every env's configuration is its layers merged in this order: the preset, ``config``,
    the keyword ``overrides``, ``max_episode_steps``, then ``env_configs[i]``. A ``preset`` key
    in ``env_configs[i]`` (or in ``config``) chooses the preset under all of them."""
    resolved = isinstance(config, ResolvedConfig)
    layers = [dumps(config if resolved else _base(config))]
    if overrides:
        layers.append(dumps(overrides_to_dict(overrides, owner)))
    # A resolved configuration alone is its own text: no second round trip through Rust.
    text = layers[0] if resolved and len(layers) == 1 else _merged(tuple(layers))
    if max_episode_steps is not None:
        steps = check_max_episode_steps(max_episode_steps)
        dt = loads(text)["sim"]["dt_s"]
        layers.append(dumps({"sim": {"episode_s": steps * dt}}))
        try:
            text = _merged(tuple(layers))
        except ValueError as e:
            raise ValueError(f"max_episode_steps: {steps} steps of {dt} s: {e}") from None
    if env_configs is None:
        return [text], np.zeros(num_envs, np.uint32)
    if isinstance(env_configs, (str, bytes, Mapping)) or not isinstance(env_configs, Sequence):
        raise TypeError(f"env_configs: expected a list of dicts or None, got {type(env_configs).__name__}")
    if len(env_configs) != num_envs:
        raise ValueError(f"env_configs: expected {num_envs} entries, got {len(env_configs)}")
    texts = [text]
    seen: dict[str, int] = {}
    index = np.zeros(num_envs, np.uint32)
    for i, extra in enumerate(env_configs):
        if not extra:
            continue
        if not isinstance(extra, Mapping):
            raise TypeError(f"env_configs[{i}]: expected a dict or None, got {type(extra).__name__}")
        try:
            layer = dumps(extra)
        except (TypeError, ValueError) as e:
            raise type(e)(f"env_configs[{i}]: {e}") from None
        if layer not in seen:
            try:
                texts.append(_merged((*layers, layer)))
            except ValueError as e:
                raise ValueError(f"env_configs[{i}]: {e}") from None
            seen[layer] = len(texts) - 1
        index[i] = seen[layer]
    return texts, index


def resolve_layers(*layers: Mapping[str, Any] | ResolvedConfig) -> dict[str, Any]:
    """Configuration layers (dicts, each deep-merged over the ones before it, in Rust) as one
    complete, validated configuration."""
    return loads(_merge(*layers))


def base_config(config: Any, constraint: str | None = None) -> dict[str, Any]:
    """The complete configuration of ``config`` (a preset name, a path, a dict, None or a
    :class:`ResolvedConfig`), with ``constraint.mode`` replaced by ``constraint`` if given
    (validated), as a new dict: :meth:`ResolvedConfig.of`'s, copied."""
    return ResolvedConfig.of(config, constraint).to_dict()
