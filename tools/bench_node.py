"""The simulator node's CPU cost per 10 ms tick, alone in virtual time (issue #18's node figure).

Runs ``sim.sim_node.SimulatorNode`` of the checkout given (first on the path; default: this one) with
no stack and a GNSS sink, ``--reps`` drives of ``--seconds`` of T1, and prints per drive the node's
own tick timing (CPU mean, p50, p99 of its ticks, ``tick_mean_us``: the node's figure) and the
process CPU per tick (``cpu_mean_us``: the node's warm-up before its first tick, the schedule and
the virtual bus's drain included) in microseconds. ``--bus``: where the frames go: ``virtual``
(python-can's, drained at every tick; its send deepcopies each frame, ~17 us a frame with the drain
here, a cost of the test bus), ``null`` (takes each frame at no cost: the node's own CPU alone; on
SocketCAN a send is one syscall) or ``udp_multicast`` (a private group of this host, as ``latctl demo``
and a two-process soak use it: each frame's send and the read of its echo, which that interface
returns to its sender, are in the tick). A benchmark, not a test: quote medians, and compare two
checkouts in one run of the machine, alternating them:

    python tools/bench_node.py /tmp/base; python tools/bench_node.py .; python tools/bench_node.py /tmp/base
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkout", nargs="?", default=".", help="the checkout whose node runs (default: .)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0, help="node time per drive")
    ap.add_argument("--bus", choices=("virtual", "null", "udp_multicast"), default="virtual",
                    help="virtual: python-can's virtual bus (default); null: frames cost nothing; "
                    "udp_multicast: the two-process stand-in bus (its echoes read back)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(args.checkout).resolve()))
    import can

    from latctl.virtual_time import VirtualClock
    from reference.trajectories import get_trajectory
    from sim.sim_node import SimulatorNode
    from vehicle_io.can_bus import open_bus

    class NullBus(can.BusABC):
        """Takes every frame and hears nothing."""

        def __init__(self) -> None:
            super().__init__(channel="null")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

        def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
            return None, False

    if args.bus == "udp_multicast":
        from latctl.stack import node_tx_ids
        from sim.node_process import private_multicast_bus

        opts = private_multicast_bus()
        bus = open_bus(opts.pop("interface"), opts.pop("channel"), own_ids=node_tx_ids(), **opts)
    else:
        bus = NullBus() if args.bus == "null" else open_bus("virtual", "bench-node")
    other = open_bus("virtual", "bench-node") if args.bus == "virtual" else None  # the frames' other end

    def drain(_now: float) -> None:
        while other is not None and other.recv(0.0) is not None:
            pass

    class Sink:
        writes_dropped = 0

        def write(self, data: bytes) -> bool:
            return True

    clock = VirtualClock(drain)
    rows = []
    try:
        for _ in range(args.reps):
            node = SimulatorNode(bus, get_trajectory("T1"), clock=clock, gnss_port=Sink())  # type: ignore[arg-type]
            clock.t_s = 0.0
            t0 = time.process_time()
            node.run(threading.Event(), args.seconds)
            cpu = time.process_time() - t0
            st = node.stats()
            tick_cpu_s = [c for _, c in node.schedule.times]
            rows.append({"cpu_mean_us": 1e6 * cpu / st.ticks, "tick_mean_us": 1e6 * sum(tick_cpu_s) / len(tick_cpu_s),
                         "cpu_p50_us": 1e6 * st.cpu_p50_s,
                         "cpu_p99_us": 1e6 * st.cpu_p99_s, "ticks": st.ticks})
    finally:
        bus.shutdown()
        if other is not None:
            other.shutdown()
    print(json.dumps({"checkout": args.checkout, "bus": args.bus, "drives": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
