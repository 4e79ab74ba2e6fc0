"""Hand calculations of the vehicle's ride, roll and braking: what the co-simulation is checked against.

    PYTHONPATH=fmu_src python -m vehicle.reference    # the HMMWV's table

Independent of the co-simulation: the numbers come from each corner's geometry and rates (the
corner core evaluated with the chassis held, and its exact mechanism), the chassis data and the
tyre's vertical stiffness, put through the textbook closed forms written out below. SI units
throughout; angles in rad unless a name ends in `_deg`; frequencies in Hz where a name ends in
`_hz`. Axes are the chassis frame's (ISO 8855): X forward, Y left, Z up; pitch is about +Y (nose
down positive), roll about +X (right side down positive).

Corner figures (at the corner's static travel s0, chassis held level):

    wheel rate      k_w = dF_z/ds, the vertical force at the contact patch per unit travel
                    (a) from the spring: k_w = k_s MR^2 + F_s dMR/ds + g sum_i m_i d2z_i/ds2
                        k_s: the spring table's local slope (PCHIP, as the core interpolates it)
                        x table_scale (+ a stop's rate if it touches); MR = -dl/ds, the corner's
                        `spring.motion_ratio`; F_s the spring force; the last term is the
                        unsprung weight's (m_i, z_i: the corner's bodies and their mass-centre
                        heights, from the exact mechanism): small (-0.34 % of k_w at the HMMWV
                        front, -0.30 % at the rear) but kept, and reported.
                    (b) from the corner's static equation: F*(s), the wheel load that holds the
                        corner at rest at travel s (travel_acc = 0), by central differences:
                        k_w = (F*(s0 + h) - F*(s0 - h)) / 2h
    effective mass  m_u = 1 / (d travel_acc / d F_z): the corner's generalised mass on its travel
                    coordinate, taken as its unsprung mass
    ride rate       k_r = k_w k_t / (k_w + k_t)  (wheel rate in series with the tyre)
    damping         c_w = c MR_d^2, c = (bump + rebound) / 2 (the mean of the damper's two
                    linear rates), MR_d = -(damper length rate) / (travel rate)
    contact point   the point of the wheel carrier a height rho (wheel-centre height above the
                    road at rest) below the wheel centre: where the tyre's horizontal forces act.
                    Its velocity per unit travel: v_cp = dr_wc/ds + Omega x (0, 0, -rho), Omega the
                    carrier's angular velocity per unit travel (from the carrier orientation
                    `wheel.rotation`, Omega^ = dR/ds R^T); dz_cp/ds = 1. The carrier point, not
                    the road point below the wheel centre: the camber and caster rates move it.

Vehicle figures:

    masses          whole vehicle m = chassis + every corner body; its mass centre height h
                    above the road at rest. Sprung mass m_s = chassis + sum over corners of
                    (corner mass - m_u), each corner's sprung share at its bodies' mass centre;
                    I_y the chassis pitch inertia moved to the sprung mass centre plus the
                    corners' shares as point masses. a, b: distances from the sprung mass centre
                    forward to the front axle and back to the rear axle (the contact points'
                    x at rest); L = a + b.
    bounce-pitch    coordinates q = (z, theta): heave of the sprung mass centre (up) and pitch
                    (nose down); the body moves z - x theta at x forward of the mass centre.
                    K_f = 2 k_r,f, K_r = 2 k_r,r;  M = diag(m_s, I_y);
                    K = [[K_f + K_r, -K_f a + K_r b], [-K_f a + K_r b, K_f a^2 + K_r b^2]]
                    natural modes: K phi = w^2 M phi (scipy.linalg.eigh); node of a mode at
                    x = z / theta forward of the mass centre.
                    damping: C like K with C_f = 2 c_r,f, C_r = 2 c_r,r, where the damping felt
                    by the body through the tyre is, by the quasi-static split of a body motion
                    into suspension (k_t / (k_w + k_t)) and tyre (k_w / (k_w + k_t)) deflection,
                    c_r = c_w (k_t / (k_w + k_t))^2 + c_t (k_w / (k_w + k_t))^2  (c_t the tyre's).
                    damped modes: eigenvalues lambda of [[0, I], [-M^-1 K, -M^-1 C]] (state
                    space, scipy.linalg.eig): w_n = |lambda|, zeta = -Re(lambda) / |lambda|.
    half car        the same with the unsprung masses: q = (z, theta, z_uf, z_ur), axle values
                    (2 m_u, 2 k_w, 2 c_w, 2 k_t, 2 c_t): a cross-check of the 2-DOF figures and
                    the wheel-hop modes.
    roll centre     instant-centre method: the contact point of a wheel at lateral position y_cp
                    turns about the front-view instant centre, so the IC lies on the line through
                    it normal to its motion (dy_cp/ds, dz_cp/ds); that line meets the centre
                    line y = 0 at h_rc = y_cp (dy_cp/ds) / (dz_cp/ds) above the road (the same
                    number for a left wheel, dy_cp/ds > 0, and a right one, both signs flipped).
    roll stiffness  per axle K_phi = k_w t^2/2 in series with k_t t^2/2, = k_r t^2/2 (t the track
                    of the wheel centres); no anti-roll bar on these corners.
    roll gradient   the sprung mass rolls about the roll axis (the line through the two roll
                    centres) with h' = h_s - h_axis(x_s) (h_s its mass-centre height; h_axis =
                    (h_rc,f b + h_rc,r a) / L). Moment balance about the axis at roll phi:
                    (K_phi,f + K_phi,r) phi = m_s a_y h' + m_s g h' phi, so
                    dphi/da_y = h' m_s / (K_phi,f + K_phi,r - m_s g h'); per g: x g, in deg/g.
                    Sign: a_y > 0 is a left turn (acceleration to +Y); phi > 0 about +X puts
                    the right side down: the body leans outward, so the gradient is positive.
    roll, in full   (`roll_gradient_full`, the figure the co-simulation is held to) two things
                    the series form above leaves out, both large on a vehicle with roll centres
                    this high (0.35 and 0.41 m, about half the mass-centre height):
                    - the tyres deflect under the WHOLE lateral load transfer, not only its
                      elastic part: the geometric part (through the links) and the unsprung
                      masses' own transfer tilt the vehicle on its tyres too;
                    - the spinning wheels' gyroscopic moment: a wheel with spin inertia J
                      rolling at omega = V/r while the vehicle yaws at Omega = a_y/V needs the
                      moment Omega x H; its reaction rolls the vehicle outward by
                      G a_y, G = sum J/r (independent of speed).
                    With K_s = sum k_w t^2/2 (springs) and K_t = sum k_t t^2/2 (tyres), the
                    suspension's and the tyres' roll add:
                      K_s phi_s = m_s a_y h' + m_s g h' phi + G a_y
                      K_t phi_t = m a_y h + m_s g h_s phi + G a_y      (moment about the road)
                      phi = phi_s + phi_t, so
                      dphi/da_y = ((m_s h' + G)/K_s + (m h + G)/K_t)
                                  / (1 - g (m_s h'/K_s + m_s h_s/K_t)).
    braking         steady deceleration a (> 0), braking force m a split front share beta.
                    Load transfer (moment balance about a contact patch): dF_z = m a h / L,
                    the front axle gains it and the rear loses it.
                    Anti-dive and anti-lift (brakes outboard: the brake torque is reacted by the
                    upright, as in the core, whose wheel bearing carries the torque that holds
                    the prescribed spin): the braking force F_x = -beta m a / 2 on a front wheel
                    acts at the contact point, which moves x'_f = dx_cp/ds per unit travel. With
                    the chassis held, virtual work on the corner gives the change of the spring
                    side's load dQ = dF_z + F_x x', so per front wheel
                    dQ_f = (dF_z / 2)(1 - AD_f), AD_f = beta x'_f L / h  (anti-dive, > 0 when the
                    contact point moves forward in bump), and per rear wheel
                    dQ_r = -(dF_z / 2)(1 - AL_r), AL_r = -(1 - beta) x'_r L / h (anti-lift, > 0 when
                    it moves rearward in bump). The tyres carry the whole dF_z/2 each.
                    Pitch (nose down): the front drops by ds_f + dd_f and the rear rises by
                    -(ds_r + dd_r), ds = dQ / k_w (suspension), dd = dF_z / (2 k_t) (tyre):
                    theta = (dF_z / 2) [(1 - AD_f)/k_w,f + (1 - AL_r)/k_w,r + 2/k_t] / L.
                    (The anti factors act on the suspension only: with AD = AL = 0 this is the
                    ride-rate form (dF_z/K_f + dF_z/K_r)/L.)
"""

