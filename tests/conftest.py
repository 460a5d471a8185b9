"""Shared helpers for the pytest suites."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

try:  # the test extras; the core's tests run without them
    import torch
except ImportError:  # pragma: no cover
    pass
else:
    # One torch thread, as `finstab train` and the RLlib workers use: the networks here are
    # small, and torch's default of a thread per core makes each update several times slower.
    torch.set_num_threads(1)


def busy_config() -> dict[str, Any]:
    """Short episodes, frequent obstacles, random seas and some capsizes: many autoresets."""
    return {
        "preset": "train",
        "sim": {"episode_s": 6.0, "capsize_deg": 20.0},
        "initial": {"roll_rad": [-0.3, 0.3]},
        "waves": {"sea_state": [5, 6], "slope_factor": [1.0, 2.0]},
        "obstacles": {"mean_gap_s": [0.0, 3.0]},
        "uncertainty": {"hull_spread": 0.1},
    }


def assert_info_equal(a: dict[str, Any], b: dict[str, Any], path: str = "info") -> None:
    """Two Gymnasium vector infos are identical: keys, dtypes, shapes and values."""
    assert set(a) == set(b), f"{path}: keys differ: {sorted(set(a) ^ set(b))}"
    for k in a:
        x, y = a[k], b[k]
        where = f"{path}[{k!r}]"
        if isinstance(x, dict):
            assert isinstance(y, dict), where
            assert_info_equal(x, y, where)
        elif isinstance(x, np.ndarray) and x.dtype == object:
            assert isinstance(y, np.ndarray) and y.dtype == object, where
            assert x.shape == y.shape, where
            for i, (u, v) in enumerate(zip(x, y)):
                if u is None or v is None:
                    assert u is None and v is None, f"{where}[{i}]"
                else:
                    assert_array_identical(u, v, f"{where}[{i}]")
        else:
            assert_array_identical(np.asarray(x), np.asarray(y), where)


def assert_array_identical(x: np.ndarray, y: np.ndarray, where: str = "") -> None:
    assert x.dtype == y.dtype, f"{where}: dtype {x.dtype} vs {y.dtype}"
    assert x.shape == y.shape, f"{where}: shape {x.shape} vs {y.shape}"
    assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{where}: values differ"


def action_sequence(num_envs: int, steps: int, seed: int = 0) -> np.ndarray:
    """Random actions, some outside [-1, 1] (clipped by the env)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.3, 1.3, size=(steps, num_envs, 2)).astype(np.float32)


@pytest.fixture
def busy() -> dict[str, Any]:
    return busy_config()
