"""Build every compiled library a run needs before any service starts.

The stages and the built-in plant compile their generated C code on first use (``model.codegen``,
cached by a hash of the sources). A service that compiles at start-up on a cold cache can take longer
than its peers' timeouts (a start-up race): ``quadcascade run`` therefore builds them first, in the
launcher (:func:`warm`), and the container image has them built at build time
(``quadcascade prebuild --out DIR``, the Dockerfile's ``compiled`` stage; at run time
``$QC_PREBUILT_CACHE`` points the services at it, read-only).

One code path: :func:`warm` flies one tick of the in-process co-simulation with the run's config and
controller, so whatever the handlers build is built, and nothing else.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import TextIO

from foundation.config import Config
from foundation.scenarios import get

CONTROLLERS = ("cascade", "monolithic")


def warm(cfg: Config, controller: str = "cascade", scenario: str = "step") -> float:
    """Build (or find in the cache) the compiled libraries of one run; the seconds it took."""
    from quadcascade import cosim

    t0 = time.perf_counter()
    cosim.run(cfg, get(scenario), controller, duration=cfg.sim.dt)  # type: ignore[arg-type]
    return time.perf_counter() - t0


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("prebuild", help="build the compiled solvers and plant of the default config (the image "
                                        "does at build time)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="cache folder to build into (default: the user's cache, $XDG_CACHE_HOME/quadcascade)")


def cmd_prebuild(ns: argparse.Namespace, out: TextIO) -> int:
    if ns.out is not None:
        ns.out.mkdir(parents=True, exist_ok=True)
        os.environ["XDG_CACHE_HOME"] = str(ns.out.resolve())
    cfg = Config()
    for controller in CONTROLLERS:
        s = warm(cfg, controller)
        print(f"prebuild: {controller}: {s:.1f} s", file=out)
    from model.codegen import cache_root

    libs = sorted(p.relative_to(cache_root("compiled")).as_posix() for p in cache_root("compiled").rglob("*.so"))
    print(f"prebuild: {len(libs)} libraries in {cache_root('compiled')}: {', '.join(libs)}", file=out)
    return 0
