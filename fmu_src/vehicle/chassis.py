"""The chassis block: one rigid body moved by the forces of its corners.

Newton–Euler about the mass centre G, in chassis axes (X forward, Y left, Z up):

    m (v̇ + ω × v) = F + m Rᵀ g          v: velocity of G, chassis axes; g = (0, 0, −gravity) world
    I ω̇ + ω × (I ω) = M                 M: moment about G

F and M collect every corner's force and moment (a corner gives its moment about its own origin
O_i, so M adds (r_i − r_G) × F_i) and the optional external load at G. R = Rz(yaw) Ry(pitch)
Rx(roll) takes chassis components to world components (ISO 8855, as the corners take it).

The state is the world position of the chassis reference origin, a unit quaternion for the
orientation (renormalised after every internal step), v and ω. Roll, pitch and yaw are outputs
only, never integrated, so nothing degenerates at any yaw; the yaw output is unwrapped (it
counts whole turns, as the corners' `chassis.yaw` input, up to 1e6 rad, expects).

**The algebraic loop and the apparent mass.** A corner's force contains its unsprung inertia:
it depends on the acceleration the chassis gave it. A master that does not iterate couples the
two with a lag. Consider a corner that is pure inertia, F = −M_a a_given + F0, and a Jacobi
master (both blocks step from the same communication point with the other's outputs of that
point; outputs are read before the new inputs are set). With the plain lag the chassis output
is a_{k+1} = F_k / M_rb and F_k = −M_a a_{k−1} + F0, so a_{k+1} = −(M_a/M_rb) a_{k−1} + F0/M_rb:
the loop gain is −M_a/M_rb, the characteristic roots z² = −M_a/M_rb, unstable as soon as the
corners' apparent mass exceeds the body's (a light body on heavy corners, or a rotation axis
about which the wheels' inertia outweighs the body's).

The remedy used here: over a step the chassis models the held corner force as
F_held − M_a (a(τ) − a_ref), where M_a is the corners' apparent mass (6×6, symmetric, about G in
chassis axes; given by whoever assembles the vehicle as the parameters `coupling.mass.m<i><j>`)
and a_ref the acceleration the chassis output at the start of the step. Each stage solves

    (M_rb + M_a) a = F_rb(state) + F_held + M_a a_ref,      a = (acceleration of G, ω̇)

(F_rb: gravity and −ω × Iω). On the toy loop this gives (M_rb + M_a) a_{k+1} = M_a a_k −
M_a a_{k−1} + F0: the characteristic roots satisfy (M_rb + M_a) z² − M_a z + M_a = 0, a complex
pair with |z|² = M_a / (M_rb + M_a) < 1 for any M_a ≥ 0 (for matrices: per generalised
eigenvalue of the pair), and the fixed point is the coupled answer F0 / (M_rb + M_a). A
Gauss–Seidel master that steps the corners first gives the chassis a force computed from
exactly a_ref, and the correction is then exact in one step. When the loop has converged
(a = a_ref) the correction vanishes: it changes the transient, never the coupled solution.
With M_a = 0 this is the plain lagged coupling. (tests/test_chassis_body.py runs the toy: the
measured decay per step is the |z| above.)

Which a_ref: the acceleration the corners' held forces were computed from, which depends on
the master (fixed parameter `coupling.delay`, in communication steps):
- 1 (the default: a Jacobi master such as libcosim's fixed-step algorithm, or fmpy's master
  with algorithm "jacobi"): at each communication point every FMU's output was computed before
  any input was set, so the corners' forces set now were computed from the acceleration the
  chassis output one communication point earlier. a_ref = that output: the correction then
  cancels the corners' inertia exactly (the loop gain of the linear part is 0).
- 0 (a Gauss–Seidel master that steps the chassis before the corners): the corners stepped
  with the acceleration the chassis output at the start of this step: a_ref = that output.
With the wrong delay the correction still converges (|z|^2 = M_a / (M_rb + M_a) above) but no
longer cancels the loop.
The accelerations are those at the communication points, computed with the inputs held over
the step that ended there (what a master reads before it sets new inputs). At `initialize` it is the plain dynamics M_rb⁻¹ (F_rb + F) with the start inputs,
the fixed point of the corrected equation.

Integration: classical RK4, the loads held over the communication step, internal steps
no longer than `solver.max_step` (≤ 1 ms).
"""

