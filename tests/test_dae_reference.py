"""The reduced, tabulated corner against textbook formulations it replaces.

Today's reference (`Reference` below, chassis fixed, no spin): every body in absolute
coordinates (mass-centre position, rotation matrix, velocity, angular velocity), the
Newton-Euler equations of each body written out here, the joints as constraints with Lagrange
multipliers, solved at the acceleration level,

    [ M   C^T ] [  a  ]   [ F - w x I w ]
    [ C   0   ] [ lam ] = [ gamma       ]

and integrated by scipy's DOP853 at rtol 1e-10 (Baumgarte terms keep the constraints closed).
No travel coordinate, no load basis, no tables, no reduction: only the constraint primitives are
shared (their Jacobians are checked against finite differences below). The joint reactions come
straight from the multipliers.

The 6-DOF reference (`tests/reference_dae.py`) is the same formulation in the inertial world
frame with the chassis moving as prescribed in full 3-D, a prescribed steering rack and a
prescribed wheel spin. Its self-checks here need no core; its comparisons with the core are
skipped until the core takes the chassis-motion and rack inputs.
"""

import dataclasses
import functools

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import reference_dae as rd
import suspension.corner
from conftest import corner, model
from reference_dae import (Bump, Case, Const, Linear, RampedRate, Sine, SmoothStep, Sum)
from suspension.constraints import Pose
from suspension.forces import DamperLaw, SpringLaw, tyre_force
from suspension.mechanism import Mechanism, rotation

H = rd.H
DURATION = 0.2  # s: the bump (0.05 .. 0.13 s) and the motions' peaks fit; keeps the module quick
EZ = np.array([0.0, 0.0, 1.0])
NEW_CORE = "rack" in suspension.corner.INPUTS  # the core with chassis motion and steering
needs_new_core = pytest.mark.skipif(not NEW_CORE, reason="the core has no chassis-motion/rack inputs yet")


def bump(t):
    phase = np.clip((t - 0.05) / 0.08, 0.0, 1.0)
    return 0.05 * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))


# -- the prescribed motions (each with the road bump of `bump` and, but FIXED, a spinning wheel) --
V = 15.0  # m/s forward speed
OMEGA = 0.5  # rad/s yaw rate of the turn
ROLL_PITCH = Case("roll_pitch", DURATION, x=Linear(0.0, V), z=Sine(0.008, 3.0),
                  roll=Sine(0.03, 2.0), pitch=Sine(0.02, 1.3, 0.5), spin=Linear(40.0, 50.0), road=Bump())
# Turning: the origin on a circle of radius V / OMEGA at speed V (centripetal V OMEGA = 7.5 m/s^2);
# the body's yaw rate ramps up to OMEGA over 0.1 s (then a constant 1.4 deg side slip), roll
# builds up to 2 deg with it; the spin of a wheel rolling at V.
TURNING = Case("turning", DURATION, x=Sine(V / OMEGA, OMEGA / (2 * np.pi)),
               y=Sine(-V / OMEGA, OMEGA / (2 * np.pi), np.pi / 2, V / OMEGA),
               yaw=RampedRate(OMEGA, 0.1), roll=SmoothStep(0.035, 0.1), pitch=Sine(0.01, 2.0),
               spin=Const(V / 0.31), road=Bump())
STEERING = Case("steering", DURATION, x=Linear(0.0, 10.0), roll=Sine(0.01, 1.5), rack=Sine(0.04, 1.5),
                spin=Linear(35.0, 30.0), road=Bump())
FIXED = Case("fixed", DURATION, road=Bump())  # today's reference's case: chassis held, no spin
COMPARISONS = [("double_wishbone", ROLL_PITCH), ("double_wishbone", TURNING), ("double_wishbone", STEERING),
               ("hmmwv_front", STEERING), ("swing_arm", ROLL_PITCH)]
IDS = [f"{name}-{case.name}" for name, case in COMPARISONS]


class Reference:
    """The corner as a constrained multibody system in absolute coordinates."""

    def __init__(self, m, ground_z):
        self.m, self.mech = m, Mechanism(rd.without_steering(m))  # tie rod on the chassis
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



