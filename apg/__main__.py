"""``python -m apg``: the ``apg`` command."""

import sys

from apg.cli import main

if __name__ == "__main__":  # not when a spawned worker (dask, multiprocessing) imports it
    sys.exit(main())
