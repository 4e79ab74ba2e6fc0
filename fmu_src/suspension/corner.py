"""Forward and inverse dynamics of one suspension corner, in time.

State: travel s (wheel-centre Z relative to design, chassis frame, m) and its rate. The
chassis is fixed or heaves as prescribed; the wheel spins as prescribed. Inputs hold over an
`advance` as a Taylor hold from the current time: values plus their given rates (road height
and its rate, spin and its rate, heave displacement, velocity and acceleration). A master that
only sets the values gets a zero-order hold.

The equation of motion is the 1-degree-of-freedom reduction of the Newton-Euler equations of
all bodies: s'' = sum_k a_k(s) x_k, with the load basis x (speed squared, spin terms, gravity,
tyre and element forces) and coefficients a_k tabulated by `suspension.tables`. Integration is
sixth-order Runge-Kutta (Butcher) with a fixed maximum internal step, split where the tyre
lifts off or lands, a stop starts or stops touching or a damper changes direction, so accuracy
does not depend on how a caller splits time. Reactions are linear in the same basis and are computed when outputs are asked for.
"""

import math

import numpy as np

from .forces import DamperLaw, SpringLaw, tyre_force
from .numerics import brentq
from .tables import Tables

DEFAULT_MAX_STEP = 1e-3  # s, internal Runge-Kutta step (convergence tests check it)
MAX_ADVANCE = 100.0  # s: one advance longer than this is refused as absurd
# Internal steps one advance may take: about 2 s of work at ~20 us a step. Checked before the
# step starts, so that no call hangs (1e-6 s steps over 100 s would take half an hour).
MAX_INTERNAL_STEPS = 100_000
EVENT_BISECTIONS = 12  # switch located to max_step / 4096
DAMPER_REST = 1e-6  # m/s: damper direction changes slower than this are not located

# name: (unit, description)
INPUTS = {
    "road_z": ("m", "road surface height under the tyre, relative to the static design road"),
    "road_dz": ("m/s", "rate of the road height: over a communication step the road follows value + rate x time"),
    "spin": ("rad/s", "wheel spin rate about its axle, relative to the upright (positive rolling forward)"),
    "spin_acc": ("rad/s2", "rate of change of the wheel spin: over a communication step the spin follows value + rate x time"),
    "heave_z": ("m", "chassis frame vertical displacement from design (absolute)"),
    "heave_v": ("m/s", "chassis frame vertical velocity"),
    "heave_a": ("m/s2", "chassis frame vertical acceleration"),
    "tyre_fx": ("N", "longitudinal force from road on tyre at the contact point, chassis X"),
    "tyre_fy": ("N", "lateral force from road on tyre at the contact point, chassis Y"),
}


class InputError(ValueError):
    """An input or a step that the corner refuses: names the thing, the value and the limit."""


class TravelError(InputError):
    """The motion would take the mechanism beyond the travel it can reach."""


def check_road(road_z, heave_z, s_max):
    """Refuse a road higher above the chassis design road than the mechanism reaches."""
    rel = road_z - heave_z
    if rel > s_max:
        raise TravelError(f"road height {road_z:.6g} m with chassis heave {heave_z:.6g} m puts the road "
                          f"{rel:.6g} m above the chassis design road: beyond the reach of the "
                          f"mechanism (max travel {s_max:.6g} m)")


