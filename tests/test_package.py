"""The Python package imports, and the configuration helpers reach the Rust core."""

import json

import pytest

import finstab
from finstab import _core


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
