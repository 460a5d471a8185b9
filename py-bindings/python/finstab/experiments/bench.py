"""``python -m finstab bench``: env-steps/s of finstab's Python front ends against the
environments a user would otherwise pick, measured in the same process.

Method: for every (front end, batch size, thread count) the env is built, reset, stepped 20
times as warm-up, then stepped in timed rounds of at least ``seconds`` each; the result is the
median over ``repeats`` rounds, in env-steps per second (batch size × steps / time). Actions
are constant (zero) so that the policy costs nothing; finstab runs with every physics
feature on (the default preset: 64 wave components, passive twin, Poisson obstacles, the
shield). Ratios are ours / comparator at the same batch size (and thread count where the
comparator has threads). The 1 → 2 thread scaling at the largest batch is also measured in
paired rounds (1-thread and 2-thread rounds alternating; the median of the pairs' ratios),
which the VM's drift between the table's separate medians does not bias. Memory: the resident-set growth while building and stepping each
finstab env, and the process peak.

Comparators: Gymnasium's numpy ``CartPoleVectorEnv`` (``make_vec("CartPole-v1",
vectorization_mode="vector_entry_point")``), ``gymnasium.vector.SyncVectorEnv`` over
``FinStabEnv``, SB3's ``DummyVecEnv`` over ``FinStabEnv``, and EnvPool's ``Pendulum-v1`` if
``envpool`` is installed. The PPO measurement times one SB3 PPO cycle (a rollout of
``n_steps`` × ``num_envs`` steps and one training phase) and the share of it spent inside the
env's ``step``.

RLlib (when ``ray[rllib]`` is installed): the sampling rate of RLlib's EnvRunners, each
stepping one native ``FinStabVectorEnv`` (``train --backend rllib``'s setup: PPO, the
observation filter on), with 1 and 2 EnvRunners × N envs, beside the rollout rate of SB3's PPO
on ``FinStabVecEnv`` with the same envs in this process; and one whole RLlib PPO iteration
(sampling + learning) with the share of it the env's ``step`` takes.

Rendering: frames/s of ``FinStabEnv.render()`` and of ``FinStabVectorEnv.render_frames()``
(batches of 8 and 64 on 1 and 2 threads) at 600 × 400, and, when moviepy is installed, the
rate at which it encodes those frames to MP4 (what ``RecordVideo`` adds on top).
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["main", "ppo_cycle", "render_rates", "report", "rllib_rates", "rllib_report", "run"]

BATCHES = (1, 16, 256, 1024, 4096)
THREADS = (1, 2)


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _round_steps(step: Callable[[], Any], seconds: float) -> int:
    """Steps per round so that a round lasts about ``seconds``."""
    t = time.perf_counter()
    k = 0
    while time.perf_counter() - t < seconds / 4:
        step()
        k += 1
    return max(1, int(4 * k))


def _timed_rate(step: Callable[[], Any], steps: int, batch: int) -> float:
    """Env-steps/s of ``steps`` calls of ``step`` on ``batch`` envs."""
    t = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * batch / (time.perf_counter() - t)


def _rate(step: Callable[[], Any], batch: int, seconds: float, repeats: int) -> float:
    for _ in range(20):
        step()
    per_round = _round_steps(step, seconds)
    return statistics.median(_timed_rate(step, per_round, batch) for _ in range(repeats))


def thread_scaling(n: int, seconds: float, pairs: int) -> dict[str, Any]:
    """1 → 2 threads at ``n`` envs (info="all"), in paired rounds: both envs are built
    first, then a round on 1 thread and a round on 2 alternate ``pairs`` times; the figure
    is the median of the pairs' ratios. The VM's speed drifts by tens of percent between
    the separate medians of the main table; adjacent rounds see nearly the same machine."""
    (one, _), (two, _) = _finstab_vector(n, 1, "all"), _finstab_vector(n, 2, "all")
    for _ in range(20):
        one()
        two()
    per_round = _round_steps(one, seconds)
    ratios = []
    for _ in range(pairs):
        r1 = _timed_rate(one, per_round, n)
        ratios.append(_timed_rate(two, per_round, n) / r1)
    return {"batch": n, "pairs": pairs, "ratios": ratios, "median": statistics.median(ratios)}


def _finstab_vector(n: int, threads: int, info: str) -> tuple[Callable[[], Any], float]:
    from finstab import FinStabVectorEnv

    before = _rss_mb()
    env = FinStabVectorEnv(n, num_threads=threads, info=info)
    env.reset(seed=0)
    a = np.zeros((n, 2), np.float32)
    env.step(a)
    return (lambda: env.step(a)), _rss_mb() - before


def _finstab_sb3(n: int, threads: int) -> tuple[Callable[[], Any], float]:
    from finstab.sb3 import FinStabVecEnv

    before = _rss_mb()
    env = FinStabVecEnv(n, num_threads=threads)
    env.reset()
    a = np.zeros((n, 2), np.float32)
    env.step(a)
    return (lambda: env.step(a)), _rss_mb() - before


def _finstab_single() -> Callable[[], Any]:
    from finstab import FinStabEnv

    env = FinStabEnv(episode_s=1e6)
    env.reset(seed=0)
    a = np.zeros(2, np.float32)
    return lambda: env.step(a)


def _cartpole(n: int) -> Callable[[], Any]:
    import gymnasium as gym

    env = gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    a = np.zeros(n, np.int64)
    return lambda: env.step(a)


def _sync(n: int) -> Callable[[], Any]:
    from gymnasium.vector import SyncVectorEnv

    from finstab import FinStabEnv

    env = SyncVectorEnv([lambda: FinStabEnv() for _ in range(n)])
    env.reset(seed=0)
    a = np.zeros((n, 2), np.float32)
    return lambda: env.step(a)


def _dummy(n: int) -> Callable[[], Any]:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from finstab import FinStabEnv

    env = DummyVecEnv([lambda: FinStabEnv() for _ in range(n)])
    env.reset()
    a = np.zeros((n, 2), np.float32)
    return lambda: env.step(a)


def _envpool(n: int, threads: int) -> Callable[[], Any] | None:
    try:
        import envpool
    except ImportError:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = envpool.make("Pendulum-v1", env_type="gymnasium", num_envs=n, num_threads=threads, batch_size=n)
        env.reset()  # (its Box spaces warn about their float64 bounds)
    a = np.zeros((n, 1), np.float32)
    return lambda: env.step(a)


def ppo_cycle(num_envs: int = 16, n_steps: int = 256, cycles: int = 3) -> dict[str, float]:
    """Times SB3 PPO cycles (rollout + train) on ``FinStabVecEnv`` and the env's share."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    from finstab.sb3 import FinStabVecEnv

    class Timed(VecEnvWrapper):
        def __init__(self, venv: Any) -> None:
            super().__init__(venv)
            self.seconds = 0.0

        def reset(self) -> Any:
            return self.venv.reset()

        def step_async(self, actions: np.ndarray) -> None:
            self._t = time.perf_counter()
            self.venv.step_async(actions)

        def step_wait(self) -> Any:
            out = self.venv.step_wait()
            self.seconds += time.perf_counter() - self._t
            return out

    timed = Timed(FinStabVecEnv(num_envs, "train"))
    env = VecNormalize(timed)
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=min(1024, n_steps * num_envs), seed=0, verbose=0, device="cpu")
    model.learn(total_timesteps=n_steps * num_envs)  # warm-up cycle
    timed.seconds = 0.0
    t = time.perf_counter()
    model.learn(total_timesteps=cycles * n_steps * num_envs, reset_num_timesteps=False)
    total = time.perf_counter() - t
    return {
        "num_envs": num_envs,
        "n_steps": n_steps,
        "cycles": cycles,
        "cycle_s": total / cycles,
        "env_s_per_cycle": timed.seconds / cycles,
        "env_share": timed.seconds / total,
    }


