"""Interpolation and root finding in plain numpy, for the core without scipy.

An FMU runs this package where its user is: numpy and the Python 3.9 standard library only.
These give the results of the scipy routines the core used before, to rounding
(tests/test_numerics.py compares them with scipy):

- `CubicSpline(x, y)`: `scipy.interpolate.CubicSpline(x, y, axis=0)` (not-a-knot ends),
- `Pchip(x, y)`: `scipy.interpolate.PchipInterpolator(x, y, axis=0)`,
- `brentq(f, a, b, xtol, rtol, maxiter)`: `scipy.optimize.brentq`, step for step.

They run when tables are built and at initialization, never per integration step, so they
are written to be read rather than to be fast.
"""

import math

import numpy as np

EPS = float(np.finfo(float).eps)


class PiecewiseCubic:
    """Cubic Hermite pieces through values `y` with slopes `d` at breakpoints `x` (axis 0).

    `c[k, i]` multiplies `(v - x[i]) ** (3 - k)` on `[x[i], x[i + 1]]`: highest power first,
    scipy's `PPoly.c` layout, so callers can copy the coefficients into plain floats.
    """

    def __init__(self, x, y, d):
        self.x, self.y, self.d = x, y, d
        h = _column(np.diff(x), y)
        secant = np.diff(y, axis=0) / h
        t = (d[:-1] + d[1:] - 2 * secant) / h
        self.c = np.stack([t / h, (secant - d[:-1]) / h - t, d[:-1], y[:-1]])

    def __call__(self, v):
        """Values at `v` (a number or an array); beyond the ends the end pieces go on, as
        scipy's `extrapolate=True`. A point on a breakpoint takes the piece to its right."""
        v = np.asarray(v, dtype=float)
        i = np.clip(np.searchsorted(self.x, v, side="right") - 1, 0, len(self.x) - 2)
        t = (v - self.x[i]).reshape(v.shape + (1,) * (self.c.ndim - 2))
        c = self.c[:, i]
        return ((c[0] * t + c[1]) * t + c[2]) * t + c[3]


class CubicSpline(PiecewiseCubic):
    """The twice continuously differentiable cubic through the points, with not-a-knot ends:
    `scipy.interpolate.CubicSpline(x, y, axis=0)` with its default `bc_type`.

    Not-a-knot: the third derivative is also continuous at `x[1]` and `x[-2]`, so the first
    two and the last two pieces are one cubic each. Two points give the straight line and
    three the parabola through them, as in scipy. `y` may have any trailing shape.
    """

    def __init__(self, x, y):
        x, y = _checked(x, y)
        super().__init__(x, y, not_a_knot_slopes(x, y))


class Pchip(PiecewiseCubic):
    """The monotone piecewise cubic through the points: `scipy.interpolate.PchipInterpolator(x, y,
    axis=0)`. It never overshoots the data, so a monotone table gives a monotone curve.

    Slopes `d` at the points (Fritsch and Carlson's shape conditions, with the weighted harmonic
    mean of Fritsch and Butland, as scipy and Moler's `pchiptx`): at an interior point, 0 where
    the neighbouring secants differ in sign or one of them is 0, otherwise their harmonic mean
    with weights `2 h[k] + h[k-1]` and `h[k] + 2 h[k-1]`; at an end, the one-sided three-point
    estimate, set to 0 if its sign is not the end secant's and limited to 3 times the end
    secant where the secants change sign. Two points give the straight line.
    """

    def __init__(self, x, y):
        x, y = _checked(x, y)
        super().__init__(x, y, _pchip_slopes(x, y))


def _checked(x, y):
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 1 or len(x) < 2:
        raise ValueError(f"x must be one-dimensional with at least 2 points (shape {x.shape})")
    if y.shape[:1] != x.shape:
        raise ValueError(f"y has {y.shape[:1]} rows for {len(x)} points x")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("x and y must be finite")
    if not np.all(np.diff(x) > 0):
        raise ValueError("x must be strictly increasing")
    return x, y


def _column(values, y):
    """A 1-D array along axis 0, shaped to broadcast against `y`'s trailing axes."""
    return values.reshape((len(values),) + (1,) * (y.ndim - 1))


def not_a_knot_slopes(x, y):
    """Slopes at the points of the not-a-knot spline (scipy's equations, same order of operations)."""
    n = len(x)
    dx = np.diff(x)
    h = _column(dx, y)
    m = np.diff(y, axis=0) / h  # secants
    if n == 2:
        return np.stack([m[0], m[0]])
    if n == 3:  # both not-a-knot conditions at once: the parabola
        A = np.array([[1.0, 1.0, 0.0],
                      [dx[1], 2 * (dx[0] + dx[1]), dx[0]],
                      [0.0, 1.0, 1.0]])
        b = np.stack([2 * m[0], 3 * (h[0] * m[1] + h[1] * m[0]), 2 * m[1]])
        return np.linalg.solve(A, b.reshape(3, -1)).reshape(b.shape)
    # Row i: sub[i] d[i-1] + diag[i] d[i] + sup[i] d[i+1] = rhs[i] (continuous second derivative
    # at interior points; continuous third derivative at x[1] and x[-2] in the first/last rows).
    sub, diag, sup = np.zeros(n), np.zeros(n), np.zeros(n)
    rhs = np.empty((n,) + y.shape[1:])
    sub[1:-1], diag[1:-1], sup[1:-1] = dx[1:], 2 * (dx[:-1] + dx[1:]), dx[:-1]
    rhs[1:-1] = 3 * (h[1:] * m[:-1] + h[:-1] * m[1:])
    w = x[2] - x[0]
    diag[0], sup[0] = dx[1], w
    rhs[0] = ((h[0] + 2 * w) * h[1] * m[0] + h[0] ** 2 * m[1]) / w
    w = x[-1] - x[-3]
    sub[-1], diag[-1] = w, dx[-2]
    rhs[-1] = (h[-1] ** 2 * m[-2] + (2 * w + h[-1]) * h[-2] * m[-1]) / w
    return _solve_tridiagonal(sub, diag, sup, rhs)


