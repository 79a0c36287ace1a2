"""``python -m psvh.predict IMAGE... [options]`` (see :mod:`psvh.predict`)."""

import sys

from psvh.predict.cli import main

sys.exit(main())
