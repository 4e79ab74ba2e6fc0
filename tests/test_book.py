"""Blundell & Harty's own numbers and equations (seeds 000 and 001), against the core.

Eqs 4.336-4.338: moment balance of the lower wishbone (Body 2) about its mass centre G2 in its
frame O2, with the book's position vectors in mm typed in here from the seed (not read from the
model file), for the book's kinematic state w2 = 12.266 rad/s, a2 = 10.642 rad/s^2 about Z2.
Section 2.13: the gyroscopic moment of the swing arm's spinning wheel.
"""

import numpy as np
import pytest

from conftest import corner, model
from suspension.mechanism import Mechanism
from suspension_fmu.book import (A2, I2, R_EG2, R_FG2, R_GG2, W2, hand_rate_of_angular_momentum,
                                 lower_wishbone_balance, travel_state_for_arm_rotation)


def test_model_has_the_seed_geometry():
    m = model("double_wishbone")
    arm = m.bodies["lower_arm"]
    to_o2 = np.array(arm.axes)
    for point, expected in (("E", R_EG2), ("F", R_FG2), ("G", R_GG2)):
        got = to_o2 @ (np.array(m.points[point]) - np.array(arm.com))
        assert got == pytest.approx(expected, abs=1e-12)
    assert np.array(arm.inertia) == pytest.approx(I2, abs=1e-15)


def test_book_lower_wishbone_moment_balance():
    b = lower_wishbone_balance(model("double_wishbone"), corner("double_wishbone"))
    eq436, eq437, eq438 = b["moments"]
    scale = b["scale"]  # N*m: typical moment of these forces
    assert scale > 1.0  # the reactions are not trivially zero
    assert eq436 == pytest.approx(0.0, abs=1e-9 * scale)
    assert eq437 == pytest.approx(0.0, abs=1e-9 * scale)
    assert eq438 == pytest.approx(38e-3 * 10.642, abs=1e-9 * scale)
    assert 38e-3 * 10.642 == pytest.approx(0.404396, abs=1e-12)
    # The gyroscopic part of eq 4.334 is zero for rotation about one principal axis.
    w = np.array([0.0, 0.0, W2])
    assert np.cross(w, I2 @ w) == pytest.approx(np.zeros(3), abs=1e-15)
    # The spherical and in-line joints carry no moment.
    assert b["joint_moment"] < 1e-9 * scale


def test_book_reactions_are_the_body_frame_outputs():
    """The core's own body-frame outputs (frame O2) agree with the rotated chassis-frame ones."""
    m = model("double_wishbone")
    c = corner("double_wishbone")
    c.set_state(travel=0.01, rate=0.3)
    chassis = c.evaluate()
    body = c.body_frame_reactions()
    st = Mechanism(m).analyse(0.01)
    to_o2 = st.body_frame("lower_arm")
    for joint in "EFG":
        f = np.array([chassis[f"{joint}.force.{k}"] for k in "xyz"])
        fb = np.array([body[f"{joint}.force_body.{k}"] for k in "xyz"])
        assert fb == pytest.approx(to_o2 @ f, rel=1e-8, abs=1e-8 * np.abs(f).max())


@pytest.mark.parametrize("spin", [0.0, 50.0, -80.0])
def test_book_swing_arm_gyroscopic_moment(spin):
    m = model("swing_arm")
    c = corner("swing_arm")
    mech = Mechanism(m)
    pivot_joint = m.joints["pivot"]
    axis = np.array(pivot_joint.axis)
    wheel_axis = np.array(m.wheel_joint.axis)
    assert abs(axis @ wheel_axis) < 1e-12  # the book's layout: axes at right angles
    omega = 10.0
    sd, sdd = travel_state_for_arm_rotation(mech, "arm", axis, omega, 0.0)
    loads = {name: 0.0 for name in list(m.springs) + list(m.dampers)}
    rows = c.inverse_dynamics(0.0, sd, sdd, spin=spin, fz=0.0, g=0.0, **loads)
    moment = np.array([rows[f"pivot.moment.{k}"] for k in "xyz"])
    pivot = np.array(m.points[pivot_joint.point])
    expected = hand_rate_of_angular_momentum(m, pivot, omega * axis, spin)
    assert moment == pytest.approx(expected, abs=1e-9 * max(1.0, np.abs(expected).max()))
    normal = np.cross(axis, wheel_axis)  # at right angles to both axes
    i_spin = float(wheel_axis @ m.bodies["wheel"].inertia_chassis() @ wheel_axis)
    arm_only = hand_rate_of_angular_momentum(m, pivot, omega * axis, 0.0) @ normal
    assert moment @ normal == pytest.approx(i_spin * spin * omega + arm_only, abs=1e-9 * (1 + abs(i_spin * spin * omega)))


def test_euler_equations_with_products_of_inertia_against_dh_dt():
    """The Newton-Euler moment the core uses for a body with products of inertia (HMMWV upper
    arm, tilted swing-arm model bodies) equals the time derivative of H = R I R^T w, evaluated
    by finite differences along a trajectory of the exact mechanism."""
    name = "double_wishbone"
    m = model(name)
    mech = Mechanism(m)
    i = mech.index["upper_arm"]
    assert np.abs(np.array(m.bodies["upper_arm"].inertia) - np.diag(np.diag(m.bodies["upper_arm"].inertia))).max() > 0
    s0, v0, acc = 0.01, 0.8, -3.0
    def state(t):
        return s0 + v0 * t + 0.5 * acc * t * t, v0 + acc * t
    def momentum(t):
        s, sd = state(t)
        st = mech.analyse(s)
        return st.inertia[i] @ (st.jw[i] * sd)
    h = 1e-5
    dh_dt = (momentum(h) - momentum(-h)) / (2 * h)
    st = mech.analyse(s0)
    core_moment = st.D["sdd"][i, 3:] * acc + st.D["sd2"][i, 3:] * v0 * v0
    assert core_moment == pytest.approx(dh_dt, rel=1e-6, abs=1e-9)
