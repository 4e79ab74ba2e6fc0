"""Running an SSP system (written by vehicle.ssp) in two co-simulation engines, and the check
that comes before either starts.

- `preflight(ssp)`: the environment (Python, numpy, fmpy, libcosimpy and its libcosim), every
  FMU of the SSP (present, a binary for this platform, its modelDescription against the .ssd:
  the rules of `vehicle.ssp.validate`), then a dry run of every component, each in a child
  process with fmpy (instantiate, the SSP's parameter values, setup, enter and exit
  initialization, terminate), and of the whole system's initialization with its connections.
  Every problem goes into one message that names the component, the call, the variable and
  value where known, and what the FMU logged. Why: libcosimpy 0.0.6 crashes (SIGSEGV) when an
  fmi2Instantiate returns NULL and aborts its process (std::terminate, an uncaught cosim::error
  on a worker thread) on any fmi2Error during initialization (tests/test_hosts.py); a user of
  the system should read the reason instead.
- `run_libcosim(ssp, ...)`: libcosim's own SSP loader (CosimExecution.from_ssp_file) in a child
  process, so that an abort of the engine cannot take the caller with it; the results come back
  in an .npz file, the child's stderr in the error on failure.
- `run_fmpy(ssp, ..., algorithm="jacobi" | "gauss-seidel")`: a small fixed-step master over
  fmpy's FMU2Slave that reads the .ssd (the XML, through vehicle.ssp.read_ssd).

Why not fmpy's own SSP support (fmpy.ssp.simulation.simulate_ssp, fmpy 0.3.32, measured on a
two-corner system written by vehicle.ssp): it reads the archive (and validates it against the
SSP 1.0 schema) but

- ignores the parameter values of the .ssd: its ParameterBindings are read by read_ssd and
  never applied; only a system-level `parameter_set` argument with names "<component>.<variable>"
  is, matched by prefix (with components "A" and "AB", A takes AB's names too and fails:
  KeyError '.spring.free_length');
- starts every connector at 0.0: the first step gets 0.0 on every connected input instead of
  the outputs after initialization, and nothing is propagated during initialization (corner A
  released at travel 0.01 m driving corner B's road.z: B's first step runs on road 0.0, tyre
  force 3637 N, instead of 0.01 m, 5611 N);
- labels each row with the time at the start of the step whose results it holds (no row for
  the initial values; shifted by one row its outputs equal this master's to 6e-16), and
  advances time by adding the step, so it can take one step past the stop time (stop 1.0,
  step 0.1: 11 steps);
- records connectors only (the .ssd's inputs, outputs and, as 0.0, parameters), so a variable
  is recorded only if it is declared as a connector;
- fails on an input connector without a connection (UnboundLocalError in get_connections;
  vehicle.ssp declares only connected inputs);
- Jacobi only; ignores the DefaultExperiment (stop time 1 s and step stop/100 unless given);
  reads .ssp archives only (no unpacked folder); looks for ssd:LinearTransformation where the
  standard has ssc:LinearTransformation (so transformations are dropped; none are written here).

The master here follows libcosim's fixed-step algorithm (libcosim 0.11, the one libcosimpy 0.0.6
ships), so that both engines give the same numbers for the same algorithm:

- Time: communication points t_k = (t0_ns + k*h_ns) / 1e9 on libcosim's integer-nanosecond
  grid, each step t_{k+1} - t_k; fmi2SetupExperiment with the start time, no stop time, no
  tolerance.
- Initialization order: every component in the .ssd's order: fmi2Instantiate, the SSP's
  parameter values (fmi2SetReal, before fmi2SetupExperiment, as libcosim does),
  fmi2SetupExperiment, fmi2EnterInitializationMode. Then N rounds (N = number of components,
  libcosim's count) of: read every connected output, set every connected input. Then
  fmi2ExitInitializationMode of each; the values at t0 are read; outputs are propagated to
  inputs once more for the first step.
- Jacobi (libcosim's only algorithm): every component steps with the inputs set from the
  outputs at the start of the step; then all outputs are read and all inputs set.
- Gauss-Seidel: the components step one after another in the .ssd's order, each with its inputs
  set from the newest outputs (those of the components before it, already at the end of the
  step). Differs from Jacobi by O(h) where a connection runs forward in that order.
- Every connected input is set at every communication point (libcosim does the same), which
  matters to FMUs that continue an input that is not set again (the corners do, see README).

Recorded variables (`outputs`, any variable of the FMU: its value by fmi2GetReal) are read after
initialization and after every step; an input read so shows the value it had during the step
just ended (or, for a corner's road, chassis pose, spin, rack: where the FMU's hold took it).

Runs on the build machine: numpy, fmpy, the standard library; libcosimpy only in the child.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from . import ssp as sspmod

FMU_SRC = Path(__file__).resolve().parents[1]  # the folder holding the `vehicle` package
FMI_STATUS = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")
ALGORITHMS = ("jacobi", "gauss-seidel")
LIBCOSIM_ABORT = "terminate called after throwing an instance of 'cosim::error'"


class EngineError(RuntimeError):
    """An engine could not run the system. The message names the component, the FMI call and
    what the FMU logged (or, for libcosim, the child's exit and stderr)."""


class PreflightError(EngineError):
    """preflight found problems; the message lists them all. `report` is the PreflightReport."""

    def __init__(self, report):
        self.report = report
        super().__init__(report.message())


# -- results --------------------------------------------------------------------------------

@dataclass
class Result:
    """What a run gives: time (s) at t0 and after every step, and each recorded variable as an
    array over it: `result["A", "travel"]` or `result.values["A"]["travel"]`; `array()` the
    same as one 2-D array (columns as `columns()`).

    Times, in s of wall clock: wall_time covers the parameter values, the initialization and
    the steps (what real_time_factor divides by); initialization_time the initialization alone
    (fmpy: parameters to fmi2ExitInitializationMode; libcosim: its first step, in which it
    initializes); setup_time the unpacking, loading and fmi2Instantiate before."""

    engine: str
    algorithm: str
    time: np.ndarray
    values: dict
    step_size: float
    wall_time: float
    setup_time: float
    initialization_time: float = math.nan
    notes: list = field(default_factory=list)

    def __getitem__(self, key):
        component, variable = key
        return self.values[component][variable]

    @property
    def real_time_factor(self) -> float:
        """Simulated time / wall time (> 1: faster than real time)."""
        simulated = float(self.time[-1] - self.time[0])
        return simulated / self.wall_time if self.wall_time > 0 else math.inf

    @property
    def stepping_real_time_factor(self) -> float:
        """As real_time_factor, without the initialization (in libcosim: without the first
        step, which holds the initialization)."""
        steps = len(self.time) - 1
        simulated = float(self.time[-1] - self.time[0])
        if math.isnan(self.initialization_time):
            return math.nan
        if self.engine == "libcosim":
            simulated *= (steps - 1) / steps if steps > 1 else 0.0
        stepping = self.wall_time - self.initialization_time
        return simulated / stepping if stepping > 0 else math.inf

    def columns(self) -> list:
        return [(c, v) for c, variables in self.values.items() for v in variables]

    def array(self) -> np.ndarray:
        """The recorded values as one 2-D array, rows over time, columns as `columns()`."""
        return np.column_stack([self.values[c][v] for c, v in self.columns()])

    def summary(self) -> str:
        steps = len(self.time) - 1
        simulated = float(self.time[-1] - self.time[0])
        return (f"{self.engine} ({self.algorithm}): {steps} steps of {self.step_size!r} s, "
                f"{simulated:g} s simulated in {self.wall_time:.3f} s wall (initialization "
                f"and steps): real-time factor {self.real_time_factor:.3g}, "
                f"{self.stepping_real_time_factor:.3g} without the initialization "
                f"({self.initialization_time:.3f} s); setup {self.setup_time:.3f} s")


def _result_from(engine, algorithm, time_ns, data, columns, step_size, wall, setup,
                 initialization=math.nan, notes=()):
    values: dict = {}
    for j, (component, variable) in enumerate(columns):
        values.setdefault(component, {})[variable] = np.asarray(data[:, j], dtype=float)
    return Result(engine, algorithm, np.asarray(time_ns, dtype=np.int64) / 1e9, values,
                  step_size, wall, setup, initialization, list(notes))


# -- the time grid and what to record -------------------------------------------------------

def _grid(start: float, stop: float, step: float):
    """(start_ns, step_ns, n_steps) on libcosim's integer-nanosecond time base."""
    for name, value in (("start time", start), ("stop time", stop), ("step size", step)):
        if value is None or not math.isfinite(value):
            raise EngineError(f"the {name} is {value!r}: give a finite number (the SSP's "
                              "DefaultExperiment has none)")
    start_ns, stop_ns, step_ns = (round(x * 1e9) for x in (start, stop, step))
    if step_ns <= 0 or abs(step * 1e9 - step_ns) > 1e-6 * max(step_ns, 1):
        raise EngineError(f"step size {step!r} s: must be a positive whole number of "
                          "nanoseconds (libcosim's time base)")
    if stop_ns <= start_ns or (stop_ns - start_ns) % step_ns:
        raise EngineError(f"stop time {stop!r} s: must be a whole number of steps of {step!r} s "
                          f"after the start time {start!r} s")
    return start_ns, step_ns, (stop_ns - start_ns) // step_ns


def _times_ns(start_ns: int, step_ns: int, n: int) -> np.ndarray:
    return start_ns + step_ns * np.arange(n + 1, dtype=np.int64)


def _columns(structure, outputs) -> list:
    """[(component, variable)]: `outputs` in order, or every output connector of the .ssd."""
    names = [c.name for c in structure.components]
    if outputs is None:
        return [(c.name, k.name) for c in structure.components
                for k in c.connectors.values() if k.kind == "output"]
    unknown = [c for c in outputs if c not in names]
    if unknown:
        raise EngineError(f"outputs: no component {', '.join(map(repr, unknown))} in system "
                          f"{structure.name!r} (components: {', '.join(names)})")
    return [(c, v) for c, variables in outputs.items() for v in variables]


def _experiment(structure, stop_time, step_size):
    start = structure.start_time
    stop = structure.stop_time if stop_time is None else stop_time
    step = structure.step_size if step_size is None else step_size
    return _grid(start, stop, step)


# -- opening an SSP -------------------------------------------------------------------------

@contextlib.contextmanager
def opened_ssp(ssp_path):
    """(SystemStructure, folder holding the .ssd and its resources): an .ssp archive is unpacked
    into a temporary folder (removed afterwards), a folder is used as it is."""
    ssp_path = Path(ssp_path)
    structure = sspmod.read_ssd(ssp_path)
    if ssp_path.is_dir():
        yield structure, ssp_path
        return
    if not zipfile.is_zipfile(ssp_path):  # an .ssd file: its folder holds the resources
        yield structure, ssp_path.parent
        return
    folder = Path(tempfile.mkdtemp(prefix="ssp_"))
    try:
        with zipfile.ZipFile(ssp_path) as archive:
            archive.extractall(folder)
        yield structure, folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _system_of(structure, folder: Path) -> sspmod.System:
    """The .ssd as a vehicle.ssp.System, for its validation rules (FMU paths in `folder`)."""
    components = [sspmod.Component(c.name, folder / PurePosixPath(c.source), dict(c.parameters))
                  for c in structure.components]
    step = structure.step_size if structure.step_size is not None else 1e-3
    stop = structure.stop_time if structure.stop_time is not None else structure.start_time + step
    return sspmod.System(structure.name, components, list(structure.connections), step,
                         structure.start_time, stop, structure.description)


# -- fmpy: one FMU instance -----------------------------------------------------------------

# The FMI logger is variadic (printf-like), a ctypes callback is not. The corners' shim calls it
# as logger(env, instance, status, category, "%s", text); on x86-64 and AArch64 Linux the first
# variadic pointer comes where a sixth fixed argument would, so a six-argument callback gets the
# text. It is read only when the format is "%s" (any other format is kept as it is, unformatted),
# so no pointer is ever guessed. fmpy's own remedy (fmpy.logging.addLoggerProxy) keeps one
# process-wide callback that dangles once freed, so it is not used.
_LoggerTYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                               ctypes.c_char_p, ctypes.c_char_p, ctypes.c_void_p)


