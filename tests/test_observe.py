"""controllers.observe: one pose (floats inside) against the same pose in a batch (arrays inside),
and the Frenet rates against a finite difference of the errors along a known motion."""

from dataclasses import fields

import numpy as np
import pytest
from path_points import points_off_path

from controllers.geometry import Path, wrap_angle
from controllers.observe import observe
from controllers.state_estimate import lateral_speed_estimate
from controllers.vehicle_params import default_vehicle


@pytest.mark.parametrize("name", ["T3", "C1"])
def test_one_pose_equals_its_row_of_the_batch(name):
    from reference.trajectories import get_trajectory

    path, p = get_trajectory(name).path, default_vehicle()
    rng = np.random.default_rng(5)
    m = 200
    s = rng.uniform(path.s_m[0], path.s_m[-1], m)
    off = rng.uniform(-2, 2, m)
    x, y, psi_path = points_off_path(path, s, off)
    psi = psi_path + rng.uniform(-0.3, 0.3, m)
    v, r, d_p = rng.uniform(0, 30, m), rng.uniform(-0.4, 0.4, m), rng.uniform(0, 8, m)
    guess = s + rng.uniform(-2, 2, m)
    u_prev = rng.uniform(-1, 1, m)
    batch, berr = observe(path, p, x, y, psi, v, r, d_p, guess, 0.05, u_applied_prev=u_prev)
    for k in range(0, m, 7):
        sl = slice(k, k + 1)
        one, err = observe(path, p, x[sl], y[sl], psi[sl], v[sl], r[sl], d_p[sl], guess[sl], 0.05,
                           u_applied_prev=u_prev[sl])
        for f in fields(one):
            if f.name == "dt_s":
                continue
            a, b = getattr(one, f.name), getattr(batch, f.name)[sl]
            assert a.shape == b.shape, f.name
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=f.name)
        for f in fields(err):
            np.testing.assert_allclose(getattr(err, f.name), getattr(berr, f.name)[sl], rtol=0, atol=1e-12)


def test_rates_match_finite_differences_on_an_arc():
    """A car on a circle of radius 30 m around the path's arc, at constant speed and yaw rate: the
    observed e_y and e_psi rates equal the change of the observed errors over a short step."""
    radius, n = 30.0, 2000
    s = np.linspace(0, 2 * np.pi * radius * 0.9, n)
    th = s / radius
    path = Path(s, radius * np.sin(th), radius - radius * np.cos(th), wrap_angle(th), np.full(n, 1 / radius))
    p = default_vehicle()
    v = 10.0
    r = v / 29.0  # a slightly tighter circle: e_y and e_psi change
    vy = lateral_speed_estimate(p, v, r)
    h = 1e-4

    def pose(t):  # CoG on a circle of radius |v|/r through the origin: course r t, heading course - sideslip
        rho, course = np.hypot(v, vy) / r, r * t
        return rho * np.sin(course), rho - rho * np.cos(course), course - np.arctan2(vy, v)

    outs = []
    for t in (1.0 - h, 1.0, 1.0 + h):
        x, y, psi = pose(t)
        outs.append(observe(path, p, np.array([x]), np.array([y]), np.array([psi]), np.array([v]), np.array([r]),
                            np.array([0.0]), np.array([r * t * radius]), 0.05, u_applied_prev=0.0)[0])
    d_ey = (outs[2].e_y_cog_m[0] - outs[0].e_y_cog_m[0]) / (2 * h)
    d_epsi = (outs[2].e_psi_rad[0] - outs[0].e_psi_rad[0]) / (2 * h)
    np.testing.assert_allclose(outs[1].e_y_rate_mps[0], d_ey, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(outs[1].e_psi_rate_radps[0], d_epsi, rtol=1e-5, atol=1e-7)
