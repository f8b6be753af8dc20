"""``ipopt``: the multiple-shooting NLP solved to convergence by IPOPT (MUMPS), as in the paper.

Warm-started from the previous solution shifted by one sample and its multipliers; the reference of
Table 2 and of the pinned regression trajectories.
"""

from __future__ import annotations

from position_ctrl import shooting
from position_ctrl.problem import PositionProblem


class Solver(shooting.NlpStrategy):
    def __init__(self, problem: PositionProblem) -> None:
        cfg = problem.cfg
        super().__init__(problem, "ipopt", shooting.transcribe(problem), {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": cfg.tol,
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.linear_solver": "mumps",
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-6,
            "ipopt.warm_start_mult_bound_push": 1e-6,
            "ipopt.mu_init": 1e-3,
            "ipopt.bound_relax_factor": 0.0,
        })
