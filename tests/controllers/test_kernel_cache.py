"""A truncated numba cache file (a reader racing a writer: campaign workers starting together, a test
run beside a demo) is a cache miss for our kernels, not ``EOFError: Ran out of input`` (numba#10434;
controllers.elementwise.tolerate_corrupt_cache_files)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _run(cwd: Path, code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(cwd), str(REPO)])}
    env.pop("NUMBA_CACHE_DIR", None)  # the cache next to the module, in tmp
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=120)


def _truncate_indexes(cwd: Path) -> int:
    indexes = list((cwd / "__pycache__").glob("*.nbi"))
    for f in indexes:
        f.write_bytes(b"")
    return len(indexes)


def test_a_truncated_index_recompiles_our_kernels_and_breaks_a_plain_numba_one(tmp_path):
    (tmp_path / "ours.py").write_text(
        "from controllers.elementwise import kernel\n\n@kernel\ndef f(x):\n    return x + 1.0\n")
    (tmp_path / "plain.py").write_text(
        "import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1.0\n")
    for name in ("ours", "plain"):
        first = _run(tmp_path, f"import {name}; print({name}.f(1.0))")
        assert first.returncode == 0 and first.stdout.strip() == "2.0", first.stderr
    assert _truncate_indexes(tmp_path) == 2
    # The premise: numba itself fails on the truncated index.
    plain = _run(tmp_path, "import plain; print(plain.f(1.0))")
    if plain.returncode == 0:
        pytest.skip("this numba recompiles on a truncated cache (numba#10434 fixed): the workaround can go")
    assert "EOFError" in plain.stderr, plain.stderr
    ours = _run(tmp_path, "import ours; print(ours.f(1.0))")
    assert ours.returncode == 0 and ours.stdout.strip() == "2.0", ours.stderr