def old_reference_joint_forces(name, ground_z, steps):
    """Today's reference over the bump (chassis fixed, no spin): joint forces (chassis axes)
    at each communication point, its wheel travel, the reference and its final state. The road
    follows the piecewise-linear interpolation of the bump's samples, as the core's hold does."""
    ref = Reference(model(name), ground_z)
    times = np.round(np.arange(0.0, steps * H + H / 2, H), 12)
    z = bump(times)
    dz = np.diff(z) / H
    y = initial_state(ref.mech, 0.0, 0.0)
    expected, travel = [], []
    for k in range(steps):
        expected.append(ref.joint_forces(y, z[k], dz[k]))
        r, R, _, _ = ref.unpack(y)
        travel.append((r[ref.wheel] + R[ref.wheel] @ ref.u_wc)[2] - ref.mech.wheel_centre0[2])
        road = lambda t, z0=z[k], rate=dz[k], t0=times[k]: z0 + rate * (t - t0)
        sol = solve_ivp(ref.derivative, (times[k], times[k + 1]), y, method="DOP853", rtol=1e-10,
                        atol=1e-12, args=(road, dz[k]))
        assert sol.success
        y = sol.y[:, -1]
    return np.array(expected), travel, ref, y


@functools.lru_cache(maxsize=None)
def old_reference(name):
    """Today's reference on the design road of the 6-DOF reference's ride height."""
    return old_reference_joint_forces(name, -rd.reference(name).ride_height(), int(round(DURATION / H)))


def core_ground_z(c):
    """The design road's height in the chassis frame: today's `ground_z`, or the new core's
    -ride_height (the chassis origin then sits at pos_z = ride_height over a road at 0)."""
    return c.ground_z if hasattr(c, "ground_z") else -c.ride_height


def peak_error(got, expected):
    peak = np.abs(expected).max(axis=0)
    return (np.abs(got - expected).max(axis=0) / np.maximum(peak, 1e-6 * peak.max())).max()


@pytest.mark.parametrize("name", ["double_wishbone"])
def test_reduced_corner_matches_the_absolute_coordinate_dae(name):
    """Today's (heave-free) comparison: the core over the bump, chassis held, no spin."""
    m = model(name)
    c = corner(name)
    expected, travel_ref, ref, y = old_reference(name)
    assert core_ground_z(c) == pytest.approx(-rd.reference(name).ride_height(), rel=1e-9)
    times = np.round(np.arange(0.0, DURATION + H / 2, H), 12)
    z = bump(times)
    got = []
    for k in range(len(times) - 1):
        c.set_input("road_z", z[k])
        c.set_input("road_dz", (z[k + 1] - z[k]) / H)
        out = c.evaluate()
        got.append([out[f"{j}.force.{q}"] for j in m.joints for q in "xyz"])
        c.advance(times[k + 1])
    error = peak_error(np.array(got), expected)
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


# -- the 6-DOF reference: self-checks (no core needed) ---------------------------------------

def random_pose(rng, n):
    """Positions, rotations, velocities and accelerations of n bodies plus rack and chassis."""
    k = n + 2
    return (rng.normal(size=(k, 3)), np.array([rd.expm_so3(x) for x in rng.normal(size=(k, 3))]),
            rng.normal(size=(k, 3)), rng.normal(size=(k, 3)), rng.normal(size=(k, 3)), rng.normal(size=(k, 3)))


@pytest.mark.parametrize("name", ["swing_arm", "double_wishbone", "hmmwv_front"])
def test_constraint_rows_are_the_second_derivative_with_every_body_moving(name):
    """The shared primitives were checked with the chassis fixed; with the chassis and the rack
    moving too, C a - gamma must be the second time derivative of each constraint error along a
    motion with those velocities and accelerations (finite differences of phi alone), for every
    body, the prescribed ones included. SpinRate: C a - gamma is the derivative of its rate."""
    ref = rd.reference(name)
    rng = np.random.default_rng(7)
    r0, R0, v, w, a, al = random_pose(rng, ref.n)

    def pose(t):
        # r(t) = r0 + v t + a t^2/2; R(t) = Exp(w t + al t^2/2) R0: angular velocity w and
        # angular acceleration al at t = 0 (world axes), exactly.
        R = np.array([rd.expm_so3(wi * t + 0.5 * ai * t * t) @ Ri for wi, ai, Ri in zip(w, al, R0)])
        p = rd.WorldPose.__new__(rd.WorldPose)
        p.r, p.R, p.v, p.w = r0 + v * t + 0.5 * a * t * t, R, v + a * t, w + al * t
        return p

    h = 1e-4
    phi = [np.concatenate([p.phi(pose(t)) for p in ref.holonomic]) for t in (-h, 0.0, h)]
    p0 = pose(0.0)
    acc = np.hstack([a, al]).reshape(-1)
    jac = ref.jacobian(p0, ref.holonomic)
    gamma = np.concatenate([p.gamma(p0) for p in ref.holonomic])
    second = (phi[0] - 2.0 * phi[1] + phi[2]) / h ** 2
    assert jac @ acc - gamma == pytest.approx(second, rel=1e-5, abs=1e-5)
    first = (phi[2] - phi[0]) / (2.0 * h)
    assert jac @ np.hstack([v, w]).reshape(-1) == pytest.approx(first, rel=1e-6, abs=1e-7)
    spin = next(p for p in ref.rows if isinstance(p, rd.SpinRate))
    rates = [spin.rate(pose(t)) for t in (-h, h)]
    row = ref.jacobian(p0, [spin])
    assert row @ acc - spin.gamma(p0, 0.0)[0] == pytest.approx((rates[1] - rates[0]) / (2 * h), rel=1e-6, abs=1e-6)


