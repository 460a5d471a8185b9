"""The reference policies from Python: predict equals the Rust closed-loop runner step for
step, SB3's evaluate_policy runs them, and their arguments are checked."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import busy_config
from finstab import FinStabVectorEnv
from finstab.baselines import PassivePolicy, PidPolicy, RbfSmcPolicy, make_policy


@pytest.mark.parametrize(
    "make",
    [
        lambda n, c: RbfSmcPolicy(n, c, "cooperative"),
        lambda n, c: RbfSmcPolicy(n, c, "avoid", gains="paper"),
        lambda n, c: RbfSmcPolicy(n, c, "rbf", gains={"c": 1.0, "gamma": 4.0}),
        lambda n, c: PidPolicy(n, c),
        lambda n, c: PassivePolicy(n, c),
    ],
)
def test_predict_in_a_python_loop_equals_the_rust_runner(make) -> None:
    n = 5
    cfg = busy_config()
    # Episodes: the Rust evaluation against a Python loop over the vector env in SAME_STEP
    # mode (the policy resets each env as its new episode starts).
    rust = make(n, cfg).evaluate(episodes=3, seed=50)
    policy = make(n, cfg)
    env = FinStabVectorEnv(n, cfg, autoreset_mode="same_step")
    obs, _ = env.reset(seed=50)
    starts = np.ones(n, bool)
    got: list[tuple[int, float, float, int]] = []
    count = np.zeros(n, int)
    while (count < 3).any():
        actions, _ = policy.predict(obs, episode_start=starts)
        obs, _, term, trunc, info = env.step(actions)
        starts = term | trunc
        for i in np.flatnonzero(starts):
            if count[i] < 3:
                fi = info["final_info"]
                got.append((int(i), fi["roll_reduction"][i], fi["roll_rms_rad"][i], int(fi["violation_steps"][i])))
            count[i] += 1
    want = list(
        zip(
            rust["env"].tolist(),
            rust["roll_reduction"].tolist(),
            rust["roll_rms_rad"].tolist(),
            rust["violation_steps"].tolist(),
        )
    )
    assert sorted(got) == sorted(want)  # bit for bit (floats compared exactly)

    # Step for step: one episode recorded by the Rust runner against the Python loop.
    steps = 80
    traj = make(n, cfg).rollout(steps=steps, seed=7)
    policy = make(n, cfg)
    env = FinStabVectorEnv(n, cfg, autoreset_mode="disabled")
    obs, _ = env.reset(seed=7)
    policy.reset()
    alive = np.ones(n, bool)
    for k in range(steps):
        actions, _ = policy.predict(obs)
        if not alive.all():
            # Envs whose episode ended are restarted so that the batch can go on; they are
            # not compared any more.
            env.reset(options={"reset_mask": ~alive})
        obs, _, term, trunc, info = env.step(actions)
        for i in np.flatnonzero(alive):
            assert info["roll_rad"][i] == traj["roll_rad"][i, k]
            assert np.array_equal(info["fin_angle_rad"][i], traj["fin_angle_rad"][i, k])
        alive &= ~(term | trunc)


def test_evaluate_reports_the_documented_columns() -> None:
    r = RbfSmcPolicy(4, "train").evaluate(episodes=2, seed=0)
    for key in (
        "roll_reduction",
        "roll_rms_rad",
        "max_abs_roll_rad",
        "violation_steps",
        "fin_travel_rad",
        "clipped_steps",
        "speed_kn",
        "sea_state",
        "env",
        "episode",
    ):
        assert r[key].shape == (8,), key
    assert (r["violation_steps"] == 0).all()  # project mode: the shield
    assert set(r["sea_state"]) <= {3, 4, 5, 6}
    again = RbfSmcPolicy(4, "train").evaluate(episodes=2, seed=0)
    assert all(np.array_equal(r[k], again[k]) for k in r)  # deterministic


def test_sb3_evaluate_policy_runs_the_reference_policies() -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.evaluation import evaluate_policy

    from finstab.sb3 import FinStabVecEnv

    for name in ("rbf-coop", "pid", "passive"):
        # No VecMonitor: the infos carry Monitor's "episode" entry, which evaluate_policy uses.
        env = FinStabVecEnv(4, "realistic", episode_s=20.0)
        policy = make_policy(name, 4, "realistic", episode_s=20.0)
        mean, std = evaluate_policy(policy, env, n_eval_episodes=8)
        assert np.isfinite(mean) and mean < 0


def test_controller_state_and_gains() -> None:
    p = RbfSmcPolicy(2, "paper")
    assert p.gains == {
        "c": 15.0, "eta": 12.0, "delta": 1.2, "gamma": 0.4, "width": 1.0, "latency_compensation": 1.0,
        "mode": "cooperative",
    }
    t = RbfSmcPolicy(2, "realistic").gains
    assert t["gamma"] == float("inf") and t["c"] == 2.0
    env = FinStabVectorEnv(2, "paper")
    obs, _ = env.reset(seed=0)
    p.predict(obs, episode_start=np.ones(2, bool))
    st = p.controller_state()
    assert st["weights"].shape == (2, 5) and (st["s"] != 0).all()
    p.reset()
    assert (p.controller_state()["weights"] == 0).all()
    assert PidPolicy(1, "paper").gains["kp"] == 16.0
    a, state = PassivePolicy(1).predict(obs[0])
    assert a.shape == (2,) and state is None and (a == 0).all()


def test_every_controllers_gains_are_declared_once() -> None:
    """Each controller's keys come from its Rust declaration: the policy's ``gains`` (or
    ``options``) are those keys in that order, its docstring names each of them, and an
    override is checked against the declared range, named in the error."""
    from finstab.baselines import BoundPolicy, MpcObserverPolicy, MpcPolicy

    cases = [(RbfSmcPolicy, RbfSmcPolicy(1).gains), (PidPolicy, PidPolicy(1).gains),
             (BoundPolicy, BoundPolicy(1).options), (MpcPolicy, MpcPolicy(1).options),
             (MpcObserverPolicy, MpcObserverPolicy(1).options)]
    for cls, gains in cases:
        declared = cls.gain_settings()
        keys = [s["path"] for s in declared]
        assert [k for k in gains if k != "mode"] == keys, cls.__name__
        doc = cls.__doc__ or ""
        missing = [k for k in keys if f"``{k}``" not in doc]
        assert not missing, f"{cls.__name__}'s docstring does not name {missing}"
        for s in declared:
            assert s["kind"] in ("number", "integer", "boolean") and s["description"], s
            if s["valid"] is not None and s["kind"] == "integer":
                lo = float(s["valid"].strip("[]()").split(",")[0])
                with pytest.raises(ValueError, match=rf"gains\.{s['path']}: {lo - 1:g} is out of range \(valid: an integer in "):
                    cls(1, gains={s["path"]: lo - 1}) if cls in (RbfSmcPolicy, PidPolicy) else cls(1, options={s["path"]: lo - 1})
    assert PassivePolicy.gain_settings() == []
    gamma = next(s for s in RbfSmcPolicy.gain_settings() if s["path"] == "gamma")
    assert gamma["nullable"] and gamma["valid"] == "(0, inf)"


@pytest.mark.parametrize(
    "make, exc, match",
    [
        (lambda: RbfSmcPolicy(1, mode="fast"), ValueError, "mode"),
        (lambda: RbfSmcPolicy(1, gains="best"), ValueError, "gains"),
        (lambda: RbfSmcPolicy(1, gains={"c": -1.0}), ValueError, r"gains\.c"),
        (lambda: RbfSmcPolicy(1, gains={"k": 1.0}), ValueError, "unknown key"),
        (lambda: PidPolicy(1, gains={"kp": float("nan")}), ValueError, r"gains\.kp"),
        (lambda: PidPolicy(1, gains={"kp": float("inf")}), ValueError, r"gains\.kp"),
        (lambda: RbfSmcPolicy(1, gains={"latency_compensation": 0.5}), ValueError, r"gains\.latency_compensation"),
        (lambda: PidPolicy(1, gains={"latency_compensation": 2}), ValueError, r"gains\.latency_compensation"),
        (lambda: RbfSmcPolicy(0), ValueError, "num_envs"),
        (lambda: make_policy("lqr", 1), ValueError, "policy"),
    ],
)
def test_bad_policy_arguments(make, exc, match) -> None:
    with pytest.raises(exc, match=match):
        make()


def test_bad_observations_are_refused() -> None:
    p = RbfSmcPolicy(2)
    with pytest.raises(ValueError, match="shape"):
        p.predict(np.zeros((3, 11), np.float32))
    with pytest.raises(ValueError, match="not finite"):
        p.predict(np.full((2, 11), np.nan, np.float32))
