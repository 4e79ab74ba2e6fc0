"""The corner on a chassis moving in six degrees of freedom, against references that do not share
the core's reduction.

- Heave only: the outputs of the previous revision (b8e4168, chassis heave as the only motion),
  stored in tests/data/heave_b8e4168.npz by tests/data/make_heave_reference.py.
- Newton's and Euler's laws for the whole corner and, by virtual power (Kane), for the travel:
  body accelerations written here from the rigid-body kinematics of a moving frame
  (a = a0 + alpha x r + w x (w x r) + 2 w x v_rel + a_rel, and Euler's equation with the
  absolute angular velocity), with the exact mechanism analysis (`Mechanism.analyse`: positions
  and velocity coefficients, no tables) for the bodies' motion relative to the chassis.
- The rotating frame's centripetal loads and the gyroscopic moment of the spinning wheel in
  closed form (the gyroscopic one also by finite differences of the angular momentum).
- Equivalence of acceleration and gravity, Galilean and yaw invariance, energy, and the
  wheel-state outputs by finite differences of the corner's own motion in time.

Conventions (corner.INPUTS): R = Rz(yaw) Ry(pitch) Rx(roll) takes chassis axes to world axes;
the chassis velocity, acceleration and angular rates are absolute, in chassis axes;
`chassis.force/moment` are the corner's action ON the chassis (moment about the chassis-frame
origin), chassis axes.
"""

import dataclasses
import importlib.util
import math
import pathlib

import numpy as np
import pytest
from scipy.integrate import quad

from conftest import MODEL_NAMES, corner, model
from suspension import frames
from suspension.corner import Corner
from suspension.forces import DamperLaw, SpringLaw

DATA = pathlib.Path(__file__).resolve().parent / "data"
EZ = np.array([0.0, 0.0, 1.0])


# -- helpers --------------------------------------------------------------------------------

def vec(out, name):
    return np.array([out[f"{name}.{c}"] for c in "xyz"])


def rotation(inputs):
    return np.array(frames.euler_to_matrix(inputs["roll"], inputs["pitch"], inputs["yaw"]))


def kind(name):
    """Output kinds that share a unit, for the floor of a component's peak."""
    if ".moment." in name:
        return "moment"
    if ".force" in name:
        return "force"
    if name in ("travel", "tyre.deflection") or name.startswith("wheel_centre.") or name.endswith(".length"):
        return "length"
    return name


def peak_error(got, expected, names, floor=1e-3):
    """Worst |got - expected| over time, as a fraction of each output's peak |expected|, the peak
    floored at `floor` x the largest peak of its kind (force, moment, length): components that
    are zero in theory are measured against the loads of their kind (the travel actuator's force
    against the largest force itself). Returns (error, name)."""
    got, expected = np.asarray(got, float), np.asarray(expected, float)
    peak = np.abs(expected).max(axis=0)
    kinds = [kind(n) for n in names]
    top = {k: max(p for p, q in zip(peak, kinds) if q == k) for k in set(kinds)}
    # The travel actuator carries nothing in free motion: zero in theory, like a spherical joint's
    # moment, so it is measured against the largest force (README: zero components).
    scale = np.maximum(peak, [(1.0 if n == "travel_actuator.force" else floor) * top[k]
                              for n, k in zip(names, kinds)])
    scale = np.where(scale > 0.0, scale, 1.0)
    rel = np.abs(got - expected).max(axis=0) / scale
    j = int(np.argmax(rel))
    return float(rel[j]), names[j]


def station(c, s=None, u=None):
    """Exact analysis (no tables) at the corner's travel and rack."""
    s = c.s if s is None else s
    u = (c.inputs["rack"] if c.steered else 0.0) if u is None else u
    return c.tables.mech.analyse(float(s), u=float(u))


def element_laws(m):
    laws = {name: SpringLaw(sp) for name, sp in m.springs.items()}
    laws.update({name: DamperLaw(d) for name, d in m.dampers.items()})
    return laws


def chassis_motion(inputs):
    """(a0, w, alpha, n) of the chassis frame in chassis axes; n = world up."""
    a0 = np.array([inputs[f"acc_{c}"] for c in "xyz"])
    w = np.array([inputs[f"angvel_{c}"] for c in "xyz"])
    al = np.array([inputs[f"angacc_{c}"] for c in "xyz"])
    return a0, w, al, rotation(inputs)[2]


def kinematics(c, st, sdd):
    """Absolute accelerations of every body's mass centre, absolute angular velocities and
    accelerations (chassis axes), from the exact station `st` and the chassis motion, at travel
    acceleration `sdd`. The rack moves with (rack_v, rack_a), the wheel spins with (spin,
    spin_acc) about its axis turned to +Y."""
    i_, sd = c.inputs, c.sd
    a0, w, al, _ = chassis_motion(i_)
    ud, udd = (i_["rack_v"], i_["rack_a"]) if c.steered else (0.0, 0.0)
    mech = c.tables.mech
    acc, omega, alpha = [], [], []
    for i in range(mech.n):
        r = st.pose.r[i]
        v_rel = st.jv[i] * sd + st.jvu[i] * ud
        a_rel = (st.jv[i] * sdd + st.kv[i] * sd * sd + st.jvu[i] * udd + st.kvuu[i] * ud * ud
                 + st.kvsu[i] * sd * ud)
        acc.append(a0 + np.cross(al, r) + np.cross(w, np.cross(w, r)) + 2.0 * np.cross(w, v_rel) + a_rel)
        w_rel = st.jw[i] * sd + st.jwu[i] * ud
        wd_rel = (st.jw[i] * sdd + st.kw[i] * sd * sd + st.jwu[i] * udd + st.kwuu[i] * ud * ud
                  + st.kwsu[i] * sd * ud)
        om = w + w_rel
        alp = al + wd_rel + np.cross(w, w_rel)  # d/dt of w_rel seen from the ground
        if i == mech.wheel:
            e = c.spin_sign * st.spin_axis
            p, pd = i_["spin"], i_["spin_acc"]
            alp = alp + pd * e + p * np.cross(om, e)  # the axis turns with the wheel carrier
            om = om + p * e
        omega.append(om)
        alpha.append(alp)
    return np.array(acc), np.array(omega), np.array(alpha)


