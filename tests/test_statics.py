"""Statics at rest on a level road, checked by force balance and by virtual work.

The virtual-work check uses heights of the mass centres and spring lengths differentiated by
finite differences of the exact assembled mechanism, not the tables or the reduced equation.
"""

import numpy as np
import pytest

from conftest import corner, model
from suspension.mechanism import Mechanism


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
    m = model(model_name)
    c = corner(model_name)
    out = c.evaluate()
    mech = Mechanism(m)
    h = 1e-5
    plus, minus = mech.solve(h), mech.solve(-h)
    dz = (plus.r[:-1, 2] - minus.r[:-1, 2]) / (2 * h)  # d(height of each mass centre)/ds

    def length(pose, element):
        a = pose.r[element.a] + pose.R[element.a] @ element.ua
        b = pose.r[element.b] + pose.R[element.b] @ element.ub if element.b >= 0 else element.ub
        return np.linalg.norm(a - b)

    work = out["tyre.force.z"] * 1.0 - m.gravity * float(mech.mass @ dz)
    for element in mech.elements:
        rate = (length(plus, element) - length(minus, element)) / (2 * h)
        force = out[f"{element.name}.force"]
        work += force * rate
        if element.name in m.springs:
            assert out[f"{element.name}.motion_ratio"] == pytest.approx(-rate, rel=1e-6)
    assert abs(work) < 1e-6 * out["tyre.force.z"]
    spring = next(iter(m.springs))
    ratio = out[f"{spring}.motion_ratio"]
    # One spring, dampers at rest: spring force = (load - unsprung weight share) / motion ratio.
    expected = (out["tyre.force.z"] - m.gravity * float(mech.mass @ dz)) / ratio
    assert out[f"{spring}.force"] == pytest.approx(expected, rel=1e-6)
