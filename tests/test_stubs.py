"""The `.pyi` stubs match the compiled module (mypy.stubtest), and the package type-checks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mypy")

PKG = Path(__file__).resolve().parents[1] / "py-bindings" / "python"


@pytest.mark.slow
def test_stubtest_core() -> None:
    env = dict(os.environ, MYPYPATH=str(PKG))
    r = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "--mypy-config-file", str(PKG.parents[1] / "pyproject.toml"), "finstab._core"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.slow
def test_package_type_checks() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--ignore-missing-imports", "--no-error-summary", str(PKG / "finstab")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def _typed_dict_keys(name: str) -> list[str]:
    """The keys of a TypedDict of ``_core.pyi`` (with those of its bases), in order."""
    import ast

    tree = ast.parse((PKG / "finstab" / "_core.pyi").read_text())
    classes = {c.name: c for c in tree.body if isinstance(c, ast.ClassDef)}
    c = classes[name]
    keys: list[str] = []
    for base in c.bases:
        if isinstance(base, ast.Name) and base.id in classes:
            keys += _typed_dict_keys(base.id)
    keys += [a.target.id for a in c.body if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name)]
    return keys


def test_typed_records_match_the_cores_field_lists() -> None:
    from finstab import FinStabEnv, _core

    assert _typed_dict_keys("EpisodeStats") == list(_core.EPISODE_KEYS)
    assert _typed_dict_keys("StepInfo") == list(_core.INFO_KEYS) + list(_core.EPISODE_KEYS)
    assert _typed_dict_keys("EpisodeParams") == list(_core.EPISODE_PARAM_KEYS)
    env = FinStabEnv(episode_s=1.0, obstacles_enabled=True, mean_gap_s=0.0)
    _, info = env.reset(seed=0)
    assert list(info) == list(_core.INFO_KEYS)
    assert list(env.episode_params()) == list(_core.EPISODE_PARAM_KEYS)
    enc = env.encounter()
    assert enc is not None and list(enc) == _typed_dict_keys("Encounter")
    for _ in range(10):
        *_, info = env.step(env.action_space.sample())
    assert list(info) == list(_core.INFO_KEYS) + list(_core.EPISODE_KEYS)
    with _core.Server(address="127.0.0.1:0") as server:  # every field of the Rust Stats
        assert sorted(server.stats()) == sorted(_typed_dict_keys("ServerStats"))
