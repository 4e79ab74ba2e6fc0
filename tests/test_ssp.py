"""SSP systems of corner FMUs (vehicle.ssp) and the engines that run them (vehicle.engines).

The system: two swing-arm corners, A (left) released 10 mm off its rest (initial.equilibrium = 0,
initial.travel = 0.01 m) and B (right, mirrored) with a longer spring (spring.free_length = 0.39 m
instead of 0.3865 m); A's travel_rate drives B's road.dz, so B's road follows A's wheel (a
physically harmless coupling: a road rate of about 0.5 m/s at most, the input takes +-100 m/s,
and the road stays within B's reach). It checks:

- the writer: the .ssd validates against the SSP 1.0 schemas (fmpy's copies, checked to be the
  published SSP 1.0.1 files), every connector has a unit defined in ssd:Units as the FMU defines
  it, connections run output -> input, the step is stated; the bytes are reproducible; read_ssd
  gives back what was written; each validation rule raises SSPError naming the thing.
- the engines: libcosim and the fmpy Jacobi master agree to 1e-12 of each output's peak (same
  algorithm; measured: bit for bit), libcosim reads the archive and the unpacked folder and its
  step from the osp annotation; Gauss-Seidel differs from Jacobi by O(h); the parameter
  binding takes effect; a one-component system equals fmpy's simulate_fmu.
- preflight: a spring too short (the wheel lifts off: fmi2Error in fmi2ExitInitializationMode)
  is reported naming the component before libcosim starts (and without preflight, libcosim's
  abort stays in its child); a missing FMU, a hand-edited parameter out of range and a
  misspelt one (which libcosim only warns about) are named.
"""

from __future__ import annotations

import copy
import hashlib
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import MODELS
from vehicle import engines, ssp
from vehicle.ssp import Component, Connection, SSPError, System

H, STOP = 1e-3, 0.1
A_PARAMETERS = {"initial.equilibrium": 0.0, "initial.travel": 0.01}
B_PARAMETERS = {"spring.free_length": 0.39}
RECORD = {"A": ["travel", "travel_rate", "tyre.force.z", "pivot.force.z", "chassis.force.z"],
          "B": ["travel", "road.z", "road.dz", "tyre.force.z", "pivot.force.y",
                "spring.force"]}

# sha256 of the schema files of SSP 1.0.1 as published (SSP101.zip of
# github.com/modelica/ssp-standard.org, static/publications/SSP101/); fmpy ships the same files.
SSP101_SHA256 = {
    "SystemStructureCommon.xsd":
        "c6d7c7bd110738589ef1c8876665d3af08c6efadea07f7f3658614f1039401d0",
    "SystemStructureDescription.xsd":
        "4835b99aee3b0c9ec410518c1eeb9dbd998f901b5c65283c75f442ff169f66dd",
    "SystemStructureParameterValues.xsd":
        "3b513f1f0d8fcaf9ee0d81b007131ab689fba8d4c4c7b950166e3a5482863960",
}


# -- fixtures --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def corner_fmus(tmp_path_factory):
    """swing_arm.fmu and its mirrored swing_arm_right.fmu, built once for this module."""
    from suspension_fmu.build import build_fmu
    out = tmp_path_factory.mktemp("ssp_fmus")
    left = build_fmu(MODELS / "swing_arm.toml", out, progress=lambda *_: None)
    right = build_fmu(MODELS / "swing_arm.toml", out, progress=lambda *_: None, mirrored=True)
    return {"left": Path(left), "right": Path(right)}


def connect(*pairs):
    """[Connection] from "A.travel_rate -> B.road.dz" strings."""
    result = []
    for pair in pairs:
        start, end = (side.strip().split(".", 1) for side in pair.split("->"))
        result.append(Connection(*start, *end))
    return result


