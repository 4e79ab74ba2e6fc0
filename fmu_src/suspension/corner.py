"""Forward and inverse dynamics of one suspension corner, in time.

State: travel s (wheel-centre Z relative to design, chassis frame, m) and its rate. The
chassis frame moves as prescribed in six degrees of freedom (pose, velocity and acceleration
of its origin, angular velocity and acceleration), the wheel spins as prescribed, and a steered
corner's rack slides as prescribed. Inputs hold over an `advance` from the current time, each
continued from its value with its given rates (`Hold`): a master that only sets the values gets
a zero-order hold of the road, the spin and the rack, and a chassis moving on with its given
velocity.

The equation of motion is the 1-degree-of-freedom reduction of the Newton-Euler equations of
all bodies in the moving chassis frame: s'' = sum_k a_k(s, u) x_k, with the load basis x (speed
squared, spin terms, the chassis frame's specific force, angular acceleration and velocity
products, Coriolis and gyroscopic products, the wheel load, element forces) and coefficients
a_k tabulated by `suspension.tables`. Integration is sixth-order Runge-Kutta (Butcher) with a
fixed maximum internal step, split where the tyre lifts off or lands, a stop starts or stops
touching or a damper changes direction, so accuracy does not depend on how a caller splits
time. Reactions are linear in the same basis and are computed when outputs are asked for.
"""

import math
import operator

import numpy as np

from . import frames
from .forces import DamperLaw, SpringLaw
from .numerics import brentq
from .tables import Tables

DEFAULT_MAX_STEP = 1e-3  # s, internal Runge-Kutta step (convergence tests check it)
MAX_ADVANCE = 100.0  # s: one advance longer than this is refused as absurd
# Internal steps one advance may take: about 2 s of work at ~20 us a step. Checked before the
# step starts, so that no call hangs (1e-6 s steps over 100 s would take half an hour).
MAX_INTERNAL_STEPS = 100_000
EVENT_BISECTIONS = 12  # switch located to max_step / 4096
DAMPER_REST = 1e-6  # m/s: damper direction changes slower than this are not located

_CHASSIS = "chassis-frame origin (the model file's origin)"
# name: (unit, description)
INPUTS = {
    "road_z": ("m", "road surface height under the tyre, world Z (the road is fixed to the ground)"),
    "road_dz": ("m/s", "rate of the road height under the tyre: over a communication step the road follows value + rate x time"),
    "spin": ("rad/s", "wheel spin rate about its axle, relative to the upright (positive rolling forward)"),
    "spin_acc": ("rad/s2", "rate of change of the wheel spin: over a communication step the spin follows value + rate x time"),
    "pos_x": ("m", f"world X of the {_CHASSIS}"),
    "pos_y": ("m", f"world Y of the {_CHASSIS}"),
    "pos_z": ("m", f"world Z of the {_CHASSIS} (start: the ride height at which the corner rests at design travel on a road at world Z = 0)"),
    "roll": ("rad", "chassis roll angle: chassis-to-world rotation R = Rz(yaw) Ry(pitch) Rx(roll); over a communication step the orientation turns with angvel and angacc"),
    "pitch": ("rad", "chassis pitch angle: R = Rz(yaw) Ry(pitch) Rx(roll)"),
    "yaw": ("rad", "chassis yaw angle: R = Rz(yaw) Ry(pitch) Rx(roll)"),
    "vel_x": ("m/s", "absolute velocity of the chassis-frame origin, X component in chassis axes"),
    "vel_y": ("m/s", "absolute velocity of the chassis-frame origin, Y component in chassis axes"),
    "vel_z": ("m/s", "absolute velocity of the chassis-frame origin, Z component in chassis axes"),
    "acc_x": ("m/s2", "absolute acceleration of the chassis-frame origin (gravity excluded), X in chassis axes"),
    "acc_y": ("m/s2", "absolute acceleration of the chassis-frame origin (gravity excluded), Y in chassis axes"),
    "acc_z": ("m/s2", "absolute acceleration of the chassis-frame origin (gravity excluded), Z in chassis axes"),
    "angvel_x": ("rad/s", "absolute angular velocity of the chassis, X component in chassis axes"),
    "angvel_y": ("rad/s", "absolute angular velocity of the chassis, Y component in chassis axes"),
    "angvel_z": ("rad/s", "absolute angular velocity of the chassis, Z component in chassis axes"),
    "angacc_x": ("rad/s2", "absolute angular acceleration of the chassis, X component in chassis axes"),
    "angacc_y": ("rad/s2", "absolute angular acceleration of the chassis, Y component in chassis axes"),
    "angacc_z": ("rad/s2", "absolute angular acceleration of the chassis, Z component in chassis axes"),
    "rack": ("m", "steering rack displacement along the model's rack axis (steered corners)"),
    "rack_v": ("m/s", "steering rack velocity: over a communication step the rack follows value + velocity x time + acceleration x time^2 / 2"),
    "rack_a": ("m/s2", "steering rack acceleration"),
    "tyre_fx": ("N", "longitudinal tyre force from the road on the tyre, along the wheel heading in the road plane, at the contact point (built-in tyre)"),
    "tyre_fy": ("N", "lateral tyre force from the road on the tyre, in the road plane at right angles to the heading (positive to the left), at the contact point (built-in tyre)"),
    "load_fx": ("N", "external wheel load on the wheel: force at the wheel centre, world X"),
    "load_fy": ("N", "external wheel load on the wheel: force at the wheel centre, world Y"),
    "load_fz": ("N", "external wheel load on the wheel: force at the wheel centre, world Z"),
    "load_mx": ("N.m", "external wheel load on the wheel: moment about the wheel centre, world X"),
    "load_my": ("N.m", "external wheel load on the wheel: moment about the wheel centre, world Y"),
    "load_mz": ("N.m", "external wheel load on the wheel: moment about the wheel centre, world Z"),
}
RACK_INPUTS = ("rack", "rack_v", "rack_a")
IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


