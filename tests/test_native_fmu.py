"""The compiled model side (native/corner_fmu.c) against the Python FMU stepping in Python.

Two FMUs run it: the Python-free FMU (build_fmu.py --runtime native) and the Python FMU on its
hot path (native/python_hot.c: once initialized, fmi2DoStep, fmi2SetReal of inputs and
fmi2GetReal run in C). The reference is the Python FMU with the hot path off
(SUSPENSION_FMU_HOT=0 at fmi2Instantiate): every step in Python.

Each model of models/ (and hmmwv_front mirrored) is built both ways once per session
(tests/native_faults.py: both from one solution of the kinematic tables, two builds at a time)
and driven through the same calls:

- the variables: the Python FMU's less `native_fmu.fixed_by_build` (hardpoints, masses), with
  the same names, causality, variability, units, ranges, starts and descriptions;
- every shipped case of cases/ on every model it applies to (the mirrored corner: the short
  cases and ISO class E, MIRRORED_CASES), through fmpy.simulate_fmu: every
  output agrees to 1e-12 of the peak of its unit (or of the model's scale of that unit, as
  tests/test_kernel.py judges the compiled step; native_faults.floors adds one for angular
  rates: the two start from equilibria that differ by round-off, C's Brent on the compiled
  right-hand side against numerics.brentq on Python's); a road beyond reach (ISO class E on
  swing_arm and double_wishbone) is refused by both at the same communication point with the
  same message;
- faults (native_faults.SCENARIOS): the same status and the same logged messages call by
  call, and the numbers read back in between agree; tunable parameters changed mid-run (each
  of these three ways: the reference, the hot path, the native FMU);
- FMU states: restore and replay is bit-identical, serialized states round-trip, a Python
  FMU's state is refused by the native one and the other way round, corrupt bytes and states
  of another instance are refused, each with a message;
- no Python: the binary needs libc and libm only, the plain C host tests/host/fmi_host.c runs it
  with no python3 reachable (and no library of Python loaded) and gets fmpy's numbers bit for
  bit, fmpy validate and VDMCheck2 find nothing;
- threads: two instances (native, and Python on the hot path) stepped on two threads give what
  they give one after the other;
- the hot path itself: an instance of the Python FMU logs (logAll) that it steps on it once
  initialized, and only then, or that it steps in Python with SUSPENSION_FMU_HOT=0; a hand-over
  the slave refuses is a warning, the instance steps on in Python and is freed cleanly, in a
  process that ran the FMU before from a folder now removed (fmpy's simulate_fmu).

The start-up time of the native FMU is not measured here (no timed tests):
tools/startup_time.py prints it.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.util import read_csv
from fmpy.validation import validate_fmu

from fmu_helpers import VDMCHECK, Logger, initialize, instantiate, run
from native_faults import (AGREE, HOT_OFF, HOT_ON, PAIRS, SCENARIOS, Recorder, build_pairs,
                           disagreement, normalised, play, status_calls)

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
HOST_SOURCE = ROOT / "tests" / "host" / "fmi_host.c"
CC = os.environ.get("CC", "cc")
if shutil.which(CC) is None:
    pytest.skip(f"no C compiler ('{CC}') to build the native FMU", allow_module_level=True)

ALLOWED_LIBRARIES = {"libc.so.6", "libm.so.6", "libdl.so.2", "libpthread.so.0"}


# -- fixtures -------------------------------------------------------------------------------------

def _vdmcheck_start(paths, folder):
    """VDMCheck2 on the native FMUs, in the background while the other tests run (half a
    minute of JVM), its output into `folder`; None if a tool it needs is missing."""
    if not all(shutil.which(tool) for tool in ("bash", "java", "mvn", "unzip")):
        return None
    with open(folder / "vdmcheck.out", "w") as out, open(folder / "vdmcheck.err", "w") as err:
        process = subprocess.Popen(["bash", str(VDMCHECK), *map(str, paths)], stdout=out,
                                   stderr=err, start_new_session=True)
    process.folder = folder
    return process


@pytest.fixture(scope="session")
def pairs(tmp_path_factory):
    """name -> native_faults.Pair for every model and hmmwv_front mirrored (about a minute on
    two cores), and "vdmcheck": VDMCheck2 running on the native FMUs (or None)."""
    folder = tmp_path_factory.mktemp("native_fmu")
    built = build_pairs(folder)
    process = _vdmcheck_start([built[name].native.path for name in PAIRS], folder)
    built["vdmcheck"] = process
    yield built
    if process is not None and process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        process.wait()


# -- the variables ----------------------------------------------------------------------------------

FIELDS = ("causality", "variability", "initial", "unit", "min", "max", "start", "description")


@pytest.mark.parametrize("name", PAIRS)
def test_the_variables_are_the_python_fmus_less_the_fixed_ones(pairs, name):
    from suspension.model import load_model, mirror
    from suspension_fmu.native_fmu import fixed_by_build

    pair = pairs[name]
    model = load_model(ROOT / "models" / f"{pair.model}.toml")
    if pair.mirrored:
        model = mirror(model, name=f"{model.name}_right")
    fixed = set(fixed_by_build(model))
    assert fixed and fixed <= set(pair.python.vr)
    kept = [v for v in pair.python.md.modelVariables if v.name not in fixed]
    native = pair.native.md.modelVariables
    assert [v.name for v in native] == [v.name for v in kept]
    for a, b in zip(kept, native):
        assert [getattr(a, f) for f in FIELDS] == [getattr(b, f) for f in FIELDS], a.name
    assert [v.valueReference for v in native] == list(range(len(native)))
    assert pair.native.md.modelName == pair.python.md.modelName
    assert pair.native.guid != pair.python.guid
    assert pair.native.md.defaultExperiment.stepSize == pair.python.md.defaultExperiment.stepSize


# -- every case -----------------------------------------------------------------------------------

def sidecar(case):
    return json.loads((CASES / f"{case}.json").read_text())


_ROWS: dict = {}


def rows(case):
    if case not in _ROWS:
        _ROWS[case] = read_csv(str(CASES / f"{case}.csv"))
    return _ROWS[case]


# The mirrored corner (its data is hmmwv_front's, mirrored by the build) takes the short cases
# and the longest random road; its own model takes every case (time: ISO A-D and the sweep are
# 30 s of simulated time per model).
MIRRORED_CASES = ("bump_50mm", "pothole_30mm", "step_5mm", "iso8608_class_E",
                  "spin_0_100kmh_hmmwv_front", "spin_constant_hmmwv_front")


def shipped_cases():
    """(pair, case) for every case that applies to the pair's model (a spin case names it)."""
    out = []
    for path in sorted(CASES.glob("*.json")):
        models = json.loads(path.read_text())["models"]
        out += [(name, path.stem) for name, (model, mirrored) in PAIRS.items()
                if (models is None or model in models)
                and (not mirrored or path.stem in MIRRORED_CASES)]
    return out