def two_corners(fmus, a=A_PARAMETERS, b=B_PARAMETERS, connections=None, **experiment):
    connections = connections if connections is not None else \
        [Connection("A", "travel_rate", "B", "road.dz")]
    return System("two_corners",
                  [Component("A", fmus["left"], dict(a)), Component("B", fmus["right"], dict(b))],
                  connections, **{"step_size": H, "stop_time": STOP, **experiment},
                  description="Two swing-arm corners: A's travel rate drives B's road")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("ssp")


@pytest.fixture(scope="module")
def two_ssp(corner_fmus, work):
    return ssp.write_ssp(two_corners(corner_fmus), work / "two_corners.ssp")


@pytest.fixture(scope="module")
def libcosimpy():
    try:
        import libcosimpy  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"libcosimpy is not installed ({exc}); 'pip install libcosimpy' where a "
                    "wheel exists (manylinux x86_64)")


def ssd_root(path):
    from lxml import etree
    return etree.fromstring(ssp.ssd_bytes(path))


def assert_same(got, ref, tolerance=1e-12):
    """Every recorded variable within `tolerance` of its peak; returns the largest ratio."""
    assert got.columns() == ref.columns()
    np.testing.assert_array_equal(got.time, ref.time)
    worst = 0.0
    for c, v in ref.columns():
        peak = max(np.max(np.abs(ref[c, v])), 1e-300)
        ratio = np.max(np.abs(got[c, v] - ref[c, v])) / peak
        assert ratio <= tolerance, (c, v, ratio)
        worst = max(worst, ratio)
    return worst


# -- the writer ------------------------------------------------------------------------------

def test_ssd_validates_against_the_ssp_schemas(two_ssp):
    """The .ssd against SystemStructureDescription.xsd, each inline ssv:ParameterSet (which that
    schema lets through laxly) against SystemStructureParameterValues.xsd; fmpy's reader, which
    validates too, reads it."""
    import fmpy.ssp.ssd as fmpy_ssd
    from lxml import etree
    schemas = Path(fmpy_ssd.__file__).parent / "schema"
    for name, digest in SSP101_SHA256.items():
        assert hashlib.sha256((schemas / name).read_bytes()).hexdigest() == digest, name
    root = ssd_root(two_ssp)
    description = etree.XMLSchema(file=str(schemas / "SystemStructureDescription.xsd"))
    assert description.validate(root), description.error_log
    values = etree.XMLSchema(file=str(schemas / "SystemStructureParameterValues.xsd"))
    sets = root.findall(".//ssd:ParameterValues/ssv:ParameterSet", ssp.NS)
    assert len(sets) == 2
    for parameter_set in sets:
        assert values.validate(etree.ElementTree(copy.deepcopy(parameter_set))), values.error_log
    structure = fmpy_ssd.read_ssd(str(two_ssp), validate=True)
    assert [c.name for c in structure.system.elements] == ["A", "B"]


