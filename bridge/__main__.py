"""``python -m bridge`` = ``quadcascade bridge``: the bridge service."""

from bridge.service import run_service
from bridge.gateway import main

raise SystemExit(run_service("bridge", main))