def simulate(fmu, case, python_only=False):
    """fmpy.simulate_fmu of a case as `fmpy simulate` runs it (every row a communication point),
    on an instance whose log is kept. Returns (result or the FMICallException, error messages,
    the communication points completed)."""
    side = sidecar(case)
    logger = Logger()
    slave = instantiate(fmu, "case", logger, python_only=python_only)
    finished = []
    try:
        result = simulate_fmu(str(fmu.dir), input=rows(case), stop_time=side["stop_time"],
                              output_interval=side["output_interval"], fmu_instance=slave,
                              model_description=fmu.md,
                              step_finished=lambda time, recorder: finished.append(time) or True)
    except FMICallException as exc:
        result = exc
    finally:
        slave.freeInstance()
    return result, [normalised(text) for text in logger.errors()], finished


def assert_same_run(pair, case, reference, other):
    """`other` (result, errors, points done) gives `reference`'s outputs, or its refusal."""
    (r_py, log_py, done_py), (r_na, log_na, done_na) = reference, other
    beyond = pair.model in sidecar(case)["settings"].get("beyond_reach", []) and not pair.mirrored
    if beyond or isinstance(r_py, Exception) or isinstance(r_na, Exception):
        assert beyond, (log_py[-3:], log_na[-3:])
        assert isinstance(r_py, FMICallException) and isinstance(r_na, FMICallException)
        assert (r_py.function, r_py.status) == (r_na.function, r_na.status) == ("fmi2SetReal", 3)
        assert log_na == log_py and "beyond the reach of the mechanism" in log_py[-1]
        assert done_na == done_py and 0.0 < done_py[-1] < sidecar(case)["stop_time"]
        return 0.0
    assert not log_py and not log_na
    assert r_py.dtype.names == r_na.dtype.names
    assert np.array_equal(r_py["time"], r_na["time"])
    names = list(pair.native.outputs)
    assert list(r_py.dtype.names[1:]) == names
    python = np.column_stack([r_py[n] for n in names])
    native = np.column_stack([r_na[n] for n in names])
    worst = disagreement(pair.native, names, python, native)
    assert worst[0] <= AGREE, worst
    if np.ptp(rows(case)["road.z"]) > 0.0:  # the road moved the wheel
        assert np.ptp(python[:, names.index("travel")]) > 1e-5
    return worst


