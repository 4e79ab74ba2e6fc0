"""Suspension model data: what a `models/*.toml` file holds, loaded and validated.

A model is pure data (SI units, chassis frame, design position). `load_model` reads a file and
checks every rule that can be checked on the data alone; `suspension.mechanism` adds the checks
that need the equations (assembly at design position, degrees of freedom, reach of the travel).

Reading TOML needs Python 3.11+ (`tomllib`), so a built FMU carries the parsed file as JSON
(`model_to_json`, read back by `load_model_json`): the same Model on any Python 3.9+.
"""

from dataclasses import dataclass, field, replace
import datetime
import json
from pathlib import Path
import re
from typing import Optional, Union

import numpy as np

from .quantities import ModelError, quantity, table, where

JOINT_TYPES = {
    # type: (number of constraints, keys it needs beyond point)
    "spherical": (3, ()),
    "revolute": (5, ("axis",)),
    "universal": (4, ("axis", "other_axis")),
    "fixed": (6, ()),
    "inline": (2, ("axis",)),
    "link": (1, ("other_point",)),
    "wheel_bearing": (6, ("axis",)),
}

CHASSIS = "chassis"
NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class Body:
    name: str
    mass: float  # kg
    com: tuple  # m, chassis frame
    inertia: tuple  # 3x3 kg*m^2 about com, in the body axes
    axes: tuple  # 3x3: rows are the body X, Y, Z axes in chassis coordinates

    def inertia_chassis(self):
        """Inertia tensor about the mass centre in chassis axes (design orientation)."""
        a = np.array(self.axes)
        return a.T @ np.array(self.inertia) @ a


@dataclass(frozen=True)
class Joint:
    name: str
    type: str
    body: str  # reactions are reported as acting ON this body
    other: str
    point: str  # name of a point
    axis: Optional[tuple] = None  # unit vector, chassis frame
    other_axis: Optional[tuple] = None
    other_point: Optional[str] = None
    length: Optional[float] = None  # link only: None = the design distance of its two points
    description: str = ""


@dataclass(frozen=True)
class Stop:
    length: float  # m: the stop acts beyond this spring length
    stiffness: float  # N/m


@dataclass(frozen=True)
class Spring:
    name: str
    body: str
    point: str
    other: str
    other_point: str
    free_length: float  # m
    stiffness: Optional[float] = None  # N/m, linear
    table: Optional[tuple] = None  # ((deflection m...), (force N...)) compression positive
    bump_stop: Optional[Stop] = None
    rebound_stop: Optional[Stop] = None
    table_scale: float = 1.0  # multiplies the table's forces (a design-study knob)


@dataclass(frozen=True)
class Damper:
    name: str
    body: str
    point: str
    other: str
    other_point: str
    bump: Union[float, tuple]  # N*s/m, or ((speed m/s...), (force N...)) table, speed >= 0
    rebound: Union[float, tuple]


@dataclass(frozen=True)
class Tyre:
    name: str
    body: str
    radius: float  # m, unloaded
    stiffness: float  # N/m
    damping: float  # N*s/m


@dataclass(frozen=True)
class Steering:
    """A prescribed steering rack: displacement u (m) moves the chassis end (`other_point`) of
    the `link` joint `joint` (the tie rod, `other` = chassis) by u * axis, chassis axes."""
    joint: str  # a joint of type "link" whose `other` is the chassis
    axis: tuple  # (x, y, z) unit vector, chassis axes: where the rack end moves for u > 0
    travel: tuple  # (min, max) m of u, min < 0 < max
    description: str = ""