def applied_loads(c, st):
    """Every load on the moving bodies but the joints', travel actuator's and rack drive's:
    a list of (body index, force, point), chassis axes, and (body index, moment) pairs.
    Gravity, the built-in tyre (vertical force from its own spring and damper, tyre_fx/fy along
    the heading in the road plane, at the contact point below the wheel centre), the wheel load
    inputs (world axes); separately the spring and damper forces on the moving bodies (an element
    to the chassis pushes it too: that is part of chassis.force). Also returns the tyre's vertical
    force."""
    i_, sd = c.inputs, c.sd
    mech = c.tables.mech
    R = rotation(i_)
    _, w, _, n = chassis_motion(i_)
    ud = i_["rack_v"] if c.steered else 0.0
    forces, moments = [], []
    for i in range(mech.n):
        forces.append((i, -mech.mass[i] * c.g * n, st.pose.r[i]))
    wheel = mech.wheel
    wc = st.wheel_centre
    fz = 0.0
    if not c.external_tyre:
        v0 = np.array([i_[f"vel_{k}"] for k in "xyz"])
        v_wc = v0 + np.cross(w, wc) + st.wheel_centre_rate * sd + st.wheel_centre_rate_u * ud
        z_wc = i_["pos_z"] + n @ wc  # world heights
        pen = i_["road_z"] - (z_wc - c.radius)
        if pen > 0.0:
            fz = max(0.0, c.k_t * pen + c.c_t * (i_["road_dz"] - n @ v_wc))
        axis = c.spin_sign * st.spin_axis
        heading = np.cross(axis, n)
        heading /= np.linalg.norm(heading)
        lateral = np.cross(n, heading)
        contact = wc - (z_wc - i_["road_z"]) * n
        forces.append((wheel, fz * n + i_["tyre_fx"] * heading + i_["tyre_fy"] * lateral, contact))
    load_f = R.T @ [i_[f"load_f{k}"] for k in "xyz"]
    load_m = R.T @ [i_[f"load_m{k}"] for k in "xyz"]
    forces.append((wheel, load_f, wc))
    moments.append((wheel, load_m))
    elements = []
    laws = element_laws(c.model)
    for el in mech.elements:
        pa, pb, unit, length, rate_s, rate_u = st.element_geometry(el)
        law = laws[el.name]
        f = law(length) if el.name in c.model.springs else law(rate_s * sd + rate_u * ud)
        elements.append((el.a, f * unit, pa))  # pushing apart: on a along b -> a
        if el.b >= 0:
            elements.append((el.b, -f * unit, pb))
    return forces, moments, elements, fz


def newton_euler_residual(c, st, out):
    """Whole-corner balance at the corner's outputs `out`: external force and moment (about the
    chassis origin) on the moving bodies minus the rate of their momentum and angular momentum.
    The chassis acts on them with -chassis.force, -chassis.moment (joints, springs and dampers to
    the chassis, the rack's guide and drive); forces between moving bodies cancel. Returns (residual force,
    residual moment, force scale, moment scale)."""
    mech = c.tables.mech
    acc, omega, alpha = kinematics(c, st, out["travel_acc"])
    forces, moments, _, _ = applied_loads(c, st)
    F, M = -vec(out, "chassis.force"), -vec(out, "chassis.moment")
    F_scale = M_scale = np.abs(F).max()
    for _, f, p in forces:
        F = F + f
        M = M + np.cross(p, f)
        F_scale = max(F_scale, np.abs(f).max())
    for _, m_ in moments:
        M = M + m_
    M_scale = np.abs(M).max()
    for i in range(mech.n):
        r, I = st.pose.r[i], st.inertia[i]
        ma = mech.mass[i] * acc[i]
        F = F - ma
        dH = np.cross(r, ma) + I @ alpha[i] + np.cross(omega[i], I @ omega[i])
        M = M - dH
        F_scale = max(F_scale, np.abs(ma).max())
        M_scale = max(M_scale, np.abs(dH).max())
    return F, M, F_scale, max(M_scale, np.abs(vec(out, "chassis.moment")).max())


def kane_travel_acc(c, st):
    """Travel acceleration from the virtual power of the Newton-Euler residuals of all bodies
    (joints ideal: no power in a virtual travel rate at fixed rack), linear in s''."""
    mech = c.tables.mech
    forces, moments, elements, _ = applied_loads(c, st)
    forces = forces + elements
    generalised = []
    for sdd in (0.0, 1.0):
        acc, omega, alpha = kinematics(c, st, sdd)
        total = 0.0
        for i in range(mech.n):
            I = st.inertia[i]
            total += st.jv[i] @ (mech.mass[i] * acc[i])
            total += st.jw[i] @ (I @ alpha[i] + np.cross(omega[i], I @ omega[i]))
        for i, f, p in forces:
            total -= f @ (st.jv[i] + np.cross(st.jw[i], p - st.pose.r[i]))
        for i, m_ in moments:
            total -= m_ @ st.jw[i]
        generalised.append(total)
    g0, g1 = generalised
    return -g0 / (g1 - g0), abs(g1 - g0)


