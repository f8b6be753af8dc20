"""The ground floor: what every part of quadcascade shares, and nothing else.

* :mod:`foundation.config` -- the typed configuration (Table 1 defaults, TOML overrides).
* :mod:`foundation.scenarios` -- the paper's scenarios as set-point functions (``Setpoint``).
* :mod:`foundation.setpoints` -- a ground station's set points: the flight envelope, the plan they make.
* :mod:`foundation.state` -- the state / control layout (eq. 3) and the prediction type.
* :mod:`foundation.ticks` -- integer simulation time.
* :mod:`foundation.stats` -- the one quantile summary.
* :mod:`foundation.rejects` -- ``RejectCounter``: a receiver's accepted and refused inputs, by reason.
* :mod:`foundation.runend` -- ``control_fits``: whether a run-control word fits the run a receiver flies.
* :mod:`foundation.errors` -- the base error type and the exit codes.
* :mod:`foundation.runargs` -- the run's flags, one definition for the CLI, services and launcher.
* :mod:`foundation.service` -- the services' parts: logging, signals, bounded waits, one-line errors.
* :mod:`foundation.runtime` -- the one service loop: start-up, links, the select loop, timers, peer
  watchdogs, shutdown and the end-of-run record (links behind a protocol; no transport here).
* :mod:`foundation.window` -- acceptance windows: which input ticks a receiver takes (``TickWindow``).
* :mod:`foundation.impairment` -- fault injection: seeded loss and a fixed delay (``Impairment``).
* :mod:`foundation.ratelimit` -- rate limits for inputs from outside the run (``TokenBucket``, ``SourceLimiter``).
* :mod:`foundation.verdict` -- the verdict of a run and its exit code.
* :mod:`foundation.record` -- growing per-sample records in bounded memory (the plant's trajectory).
* :mod:`foundation.hops` -- where the control latency goes: per-hop timing of realtime runs.
* :mod:`foundation.realtime` -- scheduling of the 500 Hz loop: timer slack, CPU affinity, SCHED_FIFO.
* :mod:`foundation.host` -- did the host keep real time: each service's CPU starvation, the plant's step lateness.
* :mod:`foundation.strategies` -- interchangeable implementations (the stages' solvers) found by module name.

It imports nothing of ours (``import-linter`` checks it); only the standard library and numpy.
"""

__version__ = "0.1.0"  #: quadcascade's version (pyproject.toml has the same)