def _sb3_rollout_rate(num_envs: int, n_steps: int, repeats: int) -> float:
    """Env-steps/s of SB3 PPO's rollout collection (policy + env + buffer, no training) on
    ``FinStabVecEnv(num_envs)`` behind ``VecNormalize``: the median of ``repeats`` rollouts."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab.sb3 import FinStabVecEnv

    env = VecNormalize(FinStabVecEnv(num_envs, "train"))
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=min(512, n_steps * num_envs), seed=0, verbose=0,
                device="cpu")
    _, callback = model._setup_learn(n_steps * num_envs * (repeats + 1), callback=None)
    callback.on_training_start(locals(), globals())
    rates = []
    for k in range(repeats + 1):
        t = time.perf_counter()
        model.collect_rollouts(env, callback, model.rollout_buffer, n_rollout_steps=n_steps)
        if k:  # the first is a warm-up
            rates.append(n_steps * num_envs / (time.perf_counter() - t))
    env.close()
    return statistics.median(rates)


def rllib_rates(quick: bool = False, repeats: int = 3) -> dict[str, Any] | None:
    """RLlib's sampling rate with 1 and 2 EnvRunners × N envs (each runner one native
    ``FinStabVectorEnv``, PPO with the observation filter, as ``train --backend rllib``),
    SB3's PPO rollout rate on ``FinStabVecEnv`` with the same envs in-process, and one RLlib
    PPO iteration with the env's share of it. None without ``ray[rllib]``."""
    try:
        import ray
        from ray.tune.registry import register_env
    except ImportError:
        return None
    import torch

    from finstab.rl import rllib

    torch.set_num_threads(1)
    n = 4 if quick else 16
    steps = 256 if quick else 4096  # per runner and repeat
    layouts = (1,) if quick else (1, 2)
    rows: list[dict[str, Any]] = []
    started = rllib._init_ray(None, max(layouts), 0)
    try:
        register_env(rllib.ENV_NAME, rllib.env_creator)
        for k in layouts:
            hp = rllib.hyperparams("ppo")
            batch = 1024 if quick else 8192
            hp["training"].update(train_batch_size_per_learner=batch, minibatch_size=min(512, batch))
            algo = rllib.build_config("ppo", hp, {"config": "train", "seed": 0}, 0, k, n).build_algo()
            try:
                group = algo.env_runner_group
                group.foreach_env_runner(lambda r: len(r.sample(num_timesteps=steps)), local_env_runner=False)
                rates = []
                for _ in range(repeats):
                    t = time.perf_counter()
                    group.foreach_env_runner(lambda r: len(r.sample(num_timesteps=steps)), local_env_runner=False)
                    rates.append(k * steps / (time.perf_counter() - t))
                before = group.foreach_env_runner(rllib._runner_report, local_env_runner=False)
                t = time.perf_counter()
                algo.train()
                it_s = time.perf_counter() - t
                after = group.foreach_env_runner(rllib._runner_report, local_env_runner=False)
                env_s = sum(a["step_s"] - b["step_s"] for a, b in zip(after, before)) / k
            finally:
                algo.stop()
            sb3 = _sb3_rollout_rate(k * n, max(8, steps // n), repeats)
            rows.append({"env_runners": k, "envs_per_runner": n, "rllib_sample_steps_per_s": statistics.median(rates),
                         "sb3_rollout_steps_per_s": sb3, "iteration_s": it_s, "iteration_env_steps": batch,
                         "iteration_env_share": env_s / it_s})
            r = rows[-1]
            print(f"  RLlib {k} EnvRunner(s) × {n} envs: sampling {r['rllib_sample_steps_per_s']:,.0f} env-steps/s, "
                  f"SB3 PPO rollout ({k * n} envs) {sb3:,.0f}; iteration {it_s:.1f} s, env {100 * r['iteration_env_share']:.1f} %",
                  file=sys.stderr)
    finally:
        if started:
            ray.shutdown()
    return {"rows": rows, "ray_version": ray.__version__}


def render_rates(quick: bool = False, seconds: float = 0.5, repeats: int = 3) -> dict[str, Any]:
    """Frames/s of the rgb_array renderer (600 × 400): one env, batches on 1 and 2 threads,
    and — when moviepy is installed — the MP4 encoding that recording adds."""
    from finstab import _core
    from finstab.env import FinStabEnv
    from finstab.vector import FinStabVectorEnv

    if quick:
        seconds, repeats = 0.05, 1
    out: dict[str, Any] = {"width": _core.RENDER_WIDTH_PX, "height": _core.RENDER_HEIGHT_PX, "rows": []}
    env = FinStabEnv(render_mode="rgb_array", episode_s=1e6)
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.array([0.3, -0.3], np.float32))
    out["rows"].append({"what": "FinStabEnv.render()", "frames": 1, "threads": 1,
                        "frames_per_s": _rate(env.render, 1, seconds, repeats)})
    out["step_per_s"] = _rate(lambda: env.step(np.array([0.3, -0.3], np.float32)), 1, seconds, repeats)
    for n in ((8,) if quick else (8, 64)):
        for th in ((1,) if quick else (1, 2)):
            v = FinStabVectorEnv(n, render_mode="rgb_array", num_threads=th, info="episode")
            v.reset(seed=0)
            out["rows"].append({"what": "FinStabVectorEnv.render_frames()", "frames": n, "threads": th,
                                "frames_per_s": _rate(v.render_frames, n, seconds, repeats)})
    try:
        import tempfile

        from moviepy.video.io.ImageSequenceClip import ImageSequenceClip

        frames = []
        for k in range(20 if quick else 100):
            env.step(np.array([np.sin(0.1 * k), 0.0], np.float32))
            frames.append(env.render())
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            ImageSequenceClip(frames, fps=10).write_videofile(f"{d}/x.mp4", logger=None)
            out["encode_frames_per_s"] = len(frames) / (time.perf_counter() - t)
    except ImportError:
        out["encode_frames_per_s"] = None
    return out


def remote_rates(quick: bool = False, seconds: float = 0.5, repeats: int = 5) -> dict[str, Any]:
    """The server over loopback: a ``python -m finstab serve`` process, stepped by
    ``FinStabVectorEnv(..., address=...)`` from this one (1, 256, 4096-env worlds, both info
    modes) beside the same front end in-process, and the median round trip of one 1-env
    Step (finstab's client, and the dm_env_rpc package's pure-Python gRPC client)."""
    import subprocess

    from finstab import FinStabVectorEnv

    if quick:
        seconds, repeats = 0.05, 3
    p = subprocess.Popen([sys.executable, "-m", "finstab", "serve", "--address", "127.0.0.1:0"],
                         stdout=subprocess.PIPE, text=True)
    rows: list[dict[str, Any]] = []
    try:
        assert p.stdout is not None
        address = p.stdout.readline().split()[-1]
        for n in ((1, 256) if quick else (1, 256, 4096)):
            for info in ("all", "episode"):
                rates = {}
                for where in ("in-process", "remote"):
                    env = FinStabVectorEnv(n, info=info, address=address if where == "remote" else None)
                    env.reset(seed=0)
                    a = np.zeros((n, 2), np.float32)
                    rates[where] = _rate(lambda: env.step(a), n, seconds, repeats)
                    env.close()
                rows.append({"batch": n, "info": info, **rates, "ratio": rates["remote"] / rates["in-process"]})
                print(f"  remote batch {n:>5} info={info:<7}: {rates['remote'] / 1e6:8.3f} M steps/s "
                      f"({100 * rows[-1]['ratio']:.0f} % of in-process)", file=sys.stderr)
        # Round trips of a 1-env Step.
        env = FinStabVectorEnv(1, info="episode", address=address)
        env.reset(seed=0)
        a = np.zeros((1, 2), np.float32)
        lat = []
        for _ in range(200 if quick else 3000):
            t = time.perf_counter()
            env.step(a)
            lat.append(time.perf_counter() - t)
        env.close()
        rtt = {"finstab client (FinStabVectorEnv, 1 env, info=episode)": statistics.median(lat)}
        try:
            import grpc
            from dm_env_rpc.v1 import connection, dm_env_rpc_pb2 as pb, tensor_utils

            c = connection.Connection(grpc.insecure_channel(address))
            w = c.send(pb.CreateWorldRequest()).world_name
            specs = c.send(pb.JoinWorldRequest(world_name=w)).specs
            uid = next(u for u, s in specs.observations.items() if s.name == "observation")
            req = pb.StepRequest(actions={1: tensor_utils.pack_tensor(np.zeros(2, np.float32))}, requested_observations=[uid])
            lat = []
            for _ in range(200 if quick else 3000):
                t = time.perf_counter()
                c.send(req)
                lat.append(time.perf_counter() - t)
            c.close()
            rtt["dm_env_rpc Python client (grpcio), observation only"] = statistics.median(lat)
        except ImportError:
            pass
    finally:
        p.terminate()
        p.wait(timeout=30)
    return {"rows": rows, "round_trip_s": rtt}


def run(quick: bool = False, seconds: float = 0.5, repeats: int = 5) -> dict[str, Any]:
    """All measurements; see the module docs."""
    import numpy as np  # noqa: F401  (imported above; kept for clarity when run standalone)

    batches = (1, 256) if quick else BATCHES
    threads = (1,) if quick else THREADS
    if quick:
        seconds, repeats = 0.05, 3
    rows: list[dict[str, Any]] = []

    def add(name: str, n: int, th: int | None, fn: Callable[[], Any] | None, mem: float | None = None) -> None:
        if fn is None:
            return
        rows.append({"env": name, "batch": n, "threads": th, "steps_per_s": _rate(fn, n, seconds, repeats), "memory_mb": mem})
        print(f"  {name:<38} batch {n:>5} threads {th if th else '-':>2}: {rows[-1]['steps_per_s'] / 1e6:8.3f} M steps/s", file=sys.stderr)

    for n in batches:
        for th in threads:
            fn, mem = _finstab_vector(n, th, "all")
            add("FinStabVectorEnv (info=all)", n, th, fn, mem)
            fn, mem = _finstab_vector(n, th, "episode")
            add("FinStabVectorEnv (info=episode)", n, th, fn, mem)
            fn, mem = _finstab_sb3(n, th)
            add("finstab.sb3.FinStabVecEnv", n, th, fn, mem)
            add("EnvPool Pendulum-v1", n, th, _envpool(n, th))
        if n == 1:
            add("FinStabEnv", 1, 1, _finstab_single())
        add("Gymnasium CartPoleVectorEnv (numpy)", n, None, _cartpole(n))
        if n <= (16 if quick else 256):
            add("SyncVectorEnv[FinStabEnv]", n, None, _sync(n))
            add("DummyVecEnv[FinStabEnv]", n, None, _dummy(n))
    # (1024 in the quick run: at least MIN_PARALLEL_ENVS, so that the second thread works)
    scaling = thread_scaling(1024 if quick else max(batches), seconds, 3 if quick else 7)
    ppo = ppo_cycle(num_envs=4 if quick else 16, n_steps=64 if quick else 256, cycles=1 if quick else 3)
    render = render_rates(quick)
    remote = remote_rates(quick)
    rl = rllib_rates(quick)
    return {
        "rows": rows,
        "threads_paired": scaling,
        "remote": remote,
        "rllib": rl,
        "ppo": ppo,
        "render": render,
        "peak_memory_mb": _peak_mb(),
        "machine": _machine(),
        "quick": quick,
    }


def _machine() -> dict[str, Any]:
    model = "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    from finstab import _core

    return {"cpu": model, "cores": os.cpu_count(), "finstab": _core.__version__, "python": sys.version.split()[0]}


def _get(rows: list[dict[str, Any]], env: str, n: int, th: int | None) -> float | None:
    for r in rows:
        if r["env"] == env and r["batch"] == n and (th is None or r["threads"] in (th, None)):
            return float(r["steps_per_s"])
    return None


def report(res: dict[str, Any]) -> str:
    """The markdown tables: rates, ratios, targets and the PPO share."""
    rows = res["rows"]
    batches = sorted({r["batch"] for r in rows})
    threads = sorted({r["threads"] for r in rows if r["threads"]})
    names = list(dict.fromkeys(r["env"] for r in rows))
    m = res["machine"]
    out = [f"Machine: {m['cpu']}, {m['cores']} cores; finstab {m['finstab']}, Python {m['python']}.", ""]
    head = "| env | threads | " + " | ".join(f"{b}" for b in batches) + " |"
    out += ["Env-steps/s (millions, median of repeats), by batch size:", "", head, "|" + "---|" * (len(batches) + 2)]
    for name in names:
        for th in ([None] if all(r["threads"] is None for r in rows if r["env"] == name) else threads):
            cells = []
            for b in batches:
                v = next((r["steps_per_s"] for r in rows if r["env"] == name and r["batch"] == b and r["threads"] == th), None)
                cells.append("—" if v is None else f"{v / 1e6:.3f}")
            if any(c != "—" for c in cells):
                out.append(f"| {name} | {th if th else '—'} | " + " | ".join(cells) + " |")
    ours = "FinStabVectorEnv (info=all)"
    fast = "FinStabVectorEnv (info=episode)"
    out += ["", "Ratios (ours / comparator) at the same batch size, best thread count of each:", "",
            "| batch | ours / CartPoleVectorEnv | ours (info=episode) / CartPoleVectorEnv | ours / SyncVectorEnv | sb3 / DummyVecEnv | ours / EnvPool Pendulum |",
            "|---|---|---|---|---|---|"]

    def best(env: str, b: int) -> float | None:
        vals = [float(r["steps_per_s"]) for r in rows if r["env"] == env and r["batch"] == b]
        return max(vals) if vals else None

    def ratio(x: float | None, y: float | None) -> str:
        return "—" if x is None or y is None else f"{x / y:.2f}×"

    for b in batches:
        out.append(
            f"| {b} | {ratio(best(ours, b), best('Gymnasium CartPoleVectorEnv (numpy)', b))} | "
            f"{ratio(best(fast, b), best('Gymnasium CartPoleVectorEnv (numpy)', b))} | "
            f"{ratio(best(ours, b), best('SyncVectorEnv[FinStabEnv]', b))} | "
            f"{ratio(best('finstab.sb3.FinStabVecEnv', b), best('DummyVecEnv[FinStabEnv]', b))} | "
            f"{ratio(best(ours, b), best('EnvPool Pendulum-v1', b))} |"
        )
    out += ["", "Targets:", "", "| target | measured | met |", "|---|---|---|"]

    def target(text: str, value: float | None, goal: float, fmt: str) -> None:
        if value is None:
            out.append(f"| {text} | not measured | — |")
        else:
            out.append(f"| {text} | {fmt.format(value)} | {'yes' if value >= goal else 'no'} |")

    big = max(batches)
    target(f"≥ 10 M env-steps/s, FinStabVectorEnv.step, {big} envs, 2 threads (info=all)", _get(rows, ours, big, 2), 10e6, "{:,.0f}")
    target(f"≥ 14 M env-steps/s, the same with info='episode'", _get(rows, fast, big, 2), 14e6, "{:,.0f}")
    target("≥ 200 k env-steps/s, FinStabEnv.step", _get(rows, "FinStabEnv", 1, 1), 2e5, "{:,.0f}")
    target("≥ 200 k env-steps/s, 1-env FinStabVectorEnv (info=all)", best(ours, 1), 2e5, "{:,.0f}")
    target("… the same with info='episode'", best(fast, 1), 2e5, "{:,.0f}")
    for b in batches:
        if b <= 256:
            r = (best(ours, b) or 0) / (best("Gymnasium CartPoleVectorEnv (numpy)", b) or float("inf"))
            target(f"faster than CartPoleVectorEnv at {b} envs (info=all)", r, 1.0, "{:.2f}×")
    cp = best("Gymnasium CartPoleVectorEnv (numpy)", big)
    target(f"≥ 0.5× CartPoleVectorEnv at {big} envs (info=all)", None if cp is None else (best(ours, big) or 0) / cp, 0.5, "{:.2f}×")
    ep = best("EnvPool Pendulum-v1", big)
    target(f"≥ 15× EnvPool Pendulum at {big} envs (info=all)", None if ep is None else (best(ours, big) or 0) / ep, 15.0, "{:.1f}×")
    target(f"≥ 30× EnvPool Pendulum at {big} envs (info=all)", None if ep is None else (best(ours, big) or 0) / ep, 30.0, "{:.1f}×")
    one, two = _get(rows, ours, big, 1), _get(rows, ours, big, 2)
    target(f"≥ 1.8× from 1 to 2 threads at {big} envs (info=all), the table's medians", None if not one or not two else two / one, 1.8, "{:.2f}×")
    sc = res.get("threads_paired")
    if sc:
        spread = f"{min(sc['ratios']):.2f}–{max(sc['ratios']):.2f}×"
        target(f"≥ 1.7× from 1 to 2 threads at {sc['batch']} envs (info=all), median of {sc['pairs']} paired rounds ({spread})",
               sc["median"], 1.7, "{:.2f}×")
    p = res["ppo"]
    out.append(f"| env share of an SB3 PPO cycle < 5 % | {100 * p['env_share']:.1f} % ({p['num_envs']} envs × {p['n_steps']} steps, cycle {p['cycle_s']:.2f} s) | {'yes' if p['env_share'] < 0.05 else 'no'} |")
    rd = res.get("render")
    if rd:
        out += ["", f"Rendering ({rd['width']} × {rd['height']} rgb_array frames):", "",
                "| what | frames per call | threads | frames/s |", "|---|---|---|---|"]
        for r in rd["rows"]:
            out.append(f"| {r['what']} | {r['frames']} | {r['threads']} | {r['frames_per_s']:,.0f} |")
        single = rd["rows"][0]["frames_per_s"]
        line = (f"A frame costs {rd['step_per_s'] / single:.0f} FinStabEnv steps "
                f"({1e3 / single:.2f} ms vs {1e6 / rd['step_per_s']:.1f} µs per step)")
        if rd.get("encode_frames_per_s"):
            line += (f"; moviepy encodes {rd['encode_frames_per_s']:,.0f} frames/s, so recording a video is "
                     f"{single / rd['encode_frames_per_s']:.1f}× more encoding than drawing")
        out += ["", line + "."]
    rm = res.get("remote")
    if rm:
        out += ["", "Served over loopback (`python -m finstab serve` in another process; `FinStabVectorEnv(..., address=...)`):", "",
                "| envs per world | info | remote M env-steps/s | in-process M env-steps/s | remote / in-process |", "|---|---|---|---|---|"]
        for r in rm["rows"]:
            out.append(f"| {r['batch']} | {r['info']} | {r['remote'] / 1e6:.3f} | {r['in-process'] / 1e6:.3f} | {100 * r['ratio']:.0f} % |")
        out += [""] + [f"Median round trip of a 1-env Step, {k}: {1e6 * v:.0f} µs." for k, v in rm["round_trip_s"].items()]
        big_r = max((r for r in rm["rows"] if r["info"] == "all"), key=lambda r: r["batch"])
        out += ["", "| target | measured | met |", "|---|---|---|"]
        target(f"a {big_r['batch']}-env world ≥ 50 % of in-process (info=all)", 100 * big_r["ratio"], 50.0, "{:.0f} %")
        first = next(iter(rm["round_trip_s"].values()))
        out.append(f"| 1-env Step round trip ≤ 150 µs median | {1e6 * first:.0f} µs | {'yes' if first <= 150e-6 else 'no'} |")
    rl = res.get("rllib")
    if rl:
        out += rllib_report(rl)
    out += ["", f"Peak memory of the benchmark process: {res['peak_memory_mb']:.0f} MB; finstab envs' resident-set growth: "
            + ", ".join(f"{r['batch']} envs {r['memory_mb']:.1f} MB" for r in rows if r["env"] == ours and r["threads"] == threads[0] and r["memory_mb"] is not None)]
    return "\n".join(out)


def rllib_report(rl: dict[str, Any]) -> list[str]:
    """The report's lines of :func:`rllib_rates`' result."""
    out = ["", f"RLlib (Ray {rl['ray_version']}; every EnvRunner one native FinStabVectorEnv; PPO, observation filter on) "
           "beside SB3's PPO rollout on FinStabVecEnv with the same envs:", "",
           "| EnvRunners × envs | RLlib sampling env-steps/s | SB3 PPO rollout env-steps/s | RLlib / SB3 | RLlib PPO iteration | env's share of it |",
           "|---|---|---|---|---|---|"]
    for r in rl["rows"]:
        out.append(f"| {r['env_runners']} × {r['envs_per_runner']} | {r['rllib_sample_steps_per_s']:,.0f} | "
                   f"{r['sb3_rollout_steps_per_s']:,.0f} | {r['rllib_sample_steps_per_s'] / r['sb3_rollout_steps_per_s']:.2f}× | "
                   f"{r['iteration_s']:.1f} s ({r['iteration_env_steps']} steps) | {100 * r['iteration_env_share']:.1f} % |")
    return out


def main(quick: bool, as_json: str | None) -> int:
    """``python -m finstab bench``: runs the benchmark, prints the report, writes the raw
    results to ``as_json`` if given (``-``: standard output); returns the exit code."""
    res = run(quick=quick)
    text = report(res)
    print(text)
    if as_json:
        if as_json == "-":
            print(json.dumps(res, indent=1))
        else:
            os.makedirs(os.path.dirname(as_json) or ".", exist_ok=True)
            with open(as_json, "w") as f:
                json.dump(res, f, indent=1)
    return 0
