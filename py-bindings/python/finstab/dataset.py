"""Offline-RL datasets in Minari's format (``python -m finstab dataset``).

Any policy's episodes become a `Minari <https://minari.farama.org>`_ dataset, written through
Minari's own API (:func:`minari.create_dataset_from_buffers`, then
``storage.update_episodes`` batch by batch): the format offline-RL libraries read (d3rlpy,
TorchRL's ``MinariExperienceReplay``, CORL-style scripts).

- **Episodes.** Episode ``j`` of a dataset is the first episode of an env reset with seed
  ``seed + j`` (``FinStabEnv.reset(seed=seed + j)`` replays it). The built-in policies
  (:data:`finstab.baselines.POLICIES`, ``mpc``, ``bound``) run in Rust
  (``CorePolicy.record``), many episodes at a time. Saved models (an SB3 ``.zip``, an RLlib
  policy directory, a d3rlpy ``.d3``) step a :class:`~finstab.FinStabVectorEnv` from Python,
  with the same seeds and the same noise.
- **A mixture** of several policies (D4RL's "medium-expert") is one dataset: each policy
  plays ``episodes`` episodes, in the order given, with consecutive seeds.
- **Per step**: ``observations`` (the env's observation, ``T + 1`` rows), ``actions`` (what
  was sent to the env), ``rewards``, ``terminations``, ``truncations``; ``infos`` has
  ``T + 1`` rows, row 0 the reset's and row ``k + 1`` the info of step ``k``: the chosen
  info signals (``info``, default :data:`DEFAULT_INFO`), ``shielded_action`` (the command
  after clipping and the shield, in action units: ``fin_command_rad`` / the angle limit) and
  ``behaviour_action`` (the policy's own action, before the exploration noise).
- **Exploration** (``noise``): Gaussian noise of that standard deviation (action units) on
  the behaviour policy's action, clipped to [-1, 1]; the noise of an episode depends on its
  seed alone (:func:`finstab._core.exploration_noise`).
- **Per episode** (``dataset.storage.get_episode_metadata``): its ``seed``, ``policy``,
  ``noise``, the drawn quantities (``sea_state``, ``speed_kn``, ``hs_m``, ``t0_s``,
  ``heading_deg``, ``hull_factors``, the initial state …), ``encounters`` (obstacles that
  reached their fin), ``terminated`` and its statistics (``roll_reduction``,
  ``roll_rms_rad``, ``episode_return``, ``violation_steps``, ``clipped_steps`` …).
- **Reproducible**: the dataset's metadata ``finstab`` holds finstab's version, the fully
  resolved configuration, each policy (its name, gains or options, or a model's SHA-256),
  the seeds, the noise and the info keys; ``requirements`` pins finstab's version, and
  ``recover_environment()`` (and ``eval_env=True``: the evaluation env, ``eval_config``)
  makes a working finstab env with that configuration.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from finstab import _core

__all__ = ["DEFAULT_INFO", "EXTRA_INFO", "create", "default_id", "record", "to_arrays"]

#: The info signals recorded by default (any of :data:`finstab._core.INFO_KEYS`).
DEFAULT_INFO = (
    "time_s",
    "roll_rad",
    "roll_rate_rad_s",
    "passive_roll_rad",
    "wave_moment_nm",
    "fin_angle_rad",
    "fin_command_rad",
    "clipped",
    "violation_m",
    "obstacle_active",
    "obstacle_warning",
    "clearance_m",
)
#: The info entries every dataset has beside the chosen signals.
EXTRA_INFO = ("shielded_action", "behaviour_action")

#: Episodes recorded per Rust call (and written per batch).
_BATCH = 128


def default_id(policies: Sequence[str], noise: float = 0.0) -> str:
    """The dataset id ``finstab/NAME-v0`` for ``policies`` (NAME: their labels joined by
    ``_``, with ``-noiseEPS`` if ``noise``, ``.`` written ``p``: ``finstab/rbf-coop_mpc-v0``,
    ``finstab/rbf-coop-noise0p1-v0``); Minari's id syntax ``namespace/name-vN`` allows
    letters, digits, ``-`` and ``_``."""
    from finstab.policies import policy_label

    parts = []
    for p in policies:
        label = policy_label(p).replace("/", "-").removesuffix(".zip").removesuffix(".d3")
        parts.append("".join(c if c.isalnum() or c in "-_" else "-" for c in label))
    name = "_".join(parts)
    if noise:
        name += f"-noise{noise:g}".replace(".", "p").replace("+", "")
    return f"finstab/{name}-v0"


def _check_info(info: Sequence[str]) -> list[str]:
    keys = list(dict.fromkeys(info))
    for k in keys:
        if k not in _core.INFO_KEYS:
            raise ValueError(f"info: {k!r} is not an info key; the keys are {', '.join(_core.INFO_KEYS)}")
    return keys


def _check_noise(noise: float) -> float:
    try:
        noise = float(noise)
    except (TypeError, ValueError):
        raise ValueError(f"noise: the standard deviation of the exploration noise must be a number, got {noise!r}") from None
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise: the standard deviation of the exploration noise must be finite and ≥ 0 "
                         f"(action units), got {noise}")
    return noise


def record(
    policy: str,
    config: Any = None,
    episodes: int = 1,
    seed: int = 0,
    noise: float = 0.0,
    info: Sequence[str] = DEFAULT_INFO,
    num_threads: int = 0,
) -> dict[str, Any]:
    """Plays ``episodes`` episodes of ``policy`` (episode j: seed ``seed + j``) and returns
    them as arrays with a leading episode axis: ``observations`` (n, T + 1, obs_dim),
    ``actions`` and ``behaviour_actions`` (n, T, 2), ``rewards``, ``terminations``,
    ``truncations`` (n, T), ``lengths`` (n,) (entries past an episode's length are zeros),
    ``encounters`` (n,), ``infos`` {key: (n, T + 1[, k])} and ``episodes`` {statistic or
    drawn quantity: (n,)}. Built-in policies run in Rust; saved models through
    :func:`finstab.policies.predictor` on a :class:`~finstab.FinStabVectorEnv`, with the same
    episodes and noise."""
    from finstab._frontend import check_num_envs
    from finstab.baselines import POLICIES, SEEDED, make_policy

    n = check_num_envs(episodes)
    noise = _check_noise(noise)
    keys = _check_info(info)
    want = list(dict.fromkeys([*keys, "fin_command_rad"]))
    if policy in POLICIES or policy in SEEDED:
        pol = make_policy(policy, n, config, seed=seed) if policy in SEEDED else make_policy(policy, n, config)
        r = pol._core.record(seed, noise, want, num_threads)
        steps = r["rewards"].shape[1]  # the core's info rows are env × (T + 1) + step
        r["infos"] = {k: v.reshape(n, steps + 1, *v.shape[1:]) for k, v in r["infos"].items()}
        return r
    return _record_predict(policy, config, n, seed, noise, want)


def _record_predict(policy: str, config: Any, n: int, seed: int, noise: float, keys: list[str]) -> dict[str, Any]:
    """:func:`record` of a saved model: a Python loop over a vector env (the same layout)."""
    from finstab.policies import policy_config, predictor
    from finstab.vector import FinStabVectorEnv

    cfg = policy_config(policy, config)  # with the sensors it was trained with
    env = FinStabVectorEnv(n, cfg)
    try:
        predict = predictor(policy, config, num_envs=n, seed=seed)
        steps = env.max_episode_steps
        obs, info = env.reset(seed=seed)
        d = obs.shape[1]
        out: dict[str, Any] = {
            "observations": np.zeros((n, steps + 1, d), np.float32),
            "actions": np.zeros((n, steps, 2), np.float32),
            "behaviour_actions": np.zeros((n, steps, 2), np.float32),
            "rewards": np.zeros((n, steps)),
            "terminations": np.zeros((n, steps), bool),
            "truncations": np.zeros((n, steps), bool),
            "lengths": np.zeros(n, np.int64),
            "encounters": np.zeros(n, np.int64),
        }
        out["observations"][:, 0] = obs
        infos = {k: np.zeros((n, steps + 1, *np.shape(info[k])[1:]), np.asarray(info[k]).dtype) for k in keys}
        for k in keys:
            infos[k][:, 0] = info[k]
        stats: dict[str, np.ndarray] = {}
        params = [env.episode_params(i) for i in range(n)]
        z = _core.exploration_noise(seed, n, steps) if noise else None
        alive = np.ones(n, bool)
        active = np.asarray(info["obstacle_active"], bool).copy()
        terminated = np.zeros(n, bool)
        for t in range(steps):
            if not alive.any():
                break
            beh = np.asarray(predict(obs), np.float32).reshape(n, 2)
            act = beh if z is None else np.clip(beh.astype(np.float64) + noise * z[:, t], -1.0, 1.0).astype(np.float32)
            obs, rew, term, trunc, info = env.step(act)
            a = alive
            out["observations"][a, t + 1] = obs[a]
            out["actions"][a, t] = act[a]
            out["behaviour_actions"][a, t] = beh[a]
            out["rewards"][a, t] = rew[a]
            out["terminations"][a, t] = term[a]
            out["truncations"][a, t] = trunc[a]
            out["lengths"][a] = t + 1
            for key in keys:
                infos[key][a, t + 1] = np.asarray(info[key])[a]
            now = np.asarray(info["obstacle_active"], bool)
            out["encounters"][a & now & ~active] += 1
            active = now.copy()
            ended = a & (term | trunc)
            for i in np.flatnonzero(ended):
                for s in _core.EPISODE_KEYS:
                    col = stats.setdefault(s, np.zeros(n, np.asarray(info[s]).dtype))
                    col[i] = info[s][i]
            terminated |= ended & term
            alive = a & ~ended
    finally:
        env.close()
    out["infos"] = infos
    eps: dict[str, Any] = {"terminated": terminated}
    eps.update(stats)
    for name in _core.EPISODE_PARAM_KEYS:
        eps[name] = np.array([0 if p[name] is None else p[name] for p in params])  # type: ignore[literal-required]
    out["episodes"] = eps
    return out


@contextlib.contextmanager
def _datasets_root(out: str | Path | None) -> Iterator[None]:
    """Minari's dataset root (``MINARI_DATASETS_PATH``) set to ``out`` meanwhile (if given)."""
    if out is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(out).resolve())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _minari() -> Any:
    try:
        import minari
    except ImportError:
        raise ImportError("finstab dataset needs Minari (with h5py): pip install 'finstab[offline]'") from None
    return minari


