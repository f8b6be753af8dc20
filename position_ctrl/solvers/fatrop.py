"""``fatrop``: the multiple-shooting NLP laid out stage by stage, solved by fatrop.

fatrop's ``structure_detection = "auto"`` needs the variables and the constraints in stage order
(:func:`stagewise_layout`); otherwise the NLP and its warm start are IPOPT's, and the trajectories
agree with IPOPT's to the solver tolerance.
"""

from __future__ import annotations

import numpy as np

from model import quadrotor
from position_ctrl import shooting
from position_ctrl.problem import PositionProblem


class Solver(shooting.NlpStrategy):
    def __init__(self, problem: PositionProblem) -> None:
        cfg = problem.cfg
        cols, rows, sign, equality = stagewise_layout(problem.N, quadrotor.NX, quadrotor.NU,
                                                      problem.ground_z is not None)
        super().__init__(problem, "fatrop", shooting.transcribe(problem).reordered(cols, rows, sign), {
            "structure_detection": "auto",
            "equality": equality,
            "fatrop.print_level": 0,
            "fatrop.tol": cfg.tol,
            "fatrop.max_iter": cfg.max_iter,
        }, perm=cols)


def stagewise_layout(N: int, nx: int, nu: int, ground: bool = False
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[bool]]:
    """The ordering fatrop's ``structure_detection = "auto"`` needs, for :func:`shooting.transcribe`'s NLP.

    Returns ``(cols, rows, sign, equality)``:

    * ``cols``: the decision variables stage by stage, ``x_0, u_0, x_1, u_1, ..., x_N``, as
      indices into ``[vec(X), vec(U)]``;
    * ``rows``: the constraint rows stage by stage, each stage opening with its gap-closing
      rows and followed by its other rows -- ``dyn_0, x_0 - x0, motor_0, dyn_1, motor_1, ...,
      dyn_{N-1}, motor_{N-1}`` -- as indices into ``[x_0 - x0, dyn_0, ..., dyn_{N-1},
      motor_0, ..., motor_{N-1}]``;
    * ``sign``: per reordered row, -1 on the dynamics, which fatrop wants as
      ``x_{k+1} - F(x_k, u_k)`` (the NLP has ``F(x_k, u_k) - x_{k+1}``), +1 elsewhere;
    * ``equality``: per reordered row, true for the dynamics and the initial state, false for
      the motor box.

    ``ground``: the NLP has the ground's rows ``ground_1 .. ground_N`` (on ``z_k``) after the motor box;
    ``ground_k`` closes stage k (k < N), ``ground_N`` is the terminal stage's.
    """
    n_dyn = nx * (N + 1)
    n_ground0 = n_dyn + N * nu  # the first ground row
    cols: list[np.ndarray] = []
    rows: list[np.ndarray] = []
    sign: list[float] = []
    equality: list[bool] = []
    for k in range(N):
        cols += [k * nx + np.arange(nx), n_dyn + k * nu + np.arange(nu)]
        rows.append((k + 1) * nx + np.arange(nx))  # dyn_k: gap-closing
        if k == 0:
            rows.append(np.arange(nx))  # the initial state: an equality path constraint of stage 0
        rows.append(n_dyn + k * nu + np.arange(nu))  # motor box of u_k
        n_eq = 2 * nx if k == 0 else nx
        n_in = nu + (1 if ground and k > 0 else 0)
        if ground and k > 0:
            rows.append(np.array([n_ground0 + k - 1]))  # z_k below the ground's z
        sign += [-1.0] * nx + [1.0] * (n_eq - nx + n_in)
        equality += [True] * n_eq + [False] * n_in
    cols.append(N * nx + np.arange(nx))
    if ground:
        rows.append(np.array([n_ground0 + N - 1]))  # z_N: the terminal stage's
        sign.append(1.0)
        equality.append(False)
    return np.concatenate(cols), np.concatenate(rows), np.array(sign), equality
