"""Forward and inverse dynamics of one suspension corner, in time.

State: travel s (wheel-centre Z relative to design, chassis frame, m) and its rate. The
chassis is fixed or heaves as prescribed; the wheel spins as prescribed. Inputs hold over an
`advance` as a Taylor hold from the current time: values plus their given rates (road height
and its rate, spin and its rate, heave displacement, velocity and acceleration). A master that
only sets the values gets a zero-order hold.

The equation of motion is the 1-degree-of-freedom reduction of the Newton-Euler equations of
all bodies: s'' = sum_k a_k(s) x_k, with the load basis x (speed squared, spin terms, gravity,
tyre and element forces) and coefficients a_k tabulated by `suspension.tables`. Integration is
sixth-order Runge-Kutta (Butcher) with a fixed maximum internal step, split where the tyre lifts off or
lands or a stop starts or stops touching, so accuracy does not depend on how a caller splits
time. Reactions are linear in the same basis and are computed when outputs are asked for.
"""

import math

import numpy as np
from scipy.optimize import brentq

from .forces import DamperLaw, SpringLaw, tyre_force
from .tables import Tables

DEFAULT_MAX_STEP = 1e-3  # s, internal Runge-Kutta step (convergence tests check it)
MAX_ADVANCE = 100.0  # s: one advance longer than this is refused as absurd
EVENT_BISECTIONS = 12  # switch located to max_step / 4096

# Butcher's 7-stage 6th-order Runge-Kutta: (c_i, a_ij) per stage after the first, and b.
_RK6_STAGES = ((1 / 3, (1 / 3,)), (2 / 3, (0.0, 2 / 3)), (1 / 3, (1 / 12, 1 / 3, -1 / 12)),
               (1 / 2, (-1 / 16, 9 / 8, -3 / 16, -3 / 8)), (1 / 2, (0.0, 9 / 8, -3 / 8, -3 / 4, 1 / 2)),
               (1.0, (9 / 44, -9 / 11, 63 / 44, 18 / 11, 0.0, -16 / 11)))
_RK6_B = (11 / 120, 0.0, 27 / 40, 27 / 40, -4 / 15, -4 / 15, 11 / 120)

