"""A short smoke of the benchmark (the full run: ``python -m finstab bench``)."""

from __future__ import annotations

import importlib.util

import pytest

from finstab.experiments.bench import report, rllib_rates, rllib_report, run


@pytest.mark.slow
def test_quick_benchmark_reports_rates_ratios_and_targets() -> None:
    res = run(quick=True)
    names = {r["env"] for r in res["rows"]}
    assert {"FinStabVectorEnv (info=all)", "finstab.sb3.FinStabVecEnv", "Gymnasium CartPoleVectorEnv (numpy)",
            "SyncVectorEnv[FinStabEnv]", "DummyVecEnv[FinStabEnv]", "FinStabEnv"} <= names
    assert all(r["steps_per_s"] > 0 for r in res["rows"])
    assert 0 < res["ppo"]["env_share"] < 1
    sc = res["threads_paired"]
    assert len(sc["ratios"]) == sc["pairs"] and all(r > 0 for r in sc["ratios"])
    assert min(sc["ratios"]) <= sc["median"] <= max(sc["ratios"])
    text = report(res)
    for heading in ("Env-steps/s", "Ratios", "Targets", "PPO cycle", "paired rounds"):
        assert heading in text
    # The RLlib section runs where Ray is (the RLlib venv: test_quick_rllib_rates_beside_sb3 below).
    assert (res["rllib"] is None) == (importlib.util.find_spec("ray") is None)


@pytest.mark.slow
@pytest.mark.rllib
def test_quick_rllib_rates_beside_sb3() -> None:
    rl = rllib_rates(quick=True)
    assert rl is not None and rl["rows"], "the RLlib section"
    for r in rl["rows"]:
        assert r["rllib_sample_steps_per_s"] > 0 and r["sb3_rollout_steps_per_s"] > 0
        assert 0 < r["iteration_env_share"] < 1
    text = "\n".join(rllib_report(rl))
    assert "RLlib" in text and "SB3 PPO rollout" in text
