"""Campaign machinery: seeds, the append-only result log, and backend independence — the same small
tuning campaign through a local process pool and through a Dask LocalCluster gives identical files."""

from __future__ import annotations

import numpy as np
import pytest

from sim.campaign import Executor, ResultLog, derive_seed, read_csv
from sim.tuning import TuneConfig, tune


def _square_and_seed(x: int) -> tuple[int, int]:
    """A pure job: its result depends on the job only (seed derived from it)."""
    return x * x, int(np.random.default_rng(derive_seed(5, x)).integers(1 << 30))


def _fail_on_3(x: int) -> int:
    if x == 3:
        raise RuntimeError("job 3 failed")
    return x


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as c:
        yield c.scheduler_address


def test_derive_seed_is_deterministic_and_separates_streams():
    assert derive_seed(1, "T5") == derive_seed(1, "T5")
    seeds = {derive_seed(s, t) for s in range(20) for t in ("T1", "T5", "noise")}
    assert len(seeds) == 60
    with pytest.raises(ValueError):
        derive_seed(-1)


def test_result_log_drops_torn_rows(tmp_path):
    log = ResultLog(tmp_path / "r.csv", ["a", "b"])
    log.start()
    log.append([{"a": 1, "b": 0.1}, {"a": 2, "b": 1 / 3}])
    log.append([{"a": 3, "b": True}])
    text = (tmp_path / "r.csv").read_text()
    (tmp_path / "r.csv").write_text(text[:-2])  # crash in the middle of the last row
    assert log.read() == [{"a": "1", "b": "0.1"}, {"a": "2", "b": repr(1 / 3)}]
    assert float(log.read()[1]["b"]) == 1 / 3  # floats round-trip exactly
    log.start()  # cuts the torn line, so appends start on a fresh line
    log.append([{"a": 4, "b": 2.0}])
    assert [r["a"] for r in log.read()] == ["1", "2", "4"]
    with pytest.raises(ValueError, match="columns differ"):
        ResultLog(tmp_path / "r.csv", ["a", "c"]).read()


def test_backends_agree_and_report_failures(cluster):
    jobs = list(range(8))
    ref = [_square_and_seed(j) for j in jobs]
    for ex in (Executor(workers=1), Executor(workers=2), Executor(dask=cluster)):
        seen = []
        with ex:
            assert ex.run(_square_and_seed, jobs, lambda i, r, seen=seen: seen.append(i)) == ref, ex.description
            assert sorted(seen) == jobs
            with pytest.raises(RuntimeError, match="job 3 failed"):
                ex.run(_fail_on_3, jobs)


def test_unreachable_scheduler_is_a_clear_error():
    with pytest.raises(ValueError, match="cannot reach the Dask scheduler"):
        with Executor(dask="tcp://127.0.0.1:9", connect_timeout_s=1.0):
            pass


@pytest.mark.slow
def test_tuning_through_pool_and_dask_is_identical(cluster, tmp_path, short_trajectory_csv):
    cfg = TuneConfig("p", (short_trajectory_csv,), budget=8, pop_size=4, batch=2, seed=5)
    with Executor(workers=2) as ex:
        pool = tune(cfg, tmp_path / "pool", executor=ex, show_progress=False, figures=False)
    with Executor(dask=cluster) as ex:
        dask = tune(cfg, tmp_path / "dask", executor=ex, show_progress=False, figures=False)
    assert pool.evaluated_now == dask.evaluated_now == 8
    for name in ("front.csv", "work_zone.csv"):
        assert (tmp_path / "pool" / name).read_text() == (tmp_path / "dask" / name).read_text()
    key = lambda r: (int(r["generation"]), int(r["index"]))  # noqa: E731
    # rows arrive in completion order; their content is the same
    assert sorted(read_csv(tmp_path / "pool" / "evaluations.csv"), key=key) == \
        sorted(read_csv(tmp_path / "dask" / "evaluations.csv"), key=key)
    assert pool.front  # a non-trivial comparison
