"""The chassis block (fmu_src/vehicle/chassis.py): a rigid body moved by its corners.

Each check is against something the block does not compute: closed-form motion, conservation
laws, finite differences of the block's own pose, a hand lever rule, and the recurrence of a
toy co-simulation loop.
"""

import copy
import json
import math

import numpy as np
import pytest

from vehicle.block import BlockError
from vehicle.chassis import Chassis

G = 9.80665
# Chrono's HMMWV chassis (HMMWV_Chassis.cpp, and HMMWV_Chassis.json of current Chrono): mass,
# centroidal moments, no products. The mass centre's height differs between Chrono's versions:
# (0.056, 0, 0.213) in the .cpp and the current JSON (the value the corners' model files quote),
# (0.056, 0, 0.523) in an older JSON. The checks here hold for either; the current one is used.
# Mounts: the suspension frames of HMMWV_Vehicle.json (each corner carries its lateral offset).
HMMWV = {
    "mass": 2086.52,
    "inertia": [1078.52, 2955.66, 3570.20, 0.0, 0.0, 0.0],
    "com": [0.056, 0.0, 0.213],
    "corners": {"fl": [1.688965, 0.0, 0.0], "fr": [1.688965, 0.0, 0.0],
                "rl": [-1.688965, 0.0, 0.0], "rr": [-1.688965, 0.0, 0.0]},
    "gravity": G,
}
# The same body with products of inertia, so that no axis is principal by accident.
SKEW = dict(HMMWV, inertia=[1078.52, 2955.66, 3570.20, 60.0, -150.0, 35.0])


def chassis(data=HMMWV, **values):
    block = Chassis(copy.deepcopy(data))
    for name, value in values.items():
        block.set(name.replace("__", "."), value)
    return block


def vec(out, prefix):
    return np.array([out[f"{prefix}.{k}"] for k in "xyz"])


def rotation(out):
    """R = Rz(yaw) Ry(pitch) Rx(roll) from the block's angle outputs, written out here."""
    r, p, y = out["roll"], out["pitch"], out["yaw"]
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def set_vector(block, prefix, v):
    for k, x in zip("xyz", v):
        block.set(f"{prefix}.{k}", float(x))


def run(block, t_end, h, t0=0.0):
    """Outputs at t0, t0 + h, ... t_end (inputs held)."""
    n = int(round((t_end - t0) / h))
    result = [block.outputs()]
    for k in range(n):
        block.step(t0 + k * h, h)
        result.append(block.outputs())
    return result


# --- signals -------------------------------------------------------------------------------

def test_signals_have_ranges_and_the_listed_names():
    block = chassis()
    names = {s.name for s in block.signals}
    for c in ("fl", "fr", "rl", "rr"):
        for part in ("force", "moment", "pos", "vel", "acc"):
            assert {f"{c}.{part}.{k}" for k in "xyz"} <= names
    for name in ("roll", "pitch", "yaw", "speed", "yaw_rate", "lateral_acc", "longitudinal_acc",
                 "solver.max_step", "initial.yaw", "mass", "gravity", "inertia.xz", "com.z"):
        assert name in names
    for prefix in ("ext.force", "ext.moment", "angvel", "angacc", "cg.pos", "cg.vel", "cg.acc",
                   "ref.pos", "specific_force", "initial.pos", "initial.vel", "initial.angvel"):
        assert {f"{prefix}.{k}" for k in "xyz"} <= names
    coupling = [s for s in block.signals if s.name.startswith("coupling.mass.")]
    assert len(coupling) == 21 and all(s.kind == "fixed" for s in coupling)
    assert {s.unit for s in coupling if s.name[-2:] in ("00", "12")} == {"kg"}
    assert {s.unit for s in coupling if s.name[-2:] in ("33", "45")} == {"kg.m2"}
    assert "kg.m" in next(s for s in coupling if s.name.endswith("04")).description
    for s in block.signals:
        assert s.description
        if s.kind == "output":
            assert s.min is None and s.max is None
        else:
            assert s.min is not None and s.max is not None and s.min <= s.start <= s.max, s.name


# --- closed forms ----------------------------------------------------------------------------

