"""Where the stack's 20 Hz cycle spends its time, and a digest of what it sends and logs (issue #18's loop figure).

Runs ``latctl.virtual_time.run_virtual_time`` of the checkout given (first on the path; default:
the one this script is in): the stack's ControlLoop against the simulator node over CAN frames and NMEA, with its
MCAP log, in virtual time. Three modes:

- default: per cycle, the thread CPU of each part of ``ControlLoop.cycle`` (wrappers around the
  loop's parts; mean, p50, p99 in us) and of the frames and NMEA it received since the cycle before;
- ``--opcodes``: the Python opcodes each cycle executes, by function (a deterministic measure of the
  interpreted work, blind to C and compiled kernels; sys.settrace, so CPU figures mean nothing here);
- ``--digest``: a hash of every frame the loop sent and of every log message (topic, log time,
  sequence, data; the timing fields of /control/cycle left out), with the clock's wall zero and the
  bus name fixed: two checkouts whose loops behave alike print the same lines.

A benchmark, not a test: on a shared machine quote medians over runs that alternate the checkouts:

    git worktree add /tmp/base <commit>
    python tools/bench_loop.py /tmp/base; python tools/bench_loop.py .; python tools/bench_loop.py /tmp/base
    python tools/bench_loop.py /tmp/base --digest; python tools/bench_loop.py . --digest
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import sys
import tempfile
import time
import uuid
from pathlib import Path

# The cycle's parts: (label, attribute path from the loop, method); the rx: ones run between cycles.
PARTS = (
    ("inputs+monitors", "", "_inputs"), ("loc.odometry", "loc", "update_odometry"),
    ("gnss.latest", "gnss", "latest"), ("loc.update_gnss", "loc", "update_gnss"), ("loc.pose", "loc", "pose"),
    ("loc.cycle", "loc", "cycle"),  # since 4362fd3 the three above in one call (a checkout lacking a part skips it)
    ("lateral.observe", "lateral", "observe"), ("lateral.command", "lateral", "command"),
    ("codec.encode", "codec", "encode"), ("gate.check", "gate", "check"), ("send+log_tx", "", "_send"),
    ("log_engage", "", "_log_engage"), ("log_fix", "logger", "log_fix"), ("log_pose", "logger", "log_pose"),
    ("log_cycle", "logger", "log_cycle"), ("rx:store.feed", "store", "feed"), ("rx:gnss.feed", "gnss", "feed"),
)
DIGEST_SCENARIOS = {
    "clean": (),
    "faults": ("can_loss:msg=IMU,p=60@3s+2s", "gnss_outage@6s+1s", "can_corrupt:p=30@8s+1s",
               "steer_hijack@10s+0.5s"),
}
TIMING_FIELDS = ("compute_ms", "compute_cpu_ms", "cycle_ms")


def _wrap(obj, name: str, label: str, acc: dict[str, float]) -> None:
    inner = getattr(obj, name)

    def timed(*a, **k):
        c = time.thread_time()
        try:
            return inner(*a, **k)
        finally:
            acc[label] += time.thread_time() - c

    setattr(obj, name, timed)


def _drive(controller: str, seconds: float, on_loop, log_path: Path, faults=()):
    from controllers.registry import get_setup
    from controllers.vehicle_params import default_vehicle
    from latctl.virtual_time import run_virtual_time
    from reference.trajectories import get_trajectory
    from sim.faults import parse_fault

    return run_virtual_time(get_trajectory("T1"), get_setup(controller), default_vehicle(), seed=3,
                            t_max_s=seconds, on_loop=on_loop, log_path=log_path,
                            faults=[parse_fault(f) for f in faults])


def sections(controller: str, seconds: float, log_path: Path) -> dict:
    import numpy as np

    acc: dict[str, float] = collections.defaultdict(float)
    rows: list[dict[str, float]] = []

    def on_loop(loop) -> None:
        for label, attr, name in PARTS:
            obj = getattr(loop, attr) if attr else loop
            if obj is not None and hasattr(obj, name):
                _wrap(obj, name, label, acc)
        inner = loop.cycle

        def cycle(t, jitter):
            row = {k: v for k, v in acc.items() if k.startswith("rx:")}
            acc.clear()
            c = time.thread_time()
            rec = inner(t, jitter)
            row.update(acc, total=time.thread_time() - c, compute=rec["compute_cpu_ms"] * 1e-3)
            rows.append(row)
            return rec

        loop.cycle = cycle

    _drive(controller, seconds, on_loop, log_path)
    rows = rows[20:]  # the first second: the pose converging, caches warming
    keys = ["total", "compute"] + [label for label, _, _ in PARTS]
    out = {}
    for k in keys:
        a = np.array([r.get(k, 0.0) for r in rows]) * 1e6
        out[k] = [round(float(a.mean()), 1), round(float(np.percentile(a, 50)), 1),
                  round(float(np.percentile(a, 99)), 1)]
    parts = sum(out[label][0] for label, _, _ in PARTS if not label.startswith("rx:"))
    out["cycle's own code"] = [round(out["total"][0] - parts, 1)]
    return {"cycles": len(rows), "cpu_us [mean, p50, p99]": out}


def opcodes(controller: str, seconds: float, log_path: Path, top: int) -> dict:
    count: collections.Counter[tuple[str, str]] = collections.Counter()
    cycles = [0]

    def tracer(frame, event, _arg):
        frame.f_trace_opcodes = True  # read by the interpreter: one "opcode" event per instruction
        if event == "opcode":
            code = frame.f_code
            count[(code.co_filename.split("site-packages/")[-1], code.co_name)] += 1
        return tracer

    def on_loop(loop) -> None:
        inner = loop.cycle

        def cycle(t, jitter):
            cycles[0] += 1
            sys.settrace(tracer)
            try:
                return inner(t, jitter)
            finally:
                sys.settrace(None)

        loop.cycle = cycle

    _drive(controller, seconds, on_loop, log_path)
    n = max(cycles[0], 1)
    return {"opcodes_per_cycle": round(sum(count.values()) / n),
            "by_function": {f"{f}:{name}": round(c / n, 1) for (f, name), c in count.most_common(top)}}


def digest(controller: str, seconds: float, log_path: Path, faults) -> dict:
    from vehicle_io.mcap_read import DriveLog

    sent = hashlib.sha256()
    frames = [0]

    def on_loop(loop) -> None:
        inner = loop._send

        def send(msg):
            sent.update(f"{msg.arbitration_id:x}:{bytes(msg.data).hex()}\n".encode())
            frames[0] += 1
            inner(msg)

        loop._send = send

    # the log clock's wall zero and the virtual bus's name (in every raw frame) fixed, so two runs compare
    setattr(time, "time_ns", lambda: 10**18)  # noqa: B010 - a process of its own, patched for good
    setattr(uuid, "uuid4", lambda: uuid.UUID(int=0x1234))  # noqa: B010
    _drive(controller, seconds, on_loop, log_path, faults)
    out = {"sent_frames": [frames[0], sent.hexdigest()[:16]]}
    log = DriveLog(log_path)
    for topic in sorted(log.topics):
        raw = log.raw([topic])
        h = hashlib.sha256()
        for t_ns, seq, data in zip(raw.log_time_ns, raw.sequence, raw.data, strict=True):
            if topic == "/control/cycle":
                rec = json.loads(data)
                for k in TIMING_FIELDS:
                    rec.pop(k, None)
                data = json.dumps(rec, sort_keys=True).encode()
            h.update(f"{t_ns} {seq} ".encode() + data + b"\n")
        out[topic] = [len(raw.data), h.hexdigest()[:16]]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkout", nargs="?", default=str(Path(__file__).resolve().parent.parent),
                    help="the checkout whose stack runs (default: this script's)")
    ap.add_argument("--controller", default="lqr-1")
    ap.add_argument("--seconds", type=float, default=20.0, help="drive time")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--opcodes", type=int, nargs="?", const=30, metavar="TOP",
                      help="Python opcodes per cycle, the TOP functions (default 30)")
    mode.add_argument("--digest", action="store_true", help="digests of the frames sent and the log, per scenario")
    args = ap.parse_args(argv)
    if not (Path(args.checkout) / "vehicle_io" / "loop.py").is_file():
        ap.error(f"{args.checkout}: not a latctl checkout (no vehicle_io/loop.py)")
    if args.seconds <= 0:
        ap.error("--seconds must be > 0")
    sys.path.insert(0, str(Path(args.checkout).resolve()))
    from controllers.registry import get_setup

    try:
        get_setup(args.controller)
    except (KeyError, ValueError) as exc:  # an unknown setup: KeyError with the known ones
        ap.error(str(exc).strip('"'))
    with tempfile.TemporaryDirectory() as tmp:
        if args.digest:
            for name, faults in DIGEST_SCENARIOS.items():
                res = digest(args.controller, args.seconds, Path(tmp) / f"{name}.mcap", faults)
                print(json.dumps({"checkout": args.checkout, "scenario": name, **res}, sort_keys=True))
        elif args.opcodes is not None:
            print(json.dumps({"checkout": args.checkout, **opcodes(args.controller, args.seconds,
                                                                  Path(tmp) / "x.mcap", args.opcodes)}))
        else:
            print(json.dumps({"checkout": args.checkout, "controller": args.controller,
                              **sections(args.controller, args.seconds, Path(tmp) / "x.mcap")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
