"""The simulator node in a process of its own, for a demo whose stack must have its interpreter to
itself (issue #18: in one process the node's 100 Hz ticks and the 20 Hz loop share one GIL, and
the loop's start jitter and compute time carry the node's).

The child is the same ``SimulatorNode`` as in one process, on a bus and a GNSS pseudo-terminal of
its own; the parent's stack reads that pty and talks to the node over the bus (a SocketCAN channel,
or a private ``udp_multicast`` group on this host: ``private_multicast_bus``). Both read one clock:
``CLOCK_MONOTONIC`` is system-wide, so the child's ``ScaledClock`` starts at the parent's zero.
What one process gets by sharing objects comes back over a pipe: the node's log records (fault
events, ``/sim/truth``) while it runs, to the parent's drive logger, and at the end its truth, tick
statistics, fault events and EPS authentication counts (``NodeOutcome``).
"""

from __future__ import annotations

import copy
import logging
import multiprocessing as mp
import secrets
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from controllers.vehicle_params import VehicleParams
from reference.path_fit import DEFAULT_POSITION_SIGMA_M
from sim.driver_input import ButtonPress
from sim.faults import FaultEvent, FaultSpec
from sim.sim_node import SimulatorNode, TickStats, TruthSeries
from vehicle_io.clock import ScaledClock

START_TIMEOUT_S = 180.0
"""The child imports numpy, scipy and the numba kernels (from their on-disk cache): seconds on a
loaded machine; the first start after an install compiles the kernels once (here 15-60 s, while
the parent may be compiling its own)."""
LOGGED_CALLS = frozenset({"log_event", "log_truth"})
"""The drive-logger methods the node calls (``SimulatorNode.attach_logger``), forwarded to the parent."""


def private_multicast_bus() -> dict[str, Any]:
    """python-can ``udp_multicast`` options for a bus that only this demo's two processes share: a
    random group of the administratively scoped 239.255/16 and a random port (another demo on the
    host picks another), and TTL 0 (RFC 1112: a datagram with TTL 0 is delivered on this host only,
    never sent on a network). ``vehicle_io.can_bus.open_bus`` keeps the socket to its own group."""
    group = f"239.255.{secrets.randbelow(256)}.{1 + secrets.randbelow(254)}"
    return {"interface": "udp_multicast", "channel": group, "port": 20000 + secrets.randbelow(30000), "hop_limit": 0}


def multicast_problem(options: dict[str, Any], timeout_s: float = 1.0) -> str | None:
    """Why a frame sent on the ``udp_multicast`` bus of ``options`` does not reach a second bus on
    it (no multicast route, a firewall), or None when it does."""
    import can

    from vehicle_io.can_bus import open_bus

    opts = dict(options)
    interface, channel = opts.pop("interface"), opts.pop("channel")
    try:
        a = open_bus(interface, channel, **opts)
    except ValueError as exc:
        return str(exc)
    try:
        b = open_bus(interface, channel, **opts)
        try:
            probe = can.Message(arbitration_id=0x7FF, data=secrets.token_bytes(8), is_extended_id=False)
            a.send(probe)
            got = b.recv(timeout_s)
            return None if got is not None and bytes(got.data) == bytes(probe.data) else "a test frame did not arrive"
        except (can.CanError, OSError) as exc:
            return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        finally:
            b.shutdown()
    finally:
        a.shutdown()


@dataclass(frozen=True)
class NodeSpec:
    """Everything the child needs to build the node (picklable: the spawn start method sends it)."""

    bus: dict[str, Any]
    """``vehicle_io.can_bus.open_bus`` keyword arguments."""
    own_ids: tuple[int, ...]
    """Frame ids the node transmits (echo filtering on echoing interfaces)."""
    trajectory: str
    """T1..T6 or a path CSV (``reference.trajectories.get_trajectory``)."""
    vehicle: VehicleParams
    path_sigma_m: float = DEFAULT_POSITION_SIGMA_M
    """Position noise a path CSV is fitted with (as the parent's trajectory was)."""
    rate: float = 1.0
    noise: bool = True
    seed: int = 0
    faults: tuple[FaultSpec, ...] = ()
    presses: tuple[ButtonPress, ...] = ()
    steer_key: bytes | None = None
    port_path: str | None = None
    max_duration_s: float | None = None
    record_truth: bool = True
    """Keep the truth of every tick (off for soak runs: flat memory)."""
    reengage_after_s: float | None = None
    """A safety driver who presses engage this long after a release (``SimulatorNode``)."""
    log: bool = False
    """Forward the node's drive-log records (the parent has a drive logger)."""
    log_level: int = logging.INFO
    """The child's Python logging level; its records are handled by the parent's logging."""


