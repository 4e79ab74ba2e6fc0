"""Helpers for tests/test_native_fmu.py: each model's Python FMU and native FMU (build_fmu.py
--runtime native) built side by side, a recorder of FMI calls, and the fault scenarios both are
driven through.

A scenario is a function of a `Recorder`: it makes FMI calls by variable name (value references
differ between the two FMUs) and records, per call, the status returned and every message
logged during it; the test runs it on both FMUs and compares the records. Numbers read back
(`Recorder.values`) are kept apart and compared to round-off, per unit.
"""

from __future__ import annotations

import ctypes
import math
import multiprocessing
import re
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy.fmi1 import FMICallException

from fmu_helpers import Fmu, Logger, instantiate, unpack

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"

#: pair name -> (model file stem, mirrored); longest build first (two build at a time)
PAIRS = {"hmmwv_front_right": ("hmmwv_front", True), "hmmwv_front": ("hmmwv_front", False),
         "double_wishbone": ("double_wishbone", False), "hmmwv_rear": ("hmmwv_rear", False),
         "swing_arm": ("swing_arm", False)}
AGREE = 1e-12  # of the peak of the output's unit


@dataclass
class Pair:
    """The Python FMU and the native FMU of one model (or of its mirror image)."""

    name: str
    model: str  # the model file's stem
    mirrored: bool
    python: Fmu
    native: Fmu

    def __iter__(self):
        return iter((self.python, self.native))


def _build(model, mirrored, dist):
    """Both FMUs of a model from one solution of its kinematic tables (in a worker process),
    taken from the vehicle build's table cache when it holds them (./run vehicle fills it with
    the HMMWV corners' before CI's tests; keyed by the model's content)."""
    from suspension.model import load_model, mirror
    from suspension_fmu.build import build_fmu
    from vehicle.build import corner_nodes

    path = MODELS / f"{model}.toml"
    data = load_model(path)
    if mirrored:
        data = mirror(data, name=f"{data.name}_right")
    quiet = lambda *_: None  # noqa: E731
    nodes = corner_nodes(data, ROOT / "dist" / "vehicle" / ".tables", progress=quiet)
    python = build_fmu(path, dist, progress=quiet, mirrored=mirrored, nodes=nodes)
    native = build_fmu(path, dist, progress=quiet, mirrored=mirrored, nodes=nodes, runtime="native")
    return str(python), str(native)


def build_pairs(folder: Path, names=tuple(PAIRS)) -> dict[str, Pair]:
    """Every pair built into `folder` (two builds at a time, in spawned processes: nothing of
    this process's loaded FMUs is forked) and unzipped once (an unzipped FMU is never written
    again: a library still mapped would change under the process)."""
    jobs = [(name, *PAIRS[name]) for name in PAIRS if name in names]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=context) as pool:
        futures = {name: pool.submit(_build, model, mirrored, str(folder / "dist"))
                   for name, model, mirrored in jobs}
        built = {name: future.result() for name, future in futures.items()}
    pairs = {}
    for name, model, mirrored in jobs:
        python, native = built[name]
        pairs[name] = Pair(name, model, mirrored, unpack(python, folder / "python" / name),
                           unpack(native, folder / "native" / name))
    return pairs


# -- units ----------------------------------------------------------------------------------------

def unit_of(fmu: Fmu, name: str) -> str:
    (var,) = [v for v in fmu.md.modelVariables if v.name == name]
    if var.unit:
        return var.unit
    return var.declaredType.unit if var.declaredType is not None and var.declaredType.unit else "1"


