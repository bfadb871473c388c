"""Offline replay of the simulator's sensors through the stack's Localization (tests.support.gnss_replay;
``python -m tests.support.gnss_replay`` prints the rejection counts over T1..T6).

A lockstep closed-loop drive (sim.closed_loop, pid-1) samples sim.sensors' SensorModel every 50 ms:
the GNSS solution (Gauss-Markov + white error, 50 ms latency, 20 Hz), the wheel speed and the
gyro (noise, per-run bias) of the very vehicle model the simulator node runs. The replay feeds
them to a Localization as the loop does (odometry at the cycle, the fix stamped at its arrival,
the GST sigma the node writes) and returns its counters: on a clean drive every rejection is a
false one. ``rx_delay_s`` adds a uniform 0..rx_delay_s delay to each fix's arrival stamp (the
reader thread waking late on a loaded machine).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from datetime import datetime, timedelta
from unittest import mock

import numpy as np

from controllers.registry import get_setup
from reference.trajectories import get_trajectory
from sim import closed_loop
from sim.sensors import SensorConfig, SensorModel
from vehicle_io.localization import LocalFrame, Localization, LocalizationConfig, LocalizationStats
from vehicle_io.nmea import GnssAccuracy, GnssFix, GnssHeading, true_heading_from_enu_yaw

UTC0 = datetime(2024, 5, 6, 12, 0, 0)


class _Recording(SensorModel):
    """The simulator's sensor model, keeping every sample it hands out."""

    samples: list = []

    def measure(self, t_s, *args, **kwargs):
        m = super().measure(t_s, *args, **kwargs)
        _Recording.samples.append((float(t_s), m))
        return m


@dataclass
class Replay:
    stats: LocalizationStats
    gate_chi2: float
    invalid_cycles: int
    """Cycles (after the first fix) with an invalid pose."""


def replay(name: str, seed: int = 0, rx_delay_s: float = 0.0, config: LocalizationConfig | None = None) -> Replay:
    traj = get_trajectory(name)
    _Recording.samples = []
    sensors = SensorConfig()
    with mock.patch.object(closed_loop, "SensorModel", _Recording):
        closed_loop.simulate(traj, get_setup("pid-1"), seed=seed, sensors=sensors)
    samples = _Recording.samples
    frame = LocalFrame(traj.origin_lat_deg, traj.origin_lon_deg)
    cfg = config or LocalizationConfig(gnss_latency_s=sensors.gnss_latency_s)
    loc = Localization(frame, cfg)
    std = sensors.gst_sigma_m
    rng = np.random.default_rng(seed + 1000)
    invalid = 0
    for t, m in samples:
        loc.update_odometry(t, float(m.speed_mps[0]), float(m.yaw_rate_radps[0]))
        rx = t + (rng.uniform(0.0, rx_delay_s) if rx_delay_s > 0 else 0.0)
        lat, lon, h = frame.to_geodetic(float(m.gnss_x_m[0]), float(m.gnss_y_m[0]), 0.0)
        utc = (UTC0 + timedelta(seconds=t - m.gnss_age_s)).time()
        fix = GnssFix(rx, utc, "GN", float(lat), float(lon), float(h), 0.0, 4, 16, 0.7, 1.0)
        hdg = GnssHeading(rx, "GN", true_heading_from_enu_yaw(float(m.gnss_psi_rad[0])))
        acc = GnssAccuracy(rx, utc, "GN", 0.3, std, std, 0.0, std, std, 2 * std)
        loc.set_engaged(loc.stats.fixes_fused > 0)
        loc.update_gnss(fix, hdg, acc)
        if loc.stats.fixes_fused > 0 and not loc.pose(rx).valid:
            invalid += 1
    return Replay(loc.stats, cfg.gate_chi2, invalid)


if __name__ == "__main__":
    delay = float(sys.argv[1]) if len(sys.argv) > 1 else 0.0
    for name in ("T1", "T2", "T3", "T4", "T5", "T6"):
        for seed in (0, 1, 2):
            r = replay(name, seed, delay)
            st = r.stats
            print(f"{name} seed {seed}: {st.fixes_received} fixes, {st.rejected_jump} rejected by the gate, "
                  f"{st.reinit_deferred} inconsistent, {r.invalid_cycles} invalid cycles, "
                  f"max d^2 {st.nis_max:.1f} (gate {r.gate_chi2:.1f})")
