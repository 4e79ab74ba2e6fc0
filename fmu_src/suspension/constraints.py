"""Constraint primitives between two rigid bodies, in absolute coordinates.

Each body has a mass-centre position r and a rotation R (body design frame -> chassis). A
virtual displacement is (dr, dtheta) in chassis axes, so the Jacobian block of a primitive maps
it to the change of the constraint, and its transpose maps a multiplier to the force and the
moment about the mass centre that the constraint applies to the body. `gamma` is the part of
the constraint's second time derivative that does not contain accelerations, negated: the
right-hand side of the acceleration equations. Body index -1 is the chassis (r = 0, R = I).
"""

import numpy as np


def cross(a, b):
    """a x b of two 3-vectors (numpy's np.cross costs ten times more on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def perpendiculars(axis):
    """Two unit vectors at right angles to `axis` and to each other."""
    axis = np.asarray(axis, float)
    trial = np.eye(3)[int(np.argmin(np.abs(axis)))]
    b1 = cross(axis, trial)
    b1 /= np.linalg.norm(b1)
    return b1, cross(axis, b1)


class Pose:
    """Positions, rotations and velocities of all moving bodies, chassis appended as index -1."""

    def __init__(self, r, R, v=None, w=None):
        n = len(r)
        self.r = np.vstack([r, np.zeros(3)])
        self.R = np.concatenate([R, np.eye(3)[None]], axis=0)
        self.v = np.zeros((n + 1, 3)) if v is None else np.vstack([v, np.zeros(3)])
        self.w = np.zeros((n + 1, 3)) if w is None else np.vstack([w, np.zeros(3)])


def _point_acc_quad(w, rho):
    return cross(w, cross(w, rho))


class Coincident:
    """A point of `a` and a point of `b` coincide (3 equations)."""

    size = 3

    def __init__(self, a, ua, b, ub):
        self.a, self.ua, self.b, self.ub = a, ua, b, ub

    def phi(self, p):
        return (p.r[self.a] + p.R[self.a] @ self.ua) - (p.r[self.b] + p.R[self.b] @ self.ub)

    def jac(self, p):
        ra, rb = p.R[self.a] @ self.ua, p.R[self.b] @ self.ub
        eye = np.eye(3)
        return [(self.a, np.hstack([eye, -skew(ra)])), (self.b, -np.hstack([eye, -skew(rb)]))]

    def gamma(self, p):
        ra, rb = p.R[self.a] @ self.ua, p.R[self.b] @ self.ub
        return -(_point_acc_quad(p.w[self.a], ra) - _point_acc_quad(p.w[self.b], rb))


class Perpendicular:
    """A vector fixed in `a` stays at right angles to a vector fixed in `b` (1 equation)."""

    size = 1

    def __init__(self, a, va, b, vb):
        self.a, self.va, self.b, self.vb = a, va, b, vb

    def phi(self, p):
        return np.array([(p.R[self.a] @ self.va) @ (p.R[self.b] @ self.vb)])

    def jac(self, p):
        va, vb = p.R[self.a] @ self.va, p.R[self.b] @ self.vb
        z = np.zeros(3)
        return [(self.a, np.hstack([z, cross(va, vb)])[None]),
                (self.b, np.hstack([z, cross(vb, va)])[None])]

    def gamma(self, p):
        va, vb = p.R[self.a] @ self.va, p.R[self.b] @ self.vb
        wa, wb = p.w[self.a], p.w[self.b]
        return -np.array([_point_acc_quad(wa, va) @ vb + 2.0 * cross(wa, va) @ cross(wb, vb)
                          + va @ _point_acc_quad(wb, vb)])


class OnLine:
    """A point of `a` stays on a line fixed in `b` (2 equations): the in-line primitive."""

    size = 2

    def __init__(self, a, ua, b, ub, axis_b):
        self.a, self.ua, self.b, self.ub = a, ua, b, ub
        self.normals = perpendiculars(axis_b)

    def _geometry(self, p):
        ra, rb = p.R[self.a] @ self.ua, p.R[self.b] @ self.ub
        d = (p.r[self.a] + ra) - (p.r[self.b] + rb)
        normals = [p.R[self.b] @ n for n in self.normals]
        return ra, rb, d, normals

    def phi(self, p):
        _, _, d, normals = self._geometry(p)
        return np.array([d @ n for n in normals])

    def jac(self, p):
        ra, rb, d, normals = self._geometry(p)
        ja = np.array([np.hstack([n, cross(ra, n)]) for n in normals])
        jb = np.array([np.hstack([-n, -cross(rb, n) + cross(n, d)]) for n in normals])
        return [(self.a, ja), (self.b, jb)]

    def gamma(self, p):
        ra, rb, d, normals = self._geometry(p)
        wa, wb = p.w[self.a], p.w[self.b]
        dd = (p.v[self.a] + cross(wa, ra)) - (p.v[self.b] + cross(wb, rb))
        acc = _point_acc_quad(wa, ra) - _point_acc_quad(wb, rb)
        return -np.array([acc @ n + 2.0 * dd @ cross(wb, n) + d @ _point_acc_quad(wb, n)
                          for n in normals])


class Distance:
    """A point of `a` and a point of `b` keep their design distance (1 equation).

    Written as (|d|^2 - L^2) / (2 L) so that the multiplier is the link's force in newtons.
    """

    size = 1

    def __init__(self, a, ua, b, ub, length):
        self.a, self.ua, self.b, self.ub, self.length = a, ua, b, ub, length

    def _geometry(self, p):
        ra, rb = p.R[self.a] @ self.ua, p.R[self.b] @ self.ub
        return ra, rb, (p.r[self.a] + ra) - (p.r[self.b] + rb)

    def phi(self, p):
        _, _, d = self._geometry(p)
        return np.array([(d @ d - self.length ** 2) / (2.0 * self.length)])

    def jac(self, p):
        ra, rb, d = self._geometry(p)
        return [(self.a, (np.hstack([d, cross(ra, d)]) / self.length)[None]),
                (self.b, (-np.hstack([d, cross(rb, d)]) / self.length)[None])]

    def gamma(self, p):
        ra, rb, d = self._geometry(p)
        wa, wb = p.w[self.a], p.w[self.b]
        dd = (p.v[self.a] + cross(wa, ra)) - (p.v[self.b] + cross(wb, rb))
        acc = _point_acc_quad(wa, ra) - _point_acc_quad(wb, rb)
        return -np.array([(dd @ dd + d @ acc) / self.length])


class Slide:
    """Driver: the component along `direction` (chassis axes) of a point of `a` equals a given
    value (1 equation). Its multiplier is the force along `direction` that drives the point."""

    size = 1

    def __init__(self, a, ua, direction, x0):
        self.a, self.ua, self.x0 = a, ua, x0
        self.direction = np.asarray(direction, float)
        self.target = x0

    def phi(self, p):
        return np.array([(p.r[self.a] + p.R[self.a] @ self.ua) @ self.direction - self.target])

    def jac(self, p):
        ra = p.R[self.a] @ self.ua
        return [(self.a, np.hstack([self.direction, cross(ra, self.direction)])[None])]

    def gamma(self, p):
        ra = p.R[self.a] @ self.ua
        return -np.array([_point_acc_quad(p.w[self.a], ra) @ self.direction])


class Height(Slide):
    """Driver: the Z coordinate of a point of `a` equals a given value (1 equation)."""

    def __init__(self, a, ua, z0):
        super().__init__(a, ua, (0.0, 0.0, 1.0), z0)
        self.z0 = z0
