"""The position stage: the companion computer (see position_ctrl/README.md).

* :mod:`position_ctrl.problem` -- the OCP of eq. 5-7, declared once; the solvers consume it.
* :mod:`position_ctrl.shooting` -- the problem transcribed by multiple shooting into one NLP.
* :mod:`position_ctrl.solvers` -- the solvers as strategies, one module each (SQP-RTI, IPOPT, fatrop).
* :mod:`position_ctrl.ocp` -- ``PositionOCP``: the problem and the solver chosen by ``[position] solver``.
* :mod:`position_ctrl.reference` -- the reference over the horizon from a scenario's set point.
* :mod:`position_ctrl.controller` -- ``PositionController``: state in, predicted trajectory out.
* :mod:`position_ctrl.handler` -- ``PositionHandler``: states in, reference trajectories out (no I/O).
* :mod:`position_ctrl.relay` -- ``PositionRelay``: the handler on the wires (decode, publish, watchdog, record).
* :mod:`position_ctrl.node` -- the position service (routes): states in over Zenoh, predictions out.
* :mod:`position_ctrl.__main__` -- ``python -m position_ctrl`` = ``quadcascade position``.
"""
