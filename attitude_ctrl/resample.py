"""Model-based resampling of the position stage's trajectory onto the attitude grid (eq. 8).

For every state-control pair ``(x_p,k, u_p,k)`` of the position stage's prediction the
reference on the fast grid is the forward simulation of the **full** model (RK4, step h_a)
from ``x_p,k`` with ``u_p,k`` held: ``w_k,0 = w_p,k``, ``w_k,j = f_p(w_k,j-1, h_a)``. Node k
serves the attitude samples in ``[k h_p, (k+1) h_p)``; at ``(k+1) h_p`` node k+1 takes over, so
the resampled reference passes exactly through every node of the position prediction.

Reading of eq. 8's upper index: the paper writes ``j <= ceil(N_p h_p / h_a)``, which would
simulate the whole position horizon from every node. Only ``h_p / h_a`` steps of a node are
ever used, plus the attitude horizon ``N_a`` beyond the last sample before the next position
solution arrives. Nodes are therefore simulated lazily, ``h_p / h_a`` steps each, and only
those a query touches; in the cascade that is nodes 0 and 1 (``h_p/h_a + N_a`` samples).

``h_p`` must be a whole multiple of ``h_a`` (the two stages then sample synchronously).
Beyond the end of the prediction (a reference that stopped coming) the last predicted state
is held, with the last predicted control.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from foundation.config import Airframe
from plant import model


class Resampler:
    """Resample one position-stage solution ``(X (N+1, 13), U (N, 4))`` onto the h_a grid."""

    def __init__(self, airframe: Airframe, h_a: float, ratio: int) -> None:
        if ratio < 1:
            raise ValueError(f"h_p / h_a = {ratio} must be a whole number >= 1")
        self.ratio = ratio
        step = model.rk4(model.dynamics(airframe), h_a, 1, name="resample_rk4")
        x = ca.SX.sym("x", model.NX)
        u = ca.SX.sym("u", model.NU)
        one = ca.Function("f_pa", [x, u], [step(x, u, ca.SX.zeros(model.ND))])
        # states after 1..ratio-1 steps from a node, as columns
        self._seq = one.mapaccum("resample_seq", max(ratio - 1, 1)) if ratio > 1 else None
        self._X = np.zeros((1, model.NX))
        self._U = np.zeros((1, model.NU))
        self._nodes: dict[int, np.ndarray] = {}

    def set_trajectory(self, X: np.ndarray, U: np.ndarray) -> None:
        """A new position-stage prediction; drops the cached nodes."""
        self._X = np.asarray(X, dtype=float)
        self._U = np.asarray(U, dtype=float)
        self._nodes = {}

    def _node(self, k: int) -> np.ndarray:
        """(ratio, 13) states of node k at offsets 0..ratio-1 (simulated on first use)."""
        cached = self._nodes.get(k)
        if cached is not None:
            return cached
        n_nodes = self._U.shape[0]
        if k >= n_nodes:  # beyond the prediction: hold its last state
            states = np.tile(self._X[-1], (self.ratio, 1))
            self._nodes[k] = states
            return states
        x0, u = self._X[k], self._U[k]
        rows = [x0[None, :]]
        if self._seq is not None:
            seq = np.asarray(self._seq(x0, np.tile(u, (self.ratio - 1, 1)).T)).T
            rows.append(seq)
        states = np.vstack(rows)
        self._nodes[k] = states
        return states

    def window(self, j0: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference states (count, 13) and controls (count, 4) at h_a samples ``j0 .. j0+count-1``.

        ``j`` counts h_a samples from the tick the position solution was computed for.
        """
        if j0 < 0:
            raise ValueError(f"resample window starts before the trajectory (j0 = {j0})")
        k0, k1 = j0 // self.ratio, (j0 + count - 1) // self.ratio
        n_nodes = self._U.shape[0]
        # the nodes the window spans, stacked once: row r is sample k0 * ratio + r
        xs = np.concatenate([self._node(k) for k in range(k0, k1 + 1)]) if k1 > k0 else self._node(k0)
        ks = np.minimum(np.arange(j0, j0 + count) // self.ratio, n_nodes - 1)
        off = j0 - k0 * self.ratio
        return xs[off:off + count].copy(), self._U[ks]
