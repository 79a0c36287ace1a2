"""``python -m psvh.bench``: see :mod:`psvh.bench`."""

import sys

from psvh.bench.cli import main

sys.exit(main())