import math
from pathlib import Path

import numpy as np
import scipy.linalg
from scipy.interpolate import PchipInterpolator

from suspension.frames import euler_to_matrix
from suspension.mechanism import Mechanism
from suspension.tables import Tables

from . import equilibrium
from .build import corner_nodes
from .data import CORNERS, load_vehicle

ROOT = Path(__file__).resolve().parents[2]
HMMWV = ROOT / "models" / "vehicles" / "hmmwv.toml"
TABLE_CACHE = ROOT / "dist" / "vehicle" / ".tables"
# Chrono HMMWV_TMeasyTire.json: vertical stiffness, unloaded radius, vertical damping
TYRE_STIFFNESS = 411121.0  # N/m
TYRE_RADIUS = 0.4699  # m
TYRE_DAMPING = 3900.0  # N s/m
STEP = 1e-4  # m: central-difference step in travel (the tables are cubic splines at 1 mm nodes)
LOADS = ("load_fx", "load_fy", "load_fz", "load_mx", "load_my", "load_mz")
AXLES = {"front": ("fl", "fr"), "rear": ("rl", "rr")}


# -- closed forms ------------------------------------------------------------------------------

def series(k1, k2):
    """Two springs (or dampers) in series: k1 k2 / (k1 + k2)."""
    return k1 * k2 / (k1 + k2)