def test_ssd_structure_units_and_causality(two_ssp, corner_fmus):
    root = ssd_root(two_ssp)
    units = {u.get("name"): u.find("ssc:BaseUnit", ssp.NS) for u in
             root.findall("ssd:Units/ssc:Unit", ssp.NS)}
    interfaces = {"A": ssp.read_fmu_interface(corner_fmus["left"]),
                  "B": ssp.read_fmu_interface(corner_fmus["right"])}
    kinds = {}
    for component in root.findall("ssd:System/ssd:Elements/ssd:Component", ssp.NS):
        name = component.get("name")
        assert component.get("source") == f"resources/{interfaces[name].path.name}"
        for connector in component.findall("ssd:Connectors/ssd:Connector", ssp.NS):
            variable = interfaces[name].variables[connector.get("name")]
            unit = connector.find("ssc:Real", ssp.NS).get("unit")
            assert unit == variable.unit and unit in units, (name, connector.get("name"))
            exponents = {b: int(units[unit].get(b, 0)) for b in ssp.BASE_UNITS}
            assert exponents == interfaces[name].units[unit]["exponents"], unit
            assert connector.get("kind") == variable.causality
            kinds[name, connector.get("name")] = connector.get("kind")
    assert kinds == {("A", "initial.travel"): "parameter",
                     ("A", "initial.equilibrium"): "parameter", ("A", "travel_rate"): "output",
                     ("B", "spring.free_length"): "parameter", ("B", "road.dz"): "input"}
    assert units["m/s"].attrib == {"m": "1", "s": "-1"}
    for connection in root.findall("ssd:System/ssd:Connections/ssd:Connection", ssp.NS):
        assert kinds[connection.get("startElement"), connection.get("startConnector")] == "output"
        assert kinds[connection.get("endElement"), connection.get("endConnector")] == "input"
    experiment = root.find("ssd:DefaultExperiment", ssp.NS)
    assert (experiment.get("startTime"), experiment.get("stopTime")) == ("0.0", repr(STOP))
    fixed = experiment.find("ssd:Annotations/ssc:Annotation[@type='com.opensimulationplatform']"
                            "/osp:Algorithm/osp:FixedStepAlgorithm", ssp.NS)
    assert fixed.get("baseStepSize") == repr(H)
    description = root.find("ssd:System", ssp.NS).get("description")
    assert f"communication step {H!r} s" in description
    with zipfile.ZipFile(two_ssp) as archive:
        assert sorted(archive.namelist()) == ["SystemStructure.ssd", "documentation/index.html",
                                              "resources/swing_arm.fmu",
                                              "resources/swing_arm_right.fmu"]
        assert f"Communication step size: {H!r} s" in \
            archive.read("documentation/index.html").decode()
        assert archive.read("resources/swing_arm.fmu") == corner_fmus["left"].read_bytes()


def test_written_reproducibly_and_read_back(two_ssp, corner_fmus, work):
    again = ssp.write_ssp(two_corners(corner_fmus), work / "elsewhere" / "again.ssp")
    assert again.read_bytes() == two_ssp.read_bytes()
    structure = ssp.read_ssd(two_ssp)
    assert [c.name for c in structure.components] == ["A", "B"]
    assert structure.component("A").parameters == A_PARAMETERS
    assert structure.component("B").parameters == B_PARAMETERS
    assert structure.connections == [Connection("A", "travel_rate", "B", "road.dz")]
    assert (structure.start_time, structure.stop_time, structure.step_size) == (0.0, STOP, H)
    assert structure.component("B").connectors["road.dz"].unit == "m/s"
    folder = ssp.write_ssd_folder(two_corners(corner_fmus), work / "folder_read")
    assert ssp.read_ssd(folder) == structure


def rejected(folder, system, *words):
    """write_ssp refuses the system with an SSPError whose message has every word, and writes
    nothing."""
    target = folder / "refused.ssp"
    with pytest.raises(SSPError) as info:
        ssp.write_ssp(system, target)
    message = str(info.value)
    for word in words:
        assert word in message, (word, message)
    assert not target.exists() and not target.with_name("refused.ssp.part").exists()
    return message


def test_rejects_an_unknown_component(corner_fmus, tmp_path):
    rejected(tmp_path, two_corners(corner_fmus, connections=connect("A.travel_rate -> C.road.dz")),
             "connection A.travel_rate -> C.road.dz", "no component 'C'", "'two_corners'")


def test_rejects_an_unknown_variable(corner_fmus, tmp_path):
    rejected(tmp_path, two_corners(corner_fmus, connections=connect("A.travel_speed -> B.road.dz")),
             "component 'A'", "swing_arm.fmu", "no variable 'travel_speed'")


def test_rejects_a_connection_that_starts_at_an_input(corner_fmus, tmp_path):
    rejected(tmp_path, two_corners(corner_fmus, connections=connect("A.road.dz -> B.road.dz")),
             "A.road.dz has causality 'input'", "from an output to an input")


def test_rejects_a_connection_that_ends_at_an_output(corner_fmus, tmp_path):
    rejected(tmp_path, two_corners(corner_fmus, connections=connect("A.travel -> B.travel")),
             "end: B.travel has causality 'output'", "from an output to an input")


