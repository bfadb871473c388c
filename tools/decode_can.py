#!/usr/bin/env python3
"""``latctl log decode``, as a script: the code is latctl/logtools/decode_can.py (needs latctl importable:
installed, ``pip install -e .``, or PYTHONPATH set to the checkout)."""

import sys

from latctl.logtools.decode_can import main

if __name__ == "__main__":
    sys.exit(main())
