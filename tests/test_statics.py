"""Statics at rest on a level road, checked by force balance and by virtual work.

The virtual-work check uses heights of the mass centres and spring lengths differentiated by
finite differences of the exact assembled mechanism, not the tables or the reduced equation.
"""

import pytest

from conftest import corner, model
from suspension_fmu.physics_checks import statics_at_rest


def test_tyre_load_is_the_weight_carried(model_name):
    c = corner(model_name)
    out = c.evaluate()
    m = model(model_name)
    unsprung_weight = sum(b.mass for b in m.bodies.values()) * m.gravity
    # The corner holds the chassis up with chassis.force.z and carries its own weight.
    assert out["tyre.force.z"] == pytest.approx(out["chassis.force.z"] + unsprung_weight, rel=1e-9)
    assert out["tyre.force.z"] == pytest.approx(c.static_tyre_load, rel=1e-12)
    assert out["travel_acc"] == pytest.approx(0.0, abs=1e-9)
    assert c.equilibrium() == pytest.approx(0.0, abs=1e-9)


def test_spring_force_by_virtual_work(model_name):
    s = statics_at_rest(model(model_name), corner(model_name).evaluate())
    assert abs(s["work"]) < 1e-6 * s["tyre_load"]
    assert s["motion_ratio"] == pytest.approx(s["motion_ratio_exact"], rel=1e-6)
    # One spring, dampers at rest: spring force = (load - unsprung weight share) / motion ratio.
    assert s["spring_force"] == pytest.approx(s["spring_expected"], rel=1e-6)