def test_rejects_units_that_differ(corner_fmus, tmp_path):
    rejected(tmp_path, two_corners(corner_fmus, connections=connect("A.travel -> B.road.dz")),
             "connection A.travel -> B.road.dz", "units differ", "A.travel is in 'm'",
             "B.road.dz in 'm/s'")


def test_rejects_an_input_connected_twice(corner_fmus, tmp_path):
    rejected(tmp_path, two_corners(corner_fmus, connections=connect("A.travel_rate -> B.road.dz",
                                                                    "A.wheel.vel.z -> B.road.dz")),
             "input B.road.dz is the end of 2 connections", "A.travel_rate, A.wheel.vel.z",
             "an input takes one connection")


def test_rejects_a_parameter_that_is_not_one(corner_fmus, tmp_path):
    rejected(tmp_path, two_corners(corner_fmus, b={"road.z": 0.01}),
             "component 'B' (swing_arm_right.fmu)", "parameter 'road.z'",
             "causality 'input'", "sets parameters only")
    rejected(tmp_path, two_corners(corner_fmus, b={"spring.length_free": 0.3}),
             "component 'B'", "parameter 'spring.length_free'", "no such variable")


def test_rejects_a_parameter_out_of_its_range(corner_fmus, tmp_path):
    rejected(tmp_path, two_corners(corner_fmus, b={"spring.free_length": 0.01}),
             "component 'B'", "spring.free_length = 0.01 m is below its minimum 0.075 m")
    rejected(tmp_path, two_corners(corner_fmus, a={"initial.travel": 0.5}),
             "component 'A'", "initial.travel = 0.5 m is above its maximum 0.12 m")


def test_rejects_a_missing_fmu_and_a_step_off_the_nanosecond_grid(corner_fmus, tmp_path):
    system = two_corners({"left": tmp_path / "gone.fmu", "right": corner_fmus["right"]},
                         step_size=1e-10)
    rejected(tmp_path, system, f"component 'A': FMU file {tmp_path / 'gone.fmu'} does not exist",
             "step_size 1e-10 s is not a whole number of nanoseconds")


# -- the engines -----------------------------------------------------------------------------

def test_libcosim_and_the_fmpy_jacobi_master_agree(libcosimpy, two_ssp):
    """Same algorithm, same initialization order and communication points: the same numbers."""
    cosim = engines.run_libcosim(two_ssp, outputs=RECORD, check=False)
    fmpy = engines.run_fmpy(two_ssp, outputs=RECORD, algorithm="jacobi")
    worst = assert_same(fmpy, cosim)
    print(f"\nlibcosim vs fmpy Jacobi: largest difference {worst:.3g} of peak\n"
          f"{cosim.summary()}\n{fmpy.summary()}")
    assert np.ptp(cosim["B", "travel"]) > 1e-3  # B moves with its road
    assert cosim.time[-1] == pytest.approx(STOP, abs=1e-15) and len(cosim.time) == 101
    for result in (cosim, fmpy):
        assert result.wall_time > 0 and result.real_time_factor > 0


def test_libcosim_reads_the_folder_and_its_step_from_the_annotation(libcosimpy, two_ssp,
                                                                    corner_fmus, work):
    """The .ssp with the step size given, the unpacked folder with libcosim's own reading of
    osp:FixedStepAlgorithm: the same run."""
    folder = ssp.write_ssd_folder(two_corners(corner_fmus), work / "folder")
    outputs = {"B": ["travel"]}
    archive = engines.run_libcosim(two_ssp, step_size=H, outputs=outputs, check=False)
    unpacked = engines.run_libcosim(folder, outputs=outputs, check=False)
    np.testing.assert_array_equal(unpacked["B", "travel"], archive["B", "travel"])
    np.testing.assert_array_equal(unpacked.time, archive.time)