def ride_rate(wheel_rate, tyre_stiffness):
    """Ride rate k_r = k_w k_t / (k_w + k_t): the wheel rate in series with the tyre."""
    return series(wheel_rate, tyre_stiffness)


def body_damping(wheel_damping, wheel_rate, tyre_stiffness, tyre_damping=0.0):
    """Damping felt by the body through the tyre (per corner): a body motion z splits
    quasi-statically into suspension z k_t/(k_w + k_t) and tyre z k_w/(k_w + k_t), so the power
    c_w v_s^2 + c_t v_t^2 = c_r v^2 gives c_r = c_w (k_t/(k_w+k_t))^2 + c_t (k_w/(k_w+k_t))^2."""
    total = wheel_rate + tyre_stiffness
    return wheel_damping * (tyre_stiffness / total) ** 2 + tyre_damping * (wheel_rate / total) ** 2


def bounce_pitch_matrices(m_s, I_y, K_f, K_r, a, b, C_f=0.0, C_r=0.0):
    """M, K, C of the two-degree-of-freedom bounce-pitch model, q = (z up, theta nose down):
    the front (a forward of the mass centre) moves z - a theta, the rear (b behind) z + b theta;
    energy K_f (z - a theta)^2/2 + K_r (z + b theta)^2/2, and the same form for C."""
    def form(front, rear):
        return np.array([[front + rear, -front * a + rear * b],
                         [-front * a + rear * b, front * a * a + rear * b * b]])
    return np.diag([float(m_s), float(I_y)]), form(K_f, K_r), form(C_f, C_r)


def half_car_matrices(m_s, I_y, a, b, front, rear):
    """M, K, C of the half car, q = (z, theta, z_uf, z_ur). `front`, `rear`: dicts of axle
    values m_u (unsprung mass), k_w, c_w (suspension), k_t, c_t (tyres), each the sum of the
    axle's two wheels. The suspension acts between the body at the axle (z - a theta, z + b
    theta) and the unsprung mass, the tyre between the unsprung mass and the road."""
    M = np.diag([float(m_s), float(I_y), front["m_u"], rear["m_u"]])
    arm = {"front": (front, np.array([1.0, -a, -1.0, 0.0])), "rear": (rear, np.array([1.0, b, 0.0, -1.0]))}
    K, C = np.zeros((4, 4)), np.zeros((4, 4))
    for data, d in arm.values():  # suspension deflection d . q
        K += data["k_w"] * np.outer(d, d)
        C += data["c_w"] * np.outer(d, d)
    for j, data in ((2, front), (3, rear)):  # tyre deflection z_u
        K[j, j] += data["k_t"]
        C[j, j] += data["c_t"]
    return M, K, C


def natural_modes(M, K):
    """Undamped modes of M q'' + K q = 0: frequencies (Hz, ascending) and mode shapes (columns,
    M-normalised), from the generalized eigenproblem K phi = w^2 M phi."""
    w2, shapes = scipy.linalg.eigh(K, M)
    return np.sqrt(w2) / (2.0 * math.pi), shapes


def damped_modes(M, C, K):
    """Damped modes of M q'' + C q' + K q = 0 from the state-space eigenproblem
    [[0, I], [-M^-1 K, -M^-1 C]]: per undamped mode (in the order of `natural_modes`),
    (natural frequency |lambda| / 2 pi in Hz, damping ratio -Re(lambda)/|lambda|), each
    complex pair matched to the undamped mode its shape is closest to (MAC)."""
    n = len(M)
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    lam, vec = scipy.linalg.eig(A)
    _, shapes = natural_modes(M, K)
    pairs = [(lam[j], vec[:n, j]) for j in range(2 * n) if lam[j].imag > 0.0]
    if len(pairs) != n:  # a real eigenvalue pair: no oscillation, no damping ratio below 1
        raise ValueError(f"{n - len(pairs)} of the {n} modes are overdamped: damping ratios are "
                         "given for oscillating modes only")
    result = []
    for k in range(n):
        phi = shapes[:, k]
        mac = [abs(np.vdot(phi, v)) ** 2 / (np.vdot(phi, phi).real * np.vdot(v, v).real) for _, v in pairs]
        lam_k = pairs[int(np.argmax(mac))][0]
        result.append((abs(lam_k) / (2.0 * math.pi), -lam_k.real / abs(lam_k)))
    return result


def node_position(shape):
    """Where a bounce-pitch mode shape (z, theta) does not move: x = z / theta forward of the
    mass centre (the body moves z - x theta); infinite for pure heave."""
    z, theta = shape[0], shape[1]
    return math.copysign(math.inf, z) if theta == 0.0 else z / theta


