"""The plant's trajectory record (and any growing per-sample record), in bounded memory.

:class:`TrajectoryLog` keeps the rows (one state per tick, one motor command per step) in
fixed-size chunks. In process it keeps every chunk (the runner needs the whole trajectory
at the end); in a service it spills each full chunk to a raw file in the results folder, so
the memory a realtime run needs stays flat however long it flies, and :meth:`write_npz`
streams the files into ``plant.npz`` without loading them.
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import numpy as np

CHUNK = 4096  #: rows per chunk


class Column:
    """One growing (n, width) float64 array: the chunk being filled, the full ones in memory or on disk."""

    def __init__(self, width: int, spill: Path | None = None) -> None:
        self.width = width
        self._buf = np.empty((CHUNK, width))
        self._fill = 0
        self._chunks: list[np.ndarray] = []
        self.rows = 0
        self._path = spill
        self._file: IO[bytes] | None = open(spill, "wb") if spill is not None else None

    def append(self, row: np.ndarray | Sequence[float]) -> None:
        self._buf[self._fill] = row
        self._advance()

    def append_tagged(self, tag: float, values: np.ndarray) -> None:
        """Append the row ``(tag, *values)`` (a tick and what was computed for it) without building it."""
        row = self._buf[self._fill]
        row[0] = tag
        row[1:] = values
        self._advance()

    def _advance(self) -> None:
        self._fill += 1
        self.rows += 1
        if self._fill == CHUNK:
            self._flush()

    def _flush(self) -> None:
        if not self._fill:
            return
        part = self._buf[:self._fill]
        if self._file is not None:
            self._file.write(np.ascontiguousarray(part, dtype="<f8").tobytes())
        else:
            self._chunks.append(part.copy())
        self._fill = 0

    def array(self) -> np.ndarray:
        """Every row so far, (rows, width) (read back from disk when spilled)."""
        if self._file is not None and self._path is not None:
            self._file.flush()
            done = np.fromfile(self._path, dtype="<f8").reshape(-1, self.width)
            return np.vstack([done, self._buf[:self._fill]])
        return np.vstack([*self._chunks, self._buf[:self._fill]]) if self._chunks else self._buf[:self._fill].copy()

    def stream_into(self, out: IO[bytes]) -> None:
        """Write every row so far as little-endian float64 bytes, chunk by chunk."""
        if self._file is not None and self._path is not None:
            self._file.flush()
            with open(self._path, "rb") as f:
                while block := f.read(CHUNK * self.width * 8):
                    out.write(block)
        else:
            for c in self._chunks:
                out.write(np.ascontiguousarray(c, dtype="<f8").tobytes())
        out.write(np.ascontiguousarray(self._buf[:self._fill], dtype="<f8").tobytes())

    def close(self, remove: bool = True) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
            if remove and self._path is not None:
                self._path.unlink(missing_ok=True)


class TrajectoryLog:
    """States (one per tick, from tick 0) and the motor speeds applied over each step.

    ``spill_dir``: a folder for the raw chunk files (a service's results folder); ``None``
    keeps everything in memory (the in-process runner).
    """

    def __init__(self, nx: int, nu: int, spill_dir: Path | None = None) -> None:
        if spill_dir is not None:
            spill_dir.mkdir(parents=True, exist_ok=True)
        self.X = Column(nx, None if spill_dir is None else spill_dir / ".plant.X.f64")
        self.omega = Column(nu, None if spill_dir is None else spill_dir / ".plant.omega.f64")

    def append_state(self, x: np.ndarray) -> None:
        self.X.append(x)

    def append_step(self, omega: np.ndarray, x: np.ndarray) -> None:
        """One step: the motor speeds held over it and the state it ended in."""
        self.omega.append(omega)
        self.X.append(x)

    @property
    def steps(self) -> int:
        return self.omega.rows

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(X (n+1, nx), omega (n, nu))``."""
        return self.X.array(), self.omega.array()

    def write_npz(self, path: Path, dt: float) -> None:
        """``plant.npz`` (``ticks``, ``t``, ``X``, ``omega``), written without loading the whole record,
        atomically (a temporary file renamed)."""
        n = self.X.rows
        tmp = path.with_name(path.stem + ".tmp.npz")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as z:
            for name, descr in (("ticks", "<i8"), ("t", "<f8")):
                with z.open(f"{name}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array_header_1_0(f, {"descr": descr, "fortran_order": False, "shape": (n,)})
                    for start in range(0, n, CHUNK):
                        ticks = np.arange(start, min(start + CHUNK, n), dtype=np.int64)
                        f.write((ticks if name == "ticks" else ticks * dt).astype(descr).tobytes())
            for name, col in (("X", self.X), ("omega", self.omega)):
                with z.open(f"{name}.npy", "w", force_zip64=True) as f:
                    header = {"descr": "<f8", "fortran_order": False, "shape": (col.rows, col.width)}
                    np.lib.format.write_array_header_1_0(f, header)
                    col.stream_into(f)
        tmp.replace(path)

    def close(self) -> None:
        """Remove the spill files (after :meth:`write_npz`)."""
        self.X.close()
        self.omega.close()
