"""``imitate --config FILE --out DIR [--episodes N] [--rounds R] [--episode-s S] [--expert mpc|mpc-wave|mpc-observer] [--expert-options JSON]``: a policy
with the wave preview or a history fitted to ``mpc``'s actions by DAgger (see ``finstab.rl.imitate``),
saved as a PPO model that ``evaluate``, ``plot`` and ``train -i`` take.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from finstab._args import check_output_dir, json_object, non_negative_int, positive_float, positive_int
from finstab.cli._common import ENVS, SB3_SEEDS, argument_error, check_arg, check_seed, checked_config, one_line

NAME = "imitate"
HELP = "fit a policy with wave preview or memory to mpc's actions (DAgger)"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``imitate``."""
    q.add_argument("--config", required=True, help="preset or file, with observation.wave_preview_s or history_steps > 0")
    q.add_argument("--out", required=True, help="output directory")
    q.add_argument("--episodes", type=ENVS, default=32, help="episodes per round (default 32)")
    q.add_argument("--rounds", type=positive_int, default=3, help="rounds, the first driven by mpc (default 3)")
    q.add_argument("--episode-s", type=positive_float, default=None, help="episode length, s (default: the config's)")
    q.add_argument("--horizon-s", type=positive_float, default=None,
                   help="the teacher's horizon, s (default: its own, 5 for mpc and mpc-wave, 1.5 for mpc-observer)")
    q.add_argument("--expert", choices=("mpc", "mpc-wave", "mpc-observer"), default="mpc",
                   help="the teacher: mpc (previews the wave and f), mpc-wave (the wave alone) or mpc-observer "
                        "(no preview: the observations alone); default mpc")
    q.add_argument("--expert-options", type=json_object, default=None, metavar="JSON",
                   help="the teacher's options as a JSON object, e.g. '{\"measurement_noise_factor\": 1}' "
                        "(default: its defaults)")
    q.add_argument("--epochs", type=positive_int, default=40, help="passes over the data per fit (default 40)")
    q.add_argument("--hidden", type=positive_int, nargs="+", default=[256, 256], help="hidden layers (default 256 256)")
    q.add_argument("--seed", type=non_negative_int, default=0)


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``imitate`` (a usage error on ``q``, naming the flag) and runs it."""
    cfg = checked_config(q, args.config)
    if args.episode_s is not None:
        try:
            cfg = cfg.with_layers({"sim": {"episode_s": args.episode_s}})
        except ValueError as e:
            q.error(one_line(f"--episode-s: {str(e).removeprefix('config: ')}"))
    from finstab.rl.imitate import teacher_options

    opts = dict(args.expert_options or {})
    try:
        teacher_options(cfg, args.expert, opts)
    except (ValueError, TypeError) as e:
        q.error(one_line(f"--expert-options: {str(e).removeprefix('expert_options: ')}"))
    if args.horizon_s is not None:
        if "horizon_s" in opts:
            q.error("--horizon-s: also given as horizon_s in --expert-options; give it once")
        try:
            teacher_options(cfg, args.expert, {"horizon_s": args.horizon_s})
        except ValueError as e:
            q.error(f"--horizon-s: {e}")
        opts["horizon_s"] = args.horizon_s
    check_seed(q, args.seed, 1, SB3_SEEDS)
    check_arg(q, "--out", check_output_dir, args.out)
    from finstab.rl.imitate import imitate

    try:
        info = imitate(cfg, args.out, episodes=args.episodes, rounds=args.rounds, seed=args.seed,
                       expert=args.expert, expert_options=opts, hidden=tuple(args.hidden), epochs=args.epochs)
    except ValueError as e:
        return argument_error(NAME, e)
    print(f"{len(info['rounds'])} rounds in {info['wall_s']:.0f} s; model in {Path(args.out).resolve()}")
    return 0
