"""Tuning campaign (§5.2): a tiny NSGA-II run on a short trajectory with the cheap P baseline.

Checked: the written front is non-dominated (pairwise, by hand) and complete (every successful
evaluation is weakly dominated by a front point), parameters stay inside their bounds (integers
integral), the budget is respected, and an interrupted campaign resumed from evaluations.csv (also
with a torn last line) ends with the same files as an uninterrupted one.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim.campaign import Executor, read_csv
from sim.tuning import OBJECTIVES, PARAM_SPACES, PENALTY, TuneConfig, load_front, tune


@pytest.fixture(scope="module")
def cfg(short_trajectory_csv) -> TuneConfig:
    return TuneConfig("p", (short_trajectory_csv,), budget=8, pop_size=4, batch=2, seed=3, initial=("p-1",))


@pytest.fixture(scope="module")
def reference(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    with Executor(workers=1) as ex:
        res = tune(cfg, out, executor=ex, show_progress=False, figures=True)
    return out, res


def _f(rows) -> np.ndarray:
    return np.array([[float(r[k]) for k in OBJECTIVES] for r in rows])


@pytest.mark.slow
def test_front_is_non_dominated_complete_and_in_bounds(cfg, reference):
    out, res = reference
    assert len(res.evaluations) == cfg.budget
    assert sorted({r["generation"] for r in res.evaluations}) == [0, 1]
    front = read_csv(out / "front.csv")
    assert front, "a P controller on a gentle path must succeed somewhere in its box"
    f = _f(front)
    for i in range(len(f)):
        for j in range(len(f)):
            if i != j:
                assert not (np.all(f[j] <= f[i]) and np.any(f[j] < f[i])), f"front point {j} dominates {i}"
    ok = [r for r in res.evaluations if r["success"]]
    for g in _f(ok):  # completeness: nothing successful lies outside the front's dominance
        assert np.any(np.all(f <= g + 1e-15, axis=1))
    assert np.all(f < PENALTY)  # failures (penalized) never reach the front
    for p in PARAM_SPACES["p"]:
        vals = np.array([float(r[p.name]) for r in read_csv(out / "evaluations.csv")])
        assert np.all((vals >= p.low) & (vals <= p.high)), p.name
    zone = read_csv(out / "work_zone.csv")
    assert [r["point"] for r in zone] == [r["point"] for r in front
                                          if float(r["iae_m"]) < 0.35 and float(r["m_eps"]) < 0.25
                                          and float(r["m_zeta"]) < 0.7]
    meta = json.loads((out / "tune.json").read_text())
    assert meta["status"] == "done" and meta["campaign"]["algorithm"]["name"].startswith("NSGA-II")
    assert (out / "pareto_front.png").stat().st_size > 1000


@pytest.mark.slow
def test_objectives_are_the_per_trajectory_metrics(cfg, reference):
    _, res = reference
    t = cfg.trajectories[0]
    for r in res.evaluations:
        if r[f"{t}:success"]:
            assert [r[k] for k in OBJECTIVES] == [r[f"{t}:{k}"] for k in OBJECTIVES]
        else:  # penalty graded by the distance driven
            assert r["iae_m"] == pytest.approx(PENALTY * (2.0 - r[f"{t}:progress"]))


@pytest.mark.slow
def test_initial_presets_enter_generation_0(cfg, reference):
    from controllers.registry import get_setup

    _, res = reference
    first = res.evaluations[0]
    s = get_setup("p-1")
    assert (first["generation"], first["index"]) == (0, 0)
    assert first["kp"] == pytest.approx(s.params["kp"], rel=1e-12)
    assert (first["preview_distance_m"], first["preview_time_s"]) == (s.preview_distance_m, s.preview_time_s)
    with pytest.raises(ValueError, match="is a pid, not a p"):
        tune(TuneConfig("p", cfg.trajectories, budget=4, pop_size=2, initial=("pid-1",)), "unused-dir-never-written")


@pytest.mark.slow
def test_load_front_round_trips(cfg, reference):
    out, res = reference
    cfg2, front = load_front(out)
    assert cfg2 == cfg
    assert [r["point"] for r in front] == [r["point"] for r in res.front]
    assert [r["kp"] for r in front] == [r["kp"] for r in res.front]


@pytest.mark.slow
def test_interrupted_campaign_resumes_to_the_same_result(cfg, reference, tmp_path):
    ref_out, _ = reference
    seen = []

    def stop_after_5(row):
        seen.append(row)
        if len(seen) == 5:
            raise KeyboardInterrupt("simulated interruption")

    with Executor(workers=1) as ex:
        with pytest.raises(KeyboardInterrupt):
            tune(cfg, tmp_path, executor=ex, on_evaluation=stop_after_5, show_progress=False, figures=False)
        # jobs hold 2 candidates: the 5th evaluation's job (both rows) is on disk, the 4th job is not
        assert len(read_csv(tmp_path / "evaluations.csv")) == 6
        # a crash in the middle of a write: a torn last line, its job must run again
        text = (tmp_path / "evaluations.csv").read_text()
        (tmp_path / "evaluations.csv").write_text(text[: len(text) - 40])
        res = tune(cfg, tmp_path, executor=ex, show_progress=False, figures=False)
    assert res.evaluated_now == 4  # the torn job (2) and the job never started (2)
    for name in ("front.csv", "work_zone.csv"):
        assert (tmp_path / name).read_text() == (ref_out / name).read_text(), name
    key = lambda r: (int(r["generation"]), int(r["index"]))  # noqa: E731
    resumed = {key(r): r for r in read_csv(tmp_path / "evaluations.csv")}
    assert resumed == {key(r): r for r in read_csv(ref_out / "evaluations.csv")}


@pytest.mark.slow
def test_rerun_of_a_finished_campaign_computes_nothing(cfg, reference):
    out, res = reference
    with Executor(workers=1) as ex:
        again = tune(cfg, out, executor=ex, show_progress=False, figures=False)
    assert again.evaluated_now == 0
    assert [r["kp"] for r in again.front] == [r["kp"] for r in res.front]


@pytest.mark.slow
def test_different_arguments_are_refused(cfg, reference):
    out, _ = reference
    other = TuneConfig(cfg.controller, cfg.trajectories, budget=cfg.budget, pop_size=cfg.pop_size, batch=cfg.batch,
                       seed=cfg.seed + 1)
    with pytest.raises(ValueError, match="different arguments"):
        tune(other, out, executor=Executor(workers=1), show_progress=False)


def test_bounds_bracket_table3_and_decode():
    from controllers.registry import load_setups

    for s in load_setups().values():
        space = {p.name: p for p in PARAM_SPACES[s.kind]}
        values = {**s.params, "preview_distance_m": s.preview_distance_m, "preview_time_s": s.preview_time_s}
        for name, v in values.items():
            p = space[name]
            assert p.low <= v <= p.high, (s.name, name, v)
    for space in PARAM_SPACES.values():
        for p in space:
            lo, hi = p.encode_bounds()
            assert p.decode(lo) == pytest.approx(p.low) and p.decode(hi) == pytest.approx(p.high)
            if p.scale == "log":
                assert p.high / p.low >= 10 and p.decode(0.5 * (lo + hi)) == pytest.approx(math.sqrt(p.low * p.high))
            assert p.reason


@pytest.mark.parametrize("kw, msg", [({"budget": 1}, "--budget"), ({"batch": 0}, "--batch"),
                                     ({"controller": "xyz"}, "no tuning space"), ({"trajectories": ()}, "trajector")])
def test_bad_config_is_one_line_error(kw, msg):
    args = {"controller": "pid", **kw}
    with pytest.raises(ValueError, match=msg):
        TuneConfig(**args)
