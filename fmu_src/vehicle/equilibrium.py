"""The vehicle at rest on a level road: solved, not settled.

Unknowns: the chassis reference origin's height z, roll and pitch (x, y and yaw are free
choices: 0), and each corner's travel s_i. Equations: each corner's reduced equation of motion
gives zero travel acceleration at zero rate (4), and the chassis balances the four corners'
resultants and its weight: world Z force and the moments about its mass centre's X and Y axes
(3). World X, Y and the moment about Z balance by themselves at rest: the tyres carry no
horizontal load without slip, so every external force on the vehicle is vertical.

The corners are the corner core (`suspension.Corner`, its public API: inputs, state,
`evaluate`) in external-tyre mode, each loaded by the tyre's static wheel load at its wheel
position. The same solve gives the corners' apparent mass (the coupling's stabiliser, see
vehicle.chassis) and, with two more unknowns, the spring free lengths that put the corners at
design travel under the vehicle's weight (`design_free_lengths`).
"""

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from suspension.corner import Corner
from suspension.frames import euler_to_matrix

from .data import CORNERS


@dataclass
class Equilibrium:
    z: float  # m: world Z of the chassis reference origin (x = y = 0)
    roll: float  # rad
    pitch: float  # rad
    travel: dict  # corner -> m
    wheel_load: dict  # corner -> (fx, fy, fz, mx, my, mz), world, at the wheel centre
    residual: float  # largest equation residual: N, N m or m/s2 (travel acceleration)
    corner_outputs: dict  # corner -> the corner's outputs at the solution


def corner_pose(mount, z, roll, pitch):
    """World position of a corner origin mounted at `mount` on a chassis at (0, 0, z), yaw 0."""
    R = np.array(euler_to_matrix(roll, pitch, 0.0))
    return np.array([0.0, 0.0, z]) + R @ np.asarray(mount, float)


def build_corners(vehicle, tables=None):
    """Corner cores in external-tyre mode, by name (`tables`: name -> solved Tables, optional)."""
    tables = tables or {}
    return {name: Corner(c.model, tables=tables.get(name), external_tyre=True)
            for name, c in vehicle.corners.items()}


class _Problem:
    """The residual of the static equations for one vehicle."""

    def __init__(self, vehicle, corners, tyre_load):
        self.vehicle, self.corners, self.tyre_load = vehicle, corners, tyre_load
        self.g = next(iter(vehicle.corners.values())).model.gravity
        self.com = np.asarray(vehicle.com)
        self.weight = vehicle.mass * self.g

    def corner_state(self, name, z, roll, pitch, s):
        """Set corner `name` at travel s under the chassis pose, loaded by the static tyre."""
        corner = self.corners[name]
        p = corner_pose(self.vehicle.corners[name].mount, z, roll, pitch)
        pose = {"pos_x": p[0], "pos_y": p[1], "pos_z": p[2], "roll": roll, "pitch": pitch}
        corner.set_inputs({**pose, **dict.fromkeys(("load_fx", "load_fy", "load_fz", "load_mx",
                                                     "load_my", "load_mz"), 0.0)})
        corner.set_state(travel=s, rate=0.0)
        out = corner.evaluate()
        pos = [out[f"wheel.pos.{c}"] for c in "xyz"]
        axis = [out[f"wheel.axis.{c}"] for c in "xyz"]
        load = tuple(float(v) for v in self.tyre_load(pos, axis))
        corner.set_inputs(dict(zip(("load_fx", "load_fy", "load_fz", "load_mx", "load_my", "load_mz"), load)))
        return corner.evaluate(), load

    def residual(self, x):
        z, roll, pitch = x[:3]
        R = np.array(euler_to_matrix(roll, pitch, 0.0))
        force = R.T @ np.array([0.0, 0.0, -self.weight])  # the chassis weight, chassis axes
        moment = np.zeros(3)  # about the mass centre, chassis axes
        acc = []
        for k, name in enumerate(CORNERS):
            out, _ = self.corner_state(name, z, roll, pitch, x[3 + k])
            f = np.array([out[f"chassis.force.{c}"] for c in "xyz"])
            m = np.array([out[f"chassis.moment.{c}"] for c in "xyz"])
            r = np.asarray(self.vehicle.corners[name].mount) - self.com
            force += f
            moment += m + np.cross(r, f)
            acc.append(out["travel_acc"])
        fz_world = (R @ force)[2]
        # scaled so that every equation counts alike: N / weight, N m / (weight x 1 m), m/s2 / g
        return np.array([fz_world / self.weight, moment[0] / self.weight, moment[1] / self.weight]
                        + [a / self.g for a in acc])


