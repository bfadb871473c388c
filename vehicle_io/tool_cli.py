"""Command-line conventions shared by ``latctl`` and the ``tools/`` scripts."""

from __future__ import annotations

import argparse
import math
import signal


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``PROG: error: ...``) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def quiet_broken_pipe() -> None:
    """Piped into ``head``: end quietly like other Unix tools instead of a BrokenPipeError."""
    if hasattr(signal, "SIGPIPE"):
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)


def finite_float(text: str) -> float:
    """argparse ``type=``: a float that is not NaN or infinite (float() accepts "nan", "inf")."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid float value: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v
