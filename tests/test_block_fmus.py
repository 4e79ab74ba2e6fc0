"""The block FMUs (chassis, tyre, driver) keep the fault policy of README "Faults".

The corner FMUs' checks (tests/test_faults.py, tests/test_fmi_calls.py) for the three block FMUs
of the HMMWV, built once for this module (in a child process, as tests/test_fmi_calls.py does)
and driven through fmpy's FMU2Slave: in this process where the call reaches Python, in a child
process for the raw calls that the native shim must stop before they reach pythonfmu (value
references out of range, types the FMUs do not have, bytes that are not a state), so that a
crash is a failed test and not a dead pytest.

What "changes nothing" means here: an instance that gets the refused call and a twin that never
does step on with bit-identical outputs, and the value read back is the old one.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from fmu_helpers import FMI2_ERROR, Fmu, Logger, drive, initialize, instantiate, outputs

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
KINDS = ("chassis", "tyre", "driver")
H = 1e-3
OK = 0

#: Inputs held over every run, so that each block moves and a state or a replay is not trivial:
#: a chassis pushed forward and turned, a tyre driven while it slides and its carrier yaws, a
#: driver below its target speed.
MOTION = {
    "chassis": {"fl.force.z": 9000.0, "fr.force.z": 9000.0, "rl.force.z": 8000.0,
                "rr.force.z": 8000.0, "ext.force.x": 2000.0, "ext.moment.z": 500.0},
    "tyre": {"wheel.vel.x": 10.0, "drive.torque": 300.0, "wheel.angvel.z": 0.2},
    "driver": {"speed": 10.0, "longitudinal_acc": 0.3},
}
INPUT = {"chassis": "fl.force.z", "tyre": "drive.torque", "driver": "speed"}
OTHER_INPUT = {"chassis": "ext.force.z", "tyre": "wheel.vel.y", "driver": "lateral_acc"}
TUNABLE = {"chassis": None, "tyre": "tyre.friction", "driver": "target.speed"}  # chassis: none
FIXED = {"chassis": "mass", "tyre": "tyre.radius", "driver": "vehicle.mass"}

BUILD_CHILD = textwrap.dedent('''
    import sys, zipfile
    from pathlib import Path
    root, out = Path(sys.argv[1]), Path(sys.argv[2])
    sys.path.insert(0, str(root / "fmu_src"))
    from suspension_fmu.block_build import build_block_fmu
    from vehicle.data import load_vehicle
    from vehicle.tyre import load_tyre

    quiet = lambda *a: None
    v = load_vehicle(root / "models/vehicles/hmmwv.toml")
    built = {
        "chassis": build_block_fmu("chassis", "hmmwv_chassis", v.chassis_data(9.80665), out / "dist",
                                   "HMMWV chassis", source=v.path, progress=quiet),
        "tyre": build_block_fmu("tyre", "hmmwv_tyre", load_tyre(v.tyre_path), out / "dist",
                                "HMMWV tyre", source=v.tyre_path, progress=quiet),
        "driver": build_block_fmu("driver", "hmmwv_driver", {}, out / "dist", "HMMWV driver",
                                  progress=quiet),
    }
    for kind, fmu in built.items():
        with zipfile.ZipFile(fmu) as z:
            z.extractall(out / kind)
        print(kind, fmu, out / kind)
''')


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """kind -> Fmu (tests/fmu_helpers.py) of the HMMWV's three block FMUs."""
    out = tmp_path_factory.mktemp("block_fmus")
    proc = subprocess.run([sys.executable, "-c", BUILD_CHILD, str(ROOT), str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = {}
    for line in proc.stdout.split("\n"):
        if line:
            kind, fmu_file, folder = line.split()
            result[kind] = Fmu(Path(fmu_file), Path(folder), read_model_description(folder))
    assert sorted(result) == sorted(KINDS)
    return result


@pytest.fixture(params=KINDS)
def kind(request):
    return request.param


@pytest.fixture
def fmu(kind, built):
    return built[kind]


# -- helpers -----------------------------------------------------------------------------------

def var(fmu, name):
    (v,) = [v for v in fmu.md.modelVariables if v.name == name]
    return v


def start(fmu, kind, name="inst", logger=None, **values):
    """A new instance initialized at t = 0 with the kind's MOTION and `values` (name -> value)."""
    slave = instantiate(fmu, name, logger)
    initialize(slave, fmu, {**MOTION[kind], **values})
    return slave


def run(slave, fmu, n, k0=0):
    """n steps of H from communication point k0*H with the inputs held: rows of the outputs."""
    return drive(slave, fmu, H, n, lambda k: {}, k0)


def every_value(slave, fmu):
    return np.array(slave.getReal(list(range(len(fmu.md.modelVariables)))))


def refused(logger, call, *words):
    """`call` returns fmi2Error and logs exactly one error that contains every word."""
    logger.clear()
    with pytest.raises(FMICallException) as info:
        call()
    assert info.value.status == FMI2_ERROR
    errors = logger.errors()
    assert len(errors) == 1, logger.messages
    for word in words:
        assert word in errors[0], (word, errors[0])
    return errors[0]


class Twin:
    """`main` gets the bad calls, `shadow` never does; `step` runs both and checks that their
    outputs stay bit-identical (so a refused call changed nothing)."""

    def __init__(self, fmu, kind, name="twin"):
        self.fmu = fmu
        self.logger = Logger()
        self.main = start(fmu, kind, f"{name}_main", self.logger)
        self.shadow = start(fmu, kind, f"{name}_shadow")
        self.k = 0

    def step(self, n):
        a = run(self.main, self.fmu, n, self.k)
        b = run(self.shadow, self.fmu, n, self.k)
        assert a.tobytes() == b.tobytes()
        self.k += n
        return a

    def refused(self, call, *words):
        return refused(self.logger, call, *words)

    def free(self):
        self.main.freeInstance()
        self.shadow.freeInstance()


@pytest.fixture
def twin(fmu, kind):
    t = Twin(fmu, kind)
    yield t
    t.free()


def bad_values(v):
    """(value, words the message must hold) for NaN, +-inf and just beyond either end of the
    range of variable v."""
    lo, hi = float(v.min), float(v.max)
    above, below = hi + 1e-3 * max(abs(hi), 1.0), lo - 1e-3 * max(abs(lo), 1.0)
    return [(math.nan, [v.name, "nan", "finite"]),
            (math.inf, [v.name, "inf", "finite"]),
            (-math.inf, [v.name, "-inf", "finite"]),
            (above, [v.name, f"{above:.6g}", f"maximum {hi:.6g}"]),
            (below, [v.name, f"{below:.6g}", f"minimum {lo:.6g}"])]


# -- the FMUs as fmpy sees them ----------------------------------------------------------------

def test_fmpy_validate_finds_no_problem(fmu):
    """What `fmpy validate` checks: the model description against the schema and its rules."""
    assert validate_fmu(str(fmu.path)) == []


def test_simulate_fmu_with_the_defaults(kind, fmu):
    """fmpy.simulate_fmu for 0.1 s with every default: finite results that make sense (the
    chassis, with no corner force, falls freely; the tyre rests at its nominal load; the driver,
    at speed 0 below its target, drives)."""
    r = simulate_fmu(str(fmu.dir), stop_time=0.1)
    assert len(r) == 101 and r["time"][-1] == pytest.approx(0.1)
    for name in fmu.outputs:
        assert np.all(np.isfinite(r[name])), name
    if kind == "chassis":
        fall = r["cg.pos.z"][-1] - r["cg.pos.z"][0]
        assert fall == pytest.approx(-0.5 * fmu.start("gravity") * 0.1 ** 2, rel=1e-9)
    elif kind == "tyre":
        assert r["tyre.Fz"] == pytest.approx(fmu.start("tyre.load.nominal"), rel=1e-9)
    else:
        assert np.all(r["fl.drive_torque"] > 0.0)


def test_every_input_and_parameter_declares_a_range(fmu):
    """The physical min/max that every check below refers to, with the start inside."""
    for v in fmu.md.modelVariables:
        if v.causality in ("input", "parameter"):
            assert v.min is not None and v.max is not None, v.name
            assert float(v.min) <= float(v.start) <= float(v.max), v.name


# -- bad values ----------------------------------------------------------------------------------

STEPPING = [("chassis", "fl.force.z"), ("chassis", "ext.moment.y"), ("tyre", "drive.torque"),
            ("tyre", "wheel.vel.z"), ("tyre", "tyre.friction"), ("tyre", "wheel.inertia"),
            ("driver", "speed"), ("driver", "target.speed"), ("driver", "brake.kp")]


@pytest.mark.parametrize("kind, name", STEPPING)
def test_bad_input_or_tunable_is_refused_and_changes_nothing(built, kind, name):
    """While stepping: NaN, +-inf and a value just beyond the range each give fmi2Error naming
    the variable, the value and the limit; the value reads back as before; the limit itself is
    accepted; the instance steps on exactly as its twin."""
    fmu = built[kind]
    twin = Twin(fmu, kind, "bad")
    try:
        twin.step(10)
        v, vr = var(fmu, name), fmu.vr[name]
        old = twin.main.getReal([vr])
        for value, words in bad_values(v):
            twin.refused(lambda: twin.main.setReal([vr], [value]), "fmi2SetReal", *words)
            assert twin.main.getReal([vr]) == old
            twin.step(2)
        for limit in (float(v.min), float(v.max)):
            twin.main.setReal([vr], [limit])
            assert twin.main.getReal([vr]) == [limit]
        twin.main.setReal([vr], old)
        rows = twin.step(10)
        assert np.all(np.isfinite(rows))
    finally:
        twin.free()


FIXED_BEFORE = [("chassis", "mass"), ("chassis", "coupling.mass.m00"), ("chassis", "initial.pitch"),
                ("tyre", "tyre.radius"), ("tyre", "solver.max_step"), ("tyre", "road.iso.seed"),
                ("driver", "vehicle.mass"), ("driver", "steering.filter_freq")]


@pytest.mark.parametrize("kind, name", FIXED_BEFORE)
def test_bad_fixed_parameter_is_refused_before_initialization(built, kind, name):
    """Before initialization: NaN, +-inf and out of range are refused naming the variable, the
    value and the limit; the start stands, and the instance runs as a fresh one."""
    fmu = built[kind]
    logger = Logger()
    slave = instantiate(fmu, "fixed", logger)
    fresh = None
    try:
        v = var(fmu, name)
        for value, words in bad_values(v):
            refused(logger, lambda: slave.setReal([v.valueReference], [value]), "fmi2SetReal", *words)
        initialize(slave, fmu, MOTION[kind])
        assert slave.getReal([v.valueReference]) == [fmu.start(name)]
        fresh = start(fmu, kind, "fresh")
        assert run(slave, fmu, 10).tobytes() == run(fresh, fmu, 10).tobytes()
    finally:
        slave.freeInstance()
        if fresh is not None:
            fresh.freeInstance()


# Values in range that a block refuses when set (its own rules): (kind, name, value, words).
BLOCK_RULES = [
    ("tyre", "road.iso.class", 2.5, ["road.iso.class = 2.5", "must be an integer"]),
    ("tyre", "road.type", 1.5, ["road.type = 1.5", "must be an integer"]),
    ("tyre", "road.track", 0.0, ["road.track = 0.0", "+1 or -1"]),
    ("driver", "manoeuvre", 1.5, ["manoeuvre = 1.5", "must be one of [0, 1, 2, 3]"]),
    ("driver", "steering.ratio", 0.05, ["steering.ratio = 0.05", "at least 0.1"]),
]


@pytest.mark.parametrize("kind, name, value, words", BLOCK_RULES)
def test_value_the_block_refuses_is_an_error_and_changes_nothing(built, kind, name, value, words):
    """A road class or a manoeuvre out of its set (a Real holding an integer), a steering ratio
    too small to divide by: refused when set, alone or with a good value in the same call (which
    is not applied either: all or nothing, after the block's own check)."""
    fmu = built[kind]
    logger = Logger()
    slave = instantiate(fmu, "rules", logger)
    try:
        vr, other = fmu.vr[name], fmu.vr[FIXED[kind]]
        refused(logger, lambda: slave.setReal([vr], [value]), "fmi2SetReal", *words)
        good = 1.1 * fmu.start(FIXED[kind])
        refused(logger, lambda: slave.setReal([other, vr], [good, value]), *words)
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()  # fmi2GetReal is not allowed before
        assert slave.getReal([vr, other]) == [fmu.start(name), fmu.start(FIXED[kind])]
        slave.exitInitializationMode()
        assert slave.getReal([vr, other]) == [fmu.start(name), fmu.start(FIXED[kind])]
    finally:
        slave.freeInstance()


def test_multi_value_set_with_one_bad_value_changes_none(kind, twin):
    """fmi2SetReal is all or nothing: good values before and after a bad one (NaN, far out of
    range) are not applied, and the twins step on alike."""
    fmu = twin.fmu
    twin.step(10)
    names = [INPUT[kind], TUNABLE[kind] or "ext.force.y"]
    vrs = [fmu.vr[n] for n in names]
    old = twin.main.getReal(vrs)
    good = [0.5 * x + 1.0 for x in old]
    bad = OTHER_INPUT[kind]
    for call_vrs, values in (([fmu.vr[bad]] + vrs, [math.nan] + good),
                             (vrs + [fmu.vr[bad]], good + [-1e30])):
        twin.refused(lambda: twin.main.setReal(call_vrs, values), "fmi2SetReal", bad)
        assert twin.main.getReal(vrs) == old
        twin.step(3)


def test_output_and_fixed_parameter_after_initialization_are_refused(kind, twin):
    """Setting an output, or a fixed parameter once initialized (even to its own value):
    fmi2Error naming the variable and the rule; every variable as before."""
    fmu = twin.fmu
    twin.step(5)
    out, fixed = fmu.outputs[0], FIXED[kind]
    before = every_value(twin.main, fmu)
    twin.refused(lambda: twin.main.setReal([fmu.vr[out]], [1.0]), "fmi2SetReal", out, "is an output")
    twin.refused(lambda: twin.main.setReal([fmu.vr[fixed]], [fmu.start(fixed)]), "fmi2SetReal", fixed,
                 "fixed parameter", "before initialization")
    assert every_value(twin.main, fmu).tobytes() == before.tobytes()
    twin.step(10)


# -- calls the native shim refuses (a child process) --------------------------------------------

RAW_CALLS = textwrap.dedent('''
    import ctypes, json, sys
    fmu_dir, tests, motion, input_name = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]
    sys.path.insert(0, tests)
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmu_helpers import Logger

    md = read_model_description(fmu_dir)
    VR = {v.name: v.valueReference for v in md.modelVariables}
    OUT = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    N, H = len(md.modelVariables), 1e-3

    def new(name, logger=None):
        s = FMU2Slave(guid=md.guid, unzipDirectory=fmu_dir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        s.instantiate(callbacks=logger.callbacks if logger else None)
        s.setupExperiment(startTime=0.0)
        for name, value in motion.items():
            s.setReal([VR[name]], [value])
        s.enterInitializationMode()
        s.exitInitializationMode()
        return s

    log = Logger()
    a, ref = new("a", log), new("ref")
    c, f = a.component, a._functions
    u, d, i, p = ctypes.c_uint, ctypes.c_double, ctypes.c_int, ctypes.c_char_p
    buf = (d * 2)(-123.0, -123.0)
    head = ("suspension-fmu-state 1 %s StepComplete\\n" % md.guid).encode()

    def arr(t, *v):
        return (t * len(v))(*v)

    def deserialize(blob):
        state = ctypes.c_void_p()
        return f["fmi2DeSerializeFMUstate"](c, ctypes.create_string_buffer(blob, len(blob)),
                                             len(blob), ctypes.byref(state))

    calls = {
        "GetReal N": lambda: f["fmi2GetReal"](c, arr(u, N), 1, buf),
        "GetReal 2^32-1": lambda: f["fmi2GetReal"](c, arr(u, 2**32 - 1), 1, buf),
        "GetReal out, N": lambda: f["fmi2GetReal"](c, arr(u, OUT[0], N), 2, buf),
        "SetReal 2^31": lambda: f["fmi2SetReal"](c, arr(u, 2**31), 1, arr(d, 1.0)),
        "SetReal input, 2^31": lambda: f["fmi2SetReal"](c, arr(u, VR[input_name], 2**31), 2,
                                                         arr(d, 123.0, 0.0)),
        "GetInteger": lambda: f["fmi2GetInteger"](c, arr(u, 0), 1, arr(i, 7)),
        "GetBoolean": lambda: f["fmi2GetBoolean"](c, arr(u, OUT[0]), 1, arr(i, 7)),
        "GetString": lambda: f["fmi2GetString"](c, arr(u, 0), 1, (p * 1)()),
        "SetInteger": lambda: f["fmi2SetInteger"](c, arr(u, 0), 1, arr(i, 1)),
        "SetBoolean": lambda: f["fmi2SetBoolean"](c, arr(u, 0), 1, arr(i, 1)),
        "SetString": lambda: f["fmi2SetString"](c, arr(u, 0), 1, arr(p, b"x")),
        "garbage": lambda: deserialize(b"garbage"),
        "binary": lambda: deserialize(b"\\x00\\x01\\xff binary"),
        "not JSON": lambda: deserialize(head + b"not json"),
        "not a state": lambda: deserialize(head + b'{"values": 1}'),
        "other GUID": lambda: deserialize(
            head.replace(md.guid.encode(), b"{11111111-2222-3333-4444-555555555555}") + b"{}"),
    }
    result = {"calls": {}, "same": True, "untouched": True}
    input_before = a.getReal([VR[input_name]])
    k = 0
    for round in range(2):  # twice: pythonfmu 0.7.0 crashed on a second Python exception
        for name, call in calls.items():
            log.clear()
            status = call()
            result["calls"][name] = [status, [[m[1], m[3]] for m in log.messages]]
            a.doStep(k * H, H)
            ref.doStep(k * H, H)
            k += 1
            same = [x.hex() for x in a.getReal(OUT)] == [x.hex() for x in ref.getReal(OUT)]
            result["same"] = result["same"] and same
    result["untouched"] = list(buf) == [-123.0, -123.0] and a.getReal([VR[input_name]]) == input_before
    result["empty"] = [f["fmi2" + fn](c, None, 0, None) for fn in (
        "GetReal", "SetReal", "GetInteger", "SetInteger", "GetBoolean", "SetBoolean", "GetString",
        "SetString")]
    result["n"], result["steps"] = N, k
    a.freeInstance()
    ref.freeInstance()
    print("RESULT " + json.dumps(result), flush=True)
''')


def test_value_references_other_types_and_foreign_bytes_are_refused(kind, fmu):
    """In a child process: value references past the last (N, 2^31, 2^32 - 1: pythonfmu would
    wrap them to negative indices), Integer/Boolean/String calls with nvr = 1, bytes that are not
    a serialized state of this FMU: each fmi2Error with one message saying why, twice over, the
    buffers and the instance untouched (it steps on with its twin's outputs); nvr = 0 is fmi2OK."""
    proc = subprocess.run([sys.executable, "-c", RAW_CALLS, str(fmu.dir), str(TESTS),
                           json.dumps(MOTION[kind]), INPUT[kind]],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (proc.returncode, proc.stdout[-3000:], proc.stderr[-3000:])
    (line,) = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    r = json.loads(line[len("RESULT "):])
    n = r["n"]
    expected = {
        "GetReal N": f"fmi2GetReal: value reference {n} does not exist (this FMU has {n} Real "
                     f"variables: 0..{n - 1})",
        "GetReal 2^32-1": "fmi2GetReal: value reference 4294967295 does not exist",
        "GetReal out, N": f"value reference {n} (vr[1]) does not exist",
        "SetReal 2^31": f"fmi2SetReal: value reference {2**31} does not exist",
        "SetReal input, 2^31": f"fmi2SetReal: value reference {2**31} (vr[1]) does not exist",
        "GetInteger": "fmi2GetInteger: this FMU has no Integer variables",
        "GetBoolean": "fmi2GetBoolean: this FMU has no Boolean variables",
        "GetString": "fmi2GetString: this FMU has no String variables",
        "SetInteger": "fmi2SetInteger: this FMU has no Integer variables",
        "SetBoolean": "fmi2SetBoolean: this FMU has no Boolean variables",
        "SetString": "fmi2SetString: this FMU has no String variables",
        "garbage": "fmi2DeSerializeFMUstate: the 7 bytes are not a serialized state of this FMU",
        "binary": "are not a serialized state of this FMU",
        "not JSON": "fmi2DeSerializeFMUstate: the serialized FMU state is not UTF-8 JSON",
        "not a state": "fmi2DeSerializeFMUstate: format = None",
        "other GUID": "the state was saved by an FMU with GUID {11111111-2222-3333-4444-555555555555}",
    }
    for name, words in expected.items():
        status, messages = r["calls"][name]
        assert status == FMI2_ERROR, (name, status, messages)
        assert len(messages) == 1 and messages[0][0] == FMI2_ERROR, (name, messages)
        assert words in messages[0][1], (name, words, messages[0][1])
    assert r["empty"] == [OK] * 8
    assert r["untouched"] and r["same"] and r["steps"] == 2 * len(expected)


# -- times and steps -------------------------------------------------------------------------------

def test_bad_steps_are_refused_and_change_nothing(twin):
    """fmi2DoStep at a time other than the FMU's, with a step <= 0, a non-finite time or step,
    a step longer than 100 s: fmi2Error, every variable as before, the twin's run after."""
    twin.step(10)
    t = twin.k * H
    cases = [(t + H, H, [f"fmi2DoStep at t = {t + H!r} s", "but the FMU is at t ="]),
             (t - H, H, [f"fmi2DoStep at t = {t - H!r} s", "but the FMU is at t ="]),
             (0.0, H, ["fmi2DoStep at t = 0.0 s", "but the FMU is at t ="]),
             (t, 0.0, ["communication step 0.0 s", "must be positive"]),
             (t, -H, ["communication step -0.001 s", "must be positive"]),
             (t, math.nan, ["nan", "finite"]),
             (t, math.inf, ["inf", "finite"]),
             (math.nan, H, ["t = nan", "finite"]),
             (t, 100.5, ["100.5 s", "at most 100 s"])]
    for current, step, words in cases:
        before = every_value(twin.main, twin.fmu)
        twin.refused(lambda: twin.main.doStep(currentCommunicationPoint=current,
                                              communicationStepSize=step), "fmi2DoStep", *words)
        assert every_value(twin.main, twin.fmu).tobytes() == before.tobytes()
    twin.step(10)


def test_step_past_the_stop_time_is_refused(kind, fmu):
    """Stop time 0.01 s: a step beyond it is fmi2Error and changes nothing; a step up to it is
    fine, and none after it."""
    logger = Logger()
    slave = instantiate(fmu, "stop", logger)
    try:
        slave.setupExperiment(startTime=0.0, stopTime=0.01)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        run(slave, fmu, 9)
        before = every_value(slave, fmu)
        refused(logger, lambda: slave.doStep(currentCommunicationPoint=9 * H, communicationStepSize=2 * H),
                "fmi2DoStep", "past the stop time", "0.01")
        assert every_value(slave, fmu).tobytes() == before.tobytes()
        run(slave, fmu, 1, k0=9)  # up to the stop time itself
        refused(logger, lambda: slave.doStep(currentCommunicationPoint=10 * H, communicationStepSize=H),
                "past the stop time")
    finally:
        slave.freeInstance()


def test_step_needing_too_many_internal_steps_is_refused_at_once(kind, fmu):
    """solver.max_step at its minimum (1e-6 s for the chassis and the driver) and a 99.9 s step
    would take hours: refused before the step starts, naming the bound and the two ways out."""
    logger = Logger()
    low = float(var(fmu, "solver.max_step").min)
    slave = start(fmu, kind, "hang", logger, **{"solver.max_step": low})
    try:
        started = time.perf_counter()
        refused(logger, lambda: slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=99.9),
                "fmi2DoStep", "99.9 s", "100000", "shorter communication step", "larger solver.max_step")
        assert time.perf_counter() - started < 1.0
        slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)  # still usable
    finally:
        slave.freeInstance()


@pytest.mark.parametrize("start_time, stop, tolerance, words", [
    (math.nan, 1.0, None, ["startTime = nan"]),
    (math.inf, None, None, ["startTime = inf"]),
    (1.0, 0.5, None, ["stopTime = 0.5", "before startTime"]),
    (0.0, math.nan, None, ["stopTime = nan"]),
    (0.0, None, -1.0, ["tolerance = -1.0", "positive"]),
])
def test_bad_experiment_is_refused(kind, fmu, start_time, stop, tolerance, words):
    """fmi2SetupExperiment with a non-finite start, a stop before the start or not finite, a
    negative tolerance: fmi2Error, and the defaults stand."""
    logger = Logger()
    slave = instantiate(fmu, "experiment", logger)
    try:
        refused(logger, lambda: slave.setupExperiment(tolerance=tolerance, startTime=start_time,
                                                      stopTime=stop), *words)
        initialize(slave, fmu)  # the defaults stand: start at 0, no stop time
        run(slave, fmu, 2)
    finally:
        slave.freeInstance()


# -- values in range that break the block: fmi2ExitInitializationMode -------------------------------

# (kind, values set before initialization, names then set back to their starts, words)
BREAKING = [
    ("chassis", {"coupling.mass.m00": 10.0, "coupling.mass.m01": 50.0}, ["coupling.mass.m01"],
     ["coupling.mass", "eigenvalue", "positive semi-definite"]),
    ("chassis", {"inertia.zz": 5000.0}, ["inertia.zz"], ["principal moments", "triangle inequality"]),
    ("tyre", {"tyre.rim_radius": 0.6}, ["tyre.rim_radius"],
     ["[design.rim_radius] (signal tyre.rim_radius): 0.6", "must be below unloaded_radius = 0.4699"]),
    ("tyre", {"tyre.vertical.stiffness_2pn": 1e6}, ["tyre.vertical.stiffness_2pn"],
     ["signal tyre.vertical.stiffness, tyre.vertical.stiffness_2pn", "below sqrt(2) times"]),
    # an input that makes no start: what a master gets that propagates before the corner computes
    ("tyre", {"wheel.axis.y": 0.0}, ["wheel.axis.y"], ["wheel.axis = (0.0, 0.0, 0.0)", "unit vector"]),
]


@pytest.mark.parametrize("kind, values, corrected, words", BREAKING)
def test_exit_initialization_refused_then_corrected(built, kind, values, corrected, words):
    """A value in range that breaks the block (a coupling apparent mass that is not positive
    semi-definite, an inertia no rigid body has, a rim above the tyre's radius, a vertical
    stiffness without a positive slope, a zero wheel axis): fmi2ExitInitializationMode is
    fmi2Error with the block's reason; the instance stays in initialization mode (its outputs
    read, it cannot step); the master corrects the value and exits again; the run is then that
    of a fresh instance started with the corrected values."""
    fmu = built[kind]
    logger = Logger()
    slave = instantiate(fmu, "retry", logger)
    fresh = None
    try:
        slave.setupExperiment(startTime=0.0)
        initial = {**MOTION[kind], **values}
        slave.setReal([fmu.vr[n] for n in initial], list(initial.values()))
        slave.enterInitializationMode()
        for _ in range(2):
            refused(logger, slave.exitInitializationMode, "fmi2ExitInitializationMode",
                    "initialization failed", *words)
            assert np.all(np.isfinite(outputs(slave, fmu)))
            refused(logger, lambda: slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=H),
                    "not allowed in state InitializationMode")
        final = {**values, **{n: fmu.start(n) for n in corrected}}
        slave.setReal([fmu.vr[n] for n in corrected], [final[n] for n in corrected])
        slave.exitInitializationMode()
        fresh = start(fmu, kind, "fresh", **final)
        assert run(slave, fmu, 20).tobytes() == run(fresh, fmu, 20).tobytes()
    finally:
        slave.freeInstance()
        if fresh is not None:
            fresh.freeInstance()


