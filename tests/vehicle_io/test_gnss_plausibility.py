"""GNSS plausibility in the Localization (issue #17 items 1-2): the epoch check, the stuck receiver,
the chi-square gate against dead reckoning, and no re-initialisation while engaged.

The drive is a straight line East at 10 m/s sampled by the simulator's own sensor model
(sim.sensors: RTK Gauss-Markov error 1.5 cm + 2 mm jitter, 50 ms latency, 20 Hz; wheel-speed and
gyro noise, gyro bias) and fed as the loop does (odometry and the fix every 50 ms, the GST sigma the
node writes). Bounds come from the rules in vehicle_io/localization.py's docstring.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import datetime, time, timedelta

import pytest

from sim.sensors import SensorConfig, SensorModel
from tests.support.gnss_replay import replay
from vehicle_io.localization import LocalFrame, Localization, LocalizationConfig, Pose
from vehicle_io.nmea import GnssAccuracy, GnssFix, GnssHeading, true_heading_from_enu_yaw

FRAME = LocalFrame(40.3129, -3.4834, 0.0)
PERIOD_S = 0.05
V_MPS = 10.0
SENSORS = SensorConfig()
GST_M = SENSORS.gst_sigma_m
UTC0 = datetime(2024, 5, 6, 12, 0, 0)

WARMUP = 2
"""Epochs without a fix at the start: the first fix is measured after the odometry has begun."""
FixMod = Callable[[int, GnssFix], GnssFix | None]
"""(epoch index, the receiver's fix) -> the fix as delivered (None: none this epoch)."""


@dataclass
class Drive:
    loc: Localization
    poses: list[Pose]
    fixes: list[GnssFix | None]
    t: list[float]


def drive(n: int = 120, mod: FixMod | None = None, engaged: Callable[[float], bool] = lambda t: False,
          utc0: datetime = UTC0, seed: int = 0) -> Drive:
    sens = SensorModel(SENSORS, 1, seed)
    loc = Localization(FRAME, LocalizationConfig(gnss_latency_s=SENSORS.gnss_latency_s))
    poses, fixes, ts = [], [], []
    for k in range(n):
        t = k * PERIOD_S
        m = sens.measure(t, [V_MPS * t], [0.0], [0.0], [V_MPS], [0.0], [0.0], [0.0], [0.0])
        loc.update_odometry(t, float(m.speed_mps[0]), float(m.yaw_rate_radps[0]))
        lat, lon, h = FRAME.to_geodetic(float(m.gnss_x_m[0]), float(m.gnss_y_m[0]), 0.0)
        utc = (utc0 + timedelta(seconds=t - m.gnss_age_s)).time()
        fix: GnssFix | None = GnssFix(t, utc, "GN", float(lat), float(lon), float(h), 0.0, 4, 16, 0.7, 1.0)
        if k < WARMUP:
            fix = None
        elif mod is not None:
            fix = mod(k, fix)
        hdg = GnssHeading(t, "GN", true_heading_from_enu_yaw(float(m.gnss_psi_rad[0])))
        acc = GnssAccuracy(t, utc, "GN", 0.3, GST_M, GST_M, 0.0, GST_M, GST_M, 2 * GST_M)
        loc.set_engaged(engaged(t))
        loc.update_gnss(fix, hdg if fix is not None else None, acc)
        poses.append(loc.pose(t))
        fixes.append(fix)
        ts.append(t)
    return Drive(loc, poses, fixes, ts)


def shifted(fix: GnssFix, north_m: float) -> GnssFix:
    x, y, _ = FRAME.to_enu(fix.lat_deg, fix.lon_deg, fix.height_m)
    lat, lon, h = FRAME.to_geodetic(float(x), float(y) + north_m, 0.0)
    return replace(fix, lat_deg=float(lat), lon_deg=float(lon), alt_msl_m=float(h))


K0 = 60
"""Epoch at which the faults start (3 s: the filter has converged)."""


def test_a_clean_drive_is_fused_whole_and_valid():
    d = drive()
    st = d.loc.stats
    assert st.fixes_fused == st.fixes_received == len(d.t) - WARMUP
    assert st.rejected_jump == st.rejected_utc_repeated == st.rejected_utc_stale == st.rejected_utc_backwards == 0
    assert all(p.valid for p in d.poses[WARMUP:])
    assert st.nis_max < d.loc.cfg.gate_chi2


def test_repeated_stale_and_backwards_epochs_are_rejected_and_counted_apart():
    """One epoch of each at K0, K0+10, K0+20, each on a receiver that is fine otherwise."""
    prev: dict[int, GnssFix] = {}

    def mod(k, fix):
        prev[k] = fix
        if k == K0:  # the previous epoch again, verbatim (new rx time)
            return replace(prev[k - 1], rx_time_s=fix.rx_time_s)
        if k == K0 + 10:  # a new solution stamped with the previous epoch's UTC
            return replace(fix, utc_time=prev[k - 1].utc_time)
        if k == K0 + 20:  # a UTC 0.5 s early: 0.45 s before the last epoch's
            return replace(fix, utc_time=(datetime.combine(UTC0.date(), fix.utc_time) - timedelta(seconds=0.5)).time())
        return fix

    d = drive(mod=mod)
    st = d.loc.stats
    assert (st.rejected_utc_repeated, st.rejected_utc_stale, st.rejected_utc_backwards) == (1, 1, 1)
    assert st.fixes_received == len(d.t) - WARMUP
    # a single repeat is not a stuck receiver: the pose stays valid (dead reckoning over 100 ms)
    assert all(p.valid for p in d.poses[K0 - 5:K0 + 15])
    # the backwards epoch: invalid at once with its own reason, re-initialised by the next fix
    # (disengaged), so invalid exactly one cycle
    bad = [i for i, p in enumerate(d.poses) if i >= WARMUP and not p.valid]
    assert bad == [K0 + 20]
    assert d.poses[K0 + 20].reason == "gnss_time_back" and "0.45 s before" in d.poses[K0 + 20].detail
    assert st.reinit_reasons == {"time_back": 1}


def test_a_gga_without_utc_is_rejected():
    d = drive(mod=lambda k, fix: replace(fix, utc_time=None) if k == K0 else fix)
    assert d.loc.stats.rejected_no_utc == 1 and d.loc.stats.fixes_fused == len(d.t) - WARMUP - 1


def test_midnight_rollover_is_an_advancing_epoch():
    """UTC 23:59:57 + 6 s of drive: the epochs after 00:00:00 advance (no rejection, no latch);
    and one epoch 0.1 s before the rollover delivered after it is backwards."""
    start = datetime(2024, 5, 6, 23, 59, 57)
    d = drive(utc0=start)
    utcs = [f.utc_time for f in d.fixes if f is not None]
    assert min(utcs) < time(0, 0, 1) and max(utcs) > time(23, 59, 59)
    assert d.loc.stats.fixes_fused == len(d.t) - WARMUP and all(p.valid for p in d.poses[WARMUP:])
    k_mid = next(k for k, f in enumerate(d.fixes) if f and f.utc_time < time(0, 0, 1))
    late = drive(utc0=start, mod=lambda k, fix: replace(fix, utc_time=time(23, 59, 59, 950_000)) if k == k_mid + 1
                 else fix)
    assert late.loc.stats.rejected_utc_backwards == 1
    assert late.poses[k_mid + 1].reason == "gnss_time_back"


def test_a_stuck_receiver_makes_the_pose_invalid_within_three_epochs_and_recovers():
    """From K0 the receiver re-sends epoch K0-1 verbatim (the stuck rule: one UTC for >= 0.12 s,
    i.e. the third copy at 20 Hz); at K0+15 it comes back (0.8 s after its last good epoch: within
    the outage that re-initialises, so the fresh fix is gated and fused); the heading copies are not
    fused."""
    held: dict[str, GnssFix] = {}

    def mod(k, fix):
        if K0 <= k < K0 + 15:
            return replace(held["fix"], rx_time_s=fix.rx_time_s)
        held["fix"] = fix
        return fix

    d = drive(mod=mod)
    valid = [p.valid for p in d.poses]
    assert all(valid[K0 - 10:K0 + 2]) and not any(valid[K0 + 2:K0 + 15])
    assert d.poses[K0 + 2].reason == "gnss_stuck" and "0.15 s" in d.poses[K0 + 2].detail
    assert d.t[K0 + 2] - d.fixes[K0 - 1].rx_time_s == pytest.approx(3 * PERIOD_S)
    st = d.loc.stats
    assert st.rejected_utc_repeated == 15 and st.headings_fused == len(d.t) - WARMUP - 15 - 1
    assert all(valid[K0 + 15:])
    assert st.reinitialisations == 0


def _step(north_m: float, at: int = K0) -> FixMod:
    return lambda k, fix: shifted(fix, north_m) if k >= at else fix


@pytest.mark.parametrize("north_m", [0.9, 1.5, 0.3])
def test_a_step_while_engaged_is_rejected_and_invalidates_the_pose_after_five_fixes(north_m):
    """Across the track the gate is ~5.3 x 1.6 cm (GST 1.5 cm, P of a few mm): a 0.3, 0.9 or 1.5 m
    step is rejected at every fix; the pose dead-reckons on (unmoved), then the fifth rejection makes
    it invalid (gnss_inconsistent, with the distance) and nothing re-initialises while engaged."""
    d = drive(mod=_step(north_m), engaged=lambda t: True)
    st = d.loc.stats
    valid = [p.valid for p in d.poses]
    assert all(valid[WARMUP:K0 + 4]) and not any(valid[K0 + 4:])
    p = d.poses[K0 + 4]
    assert p.reason == "gnss_inconsistent"
    said = re.search(r"fix (\S+) m from dead reckoning", p.detail)
    assert said and float(said.group(1)) == pytest.approx(north_m, abs=0.05), p.detail  # the GNSS error on top
    assert abs(d.poses[K0 + 3].y_m) < 0.05  # the pose did not follow the step
    assert st.reinitialisations == 0 and st.reinit_deferred == 1 and st.rejected_jump == 5
    assert st.fixes_fused == K0 - WARMUP


def test_the_deferred_reinitialisation_happens_once_disengaged():
    """Engaged until the pose turns invalid (as the loop would disengage), then disengaged: the next
    fix re-initialises onto the stepped position, once, and the pose is valid again."""
    k_invalid = K0 + 4
    d = drive(mod=_step(1.5), engaged=lambda t: t < k_invalid * PERIOD_S + 1e-9)
    st = d.loc.stats
    assert not d.poses[k_invalid].valid and d.poses[k_invalid].reason == "gnss_inconsistent"
    assert st.reinit_reasons == {"inconsistent": 1} and st.reinitialisations == 1
    assert d.poses[k_invalid + 1].valid and d.poses[k_invalid + 1].y_m == pytest.approx(1.5, abs=0.05)
    assert all(p.valid for p in d.poses[k_invalid + 1:])


def test_while_disengaged_a_step_reinitialises_after_five_rejections_as_before():
    d = drive(mod=_step(1.5))
    st = d.loc.stats
    assert st.rejected_jump == 5 and st.reinit_reasons == {"rejections": 1} and st.reinit_deferred == 0
    assert all(p.valid for p in d.poses[WARMUP:])


def test_an_outage_while_engaged_is_gated_not_reinitialised():
    """1.2 s without fixes while engaged (longer than reinit_after_outage_s): the pose is invalid
    from 1 s of dead reckoning (gnss_timeout), and the first fix after it is gated and fused, since
    the dead reckoning is still within the grown gate; no re-initialisation under the controller."""
    gap = range(K0, K0 + 24)
    d = drive(mod=lambda k, fix: None if k in gap else fix, engaged=lambda t: True)
    st = d.loc.stats
    assert st.reinitialisations == 0 and st.rejected_jump == 0
    assert any(p.reason == "gnss_timeout" for p in d.poses[K0:K0 + 24])
    assert all(p.valid for p in d.poses[K0 + 24:])


@pytest.mark.parametrize("name", ["T3", "T4"])
def test_no_false_rejection_on_a_clean_drive_of_the_simulator(name):
    """The simulator's sensors on the vehicle model over a whole benchmark drive (T3: tight curves at
    low speed, the largest kinematic sideslip; T4: 30+ m/s), each fix's arrival stamp late by up to
    30 ms (a loaded machine): not one fix rejected, the pose never invalid."""
    r = replay(name, seed=0, rx_delay_s=0.03)
    st = r.stats
    assert st.fixes_received > 500
    assert st.rejected_jump == 0 and st.reinit_deferred == 0 and r.invalid_cycles == 0
    assert st.nis_max < r.gate_chi2
