"""``python -m sindyc_ev``: the ``sindyc-ev`` command."""

import sys

from sindyc_ev.cli import main

sys.exit(main())