def test_held_motion_is_a_rigid_motion_that_tracks_the_closed_form_one():
    """The chain of holds: orientation and angular velocity consistent (dR/dt = [w] R), origin
    velocity the derivative of its position, continuous from step to step, and within O(h^2) of
    the closed-form motion it samples."""
    ride = 0.3
    holds = rd.held_steps(TURNING, ride)
    hold, t, dt = holds[37], holds[37].t0 + 0.4 * H, 1e-7
    c, plus, minus = hold.chassis(t), hold.chassis(t + dt), hold.chassis(t - dt)
    assert (plus.R - minus.R) / (2 * dt) == pytest.approx(rd.skew(c.w) @ c.R, abs=1e-8)
    assert (plus.p - minus.p) / (2 * dt) == pytest.approx(c.v, abs=1e-7)
    assert (plus.w - minus.w) / (2 * dt) == pytest.approx(c.al, abs=1e-6)
    for a, b in zip(holds[:-1], holds[1:]):
        end, start = a.chassis(b.t0), b.chassis(b.t0)
        for x, y in ((end.p, start.p), (end.R, start.R), (end.v, start.v), (end.w, start.w)):
            assert x == pytest.approx(y, abs=1e-12)
        assert a.rack(b.t0)[:2] == pytest.approx((b.u, b.ud), abs=1e-15)
    exact = rd.chassis_exact(TURNING, TURNING.duration, ride)

    def drift(h):
        last = rd.held_steps(TURNING, ride, h)[-1].chassis(TURNING.duration)
        return np.array([np.abs(x - y).max() for x, y in ((last.p, exact.p), (last.v, exact.v),
                                                          (last.R, exact.R), (last.w, exact.w))])

    coarse, fine = drift(H), drift(H / 2)
    assert coarse.max() < 1e-4
    assert np.all(fine < coarse / 3.5)  # second order
    # The inputs the core gets from a hold are the hold's own start values, and the exact
    # helper gives the same names.
    inputs = holds[0].core_inputs(steered=True)
    assert set(inputs) == set(rd.core_inputs_exact(TURNING, 0.0, ride, steered=True))
    assert inputs["vel_x"] == pytest.approx(V, rel=1e-12) and inputs["yaw"] == 0.0


@pytest.mark.parametrize("name", ["swing_arm", "double_wishbone", "hmmwv_front"])
def test_reference_rests_where_the_core_does(name):
    """Static tyre load at design travel (chassis level, at rest) from the reference's own
    statics: the core's static load, so both put the chassis origin at the same ride height."""
    ref = rd.reference(name)
    assert ref.static_tyre_load() == pytest.approx(corner(name).static_tyre_load, rel=1e-9)


def test_a_rack_given_by_hand_is_the_models_rack():
    """`RackSpec` (for a model file without [steering]) gives the reference of the model's own
    [steering] section: the same outputs at a moving, steering, spinning state."""
    m = model("double_wishbone")
    own = rd.reference("double_wishbone")
    by_hand = rd.Reference(rd.without_steering(m), rd.RackSpec("tierod", (0.0, 1.0, 0.0)))
    hold = rd.held_steps(dataclasses.replace(STEERING, duration=0.01, rack=Sine(0.04, 1.5, 0.3)), 0.3)[5]
    y = own.initial_state(hold.t0, hold, 0.01, 0.2)
    a, b = own.outputs(hold.t0, y, hold), by_hand.outputs(hold.t0, y, hold)
    assert a == b and abs(a["steering.rack_force"]) > 1.0


