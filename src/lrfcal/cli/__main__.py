"""``python -m lrfcal.cli``."""

import sys

from lrfcal.cli import main

sys.exit(main())
