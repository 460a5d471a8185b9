"""Offline-RL datasets (``finstab.dataset``, ``python -m finstab dataset``) in Minari's format,
and learning from them with d3rlpy (``finstab.rl.offline``, ``python -m finstab offline``).

The Rust recorder and the Python loop of saved models give the same episodes bit for bit
(noise included); a dataset's metadata reproduces its episodes in the env Minari recovers
from it; the per-episode metadata is that of the episodes; errors name their flag."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import assert_array_identical, busy_config

minari = pytest.importorskip("minari")

from finstab import _core, dataset  # noqa: E402
from finstab._config import base_config  # noqa: E402


def small() -> dict[str, Any]:
    """8 s episodes, obstacles every few seconds, random seas, some capsizes."""
    cfg = busy_config()
    cfg["sim"] = {"episode_s": 8.0, "capsize_deg": 12.0, "warmup_s": 1.0}
    cfg["initial"] = {"roll_rad": [-0.2, 0.2], "roll_rate_rad_s": [-0.3, 0.3]}
    return cfg


@pytest.fixture
def root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    return tmp_path / "datasets"


def _assert_records_identical(a: dict[str, Any], b: dict[str, Any]) -> None:
    for k in ("observations", "actions", "behaviour_actions", "rewards", "terminations", "truncations", "lengths",
              "encounters"):
        assert_array_identical(a[k], b[k], k)
    assert set(a["infos"]) == set(b["infos"])
    for k in a["infos"]:
        assert_array_identical(a["infos"][k], b["infos"][k], f"infos[{k}]")
    assert set(a["episodes"]) == set(b["episodes"])
    for k in a["episodes"]:
        assert_array_identical(np.asarray(a["episodes"][k]), np.asarray(b["episodes"][k]), f"episodes[{k}]")


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_rust_recorder_and_python_loop_give_the_same_episodes(noise: float) -> None:
    """``record`` of a built-in policy runs in Rust; a saved model's runs in Python over a
    FinStabVectorEnv. Driving the Python loop with the built-in policy gives the Rust
    recording bit for bit: observations, actions and noise, rewards, ends, infos, stats."""
    cfg = base_config(small())
    keys = list(dataset.DEFAULT_INFO)
    rust = dataset.record("rbf-coop", cfg, episodes=6, seed=11, noise=noise, info=keys)
    py = dataset._record_predict("rbf-coop", cfg, 6, 11, noise, list(dict.fromkeys([*keys, "fin_command_rad"])))
    steps = py["rewards"].shape[1]
    _assert_records_identical(rust, py)
    assert rust["terminations"].any(), "some episodes capsize"
    assert (rust["encounters"] > 0).any()
    ended = rust["lengths"]
    assert (ended < steps).any() and (ended == steps).any()
    if noise:
        assert not np.array_equal(rust["actions"], rust["behaviour_actions"])
        # The noise of an episode is its seed's: episode 3 of this batch is episode 0 of one seeded 14.
        alone = dataset.record("rbf-coop", cfg, episodes=1, seed=14, noise=noise, info=keys)
        assert_array_identical(alone["actions"][0], rust["actions"][3])
    else:
        assert_array_identical(rust["actions"], rust["behaviour_actions"])


def test_a_mixture_dataset_holds_what_reproduces_it(root: Path) -> None:
    cfg = small()
    ds = dataset.create(["rbf-coop", "pid"], cfg, episodes=3, seed=5, noise=0.1, eval_config="ss3", verbose=0)
    assert ds.spec.dataset_id == "finstab/rbf-coop_pid-noise0p1-v0"
    assert ds.total_episodes == 6
    meta = ds.storage.metadata
    fin = meta["finstab"]
    import finstab

    assert fin["version"] == finstab.__version__
    assert fin["config"] == base_config(cfg)
    assert [p["name"] for p in fin["policies"]] == ["rbf-coop", "pid"]
    assert fin["policies"][0]["gains"]["mode"] == "cooperative"
    assert fin["seed"] == 5 and fin["noise"] == 0.1 and fin["episodes_per_policy"] == 3
    assert meta["requirements"] == [f"finstab=={finstab.__version__}"]
    eps = list(ds.storage.get_episode_metadata(range(6)))
    assert [e["seed"] for e in eps] == [5, 6, 7, 8, 9, 10]
    assert [e["policy"] for e in eps] == ["rbf-coop"] * 3 + ["pid"] * 3
    # The per-episode quantities are those the env drew for that seed.
    env = ds.recover_environment()
    for j in (0, 4):
        ep = ds[j]
        obs, _ = env.reset(seed=eps[j]["seed"])
        assert_array_identical(obs, ep.observations[0], "reset observation")
        p = env.unwrapped.episode_params()
        assert eps[j]["speed_kn"] == p["speed_kn"] and eps[j]["hs_m"] == p["hs_m"]
        assert np.array_equal(eps[j]["hull_factors"], p["hull_factors"])
        # Replaying the recorded actions in the recovered env gives the recorded episode.
        rewards = []
        for k, a in enumerate(ep.actions):
            obs, r, term, trunc, info = env.step(a)
            rewards.append(r)
            assert_array_identical(obs, ep.observations[k + 1], f"step {k}")
            assert info["roll_rad"] == ep.infos["roll_rad"][k + 1]
            assert np.array_equal(np.float32(np.asarray(info["fin_command_rad"]) / np.deg2rad(20.0)),
                                  ep.infos["shielded_action"][k + 1])
        assert term == ep.terminations[-1] and trunc == ep.truncations[-1]
        assert np.array_equal(rewards, ep.rewards)
        assert info["roll_reduction"] == eps[j]["roll_reduction"]
        assert eps[j]["episode_length"] == len(ep.actions)
        assert_array_identical(ep.infos["behaviour_action"][1:], ep.infos["behaviour_action"][1:])
    env.close()
    ev = ds.recover_environment(eval_env=True)
    assert ev.unwrapped.config["waves"]["sea_state"] == 3
    ev.close()
    # Flat transitions for offline learners.
    arr = dataset.to_arrays(ds)
    n = ds.total_steps
    assert arr["observations"].shape == (n, _core.OBS_DIM) and arr["actions"].shape == (n, 2)
    assert arr["timeouts"].sum() + arr["terminals"].sum() == 6
    shielded = dataset.to_arrays(ds, "shielded_action")["actions"]
    assert np.all(np.abs(shielded) <= 1.0) and not np.array_equal(shielded, arr["actions"])


def test_minari_show_and_an_existing_id(root: Path) -> None:
    dataset.create("passive", small(), episodes=2, verbose=0)
    out = subprocess.run([sys.executable, "-m", "minari.cli", "show", "finstab/passive-v0"], capture_output=True,
                         text=True, timeout=120, env={**os.environ, "MINARI_DATASETS_PATH": str(root), "COLUMNS": "200"})
    if out.returncode != 0 and "No module named minari.cli" in out.stderr:  # pragma: no cover
        pytest.skip("minari's CLI module")
    assert out.returncode == 0, out.stderr
    assert "finstab/passive-v0" in out.stdout and "Total Episodes" in out.stdout
    with pytest.raises(ValueError, match=r"^id: the dataset finstab/passive-v0 exists already"):
        dataset.create("passive", small(), episodes=2, verbose=0)
    ds = dataset.create("passive", small(), episodes=3, verbose=0, overwrite=True)
    assert ds.total_episodes == 3


def test_bad_arguments_are_refused_naming_them(root: Path) -> None:
    cfg = small()
    with pytest.raises(ValueError, match=r"^noise: "):
        dataset.record("rbf-coop", cfg, noise=-0.1)
    with pytest.raises(ValueError, match=r"^noise: "):
        dataset.record("rbf-coop", cfg, noise=float("nan"))
    with pytest.raises(ValueError, match=r"^noise: .* a number"):
        dataset.record("rbf-coop", cfg, noise="loud")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^info: 'nope' is not an info key"):
        dataset.record("rbf-coop", cfg, info=["roll_rad", "nope"])
    with pytest.raises(ValueError, match=r"^policy: 'nope' is neither"):
        dataset.create("nope", cfg, episodes=1, verbose=0)
    with pytest.raises(ValueError, match=r"^id: Malformed"):
        dataset.create("pid", cfg, episodes=1, dataset_id="a b", verbose=0)
    with pytest.raises(ValueError, match=r"^num_envs"):
        dataset.record("pid", cfg, episodes=0)
    with pytest.raises(ValueError, match=r"noise"):
        _core.CorePolicy("pid", [json.dumps(base_config(cfg))]).record(0, -1.0)
    assert not (root / "finstab").exists() or not any((root / "finstab").iterdir())


def test_the_cli_writes_a_dataset_and_refuses_bad_flags(root: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from finstab.__main__ import main

    cfg = tmp_path / "small.json"
    cfg.write_text(json.dumps(small()))
    out = tmp_path / "other_root"
    assert main(["dataset", "--policy", "rbf-coop", "mpc", "--config", str(cfg), "--episodes", "1", "--out", str(out),
                 "--id", "finstab/test-v1", "--info", "roll_rad", "clipped"]) == 0
    assert "finstab/test-v1: 2 episodes" in capsys.readouterr().out
    os.environ["MINARI_DATASETS_PATH"] = str(out)  # (restored by the fixture)
    ds = minari.load_dataset("finstab/test-v1")
    assert sorted(ds[0].infos) == ["behaviour_action", "clipped", "roll_rad", "shielded_action"]
    assert [p["name"] for p in ds.storage.metadata["finstab"]["policies"]] == ["rbf-coop", "mpc"]
    assert ds.storage.metadata["finstab"]["policies"][1]["options"]["horizon_s"] == 5.0
    for argv, flag in ((["--policy", "nope"], "--policy"), (["--policy", "pid", "--info", "x"], "--info"),
                       (["--policy", "pid", "--noise", "-1"], "--noise"), (["--policy", "pid", "--episodes", "0"],
                                                                           "--episodes"),
                       (["--policy", "pid", "--config", "nope"], "--config"),
                       (["--policy", "pid", "--eval-env", "nope"], "--eval-env")):
        with pytest.raises(SystemExit) as e:
            main(["dataset", *argv])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert re.search(rf"finstab dataset: error: (argument )?{flag}", err), err
    assert main(["dataset", "--policy", "rbf-coop", "--config", str(cfg), "--episodes", "1", "--out", str(out),
                 "--id", "finstab/test-v1"]) == 2
    assert "finstab dataset: --id: the dataset finstab/test-v1 exists already" in capsys.readouterr().err


def test_a_saved_model_plays_a_dataset(root: Path, tmp_path: Path) -> None:
    """A saved SB3 model (here an untrained PPO) plays through the Python loop; its
    dataset records the model's hashes."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from finstab.sb3 import FinStabVecEnv

    model = PPO("MlpPolicy", FinStabVecEnv(1, small()), n_steps=64, seed=0, device="cpu")
    path = tmp_path / "run" / "model.zip"
    path.parent.mkdir()
    model.save(path)
    ds = dataset.create([str(path), "rbf-coop"], small(), episodes=2, verbose=0)
    assert ds.spec.dataset_id == "finstab/run-model_rbf-coop-v0"
    pol = ds.storage.metadata["finstab"]["policies"][0]
    assert pol["name"] == "run/model.zip" and len(pol["sha256"]["model.zip"]) == 64
    # Its actions are the model's deterministic ones (up to the batch's float rounding).
    ep = ds[0]
    a = model.predict(ep.observations[:-1], deterministic=True)[0]
    assert np.allclose(np.clip(a, -1, 1), ep.actions, rtol=0, atol=1e-6)


