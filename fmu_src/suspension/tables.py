"""Kinematic and reaction coefficients of a mechanism tabulated against travel (and rack).

The exact analysis (`suspension.mechanism`) costs milliseconds; one integration stage must
cost microseconds. Everything the dynamics needs is a smooth function of the travel `s` (and,
on a steered corner, the rack displacement `u`): the coefficients of the load basis. They are
solved exactly at nodes and interpolated:

- in travel by not-a-knot cubic splines over uniform nodes (1 mm apart on an unsteered corner);
- in rack by polynomial interpolation through Chebyshev-Lobatto nodes (barycentric form): the
  kinematics are analytic in the rack, so a dozen nodes reach the accuracy that a spline needs
  a hundred for, and keep the tables, and the FMU, small.

Stages use the few scalars of the equation of motion in plain floats (or one numpy contraction
on a steered corner); the reaction rows (dozens of outputs x basis terms) are evaluated with
numpy only when outputs are read.
"""

import numpy as np

from .mechanism import RACK_BODY, Mechanism
from .numerics import CubicSpline, not_a_knot_slopes

DEFAULT_SPACING = 1e-3  # m between travel nodes: spline error below 1e-10 m on positions (tests check it)
STEERED_SPACING = 4e-3  # m between travel nodes of a steered corner (tests check the accuracy)
RACK_NODES = 13  # Chebyshev-Lobatto nodes over the rack range, first try (tests check the accuracy)
RACK_NODES_FINE = 25  # the refinement when 13 are not enough; holds the 13 (Lobatto sets nest)
RACK_TOL = 1e-5  # wanted error of the rack interpolation, of each reaction row's peak (refining
# doubles the tables: the HMMWV's 13 nodes reach 1.8e-6 at 17 MB, its 25 would be 33 MB)


def rack_nodes(lo, hi, count):
    """Chebyshev-Lobatto points on [lo, hi], ascending (both ends included)."""
    k = np.arange(count)
    return 0.5 * (lo + hi) - 0.5 * (hi - lo) * np.cos(np.pi * k / (count - 1))


class Nodes:
    """Exact values at the (travel, rack) nodes: the data a table is interpolated from.

    Every field has the node axes first: (travel nodes, rack nodes, ...); an unsteered corner
    has one rack node, u = 0.
    """

    FIELDS = ("s", "u", "eom", "length", "length_rate", "length_rate_u", "rows", "wheel_centre",
              "wheel_centre_rate", "wheel_centre_rate_u", "spin_axis", "wheel_w", "wheel_w_u", "r", "R")

    def __init__(self, **arrays):
        for name in self.FIELDS:
            setattr(self, name, np.asarray(arrays[name], dtype=float))

    @classmethod
    def solve(cls, mech, spacing=None, progress=None, rack_count=None):
        """Exact analysis at every node. On a steered corner `rack_count` nodes in rack (default:
        13, or 25 where the 13-node interpolation misses RACK_TOL at the midpoints, checked
        against exact solutions there: near a toggle position the kinematics need more)."""
        steered = mech.steering is not None
        spacing = spacing or (STEERED_SPACING if steered else DEFAULT_SPACING)
        lo, hi = mech.model.travel
        count = max(8, int(np.ceil((hi - lo) / spacing)) + 1)
        s = np.linspace(lo, hi, count)
        u = rack_nodes(*mech.rack_range, rack_count or RACK_NODES) if steered else np.zeros(1)
        work = [0, count * len(u)]

        def tick():
            work[0] += 1
            if progress:
                progress(work[0], work[1])

        columns = _solve_columns(mech, s, u, tick)
        rack_error = 0.0
        if steered and rack_count is None:
            fine = rack_nodes(*mech.rack_range, RACK_NODES_FINE)
            extra = fine[1::2]  # the nodes between the coarse ones
            work[1] += len(extra) * (len(s[::8]) + 1)
            rack_error = _rack_error(mech, s, u, columns, extra, tick)
            if rack_error > RACK_TOL:
                work[1] += count * len(extra)
                more = _solve_columns(mech, s, extra, tick, start=columns)
                merged = sorted(list(zip(u, columns)) + list(zip(extra, more)), key=lambda p: p[0])
                u = np.array([p[0] for p in merged])
                columns = [p[1] for p in merged]
        stations = [[columns[j][i] for j in range(len(u))] for i in range(count)]
        nodes = cls(**_collect(mech, s, u, stations))
        nodes.rack_error = rack_error
        return nodes

    def save(self, path, compressed=True):
        """To .npz; uncompressed loads faster (an FMU's zip compresses it anyway)."""
        save = np.savez_compressed if compressed else np.savez
        save(path, **{name: getattr(self, name) for name in self.FIELDS})

    @classmethod
    def load(cls, path):
        with np.load(path) as data:
            return cls(**{name: data[name] for name in cls.FIELDS})


