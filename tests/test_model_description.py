"""Writing the model description (from the variable list, or completing pythonfmu's), and
reproducible FMU archives.

Builds a tiny throwaway pythonfmu FMU in a temporary folder, completes its model description
with `model_description.complete`, re-zips it with `packaging.write_reproducible_zip` and
checks the result with fmpy: validation, the metadata fmpy reads, byte-identical rebuilds, the
GUID, and that the FMU still simulates. `model_description.describe` (what the build uses: no
pythonfmu XML to start from) must write the same description from the variables alone.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import sys
import textwrap
import zipfile
from xml.etree import ElementTree

import pytest

try:
    import suspension_fmu  # noqa: F401
except ImportError:  # running from a checkout without installing the package
    sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "fmu_src"))

from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from pythonfmu import FmuBuilder

from suspension_fmu.fmi2slave import LOG_CATEGORIES
from suspension_fmu.model_description import UNITS, complete, describe, guid_for
from suspension_fmu.packaging import MODEL_DESCRIPTION, rewrite_model_description, write_reproducible_zip
from suspension_fmu.variables import FmuVariable

# A module name no other test uses: pythonfmu imports the slave by this name into the process.
SLAVE_MODULE = "md_test_tiny_slave"

SLAVE_SOURCE = textwrap.dedent(
    '''
    import math

    from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


    class MdTestTinySlave(Fmi2Slave):
        """A spring-damper with a lever: enough variables to exercise every section."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.k = 20000.0
            self.c = 1500.0
            self.mass = 50.0
            self.arm = 0.5
            self.omega_n = math.sqrt(self.k / self.mass)
            self.zeta = self.c / (2.0 * math.sqrt(self.k * self.mass))
            self.x = 0.0
            self.v = 0.0
            self.f = 0.0
            self.theta = 0.0
            self.f_static = 0.0
            parameter, calculated = Fmi2Causality.parameter, Fmi2Causality.calculatedParameter
            fixed, tunable = Fmi2Variability.fixed, Fmi2Variability.tunable
            self.register_variable(Real("k", causality=parameter, variability=fixed))
            self.register_variable(Real("c", causality=parameter, variability=tunable))
            self.register_variable(Real("mass", causality=parameter, variability=fixed))
            self.register_variable(Real("arm", causality=parameter, variability=fixed))
            self.register_variable(Real("omega_n", causality=calculated, variability=fixed))
            self.register_variable(Real("zeta", causality=calculated, variability=fixed))
            self.register_variable(Real("x", causality=Fmi2Causality.input))
            self.register_variable(Real("v", causality=Fmi2Causality.input))
            self.register_variable(Real("f", causality=Fmi2Causality.output))
            self.register_variable(Real("theta", causality=Fmi2Causality.output))
            self.register_variable(
                Real("f_static", causality=Fmi2Causality.output, initial=Fmi2Initial.exact)
            )

        def exit_initialization_mode(self):
            self.omega_n = math.sqrt(self.k / self.mass)
            self.zeta = self.c / (2.0 * math.sqrt(self.k * self.mass))
            self._outputs()

        def _outputs(self):
            self.f = -(self.k * self.x + self.c * self.v)
            self.theta = self.x / self.arm

        def do_step(self, current_time, step_size):
            self._outputs()
            return True
    '''
)

VARIABLES = (
    FmuVariable("k", "parameter", "fixed", "N/m", "Spring rate", start=20000.0, min=0.0),
    FmuVariable("c", "parameter", "tunable", "N.s/m", "Damping coefficient", start=1500.0, min=0.0, max=1e5),
    FmuVariable("mass", "parameter", "fixed", "kg", "Sprung mass", start=50.0, min=0.0),
    FmuVariable("arm", "parameter", "fixed", "m", "Lever arm", start=0.5, min=1e-3, display_unit="mm"),
    FmuVariable("omega_n", "calculatedParameter", "fixed", "rad/s", "Natural frequency",
                display_unit="deg/s", initial_depends_on=("k", "mass")),
    FmuVariable("zeta", "calculatedParameter", "fixed", "1", "Damping ratio"),  # depends on all
    FmuVariable("x", "input", "continuous", "m", "Spring compression", start=0.0, display_unit="mm"),
    FmuVariable("v", "input", "continuous", "m/s", "Compression velocity", start=0.0),
    FmuVariable("f", "output", "continuous", "N", "Spring-damper force", depends_on=("x", "v"),
                initial_depends_on=("k", "c", "x", "v")),
    FmuVariable("theta", "output", "continuous", "rad", "Lever angle", display_unit="deg",
                depends_on=("x",), initial_depends_on=("arm", "x")),
    FmuVariable("f_static", "output", "continuous", "N", "Static force", start=0.0, initial="exact",
                depends_on=()),
)

COMPLETE_KWARGS = dict(
    model_name="MdTestTinySlave",
    description="A throwaway spring-damper for the model description tests",
    guid="{00000000-0000-0000-0000-000000000001}",
    default_experiment={"startTime": 0.0, "stopTime": 1.0, "stepSize": 1e-3, "tolerance": 1e-6},
    generation_tool="suspension_fmu test",
    version="0.0.1",
    capabilities={"canGetAndSetFMUstate": True, "canInterpolateInputs": False},
)


def _build_raw_fmu(folder: pathlib.Path) -> pathlib.Path:
    """Build the slave with pythonfmu as it is (random GUID, time stamp, no InitialUnknowns)."""
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / f"{SLAVE_MODULE}.py"
    script.write_text(SLAVE_SOURCE)
    try:
        fmu = FmuBuilder.build_FMU(script, dest=folder)
    finally:  # the builder leaves the script's folder on sys.path and the module imported
        while str(folder) in sys.path:
            sys.path.remove(str(folder))
        sys.modules.pop(SLAVE_MODULE, None)
    return pathlib.Path(fmu)


def _completed(raw_fmu: pathlib.Path, out: pathlib.Path, variables=VARIABLES, **overrides) -> pathlib.Path:
    rewrite_model_description(raw_fmu, variables, out_path=out, **{**COMPLETE_KWARGS, **overrides})
    return out


def _raw_xml(fmu: pathlib.Path) -> bytes:
    with zipfile.ZipFile(fmu) as archive:
        return archive.read(MODEL_DESCRIPTION)


@pytest.fixture(scope="module")
def raw_fmu(tmp_path_factory) -> pathlib.Path:
    return _build_raw_fmu(tmp_path_factory.mktemp("raw"))


@pytest.fixture(scope="module")
def fmu(raw_fmu, tmp_path_factory) -> pathlib.Path:
    return _completed(raw_fmu, tmp_path_factory.mktemp("completed") / "MdTestTinySlave.fmu")


def _by_name(model_description):
    return {v.name: v for v in model_description.modelVariables}


# --- validation ---------------------------------------------------------------------------------


def test_fmpy_rejects_the_raw_pythonfmu_fmu(raw_fmu):
    problems = validate_fmu(str(raw_fmu))
    assert any("InitialUnknowns" in problem for problem in problems), problems


def test_fmpy_validates_the_completed_fmu(fmu):
    assert validate_fmu(str(fmu)) == []


# --- what fmpy reads ----------------------------------------------------------------------------


def test_units_declared_types_display_units_and_bounds(fmu):
    md = read_model_description(str(fmu))
    assert md.guid == COMPLETE_KWARGS["guid"]
    assert md.generationDateAndTime is None
    assert md.description == COMPLETE_KWARGS["description"]
    experiment = md.defaultExperiment  # fmpy keeps these as text
    assert [float(experiment.startTime), float(experiment.stopTime)] == [0.0, 1.0]
    assert [float(experiment.stepSize), float(experiment.tolerance)] == [1e-3, 1e-6]
    assert md.coSimulation.canGetAndSetFMUstate is True

    units = {unit.name: unit for unit in md.unitDefinitions}
    assert set(units) == {"1", "N/m", "N.s/m", "kg", "m", "rad/s", "m/s", "N", "rad"}
    assert all(getattr(units["1"].baseUnit, b) == 0 for b in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"))
    assert (units["N"].baseUnit.kg, units["N"].baseUnit.m, units["N"].baseUnit.s) == (1, 1, -2)
    deg = {d.name: d for d in units["rad"].displayUnits}["deg"]
    assert deg.factor == pytest.approx(180.0 / math.pi, rel=1e-15)
    assert {d.name: d.factor for d in units["m"].displayUnits} == {"mm": 1000.0}

    types = {t.name: t for t in md.typeDefinitions}
    assert types["Force"].unit == "N" and types["Force"].quantity == "Force"
    assert types["TranslationalSpringConstant"].unit == "N/m"

    variables = _by_name(md)
    for meta in VARIABLES:
        variable = variables[meta.name]
        assert variable.description == meta.description
        assert variable.causality == meta.causality
        assert variable.variability == meta.variability
        assert variable.unit == meta.unit  # dimensionless ones too: unit "1"
        assert variable.declaredType.name == UNITS[meta.unit].quantity
        assert variable.displayUnit == meta.display_unit
        for bound in ("min", "max"):  # fmpy keeps bounds as text
            read = getattr(variable, bound)
            assert (None if read is None else float(read)) == getattr(meta, bound)
    assert float(variables["k"].start) == 20000.0 and variables["k"].initial == "exact"
    assert variables["f_static"].initial == "exact" and variables["f"].initial == "calculated"


def test_outputs_and_initial_unknowns_dependencies(fmu):
    md = read_model_description(str(fmu))

    def dependencies(unknowns):
        return {
            u.variable.name: None if u.dependencies is None else tuple(d.name for d in u.dependencies)
            for u in unknowns
        }

    assert dependencies(md.outputs) == {"f": ("x", "v"), "theta": ("x",), "f_static": ()}
    # f_static has initial="exact": its start value is known, so it is no initial unknown.
    assert dependencies(md.initialUnknowns) == {
        "omega_n": ("k", "mass"),
        "zeta": None,
        "f": ("k", "c", "x", "v"),
        "theta": ("arm", "x"),
    }
    index = {v.name: i for i, v in enumerate(md.modelVariables, start=1)}
    for unknowns in (md.outputs, md.initialUnknowns):
        order = [index[u.variable.name] for u in unknowns]
        assert order == sorted(order)
        for u in unknowns:
            if u.dependencies:
                assert u.dependenciesKind == ["dependent"] * len(u.dependencies)
    assert md.derivatives == []


# --- reproducibility and GUID -------------------------------------------------------------------


def test_two_builds_give_byte_identical_fmus(tmp_path):
    first_raw = _build_raw_fmu(tmp_path / "build1")
    second_raw = _build_raw_fmu(tmp_path / "build2")
    assert _raw_xml(first_raw) != _raw_xml(second_raw)  # pythonfmu: random GUID, time stamp
    first = _completed(first_raw, tmp_path / "first.fmu", guid=None)
    second = _completed(second_raw, tmp_path / "second.fmu", guid=None)
    assert first.read_bytes() == second.read_bytes()
    with zipfile.ZipFile(first) as archive:
        names = archive.namelist()
        assert names == sorted(names)
        assert {info.date_time for info in archive.infolist()} == {(1980, 1, 1, 0, 0, 0)}
        assert not any("__pycache__" in name for name in names)


def test_complete_is_deterministic(raw_fmu):
    xml = _raw_xml(raw_fmu)
    assert complete(xml, VARIABLES, **COMPLETE_KWARGS) == complete(xml, list(VARIABLES), **COMPLETE_KWARGS)


def test_a_changed_variable_changes_the_guid(raw_fmu):
    xml = _raw_xml(raw_fmu)

    def guid(variables):
        md = complete(xml, variables, **{**COMPLETE_KWARGS, "guid": None})
        return ElementTree.fromstring(md).get("guid")

    changed = tuple(
        dataclasses.replace(v, max=40000.0) if v.name == "k" else v for v in VARIABLES
    )
    assert guid(VARIABLES) == guid(VARIABLES)
    assert guid(VARIABLES) != guid(changed)


def test_guid_for_is_a_content_hash():
    assert guid_for(b"model", b"v1") == guid_for(b"model", b"v1")
    assert guid_for(b"model", b"v1") != guid_for(b"model", b"v2")
    assert guid_for(b"ab", b"c") != guid_for(b"a", b"bc")
    assert guid_for(b"x").startswith("{") and len(guid_for(b"x")) == 38


def test_write_reproducible_zip_ignores_file_times(tmp_path):
    folder = tmp_path / "fmu"
    (folder / "resources").mkdir(parents=True)
    (folder / MODEL_DESCRIPTION).write_text("<fmiModelDescription/>")
    (folder / "resources" / "a.txt").write_text("a")
    write_reproducible_zip(folder, tmp_path / "one.fmu")
    import os

    os.utime(folder / "resources" / "a.txt", (1e9, 1e9))
    write_reproducible_zip(folder, tmp_path / "two.fmu")
    assert (tmp_path / "one.fmu").read_bytes() == (tmp_path / "two.fmu").read_bytes()


# --- it still runs --------------------------------------------------------------------------------


def test_the_completed_fmu_simulates(fmu):
    result = simulate_fmu(
        str(fmu), stop_time=0.01, output_interval=1e-3,
        start_values={"x": 0.01, "v": 0.1, "k": 30000.0}, output=["f", "theta"],
    )
    last = result[-1]
    assert last["f"] == pytest.approx(-(30000.0 * 0.01 + 1500.0 * 0.1))
    assert last["theta"] == pytest.approx(0.01 / 0.5)


# --- bad inputs ---------------------------------------------------------------------------------


def _replace(name, **changes):
    return tuple(dataclasses.replace(v, **changes) if v.name == name else v for v in VARIABLES)


BAD_INPUTS = {
    "not in the xml": (VARIABLES + (FmuVariable("ghost", "output", "continuous", "N", "?"),), "ghost"),
    "unknown unit": (_replace("k", unit="lbf/in"), "lbf/in"),
    "display unit of another unit": (_replace("f", display_unit="mm"), "'f'"),
    "dependency on a missing name": (_replace("f", depends_on=("x", "nope")), "nope"),
    "output depends on a parameter": (_replace("f", depends_on=("k",)), "'k'"),
    "initial unknown depends on an output": (_replace("theta", initial_depends_on=("f",)), "'f'"),
    "depends_on on a non-output": (_replace("k", depends_on=("x",)), "'k'"),
    "initial_depends_on on an exact output": (_replace("f_static", initial_depends_on=("x",)), "f_static"),
    "causality differs from pythonfmu's": (_replace("c", causality="input", variability="continuous"), "'c'"),
    "start differs from the slave's": (_replace("mass", start=60.0), "mass"),
    "start outside min/max": (_replace("arm", min=1.0), "arm"),
    "empty description": (_replace("v", description=""), "'v'"),
    "real without metadata": (tuple(v for v in VARIABLES if v.name != "zeta"), "zeta"),
    "initial not allowed for a parameter": (_replace("k", initial="calculated"), "'k'"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_inputs_raise_value_error_naming_the_variable(raw_fmu, case):
    variables, expected = BAD_INPUTS[case]
    with pytest.raises(ValueError, match=expected.replace("?", r"\?")):
        complete(_raw_xml(raw_fmu), variables, **COMPLETE_KWARGS)


def test_bad_capability_and_experiment_raise_value_error(raw_fmu):
    xml = _raw_xml(raw_fmu)
    with pytest.raises(ValueError, match="canFly"):
        complete(xml, VARIABLES, **{**COMPLETE_KWARGS, "capabilities": {"canFly": True}})
    with pytest.raises(ValueError, match="stepsize"):
        complete(xml, VARIABLES, **{**COMPLETE_KWARGS, "default_experiment": {"stepsize": 1e-3}})


# --- describe: the same description from the variables alone ----------------------------------

#: What pythonfmu's builder writes into CoSimulation by default (its FMI2_MODEL_OPTIONS, plus
#: canNotUseMemoryManagementFunctions), overridden by COMPLETE_KWARGS' capabilities.
PYTHONFMU_FLAGS = {
    "needsExecutionTool": True,
    "canHandleVariableCommunicationStepSize": True,
    "canInterpolateInputs": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canNotUseMemoryManagementFunctions": True,
    "canGetAndSetFMUstate": False,
    "canSerializeFMUstate": False,
}

DESCRIBE_KWARGS = dict(
    COMPLETE_KWARGS, model_identifier="MdTestTinySlave", log_categories=LOG_CATEGORIES,
    capabilities={**PYTHONFMU_FLAGS, **COMPLETE_KWARGS["capabilities"]},
)


def test_describe_writes_what_complete_writes_from_pythonfmus_xml(raw_fmu):
    """Byte for byte: pythonfmu's XML adds nothing the variables do not say (its log
    categories are fmi2slave.LOG_CATEGORIES, its flags PYTHONFMU_FLAGS)."""
    assert describe(VARIABLES, **DESCRIBE_KWARGS) == complete(_raw_xml(raw_fmu), VARIABLES, **COMPLETE_KWARGS)
    guid = {"guid": None}
    assert describe(VARIABLES, **{**DESCRIBE_KWARGS, **guid}) == \
        complete(_raw_xml(raw_fmu), VARIABLES, **{**COMPLETE_KWARGS, **guid})


def test_describe_numbers_the_variables_in_order_and_validates(tmp_path):
    folder = tmp_path / "fmu"
    folder.mkdir()
    (folder / MODEL_DESCRIPTION).write_bytes(describe(VARIABLES, **DESCRIBE_KWARGS))
    write_reproducible_zip(folder, tmp_path / "described.fmu")
    md = read_model_description(str(tmp_path / "described.fmu"))
    assert [(v.name, v.valueReference) for v in md.modelVariables] == \
        [(v.name, i) for i, v in enumerate(VARIABLES)]
    assert md.coSimulation.modelIdentifier == "MdTestTinySlave"
    assert validate_fmu(str(tmp_path / "described.fmu")) == []


def test_describe_leaves_out_flags_not_given():
    root = ElementTree.fromstring(describe(VARIABLES, **{**DESCRIBE_KWARGS, "capabilities": None,
                                                         "log_categories": None}))
    assert root.find("CoSimulation").attrib == {"modelIdentifier": "MdTestTinySlave"}
    assert root.find("LogCategories") is None


#: The BAD_INPUTS that are about the variables themselves, not about pythonfmu's XML.
DESCRIBE_BAD_INPUTS = sorted(set(BAD_INPUTS) - {
    "not in the xml", "causality differs from pythonfmu's", "start differs from the slave's",
    "real without metadata"})


@pytest.mark.parametrize("case", DESCRIBE_BAD_INPUTS)
def test_describe_rejects_the_same_bad_inputs(case):
    variables, expected = BAD_INPUTS[case]
    with pytest.raises(ValueError, match=expected.replace("?", r"\?")):
        describe(variables, **DESCRIBE_KWARGS)


@pytest.mark.parametrize("change, expected", [
    ({"model_identifier": "two words"}, "model_identifier"),
    ({"model_identifier": ""}, "model_identifier"),
    ({"log_categories": {"logAll": "bell \x07"}}, "control character"),
    ({"capabilities": {"canFly": True}}, "canFly"),
    ({"default_experiment": {"stepsize": 1e-3}}, "stepsize"),
], ids=["blank in identifier", "empty identifier", "control character", "unknown flag", "unknown experiment key"])
def test_describe_rejects_bad_arguments(change, expected):
    with pytest.raises(ValueError, match=expected):
        describe(VARIABLES, **{**DESCRIBE_KWARGS, **change})


def test_describe_rejects_twice_the_same_name_and_non_variables():
    with pytest.raises(ValueError, match="'k'"):
        describe(VARIABLES + (VARIABLES[0],), **DESCRIBE_KWARGS)
    with pytest.raises(ValueError, match="FmuVariable"):
        describe(VARIABLES + ("k2",), **DESCRIBE_KWARGS)
