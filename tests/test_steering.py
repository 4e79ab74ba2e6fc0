"""Steered corners (double_wishbone, hmmwv_front): the rack as the second kinematic coordinate.

References: the exact assembly (`Mechanism(model).analyse(s, u=u)`: Newton on the constraint
equations, no tables) for toe, tie-rod geometry and the tables' coefficients; the principle of
virtual work, by central differences of the exact assembly's potential, for the rack force.
"""

import math
import re

import numpy as np
import pytest

from conftest import corner, model
from suspension.corner import InputError, TravelError
from suspension.forces import SpringLaw
from suspension.mechanism import Mechanism
from suspension.tables import _station_rows

STEERED = ("double_wishbone", "hmmwv_front")


def box_points(name, count, seed):
    """Random (travel, rack) points over the whole box of the model file's ranges."""
    m = model(name)
    rng = np.random.default_rng(seed)
    (lo, hi), (ulo, uhi) = m.travel, m.steering.travel
    return [(float(rng.uniform(lo, hi)), float(rng.uniform(ulo, uhi))) for _ in range(count)]


def outboard_axis(mech, st):
    """The spin axis turned to point outboard (to the side of the centre line the wheel is on)."""
    side = 1.0 if mech.wheel_centre0[1] >= 0.0 else -1.0
    e = st.spin_axis
    return e if e[1] * side > 0.0 else -e


def heading_angle(e_out, side):
    """Yaw angle of the wheel's rolling direction (axis x up, for a left wheel: forward)."""
    forward = np.cross(e_out * side, [0.0, 0.0, 1.0])
    return math.atan2(forward[1], forward[0])


# -- 1. toe and camber against the rack --------------------------------------------------------

@pytest.mark.parametrize("name", STEERED)
def test_toe_against_rack_is_the_exact_assembly(name):
    """toe = atan2(ex, |ey|), camber = -asin(ez) of the outboard spin axis of the exact assembly,
    at 16 random points over travel x rack, against the corner's outputs: to 1e-6 of the toe
    (camber) range over those points. Positive rack steers the left wheel to the right (the
    model file's [steering] description): the heading turns clockwise seen from above."""
    m = model(name)
    mech = Mechanism(m)
    c = corner(name)
    side = 1.0 if mech.wheel_centre0[1] >= 0.0 else -1.0
    toe, camber, got_toe, got_camber = [], [], [], []
    for s, u in box_points(name, 16, seed=1):
        e = outboard_axis(mech, mech.analyse(s, u=u))
        toe.append(math.atan2(e[0], abs(e[1])))
        camber.append(-math.asin(e[2]))
        c.set_inputs({"rack": u})
        c.set_state(travel=s)
        out = c.evaluate()
        got_toe.append(out["toe"])
        got_camber.append(out["camber"])
    toe_range, camber_range = np.ptp(toe), np.ptp(camber)
    assert toe_range > 0.5  # radians: the rack really steers
    toe_err = np.abs(np.subtract(got_toe, toe)).max()
    camber_err = np.abs(np.subtract(got_camber, camber)).max()
    print(f"\n{name}: toe off the exact assembly by {toe_err:.3g} rad ({toe_err / toe_range:.3g} of its "
          f"range {toe_range:.3g} rad), camber by {camber_err:.3g} rad ({camber_err / camber_range:.3g} of its range)")
    assert toe_err < 1e-6 * toe_range
    assert camber_err < 1e-6 * camber_range
    # Positive rack steers the left wheel to the right, at every travel.
    for s in np.linspace(*m.travel, 5):
        angles = [heading_angle(outboard_axis(mech, mech.analyse(float(s), u=float(u))), side)
                  for u in np.linspace(*m.steering.travel, 5)]
        assert np.all(np.diff(angles) < 0.0), (s, angles)


