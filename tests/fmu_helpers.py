"""Helpers for tests/test_fmu.py: drive the built FMUs with fmpy's FMU2Slave, capture log messages.

Everything here goes through the FMI 2.0 C API of the FMU (fmpy loads binaries/linux64/<id>.so,
the project's shim in front of pythonfmu's binary), as any host would.
"""

from __future__ import annotations

import ctypes
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import calloc, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

FMI2_ERROR = 3


@dataclass
class Fmu:
    """A built FMU: the .fmu file, its unzipped folder and its model description."""

    path: Path
    dir: Path
    md: object = field(repr=False)

    @property
    def name(self):
        return self.md.modelName

    @property
    def id(self):
        return self.md.coSimulation.modelIdentifier

    @property
    def guid(self):
        return self.md.guid

    @property
    def vr(self):
        return {v.name: v.valueReference for v in self.md.modelVariables}

    @property
    def outputs(self):
        return [v.name for v in self.md.modelVariables if v.causality == "output"]

    @property
    def output_vrs(self):
        return [v.valueReference for v in self.md.modelVariables if v.causality == "output"]

    def start(self, name):
        """The start value of a variable, as a float."""
        (var,) = [v for v in self.md.modelVariables if v.name == name]
        return float(var.start)

    def variables(self, prefix="", suffix="", causality=None):
        return [v for v in self.md.modelVariables if v.name.startswith(prefix)
                and v.name.endswith(suffix) and (causality is None or v.causality == causality)]


def unpack(fmu_file: Path, folder: Path) -> Fmu:
    """Unzip an FMU (once) and read its model description."""
    fmu_file, folder = Path(fmu_file), Path(folder)
    with zipfile.ZipFile(fmu_file) as archive:
        archive.extractall(folder)
    return Fmu(fmu_file, folder, read_model_description(str(folder)))


# The FMI logger is variadic (printf-like); a ctypes callback is not. fmpy's remedy,
# fmpy.logging.addLoggerProxy, formats in C but forwards to ONE process-wide Python callback
# (a static in logging.so: the last one registered, for every callback structure proxied so
# far, fmpy's default callbacks included), which dangles once that callback is freed: a later
# test in the same process that logs through fmpy's defaults then crashes. So no proxy here.
# The FMU's shim calls the host's logger as logger(env, instance, status, category, "%s",
# text); on x86-64 (and AArch64) Linux the first variadic pointer argument is passed where a
# sixth fixed one would be, so a six-argument callback receives the text.
_LoggerWithTextTYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                                       ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p)


class Logger:
    """fmi2CallbackFunctions whose logger keeps every message: (instance, status, category, text)."""

    def __init__(self):
        self.messages = []
        self._thunk = _LoggerWithTextTYPE(self._log)  # kept alive with this object
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = ctypes.cast(self._thunk, fmi2CallbackLoggerTYPE)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    def _log(self, env, instance, status, category, message, text):
        message = text if message == b"%s" else message  # any other format: taken as text
        self.messages.append((instance.decode() if instance else "", status,
                              category.decode() if category else "",
                              message.decode("utf-8", "replace") if message else ""))

    def errors(self):
        return [text for _, status, _, text in self.messages if status >= FMI2_ERROR]

    def clear(self):
        self.messages.clear()


def instantiate(fmu: Fmu, name="inst", logger: Logger | None = None) -> FMU2Slave:
    slave = FMU2Slave(guid=fmu.guid, unzipDirectory=str(fmu.dir), modelIdentifier=fmu.id,
                      instanceName=name)
    slave.instantiate(callbacks=logger.callbacks if logger else None)
    slave._test_logger = logger  # keep the callbacks alive as long as the instance
    return slave


def initialize(slave: FMU2Slave, fmu: Fmu, start_values=None, start_time=0.0):
    slave.setupExperiment(startTime=start_time)
    vr = fmu.vr
    for name, value in (start_values or {}).items():
        slave.setReal([vr[name]], [float(value)])
    slave.enterInitializationMode()
    slave.exitInitializationMode()


def outputs(slave: FMU2Slave, fmu: Fmu) -> np.ndarray:
    return np.array(slave.getReal(fmu.output_vrs))


def run(slave: FMU2Slave, fmu: Fmu, h: float, n: int, road=None, k0: int = 0) -> np.ndarray:
    """n steps of size h from communication point k0*h; rows: outputs at k0*h ... (k0+n)*h.

    Communication points are k*h (no accumulated rounding, as fmpy does). `road(k)` gives the
    road height held over the step from k*h (None: leave road.z alone).
    """
    vr_road = fmu.vr["road.z"]
    rows = [outputs(slave, fmu)]
    for k in range(k0, k0 + n):
        if road is not None:
            slave.setReal([vr_road], [road(k)])
        t, t_next = k * h, (k + 1) * h
        slave.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
        rows.append(outputs(slave, fmu))
    return np.array(rows)


def simulate_alone(fmu: Fmu, h: float, n: int, road=None, start_values=None, name="alone"):
    """A fresh instance: initialize, run, terminate, free. Returns the output rows."""
    slave = instantiate(fmu, name)
    try:
        initialize(slave, fmu, start_values)
        rows = run(slave, fmu, h, n, road)
        slave.terminate()
    finally:
        slave.freeInstance()
    return rows


def road_step(k_step: int, height: float):
    """Piecewise-constant road: 0 before step index k_step, `height` from it on."""
    return lambda k: height if k >= k_step else 0.0
