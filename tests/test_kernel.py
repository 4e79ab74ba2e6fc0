"""The compiled step (suspension/native/corner_step.c) against the Python core, its reference.

- every shipped case on every model it applies to, driven through both paths with the same
  inputs at every row: travel and rate at every row, every output every tenth row, to 1e-12 of
  each one's peak (the event bisection included: both locate the same switches);
- motions the cases do not cover (a turning, rolling chassis; a moving rack; tyre forces and an
  external wheel load; lift-off and landing; the stops);
- faults: the same exception and the same message, and the state left as it was;
- the layout: the header's input slots are suspension.corner.INPUTS; a corrupt block is refused;
- threads: two instances stepped on two threads give what they give one after the other.
"""

import json
import threading
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from conftest import MODELS, corner, model
from suspension import kernel
from suspension.corner import INPUTS, Corner, InputError, TravelError
from suspension_fmu.case_checks import unit_floors
from suspension_fmu.interface import INPUTS as FMU_INPUTS

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
CORNERS = ("swing_arm", "double_wishbone", "hmmwv_front", "hmmwv_rear")
AGREE = 1e-12  # of peak

pytestmark = pytest.mark.skipif(kernel.load() is None, reason="no C compiler for the compiled step")


def shipped_cases():
    out = []
    for sidecar in sorted(CASES.glob("*.json")):
        models = json.loads(sidecar.read_text())["models"]
        out += [(name, sidecar.stem) for name in CORNERS if models is None or name in models]
    return out


def pair(name, **kwargs):
    """(Python corner, native corner) of one model, sharing its tables."""
    if name == "hmmwv_rear":  # not in conftest's cache: load once here
        python = Corner(model_file(name), native=False, **kwargs)
        return python, Corner(python.model, tables=python.tables, native="required", **kwargs)
    return corner(name, native=False, **kwargs), corner(name, native="required", **kwargs)


_MODELS = {}


def model_file(name):
    if name not in _MODELS:
        from suspension.model import load_model
        _MODELS[name] = load_model(MODELS / f"{name}.toml")
    return _MODELS[name]


def drive(corners, rows, names, every=10):
    """Step every corner through the rows (inputs set at each row, advance to the next), in
    equilibrium at the start. Returns per corner rows of [s, sd, outputs...] every `every` rows
    (the outputs are Python's: they differ only through the state)."""
    keys = [FMU_INPUTS[n] for n in names]
    table = np.stack([np.asarray(rows[n], float) for n in names], axis=1)
    times = np.asarray(rows["time"], float)
    outputs = [[] for _ in corners]
    for c in corners:
        c.set_inputs(dict(zip(keys, table[0].tolist())))
        c.set_state(t=0.0, travel=0.0, rate=0.0)
        c.set_state(travel=c.equilibrium())
    for k in range(len(times) - 1):
        for j, c in enumerate(corners):
            c.set_inputs(dict(zip(keys, table[k].tolist())))
            c.advance(times[k + 1])
            if k % every == 0:
                outputs[j].append([c.s, c.sd] + c.output_values())
    return outputs


_UNITS = {}


def units(c):
    """Unit of each of the corner's outputs (the FMU's), cached per model."""
    key = c.model.source_file
    if key not in _UNITS:
        from suspension_fmu.interface import outputs
        by_name = {v.name: v.unit for v in outputs(c.model)}
        by_name["travel_actuator.force"] = "N"  # the core's, not an FMU output
        _UNITS[key] = [by_name[n] for n in c.output_names]
    return _UNITS[key]


floors = unit_floors  # the model's own scales of length, speed, acceleration and angle


def assert_agree(reference, native, names, unit_of, floor):
    """Each column to AGREE of the largest peak among the columns of its unit, or of the
    model's scale of that unit (`floors`: the travel range, the speed of a fall through it,
    gravity, 1 rad) if larger. Per unit, not per column: a column that is
    zero in exact arithmetic (the travel actuator's force in forward dynamics, the travel of a
    corner at rest) has a peak of round-off, and its error is the round-off of the
    kilonewtons (metres) it is computed from."""
    peak = np.max(np.abs(reference), axis=0)
    largest = dict(floor)
    for unit, p in zip(unit_of, peak):
        largest[unit] = max(largest.get(unit, 0.0), p)
    scale = np.array([largest[unit] for unit in unit_of])
    error = np.max(np.abs(native - reference), axis=0)
    worst = int(np.argmax(error / np.maximum(scale, 1e-300)))
    assert np.all(error <= AGREE * scale), (names[worst], error[worst], peak[worst], scale[worst])


