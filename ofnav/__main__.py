"""``python -m ofnav``: the ``ofnav`` command (see :mod:`ofnav.cli`)."""

import sys

from ofnav.cli import main

sys.exit(main())
