"""Blundell & Harty's hand calculations, done by the core: the figures a check compares.

- Eqs 4.336-4.338: the moment balance of the lower wishbone (Body 2) about its mass centre G2
  in its frame O2, with the book's position vectors (seed 001, eq 4.332, typed in here, not read
  from the model file), for the book's kinematic state w2 = 12.266 rad/s, a2 = 10.642 rad/s^2
  about Z2, spring, damper and tyre forces zero (the book's free-body diagram).
- Section 2.13: the gyroscopic moment of the swing arm's spinning wheel, against the rate of
  change of angular momentum written by hand.

The computations of tests/test_book.py (and tools/book_check.py) in importable form, for the
report's table of checks (`suspension-fmu report`); the tests hold the tolerances.
"""

import numpy as np

from suspension.mechanism import Mechanism

# Seed 001, eq 4.332 in O2, m (signs chosen as documented in models/double_wishbone.toml).
R_EG2 = np.array([-155.0, 5.0, 115.0]) * 1e-3
R_FG2 = np.array([-155.0, 5.0, -115.0]) * 1e-3
R_GG2 = np.array([120.0, -4.0, 0.0]) * 1e-3
I2 = np.diag([1.5e-3, 38e-3, 38e-3])  # kg m^2, principal, in O2
W2, A2 = 12.266, 10.642  # rad/s, rad/s^2 about Z2
BOOK_MOMENTS = (0.0, 0.0, 38e-3 * 10.642)  # N m: the right-hand sides of eqs 4.336-4.338
EQUATIONS = ("4.336", "4.337", "4.338")


def travel_state_for_arm_rotation(mech, body, axis, omega, alpha, s=0.0):
    """(ds/dt, d2s/dt2) that give `body` the angular velocity `omega` and acceleration `alpha`
    about `axis` (chassis components) at travel `s`."""
    st = mech.analyse(s)
    i = mech.index[body]
    ratio = float(st.jw[i] @ axis)  # rad per m of travel
    sd = omega / ratio
    sdd = (alpha - float(st.kw[i] @ axis) * sd * sd) / ratio
    return sd, sdd


def lower_wishbone_balance(model, corner):
    """The book's eqs 4.336-4.338 from the core's reactions on the double wishbone's lower arm.

    Returns a dict: `moments` (the three sums of R x F about G2, frame O2, N m), `book` (the
    book's right-hand sides), `scale` (a typical moment of these forces, 0.3 m x the largest
    force, to judge the residuals by), `forces` (joint -> force on Body 2 in O2, N) and
    `joint_moment` (the largest moment the spherical and in-line joints carry: none)."""
    mech = Mechanism(model)
    to_o2 = np.array(model.bodies["lower_arm"].axes)  # at design travel the arm is at design
    sd, sdd = travel_state_for_arm_rotation(mech, "lower_arm", to_o2[2], W2, A2)
    loads = {name: 0.0 for name in list(model.springs) + list(model.dampers)}
    rows = corner.inverse_dynamics(0.0, sd, sdd, fz=0.0, **loads)
    forces = {j: to_o2 @ np.array([rows[f"{j}.force.{k}"] for k in "xyz"]) for j in "EFG"}
    moments = sum(np.cross(r, forces[j]) for j, r in zip("EFG", (R_EG2, R_FG2, R_GG2)))
    scale = float(max(np.abs(np.concatenate(list(forces.values()))))) * 0.3
    joint_moment = max(abs(rows[f"{j}.moment.{k}"]) for j in "EFG" for k in "xyz")
    return {"moments": moments, "book": np.array(BOOK_MOMENTS), "scale": scale,
            "forces": forces, "joint_moment": joint_moment, "rate": sd, "acc": sdd}


def hand_rate_of_angular_momentum(m, pivot, omega_arm, spin):
    """dH/dt about the pivot of arm + wheel turning at constant omega_arm, wheel spinning."""
    total = np.zeros(3)
    for name, body in m.bodies.items():
        inertia = body.inertia_chassis()
        r = np.array(body.com) - pivot
        a = np.cross(omega_arm, np.cross(omega_arm, r))  # centripetal, constant rate
        w = omega_arm.copy()
        alpha = np.zeros(3)
        if name == "wheel":
            e = np.array(m.wheel_joint.axis)
            w = w + spin * e
            alpha = spin * np.cross(omega_arm, e)  # the spin axis turns with the arm
        total += inertia @ alpha + np.cross(w, inertia @ w) + body.mass * np.cross(r, a)
    return total


def swing_arm_gyroscopic_moment(model, corner, spin, omega=10.0):
    """The swing arm turning at `omega` rad/s about its pivot, its wheel spinning at `spin`
    rad/s, no gravity and no forces: the pivot's moment from the core against dH/dt by hand.

    Returns a dict: `moment` (the core's pivot moment, chassis axes, N m), `expected` (dH/dt
    by hand), `normal` (the unit vector at right angles to both axes), `gyroscopic` (I_spin
    spin omega, the wheel's gyroscopic moment about `normal`), `arm_only` (the same component
    without spin) and `axes_dot` (pivot axis . spin axis: 0 in the book's layout)."""
    mech = Mechanism(model)
    pivot_joint = model.joints["pivot"]
    axis = np.array(pivot_joint.axis)
    wheel_axis = np.array(model.wheel_joint.axis)
    sd, sdd = travel_state_for_arm_rotation(mech, "arm", axis, omega, 0.0)
    loads = {name: 0.0 for name in list(model.springs) + list(model.dampers)}
    rows = corner.inverse_dynamics(0.0, sd, sdd, spin=spin, fz=0.0, g=0.0, **loads)
    moment = np.array([rows[f"pivot.moment.{k}"] for k in "xyz"])
    pivot = np.array(model.points[pivot_joint.point])
    normal = np.cross(axis, wheel_axis)
    i_spin = float(wheel_axis @ model.bodies["wheel"].inertia_chassis() @ wheel_axis)
    return {"moment": moment, "expected": hand_rate_of_angular_momentum(model, pivot, omega * axis, spin),
            "normal": normal, "gyroscopic": i_spin * spin * omega,
            "arm_only": float(hand_rate_of_angular_momentum(model, pivot, omega * axis, 0.0) @ normal),
            "axes_dot": float(axis @ wheel_axis)}
