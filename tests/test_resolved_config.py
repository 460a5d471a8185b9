"""A configuration is resolved once, at the edge, into a `ResolvedConfig` that every layer
below takes as it is (issue 40.4)."""

from __future__ import annotations

import pickle
from typing import Any

import numpy as np
import pytest

from finstab import FinStabEnv, FinStabVectorEnv, ResolvedConfig, _core
from finstab._config import base_config


def test_a_resolved_config_is_an_immutable_hashable_picklable_value() -> None:
    a = ResolvedConfig.of("train")
    b = ResolvedConfig.of({"preset": "train"})
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert ResolvedConfig.of(a) is a  # resolving a value is the value
    assert pickle.loads(pickle.dumps(a)) == a
    with pytest.raises(AttributeError):
        a.json = "{}"  # type: ignore[misc]
    d = a.to_dict()
    d["sim"]["dt_s"] = 1.0  # a copy: the value does not change
    assert a.to_dict()["sim"]["dt_s"] != 1.0 and a.to_dict() == base_config("train")
    p = a.with_layers({"constraint": {"mode": "penalize"}})
    assert p != a and p == ResolvedConfig.of("train", "penalize") and p.to_dict()["constraint"]["mode"] == "penalize"
    assert a.with_layers() is a and "train" in repr(a)
    with pytest.raises(ValueError, match=r"sim\.dt_s"):
        a.with_layers({"sim": {"dt_s": -1.0}})
    with pytest.raises(ValueError, match="neither a preset"):
        ResolvedConfig.of("no-such-preset")


def test_every_front_end_takes_the_value_and_gives_the_same_episodes() -> None:
    raw: dict[str, Any] = {"preset": "smoke", "waves": {"sea_state": 6}}
    value = ResolvedConfig.of(raw)
    for make in (lambda c: FinStabVectorEnv(2, c, speed_kn=9.0), lambda c: FinStabVectorEnv(2, c)):
        x, y = make(raw), make(value)
        assert x.config(0) == y.config(0)
        ox, _ = x.reset(seed=3)
        oy, _ = y.reset(seed=3)
        for _ in range(5):
            a = np.full((2, 2), 0.2, np.float32)
            ox = x.step(a)[0]
            oy = y.step(a)[0]
        assert np.array_equal(ox, oy)
    assert FinStabEnv(value).config == FinStabEnv(raw).config
    from finstab.baselines import PidPolicy

    r1 = PidPolicy(2, raw).evaluate(episodes=1, seed=0)
    r2 = PidPolicy(2, value).evaluate(episodes=1, seed=0)
    assert np.array_equal(r1["roll_reduction"], r2["roll_reduction"])


def test_the_layers_below_an_edge_never_resolve_the_users_config_again(monkeypatch) -> None:
    """`rl.evaluate` resolves its `config` once; every later merge in Rust starts from that
    value's JSON (the per-env layers of the grid over it), never from the user's argument."""
    from finstab import _config
    from finstab.rl import evaluate

    calls: list[list[str]] = []
    real = _core.resolve_config_layers_json

    def counting(layers: list[str]) -> str:
        calls.append(list(layers))
        return real(layers)

    monkeypatch.setattr(_config._core, "resolve_config_layers_json", counting)
    value = ResolvedConfig.of("smoke")
    calls.clear()
    _config._merged.cache_clear()  # merges are remembered: count them from none
    evaluate(["pid", "passive"], value, episodes=1, grid="default", bound=False)
    assert calls, "the per-env layers are merged in Rust"
    assert all(layers[0] == value.json for layers in calls), [c[0][:60] for c in calls]
    merges = len(calls)
    calls.clear()
    evaluate(["pid", "passive"], value, episodes=1, grid="default", bound=False)
    assert len(calls) < merges, "a grid's per-env merges over one value are remembered"
    calls.clear()
    evaluate(["pid", "passive"], "smoke", episodes=1, grid="default", bound=False)
    first = [layers for layers in calls if layers[0] != value.json]
    assert len(first) == 1, "the user's argument is resolved once, at the edge"
