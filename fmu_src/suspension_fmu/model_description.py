"""Write a complete FMI 2.0 co-simulation model description.

`describe` writes it from the project's `FmuVariable` list alone: value references 0..N-1 in
list order. This is what the build uses (it does not run pythonfmu's builder).

`complete` does the same starting from the modelDescription.xml that pythonfmu's builder
writes (kept for FMUs built with it: `packaging.rewrite_model_description`). pythonfmu 0.7.0
writes only names, value references, causality, variability, initial and start values, a
random GUID and a time stamp. Its ModelStructure lists the Outputs but no InitialUnknowns, so
``fmpy validate`` rejects the FMU. It writes no units, declared types, min/max or descriptions
either.

Both write, at the level of the Modelica Reference FMUs:

- UnitDefinitions (SI base unit exponents, display units) for every unit used,
- TypeDefinitions: one declared type per physical quantity used,
- ScalarVariables with description, declaredType, unit, displayUnit, min, max, start,
- a DefaultExperiment,
- ModelStructure with Outputs and InitialUnknowns and their dependencies.

The output is deterministic: the same inputs give byte-identical XML (no generationDateAndTime,
which FMI 2.0 makes optional; the GUID is given by the caller, see `guid_for`).

Everything that is checked raises ValueError with the variable, the value and the rule, so a
mistake in the slave's metadata fails at build time and not in somebody's simulator.
"""

from __future__ import annotations

import hashlib
import math
import re
import uuid
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Mapping, Sequence

from .variables import FmuVariable

__all__ = [
    "UNITS",
    "Unit",
    "DisplayUnit",
    "complete",
    "describe",
    "guid_for",
]


# ---------------------------------------------------------------------------------------------
# Units and declared types
# ---------------------------------------------------------------------------------------------

#: The SI base units of FMI 2.0 (fmi2Unit.xsd, element BaseUnit), in the standard's order.
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: Factor from radian to degree, for the display units "deg" and "deg/s".
RAD_TO_DEG = 57.29577951308232


@dataclass(frozen=True)
class DisplayUnit:
    """A DisplayUnit of FMI 2.0: ``display_value = factor * value + offset``."""

    name: str
    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class Unit:
    """One Unit of UnitDefinitions and the declared type (SimpleType) that uses it.

    `base` holds the exponents of the SI base units (``{"kg": 1, "m": 1, "s": -2}`` for N).
    `quantity` is the physical quantity (Modelica naming), which is also the name of the
    declared type written to TypeDefinitions.
    """

    name: str
    quantity: str
    base: Mapping[str, int]
    display_units: tuple[DisplayUnit, ...] = ()


def _units(*units: Unit) -> dict[str, Unit]:
    return {unit.name: unit for unit in units}


#: The accepted unit strings (the keys) and their definitions. ``"1"`` is dimensionless: a
#: unit with no base-unit exponents, so that every Real carries a unit.
UNITS: dict[str, Unit] = _units(
    Unit("1", "Dimensionless", {}),
    Unit("m", "Length", {"m": 1}, (DisplayUnit("mm", 1000.0),)),
    Unit("m/s", "Velocity", {"m": 1, "s": -1}),
    Unit("m/s2", "Acceleration", {"m": 1, "s": -2}),
    Unit("rad", "Angle", {"rad": 1}, (DisplayUnit("deg", RAD_TO_DEG),)),
    Unit("rad/s", "AngularVelocity", {"s": -1, "rad": 1}, (DisplayUnit("deg/s", RAD_TO_DEG),)),
    Unit("rad/s2", "AngularAcceleration", {"s": -2, "rad": 1}),
    Unit("N", "Force", {"kg": 1, "m": 1, "s": -2}),
    Unit("N.m", "Torque", {"kg": 1, "m": 2, "s": -2}),
    Unit("N/m", "TranslationalSpringConstant", {"kg": 1, "s": -2}),
    Unit("N.s/m", "TranslationalDampingConstant", {"kg": 1, "s": -1}),
    Unit("N.m/rad", "RotationalSpringConstant", {"kg": 1, "m": 2, "s": -2, "rad": -1}),
    Unit("N.m.s/rad", "RotationalDampingConstant", {"kg": 1, "m": 2, "s": -1, "rad": -1}),
    Unit("kg", "Mass", {"kg": 1}),
    Unit("kg.m2", "MomentOfInertia", {"kg": 1, "m": 2}),
    Unit("s", "Time", {"s": 1}),
)

#: The unit string of dimensionless variables.
DIMENSIONLESS = "1"


# ---------------------------------------------------------------------------------------------
# FMI 2.0 rules on causality, variability and initial
# ---------------------------------------------------------------------------------------------

CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local", "independent")
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")

#: Default of `initial` per (variability, causality) (FMI 2.0, section 2.2.7, the table of
#: "initial"); a combination missing here is not allowed. ``None``: no `initial` attribute
#: is allowed (inputs and the independent variable).
INITIAL_DEFAULTS: dict[tuple[str, str], str | None] = {
    ("constant", "output"): "exact",
    ("constant", "local"): "exact",
    ("fixed", "parameter"): "exact",
    ("fixed", "calculatedParameter"): "calculated",
    ("fixed", "local"): "calculated",
    ("tunable", "parameter"): "exact",
    ("tunable", "calculatedParameter"): "calculated",
    ("tunable", "local"): "calculated",
    ("discrete", "input"): None,
    ("discrete", "output"): "calculated",
    ("discrete", "local"): "calculated",
    ("continuous", "input"): None,
    ("continuous", "output"): "calculated",
    ("continuous", "local"): "calculated",
    ("continuous", "independent"): None,
}

#: The values of `initial` allowed per (variability, causality), same table.
INITIAL_ALLOWED: dict[tuple[str, str], tuple[str, ...]] = {
    ("constant", "output"): ("exact",),
    ("constant", "local"): ("exact",),
    ("fixed", "parameter"): ("exact",),
    ("fixed", "calculatedParameter"): ("approx", "calculated"),
    ("fixed", "local"): ("approx", "calculated"),
    ("tunable", "parameter"): ("exact",),
    ("tunable", "calculatedParameter"): ("approx", "calculated"),
    ("tunable", "local"): ("approx", "calculated"),
    ("discrete", "input"): (),
    ("discrete", "output"): ("exact", "approx", "calculated"),
    ("discrete", "local"): ("exact", "approx", "calculated"),
    ("continuous", "input"): (),
    ("continuous", "output"): ("exact", "approx", "calculated"),
    ("continuous", "local"): ("exact", "approx", "calculated"),
    ("continuous", "independent"): (),
}

#: Capability flags of the CoSimulation element (fmi2ModelDescription.xsd), in schema order.
COSIMULATION_FLAGS = (
    "needsExecutionTool",
    "canHandleVariableCommunicationStepSize",
    "canInterpolateInputs",
    "canRunAsynchronuously",  # sic, the standard's spelling
    "canBeInstantiatedOnlyOncePerProcess",
    "canNotUseMemoryManagementFunctions",
    "canGetAndSetFMUstate",
    "canSerializeFMUstate",
    "providesDirectionalDerivative",
)

#: Attributes of DefaultExperiment, in schema order.
DEFAULT_EXPERIMENT_ATTRIBUTES = ("startTime", "stopTime", "tolerance", "stepSize")

#: One part of a structured name (FMI 2.0, section 2.2.9): an identifier with optional array
#: indices, or a quoted name.
_NAME_PART = r"(?:[A-Za-z_][A-Za-z0-9_]*|'[^'\\]+')(?:\[[0-9]+(?:,[0-9]+)*\])?"
STRUCTURED_NAME = re.compile(rf"{_NAME_PART}(?:\.{_NAME_PART})*")

#: A model identifier: a C identifier (FMI 2.0, section 2.2.1; it prefixes function names).
IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------


def guid_for(*parts: bytes) -> str:
    """Return a GUID derived from content: the same parts give the same GUID.

    The GUID of an FMU is the "fingerprint of xml-file content" (fmi2ModelDescription.xsd).
    Pass everything that defines the model, e.g. the slave's source, the model file and a
    canonical form of the variable metadata. Each part is length-prefixed before hashing so
    that ``(b"ab", b"c")`` and ``(b"a", b"bc")`` differ. The result is a UUID (version 5,
    in the URL namespace) of the SHA-256 hex digest, written in braces as the Reference FMUs do.
    """
    digest = hashlib.sha256()
    for part in parts:
        if not isinstance(part, (bytes, bytearray)):
            raise TypeError(f"guid_for: every part must be bytes, got {type(part).__name__}")
        digest.update(len(part).to_bytes(8, "big"))
        digest.update(part)
    name = "urn:sha256:" + digest.hexdigest()
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, name)) + "}"


