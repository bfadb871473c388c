"""latctl bench: results.csv against direct closed-loop runs, Table 4 bold minima and means, figures, report."""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from controllers.registry import get_setup
from latctl.commands import bench as bench_cmd
from reference.metrics import METRICS
from reference.trajectories import get_trajectory
from sim.bench import table4_markdown, work_zone_violations
from sim.bench_results import CSV_COLUMNS, best_setups
from sim.closed_loop import simulate
from sim.sensors import SensorConfig

SEED = 3
SETUPS = ("p-1", "pid-1")


def parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="latctl")
    bench_cmd.add_parser(ap.add_subparsers(dest="command"))
    return ap.parse_args(argv)


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("bench") / "out"
    args = parse(["bench", "--setups", ",".join(SETUPS), "--trajectories", "T3", "--out", str(d), "--seed",
                  str(SEED), "--workers", "2", "--no-progress"])
    assert args.func(args) == 0
    return d


def read_rows(out: Path) -> list[dict]:
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_results_csv_equals_direct_simulation(out):
    rows = read_rows(out)
    assert [r["setup"] for r in rows] == ["pid-1", "p-1"]  # Table 3 families first, then the rest
    assert list(rows[0]) == list(CSV_COLUMNS)
    assert [r["controller"] for r in rows] == ["PID", "P"] and {r["trajectory"] for r in rows} == {"T3"}
    ref = simulate(get_trajectory("T3"), get_setup("pid-1"), seed=SEED, sensors=SensorConfig(enabled=True))
    m = ref.metrics()[0]
    row = rows[0]
    for k in (*METRICS, "duration_s"):
        assert float(row[k]) == m[k], k  # same seed, same (single-setup) batch -> identical
    assert row["success"] == str(m["success"])


def parse_table(text: str) -> tuple[list[str], list[tuple[str, list[str]]]]:
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    body = []
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        body.append((cells[0], cells[1:]))
    return header[1:], body


def value(cell: str) -> float:
    return float(cell.strip("*").rstrip("†"))


def check_bold_minima(text: str) -> None:
    """In every column: bold cells are successful runs at the group's minimum (as printed, 3 decimals)."""
    header, body = parse_table(text)
    for is_mean in (False, True):
        group = [(label, cells) for label, cells in body if label.startswith("*") == is_mean]
        for j in range(len(header)):
            cands = [value(c[j]) for _, c in group if "†" not in c[j]]
            shown = [(value(c[j]), c[j].startswith("**")) for _, c in group]
            bold = [v for v, b in shown if b]
            assert bold, (header[j], is_mean)
            assert all(v == min(cands) for v in bold), (header[j], shown)
            at_min = [b for (v, b), (_, c) in zip(shown, group, strict=True) if v == min(cands) and "†" not in c[j]]
            if len(at_min) == 1:  # a unique printed minimum must be bold
                assert at_min[0], (header[j], shown)


def test_table4_marks_column_minima(out):
    text = (out / "table4.md").read_text()
    header, body = parse_table(text)
    assert header == ["T3 IAE", "T3 MLE", "T3 M_eps", "T3 M_zeta", "Mean IAE", "Mean MLE", "Mean M_eps",
                      "Mean M_zeta"]
    assert [label for label, _ in body] == ["pid-1", "*PID mean*", "p-1", "*P mean*"]
    check_bold_minima(text)
    rows = {r["setup"]: r for r in read_rows(out)}
    for label, cells in body:
        if not label.startswith("*"):
            assert value(cells[0]) == pytest.approx(float(rows[label]["iae_m"]), abs=5e-4)


def synthetic_rows() -> list[dict]:
    rng = np.random.default_rng(7)
    rows = []
    for s, fam in (("a-1", "A"), ("a-2", "A"), ("a-3", "A"), ("b-1", "B"), ("b-2", "B")):
        for t in ("X", "Y"):
            vals = rng.uniform(0.05, 1.0, 4)
            rows.append({"setup": s, "controller": fam, "trajectory": t, **dict(zip(METRICS, vals, strict=True)),
                         "success": True, "duration_s": 10.0})
    rows[0]["iae_m"] = 0.001  # smallest IAE on X, but a failed run: not bold
    rows[0]["success"] = False
    return rows


