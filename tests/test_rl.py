"""Training through the CLI (a CI-sized run of every algorithm), evaluation of every
built-in policy and of a trained model, determinism of the evaluation, and a short PPO run
that learns."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from finstab.__main__ import main  # noqa: E402
from finstab.rl import evaluate  # noqa: E402

SHORT = 'preset = "train"\n[sim]\nepisode_s = 20.0\nwarmup_s = 5.0\n'


@pytest.fixture(scope="module")
def short_config(tmp_path_factory) -> str:
    p = tmp_path_factory.mktemp("cfg") / "short.toml"
    p.write_text(SHORT)
    return str(p)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "sac", "td3", "ppo_lstm"])
def test_train_cli_runs_every_algorithm(algo, short_config, tmp_path) -> None:
    import torch

    threads = torch.get_num_threads()
    out = tmp_path / algo
    # CI-sized: the plumbing of every algorithm, not its learning (fewer updates per step).
    hp = ["n_envs=4"] + (["n_steps=256", "batch_size=256", "n_epochs=3"] if algo.startswith("ppo")
                         else ["learning_starts=200", "buffer_size=5000", "gradient_steps=1"])
    assert main(["train", "--algo", algo, "--timesteps", "2048", "--config", short_config, "--out", str(out),
                 "--no-progress", "--eval-episodes", "2", "--hyperparams", *hp]) == 0
    for f in ("model.zip", "best_model.zip", "vecnormalize.pkl", "run.json", "evaluations.npz"):
        assert (out / f).exists(), f
    assert any((out / "tb").iterdir()), "tensorboard logs"
    # The training env is monitored: SB3 logs the episode returns (rollout/ep_rew_mean).
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = next((out / "tb").iterdir())
    ea = EventAccumulator(str(run_dir))
    ea.Reload()
    assert "rollout/ep_rew_mean" in ea.Tags()["scalars"], ea.Tags()["scalars"]
    assert any((out / "checkpoints").iterdir()), "checkpoints"
    run = json.loads((out / "run.json").read_text())
    assert run["algo"] == algo and run["timesteps"] >= 2048 and run["wall_s"] > 0
    # One torch thread while training (the default), the caller's setting back afterwards.
    assert run["torch_threads"] == 1 and torch.get_num_threads() == threads
    assert len(run["eval_mean_return"]) >= 1
    # The saved model evaluates through the CLI, beside the built-in policies.
    ev = tmp_path / "eval"
    assert main(["evaluate", "--policy", str(out / "model.zip"), "passive", "--config", short_config,
                 "--episodes", "1", "--out", str(ev)]) == 0
    assert (ev / "evaluation.md").read_text().count("|") > 50
    assert (ev / "evaluation_episode.png").stat().st_size > 10_000, "the episode plot of every policy"
    # Learning curves, with the references' return on the held-out episodes of the callback.
    png = tmp_path / "curves.png"
    assert main(["curves", str(out), "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000


@pytest.mark.slow
def test_learning_curve_references_are_the_callbacks_episodes(short_config, tmp_path) -> None:
    """The reference lines of `curves` are the returns the training's evaluation callback
    would measure for the built-in policies: SB3's evaluate_policy on the same env, seeds and
    episodes (the callback re-seeds with EVAL_SEED before each evaluation)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    from finstab.baselines import make_policy
    from finstab._config import base_config
    from finstab.rl import EVAL_SEED, reference_returns
    from finstab.sb3 import FinStabVecEnv

    cfg = base_config(short_config, None)
    refs = reference_returns(cfg, 3)
    for name, value in refs.items():
        env = FinStabVecEnv(3, cfg)  # as train's evaluation env: no VecMonitor
        env.seed(EVAL_SEED)
        rets, _ = evaluate_policy(make_policy(name, 3, cfg), env, n_eval_episodes=3, deterministic=True,
                                  return_episode_rewards=True)
        assert np.mean(rets) == pytest.approx(value, rel=1e-6), name
    assert refs["rbf-coop"] > refs["passive"]
    with pytest.raises(ValueError, match="run_dirs"):
        from finstab.rl import learning_curves

        learning_curves([tmp_path], tmp_path / "x.png")


