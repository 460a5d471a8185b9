"""The command line: the demo (the README's first command), the paper reproduction, and every
user mistake refused up front in one line naming the argument, exit status 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from finstab.__main__ import main


def test_demo_prints_the_table_and_writes_the_plot(tmp_path, capsys) -> None:
    png = tmp_path / "demo.png"
    assert main(["demo", "--episodes", "2", "--png", str(png)]) == 0
    out = capsys.readouterr().out
    for word in ("rbf-coop", "pid", "passive", "bound", "roll reduction", "violations", "gap closed"):
        assert word in out
    assert png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_is_the_default_command(capsys) -> None:
    assert main(["--episodes", "1", "--png", "none", "--no-bound"]) == 0
    out = capsys.readouterr().out
    assert "rbf-coop" in out and "bound" not in out


@pytest.mark.slow
def test_reproduce_quick_writes_every_figure_and_table(tmp_path, capsys) -> None:
    out = tmp_path / "paper"
    assert main(["reproduce", "--quick", "--out", str(out)]) == 0
    for name in (
        "fig3_avoiding_fin.png",
        "fig4_speeds.png",
        "fig4_realistic.png",
        "fig5_modes.png",
        "fig6_efficiency.png",
    ):
        assert (out / name).stat().st_size > 10_000, name
    for name in ("table1_start", "table2_after"):
        assert (out / f"{name}.md").read_text().count("|") > 20
        rows = (out / f"{name}.csv").read_text().splitlines()
        assert rows[0].startswith("speed_kn,bound_deg,mode") and len(rows) == 1 + 2 * 2 * 2
    summary = (out / "summary.md").read_text()
    assert "Fig. 4" in summary and "99." in summary
    assert Path(out / "results.json").exists()


# --- mistakes: one line naming the argument, exit status 2, no traceback ----------------------


@pytest.fixture(scope="module")
def wrong(tmp_path_factory) -> Path:
    """Inputs a user gets wrong: a file and a directory where the other is expected, configs
    with a bad key and bad TOML, zips that are no SB3 model, run directories that are no run."""
    import json
    import zipfile

    import numpy as np

    d = tmp_path_factory.mktemp("wrong")
    (d / "afile").write_text("x")
    (d / "adir").mkdir()
    (d / "bad_key.toml").write_text("[sim]\nbogus = 1\n")
    (d / "hist.toml").write_text("preset = \"train\"\n[observation]\nhistory_steps = 4\n")
    (d / "broken.toml").write_text("[sim\n")
    (d / "corrupt.zip").write_bytes(b"not a zip")
    (d / "badtoken").write_text("jeton-sécurisé-0123456789\n")  # not ASCII: gRPC metadata cannot carry it
    with zipfile.ZipFile(d / "nodata.zip", "w") as z:
        z.writestr("policy.pth", b"")
    (d / "lonely").mkdir()  # a model zip (as far as a look inside goes) without its VecNormalize statistics
    with zipfile.ZipFile(d / "lonely" / "model.zip", "w") as z:
        z.writestr("data", "{}")
    (d / "sac").mkdir()  # a SAC run's model
    (d / "sac" / "model.zip").write_bytes((d / "lonely" / "model.zip").read_bytes())
    (d / "sac" / "run.json").write_text(json.dumps({"algo": "sac"}))
    (d / "sac" / "vecnormalize.pkl").write_bytes(b"")
    (d / "badjson").mkdir()
    (d / "badjson" / "run.json").write_text("{")
    (d / "badjson" / "evaluations.npz").write_bytes(b"x")
    run = {"algo": "ppo", "config": {"constraint": {"mode": "project"}}, "wall_s": 1.0, "timesteps": 8}
    (d / "badnpz").mkdir()
    (d / "badnpz" / "run.json").write_text(json.dumps(run))
    (d / "badnpz" / "evaluations.npz").write_bytes(b"PK\x03\x04 truncated")
    (d / "run").mkdir()  # a finished run, as far as curves reads it
    (d / "run" / "run.json").write_text(json.dumps(run))
    np.savez(d / "run" / "evaluations.npz", timesteps=np.array([4, 8]), results=np.zeros((2, 3)))
    (d / "oldrun").mkdir()  # a run whose configuration has a key this version does not know
    (d / "oldrun" / "run.json").write_text(json.dumps({**run, "config": {**run["config"], "sim": {"bogus": 1}}}))
    np.savez(d / "oldrun" / "evaluations.npz", timesteps=np.array([4, 8]), results=np.zeros((2, 3)))
    (d / "run" / "model.zip").write_bytes((d / "lonely" / "model.zip").read_bytes())
    return d


TRAIN = ["train", "--algo", "ppo", "--out", "{d}/out"]
IMITATE = ["imitate", "--config", "train", "--out", "{d}/out"]
MISTAKES = [
    # serve: argparse's checks, then the server's own (each naming its flag or file)
    (["serve", "--max-envs", "-5"], "argument --max-envs: -5 is not a non-negative integer"),
    (["serve", "--max-streams", "x"], "argument --max-streams: 'x' is not an integer"),
    (["serve", "--max-envs", str(2**70)], "argument --max-envs: 1180591620717411303424 is above the maximum"),
    (["serve", "--max-envs", "0"], "--max-envs: 0 is outside the valid range [1, 1048576]"),
    (["serve", "--max-streams", "0"], "--max-streams: 0 is outside the valid range [1, 65536]"),
    (["serve", "--idle-timeout-s", "nan"], "argument --idle-timeout-s: nan is not a finite number"),
    (["serve", "--build-timeout-s", "0"], "--build-timeout-s: 0 is outside the valid range (0, 1e6] s"),
    (["serve", "--address", "nowhere"], "--address: \"nowhere\" is not HOST:PORT"),
    (["serve", "--token-file", "{d}/badtoken"], "--token-file: {d}/badtoken: character 'é' at byte 7 is not printable ASCII"),
    (["serve", "--token-file", "{d}/missing"], "--token-file {d}/missing: No such file"),
    (["serve", "--tls-cert", "{d}/afile", "--tls-key", "{d}/afile"], "--tls-cert: {d}/afile: no certificate in it"),
    (["serve", "--tls-cert", "{d}/afile"], "--tls-cert: --tls-cert and --tls-key go together"),
    # demo (also the default command)
    (["--episodes", "0"], "argument --episodes: 0 is not a positive integer"),
    (["demo", "--episodes", "-5"], "argument --episodes: -5 is not a positive integer"),
    (["demo", "--episodes", "two"], "argument --episodes: 'two' is not an integer"),
    (["demo", "--episodes", "2000000"], "argument --episodes: 2000000 is above the maximum, 1048576"),
    (["demo", "--seed", "-1"], "argument --seed: -1 is not a non-negative integer"),
    (["demo", "--seed", str(2**64 - 2)], "--seed: 18446744073709551614 is too large"),
    (["demo", "--config", "nosuch"], "--config: 'nosuch' is neither a preset"),
    (["demo", "--config", "{d}/missing.toml"], "--config: cannot read config file `{d}/missing.toml`: No such file"),
    (["demo", "--config", "{d}/adir"], "--config: cannot read config file `{d}/adir`: not a regular file"),
    (["demo", "--config", "{d}/bad_key.toml"], "--config: {d}/bad_key.toml: unknown config key `sim.bogus`"),
    (["demo", "--config", "{d}/broken.toml"], "--config: {d}/broken.toml: invalid TOML"),
    (["demo", "--png", "{d}/adir"], "--png: {d}/adir is a directory, not a file"),
    (["demo", "--png", "{d}/afile/demo.png"], "--png: cannot create {d}/afile/demo.png: {d}/afile is not a directory"),
    (["demo", "--png", "{d}/demo.txt"], "--png: {d}/demo.txt: the file name must end in one of"),
    # reproduce, bench
    (["reproduce", "--out", "{d}/afile"], "--out: {d}/afile exists and is not a directory"),
    (["reproduce", "--out", "{d}/afile/paper"], "--out: cannot create {d}/afile/paper: {d}/afile is not a directory"),
    (["reproduce", "--seed", "-1"], "argument --seed: -1 is not a non-negative integer"),
    (["bench", "--json", "{d}/adir"], "--json: {d}/adir is a directory, not a file"),
    (["bench", "--repeats", "2"], "--repeats: only with --signals"),
    (["bench", "--signals", "--quick"], "--quick: not with --signals"),
    (["bench", "--signals", "--repeats", "0"], "argument --repeats: 0 is not a positive integer"),
    # train
    (["train", "--algo", "dqn", "--out", "x"], "argument --algo: invalid choice: 'dqn'"),
    (TRAIN + ["--timesteps", "0"], "argument --timesteps: 0 is not a positive integer"),
    (TRAIN + ["--eval-episodes", "0"], "argument --eval-episodes: 0 is not a positive integer"),
    (TRAIN + ["--seed", str(2**32)], "--seed: 4294967296 is too large: SB3 takes seeds below 2**32"),
    (["train", "--algo", "ppo", "--out", "{d}/afile"], "--out: {d}/afile exists and is not a directory"),
    (TRAIN + ["--config", "{d}/bad_key.toml"], "--config: {d}/bad_key.toml: unknown config key `sim.bogus`"),
    (TRAIN + ["--hyperparams", "n_envs"], "--hyperparams: 'n_envs' is not KEY=VALUE"),
    (TRAIN + ["--hyperparams", "n_envs=[4"], "--hyperparams: 'n_envs=[4': the value is not YAML"),
    (TRAIN + ["--hyperparams", "learning_rat=1.0e-3"], "--hyperparams: 'learning_rat' is not a hyperparameter of ppo"),
    (TRAIN + ["--hyperparams", "learning_starts=10"], "--hyperparams: 'learning_starts' is not a hyperparameter of ppo"),
    (TRAIN + ["--hyperparams", "n_envs=0"], "--hyperparams: n_envs: 0 is not a positive integer"),
    (TRAIN + ["--hyperparams", "learning_rate=3e-4"], "--hyperparams: learning_rate: '3e-4' is not a finite number (YAML"),
    (TRAIN + ["--hyperparams", "learning_rate=.nan"], "--hyperparams: learning_rate: nan is not a finite number"),
    (TRAIN + ["--hyperparams", "clip_range=lin_x"], "--hyperparams: clip_range 'lin_x': 'lin_' must be followed by"),
    (TRAIN + ["--hyperparams", "normalize=3"], "--hyperparams: normalize: 3 is not a boolean"),
    (TRAIN + ["--hyperparams", "policy_kwargs=dict(net_arch=[64"], "--hyperparams: policy_kwargs 'dict(net_arch=[64' is not"),
    (["train", "--algo", "td3", "--out", "x", "--hyperparams", "noise_type=ou"], "--hyperparams: noise_type 'ou' is not"),
    (TRAIN + ["-i", "{d}/x.zip"], "-i/--trained-agent: {d}/x.zip: no such file"),
    (TRAIN + ["--trained-agent", "{d}/corrupt.zip"], "-i/--trained-agent: {d}/corrupt.zip: not a valid SB3 model zip"),
    (TRAIN + ["-i", "{d}/nodata.zip"], "-i/--trained-agent: {d}/nodata.zip: not a valid SB3 model zip (no 'data'"),
    (TRAIN + ["-i", "{d}/adir"], "-i/--trained-agent: {d}/adir is not a saved model (.zip)"),
    (TRAIN + ["-i", "{d}/lonely/model.zip"], "-i/--trained-agent: no VecNormalize statistics for {d}/lonely/model.zip"),
    (TRAIN + ["-i", "{d}/sac/model.zip"], "-i/--trained-agent: {d}/sac/model.zip is a sac model, not ppo"),
    (TRAIN + ["--num-env-runners", "2"], "--num-env-runners: only with --backend rllib"),
    (TRAIN + ["--backend", "rllib", "-i", "{d}/x.zip"], "-i/--trained-agent: only with --backend sb3"),
    (TRAIN + ["--backend", "rllib", "--torch-threads", "2"], "--torch-threads: only with --backend sb3"),
    (TRAIN + ["--torch-threads", "0"], "argument --torch-threads: 0 is not a positive"),
    (["train", "--algo", "td3", "--backend", "rllib", "--out", "x"], "--algo: 'td3' is not offered by the rllib backend"),
    (TRAIN + ["--backend", "rllib", "--num-env-runners", "-1"], "argument --num-env-runners: -1 is not a non-negative"),
    (TRAIN + ["--backend", "rllib", "--envs-per-runner", "0"], "argument --envs-per-runner: 0 is not a positive integer"),
    # imitate
    (IMITATE + ["--episodes", "0"], "argument --episodes: 0 is not a positive integer"),
    (IMITATE + ["--rounds", "0"], "argument --rounds: 0 is not a positive integer"),
    (IMITATE + ["--epochs", "-1"], "argument --epochs: -1 is not a positive integer"),
    (IMITATE + ["--hidden", "64", "0"], "argument --hidden: 0 is not a positive integer"),
    (IMITATE + ["--episode-s", "nan"], "argument --episode-s: nan is not a finite number"),
    (IMITATE + ["--episode-s", "-1"], "argument --episode-s: -1 is not a positive number"),
    (IMITATE + ["--episode-s", "1e9"], "--episode-s: sim.episode_s: 1000000000 is outside the valid range"),
    (IMITATE + ["--horizon-s", "inf"], "argument --horizon-s: inf is not a finite number"),
    (IMITATE + ["--horizon-s", "100"], "--horizon-s: gains.horizon_s: 100 is out of range"),
    (IMITATE + ["--seed", str(2**32)], "--seed: 4294967296 is too large"),
    (IMITATE + ["--expert-options", "[1]"], "argument --expert-options: '[1]' is not a JSON object"),
    (IMITATE + ["--expert-options", "{{x"], "argument --expert-options: '{{x' is not JSON"),
    (["imitate", "--config", "{d}/hist.toml", "--out", "x", "--expert", "mpc-observer", "--expert-options",
      '{{"measurement_noise_factor": 1000}}'], "--expert-options: gains.measurement_noise_factor: 1000 is out of range"),
    (["imitate", "--config", "{d}/hist.toml", "--out", "x", "--expert-options", '{{"bogus": 1}}'],
     "--expert-options: gains: unknown key \"bogus\""),
    (["imitate", "--config", "{d}/hist.toml", "--out", "x", "--expert-options", '{{"uncertainty_preview": 1}}'],
     "--expert-options: uncertainty_preview is set by expert"),
    (["imitate", "--config", "{d}/hist.toml", "--out", "x", "--expert-options", '{{"horizon_s": "a"}}'],
     "--expert-options: gains.horizon_s: expected a number or None, got str"),
    (["imitate", "--config", "{d}/hist.toml", "--out", "x", "--expert-options", '{{"replan_steps": 2.5}}'],
     "--expert-options: gains.replan_steps: 2.5 is out of range (valid: an integer in 1–100)"),
    (["imitate", "--config", "{d}/hist.toml", "--out", "x", "--expert", "mpc-observer", "--expert-options",
      '{{"modes": -1}}'], "--expert-options: gains.modes: -1 is out of range (valid: an integer in 1–256)"),
    (["imitate", "--config", "{d}/hist.toml", "--out", "x", "--horizon-s", "2", "--expert-options",
      '{{"horizon_s": 3}}'], "--horizon-s: also given as horizon_s in --expert-options"),
    (IMITATE + ["--expert", "pid"], "argument --expert: invalid choice: 'pid'"),
    (["imitate", "--config", "train", "--out", "{d}/afile"], "--out: {d}/afile exists and is not a directory"),
    (["imitate", "--config", "{d}/missing.toml", "--out", "x"], "--config: cannot read config file"),
    (IMITATE, "--config: observation.wave_preview_s and observation.history_steps are both 0"),  # found by imitate()
    # evaluate
    (["evaluate", "--episodes", "0"], "argument --episodes: 0 is not a positive integer"),
    (["evaluate", "--episodes", "100000"], "--episodes: 100000 episodes per condition make 4800000 envs, above the maximum"),
    (["evaluate", "--seed", "-1"], "argument --seed: -1 is not a non-negative integer"),
    (["evaluate", "--out", "{d}/afile"], "--out: {d}/afile exists and is not a directory"),
    (["evaluate", "--config", "{d}/bad_key.toml"], "--config: {d}/bad_key.toml: unknown config key `sim.bogus`"),
    (["evaluate", "--grid", "all"], "argument --grid: invalid choice: 'all'"),
    (["evaluate", "--policy", "rbf-coop", "{d}/x.zip"], "--policy: {d}/x.zip: no such file"),
    (["evaluate", "--policy", "{d}/corrupt.zip"], "--policy: {d}/corrupt.zip: not a valid SB3 model zip"),
    (["evaluate", "--policy", "{d}/adir.zip"], "--policy: {d}/adir.zip: no such file"),
    (["evaluate", "--policy", "rbf_coop"], "--policy: 'rbf_coop' is neither one of rbf-coop"),
    (["evaluate", "--policy", "{d}/run"], "an RLlib policy directory (OUT/policy of `train --backend rllib`); did you "
                                          "mean {d}/run/model.zip?"),
    # plot
    (["plot", "--out", "{d}/adir"], "--out: {d}/adir is a directory, not a file"),
    (["plot", "--out", "{d}/episode.txt"], "--out: {d}/episode.txt: the file name must end in one of"),
    (["plot", "--window", "50", "10"], "--window: T0 50 is not below T1 10"),
    (["plot", "--window", "nan", "10"], "argument --window: nan is not a finite number"),
    (["plot", "--seed", "-3"], "argument --seed: -3 is not a non-negative integer"),
    (["plot", "--policy", "{d}/x.zip"], "--policy: {d}/x.zip: no such file"),
    (["plot", "--constraint", "shield"], "argument --constraint: invalid choice: 'shield'"),
    # curves
    (["curves", "{d}/missing"], "RUN_DIR: {d}/missing: no such directory"),
    (["curves", "{d}/afile"], "RUN_DIR: {d}/afile: not a directory"),
    (["curves", "{d}/adir"], "RUN_DIR: {d}/adir: no evaluations.npz and run.json (not a finished `train` run)"),
    (["curves", "{d}/run", "{d}/badjson"], "RUN_DIR: {d}/badjson/run.json: not a readable run record"),
    (["curves", "{d}/badnpz"], "RUN_DIR: {d}/badnpz/evaluations.npz: not a readable evaluations file"),
    (["curves", "{d}/oldrun"], "RUN_DIR: {d}/oldrun/run.json: its config: unknown config key `sim.bogus`"),
    (["curves", "{d}/run", "--out", "{d}/adir"], "--out: {d}/adir is a directory, not a file"),
    (["curves", "{d}/run", "--references", "pid", "lqr"], "argument --references: invalid choice: 'lqr'"),
]


def _error_lines(err: str) -> list[str]:
    """stderr without argparse's usage block (``usage: ...`` and its indented continuation)."""
    lines, in_usage = [], False
    for line in err.splitlines():
        if line.startswith("usage:"):
            in_usage = True
        elif not (in_usage and line.startswith(" ")):
            in_usage = False
            lines.append(line)
    return lines


