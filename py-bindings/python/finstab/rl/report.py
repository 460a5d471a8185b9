"""Reports of an evaluation (:func:`finstab.rl.evaluate`): markdown tables by sea state and
speed, the comparison with the reference controller episode by episode, each policy's share of
the gap between the reference and the clairvoyant bound, CSV, JSON and the roll-reduction
plot."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["comparison", "group", "summary", "table", "write"]


def group(rows: list[dict[str, Any]], key: str | None) -> list[dict[str, Any]]:
    """The rows' statistics per policy, obstacle setting and (unless None) ``key``."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["policy"], r["obstacles"]) + ((r[key],) if key else ()), []).append(r)
    out = []
    for (policy, ob, *k), rs in groups.items():
        rr = np.concatenate([r["rr"] for r in rs])
        gaps = [g for r in rs for g in r.get("gap_closed", []) if g is not None]
        out.append(
            {
                "policy": policy,
                "obstacles": ob,
                **({key: k[0]} if key else {}),
                "rr_mean": float(rr.mean()),
                "rr_std": float(rr.std()),
                "roll_rms_deg": float(np.mean([r["roll_rms_deg"] for r in rs])),
                "max_roll_deg": float(np.max([r["max_roll_deg"] for r in rs])),
                "fin_travel_deg_s": float(np.mean([r["fin_travel_deg_s"] for r in rs])),
                "rate_use": float(np.mean([r["rate_use"] for r in rs])),
                "violation_steps": int(np.sum([r["violation_steps"] for r in rs])),
                "clipped_steps": int(np.sum([r["clipped_steps"] for r in rs])),
                "episodes": int(len(rr)),
                "gap_closed_mean": float(np.mean(gaps)) if gaps else None,
                "gap_closed_std": float(np.std(gaps)) if gaps else None,
            }
        )
    return out


def _gap(g: dict[str, Any]) -> str:
    """A "gap closed" cell: the mean share ± its spread over the episodes, in percent."""
    if g.get("gap_closed_mean") is None:
        return "—"
    return f"{100 * g['gap_closed_mean']:.0f} ± {100 * g['gap_closed_std']:.0f} %"


def _gap_note(res: dict[str, Any]) -> list[str]:
    ref = res.get("gap_reference")
    if not ref:
        return []
    return ["", f"Gap closed: each episode's (RR − RR_{ref}) / (RR_bound − RR_{ref}), the share of the distance "
            f"from {ref} to the clairvoyant bound (the optimal commands with the episode's future known) that a "
            "policy covers; 0 % is the reference, 100 % the bound."]


def table(res: dict[str, Any]) -> str:
    """The markdown tables of an evaluation (by sea state and by speed)."""
    L = []
    mode = res["config"]["constraint"]["mode"]
    L.append(f"Constraint mode `{mode}`; {res['episodes']} episodes per (sea state, speed, obstacles) condition, "
             f"seeds {res['seed']}…; roll statistics after the {res['config']['sim']['warmup_s']:g} s warm-up.")
    for key, title, fmt in (("sea_state", "sea state", "{}"), ("speed_kn", "speed (kn)", "{:g}")):
        L += ["", f"By {title}:", "",
              f"| policy | obstacles | {title} | roll reduction | gap closed | roll RMS | max roll | fin travel (°/s) | rate use | violations | clipped |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
        for g in group(res["rows"], key):
            L.append(
                f"| {g['policy']} | {'on' if g['obstacles'] else 'off'} | {fmt.format(g[key])} | "
                f"{100 * g['rr_mean']:.1f} ± {100 * g['rr_std']:.1f} % | {_gap(g)} | {g['roll_rms_deg']:.2f}° | "
                f"{g['max_roll_deg']:.1f}° | {g['fin_travel_deg_s']:.1f} | {g['rate_use']:.2f} | {g['violation_steps']} | "
                f"{g['clipped_steps']} |"
            )
    return "\n".join(L + _gap_note(res))


def summary(res: dict[str, Any]) -> list[dict[str, Any]]:
    """Per policy and obstacle setting, over every condition."""
    return group(res["rows"], None)


def write(res: dict[str, Any], out: Path) -> None:
    """Writes ``evaluation.md``, ``evaluation.json``, ``summary.md``, ``evaluation.csv`` and
    ``evaluation_rr_by_sea_state.png`` (with matplotlib) of an evaluation to ``out``."""
    (out / "evaluation.md").write_text(table(res) + "\n")
    (out / "evaluation.json").write_text(json.dumps({**res, "summary": summary(res)}, indent=1))
    (out / "summary.md").write_text(comparison(res) + "\n")
    with open(out / "evaluation.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "sea_state", "speed_kn", "obstacles", "episodes", "rr_mean", "rr_std", "roll_rms_deg",
                    "max_roll_deg", "fin_travel_deg_s", "rate_use", "violation_steps", "clipped_steps", "gap_closed_mean"])
        for r in res["rows"]:
            w.writerow([r["policy"], r["sea_state"], r["speed_kn"], r["obstacles"], r["episodes"], f"{np.mean(r['rr']):.5f}",
                        f"{np.std(r['rr']):.5f}", f"{r['roll_rms_deg']:.4f}", f"{r['max_roll_deg']:.3f}",
                        f"{r['fin_travel_deg_s']:.3f}", f"{r['rate_use']:.4f}", r["violation_steps"], r["clipped_steps"],
                        _csv_gap(r)])
    try:
        from finstab.plots import grid_figure
    except ImportError:  # pragma: no cover
        return
    panels = []
    for ob in sorted({r["obstacles"] for r in res["rows"]}):
        lines = []
        for g_policy in dict.fromkeys(r["policy"] for r in res["rows"]):
            gs = [g for g in group(res["rows"], "sea_state") if g["policy"] == g_policy and g["obstacles"] == ob]
            gs.sort(key=lambda g: g["sea_state"])
            lines.append((np.array([g["sea_state"] for g in gs]), np.array([100 * g["rr_mean"] for g in gs]), g_policy, "-o"))
        panels.append({"title": f"obstacles {'on' if ob else 'off'}", "lines": lines})
    grid_figure(panels, out / "evaluation_rr_by_sea_state.png", "Roll reduction by sea state (mean over speeds 8–18 kn)",
                "roll reduction (%)", xlabel="sea state")


