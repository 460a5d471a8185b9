"""Prints the requirements of finstab with the given extras, one per line: the dependencies
and every extra's, with the extras' references to finstab's own extras
(``finstab[tests,sb3]``) expanded. scripts/test.sh resolves its test venvs from this list
before the extension is built.

    python scripts/requirements.py dev
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

try:
    import tomllib
except ImportError:  # Python 3.10
    sys.exit("scripts/requirements.py needs Python >= 3.11 (tomllib)")

project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
extras: dict[str, list[str]] = project["optional-dependencies"]


def expand(extra: str, seen: set[str]) -> list[str]:
    if extra not in extras:
        raise SystemExit(f"scripts/requirements.py: pyproject.toml has no extra {extra!r} (it has: {', '.join(extras)})")
    if extra in seen:
        return []
    seen.add(extra)
    out = []
    for req in extras[extra]:
        own = re.fullmatch(rf"{project['name']}\[([^\]]*)\]", req.strip())
        if own:
            for name in own.group(1).split(","):
                out += expand(name.strip(), seen)
        else:
            out.append(req)
    return out


def requirements(*names: str) -> list[str]:
    """finstab's requirements with the extras ``names``, references to its own extras
    expanded, each once, in order."""
    seen: set[str] = set()
    reqs = list(project["dependencies"])
    for name in names:
        reqs += expand(name, seen)
    return list(dict.fromkeys(reqs))


if __name__ == "__main__":
    print("\n".join(requirements(*sys.argv[1:])))
