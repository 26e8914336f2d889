"""``python -m pulsectl``: the same as the ``pulsectl`` command."""

import sys

from pulsectl.cli import main

sys.exit(main())
