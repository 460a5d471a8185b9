"""The single-environment Gymnasium front end."""

from __future__ import annotations

import dataclasses
import inspect
import os
import sys
from types import FrameType
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
from finstab import _core

if TYPE_CHECKING:
    from gymnasium.envs.registration import EnvSpec

    from finstab._core import Encounter, EpisodeParams
from finstab._config import constructor_keys, loads, resolve
from finstab._frontend import (
    as_actions,
    DEFAULT_EPISODE_STEPS,
    REMOTE_KEYWORDS,
    RENDER_MODES,
    CoreHandle,
    make_core,
    check_num_threads,
    check_render_mode,
    check_render_size,
    render_fps,
    spaces,
)

__all__ = ["DEFAULT_EPISODE_STEPS", "FinStabEnv"]


def gymnasium_time_limit(frame: FrameType | None) -> int | None:
    """The ``TimeLimit`` length, steps, that the ``gymnasium.make`` call running in ``frame`` is
    about to wrap its env in (its ``max_episode_steps`` argument, else its spec's), or None
    (no such call, or no ``TimeLimit``: ``max_episode_steps=-1``).

    ``gymnasium.make`` consumes ``max_episode_steps`` itself and sets ``env.unwrapped.spec``
    just before it adds the ``TimeLimit``; the front ends read the value from that call so
    that the env's own episode (which its episode statistics end) has the length the client
    asked for. ``frame`` is the caller of the ``spec`` setter: only ``make``'s own frame (its
    code object, not its name) is read."""
    from gymnasium.envs import registration

    if frame is None or frame.f_code is not registration.make.__code__:
        return None
    steps = frame.f_locals.get("max_episode_steps")
    if steps is None:
        steps = getattr(frame.f_locals.get("env_spec"), "max_episode_steps", None)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps <= 0:
        return None
    return int(steps)

