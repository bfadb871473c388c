"""Bad input on the command line: every case exits with status 2 and one line on stderr, never a
traceback. Each case runs ``latctl.cli.main`` in this process, with stdout and stderr captured and
the cwd and environment a user's shell would give (an exception out of ``main`` is the traceback a
user would see; argparse's SystemExit is the exit status); a few cases also run as ``python -m
latctl.cli`` / ``python -m latctl`` subprocesses, so each entry point's exit status and one-line
message is checked as a user sees it (63 subprocesses were a minute of CPU, ~2 s of imports each).
"""

from __future__ import annotations

import contextlib
import gc
import io
import os
import subprocess
import sys
import traceback
import warnings
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # every bad-input case through latctl.cli.main, a few as subprocesses (~10 s)

ROOT = Path(__file__).resolve().parents[2]
CASE_TIMEOUT_S = 120.0


def _bad_files(d: Path) -> dict[str, str]:
    bad_csv = d / "bad.csv"
    bad_csv.write_text("s,x,y,psi,kappa,v\n0,0,0,0,0,1\n1,1,0,0,0,nan\n")
    bad_toml = d / "vehicle.toml"
    text = resources.files("controllers").joinpath("data/vehicle.toml").read_text()
    bad_toml.write_text(text.replace("mass_kg = 1372.0", "mass_kg = [1, 2]"))
    bad_faults = d / "faults.toml"
    bad_faults.write_text('[[fault]]\nkind = "can_loss"\nstart = "soon"\n')
    existing = d / "old.mcap"
    existing.write_bytes(b"an earlier drive")
    few = d / "few.csv"  # a recording (x, y, v) of 5 points: too few to fit
    few.write_text("x,y,v\n" + "".join(f"{i},0,5\n" for i in range(5)))
    words = d / "words.csv"
    words.write_text("x,y,v\n0,0,5\n1,north,5\n")
    outlier = d / "outlier.csv"  # 100 m straight, one point 1 m off
    outlier.write_text("x,y,v\n" + "".join(f"{0.5 * i},{1.0 if i == 100 else 0.0},5\n" for i in range(201)))
    return {"csv": str(bad_csv), "toml": str(bad_toml), "faults": str(bad_faults), "dir": str(d),
            "existing": str(existing), "few": str(few), "words": str(words), "outlier": str(outlier)}


def _preset(name: str, kind: str, params: str, d_p0: str = "0.0") -> str:
    return (f'[{name}]\nkind = "{kind}"\npreview_distance_m = {d_p0}\npreview_time_s = 0.175\n'
            f'[{name}.params]\n{params}\n')


def _input_files(d: Path) -> dict[str, str]:
    """Hostile inputs of issue #17 ("Also found"): presets, path CSVs and campaign files."""
    from reference.trajectories import get_trajectory

    lqr = "q2 = 0.0002\nq3 = 0.001\nq4 = 0.0002\nn_lqr = 6.158"
    presets = {
        "lqr_nan": _preset("lqr-nan", "lqr", "q1 = nan\n" + lqr),
        "lqr_neg": _preset("lqr-neg", "lqr", "q1 = -1.0\n" + lqr),
        "mpc_big": _preset("mpc-big", "nlmpc", "hp = 100000\nhc = 3\nw_du = 225.0"),
        "gain_nan": _preset("pid-nan", "pid", "kp = nan\nkd = 0.03\nn_pid = 8.0"),
        "preview_nan": _preset("pid-dp", "pid", "kp = 0.16\nkd = 0.03\nn_pid = 8.0", d_p0="nan"),
    }
    out = {}
    for key, text in presets.items():
        (d / f"{key}.toml").write_text(text)
        out[key] = str(d / f"{key}.toml")
    t1 = d / "t1.csv"
    get_trajectory("T1").to_csv(t1)
    header, cols, *rows = t1.read_text().splitlines()
    cells = [r.split(",") for r in rows]
    variants = {
        "stopped": (header, [c[:5] + ["0"] + c[6:] for c in cells]),  # every speed 0
        "spike": (header, [c[:2] + [f"{float(c[2]) + 500.0 * (i == 800):.10f}"] + c[3:] for i, c in enumerate(cells)]),
        "open_closed": (header.replace("closed=0", "closed=1"), cells),  # T1 ends 371 m from its start
    }
    for key, (head, body) in variants.items():
        (d / f"{key}.csv").write_text("\n".join([head, cols, *(",".join(c) for c in body)]) + "\n")
        out[key] = str(d / f"{key}.csv")
    for key, meta in {"camp5": '{"campaign": 5}', "camplist": "[1]"}.items():
        (d / key).mkdir()
        (d / key / "tune.json").write_text(meta)
        out[key] = str(d / key)
    return out


