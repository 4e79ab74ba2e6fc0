"""The closed-loop mechanism of a corner: assembly, kinematics and Newton-Euler reactions.

Every moving body has six absolute coordinates; joints are constraint primitives
(`suspension.constraints`); one driver fixes the wheel-centre height to the travel `s`. At a
travel value the module solves the positions (Newton), the velocity coefficients J (body
velocities per unit ds/dt), the quadratic acceleration terms K (accelerations per unit
(ds/dt)^2), and, for each term of the load basis `BASIS`, the Newton-Euler residual of every
body and the joint multipliers that balance it. Everything the dynamics needs is linear in the
basis with coefficients that depend on `s` alone, which is what `suspension.tables` tabulates.

This is the exact, slow evaluation: numpy on small matrices, used to build tables and to check
them. It knows nothing of time integration or of FMI.
"""

from dataclasses import dataclass

import numpy as np

from .constraints import Coincident, Distance, Height, OnLine, Perpendicular, Pose, perpendiculars, skew
from .model import CHASSIS, JOINT_TYPES, ModelError
from .quantities import where

EZ = np.array([0.0, 0.0, 1.0])
# Load basis: the Newton-Euler residuals are linear in these. sdd, sd2: travel acceleration and
# speed squared; p: wheel spin, pd: its rate; g: gravity plus chassis heave acceleration;
# Fz, Fx, Fy: tyre forces at the contact point; rhoFx, rhoFy: those forces times the loaded
# radius (their moment arm); f:<name>: force of a spring or damper, positive pushing apart.
BASE_TERMS = ("sdd", "sd2", "p_sd", "pd", "p2", "g", "Fz", "Fx", "rhoFx", "Fy", "rhoFy")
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
    """The constraint equations of one model, and their exact analysis at a travel value."""

    def __init__(self, model):
        self.model = model
        self.body_names = list(model.bodies)
        self.n = len(self.body_names)
        self.index = {name: i for i, name in enumerate(self.body_names)}
        self.index[CHASSIS] = -1
        self.com = np.array([model.bodies[b].com for b in self.body_names])
        self.mass = np.array([model.bodies[b].mass for b in self.body_names])
        self.inertia0 = np.array([model.bodies[b].inertia_chassis() for b in self.body_names])
        self.axes = np.array([model.bodies[b].axes for b in self.body_names])
        self.primitives, self.joint_slices = [], {}
        for joint in model.joints.values():
            start = sum(p.size for p in self.primitives)
            self.primitives += self._primitives(joint)
            self.joint_slices[joint.name] = slice(start, sum(p.size for p in self.primitives))
        self.m = sum(p.size for p in self.primitives)
        bearing = model.wheel_joint
        self.wheel = self.index[bearing.body]
        self.spin_axis0 = np.array(bearing.axis)
        self.wheel_centre0 = model.point(bearing.point)
        self.driver = Height(self.wheel, self.local(self.wheel, self.wheel_centre0), self.wheel_centre0[2])
        self.elements = [self._element(e) for e in list(model.springs.values()) + list(model.dampers.values())]
        self.basis = BASE_TERMS + tuple(f"f:{e.name}" for e in self.elements)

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

    # -- equations --------------------------------------------------------------------------

    def design_pose(self):
        return Pose(self.com.copy(), np.repeat(np.eye(3)[None], self.n, axis=0))

    def residual(self, pose, with_driver=True):
        prims = self.primitives + ([self.driver] if with_driver else [])
        return np.concatenate([p.phi(pose) for p in prims])

    def jacobian(self, pose, with_driver=True):
        """Constraint Jacobian over the moving bodies' (dr, dtheta), chassis columns dropped."""
        prims = self.primitives + ([self.driver] if with_driver else [])
        rows = []
        for prim in prims:
            row = np.zeros((prim.size, 6 * self.n))
            for body, block in prim.jac(pose):
                if body >= 0:
                    row[:, 6 * body:6 * body + 6] += block
            rows.append(row)
        return np.vstack(rows)

    def gamma(self, pose):
        return np.concatenate([p.gamma(pose) for p in self.primitives + [self.driver]])

    # -- analysis ---------------------------------------------------------------------------

    def solve(self, s, guess=None):
        """Positions at travel `s` by Newton's method from `guess` (default: design)."""
        pose = guess if guess is not None else self.design_pose()
        r, R = pose.r[:-1].copy(), pose.R[:-1].copy()
        self.driver.target = self.driver.z0 + s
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
        raise AssemblyError(f"{self.model.source_file}: travel {s:+.6g} m: the mechanism cannot be "
                            f"assembled there (reach of [travel] is {self.model.travel[0]:+.4g} .. "
                            f"{self.model.travel[1]:+.4g} m)")

    def velocities(self, pose):
        """Velocity coefficients J: (v, w) of every body per unit travel speed."""
        jac = self.jacobian(pose)
        cond = np.linalg.cond(jac)
        if not cond < 1e10:
            raise AssemblyError(f"{self.model.source_file}: the mechanism is singular at this "
                                f"position (constraint Jacobian condition number {cond:.3g})")
        rhs = np.zeros(6 * self.n)
        rhs[-1] = 1.0
        x = np.linalg.solve(jac, rhs).reshape(self.n, 6)
        return jac, x[:, :3], x[:, 3:]

    def analyse(self, s, guess=None):
        """Everything at travel `s`: a `Station` with kinematics and load-basis reactions."""
        pose = self.solve(s, guess)
        jac, jv, jw = self.velocities(pose)
        moving = Pose(pose.r[:-1], pose.R[:-1], jv, jw)
        rhs = self.gamma(moving)  # accelerations per (ds/dt)^2, s'' = 0
        k = np.linalg.solve(jac, rhs).reshape(self.n, 6)
        return Station(self, s, moving, jac, jv, jw, k[:, :3], k[:, 3:])


