"""Campaign machinery: seeds, the append-only result log, and backend independence — the same small
tuning and robustness campaigns through a local process pool and through a Dask cluster (a scheduler
and two workers, each its own process) give identical results."""

from __future__ import annotations

import time
from pathlib import Path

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
def cluster(tmp_path_factory):
    """A Dask cluster as one is deployed: a scheduler and two single-threaded workers, each a
    process of its own started by distributed's command line on loopback, the workers importing
    this checkout (PYTHONPATH), as ``latctl tune/robustness --dask`` expects of a real cluster."""
    import os
    import subprocess
    import sys

    from distributed import Client

    root = Path(__file__).resolve().parents[2]
    info = tmp_path_factory.mktemp("dask") / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": str(root), "OPENBLAS_NUM_THREADS": "1"}  # as README says for workers
    cli = [sys.executable, "-m"]
    procs = [subprocess.Popen([*cli, "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(info)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60.0
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert info.exists(), "the scheduler did not start"
        procs += [subprocess.Popen([*cli, "distributed.cli.dask_worker", "--scheduler-file", str(info),
                                    "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}"],
                                   env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(2)]
        with Client(scheduler_file=str(info), timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
            address = client.scheduler.address
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()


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


@pytest.mark.slow
def test_robustness_through_pool_and_dask_is_identical(cluster, tmp_path, short_trajectory_csv):
    """A small Monte Carlo (§5.3) of three setups on 6 vehicles, 2 setups per batch: the same rows
    from the process pool and from the cluster (the wall time of a job aside)."""
    from controllers.registry import get_setup
    from sim.robustness import run_setups

    setups = [(i, get_setup(name), {"name": name}) for i, name in enumerate(("pid-1", "lqr-1", "samfc-1"))]
    rows = {}
    for label, ex in (("pool", Executor(workers=2)), ("dask", Executor(dask=cluster))):
        with ex:
            run_setups(setups, tmp_path / f"{label}.csv", n_variants=6, trajectory=short_trajectory_csv, seed=3,
                       group=2, executor=ex, show_progress=False)
        rows[label] = sorted(({k: v for k, v in r.items() if k != "job_wall_s"}
                              for r in read_csv(tmp_path / f"{label}.csv")), key=lambda r: int(r["point"]))
    assert len(rows["pool"]) == 3 and rows["pool"] == rows["dask"]
    assert {r["n_variants"] for r in rows["pool"]} == {"6"}