def _guess(vehicle, corners):
    """Level chassis at the height where every corner rests at design travel on its own weight."""
    heights = [c.ride_height - vehicle.corners[n].mount[2] for n, c in corners.items()]
    return np.array([float(np.mean(heights)), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def solve(vehicle, corners, tyre_load, guess=None, tol=1e-12):
    """The static equilibrium (Equilibrium). `tyre_load(pos, axis)`: the wheel load (world
    force and moment at the wheel centre) of a tyre at rest whose wheel centre is at `pos` with
    spin axis `axis` (vehicle.tyre.Tyre.static_wheel_load)."""
    problem = _Problem(vehicle, corners, tyre_load)
    x0 = _guess(vehicle, corners) if guess is None else np.asarray(guess, float)
    sol = root(problem.residual, x0, method="hybr", tol=tol)
    residual = problem.residual(sol.x)
    worst = float(np.max(np.abs(residual)))
    if not sol.success and worst > 1e-9:
        raise ValueError(f"{vehicle.path}: no static equilibrium found ({sol.message}; largest "
                         f"scaled residual {worst:.3g})")
    z, roll, pitch = (float(v) for v in sol.x[:3])
    travel, loads, outputs = {}, {}, {}
    for k, name in enumerate(CORNERS):
        travel[name] = float(sol.x[3 + k])
        outputs[name], loads[name] = problem.corner_state(name, z, roll, pitch, travel[name])
        outputs[name] = dict(outputs[name])
    return Equilibrium(z, roll, pitch, travel, loads, worst, outputs)


def with_spring_scale(model, spring, scale):
    """The model with the table of spring `spring` scaled by `scale`."""
    springs = dict(model.springs)
    springs[spring] = dataclasses.replace(springs[spring], table_scale=scale)
    return model.replace(springs=springs)


def design_spring_scales(vehicle, corners, tyre_load, spring="spring"):
    """Scales of the spring tables (front, rear; left and right alike) that put every corner at
    design travel (s = 0) in the static equilibrium. Unknowns z, roll, pitch and the two scales;
    equations the chassis balance (3) and the left corners' equations of motion (the right ones
    are their mirror images; `solve` afterwards checks all four). Returns
    ({"front": scale, "rear": scale}, Equilibrium at those scales)."""
    axles = {"front": ("fl", "fr"), "rear": ("rl", "rr")}
    problem = _Problem(vehicle, corners, tyre_load)
    base = {name: c.model for name, c in corners.items()}

    def apply(scales):
        for axle, names in axles.items():
            for name in names:
                corners[name].set_force_laws(with_spring_scale(base[name], spring, scales[axle]))

    def residual(x):
        apply({"front": x[3], "rear": x[4]})
        r = problem.residual(np.concatenate([x[:3], np.zeros(4)]))
        return r[[0, 1, 2, 3, 5]]  # chassis, fl, rl

    x0 = np.concatenate([_guess(vehicle, corners)[:3],
                         [base["fl"].springs[spring].table_scale, base["rl"].springs[spring].table_scale]])
    sol = root(residual, x0, method="hybr", tol=1e-13)
    scales = {"front": float(sol.x[3]), "rear": float(sol.x[4])}
    apply(scales)
    guess = np.concatenate([sol.x[:3], np.zeros(4)])
    return scales, solve(vehicle, corners, tyre_load, guess=guess)


def apparent_mass(vehicle, corners, eq):
    """The corners' apparent mass: M_a (6 x 6, about the mass centre, chassis axes) such that a
    chassis acceleration a (mass-centre acceleration, angular acceleration) changes the corners'
    resultant on the chassis by -M_a a, with every corner's state held (its travel then
    accelerates as its equation of motion says). Exact: the resultant is linear in a."""
    com = np.asarray(vehicle.com)
    total = np.zeros((6, 6))
    for name in CORNERS:
        corner = corners[name]
        r = np.asarray(vehicle.corners[name].mount) - com
        problem_inputs = dict(corner.inputs)
        base = _resultant(corner, r)
        for j in range(6):
            a = np.zeros(6)
            a[j] = 1.0
            lin, ang = a[:3], a[3:]
            acc_o = lin + np.cross(ang, r)  # the corner origin's acceleration (at rest: no omega terms)
            changes = {f"acc_{c}": v for c, v in zip("xyz", acc_o)}
            changes.update({f"angacc_{c}": v for c, v in zip("xyz", ang)})
            corner.set_inputs({**problem_inputs, **changes})
            total[:, j] -= _resultant(corner, r) - base
        corner.set_inputs(problem_inputs)
    return 0.5 * (total + total.T), float(np.max(np.abs(total - total.T)))


def _resultant(corner, r):
    """A corner's force and moment on the chassis about the mass centre (r: origin - com)."""
    out = corner.evaluate()
    f = np.array([out[f"chassis.force.{c}"] for c in "xyz"])
    m = np.array([out[f"chassis.moment.{c}"] for c in "xyz"])
    return np.concatenate([f, m + np.cross(r, f)])
