"""``python -m finstab``: the command line, :mod:`finstab.cli` (one module per command).

The names this module had stay importable from here."""

from __future__ import annotations

from finstab.cli import build_parser, cli, main
from finstab.cli.demo import DEMO_POLICIES, demo, demo_figure
from finstab.cli.plot import plot, plot_figure
from finstab.cli.reproduce import reproduce

__all__ = ["DEMO_POLICIES", "build_parser", "cli", "demo", "demo_figure", "main", "plot", "plot_figure", "reproduce"]

if __name__ == "__main__":
    cli()