def complete(
    xml: bytes,
    variables: Sequence[FmuVariable],
    *,
    model_name: str,
    description: str,
    guid: str | None,
    default_experiment: Mapping[str, float],
    generation_tool: str,
    version: str,
    capabilities: Mapping[str, bool] | None = None,
) -> bytes:
    """Return a complete, deterministic FMI 2.0 model description built from pythonfmu's XML.

    `xml` is the modelDescription.xml pythonfmu wrote; the order of its ScalarVariables (the
    indices used in ModelStructure) and its value references are kept. `variables` gives the
    metadata of every Real variable in it. `default_experiment` holds any of ``startTime``,
    ``stopTime``, ``stepSize``, ``tolerance``. `capabilities` overrides CoSimulation flags
    (e.g. ``{"canGetAndSetFMUstate": True}``).

    `guid` is written as given; ``None`` derives it with `guid_for` from the rest of the
    completed description, so it changes whenever any of the metadata changes.

    Raises ValueError for inconsistent inputs; the message names the variable, the value and
    the rule broken.
    """
    return _write(_parse(xml), variables, model_name=model_name, description=description,
                  guid=guid, default_experiment=default_experiment,
                  generation_tool=generation_tool, version=version, capabilities=capabilities)


def describe(
    variables: Sequence[FmuVariable],
    *,
    model_name: str,
    model_identifier: str,
    description: str,
    guid: str | None,
    default_experiment: Mapping[str, float],
    generation_tool: str,
    version: str,
    capabilities: Mapping[str, bool] | None = None,
    log_categories: Mapping[str, str] | None = None,
) -> bytes:
    """Return a complete, deterministic FMI 2.0 co-simulation model description of `variables`.

    The variables get the value references 0..N-1 in the order given (the slave serves them
    by that index). `model_identifier` names the binaries (binaries/<platform>/<id>.so).
    `capabilities` sets CoSimulation flags; a flag not given is left out (FMI default: false).
    `log_categories` maps category names to descriptions (LogCategories). The other arguments
    are those of `complete`, with the same checks and the same output for the same content.
    """
    if not isinstance(model_identifier, str) or not IDENTIFIER.fullmatch(model_identifier):
        raise ValueError(f"model_identifier={model_identifier!r}: must be a C identifier "
                         "(it names the binaries and prefixes their FMI functions)")
    return _write(_skeleton(variables, model_identifier, log_categories or {}), variables,
                  model_name=model_name, description=description, guid=guid,
                  default_experiment=default_experiment, generation_tool=generation_tool,
                  version=version, capabilities=capabilities)


def _skeleton(variables: Sequence[FmuVariable], model_identifier: str,
              log_categories: Mapping[str, str]) -> ET.Element:
    """The raw form `_write` completes: the CoSimulation element, LogCategories and one Real
    ScalarVariable per variable with name, value reference, causality, variability and initial
    (what `_write` otherwise reads from pythonfmu's XML; start, unit etc. come from the
    variable itself in either case)."""
    root = ET.Element("fmiModelDescription", {"fmiVersion": "2.0"})
    ET.SubElement(root, "CoSimulation", {"modelIdentifier": model_identifier})
    if log_categories:
        categories = ET.SubElement(root, "LogCategories")
        for name, text in log_categories.items():
            if not (isinstance(name, str) and name and isinstance(text, str)):
                raise ValueError(f"log_categories: {name!r}: {text!r} must be a name and a text")
            _check_text(f"log category {name!r}", name + text)
            ET.SubElement(categories, "Category", {"name": name, "description": text})
    model_variables = ET.SubElement(root, "ModelVariables")
    for vr, variable in enumerate(variables):
        if not isinstance(variable, FmuVariable):
            raise ValueError(f"expected FmuVariable, got {variable!r}")
        attributes = {"name": variable.name, "valueReference": str(vr),
                      "causality": variable.causality, "variability": variable.variability}
        if variable.initial is not None:
            attributes["initial"] = variable.initial
        ET.SubElement(ET.SubElement(model_variables, "ScalarVariable", attributes), "Real")
    return root


def _write(
    root: ET.Element,
    variables: Sequence[FmuVariable],
    *,
    model_name: str,
    description: str,
    guid: str | None,
    default_experiment: Mapping[str, float],
    generation_tool: str,
    version: str,
    capabilities: Mapping[str, bool] | None,
) -> bytes:
    """`complete` and `describe`: merge the raw form `root` with `variables`, check, write."""
    raw_variables = _raw_scalar_variables(root)
    by_name = _index_metadata(variables, raw_variables)
    rows = [_variable_row(raw, by_name.get(raw.get("name"))) for raw in raw_variables]

    _check_dependencies(rows)

    description_root = _model_description(
        root,
        rows,
        model_name=model_name,
        description=description,
        guid="",
        default_experiment=default_experiment,
        generation_tool=generation_tool,
        version=version,
        capabilities=capabilities or {},
    )
    if guid is None:
        guid = guid_for(_serialize(description_root))
    if not isinstance(guid, str) or not guid.strip():
        raise ValueError(f"guid must be a non-empty string or None, got {guid!r}")
    _check_text("guid", guid)
    description_root.set("guid", guid)
    return _serialize(description_root)