def assert_runs_agree(python, out_py, out_c):
    """Rows of [travel, travel rate, outputs...] of the two paths (travel, rate: m, m/s)."""
    names = ["travel (state)", "travel rate (state)"] + python.output_names
    assert_agree(np.asarray(out_py), np.asarray(out_c), names, ["m", "m/s"] + units(python),
                 floors(python))


@pytest.mark.parametrize("name,case", shipped_cases())
def test_every_case_steps_the_same_in_c_and_in_python(name, case):
    python, native = pair(name)
    rows = read_csv(str(CASES / f"{case}.csv"))
    names = list(rows.dtype.names[1:])
    beyond = name in json.loads((CASES / f"{case}.json").read_text())["settings"].get("beyond_reach", [])
    if beyond:  # both refuse the same road at the same row, with the same message
        messages = []
        for c in (python, native):
            with pytest.raises(InputError) as refused:
                drive([c], rows, names)
            messages.append((str(refused.value), c.t))
        assert messages[0] == messages[1]
        return
    out_py, out_c = drive([python, native], rows, names, every=5)
    assert native.native and not python.native
    assert_runs_agree(python, out_py, out_c)


MOTIONS = {
    "heave bump with lift-off": None,  # schedule()
    "turning and rolling chassis": {"spin": 40.0, "spin_acc": 5.0, "angvel_x": 0.4, "angvel_z": 0.6,
                                    "angacc_x": -2.0, "angacc_y": 1.0, "vel_x": 20.0, "acc_y": 6.0,
                                    "roll": 0.03, "pitch": -0.02, "yaw": 1.0},
    "tyre forces": {"spin": 30.0, "tyre_fx": 3000.0, "tyre_fy": -4000.0, "angvel_z": 0.2},
    "moving rack": {"rack": -0.01, "rack_v": 0.05, "rack_a": -0.2, "angvel_z": 0.3, "spin": 20.0},
}


BUMP_HEIGHT, BUMP_LENGTH = 0.06, 0.04  # m, s: a half-sine the wheel flies off (all models)


def schedule(motion, t):
    """The inputs at t: the motion's; the heave motion a half-sine bump in the road."""
    if motion.startswith("heave"):
        if t >= BUMP_LENGTH:
            return {"road_z": 0.0, "road_dz": 0.0}
        w = np.pi / BUMP_LENGTH
        return {"road_z": float(BUMP_HEIGHT * np.sin(w * t)), "road_dz": float(BUMP_HEIGHT * w * np.cos(w * t))}
    return dict(MOTIONS[motion])


@pytest.mark.parametrize("motion", MOTIONS)
@pytest.mark.parametrize("name", ("swing_arm", "double_wishbone", "hmmwv_front"))
def test_motions_step_the_same_in_c_and_in_python(name, motion):
    python, native = pair(name)
    if motion == "moving rack" and not python.steered:
        pytest.skip("the model is not steered")
    out = [[], []]
    for j, c in enumerate((python, native)):
        c.set_inputs(schedule(motion, 0.0))
        c.set_state(travel=c.equilibrium())
        for k in range(300):
            c.set_inputs(schedule(motion, k * 1e-3))
            c.advance((k + 1) * 1e-3)
            out[j].append([c.s, c.sd] + c.output_values())
    assert_runs_agree(python, *out)
    if motion.startswith("heave"):  # the tyre left the road and came back: events happened
        load = np.array(out[0])[:, 2 + python.output_names.index("tyre.force.z")]
        assert load.min() == 0.0 and load[-1] > 0.0


@pytest.mark.parametrize("motion", ("heave bump with lift-off", "moving rack"))
def test_the_processor_specific_clones_give_the_baselines_bits(tmp_path, motion):
    """The reaction rows and the scalars' cubic have AVX2 clones, chosen at load where the
    processor has them (target_clones); -DCORNER_NO_ISA_CLONES builds the SSE2 baseline alone.
    Both multiply then add in the same order: the same bits at every step, rack moving or not."""
    baseline = kernel.open_library(kernel.compile_library(tmp_path / "baseline.so", ("-DCORNER_NO_ISA_CLONES",)))
    runs = []
    for lib in (None, baseline):
        c = corner("hmmwv_front", native="required")
        if lib is not None:
            c._kernel = kernel.Kernel(c, lib, tables=c._kernel.tables)
        c.set_inputs(schedule(motion, 0.0))
        c.set_state(travel=c.equilibrium())
        out = []
        for k in range(300):
            c.set_inputs(schedule(motion, k * 1e-3))
            c.advance((k + 1) * 1e-3)
            out.append(c.output_values())
        runs.append(np.array(out))
    assert runs[0].shape == runs[1].shape and np.ptp(runs[0], axis=0).max() > 0.0
    assert np.array_equal(runs[0], runs[1])


