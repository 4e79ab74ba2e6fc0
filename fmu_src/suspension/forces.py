"""Force laws of springs, dampers and the tyre, as plain-float functions (called every stage)."""

from bisect import bisect_right

from .numerics import Pchip


class Curve:
    """A smooth monotone curve through table points (PCHIP), straight beyond its ends.

    Evaluated with plain floats: this runs several times per integration step.
    """

    def __init__(self, x, y):
        pchip = Pchip(x, y)
        self.x = [float(v) for v in x]
        self.coef = [tuple(float(c) for c in pchip.c[:, i]) for i in range(len(x) - 1)]
        self.y0, self.y1 = float(y[0]), float(y[-1])
        self.slope0, self.slope1 = float(pchip.d[0]), float(pchip.d[-1])  # slopes at the ends

    def __call__(self, v):
        x = self.x
        if v <= x[0]:
            return self.y0 + self.slope0 * (v - x[0])
        if v >= x[-1]:
            return self.y1 + self.slope1 * (v - x[-1])
        i = bisect_right(x, v) - 1
        a, b, c, d = self.coef[i]
        t = v - x[i]
        return ((a * t + b) * t + c) * t + d


class Linear:
    """Force proportional to its argument (a linear damping rate)."""

    def __init__(self, rate):
        self.rate = float(rate)

    def __call__(self, v):
        return self.rate * v


class SpringLaw:
    """Force pushing the ends apart (N) at a length (m): main spring plus bump/rebound stops."""

    def __init__(self, spring):
        self.free_length = spring.free_length
        self.k = spring.stiffness
        self.curve = None
        if spring.table is not None:
            x, y = spring.table
            self.curve = Curve(x, [spring.table_scale * f for f in y])
        self.bump = spring.bump_stop
        self.rebound = spring.rebound_stop

    def __call__(self, length):
        deflection = self.free_length - length
        force = self.k * deflection if self.curve is None else self.curve(deflection)
        if self.bump is not None and length < self.bump.length:
            force += self.bump.stiffness * (self.bump.length - length)
        if self.rebound is not None and length > self.rebound.length:
            force -= self.rebound.stiffness * (length - self.rebound.length)
        return force

    def regime(self, length):
        """Which stops touch: integration steps are split where this changes."""
        return ((self.bump is not None and length < self.bump.length),
                (self.rebound is not None and length > self.rebound.length))


class DamperLaw:
    """Force pushing the ends apart (N) at a length rate (m/s): it resists the motion."""

    def __init__(self, damper):
        self.bump = self._law(damper.bump)
        self.rebound = self._law(damper.rebound)

    @staticmethod
    def _law(spec):
        return Curve(*spec) if isinstance(spec, tuple) else Linear(spec)

    def __call__(self, rate):
        if rate >= 0.0:  # extending: rebound
            return -self.rebound(rate)
        return self.bump(-rate)


def tyre_force(k, c, penetration, rate):
    """Vertical tyre force (N): a spring-damper that pushes and never pulls (lift-off)."""
    if penetration <= 0.0:
        return 0.0
    force = k * penetration + c * rate
    return force if force > 0.0 else 0.0
