"""``offline --dataset ID --algo {bc,td3+bc,iql,cql} --out DIR [--steps N] [--datasets-root DIR]``: a
d3rlpy policy learned from a dataset's logs, saved as ``DIR/policy.d3`` that ``evaluate``
and ``plot`` take (see ``finstab.rl.offline``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from finstab._args import check_output_dir, non_negative_float, non_negative_int, positive_float, positive_int
from finstab.cli._common import argument_error, check_arg

NAME = "offline"
HELP = "learn a policy from a Minari dataset (d3rlpy: BC, TD3+BC, IQL, CQL)"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``offline``."""
    q.add_argument("--dataset", required=True, metavar="ID", help="a local Minari dataset id")
    q.add_argument("--datasets-root", default=None,
                   help="Minari's dataset root (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    q.add_argument("--algo", default="iql", choices=("bc", "td3+bc", "iql", "cql"), help="default iql")
    q.add_argument("--steps", type=positive_int, default=100_000, help="gradient steps (default 100000)")
    q.add_argument("--out", required=True, help="output directory")
    q.add_argument("--seed", type=non_negative_int, default=0)
    q.add_argument("--batch-size", type=positive_int, default=256)
    q.add_argument("--gamma", type=non_negative_float, default=0.99)
    q.add_argument("--learning-rate", type=positive_float, default=None, help="default: d3rlpy's")
    q.add_argument("--action", default="actions", choices=("actions", "shielded_action", "behaviour_action"),
                   help="the action learned: what was sent (default), the command after the shield, or the "
                        "behaviour policy's own before its exploration noise")
    q.add_argument("--observation", default="dataset", choices=("dataset", "plain"),
                   help="dataset: the recorded observation; plain: its first 11 entries (without a preview or "
                        "history), for the configuration without them")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``offline`` (a usage error on ``q``, naming the flag) and runs it."""
    from finstab.rl.offline import train_offline

    check_arg(q, "--out", check_output_dir, args.out)
    try:
        run = train_offline(args.dataset, args.out, algo=args.algo, steps=args.steps, seed=args.seed,
                            batch_size=args.batch_size, gamma=args.gamma, learning_rate=args.learning_rate,
                            action=args.action, observation=args.observation, root=args.datasets_root)
    except ValueError as e:
        return argument_error(NAME, e)
    print(f"{run['algo']}: {run['steps']} steps in {run['seconds']:.0f} s; policy {Path(args.out).resolve() / 'policy.d3'}")
    return 0
