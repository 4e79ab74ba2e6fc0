"""The built FMUs as hosts see them: fmpy (in this process) and a plain C master (tests/host).

The three shipped models are built once per session into a temporary folder (about 30 s: the
steered models' travel x rack tables take several seconds each) and unzipped once; every test
drives them through the FMI 2.0 C API (the project's shim in front of pythonfmu's binary).
Inputs are piecewise constant on the communication grid, or carried on with their rates
(road.dz, chassis velocities and accelerations, rack_v, ...) where a test sets those.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
HOST_SOURCE = ROOT / "tests" / "host" / "fmi_host.c"
if str(ROOT / "fmu_src") not in sys.path:
    sys.path.insert(0, str(ROOT / "fmu_src"))

from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmu_helpers import (FMI2_ERROR, Logger, chassis_motion, drive, drive_alone, initialize, instantiate,  # noqa: E402
                         held_motion, outputs, road_step, run, simulate_alone, steered, unpack,
                         vdmcheck)
from suspension_fmu.build import build_fmu  # noqa: E402

MODEL_NAMES = ("swing_arm", "double_wishbone", "hmmwv_front")
STEERED = ("double_wishbone", "hmmwv_front")
H = 1e-3  # communication step (s), the FMUs' default experiment step
BUMP = 0.02  # road step height (m), within every model's travel
CC = os.environ.get("CC", "cc")


def quiet(*_):
    pass


@pytest.fixture(params=MODEL_NAMES)
def fmu(request, fmus):
    return fmus[request.param]


@pytest.fixture(scope="session")
def dw(fmus):
    return fmus["double_wishbone"]


def suspension_mass(fmu):
    return sum(fmu.start(v.name) for v in fmu.variables(suffix=".mass", causality="parameter"))


def column(fmu, rows, name):
    return rows[:, fmu.outputs.index(name)]


# -- 1. model description -------------------------------------------------------------------

def test_validate_fmu_finds_no_problem(fmu):
    assert validate_fmu(str(fmu.path)) == []


def test_model_description_sections(fmu):
    md = read_model_description(str(fmu.path))
    used = {v.unit for v in md.modelVariables if v.type == "Real" and v.unit}
    defined = {u.name for u in md.unitDefinitions}
    assert used and used <= defined, used - defined
    de = md.defaultExperiment
    assert de is not None and de.tolerance is not None
    assert tuple(float(x) for x in (de.startTime, de.stopTime, de.stepSize)) == (0.0, 1.0, H)
    output_names = [v.name for v in md.modelVariables if v.causality == "output"]
    assert [o.variable.name for o in md.outputs] == output_names
    assert set(output_names) <= {u.variable.name for u in md.initialUnknowns}
    assert [v.name for v in md.modelVariables if not (v.description or "").strip()] == []
    assert md.coSimulation.canHandleVariableCommunicationStepSize


def test_every_real_has_a_unit(fmu):
    md = read_model_description(str(fmu.path))
    assert [v.name for v in md.modelVariables if v.type == "Real" and not v.unit] == []


def test_vdmcheck_finds_no_error(fmus):
    """The FMUs of the 6-DOF interface (chassis pose and motion, rack, wheel load, wheel state)."""
    out = vdmcheck(*(fmus[name].path for name in MODEL_NAMES))
    assert out.count("No errors found.") == len(MODEL_NAMES), out


def test_steered_fmus_have_the_steering_interface(fmus):
    for name in MODEL_NAMES:
        fmu = fmus[name]
        names = set(fmu.vr)
        rack = {"steering.rack", "steering.rack_v", "steering.rack_a", "steering.rack_force"}
        assert rack <= names if name in STEERED else not rack & names, name
        assert not any(n.startswith("chassis.heave") for n in names), name
        for prefix in ("chassis.pos.", "chassis.vel.", "chassis.acc.", "chassis.angvel.",
                       "chassis.angacc.", "wheel_load.force.", "wheel_load.moment.", "wheel.pos.",
                       "wheel.vel.", "wheel.angvel.", "wheel.axis.", "tyre.contact."):
            assert {prefix + c for c in "xyz"} <= names, (name, prefix)
        assert {f"wheel.rotation.{r}{c}" for r in "xyz" for c in "xyz"} <= names
        assert {"chassis.roll", "chassis.pitch", "chassis.yaw", "tyre.external"} <= names
        assert fmu.start("chassis.pos.z") > 0.0  # the ride height above a road at Z = 0


# -- 2. reproducible builds ------------------------------------------------------------------

def test_same_model_builds_byte_identical_fmu(fmus):
    first, again = fmus["double_wishbone"], fmus["double_wishbone.again"]
    assert first.path != again.path
    with zipfile.ZipFile(first.path) as a, zipfile.ZipFile(again.path) as b:
        assert a.namelist() == b.namelist()
        assert [n for n in a.namelist() if a.read(n) != b.read(n)] == []
    assert first.path.read_bytes() == again.path.read_bytes()
    assert first.guid == again.guid


def test_changed_model_changes_guid(dw, tmp_path):
    text = (MODELS / "double_wishbone.toml").read_text()
    changed, n = re.subn(r"(stiffness\s*=\s*\{ value = )80000\.0", r"\g<1>85000.0", text)
    assert n == 1
    model = tmp_path / "double_wishbone.toml"
    model.write_text(changed)
    other = read_model_description(str(build_fmu(model, tmp_path / "dist", progress=quiet)))
    assert other.guid != dw.guid
    start = {v.name: v.start for v in other.modelVariables}
    assert float(start["spring.stiffness"]) == 85000.0 and dw.start("spring.stiffness") == 80000.0


# -- 3. fmpy.simulate_fmu with a road step ---------------------------------------------------

def test_road_step_static_balance_and_settling(fmu):
    t_step = 0.2
    signal = np.array([(0.0, 0.0), (t_step, 0.0), (t_step, BUMP), (1.0, BUMP)],
                      dtype=[("time", float), ("road.z", float)])
    names = ["tyre.force.z", "chassis.force.z", "travel"]
    r = simulate_fmu(str(fmu.dir), input=signal, stop_time=1.0, step_size=H, output_interval=H,
                     output=names)
    assert len(r) == 1001 and r["time"][-1] == pytest.approx(1.0)
    tyre, chassis = r["tyre.force.z"], r["chassis.force.z"]
    before = r["time"] < t_step - 1e-9
    weight = suspension_mass(fmu) * fmu.start("gravity")
    assert weight > 0.0
    # at rest before the step: road load = load on the chassis + the corner's weight
    np.testing.assert_allclose(tyre[before], chassis[before] + weight, rtol=1e-9)
    assert np.ptp(tyre[before]) <= 1e-9 * tyre[0] and tyre[0] > weight
    # after the step: higher, settled, at the static equilibrium on the raised road
    static_after = simulate_alone(fmu, H, 0, start_values={"road.z": BUMP})[0]
    expected = static_after[fmu.outputs.index("tyre.force.z")]
    last = r["time"] > 0.9
    assert tyre[-1] > tyre[0] * 1.01
    assert np.ptp(tyre[last]) <= 1e-6 * (expected - tyre[0])
    assert tyre[-1] == pytest.approx(expected, rel=1e-8)
    np.testing.assert_allclose(tyre[last], chassis[last] + weight, rtol=1e-8)


# -- 4. the plain C host ---------------------------------------------------------------------

@pytest.fixture(scope="session")
def c_host(tmp_path_factory):
    if shutil.which(CC) is None:
        pytest.skip(f"no C compiler ('{CC}') for the C host")
    host = tmp_path_factory.mktemp("c_host") / "fmi_host"
    subprocess.run([CC, "-std=c11", "-O2", "-Wall", "-o", str(host), str(HOST_SOURCE), "-ldl"],
                   check=True)
    return host


def host_columns(c_host, fmu, stop, assignments, tmp_path, tag, options=()):
    """The C host's run of every output (64 value references a run), as (time, rows)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "LD_LIBRARY_PATH")}
    vrs = fmu.output_vrs
    columns, time = [], None
    for i in range(0, len(vrs), 64):  # the host reads at most 64 value references
        out = tmp_path / f"{tag}{i}.csv"
        proc = subprocess.run(
            [str(c_host), "-q", *options, "-o", ",".join(map(str, vrs[i:i + 64])), str(fmu.dir),
             fmu.id, fmu.guid, str(stop), str(H), str(out), *assignments],
            env=env, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        lines = out.read_text().splitlines()
        assert lines[0].split(",") == ["time"] + [str(v) for v in vrs[i:i + 64]]
        data = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
        time = data[:, 0]
        columns.append(data[:, 1:])
    return time, np.hstack(columns)


def test_c_host_matches_fmpy(dw, c_host, tmp_path):
    """Start values only (the whole interface held with its rates: a turning, rolling chassis,
    a rising road, a moving rack) through the C host and fmpy.simulate_fmu."""
    stop = 0.3
    # released out of equilibrium
    start_values = {**held_motion(dw), "road.z": 0.01, "initial.equilibrium": 0.0}
    vr = dw.vr
    assignments = [f"{vr[name]}={value!r}" for name, value in start_values.items()]
    names = dw.outputs
    time, host = host_columns(c_host, dw, stop, assignments, tmp_path, "out")
    r = simulate_fmu(str(dw.dir), start_values=start_values, stop_time=stop, output_interval=H,
                     output=names)
    ref = np.column_stack([r[name] for name in names])
    assert host.shape == ref.shape == (301, len(names))
    np.testing.assert_allclose(time, r["time"], rtol=0, atol=1e-12)
    travel = column(dw, ref, "travel")
    assert np.ptp(travel) > 1e-3  # a transient, not a constant
    peak = np.max(np.abs(ref), axis=0)
    assert np.all(np.abs(host - ref) <= 1e-12 * np.maximum(peak, 1e-300)), \
        np.max(np.abs(host - ref) / np.maximum(peak, 1e-300))
    for name in ("toe", "wheel.pos.y", "wheel.angvel.z", "steering.rack_force"):
        assert np.ptp(column(dw, ref, name)) > 1e-6, name  # the held motion moved them


def write_inputs(path, fmu, inputs, n):
    """The C host's -i file of inputs(k), k = 0 .. n-1 (tests/host/fmi_host.c)."""
    names = list(inputs(0))
    lines = ["time," + ",".join(str(fmu.vr[name]) for name in names)]
    for k in range(n):
        values = inputs(k)
        assert list(values) == names
        lines.append(",".join([repr(k * H)] + [repr(float(values[name])) for name in names]))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_c_host_gives_fmpys_outputs_bit_for_bit_with_the_full_interface(dw, c_host, tmp_path):
    """Every input set before every step (tests/fmu_helpers.py chassis_motion: a turning,
    rolling, pitching, heaving chassis, a road bump, a spinning wheel, a steering sweep, tyre
    forces and a wheel load): the C host and fmpy give the same bits."""
    n = 400
    motion = chassis_motion(dw, H)
    file = write_inputs(tmp_path / "inputs.csv", dw, motion, n)
    start = [f"{dw.vr[name]}={float(value)!r}" for name, value in motion(0).items()]
    time, host = host_columns(c_host, dw, n * H, start, tmp_path, "full", options=("-i", str(file)))
    ref = drive_alone(dw, H, n, motion, "full")
    assert host.shape == ref.shape == (n + 1, len(dw.outputs))
    np.testing.assert_array_equal(time, [k * H for k in range(n + 1)])
    assert np.ptp(column(dw, ref, "travel")) > 1e-2
    assert np.ptp(column(dw, ref, "toe")) > 0.1  # steered: rad
    assert host.tobytes() == ref.tobytes(), np.max(np.abs(host - ref))


C_HOST_FAULTS = {
    # id: (start values, replacement values for the re-run after fmi2Reset, the failing call,
    #      words of the logged error)
    "angvel_nan": ({"chassis.angvel.z": math.nan}, {"chassis.angvel.z": 0.3}, "fmi2SetReal",
                   ["fmi2SetReal", "chassis.angvel.z = nan", "finite"]),
    "angvel_beyond": ({"chassis.angvel.z": -150.0}, {"chassis.angvel.z": -0.3}, "fmi2SetReal",
                      ["chassis.angvel.z = -150 rad/s", "below its minimum -100 rad/s"]),
    "pitch_beyond_half_pi": ({"chassis.pitch": 1.6}, {"chassis.pitch": 0.05}, "fmi2SetReal",
                             ["chassis.pitch = 1.6 rad", "above its maximum 1.5708 rad"]),
    "rack_beyond_range": ({"steering.rack": -0.06}, {"steering.rack": -0.05}, "fmi2SetReal",
                          ["steering.rack = -0.06 m", "below its minimum -0.055 m"]),
    # 0.05 m + 0.8 m/s x t leaves the rack range (+-0.055 m) in the step from 6 ms
    "rack_leaves_range_in_step": ({"steering.rack": 0.05, "steering.rack_v": 0.8},
                                  {"steering.rack_v": 0.0}, "fmi2DoStep",
                                  ["fmi2DoStep", "t = 0.006 s", "rack +0.055", "beyond the rack range",
                                   "+0.055 m)"]),
}


@pytest.mark.parametrize("case", list(C_HOST_FAULTS))
def test_c_host_gets_fmi2error_for_new_input_faults_and_a_fresh_run_after_reset(dw, c_host, tmp_path,
                                                                                  case):
    """The plain C master: the refused call returns fmi2Error with the message; the host's -r
    then resets the instance and runs again with good values, which gives what a fresh host
    run with those values gives, byte for byte."""
    start, replacement, call, words = C_HOST_FAULTS[case]
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "LD_LIBRARY_PATH")}
    vr = dw.vr
    vrs = ",".join(str(v) for v in dw.output_vrs[:64])
    stop = 0.05

    def host(out, values, *options):
        assignments = [f"{vr[name]}={value!r}" for name, value in values.items()]
        return subprocess.run([str(c_host), *options, "-o", vrs, str(dw.dir), dw.id, dw.guid,
                               str(stop), str(H), str(out), *assignments], env=env,
                              capture_output=True, text=True, timeout=120)

    retry = [arg for name, value in replacement.items() for arg in ("-r", f"{vr[name]}={value!r}")]
    faulty = host(tmp_path / "faulty.csv", start, *retry)
    assert faulty.returncode == 0, faulty.stderr
    err = faulty.stderr
    assert f"CALL {call} inst0 returned fmi2Error" in err, err
    logged = [line for line in err.splitlines() if line.startswith("LOG inst0 fmi2Error")]
    assert len(logged) == 1, err
    for word in words:
        assert word in logged[0], (word, logged[0])
    assert "RESET all instances; running again" in err
    fresh = host(tmp_path / "fresh.csv", {**start, **replacement})
    assert fresh.returncode == 0 and "fmi2Error" not in fresh.stderr, fresh.stderr
    assert (tmp_path / "faulty.csv").read_bytes() == (tmp_path / "fresh.csv").read_bytes()
    assert len((tmp_path / "fresh.csv").read_text().splitlines()) == 2 + round(stop / H)


