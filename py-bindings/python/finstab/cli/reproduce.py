"""``reproduce --out DIR [--quick]``: the paper's figures and tables regenerated on our model
(see ``finstab.experiments.paper``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from finstab._args import check_output_dir, non_negative_int
from finstab.cli._common import check_arg, check_seed

NAME = "reproduce"
HELP = "regenerate the paper's figures and tables"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``reproduce``."""
    q.add_argument("--out", default="paper_reproduction", help="output directory")
    q.add_argument("--quick", action="store_true", help="a small subset (for CI)")
    q.add_argument("--seed", type=non_negative_int, default=0, help="sea seed (default 0)")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``reproduce`` (a usage error on ``q``, naming the flag) and runs it."""
    check_seed(q, args.seed, 1)
    check_arg(q, "--out", check_output_dir, args.out)
    return reproduce(args)


def reproduce(args: argparse.Namespace) -> int:
    """Regenerates the figures and tables and prints the summary."""
    from finstab.experiments.paper import reproduce as run

    r = run(args.out, quick=args.quick, seed=args.seed)
    print((Path(args.out) / "summary.md").read_text())
    print(f"written to {Path(args.out).resolve()} in {r['seconds']:.1f} s")
    return 0
