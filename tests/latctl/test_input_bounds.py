"""The bounds put on user input by issue #17 ("Also found"), at the place that owns each rule: a
value beyond its bound is a one-line ValueError naming the value, and the bound itself still works.
The command-line side (one line, exit status 2) is in tests/latctl/test_cli_errors.py.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controllers.family_params import MAX_HP
from controllers.geometry import Path
from controllers.interface import Setup
from controllers.observe import AHEAD_SAMPLES
from controllers.registry import load_setups, make_controller
from controllers.vehicle_params import default_vehicle
from latctl.soak import SoakConfig, SoakResult, soak_checks
from reference.criteria import FAIL_LATERAL_ERROR_M, check_initial_offset
from reference.trajectories import (
    CHORD_TOLERANCE,
    MAX_CLOSING_GAP_M,
    MAX_DURATION_S,
    MAX_KAPPA_1PM,
    MAX_LAT_ACCEL_MPS2,
    MAX_SPEED_MPS,
    SpeedLimits,
    Straight,
    Trajectory,
    Turn,
    build_path,
    closed_circuit,
)
from sim.closed_loop import simulate
from sim.faults import COUNTER_MODULUS, MAX_CAN_FRAMES_PER_S, parse_fault
from sim.robustness import load_success
from sim.sensors import SensorConfig
from sim.tuning import TuneConfig, load_front
from tests.sim.test_faults import run_node
from tests.support.trajectories import straight_trajectory

VEH = default_vehicle()


def one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert msg and "\n" not in msg
    return msg


# --- controller setups ----------------------------------------------------------------------------


def _nlmpc(hp: int, hc: int = 3) -> Setup:
    return Setup(f"nlmpc-hp{hp}", "nlmpc", {"hp": hp, "hc": hc, "w_du": 225.0}, 0.0, 0.4)


@pytest.mark.slow
def test_the_longest_horizon_is_what_the_observation_carries_and_it_still_drives():
    """hp reads curvature samples 0..hp of the Observation, so MAX_HP = AHEAD_SAMPLES - 1 (31 >
    Table 3's 21). At the bound the MPC builds and tracks a straight from a 0.5 m offset (the car
    converges: |e_y| at the end well below the start); one more sample is refused before any
    hp x hp array is allocated."""
    assert MAX_HP == AHEAD_SAMPLES - 1 >= 21
    r = simulate(straight_trajectory(80.0, 10.0), _nlmpc(MAX_HP),
                 initial_offset_m=0.5, sensors=SensorConfig(enabled=False))
    e = r.series("e_y_cog_m", 0)
    assert r.success[0] and np.all(np.isfinite(e)) and abs(e[-1]) < 0.1
    for hp in (MAX_HP + 1, 100_000, 0):
        with pytest.raises(ValueError, match=f"hp must be a whole number in 1..{MAX_HP}") as exc:
            make_controller(_nlmpc(hp, hc=1), VEH)
        one_line(exc)


def test_a_presets_file_is_checked_when_read(tmp_path):
    """A preset with a bad value fails when the file is loaded (not when a run starts), whichever
    setup is asked for."""
    f = tmp_path / "p.toml"
    f.write_text('[m]\nkind = "nlmpc"\n[m.params]\nhp = 32\nhc = 3\nw_du = 1.0\n')
    with pytest.raises(ValueError, match=r"p.toml: setup 'm': hp must be a whole number in 1\.\.31 \(got 32\)") as exc:
        load_setups(f)
    one_line(exc)
    f.write_text(f'[m]\nkind = "nlmpc"\n[m.params]\nhp = {MAX_HP}\nhc = {MAX_HP}\nw_du = 0.0\n')
    assert load_setups(f)["m"].params["hp"] == MAX_HP  # both bounds, and w_du = 0


LQR_REST = {"q2": 0.0002, "q3": 0.001, "q4": 0.0002, "n_lqr": 6.158}


@pytest.mark.parametrize("q,match", [({"q1": math.nan}, "q1 must be a finite number > 0"),
                                     ({"q4": math.inf}, "q4 must be a finite number >= 0"),
                                     ({"q2": -1e-9}, "q2 must be a finite number >= 0"),
                                     ({"q1": 0.0}, "q1 must be a finite number > 0")])
def test_lqr_weights_must_be_finite_and_weigh_the_lateral_error(q, match):
    """Q = diag(q1..q4) must be finite and positive semi-definite for the DARE (Eq. 9), and q1 > 0:
    with q1 = 0 the closed loop keeps a pole at z = 1 (e_y is never corrected) or python-control
    finds no solution. NaN used to reach python-control and end in its ControlArgument."""
    with pytest.raises(ValueError, match=match) as exc:
        make_controller(Setup("lqr-x", "lqr", {"q1": 0.002, **LQR_REST, **q}), VEH)
    one_line(exc)


@pytest.mark.slow
def test_lqr_weights_at_their_bounds_still_stabilize():
    """q2 = q3 = q4 = 0 (their bound) with a small q1 > 0: every grid speed's closed loop
    A - B K has all poles strictly inside the unit circle."""
    from controllers.linear_model import discretize

    ctl = make_controller(Setup("lqr-0", "lqr", {"q1": 1e-6, "q2": 0.0, "q3": 0.0, "q4": 0.0, "n_lqr": 6.0}), VEH)
    m = discretize(VEH, ctl.speed_grid_mps, 0.05)
    radius = max(np.abs(np.linalg.eigvals(a - np.outer(b, k))).max()
                 for a, b, k in zip(m.a, m.b, ctl.table, strict=True))
    assert np.all(np.isfinite(ctl.table)) and radius < 1.0


@pytest.mark.parametrize("key", ["preview_distance_m", "preview_time_s"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -0.1])
def test_preview_must_be_finite_and_ahead(key, value):
    with pytest.raises(ValueError, match=f"{key} must be a finite number >= 0") as exc:
        Setup("pid-x", "pid", {"kp": 0.1, "kd": 0.0, "n_pid": 8.0}, **{key: value})
    one_line(exc)
    assert Setup("pid-x", "pid", {"kp": 0.1, "kd": 0.0, "n_pid": 8.0}, **{key: 0.0}).preview_m(10.0) == 0.0  # the bound


def test_a_nan_gain_in_any_family_is_refused():
    with pytest.raises(ValueError, match="kd must be a finite number >= 0") as exc:
        Setup("mfc-x", "mfc", {"kp": 0.0, "kd": math.nan, "alpha": 300.0})
    one_line(exc)


# --- path CSVs / trajectories ---------------------------------------------------------------------


def _straight(length_m: float = 50.0, spacing_m: float = 0.25) -> Path:
    return build_path([Straight(length_m)], length_m, spacing_m)


def _traj(path: Path, v) -> Trajectory:
    v = np.broadcast_to(np.asarray(v, dtype=float), path.s_m.shape).copy()
    return Trajectory("x", "test", path, v, SpeedLimits(10.0, 1.0, 1.0, 1.0))


def _with(path: Path, **arrays) -> Path:
    a = {k: getattr(path, k).copy() for k in ("s_m", "x_m", "y_m", "psi_rad", "kappa_1pm")}
    a.update(arrays)
    return Path(**a, closed=path.closed)


def test_speeds_zero_on_a_segment_are_refused_a_stop_at_one_sample_is_not():
    """Zero on both ends of a segment: the car never gets past (infinite planned time, which
    preallocated 211 GiB). Zero at the ends of the path or at one sample: finite, allowed."""
    p = _straight()
    v = np.full(p.n_samples, 5.0)
    v[0] = v[-1] = v[40] = 0.0
    assert _traj(p, v).duration_s < 50.0 / 5.0 + 1.0
    v[41] = 0.0
    with pytest.raises(ValueError, match="planned speed 0 from s = 10.00 to 10.25 m") as exc:
        _traj(p, v)
    one_line(exc)


def test_the_planned_duration_is_bounded():
    """Constant speed v over L: duration L / v, allowed up to MAX_DURATION_S."""
    p = _straight(100.0, 1.0)
    assert _traj(p, 100.0 / (0.99 * MAX_DURATION_S)).duration_s == pytest.approx(0.99 * MAX_DURATION_S)
    with pytest.raises(ValueError, match="planned duration") as exc:
        _traj(p, 100.0 / (1.01 * MAX_DURATION_S))
    one_line(exc)


def test_the_planned_speed_is_bounded():
    p = _straight()
    assert _traj(p, MAX_SPEED_MPS).duration_s == pytest.approx(50.0 / MAX_SPEED_MPS)
    v = np.full(p.n_samples, 10.0)
    v[7] = 1e4  # a spike in the v column
    with pytest.raises(ValueError, match="planned speed 1e\\+04 m/s at s = 1.75 m above 40 m/s") as exc:
        _traj(p, v)
    one_line(exc)


def test_the_planned_lateral_acceleration_is_bounded():
    """v^2 kappa on an arc of radius 50 m: at sqrt(MAX_LAT_ACCEL * 50) m/s allowed, 5 % faster not."""
    p = build_path([Straight(5.0), Turn(90.0, 50.0, 5.0), Straight(5.0)], 100.0)
    v_max = math.sqrt(MAX_LAT_ACCEL_MPS2 * 50.0) * (1.0 - 1e-9)
    _traj(p, v_max)
    with pytest.raises(ValueError, match="planned lateral acceleration 13.2 m/s") as exc:
        _traj(p, 1.05 * v_max)
    one_line(exc)


def test_a_sample_off_its_arc_length_is_a_jump():
    """Moving sample i sideways by d makes both its chords sqrt(ds^2 + d^2); the rule allows
    |chord - ds| <= rel * ds + extra (CHORD_TOLERANCE). Just inside: accepted; just outside or the
    500 m spike of the issue: refused with the samples and the distance."""
    p = _straight()
    ds = float(p.s_m[1] - p.s_m[0])
    rel, extra = CHORD_TOLERANCE
    d_max = math.sqrt((ds + rel * ds + extra) ** 2 - ds**2)
    for d, ok in ((0.99 * d_max, True), (1.01 * d_max, False), (500.0, False)):
        y = p.y_m.copy()
        y[80] += d
        if ok:
            _traj(_with(p, y_m=y), 5.0)
            continue
        with pytest.raises(ValueError, match="samples 79 and 80") as exc:
            _traj(_with(p, y_m=y), 5.0)
        one_line(exc)


def test_curvature_beyond_a_car_is_refused_at_the_bound_it_is_not():
    """An arc of radius 1 / MAX_KAPPA_1PM (3.3 m: tighter than any car turns) is allowed, 5 %
    tighter is not; a heading column that turns by 1 rad within one 0.25 m step is refused too."""
    def turn(radius_m):
        return build_path([Straight(5.0), Turn(90.0, radius_m, 1.0), Straight(5.0)], 20.0)

    _traj(turn(1.0 / MAX_KAPPA_1PM * (1.0 + 1e-9)), 3.0)
    with pytest.raises(ValueError, match="beyond what a car can drive") as exc:
        _traj(turn(1.0 / MAX_KAPPA_1PM / 1.05), 3.0)
    one_line(exc)
    p = _straight()
    psi = p.psi_rad.copy()
    psi[100:] += 1.0
    with pytest.raises(ValueError, match="heading turns 4 rad/m") as exc:
        _traj(_with(p, psi_rad=psi), 5.0)
    one_line(exc)


def test_closed_means_the_path_ends_where_it_starts():
    """C1 closes exactly; a last sample moved by half the allowed gap still loads; an open path
    marked closed is refused with its gap."""
    c1 = closed_circuit("C1")
    x = c1.path.x_m.copy()
    x[-1] += 0.5 * MAX_CLOSING_GAP_M
    Trajectory("c", "test", _with(c1.path, x_m=x), c1.speed_mps, c1.limits)
    p = _straight()
    open_marked = Path(p.s_m, p.x_m, p.y_m, p.psi_rad, p.kappa_1pm, closed=True)
    with pytest.raises(ValueError, match="closed=1 but the path ends 50 m from its start") as exc:
        _traj(open_marked, 5.0)
    one_line(exc)


def test_bad_speed_limits_in_a_path_header(tmp_path):
    f = tmp_path / "p.csv"
    _traj(_straight(), 5.0).to_csv(f)
    f.write_text(f.read_text().replace("max_accel_mps2=1.0", "max_accel_mps2=nan"))
    with pytest.raises(ValueError, match="max_accel_mps2 must be finite and > 0") as exc:
        Trajectory.from_csv(f)
    one_line(exc)


# --- the initial offset of a simulation -------------------------------------------------------------


def test_the_initial_offset_is_below_the_failure_threshold():
    """A run fails at |e_y| >= 3 m (§5.3): a start there has no step to measure (it used to end in
    't_s: needs at least 2 strictly increasing time stamps'). Just inside, the run runs."""
    for bad in (FAIL_LATERAL_ERROR_M, -FAIL_LATERAL_ERROR_M, 3.5, math.nan, math.inf):
        with pytest.raises(ValueError, match="|offset| < 3 m") as exc:
            check_initial_offset(bad, "--offset")
        one_line(exc)
    r = simulate(straight_trajectory(60.0, 10.0),
                 Setup("p", "p", {"kp": 0.12}, 2.0, 0.7), initial_offset_m=0.99 * FAIL_LATERAL_ERROR_M,
                 sensors=SensorConfig(enabled=False))
    assert len(r.t_s) > 2 and math.isfinite(r.metrics()[0]["iae_m"])


# --- tuning campaign files ------------------------------------------------------------------------


def test_tune_counts_say_what_is_wrong_and_the_bound_works():
    with pytest.raises(ValueError, match="--budget -5: must be at least 2") as exc:
        TuneConfig("pid", budget=-5)
    one_line(exc)
    with pytest.raises(ValueError, match="--pop-size 1: must be at least 2"):
        TuneConfig("pid", pop_size=1)
    assert TuneConfig("pid", budget=2, pop_size=2).population == 2


@pytest.mark.parametrize("meta,words", [
    ('{"campaign": 5}', "field campaign must be an object (got 5)"),
    ("[1]", "expected a JSON object"),
    ("{", "not valid JSON"),
    ('{"campaign": {"controller": "pid"}}', "field campaign.trajectories must be a list of strings (got None)"),
])
def test_a_bad_tune_json_names_the_file_and_the_field(tmp_path, meta, words):
    (tmp_path / "tune.json").write_text(meta)
    with pytest.raises(ValueError, match="tune.json: ") as exc:
        load_front(tmp_path)
    assert words in one_line(exc)


def _campaign(tmp_path, **change):
    camp = {**TuneConfig("pid", budget=10, pop_size=4).describe(), **change}
    (tmp_path / "tune.json").write_text(json.dumps({"campaign": camp}))


def test_campaign_fields_of_the_wrong_type(tmp_path):
    _campaign(tmp_path, budget=True)
    with pytest.raises(ValueError, match="field campaign.budget must be an integer"):
        load_front(tmp_path)
    _campaign(tmp_path, budget=-5)
    with pytest.raises(ValueError, match="campaign: --budget -5"):
        load_front(tmp_path)


def test_a_bad_front_csv_cell_names_the_file_the_line_and_the_field(tmp_path):
    _campaign(tmp_path)
    cfg = TuneConfig("pid", budget=10, pop_size=4)
    cols = ["point", *cfg.fieldnames()]
    row = {c: "0" for c in cols} | {"job": "g0i0", "kp": "abc"}
    (tmp_path / "front.csv").write_text(",".join(cols) + "\n" + ",".join(row[c] for c in cols) + "\n")
    with pytest.raises(ValueError, match=r"front.csv: line 2: field 'kp': 'abc' is not a valid value") as exc:
        load_front(tmp_path)
    one_line(exc)
    (tmp_path / "front.csv").write_text("point\n1\n")
    with pytest.raises(ValueError, match="front.csv: line 2: no field 'generation'"):
        load_front(tmp_path)
    row["kp"] = "nan"
    (tmp_path / "front.csv").write_text(",".join(cols) + "\n" + ",".join(row[c] for c in cols) + "\n")
    with pytest.raises(ValueError, match="field 'kp': 'nan'"):
        load_front(tmp_path)
    row["kp"] = "0.1"
    (tmp_path / "front.csv").write_text(",".join(cols) + "\n" + ",".join(row[c] for c in cols) + "\n")
    assert load_front(tmp_path)[1][0]["kp"] == 0.1


def test_a_bad_robustness_csv_names_the_line(tmp_path):
    (tmp_path / "robustness.csv").write_text("point,success_rate\n1,0.5\n2,1.5\n")
    with pytest.raises(ValueError, match="robustness.csv: line 3: success_rate 1.5 outside 0..1"):
        load_success(tmp_path)
    (tmp_path / "robustness.csv").write_text("point,success_rate\nx,0.5\n")
    with pytest.raises(ValueError, match="line 2: needs an integer point"):
        load_success(tmp_path)


# --- fault parameters -----------------------------------------------------------------------------


def test_garbage_rate_is_capped_at_what_a_can_bus_carries():
    """1 Mbit/s / 47 bit times (shortest classic frame + intermission) = 21277 frames/s. At the cap
    a 0.1 s window puts cap * 0.1 frames on the bus (the tick-wise debt, +-1); above it: refused."""
    assert MAX_CAN_FRAMES_PER_S == pytest.approx(21276.6, abs=0.1)
    node, _, _ = run_node([f"can_garbage:rate={MAX_CAN_FRAMES_PER_S!r}@1s+0.1s"], duration=1.3)
    assert abs(node.faults.garbage_sent - 0.1 * MAX_CAN_FRAMES_PER_S) <= 1
    for rate in ("21277", "1e9"):
        with pytest.raises(ValueError, match="rate must be <= 21276.6") as exc:
            parse_fault(f"can_garbage:rate={rate}@1s")
        one_line(exc)


def test_counter_skip_by_must_change_the_4_bit_counter():
    """The COUNTER steps by 1 + by (mod 16): by = 16 is a step of 1, no fault at all. by = 15, the
    bound, makes the counter repeat (step 0), which a receiver sees."""
    for by, words in (("16", "a skip of 16 wraps"), ("32", "a skip of 32 wraps"), ("0", "1..15"),
                      ("1.5", "whole number")):
        with pytest.raises(ValueError, match=words) as exc:
            parse_fault(f"can_counter_skip:by={by}@1s")
        one_line(exc)
    assert parse_fault("can_counter_skip:by=2.0@1s").params["by"] == 2  # a TOML float that is whole
    node, bus, _ = run_node([f"can_counter_skip:msg=IMU,by={COUNTER_MODULUS - 1}@1s+1s"], duration=2.5)
    from tests.sim.test_faults import CODEC

    ctr = [CODEC.decode(m).counter for _, m in bus.of("IMU")]
    steps = np.mod(np.diff(ctr), COUNTER_MODULUS)
    assert node.faults.frames[("can_counter_skip", "IMU")] == np.sum(steps == 0) > 0


# --- soak checks ----------------------------------------------------------------------------------


def test_a_soak_figure_that_is_nan_fails_its_check():
    """NaN > bound is False, so `not figure > bound` passed figures that were never measured (a
    warm-up longer than the run). Each NaN figure fails; the same figure at its bound passes."""
    cfg = SoakConfig(trace_memory=True)
    figures = {"rss_growth": ("rss_growth_mb", cfg.rss_growth_bound_mb),
               "blocks_growth": ("blocks_leak", cfg.blocks_growth_bound),
               "lateral_error": ("mle_m", cfg.max_lateral_error_m),
               "traced_growth": ("traced_growth_mb", cfg.traced_growth_bound_mb),
               "engaged": ("engaged_fraction", cfg.min_engaged_fraction)}
    for check, (attr, bound) in figures.items():
        base = {a: 0.5 * b for a, b in figures.values()} | {"engaged_fraction": 1.0}
        for value, ok in ((bound, True), (math.nan, False)):
            trial = SoakResult(cfg, cycles=100, **{**base, attr: value})
            assert soak_checks(trial, cfg)[check] is ok, (check, value)