def test_tyre_step_that_reaches_the_rim_is_refused_and_changes_nothing(built):
    """The wheel centre pushed down to the rim: the step is fmi2Error with the tyre's message,
    every variable as before; the master lifts the wheel back and the tyre goes on as its twin."""
    fmu = built["tyre"]
    twin = Twin(fmu, "tyre", "rim")
    try:
        twin.step(20)
        vr = fmu.vr["wheel.pos.z"]
        r0, rim = fmu.start("tyre.radius"), fmu.start("tyre.rim_radius")
        (old,) = twin.main.getReal([vr])
        twin.main.setReal([vr], [rim - 0.001])  # the road is flat at z = 0
        before = every_value(twin.main, fmu)
        assert np.all(np.isfinite(before))
        text = twin.refused(lambda: twin.main.doStep(currentCommunicationPoint=twin.k * H,
                                                     communicationStepSize=H),
                            "fmi2DoStep", "reaches the rim",
                            f"at most tyre.radius - tyre.rim_radius = {r0 - rim:.6g} m")
        assert f"tyre.deflection = {r0 - rim + 0.001:.6g} m" in text
        assert every_value(twin.main, fmu).tobytes() == before.tobytes()
        twin.main.setReal([vr], [old])
        twin.step(20)
    finally:
        twin.free()


