"""The router's record of the Zenoh sessions it accepted and refused, read from Zenoh's own log.

Zenoh (eclipse-zenoh 1.10) gives a Python program no event for a refused session: the transport
and link events listeners (``session.info.declare_transport_events_listener``) report only the
sessions that were established. Its log does say it, on the accepting side:

* ``zenoh_link_tls::unicast`` (WARN) for a TLS handshake that failed: ``peer sent no
  certificates`` (no client certificate), ``invalid peer certificate: UnknownIssuer`` (a
  certificate of another CA, or expired), ``received fatal alert: ...`` (the client refused
  ours), ``received corrupt message ...`` (plain TCP on the TLS port), ``tls handshake eof`` ...;
  (DEBUG) ``Accepted TLS connection ... Common Name: <cn>.`` for one that succeeded;
* ``zenoh_transport::unicast::establishment::accept`` (DEBUG) for a session refused after the
  handshake: ``UsrPwd extension - ... Invalid password.`` / ``Invalid user.`` / ``Expected
  extension.`` (no credentials); ``New transport link accepted`` for one that was opened.

:class:`SessionWatch` turns on exactly those targets (:data:`LOG_FILTER`; ``RUST_LOG`` overrides
it; at DEBUG level on other targets Zenoh prints its whole configuration, passwords included,
so nothing wider is turned on), routes Zenoh's log (which it writes to file descriptor 1) through
a pipe, and counts each line by reason (:func:`classify`). A refusal is logged as one line of the
bridge's (the first :data:`LOGGED_PER_REASON` of each reason; then only counted); the counts go
into ``bridge.json`` (``zenoh_sessions``) and ``metrics.json``. They do not fail the run: a
refused session never reached the flight. Any other output on file descriptor 1 passes through
unchanged.
"""

from __future__ import annotations

import atexit
import json
import os
import re
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from foundation.service import write_json

#: Zenoh's log targets that say which sessions were accepted or refused (errors of every other target)
LOG_FILTER = "error,zenoh_link_tls::unicast=debug,zenoh_transport::unicast::establishment::accept=debug"
LOGGED_PER_REASON = 10  #: refusals of one reason logged one by one (the rest only counted)
_LOG_ON = False  #: Zenoh's log turned on in this process

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_TLS = "zenoh_link_tls::unicast:"
_ACCEPT = "zenoh_transport::unicast::establishment::accept:"
_WHERE = re.compile(r"\s+at /\S+\.rs:\d+\.?|\. Hint: .*$")
#: (reason, words in the message) for a failed TLS handshake, first match wins
_TLS_REASONS: tuple[tuple[str, str], ...] = (
    ("tls_no_certificate", "peer sent no certificates"),
    ("tls_bad_certificate", "invalid peer certificate"),
    ("tls_peer_refused", "received fatal alert"),
    ("tls_not_tls", "corrupt message"),
)
_AUTH_REASONS: tuple[tuple[str, str], ...] = (
    ("zenoh_bad_credentials", "Invalid password"),
    ("zenoh_bad_credentials", "Invalid user"),
    ("zenoh_no_credentials", "Expected extension"),
)


def classify(line: str) -> tuple[str, str] | None:
    """``("accepted", common name or "")``, ``(reason, Zenoh's message)`` for a refused session,
    or None for a line that says neither."""
    text = _ANSI.sub("", line).strip()
    for target in (_TLS, _ACCEPT):
        at = text.find(target)
        if at >= 0:
            break
    else:
        return None
    message = _WHERE.sub("", text[at + len(target):].strip()).strip()
    level = text[:at].split()
    if target == _TLS:
        if message.startswith("Accepted TLS connection"):
            m = re.search(r"Common Name: (.*?)\.?$", message)
            return ("accepted_tls", m.group(1) if m else "")
        if "WARN" not in level and "ERROR" not in level:
            return None
        reasons = _TLS_REASONS
        other = "tls_handshake"
    else:
        if message.startswith("New transport link accepted"):
            return ("accepted", "")
        reasons = _AUTH_REASONS
        other = "zenoh_handshake"
    for reason, words in reasons:
        if words in message:
            return (reason, message)
    return (other, message)


