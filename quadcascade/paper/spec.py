"""One run of the paper's suite, and the key it is stored under.

A :class:`PaperRun` is what is flown -- a :class:`foundation.runargs.RunSpec` (scenario,
controller, duration, sigma, seed, preview and the whole config, so the position solver,
``h_p`` and ``N_p`` too), always in process, lockstep, on the built-in plant (unless its
position -> attitude link is impaired: ``ref_delay``, ``ref_loss``) -- plus what is
kept of it (the spacing of the stored positions, whether the controls of both stages are
stored), a repetition index (Table 2 repeats the same run for its compute times) and the
**code version**: a digest of every source file that can change a trajectory
(:func:`code_version`) and of the numpy and CasADi versions.

:attr:`PaperRun.key` is the SHA-256 of the canonical JSON of all of it (:meth:`PaperRun.canonical`):
a run whose key is in the store has been flown exactly so, by exactly this code.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foundation.config import Config
from foundation.errors import UsageError
from foundation.runargs import CONTROLLERS, RunSpec
from foundation.scenarios import SCENARIOS

#: packages whose every source file can change a run's numbers
CODE_PACKAGES = ("foundation", "model", "bridge", "plant", "position_ctrl", "attitude_ctrl")
#: modules of the top layer that fly a run and measure it (the figures and the report are not among them)
CODE_MODULES = ("quadcascade.cosim", "quadcascade.result", "quadcascade.metrics", "quadcascade.paper.spec",
                "quadcascade.paper.task")
SOURCE_SUFFIXES = (".py", ".toml", ".c", ".h", ".xml")
#: libraries whose version is part of the code version
CODE_LIBRARIES = ("numpy", "casadi")
#: the parts of :meth:`PaperRun.canonical` that say what is kept of a run, not what is flown
KEPT = ("trace_dt", "controls")
#: the paper's solvers (sec. 5): IPOPT / MUMPS for the position OCP, qpOASES for the attitude QPs
PAPER_SOLVERS = {"position": "ipopt", "attitude": "qpoases"}


def solver_choices(section: str) -> tuple[str, ...]:
    """The solvers ``[section] solver`` accepts (none if the section has no solver to choose)."""
    cls = type(getattr(Config(), section))
    return next((tuple(f.metadata["choices"]) for f in dataclasses.fields(cls) if f.name == "solver"), ())


def solvers(cfg: Config) -> str:
    """The stages' solvers of ``cfg``, e.g. ``ipopt + qpoases`` (position + attitude)."""
    return " + ".join(str(getattr(cfg, sec).solver) for sec in PAPER_SOLVERS if solver_choices(sec))


def paper_solvers(cfg: Config) -> Config:
    """``cfg`` with the paper's solvers, in every stage that offers them."""
    return cfg.replace(**{sec: {"solver": name} for sec, name in PAPER_SOLVERS.items() if name in solver_choices(sec)})


def _sources() -> list[tuple[str, Path]]:
    """(name relative to its package's parent, path) of every source file in the code version, sorted."""
    out: list[tuple[str, Path]] = []
    for pkg in CODE_PACKAGES:
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            raise UsageError(f"package {pkg!r} is not importable: cannot compute the code version")
        root = Path(next(iter(spec.submodule_search_locations)))
        out += [(f"{pkg}/{p.relative_to(root).as_posix()}", p) for p in root.rglob("*")
                if p.suffix in SOURCE_SUFFIXES and p.is_file() and "__pycache__" not in p.parts]
    for mod in CODE_MODULES:
        spec = importlib.util.find_spec(mod)
        if spec is None or spec.origin is None:
            raise UsageError(f"module {mod!r} is not importable: cannot compute the code version")
        out.append((mod.replace(".", "/") + ".py", Path(spec.origin)))
    return sorted(out)


