"""The Gymnasium vector front end: every env of the batch stepped in Rust in one call."""

from __future__ import annotations

import dataclasses
import inspect
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from finstab import _core

if TYPE_CHECKING:
    from gymnasium.envs.registration import EnvSpec

    from finstab._core import Encounter, EpisodeParams
from finstab._config import constructor_keys, loads, resolve
from finstab._frontend import (
    as_actions,
    REMOTE_KEYWORDS,
    RENDER_MODES,
    CoreHandle,
    check_num_envs,
    make_core,
    check_num_threads,
    check_render_mode,
    check_render_size,
    render_fps,
    spaces,
)

def _parse_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """Gymnasium's enum, or a mode's name as the core reads it (``"next_step"``,
    ``"NextStep"``, ``"same-step"`` …)."""
    if isinstance(mode, AutoresetMode):
        return mode
    if not isinstance(mode, str):
        raise TypeError(f"autoreset_mode: expected an AutoresetMode or a str, got {type(mode).__name__}")
    name = _core.parse_autoreset_mode(mode)  # ValueError naming the modes
    return _MODES[name]


#: The core's mode names -> Gymnasium's enum.
_MODES = {
    "next_step": AutoresetMode.NEXT_STEP,
    "same_step": AutoresetMode.SAME_STEP,
    "disabled": AutoresetMode.DISABLED,
}
_NAMES = {m: n for n, m in _MODES.items()}


def _indices(indices: Any, n: int) -> list[int]:
    seq = indices.tolist() if isinstance(indices, np.ndarray) else list(indices)
    for i in seq:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"indices: expected ints, got {type(i).__name__}")
        if not 0 <= i < n:
            raise ValueError(f"indices: env index {i} is out of range for {n} envs")
    return [int(i) for i in seq]


