"""quadcascade: the top layer -- CLI, in-process runner, launcher, recorder, benchmarks, reports.

* :mod:`quadcascade.cli` -- the ``quadcascade`` command line.
* :mod:`quadcascade.cosim` -- the deterministic in-process co-simulation of the three handlers.
* :mod:`quadcascade.result` -- ``RunResult``: the record of a run that the whole top layer shares.
* :mod:`quadcascade.launch` -- the launcher: the four services as OS processes on loopback.
* :mod:`quadcascade.prebuild` -- the compiled libraries built before any service starts (``quadcascade prebuild``).
* :mod:`quadcascade.recorder` -- merges a distributed run's records into ``metrics.json``.
* :mod:`quadcascade.flightlog` -- ``flight.mcap`` (Foxglove's MCAP) from a run's records; ``quadcascade log``.
* :mod:`quadcascade.view` -- the live view in the browser (``--view``: Rerun's web viewer, ``flight.rrd``).
* :mod:`quadcascade.metrics` -- eq. 12's MSE, motor-limit violations, compute times, the verdict.
* :mod:`quadcascade.host` -- the ``host`` section of ``metrics.json``: the services' host figures, the verdict's.
* :mod:`quadcascade.report` -- runs to disk (npz, JSON, PNG) and printed tables.
* :mod:`quadcascade.faults` -- the fault-injection harness of ``quadcascade run --inject``.
* :mod:`quadcascade.bench` -- the measured experiments: Table 2, the horizon sweep, the disturbance study.
* :mod:`quadcascade.bench_memory` -- the services' memory over a long realtime run.
* :mod:`quadcascade.floor` -- the host's floor for the 500 Hz loop (a UDP echo pair, Python and C).
* :mod:`quadcascade.secrets` -- ``quadcascade secrets init``: a deployment's credentials.
* :mod:`quadcascade.paper` -- the paper's figures and tables, run on Dask, resumable, with a report.
* :mod:`quadcascade.__main__` -- ``python -m quadcascade`` = the ``quadcascade`` command.
"""

from foundation import __version__

__all__ = ["__version__"]
