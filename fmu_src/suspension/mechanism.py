"""The closed-loop mechanism of a corner: assembly, kinematics and Newton-Euler reactions.

Every moving body has six absolute coordinates relative to the chassis frame; joints are
constraint primitives (`suspension.constraints`); one driver fixes the wheel-centre height to
the travel `s`, and on a steered corner a second one slides a massless rack body, which carries
the tie rod's chassis end, along the model's rack axis by the rack displacement `u`. At a
(travel, rack) point the module solves the positions (Newton), the velocity coefficients (body
velocities per unit ds/dt and du/dt), the quadratic acceleration terms, and, for each term of
the load basis, the Newton-Euler residual of every body and the joint multipliers that balance
it. Everything the dynamics needs is linear in the basis with coefficients that depend on
(s, u) alone, which is what `suspension.tables` tabulates.

The chassis frame itself moves (origin acceleration a0, angular velocity w and acceleration
alpha, all in chassis axes): a body at r with relative velocity v has the absolute acceleration
a0 + alpha x r + w x (w x r) + 2 w x v + a_rel and the absolute angular acceleration
alpha + alpha_rel + w x w_rel. Those terms enter the basis as products of the chassis motion
with the body coefficients, so that the tables stay functions of (s, u) only.

This is the exact, slow evaluation: numpy on small matrices, used to build tables and to check
them. It knows nothing of time integration or of FMI.
"""

from dataclasses import dataclass

import numpy as np

from .constraints import Coincident, Distance, Height, OnLine, Perpendicular, Pose, Slide, cross, perpendiculars, skew
from .model import CHASSIS, JOINT_TYPES, ModelError
from .quantities import where

EZ = np.array([0.0, 0.0, 1.0])
AXES = "xyz"
PAIRS = ("xx", "yy", "zz", "xy", "xz", "yz")
# Load basis: the Newton-Euler residuals are linear in these (all vectors in chassis axes).
#   sdd, sd2: travel acceleration and speed squared; p_sd, pd, p2: wheel spin p times the travel
#   speed, its rate, its square;
#   f.*: specific force of the chassis frame, a0 - g_vector (heave only: (0, 0, g + a));
#   al.*: chassis angular acceleration; ww.jk: products of chassis angular velocity components;
#   w_sd.*: angular velocity times travel speed (Coriolis); w_p.*: times spin (gyroscopic);
#   W.f*, W.m*: a force at the wheel centre and a moment on the wheel (tyre or wheel load);
#   steered corners add udd, su, ud2 (rack acceleration, travel speed x rack speed, rack speed
#   squared), p_ud (spin x rack speed), w_ud.* (angular velocity x rack speed);
#   f:<name>: force of a spring or damper, positive pushing apart.
BASE_TERMS = (("sdd", "sd2", "p_sd", "pd", "p2")
              + tuple(f"f.{c}" for c in AXES) + tuple(f"al.{c}" for c in AXES)
              + tuple(f"ww.{c}" for c in PAIRS) + tuple(f"w_sd.{c}" for c in AXES)
              + tuple(f"w_p.{c}" for c in AXES)
              + ("W.fx", "W.fy", "W.fz", "W.mx", "W.my", "W.mz"))
RACK_TERMS = ("udd", "su", "ud2", "p_ud") + tuple(f"w_ud.{c}" for c in AXES)
RACK_BODY = "steering_rack"
ASSEMBLY_TOL = 1e-9  # m
NEWTON_TOL = 1e-13


class AssemblyError(ModelError):
    """The mechanism cannot be assembled at the asked travel (beyond its reach, or locked)."""


def rotation(theta):
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(theta))
    if angle < 1e-300:
        return np.eye(3)
    k = skew(theta / angle)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


@dataclass
class Element:
    """A two-point force element (spring or damper) in body indices and local vectors."""

    name: str
    a: int
    ua: np.ndarray
    b: int
    ub: np.ndarray


