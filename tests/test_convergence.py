"""Accuracy of the tables and of the integrator, against references that do not share them.

Reference trajectory: scipy's DOP853 at rtol 1e-10 on tables four times finer in travel (the
rack held at 0, a node of every rack grid: the reference needs only three rack nodes); reference
reactions: the exact mechanism analysis (Newton assembly, no interpolation) at the reference
trajectory. Road: a 50 mm half-cosine bump, given to both as the same piecewise-linear signal
(value and slope at each communication point).
"""

import numpy as np
import pytest

from conftest import corner, model
from suspension.corner import InputError, TravelError
from suspension.tables import DEFAULT_SPACING
from suspension_fmu.physics_checks import (bump_times, exact_joint_forces, joint_rows, reference_tables,
                                           relative_error, road_holds, run_corner, run_reference)


@pytest.fixture(scope="module", params=["double_wishbone", "hmmwv_front", "swing_arm"])
def bump_run(request):
    name = request.param
    times = bump_times()
    z, dz = road_holds(times)
    ref, states = run_reference(model(name), reference_tables(corner(name).tables.mech), times, z, dz)
    exact = exact_joint_forces(ref, times, z, dz, states)
    return name, times, z, dz, states, exact


def test_joint_forces_converge_to_the_reference(bump_run):
    name, times, z, dz, states, exact = bump_run
    m = model(name)
    got = joint_rows(run_corner(corner(name), times, z, dz), m)
    assert np.abs(exact).max() > 1000.0  # a real load case
    err = relative_error(got, exact)
    # The issue asks for 0.1 % of the peak; events located within the step give far better
    # (about 1e-6 measured), so hold that with margin: a lost event shows up here.
    assert err < 1e-5, f"{name}: joint forces off the reference by {err:.3g} of their peak"
    half = joint_rows(run_corner(corner(name, max_step=5e-4), times, z, dz), m)
    change = relative_error(half, got)
    assert change < 1e-5, f"{name}: halving the internal step changes the forces by {change:.3g}"
    travel = np.array([s for s, _ in states])
    assert travel.max() > 0.02  # the bump moved the wheel


def test_communication_step_splitting_does_not_matter():
    """Irregular communication steps give the same outputs at shared times as 1 ms steps."""
    name = "double_wishbone"
    rng = np.random.default_rng(7)
    regular = corner(name)
    irregular = corner(name)
    for c in (regular, irregular):
        c.set_input("road_z", 0.03)  # a step up at t = 0, then held
    marks = np.round(np.arange(0.01, 0.31, 0.01), 12)
    worst = 0.0
    for mark in marks:
        while regular.t < mark - 1e-12:
            regular.advance(min(mark, regular.t + 1e-3))
        while irregular.t < mark - 1e-12:
            irregular.advance(min(mark, irregular.t + rng.uniform(2e-4, 7e-3)))
        a, b = regular.evaluate(), irregular.evaluate()
        worst = max(worst, abs(a["G.force.z"] - b["G.force.z"]) / abs(a["G.force.z"]))
    assert worst < 1e-5


@pytest.mark.parametrize("name", ["double_wishbone", "hmmwv_front"])
def test_tables_match_the_exact_analysis_between_nodes(name):
    """Off the nodes (at u = 0, an exact rack node): positions, generalised mass and joint forces
    against the exact analysis. The bounds are those of 1 mm travel nodes (unsteered corners),
    scaled by the cubic spline's h^4 law to the table's spacing: a steered corner's travel x rack
    tables have 4 mm nodes (x 256), the representation that keeps its FMU under 20 MB."""
    c = corner(name)
    mech = c.tables.mech
    lo, hi = c.tables.travel
    h = c.tables.scalar_spline.h
    law = (h / DEFAULT_SPACING) ** 4
    worst_pos = worst_row = worst_mass = 0.0
    for s in np.linspace(lo, hi, 23)[1:-1] + h * 0.37:
        st = mech.analyse(float(s))
        worst_pos = max(worst_pos, np.abs(c.tables.r(s) - st.pose.r[:-1]).max())
        worst_mass = max(worst_mass, abs(c.tables.mass(s) / st.eom[0] - 1.0))
        c.set_state(travel=float(s), rate=0.5)
        out = c.evaluate()
        _, x = c.load_vector()
        lam = st.lam @ np.array(x)
        # Relative to the largest joint force of the state: a tie rod's force crossing zero
        # is not to be measured against itself.
        exact = {j: st.joint_maps(j)[0] @ lam for j in c.model.joints}
        scale = max(np.abs(f).max() for f in exact.values())
        for joint, f in exact.items():
            worst_row = max(worst_row, np.abs(f - [out[f"{joint}.force.{k}"] for k in "xyz"]).max() / scale)
    print(f"\n{name}: travel nodes {h * 1e3:.3g} mm apart: positions {worst_pos:.2g} m, mass "
          f"{worst_mass:.2g}, joint forces {worst_row:.2g} off the exact analysis")
    assert worst_pos < 1e-10 * law
    assert worst_mass < 1e-8 * law
    assert worst_row < 1e-7 * law


def test_travel_beyond_reach_is_an_error_not_a_nan():
    c = corner("double_wishbone")
    lo, hi = c.tables.travel
    with pytest.raises(TravelError, match=r"beyond the reach"):
        c.set_state(travel=hi + 0.01)
    with pytest.raises(TravelError, match=r"road .* beyond the reach"):
        c.set_input("road_z", hi + 0.05)
    snap = c.snapshot()
    c.set_state(rate=40.0)  # flung upwards: leaves the reach within the step
    with pytest.raises(TravelError, match=r"travel .* beyond the reach of the mechanism"):
        c.advance(c.t + 0.05)
    assert c.snapshot()[:2] == (snap[0], snap[1])  # time and travel untouched by the failed step
    with pytest.raises(InputError, match="finite"):
        c.set_input("spin", float("nan"))
    with pytest.raises(InputError, match="positive"):
        c.advance(c.t - 1e-3)
