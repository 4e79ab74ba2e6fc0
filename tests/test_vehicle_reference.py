"""The vehicle reference calculations (fmu_src/vehicle/reference.py) against closed forms that do
not use them: textbook frequencies and damping ratios, a geometric roll centre, a velocity
analysis from the hardpoints, moment balances worked by hand.

`pytest -s tests/test_vehicle_reference.py` also prints the HMMWV's reference table. The HMMWV
corners use the cached kinematic tables in dist/vehicle/.tables (solved once, about 40 s)."""

import functools
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from conftest import corner, model
from vehicle import reference


@functools.lru_cache(maxsize=None)
def hmmwv():
    """(vehicle data, corners, reference dict) for models/vehicles/hmmwv.toml, once."""
    vehicle, corners = reference.build_hmmwv_corners()
    return vehicle, corners, reference.vehicle_reference(vehicle, corners, brake_front_share=0.62)


# -- bounce and pitch ---------------------------------------------------------------------------

def test_symmetric_bounce_pitch_uncouples():
    m, I_y, K, a = 1500.0, 2500.0, 40000.0, 1.3  # a = b, K_f = K_r = K
    M, Kmat, _ = reference.bounce_pitch_matrices(m, I_y, K, K, a, a)
    freq, shapes = reference.natural_modes(M, Kmat)
    bounce = math.sqrt(2 * K / m) / (2 * math.pi)
    pitch = math.sqrt(K * (a * a + a * a) / I_y) / (2 * math.pi)
    assert freq == pytest.approx(sorted([bounce, pitch]), rel=1e-12)
    heave = int(np.argmin(np.abs(shapes[1])))  # the pure heave mode has no pitch
    assert freq[heave] == pytest.approx(bounce, rel=1e-12)
    assert abs(shapes[1, heave]) < 1e-12 and abs(shapes[0, 1 - heave]) < 1e-12


def test_general_bounce_pitch_roots_of_the_characteristic_polynomial():
    m, I_y, K_f, K_r, a, b = 1800.0, 3000.0, 50000.0, 62000.0, 1.2, 1.6
    M, K, _ = reference.bounce_pitch_matrices(m, I_y, K_f, K_r, a, b)
    freq, _ = reference.natural_modes(M, K)
    # det(K - w^2 M) = m I w^4 - (m K22 + I K11) w^2 + (K11 K22 - K12^2), K written out by hand
    K11, K12, K22 = K_f + K_r, -K_f * a + K_r * b, K_f * a * a + K_r * b * b
    det_K = K11 * K22 - K12 ** 2
    for f in freq:
        w2 = (2 * math.pi * f) ** 2
        assert abs(m * I_y * w2 ** 2 - (m * K22 + I_y * K11) * w2 + det_K) < 1e-9 * det_K
        assert abs(np.linalg.det(K - w2 * M)) < 1e-9 * det_K
    p, q = (m * K22 + I_y * K11) / (m * I_y), det_K / (m * I_y)
    roots = [(p - math.sqrt(p * p - 4 * q)) / 2, (p + math.sqrt(p * p - 4 * q)) / 2]
    assert [(2 * math.pi * f) ** 2 for f in freq] == pytest.approx(roots, rel=1e-12)


def test_damping_ratio_of_a_single_mass():
    m, k, c = 400.0, 30000.0, 2000.0
    (f_n, zeta), = reference.damped_modes(np.array([[m]]), np.array([[c]]), np.array([[k]]))
    assert zeta == pytest.approx(c / (2 * math.sqrt(k * m)), rel=1e-12)
    assert f_n == pytest.approx(math.sqrt(k / m) / (2 * math.pi), rel=1e-12)


def test_half_car_with_rigid_wheels_is_the_two_dof_model():
    """Light unsprung masses on near-rigid tyres (1 kg, 1e10 N/m: wheel hop at 16 kHz): the half
    car's body modes are the 2-DOF model's with the wheel rates as ride rates."""
    m, I_y, a, b = 1800.0, 3000.0, 1.2, 1.6
    front = {"m_u": 1.0, "k_w": 50000.0, "c_w": 3000.0, "k_t": 1e10, "c_t": 0.0}
    rear = {"m_u": 1.0, "k_w": 62000.0, "c_w": 3500.0, "k_t": 1e10, "c_t": 0.0}
    M2, K2, C2 = reference.bounce_pitch_matrices(m, I_y, 50000.0, 62000.0, a, b, 3000.0, 3500.0)
    Mh, Kh, Ch = reference.half_car_matrices(m, I_y, a, b, front, rear)
    assert reference.natural_modes(Mh, Kh)[0][:2] == pytest.approx(reference.natural_modes(M2, K2)[0], rel=1e-5)
    two = reference.damped_modes(M2, C2, K2)
    half = reference.damped_modes(Mh, Ch, Kh)[:2]
    assert [z for _, z in half] == pytest.approx([z for _, z in two], rel=1e-5)


