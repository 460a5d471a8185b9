"""What the three front ends (:class:`~finstab.FinStabEnv`, :class:`~finstab.FinStabVectorEnv`,
``finstab.sb3.FinStabVecEnv``) share: the spaces, the render options, argument checks, and the
observation's layout by name."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium import spaces as gym_spaces

from finstab import _core
from finstab._core import CoreBatch, CoreState

#: What a front end holds: a batch in this process, or one in a world on a finstab server
#: (``address`` set).
Core = CoreBatch

#: Episode length in steps of the default (``realistic``) configuration
#: (``sim.episode_s / sim.dt_s``, from the Rust default). The registered ids set no
#: ``max_episode_steps``: every front end truncates at its own configuration's length.
DEFAULT_EPISODE_STEPS: int = _core.DEFAULT_EPISODE_STEPS

#: The render modes of every front end. ``"human"`` is not offered: it needs a display
#: server; wrap an ``rgb_array`` env in ``gymnasium.wrappers.HumanRendering`` (pygame) to
#: watch it in a window.
RENDER_MODES = ["rgb_array"]

#: Index of each observation entry by name (``_core.OBS_NAMES``).
OBS_INDEX: dict[str, int] = {name: i for i, name in enumerate(_core.OBS_NAMES)}
#: The observed allowed intervals [front lo, front hi, rear lo, rear hi], as a slice of an
#: observation.
ALLOWED = slice(OBS_INDEX["allowed_front_lo_rad"], OBS_INDEX["allowed_rear_hi_rad"] + 1)


#: The front ends' keywords that put the batch in a world on a server: every front end takes
#: them (its signature declares them, with their defaults; :func:`make_core` reads them).
REMOTE_KEYWORDS = ("address", "token", "tls_ca", "timeout_s")


def make_core(
    texts: list[str],
    mode: str,
    threads: int,
    index: Any,
    *,
    address: str | None,
    token: str | None,
    tls_ca: str | os.PathLike[str] | None = None,
    timeout_s: float | None = None,
    per_step: bool = True,
    owner: str = "CoreBatch",
) -> Core:
    """The batch of a front end: in this process, or (``address`` given) in a new world on
    the finstab server at ``address`` (``HOST:PORT``; ``https://HOST:PORT`` for TLS, trusting
    the server's certificate through the PEM file ``tls_ca`` when a private CA signed it),
    authenticated with ``token``, each answer awaited at most ``timeout_s`` seconds (default
    60; (0, 1e9]). Both give the same results bit for bit. ``owner``: the front end's class
    name, which the batch's errors name (a call from a second thread while one runs)."""
    if address is None:
        for name, value in (("token", token), ("tls_ca", tls_ca), ("timeout_s", timeout_s)):
            if value is not None:
                raise ValueError(f"{name}: given without an address (it is for a server's world)")
        return _core.CoreBatch(texts, mode, threads, index, owner=owner)
    if not isinstance(address, str) or not address:
        raise TypeError(f"address: expected 'HOST:PORT', got {address!r}")
    if token is not None and not isinstance(token, str):
        raise TypeError(f"token: expected a str, got {type(token).__name__}")
    remote: dict[str, Any] = {}
    if tls_ca is not None:
        if not isinstance(tls_ca, (str, os.PathLike)):
            raise TypeError(f"tls_ca: expected a path to a PEM file, got {type(tls_ca).__name__}")
        remote["tls_ca"] = os.fspath(tls_ca)
    if timeout_s is not None:
        if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float, np.integer, np.floating)):
            raise TypeError(f"timeout_s: expected a number of seconds, got {type(timeout_s).__name__}")
        remote["timeout_s"] = float(timeout_s)
    return _core.CoreBatch(
        texts, mode, threads, index, owner=owner, address=address, token=token, per_step=per_step, **remote
    )


def spaces(core: Core) -> tuple[gym_spaces.Box, gym_spaces.Box]:
    """The observation and action space of one env of a batch."""
    low, high = core.observation_bounds()
    obs = gym_spaces.Box(low=low, high=high, dtype=np.float32)
    act = gym_spaces.Box(low=-1.0, high=1.0, shape=(_core.ACT_DIM,), dtype=np.float32)
    return obs, act


def check_render_mode(render_mode: str | None, modes: list[str]) -> None:
    """ValueError unless ``render_mode`` is None or one of ``modes``."""
    if render_mode is not None and render_mode not in modes:
        hint = (
            " ('human' needs a display: use render_mode='rgb_array' with "
            "gymnasium.wrappers.HumanRendering, which gymnasium.make(..., "
            "render_mode='human') applies by itself)"
            if render_mode == "human"
            else ""
        )
        raise ValueError(
            f"render_mode: {render_mode!r} is not supported (supported: {modes}){hint}"
        )


def check_render_size(width: Any, height: Any) -> tuple[int, int]:
    """The frame size, px, or a TypeError/ValueError naming the argument and its range."""
    for name, v, lo in (
        ("render_width_px", width, _core.RENDER_MIN_WIDTH_PX),
        ("render_height_px", height, _core.RENDER_MIN_HEIGHT_PX),
    ):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name}: expected an int, got {type(v).__name__}")
        if not lo <= v <= _core.RENDER_MAX_SIZE_PX:
            raise ValueError(f"{name}: {v} px is outside [{lo}, {_core.RENDER_MAX_SIZE_PX}]")
    return int(width), int(height)


