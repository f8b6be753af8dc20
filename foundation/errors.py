"""One base error type and the exit codes every command and service uses.

Every error a user can cause or meet (a bad flag or config value, a wrong FMU, a dead peer,
a solver or plant breakdown) is a :class:`QuadcascadeError`: printed as one line, never as a
traceback, with its ``code`` as the exit code.
"""

from __future__ import annotations

EXIT_OK = 0  #: the run completed
EXIT_USAGE = 2  #: bad input: flags, config values, FMU, mapping
EXIT_PEER = 3  #: a peer never appeared or stopped answering
EXIT_RUNTIME = 4  #: the run failed (solver, plant, a service crashed)
# A run that ran to its end but did not fly well: its verdict's most severe reason
# (foundation.verdict, docs/verdicts.md). Lower code = more severe.
EXIT_DIVERGED = 10  #: non-finite state, position error or tilt beyond its bound
EXIT_FAILSAFE = 11  #: the plant cut the motors
EXIT_STAGE_LOST = 12  #: a stage fell silent past its timeout and did not come back
EXIT_INCOMPLETE = 13  #: the run did not reach its end (the record is partial)
EXIT_SOLVER_FAILURES = 14  #: position solves or attitude QPs failed more often than tolerated
EXIT_OVERRUNS = 15  #: position solves slower than h_p more often than tolerated
EXIT_REJECTED_INPUT = 16  #: more inputs refused (malformed, non-finite, out of window) than tolerated
EXIT_DISARMED = 17  #: the flight controller was disarmed (by the ground station): the plant idled the motors
EXIT_HOST_OVERLOADED = 18  #: realtime: the host did not keep real time (the run measured its host, not its flight)
EXIT_HARD_LANDING = 19  #: the vehicle touched the ground faster than [verdict] max_touchdown_speed
EXIT_INTERRUPTED = 130  #: stopped by Ctrl-C


class QuadcascadeError(Exception):
    """A one-line, user-facing error; ``code`` is the exit code."""

    code: int = EXIT_USAGE

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code


class UsageError(QuadcascadeError, ValueError):
    """Bad input: a flag, a file, a value (exit code 2)."""

    code = EXIT_USAGE


class PeerError(QuadcascadeError):
    """A peer never appeared, or stopped answering (exit code 3)."""

    code = EXIT_PEER


class RunError(QuadcascadeError, RuntimeError):
    """The run failed: a solver, the plant or a service broke down (exit code 4)."""

    code = EXIT_RUNTIME
