"""The study file: what a design study runs, and its design points.

A study file is TOML (see studies/README.md). Every number in it carries its unit and a reason,
as the model files' numbers carry a unit and a source:

    [study]
    name  = "double_wishbone_lhs50"
    model = "models/double_wishbone.toml"      # paths relative to the study file's folder's
    case  = "cases/bump_50mm.csv"              #   parent if not found beside it (see _path)
    run   = "core"                             # or "fmu" (then fmu = "dist/....fmu")
    native = false                             # true: the core's compiled step (study/point.py)
    stop_time = { value = 1.0, unit = "s", reason = "..." }   # default: the case's sidecar

    [parameters."spring.stiffness"]            # an FMU parameter of the model, its FMU unit
    min = 60000.0
    max = 100000.0
    unit = "N/m"
    reason = "..."

    [design]
    type = "latin_hypercube"                   # or "full_factorial", "list"
    points = { value = 50, unit = "1", reason = "..." }
    seed   = { value = 2026, unit = "1", reason = "..." }

A parameter's name is the FMU's (`fmpy info dist/<model>.fmu` lists them: spring and damper
rates, tyre.stiffness, masses, hardpoints.<point>.x/y/z, ...), and its values mean what they
mean to the FMU: the study maps them onto the model with the FMU's own code.
"""

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

DESIGNS = ("full_factorial", "latin_hypercube", "list")
RUNS = ("core", "fmu")
METRIC_GROUPS = ("peak_force", "tyre_load", "travel", "camber_toe", "wheel_hop")
# FMU parameters a study may not vary: the study runs the built-in tyre from rest in equilibrium
EXCLUDED = ("tyre.external", "initial.equilibrium", "initial.travel")


class StudyError(ValueError):
    """A mistake in a study file: the message names the file, the key and the fix."""


@dataclass(frozen=True)
class Parameter:
    name: str
    unit: str
    min: float = None
    max: float = None
    levels: tuple = None  # explicit full-factorial levels
    reason: str = ""


@dataclass
class Study:
    path: Path
    name: str
    description: str
    model: Path
    case: Path
    run: str
    fmu: Path
    stop_time: float
    output_interval: float
    parameters: list
    design: dict
    points: list  # [{parameter name: value}], in design order
    metrics: tuple
    native: bool = False  # the core's compiled step (suspension.kernel) instead of its Python step
    digest: str = field(default="")  # of everything a point's result depends on but its values

    def point_id(self, index):
        """`<index>_<hash>`: the hash of the study's inputs and this point's values, so that a
        file left by another version of the study is never taken for this point's."""
        values = json.dumps([[k, repr(float(v))] for k, v in sorted(self.points[index].items())])
        h = hashlib.sha256((self.digest + values).encode()).hexdigest()[:12]
        return f"{index:04d}_{h}"

    def task(self, index):
        """What a worker needs for one point: plain data (pickled to the workers)."""
        return {"study": self.name, "index": index, "id": self.point_id(index),
                "model": str(self.model), "case": str(self.case), "run": self.run,
                "fmu": str(self.fmu) if self.fmu else None, "stop_time": self.stop_time,
                "output_interval": self.output_interval, "values": dict(self.points[index]),
                "metrics": list(self.metrics), "native": self.native}


def _fail(path, key, problem, fix):
    raise StudyError(f"{path}: {key}: {problem}: {fix}")


def number(path, table, key, unit, integer=False, required=True):
    """A number written { value = ..., unit = "...", reason = "..." }, checked for its unit."""
    if key not in table:
        if required:
            _fail(path, key, "missing", f"give {key} = {{ value = ..., unit = \"{unit}\", reason = \"...\" }}")
        return None
    item = table[key]
    if not isinstance(item, dict) or not {"value", "unit", "reason"} <= set(item):
        _fail(path, key, f"{item!r} is not {{ value, unit, reason }}",
              f"write {key} = {{ value = ..., unit = \"{unit}\", reason = \"why this value\" }}")
    value = item["value"]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(path, f"{key}.value", f"{value!r} is not a finite number", "give a number")
    if integer and (not isinstance(value, int) or value < 1):
        _fail(path, f"{key}.value", f"{value!r} is not a positive whole number", "give one, e.g. 50")
    if item["unit"] != unit:
        _fail(path, f"{key}.unit", f"{item['unit']!r}", f"the unit of {key} is {unit!r}")
    if not str(item["reason"]).strip():
        _fail(path, f"{key}.reason", "empty", "say why this value")
    return value