@pytest.mark.parametrize("name,case", COMPARISONS, ids=IDS)
def test_reference_keeps_its_constraints(name, case):
    """Over each comparison run: joints (with the moving rack) closed to 1e-9 m, the spin
    constraint and the bearing's revolute velocities to 1e-9 rad/s, the rack force identity
    (asserted inside `outputs`), and the bump moved the wheel > 2 cm (it lifts off behind it)."""
    run, _, _ = rd.reference_run(name, case)
    assert run.residual < 1e-9
    assert run.spin_error < 1e-9
    travel = run.column("travel")
    assert travel.max() - travel.min() > 0.02
    spin = run.column("wheel.angvel.y")
    assert np.abs(spin).min() > 25.0


def test_fixed_chassis_without_spin_is_todays_reference():
    """Chassis held, no spin, no steering: the 6-DOF reference (world frame, revolute plus spin
    constraint for the bearing, its own rack) gives today's reference's joint forces."""
    name = "double_wishbone"
    expected, _, _, _ = old_reference(name)
    run, _, _ = rd.reference_run(name, FIXED)
    names = [f"{j}.force.{c}" for j in model(name).joints for c in "xyz"]
    got = np.array([run.column(k) for k in names]).T
    assert np.abs(got - expected).max() / np.abs(expected).max() < 1e-9
    assert peak_error(got, expected) < 1e-8


def test_galilean_invariance():
    """A chassis moving at a constant velocity (no rotation) over a road that rises with it
    gives the same reactions, travel and wheel angular velocity as a chassis held still."""
    name = "double_wishbone"
    vz = 0.3
    still = dataclasses.replace(FIXED, name="still", duration=0.1, spin=Linear(40.0, 50.0), rack=Sine(0.02, 2.0))
    moving = dataclasses.replace(still, name="moving", x=Linear(0.0, 20.0), y=Linear(0.0, -3.0),
                                 z=Linear(0.0, vz), road=Sum((Bump(), Linear(0.0, vz))))
    a, _, _ = rd.reference_run(name, still)
    b, _, _ = rd.reference_run(name, moving)
    keep = [k for k, n in enumerate(a.names) if not n.startswith(("wheel.pos", "wheel.vel"))]
    names = [a.names[k] for k in keep]
    err, where = rd.worst(names, a.values[:, keep], b.values[:, keep], model(name))
    assert err < 1e-8, f"{where} differs by {err:.3g} of its peak"
    assert np.abs(a.column("chassis.force.z")).max() > 1000.0


def undamped(name):
    """The model with its dampers and the tyre damping set to zero."""
    m = model(name)
    return m.replace(dampers={k: dataclasses.replace(d, bump=0.0, rebound=0.0) for k, d in m.dampers.items()},
                     tyre=dataclasses.replace(m.tyre, damping=0.0))


def test_energy_is_conserved_without_damping():
    """No dampers, no tyre damping, a flat road, no spin, the chassis translating at a constant
    horizontal velocity: kinetic energy relative to the chassis + gravity + springs + tyre stay
    constant (to 1e-6 of the energy that sloshes between them) over an oscillation released from
    3 cm travel."""
    ref = rd.Reference(undamped("double_wishbone"))
    velocity = np.array([20.0, -3.0, 0.0])
    case = Case("coast", 0.1, x=Linear(0.0, velocity[0]), y=Linear(0.0, velocity[1]), travel=0.03, rate=-0.2)
    ride = ref.ride_height()
    holds = rd.held_steps(case, ride)
    times = [h.t0 for h in holds] + [case.duration]
    run = rd.simulate(ref, holds, times, ref.initial_state(0.0, holds[0], case.travel, case.rate))
    energies = np.array([ref.energy(t, y, holds[min(k, len(holds) - 1)], velocity)
                         for k, (t, y) in enumerate(zip(times, run.states))])
    total = energies.sum(axis=1)
    kinetic = energies[:, 0]
    assert kinetic.max() > 20.0  # J: it really oscillates
    assert np.abs(total - total[0]).max() < 1e-6 * kinetic.max()
    assert run.residual < 1e-9


# -- the 6-DOF reference against the core ----------------------------------------------------

@needs_new_core
@pytest.mark.parametrize("name,case", COMPARISONS, ids=IDS)
def test_core_matches_the_6dof_reference(name, case):
    """Joint forces and moments, chassis resultant, rack force, travel and the wheel's world
    motion of the core within 1e-5 of each component's peak (theoretical zeros against the
    joint's force peak x 1 m), the core driven by the same chain of holds as the reference."""
    names, expected, got, _ = rd.run(name, case)
    assert corner(name).ride_height == pytest.approx(rd.reference(name).ride_height(), rel=1e-9)
    m = model(name)
    required = [f"{j}.{q}.{c}" for j in m.joints for q in ("force", "moment") for c in "xyz"]
    required += [f"chassis.{q}.{c}" for q in ("force", "moment") for c in "xyz"] + ["travel", "travel_rate"]
    required += [f"wheel.{q}.{c}" for q in ("pos", "vel", "angvel") for c in "xyz"]
    required += ["steering.rack_force"] if rd.reference(name).steering else []
    assert set(required) <= set(names), f"outputs missing: {sorted(set(required) - set(names))}"
    err, where = rd.worst(names, expected, got, m)
    assert err < 1e-5, f"{where} differs from the 6-DOF reference by {err:.3g} of its scale"


