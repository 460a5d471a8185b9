"""The `.pyi` stubs match the compiled module (mypy.stubtest), and the package type-checks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mypy")

PKG = Path(__file__).resolve().parents[1] / "py-bindings" / "python"


def test_stubtest_core() -> None:
    env = dict(os.environ, MYPYPATH=str(PKG))
    r = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "finstab._core"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_package_type_checks() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--ignore-missing-imports", "--no-error-summary", str(PKG / "finstab")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