# -- wheel rate ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["fl", "fr", "rl", "rr"])
def test_hmmwv_wheel_rate_two_ways(name):
    c = hmmwv()[2]["corners"][name]
    assert c["wheel_rate_spring"] == pytest.approx(c["wheel_rate_static"], rel=1e-2)
    # the spring side of the static load: F_s MR + unsprung weight (a separate check of F*)
    assert c["spring_force"] == pytest.approx(c["spring_force_core"], rel=1e-9)


def test_swing_arm_wheel_rate_two_ways():
    c = corner("swing_arm", external_tyre=True)
    r = reference.corner_reference(c, 0.0, c.ride_height)
    assert r["wheel_rate_spring"] == pytest.approx(r["wheel_rate_static"], rel=1e-2)
    # linear spring, vertical at design 0.30 m out on a 0.45 m arm: MR = 2/3, k_s = 59500 N/m
    assert r["motion_ratio"] == pytest.approx(0.30 / 0.45, rel=1e-6)
    assert r["spring_rate"] == 59500.0


# -- roll centre --------------------------------------------------------------------------------

def test_swing_axle_roll_centre_is_at_the_pivot():
    """A swing axle turns about its pivot, so the front-view instant centre is the pivot and
    the line from the contact patch through it meets the centre line (y = 0) at the height
    z_ic + (z_ic - z_cp) y_ic / (y_cp - y_ic) above the road; here the pivot is on the centre
    line, so the roll centre is the pivot itself."""
    m = model("swing_arm")
    c = corner("swing_arm", external_tyre=True)
    rho = c.ride_height  # the corner's own static equilibrium at design: wheel centre above road
    wc, pivot = m.point("wheel_centre"), m.point("pivot")
    road = wc[2] - rho
    y_cp, z_cp, y_ic, z_ic = wc[1], road, pivot[1], pivot[2]
    geometric = z_ic + (z_ic - z_cp) * y_ic / (y_cp - y_ic) - road
    r = reference.corner_reference(c, 0.0, rho)
    assert r["roll_centre_height"] == pytest.approx(geometric, abs=1e-3)
    assert abs(r["roll_centre_height"] - geometric) < 1e-6
    assert abs(r["wheel_centre_rate"][1]) < 1e-6  # all of it from the camber rate at design


def wishbone_contact_rate(m, rho):
    """Velocity per unit travel of the upright's contact point (rho below the wheel centre) of
    a double wishbone at design, from the hardpoints alone. Unknowns: the arms' rates w_L, w_U
    about their pivot axes and the upright's angular velocity W. The ball joints move
    v_G = w_L u_L x (G - P_L), v_C = w_U u_U x (C - P_U); the upright is rigid,
    v_C = v_G + W x (C - G); the tie rod keeps its length, (v_G + W x (T - G)) . (T - T0) = 0;
    the wheel centre rises at unit rate."""
    P = lambda name: np.asarray(m.point(name), float)
    G, C, T, T0, wc = P("lca_ball"), P("uca_ball"), P("tierod_upright"), P("tierod_chassis"), P("spindle")

    def arm(front, back, ball):
        u = P(front) - P(back)
        return np.cross(u / np.linalg.norm(u), ball - P(front))

    def skew(r):
        return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])

    aL, aU = arm("lca_front", "lca_back", G), arm("uca_front", "uca_back", C)
    A, rhs = np.zeros((5, 5)), np.zeros(5)
    A[:3, 0], A[:3, 1], A[:3, 2:] = -aL, aU, skew(C - G)  # v_C - v_G - W x (C - G) = 0
    d = T - T0
    A[3, 0], A[3, 2:] = d @ aL, -d @ skew(T - G)
    A[4, 0], A[4, 2:], rhs[4] = aL[2], -skew(wc - G)[2], 1.0
    x = np.linalg.solve(A, rhs)
    cp = wc - [0.0, 0.0, rho]
    return aL * x[0] - skew(cp - G) @ x[2:]


@pytest.mark.parametrize("name", ["fl", "fr", "rl"])
def test_hmmwv_contact_rates_from_the_hardpoints(name):
    vehicle, corners, ref = hmmwv()
    rho = ref["corners"][name]["rho"]
    r = reference.corner_reference(corners[name], 0.0, rho, vehicle.corners[name].mount)
    expected = wishbone_contact_rate(vehicle.corners[name].model, rho)
    assert r["contact_rate"] == pytest.approx(expected.tolist(), abs=1e-5)
    y = vehicle.corners[name].mount[1] + vehicle.corners[name].model.point("spindle")[1]
    assert r["roll_centre_height"] == pytest.approx(y * expected[1] / expected[2], abs=1e-3)


