"""The drive-log tools (``latctl log VERB`` and the ``tools/*.py`` scripts): one module per tool, each
with ``add_arguments(parser)``, ``run(args, prog) -> int`` and ``main(argv) -> int``.

Bad input ends with one line ``PROG: error: ...`` and exit status 2, as in the rest of latctl.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from types import ModuleType

from vehicle_io.tool_cli import OneLineParser, quiet_broken_pipe

# latctl log VERB -> (module of latctl.logtools, also tools/<module>.py; one-line help)
VERBS = {
    "info": ("mcap_info", "summary: completeness, duration, metadata, per-topic counts, rates, gaps, drops"),
    "csv": ("mcap_to_csv", "topics as one time-aligned CSV (or Parquet) table"),
    "candump": ("mcap_to_candump", "raw CAN frames as a candump .log, Vector .asc or .blf file"),
    "decode": ("decode_can", "raw CAN frames decoded with a DBC: listing or CSV"),
    "metrics": ("log_metrics", "IAE, MLE, M_eps, M_zeta (paper 5.1.3) from the log alone"),
    "plot": ("plot_drive", "PNG figures: map and signals (needs matplotlib: the plot extra)"),
    "recover": ("recover", "rewrite a truncated or damaged log into a complete, indexed one"),
}


def run_guarded(run: Callable[[argparse.Namespace, str], int], args: argparse.Namespace, prog: str) -> int:
    """``run(args, prog)``, but a missing optional dependency is one line naming its extra (exit 2)."""
    from latctl.extras import missing_extra

    try:
        return run(args, prog)
    except ImportError as exc:
        advice = missing_extra(exc)
        if advice is None:
            raise
        print(f"{prog}: error: {advice}", file=sys.stderr)
        return 2


def tool_main(module: ModuleType, argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """The command line of one tool module (``tools/<name>.py`` calls this through ``module.main``)."""
    quiet_broken_pipe()
    ap = OneLineParser(prog=prog, description=module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    module.add_arguments(ap)
    args = ap.parse_args(argv)
    return run_guarded(module.run, args, ap.prog)