def _solve_columns(mech, s, u, tick, start=None):
    """Stations at every travel node for each rack value: continuation outwards from design
    travel, each column started from its neighbour's (or from `start`'s nearest column)."""
    first = int(np.searchsorted(s, 0.0))
    s_order = list(range(first, len(s))) + list(range(first - 1, -1, -1))
    middle = int(np.argmin(np.abs(u)))
    u_order = list(range(middle, len(u))) + list(range(middle - 1, -1, -1))
    columns = [None] * len(u)
    for j in u_order:
        if start is not None:
            guess = start[min(range(len(start)), key=lambda k: abs(start[k][first].u - u[j]))][first].pose
        elif j == middle:
            guess = None
        else:
            guess = columns[j - 1 if j > middle else j + 1][first].pose
        column = [None] * len(s)
        for i in s_order:
            if i == first - 1:
                guess = column[first].pose  # continuation restarts from the middle
            column[i] = station = mech.analyse(float(s[i]), guess, float(u[j]))
            guess = station.pose
            tick()
        columns[j] = column
    return columns


def _rack_error(mech, s, u, columns, extra, tick):
    """Largest error of the rack interpolation through `u` at the rack values `extra`, at every
    8th travel node: reaction rows (of each row's peak), EOM coefficients and the wheel centre."""
    weights = RackWeights(u)
    worst = 0.0
    for i in list(range(0, len(s), 8)) + [len(s) - 1]:
        rows = np.array([_station_rows(mech, c[i]) for c in columns])  # (rack, rows, basis)
        eom = np.array([c[i].eom for c in columns])
        wc = np.array([c[i].wheel_centre for c in columns])
        row_peak = np.abs(rows).max(axis=(0, 2))
        row_peak = np.maximum(row_peak, 1e-6 * row_peak.max())
        eom_peak = np.maximum(np.abs(eom).max(axis=0), 1e-6 * np.abs(eom).max())
        for ue in extra:
            nearest = min(range(len(u)), key=lambda k: abs(u[k] - ue))
            st = mech.analyse(float(s[i]), columns[nearest][i].pose, float(ue))
            w = weights(ue)
            worst = max(worst,
                        float((np.abs(np.tensordot(w, rows, axes=1) - _station_rows(mech, st)).max(axis=1) / row_peak).max()),
                        float((np.abs(w @ eom - st.eom) / eom_peak).max()),
                        float(np.abs(w @ wc - st.wheel_centre).max() / np.abs(wc).max()))
            tick()
    return worst


def row_names(model):
    """Names of the reaction rows, in table order (chassis axes), and of the body-frame rows;
    `steering.rack_force` only for a steered corner."""
    rows = []
    for joint in model.joints:
        rows += [f"{joint}.force.{c}" for c in "xyz"] + [f"{joint}.moment.{c}" for c in "xyz"]
    rows += [f"chassis.force.{c}" for c in "xyz"] + [f"chassis.moment.{c}" for c in "xyz"]
    rows.append("travel_actuator.force")
    if model.steering is not None:
        rows.append("steering.rack_force")
    body_rows = []
    for joint in model.joints:
        body_rows += [f"{joint}.force_body.{c}" for c in "xyz"] + [f"{joint}.moment_body.{c}" for c in "xyz"]
    return rows, body_rows


def _station_rows(mech, st):
    """Reaction rows (chassis axes) per basis term at one station."""
    lam = st.lam  # (m + drivers, nbasis)
    rows = []
    chassis_f = np.zeros((3, len(mech.basis)))
    chassis_m = np.zeros((3, len(mech.basis)))
    names = list(mech.model.joints) + ([RACK_BODY] if mech.steering else [])
    for name in names:
        WF, WM, WFc, WMc = st.joint_maps(name)
        if name != RACK_BODY:
            rows += [WF @ lam, WM @ lam]
        chassis_f += WFc @ lam
        chassis_m += WMc @ lam
    DFc, DMc = st.rack_drive_maps()  # the steering gear sits on the chassis
    chassis_f += DFc @ lam
    chassis_m += DMc @ lam
    direct = np.array([st.chassis_direct[t] for t in mech.basis]).T  # (6, nbasis)
    rows += [chassis_f + direct[:3], chassis_m + direct[3:], lam[-1:]]
    if mech.steering:
        rows.append(lam[mech.m:mech.m + 1])
    return np.vstack(rows)