class FinStabVectorEnv(CoreHandle, VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """A batch of :class:`finstab.FinStabEnv` environments stepped together in Rust.

    It behaves exactly like ``gymnasium.vector.SyncVectorEnv`` over ``FinStabEnv`` envs with the
    same seeds (observations, rewards, terminations, truncations, final observations and
    infos), only much faster: the loop over envs, the autoreset and the info arrays are in
    Rust, the GIL is released while stepping and large batches use several threads.

    Args:
        num_envs: number of envs.
        config: as for :class:`finstab.FinStabEnv` (preset name, path, dict or None).
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default), ``SAME_STEP`` (``final_obs`` and
            ``final_info`` in the info) or ``DISABLED`` (reset ended envs with
            ``reset(options={"reset_mask": mask})``); the enum or its string value.
        num_threads: worker threads (0 = one per core). Results do not depend on it.
        max_episode_steps: if given, the episode length in steps (``gymnasium.make_vec(...,
            max_episode_steps=N)`` passes it; the registered ids set none).
        env_configs: optional per-env overrides (a list of ``num_envs`` dicts or None), merged
            over ``config`` and ``**overrides``: a different speed or sea per env. The keys
            that fix array shapes, spaces or the step's arithmetic for the whole batch must
            agree: those declared shared in Rust (the ``batch`` column of the configuration
            reference; ``finstab._config.SETTINGS[key]["shared"]``); a differing one is
            refused naming it.
        render_mode: None or ``"rgb_array"`` (see :class:`finstab.FinStabEnv`): :meth:`render`
            returns one frame per env as ``SyncVectorEnv`` does (a tuple);
            :meth:`render_frames` returns chosen envs' frames as one array. Frames are drawn
            in Rust with the GIL released, on the batch's threads.
        render_width_px, render_height_px: frame size, px (default 600 × 400).
        info: ``"all"`` (default): every per-step signal of ``FinStabEnv``'s info, exactly as
            ``SyncVectorEnv`` assembles them; ``"episode"``: only what ends an episode (the
            episode statistics, and ``final_obs``/``final_info`` in ``SAME_STEP`` mode) —
            building 17 arrays per step costs about as much as the physics, so training loops
            that read only episode results should pass ``"episode"``.
        address: if given (``"HOST:PORT"``), the batch runs in a world on the finstab server
            there (``python -m finstab serve``) instead of in this process, with the same
            results bit for bit; ``num_threads`` is then the server's business (its
            ``--threads``). Rendering, snapshots and copies are not available remotely.
        token: the server's token (its ``--token-file``), if it asks for one.
        tls_ca: with ``address="https://HOST:PORT"``, a PEM file of the certificate authority
            that signed the server's certificate (a private CA, or the self-signed certificate
            itself); default: the system's roots.
        timeout_s: with ``address``, how long to wait for each answer, s (default 60; (0,
            1e9]): a server that stopped answering gives ``TimeoutError`` after it.
        overrides: configuration keys by name (keyword arguments), as for ``FinStabEnv``.

    ``reset(seed=s)`` seeds env i with s + i (or pass a list of seeds), exactly like
    ``SyncVectorEnv``. The info is Gymnasium's dict of arrays with ``_key`` masks, with the
    keys of ``FinStabEnv``'s info.
    """

    _closed_name = "FinStabVectorEnv"

    def __init__(
        self,
        num_envs: int = 1,
        config: Any = None,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        num_threads: int = 0,
        max_episode_steps: int | None = None,
        env_configs: Sequence[Mapping[str, Any] | None] | None = None,
        render_mode: str | None = None,
        info: str = "all",
        render_width_px: int = _core.RENDER_WIDTH_PX,
        render_height_px: int = _core.RENDER_HEIGHT_PX,
        address: str | None = None,
        token: str | None = None,
        tls_ca: str | os.PathLike[str] | None = None,
        timeout_s: float | None = None,
        **overrides: Any,
    ) -> None:
        config, kw = constructor_keys(
            config,
            {"autoreset_mode": autoreset_mode, "num_threads": num_threads,
             "max_episode_steps": max_episode_steps, "env_configs": env_configs,
             "render_mode": render_mode, "info": info, "render_width_px": render_width_px,
             "render_height_px": render_height_px, "address": address, "token": token, "tls_ca": tls_ca,
             "timeout_s": timeout_s},
            _KEYWORDS, "FinStabVectorEnv",
        )
        autoreset_mode, num_threads, max_episode_steps, env_configs = (
            kw["autoreset_mode"], kw["num_threads"], kw["max_episode_steps"], kw["env_configs"])
        render_mode, info, render_width_px, render_height_px = (
            kw["render_mode"], kw["info"], kw["render_width_px"], kw["render_height_px"])
        if info not in ("all", "episode"):
            raise ValueError(f"info: {info!r} is not 'all' or 'episode'")
        self._per_step = info == "all"
        num_envs = check_num_envs(num_envs)
        mode = _parse_mode(autoreset_mode)
        check_render_mode(render_mode, RENDER_MODES)
        self._render_size = check_render_size(render_width_px, render_height_px)
        threads = check_num_threads(num_threads)
        texts, index = resolve(config, overrides, max_episode_steps, env_configs, num_envs, owner="FinStabVectorEnv")
        self._core = make_core(
            texts, _NAMES[mode], threads, index, per_step=self._per_step, owner=type(self).__name__,
            **{k: kw[k] for k in REMOTE_KEYWORDS},
        )
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        dt = loads(self._core.config_json(0))["sim"]["dt_s"]
        self.metadata = {
            "autoreset_mode": mode,
            "render_modes": list(RENDER_MODES),
            "render_fps": render_fps(dt),
        }
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = spaces(self._core)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._shape = (self.num_envs, _core.ACT_DIM)

    @property
    def num_threads(self) -> int:
        """Worker threads of the core."""
        self._check_open()
        return int(self._core.num_threads)

    @num_threads.setter
    def num_threads(self, n: int) -> None:
        self._check_open()
        self._core.num_threads = check_num_threads(n)

    @property
    def max_episode_steps(self) -> int:
        """Episode length (truncation), steps."""
        return int(self._core.max_episode_steps)

    @property
    def spec(self) -> EnvSpec | None:  # type: ignore[override, unused-ignore]
        """The ``EnvSpec`` ``gymnasium.make_vec`` made this batch from (None if built
        directly), with ``max_episode_steps`` = this batch's episode length."""
        return cast("EnvSpec | None", self.__dict__.get("_spec"))

    @spec.setter
    def spec(self, spec: EnvSpec | None) -> None:
        if spec is not None and not self._core.closed and spec.max_episode_steps != self.max_episode_steps:
            spec = dataclasses.replace(spec, max_episode_steps=self.max_episode_steps)
        self.__dict__["_spec"] = spec

    def config(self, index: int = 0) -> dict[str, Any]:
        """The complete configuration of env ``index``."""
        return loads(self._core.config_json(index))

    def episode_params(self, index: int = 0) -> EpisodeParams:
        """The quantities drawn for env ``index``'s current episode."""
        return self._core.episode_params(index)

    def encounter(self, index: int = 0) -> Encounter | None:
        """The current or next obstacle encounter of env ``index``, or None."""
        return self._core.encounter(index)

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets all envs, or those in ``options["reset_mask"]``; env i gets ``seed + i``."""
        self._check_open()
        mask = None
        if options:
            options = dict(options)
            if "reset_mask" in options:
                mask = options.pop("reset_mask")
                if not isinstance(mask, np.ndarray):
                    raise TypeError(
                        f"`options['reset_mask']` must be a numpy array, got {type(mask)}"
                    )
                if mask.shape != (self.num_envs,):
                    raise ValueError(
                        f"`options['reset_mask']` must have shape `({self.num_envs},)`, got {mask.shape}"
                    )
                if mask.dtype != np.bool_:
                    raise TypeError(
                        f"`options['reset_mask']` must have `dtype=np.bool_`, got {mask.dtype}"
                    )
                if not mask.any():
                    raise ValueError(
                        "`options['reset_mask']` must contain a boolean array with at least one "
                        f"True value, got reset_mask={mask}"
                    )
            if options:
                raise ValueError(f"options: unknown keys {sorted(options)}")
        if isinstance(seed, (list, tuple)) and len(seed) != self.num_envs:
            raise ValueError(
                f"If seeds are passed as a list the length must match num_envs={self.num_envs} "
                f"but got length={len(seed)}."
            )
        obs = self._core.reset(seed, mask)
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        return obs, self._core.vector_info(mask, self._per_step)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every env; see the class docs for the autoreset modes."""
        self._check_open()
        a = as_actions(actions, self._shape)
        obs, rewards, terminated, truncated = self._core.step(a)
        return obs, rewards, terminated, truncated, self._core.vector_info(None, self._per_step)

    def render(self) -> tuple[np.ndarray | None, ...]:  # type: ignore[override]
        """One frame per env, as ``SyncVectorEnv.render`` returns them: a tuple of uint8
        arrays (height, width, 3) with ``render_mode="rgb_array"``; a warning and a tuple
        of None otherwise."""
        if self.render_mode is None:
            import gymnasium as gym

            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                'e.g. FinStabVectorEnv(render_mode="rgb_array")'
            )
            return tuple(None for _ in range(self.num_envs))
        return tuple(self.render_frames())

    def render_frames(self, indices: Sequence[int] | None = None) -> np.ndarray:
        """Frames of the envs ``indices`` (all if None; any order): uint8 array
        (len(indices), height, width, 3). Works whatever the ``render_mode``."""
        self._check_open()
        w, h = self._render_size
        idx = None if indices is None else _indices(indices, self.num_envs)
        return self._core.render(idx, w, h)

    def close_extras(self, **kwargs: Any) -> None:
        """Frees the batch (memory and threads): later calls raise
        ``ClosedEnvironmentError``. ``close()`` (which calls this) may be called twice."""
        core = getattr(self, "_core", None)  # None when the constructor raised before building it
        if core is not None:
            core.close()


#: FinStabVectorEnv's keyword arguments and their defaults (what a configuration mapping may
#: hold beside configuration keys: see :func:`finstab._config.constructor_keys`).
_KEYWORDS = {
    k: p.default for k, p in inspect.signature(FinStabVectorEnv.__init__).parameters.items()
    if p.kind is inspect.Parameter.KEYWORD_ONLY
}
