"""``python -m finstab reproduce``: the source paper's experiments regenerated on our model.

Everything runs in the ``paper`` preset (the hull as printed, the SI fin moment, no fin rate
limit, dt = 0.01 s, initial roll 0.2 rad), SS5 beam sea, with the paper's gains, unless said
otherwise. The paper's own numbers are printed beside ours in ``summary.md``.

- Fig. 3: the avoiding fin's angle under modes 1–3 for R = 0.15, 0.25, 0.35, 0.40 m (a fixed
  sphere centre below the front starboard fin's trailing edge; the exact bound and the
  closed form (15) for each R).
- Fig. 4: roll with no fins / the cooperative controller / PID at 9, 12, 15, 18 kn, no
  obstacles; roll reduction after the 20 s warm-up. Also on the ``realistic`` preset.
- Fig. 5: roll under modes 1–3 for α_fmax = 0.5°, 1°, 2°, 3° (12 kn).
- Tables 1 and 2: roll std and efficiency (1 − σ/σ_passive) in 125–126 s (start of the
  avoidance) and 132–133 s (after its end), 8–18 kn × α_fmax 0.5–3°, modes 2 and 3.
- Fig. 6: efficiency against α_fmax, from the tables.
"""

from __future__ import annotations

import copy
import csv
import json
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from finstab import _core, default_config
from finstab.baselines import PassivePolicy, PidPolicy, RbfSmcPolicy

__all__ = ["reproduce"]

T = TypeVar("T")

#: The paper's reported values, for the comparison in summary.md.
PAPER_FIG3_BOUND_DEG = {0.15: 3.8772, 0.25: 5.1697, 0.35: 6.2583, 0.40: 6.8152}
PAPER_FIG4_RR = {9: (0.920, 0.48), 12: (0.933, 0.61), 15: (0.937, 0.67), 18: (0.951, 0.72)}
PAPER_TABLE1_EFF = {  # start of avoidance, 125-126 s, obstacle avoidance control
    8: [94.96, 95.10, 95.18, 95.32, 95.46, 95.53],
    10: [94.06, 94.23, 94.50, 94.91, 95.16, 95.55],
    12: [88.00, 88.91, 89.55, 89.91, 90.63, 91.43],
    14: [87.06, 88.20, 88.98, 89.92, 90.66, 91.69],
    16: [88.68, 90.11, 91.50, 92.75, 93.72, 94.80],
    18: [91.79, 93.03, 94.00, 95.24, 96.28, 97.23],
}
PAPER_TABLE2_EFF = {  # after the avoidance, 132-133 s
    8: [74.81, 74.84, 74.86, 74.91, 74.98, 75.02],
    10: [66.03, 66.61, 66.88, 67.69, 68.14, 69.21],
    12: [79.11, 79.90, 81.28, 82.31, 83.68, 85.02],
    14: [67.27, 68.66, 70.25, 72.72, 74.01, 75.54],
    16: [72.89, 74.73, 76.52, 78.60, 80.43, 82.11],
    18: [79.28, 81.39, 83.07, 85.29, 87.05, 88.68],
}


def _progress(items: Sequence[T], desc: str) -> Iterable[T]:
    try:
        from tqdm import tqdm

        bar: Iterable[T] = tqdm(items, desc=desc, file=sys.stderr, leave=False)
        return bar
    except ImportError:
        print(f"{desc} ({len(items)} runs)", file=sys.stderr)
        return items


def _window_std(r: dict[str, np.ndarray], key: str, a: float, b: float) -> float:
    t = r["time_s"][0]
    m = (t > a) & (t <= b) & r["valid"][0]
    return float(np.std(r[key][0][m]))


def _paper_cfg(speed_kn: float, **changes: Any) -> dict[str, Any]:
    c = default_config("paper")
    c["ship"]["speed_kn"] = float(speed_kn)
    for path, value in changes.items():
        sec, key = path.split("__")
        c[sec][key] = value
    return c


def _encounter_cfg(
    speed_kn: float,
    bound_deg: float | None = None,
    center: list[float] | None = None,
    radius: float = 0.25,
    shield: bool = True,
) -> dict[str, Any]:
    """The paper's encounter (125–132 s, front starboard fin). ``shield=False`` runs it in
    ``penalize`` mode, so that mode 1 really ignores the obstacle (and touches it)."""
    c = _paper_cfg(speed_kn)
    if not shield:
        c["constraint"]["mode"] = "penalize"
    e = copy.deepcopy(c["obstacles"]["schedule"][0])
    e["radius_m"] = radius
    if center is not None:
        e["center_m"] = center
        e["bound_deg"] = None
    elif bound_deg is not None:
        e["bound_deg"] = bound_deg
    c["obstacles"]["schedule"] = [e]
    return c


