"""Counting a receiver's refused inputs by reason: the one :class:`RejectCounter`.

Every receiver (the stages, the plant, the bridge, the MAVLink codec) counts what it takes and
what it refuses, and why (a reason such as ``bridge.messages.REJECT_REASONS``); its ``rejected``
record and the verdict's ``rejected_input`` come from these counts.
"""

from __future__ import annotations

import threading


class RejectCounter:
    """Counts accepted and rejected inputs, rejections by reason. Safe to share between threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._accepted = 0
        self._last = ""

    def reject(self, reason: str, detail: str = "") -> None:
        """Count one rejection for ``reason``; ``detail`` is kept as :attr:`last`."""
        with self._lock:
            self._counts[reason] = self._counts.get(reason, 0) + 1
            self._last = f"{reason}: {detail}" if detail else reason

    def accept(self) -> None:
        """Count one accepted input."""
        with self._lock:
            self._accepted += 1

    def __getitem__(self, reason: str) -> int:
        with self._lock:
            return self._counts.get(reason, 0)

    @property
    def accepted(self) -> int:
        """Number of accepted inputs."""
        with self._lock:
            return self._accepted

    @property
    def total(self) -> int:
        """Number of rejected inputs, all reasons."""
        with self._lock:
            return sum(self._counts.values())

    @property
    def last(self) -> str:
        """The latest rejection as ``"reason: detail"`` (empty if none)."""
        with self._lock:
            return self._last

    def counts(self) -> dict[str, int]:
        """A snapshot of the rejections by reason."""
        with self._lock:
            return dict(self._counts)

    def reset(self) -> None:
        """Forget everything."""
        with self._lock:
            self._counts.clear()
            self._accepted = 0
            self._last = ""

    def __repr__(self) -> str:
        return f"RejectCounter(accepted={self.accepted}, rejected={self.counts()})"