def test_free_fall_is_exact():
    """No corner force: every point falls with g whatever the body's attitude; the
    accelerometer reads nothing."""
    block = chassis(initial__roll=0.1, initial__pitch=-0.05, initial__yaw=3.0, initial__vel__x=12.0,
                    initial__vel__y=-0.7, initial__vel__z=1.5, initial__pos__z=0.6, initial__pos__x=5.0)
    block.initialize(0.0)
    first = block.outputs()
    R0 = rotation(first)
    v0_world = R0 @ vec(first, "cg.vel")
    for k, out in enumerate(run(block, 1.0, 0.01)):
        t = 0.01 * k
        drop = np.array([0.0, 0.0, -0.5 * G * t * t])
        for point in ("cg", "fl", "rr"):
            expected = vec(first, f"{point}.pos") + v0_world * t + drop
            assert np.allclose(vec(out, f"{point}.pos"), expected, rtol=0, atol=1e-12)
            world_acc = rotation(out) @ vec(out, f"{point}.acc" if point != "cg" else "cg.acc")
            assert np.allclose(world_acc, [0.0, 0.0, -G], rtol=0, atol=1e-12)
        assert np.allclose(vec(out, "specific_force"), 0.0, rtol=0, atol=1e-12)
        assert np.allclose(rotation(out) @ vec(out, "cg.vel"), v0_world + [0, 0, -G * t], rtol=0, atol=1e-12)
        assert (out["roll"], out["pitch"]) == pytest.approx((0.1, -0.05), abs=1e-14)
        assert out["yaw"] == pytest.approx(3.0, abs=1e-14)
        assert np.allclose(vec(out, "angvel"), 0.0, atol=0) and np.allclose(vec(out, "angacc"), 0.0, atol=1e-15)


def test_constant_force_follows_the_parabola():
    """A constant force at the mass centre on a body that does not turn: x = x0 + v0 t + a t²/2."""
    force = np.array([3000.0, -1200.0, 25000.0])
    block = chassis(initial__vel__x=8.0, initial__pitch=0.02, initial__yaw=-1.0)
    set_vector(block, "ext.force", force)
    block.initialize(0.0)
    first = block.outputs()
    R0 = rotation(first)
    acc_world = R0 @ force / HMMWV["mass"] + [0.0, 0.0, -G]
    assert np.allclose(R0 @ vec(first, "cg.acc"), acc_world, rtol=0, atol=1e-12)
    assert first["longitudinal_acc"] == pytest.approx(force[0] / HMMWV["mass"] - (R0.T @ [0, 0, G])[0], abs=1e-12)
    assert np.allclose(vec(first, "specific_force"), force / HMMWV["mass"], rtol=0, atol=1e-12)
    v0 = R0 @ vec(first, "cg.vel")
    for k, out in enumerate(run(block, 2.0, 0.05)):
        t = 0.05 * k
        assert np.allclose(vec(out, "cg.pos"), vec(first, "cg.pos") + v0 * t + 0.5 * acc_world * t * t,
                           rtol=0, atol=1e-11)
        assert out["speed"] == pytest.approx(8.0 + (R0.T @ acc_world)[0] * t, abs=1e-11)


def test_constant_yaw_moment_turns_the_body_quadratically():
    """A constant moment about a principal axis, no gravity: yaw = ½ (M/I) t², through ±π and
    beyond (the yaw output counts turns)."""
    izz = HMMWV["inertia"][2]
    block = chassis(dict(HMMWV, gravity=0.0), ext__moment__z=2.0 * izz)  # 2 rad/s2
    block.initialize(0.0)
    for k, out in enumerate(run(block, 2.5, 0.01)):
        t = 0.01 * k
        assert out["yaw"] == pytest.approx(t * t, abs=1e-10)
        assert out["angvel.z"] == pytest.approx(2.0 * t, abs=1e-11)
        assert out["angacc.z"] == pytest.approx(2.0, abs=1e-12)
        assert abs(out["roll"]) < 1e-12 and abs(out["pitch"]) < 1e-12
    assert out["yaw"] > 2.0 * math.pi - 0.1