@pytest.mark.parametrize("argv, message", MISTAKES, ids=[" ".join(a) for a, _ in MISTAKES])
def test_a_mistake_is_one_line_naming_the_argument_with_status_2(argv, message, wrong, capsys) -> None:
    """Every mistake is refused up front (before any episode runs or anything is written):
    exit status 2, one line on stderr (after argparse's usage line where argparse gives one)
    that names the argument as typed and the cause, no traceback."""
    if argv[0] == "train":
        pytest.importorskip("yaml")
    if any(a.endswith(".txt") for a in argv):
        pytest.importorskip("matplotlib")  # the image formats come from matplotlib
    argv = [a.format(d=wrong) for a in argv]
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    captured = capsys.readouterr()
    assert code == 2, captured
    assert "Traceback" not in captured.err
    lines = _error_lines(captured.err)
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"finstab {argv[0] if not argv[0].startswith('-') else ''}".rstrip()), lines[0]
    assert message.format(d=wrong) in lines[0]
    assert not (wrong / "out").exists()


def test_a_mistake_exits_2_from_the_shell(wrong) -> None:
    """The same through ``python -m finstab``: exit status 2, the usage and one error line."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "finstab", "evaluate", "--policy", str(wrong / "x.zip")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert _error_lines(r.stderr) == [f"finstab evaluate: error: --policy: {wrong / 'x.zip'}: no such file"]


def test_help_describes_every_command_in_plain_text(capsys) -> None:
    """`finstab --help` names every subcommand in its description, without the
    reStructuredText markup of the module docstring it is made from."""
    from finstab.__main__ import build_parser

    parser = build_parser()
    with pytest.raises(SystemExit) as e:
        parser.parse_args(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    commands = next(a for a in parser._actions if a.dest == "cmd").choices
    description = text.split("positional arguments:")[0]
    for name in commands:
        assert f"\n- {name} " in description, name
    assert "``" not in text


def test_each_command_is_one_module_of_the_cli_package() -> None:
    """`finstab.cli.COMMANDS` is the command line: each command a module of its name with its
    help line, its paragraph of `--help` (the docstring), its flags and its run; the parser's
    subcommands are exactly those, and `python -m finstab`'s old names still import."""
    import finstab.__main__ as old
    from finstab.cli import COMMANDS, build_parser

    names = [c.NAME for c in COMMANDS]
    assert len(set(names)) == len(names) and names[0] == "demo"
    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "cmd").choices
    assert list(commands) == names
    for c in COMMANDS:
        assert c.__name__ == f"finstab.cli.{c.NAME}", c.__name__
        assert c.HELP and callable(c.add_arguments) and callable(c.run)
        assert (c.__doc__ or "").startswith(f"``{c.NAME}"), c.NAME
    assert callable(old.main) and callable(old.demo_figure) and callable(old.plot_figure)
