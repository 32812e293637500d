"""``python -m lrfcal``: the ``lrfcal`` command line."""

import sys

from lrfcal.cli import main

sys.exit(main())
