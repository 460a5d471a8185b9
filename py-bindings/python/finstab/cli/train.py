"""``train --algo {ppo,sac,td3,ppo_lstm} [--timesteps N] [--config PRESET] --out DIR [--seed S]``: an
SB3 agent with the hyperparameters of ``finstab/data/hyperparams/ALGO.yml`` (see ``finstab.rl``;
``ppo_lstm``: sb3-contrib's ``RecurrentPPO``; ``-i MODEL.zip`` continues a saved model);
``--backend rllib [--num-env-runners K] [--envs-per-runner N] [--address auto|HOST:PORT]``
trains PPO or SAC with Ray RLlib instead, on this machine or a Ray cluster (see
``finstab.rl.rllib``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from finstab._args import check_output_dir, non_negative_int, positive_int
from finstab.cli._common import ENVS, SB3_SEEDS, argument_error, check_arg, check_seed, checked_config

NAME = "train"
HELP = "train an SB3 agent (or an RLlib one: --backend rllib)"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``train``."""
    q.add_argument("--algo", required=True, choices=("ppo", "sac", "td3", "ppo_lstm"),
                   help="ppo_lstm: sb3-contrib's RecurrentPPO (an LSTM policy; sb3 backend only)")
    q.add_argument("--backend", default="sb3", choices=("sb3", "rllib"),
                   help="sb3 (default) or rllib (Ray RLlib: ppo or sac, on this machine or a Ray cluster)")
    q.add_argument("--num-env-runners", type=non_negative_int, default=None,
                   help="rllib: EnvRunners (sampling processes; default: rllib.yml's; 0 = sample in the driver)")
    q.add_argument("--envs-per-runner", type=ENVS, default=None,
                   help="rllib: envs in each EnvRunner's FinStabVectorEnv (default: rllib.yml's)")
    q.add_argument("--address", default=None,
                   help="rllib: a running Ray cluster to join ('auto' or HEAD_HOST:PORT; default: a local Ray on loopback)")
    q.add_argument("--timesteps", type=positive_int, default=None, help="default: the hyperparameter file's")
    q.add_argument("--config", default="train", help="preset or file (default train)")
    q.add_argument("--constraint", default=None, choices=("project", "penalize", "terminate"))
    q.add_argument("--out", required=True, help="output directory")
    q.add_argument("--seed", type=non_negative_int, default=0)
    q.add_argument("--eval-episodes", type=ENVS, default=16)
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    q.add_argument("--no-tensorboard", action="store_true")
    q.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override entries of the hyperparameter file (values parsed as YAML)")
    q.add_argument("-i", "--trained-agent", default=None, metavar="MODEL.zip",
                   help="continue from a saved model of the same algo (its weights, architecture and VecNormalize "
                        "statistics; RL Zoo's flag; sb3 backend only)")
    q.add_argument("--torch-threads", type=positive_int, default=None,
                   help="torch threads while training (sb3 backend; default 1, the fastest for these small networks)")


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``train`` (a usage error on ``q``, naming the flag) and runs it."""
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
        check_arg(q, None, check_overrides, args.algo, over, "--hyperparams")
        check_seed(q, args.seed, 1, SB3_SEEDS)
        if args.trained_agent is not None:
            check_arg(q, None, check_trained_agent, args.trained_agent, args.algo, over, "-i/--trained-agent")
    cfg = checked_config(q, args.config, args.constraint)
    check_arg(q, "--out", check_output_dir, args.out)
    if args.backend == "rllib":
        try:
            info = rllib.train(args.algo, args.timesteps, cfg, args.out, seed=args.seed,
                               num_env_runners=args.num_env_runners,
                               envs_per_runner=args.envs_per_runner, address=args.address,
                               eval_episodes=args.eval_episodes, overrides=over,
                               verbose=0 if args.no_progress else 1)
        except (ValueError, ConnectionError) as e:
            return argument_error(NAME, e)
    else:
        from finstab.rl import train

        try:
            info = train(args.algo, args.timesteps, cfg, args.out, seed=args.seed,
                         eval_episodes=args.eval_episodes,
                         progress_bar=not args.no_progress, tensorboard=not args.no_tensorboard, overrides=over,
                         trained_agent=args.trained_agent, torch_threads=args.torch_threads or 1)
        except ValueError as e:
            return argument_error(NAME, e)
    print(f"{args.algo}: {info['timesteps']} steps in {info['wall_s']:.0f} s; model in {Path(args.out).resolve()}")
    if info["eval_mean_return"]:
        print(f"held-out mean return: first {info['eval_mean_return'][0]:.1f}, last {info['eval_mean_return'][-1]:.1f}")
    return 0