class _Logger:
    """fmi2CallbackFunctions whose logger keeps the FMU's messages (status, category, text)
    and passes each to `trace` (the dry-run child prints them as they come)."""

    def __init__(self, trace=None):
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        self.messages: list = []
        self.trace = trace
        self._thunk = _LoggerTYPE(self._log)  # kept alive with this object
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = ctypes.cast(self._thunk, fmi2CallbackLoggerTYPE)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    def _log(self, env, instance, status, category, message, text):
        if message == b"%s" and text:
            message = ctypes.string_at(text)
        entry = (int(status), (category or b"").decode("utf-8", "replace"),
                 (message or b"").decode("utf-8", "replace"))
        self.messages.append(entry)
        if self.trace:
            self.trace({"log": entry})

    def text(self, since: int = 0, minimum: int = 0) -> str:
        return "\n".join(f"[{category or FMI_STATUS[min(status, 5)]}] {text}"
                         for status, category, text in self.messages[since:]
                         if status >= minimum)


class _Slave:
    """One component in fmpy: an FMU2Slave whose every FMI call raises EngineError naming the
    component, the call (with the variable and value) and what the FMU logged during it."""

    def __init__(self, name: str, unzipdir: Path, interface, logging_on=False, trace=None):
        from fmpy.fmi2 import FMU2Slave
        self.name = name
        self.interface = interface
        self.vr = {v.name: v.value_reference for v in interface.variables.values()}
        self.logger = _Logger(trace)
        self.trace = trace
        self.logging_on = logging_on
        self.fmu = FMU2Slave(guid=interface.guid, unzipDirectory=str(unzipdir),
                             modelIdentifier=interface.model_identifier, instanceName=name)
        self.instantiated = self.initialized = False

    def call(self, description: str, function, *args):
        from fmpy.fmi1 import FMICallException
        if self.trace:
            self.trace({"call": description})
        mark = len(self.logger.messages)
        try:
            return function(*args)
        except FMICallException as exc:
            status = FMI_STATUS[exc.status] if 0 <= exc.status < 6 else str(exc.status)
            raise EngineError(self._failure(f"{description} returned {status}", mark)) from None
        except Exception as exc:  # fmpy: "Failed to instantiate model" on NULL
            what = f"{description} failed: {exc}"
            if description == "fmi2Instantiate":
                what += " (NULL: libcosimpy 0.0.6 would crash with SIGSEGV on it)"
            raise EngineError(self._failure(what, mark)) from None

    def _failure(self, what: str, mark: int) -> str:
        logged = self.logger.text(mark) or "(nothing)"
        return f"component {self.name!r}: {what}; the FMU logged:\n" + _indent(logged)

    def instantiate(self):
        self.call("fmi2Instantiate", self.fmu.instantiate, False, self.logger.callbacks,
                  self.logging_on)
        self.instantiated = True

    def set_real(self, names, values, when=""):
        names, values = list(names), [float(v) for v in values]
        if names:
            shown = ", ".join(f"{n} = {v!r}" for n, v in zip(names, values))
            self.call(f"fmi2SetReal({shown}){when}", self.fmu.setReal,
                      [self.vr[n] for n in names], values)

    def set_real_vr(self, vrs, values, names):
        if vrs:
            if self.trace:
                shown = ", ".join(f"{n} = {v!r}" for n, v in zip(names, values))
                description = f"fmi2SetReal({shown})"
            else:
                description = f"fmi2SetReal({', '.join(names)})"
            self.call(description, self.fmu.setReal, vrs, values)

    def get_real_vr(self, vrs, names):
        return self.call(f"fmi2GetReal({', '.join(names)})", self.fmu.getReal, vrs) if vrs \
            else []

    def free(self):
        with contextlib.suppress(Exception):
            if self.initialized:
                self.fmu.terminate()
        with contextlib.suppress(Exception):
            if self.instantiated:
                self.fmu.freeInstance()


