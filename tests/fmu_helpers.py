"""Helpers for tests/test_fmu.py: drive the built FMUs with fmpy's FMU2Slave, capture log messages.

Everything here goes through the FMI 2.0 C API of the FMU (fmpy loads binaries/linux64/<id>.so,
the project's shim in front of pythonfmu's binary), as any host would.
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import subprocess
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import calloc, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

FMI2_ERROR = 3
VDMCHECK = Path(__file__).resolve().parents[1] / "tools" / "vdmcheck.sh"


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


HOT_SWITCH = "SUSPENSION_FMU_HOT"  # 0 at fmi2Instantiate: the Python FMU steps in Python only


def instantiate(fmu: Fmu, name="inst", logger: Logger | None = None,
                python_only=False, logging_on=False) -> FMU2Slave:
    """An instance; `python_only`: of a Python FMU without its hot path (native/python_hot.c),
    the reference the compiled model side is tested against."""
    slave = FMU2Slave(guid=fmu.guid, unzipDirectory=str(fmu.dir), modelIdentifier=fmu.id,
                      instanceName=name)
    before = os.environ.get(HOT_SWITCH)
    if python_only:
        os.environ[HOT_SWITCH] = "0"
    try:
        slave.instantiate(callbacks=logger.callbacks if logger else None, loggingOn=logging_on)
    finally:
        if python_only:
            if before is None:
                del os.environ[HOT_SWITCH]
            else:
                os.environ[HOT_SWITCH] = before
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


def drive(slave: FMU2Slave, fmu: Fmu, h: float, n: int, inputs, k0: int = 0) -> np.ndarray:
    """As `run`, but before the step from k*h every input of `inputs(k)` (a dict: FMU input name
    -> value) is set, in one fmi2SetReal call in the dict's order."""
    vr = fmu.vr
    rows = [outputs(slave, fmu)]
    for k in range(k0, k0 + n):
        values = inputs(k)
        slave.setReal([vr[name] for name in values], [float(v) for v in values.values()])
        t, t_next = k * h, (k + 1) * h
        slave.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
        rows.append(outputs(slave, fmu))
    return np.array(rows)


def drive_alone(fmu: Fmu, h: float, n: int, inputs, name="alone") -> np.ndarray:
    """`simulate_alone` with `drive`: a fresh instance started at `inputs(0)`, driven n steps."""
    slave = instantiate(fmu, name)
    try:
        initialize(slave, fmu, inputs(0))
        rows = drive(slave, fmu, h, n, inputs)
        slave.terminate()
    finally:
        slave.freeInstance()
    return rows


def steered(fmu: Fmu) -> bool:
    return "steering.rack" in fmu.vr


def chassis_motion(fmu: Fmu, h: float = 1e-3, rack_amplitude: float = 0.03):
    """The full interface in motion: inputs(k) -> {FMU input name: value} for the step from k*h.

    The chassis drives at 15 m/s on a left turn (yaw rate 0.5 rad/s, centripetal 7.5 m/s2)
    while it rolls, pitches and heaves at 2 Hz about the ride height (chassis.pos.z start); the
    road has a 30 mm cosine bump from 0.15 s to 0.25 s; the wheel spins up from 50 rad/s; the
    tyre gives a longitudinal and an oscillating lateral force, and a small wheel load acts on
    top; a steered corner's rack sweeps +-rack_amplitude at 1.5 Hz. Every value comes with its
    rates (road.dz, spin_acc, vel, acc, angvel, angacc, rack_v, rack_a), consistent within the
    step's hold.
    """
    ride = fmu.start("chassis.pos.z")
    rack = steered(fmu)
    w, wr = 2 * math.pi * 2.0, 2 * math.pi * 1.5

    def inputs(k):
        t = k * h
        s, c = math.sin(w * t), math.cos(w * t)
        bump = dz = 0.0
        if 0.15 <= t < 0.25:
            phase = 2 * math.pi * (t - 0.15) / 0.1
            bump = 0.015 * (1 - math.cos(phase))
            dz = 0.015 * 2 * math.pi / 0.1 * math.sin(phase)
        values = {
            "road.z": bump, "road.dz": dz, "wheel.spin": 50.0 + 20.0 * t, "wheel.spin_acc": 20.0,
            "chassis.pos.x": 15.0 * t, "chassis.pos.y": 0.5 * 7.5 * t * t,
            "chassis.pos.z": ride + 0.005 * s,
            "chassis.roll": 0.03 * s, "chassis.pitch": 0.01 * s, "chassis.yaw": 0.5 * t,
            "chassis.vel.x": 15.0, "chassis.vel.y": 0.0, "chassis.vel.z": 0.005 * w * c,
            "chassis.acc.x": 0.5, "chassis.acc.y": 7.5, "chassis.acc.z": -0.005 * w * w * s,
            "chassis.angvel.x": 0.03 * w * c, "chassis.angvel.y": 0.01 * w * c,
            "chassis.angvel.z": 0.5,
            "chassis.angacc.x": -0.03 * w * w * s, "chassis.angacc.y": -0.01 * w * w * s,
            "chassis.angacc.z": 0.0,
            "tyre.Fx": 300.0, "tyre.Fy": -2000.0 * math.sin(wr * t),
            "wheel_load.force.x": 50.0, "wheel_load.force.y": 80.0 * c, "wheel_load.force.z": -40.0,
            "wheel_load.moment.x": 5.0 * s, "wheel_load.moment.y": -30.0,
            "wheel_load.moment.z": 8.0 * c,
        }
        if rack:
            a = rack_amplitude
            values.update({"steering.rack": a * math.sin(wr * t),
                           "steering.rack_v": a * wr * math.cos(wr * t),
                           "steering.rack_a": -a * wr * wr * math.sin(wr * t)})
        return values

    return inputs


