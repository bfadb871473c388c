"""``latctl select``: the three setups of §5.4 from a tuned front and its Monte Carlo results."""

from __future__ import annotations

from pathlib import Path

from controllers.interface import Setup
from controllers.registry import load_setups
from sim.selection import MIN_SUCCESS, select_from_front


def _params(s: Setup) -> str:
    params = ", ".join(f"{k}={v:.4g}" for k, v in s.params.items())
    return f"{params}, d_p0={s.preview_distance_m:.3g} m, t_p={s.preview_time_s:.3g} s"


def add_parser(sub) -> None:
    p = sub.add_parser("select", help="pick Setups 1-3 from a front (§5.4) and write them as presets")
    p.add_argument("--front", type=Path, required=True, metavar="DIR", help="a tuned directory with robustness.csv")
    p.add_argument("--name-prefix", help="preset names PREFIX-1..3 (default CONTROLLER-tuned)")
    p.add_argument("--min-success", type=float, default=MIN_SUCCESS, help="minimum Monte Carlo success (default 0.9)")
    p.set_defaults(func=run)


def run(args) -> int:
    if not 0.0 <= args.min_success <= 1.0:
        raise ValueError("--min-success must lie in [0, 1]")
    res = select_from_front(args.front, name_prefix=args.name_prefix, min_success=args.min_success)
    print(f"{len(res.selection.candidates)} candidate(s) in the work zone with >= {100 * args.min_success:.0f} % "
          "success; selected:")
    shipped = load_setups()
    for n, (s, r) in enumerate(zip(res.setups, res.rows, strict=True), start=1):
        print(f"  {s.name}: point {r['point']}  IAE {r['iae_m']:.3f} m  M_eps {r['m_eps']:.3f}  "
              f"M_zeta {r['m_zeta']:.3f}  success {100 * r['success_rate']:.0f} %  | {_params(s)}")
        paper = shipped.get(f"{s.kind}-{n}")
        if paper is not None:  # the paper's Setup n of the same family, for comparison
            print(f"  {'':{len(s.name)}s}  Table 3 {paper.name}: {_params(paper)}")
    for key, path in res.files.items():
        print(f"  {key:8s} {path}")
    return 0
