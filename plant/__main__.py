"""``python -m plant`` = ``quadcascade plant``: the plant service."""

from bridge.service import run_service
from plant.node import main

raise SystemExit(run_service("plant", main))
