#!/usr/bin/env python3
"""``latctl log metrics``, as a script: the code is latctl/logtools/log_metrics.py (needs latctl importable:
installed, ``pip install -e .``, or PYTHONPATH set to the checkout)."""

import sys

from latctl.logtools.log_metrics import main

if __name__ == "__main__":
    sys.exit(main())
