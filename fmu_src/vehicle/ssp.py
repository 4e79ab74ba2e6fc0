"""SSP 1.0 systems of FMUs: a small data model, a validating writer and a reader of what it writes.

A `System` is components (an FMU each, with parameter values), connections (an output of one
component to an input of another) and a fixed communication step. `write_ssp` checks it against
the FMUs' modelDescription.xml and writes an SSP archive (`.ssp`, a zip: SystemStructure.ssd at
the root, the FMUs under resources/, a short documentation/index.html); `write_ssd_folder` writes
the same files unpacked. `read_ssd` reads either back from the XML, which is what the engines
(`vehicle.engines`) run.

What the SystemStructure.ssd holds, and which engine reads what (libcosim 0.11 through
libcosimpy 0.0.6, fmpy 0.3.32):

- ssd:Component per component, `source="resources/<file>.fmu"`, with an ssd:Connector for every
  variable used in a connection or a parameter binding: kind input/output/parameter from the
  variable's causality, ssc:Real with the variable's unit.
- ssd:Units (top level): the units of those connectors with their SI base-unit exponents, as the
  FMUs' UnitDefinitions give them.
- ssd:Connections, output -> input only, no transformation.
- Parameter values inline: ssd:ParameterBinding / ssd:ParameterValues / ssv:ParameterSet with bare
  variable names (the component is the binding's owner). libcosim reads inline sets and .ssv
  files alike and applies the first set of each component as initial values (it only *warns*
  about a name it cannot apply, hence the validation here); fmpy's read_ssd reads both forms
  too, but its simulate_ssp ignores them (see vehicle.engines).
- ssd:DefaultExperiment startTime/stopTime, and the communication step as libcosim's annotation
  `com.opensimulationplatform` / osp:Algorithm / osp:FixedStepAlgorithm baseStepSize (libcosim's
  SSP loader reads the algorithm only from there; without it CosimExecution.from_ssp_file needs
  the step size given). SSP 1.0 has no element for it, so it is also stated in the system's
  description and in documentation/index.html.

libcosim parses the .ssd with Boost's property tree, which matches element names with their
prefixes as written, so the prefixes here are fixed: ssd, ssc, ssv, osp.

Standard library and fmpy-free: runs on the build machine, not inside an FMU.
"""

from __future__ import annotations

import hashlib
import html
import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from xml.etree import ElementTree as ET

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)

SSD_NAME = "SystemStructure.ssd"
OSP_ANNOTATION = "com.opensimulationplatform"
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")  # FMI 2.0 and SSP 1.0 alike
ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # a fixed time stamp: the same system gives the same bytes
NAME_RULE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
CAUSALITY_KIND = {"input": "input", "output": "output", "parameter": "parameter"}


