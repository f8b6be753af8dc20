"""The position stage: the companion computer (see position_ctrl/README.md).

* :mod:`position_ctrl.ocp` -- the NMPC of eq. 5-7 over the full model (IPOPT, fatrop).
* :mod:`position_ctrl.sqp_rti` -- the same OCP by the compiled real-time iteration (HPIPM, default).
* :mod:`position_ctrl.reference` -- the reference over the horizon from a scenario's set point.
* :mod:`position_ctrl.controller` -- ``PositionController``: state in, predicted trajectory out.
* :mod:`position_ctrl.handler` -- ``PositionHandler``: states in, reference trajectories out (no I/O).
* :mod:`position_ctrl.node` -- the position service: states in over Zenoh, predictions out.
* :mod:`position_ctrl.__main__` -- ``python -m position_ctrl`` = ``quadcascade position``.
"""