def test_tyre_axis_that_is_no_unit_vector_after_initialization(built):
    """The axis is judged where it is used (a master sets its components one by one): a step
    and the outputs with a zero axis are fmi2Error naming it (not an internal error), and nothing
    changed: with the axis back the tyre goes on as its twin."""
    fmu = built["tyre"]
    twin = Twin(fmu, "tyre", "axis")
    try:
        twin.step(10)
        vr = fmu.vr["wheel.axis.y"]
        twin.main.setReal([vr], [0.0])
        twin.refused(lambda: outputs(twin.main, fmu), "fmi2GetReal: the outputs cannot be computed",
                     "wheel.axis = (0.0, 0.0, 0.0)", "unit vector")
        twin.refused(lambda: twin.main.doStep(currentCommunicationPoint=twin.k * H, communicationStepSize=H),
                     "fmi2DoStep", "wheel.axis = (0.0, 0.0, 0.0)", "unit vector")
        twin.main.setReal([vr], [1.0])
        twin.step(10)
    finally:
        twin.free()


# -- the FMU state ----------------------------------------------------------------------------------

def test_state_round_trip_replays_bit_identically(kind, fmu):
    """50 steps, save (and serialize), 50 more recorded; restore (a tunable changed in between
    comes back), restore the deserialized bytes, and restore them on a new instance that never
    initialized: each replay of the 50 steps is bit-identical."""
    slave = start(fmu, kind, "state")
    other = instantiate(fmu, "state_other")
    try:
        run(slave, fmu, 50)
        state = slave.getFMUstate()
        blob = slave.serializeFMUstate(state)
        first = run(slave, fmu, 50, k0=50)
        assert np.ptp(first, axis=0).max() > 0.0  # the block moves: a replay means something
        tunable = TUNABLE[kind]
        if tunable:
            (old,) = slave.getReal([fmu.vr[tunable]])
            slave.setReal([fmu.vr[tunable]], [0.5 * old])
        slave.setFMUstate(state)
        if tunable:
            assert slave.getReal([fmu.vr[tunable]]) == [old]
        assert run(slave, fmu, 50, k0=50).tobytes() == first.tobytes()
        restored = slave.deSerializeFMUstate(blob)
        slave.setFMUstate(restored)
        assert run(slave, fmu, 50, k0=50).tobytes() == first.tobytes()
        elsewhere = other.deSerializeFMUstate(blob)
        other.setFMUstate(elsewhere)
        assert run(other, fmu, 50, k0=50).tobytes() == first.tobytes()
        for s, st in ((slave, state), (slave, restored), (other, elsewhere)):
            s.freeFMUstate(st)
    finally:
        slave.freeInstance()
        other.freeInstance()