class SessionWatch:
    """Counts the sessions the router accepted and refused (see the module docstring).

    ``log``: the bridge's logger (one line per refusal, up to :data:`LOGGED_PER_REASON` per reason;
    it writes to stderr, never into the pipe it reads)."""

    def __init__(self, log: Callable[[str], None]) -> None:
        self._log = log
        self._lock = threading.Lock()
        self.refused: dict[str, int] = {}
        self.accepted = 0  #: sessions opened (after TLS and user/password)
        self.certificates: dict[str, int] = {}  #: TLS handshakes accepted, by the client certificate's common name
        self._thread: threading.Thread | None = None
        self._saved: int | None = None

    def start(self) -> SessionWatch:
        """Route file descriptor 1 through the watch and turn Zenoh's log on (once per process,
        before the session opens)."""
        sys.stdout.flush()
        read, write = os.pipe()
        self._saved = os.dup(1)
        os.dup2(write, 1)
        os.close(write)
        self._thread = threading.Thread(target=self._pump, args=(read,), name="zenoh-log", daemon=True)
        self._thread.start()
        atexit.register(self.close)  # also if the service fails before its run
        global _LOG_ON
        if not _LOG_ON:  # Zenoh's log is process-wide and set up once
            zenoh.init_log_from_env_or(LOG_FILTER)
            _LOG_ON = True
        return self

    def _pump(self, fd: int) -> None:
        assert self._saved is not None
        with os.fdopen(fd, "rb") as pipe:
            for raw in pipe:
                line = raw.decode(errors="replace")
                try:
                    seen = classify(line)
                except Exception:  # a line we cannot read is passed on, never lost
                    seen = None
                if seen is None:
                    os.write(self._saved, raw)
                else:
                    self.count(*seen)

    def count(self, kind: str, detail: str) -> None:
        """One line of :func:`classify`."""
        with self._lock:
            if kind == "accepted":
                self.accepted += 1
                return
            if kind == "accepted_tls":
                self.certificates[detail] = self.certificates.get(detail, 0) + 1
                return
            n = self.refused[kind] = self.refused.get(kind, 0) + 1
        if n <= LOGGED_PER_REASON:
            more = " (further ones of this reason only counted)" if n == LOGGED_PER_REASON else ""
            self._log(f"Zenoh session refused ({kind}): {detail}{more}")

    def record(self) -> dict[str, Any]:
        """``bridge.json``'s ``zenoh_sessions``."""
        with self._lock:
            return {"accepted": self.accepted, "tls_accepted": dict(self.certificates),
                    "refused": dict(self.refused), "refused_total": sum(self.refused.values()),
                    "source": "zenoh log (" + (os.environ.get("RUST_LOG") or LOG_FILTER) + ")"}

    def close(self) -> None:
        """Give file descriptor 1 back (the pipe's end: the pump reads what is left, then stops)."""
        if self._saved is None:
            return
        sys.stdout.flush()
        os.dup2(self._saved, 1)
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        os.close(self._saved)
        self._saved = None

    def finish(self, out: Path | None, rc: int) -> int:
        """At the end of the run: stop watching, add ``zenoh_sessions`` to ``out/bridge.json`` and
        log the totals; returns ``rc`` (the relay's exit code) unchanged."""
        self.close()
        rec = self.record()
        if rec["refused_total"]:
            self._log(f"Zenoh refused {rec['refused_total']} session(s): "
                      + ", ".join(f"{k} {v}" for k, v in sorted(rec["refused"].items())))
        if out is not None:
            path = out / "bridge.json"
            try:
                data = json.loads(path.read_text())
            except (OSError, ValueError):
                data = None
            if isinstance(data, dict):
                data["zenoh_sessions"] = rec
                write_json(path, data)
        return rc
