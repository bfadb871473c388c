"""Truth recording: the simulated car's true state at every tick of the node, as a ``TruthSeries``.

The node appends one row per tick (cheap: a tuple); the arc length and lateral error of each row are
projected on the path afterwards, in vectorized chunks, when ``series`` is called (projecting every
tick costs more than the physics). The projection is seeded with the node's online progress
(``sim.node.progress``), so a closed circuit's rows land on the right lap's stretch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.geometry import Path

_PROJECT_CHUNK = 4096
"""Rows projected at once: bounded memory (chunk x the projection's search window)."""


@dataclass(frozen=True)
class TruthSeries:
    """The true state at every tick, (T,) arrays; pose at the CoG in the path's ENU frame."""

    t_s: np.ndarray
    """Node clock [s]."""
    x_m: np.ndarray
    y_m: np.ndarray
    psi_rad: np.ndarray
    v_mps: np.ndarray
    s_m: np.ndarray
    """Arc length of the CoG's projection on the path."""
    e_y_m: np.ndarray
    """Lateral error of the CoG, positive left of the path."""
    sw_angle_rad: np.ndarray
    sw_ref_rad: np.ndarray
    """Reference the EPS angle PD tracks (the request while active, the held angle otherwise)."""
    accel_req_mps2: np.ndarray
    steer_mode: np.ndarray
    """STEER_STATUS.MODE (sim.steering_ecu.SteerMode)."""
    pt_mode: np.ndarray
    """POWERTRAIN_STATUS.MODE (sim.steering_ecu.PowertrainMode)."""

    def __len__(self) -> int:
        return len(self.t_s)


_TRUTH_FIELDS = tuple(TruthSeries.__dataclass_fields__)
RECORDED = tuple(f for f in _TRUTH_FIELDS if f not in ("s_m", "e_y_m"))
"""The fields of a ``TruthRecorder.record`` row, in its argument order; s_m and e_y_m are projected."""


class TruthRecorder:
    """Rows of the true state, one per ``record``; ``series`` gives them as a TruthSeries."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._rows: list[tuple] = []
        self._cache: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self._rows)

    def record(self, t_s: float, x_m: float, y_m: float, psi_rad: float, v_mps: float, sw_angle_rad: float,
               sw_ref_rad: float, accel_req_mps2: float, steer_mode: int, pt_mode: int) -> None:
        """One tick's truth (from the node's thread)."""
        self._rows.append((t_s, x_m, y_m, psi_rad, v_mps, sw_angle_rad, sw_ref_rad, accel_req_mps2, steer_mode,
                           pt_mode))

    def series(self, s_track: np.ndarray) -> TruthSeries:
        """The rows recorded so far (safe to call while another thread records); ``s_track`` is the
        (K, 2) array of (t_s, s_m) of the online projections, s unwrapped over laps on a closed path,
        covering the rows' times: interpolated, it seeds each row's projection."""
        rows = list(self._rows)
        n = len(rows)
        cache = self._cache
        done = len(cache.get("t_s", ()))
        if n > done:
            cols = np.array(rows[done:], dtype=float).reshape(-1, len(RECORDED)).T
            new = {f: cols[i] for i, f in enumerate(RECORDED)}
            # s guess from the online projections, interpolated to every tick (sparse and monotone).
            track = np.asarray(s_track, dtype=float).reshape(-1, 2)
            guess = np.interp(new["t_s"], track[:, 0], track[:, 1])
            if self.path.closed:  # the track is unwrapped over laps
                guess = np.mod(guess, self.path.length_m)
            s_m, e_y = np.empty(len(guess)), np.empty(len(guess))
            for a in range(0, len(guess), _PROJECT_CHUNK):
                sl = slice(a, a + _PROJECT_CHUNK)
                proj = self.path.project(new["x_m"][sl], new["y_m"][sl], guess[sl])
                s_m[sl], e_y[sl] = proj.s_m, proj.e_y_m
            new["s_m"], new["e_y_m"] = s_m, e_y
            for f in _TRUTH_FIELDS:
                cache[f] = np.concatenate([cache[f], new[f]]) if f in cache else new[f]
        if not cache:
            return TruthSeries(**{f: np.zeros(0) for f in _TRUTH_FIELDS})
        out = {f: cache[f][:n] for f in _TRUTH_FIELDS}
        out["steer_mode"] = out["steer_mode"].astype(np.int8)
        out["pt_mode"] = out["pt_mode"].astype(np.int8)
        return TruthSeries(**out)
