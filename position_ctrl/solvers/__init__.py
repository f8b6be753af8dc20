"""The strategies that solve the position problem, one module each, found by name.

A module ``position_ctrl/solvers/<name>.py`` that defines ``Solver(problem)`` (a
:class:`position_ctrl.problem.PositionSolver`) is the solver ``[position] solver = "<name>"``;
:class:`position_ctrl.ocp.PositionOCP` imports the chosen one (:mod:`foundation.strategies`). A new
solver is one new module here, and its name among the config's choices
(:class:`foundation.config.PositionStage`; a test keeps the two equal).
"""
