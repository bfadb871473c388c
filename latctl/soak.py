"""Soak run: the real-time stack drives laps of a closed circuit against the simulator node for a long
time on one accelerated clock, with its memory sampled, its deadline misses counted and its drive
log checked for completeness at the end.

One process by default, as ``latctl demo``: the node in a thread, the stack (CAN store, GNSS reader,
the 20 Hz loop, the MCAP logger) on python-can's virtual bus and a pseudo-terminal, all on one
``ScaledClock`` running ``rate`` times faster than real time (CAN timeouts shrink with it: at
rate K the 100 ms timeout is 100/K ms of wall time, so the machine must sustain the rate). In one
interpreter the node's ticks (~1 ms of CPU per 10 ms tick) and the loop share the GIL, which caps
the rate the pair sustains. With an ``interface`` (any python-can interface but ``virtual``, e.g.
``udp_multicast`` on a kernel without CAN), the node runs in a process of its own (sim.node_process,
as ``latctl demo`` does) on the same clock, as on a real car: then the memory measured is the
stack's alone, and the node's per-message frame counts stay in the child (the per-message log check
is left out).

Why the soak gives ``ControlLoop.run`` its own record sink (vehicle_io.loop.CycleSink): by default
``run`` keeps every cycle's record for its DriveResult (~0.9 kB a cycle by tracemalloc, ~60 MB an
hour), which is growth by design and would hide a leak. The soak's sink (``SoakStats``) keeps
streaming statistics instead of the records (the drive log still gets every record), and the node
runs with ``record_truth=False``. Whatever memory still grows is a leak.

Laps: the loop and the speed plan were written for open paths (``SpeedPlan.reference`` commands a
stop in the last metre and the loop ends there); ``build_stack`` gives the loop a ``SpeedPlan(closed=True)``
that reads the periodic profile of a closed circuit modulo its length and never stops.

Memory: every ``sample_every_s`` of simulated time, VmRSS (``/proc/self/status``), the number of
memory blocks Python's allocator holds (``sys.getallocatedblocks``: one leaked object per cycle is
72 000 blocks an hour) and, with ``trace_memory``, tracemalloc's current and peak traced size.
tracemalloc is off by default: on a loaded two-core machine it slows the node's tick and the CAN
reception so much (every allocation is traced, in every thread) that even rate 1 falls behind; it
is for finding where a leak comes from, the block count for detecting it. The bounds are checked on
the samples after ``warmup_s`` (caches, the logger's queue and chunk buffers, numpy and cantools
internals fill up first): growth = max - first sample after warm-up.

One growth is by design and is taken out of the block count: the MCAP writer keeps a ChunkIndex
per chunk for the file's summary (the logger closes a chunk about once a second of wall time),
``BLOCKS_PER_CHUNK_INDEX`` blocks each; the number of chunks comes from the finished log's
statistics. Also checked: the largest lateral error while engaged (§5.3's 3 m), because a drive
that keeps its memory but leaves the road has not passed.

Engagement: the stack engages once automatically at the start and never again by itself (issue
#17); the simulated car carries a safety driver who presses engage ``REENGAGE_AFTER_S`` after every
release of the steering (and again as long after a refused press), on the DRIVER_INPUT button like
a driver on a test track, so a load stall costs seconds of the engaged fraction, not the rest of
the soak.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
import tracemalloc
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from controllers.registry import get_setup
from controllers.sampling import CONTROL_PERIOD_S
from controllers.vehicle_params import VehicleParams, default_vehicle
from reference.trajectories import Trajectory, get_trajectory
from sim.sensors import SensorConfig
from vehicle_io.clock import ScaledClock

REENGAGE_AFTER_S = 1.0
"""The simulated safety driver's delay from a release of the steering to pressing engage [s, node time]."""
BLOCKS_PER_CHUNK_INDEX = 22
"""Python allocator blocks one mcap ChunkIndex holds: 11 for the record (dataclass, offsets dict, its
integers) plus one offset per channel with messages in the chunk, 11 in a drive log's every second
(the once-only and rare topics aside). Measured: 25 with all 14 channels (synthetic ChunkIndex
objects); a one-hour soak log grew 22.2 blocks per chunk."""
COMPUTE_BIN_MS = 0.02
COMPUTE_BINS = 5000
"""Histogram of the cycle compute time: 0..100 ms in 20 us bins (bounded memory for any duration)."""


