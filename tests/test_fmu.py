"""The built FMUs as hosts see them: fmpy (in this process) and a plain C master (tests/host).

The three shipped models are built once per session into a temporary folder (about 5 s) and
unzipped once; every test drives them through the FMI 2.0 C API (the project's shim in front
of pythonfmu's binary). Road inputs are piecewise constant on the communication grid.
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

from fmu_helpers import (FMI2_ERROR, Logger, initialize, instantiate, outputs, road_step, run,  # noqa: E402
                         simulate_alone, unpack)
from suspension_fmu.build import build_fmu  # noqa: E402

MODEL_NAMES = ("swing_arm", "double_wishbone", "hmmwv_front")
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


def test_c_host_matches_fmpy(dw, c_host, tmp_path):
    stop = 0.3
    start_values = {"road.z": 0.01, "initial.equilibrium": 0.0}  # starts out of equilibrium
    vr = dw.vr
    assignments = [f"{vr[name]}={value!r}" for name, value in start_values.items()]
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "LD_LIBRARY_PATH")}
    names, vrs = dw.outputs, dw.output_vrs
    columns = []
    for i in range(0, len(vrs), 64):  # the host reads at most 64 value references
        out = tmp_path / f"out{i}.csv"
        proc = subprocess.run(
            [str(c_host), "-q", "-o", ",".join(map(str, vrs[i:i + 64])), str(dw.dir), dw.id,
             dw.guid, str(stop), str(H), str(out), *assignments],
            env=env, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        lines = out.read_text().splitlines()
        assert lines[0].split(",") == ["time"] + [str(v) for v in vrs[i:i + 64]]
        data = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
        time = data[:, 0]
        columns.append(data[:, 1:])
    host = np.hstack(columns)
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
    k0 = fmu.start("tyre.stiffness")
    k1 = 2.5 * k0
    rows = {k: simulate_alone(fmu, H, 20, start_values={"tyre.stiffness": k}) for k in (k0, k1)}
    load = {k: column(fmu, r, "tyre.force.z") for k, r in rows.items()}
    deflection = {k: column(fmu, r, "tyre.deflection") for k, r in rows.items()}
    for k in (k0, k1):
        np.testing.assert_allclose(deflection[k], load[k] / k, rtol=1e-9)
    np.testing.assert_allclose(load[k1], load[k0], rtol=1e-9)  # the static load is the weight
    assert deflection[k1][-1] == pytest.approx(deflection[k0][-1] * k0 / k1, rel=1e-9)
    assert deflection[k0][-1] > 1e-3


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
    from_file = simulate_alone(built, H, 300, ROAD5)
    peak = np.max(np.abs(changed), axis=0)
    assert np.all(np.abs(from_file - changed) <= 1e-9 * peak + 1e-12)