def roll_centre_height(y_contact, dy_ds, dz_ds=1.0):
    """Roll-centre height above the road from one wheel: its contact point at lateral position
    y_contact moves (dy_ds, dz_ds) per unit travel, the instant centre is on the normal to that
    motion through it, and the normal meets y = 0 at h_rc = y_contact dy_ds / dz_ds."""
    return y_contact * dy_ds / dz_ds


def roll_stiffness(wheel_rate, tyre_stiffness, track):
    """Roll stiffness of an axle (N m/rad): suspension k_w t^2/2 in series with tyres k_t t^2/2."""
    return series(wheel_rate * track ** 2 / 2.0, tyre_stiffness * track ** 2 / 2.0)


def roll_gradient(m_s, h_prime, K_phi, g):
    """Roll per unit lateral acceleration (rad per m/s^2): from the moment balance about the
    roll axis K_phi phi = m_s a_y h' + m_s g h' phi, dphi/da_y = m_s h' / (K_phi - m_s g h')."""
    return m_s * h_prime / (K_phi - m_s * g * h_prime)


def roll_gradient_full(m, h, m_s, h_s, h_prime, K_s, K_t, G, g):
    """Roll per unit lateral acceleration (rad per m/s^2) with the tyres' roll under the whole
    lateral load transfer and the wheels' gyroscopic moment G a_y (module docstring)."""
    num = (m_s * h_prime + G) / K_s + (m * h + G) / K_t
    return num / (1.0 - g * (m_s * h_prime / K_s + m_s * h_s / K_t))


def load_transfer(m, a, h, L):
    """Longitudinal load transfer in steady acceleration a (N, the whole axle): m a h / L."""
    return m * a * h / L


def anti_dive(dx_ds, front_share, L, h):
    """Front anti-dive fraction, brakes outboard: beta (dx_cp/ds) L / h."""
    return front_share * dx_ds * L / h


def anti_lift(dx_ds, front_share, L, h):
    """Rear anti-lift fraction in braking, brakes outboard: -(1 - beta) (dx_cp/ds) L / h."""
    return -(1.0 - front_share) * dx_ds * L / h


def braking_pitch(m, a, h, L, k_w_front, k_w_rear, k_t, ad_front=0.0, al_rear=0.0):
    """Pitch (rad, nose down) in steady braking at a (> 0): per wheel dF = m a h / (2L); the
    front suspension compresses dF (1 - AD)/k_w,f, the rear extends dF (1 - AL)/k_w,r, every tyre
    deflects dF/k_t more or less: theta = dF [(1-AD)/k_w,f + (1-AL)/k_w,r + 2/k_t] / L."""
    dF = load_transfer(m, a, h, L) / 2.0
    return dF * ((1.0 - ad_front) / k_w_front + (1.0 - al_rear) / k_w_rear + 2.0 / k_t) / L


# -- one corner, chassis held -------------------------------------------------------------------

def point_contact_tyre(stiffness=TYRE_STIFFNESS, radius=TYRE_RADIUS):
    """The static wheel load of a vertical point-contact tyre on a road at Z = 0:
    F_z = k_t max(0, radius - wheel-centre height), nothing else."""
    def tyre_load(pos, axis):
        return (0.0, 0.0, stiffness * max(0.0, radius - pos[2]), 0.0, 0.0, 0.0)
    return tyre_load


def hold(corner, s, fz=0.0, rate=0.0, rho=None):
    """Put a corner (external tyre) at travel s and rate, its chassis at rest and level, loaded
    by a vertical wheel load fz; with `rho`, the chassis at the height that puts the wheel centre
    rho above a road at Z = 0. Returns its outputs."""
    if not corner.external_tyre:
        raise ValueError("the reference calculations take corners with external_tyre=True")
    inputs = dict.fromkeys(("roll", "pitch", "yaw", "road_z", "road_dz", "spin", "spin_acc",
                            "rack", "rack_v", "rack_a", "tyre_fx", "tyre_fy")
                           + tuple(f"{k}_{c}" for k in ("vel", "acc", "angvel", "angacc") for c in "xyz")
                           + LOADS, 0.0)
    inputs["load_fz"] = fz
    inputs["pos_z"] = 0.0 if rho is None else rho - (corner.z_wc0 + s)
    corner.set_inputs(inputs)
    corner.set_state(travel=s, rate=rate)
    return corner.evaluate()


def held_load(corner, s):
    """(F*, m_u): the vertical wheel load that holds the corner at rest at travel s
    (travel_acc = 0), and the effective mass 1 / (d travel_acc / d F_z). travel_acc is linear in
    the load: travel_acc = (F_z - F*) / m_u."""
    a0 = hold(corner, s, 0.0)["travel_acc"]
    a1 = hold(corner, s, 1000.0)["travel_acc"]
    m_u = 1000.0 / (a1 - a0)
    return -a0 * m_u, m_u