def _poison(block_state):
    """Make the first number of the block's own state NaN (its keys differ per block)."""
    for key, value in block_state.items():
        if isinstance(value, float):
            block_state[key] = math.nan
            return
        if isinstance(value, list):
            value[0] = math.nan
            return
    raise AssertionError(f"no number in {block_state}")


@pytest.mark.parametrize("edit, words", [
    (lambda s: s["values"].__setitem__(0, math.nan), ["values[0]", "nan", "finite"]),
    (lambda s: s["values"].__setitem__(0, 1e300), ["values[0]", "maximum"]),
    (lambda s: s["values"].pop(), ["values", "list of"]),
    (lambda s: s.__setitem__("format", 99), ["format = 99"]),
    (lambda s: s.__setitem__("time", "soon"), ["time = 'soon'", "finite"]),
    (lambda s: s.pop("block"), ["fields missing", "block"]),
    (lambda s: _poison(s["block"]), ["the state does not fit this FMU", "finite"]),
], ids=["nan", "out_of_range", "short", "format", "time", "missing", "block_nan"])
def test_edited_serialized_state_is_refused_naming_the_field(kind, fmu, edit, words):
    """Bytes with this FMU's header whose fields are not valid: fmi2DeSerializeFMUstate is
    fmi2Error naming the field (the block's own part included: a NaN in it is refused here, not
    first by fmi2SetFMUstate); the instance is unchanged and the genuine state still restores."""
    logger = Logger()
    slave = start(fmu, kind, "edited", logger)
    try:
        run(slave, fmu, 10)
        state = slave.getFMUstate()
        header, _, payload = bytes(slave.serializeFMUstate(state)).partition(b"\n")
        content = json.loads(payload)
        edit(content)
        blob = header + b"\n" + json.dumps(content).encode()
        before = every_value(slave, fmu)
        refused(logger, lambda: slave.deSerializeFMUstate(blob), "fmi2DeSerializeFMUstate", *words)
        assert every_value(slave, fmu).tobytes() == before.tobytes()
        run(slave, fmu, 5, k0=10)
        slave.setFMUstate(state)
        assert every_value(slave, fmu).tobytes() == before.tobytes()
        slave.freeFMUstate(state)
    finally:
        slave.freeInstance()


