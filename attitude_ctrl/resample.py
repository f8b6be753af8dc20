"""Model-based resampling of the position stage's trajectory onto the attitude grid (eq. 8).

For every state-control pair ``(x_p,k, u_p,k)`` of the position stage's prediction the
reference on the fast grid is the forward simulation of the **full** model (RK4, step h_a)
from ``x_p,k`` with ``u_p,k`` held: ``w_k,0 = w_p,k``, ``w_k,j = f_p(w_k,j-1, h_a)``. Node k
serves the attitude samples in ``[k h_p, (k+1) h_p)``; at ``(k+1) h_p`` node k+1 takes over, so
the resampled reference passes exactly through every node of the position prediction.

Reading of eq. 8's upper index: the paper writes ``j <= ceil(N_p h_p / h_a)``, which would
simulate the whole position horizon from every node. Only ``h_p / h_a`` steps of a node are
ever used, plus the attitude horizon ``N_a`` beyond the last sample before the next position
solution arrives. Nodes are therefore simulated lazily, only those a query touches; in the
cascade that is nodes 0 and 1 (``h_p/h_a + N_a`` samples). By default a node is simulated
piece by piece: :data:`AHEAD` samples beyond what a query needs (one position sample holds
``h_p / h_a = 150`` attitude samples (Table 1), and simulating them all in the step that first
needed the node took about 0.7 ms, the longest part of the attitude service's step whenever a
new reference arrived). Simulated in pieces the states are the same bit for bit (the same RK4
step, applied in the same order) as a node simulated whole (``ahead=None``, the fewest calls),
so every run, in process or as a service, resamples the same way.

``h_p`` is a whole multiple of ``h_a`` (``ratio``, :attr:`foundation.config.Config.ratio`,
checked by the config; the two stages then sample synchronously).
Beyond the end of the prediction (a reference that stopped coming) the last predicted state
is held, with the last predicted control.
"""

from __future__ import annotations

import functools
from pathlib import Path

import casadi as ca
import numpy as np

from foundation.config import Airframe
from model import codegen, quadrotor

#: states simulated per call beyond the ones a query needs (fewer calls against a shorter longest step)
AHEAD = 8


def _one_step(airframe: Airframe, h_a: float) -> ca.Function:
    """``f_pa(x, u) -> x_next``: one RK4 step of the full model (eq. 3) over ``h_a``, ``u`` held."""
    step = quadrotor.rk4(quadrotor.dynamics(airframe), h_a, 1, name="resample_rk4")
    x = ca.SX.sym("x", quadrotor.NX)
    u = ca.SX.sym("u", quadrotor.NU)
    return ca.Function("f_pa", [x, u], [step(x, u, ca.SX.zeros(quadrotor.ND))])


@functools.lru_cache(maxsize=8)
def _compiled_step(airframe: Airframe, h_a: float) -> Path | None:
    """The compiled library of :func:`_one_step` (None without a C compiler), built once per process."""
    return codegen.compile_functions("qc_resample_step", [_one_step(airframe, h_a)])


