"""Small trajectories shared by tests: the campaigns' short S1, straights for initial-offset runs."""

from __future__ import annotations

from reference.trajectories import SpeedLimits, Straight, Trajectory, Turn, build_path, speed_profile


def short_trajectory() -> Trajectory:
    """S1, 130 m: a 7.9 s straight, a 30 deg turn, a 7 s straight (17 s at <= 10 m/s): two M_eps sections."""
    lim = SpeedLimits(10.0, 2.0, 3.0, 3.0)
    p = build_path([Straight(50), Turn(30, 40, 10), Straight(0)], 130.0)
    return Trajectory("S1", "test", p, speed_profile(p, lim), lim)


def straight_trajectory(length_m: float = 250.0, v_mps: float = 15.0) -> Trajectory:
    """A straight of length_m at up to v_mps (accelerations 2 m/s^2, lateral 4 m/s^2): initial-offset runs."""
    path = build_path([Straight(length_m)], length_m)
    lim = SpeedLimits(v_mps, 2.0, 2.0, 4.0)
    return Trajectory("straight", "test", path, speed_profile(path, lim), lim)
