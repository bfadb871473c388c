"""Packaging (issue #15): what the wheel installs, the lean core without the bench extras, the
one-line advice when an extra is missing, ``--version``, and ``latctl log VERB`` = ``tools/*.py``.

The wheel itself is built, installed in a fresh venv and run from outside the checkout by
.ci/wheel_smoke.sh (network and a minute: not a unit test).
"""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from setuptools import find_packages

from latctl import cli
from latctl.logtools import VERBS
from vehicle_io.mcap_log import DriveLogger, run_metadata

REPO = Path(__file__).resolve().parents[2]
BENCH_MODULES = ("pymoo", "dask", "distributed", "matplotlib", "tqdm")  # the bench and plot extras
CORE_COMMANDS = ("drive", "sim", "demo", "simulate", "trajectories", "soak", "log")

# Run in a child: a meta-path finder that refuses the bench modules, as on a core-only install.
_BLOCK = f"""
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {BENCH_MODULES!r}:
            raise ModuleNotFoundError(f"blocked: {{name}}", name=name)
sys.meta_path.insert(0, Block())
"""


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def test_every_package_of_the_checkout_is_installed():
    """Every directory with an __init__.py except tests/tools (the bug: latctl.commands was left out
    of an explicit list) is found by the package discovery the build uses."""
    find = _pyproject()["tool"]["setuptools"]["packages"]["find"]
    shipped = set(find_packages(str(REPO), include=find["include"]))
    on_disk = {".".join(p.parent.relative_to(REPO).parts) for p in REPO.glob("**/__init__.py")
               if p.parent.relative_to(REPO).parts[0] not in ("tests", "tools", ".venv", "build", "out")}
    assert on_disk and on_disk <= shipped, sorted(on_disk - shipped)
    assert {"latctl.commands", "latctl.logtools", "dbc"} <= shipped


def test_data_files_are_package_data():
    """The DBC, the presets and the vehicle TOML are declared package data and exist where declared."""
    data = _pyproject()["tool"]["setuptools"]["package-data"]
    for pkg, patterns in data.items():
        for pattern in patterns:
            assert list((REPO / pkg.replace(".", "/")).glob(pattern)), (pkg, pattern)
    assert "latctl.dbc" in data["dbc"] and "data/*.toml" in data["controllers"]


def test_shipped_dbc_is_the_contract():
    """The DBC found at run time (importlib.resources) is dbc/latctl.dbc byte for byte: the file the
    tests and docs name is the one that is installed (a wheel's copy is checked by wheel_smoke.sh)."""
    from dbc import contract_path
    from vehicle_io.can_codec import DEFAULT_DBC_PATH
    from vehicle_io.mcap_read import DEFAULT_DBC

    contract = (REPO / "dbc" / "latctl.dbc").read_bytes()
    assert contract_path().read_bytes() == contract
    assert DEFAULT_DBC_PATH.read_bytes() == contract and DEFAULT_DBC.read_bytes() == contract


def test_core_commands_import_no_bench_package():
    """The parser of every command, and the modules the core commands run, load with the bench and
    plot modules unavailable (a core install); the bench modules are imported only when used."""
    mods = [f"latctl.commands.{c}" for c in CORE_COMMANDS] + [
        "latctl.stack", "latctl.soak", "vehicle_io.loop", "sim.sim_node", "sim.closed_loop", "reference.metrics",
        *(f"latctl.logtools.{m}" for m, _ in VERBS.values())]
    code = _BLOCK + f"""
import importlib
for m in {mods!r}:
    importlib.import_module(m)
from latctl.cli import build_parser
build_parser()
bad = sorted(m for m in sys.modules if m.split(".")[0] in {BENCH_MODULES!r})
print("LOADED", bad)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert "LOADED []" in r.stdout, r.stdout


@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("pkg") / "drive.mcap"
    with DriveLogger(path, metadata=run_metadata(trajectory="T1"), lossless=True) as lg:
        for k in range(40):
            lg.log_cycle({"t_s": k * 0.05, "e_y_cog_m": 0.01 * k, "u_fb": 0.0, "u_ff": 0.0, "v_mps": 5.0,
                          "engaged": True, "straight": True}, t_ns=1_000_000_000 + k * 50_000_000)
            lg.log_pose(0.25 * k, 0.0, 0.0, t_ns=1_000_000_000 + k * 50_000_000)
    return path


def test_missing_extra_is_one_line(small_log, tmp_path, monkeypatch, capsys):
    """With matplotlib absent (None in sys.modules: import fails) `latctl log plot` ends with exit 2
    and one stderr line naming the plot extra; with tqdm absent `latctl bench` names the bench extra."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert cli.main(["log", "plot", str(small_log), "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "latctl[plot]" in err[0] and err[0].startswith("latctl log plot: error:"), err
    monkeypatch.setitem(sys.modules, "tqdm", None)
    assert cli.main(["bench", "--setups", "lqr-1", "--trajectories", "T1", "--out", str(tmp_path / "b"),
                     "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "latctl[bench]" in err[0] and err[0].startswith("latctl bench: error:"), err


def test_other_import_errors_are_not_disguised(monkeypatch):
    """A missing core module is a bug, not a missing extra: it is not turned into extra advice."""
    from latctl.extras import missing_extra

    assert missing_extra(ModuleNotFoundError("x", name="numpy")) is None
    assert "latctl[bench]" in missing_extra(ModuleNotFoundError("x", name="pymoo.core.problem"))


def test_version_and_python_m():
    """`python -m latctl --version` prints the installed distribution's version (importlib.metadata),
    the same string every log records as its version's first word."""
    r = subprocess.run([sys.executable, "-m", "latctl", "--version"], capture_output=True, text=True, timeout=60)
    want = importlib.metadata.version("latctl")
    assert r.returncode == 0 and r.stdout.strip() == f"latctl {want}", (r.stdout, r.stderr)
    assert run_metadata()["version"].split()[0] == want


@pytest.mark.parametrize("verb, tool, args", [
    ("info", "mcap_info", ["--json"]),
    ("metrics", "log_metrics", ["--json"]),
    ("csv", "mcap_to_csv", ["--topic", "/control/cycle"]),
])
def test_log_verbs_print_what_the_tools_print(small_log, verb, tool, args):
    """`latctl log VERB` and tools/<tool>.py are the same code: the same stdout on the same log."""
    via_cli = subprocess.run([sys.executable, "-m", "latctl", "log", verb, str(small_log), *args],
                             capture_output=True, text=True, timeout=60)
    via_tool = subprocess.run([sys.executable, str(REPO / "tools" / f"{tool}.py"), str(small_log), *args],
                              capture_output=True, text=True, timeout=60)
    assert via_cli.returncode == via_tool.returncode == 0, (via_cli.stderr, via_tool.stderr)
    assert via_cli.stdout == via_tool.stdout and via_cli.stdout


def test_log_verb_errors_are_one_line_with_its_name(tmp_path):
    r = subprocess.run([sys.executable, "-m", "latctl", "log", "info", str(tmp_path / "none.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("latctl log info: error:") and len(r.stderr.splitlines()) == 1