# -- 2. the tie rod ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", STEERED)
def test_tie_rod_keeps_its_length_and_the_rack_end_slides_on_its_axis(name):
    """Exact assembly over a travel x rack grid (ends included): the distance between the tie
    rod's upright point and its inner end is the design length to 1e-9 m, the inner end is the
    design point moved by u along the rack axis (1e-12 m). The tables' poses keep the length to
    1e-6 of it at random off-node points (the tables' position accuracy)."""
    m = model(name)
    mech = Mechanism(m)
    joint = m.joints[m.steering.joint]
    upright = mech.index[joint.body]
    p_design, q_design = m.point(joint.point), m.point(joint.other_point)
    length = joint.length if joint.length is not None else float(np.linalg.norm(q_design - p_design))
    axis = np.array(m.steering.axis, float)
    local = mech.local(upright, p_design)
    worst = 0.0
    for s in np.linspace(*m.travel, 7):
        guess = None
        for u in np.linspace(*m.steering.travel, 7):
            st = mech.analyse(float(s), guess, float(u))
            guess = st.pose
            outer = st.pose.r[upright] + st.pose.R[upright] @ local
            inner = st.pose.r[mech.rack]
            assert inner == pytest.approx(q_design + u * axis, abs=1e-12)
            worst = max(worst, abs(np.linalg.norm(outer - inner) - length))
    assert worst < 1e-9, f"tie rod length off by {worst:.3g} m"
    tables = corner(name).tables
    for s, u in box_points(name, 20, seed=2):
        r, R = tables.r(s, u), tables.R(s, u)
        outer = r[upright] + R[upright] @ local
        assert abs(np.linalg.norm(outer - r[mech.rack]) - length) < 1e-6 * length


# -- 3. rack force by virtual work -------------------------------------------------------------

@pytest.mark.parametrize("name", STEERED)
def test_rack_force_is_the_virtual_work_of_the_loads(name):
    """Quasi-static, travel held by the travel actuator (zero speeds and accelerations, gravity
    and the tyre as the inputs give them). For a virtual rack displacement du at fixed travel the
    joints do no work, nor does the travel actuator (the wheel centre's height is fixed), nor the
    vertical tyre force (it acts at the wheel centre, whose height is fixed); the dampers are at
    rest. What remains is the rack drive F du (steering.rack_force = the force the steering gear
    applies to the rack along its axis) and the potential V = sum m_i g z_i + sum V_spring(L):
        F du - dV = 0,  F = dV/du = sum m_i g dz_i/du - sum f_spring dL/du,
    the derivatives by central differences of the exact assembly at (s, u +- h). Also the
    massless rack's balance along its axis: F = tierod.force . axis (the tie rod's force on the
    upright, the rack feels the opposite). To 1e-6 of the largest term of the sum over the
    points (at design travel and rack the terms nearly cancel: a rack force of about 1 N)."""
    m = model(name)
    mech = Mechanism(m)
    c = corner(name)
    axis = np.array(m.steering.axis, float)
    laws = {n: SpringLaw(sp) for n, sp in m.springs.items()}
    h = 1e-5
    results = []
    for s, u in [(0.0, 0.0), (-0.05, 0.03), (0.04, -0.04), (0.07, 0.05)] + box_points(name, 4, seed=3):
        u = float(np.clip(u, m.steering.travel[0] + h, m.steering.travel[1] - h))
        c.set_inputs({"rack": u})
        rows = c.inverse_dynamics(s, 0.0, 0.0)
        st, plus, minus = (mech.analyse(s, u=u + d) for d in (0.0, h, -h))
        terms = list(m.gravity * mech.mass * (plus.pose.r[:-1, 2] - minus.pose.r[:-1, 2]) / (2 * h))
        for el in mech.elements:
            if el.name in m.springs:
                rate = (plus.element_geometry(el)[3] - minus.element_geometry(el)[3]) / (2 * h)
                terms.append(-laws[el.name](st.element_geometry(el)[3]) * rate)
        tie_rod = np.array([rows[f"{m.steering.joint}.force.{k}"] for k in "xyz"])
        results.append((s, u, rows["steering.rack_force"], sum(terms), tie_rod @ axis, max(map(abs, terms))))
    scale = max(r[5] for r in results)
    assert scale > 100.0  # newtons: the rack does carry load
    worst = max(abs(force - expected) for _, _, force, expected, _, _ in results) / scale
    print(f"\n{name}: rack force off the virtual work of the loads by {worst:.3g} of the largest term")
    for s, u, force, expected, along_tie_rod, _ in results:
        assert abs(force - expected) < 1e-6 * scale, (s, u, force, expected)
        assert abs(force - along_tie_rod) < 1e-9 * scale, (s, u, force, along_tie_rod)