# ---------------------------------------------------------------------------------------------
# Reading pythonfmu's XML and merging it with the metadata
# ---------------------------------------------------------------------------------------------


@dataclass
class _Row:
    """One ScalarVariable: what pythonfmu wrote, merged with its `FmuVariable` (if Real)."""

    index: int  # 1-based ScalarVariable index, as used in ModelStructure
    raw: ET.Element  # pythonfmu's ScalarVariable element
    type_name: str  # "Real", "Integer", "Boolean", "String", "Enumeration"
    causality: str
    variability: str
    initial: str | None  # effective value (the FMI default applied); None for inputs
    start: str | None  # start as text, None if there is none
    meta: FmuVariable | None

    @property
    def name(self) -> str:
        return self.raw.get("name")


def _parse(xml: bytes) -> ET.Element:
    """Parse pythonfmu's XML and check that it is an FMI 2.0 co-simulation description."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as error:
        raise ValueError(f"modelDescription.xml is not well-formed XML: {error}") from None
    if root.tag != "fmiModelDescription" or root.get("fmiVersion") != "2.0":
        raise ValueError(
            f"expected an FMI 2.0 fmiModelDescription, got <{root.tag}> with "
            f"fmiVersion={root.get('fmiVersion')!r}"
        )
    if root.find("CoSimulation") is None:
        raise ValueError("modelDescription.xml has no CoSimulation element (pythonfmu writes one)")
    if root.find("ModelVariables") is None:
        raise ValueError("modelDescription.xml has no ModelVariables element")
    return root


def _raw_scalar_variables(root: ET.Element) -> list[ET.Element]:
    """Return pythonfmu's ScalarVariables in document order, checking unique names."""
    elements = root.find("ModelVariables").findall("ScalarVariable")
    seen: set[str] = set()
    for element in elements:
        name = element.get("name")
        if name in seen:
            raise ValueError(f"variable {name!r} appears twice in modelDescription.xml "
                             "(FMI 2.0: variable names must be unique)")
        seen.add(name)
    return elements


def _index_metadata(
    variables: Sequence[FmuVariable], raw_variables: list[ET.Element]
) -> dict[str, FmuVariable]:
    """Map names to metadata; every metadata entry must name a variable of the XML."""
    in_xml = {element.get("name") for element in raw_variables}
    by_name: dict[str, FmuVariable] = {}
    for variable in variables:
        if not isinstance(variable, FmuVariable):
            raise ValueError(f"expected FmuVariable, got {variable!r}")
        if variable.name in by_name:
            raise ValueError(f"variable {variable.name!r} is given twice in `variables`")
        if variable.name not in in_xml:
            raise ValueError(
                f"variable {variable.name!r} is in `variables` but not in the modelDescription.xml "
                "written by pythonfmu (was it registered with register_variable?)"
            )
        by_name[variable.name] = variable
    return by_name


def _type_element(raw: ET.Element) -> ET.Element:
    """The type child (Real, Integer, ...) of a ScalarVariable."""
    children = [child for child in raw if child.tag in ("Real", "Integer", "Boolean", "String", "Enumeration")]
    if len(children) != 1:
        raise ValueError(f"variable {raw.get('name')!r} has no single type element in modelDescription.xml")
    return children[0]


def _variable_row(raw: ET.Element, meta: FmuVariable | None) -> _Row:
    """Merge one ScalarVariable with its metadata and check the FMI rules that apply to it."""
    name = raw.get("name")
    type_element = _type_element(raw)
    if not STRUCTURED_NAME.fullmatch(name):
        raise ValueError(
            f"variable {name!r}: not a legal structured name (FMI 2.0 section 2.2.9: "
            "identifiers [A-Za-z_][A-Za-z0-9_]* with optional [i] indices, joined by '.')"
        )
    if type_element.tag == "Real" and meta is None:
        raise ValueError(
            f"variable {name!r} is a Real in modelDescription.xml but has no FmuVariable in "
            "`variables` (every Real needs unit and description)"
        )
    if type_element.tag != "Real" and meta is not None:
        raise ValueError(f"variable {name!r}: FmuVariable describes Reals, but the XML has {type_element.tag}")

    causality = raw.get("causality", "local")
    variability = raw.get("variability") or "continuous"  # the FMI 2.0 default
    initial = raw.get("initial")
    if meta is not None:
        causality = _agree(name, "causality", meta.causality, causality)
        variability = _agree(name, "variability", meta.variability, variability)
        if meta.initial is not None:
            initial = _agree(name, "initial", meta.initial, initial) if initial else meta.initial

    if type_element.tag not in ("Real",) and variability == "continuous":
        raise ValueError(
            f"variable {name!r}: a {type_element.tag} cannot have variability='continuous' "
            "(FMI 2.0: only Reals are continuous; pass variability to pythonfmu)"
        )
    initial = _check_combination(name, causality, variability, initial)
    start = _start_text(name, type_element, meta, causality, variability, initial)
    if meta is not None:
        _check_meta(meta, start)
    return _Row(
        index=0,
        raw=raw,
        type_name=type_element.tag,
        causality=causality,
        variability=variability,
        initial=initial,
        start=start,
        meta=meta,
    )  # the index is set by `_number_rows`