def general_inputs(c, rng, rotating=True, built_in_tyre=True):
    """Random chassis motion, spin, rack motion, tyre forces and a wheel load, the road put where
    the tyre is pressed in about as at rest."""
    values = dict(roll=rng.uniform(-0.1, 0.1), pitch=rng.uniform(-0.1, 0.1), yaw=rng.uniform(-3, 3),
                  pos_x=rng.uniform(-50, 50), pos_y=rng.uniform(-50, 50),
                  spin=rng.uniform(-60, 60), spin_acc=rng.uniform(-40, 40))
    for k in "xyz":
        values[f"vel_{k}"] = rng.uniform(-10, 10)
        values[f"acc_{k}"] = rng.uniform(-5, 5)
        values[f"angvel_{k}"] = rng.uniform(-1, 1) if rotating else 0.0
        values[f"angacc_{k}"] = rng.uniform(-3, 3) if rotating else 0.0
        values[f"load_f{k}"] = rng.uniform(-500, 500)
        values[f"load_m{k}"] = rng.uniform(-100, 100)
    if c.steered:
        values.update(rack=rng.uniform(0.8 * c.u_min, 0.8 * c.u_max), rack_v=rng.uniform(-0.2, 0.2),
                      rack_a=rng.uniform(-2, 2))
    if built_in_tyre:
        values.update(tyre_fx=rng.uniform(-3e3, 3e3), tyre_fy=rng.uniform(-3e3, 3e3),
                      road_dz=rng.uniform(-0.5, 0.5))
    return values


def place_road(c, st, extra=0.0):
    """Road height (world Z) that presses the tyre in by its static deflection (+ extra)."""
    n = rotation(c.inputs)[2]
    z_wc = c.inputs["pos_z"] + n @ st.wheel_centre
    return z_wc - c.radius + c.static_tyre_load / c.k_t + extra


def set_general_state(c, rng, **kw):
    lo, hi = c.tables.travel
    s, sd = rng.uniform(0.7 * lo, 0.7 * hi), rng.uniform(-1.0, 1.0)
    values = general_inputs(c, rng, **kw)
    c.set_inputs(dict(values, road_z=-10.0))  # the road placed below, then where the tyre is
    c.set_state(travel=s, rate=sd)
    st = station(c)
    if not c.external_tyre:
        c.set_input("road_z", place_road(c, st, rng.uniform(-0.005, 0.005)))
    return st


# -- 1. heave only: the previous revision's outputs --------------------------------------------

