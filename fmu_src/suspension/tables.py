"""Kinematic and reaction coefficients of a mechanism tabulated against travel.

The exact analysis (`suspension.mechanism`) costs milliseconds; one integration stage must
cost microseconds. Everything the dynamics needs is a smooth function of the travel `s` alone
(coefficients of the load basis), so it is solved exactly at nodes and interpolated by cubic
splines. Stages use the few scalars of the equation of motion in plain floats; the reaction
rows (dozens of outputs x basis terms) are evaluated with numpy only when outputs are read.
"""

import numpy as np

from .mechanism import Mechanism
from .numerics import CubicSpline

DEFAULT_SPACING = 1e-3  # m between nodes: spline error below 1e-10 m on positions (tests check it)


class Nodes:
    """Exact values at the travel nodes: the data a table is interpolated from."""

    FIELDS = ("s", "eom", "length", "length_rate", "rows", "body_rows", "wheel_centre",
              "spin_axis", "r", "R")

    def __init__(self, **arrays):
        for name in self.FIELDS:
            setattr(self, name, np.asarray(arrays[name], dtype=float))

    @classmethod
    def solve(cls, mech, spacing=DEFAULT_SPACING, progress=None):
        lo, hi = mech.model.travel
        count = max(8, int(np.ceil((hi - lo) / spacing)) + 1)
        s = np.linspace(lo, hi, count)
        first = int(np.searchsorted(s, 0.0))
        order = list(range(first, count)) + list(range(first - 1, -1, -1))
        stations = [None] * count
        guess = None
        for n, i in enumerate(order):
            if i == first - 1:
                guess = stations[first].pose  # continuation restarts from the middle
            stations[i] = station = mech.analyse(float(s[i]), guess)
            guess = station.pose
            if progress:
                progress(n + 1, count)
        return cls(**_collect(mech, s, stations))

    def save(self, path):
        np.savez_compressed(path, **{name: getattr(self, name) for name in self.FIELDS})

    @classmethod
    def load(cls, path):
        with np.load(path) as data:
            return cls(**{name: data[name] for name in cls.FIELDS})


def row_names(model):
    """Names of the reaction rows, in table order (chassis-axes and body-frame tables)."""
    rows = []
    for joint in model.joints:
        rows += [f"{joint}.force.{c}" for c in "xyz"] + [f"{joint}.moment.{c}" for c in "xyz"]
    rows += [f"chassis.force.{c}" for c in "xyz"] + [f"chassis.moment.{c}" for c in "xyz"]
    rows.append("travel_actuator.force")
    body_rows = []
    for joint in model.joints:
        body_rows += [f"{joint}.force_body.{c}" for c in "xyz"] + [f"{joint}.moment_body.{c}" for c in "xyz"]
    return rows, body_rows


def _collect(mech, s, stations):
    out = {name: [] for name in Nodes.FIELDS if name != "s"}
    for st in stations:
        lam = st.lam  # (m + 1, nbasis)
        rows, body_rows = [], []
        chassis_f = np.zeros((3, len(mech.basis)))
        chassis_m = np.zeros((3, len(mech.basis)))
        for name, joint in mech.model.joints.items():
            WF, WM, WFc, WMc = st.joint_maps(name)
            f, m = WF @ lam, WM @ lam
            rows += [f, m]
            to_body = st.body_frame(joint.body)
            body_rows += [to_body @ f, to_body @ m]
            chassis_f += WFc @ lam
            chassis_m += WMc @ lam
        direct = np.array([st.chassis_direct[t] for t in mech.basis]).T  # (6, nbasis)
        rows += [chassis_f + direct[:3], chassis_m + direct[3:], lam[-1:]]
        out["rows"].append(np.vstack(rows))
        out["body_rows"].append(np.vstack(body_rows))
        out["eom"].append(st.eom)
        geometry = [st.element_geometry(el) for el in mech.elements]
        out["length"].append([g[3] for g in geometry])
        out["length_rate"].append([g[4] for g in geometry])
        out["wheel_centre"].append(st.wheel_centre)
        out["spin_axis"].append(st.spin_axis)
        out["r"].append(st.pose.r[:-1])
        out["R"].append(st.pose.R[:-1])
    out["s"] = s
    return out


class Spline:
    """Piecewise cubic in travel over a uniform grid, evaluated at one point at a time."""

    def __init__(self, s, values):
        spline = CubicSpline(s, values)  # not-a-knot, as scipy's
        self.c = spline.c  # (4, intervals, ...) highest power first
        self.s0, self.h = float(s[0]), float(s[1] - s[0])
        self.last = len(s) - 2

    def interval(self, s):
        i = int((s - self.s0) / self.h)
        i = 0 if i < 0 else (self.last if i > self.last else i)
        return i, s - (self.s0 + i * self.h)

    def __call__(self, s):
        i, t = self.interval(s)
        c = self.c[:, i]
        return ((c[0] * t + c[1]) * t + c[2]) * t + c[3]


class Tables:
    """Interpolated coefficients of one mechanism, ready for integration and outputs."""

    def __init__(self, mech, nodes):
        self.mech, self.nodes = mech, nodes
        self.basis = mech.basis
        self.travel = (float(nodes.s[0]), float(nodes.s[-1]))
        self.row_names, self.body_row_names = row_names(mech.model)
        eom = nodes.eom
        mass = eom[:, 0]
        # Equation of motion: s'' = sum_k accel[k] * x_k over the basis without sdd.
        accel = -eom[:, 1:] / mass[:, None]
        # Also the wheel-centre X, Y and the spin axis, for outputs (plain floats are cheaper).
        scalars = np.hstack([accel, nodes.length, nodes.length_rate, nodes.wheel_centre[:, :2],
                             nodes.spin_axis])
        self.n_accel = accel.shape[1]
        self.n_elements = nodes.length.shape[1]
        self.scalar_spline = Spline(nodes.s, scalars)
        c = self.scalar_spline.c
        # Plain-float copy for the integrator: per interval, per scalar, (a, b, c, d).
        self.coef = [[tuple(float(v) for v in c[:, i, j]) for j in range(c.shape[2])]
                     for i in range(c.shape[1])]
        self.mass = Spline(nodes.s, mass)
        self.rows = Spline(nodes.s, nodes.rows)
        self.body_rows = Spline(nodes.s, nodes.body_rows)
        self.r = Spline(nodes.s, nodes.r)
        self.R = Spline(nodes.s, nodes.R)

    @classmethod
    def build(cls, model, spacing=DEFAULT_SPACING, progress=None):
        mech = Mechanism(model)
        return cls(mech, Nodes.solve(mech, spacing, progress))

    def scalars(self, s):
        """Plain floats at travel s: EOM coefficients, element lengths and length rates,
        wheel-centre X and Y, spin axis X, Y, Z."""
        i, t = self.scalar_spline.interval(s)
        return [((a * t + b) * t + c) * t + d for a, b, c, d in self.coef[i]]
