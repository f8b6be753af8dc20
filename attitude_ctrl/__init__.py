"""The attitude stage: the flight controller (see attitude_ctrl/README.md).

* :mod:`attitude_ctrl.problem` -- the OCP of eq. 9-11, declared once; the QP solvers consume it.
* :mod:`attitude_ctrl.rti` -- the real-time iteration: eq. 9-11 transcribed into one QP per sample.
* :mod:`attitude_ctrl.solvers` -- the QP solvers as strategies, one module each (DAQP compiled, qpOASES).
* :mod:`attitude_ctrl.resample` -- eq. 8: the position prediction resampled onto the h_a grid.
* :mod:`attitude_ctrl.controller` -- ``AttitudeController``: resampling + RTI, state in, control out.
* :mod:`attitude_ctrl.handler` -- ``AttitudeHandler``: states and references in, commands out (no I/O).
* :mod:`attitude_ctrl.vehicle` -- ``Vehicle``: the vehicle a ground station sees (arming, parameters).
* :mod:`attitude_ctrl.steering` -- ``Steering``: flight modes, commands, offboard set points, the mission.
* :mod:`attitude_ctrl.relay` -- ``AttitudeRelay``: the handler on the wires (decode, send, watchdogs, record).
* :mod:`attitude_ctrl.node` -- the attitude service (routes, timers): MAVLink to the plant, Zenoh from the position one.
* :mod:`attitude_ctrl.__main__` -- ``python -m attitude_ctrl`` = ``quadcascade attitude``.
"""