@dataclass(frozen=True)
class SoakConfig:
    duration_s: float = 3600.0
    """Simulated time [s]."""
    rate: float = 10.0
    """Clock rate (simulated seconds per wall second)."""
    trajectory: str = "C1"
    controller: str = "pid-1"
    seed: int = 0
    noise: bool = True
    sample_every_s: float = 60.0
    """Memory sample period [s of simulated time]."""
    warmup_s: float = 120.0
    """Samples before this [s of simulated time] are not held against the bound."""
    trace_memory: bool = False
    """Trace allocations with tracemalloc and sample its totals (slow: see the module docstring)."""
    rss_growth_bound_mb: float = 32.0
    """Allowed VmRSS growth after warm-up: allocator fragmentation, the logger's zstd and chunk
    buffers reaching their steady size, the kernel's page accounting."""
    blocks_growth_bound: int = 20_000
    """Allowed growth of Python's allocated blocks after warm-up (0.3 objects per cycle over an hour)."""
    traced_growth_bound_mb: float = 4.0
    """Allowed growth of the traced Python heap (tracemalloc) after warm-up."""
    max_miss_fraction: float = 0.01
    """Allowed deadline misses as a fraction of the cycles."""
    max_lateral_error_m: float = 3.0
    """Largest |e_y| while engaged (§5.3's success criterion)."""
    min_engaged_fraction: float = 0.95
    """Engaged cycles / cycles from the first engagement on: a soak whose car stopped being driven
    (a disengagement it never recovered from, e.g. after drifting off the path) has not passed."""
    log_path: Path | None = None
    interface: str | None = None
    """python-can interface of a two-process soak (None or "virtual": one process)."""
    channel: str | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError("soak: the duration must be a positive number of seconds")
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError("soak: the rate must be a positive number")
        if not self.sample_every_s > 0 or not self.warmup_s >= 0:
            raise ValueError("soak: sample period > 0 and warm-up >= 0 required")


@dataclass(frozen=True)
class MemorySample:
    t_s: float
    """Simulated time."""
    wall_s: float
    rss_kb: int
    py_blocks: int
    """``sys.getallocatedblocks()``."""
    traced_kb: float
    """tracemalloc's current traced size (NaN without tracing)."""
    traced_peak_kb: float
    log_queue: int
    """Messages waiting in the drive logger's queue."""


@dataclass
class SoakResult:
    config: SoakConfig
    cycles: int = 0
    deadline_misses: int = 0
    deadline_misses_in_steal: int = 0
    """Misses that came with at least one period of hypervisor steal (vehicle_io.cpu_steal)."""
    cpu_steal_s: float | None = None
    """CPU time the hypervisor took from the machine during the soak, all CPUs [s]."""
    engaged_cycles: int = 0
    engaged_fraction: float = math.nan
    """engaged_cycles / cycles from the first engaged cycle on."""
    laps: int = 0
    distance_m: float = 0.0
    disengagements: list[dict] = field(default_factory=list)
    compute_p50_ms: float = math.nan
    compute_p99_ms: float = math.nan
    compute_max_ms: float = 0.0
    jitter_max_ms: float = 0.0
    mle_m: float = math.nan
    """Largest |e_y| at the CoG (localized) while engaged."""
    iae_mean_m: float = math.nan
    """Mean |e_y| while engaged."""
    samples: list[MemorySample] = field(default_factory=list)
    rss_growth_mb: float = math.nan
    blocks_growth: float = math.nan
    """Raw growth of the allocated blocks after warm-up."""
    log_index_blocks: float = 0.0
    """Of which the MCAP chunk indexes written in the same span (by design, module docstring)."""
    blocks_leak: float = math.nan
    """blocks_growth - log_index_blocks: what the bound applies to."""
    traced_growth_mb: float = math.nan
    node_unpublished_ticks: int = 0
    node_late_ticks: int = 0
    wall_s: float = 0.0
    log: dict = field(default_factory=dict)
    """Drive log check: path, complete, per-topic counts and what they were compared with."""
    log_error: str | None = None
    """The logger's write error (vehicle_io.mcap_log.LoggerStatus.error), if any."""
    stopped_early: bool = False
    """The stop event (a signal) ended the soak before its duration."""
    checks: dict[str, bool] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(self.checks.values())

    def to_dict(self) -> dict:
        d = asdict(self)
        d["config"]["log_path"] = str(self.config.log_path) if self.config.log_path else None
        d["passed"] = self.passed
        return d