def test_reset_gives_an_instance_identical_to_a_fresh_one(kind, fmu):
    """After stepping and a tunable change, fmi2Reset: every variable equals a fresh instance's in
    initialization mode and after it, the runs are bit-identical, and a state taken before the
    reset still restores and replays."""
    slave = start(fmu, kind, "reset")
    fresh = instantiate(fmu, "reset_fresh")
    try:
        if TUNABLE[kind]:
            slave.setReal([fmu.vr[TUNABLE[kind]]], [0.9 * fmu.start(TUNABLE[kind])])
        run(slave, fmu, 30)
        state = slave.getFMUstate()
        first = run(slave, fmu, 10, k0=30)
        slave.reset()
        for s in (slave, fresh):
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
        assert every_value(slave, fmu).tobytes() == every_value(fresh, fmu).tobytes()
        for s in (slave, fresh):
            s.exitInitializationMode()
            s.setReal([fmu.vr[n] for n in MOTION[kind]], list(MOTION[kind].values()))
        assert every_value(slave, fmu).tobytes() == every_value(fresh, fmu).tobytes()
        assert run(slave, fmu, 30).tobytes() == run(fresh, fmu, 30).tobytes()
        slave.setFMUstate(state)
        assert run(slave, fmu, 10, k0=30).tobytes() == first.tobytes()
        slave.freeFMUstate(state)
    finally:
        slave.freeInstance()
        fresh.freeInstance()