def test_recurrent_predictor_carries_the_lstm_state(short_config, tmp_path) -> None:
    """A RecurrentPPO model's predictor threads its LSTM state through an episode exactly as
    sb3-contrib's documented loop does (state and episode_start fed back), and the state
    matters: predicting every step from a fresh state gives other actions."""
    from finstab.policies import predictor
    from finstab.rl import train
    from finstab.sb3 import FinStabVecEnv

    train("ppo_lstm", 128, short_config, tmp_path, eval_episodes=1, evaluations=1, progress_bar=False,
          tensorboard=False, checkpoints=0, overrides={"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1})
    model_path = str(tmp_path / "model.zip")
    predict = predictor(model_path, short_config, num_envs=3)
    from sb3_contrib import RecurrentPPO
    from stable_baselines3.common.vec_env import VecNormalize

    model = RecurrentPPO.load(model_path, device="cpu")
    vn = VecNormalize.load(str(tmp_path / "vecnormalize.pkl"), FinStabVecEnv(3, short_config))
    vn.training = False
    env = FinStabVecEnv(3, short_config)
    env.seed(5)
    obs = env.reset()
    state, start = None, np.ones(3, bool)
    fresh_differs = 0
    for _ in range(60):
        got = predict(obs)
        want, state = model.predict(vn.normalize_obs(obs), state=state, episode_start=start, deterministic=True)
        np.testing.assert_array_equal(got, want)
        fresh, _ = model.predict(vn.normalize_obs(obs), state=None, episode_start=np.ones(3, bool),
                                 deterministic=True)
        fresh_differs += int(not np.array_equal(fresh, want))
        start = np.zeros(3, bool)
        obs, _, _, _ = env.step(got)
    assert fresh_differs > 50


def test_linear_schedules_read_as_rl_zoo_reads_them() -> None:
    from finstab.rl.train import schedules

    hp = schedules({"learning_rate": "lin_3e-4", "clip_range": 0.2, "n_steps": 8})
    assert hp["learning_rate"](1.0) == pytest.approx(3e-4) and hp["learning_rate"](0.25) == pytest.approx(7.5e-5)
    assert hp["clip_range"] == 0.2 and hp["n_steps"] == 8
    with pytest.raises(ValueError, match="learning_rate 'cos_1e-3'"):
        schedules({"learning_rate": "cos_1e-3"})
    with pytest.raises(ValueError, match="clip_range 'lin_x'"):
        schedules({"clip_range": "lin_x"})


def test_train_rejects_unknown_hyperparameters(tmp_path) -> None:
    from finstab.rl import train

    with pytest.raises(ValueError, match="hyperparams"):
        train("ppo", 10, "realistic", tmp_path, overrides={"learning_rat": 1e-3})
    with pytest.raises(ValueError, match="algo"):
        train("dqn", 10, "realistic", tmp_path)


@pytest.mark.slow
def test_evaluate_every_builtin_policy_deterministically(short_config, tmp_path) -> None:
    names = ["rbf-coop", "rbf-avoid", "rbf", "pid", "passive"]
    a = evaluate(names, short_config, episodes=2, out=tmp_path)
    b = evaluate(names, short_config, episodes=2)
    assert a["rows"] == b["rows"], "the same numbers twice"
    assert len(a["rows"]) == (len(names) + 1) * 4 * 6 * 2, "the bound joins as the yardstick"
    # The bound is above every policy in every episode; the share of the gap is 0 for the
    # reference and 1 for the bound, and passive closes a negative share.
    by = {(r["policy"], r["sea_state"], r["speed_kn"], r["obstacles"]): r for r in a["rows"]}
    for (p, ss, kn, ob), r in by.items():
        bound_rr = by[("bound", ss, kn, ob)]["rr"]
        assert all(x <= y + 1e-9 for x, y in zip(r["rr"], bound_rr)), (p, ss, kn, ob)
        expect = {"rbf-coop": 0.0, "bound": 1.0}.get(p)
        if expect is not None:
            assert all(g is None or g == pytest.approx(expect) for g in r["gap_closed"]), (p, r["gap_closed"])
    assert np.nanmean([g for r in a["rows"] if r["policy"] == "passive" for g in r["gap_closed"] if g is not None]) < 0
    assert "gap closed" in (tmp_path / "summary.md").read_text()
    no_bound = evaluate(["pid"], short_config, episodes=1, bound=False, obstacles=(False,))
    assert {r["policy"] for r in no_bound["rows"]} == {"pid"} and "gap_closed" not in no_bound["rows"][0]
    for f in ("evaluation.md", "summary.md", "evaluation.csv", "evaluation.json", "evaluation_rr_by_sea_state.png",
              "evaluation_episode.png", "feedback_fit.md"):
        assert (tmp_path / f).stat().st_size > 100, f
    saved = json.loads((tmp_path / "evaluation.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(a["rows"])) and len(saved["summary"]) == (len(names) + 1) * 2
    rows = a["rows"]
    assert all(r["violation_steps"] == 0 for r in rows), "project mode: the shield"
    mean = {p: np.mean([np.mean(r["rr"]) for r in rows if r["policy"] == p]) for p in names}
    # The paired comparison: a policy minus itself would be 0; passive is worse in every episode.
    text = (tmp_path / "summary.md").read_text()
    diff = {p: np.concatenate([r["rr"] for r in rows if r["policy"] == p and r["obstacles"]]) for p in names}
    d = 100 * (diff["pid"] - diff["rbf-coop"])
    assert f"| pid | on | {d.mean():+.1f} ± {d.std():.1f} | {(d > 0).sum()} / 48 |" in text, text
    assert "| passive | off | " in text and "| 0 / 48 |" in text
    assert "| rbf-coop | on | " not in text.split("episode by episode")[1], "no self-comparison"
    assert mean["rbf-coop"] > mean["passive"] and mean["pid"] > mean["passive"]
    # Without the shield, mode 1 ignores obstacles and touches some.
    pen = evaluate(["rbf", "rbf-coop"], short_config, episodes=1, constraint="penalize", obstacles=(True,))
    touched = {p: sum(r["violation_steps"] for r in pen["rows"] if r["policy"] == p) for p in ("rbf", "rbf-coop", "bound")}
    assert touched["rbf-coop"] == 0 and touched["bound"] == 0, touched


@pytest.mark.slow
def test_short_ppo_run_improves_on_its_untrained_start() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab.sb3 import FinStabVecEnv

    cfg = {"sim": {"episode_s": 30.0, "warmup_s": 0.0}, "obstacles": {"enabled": False}, "initial": {"roll_rad": [-0.2, 0.2]}}
    env = VecNormalize(FinStabVecEnv(16, cfg), gamma=0.98)
    ev = VecNormalize(FinStabVecEnv(8, cfg), training=False, norm_reward=False)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=512, gamma=0.98, learning_rate=1e-3, seed=0, device="cpu",
                policy_kwargs=dict(log_std_init=-1.0, net_arch=dict(pi=[64, 64], vf=[64, 64])))

    def score() -> float:
        ev.obs_rms = env.obs_rms
        ev.seed(123)
        return float(evaluate_policy(model, ev, n_eval_episodes=8, deterministic=True)[0])

    before = score()
    model.learn(49152)
    after = score()
    assert after > before + 0.15 * abs(before), f"{before} -> {after}"


def test_feedback_fit_recovers_the_pid_gains_and_the_rbf_gain_schedule() -> None:
    """An independent check of the fit: the PID is k_p = 0, k_d = 16 s exactly (its tuned
    gains); the RBF controller inverts the fin model, b0 ∝ U², so its rate gain falls with
    speed; every fit reports what it needs."""
    from finstab.rl import feedback_fit, feedback_table

    pid = feedback_fit("pid", speeds_kn=(8.0, 18.0), sea_states=(5,))
    for r in pid:
        assert r["kd_s"] == pytest.approx(16.0, rel=1e-6) and abs(r["kp"]) < 1e-6 and r["r2"] > 0.999999
        assert r["pair_correlation"] == pytest.approx(1.0)
    assert pid[0]["saturated"] > pid[1]["saturated"], "lift grows with U²: less saturation at 18 kn"
    rbf = feedback_fit("rbf-coop", speeds_kn=(8.0, 18.0), sea_states=(4, 5))
    assert rbf[1]["kd_s"] < 0.8 * rbf[0]["kd_s"], rbf
    text = feedback_table({"pid": pid, "rbf-coop": rbf})
    assert "| 8 | 16.0, +0.00, 1.00" in text and text.count("\n") == 5


@pytest.mark.slow
def test_training_continues_a_saved_model_and_checkpoints_evaluate(short_config, tmp_path) -> None:
    """``trained_agent`` (RL Zoo's ``-i``) starts from a model's weights and normalisation
    statistics: with a zero learning rate the weights come out unchanged while the
    statistics keep counting. A checkpoint evaluates with the statistics saved with it."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab.policies import model_files, policy_config, predictor
    from finstab.rl import train
    from finstab.sb3 import FinStabVecEnv

    small = {"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1}
    first = tmp_path / "first"
    train("ppo", 256, short_config, first, eval_episodes=1, evaluations=1, progress_bar=False, tensorboard=False,
          checkpoints=2, overrides=small)
    ckpt = sorted((first / "checkpoints").glob("ppo_*_steps.zip"))[-1]
    vn_ckpt, run_ckpt = model_files(ckpt)
    assert vn_ckpt is not None and vn_ckpt.name == ckpt.name.replace("ppo_", "ppo_vecnormalize_").replace(".zip", ".pkl")
    assert run_ckpt == first / "run.json"
    assert model_files(first / "model.zip") == (first / "vecnormalize.pkl", first / "run.json")
    # The checkpoint's predictor applies the checkpoint's own statistics.
    vn = VecNormalize.load(str(vn_ckpt), FinStabVecEnv(2, short_config))
    vn.training = False
    env = FinStabVecEnv(2, short_config)
    env.seed(3)
    obs = env.reset()
    want, _ = PPO.load(ckpt, device="cpu").predict(vn.normalize_obs(obs), deterministic=True)
    np.testing.assert_array_equal(predictor(str(ckpt), short_config, num_envs=2)(obs), want)
    assert policy_config(str(ckpt), short_config) == short_config  # no sensors in that run

    second = tmp_path / "second"
    info = train("ppo", 256, short_config, second, eval_episodes=1, evaluations=1, progress_bar=False,
                 tensorboard=False, checkpoints=0, overrides={**small, "learning_rate": 0.0},
                 trained_agent=first / "model.zip")
    assert info["trained_agent"] == str(first / "model.zip")
    a = PPO.load(first / "model.zip", device="cpu").policy.state_dict()
    b = PPO.load(second / "model.zip", device="cpu").policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    before = VecNormalize.load(str(first / "vecnormalize.pkl"), FinStabVecEnv(2, short_config)).obs_rms.count
    after = VecNormalize.load(str(second / "vecnormalize.pkl"), FinStabVecEnv(2, short_config)).obs_rms.count
    assert after >= before + 256
    # Bad sources are refused by name.
    with pytest.raises(ValueError, match="trained_agent: .*missing.zip: no such file"):
        train("ppo", 64, short_config, tmp_path / "x", trained_agent=tmp_path / "missing.zip")
    assert not (tmp_path / "x").exists()  # refused before anything is written
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    (lonely / "model.zip").write_bytes((first / "model.zip").read_bytes())
    with pytest.raises(ValueError, match="trained_agent: no VecNormalize statistics"):
        train("ppo", 64, short_config, tmp_path / "y", trained_agent=lonely / "model.zip")
    with pytest.raises(SystemExit) as exit_:  # refused up front, with the usage line
        main(["train", "--algo", "sac", "--timesteps", "64", "--config", short_config, "--out",
              str(tmp_path / "z"), "--no-progress", "-i", str(first / "model.zip")])
    assert exit_.value.code == 2 and not (tmp_path / "z").exists()


@pytest.mark.slow
def test_imitate_fits_mpc_by_dagger_into_a_model_that_evaluates(tmp_path) -> None:
    """``imitate``: round 0 records mpc's own episodes, round 1 the fitted policy's, labelled
    by mpc; the fit lowers the squared error; the result loads as a PPO model whose sensors
    come from its run.json; a config with neither the wave preview nor a history is refused
    by name."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab.policies import predictor
    from finstab.rl.imitate import imitate
    from finstab.sb3 import FinStabVecEnv

    cfg = tmp_path / "preview.toml"
    cfg.write_text(SHORT.replace('warmup_s = 5.0\n', 'warmup_s = 2.0\nepisode_s = 12.0\n', 1).replace(
        'episode_s = 20.0\n', '', 1) + "[observation]\nwave_preview_s = 2.0\n")
    out = tmp_path / "bc"
    assert main(["imitate", "--config", str(cfg), "--out", str(out), "--episodes", "2", "--rounds", "2",
                 "--horizon-s", "1", "--epochs", "8", "--hidden", "32", "32"]) == 0
    run = json.loads((out / "run.json").read_text())
    r0, r1 = run["rounds"]
    assert (r0["driver"], r1["driver"]) == ("mpc", "policy")
    assert r0["samples"] == 2 * 120 and r1["samples"] == 4 * 120  # 12 s of 0.1 s steps, aggregated
    assert r0["loss_last"] < r0["loss_first"] and r1["loss_last"] < r1["loss_first"]
    assert 0 < r0["roll_reduction_mean"] <= 1
    # Loads like a trained PPO model, its preview restored from run.json onto a plain config.
    predict = predictor(str(out / "model.zip"), "train", num_envs=2)
    env = FinStabVecEnv(2, run["config"])
    env.seed(4)
    obs = env.reset()
    assert obs.shape == (2, 11 + 5)  # the preview: 0, 0.5, ... 2 s
    vn = VecNormalize.load(str(out / "vecnormalize.pkl"), FinStabVecEnv(2, run["config"]))
    vn.training = False
    want, _ = PPO.load(out / "model.zip", device="cpu").predict(vn.normalize_obs(obs), deterministic=True)
    np.testing.assert_array_equal(predict(obs), want)
    # Neither the preview nor a memory: refused, naming both keys; a memory alone will do.
    assert main(["imitate", "--config", "train", "--out", str(tmp_path / "no"), "--episodes", "1"]) == 2
    with pytest.raises(ValueError, match="wave_preview_s and observation.history_steps"):
        imitate("train", tmp_path / "no")
    assert not (tmp_path / "no").exists()
    hist = tmp_path / "history.toml"
    hist.write_text(cfg.read_text().replace("wave_preview_s = 2.0", "history_steps = 3"))
    info = imitate(hist, tmp_path / "hist", episodes=1, rounds=1, expert="mpc-wave", expert_options={"horizon_s": 1.0},
                   epochs=2, hidden=(8,), verbose=0)
    assert info["rounds"][0]["samples"] == 120 and info["rounds"][0]["driver"] == "mpc-wave"
    assert info["expert"] == "mpc-wave" and info["expert_options"]["uncertainty_preview"] == 0
    with pytest.raises(ValueError, match="expert"):
        imitate(hist, tmp_path / "bad", expert="pid")
    with pytest.raises(ValueError, match="expert_options: uncertainty_preview"):
        imitate(hist, tmp_path / "bad", expert_options={"uncertainty_preview": 0})
    assert PPO.load(tmp_path / "hist" / "model.zip", device="cpu").observation_space.shape == (11 * 4,)
    # mpc-observer teaches a policy with memory alone; in round 1 it labels the states the
    # policy drives to, told what the policy sent.
    info = imitate(hist, tmp_path / "observer", episodes=1, rounds=2, expert="mpc-observer",
                   expert_options={"modes": 16}, epochs=2, hidden=(8,), verbose=0)
    assert [r["driver"] for r in info["rounds"]] == ["mpc-observer", "policy"]
    assert info["expert"] == "mpc-observer" and info["expert_options"] == {"modes": 16}
    with pytest.raises(ValueError, match="modes"):
        imitate(hist, tmp_path / "bad", expert="mpc-observer", expert_options={"modes": 0})


@pytest.mark.slow
def test_forecast_fold_turns_a_preview_policy_into_one_over_the_history(tmp_path) -> None:
    """``python -m finstab.experiments.forecast_fold``: a ridge forecast of the wave preview from the
    history, folded into a preview policy's first layers, gives a PPO model over the history
    alone that acts as forecast-then-preview-policy (the script checks that itself before it
    saves) and loads like a trained model, its sensors from run.json."""
    import subprocess
    import sys

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from finstab._config import base_config
    from finstab.policies import predictor
    from finstab.sb3 import FinStabVecEnv

    from finstab.experiments import CONFIGS

    cfg = base_config(str(CONFIGS / "preview5.toml"))
    src = tmp_path / "src"
    src.mkdir()
    venv = VecNormalize(FinStabVecEnv(2, cfg), gamma=0.98)
    venv.reset()
    for _ in range(50):  # statistics that are not the identity
        venv.step(np.random.default_rng(0).uniform(-1, 1, (2, 2)).astype(np.float32))
    PPO("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs={"net_arch": {"pi": [16], "vf": [16]}}).save(
        src / "model.zip")
    venv.save(str(src / "vecnormalize.pkl"))
    out = tmp_path / "fold"
    res = subprocess.run([sys.executable, "-m", "finstab.experiments.forecast_fold", str(src), str(out), "--history", "2",
                          "--envs", "2", "--rounds", "2"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "round 1" in res.stdout and "rms error of the forecast" in res.stdout
    run = json.loads((out / "run.json").read_text())
    assert run["fold_error"] < 1e-4 and run["config"]["observation"]["history_steps"] == 2
    assert run["config"]["observation"]["wave_preview_s"] == 0.0
    predict = predictor(str(out / "model.zip"), "train", num_envs=2)
    env = FinStabVecEnv(2, run["config"])
    obs = env.reset()
    assert obs.shape == (2, 11 * 3)
    assert predict(obs).shape == (2, 2)
    # A source that was not trained on the preview is refused.
    bad = tmp_path / "bad"
    bad.mkdir()
    plain = VecNormalize(FinStabVecEnv(1, "train"))
    PPO("MlpPolicy", plain, device="cpu").save(bad / "model.zip")
    plain.save(str(bad / "vecnormalize.pkl"))
    res = subprocess.run([sys.executable, "-m", "finstab.experiments.forecast_fold", str(bad), str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode != 0 and "preview5.toml" in res.stderr
