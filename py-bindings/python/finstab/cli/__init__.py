"""Command line of finstab: ``finstab COMMAND ...`` (also ``python -m finstab ...``; ``finstab
--version``; ``finstab COMMAND --help`` for a command's flags).

One module per command (:data:`COMMANDS`), each with its ``NAME``, ``HELP`` (the line of
``finstab --help``), its docstring (the paragraph of ``finstab --help``'s description, which
:func:`description` assembles), ``add_arguments(parser)`` and ``run(args, parser)``: the
command's checks (a usage error naming the flag, before any work) and its work. What the
commands share is in :mod:`finstab.cli._common`.
"""

from __future__ import annotations

import argparse
import sys
from types import ModuleType

from finstab import _core
from finstab.cli import bench, curves, dataset, demo, evaluate, imitate, offline, plot, reproduce, serve, train
from finstab.cli._common import terminal_text

__all__ = ["COMMANDS", "build_parser", "cli", "description", "main"]

#: The commands, in the order ``finstab --help`` lists them; ``demo`` is the default.
COMMANDS: tuple[ModuleType, ...] = (demo, reproduce, bench, train, imitate, evaluate, plot, curves, dataset,
                                    offline, serve)

_FOOTER = """A mistake in the arguments (a count that is not positive, a missing or corrupt input file, an
output path that cannot be written …) is refused before any work starts: one line on stderr
naming the flag and the cause, exit status 2."""


def description() -> str:
    """``finstab --help``'s description, from the commands' docstrings: one paragraph each."""
    names = ",".join(c.NAME for c in COMMANDS)
    head = (f"Command line of finstab: ``finstab {{{names}}} ...``\n(also ``python -m finstab ...``; "
            "``finstab --version``; ``finstab COMMAND --help`` for a command's\nflags).")
    items = []
    for c in COMMANDS:
        lines = (c.__doc__ or c.NAME).strip().splitlines()
        items.append("\n".join(["- " + lines[0]] + ["  " + line if line else line for line in lines[1:]]))
    return "\n\n".join([head, "\n".join(items), _FOOTER]) + "\n"


def build_parser() -> argparse.ArgumentParser:
    """The command line's parser (``finstab COMMAND ...`` / ``python -m finstab COMMAND ...``)."""
    p = argparse.ArgumentParser(prog="finstab", description=terminal_text(description()),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"finstab {_core.__version__}")
    demo.add_arguments(p)  # the bare `finstab` is `finstab demo`
    p.set_defaults(command_parser=p)
    sub = p.add_subparsers(dest="cmd")
    for c in COMMANDS:
        q = sub.add_parser(c.NAME, help=c.HELP)
        c.add_arguments(q)
        q.set_defaults(command_parser=q)  # its usage line in the errors of the command's checks
    return p


def main(argv: list[str] | None = None) -> int:
    """Runs the command line with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    args = build_parser().parse_args(argv)
    command = {c.NAME: c for c in COMMANDS}[args.cmd or demo.NAME]
    return int(command.run(args, args.command_parser))


def cli() -> None:
    """The ``finstab`` console script (and ``python -m finstab``). Ctrl-C ends it with one line
    on stderr and exit status 130 (128 + SIGINT, as a shell reports it), not a traceback."""
    try:
        code = main()
    except KeyboardInterrupt:
        print("finstab: interrupted", file=sys.stderr)
        code = 130
    sys.exit(code)