@dataclass
class NodeOutcome:
    """What the node leaves behind, as ``SimulatorNode`` has it in one process."""

    truth: TruthSeries | None = None
    stats: TickStats | None = None
    fault_events: list[FaultEvent] = field(default_factory=list)
    steer_auth: dict[str, int] | None = None
    """accepted, rejected_mac, rejected_freshness (with a steer key)."""
    error: str | None = None
    """Why the node failed (its start or a tick), one line."""
    laps: int = 0
    distance_m: float = 0.0

    @classmethod
    def of(cls, node: SimulatorNode, stats: TickStats | None = None, error: str | None = None) -> NodeOutcome:
        v = node.eps.verifier
        auth = None if v is None else {"accepted": v.accepted, "rejected_mac": v.rejections["mac"],
                                       "rejected_freshness": v.rejections["freshness"]}
        return cls(node.truth(), stats, list(node.fault_events), auth, error, node.laps, node.distance_m)


class _PipeLogger:
    """The node's logger in the child: each call goes to the parent as (method, args, kwargs)."""

    def __init__(self, send) -> None:
        self._send = send

    def __getattr__(self, name: str):
        if name not in LOGGED_CALLS:
            raise AttributeError(name)

        def call(*args, **kwargs) -> None:
            self._send(("log", name, args, kwargs))
        return call


class _PipeLogHandler(logging.Handler):
    """The child's Python log records, to the parent's logging (as logging.handlers.QueueHandler
    prepares them: message formatted, no arguments or traceback objects to pickle)."""

    def __init__(self, send) -> None:
        super().__init__()
        self._send = send

    def emit(self, record: logging.LogRecord) -> None:
        try:
            rec = copy.copy(record)
            rec.msg, rec.args = record.getMessage(), None
            if record.exc_info:
                rec.exc_text = logging.Formatter().formatException(record.exc_info)
            rec.exc_info = None
            self._send(("record", rec))
        except Exception:  # noqa: BLE001 - a log record must never end the node
            self.handleError(record)


