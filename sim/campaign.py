"""Running many independent simulation jobs: locally, on a process pool, or on a Dask cluster; and
persisting their results as they arrive so an interrupted campaign resumes where it stopped.

A job is a picklable argument of a pure top-level function ``fn(job) -> result``. The same function
and jobs go unchanged to any backend (``Executor``):
- ``workers=1``: inline in this process (no pickling; what profiling wants);
- ``workers=N`` (default: all cores): ``concurrent.futures.ProcessPoolExecutor``;
- ``dask="tcp://HOST:PORT"``: ``distributed.Client(address)``, ``client.submit`` per job. Workers
  must be able to import this package (``pip install -e`` on every worker host).

Results reach the caller's ``on_result(index, result)`` in completion order, in this process, which
is where they are persisted (``ResultLog``): one CSV append + flush per finished job, so a crash
loses at most the jobs in flight. Reproducibility never depends on the backend, the number of
workers or the completion order: jobs carry their own seeds (``derive_seed``) and callers key
results by job, not by arrival.
"""

from __future__ import annotations

import csv
import io
import os
import sys
import zlib
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # tqdm is in the bench extra: imported when a bar is made, not with this module
    from tqdm import tqdm


def derive_seed(*parts: int | str) -> int:
    """A 32-bit seed that depends only on ``parts`` (ints, or strings hashed with CRC-32).

    Distinct part lists give independent streams (numpy SeedSequence mixing), so e.g. the sensor
    noise of a run and the vehicle variants drawn from the same user seed are not correlated.
    """
    words = [p if isinstance(p, int) else zlib.crc32(p.encode()) for p in parts]
    if any(w < 0 for w in words):
        raise ValueError(f"seed parts must be >= 0 (got {parts})")
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


class Executor:
    """One backend for a campaign; a context manager that owns its pool or cluster client."""

    def __init__(self, workers: int | None = None, dask: str | None = None, connect_timeout_s: float = 10.0) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"--workers must be >= 1 (got {workers})")
        self.workers = workers if workers is not None else default_workers()
        self.dask = dask
        self.connect_timeout_s = connect_timeout_s
        self._pool: ProcessPoolExecutor | None = None
        self._client: Any = None

    @property
    def description(self) -> str:
        if self.dask:
            return f"dask {self.dask}"
        return "inline" if self.workers == 1 else f"process pool x{self.workers}"

    def __enter__(self) -> Executor:
        if self.dask:
            from distributed import Client

            try:
                self._client = Client(self.dask, timeout=f"{self.connect_timeout_s}s")
            except OSError as exc:
                raise ValueError(f"cannot reach the Dask scheduler at {self.dask}: {exc}") from None
        elif self.workers > 1:
            self._pool = ProcessPoolExecutor(max_workers=self.workers)
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def run(
        self,
        fn: Callable[[Any], Any],
        jobs: Sequence[Any],
        on_result: Callable[[int, Any], None] | None = None,
    ) -> list[Any]:
        """``[fn(job) for job in jobs]``, computed on the backend; ``on_result`` sees each as it lands.

        If ``fn`` or ``on_result`` raises, pending jobs are cancelled and the exception propagates.
        """
        results: list[Any] = [None] * len(jobs)

        def land(i: int, r: Any) -> None:
            results[i] = r
            if on_result is not None:
                on_result(i, r)

        if not jobs:
            return results
        if self._client is not None:
            self._run_dask(fn, jobs, land)
        elif self._pool is not None:
            self._run_pool(fn, jobs, land)
        else:
            for i, job in enumerate(jobs):
                land(i, fn(job))
        return results

    def _run_pool(self, fn, jobs, land) -> None:
        assert self._pool is not None
        futures = {self._pool.submit(fn, job): i for i, job in enumerate(jobs)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=futures.__getitem__):
                    land(futures[fut], fut.result())
        finally:
            for fut in pending:
                fut.cancel()

    def _run_dask(self, fn, jobs, land) -> None:
        from distributed import as_completed

        client = self._client
        futures = [client.submit(fn, job, pure=False) for job in jobs]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                land(index[fut.key], fut.result())
        finally:
            client.cancel([f for f in futures if not f.done()])


def progress(total: int, desc: str, initial: int = 0, enabled: bool = True) -> tqdm:
    """A tqdm bar on stderr with an ETA (silent when not ``enabled``)."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="run", file=sys.stderr, disable=not enabled,
                dynamic_ncols=True, smoothing=0.1)


def _fmt(v: Any) -> str:
    if isinstance(v, bool | np.bool_):
        return "1" if v else "0"
    if isinstance(v, float | np.floating):
        return repr(float(v))  # round-trips exactly: a resumed campaign replays identical values
    return str(v)


class ResultLog:
    """Append-only CSV: a header, then one row per result, each job's rows in one flushed write.

    Reading back drops a torn last line (a crash mid-write) and any row whose field count or
    ``required`` fields are off, so a half-written job simply counts as not done.
    """

    def __init__(self, path: str | Path, fieldnames: Sequence[str]) -> None:
        self.path = Path(path)
        self.fieldnames = list(fieldnames)

    def read(self) -> list[dict[str, str]]:
        """The complete rows already in the file ([] if there is none); the header must match."""
        if not self.path.exists():
            return []
        text = self.path.read_text()
        if not text.endswith("\n"):  # torn write: the last line is incomplete
            text = text[: text.rfind("\n") + 1]
        rows = list(csv.reader(io.StringIO(text)))
        if not rows:
            return []
        if rows[0] != self.fieldnames:
            raise ValueError(f"{self.path}: its columns differ from this campaign's; use another output directory")
        n = len(self.fieldnames)
        return [dict(zip(self.fieldnames, r, strict=True)) for r in rows[1:] if len(r) == n]

    def start(self) -> None:
        """Create the file with its header, or cut a torn last line off an existing one."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(self.fieldnames)
            return
        text = self.path.read_text()
        if not text.endswith("\n"):
            with open(self.path, "w", newline="") as f:
                f.write(text[: text.rfind("\n") + 1])

    def append(self, rows: Iterable[dict[str, Any]]) -> None:
        buf = io.StringIO()
        w = csv.writer(buf)
        for row in rows:
            w.writerow([_fmt(row[k]) for k in self.fieldnames])
        with open(self.path, "a", newline="") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """All rows of a CSV with a header (clear error if the file is missing)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} not found")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def write_csv(path: str | Path, fieldnames: Sequence[str], rows: Iterable[dict[str, Any]]) -> None:
    """Write a whole CSV at once (atomically: a temp file renamed over the target)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(fieldnames))
        for row in rows:
            w.writerow([_fmt(row[k]) for k in fieldnames])
    tmp.replace(path)