def spring_rate(spring, length):
    """(force, rate): the spring's force pushing apart and k_s = -dF/dl at a length: the table's
    PCHIP (scipy's, the interpolant the core uses) slope x table_scale, or the linear rate, plus
    a stop's rate where it touches. Inside the table only (beyond it the core goes on straight,
    scipy with the end cubic): the static deflection is well inside it."""
    deflection = spring.free_length - length
    if spring.table is not None:
        curve = PchipInterpolator(*spring.table, extrapolate=True)
        force = spring.table_scale * float(curve(deflection))
        rate = spring.table_scale * float(curve.derivative()(deflection))
    else:
        force, rate = spring.stiffness * deflection, spring.stiffness
    for stop, sign in ((spring.bump_stop, 1.0), (spring.rebound_stop, -1.0)):
        if stop is not None and sign * (stop.length - length) > 0.0:
            force += stop.stiffness * (stop.length - length)
            rate += stop.stiffness
    return force, rate


def unsprung_weight_rate(corner, s, h=1e-3):
    """g sum_i m_i d2z_i/ds2 (N/m): the change with travel of the corner's own weight at the
    wheel, from the mass-centre heights of the exact mechanism (not the tables)."""
    mech = corner.tables.mech
    z = [mech.solve(s + k * h).r[:-1, 2] for k in (-1, 0, 1)]
    return corner.g * float(mech.mass @ ((z[2] - 2.0 * z[1] + z[0]) / h ** 2))


def carrier_rates(corner, s, rho, h=STEP):
    """Per unit travel at s, chassis axes: the wheel centre's velocity, the wheel carrier's
    angular velocity Omega (from dR/ds R^T of `wheel.rotation`) and the contact point's velocity
    v_cp = dr_wc/ds + Omega x (0, 0, -rho)."""
    def state(sk):
        out = hold(corner, sk, rho=rho)
        wc = np.array([out[f"wheel_centre.{c}"] for c in "xyz"])
        R = np.array([[out[f"wheel.rotation.{r}{c}"] for c in "xyz"] for r in "xyz"])
        return wc, R
    (wp, Rp), (wm, Rm), (_, R0) = state(s + h), state(s - h), state(s)
    d_wc = (wp - wm) / (2.0 * h)
    S = ((Rp - Rm) / (2.0 * h)) @ R0.T
    omega = np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2.0
    return d_wc, omega, d_wc + np.cross(omega, [0.0, 0.0, -rho])


def corner_reference(corner, s, rho, mount=(0.0, 0.0, 0.0), tyre_stiffness=TYRE_STIFFNESS,
                     tyre_damping=TYRE_DAMPING, h=STEP):
    """Everything of one corner at travel s with the wheel centre rho above the road (see the
    module docstring): wheel rate both ways, effective mass, ride rate, damping, contact-point
    rates and the roll centre this wheel gives. `mount`: the corner origin in the vehicle.
    The corner's state and inputs are restored afterwards."""
    saved = corner.snapshot()
    try:
        return _corner_reference(corner, s, rho, mount, tyre_stiffness, tyre_damping, h)
    finally:
        corner.restore(saved)


def _corner_reference(corner, s, rho, mount, tyre_stiffness, tyre_damping, h):
    model = corner.model
    (spring_name, spring), = model.springs.items()
    (damper_name, damper), = model.dampers.items()
    out = dict(hold(corner, s, rho=rho))
    force, k_s = spring_rate(spring, out[f"{spring_name}.length"])
    mr = out[f"{spring_name}.motion_ratio"]
    dmr = (hold(corner, s + h)[f"{spring_name}.motion_ratio"]
           - hold(corner, s - h)[f"{spring_name}.motion_ratio"]) / (2.0 * h)
    gravity_term = unsprung_weight_rate(corner, s)
    k_spring = k_s * mr ** 2 + force * dmr + gravity_term
    F0, m_u = held_load(corner, s)
    k_static = (held_load(corner, s + h)[0] - held_load(corner, s - h)[0]) / (2.0 * h)
    mr_d = -hold(corner, s, rate=1.0)[f"{damper_name}.velocity"]
    c_mean = 0.5 * (_linear_rate(damper.bump) + _linear_rate(damper.rebound))
    c_w = c_mean * mr_d ** 2
    d_wc, omega, d_cp = carrier_rates(corner, s, rho, h)
    wc = np.asarray(mount, float) + [out[f"wheel_centre.{c}"] for c in "xyz"]
    return {
        "travel": s, "rho": rho, "wheel_centre": wc.tolist(), "static_load": F0,
        "spring_force": force, "spring_force_core": out[f"{spring_name}.force"], "spring_rate": k_s,
        "motion_ratio": mr, "motion_ratio_rate": dmr, "unsprung_weight_rate": gravity_term,
        "wheel_rate_spring": k_spring, "wheel_rate_static": k_static, "wheel_rate": k_static,
        "effective_mass": m_u, "corner_mass": float(sum(b.mass for b in model.bodies.values())),
        "ride_rate": ride_rate(k_static, tyre_stiffness),
        "damper_ratio": mr_d, "damper_rate": c_mean, "wheel_damping": c_w,
        "body_damping": body_damping(c_w, k_static, tyre_stiffness, tyre_damping),
        "wheel_centre_rate": d_wc.tolist(), "carrier_rate": omega.tolist(), "contact_rate": d_cp.tolist(),
        "roll_centre_height": roll_centre_height(wc[1], d_cp[1], d_cp[2]),
    }