def _sha256(paths: Sequence[Path]) -> dict[str, str]:
    out = {}
    for p in paths:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        out[p.name] = h.hexdigest()
    return out


def _policy_record(name: str, config: Any) -> dict[str, Any]:
    """What identifies policy ``name``: a built-in's gains / options, or a model's hashes."""
    from finstab.baselines import POLICIES, SEEDED, make_policy

    if name in POLICIES:
        return {"name": name, "gains": make_policy(name, 1, config).gains}
    if name in SEEDED:
        seeded = make_policy(name, 1, config, seed=0)
        return {"name": name, "options": getattr(seeded, "options")}  # noqa: B009 - BoundPolicy's and MpcPolicy's
    from finstab.policies import model_files, policy_label

    p = Path(name)
    files = [f for f in p.rglob("*") if f.is_file()] if p.is_dir() else [p, *[f for f in model_files(p) if f]]
    return {"name": policy_label(name), "path": str(p.resolve()), "sha256": _sha256(sorted(files))}


def _buffers(r: dict[str, Any], seed0: int, max_angle_rad: float, keys: Sequence[str]) -> list[Any]:
    """Minari episode buffers of a :func:`record` result (episode i: seed ``seed0 + i``)."""
    from minari.data_collector import EpisodeBuffer

    out = []
    for i, n in enumerate(r["lengths"].tolist()):
        infos = {k: r["infos"][k][i, : n + 1] for k in keys}
        shielded = np.zeros((n + 1, 2), np.float32)
        shielded[1:] = r["infos"]["fin_command_rad"][i, 1 : n + 1] / max_angle_rad
        behaviour = np.zeros((n + 1, 2), np.float32)
        behaviour[1:] = r["behaviour_actions"][i, :n]
        infos["shielded_action"] = shielded
        infos["behaviour_action"] = behaviour
        out.append(EpisodeBuffer(
            seed=seed0 + i,
            observations=r["observations"][i, : n + 1],
            actions=r["actions"][i, :n],
            rewards=r["rewards"][i, :n],
            terminations=r["terminations"][i, :n],
            truncations=r["truncations"][i, :n],
            infos=infos,
        ))
    return out