def _agree(name: str, attribute: str, declared: str, written: str | None) -> str:
    """The metadata and pythonfmu's XML must say the same thing."""
    if written is not None and declared != written:
        raise ValueError(
            f"variable {name!r}: {attribute}={declared!r} in FmuVariable but {attribute}={written!r} "
            "in pythonfmu's XML (register the variable with the same value)"
        )
    return declared


def _check_combination(name: str, causality: str, variability: str, initial: str | None) -> str | None:
    """Check causality/variability/initial against the FMI 2.0 tables; return effective initial."""
    if causality not in CAUSALITIES:
        raise ValueError(f"variable {name!r}: causality={causality!r} is not one of {CAUSALITIES}")
    if variability not in VARIABILITIES:
        raise ValueError(f"variable {name!r}: variability={variability!r} is not one of {VARIABILITIES}")
    key = (variability, causality)
    if key not in INITIAL_DEFAULTS:
        raise ValueError(
            f"variable {name!r}: causality={causality!r} with variability={variability!r} "
            "is not allowed (FMI 2.0 section 2.2.7)"
        )
    if initial is None:
        return INITIAL_DEFAULTS[key]
    if initial not in INITIAL_ALLOWED[key]:
        allowed = INITIAL_ALLOWED[key] or "no initial attribute"
        raise ValueError(
            f"variable {name!r}: initial={initial!r} is not allowed for causality={causality!r}, "
            f"variability={variability!r} (FMI 2.0 section 2.2.7 allows {allowed})"
        )
    return initial


def _start_text(
    name: str,
    type_element: ET.Element,
    meta: FmuVariable | None,
    causality: str,
    variability: str,
    initial: str | None,
) -> str | None:
    """Decide the start value and check the FMI 2.0 rules on it.

    A start value is required for inputs and for initial exact/approx, and forbidden for
    initial calculated and the independent variable. pythonfmu writes the value its Python
    attribute had at build time; a start in the metadata must agree with it.
    """
    written = type_element.get("start")
    if meta is not None and meta.start is not None:
        declared = _real_text(meta.start)
        if written is not None and not _same_real(written, meta.start):
            raise ValueError(
                f"variable {name!r}: start={meta.start!r} in FmuVariable but the slave's attribute "
                f"was {written} when pythonfmu built the FMU (set the attribute to the same value)"
            )
        start = declared
    else:
        start = None if written is None else (_real_text(float(written)) if type_element.tag == "Real" else written)

    needs_start = causality == "input" or initial in ("exact", "approx")
    if needs_start and start is None:
        raise ValueError(
            f"variable {name!r}: causality={causality!r}, initial={initial!r} requires a start "
            "value (FMI 2.0 section 2.2.7)"
        )
    if (initial == "calculated" or causality == "independent") and start is not None:
        raise ValueError(
            f"variable {name!r}: initial={initial!r} must not have a start value, got {start} "
            "(FMI 2.0 section 2.2.7)"
        )
    return start


def _check_meta(meta: FmuVariable, start: str | None) -> None:
    """Check the unit, display unit, description and min/max of one Real."""
    name = meta.name
    if meta.unit != DIMENSIONLESS and meta.unit not in UNITS:
        raise ValueError(
            f"variable {name!r}: unit={meta.unit!r} is not a known unit "
            f"(use one of {[DIMENSIONLESS, *UNITS]})"
        )
    if meta.display_unit is not None:
        display_names = [d.name for d in UNITS[meta.unit].display_units] if meta.unit in UNITS else []
        if meta.display_unit not in display_names:
            raise ValueError(
                f"variable {name!r}: display_unit={meta.display_unit!r} is not a display unit of "
                f"unit {meta.unit!r} (known: {display_names})"
            )
    if not meta.description or not meta.description.strip():
        raise ValueError(f"variable {name!r}: description is empty (every variable needs one)")
    _check_text(f"description of variable {name!r}", meta.description)
    for bound in ("min", "max"):
        value = getattr(meta, bound)
        if value is not None and math.isnan(value):
            raise ValueError(f"variable {name!r}: {bound}=nan is not a bound")
    if meta.min is not None and meta.max is not None and meta.min > meta.max:
        raise ValueError(f"variable {name!r}: min={meta.min!r} is greater than max={meta.max!r}")
    if start is not None:
        value = float(start)
        if meta.min is not None and value < meta.min:
            raise ValueError(f"variable {name!r}: start={value!r} is below min={meta.min!r}")
        if meta.max is not None and value > meta.max:
            raise ValueError(f"variable {name!r}: start={value!r} is above max={meta.max!r}")
    for field in ("depends_on", "initial_depends_on"):
        value = getattr(meta, field)
        if value is not None and (isinstance(value, str) or not isinstance(value, (tuple, list))):
            raise ValueError(f"variable {name!r}: {field} must be a tuple of names or None, got {value!r}")