def test_contact_rates_are_the_jacking_coefficients():
    """Virtual work: a horizontal tyre force F at the contact point changes the travel force the
    corner needs by F times the contact point's motion per travel, as the vertical load does
    with dz_cp/ds = 1: the force-based roll centre and anti-dive equal the kinematic ones."""
    vehicle, corners, ref = hmmwv()
    for name in ("fl", "rl"):
        c, r = corners[name], ref["corners"][name]
        reference.hold(c, r["travel"], rho=r["rho"])
        act = lambda **kw: c.inverse_dynamics(r["travel"], 0.0, 0.0, **kw)["travel_actuator.force"]
        base = act(fz=0.0)
        per_fz = act(fz=1000.0) - base
        assert (act(fz=0.0, fx=1000.0) - base) / per_fz == pytest.approx(r["contact_rate"][0], abs=1e-6)
        assert (act(fz=0.0, fy=1000.0) - base) / per_fz == pytest.approx(r["contact_rate"][1], abs=1e-6)


# -- roll gradient and load transfer ------------------------------------------------------------

def test_roll_gradient_is_the_moment_balance():
    m, h, K_phi, g = 1500.0, 0.45, 60000.0, 9.80665
    # by hand: m g h' = 1500 x 9.80665 x 0.45 = 6619.48875 N m; K - m g h' = 53380.51125 N m/rad
    assert reference.roll_gradient(m, h, K_phi, g) * g == pytest.approx(6619.48875 / 53380.51125, rel=1e-12)

    def balance(phi, a_y):  # spring moment against the sprung mass's lateral and weight moments
        return K_phi * phi - m * a_y * h * math.cos(phi) - m * g * h * math.sin(phi)

    a_y = 1e-4 * g
    phi = brentq(balance, 0.0, 0.1, args=(a_y,), xtol=1e-16)
    assert phi / a_y == pytest.approx(reference.roll_gradient(m, h, K_phi, g), rel=1e-6)


def test_hmmwv_load_transfer_is_the_moment_balance_about_a_contact_patch():
    vehicle, corners, ref = hmmwv()
    v, axles, brk = ref["vehicle"], ref["axles"], ref["braking"]
    m, g, a = v["mass"], ref["gravity"], brk["deceleration"]
    x_f, x_r, x_g, h = axles["front"]["x"], axles["rear"]["x"], v["com"][0], v["com_height"]
    # at rest, moments about the rear contact patch: F_f L = m g (x_g - x_r); the equilibrium's loads
    static_front = m * g * (x_g - x_r) / (x_f - x_r)
    assert axles["front"]["load"] == pytest.approx(static_front, rel=1e-6)
    assert axles["front"]["load"] + axles["rear"]["load"] == pytest.approx(m * g, rel=1e-9)
    # braking: the inertia force m a acts forward at the mass centre, h above the road
    braking_front = (m * g * (x_g - x_r) + m * a * h) / (x_f - x_r)
    assert brk["load_transfer"] == pytest.approx(braking_front - static_front, rel=1e-12)
    assert brk["load_transfer"] == pytest.approx(m * a * h / v["wheelbase"], rel=1e-12)


def test_braking_pitch_without_anti_geometry_is_the_ride_rate_form():
    m, a, h, L, k_f, k_r, k_t = 2500.0, 4.9, 0.65, 3.3, 60000.0, 58000.0, 400000.0
    dF = m * a * h / L
    K_f, K_r = 2 * reference.ride_rate(k_f, k_t), 2 * reference.ride_rate(k_r, k_t)
    assert reference.braking_pitch(m, a, h, L, k_f, k_r, k_t) == pytest.approx((dF / K_f + dF / K_r) / L, rel=1e-12)
    # full anti-dive and anti-lift: only the tyres deflect
    assert reference.braking_pitch(m, a, h, L, k_f, k_r, k_t, 1.0, 1.0) == pytest.approx(dF / k_t / L, rel=1e-12)


# -- the HMMWV's numbers ------------------------------------------------------------------------

def test_hmmwv_reference_table():
    vehicle, corners, ref = hmmwv()
    assert ref["equilibrium"]["residual"] < 1e-9
    bounce, pitch = {m["mode"]: m for m in ref["bounce_pitch"]["modes"]}.values()
    assert abs(bounce["node_x"]) > ref["vehicle"]["wheelbase"] / 2 > abs(pitch["node_x"])
    for two, half in zip(ref["bounce_pitch"]["modes"], ref["half_car"][:2]):
        assert half["frequency_hz"] == pytest.approx(two["frequency_hz"], rel=0.02)
    print("\n" + reference.format_table(ref))
