"""``evaluate --policy NAME|PATH.zip|RLLIB_POLICY_DIR|PATH.d3 [...] [--config PRESET] [--episodes N] [--out DIR]``: the
policies on the same held-out episodes, by sea state and speed, with and without obstacles.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from finstab import _core
from finstab._args import check_output_dir, non_negative_int, positive_int
from finstab.cli._common import argument_error, check_arg, check_policies, check_seed, checked_config

NAME = "evaluate"
HELP = "evaluate policies on held-out episodes"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``evaluate``."""
    q.add_argument("--policy", nargs="+", default=["rbf-coop", "pid", "passive"],
                   help="rbf-coop, rbf-avoid, rbf, pid, passive, bound, mpc, mpc-wave, mpc-observer, PATH.zip (SB3), RUN/policy (RLlib) or PATH.d3 (d3rlpy) (several "
                        "allowed; the bound and rbf-coop always run, as the yardstick, unless --no-bound)")
    q.add_argument("--config", default="realistic", help="preset or file (default realistic)")
    q.add_argument("--constraint", default=None, choices=("project", "penalize", "terminate"))
    q.add_argument("--episodes", type=positive_int, default=2, help="episodes per (sea state, speed, obstacles)")
    q.add_argument("--seed", type=non_negative_int, default=None, help="first evaluation seed")
    q.add_argument("--out", default="evaluation", help="output directory")
    q.add_argument("--no-bound", action="store_true", help="no clairvoyant bound and no gap-closed column")
    q.add_argument("--grid", default="full", choices=("full", "default"),
                   help="full: sea states 3-6 x 8-18 kn x obstacles off/on (default); default: the default sea only "
                        "(SS5, 12 kn, obstacles off)")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``evaluate`` (a usage error on ``q``, naming the flag) and runs it."""
    from finstab.rl import EVAL_SEED, comparison, evaluate, table
    from finstab.rl.grid import conditions

    check_policies(q, args.policy)
    cfg = checked_config(q, args.config, args.constraint)
    envs = args.episodes * (len(conditions()) if args.grid == "full" else 1)
    if envs > _core.MAX_ENVS:
        q.error(f"--episodes: {args.episodes} episodes per condition make {envs} envs, above the maximum, "
                f"{_core.MAX_ENVS}")
    seed = EVAL_SEED if args.seed is None else args.seed
    check_seed(q, seed, envs)
    check_arg(q, "--out", check_output_dir, args.out)
    try:
        res = evaluate(args.policy, cfg, episodes=args.episodes, seed=seed, out=args.out,
                       bound=not args.no_bound, grid=args.grid)
    except ValueError as e:
        return argument_error(NAME, e)
    print(table(res))
    print()
    print(comparison(res))
    print(f"written to {Path(args.out).resolve()}")
    return 0