def heave_script():
    """tests/data/make_heave_reference.py, which made the reference: its `drive`, `H`, `STEPS`."""
    spec = importlib.util.spec_from_file_location("make_heave_reference", DATA / "make_heave_reference.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script


def unscaled(m):
    """The model with every spring table at scale 1."""
    return m.replace(springs={k: dataclasses.replace(v, table_scale=1.0) for k, v in m.springs.items()})


def heave_regression(name):
    """Run tests/data/make_heave_reference.py's drive on today's corner; returns (worst error as
    a fraction of the peak, kind-floored, the output where it is, the outputs, the reference)."""
    ref = np.load(DATA / "heave_b8e4168.npz")
    names = [str(n) for n in ref[f"{name}.names"]]
    expected = ref[f"{name}.values"]
    c = corner(name)
    # b8e4168's model files had no spring table_scale (hmmwv_front's is 0.2736 since the vehicle's
    # ride-height fix): the same data with the scale undone
    c.set_force_laws(unscaled(c.model))
    c = Corner(c.model, tables=c.tables)
    assert c.ride_height == pytest.approx(-float(ref[f"{name}.ground_z"]), abs=1e-10)
    missing = [n for n in names if n not in c.output_names]
    assert not missing, f"outputs of b8e4168 that are gone: {missing}"
    c.set_state(travel=c.equilibrium())
    script = heave_script()
    h, got, times = script.H, [], []
    for k in range(script.STEPS):
        t = k * h
        road, (hz, hv, ha), spin, spin_acc = script.drive(t)
        road_next = script.drive(t + h)[0]
        c.set_inputs({"road_z": road, "road_dz": (road_next - road) / h, "pos_z": c.ride_height + hz,
                      "vel_z": hv, "acc_z": ha, "spin": spin, "spin_acc": spin_acc})
        if k % 2 == 0:
            times.append(t)
            out = c.evaluate()
            got.append([out[n] for n in names])
        c.advance(t + h)
    assert np.array(times) == pytest.approx(ref[f"{name}.times"], abs=1e-15)
    err, worst = peak_error(got, expected, names)
    return err, worst, names, np.array(got), expected


@pytest.mark.parametrize("name, tolerance", [("swing_arm", 1e-12), ("double_wishbone", 1e-6),
                                             ("hmmwv_front", 1e-6)])
def test_heave_only_motion_reproduces_the_previous_revision(name, tolerance):
    """Bump, chassis heave and spin as revision b8e4168 ran them (heave_z/v/a then; now the
    chassis origin's world height pos_z = ride_height + heave_z, vel_z, acc_z; the road's world
    height is the old road height over the design road). Every output the old corner had, to
    `tolerance` of its peak, peaks floored at 1e-3 of the largest peak of the same kind (force,
    moment, length): the unsteered swing arm has the same tables (1e-12), the steered corners'
    tables are coarser now (4 mm in travel instead of 1 mm) and two-dimensional (1e-6)."""
    err, worst, names, _, expected = heave_regression(name)
    assert np.abs(expected[:, names.index("travel")]).max() > 0.01  # the bump and heave moved it
    print(f"\n{name}: heave-only outputs off revision b8e4168 by {err:.3g} of peak (worst {worst})")
    assert err < tolerance, f"{name}: {worst} off the b8e4168 output by {err:.3g} of its peak"


# -- 2. rotating frame: centripetal loads ------------------------------------------------------

def racks(name):
    return (0.0, 0.03) if model(name).steering is not None else (0.0,)


CASES = [(name, u) for name in MODEL_NAMES for u in racks(name)]


@pytest.mark.parametrize("name, rack", CASES)
def test_yawing_chassis_carries_the_centripetal_forces(name, rack):
    """Constant yaw rate Omega about the vertical through the chassis origin (origin at rest),
    relative equilibrium: every mass centre moves on a circle, a_i = -Omega^2 r_perp_i (r_perp
    the horizontal part of its position). Newton for all moving bodies: the chassis pulls them
    inward with the sum of m_i a_i, so they push it outward: the horizontal part of
    chassis.force changes by +Omega^2 sum m_i r_perp_i (the tyre, without fx, fy, is vertical).
    Compared with the same corner at Omega = 0, same travel and zero travel rate and
    acceleration (inverse dynamics: the travel actuator, a vertical force at the wheel centre,
    takes the difference in the equation of motion; at Omega it is zero, the travel being the
    equilibrium). Euler about the origin: the moment changes by r_wc x dF_act minus
    sum (r_i x m_i a_i + Omega x I_i Omega). Positions and inertias from the exact analysis."""
    c = corner(name)
    omega = 1.5
    c.set_inputs({"angvel_z": omega, "rack": rack})
    s = c.equilibrium()
    c.set_state(travel=s, rate=0.0)
    out = c.evaluate()
    assert abs(out["travel_acc"]) < 1e-9
    turning = c.inverse_dynamics(s, 0.0, 0.0)
    assert turning["travel_actuator.force"] == pytest.approx(0.0, abs=1e-6 * c.static_tyre_load)
    c.set_inputs({"angvel_z": 0.0})
    still = c.inverse_dynamics(s, 0.0, 0.0)
    st = station(c, s, rack)
    mech = c.tables.mech
    r_perp = st.pose.r[:-1] * [1.0, 1.0, 0.0]
    outward = omega ** 2 * (mech.mass @ r_perp)
    d_force = vec(turning, "chassis.force") - vec(still, "chassis.force")
    assert np.linalg.norm(outward) > 10.0  # newtons: a real load
    assert np.abs(d_force[:2] - outward[:2]).max() < 1e-6 * np.linalg.norm(outward), (d_force, outward)
    d_act = turning["travel_actuator.force"] - still["travel_actuator.force"]
    assert d_force[2] == pytest.approx(d_act, abs=1e-6 * np.linalg.norm(outward))  # vertical: the actuator
    w = omega * EZ
    d_momentum = sum(np.cross(st.pose.r[i], -mech.mass[i] * omega ** 2 * r_perp[i])
                     + np.cross(w, st.inertia[i] @ w) for i in range(mech.n))
    expected = np.cross(st.wheel_centre, d_act * EZ) - d_momentum
    d_moment = vec(turning, "chassis.moment") - vec(still, "chassis.moment")
    scale = max(np.abs(expected).max(), 1e-3 * np.linalg.norm(outward))
    assert np.abs(d_moment - expected).max() < 1e-6 * scale, (d_moment, expected)
    # Steady: left to itself from the relative equilibrium the corner stays there while turning.
    c.set_inputs({"angvel_z": omega})
    c.set_state(t=0.0, travel=s, rate=0.0)
    for k in range(1, 201):
        c.advance(k * 1e-3)
    assert c.s == pytest.approx(s, abs=1e-12) and abs(c.sd) < 1e-10
    assert c.inputs["yaw"] == pytest.approx(omega * 0.2, rel=1e-12)


# -- 3. gyroscopic moment of the spinning wheel ------------------------------------------------

@pytest.mark.parametrize("name, rack", CASES)
def test_spinning_wheel_on_a_yawing_chassis_gives_the_gyroscopic_moment(name, rack):
    """Wheel spinning at p about its axis e (turned to +Y) relative to the carrier, the chassis
    yawing at Omega, travel held (zero rate and acceleration). The wheel's angular velocity is
    Omega z + p e; relative to the chassis nothing moves, so e turns at Omega: de/dt = Omega
    z x e. Euler's equation M = I dw/dt + w x I w with I = I_s e e^T + I_t (1 - e e^T) (the
    wheel is symmetric about its axis) gives for the part in p:
        I (p Omega z x e) + Omega z x I p e + p e x I Omega z = I_s p Omega (z x e),
    at right angles to both axes (e ~ +Y, z: about -X for p Omega > 0). The same rate of change
    of the angular momentum also by central differences of H(t) = R(t) I R(t)^T w(t) along the
    wheel's rotation R(t) = Rz(Omega t) Rot(e, p t). The bearing (its `body` is the wheel, its
    point the wheel centre = the wheel's mass centre) carries that moment on the wheel; the
    chassis gets its opposite plus the moment of the travel actuator's change (it holds the
    travel against the gyroscopic load, at the wheel centre)."""
    from suspension.mechanism import rotation as rodrigues

    c = corner(name)
    omega, p, s = 0.8, 60.0, 0.02
    c.set_inputs({"angvel_z": omega, "rack": rack})
    spinning = c.inverse_dynamics(s, 0.0, 0.0, spin=p)
    still = c.inverse_dynamics(s, 0.0, 0.0, spin=0.0)
    st = station(c, s, rack)
    mech = c.tables.mech
    bearing = c.model.wheel_joint
    assert mech.index[bearing.body] == mech.wheel
    e = c.spin_sign * st.spin_axis
    assert e[1] > 0.9
    inertia = st.inertia[mech.wheel]
    i_spin = e @ inertia @ e
    expected = i_spin * p * omega * np.cross(EZ, e)

    def momentum(t, spin):
        turn = rodrigues(omega * t * EZ)
        R = turn @ rodrigues(spin * t * e)
        return (R @ inertia @ R.T) @ (omega * EZ + spin * (turn @ e))

    h = 1e-5
    rate = [(momentum(h, q) - momentum(-h, q)) / (2 * h) for q in (p, 0.0)]
    assert rate[0] - rate[1] == pytest.approx(expected, abs=1e-8 * np.abs(expected).max())
    assert expected[0] < 0 and abs(expected[0]) > 10.0  # about -X, newton-metres
    tol = (1e-9 if not c.steered else 1e-6) * np.abs(expected).max()
    d_bearing = vec(spinning, f"{bearing.name}.moment") - vec(still, f"{bearing.name}.moment")
    assert np.abs(d_bearing - expected).max() < tol, (d_bearing, expected)
    d_force = vec(spinning, "chassis.force") - vec(still, "chassis.force")
    d_act = spinning["travel_actuator.force"] - still["travel_actuator.force"]
    assert np.abs(d_force - d_act * EZ).max() < tol
    d_moment = vec(spinning, "chassis.moment") - vec(still, "chassis.moment")
    assert np.abs(d_moment - np.cross(st.wheel_centre, d_act * EZ) + expected).max() < tol


# -- 4. acceleration and gravity, and the whole corner's Newton-Euler balance -----------------

@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("acc", [(0.0, 0.0, 2.5), (2.0, -1.5, 1.0)], ids=["vertical", "horizontal"])
def test_chassis_acceleration_acts_like_gravity(name, acc):
    """Einstein's equivalence in motion: a level chassis accelerating at a (chassis axes) under
    gravity g is, for the corner, a chassis at rest under the specific force a + g z. That is
    gravity g' = |a + g z| along -n' on a chassis at rest tilted (roll, pitch) so that its
    world up n' (third row of R) is (a + g z) / g'. The wheel load must be the same in chassis
    axes: external-tyre mode (no road: its geometry would differ on the tilted chassis, and on
    the accelerating one a road following the chassis would need a quadratic hold, where the
    road's is linear), one constant wheel load given in world axes to each (R L); the built-in
    tyre at one instant: tests/test_invariance.py. Spin, a moving rack and 0.2 s of motion; all reactions,
    travel, camber and toe to 1e-9 of their peak (kind floor as in the heave test)."""
    m = model(name)
    a = np.array(acc)
    f = a + m.gravity * EZ
    g2 = float(np.linalg.norm(f))
    up = f / g2
    pitch, roll = -math.asin(up[0]), math.atan2(up[1], up[2])
    moving = corner(name, external_tyre=True)
    tilted = Corner(m.replace(gravity=g2), tables=moving.tables, external_tyre=True)
    R = np.array(frames.euler_to_matrix(roll, pitch, 0.0))
    assert R[2] == pytest.approx(up, abs=1e-15)
    load = np.array([300.0, -200.0, moving.static_tyre_load * g2 / m.gravity])
    torque = np.array([20.0, -60.0, 15.0])

    def world_load(Rw):
        return {**{f"load_f{k}": v for k, v in zip("xyz", Rw @ load)},
                **{f"load_m{k}": v for k, v in zip("xyz", Rw @ torque)}}

    moving.set_inputs({**{f"acc_{k}": v for k, v in zip("xyz", a)}, **world_load(np.eye(3))})
    tilted.set_inputs({"roll": roll, "pitch": pitch, **world_load(R)})
    for c in (moving, tilted):
        c.set_state(travel=0.01, rate=0.2)
        c.set_inputs({"spin": 20.0, "spin_acc": 30.0})
        if c.steered:
            c.set_inputs({"rack": 0.01, "rack_v": 0.05})
    names = list(moving.tables.row_names) + ["travel", "travel_rate", "travel_acc", "toe", "camber"]
    x, y = [], []
    for k in range(1, 201):
        for c, values in ((moving, x), (tilted, y)):
            c.advance(k * 1e-3)
            out = c.evaluate()
            values.append([out[n] for n in names])
    assert moving.inputs["vel_x"] == pytest.approx(a[0] * 0.2, abs=1e-12)  # it did accelerate
    assert np.ptp(np.array(y)[:, names.index("travel")]) > 1e-3  # and the corner moved
    err, worst = peak_error(x, y, names)
    assert err < 1e-9, f"{name}: {worst} differs by {err:.3g} of its peak"


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("tyre", ["built-in", "external"])
def test_whole_corner_newton_euler_balance_in_general_motion(name, tyre):
    """For random states and inputs (tilted, turning and accelerating chassis, spin, a moving
    rack, tyre forces, a wheel load): the chassis resultant (the corner's action on the chassis)
    balances gravity, tyre, wheel load and the bodies' rates of momentum and angular momentum
    about the chassis origin, written here body by body from the exact analysis; the travel
    actuator is idle (free motion). To 1e-9 of the largest term (unsteered) and 1e-6 (steered:
    the tables interpolate the rack polynomially; measured 1e-10 and 5e-8)."""
    c = corner(name, external_tyre=(tyre == "external"))
    rng = np.random.default_rng(11)
    tol = 1e-9 if not c.steered else 1e-6
    for _ in range(8):
        st = set_general_state(c, rng, built_in_tyre=(tyre == "built-in"))
        out = c.evaluate()
        F, M, f_scale, m_scale = newton_euler_residual(c, st, out)
        assert f_scale > 100.0
        assert np.abs(F).max() < tol * f_scale, (F, f_scale)
        assert np.abs(M).max() < tol * m_scale, (M, m_scale)
        assert abs(out["travel_actuator.force"]) < tol * f_scale
        if tyre == "built-in":
            _, _, _, fz = applied_loads(c, st)
            assert out["tyre.force.z"] == pytest.approx(fz, rel=tol, abs=tol * f_scale)


# -- 5. Galilean and yaw invariance ------------------------------------------------------------

def bump_road(t):
    phase = np.clip((t - 0.02) / 0.08, 0.0, 1.0)
    return 0.03 * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))


