"""The Python package imports, the configuration helpers reach the Rust core, and each extra
of pyproject.toml brings what the commands documented with it import."""

import json
import re
from pathlib import Path

import pytest

import finstab
from conftest import requirements_module, run_with_only_extras
from finstab import _core

ROOT = Path(__file__).resolve().parents[1]


def test_version_matches_the_core() -> None:
    assert finstab.__version__ == _core.__version__
    assert finstab.__version__.count(".") == 2


def test_presets_and_default_config() -> None:
    names = finstab.presets()
    assert names[0] == "realistic"
    assert {"paper", "train", "ss3", "ss6"} <= set(names)
    cfg = finstab.default_config()
    assert cfg["preset"] == "realistic"
    assert cfg["waves"]["components"] == 64
    paper = finstab.default_config("paper")
    assert paper["fins"]["max_rate_deg_s"] == "unlimited"


def test_resolve_config_names_the_bad_field() -> None:
    with pytest.raises(ValueError, match=r"waves\.hs"):
        finstab.resolve_config({"waves": {"hs": 1.0}})
    with pytest.raises(ValueError, match=r"sim\.dt_s"):
        finstab.resolve_config({"sim": {"dt_s": -1.0}})
    with pytest.raises(ValueError, match="unknown preset"):
        finstab.resolve_config({"preset": "stormy"})
    full = finstab.resolve_config({"preset": "paper", "ship": {"speed_kn": [9, 18]}})
    assert full["ship"]["speed_kn"] == [9.0, 18.0]


def test_load_config_reads_toml_and_json(tmp_path) -> None:
    t = tmp_path / "c.toml"
    t.write_text('preset = "ss4"\n[ship]\nspeed_kn = 15\n')
    cfg = finstab.load_config(str(t))
    assert cfg["waves"]["sea_state"] == 4 and cfg["ship"]["speed_kn"] == 15.0
    j = tmp_path / "c.json"
    j.write_text(json.dumps({"fins": {"max_angle_deg": 25}}))
    assert finstab.load_config(str(j))["fins"]["max_angle_deg"] == 25.0
    with pytest.raises(ValueError, match="cannot read"):
        finstab.load_config(str(tmp_path / "missing.toml"))




def test_console_script() -> None:
    """`pip install` puts a `finstab` command on the PATH, the same CLI as `python -m finstab`."""
    import shutil
    import subprocess

    import finstab

    exe = shutil.which("finstab")
    assert exe is not None, "the finstab console script is not installed"
    out = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == f"finstab {finstab.__version__}"
    out = subprocess.run([exe, "train", "--help"], capture_output=True, text=True, timeout=120, check=True)
    assert "--algo" in out.stdout


def _extras() -> dict[str, set[str]]:
    """pyproject.toml's extras: the distribution names each one requires, its references to
    finstab's own extras expanded (scripts/requirements.py)."""
    pytest.importorskip("tomllib")
    from packaging.requirements import Requirement

    module = requirements_module()
    return {k: {re.sub(r"[-_.]+", "-", Requirement(r).name).lower() for r in module.requirements(k)}
            for k in module.extras}


def test_the_test_venvs_install_every_extra() -> None:
    """`dev` (the users' test venv) installs what every extra but `rllib` does, and no Ray
    (whose Gymnasium pin would decide what the suite runs on); `dev-rllib` (the RLlib venv)
    what `rllib` does: so that the suite can run each extra's commands."""
    extras = _extras()
    for name, reqs in extras.items():
        if name in ("rllib", "dev-rllib"):
            continue
        assert reqs <= extras["dev"], f"dev lacks {sorted(reqs - extras['dev'])} of the {name} extra"
    assert "ray" not in extras["dev"]
    assert extras["rllib"] <= extras["dev-rllib"]


def _block(page: str, needle: str) -> str:
    """The Python code block of docs/PAGE that contains ``needle``."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / page).read_text(), flags=re.S)
    (code,) = [b for b in blocks if needle in b]
    return code


def test_the_plot_extra_runs_the_readme_demo(tmp_path) -> None:
    """The README's set-up, `pip install ".[plot]" && python -m finstab demo`: with the plot
    extra alone the demo writes its figure; with no extra (which shows that the restriction
    holds) it prints its table and names the extra the figure needs."""
    args = ["demo", "--episodes", "1", "--no-bound", "--png"]
    bare = run_with_only_extras([], [*args, "bare.png"], cwd=tmp_path)
    assert bare.returncode == 0, bare.stderr
    assert "finstab[plot]" in bare.stdout + bare.stderr and not (tmp_path / "bare.png").exists()
    plot = run_with_only_extras(["plot"], [*args, "demo.png"], cwd=tmp_path)
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "demo.png").stat().st_size > 10_000


def test_the_remote_extra_runs_the_manuals_dm_env_client(tmp_path) -> None:
    """docs/serving.md: `pip install 'finstab[remote]'` brings what its dm_env client imports."""
    run = run_with_only_extras(["remote"], code=_block("serving.md", "dm_env_adaptor.DmEnvAdaptor("), cwd=tmp_path)
    assert run.returncode == 0, run.stderr


@pytest.mark.slow
def test_the_video_extra_records_the_manuals_video(tmp_path) -> None:
    """docs/pictures.md: `pip install ".[video]"` is what RecordVideo needs."""
    run = run_with_only_extras(["video"], code=_block("pictures.md", "RecordVideo"), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "videos" / "rl-video-episode-0.mp4").stat().st_size > 1000


@pytest.mark.slow
def test_the_sb3_extra_trains(tmp_path) -> None:
    """docs/getting-started.md: `pip install ".[sb3]"` is what `finstab train` needs."""
    (tmp_path / "short.toml").write_text('preset = "train"\n[sim]\nepisode_s = 20.0\nwarmup_s = 5.0\n')
    run = run_with_only_extras(["sb3"], ["train", "--algo", "ppo", "--timesteps", "1024", "--config", "short.toml",
                                         "--eval-episodes", "2", "--out", "run", "--no-progress",
                                         "--hyperparams", "n_envs=4", "n_steps=256", "batch_size=256"], cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "run" / "model.zip").is_file()


@pytest.mark.slow
def test_the_offline_extra_builds_a_dataset_learns_from_it_and_evaluates(tmp_path) -> None:
    """docs/offline.md: `pip install ".[offline]"` is what `finstab dataset`, `finstab offline`
    and `finstab evaluate` of the learned policy need."""
    (tmp_path / "short.toml").write_text('preset = "train"\n[sim]\nepisode_s = 10.0\nwarmup_s = 2.0\n')
    code = """
from finstab.__main__ import main
assert main(["dataset", "--policy", "rbf-coop", "--config", "short.toml", "--episodes", "4", "--out", "ds"]) == 0
assert main(["offline", "--dataset", "finstab/rbf-coop-v0", "--datasets-root", "ds", "--algo", "bc",
             "--steps", "100", "--out", "bc"]) == 0
assert main(["evaluate", "--policy", "bc/policy.d3", "--config", "short.toml", "--grid", "default",
             "--episodes", "1", "--no-bound", "--out", "eval"]) == 0
"""
    run = run_with_only_extras(["offline"], code=code, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "bc/policy.d3" in (tmp_path / "eval" / "evaluation.md").read_text()
