"""Path geometry on analytic straight, circle and clothoid (independent references: closed forms and
scipy's Fresnel integrals)."""

from dataclasses import fields

import numpy as np
import pytest
from scipy.special import fresnel

from controllers.geometry import FAST_WINDOW_M, Path, feedforward, tracking_errors, wrap_angle
from controllers.vehicle_params import default_vehicle
from tests.support.path_points import points_off_path


def _circle(radius=25.0, n=300, closed=True):
    s = np.linspace(0, 2 * np.pi * radius, n)
    th = s / radius
    return Path(s, radius * np.sin(th), radius - radius * np.cos(th), wrap_angle(th), np.full(n, 1 / radius), closed)


def _clothoid(c=0.002, length=60.0, n=241):
    s = np.linspace(0, length, n)
    scale = np.sqrt(np.pi / c)
    fs, fc = fresnel(s / scale)
    return Path(s, scale * fc, scale * fs, c * s * s / 2, c * s), c


def test_straight_exact():
    s = np.linspace(0, 100, 101)
    ang = 0.3
    p = Path(s, s * np.cos(ang), s * np.sin(ang), np.full(101, ang), np.zeros(101))
    rng = np.random.default_rng(0)
    sq, off = rng.uniform(1, 99, 50), rng.uniform(-4, 4, 50)
    x = sq * np.cos(ang) - off * np.sin(ang)
    y = sq * np.sin(ang) + off * np.cos(ang)
    psi = ang + rng.uniform(-0.5, 0.5, 50)
    e = tracking_errors(p, x, y, psi, np.zeros(50), s_guess=sq + rng.uniform(-3, 3, 50))
    np.testing.assert_allclose(e.e_y_cog_m, off, atol=1e-9)
    np.testing.assert_allclose(e.s_m, sq, atol=1e-9)
    np.testing.assert_allclose(e.e_psi_rad, psi - ang, atol=1e-12)
    np.testing.assert_allclose(e.kappa_1pm, 0.0, atol=1e-12)


def test_circle_exact_errors_and_preview():
    r = 25.0
    p = _circle(r)
    rng = np.random.default_rng(1)
    th = rng.uniform(0, 2 * np.pi, 80)
    off = rng.uniform(-3, 3, 80)  # + = left = towards the centre of this left-hand circle
    rr = r - off
    x, y = rr * np.sin(th), r - rr * np.cos(th)
    psi = th + rng.uniform(-0.3, 0.3, 80)
    dp = rng.uniform(0, 8, 80)
    e = tracking_errors(p, x, y, psi, dp, s_guess=None)
    np.testing.assert_allclose(e.e_y_cog_m, off, atol=1e-6)
    np.testing.assert_allclose(wrap_angle(e.e_psi_rad - (psi - th)), 0.0, atol=1e-6)
    np.testing.assert_allclose(e.kappa_1pm, 1 / r, atol=1e-9)
    # Preview point: its lateral error is r - distance from the centre.
    xp, yp = x + dp * np.cos(psi), y + dp * np.sin(psi)
    np.testing.assert_allclose(e.e_y_preview_m, r - np.hypot(xp, yp - r), atol=1e-6)


def test_clothoid_exact():
    p, c = _clothoid()
    rng = np.random.default_rng(2)
    sq = rng.uniform(2, 58, 60)
    off = rng.uniform(-3, 3, 60)
    scale = np.sqrt(np.pi / c)
    fs, fc = fresnel(sq / scale)
    psi_path = c * sq * sq / 2
    x = scale * fc - off * np.sin(psi_path)
    y = scale * fs + off * np.cos(psi_path)
    e = tracking_errors(p, x, y, psi_path + 0.1, np.zeros(60), s_guess=sq + 1.0)
    np.testing.assert_allclose(e.s_m, sq, atol=1e-6)
    np.testing.assert_allclose(e.e_y_cog_m, off, atol=1e-6)
    np.testing.assert_allclose(e.e_psi_rad, 0.1, atol=1e-6)
    np.testing.assert_allclose(e.kappa_1pm, c * sq, atol=1e-6)