def _check_text(what: str, text: str) -> None:
    """XML 1.0 cannot carry control characters other than tab, newline, carriage return."""
    if any(ord(c) < 0x20 and c not in "\t\n\r" for c in text):
        raise ValueError(f"{what} contains a control character, which XML cannot hold: {text!r}")


# ---------------------------------------------------------------------------------------------
# ModelStructure
# ---------------------------------------------------------------------------------------------


def _is_output_unknown(row: _Row) -> bool:
    """ModelStructure/Outputs: exactly all variables with causality="output"."""
    return row.causality == "output"


def _is_initial_unknown(row: _Row) -> bool:
    """ModelStructure/InitialUnknowns (fmi2ModelDescription.xsd, FMI 2.0 section 2.2.8).

    (1) outputs with initial approx or calculated, (2) calculatedParameters, (3) continuous
    states and state derivatives with initial approx or calculated. A co-simulation FMU of
    this project exposes no Derivatives, so (3) never applies.
    """
    if row.causality == "output" and row.initial in ("approx", "calculated"):
        return True
    return row.causality == "calculatedParameter"


def _is_output_known(row: _Row) -> bool:
    """Knowns of Outputs at communication points: inputs (the continuous states and the
    independent variable are knowns too, but this project exposes neither)."""
    return row.causality == "input"


def _is_initial_known(row: _Row) -> bool:
    """Knowns of InitialUnknowns: inputs and variables with initial="exact" (parameters,
    constants, exact start values), plus the independent variable."""
    return row.causality in ("input", "independent") or row.initial == "exact"


def _number_rows(rows: list[_Row]) -> None:
    for index, row in enumerate(rows, start=1):
        row.index = index


def _check_dependencies(rows: list[_Row]) -> None:
    """Check every depends_on / initial_depends_on against the FMI 2.0 rules."""
    _number_rows(rows)
    by_name = {row.name: row for row in rows}
    for row in rows:
        meta = row.meta
        if meta is None:
            continue
        if meta.depends_on is not None:
            if not _is_output_unknown(row):
                raise ValueError(
                    f"variable {row.name!r}: depends_on is given but causality={row.causality!r}; "
                    "only outputs are listed in ModelStructure/Outputs"
                )
            _resolve(row, "depends_on", meta.depends_on, by_name, _is_output_known,
                     "ModelStructure/Outputs may depend only on inputs (the knowns at communication points)")
        if meta.initial_depends_on is not None:
            if not _is_initial_unknown(row):
                raise ValueError(
                    f"variable {row.name!r}: initial_depends_on is given but it is not an initial unknown "
                    f"(causality={row.causality!r}, initial={row.initial!r}); InitialUnknowns lists outputs "
                    "with initial approx/calculated and calculatedParameters"
                )
            _resolve(row, "initial_depends_on", meta.initial_depends_on, by_name, _is_initial_known,
                     "ModelStructure/InitialUnknowns may depend only on inputs and variables with initial='exact'")


def _resolve(
    row: _Row,
    field: str,
    names: Sequence[str],
    by_name: Mapping[str, _Row],
    is_known,
    rule: str,
) -> list[int]:
    """Turn dependency names into sorted, unique 1-based ScalarVariable indices."""
    indices = set()
    for name in names:
        known = by_name.get(name)
        if known is None:
            raise ValueError(f"variable {row.name!r}: {field} names {name!r}, which is not a variable of the FMU")
        if known is row:
            raise ValueError(f"variable {row.name!r}: {field} names the variable itself")
        if not is_known(known):
            raise ValueError(
                f"variable {row.name!r}: {field} names {name!r} (causality={known.causality!r}, "
                f"initial={known.initial!r}), which is not a legal known: {rule}"
            )
        indices.add(known.index)
    return sorted(indices)


