#!/usr/bin/env python3
"""``latctl log info``, as a script: the code is latctl/logtools/mcap_info.py (needs latctl importable:
installed, ``pip install -e .``, or PYTHONPATH set to the checkout)."""

import sys

from latctl.logtools.mcap_info import main

if __name__ == "__main__":
    sys.exit(main())
