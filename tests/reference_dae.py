"""An independent reference for a suspension corner on a chassis moving in 6 DOF.

Every body has six absolute coordinates in the inertial WORLD frame (mass-centre position r,
rotation R from its design frame to the world, velocity v, angular velocity w), and its
Newton-Euler equations are the plain ones, m a = F and I dw/dt + w x I w = M. The chassis and
the steering rack are bodies whose motion is prescribed (functions of time); the joints are
constraints with Lagrange multipliers, solved at the acceleration level,

    [ M   -C^T ] [  a  ]   [ F - w x I w                         ]
    [ C    0   ] [ lam ] = [ gamma - C_p a_p  (Baumgarte terms)   ]

where C_p a_p moves the prescribed bodies' (chassis, rack) accelerations to the right-hand side.
The wheel bearing is a revolute joint plus the rheonomic spin constraint
e . (w_wheel - w_upright) = p(t), e the bearing axis (fixed in the upright) turned to point to
chassis +Y. Integration: scipy's DOP853 at rtol 1e-10 (Baumgarte terms keep the constraints
closed). Joint reactions come straight from the multipliers.

Shared with the core (`suspension`): only the constraint primitives (`constraints.py`, through
`Mechanism(model).primitives_of`), the force-element geometry (`Mechanism(model).elements`),
masses and inertias, and the force laws (`forces.py`). Nothing of the core's reduction (travel
coordinate, load basis, tables, chassis-frame fictitious forces) is used. The Mechanism is built
from the model WITHOUT its steering section, so that the rack here is this module's own.

Prescribed motions come in two forms with one interface (`chassis`, `rack`, `spin`, `road`,
`tyre` methods of time):
- `ExactDrive`: the closed-form functions of a `Case` (smooth, derivatives exact);
- `Hold`: one communication step of the core's input hold (value + rate tau (+ acc tau^2/2)),
  and `held_steps` chains them so that each step starts where the previous one ended. The
  comparison with the core drives both sides with that SAME chain (see `held_steps` for why).

`run(name, case)` drives the reference and the core side by side and returns both sides'
outputs at every communication point.
"""

from dataclasses import dataclass, field
import functools
import math

import numpy as np
from scipy.integrate import quad, solve_ivp

from suspension.constraints import Coincident, Distance, Perpendicular, perpendiculars, skew
from suspension.forces import DamperLaw, SpringLaw, tyre_force
from suspension.mechanism import Mechanism

H = 1e-3  # s, communication step
RTOL, ATOL = 1e-10, 1e-12
BAUMGARTE = 50.0  # 1/s: constraint errors decay instead of drifting
EX, EY, EZ = np.eye(3)
RACK, CHASSIS = -2, -1  # body indices of the prescribed bodies (after the n moving ones)
ZERO_MOMENT_TYPES = ("spherical", "inline", "link")  # joints that transmit no moment


def cross(a, b):
    """a x b of two 3-vectors (np.cross costs ten times more on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


# -- rotations ------------------------------------------------------------------------------

def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_matrix(roll, pitch, yaw):
    """Chassis-to-world rotation R_c = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def matrix_euler(R, yaw_near=0.0):
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll); yaw unwrapped near `yaw_near`."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    yaw += 2.0 * math.pi * round((yaw_near - yaw) / (2.0 * math.pi))
    return roll, pitch, yaw


def expm_so3(theta):
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(theta))
    if angle < 1e-300:
        return np.eye(3)
    k = skew(np.asarray(theta) / angle)
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


# -- closed-form signals --------------------------------------------------------------------
# A signal is a frozen (hashable) callable: t -> (value, first derivative, second derivative).

@dataclass(frozen=True)
class Const:
    value: float = 0.0

    def __call__(self, t):
        return self.value, 0.0, 0.0


@dataclass(frozen=True)
class Linear:
    value: float
    rate: float

    def __call__(self, t):
        return self.value + self.rate * t, self.rate, 0.0


@dataclass(frozen=True)
class Sine:
    """offset + amplitude sin(2 pi frequency t + phase)."""
    amplitude: float
    frequency: float
    phase: float = 0.0
    offset: float = 0.0

    def __call__(self, t):
        w = 2.0 * math.pi * self.frequency
        a = w * t + self.phase
        return (self.offset + self.amplitude * math.sin(a), self.amplitude * w * math.cos(a),
                -self.amplitude * w * w * math.sin(a))


@dataclass(frozen=True)
class Bump:
    """A (1 - cos) bump of `height` from `start` lasting `length` s (the existing test's bump)."""
    height: float = 0.05
    start: float = 0.05
    length: float = 0.08

    def __call__(self, t):
        phase = (t - self.start) / self.length
        if not 0.0 < phase < 1.0:
            return 0.0, 0.0, 0.0
        w = 2.0 * math.pi / self.length
        a = 2.0 * math.pi * phase
        return (0.5 * self.height * (1.0 - math.cos(a)), 0.5 * self.height * w * math.sin(a),
                0.5 * self.height * w * w * math.cos(a))


@dataclass(frozen=True)
class RampedRate:
    """A value whose rate rises smoothly from 0 to `rate` over `ramp` s (rate (1 - cos)/2),
    then stays: e.g. a yaw angle with a yaw rate ramped up to a constant."""
    rate: float
    ramp: float
    value: float = 0.0

    def __call__(self, t):
        r, T = self.rate, self.ramp
        if t <= 0.0:
            return self.value, 0.0, 0.0
        if t >= T:
            return self.value + r * (t - 0.5 * T), r, 0.0
        a = math.pi * t / T
        return (self.value + 0.5 * r * (t - T / math.pi * math.sin(a)), 0.5 * r * (1.0 - math.cos(a)),
                0.5 * r * math.pi / T * math.sin(a))