def _episode_metadata(r: dict[str, Any], policy: str, noise: float) -> list[dict[str, Any]]:
    eps = r["episodes"]
    out = []
    for i in range(len(r["lengths"])):
        m: dict[str, Any] = {"policy": policy, "noise": noise, "encounters": int(r["encounters"][i])}
        for k, v in eps.items():
            x = np.asarray(v[i])
            m[k] = x if x.ndim else x.item()
        out.append(m)
    return out


def _env(config: dict[str, Any]) -> Any:
    import gymnasium

    import finstab  # noqa: F401 - registers the id

    return gymnasium.make("finstab/FinStab-v0", config=config)


def create(
    policies: str | Sequence[str],
    config: Any = None,
    episodes: int = 100,
    seed: int = 0,
    out: str | Path | None = None,
    dataset_id: str | None = None,
    noise: float = 0.0,
    info: Sequence[str] = DEFAULT_INFO,
    eval_config: Any = None,
    description: str | None = None,
    author: str | None = None,
    author_email: str | None = None,
    code_permalink: str | None = None,
    data_format: str | None = None,
    overwrite: bool = False,
    num_threads: int = 0,
    verbose: int = 1,
) -> Any:
    """Writes the Minari dataset ``dataset_id`` (default :func:`default_id`) of ``episodes``
    episodes of each policy of ``policies`` (built-in names or saved models; several make a
    mixture) on ``config``, episode j seeded ``seed + j``, with exploration ``noise``
    (standard deviation, action units) and the info signals ``info``; see the module docs
    for the layout and the metadata. ``out``: Minari's dataset root (default
    ``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``); ``eval_config``: the configuration
    of the evaluation env (default ``config``); ``overwrite``: replace an existing dataset
    of that id. Returns the loaded :class:`minari.MinariDataset`."""
    minari = _minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    import finstab
    from finstab._config import base_config
    from finstab._frontend import check_num_envs
    from finstab.baselines import POLICIES, SEEDED
    from finstab.policies import check_policy, policy_config

    names = [policies] if isinstance(policies, str) else list(policies)
    if not names:
        raise ValueError("policies: give at least one policy")
    for p in names:
        check_policy(p, "policy")
    check_num_envs(episodes)
    noise = _check_noise(noise)
    keys = _check_info(info)
    dataset_id = dataset_id or default_id(names, noise)
    try:
        parse_dataset_id(dataset_id)
    except ValueError as e:
        raise ValueError(f"id: {e}") from None
    base = base_config(config)
    # The observation of a trained model (its sensors) is the dataset's: every policy plays it.
    cfgs = {json.dumps(policy_config(p, base), sort_keys=True) for p in names if p not in POLICIES + SEEDED}
    if len(cfgs) > 1:
        raise ValueError("policies: the models were trained with different observations (sensors); a dataset "
                         "has one observation space")
    cfg = base_config(json.loads(cfgs.pop())) if cfgs else base
    # The evaluation env observes what the dataset's policies observed.
    eval_cfg = cfg if eval_config is None else base_config({**base_config(eval_config),
                                                             "observation": cfg["observation"]})
    max_angle = float(np.deg2rad(cfg["fins"]["max_angle_deg"]))
    ds = None
    start = time.perf_counter()
    with _datasets_root(out):
        from minari.storage import get_dataset_path

        where = get_dataset_path(dataset_id)
        if where.exists():
            if not overwrite:
                raise ValueError(f"id: the dataset {dataset_id} exists already ({where}); give another id or "
                                 f"overwrite it (overwrite=True, --overwrite)")
            minari.delete_dataset(dataset_id)
        policy_records = [_policy_record(p, cfg) for p in names]  # (a model's hashes before its episodes)
        env, eval_env = _env(cfg), _env(eval_cfg)
        try:
            total = 0
            for pi, name in enumerate(names):
                for first in range(0, episodes, _BATCH):
                    m = min(_BATCH, episodes - first)
                    s0 = seed + pi * episodes + first
                    r = record(name, cfg, m, s0, noise, keys, num_threads)
                    buffers = _buffers(r, s0, max_angle, keys)
                    if ds is None:
                        with warnings.catch_warnings():
                            warnings.filterwarnings("ignore", message=r"`(code_permalink|author|author_email)` is set to None")
                            ds = minari.create_dataset_from_buffers(
                                dataset_id, buffers, env=env, eval_env=eval_env,
                                algorithm_name=" + ".join(_label(n) for n in names),
                                author=author, author_email=author_email, code_permalink=code_permalink,
                                description=description or _description(names, episodes, noise, cfg),
                                data_format=data_format, requirements=[f"finstab=={finstab.__version__}"],
                            )
                    else:
                        ds.storage.update_episodes(buffers)
                    ds.storage.update_episode_metadata(_episode_metadata(r, _label(name), noise),
                                                       range(total, total + m))
                    total += m
                    if verbose:
                        rate = total / (time.perf_counter() - start)
                        print(f"dataset {dataset_id}: {total}/{episodes * len(names)} episodes ({rate:.1f} per s)",
                              flush=True)
            assert ds is not None
            ds.storage.update_metadata({"finstab": {
                "version": finstab.__version__,
                "config": cfg,
                "eval_config": eval_cfg,
                "policies": policy_records,
                "episodes_per_policy": episodes,
                "seed": seed,
                "episode_seeds": f"episode j (0-based, over the policies in order) is seeded {seed} + j",
                "noise": noise,
                "info": keys + list(EXTRA_INFO),
            }})
        except BaseException:  # an error or Ctrl-C: no half-written dataset under that id
            shutil.rmtree(where, ignore_errors=True)
            raise
        finally:
            env.close()
            eval_env.close()
        return minari.load_dataset(dataset_id)


