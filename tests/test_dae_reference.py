"""The reduced, tabulated corner against the textbook formulation it replaces.

Reference: every body in absolute coordinates (mass-centre position, rotation matrix, velocity,
angular velocity), the Newton-Euler equations of each body written out here, the joints as
constraints with Lagrange multipliers, solved at the acceleration level,

    [ M   C^T ] [  a  ]   [ F - w x I w ]
    [ C   0   ] [ lam ] = [ gamma       ]

and integrated by scipy's DOP853 at rtol 1e-10 (Baumgarte terms keep the constraints closed).
No travel coordinate, no load basis, no tables, no reduction: only the constraint primitives are
shared (their Jacobians are checked against finite differences below). The joint reactions come
straight from the multipliers. Wheel spin is zero here (the spinning wheel has its own checks in
test_book.py and test_invariance.py).
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import corner, model
from suspension.constraints import Pose
from suspension.forces import DamperLaw, SpringLaw, tyre_force
from suspension.mechanism import Mechanism, rotation

H = 1e-3
DURATION = 0.3
EZ = np.array([0.0, 0.0, 1.0])


def bump(t):
    phase = np.clip((t - 0.05) / 0.08, 0.0, 1.0)
    return 0.05 * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))


class Reference:
    """The corner as a constrained multibody system in absolute coordinates."""

    def __init__(self, m, ground_z):
        self.m, self.mech = m, Mechanism(m)
        self.n = self.mech.n
        self.springs = [SpringLaw(s) for s in m.springs.values()]
        self.dampers = [DamperLaw(d) for d in m.dampers.values()]
        self.ground_z = ground_z
        self.wheel = self.mech.wheel
        self.u_wc = self.mech.driver.ua

    def unpack(self, y):
        n = self.n
        r = y[:3 * n].reshape(n, 3)
        R = y[3 * n:12 * n].reshape(n, 3, 3)
        v = y[12 * n:15 * n].reshape(n, 3)
        w = y[15 * n:18 * n].reshape(n, 3)
        return r, R, v, w

    def applied(self, pose, road, road_rate):
        """Forces and moments about the mass centres (chassis axes) of gravity, springs,
        dampers and the tyre, from the body states alone."""
        n, mech = self.n, self.mech
        f = np.zeros((n, 6))
        f[:, 2] -= mech.mass * self.m.gravity
        for el, law, kind in [(e, l, "spring") for e, l in zip(mech.elements, self.springs)] + \
                [(e, l, "damper") for e, l in zip(mech.elements[len(self.springs):], self.dampers)]:
            pa = pose.r[el.a] + pose.R[el.a] @ el.ua
            va = pose.v[el.a] + np.cross(pose.w[el.a], pa - pose.r[el.a])
            if el.b >= 0:
                pb = pose.r[el.b] + pose.R[el.b] @ el.ub
                vb = pose.v[el.b] + np.cross(pose.w[el.b], pb - pose.r[el.b])
            else:
                pb, vb = el.ub, np.zeros(3)
            d = pa - pb
            length = np.linalg.norm(d)
            unit = d / length
            force = law(length) if kind == "spring" else law(unit @ (va - vb))
            f[el.a, :3] += force * unit
            f[el.a, 3:] += np.cross(pa - pose.r[el.a], force * unit)
            if el.b >= 0:
                f[el.b, :3] -= force * unit
                f[el.b, 3:] -= np.cross(pb - pose.r[el.b], force * unit)
        i = self.wheel
        centre = pose.r[i] + pose.R[i] @ self.u_wc
        centre_v = pose.v[i] + np.cross(pose.w[i], centre - pose.r[i])
        tyre = self.m.tyre
        pen = self.ground_z + road - (centre[2] - tyre.radius)
        fz = tyre_force(tyre.stiffness, tyre.damping, pen, road_rate - centre_v[2])
        contact = np.array([centre[0], centre[1], centre[2] - (tyre.radius - pen)])
        f[i, :3] += fz * EZ
        f[i, 3:] += np.cross(contact - pose.r[i], fz * EZ)
        return f

    def accelerations(self, y, road, road_rate):
        n, mech = self.n, self.mech
        r, R, v, w = self.unpack(y)
        pose = Pose(r, R, v, w)
        jac = mech.jacobian(pose, with_driver=False)  # (m, 6n): no travel driver here
        gamma = np.concatenate([p.gamma(pose) for p in mech.primitives])
        # Baumgarte: the constraint error and its rate decay instead of drifting.
        phi = mech.residual(pose, with_driver=False)
        rate = jac @ np.hstack([v, w]).reshape(-1)
        gamma = gamma - 2.0 * 50.0 * rate - 50.0 ** 2 * phi
        mass = np.zeros((6 * n, 6 * n))
        rhs = np.zeros(6 * n)
        forces = self.applied(pose, road, road_rate)
        for i in range(n):
            inertia = R[i] @ mech.inertia0[i] @ R[i].T
            mass[6 * i:6 * i + 3, 6 * i:6 * i + 3] = mech.mass[i] * np.eye(3)
            mass[6 * i + 3:6 * i + 6, 6 * i + 3:6 * i + 6] = inertia
            rhs[6 * i:6 * i + 3] = forces[i, :3]
            rhs[6 * i + 3:6 * i + 6] = forces[i, 3:] - np.cross(w[i], inertia @ w[i])
        m_rows = jac.shape[0]
        system = np.block([[mass, -jac.T], [jac, np.zeros((m_rows, m_rows))]])
        solution = np.linalg.solve(system, np.concatenate([rhs, gamma]))
        acc = solution[:6 * n].reshape(n, 6)
        return pose, acc, solution[6 * n:]

    def derivative(self, t, y, road, road_rate):
        n = self.n
        _, acc, _ = self.accelerations(y, road(t), road_rate)
        r, R, v, w = self.unpack(y)
        dR = np.array([np.cross(w[i], R[i].T).T for i in range(n)])  # dR/dt = [w] R
        return np.concatenate([v.reshape(-1), dR.reshape(-1), acc[:, :3].reshape(-1), acc[:, 3:].reshape(-1)])

    def joint_forces(self, y, road, road_rate):
        """Force on each joint's body, chassis axes, from the multipliers."""
        pose, _, lam = self.accelerations(y, road, road_rate)
        out = []
        for joint in self.m.joints.values():
            sl = self.mech.joint_slices[joint.name]
            a = self.mech.index[joint.body]
            force = np.zeros(3)
            row = sl.start
            for prim in self.mech.primitives_of(joint.name):
                for body, block in prim.jac(pose):
                    if body == a:
                        force += block[:, :3].T @ lam[row:row + prim.size]
                row += prim.size
            out += list(force)
        return np.array(out)


