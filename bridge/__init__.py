"""The wires of the co-simulation: bytes in, bytes out (see bridge/README.md).

* :mod:`bridge.messages` -- StateMsg, ReferenceMsg, ActuatorMsg and their exact float64
  binary encoding (``encode`` / ``decode`` / ``try_decode``, ``RejectCounter``).
* :mod:`bridge.keys` -- the Zenoh key expressions of a vehicle (``keys(vehicle)``).
* :mod:`bridge.session` -- the one Zenoh config builder, the shared CLI flags and
  ``open_session``.
* :mod:`bridge.mavlink_map` -- the MAVLink 2 mapping (ODOMETRY, HIL_ACTUATOR_CONTROLS, exact
  TUNNEL, HEARTBEAT, GCS telemetry), datagram validation and thin UDP links.

Submodules are not imported here, so importing one does not pull in zenoh or pymavlink.
"""