def test_a_corner_force_acts_at_its_mount():
    """A vertical force F at the front mount, worked by hand: the mass centre gains F/m, and the
    body pitches nose-up (negative pitch, ISO) with −(x_mount − x_G) F / Iyy; a corner's own
    moment adds to the moment about G unchanged."""
    block = chassis(dict(HMMWV, gravity=0.0))
    block.initialize(0.0)
    block.set("fl.force.z", 5000.0)
    block.set("rr.moment.x", 300.0)
    out = block.outputs()  # outputs use the current inputs
    arm_x = 1.688965 - 0.056
    assert out["cg.acc.z"] == pytest.approx(5000.0 / 2086.52, rel=1e-14)
    assert out["angacc.y"] == pytest.approx(-arm_x * 5000.0 / 2955.66, rel=1e-14)
    assert out["angacc.x"] == pytest.approx(300.0 / 1078.52, rel=1e-14)
    assert abs(out["angacc.z"]) < 1e-15 and abs(out["cg.acc.x"]) < 1e-15
    # The front mount rises with the mass centre plus the pitch: a + α × r.
    assert out["fl.acc.z"] == pytest.approx(5000.0 / 2086.52 + arm_x ** 2 * 5000.0 / 2955.66, rel=1e-13)


# --- conservation ---------------------------------------------------------------------------

def _principal(data):
    ixx, iyy, izz, ixy, ixz, iyz = data["inertia"]
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    moments, axes = np.linalg.eigh(inertia)
    return inertia, moments, axes


@pytest.mark.parametrize("case", ["near_major", "intermediate"])
def test_torque_free_spin_conserves_energy_and_momentum(case):
    """No load, no gravity, an asymmetric body with products of inertia: kinetic energy and the
    world-frame angular momentum stay constant; about the intermediate axis the body tumbles."""
    data = dict(SKEW, gravity=0.0)
    inertia, moments, axes = _principal(data)
    if case == "near_major":
        w0 = np.array([0.4, -0.3, 1.6])
    else:
        w0 = 2.0 * axes[:, 1] + 0.02 * axes[:, 0]
    block = chassis(data, initial__yaw=0.4, initial__roll=-0.2)
    set_vector(block, "initial.angvel", w0)
    block.initialize(0.0)
    outs = run(block, 10.0, 0.05)
    energy, momentum, along_mid = [], [], []
    for out in outs:
        w = vec(out, "angvel")
        energy.append(0.5 * w @ inertia @ w)
        momentum.append(rotation(out) @ inertia @ w)
        along_mid.append(w @ axes[:, 1])
    energy, momentum = np.array(energy), np.array(momentum)
    assert np.max(np.abs(energy / energy[0] - 1.0)) < 1e-9
    assert np.max(np.linalg.norm(momentum - momentum[0], axis=1)) / np.linalg.norm(momentum[0]) < 1e-9
    if case == "intermediate":
        assert min(along_mid) < -1.5 and max(along_mid) > 1.5  # it does flip over


# --- kinematics against finite differences --------------------------------------------------

def _fd1(f, d):
    """First derivative at the middle of 5 samples d apart (error d^4 f^(5)/30)."""
    return (f[0] - 8.0 * f[1] + 8.0 * f[3] - f[4]) / (12.0 * d)


def _fd2(f, d):
    """Second derivative at the middle of 5 samples (error d^4 f^(6)/90)."""
    return (-f[0] + 16.0 * f[1] - 30.0 * f[2] + 16.0 * f[3] - f[4]) / (12.0 * d * d)


def test_corner_kinematics_match_finite_differences_of_the_pose():
    """A general motion (spinning, yawing, falling, loaded at every corner): each corner's and the
    mass centre's velocity and acceleration outputs equal the derivatives of their world
    positions (rotated into chassis axes by R from the angle outputs), the angular velocity that
    of R (Rᵀ Ṙ = [ω]×), the angular acceleration that of ω."""
    block = chassis(SKEW, initial__roll=0.05, initial__pitch=-0.03, initial__yaw=2.9,
                    initial__vel__x=12.0, initial__vel__y=0.5, initial__vel__z=0.2,
                    initial__angvel__x=0.3, initial__angvel__y=-0.2, initial__angvel__z=0.6)
    loads = {"fl": (900.0, -2500.0, 6000.0), "fr": (-400.0, 1800.0, 4500.0),
             "rl": (300.0, 700.0, 5200.0), "rr": (0.0, -900.0, 4800.0)}
    for c, f in loads.items():
        set_vector(block, f"{c}.force", f)
        set_vector(block, f"{c}.moment", (40.0, -25.0, 60.0))
    block.initialize(0.0)
    d = 0.01
    outs = run(block, 0.6, d)
    worst = 0.0
    for i in range(2, len(outs) - 2):
        window = outs[i - 2:i + 3]
        R = rotation(outs[i])
        for point in ("fl", "fr", "rl", "rr", "cg"):
            pos = [vec(o, f"{point}.pos") for o in window]
            vel = R.T @ _fd1(pos, d)
            acc = R.T @ _fd2(pos, d)
            err_v = np.abs(vel - vec(outs[i], f"{point}.vel")).max()
            err_a = np.abs(acc - vec(outs[i], f"{point}.acc")).max()
            worst = max(worst, err_v, err_a)
            assert err_v < 1e-8 and err_a < 2e-7, (point, i, err_v, err_a)
        S = R.T @ _fd1([rotation(o) for o in window], d)
        assert np.abs(S + S.T).max() < 1e-8  # skew, as Rᵀ Ṙ must be
        assert np.allclose([S[2, 1], S[0, 2], S[1, 0]], vec(outs[i], "angvel"), rtol=0, atol=1e-8)
        alpha = _fd1([vec(o, "angvel") for o in window], d)
        assert np.allclose(alpha, vec(outs[i], "angacc"), rtol=0, atol=1e-8)
    assert abs(outs[-1]["yaw"] - 2.9) > 0.25  # it did turn, through +π


