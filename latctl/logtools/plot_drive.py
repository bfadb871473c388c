"""PNG figures of a drive log: the reference path and the driven track in the local ENU plane
(<stem>_map.png), and lateral error, feedback action, steering reference and measurement, speed
against time (<stem>_signals.png).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from latctl.logtools import tool_main
from vehicle_io.log_schema import TOPIC_CYCLE
from vehicle_io.mcap_read import DriveLog, LogError, driven_track_enu, reference_path
from vehicle_io.tool_cli import DeprecatedAlias, file_path

PANELS = (  # (ylabel, [(field, label), ...])
    ("lateral error [m]", [("e_y_cog_m", "e_y CoG"), ("e_y_preview_m", "e_y preview")]),
    ("action [-]", [("u_fb", "u_fb"), ("u_ff", "u_ff")]),
    ("steering wheel [rad]", [("sw_angle_cmd_rad", "command"), ("sw_angle_meas_rad", "measured")]),
    ("speed [m/s]", [("v_mps", "v")]),
)


def _pyplot():
    import matplotlib  # slow import: only once the log opened fine

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_map(log: DriveLog, out: Path) -> None:
    import pymap3d

    plt = _pyplot()
    ref = reference_path(log)
    x, y, origin = driven_track_enu(log, ref.enu_origin if ref else None)
    fig, ax = plt.subplots(figsize=(8, 8))
    if ref is not None:
        o = ref.enu_origin or origin or (ref.latitude_deg[0], ref.longitude_deg[0], 0.0)
        rx, ry, _ = pymap3d.geodetic2enu(ref.latitude_deg, ref.longitude_deg, o[2], *o)
        ax.plot(rx, ry, "k--", lw=1, label="reference path")
    if x.size:
        ax.plot(x, y, "C0", lw=1.5, label="driven")
    ax.set(xlabel="east [m]", ylabel="north [m]", aspect="equal", title=log.path.name)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)


def plot_signals(log: DriveLog, out: Path) -> None:
    plt = _pyplot()
    c = log.columns(TOPIC_CYCLE)
    t = c["t_s"] if "t_s" in c else (c["log_time_ns"] - c["log_time_ns"][:1]) / 1e9
    fig, axes = plt.subplots(len(PANELS), 1, sharex=True, figsize=(11, 2.4 * len(PANELS)))
    for ax, (ylabel, series) in zip(axes, PANELS, strict=True):
        for name, label in series:
            if name in c and c[name].dtype.kind in "fiu":
                ax.plot(t, c[name], lw=1, label=label)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(log.path.name)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("log", type=Path, help="drive log (.mcap)")
    ap.add_argument("-o", "--out", dest="out_dir", type=file_path,
                    help="directory for the PNGs (default: next to the log; --out-dir: deprecated spelling of it)")
    ap.add_argument("--out-dir", type=file_path, action=DeprecatedAlias, new="-o/--out", nargs=None)


def run(args: argparse.Namespace, prog: str) -> int:
    try:
        log = DriveLog(args.log)
        log.channel(TOPIC_CYCLE)
        out_dir = args.out_dir or args.log.parent
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = [out_dir / f"{args.log.stem}_map.png", out_dir / f"{args.log.stem}_signals.png"]
        plot_map(log, paths[0])
        plot_signals(log, paths[1])
    except (LogError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(str(p) for p in paths))
    return 0



def main(argv: list[str] | None = None) -> int:
    return tool_main(sys.modules[__name__], argv)