def initial_state(mech, s, sd):
    st = mech.analyse(s)
    r, R = st.pose.r[:-1], st.pose.R[:-1]
    return np.concatenate([r.reshape(-1), R.reshape(-1), (st.jv * sd).reshape(-1), (st.jw * sd).reshape(-1)])


def compare(name):
    """Drive the corner and the DAE with the same bump; return joint forces of both (rows per
    communication point), the reference's wheel travel and the reference itself at the end."""
    m = model(name)
    c = corner(name)
    ref = Reference(m, c.ground_z)
    times = np.round(np.arange(0.0, DURATION + H / 2, H), 12)
    z = bump(times)
    dz = np.diff(z) / H
    y = initial_state(ref.mech, 0.0, 0.0)
    got, expected, travel_ref = [], [], []
    for k in range(len(times) - 1):
        c.set_input("road_z", z[k])
        c.set_input("road_dz", dz[k])
        out = c.evaluate()
        got.append([out[f"{j}.force.{q}"] for j in m.joints for q in "xyz"])
        expected.append(ref.joint_forces(y, z[k], dz[k]))
        r, R, _, _ = ref.unpack(y)
        travel_ref.append((r[ref.wheel] + R[ref.wheel] @ ref.u_wc)[2] - ref.mech.wheel_centre0[2])
        road = lambda t, z0=z[k], rate=dz[k], t0=times[k]: z0 + rate * (t - t0)
        sol = solve_ivp(ref.derivative, (times[k], times[k + 1]), y, method="DOP853", rtol=1e-10,
                        atol=1e-12, args=(road, dz[k]))
        assert sol.success
        y = sol.y[:, -1]
        c.advance(times[k + 1])
    return np.array(got), np.array(expected), travel_ref, ref, y


def peak_error(got, expected):
    peak = np.abs(expected).max(axis=0)
    return (np.abs(got - expected).max(axis=0) / np.maximum(peak, 1e-6 * peak.max())).max()


@pytest.mark.parametrize("name", ["double_wishbone"])
def test_reduced_corner_matches_the_absolute_coordinate_dae(name):
    got, expected, travel_ref, ref, y = compare(name)
    error = peak_error(got, expected)
    assert np.abs(expected).max() > 1000.0
    assert max(travel_ref) > 0.03  # the bump really moved the wheel
    assert error < 1e-5, f"joint forces differ from the DAE reference by {error:.3g} of their peak"
    # The reference kept its constraints closed (it is a fair reference).
    r, R, v, w = ref.unpack(y)
    assert np.abs(ref.mech.residual(Pose(r, R), with_driver=False)).max() < 1e-9


@pytest.mark.parametrize("name", ["swing_arm", "double_wishbone", "hmmwv_front"])
def test_acceleration_terms_are_derivatives_of_velocity_terms(name):
    """K (quadratic acceleration terms) = dJ/ds and C = M'/2, by finite differences of the
    exact analysis: the constraint Jacobians and gamma the DAE shares are consistent."""
    mech = Mechanism(model(name))
    s, h = 0.013, 1e-6
    st, plus, minus = mech.analyse(s), mech.analyse(s + h), mech.analyse(s - h)
    assert st.kv == pytest.approx((plus.jv - minus.jv) / (2 * h), rel=1e-5, abs=1e-7)
    assert st.kw == pytest.approx((plus.jw - minus.jw) / (2 * h), rel=1e-5, abs=1e-7)
    assert st.eom[1] == pytest.approx((plus.eom[0] - minus.eom[0]) / (4 * h), rel=1e-5)
    # And the rotation update of the Newton solver is a rotation.
    rot = rotation(np.array([0.3, -0.2, 0.5]))
    assert rot @ rot.T == pytest.approx(np.eye(3), abs=1e-15)
