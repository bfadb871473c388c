"""Command-line conventions shared by ``latctl`` and the ``tools/`` scripts."""

from __future__ import annotations

import argparse
import signal


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``PROG: error: ...``) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def quiet_broken_pipe() -> None:
    """Piped into ``head``: end quietly like other Unix tools instead of a BrokenPipeError."""
    if hasattr(signal, "SIGPIPE"):
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