@dataclass(frozen=True)
class SmoothStep:
    """A value rising smoothly from 0 to `value` over `ramp` s ((1 - cos)/2), then held."""
    value: float
    ramp: float

    def __call__(self, t):
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= self.ramp:
            return self.value, 0.0, 0.0
        w = math.pi / self.ramp
        return (0.5 * self.value * (1.0 - math.cos(w * t)), 0.5 * self.value * w * math.sin(w * t),
                0.5 * self.value * w * w * math.cos(w * t))


@dataclass(frozen=True)
class Sum:
    parts: tuple

    def __call__(self, t):
        return tuple(sum(v) for v in zip(*(p(t) for p in self.parts)))


ZERO = Const(0.0)


@dataclass(frozen=True)
class Case:
    """A prescribed motion: chassis pose (origin world position relative to (0, 0, ride
    height), roll/pitch/yaw), rack displacement, wheel spin (core sign: about the bearing axis
    turned to +Y), road height under the tyre (world), constant tyre forces; and the initial
    travel and travel rate (chassis frame)."""
    name: str
    duration: float = 0.3
    x: object = ZERO
    y: object = ZERO
    z: object = ZERO
    roll: object = ZERO
    pitch: object = ZERO
    yaw: object = ZERO
    rack: object = ZERO
    spin: object = ZERO
    road: object = ZERO
    tyre_fx: float = 0.0
    tyre_fy: float = 0.0
    travel: float = 0.0
    rate: float = 0.0


@dataclass(frozen=True)
class ChassisState:
    """The chassis frame in the world at one instant: origin position p, velocity v and
    acceleration a; rotation R (chassis -> world), angular velocity w and acceleration al.
    All world components."""
    p: np.ndarray
    R: np.ndarray
    v: np.ndarray
    w: np.ndarray
    a: np.ndarray
    al: np.ndarray

    def core_inputs(self, yaw_near=0.0):
        """The core's chassis inputs: pos (world), Euler angles, and vel, acc, angvel, angacc
        resolved in CHASSIS axes (absolute; acc excludes gravity)."""
        roll, pitch, yaw = matrix_euler(self.R, yaw_near)
        out = {"roll": roll, "pitch": pitch, "yaw": yaw}
        for key, vec in (("pos", self.p), ("vel", self.R.T @ self.v), ("acc", self.R.T @ self.a),
                         ("angvel", self.R.T @ self.w), ("angacc", self.R.T @ self.al)):
            out.update({f"{key}_{c}": float(x) for c, x in zip("xyz", vec)})
        return out


def chassis_exact(case, t, ride):
    """The chassis state of `case` at time t from its closed-form functions, exactly.

    R = Rz(psi) Ry(theta) Rx(phi): w = psi' Z + theta' Rz Y + phi' Rz Ry X (world), and
    al = dw/dt term by term (each axis vector turns with the rotations before it)."""
    (phi, dphi, ddphi), (th, dth, ddth), (psi, dpsi, ddpsi) = case.roll(t), case.pitch(t), case.yaw(t)
    Rz, Ry, Rx = rot_z(psi), rot_y(th), rot_x(phi)
    ey = Rz @ EY  # pitch axis in the world
    ex = Rz @ Ry @ EX  # roll axis in the world
    w_zy = dpsi * EZ + dth * ey  # angular velocity of Rz Ry
    w = w_zy + dphi * ex
    al = (ddpsi * EZ + ddth * ey + dth * cross(dpsi * EZ, ey)
          + ddphi * ex + dphi * cross(w_zy, ex))
    pos = [f(t) for f in (case.x, case.y, case.z)]
    p = np.array([q[0] for q in pos]) + np.array([0.0, 0.0, ride])
    return ChassisState(p, Rz @ Ry @ Rx, np.array([q[1] for q in pos]), w,
                        np.array([q[2] for q in pos]), al)


def core_inputs_exact(case, t, ride, steered):
    """Everything the core takes at time t, from the closed-form functions of `case`."""
    out = chassis_exact(case, t, ride).core_inputs()
    (u, ud, ua), (p, pd, _), (z, dz, _) = case.rack(t), case.spin(t), case.road(t)
    out.update(spin=p, spin_acc=pd, road_z=z, road_dz=dz, tyre_fx=case.tyre_fx, tyre_fy=case.tyre_fy)
    if steered:
        out.update(rack=u, rack_v=ud, rack_a=ua)
    return out


class ExactDrive:
    """The prescribed motion of a case, exactly as its closed-form functions give it."""

    def __init__(self, case, ride):
        self.case, self.ride = case, ride

    def chassis(self, t):
        return chassis_exact(self.case, t, self.ride)

    def rack(self, t):
        return self.case.rack(t)

    def spin(self, t):
        return self.case.spin(t)[:2]

    def road(self, t):
        return self.case.road(t)[:2]

    def tyre(self, t):
        return self.case.tyre_fx, self.case.tyre_fy


