"""Small trajectories for the campaign tests (tuning, robustness, the Dask backend)."""

from __future__ import annotations

from reference.trajectories import SpeedLimits, Straight, Trajectory, Turn, build_path, speed_profile


def short_trajectory() -> Trajectory:
    """S1, 130 m: a 7.9 s straight, a 30 deg turn, a 7 s straight (17 s at <= 10 m/s): two M_eps sections."""
    lim = SpeedLimits(10.0, 2.0, 3.0, 3.0)
    p = build_path([Straight(50), Turn(30, 40, 10), Straight(0)], 130.0)
    return Trajectory("S1", "test", p, speed_profile(p, lim), lim)