@dataclass(frozen=True)
class Model:
    name: str
    description: str
    origin: str
    source_file: str
    gravity: float  # m/s^2, along -Z
    points: dict  # name -> (x, y, z) m
    bodies: dict  # name -> Body
    joints: dict  # name -> Joint (file order)
    springs: dict
    dampers: dict
    tyre: Tyre
    travel: tuple  # (min, max) m, wheel-centre Z relative to design
    text: str = field(default="", repr=False)  # the file's bytes, for build hashes
    steering: Optional[Steering] = None  # None: not steered (the tie rod's chassis end is fixed)
    mount: Optional[tuple] = None  # m: chassis-frame origin in vehicle axes (ISO 8855), or unknown

    @property
    def wheel_joint(self):
        return next(j for j in self.joints.values() if j.type == "wheel_bearing")

    def point(self, name):
        return np.array(self.points[name], dtype=float)

    def replace(self, **changes):
        return replace(self, **changes)


def mirror(model, name=None):
    """The same corner on the other side of the vehicle: the chassis frame's XZ plane as mirror.

    Points and mass centres get y -> -y; inertia tensors I -> M I M (M = diag(1, -1, 1)), kept
    in a right-handed body frame whose Y axis is flipped; joint axes are mirrored as lines.
    Force elements and the travel range carry over unchanged. A left corner's data thus give
    the right corner (outputs: forces F -> M F, moments M -> -M M, camber, toe and travel equal).

    The mount (the chassis-frame origin in vehicle axes) is mirrored too: y -> -y.

    The steering axis is NOT mirrored: it stays as it is, and so do the rack's joint and range.
    One rack value drives both corners of an axle, as one rigid rack: a rack displacement along
    +Y moves the left and the right rack ends the same way in the vehicle. So for the same u the
    two road wheels steer the same way (both left, say), not mirror-symmetrically; mirroring
    the axis would make the right wheel steer against the left one.
    """
    flip = np.diag([1.0, -1.0, 1.0])

    def point(p):
        return (p[0], -p[1], p[2])

    def axis(a):
        return None if a is None else point(a)

    bodies = {}
    for key, body in model.bodies.items():
        axes = flip @ np.array(body.axes) @ flip  # S A M with S = M: rows s_k M e_k
        inertia = flip @ np.array(body.inertia) @ flip
        bodies[key] = replace(body, com=point(body.com), axes=tuple(map(tuple, axes)),
                              inertia=tuple(map(tuple, inertia)))
    joints = {key: replace(j, axis=axis(j.axis), other_axis=axis(j.other_axis))
              for key, j in model.joints.items()}
    return replace(model, name=name or f"{model.name}_mirrored", points={k: point(p) for k, p in model.points.items()},
                   bodies=bodies, joints=joints, mount=None if model.mount is None else point(model.mount),
                   description=f"{model.description} (mirrored in the XZ plane)".strip())


