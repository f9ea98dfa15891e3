"""``python -m apg``: the ``apg`` command."""

import sys

from apg.cli import main

sys.exit(main())
