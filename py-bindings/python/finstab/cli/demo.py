"""``demo`` (the default): the reference controller (adaptive RBF sliding mode, cooperative
mode) against PID and passive fins in the default sea, with the clairvoyant bound as the
yardstick: a table of roll reduction, roll RMS, violations and the share of the gap to the
bound closed over seeded episodes, and a PNG of one episode. ``--policies NAME ...``
compares others (``mpc-observer``, ``mpc``, …).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from finstab import _core
from finstab._args import check_output_file, non_negative_int
from finstab.baselines import POLICIES, SEEDED, make_policy
from finstab.cli._common import ENVS, check_arg, check_seed, checked_config, image_formats

NAME = "demo"
#: The policies ``demo`` compares unless ``--policies`` names others.
DEMO_POLICIES = ("rbf-coop", "pid", "passive")
HELP = "reference controller vs PID vs passive (default)"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``demo``, which the bare ``finstab`` takes too."""
    q.add_argument("--config", default="realistic", help="preset name or TOML/JSON file (default realistic)")
    q.add_argument("--episodes", type=ENVS, default=16, help="episodes per policy (default 16)")
    q.add_argument("--seed", type=non_negative_int, default=0, help="seed of the first episode (default 0)")
    q.add_argument("--png", default="finstab_demo.png", help="episode plot to write, or 'none'")
    q.add_argument("--no-bound", action="store_true",
                   help="skip the clairvoyant bound (its solve takes a few seconds per episode)")
    q.add_argument("--policies", nargs="+", metavar="POLICY", choices=POLICIES + SEEDED, default=None,
                   help=f"the policies to compare (default {' '.join(DEMO_POLICIES)}): "
                        f"{', '.join(POLICIES + SEEDED)}")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``demo`` (a usage error on ``q``, naming the flag) and runs it."""
    checked_config(q, args.config)
    check_seed(q, args.seed, args.episodes)
    if args.png != "none":
        formats = image_formats()
        if formats is not None:  # without matplotlib the demo prints its table alone
            check_arg(q, "--png", check_output_file, args.png, formats)
    return demo(args)


def demo(args: argparse.Namespace) -> int:
    """Runs the comparison and prints its table (and writes the episode plot)."""
    from finstab.baselines import BOUND
    from finstab.rl.analysis import GAP_REFERENCE, gap_closed

    t0 = time.perf_counter()
    n = args.episodes
    cfg = args.config
    chosen = tuple(dict.fromkeys(args.policies or DEMO_POLICIES))
    names = chosen + (() if args.no_bound or BOUND in chosen else (BOUND,))
    if not args.no_bound and GAP_REFERENCE not in names:
        names = (GAP_REFERENCE,) + names  # the gap's reference
    res = {name: make_policy(name, n, cfg).evaluate(episodes=1, seed=args.seed) for name in names}
    print(
        f"finstab {_core.__version__}: config '{cfg}', {n} episodes per policy, "
        f"seeds {args.seed}..{args.seed + n - 1} (the same seas for every policy)"
    )
    from finstab._config import base_config

    warmup = base_config(cfg)["sim"]["warmup_s"]
    print(f"roll statistics after the {warmup:g} s warm-up; roll reduction = 1 - std(roll) / std(roll of the passive twin)")
    if not args.no_bound:
        print("bound: the clairvoyant optimum (the fins' best commands with the episode's waves known ahead); gap closed: "
              "(RR - RR_rbf-coop) / (RR_bound - RR_rbf-coop) per episode")
    w = max(10, 2 + max(len(name) for name in names))
    head = (f"{'policy':<{w}}{'roll reduction':>20}{'roll RMS':>12}{'twin RMS':>12}{'max |roll|':>12}{'violations':>12}"
            + ("" if args.no_bound else f"{'gap closed':>12}"))
    print(head)
    print("-" * len(head))
    for name in names:
        r = res[name]
        rr = 100 * r["roll_reduction"]
        line = (f"{name:<{w}}{rr.mean():>12.1f}% ± {rr.std():>4.1f}{np.rad2deg(r['roll_rms_rad']).mean():>10.2f}°"
                f"{np.rad2deg(r['passive_roll_rms_rad']).mean():>11.2f}°{np.rad2deg(r['max_abs_roll_rad']).mean():>11.2f}°"
                f"{int(r['violation_steps'].sum()):>12d}")
        if not args.no_bound:
            share = gap_closed(r["roll_reduction"], res[GAP_REFERENCE]["roll_reduction"], res[BOUND]["roll_reduction"])
            line += f"{100 * np.nanmean(share):>11.0f}%"
        print(line)
    if args.png != "none":
        try:
            from finstab.plots import plot_episode

            runs, title = demo_figure(args)
            Path(args.png).parent.mkdir(parents=True, exist_ok=True)
            path = plot_episode(runs, args.png, title=title)
            print(f"episode plot: {Path(path).resolve()}")
        except ImportError as e:
            print(f"(no plot: {e})")
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 0


def demo_figure(args: argparse.Namespace) -> tuple[dict[str, Any], str]:
    """The runs and title of ``demo``'s episode plot (also what the docs' figure check
    recomputes)."""
    names = tuple(dict.fromkeys(getattr(args, "policies", None) or DEMO_POLICIES))
    runs = {name: make_policy(name, 1, args.config).rollout(seed=args.seed) for name in names}
    return runs, f"finstab demo: config '{args.config}', seed {args.seed}"