class SSPError(ValueError):
    """A system that cannot be written (or an .ssd that cannot be read). `problems` holds one
    line per broken rule, each naming the component, the variable and the rule."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


# -- the data model -------------------------------------------------------------------------

@dataclass(frozen=True)
class Component:
    """One FMU instance: its name in the system (also the FMI instance name), the .fmu file, and
    the values of its parameters (FMI variable name -> value in the variable's unit)."""

    name: str
    fmu: Path
    parameters: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """An output of one component feeding an input of another, once per communication step."""

    start_component: str
    start_connector: str
    end_component: str
    end_connector: str

    def __str__(self):
        return (f"{self.start_component}.{self.start_connector} -> "
                f"{self.end_component}.{self.end_connector}")


@dataclass
class System:
    """Components, connections and the fixed-step experiment (times in s)."""

    name: str
    components: list
    connections: list = field(default_factory=list)
    step_size: float = 1e-3
    start_time: float = 0.0
    stop_time: float = 1.0
    description: str = ""


# -- what an FMU declares -------------------------------------------------------------------

@dataclass(frozen=True)
class Variable:
    """A ScalarVariable of a modelDescription.xml (min/max/start None when not declared)."""

    name: str
    value_reference: int
    causality: str
    variability: str
    type: str
    unit: str | None
    min: float | None
    max: float | None
    start: float | None
    description: str


@dataclass(frozen=True)
class FmuInterface:
    """What the writer needs of an FMU: identity, variables by name, units by name (each unit:
    base-unit exponents, factor, offset)."""

    path: Path
    model_name: str
    guid: str
    model_identifier: str
    variables: dict
    units: dict


def _float_or_none(text):
    return None if text is None else float(text)


def read_fmu_interface(fmu: Path) -> FmuInterface:
    """Reads modelDescription.xml of an .fmu file or of an unpacked FMU folder (FMI 2.0)."""
    fmu = Path(fmu)
    if fmu.is_dir():
        root = ET.parse(fmu / "modelDescription.xml").getroot()
    else:
        with zipfile.ZipFile(fmu) as archive:
            root = ET.fromstring(archive.read("modelDescription.xml"))
    units = {}
    for unit in root.findall("UnitDefinitions/Unit"):
        base = unit.find("BaseUnit")
        attrs = base.attrib if base is not None else {}
        units[unit.get("name")] = {
            "exponents": {b: int(attrs.get(b, 0)) for b in BASE_UNITS},
            "factor": float(attrs.get("factor", 1.0)),
            "offset": float(attrs.get("offset", 0.0)),
        }
    types = {}
    for simple in root.findall("TypeDefinitions/SimpleType"):
        for child in simple:
            types[simple.get("name")] = child.attrib
    variables = {}
    for sv in root.findall("ModelVariables/ScalarVariable"):
        (typed,) = [c for c in sv if c.tag in ("Real", "Integer", "Boolean", "String",
                                               "Enumeration")]
        declared = types.get(typed.get("declaredType"), {})

        def attribute(key):
            return typed.get(key, declared.get(key))

        numeric = typed.tag in ("Real", "Integer", "Enumeration")
        variables[sv.get("name")] = Variable(
            name=sv.get("name"),
            value_reference=int(sv.get("valueReference")),
            causality=sv.get("causality", "local"),
            variability=sv.get("variability", "continuous"),
            type=typed.tag,
            unit=attribute("unit") if typed.tag == "Real" else None,
            min=_float_or_none(attribute("min")) if numeric else None,
            max=_float_or_none(attribute("max")) if numeric else None,
            start=_float_or_none(typed.get("start")) if numeric else None,
            description=sv.get("description", ""),
        )
    cs = root.find("CoSimulation")
    return FmuInterface(
        path=fmu,
        model_name=root.get("modelName"),
        guid=root.get("guid"),
        model_identifier=cs.get("modelIdentifier") if cs is not None else "",
        variables=variables,
        units=units,
    )


# -- validation -----------------------------------------------------------------------------

def _fmt(value: float, unit: str | None) -> str:
    return f"{value!r} {unit}" if unit and unit != "1" else repr(value)


def _nanoseconds(seconds: float) -> float:
    return seconds * 1e9


def validate(system: System) -> dict:
    """Checks the system against its FMUs; returns {component name: FmuInterface}.

    Raises SSPError listing every broken rule: names (component names unique, usable as FMI
    instance names), FMU files (present, FMI 2.0 co-simulation, Real variables only), the
    experiment (finite times, start < stop, a step size > 0 that is a whole number of
    nanoseconds, libcosim's time base), connections (known component and variable, start an
    output, end an input, the same unit on both ends, every input the end of one connection at
    most), parameters (a variable of causality parameter, a finite value within its declared
    min/max)."""
    problems: list[str] = []
    interfaces: dict[str, FmuInterface] = {}

    if not system.name or not system.name.strip():
        problems.append("system: the name is empty")
    for name, value in (("start_time", system.start_time), ("stop_time", system.stop_time),
                        ("step_size", system.step_size)):
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            problems.append(f"system {system.name!r}: {name} = {value!r} is not a finite number")
    if not problems:
        if system.stop_time <= system.start_time:
            problems.append(f"system {system.name!r}: stop_time {system.stop_time!r} s is not "
                            f"after start_time {system.start_time!r} s")
        ns = _nanoseconds(system.step_size)
        if system.step_size <= 0:
            problems.append(f"system {system.name!r}: step_size {system.step_size!r} s must be "
                            "positive")
        elif abs(ns - round(ns)) > 1e-6 * max(1.0, ns) or round(ns) < 1:
            problems.append(f"system {system.name!r}: step_size {system.step_size!r} s is not a "
                            "whole number of nanoseconds (libcosim's time base)")

    seen = set()
    for component in system.components:
        if not NAME_RULE.match(component.name or ""):
            problems.append(f"component {component.name!r}: a component name is a letter or _ "
                            "followed by letters, digits or _ (it is the FMI instance name and "
                            "the first part of an SSP path, so no dots)")
        if component.name in seen:
            problems.append(f"component {component.name!r}: the name is used twice")
        seen.add(component.name)
        fmu = Path(component.fmu)
        if not fmu.is_file():
            problems.append(f"component {component.name!r}: FMU file {fmu} does not exist")
            continue
        try:
            interface = read_fmu_interface(fmu)
        except (OSError, zipfile.BadZipFile, ET.ParseError, KeyError, ValueError) as exc:
            problems.append(f"component {component.name!r}: {fmu} is not a readable FMU "
                            f"({type(exc).__name__}: {exc})")
            continue
        if not interface.model_identifier:
            problems.append(f"component {component.name!r}: {fmu.name} has no CoSimulation "
                            "element (a co-simulation FMU is needed)")
        interfaces[component.name] = interface
        problems += _parameter_problems(component, interface)

    problems += _connection_problems(system, interfaces)
    problems += _resource_problems(system)
    if problems:
        raise SSPError(problems)
    return interfaces


def _parameter_problems(component: Component, interface: FmuInterface) -> list:
    problems = []
    where = f"component {component.name!r} ({Path(component.fmu).name})"
    for name, value in component.parameters.items():
        variable = interface.variables.get(name)
        if variable is None:
            problems.append(f"{where}: parameter {name!r}: no such variable in the FMU")
            continue
        if variable.causality != "parameter":
            problems.append(f"{where}: parameter {name!r}: the variable has causality "
                            f"{variable.causality!r}; a parameter binding sets parameters only")
            continue
        if variable.type != "Real":
            problems.append(f"{where}: parameter {name!r}: type {variable.type}; only Real "
                            "variables are supported")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            problems.append(f"{where}: parameter {name} = {value!r}: not a finite number")
            continue
        if variable.min is not None and value < variable.min:
            problems.append(f"{where}: parameter {name} = {_fmt(value, variable.unit)} is below "
                            f"its minimum {_fmt(variable.min, variable.unit)} "
                            "(modelDescription.xml)")
        if variable.max is not None and value > variable.max:
            problems.append(f"{where}: parameter {name} = {_fmt(value, variable.unit)} is above "
                            f"its maximum {_fmt(variable.max, variable.unit)} "
                            "(modelDescription.xml)")
    return problems


def _connection_problems(system: System, interfaces: dict) -> list:
    problems = []
    known = {c.name for c in system.components}
    ends: dict[tuple, list] = {}
    for connection in system.connections:
        where = f"connection {connection}"
        variables = []
        for role, component, connector, causality in (
                ("start", connection.start_component, connection.start_connector, "output"),
                ("end", connection.end_component, connection.end_connector, "input")):
            if component not in known:
                problems.append(f"{where}: {role}: no component {component!r} in system "
                                f"{system.name!r}")
                variables.append(None)
                continue
            interface = interfaces.get(component)
            if interface is None:  # its FMU could not be read: reported already
                variables.append(None)
                continue
            variable = interface.variables.get(connector)
            if variable is None:
                problems.append(f"{where}: {role}: component {component!r} "
                                f"({interface.path.name}) has no variable {connector!r}")
            elif variable.causality != causality:
                problems.append(f"{where}: {role}: {component}.{connector} has causality "
                                f"{variable.causality!r}; a connection goes from an output to "
                                "an input")
                variable = None
            elif variable.type != "Real":
                problems.append(f"{where}: {role}: {component}.{connector} is of type "
                                f"{variable.type}; only Real variables are supported")
                variable = None
            variables.append(variable)
        start, end = variables
        if start is not None and end is not None and start.unit != end.unit:
            problems.append(f"{where}: units differ: {connection.start_component}."
                            f"{connection.start_connector} is in {start.unit!r}, "
                            f"{connection.end_component}.{connection.end_connector} in "
                            f"{end.unit!r} (no unit conversion is done)")
        ends.setdefault((connection.end_component, connection.end_connector), []) \
            .append(connection)
    for (component, connector), connections in ends.items():
        if len(connections) > 1:
            sources = ", ".join(f"{c.start_component}.{c.start_connector}" for c in connections)
            problems.append(f"input {component}.{connector} is the end of {len(connections)} "
                            f"connections (from {sources}); an input takes one connection")
    return problems


def _resource_problems(system: System) -> list:
    """Two different FMU files may not end up under the same name in resources/."""
    by_name: dict[str, set] = {}
    for component in system.components:
        fmu = Path(component.fmu)
        if fmu.is_file():
            by_name.setdefault(fmu.name, set()).add(_digest(fmu))
    return [f"FMU file name {name!r} is used by {len(digests)} different files; resources/ "
            "needs distinct names" for name, digests in sorted(by_name.items())
            if len(digests) > 1]


def _digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# -- the .ssd -------------------------------------------------------------------------------

def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _number(value: float) -> str:
    return repr(float(value))


def source_of(component: Component) -> str:
    """The component's URI in the SSP, relative to the .ssd."""
    return f"resources/{Path(component.fmu).name}"


def _connectors(component: Component, system: System, interface: FmuInterface) -> list:
    """The component's variables that connections and parameter bindings use, in the FMU's
    order (value reference order as declared)."""
    used = set(component.parameters)
    for c in system.connections:
        if c.start_component == component.name:
            used.add(c.start_connector)
        if c.end_component == component.name:
            used.add(c.end_connector)
    return [v for v in interface.variables.values() if v.name in used]


def _unit_elements(parent: ET.Element, prefix: str, names, units: dict):
    container = ET.SubElement(parent, _q(prefix, "Units"))
    for name in sorted(names):
        unit = units[name]
        element = ET.SubElement(container, _q("ssc", "Unit"), {"name": name})
        attrs = {b: str(e) for b, e in unit["exponents"].items() if e != 0}
        if unit["factor"] != 1.0:
            attrs["factor"] = _number(unit["factor"])
        if unit["offset"] != 0.0:
            attrs["offset"] = _number(unit["offset"])
        ET.SubElement(element, _q("ssc", "BaseUnit"), attrs)


def system_text(system: System) -> str:
    """The system's description with the experiment stated in words."""
    experiment = (f"Fixed-step co-simulation: communication step {system.step_size!r} s, "
                  f"from {system.start_time!r} s to {system.stop_time!r} s.")
    description = system.description.strip()
    if description and not description.endswith((".", "!", "?")):
        description += "."
    return f"{description} {experiment}".strip()


def ssd_xml(system: System, interfaces: dict | None = None) -> bytes:
    """The SystemStructure.ssd of a system (validated first unless interfaces are given)."""
    if interfaces is None:
        interfaces = validate(system)
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"version": "1.0", "name": system.name,
                       "generationTool": "suspension-fmu vehicle.ssp"})
    ssd_system = ET.SubElement(root, _q("ssd", "System"),
                               {"name": system.name, "description": system_text(system)})
    elements = ET.SubElement(ssd_system, _q("ssd", "Elements"))
    unit_names: dict[str, dict] = {}
    for component in system.components:
        interface = interfaces[component.name]
        element = ET.SubElement(elements, _q("ssd", "Component"), {
            "name": component.name, "type": "application/x-fmu-sharedlibrary",
            "source": source_of(component)})
        connectors = _connectors(component, system, interface)
        if connectors:
            ssd_connectors = ET.SubElement(element, _q("ssd", "Connectors"))
            for variable in connectors:
                connector = ET.SubElement(ssd_connectors, _q("ssd", "Connector"), {
                    "name": variable.name, "kind": CAUSALITY_KIND[variable.causality]})
                if variable.description:
                    connector.set("description", variable.description)
                real = ET.SubElement(connector, _q("ssc", "Real"))
                if variable.unit is not None:
                    real.set("unit", variable.unit)
                    unit_names.setdefault(variable.unit, {})[component.name] = \
                        interface.units.get(variable.unit)
        if component.parameters:
            _parameter_binding(element, component, interface)
    _check_unit_definitions(unit_names)
    if system.connections:
        ssd_connections = ET.SubElement(ssd_system, _q("ssd", "Connections"))
        for c in system.connections:
            ET.SubElement(ssd_connections, _q("ssd", "Connection"), {
                "startElement": c.start_component, "startConnector": c.start_connector,
                "endElement": c.end_component, "endConnector": c.end_connector})
    if unit_names:
        _unit_elements(root, "ssd", unit_names,
                       {name: next(iter(by.values())) for name, by in unit_names.items()})
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"), {
        "startTime": _number(system.start_time), "stopTime": _number(system.stop_time)})
    annotations = ET.SubElement(experiment, _q("ssd", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), {"type": OSP_ANNOTATION})
    algorithm = ET.SubElement(annotation, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"),
                  {"baseStepSize": _number(system.step_size)})
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") \
        + b"\n"