def rz(angle):
    return np.array(frames.euler_to_matrix(0.0, 0.0, angle))


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("path", ["light", "full"])
def test_constant_horizontal_velocity_and_yaw_change_nothing(name, path):
    """A chassis moving at constant horizontal velocity, yawed, somewhere else on the ground,
    over the same road heights, is an inertial frame like the one at rest: every output in
    chassis axes (reactions, travel, element data, angles) equal to 1e-12 of its peak (kind
    floor as in the heave test), over a bump with a spinning wheel. The world-axes outputs move
    and turn with the chassis: wheel.pos = p0 + Rz(yaw) (v t) + Rz(yaw) (still's relative
    position), wheel.vel = Rz(yaw) (v + still's), angular velocity, axis and rotation turned by
    Rz(yaw), the contact point under the wheel centre at the road height. `light`: the inputs
    the light right-hand side covers (rack held); `full`: tyre forces and a moving rack."""
    still, moving = corner(name), corner(name)
    yaw, v = 2.1, np.array([12.0, -3.0, 0.0])
    p0 = np.array([120.0, -45.0, moving.ride_height])
    moving.set_inputs({"yaw": yaw, "pos_x": p0[0], "pos_y": p0[1], "vel_x": v[0], "vel_y": v[1]})
    common = {"spin": 30.0, "spin_acc": 20.0}
    if path == "full":
        common.update(tyre_fx=800.0, tyre_fy=-500.0)
    if still.steered:
        common.update(rack=0.02, rack_v=0.05 if path == "full" else 0.0)
    world = [n for n in still.output_names if n.startswith(("wheel.", "tyre.contact."))]
    chassis = [n for n in still.output_names if n not in world]
    h, x, y = 1e-3, {n: [] for n in still.output_names}, {n: [] for n in still.output_names}
    for c in (still, moving):
        c.set_inputs(common)
    for k in range(150):
        t = k * h
        for c, rec in ((still, x), (moving, y)):
            c.set_inputs({"road_z": bump_road(t), "road_dz": (bump_road(t + h) - bump_road(t)) / h})
            assert c._hold().light == (path == "light")
            out = c.evaluate()
            for n in c.output_names:
                rec[n].append(out[n])
            c.advance(t + h)
    assert np.ptp(x["travel"]) > 0.01
    err, worst = peak_error(np.array([y[n] for n in chassis]).T, np.array([x[n] for n in chassis]).T, chassis)
    assert err < 1e-12, f"{name}: {worst} changed by {err:.3g} of its peak"
    R = rz(yaw)
    times = np.arange(150) * h
    still_p = np.array([0.0, 0.0, still.ride_height])

    def series(rec, stem):
        return np.array([rec[f"{stem}.{c}"] for c in "xyz"]).T

    expected = {"wheel.pos": p0 + np.outer(times, R @ v) + (series(x, "wheel.pos") - still_p) @ R.T,
                "wheel.vel": (series(x, "wheel.vel") + v) @ R.T,
                "wheel.angvel": series(x, "wheel.angvel") @ R.T, "wheel.axis": series(x, "wheel.axis") @ R.T}
    contact = expected["wheel.pos"].copy()
    contact[:, 2] = series(x, "tyre.contact")[:, 2]
    expected["tyre.contact"] = contact
    for stem, value in expected.items():
        got = series(y, stem)
        assert np.abs(got - value).max() < 1e-12 * max(1.0, np.abs(value).max()), stem
    for k in range(150):
        rot_still = np.array([[x[f"wheel.rotation.{a}{b}"][k] for b in "xyz"] for a in "xyz"])
        rot = np.array([[y[f"wheel.rotation.{a}{b}"][k] for b in "xyz"] for a in "xyz"])
        assert np.abs(rot - R @ rot_still).max() < 1e-12


