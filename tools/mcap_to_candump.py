#!/usr/bin/env python3
"""``latctl log candump``, as a script: the code is latctl/logtools/mcap_to_candump.py (needs latctl importable:
installed, ``pip install -e .``, or PYTHONPATH set to the checkout)."""

import sys

from latctl.logtools.mcap_to_candump import main

if __name__ == "__main__":
    sys.exit(main())