# -- 4. table accuracy over the whole box ------------------------------------------------------

def floored_peak(peak, kinds, floor=1e-3, zero=1e-9):
    """Each (component, basis term) peak floored at `floor` x the largest peak of the same kind
    (force or moment rows) for that term; a term that is zero in theory for a kind (its largest
    peak below `zero` x that kind's largest over all terms, e.g. the spin-squared term of an
    axisymmetric wheel) is measured against that largest peak."""
    scale = np.array(peak, float)
    kinds = np.asarray(kinds)
    for k in set(kinds.tolist()):
        sel = kinds == k
        top = peak[sel].max(axis=0)
        top = np.where(top > zero * top.max(), top, top.max())
        scale[sel] = np.maximum(peak[sel], floor * top)
    return scale


def table_errors(name, count=60, seed=4):
    """Tables against the exact analysis at `count` random off-node points of the travel x rack
    box: {quantity: worst error as a fraction of its (floored) peak}, and printable lines."""
    c = corner(name)
    tables = c.tables
    mech = Mechanism(model(name))
    points = box_points(name, count, seed=seed)
    s_nodes, u_nodes = tables.nodes.s, tables.nodes.u
    exact = {"wheel centre": [], "positions": [], "EOM coefficients": [], "generalised mass": [], "reactions": []}
    got = {k: [] for k in exact}
    for s, u in points:
        assert np.abs(s_nodes - s).min() > 1e-9 and np.abs(u_nodes - u).min() > 1e-9  # off the nodes
        st = mech.analyse(s, u=u)
        sc = tables.scalars(s, u)
        exact["wheel centre"].append(st.wheel_centre[:2])
        got["wheel centre"].append(sc[c._wc:c._wc + 2])
        exact["positions"].append(st.pose.r[:-1].ravel())
        got["positions"].append(tables.r(s, u).ravel())
        exact["EOM coefficients"].append(-st.eom[1:] / st.eom[0])
        got["EOM coefficients"].append(sc[:tables.n_accel])
        exact["generalised mass"].append([st.eom[0]])
        got["generalised mass"].append([tables.mass(s, u)])
        exact["reactions"].append(_station_rows(mech, st))
        got["reactions"].append(tables.rows(s, u))
    report, worst = [], {}
    inner = [k for k, (s, _) in enumerate(points) if s_nodes[2] < s < s_nodes[-3]]
    for key in exact:
        e, g = np.array(exact[key]), np.array(got[key])
        errors = np.abs(g - e)
        err, peak = errors.max(axis=0), np.abs(e).max(axis=0)
        if key == "reactions":
            scale = floored_peak(peak, ["moment" if ".moment." in n else "force" for n in tables.row_names])
        elif key == "EOM coefficients":
            scale = floored_peak(peak[None], ["eom"])[0]
        else:
            scale = np.maximum(peak, 1e-3 * peak.max())
        rel = err / scale
        flat = int(np.argmax(rel))
        index = np.unravel_index(flat, rel.shape)
        at = int(np.argmax(errors.reshape(len(points), -1)[:, flat]))
        if key == "reactions":
            what = f"{tables.row_names[index[0]]} x {tables.basis[index[1]]}"
        elif key == "EOM coefficients":
            what = f"term {tables.basis[index[0] + 1]}"
        else:
            what = f"component {index[0]}"
        worst[key] = float(rel.max())
        # the same measure without the points within two travel intervals of the travel's ends
        inner_rel = float((errors[inner].max(axis=0) / scale).max())
        report.append(f"  {key:18} {worst[key]:.3g} of peak ({what}, at travel {points[at][0]:+.4f} m, "
                      f"rack {points[at][1]:+.4f} m); {inner_rel:.3g} more than two travel intervals "
                      f"from the travel's ends")
    lines = [f"{name}: tables against the exact analysis over the travel x rack box ({len(s_nodes)} x "
             f"{len(u_nodes)} nodes), worst at {count} random points:"] + report
    return worst, lines