class InputError(ValueError):
    """An input or a step that the corner refuses: names the thing, the value and the limit."""


class TravelError(InputError):
    """The motion would take the mechanism beyond the travel it can reach."""


def check_road(inputs, z_wc0, s_max, radius, deflection, wc_xy=None):
    """Refuse a road higher above the chassis than the mechanism reaches: at full bump the tyre
    would still be pressed in deeper than at rest at design travel (`deflection`, m).

    `inputs` are the core's; `wc_xy` the wheel centre's chassis X and Y at full bump (needed
    only on a tilted chassis; default: straight above the origin's vertical).
    """
    if inputs["roll"] == 0.0 and inputs["pitch"] == 0.0:  # level (the yaw does not matter)
        top = inputs["pos_z"] + z_wc0 + s_max
    else:
        R = frames.euler_to_matrix(inputs["roll"], inputs["pitch"], inputs["yaw"])
        x, y = wc_xy if wc_xy is not None else (0.0, 0.0)
        top = inputs["pos_z"] + frames.dot(R[2], (x, y, z_wc0 + s_max))
    excess = inputs["road_z"] - (top - radius + deflection)
    if excess > 0.0:
        raise TravelError(f"road height {inputs['road_z']:.6g} m with the chassis origin at world Z "
                          f"{inputs['pos_z']:.6g} m is {excess:.6g} m higher than the road the wheel "
                          f"can reach: beyond the reach of the mechanism (max travel {s_max:.6g} m)")


class Hold:
    """The inputs as they continue over one advance, `tau` after its start.

    Road, spin: value + rate tau. Rack: u + v tau + a tau^2 / 2. Chassis: angular velocity
    w0 + alpha tau (chassis axes), orientation R0 Exp(w0 tau + alpha tau^2 / 2) (exact for a
    constant axis, second order otherwise); origin at p0 + R0 (v tau + a tau^2 / 2) in the
    world, i.e. its acceleration is held in world axes. Tyre forces and the wheel load held.
    """

    def __init__(self, inputs, spin_sign, steered, gravity):
        i = inputs
        self.zr, self.dzr = i["road_z"], i["road_dz"]
        self.p, self.pd = spin_sign * i["spin"], spin_sign * i["spin_acc"]
        self.u, self.ud, self.ua = (i["rack"], i["rack_v"], i["rack_a"]) if steered else (0.0, 0.0, 0.0)
        self.R0 = frames.euler_to_matrix(i["roll"], i["pitch"], i["yaw"])
        self.n0 = self.R0[2]  # world up in chassis axes (third row of R)
        self.w0 = (i["angvel_x"], i["angvel_y"], i["angvel_z"])
        self.al = (i["angacc_x"], i["angacc_y"], i["angacc_z"])
        self.v0 = (i["vel_x"], i["vel_y"], i["vel_z"])
        self.a0 = (i["acc_x"], i["acc_y"], i["acc_z"])
        self.p0 = (i["pos_x"], i["pos_y"], i["pos_z"])
        self.vw = frames.apply(self.R0, self.v0)  # world velocity and acceleration of the origin
        self.aw = frames.apply(self.R0, self.a0)
        self.fx, self.fy = i["tyre_fx"], i["tyre_fy"]
        Fw = (i["load_fx"], i["load_fy"], i["load_fz"])
        Mw = (i["load_mx"], i["load_my"], i["load_mz"])
        self.Fe0 = frames.apply_transpose(self.R0, Fw)  # chassis axes at the start
        self.Me0 = frames.apply_transpose(self.R0, Mw)
        self.external = any(Fw) or any(Mw)
        self.rotating = any(self.w0) or any(self.al)
        g = gravity
        # Specific force of the chassis frame at the start, chassis axes: a0 - g_vector.
        self.f0 = (self.a0[0] + g * self.n0[0], self.a0[1] + g * self.n0[1], self.a0[2] + g * self.n0[2])
        self.static = False  # True: at rest for the equilibrium (no tyre damping)
        # The light right-hand side covers what today's heave-only corners do.
        self.light = (self.ud == 0.0 and self.ua == 0.0 and not self.rotating and self.n0 == (0.0, 0.0, 1.0)
                      and self.a0[0] == 0.0 and self.a0[1] == 0.0 and not self.external
                      and self.fx == 0.0 and self.fy == 0.0)
        self.key = tuple(i.values())
        self.vertical = (self.zr, self.dzr, self.p, self.pd, self.p0[2], self.vw[2], self.aw[2], False)

    def at_rest(self):
        """This hold for a relative equilibrium: no damping from the road or the chassis."""
        self.static, self.light = True, False
        self.vertical = self.vertical[:-1] + (True,)
        return self

    def delta(self, tau):
        """Rotation of the chassis over tau (chassis axes), and its angular velocity then.

        The rotation vector is the Magnus expansion of dR/dt = R [w0 + alpha t]x to third order,
        w0 tau + alpha tau^2 / 2 + (tau^3 / 12) w0 x alpha: exact for a fixed axis, and
        consistent with the angular velocity to O(tau^4) otherwise (1e-13 rad over 1 ms).
        """
        if not self.rotating:
            return IDENTITY, self.w0
        w, al = self.w0, self.al
        h, c = 0.5 * tau * tau, tau * tau * tau / 12.0
        wa = frames.cross(w, al)
        return (frames.rotation(w[0] * tau + al[0] * h + wa[0] * c, w[1] * tau + al[1] * h + wa[1] * c,
                                w[2] * tau + al[2] * h + wa[2] * c),
                (w[0] + al[0] * tau, w[1] + al[1] * tau, w[2] + al[2] * tau))


