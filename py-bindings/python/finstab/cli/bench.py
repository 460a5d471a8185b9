"""``bench [--quick] [--json FILE]``: env-steps/s against the comparators, in the same process
(see ``finstab.experiments.bench``); ``bench --signals``: the latency of Ctrl-C and SIGTERM
(``finstab.experiments.signals``).
"""

from __future__ import annotations

import argparse

from finstab._args import check_output_file, positive_int
from finstab.cli._common import check_arg

NAME = "bench"
HELP = "speed against Gymnasium, SB3 and EnvPool environments"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``bench``."""
    q.add_argument("--quick", action="store_true", help="a short smoke (for CI)")
    q.add_argument("--json", default=None, help="also write the raw results to FILE ('-': stdout)")
    q.add_argument("--signals", action="store_true",
                   help="instead: how soon Ctrl-C and SIGTERM take effect (long calls, the CLI, a remote call, "
                        "serve), against their 1 s target")
    q.add_argument("--repeats", type=positive_int, default=None, help="--signals: runs of each scenario (default 3)")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``bench`` (a usage error on ``q``, naming the flag) and runs it."""
    if args.json is not None and args.json != "-":
        check_arg(q, "--json", check_output_file, args.json)
    if args.signals:
        for flag, given in (("--quick", args.quick), ("--json", args.json is not None)):
            if given:
                q.error(f"{flag}: not with --signals")
        from finstab.experiments.signals import main as signals_main

        return signals_main(3 if args.repeats is None else args.repeats)
    if args.repeats is not None:
        q.error("--repeats: only with --signals")
    from finstab.experiments.bench import main as bench_main

    return bench_main(args.quick, args.json)
