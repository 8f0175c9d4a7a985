"""``python -m ecfleet``: the ``ecfleet`` command line."""

from __future__ import annotations

import sys

from ecfleet.missions.cli import main

if __name__ == "__main__":
    sys.exit(main())