def _linear_rate(spec):
    if isinstance(spec, tuple):
        raise ValueError("a tabulated damper: give its linearisation by hand")
    return float(spec)


# -- the vehicle --------------------------------------------------------------------------------

def build_hmmwv_corners(path=HMMWV, cache=TABLE_CACHE):
    """(vehicle data, corners by name): external-tyre corner cores on the cached tables."""
    vehicle = load_vehicle(path)
    tables = {n: Tables(Mechanism(c.model), corner_nodes(c.model, cache))
              for n, c in vehicle.corners.items()}
    return vehicle, equilibrium.build_corners(vehicle, tables)


def _mass_points(vehicle, corners, eq):
    """World positions at rest: the chassis mass centre and each corner's bodies' mass centre
    (and its mass), from the equilibrium pose and the exact mechanism at the static travel."""
    R = np.array(euler_to_matrix(eq.roll, eq.pitch, 0.0))
    origin = np.array([0.0, 0.0, eq.z])
    chassis = origin + R @ np.asarray(vehicle.com)
    bodies = {}
    for name in CORNERS:
        mech = corners[name].tables.mech
        r = mech.solve(eq.travel[name]).r[:-1]
        mass = float(mech.mass.sum())
        centre = (mech.mass @ r) / mass
        bodies[name] = (mass, origin + R @ (np.asarray(vehicle.corners[name].mount) + centre))
    return chassis, bodies


