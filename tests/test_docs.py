"""The README and the manual (docs/*.md) as a newcomer uses them: every Python code block runs
as written; every shell command of a code block names a real command — a `finstab` command
line is parsed by the CLI's own parser (some run for hours, so they are parsed, not run), a
script is a file of the checkout; every link to a page or a figure resolves."""

from __future__ import annotations

import re
import shlex
from pathlib import Path
from typing import Any

import pytest
from conftest import requirements_module

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))


def _blocks(lang: str) -> list[tuple[str, int, str]]:
    out = []
    for page in PAGES:
        for k, code in enumerate(re.findall(rf"```{lang}\n(.*?)```", page.read_text(), flags=re.S)):
            out.append((str(page.relative_to(ROOT)), k, code))
    return out


PYTHON = _blocks("python")
SHELL = _blocks("sh")


def test_pages_have_examples() -> None:
    assert len(PYTHON) >= 8 and len(SHELL) >= 5


def _needs_ray(code: str) -> list[Any]:
    """A block that imports Ray runs in the RLlib venv."""
    return [pytest.mark.rllib] if re.search(r"^\s*(import|from) ray\b", code, flags=re.M) else []


@pytest.mark.slow
@pytest.mark.parametrize("page, index, code", [pytest.param(p, k, c, marks=_needs_ray(c)) for p, k, c in PYTHON],
                         ids=[f"{p}[{k}]" for p, k, _ in PYTHON])
def test_python_block_runs(page: str, index: int, code: str, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    exec(compile(code, f"{page}[python {index}]", "exec"), {"__name__": "__docs__"})


def _commands(code: str) -> list[str]:
    """The commands of a shell block: comments and continuations resolved, `&&` and `|`
    split."""
    text = re.sub(r"\\\n\s*", " ", code)
    cmds = []
    for line in text.splitlines():
        line = line.split(" #", 1)[0].strip()
        if not line or line.startswith("#"):
            continue
        for part in re.split(r"&&|\|", line):
            part = part.strip()
            if part:
                cmds.append(part)
    return cmds


@pytest.mark.parametrize("page, index, code", SHELL, ids=[f"{p}[{k}]" for p, k, _ in SHELL])
def test_shell_block_names_real_commands(page: str, index: int, code: str) -> None:
    from finstab.__main__ import build_parser

    parser = build_parser()
    for cmd in _commands(code):
        words = shlex.split(cmd)
        while words and "=" in words[0] and not words[0].startswith("-"):
            words = words[1:]  # VAR=value prefixes
        if words[:3] == ["python", "-m", "finstab"] or words[:1] == ["finstab"]:
            args = words[3:] if words[0] == "python" else words[1:]
            args = [a for a in args if not a.startswith("$(")]
            parser.parse_args(args)  # SystemExit on an unknown command or option
        elif words[:1] in (["pip"], ["cargo"], ["python"], ["tee"], ["cp"], ["cd"], ["ray"], ["minari"]):
            continue
        else:
            assert (ROOT / words[0]).is_file(), f"{page}: {cmd!r}: {words[0]} is not a file of the checkout"


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_links_resolve(page: Path) -> None:
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
        if "://" in target:
            continue
        assert (page.parent / target).exists(), f"{page.relative_to(ROOT)}: {target}"


def _pyproject_bound(package: str) -> str | None:
    """The lower bound finstab's extras give `package` (`name>=X` anywhere in pyproject)."""
    text = (ROOT / "pyproject.toml").read_text()
    pat = re.escape(package).replace("\\-", "[-_]")
    found = set(re.findall(rf'"{pat}(?:\[[^\]]*\])?>=([0-9][0-9.]*)', text, flags=re.IGNORECASE))
    assert len(found) <= 1, f"{package}: extras disagree on its bound: {found}"
    return found.pop() if found else None


def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _client_rows() -> list[list[str]]:
    page = (ROOT / "docs" / "clients.md").read_text()
    rows = [line for line in page.splitlines() if line.startswith("| ") and not line.startswith("| client")]
    assert len(rows) >= 9
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows]
    return [c for c in cells if len(c) == 5]


def _rllib_only() -> set[str]:
    """The packages only the RLlib venv has (Ray's): their rows are checked there."""
    from packaging.requirements import Requirement

    def names(extra: str) -> set[str]:
        return {_canon(Requirement(r).name) for r in requirements_module().requirements(extra)}

    return names("dev-rllib") - names("dev")