def _parameter_binding(element: ET.Element, component: Component, interface: FmuInterface):
    bindings = ET.SubElement(element, _q("ssd", "ParameterBindings"))
    binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
    values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
    parameter_set = ET.SubElement(values, _q("ssv", "ParameterSet"),
                                  {"version": "1.0", "name": component.name})
    parameters = ET.SubElement(parameter_set, _q("ssv", "Parameters"))
    units = {}
    for name, value in component.parameters.items():
        variable = interface.variables[name]
        parameter = ET.SubElement(parameters, _q("ssv", "Parameter"), {"name": name})
        real = ET.SubElement(parameter, _q("ssv", "Real"), {"value": _number(value)})
        if variable.unit is not None and variable.unit in interface.units:
            real.set("unit", variable.unit)
            units[variable.unit] = interface.units[variable.unit]
    if units:  # the ssv:Real unit refers to the Units of the enclosing parameter set
        _unit_elements(parameter_set, "ssv", units, units)


def _check_unit_definitions(unit_names: dict):
    """Each unit name must mean one thing across the FMUs (and be defined by them)."""
    problems = []
    for name, by_component in sorted(unit_names.items()):
        missing = sorted(c for c, definition in by_component.items() if definition is None)
        if missing:
            problems.append(f"unit {name!r}: not in the UnitDefinitions of the FMU of "
                            f"{', '.join(missing)}; ssc:Units needs its base-unit exponents")
        definitions = {repr(sorted(d["exponents"].items()) + [d["factor"], d["offset"]])
                       for d in by_component.values() if d is not None}
        if len(definitions) > 1:
            problems.append(f"unit {name!r}: the FMUs of {', '.join(sorted(by_component))} "
                            "define it differently")
    if problems:
        raise SSPError(problems)