@dataclass
class Hold:
    """The core's input hold over one communication step from t0 (tau = t - t0):
    road z + dz tau; spin p + pd tau; rack u + ud tau + ua tau^2 / 2; chassis angular velocity
    (chassis axes) w0 + al tau with orientation R0 Exp(theta(tau)); origin at
    p0 + R0 (v0 tau + a0 tau^2 / 2) (its acceleration held in world axes).

    theta(tau) = w0 tau + al tau^2 / 2 + (tau^3 / 12) w0 x al is the Magnus expansion of
    dR/dt = R [w0 + al tau]x to third order (the next term is O(tau^4 |w|^2 |al|), 1e-13 rad
    over a millisecond): orientation and angular velocity are consistent, so the chassis is a
    rigid motion. (The core's Exp(w0 tau + al tau^2 / 2) differs from it by 1e-10 rad.)"""
    t0: float
    p0: np.ndarray
    R0: np.ndarray
    v0: np.ndarray  # chassis axes
    a0: np.ndarray  # chassis axes
    w0: np.ndarray  # chassis axes
    al: np.ndarray  # chassis axes
    u: float = 0.0
    ud: float = 0.0
    ua: float = 0.0
    p: float = 0.0
    pd: float = 0.0
    z: float = 0.0
    dz: float = 0.0
    fx: float = 0.0
    fy: float = 0.0
    yaw_near: float = 0.0

    def rotation(self, tau):
        theta = self.w0 * tau + 0.5 * self.al * tau * tau + tau ** 3 / 12.0 * cross(self.w0, self.al)
        return self.R0 @ expm_so3(theta)

    def chassis(self, t):
        tau = t - self.t0
        R = self.rotation(tau)
        return ChassisState(self.p0 + self.R0 @ (self.v0 * tau + 0.5 * self.a0 * tau * tau), R,
                            self.R0 @ (self.v0 + self.a0 * tau), R @ (self.w0 + self.al * tau),
                            self.R0 @ self.a0, R @ self.al)

    def rack(self, t):
        tau = t - self.t0
        return self.u + (self.ud + 0.5 * self.ua * tau) * tau, self.ud + self.ua * tau, self.ua

    def spin(self, t):
        return self.p + self.pd * (t - self.t0), self.pd

    def road(self, t):
        return self.z + self.dz * (t - self.t0), self.dz

    def tyre(self, t):
        return self.fx, self.fy

    def core_inputs(self, steered):
        """The core's inputs that start this hold (the core then holds them the same way)."""
        out = self.chassis(self.t0).core_inputs(self.yaw_near)
        out.update(spin=self.p, spin_acc=self.pd, road_z=self.z, road_dz=self.dz,
                   tyre_fx=self.fx, tyre_fy=self.fy)
        if steered:
            out.update(rack=self.u, rack_v=self.ud, rack_a=self.ua)
        return out


def held_steps(case, ride, h=H):
    """The chain of core holds that drives both sides: one `Hold` per communication step.

    Why not the exact functions: the core holds the highest derivatives (chassis acceleration
    and angular acceleration, rack acceleration, spin rate) constant over a step, so the
    forcing the corner feels is a zero-order hold of the exact one, lagging it by h/2. The
    positions differ by O(h^3) per step, but that lag's effect on the response accumulates to
    O(h): measured with this reference on double_wishbone (roll, pitch, heave, rack sine, spin
    ramp, bump; h = 1 ms), the exact drive and the per-step hold of exact samples differ by up
    to 3e-3 .. 5e-3 of the joint forces' peaks and 1e-2 of the chassis moment's, far above 1e-5.
    So both sides are driven by the same piecewise motion instead.

    Chained: each step starts where the previous one ended (position, orientation, velocity,
    angular velocity, rack position and speed, spin, road: continuous, as a physical motion
    must be for the absolute-coordinate reference), and only the held derivatives are taken
    from the closed-form functions: chassis, angular and rack accelerations at the step's
    midpoint (the chassis acceleration as the world vector there, resolved in the step's start
    axes), spin and road rates as secants between the exact values at the step ends. The chain
    thus tracks the closed-form motion to O(h^2)."""
    steps = int(round(case.duration / h))
    start = chassis_exact(case, 0.0, ride)
    u, ud, _ = case.rack(0.0)
    p, R, v, w = start.p, start.R, start.R.T @ start.v, start.R.T @ start.w
    yaw = matrix_euler(R)[2]
    holds = []
    for k in range(steps):
        t0, t1 = k * h, (k + 1) * h
        mid = chassis_exact(case, t0 + 0.5 * h, ride)
        a, al = R.T @ mid.a, mid.R.T @ mid.al
        ua = case.rack(t0 + 0.5 * h)[2]
        spin0, spin1 = case.spin(t0)[0], case.spin(t1)[0]
        z0, z1 = case.road(t0)[0], case.road(t1)[0]
        hold = Hold(t0, p, R, v, a, w, al, u, ud, ua, spin0, (spin1 - spin0) / h, z0, (z1 - z0) / h,
                    case.tyre_fx, case.tyre_fy, yaw)
        holds.append(hold)
        end = hold.chassis(t1)
        p, R, v, w = end.p, end.R, end.R.T @ end.v, w + al * h
        u, ud = hold.rack(t1)[:2]
        yaw = matrix_euler(R, yaw)[2]
    return holds


# -- the reference --------------------------------------------------------------------------

@dataclass(frozen=True)
class RackSpec:
    """A steering rack: the chassis end of the `link` joint `joint` slides by u * axis (chassis
    axes). The same fields as the model's [steering] section (`model.steering`)."""
    joint: str
    axis: tuple
    travel: tuple = (-0.05, 0.05)


