"""Command line: ``python -m finstab [simulate] [--preset NAME] [--envs N] [--seed S]``.

``simulate`` (the default) runs one episode per env of the preset in Rust, with the fins
held at zero and with a simple roll-rate feedback (δ = k·φ̇, k = 2 s), and prints the roll
statistics against the passive twin (the same hull without fins, under the same waves).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from finstab import _core


def _run(preset: str, envs: int, seed: int, gain_s: float) -> dict[str, float]:
    from finstab import FinStabVectorEnv

    env = FinStabVectorEnv(envs, preset, autoreset_mode="disabled")
    max_rad = np.deg2rad(env.config()["fins"]["max_angle_deg"])
    obs, _ = env.reset(seed=seed)
    done = np.zeros(envs, dtype=bool)
    stats: dict[str, list[float]] = {"rr": [], "rms": [], "prms": [], "viol": []}
    while not done.all():
        a = np.clip(gain_s * obs[:, 1:2].astype(np.float64) / max_rad, -1.0, 1.0)
        obs, _, term, trunc, info = env.step(np.repeat(a, 2, axis=1))
        ended = term | trunc
        for i in np.flatnonzero(ended & ~done):  # one episode per env
            stats["rr"].append(info["roll_reduction"][i])
            stats["rms"].append(np.rad2deg(info["roll_rms_rad"][i]))
            stats["prms"].append(np.rad2deg(info["passive_roll_rms_rad"][i]))
            stats["viol"].append(info["violation_steps"][i])
        done |= ended
        if ended.any() and not done.all():
            # Restart the ended envs so that the batch can go on; their new episodes are
            # not counted.
            obs, _ = env.reset(options={"reset_mask": ended})
    return {
        "rr": float(np.mean(stats["rr"])),
        "rms_deg": float(np.mean(stats["rms"])),
        "passive_rms_deg": float(np.mean(stats["prms"])),
        "violations": int(np.sum(stats["viol"])),
    }


def simulate(args: argparse.Namespace) -> int:
    t = time.perf_counter()
    fixed = _run(args.preset, args.envs, args.seed, 0.0)
    fb = _run(args.preset, args.envs, args.seed, 2.0)
    cfg = json.loads(_core.default_config_json(args.preset))
    print(
        f"finstab {_core.__version__}: preset '{args.preset}', {args.envs} episodes of "
        f"{cfg['sim']['episode_s']:g} s, seeds {args.seed}..{args.seed + args.envs - 1}"
    )
    print(f"{'policy':<28}{'roll RMS (deg)':>16}{'roll reduction':>16}{'violations':>12}")
    print(f"{'passive twin (no fins)':<28}{fixed['passive_rms_deg']:>16.2f}{'-':>16}{'-':>12}")
    for name, r in (("fins held at zero", fixed), ("roll-rate feedback k=2 s", fb)):
        print(f"{name:<28}{r['rms_deg']:>16.2f}{100 * r['rr']:>15.1f}%{r['violations']:>12d}")
    print(f"({time.perf_counter() - t:.2f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m finstab", description=__doc__)
    sub = p.add_subparsers(dest="cmd")
    s = sub.add_parser("simulate", help="short simulation printing roll statistics (default)")
    for q in (p, s):
        q.add_argument("--preset", default="realistic", help="configuration preset")
        q.add_argument("--envs", type=int, default=32, help="number of episodes (envs)")
        q.add_argument("--seed", type=int, default=0, help="seed of env 0")
    args = p.parse_args(argv)
    return simulate(args)


if __name__ == "__main__":
    sys.exit(main())
