"""IAE, MLE, M_eps and M_zeta (§5.1.3) of a drive, from its log alone (/control/cycle).

Uses t_s, e_y_cog_m, u_fb and the per-cycle straight and engaged flags logged by the loop, through
reference.metrics.evaluate_drive, the definition the loop itself reports: the span from the first to the
last engaged cycle counts (--all-cycles: every cycle, reference.metrics.evaluate).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from latctl.logtools import tool_main
from vehicle_io.log_schema import TOPIC_CYCLE
from vehicle_io.mcap_read import DriveLog, LogError


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("log", type=Path, help="drive log (.mcap)")
    ap.add_argument("--all-cycles", action="store_true", help="include cycles outside the engaged span")
    ap.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace, prog: str) -> int:
    try:
        log = DriveLog(args.log)
        c = log.columns(TOPIC_CYCLE)
        missing = [f for f in ("t_s", "e_y_cog_m", "u_fb", "straight") if f not in c]
        if missing:
            raise LogError(f"{args.log}: {TOPIC_CYCLE} lacks {', '.join(missing)}")
        from reference.metrics import evaluate, evaluate_drive  # scipy: once the input is known to be good

        straight = np.asarray([bool(x) for x in c["straight"]])
        m: Mapping[str, float | np.ndarray]  # evaluate: floats for one run; evaluate_drive: floats
        try:
            if args.all_cycles or "engaged" not in c:
                m = evaluate(c["t_s"], c["e_y_cog_m"], c["u_fb"], straight)
            else:
                engaged = np.asarray([bool(x) for x in c["engaged"]])
                if not engaged.any():
                    raise LogError(f"{args.log}: never engaged (use --all-cycles to evaluate anyway)")
                m = evaluate_drive(c["t_s"], c["e_y_cog_m"], c["u_fb"], straight, engaged)
        except ValueError as exc:
            raise LogError(f"{args.log}: {exc}") from None
    except (LogError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    out = {k: float(v) for k, v in m.items()}
    out["cycles"] = int(np.asarray(c["t_s"]).size)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"IAE {out['iae_m']:.4f} m  MLE {out['mle_m']:.4f} m  M_eps {out['m_eps']:.4f}  "
              f"M_zeta {out['m_zeta']:.4f}  ({out['cycles']} cycles)")
    return 0



def main(argv: list[str] | None = None) -> int:
    return tool_main(sys.modules[__name__], argv)
