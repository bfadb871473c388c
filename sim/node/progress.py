"""Progress along the path while the node runs: distance driven (laps included on a closed circuit),
for the faults triggered by distance and for the end of the run (stopped at the path's end).

The car is projected on the path every ``PROJECT_EVERY`` ticks (a projection costs more than the
physics); in between the distance advances by dead reckoning (speed x tick). The (t, s) of the
projections are kept: the truth recording (sim.node.truth) seeds its own projections from them.
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np

from reference.criteria import END_TOLERANCE_M
from reference.trajectories import Trajectory

log = logging.getLogger(__name__)

PROJECT_EVERY = 10
"""Ticks between online projections on the path (0.1 s: 3.3 m at 120 km/h, well inside the
projection's 25 m search window)."""
STOPPED_MPS = 0.05
RECENT_TRACK = 16
"""Projections kept when the track is not kept whole (a soak: memory stays flat)."""


class PathProgress:
    """Distance, laps and the end of the path, updated once per tick (``update``)."""

    def __init__(self, trajectory: Trajectory, tick_s: float, keep_track: bool = True) -> None:
        self.trajectory = trajectory
        self.tick_s = float(tick_s)
        self._s_guess: np.ndarray | None = None
        self._track: deque[tuple[float, float]] = deque(maxlen=None if keep_track else RECENT_TRACK)
        """(t, s) of the online projections; s unwrapped over laps on a closed path."""
        self.laps = 0
        """Start-line crossings on a closed circuit."""
        self.distance_m = 0.0
        """Distance along the trajectory so far (laps included on a closed circuit) [m]."""
        self.end_t_s: float | None = None
        """Node time the car stopped within END_TOLERANCE_M of an open path's end (None: not yet)."""

    def update(self, k: int, t_s: float, x_m: np.ndarray, y_m: np.ndarray, v_mps: float) -> None:
        """The car at tick ``k`` (time ``t_s``): position (1,) arrays and speed."""
        if k % PROJECT_EVERY != 0 and self._s_guess is not None:
            self.distance_m += v_mps * self.tick_s  # between projections: dead reckoning along the path
            return
        path = self.trajectory.path
        proj = path.project(x_m, y_m, self._s_guess)
        self._s_guess = proj.s_m
        s_now = float(proj.s_m[0])
        if (path.closed and self._track
                and s_now + self.laps * path.length_m < self._track[-1][1] - 0.5 * path.length_m):
            self.laps += 1  # crossed the start line
        self.distance_m = s_now + self.laps * path.length_m
        self._track.append((t_s, self.distance_m))
        if (self.end_t_s is None and not path.closed and s_now >= self.trajectory.length_m - END_TOLERANCE_M
                and v_mps < STOPPED_MPS):
            self.end_t_s = t_s
            log.info("t=%.2f s: trajectory end reached, stopped", t_s)

    def track(self) -> np.ndarray:
        """(K, 2) array of the projections' (t_s, s_m), s unwrapped over laps (safe from any thread)."""
        return np.array(list(self._track), dtype=float).reshape(-1, 2)
