"""Build a whole vehicle's FMUs and its statics from a vehicle data file.

    corners:  one corner FMU per distinct (model file, mirror): build_fmu, tables cached
    chassis:  the chassis block FMU with the vehicle's mass data and the corners' mounts
    tyre:     one tyre block FMU (four instances in the system: track, spin and road are parameters)
    driver:   the driver block FMU
    statics:  the static equilibrium on a level road and the corners' apparent mass (statics.json)

The kinematic tables of each corner are solved once and cached by content in `<dist>/.tables/`:
the equilibrium and the FMU build use the same ones.
"""

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

import suspension
from suspension.mechanism import Mechanism
from suspension.tables import Nodes, Tables
from suspension_fmu.block_build import build_block_fmu
from suspension_fmu.build import build_fmu

from . import equilibrium
from .data import CORNERS, load_vehicle
from .tyre import Tyre, load_tyre

CORE_DIR = Path(suspension.__file__).parent


@dataclass
class VehicleBuild:
    vehicle: object  # VehicleData
    fmus: dict  # component kind -> path: "fl".."rr", "chassis", "tyre", "driver"
    statics: dict  # what statics.json holds
    tyre_data: dict


def _nodes_key(model):
    h = hashlib.sha256(repr(model).encode())
    for path in sorted(CORE_DIR.glob("*.py")):
        h.update(path.read_bytes())
    return h.hexdigest()[:20]


def corner_nodes(model, cache, progress=print):
    """The model's kinematic tables (Nodes), from the cache or solved and cached."""
    cache = Path(cache)
    file = cache / f"{model.name}_{_nodes_key(model)}.npz"
    if file.is_file():
        return Nodes.load(file)
    progress(f"{model.name}: solving kinematic tables")
    nodes = Nodes.solve(Mechanism(model))
    cache.mkdir(parents=True, exist_ok=True)
    tmp = file.with_suffix(".tmp.npz")
    nodes.save(tmp, compressed=False)
    tmp.replace(file)
    return nodes


def wheel_load_function(tyre):
    """tyre_load(pos, axis) -> (fx, fy, fz, mx, my, mz) for the equilibrium, from a Tyre."""
    def load(pos, axis):
        force, moment = tyre.static_wheel_load(pos, axis)
        return (*force, *moment)
    return load


def _rolling_radius(tyre, out):
    """The tyre's rolling radius with the wheel where the corner's outputs `out` put it."""
    for c in "xyz":
        tyre.set(f"wheel.pos.{c}", out[f"wheel.pos.{c}"])
        tyre.set(f"wheel.axis.{c}", out[f"wheel.axis.{c}"])
    return tyre.outputs()["tyre.rolling_radius"]


def _steering_ratio(corner, du=1e-3):
    """Road-wheel steer angle (rad, positive left) per rack displacement (m) at the corner's
    state: the steer angle is -toe on a left corner (toe positive in)."""
    saved = dict(corner.inputs)
    toe = []
    for u in (-du, du):
        corner.set_inputs({**saved, "rack": u})
        toe.append(corner.evaluate()["toe"])
    corner.set_inputs(saved)
    return -(toe[1] - toe[0]) / (2 * du)