def load_model(path, check_equations=True):
    """Read and validate a model file; raise ModelError naming file, key, value and rule.

    `check_equations=False` skips the assembly, degree-of-freedom and reach checks (they solve
    the mechanism): for a file already checked, such as the copy inside a built FMU.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    model = parse_model(_parse_toml(text, path), str(path), text)
    return _check_equations(model) if check_equations else model


def _check_equations(model):
    from .mechanism import check_mechanism  # the equation-level rules

    check_mechanism(model)
    return model


def _parse_toml(text, path):
    try:
        import tomllib as toml  # Python 3.11+: the build; a built FMU reads JSON instead
    except ImportError:
        try:
            import tomli as toml  # the same reader, installable on Python 3.9 and 3.10
        except ImportError:
            raise ModuleNotFoundError(f"{path}: reading a TOML model file needs Python 3.11+ "
                                      "(tomllib) or the tomli package; load_model_json reads "
                                      "the JSON form (model_to_json) with neither") from None
    try:
        return toml.loads(text)
    except toml.TOMLDecodeError as exc:
        raise ModelError(f"{path}: not valid TOML: {exc}") from None


JSON_FORMAT = "suspension-model"  # the "format" of a model_to_json document
JSON_VERSION = 1


def model_to_json(path, source_file=None):
    """A model file as JSON text for `load_model_json`: its parsed TOML document, its text and
    its name (`source_file`, by default `path` as given, as `load_model` names it in errors).

    Only the TOML syntax is checked here (ModelError as `load_model`'s); the model's rules are
    checked when the JSON is loaded, with the same messages. Floats round-trip exactly; TOML
    dates and times are tagged (`{"$datetime": iso}`), so any TOML document comes back equal.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    data = _parse_toml(text, path)
    document = {"format": JSON_FORMAT, "version": JSON_VERSION,
                "source_file": str(path) if source_file is None else str(source_file),
                "text": text, "data": _to_json(data)}
    return json.dumps(document, indent=1) + "\n"


def load_model_json(path, check_equations=True):
    """Read a model written by `model_to_json`: the Model `load_model` gives for the TOML file,
    checked by the same rules, with the same messages naming the original file. Needs no TOML
    reader: this is how an FMU reads its model at run time (there with `check_equations=False`).
    """
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as exc:  # also a file that is not UTF-8
        raise ModelError(f"{path}: not valid JSON: {exc}") from None
    if not (isinstance(document, dict) and document.get("format") == JSON_FORMAT
            and document.get("version") == JSON_VERSION
            and isinstance(document.get("source_file"), str)
            and isinstance(document.get("text"), str) and isinstance(document.get("data"), dict)):
        raise ModelError(f"{path}: not a model JSON document (format {JSON_FORMAT!r}, version "
                         f"{JSON_VERSION}, with source_file, text and data, as model_to_json writes)")
    model = parse_model(_from_json(document["data"]), document["source_file"], document["text"])
    return _check_equations(model) if check_equations else model


# JSON has no dates or times: they become one-key objects. A TOML table that itself has one
# key of these names is wrapped in {"$table": ...}, so that no document is misread.
_TIME_TAGS = {"$datetime": datetime.datetime, "$date": datetime.date, "$time": datetime.time}
_TABLE_TAG = "$table"


def _to_json(value):
    if isinstance(value, dict):
        out = {key: _to_json(v) for key, v in value.items()}
        if len(out) == 1 and next(iter(out)) in (_TABLE_TAG, *_TIME_TAGS):
            out = {_TABLE_TAG: out}
        return out
    if isinstance(value, list):
        return [_to_json(v) for v in value]
    for tag, kind in _TIME_TAGS.items():  # datetime first: it is also a date
        if isinstance(value, kind):
            return {tag: value.isoformat()}
    return value


def _from_json(value):
    if isinstance(value, dict):
        if len(value) == 1:
            (key, inner), = value.items()
            if key == _TABLE_TAG:
                return {k: _from_json(v) for k, v in inner.items()}
            if key in _TIME_TAGS:
                return _TIME_TAGS[key].fromisoformat(inner)
        return {key: _from_json(v) for key, v in value.items()}
    if isinstance(value, list):
        return [_from_json(v) for v in value]
    return value


def parse_model(data, path="<model>", text=""):
    """Build a Model from parsed TOML data, checking the rules that need no equations."""
    _require_tables(data, path, ("model", "gravity", "points", "bodies", "joints", "forces", "travel"))
    meta = data["model"]
    name = meta.get("name")
    if not isinstance(name, str) or not NAME.match(name):
        raise ModelError(f"{where(path, 'model')}.name = {name!r}: must match {NAME.pattern}")
    gravity = quantity(data["gravity"].get("g"), "acceleration", path, "gravity.g")
    if not gravity >= 0:
        raise ModelError(f"{where(path, 'gravity.g')} = {gravity}: gravity must not be negative")
    points = {k: tuple(quantity(v, "length", path, f"points.{k}", shape=3))
              for k, v in data["points"].items()}
    bodies = {k: _body(k, v, points, path) for k, v in data["bodies"].items()}
    if CHASSIS in bodies:
        raise ModelError(f"{where(path, 'bodies.chassis')}: 'chassis' is the ground body and is not declared")
    if "steering_rack" in bodies:  # mechanism.RACK_BODY: the massless rack of a steered corner
        raise ModelError(f"{where(path, 'bodies.steering_rack')}: the name is reserved for the steering "
                         "rack that [steering] adds; rename the body")
    joints = {k: _joint(k, v, points, bodies, path) for k, v in data["joints"].items()}
    springs, dampers, tyres = {}, {}, {}
    for k, v in data["forces"].items():
        kind = v.get("type") if isinstance(v, dict) else None
        parse = {"spring": _spring, "damper": _damper, "tyre": _tyre}.get(kind)
        if parse is None:
            raise ModelError(f"{where(path, f'forces.{k}')}.type = {kind!r}: must be spring, damper or tyre")
        {"spring": springs, "damper": dampers, "tyre": tyres}[kind][k] = parse(k, v, points, bodies, path)
    bearings = [j for j in joints.values() if j.type == "wheel_bearing"]
    if len(bearings) != 1:
        raise ModelError(f"{where(path, 'joints')}: {len(bearings)} wheel_bearing joints: "
                         "a corner has exactly one")
    if len(tyres) != 1:
        raise ModelError(f"{where(path, 'forces')}: {len(tyres)} tyres: a corner has exactly one")
    tyre = next(iter(tyres.values()))
    if tyre.body != bearings[0].body:
        raise ModelError(f"{where(path, f'forces.{tyre.name}')}.body = {tyre.body!r}: the tyre "
                         f"sits on the wheel of the wheel_bearing ({bearings[0].body!r})")
    _check_wheel_balanced(bodies[bearings[0].body], bearings[0], points, path)
    travel = (quantity(data["travel"].get("min"), "length", path, "travel.min"),
              quantity(data["travel"].get("max"), "length", path, "travel.max"))
    if not travel[0] < 0 < travel[1]:
        raise ModelError(f"{where(path, 'travel')} = {travel}: needs min < 0 < max")
    mount = None
    if "mount" in meta:
        mount = tuple(quantity(meta["mount"], "length", path, "model.mount", shape=3))
    steering = _steering(data["steering"], joints, path) if "steering" in data else None
    return Model(name=name, description=str(meta.get("description", "")),
                 origin=str(meta.get("origin", "")), source_file=path, gravity=gravity,
                 points=points, bodies=bodies, joints=joints, springs=springs,
                 dampers=dampers, tyre=tyre, travel=travel, text=text, steering=steering,
                 mount=mount)


def _steering(raw, joints, path):
    """The optional [steering] section: a rack that moves the chassis end of a tie-rod link."""
    at = where(path, "steering")
    if not isinstance(raw, dict):
        raise ModelError(f"{at} = {raw!r}: must be a table (joint, axis, min, max)")
    name = raw.get("joint")
    if not isinstance(name, str) or name not in joints:
        raise ModelError(f"{at}.joint = {name!r}: not a joint of [joints] (known: {sorted(joints)})")
    joint = joints[name]
    if joint.type != "link":
        raise ModelError(f"{at}.joint = {name!r}: [joints.{name}] is a {joint.type} joint; the "
                         "rack moves the chassis end of a 'link' joint (the tie rod)")
    if joint.other != CHASSIS:
        raise ModelError(f"{at}.joint = {name!r}: [joints.{name}].other = {joint.other!r}; the "
                         f"rack end (the link's other_point) is on the chassis, so 'other' must be "
                         f"{CHASSIS!r}")
    axis = np.array(quantity(raw.get("axis"), "dimensionless", path, "steering.axis", shape=3))
    norm = float(np.linalg.norm(axis))
    if not norm > 1e-9:
        raise ModelError(f"{at}.axis = {axis.tolist()}: the axis has zero length (it is the "
                         "direction the rack end moves for positive displacement)")
    travel = (quantity(raw.get("min"), "length", path, "steering.min"),
              quantity(raw.get("max"), "length", path, "steering.max"))
    if not travel[0] < 0 < travel[1]:
        raise ModelError(f"{at} = {travel}: the rack range needs min < 0 < max (u = 0 is the "
                         "design position)")
    return Steering(joint=name, axis=tuple(float(a) for a in axis / norm), travel=travel,
                    description=str(raw.get("description", "")))


def _require_tables(data, path, keys):
    for key in keys:
        if not isinstance(data.get(key), dict):
            raise ModelError(f"{where(path, key)}: the section is missing")


def _point_name(name, points, path, key):
    if not isinstance(name, str) or name not in points:
        raise ModelError(f"{where(path, key)} = {name!r}: not a point of [points] "
                         f"(known: {sorted(points)})")
    return name


def _body_name(name, bodies, path, key, allow_chassis=True):
    if allow_chassis and name == CHASSIS:
        return name
    if not isinstance(name, str) or name not in bodies:
        known = sorted(bodies) + ([CHASSIS] if allow_chassis else [])
        raise ModelError(f"{where(path, key)} = {name!r}: unknown body (known: {known})")
    return name


def _body(name, raw, points, path):
    key = f"bodies.{name}"
    if not NAME.match(name):
        raise ModelError(f"{where(path, key)}: body name must match {NAME.pattern}")
    mass = quantity(raw.get("mass"), "mass", path, f"{key}.mass")
    if not mass > 0:
        raise ModelError(f"{where(path, key)}.mass = {mass} kg: mass must be positive")
    com_raw = raw.get("com")
    if isinstance(com_raw, str):
        com = points[_point_name(com_raw, points, path, f"{key}.com")]
    else:
        com = tuple(quantity(com_raw, "length", path, f"{key}.com", shape=3))
    ixx, iyy, izz, ixy, ixz, iyz = quantity(raw.get("inertia"), "inertia", path, f"{key}.inertia", shape=6)
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    principal = np.linalg.eigvalsh(inertia)
    if not principal[0] > 0:
        raise ModelError(f"{where(path, key)}.inertia = {[ixx, iyy, izz, ixy, ixz, iyz]} kg*m^2: "
                         f"not positive definite (principal moments {principal.round(9).tolist()})")
    a, b, c = principal
    if c > a + b + 1e-12 * c:
        raise ModelError(f"{where(path, key)}.inertia = {[ixx, iyy, izz, ixy, ixz, iyz]} kg*m^2: "
                         f"principal moments {principal.round(9).tolist()} break the triangle "
                         f"inequality ({c:.6g} > {a:.6g} + {b:.6g}): no rigid body has them")
    axes = np.eye(3)
    if "axes" in raw:
        axes = np.array(quantity(raw["axes"], "dimensionless", path, f"{key}.axes", shape=(3, 3)))
        if not np.allclose(axes @ axes.T, np.eye(3), atol=1e-9) or np.linalg.det(axes) < 0:
            raise ModelError(f"{where(path, key)}.axes = {axes.tolist()}: rows must be orthonormal "
                             "and right-handed (the body X, Y, Z axes in chassis coordinates)")
    return Body(name=name, mass=mass, com=tuple(com), inertia=tuple(map(tuple, inertia)),
                axes=tuple(map(tuple, axes)))


def _direction(raw, start, points, path, key):
    """An axis: a point name (from `start` towards it) or a vector quantity."""
    if isinstance(raw, str):
        end = np.array(points[_point_name(raw, points, path, key)]) - np.array(points[start])
    else:
        end = np.array(quantity(raw, "dimensionless", path, key, shape=3))
    norm = float(np.linalg.norm(end))
    if not norm > 1e-9:
        raise ModelError(f"{where(path, key)} = {raw!r}: the axis has zero length")
    return tuple(end / norm)


def _joint(name, raw, points, bodies, path):
    key = f"joints.{name}"
    if not NAME.match(name):
        raise ModelError(f"{where(path, key)}: joint name must match {NAME.pattern}")
    kind = raw.get("type")
    if kind not in JOINT_TYPES:
        raise ModelError(f"{where(path, key)}.type = {kind!r}: must be one of {sorted(JOINT_TYPES)}")
    body = _body_name(raw.get("body"), bodies, path, f"{key}.body", allow_chassis=False)
    other = _body_name(raw.get("other"), bodies, path, f"{key}.other")
    if other == body:
        raise ModelError(f"{where(path, key)}.other = {other!r}: a joint connects two different bodies")
    point = _point_name(raw.get("point"), points, path, f"{key}.point")
    fields = {}
    for extra in JOINT_TYPES[kind][1]:
        if extra not in raw:
            raise ModelError(f"{where(path, key)}: a {kind} joint needs '{extra}'")
        if extra == "other_point":
            fields[extra] = _point_name(raw[extra], points, path, f"{key}.{extra}")
        else:
            fields[extra] = _direction(raw[extra], point, points, path, f"{key}.{extra}")
    if kind == "universal" and abs(float(np.dot(fields["axis"], fields["other_axis"]))) > 1e-9:
        raise ModelError(f"{where(path, key)}: universal joint axes must be at right angles "
                         f"(cosine {np.dot(fields['axis'], fields['other_axis']):.3g})")
    if kind == "link":
        length = float(np.linalg.norm(np.subtract(points[fields["other_point"]], points[point])))
        if "length" in raw:  # e.g. a tie rod adjusted for toe: assembly moves the bodies to fit
            length = quantity(raw["length"], "length", path, f"{key}.length")
            fields["length"] = length
        if not length > 1e-6:
            raise ModelError(f"{where(path, key)}: link length {length} m must be positive")
    return Joint(name=name, type=kind, body=body, other=other, point=point,
                 description=str(raw.get("description", "")), **fields)


def _ends(name, raw, points, bodies, path, key):
    body = _body_name(raw.get("body"), bodies, path, f"{key}.body", allow_chassis=False)
    other = _body_name(raw.get("other"), bodies, path, f"{key}.other")
    point = _point_name(raw.get("point"), points, path, f"{key}.point")
    other_point = _point_name(raw.get("other_point"), points, path, f"{key}.other_point")
    length = float(np.linalg.norm(np.subtract(points[point], points[other_point])))
    if not length > 1e-6:
        raise ModelError(f"{where(path, key)}: the two ends coincide (length {length} m)")
    return dict(name=name, body=body, other=other, point=point, other_point=other_point)


def _positive(value, path, key, unit):
    if not value > 0:
        raise ModelError(f"{where(path, key)} = {value} {unit}: must be positive")
    return value


def _stop(raw, path, key):
    if raw is None:
        return None
    length = _positive(quantity(raw.get("length"), "length", path, f"{key}.length"), path, f"{key}.length", "m")
    k = _positive(quantity(raw.get("stiffness"), "stiffness", path, f"{key}.stiffness"), path, f"{key}.stiffness", "N/m")
    return Stop(length, k)


def _spring(name, raw, points, bodies, path):
    key = f"forces.{name}"
    ends = _ends(name, raw, points, bodies, path, key)
    free = _positive(quantity(raw.get("free_length"), "length", path, f"{key}.free_length"),
                     path, f"{key}.free_length", "m")
    stiffness = tab = None
    if ("stiffness" in raw) == ("table" in raw):
        raise ModelError(f"{where(path, key)}: give exactly one of 'stiffness' or 'table'")
    if "stiffness" in raw:
        stiffness = quantity(raw["stiffness"], "stiffness", path, f"{key}.stiffness")
        if not stiffness >= 0:
            raise ModelError(f"{where(path, key)}.stiffness = {stiffness} N/m: must not be negative")
    else:
        x, y = table(raw["table"], "length", "force", path, f"{key}.table")
        if any(b < a for a, b in zip(y, y[1:])):
            raise ModelError(f"{where(path, key)}.table.y = {y}: spring force must not decrease "
                             "with compression")
        tab = (tuple(x), tuple(y))
    scale = 1.0
    if "table_scale" in raw:
        if tab is None:
            raise ModelError(f"{where(path, key)}.table_scale: only a spring with a 'table' takes a scale")
        scale = _positive(quantity(raw["table_scale"], "dimensionless", path, f"{key}.table_scale"),
                          path, f"{key}.table_scale", "")
    bump = _stop(raw.get("bump_stop"), path, f"{key}.bump_stop")
    rebound = _stop(raw.get("rebound_stop"), path, f"{key}.rebound_stop")
    if bump and rebound and not bump.length < rebound.length:
        raise ModelError(f"{where(path, key)}: bump stop length {bump.length} m must be below "
                         f"rebound stop length {rebound.length} m")
    return Spring(free_length=free, stiffness=stiffness, table=tab, table_scale=scale,
                  bump_stop=bump, rebound_stop=rebound, **ends)


def _damping(raw, name, path, key):
    if name in raw:
        c = quantity(raw[name], "damping", path, f"{key}.{name}")
        if not c >= 0:
            raise ModelError(f"{where(path, key)}.{name} = {c} N*s/m: must not be negative")
        return c
    tab_key = f"{name}_table"
    if tab_key not in raw:
        raise ModelError(f"{where(path, key)}: needs '{name}' or '{tab_key}'")
    x, y = table(raw[tab_key], "velocity", "force", path, f"{key}.{tab_key}")
    if x[0] < 0 or any(v < 0 for v in y):
        raise ModelError(f"{where(path, key)}.{tab_key}: speeds and forces are magnitudes (>= 0)")
    return (tuple(x), tuple(y))


def _damper(name, raw, points, bodies, path):
    key = f"forces.{name}"
    ends = _ends(name, raw, points, bodies, path, key)
    return Damper(bump=_damping(raw, "bump", path, key), rebound=_damping(raw, "rebound", path, key), **ends)


def _tyre(name, raw, points, bodies, path):
    key = f"forces.{name}"
    body = _body_name(raw.get("body"), bodies, path, f"{key}.body", allow_chassis=False)
    radius = _positive(quantity(raw.get("radius"), "length", path, f"{key}.radius"), path, f"{key}.radius", "m")
    k = _positive(quantity(raw.get("stiffness"), "stiffness", path, f"{key}.stiffness"), path, f"{key}.stiffness", "N/m")
    c = quantity(raw.get("damping"), "damping", path, f"{key}.damping")
    if not c >= 0:
        raise ModelError(f"{where(path, key)}.damping = {c} N*s/m: must not be negative")
    return Tyre(name=name, body=body, radius=radius, stiffness=k, damping=c)


def _check_wheel_balanced(wheel, bearing, points, path):
    """The spin angle stays out of the equations only for a balanced, axisymmetric wheel."""
    key = f"bodies.{wheel.name}"
    axis = np.array(bearing.axis)
    offset = np.subtract(wheel.com, points[bearing.point])
    off_axis = float(np.linalg.norm(offset - axis * np.dot(offset, axis)))
    if off_axis > 1e-6:
        raise ModelError(f"{where(path, key)}.com: the wheel's mass centre is {off_axis:.3g} m off "
                         f"the spin axis of joint {bearing.name!r}; limit 1e-6 m (balanced wheel)")
    inertia = wheel.inertia_chassis()
    spin = float(axis @ inertia @ axis)
    transverse = inertia - spin * np.outer(axis, axis)
    # Axisymmetric: I = It (1 - a a^T) + Is a a^T.
    it = (np.trace(inertia) - spin) / 2.0
    expected = it * (np.eye(3) - np.outer(axis, axis))
    err = float(np.abs(transverse - expected).max())
    if err > 1e-6 * max(it, spin):
        raise ModelError(f"{where(path, key)}.inertia: not axisymmetric about the spin axis of "
                         f"joint {bearing.name!r} (deviation {err:.3g} kg*m^2, limit "
                         f"{1e-6 * max(it, spin):.3g}): the spinning wheel must be balanced")

