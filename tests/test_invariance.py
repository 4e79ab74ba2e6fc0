"""Physics the reduction must respect whatever the model: equivalence of heave acceleration and
gravity, Galilean invariance, and the same mechanism written with other joints."""

import dataclasses

import numpy as np
import pytest

from conftest import corner, model
from suspension.corner import Corner
from suspension.model import Joint


def rows(out, names):
    return np.array([out[n] for n in names])


def reaction_names(m):
    return [f"{j}.{q}.{c}" for j in m.joints for q in ("force", "moment") for c in "xyz"]


@pytest.mark.parametrize("name", ["double_wishbone", "hmmwv_front"])
def test_heave_acceleration_acts_like_gravity(name):
    """A chassis accelerating upwards at a is, for the corner, gravity g + a (the tyre force
    taken equal): Einstein's equivalence, through the whole reduction and the reactions."""
    m = model(name)
    a = 2.5
    accelerating = corner(name)
    heavier = Corner(m.replace(gravity=m.gravity + a), tables=accelerating.tables)
    for c in (accelerating, heavier):
        c.set_state(travel=0.01, rate=0.2)
        c.set_input("spin", 20.0)
    accelerating.set_input("acc_z", a)
    # Same tyre force in both: the heavier corner's chassis at the other's height above the road
    # (its own ride height is lower: it sinks further into the tyre under its own weight).
    heavier.set_input("pos_z", accelerating.inputs["pos_z"])
    names = reaction_names(m)
    x, y = accelerating.evaluate(), heavier.evaluate()
    assert rows(x, names) == pytest.approx(rows(y, names), rel=1e-12, abs=1e-9)
    assert x["travel_acc"] == pytest.approx(y["travel_acc"], rel=1e-12)


def test_uniform_heave_velocity_is_invisible():
    """Chassis and road rising together at constant speed: the same motion relative to the
    chassis as both at rest (Galilean invariance), step by step."""
    name = "double_wishbone"
    still, moving = corner(name), corner(name)
    v = 0.4
    for c in (still, moving):
        c.set_state(travel=0.015, rate=0.0)
    moving.set_input("vel_z", v)
    moving.set_input("road_dz", v)
    for k in range(1, 201):
        for c in (still, moving):
            c.advance(k * 1e-3)
    assert moving.s == pytest.approx(still.s, abs=1e-12)
    assert moving.evaluate()["G.force.z"] == pytest.approx(still.evaluate()["G.force.z"], rel=1e-9)
    assert moving.inputs["pos_z"] - moving.ride_height == pytest.approx(v * 0.2, rel=1e-12)


def test_revolute_pivot_equals_spherical_plus_inline():
    """The lower wishbone on one revolute joint at E (axis E-F) moves like the spherical E +
    in-line F pair, and the revolute carries the pair's total force and moment about E."""
    m = model("double_wishbone")
    joints = dict(m.joints)
    e, f = joints["E"], joints.pop("F")
    axis = np.subtract(m.points["F"], m.points["E"])
    joints["E"] = dataclasses.replace(e, type="revolute", axis=tuple(axis / np.linalg.norm(axis)))
    revolute = m.replace(joints=joints)
    pair, single = corner("double_wishbone"), Corner(revolute)
    for c in (pair, single):
        c.set_state(travel=-0.02, rate=0.7)
        c.set_input("spin", 40.0)
        c.set_input("tyre_fx", 1500.0)
    a, b = pair.evaluate(), single.evaluate()
    assert a["travel_acc"] == pytest.approx(b["travel_acc"], rel=1e-9)
    fe = rows(a, [f"E.force.{c}" for c in "xyz"])
    ff = rows(a, [f"F.force.{c}" for c in "xyz"])
    st = pair.tables.mech.analyse(-0.02)
    i = pair.tables.mech.index["lower_arm"]
    pe = st.pose.r[i] + st.pose.R[i] @ pair.tables.mech.local(i, m.point("E"))
    pf = st.pose.r[i] + st.pose.R[i] @ pair.tables.mech.local(i, m.point("F"))
    total = fe + ff
    moment_about_e = np.cross(pf - pe, ff)  # spherical and in-line carry no moment
    assert rows(b, [f"E.force.{c}" for c in "xyz"]) == pytest.approx(total, rel=1e-8, abs=1e-6)
    assert rows(b, [f"E.moment.{c}" for c in "xyz"]) == pytest.approx(moment_about_e, rel=1e-8, abs=1e-6)
    for name in ("G", "C", "tierod", "hub"):
        names = [f"{name}.force.{c}" for c in "xyz"]
        assert rows(b, names) == pytest.approx(rows(a, names), rel=1e-8, abs=1e-6)


def test_a_corner_pickles_and_continues_identically():
    """Design studies ship corners to worker processes (Dask): a pickled corner must carry on
    bit-identically."""
    import pickle

    c = corner("double_wishbone")
    c.set_input("road_z", 0.02)
    c.advance(0.01)
    clone = pickle.loads(pickle.dumps(c))
    for k in range(3, 101):
        c.advance(k * 5e-3)
        clone.advance(k * 5e-3)
    assert clone.evaluate() == c.evaluate()


