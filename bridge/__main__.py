"""``python -m bridge`` = ``quadcascade bridge``: the bridge service."""

from bridge.gateway import main
from bridge.service import run_service

raise SystemExit(run_service("bridge", main))
