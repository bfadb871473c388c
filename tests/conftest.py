"""Shared pytest setup: SocketCAN (tests marked ``socketcan`` skip unless vcan0 is usable) and the
fixtures many tests need: the default vehicle, a controller setup by name, a short trajectory's CSV,
the one real-time drive of T3 that several modules check. Plain builders that tests call with
arguments (observations, trajectories) are in tests/support/."""

from __future__ import annotations

import os

# As latctl.cli and `make test` do, before numpy loads: a threaded BLAS on small matrices costs more in
# thread hand-offs than it saves (the controller tests ran 1.6x slower here with it).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import gc  # noqa: E402
import socket  # noqa: E402
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from controllers.interface import Setup
from controllers.registry import get_setup
from controllers.vehicle_params import VehicleParams, default_vehicle
from tests.support.trajectories import short_trajectory

VCAN = "vcan0"


def _socketcan_unavailable(ifname: str = VCAN) -> str | None:
    """Why SocketCAN on ``ifname`` cannot be used here, or None if it can."""
    if not Path(f"/sys/class/net/{ifname}").exists():
        return f"no {ifname} on this machine: run inside ../shared/vcan-vm/run (kernel without CAN)"
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((ifname,))
    except OSError as exc:
        return f"SocketCAN on {ifname} unusable: {exc}"
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test on the shared real-time drive carries the ``realtime`` marker: `make test` runs those
    alone (pyproject.toml); without it the drive would run in the parallel pass, beside another
    worker's CPU load, and its CAN timeouts fire (seen: 100 ms IMU timeouts in a -n 2 run)."""
    unmarked = [i.nodeid for i in items if "realtime_t3" in getattr(i, "fixturenames", ())
                and i.get_closest_marker("realtime") is None]
    if unmarked:
        raise pytest.UsageError(f"uses realtime_t3 without @pytest.mark.realtime: {', '.join(unmarked)}")


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("socketcan") is not None:
        reason = _socketcan_unavailable()
        if reason:
            pytest.skip(reason)


def _freeze_the_heap_before_real_time_drives(module) -> None:
    """A real-time drive's ControlLoop.run starts with ``gc.collect()`` over the whole heap (then
    freezes it, and unfreezes it at its end) while the simulator node's clock already runs: ~0.4 s
    in a ``latctl demo`` process, seconds in a late pytest session's heap (3 M objects: 6.6 s,
    measured), so the stack engaged later the longer the session had run and a fault at a fixed
    node time (test_gnss_reactions: 3 s, engaged the second before) found it not yet engaged.
    Collected and frozen here, before the drive's clock starts, that scan is the process's own
    again. Only in modules that drive in real time, and only when no freeze is in force."""
    if any(hasattr(module, f) for f in ("run_virtual_demo", "run_soak")):
        _freeze_the_heap()


def _freeze_the_heap() -> None:
    if gc.get_freeze_count() == 0:
        gc.collect()
        gc.freeze()


@pytest.fixture(autouse=True, scope="module")
def _heap_frozen_for_module_drives(request: pytest.FixtureRequest) -> None:
    """Before a module's drive fixtures (autouse: set up before the module's other fixtures)."""
    _freeze_the_heap_before_real_time_drives(request.module)


@pytest.fixture(autouse=True)
def _heap_frozen_for_test_drives(request: pytest.FixtureRequest) -> None:
    """Before a test's own drive (the previous drive's loop unfroze the heap at its end)."""
    _freeze_the_heap_before_real_time_drives(request.module)


@pytest.fixture
def vcan0() -> str:
    """Name of the usable SocketCAN test interface (the marker's check has passed)."""
    return VCAN


@pytest.fixture(scope="session")
def vehicle() -> VehicleParams:
    """The shipped vehicle (Table 1 + controllers/data/vehicle.toml); frozen, so shared by all tests."""
    return default_vehicle()


@pytest.fixture
def setup(request: pytest.FixtureRequest) -> Setup:
    """The preset named by indirect parametrisation, ``@pytest.mark.parametrize("setup", ["pid-1"],
    indirect=True)``; pid-1 (the cheapest Table 3 setup) when the test does not name one."""
    return get_setup(getattr(request, "param", "pid-1"))


@pytest.fixture(scope="session")
def short_trajectory_csv(tmp_path_factory: pytest.TempPathFactory) -> str:
    """Path of tests.support.trajectories.short_trajectory() written once as CSV (campaigns read paths)."""
    path = tmp_path_factory.mktemp("traj") / "short.csv"
    short_trajectory().to_csv(path)
    return str(path)


@dataclass(frozen=True)
class RealtimeDrive:
    """A logged real-time drive (``run_virtual_demo``, speed-up 1) and what it was run with."""

    demo: Any
    """latctl.demo_runs.VirtualDemo: the drive's result, the stack and the simulator node."""
    log: Path
    setup: str
    seed: int


@pytest.fixture(scope="session")
def realtime_t3(tmp_path_factory: pytest.TempPathFactory) -> RealtimeDrive:
    """The whole of T3 in real time with lqr-1 (the fastest steering of the clean demos: command
    rate up to 2.5 rad/s in lockstep), the default vehicle and a drive log, driven once for every
    test that checks a clean real-time drive: its course and limits (tests/latctl/test_realtime.py),
    that no monitor flags it (test_fault_reactions_more.py) and its log's metrics
    (tests/tools/test_drive_logs.py). Each ran its own 18-35 s drive before; none of them changes it."""
    from latctl.demo_runs import run_virtual_demo
    from reference.trajectories import get_trajectory

    log, setup, seed = tmp_path_factory.mktemp("realtime") / "t3.mcap", "lqr-1", 4
    _freeze_the_heap()  # a session fixture: set up before the modules' autouse ones
    demo = run_virtual_demo(get_trajectory("T3"), get_setup(setup), default_vehicle(), speedup=1.0, seed=seed,
                            log_path=log)
    return RealtimeDrive(demo, log, setup, seed)
