"""Setup selection of §5.4: three comparable setups per controller from its Pareto front.

Candidates: front points inside the work zone of §5.2 (IAE < 0.35 m, M_eps < 0.25, M_zeta < 0.7)
with a Monte Carlo success rate >= 90 % (§5.3). Then
- Setup 1: the lowest M_eps among the 5 candidates of lowest IAE;
- Setup 3: the lowest M_eps among the 5 candidates of highest IAE (Setup 1 excluded, which only
  matters with fewer than 10 candidates, where the two groups overlap);
- Setup 2: the candidate (neither 1 nor 3) closest to the bisector of the angle between the
  vectors from the origin to Setups 1 and 3.
Space of the bisector (the paper does not say): the (IAE, M_eps) plane, unscaled. Setups 1 and 3
are defined by IAE and M_eps alone and Fig. 4(b), the M_eps-vs-IAE view, is where the paper marks
them; M_zeta is a comfort limit (already enforced by the work zone), not part of the rule.
"Closest" = smallest perpendicular distance to the bisector line through the origin,
|p - (p.b) b| with b = (v1/|v1| + v3/|v3|) / |...|. Ties: Setups 1 and 2 take the lower IAE, Setup 3
the higher.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.interface import Setup
from reference.criteria import WORK_ZONE
from sim.tuning import load_front, setup_from_row

MIN_SUCCESS = 0.9  # §5.4
GROUP = 5  # §5.4: "the 5 points with minimum/maximum IAE"


@dataclass(frozen=True)
class Selection:
    setups: tuple[int, int, int]
    """Row indices of Setups 1, 2, 3."""
    candidates: tuple[int, ...]
    """Row indices that qualified (work zone and success), sorted by IAE."""
    bisector: tuple[float, float]
    """Unit direction of the bisector in the (IAE, M_eps) plane."""


def select_setups(
    iae_m: Sequence[float],
    m_eps: Sequence[float],
    m_zeta: Sequence[float],
    success: Sequence[float],
    *,
    min_success: float = MIN_SUCCESS,
    group: int = GROUP,
) -> Selection:
    """Apply the §5.4 rule to a front given as arrays (one entry per point)."""
    iae, eps, zeta, ok = (np.asarray(a, dtype=float) for a in (iae_m, m_eps, m_zeta, success))
    if not (iae.shape == eps.shape == zeta.shape == ok.shape) or iae.ndim != 1:
        raise ValueError("select_setups: iae, m_eps, m_zeta and success need one common (n,) shape")
    qual = ((iae < WORK_ZONE["iae_m"]) & (eps < WORK_ZONE["m_eps"]) & (zeta < WORK_ZONE["m_zeta"])
            & (ok >= min_success))
    cand = np.flatnonzero(qual)
    if len(cand) < 3:
        raise ValueError(f"only {len(cand)} front point(s) lie in the work zone (IAE < {WORK_ZONE['iae_m']} m, "
                         f"M_eps < {WORK_ZONE['m_eps']}, M_zeta < {WORK_ZONE['m_zeta']}) with >= "
                         f"{100 * min_success:.0f} % success; the selection needs 3")
    cand = cand[np.lexsort((cand, iae[cand]))]  # by IAE, ties by index
    low, high = cand[:group], cand[::-1][:group]
    s1 = int(low[np.lexsort((iae[low], eps[low]))[0]])
    high = high[high != s1]
    s3 = int(high[np.lexsort((-iae[high], eps[high]))[0]])
    v1, v3 = np.array([iae[s1], eps[s1]]), np.array([iae[s3], eps[s3]])
    n1, n3 = np.linalg.norm(v1), np.linalg.norm(v3)
    if n1 == 0.0 or n3 == 0.0:
        raise ValueError("setup 1 or 3 lies at the origin of (IAE, M_eps): the bisector is undefined")
    b = v1 / n1 + v3 / n3
    b /= np.linalg.norm(b)
    rest = cand[(cand != s1) & (cand != s3)]
    pts = np.column_stack([iae[rest], eps[rest]])
    dist = np.abs(pts[:, 0] * b[1] - pts[:, 1] * b[0])  # |p x b| = distance to the line through 0
    s2 = int(rest[np.lexsort((iae[rest], dist))[0]])
    return Selection((s1, s2, s3), tuple(int(c) for c in cand), (float(b[0]), float(b[1])))


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def presets_toml(setups: Sequence[Setup], header: str = "") -> str:
    """Setups in the format of controllers/data/presets.toml (readable by ``load_setups``)."""
    lines = [f"# {ln}" for ln in header.splitlines()] + ([""] if header else [])
    for s in setups:
        if not _BARE_KEY.match(s.name):
            raise ValueError(f"setup name {s.name!r}: use letters, digits, '-' and '_' only")
        lines += [f"[{s.name}]", f'kind = "{s.kind}"', f"preview_distance_m = {_toml_value(s.preview_distance_m)}",
                  f"preview_time_s = {_toml_value(s.preview_time_s)}", f"[{s.name}.params]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in s.params.items()]
        lines.append("")
    return "\n".join(lines)


@dataclass
class SelectionResult:
    selection: Selection
    setups: list[Setup]
    rows: list[dict[str, Any]]
    """The front rows of Setups 1..3, with their success rate."""
    files: dict[str, Path]


def select_from_front(front_dir: str | Path, *, name_prefix: str | None = None, min_success: float = MIN_SUCCESS,
                      figures: bool = True) -> SelectionResult:
    """§5.4 on DIR/front.csv + DIR/robustness.csv; writes DIR/presets.toml and DIR/selection.json."""
    from sim.robustness import load_success

    d = Path(front_dir)
    cfg, front = load_front(d)
    success = load_success(d)
    missing = [r["point"] for r in front if r["point"] not in success]
    if missing:
        raise ValueError(f"{d}/robustness.csv lacks {len(missing)} front point(s) (e.g. {missing[0]}): "
                         f"finish `latctl robustness --front {d}` first")
    rate = [success[r["point"]] for r in front]
    sel = select_setups([r["iae_m"] for r in front], [r["m_eps"] for r in front], [r["m_zeta"] for r in front],
                        rate, min_success=min_success)
    prefix = name_prefix if name_prefix is not None else f"{cfg.controller}-tuned"
    setups, rows = [], []
    for n, i in enumerate(sel.setups, start=1):
        row = front[i]
        text = {k: (repr(v) if isinstance(v, float) else str(v)) for k, v in row.items()}
        setups.append(setup_from_row(cfg.controller, text, f"{prefix}-{n}"))
        rows.append({"setup": n, "success_rate": rate[i], **row})
    header = (f"Setups selected by `latctl select` (§5.4) from {d}/front.csv: {cfg.controller} tuned on "
              f"{', '.join(cfg.trajectories)} (seed {cfg.seed}, budget {cfg.budget}); "
              + "; ".join(f"{s.name} = front point {r['point']} (IAE {r['iae_m']:.3f} m, M_eps {r['m_eps']:.3f}, "
                          f"M_zeta {r['m_zeta']:.3f}, success {100 * r['success_rate']:.0f} %)"
                          for s, r in zip(setups, rows, strict=True)))
    files = {"presets": d / "presets.toml", "meta": d / "selection.json"}
    files["presets"].write_text(presets_toml(setups, "\n".join(_wrap(header))))
    files["meta"].write_text(json.dumps({"controller": cfg.controller, "min_success": min_success,
                                         "space": "(IAE, M_eps)", "bisector": sel.bisector,
                                         "candidates": [front[i]["point"] for i in sel.candidates],
                                         "setups": [{"name": s.name, **r} for s, r in zip(setups, rows, strict=True)]},
                                        indent=2))
    if figures:
        from sim.tuning_figures import plot_front

        files["figure"] = plot_front(front, d / "selection.png", title=f"{cfg.controller}: selected setups",
                                     selected=sel.setups, success=rate, bisector=sel.bisector)
    return SelectionResult(sel, setups, rows, files)


def _wrap(text: str, width: int = 100) -> list[str]:
    out, line = [], ""
    for word in text.split(" "):
        if line and len(line) + 1 + len(word) > width:
            out.append(line)
            line = word
        else:
            line = f"{line} {word}" if line else word
    return out + ([line] if line else [])