def _collect(mech, s, u, stations):
    out = {name: [] for name in Nodes.FIELDS if name not in ("s", "u")}
    w = mech.wheel
    for column in stations:
        per = {name: [] for name in out}
        for st in column:
            per["rows"].append(_station_rows(mech, st))
            per["eom"].append(st.eom)
            geometry = [st.element_geometry(el) for el in mech.elements]
            per["length"].append([g[3] for g in geometry])
            per["length_rate"].append([g[4] for g in geometry])
            per["length_rate_u"].append([g[5] for g in geometry])
            per["wheel_centre"].append(st.wheel_centre)
            per["wheel_centre_rate"].append(st.wheel_centre_rate)
            per["wheel_centre_rate_u"].append(st.wheel_centre_rate_u)
            per["spin_axis"].append(st.spin_axis)
            per["wheel_w"].append(st.jw[w])
            per["wheel_w_u"].append(st.jwu[w])
            per["r"].append(st.pose.r[:-1])
            per["R"].append(st.pose.R[:-1])
        for name in out:
            out[name].append(per[name])
    out["s"], out["u"] = s, u
    return out


class RackWeights:
    """Barycentric weights of polynomial interpolation through Chebyshev-Lobatto nodes."""

    def __init__(self, nodes):
        self.nodes = np.asarray(nodes, float)
        n = len(self.nodes)
        lam = (-1.0) ** np.arange(n)
        lam[0] *= 0.5
        lam[-1] *= 0.5
        self.lam = lam
        self.at_node = {float(v): k for k, v in enumerate(self.nodes)}

    def __call__(self, u):
        if len(self.nodes) == 1:
            return np.ones(1)
        k = self.at_node.get(u)
        if k is not None:  # on a node: the formula would divide by zero
            w = np.zeros(len(self.nodes))
            w[k] = 1.0
            return w
        w = self.lam / (u - self.nodes)  # stable however close u comes to a node
        return w / w.sum()


class Spline:
    """Cubic in travel over a uniform grid (times a polynomial in rack), at one point at a time.

    `values` has the node axes (travel, rack) first. Beyond the ends the end pieces go on.
    `lazy`: keep the values and the spline's slopes at the nodes, and form an interval's
    coefficients when it is first used (the reaction tables: a quarter of the memory, and no
    start-up cost for intervals a run never visits).
    """

    def __init__(self, s, u, values, lazy=False):
        values = np.asarray(values, float)
        self.s0, self.h = float(s[0]), float(s[1] - s[0])
        self.last = len(s) - 2
        self.weights = RackWeights(u)
        self.single = len(u) == 1
        self.lazy = lazy
        if lazy:
            # The slopes are linear in the values: one matrix product instead of an elimination
            # over every column (the same spline, to rounding).
            slopes = not_a_knot_slopes(np.asarray(s, float), np.eye(len(s)))
            self.y = values
            self.d = (slopes @ values.reshape(len(s), -1)).reshape(values.shape)
            self._coefficients = {}
            self.c = None
        else:
            self.c = CubicSpline(s, values).c  # (4, intervals, rack nodes, ...) highest power first
        self._blocks, self._block_u = {}, None

    def interval(self, s):
        i = int((s - self.s0) / self.h)
        i = 0 if i < 0 else (self.last if i > self.last else i)
        return i, s - (self.s0 + i * self.h)

    def coefficients(self, i):
        """(4, rack nodes, ...) of interval i, highest power first."""
        if not self.lazy:
            return self.c[:, i]
        c = self._coefficients.get(i)
        if c is None:  # the Hermite cubic with the spline's slopes is the spline (numerics.PiecewiseCubic)
            h, y0, y1, d0, d1 = self.h, self.y[i], self.y[i + 1], self.d[i], self.d[i + 1]
            secant = (y1 - y0) / h
            t = (d0 + d1 - 2.0 * secant) / h
            c = self._coefficients[i] = np.stack([t / h, (secant - d0) / h - t, d0, y0])
        return c

    def __call__(self, s, u=0.0):
        i, t = self.interval(s)
        c = self.coefficients(i)
        values = ((c[0] * t + c[1]) * t + c[2]) * t + c[3]  # (rack nodes, ...)
        if self.single:
            return values[0]
        return np.tensordot(self.weights(u), values, axes=1)

    def block(self, u, i):
        """(4, ...) coefficients of travel interval i at rack u, the rack weights contracted
        first. Kept while the rack stays at u (a held rack costs what an unsteered corner does);
        the same arithmetic whether kept or not, so results never depend on what came before."""
        if u != self._block_u:
            self._blocks, self._block_u = {}, u
        block = self._blocks.get(i)
        if block is None:
            block = self._blocks[i] = np.tensordot(self.weights(u), self.coefficients(i), axes=([0], [1]))
        return block

    def dot(self, s, u, x):
        """self(s, u) @ x (rows x basis tables)."""
        i, t = self.interval(s)
        c = (self.coefficients(i)[:, 0] if self.single else self.block(u, i)) @ x  # (4, rows)
        return ((c[0] * t + c[1]) * t + c[2]) * t + c[3]


