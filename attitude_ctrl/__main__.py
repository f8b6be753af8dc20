"""``python -m attitude_ctrl`` = ``quadcascade attitude``: the attitude service."""

from bridge.service import run_service
from attitude_ctrl.node import main

raise SystemExit(run_service("attitude", main))