def read_rss_kb() -> int:
    """VmRSS of this process [kB] (0 where /proc is missing)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def memory_growth(samples: list[MemorySample], warmup_s: float, attr: str) -> float:
    """Growth of ``attr`` over the samples at or after ``warmup_s``: max - first (NaN if < 2 samples)."""
    vals = [getattr(s, attr) for s in samples if s.t_s >= warmup_s - 1e-9]
    vals = [v for v in vals if math.isfinite(v)]
    if len(vals) < 2:
        return math.nan
    return float(max(vals) - vals[0])


def log_index_blocks(samples: list[MemorySample], warmup_s: float, chunks: int, wall_s: float) -> float:
    """Blocks the MCAP chunk indexes add between the first sample after warm-up and the sample with
    the most blocks: chunks closed at the log's average rate (per wall second) over that span."""
    after = [s for s in samples if s.t_s >= warmup_s - 1e-9]
    if len(after) < 2 or wall_s <= 0:
        return 0.0
    top = max(after, key=lambda s: s.py_blocks)
    return BLOCKS_PER_CHUNK_INDEX * chunks / wall_s * (top.wall_s - after[0].wall_s)


def misses_from_jitter(jitter_ms: np.ndarray, period_s: float) -> int:
    """Deadline misses implied by a drive log's cycle start jitter: the RateKeeper skips
    floor(jitter / period) slots whenever a cycle starts more than a period late."""
    j = np.asarray(jitter_ms, dtype=float) / 1e3
    late = j[j > period_s]
    return int(np.sum(late // period_s))


def run_soak(config: SoakConfig, vehicle: VehicleParams | None = None, progress=None,
             trajectory: Trajectory | None = None, stop_event: threading.Event | None = None) -> SoakResult:
    """Run the soak of ``config``; ``progress(sample)`` is called at every memory sample;
    ``trajectory`` replaces ``config.trajectory`` (e.g. a small circuit for tests); setting
    ``stop_event`` (e.g. from a signal handler) ends the drive early, with every check and the log
    finished as at the end."""
    stop_event = stop_event or threading.Event()
    cfg = config
    vehicle = vehicle or default_vehicle()
    traj = trajectory if trajectory is not None else get_trajectory(cfg.trajectory)
    res = SoakResult(cfg)
    tracing = cfg.trace_memory and not tracemalloc.is_tracing()
    if tracing:
        tracemalloc.start()
    wall0 = time.monotonic()
    try:
        if cfg.interface in (None, "virtual"):
            stack, node = _one_process(cfg, traj, vehicle, res, wall0, progress, stop_event)
            sent = node.frames_by_message
        else:
            if trajectory is not None:
                raise ValueError("soak: a two-process soak drives a named circuit (the child loads it by name)")
            stack, sent = _two_process(cfg, traj, vehicle, res, wall0, progress, stop_event)
    finally:
        if tracing:
            tracemalloc.stop()
    res.wall_s = time.monotonic() - wall0
    res.rss_growth_mb = memory_growth(res.samples, cfg.warmup_s, "rss_kb") / 1024.0
    res.blocks_growth = memory_growth(res.samples, cfg.warmup_s, "py_blocks")
    res.traced_growth_mb = memory_growth(res.samples, cfg.warmup_s, "traced_kb") / 1024.0
    res.stopped_early = stop_event.is_set()
    if stack is not None and stack.logger is not None:
        res.log_error = stack.logger.status().error
        res.log = check_log(stack.logger.path, res.cycles, stack.loop.gate.passed,
                            len(stack.loop.engage.transitions), sent, res.deadline_misses, stack.loop.cfg.period_s)
        res.log_index_blocks = log_index_blocks(res.samples, cfg.warmup_s, res.log.get("chunks", 0), res.wall_s)
    res.blocks_leak = res.blocks_growth - res.log_index_blocks
    res.checks = soak_checks(res, cfg)
    return res


CHECK_FIGURES = {"rss_growth": "rss_growth_mb", "blocks_growth": "blocks_leak", "lateral_error": "mle_m",
                 "engaged": "engaged_fraction", "traced_growth": "traced_growth_mb"}
"""The check -> the SoakResult figure it compares (NaN = not measured: the check fails)."""


def _at_most(value: float, bound: float) -> bool:
    # not NaN > bound would pass a figure that was never measured
    return math.isfinite(value) and value <= bound


def soak_checks(res: SoakResult, cfg: SoakConfig) -> dict[str, bool]:
    """Every bound of the soak: True where it holds. A figure that is NaN (not measured: fewer than
    two memory samples after warm-up, never engaged) fails its check."""
    checks = {
        "rss_growth": _at_most(res.rss_growth_mb, cfg.rss_growth_bound_mb),
        "blocks_growth": _at_most(res.blocks_leak, cfg.blocks_growth_bound),
        "deadline_misses": res.deadline_misses <= cfg.max_miss_fraction * max(res.cycles, 1),
        "samples": len(res.samples) >= 2,
        "lateral_error": _at_most(res.mle_m, cfg.max_lateral_error_m),
        "engaged": math.isfinite(res.engaged_fraction) and res.engaged_fraction >= cfg.min_engaged_fraction,
    }
    if cfg.trace_memory:
        checks["traced_growth"] = _at_most(res.traced_growth_mb, cfg.traced_growth_bound_mb)
    if res.log:
        checks["log_complete"] = res.log["complete"] and res.log["counts_match"]
    return checks


def _build(cfg: SoakConfig, traj: Trajectory, vehicle: VehicleParams, bus, gnss_port: str, clock: ScaledClock,
           stop_event: threading.Event):
    from latctl.stack import build_stack

    stack = build_stack(bus=bus, gnss_port=gnss_port, trajectory=traj, setup=get_setup(cfg.controller),
                       vehicle=vehicle, clock=clock, log_path=cfg.log_path, t_max_s=cfg.duration_s,
                       argv=["soak", f"duration={cfg.duration_s}", f"rate={cfg.rate}",
                             f"interface={cfg.interface or 'virtual'}"], frozen_check=cfg.noise,
                        engage="auto")  # a simulator run: one automatic engagement at the start
    stack.loop.stop_event = stop_event  # the drive runs while it is clear
    return stack


def _one_process(cfg: SoakConfig, traj: Trajectory, vehicle: VehicleParams, res: SoakResult, wall0: float,
                 progress, stop_event: threading.Event):
    import latctl.stack  # noqa: F401 - imported before the clock starts (it takes a second)
    from sim.pty_port import PtyPort
    from sim.sim_node import SimulatorNode
    from vehicle_io.can_bus import open_bus

    clock = ScaledClock(cfg.rate)
    channel = f"latctl-soak-{uuid.uuid4().hex[:8]}"
    node_bus, stack_bus = open_bus("virtual", channel), open_bus("virtual", channel)
    port = PtyPort()
    node = SimulatorNode(node_bus, traj, vehicle=vehicle, sensors=SensorConfig(enabled=cfg.noise), seed=cfg.seed,
                         clock=clock, gnss_port=port, record_truth=False, reengage_after_s=REENGAGE_AFTER_S)
    stop = threading.Event()
    stack = None
    try:
        node.start(stop)
        stack = _build(cfg, traj, vehicle, stack_bus, port.slave_path, clock, stop_event)
        if stack.logger is not None:
            node.attach_logger(stack.logger)
        _drive(stack, cfg, res, wall0, progress, lambda: node.error)
    finally:
        stop.set()
        try:
            node.join(10.0)
        finally:
            if stack is not None:
                time.sleep(0.2)  # let the Notifier deliver what the node sent last
                stack.close()
            port.close()
            node_bus.shutdown()
            stack_bus.shutdown()
    st = node.stats()
    res.node_unpublished_ticks, res.node_late_ticks = st.unpublished_ticks, st.late_ticks
    res.laps, res.distance_m = node.laps, node.distance_m
    return stack, node


def _two_process(cfg: SoakConfig, traj: Trajectory, vehicle: VehicleParams, res: SoakResult, wall0: float,
                 progress, stop_event: threading.Event):
    """The node in a process of its own (sim.node_process) on ``cfg.interface``/``cfg.channel``;
    returns (stack, None)."""
    import latctl.stack  # noqa: F401 - imported before the clock starts (it takes a second)
    from sim.node_process import NodeProcess, NodeSpec
    from vehicle_io.can_bus import open_bus

    options = {"interface": cfg.interface, "channel": cfg.channel}
    bus = open_bus(cfg.interface, cfg.channel, own_ids=latctl.stack.stack_tx_ids())  # first: a bad interface
    # is one error line, no child
    node = NodeProcess(NodeSpec(bus=options, own_ids=tuple(latctl.stack.node_tx_ids()), trajectory=cfg.trajectory,
                                vehicle=vehicle, rate=cfg.rate, noise=cfg.noise, seed=cfg.seed,
                                max_duration_s=cfg.duration_s + 60.0, record_truth=False,
                                reengage_after_s=REENGAGE_AFTER_S, log=cfg.log_path is not None,
                                log_level=logging.getLogger().getEffectiveLevel()))
    stack = None
    try:
        gnss = node.start()
        try:
            clock = ScaledClock(cfg.rate)
            node.go(clock)
            stack = _build(cfg, traj, vehicle, bus, gnss, clock, stop_event)
            if stack.logger is not None:
                node.attach_logger(stack.logger)
            _drive(stack, cfg, res, wall0, progress,
                   lambda: None if node.running else RuntimeError("the simulator process ended"))
        finally:
            out = node.stop(30.0)
            if stack is not None:
                stack.close()
    finally:
        bus.shutdown()
    if out.stats is not None:
        res.node_late_ticks, res.node_unpublished_ticks = out.stats.late_ticks, out.stats.unpublished_ticks
    res.laps, res.distance_m = out.laps, out.distance_m
    return stack, None


class SoakStats:
    """The soak's cycle-record sink (vehicle_io.loop.CycleSink): streaming statistics of the drive
    into ``res`` (bounded memory for any duration), a memory sample every ``cfg.sample_every_s`` of
    simulated time, and the end of the drive when the simulator fails (``node_error()``, checked
    every cycle)."""

    def __init__(self, stack, cfg: SoakConfig, res: SoakResult, wall0: float, progress, node_error) -> None:
        self.stack, self.cfg, self.res, self.wall0 = stack, cfg, res, wall0
        self.progress, self.node_error = progress, node_error
        self.hist = np.zeros(COMPUTE_BINS + 1, dtype=np.int64)
        self.abs_sum, self.abs_n, self.mle = 0.0, 0, 0.0
        self.next_sample = 0.0
        self.n, self.dist, self.s_last, self.t_last = 0, 0.0, math.nan, math.nan
        self.first_engaged: int | None = None
        self.error: BaseException | None = None
        self.lap_m = stack.loop.path.length_m

    def append(self, rec: dict) -> bool:
        res = self.res
        t = self.t_last = rec["t_s"]
        self.n += 1
        ms = rec["compute_ms"]
        self.hist[min(int(ms / COMPUTE_BIN_MS), COMPUTE_BINS)] += 1
        res.compute_max_ms = max(res.compute_max_ms, ms)
        res.jitter_max_ms = max(res.jitter_max_ms, rec["jitter_ms"])
        if rec["engaged"]:
            if self.first_engaged is None:
                self.first_engaged = self.n - 1
            res.engaged_cycles += 1
            e = abs(rec.get("e_y_cog_m", math.nan))
            if math.isfinite(e):
                self.abs_sum, self.abs_n, self.mle = self.abs_sum + e, self.abs_n + 1, max(self.mle, e)
        if t >= self.next_sample - 1e-9:
            s = _sample(t, self.wall0, self.stack)
            res.samples.append(s)
            if self.progress is not None:
                self.progress(s)
            self.next_sample += self.cfg.sample_every_s
        s_now = rec.get("s_m", math.nan)
        if math.isfinite(s_now):
            if math.isfinite(self.s_last):  # progress along the circuit, across its start
                self.dist += (s_now - self.s_last + 0.5 * self.lap_m) % self.lap_m - 0.5 * self.lap_m
            self.s_last = s_now
        self.error = self.node_error()
        return self.error is not None

    def finish(self, drive) -> None:
        """The figures of the whole drive (``drive``: the loop's DriveResult) into ``res``."""
        res, n = self.res, self.n
        res.cycles = n
        res.engaged_fraction = res.engaged_cycles / (n - self.first_engaged) if self.first_engaged is not None else 0.0
        res.deadline_misses = drive.deadline_misses
        res.deadline_misses_in_steal, res.cpu_steal_s = drive.deadline_misses_in_steal, drive.cpu_steal_s
        # Samples keep t to the ms (_sample): compare at that precision, or the last cycle, sampled
        # already, gets a second sample at the same time.
        if res.samples and res.samples[-1].t_s < round(self.t_last, 3):
            res.samples.append(_sample(self.t_last, self.wall0, self.stack))
        res.disengagements = drive.disengagements
        cum = np.cumsum(self.hist)
        if n:
            res.compute_p50_ms = float(np.searchsorted(cum, 0.5 * n) + 0.5) * COMPUTE_BIN_MS
            res.compute_p99_ms = float(np.searchsorted(cum, 0.99 * n) + 0.5) * COMPUTE_BIN_MS
        res.iae_mean_m = self.abs_sum / self.abs_n if self.abs_n else math.nan
        res.mle_m = self.mle if self.abs_n else math.nan
        res.laps, res.distance_m = int(self.dist // self.lap_m), self.dist


def _drive(stack, cfg: SoakConfig, res: SoakResult, wall0: float, progress, node_error) -> None:
    """``ControlLoop.run`` with the soak's sink; ``node_error()`` is the simulator's failure, if any."""
    stats = SoakStats(stack, cfg, res, wall0, progress, node_error)
    stats.finish(stack.loop.run(stats))
    if stats.error is not None:
        err = stats.error
        raise RuntimeError(f"simulator node failed: {type(err).__name__}: {err}")


def _sample(t: float, wall0: float, stack) -> MemorySample:
    cur, peak = tracemalloc.get_traced_memory() if tracemalloc.is_tracing() else (math.nan, math.nan)
    q = stack.logger.status().queue_depth if stack.logger is not None else 0
    return MemorySample(round(t, 3), round(time.monotonic() - wall0, 3), read_rss_kb(), sys.getallocatedblocks(),
                        cur / 1024.0, peak / 1024.0, q)


def check_log(path, cycles: int, commands_passed: int, transitions: int, sent: dict[str, int] | None,
              misses: int = 0, period_s: float = CONTROL_PERIOD_S) -> dict:
    """Open the finished drive log: complete, nothing dropped, and its message counts equal what the
    loop and the node counted (cycles, command frames, engage transitions, and the sensor frames the
    node sent per message, ``sent``; None: not known, not checked), and the deadline misses its cycle
    records imply equal the loop's count."""
    from mcap.reader import make_reader

    from vehicle_io.mcap_read import DriveLog

    out: dict = {"path": str(path)}
    try:
        log = DriveLog(path)
    except Exception as exc:  # noqa: BLE001 - a broken log is a failed check, reported
        return {**out, "complete": False, "counts_match": False, "error": str(exc)}
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        return {**out, "complete": False, "counts_match": False, "error": "no summary or statistics"}
    topic = {c.id: c.topic for c in summary.channels.values()}
    counts = {topic[i]: n for i, n in summary.statistics.channel_message_counts.items()}
    stats = log.metadata.get("latctl.log_stats", {})
    expected = {
        "/control/cycle": cycles,
        "commands": commands_passed,
        "/control/engage": transitions,
        "deadline_misses": misses,
    }
    got = {
        "/control/cycle": counts.get("/control/cycle", 0),
        "commands": counts.get("/can/decoded/STEER_CMD", 0) + counts.get("/can/decoded/ACCEL_CMD", 0),
        "/control/engage": counts.get("/control/engage", 0),
        "deadline_misses": misses_from_jitter(log.columns("/control/cycle", ["jitter_ms"])["jitter_ms"], period_s),
    }
    # Sensor frames: the stack logs every frame the node sent, up to the ones still in flight at the end.
    frames = {n: counts.get(f"/can/decoded/{n}", 0) for n in sent or ()}
    frames_ok = sent is None or all(sent[n] - 10 <= frames[n] <= sent[n] for n in sent)
    # complete: footer, and every message read (headers) against the summary's counts
    out.update(complete=log.verify(), dropped_total=int(stats.get("dropped_total", "0")), counts=counts,
               chunks=int(summary.statistics.chunk_count),
               expected=expected, got=got, sensor_frames_sent=dict(sent) if sent is not None else None,
               sensor_frames_logged=frames,
               counts_match=got == expected and frames_ok and int(stats.get("dropped_total", "0")) == 0)
    return out
