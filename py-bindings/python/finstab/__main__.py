"""Command line of finstab: ``finstab {demo,reproduce,bench,train,imitate,evaluate,plot,curves,dataset,offline,serve} ...``
(also ``python -m finstab ...``; ``finstab --version``; ``finstab COMMAND --help`` for a command's
flags).

- ``demo`` (the default): the reference controller (adaptive RBF sliding mode, cooperative
  mode) against PID and passive fins in the default sea, with the clairvoyant bound as the
  yardstick: a table of roll reduction, roll RMS, violations and the share of the gap to the
  bound closed over seeded episodes, and a PNG of one episode. ``--policies NAME ...``
  compares others (``mpc-observer``, ``mpc``, …).
- ``reproduce --out DIR [--quick]``: the paper's figures and tables regenerated on our model
  (see ``finstab.experiments.paper``).
- ``bench [--quick] [--json FILE]``: env-steps/s against the comparators, in the same process
  (see ``finstab.experiments.bench``); ``bench --signals``: the latency of Ctrl-C and SIGTERM
  (``finstab.experiments.signals``).
- ``train --algo {ppo,sac,td3,ppo_lstm} [--timesteps N] [--config PRESET] --out DIR [--seed S]``: an
  SB3 agent with the hyperparameters of ``finstab/data/hyperparams/ALGO.yml`` (see ``finstab.rl``;
  ``ppo_lstm``: sb3-contrib's ``RecurrentPPO``; ``-i MODEL.zip`` continues a saved model);
  ``--backend rllib [--num-env-runners K] [--envs-per-runner N] [--address auto|HOST:PORT]``
  trains PPO or SAC with Ray RLlib instead, on this machine or a Ray cluster (see
  ``finstab.rl.rllib``).
- ``imitate --config FILE --out DIR [--episodes N] [--rounds R] [--episode-s S] [--expert mpc|mpc-wave|mpc-observer] [--expert-options JSON]``: a policy
  with the wave preview or a history fitted to ``mpc``'s actions by DAgger (see ``finstab.rl.imitate``),
  saved as a PPO model that ``evaluate``, ``plot`` and ``train -i`` take.
- ``evaluate --policy NAME|PATH.zip|RLLIB_POLICY_DIR|PATH.d3 [...] [--config PRESET] [--episodes N] [--out DIR]``: the
  policies on the same held-out episodes, by sea state and speed, with and without obstacles.
- ``plot --policy NAME|PATH.zip|RLLIB_POLICY_DIR [...] [--config PRESET] [--seed S] --out FILE.png [--frames]``:
  one episode as time series (roll against the passive twin, fin angles with their allowed
  band, wave moment, obstacle windows); ``--frames`` also writes rgb_array frames of the
  first policy at the first obstacle warning, the first encounter and the largest roll.
- ``curves RUN_DIR [...] --out FILE.png [--references POLICY ...]``: the held-out evaluation return of ``train`` runs
  against environment steps, with the reference controllers' return on the same episodes.
- ``dataset --policy NAME|PATH [...] --episodes N [--config PRESET] [--seed S] [--noise EPS] [--out DIR] [--id ID]``:
  a Minari dataset of the policies' episodes for offline RL (several policies: a mixture;
  see ``finstab.dataset``).
- ``offline --dataset ID --algo {bc,td3+bc,iql,cql} --out DIR [--steps N] [--datasets-root DIR]``: a
  d3rlpy policy learned from a dataset's logs, saved as ``DIR/policy.d3`` that ``evaluate``
  and ``plot`` take (see ``finstab.rl.offline``).
- ``serve [--address HOST:PORT] [--token-file FILE] [limits ...]``: an environment server
  (dm_env_rpc on gRPC, loopback by default) whose worlds learners in other processes,
  machines and languages step (see ``finstab.server`` and the manual's *Serving
  environments*).

A mistake in the arguments (a count that is not positive, a missing or corrupt input file, an
output path that cannot be written …) is refused before any work starts: one line on stderr
naming the flag and the cause, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from finstab import _core
from finstab._args import (bounded_int, check_output_dir, check_output_file, finite_float, json_object,
                           non_negative_float, non_negative_int, positive_float, positive_int)
from finstab.baselines import POLICIES, SEEDED, make_policy
from finstab.server import server_settings

DEMO_POLICIES = ("rbf-coop", "pid", "passive")


def demo(args: argparse.Namespace) -> int:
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


def reproduce(args: argparse.Namespace) -> int:
    from finstab.experiments.paper import reproduce as run

    r = run(args.out, quick=args.quick, seed=args.seed)
    print((Path(args.out) / "summary.md").read_text())
    print(f"written to {Path(args.out).resolve()} in {r['seconds']:.1f} s")
    return 0


def terminal_text(doc: str) -> str:
    """A docstring as a terminal shows it: reStructuredText's ``code`` markup dropped."""
    return doc.replace("``", "")