@pytest.mark.slow
def test_offline_rl_learns_from_a_dataset_and_evaluate_takes_it(root: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """The recipe end to end, tiny: a dataset, d3rlpy's behaviour cloning (and TD3+BC through
    the command line) for a few hundred steps, the policy evaluated by ``evaluate``."""
    pytest.importorskip("d3rlpy")
    from finstab.__main__ import main
    from finstab.policies import predictor
    from finstab.rl.evaluate import evaluate
    from finstab.rl.offline import train_offline

    cfg = {**small(), "sim": {"episode_s": 10.0, "warmup_s": 2.0}}
    dataset.create("rbf-coop", cfg, episodes=8, noise=0.1, verbose=0)
    run = train_offline("finstab/rbf-coop-noise0p1-v0", tmp_path / "bc", algo="bc", steps=300, verbose=0)
    assert run["algo"] == "d3rlpy-bc" and run["dataset_steps"] > 0
    saved = json.loads((tmp_path / "bc" / "run.json").read_text())
    assert saved["config"] == base_config(cfg)
    policy = str(tmp_path / "bc" / "policy.d3")
    act = predictor(policy, cfg, num_envs=3)(np.zeros((3, _core.OBS_DIM), np.float32))
    assert act.shape == (3, 2) and act.dtype == np.float32 and np.all(np.abs(act) <= 1)
    res = evaluate([policy], cfg, episodes=2, grid="default", bound=False)
    row = next(r for r in res["rows"] if r["policy"] == "bc/policy.d3")
    assert len(row["rr"]) == 2 and row["violation_steps"] == 0
    # The command line: TD3+BC on the plain observation, and its errors.
    assert main(["offline", "--dataset", "finstab/rbf-coop-noise0p1-v0", "--algo", "td3+bc", "--steps", "200",
                 "--out", str(tmp_path / "td3bc"), "--observation", "plain"]) == 0
    assert "d3rlpy-td3+bc: 200 steps" in capsys.readouterr().out
    assert (tmp_path / "td3bc" / "policy.d3").is_file()
    assert main(["offline", "--dataset", "finstab/nope-v0", "--out", str(tmp_path / "x")]) == 2
    assert "finstab offline: --dataset: 'finstab/nope-v0' is not a local Minari dataset" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"^algo: "):
        train_offline("finstab/rbf-coop-noise0p1-v0", tmp_path / "y", algo="sac")
    # IQL and CQL train too (a few steps: that they run and save a policy evaluate takes).
    for algo in ("iql", "cql"):
        run = train_offline("finstab/rbf-coop-noise0p1-v0", tmp_path / algo, algo=algo, steps=20, verbose=0)
        assert run["algo"] == f"d3rlpy-{algo}"
        act = predictor(str(tmp_path / algo / "policy.d3"), cfg, num_envs=2)(np.zeros((2, _core.OBS_DIM), np.float32))
        assert act.shape == (2, 2) and np.all(np.abs(act) <= 1)


def test_a_failure_midway_leaves_no_dataset(root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An error (or Ctrl-C) after the first batch was written removes the half-written dataset."""
    real = dataset.record
    calls = []

    def failing(*args: Any, **kwargs: Any) -> dict[str, Any]:
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(dataset, "_BATCH", 1)
    monkeypatch.setattr(dataset, "record", failing)
    with pytest.raises(KeyboardInterrupt):
        dataset.create("pid", small(), episodes=3, verbose=0)
    assert len(calls) == 2
    assert "finstab/pid-v0" not in minari.list_local_datasets()
    assert not (root / "finstab" / "pid-v0").exists()
    monkeypatch.setattr(dataset, "record", real)
    assert dataset.create("pid", small(), episodes=3, verbose=0).total_episodes == 3
