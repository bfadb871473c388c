"""``python -m latctl ...``: the same as the ``latctl`` command (latctl.cli)."""

import sys

from latctl.cli import main

sys.exit(main())
