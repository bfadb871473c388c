"""Benchmark trajectories against Table 2 and their own limits."""

import numpy as np
import pytest

from reference.trajectories import TRAJECTORY_NAMES, Trajectory, get_trajectory

TABLE2_LENGTH_M = {"T1": 471.0, "T2": 1391.8, "T3": 354.3, "T4": 500.0, "T5": 2119.6, "T6": 1959.3}
TABLE2_VMAX_KMH = {"T1": 35, "T2": 71, "T3": 66, "T4": 120, "T5": 100, "T6": 70}


@pytest.fixture(scope="module", params=TRAJECTORY_NAMES)
def traj(request):
    return get_trajectory(request.param)


def test_length_matches_table2(traj):
    assert abs(traj.length_m - TABLE2_LENGTH_M[traj.name]) < 0.5


def test_speed_profile_within_limits(traj):
    lim, v, s = traj.limits, traj.speed_mps, traj.path.s_m
    assert lim.max_speed_mps == pytest.approx(TABLE2_VMAX_KMH[traj.name] / 3.6)
    assert v.max() <= lim.max_speed_mps + 1e-9
    assert v.max() > 0.95 * lim.max_speed_mps or traj.name == "T1"
    # Constant acceleration between samples: a = (v1^2 - v0^2) / (2 ds).
    a = np.diff(v * v) / (2 * np.diff(s))
    assert a.max() <= lim.max_accel_mps2 + 1e-9
    assert a.min() >= -lim.max_decel_mps2 - 1e-9
    assert np.max(v * v * np.abs(traj.path.kappa_1pm)) <= lim.max_lat_accel_mps2 + 1e-9
    assert v[0] == 0.0 and v[-1] == 0.0


def test_curvature_continuous_and_heading_consistent(traj):
    p = traj.path
    dk = np.abs(np.diff(p.kappa_1pm))
    assert dk.max() < 0.01  # no step: clothoids join straights and arcs
    # Heading is the direction of travel between samples.
    mid = 0.5 * (p.psi_rad[1:] + p.psi_rad[:-1])
    chord = np.arctan2(np.diff(p.y_m), np.diff(p.x_m))
    np.testing.assert_allclose(np.angle(np.exp(1j * (chord - mid))), 0.0, atol=1e-4)


def test_straight_sections_exist(traj):
    secs = traj.straight_sections()
    assert secs, "M_eps needs straight sections"
    for sec in secs:
        assert sec.duration_s > 5.0
        ks = np.abs(traj.path.curvature_at(np.linspace(sec.s_start_m, sec.s_end_m, 200)))
        assert ks.max() < 0.01


def test_has_real_curves(traj):
    if traj.name != "T4":  # T4 is the high-speed one: gentle bends only
        assert np.abs(traj.path.kappa_1pm).max() > 0.01


def test_csv_round_trip(tmp_path, traj):
    f = tmp_path / "p.csv"
    traj.to_csv(f)
    back = Trajectory.from_csv(f)
    assert back.name == traj.name
    np.testing.assert_allclose(back.path.x_m, traj.path.x_m, atol=1e-9)
    np.testing.assert_allclose(back.speed_mps, traj.speed_mps, atol=1e-9)
    assert back.limits == traj.limits
    lat, lon = traj.geodetic()
    assert abs(lat[0] - 40.3129) < 1e-9 and abs(lon[0] + 3.4834) < 1e-9


@pytest.mark.parametrize("text", ["", "a,b\n1,2\n", "s,x,y,psi,kappa,v\n0,0,0,0,0,1\n0,1,0,0,0,x\n",
                                  "s,x,y,psi,kappa,v\n0,0,0,0,0,1\n"])
def test_bad_csv_one_line_error(tmp_path, text):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ValueError) as ei:
        Trajectory.from_csv(f)
    assert "\n" not in str(ei.value)