def floors(fmu: Fmu) -> dict:
    """case_checks.unit_floors from the FMU's own variables: the travel range (initial.travel's
    range is the model's), the speed of a fall through it, gravity, 1 rad; and for the angular
    rates, which unit_floors leaves out, 1 rad per the time of that fall (sqrt(reach / g)) and
    per its square: a wheel that does not spin turns with the travel only, its angular
    velocity is the travel rate over a lever, and round-off at rest."""
    (travel,) = fmu.variables("initial.travel")
    reach = float(travel.max) - float(travel.min)
    g = fmu.start("gravity")
    return {"m": reach, "m/s": (g * reach) ** 0.5, "m/s2": g, "rad": 1.0, "1": 1.0,
            "rad/s": (g / reach) ** 0.5, "rad/s2": g / reach}


def disagreement(fmu: Fmu, names, reference, other):
    """(worst error / scale, name, error, scale) of two row sets of the variables `names`: each
    column judged against the largest peak among the columns of its unit, or the model's scale
    of that unit if larger (as tests/test_kernel.py judges the compiled step)."""
    reference, other = np.atleast_2d(np.asarray(reference, float)), np.atleast_2d(np.asarray(other, float))
    assert reference.shape == other.shape, (reference.shape, other.shape)
    units = [unit_of(fmu, n) for n in names]
    largest = dict(floors(fmu))
    for unit, p in zip(units, np.max(np.abs(reference), axis=0)):
        largest[unit] = max(largest.get(unit, 0.0), float(p))
    scale = np.array([largest[u] for u in units])
    error = np.max(np.abs(other - reference), axis=0)
    ratio = error / np.maximum(scale, 1e-300)
    worst = int(np.argmax(ratio))
    return float(ratio[worst]), names[worst], float(error[worst]), float(scale[worst])


# -- recording FMI calls --------------------------------------------------------------------------

_POINTER = re.compile(r"0x[0-9a-f]+")


def normalised(text: str) -> str:
    """A message without the addresses it names (FMU states are pointers)."""
    return _POINTER.sub("0x?", text)


#: What the Python FMU logs (logAll) about the path an instance steps on (native/python_hot.c):
#: not part of any call's answer, so left out of the record.
HOT_ON = "the compiled corner (corner_fmu.c) steps this instance"
HOT_OFF = "this instance steps in Python (SUSPENSION_FMU_HOT=0)"


class Recorder:
    """One instance of an FMU and the record of the calls made on it: (call, status, messages
    [(status, category, text)]), and the numbers read back (label, names, values)."""

    def __init__(self, fmu: Fmu, name="instance", logging_on=True, python_only=False):
        self.fmu = fmu
        self.logger = Logger()
        self.slave = instantiate(fmu, name, self.logger, python_only=python_only)
        if logging_on:  # every message, fmi2OK ones too (the shim filters them otherwise)
            self.slave.setDebugLogging(True, [])
        self.logger.clear()
        self.calls: list = []
        self.numbers: list = []

    def call(self, what, *args):
        """slave.<what>(*args): its result, None if it failed; the status and log recorded."""
        self.logger.clear()
        try:
            result, status = getattr(self.slave, what)(*args), 0
        except FMICallException as exc:
            result, status = None, exc.status
        self.calls.append((what, status, [(s, c, normalised(t)) for _, s, c, t in self.logger.messages
                                          if not t.startswith((HOT_ON, HOT_OFF))]))
        return result

    @property
    def status(self):
        """The status of the last call."""
        return self.calls[-1][1]

    def set(self, values: dict):
        """One fmi2SetReal of every name -> value, in the dict's order."""
        vr = self.fmu.vr
        return self.call("setReal", [vr[n] for n in values], [float(v) for v in values.values()])

    def get(self, names):
        return self.call("getReal", [self.fmu.vr[n] for n in names])

    def values(self, label, names=None):
        """Read `names` (default: every output) and keep them for the comparison."""
        names = list(names or self.fmu.outputs)
        got = self.get(names)
        self.numbers.append((label, names, None if got is None else list(got)))
        return got

    def setup(self, stop=None, start=0.0):
        return self.call("setupExperiment", None, start, stop)

    def enter(self):
        return self.call("enterInitializationMode")

    def exit(self):
        return self.call("exitInitializationMode")

    def init(self, values=None, stop=None):
        self.setup(stop)
        if values:
            self.set(values)
        self.enter()
        self.exit()

    def step(self, t, h):
        return self.call("doStep", t, h)

    def steps(self, n, h=1e-3, k0=0, inputs=None, every=None):
        """n steps of h from k0*h (communication points k*h); `inputs(k)` set before each;
        every `every` steps the outputs kept. Stops at the first refused call."""
        for k in range(k0, k0 + n):
            if inputs is not None:
                self.set(inputs(k))
                if self.status:
                    return k
            t, t_next = k * h, (k + 1) * h
            self.step(t, t_next - t)
            if self.status:
                return k
            if every and (k - k0) % every == every - 1:
                self.values(f"step {k}")
        return k0 + n

    def free(self):
        self.slave.freeInstance()

    def raw_status(self, function, kind, value):
        """A status call straight through ctypes (fmpy has no wrapper for them)."""
        self.logger.clear()
        status = getattr(self.slave.dll, function)(self.slave.component, kind, ctypes.byref(value))
        self.calls.append((f"{function}({kind})", status,
                           [(s, c, normalised(t)) for _, s, c, t in self.logger.messages]))
        return status


