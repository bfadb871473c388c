"""controllers.observe: one pose against the same pose in a batch (one kernel serves both), the
kernels compiled once for every input type the callers pass, and the Frenet rates against a finite
difference of the errors along a known motion."""

from dataclasses import fields

import numpy as np
import pytest

from controllers.geometry import Path, wrap_angle
from controllers.observe import observe
from controllers.state_estimate import lateral_speed_estimate
from controllers.vehicle_params import default_vehicle
from tests.support.path_points import points_off_path


@pytest.mark.parametrize("name", ["T3", "C1"])
def test_one_pose_equals_its_row_of_the_batch(name):
    """One pose, as the 20 Hz loop passes it (floats) and as (1,) arrays, gets row k of the batch's
    Observation and TrackingErrors bit for bit, also off the path by up to 12 m with guesses far
    off (the nearest-sample search widens) and with negative speeds (clamped to 0)."""
    from reference.trajectories import get_trajectory

    path, p = get_trajectory(name).path, default_vehicle()
    rng = np.random.default_rng(5)
    m = 800
    s = rng.uniform(path.s_m[0], path.s_m[-1], m)
    far = rng.uniform(size=m) < 0.3
    off = np.where(far, rng.uniform(-12, 12, m), rng.uniform(-2, 2, m))
    x, y, psi_path = points_off_path(path, s, off)
    psi = psi_path + rng.uniform(-0.3, 0.3, m)
    v, r, d_p = rng.uniform(-1, 30, m), rng.uniform(-0.4, 0.4, m), rng.uniform(0, 8, m)
    guess = s + np.where(far, rng.uniform(-9, 9, m), rng.uniform(-2, 2, m))
    u_prev = rng.uniform(-1, 1, m)
    batch, berr = observe(path, p, x, y, psi, v, r, d_p, guess, 0.05, u_applied_prev=u_prev)
    for k in range(0, m, 7):
        sl = slice(k, k + 1)
        for args in ((x[sl], y[sl], psi[sl], v[sl], r[sl], d_p[sl], guess[sl]),
                     tuple(float(a[k]) for a in (x, y, psi, v, r, d_p, guess))):
            u_one = u_prev[sl] if np.shape(args[0]) else float(u_prev[k])
            one, err = observe(path, p, *args, 0.05, u_applied_prev=u_one)
            for f in fields(one):
                if f.name == "dt_s":
                    continue
                a, b = getattr(one, f.name), getattr(batch, f.name)[sl]
                assert a.shape == b.shape, f.name
                np.testing.assert_array_equal(a, b, err_msg=f.name)
            for f in fields(err):
                np.testing.assert_array_equal(getattr(err, f.name), getattr(berr, f.name)[sl], err_msg=f.name)


def _kernel_signatures() -> dict[str, int]:
    """Compiled signatures of every numba kernel of the modules a cycle runs."""
    from numba.core.registry import CPUDispatcher

    import controllers.command_limits
    import controllers.geometry
    import controllers.observe
    import controllers.speed_control

    mods = (controllers.geometry, controllers.observe, controllers.command_limits, controllers.speed_control)
    return {f"{m.__name__}.{k}": len(v.signatures) for m in mods for k, v in vars(m).items()
            if isinstance(v, CPUDispatcher)}


def test_warm_up_compiles_every_kernel_the_callers_need():
    """After warm_up, the 20 Hz loop's calls compile nothing (a compilation takes seconds inside a
    50 ms cycle): one pose as floats, ints, numpy scalars or (1,) arrays, with or without a guess,
    on an open or closed path. And no input type ever compiles a second signature of a kernel:
    (N,), strided, integer and 2-D arrays all reuse the one of each."""
    from controllers.command_limits import limit_command, max_rate_radps
    from controllers.geometry import feedforward, tracking_errors
    from controllers.observe import warm_up
    from controllers.speed_control import SpeedController, SpeedPlan
    from reference.trajectories import get_trajectory

    p = default_vehicle()
    trajectories = [get_trajectory(name) for name in ("T1", "C1")]
    warm_up()
    before = _kernel_signatures()
    assert before["controllers.geometry._observation_batch"] == 1
    for tr in trajectories:
        plan = SpeedPlan(tr.path.s_m, tr.speed_mps, closed=tr.path.closed)
        for args in ((1, 2, 0, 5, 0, 3, 4), (np.float64(1.0), 2.0, 0.0, 5.0, 0.0, 3.0, None),
                     tuple(np.array([a]) for a in (1.0, 2.0, 0.0, 5.0, 0.0, 3.0, 4.0))):
            observe(tr.path, p, *args, 0.05, u_applied_prev=0.0)
            observe(tr.path, p, *args, 0.05, ahead_samples=1, u_applied_prev=0.0)
        plan.reference(3, 2)
        plan.reference(3.0, np.float64(2.0))
    limit_command(p, 1, 0, 5, 0.05)
    limit_command(p, 1.0, np.float64(0.0), 5.0, 0.05)
    SpeedController(1).step(5, 0, 4, 0.05)
    assert _kernel_signatures() == before

    def every_call(xs, n):
        for tr in trajectories:
            path = tr.path
            args = xs[0], xs[1], 0.0, 5.0, 0.1, np.arange(n), np.arange(n)
            observe(path, p, *args, 0.05, u_applied_prev=0.0)
            tracking_errors(path, *args[:3], args[5], args[6])
            tracking_errors(path, *args[:3], args[5], None)
            path.project(args[0], args[1], args[6])
            path.project(args[0], args[1], None)
            path.nearest_sample(args[0], args[1], args[6], 10.0)
            path.evaluate(np.arange(n))
            path.curvature_at(np.arange(2 * n).reshape(2, n))
            SpeedPlan(path.s_m, tr.speed_mps, closed=path.closed).reference(xs[0], 2)
        feedforward(np.arange(2 * n).reshape(2, n), 2, 15, 8)
        wrap_angle(xs[0])
        limit_command(p, np.arange(n), 0.0, xs[0], 0.05)
        max_rate_radps(p, np.arange(n))
        SpeedController(n).step(np.arange(n), 0.0, 1.0, 0.05)

    path = trajectories[0].path
    every_call(np.stack([path.x_m[:40:2], path.y_m[:40:2]]), 20)  # rows of a 2-D array: strided views
    first = _kernel_signatures()
    every_call(np.stack([path.x_m[:800], path.y_m[:800]]).astype(np.float32), 800)
    assert _kernel_signatures() == first
    assert all(n <= 1 for n in first.values()), first  # inner kernels load with their callers: 0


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
