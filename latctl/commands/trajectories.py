"""``latctl trajectories``: the benchmark trajectories of Table 2 and their straight sections."""

from __future__ import annotations

import json
from typing import Any

from reference.trajectories import TRAJECTORY_NAMES, get_trajectory


def add_parser(sub) -> None:
    p = sub.add_parser("trajectories", help="list the benchmark trajectories T1-T6 (Table 2)")
    p.add_argument("--json", action="store_true", help="one JSON object per trajectory")
    p.add_argument("--export", metavar="DIR", help="also write each path as DIR/NAME.csv")
    p.set_defaults(func=run)


def run(args) -> int:
    rows: list[dict[str, Any]] = []
    for name in TRAJECTORY_NAMES:
        tr = get_trajectory(name)
        lim = tr.limits
        straights = tr.straight_sections()
        rows.append({
            "name": name, "purpose": tr.purpose, "length_m": round(tr.length_m, 3),
            "duration_s": round(tr.duration_s, 2), "max_speed_mps": round(float(tr.speed_mps.max()), 3),
            "limits": {"max_speed_mps": round(lim.max_speed_mps, 4), "max_accel_mps2": lim.max_accel_mps2,
                       "max_decel_mps2": lim.max_decel_mps2, "max_lat_accel_mps2": lim.max_lat_accel_mps2},
            "straight_sections": len(straights),
            "straight_durations_s": [round(s.duration_s, 2) for s in straights],
        })
        if args.export:
            from pathlib import Path

            Path(args.export).mkdir(parents=True, exist_ok=True)
            tr.to_csv(Path(args.export) / f"{name}.csv")
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return 0
    print(f"{'name':4} {'length m':>9} {'dur s':>6} {'vmax km/h':>9} {'ax+':>4} {'ax-':>4} {'ay':>4} "
          f"{'straights (s)':<28} purpose")
    for r in rows:
        rl = r["limits"]
        st = ", ".join(f"{d:.1f}" for d in r["straight_durations_s"])
        print(f"{r['name']:4} {r['length_m']:9.1f} {r['duration_s']:6.1f} {r['max_speed_mps'] * 3.6:9.1f} "
              f"{rl['max_accel_mps2']:4.1f} {rl['max_decel_mps2']:4.1f} {rl['max_lat_accel_mps2']:4.1f} "
              f"{r['straight_sections']}: {st:<25} {r['purpose']}")
    return 0