def test_table4_synthetic_means_and_bold():
    rows = synthetic_rows()
    text = table4_markdown(rows)
    header, body = parse_table(text)
    assert [label for label, _ in body] == ["a-1", "a-2", "a-3", "*A mean*", "b-1", "b-2", "*B mean*"]
    check_bold_minima(text)
    arr = {(r["setup"], r["trajectory"]): r for r in rows}
    cells = dict(body)
    # mean column of a setup = mean over its trajectories; mean row = mean of the family's setups
    j = header.index("Mean M_zeta")
    assert value(cells["b-2"][j]) == pytest.approx(np.mean([arr["b-2", t]["m_zeta"] for t in "XY"]), abs=5e-4)
    j = header.index("Y MLE")
    assert value(cells["*A mean*"][j]) == pytest.approx(np.mean([arr[s, "Y"]["mle_m"] for s in ("a-1", "a-2", "a-3")]),
                                                        abs=5e-4)
    j = header.index("X IAE")
    assert cells["a-1"][j] == "0.001†" and "†" in cells["*A mean*"][j]
    best_x = min((r["iae_m"], r["setup"]) for r in rows if r["trajectory"] == "X" and r["success"])[1]
    assert cells[best_x][j].startswith("**")


def test_best_setups_and_work_zone():
    rows = synthetic_rows()
    for r in rows:
        r["success"] = True
    mean_iae = {s: np.mean([r["iae_m"] for r in rows if r["setup"] == s]) for s in {r["setup"] for r in rows}}
    best = best_setups(rows)
    assert best["A"] == min(("a-1", "a-2", "a-3"), key=mean_iae.get)
    assert best["B"] == min(("b-1", "b-2"), key=mean_iae.get)
    # with T1-T3 present, T4 does not vote (§6.2 picks the best setups for T4 from T1-T3)
    paper = [{**r, "trajectory": {"X": "T1", "Y": "T4"}[r["trajectory"]]} for r in rows]
    t1_iae = {r["setup"]: r["iae_m"] for r in paper if r["trajectory"] == "T1"}
    assert best_setups(paper)["A"] == min(("a-1", "a-2", "a-3"), key=t1_iae.get)
    viol = work_zone_violations(rows)
    expected = sum(int(r["iae_m"] >= 0.35) + int(r["m_eps"] >= 0.25) + int(r["m_zeta"] >= 0.7) for r in rows)
    assert len(viol) == expected > 0


def test_figures_are_valid_images(out):
    pngs = sorted(out.glob("*.png"))
    names = {p.name for p in pngs}
    assert {"fig07_error_boxplots.png", "fig08_error_boxplots_best.png", "fig09_spider.png",
            "fig10_error_vs_curvature.png", "timeseries_T3.png", "fig14_runtime_T3.png"} <= names
    for p in pngs:
        img = matplotlib.image.imread(p)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300, p.name
        assert float(img[..., :3].std()) > 0.02, p.name  # something is drawn


def test_report_links_exist(out):
    text = (out / "report.md").read_text()
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert {"table4.md", "results.csv", "fig09_spider.png"} <= set(links)
    for link in links:
        assert not Path(link).is_absolute() and (out / link).is_file(), link
    assert f"--seed {SEED}" in text and "wall time" in text and "numpy:" in text and "cpu:" in text


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--setups", "p-1,nope-7"], "nope-7"),
        (["--trajectories", "T9"], "T9"),
        (["--workers", "0"], "--workers"),
    ],
)
def test_bad_input_one_line_error(tmp_path, argv, needle):
    args = parse(["bench", "--out", str(tmp_path / "o"), "--no-progress", *argv])
    with pytest.raises(ValueError) as exc:
        args.func(args)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg


def test_unwritable_out_dir(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    args = parse(["bench", "--setups", "p-1", "--trajectories", "T3", "--out", str(blocker / "sub"), "--no-progress"])
    with pytest.raises(ValueError, match="not writable") as exc:
        args.func(args)
    assert "\n" not in str(exc.value)


def test_cli_prints_one_line_and_exits_2(tmp_path, capsys):
    from latctl.cli import main

    assert main(["bench", "--setups", "lqr-1,bogus", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bogus" in err and err.startswith("latctl bench: error:")
