"""Checks of command-line arguments (``finstab COMMAND ...``), shared by every command.

- argparse ``type=`` functions for numbers (:func:`positive_int`, :func:`non_negative_int`,
  :func:`bounded_int`, :func:`finite_float`, :func:`positive_float`,
  :func:`non_negative_float`): they raise ``argparse.ArgumentTypeError``, which argparse
  reports as ``finstab CMD: error: argument --flag: 0 is not a positive integer`` after the
  usage line, with exit status 2;
- :func:`json_object`, a JSON object given on the command line (a controller's options);
- checks of output paths (:func:`check_output_dir`, :func:`check_output_file`), run before
  any long work starts: a ValueError whose message names the path and the cause, for the
  caller to report with its flag (``parser.error(f"--out: {e}")``). They look at the file
  system only; nothing is created.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

__all__ = [
    "bounded_int",
    "check_output_dir",
    "check_output_file",
    "finite_float",
    "json_object",
    "non_negative_float",
    "non_negative_int",
    "positive_float",
    "positive_int",
]


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number")
    return value


def json_object(text: str) -> dict[str, Any]:
    """``text`` as a JSON object (an argparse ``type=``: ``'{"horizon_s": 2}'``)."""
    try:
        value = json.loads(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON ({e})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text!r} is not a JSON object ({{\"key\": value, ...}})")
    return value


def _at_least(text: str, value: int, lo: int) -> None:
    if value < lo:
        what = {0: "a non-negative integer", 1: "a positive integer"}.get(lo, f"an integer ≥ {lo}")
        raise argparse.ArgumentTypeError(f"{text} is not {what}")


def positive_int(text: str) -> int:
    """``text`` as an int ≥ 1 (an argparse ``type=``: counts of episodes, envs, steps …)."""
    value = _int(text)
    _at_least(text, value, 1)
    return value


def non_negative_int(text: str) -> int:
    """``text`` as an int ≥ 0 (an argparse ``type=``: seeds, counts where 0 means none)."""
    value = _int(text)
    _at_least(text, value, 0)
    return value


def bounded_int(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse ``type=`` for an int in [``lo``, ``hi``] (``bounded_int(1, MAX_ENVS)``)."""

    def parse(text: str) -> int:
        value = _int(text)
        _at_least(text, value, lo)
        if value > hi:
            raise argparse.ArgumentTypeError(f"{text} is above the maximum, {hi}")
        return value

    return parse


def finite_float(text: str) -> float:
    """``text`` as a finite float (an argparse ``type=``; NaN and ±inf are refused)."""
    return _float(text)


def positive_float(text: str) -> float:
    """``text`` as a finite float > 0 (an argparse ``type=``: durations, lengths …)."""
    value = _float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text} is not a positive number")
    return value


def non_negative_float(text: str) -> float:
    """``text`` as a finite float ≥ 0 (an argparse ``type=``: timeouts where 0 means never …)."""
    value = _float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text} is not a non-negative number")
    return value


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError as e:  # an unreadable directory on the way
        raise ValueError(f"{path}: {e.strerror or e}") from None


def _writable_dir(directory: Path, target: str | Path) -> None:
    """``directory`` (which will hold ``target``) exists as a writable directory or can be
    created: its nearest existing ancestor is a writable directory."""
    d = directory
    while not _exists(d):
        d = d.parent
    if not d.is_dir():
        raise ValueError(f"cannot create {target}: {d} is not a directory")
    if not os.access(d, os.W_OK | os.X_OK):
        raise ValueError(f"cannot create {target}: {d} is not writable")


def check_output_dir(path: str | Path) -> None:
    """A ValueError naming ``path`` and the cause unless it is a writable directory or one
    that can be created (an existing file, or an ancestor that is a file or not writable,
    is refused)."""
    p = Path(path)
    if _exists(p):
        if not p.is_dir():
            raise ValueError(f"{path} exists and is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise ValueError(f"{path}: the directory is not writable")
        return
    _writable_dir(p.parent, path)


def check_output_file(path: str | Path, suffixes: Collection[str] | None = None) -> None:
    """A ValueError naming ``path`` and the cause unless a file can be written there: not a
    directory, not an existing file that is not writable, in a directory that exists or can be
    created, and, if ``suffixes`` is given (lower-case, without the dot: ``{"png", "pdf"}``),
    with one of those extensions."""
    p = Path(path)
    if _exists(p) and p.is_dir():
        raise ValueError(f"{path} is a directory, not a file")
    if suffixes is not None and p.suffix.lower().lstrip(".") not in suffixes:
        kinds = ", ".join(f".{s}" for s in sorted(suffixes))
        raise ValueError(f"{path}: the file name must end in one of {kinds}")
    if _exists(p) and not os.access(p, os.W_OK):
        raise ValueError(f"{path}: the file is not writable")
    _writable_dir(p.parent, path)
