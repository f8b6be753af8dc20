"""``python -m plant.fmu build ... | check ...``."""

import sys

from plant.fmu.cli import fmu_main

raise SystemExit(fmu_main(sys.argv[1:]))