def test_yaw_through_pi_and_many_turns_stays_continuous():
    """The state is a quaternion: yaw 3 rad is nothing special; the output keeps counting."""
    data = dict(HMMWV, gravity=0.0)  # products zero: spinning about Z stays about Z
    block = chassis(data, initial__yaw=3.0, initial__angvel__z=0.5, initial__vel__x=10.0)
    block.initialize(0.0)
    for k, out in enumerate(run(block, 2.0, 0.01)):
        assert out["yaw"] == pytest.approx(3.0 + 0.005 * k, abs=1e-12)
    # Pure translation at yaw 3 moves along (cos 3, sin 3); started after many turns (100 rad).
    for yaw in (3.0, -3.0, 100.0):
        block = chassis(data, initial__yaw=yaw, initial__vel__x=10.0)
        block.initialize(0.0)
        out = run(block, 1.0, 0.1)[-1]
        assert out["yaw"] == pytest.approx(yaw, abs=1e-12)
        assert out["ref.pos.x"] == pytest.approx(10.0 * math.cos(yaw), abs=1e-12)
        assert out["ref.pos.y"] == pytest.approx(10.0 * math.sin(yaw), abs=1e-12)
    # Turning the other way, 3 turns in 6 s.
    block = chassis(data, initial__angvel__z=-math.pi)
    block.initialize(0.0)
    assert run(block, 6.0, 0.05)[-1]["yaw"] == pytest.approx(-6.0 * math.pi, abs=1e-10)


# --- statics --------------------------------------------------------------------------------

def test_static_balance_nothing_moves():
    """Four corners carry m g / 4 each at mounts symmetric about the mass centre; and the HMMWV's
    real mounts carry the axle loads of the lever rule: nothing moves."""
    com = HMMWV["com"]
    symmetric = dict(HMMWV, corners={name: [com[0] + sx * 1.5, com[1] + sy * 0.8, 0.0]
                                     for name, sx, sy in (("fl", 1, 1), ("fr", 1, -1), ("rl", -1, 1), ("rr", -1, -1))})
    mg = HMMWV["mass"] * G
    front, rear = 1.688965 - 0.056, 1.688965 + 0.056  # mass centre to the front and rear mounts
    lever = {"fl": mg * rear / (front + rear) / 2, "fr": mg * rear / (front + rear) / 2,
             "rl": mg * front / (front + rear) / 2, "rr": mg * front / (front + rear) / 2}
    for data, loads in ((symmetric, dict.fromkeys(symmetric["corners"], mg / 4)), (HMMWV, lever)):
        block = chassis(data, initial__pos__z=0.5, initial__yaw=3.0)
        for c, fz in loads.items():
            block.set(f"{c}.force.z", fz)
        block.initialize(0.0)
        first = block.outputs()
        for out in run(block, 2.0, 0.02):
            for name, value in out.items():
                if name.startswith("specific_force"):
                    continue
                assert value == pytest.approx(first[name], abs=1e-10), name
            assert np.allclose(vec(out, "cg.acc"), 0.0, atol=1e-12)
            assert np.allclose(vec(out, "angacc"), 0.0, atol=1e-12)
            assert np.allclose(vec(out, "specific_force"), [0.0, 0.0, G], atol=1e-12)


# --- the algebraic loop ---------------------------------------------------------------------

