"""Training stable-baselines3 agents on finstab and evaluating them against the reference
controllers (``python -m finstab train`` / ``evaluate``).

- :func:`train`: SB3 (PPO, SAC or TD3) on :class:`finstab.sb3.FinStabVecEnv` with
  ``VecNormalize`` (saved with the model), an evaluation on held-out seeds (the same episodes
  at every evaluation) that keeps the best model, TensorBoard logs, SB3's progress bar and
  checkpoints. Hyperparameters: ``finstab/data/hyperparams.yml`` (RL-Zoo style).
- :func:`evaluate`: every policy (the built-in ones, run in Rust, or saved models) on the same
  held-out episodes: sea states 3–6 × speeds 8–18 kn × obstacles off/on; a markdown table,
  a CSV and a plot of the roll reduction by sea state.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from finstab.episode import policy_label, predictor, record

SEA_STATES = (3, 4, 5, 6)
SPEEDS_KN = (8.0, 10.0, 12.0, 14.0, 16.0, 18.0)
#: Seeds of the evaluation episodes (env i of an evaluation batch gets EVAL_SEED + i); the
#: training envs use the run's seed (default 0) + i, far from these.
EVAL_SEED = 1_000_000
ALGOS = ("ppo", "sac", "td3")


def hyperparams(algo: str) -> dict[str, Any]:
    """The hyperparameters of ``algo`` from ``finstab/data/hyperparams.yml``."""
    import yaml

    if algo not in ALGOS:
        raise ValueError(f"algo: {algo!r} is not one of {', '.join(ALGOS)}")
    path = Path(__file__).with_name("data") / "hyperparams.yml"
    data = yaml.safe_load(path.read_text())
    return dict(data[algo])


def _algo_class(algo: str) -> Any:
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]


def _base_config(config: Any, constraint: str | None) -> dict[str, Any]:
    from finstab._config import _base, loads

    import finstab

    base = finstab.resolve_config(_base(config))
    if constraint is not None:
        base["constraint"]["mode"] = constraint
    return loads(json.dumps(base))


class _HeldOutEval:
    """An ``EvalCallback`` that re-seeds its env before every evaluation, so that each
    evaluation runs the same held-out episodes (SB3's would continue the streams)."""

    @staticmethod
    def make(eval_env: Any, seed: int, **kwargs: Any) -> Any:
        from stable_baselines3.common.callbacks import EvalCallback

        class HeldOutEval(EvalCallback):
            def _on_step(self) -> bool:
                if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
                    self.eval_env.seed(seed)
                return bool(super()._on_step())

        return HeldOutEval(eval_env, **kwargs)


def train(
    algo: str,
    timesteps: int | None,
    config: Any,
    out: str | Path,
    seed: int = 0,
    constraint: str | None = None,
    eval_episodes: int = 16,
    evaluations: int = 20,
    progress_bar: bool = True,
    tensorboard: bool = True,
    checkpoints: int = 5,
    verbose: int = 0,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Trains ``algo`` and writes ``model.zip``, ``best_model.zip``, ``vecnormalize.pkl``,
    ``run.json`` (settings, wall time, final evaluation), ``evaluations.npz``, ``tb/`` and
    ``checkpoints/`` to ``out``. ``overrides`` replace entries of the hyperparameter file."""
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from finstab.sb3 import FinStabVecEnv

    hp = hyperparams(algo)
    for k, v in (overrides or {}).items():
        if k not in hp and k not in ("learning_starts", "train_freq", "gradient_steps", "n_steps", "batch_size"):
            raise ValueError(f"hyperparams: {k!r} is not a hyperparameter of {algo} ({', '.join(hp)})")
        hp[k] = v
    n_envs = int(hp.pop("n_envs"))
    total = int(timesteps if timesteps is not None else hp.pop("n_timesteps"))
    hp.pop("n_timesteps", None)
    normalize = bool(hp.pop("normalize", True))
    noise_std = hp.pop("action_noise_std", None)
    policy = hp.pop("policy")
    if "policy_kwargs" in hp and isinstance(hp["policy_kwargs"], str):
        hp["policy_kwargs"] = eval(hp["policy_kwargs"], {"dict": dict})  # RL-Zoo convention
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = _base_config(config, constraint)
    # VecMonitor: the episode returns SB3 logs (rollout/ep_rew_mean) and evaluates with.
    env: Any = VecMonitor(FinStabVecEnv(n_envs, cfg))
    env.seed(seed)
    eval_env: Any = VecMonitor(FinStabVecEnv(eval_episodes, cfg))
    if normalize:
        env = VecNormalize(env, gamma=hp.get("gamma", 0.99))
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    if noise_std is not None:
        hp["action_noise"] = NormalActionNoise(np.zeros(2), float(noise_std) * np.ones(2))
    if "learning_starts" in hp:
        hp["learning_starts"] = min(int(hp["learning_starts"]), max(0, total // 4))
    cls = _algo_class(algo)
    model = cls(
        policy,
        env,
        seed=seed,
        verbose=verbose,
        device="cpu",
        tensorboard_log=str(out / "tb") if tensorboard else None,
        **hp,
    )
    per_eval = max(1, total // max(1, evaluations) // n_envs)
    callbacks = [
        _HeldOutEval.make(
            eval_env,
            EVAL_SEED,
            n_eval_episodes=eval_episodes,
            eval_freq=per_eval,
            best_model_save_path=str(out),
            log_path=str(out),
            deterministic=True,
            verbose=0,
        )
    ]
    if checkpoints > 0:
        callbacks.append(
            CheckpointCallback(
                save_freq=max(1, total // checkpoints // n_envs),
                save_path=str(out / "checkpoints"),
                name_prefix=algo,
                save_vecnormalize=normalize,
            )
        )
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=CallbackList(callbacks), progress_bar=progress_bar, tb_log_name=algo)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    if normalize:
        env.save(str(out / "vecnormalize.pkl"))
    ev = np.load(out / "evaluations.npz") if (out / "evaluations.npz").exists() else None
    info = {
        "algo": algo,
        "timesteps": int(model.num_timesteps),
        "wall_s": wall,
        "seed": seed,
        "n_envs": n_envs,
        "config": cfg,
        "hyperparams": {k: (repr(v) if not isinstance(v, (int, float, str, bool)) else v) for k, v in hp.items()},
        "normalize": normalize,
        "eval_timesteps": [] if ev is None else ev["timesteps"].tolist(),
        "eval_mean_return": [] if ev is None else ev["results"].mean(axis=1).tolist(),
    }
    (out / "run.json").write_text(json.dumps(info, indent=1))
    return info


def load_model(path: str | Path) -> tuple[Any, Any, dict[str, Any]]:
    """A saved model (``model.zip`` or ``best_model.zip``), its ``VecNormalize`` statistics
    (``vecnormalize.pkl`` beside it, or None) and its ``run.json``."""
    path = Path(path)
    run_file = path.with_name("run.json")
    run = json.loads(run_file.read_text()) if run_file.exists() else {}
    algo = run.get("algo")
    classes = [algo] if algo else list(ALGOS)
    last: Exception | None = None
    for a in classes:
        try:
            model = _algo_class(a).load(path, device="cpu")
            break
        except Exception as e:  # noqa: BLE001 - try the next class
            last = e
    else:
        raise ValueError(f"policy: cannot load {path} as a PPO, SAC or TD3 model ({last})")
    vn = path.with_name("vecnormalize.pkl")
    return model, (vn if vn.exists() else None), run


def conditions(obstacles: Sequence[bool] = (False, True)) -> list[tuple[int, float, bool]]:
    """The evaluation grid: (sea state, speed in kn, obstacles on)."""
    return [(ss, kn, ob) for ob in obstacles for ss in SEA_STATES for kn in SPEEDS_KN]


def _env_configs(grid: list[tuple[int, float, bool]], episodes: int) -> list[dict[str, Any]]:
    return [
        {"waves": {"sea_state": ss, "hs_m": 3.3, "t0_s": 9.7}, "ship": {"speed_kn": kn}, "obstacles": {"enabled": ob}}
        for (ss, kn, ob) in grid
        for _ in range(episodes)
    ]


def _run_policy(name: str, base: dict[str, Any], env_cfgs: list[dict[str, Any]], seed: int) -> dict[str, np.ndarray]:
    """One episode per env (env i seeded ``seed + i``): per-episode statistics."""
    from finstab.baselines import POLICIES, make_policy

    n = len(env_cfgs)
    if name in POLICIES:
        r = make_policy(name, n, base, env_configs=env_cfgs).evaluate(episodes=1, seed=seed)
        order = np.argsort(r["env"], kind="stable")
        return {k: v[order] for k, v in r.items()}
    from finstab.sb3 import FinStabVecEnv

    predict = predictor(name, base, num_envs=n)  # the model, behind its VecNormalize statistics
    env = FinStabVecEnv(n, base, env_configs=env_cfgs)
    env.seed(seed)
    obs: Any = env.reset()  # VecEnvObs: step() returns the wider type
    done = np.zeros(n, bool)
    keys = ("roll_reduction", "roll_rms_rad", "max_abs_roll_rad", "violation_steps", "clipped_steps", "fin_travel_rad", "episode_length")
    out: dict[str, np.ndarray] = {k: np.zeros(n) for k in keys}
    while not done.all():
        actions = predict(obs)
        obs, _, dones, infos = env.step(actions)
        for i in np.flatnonzero(dones & ~done):
            for k in keys:
                out[k][i] = infos[i][k]
        done |= dones
    return out


def evaluate(
    policies: Sequence[str],
    config: Any = "realistic",
    episodes: int = 2,
    seed: int = EVAL_SEED,
    out: str | Path | None = None,
    constraint: str | None = None,
    obstacles: Sequence[bool] = (False, True),
) -> dict[str, Any]:
    """Evaluates every policy on the same episodes: ``episodes`` per (sea state, speed,
    obstacles) condition. Writes ``evaluation.md``, ``summary.md`` (:func:`comparison`),
    ``evaluation.csv``, ``evaluation.json``
    (the rows with every episode's roll reduction, the configuration and :func:`summary`),
    ``evaluation_rr_by_sea_state.png``, ``evaluation_episode.png`` and ``feedback_fit.md``
    (:func:`feedback_fit` of every policy but passive) to ``out`` if given; returns the
    per-condition rows."""
    base = _base_config(config, constraint)
    grid = conditions(obstacles)
    cfgs = _env_configs(grid, episodes)
    dt = base["sim"]["dt_s"]
    rate = base["fins"]["max_rate_deg_s"]
    rows = []
    for name in policies:
        r = _run_policy(name, base, cfgs, seed)
        label = policy_label(name)
        for c, (ss, kn, ob) in enumerate(grid):
            sl = slice(c * episodes, (c + 1) * episodes)
            length_s = r["episode_length"][sl] * dt
            travel_deg_s = np.rad2deg(r["fin_travel_rad"][sl]) / (2 * length_s)  # per pair
            rows.append(
                {
                    "policy": label,
                    "sea_state": ss,
                    "speed_kn": kn,
                    "obstacles": ob,
                    "episodes": episodes,
                    "rr": r["roll_reduction"][sl].tolist(),
                    "roll_rms_deg": float(np.mean(np.rad2deg(r["roll_rms_rad"][sl]))),
                    "max_roll_deg": float(np.max(np.rad2deg(r["max_abs_roll_rad"][sl]))),
                    "fin_travel_deg_s": float(np.mean(travel_deg_s)),
                    "rate_use": float(np.mean(travel_deg_s / rate)) if isinstance(rate, (int, float)) else float("nan"),
                    "violation_steps": int(np.sum(r["violation_steps"][sl])),
                    "clipped_steps": int(np.sum(r["clipped_steps"][sl])),
                }
            )
    res = {"rows": rows, "config": base, "episodes": episodes, "seed": seed}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        _write(res, out)
        _plot_one(policies, base, grid, cfgs, episodes, seed, out / "evaluation_episode.png")
        fits = {policy_label(name): feedback_fit(name, base, seed=seed) for name in policies if name != "passive"}
        (out / "feedback_fit.md").write_text(feedback_table(fits) + "\n")
    return res


def _plot_one(policies: Sequence[str], base: dict[str, Any], grid: list[tuple[int, float, bool]],
              cfgs: list[dict[str, Any]], episodes: int, seed: int, path: Path) -> None:
    """Plots the first evaluated episode of sea state 5 at 12 kn (with obstacles if they
    were evaluated) under every policy, with the plotting code of ``plot``."""
    try:
        from finstab.plots import plot_episode
    except ImportError:  # pragma: no cover
        return
    from finstab._config import _deep_merge

    pick = [c for c, g in enumerate(grid) if g[:2] == (5, 12.0)]
    if not pick:
        return
    c = pick[-1]  # obstacles on come after off in the grid
    j = c * episodes
    cfg = _deep_merge(base, cfgs[j])
    runs = {policy_label(name): record(name, cfg, seed=seed + j) for name in policies}
    ss, kn, ob = grid[c]
    plot_episode(runs, path, title=f"evaluation episode: sea state {ss}, {kn:g} kn, obstacles {'on' if ob else 'off'}, "
                 f"seed {seed + j}", window=(0.0, 100.0))


def _group(rows: list[dict[str, Any]], key: str | None) -> list[dict[str, Any]]:
    """The rows' statistics per policy, obstacle setting and (unless None) ``key``."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["policy"], r["obstacles"]) + ((r[key],) if key else ()), []).append(r)
    out = []
    for (policy, ob, *k), rs in groups.items():
        rr = np.concatenate([r["rr"] for r in rs])
        out.append(
            {
                "policy": policy,
                "obstacles": ob,
                **({key: k[0]} if key else {}),
                "rr_mean": float(rr.mean()),
                "rr_std": float(rr.std()),
                "roll_rms_deg": float(np.mean([r["roll_rms_deg"] for r in rs])),
                "max_roll_deg": float(np.max([r["max_roll_deg"] for r in rs])),
                "fin_travel_deg_s": float(np.mean([r["fin_travel_deg_s"] for r in rs])),
                "rate_use": float(np.mean([r["rate_use"] for r in rs])),
                "violation_steps": int(np.sum([r["violation_steps"] for r in rs])),
                "clipped_steps": int(np.sum([r["clipped_steps"] for r in rs])),
                "episodes": int(len(rr)),
            }
        )
    return out


def table(res: dict[str, Any]) -> str:
    """The markdown tables of an evaluation (by sea state and by speed)."""
    L = []
    mode = res["config"]["constraint"]["mode"]
    L.append(f"Constraint mode `{mode}`; {res['episodes']} episodes per (sea state, speed, obstacles) condition, "
             f"seeds {res['seed']}…; roll statistics after the {res['config']['sim']['warmup_s']:g} s warm-up.")
    for key, title, fmt in (("sea_state", "sea state", "{}"), ("speed_kn", "speed (kn)", "{:g}")):
        L += ["", f"By {title}:", "",
              f"| policy | obstacles | {title} | roll reduction | roll RMS | max roll | fin travel (°/s) | rate use | violations | clipped |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for g in _group(res["rows"], key):
            L.append(
                f"| {g['policy']} | {'on' if g['obstacles'] else 'off'} | {fmt.format(g[key])} | "
                f"{100 * g['rr_mean']:.1f} ± {100 * g['rr_std']:.1f} % | {g['roll_rms_deg']:.2f}° | {g['max_roll_deg']:.1f}° | "
                f"{g['fin_travel_deg_s']:.1f} | {g['rate_use']:.2f} | {g['violation_steps']} | {g['clipped_steps']} |"
            )
    return "\n".join(L)


def summary(res: dict[str, Any]) -> list[dict[str, Any]]:
    """Per policy and obstacle setting, over every condition."""
    return _group(res["rows"], None)


def _write(res: dict[str, Any], out: Path) -> None:
    (out / "evaluation.md").write_text(table(res) + "\n")
    (out / "evaluation.json").write_text(json.dumps({**res, "summary": summary(res)}, indent=1))
    (out / "summary.md").write_text(comparison(res) + "\n")
    with open(out / "evaluation.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "sea_state", "speed_kn", "obstacles", "episodes", "rr_mean", "rr_std", "roll_rms_deg",
                    "max_roll_deg", "fin_travel_deg_s", "rate_use", "violation_steps", "clipped_steps"])
        for r in res["rows"]:
            w.writerow([r["policy"], r["sea_state"], r["speed_kn"], r["obstacles"], r["episodes"], f"{np.mean(r['rr']):.5f}",
                        f"{np.std(r['rr']):.5f}", f"{r['roll_rms_deg']:.4f}", f"{r['max_roll_deg']:.3f}",
                        f"{r['fin_travel_deg_s']:.3f}", f"{r['rate_use']:.4f}", r["violation_steps"], r["clipped_steps"]])
    try:
        from finstab.plots import grid_figure
    except ImportError:  # pragma: no cover
        return
    panels = []
    for ob in sorted({r["obstacles"] for r in res["rows"]}):
        lines = []
        for g_policy in dict.fromkeys(r["policy"] for r in res["rows"]):
            gs = [g for g in _group(res["rows"], "sea_state") if g["policy"] == g_policy and g["obstacles"] == ob]
            gs.sort(key=lambda g: g["sea_state"])
            lines.append((np.array([g["sea_state"] for g in gs]), np.array([100 * g["rr_mean"] for g in gs]), g_policy, "-o"))
        panels.append({"title": f"obstacles {'on' if ob else 'off'}", "lines": lines})
    grid_figure(panels, out / "evaluation_rr_by_sea_state.png", "Roll reduction by sea state (mean over speeds 8–18 kn)",
                "roll reduction (%)", xlabel="sea state")


def reference_returns(config: dict[str, Any], episodes: int, names: Sequence[str] = ("rbf-coop", "pid", "passive"),
                      seed: int = EVAL_SEED) -> dict[str, float]:
    """The mean undiscounted return of built-in policies on the held-out episodes that
    :func:`train` evaluates on (``episodes`` envs of ``config``, env i seeded ``seed + i``,
    one episode each): the reference lines of :func:`learning_curves`."""
    from finstab.baselines import make_policy

    return {n: float(np.mean(make_policy(n, episodes, config).evaluate(episodes=1, seed=seed)["episode_return"]))
            for n in names}


def learning_curves(run_dirs: Sequence[str | Path], out: str | Path,
                    references: Sequence[str] = ("rbf-coop", "pid", "passive")) -> dict[str, Any]:
    """Plots the held-out evaluation return of training runs (their ``evaluations.npz``)
    against environment steps, one panel per constraint mode, with the return of the
    ``references`` on the same episodes as horizontal lines. Returns, per run, the steps,
    the mean returns and the wall time, and per mode the reference returns."""
    from finstab.plots import grid_figure

    runs: dict[str, dict[str, Any]] = {}
    for d in map(Path, run_dirs):
        if not (d / "evaluations.npz").exists() or not (d / "run.json").exists():
            raise ValueError(f"run_dirs: {d} has no evaluations.npz and run.json (not a finished `train` run)")
        ev = np.load(d / "evaluations.npz")
        run = json.loads((d / "run.json").read_text())
        runs[d.name] = {"algo": run["algo"], "mode": run["config"]["constraint"]["mode"], "config": run["config"],
                        "wall_s": run["wall_s"], "timesteps": run["timesteps"], "steps": ev["timesteps"].tolist(),
                        "mean_return": ev["results"].mean(axis=1).tolist(), "episodes": int(ev["results"].shape[1])}
    refs: dict[str, dict[str, float]] = {}
    panels = []
    for mode in dict.fromkeys(r["mode"] for r in runs.values()):
        mine = {k: r for k, r in runs.items() if r["mode"] == mode}
        first = next(iter(mine.values()))
        refs[mode] = reference_returns(first["config"], first["episodes"], references)
        styles = ("--", ":", "-.", (0, (5, 1)))
        panels.append({
            "title": f"constraint mode {mode}: held-out return ({first['episodes']} episodes)",
            "lines": [(np.array(r["steps"]), np.array(r["mean_return"]), f"{k} ({r['wall_s'] / 60:.0f} min)", "-o")
                      for k, r in mine.items()],
            "hlines": [(v, n, styles[j % len(styles)]) for j, (n, v) in enumerate(refs[mode].items())],
        })
    grid_figure(panels, out, "Learning curves against the reference controllers", "mean episode return",
                ncols=min(2, len(panels)), xlabel="environment steps")
    return {"runs": runs, "references": refs}


def feedback_fit(policy: str, config: Any = "realistic", speeds_kn: Sequence[float] = SPEEDS_KN,
                 sea_states: Sequence[int] = (4, 5, 6), seed: int = EVAL_SEED) -> list[dict[str, Any]]:
    """What a policy does, as a linear feedback: one obstacle-free episode per (sea state,
    speed), and per speed a least-squares fit of the front pair's command (before the
    shield, in rad) on roll and roll rate, δ ≈ k_p φ + k_d φ̇, over the steps after the
    warm-up where the command is not saturated. Returns per speed ``kp`` (rad/rad),
    ``kd_s`` (rad per rad/s, i.e. s), ``r2`` (of the fit), ``saturated`` (fraction of steps
    with |action| ≥ 0.999), ``mean_abs_action`` and ``pair_correlation`` (front vs rear
    command, all steps). The PID of ``finstab.baselines`` is k_p = 0, k_d = 16 s exactly."""
    from finstab.vector import FinStabVectorEnv

    base = _base_config(config, None)
    base["obstacles"]["enabled"] = False
    grid = [(ss, kn) for ss in sea_states for kn in speeds_kn]
    env_cfgs = [{"waves": {"sea_state": ss}, "ship": {"speed_kn": float(kn)}} for ss, kn in grid]
    n = len(grid)
    env = FinStabVectorEnv(n, base, autoreset_mode="disabled", env_configs=env_cfgs)
    predict = predictor(policy, base, num_envs=n)
    obs, _ = env.reset(seed=seed)
    skip = int(round(base["sim"]["warmup_s"] / base["sim"]["dt_s"]))
    xs, acts = [], []
    for k in range(env.max_episode_steps):
        a = np.clip(np.asarray(predict(obs), dtype=np.float64).reshape(n, 2), -1.0, 1.0)
        if k >= skip:
            xs.append(obs[:, :2].astype(np.float64))
            acts.append(a)
        obs, _, term, trunc, _ = env.step(a.astype(np.float32))
        if np.any(term | trunc):
            break
    x = np.stack(xs, 1)  # (env, step, [phi, phidot])
    act = np.stack(acts, 1)  # (env, step, pair)
    lim = np.deg2rad(base["fins"]["max_angle_deg"])
    rows = []
    for kn in speeds_kn:
        idx = [i for i, g in enumerate(grid) if g[1] == kn]
        xi, ai = x[idx].reshape(-1, 2), act[idx].reshape(-1, 2)
        free = np.abs(ai[:, 0]) < 0.999
        delta = lim * ai[free, 0]
        if free.sum() < 3 or np.var(delta) == 0.0:
            coef, r2 = np.zeros(2), float("nan")
        else:
            coef = np.linalg.lstsq(xi[free], delta, rcond=None)[0]
            r2 = float(1.0 - np.var(delta - xi[free] @ coef) / np.var(delta))
        same = np.std(ai[:, 0]) > 0 and np.std(ai[:, 1]) > 0
        rows.append({"speed_kn": float(kn), "kp": float(coef[0]), "kd_s": float(coef[1]), "r2": r2,
                     "saturated": float(1.0 - free.mean()), "mean_abs_action": float(np.abs(ai[:, 0]).mean()),
                     "pair_correlation": float(np.corrcoef(ai[:, 0], ai[:, 1])[0, 1]) if same else float("nan")})
    return rows


def feedback_table(fits: dict[str, list[dict[str, Any]]]) -> str:
    """A markdown table of :func:`feedback_fit` results, one column group per policy."""
    names = list(fits)
    L = ["Each policy as a linear feedback δ ≈ k_p φ + k_d φ̇ of the front pair's command, fitted per speed over "
         "the unsaturated steps of obstacle-free episodes in sea states 4–6 (R² of the fit; sat: fraction of "
         "saturated commands).", "",
         "| speed (kn) | " + " | ".join(f"{n}: k_d (s), k_p, R², sat" for n in names) + " |",
         "|---|" + "---|" * len(names)]
    for j, row in enumerate(next(iter(fits.values()))):
        cells = []
        for n in names:
            r = fits[n][j]
            cells.append(f"{r['kd_s']:.1f}, {round(r['kp'], 2) + 0.0:+.2f}, {r['r2']:.2f}, {100 * r['saturated']:.0f} %")
        L.append(f"| {row['speed_kn']:g} | " + " | ".join(cells) + " |")
    return "\n".join(L)


def comparison(res: dict[str, Any], reference: str = "rbf-coop") -> str:
    """Markdown: per policy and obstacle setting the overall statistics, the roll reduction
    by sea state and by speed, and each policy's roll reduction minus ``reference``'s, paired
    episode by episode (the same seas), if ``reference`` was evaluated."""
    L = ["| policy | obstacles | roll reduction | roll RMS | max roll | fin travel (°/s per pair) | violation steps | "
         "clipped commands |", "|---|---|---|---|---|---|---|---|"]
    for g in summary(res):
        L.append(f"| {g['policy']} | {'on' if g['obstacles'] else 'off'} | {100 * g['rr_mean']:.1f} ± "
                 f"{100 * g['rr_std']:.1f} % | {g['roll_rms_deg']:.2f}° | {g['max_roll_deg']:.1f}° | "
                 f"{g['fin_travel_deg_s']:.1f} | {g['violation_steps']} | {g['clipped_steps']} |")
    policies = list(dict.fromkeys(r["policy"] for r in res["rows"]))
    for key, title, fmt in (("sea_state", "sea state", "SS{}"), ("speed_kn", "speed", "{:g} kn")):
        values = list(dict.fromkeys(r[key] for r in res["rows"]))
        per: dict[tuple[str, Any], list[float]] = {}
        for r in res["rows"]:
            per.setdefault((r["policy"], r[key]), []).extend(r["rr"])
        L += ["", f"Roll reduction by {title} (obstacles off and on):", "",
              "| policy | " + " | ".join(fmt.format(v) for v in values) + " |", "|---|" + "---|" * len(values)]
        for p in policies:
            L.append(f"| {p} | " + " | ".join(f"{100 * np.mean(per[(p, v)]):.1f} %" for v in values) + " |")
    eps: dict[tuple[str, bool], list[float]] = {}
    for r in res["rows"]:
        eps.setdefault((r["policy"], r["obstacles"]), []).extend(r["rr"])
    if reference in policies and len(policies) > 1:
        L += ["", f"Roll reduction minus {reference}'s, episode by episode:", "",
              "| policy | obstacles | difference (points) | episodes better |", "|---|---|---|---|"]
        for (p, ob), v in eps.items():
            if p == reference:
                continue
            d = 100 * (np.array(v) - np.array(eps[(reference, ob)]))
            L.append(f"| {p} | {'on' if ob else 'off'} | {d.mean():+.1f} ± {d.std():.1f} | {(d > 0).sum()} / {len(d)} |")
    return "\n".join(L)