def test_external_wheel_load_steps_the_same():
    python, native = pair("hmmwv_front", external_tyre=True)
    out = [[], []]
    for j, c in enumerate((python, native)):
        c.set_inputs({"load_fz": c.static_tyre_load, "load_fx": 800.0, "load_my": -250.0,
                      "angvel_z": 0.2, "spin": 10.0})
        c.set_state(travel=c.equilibrium())
        for k in range(200):
            c.set_inputs({"load_fz": c.static_tyre_load * (1.0 + 0.3 * np.sin(30.0 * k * 1e-3))})
            c.advance((k + 1) * 1e-3)
            out[j].append([c.s, c.sd] + c.output_values())
    assert_runs_agree(python, *out)


def test_tunable_laws_reach_the_compiled_step():
    """A spring rate changed after the start (set_force_laws) steps the same in both."""
    import dataclasses
    python, native = pair("double_wishbone")
    base = python.model
    spring = next(iter(base.springs))
    changed = dataclasses.replace(base, springs={**base.springs, spring: dataclasses.replace(
        base.springs[spring], stiffness=1.3 * base.springs[spring].stiffness)})
    ends = []
    for c in (python, native):
        c.set_force_laws(changed)
        c.set_inputs({"road_z": 0.01})
        for k in range(100):
            c.advance((k + 1) * 1e-3)
        ends.append((c.s, c.sd))
    assert abs(ends[0][0] - ends[1][0]) <= AGREE * abs(ends[0][0])
    reference = corner("double_wishbone", native="required")
    reference.set_inputs({"road_z": 0.01})
    for k in range(100):
        reference.advance((k + 1) * 1e-3)
    assert abs(reference.s - ends[1][0]) > 1e-6  # the change took effect


def fault(c, inputs, steps=50):
    """(exception type, message, state) of the step that fails; the state is the one before it."""
    c.set_inputs(inputs)
    for k in range(steps):
        before = c.snapshot()
        try:
            c.advance(c.t + 1e-3)
        except InputError as exc:
            assert c.snapshot() == before  # nothing changed
            return type(exc), str(exc), before
    raise AssertionError(f"no fault in {steps} steps")


FAULTS = {  # inputs -> (exception, what the message says)
    "travel": ({"road_z": 0.05, "road_dz": 10.0}, TravelError, "beyond the reach"),
    "rack": ({"rack": "near the end", "rack_v": 0.2}, TravelError, "rack range"),
    "diverged": ({"acc_z": 1.7e308, "acc_x": -1.7e308, "acc_y": 1.7e308}, InputError, "diverged"),
}


@pytest.mark.parametrize("case", FAULTS)
def test_faults_are_the_same_in_c_and_in_python(case):
    """The same exception, the same message (same travel, same time), the state before the
    failed step kept (the same to round-off)."""
    python, native = pair("hmmwv_front")
    inputs, kind, says = FAULTS[case]
    if inputs.get("rack") == "near the end":
        inputs = dict(inputs, rack=python.u_max - 1e-3)
    (k_py, m_py, st_py), (k_c, m_c, st_c) = [fault(c, inputs, steps=200) for c in (python, native)]
    assert k_py is k_c is kind and type(k_py) is type
    assert m_py == m_c and says in m_py
    assert np.allclose(st_c, st_py, rtol=1e-12, atol=1e-15)


def test_the_header_lists_the_inputs_in_their_order():
    slots = [k for k in kernel.S if k not in ("S_T", "S_S", "S_SD", "S_SIZE")]
    assert slots == ["S_" + n.upper() for n in INPUTS]
    assert kernel.S["S_SIZE"] == 3 + len(INPUTS)


def test_a_corrupt_block_is_refused():
    native = corner("swing_arm", native="required")
    tables = native._kernel.tables.copy()
    tables[kernel.T["T_NA"]] += 1  # a load vector of the wrong length
    with pytest.raises(RuntimeError, match="refuses its data"):
        kernel.Kernel(native, native._kernel.lib, tables=tables)
    tables = native._kernel.tables.copy()
    tables[kernel.T["T_MAGIC"]] = 0.0
    with pytest.raises(RuntimeError, match="refuses its data"):
        kernel.Kernel(native, native._kernel.lib, tables=tables)


def test_instances_share_the_tables_block():
    a, b = corner("double_wishbone", native="required"), corner("double_wishbone", native="required")
    assert a._kernel.tables is b._kernel.tables
    assert a._kernel.work is not b._kernel.work and a._kernel.state is not b._kernel.state


def run_alone(c, steps):
    c.set_inputs({"road_z": 0.02, "angvel_z": 0.4, "spin": 25.0, "rack_v": 0.02})
    for k in range(steps):
        c.advance((k + 1) * 1e-3)
    return c.s, c.sd