def test_universal_joint_plus_link_equals_revolute():
    """The swing arm on a universal joint (arm axis X, chassis axis Z) whose Z rotation a link
    blocks moves like the arm on its revolute joint; the two carry the revolute's reaction."""
    m = model("swing_arm")
    pivot = m.joints["pivot"]
    points = dict(m.points, link_chassis=(0.1, -0.2, 0.0))
    joints = dict(m.joints)
    joints["pivot"] = dataclasses.replace(pivot, type="universal", axis=(1.0, 0.0, 0.0),
                                          other_axis=(0.0, 0.0, 1.0))
    joints["stay"] = Joint(name="stay", type="link", body="arm", other="chassis",
                           point="pivot_front", other_point="link_chassis")
    universal = m.replace(points=points, joints=joints)
    from suspension.mechanism import check_mechanism
    check_mechanism(universal)  # 1 degree of freedom, no redundancy
    a, b = corner("swing_arm"), Corner(universal)
    for c in (a, b):
        c.set_state(travel=0.03, rate=-0.6)
        c.set_input("spin", 60.0)
        c.set_input("tyre_fy", 800.0)
    x, y = a.evaluate(), b.evaluate()
    assert y["travel_acc"] == pytest.approx(x["travel_acc"], rel=1e-9)
    assert rows(y, [f"axle.force.{c}" for c in "xyz"]) == pytest.approx(rows(x, [f"axle.force.{c}" for c in "xyz"]), rel=1e-9, abs=1e-6)
    total = rows(y, [f"pivot.force.{c}" for c in "xyz"]) + rows(y, [f"stay.force.{c}" for c in "xyz"])
    assert total == pytest.approx(rows(x, [f"pivot.force.{c}" for c in "xyz"]), rel=1e-9, abs=1e-6)
    assert y["stay.force.x"] != 0.0 or y["stay.force.y"] != 0.0  # the link does carry load


def test_body_split_by_a_fixed_joint_changes_nothing():
    """The double wishbone's upright cut in two bodies joined by a fixed joint (mass and inertia
    shared out, same total) gives the same motion and the same reactions elsewhere."""
    m = model("double_wishbone")
    up = m.bodies["upright"]
    com = np.array(up.com)
    offset = np.array([0.0, 0.0, 0.08])
    half = dataclasses.replace(up, name="upright", mass=up.mass / 2, com=tuple(com + offset))
    other = dataclasses.replace(up, name="upright_top", mass=up.mass / 2, com=tuple(com - offset))
    # Parallel axes: the two halves at +-offset carry I_total/2 - m/2 |d|^2 (1 - d d^T/|d|^2) each.
    d = offset
    shift = (up.mass / 2) * (d @ d * np.eye(3) - np.outer(d, d))
    inertia = tuple(map(tuple, np.array(up.inertia) / 2 - shift))
    bodies = dict(m.bodies, upright=dataclasses.replace(half, inertia=inertia),
                  upright_top=dataclasses.replace(other, inertia=inertia))
    joints = dict(m.joints)
    joints["C"] = dataclasses.replace(m.joints["C"], other="upright_top")
    joints["weld"] = Joint(name="weld", type="fixed", body="upright_top", other="upright", point="C")
    split = m.replace(bodies=bodies, joints=joints)
    from suspension.mechanism import check_mechanism
    check_mechanism(split)
    a, b = corner("double_wishbone"), Corner(split)
    for c in (a, b):
        c.set_state(travel=0.02, rate=0.9)
        c.set_input("spin", 40.0)
        c.set_input("tyre_fx", -2000.0)
    x, y = a.evaluate(), b.evaluate()
    assert y["travel_acc"] == pytest.approx(x["travel_acc"], rel=1e-9)
    for joint in ("E", "F", "G", "A", "B", "C", "tierod", "hub"):
        names = [f"{joint}.{q}.{c}" for q in ("force", "moment") for c in "xyz"]
        assert rows(y, names) == pytest.approx(rows(x, names), rel=1e-8, abs=1e-6)


@pytest.mark.parametrize("name", ["double_wishbone", "hmmwv_front"])
def test_mirrored_corner_gives_mirrored_reactions(name):
    """The right corner made from left data: forces mirror (Fy flips), moments are pseudo-vectors
    (Mx, Mz flip), and travel, camber, toe, element forces are the same. Rolling forward is +Y
    spin for both wheels, so the same spin input gives the mirrored gyroscopic loads. The tyre
    forces are along the wheel heading (tyre_fx) and at right angles to it, positive to the left
    (tyre_fy), in the road plane: the mirrored heading has its Y component flipped, so the same
    tyre_fx and the opposite tyre_fy are the mirrored tyre force (as they were in chassis axes)."""
    from suspension.mechanism import check_mechanism
    from suspension.model import mirror

    left = model(name)
    right = mirror(left, name=f"{name}_right")
    check_mechanism(right)
    a, b = corner(name), Corner(right)
    assert b.static_tyre_load == pytest.approx(a.static_tyre_load, rel=1e-10)
    for c, fy in ((a, 900.0), (b, -900.0)):
        c.set_state(travel=0.025, rate=-0.4)
        c.set_input("spin", 35.0)
        c.set_input("spin_acc", 20.0)
        c.set_input("tyre_fx", -1500.0)
        c.set_input("tyre_fy", fy)
    x, y = a.evaluate(), b.evaluate()
    for joint in list(left.joints) + ["chassis"]:
        for q, signs in (("force", (1, -1, 1)), ("moment", (-1, 1, -1))):
            for comp, sign in zip("xyz", signs):
                key = f"{joint}.{q}.{comp}"
                assert y[key] == pytest.approx(sign * x[key], rel=1e-9, abs=1e-6), key
    for key in ("travel_acc", "camber", "toe", "tyre.force.z", "wheel_centre.z"):
        assert y[key] == pytest.approx(x[key], rel=1e-9, abs=1e-12), key
    assert y["wheel_centre.y"] == pytest.approx(-x["wheel_centre.y"], rel=1e-12)
    assert abs(x["toe"]) > 1e-4 or abs(x["camber"]) > 1e-4  # the angles are not trivially zero
