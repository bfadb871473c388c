"""The batched localization: N vehicles at once equal N runs of one (the car's N = 1), whatever the
others do; and in the lockstep simulation its estimate is as good as the simulated sensors allow."""

from __future__ import annotations

import math
from dataclasses import asdict
from unittest import mock

import numpy as np
import pytest

from controllers.registry import get_setup
from reference.trajectories import get_trajectory
from sim import closed_loop
from sim.sensors import SensorConfig, SensorModel
from vehicle_io.localization import BatchLocalization, LocalizationConfig, PoseBatch
from vehicle_io.nmea import FixQuality

PERIOD_S = 0.05
STEPS = 240
K_FAULT = 100
"""Cycle at which the faults start (5 s: every filter has converged)."""
CLEAN, FLOAT, STUCK, STEP_ENGAGED, STEP_DISENGAGED, TIME_BACK = range(6)
N = 6
"""One vehicle per case above, each on its own circle at its own speed, with its own sensor noise."""


def _drive(seed: int = 4) -> tuple[list[tuple[float, np.ndarray, np.ndarray, np.ndarray]], np.ndarray]:
    """Per cycle: (t, wheel speed, yaw rate, GNSS rows) of N vehicles from the simulated sensors, the
    faults applied to the GNSS rows; and who is engaged."""
    sens = SensorModel(SensorConfig(), N, seed)
    v = 5.0 + 3.0 * np.arange(N)
    r = v / (40.0 + 25.0 * np.arange(N)) * np.where(np.arange(N) % 2 == 0, 1.0, -1.0)
    rows, held = [], None
    for k in range(STEPS):
        t = k * PERIOD_S
        psi = r * t
        x, y = v / r * np.sin(psi), v / r * (1.0 - np.cos(psi))
        m = sens.measure(t, x, y, psi, v, r, np.zeros(N), v * r, np.zeros(N))
        g = m.gnss_fixes(LocalizationConfig())
        if K_FAULT <= k < K_FAULT + 8:  # RTK float: not fused, the pose invalid (fix_quality)
            g["quality"][FLOAT] = int(FixQuality.RTK_FLOAT)
        if K_FAULT <= k < K_FAULT + 15:  # the receiver re-sends its last epoch verbatim (new rx time)
            rx = g["fix_rx_s"][STUCK]
            g[STUCK] = held
            g["fix_rx_s"][STUCK] = g["heading_rx_s"][STUCK] = rx
        else:
            held = g[STUCK].copy()
        if k >= K_FAULT:  # a 1.5 m step North: engaged, gnss_inconsistent; disengaged, re-initialised
            g["y_m"][[STEP_ENGAGED, STEP_DISENGAGED]] += 1.5
            g["key"][[STEP_ENGAGED, STEP_DISENGAGED], 1] += 1.5
        if k == K_FAULT + 20:  # a receiver clock reset: UTC 0.5 s back
            g["utc_s"][TIME_BACK] -= 0.5
        if k % 7 == 3:  # HDT missing now and then (its epoch's heading arrives alone or not at all)
            g["heading"][CLEAN] = False
        rows.append((t, m.speed_mps, m.yaw_rate_radps, g))
    engaged = np.arange(N) != STEP_DISENGAGED
    return rows, engaged


def _run(rows, engaged, vehicles: np.ndarray) -> tuple[BatchLocalization, list[PoseBatch]]:
    """The drive of ``vehicles`` (indices into the N) as one batch, the pose asked for 13 ms after each cycle."""
    loc = BatchLocalization(len(vehicles), LocalizationConfig())
    loc.set_engaged(engaged[vehicles])
    poses = []
    for t, v, r, g in rows:
        loc.update_odometry(t, v[vehicles], r[vehicles])
        loc.update_gnss(g[vehicles])
        poses.append(loc.pose(t + 0.013))
    return loc, poses


def _fields(p: PoseBatch) -> np.ndarray:
    return np.array([p.x_m, p.y_m, p.psi_rad, p.v_mps, p.yaw_rate_radps, p.reason, p.fix_quality, p.age_s])


def test_the_batch_equals_one_run_per_vehicle():
    """Six vehicles with their own noise, one clean and five with a GNSS fault each (RTK float,
    stuck receiver, a step while engaged and while disengaged, UTC backwards): the batch's poses,
    covariances and counters equal six separate N = 1 runs to 1e-12 (they run the same compiled
    steps, so in fact bit for bit), and every fault did what the rules say (it is exercised)."""
    rows, engaged = _drive()
    batch, poses = _run(rows, engaged, np.arange(N))
    for i in range(N):
        one, alone = _run(rows, engaged, np.array([i]))
        got = np.array([_fields(p)[:, i] for p in poses])
        ref = np.array([_fields(p)[:, 0] for p in alone])
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12, equal_nan=True)
        np.testing.assert_allclose(batch.covariance[i], one.covariance[0], rtol=0, atol=1e-12)
        assert asdict(batch.stats_of(i)) == asdict(one.stats_of(0))
    reasons = [set(np.array(p.reasons)[i] for p in poses[K_FAULT:]) for i in range(N)]
    st = [batch.stats_of(i) for i in range(N)]
    assert reasons[CLEAN] == {"ok"} and st[CLEAN].rejected_jump == 0
    assert st[CLEAN].headings_fused < st[CLEAN].fixes_fused  # HDT was missing at some epochs
    assert "fix_quality" in reasons[FLOAT] and st[FLOAT].rejected_quality == 8
    assert "gnss_stuck" in reasons[STUCK] and st[STUCK].rejected_utc_repeated == 15
    assert "gnss_inconsistent" in reasons[STEP_ENGAGED] and st[STEP_ENGAGED].reinitialisations == 0
    assert st[STEP_DISENGAGED].reinit_reasons == {"rejections": 1} and reasons[STEP_DISENGAGED] == {"ok"}
    assert "gnss_time_back" in reasons[TIME_BACK] and st[TIME_BACK].rejected_utc_backwards == 1