def test_projection_continuous_across_closed_seam():
    r = 25.0
    p = _circle(r)
    length = p.length_m
    # Drive round the circle twice, 1 m inside, tracking s with the windowed search.
    th = np.linspace(0, 4 * np.pi, 2001)
    x, y = (r - 1) * np.sin(th), r - (r - 1) * np.cos(th)
    s_prev = np.zeros(1)
    unwrapped = []
    for xi, yi in zip(x, y, strict=True):
        pr = p.project(np.array([xi]), np.array([yi]), s_prev, window_m=10.0)
        np.testing.assert_allclose(pr.e_y_m, 1.0, atol=1e-6)
        ds = (pr.s_m - s_prev + length / 2) % length - length / 2
        unwrapped.append(ds[0])
        s_prev = pr.s_m
    steps = np.array(unwrapped[1:])
    np.testing.assert_allclose(steps, steps.mean(), atol=1e-6)  # no jump at the seam
    assert steps.mean() > 0


def test_window_keeps_the_right_branch_where_a_path_passes_near_itself():
    # A hairpin: out along y = 0, back along y = 4. A point at y = 1.5 near the start must stay
    # on the outbound branch when the previous projection was there.
    s1 = np.linspace(0, 50, 201)
    th = np.linspace(0, np.pi, 41)
    out = (s1, np.zeros_like(s1))
    arc = (50 + 2 * np.sin(th), 2 - 2 * np.cos(th))
    back = (50 - s1, np.full_like(s1, 4.0))
    x = np.concatenate([out[0], arc[0][1:], back[0][1:]])
    y = np.concatenate([out[1], arc[1][1:], back[1][1:]])
    d = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate([[0], np.cumsum(d)])
    psi = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    p = Path(s, x, y, psi, np.gradient(psi, s))
    pr = p.project(np.array([10.0]), np.array([2.5]), np.array([10.0]), window_m=10.0)
    assert pr.s_m[0] == pytest.approx(10.0, abs=1e-6)
    assert pr.e_y_m[0] == pytest.approx(2.5, abs=1e-6)


def test_feedforward_eq25():
    v = default_vehicle()
    k = np.array([0.0, 0.01, -0.05])
    expected = v.steering_ratio / v.max_steering_wheel_angle_rad * np.arctan(v.wheelbase_m * k)
    np.testing.assert_allclose(feedforward(k, v.wheelbase_m, v.steering_ratio, v.max_steering_wheel_angle_rad),
                               expected, rtol=1e-15)
    assert feedforward(np.array([10.0]), v.wheelbase_m, v.steering_ratio, v.max_steering_wheel_angle_rad)[0] == 1.0