class Resampler:
    """Resample one position-stage solution ``(X (N+1, 13), U (N, 4))`` onto the h_a grid.

    ``compiled`` (default): each RK4 step is the generated C of the same step function, called on
    buffers allocated once (:mod:`model.codegen`; the same floating-point operations in the same
    order as CasADi's virtual machine, so the same states bit for bit, tested), one call per
    sample; the CasADi call it replaces cost about 80 us of Python around it per piece. Without a
    C compiler (or ``compiled=False``) a piece of n samples is one call of the step's
    ``mapaccum``, evaluated by CasADi.
    """

    def __init__(self, airframe: Airframe, h_a: float, ratio: int, window: int = 0,
                 ahead: int | None = AHEAD, compiled: bool = True) -> None:
        """``window``: the number of samples the stage's queries take (its horizon + 1), if known:
        the pieces its first query of a node simulates are then made here, not in flight.
        ``ahead``: simulate a node only this many samples beyond a query's need (None: whole)."""
        if ahead is not None and ahead < 0:
            raise ValueError(f"resampling ahead = {ahead} must be >= 0")
        self.ratio = ratio
        self.ahead = ahead
        self._one = _one_step(airframe, h_a)
        so = _compiled_step(airframe, h_a) if compiled else None
        #: the compiled step (None: CasADi's mapaccum per piece)
        self._step = codegen.load(so, [self._one])[self._one.name()] if so is not None else None
        self._seqs: dict[int, ca.Function] = {}  #: n -> the states after 1..n steps, as columns
        self._X = np.zeros((1, quadrotor.NX))
        self._U = np.zeros((1, quadrotor.NU))
        self._nodes: dict[int, np.ndarray] = {}  #: k -> (ratio, 13), rows 0..filled-1 simulated
        self._filled: dict[int, int] = {}
        if self._step is None:  # CasADi's pieces, made before the flight
            if ahead is None:
                sizes = {ratio - 1}  # every node whole
            else:  # the steady pieces, and a node's first one for a query starting at j0 = 0..2
                sizes = set(range(1, ahead + 2)) | ({window - 1 + ahead + j0 for j0 in range(3)} if window else set())
            for n in sorted(sizes):
                if 1 <= n <= ratio - 1:
                    self._seq(n)

    def set_trajectory(self, X: np.ndarray, U: np.ndarray) -> None:
        """A new position-stage prediction; drops the cached nodes."""
        self._X = np.asarray(X, dtype=float)
        self._U = np.asarray(U, dtype=float)
        self._nodes = {}
        self._filled = {}

    def _seq(self, n: int) -> ca.Function:
        f = self._seqs.get(n)
        if f is None:
            f = self._seqs[n] = self._one.mapaccum(f"resample_seq_{n}", n)
        return f

    def _node(self, k: int, upto: int) -> np.ndarray:
        """(ratio, 13) states of node k at offsets 0..ratio-1, simulated (on demand, ``ahead``
        beyond) at least up to offset ``upto``; the rows after that may not be filled yet."""
        states = self._nodes.get(k)
        if states is None:
            if k >= self._U.shape[0]:  # beyond the prediction: hold its last state
                states, filled = np.tile(self._X[-1], (self.ratio, 1)), self.ratio
            else:
                states, filled = np.empty((self.ratio, quadrotor.NX)), 1
                states[0] = self._X[k]
            self._nodes[k], self._filled[k] = states, filled
        filled = self._filled[k]
        if upto >= filled:
            rest = self.ratio - filled
            n = rest if self.ahead is None else min(upto - filled + 1 + self.ahead, rest)
            if self._step is not None:  # one compiled RK4 step per sample, on its own buffers
                f = self._step
                x_in, u_in = f.inputs
                x_out = f.outputs[0]
                u_in[:] = self._U[k]
                for r in range(filled, filled + n):
                    x_in[:] = states[r - 1]
                    f.run()
                    states[r] = x_out
            else:
                u = np.tile(self._U[k], (n, 1)).T
                states[filled:filled + n] = np.asarray(self._seq(n)(states[filled - 1], u)).T
            self._filled[k] = filled + n
        return states

    def _span(self, j0: int, count: int) -> list[np.ndarray]:
        """The nodes samples ``j0 .. j0+count-1`` lie in, each simulated as far as they need."""
        last = j0 + count - 1
        k1 = last // self.ratio
        return [self._node(k, self.ratio - 1 if k < k1 else last - k * self.ratio)
                for k in range(j0 // self.ratio, k1 + 1)]

    def prepare(self, j0: int, count: int) -> None:
        """Simulate what :meth:`window` ``(j0, count)`` will need, without building the window
        (the attitude service calls it after sending a command, off the latency's path)."""
        if j0 >= 0:
            self._span(j0, count)

    def window(self, j0: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference states (count, 13) and controls (count, 4) at h_a samples ``j0 .. j0+count-1``.

        ``j`` counts h_a samples from the tick the position solution was computed for.
        """
        if j0 < 0:
            raise ValueError(f"resample window starts before the trajectory (j0 = {j0})")
        ratio = self.ratio
        k0, off = divmod(j0, ratio)
        nodes = self._span(j0, count)
        U = self._U
        last_u = U.shape[0] - 1  # beyond the prediction: its last control
        if len(nodes) == 1:  # sample j takes node j // ratio's control
            k = min(k0, last_u)
            return nodes[0][off:off + count].copy(), U[k:k + 1].repeat(count, axis=0)
        # rows off.. of the first node, every row of those between, the first rows of the last
        last = j0 + count - (k0 + len(nodes) - 1) * ratio  # rows of the last node
        xs = np.concatenate([nodes[0][off:], *nodes[1:-1], nodes[-1][:last]])
        ks = [min(k, last_u) for k in range(k0, k0 + len(nodes))]
        us = U[ks].repeat([ratio - off, *[ratio] * (len(nodes) - 2), last], axis=0)
        return xs, us