@pytest.mark.parametrize("name,case", shipped_cases())
def test_every_case_gives_the_python_fmus_outputs(pairs, name, case):
    """The reference is the Python FMU stepping in Python (its hot path off); the Python FMU
    with its hot path and the native FMU both agree with it."""
    pair = pairs[name]
    reference = simulate(pair.python, case, python_only=True)
    for label, fmu in (("hot", pair.python), ("native", pair.native)):
        worst = assert_same_run(pair, case, reference, simulate(fmu, case))
        print(f"{name} {case} {label}: worst difference {worst[0] if worst else 0:.2g} of its unit's scale")


# -- faults ---------------------------------------------------------------------------------------

def fault_cases():
    return [(name, scenario) for name in PAIRS for scenario in SCENARIOS]


def assert_same_record(pair, python: Recorder, native: Recorder):
    """Call by call the same status and messages; the numbers read back to AGREE."""
    for k, (a, b) in enumerate(zip(python.calls, native.calls)):
        assert a == b, (k, a, b)
    assert len(python.calls) == len(native.calls)
    assert [(label, names) for label, names, _ in python.numbers] == \
        [(label, names) for label, names, _ in native.numbers]
    for (label, names, a), (_, _, b) in zip(python.numbers, native.numbers):
        assert (a is None) == (b is None), label
        if a is not None:
            worst = disagreement(pair.native, names, a, b)
            assert worst[0] <= AGREE, (label, worst)


@pytest.mark.parametrize("name,scenario", fault_cases())
def test_faults_are_refused_as_the_python_fmu_refuses_them(pairs, name, scenario):
    """Against the Python FMU stepping in Python: the Python FMU with its hot path, and the
    native FMU."""
    pair = pairs[name]
    function, applies, expected = SCENARIOS[scenario]
    if applies is not None and not applies(pair.native):
        pytest.skip(f"{scenario}: not for {name}")
    reference = play(pair.python, function, python_only=True)
    hot, native = [play(fmu, function) for fmu in pair]
    assert_same_record(pair, reference, hot)
    assert_same_record(pair, reference, native)
    said = "\n".join(text for _, _, messages in native.calls for _, _, text in messages)
    assert [e for e in expected if e not in said] == [], said  # the faults were provoked


@pytest.mark.xfail(strict=True, reason="deliberate: pythonfmu's fmi2GetStatus returns fmi2Error "
                   "('FMI function not supported') and its fmi2GetBooleanStatus(fmi2Terminated) "
                   "fmi2OK with fmi2False; the native FMU answers every status kind it does not "
                   "provide with fmi2Discard, as the standard has it")
def test_status_calls_are_answered_as_the_python_fmu_answers_them(pairs):
    pair = pairs["swing_arm"]
    python, native = [play(fmu, status_calls) for fmu in pair]
    assert python.calls == native.calls


TUNABLE_CHANGES = (  # step -> (names ending so, factor)
    (10, ("stiffness", "table_scale"), 1.2),
    (20, (".bump", ".rebound", "damping"), 0.7),
    (30, ("free_length",), 1.01),
)


def tunable_run(r, change=True):
    names = [v.name for v in r.fmu.variables(causality="parameter") if v.variability == "tunable"]
    r.init({"road.z": 0.01, "wheel.spin": 20.0})
    for k in range(60):
        for at, endings, factor in TUNABLE_CHANGES:
            if k == at and change:
                r.set({n: factor * r.fmu.start(n) for n in names if n.endswith(endings)})
                assert r.status == 0, r.calls[-1]
        r.steps(1, k0=k)
        r.values(f"step {k}")


