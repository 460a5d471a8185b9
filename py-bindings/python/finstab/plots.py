"""Matplotlib figures of closed-loop runs (the ``plot`` extra: ``pip install 'finstab[plot]'``).

The demo, the paper reproduction and later commands share these helpers. Inputs are the
dicts returned by ``policy.rollout()`` (arrays of shape ``(num_envs, steps[, k])``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

__all__ = ["episode_fingerprint", "grid_figure", "plot_episode", "pyplot", "stored_fingerprint"]


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (an ImportError naming the ``plot`` extra without it)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError("plots need matplotlib: pip install 'finstab[plot]'") from e
    return plt


def _shade_encounters(ax: Any, t: np.ndarray, active: np.ndarray, color: str = "tab:red", alpha: float = 0.12) -> None:
    """Shades the intervals where ``active`` is True (an obstacle at a fin, or announced)."""
    on = np.flatnonzero(np.diff(np.r_[0, active.astype(int), 0]))
    dt = t[1] - t[0] if len(t) > 1 else 0.0
    for a, b in zip(on[::2], on[1::2]):
        ax.axvspan(t[a] - dt, t[b - 1], color=color, alpha=alpha, lw=0)


def plot_episode(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    path: str | Path,
    env: int = 0,
    title: str = "",
    window: tuple[float, float] | None = None,
) -> Path:
    """One episode under several policies (``runs``: name -> rollout dict, or the record of
    :func:`finstab.episode.record`): roll against the passive twin, the fin angles of the
    first policy with its allowed band, the wave moment, and the obstacle windows shaded
    (announced: orange; at the fin: red). Returns the path written."""
    plt = pyplot()
    first = next(iter(runs.values()))
    valid = first["valid"][env]
    t = first["time_s"][env][valid]
    sel = slice(None)
    if window is not None:
        sel = (t >= window[0]) & (t <= window[1])
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.plot(t[sel], np.rad2deg(first["passive_roll_rad"][env][valid][sel]), color="0.6", lw=1.0, label="passive twin (no fins)")
    for name, r in runs.items():
        v = r["valid"][env]
        ax.plot(r["time_s"][env][v][sel], np.rad2deg(r["roll_rad"][env][v][sel]), lw=1.0, label=name)
    ax.set_ylabel("roll φ (deg)")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    ax = axes[1]
    name0 = next(iter(runs))
    fins = np.rad2deg(first["fin_angle_rad"][env][valid])
    allowed = np.rad2deg(first["allowed_rad"][env][valid])
    ax.fill_between(t[sel], allowed[sel, 0], allowed[sel, 1], color="tab:blue", alpha=0.12, step="post", label="front allowed")
    ax.fill_between(t[sel], allowed[sel, 2], allowed[sel, 3], color="tab:purple", alpha=0.12, step="post", label="rear allowed")
    ax.plot(t[sel], fins[sel, 0], color="tab:blue", lw=0.9, label="front pair")
    ax.plot(t[sel], fins[sel, 1], color="tab:purple", lw=0.9, label="rear pair")
    ax.set_ylabel(f"fin angle (deg)\n{name0}")
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax.grid(alpha=0.3)
    ax = axes[2]
    ax.plot(t[sel], first["wave_moment_nm"][env][valid][sel] / 1e6, color="tab:green", lw=0.8)
    ax.set_ylabel("wave moment (MN·m)")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    active = first["obstacle_active"][env][valid][sel]
    warning = first["obstacle_warning"][env][valid][sel] if "obstacle_warning" in first else np.zeros_like(active)
    for a in axes:
        if warning.any():
            _shade_encounters(a, t[sel], warning, "tab:orange", 0.10)
        if active.any():
            _shade_encounters(a, t[sel], active)
    if title:
        fig.suptitle(title)
    path = Path(path)
    meta = {FINGERPRINT_KEY: episode_fingerprint(runs, env, title, window)} if path.suffix.lower() == ".png" else None
    fig.savefig(path, dpi=110, metadata=meta)
    plt.close(fig)
    return path


#: The PNG text key under which :func:`plot_episode` stores what the figure shows.
FINGERPRINT_KEY = "finstab-figure"


def episode_fingerprint(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    env: int = 0,
    title: str = "",
    window: tuple[float, float] | None = None,
) -> str:
    """What a :func:`plot_episode` figure shows, as a SHA-256: the plotted runs' arrays (names,
    dtypes, shapes, bytes), the title and window, and the source of the plotting code. It is
    stored in the PNG (text chunk :data:`FINGERPRINT_KEY`), so a test can tell that a figure of
    the docs is the one today's code draws without comparing pixels (which depend on the
    matplotlib version and fonts); ``scripts/figures.sh`` regenerates a stale one."""
    import hashlib
    import inspect

    h = hashlib.sha256()
    for fn in (plot_episode, _shade_encounters):
        h.update(inspect.getsource(fn).encode())
    h.update(repr((env, title, window)).encode())
    for name, run in runs.items():
        h.update(name.encode())
        for key in sorted(run):
            a = np.ascontiguousarray(run[key])
            if a.dtype == object:
                continue
            h.update(f"{key}:{a.dtype.str}:{a.shape}".encode())
            h.update(a.tobytes())
    return h.hexdigest()


def stored_fingerprint(path: str | Path) -> str | None:
    """The fingerprint :func:`plot_episode` stored in a PNG, or None."""
    from PIL import Image

    with Image.open(path) as im:
        value = cast(Any, im).text.get(FINGERPRINT_KEY)
    return None if value is None else str(value)


def grid_figure(
    panels: Sequence[dict[str, Any]],
    path: str | Path,
    title: str,
    ylabel: str,
    ncols: int = 2,
    xlabel: str = "time (s)",
) -> Path:
    """A grid of line panels. Each panel: ``{"title", "lines": [(x, y, label, style)],
    "hlines": [(y, label, style)], "spans": [(a, b)], "xlim": (a, b) | None}``."""
    plt = pyplot()
    n = len(panels)
    nrows = int(np.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(6 * ncols, 3.2 * nrows), squeeze=False, constrained_layout=True)
    for k, p in enumerate(panels):
        ax = axes[k // ncols][k % ncols]
        for a, b in p.get("spans", []):
            ax.axvspan(a, b, color="tab:red", alpha=0.1, lw=0)
        for x, y, label, style in p["lines"]:
            ax.plot(x, y, style, label=label, lw=1.0)
        for y, label, style in p.get("hlines", []):
            ax.axhline(y, ls=style, color="k", lw=0.8, label=label)
        if p.get("xlim"):
            ax.set_xlim(*p["xlim"])
        ax.set_title(p["title"], fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for k in range(n, nrows * ncols):
        axes[k // ncols][k % ncols].axis("off")
    fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