class Tables:
    """Interpolated coefficients of one mechanism, ready for integration and outputs."""

    def __init__(self, mech, nodes):
        self.mech, self.nodes = mech, nodes
        self.basis = mech.basis
        self.steered = mech.steering is not None
        self.travel = (float(nodes.s[0]), float(nodes.s[-1]))
        self.rack = (float(nodes.u[0]), float(nodes.u[-1]))
        self.row_names, self.body_row_names = row_names(mech.model)
        s, u = nodes.s, nodes.u
        eom = nodes.eom
        mass = eom[..., 0]
        # Equation of motion: s'' = sum_k accel[k] * x_k over the basis without sdd.
        accel = -eom[..., 1:] / mass[..., None]
        wc, wcr, wcu = nodes.wheel_centre, nodes.wheel_centre_rate, nodes.wheel_centre_rate_u
        # Scalars of the right-hand side: EOM coefficients, element lengths and their rates per
        # unit travel and rack speed, wheel-centre X, Y and their rates, the spin axis; then for
        # outputs the wheel's angular velocity per unit travel and rack speed and its rotation.
        wheel_R = nodes.R[:, :, mech.wheel].reshape(len(s), len(u), 9)
        scalars = np.concatenate([accel, nodes.length, nodes.length_rate, nodes.length_rate_u,
                                  wc[..., :2], wcr[..., :2], wcu[..., :2], nodes.spin_axis,
                                  nodes.wheel_w, nodes.wheel_w_u, wheel_R], axis=-1)
        self.n_accel = accel.shape[-1]
        self.n_elements = nodes.length.shape[-1]
        self.scalar_spline = Spline(s, u, scalars)
        c = self.scalar_spline.c
        # (interval) -> (4, rack nodes * scalars), for one contraction per stage
        self.coef_blocks = [np.ascontiguousarray(c[:, i, 0]) for i in range(c.shape[1])] if not self.steered else None
        self.n_scalars = scalars.shape[-1]
        self.coef = None
        if not self.steered:
            # Plain-float copy for the light integrator: per interval, per scalar, (a, b, c, d).
            self.coef = [[tuple(float(v) for v in c[:, i, 0, j]) for j in range(c.shape[3])]
                         for i in range(c.shape[1])]
        self.mass = Spline(s, u, mass)
        self.rows = Spline(s, u, nodes.rows, lazy=True)
        self.r = Spline(s, u, nodes.r, lazy=True)
        self.R = Spline(s, u, nodes.R, lazy=True)
    @classmethod
    def build(cls, model, spacing=None, progress=None):
        mech = Mechanism(model)
        return cls(mech, Nodes.solve(mech, spacing, progress))

    def scalars(self, s, u=0.0):
        """Plain floats at (s, u): EOM coefficients, element lengths, their rates per unit travel
        and rack speed, wheel-centre X and Y, their rates per travel and rack, spin axis X, Y, Z,
        the wheel's angular velocity per unit travel speed and per unit rack speed, and the
        wheel carrier's rotation matrix (9, by rows)."""
        i, t = self.scalar_spline.interval(s)
        if not self.steered:
            return np.dot((t * t * t, t * t, t, 1.0), self.coef_blocks[i]).tolist()
        return np.dot((t * t * t, t * t, t, 1.0), self.scalar_spline.block(u, i)).tolist()

    def coefficients_at(self, u, interval):
        """Per scalar (a, b, c, d) of one travel interval at a fixed rack u: the light
        integrator's table row on a steered corner whose rack holds still."""
        return [tuple(col) for col in self.scalar_spline.block(u, interval).T.tolist()]

    def body_frame_rows(self, s, u, rows):
        """Joint rows (chassis axes) resolved in each joint body's own frame (model `axes`)."""
        mech = self.mech
        R = self.R(s, u)
        out = []
        for k, joint in enumerate(mech.model.joints.values()):
            i = mech.index[joint.body]
            to_body = mech.axes[i] @ R[i].T
            out += list(to_body @ rows[6 * k:6 * k + 3]) + list(to_body @ rows[6 * k + 3:6 * k + 6])
        return out