def _unknown(parent: ET.Element, row: _Row, names: Sequence[str] | None, by_name: Mapping[str, _Row]) -> None:
    """Write one Unknown with its dependencies (None: attribute omitted = depends on all)."""
    unknown = ET.SubElement(parent, "Unknown", {"index": str(row.index)})
    if names is None:
        return
    indices = sorted({by_name[name].index for name in names})
    unknown.set("dependencies", " ".join(map(str, indices)))
    if indices:
        unknown.set("dependenciesKind", " ".join("dependent" for _ in indices))


def _model_structure(rows: list[_Row]) -> ET.Element:
    """ModelStructure: Outputs and InitialUnknowns, each ordered by ScalarVariable index."""
    by_name = {row.name: row for row in rows}
    structure = ET.Element("ModelStructure")
    outputs = [row for row in rows if _is_output_unknown(row)]
    if outputs:
        element = ET.SubElement(structure, "Outputs")
        for row in outputs:
            _unknown(element, row, row.meta.depends_on if row.meta else None, by_name)
    initial_unknowns = [row for row in rows if _is_initial_unknown(row)]
    if initial_unknowns:
        element = ET.SubElement(structure, "InitialUnknowns")
        for row in initial_unknowns:
            _unknown(element, row, row.meta.initial_depends_on if row.meta else None, by_name)
    return structure


# ---------------------------------------------------------------------------------------------
# Writing the description
# ---------------------------------------------------------------------------------------------


def _model_description(
    root: ET.Element,
    rows: list[_Row],
    *,
    model_name: str,
    description: str,
    guid: str,
    default_experiment: Mapping[str, float],
    generation_tool: str,
    version: str,
    capabilities: Mapping[str, bool],
) -> ET.Element:
    """Assemble fmiModelDescription in the element order of fmi2ModelDescription.xsd."""
    for what, text in (("model_name", model_name), ("description", description),
                       ("generation_tool", generation_tool), ("version", version)):
        if not isinstance(text, str) or not text:
            raise ValueError(f"{what} must be a non-empty string, got {text!r}")
        _check_text(what, text)

    # The attribute order of fmi2ModelDescription.xsd; author, copyright and license are
    # kept from pythonfmu's XML (the slave's class attributes) when it has them.
    given = {
        "fmiVersion": "2.0",
        "modelName": model_name,
        "guid": guid,
        "description": description,
        "author": root.get("author"),
        "version": version,
        "copyright": root.get("copyright"),
        "license": root.get("license"),
        "generationTool": generation_tool,
        "variableNamingConvention": "structured",
    }
    # guid is required; it may still be "" here and is set by the caller.
    attributes = {name: value for name, value in given.items() if value or name == "guid"}
    description_root = ET.Element("fmiModelDescription", attributes)

    description_root.append(_co_simulation(root.find("CoSimulation"), capabilities))
    used = _used_units(rows)
    if used:
        description_root.append(_unit_definitions(used))
        description_root.append(_type_definitions(used))
    log_categories = root.find("LogCategories")
    if log_categories is not None and len(log_categories):
        description_root.append(_log_categories(log_categories))
    description_root.append(_default_experiment(default_experiment))
    variables = ET.SubElement(description_root, "ModelVariables")
    for row in rows:
        variables.append(_scalar_variable(row))
    description_root.append(_model_structure(rows))
    return description_root


def _co_simulation(raw: ET.Element, capabilities: Mapping[str, bool]) -> ET.Element:
    """Keep pythonfmu's CoSimulation flags, override those given in `capabilities`."""
    for flag, value in capabilities.items():
        if flag not in COSIMULATION_FLAGS:
            raise ValueError(f"capabilities: {flag!r} is not a CoSimulation flag of FMI 2.0 ({COSIMULATION_FLAGS})")
        if not isinstance(value, bool):
            raise ValueError(f"capabilities: {flag}={value!r} must be a bool")
    model_identifier = raw.get("modelIdentifier")
    if not model_identifier:
        raise ValueError("CoSimulation has no modelIdentifier in pythonfmu's XML")
    element = ET.Element("CoSimulation", {"modelIdentifier": model_identifier})
    for flag in COSIMULATION_FLAGS:
        if flag in capabilities:
            element.set(flag, "true" if capabilities[flag] else "false")
        elif raw.get(flag) is not None:
            element.set(flag, raw.get(flag))
    return element


def _used_units(rows: list[_Row]) -> list[Unit]:
    """The units used by the variables, in the order of `UNITS` (stable output)."""
    names = {row.meta.unit for row in rows if row.meta is not None}
    return [unit for unit in UNITS.values() if unit.name in names]