class SpinRate:
    """Rheonomic spin constraint e . (w_a - w_b) = p(t), e = R_b axis fixed in body b (1 row).

    d/dt: e . (al_a - al_b) + (w_b x e) . (w_a - w_b) = p', so gamma = p' - (w_b x e).(w_a - w_b).
    Its multiplier is the moment about e that b applies to a (the spin drive)."""

    size = 1

    def __init__(self, a, b, axis_b):
        self.a, self.b, self.axis = a, b, np.asarray(axis_b, float)

    def jac(self, p):
        e = p.R[self.b] @ self.axis
        z = np.zeros(3)
        return [(self.a, np.hstack([z, e])[None]), (self.b, np.hstack([z, -e])[None])]

    def rate(self, p):
        return float((p.R[self.b] @ self.axis) @ (p.w[self.a] - p.w[self.b]))

    def gamma(self, p, spin_rate):
        e = p.R[self.b] @ self.axis
        return np.array([spin_rate - cross(p.w[self.b], e) @ (p.w[self.a] - p.w[self.b])])


class _Height:
    """Assembly driver: the Z coordinate (frame of the pose) of a point of body a."""

    size = 1

    def __init__(self, a, ua, z):
        self.a, self.ua, self.z = a, ua, z

    def phi(self, p):
        return np.array([(p.r[self.a] + p.R[self.a] @ self.ua)[2] - self.z])

    def jac(self, p):
        return [(self.a, np.hstack([EZ, cross(p.R[self.a] @ self.ua, EZ)])[None])]


class WorldPose:
    """Positions, rotations and velocities of the n moving bodies, then the rack (index -2)
    and the chassis (index -1); accelerations of the prescribed two (`acc`, rows (a, al))."""

    def __init__(self, r, R, v, w, rack, chassis):
        self.r = np.vstack([r, rack[0], chassis.p])
        self.R = np.concatenate([R, [rack[1], chassis.R]])
        self.v = np.vstack([v, rack[2], chassis.v])
        self.w = np.vstack([w, rack[3], chassis.w])
        self.acc = np.array([np.hstack([rack[4], rack[5]]), np.hstack([chassis.a, chassis.al])])
        self.chassis = chassis


def rack_body(chassis, axis, u, ud, ua):
    """The rack as a prescribed body with the chassis' orientation whose origin is the chassis
    origin moved by u * axis (chassis axes): (r, R, v, w, a, al), world."""
    c = chassis
    rho, vel, acc = c.R @ (u * axis), c.R @ (ud * axis), c.R @ (ua * axis)
    a = c.a + cross(c.al, rho) + cross(c.w, cross(c.w, rho)) + 2.0 * cross(c.w, vel) + acc
    return c.p + rho, c.R, c.v + cross(c.w, rho) + vel, c.w, a, c.al


def without_steering(model):
    """The model with its [steering] section dropped (a core Mechanism that knows nothing of the
    rack): the tie rod then ends on the chassis, and this module adds the rack itself."""
    return model.replace(steering=None) if getattr(model, "steering", None) is not None else model


FROM_MODEL = object()


