"""The wires of the co-simulation: bytes in, bytes out (see bridge/README.md).

* :mod:`bridge.messages` -- the four messages (StateMsg, Prediction, ActuatorMsg, ControlMsg), each
  declared once as data, and their exact float64 encoding (``encode`` / ``decode`` / ``try_decode``).
* :mod:`bridge.schema` -- how a message is declared (``Field``, ``Schema``) and the one codec
  compiled from the declarations (``Wire``: encoding, decoding, validation, the docs' tables).
* :mod:`bridge.keys` -- the Zenoh key expressions of a vehicle (``keys(vehicle)``).
* :mod:`bridge.session` -- the one Zenoh config builder, the shared CLI flags, ``open_session``
  and ``open_retrying``.
* :mod:`bridge.security` -- the security flags every service shares and the MAVLink signing they give.
* :mod:`bridge.sessions_log` -- the Zenoh sessions the router accepted and refused, counted from
  Zenoh's own log (``SessionWatch``: no certificate, another CA's, wrong credentials, plain TCP).
* :mod:`bridge.mavlink_mapping` -- what each MAVLink 2 field means: components and HEARTBEAT,
  ODOMETRY, HIL_ACTUATOR_CONTROLS, the exact TUNNEL, run control, the ground station's
  telemetry, PARAM_VALUE and the ``gcs/up`` envelope.
* :mod:`bridge.mavlink_codec` -- ``MavCodec``: packing, and parsing datagrams into validated messages.
* :mod:`bridge.mavlink_udp` -- endpoint strings and thin non-blocking UDP links (``MavConnection``).
* :mod:`bridge.links` -- the wires as links of the service loop (:mod:`foundation.runtime`): MAVLink UDP,
  Zenoh subscriptions, the Zenoh start-up of a service.
* :mod:`bridge.relay` -- the bridge's decisions: telemetry -> Zenoh states in the acceptance window, the end
  of the run, events and the stages' statistics, ``bridge.json``; the ground-station link.
* :mod:`bridge.tlog` -- ``flight.tlog``: the ground-station stream as a standard MAVLink telemetry log
  (``TelemetryLog``, ``TeeLink``, ``tee``, ``frames``).
* :mod:`bridge.gateway` -- the bridge service (routes and timers): Zenoh router and MAVLink -> Zenoh relay.
* :mod:`bridge.__main__` -- ``python -m bridge``: the relay.

It imports no component (plant, stages, top layer) and no casadi. Submodules are not imported
here, so importing one does not pull in zenoh or pymavlink.
"""
