"""An identification manoeuvre (issue #14): a slalom at two steady speeds, as a path the controllers track.

What ``latctl identify`` needs from a drive is steering at steady speeds: the lateral dynamics are
fitted with the linear single-track model, which has no longitudinal load transfer and no drive
force in the steered wheels, so accelerating or braking in the curves biases the cornering
stiffnesses (on T3 by +30 %). At one speed the steady yaw gain v / (R_S (L + K v^2)) gives one
number for the steering ratio R_S and the understeer gradient K together; at two speeds they
separate, and the short, quick turns (about 0.7 Hz) excite the yaw dynamics that set C_f and C_r
apart. The lateral acceleration stays where the tyres are linear (2 m/s^2 on dry asphalt: the
Pacejka force of the shipped car is then 2 % below linear), and the path ends at speed. It is an
ordinary trajectory: the stack steers it through the safety gate like any other.
"""

from __future__ import annotations

import math

import numpy as np

from reference.trajectories import SpeedLimits, Straight, Trajectory, Turn, build_path

LAT_ACCEL_MPS2 = 2.0
ACCEL_MPS2 = 2.0


def _turns(speed_mps: float, lat_accel_mps2: float) -> list[Straight | Turn]:
    """Three long turns (quasi-static gain), then eight short ones (dynamics), alternating sides."""
    radius = speed_mps ** 2 / lat_accel_mps2
    long = [Turn(15.0 * (-1) ** i, radius, 10.0) for i in range(3)]
    short_deg = math.degrees(6.0 / radius)  # 6 m of turn: a clothoid of 5 m in and out, 1 m of arc
    short = [Turn(short_deg * (-1) ** i, radius, 5.0) for i in range(8)]
    return [*long, *short]


def _length(segments: list[Straight | Turn]) -> float:
    return sum(s.length_m if isinstance(s, Straight) else math.radians(abs(s.angle_deg)) * s.radius_m + s.clothoid_m
               for s in segments)


def slalom(speeds_mps: tuple[float, float] = (10.0, 17.0), lat_accel_mps2: float = LAT_ACCEL_MPS2,
           accel_mps2: float = ACCEL_MPS2) -> Trajectory:
    """Accelerate to the first speed, weave (``_turns``), accelerate to the second on a straight,
    weave again; the planned speed is each block's, the accelerations ``accel_mps2``."""
    v1, v2 = speeds_mps
    if not 5.0 < v1 < v2:
        raise ValueError("slalom speeds must rise and lie above 5 m/s (the identification's floor)")
    run_up = v1 ** 2 / (2.0 * accel_mps2) + 2.0 * v1
    block1 = [Straight(run_up), *_turns(v1, lat_accel_mps2)]
    s_switch = _length(block1)
    gap = (v2 ** 2 - v1 ** 2) / (2.0 * accel_mps2) + 2.0 * v2
    block2 = [Straight(gap), *_turns(v2, lat_accel_mps2)]
    tail = 2.0 * v2
    segments = [*block1, *block2, Straight(tail)]
    path = build_path(segments, _length(segments))
    s = path.s_m
    v = np.minimum(np.sqrt(2.0 * accel_mps2 * s), v1)
    v = np.where(s > s_switch, np.minimum(np.sqrt(v1 ** 2 + 2.0 * accel_mps2 * np.maximum(s - s_switch, 0.0)), v2), v)
    limits = SpeedLimits(v2, accel_mps2, 3.0, lat_accel_mps2 * 1.2)
    return Trajectory(f"slalom-{v1:g}-{v2:g}", "identification manoeuvre: slalom at two steady speeds", path,
                      v, limits)