def play(fmu: Fmu, scenario, name="instance", python_only=False) -> Recorder:
    recorder = Recorder(fmu, name, python_only=python_only)
    try:
        scenario(recorder)
    finally:
        recorder.free()
    return recorder


# -- the scenarios --------------------------------------------------------------------------------

def steered(fmu):
    return "steering.rack" in fmu.vr


def variable(fmu, name):
    (var,) = [v for v in fmu.md.modelVariables if v.name == name]
    return var


def free_length(fmu):
    return fmu.variables(suffix=".free_length")[0]


def out_of_range(r):
    """Below and above the range of parameters and inputs, before and after initialization."""
    fmu = r.fmu
    r.setup()
    for name, value in (("tyre.stiffness", -1.0), ("solver.max_step", 0.0), ("gravity", 1e9),
                        ("road.z", 2e4), ("road.dz", -101.0), ("chassis.pitch", 2.0),
                        ("initial.travel", 1.0), ("initial.equilibrium", 2.0),
                        (free_length(fmu).name, 1e-3)):
        r.set({name: value})
    r.values("start values", ["tyre.stiffness", "gravity", "road.z", "initial.travel"])
    r.enter()
    r.exit()
    for name, value in (("tyre.damping", -1.0), ("road.z", -2e4), ("wheel.spin", 1001.0),
                        ("chassis.roll", -4.0)):
        r.set({name: value})
    r.steps(5)
    r.values("after")


def not_finite(r):
    """NaN and infinities, alone and beside good values (all or nothing)."""
    r.setup()
    for value in (math.nan, math.inf, -math.inf):
        r.set({"road.z": value})
        r.set({"tyre.stiffness": value})
    r.set({"road.z": 0.01, "wheel.spin": math.nan})
    r.values("none set", ["road.z", "wheel.spin"])
    r.enter()
    r.exit()
    r.set({"road.dz": 0.1, "chassis.vel.x": math.inf})
    r.set({"damper.bump" if "damper.bump" in r.fmu.vr else "tyre.damping": math.nan})
    r.steps(5)
    r.values("after")


def set_an_output(r):
    r.setup()
    r.set({"travel": 0.0})
    r.set({"road.z": 0.01, "tyre.force.z": 1.0})
    r.enter()
    r.exit()
    r.set({"wheel_centre.z": 0.0})
    r.values("after", ["road.z"])


