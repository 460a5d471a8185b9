"""Shared helpers for the pytest suites."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pytest

# Ray starts its workers at nice 15 (its `worker_niceness`), so on a busy machine any nice-0
# process beside the suite starves the test clusters' env runners (measured: ~4 % CPU each against
# two busy loops' 93 %, and the two-node test never finishing). The tests' clusters run their
# workers at the suite's own priority; the raylets and the subprocesses the tests start inherit it.
os.environ.setdefault("RAY_worker_niceness", "0")

try:  # the test extras; the core's tests run without them
    import torch
except ImportError:  # pragma: no cover
    pass
else:
    # One torch thread, as `finstab train` and the RLlib workers use: the networks here are
    # small, and torch's default of a thread per core makes each update several times slower.
    torch.set_num_threads(1)


def pytest_collection_modifyitems(config: Any, items: list[Any]) -> None:
    """Tests marked ``rllib`` need Ray, which the users' test venv does not have (Ray pins its
    own Gymnasium): scripts/test.sh runs them in its RLlib venv; elsewhere they are skipped,
    saying so."""
    import importlib.util

    if importlib.util.find_spec("ray") is not None:
        return
    skip = pytest.mark.skip(reason="needs Ray RLlib (pip install '.[dev-rllib]'): scripts/test.sh runs it in its RLlib venv")
    for item in items:
        if "rllib" in item.keywords:
            item.add_marker(skip)


def requirements_module() -> Any:
    """scripts/requirements.py (finstab's requirements with extras, which scripts/test.sh
    makes its venvs from) as a module: ``requirements(*extras)``, ``extras``."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "requirements.py"
    spec = importlib.util.spec_from_file_location("_requirements", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def assert_python_loop_is_the_rust_evaluation(policy: Any, config: Any, num_envs: int, seed: int) -> dict[str, Any]:
    """A built-in ``policy`` driven through ``predict`` in a Python loop over a
    ``FinStabVectorEnv`` on ``config`` (reset with ``seed``) gives each env's first episode the
    roll reduction that its Rust ``evaluate`` (of a fresh policy made the same way) reports;
    returns that evaluation."""
    from finstab import FinStabVectorEnv
    from finstab.baselines import SEEDED, make_policy

    want = make_policy(policy, num_envs, config).evaluate(episodes=1, seed=seed)
    pol = make_policy(policy, num_envs, config, **({"seed": seed} if policy in SEEDED else {}))
    env = FinStabVectorEnv(num_envs, config)
    o, _ = env.reset(seed=seed)
    starts = np.ones(num_envs, bool)
    got: dict[int, float] = {}
    while len(got) < num_envs:
        a, _ = pol.predict(o, episode_start=starts)
        o, _, te, tr, info = env.step(a)
        starts = te | tr
        for i in np.flatnonzero(starts):
            got.setdefault(int(i), float(info["roll_reduction"][i]))
    for e, x in zip(want["env"], want["roll_reduction"]):
        assert got[int(e)] == x, f"env {e}: {got[int(e)]} in Python, {x} in Rust"
    return want


def action_sequence(num_envs: int, steps: int, seed: int = 0) -> np.ndarray:
    """Random actions, some outside [-1, 1] (clipped by the env)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.3, 1.3, size=(steps, num_envs, 2)).astype(np.float32)


@pytest.fixture
def busy() -> dict[str, Any]:
    return busy_config()


#: A Python run in which only the distributions one set of finstab's extras installs can be
#: imported: finstab's base dependencies, those extras' requirements, and all that they require
#: in turn (by the installed packages' metadata). Every other installed distribution is hidden
#: from the import system as if it were not installed (a vendored copy, Ray's
#: ``thirdparty_files``, stays visible). Then ``python -m finstab ARGS``, or a file of Python.
_ONLY_EXTRAS = r'''
import json, re, sys, tomllib
from importlib import metadata
from packaging.requirements import Requirement

pyproject, extras, what, arg = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
with open(pyproject, "rb") as f:
    project = tomllib.load(f)["project"]
todo = [Requirement(r) for r in project["dependencies"]]
for e in extras:
    todo += [Requirement(r) for r in project["optional-dependencies"][e]]

def canon(name):
    return re.sub(r"[-_.]+", "-", name).lower()

seen = set()
while todo:
    req = todo.pop()
    if (canon(req.name), frozenset(req.extras)) in seen:
        continue
    seen.add((canon(req.name), frozenset(req.extras)))
    try:
        requires = metadata.distribution(req.name).requires or []
    except metadata.PackageNotFoundError:
        continue
    for r in map(Requirement, requires):
        if r.marker is None or any(r.marker.evaluate({"extra": x}) for x in (req.extras or {""})):
            todo.append(r)
allowed = {name for name, _ in seen} | {"finstab", "pip", "setuptools", "packaging"}
hidden = {mod for mod, dists in metadata.packages_distributions().items()
          if mod not in sys.stdlib_module_names and not any(canon(d) in allowed for d in dists)}

class Hide:
    def __init__(self, finder):
        self.finder = finder

    def find_spec(self, name, path=None, target=None):
        find = getattr(self.finder, "find_spec", None)
        spec = find(name, path, target) if find else None
        if spec is not None and name.partition(".")[0] in hidden and "thirdparty_files" not in str(spec.origin):
            return None
        return spec

    def __getattr__(self, attr):
        return getattr(self.finder, attr)

sys.meta_path[:] = [Hide(f) for f in sys.meta_path]
if what == "file":
    with open(arg) as f:
        code = f.read()
    exec(compile(code, arg, "exec"), {"__name__": "__main__"})
else:
    from finstab.__main__ import main
    sys.argv = ["finstab", *arg]
    sys.exit(main(arg))
'''


def run_with_only_extras(extras: list[str], args: list[str] | None = None, code: str | None = None, *,
                         cwd: Any, timeout: float = 600) -> Any:
    """Runs ``python -m finstab ARGS`` (or ``code``) in a subprocess that can import only what
    ``pip install ".[EXTRAS]"`` installs (see ``_ONLY_EXTRAS``); returns the completed process
    (``returncode``, ``stdout``, ``stderr``). Skips on Python 3.10 (no ``tomllib``)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    pytest.importorskip("tomllib")
    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    if code is not None:
        path = Path(cwd) / "block.py"
        path.write_text(code)
        what, arg = "file", json.dumps(str(path))
    else:
        what, arg = "cli", json.dumps(list(args or []))
    return subprocess.run([sys.executable, "-c", _ONLY_EXTRAS, str(pyproject), json.dumps(extras), what, arg],
                          cwd=cwd, capture_output=True, text=True, timeout=timeout)