def jacobi_toy(ratio, coupled, steps, h=1e-3, delay=1):
    """A chassis and a fake corner that is pure inertia, F = −m_c a_given + F0, on one mount at
    the mass centre, stepped by a Jacobi master: read every output, then set every input, then
    step both. Returns the chassis's acceleration at each communication point and the coupled
    answer F0 / (M + m_c)."""
    M = 1000.0
    m_c = ratio * M
    block = chassis({"mass": M, "inertia": [100.0, 120.0, 140.0, 0, 0, 0], "com": [0.0, 0.0, 0.0],
                     "corners": {"c": [0.0, 0.0, 0.0]}, "gravity": 0.0})
    if coupled:
        for i in range(3):
            block.set(f"coupling.mass.m{i}{i}", m_c)
    block.set("coupling.delay", delay)
    f0 = np.array([800.0, -300.0, 500.0])
    block.initialize(0.0)
    a_given = np.zeros(3)  # the corner's acceleration input
    history = []
    for k in range(steps):
        a_out = vec(block.outputs(), "c.acc")
        force = -m_c * a_given + f0  # the corner's output, from its held input
        set_vector(block, "c.force", force)
        a_given = a_out
        block.step(k * h, h)
        history.append(a_out)
    return np.array(history), f0 / (M + m_c)


def _envelope_ratio(errors, start, length, span):
    """Per-step decay (growth) of the error envelope: the oscillating error's largest value over
    a window, compared `span` steps later."""
    a = np.abs(errors[start:start + length]).max()
    b = np.abs(errors[start + span:start + span + length]).max()
    return (b / a) ** (1.0 / span)


@pytest.mark.parametrize("ratio", [0.5, 1.5])
def test_apparent_mass_makes_the_jacobi_loop_converge(ratio):
    """coupling.delay = 1, a Jacobi master's: the correction cancels the loop, the coupled
    answer is reached at the second communication point and kept."""
    steps = 200
    acc, answer = jacobi_toy(ratio, coupled=True, steps=steps)
    errors = np.linalg.norm(acc - answer, axis=1)
    assert np.all(errors[2:] < 1e-12 * np.linalg.norm(answer)), errors[:5]
    print(f"m_c = {ratio} M, with M_a and delay 1: |a - F0/(M+m_c)| from {errors[0]:.3g} to "
          f"{errors[2]:.3g} m/s2 at the second step")


@pytest.mark.parametrize("ratio", [0.5, 1.5])
def test_apparent_mass_with_the_wrong_delay_still_converges(ratio):
    """coupling.delay = 0 under a Jacobi master: the reference is a step late; the loop still
    converges, at the docstring's |z| = sqrt(M_a / (M + M_a)) per step."""
    steps = 200
    acc, answer = jacobi_toy(ratio, coupled=True, steps=steps, delay=0)
    errors = np.linalg.norm(acc - answer, axis=1)
    assert errors[-1] < 1e-12 * np.linalg.norm(answer)
    assert _envelope_ratio(errors, 10, 6, 40) == pytest.approx(math.sqrt(ratio / (1.0 + ratio)), rel=0.03)


@pytest.mark.parametrize("ratio", [0.5, 1.5])
def test_plain_lag_diverges_when_the_corners_outweigh_the_body(ratio):
    steps = 120
    acc, answer = jacobi_toy(ratio, coupled=False, steps=steps)
    errors = np.linalg.norm(acc - answer, axis=1)
    # The plain lag: z^2 = -m_c / M.
    assert _envelope_ratio(errors, 10, 6, 40) == pytest.approx(math.sqrt(ratio), rel=0.03)
    if ratio > 1.0:
        assert errors[-1] > 1e8 * errors[0]
    else:
        assert errors[-1] < 1e-12 * np.linalg.norm(answer)  # below the body's mass it converges
    print(f"m_c = {ratio} M, plain lag: |a - F0/(M+m_c)| from {errors[0]:.3g} to {errors[-1]:.3g} m/s2 "
          f"in {steps} steps")


def _point_mass_apparent(m, r):
    """The 6x6 apparent mass about G of a point mass m at arm r (kinetic energy ½ m |a + α × r|²)."""
    rx = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
    top = np.hstack([m * np.eye(3), -m * rx])
    return np.vstack([top, np.hstack([m * rx, -m * rx @ rx])])