def render_fps(dt_s: float) -> int | float:
    """Frames per second of real time: one frame per control step."""
    fps = 1.0 / dt_s
    return int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps


def check_num_envs(num_envs: Any) -> int:
    """``num_envs`` as an int in [1, ``MAX_ENVS``], or a TypeError/ValueError naming it
    (checked before anything of that size is built)."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
        raise TypeError(f"num_envs: expected an int, got {type(num_envs).__name__}")
    if not 1 <= num_envs <= _core.MAX_ENVS:
        raise ValueError(f"num_envs: {num_envs} is outside the valid range [1, {_core.MAX_ENVS}]")
    return int(num_envs)


def check_num_threads(num_threads: Any) -> int:
    """``num_threads`` as an int in [0, ``MAX_THREADS``] (0 = one per core), or a
    TypeError/ValueError naming it."""
    if isinstance(num_threads, bool) or not isinstance(num_threads, (int, np.integer)):
        raise TypeError(f"num_threads: expected an int, got {type(num_threads).__name__}")
    if not 0 <= num_threads <= _core.MAX_THREADS:
        raise ValueError(
            f"num_threads: {num_threads} is outside the valid range [0, {_core.MAX_THREADS}] "
            "(0 = one per core)"
        )
    return int(num_threads)


def closed_error(owner: str) -> Exception:
    """The error of a call on a closed front end (Gymnasium's ``ClosedEnvironmentError``)."""
    from gymnasium.error import ClosedEnvironmentError

    return ClosedEnvironmentError(f"{owner} is closed: create a new one")


class CoreHandle:
    """What the front ends share about their ``_core`` handle: closing, snapshots and
    copies.

    - ``close()`` frees the batch (memory and threads); a later ``reset``/``step``/``render``
      raises ``gymnasium.error.ClosedEnvironmentError``; closing twice is fine.
    - ``get_state()`` returns a snapshot of the whole simulation state (every env, random
      streams included, a ``finstab._core.CoreState``) and ``set_state(s)`` puts it back: the
      env then continues bit for bit as it did after the snapshot (for planners: MCTS, MPC,
      search). A snapshot fits the env it came from and any env built with the same
      arguments (the same configs, number of envs and autoreset mode), in this process or
      another: it pickles, deep-copies, and ``s.to_bytes()`` / ``CoreState(data)`` store it
      on disk. ``set_state`` refuses one that does not fit with a ValueError naming what
      differs (the env's state is then unchanged). Not offered by an env that runs on a
      server (``address=``): there both raise NotImplementedError.
    - ``copy.copy(env)`` and ``copy.deepcopy(env)`` both give an independent env with the same
      state (its own memory and threads); nothing is shared.
    - ``pickle`` of the env itself is refused with a TypeError that says so (it holds threads
      and, remotely, a connection): in the other process build the env from its
      configuration and ``set_state`` a pickled ``get_state()``.
    """

    _core: Core
    _closed_name = "the environment"

    def _check_open(self) -> None:
        if self._core.closed:
            raise closed_error(self._closed_name)

    def get_state(self) -> CoreState:
        """A snapshot of the whole simulation state (see the class docs)."""
        self._check_open()
        return self._core.get_state()

    def set_state(self, state: CoreState) -> None:
        """Restores a snapshot of :meth:`get_state`, from this process or another (ValueError
        naming what differs, and no change, if it comes from an env of other configs, another
        number of envs or another autoreset mode)."""
        self._check_open()
        if not isinstance(state, CoreState):
            raise TypeError(f"state: expected a snapshot from get_state(), got {type(state).__name__}")
        self._core.set_state(state)

    def __copy__(self) -> Any:
        import copy

        return copy.deepcopy(self)

    def __deepcopy__(self, memo: dict[int, Any]) -> Any:
        import copy

        cls = type(self)
        new = cls.__new__(cls)
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            setattr(new, k, copy.deepcopy(v, memo))
        return new

    def __getstate__(self) -> Any:
        raise TypeError(
            f"{type(self).__name__} cannot be pickled: it holds its threads (or its server "
            "connection). Within a process use copy.deepcopy(env) or env.get_state()/"
            "env.set_state(); for another process pickle env.get_state() (or its to_bytes()), "
            "build the env there from the same arguments and set_state it."
        )


_CORE_ACTION_DTYPES = (np.dtype(np.float64), np.dtype(np.float32))


def as_actions(actions: Any, shape: tuple[int, ...], name: str = "actions") -> np.ndarray:
    """Actions as a float64 or float32 array of the given shape (what the core reads: it
    widens float32 exactly, as numpy would), or a clear error. Other inputs are converted to
    a C-contiguous float64 array."""
    if (
        isinstance(actions, np.ndarray)
        and actions.dtype in _CORE_ACTION_DTYPES
        and actions.shape == shape
    ):
        return actions
    try:
        arr = np.asarray(actions)
    except Exception as e:  # ragged lists and the like
        raise TypeError(f"{name}: cannot be converted to a float array ({e})") from None
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr
