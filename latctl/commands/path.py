"""``latctl path fit IN.csv OUT.csv``: fit a recorded or planned path (reference.path_fit) and write it."""

from __future__ import annotations

from pathlib import Path

from reference.path_fit import DEFAULT_POSITION_SIGMA_M
from vehicle_io.tool_cli import finite_float


def add_parser(sub) -> None:
    p = sub.add_parser("path", help="fit a recorded path CSV (smoothing spline) and write it with its curvature")
    verbs = p.add_subparsers(dest="path_verb", required=True, metavar="VERB")
    f = verbs.add_parser("fit", help="fit IN.csv's points and write the fitted path as OUT.csv",
                         description="Fit the points (x,y or lat,lon, and v) of a path CSV with cubic smoothing "
                                     "splines chosen for their position noise, and write the fitted path (s, x, y, "
                                     "psi, kappa, v, lat, lon; marked smooth=1, so -t takes it as given).")
    f.add_argument("input", type=Path, metavar="IN.csv")
    f.add_argument("output", type=Path, metavar="OUT.csv")
    f.add_argument("--sigma-m", type=finite_float, default=DEFAULT_POSITION_SIGMA_M, metavar="S",
                   help=f"position noise of the points [m, 1 sigma per axis] (default {DEFAULT_POSITION_SIGMA_M:g}: "
                        "RTK-fixed GNSS)")
    f.add_argument("--plot", type=Path, metavar="FIG.png", help="also draw raw vs fitted positions and curvature vs s")
    f.set_defaults(func=run)


def run(args) -> int:
    from reference.trajectories import Trajectory

    if not args.sigma_m > 0:
        raise ValueError("--sigma-m must be > 0")
    if args.plot is not None:
        import matplotlib  # before the fit: a missing extra is one line, not a wasted fit

        matplotlib.use("Agg")
    traj = Trajectory.from_csv(args.input, fit_sigma_m=args.sigma_m, refit=True)
    assert traj.fit is not None
    traj.to_csv(args.output)
    print(f"{args.input} -> {args.output}: {traj.path.n_samples} samples over {traj.length_m:.1f} m")
    print(traj.fit.summary())
    if args.plot is not None:
        _plot(traj, args.plot)
        print(f"plot: {args.plot}")
    return 0


def _plot(traj, file: Path) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    from reference.path_fit import chord_curvature

    fit = traj.fit
    pts, p = fit.points_xy_m, traj.path
    s_raw = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    fig, (ax_xy, ax_k) = plt.subplots(2, 1, figsize=(9, 9), height_ratios=(3, 2))
    ax_xy.plot(pts[:, 0], pts[:, 1], ".", ms=2, color="0.6", label=f"points ({fit.n_points})")
    ax_xy.plot(p.x_m, p.y_m, "-", lw=1, color="C0", label="fitted path")
    ax_xy.set(xlabel="x [m] (East)", ylabel="y [m] (North)", aspect="equal",
              title=f"{traj.name}: {fit.summary().removeprefix('path fit: ')}")
    ax_xy.legend(loc="best")
    ax_k.plot(s_raw, chord_curvature(pts[:, 0], pts[:, 1]), "-", lw=0.5, color="0.7",
              label="points, unfitted (circle through 3 points)")
    ax_k.plot(p.s_m, p.kappa_1pm, "-", lw=1.2, color="C0", label="fitted")
    span = max(float(np.abs(p.kappa_1pm).max()), 1e-3)
    ax_k.set(xlabel="s [m]", ylabel="curvature [1/m]", ylim=(-1.5 * span, 1.5 * span))
    ax_k.legend(loc="best")
    ax_k.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(file, dpi=120)
    plt.close(fig)
