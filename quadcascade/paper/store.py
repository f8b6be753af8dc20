"""The resumable result store: one JSON record (and one npz of arrays) per run, keyed by its hash.

Layout under ``<out>/runs/``: ``<key[:2]>/<key>.json`` -- ``key``, ``status`` (``done`` or
``failed``), ``spec`` (:meth:`~quadcascade.paper.spec.PaperRun.canonical`), ``label``, ``worker``,
and either ``metrics`` (:func:`quadcascade.metrics.summarize`, its ``verdict`` included) and
``wall_s``, or ``error`` and ``traceback`` -- and, for a finished run, ``<key>.npz`` with its
arrays (no pickles). Both files are written atomically (a temporary file, then a rename), the
npz first: a record whose JSON exists is complete, so a suite killed at any instant leaves no
half run behind. A failed run is kept with its error until a later suite flies it again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from foundation.service import write_json
from quadcascade.paper.task import DONE, Outcome


class Store:
    """The runs under ``<out>/runs``."""

    def __init__(self, out: Path) -> None:
        self.root = out / "runs"
        self._records: dict[str, dict[str, Any]] = {}

    def _base(self, key: str) -> Path:
        return self.root / key[:2] / key

    def record(self, key: str) -> dict[str, Any] | None:
        """The stored record of ``key``, or None (never stored, or unreadable: then it is flown again)."""
        if key in self._records:
            return self._records[key]
        try:
            rec = json.loads(self._base(key).with_suffix(".json").read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(rec, dict) or rec.get("key") != key:
            return None
        self._records[key] = rec
        return rec

    def done(self, key: str) -> bool:
        """True if ``key`` finished (a failed run is not done: the next suite flies it again)."""
        rec = self.record(key)
        return rec is not None and rec["status"] == DONE and self._base(key).with_suffix(".npz").exists()

    def arrays(self, key: str) -> dict[str, np.ndarray]:
        with np.load(self._base(key).with_suffix(".npz"), allow_pickle=False) as data:
            return {k: data[k] for k in data.files}

    def put(self, outcome: Outcome) -> None:
        """Store an outcome (replacing an earlier record of the same key)."""
        base = self._base(outcome.key)
        base.parent.mkdir(parents=True, exist_ok=True)
        if outcome.ok:
            tmp = base.with_suffix(".npz.tmp")
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **outcome.arrays)  # type: ignore[arg-type]  # the stub's allow_pickle
            os.replace(tmp, base.with_suffix(".npz"))
        write_json(base.with_suffix(".json"), outcome.record)
        self._records[outcome.key] = outcome.record

    def keys(self) -> list[str]:
        """Every key with a record on disk."""
        return sorted(p.stem for p in self.root.glob("*/*.json"))