from __future__ import annotations

import math
import re

import numpy as np

from .block import Block, BlockError, Signal

AXES = "chassis axes (X forward, Y left, Z up)"

# Limits beyond which a value is absurd for a road vehicle (assumed, with the reason; positions,
# angles and rates as the corner FMUs' inputs, so that whatever the chassis accepts at its start
# a corner accepts too).
FORCE_MAX = 1.0e6  # N: 50 g on a 2 t vehicle
MOMENT_MAX = 1.0e6  # N.m: that force at a 1 m arm
POS_MAX = 1.0e7  # m: a quarter of the Earth's circumference
HEIGHT_MAX = 1.0e4  # m: no road is 10 km below or above sea level
SPEED_MAX = 200.0  # m/s: 720 km/h
ANGVEL_MAX = 100.0  # rad/s: a vehicle tumbling at 16 turns a second
YAW_MAX = 1.0e6  # rad: yaw accumulates while turning: a day of circling
MASS_RANGE = (1.0, 1.0e5)  # kg: a body of less than 1 kg carries no corner; 100 t is no road vehicle
INERTIA_RANGE = (1.0e-3, 1.0e6)  # kg.m2: principal moments; 1e6 is a 100 t body 10 m across
COM_MAX = 10.0  # m: a mass centre or a mount 10 m from the reference origin is another vehicle
GRAVITY_RANGE = (0.0, 100.0)  # m/s2: 0 for tests in free space; ten times the Earth's
COUPLING_MAX = 1.0e5  # kg, kg.m, kg.m2: an apparent mass beyond 100 t is no set of corners
MAX_STEP_RANGE = (1.0e-6, 1.0e-3)  # s: internal steps no longer than 1 ms

INERTIA_KEYS = ("xx", "yy", "zz", "xy", "xz", "yz")
COUPLING_ROWS = ("acceleration of G along X", "acceleration of G along Y", "acceleration of G along Z",
                 "angular acceleration about X", "angular acceleration about Y", "angular acceleration about Z")
NAME_RULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


# --- small rigid-body helpers -------------------------------------------------------------
# The hot path works on tuples of floats: on 3-vectors plain Python is several times faster
# than numpy (whose per-call overhead dominates on arrays this small).

def cross(a, b):
    """a × b for 3-vectors."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def matvec(M, v):
    """M v for a 3x3 matrix given as rows."""
    (a, b, c), (d, e, f), (g, h, i) = M
    return (a * v[0] + b * v[1] + c * v[2], d * v[0] + e * v[1] + f * v[2], g * v[0] + h * v[1] + i * v[2])


def matTvec(M, v):
    """Mᵀ v for a 3x3 matrix given as rows."""
    return (M[0][0] * v[0] + M[1][0] * v[1] + M[2][0] * v[2],
            M[0][1] * v[0] + M[1][1] * v[1] + M[2][1] * v[2],
            M[0][2] * v[0] + M[1][2] * v[1] + M[2][2] * v[2])


def euler_quaternion(roll, pitch, yaw):
    """The unit quaternion (w, x, y, z) of Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr)


