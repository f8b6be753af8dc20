"""The paper reproduced: every figure and table of section 6, run on Dask, resumable, with a report.

``quadcascade paper`` (docs/paper.md) builds the runs each figure needs (:mod:`.suite`), keys
every run by a hash of its full specification (:mod:`.spec`), skips those already in the
result store under ``--out`` (:mod:`.store`), runs the rest as independent tasks on
``dask.distributed`` (:mod:`.executor`, each task :func:`.task.execute`), then draws the
figures (:mod:`.figures`) and writes ``report.md`` / ``report.html`` (:mod:`.report`).

Module map:

* :mod:`.spec`: :class:`~.spec.PaperRun` (what is flown and what is kept), its key, and its flight (runs that fly
  the same trajectory share one, flown once: :func:`~.spec.share`);
* :mod:`.task`: one run on a worker, a raised error recorded instead of propagated;
* :mod:`.store`: ``<out>/runs/<key[:2]>/<key>.json`` (+ ``.npz``), written atomically;
* :mod:`.executor`: the Dask client, the progress bar, resuming;
* :mod:`.suite`: the figures (the paper's and two of ours), their runs, numbers and claims; quick and full settings;
* :mod:`.effect`: paired effect sizes (median per-seed ratio, bootstrap interval, signed-rank test), and the
  bootstrap of pooled quantiles over whole runs (Table 2);
* :mod:`.precision`: every figure recomputed from the first n repetitions of a stored suite (how many it needs);
* :mod:`.figures`, :mod:`.report`: the pictures and the report;
* :mod:`.command`: the ``paper`` (and ``study``) command line.
"""