@pytest.mark.parametrize("name", PAIRS)
def test_tunable_parameters_changed_mid_run_give_the_python_fmus_outputs(pairs, name):
    """Spring stiffness (hmmwv: table_scale), damper rates and tyre stiffness and damping,
    free lengths, changed in three steps: both FMUs agree, and the changes took effect."""
    pair = pairs[name]
    python, native = [play(fmu, tunable_run) for fmu in pair]
    assert_same_record(pair, play(pair.python, tunable_run, python_only=True), python)
    assert_same_record(pair, python, native)
    unchanged = play(pair.native, lambda r: tunable_run(r, change=False))
    names = native.numbers[-1][1]
    assert disagreement(pair.native, names, unchanged.numbers[-1][2], native.numbers[-1][2])[0] > 1e-4
    if name.startswith("hmmwv"):
        assert any(n.endswith("table_scale") for n in pair.native.vr)


# -- FMU states -----------------------------------------------------------------------------------

def driven(fmu, name="states"):
    """An instance 30 steps into a run of the whole interface held with its rates."""
    r = Recorder(fmu, name)
    values = {"road.z": 0.01, "road.dz": 0.05, "wheel.spin": 30.0, "chassis.angvel.z": 0.3,
              "chassis.roll": 0.01, "tyre.Fy": 500.0}
    if "steering.rack_v" in fmu.vr:
        values["steering.rack_v"] = 0.02
    r.init(values)
    r.steps(30)
    return r


def replay(r, k0, n=40):
    rows = []
    for k in range(k0, k0 + n):
        r.steps(1, k0=k)
        rows.append(r.get(r.fmu.outputs))
    assert all(status == 0 for _, status, _ in r.calls), r.calls[-3:]
    return rows


@pytest.mark.parametrize("name", ["swing_arm", "hmmwv_front", "hmmwv_front_right"])
def test_restored_states_replay_bit_identically(pairs, name):
    """get, step on, set, step again: the same numbers to the bit; so from the state's bytes
    deserialized in another instance (serialize - deserialize - serialize gives the same bytes)."""
    fmu = pairs[name].native
    r = driven(fmu)
    state = r.call("getFMUstate")
    first = replay(r, 30)
    r.call("setFMUstate", state)
    again = replay(r, 30)
    assert again == first
    data = r.call("serializeFMUstate", state)
    other = Recorder(fmu, "other")
    try:
        copy = other.call("deSerializeFMUstate", data)
        assert other.status == 0, other.calls[-1]
        assert other.call("serializeFMUstate", copy) == data
        other.call("setFMUstate", copy)
        assert other.status == 0, other.calls[-1]
        assert replay(other, 30) == first  # from Instantiated straight to StepComplete
        other.call("freeFMUstate", copy)
    finally:
        other.free()
        r.free()


def refused(r, data):
    """Deserialize `data`: refused with fmi2Error and one message; the instance steps on."""
    r.call("deSerializeFMUstate", data)
    _, status, messages = r.calls[-1]
    assert status == 3 and len(messages) == 1 and messages[0][0] == 3, r.calls[-1]
    return messages[0][2]


def test_states_of_the_other_fmu_and_corrupt_states_are_refused(pairs):
    pair = pairs["hmmwv_front"]
    python, native = driven(pair.python, "python"), driven(pair.native, "native")
    try:
        b_py = python.call("serializeFMUstate", python.call("getFMUstate"))
        b_na = native.call("serializeFMUstate", native.call("getFMUstate"))
        head_py, body_py = b_py.split(b"\n", 1)
        head_na, body_na = b_na.split(b"\n", 1)
        assert head_py.startswith(b"suspension-fmu-state 1 ") and body_py.startswith(b"{")
        # each refuses the other's, naming both GUIDs
        for r, data, guid in ((native, b_py, pair.python.guid), (python, b_na, pair.native.guid)):
            text = refused(r, data)
            assert f"saved by an FMU with GUID {guid}, not by this FMU" in text, text
        # the other's payload behind this FMU's header line
        assert "a Python FMU's state does not load here" in refused(native, head_na + b"\n" + body_py)
        assert "not UTF-8 JSON" in refused(python, head_py + b"\n" + body_na)
        # corrupt native states: each names what is wrong
        doubles = bytearray(body_na)

        def with_double(index, value):
            data = bytearray(doubles)
            struct.pack_into("<d", data, 8 * index, value)
            return head_na + b"\n" + bytes(data)

        from suspension import kernel
        from suspension_fmu import hot
        z = hot.layout(kernel)[0]["corner_saved"]
        travel = z["Z_HEADER"] + kernel.S["S_S"]
        road = z["Z_HEADER"] + kernel.S["S_SIZE"] + pair.native.vr["road.z"]  # in the values
        corrupt = {
            "cut": (head_na + b"\n" + bytes(doubles[:-8]), "bytes after the header"),
            "magic": (with_double(z["Z_MAGIC"], 0.0), "not a state of the native corner FMU"),
            "count": (with_double(z["Z_NV"], 3.0), "the state holds 3 values"),
            "nan time": (with_double(z["Z_HEADER"], math.nan), "corner[0] = nan"),
            "travel": (with_double(travel, 5.0), "travel +5 m is beyond the reach"),
            "value": (with_double(road, 1e30), "road.z = 1e+30 m: above its maximum"),
            "header": (b"suspension-fmu-state 2" + b_na[22:], "format version '2'"),
            "mode": (b_na.replace(b"StepComplete", b"Fatal", 1), "unknown mode 'Fatal'"),
            "nothing": (b"", "do not start with a header line"),
        }
        for what, (data, says) in corrupt.items():
            assert says in refused(native, data), what
        for what, data in {"cut": b_py[:-10], "garbage": head_py + b"\nxx" + body_py,
                           "nan": b_py.replace(b'"values": [', b'"values": [NaN, ', 1)}.items():
            refused(python, data)
        # refused calls changed nothing: both step on from where they were
        for r in (python, native):
            r.steps(3, k0=30)
            assert all(status == 0 for _, status, _ in r.calls[-3:]), r.calls[-3:]
    finally:
        python.free()
        native.free()