# -- what fmi2GetReal returns ------------------------------------------------------------------------

def test_get_real_never_returns_a_non_finite_value(kind, fmu):
    """Every input and tunable at its maximum, then at its minimum (the tyre's axis stays a unit
    vector), 10 steps: each step and each read of every variable is either fmi2OK with finite
    values or fmi2Error with a message (the tyre at its minimum sinks to the rim)."""
    names = [v.name for v in fmu.md.modelVariables
             if (v.causality == "input" or v.variability == "tunable")
             and not v.name.startswith("wheel.axis.")]
    for side in ("max", "min"):
        logger = Logger()
        slave = start(fmu, kind, f"extreme_{side}", logger)
        try:
            slave.setReal([fmu.vr[n] for n in names], [float(getattr(var(fmu, n), side)) for n in names])
            k = 0  # steps taken
            for _ in range(10):
                logger.clear()
                try:
                    slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
                    k += 1
                except FMICallException:
                    assert len(logger.errors()) == 1, logger.messages
                logger.clear()
                try:
                    values = every_value(slave, fmu)
                except FMICallException:
                    assert len(logger.errors()) == 1, logger.messages
                else:
                    assert np.all(np.isfinite(values)), (side, k)
        finally:
            slave.freeInstance()


def test_outputs_in_initialization_mode_are_the_start(kind, fmu):
    """A master that propagates reads outputs after fmi2EnterInitializationMode: fmi2OK, finite,
    and the very values the instance gives after fmi2ExitInitializationMode."""
    slave = instantiate(fmu, "init_mode")
    try:
        slave.setupExperiment(startTime=0.0)
        slave.setReal([fmu.vr[n] for n in MOTION[kind]], list(MOTION[kind].values()))
        slave.enterInitializationMode()
        during = outputs(slave, fmu)
        assert np.all(np.isfinite(during))
        slave.exitInitializationMode()
        assert outputs(slave, fmu).tobytes() == during.tobytes()
    finally:
        slave.freeInstance()