def _indent(text: str, prefix: str = "    ") -> str:
    return "\n".join(prefix + line for line in text.splitlines())


# -- fmpy: the master -----------------------------------------------------------------------

@dataclass
class _Port:
    """The connected inputs of one component: (input vrs, their names, and for each the index
    of the (component, output) it comes from in the value table)."""

    vrs: list = field(default_factory=list)
    names: list = field(default_factory=list)
    sources: list = field(default_factory=list)


class _Master:
    """The fixed-step master over fmpy described in the module docstring."""

    def __init__(self, structure, folder: Path, columns, logging_on=False, trace=None,
                 workdir: Path | None = None):
        self.structure = structure
        self.columns = columns
        self.workdir = Path(workdir or tempfile.mkdtemp(prefix="fmpy_master_"))
        self.slaves: list[_Slave] = []
        self.setup_time = 0.0
        self.initialization_time = math.nan
        t0 = time.perf_counter()
        try:
            self._load(folder, logging_on, trace)
        except BaseException:
            self.close()
            raise
        self.setup_time = time.perf_counter() - t0

    def _load(self, folder: Path, logging_on: bool, trace):
        """Unpacks each FMU once, plans the transfers, instantiates every component."""
        from fmpy import extract
        unzipped: dict[str, Path] = {}
        interfaces: dict[str, object] = {}
        for c in self.structure.components:
            source = folder / PurePosixPath(c.source)
            if c.source not in unzipped:
                if not source.is_file():
                    raise EngineError(f"component {c.name!r}: FMU file {c.source} is missing "
                                      f"from the SSP ({source})")
                unzipped[c.source] = Path(extract(str(source),
                                                  self.workdir / f"fmu{len(unzipped)}"))
                interfaces[c.source] = sspmod.read_fmu_interface(unzipped[c.source])
            self.slaves.append(_Slave(c.name, unzipped[c.source], interfaces[c.source],
                                      logging_on, trace))
        self.by_name = {s.name: s for s in self.slaves}
        self._plan()
        for s in self.slaves:
            s.instantiate()

    def _plan(self):
        """Value table: one slot per (component, variable) read after a step (connected outputs
        and recorded variables); per component the vrs it reads and the inputs it sets."""
        reads: dict[str, list] = {s.name: [] for s in self.slaves}
        slot: dict[tuple, int] = {}

        def slot_of(component, variable):
            if component not in self.by_name:
                raise EngineError(f"no component {component!r} in system "
                                  f"{self.structure.name!r}")
            if variable not in self.by_name[component].vr:
                raise EngineError(f"component {component!r}: no variable {variable!r} in "
                                  f"{self.by_name[component].interface.path.name}")
            key = (component, variable)
            if key not in slot:
                slot[key] = len(slot)
                reads[component].append(variable)
            return slot[key]

        self.ports = {s.name: _Port() for s in self.slaves}
        for c in self.structure.connections:
            source = slot_of(c.start_component, c.start_connector)
            port = self.ports[c.end_component]
            port.vrs.append(self.by_name[c.end_component].vr[c.end_connector])
            port.names.append(c.end_connector)
            port.sources.append(source)
        self.record = [slot_of(c, v) for c, v in self.columns]
        self.reads = {name: ([self.by_name[name].vr[v] for v in variables], variables,
                             [slot[(name, v)] for v in variables])
                      for name, variables in reads.items()}
        self.values = np.zeros(len(slot))

    def read(self, s: _Slave):
        vrs, names, slots = self.reads[s.name]
        if vrs:
            self.values[slots] = s.get_real_vr(vrs, names)

    def write(self, s: _Slave):
        port = self.ports[s.name]
        if port.vrs:
            s.set_real_vr(port.vrs, [float(self.values[i]) for i in port.sources], port.names)

    def propagate(self):
        for s in self.slaves:
            self.read(s)
        for s in self.slaves:
            self.write(s)

    def initialize(self, start_time: float):
        for s, c in zip(self.slaves, self.structure.components):
            s.set_real(c.parameters, c.parameters.values(), " (the SSP's parameter values)")
            s.call(f"fmi2SetupExperiment(startTime={start_time!r})", s.fmu.setupExperiment,
                   None, start_time, None)
            s.call("fmi2EnterInitializationMode", s.fmu.enterInitializationMode)
        for _ in range(len(self.slaves)):
            self.propagate()
        for s, c in zip(self.slaves, self.structure.components):
            s.call(_exit_description(c, s), s.fmu.exitInitializationMode)
            s.initialized = True

    def run(self, start_ns: int, step_ns: int, n: int, algorithm: str) -> np.ndarray:
        if algorithm not in ALGORITHMS:
            raise EngineError(f"algorithm {algorithm!r}: one of {', '.join(ALGORITHMS)}")
        times = _times_ns(start_ns, step_ns, n) / 1e9
        rows = np.empty((n + 1, len(self.record)))
        t0 = time.perf_counter()
        self.initialize(float(times[0]))
        self.initialization_time = time.perf_counter() - t0
        for s in self.slaves:
            self.read(s)
        rows[0] = self.values[self.record]
        for s in self.slaves:
            self.write(s)
        for k in range(n):
            t, h = float(times[k]), float(times[k + 1] - times[k])
            if algorithm == "jacobi":
                for s in self.slaves:
                    self.step(s, t, h)
                self.propagate()
            else:
                for s in self.slaves:
                    self.write(s)
                    self.step(s, t, h)
                    self.read(s)
            rows[k + 1] = self.values[self.record]
        return rows

    @staticmethod
    def step(s: _Slave, t: float, h: float):
        s.call(f"fmi2DoStep(t = {t!r} s, h = {h!r} s)", s.fmu.doStep, t, h)

    def close(self):
        for s in self.slaves:
            s.free()
        shutil.rmtree(self.workdir, ignore_errors=True)


