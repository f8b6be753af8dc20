"""Helpers shared by the system tests (imported as ``helpers``; pytest puts tests/ on the path)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest


def wait_for_line(path: Path, text: str, timeout: float = 30.0, poll: float = 0.05) -> None:
    """Wait until the file at ``path`` contains ``text``; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(poll)
    pytest.fail(f"{path} never said {text!r}")