class FinStabEnv(CoreHandle, gym.Env[np.ndarray, np.ndarray]):
    """Ship roll with two pairs of active fin stabilisers, irregular waves and obstacles.

    ## Description

    A ship rolls under random irregular beam-to-quartering seas (the nonlinear roll equation
    of the source paper, eq. (1)-(5), in SI units). Two pairs of fins (front and rear; port
    and starboard of a pair move antisymmetrically) make a roll moment from their lift. Every
    so often an obstacle comes close to one fin; the angles at which the fin would touch it are
    forbidden. The agent commands the two pair angles to keep the roll small. By default the
    environment's *shield* projects every command into the safe interval, closing it during
    the warning time at no more than the fin rate limit, so that no action sequence can make a
    fin touch an obstacle. A passive twin (the same hull without fins, under the same waves)
    runs beside every episode, so every episode reports its roll reduction exactly.

    The simulation runs in Rust (``finstab._core``); this class holds a handle to a one-env
    batch.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the commanded front and rear pair angles as a fraction of
    the mechanical limit (``fins.max_angle_deg``, default 20°). A positive pair angle (the
    starboard fin's leading edge up, the port fin's down) makes a roll moment towards port.
    Values outside [-1, 1] are clipped and flagged in ``info["clipped"]``; NaN or infinite
    values raise ``ValueError`` and change nothing.

    ## Observation Space

    ``Box(low, high, (11,), float32)``, SI units:

    =====  ==========================================================  =====  =================
    index  name                                                        unit   bounds
    =====  ==========================================================  =====  =================
    0      roll angle φ (positive: starboard down)                     rad    [-π, π]
    1      roll rate                                                   rad/s  [-π, π] (clipped)
    2      front pair angle                                            rad    [-max, max]
    3      rear pair angle                                             rad    [-max, max]
    4, 5   front pair's allowed interval [lo, hi] (next command)       rad    [-max, max]
    6, 7   rear pair's allowed interval [lo, hi]                       rad    [-max, max]
    8      time to the announced encounter (horizon if none, 0 while   s      [0, horizon]
           on)
    9      encounter active                                            0/1    [0, 1]
    10     ship speed                                                  m/s    [0, 20.58]
    =====  ==========================================================  =====  =================

    max = ``fins.max_angle_deg`` in rad (0.349); horizon =
    ``observation.encounter_horizon_s`` (10 s).

    Sensors (off by default; the first 11 entries stay the table above):
    ``observation.history_steps = K`` appends the observations of the last K steps, newest
    first (shape ``(11·(K+1),)``; ``observation.history_padding`` fills the history after a
    reset with the reset observation, ``"reset"``, or zeros, ``"zero"``), and
    ``observation.wave_preview_s = H`` appends the effective wave slope α_m (rad, bounds
    ±π/2) now and every ``observation.wave_preview_spacing_s`` (0.5 s) up to H s ahead: an
    idealised wave radar that knows the coming wave exactly. Report results with the preview
    apart from those without. ``observation.uncertainty_preview = True`` adds the model
    uncertainty f (rad/s², bounds ±1) at the same times: what the ``mpc`` controller
    previews, which no sensor measures (a yardstick, reported apart again).
    ``observation.wave_preview_error = True`` gives the preview a real radar's error,
    growing with the lead time. ``observation.roll_noise_std_deg``,
    ``roll_rate_noise_std_deg_s`` and ``fin_angle_noise_std_deg`` add white measurement
    noise to entries 0–3, and ``observation.latency_steps`` reports them that many steps
    late; the physics, rewards and infos keep the true state. The preset
    ``"sensors-realistic"`` turns them on together (0.05°, 0.05 °/s, 0.1°, one step).
    ``observation.sea_statistics = True`` ends the observation with the episode's sea
    statistics, constant over the episode: Hs (m), T0 (s), heading (rad), slope factor and
    JONSWAP γ (``sea_hs_m`` … ``sea_jonswap_gamma``), what ``mpc-observer`` reads of the sea.

    With ``residual.policy = "rbf-coop"`` the action corrects the reference controller: the
    command is rbf-coop's (computed in Rust in the step) plus ``residual.action_scale`` (0.5)
    times the action, saturated at the fin limit.

    ## Rewards

    r = −w_roll (φ/φ_ref)² − w_rate Σ_pairs (Δδ/δ_max)² − constraint term − capsize penalty,
    with φ_ref = 0.1 rad, w_roll = 1, w_rate = 0.01, capsize penalty 100 by default
    (``reward.*``). The constraint term is 0 in ``project`` mode, ``penalty`` × penetration
    depth (m) in ``penalize`` mode, and ``penalty`` once at contact in ``terminate`` mode.

    ## Starting State

    Roll ``initial.roll_rad`` (0.2 rad, the paper's) and roll rate
    ``initial.roll_rate_rad_s`` (0), fins at 0; speed, sea (Hs, T0, heading), wave components
    and obstacles drawn from the configuration (ranges are sampled uniformly per episode).

    ## Episode End

    Terminated when ``|φ|`` exceeds ``sim.capsize_deg`` (45°) or, in ``terminate`` mode, at the
    first contact with an obstacle. Truncated after ``sim.episode_s / sim.dt_s`` steps (2000:
    200 s at 0.1 s).

    ## Info

    Every step: ``time_s``, ``roll_rad``, ``roll_rate_rad_s``, ``passive_roll_rad``,
    ``passive_roll_rate_rad_s``, ``wave_moment_nm``, ``fin_angle_rad`` (2),
    ``fin_command_rad`` (2, after the shield), ``clipped`` (2), ``violation_m``,
    ``obstacle_active``, ``obstacle_warning``, ``obstacle_radius_m``, ``obstacle_center_m``
    (3, fin frame), ``obstacle_fin`` (0 front port, 1 front starboard, 2 rear port, 3 rear
    starboard, -1 none), ``obstacle_fin_angle_rad``, ``clearance_m`` (+inf when no obstacle
    is announced, with radius, centre and angle 0 and fin -1). At the end of an episode also ``roll_reduction`` (1 − σφ/σφ,passive),
    ``roll_rms_rad``, ``roll_std_rad``, ``passive_roll_rms_rad``, ``passive_roll_std_rad``,
    ``max_abs_roll_rad``, ``episode_length``, ``episode_return``, ``violation_steps``,
    ``max_violation_m``, ``clipped_steps``, ``fin_travel_rad``. Numbers are numpy scalars
    of the vector env's dtypes (``float64``, ``int64``), flags 0-d ``bool`` arrays (numpy's
    ``bool_`` would batch as objects in Gymnasium's ``SyncVectorEnv``): what TorchRL's, SB3's
    and Gymnasium's info readers take. Arrays are ``float64`` and ``bool``. Every array and
    dict returned is new: nothing a later call returns shares it.

    ## Arguments

    - ``config``: a preset name (``"realistic"``, ``"paper"``, ``"train"``, ``"smoke"``, ``"ss3"`` …
      ``"ss6"``), a path to a TOML or JSON file, a dict (its optional ``"preset"`` key names
      the preset it overrides), or None (``realistic``). See ``docs/config.md``. A dict may
      hold its keys in sections (``{"waves": {"hs_m": 5.0}}``) or flat by their keyword names
      (``{"sea_state": 6, "speed_kn": 15}``, as RLlib's ``env_config`` does), and the
      keyword arguments below (``render_mode``, ``max_episode_steps`` …) beside them; a key
      given two ways is refused naming both.
    - ``**overrides``: any configuration key by its Rust field name, as ``key`` or
      ``section_key`` (``speed_kn=15``, ``sea_state=6``, ``constraint_mode="penalize"``,
      ``obstacles_enabled=False``); numbers or ``[lo, hi]`` ranges where the key is sampled.
    - ``max_episode_steps``: if given, the episode length in steps (sets ``sim.episode_s``).
      ``gymnasium.make(..., max_episode_steps=N)`` sets it too (see below).
    - ``render_mode``: None or ``"rgb_array"``: :meth:`render` returns the frame (uint8,
      (``render_height_px``, ``render_width_px``, 3)) of the current state, drawn in Rust —
      the hull cross-section rolled by φ on the wave surface with the passive twin's outline,
      both fin pairs at their angles, the obstacle when one is announced (orange) or at its
      fin (red), a side view of every fin with its allowed interval as a sector, and a text
      overlay (t, φ, speed, sea, mode). ``"human"`` is not offered (it would need a
      display); wrap the env in ``gymnasium.wrappers.HumanRendering`` to watch it.
      ``metadata["render_fps"]`` is one frame per control step (10 by default), so
      ``gymnasium.wrappers.RecordVideo`` plays in real time (it needs ``moviepy``:
      ``pip install 'finstab[video]'``).
    - ``render_width_px``, ``render_height_px``: frame size, px (default 600 × 400; width
      480–4096, height 320–4096).
    - ``num_threads``: worker threads of the core (1 is right for a single env).
    - ``address``, ``token``, ``tls_ca``, ``timeout_s``: run the env in a world on a finstab server (``python -m
      finstab serve``) instead of in this process, with the same results bit for bit (see
      :class:`finstab.FinStabVectorEnv`).

    ``gymnasium.make("finstab/FinStab-v0", **kwargs)`` and ``gymnasium.make_vec(...)`` (every
    vectorization mode) give episodes of the configuration's own length: the ids are
    registered without ``max_episode_steps`` (no ``TimeLimit``), since the env truncates by
    itself, and ``env.spec.max_episode_steps`` is that length. Gymnasium's own
    ``max_episode_steps=N`` (``gymnasium.make``, ``make_vec``, SB3's ``make_vec_env(env_kwargs=
    ...)``, TorchRL's ``GymEnv``) sets the env's episode to N steps under Gymnasium's
    ``TimeLimit`` of N: the two always agree, and the episode statistics come at step N. A
    length the configuration cannot take (``sim.episode_s`` ≤ 10⁶ s) is refused by ``make``.

    ## Version History

    - v0: initial version (registered without ``max_episode_steps`` since the hardening
      release: episodes always have the configuration's length; now Gymnasium's
      ``max_episode_steps`` sets that length, the info's scalars are numpy values, and
      ``close()`` leaves the env usable). The sensors
      (``observation.history_steps``, ``observation.wave_preview_s``) are off by default, so
      the default observation is unchanged.
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 10}
    _closed_name = "FinStabEnv"

    def __init__(
        self,
        config: Any = None,
        *,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        num_threads: int = 1,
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
            {"render_mode": render_mode, "max_episode_steps": max_episode_steps,
             "num_threads": num_threads, "render_width_px": render_width_px,
             "render_height_px": render_height_px, "address": address, "token": token, "tls_ca": tls_ca,
             "timeout_s": timeout_s},
            _KEYWORDS, "FinStabEnv",
        )
        check_render_mode(kw["render_mode"], self.metadata["render_modes"])
        self._render_size = check_render_size(kw["render_width_px"], kw["render_height_px"])
        kw["num_threads"] = check_num_threads(kw["num_threads"])
        #: What builds the core again: after a remote world's close(), and when
        #: gymnasium.make sets another episode length (see the spec setter).
        self._build: tuple[Any, dict[str, Any], dict[str, Any]] = (config, dict(overrides), kw)
        self._core = self._new_core(kw["max_episode_steps"])
        self.observation_space, self.action_space = spaces(self._core)
        self.render_mode = kw["render_mode"]
        dt = loads(self._core.config_json(0))["sim"]["dt_s"]
        self.metadata = {"render_modes": list(RENDER_MODES), "render_fps": render_fps(dt)}

    def _new_core(self, max_episode_steps: int | None) -> Any:
        """A core built from the constructor's arguments, with this episode length."""
        config, overrides, kw = self._build
        texts, index = resolve(config, overrides, max_episode_steps, owner="FinStabEnv")
        core = make_core(texts, "disabled", kw["num_threads"], index, owner=type(self).__name__,
                         **{k: kw[k] for k in REMOTE_KEYWORDS})
        self._built_steps = max_episode_steps
        return core

    @property
    def spec(self) -> EnvSpec | None:  # type: ignore[override, unused-ignore]
        """The ``EnvSpec`` ``gymnasium.make`` made this env from (None if built directly). Its
        ``max_episode_steps`` is this env's episode length: ``gymnasium.make(...,
        max_episode_steps=N)`` (and ``make_vec``, SB3's ``make_vec_env``, TorchRL's ``GymEnv``,
        which pass it on) sets the env's own episode to N steps, as ``FinStabEnv(...,
        max_episode_steps=N)`` does, so the ``TimeLimit`` and the env agree."""
        return cast("EnvSpec | None", self.__dict__.get("_spec"))

    @spec.setter
    def spec(self, spec: EnvSpec | None) -> None:
        if spec is not None:
            steps = gymnasium_time_limit(sys._getframe(1))
            if steps is not None and steps != self.max_episode_steps:
                self._check_open()
                core = self._new_core(steps)  # raises (naming max_episode_steps) if it cannot
                self._core.close()
                self._core = core
            if spec.max_episode_steps != self.max_episode_steps:
                spec = dataclasses.replace(spec, max_episode_steps=self.max_episode_steps)
        self.__dict__["_spec"] = spec

    @property
    def config(self) -> dict[str, Any]:
        """The complete configuration of this env."""
        return loads(self._core.config_json(0))

    @property
    def max_episode_steps(self) -> int:
        """Episode length (truncation), steps."""
        return int(self._core.max_episode_steps)

    def episode_params(self) -> EpisodeParams:
        """The quantities drawn for the current episode (speed, sea, initial state …)."""
        return self._core.episode_params(0)

    def encounter(self) -> Encounter | None:
        """The current or next obstacle encounter, or None."""
        return self._core.encounter(0)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts a new episode; ``seed`` restarts this env's random stream."""
        if options:
            raise ValueError(f"options: unknown keys {sorted(options)} (FinStabEnv takes none)")
        if self._core.closed:  # a remote world ended by close(): a new one, as built
            self._core = self._new_core(self._built_steps)
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise TypeError(f"seed: expected an int or None, got {type(seed).__name__}")
            seed = int(seed)
        obs = self._core.reset(seed)
        super().reset(seed=seed)
        return obs[0], cast(dict[str, Any], self._core.env_info(0))

    def step(
        self, action: Any
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advances one control step (``sim.dt_s``)."""
        try:
            # A float32/float64 array of shape (2,) goes to the core as it is (it checks the
            # action before it steps); anything else is converted, or refused with the
            # front ends' own message, by as_actions and tried once more.
            obs, reward, terminated, truncated, info = self._core.step_single(action)
        except (TypeError, ValueError, RuntimeError):
            self._check_open()
            a = as_actions(action, (_core.ACT_DIM,), "action")
            if a is action:
                raise
            obs, reward, terminated, truncated, info = self._core.step_single(a)
        return obs, reward, terminated, truncated, cast(dict[str, Any], info)

    def render(self) -> np.ndarray | None:  # type: ignore[override, unused-ignore]  # Gymnasium < 1.3: RenderFrame is a bare TypeVar
        """The frame of the current state (``render_mode="rgb_array"``): uint8 array
        (height, width, 3). With ``render_mode=None`` it warns and returns None, like
        Gymnasium's own envs."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                f'e.g. gym.make("finstab/FinStab-v0", render_mode="rgb_array")'
            )
            return None
        self._check_open()
        w, h = self._render_size
        frame: np.ndarray = self._core.render([0], w, h)[0]
        return frame

    def _check_open(self) -> None:
        # Only a remote env's core closes (close() ends its world); reset() opens a new one.
        if self._core.closed:
            from gymnasium.error import ClosedEnvironmentError

            raise ClosedEnvironmentError(
                "FinStabEnv is closed: close() ended its world on the server; reset() opens a new one"
            )

    def close(self) -> None:
        """Releases the rendering resources, as Gymnasium's envs do; the env stays usable
        (Gymnasium's convention for single envs, which checkers such as SB3's rely on) and
        its simulation is freed with the object. An env in a world on a server (``address``)
        ends that world, freeing the server's resources: a later ``reset()`` opens a new one
        with the same arguments, and ``step``/``render``/snapshots before it raise
        ``ClosedEnvironmentError``. Closing twice is fine."""
        core = getattr(self, "_core", None)  # None when the constructor raised before building it
        if core is None or core.closed:
            return
        if core.address is None:
            core.release_renderers()
        else:
            core.close()


#: FinStabEnv's keyword arguments and their defaults (what a configuration mapping may hold
#: beside configuration keys: see :func:`finstab._config.constructor_keys`).
_KEYWORDS = {
    k: p.default for k, p in inspect.signature(FinStabEnv.__init__).parameters.items()
    if p.kind is inspect.Parameter.KEYWORD_ONLY
}