@pytest.mark.parametrize("drive", ["rack", "spin"])
def test_work_of_the_drives_is_the_energy_change(drive):
    """Undamped, flat road, chassis translating at a constant velocity, the rack and the spin
    driven: over every step the energy (as above) changes by the work of the two drives,
    rack_force x rack speed + (hub moment on the wheel . spin axis) x spin, integrated under that
    step's hold (Simpson; the held accelerations jump between steps). This checks the rack
    force and the spin torque that the core must reproduce."""
    ref = rd.Reference(undamped("double_wishbone"))
    velocity = np.array([10.0, 2.0, 0.0])
    motion = dict(rack=Sine(0.04, 1.5)) if drive == "rack" else dict(spin=Linear(35.0, 300.0), rack=Const(0.02))
    case = Case(drive, 0.05, x=Linear(0.0, velocity[0]), y=Linear(0.0, velocity[1]), **motion)
    holds = rd.held_steps(case, ref.ride_height())
    y = ref.initial_state(0.0, holds[0])

    def power(t, y, hold):
        out = ref.outputs(t, y, hold)
        pose = ref.pose(t, y, hold)
        axis = pose.R[ref.carrier] @ ref.spin_axis
        moment = pose.chassis.R @ np.array([out[f"{ref.bearing}.moment.{c}"] for c in "xyz"])
        return out["steering.rack_force"] * hold.rack(t)[1] + (moment @ axis) * hold.spin(t)[0]

    def energy(t, y, hold):
        return sum(ref.energy(t, y, hold, velocity))

    mismatch, work_total = 0.0, 0.0
    for hold in holds:
        t0, tm, t1 = hold.t0, hold.t0 + 0.5 * H, hold.t0 + H
        ym = ref.advance(y, t0, tm, hold)
        y1 = ref.advance(ym, tm, t1, hold)
        work = H / 6.0 * (power(t0, y, hold) + 4.0 * power(tm, ym, hold) + power(t1, y1, hold))
        mismatch += energy(t1, y1, hold) - energy(t0, y, hold) - work
        work_total += abs(work)
        y = y1
    assert work_total > (0.01 if drive == "rack" else 100.0)  # J: the drive really works
    assert abs(mismatch) < 1e-6 * work_total


@needs_new_core
@pytest.mark.parametrize("name", ["swing_arm", "double_wishbone", "hmmwv_front"])
def test_core_matches_the_6dof_reference_at_an_instant(name):
    """Every input at once, at one instant: a rolled, pitched, yawed chassis, moving,
    accelerating and turning about all three axes, the rack off centre and moving, the wheel
    spinning up, tyre Fx and Fy at the contact point (along the heading and to its left): the
    core's outputs at the same state within 1e-5 of each output's size."""
    ref = rd.reference(name)
    steered = ref.steering is not None
    R = rd.euler_matrix(0.03, -0.02, 0.4)
    hold = rd.Hold(0.0, np.array([1.0, 2.0, ref.ride_height() - 0.02]), R, np.array([10.0, 0.5, 0.1]),
                   np.array([0.5, 3.0, 0.2]), np.array([0.1, -0.05, 0.3]), np.array([1.0, 0.5, -0.4]),
                   *((0.02, 0.1, 0.5) if steered else (0.0, 0.0, 0.0)), 40.0, 20.0, 0.03, 0.1, 800.0, -500.0)
    y = ref.initial_state(0.0, hold, 0.01, 0.1)
    expected = ref.outputs(0.0, y, hold)
    c = corner(name)
    c.set_state(t=0.0, travel=0.01, rate=0.1)
    c.set_inputs(hold.core_inputs(steered))
    got = c.evaluate()
    names = [k for k in expected if k in got]
    e, g = np.array([[expected[k] for k in names]]), np.array([[got[k] for k in names]])
    err, where = rd.worst(names, e, g, model(name))
    assert expected["tyre.force.z"] > 1000.0
    assert err < 1e-5, f"{where}: reference {expected[where]:.9g}, core {got[where]:.9g}"