# -- 6. energy ---------------------------------------------------------------------------------

def undamped(m):
    dampers = {k: dataclasses.replace(d, bump=0.0, rebound=0.0) for k, d in m.dampers.items()}
    return m.replace(dampers=dampers, tyre=dataclasses.replace(m.tyre, damping=0.0))


def spring_potential(law, length):
    """Integral of the force (pushing apart) from the length to the free length."""
    lo, hi = sorted((law.free_length, length))
    kinks = [law.free_length - x for x in (law.curve.x if law.curve else ())]
    kinks += [stop.length for stop in (law.bump, law.rebound) if stop is not None]
    points = [k for k in kinks if lo < k < hi] or None
    sign = 1.0 if length >= law.free_length else -1.0
    return -sign * quad(law, lo, hi, points=points, epsabs=1e-12, epsrel=1e-13, limit=200)[0]


def energy(c, s, sd):
    """Energy in the chassis frame (an inertial frame: constant velocity, no rotation): kinetic
    energy of the motion relative to it, gravity sum m g z_world of the mass centres, springs,
    tyre 0.5 k pen^2 (pen from the wheel centre's world height). Exact analysis at (s, rack)."""
    mech = c.tables.mech
    st = station(c, s)
    n = rotation(c.inputs)[2]
    v, w = st.jv * sd, st.jw * sd
    kinetic = 0.5 * sum(mech.mass[i] * v[i] @ v[i] + w[i] @ st.inertia[i] @ w[i] for i in range(mech.n))
    gravity = c.g * float(mech.mass @ (c.inputs["pos_z"] + st.pose.r[:-1] @ n))
    springs = 0.0
    for el in mech.elements:
        if el.name in c.model.springs:
            springs += spring_potential(SpringLaw(c.model.springs[el.name]), st.element_geometry(el)[3])
    pen = c.inputs["road_z"] - (c.inputs["pos_z"] + n @ st.wheel_centre - c.radius)
    tyre = 0.5 * c.k_t * pen * pen if pen > 0 else 0.0
    return kinetic + gravity + springs + tyre


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("attitude", ["level", "tilted"])
def test_energy_is_conserved_on_a_chassis_moving_at_constant_velocity(name, attitude):
    """No damping (dampers and tyre), no road input, no spin, the rack held off centre on a
    steered corner, the chassis moving at constant horizontal world velocity and yawed (tilted:
    rolled and pitched too, so that gravity has chassis X and Y components and the tyre pushes
    along the world vertical: the general right-hand side). Released 10 mm above its
    equilibrium: over 1 s the energy stays within 1e-6 of the released energy."""
    m = undamped(model(name))
    c = Corner(m, tables=corner(name).tables)
    roll, pitch = (0.04, -0.03) if attitude == "tilted" else (0.0, 0.0)
    R = np.array(frames.euler_to_matrix(roll, pitch, 0.7))
    v = R.T @ [8.0, -3.0, 0.0]  # horizontal in the world
    c.set_inputs({"road_z": -10.0, "roll": roll, "pitch": pitch, "yaw": 0.7,
                  **{f"vel_{k}": x for k, x in zip("xyz", v)}})
    if c.steered:
        c.set_input("rack", 0.6 * c.u_max)
    c.set_input("road_z", place_road(c, station(c, 0.0)))
    assert c._hold().light == (attitude == "level")
    s_eq = c.equilibrium()
    c.set_state(t=0.0, travel=s_eq + 0.01, rate=0.0)
    e_eq, e0 = energy(c, s_eq, 0.0), energy(c, c.s, 0.0)
    assert e0 - e_eq > 0.1  # joules
    drift, travel = [], []
    for k in range(1, 11):
        for j in range(100):
            c.advance(c.t + 1e-3)
            out = c.evaluate()
            assert out["tyre.force.z"] > 0.0
            for law, name_ in zip(c.springs, m.springs):
                assert not any(law.regime(out[f"{name_}.length"])), "a stop touched: not a pure spring system"
            travel.append(c.s)
        drift.append(abs(energy(c, c.s, c.sd) - e0) / (e0 - e_eq))
    assert np.ptp(travel) > 0.015  # it oscillates
    assert c.inputs["pos_z"] == pytest.approx(c.ride_height, abs=1e-12)
    print(f"\n{name} {attitude}: energy drift {max(drift):.3g} of the released energy over 1 s")
    assert max(drift) < 1e-6, f"energy drift {max(drift):.3g} of the released energy"