def vehicle_reference(vehicle, corners, tyre_stiffness=TYRE_STIFFNESS, tyre_radius=TYRE_RADIUS,
                      tyre_damping=TYRE_DAMPING, brake_front_share=None, deceleration_g=0.5,
                      tyre_load=None, spin_inertia=None, rolling_radius=None):
    """All the reference numbers of a vehicle (dict, see the module docstring). `tyre_load`:
    the static wheel load function for the equilibrium (default: the point-contact tyre of
    `tyre_stiffness` and `tyre_radius`); the ride figures use `tyre_stiffness`, `tyre_damping`."""
    g = next(iter(vehicle.corners.values())).model.gravity
    beta = vehicle.brake_front_share if brake_front_share is None else brake_front_share
    tyre_load = tyre_load or point_contact_tyre(tyre_stiffness, tyre_radius)
    eq = equilibrium.solve(vehicle, corners, tyre_load)
    chassis_com, bodies = _mass_points(vehicle, corners, eq)
    per_corner = {}
    for name in CORNERS:
        rho = eq.corner_outputs[name]["wheel.pos.z"]  # wheel-centre height above the road
        per_corner[name] = corner_reference(corners[name], eq.travel[name], rho,
                                            vehicle.corners[name].mount, tyre_stiffness, tyre_damping)
        per_corner[name]["tyre_load"] = eq.wheel_load[name][2]
        per_corner[name]["contact_x"] = eq.corner_outputs[name]["tyre.contact.x"]

    # whole vehicle: mass and mass centre
    m = vehicle.mass + sum(mass for mass, _ in bodies.values())
    com = (vehicle.mass * chassis_com + sum(mass * p for mass, p in bodies.values())) / m
    # sprung mass: the chassis and each corner's mass less its effective (unsprung) mass
    shares = {n: (bodies[n][0] - per_corner[n]["effective_mass"], bodies[n][1]) for n in CORNERS}
    m_s = vehicle.mass + sum(mass for mass, _ in shares.values())
    sprung = (vehicle.mass * chassis_com + sum(mass * p for mass, p in shares.values())) / m_s
    I_y = vehicle.inertia[1] + vehicle.mass * ((chassis_com - sprung)[[0, 2]] ** 2).sum()
    I_y += sum(mass * ((p - sprung)[[0, 2]] ** 2).sum() for mass, p in shares.values())

    axle = {}
    for key, names in AXLES.items():
        c = [per_corner[n] for n in names]
        axle[key] = {
            "x": float(np.mean([k["contact_x"] for k in c])),
            "track": abs(c[0]["wheel_centre"][1] - c[1]["wheel_centre"][1]),
            "wheel_rate": float(np.mean([k["wheel_rate"] for k in c])),
            "ride_rate": float(np.mean([k["ride_rate"] for k in c])),
            "wheel_damping": float(np.mean([k["wheel_damping"] for k in c])),
            "body_damping": float(np.mean([k["body_damping"] for k in c])),
            "effective_mass": float(np.mean([k["effective_mass"] for k in c])),
            "roll_centre_height": float(np.mean([k["roll_centre_height"] for k in c])),
            "contact_dx_ds": float(np.mean([k["contact_rate"][0] for k in c])),
            "load": sum(k["tyre_load"] for k in c),
        }
        axle[key]["roll_stiffness"] = roll_stiffness(axle[key]["wheel_rate"], tyre_stiffness, axle[key]["track"])
    front, rear = axle["front"], axle["rear"]
    L = front["x"] - rear["x"]
    a, b = front["x"] - sprung[0], sprung[0] - rear["x"]
    h = float(com[2])

    # bounce and pitch
    K_f, K_r = 2.0 * front["ride_rate"], 2.0 * rear["ride_rate"]
    M, K, C = bounce_pitch_matrices(m_s, I_y, K_f, K_r, a, b, 2.0 * front["body_damping"], 2.0 * rear["body_damping"])
    freq, shapes = natural_modes(M, K)
    damped = damped_modes(M, C, K)
    # the bounce mode is the one whose node lies farther from the mass centre
    nodes = [abs(node_position(shapes[:, k])) for k in range(2)]
    labels = ("bounce", "pitch") if nodes[0] > nodes[1] else ("pitch", "bounce")
    modes = []
    for k, label in enumerate(labels):
        modes.append({"mode": label, "frequency_hz": float(freq[k]), "damped_natural_hz": damped[k][0],
                      "zeta": damped[k][1], "node_x": node_position(shapes[:, k]),
                      "shape": shapes[:, k].tolist()})
    axle_data = {key: {"m_u": 2 * v["effective_mass"], "k_w": 2 * v["wheel_rate"], "c_w": 2 * v["wheel_damping"],
                       "k_t": 2 * tyre_stiffness, "c_t": 2 * tyre_damping} for key, v in axle.items()}
    Mh, Kh, Ch = half_car_matrices(m_s, I_y, a, b, axle_data["front"], axle_data["rear"])
    freq_h, shapes_h = natural_modes(Mh, Kh)
    damped_h = damped_modes(Mh, Ch, Kh)
    half_car = [{"frequency_hz": float(freq_h[k]), "zeta": damped_h[k][1],
                 "shape": (shapes_h[:, k] / np.abs(shapes_h[:, k]).max()).tolist()} for k in range(4)]

    # roll
    h_axis = (front["roll_centre_height"] * b + rear["roll_centre_height"] * a) / L
    h_prime = float(sprung[2]) - h_axis
    K_phi = front["roll_stiffness"] + rear["roll_stiffness"]
    gradient = roll_gradient(m_s, h_prime, K_phi, g)
    K_s = sum(axle[k]["wheel_rate"] * axle[k]["track"] ** 2 / 2.0 for k in axle)
    K_t = sum(tyre_stiffness * axle[k]["track"] ** 2 / 2.0 for k in axle)
    if spin_inertia is None:
        spin_inertia = {}
        for n, c in vehicle.corners.items():
            wheel = c.model.bodies[c.model.wheel_joint.body]
            e = np.asarray(c.model.wheel_joint.axis, float)
            spin_inertia[n] = float(e @ wheel.inertia_chassis() @ e)
    # rolling radius: the wheel centre's height at rest unless the tyre's is given
    radius = rolling_radius or {n: eq.corner_outputs[n]["wheel.pos.z"] for n in CORNERS}
    G = sum(spin_inertia[n] / radius[n] for n in CORNERS)
    full = roll_gradient_full(m, h, m_s, float(sprung[2]), h_prime, K_s, K_t, G, g)

    # braking
    decel = deceleration_g * g
    dFz = load_transfer(m, decel, h, L)
    ad = anti_dive(front["contact_dx_ds"], beta, L, h)
    al = anti_lift(rear["contact_dx_ds"], beta, L, h)
    pitch = braking_pitch(m, decel, h, L, front["wheel_rate"], rear["wheel_rate"], tyre_stiffness, ad, al)
    pitch_plain = braking_pitch(m, decel, h, L, front["wheel_rate"], rear["wheel_rate"], tyre_stiffness)

    return {
        "gravity": g, "tyre_stiffness": tyre_stiffness, "tyre_damping": tyre_damping,
        "equilibrium": {"z": eq.z, "roll": eq.roll, "pitch": eq.pitch, "residual": eq.residual,
                        "travel": dict(eq.travel)},
        "corners": per_corner, "axles": axle,
        "vehicle": {"mass": m, "com": com.tolist(), "com_height": h, "wheelbase": L,
                    "sprung_mass": m_s, "sprung_com": sprung.tolist(), "sprung_pitch_inertia": I_y,
                    "a": a, "b": b, "weight_front_share": front["load"] / (front["load"] + rear["load"])},
        "bounce_pitch": {"modes": modes, "K_f": K_f, "K_r": K_r,
                         "ride_frequency_front_hz": math.sqrt(K_f / (m_s * b / L)) / (2 * math.pi),
                         "ride_frequency_rear_hz": math.sqrt(K_r / (m_s * a / L)) / (2 * math.pi)},
        "half_car": half_car,
        "roll": {"roll_axis_height": h_axis, "h_prime": h_prime, "roll_stiffness": K_phi,
                 "gradient": gradient, "gradient_deg_per_g": math.degrees(gradient * g),
                 "suspension_roll_stiffness": K_s, "tyre_roll_stiffness": K_t, "gyroscopic": G,
                 "gradient_full": full, "gradient_full_deg_per_g": math.degrees(full * g)},
        "braking": {"deceleration": decel, "front_share": beta, "load_transfer": dFz,
                    "anti_dive": ad, "anti_lift": al, "pitch": pitch, "pitch_deg": math.degrees(pitch),
                    "pitch_no_anti_deg": math.degrees(pitch_plain)},
    }


