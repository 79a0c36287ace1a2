"""``python -m psvh.ablations`` (``make ablations``): :func:`psvh.ablations.driver.main`."""

import sys

from psvh.ablations.driver import main

sys.exit(main())