def test_two_threads_step_as_one_after_the_other():
    serial = [run_alone(corner("double_wishbone", native="required"), 400) for _ in range(2)]
    threaded = [None, None]
    corners = [corner("double_wishbone", native="required") for _ in range(2)]

    def work(j):
        threaded[j] = run_alone(corners[j], 400)

    threads = [threading.Thread(target=work, args=(j,)) for j in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert threaded == serial


def test_the_fmu_ships_the_compiled_step_and_steps_with_it(fmus):
    """The FMU carries _corner_step.so beside its copy of kernel.py and, loaded by fmpy in this
    process, its corner steps with that library; its outputs are the native core's and the
    Python core's to AGREE (per unit; this driver sets the rows' inputs, not fmpy's hold)."""
    import sys
    from fmpy import simulate_fmu

    fmu = fmus["hmmwv_front"]
    shipped = list(Path(fmu.dir, "resources").glob("suspension_*/_corner_step.so"))
    assert len(shipped) == 1
    rows = read_csv(str(CASES / "bump_50mm.csv"))
    result = simulate_fmu(str(fmu.dir), input=rows, stop_time=0.3, output_interval=1e-3)
    loaded = [m for name, m in sys.modules.items()
              if name.startswith("suspension_") and name.endswith(".kernel") and m._library]
    assert any(Path(m._library._name).resolve() == shipped[0].resolve() for m in loaded)
    python, native = pair("hmmwv_front")
    names = list(rows.dtype.names[1:])
    cut = rows[rows["time"] <= 0.3 + 1e-9]
    out_py, out_c = drive([python, native], cut, names, every=1)
    positions = [python.output_names.index(n) for n in fmu.outputs]
    fmu_rows = np.column_stack([np.asarray(result[n], float) for n in fmu.outputs])[1:]
    core_c = np.asarray(out_c)[:, 2:][:, positions]
    assert fmu_rows.shape == core_c.shape
    unit_of = [units(python)[k] for k in positions]
    for core in (core_c, np.asarray(out_py)[:, 2:][:, positions]):
        assert_agree(core, fmu_rows, list(fmu.outputs), unit_of, floors(python))


def test_corners_sharing_tables_keep_their_own_gravity():
    """Gravity is the model's, not the tables': two corners of one table block and different
    gravity each step as their Python twin does."""
    base = model("double_wishbone")
    shared = corner("double_wishbone", native="required")
    for g in (base.gravity, 1.62):
        m = base.replace(gravity=g)
        python = Corner(m, tables=shared.tables, native=False)
        native = Corner(m, tables=shared.tables, native="required")
        assert native._kernel.tables is shared._kernel.tables
        for c in (python, native):
            c.set_inputs({"road_z": 0.005})
            for k in range(50):
                c.advance((k + 1) * 1e-3)
        assert abs(python.s - native.s) <= AGREE * (python.s_max - python.s_min)


def test_a_pickled_native_corner_steps_natively():
    """A corner shipped to another process (pickle) makes its own compiled step there."""
    import pickle
    c = corner("hmmwv_front", native="required")
    c.set_inputs({"road_z": 0.01, "rack_v": 0.02})
    c.advance(0.01)
    clone = pickle.loads(pickle.dumps(c))
    assert clone.native and clone._kernel is not c._kernel
    for k in range(3, 60):
        c.advance(k * 5e-3)
        clone.advance(k * 5e-3)
    assert clone.output_values() == c.output_values()


def test_a_library_that_does_not_load_falls_back_to_python(tmp_path):
    """An FMU's library built on a newer system than its host fails to load: the corner steps
    in Python (native=True), or says why (native="required"). In a child process: the library
    is loaded once per process."""
    import subprocess
    import sys
    bad = tmp_path / "not_a_library.so"
    bad.write_bytes(b"not an ELF file")
    code = (
        "import sys; sys.path.insert(0, sys.argv[1])\n"
        "from suspension import Corner, load_model\n"
        "m = load_model(sys.argv[2])\n"
        "c = Corner(m)\n"
        "c.set_input('road_z', 0.01); c.advance(0.01)\n"
        "assert not c.native and c.s > 0.0\n"
        "try:\n"
        "    Corner(m, tables=c.tables, native='required')\n"
        "except RuntimeError as exc:\n"
        "    print(exc)\n")
    env = dict(__import__("os").environ, SUSPENSION_KERNEL=str(bad))
    result = subprocess.run([sys.executable, "-c", code, str(ROOT / "fmu_src"), str(MODELS / "swing_arm.toml")],
                            capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "not_a_library.so" in result.stdout and "is not available" in result.stdout
