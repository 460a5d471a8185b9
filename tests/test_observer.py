"""``mpc-observer``, the receding-horizon controller without clairvoyance, through Python:
by name in ``make_policy``, ``evaluate`` and ``demo --policies``; seeded like ``mpc`` (its
``predict`` needs the reset's seed, whose sea statistics it reads); better than rbf-coop on
short episodes with exact and realistic sensors; options checked by name."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from conftest import assert_python_loop_is_the_rust_evaluation
from finstab.baselines import MPC_OBSERVER, SEEDED, MpcObserverPolicy, make_policy


def short(**observation: Any) -> dict[str, Any]:
    return {"sim": {"episode_s": 30.0}, "obstacles": {"enabled": False}, "observation": observation}


def test_it_is_a_seeded_policy_by_name() -> None:
    assert MPC_OBSERVER == "mpc-observer" and MPC_OBSERVER in SEEDED
    p = make_policy("mpc-observer", 2, short())
    assert isinstance(p, MpcObserverPolicy)
    assert p.options["modes"] == 128 and p.options["horizon_s"] == 1.5
    with pytest.raises(ValueError, match="seed: mpc-observer"):
        p.predict(np.zeros((2, 11), np.float32))


def test_predict_in_a_python_loop_equals_its_rust_evaluation() -> None:
    cfg = short(roll_noise_std_deg=0.05, roll_rate_noise_std_deg_s=0.05, latency_steps=1)
    assert_python_loop_is_the_rust_evaluation("mpc-observer", cfg, 2, seed=11)


@pytest.mark.parametrize("sensors", [{}, {"roll_noise_std_deg": 0.05, "roll_rate_noise_std_deg_s": 0.05,
                                          "fin_angle_noise_std_deg": 0.1, "latency_steps": 1}])
def test_it_beats_rbf_coop_on_short_episodes(sensors: dict[str, Any]) -> None:
    cfg = short(**sensors)
    ob = make_policy("mpc-observer", 3, cfg).evaluate(episodes=1, seed=20)["roll_reduction"]
    ref = make_policy("rbf-coop", 3, cfg).evaluate(episodes=1, seed=20)["roll_reduction"]
    assert (ob > ref).all(), (ob, ref)
    assert ob.mean() > ref.mean() + 0.05


@pytest.mark.parametrize(("options", "key"), [({"modes": 0}, "modes"), ({"horizon_s": -1.0}, "horizon_s"),
                                             ({"model_noise_rad_s2": 2.0}, "model_noise_rad_s2"),
                                             ({"measurement_noise_factor": 0.0}, "measurement_noise_factor"),
                                             ({"nope": 1.0}, "nope")])
def test_bad_options_name_the_option(options: dict[str, Any], key: str) -> None:
    with pytest.raises(ValueError, match=key):
        MpcObserverPolicy(1, short(), options=options)


def test_demo_compares_the_policies_it_is_given(tmp_path: Any) -> None:
    cfg = tmp_path / "short.json"
    cfg.write_text('{"sim": {"episode_s": 30.0}}')
    out = subprocess.run([sys.executable, "-m", "finstab", "demo", "--policies", "rbf-coop", "mpc-observer",
                          "--episodes", "2", "--png", "none", "--no-bound", "--config", str(cfg)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rows = [line.split()[0] for line in out.stdout.splitlines() if line.startswith(("rbf-coop", "mpc-observer"))]
    assert rows == ["rbf-coop", "mpc-observer"]
    bad = subprocess.run([sys.executable, "-m", "finstab", "demo", "--policies", "nope"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "nope" in bad.stderr
