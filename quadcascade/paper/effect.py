"""How much, not only which way: paired effect sizes of the suite's comparisons (numpy only, deterministic).

Two sets of runs that differ in one setting (the controller, sigma, h_p) and share their seeds
are compared seed by seed (:func:`paired`): the **median of the per-seed ratios** ``a / b``, a
**bootstrap 95 % interval** of that median (:data:`BOOTSTRAP` resamples of the seeds, from a
generator seeded with :data:`BOOTSTRAP_SEED`, so the report is the same on every call), how many
seeds have ``a > b``, the median difference ``a - b`` and the two-sided **Wilcoxon signed-rank**
p-value of the differences (exact, from the rank sums' null distribution; ties get mid-ranks and
zero differences are dropped). A set of one run (a disturbance-free point) is paired with every
run of the other.

:meth:`Paired.size` turns the interval into words (docs/paper.md, "The claims' tests"):
**distinct** when its lower end is at least :data:`DISTINCT` (a gain of 10 % or more, beyond the
interval's doubt), **small** when it excludes 1 and the median ratio is at least
:data:`NEGLIGIBLE`, **negligible** when it excludes 1 but the median is below that, **none**
when it does not exclude 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

BOOTSTRAP = 2000  #: bootstrap resamples
BOOTSTRAP_SEED = 24  #: the bootstrap generator's seed (issue 24)
DISTINCT = 1.10  #: a ratio whose interval lies above this is a distinct effect
NEGLIGIBLE = 1.01  #: a median ratio below this (under 1 %) is negligible however sure


@dataclass(frozen=True)
class Paired:
    """``a`` against ``b``, seed by seed (ratios ``a / b``)."""

    n: int  #: pairs
    ratio: float | None  #: median of the per-seed ratios
    lo: float | None  #: bootstrap 95 % interval of that median
    hi: float | None
    above: int  #: pairs with a > b
    diff: float | None  #: median of a - b
    p: float | None  #: Wilcoxon signed-rank, two-sided

    @property
    def size(self) -> str:
        """``distinct``, ``small``, ``negligible``, ``none`` (or ``n/a`` without pairs)."""
        if self.ratio is None or self.lo is None:
            return "n/a"
        if self.lo >= DISTINCT:
            return "distinct"
        if self.lo <= 1.0:
            return "none"
        return "small" if self.ratio >= NEGLIGIBLE else "negligible"

    def text(self, diff_fmt: str = ".2f", unit: str = "cm²") -> str:
        """E.g. ``2.670 [2.450, 3.200], 50/50 seeds, Δ 35.10 cm², p 1.8e-15``."""
        if self.ratio is None or self.lo is None or self.hi is None or self.diff is None:
            return "n/a"
        p = "" if self.p is None else f", p {self.p:.2g}"
        return (f"{_r(self.ratio)} [{_r(self.lo)}, {_r(self.hi)}], {self.above}/{self.n} seeds, "
                f"Δ {self.diff:{diff_fmt}} {unit}{p}")

    def to_dict(self) -> dict[str, Any]:
        return {"n": self.n, "ratio_median": self.ratio, "ci95": [self.lo, self.hi], "above": self.above,
                "diff_median": self.diff, "wilcoxon_p": self.p, "size": self.size}


def _r(ratio: float) -> str:
    return f"{ratio:.3f}" if abs(ratio) < 100 else f"{ratio:.3g}"


def paired(a: Sequence[float], b: Sequence[float]) -> Paired:
    """``a[i]`` against ``b[i]`` (a sequence of one is paired with each of the other)."""
    if len(a) == 1 or len(b) == 1:
        n = max(len(a), len(b))
        a, b = (list(a) * n if len(a) == 1 else list(a)), (list(b) * n if len(b) == 1 else list(b))
    if len(a) != len(b):
        raise ValueError(f"paired comparison of {len(a)} against {len(b)} values")
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y) & (y > 0)
    x, y = x[keep], y[keep]
    if not len(x):
        return Paired(0, None, None, None, 0, None, None)
    r = x / y
    lo, hi = bootstrap_median(r)
    return Paired(len(r), float(np.median(r)), lo, hi, int(np.sum(x > y)), float(np.median(x - y)),
                  signed_rank_p(x - y))


def bootstrap_median(values: np.ndarray) -> tuple[float, float]:
    """The percentile bootstrap 95 % interval of the median of ``values`` (seeded: deterministic)."""
    v = np.asarray(values, dtype=float)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    medians = np.median(v[rng.integers(0, len(v), size=(BOOTSTRAP, len(v)))], axis=1)
    lo, hi = np.percentile(medians, [2.5, 97.5])
    return float(lo), float(hi)


def signed_rank_p(d: np.ndarray) -> float | None:
    """The two-sided exact p-value of Wilcoxon's signed-rank test of the differences ``d`` (None if all are 0).

    Mid-ranks for ties; the null distribution of the positive rank sum is built by convolution over
    the (doubled, so integer) ranks, each in or out with probability 1/2."""
    d = np.asarray(d, dtype=float)
    d = d[d != 0]
    if not len(d):
        return None
    order = np.argsort(np.abs(d), kind="stable")
    ranks = np.empty(len(d))
    ranks[order] = np.arange(1, len(d) + 1)
    absd = np.abs(d)
    for value in np.unique(absd):  # mid-ranks of ties
        tied = absd == value
        ranks[tied] = ranks[tied].mean()
    twice = np.rint(2 * ranks).astype(int)
    dist = np.zeros(int(twice.sum()) + 1)
    dist[0] = 1.0
    for r in twice:
        dist = 0.5 * (dist + np.concatenate([np.zeros(r), dist[:-r]]))
    w = int(twice[d > 0].sum())
    low, high = float(dist[:w + 1].sum()), float(dist[w:].sum())
    return min(1.0, 2 * min(low, high))


def interpolate(x: Sequence[float], y: Sequence[float], target: float) -> float | None:
    """The first ``x`` at which the piecewise-linear ``y(x)`` reaches ``target`` (None if it never does)."""
    for (x0, y0), (x1, y1) in zip(zip(x, y, strict=True), zip(x[1:], y[1:], strict=True), strict=False):
        if min(y0, y1) <= target <= max(y0, y1) and y0 != y1:
            return x0 + (target - y0) * (x1 - x0) / (y1 - y0)
    return None


def log_between(x: Sequence[float], y: Sequence[float], at: float) -> float | None:
    """``y`` at ``at``, geometrically interpolated between the neighbouring points of ``x`` (sorted)."""
    for x0, x1, y0, y1 in zip(x, x[1:], y, y[1:], strict=False):
        if x0 <= at <= x1 and y0 > 0 and y1 > 0:
            w = 0.0 if x1 == x0 else (at - x0) / (x1 - x0)
            return math.exp((1 - w) * math.log(y0) + w * math.log(y1))
    return None


#: quantiles of the pooled values whose bootstrap :func:`pooled_quantiles` grids the values at (resolution)
GRID = 8001


def pooled_quantiles(groups: Sequence[np.ndarray], qs: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """The quantiles ``qs`` (percent) of the values of every group pooled, and their bootstrap: resampling the
    groups (whole runs, :data:`BOOTSTRAP` times, seeded with :data:`BOOTSTRAP_SEED`: the same resamples for
    every call with as many groups, so two sets of runs flown side by side are resampled together).

    Returns ``(values, boot)``: ``values[j]`` as :func:`numpy.percentile` gives it on the pooled values, and
    ``boot[b, j]`` the quantile of resample ``b``, read off the resample's pooled distribution at the
    :data:`GRID` quantiles of all the values (its resolution: 1/8000 of their range of ranks). Empty
    groups count as runs without values; without any value both are empty."""
    gs = [np.asarray(g, dtype=float).ravel() for g in groups]
    pooled = np.concatenate(gs) if gs else np.empty(0)
    if not pooled.size:
        return np.empty(0), np.empty((0, len(qs)))
    values = np.percentile(pooled, list(qs))
    grid = np.unique(np.percentile(pooled, np.linspace(0, 100, GRID)))
    below = np.array([np.searchsorted(np.sort(g), grid, side="right") for g in gs], dtype=float)  # runs x grid
    sizes = np.array([len(g) for g in gs], dtype=float)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    picks = rng.integers(0, len(gs), size=(BOOTSTRAP, len(gs)))
    weights = np.zeros((BOOTSTRAP, len(gs)))
    np.add.at(weights, (np.repeat(np.arange(BOOTSTRAP), len(gs)), picks.ravel()), 1.0)
    total = weights @ sizes
    cdf = (weights @ below) / np.where(total > 0, total, 1.0)[:, None]
    boot = np.empty((BOOTSTRAP, len(qs)))
    for j, q in enumerate(qs):
        idx = np.array([np.searchsorted(row, q / 100.0, side="left") for row in cdf])
        boot[:, j] = grid[np.clip(idx, 0, len(grid) - 1)]
    boot[total == 0] = np.nan
    return values, boot


def interval(boot: np.ndarray) -> tuple[float | None, float | None]:
    """The percentile 95 % interval of bootstrap values (None, None without finite ones)."""
    b = np.asarray(boot, dtype=float)
    b = b[np.isfinite(b)]
    if not b.size:
        return None, None
    lo, hi = np.percentile(b, [2.5, 97.5])
    return float(lo), float(hi)
