"""The driver block: the steering rack and the wheel torques for four test manoeuvres.

Inputs are what the chassis block measures (speed, yaw rate, lateral and longitudinal
acceleration of the mass centre); outputs are the rack displacement of the front corners, with
its rate and acceleration, and a drive and a brake torque per wheel. The manoeuvre (fixed
parameter `manoeuvre`):

- 0 hold speed: a PI controller on speed gives a longitudinal force demand (plus a constant
  resistance feed-forward); a positive demand becomes drive torque, a negative one brake torque,
  each split between the axles by its share and equally left/right.
- 1 brake: hold speed until `brake.start`, then brake at `brake.decel`: the feed-forward force
  m·a (torque m·a·r) split front/rear by `brake.front_share`, corrected by a PI on the measured
  longitudinal acceleration; no drive torque.
- 2 steady circle at `circle.lateral_acc`: hold speed; the rack follows the kinematic
  feed-forward δ = wheelbase·a_y/V², rack = δ/`steering.ratio`, where a_y is the target corrected
  by a PI on the lateral-acceleration error (so the PI's gain scales with speed as the steering
  does). The command reaches the rack through a critically damped second-order filter, so the
  rack's displacement, rate and acceleration are one smooth signal and its derivatives.
- 3 step steer: hold speed; from `step.start` the rack moves to `step.rack` over
  `step.duration` on a quintic (zero rate and acceleration at both ends); displacement, rate and
  acceleration are the exact polynomial and its derivatives.

The rack is kept within ±`rack.limit` (the corners refuse more: the HMMWV front corner ±0.0645 m):
commands, including `step.rack`, are clamped to it; the filter state, should it overshoot, is
stopped at ±0.0645 m.

Signs: positive lateral acceleration is a left turn (chassis Y left). `steering.ratio` is the
road-wheel steer angle (positive left) per rack displacement; on the HMMWV front corner +rack
(towards chassis +Y) steers right, so its ratio is negative.

The block's state: the time, the three PI integrals and the filter's displacement and rate.
Inputs and tunable parameters are held over a step; the state is integrated by RK4 in internal
steps no longer than `solver.max_step`.
"""

from __future__ import annotations

import math
from dataclasses import replace

from .block import Block, BlockError, Signal

WHEELS = ("fl", "fr", "rl", "rr")
MANOEUVRES = {0: "hold speed", 1: "brake", 2: "steady circle", 3: "step steer"}
RACK_HARD_LIMIT = 0.0645  # m: the HMMWV front corner's rack range (the widest of the corners')
MIN_RATIO = 0.1  # rad/m: a smaller steering ratio cannot steer (the feed-forward divides by it)
MIN_SPEED = 1.0  # m/s: the circle's feed-forward divides by V²; below this it uses this
MAX_DECEL_FORCE = 15.0  # m/s2 times the vehicle mass: no tyre brakes harder than 1.5 g
PI_LIMIT = 10.0  # m/s2: the largest correction a PI on an acceleration may make