def statics(vehicle, corners, tyre):
    """The static equilibrium, the corners' apparent mass and the figures a user checks."""
    eq = equilibrium.solve(vehicle, corners, wheel_load_function(tyre))
    mass, asymmetry = equilibrium.apparent_mass(vehicle, corners, eq)
    margins = {}
    for name, corner in corners.items():
        lo, hi = corner.tables.travel
        s0 = eq.travel[name]
        m = {"travel": s0, "to_bump_end": hi - s0, "to_rebound_end": s0 - lo}
        for key, spring in corner.model.springs.items():
            if spring.bump_stop:
                m["to_bump_stop"] = _stop_travel(corner, key, spring.bump_stop.length, s0, hi) - s0
            if spring.rebound_stop:
                m["to_rebound_stop"] = s0 - _stop_travel(corner, key, spring.rebound_stop.length, lo, s0)
        corner.set_state(travel=s0, rate=0.0)
        margins[name] = m
    spin_inertia = {}
    for name, c in vehicle.corners.items():
        wheel = c.model.bodies[c.model.wheel_joint.body]
        e = np.asarray(c.model.wheel_joint.axis, float)
        spin_inertia[name] = float(e @ wheel.inertia_chassis() @ e)
    radius = {n: _rolling_radius(tyre, eq.corner_outputs[n]) for n in CORNERS}
    fz_total = sum(load[2] for load in eq.wheel_load.values())
    return {"z": eq.z, "roll": eq.roll, "pitch": eq.pitch, "travel": eq.travel,
            "spin_inertia": spin_inertia, "rolling_radius": radius,
            "steering_ratio": _steering_ratio(corners["fl"]),
            "rolling_resistance": tyre.values["tyre.rolling_resistance"] * fz_total,
            "front_wheel_x": eq.corner_outputs["fl"]["wheel.pos.x"],
            "contact_x": {n: eq.corner_outputs[n]["wheel.pos.x"] for n in CORNERS},
            "com_height": eq.z + float(np.asarray(vehicle.com)[2]),
            "wheel_load": {n: list(v) for n, v in eq.wheel_load.items()},
            "residual": eq.residual, "apparent_mass": mass.tolist(),
            "apparent_mass_asymmetry": asymmetry, "margins": margins,
            "total_mass": vehicle.mass + sum(sum(b.mass for b in c.model.bodies.values())
                                             for c in vehicle.corners.values())}


def _stop_travel(corner, spring, length, a, b):
    """Travel in [a, b] at which the spring is `length` long (the end if it never is)."""
    def gap(s):
        corner.set_state(travel=s, rate=0.0)
        return corner.evaluate()[f"{spring}.length"] - length
    ga, gb = gap(a), gap(b)
    if ga * gb > 0:
        return a if abs(ga) < abs(gb) else b
    return brentq(gap, a, b, xtol=1e-9)


def build_vehicle(path, dist, progress=print, cache=None, runtime="python"):
    """Build every FMU of the vehicle in `path` into `dist` and solve its statics; the corners'
    tables are cached in `cache` (default `<dist>/.tables`). `runtime="native"`: the corners are
    the Python-free FMUs (suspension_fmu.native_fmu; the chassis, tyre and driver stay Python)."""
    vehicle = load_vehicle(path)
    dist = Path(dist)
    cache = Path(cache) if cache else dist / ".tables"
    fmus, tables = {}, {}
    built = {}
    for name in CORNERS:
        c = vehicle.corners[name]
        nodes = corner_nodes(c.model, cache, progress)
        tables[name] = Tables(Mechanism(c.model), nodes)
        key = (c.path, c.mirrored)
        if key not in built:
            built[key] = build_fmu(c.path, dist, progress=progress, mirrored=c.mirrored, nodes=nodes,
                                   runtime=runtime)
        fmus[name] = built[key]
    tyre_data = load_tyre(vehicle.tyre_path)
    tyre = Tyre(tyre_data)
    corners = equilibrium.build_corners(vehicle, tables)
    progress(f"{vehicle.name}: static equilibrium")
    figures = statics(vehicle, corners, tyre)
    g = next(iter(vehicle.corners.values())).model.gravity
    fmus["chassis"] = build_block_fmu(
        "chassis", f"{vehicle.name}_chassis", vehicle.chassis_data(g), dist,
        f"{vehicle.description}: the chassis, a rigid body in six degrees of freedom", source=vehicle.path,
        progress=progress)
    fmus["tyre"] = build_block_fmu(
        "tyre", f"{vehicle.name}_tyre", tyre_data, dist,
        f"{vehicle.description}: one tyre (TMeasy) with the wheel's spin", source=vehicle.tyre_path,
        progress=progress)
    fmus["driver"] = build_block_fmu(
        "driver", f"{vehicle.name}_driver", {}, dist,
        f"{vehicle.description}: the driver (speed, braking and steering for the manoeuvres)",
        progress=progress)
    (dist / f"{vehicle.name}_statics.json").write_text(json.dumps(figures, indent=1, sort_keys=True) + "\n")
    return VehicleBuild(vehicle, fmus, figures, tyre_data)