class Corner:
    """One corner: model data, interpolation tables, state, inputs and outputs."""

    def __init__(self, model, tables=None, max_step=DEFAULT_MAX_STEP, ground_z=None):
        """`ground_z` (m, chassis frame): the design road's height, if known (a restored state);
        by default the road on which the corner rests at design travel under its own weight."""
        self.model = model
        self.tables = tables if tables is not None else Tables.build(model)
        self.max_step = max_step
        self.set_force_laws(model)
        self.radius = model.tyre.radius
        self.g = model.gravity
        mech = self.tables.mech
        self.z_wc0 = float(mech.wheel_centre0[2])
        # Rolling forward turns every wheel about +Y: `spin` is taken about the bearing axis
        # turned to point to +Y. Camber and toe take the axis pointing outboard (the side of the
        # chassis-frame origin's centre line the wheel is on: +Y a left corner, -Y a right one).
        self.spin_sign = 1.0 if mech.spin_axis0[1] >= 0.0 else -1.0
        side = 1.0 if mech.wheel_centre0[1] >= 0.0 else -1.0
        self.outboard = side * self.spin_sign
        self.na, self.ne = self.tables.n_accel, self.tables.n_elements
        self.ns = len(self.springs)
        self.s_min, self.s_max = self.tables.travel
        self._prepare_rhs()
        first = 2 * 4 ** len(self.springs)  # regime bits: tyre 1, two per spring, one per damper
        self._damper_bits = sum(first << j for j in range(len(self.dampers)))
        self._last_end = None  # (s, sd, hold, (s'', regime)) at the end of the last advance
        self.output_names = self._output_names()
        self.inputs = dict.fromkeys(INPUTS, 0.0)
        if ground_z is None:
            self.ground_z = self.z_wc0 - self.radius  # provisional, replaced just below
            self.static_tyre_load = self._static_tyre_load()
            self.ground_z = self.z_wc0 - self.radius + self.static_tyre_load / self.k_t
        else:
            self.ground_z = float(ground_z)
            self.static_tyre_load = (self.ground_z - self.z_wc0 + self.radius) * self.k_t
        self.t, self.s, self.sd = 0.0, 0.0, 0.0
        self._cache = self._values = None

    # -- inputs and state -------------------------------------------------------------------

    def set_input(self, name, value):
        """Set one input; refuses a non-finite value or a road beyond the mechanism's reach."""
        self.set_inputs({name: value})

    def set_inputs(self, changes):
        """Set several inputs at once, all or none: the road's reach is judged on the result."""
        new = dict(self.inputs)
        for name, value in changes.items():
            if name not in INPUTS:
                raise InputError(f"unknown input {name!r} (inputs: {sorted(INPUTS)})")
            value = float(value)
            if not math.isfinite(value):
                raise InputError(f"input {name} = {value}: must be a finite number")
            new[name] = value
        check_road(new["road_z"], new["heave_z"], self.s_max)
        self.inputs = new
        self._cache = self._values = None

    def set_force_laws(self, model):
        """Take spring, damper and tyre data from `model` (same geometry and masses), keeping
        the state and the road reference: what a tunable parameter change means. All or none."""
        springs = [SpringLaw(s) for s in model.springs.values()]
        dampers = [DamperLaw(d) for d in model.dampers.values()]
        self.model, self.springs, self.dampers = model, springs, dampers
        self.k_t, self.c_t = model.tyre.stiffness, model.tyre.damping
        self._cache = self._values = self._last_end = None

    def set_state(self, t=None, travel=None, rate=None):
        if travel is not None:
            self._check_travel(float(travel), "travel")
            self.s = float(travel)
        if rate is not None:
            if not math.isfinite(rate):
                raise InputError(f"travel rate = {rate}: must be a finite number")
            self.sd = float(rate)
        if t is not None:
            self.t = float(t)
        self._cache = self._values = None

    def snapshot(self):
        """The whole mutable state, as plain floats (restore with `restore`)."""
        return (self.t, self.s, self.sd) + tuple(self.inputs[k] for k in INPUTS)

    def restore(self, snap):
        self.t, self.s, self.sd = snap[:3]
        self.inputs = dict(zip(INPUTS, snap[3:]))
        self._cache = self._values = None

    def _reach_error(self, s, tau):
        if not math.isfinite(s):
            return InputError(f"the integration diverged (travel {s} m at t = {self.t + tau:.6g} s): "
                              "take a smaller solver.max_step or smaller input rates")
        return TravelError(f"travel {s:+.6g} m is beyond the reach of the mechanism "
                           f"({self.s_min:+.6g} .. {self.s_max:+.6g} m) at t = {self.t + tau:.6g} s")

    def _check_travel(self, s, what):
        if not (self.s_min <= s <= self.s_max):
            raise TravelError(f"{what} = {s:+.6g} m is beyond the reach of the mechanism "
                              f"({self.s_min:+.6g} .. {self.s_max:+.6g} m)")

    # -- equation of motion -----------------------------------------------------------------

    def _hold(self):
        i = self.inputs
        sign = self.spin_sign
        return (i["road_z"], i["road_dz"], sign * i["spin"], sign * i["spin_acc"], i["heave_z"],
                i["heave_v"], i["heave_a"], i["tyre_fx"], i["tyre_fy"])

    def _loads(self, s, sd, tau, hold):
        """Plain-float load basis x (without s'') and the tyre force, `tau` after the hold start."""
        if not (self.s_min <= s <= self.s_max):
            raise self._reach_error(s, tau)
        zr, dzr, p, pd, zc, vc, ac, fx, fy = hold
        zr += dzr * tau
        p += pd * tau
        zc += (vc + 0.5 * ac * tau) * tau
        vc += ac * tau
        sc = self.tables.scalars(s)
        na, ne = self.na, self.ne
        penetration = self.ground_z + zr - (zc + self.z_wc0 + s - self.radius)
        fz = tyre_force(self.k_t, self.c_t, penetration, dzr - vc - sd)
        rho = self.radius - penetration
        x = [sd * sd, p * sd, pd, p * p, self.g + ac, fz, fx, rho * fx, fy, rho * fy]
        ns = self.ns
        for j, law in enumerate(self.springs):
            x.append(law(sc[na + j]))
        for j, law in enumerate(self.dampers):
            x.append(law(sc[na + ne + ns + j] * sd))
        return sc, x

    def _prepare_rhs(self):
        """Per-interval coefficient groups for `_rhs`: the always-needed scalars, and the spin
        and tyre-Fx/Fy terms evaluated only when those inputs are non-zero."""
        tables, ns, nd, na, ne = self.tables, len(self.springs), len(self.dampers), self.na, self.ne
        core = ([0, 4, 5] + [10 + j for j in range(ns + nd)] + [na + j for j in range(ns)]
                + [na + ne + ns + j for j in range(nd)])
        extra = [1, 2, 3, 6, 7, 8, 9]
        self._core = [tuple(row[k] for k in core) for row in tables.coef]
        self._extra = [tuple(row[k] for k in extra) for row in tables.coef]
        spline = tables.scalar_spline
        self._s0, self._inv_h, self._last = spline.s0, 1.0 / spline.h, spline.last
        self._knots = [spline.s0 + i * spline.h for i in range(spline.last + 1)]

    def _rhs(self, s, sd, tau, hold):
        """Travel acceleration and the regime (tyre contact, stops touching) at one point.

        The hot path: plain floats, the table row evaluated inline, rarely-used terms skipped.
        """
        if not (self.s_min <= s <= self.s_max):
            raise self._reach_error(s, tau)
        zr, dzr, p, pd, zc, vc, ac, fx, fy = hold
        vc += ac * tau
        i = int((s - self._s0) * self._inv_h)
        if i > self._last:
            i = self._last
        t = s - self._knots[i]
        c = [((a * t + b) * t + e) * t + d for a, b, e, d in self._core[i]]
        penetration = self.ground_z + zr + dzr * tau - (zc + (vc - 0.5 * ac * tau) * tau + self.z_wc0 + s - self.radius)
        regime = 0
        fz = 0.0
        if penetration > 0.0:
            fz = self.k_t * penetration + self.c_t * (dzr - vc - sd)
            if fz > 0.0:
                regime = 1
            else:
                fz = 0.0
        acc = c[0] * sd * sd + c[1] * (self.g + ac) + c[2] * fz
        if p or pd or fx or fy:
            p += pd * tau
            rho = self.radius - penetration
            x = [((a * t + b) * t + e) * t + d for a, b, e, d in self._extra[i]]
            acc += (x[0] * p * sd + x[1] * pd + x[2] * p * p + (x[3] + x[4] * rho) * fx
                    + (x[5] + x[6] * rho) * fy)
        ns = self.ns
        k = 3 + ns + len(self.dampers)
        bit = 2
        for j, law in enumerate(self.springs):
            length = c[k + j]
            acc += c[3 + j] * law(length)
            bump, rebound = law.regime(length)
            regime |= (bit if bump else 0) | (2 * bit if rebound else 0)
            bit *= 4
        for j, law in enumerate(self.dampers):
            rate = c[k + ns + j] * sd
            acc += c[3 + ns + j] * law(rate)
            if rate > 0.0:  # extending (rebound): the damper law has a kink at rest
                regime |= bit
            bit *= 2
        return acc, regime

    def _step(self, s, sd, a1, tau, h, hold):
        """One Runge-Kutta step (Butcher's 7-stage 6th order) from (s, sd) with s'' = a1.

        Unrolled: this is the hot loop of every communication step.
        """
        f = self._rhs
        v1, k1 = sd, a1
        v2 = sd + h * (k1 / 3.0)
        k2 = f(s + h * (v1 / 3.0), v2, tau + h / 3.0, hold)[0]
        v3 = sd + h * (2.0 / 3.0) * k2
        k3 = f(s + h * (2.0 / 3.0) * v2, v3, tau + h * (2.0 / 3.0), hold)[0]
        v4 = sd + h * (k1 / 12.0 + k2 / 3.0 - k3 / 12.0)
        k4 = f(s + h * (v1 / 12.0 + v2 / 3.0 - v3 / 12.0), v4, tau + h / 3.0, hold)[0]
        v5 = sd + h * (-k1 / 16.0 + 1.125 * k2 - 0.1875 * k3 - 0.375 * k4)
        k5 = f(s + h * (-v1 / 16.0 + 1.125 * v2 - 0.1875 * v3 - 0.375 * v4), v5, tau + 0.5 * h, hold)[0]
        v6 = sd + h * (1.125 * k2 - 0.375 * k3 - 0.75 * k4 + 0.5 * k5)
        k6 = f(s + h * (1.125 * v2 - 0.375 * v3 - 0.75 * v4 + 0.5 * v5), v6, tau + 0.5 * h, hold)[0]
        v7 = sd + h * (9.0 / 44.0 * k1 - 9.0 / 11.0 * k2 + 63.0 / 44.0 * k3 + 18.0 / 11.0 * k4 - 16.0 / 11.0 * k6)
        k7 = f(s + h * (9.0 / 44.0 * v1 - 9.0 / 11.0 * v2 + 63.0 / 44.0 * v3 + 18.0 / 11.0 * v4
                        - 16.0 / 11.0 * v6), v7, tau + h, hold)[0]
        return (s + h * (11.0 / 120.0 * (v1 + v7) + 27.0 / 40.0 * (v3 + v4) - 4.0 / 15.0 * (v5 + v6)),
                sd + h * (11.0 / 120.0 * (k1 + k7) + 27.0 / 40.0 * (k3 + k4) - 4.0 / 15.0 * (k5 + k6)))

    def _substep(self, s, sd, start, tau, h, hold):
        """One internal step, split where the regime switches (lift-off, landing, a stop).

        `start` is (s'', regime) at the step's start; returns the state and that pair at its end.
        """
        s1, sd1 = self._step(s, sd, start[0], tau, h, hold)
        end = self._rhs(s1, sd1, tau + h, hold)
        if end[1] == start[1] or self._creeping(start[1] ^ end[1], s, sd, s1, sd1):
            return s1, sd1, end
        lo, hi = 0.0, 1.0
        for _ in range(EVENT_BISECTIONS):
            mid = 0.5 * (lo + hi)
            sm, sdm = self._step(s, sd, start[0], tau, mid * h, hold)
            if self._rhs(sm, sdm, tau + mid * h, hold)[1] == start[1]:
                lo = mid
            else:
                hi = mid
        # Up to just before the switch, across it in a sliver (h / 4096), then on: no step
        # samples the other regime with a full weight (a tyre landing makes the force jump).
        s, sd = self._step(s, sd, start[0], tau, lo * h, hold)
        before_switch = self._rhs(s, sd, tau + lo * h, hold)
        s, sd = self._step(s, sd, before_switch[0], tau + lo * h, (hi - lo) * h, hold)
        after_switch = self._rhs(s, sd, tau + hi * h, hold)
        s1, sd1 = self._step(s, sd, after_switch[0], tau + hi * h, (1.0 - hi) * h, hold)
        return s1, sd1, self._rhs(s1, sd1, tau + h, hold)

    def _creeping(self, changed, s0, sd0, s1, sd1):
        """True when only damper directions changed, at damper speeds below DAMPER_REST: a
        corner at rest jitters around zero speed, and locating that is work for nothing."""
        if changed & ~self._damper_bits:
            return False
        k = self.na + self.ne + self.ns
        for s, sd in ((s0, sd0), (s1, sd1)):
            if any(abs(r * sd) >= DAMPER_REST for r in self.tables.scalars(s)[k:k + len(self.dampers)]):
                return False
        return True

    def advance(self, t_end):
        """Integrate from the current time to `t_end`; on error the state is left unchanged."""
        step = t_end - self.t
        if not (step > 0.0 and math.isfinite(step)):
            raise InputError(f"communication step {step!r} s: must be positive and finite")
        if step > MAX_ADVANCE:
            raise InputError(f"communication step {step:.6g} s: longer than the limit {MAX_ADVANCE:g} s")
        n = max(1, math.ceil(step / self.max_step - 1e-9))
        if n > MAX_INTERNAL_STEPS:
            raise InputError(f"communication step {step:.6g} s needs {n} internal steps of at most "
                             f"{self.max_step:.6g} s (solver.max_step), more than the bound "
                             f"{MAX_INTERNAL_STEPS}: take a shorter communication step (at most "
                             f"{MAX_INTERNAL_STEPS * self.max_step:.6g} s) or a larger solver.max_step")
        h = step / n
        hold = self._hold()
        s, sd = self.s, self.sd
        # The previous step's end evaluation serves as this one's first stage when nothing
        # changed since (same state, same inputs): first same as last.
        last = self._last_end
        state = last[3] if last is not None and last[:3] == (s, sd, hold) else self._rhs(s, sd, 0.0, hold)
        for i in range(n):
            s, sd, state = self._substep(s, sd, state, i * h, h, hold)
        # No range check here: every substep ends with an evaluation of the right-hand side
        # at its end state, which refuses a travel (or a NaN) outside the tables.
        self.s, self.sd, self.t = s, sd, t_end
        zr, dzr, p, pd, zc, vc, ac, fx, fy = hold
        if dzr or pd or vc or ac:
            i = self.inputs
            self.inputs.update(road_z=zr + dzr * step, spin=i["spin"] + i["spin_acc"] * step,
                               heave_z=zc + (vc + 0.5 * ac * step) * step, heave_v=vc + ac * step)
            self._last_end = None
        else:
            self._last_end = (s, sd, hold, state)
        self._cache = self._values = None
        return n

    # -- initial conditions -----------------------------------------------------------------

    def _static_tyre_load(self):
        """Tyre load (N) in static equilibrium at design travel on the design road."""
        sc, x = self._loads(0.0, 0.0, 0.0, (0.0,) * 9)
        x[5] = 0.0
        a_fz = sc[5]
        load = -sum(a * v for a, v in zip(sc, x)) / a_fz
        if not load > 0.0:
            raise InputError(f"{self.model.source_file}: the static tyre load at design travel is "
                             f"{load:.6g} N: the springs lift the wheel off the road (must be > 0)")
        return load

    def equilibrium(self):
        """Travel (m) of static equilibrium for the present inputs (zero speeds)."""
        zr, _, _, _, zc, _, _, fx, fy = self._hold()
        hold = (zr, 0.0, 0.0, 0.0, zc, 0.0, 0.0, fx, fy)  # at rest: no rates, no spin
        f = lambda s: self._rhs(s, 0.0, 0.0, hold)[0]
        lo, hi = self.s_min, self.s_max
        if f(lo) * f(hi) > 0:
            raise TravelError(f"no static equilibrium within travel {lo:+.4g} .. {hi:+.4g} m for "
                              f"road_z = {hold[0]:.6g} m, heave_z = {hold[4]:.6g} m")
        return brentq(f, lo, hi, xtol=1e-14, rtol=1e-14)

    # -- outputs ----------------------------------------------------------------------------

    def load_vector(self, sdd=None):
        """Full basis vector [s'', x...] at the present state and inputs (s'' from the EOM)."""
        sc, x = self._loads(self.s, self.sd, 0.0, self._hold())
        if sdd is None:
            sdd = sum(a * v for a, v in zip(sc, x))
        return sc, [sdd] + x

    def evaluate(self):
        """Outputs at the present state and inputs: a dict name -> float (cached until a change)."""
        if self._cache is None:
            self._cache = dict(zip(self.output_names, self.output_values()))
        return self._cache

    def output_values(self):
        """Outputs as a list in the order of `output_names` (cheaper than `evaluate`)."""
        if self._values is not None:
            return self._values
        sc, x = self.load_vector()
        rows = self.tables.rows
        i, t = rows.interval(self.s)
        c = rows.c[:, i] @ np.array(x)
        values = (((c[0] * t + c[1]) * t + c[2]) * t + c[3]).tolist()
        na, ne, ns = self.na, self.ne, self.ns
        k = na + 2 * ne
        out = self.outboard  # spin axis turned to point outboard: left +Y, right -Y
        ex, ey, ez = out * sc[k + 2], out * sc[k + 3], out * sc[k + 4]
        values += [self.s, self.sd, x[0], sc[k], sc[k + 1], self.z_wc0 + self.s,
                   -math.asin(-1.0 if ez < -1.0 else (1.0 if ez > 1.0 else ez)),
                   math.atan2(ex, abs(ey)), x[6], self._penetration()]
        for j in range(ns):
            values += [x[11 + j], sc[na + j], -sc[na + ne + j]]
        for j in range(len(self.dampers)):
            values += [x[11 + ns + j], sc[na + ns + j], sc[na + ne + ns + j] * self.sd]
        self._values = values
        return values

    def _output_names(self):
        names = list(self.tables.row_names)
        names += ["travel", "travel_rate", "travel_acc", "wheel_centre.x", "wheel_centre.y",
                  "wheel_centre.z", "camber", "toe", "tyre.force.z", "tyre.deflection"]
        for name in self.model.springs:
            names += [f"{name}.force", f"{name}.length", f"{name}.motion_ratio"]
        for name in self.model.dampers:
            names += [f"{name}.force", f"{name}.length", f"{name}.velocity"]
        return names

    def body_frame_reactions(self):
        """Joint forces and moments resolved in each joint body's own frame (model `axes`)."""
        _, x = self.load_vector()
        return dict(zip(self.tables.body_row_names, (self.tables.body_rows(self.s) @ np.array(x)).tolist()))

    def inverse_dynamics(self, travel, rate, acc, spin=0.0, spin_acc=0.0, **loads):
        """Reactions for a prescribed motion: the travel actuator supplies what the loads do not.

        `loads` may give fz (tyre force; default from the road inputs), g, fx, fy and element
        forces by name. Returns the dict of reaction rows (chassis axes).
        """
        saved = self.snapshot()
        try:
            self.set_state(travel=travel, rate=rate)
            self.inputs.update(spin=spin, spin_acc=spin_acc)
            sc, x = self.load_vector(sdd=acc)
            basis = self.tables.basis
            names = {"fz": "Fz", "fx": "Fx", "fy": "Fy", "g": "g"}
            for key, value in loads.items():
                term = names.get(key, f"f:{key}")
                if term not in basis:
                    raise InputError(f"unknown load {key!r}")
                x[basis.index(term)] = value
                if term in ("Fx", "Fy"):
                    x[basis.index(f"rho{term}")] = value * (self.radius - self._penetration())
            rows = self.tables.rows(travel) @ np.array(x)
            return dict(zip(self.tables.row_names, rows.tolist()))
        finally:
            self.restore(saved)

    def _penetration(self):
        i = self.inputs
        return self.ground_z + i["road_z"] - (i["heave_z"] + self.z_wc0 + self.s - self.radius)