class Mechanism:
    """The constraint equations of one model, and their exact analysis at (travel, rack)."""

    def __init__(self, model):
        self.model = model
        self.steering = model.steering
        self.body_names = list(model.bodies) + ([RACK_BODY] if self.steering else [])
        self.n = len(self.body_names)
        self.index = {name: i for i, name in enumerate(self.body_names)}
        self.index[CHASSIS] = -1
        self.rack = self.index.get(RACK_BODY)
        zero3 = np.zeros((3, 3))
        rack_end = model.point(model.joints[self.steering.joint].other_point) if self.steering else None
        self.com = np.array([model.bodies[b].com for b in model.bodies] + ([rack_end] if self.steering else []))
        # The rack is massless: the steering gear's drive and guide carry whatever the tie rod pulls.
        self.mass = np.array([model.bodies[b].mass for b in model.bodies] + ([0.0] if self.steering else []))
        self.inertia0 = np.array([model.bodies[b].inertia_chassis() for b in model.bodies]
                                 + ([zero3] if self.steering else []))
        self.axes = np.array([model.bodies[b].axes for b in model.bodies] + ([np.eye(3)] if self.steering else []))
        self.primitives, self.joint_slices = [], {}
        for joint in model.joints.values():
            start = sum(p.size for p in self.primitives)
            self.primitives += self._primitives(joint)
            self.joint_slices[joint.name] = slice(start, sum(p.size for p in self.primitives))
        self.rack_driver = None
        if self.steering:  # the rack slides along its axis, without turning (5 equations)
            start = sum(p.size for p in self.primitives)
            axis = np.array(self.steering.axis, float)
            e = np.eye(3)
            self.primitives += [Perpendicular(self.rack, e[i], -1, e[(i + 1) % 3]) for i in range(3)]
            self.primitives.append(OnLine(self.rack, np.zeros(3), -1, rack_end, axis))
            self.joint_slices[RACK_BODY] = slice(start, sum(p.size for p in self.primitives))
            self.rack_axis = axis
            self.rack_driver = Slide(self.rack, np.zeros(3), axis, float(rack_end @ axis))
        self.m = sum(p.size for p in self.primitives)
        bearing = model.wheel_joint
        self.wheel = self.index[bearing.body]
        self.spin_axis0 = np.array(bearing.axis)
        self.wheel_centre0 = model.point(bearing.point)
        self.driver = Height(self.wheel, self.local(self.wheel, self.wheel_centre0), self.wheel_centre0[2])
        self.drivers = ([self.rack_driver] if self.steering else []) + [self.driver]
        self.elements = [self._element(e) for e in list(model.springs.values()) + list(model.dampers.values())]
        self.basis = (BASE_TERMS + (RACK_TERMS if self.steering else ())
                      + tuple(f"f:{e.name}" for e in self.elements))

    # -- set-up -----------------------------------------------------------------------------

    def local(self, body, point):
        """Vector from a body's mass centre to a point, in its design frame (= chassis axes)."""
        return np.asarray(point, float) - (self.com[body] if body >= 0 else 0.0)

    def _primitives(self, joint):
        a, b = self.index[joint.body], self.index[joint.other]
        p = self.model.point(joint.point)
        ua, ub = self.local(a, p), self.local(b, p)
        if joint.type == "link":
            q = self.model.point(joint.other_point)
            length = joint.length if joint.length is not None else float(np.linalg.norm(q - p))
            if self.steering and joint.name == self.steering.joint:
                b = self.index[RACK_BODY]  # the chassis end rides on the rack
            return [Distance(a, ua, b, self.local(b, q), length)]
        if joint.type == "inline":
            return [OnLine(a, ua, b, ub, np.array(joint.axis))]
        prims = [Coincident(a, ua, b, ub)]
        if joint.type == "revolute":
            axis = np.array(joint.axis)
            prims += [Perpendicular(a, axis, b, n) for n in perpendiculars(axis)]
        elif joint.type == "universal":
            prims.append(Perpendicular(a, np.array(joint.axis), b, np.array(joint.other_axis)))
        elif joint.type in ("fixed", "wheel_bearing"):
            e = np.eye(3)
            prims += [Perpendicular(a, e[i], b, e[(i + 1) % 3]) for i in range(3)]
        assert sum(x.size for x in prims) == JOINT_TYPES[joint.type][0]
        return prims

    def _element(self, e):
        a, b = self.index[e.body], self.index[e.other]
        return Element(e.name, a, self.local(a, self.model.point(e.point)),
                       b, self.local(b, self.model.point(e.other_point)))

    def primitives_of(self, joint_name):
        """The constraint primitives of one joint, in the order of its multiplier rows."""
        sl = self.joint_slices[joint_name]
        row, found = 0, []
        for prim in self.primitives:
            if sl.start <= row < sl.stop:
                found.append(prim)
            row += prim.size
        return found

    @property
    def rack_range(self):
        return tuple(self.steering.travel) if self.steering else (0.0, 0.0)

    # -- equations --------------------------------------------------------------------------

    def design_pose(self):
        return Pose(self.com.copy(), np.repeat(np.eye(3)[None], self.n, axis=0))

    def residual(self, pose, with_driver=True):
        prims = self.primitives + (self.drivers if with_driver else [])
        return np.concatenate([p.phi(pose) for p in prims])

    def jacobian(self, pose, with_driver=True):
        """Constraint Jacobian over the moving bodies' (dr, dtheta), chassis columns dropped."""
        prims = self.primitives + (self.drivers if with_driver else [])
        rows = []
        for prim in prims:
            row = np.zeros((prim.size, 6 * self.n))
            for body, block in prim.jac(pose):
                if body >= 0:
                    row[:, 6 * body:6 * body + 6] += block
            rows.append(row)
        return np.vstack(rows)

    def gamma(self, pose):
        return np.concatenate([p.gamma(pose) for p in self.primitives + self.drivers])

    # -- analysis ---------------------------------------------------------------------------

    def solve(self, s, guess=None, u=0.0):
        """Positions at travel `s` (and rack `u`) by Newton's method from `guess` (default: design)."""
        pose = guess if guess is not None else self.design_pose()
        r, R = pose.r[:-1].copy(), pose.R[:-1].copy()
        self.driver.target = self.driver.z0 + s
        if self.rack_driver is not None:
            self.rack_driver.target = self.rack_driver.x0 + u
        for _ in range(40):
            p = Pose(r, R)
            phi = self.residual(p)
            if np.abs(phi).max() < NEWTON_TOL:
                return p
            jac = self.jacobian(p)
            try:
                step = np.linalg.solve(jac, -phi)
            except np.linalg.LinAlgError:
                break
            if not np.all(np.isfinite(step)) or np.abs(step).max() > 1.0:
                break
            step = step.reshape(self.n, 6)
            r = r + step[:, :3]
            R = np.array([rotation(step[i, 3:]) @ R[i] for i in range(self.n)])
        at = f"travel {s:+.6g} m" + (f", rack {u:+.6g} m" if self.steering else "")
        reach = f"reach of [travel] is {self.model.travel[0]:+.4g} .. {self.model.travel[1]:+.4g} m"
        if self.steering:
            reach += f", of [steering] {self.rack_range[0]:+.4g} .. {self.rack_range[1]:+.4g} m"
        raise AssemblyError(f"{self.model.source_file}: {at}: the mechanism cannot be assembled "
                            f"there ({reach})")

    def velocities(self, pose):
        """Velocity coefficients: (v, w) of every body per unit travel speed, and per unit rack
        speed (zeros on a corner without steering)."""
        jac = self.jacobian(pose)
        cond = np.linalg.cond(jac)
        if not cond < 1e10:
            raise AssemblyError(f"{self.model.source_file}: the mechanism is singular at this "
                                f"position (constraint Jacobian condition number {cond:.3g})")
        rhs = np.zeros((6 * self.n, 2))
        rhs[-1, 0] = 1.0
        if self.steering:
            rhs[-2, 1] = 1.0
        x = np.linalg.solve(jac, rhs)
        xs, xu = x[:, 0].reshape(self.n, 6), x[:, 1].reshape(self.n, 6)
        return jac, xs[:, :3], xs[:, 3:], xu[:, :3], xu[:, 3:]

    def analyse(self, s, guess=None, u=0.0):
        """Everything at travel `s` and rack `u`: a `Station` with kinematics and reactions."""
        pose = self.solve(s, guess, u)
        jac, jv, jw, jvu, jwu = self.velocities(pose)

        def quadratic(v, w):  # accelerations that velocities (v, w) cause, all second derivatives 0
            return np.linalg.solve(jac, self.gamma(Pose(pose.r[:-1], pose.R[:-1], v, w))).reshape(self.n, 6)

        kss = quadratic(jv, jw)
        if self.steering:
            kuu = quadratic(jvu, jwu)
            ksu = quadratic(jv + jvu, jw + jwu) - kss - kuu  # gamma is a quadratic form
        else:
            kuu = ksu = np.zeros((self.n, 6))
        moving = Pose(pose.r[:-1], pose.R[:-1], jv, jw)
        return Station(self, s, u, moving, jac, (jv, jw, kss), (jvu, jwu, kuu, ksu))


