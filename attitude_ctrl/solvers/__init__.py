"""The strategies that run the attitude stage's RTI, one module per QP solver, found by name.

A module ``attitude_ctrl/solvers/<name>.py`` that defines ``Solver(problem)`` (an
:class:`attitude_ctrl.problem.AttitudeSolver`) is ``[attitude] solver = "<name>"``;
:class:`attitude_ctrl.rti.AttitudeRTI` imports the chosen one (:mod:`foundation.strategies`). Each
runs the one RTI step of :func:`attitude_ctrl.rti.rti_function` with its QP solver. A new solver is
one new module here, and its name among the config's choices (:class:`foundation.config.AttitudeStage`;
a test keeps the two equal).
"""