def test_states_of_another_instance_are_refused_as_by_the_python_fmu(pairs):
    pair = pairs["double_wishbone"]
    records = []
    for fmu in pair:
        a, b = driven(fmu, "a"), driven(fmu, "b")
        try:
            state = a.call("getFMUstate")
            b.calls.clear()
            b.call("setFMUstate", state)
            b.call("serializeFMUstate", state)
            b.call("freeFMUstate", state)
            b.steps(2, k0=30)
            records.append(b.calls)
            a.call("freeFMUstate", state)
            assert a.status == 0
        finally:
            a.free()
            b.free()
    assert records[0] == records[1]
    assert [status for _, status, _ in records[1]] == [3, 3, 3, 0, 0]
    assert "is not an FMU state of this instance" in records[1][0][2][0][2]


# -- no Python ------------------------------------------------------------------------------------

def needed(library):
    out = subprocess.run(["readelf", "-d", str(library)], capture_output=True, text=True, check=True)
    return {line.split("[", 1)[1].rstrip("]") for line in out.stdout.splitlines() if "(NEEDED)" in line}


@pytest.mark.skipif(shutil.which("readelf") is None, reason="no readelf")
@pytest.mark.parametrize("name", PAIRS)
def test_the_binary_needs_only_the_c_library(pairs, name):
    fmu = pairs[name].native
    binary = fmu.dir / "binaries" / "linux64" / f"{fmu.id}.so"
    others = set((fmu.dir / "binaries").glob("*/*")) - {binary}
    assert others <= {fmu.dir / "binaries" / "win64" / f"{fmu.id}.dll"}  # tests/test_win64.py
    libraries = needed(binary)
    assert libraries <= ALLOWED_LIBRARIES and "libc.so.6" in libraries, libraries
    files = zipfile.ZipFile(fmu.path).namelist()
    assert not [f for f in files if f.endswith((".py", ".pyc", "python_env.txt"))], files
    assert "resources/corner_fmu.bin" in files


@pytest.fixture(scope="module")
def fmi_host(tmp_path_factory):
    host = tmp_path_factory.mktemp("host") / "fmi_host"
    subprocess.run([CC, "-std=c11", "-O2", "-Wall", "-o", str(host), str(HOST_SOURCE), "-ldl"],
                   check=True)
    return host


HOST_STOP, HOST_STEP = 0.2, 1e-3
HOST_START = {"road.z": 0.01, "road.dz": 0.02, "initial.equilibrium": 0.0, "wheel.spin": 40.0,
              "chassis.angvel.z": 0.4, "chassis.roll": 0.01, "tyre.Fy": 800.0}