def _check_last_run(package: str, last: str) -> None:
    """A row's *last run* is the version this venv (CI's fresh one) has, or says that the row
    was run by hand, and when."""
    from importlib import metadata

    if re.fullmatch(r"by hand, \d{4}-\d\d-\d\d(?: \(.*\))?", last):
        return
    installed = metadata.version(package)
    assert last == installed, (
        f"docs/clients.md: {package} last ran with {last}, this venv has {installed}: the suite runs on the "
        "newest versions the bounds allow; once it passes, update the row's *last run*"
    )


def test_the_client_matrix_matches_the_tests_and_the_extras() -> None:
    """docs/clients.md: every test it names exists; every test of tests/test_clients.py is
    named; each "needs" is pyproject's own bound."""
    import ast

    named: set[tuple[str, str]] = set()
    for cells in _client_rows():
        _, needs, last, _, tests = cells
        refs = re.findall(r"`(test_\w+\.py)::(\w+)`", tests)
        assert refs or last.startswith("by hand"), cells
        named |= set(refs)
        if needs:
            package, bound = re.fullmatch(r"([\w.-]+) ≥ ([0-9.]+)", needs).groups()
            assert _pyproject_bound(package) == bound, f"{package}: page says ≥ {bound}"
    defined: dict[str, set[str]] = {}
    for file in {f for f, _ in named} | {"test_clients.py"}:
        tree = ast.parse((ROOT / "tests" / file).read_text())
        defined[file] = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    missing = sorted(f"{f}::{t}" for f, t in named if t not in defined[f])
    assert not missing, f"docs/clients.md names tests that do not exist: {missing}"
    unnamed = sorted(t for t in defined["test_clients.py"] if t.startswith("test_") and ("test_clients.py", t) not in named)
    assert not unnamed, f"tests/test_clients.py tests missing from docs/clients.md: {unnamed}"


def test_the_client_matrix_last_run_is_this_venvs() -> None:
    """docs/clients.md: each row's "last run" is the version this venv has (the users' venv,
    made anew by every full run; Ray's rows are checked in the RLlib venv, below), or a dated
    run by hand. (scripts/test.sh --lowest leaves it out: that venv is not CI's.)"""
    rllib_only = _rllib_only()
    for _, needs, last, _, _ in _client_rows():
        if needs and _canon(needs.split(" ")[0]) not in rllib_only:
            _check_last_run(needs.split(" ")[0], last)


@pytest.mark.rllib
def test_the_client_matrix_ray_rows_name_the_rllib_venvs_versions() -> None:
    rllib_only = _rllib_only()
    rows = [c for c in _client_rows() if c[1] and _canon(c[1].split(" ")[0]) in rllib_only]
    assert rows, "docs/clients.md has no Ray row"
    for _, needs, last, _, _ in rows:
        _check_last_run(needs.split(" ")[0], last)


def test_the_docs_episode_figures_are_what_todays_code_draws() -> None:
    """The episode plots shown in the docs (`demo` and `plot` lines of scripts/figures.sh)
    carry the fingerprint of what they show; the same commands today must give the same one
    (else: run scripts/figures.sh)."""
    pytest.importorskip("matplotlib")
    from finstab.__main__ import build_parser, demo_figure, plot_figure
    from finstab.plots import episode_fingerprint, stored_fingerprint

    parser = build_parser()
    checked = []
    for line in (ROOT / "scripts" / "figures.sh").read_text().splitlines():
        words = shlex.split(line.split("#")[0]) if line.startswith("python -m finstab ") else []
        if len(words) < 4 or words[3] not in ("demo", "plot"):
            continue
        args = parser.parse_args(words[3:])
        png = ROOT / (args.png if words[3] == "demo" else args.out)
        if words[3] == "demo":
            runs, title = demo_figure(args)
            want = episode_fingerprint(runs, title=title)
        else:
            runs, title, window = plot_figure(args)
            want = episode_fingerprint(runs, title=title, window=window)
        assert stored_fingerprint(png) == want, f"{png.relative_to(ROOT)} is stale: run scripts/figures.sh"
        checked.append(png.name)
    assert checked == ["demo.png", "episode.png"]