def test_tyre_outputs_in_initialization_mode_before_its_inputs_make_a_start(built):
    """A master that propagates in initialization mode may hand the tyre a corner's outputs that
    are not computed yet (a zero wheel axis): reading the tyre's outputs is still fmi2OK, they
    keep their start values and the reason is logged (debug logging on); once the axis is a unit
    vector they are the tyre's start (the nominal load) and the exit succeeds."""
    fmu = built["tyre"]
    logger = Logger()
    slave = instantiate(fmu, "tyre_init", logger)
    try:
        slave.setDebugLogging(True, [])
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        axis = [fmu.vr[f"wheel.axis.{k}"] for k in "xyz"]
        slave.setReal(axis, [0.0, 0.0, 0.0])
        logger.clear()
        kept = outputs(slave, fmu)
        assert np.all(kept == 0.0)
        assert not logger.errors()
        assert any("keep their start values" in text and "wheel.axis" in text
                   for _, status, _, text in logger.messages if status == OK), logger.messages
        slave.setReal(axis, [0.0, 1.0, 0.0])
        (fz,) = slave.getReal([fmu.vr["tyre.Fz"]])
        assert fz == pytest.approx(fmu.start("tyre.load.nominal"), rel=1e-9)
        slave.exitInitializationMode()
    finally:
        slave.freeInstance()