# (command line, words expected in the error line); argparse-level cases separately.
CASES = {
    "simulate-controller": (["simulate", "--controller", "nope"], "unknown controller setup"),
    "simulate-trajectory": (["simulate", "-t", "T9"], "unknown trajectory"),
    "simulate-bad-csv": (["simulate", "-t", "{csv}"], "speeds must be finite"),
    "simulate-variants": (["simulate", "--variants", "0"], "--variants"),
    "simulate-vehicle": (["simulate", "--vehicle", "{toml}"], "mass_kg must be a number"),
    "sim-fault": (["sim", "-i", "virtual", "-c", "x", "--fault", "bogus@1s"], "unknown kind"),
    "sim-faults-file": (["sim", "-i", "virtual", "-c", "x", "--faults", "{faults}"], "START"),
    "sim-rate": (["sim", "-i", "virtual", "-c", "x", "--rate", "-1"], "--rate"),
    "demo-fault": (["demo", "--fault", "can_loss:p=200@1s"], "0..100"),
    "demo-speedup": (["demo", "--speedup", "0"], "--speedup"),
    "demo-max-time": (["demo", "--max-time", "-5", "--no-log"], "--max-time"),
    "demo-can-channel": (["demo", "-i", "socketcan", "-c", "nonexistent0", "--no-log"], "cannot open CAN bus"),
    "bench-setups": (["bench", "--setups", "nope", "--trajectories", "T1", "-o", "{dir}/b", "--no-progress"], "nope"),
    "tune-trajectory": (["tune", "--controller", "pid", "--trajectories", "T9", "--budget", "10", "--out",
                         "{dir}/t", "--no-progress"], "unknown trajectory"),
    "select-front": (["select", "--front", "{dir}/nofront"], "nofront"),
    "soak-hours": (["soak", "--hours", "0"], "--hours"),
    "soak-open-path": (["soak", "-t", "T1", "--no-log"], "closed circuit"),
    "path-fit-missing": (["path", "fit", "{dir}/missing.csv", "{dir}/o.csv"], "missing.csv"),
    "path-fit-few": (["path", "fit", "{few}", "{dir}/o.csv"], "5 points 5 sigma apart over 4 m; needs >= 10"),
    "path-fit-words": (["path", "fit", "{words}", "{dir}/o.csv"], "not a numeric CSV"),
    "path-fit-sigma": (["path", "fit", "{few}", "{dir}/o.csv", "--sigma-m", "0"], "--sigma-m must be > 0"),
    "path-fit-columns": (["path", "fit", "{existing}", "{dir}/o.csv"], "header must name columns"),
    "simulate-path-outlier": (["simulate", "-t", "{outlier}"], "point 100 lies 1 m off the line"),
    "simulate-path-sigma": (["simulate", "-t", "{few}", "--path-sigma-m", "nan"], "path position sigma must be"),
}
CASES.update({
    "sim-rate-word": (["sim", "--rate", "abc"], "invalid float value"),
    "simulate-missing-csv": (["simulate", "-t", "{dir}/missing.csv"], "missing.csv"),
    "trajectories-export": (["trajectories", "--export", "/dev/null/x"], "/dev/null/x"),
    "drive-gnss": (["drive", "-i", "virtual", "-c", "x", "--gnss", "/dev/nonexistent-gnss"], "cannot open GNSS"),
    "drive-gnss-baud": (["drive", "-i", "virtual", "-c", "x", "--gnss", "/dev/null", "--gnss-baud", "0"],
                        "--gnss-baud must be in 1..4000000"),
    # a drive log is never overwritten silently (tests/latctl/test_cli_logs.py: --force, the lock)
    "demo-log-exists": (["demo", "--log", "{existing}"], "exists; --force overwrites it"),
    "soak-log-exists": (["soak", "--log", "{existing}"], "exists; --force"),
    "simulate-log-exists": (["simulate", "--log", "{existing}"], "exists; --force"),
    "drive-log-exists": (["drive", "-i", "virtual", "-c", "x", "--gnss", "/dev/null", "--log", "{existing}"],
                         "exists; --force"),
    "demo-log-dir": (["demo", "--log", "{dir}"], "is a directory"),
})
# Issue #17, "Also found": each was a traceback, a huge allocation or silently accepted before.
CASES.update({
    "lqr-q-nan": (["simulate", "--presets", "{lqr_nan}", "--controller", "lqr-nan"],
                  "setup 'lqr-nan': q1 must be a finite number > 0 (got nan)"),
    "lqr-q-negative": (["simulate", "--presets", "{lqr_neg}", "--controller", "lqr-neg"],
                       "setup 'lqr-neg': q1 must be a finite number > 0 (got -1.0)"),
    "nlmpc-hp-huge": (["simulate", "--presets", "{mpc_big}", "--controller", "mpc-big"],
                      "hp must be a whole number in 1..31 (got 100000)"),
    "preset-gain-nan": (["simulate", "--presets", "{gain_nan}", "--controller", "pid-nan"],
                        "setup 'pid-nan': kp must be a finite number >= 0 (got nan)"),
    "preset-preview-nan": (["simulate", "--presets", "{preview_nan}", "--controller", "pid-dp"],
                           "preview_distance_m must be a finite number >= 0"),
    "simulate-offset-nan": (["simulate", "--offset", "nan"], "--offset: 'nan' is not a finite number"),
    "simulate-offset-range": (["simulate", "--offset", "3.5"], "--offset 3.5 m: must be finite with |offset| < 3 m"),
    "csv-speeds-zero": (["simulate", "-t", "{stopped}"], "planned speed 0 from s = 0.00 to 471.00 m"),
    "csv-spike": (["simulate", "-t", "{spike}"], "are 500 m apart for 0.25 m of arc length"),
    "csv-closed-open": (["simulate", "-t", "{open_closed}"], "closed=1 but the path ends 371 m from its start"),
    "robustness-campaign-int": (["robustness", "--front", "{camp5}", "--no-progress"],
                                "tune.json: field campaign must be an object (got 5)"),
    "select-campaign-int": (["select", "--front", "{camp5}"], "tune.json: field campaign must be an object (got 5)"),
    "select-campaign-list": (["select", "--front", "{camplist}"], "tune.json: expected a JSON object"),
    "tune-budget": (["tune", "--controller", "pid", "--budget", "-5", "--out", "{dir}/tb", "--no-progress"],
                    "--budget -5: must be at least 2"),
    "demo-garbage-rate": (["demo", "--no-log", "--fault", "can_garbage:rate=1e9@1s"], "rate must be <= 21276.6"),
    "demo-counter-skip": (["demo", "--no-log", "--fault", "can_counter_skip:by=16@1s"],
                          "a skip of 16 wraps the 4-bit counter to no skip"),
})