def run_fmpy(ssp_path, stop_time=None, step_size=None, outputs=None, algorithm="jacobi",
             check=False) -> Result:
    """Runs the SSP with the fmpy master (module docstring) in this process.

    stop_time and step_size default to the SSP's DefaultExperiment and its osp:FixedStepAlgorithm
    baseStepSize; outputs: {component: [variable, ...]} to record (default: every output
    connector of the .ssd). check=True runs preflight(engine="fmpy") first. A refused FMI call
    raises EngineError naming the component, the call and the FMU's message."""
    if check:
        preflight(ssp_path, engine="fmpy")
    with opened_ssp(ssp_path) as (structure, folder):
        start_ns, step_ns, n = _experiment(structure, stop_time, step_size)
        columns = _columns(structure, outputs)
        master = _Master(structure, folder, columns)
        try:
            t0 = time.perf_counter()
            rows = master.run(start_ns, step_ns, n, algorithm)
            wall = time.perf_counter() - t0
        finally:
            master.close()
    return _result_from("fmpy", algorithm, _times_ns(start_ns, step_ns, n), rows, columns,
                        step_ns / 1e9, wall, master.setup_time, master.initialization_time)


# -- libcosim, in a child process -----------------------------------------------------------

def _child_command(function: str, *args) -> list:
    """A command running vehicle.engines.<function>(*args) in a fresh Python (this one)."""
    code = (f"import sys; sys.path.insert(0, {str(FMU_SRC)!r}); "
            f"from vehicle.engines import {function}; {function}(*sys.argv[1:])")
    return [sys.executable, "-c", code, *map(str, args)]


