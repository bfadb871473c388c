"""Setup selection of §5.4 on hand-made fronts whose answer is fixed by construction."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from controllers.registry import load_setups
from sim.campaign import write_csv
from sim.selection import presets_toml, select_setups
from sim.tuning import TuneConfig

# (IAE, M_eps, M_zeta, success). Qualifying points sorted by IAE are 0..11.
FRONT = [
    (0.05, 0.24, 0.1, 1.0),   # 0  lowest five IAE: 0..4
    (0.06, 0.20, 0.1, 1.0),   # 1
    (0.07, 0.15, 0.1, 1.0),   # 2  <- Setup 1: lowest M_eps of 0..4
    (0.08, 0.18, 0.1, 1.0),   # 3
    (0.09, 0.17, 0.1, 1.0),   # 4
    (0.10, 0.14, 0.1, 1.0),   # 5  lower M_eps than 2 but 6th by IAE: not a Setup-1 candidate
    (0.15, 0.10, 0.1, 0.95),  # 6  <- Setup 2: 7e-4 from the bisector (next best: point 5, 6e-2)
    (0.20, 0.05, 0.1, 1.0),   # 7  highest five IAE: 7..11
    (0.25, 0.04, 0.1, 1.0),   # 8
    (0.28, 0.035, 0.1, 1.0),  # 9
    (0.30, 0.015, 0.1, 1.0),  # 10 <- Setup 3: lowest M_eps of 7..11
    (0.32, 0.02, 0.1, 1.0),   # 11
    (0.33, 0.001, 0.1, 0.85),  # 12 below 90 % success: out
    (0.40, 0.0005, 0.1, 1.0),  # 13 IAE beyond 0.35 m: out
    (0.20, 0.1345, 0.1, 0.5),  # 14 on the bisector, but 50 % success: out
    (0.12, 0.08, 0.80, 1.0),   # 15 M_zeta beyond 0.7: out
    (0.11, 0.26, 0.1, 1.0),    # 16 M_eps beyond 0.25: out
]


def _arrays(front):
    a = np.array(front, dtype=float)
    return a[:, 0], a[:, 1], a[:, 2], a[:, 3]


def _bisector_distance(p, a, b):
    """Reference by angles: |p| sin(|angle(p) - mean of the angles of a and b|)."""
    ang = lambda v: math.atan2(v[1], v[0])  # noqa: E731
    mid = 0.5 * (ang(a) + ang(b))
    return math.hypot(*p) * abs(math.sin(ang(p) - mid))


def test_selection_picks_the_constructed_points():
    sel = select_setups(*_arrays(FRONT))
    assert sel.setups == (2, 6, 10)
    assert set(sel.candidates) == set(range(12))
    # Setup 2 is the closest qualifying point to the bisector, by an independent angle computation
    a, b = FRONT[2][:2], FRONT[10][:2]
    d = {i: _bisector_distance(FRONT[i][:2], a, b) for i in sel.candidates if i not in (2, 10)}
    assert min(d, key=d.get) == 6 and d[6] < 1e-3 < 0.01 < sorted(d.values())[1]
    assert math.atan2(sel.bisector[1], sel.bisector[0]) == pytest.approx(0.5 * (math.atan2(a[1], a[0])
                                                                               + math.atan2(b[1], b[0])))


def test_success_threshold_changes_the_answer():
    # with 80 % allowed, point 12 joins the top five by IAE and has the lowest M_eps there
    assert select_setups(*_arrays(FRONT), min_success=0.8).setups[2] == 12
    # with 100 % required, point 6 drops out and Setup 2 moves to the next closest
    assert select_setups(*_arrays(FRONT), min_success=1.0).setups[1] != 6


def test_few_candidates_still_give_three_distinct_setups():
    small = [(0.10, 0.05, 0.1, 1.0), (0.20, 0.04, 0.1, 1.0), (0.30, 0.10, 0.1, 1.0)]
    s1, s2, s3 = select_setups(*_arrays(small)).setups
    # all three are in both groups of five: Setup 1 = min M_eps (1), Setup 3 = min M_eps of the rest (0)
    assert (s1, s3) == (1, 0) and s2 == 2


def test_fewer_than_three_is_a_clear_error():
    two = FRONT[:2] + FRONT[12:]
    with pytest.raises(ValueError, match=r"only 2 front point\(s\) lie in the work zone"):
        select_setups(*_arrays(two))


def _fake_campaign(d, front):
    """A tune directory by hand: tune.json, front.csv (PID parameters), robustness.csv."""
    cfg = TuneConfig("pid", ("T1", "T5", "T6"), budget=50, pop_size=10, seed=7)
    (d / "tune.json").write_text(json.dumps({"campaign": cfg.describe(), "status": "done"}))
    rows = []
    for k, (iae, eps, zeta, _) in enumerate(front):
        row = {"point": k, "generation": 0, "index": k, "job": "g0i0", "kp": 0.1 + 0.01 * k, "ki": 0.0,
               "kd": 0.02 + 0.001 * k, "n_pid": 5.0 + k, "preview_distance_m": 0.1 * k, "preview_time_s": 0.4,
               "iae_m": iae, "m_eps": eps, "m_zeta": zeta, "success": True}
        for t in cfg.trajectories:
            row.update({f"{t}:iae_m": iae, f"{t}:mle_m": 1.0, f"{t}:m_eps": eps, f"{t}:m_zeta": zeta,
                        f"{t}:success": True, f"{t}:progress": 1.0})
        rows.append(row)
    write_csv(d / "front.csv", ["point"] + cfg.fieldnames(), rows)
    write_csv(d / "robustness.csv", ["point", "success_rate"],
              [{"point": k, "success_rate": f[3]} for k, f in enumerate(front)])
    return rows


def _select_cli(argv):
    from latctl.commands import select

    parser = argparse.ArgumentParser()
    select.add_parser(parser.add_subparsers())
    args = parser.parse_args(["select", *argv])
    return args.func(args)


def test_select_command_writes_loadable_presets(tmp_path, capsys):
    rows = _fake_campaign(tmp_path, FRONT)
    assert _select_cli(["--front", str(tmp_path), "--name-prefix", "pid-mine"]) == 0
    setups = load_setups(tmp_path / "presets.toml")
    assert sorted(setups) == ["pid-mine-1", "pid-mine-2", "pid-mine-3"]
    for name, i in zip(["pid-mine-1", "pid-mine-2", "pid-mine-3"], (2, 6, 10), strict=True):
        s, r = setups[name], rows[i]
        assert s.kind == "pid"
        assert s.params == {"kp": r["kp"], "ki": r["ki"], "kd": r["kd"], "n_pid": r["n_pid"]}
        assert (s.preview_distance_m, s.preview_time_s) == (r["preview_distance_m"], r["preview_time_s"])
    meta = json.loads((tmp_path / "selection.json").read_text())
    assert [s["point"] for s in meta["setups"]] == [2, 6, 10]
    assert (tmp_path / "selection.png").stat().st_size > 1000
    out = capsys.readouterr().out
    assert "pid-mine-2: point 6" in out
    # each selected setup is printed next to the paper's setup of the same number (Table 3)
    paper = load_setups()["pid-2"]
    assert f"Table 3 pid-2: kp={paper.params['kp']:.4g}" in out


def test_select_command_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="tune.json"):
        _select_cli(["--front", str(tmp_path)])
    _fake_campaign(tmp_path, FRONT[:2] + FRONT[12:])
    with pytest.raises(ValueError, match="only 2 front point"):
        _select_cli(["--front", str(tmp_path)])


def test_presets_toml_round_trip_and_names(tmp_path):
    from controllers.interface import Setup

    s = Setup("nlmpc-x-1", "nlmpc", {"hp": 12, "hc": 3, "w_du": 20.5}, 0.25, 0.4)
    (tmp_path / "p.toml").write_text(presets_toml([s], "a header\non two lines"))
    assert load_setups(tmp_path / "p.toml") == {"nlmpc-x-1": s}
    with pytest.raises(ValueError, match="letters, digits"):
        presets_toml([Setup("bad name", "p", {"kp": 0.1})])
