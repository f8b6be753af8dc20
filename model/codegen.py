"""CasADi functions generated as C, compiled by gcc, cached by source hash and called without CasADi.

One mechanism for everything quadcascade compiles: the FMU builds (:mod:`plant.fmu.build`), the
built-in plant's step (:mod:`plant.simulator`), the attitude RTI, the resampling's RK4 step
(:mod:`attitude_ctrl.resample`) and the position stage's SQP-RTI. CasADi's code generator writes
the C; gcc compiles it with :data:`CFLAGS` into a shared library under
``~/.cache/quadcascade/<kind>/<hash>/`` (``$XDG_CACHE_HOME`` honoured), the hash taken over the
generated sources, the compiler, its version, the flags and the machine, so an identical build
never runs gcc twice and a fresh clone builds at first use. Libraries built
beforehand (``quadcascade prebuild``; the container image's) are found through ``$QC_PREBUILT_CACHE``.

:class:`CompiledFunction` calls a generated function through :mod:`ctypes` with every buffer
(inputs, outputs, integer and real work vectors, the argument pointer arrays) allocated once:
a call copies the inputs into their buffers, runs the C function and leaves the results in
preallocated arrays. Inputs and outputs are dense, column-major (CasADi's order).

``-ffp-contract=off`` and no ``-ffast-math``: the compiled functions do the operations CasADi's
virtual machine does, in the same order, so their results agree with it to rounding (tested to
1e-12, usually bit for bit).

QP solvers that CasADi generates calls to (HPIPM, DAQP) are linked against the libraries the
CasADi wheel ships, with its headers (:func:`solver_link_flags`).
"""

from __future__ import annotations

import abc
import ctypes
import functools
import hashlib
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from foundation.errors import RunError

