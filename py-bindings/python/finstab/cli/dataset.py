"""``dataset --policy NAME|PATH [...] --episodes N [--config PRESET] [--seed S] [--noise EPS] [--out DIR] [--id ID]``:
a Minari dataset of the policies' episodes for offline RL (several policies: a mixture;
see ``finstab.dataset``).
"""

from __future__ import annotations

import argparse

from finstab._args import check_output_dir, non_negative_float, non_negative_int
from finstab.cli._common import ENVS, argument_error, check_arg, check_policies, check_seed, checked_config, one_line

NAME = "dataset"
HELP = "a Minari dataset of policies' episodes, for offline RL"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``dataset``."""
    q.add_argument("--policy", nargs="+", required=True,
                   help="rbf-coop, pid, passive, mpc, mpc-wave, mpc-observer, bound, ..., PATH.zip (SB3), RUN/policy (RLlib) or "
                        "PATH.d3 (d3rlpy); several make a mixture, --episodes each")
    q.add_argument("--config", default="realistic", help="preset or file (default realistic)")
    q.add_argument("--episodes", type=ENVS, default=100, help="episodes per policy (default 100)")
    q.add_argument("--seed", type=non_negative_int, default=0, help="seed of the first episode (default 0)")
    q.add_argument("--noise", type=non_negative_float, default=0.0,
                   help="standard deviation of Gaussian exploration noise on the action (action units; default 0)")
    q.add_argument("--out", default=None,
                   help="Minari's dataset root (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    q.add_argument("--id", default=None, help="dataset id (default finstab/POLICY-v0)")
    q.add_argument("--info", nargs="+", default=None, metavar="KEY",
                   help="info signals recorded per step (default: time_s roll_rad roll_rate_rad_s passive_roll_rad "
                        "wave_moment_nm fin_angle_rad fin_command_rad clipped violation_m obstacle_active "
                        "obstacle_warning clearance_m)")
    q.add_argument("--eval-env", default=None, metavar="PRESET|FILE",
                   help="configuration of the evaluation env recorded with it (default: --config)")
    q.add_argument("--description", default=None, help="the dataset's description (default: one written for it)")
    q.add_argument("--author", default=None)
    q.add_argument("--author-email", default=None)
    q.add_argument("--code-permalink", default=None)
    q.add_argument("--overwrite", action="store_true", help="replace an existing dataset of that id")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``dataset`` (a usage error on ``q``, naming the flag) and runs it."""
    from finstab import dataset as ds

    check_policies(q, args.policy)
    checked_config(q, args.config)
    if args.eval_env is not None:
        checked_config(q, args.eval_env, flag="--eval-env")
    check_seed(q, args.seed, args.episodes * len(args.policy))
    info_keys = list(ds.DEFAULT_INFO if args.info is None else args.info)
    try:
        ds._check_info(info_keys)
    except ValueError as e:
        q.error(one_line(f"--info: {str(e).removeprefix('info: ')}"))
    if args.out is not None:
        check_arg(q, "--out", check_output_dir, args.out)
    try:
        d = ds.create(args.policy, args.config, episodes=args.episodes, seed=args.seed, out=args.out,
                      dataset_id=args.id, noise=args.noise, info=info_keys, eval_config=args.eval_env,
                      description=args.description, author=args.author, author_email=args.author_email,
                      code_permalink=args.code_permalink, overwrite=args.overwrite)
    except ValueError as e:
        return argument_error(NAME, e)
    print(f"{d.spec.dataset_id}: {d.total_episodes} episodes, {d.total_steps} steps in {d.storage.data_path.parent}")
    return 0
