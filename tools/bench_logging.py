#!/usr/bin/env python3
"""Benchmark drive logging: hot-path cost of the log calls, bytes per minute, mcap_to_csv on one hour.

A synthetic drive with the shapes of a real one (dbc/latctl.dbc traffic at its cycle times: 340
frames/s; 20 Hz control cycles and poses; GGA+RMC NMEA and fixes at 10 Hz):
1. real time for ``--realtime-s`` s: a thread plays the CAN receiver, the main thread the 20 Hz loop;
   every ``log_*`` call is timed (p50 / p99 / max);
2. ``--hours`` of driving written as fast as the writer goes (lossless mode), then
   ``tools/mcap_to_csv.py --topic /control/cycle`` on it, as a user would run it.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import cantools
import numpy as np

from vehicle_io.mcap_log import DriveLogger, run_metadata
from vehicle_io.mcap_read import DriveLog
from vehicle_io.tool_cli import file_path

REPO = Path(__file__).resolve().parent.parent
DBC = REPO / "dbc" / "latctl.dbc"
TICK_NS = 10_000_000  # 100 Hz base tick


def _nmea(body: str) -> str:
    c = 0
    for ch in body:
        c ^= ord(ch)
    return f"${body}*{c:02X}"


class SyntheticDrive:
    """Signals of a car driving a 200 m straight then a 50 m radius arc, repeated, at ~15 m/s."""

    def __init__(self, db: cantools.database.Database, seed: int = 0) -> None:
        self.db = db
        self.rng = np.random.default_rng(seed)
        self.msgs = {n: db.get_message_by_name(n) for n in
                     ("STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS", "STEER_CMD", "ACCEL_CMD")}

    def state(self, t: float) -> dict[str, float]:
        v = 15.0 + 0.5 * math.sin(0.05 * t)
        s = v * t
        kappa = 0.02 if (s % 400.0) > 200.0 else 0.0
        e_y = 0.05 * math.sin(0.7 * t) + 0.002 * self.rng.standard_normal()
        return {"v": v, "s": s, "kappa": kappa, "e_y": e_y, "delta": 15.7 * math.atan(2.46 * kappa)}

    def frame(self, name: str, k: int, st: dict[str, float]) -> can.Message:
        m = self.msgs[name]
        n = self.rng.standard_normal
        values = {
            "STEER_STATUS": {"ANGLE_RAD": st["delta"] + 0.003 * n(), "RATE_RADPS": 0.01 * n(),
                             "TORQUE_NM": 1.0 + 0.1 * n(), "MODE": 2},
            "IMU": {"YAW_RATE_RADPS": st["v"] * st["kappa"] + 0.001 * n(), "ACCEL_LONG_MPS2": 0.02 * n(),
                    "ACCEL_LAT_MPS2": st["v"] ** 2 * st["kappa"] + 0.02 * n()},
            "WHEEL_SPEEDS": {w: st["v"] + 0.01 * n() for w in ("FL_MPS", "FR_MPS", "RL_MPS", "RR_MPS")},
            "POWERTRAIN_STATUS": {"ACCEL_ACTUAL_MPS2": 0.02 * n(), "SPEED_MPS": st["v"], "MODE": 2},
            "STEER_CMD": {"ANGLE_REQ_RAD": st["delta"], "ENABLE": 1},
            "ACCEL_CMD": {"ACCEL_REQ_MPS2": 0.01 * n(), "ENABLE": 1},
        }[name]
        values.update(COUNTER=k % 16, CHECKSUM=0)
        return can.Message(arbitration_id=m.frame_id, data=m.encode(values), is_extended_id=False,
                           channel="can0")

    def cycle(self, t: float, st: dict[str, float], straight: bool) -> dict[str, object]:
        u_fb = -0.02 * st["e_y"]
        return {"t_s": t, "s_m": st["s"], "e_y_cog_m": st["e_y"], "e_y_preview_m": 1.3 * st["e_y"],
                "e_psi_rad": 0.01 * math.cos(0.7 * t), "kappa_1pm": st["kappa"], "u_ff": st["delta"] / 8.38,
                "u_fb": u_fb, "sw_angle_cmd_rad": st["delta"] + 8.38 * u_fb, "sw_angle_meas_rad": st["delta"],
                "v_mps": st["v"], "compute_ms": 0.4 + 0.05 * self.rng.random(),
                "jitter_ms": 0.2 * self.rng.random(), "deadline_miss": False, "engaged": True,
                "straight": straight}


def write_drive(lg: DriveLogger, drive: SyntheticDrive, seconds: float, t0_ns: int) -> None:
    """Log ``seconds`` of the synthetic drive with explicit (simulated) time stamps."""
    for k in range(int(seconds * 100)):
        t_ns = t0_ns + k * TICK_NS
        t = k * 0.01
        st = drive.state(t)
        names = ["STEER_STATUS", "IMU"] + (["WHEEL_SPEEDS", "POWERTRAIN_STATUS"] if k % 2 == 0 else [])
        for name in names:
            msg = drive.frame(name, k, st)
            msg.timestamp = t_ns / 1e9
            lg.log_can_rx(msg)
        if k % 5 == 0:
            lg.log_cycle(drive.cycle(t, st, st["kappa"] == 0.0), t_ns=t_ns)
            for name in ("STEER_CMD", "ACCEL_CMD"):
                msg = drive.frame(name, k // 5, st)
                msg.timestamp = t_ns / 1e9
                lg.log_can_tx(msg)
            lg.log_pose(st["s"], st["e_y"], 0.0, t_ns=t_ns)
        if k % 10 == 0:
            hhmmss = time.strftime("%H%M%S", time.gmtime(t_ns // 1_000_000_000))
            lat, lon = 40.3 + st["s"] * 9e-6, -3.4
            lg.log_nmea(_nmea(f"GNGGA,{hhmmss}.{k % 100:02d},{lat * 100:.5f},N,00324.00000,W,4,14,0.7,"
                              f"612.3,M,51.0,M,1.0,0000"), t_ns=t_ns)
            lg.log_nmea(_nmea(f"GNRMC,{hhmmss}.{k % 100:02d},A,{lat * 100:.5f},N,00324.00000,W,"
                              f"{st['v'] * 1.944:.2f},0.0,010124,,,D"), t_ns=t_ns)
            lg.log_fix(lat, lon, 612.3, [0.0004, 0.0004, 0.001], t_ns=t_ns)


def bench_realtime(db: cantools.database.Database, seconds: float, out: Path) -> None:
    drive = SyntheticDrive(db, seed=1)
    stop = threading.Event()
    rx_times: list[int] = []

    ticks = int(seconds * 100) + 100
    rx_frames = [[drive.frame(n, k, drive.state(k * 0.01)) for n in
                  (["STEER_STATUS", "IMU"] + (["WHEEL_SPEEDS", "POWERTRAIN_STATUS"] if k % 2 == 0 else []))]
                 for k in range(ticks)]  # made beforehand: only the logger's cost is timed
    cycles = [drive.cycle(j * 0.05, drive.state(j * 0.05), True) for j in range(ticks // 5)]
    tx_frames = [[drive.frame(n, j, drive.state(j * 0.05)) for n in ("STEER_CMD", "ACCEL_CMD")]
                 for j in range(ticks // 5)]

    def receiver() -> None:  # plays the python-can Notifier thread: 340 frames/s
        listener = lg.as_listener()
        k = 0
        next_t = time.perf_counter()
        while not stop.is_set() and k < ticks:
            for f in rx_frames[k]:
                f.timestamp = time.time()
                t = time.perf_counter_ns()
                listener.on_message_received(f)
                rx_times.append(time.perf_counter_ns() - t)
            k += 1
            next_t += 0.01
            time.sleep(max(0.0, next_t - time.perf_counter()))

    cycle_times: list[int] = []
    tx_times: list[int] = []
    with DriveLogger(out, dbc_path=DBC, metadata=run_metadata(trajectory="synthetic")) as lg:
        th = threading.Thread(target=receiver, daemon=True)
        th.start()
        next_t = time.perf_counter()
        for j in range(int(seconds * 20)):
            t = time.perf_counter_ns()
            lg.log_cycle(cycles[j])
            cycle_times.append(time.perf_counter_ns() - t)
            for msg in tx_frames[j]:
                t = time.perf_counter_ns()
                lg.log_can_tx(msg)
                tx_times.append(time.perf_counter_ns() - t)
            next_t += 0.05
            time.sleep(max(0.0, next_t - time.perf_counter()))
        stop.set()
        th.join()
    st = lg.status()
    for name, v in (("log_cycle", cycle_times), ("log_can_tx", tx_times), ("listener rx", rx_times)):
        a = np.asarray(v) / 1e3
        print(f"  {name:12s} n={a.size:6d}  p50 {np.percentile(a, 50):6.1f} us  p99 {np.percentile(a, 99):6.1f} us"
              f"  max {a.max():7.1f} us")
    print(f"  dropped {st.dropped_total}, error {st.error}, file {out.stat().st_size / 1e6:.2f} MB")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--realtime-s", type=float, default=20.0, help="length of the real-time run [s]")
    ap.add_argument("--hours", type=float, default=1.0, help="driving time of the big log [h]")
    ap.add_argument("--keep", type=file_path, help="keep the big log at this path")
    args = ap.parse_args()
    db = cantools.database.load_file(str(DBC))
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        if args.realtime_s > 0:
            print(f"1. real-time logging, {args.realtime_s:.0f} s (20 Hz loop + 340 CAN frames/s):")
            bench_realtime(db, args.realtime_s, tmpd / "rt.mcap")
        big = args.keep or tmpd / "hour.mcap"
        seconds = args.hours * 3600.0
        if seconds <= 0:
            return 0
        print(f"2. writing {seconds / 60:.0f} min of driving (lossless) ...", flush=True)
        t = time.perf_counter()
        with DriveLogger(big, dbc_path=DBC, metadata=run_metadata(trajectory="synthetic"),
                         lossless=True, overwrite=True) as lg:  # --keep names the file to (re)write
            write_drive(lg, SyntheticDrive(db), seconds, time.time_ns())
        wall = time.perf_counter() - t
        size = big.stat().st_size
        log = DriveLog(big)
        print(f"  {log.message_count} messages in {wall:.1f} s; {size / 1e6:.1f} MB = "
              f"{size / 1e6 / (seconds / 60):.2f} MB per minute of driving")
        out_csv = tmpd / "cycle.csv"
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run([sys.executable, str(REPO / "tools" / "mcap_to_csv.py"), str(big), "--topic",
                        "/control/cycle", "-o", str(out_csv)], check=True)
        t_csv = time.perf_counter() - t
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = cpu1.ru_utime - cpu0.ru_utime + cpu1.ru_stime - cpu0.ru_stime
        rows = sum(1 for _ in open(out_csv)) - 1
        print(f"3. mcap_to_csv --topic /control/cycle: {t_csv:.2f} s wall, {cpu:.2f} s CPU, for {rows} rows "
              f"(goal < 10 s; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
        t = time.perf_counter()
        n = DriveLog(big).columns("/can/raw")["log_time_ns"].size
        print(f"   (in-process: /can/raw to columns, {n} frames: {time.perf_counter() - t:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
