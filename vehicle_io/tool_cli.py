"""Command-line conventions shared by ``latctl`` and the ``tools/`` scripts."""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path

STDOUT = "-"
"""The conventional name of standard output as an output argument."""


def path_or_stdout(value: str) -> Path | None:
    """argparse ``type`` of an output that may go to standard output: ``-`` -> None (stdout)."""
    return None if value == STDOUT else Path(value)


def file_path(value: str) -> Path:
    """argparse ``type`` of an output that must be a file or directory: ``-`` is refused, in one line
    (rather than creating a file named ``-``)."""
    if value == STDOUT:
        raise argparse.ArgumentTypeError("'-' (standard output) is not possible here: give a path")
    return Path(value)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``PROG: error: ...``) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


class DeprecatedAlias(argparse.Action):
    """An old spelling kept for one release (issue #15): hidden from ``--help``, it does what ``new``
    does (same ``dest``; a flag when ``nargs=0``) and says on stderr that it is deprecated."""

    def __init__(self, option_strings, dest, new: str, nargs=0, **kw) -> None:
        self.new = new
        super().__init__(option_strings, dest, nargs=nargs, help=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(f"{parser.prog}: warning: {option_string} is deprecated, use {self.new} "
              "(the old spelling goes in the next release)", file=sys.stderr)
        setattr(namespace, self.dest, True if self.nargs == 0 else values)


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
