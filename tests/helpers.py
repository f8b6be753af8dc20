"""Helpers shared by the system tests (imported as ``helpers``; pytest puts tests/ on the path)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

#: the repository's root (tests live in folders below tests/)
ROOT = Path(__file__).resolve().parents[1]


def wait_for_line(path: Path, text: str, timeout: float = 30.0, poll: float = 0.05) -> None:
    """Wait until the file at ``path`` contains ``text``; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(poll)
    pytest.fail(f"{path} never said {text!r}")


def rejected_by(m: dict[str, Any], service: str) -> dict[str, int]:
    """One service's refused inputs in a run's metrics, by reason (its nested ``rejected`` counts summed)."""
    stats = m["plant_stats"] if service == "plant" else m["services"][service]
    out: dict[str, int] = {}

    def add(v: Any) -> None:
        for k, n in v.items():
            if isinstance(n, dict):
                add(n)
            else:
                out[k] = out.get(k, 0) + n
    add(stats["rejected"])
    return out