def test_bad_paths_rejected():
    with pytest.raises(ValueError):
        Path(np.array([0.0, 0.0]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError):
        Path(np.array([0.0, 1.0]), np.array([0.0, np.nan]), np.zeros(2), np.zeros(2), np.zeros(2))


@pytest.mark.parametrize("narrow_m", [2.5, 1.0])
@pytest.mark.parametrize("name", ["T1", "T2", "T3", "T4", "T5", "T6", "C1"])
def test_narrow_first_search_finds_the_wide_searchs_sample(name, narrow_m):
    """The narrow-then-wide nearest-sample search against the plain +-10 m search, on the benchmark
    paths: points up to 3.5 m off the path (beyond the 3 m failure bound), guesses mostly within
    the narrow window (2.5 m: one 20 Hz step at 50 m/s; 1 m: the lockstep loop's predicted
    guesses), some far off, which must widen."""
    from reference.trajectories import get_trajectory

    p = get_trajectory(name).path
    rng = np.random.default_rng(len(name) + ord(name[-1]))
    m = 4000
    s = rng.uniform(p.s_m[0], p.s_m[-1], m)
    off = rng.uniform(-3.5, 3.5, m)
    x, y, _ = points_off_path(p, s, off)
    near = rng.uniform(-narrow_m, narrow_m, m)
    guess = s + np.where(rng.uniform(size=m) < 0.9, near, rng.uniform(-9.0, 9.0, m))
    fast = p.nearest_sample(x, y, guess, 10.0, fast_window_m=narrow_m)
    wide = p.nearest_sample(x, y, guess, 10.0, fast_window_m=None)
    np.testing.assert_array_equal(fast, wide)
    pf, pw = p.project(x, y, guess, fast_window_m=narrow_m), p.project(x, y, guess, fast_window_m=None)
    for a, b in ((pf.s_m, pw.s_m), (pf.e_y_m, pw.e_y_m), (pf.psi_path_rad, pw.psi_path_rad)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(pf.e_y_m, off, rtol=0, atol=1e-9)
    closed = p.closed
    ds = (pf.s_m - s + p.length_m / 2) % p.length_m - p.length_m / 2 if closed else pf.s_m - s
    np.testing.assert_allclose(ds, 0.0, atol=1e-9)


@pytest.mark.parametrize("guess_off_m", [0.0, 2.4, -2.4, 6.0, -8.0])
def test_projection_exact_on_arc_and_clothoid_from_near_and_far_guesses(guess_off_m):
    """Analytic references (circle, Fresnel clothoid) at guesses inside the narrow window and far
    outside it (the search widens): the projection is exact to 1e-9 m either way."""
    r = 25.0
    p = _circle(r)
    rng = np.random.default_rng(3)
    th = rng.uniform(0.5, 2 * np.pi - 0.5, 200)
    off = rng.uniform(-3, 3, 200)
    x, y = (r - off) * np.sin(th), r - (r - off) * np.cos(th)
    pr = p.project(x, y, th * r + guess_off_m)
    np.testing.assert_allclose(pr.s_m, th * r, atol=1e-9)
    np.testing.assert_allclose(pr.e_y_m, off, atol=1e-9)
    pc, c = _clothoid()
    sq = rng.uniform(9, 51, 200)
    scale = np.sqrt(np.pi / c)
    fs, fc = fresnel(sq / scale)
    psi_path = c * sq * sq / 2
    x, y = scale * fc - off * np.sin(psi_path), scale * fs + off * np.cos(psi_path)
    pr = pc.project(x, y, sq + guess_off_m)
    np.testing.assert_allclose(pr.s_m, sq, atol=1e-9)
    np.testing.assert_allclose(pr.e_y_m, off, atol=1e-9)
    np.testing.assert_allclose(pr.kappa_1pm, c * sq, atol=1e-9)


@pytest.mark.parametrize("name", ["T1", "T3", "T4", "T5", "C1"])
def test_two_newton_iterations_are_converged(name):
    """The default two iterations against four (converged to rounding) on the benchmark paths, and
    the foot point against the path evaluated at the returned s (orthogonality: the offset is
    perpendicular to the path's heading there)."""
    from reference.trajectories import get_trajectory

    p = get_trajectory(name).path
    rng = np.random.default_rng(11)
    m = 20000
    s = rng.uniform(p.s_m[0], p.s_m[-1], m)
    off = rng.uniform(-3.5, 3.5, m)
    x, y, _ = points_off_path(p, s, off)
    guess = s + rng.uniform(-2.5, 2.5, m)
    two, four = p.project(x, y, guess), p.project(x, y, guess, newton_iterations=4)
    np.testing.assert_allclose(two.s_m, four.s_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(two.e_y_m, four.e_y_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(two.e_y_m, off, rtol=0, atol=1e-9)
    fx, fy, fpsi, _ = p.evaluate(two.s_m)
    along = (x - fx) * np.cos(fpsi) + (y - fy) * np.sin(fpsi)
    np.testing.assert_allclose(along, 0.0, atol=1e-9)


def _poses_near_and_far(p, m, rng):
    """Poses near the path (within 3.5 m, guesses inside the narrow window) and far off it (up to
    12 m, guesses up to 9 m away: the nearest sample lies on the narrow window's edge, the search
    widens), plus the samples at the ends of an open path (the windows clip) or the seam of a closed
    one (they wrap)."""
    s = np.concatenate([rng.uniform(p.s_m[0], p.s_m[-1], m - 6), p.s_m[[0, 1, 2, -3, -2, -1]]])
    far = rng.uniform(size=m) < 0.3
    off = np.where(far, rng.uniform(-12.0, 12.0, m), rng.uniform(-3.5, 3.5, m))
    x, y, psi_path = points_off_path(p, s, off)
    guess = s + np.where(far, rng.uniform(-9.0, 9.0, m), rng.uniform(-2.5, 2.5, m))
    return x, y, psi_path, guess, far


@pytest.mark.parametrize("name", ["T1", "T6", "C1"])
def test_one_point_projection_equals_the_batch(name):
    """A single pose (the 20 Hz loop's case: floats, or (1,) arrays) gets row k of the batch of 800
    bit for bit: nearest sample, projection and tracking errors, for guesses inside the narrow
    window, far outside it (the search widens), none (whole path), and near the ends of open paths
    and the seam of C1. One kernel serves both; this pins that nothing specialises N = 1."""
    from reference.trajectories import get_trajectory

    p = get_trajectory(name).path
    rng = np.random.default_rng(7)
    m = 800
    x, y, psi_path, guess, far = _poses_near_and_far(p, m, rng)
    psi, d_p = psi_path + rng.uniform(-0.5, 0.5, m), rng.uniform(0.0, 12.0, m)
    for g in (guess, None):
        batch_i = p.nearest_sample(x, y, g, 10.0)
        wide_only = p.nearest_sample(x, y, g, 10.0, fast_window_m=None)
        if g is not None:  # the far poses do take the widened search somewhere
            narrow_only = p.nearest_sample(x, y, g, FAST_WINDOW_M, fast_window_m=None)
            assert np.any((narrow_only != wide_only) & far)
        np.testing.assert_array_equal(batch_i, wide_only)
        batch = p.project(x, y, g)
        errs = tracking_errors(p, x, y, psi, d_p, g)
        for k in range(0, m, 3):
            sl = slice(k, k + 1)
            gk = None if g is None else float(g[k])
            assert p.nearest_sample(float(x[k]), float(y[k]), gk, 10.0)[0] == batch_i[k]
            for one in (p.project(x[sl], y[sl], None if g is None else g[sl]), p.project(float(x[k]), float(y[k]), gk)):
                for f in fields(one):
                    assert getattr(one, f.name).shape == (1,)
                    assert getattr(one, f.name)[0] == getattr(batch, f.name)[k], f.name
            one = tracking_errors(p, float(x[k]), float(y[k]), float(psi[k]), float(d_p[k]), gk)
            for f in fields(one):
                assert getattr(one, f.name)[0] == getattr(errs, f.name)[k], f.name


def test_curvature_ahead_on_a_clothoid():
    """The clothoid's curvature is linear in s, kappa = c s: the profile ahead equals c (s + k ds)
    to rounding, and equals curvature_at on the same grid exactly (its segment search walks on
    from the previous point's segment; curvature_at bisects), also across C1's seam and past an
    open path's end."""
    p, c = _clothoid()
    rng = np.random.default_rng(4)
    s, ds = rng.uniform(0.0, 40.0, 50), rng.uniform(0.0, 0.6, 50)
    ahead = p.curvature_ahead(s, ds, 32)
    grid = s[:, None] + ds[:, None] * np.arange(32)[None, :]
    np.testing.assert_allclose(ahead, c * np.minimum(grid, p.s_m[-1]), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(ahead, p.curvature_at(grid))
    from reference.trajectories import get_trajectory

    for name in ("C1", "T2"):
        q = get_trajectory(name).path
        s = np.concatenate([rng.uniform(q.s_m[0], q.s_m[-1], 50), q.s_m[-1] - rng.uniform(0, 5, 10)])
        ds = rng.uniform(0.0, 3.0, 60)  # up to 12 samples a step: the walk gives up, bisects
        grid = s[:, None] + ds[:, None] * np.arange(32)[None, :]
        np.testing.assert_array_equal(q.curvature_ahead(s, ds, 32), q.curvature_at(grid))


@pytest.mark.parametrize("user_cache_writable", [True, False])
def test_kernels_run_from_a_read_only_install(tmp_path, user_cache_writable):
    """An installed wheel: the package's own __pycache__ cannot be written (here it is a file, which
    stops root too). numba then caches in the user's cache directory; where that cannot be written
    either, ``kernel`` compiles without a disk cache and says so once, instead of failing at import."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path as FsPath

    import controllers.elementwise

    pkg = tmp_path / "site" / "controllers"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    shutil.copy(controllers.elementwise.__file__, pkg / "elementwise.py")
    (pkg / "k.py").write_text("from controllers.elementwise import kernel\n\n\n@kernel\ndef f(x):\n    return x + 1.0\n"
                              "\n\n@kernel\ndef g(x):\n    return f(x) * 2.0\n")
    (pkg / "__pycache__").write_text("")
    home = tmp_path / "home"
    home.mkdir()
    if not user_cache_writable:
        (home / ".cache").write_text("")
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
    env.update(HOME=str(home), PYTHONPATH=str(tmp_path / "site"), PYTHONDONTWRITEBYTECODE="1")
    run = subprocess.run([sys.executable, "-c", "from controllers.k import g; print(g(1.0))"], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120, check=True)
    assert run.stdout.strip() == "4.0"
    cached = list(FsPath(home).glob(".cache/numba/**/*.nbi")) if user_cache_writable else []
    if user_cache_writable:
        assert len(cached) == 2 and "numba" not in run.stderr, run.stderr
    else:
        assert run.stderr.count("UserWarning: no writable numba cache directory") == 1, run.stderr
