"""``python -m sindyc_ev``: the ``sindyc-ev`` command."""

import sys

from sindyc_ev.cli import main

if __name__ == "__main__":
    sys.exit(main())
