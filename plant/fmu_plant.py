"""The plant as an FMI 2.0 or 3.0 co-simulation FMU, with the interface of the built-in plant.

:class:`FmuPlant` is a drop-in for :class:`plant.simulator.BuiltinPlant`: it takes motor
speeds (rad/s), saturates and counts them with the same :func:`check_motor_command`, draws the
disturbance from the same seeded :class:`Disturbance` and steps the FMU on the plant grid,
``fmi2DoStep`` / ``fmi3DoStep(t = k * dt, dt)`` with ``t`` computed from the integer tick ``k``.

The FMU is checked and its model description read once (:func:`plant.fmu.mapping.inspect_fmu`),
extracted and instantiated once (fmpy's ``FMU2Slave`` or ``FMU3Slave``); :meth:`FmuPlant.reset`
uses ``fmi2Reset`` / ``fmi3Reset`` and initialises again. Third-party FMUs with other variable
names or units are used through an :class:`plant.fmu.mapping.FmuMapping`.
"""

from __future__ import annotations

import ctypes
import itertools
import shutil
import tempfile
import weakref
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import fmpy
import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import FMU3Slave

from foundation.config import Airframe, Sim
from foundation.scenarios import FREE_AIR_GROUND_Z
from foundation.state import hover_state
from model import ground, quadrotor
from plant.fmu.mapping import FmuError, FmuInterface, FmuMapping, FmuVar, inspect_fmu
from plant.simulator import Disturbance, PlantError, PlantStats, check_ground, check_motor_command, check_state

__all__ = ["FmuError", "FmuMapping", "FmuPlant"]

_STATUS = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")
_LOG_KEEP = 40  #: log messages kept per instance (the newest)

# --- FMU log messages ------------------------------------------------------------------------
# fmpy's native proxy formats the variadic log message and forwards it to ONE process-wide
# Python callback. All FmuPlants share the dispatcher below, which routes each message to the
# instance named by componentEnvironment; the proxy is re-claimed before calls that may log,
# in case other code in the process (e.g. fmpy.simulate_fmu) registered its own logger.

_SINKS: dict[int, deque[str]] = {}
_TOKENS = itertools.count(1)


def _dispatch_log(env: object, instance: bytes | None, status: int, category: bytes | None,
                  message: bytes | None) -> None:
    label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
    text = (message or b"").decode("utf-8", "replace")
    cat = (category or b"").decode("utf-8", "replace")
    sink = _SINKS.get(env) if isinstance(env, int) else None
    if sink is None:  # someone else's FMU: print as fmpy's default logger does
        print(f"[{label}] {text}")
        return
    sink.append(f"[{label}] {cat + ': ' if cat else ''}{text}")


_LOGGER_FN = fmi2CallbackLoggerTYPE(_dispatch_log)
_ALLOCATE_FN = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
_FREE_FN = fmi2CallbackFreeMemoryTYPE(fmpy.free)
_CLAIM = fmi2CallbackFunctions()

_add_logger_proxy: Callable[[Any], None] | None
try:
    from fmpy import logging as _fmpy_logging

    _add_logger_proxy = _fmpy_logging.addLoggerProxy
except Exception:  # pragma: no cover - fmpy without its native logging helper
    _add_logger_proxy = None


def _fmi3_logger(sink: deque[str]) -> Callable[[object, int, bytes | None, bytes | None], None]:
    """An FMI 3 log callback writing into ``sink``. FMI 3 messages are plain (not variadic)
    strings, so each plant passes its own callback and fmpy's native proxy is not involved."""

    def log(env: object, status: int, category: bytes | None, message: bytes | None) -> None:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        cat = (category or b"").decode("utf-8", "replace")
        sink.append(f"[{label}] {cat + ': ' if cat else ''}{(message or b'').decode('utf-8', 'replace')}")

    return log


def _claim_logger() -> None:
    """Make fmpy's native log proxy forward to our dispatcher (cheap; called before FMI calls)."""
    if _add_logger_proxy is not None:
        _CLAIM.logger = _LOGGER_FN
        _add_logger_proxy(ctypes.byref(_CLAIM))