@pytest.mark.parametrize("coupled", [True, False])
def test_apparent_mass_stabilises_rotation_too(coupled):
    """A fake corner that is a point mass of half the body's mass 0.62 m from G (F = −m a_O + F0
    at its own origin, no moment): the translation alone would converge, but its rotational
    inertia about G outweighs the body's. With the 6x6 M_a the lagged loop converges to the
    combined body's acceleration (solved here from Newton–Euler of body + point mass); without,
    it diverges."""
    M, m = 1000.0, 500.0
    arm = np.array([0.5, 0.3, -0.2])
    f0 = np.array([200.0, 600.0, -400.0])
    inertia = np.diag([100.0, 120.0, 140.0])
    block = chassis({"mass": M, "inertia": [100.0, 120.0, 140.0, 0, 0, 0], "com": [0.0, 0.0, 0.0],
                     "corners": {"c": arm.tolist()}, "gravity": 0.0})
    if coupled:
        apparent = _point_mass_apparent(m, arm)
        for i in range(6):
            for j in range(i, 6):
                block.set(f"coupling.mass.m{i}{j}", apparent[i, j])
    block.initialize(0.0)
    a_given = np.zeros(3)
    h = 1e-3
    history = []
    for k in range(150 if coupled else 40):  # uncoupled, 40 steps take it past 1e5 x its start
        out = block.outputs()
        force = -m * a_given + f0
        set_vector(block, "c.force", force)
        a_given = vec(out, "c.acc")
        block.step(k * h, h)
        history.append(np.concatenate([vec(out, "cg.acc"), vec(out, "angacc")]))
    history = np.array(history)
    # The step-to-step oscillation: the third difference (the smooth motion's is ~1e-11 here).
    jumps = np.linalg.norm(np.diff(history, n=3, axis=0), axis=1)
    if not coupled:
        assert jumps[-1] > 1e5 * jumps[0]
        return
    # The combined body: M a = F0 − m a_O, I α + ω × I ω = r × (F0 − m a_O),
    # a_O = a + α × r + ω × (ω × r).
    w = vec(block.outputs(), "angvel")
    rx = np.array([[0, -arm[2], arm[1]], [arm[2], 0, -arm[0]], [-arm[1], arm[0], 0]])
    centripetal = np.cross(w, np.cross(w, arm))
    lhs = np.zeros((6, 6))
    lhs[:3, :3] = (M + m) * np.eye(3)
    lhs[:3, 3:] = -m * rx
    lhs[3:, :3] = m * rx
    lhs[3:, 3:] = inertia - m * rx @ rx
    rhs = np.concatenate([f0 - m * centripetal, np.cross(arm, f0 - m * centripetal) - np.cross(w, inertia @ w)])
    expected = np.linalg.solve(lhs, rhs)
    got = np.concatenate([vec(block.outputs(), "cg.acc"), vec(block.outputs(), "angacc")])
    assert jumps[-1] < 1e-9 * np.linalg.norm(expected)
    # The loop lags by a step while ω grows: agreement to the change over a few steps.
    assert np.linalg.norm(got - expected) < 1e-3 * np.linalg.norm(expected)


@pytest.mark.parametrize("delay", [0, 1])
def test_coupling_only_lags_by_a_step(delay):
    """Loads that do not depend on the acceleration: the correction's effect is the lag of a_ref
    behind a state-dependent acceleration (gravity turning with the pitching body), first order
    in the communication step: halving the step halves it. a_ref lags by delay + 1 steps, so the
    bound on the difference is (delay + 1) x 1e-4 of the acceleration."""
    def final(coupled, h):
        block = chassis(initial__vel__x=10.0)
        block.set("coupling.delay", delay)
        if coupled:
            for i in range(6):
                block.set(f"coupling.mass.m{i}{i}", 300.0)
        block.set("fl.force.z", 4000.0)
        block.initialize(0.0)
        return run(block, 0.5, h)[-1]

    plain = final(False, 0.001)
    differences = []
    for h in (0.001, 0.0005):
        coupled = final(True, h)
        differences.append(abs(coupled["cg.acc.z"] - plain["cg.acc.z"]))
        assert coupled["pitch"] == pytest.approx(plain["pitch"], rel=1e-4)
        assert coupled["angacc.y"] == pytest.approx(plain["angacc.y"], rel=1e-4)
    assert differences[0] < (delay + 1) * 1e-4 * abs(plain["cg.acc.z"])
    assert differences[0] / differences[1] == pytest.approx(2.0, rel=0.05)