def fixed_after_init(r):
    """Fixed parameters: before initialization yes, after it no, after fmi2Reset yes again;
    tunables at any time."""
    r.setup()
    r.set({"initial.equilibrium": 0.0, "initial.travel": 0.01, "solver.max_step": 5e-4})
    r.enter()
    r.set({"gravity": 9.0})  # still allowed in initialization mode
    r.exit()
    for name, value in (("initial.travel", 0.0), ("gravity", 9.81), ("solver.max_step", 1e-3),
                        ("tyre.external", 1.0), ("initial.equilibrium", 1.0)):
        r.set({name: value})
    r.set({"road.z": 0.01, "gravity": 9.81})  # one fixed among others: nothing set
    r.set({"tyre.damping": 100.0})
    r.steps(5)
    r.values("after", ["road.z", "gravity", "tyre.damping", "travel", "tyre.force.z"])
    r.call("reset")
    r.set({"initial.travel": 0.0, "gravity": 9.81})
    r.init()
    r.steps(3)
    r.values("after reset")


def reach_before_and_after_init(r):
    """A road above what the wheel reaches: refused before initialization (from the build's
    static deflection), after it (from the instance's), on a level and on a tilted chassis;
    an external tyre takes any road; a multi-value call names every value."""
    r.setup()
    r.set({"road.z": 10.0})
    r.set({"road.z": 0.4, "road.dz": 1.0})
    r.set({"chassis.roll": 0.3, "chassis.pitch": -0.2, "road.z": 0.6})
    r.set({"chassis.pos.z": 0.0})
    r.set({"tyre.external": 1.0, "road.z": 3.0})  # taken: the tyre is someone else's
    r.set({"tyre.external": 0.0})  # the road is then too high
    r.set({"tyre.external": 0.0, "road.z": 0.0})
    r.set({"chassis.roll": 0.05, "chassis.pitch": -0.03})
    r.enter()
    r.values("init mode")
    r.exit()
    r.set({"chassis.roll": 0.1, "chassis.pitch": 0.1})
    for z in (0.1, 0.15, 0.2, 0.25, 0.3, 0.5, 10.0):
        r.set({"road.z": z})
    if steered(r.fmu):
        r.set({"steering.rack": 0.8 * float(variable(r.fmu, "steering.rack").max)})
        for z in (0.1, 0.15, 0.2, 0.25, 0.3):
            r.set({"road.z": z})
    r.set({"chassis.roll": 0.0, "chassis.pitch": 0.0, "chassis.pos.z": -1.0})
    r.steps(3)
    r.values("after")


def rack_beyond_range(r):
    """The rack beyond the tables' range: refused as a value, and when a step's rack speed
    carries it there (steered corners)."""
    top = float(variable(r.fmu, "steering.rack").max)
    r.setup()
    r.set({"steering.rack": top + 0.01})
    r.set({"steering.rack": -top - 0.01, "road.z": 0.01})
    r.set({"steering.rack": top - 0.001, "steering.rack_v": 1.0})
    r.enter()
    r.exit()
    r.set({"steering.rack": top + 1e-4})
    r.values("before", ["steering.rack", "steering.rack_force", "travel"])
    k = r.steps(5)  # refused in the second
    r.values("refused", ["steering.rack", "steering.rack_force", "travel"])
    r.set({"steering.rack": -top + 1e-3, "steering.rack_v": -0.5, "steering.rack_a": -50.0})
    r.steps(10, k0=k)
    r.values("after")


def step_faults(r):
    """Steps the FMU refuses: past the stop time, from the wrong time, not positive, not finite,
    needing too many internal steps; each leaves the FMU where it was."""
    r.init(stop=0.05)
    r.steps(10)
    r.step(0.01, 0.05)  # past the stop time
    r.step(0.01, 0.04 + 1e-6)
    r.step(0.02, 1e-3)  # from the wrong time
    r.step(0.0, 1e-3)
    r.step(0.01 + 1e-12, 1e-3)  # within the tolerance: taken
    r.step(0.011, 0.0)
    r.step(0.011, -1e-3)
    r.step(0.011, math.nan)
    r.step(math.inf, 1e-3)
    r.step(0.011, math.inf)
    r.values("after", ["travel", "tyre.force.z"])
    r.call("reset")
    r.init({"solver.max_step": 1e-6})
    r.step(0.0, 0.2)  # 200000 internal steps
    r.step(0.0, 0.1)  # exactly the bound
    r.step(0.1, 0.1 + 1e-6)
    r.values("after max_step")