#: gcc flags of every shared library built here (the FMU build adds its own visibility flag)
CFLAGS = ("-shared", "-fPIC", "-O2", "-ffp-contract=off", "-std=c99")
#: the CasADi code generator's options: doubles, 64-bit integers, a header
CG_OPTIONS: dict[str, Any] = {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"}
#: libraries shipped inside the CasADi wheel that generated QP calls need
_SOLVER_LIBS = {"hpipm": ("hpipm", "blasfeo"), "daqp": ("daqp",)}


class CompileError(RunError):
    """A C compiler is missing or failed, or a compiled library does not load."""


#: folders (``os.pathsep``-separated) laid out as ``$XDG_CACHE_HOME`` that hold libraries built
#: beforehand (``quadcascade prebuild --out DIR``; the container image sets it): searched, never written
PREBUILT_ENV = "QC_PREBUILT_CACHE"


def cache_root(kind: str) -> Path:
    """Where compiled libraries of ``kind`` (``fmu``, ``compiled``) are cached."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "quadcascade" / kind


def gcc() -> str:
    """Path of gcc, or :class:`CompileError`."""
    path = shutil.which("gcc")
    if path is None:
        raise CompileError("gcc not found: compiling generated code needs a C compiler on PATH")
    return path


@functools.lru_cache(maxsize=4)
def gcc_version(compiler: str) -> str:
    try:
        out = subprocess.run([compiler, "-dumpfullversion", "-dumpversion"], capture_output=True, text=True,
                             check=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as exc:
        raise CompileError(f"cannot run {compiler}: {exc}") from None
    return out.stdout.strip()


def run_gcc(cmd: list[str], cwd: Path) -> None:
    """Run the compiler; a failure becomes one line naming the first error."""
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.SubprocessError) as exc:
        raise CompileError(f"cannot run the C compiler: {exc}") from None
    if proc.returncode != 0:
        first = next((ln for ln in proc.stderr.splitlines() if "error" in ln), proc.stderr.strip()[:300])
        raise CompileError(f"gcc failed ({' '.join(cmd)}): {first}")


def source_key(files: dict[str, str], flags: Sequence[str], compiler: str) -> str:
    """The sha256 of the sources, the compiler (path and version), the flags and the machine."""
    digest = hashlib.sha256()
    for part in (platform.machine(), compiler, gcc_version(compiler), " ".join(flags),
                 *(f"{k}\0{v}" for k, v in sorted(files.items()))):
        digest.update(part.encode())
        digest.update(b"\0\0")
    return digest.hexdigest()


def compile_library(so_name: str, files: dict[str, str], c_files: Sequence[str], key: str, cache_dir: Path,
                    flags: Sequence[str] = CFLAGS, libs: Sequence[str] = ("-lm",),
                    run: Callable[[list[str], Path], None] | None = None) -> Path:
    """``cache_dir/key/so_name``, compiled from ``files`` (name -> text) if it is not there yet.

    The build happens in a temporary folder beside the target and is moved in place atomically,
    so concurrent builds of the same key do not see half-written libraries. ``run`` runs the
    compiler (default :func:`run_gcc`).
    """
    target = cache_dir / key / so_name
    if target.is_file():
        return target
    for root in filter(None, os.environ.get(PREBUILT_ENV, "").split(os.pathsep)):
        built = Path(root) / "quadcascade" / cache_dir.name / key / so_name
        if built.is_file():  # built beforehand (the image's, read-only): the same key, so the same code
            return built
    compiler = gcc()
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="qc_build_", dir=target.parent) as tmp:
        tmpdir = Path(tmp)
        for name, text in files.items():
            (tmpdir / name).write_text(text)
        (run or run_gcc)([compiler, *flags, "-o", so_name, *c_files, *libs], tmpdir)
        os.replace(tmpdir / so_name, target)
    return target


#: HPIPM option fields that CasADi's generated code (3.7-3.8) leaves unset on the stack before it
#: copies the whole option struct into HPIPM's: without them the IPM never meets its exit test.
#: The values are HPIPM's own defaults (d_ocp_qp_ipm_arg_set_default); warm_start is 0, so the
#: hot-start minima do not matter.
_HPIPM_UNSET_FIELDS = {"dual_gap_max": "1e15", "lam0_min": "1e-16", "t0_min": "1e-16", "t0_init": "0",
                       "update_fact_exit": "0"}
_HPIPM_ANCHOR = "p.hpipm_options.memsize = 0;"


#: CasADi's HPIPM interface declares every variable bounded (infinite bounds clipped to its ``inf``)
_HPIPM_BOUND_DECLARATIONS = {"nbx": "p.nbx = nx;", "nbu": "p.nbu = nu;"}
#: which of them :func:`generate`'s ``hpipm_bounds`` keeps
HPIPM_BOUNDS = {"all": ("nbx", "nbu"), "controls": ("nbu",), "none": ()}


def _patch_hpipm(text: str, bounds: str, fields: Mapping[str, str]) -> str:
    """Initialise the HPIPM option fields the generator leaves unset (:data:`_HPIPM_UNSET_FIELDS`), then
    set ``fields`` (HPIPM option fields CasADi does not expose, e.g. ``square_root_alg``), and declare
    only the bounds ``bounds`` names (:data:`HPIPM_BOUNDS`): an OCP without state bounds would
    otherwise carry infinite ones, extra work and a complementarity floor in every IPM iteration."""
    if _HPIPM_ANCHOR not in text:
        return text
    values = {f: v for f, v in _HPIPM_UNSET_FIELDS.items() if f"p.hpipm_options.{f} =" not in text}
    for f, v in fields.items():
        text, n = re.subn(rf"p\.hpipm_options\.{f} = [^;]*;", f"p.hpipm_options.{f} = {v};", text)
        if not n:
            values[f] = v
    text = text.replace(_HPIPM_ANCHOR, _HPIPM_ANCHOR + "".join(f" p.hpipm_options.{f} = {v};"
                                                               for f, v in values.items()))
    for kind, declaration in _HPIPM_BOUND_DECLARATIONS.items():
        if kind in HPIPM_BOUNDS[bounds]:
            continue
        if declaration not in text:
            raise CompileError(f"the generated HPIPM call has no {declaration!r} to change (CasADi's generator "
                               "changed)")
        text = text.replace(declaration, f"p.{kind} = zeros;")
    return text


def generate(name: str, functions: Sequence[ca.Function], hpipm_bounds: str = "all",
             hpipm_fields: Mapping[str, str] | None = None) -> dict[str, str]:
    """CasADi's C code of ``functions`` in one file ``name.c`` (and its header).

    For the HPIPM QPs in ``functions``: ``hpipm_bounds`` says which variables have bounds at all
    (``all``; ``controls``: the states' bounds must be infinite; ``none``: every bound infinite);
    ``hpipm_fields`` sets HPIPM option fields (:func:`_patch_hpipm`).
    """
    if hpipm_bounds not in HPIPM_BOUNDS:
        raise ValueError(f"hpipm_bounds = {hpipm_bounds!r}: allowed {', '.join(HPIPM_BOUNDS)}")
    with tempfile.TemporaryDirectory(prefix="qc_cg_") as tmp:
        cg = ca.CodeGenerator(f"{name}.c", CG_OPTIONS)
        for fn in functions:
            cg.add(fn)
        cg.generate(tmp + os.sep)
        return {p.name: _patch_hpipm(p.read_text(), hpipm_bounds, hpipm_fields or {})
                for p in Path(tmp).iterdir()}


def casadi_dir() -> Path:
    """The CasADi package folder (its shipped solver libraries and headers)."""
    return Path(ca.__file__).resolve().parent


def solver_link_flags(solvers: Sequence[str]) -> tuple[list[str], list[str]]:
    """Extra ``(cflags, libs)`` for generated code calling the QP ``solvers`` (``hpipm``, ``daqp``)."""
    if not solvers:
        return [], ["-lm"]
    root = casadi_dir()
    libs: list[str] = []
    for s in solvers:
        libs += [f"-l{lib}" for lib in _SOLVER_LIBS[s]]
    return [f"-I{root / 'include'}"], [f"-L{root}", f"-Wl,-rpath,{root}", *libs, "-lm"]


def compiler_available() -> bool:
    """gcc is on PATH (without it :func:`compile_functions` returns None and :func:`load` interprets)."""
    return shutil.which("gcc") is not None


_warned = False


def _warn_interpreted() -> None:
    global _warned
    if not _warned:
        _warned = True
        print("quadcascade: gcc not found: the generated functions (plant step, attitude RTI, position "
              "SQP-RTI) run in CasADi's interpreter instead, slower; install gcc to compile them",
              file=sys.stderr, flush=True)


def compile_functions(name: str, functions: Sequence[ca.Function], solvers: Sequence[str] = (),
                      cache_dir: Path | None = None, hpipm_bounds: str = "all",
                      hpipm_fields: Mapping[str, str] | None = None) -> Path | None:
    """Generate ``functions`` as C and compile them (or take the library from the cache): its path;
    None if there is no C compiler (then :func:`load` gives CasADi-evaluated functions).

    ``solvers``: the QP solvers the functions call (``hpipm``, ``daqp``), linked from the CasADi
    wheel; ``hpipm_bounds``, ``hpipm_fields``: see :func:`generate`.
    """
    if not compiler_available():
        _warn_interpreted()
        return None
    # the file's name prefixes the generated helpers' names: "lib" keeps them apart from the functions'
    lib_name = f"lib{name}"
    files = generate(lib_name, functions, hpipm_bounds, hpipm_fields)
    cflags, libs = solver_link_flags(solvers)
    flags = (*CFLAGS, *cflags)
    compiler = gcc()
    key = source_key(files, (*flags, *libs), compiler)[:24]
    return compile_library(f"{lib_name}.so", files, [f"{lib_name}.c"], key, cache_dir or cache_root("compiled"),
                           flags, libs)


def load(so: Path | None, functions: Sequence[ca.Function]) -> dict[str, GeneratedFunction]:
    """The compiled ``functions`` in the library ``so``, each with buffers of its own; by function name.
    ``so = None`` (no compiler): the same functions evaluated by CasADi behind the same interface."""
    if so is None:
        return {fn.name(): InterpretedFunction(fn) for fn in functions}
    try:
        lib = ctypes.CDLL(str(so))
    except OSError as exc:
        raise CompileError(f"cannot load the compiled {so}: {exc}") from None
    return {fn.name(): CompiledFunction(lib, fn) for fn in functions}


def build(name: str, functions: Sequence[ca.Function], solvers: Sequence[str] = (),
          cache_dir: Path | None = None, hpipm_bounds: str = "all",
          hpipm_fields: Mapping[str, str] | None = None) -> dict[str, GeneratedFunction]:
    """:func:`compile_functions`, then :func:`load`."""
    so = compile_functions(name, functions, solvers, cache_dir, hpipm_bounds, hpipm_fields)
    return load(so, functions)


class GeneratedFunction(abc.ABC):
    """The interface of a generated function: flat float64 buffers (column-major, dense) for every input
    and output, allocated once; :meth:`run` evaluates on them."""

    name: str
    inputs: list[np.ndarray]
    outputs: list[np.ndarray]

    def _check_dense(self, fn: ca.Function) -> None:
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise CompileError(f"{self.name}: input {fn.name_in(i)} is not dense")
        for i in range(fn.n_out()):
            if not fn.sparsity_out(i).is_dense():
                raise CompileError(f"{self.name}: output {fn.name_out(i)} is not dense")

    @abc.abstractmethod
    def run(self) -> int:
        """Evaluate on the current contents of :attr:`inputs` (results in :attr:`outputs`); 0 on success
        (a QP solver that failed in a compiled function makes it non-zero)."""

    def share_inputs(self, other: GeneratedFunction) -> None:
        """Read the inputs from ``other``'s input buffers (same sizes): one copy of the data serves both."""
        if [a.size for a in other.inputs] != [a.size for a in self.inputs]:
            raise CompileError(f"{self.name} cannot share the inputs of {other.name}: the sizes differ")
        self.inputs = other.inputs

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        """Copy ``args`` into the input buffers (each flattened column-major, CasADi's order), evaluate,
        return the output buffers (not copies). Raises :class:`CompileError` if the function fails."""
        for buf, a in zip(self.inputs, args, strict=True):
            buf[:] = np.ravel(a, order="F")
        if self.run():
            raise CompileError(f"{self.name}: the compiled function reported an error")
        return self.outputs


class InterpretedFunction(GeneratedFunction):
    """A function evaluated by CasADi's virtual machine behind the buffers of :class:`GeneratedFunction`
    (no compiler here). It allocates per call; QP failures are not reported by :meth:`run`."""

    def __init__(self, fn: ca.Function) -> None:
        self.name = fn.name()
        self._check_dense(fn)
        self._fn = fn
        self.inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._shapes = [fn.size_in(i) for i in range(fn.n_in())]

    def run(self) -> int:
        args = [ca.DM(a.reshape(shape[::-1]).T) for a, shape in zip(self.inputs, self._shapes, strict=True)]
        for buf, out in zip(self.outputs, self._fn.call(args), strict=True):
            buf[:] = np.asarray(out).ravel(order="F")
        return 0


_c_ll = ctypes.c_longlong
_ptr = ctypes.POINTER


class CompiledFunction(GeneratedFunction):
    """One generated function, called through ctypes with every buffer allocated once.

    ``inputs[i]`` and ``outputs[i]`` are flat float64 arrays (column-major, dense) owned by this
    object: write the inputs in place (or pass arrays to :meth:`__call__`), call, read the outputs.
    """

    def __init__(self, lib: ctypes.CDLL, fn: ca.Function) -> None:
        self.name = fn.name()
        self._check_dense(fn)
        self._lib = lib  # keeps the library loaded
        c = getattr(lib, self.name)
        c.restype = ctypes.c_int
        c.argtypes = [_ptr(ctypes.c_void_p), _ptr(ctypes.c_void_p), _ptr(_c_ll), _ptr(ctypes.c_double),
                      ctypes.c_int]
        work = getattr(lib, f"{self.name}_work")
        work.restype = ctypes.c_int
        sz = [_c_ll() for _ in range(4)]
        if work(*(ctypes.byref(s) for s in sz)):
            raise CompileError(f"{self.name}: work size query failed")
        sz_arg, sz_res, sz_iw, sz_w = (max(1, s.value) for s in sz)
        getattr(lib, f"{self.name}_incref")()
        checkout = getattr(lib, f"{self.name}_checkout")
        checkout.restype = ctypes.c_int
        self._mem = checkout()
        if self._mem < 0:
            raise CompileError(f"{self.name}: cannot allocate solver memory")
        self.inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._arg = (ctypes.c_void_p * sz_arg)(*(a.ctypes.data for a in self.inputs))
        self._res = (ctypes.c_void_p * sz_res)(*(a.ctypes.data for a in self.outputs))
        self._iw = (_c_ll * sz_iw)()
        self._w = (ctypes.c_double * sz_w)()
        self._c = c
        self._call_args = (self._arg, self._res, self._iw, self._w, self._mem)
        self._release = getattr(lib, f"{self.name}_release")
        self._decref = getattr(lib, f"{self.name}_decref")

    def __del__(self) -> None:
        release = getattr(self, "_release", None)
        if release is not None:
            release(self._mem)
            self._decref()

    def share_inputs(self, other: GeneratedFunction) -> None:
        super().share_inputs(other)
        for i, a in enumerate(self.inputs):
            self._arg[i] = a.ctypes.data

    def run(self) -> int:
        return int(self._c(*self._call_args))
