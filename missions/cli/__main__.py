"""``python -m ecfleet.missions.cli``: the ``ecfleet`` command."""

import sys

from ecfleet.missions.cli import main

sys.exit(main())
