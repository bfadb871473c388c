"""Batched pose estimator of the lockstep simulation: dead reckoning corrected by delayed GNSS.

The real-time stack localizes with vehicle_io.localization (a Kalman filter, one vehicle at a
time). For N vehicles in lockstep this complementary filter does the same job with a handful of
numpy operations: [x, y, psi] are dead-reckoned with wheel speed and yaw rate every control step,
and each new GNSS solution (stamped ``age`` seconds in the past) corrects them with constant gains
after projecting the estimate back to the solution's time. Its gains put the GNSS corner at about
0.5 Hz, as a tuned INS/GNSS filter does: GNSS epoch jitter is smoothed, the gyro and odometry drift
is bounded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.geometry import wrap_angle


@dataclass
class BatchPoseFilter:
    n: int
    position_gain: float = 0.15
    """Fraction of the position innovation applied per GNSS epoch (20 Hz: ~0.33 s time constant)."""
    heading_gain: float = 0.1
    """Fraction of the heading innovation applied per GNSS epoch (~0.5 s)."""

    def __post_init__(self) -> None:
        self.x = np.zeros(self.n)
        self.y = np.zeros(self.n)
        self.psi = np.zeros(self.n)
        self.initialised = False

    def predict(self, v_mps: np.ndarray, yaw_rate_radps: np.ndarray, dt_s: float) -> None:
        half = self.psi + 0.5 * yaw_rate_radps * dt_s
        self.x = self.x + v_mps * dt_s * np.cos(half)
        self.y = self.y + v_mps * dt_s * np.sin(half)
        self.psi = wrap_angle(self.psi + yaw_rate_radps * dt_s)

    def correct(self, gx, gy, gpsi, age_s: float, v_mps: np.ndarray, yaw_rate_radps: np.ndarray) -> None:
        """Fuse a GNSS solution measured ``age_s`` ago."""
        if not self.initialised:  # start from the first solution, brought forward to now
            half = gpsi + 0.5 * yaw_rate_radps * age_s
            self.x = gx + v_mps * age_s * np.cos(half)
            self.y = gy + v_mps * age_s * np.sin(half)
            self.psi = wrap_angle(gpsi + yaw_rate_radps * age_s)
            self.initialised = True
            return
        half = self.psi - 0.5 * yaw_rate_radps * age_s
        x_then = self.x - v_mps * age_s * np.cos(half)
        y_then = self.y - v_mps * age_s * np.sin(half)
        psi_then = self.psi - yaw_rate_radps * age_s
        self.x = self.x + self.position_gain * (gx - x_then)
        self.y = self.y + self.position_gain * (gy - y_then)
        self.psi = wrap_angle(self.psi + self.heading_gain * wrap_angle(gpsi - psi_then))
