"""The command line: the demo (the README's first command) and the paper reproduction."""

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
