"""latctl validate (issue #14): the logged drive's metrics next to the simulator's prediction, per
section. The logged drive here is the CAN stack in virtual time (latctl.virtual_time), whose agreement
with the lockstep bench tests/latctl/test_runner_equivalence.py establishes: so a prediction with the
right vehicle must agree, and one with a different car must not."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.cli import main
from latctl.virtual_time import run_virtual_time
from reference.metrics import evaluate_drive
from reference.trajectories import get_trajectory
from sim.validation import read_logged_drive, sections, validate
from vehicle_io.log_schema import TOPIC_CYCLE
from vehicle_io.mcap_read import DriveLog

P = default_vehicle()


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """T3 with lqr-1, sensor noise of seed 0 (the simulated run 0 meets the same stream: sim.sensors)."""
    path = tmp_path_factory.mktemp("validate") / "t3.mcap"
    run_virtual_time(get_trajectory("T3"), get_setup("lqr-1"), P, seed=0, log_path=path)
    return path


def test_sections_tile_the_path_and_clip_to_a_partial_drive():
    traj = get_trajectory("T3")
    secs = sections(traj)
    assert [s.kind for s in secs] == ["overall", "straight", "curve", "straight", "curve", "straight"]
    parts = sorted(secs[1:], key=lambda s: s.s_start_m)
    assert parts[0].s_start_m == 0.0 and math.isclose(parts[-1].s_end_m, traj.path.length_m)
    assert all(math.isclose(a.s_end_m, b.s_start_m) for a, b in zip(parts, parts[1:], strict=False))
    part = sections(traj, 0.0, 100.0)  # stopped in the first curve
    assert [(s.kind, s.s_end_m) for s in part] == [("overall", 100.0), ("straight", parts[0].s_end_m),
                                                   ("curve", 100.0)]


@pytest.mark.slow  # a 30 s logged drive in virtual time and 3 + 3 lockstep runs: ~15 s
def test_the_prediction_with_the_logged_car_agrees_and_with_another_car_does_not(logged):
    drive, _, rows = validate(logged, runs=3, seed=0)
    by = {(c.section.name, c.metric): c for c in rows}
    # the logged side is the log's own data: overall IAE/MLE as reference.metrics gives them from it
    c = DriveLog(logged).columns(TOPIC_CYCLE)
    ref = evaluate_drive(c["t_s"], c["e_y_cog_m"], c["u_fb"], np.asarray(c["straight"], bool),
                         np.asarray(c["engaged"], bool))
    assert by[("overall", "iae_m")].logged == pytest.approx(ref["iae_m"], rel=1e-12)
    assert by[("overall", "mle_m")].logged == pytest.approx(ref["mle_m"], rel=1e-12)
    # every section is there, and the run with the log's noise stream predicts it (runner equivalence: 5 %)
    assert {name for name, _ in by} == {"overall", "straight 1", "curve 1", "straight 2", "curve 2", "straight 3"}
    overall = by[("overall", "iae_m")]
    assert overall.simulated[0] == pytest.approx(overall.logged, rel=0.05)
    assert abs(overall.error_pct) < 25.0
    for name in ("curve 1", "curve 2"):
        assert by[(name, "iae_m")].simulated[0] == pytest.approx(by[(name, "iae_m")].logged, rel=0.10)
    # a car with half the cornering stiffness is a different car: its prediction misses the log
    soft = drive.vehicle.with_(cornering_stiffness_front_npr=0.5 * P.cornering_stiffness_front_npr,
                               cornering_stiffness_rear_npr=0.5 * P.cornering_stiffness_rear_npr)
    _, _, rows_soft = validate(logged, soft, runs=3, seed=0)
    curves_soft = [c for c in rows_soft if c.section.kind == "curve" and c.metric == "iae_m"]
    assert max(abs(c.error_pct) for c in curves_soft) > 25.0


def test_the_command_prints_a_table_and_json(logged, capsys, tmp_path):
    assert main(["validate", str(logged), "--runs", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["setup"] == "lqr-1" and out["trajectory"] == "T3" and len(out["rows"]) == 4 + 3 * 4 + 2 * 2
    fig = tmp_path / "v.png"
    assert main(["validate", str(logged), "--runs", "1", "--plot", str(fig)]) == 0
    text = capsys.readouterr().out
    assert "straight 2" in text and "curve 1" in text and fig.stat().st_size > 10_000


def test_bad_input_is_one_line(tmp_path, capsys, logged):
    cases = [([str(tmp_path / "none.mcap")], "no such log file"),
             ([str(logged), "--runs", "0"], "--runs must be >= 1")]
    garbage = tmp_path / "g.mcap"
    garbage.write_bytes(b"not an mcap at all")
    cases.append(([str(garbage)], "g.mcap"))
    for argv, want in cases:
        assert main(["validate", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert want in err and "\n" not in err and "Traceback" not in err, err


def test_a_log_without_run_metadata_says_so(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "bare.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    from vehicle_io.mcap_read import LogError

    with pytest.raises(LogError, match="no 'controller' in its run metadata"):
        read_logged_drive(path)