def _describe_exit(returncode: int) -> str:
    if returncode < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-returncode).name}"
        return f"killed by signal {-returncode}"
    return f"exit status {returncode}"


def _tail(text: str, lines: int = 40) -> str:
    """The last lines of a child's output, without libcosim's debug chatter."""
    kept = [line for line in text.splitlines() if "[debug]" not in line and "[trace]" not in line]
    return "\n".join(kept[-lines:])


def run_libcosim(ssp_path, stop_time=None, step_size=None, outputs=None, check=True,
                 timeout=600.0, log_level="WARNING") -> Result:
    """Runs the SSP in libcosim (libcosimpy's CosimExecution.from_ssp_file) in a child process.

    libcosim takes the .ssp archive as it is (it unpacks it into a temporary folder) or a
    folder holding SystemStructure.ssd. step_size None: libcosim's own reading of the SSP's
    osp:FixedStepAlgorithm; given: the fixed-step execution of that size. Times go to libcosimpy
    in integer nanoseconds. check=True (the default) runs preflight first, so that a component
    that refuses initialization gives PreflightError instead of an engine abort. Any failure of
    the child raises EngineError with its exit and the end of its stderr."""
    ssp_path = Path(ssp_path).resolve()
    if check:
        preflight(ssp_path, engine="libcosim")
    structure = sspmod.read_ssd(ssp_path)
    start_ns, step_ns, n = _experiment(structure, stop_time, step_size)
    columns = _columns(structure, outputs)
    with tempfile.TemporaryDirectory(prefix="libcosim_run_") as work:
        request = Path(work) / "request.json"
        result_file = Path(work) / "result.npz"
        use_annotation = step_size is None and structure.step_size is not None
        request.write_text(json.dumps({
            "ssp": str(ssp_path), "step_ns": None if use_annotation else step_ns,
            "expected_step_ns": step_ns, "start_ns": start_ns, "steps": n,
            "columns": columns, "result": str(result_file), "log_level": log_level}))
        # libcosim unpacks the SSP and its FMUs under the temporary directory and leaves them
        # there when it aborts: give it one that is removed with this run's.
        scratch = Path(work) / "tmp"
        scratch.mkdir()
        env = {**os.environ, "TMPDIR": str(scratch)}
        try:
            proc = subprocess.run(_child_command("_libcosim_child", request), env=env,
                                  capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise EngineError(f"libcosim: the run of {ssp_path} took longer than {timeout} s; "
                              f"stderr:\n{_tail(exc.stderr or '')}") from None
        if proc.returncode != 0 or not result_file.is_file():
            what = _describe_exit(proc.returncode)
            if LIBCOSIM_ABORT in proc.stderr:
                what += " (libcosim aborted: an uncaught cosim::error, e.g. an fmi2Error during " \
                        "initialization)"
            raise EngineError(f"libcosim: the run of {ssp_path} failed, {what}; its "
                              f"output:\n{_indent(_tail(proc.stdout + proc.stderr))}")
        with np.load(result_file) as data:
            meta = json.loads(str(data["meta"]))
            time_ns, rows = data["time_ns"], data["rows"]
    if not np.array_equal(time_ns, _times_ns(start_ns, step_ns, n)):
        raise EngineError(f"libcosim: the communication points are not k * {step_ns} ns from "
                          f"{start_ns} ns (first {time_ns[:3]}, last {time_ns[-1]})")
    warnings = [line for line in (proc.stdout + proc.stderr).splitlines()
                if "[warning]" in line or "[error]" in line]
    return _result_from("libcosim", "jacobi", time_ns, rows, [tuple(c) for c in columns],
                        step_ns / 1e9, meta["wall_time"], meta["setup_time"],
                        meta["first_step_time"], meta["notes"] + warnings)


def _libcosim_child(request_path):
    """The child of run_libcosim: load, observe, step, write the .npz. Exit 2: the SSP could not
    be loaded; 3: a variable to record is unknown; 4: a step failed."""
    request = json.loads(Path(request_path).read_text())
    from libcosimpy import CosimLogging
    from libcosimpy._internal import get_last_error_message, libcosimc, wrap_function
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    CosimLogging.log_output_level(CosimLogging.CosimLogLevel[request["log_level"]])
    t0 = time.perf_counter()
    try:
        if request["step_ns"] is None:
            execution = CosimExecution.from_ssp_file(request["ssp"])
        else:
            execution = CosimExecution.from_ssp_file(request["ssp"],
                                                     step_size=request["step_ns"])
    except AssertionError:
        print(f"libcosim could not load {request['ssp']}: {get_last_error_message()}",
              file=sys.stderr)
        sys.exit(2)
    slaves = {info.name.decode(): info.index for info in execution.slave_infos()}
    references = {}
    for component, variable in request["columns"]:
        if component not in slaves:
            print(f"libcosim: no component {component!r} (it has {sorted(slaves)})",
                  file=sys.stderr)
            sys.exit(3)
        if component not in references:
            references[component] = {v.name.decode(): v.reference
                                     for v in execution.slave_variables(slaves[component])}
        if variable not in references[component]:
            print(f"libcosim: component {component!r} has no variable {variable!r}",
                  file=sys.stderr)
            sys.exit(3)
    n = request["steps"]
    observer = CosimObserver.create_time_series(buffer_size=n + 1)
    execution.add_observer(observer)
    for component, variable in request["columns"]:
        observer.start_time_series(slaves[component], references[component][variable],
                                   CosimVariableType.REAL)
    setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    ok = execution.step(1)  # libcosim initializes at the first step
    first = time.perf_counter() - t1
    ok = ok and (n == 1 or execution.step(n - 1))
    wall = time.perf_counter() - t1
    if not ok:
        print(f"libcosim: a step failed: {get_last_error_message()}", file=sys.stderr)
        sys.exit(4)
    # Samples straight from libcosimc: libcosimpy 0.0.6's time_series_real_samples counts the
    # entries whose step number is 0 as empty, which drops one sample when step 0 is asked for.
    get_samples = wrap_function(
        lib=libcosimc(), funcname="cosim_observer_slave_get_real_samples",
        argtypes=[ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32, ctypes.c_int64,
                  ctypes.c_size_t, ctypes.POINTER(ctypes.c_double),
                  ctypes.POINTER(ctypes.c_int64), ctypes.POINTER(ctypes.c_int64)],
        restype=ctypes.c_int64)
    rows = np.empty((n + 1, len(request["columns"])))
    time_ns = None
    for j, (component, variable) in enumerate(request["columns"]):
        values = (ctypes.c_double * (n + 1))()
        steps = (ctypes.c_int64 * (n + 1))()
        times = (ctypes.c_int64 * (n + 1))()
        count = get_samples(ctypes.cast(observer.ptr(), ctypes.c_void_p), slaves[component],
                            references[component][variable], 0, n + 1, values, steps, times)
        if count != n + 1 or list(steps) != list(range(n + 1)):
            print(f"libcosim: {count} samples of {component}.{variable} (steps "
                  f"{list(steps)[:3]}...), {n + 1} expected", file=sys.stderr)
            sys.exit(4)
        rows[:, j] = np.frombuffer(values, dtype=np.float64)
        time_ns = np.frombuffer(times, dtype=np.int64).copy()
    meta = {"setup_time": setup, "wall_time": wall, "first_step_time": first,
            "notes": [f"libcosim status: {execution.status()}"]}
    np.savez(request["result"], time_ns=time_ns if time_ns is not None else
             _times_ns(request["start_ns"], request["expected_step_ns"], n), rows=rows,
             meta=json.dumps(meta))
    sys.stdout.flush()
    del execution  # terminates and frees the FMUs, then the observer it held
    del observer


# -- preflight ------------------------------------------------------------------------------

@dataclass
class PreflightReport:
    """What preflight found: `problems` (each a complete sentence naming the component), the
    environment found, and each dry-run component's FMU log."""

    ssp: Path
    engine: str
    problems: list = field(default_factory=list)
    environment: list = field(default_factory=list)
    logs: dict = field(default_factory=dict)
    checked: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def message(self) -> str:
        head = (f"preflight of {self.ssp} for {self.engine}: "
                + (f"{len(self.problems)} problem(s), the engine was not started"
                   if self.problems else "ready"))
        lines = [head]
        lines += [f"- {_indent(p, '  ').lstrip()}" for p in self.problems]
        if self.checked:
            lines.append("checked: " + "; ".join(self.checked))
        if self.environment:
            lines.append("environment: " + ", ".join(self.environment))
        return "\n".join(lines)


_PROBE = r"""
import json, sys, platform
found = {"python": f"Python {platform.python_version()} ({sys.executable})"}
for name in ("numpy", "fmpy"):
    try:
        module = __import__(name)
        found[name] = getattr(module, "__version__", "?")
    except Exception as exc:
        found[name] = None
        found[name + "_error"] = f"{type(exc).__name__}: {exc}"
if sys.argv[1] == "libcosim":
    try:
        import ctypes, importlib.metadata as metadata
        import libcosimpy
        from libcosimpy._internal import libcosimc
        class Version(ctypes.Structure):
            _fields_ = [("major", ctypes.c_int), ("minor", ctypes.c_int), ("patch", ctypes.c_int)]
        function = libcosimc().cosim_libcosim_version
        function.restype, function.argtypes = Version, []
        v = function()
        found["libcosimpy"] = metadata.version("libcosimpy")
        found["libcosim"] = f"{v.major}.{v.minor}.{v.patch}"
    except Exception as exc:
        found["libcosimpy"] = None
        found["libcosimpy_error"] = f"{type(exc).__name__}: {exc}"
try:
    import fmpy
    found["platform"] = fmpy.platform
    found["extension"] = fmpy.sharedLibraryExtension
except Exception:
    pass
print(json.dumps(found))
"""


def _probe_environment(report: PreflightReport, engine: str, timeout: float) -> dict:
    proc = subprocess.run([sys.executable, "-c", _PROBE, engine], capture_output=True,
                          text=True, timeout=timeout)
    try:
        found = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        report.problems.append(f"environment: {sys.executable} could not be probed "
                               f"({_describe_exit(proc.returncode)}): {_tail(proc.stderr, 10)}")
        return {}
    report.environment.append(found["python"])
    for name, fix in (("numpy", f"{sys.executable} -m pip install numpy"),
                      ("fmpy", f"{sys.executable} -m pip install fmpy")):
        if found.get(name):
            report.environment.append(f"{name} {found[name]}")
        else:
            report.problems.append(f"environment: {name} is not importable "
                                   f"({found.get(name + '_error')}); fix: {fix}")
    if engine == "libcosim":
        if found.get("libcosimpy"):
            report.environment.append(f"libcosimpy {found['libcosimpy']} (libcosim "
                                      f"{found['libcosim']})")
        else:
            report.problems.append(
                f"environment: libcosimpy is not importable ({found.get('libcosimpy_error')}); "
                f"fix: {sys.executable} -m pip install libcosimpy (binary wheels only, "
                "e.g. manylinux x86_64)")
    if found.get("platform"):
        report.environment.append(f"platform {found['platform']}")
    return found


def _check_fmus(report: PreflightReport, structure, folder: Path, platform: str,
                extension: str) -> bool:
    """Each FMU present, with a binary for this platform. False if one is not."""
    good = True
    for c in structure.components:
        source = folder / PurePosixPath(c.source)
        where = f"component {c.name!r}"
        if not source.is_file():
            report.problems.append(f"{where}: FMU file {c.source} is missing from the SSP "
                                   f"(looked for {source})")
            good = False
            continue
        try:
            interface = sspmod.read_fmu_interface(source)
            with zipfile.ZipFile(source) as archive:
                names = archive.namelist()
        except (OSError, zipfile.BadZipFile, KeyError, ValueError) as exc:
            report.problems.append(f"{where}: {c.source} is not a readable FMU ({exc})")
            good = False
            continue
        binary = f"binaries/{platform}/{interface.model_identifier}{extension}"
        if binary not in names:
            platforms = sorted({n.split("/")[1] for n in names
                                if n.startswith("binaries/") and n.count("/") >= 2})
            report.problems.append(f"{where}: {c.source} has no binary for this platform "
                                   f"({binary}; it has: {', '.join(platforms) or 'none'})")
            good = False
    return good


def _run_children(commands: dict, timeout: float) -> dict:
    """Runs the commands (name -> argv) side by side; name -> (returncode, stdout, stderr)."""
    procs = {name: subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
             for name, argv in commands.items()}
    results = {}
    for name, proc in procs.items():
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            err += f"\n(timed out after {timeout} s)"
        results[name] = (proc.returncode, out, err)
    return results


def _dry_run_problem(label: str, returncode: int, stdout: str, stderr: str,
                     report: PreflightReport, component: str | None = None):
    """Reads a dry-run child's JSON lines; adds a problem unless it finished."""
    events = []
    for line in stdout.splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            events.append(json.loads(line))
    logs = [e["log"] for e in events if "log" in e]
    if component is not None:
        report.logs[component] = [f"[{cat or FMI_STATUS[min(st, 5)]}] {text}"
                                  for st, cat, text in logs]
    done = [e for e in events if "done" in e]
    if returncode == 0 and done and done[-1]["done"]:
        return
    failure = next((e["error"] for e in events if "error" in e), None)
    if failure is not None and component is not None:
        failure = failure.removeprefix(f"component {component!r}: ")
    if failure is None:
        calls = [e["call"] for e in events if "call" in e]
        last = calls[-1] if calls else "starting"
        logged = "\n".join(f"[{cat or FMI_STATUS[min(st, 5)]}] {text}" for st, cat, text in logs)
        failure = (f"the dry run's process died ({_describe_exit(returncode)}) during {last}; "
                   f"the FMU logged:\n{_indent(logged or '(nothing)')}")
        if stderr.strip():
            failure += f"\n  stderr:\n{_indent(_tail(stderr, 15))}"
    report.problems.append(f"{label}: {failure}")


def preflight(ssp_path, engine="libcosim", system_initialization=True, timeout=120.0,
              raise_on_failure=True) -> PreflightReport:
    """Checks everything a run of the SSP needs before an engine starts (module docstring).

    engine "libcosim" also checks libcosimpy. Raises PreflightError with every problem in one
    message (raise_on_failure=False: returns the report instead)."""
    ssp_path = Path(ssp_path).resolve()
    report = PreflightReport(ssp_path, engine)
    found = _probe_environment(report, engine, timeout)
    platform, extension = found.get("platform"), found.get("extension")
    if not ssp_path.exists():
        report.problems.append(f"SSP {ssp_path} does not exist")
    else:
        try:
            with opened_ssp(ssp_path) as (structure, folder):
                _check_system(report, structure, folder, platform, extension,
                              system_initialization, timeout)
        except (sspmod.SSPError, zipfile.BadZipFile, KeyError, OSError) as exc:
            report.problems.append(f"SSP {ssp_path}: cannot be read: {exc}")
    if report.problems and raise_on_failure:
        raise PreflightError(report)
    return report


def _check_system(report, structure, folder, platform, extension, system_initialization,
                  timeout):
    if platform is None:
        return
    if not _check_fmus(report, structure, folder, platform, extension):
        return
    report.checked.append(f"{len(structure.components)} FMU file(s) with {platform} binaries")
    try:
        sspmod.validate(_system_of(structure, folder))
    except sspmod.SSPError as exc:
        report.problems += [f"{p} (the .ssd against the FMU's modelDescription.xml)"
                            for p in exc.problems]
        return
    report.checked.append("connectors, units and parameter values against the FMUs")
    with tempfile.TemporaryDirectory(prefix="preflight_") as work:
        request = Path(work) / "request.json"
        request.write_text(json.dumps({"folder": str(folder), "work": work}))
        commands = {c.name: _child_command("_dry_run_child", request, c.name)
                    for c in structure.components}
        results = _run_children(commands, timeout)
        for c in structure.components:
            label = f"component {c.name!r} ({c.source}), dry run in fmpy"
            _dry_run_problem(label, *results[c.name], report, component=c.name)
        if report.problems:
            return
        report.checked.append("each component's dry run (instantiate, parameters, "
                              "initialization, terminate)")
        if system_initialization and structure.connections:
            results = _run_children(
                {"system": _child_command("_dry_run_child", request, "")}, timeout)
            _dry_run_problem(f"system {structure.name!r}: initialization with its "
                             "connections, dry run in fmpy", *results["system"], report)
            if not report.problems:
                report.checked.append("the system's initialization with its connections")


def _dry_run_child(request_path, component=""):
    """The child of preflight: one component ("": the whole system) instantiated with logging
    on, the SSP's parameter values set one by one (so that a refusal names the variable),
    initialized and terminated. Prints JSON lines: {"call"}, {"log"}, {"error"}, {"done"}."""
    request = json.loads(Path(request_path).read_text())

    def emit(event):
        print(json.dumps(event), flush=True)

    folder = Path(request["folder"])
    structure = sspmod.read_ssd(folder)
    master = None
    try:
        if component:
            structure = _only(structure, component)
        master = _Master(structure, folder, [], logging_on=True, trace=emit,
                         workdir=Path(tempfile.mkdtemp(dir=request["work"])))
        if component:
            (s,) = master.slaves
            (c,) = structure.components
            for name, value in c.parameters.items():
                s.call(f"fmi2SetReal({_with_unit(name, value, s)}) (the SSP's parameter value)",
                       s.fmu.setReal, [s.vr[name]], [value])
            s.call(f"fmi2SetupExperiment(startTime={structure.start_time!r})",
                   s.fmu.setupExperiment, None, structure.start_time, None)
            s.call("fmi2EnterInitializationMode", s.fmu.enterInitializationMode)
            s.call(_exit_description(c, s), s.fmu.exitInitializationMode)
            s.initialized = True
            s.call("fmi2Terminate", s.fmu.terminate)
            s.initialized = False
        else:
            master.initialize(structure.start_time)
        emit({"done": True})
    except EngineError as exc:
        emit({"error": str(exc)})
        emit({"done": False})
    finally:
        if master is not None:
            master.close()


def _exit_description(c, s: _Slave) -> str:
    """fmi2ExitInitializationMode, with the SSP's parameter values it starts from."""
    if not c.parameters:
        return "fmi2ExitInitializationMode"
    values = ", ".join(_with_unit(k, v, s) for k, v in c.parameters.items())
    return f"fmi2ExitInitializationMode (with the SSP's parameter values {values})"


def _with_unit(name: str, value: float, s: _Slave) -> str:
    variable = s.interface.variables.get(name)
    unit = variable.unit if variable is not None else None
    return f"{name} = {value!r}" + (f" {unit}" if unit and unit != "1" else "")


def _only(structure, name):
    """The structure with one component and no connections (its inputs at their start)."""
    (component,) = [c for c in structure.components if c.name == name]
    return sspmod.SystemStructure(structure.name, structure.description, [component], [],
                                  structure.units, structure.start_time, structure.stop_time,
                                  structure.step_size)
