"""``python -m lrfcal``: the ``lrfcal`` command line."""

import sys

from lrfcal.cli import main

if __name__ == "__main__":  # not again in a worker process that re-imports it
    sys.exit(main())