def _label(name: str) -> str:
    from finstab.policies import policy_label

    return policy_label(name)


def _description(names: Sequence[str], episodes: int, noise: float, cfg: Mapping[str, Any]) -> str:
    who = " + ".join(_label(n) for n in names)
    what = f"{episodes} episodes of {who}" if len(names) == 1 else f"{episodes} episodes of each of {who}"
    sea = cfg["waves"]
    extra = f", Gaussian exploration noise of standard deviation {noise:g} on the action" if noise else ""
    return (f"finstab fin-stabiliser roll control: {what} on the {cfg.get('preset') or 'custom'} configuration "
            f"({sea.get('spectrum', '')} sea, {cfg['sim']['episode_s']:g} s episodes){extra}. Written by "
            f"`python -m finstab dataset`; the metadata key `finstab` holds what reproduces it.")


def to_arrays(dataset: Any, action: str = "actions") -> dict[str, np.ndarray]:
    """A Minari dataset as the flat transition arrays offline-RL libraries take (d3rlpy's
    ``MDPDataset``): ``observations`` (N, obs_dim), ``actions`` (N, 2), ``rewards`` (N,),
    ``terminals``, ``timeouts`` (N,) — each episode's steps in order — and
    ``next_observations``. ``action``: ``"actions"`` (what was sent) or an action-shaped
    info entry (``"shielded_action"``, ``"behaviour_action"``) as the action."""
    obs, nxt, act, rew, term, trunc = [], [], [], [], [], []
    for ep in dataset.iterate_episodes():
        o = np.asarray(ep.observations, np.float32)
        obs.append(o[:-1])
        nxt.append(o[1:])
        a = ep.actions if action == "actions" else np.asarray(ep.infos[action])[1:]
        act.append(np.asarray(a, np.float32))
        rew.append(np.asarray(ep.rewards, np.float64))
        term.append(np.asarray(ep.terminations, bool))
        trunc.append(np.asarray(ep.truncations, bool))
    if not obs:
        raise ValueError("dataset: it has no episodes")
    return {"observations": np.concatenate(obs), "next_observations": np.concatenate(nxt),
            "actions": np.concatenate(act), "rewards": np.concatenate(rew),
            "terminals": np.concatenate(term), "timeouts": np.concatenate(trunc)}