SUBPROCESS_CASES = {"sim-rate-word": "latctl.cli", "simulate-controller": "latctl"}
"""Cases also run as a subprocess of each entry point (``python -m latctl.cli``: the module's
``__main__``; ``python -m latctl``: latctl/__main__.py): an argparse-level and a run-level error."""


def _in_process(args: list[str]) -> tuple[int | None, str, str]:
    """``latctl.cli.main(args)`` as the process of a subprocess run would see it: (exit status,
    stdout, stderr). An exception out of ``main`` is written as the interpreter would write it (a
    traceback, status 1), warnings as Python's default filters print them; the garbage collector
    runs and the logging thread is flushed before stderr is read, so what a process prints at its
    exit (python-can's "not properly shut down", queued log records) is in it too."""
    from latctl import cli, live

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
            warnings.catch_warnings(record=True) as caught:
        # Python's default filters, each warning shown (a fresh process shows each once); pytest
        # would otherwise record them away from stderr
        warnings.simplefilter("always")
        for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
            warnings.filterwarnings("ignore", category=category)
        try:
            rc: int | None = cli.main(args)
        except SystemExit as exc:  # argparse: its message is already on stderr
            rc = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - the traceback a user would see, for _check to refuse
            traceback.print_exc()
            rc = 1
        gc.collect()
        live.flush_logging()
        for w in caught:
            err.write(warnings.formatwarning(w.message, w.category, w.filename, w.lineno, w.line))
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("cli")
    return {**_bad_files(d), **_input_files(d)}