def hmmwv_reference(tyre_stiffness=TYRE_STIFFNESS, tyre_radius=TYRE_RADIUS, brake_front_share=0.62,
                    tyre_damping=TYRE_DAMPING, deceleration_g=0.5, tyre_load=None, cache=TABLE_CACHE):
    """The reference numbers of models/vehicles/hmmwv.toml (see `vehicle_reference`)."""
    vehicle, corners = build_hmmwv_corners(HMMWV, cache)
    return vehicle_reference(vehicle, corners, tyre_stiffness, tyre_radius, tyre_damping,
                             brake_front_share, deceleration_g, tyre_load)


def format_table(ref):
    """The reference numbers as a text table."""
    v, bp, roll, brk = ref["vehicle"], ref["bounce_pitch"], ref["roll"], ref["braking"]
    lines = [f"{'corner':8}{'s0 mm':>9}{'F_z N':>10}{'k_w(a)':>10}{'k_w(b)':>10}{'m_u kg':>9}"
             f"{'k_r N/m':>10}{'c_w Ns/m':>10}{'dy_cp/ds':>10}{'dx_cp/ds':>10}{'h_rc mm':>9}"]
    for name, c in ref["corners"].items():
        lines.append(f"{name:8}{c['travel'] * 1e3:9.4f}{c['tyre_load']:10.1f}{c['wheel_rate_spring']:10.0f}"
                     f"{c['wheel_rate_static']:10.0f}{c['effective_mass']:9.2f}{c['ride_rate']:10.0f}"
                     f"{c['wheel_damping']:10.0f}{c['contact_rate'][1]:10.4f}{c['contact_rate'][0]:10.4f}"
                     f"{c['roll_centre_height'] * 1e3:9.1f}")
    lines += [
        f"vehicle: m = {v['mass']:.2f} kg, h = {v['com_height']:.4f} m, L = {v['wheelbase']:.5f} m, "
        f"front weight share {v['weight_front_share']:.4f}",
        f"sprung: m_s = {v['sprung_mass']:.2f} kg, I_y = {v['sprung_pitch_inertia']:.1f} kg m2, "
        f"a = {v['a']:.4f} m, b = {v['b']:.4f} m, h_s = {v['sprung_com'][2]:.4f} m",
        f"ride rates per axle: K_f = {bp['K_f']:.0f}, K_r = {bp['K_r']:.0f} N/m; uncoupled ride "
        f"frequencies front {bp['ride_frequency_front_hz']:.3f} Hz, rear {bp['ride_frequency_rear_hz']:.3f} Hz"]
    for mode in bp["modes"]:
        lines.append(f"  {mode['mode']:7} {mode['frequency_hz']:.4f} Hz (damped model |lambda|/2pi "
                     f"{mode['damped_natural_hz']:.4f} Hz), zeta = {mode['zeta']:.4f}, node "
                     f"{mode['node_x']:+.3f} m forward of the sprung mass centre")
    lines.append("half car (with unsprung masses, tyre damping): " + ", ".join(
        f"{m['frequency_hz']:.3f} Hz zeta {m['zeta']:.3f}" for m in ref["half_car"]))
    ax = ref["axles"]
    lines += [
        f"roll centres: front {ax['front']['roll_centre_height'] * 1e3:.1f} mm, rear "
        f"{ax['rear']['roll_centre_height'] * 1e3:.1f} mm; axis under the sprung mass centre "
        f"{roll['roll_axis_height'] * 1e3:.1f} mm, h' = {roll['h_prime']:.4f} m",
        f"roll stiffness: front {ax['front']['roll_stiffness']:.0f}, rear {ax['rear']['roll_stiffness']:.0f} N m/rad;"
        f" roll gradient {roll['gradient_deg_per_g']:.3f} deg/g (series form), "
        f"{roll['gradient_full_deg_per_g']:.3f} deg/g (tyres under the whole transfer, gyroscopic)",
        f"braking at {brk['deceleration']:.4f} m/s2 (front share {brk['front_share']}): load transfer "
        f"{brk['load_transfer']:.1f} N, anti-dive {brk['anti_dive'] * 100:.1f} %, anti-lift "
        f"{brk['anti_lift'] * 100:.1f} %, pitch {brk['pitch_deg']:.4f} deg nose down "
        f"({brk['pitch_no_anti_deg']:.4f} deg without the anti geometry)"]
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_table(hmmwv_reference()))