def _path(study_path, value, key, what):
    """A path in the study file: relative to the study file's folder, else to its parent (the
    project root for studies/*.toml), else to the working directory."""
    if not isinstance(value, str) or not value:
        _fail(study_path, key, f"{value!r}", f"give the {what}'s path as a string")
    p = Path(value)
    candidates = [p] if p.is_absolute() else [study_path.parent / p, study_path.parent.parent / p, Path.cwd() / p]
    for c in candidates:
        if c.is_file():
            return c.resolve()
    _fail(study_path, key, f"{value!r} does not exist (looked beside the study file, in its parent "
          "folder and in the working directory)", f"give the path of an existing {what}")


def model_parameters(model):
    """name -> FmuVariable of every parameter of the model's FMU (the FMU's own list)."""
    from suspension_fmu import interface

    return {v.name: v for v in interface.parameters(model)}


def load_study(path):
    """The study in `path`, checked against its model, with its design points; or StudyError."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"{path}: study file {'is a folder' if path.is_dir() else 'does not exist'}: "
                         "give a study file such as studies/double_wishbone_lhs50.toml")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise StudyError(f"{path}: not valid TOML ({exc}): fix the line it names") from None
    for section in ("study", "parameters", "design"):
        if not isinstance(data.get(section), dict):
            _fail(path, f"[{section}]", "missing", "see studies/README.md for the sections of a study file")
    unknown = set(data) - {"study", "parameters", "design", "metrics"}
    if unknown:
        _fail(path, ", ".join(sorted(unknown)), "unknown section", "the sections are [study], "
              "[parameters], [design] and [metrics]")
    s = data["study"]
    name = s.get("name", path.stem)
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ "):
        _fail(path, "study.name", f"{name!r}", "give a name without spaces or slashes (the output folder)")
    run = s.get("run", "core")
    if run not in RUNS:
        _fail(path, "study.run", f"{run!r}", f"give one of {RUNS}")
    model_path = _path(path, s.get("model"), "study.model", "model file (models/*.toml)")
    case_path = _path(path, s.get("case"), "study.case", "case file (cases/*.csv)")
    fmu = None
    if run == "fmu":
        fmu = _path(path, s.get("fmu"), "study.fmu", "FMU built from study.model (dist/*.fmu)")
    native = s.get("native", False)
    if not isinstance(native, bool):
        _fail(path, "study.native", f"{native!r}", "give true (the compiled step on every worker) "
              "or false (the Python core, the reference: the default)")
    sidecar = case_path.with_suffix(".json")
    settings = json.loads(sidecar.read_text()) if sidecar.is_file() else {}
    stop_time = number(path, s, "stop_time", "s", required=False)
    if stop_time is None:
        stop_time = settings.get("stop_time")
    interval = number(path, s, "output_interval", "s", required=False)
    if interval is None:
        interval = settings.get("output_interval")
    if stop_time is None or interval is None:
        _fail(path, "study.stop_time", f"the case {case_path.name} has no sidecar with them",
              "give stop_time and output_interval in [study]")
    if not (stop_time > 0 and interval > 0):
        _fail(path, "study.stop_time", f"{stop_time} s, output interval {interval} s", "both must be positive")

    from suspension.model import load_model
    from suspension.quantities import ModelError

    try:
        model = load_model(model_path)
    except ModelError as exc:
        raise StudyError(f"{path}: study.model: {exc}") from None
    known = model_parameters(model)
    parameters = []
    for pname, p in data["parameters"].items():
        key = f"parameters.{pname}"
        if pname not in known or pname in EXCLUDED:
            import difflib
            close = difflib.get_close_matches(pname, [k for k in known if k not in EXCLUDED], n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            _fail(path, key, f"not a parameter of {model_path.name}'s FMU",
                  f"{hint}give an FMU parameter name (`fmpy info dist/{model.name}.fmu` lists them; "
                  f"not {', '.join(EXCLUDED)})")
        if not isinstance(p, dict):
            _fail(path, key, f"{p!r}", "give a table with unit, reason and min/max or levels")
        unit = p.get("unit")
        if unit != known[pname].unit:
            _fail(path, f"{key}.unit", f"{unit!r}", f"the FMU's unit of {pname} is {known[pname].unit!r}")
        if not str(p.get("reason", "")).strip():
            _fail(path, f"{key}.reason", "missing", "say why this range")
        bounds = [p.get("min"), p.get("max")]
        for b, which in zip(bounds, ("min", "max")):
            if b is not None and (isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b)):
                _fail(path, f"{key}.{which}", f"{b!r}", "give a finite number")
        levels = p.get("levels")
        if levels is not None and (not isinstance(levels, list) or not levels or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in levels)):
            _fail(path, f"{key}.levels", f"{levels!r}", "give a list of numbers")
        if None not in bounds and not bounds[0] < bounds[1]:
            _fail(path, key, f"min {bounds[0]} is not below max {bounds[1]}", "swap or fix them")
        parameters.append(Parameter(pname, unit, bounds[0], bounds[1],
                                    tuple(float(v) for v in levels) if levels else None, p["reason"]))
    if not parameters:
        _fail(path, "[parameters]", "empty", "name at least one parameter to vary")

    design = data["design"]
    kind = design.get("type")
    if kind not in DESIGNS:
        _fail(path, "design.type", f"{kind!r}", f"give one of {DESIGNS}")
    points = design_points(path, kind, design, parameters)

    metrics = data.get("metrics", {}).get("collect", list(METRIC_GROUPS))
    bad = [m for m in metrics if m not in METRIC_GROUPS] if isinstance(metrics, list) else [metrics]
    if bad:
        _fail(path, "metrics.collect", f"{bad!r}", f"give a list of {METRIC_GROUPS}")
    study = Study(path.resolve(), name, s.get("description", ""), model_path, case_path, run, fmu,
                  float(stop_time), float(interval), parameters, dict(design), points, tuple(metrics),
                  native=native)
    h = hashlib.sha256()
    for f in (model_path, case_path) + ((fmu,) if fmu else ()):
        h.update(hashlib.sha256(f.read_bytes()).digest())
    h.update(json.dumps([run, repr(study.stop_time), repr(study.output_interval), list(metrics),
                         native]).encode())
    study.digest = h.hexdigest()
    return study


def design_points(path, kind, design, parameters):
    """The design's points, [{name: value}], in a fixed order."""
    names = [p.name for p in parameters]
    if kind == "list":
        rows = design.get("points")
        if not isinstance(rows, list) or not rows:
            _fail(path, "design.points", "missing", "give [[design.points]] tables, one per point, "
                  "each with a value per parameter and a reason")
        points = []
        for k, row in enumerate(rows):
            key = f"design.points[{k}]"
            if not isinstance(row, dict) or not str(row.get("reason", "")).strip():
                _fail(path, key, "no reason", "give each point a reason = \"...\"")
            values = {n: v for n, v in row.items() if n != "reason"}
            if set(values) != set(names):
                _fail(path, key, f"names {sorted(values)}", f"give exactly the parameters {names} "
                      "(in the units of [parameters])")
            for n, v in values.items():
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    _fail(path, f"{key}.{n}", f"{v!r}", "give a finite number")
            points.append({n: float(values[n]) for n in names})
        return points
    for p in parameters:
        if p.levels is None and (p.min is None or p.max is None):
            _fail(path, f"parameters.{p.name}", "no min and max", f"a {kind} design needs both"
                  + (" (or levels)" if kind == "full_factorial" else ""))
    if kind == "full_factorial":
        count = number(path, design, "levels", "1", integer=True,
                       required=not all(p.levels for p in parameters))
        axes = []
        for p in parameters:
            if p.levels:
                axes.append(p.levels)
            elif count == 1:
                axes.append((0.5 * (p.min + p.max),))
            else:
                axes.append(tuple(p.min + (p.max - p.min) * k / (count - 1) for k in range(count)))
        return [dict(zip(names, combo)) for combo in itertools.product(*axes)]
    from scipy.stats import qmc

    n = number(path, design, "points", "1", integer=True)
    seed = number(path, design, "seed", "1", integer=True)
    try:
        sampler = qmc.LatinHypercube(d=len(parameters), rng=seed)
    except TypeError:  # scipy before 1.15 calls it seed
        sampler = qmc.LatinHypercube(d=len(parameters), seed=seed)
    unit = sampler.random(n)
    lo = [p.min for p in parameters]
    hi = [p.max for p in parameters]
    values = qmc.scale(unit, lo, hi)
    return [{name: float(v) for name, v in zip(names, row)} for row in values]