def _signals():
    s = []

    def sig(name, unit, text, kind, start=0.0, lo=None, hi=None):
        s.append(Signal(name, unit, text, kind, float(start), lo, hi))

    # Inputs: what the chassis block measures.
    sig("speed", "m/s", "forward speed of the vehicle (the chassis's speed output); limit 720 km/h",
        "input", 0.0, -200.0, 200.0)
    sig("yaw_rate", "rad/s", "yaw rate (the chassis's yaw_rate output); not used by the four "
        "manoeuvres, connected for a yaw-rate controller; limit 16 turns a second", "input", 0.0, -100.0, 100.0)
    sig("lateral_acc", "m/s2", "lateral acceleration of the mass centre (the chassis's lateral_acc); "
        "limit 100 g", "input", 0.0, -1000.0, 1000.0)
    sig("longitudinal_acc", "m/s2", "longitudinal acceleration of the mass centre (the chassis's "
        "longitudinal_acc); limit 100 g", "input", 0.0, -1000.0, 1000.0)

    # The manoeuvre and its targets.
    sig("manoeuvre", "1", "0 hold speed, 1 brake, 2 steady circle, 3 step steer (an integer)",
        "fixed", 0.0, 0.0, 3.0)
    sig("target.speed", "m/s", "speed to hold (every manoeuvre before or while it steers or brakes); "
        "0 to 70 m/s (252 km/h, beyond any off-road vehicle)", "parameter", 15.0, 0.0, 70.0)
    sig("brake.start", "s", "time at which manoeuvre 1 starts braking; up to 1e5 s (a day)", "fixed",
        3.0, 0.0, 1.0e5)
    sig("brake.decel", "m/s2", "deceleration to brake at (positive); up to 15 m/s2 (1.5 g: no tyre "
        "brakes harder)", "parameter", 5.0, 0.0, 15.0)
    sig("brake.front_share", "1", "share of the brake torque on the front axle, split equally "
        "left/right (0.6: a typical front bias, the HMMWV data give none); 0 to 1", "parameter", 0.6, 0.0, 1.0)
    sig("brake.kp", "1", "PI on the longitudinal-acceleration error while braking: proportional gain "
        "(force correction = vehicle.mass x gain x error); 0 to 10", "parameter", 1.0, 0.0, 10.0)
    sig("brake.ti", "s", "integral time of the braking PI; 0.01 to 100 s", "parameter", 0.3, 0.01, 100.0)
    sig("brake.hold_speed", "m/s", "below this speed the vehicle counts as stopped: the brake holds the "
        "feed-forward torque and its PI is off (a stopped vehicle does not decelerate: the PI would "
        "wind up); 0 to 5 m/s", "fixed", 0.5, 0.0, 5.0)
    sig("drive.front_share", "1", "share of the drive torque on the front axle, split equally "
        "left/right (0.5: a four-wheel drive with an open centre differential); 0 to 1", "parameter",
        0.5, 0.0, 1.0)
    sig("drive.resistance", "N", "constant force the speed controller feeds forward (rolling and "
        "driveline resistance); 0 to 2e4 N (0.8 g on 2.5 t)", "parameter", 0.0, 0.0, 2.0e4)
    sig("speed.kp", "N.s/m", "speed PI: force per speed error; 0 to 1e5 (1 s time constant for 100 t)",
        "parameter", 2500.0, 0.0, 1.0e5)
    sig("speed.ti", "s", "speed PI: integral time; 0.01 to 1000 s", "parameter", 2.0, 0.01, 1000.0)
    sig("speed.max_force", "N", "largest force demand of the speed PI, either sign (15 kN: 0.6 g on "
        "2.5 t); 0 to 1e6 N", "parameter", 15000.0, 0.0, 1.0e6)
    sig("circle.lateral_acc", "m/s2", "lateral acceleration of the steady circle (positive: a left "
        "turn); within 10 m/s2 (1 g: beyond any tyre's grip)", "parameter", 3.0, -10.0, 10.0)
    sig("circle.kp", "1", "circle PI: lateral-acceleration correction per error; 0 to 10", "parameter",
        1.0, 0.0, 10.0)
    sig("circle.ti", "s", "circle PI: integral time; 0.01 to 100 s", "parameter", 0.5, 0.01, 100.0)
    sig("step.start", "s", "time at which the step steer starts; up to 1e5 s", "fixed", 1.0, 0.0, 1.0e5)
    sig("step.rack", "m", f"rack displacement of the step steer (clamped to rack.limit); within "
        f"{RACK_HARD_LIMIT} m (the HMMWV corner's range)", "fixed", 0.01, -RACK_HARD_LIMIT, RACK_HARD_LIMIT)
    sig("step.duration", "s", "time the step steer takes (quintic ramp); 0.02 s (a rate of 6 m/s for "
        "the whole range, within the corners' 10 m/s) to 10 s", "fixed", 0.2, 0.02, 10.0)

    # The vehicle, for the feed-forwards.
    sig("vehicle.mass", "kg", "mass of the whole vehicle, for the force feed-forward (Chrono HMMWV: "
        "chassis 2086.52 kg + four corners of 123.3 kg from the corners' model files); 100 kg to 100 t",
        "fixed", 2579.9, 100.0, 1.0e5)
    sig("wheel.radius", "m", "rolling radius: torque = force x radius (Chrono HMMWV tyre: 0.4699 m "
        "unloaded); 0.1 to 2 m", "fixed", 0.4699, 0.1, 2.0)
    sig("wheelbase", "m", "wheelbase, for the circle's kinematic feed-forward (HMMWV: 2 x 1.688965 m); "
        "0.5 to 20 m", "fixed", 3.37793, 0.5, 20.0)
    sig("steering.ratio", "1", "[rad/m, declared 1: the unit list has no rad/m] road-wheel steer "
        "angle (positive left) per rack displacement, for "
        "the circle's feed-forward (HMMWV front corner at design: toe changes by 0.0719 rad per "
        "+0.01 m of rack, towards the right: -7.155); magnitude 0.1 to 100", "fixed", -7.155, -100.0, 100.0)
    sig("steering.filter_freq", "rad/s", "natural frequency of the critically damped filter between "
        "the circle's rack command and the rack; 0.1 to 100 rad/s (the rack's acceleration then stays "
        "within the corners' 1e4 m/s2)", "fixed", 10.0, 0.1, 100.0)
    sig("rack.limit", "m", f"commands to the rack are clamped to +-this; at most {RACK_HARD_LIMIT} m "
        "(the corners refuse a rack beyond +-0.0645 m; the double wishbone beyond +-0.055 m)", "fixed",
        0.06, 0.0, RACK_HARD_LIMIT)
    sig("solver.max_step", "s", "largest internal RK4 step of the controller and filter states; "
        "1e-6 to 1e-3 s", "fixed", 1.0e-3, 1.0e-6, 1.0e-3)

    # Outputs.
    sig("steering.rack", "m", "rack displacement for both front corners (their steering.rack input)", "output")
    sig("steering.rack_v", "m/s", "rack rate: the derivative of steering.rack", "output")
    sig("steering.rack_a", "m/s2", "rack acceleration: the derivative of steering.rack_v", "output")
    for w in WHEELS:
        sig(f"{w}.drive_torque", "N.m", f"drive torque on wheel {w} (>= 0, drives forward)", "output")
        sig(f"{w}.brake_torque", "N.m", f"brake torque on wheel {w} (>= 0, a magnitude: it opposes the "
            "wheel's rotation)", "output")
    return tuple(s)


