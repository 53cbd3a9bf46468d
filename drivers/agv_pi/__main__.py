"""``python -m drivers.agv_pi``: run the AGV program (see ``drivers.agv_pi.program.main``)."""

import sys

from drivers.agv_pi.program import main

sys.exit(main())
