"""``python -m psvh.gpu_check``: see :mod:`psvh.gpu_check`."""

import sys

from psvh.gpu_check.cli import main

sys.exit(main())