class Corner:
    """One corner: model data, interpolation tables, state, inputs and outputs."""

    def __init__(self, model, tables=None, max_step=DEFAULT_MAX_STEP, ride_height=None,
                 external_tyre=False, native=True):
        """`ride_height` (m): the chassis origin's height above a road at world Z = 0 at which
        the corner rests at design travel, if known (a restored state); by default solved
        from the model (the corner under its own weight). `external_tyre`: the built-in
        vertical tyre is off; the wheel load comes in as the load_* inputs. `native`: step with
        the compiled kernel (suspension.kernel) when its library is available (True, falls
        back to Python without one: see `self.native`; "required" refuses to); False steps in
        Python, the reference."""
        self.model = model
        self.tables = tables if tables is not None else Tables.build(model)
        self.max_step = max_step
        self.external_tyre = bool(external_tyre)
        self.set_force_laws(model)
        self.radius = model.tyre.radius
        self.g = model.gravity
        mech = self.tables.mech
        self.steered = self.tables.steered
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
        self.u_min, self.u_max = self.tables.rack
        self.term = {name: k for k, name in enumerate(self.tables.basis)}
        self._index_scalars()
        self._prepare_rhs()
        first = 2 * 4 ** len(self.springs)  # regime bits: tyre 1, two per spring, one per damper
        self._damper_bits = sum(first << j for j in range(len(self.dampers)))
        self._last_end = None  # (s, sd, hold key, (s'', regime)) at the end of the last advance
        self.output_names = self._output_names()
        self.inputs = dict.fromkeys(INPUTS, 0.0)
        self._held = self._top_u = None
        if ride_height is None:
            self.static_tyre_load = self._static_tyre_load()
            ride_height = -(self.z_wc0 - self.radius + self.static_tyre_load / self.k_t)
        else:  # a restored state: its tunables may no longer carry the corner at design, and need not
            self.static_tyre_load = (self.radius - self.z_wc0 - float(ride_height)) * self.k_t
        self.ride_height = float(ride_height)
        self.inputs["pos_z"] = self.ride_height
        self.t, self.s, self.sd = 0.0, 0.0, 0.0
        self._cache = self._values = self._held = None
        self._native_request = native
        self._kernel = self._native_kernel(native)

    def __getstate__(self):
        """For pickle (design studies ship corners to workers): the compiled step's ctypes
        handles stay behind and the receiving process makes its own."""
        state = dict(self.__dict__)
        state["_kernel"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._kernel = self._native_kernel(self._native_request)

    @property
    def native(self):
        """True when `advance` runs the compiled kernel."""
        return self._kernel is not None

    def _native_kernel(self, native):
        if not native:
            return None
        from . import kernel  # only when asked: it may compile the library on first use
        library = kernel.load()
        if library is None:
            if native == "required":
                raise RuntimeError("the corner's compiled step (suspension/native/corner_step.c) "
                                   "is not available: " + (kernel.load_error or
                                   "no library beside suspension/kernel.py, no $SUSPENSION_KERNEL "
                                   "and no C compiler to build one"))
            return None
        names = [name for name in kernel.S if name not in ("S_T", "S_S", "S_SD", "S_SIZE")]
        if names != ["S_" + name.upper() for name in INPUTS]:
            raise RuntimeError("suspension/native/corner_layout.h lists the inputs in another "
                               "order than suspension.corner.INPUTS")
        compiled = kernel.Kernel(self, library, tables=getattr(self.tables, "kernel_block", None))
        self.tables.kernel_block = compiled.tables  # read-only: every corner of these tables shares it
        return compiled

    def _index_scalars(self):
        na, ne = self.na, self.ne
        self._L, self._Ls, self._Lu = na, na + ne, na + 2 * ne
        self._wc = na + 3 * ne  # wheel centre x, y; then rates per s (x, y), per u (x, y), spin axis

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
        if self.steered:
            self._check_rack(new["rack"], "rack")
        elif any(new[k] for k in RACK_INPUTS):
            raise InputError(f"{self.model.source_file}: the corner is not steered (no [steering] "
                             "in its model file): rack inputs must stay 0")
        self.check_road(new)
        self.inputs = new
        self._cache = self._values = None

    def check_road(self, inputs):
        """Refuse a road higher above the chassis than the mechanism reaches (built-in tyre)."""
        if self.external_tyre:
            return
        wc_xy = None
        if (inputs["roll"], inputs["pitch"]) != (0.0, 0.0):
            u = inputs["rack"] if self.steered else 0.0
            if self._top_u is None or self._top_u[0] != u:  # the wheel centre at full bump
                sc = self.tables.scalars(self.s_max, u)
                self._top_u = (u, (sc[self._wc], sc[self._wc + 1]))
            wc_xy = self._top_u[1]
        check_road(inputs, self.z_wc0, self.s_max, self.radius, self.static_tyre_load / self.k_t, wc_xy)

    def _check_rack(self, u, what):
        if not (self.u_min <= u <= self.u_max):
            raise TravelError(f"{what} = {u:+.6g} m is beyond the rack range of the tables "
                              f"({self.u_min:+.6g} .. {self.u_max:+.6g} m, [steering] of "
                              f"{self.model.source_file})")

    def set_force_laws(self, model):
        """Take spring, damper and tyre data from `model` (same geometry and masses), keeping
        the state and the ride height: what a tunable parameter change means. All or none."""
        springs = [SpringLaw(s) for s in model.springs.values()]
        dampers = [DamperLaw(d) for d in model.dampers.values()]
        self.model, self.springs, self.dampers = model, springs, dampers
        self.k_t, self.c_t = model.tyre.stiffness, model.tyre.damping
        self._cache = self._values = self._last_end = None
        if getattr(self, "_kernel", None) is not None:
            self._kernel.update_laws(self)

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

    def _rack_error(self, u, tau):
        return TravelError(f"rack {u:+.6g} m is beyond the rack range of the tables "
                           f"({self.u_min:+.6g} .. {self.u_max:+.6g} m) at t = {self.t + tau:.6g} s")

    def _check_travel(self, s, what):
        if not (self.s_min <= s <= self.s_max):
            raise TravelError(f"{what} = {s:+.6g} m is beyond the reach of the mechanism "
                              f"({self.s_min:+.6g} .. {self.s_max:+.6g} m)")

    # -- equation of motion -----------------------------------------------------------------

    def _hold(self):
        """The hold of the present inputs (kept until they change: it is read every stage)."""
        hold = self._held
        if hold is None or hold.key != self._inputs_key():
            hold = self._held = Hold(self.inputs, self.spin_sign, self.steered, self.g)
        return hold

    def _inputs_key(self):
        return tuple(self.inputs.values())

    def _prepare_rhs(self):
        """Per-interval coefficient groups for the light right-hand side: the always-needed
        scalars, and the spin terms evaluated only when spin is non-zero. A steered corner
        fills them lazily for the rack position it holds (`_light_rows`)."""
        ns, nd = len(self.springs), len(self.dampers)
        a = lambda name: self.term[name] - 1  # position of a term's coefficient among the scalars
        elements = [a(f"f:{name}") for name in list(self.model.springs) + list(self.model.dampers)]
        self._core_k = ([a("sd2"), a("f.z"), a("W.fz")] + elements + [self._L + j for j in range(ns)]
                        + [self._Ls + ns + j for j in range(nd)])
        self._extra_k = [a("p_sd"), a("pd"), a("p2")]
        spline = self.tables.scalar_spline
        self._s0, self._inv_h, self._last = spline.s0, 1.0 / spline.h, spline.last
        self._knots = [spline.s0 + i * spline.h for i in range(spline.last + 1)]
        self._light_u = None
        if not self.steered:
            coef = self.tables.coef
            self._core = [tuple(row[k] for k in self._core_k) for row in coef]
            self._extra = [tuple(row[k] for k in self._extra_k) for row in coef]
            self._light_u = 0.0

    def _light_rows(self, u):
        """Make `_core` and `_extra` those of rack position u (lazily, per travel interval)."""
        if u != self._light_u:
            self._core = [None] * (self._last + 1)
            self._extra = [None] * (self._last + 1)
            self._light_u = u

    def _fill_light(self, i):
        row = self.tables.coefficients_at(self._light_u, i)
        self._core[i] = tuple(row[k] for k in self._core_k)
        self._extra[i] = tuple(row[k] for k in self._extra_k)

    def _rhs(self, s, sd, tau, hold):
        """Travel acceleration and the regime (tyre contact, stops touching) at one point."""
        if hold.light:
            if self.steered:
                self._light_rows(hold.u)
            return self._rhs_light(s, sd, tau, hold)
        return self._rhs_full(s, sd, tau, hold)

    def _rhs_full(self, s, sd, tau, hold):
        sc, x, regime = self._terms(s, sd, tau, hold)
        return sum(map(operator.mul, sc, x)), regime

    def _rhs_light(self, s, sd, tau, hold):
        """The hot path of a corner without steering on a chassis that only translates, level,
        without horizontal acceleration and tyre forces: plain floats, the table row evaluated
        inline, the spin terms skipped when the spin is zero."""
        if not (self.s_min <= s <= self.s_max):
            raise self._reach_error(s, tau)
        zr, dzr, p, pd, pz, vz, az, static = hold.vertical
        vz += az * tau
        i = int((s - self._s0) * self._inv_h)
        if i > self._last:
            i = self._last
        t = s - self._knots[i]
        row = self._core[i]
        if row is None:
            self._fill_light(i)
            row = self._core[i]
        c = [((a * t + b) * t + e) * t + d for a, b, e, d in row]
        penetration = zr + dzr * tau - (pz + (vz - 0.5 * az * tau) * tau + self.z_wc0 + s - self.radius)
        regime = 0
        fz = 0.0
        if penetration > 0.0 and not self.external_tyre:
            fz = self.k_t * penetration + (0.0 if static else self.c_t * (dzr - vz - sd))
            if fz > 0.0:
                regime = 1
            else:
                fz = 0.0
        acc = c[0] * sd * sd + c[1] * (self.g + az) + c[2] * fz
        if p or pd:
            p += pd * tau
            x = [((a * t + b) * t + e) * t + d for a, b, e, d in self._extra[i]]
            acc += x[0] * p * sd + x[1] * pd + x[2] * p * p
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

    def _terms(self, s, sd, tau, hold, details=False):
        """Scalars, the load vector x (the basis without s'') and the regime at one point, for
        any motion. With `details`, also a dict of what outputs need (tyre, wheel-centre motion)."""
        if not (self.s_min <= s <= self.s_max):
            raise self._reach_error(s, tau)
        u = hold.u + (hold.ud + 0.5 * hold.ua * tau) * tau
        ud = hold.ud + hold.ua * tau
        if self.steered and not (self.u_min <= u <= self.u_max):
            raise self._rack_error(u, tau)
        sc = self.tables.scalars(s, u)
        if hold.rotating:
            dR, w = hold.delta(tau)
            n = frames.apply_transpose(dR, hold.n0)
            f = frames.apply_transpose(dR, hold.f0)
            if hold.external:
                Fe = frames.apply_transpose(dR, hold.Fe0)
                Me = frames.apply_transpose(dR, hold.Me0)
            else:
                Fe = Me = (0.0, 0.0, 0.0)
        else:
            dR, w, n, f, Fe, Me = IDENTITY, hold.w0, hold.n0, hold.f0, hold.Fe0, hold.Me0
        k = self._wc
        wc = (sc[k], sc[k + 1], self.z_wc0 + s)
        wc_rate = (sc[k + 2] * sd + sc[k + 4] * ud, sc[k + 3] * sd + sc[k + 5] * ud, sd)
        pz = hold.p0[2] + (hold.vw[2] + 0.5 * hold.aw[2] * tau) * tau
        vz = hold.vw[2] + hold.aw[2] * tau
        zw = pz + frames.dot(n, wc)  # wheel centre, world Z
        zr = hold.zr + hold.dzr * tau
        penetration = zr - (zw - self.radius)
        regime = 0
        fz = 0.0
        v_rel = frames.cross(w, wc)
        v_rel = (v_rel[0] + wc_rate[0], v_rel[1] + wc_rate[1], v_rel[2] + wc_rate[2])
        if penetration > 0.0 and not self.external_tyre:
            rate = 0.0 if hold.static else hold.dzr - (vz + frames.dot(n, v_rel))
            fz = self.k_t * penetration + self.c_t * rate
            if fz > 0.0:
                regime = 1
            else:
                fz = 0.0
        F = [fz * n[0] + Fe[0], fz * n[1] + Fe[1], fz * n[2] + Fe[2]]
        M = list(Me)
        fx, fy = hold.fx, hold.fy
        if (fx or fy) and not self.external_tyre:
            sign = self.spin_sign
            axis = (sign * sc[k + 6], sign * sc[k + 7], sign * sc[k + 8])
            xt = frames.cross(axis, n)
            norm = math.sqrt(frames.dot(xt, xt))
            xt = (xt[0] / norm, xt[1] / norm, xt[2] / norm)
            yt = frames.cross(n, xt)
            rho = zw - zr
            for c in range(3):
                F[c] += fx * xt[c] + fy * yt[c]
                M[c] -= rho * (fx * yt[c] - fy * xt[c])
        p = hold.p + hold.pd * tau
        w0, w1, w2 = w
        x = [sd * sd, p * sd, hold.pd, p * p, f[0], f[1], f[2],
             hold.al[0], hold.al[1], hold.al[2], w0 * w0, w1 * w1, w2 * w2, w0 * w1, w0 * w2, w1 * w2,
             w0 * sd, w1 * sd, w2 * sd, w0 * p, w1 * p, w2 * p, F[0], F[1], F[2], M[0], M[1], M[2]]
        if self.steered:
            x += [hold.ua, sd * ud, ud * ud, p * ud, w0 * ud, w1 * ud, w2 * ud]
        bit = 2
        for j, law in enumerate(self.springs):
            length = sc[self._L + j]
            x.append(law(length))
            bump, rebound = law.regime(length)
            regime |= (bit if bump else 0) | (2 * bit if rebound else 0)
            bit *= 4
        ns = self.ns
        for j, law in enumerate(self.dampers):
            rate = sc[self._Ls + ns + j] * sd + sc[self._Lu + ns + j] * ud
            x.append(law(rate))
            if rate > 0.0:
                regime |= bit
            bit *= 2
        if not details:
            return sc, x, regime
        return sc, x, regime, {"hold": hold, "u": u, "ud": ud, "w": w, "wc": wc, "v_rel": v_rel,
                               "zr": zr, "penetration": penetration, "fz": fz}

    def _step(self, s, sd, a1, tau, h, hold):
        """One Runge-Kutta step (Butcher's 7-stage 6th order) from (s, sd) with s'' = a1.

        Unrolled: this is the hot loop of every communication step.
        """
        f = self._rhs_light if hold.light else self._rhs_full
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
        if end[1] == start[1] or self._creeping(start[1] ^ end[1], (s, sd, tau), (s1, sd1, tau + h), hold):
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

    def _creeping(self, changed, start, end, hold):
        """True when only damper directions changed, at damper speeds below DAMPER_REST: a
        corner at rest jitters around zero speed, and locating that is work for nothing."""
        if changed & ~self._damper_bits:
            return False
        ns, nd = self.ns, len(self.dampers)
        for s, sd, tau in (start, end):
            ud = hold.ud + hold.ua * tau
            u = hold.u + (hold.ud + 0.5 * hold.ua * tau) * tau
            sc = self.tables.scalars(s, u)
            if any(abs(sc[self._Ls + ns + j] * sd + sc[self._Lu + ns + j] * ud) >= DAMPER_REST
                   for j in range(nd)):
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
        if self._kernel is not None:
            return self._advance_native(t_end, step, n)
        h = step / n
        hold = self._hold()
        s, sd = self.s, self.sd
        # The previous step's end evaluation serves as this one's first stage when nothing
        # changed since (same state, same inputs): first same as last.
        if hold.light and self.steered:
            self._light_rows(hold.u)
        last = self._last_end
        state = last[3] if last is not None and last[:3] == (s, sd, hold.key) else self._rhs(s, sd, 0.0, hold)
        for i in range(n):
            s, sd, state = self._substep(s, sd, state, i * h, h, hold)
        # No range check here: every substep ends with an evaluation of the right-hand side
        # at its end state, which refuses a travel (or a NaN) outside the tables.
        moved = self._continue_inputs(hold, step)
        self.s, self.sd, self.t = s, sd, t_end
        self._last_end = None if moved else (s, sd, hold.key, state)
        self._cache = self._values = None
        return n

    def _advance_native(self, t_end, step, n):
        """`advance` by the compiled kernel: the same integration, the same faults."""
        held = list(self.inputs.values())
        code, s, sd, inputs = self._kernel.advance(self.s, self.sd, held, step, n)
        if code:
            self._raise_native(code)
        if inputs != held:
            self.inputs = dict(zip(INPUTS, inputs))
        self.s, self.sd, self.t = s, sd, t_end
        self._last_end = None
        self._cache = self._values = None
        return n

    def _raise_native(self, code):
        """The exception the Python path raises for what the compiled step reported."""
        value, tau = float(self._kernel.err[0]), float(self._kernel.err[1])
        if code == self._kernel.BEYOND_RACK:
            raise self._rack_error(value, tau)
        if code in (self._kernel.BEYOND_TRAVEL, self._kernel.DIVERGED):
            raise self._reach_error(value, tau)
        raise RuntimeError(f"the corner's compiled step failed with status {code}")

    def _continue_inputs(self, hold, step):
        """Inputs at the end of a step, as the hold carried them (True if any changed)."""
        i = self.inputs
        moving = (hold.dzr or hold.pd or hold.ud or hold.ua or hold.rotating or any(hold.vw) or any(hold.aw))
        if not moving:
            return False
        new = dict(i)
        new["road_z"] = hold.zr + hold.dzr * step
        new["spin"] = i["spin"] + i["spin_acc"] * step
        if self.steered:
            new["rack"] = hold.u + (hold.ud + 0.5 * hold.ua * step) * step
            new["rack_v"] = hold.ud + hold.ua * step
        dR, w = hold.delta(step)
        half = 0.5 * step * step
        dp = frames.apply(hold.R0, tuple(v * step + a * half for v, a in zip(hold.v0, hold.a0)))
        for c, d in zip("xyz", dp):
            new[f"pos_{c}"] = i[f"pos_{c}"] + d
        v_end = frames.apply_transpose(dR, tuple(v + a * step for v, a in zip(hold.v0, hold.a0)))
        a_end = frames.apply_transpose(dR, hold.a0)
        for c, v, a, wk in zip("xyz", v_end, a_end, w):
            new[f"vel_{c}"], new[f"acc_{c}"], new[f"angvel_{c}"] = v, a, wk
        if hold.rotating:
            new["roll"], new["pitch"], new["yaw"] = frames.matrix_to_euler(frames.multiply(hold.R0, dR))
        self.inputs = new
        return True

    # -- initial conditions -----------------------------------------------------------------

    def _static_tyre_load(self):
        """Tyre load (N) in static equilibrium at design travel, chassis at rest and level."""
        inputs = dict.fromkeys(INPUTS, 0.0)
        inputs["pos_z"] = 1e3  # far above the road: no tyre force in x
        hold = Hold(inputs, self.spin_sign, self.steered, self.g)
        sc, x, _ = self._terms(0.0, 0.0, 0.0, hold)
        load = -sum(a * v for a, v in zip(sc, x)) / sc[self.term["W.fz"] - 1]
        if not load > 0.0:
            raise InputError(f"{self.model.source_file}: the static tyre load at design travel is "
                             f"{load:.6g} N: the springs lift the wheel off the road (must be > 0)")
        return load

    def equilibrium(self):
        """Travel (m) of relative equilibrium for the present inputs: zero travel speed, the
        chassis motion, spin, rack and loads as they are now, no damping from the road rate."""
        hold = Hold(self.inputs, self.spin_sign, self.steered, self.g).at_rest()
        f = lambda s: self._rhs(s, 0.0, 0.0, hold)[0]
        lo, hi = self.s_min, self.s_max
        if f(lo) * f(hi) > 0:
            raise TravelError(f"no static equilibrium within travel {lo:+.4g} .. {hi:+.4g} m for "
                              f"road_z = {hold.zr:.6g} m, chassis origin at world Z {hold.p0[2]:.6g} m")
        return brentq(f, lo, hi, xtol=1e-14, rtol=1e-14)

    # -- outputs ----------------------------------------------------------------------------

    def load_vector(self, sdd=None, details=False):
        """Full basis vector [s'', x...] at the present state and inputs (s'' from the EOM)."""
        sc, x, _, more = self._terms(self.s, self.sd, 0.0, self._hold(), details=True)
        if sdd is None:
            sdd = sum(map(operator.mul, sc, x))
        return (sc, [sdd] + x, more) if details else (sc, [sdd] + x)

    def evaluate(self):
        """Outputs at the present state and inputs: a dict name -> float (cached until a change)."""
        if self._cache is None:
            self._cache = dict(zip(self.output_names, self.output_values()))
        return self._cache

    def output_values(self):
        """Outputs as a list in the order of `output_names` (cheaper than `evaluate`)."""
        if self._values is not None:
            return self._values
        if self._kernel is not None:
            code, values = self._kernel.outputs(self.s, self.sd, list(self.inputs.values()))
            if code:
                self._raise_native(code)
            self._values = values
            return values
        sc, x, more = self.load_vector(details=True)
        u, ud = more["u"], more["ud"]
        values = self.tables.rows.dot(self.s, u, np.array(x)).tolist()
        ns, k = self.ns, self._wc
        out = self.outboard  # spin axis turned to point outboard: left +Y, right -Y
        e = (sc[k + 6], sc[k + 7], sc[k + 8])
        ex, ey, ez = out * e[0], out * e[1], out * e[2]
        wc = more["wc"]
        fz = more["fz"]
        values += [self.s, self.sd, x[0], wc[0], wc[1], wc[2],
                   -math.asin(-1.0 if ez < -1.0 else (1.0 if ez > 1.0 else ez)),
                   math.atan2(ex, abs(ey)), fz, more["penetration"]]
        L, Ls, Lu, sd = self._L, self._Ls, self._Lu, self.sd
        for j, term in enumerate(self._element_terms):
            if j < ns:
                values += [x[term], sc[L + j], -sc[Ls + j]]
            else:
                values += [x[term], sc[L + j], sc[Ls + j] * sd + sc[Lu + j] * ud]
        values += self._wheel_state(sc, x, more)
        self._values = values
        return values

    def _wheel_state(self, sc, x, more):
        """Wheel centre position and velocity, orientation, spin axis, angular velocity and the
        tyre's contact point, world axes."""
        i, hold = self.inputs, more["hold"]
        R = hold.R0
        wc, w, v_rel, v0 = more["wc"], more["w"], more["v_rel"], hold.v0
        px, py, pz = frames.apply(R, wc)
        pos = (px + i["pos_x"], py + i["pos_y"], pz + i["pos_z"])
        vel = frames.apply(R, (v0[0] + v_rel[0], v0[1] + v_rel[1], v0[2] + v_rel[2]))
        k = self._wc + 6
        sign, spin, sd, ud = self.spin_sign, i["spin"], self.sd, more["ud"]
        axis = (sign * sc[k], sign * sc[k + 1], sign * sc[k + 2])
        omega = tuple(w[c] + sc[k + 3 + c] * sd + sc[k + 6 + c] * ud + spin * axis[c] for c in range(3))
        carrier = frames.multiply(R, (sc[k + 9:k + 12], sc[k + 12:k + 15], sc[k + 15:k + 18]))
        return [*pos, *vel, *frames.apply(R, omega), *frames.apply(R, axis),
                *carrier[0], *carrier[1], *carrier[2], pos[0], pos[1], more["zr"]]

    def _output_names(self):
        names = list(self.tables.row_names)
        names += ["travel", "travel_rate", "travel_acc", "wheel_centre.x", "wheel_centre.y",
                  "wheel_centre.z", "camber", "toe", "tyre.force.z", "tyre.deflection"]
        self._element_terms = [self.term[f"f:{name}"] for name in list(self.model.springs) + list(self.model.dampers)]
        for name in self.model.springs:
            names += [f"{name}.force", f"{name}.length", f"{name}.motion_ratio"]
        for name in self.model.dampers:
            names += [f"{name}.force", f"{name}.length", f"{name}.velocity"]
        names += WHEEL_STATE
        return names

    def body_frame_reactions(self):
        """Joint forces and moments resolved in each joint body's own frame (model `axes`)."""
        u = self._hold().u
        _, x = self.load_vector()
        rows = self.tables.rows(self.s, u) @ np.array(x)
        return dict(zip(self.tables.body_row_names, self.tables.body_frame_rows(self.s, u, rows)))

    def inverse_dynamics(self, travel, rate, acc, spin=0.0, spin_acc=0.0, **loads):
        """Reactions for a prescribed motion: the travel actuator supplies what the loads do not.

        `loads` may give fz (vertical tyre force at the wheel centre's foot; default from the
        road inputs), g (specific force along chassis Z), fx, fy (tyre forces along chassis X
        and Y at the contact point) and element forces by name. Returns the dict of reaction
        rows (chassis axes).
        """
        saved = self.snapshot()
        try:
            self.set_state(travel=travel, rate=rate)
            self.inputs.update(spin=spin, spin_acc=spin_acc)
            sc, x, more = self.load_vector(sdd=acc, details=True)
            rho = self.radius - more["penetration"]
            basis = self.tables.basis
            for key, value in loads.items():
                if key == "fz":
                    x[basis.index("W.fz")] = value
                elif key == "g":
                    x[basis.index("f.z")] = value
                elif key == "fx":
                    x[basis.index("W.fx")] = value
                    x[basis.index("W.my")] = -rho * value
                elif key == "fy":
                    x[basis.index("W.fy")] = value
                    x[basis.index("W.mx")] = rho * value
                elif f"f:{key}" in basis:
                    x[basis.index(f"f:{key}")] = value
                else:
                    raise InputError(f"unknown load {key!r}")
            rows = self.tables.rows(travel, more["u"]) @ np.array(x)
            return dict(zip(self.tables.row_names, rows.tolist()))
        finally:
            self.restore(saved)


WHEEL_STATE = ([f"wheel.pos.{c}" for c in "xyz"] + [f"wheel.vel.{c}" for c in "xyz"]
               + [f"wheel.angvel.{c}" for c in "xyz"] + [f"wheel.axis.{c}" for c in "xyz"]
               + [f"wheel.rotation.{r}{c}" for r in "xyz" for c in "xyz"]
               + [f"tyre.contact.{c}" for c in "xyz"])
