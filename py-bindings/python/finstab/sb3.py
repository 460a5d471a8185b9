"""A native stable-baselines3 ``VecEnv`` over the Rust batch core.

It follows ``DummyVecEnv`` over :class:`finstab.FinStabEnv` exactly — same-step reset,
``terminal_observation`` and ``TimeLimit.truncated`` in the infos, ``reset_infos``, seeds and
options consumed by the next ``reset()`` — without a Python loop over envs.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from itertools import repeat
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np

try:
    from stable_baselines3.common.vec_env import VecEnv
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "finstab.sb3 needs stable-baselines3: pip install 'finstab[sb3]'"
    ) from e

from finstab import _core

if TYPE_CHECKING:
    from finstab._core import Encounter, EpisodeParams
from finstab._config import loads, resolve
from finstab._frontend import (
    as_actions,
    RENDER_MODES,
    CoreHandle,
    make_core,
    check_num_envs,
    check_num_threads,
    check_render_mode,
    check_render_size,
    render_fps,
    spaces,
)

__all__ = ["FinStabVecEnv"]

#: The episode statistics an info carries at an episode's end (the core's list).
_EPISODE_KEYS: tuple[str, ...] = tuple(_core.EPISODE_KEYS)
# The info of an env whose episode goes on (copied for each env and step).
_NOT_TRUNCATED: dict[str, Any] = {"TimeLimit.truncated": False}


class _EnvView:
    """What ``get_attr``/``set_attr``/``env_method`` see of one env of the batch."""

    def __init__(self, owner: FinStabVecEnv, index: int) -> None:
        self._owner = owner
        self._index = index

    @property
    def render_mode(self) -> str | None:
        return self._owner.render_mode

    @property
    def config(self) -> dict[str, Any]:
        return loads(self._owner._core.config_json(self._index))

    @property
    def observation_space(self) -> gym.Space[Any]:
        return self._owner.observation_space

    @property
    def action_space(self) -> gym.Space[Any]:
        return self._owner.action_space

    @property
    def max_episode_steps(self) -> int:
        return int(self._owner._core.max_episode_steps)

    def episode_params(self) -> EpisodeParams:
        return self._owner._core.episode_params(self._index)

    def encounter(self) -> Encounter | None:
        return self._owner._core.encounter(self._index)

    @property
    def metadata(self) -> dict[str, Any]:
        return self._owner.metadata

    def render(self) -> np.ndarray | None:
        if self._owner.render_mode != "rgb_array":
            return None
        w, h = self._owner._render_size
        frame: np.ndarray = self._owner._core.render([self._index], w, h)[0]
        return frame


class FinStabVecEnv(CoreHandle, VecEnv):
    """``num_envs`` finstab environments as a stable-baselines3 ``VecEnv``.

    Args:
        num_envs: number of envs.
        config: as for :class:`finstab.FinStabEnv` (preset name, path, dict or None).
        num_threads: worker threads of the core (0 = one per core).
        max_episode_steps: if given, the episode length in steps.
        env_configs: optional per-env override dicts (see ``FinStabVectorEnv``).
        step_info: if True, every info also carries ``FinStabEnv``'s per-step signals
            (``roll_rad``, ``fin_angle_rad`` …), exactly as ``DummyVecEnv`` would pass them
            through; by default (False) infos hold only what SB3 uses — ``TimeLimit.truncated``
            every step and, at an episode's end, ``terminal_observation`` and the episode
            statistics (``roll_reduction``, ``roll_rms_rad`` …) — which is much faster.
        render_mode: None or ``"rgb_array"``: :meth:`get_images` returns one frame per env
            (see :class:`finstab.FinStabEnv`), so ``render()`` tiles them and
            ``VecVideoRecorder`` records them (``metadata["render_fps"]``: one frame per
            control step).
        render_width_px, render_height_px: frame size, px (default 600 × 400).
        address, token, tls_ca, timeout_s: run the batch in a world on a finstab server (see
            :class:`finstab.FinStabVectorEnv`).
        overrides: configuration keys by name (keyword arguments), as for ``FinStabEnv``.

    Rewards are float32 and ``dones`` = terminated or truncated, as in ``DummyVecEnv``. It
    works under ``VecNormalize`` (save/load included), ``VecMonitor`` and ``VecFrameStack``.

    At an episode's end the info also carries Monitor's ``"episode"`` entry (``r``: the
    episode's return, ``l``: its length, ``t``: seconds since the env was made), as
    ``DummyVecEnv`` over ``Monitor``-wrapped envs gives, so SB3 logs ``rollout/ep_rew_mean``
    and ``evaluate_policy`` counts whole episodes without a ``VecMonitor``; accordingly
    ``env_is_wrapped(Monitor)`` is True. (A ``VecMonitor`` on top still works and replaces the
    entry with its own.)
    """

    def __init__(
        self,
        num_envs: int = 1,
        config: Any = None,
        *,
        num_threads: int = 0,
        max_episode_steps: int | None = None,
        env_configs: Sequence[Mapping[str, Any] | None] | None = None,
        step_info: bool = False,
        render_mode: str | None = None,
        render_width_px: int = _core.RENDER_WIDTH_PX,
        render_height_px: int = _core.RENDER_HEIGHT_PX,
        address: str | None = None,
        token: str | None = None,
        tls_ca: str | os.PathLike[str] | None = None,
        timeout_s: float | None = None,
        **overrides: Any,
    ) -> None:
        num_envs = check_num_envs(num_envs)
        check_render_mode(render_mode, RENDER_MODES)
        self._render_size = check_render_size(render_width_px, render_height_px)
        threads = check_num_threads(num_threads)
        texts, index = resolve(config, overrides, max_episode_steps, env_configs, num_envs, owner="FinStabVecEnv")
        self._core = make_core(texts, "same_step", threads, index, address=address, token=token, tls_ca=tls_ca,
                               timeout_s=timeout_s, owner=type(self).__name__)
        self._render_mode = render_mode
        self._step_info = bool(step_info)
        self._views = [_EnvView(self, i) for i in range(int(num_envs))]
        self._extra_attrs: list[dict[str, Any]] = [{} for _ in range(int(num_envs))]
        self._actions: np.ndarray | None = None
        obs_space, act_space = spaces(self._core)
        super().__init__(int(num_envs), obs_space, act_space)
        dt = loads(self._core.config_json(0))["sim"]["dt_s"]
        # SB3 annotates metadata as dict[str, list[str]]; render_fps is a number (as in
        # Gymnasium), which VecVideoRecorder reads.
        self.metadata["render_fps"] = render_fps(dt)  # type: ignore[assignment]
        self._shape = (self.num_envs, _core.ACT_DIM)
        self._t_start = time.time()

    _closed_name = "FinStabVecEnv"

    # --- VecEnv API -------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        self._check_open()
        for i, opt in enumerate(self._options):
            if opt:
                raise ValueError(f"options of env {i}: unknown keys {sorted(opt)} (FinStabEnv takes none)")
        seeds = list(self._seeds)
        obs = self._core.reset(seeds if any(s is not None for s in seeds) else None)
        self.reset_infos = [cast(dict[str, Any], self._core.env_info(i)) for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._check_open()
        self._actions = as_actions(actions, self._shape)

    def step_wait(self) -> VecEnvStepReturn:
        self._check_open()
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs, rewards, terminated, truncated = self._core.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        time_limit = truncated & ~terminated
        infos: list[dict[str, Any]]
        # Every env gets TimeLimit.truncated = False here; those whose episode ended get a
        # new dict below (one pass over the list, not a loop over numpy indices: half the
        # time at 4096 envs).
        if self._step_info:
            infos = [cast(dict[str, Any], self._core.env_info(i)) for i in range(self.num_envs)]
            for info in infos:
                info["TimeLimit.truncated"] = False
        else:
            infos = list(map(dict.copy, repeat(_NOT_TRUNCATED, self.num_envs)))
        for i in map(int, np.flatnonzero(dones)):
            found = self._core.env_final(i)
            assert found is not None, "same-step autoreset keeps the final step"
            final_obs, final_record = found
            final_info = cast(dict[str, Any], final_record)
            if self._step_info:
                info = final_info
            else:
                info = {k: final_info[k] for k in _EPISODE_KEYS}
            info["TimeLimit.truncated"] = bool(time_limit[i])
            info["terminal_observation"] = final_obs
            info["episode"] = {
                "r": round(float(final_info["episode_return"]), 6),
                "l": int(final_info["episode_length"]),
                "t": round(time.time() - self._t_start, 6),
            }
            infos[i] = info
            self.reset_infos[i] = cast(dict[str, Any], self._core.env_info(i))
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        """Frees the batch (memory and threads): later calls raise
        ``ClosedEnvironmentError``. Closing twice is fine."""
        core = getattr(self, "_core", None)  # None when the constructor raised before building it
        if core is not None:
            core.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        self._check_open()
        if self.render_mode != "rgb_array":
            warnings.warn(
                f"The render mode is {self.render_mode}, but this method assumes it is "
                "`rgb_array` to obtain images."
            )
            return [None for _ in range(self.num_envs)]
        w, h = self._render_size
        return list(self._core.render(None, w, h))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode" and not hasattr(self, "_views"):
            return [self._render_mode] * self.num_envs  # during VecEnv.__init__
        out = []
        for i in self._get_indices(indices):
            if attr_name in self._extra_attrs[i]:
                out.append(self._extra_attrs[i][attr_name])
            else:
                out.append(getattr(self._views[i], attr_name))
        return out

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for i in self._get_indices(indices):
            self._extra_attrs[i][attr_name] = value

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        out = []
        for i in self._get_indices(indices):
            target = self._extra_attrs[i].get(method_name) or getattr(self._views[i], method_name)
            out.append(target(*method_args, **method_kwargs))
        return out

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper[Any, Any, Any, Any]], indices: VecEnvIndices = None
    ) -> list[bool]:
        # The envs are not gymnasium.Env objects and carry no wrappers; their infos carry
        # Monitor's "episode" entry natively (see the class docs).
        from stable_baselines3.common.monitor import Monitor

        wrapped = isinstance(wrapper_class, type) and issubclass(Monitor, wrapper_class)
        return [wrapped for _ in self._get_indices(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    # --- extras -----------------------------------------------------------------------
    @property
    def render_mode(self) -> str | None:
        """None or ``"rgb_array"``: what :meth:`get_images` returns."""
        return self._render_mode

    @render_mode.setter
    def render_mode(self, value: str | None) -> None:
        self._render_mode = value

    @property
    def num_threads(self) -> int:
        """Worker threads of the core."""
        self._check_open()
        return int(self._core.num_threads)

    @num_threads.setter
    def num_threads(self, n: int) -> None:
        self._check_open()
        self._core.num_threads = check_num_threads(n)
