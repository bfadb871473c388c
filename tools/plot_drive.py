#!/usr/bin/env python3
"""``latctl log plot``, as a script: the code is latctl/logtools/plot_drive.py (needs latctl importable:
installed, ``pip install -e .``, or PYTHONPATH set to the checkout)."""

import sys

from latctl.logtools.plot_drive import main

if __name__ == "__main__":
    sys.exit(main())