def build_parser() -> argparse.ArgumentParser:
    """The command line's parser (``finstab COMMAND ...`` / ``python -m finstab COMMAND ...``)."""
    p = argparse.ArgumentParser(prog="finstab", description=terminal_text(__doc__ or ""),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"finstab {_core.__version__}")
    sub = p.add_subparsers(dest="cmd")
    d = sub.add_parser("demo", help="reference controller vs PID vs passive (default)")
    envs = bounded_int(1, _core.MAX_ENVS)  # a count of envs in one batch
    for q in (p, d):
        q.add_argument("--config", default="realistic", help="preset name or TOML/JSON file (default realistic)")
        q.add_argument("--episodes", type=envs, default=16, help="episodes per policy (default 16)")
        q.add_argument("--seed", type=non_negative_int, default=0, help="seed of the first episode (default 0)")
        q.add_argument("--png", default="finstab_demo.png", help="episode plot to write, or 'none'")
        q.add_argument("--no-bound", action="store_true",
                       help="skip the clairvoyant bound (its solve takes a few seconds per episode)")
        q.add_argument("--policies", nargs="+", metavar="POLICY", choices=POLICIES + SEEDED, default=None,
                       help=f"the policies to compare (default {' '.join(DEMO_POLICIES)}): "
                            f"{', '.join(POLICIES + SEEDED)}")
    r = sub.add_parser("reproduce", help="regenerate the paper's figures and tables")
    r.add_argument("--out", default="paper_reproduction", help="output directory")
    r.add_argument("--quick", action="store_true", help="a small subset (for CI)")
    r.add_argument("--seed", type=non_negative_int, default=0, help="sea seed (default 0)")
    bq = sub.add_parser("bench", help="speed against Gymnasium, SB3 and EnvPool environments")
    bq.add_argument("--quick", action="store_true", help="a short smoke (for CI)")
    bq.add_argument("--json", default=None, help="also write the raw results to FILE ('-': stdout)")
    bq.add_argument("--signals", action="store_true",
                    help="instead: how soon Ctrl-C and SIGTERM take effect (long calls, the CLI, a remote call, "
                         "serve), against their 1 s target")
    bq.add_argument("--repeats", type=positive_int, default=None, help="--signals: runs of each scenario (default 3)")
    t = sub.add_parser("train", help="train an SB3 agent (or an RLlib one: --backend rllib)")
    t.add_argument("--algo", required=True, choices=("ppo", "sac", "td3", "ppo_lstm"),
                   help="ppo_lstm: sb3-contrib's RecurrentPPO (an LSTM policy; sb3 backend only)")
    t.add_argument("--backend", default="sb3", choices=("sb3", "rllib"),
                   help="sb3 (default) or rllib (Ray RLlib: ppo or sac, on this machine or a Ray cluster)")
    t.add_argument("--num-env-runners", type=non_negative_int, default=None,
                   help="rllib: EnvRunners (sampling processes; default: rllib.yml's; 0 = sample in the driver)")
    t.add_argument("--envs-per-runner", type=envs, default=None,
                   help="rllib: envs in each EnvRunner's FinStabVectorEnv (default: rllib.yml's)")
    t.add_argument("--address", default=None,
                   help="rllib: a running Ray cluster to join ('auto' or HEAD_HOST:PORT; default: a local Ray on loopback)")
    t.add_argument("--timesteps", type=positive_int, default=None, help="default: the hyperparameter file's")
    t.add_argument("--config", default="train", help="preset or file (default train)")
    t.add_argument("--constraint", default=None, choices=("project", "penalize", "terminate"))
    t.add_argument("--out", required=True, help="output directory")
    t.add_argument("--seed", type=non_negative_int, default=0)
    t.add_argument("--eval-episodes", type=envs, default=16)
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--no-tensorboard", action="store_true")
    t.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override entries of the hyperparameter file (values parsed as YAML)")
    t.add_argument("-i", "--trained-agent", default=None, metavar="MODEL.zip",
                   help="continue from a saved model of the same algo (its weights, architecture and VecNormalize "
                        "statistics; RL Zoo's flag; sb3 backend only)")
    t.add_argument("--torch-threads", type=positive_int, default=None,
                   help="torch threads while training (sb3 backend; default 1, the fastest for these small networks)")
    e = sub.add_parser("evaluate", help="evaluate policies on held-out episodes")
    e.add_argument("--policy", nargs="+", default=["rbf-coop", "pid", "passive"],
                   help="rbf-coop, rbf-avoid, rbf, pid, passive, bound, mpc, mpc-wave, mpc-observer, PATH.zip (SB3), RUN/policy (RLlib) or PATH.d3 (d3rlpy) (several "
                        "allowed; the bound and rbf-coop always run, as the yardstick, unless --no-bound)")
    e.add_argument("--config", default="realistic", help="preset or file (default realistic)")
    e.add_argument("--constraint", default=None, choices=("project", "penalize", "terminate"))
    e.add_argument("--episodes", type=positive_int, default=2, help="episodes per (sea state, speed, obstacles)")
    e.add_argument("--seed", type=non_negative_int, default=None, help="first evaluation seed")
    e.add_argument("--out", default="evaluation", help="output directory")
    e.add_argument("--no-bound", action="store_true", help="no clairvoyant bound and no gap-closed column")
    e.add_argument("--grid", default="full", choices=("full", "default"),
                   help="full: sea states 3-6 x 8-18 kn x obstacles off/on (default); default: the default sea only "
                        "(SS5, 12 kn, obstacles off)")
    pl = sub.add_parser("plot", help="one episode as time series (PNG)")
    pl.add_argument("--policy", nargs="+", default=["rbf-coop"],
                    help="rbf-coop, rbf-avoid, rbf, pid, passive, bound, mpc, mpc-wave, mpc-observer, PATH.zip (SB3), RUN/policy (RLlib) or PATH.d3 (d3rlpy) (several allowed; the first one's fins are drawn)")
    pl.add_argument("--config", default="realistic", help="preset or file (default realistic)")
    pl.add_argument("--constraint", default=None, choices=("project", "penalize", "terminate"))
    pl.add_argument("--seed", type=non_negative_int, default=0, help="episode seed (default 0)")
    pl.add_argument("--out", default="finstab_episode.png", help="PNG to write")
    pl.add_argument("--window", nargs=2, type=finite_float, default=None, metavar=("T0", "T1"), help="time window, s")
    pl.add_argument("--frames", action="store_true", help="also write rgb_array frames beside the plot")
    sv = sub.add_parser("serve", help="serve environments over the network (dm_env_rpc on gRPC)")
    count = bounded_int(0, 2**63)  # the server checks each setting's own range, naming its flag
    for setting in server_settings():  # one flag per field of the Rust ServerConfig
        kind = {"integer": count, "number": finite_float}.get(setting["kind"], str)
        sv.add_argument(setting["flag"], dest=setting["path"], type=kind, default=None, help=setting["help"])
    im = sub.add_parser("imitate", help="fit a policy with wave preview or memory to mpc's actions (DAgger)")
    im.add_argument("--config", required=True, help="preset or file, with observation.wave_preview_s or history_steps > 0")
    im.add_argument("--out", required=True, help="output directory")
    im.add_argument("--episodes", type=envs, default=32, help="episodes per round (default 32)")
    im.add_argument("--rounds", type=positive_int, default=3, help="rounds, the first driven by mpc (default 3)")
    im.add_argument("--episode-s", type=positive_float, default=None, help="episode length, s (default: the config's)")
    im.add_argument("--horizon-s", type=positive_float, default=None,
                    help="the teacher's horizon, s (default: its own, 5 for mpc and mpc-wave, 1.5 for mpc-observer)")
    im.add_argument("--expert", choices=("mpc", "mpc-wave", "mpc-observer"), default="mpc",
                    help="the teacher: mpc (previews the wave and f), mpc-wave (the wave alone) or mpc-observer "
                         "(no preview: the observations alone); default mpc")
    im.add_argument("--expert-options", type=json_object, default=None, metavar="JSON",
                    help="the teacher's options as a JSON object, e.g. '{\"measurement_noise_factor\": 1}' "
                         "(default: its defaults)")
    im.add_argument("--epochs", type=positive_int, default=40, help="passes over the data per fit (default 40)")
    im.add_argument("--hidden", type=positive_int, nargs="+", default=[256, 256], help="hidden layers (default 256 256)")
    im.add_argument("--seed", type=non_negative_int, default=0)
    lc = sub.add_parser("curves", help="learning curves of train runs against the reference controllers (PNG)")
    lc.add_argument("runs", nargs="+", metavar="RUN_DIR", help="output directories of `train`")
    lc.add_argument("--out", default="learning_curves.png", help="PNG to write")
    lc.add_argument("--references", nargs="+", default=None, metavar="POLICY", choices=POLICIES + SEEDED,
                    help="the reference lines: built-in policy names, bound, mpc, mpc-wave, mpc-observer (default: bound rbf-coop "
                         "pid passive)")
    ds = sub.add_parser("dataset", help="a Minari dataset of policies' episodes, for offline RL")
    ds.add_argument("--policy", nargs="+", required=True,
                    help="rbf-coop, pid, passive, mpc, mpc-wave, mpc-observer, bound, ..., PATH.zip (SB3), RUN/policy (RLlib) or "
                         "PATH.d3 (d3rlpy); several make a mixture, --episodes each")
    ds.add_argument("--config", default="realistic", help="preset or file (default realistic)")
    ds.add_argument("--episodes", type=envs, default=100, help="episodes per policy (default 100)")
    ds.add_argument("--seed", type=non_negative_int, default=0, help="seed of the first episode (default 0)")
    ds.add_argument("--noise", type=non_negative_float, default=0.0,
                    help="standard deviation of Gaussian exploration noise on the action (action units; default 0)")
    ds.add_argument("--out", default=None,
                    help="Minari's dataset root (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    ds.add_argument("--id", default=None, help="dataset id (default finstab/POLICY-v0)")
    ds.add_argument("--info", nargs="+", default=None, metavar="KEY",
                    help="info signals recorded per step (default: time_s roll_rad roll_rate_rad_s passive_roll_rad "
                         "wave_moment_nm fin_angle_rad fin_command_rad clipped violation_m obstacle_active "
                         "obstacle_warning clearance_m)")
    ds.add_argument("--eval-env", default=None, metavar="PRESET|FILE",
                    help="configuration of the evaluation env recorded with it (default: --config)")
    ds.add_argument("--description", default=None, help="the dataset's description (default: one written for it)")
    ds.add_argument("--author", default=None)
    ds.add_argument("--author-email", default=None)
    ds.add_argument("--code-permalink", default=None)
    ds.add_argument("--overwrite", action="store_true", help="replace an existing dataset of that id")
    of = sub.add_parser("offline", help="learn a policy from a Minari dataset (d3rlpy: BC, TD3+BC, IQL, CQL)")
    of.add_argument("--dataset", required=True, metavar="ID", help="a local Minari dataset id")
    of.add_argument("--datasets-root", default=None,
                    help="Minari's dataset root (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    of.add_argument("--algo", default="iql", choices=("bc", "td3+bc", "iql", "cql"), help="default iql")
    of.add_argument("--steps", type=positive_int, default=100_000, help="gradient steps (default 100000)")
    of.add_argument("--out", required=True, help="output directory")
    of.add_argument("--seed", type=non_negative_int, default=0)
    of.add_argument("--batch-size", type=positive_int, default=256)
    of.add_argument("--gamma", type=non_negative_float, default=0.99)
    of.add_argument("--learning-rate", type=positive_float, default=None, help="default: d3rlpy's")
    of.add_argument("--action", default="actions", choices=("actions", "shielded_action", "behaviour_action"),
                    help="the action learned: what was sent (default), the command after the shield, or the "
                         "behaviour policy's own before its exploration noise")
    of.add_argument("--observation", default="dataset", choices=("dataset", "plain"),
                    help="dataset: the recorded observation; plain: its first 11 entries (without a preview or "
                         "history), for the configuration without them")
    p.set_defaults(command_parser=p)
    for q in sub.choices.values():
        q.set_defaults(command_parser=q)  # its usage line in the errors of main()'s checks
    return p


#: The arguments of finstab's functions, by the name their errors start with ("episodes: ..."), as the
#: command line spells them.
_FLAGS = {
    "config": "--config", "constraint": "--constraint", "episodes": "--episodes", "seed": "--seed",
    "policy": "--policy", "out": "--out", "grid": "--grid", "timesteps": "--timesteps",
    "eval_episodes": "--eval-episodes", "num_env_runners": "--num-env-runners", "envs_per_runner": "--envs-per-runner",
    "address": "--address", "hyperparams": "--hyperparams", "trained_agent": "-i/--trained-agent",
    "rounds": "--rounds", "expert": "--expert", "epochs": "--epochs", "hidden": "--hidden", "run_dirs": "RUN_DIR",
    "references": "--references", "noise": "--noise", "info": "--info", "id": "--id", "dataset": "--dataset",
    "algo": "--algo", "steps": "--steps", "action": "--action", "gamma": "--gamma", "observation": "--observation",
}
#: Seeds SB3 takes (it seeds NumPy's global generator): below 2**32.
_SB3_SEEDS = 2**32


def _one_line(message: str) -> str:
    return " ".join(message.split())


def _argument_error(cmd: str, e: Exception) -> int:
    """Reports an error raised by a command's work that names one of its arguments (its
    message starts with the argument's name, as finstab's errors do) in one line, the name
    as its flag, and returns the exit status 2; any other error is a bug: raised again."""
    name, sep, rest = str(e).partition(": ")
    if not sep or name not in _FLAGS:
        raise e
    print(f"finstab {cmd}: {_one_line(f'{_FLAGS[name]}: {rest}')}", file=sys.stderr)
    return 2


def _check(q: argparse.ArgumentParser, flag: str | None, check: Callable[..., Any], *values: Any) -> None:
    """Runs ``check(*values)``; its ValueError becomes ``q``'s usage error (exit status 2),
    its message after ``flag`` (None: the message names the flag itself)."""
    try:
        check(*values)
    except ValueError as e:
        q.error(_one_line(str(e) if flag is None else f"{flag}: {e}"))


def _config(q: argparse.ArgumentParser, config: Any, constraint: str | None = None, flag: str = "--config") -> dict[str, Any]:
    """The complete configuration of ``config`` (with ``constraint``), or ``q``'s usage error
    naming ``flag`` and, for a file whose error does not, the file."""
    from finstab._config import base_config

    try:
        return base_config(config, constraint)
    except ValueError as e:
        msg = str(e).removeprefix("config: ")
        if isinstance(config, str) and config not in msg:
            msg = f"{config}: {msg}"
        q.error(_one_line(f"{flag}: {msg}"))


def _check_seed(q: argparse.ArgumentParser, seed: int, count: int, limit: int = 2**64) -> None:
    """``q``'s usage error naming ``--seed`` unless the ``count`` seeds from ``seed`` are below
    ``limit`` (the envs' seeds: 2**64; SB3's: :data:`_SB3_SEEDS`)."""
    if seed + count > limit:
        seeds = f"the seeds {seed}..{seed + count - 1}" if count > 1 else "it"
        why = "SB3 takes seeds below 2**32" if limit == _SB3_SEEDS else f"{seeds} must be below 2**64"
        q.error(f"--seed: {seed} is too large: {why}")


def _check_policies(q: argparse.ArgumentParser, names: list[str]) -> None:
    """``q``'s usage error naming ``--policy`` unless every name is a policy (built-in, a
    valid SB3 model zip, an RLlib policy directory): :func:`finstab.policies.check_policy`."""
    from finstab.policies import check_policy

    for name in names:
        _check(q, None, check_policy, name, "--policy")


def _image_formats() -> set[str] | None:
    """The file extensions matplotlib writes (None without matplotlib)."""
    try:
        from matplotlib.backend_bases import FigureCanvasBase
    except ImportError:
        return None
    return set(FigureCanvasBase.get_supported_filetypes())


def main(argv: list[str] | None = None) -> int:
    """Runs the command line with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    p = build_parser()
    args = p.parse_args(argv)
    if args.cmd == "serve":
        from finstab.server import serve

        keys = [setting["path"] for setting in server_settings()]
        try:
            return serve(**{k: getattr(args, k) for k in keys})
        except (ValueError, OSError) as e:  # the server's own checks: one line naming the flag or file
            print(f"finstab serve: {e}", file=sys.stderr)
            return 2
    q = args.command_parser  # the command's parser: its usage line heads the errors of the checks below
    cmd = args.cmd or "demo"
    if cmd == "imitate":
        cfg = _config(q, args.config)
        if args.episode_s is not None:
            cfg["sim"]["episode_s"] = args.episode_s
            cfg = _config(q, cfg, flag="--episode-s")
        from finstab.rl.imitate import teacher_options

        opts = dict(args.expert_options or {})
        try:
            teacher_options(cfg, args.expert, opts)
        except (ValueError, TypeError) as e:
            q.error(_one_line(f"--expert-options: {str(e).removeprefix('expert_options: ')}"))
        if args.horizon_s is not None:
            if "horizon_s" in opts:
                q.error("--horizon-s: also given as horizon_s in --expert-options; give it once")
            try:
                teacher_options(cfg, args.expert, {"horizon_s": args.horizon_s})
            except ValueError as e:
                q.error(f"--horizon-s: {e}")
            opts["horizon_s"] = args.horizon_s
        _check_seed(q, args.seed, 1, _SB3_SEEDS)
        _check(q, "--out", check_output_dir, args.out)
        from finstab.rl.imitate import imitate

        try:
            info = imitate(cfg, args.out, episodes=args.episodes, rounds=args.rounds, seed=args.seed,
                           expert=args.expert, expert_options=opts, hidden=tuple(args.hidden), epochs=args.epochs)
        except ValueError as e:
            return _argument_error(cmd, e)
        print(f"{len(info['rounds'])} rounds in {info['wall_s']:.0f} s; model in {Path(args.out).resolve()}")
        return 0
    if cmd == "dataset":
        from finstab import dataset as ds

        _check_policies(q, args.policy)
        _config(q, args.config)
        if args.eval_env is not None:
            _config(q, args.eval_env, flag="--eval-env")
        _check_seed(q, args.seed, args.episodes * len(args.policy))
        info_keys = list(ds.DEFAULT_INFO if args.info is None else args.info)
        try:
            ds._check_info(info_keys)
        except ValueError as e:
            q.error(_one_line(f"--info: {str(e).removeprefix('info: ')}"))
        if args.out is not None:
            _check(q, "--out", check_output_dir, args.out)
        try:
            d = ds.create(args.policy, args.config, episodes=args.episodes, seed=args.seed, out=args.out,
                          dataset_id=args.id, noise=args.noise, info=info_keys, eval_config=args.eval_env,
                          description=args.description, author=args.author, author_email=args.author_email,
                          code_permalink=args.code_permalink, overwrite=args.overwrite)
        except ValueError as e:
            return _argument_error(cmd, e)
        print(f"{d.spec.dataset_id}: {d.total_episodes} episodes, {d.total_steps} steps in {d.storage.data_path.parent}")
        return 0
    if cmd == "offline":
        from finstab.rl.offline import train_offline

        _check(q, "--out", check_output_dir, args.out)
        try:
            run = train_offline(args.dataset, args.out, algo=args.algo, steps=args.steps, seed=args.seed,
                                batch_size=args.batch_size, gamma=args.gamma, learning_rate=args.learning_rate,
                                action=args.action, observation=args.observation, root=args.datasets_root)
        except ValueError as e:
            return _argument_error(cmd, e)
        print(f"{run['algo']}: {run['steps']} steps in {run['seconds']:.0f} s; policy {Path(args.out).resolve() / 'policy.d3'}")
        return 0
    if cmd == "curves":
        from finstab.rl.analysis import read_run_dir

        for run in args.runs:
            _check(q, "RUN_DIR", read_run_dir, run)
        _check(q, "--out", check_output_file, args.out, _image_formats())
        from finstab.rl import learning_curves

        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        try:
            res = learning_curves(args.runs, args.out, **({} if args.references is None else
                                                           {"references": tuple(args.references)}))
        except ValueError as e:
            return _argument_error(cmd, e)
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
    if cmd == "plot":
        _check_policies(q, args.policy)
        _config(q, args.config, args.constraint)
        _check_seed(q, args.seed, 1)
        if args.window and not args.window[0] < args.window[1]:
            q.error(f"--window: T0 {args.window[0]:g} is not below T1 {args.window[1]:g}")
        _check(q, "--out", check_output_file, args.out, _image_formats())
        try:
            return plot(args)
        except ValueError as e:
            return _argument_error(cmd, e)
    if cmd == "train":
        import yaml

        over = {}
        for kv in args.hyperparams:
            if "=" not in kv:
                q.error(f"--hyperparams: {kv!r} is not KEY=VALUE")
            k, v = kv.split("=", 1)
            try:
                over[k] = yaml.safe_load(v)
            except yaml.YAMLError as e:
                q.error(f"--hyperparams: {kv!r}: the value is not YAML ({getattr(e, 'problem', None) or e})")
        if args.backend == "rllib":
            from finstab.rl import rllib

            if args.trained_agent is not None:
                q.error("-i/--trained-agent: only with --backend sb3")
            if args.torch_threads is not None:
                q.error("--torch-threads: only with --backend sb3 (RLlib's workers use one torch thread each)")
            if args.algo not in rllib.ALGOS:
                q.error(f"--algo: {args.algo!r} is not offered by the rllib backend ({', '.join(rllib.ALGOS)})")
        else:
            from finstab.rl.train import check_overrides, check_trained_agent

            for flag in ("num_env_runners", "envs_per_runner", "address"):
                if getattr(args, flag) is not None:
                    q.error(f"--{flag.replace('_', '-')}: only with --backend rllib")
            _check(q, None, check_overrides, args.algo, over, "--hyperparams")
            _check_seed(q, args.seed, 1, _SB3_SEEDS)
            if args.trained_agent is not None:
                _check(q, None, check_trained_agent, args.trained_agent, args.algo, over, "-i/--trained-agent")
        _config(q, args.config, args.constraint)
        _check(q, "--out", check_output_dir, args.out)
        if args.backend == "rllib":
            try:
                info = rllib.train(args.algo, args.timesteps, args.config, args.out, seed=args.seed,
                                   constraint=args.constraint, num_env_runners=args.num_env_runners,
                                   envs_per_runner=args.envs_per_runner, address=args.address,
                                   eval_episodes=args.eval_episodes, overrides=over,
                                   verbose=0 if args.no_progress else 1)
            except (ValueError, ConnectionError) as e:
                return _argument_error(cmd, e)
        else:
            from finstab.rl import train

            try:
                info = train(args.algo, args.timesteps, args.config, args.out, seed=args.seed,
                             constraint=args.constraint, eval_episodes=args.eval_episodes,
                             progress_bar=not args.no_progress, tensorboard=not args.no_tensorboard, overrides=over,
                             trained_agent=args.trained_agent, torch_threads=args.torch_threads or 1)
            except ValueError as e:
                return _argument_error(cmd, e)
        print(f"{args.algo}: {info['timesteps']} steps in {info['wall_s']:.0f} s; model in {Path(args.out).resolve()}")
        if info["eval_mean_return"]:
            print(f"held-out mean return: first {info['eval_mean_return'][0]:.1f}, last {info['eval_mean_return'][-1]:.1f}")
        return 0
    if cmd == "evaluate":
        from finstab.rl import EVAL_SEED, comparison, evaluate, table
        from finstab.rl.grid import conditions

        _check_policies(q, args.policy)
        _config(q, args.config, args.constraint)
        envs = args.episodes * (len(conditions()) if args.grid == "full" else 1)
        if envs > _core.MAX_ENVS:
            q.error(f"--episodes: {args.episodes} episodes per condition make {envs} envs, above the maximum, "
                    f"{_core.MAX_ENVS}")
        seed = EVAL_SEED if args.seed is None else args.seed
        _check_seed(q, seed, envs)
        _check(q, "--out", check_output_dir, args.out)
        try:
            res = evaluate(args.policy, args.config, episodes=args.episodes, seed=seed, out=args.out,
                           constraint=args.constraint, bound=not args.no_bound, grid=args.grid)
        except ValueError as e:
            return _argument_error(cmd, e)
        print(table(res))
        print()
        print(comparison(res))
        print(f"written to {Path(args.out).resolve()}")
        return 0
    if cmd == "reproduce":
        _check_seed(q, args.seed, 1)
        _check(q, "--out", check_output_dir, args.out)
        return reproduce(args)
    if cmd == "bench":
        if args.json is not None and args.json != "-":
            _check(q, "--json", check_output_file, args.json)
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
    _config(q, args.config)
    _check_seed(q, args.seed, args.episodes)
    if args.png != "none":
        formats = _image_formats()
        if formats is not None:  # without matplotlib the demo prints its table alone
            _check(q, "--png", check_output_file, args.png, formats)
    return demo(args)


def cli() -> None:
    """The ``finstab`` console script (and ``python -m finstab``). Ctrl-C ends it with one line
    on stderr and exit status 130 (128 + SIGINT, as a shell reports it), not a traceback."""
    try:
        code = main()
    except KeyboardInterrupt:
        print("finstab: interrupted", file=sys.stderr)
        code = 130
    sys.exit(code)


if __name__ == "__main__":
    cli()