# --- state, data ----------------------------------------------------------------------------

def test_state_restore_is_bit_identical():
    def drive(block, k):
        block.set("fl.force.z", 5000.0 + 800.0 * math.sin(0.05 * k))
        block.set("rr.force.y", -600.0 * math.cos(0.03 * k))
        block.set("ext.moment.z", 150.0)

    block = chassis(SKEW, initial__vel__x=15.0, initial__angvel__x=0.2, initial__yaw=3.1)
    for i in range(6):
        block.set(f"coupling.mass.m{i}{i}", 120.0)
    block.set("coupling.mass.m04", 30.0)
    block.initialize(0.0)
    h = 0.004
    for k in range(100):
        drive(block, k)
        block.step(k * h, h)
    saved = json.loads(json.dumps(block.state()))
    values = dict(block.values)
    first = []
    for k in range(100, 250):
        drive(block, k)
        block.step(k * h, h)
        first.append(block.outputs())
    # A fresh instance, never initialized: values and state restored (values after the state).
    other = chassis(SKEW)
    other.restore(saved)
    other.values.update(values)
    for k, expected in zip(range(100, 250), first):
        drive(other, k)
        other.step(k * h, h)
        assert other.outputs() == expected  # bit for bit
    # The same instance, restored back in time.
    block.restore(saved)
    block.values.update(values)
    for k, expected in zip(range(100, 250), first):
        drive(block, k)
        block.step(k * h, h)
    assert block.outputs() == first[-1]


@pytest.mark.parametrize("change, words", [
    ({"mass": -5.0}, ["mass", "-5.0", "limit 1.0"]),
    ({"mass": "heavy"}, ["mass", "heavy", "number"]),
    ({"gravity": 250.0}, ["gravity", "250.0", "100.0"]),
    ({"inertia": [100.0, 100.0, 300.0, 0, 0, 0]}, ["inertia", "triangle", "300"]),
    ({"inertia": [100.0, 100.0, 100.0, 150.0, 0, 0]}, ["inertia", "positive definite"]),
    ({"inertia": [100.0, 100.0]}, ["inertia", "6 numbers"]),
    ({"inertia": [0.0, 100.0, 100.0, 0, 0, 0]}, ["inertia[0]", "0.0", "0.001"]),
    ({"com": [0.0, 0.0, float("nan")]}, ["com[2]", "nan", "finite"]),
    ({"com": [25.0, 0.0, 0.0]}, ["com[0]", "25.0", "10.0"]),
    ({"corners": {"front.left": [1.0, 0.0, 0.0]}}, ["front.left", "letters"]),
    ({"corners": {"cg": [1.0, 0.0, 0.0]}}, ["cg.pos.x", "twice"]),
    ({"corners": {"fl": [1.0, 0.0]}}, ["corners['fl']", "3 numbers"]),
    ({"corners": [[1.0, 0.0, 0.0]]}, ["corners", "dict"]),
    ({"wheelbase": 3.0}, ["unknown key", "wheelbase"]),
])
def test_bad_data_is_named(change, words):
    data = dict(copy.deepcopy(HMMWV), **change)
    with pytest.raises(BlockError) as error:
        Chassis(data)
    for word in words:
        assert word in str(error.value)


def test_missing_data_and_bad_parameters_are_named():
    data = copy.deepcopy(HMMWV)
    del data["com"]
    with pytest.raises(BlockError, match="'com' is missing"):
        Chassis(data)
    block = chassis(coupling__mass__m00=100.0, coupling__mass__m11=100.0, coupling__mass__m01=300.0)
    with pytest.raises(BlockError, match=r"coupling\.mass.*eigenvalue -200.*positive semi-definite"):
        block.initialize(0.0)
    block = chassis(inertia__zz=5000.0)
    with pytest.raises(BlockError, match=r"inertia\..*5000.*triangle"):
        block.initialize(0.0)
    block = chassis()
    with pytest.raises(BlockError, match="before initialize"):
        block.step(0.0, 0.001)
    block.initialize(0.0)
    with pytest.raises(BlockError, match="h = -0.001"):
        block.step(0.0, -0.001)
    with pytest.raises(BlockError, match="finite"):
        block.set("fl.force.z", float("inf"))
    with pytest.raises(BlockError, match="'y'"):
        block.restore({"ready": True, "y": [0.0] * 12, "turns": 0, "a_ref": [0.0] * 6, "a_end": [0.0] * 6})