class Reference:
    """The corner as a constrained multibody system in world absolute coordinates, the chassis
    and the rack moving as prescribed, the wheel spinning as prescribed.

    `steering`: a `RackSpec`-like object (joint, axis), by default the model's own
    (`model.steering`, None for a corner without steering)."""

    def __init__(self, model, steering=FROM_MODEL):
        self.model = model
        self.steering = getattr(model, "steering", None) if steering is FROM_MODEL else steering
        mech = self.mech = Mechanism(without_steering(model))
        self.names = list(model.bodies)
        self.n = len(self.names)
        self.index = {name: i for i, name in enumerate(self.names)}
        self.index["chassis"] = CHASSIS
        self.mass = np.array([mech.mass[mech.index[b]] for b in self.names])
        self.inertia0 = np.array([mech.inertia0[mech.index[b]] for b in self.names])
        self.com = np.array([model.bodies[b].com for b in self.names], float)
        self.springs = [SpringLaw(s) for s in model.springs.values()]
        self.dampers = [DamperLaw(d) for d in model.dampers.values()]
        self.laws = self.springs + self.dampers
        self.elements = mech.elements  # springs, then dampers
        bearing = model.wheel_joint
        self.bearing = bearing.name
        self.wheel, self.carrier = self.index[bearing.body], self.index[bearing.other]
        axis0 = np.array(bearing.axis, float)
        self.spin_axis = axis0 if axis0[1] >= 0.0 else -axis0  # turned to point to +Y (core sign)
        self.centre0 = model.point(bearing.point)
        self.u_wc = self.centre0 - self.com[self.wheel]
        self.rack_axis = np.array(self.steering.axis, float) if self.steering else np.zeros(3)
        self.rack_axis_norm = self.rack_axis / (np.linalg.norm(self.rack_axis) or 1.0)
        self._build_constraints()

    # -- constraints ----------------------------------------------------------------------

    def _build_constraints(self):
        """Per joint, in model order: the primitives of the dynamics (`self.joints`: name ->
        list), the assembly set (hub held fixed: the spin angle is free in the dynamics)."""
        mech, model = self.mech, self.model
        rack_joint = self.steering.joint if self.steering else None
        self.joints, self.assembly = {}, []
        for joint in model.joints.values():
            prims = list(mech.primitives_of(joint.name))
            assembly = prims
            if joint.name == self.bearing:
                coincident = [p for p in prims if isinstance(p, Coincident)]
                assert len(coincident) == 1
                revolute = [Perpendicular(self.wheel, self.spin_axis, self.carrier, n)
                            for n in perpendiculars(self.spin_axis)]
                prims = coincident + revolute + [SpinRate(self.wheel, self.carrier, self.spin_axis)]
            elif joint.name == rack_joint:
                (link,) = prims
                assert isinstance(link, Distance) and link.b == CHASSIS, "the rack moves a tie rod's chassis end"
                prims = assembly = [Distance(link.a, link.ua, RACK, link.ub, link.length)]
            self.joints[joint.name] = prims
            self.assembly += assembly
        self.rows = [p for prims in self.joints.values() for p in prims]
        self.m = sum(p.size for p in self.rows)
        self.spin_row = sum(p.size for p in self.rows[:next(i for i, p in enumerate(self.rows)
                                                             if isinstance(p, SpinRate))])
        self.holonomic = [p for p in self.rows if not isinstance(p, SpinRate)]

    def jacobian(self, pose, prims):
        """Rows of `prims` over all 6 (n + 2) coordinates (moving bodies, rack, chassis)."""
        nb = self.n + 2
        jac = np.zeros((sum(p.size for p in prims), 6 * nb))
        row = 0
        for prim in prims:
            for body, block in prim.jac(pose):
                col = 6 * (body % nb)
                jac[row:row + prim.size, col:col + 6] += block
            row += prim.size
        return jac

    def residual(self, pose):
        """Position-level constraint errors (every row but the spin rate), m or 1."""
        return np.concatenate([p.phi(pose) for p in self.holonomic])

    def spin_error(self, pose, t, drive):
        """Velocity-level errors of the bearing: spin-rate row minus p(t), and the two
        components of the relative angular velocity off the axis (zero for a revolute)."""
        e = pose.R[self.carrier] @ self.spin_axis
        rel = pose.w[self.wheel] - pose.w[self.carrier]
        return np.hstack([e @ rel - drive.spin(t)[0], rel - (e @ rel) * e])

    # -- states ---------------------------------------------------------------------------

    def unpack(self, y):
        n = self.n
        return (y[:3 * n].reshape(n, 3), y[3 * n:12 * n].reshape(n, 3, 3),
                y[12 * n:15 * n].reshape(n, 3), y[15 * n:18 * n].reshape(n, 3))

    def pose(self, t, y, drive):
        chassis = drive.chassis(t)
        u, ud, ua = drive.rack(t)
        return WorldPose(*self.unpack(y), rack_body(chassis, self.rack_axis_norm, u, ud, ua), chassis)

    def relative_pose(self, r, R, v=None, w=None, u=0.0, ud=0.0):
        """A pose in the chassis frame (chassis at rest at the origin), rack at u, speed ud."""
        still = ChassisState(np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
        zeros = np.zeros((self.n, 3))
        return WorldPose(r, R, zeros if v is None else v, zeros if w is None else w,
                         rack_body(still, self.rack_axis_norm, u, ud, 0.0), still)

    def assemble(self, travel, u=0.0):
        """Positions relative to the chassis at a travel (wheel-centre Z minus design, chassis
        frame) and rack displacement: Newton on the constraints plus a height driver."""
        driver = _Height(self.wheel, self.u_wc, self.centre0[2] + travel)
        prims = self.assembly + [driver]
        r, R = self.com.copy(), np.repeat(np.eye(3)[None], self.n, axis=0)
        for _ in range(50):
            pose = self.relative_pose(r, R, u=u)
            phi = np.concatenate([p.phi(pose) for p in prims])
            if np.abs(phi).max() < 1e-13:
                return r, R
            step = np.linalg.solve(self.jacobian(pose, prims)[:, :6 * self.n], -phi).reshape(self.n, 6)
            r = r + step[:, :3]
            R = np.array([expm_so3(step[i, 3:]) @ R[i] for i in range(self.n)])
        raise RuntimeError(f"cannot assemble at travel {travel}, rack {u}")

    def initial_state(self, t, drive, travel=0.0, rate=0.0):
        """World state at time t: assembled at (travel, rack) relative to the chassis, moving
        with the travel rate, the rack speed and the spin relative to it, the whole carried by
        the chassis motion of `drive` at t."""
        u, ud, _ = drive.rack(t)
        r, R = self.assemble(travel, u)
        pose = self.relative_pose(r, R, u=u, ud=ud)
        driver = _Height(self.wheel, self.u_wc, 0.0)
        jac = self.jacobian(pose, self.rows + [driver])
        n6 = 6 * self.n
        rhs = -jac[:, n6:] @ np.hstack([pose.v[RACK], pose.w[RACK], np.zeros(6)])
        rhs[self.spin_row] = drive.spin(t)[0]
        rhs[-1] = rate
        vel = np.linalg.solve(jac[:, :n6], rhs).reshape(self.n, 6)
        c = drive.chassis(t)
        arm = r @ c.R.T
        return np.concatenate([(c.p + arm).ravel(), np.einsum("ij,njk->nik", c.R, R).ravel(),
                               (c.v + np.cross(c.w, arm) + vel[:, :3] @ c.R.T).ravel(),
                               (c.w + vel[:, 3:] @ c.R.T).ravel()])

    # -- forces ---------------------------------------------------------------------------

    def element_forces(self, pose):
        """Per spring and damper: (end points pa, pb, unit vector b -> a, force pushing apart)."""
        out = []
        for k, (el, law) in enumerate(zip(self.elements, self.laws)):
            pa = pose.r[el.a] + pose.R[el.a] @ el.ua
            pb = pose.r[el.b] + pose.R[el.b] @ el.ub
            va = pose.v[el.a] + cross(pose.w[el.a], pa - pose.r[el.a])
            vb = pose.v[el.b] + cross(pose.w[el.b], pb - pose.r[el.b])
            d = pa - pb
            length = float(np.linalg.norm(d))
            unit = d / length
            force = law(length) if k < len(self.springs) else law(float(unit @ (va - vb)))
            out.append((pa, pb, unit, force))
        return out

    def wheel_centre(self, pose):
        i = self.wheel
        centre = pose.r[i] + pose.R[i] @ self.u_wc
        return centre, pose.v[i] + cross(pose.w[i], centre - pose.r[i])

    def tyre(self, pose, t, drive):
        """Road on tyre: (force, contact point), world. Point contact straight below the wheel
        centre on the road at world height h(t); Fx, Fy along the wheel heading in the road
        plane and at right angles to it."""
        tyre = self.model.tyre
        h, dh = drive.road(t)
        centre, vel = self.wheel_centre(pose)
        fz = tyre_force(tyre.stiffness, tyre.damping, h - (centre[2] - tyre.radius), dh - vel[2])
        contact = centre - (centre[2] - h) * EZ
        force = fz * EZ
        fx, fy = drive.tyre(t)
        if fx or fy:
            e = pose.R[self.carrier] @ self.spin_axis
            xt = cross(e, EZ)
            xt /= np.linalg.norm(xt)
            force = force + fx * xt + fy * cross(EZ, xt)
        return force, contact

    def applied(self, pose, t, drive, with_tyre=True):
        """Forces and moments about the mass centres (world) of gravity, springs, dampers and
        the tyre on the moving bodies, (n, 6)."""
        f = np.zeros((self.n, 6))
        f[:, 2] -= self.mass * self.model.gravity
        for el, (pa, pb, unit, force) in zip(self.elements, self.element_forces(pose)):
            for body, point, sign in ((el.a, pa, 1.0), (el.b, pb, -1.0)):
                if body >= 0:
                    f[body, :3] += sign * force * unit
                    f[body, 3:] += cross(point - pose.r[body], sign * force * unit)
        if not with_tyre:
            return f
        force, contact = self.tyre(pose, t, drive)
        i = self.wheel
        f[i, :3] += force
        f[i, 3:] += cross(contact - pose.r[i], force)
        return f

    # -- dynamics -------------------------------------------------------------------------

    def solve(self, t, y, drive):
        """(pose, accelerations (n, 6) world, multipliers) at time t, state y."""
        pose = self.pose(t, y, drive)
        n, n6 = self.n, 6 * self.n
        jac = self.jacobian(pose, self.rows)
        jm, jp = jac[:, :n6], jac[:, n6:]
        vel = np.hstack([pose.v, pose.w]).reshape(-1)  # (v, w) per body incl. rack, chassis
        gamma = np.concatenate([p.gamma(pose, drive.spin(t)[1]) if isinstance(p, SpinRate) else p.gamma(pose)
                                for p in self.rows])
        gamma -= jp @ pose.acc.reshape(-1)
        rate = jac @ vel  # d/dt of each position-level error
        phi = np.zeros(self.m)
        holo = np.ones(self.m, bool)
        holo[self.spin_row] = False
        phi[holo] = self.residual(pose)
        rate[self.spin_row] -= drive.spin(t)[0]  # the spin row: its velocity-level error
        gamma -= 2.0 * BAUMGARTE * rate + BAUMGARTE ** 2 * phi
        inertia = np.einsum("nij,njk,nlk->nil", pose.R[:n], self.inertia0, pose.R[:n])
        w = pose.w[:n]
        rhs = self.applied(pose, t, drive)
        rhs[:, 3:] -= np.cross(w, np.einsum("nij,nj->ni", inertia, w))  # I dw/dt = M - w x I w
        system = np.zeros((n6 + self.m, n6 + self.m))
        blocks = system[:n6, :n6].reshape(n, 6, n, 6)  # a view: body i's diagonal block
        idx = np.arange(n)
        blocks[idx, :3, idx, :3] = self.mass[:, None, None] * np.eye(3)
        blocks[idx, 3:, idx, 3:] = inertia
        system[:n6, n6:] = -jm.T
        system[n6:, :n6] = jm
        x = np.linalg.solve(system, np.concatenate([rhs.ravel(), gamma]))
        return pose, x[:n6].reshape(n, 6), x[n6:]

    def derivative(self, t, y, drive):
        _, acc, _ = self.solve(t, y, drive)
        _, R, v, w = self.unpack(y)
        dR = np.cross(w[:, :, None], R, axis=1)  # dR/dt = [w] R: w x each column
        return np.concatenate([v.ravel(), dR.ravel(), acc[:, :3].ravel(), acc[:, 3:].ravel()])

    def advance(self, y, t0, t1, drive):
        sol = solve_ivp(self.derivative, (t0, t1), y, method="DOP853", rtol=RTOL, atol=ATOL,
                        first_step=t1 - t0, args=(drive,))
        assert sol.success, sol.message
        return sol.y[:, -1]

    # -- outputs --------------------------------------------------------------------------

    def outputs(self, t, y, drive):
        """The core's outputs at (t, y): joint force and moment on each joint's body at the
        joint point, chassis resultant about the origin (chassis axes), rack force, travel,
        wheel-centre position and velocity and wheel angular velocity (world)."""
        pose, _, lam = self.solve(t, y, drive)
        Rc, O = pose.chassis.R, pose.chassis.p
        out = {}
        chassis_f, chassis_m = np.zeros(3), np.zeros(3)
        on_rack = np.zeros(3)  # what the tie rod applies to the rack
        row = 0
        for name, prims in self.joints.items():
            joint = self.model.joints[name]
            a = self.index[joint.body]
            force, moment = np.zeros(3), np.zeros(3)
            for prim in prims:
                lp = lam[row:row + prim.size]
                for body, block in prim.jac(pose):
                    f, m = block[:, :3].T @ lp, block[:, 3:].T @ lp  # moment about the body origin
                    if body == a:
                        force, moment = force + f, moment + m
                    elif body in (CHASSIS, RACK):  # the massless rack passes its load on to the chassis
                        chassis_f += f
                        chassis_m += m + cross(pose.r[body] - O, f)
                        on_rack += f if body == RACK else 0.0
                row += prim.size
            point = pose.r[a] + pose.R[a] @ (self.model.point(joint.point) - self.com[a])
            moment = moment - cross(point - pose.r[a], force)
            if self.steering and name == self.steering.joint:
                tierod_on_upright = force
            for c, fv, mv in zip("xyz", Rc.T @ force, Rc.T @ moment):
                out[f"{name}.force.{c}"], out[f"{name}.moment.{c}"] = float(fv), float(mv)
        for el, (pa, pb, unit, force) in zip(self.elements, self.element_forces(pose)):
            if el.b == CHASSIS:
                chassis_f -= force * unit
                chassis_m += cross(pb - O, -force * unit)
        for c, fv, mv in zip("xyz", Rc.T @ chassis_f, Rc.T @ chassis_m):
            out[f"chassis.force.{c}"], out[f"chassis.moment.{c}"] = float(fv), float(mv)
        if self.steering:
            axis = Rc @ self.rack_axis_norm
            # The gear holds the massless rack: gear + guide (at right angles to the axis) +
            # tie rod = 0, so gear . axis = -(tie rod on rack) . axis; and the tie rod is a
            # massless link, so that is (tie rod on upright) . axis.
            out["steering.rack_force"] = float(-on_rack @ axis)
            identity = float(tierod_on_upright @ axis)
            assert abs(out["steering.rack_force"] - identity) <= 1e-9 * (1.0 + abs(identity))
        centre, vel = self.wheel_centre(pose)
        local = Rc.T @ (centre - O)  # chassis frame
        local_rate = Rc.T @ (vel - pose.chassis.v - cross(pose.chassis.w, centre - O))
        out["travel"] = float(local[2] - self.centre0[2])
        out["travel_rate"] = float(local_rate[2])
        for c, x in zip("xyz", local):
            out[f"wheel_centre.{c}"] = float(x)
        for c, x, v, w in zip("xyz", centre, vel, pose.w[self.wheel]):
            out[f"wheel.pos.{c}"], out[f"wheel.vel.{c}"], out[f"wheel.angvel.{c}"] = float(x), float(v), float(w)
        out["tyre.force.z"] = float(self.tyre(pose, t, drive)[0][2])
        return out

    # -- statics and energy ---------------------------------------------------------------

    def static_tyre_load(self):
        """Tyre load (N) at which the corner rests at design travel, chassis level and at rest:
        statics (J^T lam + F = 0) with a wheel-height driver, whose reaction must vanish."""
        r, R = self.assemble(0.0)
        pose = self.relative_pose(r, R)
        driver = _Height(self.wheel, self.u_wc, self.centre0[2])
        jac = self.jacobian(pose, self.assembly + [driver])[:, :6 * self.n]
        still = ExactDrive(Case("rest"), 0.0)
        gravity = self.applied(pose, 0.0, still, with_tyre=False)
        unit = np.zeros((self.n, 6))
        centre = self.wheel_centre(pose)[0]
        unit[self.wheel, :3] = EZ
        unit[self.wheel, 3:] = cross(centre - self.model.tyre.radius * EZ - pose.r[self.wheel], EZ)
        lam0, lam1 = (np.linalg.solve(jac.T, -f.ravel())[-1] for f in (gravity, unit))
        return -lam0 / lam1

    def ride_height(self):
        """Chassis-origin height above a road at world Z = 0 at which the corner rests at design."""
        tyre = self.model.tyre
        return tyre.radius - self.centre0[2] - self.static_tyre_load() / tyre.stiffness

    def spring_energy(self, k, length):
        """Potential energy of spring k at a length: minus the integral of its force (pushing
        apart) from the free length, split where a stop starts to act."""
        law = self.springs[k]
        lo, hi = sorted((law.free_length, length))
        kinks = [s.length for s in (law.bump, law.rebound) if s is not None and lo < s.length < hi]
        edges = [lo] + sorted(kinks) + [hi]
        work = sum(quad(law, a, b, epsabs=1e-12, epsrel=1e-12)[0] for a, b in zip(edges[:-1], edges[1:]))
        return -work if length >= law.free_length else work

    def energy(self, t, y, drive, frame_velocity):
        """Mechanical energy in a frame translating at `frame_velocity` (world): kinetic energy
        relative to it, gravity, springs and tyre (no dampers: for undamped checks)."""
        pose = self.pose(t, y, drive)
        n = self.n
        v = pose.v[:n] - frame_velocity
        w = pose.w[:n]
        inertia = np.einsum("nij,njk,nlk->nil", pose.R[:n], self.inertia0, pose.R[:n])
        kinetic = 0.5 * (self.mass @ np.einsum("ni,ni->n", v, v) + np.einsum("ni,nij,nj->", w, inertia, w))
        potential = self.model.gravity * (self.mass @ pose.r[:n, 2])
        for k, (pa, pb, unit, force) in enumerate(self.element_forces(pose)[:len(self.springs)]):
            potential += self.spring_energy(k, float(np.linalg.norm(pa - pb)))
        tyre = self.model.tyre
        pen = drive.road(t)[0] - (self.wheel_centre(pose)[0][2] - tyre.radius)
        potential += 0.5 * tyre.stiffness * max(pen, 0.0) ** 2
        return kinetic, potential


# -- runs -----------------------------------------------------------------------------------

@dataclass
class RefRun:
    """A reference run: output names, values per communication point (rows), and the worst
    constraint errors seen at the communication points (position level; spin rate)."""
    times: np.ndarray
    names: list
    values: np.ndarray
    residual: float
    spin_error: float
    states: list = field(repr=False, default_factory=list)

    def column(self, name):
        return self.values[:, self.names.index(name)]


def simulate(ref, drives, times, y0):
    """Integrate the reference over consecutive steps, drive k over [times[k], times[k + 1]];
    outputs at each step's start (with that step's drive), constraint errors at each end."""
    y, rows, residual, spin, states = y0, [], 0.0, 0.0, [y0]
    for k, drive in enumerate(drives):
        out = ref.outputs(times[k], y, drive)
        rows.append(list(out.values()))
        y = ref.advance(y, times[k], times[k + 1], drive)
        pose = ref.pose(times[k + 1], y, drive)
        residual = max(residual, float(np.abs(ref.residual(pose)).max()))
        spin = max(spin, float(np.abs(ref.spin_error(pose, times[k + 1], drive)).max()))
        states.append(y)
    return RefRun(np.array(times[:-1]), list(out), np.array(rows), residual, spin, states)


@functools.lru_cache(maxsize=None)
def reference(name):
    from conftest import model
    return Reference(model(name))


@functools.lru_cache(maxsize=None)
def reference_run(name, case):
    """The reference driven by the chain of core holds of `case` (see `held_steps`), cached:
    (RefRun, holds, ride height)."""
    ref = reference(name)
    ride = ref.ride_height()
    holds = held_steps(case, ride)
    times = [hold.t0 for hold in holds] + [holds[-1].t0 + H]
    y0 = ref.initial_state(0.0, holds[0], case.travel, case.rate)
    return simulate(ref, holds, times, y0), holds, ride


def exact_run(name, case):
    """The reference driven by the closed-form functions of `case` themselves."""
    ref = reference(name)
    drive = ExactDrive(case, ref.ride_height())
    steps = int(round(case.duration / H))
    times = [k * H for k in range(steps + 1)]
    return simulate(ref, [drive] * steps, times, ref.initial_state(0.0, drive, case.travel, case.rate))


def core_run(name, case, holds, names):
    """The core driven by the same holds: outputs `names` at every communication point."""
    from conftest import corner
    c = corner(name)
    steered = reference(name).steering is not None
    c.set_state(t=0.0, travel=case.travel, rate=case.rate)
    rows = []
    for hold in holds:
        c.set_inputs(hold.core_inputs(steered))
        out = c.evaluate()
        rows.append([out[k] for k in names])
        c.advance(hold.t0 + H)
    return np.array(rows), c


def run(name, case):
    """Drive the reference and the core through the same motion; returns (names, reference
    values, core values), rows per communication point, plus the reference run."""
    ref_run, holds, _ = reference_run(name, case)
    from conftest import corner
    available = set(corner(name).output_names)
    names = [k for k in ref_run.names if k in available]
    got, _ = core_run(name, case, holds, names)
    expected = np.array([ref_run.column(k) for k in names]).T
    return names, expected, got, ref_run


def scales(names, expected, model):
    """Per output, the size its error is measured against: its own peak, but at least 1e-3 of
    its group's peak (a joint's force components, a position ...); moments of joints that carry
    none (spherical, inline, link) against that joint's force peak x 1 m, other moments at least
    the force peak x 1 mm."""
    peak = np.abs(expected).max(axis=0)
    by_name = dict(zip(names, peak))

    def group(prefix):
        return max(by_name.get(f"{prefix}.{c}", 0.0) for c in "xyz")

    out = []
    for name, p in zip(names, peak):
        head, _, _ = name.rpartition(".")
        owner, _, kind = head.rpartition(".")
        if kind == "moment" and owner in model.joints and model.joints[owner].type in ZERO_MOMENT_TYPES:
            out.append(group(f"{owner}.force") * 1.0)
        elif kind == "moment":
            out.append(max(p, 1e-3 * group(f"{owner}.force"), 1e-3 * group(head)))
        elif kind:
            out.append(max(p, 1e-3 * group(head)))
        else:
            out.append(max(p, 1e-3))  # travel (m), rack force (N)
    return np.maximum(out, 1e-300)  # an output zero throughout on both sides: no error


def worst(names, expected, got, model):
    """(largest error / scale, name of that output)."""
    err = np.abs(got - expected).max(axis=0) / scales(names, expected, model)
    k = int(np.argmax(err))
    return float(err[k]), names[k]