def quaternion_matrix(q):
    """The rotation matrix (rows) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return ((1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
            (2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
            (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)))


def matrix_euler(R):
    """(roll, pitch, yaw) of R = Rz Ry Rx, pitch in [−π/2, π/2], roll and yaw in [−π, π]."""
    roll = math.atan2(R[2][1], R[2][2])
    pitch = math.atan2(-R[2][0], math.hypot(R[2][1], R[2][2]))
    yaw = math.atan2(R[1][0], R[0][0])
    return roll, pitch, yaw


def inertia_matrix(ixx, iyy, izz, ixy, ixz, iyz):
    """The inertia tensor; products are its off-diagonal entries (as in the corners' model files)."""
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def check_inertia(I, where):
    """A rigid body's inertia: symmetric positive definite, each principal moment at most the
    sum of the other two (the triangle inequality; equality is a flat body)."""
    moments = np.linalg.eigvalsh(I)
    if moments[0] <= 0.0:
        raise BlockError(f"{where}: principal moments {moments.round(6).tolist()} kg.m2: "
                         "the inertia must be positive definite")
    if moments[2] > (moments[0] + moments[1]) * (1.0 + 1e-12):
        raise BlockError(f"{where}: principal moments {moments.round(6).tolist()} kg.m2 break the "
                         f"triangle inequality ({moments[2]:.6g} > {moments[0]:.6g} + {moments[1]:.6g}): "
                         "no rigid body has them")


# --- constructor data ----------------------------------------------------------------------

def _number(key, value, lo=None, hi=None, unit=""):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise BlockError(f"chassis data {key} = {value!r}: must be a number") from None
    if not math.isfinite(x):
        raise BlockError(f"chassis data {key} = {x}: must be finite")
    if lo is not None and x < lo:
        raise BlockError(f"chassis data {key} = {x} {unit}: below the limit {lo} {unit}")
    if hi is not None and x > hi:
        raise BlockError(f"chassis data {key} = {x} {unit}: above the limit {hi} {unit}")
    return x


def _vector(key, value, n, lo, hi, unit):
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != n:
        raise BlockError(f"chassis data {key} = {value!r}: must be a list of {n} numbers [{unit}]")
    return [_number(f"{key}[{i}]", v, lo, hi, unit) for i, v in enumerate(value)]


def check_data(data):
    """The chassis data, checked: a plain dict of floats (and the ordered corners)."""
    if not isinstance(data, dict):
        raise BlockError(f"chassis data must be a dict, not {type(data).__name__}")
    known = {"mass", "inertia", "com", "corners", "gravity"}
    for key in data:
        if key not in known:
            raise BlockError(f"chassis data: unknown key {key!r} (known: {sorted(known)})")
    for key in ("mass", "inertia", "com", "corners"):
        if key not in data:
            raise BlockError(f"chassis data: {key!r} is missing")
    mass = _number("mass", data["mass"], *MASS_RANGE, "kg")
    inertia = _vector("inertia", data["inertia"], 6, -INERTIA_RANGE[1], INERTIA_RANGE[1], "kg.m2")
    for i in range(3):
        _number(f"inertia[{i}]", inertia[i], *INERTIA_RANGE, "kg.m2")
    check_inertia(inertia_matrix(*inertia), f"chassis data inertia = {inertia}")
    com = _vector("com", data["com"], 3, -COM_MAX, COM_MAX, "m")
    gravity = _number("gravity", data.get("gravity", 9.80665), *GRAVITY_RANGE, "m/s2")
    corners = data["corners"]
    if not isinstance(corners, dict):
        raise BlockError(f"chassis data corners = {corners!r}: must be a dict name -> mount [x, y, z]")
    mounts = {}
    for name, mount in corners.items():
        if not isinstance(name, str) or not NAME_RULE.match(name):
            raise BlockError(f"chassis data corners: name {name!r} must be letters, digits and _ "
                             "(it starts signal names such as <name>.force.x)")
        mounts[name] = _vector(f"corners[{name!r}]", mount, 3, -COM_MAX, COM_MAX, "m")
    return {"mass": mass, "inertia": inertia, "com": com, "gravity": gravity, "corners": mounts}


# --- signals ----------------------------------------------------------------------------------

def _signals(data):
    s = []

    def sig(name, unit, text, kind="input", start=0.0, lo=None, hi=None):
        s.append(Signal(name, unit, text, kind, float(start), lo, hi))

    # Inputs: each corner's resultant on the chassis, and an external load at G.
    for c in data["corners"]:
        for k in "xyz":
            sig(f"{c}.force.{k}", "N", f"{k.upper()} resultant force of corner {c} on the chassis (its "
                "chassis.force output, gravity and inertia of the corner included), " + AXES +
                f"; limit {FORCE_MAX:g} N: 50 g on a 2 t vehicle", lo=-FORCE_MAX, hi=FORCE_MAX)
        for k in "xyz":
            sig(f"{c}.moment.{k}", "N.m", f"{k.upper()} moment of corner {c} on the chassis about the "
                "corner's origin O (its chassis.moment output), " + AXES +
                f"; limit {MOMENT_MAX:g} N.m: the force limit at a 1 m arm", lo=-MOMENT_MAX, hi=MOMENT_MAX)
    for k in "xyz":
        sig(f"ext.force.{k}", "N", f"{k.upper()} external force on the chassis at its mass centre (e.g. a "
            f"test load), {AXES}; limit as a corner's force", lo=-FORCE_MAX, hi=FORCE_MAX)
    for k in "xyz":
        sig(f"ext.moment.{k}", "N.m", f"{k.upper()} external moment on the chassis about its mass "
            f"centre, {AXES}; limit as a corner's moment", lo=-MOMENT_MAX, hi=MOMENT_MAX)

    # Fixed parameters: the body (the data are the defaults), the start state, the coupling.
    sig("mass", "kg", f"chassis (sprung) mass; range {MASS_RANGE}: below 1 kg nothing to carry, "
        "100 t is no road vehicle", "fixed", data["mass"], *MASS_RANGE)
    for k, v in zip("xyz", data["com"]):
        sig(f"com.{k}", "m", f"{k.upper()} of the chassis mass centre in the chassis reference frame; "
            f"within {COM_MAX:g} m of the origin (further is another vehicle)", "fixed", v, -COM_MAX, COM_MAX)
    for k, v in zip(INERTIA_KEYS, data["inertia"]):
        moment = k[0] == k[1]
        sig(f"inertia.{k}", "kg.m2", ("principal-axis moment" if moment else "product (the tensor's "
            "off-diagonal entry)") + f" I{k} of inertia about the mass centre, {AXES}; "
            f"up to {INERTIA_RANGE[1]:g} kg.m2 (a 100 t body 10 m across); the tensor must be positive "
            "definite and obey the triangle inequality (checked at initialization)", "fixed", v,
            INERTIA_RANGE[0] if moment else -INERTIA_RANGE[1], INERTIA_RANGE[1])
    sig("gravity", "m/s2", "gravitational acceleration, along world -Z; 0 to 100 (ten times the Earth's)",
        "fixed", data["gravity"], *GRAVITY_RANGE)
    for k in "xy":
        sig(f"initial.pos.{k}", "m", f"start world {k.upper()} of the chassis reference origin; "
            "limit a quarter of the Earth's circumference", "fixed", 0.0, -POS_MAX, POS_MAX)
    sig("initial.pos.z", "m", "start world Z of the chassis reference origin (the ride height); "
        "limit 10 km from sea level", "fixed", 0.0, -HEIGHT_MAX, HEIGHT_MAX)
    sig("initial.roll", "rad", "start roll, R = Rz(yaw) Ry(pitch) Rx(roll); upside down at the limit",
        "fixed", 0.0, -math.pi, math.pi)
    sig("initial.pitch", "rad", "start pitch; limit the range of R = Rz Ry Rx's pitch", "fixed", 0.0,
        -0.5 * math.pi, 0.5 * math.pi)
    sig("initial.yaw", "rad", "start yaw (any number of turns, as the corners' yaw input); "
        "limit a day of circling", "fixed", 0.0, -YAW_MAX, YAW_MAX)
    for k in "xyz":
        sig(f"initial.vel.{k}", "m/s", f"start {k.upper()} velocity of the chassis reference origin, "
            f"{AXES}; limit 720 km/h", "fixed", 0.0, -SPEED_MAX, SPEED_MAX)
    for k in "xyz":
        sig(f"initial.angvel.{k}", "rad/s", f"start {k.upper()} angular velocity, {AXES}; limit 16 turns "
            "a second", "fixed", 0.0, -ANGVEL_MAX, ANGVEL_MAX)
    for i in range(6):
        for j in range(i, 6):
            if j < 3:
                unit, note = "kg", "kg"
            elif i >= 3:
                unit, note = "kg.m2", "kg.m2"
            else:
                unit, note = "kg", "kg.m, declared as kg: the unit list has no kg.m"
            lo = 0.0 if i == j else -COUPLING_MAX
            sig(f"coupling.mass.m{i}{j}", unit, f"apparent mass of the corners about the chassis mass "
                f"centre, {AXES}, row {i} ({COUPLING_ROWS[i]}) column {j} ({COUPLING_ROWS[j]}) [{note}]; "
                "symmetric, positive semi-definite (checked at initialization); stabilises the "
                "algebraic loop with the corners (0: the plain lagged coupling); "
                f"limit {COUPLING_MAX:g} (no set of corners weighs 100 t)", "fixed", 0.0, lo, COUPLING_MAX)
    sig("coupling.delay", "1", "communication steps between the acceleration the chassis outputs and "
        "the corner forces computed from it: 1 for a Jacobi master (libcosim's fixed-step algorithm), "
        "0 for a Gauss-Seidel master that steps the chassis before the corners (an integer, 0 or 1)",
        "fixed", 1.0, 0.0, 1.0)
    sig("solver.max_step", "s", "largest internal RK4 step; communication steps are split into equal "
        f"internal steps no longer than this; range {MAX_STEP_RANGE} s", "fixed", 1.0e-3, *MAX_STEP_RANGE)

    # Outputs.
    for c in data["corners"]:
        for k in "xyz":
            sig(f"{c}.pos.{k}", "m", f"world {k.upper()} of corner {c}'s origin O (its chassis.pos input)",
                "output")
        for k in "xyz":
            sig(f"{c}.vel.{k}", "m/s", f"absolute velocity of corner {c}'s origin O, {k.upper()} in {AXES} "
                "(its chassis.vel input)", "output")
        for k in "xyz":
            sig(f"{c}.acc.{k}", "m/s2", f"absolute acceleration of corner {c}'s origin O, gravity "
                f"excluded, {k.upper()} in {AXES} (its chassis.acc input)", "output")
    sig("roll", "rad", "roll, R = Rz(yaw) Ry(pitch) Rx(roll), in [-pi, pi]", "output")
    sig("pitch", "rad", "pitch, in [-pi/2, pi/2]", "output")
    sig("yaw", "rad", "yaw, continuous: counts whole turns (not wrapped to [-pi, pi])", "output")
    for k in "xyz":
        sig(f"angvel.{k}", "rad/s", f"absolute angular velocity, {k.upper()} in {AXES}", "output")
    for k in "xyz":
        sig(f"angacc.{k}", "rad/s2", f"absolute angular acceleration, {k.upper()} in {AXES}", "output")
    for k in "xyz":
        sig(f"cg.pos.{k}", "m", f"world {k.upper()} of the chassis mass centre", "output")
    for k in "xyz":
        sig(f"cg.vel.{k}", "m/s", f"absolute velocity of the mass centre, {k.upper()} in {AXES}", "output")
    for k in "xyz":
        sig(f"cg.acc.{k}", "m/s2", f"absolute acceleration of the mass centre, gravity excluded, "
            f"{k.upper()} in {AXES}", "output")
    for k in "xyz":
        sig(f"ref.pos.{k}", "m", f"world {k.upper()} of the chassis reference origin", "output")
    sig("speed", "m/s", "forward speed: velocity of the mass centre along chassis X", "output")
    sig("yaw_rate", "rad/s", "yaw rate as a body-fixed gyro reads it: angular velocity about chassis Z",
        "output")
    sig("lateral_acc", "m/s2", "lateral acceleration of the mass centre (cg.acc.y, gravity excluded)",
        "output")
    sig("longitudinal_acc", "m/s2", "longitudinal acceleration of the mass centre (cg.acc.x, gravity "
        "excluded)", "output")
    for k in "xyz":
        sig(f"specific_force.{k}", "m/s2", f"acceleration of the mass centre minus gravity (what an "
            f"accelerometer reads; +gravity up at rest on level ground), {k.upper()} in {AXES}", "output")
    return tuple(s)


class _Model:
    """The constants of the dynamics, derived from the fixed parameters."""

    def __init__(self, values, mounts):
        self.mass = m = values["mass"]
        self.com = tuple(values[f"com.{k}"] for k in "xyz")
        moments = [values[f"inertia.{k}"] for k in INERTIA_KEYS]
        inertia = inertia_matrix(*moments)
        check_inertia(inertia, f"inertia.{'/'.join(INERTIA_KEYS)} = {moments} kg.m2")
        self.inertia = tuple(tuple(r) for r in inertia.tolist())
        self.gravity = values["gravity"]
        apparent = np.zeros((6, 6))
        for i in range(6):
            for j in range(i, 6):
                apparent[i, j] = apparent[j, i] = values[f"coupling.mass.m{i}{j}"]
        scale = max(1.0, float(np.abs(apparent).max()))
        lowest = float(np.linalg.eigvalsh(apparent)[0])
        if lowest < -1e-9 * scale:
            raise BlockError(f"coupling.mass.m<i><j>: the corners' apparent mass has the eigenvalue "
                             f"{lowest:.6g} < 0: it must be positive semi-definite (a kinetic energy is "
                             "never negative)")
        rigid = np.zeros((6, 6))
        rigid[:3, :3] = m * np.eye(3)
        rigid[3:, 3:] = inertia
        self.apparent = apparent
        self.coupled = bool(np.any(apparent))
        # Both matrices are constant: invert once. `solve` is the corrected dynamics,
        # `rigid_solve` the body's own (the start reference).
        self.solve = tuple(tuple(r) for r in np.linalg.inv(rigid + apparent).tolist())
        self.rigid_solve = tuple(tuple(r) for r in np.linalg.inv(rigid).tolist())
        self.mounts = [tuple(float(x) for x in mount) for mount in mounts]
        self.arms = [tuple(r - c for r, c in zip(mount, self.com)) for mount in self.mounts]  # from G
        self.max_step = values["solver.max_step"]

    def acceleration(self, solve, R, w, load):
        """The 6-vector (acceleration of G, angular acceleration), chassis axes, for orientation R,
        angular velocity w and the held `load` (force, moment about G; it carries M_a a_ref when
        the coupling is on)."""
        mg = self.mass * self.gravity
        gyro = cross(w, matvec(self.inertia, w))
        # m Rᵀ g with g = (0, 0, −gravity) in world axes: the weight in chassis axes.
        rhs = (load[0] - mg * R[2][0], load[1] - mg * R[2][1], load[2] - mg * R[2][2],
               load[3] - gyro[0], load[4] - gyro[1], load[5] - gyro[2])
        r0, r1, r2, r3, r4, r5 = rhs
        return tuple(s0 * r0 + s1 * r1 + s2 * r2 + s3 * r3 + s4 * r4 + s5 * r5
                     for s0, s1, s2, s3, s4, s5 in solve)

    def rates(self, y, load):
        """Time derivative of the state y = (position of the origin (world), quaternion, velocity
        of G (chassis axes), angular velocity (chassis axes))."""
        qw, qx, qy, qz = y[3:7]
        v, w = y[7:10], y[10:13]
        R = quaternion_matrix((qw, qx, qy, qz))
        acc = self.acceleration(self.solve, R, w, load)
        wr = cross(w, self.com)
        dp = matvec(R, (v[0] - wr[0], v[1] - wr[1], v[2] - wr[2]))  # origin: v_G + ω × (0 − r_G)
        wv = cross(w, v)  # the chassis axes turn: d/dt of v's components = a − ω × v
        return (dp[0], dp[1], dp[2],
                0.5 * (-qx * w[0] - qy * w[1] - qz * w[2]),  # q̇ = ½ q ⊗ (0, ω)
                0.5 * (qw * w[0] + qy * w[2] - qz * w[1]),
                0.5 * (qw * w[1] + qz * w[0] - qx * w[2]),
                0.5 * (qw * w[2] + qx * w[1] - qy * w[0]),
                acc[0] - wv[0], acc[1] - wv[1], acc[2] - wv[2],
                acc[3], acc[4], acc[5])


def _axpy(y, h, k):
    """y + h k for state tuples."""
    return tuple(a + h * b for a, b in zip(y, k))


class Chassis(Block):
    """A rigid chassis driven by its corners; see the module docstring for the equations.

    `data`: mass [kg], inertia [Ixx, Iyy, Izz, Ixy, Ixz, Iyz] about the mass centre in chassis axes
    [kg m2] (products: the tensor's entries), com [x, y, z] in the chassis reference frame [m],
    corners: an ordered dict name -> mount [x, y, z] (the corner's origin O in the chassis
    reference frame), gravity [m/s2] (default 9.80665). They are the defaults of the fixed
    parameters mass, com.*, inertia.*, gravity; the mounts are fixed by the data.
    """

    def __init__(self, data):
        self.data = check_data(data)
        self.corner_names = tuple(self.data["corners"])
        signals = _signals(self.data)
        seen = set()
        for s in signals:
            if s.name in seen:
                raise BlockError(f"chassis data corners: a corner's name makes the signal {s.name!r} "
                                 "twice (ext, cg, ref and initial are taken)")
            seen.add(s.name)
        self.signals = signals
        super().__init__()
        self._load_names = [([f"{c}.force.{k}" for k in "xyz"], [f"{c}.moment.{k}" for k in "xyz"])
                            for c in self.corner_names]
        self._fixed_names = tuple(s.name for s in signals if s.kind == "fixed")
        self._model_key = None
        self._model_cache = None
        self._ready = False

    def _model(self):
        """The constants for the current fixed parameters (derived again only when they change,
        e.g. on a restore into an instance that was never initialized)."""
        values = self.values
        key = tuple([values[n] for n in self._fixed_names])
        if key != self._model_key:
            self._model_cache = _Model(self.values, [self.data["corners"][c] for c in self.corner_names])
            self._model_key = key
        return self._model_cache

    def _loads(self, mdl):
        """The 6-vector (force, moment about G) of the inputs, chassis axes."""
        v = self.values
        f = [v["ext.force.x"], v["ext.force.y"], v["ext.force.z"]]
        m = [v["ext.moment.x"], v["ext.moment.y"], v["ext.moment.z"]]
        for (force_names, moment_names), arm in zip(self._load_names, mdl.arms):
            fi = [v[n] for n in force_names]
            # A corner's moment is about its own origin O: about G it gains (r_O − r_G) × F.
            mi = add([v[n] for n in moment_names], cross(arm, fi))
            for k in range(3):
                f[k] += fi[k]
                m[k] += mi[k]
        return tuple(f + m)

    def _held(self, mdl, a_ref):
        """The load held over a step: the inputs plus M_a a_ref (the coupling's correction)."""
        load = self._loads(mdl)
        if not mdl.coupled:
            return load
        return tuple(float(x) for x in np.asarray(load) + mdl.apparent @ np.asarray(a_ref))

    # --- the protocol --------------------------------------------------------------------

    def initialize(self, t0=0.0):
        mdl = self._model()
        v = self.values
        q = euler_quaternion(v["initial.roll"], v["initial.pitch"], v["initial.yaw"])
        w = tuple(v[f"initial.angvel.{k}"] for k in "xyz")
        vel_origin = tuple(v[f"initial.vel.{k}"] for k in "xyz")
        pos = tuple(v[f"initial.pos.{k}"] for k in "xyz")
        self._y = pos + q + add(vel_origin, cross(w, mdl.com)) + w  # velocity of G = v_O + ω × r_G
        yaw = matrix_euler(quaternion_matrix(q))[2]
        self._turns = int(round((v["initial.yaw"] - yaw) / (2.0 * math.pi)))
        # The start reference: the body's own dynamics, the fixed point of the corrected equation.
        a0 = mdl.acceleration(mdl.rigid_solve, quaternion_matrix(q), w, self._loads(mdl))
        self._a_ref = a0  # the reference of the step just taken (outputs use it)
        self._a_end = a0  # what the chassis output at the last communication point
        self._a_prev = a0  # ... and at the one before
        self._ready = True

    def step(self, t, h):
        if not self._ready:
            raise BlockError("Chassis.step before initialize")
        h = float(h)
        if not (math.isfinite(h) and h > 0.0):
            raise BlockError(f"Chassis.step: step size h = {h}: must be finite and > 0")
        mdl = self._model()
        n = max(1, math.ceil(h / mdl.max_step - 1e-9))
        dt = h / n
        # the acceleration the held corner forces came from (module docstring: coupling.delay)
        a_ref = self._a_prev if self.values["coupling.delay"] >= 0.5 else self._a_end
        load = self._held(mdl, a_ref)
        y = self._y
        turns = self._turns
        yaw = matrix_euler(quaternion_matrix(y[3:7]))[2]
        for _ in range(n):
            k1 = mdl.rates(y, load)
            k2 = mdl.rates(_axpy(y, 0.5 * dt, k1), load)
            k3 = mdl.rates(_axpy(y, 0.5 * dt, k2), load)
            k4 = mdl.rates(_axpy(y, dt, k3), load)
            y = tuple(a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
            norm = math.sqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5] + y[6] * y[6])
            if not all(map(math.isfinite, y)) or norm == 0.0:
                raise BlockError(f"Chassis.step from t = {t} by {h} s: the integration diverged "
                                 "(state not finite); the state is as before the step")
            y = y[:3] + tuple(x / norm for x in y[3:7]) + y[7:]
            # Count whole turns: an internal step turns less than 0.1 rad (100 rad/s x 1 ms).
            new_yaw = matrix_euler(quaternion_matrix(y[3:7]))[2]
            turns += int(round((yaw - new_yaw) / (2.0 * math.pi)))
            yaw = new_yaw
        a_end = mdl.acceleration(mdl.solve, quaternion_matrix(y[3:7]), y[10:13], load)
        if not all(map(math.isfinite, a_end)):
            raise BlockError(f"Chassis.step from t = {t} by {h} s: the acceleration is not finite; "
                             "the state is as before the step")
        self._y, self._turns, self._a_ref = y, turns, a_ref
        self._a_prev, self._a_end = self._a_end, a_end

    def acceleration(self):
        """The 6-vector (acceleration of G, angular acceleration), chassis axes, at the current
        state with the current inputs (the accelerations that `outputs` reports)."""
        if not self._ready:
            raise BlockError("Chassis.acceleration before initialize")
        mdl = self._model()
        y = self._y
        return mdl.acceleration(mdl.solve, quaternion_matrix(y[3:7]), y[10:13], self._held(mdl, self._a_ref))

    def outputs(self):
        if not self._ready:
            raise BlockError("Chassis.outputs before initialize")
        mdl = self._model()
        y = self._y
        p, v, w = y[0:3], y[7:10], y[10:13]
        R = quaternion_matrix(y[3:7])
        roll, pitch, yaw = matrix_euler(R)
        acc = self.acceleration()
        a, alpha = acc[:3], acc[3:]
        out = {}
        for c, mount, arm in zip(self.corner_names, mdl.mounts, mdl.arms):
            # Rigid-body kinematics of the corner's origin O (arm: from G to O).
            wr = cross(w, arm)
            pos = add(p, matvec(R, mount))
            vel = add(v, wr)
            acc_c = add(add(a, cross(alpha, arm)), cross(w, wr))
            for i, k in enumerate("xyz"):
                out[f"{c}.pos.{k}"] = pos[i]
                out[f"{c}.vel.{k}"] = vel[i]
                out[f"{c}.acc.{k}"] = acc_c[i]
        out["roll"], out["pitch"] = roll, pitch
        out["yaw"] = yaw + 2.0 * math.pi * self._turns
        cg = add(p, matvec(R, mdl.com))
        g_chassis = matTvec(R, (0.0, 0.0, -mdl.gravity))
        for i, k in enumerate("xyz"):
            out[f"angvel.{k}"] = w[i]
            out[f"angacc.{k}"] = alpha[i]
            out[f"cg.pos.{k}"] = cg[i]
            out[f"cg.vel.{k}"] = v[i]
            out[f"cg.acc.{k}"] = a[i]
            out[f"ref.pos.{k}"] = p[i]
            out[f"specific_force.{k}"] = a[i] - g_chassis[i]
        out["speed"] = v[0]
        out["yaw_rate"] = w[2]
        out["lateral_acc"] = a[1]
        out["longitudinal_acc"] = a[0]
        return out

    def state(self):
        if not self._ready:
            return {"ready": False}
        return {"ready": True, "y": list(self._y), "turns": self._turns,
                "a_ref": list(self._a_ref), "a_end": list(self._a_end), "a_prev": list(self._a_prev)}

    def restore(self, state):
        """Take a state from `state()`. `values` (with the fixed parameters the state was taken
        with) are the caller's to restore, before or after: the constants follow them."""
        if not isinstance(state, dict):
            raise BlockError(f"Chassis.restore: a state is a dict, not {type(state).__name__}")
        if not state.get("ready"):
            self._ready = False
            return
        fields = {}
        for name, size in (("y", 13), ("a_ref", 6), ("a_end", 6), ("a_prev", 6)):
            try:
                value = tuple(float(x) for x in state[name])
            except (KeyError, TypeError, ValueError):
                raise BlockError(f"Chassis.restore: field {name!r} missing or not numbers") from None
            if len(value) != size or not all(map(math.isfinite, value)):
                raise BlockError(f"Chassis.restore: field {name!r} must be {size} finite numbers")
            fields[name] = value
        turns = state.get("turns")
        if not isinstance(turns, int) or abs(turns) > YAW_MAX:
            raise BlockError(f"Chassis.restore: field 'turns' = {turns!r}: must be an integer")
        q = fields["y"][3:7]
        if abs(sum(x * x for x in q) - 1.0) > 1e-9:
            raise BlockError("Chassis.restore: field 'y': its orientation quaternion is not a unit quaternion")
        self._y, self._turns = fields["y"], turns
        self._a_ref, self._a_end, self._a_prev = fields["a_ref"], fields["a_end"], fields["a_prev"]
        self._ready = True
