"""The clairvoyant bound from Python: BoundPolicy plays a seeded episode's solved commands
(the Python loop equals the Rust rollout bit for bit), refuses an episode it did not solve,
and joins evaluations as the yardstick."""

from __future__ import annotations

import numpy as np
import pytest

import finstab
from finstab.baselines import BOUND, BoundPolicy, make_policy
from finstab.episode import record
from finstab.policies import predictor

SHORT = {"sim": {"episode_s": 40.0, "warmup_s": 10.0}}


def test_predict_in_a_python_loop_is_the_rust_rollout() -> None:
    b = BoundPolicy(3, SHORT, seed=7)
    sol = b.solutions()
    assert sol["seed"] == 7 and sol["converged"].all() and (sol["objective"] < sol["initial_objective"]).all()
    env = finstab.FinStabVectorEnv(3, SHORT, autoreset_mode="disabled")
    obs, _ = env.reset(seed=7)
    rolls, violations = [], 0
    for _ in range(env.max_episode_steps):
        a, state = b.predict(obs)
        assert state is None and a.dtype == np.float32 and a.shape == (3, 2)
        obs, _, term, trunc, info = env.step(a)
        rolls.append(info["roll_rad"].copy())
        violations += int((info["violation_m"] > 0).sum())
    assert trunc.all() and not term.any() and violations == 0
    ro = b.rollout(seed=7)
    assert np.array_equal(np.array(rolls).T, ro["roll_rad"])
    ev = b.evaluate(episodes=1, seed=7)
    rbf = make_policy("rbf-coop", 3, SHORT).evaluate(episodes=1, seed=7)
    assert (ev["roll_reduction"] > rbf["roll_reduction"]).all()
    assert (ev["clipped_steps"] == 0).all() and (ev["violation_steps"] == 0).all()
    # The same episodes through predictor() and episode.record().
    rec = record(BOUND, SHORT, seed=8)
    assert np.array_equal(rec["roll_rad"][0], BoundPolicy(2, SHORT).rollout(seed=7)["roll_rad"][1])


def test_a_different_episode_or_a_missing_seed_is_refused() -> None:
    b = BoundPolicy(1, SHORT, seed=3)
    env = finstab.FinStabVectorEnv(1, SHORT, autoreset_mode="disabled")
    obs, _ = env.reset(seed=4)  # not the bound's episode
    with pytest.raises(ValueError, match="seed 3"):
        for _ in range(50):
            a, _ = b.predict(obs)
            obs, *_ = env.step(a)
    with pytest.raises(ValueError, match="prepare"):
        BoundPolicy(1, SHORT).predict(obs)
    with pytest.raises(ValueError, match="seed"):
        predictor(BOUND, SHORT)
    with pytest.raises(ValueError, match="episodes"):
        b.evaluate(episodes=2)
    with pytest.raises(ValueError, match="tolerance"):
        BoundPolicy(1, SHORT, options={"tolerance": 2.0})
    with pytest.raises(ValueError, match="unknown key"):
        BoundPolicy(1, SHORT, options={"tolerence": 1e-3})
    with pytest.raises(TypeError, match="prepare"):
        make_policy("pid", 1, SHORT)._core.prepare(0)
    assert BoundPolicy(1, SHORT, options={"max_iterations": 5}).options["max_iterations"] == 5


@pytest.mark.slow
def test_the_evaluate_command_runs_the_bound_and_reports_the_gap(tmp_path, capsys) -> None:
    from finstab.__main__ import main

    cfg = tmp_path / "short.toml"
    cfg.write_text('[sim]\nepisode_s = 20.0\nwarmup_s = 5.0\n')
    assert main(["evaluate", "--policy", "bound", "pid", "--config", str(cfg), "--episodes", "1",
                 "--out", str(tmp_path / "ev")]) == 0
    out = capsys.readouterr().out
    assert "gap closed" in out and "| bound | on |" in out and "| rbf-coop | off |" in out
    assert (tmp_path / "ev" / "evaluation_episode.png").stat().st_size > 10_000