def _child(spec: NodeSpec, conn, stop) -> None:
    """The child process: build the node, say where its GNSS pty is, run, send the outcome."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it sets ``stop``
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    from reference.trajectories import get_trajectory
    from sim.pty_port import PtyPort
    from sim.sensors import SensorConfig
    from vehicle_io.can_bus import open_bus
    from vehicle_io.port import load_port
    from vehicle_io.port_bus import on_port, port_codec

    lock = threading.Lock()

    def send(msg) -> None:
        with lock:
            conn.send(msg)

    root = logging.getLogger()
    root.addHandler(_PipeLogHandler(send))
    root.setLevel(spec.log_level)
    outcome = NodeOutcome()
    bus = None
    try:
        port = load_port(spec.port_path) if spec.port_path is not None else None
        codec = port_codec(port)
        bus = on_port(open_bus(**spec.bus, own_ids=spec.own_ids), port, codec, "car")
        with PtyPort() as pty:
            send(("ready", pty.slave_path))
            kind, zero = conn.recv()  # the parent's clock starts when its stack is about to
            if kind != "go":
                return
            node = SimulatorNode(bus, get_trajectory(spec.trajectory, spec.path_sigma_m), vehicle=spec.vehicle,
                                 sensors=SensorConfig(enabled=spec.noise), seed=spec.seed,
                                 clock=ScaledClock.starting_at(spec.rate, zero, spin_s=0.0), gnss_port=pty,
                                 codec=codec, faults=spec.faults, presses=spec.presses, steer_key=spec.steer_key,
                                 record_truth=spec.record_truth, reengage_after_s=spec.reengage_after_s)
            if spec.log:
                node.attach_logger(_PipeLogger(send))
            try:
                outcome.stats = node.run(stop, spec.max_duration_s)
            except Exception as exc:  # noqa: BLE001 - logged with its traceback by the node
                outcome.error = f"the simulation failed: {type(exc).__name__}: {exc}"
            outcome = NodeOutcome.of(node, outcome.stats, outcome.error)
    except (ValueError, OSError) as exc:
        outcome.error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    finally:
        if bus is not None:
            bus.shutdown()
        send(("done", outcome))
        conn.close()


class NodeProcess:
    """A ``SimulatorNode`` in a child process (module docstring).

    ``start()`` returns the GNSS pty's path once the child is ready (ValueError with the child's
    reason if it could not start); ``go(clock)`` starts the node on the drive clock (the other
    process's reads the same: module docstring); ``attach_logger`` forwards the node's log records
    to a drive logger; ``stop()`` ends the node and returns its ``NodeOutcome``."""

    def __init__(self, spec: NodeSpec) -> None:
        self.spec = spec
        ctx = mp.get_context("spawn")  # a clean interpreter: no copy of the parent's threads or buses
        self._conn, child_conn = ctx.Pipe()
        self._stop = ctx.Event()
        self._proc = ctx.Process(target=_child, args=(spec, child_conn, self._stop), name="latctl-sim-node",
                                 daemon=True)
        self._child_conn = child_conn
        self._logger: Any = None
        self._lock = threading.Lock()
        self._reader: threading.Thread | None = None
        self._outcome: NodeOutcome | None = None
        self._done = threading.Event()

    def start(self) -> str:
        self._proc.start()
        self._child_conn.close()  # the child's end: EOF here once the child is gone
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if not self._conn.poll(max(0.0, deadline - time.monotonic())):
                self._kill()
                raise ValueError(f"the simulator process did not start within {START_TIMEOUT_S:.0f} s")
            try:
                msg = self._conn.recv()
            except EOFError:
                self._kill()
                raise ValueError(f"the simulator process exited at start (exit code {self._proc.exitcode})") from None
            if msg[0] == "record":
                logging.getLogger(msg[1].name).handle(msg[1])
            elif msg[0] == "ready":
                return str(msg[1])
            else:  # "done": it could not start
                self._proc.join(5.0)
                raise ValueError(f"the simulator did not start: {msg[1].error}")

    def go(self, clock: ScaledClock) -> None:
        """Start the node's ticks on ``clock`` (same rate as the spec's)."""
        self._conn.send(("go", clock.zero_monotonic_s))
        self._reader = threading.Thread(target=self._read, name="latctl-sim-node-pipe", daemon=True)
        self._reader.start()

    def attach_logger(self, logger) -> None:
        with self._lock:
            self._logger = logger

    def _read(self) -> None:
        try:
            while True:
                msg = self._conn.recv()
                if msg[0] == "log":
                    _, name, args, kwargs = msg
                    with self._lock:
                        logger = self._logger
                    if logger is not None and name in LOGGED_CALLS:
                        getattr(logger, name)(*args, **kwargs)
                elif msg[0] == "record":
                    logging.getLogger(msg[1].name).handle(msg[1])
                elif msg[0] == "done":
                    self._outcome = msg[1]
                    return
        except (EOFError, OSError):
            return
        finally:
            self._done.set()

    @property
    def running(self) -> bool:
        return self._proc.is_alive() and not self._done.is_set()

    def stop(self, timeout_s: float = 10.0) -> NodeOutcome:
        """End the node (it finishes its tick) and return what it left; a child that does not end
        within ``timeout_s`` is killed (its outcome then says so)."""
        self._stop.set()
        if self._reader is None:  # never started its ticks: the child waits for "go"
            try:
                self._conn.send(("stop", None))
            except OSError:
                pass
            self._done.set()
        self._done.wait(timeout_s)
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._kill()
        self._conn.close()
        if self._outcome is None:
            if self._reader is None:
                return NodeOutcome()
            return NodeOutcome(error=f"the simulator process ended without a result (exit code {self._proc.exitcode})")
        return self._outcome

    def _kill(self) -> None:
        self._proc.kill()
        self._proc.join(5.0)

