"""PNG figures of the benchmark like the paper's Figs. 7-14 (§6.2), drawn with matplotlib's Agg backend.

Imported lazily by ``sim.bench`` (matplotlib is slow to import). Every function takes a
``sim.bench_results.BenchResult`` and writes one PNG; ``write_figures`` writes them all and returns
(title, file name) pairs for the report.

Choices the paper leaves open: spider axes (Fig. 9) are each metric divided by its §5.2 work-zone
limit (IAE/0.35 m, M_eps/0.25, M_zeta/0.7), so the dashed unit circle is the work-zone border and the
three axes share one scale; curvature bins (Fig. 10) are 11 equal-width bins over the curvature
driven on that trajectory, bins with fewer than 5 samples left out.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sim.bench_results import BenchResult

FAMILY_COLORS = {"lqr": "tab:blue", "mfc": "tab:orange", "samfc": "tab:green", "pid": "tab:red",
                 "nlmpc": "tab:purple"}
DPI = 110
TIMESERIES_FIG = {"T1": 11, "T2": 12, "T3": 13}
CURVATURE_BINS = 11
MIN_BIN_SAMPLES = 5
FLIERS = {"marker": ".", "markersize": 2, "markeredgecolor": "0.5", "markerfacecolor": "0.5", "alpha": 0.4}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _color(result: BenchResult, setup: str) -> str:
    return FAMILY_COLORS.get(result.kinds[setup], "tab:gray")


def _save(fig, out: Path, name: str) -> str:
    fig.savefig(out / name, dpi=DPI)
    _plt().close(fig)
    return name


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _best(result: BenchResult) -> list[str]:
    return list(result.best_setups().values())


def _box_hist(ax, data: list[np.ndarray], labels: list[str], colors: list[str]) -> None:
    """Box plot of each array at x = i with its histogram drawn to the right of the box (Figs. 7-8)."""
    pooled = np.concatenate([d for d in data if d.size]) if any(d.size for d in data) else np.zeros(1)
    lo, hi = np.percentile(pooled, [0.0, 100.0])
    if hi <= lo:
        lo, hi = lo - 0.01, hi + 0.01
    edges = np.linspace(lo, hi, 41)
    x = np.arange(len(data))
    bp = ax.boxplot(data, positions=x - 0.18, widths=0.22, patch_artist=True, manage_ticks=False,
                    flierprops=FLIERS)
    for patch, c in zip(bp["boxes"], colors, strict=True):
        patch.set_facecolor(c)
        patch.set_alpha(0.6)
    for i, (d, c) in enumerate(zip(data, colors, strict=True)):
        counts, _ = np.histogram(d, edges)
        if counts.max() > 0:
            ax.barh(0.5 * (edges[1:] + edges[:-1]), 0.45 * counts / counts.max(), height=np.diff(edges),
                    left=i - 0.02, color=c, alpha=0.5, linewidth=0)
    ax.axhline(0.0, color="k", linewidth=0.6, linestyle=":")
    ax.set_xticks(x, labels, rotation=45, ha="right")
    ax.set_xlim(-0.6, len(data) - 0.4)
    ax.grid(axis="y", alpha=0.3)


def error_boxplots(result: BenchResult, out: Path, setups: list[str], name: str, title: str) -> str:
    """Box plots and histograms of e_y per setup, one panel per trajectory (Fig. 7: all setups; Fig. 8: best)."""
    plt = _plt()
    trajs = result.trajectories
    width = max(6.0, 0.55 * len(setups) + 2.0)
    fig, axes = plt.subplots(len(trajs), 1, figsize=(width, 2.8 * len(trajs)), squeeze=False)
    for ax, t in zip(axes[:, 0], trajs, strict=True):
        data = [result.run(s, t).e_y_cog_m.astype(np.float64) for s in setups]
        _box_hist(ax, data, setups, [_color(result, s) for s in setups])
        ax.set_ylabel(f"{t}: e_y [m]")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, out, name)


def spider(result: BenchResult, out: Path) -> str:
    """IAE, M_eps, M_zeta of the best setups, each over its work-zone limit, per trajectory (Fig. 9)."""
    from reference.criteria import WORK_ZONE
    from reference.metrics import METRIC_LABELS

    plt = _plt()
    trajs = result.trajectories
    best = _best(result)
    keys = list(WORK_ZONE)
    ang = np.linspace(0.0, 2.0 * np.pi, len(keys), endpoint=False)
    ncol = min(4, len(trajs))
    nrow = int(np.ceil(len(trajs) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 3.6 * nrow + 0.6), squeeze=False,
                             subplot_kw={"projection": "polar"})
    for ax in axes.flat[len(trajs):]:
        ax.set_visible(False)
    for ax, t in zip(axes.flat, trajs, strict=False):
        r_max = 1.1
        for s in best:
            m = result.run(s, t).metrics
            r = np.array([m[k] / WORK_ZONE[k] for k in keys])
            r_max = max(r_max, 1.1 * float(np.nanmax(r)))
            ax.plot(np.append(ang, ang[0]), np.append(r, r[0]), color=_color(result, s), label=s, linewidth=1.5)
            ax.fill(ang, r, color=_color(result, s), alpha=0.08)
        circle = np.linspace(0.0, 2.0 * np.pi, 100)
        ax.plot(circle, np.ones_like(circle), "k--", linewidth=0.8)
        ax.set_theta_offset(np.pi / 2)
        ax.set_xticks(ang, [f"{METRIC_LABELS[k]}/{WORK_ZONE[k]:g}" for k in keys], fontsize="small")
        ax.tick_params(axis="x", pad=6)
        ax.set_ylim(0.0, r_max)
        ax.set_rlabel_position(60.0)  # between the first two axes, clear of the labels
        ax.tick_params(axis="y", labelsize="x-small")
        ax.set_title(t, pad=14)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize="small")
    fig.suptitle("Best setups over the §5.2 work-zone limits (dashed)", fontsize="medium")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return _save(fig, out, "fig09_spider.png")


def error_vs_curvature(result: BenchResult, out: Path, trajs: Sequence[str]) -> str:
    """Box plots of e_y binned by path curvature, best setups, one row per trajectory (Fig. 10)."""
    plt = _plt()
    best = _best(result)
    fig, axes = plt.subplots(len(trajs), len(best), figsize=(3.2 * len(best), 2.9 * len(trajs)),
                             squeeze=False, sharey="row")
    for row, t in zip(axes, trajs, strict=True):
        k_all = np.concatenate([result.run(s, t).kappa_1pm for s in best]).astype(np.float64)
        edges = np.linspace(k_all.min(), k_all.max() + 1e-9, CURVATURE_BINS + 1)
        centers, w = 0.5 * (edges[1:] + edges[:-1]), edges[1] - edges[0]
        for ax, s in zip(row, best, strict=True):
            r = result.run(s, t)
            idx = np.clip(np.digitize(r.kappa_1pm, edges) - 1, 0, CURVATURE_BINS - 1)
            data, pos = [], []
            for b in range(CURVATURE_BINS):
                e = r.e_y_cog_m[idx == b]
                if e.size >= MIN_BIN_SAMPLES:
                    data.append(e.astype(np.float64))
                    pos.append(centers[b])
            if data:
                bp = ax.boxplot(data, positions=pos, widths=0.8 * w, patch_artist=True, manage_ticks=False,
                                flierprops=FLIERS)
                for patch in bp["boxes"]:
                    patch.set_facecolor(_color(result, s))
                    patch.set_alpha(0.6)
            ax.axvline(0.0, color="k", linestyle="--", linewidth=0.8)
            ax.set_xlim(edges[0] - w, edges[-1] + w)
            ax.set_title(f"{s} on {t}", fontsize="medium")
            ax.set_xlabel("kappa [1/m]")
            ax.grid(alpha=0.3)
        row[0].set_ylabel("e_y [m]")
    fig.suptitle("Lateral error against path curvature, best setups")
    fig.tight_layout()
    return _save(fig, out, "fig10_error_vs_curvature.png")


def timeseries(result: BenchResult, out: Path, t: str, name: str) -> str:
    """e_y and u_fb over time of the best setups on one trajectory (Figs. 11-13)."""
    plt = _plt()
    fig, (ax_e, ax_u) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    for s in _best(result):
        r = result.run(s, t)
        ax_e.plot(r.t_s, r.e_y_cog_m, color=_color(result, s), label=s, linewidth=0.9)
        ax_u.plot(r.t_s, r.u_fb, color=_color(result, s), label=s, linewidth=0.9)
    ax_e.set_ylabel("e_y [m]")
    ax_u.set_ylabel("u_fb [-]")
    ax_u.set_xlabel("t [s]")
    for ax in (ax_e, ax_u):
        ax.grid(alpha=0.3)
        ax.axhline(0.0, color="k", linewidth=0.5)
    ax_e.legend(ncol=5, fontsize="small", loc="upper right")
    fig.suptitle(f"(a) Lateral error and (b) feedback action on {t}, best setups")
    fig.tight_layout()
    return _save(fig, out, name)


def runtime_boxplot(result: BenchResult, out: Path, t: str) -> str:
    """Per-step controller runtime of every setup on one trajectory, log scale (Fig. 14)."""
    plt = _plt()
    setups = result.setups
    data = [np.maximum(result.run(s, t).step_time_s.astype(np.float64) * 1e3, 1e-4) for s in setups]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.5 * len(setups) + 2.0), 4.0))
    bp = ax.boxplot(data, patch_artist=True, flierprops=FLIERS)
    for patch, s in zip(bp["boxes"], setups, strict=True):
        patch.set_facecolor(_color(result, s))
        patch.set_alpha(0.6)
    ax.set_xticks(np.arange(1, len(setups) + 1), setups, rotation=45, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel("controller step runtime [ms]")
    ax.grid(axis="y", which="both", alpha=0.3)
    ax.set_title(f"Controller runtime per 50-ms control step on {t}")
    fig.tight_layout()
    return _save(fig, out, f"fig14_runtime_{_safe(t)}.png")


def write_figures(result: BenchResult, out: str | Path) -> list[tuple[str, str]]:
    """All figures into ``out``; returns (title, file name) pairs in paper order."""
    out = Path(out)
    figs = [
        ("Fig. 7: lateral error of every setup (box plots and histograms)",
         error_boxplots(result, out, result.setups, "fig07_error_boxplots.png",
                        "Lateral error of every setup (box plot, histogram to its right)")),
        ("Fig. 8: lateral error of the best setup of each controller",
         error_boxplots(result, out, _best(result), "fig08_error_boxplots_best.png",
                        "Lateral error of the best setup of each controller")),
        ("Fig. 9: spider plots of IAE, M_eps, M_zeta of the best setups", spider(result, out)),
    ]
    curv = [t for t in ("T1", "T3") if t in result.trajectories]
    if curv:
        figs.append((f"Fig. 10: lateral error against curvature on {', '.join(curv)}",
                     error_vs_curvature(result, out, curv)))
    for t in result.trajectories:
        num = TIMESERIES_FIG.get(t)
        label = f"Fig. {num}: " if num else ""
        figs.append((f"{label}lateral error and u_fb over time on {t}",
                     timeseries(result, out, t, f"timeseries_{_safe(t)}.png")))
    rt = result.runtime_trajectory()
    figs.append((f"Fig. 14: controller runtime on {rt}", runtime_boxplot(result, out, rt)))
    return figs