# name: (unit, description)
INPUTS = {
    "road_z": ("m", "road surface height under the tyre, relative to the static design road"),
    "road_dz": ("m/s", "rate of the road height (held over a step with road_z)"),
    "spin": ("rad/s", "wheel spin rate about its axle, relative to the upright (positive rolling forward)"),
    "spin_acc": ("rad/s2", "rate of the wheel spin rate (held over a step with spin)"),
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


class Corner:
    """One corner: model data, interpolation tables, state, inputs and outputs."""

    def __init__(self, model, tables=None, max_step=DEFAULT_MAX_STEP):
        self.model = model
        self.tables = tables if tables is not None else Tables.build(model)
        self.max_step = max_step
        self.springs = [SpringLaw(s) for s in model.springs.values()]
        self.dampers = [DamperLaw(d) for d in model.dampers.values()]
        tyre = model.tyre
        self.k_t, self.c_t, self.radius = tyre.stiffness, tyre.damping, tyre.radius
        self.g = model.gravity
        self.z_wc0 = float(self.tables.mech.wheel_centre0[2])
        self.na, self.ne = self.tables.n_accel, self.tables.n_elements
        self.ns = len(self.springs)
        self.s_min, self.s_max = self.tables.travel
        self.inputs = dict.fromkeys(INPUTS, 0.0)
        self.ground_z = self.z_wc0 - self.radius  # provisional, replaced just below
        self.static_tyre_load = self._static_tyre_load()
        self.ground_z = self.z_wc0 - self.radius + self.static_tyre_load / self.k_t
        self.t, self.s, self.sd = 0.0, 0.0, 0.0
        self._cache = None

    # -- inputs and state -------------------------------------------------------------------

    def set_input(self, name, value):
        """Set one input; refuses a non-finite value or a road beyond the mechanism's reach."""
        if name not in INPUTS:
            raise InputError(f"unknown input {name!r} (inputs: {sorted(INPUTS)})")
        value = float(value)
        if not math.isfinite(value):
            raise InputError(f"input {name} = {value}: must be a finite number")
        if name in ("road_z", "heave_z"):
            other = self.inputs["heave_z" if name == "road_z" else "road_z"]
            rel = (value - other) if name == "road_z" else (other - value)
            if rel > self.s_max:
                raise TravelError(f"input {name} = {value:.6g} m: road {rel:.6g} m above the chassis "
                                  f"design road is beyond the reach of the mechanism (max travel "
                                  f"{self.s_max:.6g} m)")
        self.inputs[name] = value
        self._cache = None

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
        self._cache = None

    def snapshot(self):
        """The whole mutable state, as plain floats (restore with `restore`)."""
        return (self.t, self.s, self.sd) + tuple(self.inputs[k] for k in INPUTS)

    def restore(self, snap):
        self.t, self.s, self.sd = snap[:3]
        self.inputs = dict(zip(INPUTS, snap[3:]))
        self._cache = None

    def _check_travel(self, s, what):
        if not (self.s_min <= s <= self.s_max):
            raise TravelError(f"{what} = {s:+.6g} m is beyond the reach of the mechanism "
                              f"({self.s_min:+.6g} .. {self.s_max:+.6g} m)")

    # -- equation of motion -----------------------------------------------------------------

    def _hold(self):
        i = self.inputs
        return (i["road_z"], i["road_dz"], i["spin"], i["spin_acc"], i["heave_z"], i["heave_v"],
                i["heave_a"], i["tyre_fx"], i["tyre_fy"])

    def _loads(self, s, sd, tau, hold):
        """Plain-float load basis x (without s'') and the tyre force, `tau` after the hold start."""
        if not (self.s_min <= s <= self.s_max):
            raise TravelError(f"travel {s:+.6g} m is beyond the reach of the mechanism "
                              f"({self.s_min:+.6g} .. {self.s_max:+.6g} m) at t = {self.t + tau:.6g} s")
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

    def _rhs(self, s, sd, tau, hold):
        """Travel acceleration and the regime (tyre contact, stops touching) at one point.

        The hot path: plain floats and one pass, no lists beyond the table row.
        """
        if not (self.s_min <= s <= self.s_max):
            raise TravelError(f"travel {s:+.6g} m is beyond the reach of the mechanism "
                              f"({self.s_min:+.6g} .. {self.s_max:+.6g} m) at t = {self.t + tau:.6g} s")
        zr, dzr, p, pd, zc, vc, ac, fx, fy = hold
        p += pd * tau
        vc += ac * tau
        sc = self.tables.scalars(s)
        penetration = self.ground_z + zr + dzr * tau - (zc + (vc - 0.5 * ac * tau) * tau + self.z_wc0 + s - self.radius)
        regime = 0
        fz = 0.0
        if penetration > 0.0:
            fz = self.k_t * penetration + self.c_t * (dzr - vc - sd)
            if fz > 0.0:
                regime = 1
            else:
                fz = 0.0
        rho = self.radius - penetration
        acc = (sc[0] * sd * sd + sc[1] * p * sd + sc[2] * pd + sc[3] * p * p + sc[4] * (self.g + ac)
               + sc[5] * fz + (sc[6] + sc[7] * rho) * fx + (sc[8] + sc[9] * rho) * fy)
        bit = 2
        for j, law in enumerate(self.springs):
            length = sc[self.na + j]
            acc += sc[10 + j] * law(length)
            bump, rebound = law.regime(length)
            regime |= (bit if bump else 0) | (2 * bit if rebound else 0)
            bit *= 4
        base = self.na + self.ne + self.ns
        for j, law in enumerate(self.dampers):
            acc += sc[10 + self.ns + j] * law(sc[base + j] * sd)
        return acc, regime

    def _step(self, s, sd, a1, tau, h, hold):
        """One Runge-Kutta step (Butcher's 7-stage 6th order) from (s, sd) with s'' = a1."""
        f = self._rhs
        v, a = [sd], [a1]
        for (ci, row) in _RK6_STAGES:
            si = s + h * sum(r * vj for r, vj in zip(row, v))
            vi = sd + h * sum(r * aj for r, aj in zip(row, a))
            v.append(vi)
            a.append(f(si, vi, tau + ci * h, hold)[0])
        return (s + h * sum(b * vj for b, vj in zip(_RK6_B, v)),
                sd + h * sum(b * aj for b, aj in zip(_RK6_B, a)))

    def _substep(self, s, sd, start, tau, h, hold):
        """One internal step, split where the regime switches (lift-off, landing, a stop).

        `start` is (s'', regime) at the step's start; returns the state and that pair at its end.
        """
        s1, sd1 = self._step(s, sd, start[0], tau, h, hold)
        end = self._rhs(s1, sd1, tau + h, hold)
        if end[1] == start[1]:
            return s1, sd1, end
        lo, hi = 0.0, 1.0
        for _ in range(EVENT_BISECTIONS):
            mid = 0.5 * (lo + hi)
            sm, sdm = self._step(s, sd, start[0], tau, mid * h, hold)
            if self._rhs(sm, sdm, tau + mid * h, hold)[1] == start[1]:
                lo = mid
            else:
                hi = mid
        sm, sdm = self._step(s, sd, start[0], tau, hi * h, hold)
        mid_start = self._rhs(sm, sdm, tau + hi * h, hold)
        s1, sd1 = self._step(sm, sdm, mid_start[0], tau + hi * h, (1.0 - hi) * h, hold)
        return s1, sd1, self._rhs(s1, sd1, tau + h, hold)

    def advance(self, t_end):
        """Integrate from the current time to `t_end`; on error the state is left unchanged."""
        step = t_end - self.t
        if not (step > 0.0 and math.isfinite(step)):
            raise InputError(f"communication step {step!r} s: must be positive and finite")
        if step > MAX_ADVANCE:
            raise InputError(f"communication step {step:.6g} s: longer than the limit {MAX_ADVANCE:g} s")
        n = max(1, math.ceil(step / self.max_step - 1e-9))
        h = step / n
        hold = self._hold()
        s, sd = self.s, self.sd
        state = self._rhs(s, sd, 0.0, hold)
        for i in range(n):
            s, sd, state = self._substep(s, sd, state, i * h, h, hold)
        if not (math.isfinite(s) and math.isfinite(sd)):
            raise InputError(f"integration diverged at t = {t_end:.6g} s (travel {s}, rate {sd})")
        self._check_travel(s, f"travel at t = {t_end:.6g} s")
        self.s, self.sd, self.t = s, sd, t_end
        zr, dzr, p, pd, zc, vc, ac, fx, fy = hold
        self.inputs.update(road_z=zr + dzr * step, spin=p + pd * step,
                           heave_z=zc + (vc + 0.5 * ac * step) * step, heave_v=vc + ac * step)
        self._cache = None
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
        hold = self._hold()[:2] + (0.0, 0.0) + self._hold()[4:5] + (0.0, 0.0) + self._hold()[7:]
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
        if self._cache is not None:
            return self._cache
        sc, x = self.load_vector()
        xs = np.array(x)
        tables = self.tables
        i, t = tables.rows.interval(self.s)
        c = tables.rows.c[:, i] @ xs
        rows = ((c[0] * t + c[1]) * t + c[2]) * t + c[3]
        out = dict(zip(tables.row_names, rows.tolist()))
        out.update(self._extras(sc, x))
        self._cache = out
        return out

    def body_frame_reactions(self):
        """Joint forces and moments resolved in each joint body's own frame (model `axes`)."""
        _, x = self.load_vector()
        return dict(zip(self.tables.body_row_names, (self.tables.body_rows(self.s) @ np.array(x)).tolist()))

    def _extras(self, sc, x):
        na, ne, ns = self.na, self.ne, self.ns
        wc = self.tables.wheel_centre(self.s)
        e = self.tables.spin_axis(self.s)
        penetration = self.ground_z + self.inputs["road_z"] - (self.inputs["heave_z"] + self.z_wc0 + self.s - self.radius)
        out = {
            "travel": self.s, "travel_rate": self.sd, "travel_acc": x[0],
            "wheel_centre.x": float(wc[0]), "wheel_centre.y": float(wc[1]), "wheel_centre.z": float(wc[2]),
            "camber": -math.asin(max(-1.0, min(1.0, float(e[2])))),
            "toe": math.atan2(float(e[0]), float(e[1])),
            "tyre.force.z": x[6], "tyre.deflection": penetration,
        }
        for j, name in enumerate(self.model.springs):
            out[f"{name}.force"] = x[11 + j]
            out[f"{name}.length"] = sc[na + j]
            out[f"{name}.motion_ratio"] = -sc[na + ne + j]
        for j, name in enumerate(self.model.dampers):
            out[f"{name}.force"] = x[11 + ns + j]
            out[f"{name}.length"] = sc[na + ns + j]
            out[f"{name}.velocity"] = sc[na + ne + ns + j] * self.sd
        return out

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
            basis = ("sdd",) + self.tables.basis[1:]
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
