"""``curves RUN_DIR [...] --out FILE.png [--references POLICY ...]``: the held-out evaluation return of ``train`` runs
against environment steps, with the reference controllers' return on the same episodes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from finstab._args import check_output_file
from finstab.baselines import POLICIES, SEEDED
from finstab.cli._common import argument_error, check_arg, image_formats

NAME = "curves"
HELP = "learning curves of train runs against the reference controllers (PNG)"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``curves``."""
    q.add_argument("runs", nargs="+", metavar="RUN_DIR", help="output directories of `train`")
    q.add_argument("--out", default="learning_curves.png", help="PNG to write")
    q.add_argument("--references", nargs="+", default=None, metavar="POLICY", choices=POLICIES + SEEDED,
                   help="the reference lines: built-in policy names, bound, mpc, mpc-wave, mpc-observer (default: bound rbf-coop "
                        "pid passive)")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``curves`` (a usage error on ``q``, naming the flag) and runs it."""
    from finstab.rl.analysis import read_run_dir

    for run in args.runs:
        check_arg(q, "RUN_DIR", read_run_dir, run)
    check_arg(q, "--out", check_output_file, args.out, image_formats())
    from finstab.rl import learning_curves

    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    try:
        res = learning_curves(args.runs, args.out, **({} if args.references is None else
                                                       {"references": tuple(args.references)}))
    except ValueError as e:
        return argument_error(NAME, e)
    for k, r in res["runs"].items():
        gap = ""
        if r.get("gap_closed_last") is not None:
            gap = (f"; share of the return gap rbf-coop -> bound closed: {100 * r['gap_closed_last']:.0f} % "
                   f"(best {100 * r['gap_closed_best']:.0f} %)")
        print(f"{k}: {r['timesteps']} steps in {r['wall_s']:.0f} s; held-out return {r['mean_return'][0]:.1f} -> "
              f"{r['mean_return'][-1]:.1f} (best {max(r['mean_return']):.1f}){gap}")
    for mode, refs in res["references"].items():
        print(f"{mode}: " + ", ".join(f"{n} {v:.1f}" for n, v in refs.items()))
    print(f"written {Path(args.out).resolve()}")
    return 0