@pytest.fixture(scope="module")
def results(files):
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(files["dir"])
        mp.setenv("MPLBACKEND", "Agg")
        mp.delenv("CAN_INTERFACE", raising=False)  # python-can's config must not pick an interface for the cases
        return {name: _in_process([a.format(**files) for a in args]) for name, (args, _) in CASES.items()}


@pytest.fixture(scope="module")
def subprocess_results(files):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    env.pop("CAN_INTERFACE", None)

    def run(name: str) -> tuple[str, tuple[int | None, str, str]]:
        argv = [sys.executable, "-m", SUBPROCESS_CASES[name], *(a.format(**files) for a in CASES[name][0])]
        try:
            p = subprocess.run(argv, capture_output=True, text=True, timeout=CASE_TIMEOUT_S, cwd=files["dir"], env=env)
            return name, (p.returncode, p.stdout, p.stderr)
        except subprocess.TimeoutExpired:
            return name, (None, "", f"timed out after {CASE_TIMEOUT_S} s")

    with ThreadPoolExecutor(max_workers=len(SUBPROCESS_CASES)) as pool:
        return dict(pool.map(run, SUBPROCESS_CASES))


def _check(result, words):
    rc, out, err = result
    assert "Traceback" not in err and "Traceback" not in out, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, (rc, err)
    assert len(lines) == 1, err
    assert lines[0].startswith("latctl ") and ": error: " in lines[0] and words in lines[0], lines[0]


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_exits_2_with_one_line(results, name):
    _check(results[name], CASES[name][1])


@pytest.mark.parametrize("name", sorted(SUBPROCESS_CASES))
def test_bad_input_exits_2_with_one_line_from_a_subprocess(subprocess_results, name):
    _check(subprocess_results[name], CASES[name][1])


def test_the_in_process_run_sees_what_a_process_would_print(monkeypatch):
    """The in-process harness keeps the subprocess's power: a command that raises shows its
    traceback (status 1), one that warns or logs beside its error line has more than one line."""
    import logging

    from latctl.commands import trajectories

    def raises(args):
        raise RuntimeError("a bug")

    def warns(args):
        warnings.warn("a second line", UserWarning, stacklevel=1)
        raise ValueError("bad")

    def logs(args):
        logging.getLogger("latctl").warning("a log line")
        raise ValueError("bad")

    for func, seen in ((raises, "Traceback"), (warns, "UserWarning: a second line"), (logs, "a log line")):
        monkeypatch.setattr(trajectories, "run", func)
        rc, out, err = _in_process(["trajectories"])
        assert seen in err, err
        with pytest.raises(AssertionError):
            _check((rc, out, err), "bad")
        assert rc == (1 if func is raises else 2)
