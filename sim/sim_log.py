"""Drive logs of the lockstep simulation: ``latctl simulate --log PATH`` writes one vehicle's run in
the same MCAP layout as a real-time drive (vehicle_io.mcap_log), so the tools read both alike.

There is no CAN bus and no GNSS receiver in lockstep: the log holds the run metadata, the reference
path, the pose and one ``/control/cycle`` record per control step (time stamps = simulated time).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controllers.interface import Setup
from controllers.vehicle_params import VehicleParams
from reference.trajectories import Trajectory
from sim.closed_loop import SimResult
from vehicle_io.mcap_log import DriveLogger, LoggerStatus, run_metadata

_FIELDS = (("s_m", "s_m"), ("e_y_cog_m", "e_y_cog_m"), ("e_y_preview_m", "e_y_preview_m"),
           ("e_psi_rad", "e_psi_rad"), ("kappa_1pm", "kappa_1pm"), ("u_ff", "u_ff"), ("u_fb", "u_fb"),
           ("sw_angle_cmd_rad", "sw_angle_ref_rad"), ("sw_angle_meas_rad", "sw_angle_rad"), ("v_mps", "v_mps"),
           ("x_m", "x_m"), ("y_m", "y_m"))


def write_sim_log(path: str | Path, result: SimResult, trajectory: Trajectory, setup: Setup,
                  vehicle: VehicleParams, variant: int = 0, argv: list[str] | None = None) -> LoggerStatus:
    """Write vehicle ``variant`` of ``result``; returns the closed logger's status (``path``, and
    ``error`` when the file could not be written). Nothing is dropped (lossless) unless writing fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    i = variant
    rows = np.flatnonzero(result.active[:, i])
    t0_ns = 0
    with DriveLogger(path, metadata=run_metadata(setup=setup, vehicle=vehicle, trajectory=trajectory.name,
                                                  argv=argv, extra={"source": "lockstep simulation"}),
                     lossless=True) as log:
        lat, lon = trajectory.geodetic()
        log.log_reference_path(lat, lon, enu_origin=(trajectory.origin_lat_deg, trajectory.origin_lon_deg, 0.0),
                               t_ns=t0_ns)
        for k in rows:
            t_ns = t0_ns + round(result.t_s[k] * 1e9)
            rec = {"t_s": float(result.t_s[k]), "engaged": True, "straight": bool(result.straight[k, i])}
            for out, src in _FIELDS:
                rec[out] = float(getattr(result, src)[k, i])
            for key, arr in result.diagnostics.items():
                rec[key] = float(arr[k, i])
            log.log_cycle(rec, t_ns=t_ns)
            log.log_pose(result.x_m[k, i], result.y_m[k, i], result.psi_rad[k, i], t_ns=t_ns)
    return log.status()