def test_gauss_seidel_differs_from_jacobi_by_order_h(corner_fmus, work):
    """A has no inputs: the same under both. B takes A's newest travel rate under
    Gauss-Seidel (A steps first), the one of the step before under Jacobi: a lag of one step,
    so the difference halves with the step."""
    differences = []
    for h in (H, H / 2):
        path = ssp.write_ssp(two_corners(corner_fmus, step_size=h), work / f"gs_{h!r}.ssp")
        jacobi = engines.run_fmpy(path, outputs=RECORD, algorithm="jacobi")
        seidel = engines.run_fmpy(path, outputs=RECORD, algorithm="gauss-seidel")
        for v in RECORD["A"]:
            np.testing.assert_array_equal(seidel["A", v], jacobi["A", v])
        differences.append(np.max(np.abs(seidel["B", "travel"] - jacobi["B", "travel"])))
    ratio = differences[0] / differences[1]
    print(f"\nGauss-Seidel - Jacobi, B travel: {differences[0]:.3g} m at h = {H} s, "
          f"{differences[1]:.3g} m at h/2: ratio {ratio:.3f}")
    assert differences[1] > 0
    assert 1.6 < ratio < 2.4, differences


def test_the_parameter_binding_takes_effect(libcosimpy, corner_fmus, work):
    """Without parameter values A rests (no travel, no rate, so B's road stays) and B's spring
    has its built length; with them A starts 10 mm up and B sits lower on its longer spring
    (libcosim applies the .ssd's parameter set, the master too)."""
    bound = ssp.write_ssp(two_corners(corner_fmus), work / "bound.ssp")
    free = ssp.write_ssp(two_corners(corner_fmus, a={}, b={}), work / "free.ssp")
    outputs = {"A": ["travel", "initial.travel"], "B": ["travel", "spring.free_length"]}
    with_values = engines.run_libcosim(bound, outputs=outputs, check=False)
    without = engines.run_libcosim(free, outputs=outputs, check=False)
    master = engines.run_fmpy(bound, outputs=outputs)
    assert_same(master, with_values)
    assert with_values["A", "initial.travel"][0] == 0.01
    assert with_values["B", "spring.free_length"][0] == 0.39
    assert without["B", "spring.free_length"][0] == 0.3865
    assert with_values["A", "travel"][0] == 0.01
    assert np.max(np.abs(without["A", "travel"])) < 1e-9
    assert np.ptp(without["B", "travel"]) < 1e-9
    static_shift = with_values["B", "travel"][0] - without["B", "travel"][0]
    assert static_shift < -5e-4  # the longer spring: B sits about 0.6 mm lower at rest


def test_one_component_system_equals_simulate_fmu(corner_fmus, work):
    from fmpy import simulate_fmu
    names = RECORD["A"]
    one = System("one", [Component("A", corner_fmus["left"], dict(A_PARAMETERS))], [],
                 step_size=H, stop_time=STOP)
    path = ssp.write_ssp(one, work / "one.ssp")
    reference = simulate_fmu(str(corner_fmus["left"]), start_values=A_PARAMETERS, step_size=H,
                             output_interval=H, stop_time=STOP, output=names)
    master = engines.run_fmpy(path, outputs={"A": names})
    np.testing.assert_allclose(master.time, reference["time"], rtol=0, atol=1e-15)
    for name in names:
        peak = np.max(np.abs(reference[name]))
        assert np.max(np.abs(master["A", name] - reference[name])) <= 1e-12 * peak, name


# -- preflight -------------------------------------------------------------------------------

def test_preflight_passes_a_good_system(libcosimpy, two_ssp):
    report = engines.preflight(two_ssp)
    assert report.ok, report.message()
    text = report.message()
    assert "ready" in text and re.search(r"libcosimpy \d+\.\d+\.\d+ \(libcosim \d", text), text
    assert "the system's initialization with its connections" in text
    assert set(report.logs) == {"A", "B"}


@pytest.fixture(scope="module")
def lifted_ssp(corner_fmus, work):
    """B's spring so short (0.2 m; in range, 0.075 ... 1.2) that it lifts the wheel off."""
    return ssp.write_ssp(two_corners(corner_fmus, b={"spring.free_length": 0.2}),
                         work / "lifted.ssp")