def _callbacks(token: int) -> fmi2CallbackFunctions:
    cb = fmi2CallbackFunctions()
    cb.logger = _LOGGER_FN
    cb.allocateMemory = _ALLOCATE_FN
    cb.freeMemory = _FREE_FN
    cb.componentEnvironment = token
    if _add_logger_proxy is not None:
        _add_logger_proxy(ctypes.byref(cb))
    return cb


def _release(fmu: FMU2Slave | FMU3Slave | None, unzip_dir: str, token: int) -> None:
    """Free the instance, unload the library, delete the extracted files (also at GC)."""
    if fmu is not None:
        if fmu.component is not None:
            try:
                fmu.terminate()  # fails harmlessly if the FMU is not in step mode
            except Exception:
                pass
        try:
            if fmu.component is not None:
                fmu.freeInstance()
            else:
                fmu.freeLibrary()
        except Exception:  # pragma: no cover - best effort at teardown
            pass
    _SINKS.pop(token, None)
    shutil.rmtree(unzip_dir, ignore_errors=True)


def _vr_array(vars_: Sequence[FmuVar]) -> ctypes.Array[ctypes.c_uint]:
    return (ctypes.c_uint * len(vars_))(*[v.vr for v in vars_])


def _motor_start(fi: FmuInterface, airframe: Airframe, motor_start: Sequence[float] | None) -> np.ndarray | None:
    """The initial motor speeds of an FMU with motor states (default: the hover speeds); None without."""
    if not fi.motor_initial:
        return None
    ms = quadrotor.hover_speeds(airframe) if motor_start is None else np.asarray(motor_start, dtype=float).reshape(-1)
    if ms.shape != (4,) or not np.all(np.isfinite(ms)):
        raise FmuError(f"motor_start {motor_start!r} is not 4 finite motor speeds (rad/s)")
    return ms


