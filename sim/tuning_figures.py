"""Figures of the tuning campaign: the Pareto fronts of Fig. 4 (3D view, M_eps vs IAE, M_zeta vs IAE)
and the Monte Carlo success maps of Fig. 5 (front points coloured by success rate).

Matplotlib's object API on the Agg canvas (no pyplot state): safe in workers and headless runs.
Rows are dicts with keys iae_m, m_eps, m_zeta (front.csv rows, parsed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from reference.criteria import WORK_ZONE

_VIEWS = (("iae_m", "m_eps"), ("iae_m", "m_zeta"))
_LABELS = {"iae_m": "IAE [m]", "m_eps": r"$M_\epsilon$", "m_zeta": r"$M_\zeta$"}


def _xyz(rows: Sequence[Mapping[str, Any]]) -> np.ndarray:
    return np.array([[float(r["iae_m"]), float(r["m_eps"]), float(r["m_zeta"])] for r in rows]).reshape(-1, 3)


def _axes(fig: Figure):
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.set_xlabel(_LABELS["iae_m"])
    ax3.set_ylabel(_LABELS["m_eps"])
    ax3.set_zlabel(_LABELS["m_zeta"])
    ax3.set_title("(a) 3D view")
    axes2 = []
    for k, (a, b) in enumerate(_VIEWS):
        ax = fig.add_subplot(1, 3, k + 2)
        ax.set_xlabel(_LABELS[a])
        ax.set_ylabel(_LABELS[b])
        ax.axvline(WORK_ZONE[a], color="0.5", ls="--", lw=0.8)
        ax.axhline(WORK_ZONE[b], color="0.5", ls="--", lw=0.8)
        ax.grid(alpha=0.3)
        axes2.append(ax)
    axes2[0].set_title(r"(b) top view: $M_\epsilon$ vs IAE")
    axes2[1].set_title(r"(c) front view: $M_\zeta$ vs IAE")
    return ax3, axes2


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    return path


def plot_front(
    rows: Sequence[Mapping[str, Any]],
    path: str | Path,
    *,
    title: str = "Pareto front",
    selected: Sequence[int] | None = None,
    success: Sequence[float] | None = None,
    bisector: tuple[float, float] | None = None,
) -> Path:
    """Fig. 4 for one controller: 3D front and its two 2D views, work-zone limits dashed.

    ``selected``: row indices of Setups 1..3 (circled and numbered). ``success``: per-row success
    rate in [0, 1]; then points are coloured by it as in Fig. 5. ``bisector``: unit direction in the
    (IAE, M_eps) plane, drawn from the origin in view (b) (§5.4's Setup-2 rule).
    """
    p = _xyz(rows)
    fig = Figure(figsize=(16, 4.8), layout="constrained")
    ax3, axes2 = _axes(fig)
    kw: dict[str, Any] = {"s": 14}
    if success is not None:
        kw.update(c=100.0 * np.asarray(success, dtype=float), cmap="RdYlGn", vmin=0.0, vmax=100.0)
    else:
        kw.update(color="tab:blue")
    ax3.scatter(p[:, 0], p[:, 1], p[:, 2], **kw)
    sc = None
    for ax, (a, b) in zip(axes2, _VIEWS, strict=True):
        ia, ib = ("iae_m", "m_eps", "m_zeta").index(a), ("iae_m", "m_eps", "m_zeta").index(b)
        sc = ax.scatter(p[:, ia], p[:, ib], **kw)
        for n, i in enumerate(selected or (), start=1):
            ax.scatter(p[i, ia], p[i, ib], s=110, facecolors="none", edgecolors="k", linewidths=1.5)
            ax.annotate(str(n), (p[i, ia], p[i, ib]), textcoords="offset points", xytext=(6, 6), fontsize=10,
                        weight="bold")
    for n, i in enumerate(selected or (), start=1):
        ax3.scatter(p[i, 0], p[i, 1], p[i, 2], s=110, facecolors="none", edgecolors="k", linewidths=1.5)
        ax3.text(p[i, 0], p[i, 1], p[i, 2], f" {n}", fontsize=10, weight="bold")
    if bisector is not None and len(p):
        r = float(np.hypot(p[:, 0], p[:, 1]).max())
        axes2[0].plot([0.0, r * bisector[0]], [0.0, r * bisector[1]], ":", color="k", lw=1.0, label="bisector")
        axes2[0].set_xlim(left=0.0)
        axes2[0].set_ylim(bottom=0.0)
    if success is not None and sc is not None:
        fig.colorbar(sc, ax=axes2[-1], label="success [%]", shrink=0.9)
    fig.suptitle(f"{title} ({len(p)} points)")
    return _save(fig, path)


def plot_robustness(rows: Sequence[Mapping[str, Any]], success: Sequence[float], path: str | Path, *,
                    title: str = "Monte Carlo success") -> Path:
    """Fig. 5 for one controller: the front coloured by Monte Carlo success rate."""
    return plot_front(rows, path, title=title, success=success)
