"""An identification manoeuvre (issue #14): a slalom at constant speed, as a path the controllers track.

What ``latctl identify`` needs from a drive is steering at a steady speed: the lateral dynamics are
fitted with the linear single-track model, which has no longitudinal load transfer and no drive
force in the steered wheels, so accelerating or braking in the curves biases the cornering
stiffnesses (on T3 by +30 %). Here the car accelerates on a straight, then weaves through
alternating turns at one speed, below the lateral acceleration at which the tyres leave their
linear range (about 3 m/s^2 on dry asphalt: the Pacejka force of the shipped car is then 3 %
below linear), and the path ends at that speed. It is an ordinary trajectory: the stack steers it
through the safety gate like any other.
"""

from __future__ import annotations

import math

from reference.trajectories import SpeedLimits, Straight, Trajectory, Turn, build_path, speed_profile


def slalom(speed_mps: float = 15.0, lat_accel_mps2: float = 2.0, turns: int = 8, turn_deg: float = 20.0,
           clothoid_m: float = 10.0, accel_mps2: float = 2.5) -> Trajectory:
    """Accelerate to ``speed_mps``, then ``turns`` alternating turns of ``turn_deg`` on arcs of the
    radius that gives ``lat_accel_mps2`` at that speed; ends at that speed."""
    radius = speed_mps ** 2 / lat_accel_mps2
    run_up = speed_mps ** 2 / (2.0 * accel_mps2) + 2.0 * speed_mps  # 2 s at speed before the first turn
    segments: list[Straight | Turn] = [Straight(run_up)]
    segments += [Turn(turn_deg if i % 2 == 0 else -turn_deg, radius, clothoid_m) for i in range(turns)]
    tail = 2.0 * speed_mps
    length = run_up + turns * (math.radians(turn_deg) * radius + clothoid_m) + tail
    path = build_path([*segments, Straight(tail)], length)
    limits = SpeedLimits(speed_mps, accel_mps2, 3.0, lat_accel_mps2 * 1.2)
    return Trajectory(f"slalom-{speed_mps:g}", "identification manoeuvre: slalom at constant speed", path,
                      speed_profile(path, limits, v_end_mps=speed_mps), limits)