class Station:
    """The exact analysis at one (travel, rack) point: kinematics, load basis and reactions."""

    def __init__(self, mech, s, u, pose, jac, travel_terms, rack_terms):
        self.mech, self.s, self.u, self.pose, self.jac = mech, s, u, pose, jac
        self.jv, self.jw, kss = travel_terms
        self.kv, self.kw = kss[:, :3], kss[:, 3:]
        self.jvu, self.jwu, kuu, ksu = rack_terms
        self.kvuu, self.kwuu, self.kvsu, self.kwsu = kuu[:, :3], kuu[:, 3:], ksu[:, :3], ksu[:, 3:]
        n = mech.n
        R = pose.R[:-1]
        self.inertia = np.einsum("nij,njk,nlk->nil", R, mech.inertia0, R)
        self.spin_axis = R[mech.wheel] @ mech.spin_axis0
        self.wheel_centre = pose.r[mech.wheel] + R[mech.wheel] @ mech.driver.ua
        arm = self.wheel_centre - pose.r[mech.wheel]
        self.wheel_centre_rate = self.jv[mech.wheel] + cross(self.jw[mech.wheel], arm)
        self.wheel_centre_rate_u = self.jvu[mech.wheel] + cross(self.jwu[mech.wheel], arm)
        self.D = {term: np.zeros((n, 6)) for term in mech.basis}
        self.chassis_direct = {term: np.zeros(6) for term in mech.basis}
        self._fill_basis()
        self.Dmat = np.array([self.D[t].ravel() for t in mech.basis]).T  # (6n, nbasis)
        self.eom = self.jv_flat() @ self.Dmat  # generalised force coefficients, one per term
        self.lam = np.linalg.solve(jac.T, self.Dmat)  # multipliers (m + drivers, nbasis)

    def jv_flat(self):
        return np.hstack([self.jv, self.jw]).reshape(-1)

    def _fill_basis(self):
        mech, D, e3 = self.mech, self.D, np.eye(3)
        steered = mech.steering is not None
        for i in range(mech.n):
            m, inertia, r = mech.mass[i], self.inertia[i], self.pose.r[i]
            jv, jw, jvu, jwu = self.jv[i], self.jw[i], self.jvu[i], self.jwu[i]
            D["sdd"][i] = np.hstack([m * jv, inertia @ jw])
            D["sd2"][i] = np.hstack([m * self.kv[i], inertia @ self.kw[i] + cross(jw, inertia @ jw)])
            if steered:
                D["udd"][i] = np.hstack([m * jvu, inertia @ jwu])
                D["ud2"][i] = np.hstack([m * self.kvuu[i], inertia @ self.kwuu[i] + cross(jwu, inertia @ jwu)])
                D["su"][i] = np.hstack([m * self.kvsu[i], inertia @ self.kwsu[i] + cross(jw, inertia @ jwu)
                                        + cross(jwu, inertia @ jw)])
            for k, c in enumerate(AXES):
                ek = e3[k]
                D[f"f.{c}"][i, :3] = m * ek
                D[f"al.{c}"][i] = np.hstack([m * cross(ek, r), inertia @ ek])
                D[f"w_sd.{c}"][i] = self._coriolis(m, inertia, ek, jv, jw)
                if steered:
                    D[f"w_ud.{c}"][i] = self._coriolis(m, inertia, ek, jvu, jwu)
            for pair in PAIRS:
                j, k = AXES.index(pair[0]), AXES.index(pair[1])
                ej, ek = e3[j], e3[k]
                if j == k:
                    force, moment = cross(ej, cross(ej, r)), cross(ej, inertia @ ej)
                else:
                    force = cross(ej, cross(ek, r)) + cross(ek, cross(ej, r))
                    moment = cross(ej, inertia @ ek) + cross(ek, inertia @ ej)
                D[f"ww.{pair}"][i] = np.hstack([m * force, moment])
        i, e, inertia = mech.wheel, self.spin_axis, self.inertia[mech.wheel]
        jw, jwu = self.jw[i], self.jwu[i]
        D["p_sd"][i, 3:] = inertia @ cross(jw, e) + cross(jw, inertia @ e) + cross(e, inertia @ jw)
        if steered:
            D["p_ud"][i, 3:] = inertia @ cross(jwu, e) + cross(jwu, inertia @ e) + cross(e, inertia @ jwu)
        D["pd"][i, 3:] = inertia @ e
        D["p2"][i, 3:] = cross(e, inertia @ e)
        for k, c in enumerate(AXES):
            ek = e3[k]
            D[f"w_p.{c}"][i, 3:] = cross(ek, inertia @ e) + cross(e, inertia @ ek) + inertia @ cross(ek, e)
        arm = self.wheel_centre - self.pose.r[i]  # the wheel load acts at the wheel centre
        for k, c in enumerate(AXES):
            ek = e3[k]
            D[f"W.f{c}"][i] = -np.hstack([ek, cross(arm, ek)])
            D[f"W.m{c}"][i, 3:] = -ek
        for el in mech.elements:
            pa, pb, n = self.element_geometry(el)[:3]
            term = f"f:{el.name}"
            D[term][el.a] = -np.hstack([n, cross(pa - self.pose.r[el.a], n)])
            if el.b >= 0:
                D[term][el.b] = np.hstack([n, cross(pb - self.pose.r[el.b], n)])
            else:  # the element pushes the chassis with -f n at pb, moment about the origin
                self.chassis_direct[term] = np.hstack([-n, cross(pb, -n)])

    @staticmethod
    def _coriolis(m, inertia, ek, jv, jw):
        """Residual per unit (chassis angular velocity component k) x (coordinate speed):
        2 m w x v, and w x I w_rel + w_rel x I w + I (w x w_rel) (transport of w_rel)."""
        return np.hstack([2.0 * m * cross(ek, jv),
                          cross(ek, inertia @ jw) + cross(jw, inertia @ ek) + inertia @ cross(ek, jw)])

    def element_geometry(self, el):
        """End points, unit vector (b -> a), length, d(length)/ds and d(length)/du of a force element."""
        p = self.pose
        pa = p.r[el.a] + p.R[el.a] @ el.ua
        pb = (p.r[el.b] + p.R[el.b] @ el.ub) if el.b >= 0 else el.ub
        d = pa - pb
        length = float(np.linalg.norm(d))
        n = d / length

        def rate(jv, jw):
            va = jv[el.a] + cross(jw[el.a], pa - p.r[el.a])
            vb = (jv[el.b] + cross(jw[el.b], pb - p.r[el.b])) if el.b >= 0 else 0.0
            return float(n @ (va - vb))

        return pa, pb, n, length, rate(self.jv, self.jw), rate(self.jvu, self.jwu)

    # -- reactions --------------------------------------------------------------------------

    def joint_maps(self, joint_name):
        """Linear maps from the multipliers to the joint's force and moment on its body.

        Returns (WF, WM, WFc, WMc): force and moment at the joint point on `body`, chassis
        axes; and, when `other` is the chassis, the force and the moment about the chassis
        origin that the joint applies to the chassis (zeros otherwise). Each is (3, rows).
        The rack's guide (name RACK_BODY) is reported on the rack body, at the rack end.
        """
        mech, p = self.mech, self.pose
        rows = self.lam.shape[0]
        if joint_name == RACK_BODY:
            a, point_name = mech.rack, None
        else:
            joint = mech.model.joints[joint_name]
            a, point_name = mech.index[joint.body], joint.point
        sl = mech.joint_slices[joint_name]
        WF, WM = np.zeros((3, rows)), np.zeros((3, rows))
        WFc, WMc = np.zeros((3, rows)), np.zeros((3, rows))
        row = sl.start
        for prim in mech.primitives_of(joint_name):
            cols = slice(row, row + prim.size)
            for body, block in prim.jac(p):
                if body == a:
                    WF[:, cols] += block[:, :3].T
                    WM[:, cols] += block[:, 3:].T
                elif body == -1:
                    WFc[:, cols] += block[:, :3].T
                    WMc[:, cols] += block[:, 3:].T
            row += prim.size
        local = mech.local(a, mech.model.point(point_name)) if point_name else np.zeros(3)
        point = p.r[a] + p.R[a] @ local
        WM = WM - skew(point - p.r[a]) @ WF  # moment about the joint point, not the mass centre
        return WF, WM, WFc, WMc

    def rack_drive_maps(self):
        """(force on the chassis, moment about the origin) of the rack drive, per multiplier:
        the steering gear pushes the rack along the axis and the chassis the other way."""
        mech, rows = self.mech, self.lam.shape[0]
        WFc, WMc = np.zeros((3, rows)), np.zeros((3, rows))
        if mech.steering:
            row = mech.m
            end = self.pose.r[mech.rack]
            WFc[:, row] = -mech.rack_axis
            WMc[:, row] = cross(end, -mech.rack_axis)
        return WFc, WMc

    def body_frame(self, body_name):
        """Matrix taking chassis-axes components to the body frame's (model `axes`) components."""
        i = self.mech.index[body_name]
        return self.mech.axes[i] @ self.pose.R[i].T