@pytest.mark.slow
def test_mpc_previews_the_waves_between_the_reference_and_the_bound() -> None:
    from finstab.baselines import MpcPolicy

    cfg = {"sim": {"episode_s": 40.0, "warmup_s": 10.0}, "obstacles": {"mean_gap_s": 10.0}}
    m = MpcPolicy(2, cfg, seed=1, options={"horizon_s": 3.0})
    assert m.options["horizon_s"] == 3.0
    env = finstab.FinStabVectorEnv(2, cfg, autoreset_mode="disabled")
    obs, _ = env.reset(seed=1)
    rolls = []
    for _ in range(env.max_episode_steps):
        a, _ = m.predict(obs)
        obs, _, _, _, info = env.step(a)
        rolls.append(info["roll_rad"].copy())
    assert np.array_equal(np.array(rolls).T, MpcPolicy(2, cfg, options={"horizon_s": 3.0}).rollout(seed=1)["roll_rad"])
    r = MpcPolicy(2, cfg, options={"horizon_s": 3.0}).evaluate(episodes=1, seed=1)
    ref = make_policy("rbf-coop", 2, cfg).evaluate(episodes=1, seed=1)
    bound = make_policy(BOUND, 2, cfg).evaluate(episodes=1, seed=1)
    assert (ref["roll_reduction"] < r["roll_reduction"]).all() and (r["roll_reduction"] <= bound["roll_reduction"]).all()
    assert (r["violation_steps"] == 0).all()
    with pytest.raises(ValueError, match="prepare"):
        MpcPolicy(1, cfg).predict(obs[:1])
    with pytest.raises(ValueError, match="horizon_s"):
        MpcPolicy(1, cfg, options={"horizon_s": -1.0})
    with pytest.raises(ValueError, match="seed"):
        predictor("mpc", cfg)


@pytest.mark.slow
def test_mpc_wave_plans_with_the_wave_preview_alone() -> None:
    """``mpc-wave`` is ``MpcPolicy`` with ``uncertainty_preview`` 0: its plans take f = 0, so
    it falls below ``mpc`` where f is on and equals it bit for bit where f is 0; through the
    predictor and the evaluation it is one more seeded policy."""
    from finstab.baselines import MPC_WAVE, SEEDED, MpcPolicy

    cfg = {"sim": {"episode_s": 40.0, "warmup_s": 10.0}}
    assert MPC_WAVE in SEEDED
    wave = make_policy(MPC_WAVE, 2, cfg)
    assert wave.options["uncertainty_preview"] == 0 and MpcPolicy(2, cfg).options["uncertainty_preview"] == 1
    r_wave = wave.evaluate(episodes=1, seed=2)["roll_reduction"]
    assert np.array_equal(r_wave, MpcPolicy(2, cfg, options={"uncertainty_preview": 0}).evaluate(
        episodes=1, seed=2)["roll_reduction"])
    r_mpc = MpcPolicy(2, cfg).evaluate(episodes=1, seed=2)["roll_reduction"]
    r_ref = make_policy("rbf-coop", 2, cfg).evaluate(episodes=1, seed=2)["roll_reduction"]
    assert (r_ref < r_wave).all() and (r_wave < r_mpc).all()
    calm = {**cfg, "uncertainty": {"amplitude_rad_s2": 0.0}}
    a = make_policy(MPC_WAVE, 2, calm).rollout(seed=2)["roll_rad"]
    assert np.array_equal(a, MpcPolicy(2, calm).rollout(seed=2)["roll_rad"])
    # Its own options still apply, the flag is forced; a bad flag is refused by name.
    assert make_policy(MPC_WAVE, 1, cfg, options={"horizon_s": 2.0}).options["horizon_s"] == 2.0
    with pytest.raises(ValueError, match="uncertainty_preview"):
        MpcPolicy(1, cfg, options={"uncertainty_preview": 0.5})
    with pytest.raises(ValueError, match="options"):
        make_policy(MPC_WAVE, 1, cfg, options=3)
    with pytest.raises(ValueError, match="options: mpc-wave plans with the wave alone"):
        make_policy(MPC_WAVE, 1, cfg, options={"uncertainty_preview": 1})
    predict = predictor(MPC_WAVE, cfg, num_envs=2, seed=2)
    env = finstab.FinStabVectorEnv(2, cfg)
    obs, _ = env.reset(seed=2)
    assert predict(obs).shape == (2, 2)
    # A reference line of `curves`: its return on the curve's held-out episodes.
    from finstab._config import base_config
    from finstab.rl import EVAL_SEED, reference_returns

    full = base_config(cfg, None)
    got = reference_returns(full, 2, (MPC_WAVE,))[MPC_WAVE]
    want = np.mean(make_policy(MPC_WAVE, 2, full).evaluate(episodes=1, seed=EVAL_SEED)["episode_return"])
    assert got == want
