"""The reference controllers, as batch policies with stable-baselines3's ``predict`` signature.

- :class:`RbfSmcPolicy` — the source paper's adaptive RBF sliding-mode controller (its modes
  ``"rbf"``, ``"avoid"`` and ``"cooperative"``), with the paper's gains or gains tuned for the
  realistic presets;
- :class:`PidPolicy` — a PID on the roll angle (the paper's comparison), tuned per preset;
- :class:`PassivePolicy` — fins held at zero;

and :class:`BoundPolicy`, the clairvoyant bound: not a controller but the optimal commands of
a seeded episode, solved with perfect knowledge of its waves (``finstab-baselines``'
``bound``), the yardstick of how far any controller is from the best possible;
:class:`MpcPolicy`, a receding-horizon controller that previews a seeded episode's waves a few
seconds ahead (an idealised wave radar): what preview buys.

All run in Rust (``finstab-baselines``). ``predict(observation, state=None,
episode_start=None, deterministic=True) -> (actions, None)`` works with SB3's
``evaluate_policy``; the controller state (adaptive weights, integrator) lives inside the
policy and is reset for the envs whose ``episode_start`` is True. :meth:`evaluate` and
:meth:`rollout` run whole closed loops in Rust, without Python in the loop, and give exactly
the episodes a Python loop over ``FinStabVectorEnv`` + ``predict`` gives (same seeds).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from finstab import _core
from finstab._config import resolve
from finstab._frontend import check_num_envs

__all__ = ["BOUND", "MPC", "MPC_OBSERVER", "MPC_WAVE", "SEEDED", "BoundPolicy", "MpcObserverPolicy", "MpcPolicy", "PassivePolicy", "PidPolicy", "RbfSmcPolicy",
           "make_policy"]


def _episode_steps(text: str) -> int:
    sim = json.loads(text)["sim"]
    return int(round(sim["episode_s"] / sim["dt_s"]))


class _Policy:
    """Common machinery of the reference policies."""

    _kind = ""

    @classmethod
    def gain_settings(cls) -> list[dict[str, Any]]:
        """The controller's gains (for the seeded policies, their options) as declared on
        their Rust fields, in order: one dict per key with ``path`` (the key), ``description``,
        ``unit``, ``valid`` (the range's text, None for a flag or an unbounded gain), ``kind``
        (``"number"``, ``"integer"`` or ``"boolean"``: a flag given as 0 or 1) and ``nullable``
        (None and inf are values: ``gamma``'s "no adaptation"). Empty for passive fins."""
        return list(json.loads(_core.gain_settings_json(cls._kind)))

    def __init__(
        self,
        num_envs: int,
        config: Any,
        mode: str,
        gains: str | Mapping[str, float | None] | None,
        env_configs: Sequence[Mapping[str, Any] | None] | None,
        overrides: dict[str, Any],
    ) -> None:
        num_envs = check_num_envs(num_envs)
        texts, index = resolve(config, overrides, None, env_configs, num_envs, owner=type(self).__name__)
        self._episode_steps = _episode_steps(texts[0])
        g = gains if gains is None or isinstance(gains, str) else dict(gains)
        self._core = _core.CorePolicy(self._kind, texts, mode, g, index, owner=type(self).__name__)
        self.num_envs = int(num_envs)

    @property
    def gains(self) -> dict[str, Any]:
        """The gains in use (and, for the RBF controller, its mode)."""
        return self._core.gains()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forgets the controller state of every env (or those where ``mask`` is True)."""
        self._core.reset(None if mask is None else np.asarray(mask, dtype=bool))

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions for a batch of observations (shape ``(num_envs, obs_dim)``, or ``(obs_dim,)`` for one
        env), as float32 of shape ``(num_envs, 2)`` (``(2,)``). SB3's signature: ``state`` is
        unused (the controller keeps its own) and the policy is deterministic."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        if single:
            obs = obs[None, :]
        starts = None
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
        actions = self._core.predict(np.ascontiguousarray(obs), starts)
        return (actions[0] if single else actions), None

    def evaluate(self, episodes: int = 1, seed: int = 0, num_threads: int = 0) -> dict[str, np.ndarray]:
        """Runs ``episodes`` episodes per env in Rust (env i seeded ``seed + i``) on the
        policy's configuration and returns per-episode arrays: ``roll_reduction``,
        ``roll_rms_rad``, ``max_abs_roll_rad``, ``violation_steps``, ``max_violation_m``,
        ``clipped_steps``, ``fin_travel_rad``, ``episode_return``, ``episode_length``,
        ``terminated``, the drawn ``speed_kn``/``sea_state``/``hs_m``/``t0_s``/``heading_deg``,
        and ``env``/``episode`` indices."""
        return self._core.evaluate(episodes, seed, num_threads)

    def rollout(self, steps: int | None = None, seed: int = 0, num_threads: int = 0) -> dict[str, np.ndarray]:
        """One episode per env (env i seeded ``seed + i``), recorded step by step in Rust:
        arrays of shape ``(num_envs, steps)`` (``fin_angle_rad`` and ``fin_command_rad``
        ``(…, 2)``, ``allowed_rad`` ``(…, 4)``); ``valid`` is False after an env's episode
        ended. ``steps`` defaults to the episode length."""
        return self._core.rollout(self._episode_steps if steps is None else steps, seed, num_threads)


class RbfSmcPolicy(_Policy):
    """The source paper's adaptive RBF sliding-mode controller over ``num_envs`` envs.

    Args:
        num_envs: number of envs it serves.
        config: the envs' configuration (as for :class:`finstab.FinStabEnv`): the controller
            uses its nominal hull, fins and limits (not the per-episode hull spread).
        mode: ``"cooperative"`` (mode 3, default), ``"avoid"`` (mode 2) or ``"rbf"`` (mode 1,
            ignores obstacles).
        gains: ``None`` (the preset's: ``"paper"`` for the ``paper`` preset, ``"tuned"``
            otherwise), ``"paper"`` (c = 15, η = 12, Δ = 1.2, γ = 0.4), ``"tuned"``, or a dict
            with any of ``c``, ``eta``, ``delta``, ``gamma`` (``inf`` or None: no adaptation),
            ``width``, ``latency_compensation`` (1, the default in every set, or 0: whether the
            controller carries measurements that ``observation.latency_steps`` made late to the
            present; it acts only with latency).
        env_configs, overrides: as for :class:`finstab.FinStabVectorEnv`.
    """

    _kind = "rbf"

    def __init__(
        self,
        num_envs: int = 1,
        config: Any = None,
        mode: str = "cooperative",
        gains: str | Mapping[str, float | None] | None = None,
        *,
        env_configs: Sequence[Mapping[str, Any] | None] | None = None,
        **overrides: Any,
    ) -> None:
        super().__init__(num_envs, config, mode, gains, env_configs, overrides)

    def controller_state(self) -> dict[str, np.ndarray]:
        """Adaptive ``weights`` (num_envs, 5), sliding variable ``s``, network output
        ``f_hat`` and unconstrained command ``u`` of the last step."""
        return self._core.state()


class PidPolicy(_Policy):
    """A PID on the roll angle, δ = k_p φ + k_i ∫φ + k_d φ̇, held in the allowed intervals.

    ``gains``: None / ``"tuned"`` (the preset's tuned gains), ``"paper"``, ``"realistic"``, or
    a dict with any of ``kp``, ``ki``, ``kd``, ``i_limit``, ``latency_compensation`` (as for
    :class:`RbfSmcPolicy`).
    """

    _kind = "pid"

    def __init__(
        self,
        num_envs: int = 1,
        config: Any = None,
        gains: str | Mapping[str, float | None] | None = None,
        *,
        env_configs: Sequence[Mapping[str, Any] | None] | None = None,
        **overrides: Any,
    ) -> None:
        super().__init__(num_envs, config, "cooperative", gains, env_configs, overrides)


class PassivePolicy(_Policy):
    """Fins held at zero."""

    _kind = "passive"

    def __init__(
        self,
        num_envs: int = 1,
        config: Any = None,
        *,
        env_configs: Sequence[Mapping[str, Any] | None] | None = None,
        **overrides: Any,
    ) -> None:
        super().__init__(num_envs, config, "cooperative", None, env_configs, overrides)


class _Seeded(_Policy):
    """The machinery of the policies that play seeded episodes (:class:`BoundPolicy`,
    :class:`MpcPolicy`): a seed to prepare for, options in place of gains."""

    def __init__(
        self,
        num_envs: int = 1,
        config: Any = None,
        seed: int | None = None,
        options: str | Mapping[str, float | None] | None = None,
        *,
        env_configs: Sequence[Mapping[str, Any] | None] | None = None,
        **overrides: Any,
    ) -> None:
        super().__init__(num_envs, config, "cooperative", options, env_configs, overrides)
        if seed is not None:
            self.prepare(seed)

    @property
    def options(self) -> dict[str, Any]:
        """The options in use."""
        return self._core.gains()

    def prepare(self, seed: int) -> None:
        """Records the first episode of every env (env i seeded ``seed + i``) and, the bound,
        solves it (a few seconds per 200 s episode, on every core), so that :meth:`predict`
        plays it to envs reset with that seed."""
        self._core.prepare(seed)


class BoundPolicy(_Seeded):
    """The clairvoyant bound over ``num_envs`` envs: env i plays the optimal fin commands of
    the first episode of its configuration reset with seed ``seed + i``.

    For each episode the bound records the episode's future (the wave slope and the
    uncertainty at every RK4 stage time, the hull of the episode, each pair's allowed
    interval at every step: none of it depends on the actions) and solves for the commands
    that minimise the mean square roll after the warm-up subject to the env's exact discrete
    dynamics, the angle box, the rate limit and the allowed intervals (sequential quadratic
    programming with Clarabel; see ``finstab_baselines::bound``). Its roll reduction is what
    no controller of these fins can beat on that episode; ``(RR − RR_rbf-coop) / (RR_bound −
    RR_rbf-coop)`` is a policy's share of the gap closed (:func:`finstab.rl.evaluate`).

    It is not a feedback policy: :meth:`predict` plays the solved commands step by step and
    checks each observed roll against the prediction (a ValueError if the env was not reset
    with the bound's seed and configuration). :meth:`evaluate` and :meth:`rollout` take the
    seed themselves (one episode per env).

    Args:
        num_envs: number of envs.
        config: the envs' configuration (as for :class:`finstab.FinStabEnv`).
        seed: solve now for the envs reset with this seed (else :meth:`prepare`,
            :meth:`evaluate` or :meth:`rollout` do).
        options: None, ``"default"`` or a dict of solver options: ``max_iterations``
            (default 60), ``tolerance`` (relative decrease over 3 iterations at which it
            stops, default 1e-6), ``regularization`` (weight of the mean square fin angle,
            default 1e-7), ``num_threads`` (episodes solved at once, 0 = every core).
        env_configs, overrides: as for :class:`finstab.FinStabVectorEnv`.
    """

    _kind = "bound"

    def solutions(self) -> dict[str, np.ndarray]:
        """Per env, the last solve's ``objective``, ``mean_square_roll_rad2``,
        ``initial_objective``, ``iterations``, ``converged``, ``solve_s``, and the
        ``seed`` it was solved for."""
        return self._core.bound_solutions()


class MpcPolicy(_Seeded):
    """A receding-horizon controller with wave preview over ``num_envs`` envs: env i runs the
    first episode of its configuration reset with seed ``seed + i``, seeing that episode's
    wave moment (and uncertainty) ``horizon_s`` seconds ahead, an idealised wave radar.

    Every ``replan_steps`` steps it reads the ship's state from the observation and solves
    the bound's problem (the env's exact model of the episode, the angle box, the allowed
    intervals, the rate limit) over the next ``horizon_s`` seconds with a terminal cost on the
    roll energy left at the horizon's end, warm-started from its previous plan, and plays the
    plan until the next re-plan (``finstab_baselines::mpc``). With a long horizon it tends to
    the bound; its share of the gap between rbf-coop and the bound is what preview buys.
    With the configuration's radar error (``observation.wave_preview_error``, e.g. the
    ``sensors-realistic`` preset) its wave preview is that radar's forecast, the one the
    observation's preview shows, so that what a real radar buys is measured beside what an
    exact one buys; it reads the ship's state as measured (noise and latency included) and
    carries a late measurement to the present through the commands it sent since.

    Args:
        num_envs, config, seed, env_configs, overrides: as for :class:`BoundPolicy`.
        options: None, ``"default"`` or a dict: ``horizon_s`` (5), ``replan_steps`` (2),
            ``max_iterations`` (SQP iterations per plan, 4), ``terminal_s`` (weight of the
            terminal roll energy, in seconds of roll, 2), ``regularization`` (1e-7),
            ``num_threads`` (envs planned at once, 0 = every core), ``uncertainty_preview``
            (1: the plans know the uncertainty f over the horizon; 0: they take f = 0, the
            wave preview alone, as the policy name ``mpc-wave``).
    """

    _kind = "mpc"


class MpcObserverPolicy(_Seeded):
    """The best controller without clairvoyance (``mpc-observer``) over ``num_envs`` envs:
    a receding-horizon controller that never reads the episode's recorded inputs.

    An extended Kalman filter on the nominal roll model (the configured hull, without the
    per-episode spread) augmented with a bank of damped oscillators fitted to the episode's
    sea *statistics* (spectrum family, Hs, T0, heading, speed: what a ship's wave estimator
    gives; read from the episode's drawn parameters by :meth:`prepare`, never its waves)
    estimates the lumped disturbance (the wave moment, the uncertainty f, what the model
    misses) from the observed roll and roll rate, with the configured sensor noise and
    latency. The oscillators' mean is the forecast; the plan is the bound's SQP on the
    nominal model over ``horizon_s`` seconds (``finstab_baselines::observer``). It sees
    what a policy sees (the observation, noisy and late when configured), so its share of
    the gap is what a realisable controller reaches.

    Args:
        num_envs, config, seed, env_configs, overrides: as for :class:`BoundPolicy`
            (``seed``: the envs' reset seed, whose sea statistics it reads).
        options: None, ``"default"`` or a dict: ``horizon_s`` (1.5), ``replan_steps`` (1),
            ``max_iterations`` (4), ``terminal_s`` (5), ``regularization`` (1e-7),
            ``num_threads`` (0 = every core), ``modes`` (oscillators of the disturbance
            model, 128), ``model_noise_rad_s2`` (the roll acceleration the nominal model
            misses, per step, 0.002), ``measurement_noise_factor`` (the factor on the
            configured measurement noise variances the filter assumes, 4; [0.01, 100]).
    """

    _kind = "mpc-observer"

    def sent(self, actions: np.ndarray) -> None:
        """Tells the controller the actions (shape ``(num_envs, 2)``) sent to the envs in the
        last step in place of its own, when another policy drives (as in DAgger): its filter
        then follows the fins those actions moved, and its next :meth:`predict` labels the
        state the envs are really in."""
        self._core.sent(np.ascontiguousarray(actions, np.float32))


#: Names of the built-in feedback policies for the command line (``finstab-baselines``'
#: catalog).
POLICIES: tuple[str, ...] = tuple(name for name, _, _ in _core.POLICY_CATALOG)

#: The command-line name of the clairvoyant bound (:class:`BoundPolicy`).
BOUND = "bound"

#: The command-line name of the receding-horizon controller with preview (:class:`MpcPolicy`).
MPC = "mpc"

#: The command-line name of :class:`MpcPolicy` planning with the wave preview alone (option
#: ``uncertainty_preview`` 0: f taken as 0 in its plans), what an observation with
#: ``observation.wave_preview_s`` but without ``observation.uncertainty_preview`` offers.
MPC_WAVE = "mpc-wave"

#: The command-line name of the receding-horizon controller with an observer and no
#: preview (:class:`MpcObserverPolicy`).
MPC_OBSERVER = "mpc-observer"

#: The policies that play seeded episodes (they need the seed of the envs' reset).
SEEDED: tuple[str, ...] = (BOUND, MPC, MPC_WAVE, MPC_OBSERVER)


def make_policy(name: str, num_envs: int, config: Any = None, **overrides: Any) -> _Policy:
    """A built-in policy by its command-line name (``rbf-coop``, ``rbf-avoid``, ``rbf``,
    ``pid``, ``passive``), the bound (``bound``: :class:`BoundPolicy`) or the controller with
    preview (``mpc``: :class:`MpcPolicy`; ``mpc-wave``: the same with the wave preview
    alone), or the controller with an observer (``mpc-observer``:
    :class:`MpcObserverPolicy`)."""
    if name == BOUND:
        return BoundPolicy(num_envs, config, **overrides)
    if name == MPC_OBSERVER:
        return MpcObserverPolicy(num_envs, config, **overrides)
    if name == MPC:
        return MpcPolicy(num_envs, config, **overrides)
    if name == MPC_WAVE:
        options = overrides.pop("options", None)
        if options is None or (isinstance(options, str) and options == "default"):
            options = {}
        if not isinstance(options, Mapping):
            raise ValueError(f"options: {name} takes None, 'default' or a mapping of MpcPolicy options, got {options!r}")
        if options.get("uncertainty_preview", 0) != 0:
            raise ValueError(f"options: {name} plans with the wave alone (uncertainty_preview 0), got "
                             f"uncertainty_preview {options['uncertainty_preview']!r}; use {MPC!r} to preview f")
        return MpcPolicy(num_envs, config, options={**options, "uncertainty_preview": 0}, **overrides)
    for n, kind, mode in _core.POLICY_CATALOG:
        if n == name:
            if kind == "rbf":
                return RbfSmcPolicy(num_envs, config, mode, **overrides)
            if kind == "pid":
                return PidPolicy(num_envs, config, **overrides)
            return PassivePolicy(num_envs, config, **overrides)
    raise ValueError(f"policy: {name!r} is not one of {', '.join(POLICIES + SEEDED)}")