# -- 7. the light and the general right-hand side, and the equation of motion -----------------

@pytest.mark.parametrize("name", MODEL_NAMES)
def test_light_right_hand_side_is_the_general_one(name):
    """Where the light right-hand side applies (level chassis translating without horizontal
    acceleration, no tyre forces or wheel load, rack held: `Hold.light`), it equals the general
    one (`_rhs_full`) to 1e-12, regime bits included, at random states, inputs and times into
    the hold (the road, spin, chassis height and velocity go on with their rates)."""
    c = corner(name)
    rng = np.random.default_rng(3)
    lo, hi = c.tables.travel
    for _ in range(40):
        values = dict(spin=rng.uniform(-80, 80), spin_acc=rng.uniform(-50, 50),
                      pos_x=rng.uniform(-50, 50), pos_y=rng.uniform(-50, 50),
                      pos_z=c.ride_height + rng.uniform(-0.01, 0.01), yaw=rng.uniform(-3, 3),
                      vel_x=rng.uniform(-20, 20), vel_y=rng.uniform(-5, 5), vel_z=rng.uniform(-0.3, 0.3),
                      acc_z=rng.uniform(-3, 3), road_dz=rng.uniform(-0.5, 0.5))
        if c.steered:
            values["rack"] = rng.uniform(c.u_min, c.u_max)
        c.set_inputs(dict(values, road_z=-1.0))
        c.set_input("road_z", rng.uniform(-0.02, 0.03))
        hold = c._hold()
        assert hold.light
        c._light_rows(hold.u)
        s, sd, tau = rng.uniform(0.8 * lo, 0.8 * hi), rng.uniform(-1.0, 1.0), rng.uniform(0.0, 2e-3)
        light = c._rhs_light(s, sd, tau, hold)
        full = c._rhs_full(s, sd, tau, hold)
        assert light[1] == full[1]
        assert light[0] == pytest.approx(full[0], rel=1e-12, abs=1e-9)
        assert c._rhs(s, sd, tau, hold) == light


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_right_hand_side_is_the_equation_of_motion(name):
    """General inputs (rotation, tilt, horizontal acceleration, tyre forces, a wheel load, a
    moving rack on a steered corner): the integrator's right-hand side equals s'' of the output
    path's load vector (to 1e-12) and s'' from the virtual power of all bodies' Newton-Euler
    residuals (Kane), written here from the exact analysis (kinematics below `kinematics`):
    to 1e-9 of max(|s''|, 1 m/s^2) unsteered, 1e-6 steered (the rack interpolation; measured
    5e-11 and 1e-7)."""
    c = corner(name)
    rng = np.random.default_rng(4)
    tol = 1e-9 if not c.steered else 1e-6
    for _ in range(10):
        st = set_general_state(c, rng)
        hold = c._hold()
        assert not hold.light
        _, x = c.load_vector()
        rhs = c._rhs(c.s, c.sd, 0.0, hold)[0]
        assert rhs == pytest.approx(x[0], rel=1e-12, abs=1e-9)
        kane, mass = kane_travel_acc(c, st)
        assert mass == pytest.approx(c.tables.mass(c.s, c.inputs["rack"]), rel=tol)
        assert abs(rhs - kane) < tol * max(abs(kane), 1.0), (rhs, kane)