# -- 5. several FMUs and instances in one process --------------------------------------------

N5 = 300
ROAD5 = road_step(50, BUMP)


def run_interleaved(pairs, n, road):
    """Initialize every (fmu, name) instance, then step them in turn; rows per instance."""
    slaves = [(fmu, instantiate(fmu, name)) for fmu, name in pairs]
    try:
        for fmu, slave in slaves:
            initialize(slave, fmu)
        rows = [[outputs(slave, fmu)] for fmu, slave in slaves]
        for k in range(n):
            for (fmu, slave), r in zip(slaves, rows):
                slave.setReal([fmu.vr["road.z"]], [road(k)])
                slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=(k + 1) * H - k * H)
                r.append(outputs(slave, fmu))
        for _, slave in slaves:
            slave.terminate()
    finally:
        for _, slave in slaves:
            slave.freeInstance()
    return [np.array(r) for r in rows]


def test_models_and_instances_in_one_process_match_alone(fmus):
    alone = {name: simulate_alone(fmus[name], H, N5, ROAD5) for name in MODEL_NAMES}
    pairs = [(fmus["double_wishbone"], "dw0"), (fmus["hmmwv_front"], "hm"),
             (fmus["double_wishbone"], "dw1"), (fmus["swing_arm"], "sa")]
    together = run_interleaved(pairs, N5, ROAD5)
    for (fmu, _), rows in zip(pairs, together):
        np.testing.assert_array_equal(rows, alone[fmu.name])
    assert not np.array_equal(alone["double_wishbone"][-1], alone["hmmwv_front"][-1])