def test_preflight_names_the_component_that_refuses_initialization(lifted_ssp):
    """run_libcosim checks first: a PreflightError, libcosim never starts (without libcosimpy
    installed, the same component is named beside the missing module)."""
    with pytest.raises(engines.PreflightError) as info:
        engines.run_libcosim(lifted_ssp, outputs=RECORD)
    message = str(info.value)
    assert "the engine was not started" in message
    assert "component 'B' (resources/swing_arm_right.fmu), dry run in fmpy" in message
    assert "fmi2ExitInitializationMode (with the SSP's parameter values spring.free_length " \
           "= 0.2 m) returned fmi2Error" in message, message
    assert "the springs lift the wheel off the road" in message
    assert "component 'A'" not in message  # A's dry run passed


def test_without_preflight_the_libcosim_abort_stays_in_its_child(libcosimpy, lifted_ssp):
    with pytest.raises(engines.EngineError) as info:
        engines.run_libcosim(lifted_ssp, outputs=RECORD, check=False)
    message = str(info.value)
    assert "killed by SIGABRT" in message and "libcosim aborted" in message, message
    assert "the springs lift the wheel off the road" in message


def test_the_fmpy_master_names_the_component_that_refuses_initialization(lifted_ssp):
    with pytest.raises(engines.EngineError) as info:
        engines.run_fmpy(lifted_ssp, outputs=RECORD)
    message = str(info.value)
    assert message.startswith("component 'B': fmi2ExitInitializationMode"), message
    assert "the springs lift the wheel off the road" in message


def test_preflight_names_a_missing_fmu(corner_fmus, work):
    folder = ssp.write_ssd_folder(two_corners(corner_fmus), work / "missing")
    (folder / "resources" / "swing_arm.fmu").unlink()
    report = engines.preflight(folder, engine="fmpy", raise_on_failure=False)
    assert not report.ok
    assert report.problems == [f"component 'A': FMU file resources/swing_arm.fmu is missing "
                               f"from the SSP (looked for {folder}/resources/swing_arm.fmu)"]


def edited(ssp_file: Path, target: Path, old: bytes, new: bytes) -> Path:
    """A copy of the SSP whose .ssd has `old` replaced by `new` (as a hand edit would)."""
    with zipfile.ZipFile(ssp_file) as source, zipfile.ZipFile(target, "w") as copy_:
        for name in source.namelist():
            data = source.read(name)
            if name == ssp.SSD_NAME:
                assert old in data
                data = data.replace(old, new)
            copy_.writestr(name, data)
    return target


def test_preflight_checks_a_hand_edited_ssd_against_the_fmu(two_ssp, work):
    """An .ssd not written by vehicle.ssp is held to the same rules."""
    path = edited(two_ssp, work / "edited.ssp", b'<ssv:Real value="0.39"',
                  b'<ssv:Real value="0.01"')
    with pytest.raises(engines.PreflightError) as info:
        engines.preflight(path, engine="fmpy")
    assert "component 'B' (swing_arm_right.fmu): parameter spring.free_length = 0.01 m is " \
           "below its minimum 0.075 m" in str(info.value), str(info.value)


def test_libcosim_only_warns_about_a_misspelt_parameter_that_preflight_names(libcosimpy,
                                                                             two_ssp, work):
    """libcosim logs a warning and runs with the FMU's own value; preflight refuses."""
    path = edited(two_ssp, work / "misspelt.ssp", b'<ssv:Parameter name="spring.free_length"',
                  b'<ssv:Parameter name="spring.freelength"')
    result = engines.run_libcosim(path, stop_time=0.01, outputs={"B": ["spring.free_length"]},
                                  check=False)
    assert result["B", "spring.free_length"][0] == 0.3865  # the binding was dropped
    assert any("[warning] SSP parameter set B" in note and "spring.freelength" in note
               for note in result.notes), result.notes
    with pytest.raises(engines.PreflightError) as info:
        engines.preflight(path)
    assert "component 'B' (swing_arm_right.fmu): parameter 'spring.freelength': no such " \
           "variable in the FMU" in str(info.value), str(info.value)
