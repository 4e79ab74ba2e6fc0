"""suspension.numerics gives what scipy gave the core: CubicSpline, PchipInterpolator, brentq.

The core runs without scipy (an FMU needs numpy only); these compare the replacements with
scipy itself, on random and edge-case data and on the shipped models' own tables, to 1e-12
relative (the PCHIP coefficients and the brentq roots come out bit-identical in practice).
"""

import math

import numpy as np
import pytest

from conftest import corner
from suspension import corner as corner_module
from suspension import numerics
from suspension.forces import Curve
from suspension.tables import Spline

scipy_interpolate = pytest.importorskip("scipy.interpolate")
scipy_optimize = pytest.importorskip("scipy.optimize")

RTOL = 1e-12


def assert_close(actual, expected, rtol=RTOL, what=""):
    """Equal to `rtol` relative to the largest magnitude of `expected` (exact zeros included)."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, what
    scale = max(float(np.abs(expected).max(initial=0.0)), 1e-300)
    err = float(np.abs(actual - expected).max(initial=0.0))
    assert err <= rtol * scale, f"{what}: difference {err:.3g}, {err / scale:.3g} relative"


def assert_same_pieces(ours, theirs, x, what):
    """Same coefficients (each power compared on its own scale) and values, also beyond the ends."""
    assert ours.c.shape == theirs.c.shape, what
    for k in range(4):
        assert_close(ours.c[k], theirs.c[k], what=f"{what}: c[{k}]")
    span = x[-1] - x[0]
    v = np.concatenate([np.linspace(x[0] - 0.2 * span, x[-1] + 0.2 * span, 397), x])
    assert_close(ours(v), theirs(v), what=f"{what}: values")


def grids(rng):
    """Breakpoints: uniform, uneven (spacing ratios up to 100), two and three points, offset far from 0."""
    yield "uniform", np.linspace(-0.12, 0.12, 241)
    yield "uniform short", np.linspace(0.0, 1.0, 4)
    yield "two points", np.array([0.0, 0.3])
    yield "three points", np.array([-1.0, 0.2, 0.5])
    yield "offset", 1e3 + np.linspace(0.0, 1e-2, 11)
    for n in (4, 5, 8, 30):
        yield f"uneven {n}", np.cumsum(rng.uniform(0.01, 1.0, n))
    yield "uneven extreme", np.cumsum([1.0, 0.01, 1.0, 0.02, 0.5, 1.0, 0.01])


def values(rng, n):
    """Values: random, a flat part, constant, monotone with flat steps, trailing axes."""
    yield "random", rng.normal(size=n)
    flat = rng.normal(size=n)
    flat[n // 2:] = flat[n // 2]
    yield "flat part", flat
    yield "constant", np.full(n, 2.5)
    steps = np.cumsum(rng.uniform(0.0, 1.0, n) * (rng.uniform(size=n) > 0.4))
    yield "monotone with flat steps", steps
    yield "decreasing", -np.cumsum(rng.uniform(0.1, 1.0, n))
    yield "zigzag", np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * rng.uniform(0.5, 1.5, n)
    yield "large", 1e6 * rng.normal(size=n)
    yield "trailing axes", rng.normal(size=(n, 3, 4))


def cases():
    rng = np.random.default_rng(20261215)
    for grid_name, x in grids(rng):
        for value_name, y in values(rng, len(x)):
            yield f"{grid_name}, {value_name}", x, y


CASES = list(cases())


@pytest.mark.parametrize("label, x, y", CASES, ids=[c[0] for c in CASES])
def test_cubic_spline_is_scipys_not_a_knot_spline(label, x, y):
    assert_same_pieces(numerics.CubicSpline(x, y), scipy_interpolate.CubicSpline(x, y, axis=0), x, label)


@pytest.mark.parametrize("label, x, y", CASES, ids=[c[0] for c in CASES])
def test_pchip_is_scipys_pchip(label, x, y):
    ours, theirs = numerics.Pchip(x, y), scipy_interpolate.PchipInterpolator(x, y, axis=0)
    assert_same_pieces(ours, theirs, x, label)
    # forces.Curve's straight ends take these slopes (scipy's derivative polynomial: to rounding)
    assert_close(ours.d, theirs.derivative()(x), what=f"{label}: slopes at the points")


@pytest.mark.parametrize("label, x, y", [c for c in CASES if c[2].ndim == 1 and "monotone" in c[0]],
                         ids=[c[0] for c in CASES if c[2].ndim == 1 and "monotone" in c[0]])
def test_pchip_keeps_a_monotone_table_monotone(label, x, y):
    v = np.linspace(x[0], x[-1], 5001)
    assert np.all(np.diff(numerics.Pchip(x, y)(v)) >= -1e-12 * max(1.0, float(np.abs(y).max())))


def test_curve_is_the_scipy_pchip_with_straight_ends():
    """forces.Curve (the spring/damper table law) against the scipy version it had."""
    x = [0.0, 0.01, 0.02, 0.05, 0.06, 0.08]
    y = [0.0, 500.0, 1000.0, 1000.0, 1800.0, 4000.0]  # flat part, then stiffening
    curve, pchip = Curve(x, y), scipy_interpolate.PchipInterpolator(x, y)
    slope = pchip.derivative()
    v = np.linspace(-0.05, 0.13, 1801)
    expected = np.where(v < x[0], y[0] + slope(x[0]) * (v - x[0]),
                        np.where(v > x[-1], y[-1] + slope(x[-1]) * (v - x[-1]), pchip(v)))
    assert_close([curve(float(s)) for s in v], expected, what="Curve")


def test_spline_of_the_shipped_tables_is_scipys(model_name):
    """The splines the integrator and outputs use, on the solved nodes of each shipped model: in
    travel, each rack node's column is scipy's not-a-knot spline.

    Element lengths and EOM coefficients (the scalar table's kind of spline: coefficients at
    once) are compared coefficient by coefficient, each power on its own scale, as before. The
    reaction, position and rotation tables are now kept as values and slopes, an interval's
    coefficients formed from them when it is used (a cubic Hermite with the spline's slopes is
    the spline): there the values and slopes are compared with scipy's, and the formed pieces'
    values on every interval (ends, inside, beyond the table) with scipy's, all to 1e-12. The
    formed cubic coefficient c[0] is a difference of slopes over h^2, so its rounding is
    amplified by 1/h^3 relative to the values and it is not compared on its own scale (it
    contributes c[0] t^3 <= c[0] h^3: rounding of the values). Body-frame rows are no longer
    tabulated (they are the chassis-axes rows turned by the tabulated R)."""
    tables = corner(model_name).tables
    nodes = tables.nodes
    for field in ("length", "eom"):
        ours = Spline(nodes.s, nodes.u, getattr(nodes, field)).c
        theirs = scipy_interpolate.CubicSpline(nodes.s, getattr(nodes, field), axis=0).c
        for k in range(4):
            assert_close(ours[k], theirs[k], what=f"{model_name} {field} c[{k}]")
    h = nodes.s[1] - nodes.s[0]
    inside = np.concatenate([nodes.s[:-1] + f * h for f in (0.0, 0.13, 0.5, 0.91, 1.0)]
                            + [[nodes.s[0] - 0.3 * h, nodes.s[-1] + 0.3 * h]])
    for field, spline in (("rows", tables.rows), ("r", tables.r), ("R", tables.R)):
        theirs = scipy_interpolate.CubicSpline(nodes.s, getattr(nodes, field), axis=0)
        assert spline.lazy
        assert_close(spline.y, getattr(nodes, field), rtol=0.0, what=f"{model_name} {field} values")
        assert_close(spline.d, theirs(nodes.s, 1), what=f"{model_name} {field} slopes")
        ours = []
        for s in inside:
            i, t = spline.interval(float(s))
            c = spline.coefficients(i)
            ours.append(((c[0] * t + c[1]) * t + c[2]) * t + c[3])
        assert_close(np.array(ours), theirs(inside), what=f"{model_name} {field} pieces")


def test_two_points_give_the_straight_line():
    for make in (numerics.CubicSpline, numerics.Pchip):
        line = make([1.0, 3.0], [2.0, 6.0])
        assert line.c[:2].tolist() == [[0.0], [0.0]] and line.c[2:].tolist() == [[2.0], [2.0]]
        assert line(0.0) == 0.0 and line(4.0) == 8.0


@pytest.mark.parametrize("x, y, message", [
    ([0.0, 1.0, 1.0], [1.0, 2.0, 3.0], "strictly increasing"),
    ([0.0, 2.0, 1.0], [1.0, 2.0, 3.0], "strictly increasing"),
    ([0.0], [1.0], "at least 2 points"),
    ([0.0, 1.0], [1.0, 2.0, 3.0], "rows"),
    ([0.0, 1.0], [1.0, math.nan], "finite"),
])
def test_bad_points_are_refused(x, y, message):
    for make in (numerics.CubicSpline, numerics.Pchip):
        with pytest.raises(ValueError, match=message):
            make(x, y)


# -- brentq -----------------------------------------------------------------------------------

def functions():
    rng = np.random.default_rng(7)
    for k in range(40):
        r = rng.uniform(-1.0, 1.0)
        yield f"tanh {k}", (lambda r: lambda x: math.tanh(5.0 * (x - r)) + 0.1 * (x - r) ** 3)(r), -1.0, 1.0
    yield "cubic", lambda x: x ** 3 - 2.0 * x - 5.0, 2.0, 3.0
    yield "root near a", lambda x: x - (-1.0 + 1e-13), -1.0, 1.0
    yield "root near b", lambda x: math.exp(x) - math.exp(1.0 - 3e-14), -1.0, 1.0
    yield "root at a", lambda x: x + 1.0, -1.0, 1.0
    yield "root at b", lambda x: (x - 1.0) * 3.0, -1.0, 1.0
    yield "reversed bracket", lambda x: math.cos(x) - x, 1.0, 0.0
    yield "flat then steep", lambda x: (x - 0.3) ** 9, -1.0, 2.0
    yield "step", lambda x: -1.0 if x < 0.123456789 else 1.0, 0.0, 1.0
    yield "tiny travel", lambda x: 1e5 * (x - 1e-7), -0.1, 0.12
    yield "root at zero", lambda x: math.sin(x), -0.5, 1.0


FUNCTIONS = list(functions())
TOLERANCES = [dict(xtol=1e-14, rtol=1e-14), dict(), dict(xtol=1e-6, rtol=1e-10)]


@pytest.mark.parametrize("tol", TOLERANCES, ids=["corner", "defaults", "loose"])
@pytest.mark.parametrize("label, f, a, b", FUNCTIONS, ids=[c[0] for c in FUNCTIONS])
def test_brentq_is_scipys_brentq(label, f, a, b, tol):
    """The same root, or the same failure (x**9 at tight tolerances does not converge in 100
    iterations with either)."""
    ours, theirs = outcome(numerics.brentq, f, a, b, tol), outcome(scipy_optimize.brentq, f, a, b, tol)
    if isinstance(theirs, float):
        assert isinstance(ours, float), (label, ours, theirs)
        assert abs(ours - theirs) <= RTOL * max(1.0, abs(theirs)), (label, ours, theirs)
    else:
        assert ours == theirs, label


def outcome(brentq, f, a, b, tol):
    try:
        return float(brentq(f, a, b, **tol))
    except (ValueError, RuntimeError) as exc:
        return type(exc)


def test_brentq_refuses_a_bracket_without_sign_change():
    with pytest.raises(ValueError, match=r"differ in sign.*f\(0\.5\) = 1\.25.*f\(2\.0\) = 5\.0"):
        numerics.brentq(lambda x: x * x + 1.0, 0.5, 2.0)


def test_brentq_refuses_nan_and_bad_tolerances_and_reports_no_convergence():
    with pytest.raises(ValueError, match="NaN"):
        numerics.brentq(lambda x: math.nan if x > 0.5 else -1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="xtol"):
        numerics.brentq(math.sin, -1.0, 1.0, xtol=0.0)
    with pytest.raises(ValueError, match="rtol"):
        numerics.brentq(math.sin, -1.0, 1.0, rtol=1e-17)
    with pytest.raises(RuntimeError, match="2 iterations"):
        numerics.brentq(lambda x: x ** 3 - 2.0 * x - 5.0, 2.0, 3.0, xtol=1e-15, maxiter=2)
    with pytest.raises(RuntimeError):  # scipy agrees that it does not converge
        scipy_optimize.brentq(lambda x: x ** 3 - 2.0 * x - 5.0, 2.0, 3.0, xtol=1e-15, maxiter=2)


def test_equilibrium_is_the_one_scipy_finds(model_name, monkeypatch):
    """Corner.equilibrium() with numerics.brentq and with scipy's, at a few road heights."""
    for road in (0.0, 0.03, -0.02):
        c = corner(model_name)
        c.set_input("road_z", road)
        ours = c.equilibrium()
        with monkeypatch.context() as patch:
            patch.setattr(corner_module, "brentq", scipy_optimize.brentq)
            theirs = c.equilibrium()
        assert abs(ours - theirs) <= 1e-14 + RTOL * abs(theirs), (road, ours, theirs)