def quintic(t, start, duration, amplitude):
    """Displacement, rate, acceleration of a rest-to-rest quintic from 0 at `start` to `amplitude`
    at `start + duration` (s = 10σ³ − 15σ⁴ + 6σ⁵): continuous up to the acceleration."""
    sigma = (t - start) / duration
    if sigma <= 0.0:
        return 0.0, 0.0, 0.0
    if sigma >= 1.0:
        return amplitude, 0.0, 0.0
    s2 = sigma * sigma
    x = s2 * sigma * (10.0 - 15.0 * sigma + 6.0 * s2)
    v = 30.0 * s2 * (1.0 - 2.0 * sigma + s2) / duration
    a = 60.0 * sigma * (1.0 - 3.0 * sigma + 2.0 * s2) / (duration * duration)
    return amplitude * x, amplitude * v, amplitude * a


def _clamp(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


class Driver(Block):
    """Open- and closed-loop driver of the four manoeuvres (see the module docstring).

    `data` (optional, as every block takes a dict): new defaults for parameters, name -> value,
    e.g. {"vehicle.mass": 2579.9, "wheelbase": 3.37793} from the vehicle's data; each is checked
    as a set would be, against the parameter's range.
    """

    def __init__(self, data=None):
        signals = {s.name: s for s in _signals()}
        for name, value in (data or {}).items():
            s = signals.get(name)
            if s is None or s.kind not in ("parameter", "fixed"):
                raise BlockError(f"driver data: {name!r} is not a parameter of the driver")
            try:
                x = float(value)
            except (TypeError, ValueError):
                raise BlockError(f"driver data {name} = {value!r}: must be a number") from None
            if not (math.isfinite(x) and s.min <= x <= s.max):
                raise BlockError(f"driver data {name} = {x} {s.unit}: outside {s.min} .. {s.max}")
            signals[name] = replace(s, start=x)
        self.signals = tuple(signals.values())
        super().__init__()
        for name in ("manoeuvre", "steering.ratio"):
            self.set(name, self.values[name])  # the rules beyond the range
        self._ready = False

    def set(self, name, value):
        value = float(value)
        if name == "manoeuvre" and value not in MANOEUVRES:
            raise BlockError(f"manoeuvre = {value}: must be one of {sorted(MANOEUVRES)} ({MANOEUVRES})")
        if name == "steering.ratio" and abs(value) < MIN_RATIO:
            raise BlockError(f"steering.ratio = {value} rad/m: its magnitude must be at least {MIN_RATIO} "
                             "(the feed-forward divides by it)")
        super().set(name, value)

    # --- the controllers --------------------------------------------------------------------

    def _evaluate(self, t, state, want_outputs=True):
        """Outputs (None unless `want_outputs`: the integrator needs only the rates) and the
        state's rates at time t and state (I_speed, I_brake, I_lateral, rack, rack rate), with
        the current inputs and parameters."""
        v = self.values
        i_speed, i_brake, i_lateral, u, u_dot = state
        manoeuvre = int(v["manoeuvre"])
        mass, radius = v["vehicle.mass"], v["wheel.radius"]
        rates = [0.0, 0.0, 0.0, 0.0, 0.0]

        # Longitudinal: a force demand F (positive drives, negative brakes).
        if manoeuvre == 1 and t >= v["brake.start"]:
            decel = v["brake.decel"]
            if v["speed"] <= v["brake.hold_speed"]:
                correction = 0.0  # stopped: hold the feed-forward, no wind-up
            else:
                error = -decel - v["longitudinal_acc"]  # < 0: decelerating too little
                correction = v["brake.kp"] * (error + i_brake / v["brake.ti"])
                rates[1] = error
            brake = mass * (decel - correction)
            limited = _clamp(brake, 0.0, MAX_DECEL_FORCE * mass)
            if limited != brake and (brake > limited) == (rates[1] < 0.0):
                rates[1] = 0.0  # conditional integration: no wind-up against the limit
            force, drive_share, brake_share = -limited, 0.0, v["brake.front_share"]
        else:
            error = v["target.speed"] - v["speed"]
            demand = v["drive.resistance"] + v["speed.kp"] * (error + i_speed / v["speed.ti"])
            limit = v["speed.max_force"]
            force = _clamp(demand, -limit, limit)
            rates[0] = error if force == demand or (demand > force) != (error > 0.0) else 0.0
            drive_share, brake_share = v["drive.front_share"], v["brake.front_share"]
        out = {}
        if want_outputs:
            drive = max(force, 0.0) * radius
            brake = max(-force, 0.0) * radius
            for w in WHEELS:
                front = w[0] == "f"
                out[f"{w}.drive_torque"] = 0.5 * drive * (drive_share if front else 1.0 - drive_share)
                out[f"{w}.brake_torque"] = 0.5 * brake * (brake_share if front else 1.0 - brake_share)

        # Lateral: the rack.
        limit = min(v["rack.limit"], RACK_HARD_LIMIT)
        if manoeuvre == 3:
            amplitude = _clamp(v["step.rack"], -limit, limit)
            rack, rack_v, rack_a = quintic(t, v["step.start"], v["step.duration"], amplitude)
        else:
            command = 0.0
            if manoeuvre == 2:
                target = v["circle.lateral_acc"]
                error = target - v["lateral_acc"]
                raw = v["circle.kp"] * (error + i_lateral / v["circle.ti"])
                correction = _clamp(raw, -PI_LIMIT, PI_LIMIT)
                speed = max(abs(v["speed"]), MIN_SPEED)
                steer = v["wheelbase"] * (target + correction) / (speed * speed)  # kinematic: δ = L a_y / V²
                wanted = steer / v["steering.ratio"]
                command = _clamp(wanted, -limit, limit)
                # Integrate the error unless a limit (the correction's or the rack's) holds and the
                # error pushes further into it: no wind-up.
                at_pi_limit = correction != raw and (raw > 0.0) == (error > 0.0)
                at_rack_limit = command != wanted and (error * v["steering.ratio"] > 0.0) == (wanted > 0.0)
                rates[2] = 0.0 if at_pi_limit or at_rack_limit else error
            omega = v["steering.filter_freq"]
            rack, rack_v = u, u_dot
            rack_a = omega * omega * (command - u) - 2.0 * omega * u_dot  # critically damped
            rates[3], rates[4] = u_dot, rack_a
        if not want_outputs:
            return None, rates
        out["steering.rack"] = rack
        out["steering.rack_v"] = rack_v
        out["steering.rack_a"] = rack_a
        return out, rates

    # --- the protocol -----------------------------------------------------------------------

    def _check(self):
        v = self.values
        if v["manoeuvre"] not in MANOEUVRES:
            raise BlockError(f"manoeuvre = {v['manoeuvre']}: must be one of {sorted(MANOEUVRES)}")
        if abs(v["steering.ratio"]) < MIN_RATIO:
            raise BlockError(f"steering.ratio = {v['steering.ratio']} rad/m: its magnitude must be at "
                             f"least {MIN_RATIO}")

    def initialize(self, t0=0.0):
        self._check()
        self._time = float(t0)
        self._state = (0.0, 0.0, 0.0, 0.0, 0.0)  # the PI integrals and the rack filter at rest
        self._ready = True

    def step(self, t, h):
        if not self._ready:
            raise BlockError("Driver.step before initialize")
        h = float(h)
        if not (math.isfinite(h) and h > 0.0):
            raise BlockError(f"Driver.step: step size h = {h}: must be finite and > 0")
        self._check()
        n = max(1, math.ceil(h / self.values["solver.max_step"] - 1e-9))
        dt = h / n
        y = self._state
        t0 = float(t)
        for k in range(n):
            tk = t0 + k * dt
            k1 = self._evaluate(tk, y, False)[1]
            k2 = self._evaluate(tk + 0.5 * dt, [a + 0.5 * dt * b for a, b in zip(y, k1)], False)[1]
            k3 = self._evaluate(tk + 0.5 * dt, [a + 0.5 * dt * b for a, b in zip(y, k2)], False)[1]
            k4 = self._evaluate(tk + dt, [a + dt * b for a, b in zip(y, k3)], False)[1]
            y = tuple(a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
            if abs(y[3]) > RACK_HARD_LIMIT:
                # The filter overshot the corners' range: stop the rack there (never expected:
                # the command is clamped inside rack.limit).
                y = y[:3] + (math.copysign(RACK_HARD_LIMIT, y[3]), 0.0)
        if not all(map(math.isfinite, y)):
            raise BlockError(f"Driver.step from t = {t} by {h} s: the state is not finite; it is as "
                             "before the step")
        self._state = y
        self._time = t0 + h

    def outputs(self):
        if not self._ready:
            raise BlockError("Driver.outputs before initialize")
        return self._evaluate(self._time, self._state)[0]

    def state(self):
        if not self._ready:
            return {"ready": False}
        return {"ready": True, "time": self._time, "state": list(self._state)}

    def restore(self, state):
        if not isinstance(state, dict):
            raise BlockError(f"Driver.restore: a state is a dict, not {type(state).__name__}")
        if not state.get("ready"):
            self._ready = False
            return
        try:
            time = float(state["time"])
            values = tuple(float(x) for x in state["state"])
        except (KeyError, TypeError, ValueError):
            raise BlockError("Driver.restore: fields 'time' and 'state' must be numbers") from None
        if len(values) != 5 or not all(map(math.isfinite, values + (time,))):
            raise BlockError("Driver.restore: field 'state' must be 5 finite numbers and 'time' finite")
        self._time, self._state = time, values
        self._ready = True