def _solve_tridiagonal(sub, diag, sup, rhs):
    """Solve a tridiagonal system by elimination without pivoting (the Thomas algorithm).

    No pivoting is needed for the not-a-knot system: eliminating row 0 leaves row 1 the pivot
    dx[0] + dx[1] > dx[0] = sup[1], after which every interior pivot exceeds 2 dx[i-1] + dx[i]
    (diagonally dominant), and the last pivot stays positive. `rhs` may have trailing axes.
    """
    n = len(diag)
    diag, rhs = diag.astype(float), rhs.astype(float)  # copies
    for i in range(1, n):
        w = sub[i] / diag[i - 1]
        diag[i] -= w * sup[i - 1]
        rhs[i] -= w * rhs[i - 1]
    d = np.empty_like(rhs)
    d[-1] = rhs[-1] / diag[-1]
    for i in range(n - 2, -1, -1):
        d[i] = (rhs[i] - sup[i] * d[i + 1]) / diag[i]
    return d


def _pchip_slopes(x, y):
    """Slopes at the points of the PCHIP interpolant (scipy's formulas, same order of operations)."""
    h = _column(np.diff(x), y)
    m = np.diff(y, axis=0) / h  # secants
    if len(x) == 2:
        return np.stack([m[0], m[0]])
    w1 = 2 * h[1:] + h[:-1]
    w2 = h[1:] + 2 * h[:-1]
    flat = (np.sign(m[1:]) != np.sign(m[:-1])) | (m[1:] == 0) | (m[:-1] == 0)
    with np.errstate(divide="ignore", invalid="ignore"):  # only where `flat` discards it
        inner = np.where(flat, 0.0, 1.0 / ((w1 / m[:-1] + w2 / m[1:]) / (w1 + w2)))
    first = _pchip_end_slope(h[0], h[1], m[0], m[1])
    last = _pchip_end_slope(h[-1], h[-2], m[-1], m[-2])
    return np.concatenate([first[None], inner, last[None]])


def _pchip_end_slope(h0, h1, m0, m1):
    """End slope of PCHIP: one-sided three-point estimate from the end secant m0 (over h0) and
    the next one m1 (over h1), kept from changing sign or overshooting."""
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    wrong_sign = np.sign(d) != np.sign(m0)
    overshoot = (np.sign(m0) != np.sign(m1)) & (np.abs(d) > 3.0 * np.abs(m0))
    return np.where(wrong_sign, 0.0, np.where(overshoot, 3.0 * m0, d))


def brentq(f, a, b, xtol=2e-12, rtol=4 * EPS, maxiter=100):
    """A root of `f` in `[a, b]` by Brent's method: `scipy.optimize.brentq` with these arguments,
    the same steps as its C code (`Zeros/brentq.c`, by Charles Harris), hence the same root.

    `f(a)` and `f(b)` must differ in sign (a `ValueError` names the bracket and both values
    otherwise). The root `x` returned is within `xtol + rtol * |x|` of a sign change of `f`.
    `ValueError` if `f` gives NaN; `RuntimeError` if `maxiter` iterations do not converge.
    """
    if not xtol > 0:
        raise ValueError(f"brentq: xtol too small ({xtol:g} <= 0)")
    if not rtol >= 4 * EPS:
        raise ValueError(f"brentq: rtol too small ({rtol:g} < {4 * EPS:g})")

    def value(x):
        fx = float(f(x))
        if math.isnan(fx):
            raise ValueError(f"brentq: f({x!r}) is NaN; no root can be located")
        return fx

    # xcur: best estimate; xblk: the other end of the bracket; xpre: the previous estimate.
    xpre, xcur = float(a), float(b)
    fpre, fcur = value(xpre), value(xcur)
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    if _negative(fpre) == _negative(fcur):
        raise ValueError(f"brentq: f(a) and f(b) must differ in sign to bracket a root: "
                         f"f({xpre!r}) = {fpre!r}, f({xcur!r}) = {fcur!r}")
    xblk = fblk = spre = scur = 0.0
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and _negative(fpre) != _negative(fcur):
            xblk, fblk = xpre, fpre  # the root lies between xcur and xpre: bracket anew
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):  # keep the smaller |f| at xcur
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:  # secant (linear interpolation)
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # inverse quadratic extrapolation
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):
                spre, scur = scur, stry  # a good short step
            else:
                spre = scur = sbis  # bisect
        else:
            spre = scur = sbis  # bisect
        xpre, fpre = xcur, fcur
        xcur += scur if abs(scur) > delta else (delta if sbis > 0 else -delta)
        fcur = value(xcur)
    raise RuntimeError(f"brentq: no convergence after {maxiter} iterations, value is {xcur!r}")


def _negative(v):
    """The sign bit (C's signbit): True for negative numbers and for -0.0."""
    return math.copysign(1.0, v) < 0