def travel_beyond_reach(r):
    """A big road step (the highest road the FMU takes, rising at its fastest): the travel
    leaves the tables during a step; the FMU keeps its state and takes a smaller road after."""
    r.init()
    r.steps(3)
    lo, hi = 0.0, 1.0
    for _ in range(30):  # the highest road the FMU takes, to 1 um
        mid = 0.5 * (lo + hi)
        r.set({"road.z": mid})
        lo, hi = (mid, hi) if r.status == 0 else (lo, mid)
    r.calls.clear()  # the search depends on rounding near the limit: not compared
    r.set({"road.z": lo - 1e-4, "road.dz": 100.0})
    r.values("before")
    k = r.steps(200, k0=3)
    r.values(f"stopped at {k}")
    r.set({"road.z": 0.0, "road.dz": 0.0})
    r.steps(3, k0=k)
    r.values("after")


def no_equilibrium(r):
    """Starts in static equilibrium that have none: the chassis far above the road, or
    accelerating down (or the wheel pushed) harder than the springs hold; then one that has."""
    cases = ({"chassis.pos.z": 5.0}, {"chassis.acc.z": -1000.0}, {"chassis.acc.z": 1000.0},
             {"wheel_load.force.z": 2e5}, {"wheel_load.force.z": -2e5}, {"gravity": 100.0})
    for values in cases:
        r.setup()
        r.set(values)
        r.enter()
        r.values("init mode", ["travel", "tyre.force.z", "wheel_centre.z"])
        r.exit()
        r.exit()
        r.call("reset")
    r.init({"chassis.pos.z": r.fmu.start("chassis.pos.z") + 0.01})
    r.steps(3)
    r.values("after")


def wheel_lifts_off(r):
    """The spring's free length so short that the wheel lifts off at design travel: the static
    tyre load is not positive, initialization fails; fixed, it succeeds."""
    spring = free_length(r.fmu)
    r.setup()
    r.set({spring.name: float(spring.min)})
    r.enter()
    r.values("init mode", ["travel", "tyre.force.z"])
    r.exit()
    r.set({spring.name: 0.5 * (float(spring.min) + float(spring.start))})
    r.exit()
    r.set({spring.name: float(spring.start)})
    r.exit()
    r.steps(3)
    r.values("after")


def reset_and_reuse(r):
    """Run, fmi2Reset, run again with other fixed and tunable values, reset again, run with
    the start values."""
    r.init({"road.z": 0.01, "road.dz": 0.05})
    r.steps(20, every=10)
    r.call("terminate")
    r.step(0.02, 1e-3)
    r.call("reset")
    r.values("reset", ["road.z"])  # not allowed in Instantiated
    spring = free_length(r.fmu)
    r.init({"gravity": 9.0, "initial.equilibrium": 0.0, "initial.travel": 0.01,
            "solver.max_step": 2.5e-4, spring.name: 1.01 * float(spring.start),
            "tyre.stiffness": 0.9 * r.fmu.start("tyre.stiffness")})
    r.steps(20, every=10)
    r.call("reset")
    r.init()
    r.steps(20, every=10)
    r.call("terminate")
    r.values("terminated")


def init_mode_outputs(r):
    """Outputs read in initialization mode are those the values would start (what libcosim
    propagates), or the start values with an fmi2OK message while they make no corner."""
    r.setup()
    r.enter()
    r.values("default")
    r.set({"road.z": 0.02, "chassis.roll": 0.01})
    r.values("moved")
    r.set({"chassis.pos.z": 5.0})
    r.values("no corner")
    r.set({"chassis.pos.z": r.fmu.start("chassis.pos.z")})
    r.exit()
    r.values("initialized")