CHILD_BUILD = textwrap.dedent('''
    import sys
    src, model, out = sys.argv[1:4]
    sys.path.insert(0, src)
    import suspension, suspension_fmu
    assert suspension.__file__.startswith(src) and suspension_fmu.__file__.startswith(src)
    from suspension_fmu.build import build_fmu
    print(build_fmu(model, out, progress=lambda *a: None))
''')


@pytest.fixture(scope="session")
def modified_core_fmu(tmp_path_factory):
    """double_wishbone built in a child process from a copy of fmu_src/ whose corner.py has one
    more comment line: a different source digest, so differently named vendored modules."""
    work = tmp_path_factory.mktemp("modified_core")
    src = work / "fmu_src"
    for package in ("suspension", "suspension_fmu"):
        shutil.copytree(ROOT / "fmu_src" / package, src / package,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    corner = src / "suspension" / "corner.py"
    corner.write_text(corner.read_text() + "# a harmless comment: this copy is tests/test_fmu.py's\n")
    proc = subprocess.run([sys.executable, "-c", CHILD_BUILD, str(src),
                           str(MODELS / "double_wishbone.toml"), str(work / "dist")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return unpack(Path(proc.stdout.strip().splitlines()[-1]), work / "unzipped")


def test_fmu_of_modified_core_runs_beside_the_normal_one(dw, modified_core_fmu):
    def vendored(fmu):
        return {p.name for p in (fmu.dir / "resources").iterdir()
                if p.is_dir() and p.name.startswith("suspension")}

    normal, modified = vendored(dw), vendored(modified_core_fmu)
    assert len(normal) == len(modified) == 2  # suspension_<tag>, suspension_fmu_<tag>
    assert normal.isdisjoint(modified)
    assert modified_core_fmu.guid != dw.guid
    alone = simulate_alone(dw, H, N5, ROAD5)
    rows = run_interleaved([(dw, "normal"), (modified_core_fmu, "modified")], N5, ROAD5)
    np.testing.assert_array_equal(rows[0], alone)
    np.testing.assert_array_equal(rows[1], alone)  # only a comment differs


# -- 6. faults: fmi2Error, a message that says what is wrong, usable after reset -------------

N6, K6 = 100, 20  # reference run length; steps taken before the fault
ROAD6 = road_step(10, BUMP)


def _max_travel(fmu):
    (var,) = fmu.variables(prefix="initial.travel")
    return f"{float(var.max):.6g}"


def _min(fmu, name):
    (var,) = fmu.variables(prefix=name, suffix=name)
    return f"{float(var.min):.6g}"


FAULTS = {
    # id: (before initialization?, call, words the message must contain)
    "road_nan": (False, lambda s, f: s.setReal([f.vr["road.z"]], [math.nan]),
                 lambda f: ["road.z", "nan", "finite"]),
    "spin_inf": (False, lambda s, f: s.setReal([f.vr["wheel.spin"]], [math.inf]),
                 lambda f: ["wheel.spin", "inf", "finite"]),
    "road_beyond_reach": (False, lambda s, f: s.setReal([f.vr["road.z"]], [1.0]),
                          lambda f: ["road.z", "1 m", _max_travel(f)]),
    "negative_step": (False, lambda s, f: s.doStep(currentCommunicationPoint=K6 * H,
                                                   communicationStepSize=-H),
                      lambda f: ["communication step", "-0.001", "positive"]),
    "zero_step": (False, lambda s, f: s.doStep(currentCommunicationPoint=K6 * H,
                                               communicationStepSize=0.0),
                  lambda f: ["communication step", "0.0 s", "positive"]),
    "wrong_time": (False, lambda s, f: s.doStep(currentCommunicationPoint=0.5,
                                                communicationStepSize=H),
                   lambda f: ["fmi2DoStep", "t = 0.5 s", f"at t = {K6 * H:g}"]),
    "parameter_out_of_range": (True, lambda s, f: s.setReal([f.vr["tyre.stiffness"]], [-1.0]),
                               lambda f: ["tyre.stiffness", "-1", f"minimum {_min(f, 'tyre.stiffness')} N/m"]),
    "fixed_parameter_after_init": (False, lambda s, f: s.setReal([f.vr["gravity"]], [9.0]),
                                   lambda f: ["gravity", "fixed parameter"]),
    # the inputs of the 6-DOF chassis and the rack
    "angvel_nan": (False, lambda s, f: s.setReal([f.vr["chassis.angvel.z"]], [math.nan]),
                   lambda f: ["chassis.angvel.z", "nan", "finite"]),
    "angvel_beyond_range": (False, lambda s, f: s.setReal([f.vr["chassis.angvel.z"]], [250.0]),
                            lambda f: ["chassis.angvel.z", "250 rad/s", "maximum 100 rad/s"]),
    "pitch_beyond_half_pi": (False, lambda s, f: s.setReal([f.vr["chassis.pitch"]], [-1.6]),
                             lambda f: ["chassis.pitch", "-1.6 rad", "minimum -1.5708 rad"]),
    "rack_beyond_range": (False, lambda s, f: s.setReal([f.vr["steering.rack"]], [0.07]),
                          lambda f: ["steering.rack", "0.07 m", "maximum 0.055 m"]),
    "rack_beyond_range_before_init": (True, lambda s, f: s.setReal([f.vr["steering.rack"]], [-0.0551]),
                                      lambda f: ["steering.rack", "-0.0551 m", "minimum -0.055 m"]),
}


@pytest.fixture(scope="module")
def dw_reference(dw):
    return simulate_alone(dw, H, N6, ROAD6)


@pytest.mark.parametrize("case", list(FAULTS))
def test_fault_is_fmi2error_with_message_then_reset_runs_like_new(dw, dw_reference, case):
    before_init, call, words = FAULTS[case]
    logger = Logger()
    slave = instantiate(dw, f"fault_{case}", logger)
    try:
        if not before_init:
            initialize(slave, dw)
            run(slave, dw, H, K6, ROAD6)
        logger.clear()
        with pytest.raises(FMICallException) as info:
            call(slave, dw)
        assert info.value.status == FMI2_ERROR
        errors = logger.errors()
        assert len(errors) == 1, logger.messages
        for word in words(dw):
            assert word in errors[0], (word, errors[0])
        # still usable: the refused value or step left the instance as it was
        if before_init:
            initialize(slave, dw)
            assert slave.getReal([dw.vr["tyre.stiffness"]]) == [dw.start("tyre.stiffness")]
            np.testing.assert_array_equal(run(slave, dw, H, K6, ROAD6), dw_reference[:K6 + 1])
        else:
            more = run(slave, dw, H, 5, ROAD6, k0=K6)
            np.testing.assert_array_equal(more, dw_reference[K6:K6 + 6])
        assert logger.errors() == errors
        # after fmi2Reset: exactly a fresh instance
        slave.reset()
        initialize(slave, dw)
        np.testing.assert_array_equal(run(slave, dw, H, N6, ROAD6), dw_reference)
        slave.terminate()
    finally:
        slave.freeInstance()


# -- 7. FMU state ----------------------------------------------------------------------------

def test_get_set_and_serialize_state_replay_bit_identically(fmu):
    cs = fmu.md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    road, k0, n = road_step(10, BUMP), 50, 100
    slave = instantiate(fmu, "state")
    fresh = None
    try:
        initialize(slave, fmu)
        run(slave, fmu, H, k0, road)  # in the transient after the step
        state = slave.getFMUstate()
        first = run(slave, fmu, H, n, road, k0=k0)
        slave.setFMUstate(state)
        replay = run(slave, fmu, H, n, road, k0=k0)
        assert np.ptp(column(fmu, first, "travel")) > 1e-4
        assert first.tobytes() == replay.tobytes()
        blob = slave.serializeFMUstate(state)
        slave.freeFMUstate(state)
        assert len(blob) > 0

        fresh = instantiate(fmu, "fresh")  # instantiated only, never initialized
        restored = fresh.deSerializeFMUstate(blob)
        fresh.setFMUstate(restored)
        fresh.freeFMUstate(restored)
        continued = run(fresh, fmu, H, n, road, k0=k0)
        assert first.tobytes() == continued.tobytes()
    finally:
        slave.freeInstance()
        if fresh is not None:
            fresh.freeInstance()


# -- 8. variable communication steps ---------------------------------------------------------

def test_1ms_and_10ms_steps_agree(fmu):
    fine = simulate_alone(fmu, 1e-3, 1000, road_step(100, BUMP))  # step at t = 0.1 s
    coarse = simulate_alone(fmu, 1e-2, 100, road_step(10, BUMP))
    shared = fine[::10]
    assert shared.shape == coarse.shape
    peak = np.max(np.abs(fine), axis=0)
    error = np.abs(shared - coarse)
    assert np.ptp(column(fmu, fine, "travel")) > 1e-3
    worst = int(np.argmax(error.max(axis=0) / np.maximum(peak, 1e-300)))
    assert np.all(error <= 1e-6 * peak + 1e-12), (
        fmu.outputs[worst], error.max(axis=0)[worst], peak[worst])


# -- 9. parameters ---------------------------------------------------------------------------

def test_tyre_stiffness_sets_static_deflection(fmu):
    """The static tyre deflection is load / stiffness, and the load is what the corner weighs at
    design travel. Since the 6-DOF interface the ride height is an input (the start of
    chassis.pos.z is the build's, for the shipped tyre): a stiffer tyre carries the chassis
    lower by the smaller deflection, load/k0 - load/k1, to rest at design travel again."""
    k0 = fmu.start("tyre.stiffness")
    k1 = 2.5 * k0
    z0 = fmu.start("chassis.pos.z")
    w0 = simulate_alone(fmu, H, 0)[0][fmu.outputs.index("tyre.force.z")]
    ride = {k0: z0, k1: z0 + w0 / k0 - w0 / k1}
    rows = {k: simulate_alone(fmu, H, 20, start_values={"tyre.stiffness": k,
                                                        "chassis.pos.z": ride[k]})
            for k in (k0, k1)}
    load = {k: column(fmu, r, "tyre.force.z") for k, r in rows.items()}
    deflection = {k: column(fmu, r, "tyre.deflection") for k, r in rows.items()}
    for k in (k0, k1):
        np.testing.assert_allclose(deflection[k], load[k] / k, rtol=1e-9)
    np.testing.assert_allclose(load[k1], load[k0], rtol=1e-9)  # the static load is the weight
    assert deflection[k1][-1] == pytest.approx(deflection[k0][-1] * k0 / k1, rel=1e-9)
    assert deflection[k0][-1] > 1e-3
    for k in (k0, k1):  # at rest at design travel
        assert np.max(np.abs(column(fmu, rows[k], "travel"))) <= 1e-9


def test_hardpoint_rebuilds_kinematics(dw, tmp_path):
    name, dz = "hardpoints.C.z", 0.010  # upper ball joint 10 mm higher
    z = dw.start(name)
    changed = simulate_alone(dw, H, 300, ROAD5, start_values={name: z + dz})
    normal = simulate_alone(dw, H, 300, ROAD5)
    assert np.all(np.isfinite(changed))
    ratio = column(dw, changed, "spring.motion_ratio")[0], column(dw, normal, "spring.motion_ratio")[0]
    assert abs(ratio[0] - ratio[1]) > 1e-3 * ratio[1]
    camber = column(dw, changed, "camber")[-1], column(dw, normal, "camber")[-1]
    assert abs(camber[0] - camber[1]) > 1e-5  # rad, after 20 mm of bump
    # the same as an FMU built from a model file with that hardpoint moved
    text = (MODELS / "double_wishbone.toml").read_text()
    moved, n = re.subn(r"^(C\s*=\s*\{ value = \[0\.0, 0\.590, )0\.135\]",
                       rf"\g<1>{z + dz!r}]", text, flags=re.M)
    assert n == 1
    model = tmp_path / "double_wishbone.toml"
    model.write_text(moved)
    built = unpack(build_fmu(model, tmp_path / "dist", progress=quiet), tmp_path / "unzipped")
    assert built.start(name) == z + dz
    # The same inputs: the start of chassis.pos.z is the ride height each build solves for its
    # own geometry (the moved ball joint changes the static load a little), so give the one
    # the parameter change ran with.
    assert built.start("chassis.pos.z") != dw.start("chassis.pos.z")
    from_file = simulate_alone(built, H, 300, ROAD5,
                               start_values={"chassis.pos.z": dw.start("chassis.pos.z")})
    peak = np.max(np.abs(changed), axis=0)
    assert np.all(np.abs(from_file - changed) <= 1e-9 * peak + 1e-12)


# -- 10. through the FMU: the core's outputs under the full interface ------------------------

def core_outputs(fmu, model_name, inputs, n):
    """`suspension.corner.Corner` driven as the FMU drives it: the start inputs, rest in relative
    equilibrium, then inputs(k) set before each step; rows of the FMU's outputs."""
    from conftest import corner
    from suspension_fmu.interface import INPUTS

    core = corner(model_name)
    core.set_inputs({INPUTS[name]: value for name, value in inputs(0).items()})
    core.set_state(t=0.0, travel=0.0, rate=0.0)
    core.set_state(travel=core.equilibrium())
    positions = [core.output_names.index(name) for name in fmu.outputs]
    rows = [core.output_values()]
    for k in range(n):
        core.set_inputs({INPUTS[name]: value for name, value in inputs(k).items()})
        core.advance(core.t + ((k + 1) * H - k * H))  # the FMU's end of step: t + step size
        rows.append(core.output_values())
    return np.array(rows)[:, positions]


def test_fmu_gives_the_cores_outputs_under_the_full_interface(dw):
    """A turning, rolling chassis with a bump, a spinning wheel and a steering sweep
    (fmu_helpers.chassis_motion) on the steered double_wishbone: fmpy through the FMU and the
    core directly agree to 1e-12 of each output's peak."""
    n = 500
    motion = chassis_motion(dw, H)
    fmu_rows = drive_alone(dw, H, n, motion, "through")
    core_rows = core_outputs(dw, "double_wishbone", motion, n)
    assert fmu_rows.shape == core_rows.shape == (n + 1, len(dw.outputs))
    # the motion reaches every part of the interface
    for name, least in (("travel", 0.02), ("toe", 0.3), ("steering.rack_force", 100.0),
                        ("wheel.angvel.z", 1.0), ("wheel.pos.y", 0.5), ("tyre.force.z", 2000.0),
                        ("chassis.force.y", 1000.0), ("wheel.rotation.xy", 0.3)):
        assert np.ptp(column(dw, fmu_rows, name)) > least, name
    peak = np.max(np.abs(core_rows), axis=0)
    error = np.abs(fmu_rows - core_rows)
    worst = int(np.argmax(error.max(axis=0) / np.maximum(peak, 1e-300)))
    assert np.all(error <= 1e-12 * peak), (dw.outputs[worst], error.max(axis=0)[worst], peak[worst])


# -- 11. the external tyre (tyre.external = 1) -----------------------------------------------

def joint_outputs(fmu):
    """Joint, chassis and rack reactions: name -> the names of its vector (itself for the rack)."""
    groups = {}
    for name in fmu.outputs:
        base, _, axis = name.rpartition(".")
        if base.endswith((".force", ".moment")) and not base.startswith("tyre.") and axis in "xyz":
            groups.setdefault(base, []).append(name)
    if "steering.rack_force" in fmu.outputs:
        groups["steering.rack_force"] = ["steering.rack_force"]
    return groups


def test_external_tyre_load_equal_to_the_static_tyre_force_gives_the_same_rest(fmu):
    """tyre.external = 1 and wheel_load.force.z = the built-in tyre's static force: the same
    static equilibrium travel (to 1e-9 of the travel range) and the same joint forces and
    moments (to 1e-9 of each vector's magnitude) as the built-in tyre at rest; the built-in
    tyre's force stays 0."""
    builtin = simulate_alone(fmu, H, 20)
    f0 = column(fmu, builtin, "tyre.force.z")[0]
    assert f0 > 100.0
    external = simulate_alone(fmu, H, 20,
                              start_values={"tyre.external": 1.0, "wheel_load.force.z": f0})
    assert np.all(column(fmu, external, "tyre.force.z") == 0.0)
    s_max = float(fmu.variables(prefix="initial.travel")[0].max)
    for rows in (builtin, external):  # at rest
        travel = column(fmu, rows, "travel")
        assert np.max(np.abs(travel - column(fmu, builtin, "travel")[0])) <= 1e-9 * s_max
    groups = joint_outputs(fmu)
    assert len(groups) >= 4
    vectors = {base: [np.column_stack([column(fmu, rows, n) for n in names])
                      for rows in (builtin, external)]
               for base, names in groups.items()}
    magnitude = {base: np.max(np.linalg.norm(a, axis=1)) for base, (a, _) in vectors.items()}
    # A reaction that is next to nothing (a spherical joint's moment, 1e-27 N.m; the spin
    # bearing's, rounding of the rest state) is measured against a thousandth of the corner's
    # largest reaction of its kind.
    largest = {kind: max(m for b, m in magnitude.items() if b.endswith(kind))
               for kind in (".force", ".moment")}
    assert largest[".force"] > 0.5 * f0
    for base, (a, b) in vectors.items():
        kind = ".moment" if base.endswith(".moment") else ".force"  # the rack force: a force
        scale = max(magnitude[base], 1e-3 * largest.get(kind, largest[".force"]))
        assert np.all(np.abs(a - b) <= 1e-9 * scale), (base, np.max(np.abs(a - b)), scale)
    def both(name):
        return column(fmu, external, name), column(fmu, builtin, name)

    deflection = both("tyre.deflection")  # the road is still there for tyre.deflection
    assert np.max(np.abs(deflection[0] - deflection[1])) <= 1e-9 * s_max
    assert np.array_equal(*both("tyre.contact.z"))


def test_external_tyre_takes_a_road_beyond_reach(fmu):
    """The reach of the road is the built-in tyre's matter: with tyre.external = 1 a road far
    above the wheel is accepted, before and after initialization, in one call with
    tyre.external in either order; with the built-in tyre it is refused, and switching back
    to it with that road is refused too. road.z then moves only tyre.deflection and
    tyre.contact.z."""
    s_max = float(fmu.variables(prefix="initial.travel")[0].max)
    far = 1.0  # m: far beyond any model's reach
    vr_road, vr_ext = fmu.vr["road.z"], fmu.vr["tyre.external"]
    logger = Logger()
    slaves = [instantiate(fmu, f"reach{i}", logger) for i in range(3)]
    try:
        builtin = slaves[0]
        logger.clear()
        with pytest.raises(FMICallException):
            builtin.setReal([vr_road], [far])
        (error,) = logger.errors()
        assert "road.z" in error and "reach" in error and f"{s_max:.6g}" in error, error
        logger.clear()
        slaves[1].setReal([vr_road, vr_ext], [far, 1.0])  # one call: judged on the result
        slaves[2].setReal([vr_ext, vr_road], [1.0, far])
        assert logger.errors() == []
        with pytest.raises(FMICallException):  # back to the built-in tyre with that road
            slaves[1].setReal([vr_ext], [0.0])
        assert "reach" in logger.errors()[-1] and "tyre.external = 0" in logger.errors()[-1]
        logger.clear()
        load = {"wheel_load.force.z": 3000.0}
        rows = []
        for s, road in ((slaves[1], far), (slaves[2], 0.0)):
            initialize(s, fmu, {**load, "road.z": road})
            rows.append(run(s, fmu, H, 50, road=lambda k, z=road: z + (2.0 if k >= 20 else 0.0)))
        assert logger.errors() == []
        high, low = rows
        moved = {"tyre.deflection", "tyre.contact.z"}
        others = [i for i, name in enumerate(fmu.outputs) if name not in moved]
        assert high[:, others].tobytes() == low[:, others].tobytes()
        for name, rtol in (("tyre.contact.z", 1e-12), ("tyre.deflection", 1e-9)):
            np.testing.assert_allclose(column(fmu, high, name) - column(fmu, low, name), far,
                                       rtol=rtol)
        assert np.all(column(fmu, high, "tyre.deflection") > 0.5)  # deep "in" the far road
    finally:
        for s in slaves:
            s.freeInstance()


def test_external_tyre_ignores_the_tyre_forces(fmu):
    """tyre.Fx and tyre.Fy belong to the built-in tyre: with tyre.external = 1 they change no
    output, bit for bit; with the built-in tyre they do."""
    def runs(external):
        start = {"tyre.external": float(external)}
        if external:  # an external tyre's load, stepping up by 1 kN
            inputs = lambda k: {"wheel_load.force.z": 3000.0 + (1000.0 if k >= 10 else 0.0)}
        else:  # a road step
            inputs = lambda k: {"road.z": BUMP if k >= 10 else 0.0}
        rows = []
        for forces in ({}, {"tyre.Fx": 1500.0, "tyre.Fy": -2500.0}):
            slave = instantiate(fmu, "forces")
            try:
                initialize(slave, fmu, {**start, **inputs(0), **forces})
                rows.append(drive(slave, fmu, H, 60, inputs))
            finally:
                slave.freeInstance()
        return rows

    plain, forced = runs(external=True)
    assert np.ptp(column(fmu, plain, "travel")) > 1e-3
    assert plain.tobytes() == forced.tobytes()
    plain, forced = runs(external=False)
    change = column(fmu, forced, "chassis.force.x") - column(fmu, plain, "chassis.force.x")
    assert np.max(np.abs(change)) > 100.0


# -- 12. FMU state with the full interface ---------------------------------------------------

def test_state_replays_bit_identically_with_the_full_interface(fmu):
    """The chassis turning and rolling (non-zero angular velocity and acceleration), the rack
    moving (a steered corner), the wheel spinning, tyre forces and a wheel load: drive all of
    it for 0.1 s, then set only road.z (the FMU carries the rest on with its rates) and take
    the state. Restore and replay, on this instance, on a fresh one from the serialized
    bytes and on a reset one: the same bits."""
    motion = chassis_motion(fmu, H)
    road, k0, n = road_step(120, BUMP), 100, 80
    slave = instantiate(fmu, "full_state")
    others = []
    try:
        initialize(slave, fmu, motion(0))
        drive(slave, fmu, H, k0, motion)
        state = slave.getFMUstate()
        first = run(slave, fmu, H, n, road, k0=k0)
        assert np.ptp(column(fmu, first, "wheel.pos.y")) > 1e-3  # turning
        assert np.ptp(column(fmu, first, "wheel.axis.x")) > 1e-3  # yawing (and steering)
        if steered(fmu):
            assert np.ptp(column(fmu, first, "toe")) > 0.01  # the rack moved
        slave.setReal([fmu.vr["tyre.stiffness"]], [1.5 * fmu.start("tyre.stiffness")])
        run(slave, fmu, H, 5, road, k0=k0 + n)
        slave.setFMUstate(state)
        replay = run(slave, fmu, H, n, road, k0=k0)
        assert first.tobytes() == replay.tobytes()
        blob = slave.serializeFMUstate(state)
        slave.freeFMUstate(state)
        fresh = instantiate(fmu, "full_fresh")
        others.append(fresh)
        restored = fresh.deSerializeFMUstate(blob)
        fresh.setFMUstate(restored)
        fresh.freeFMUstate(restored)
        assert first.tobytes() == run(fresh, fmu, H, n, road, k0=k0).tobytes()
        slave.reset()
        restored = slave.deSerializeFMUstate(blob)
        slave.setFMUstate(restored)
        slave.freeFMUstate(restored)
        assert first.tobytes() == run(slave, fmu, H, n, road, k0=k0).tobytes()
    finally:
        slave.freeInstance()
        for other in others:
            other.freeInstance()