def _run(make: Callable[[], Any], seed: int = 0) -> dict[str, np.ndarray]:
    return dict(make().rollout(seed=seed))


def reproduce(out: str | Path, quick: bool = False, seed: int = 0) -> dict[str, Any]:
    """Regenerates the paper's figures and tables in ``out``; returns the numbers."""
    from finstab.plots import grid_figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    results: dict[str, Any] = {}
    deg = np.rad2deg

    # ---- Fig. 3: the avoiding fin for four radii around one fixed centre ------------------
    radii = [0.15, 0.40] if quick else [0.15, 0.25, 0.35, 0.40]
    base = json.dumps(_paper_cfg(12.0))
    center = _core.place_sphere(base, np.deg2rad(4.0), 0.30, True, "trailing", 0.5, 0.0)
    fig3 = []
    panels = []
    for r in _progress(radii, "Fig. 3"):
        cfg = _encounter_cfg(12.0, center=center, radius=r, shield=False)
        iv = _core.safe_interval(json.dumps(cfg), center, r)
        assert iv is not None
        cf = _core.paper_closed_form(json.dumps(cfg), center, r)
        lines = []
        for mode, style in (("rbf", "-"), ("avoid", "--"), ("cooperative", ":")):
            tr = _run(lambda: RbfSmcPolicy(1, cfg, mode, gains="paper"), seed)
            t = tr["time_s"][0]
            m = (t >= 115) & (t <= 140)
            lines.append((t[m], deg(tr["fin_angle_rad"][0][m, 0]), f"mode {dict(rbf=1, avoid=2, cooperative=3)[mode]} ({mode})", style))
        hl = [(deg(iv[1]), f"exact α_fmax = {deg(iv[1]):.2f}°", "--")]
        if cf is not None:
            hl.append((deg(cf), f"(15): {deg(cf):.2f}°", ":"))
        panels.append({"title": f"R = {r} m", "lines": lines, "hlines": hl, "spans": [(125, 132)]})
        fig3.append({"radius_m": r, "exact_bound_deg": float(deg(iv[1])), "closed_form_deg": None if cf is None else float(deg(cf)), "paper_deg": PAPER_FIG3_BOUND_DEG.get(r)})
    grid_figure(panels, out / "fig3_avoiding_fin.png", "Fig. 3 — angle of the avoiding (front starboard) fin, paper preset, 12 kn", "fin angle (deg)")
    results["fig3"] = fig3
    results["fig3_center_m"] = [float(x) for x in center]

    # ---- Fig. 4: speeds, no obstacles -------------------------------------------------------
    speeds = [9, 18] if quick else [9, 12, 15, 18]
    for preset in ("paper", "realistic"):
        panels = []
        rows = []
        for kn in _progress(speeds, f"Fig. 4 ({preset})"):
            cfg = default_config(preset)
            cfg["ship"]["speed_kn"] = float(kn)
            cfg["obstacles"]["enabled"] = False
            coop = _run(lambda: RbfSmcPolicy(1, cfg, "cooperative"), seed)
            pid = _run(lambda: PidPolicy(1, cfg), seed)
            t = coop["time_s"][0]
            warm = cfg["sim"]["warmup_s"]
            m = t > warm
            sp = np.std(coop["passive_roll_rad"][0][m])
            rr_c = 1 - np.std(coop["roll_rad"][0][m]) / sp
            rr_p = 1 - np.std(pid["roll_rad"][0][m]) / sp
            rows.append({"speed_kn": kn, "rr_coop": float(rr_c), "rr_pid": float(rr_p), "paper_rr_coop": PAPER_FIG4_RR[kn][0], "paper_rr_pid": PAPER_FIG4_RR[kn][1]})
            panels.append(
                {
                    "title": f"{kn} kn: RR cooperative {rr_c:.1%}, PID {rr_p:.1%}",
                    "lines": [
                        (t, deg(coop["passive_roll_rad"][0]), "no fins (passive twin)", "-"),
                        (t, deg(coop["roll_rad"][0]), "cooperative RBF-SMC", "-"),
                        (t, deg(pid["roll_rad"][0]), "PID", "-"),
                    ],
                }
            )
        name = "fig4_speeds.png" if preset == "paper" else "fig4_realistic.png"
        grid_figure(panels, out / name, f"Fig. 4 — roll at four speeds, {preset} preset, SS5 beam sea", "roll (deg)")
        results[f"fig4_{preset}"] = rows

    # ---- Fig. 5: modes for four bounds --------------------------------------------------------
    bounds5 = [0.5, 3.0] if quick else [0.5, 1.0, 2.0, 3.0]
    panels = []
    fig5 = []
    for b in _progress(bounds5, "Fig. 5"):
        cfg = _encounter_cfg(12.0, bound_deg=b, shield=False)
        lines = []
        row: dict[str, Any] = {"bound_deg": b}
        for mode, style in (("rbf", "-"), ("avoid", "--"), ("cooperative", ":")):
            tr = _run(lambda: RbfSmcPolicy(1, cfg, mode, gains="paper"), seed)
            t = tr["time_s"][0]
            m = (t >= 115) & (t <= 145)
            lines.append((t[m], deg(tr["roll_rad"][0][m]), f"mode {dict(rbf=1, avoid=2, cooperative=3)[mode]} ({mode})", style))
            row[f"max_abs_roll_125_127_deg_{mode}"] = float(np.max(np.abs(deg(tr["roll_rad"][0][(t > 125) & (t <= 127)]))))
            row[f"max_abs_roll_132_134_deg_{mode}"] = float(np.max(np.abs(deg(tr["roll_rad"][0][(t > 132) & (t <= 134)]))))
            row[f"violation_steps_{mode}"] = int((tr["violation_m"][0] > 0).sum())
        panels.append({"title": f"α_fmax = {b}°", "lines": lines, "spans": [(125, 132)]})
        fig5.append(row)
    grid_figure(panels, out / "fig5_modes.png", "Fig. 5 — roll under modes 1–3, paper preset, 12 kn (encounter 125–132 s shaded)", "roll (deg)")
    results["fig5"] = fig5

    # ---- Tables 1 and 2, Fig. 6 -------------------------------------------------------------------
    t_speeds = [8, 18] if quick else [8, 10, 12, 14, 16, 18]
    t_bounds = [0.5, 3.0] if quick else [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    cells = [(kn, b, mode) for kn in t_speeds for b in t_bounds for mode in ("avoid", "cooperative")]
    table: dict[tuple[int, float, str], dict[str, float]] = {}
    for kn, b, mode in _progress(cells, "Tables 1-2"):
        tr = _run(lambda: RbfSmcPolicy(1, _encounter_cfg(float(kn), bound_deg=b), mode, gains="paper"), seed)
        entry = {}
        for label, (a, z) in (("start", (125.0, 126.0)), ("after", (132.0, 133.0))):
            s = _window_std(tr, "roll_rad", a, z)
            sp = _window_std(tr, "passive_roll_rad", a, z)
            entry[f"{label}_std_deg"] = float(np.rad2deg(s))
            entry[f"{label}_eff"] = float(1 - s / sp)
        table[(kn, b, mode)] = entry
    _write_tables(out, table, t_speeds, t_bounds)
    panels = []
    for label, name in (("start", "(a) start of avoidance, 125–126 s"), ("after", "(b) after avoidance, 132–133 s")):
        lines = []
        for kn in t_speeds:
            for mode, style in (("avoid", "-o"), ("cooperative", "--s")):
                y = [100 * table[(kn, b, mode)][f"{label}_eff"] for b in t_bounds]
                lines.append((np.array(t_bounds), np.array(y), f"{kn} kn, {mode}", style))
        panels.append({"title": name, "lines": lines})
    grid_figure(panels, out / "fig6_efficiency.png", "Fig. 6 — efficiency against the avoidance bound, paper preset", "efficiency (%)", xlabel="α_fmax (deg)")
    results["tables"] = {f"{k[0]}kn_{k[1]}deg_{k[2]}": v for k, v in table.items()}

    _write_summary(out, results, quick)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    results["seconds"] = time.perf_counter() - t_start
    return results


def _write_tables(out: Path, table: dict[tuple[int, float, str], dict[str, float]], speeds: list[int], bounds: list[float]) -> None:
    for label, fname, title, paper in (
        ("start", "table1_start", "Table 1 — start of the avoidance (125–126 s)", PAPER_TABLE1_EFF),
        ("after", "table2_after", "Table 2 — after the avoidance (132–133 s)", PAPER_TABLE2_EFF),
    ):
        with open(out / f"{fname}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["speed_kn", "bound_deg", "mode", "roll_std_deg", "efficiency", "paper_efficiency"])
            for kn in speeds:
                for b in bounds:
                    for mode in ("avoid", "cooperative"):
                        e = table[(kn, b, mode)]
                        pe = paper[kn][[0.5, 1.0, 1.5, 2.0, 2.5, 3.0].index(b)] / 100 if kn in paper and mode == "avoid" else ""
                        w.writerow([kn, b, mode, f"{e[label + '_std_deg']:.5f}", f"{e[label + '_eff']:.5f}", pe])
        lines = [f"# {title}", "", "Roll standard deviation (deg) / efficiency 1 − σ/σ_passive in the window; paper preset, paper gains. "
                 "Mode 2 (avoid) is the paper's \"obstacle avoidance control\"; the paper's efficiency is given in brackets.", ""]
        head = "| speed (kn) | mode | " + " | ".join(f"{b}°" for b in bounds) + " |"
        lines += [head, "|" + "---|" * (len(bounds) + 2)]
        for kn in speeds:
            for mode in ("avoid", "cooperative"):
                cells = []
                for b in bounds:
                    e = table[(kn, b, mode)]
                    cell = f"{e[label + '_std_deg']:.4f}° / {100 * e[label + '_eff']:.1f}%"
                    if mode == "avoid" and kn in paper:
                        cell += f" ({paper[kn][[0.5, 1.0, 1.5, 2.0, 2.5, 3.0].index(b)]:.1f}%)"
                    cells.append(cell)
                lines.append(f"| {kn} | {mode} | " + " | ".join(cells) + " |")
        (out / f"{fname}.md").write_text("\n".join(lines) + "\n")


def _write_summary(out: Path, r: dict[str, Any], quick: bool) -> None:
    L = ["# Reproduction of the paper's experiments on the finstab model", ""]
    if quick:
        L += ["(quick mode: a subset of the speeds, radii and bounds)", ""]
    L += ["## Fig. 4 — roll reduction without obstacles (after the 20 s warm-up)", "",
          "| speed (kn) | cooperative RBF, paper preset | paper | PID, paper preset | paper | cooperative RBF, realistic | PID, realistic |",
          "|---|---|---|---|---|---|---|"]
    real = {x["speed_kn"]: x for x in r["fig4_realistic"]}
    for x in r["fig4_paper"]:
        y = real[x["speed_kn"]]
        L.append(f"| {x['speed_kn']} | {x['rr_coop']:.1%} | {x['paper_rr_coop']:.1%} | {x['rr_pid']:.1%} | {x['paper_rr_pid']:.0%} | {y['rr_coop']:.1%} | {y['rr_pid']:.1%} |")
    c = r["fig3_center_m"]
    L += ["", f"## Fig. 3 — avoidance bound for a sphere centred at ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m (below the trailing edge)", "",
          "| R (m) | exact bound | closed form (15) | paper |", "|---|---|---|---|"]
    for x in r["fig3"]:
        cf = "—" if x["closed_form_deg"] is None else f"{x['closed_form_deg']:.2f}°"
        L.append(f"| {x['radius_m']} | {x['exact_bound_deg']:.2f}° | {cf} | {x['paper_deg']:.2f}° |")
    L += ["", "## Fig. 5 — largest |roll| (deg) just after the start (125–127 s) and the end (132–134 s) of the avoidance", "",
          "No shield here (`penalize` mode), so that mode 1 ignores the obstacle as in the paper: its contact steps are counted.", "",
          "| α_fmax | mode 1 (rbf) | mode 2 (avoid) | mode 3 (cooperative) | after: mode 2 | after: mode 3 | contact steps, mode 1 / 2 / 3 |",
          "|---|---|---|---|---|---|---|"]
    for x in r["fig5"]:
        L.append(f"| {x['bound_deg']}° | {x['max_abs_roll_125_127_deg_rbf']:.4f} | {x['max_abs_roll_125_127_deg_avoid']:.4f} | "
                 f"{x['max_abs_roll_125_127_deg_cooperative']:.4f} | {x['max_abs_roll_132_134_deg_avoid']:.4f} | {x['max_abs_roll_132_134_deg_cooperative']:.4f} | "
                 f"{x['violation_steps_rbf']} / {x['violation_steps_avoid']} / {x['violation_steps_cooperative']} |")
    L += ["", "Tables 1 and 2: `table1_start.md`, `table2_after.md` (and `.csv`); figures: `fig3_avoiding_fin.png`, "
          "`fig4_speeds.png`, `fig4_realistic.png`, `fig5_modes.png`, `fig6_efficiency.png`."]
    (out / "summary.md").write_text("\n".join(L) + "\n")