def test_a_vehicle_does_not_depend_on_its_slot_in_the_batch():
    """The same drive with the vehicles in reverse order: each vehicle's poses are bit-identical."""
    rows, engaged = _drive(seed=11)
    order = np.arange(N)[::-1]
    _, poses = _run(rows, engaged, np.arange(N))
    _, reversed_poses = _run(rows, engaged, order)
    for p, q in zip(poses, reversed_poses, strict=True):
        a, b = _fields(p), _fields(q)[:, np.argsort(order)]
        assert np.array_equal(a, b, equal_nan=True)


@pytest.mark.slow
def test_the_lockstep_estimate_is_as_good_as_the_sensors_allow():
    """pid-1 on T1, four vehicles with their own sensor noise, the lockstep running the car's filter.

    The estimate at the control time is the fused GNSS solution brought forward over the latency by
    dead reckoning. Across the track (what the controllers see as e_y):
    - the GNSS error is a Gauss-Markov process (sigma 1.5 cm, correlation 2 s, + 2 mm white: sigma_g
      = 1.51 cm per axis) that no filter of 20 Hz fixes can average out, and a Kalman estimate of
      it has no larger a std: on straights, where the kinematic model is exact, RMS <= 1.2 sigma_g
      (1.2: the RMS of ~60 independent 2-s stretches of straight scatters by 1/sqrt(120) = 9 %);
    - in curves the dead reckoning moves the CoG along its heading while the car moves along its
      course: over the 50 ms latency it misses v_y * latency, with |v_y| <= the filter's own bound
      l_r |r| + c v^2 |r| (LocalizationConfig sideslip_*): there, RMS <= 1.2 sqrt(sigma_g^2 + (that)^2);
    - every sample: |e| <= 5.3 sigma_g (the 1e-6 quantile of the GNSS error) + that displacement.
    The heading is the HDT's (Gauss-Markov 3.5 mrad + 1 mrad white) fused with the gyro: RMS <= 1.2
    sigma_h, every sample within 5.3 sigma_h. Not one fix rejected, the pose always valid.
    """
    n, cfg, sensors = 4, LocalizationConfig(), SensorConfig()
    truth, poses, locs = [], [], []

    class Sensors(SensorModel):
        def measure(self, t_s, x_m, y_m, psi_rad, v_x_mps, yaw_rate_radps, *args):
            truth.append(np.array([x_m, y_m, psi_rad, v_x_mps, yaw_rate_radps], dtype=float))
            return super().measure(t_s, x_m, y_m, psi_rad, v_x_mps, yaw_rate_radps, *args)

    class Recorded(BatchLocalization):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            locs.append(self)

        def pose(self, t_s):
            p = super().pose(t_s)
            poses.append(p)
            return p

    with mock.patch.object(closed_loop, "SensorModel", Sensors), \
            mock.patch.object(closed_loop, "BatchLocalization", Recorded):
        r = closed_loop.simulate(get_trajectory("T1"), get_setup("pid-1"), n=n, seed=2, sensors=sensors)
    steps = len(r.t_s)
    # The first samples and poses are the pre-roll's (the car standing before it steers).
    x, y, psi, v, yaw_rate = np.array(truth[closed_loop.PRE_ROLL_CYCLES:][:steps]).transpose(1, 0, 2)
    poses = poses[closed_loop.PRE_ROLL_CYCLES:][:steps]
    est = np.array([_fields(p)[:3] for p in poses]).transpose(1, 0, 2)
    valid = np.array([p.valid for p in poses])
    c, s = np.cos(psi), np.sin(psi)
    across = -s * (est[0] - x) + c * (est[1] - y)
    e_psi = (est[2] - psi + math.pi) % (2 * math.pi) - math.pi

    active = r.active
    assert valid[active].all()
    assert all(locs[0].stats_of(i).rejected_jump == 0 for i in range(n))
    sigma_g = math.hypot(sensors.gnss_position_sigma_m, sensors.gnss_position_jitter_m)
    sigma_h = math.hypot(sensors.gnss_heading_sigma_rad, sensors.gnss_heading_jitter_rad)
    slip = sensors.gnss_latency_s * (cfg.sideslip_per_yaw_rate_m * np.abs(yaw_rate)
                                     + cfg.sideslip_per_lat_accel_s2pm * v * v * np.abs(yaw_rate))
    straight = active & (np.abs(yaw_rate) < 0.01)
    curve = active & (np.abs(yaw_rate) >= 0.01)
    assert straight.sum() > 2000 and curve.sum() > 1000
    assert np.sqrt(np.mean(across[straight] ** 2)) <= 1.2 * sigma_g
    assert np.sqrt(np.mean(across[curve] ** 2)) <= 1.2 * np.sqrt(sigma_g**2 + np.mean(slip[curve] ** 2))
    assert np.all(np.abs(across[active]) <= 5.3 * sigma_g + slip[active])
    assert np.sqrt(np.mean(e_psi[active] ** 2)) <= 1.2 * sigma_h
    assert np.all(np.abs(e_psi[active]) <= 5.3 * sigma_h)