# -- 8. wheel state ----------------------------------------------------------------------------

def smooth_motion(c):
    """A chassis turning about a tilted axis, moving and accelerating, the wheel spinning up, the
    rack moving (steered), the travel moving: everything smooth over a few advances."""
    c.set_inputs({"road_z": -10.0, "roll": 0.05, "pitch": -0.04, "yaw": 0.6, "pos_x": 3.0, "pos_y": -2.0,
                  "vel_x": 1.5, "vel_y": -0.5, "vel_z": 0.2, "acc_x": 1.0, "acc_y": 0.5, "acc_z": -0.8,
                  "angvel_x": 0.2, "angvel_y": -0.3, "angvel_z": 0.5, "spin": 25.0, "spin_acc": 40.0})
    if c.steered:
        c.set_inputs({"rack": 0.01, "rack_v": 0.1, "rack_a": -0.5})
    c.set_state(t=0.0, travel=0.01, rate=0.3)
    c.set_input("road_z", place_road(c, station(c)))


def carrier(out):
    return np.array([[out[f"wheel.rotation.{a}{b}"] for b in "xyz"] for a in "xyz"])


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_wheel_state_is_the_motion_of_the_wheel(name):
    """wheel.pos = pos + R wc (wc from the exact analysis); wheel.vel = the central difference of
    wheel.pos over two short advances (1e-6 relative); wheel.rotation (the carrier, without the
    spin) a proper rotation that takes the design spin axis (turned to +Y) to wheel.axis, a unit
    vector, the exact analysis's spin axis turned by R; wheel.angvel = the carrier's angular
    velocity from the central difference of wheel.rotation (dR/dt R^T = [w x]) + spin x
    wheel.axis (1e-6 relative); tyre.contact under the wheel centre at the road height.
    Positions and rotations to 1e-10 (unsteered) and 1e-8 (steered): the tables' accuracy."""
    c = corner(name)
    smooth_motion(c)
    tol_pos = 1e-10 if not c.steered else 1e-8
    h = 1e-5  # central differences: truncation h^2/6 x jerk (wheel hop: ~1e3 m/s^3), rounding 1e-10
    outs, inputs, stations = [], [], []
    for k in range(3):
        if k:
            c.advance(k * h)
        outs.append(dict(c.evaluate()))
        inputs.append(dict(c.inputs))  # as the hold carried them
        stations.append(station(c))
    mid, i_mid, st = outs[1], inputs[1], stations[1]
    R = rotation(i_mid)
    p = np.array([i_mid[f"pos_{k}"] for k in "xyz"])
    assert vec(mid, "wheel.pos") == pytest.approx(p + R @ st.wheel_centre, abs=tol_pos)
    assert vec(mid, "tyre.contact")[:2] == pytest.approx(vec(mid, "wheel.pos")[:2], abs=1e-15)
    assert mid["tyre.contact.z"] == pytest.approx(i_mid["road_z"], abs=1e-15)
    velocity = (vec(outs[2], "wheel.pos") - vec(outs[0], "wheel.pos")) / (2 * h)
    assert np.abs(vec(mid, "wheel.vel") - velocity).max() < 1e-6 * np.linalg.norm(velocity)
    rot = carrier(mid)
    assert rot @ rot.T == pytest.approx(np.eye(3), abs=tol_pos)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=tol_pos)
    axis = vec(mid, "wheel.axis")
    assert np.linalg.norm(axis) == pytest.approx(1.0, abs=tol_pos)
    assert rot @ (c.spin_sign * c.tables.mech.spin_axis0) == pytest.approx(axis, abs=tol_pos)
    assert axis == pytest.approx(R @ (c.spin_sign * st.spin_axis), abs=tol_pos)
    assert rot == pytest.approx(R @ st.pose.R[c.tables.mech.wheel], abs=tol_pos)
    d_rot = (carrier(outs[2]) - carrier(outs[0])) / (2 * h)
    spin_matrix = d_rot @ rot.T
    w_carrier = 0.5 * np.array([spin_matrix[2, 1] - spin_matrix[1, 2], spin_matrix[0, 2] - spin_matrix[2, 0],
                                spin_matrix[1, 0] - spin_matrix[0, 1]])
    assert np.abs(spin_matrix + spin_matrix.T).max() < 1e-6 * np.linalg.norm(w_carrier)  # skew
    expected = w_carrier + i_mid["spin"] * axis
    got = vec(mid, "wheel.angvel")
    assert np.abs(got - expected).max() < 1e-6 * np.linalg.norm(expected), (got, expected)
