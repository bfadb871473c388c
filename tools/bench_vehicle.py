#!/usr/bin/env python3
"""Benchmark of the batched vehicle (sim.vehicle): vehicle-steps per second for N = 1 and N = 200,
and the projected wall time of the paper's robustness campaign (217 400 closed-loop runs of T5,
§5.3) on this machine, from a measured closed-loop batch of 200 Monte Carlo variants.

    python tools/bench_vehicle.py [--seconds 3] [--campaign-setups pid-1,nlmpc-3]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def vehicle_steps_per_s(n: int, seconds: float) -> float:
    import numpy as np

    from controllers.vehicle_params import default_vehicle
    from sim.variants import sample_variants
    from sim.vehicle import BatchVehicle, VehicleState, VehicleVariants

    p = default_vehicle()
    car = BatchVehicle(p, VehicleVariants.nominal(p, 1) if n == 1 else sample_variants(n, 0))
    st = VehicleState.zeros(n)
    st.v_x_mps[:] = 20.0
    car.reset(st)
    ref = np.full(n, 0.3)
    steps, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        car.step(ref, 0.0, 0.05)  # 5 substeps of 10 ms
        steps += 5
    return n * steps / (time.process_time() - t0)


def campaign_projection(setup_name: str, variants: int = 200) -> dict:
    from controllers.registry import get_setup
    from sim.closed_loop import simulate
    from sim.trajectories import get_trajectory
    from sim.variants import sample_variants

    t0 = time.process_time()
    res = simulate(get_trajectory("T5"), get_setup(setup_name), variants=sample_variants(variants, 1), record=False)
    cpu = time.process_time() - t0
    runs_per_cpu_s = variants / cpu
    return {"setup": setup_name, "variants": variants, "cpu_s": round(cpu, 2),
            "success_rate": float(res.success.mean()), "runs_per_cpu_s": round(runs_per_cpu_s, 2),
            "paper_campaign_h_on_2_cores": round(217_400 / runs_per_cpu_s / 2 / 3600, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=3.0, help="CPU seconds per vehicle measurement")
    ap.add_argument("--campaign-setups", default="pid-1,nlmpc-3", help="setups whose 200-variant T5 batch is timed")
    args = ap.parse_args()
    out = {f"vehicle_steps_per_cpu_s_N{n}": round(vehicle_steps_per_s(n, args.seconds)) for n in (1, 200)}
    out["campaign"] = [campaign_projection(s) for s in args.campaign_setups.split(",") if s]
    out["load_average"] = os.getloadavg()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