def host_run(host, fmu, vrs, out, env):
    start = [f"{fmu.vr[n]}={v!r}" for n, v in HOST_START.items()]
    proc = subprocess.run([str(host), "-q", "-o", ",".join(map(str, vrs)), str(fmu.dir), fmu.id,
                           fmu.guid, str(HOST_STOP), str(HOST_STEP), str(out), *start],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = out.read_text().splitlines()
    return np.array([[float(x) for x in line.split(",")] for line in lines[1:]]), proc.stderr


@pytest.mark.parametrize("name", ["swing_arm", "hmmwv_front_right"])
def test_a_c_host_runs_it_without_python(pairs, fmi_host, tmp_path, name):
    """env -i PATH=/nonexistent: no python3 to find, no Python variable; the dynamic loader
    loads no Python library (LD_DEBUG=libs); every output (64 at a time) is fmpy's, bit for bit."""
    fmu = pairs[name].native
    vrs = fmu.output_vrs
    columns, log = [], ""
    for i in range(0, len(vrs), 64):
        env = {"PATH": "/nonexistent", **({"LD_DEBUG": "libs"} if i == 0 else {})}
        data, stderr = host_run(fmi_host, fmu, vrs[i:i + 64], tmp_path / f"out{i}.csv", env)
        columns.append(data[:, 1:])
        log += stderr
    host = np.column_stack(columns)
    loaded = [line for line in log.splitlines() if "calling init:" in line]
    assert loaded and not [line for line in loaded if "python" in line.lower()
                           or "libstdc++" in line], loaded
    assert any(f"{fmu.id}.so" in line for line in loaded), loaded
    slave = instantiate(fmu, "fmpy", Logger())
    try:
        initialize(slave, fmu, HOST_START)
        rows = run(slave, fmu, HOST_STEP, round(HOST_STOP / HOST_STEP))
    finally:
        slave.freeInstance()
    assert host.shape == rows.shape
    assert np.array_equal(host, rows)
    assert np.ptp(rows[:, fmu.outputs.index("travel")]) > 1e-4  # a transient


@pytest.mark.parametrize("name", PAIRS)
def test_fmpy_validate_finds_nothing(pairs, name):
    assert validate_fmu(str(pairs[name].native.path)) == []


def test_vdmcheck_finds_no_error(pairs):
    """VDMCheck2 (started in the background by the `pairs` fixture) on every native FMU."""
    process = pairs["vdmcheck"]
    required = os.environ.get("REQUIRE_VDMCHECK") == "1"
    if process is None:
        assert not required, "REQUIRE_VDMCHECK=1 but VDMCheck2 needs bash, java, mvn and unzip"
        pytest.skip("VDMCheck2 needs bash, java, mvn and unzip")
    process.wait(timeout=600)
    stdout = (process.folder / "vdmcheck.out").read_text()
    stderr = (process.folder / "vdmcheck.err").read_text()
    if process.returncode == 2:
        assert not required, stderr[-2000:]
        pytest.skip(f"VDMCheck2 could not be fetched or run: {stderr.strip()[-500:]}")
    assert process.returncode == 0, stdout + stderr
    assert stdout.count("No errors found.") == len(PAIRS), stdout


# -- threads --------------------------------------------------------------------------------------

def threaded_inputs(j):
    return lambda k: {"road.z": 0.02 * math.sin(0.01 * (j + 1) * k), "chassis.angvel.z": 0.4,
                      "wheel.spin": 25.0 + j}


def thread_run(fmu, j, n=1500):
    slave = instantiate(fmu, f"thread{j}", Logger())
    try:
        initialize(slave, fmu)
        rows = []
        for k in range(n):
            values = threaded_inputs(j)(k)
            slave.setReal([fmu.vr[name] for name in values], list(values.values()))
            slave.doStep(k * 1e-3, (k + 1) * 1e-3 - k * 1e-3)
            rows.append(slave.getReal(fmu.output_vrs))
        slave.terminate()
    finally:
        slave.freeInstance()
    return rows


@pytest.mark.parametrize("runtime", ["python", "native"])
def test_two_threads_step_as_one_after_the_other(pairs, runtime):
    """Two instances on two threads (the Python FMU's on its hot path: no GIL while stepping)."""
    fmu = getattr(pairs["hmmwv_front"], runtime)
    serial = [thread_run(fmu, j) for j in range(2)]
    threaded = [None, None]

    def work(j):
        threaded[j] = thread_run(fmu, j)

    threads = [threading.Thread(target=work, args=(j,)) for j in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert threaded[0] == serial[0] and threaded[1] == serial[1]
    assert serial[0] != serial[1]


# -- the hot path -----------------------------------------------------------------------------------

def logged(logger, text):
    return [m for _, _, _, m in logger.messages if text in m]


@pytest.mark.parametrize("python_only", [False, True])
def test_the_python_fmu_says_which_path_it_steps_on(pairs, python_only):
    fmu = pairs["double_wishbone"].python
    logger = Logger()
    slave = instantiate(fmu, "hot", logger, python_only=python_only, logging_on=True)
    try:
        slave.setDebugLogging(True, ["logAll"])
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        assert not logged(logger, HOT_ON)  # no corner to hand over before initialization ends
        slave.exitInitializationMode()
        for k in range(5):
            slave.doStep(k * 1e-3, 1e-3)
        state = slave.getFMUstate()  # runs in Python: the state goes back and forth
        slave.doStep(5e-3, 1e-3)
        slave.setFMUstate(state)
        slave.freeFMUstate(state)
        slave.terminate()
    finally:
        slave.freeInstance()
    assert len(logged(logger, HOT_ON)) == (0 if python_only else 1), logger.messages
    assert len(logged(logger, HOT_OFF)) == (1 if python_only else 0), logger.messages
    assert not logger.errors() and not [m for m in logger.messages if m[1] == 1], logger.messages


REFUSED_HAND_OVER = r"""
import json, pathlib, shutil, sys, tempfile
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
sys.path.insert(0, sys.argv[2])
from fmu_helpers import Logger
fmu, work = sys.argv[1], pathlib.Path(sys.argv[3])
first = simulate_fmu(fmu, stop_time=0.01, step_size=1e-3)  # from a folder it then removes
folder = extract(fmu, str(work / "patched"))
hot = next(pathlib.Path(folder, "resources").glob("*/hot.py"))
text = hot.read_text()
marker = "    kernel = slave.core.kernel"
assert marker in text
hot.write_text(text.replace(marker, "    raise RuntimeError('refused for the test')\n" + marker))
tag = "_" + pathlib.Path(folder, "resources", "slavemodule.txt").read_text().strip().rsplit("_", 1)[1]
for name in list(sys.modules):  # the first run imported the FMU's modules (all named ..._<tag>)
    if name.split(".")[0].endswith(tag):
        del sys.modules[name]
md = read_model_description(fmu)
logger = Logger()
slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="refused")
slave.instantiate(callbacks=logger.callbacks, loggingOn=True)
slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode()
slave.exitInitializationMode()
vr = {v.name: v.valueReference for v in md.modelVariables}
rows = []
for k in range(10):
    slave.doStep(k * 1e-3, 1e-3)
    rows.append(slave.getReal([vr["chassis.force.z"], vr["tyre.force.z"]]))
slave.terminate()
slave.freeInstance()
print(json.dumps({"messages": [m[1:] for m in logger.messages], "rows": rows,
                  "first": [first["chassis.force.z"][-1], first["tyre.force.z"][-1]]}))
"""


def test_a_refused_hand_over_is_a_warning_and_the_instance_steps_in_python(pairs, tmp_path):
    """In a child process (it imports a patched copy of the FMU's modules): the warning names
    the reason, nothing else is logged, the outputs are the Python FMU's own, and the host
    survives fmi2FreeInstance (pythonfmu crashed there when a message was queued outside its
    calls)."""
    fmu = pairs["swing_arm"].python
    child = subprocess.run([sys.executable, "-c", REFUSED_HAND_OVER,
                            str(fmu.path), str(ROOT / "tests"), str(tmp_path)],
                           capture_output=True, text=True, timeout=300)
    assert child.returncode == 0, child.stderr[-3000:]
    result = json.loads(child.stdout.strip().splitlines()[-1])
    warnings = [m for status, _, m in result["messages"] if status == 1]
    assert warnings == ["the corner cannot be handed to the compiled step: this instance steps in "
                        "Python (RuntimeError: refused for the test)"], result["messages"]
    assert [m for status, _, m in result["messages"] if status > 1] == []
    reference = simulate_python_only(fmu, 10)
    assert result["rows"][-1] == reference, (result["rows"][-1], reference)
    assert result["first"] == reference  # the first run, on the hot path


def simulate_python_only(fmu, n):
    slave = instantiate(fmu, "reference", Logger(), python_only=True)
    try:
        initialize(slave, fmu)
        for k in range(n):
            slave.doStep(k * 1e-3, 1e-3)
        values = slave.getReal([fmu.vr["chassis.force.z"], fmu.vr["tyre.force.z"]])
        slave.terminate()
    finally:
        slave.freeInstance()
    return values