def fmu_states(r):
    """States taken in every mode and restored in others; a state of a reset instance; the
    mode comes back with the state."""
    r.setup()
    r.set({"road.z": 0.01})
    before = r.call("getFMUstate")
    r.enter()
    r.set({"road.dz": 0.02})
    in_init = r.call("getFMUstate")
    r.exit()
    r.steps(5)
    stepping = r.call("getFMUstate")
    r.steps(5, k0=5)
    r.values("at 10")
    r.call("setFMUstate", before)
    r.values("before")  # Instantiated: refused
    r.step(0.0, 1e-3)
    r.call("setFMUstate", in_init)
    r.values("in init")
    r.exit()
    r.steps(10)
    r.values("at 10 again")
    r.call("setFMUstate", stepping)
    r.steps(5, k0=5)
    r.values("at 10 from the state")
    r.call("reset")
    r.call("setFMUstate", stepping)
    r.steps(5, k0=5)
    r.values("at 10 after reset")
    for state in (before, in_init, stepping):
        r.call("freeFMUstate", state)
    r.call("setFMUstate", stepping)  # freed


def status_calls(r):
    """fmi2Get*Status before and after a step."""
    values = {"fmi2GetStatus": ctypes.c_int, "fmi2GetRealStatus": ctypes.c_double,
              "fmi2GetIntegerStatus": ctypes.c_int, "fmi2GetBooleanStatus": ctypes.c_int,
              "fmi2GetStringStatus": ctypes.c_char_p}
    r.init()
    r.steps(2)
    for function, kind in values.items():
        for status_kind in range(4):
            value = kind()
            if r.raw_status(function, status_kind, value) == 0 and function == "fmi2GetRealStatus":
                r.numbers.append((f"{function}({status_kind})", ["road.z"], [value.value]))


#: name -> (scenario, applies to the FMU? (None: to all), what the messages must say)
SCENARIOS = {
    "out of range": (out_of_range, None, ("below its minimum", "above its maximum")),
    "not finite": (not_finite, None, ("road.z = nan: must be a finite number",
                                      "road.z = -inf: must be a finite number")),
    "setting an output": (set_an_output, None, ("travel is an output and cannot be set",)),
    "fixed parameter after init": (fixed_after_init, None, (
        "gravity = 9.81 m/s2 refused: a fixed parameter is set before initialization",)),
    "road beyond reach": (reach_before_and_after_init, None, (
        "fmi2SetReal(road.z = 10): road height 10 m", "fmi2SetReal(chassis.roll = 0.3, ",
        "fmi2SetReal(road.z = 0.5): road height 0.5 m")),
    "rack beyond range": (rack_beyond_range, steered, (
        "steering.rack = -", "fmi2DoStep: step from t = 0.001 s by 0.001 s refused: rack +")),
    "refused steps": (step_faults, None, (
        "goes past the stop time 0.05 s", "but the FMU is at t = 0.01 s",
        "communication step -0.001 s: must be positive", "by nan s: time and step must be finite",
        "needs 200000 internal steps of at most 1e-06 s (solver.max_step), more than the bound")),
    "travel beyond reach in a step": (travel_beyond_reach, None, (
        "s refused: travel +0.", "is beyond the reach of the mechanism")),
    "no equilibrium": (no_equilibrium, None, (
        "fmi2ExitInitializationMode: initialization failed: no static equilibrium within travel",
        "fmi2GetReal in initialization mode: the outputs keep their start values")),
    "wheel lifts off": (wheel_lifts_off, None, (
        ".toml: the static tyre load at design travel is -",)),
    "reset and reuse": (reset_and_reuse, None, ("fmi2DoStep refused: not allowed in state Terminated",)),
    "outputs in initialization mode": (init_mode_outputs, None, ()),
    "FMU states in every mode": (fmu_states, None, (
        "fmi2GetReal refused: not allowed in state Instantiated",
        "is not an FMU state of this instance")),
}