# Start values that the FMU holds with their rates over a whole run (it continues every input
# with its rates when the master sets nothing): a chassis turning at a constant rate while its
# roll and pitch rates grow, a rising road, a wheel spinning up, a tyre force, a wheel load and
# (steered corners) a rack moving.
HELD_MOTION = {"road.dz": 0.02, "wheel.spin": 40.0, "wheel.spin_acc": 10.0, "chassis.roll": 0.01,
               "chassis.vel.x": 12.0, "chassis.acc.y": 4.0, "chassis.angvel.x": 0.1,
               "chassis.angvel.z": 0.4, "chassis.angacc.y": 0.5, "tyre.Fy": 800.0,
               "wheel_load.moment.y": -20.0}
HELD_RACK = {"steering.rack_v": 0.05, "steering.rack_a": -0.2}


def held_motion(fmu: Fmu) -> dict:
    return {**HELD_MOTION, **(HELD_RACK if steered(fmu) else {})}


# A left corner's motion mirrored in the vehicle's XZ plane (y -> -y): polar vectors (positions,
# velocities, accelerations, forces) change the sign of their Y component, axial vectors and
# angles about axes (roll, yaw, angular velocity and acceleration, moments) that of X and Z. The
# rack is not mirrored (one rack drives both corners of an axle; +u moves both rack ends to +Y):
# the mirror image of the left corner's rack motion u is -u on the right.
MIRROR_INPUT_SIGNS = {name: -1.0 for name in (
    "chassis.pos.y", "chassis.roll", "chassis.yaw", "chassis.vel.y", "chassis.acc.y",
    "chassis.angvel.x", "chassis.angvel.z", "chassis.angacc.x", "chassis.angacc.z",
    "steering.rack", "steering.rack_v", "steering.rack_a", "tyre.Fy",
    "wheel_load.force.y", "wheel_load.moment.x", "wheel_load.moment.z")}


def mirror_inputs(values: dict) -> dict:
    return {name: MIRROR_INPUT_SIGNS.get(name, 1.0) * v for name, v in values.items()}


def mirror_output_sign(name: str) -> float:
    """The sign that takes a left corner's output to its mirrored right corner's."""
    if name.endswith(".force.y"):  # joint and chassis forces: polar, chassis axes
        return -1.0
    if name.endswith((".moment.x", ".moment.z")):  # moments: axial
        return -1.0
    if name in ("wheel_centre.y", "wheel.pos.y", "wheel.vel.y", "tyre.contact.y"):
        return -1.0
    if name in ("wheel.angvel.x", "wheel.angvel.z", "wheel.axis.x", "wheel.axis.z"):  # axial
        return -1.0
    if name.startswith("wheel.rotation."):  # R' = M R M, M = diag(1, -1, 1)
        return -1.0 if name[-2:].count("y") == 1 else 1.0
    if name == "steering.rack_force":  # along the rack axis, +Y on both sides
        return -1.0
    return 1.0


def vdmcheck(*fmu_files):
    """tools/vdmcheck.sh (VDMCheck2, the second FMI checker CI runs) on the files: its output;
    skips the test when the tool cannot be fetched or run here (exit status 2)."""
    import pytest

    if not all(shutil.which(tool) for tool in ("bash", "java", "mvn", "unzip")):
        pytest.skip("VDMCheck2 needs bash, java, mvn and unzip")
    proc = subprocess.run(["bash", str(VDMCHECK), *map(str, fmu_files)], capture_output=True,
                          text=True, timeout=600)
    if proc.returncode == 2:
        pytest.skip(f"VDMCheck2 could not be fetched or run: {proc.stderr.strip()[-500:]}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout
