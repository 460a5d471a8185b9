"""What the commands share: the checks that turn a bad argument into one usage line naming
its flag, and the flag of each of finstab's argument names."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from finstab import _core
from finstab._args import bounded_int
from finstab._config import ResolvedConfig

#: A count of envs in one batch (``--episodes``, ``--envs-per-runner``, …).
ENVS = bounded_int(1, _core.MAX_ENVS)


def terminal_text(doc: str) -> str:
    """A docstring as a terminal shows it: reStructuredText's ``code`` markup dropped."""
    return doc.replace("``", "")


#: The arguments of finstab's functions, by the name their errors start with ("episodes: ..."), as the
#: command line spells them.
FLAGS = {
    "config": "--config", "constraint": "--constraint", "episodes": "--episodes", "seed": "--seed",
    "policy": "--policy", "out": "--out", "grid": "--grid", "timesteps": "--timesteps",
    "eval_episodes": "--eval-episodes", "num_env_runners": "--num-env-runners", "envs_per_runner": "--envs-per-runner",
    "address": "--address", "hyperparams": "--hyperparams", "trained_agent": "-i/--trained-agent",
    "rounds": "--rounds", "expert": "--expert", "epochs": "--epochs", "hidden": "--hidden", "run_dirs": "RUN_DIR",
    "references": "--references", "noise": "--noise", "info": "--info", "id": "--id", "dataset": "--dataset",
    "algo": "--algo", "steps": "--steps", "action": "--action", "gamma": "--gamma", "observation": "--observation",
}
#: Seeds SB3 takes (it seeds NumPy's global generator): below 2**32.
SB3_SEEDS = 2**32


def one_line(message: str) -> str:
    return " ".join(message.split())


def argument_error(cmd: str, e: Exception) -> int:
    """Reports an error raised by a command's work that names one of its arguments (its
    message starts with the argument's name, as finstab's errors do) in one line, the name
    as its flag, and returns the exit status 2; any other error is a bug: raised again."""
    name, sep, rest = str(e).partition(": ")
    if not sep or name not in FLAGS:
        raise e
    print(f"finstab {cmd}: {one_line(f'{FLAGS[name]}: {rest}')}", file=sys.stderr)
    return 2


def check_arg(q: argparse.ArgumentParser, flag: str | None, check: Callable[..., Any], *values: Any) -> None:
    """Runs ``check(*values)``; its ValueError becomes ``q``'s usage error (exit status 2),
    its message after ``flag`` (None: the message names the flag itself)."""
    try:
        check(*values)
    except ValueError as e:
        q.error(one_line(str(e) if flag is None else f"{flag}: {e}"))


def checked_config(q: argparse.ArgumentParser, config: Any, constraint: str | None = None,
                   flag: str = "--config") -> ResolvedConfig:
    """The configuration of ``config`` (with ``constraint``) resolved once, the value the
    command passes down, or ``q``'s usage error naming ``flag`` and, for a file whose error does
    not, the file."""
    try:
        return ResolvedConfig.of(config, constraint)
    except ValueError as e:
        msg = str(e).removeprefix("config: ")
        if isinstance(config, str) and config not in msg:
            msg = f"{config}: {msg}"
        q.error(one_line(f"{flag}: {msg}"))


def check_seed(q: argparse.ArgumentParser, seed: int, count: int, limit: int = 2**64) -> None:
    """``q``'s usage error naming ``--seed`` unless the ``count`` seeds from ``seed`` are below
    ``limit`` (the envs' seeds: 2**64; SB3's: :data:`SB3_SEEDS`)."""
    if seed + count > limit:
        seeds = f"the seeds {seed}..{seed + count - 1}" if count > 1 else "it"
        why = "SB3 takes seeds below 2**32" if limit == SB3_SEEDS else f"{seeds} must be below 2**64"
        q.error(f"--seed: {seed} is too large: {why}")


def check_policies(q: argparse.ArgumentParser, names: list[str]) -> None:
    """``q``'s usage error naming ``--policy`` unless every name is a policy (built-in, a
    valid SB3 model zip, an RLlib policy directory): :func:`finstab.policies.check_policy`."""
    from finstab.policies import check_policy

    for name in names:
        check_arg(q, None, check_policy, name, "--policy")


def image_formats() -> set[str] | None:
    """The file extensions matplotlib writes (None without matplotlib)."""
    try:
        from matplotlib.backend_bases import FigureCanvasBase
    except ImportError:
        return None
    return set(FigureCanvasBase.get_supported_filetypes())