def _unit_definitions(units: list[Unit]) -> ET.Element:
    """UnitDefinitions: BaseUnit exponents and DisplayUnits of each unit."""
    element = ET.Element("UnitDefinitions")
    for unit in units:
        unit_element = ET.SubElement(element, "Unit", {"name": unit.name})
        exponents = {base: str(unit.base[base]) for base in BASE_UNITS if unit.base.get(base)}
        ET.SubElement(unit_element, "BaseUnit", exponents)
        for display in unit.display_units:
            attributes = {"name": display.name}
            if display.factor != 1.0:
                attributes["factor"] = _real_text(display.factor)
            if display.offset != 0.0:
                attributes["offset"] = _real_text(display.offset)
            ET.SubElement(unit_element, "DisplayUnit", attributes)
    return element


def _type_definitions(units: list[Unit]) -> ET.Element:
    """TypeDefinitions: one Real SimpleType per physical quantity, named after it."""
    element = ET.Element("TypeDefinitions")
    for unit in units:
        simple_type = ET.SubElement(element, "SimpleType", {"name": unit.quantity})
        ET.SubElement(simple_type, "Real", {"quantity": unit.quantity, "unit": unit.name})
    return element


def _log_categories(raw: ET.Element) -> ET.Element:
    element = ET.Element("LogCategories")
    for category in raw.findall("Category"):
        attributes = {"name": category.get("name")}
        if category.get("description"):
            attributes["description"] = category.get("description")
        ET.SubElement(element, "Category", attributes)
    return element


def _default_experiment(values: Mapping[str, float]) -> ET.Element:
    """DefaultExperiment with the given times; unknown keys are an error."""
    for key, value in values.items():
        if key not in DEFAULT_EXPERIMENT_ATTRIBUTES:
            raise ValueError(f"default_experiment: {key!r} is not one of {DEFAULT_EXPERIMENT_ATTRIBUTES}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"default_experiment: {key}={value!r} must be a finite number")
    if values.get("stepSize", 1.0) <= 0 or values.get("tolerance", 1.0) <= 0:
        raise ValueError(f"default_experiment: stepSize and tolerance must be positive, got {dict(values)}")
    if "startTime" in values and "stopTime" in values and values["stopTime"] < values["startTime"]:
        raise ValueError(f"default_experiment: stopTime < startTime in {dict(values)}")
    return ET.Element("DefaultExperiment", {
        key: _real_text(float(values[key])) for key in DEFAULT_EXPERIMENT_ATTRIBUTES if key in values
    })


def _scalar_variable(row: _Row) -> ET.Element:
    """One ScalarVariable with all attributes in a fixed order."""
    attributes = {"name": row.name, "valueReference": row.raw.get("valueReference")}
    meta = row.meta
    description = meta.description if meta is not None else row.raw.get("description")
    if description:
        attributes["description"] = description
    attributes["causality"] = row.causality
    attributes["variability"] = row.variability
    if row.initial is not None and INITIAL_DEFAULTS[(row.variability, row.causality)] is not None:
        attributes["initial"] = row.initial
    element = ET.Element("ScalarVariable", attributes)

    if meta is None:  # a non-Real variable: keep pythonfmu's type element as it is
        raw_type = _type_element(row.raw)
        ET.SubElement(element, raw_type.tag, dict(sorted(raw_type.attrib.items())))
        return element

    type_attributes: dict[str, str] = {}
    if meta.unit in UNITS:
        unit = UNITS[meta.unit]
        type_attributes["declaredType"] = unit.quantity
        type_attributes["unit"] = unit.name
        if meta.display_unit is not None:
            type_attributes["displayUnit"] = meta.display_unit
    if meta.min is not None:
        type_attributes["min"] = _real_text(meta.min)
    if meta.max is not None:
        type_attributes["max"] = _real_text(meta.max)
    if row.start is not None:
        type_attributes["start"] = row.start
    ET.SubElement(element, "Real", type_attributes)
    return element


def _real_text(value: float) -> str:
    """A Real as xs:double text that reads back to the same float (shortest repr)."""
    value = float(value)
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "INF" if value > 0 else "-INF"
    text = repr(value)
    return text[:-2] if text.endswith(".0") else text


def _same_real(text: str, value: float) -> bool:
    """Whether pythonfmu's start text (16 significant digits) is `value`."""
    return float(text) == float(f"{float(value):.16g}") or float(text) == float(value)


def _serialize(root: ET.Element) -> bytes:
    """UTF-8 XML with a declaration, two-space indentation and a final newline."""
    tree = ET.ElementTree(root)
    ET.indent(tree, space="  ")
    body = ET.tostring(root, encoding="unicode", short_empty_elements=True)
    # ElementTree writes "<a x='1' />"; the Reference FMUs write "<a x='1'/>". The text " />"
    # cannot occur inside an attribute value: ElementTree escapes ">" there.
    body = body.replace(" />", "/>")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + body + "\n").encode("utf-8")