class Station:
    """The exact analysis at one travel value: kinematics, load basis and reactions."""

    def __init__(self, mech, s, pose, jac, jv, jw, kv, kw):
        self.mech, self.s, self.pose = mech, s, pose
        self.jac, self.jv, self.jw, self.kv, self.kw = jac, jv, jw, kv, kw
        n = mech.n
        R = pose.R[:-1]
        self.inertia = np.einsum("nij,njk,nlk->nil", R, mech.inertia0, R)
        self.spin_axis = R[mech.wheel] @ mech.spin_axis0
        self.wheel_centre = pose.r[mech.wheel] + R[mech.wheel] @ mech.driver.ua
        self.D = {term: np.zeros((n, 6)) for term in mech.basis}
        self.chassis_direct = {term: np.zeros(6) for term in mech.basis}
        self._fill_basis()
        self.Dmat = np.array([self.D[t].ravel() for t in mech.basis]).T  # (6n, nbasis)
        self.eom = self.jv_flat() @ self.Dmat  # generalised force coefficients, one per term
        self.lam = np.linalg.solve(jac.T, self.Dmat)  # multipliers (m+1, nbasis)

    def jv_flat(self):
        return np.hstack([self.jv, self.jw]).reshape(-1)

    def _fill_basis(self):
        mech, D = self.mech, self.D
        for i in range(mech.n):
            m, inertia, jw = mech.mass[i], self.inertia[i], self.jw[i]
            D["sdd"][i] = np.hstack([m * self.jv[i], inertia @ jw])
            D["sd2"][i] = np.hstack([m * self.kv[i], inertia @ self.kw[i] + np.cross(jw, inertia @ jw)])
            D["g"][i, :3] = m * EZ
        i, e, inertia, jw = mech.wheel, self.spin_axis, self.inertia[mech.wheel], self.jw[mech.wheel]
        D["p_sd"][i, 3:] = inertia @ np.cross(jw, e) + np.cross(jw, inertia @ e) + np.cross(e, inertia @ jw)
        D["pd"][i, 3:] = inertia @ e
        D["p2"][i, 3:] = np.cross(e, inertia @ e)
        arm = self.wheel_centre - self.pose.r[i]  # contact point = wheel centre - rho * ez
        for axis, name in ((np.eye(3)[2], "Fz"), (np.eye(3)[0], "Fx"), (np.eye(3)[1], "Fy")):
            D[name][i] = -np.hstack([axis, np.cross(arm, axis)])
            if name != "Fz":
                D[f"rho{name}"][i] = -np.hstack([np.zeros(3), np.cross(-EZ, axis)])
        for el in mech.elements:
            pa, pb, n = self.element_geometry(el)[:3]
            term = f"f:{el.name}"
            D[term][el.a] = -np.hstack([n, np.cross(pa - self.pose.r[el.a], n)])
            if el.b >= 0:
                D[term][el.b] = np.hstack([n, np.cross(pb - self.pose.r[el.b], n)])
            else:  # the element pushes the chassis with -f n at pb, moment about the origin
                self.chassis_direct[term] = np.hstack([-n, np.cross(pb, -n)])

    def element_geometry(self, el):
        """End points, unit vector (b -> a), length, and d(length)/ds of a force element."""
        p = self.pose
        pa = p.r[el.a] + p.R[el.a] @ el.ua
        pb = (p.r[el.b] + p.R[el.b] @ el.ub) if el.b >= 0 else el.ub
        d = pa - pb
        length = float(np.linalg.norm(d))
        n = d / length
        va = self.jv[el.a] + np.cross(self.jw[el.a], pa - p.r[el.a])
        vb = (self.jv[el.b] + np.cross(self.jw[el.b], pb - p.r[el.b])) if el.b >= 0 else 0.0
        return pa, pb, n, length, float(n @ (va - vb))

    # -- reactions --------------------------------------------------------------------------

    def joint_maps(self, joint_name):
        """Linear maps from the multipliers to the joint's force and moment on its body.

        Returns (WF, WM, WFc, WMc): force and moment at the joint point on `body`, chassis
        axes; and, when `other` is the chassis, the force and the moment about the chassis
        origin that the joint applies to the chassis (zeros otherwise). Each is (3, m + 1).
        """
        mech, p = self.mech, self.pose
        joint = mech.model.joints[joint_name]
        sl = mech.joint_slices[joint_name]
        a = mech.index[joint.body]
        WF, WM = np.zeros((3, mech.m + 1)), np.zeros((3, mech.m + 1))
        WFc, WMc = np.zeros((3, mech.m + 1)), np.zeros((3, mech.m + 1))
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
        point = p.r[a] + p.R[a] @ mech.local(a, mech.model.point(joint.point))
        WM = WM - skew(point - p.r[a]) @ WF  # moment about the joint point, not the mass centre
        return WF, WM, WFc, WMc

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
    if dof != 1:
        raise ModelError(f"{where(path, 'joints')}: the mechanism has {dof} degrees of freedom "
                         f"({6 * mech.n} body coordinates, {rank} independent constraints, spin "
                         "driven); a corner must have exactly 1 (wheel travel)")
    full = mech.jacobian(design)
    if np.linalg.matrix_rank(full, tol=1e-9) != 6 * mech.n:
        raise ModelError(f"{where(path, 'travel')}: wheel-centre height does not move the "
                         "mechanism's free coordinate: travel cannot drive it")
    for end in model.travel:  # reach: continuation out to both limits
        guess = None
        for s in np.linspace(0.0, end, 9)[1:]:
            try:
                guess = mech.solve(s, guess)
                mech.velocities(guess)
            except AssemblyError:
                raise ModelError(f"{where(path, 'travel')}: the mechanism cannot reach travel "
                                 f"{s:+.4g} m within [travel] {model.travel[0]:+.4g} .. "
                                 f"{model.travel[1]:+.4g} m") from None
    return mech


def _worst_joint(mech, pose):
    worst, best = None, -1.0
    for name in mech.joint_slices:
        err = np.abs(np.concatenate([p.phi(pose) for p in mech.primitives_of(name)])).max()
        if err > best:
            worst, best = name, err
    return worst