def _csv_gap(row: dict[str, Any]) -> str:
    gaps = [g for g in row.get("gap_closed", []) if g is not None]
    return f"{np.mean(gaps):.5f}" if gaps else ""


def comparison(res: dict[str, Any], reference: str = "rbf-coop") -> str:
    """Markdown: per policy and obstacle setting the overall statistics, the roll reduction
    by sea state and by speed, and each policy's roll reduction minus ``reference``'s, paired
    episode by episode (the same seas), if ``reference`` was evaluated."""
    L = ["| policy | obstacles | roll reduction | gap closed | roll RMS | max roll | fin travel (°/s per pair) | "
         "violation steps | clipped commands |", "|---|---|---|---|---|---|---|---|---|"]
    for g in summary(res):
        L.append(f"| {g['policy']} | {'on' if g['obstacles'] else 'off'} | {100 * g['rr_mean']:.1f} ± "
                 f"{100 * g['rr_std']:.1f} % | {_gap(g)} | {g['roll_rms_deg']:.2f}° | {g['max_roll_deg']:.1f}° | "
                 f"{g['fin_travel_deg_s']:.1f} | {g['violation_steps']} | {g['clipped_steps']} |")
    policies = list(dict.fromkeys(r["policy"] for r in res["rows"]))
    for key, title, fmt in (("sea_state", "sea state", "SS{}"), ("speed_kn", "speed", "{:g} kn")):
        values = list(dict.fromkeys(r[key] for r in res["rows"]))
        per: dict[tuple[str, Any], list[float]] = {}
        for r in res["rows"]:
            per.setdefault((r["policy"], r[key]), []).extend(r["rr"])
        L += ["", f"Roll reduction by {title} (obstacles off and on):", "",
              "| policy | " + " | ".join(fmt.format(v) for v in values) + " |", "|---|" + "---|" * len(values)]
        for p in policies:
            L.append(f"| {p} | " + " | ".join(f"{100 * np.mean(per[(p, v)]):.1f} %" for v in values) + " |")
    eps: dict[tuple[str, bool], list[float]] = {}
    for r in res["rows"]:
        eps.setdefault((r["policy"], r["obstacles"]), []).extend(r["rr"])
    if reference in policies and len(policies) > 1:
        L += ["", f"Roll reduction minus {reference}'s, episode by episode:", "",
              "| policy | obstacles | difference (points) | episodes better |", "|---|---|---|---|"]
        for (p, ob), v in eps.items():
            if p == reference:
                continue
            d = 100 * (np.array(v) - np.array(eps[(reference, ob)]))
            L.append(f"| {p} | {'on' if ob else 'off'} | {d.mean():+.1f} ± {d.std():.1f} | {(d > 0).sum()} / {len(d)} |")
    return "\n".join(L + _gap_note(res))
