"""The vehicle data file (models/vehicles/*.toml): chassis, corners, tyre and driveline, validated
when loaded. A bad file stops with the file and the key named (ModelError)."""

import tomllib
from dataclasses import dataclass
from pathlib import Path

from suspension.model import load_model, mirror
from suspension.quantities import ModelError, quantity, where

CORNERS = ("fl", "fr", "rl", "rr")  # front left, front right, rear left, rear right


@dataclass(frozen=True)
class CornerData:
    name: str  # fl, fr, rl, rr
    path: Path  # its model file
    mirrored: bool
    model: object  # suspension.model.Model, mirrored if `mirrored`

    @property
    def mount(self):
        return self.model.mount


@dataclass(frozen=True)
class VehicleData:
    path: Path
    name: str
    description: str
    mass: float
    com: tuple
    inertia: tuple  # Ixx, Iyy, Izz, Ixy, Ixz, Iyz about the mass centre, chassis axes
    corners: dict  # name -> CornerData, in CORNERS order
    tyre_path: Path
    drive_front_share: float
    brake_front_share: float
    brake_max_torque: float

    @property
    def wheelbase(self):
        """Distance between the front and rear corners' mounts (m)."""
        return self.corners["fl"].mount[0] - self.corners["rl"].mount[0]

    def chassis_data(self, gravity):
        """The chassis block's constructor data."""
        return {"mass": self.mass, "com": list(self.com), "inertia": list(self.inertia),
                "gravity": gravity,
                "corners": {name: list(c.mount) for name, c in self.corners.items()}}


def _table(raw, path, key):
    if not isinstance(raw, dict):
        raise ModelError(f"{where(path, key)}: missing (a table is required)")
    return raw


def _share(raw, path, key):
    value = quantity(raw, "dimensionless", path, key)
    if not 0.0 <= value <= 1.0:
        raise ModelError(f"{where(path, key)}.value = {value!r}: a share must be within 0 .. 1")
    return value


def _corner(name, raw, path):
    key = f"corners.{name}"
    raw = _table(raw, path, key)
    if not isinstance(raw.get("model"), str):
        raise ModelError(f"{where(path, key)}.model = {raw.get('model')!r}: the corner's model file (text)")
    if not isinstance(raw.get("mirror"), bool):
        raise ModelError(f"{where(path, key)}.mirror = {raw.get('mirror')!r}: true or false")
    file = (path.parent / raw["model"]).resolve()
    if not file.is_file():
        raise ModelError(f"{where(path, key)}.model = {raw['model']!r}: no such file ({file})")
    model = load_model(file)
    if raw["mirror"]:
        model = mirror(model, name=f"{model.name}_right")
    if model.mount is None:
        raise ModelError(f"{file}: [model] mount is missing: a vehicle needs each corner's position")
    side = model.mount[1] + float(model.point(model.wheel_joint.point)[1])
    if (side > 0) != name.endswith("l"):
        raise ModelError(f"{where(path, key)}: the wheel is on the {'left' if side > 0 else 'right'} "
                         f"(y = {side:+.4g} m) but the corner is named {name!r}: set mirror")
    return CornerData(name, file, raw["mirror"], model)


def load_vehicle(path):
    """Read and check a vehicle data file; returns VehicleData."""
    path = Path(path).resolve()
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ModelError(f"{path}: cannot be read as TOML: {exc}") from None
    meta = _table(raw.get("vehicle"), path, "vehicle")
    chassis = _table(raw.get("chassis"), path, "chassis")
    mass = quantity(chassis.get("mass"), "mass", path, "chassis.mass")
    if not mass > 0:
        raise ModelError(f"{where(path, 'chassis.mass')}.value = {mass}: must be positive")
    com = tuple(quantity(chassis.get("com"), "length", path, "chassis.com", shape=3))
    inertia = tuple(quantity(chassis.get("inertia"), "inertia", path, "chassis.inertia", shape=6))
    ixx, iyy, izz = inertia[:3]
    if min(ixx, iyy, izz) <= 0 or ixx + iyy < izz or iyy + izz < ixx or izz + ixx < iyy:
        raise ModelError(f"{where(path, 'chassis.inertia')}.value = {list(inertia)}: the moments "
                         "must be positive and satisfy the triangle inequality")
    corners_raw = _table(raw.get("corners"), path, "corners")
    if sorted(corners_raw) != sorted(CORNERS):
        raise ModelError(f"{where(path, 'corners')}: corners {sorted(corners_raw)}; a vehicle has "
                         f"exactly {list(CORNERS)}")
    corners = {name: _corner(name, corners_raw[name], path) for name in CORNERS}
    tyre = _table(raw.get("tyre"), path, "tyre")
    tyre_path = (path.parent / str(tyre.get("model"))).resolve()
    if not tyre_path.is_file():
        raise ModelError(f"{where(path, 'tyre')}.model = {tyre.get('model')!r}: no such file")
    drive = _table(raw.get("driveline"), path, "driveline")
    brake_max = quantity(drive.get("brake_max_torque"), "torque", path, "driveline.brake_max_torque")
    return VehicleData(path, str(meta.get("name")), str(meta.get("description", "")), mass, com,
                       inertia, corners, tyre_path,
                       _share(drive.get("drive_front_share"), path, "driveline.drive_front_share"),
                       _share(drive.get("brake_front_share"), path, "driveline.brake_front_share"),
                       brake_max)
