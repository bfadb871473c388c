#!/usr/bin/env python3
"""``latctl log recover``, as a script: the code is latctl/logtools/recover.py (needs latctl importable:
installed, ``pip install -e .``, or PYTHONPATH set to the checkout)."""

import sys

from latctl.logtools.recover import main

if __name__ == "__main__":
    sys.exit(main())