# -- the archive ----------------------------------------------------------------------------

def documentation_html(system: System) -> bytes:
    """documentation/index.html: what the system is and how to run it."""
    rows = "\n".join(
        f"<tr><td>{html.escape(c.name)}</td><td>{html.escape(source_of(c))}</td>"
        f"<td>{html.escape(', '.join(f'{k} = {v!r}' for k, v in c.parameters.items()))}</td></tr>"
        for c in system.components)
    connections = "\n".join(f"<li>{html.escape(str(c))}</li>" for c in system.connections)
    return (f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(system.name)}</title></head><body>
<h1>{html.escape(system.name)}</h1>
<p>{html.escape(system_text(system))}</p>
<p>Communication step size: {system.step_size!r} s (fixed step; in SystemStructure.ssd as the
annotation com.opensimulationplatform / osp:FixedStepAlgorithm baseStepSize of the
DefaultExperiment, which libcosim reads).</p>
<table><tr><th>component</th><th>FMU</th><th>parameter values</th></tr>
{rows}
</table>
<h2>Connections (output &#8594; input)</h2>
<ul>
{connections}
</ul>
</body></html>
""").encode("utf-8")


def _files(system: System, interfaces: dict) -> dict:
    """Archive path -> bytes, everything an SSP of the system holds."""
    files = {SSD_NAME: ssd_xml(system, interfaces),
             "documentation/index.html": documentation_html(system)}
    for component in system.components:
        files.setdefault(source_of(component), Path(component.fmu).read_bytes())
    return files


def write_ssp(system: System, path: Path) -> Path:
    """Validates the system and writes it as an SSP archive. The same system and FMUs give
    the same bytes (sorted entries, fixed time stamps and permissions)."""
    interfaces = validate(system)
    path = Path(path)
    files = _files(system, interfaces)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with zipfile.ZipFile(tmp, "w") as archive:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.external_attr = 0o644 << 16
            # FMUs are zips already: stored; the XML and HTML deflated
            info.compress_type = zipfile.ZIP_STORED if name.endswith(".fmu") \
                else zipfile.ZIP_DEFLATED
            archive.writestr(info, files[name])
    tmp.replace(path)
    return path


def write_ssd_folder(system: System, folder: Path) -> Path:
    """Validates the system and writes the SSP's files unpacked into `folder` (which libcosim
    loads too: CosimExecution.from_ssp_file takes a folder holding SystemStructure.ssd).
    Returns the folder."""
    interfaces = validate(system)
    folder = Path(folder)
    for name, data in _files(system, interfaces).items():
        target = folder / PurePosixPath(name)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    return folder


# -- reading it back ------------------------------------------------------------------------

@dataclass(frozen=True)
class SSDConnector:
    name: str
    kind: str
    unit: str | None


@dataclass(frozen=True)
class SSDComponent:
    """A component as the .ssd states it: source URI (relative to the .ssd), connectors by
    name, parameter values (of its first parameter set, which is what libcosim applies)."""

    name: str
    source: str
    connectors: dict
    parameters: dict


@dataclass(frozen=True)
class SystemStructure:
    """What read_ssd found. `step_size` is the osp:FixedStepAlgorithm baseStepSize (None when
    absent); `units` unit name -> base-unit exponents."""

    name: str
    description: str
    components: list
    connections: list
    units: dict
    start_time: float
    stop_time: float | None
    step_size: float | None

    def component(self, name: str) -> SSDComponent:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(f"no component {name!r} in system {self.name!r}")


def ssd_bytes(ssp: Path) -> bytes:
    """SystemStructure.ssd of an .ssp archive, of a folder holding it, or an .ssd file."""
    ssp = Path(ssp)
    if ssp.is_dir():
        return (ssp / SSD_NAME).read_bytes()
    if zipfile.is_zipfile(ssp):
        with zipfile.ZipFile(ssp) as archive:
            return archive.read(SSD_NAME)
    return ssp.read_bytes()


def read_ssd(ssp: Path) -> SystemStructure:
    """Reads the SystemStructure.ssd of `ssp` (see ssd_bytes): the subset this module writes,
    parameter sets inline or in .ssv files beside it."""
    ssp = Path(ssp)
    root = ET.fromstring(ssd_bytes(ssp))
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise SSPError([f"{ssp}: the root element is {root.tag}, not "
                        "ssd:SystemStructureDescription"])
    system = root.find("ssd:System", NS)
    components = []
    for element in system.findall("ssd:Elements/ssd:Component", NS):
        connectors = {}
        for c in element.findall("ssd:Connectors/ssd:Connector", NS):
            real = c.find("ssc:Real", NS)
            connectors[c.get("name")] = SSDConnector(
                c.get("name"), c.get("kind"), real.get("unit") if real is not None else None)
        parameter_sets = [_parameter_set(ssp, binding)
                          for binding in element.findall(
                              "ssd:ParameterBindings/ssd:ParameterBinding", NS)]
        components.append(SSDComponent(element.get("name"), element.get("source"), connectors,
                                       parameter_sets[0] if parameter_sets else {}))
    connections = [Connection(c.get("startElement"), c.get("startConnector"),
                              c.get("endElement"), c.get("endConnector"))
                   for c in system.findall("ssd:Connections/ssd:Connection", NS)]
    units = {}
    for unit in root.findall("ssd:Units/ssc:Unit", NS):
        base = unit.find("ssc:BaseUnit", NS)
        units[unit.get("name")] = {b: int(base.get(b, 0)) for b in BASE_UNITS}
    start, stop, step = 0.0, None, None
    experiment = root.find("ssd:DefaultExperiment", NS)
    if experiment is not None:
        start = float(experiment.get("startTime", 0.0))
        stop = _float_or_none(experiment.get("stopTime"))
        for annotation in experiment.findall("ssd:Annotations/ssc:Annotation", NS):
            if annotation.get("type") == OSP_ANNOTATION:
                fixed = annotation.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
                if fixed is not None:
                    step = float(fixed.get("baseStepSize"))
    return SystemStructure(system.get("name"), system.get("description", ""), components,
                           connections, units, start, stop, step)


def _parameter_set(ssp: Path, binding: ET.Element) -> dict:
    source = binding.get("source")
    if source is None:
        element = binding.find("ssd:ParameterValues/ssv:ParameterSet", NS)
    else:  # an .ssv file, relative to the .ssd
        if ssp.is_dir():
            data = (ssp / PurePosixPath(source)).read_bytes()
        elif zipfile.is_zipfile(ssp):
            with zipfile.ZipFile(ssp) as archive:
                data = archive.read(str(PurePosixPath(source)))
        else:
            data = (ssp.parent / PurePosixPath(source)).read_bytes()
        element = ET.fromstring(data)
    values = {}
    if element is not None:
        for parameter in element.findall("ssv:Parameters/ssv:Parameter", NS):
            real = parameter.find("ssv:Real", NS)
            if real is None:
                raise SSPError([f"parameter {parameter.get('name')!r}: only ssv:Real values "
                                "are supported"])
            values[parameter.get("name")] = float(real.get("value"))
    return values
