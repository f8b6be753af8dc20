"""Zenoh key expressions of one vehicle, all under ``<prefix>/<vehicle>/``.

====================================  =======================================================
key                                   payload
====================================  =======================================================
``<prefix>/<vehicle>/state``          :class:`bridge.messages.StateMsg` (bridge -> position stage)
``<prefix>/<vehicle>/reference``      :class:`foundation.state.Prediction` (position -> attitude)
``<prefix>/<vehicle>/control``        :class:`bridge.messages.ControlMsg` (bridge -> stages: run over)
``<prefix>/<vehicle>/setpoint``       :class:`bridge.messages.SetpointMsg` (attitude -> position, bridge: steered)
``<prefix>/<vehicle>/events/<svc>``   service status / log events of service ``<svc>``
``<prefix>/<vehicle>/metrics/<svc>``  metrics of service ``<svc>``
``<prefix>/<vehicle>/gcs/up``         a ground-station frame the bridge accepted (bridge -> attitude stage)
``<prefix>/<vehicle>/gcs/down``       the vehicle's MAVLink frames for the ground station (attitude -> bridge)
====================================  =======================================================

:func:`keys` validates the vehicle id (a single non-empty key chunk without ``/ * $ # ?``)
and the prefix (one or more such chunks separated by ``/``), raising :class:`KeyExprError`
(a ``ValueError``) with a clear message.
"""

from __future__ import annotations

from dataclasses import dataclass

from foundation.errors import UsageError

DEFAULT_PREFIX = "quadcascade"  #: default first chunk(s) of every key
DEFAULT_VEHICLE = "uav0"  #: default vehicle id
_FORBIDDEN = "/*$#?"


class KeyExprError(UsageError):
    """A vehicle id, prefix or service name cannot be used in a Zenoh key expression."""


def _check_chunk(what: str, value: str, forbidden: str = _FORBIDDEN) -> str:
    if not isinstance(value, str):
        raise KeyExprError(f"{what} must be a string, got {type(value).__name__}")
    if not value:
        raise KeyExprError(f"{what} must not be empty")
    bad = sorted({c for c in value if c in forbidden or c.isspace() or not c.isprintable()})
    if bad:
        shown = ", ".join(repr(c) for c in bad)
        raise KeyExprError(f"{what} {value!r} contains {shown}; it must be one key chunk without "
                           f"'/', '*', '$', '#', '?' or whitespace (e.g. 'uav0')")
    return value


def validate_vehicle(vehicle: str) -> str:
    """Return ``vehicle`` if it is a valid vehicle id, else raise :class:`KeyExprError`."""
    return _check_chunk("vehicle id", vehicle)


def validate_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is one or more valid chunks joined by ``/``."""
    if not isinstance(prefix, str) or not prefix:
        raise KeyExprError("key prefix must be a non-empty string")
    if prefix.startswith("/") or prefix.endswith("/") or "//" in prefix:
        raise KeyExprError(f"key prefix {prefix!r} must not start or end with '/' or contain '//'")
    for chunk in prefix.split("/"):
        _check_chunk(f"key prefix {prefix!r} chunk", chunk)
    return prefix


@dataclass(frozen=True)
class Keys:
    """The key expressions of one vehicle (build with :func:`keys`)."""

    prefix: str  # e.g. "quadcascade"
    vehicle: str  # e.g. "uav0"

    def __post_init__(self) -> None:
        validate_prefix(self.prefix)
        validate_vehicle(self.vehicle)

    @property
    def root(self) -> str:
        """``<prefix>/<vehicle>``."""
        return f"{self.prefix}/{self.vehicle}"

    @property
    def state(self) -> str:
        """Key of the plant state (StateMsg)."""
        return f"{self.root}/state"

    @property
    def reference(self) -> str:
        """Key of the position stage's predicted trajectory (a Prediction)."""
        return f"{self.root}/reference"

    @property
    def control(self) -> str:
        """Key of the run-control messages (ControlMsg) the bridge relays from the plant."""
        return f"{self.root}/control"

    @property
    def setpoint(self) -> str:
        """Key of the ground station's set points (SetpointMsg) the vehicle accepted (attitude -> position stage)."""
        return f"{self.root}/setpoint"

    @property
    def events(self) -> str:
        """Parent key of service events; subscribe to ``events_all``."""
        return f"{self.root}/events"

    @property
    def metrics(self) -> str:
        """Parent key of service metrics; subscribe to ``metrics_all``."""
        return f"{self.root}/metrics"

    @property
    def gcs_up(self) -> str:
        """Key of the ground station's accepted frames for the vehicle (bridge.mavlink_mapping.up_payload)."""
        return f"{self.root}/gcs/up"

    @property
    def gcs_down(self) -> str:
        """Key of the vehicle's MAVLink frames (heartbeat, status, replies) for the ground station."""
        return f"{self.root}/gcs/down"

    @property
    def events_all(self) -> str:
        """Selector of every service's events: ``<root>/events/**``."""
        return f"{self.events}/**"

    @property
    def metrics_all(self) -> str:
        """Selector of every service's metrics: ``<root>/metrics/**``."""
        return f"{self.metrics}/**"

    @property
    def all(self) -> str:
        """Selector of everything of this vehicle: ``<root>/**``."""
        return f"{self.root}/**"

    def event(self, service: str) -> str:
        """Key on which ``service`` (e.g. ``"plant"``) publishes its events."""
        return f"{self.events}/{_check_chunk('service name', service)}"

    def metric(self, service: str) -> str:
        """Key on which ``service`` publishes its metrics."""
        return f"{self.metrics}/{_check_chunk('service name', service)}"


def keys(vehicle: str = DEFAULT_VEHICLE, prefix: str = DEFAULT_PREFIX) -> Keys:
    """The key expressions of ``vehicle`` under ``prefix`` (validated)."""
    return Keys(prefix=prefix, vehicle=vehicle)
