"""``plot --policy NAME|PATH.zip|RLLIB_POLICY_DIR [...] [--config PRESET] [--seed S] --out FILE.png [--frames]``:
one episode as time series (roll against the passive twin, fin angles with their allowed
band, wave moment, obstacle windows); ``--frames`` also writes rgb_array frames of the
first policy at the first obstacle warning, the first encounter and the largest roll.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from finstab._args import check_output_file, finite_float, non_negative_int
from finstab.cli._common import argument_error, check_arg, check_policies, check_seed, checked_config, image_formats

NAME = "plot"
HELP = "one episode as time series (PNG)"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``plot``."""
    q.add_argument("--policy", nargs="+", default=["rbf-coop"],
                   help="rbf-coop, rbf-avoid, rbf, pid, passive, bound, mpc, mpc-wave, mpc-observer, PATH.zip (SB3), RUN/policy (RLlib) or PATH.d3 (d3rlpy) (several allowed; the first one's fins are drawn)")
    q.add_argument("--config", default="realistic", help="preset or file (default realistic)")
    q.add_argument("--constraint", default=None, choices=("project", "penalize", "terminate"))
    q.add_argument("--seed", type=non_negative_int, default=0, help="episode seed (default 0)")
    q.add_argument("--out", default="finstab_episode.png", help="PNG to write")
    q.add_argument("--window", nargs=2, type=finite_float, default=None, metavar=("T0", "T1"), help="time window, s")
    q.add_argument("--frames", action="store_true", help="also write rgb_array frames beside the plot")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``plot`` (a usage error on ``q``, naming the flag) and runs it."""
    check_policies(q, args.policy)
    checked_config(q, args.config, args.constraint)
    check_seed(q, args.seed, 1)
    if args.window and not args.window[0] < args.window[1]:
        q.error(f"--window: T0 {args.window[0]:g} is not below T1 {args.window[1]:g}")
    check_arg(q, "--out", check_output_file, args.out, image_formats())
    try:
        return plot(args)
    except ValueError as e:
        return argument_error(NAME, e)


def plot_figure(args: argparse.Namespace) -> tuple[dict[str, Any], str, tuple[float, float] | None]:
    """The runs, title and window of ``plot``'s episode plot (also what the docs' figure
    check recomputes)."""
    from finstab._config import base_config
    from finstab.episode import record
    from finstab.policies import policy_label

    cfg = base_config(args.config, args.constraint)
    runs: dict[str, Any] = {}
    for k, name in enumerate(args.policy):
        label = policy_label(name)
        runs[label if label not in runs else f"{label} ({k + 1})"] = record(name, cfg, seed=args.seed)
    window = (float(args.window[0]), float(args.window[1])) if args.window else None
    return runs, f"finstab: config '{args.config}', mode {cfg['constraint']['mode']}, seed {args.seed}", window


def plot(args: argparse.Namespace) -> int:
    """Draws the episode plot (and the frames) and prints each run's summary."""
    from finstab._config import base_config
    from finstab.episode import moments, record, save_png
    from finstab.plots import plot_episode

    cfg = base_config(args.config, args.constraint)
    runs, title, window = plot_figure(args)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    path = plot_episode(runs, out, title=title, window=window)
    print(f"episode plot: {path.resolve()}")
    for label, r in runs.items():
        v = r["valid"][0]
        roll = r["roll_rad"][0][v]
        print(f"  {label}: {int(v.sum())} steps, roll RMS {np.rad2deg(np.sqrt(np.mean(roll ** 2))):.2f}°, "
              f"max |roll| {np.rad2deg(np.max(np.abs(roll))):.2f}°, violation steps {int(np.sum(r['violation_m'][0][v] > 0))}")
    if args.frames:
        first = args.policy[0]
        when = moments(next(iter(runs.values())), cfg["sim"]["warmup_s"])
        rec = record(first, cfg, seed=args.seed, frame_steps=list(when.values()))
        for name, k in when.items():
            f = save_png(rec["frames"][k], out.with_name(f"{out.stem}_{name}.png"))
            print(f"frame at t = {rec['time_s'][0][k]:.1f} s ({name}): {f.resolve()}")
    return 0