def check_mechanism(model):
    """The rules that need the equations: assembly, degrees of freedom, reach of the travel."""
    mech = Mechanism(model)
    path = model.source_file
    design = mech.design_pose()
    error = np.abs(mech.residual(design, with_driver=False)).max() if mech.m else 0.0
    if error > ASSEMBLY_TOL:  # a link length that differs from its points: try to assemble
        try:
            design = mech.solve(0.0)
        except AssemblyError:
            worst = _worst_joint(mech, mech.design_pose())
            raise ModelError(f"{where(path, f'joints.{worst}')}: the mechanism cannot be assembled at "
                             f"its design position (travel 0): constraint error {error:.3g} m at the "
                             f"hardpoints, and no nearby position closes it") from None
    jac = mech.jacobian(design, with_driver=False)
    rank = int(np.linalg.matrix_rank(jac, tol=1e-9))
    dof = 6 * mech.n - rank
    if rank < mech.m:
        raise ModelError(f"{where(path, 'joints')}: {mech.m - rank} redundant constraint(s) "
                         f"({mech.m} equations, rank {rank}): replace a second pivot's spherical or "
                         "revolute joint by an 'inline' joint")
    free = 2 if mech.steering else 1
    if dof != free:
        raise ModelError(f"{where(path, 'joints')}: the mechanism has {dof} degrees of freedom "
                         f"({6 * mech.n} body coordinates, {rank} independent constraints, spin "
                         f"driven); a corner must have exactly {free} (wheel travel"
                         + (" and the steering rack)" if mech.steering else ")"))
    full = mech.jacobian(design)
    if np.linalg.matrix_rank(full, tol=1e-9) != 6 * mech.n:
        key = "travel" if not mech.steering else "steering"
        raise ModelError(f"{where(path, key)}: wheel-centre height" + (" and the rack do" if mech.steering else " does")
                         + " not move the mechanism's free coordinates independently")
    racks = np.linspace(0.0, 1.0, 5)
    for u_end in (mech.rack_range if mech.steering else (0.0,)):
        start = None
        for u in u_end * racks:  # continuation in rack at design travel, then in travel
            try:
                start = mech.solve(0.0, start, u)
            except AssemblyError:
                raise ModelError(f"{where(path, 'steering')}: the mechanism cannot reach rack "
                                 f"{u:+.4g} m at design travel within [steering] "
                                 f"{mech.rack_range[0]:+.4g} .. {mech.rack_range[1]:+.4g} m") from None
            for end in model.travel:
                guess = start
                for s in np.linspace(0.0, end, 9)[1:]:
                    try:
                        guess = mech.solve(s, guess, u)
                        mech.velocities(guess)
                    except AssemblyError:
                        at = f" at rack {u:+.4g} m" if mech.steering else ""
                        raise ModelError(f"{where(path, 'travel')}: the mechanism cannot reach travel "
                                         f"{s:+.4g} m{at} within [travel] {model.travel[0]:+.4g} .. "
                                         f"{model.travel[1]:+.4g} m") from None
            if not mech.steering:
                break
    return mech


def _worst_joint(mech, pose):
    worst, best = None, -1.0
    for name in mech.joint_slices:
        err = np.abs(np.concatenate([p.phi(pose) for p in mech.primitives_of(name)])).max()
        if err > best:
            worst, best = name, err
    return worst
