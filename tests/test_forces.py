"""Force laws against their closed forms: springs with stops, dampers, the tyre."""

import pytest

from suspension.forces import Curve, DamperLaw, SpringLaw, tyre_force
from suspension.model import Damper, Spring, Stop


def spring(**kw):
    base = dict(name="s", body="a", point="p", other="chassis", other_point="q", free_length=0.4)
    return Spring(**{**base, **kw})


def test_linear_spring_with_stops():
    law = SpringLaw(spring(stiffness=30000.0, bump_stop=Stop(0.25, 3e5), rebound_stop=Stop(0.38, 6e5)))
    assert law(0.3) == pytest.approx(30000.0 * 0.1)  # compressed 0.1 m: pushes the ends apart
    assert law(0.2) == pytest.approx(30000.0 * 0.2 + 3e5 * 0.05)  # on the bump stop
    assert law(0.39) == pytest.approx(30000.0 * 0.01 - 6e5 * 0.01)  # on the rebound stop: pulls
    assert law.regime(0.2) == (True, False) and law.regime(0.39) == (False, True)
    assert law.regime(0.3) == (False, False)


def test_tabulated_spring_passes_through_its_points_and_continues_straight():
    x, y = (-0.1, 0.0, 0.05, 0.1), (-800.0, 0.0, 1500.0, 4000.0)
    law = SpringLaw(spring(table=(x, y)))
    for d, f in zip(x, y):
        assert law(0.4 - d) == pytest.approx(f, abs=1e-9)
    slope = Curve(x, y).slope1
    assert law(0.4 - 0.2) == pytest.approx(4000.0 + slope * 0.1)
    # monotone between points (PCHIP does not overshoot)
    values = [law(0.4 - d / 1000) for d in range(-100, 101)]  # deflection -0.1 .. 0.1 m
    assert all(b >= a for a, b in zip(values, values[1:]))


def test_damper_bump_and_rebound():
    law = DamperLaw(Damper("d", "a", "p", "chassis", "q", bump=2000.0, rebound=5000.0))
    assert law(-0.5) == pytest.approx(1000.0)  # shortening (bump): pushes apart
    assert law(0.5) == pytest.approx(-2500.0)  # extending (rebound): pulls together
    assert law(0.0) == 0.0


def test_tabulated_damper():
    table = ((0.0, 0.1, 0.5), (0.0, 800.0, 2000.0))
    law = DamperLaw(Damper("d", "a", "p", "chassis", "q", bump=table, rebound=3000.0))
    assert law(-0.1) == pytest.approx(800.0)
    assert law(-0.5) == pytest.approx(2000.0)
    assert law(0.2) == pytest.approx(-600.0)


def test_tyre_never_pulls():
    assert tyre_force(2e5, 500.0, 0.01, 0.0) == pytest.approx(2000.0)
    assert tyre_force(2e5, 500.0, -0.001, -3.0) == 0.0  # in the air
    assert tyre_force(2e5, 500.0, 0.001, -1.0) == 0.0  # unloading faster than the spring: no pull
    assert tyre_force(2e5, 500.0, 0.001, 1.0) == pytest.approx(700.0)


def test_table_scale_multiplies_the_table_not_the_stops():
    x, y = (-0.1, 0.0, 0.1), (-2000.0, 0.0, 3000.0)
    base = SpringLaw(spring(table=(x, y), bump_stop=Stop(0.25, 3e5)))
    scaled = SpringLaw(spring(table=(x, y), bump_stop=Stop(0.25, 3e5), table_scale=1.5))
    assert scaled(0.35) == pytest.approx(1.5 * base(0.35))  # off the stop
    stop = 3e5 * 0.05
    assert scaled(0.2) - stop == pytest.approx(1.5 * (base(0.2) - stop))  # on the stop