@pytest.mark.parametrize("name", STEERED)
def test_tables_match_the_exact_analysis_over_the_travel_rack_box(name, capsys):
    """At 60 random off-node points of the whole travel x rack box: the wheel centre (X, Y; Z is
    the travel) and all bodies' mass-centre positions to 1e-6 of their peak over the box
    (positions floored at 1e-3 of the largest position). The EOM and reaction coefficients are
    measured too (printed, also without -s) and checked against the same aim in the next test."""
    worst, lines = table_errors(name)
    with capsys.disabled():
        print("\n" + "\n".join(lines))
    bad = {k: v for k, v in worst.items() if k in ("wheel centre", "positions") and not v < 1e-6}
    assert not bad, f"{name}: beyond 1e-6 of peak: {bad}"


@pytest.mark.xfail(strict=True, reason="aim not met (README, Steering tables): with 4 mm travel "
                   "nodes the EOM and reaction coefficients reach 1e-6 of peak only away from full "
                   "rebound (measured: double_wishbone 1.2e-6, hmmwv_front 7.9e-6 more than two "
                   "travel intervals from the ends; up to 2e-5 and 1.8e-3 in the last interval, "
                   "where the HMMWV's coefficients grow fourfold towards its reach); finer travel "
                   "nodes would take the FMU past 20 MB")
@pytest.mark.parametrize("name", STEERED)
def test_table_coefficients_meet_the_aim_over_the_whole_box(name):
    """The EOM coefficients (s'' per basis term, and the generalised mass) and the reaction
    coefficients (`Tables.rows(s, u)` against `tables._station_rows` of the exact station), each
    to 1e-6 of its peak over the box (kind floor: `floored_peak`)."""
    worst, _ = table_errors(name)
    bad = {k: v for k, v in worst.items() if not v < 1e-6}
    assert not bad, f"{name}: beyond 1e-6 of peak: {bad}"


# -- 5. rack range -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", STEERED)
def test_rack_beyond_its_range_is_refused(name):
    """A rack set beyond the model's range, or driven beyond it within an advance, is a
    TravelError naming the range; the failed advance leaves the state as it was."""
    c = corner(name)
    lo, hi = model(name).steering.travel
    for beyond in (hi + 1e-3, lo - 1e-3):
        with pytest.raises(TravelError, match=re.escape(f"rack = {beyond:+.6g} m is beyond the rack range")
                           + ".*" + re.escape(f"{lo:+.6g} .. {hi:+.6g} m")):
            c.set_inputs({"rack": beyond})
    assert c.inputs["rack"] == 0.0  # all or nothing
    c.set_inputs({"rack": hi - 0.005, "rack_v": 1.0})  # leaves the range after 5 ms
    c.advance(c.t + 2e-3)
    snapshot = c.snapshot()
    with pytest.raises(TravelError, match=r"rack .* beyond the rack range"):
        c.advance(c.t + 0.01)
    assert c.snapshot() == snapshot


def test_unsteered_corner_refuses_a_rack():
    c = corner("swing_arm")
    assert not c.steered
    for name in ("rack", "rack_v", "rack_a"):
        with pytest.raises(InputError, match="not steered"):
            c.set_inputs({name: 0.01})
    c.set_inputs({"rack": 0.0})  # zero is the only rack it has
    assert c.inputs["rack"] == 0.0