class FmuPlant:
    """A plant that integrates the vehicle with an FMI 2.0 or 3.0 co-simulation FMU.

    Same interface as :class:`plant.simulator.BuiltinPlant`: ``tick``, ``dt``, ``stats``,
    ``state``, ``reset(x0, seed)``, ``step(omega)``.

    ``airframe`` gives ``omega_max`` (saturation), the drive map (for FMUs with wrench inputs)
    and, with ``airframe_params=True``, the values written into the FMU's parameters
    ``mass, Ixx, Iyy, Izz, a, b, c`` when present (so the FMU is the same vehicle).
    ``params`` sets further FMU parameters by the FMU's variable name (e.g.
    ``{"tau_motor": 0.03}``), after the airframe's and the mapping's ``fmu_params`` (which may be
    Real, Integer or Boolean parameters). ``motor_start`` (rad/s, 4 values) is the
    initial motor speed for FMUs with motor states (default: the hover speeds).
    ``debug_logging`` switches the FMU's debug logging on (slow; errors are always collected).

    The ground: :meth:`reset` writes ``ground_z`` into the FMU's parameter ``ground_z`` (the generated
    FMU's, :mod:`model.ground`; a mapping may name it) before initialisation. An FMU without that
    parameter has its own ground or none; :attr:`ground_z` is then only where the plant's record
    looks for touchdowns.
    """

    def __init__(
        self,
        fmu: str | Path,
        airframe: Airframe,
        sim: Sim,
        sigma: float = 0.0,
        *,
        mapping: FmuMapping | None = None,
        params: Mapping[str, float] | None = None,
        airframe_params: bool = True,
        motor_start: Sequence[float] | None = None,
        debug_logging: bool = False,
        instance_name: str = "plant",
    ) -> None:
        self.airframe = airframe
        self.dt = sim.dt
        self.disturbance = Disturbance(sigma)
        self.tick = 0
        self.stats = PlantStats()
        self._omega_max = airframe.omega_max
        self.interface: FmuInterface = inspect_fmu(fmu, mapping)
        fi = self.interface
        self._where = fi.path.name
        if sigma > 0.0 and not fi.disturbance:
            raise FmuError(f"{self._where}: the FMU has no disturbance inputs (its mapping says disturbance = "
                           f"false), so sigma = {sigma:g} rad/s^2 cannot be applied")
        self._wrench = fi.input_kind == "wrench"
        self._fmi3 = fi.is_fmi3
        self._api = "fmi3" if self._fmi3 else "fmi2"  # prefix of the FMI function names in messages
        self._params = self._parameter_values(airframe, params, airframe_params)
        self._typed_params = self._typed_parameter_values()
        self._motor_start = _motor_start(fi, airframe, motor_start)
        self._bind_buffers(fi)
        self._load(fi, instance_name, debug_logging)
        self._x = hover_state()
        self.ground_z = FREE_AIR_GROUND_Z
        self._initialise(self._x)

    def _bind_buffers(self, fi: FmuInterface) -> None:
        """The value references and buffers of the per-step calls, allocated once."""
        self._in_vars = fi.controls + fi.disturbance
        self._n_in = len(self._in_vars)
        self._n_u = len(fi.controls)
        self._in_vr = _vr_array(self._in_vars)
        self._in_buf = np.zeros(self._n_in)
        self._in_ptr = self._in_buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._in_scale = np.array([v.scale for v in self._in_vars])
        self._in_scaled = bool(np.any(self._in_scale != 1.0))
        self._out_vr = _vr_array(fi.outputs)
        self._out_buf = np.zeros(quadrotor.NX)
        self._out_ptr = self._out_buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._out_scale = np.array([v.scale for v in fi.outputs])
        # fmi3DoStep's output arguments
        self._event = ctypes.c_bool(False)
        self._terminate = ctypes.c_bool(False)
        self._early = ctypes.c_bool(False)
        self._last_time = ctypes.c_double(0.0)
        self._step_out = (ctypes.byref(self._event), ctypes.byref(self._terminate), ctypes.byref(self._early),
                          ctypes.byref(self._last_time))

    def _load(self, fi: FmuInterface, instance_name: str, debug_logging: bool) -> None:
        """Unzip the FMU, load its binary and instantiate it, its log messages collected."""
        self._token = next(_TOKENS)
        self._log: deque[str] = deque(maxlen=_LOG_KEEP)
        _SINKS[self._token] = self._log
        self._unzip_dir = tempfile.mkdtemp(prefix="qc_fmu_")
        self._fmu: FMU2Slave | FMU3Slave | None = None
        self._finalizer = weakref.finalize(self, _release, None, self._unzip_dir, self._token)
        try:
            fmpy.extract(str(fi.path), self._unzip_dir)
            slave = FMU3Slave if self._fmi3 else FMU2Slave
            self._fmu = slave(guid=fi.guid, unzipDirectory=self._unzip_dir,
                              modelIdentifier=fi.model_identifier, instanceName=instance_name)
        except Exception as exc:
            self.close()
            text = " ".join(str(exc).split())
            raise FmuError(f"{self._where}: cannot load the FMU binary: {text}") from None
        self._finalizer.detach()
        self._finalizer = weakref.finalize(self, _release, self._fmu, self._unzip_dir, self._token)
        if self._fmi3:
            try:
                self._fmu.instantiate(loggingOn=debug_logging, logMessage=_fmi3_logger(self._log))
            except Exception as exc:
                self.close()
                raise FmuError(self._message("fmi3InstantiateCoSimulation failed", exc)) from None
        else:
            self._cb = _callbacks(self._token)
            _claim_logger()
            try:
                self._fmu.instantiate(callbacks=self._cb, loggingOn=debug_logging)
            except Exception as exc:
                self.close()
                raise FmuError(self._message("fmi2Instantiate failed", exc)) from None

    # --- the Plant interface -------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    def reset(self, x0: np.ndarray, seed: int, ground_z: float = FREE_AIR_GROUND_Z) -> np.ndarray:
        """Back to tick 0 at state ``x0`` with a fresh disturbance generator (fmi2Reset / fmi3Reset), the
        ground at ``ground_z``."""
        gz = check_ground(ground_z)
        x = check_state(x0, "initial state").copy()
        norm = float(np.linalg.norm(x[quadrotor.Q]))
        if not norm > 0.0:
            raise PlantError("initial state quaternion (qw, qx, qy, qz) is zero")
        x[quadrotor.Q] /= norm
        fmu = self._require()
        if not self._fmi3:
            _claim_logger()
        try:
            fmu.reset()
        except FMICallException as exc:
            raise FmuError(self._message(f"{self._api}Reset failed", exc)) from None
        self.ground_z = gz
        self._initialise(x)
        self.disturbance.reset(seed)
        self.tick = 0
        self.stats = PlantStats()
        return self.state

    def step(self, omega: np.ndarray) -> np.ndarray:
        """Hold motor speeds ``omega`` (rad/s) for one tick; return the new state."""
        w = check_motor_command(omega, self._omega_max, self.stats)
        d = self.disturbance.sample()
        fmu = self._require()
        buf = self._in_buf
        buf[: self._n_u] = quadrotor.control_from_motor_speeds(self.airframe, w) if self._wrench else w
        if self._n_in > self._n_u:
            buf[self._n_u:] = d
        if self._in_scaled:
            buf *= self._in_scale
        t = self.tick * self.dt
        try:
            if self._fmi3:
                fmu.fmi3SetFloat64(fmu.component, self._in_vr, self._n_in, self._in_ptr, self._n_in)
                fmu.fmi3DoStep(fmu.component, t, self.dt, True, *self._step_out)
                fmu.fmi3GetFloat64(fmu.component, self._out_vr, quadrotor.NX, self._out_ptr, quadrotor.NX)
            else:
                _claim_logger()
                fmu.fmi2SetReal(fmu.component, self._in_vr, self._n_in, self._in_ptr)
                fmu.fmi2DoStep(fmu.component, t, self.dt, 1)
                fmu.fmi2GetReal(fmu.component, self._out_vr, quadrotor.NX, self._out_ptr)
        except FMICallException as exc:
            raise FmuError(self._message(f"{exc.function} failed at tick {self.tick} (t = {t:.6g} s, "
                                         f"step {self.dt:g} s)", exc)) from None
        if self._fmi3 and (self._terminate.value or self._early.value):
            what = "asked to terminate the simulation" if self._terminate.value else \
                f"returned early (at t = {self._last_time.value:.6g} s)"
            raise FmuError(self._message(f"fmi3DoStep {what} at tick {self.tick} (t = {t:.6g} s, "
                                         f"step {self.dt:g} s)", None))
        self._x = check_state(self._out_buf / self._out_scale, f"plant state at tick {self.tick + 1}")
        self.tick += 1
        self.stats.steps += 1
        return self.state

    # --- extras ----------------------------------------------------------------------------------

    def get(self, names: Sequence[str]) -> np.ndarray:
        """Current values of FMU variables by the FMU's names (e.g. the motor states
        ``omega_m0..3`` of the ``motorlag_gyro`` variant), unscaled."""
        fi = self.interface
        vrs = []
        for name in names:
            v = fi.variable(name)
            if v is None or v.type not in ("Real", "Float64"):
                raise FmuError(f"{self._where}: no Real variable {name!r} in the FMU")
            vrs.append(int(v.valueReference))
        fmu = self._require()
        try:
            if self._fmi3:
                return np.array(fmu.getFloat64(vrs), dtype=float)
            _claim_logger()
            return np.array(fmu.getReal(vrs), dtype=float)
        except FMICallException as exc:
            raise FmuError(self._message(f"{exc.function} failed", exc)) from None

    @property
    def log(self) -> list[str]:
        """The FMU's most recent log messages."""
        return list(self._log)

    def close(self) -> None:
        """Free the FMU instance and delete its extracted files (also done at garbage collection)."""
        self._finalizer()
        self._fmu = None

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals -------------------------------------------------------------------------------

    def _require(self) -> FMU2Slave | FMU3Slave:
        if self._fmu is None:
            raise FmuError(f"{self._where}: the FMU plant is closed")
        return self._fmu

    def _message(self, what: str, exc: BaseException | None) -> str:
        status = ""
        if isinstance(exc, FMICallException) and 0 <= exc.status < len(_STATUS):
            status = f" with status {_STATUS[exc.status]}"
        log = "; ".join(self._log) if self._log else "(the FMU logged nothing)"
        self._log.clear()
        return f"{self._where}: {what}{status}; FMU log: {log}"

    def _parameter_values(self, af: Airframe, params: Mapping[str, float] | None,
                          airframe_params: bool) -> list[tuple[int, float]]:
        fi = self.interface
        values: list[tuple[int, float]] = []
        if airframe_params:
            for name, value in quadrotor.parameter_values(af).items():
                var = fi.airframe_params.get(name)
                if var is not None:
                    values.append((var.vr, value * var.scale))
        values += [(q.vr, float(q.value)) for q in fi.fmu_params if q.type in ("Real", "Float64")]
        for name, value in (params or {}).items():
            v = fi.variable(name)
            if v is None or v.causality != "parameter":
                known = ", ".join(p.name for p in fi.parameters)
                raise FmuError(f"{self._where}: no parameter {name!r} in the FMU; parameters: {known}")
            if v.type not in ("Real", "Float64"):
                raise FmuError(f"{self._where}: parameter {name!r} is of type {v.type}, expected Real")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise FmuError(f"{self._where}: parameter {name} = {value!r} is not a finite number")
            values.append((int(v.valueReference), float(value)))
        return values

    def _typed_parameter_values(self) -> list[tuple[str, list[int], list[Any]]]:
        """The mapping's non-Real ``fmu_params`` grouped by fmpy setter (``setInteger``, ``setBoolean``, ...)."""
        groups: dict[str, tuple[list[int], list[Any]]] = {}
        for q in self.interface.fmu_params:
            if q.type in ("Real", "Float64"):
                continue
            if self._fmi3:
                setter = "set" + ("Int64" if q.type == "Enumeration" else q.type)
            else:
                setter = "setBoolean" if q.type == "Boolean" else "setInteger"
            vrs, vals = groups.setdefault(setter, ([], []))
            vrs.append(q.vr)
            vals.append(q.value)
        return [(k, v[0], v[1]) for k, v in groups.items()]

    def _set_typed(self, fmu: FMU2Slave | FMU3Slave) -> None:
        for setter, vrs, vals in self._typed_params:
            getattr(fmu, setter)(vrs, vals)

    def _set(self, fmu: FMU2Slave | FMU3Slave, pairs: list[tuple[int, float]]) -> None:
        if pairs:
            vr = (ctypes.c_uint * len(pairs))(*[p[0] for p in pairs])
            val = (ctypes.c_double * len(pairs))(*[p[1] for p in pairs])
            if self._fmi3:
                fmu.fmi3SetFloat64(fmu.component, vr, len(pairs), val, len(pairs))
            else:
                fmu.fmi2SetReal(fmu.component, vr, len(pairs), val)

    def _initialise(self, x0: np.ndarray) -> None:
        """Parameters, initial state, setupExperiment (FMI 2), initialisation mode; read the state."""
        fi = self.interface
        fmu = self._require()
        start = [(v.vr, float(x0[i]) * v.scale) for i, v in enumerate(fi.initial)]
        if self._motor_start is not None:
            start += [(v.vr, float(self._motor_start[i]) * v.scale) for i, v in enumerate(fi.motor_initial)]
        gv = fi.airframe_params.get(ground.GROUND_PARAM)
        if gv is not None:
            start.append((gv.vr, self.ground_z * gv.scale))
        try:
            if self._fmi3:
                self._set_typed(fmu)
                self._set(fmu, self._params)
                self._set(fmu, start)
                fmu.enterInitializationMode(startTime=0.0)
                fmu.exitInitializationMode()
                fmu.fmi3GetFloat64(fmu.component, self._out_vr, quadrotor.NX, self._out_ptr, quadrotor.NX)
            else:
                _claim_logger()
                self._set_typed(fmu)
                self._set(fmu, self._params)
                self._set(fmu, start)
                fmu.setupExperiment(startTime=0.0)
                fmu.enterInitializationMode()
                fmu.exitInitializationMode()
                fmu.fmi2GetReal(fmu.component, self._out_vr, quadrotor.NX, self._out_ptr)
        except FMICallException as exc:
            raise FmuError(self._message(f"initialising the FMU failed in {exc.function}", exc)) from None
        self._x = check_state(self._out_buf / self._out_scale, "initial FMU state")