@functools.cache
def code_version() -> str:
    """16 hex digits: the digest of the sources that fly and measure a run, and of numpy's and CasADi's versions.

    Computed once per process (a worker checks its own against the run's, :func:`quadcascade.paper.task.execute`).
    """
    h = hashlib.sha256()
    for name, path in _sources():
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    for lib in CODE_LIBRARIES:
        h.update(f"{lib}=={importlib.metadata.version(lib)}\0".encode())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class PaperRun:
    """One in-process, lockstep run on the built-in plant, and what of it is kept."""

    run: RunSpec  #: scenario, controller, duration, sigma, seed, preview, config (mode lockstep, built-in plant)
    rep: int = 0  #: repetition index: runs that differ only in it fly the same trajectory (Table 2's timings)
    trace_dt: float = 0.01  #: s, spacing of the stored positions (a whole multiple of [sim] dt)
    controls: bool = False  #: also store the controls of both stages (Fig. 6)
    ref_delay: float = 0.0  #: s, the in-process impaired position -> attitude link (``cosim.run``'s ``ref_delay``)
    ref_loss: float = 0.0  #: probability that a reference is lost on that link (seeded by the run's seed)
    code: str = field(default_factory=code_version)  #: :func:`code_version` of the code that is to fly it

    def __post_init__(self) -> None:
        r = self.run
        if r.scenario not in SCENARIOS:
            raise UsageError(f"unknown scenario {r.scenario!r}; known: {', '.join(SCENARIOS)}")
        if r.controller not in CONTROLLERS:
            raise UsageError(f"controller {r.controller!r} is invalid: allowed {', '.join(CONTROLLERS)}")
        if r.mode != "lockstep" or r.plant != "builtin" or r.loss or r.delay_ms:
            raise UsageError("a paper run is in process and lockstep, on the built-in plant, without impairments")
        if not (math.isfinite(self.ref_delay) and self.ref_delay >= 0 and 0 <= self.ref_loss < 1):
            raise UsageError(f"reference delay {self.ref_delay!r} s must be >= 0 and loss {self.ref_loss!r} in [0, 1)")
        if not (math.isfinite(r.sigma) and r.sigma >= 0):
            raise UsageError(f"sigma {r.sigma!r} must be a finite number >= 0")
        if not (math.isfinite(r.run_duration) and r.run_duration > 0):
            raise UsageError(f"duration {r.run_duration!r} s must be a finite number > 0")
        if self.rep < 0 or r.seed < 0:
            raise UsageError(f"rep {self.rep} and seed {r.seed} must be >= 0")
        ratio = self.trace_dt / r.config.sim.dt
        if not (math.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9 * ratio):
            raise UsageError(f"trace spacing {self.trace_dt!r} s must be a whole multiple of [sim] dt "
                             f"= {r.config.sim.dt!r} s")

    @property
    def trace_ticks(self) -> int:
        """Plant ticks between two stored positions."""
        return round(self.trace_dt / self.run.config.sim.dt)

    @property
    def solver(self) -> str:
        """The stages' solvers (``[position] solver``, ``[attitude] solver``: in the config, so in the key)."""
        return solvers(self.run.config)

    def canonical(self) -> dict[str, Any]:
        """Everything that defines the run, as plain data (the store's ``spec`` entry; hashed into :attr:`key`)."""
        r = self.run
        return {"scenario": r.scenario, "controller": r.controller, "duration_s": float(r.run_duration),
                "sigma": float(r.sigma), "seed": int(r.seed), "preview": bool(r.preview), "plant": r.plant,
                "mode": r.mode, "solver": self.solver, "config": r.config.to_dict(), "rep": int(self.rep),
                "trace_dt": float(self.trace_dt), "controls": bool(self.controls), "ref_delay_s": float(self.ref_delay),
                "ref_loss": float(self.ref_loss), "code": self.code}

    @functools.cached_property
    def key(self) -> str:
        """SHA-256 (hex) of the canonical JSON of :meth:`canonical`."""
        text = json.dumps(self.canonical(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @functools.cached_property
    def flight(self) -> str:
        """SHA-256 (hex) of what is flown: :meth:`canonical` without what is kept of it (``trace_dt``,
        ``controls``). Runs of one flight fly the same trajectory bit for bit (lockstep, seeded by the spec)."""
        flown = {k: v for k, v in self.canonical().items() if k not in KEPT}
        text = json.dumps(flown, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def covers(self, other: PaperRun) -> bool:
        """True if what is kept of this run holds what ``other`` keeps: the same flight, its stored positions
        a subsequence of ours (its spacing a whole multiple of ours), its controls if it keeps them."""
        return (self.flight == other.flight and other.trace_ticks % self.trace_ticks == 0
                and (self.controls or not other.controls))

    def label(self) -> str:
        """A short human description (progress, errors)."""
        r = self.run
        return (f"{r.scenario}/{r.controller} sigma={r.sigma:g} seed={r.seed} h_p={r.config.position.h:g} "
                f"N_p={r.config.position.N} solver={self.solver}" + (f" rep={self.rep}" if self.rep else "")
                + (f" ref_delay={self.ref_delay * 1e3:g}ms" if self.ref_delay else "")
                + (f" ref_loss={self.ref_loss:g}" if self.ref_loss else ""))


def share(runs: Iterable[PaperRun]) -> dict[str, PaperRun]:
    """The run flown for each of ``runs`` (by key): one per flight (:attr:`PaperRun.flight`), keeping the union of
    what its runs keep -- the finest spacing of stored positions that every one of theirs is a multiple of, and
    the controls if any of them keeps them. A flight asked for once, or whose union is one of its runs, is flown
    as that run (its key unchanged, so a store written before keeps serving it)."""
    groups: dict[str, dict[str, PaperRun]] = {}
    for r in runs:
        groups.setdefault(r.flight, {})[r.key] = r
    out: dict[str, PaperRun] = {}
    for group in groups.values():
        members = list(group.values())
        ticks = functools.reduce(math.gcd, (r.trace_ticks for r in members))
        controls = any(r.controls for r in members)
        flown = next((r for r in members if r.trace_ticks == ticks and r.controls == controls), None)
        if flown is None:
            first = members[0]
            flown = dataclasses.replace(first, trace_dt=ticks * first.run.config.sim.dt, controls=controls)
        out |= {k: flown for k in group}
    return out


#: seeds per Monte-Carlo point of Fig. 5, 7, 8 in the full suite (the paper flies 50 trajectories): the
#: first 30 of a 50-seed store keep every paired comparison's size, with the 50-seed ratio inside its
#: interval (``python -m quadcascade.paper.precision DIR --seeds 20 30``, docs/paper.md); ``--seeds 50``
#: flies the paper's count
MC_SEEDS = 30
