"""The model library: the quadrotor of the paper written once, and the one compile mechanism.

- :mod:`model.quadrotor`: eq. 1-3 in CasADi from a symbolic airframe (the variants, the drive
  map, the mixer, RK4); the plant, both stages, the resampling of eq. 8 and the FMU generator
  all use it.
- :mod:`model.ground`: the ground under the vehicle, a contact model beside eq. 3 applied after each
  integrator step (the built-in plant's and the generated FMU's), and the touchdown speed.
- :mod:`model.codegen`: CasADi functions generated as C, compiled by gcc, cached, called through
  ctypes (the compiled plant step, the attitude RTI, the position SQP-RTI, the FMU builds).

Below the wires and above the ground floor: it imports :mod:`foundation` only (and CasADi,
numpy); the stages import it, never the plant (``lint-imports``).
"""
