"""The simulated quadrotor (eq. 3, 13-14): the built-in plant, the FMU plant and its toolchain.

* :mod:`plant.simulator` -- the built-in plant: eq. 3 on the fine grid, eq. 13-14's disturbance.
* :mod:`plant.fmu_plant` -- the plant as an FMI 2.0 / 3.0 co-simulation FMU, the same interface.
* :mod:`plant.factory` -- choose the plant (``builtin`` or an FMU path) and its mapping.
* :mod:`plant.handler` -- ``PlantHandler``: actuator messages in, state messages out (no I/O).
* :mod:`plant.relay` -- the handler on the wires: the MAVLink links, the lockstep and realtime clocks, the record.
* :mod:`plant.node` -- the plant service (routes and timers): the simulator behind MAVLink.
* :mod:`plant.fmu` -- the FMU toolchain: build an FMU from the one model, check one, map one.
* :mod:`plant.__main__` -- ``python -m plant`` = ``quadcascade plant``.
"""
