"""The tyre block: TMeasy (G. Rill) on a road z(x, y), with the wheel's spin, for one corner.

The corner FMU gives the wheel's motion in world axes; this block returns the **wheel load**
(the force at the wheel centre and the moment about it that the road applies to the wheel, world
axes) and integrates the wheel's spin, which the corner takes as a prescribed input.
The equations follow Rill, "Road Vehicle Dynamics: Fundamentals and Modeling" (CRC Press,
2011), ch. 3, with the definitions of Project Chrono's ChTMeasyTire (Chrono 5.0.0, 05a1a976a65b,
whose HMMWV data set this is, and HEAD 7689fbc); the code is written from the equations.

Frames and contact (world W fixed, Z up)
-----------------------------------------
- C: wheel centre (`wheel.pos`), v_C its velocity (`wheel.vel`), e: unit spin axis
  (`wheel.axis`, to the vehicle's left on both sides), Omega: the wheel's absolute angular
  velocity (`wheel.angvel`, spin included). omega: the spin relative to the wheel carrier,
  positive rolling forward, about e (this block's state, `wheel.spin`). The carrier's angular
  velocity is taken as w_c = Omega - omega e, with omega the spin at the start of the step
  (what the corner was given).
- Road: the tangent plane of z(x, y) under the wheel, normal n = unit(-dz/dx, -dz/dy, 1),
  found in two passes (at the point below C, then at the contact point found from it).
- Contact point Q = C - d n, the foot of the normal from C on that plane; d = (C - P).n is the
  centre's height above the plane (the loaded radius r_S while in contact).
- Deflection delta = r0 - d (r0 the unloaded radius), measured along n whatever the camber
  (the tyre's round cross-section, as Chrono's single-point contact). Off the road: delta <= 0.
- Road heading: x_t = unit(e x n) (forward), y_t = n x x_t (left), kappa = |e x n| (1 with
  no camber). Fx acts along x_t, Fy along y_t, Fz along n, all at Q.

Definitions (name: formula; sign)
---------------------------------
- Vertical force Fz = F_el(delta) + d_z * d(delta)/dt, never below 0, 0 off the road;
  F_el = a1 delta + a2 delta^2 through the stiffnesses c_z(pn), c_z(2pn) of the data (Rill:
  a1 = sqrt(2 c1^2 - c2^2), a2 = (c2^2 - c1^2) / (4 pn)); d(delta)/dt = -v_C.n.
- Static radius r_S = r0 - delta. Dynamic (rolling) radius r_D = lambda r0 + (1 - lambda) r_S,
  lambda linear in the load between its values at pn and 2pn, held above the load where r_D
  would start to grow again with the load (Chrono 5.0's critical load).
- Contact-point velocity v_P = v_C + w_c x (Q - C) (the carrier's point at Q, spin excluded);
  v_x = v_P.x_t, v_y = v_P.y_t.
- Rolling speed v_R = r_D kappa omega; transport velocity v_T = |v_R| + v_N (v_N = 0.01 m/s).
- Longitudinal slip velocity v_sx = v_x - v_R; lateral v_sy = v_y.
- Longitudinal slip s_x = -v_sx / v_T (`tyre.slip_long`): > 0 driving (the tread is faster
  than the ground), < 0 braking, -v_x / v_N for a locked wheel.
- Lateral slip s_y = -v_sy / v_T (`tyre.slip_lat`): > 0 when the contact point slides to the
  right (-y_t), which pushes the tyre to the left (Fy > 0).
- Slip angle alpha = atan2(-v_y, |v_x|) (`tyre.slip_angle`): > 0 when the wheel heading points
  left of the contact point's velocity (a wheel yawed left of its path); so sign(alpha) =
  sign(s_y) = sign(Fy) in the linear range. (It is minus the ISO 8855 slip angle.)
- Load-dependent parameters, at q = min(Fz, pn_max) / pn (Rill's interpolation, extrapolated
  beyond pn and 2pn): dF0, FM, FS quadratic through (0, 0), (pn, X1), (2pn, X2):
  X(q) = q (2 X1 - X2/2 - (X1 - X2/2) q); sM, sS and the trail data linear:
  X(q) = X1 + (X2 - X1)(q - 1). Road friction mu scales FM, FS, sM, sS by mu / mu_0.
- Combined slip s = sqrt(s_x^2 + s_y^2) with direction cos(phi) = s_x / s, sin(phi) = s_y / s;
  the combined curve's parameters X = sqrt((X_x cos phi)^2 + (X_y sin phi)^2) for X in
  dF0, FM, sM, FS, sS; F(s): rational 0 <= s <= sM (slope dF0 at 0, peak FM at sM), two
  parabolas from sM to sS (Chrono's "2 parabolas", cubic if they cannot join), FS beyond sS.
  Steady-state forces F_x = F(s) cos(phi), F_y = F(s) sin(phi): opposite to the slip velocity.
  This is Chrono HEAD's combination. Chrono 5.0 (the version of this data set) used Rill's
  normalised slips s_x / s_hat_x, s_y / s_hat_y instead, which turns the combined force away
  from the sliding direction (s_hat_x = 0.51, s_hat_y = 1.49 for these data at pn); pure-slip
  curves are the same either way.
- Low speed, first-order tyre dynamics (Rill): the tread deflects by x_e, y_e with stiffness
  c_x, c_y and damping d_x, d_y, in series with the sliding contact, whose force is the
  steady-state one for the slip velocity the patch sees: with the slip damping
  k = F(s) / (s v_T) (N.s/m, = dF0 / v_T at small slip, F(s) / |v_s| when sliding),
      c x_e + d dx_e/dt = -k (v_sx + dx_e/dt)   =>   dx_e/dt = -(c x_e + k v_sx) / (d + k),
      Fx = c x_e + d dx_e/dt = k (c x_e - d v_sx) / (d + k),      the same for y.
  In steady state Fx is the TMeasy force F(s) cos(phi). Written with k, nothing divides by a
  vanishing speed: at standstill (k -> infinity) the patch sticks and the tyre is the spring-
  damper c, d; at a given tread deflection the force never depends on the slip velocity more
  steeply than d, so the wheel spin is no stiffer at 0.5 m/s than at standstill (the spin and
  tread form an oscillator of about 12 Hz damped at J / (r^2 d) = 9 ms). In the air k = 0 and
  the tread relaxes freely (d / c = 20 ms).
  A vehicle at rest on a level road has v_s = 0 and x_e = y_e = 0: exactly zero horizontal
  force, and nothing moves. Held on a slope it creeps at F v_N / dF0 (7e-5 m/s at 1 kN).
- Aligning moment Mz = -L n_L(s_y) Fy tanh(v_R / v_on) about n, with the contact length
  L = 2 sqrt(r0 delta) and Rill's normalised pneumatic trail n_L (nL0 at s_y = 0, changing sign
  at sq0, zero from sqe); Fy is the dynamic force. The tanh makes the trail trail (behind the
  contact centre) when rolling backwards too and fades it out at standstill (v_on = 0.25 m/s,
  `[low_speed] rolling_speed` of the data).
- Rolling resistance My = -f_r Fz r_S tanh(v_R / v_on) about y_t (the normal force shifted
  ahead of the contact point by f_r r_S).
- Wheel load: force F = Fx x_t + Fy y_t + Fz n, moment M = (Q - C) x F + Mz n + My y_t.
- Spin: J domega/dt = T_drive - T_brake + e.M, where e.M = -r_S kappa Fx + kappa My + (e.n) Mz
  (a forward Fx slows the wheel). The carrier's angular acceleration about e (the chassis's
  pitch acceleration) is left out: the tyre does not know it.
- Brake: Coulomb friction with limit T_brake >= 0, solved in the implicit step as a set-valued
  torque: if the spin would cross or stay at zero with a brake torque within the limit, the
  wheel stops exactly (omega = 0) and stays stopped while the other torques are below the limit.

Integration: `step` holds the inputs (wheel centre C + v_C tau, axis, angular velocity, torques)
and integrates (omega, x_e, y_e) with linearly implicit trapezoidal sub-steps of at most
`solver.max_step` (second order, A-stable; measured 3e-4 to 7e-4 of the peak force at the 1 ms
default against 20 us in spin-up, braking and cornering transients), the brake solved inside
each sub-step as above. A wheel that locks inside a sub-step is first order there.

Left out (Chrono has them): camber force, bore torque and overturning moment; tyre belt
dynamics; the road's curvature in d(delta)/dt.

Python 3.9 standard library and numpy only (`load_tyre` alone needs tomllib, Python 3.11+):
the block runs inside an FMU, which carries the parsed data as JSON.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .block import Block, BlockError, Signal
from .road import DEFAULTS as ROAD_DEFAULTS
from .road import Road

MAX_SUBSTEPS = 100_000  # per step: bounds the time one call can take
THETA = 0.5  # weight of the Jacobian in the linearly implicit step: 1/2 is second order
INTEGER_SIGNALS = ("road.type", "road.bump.tracks", "road.iso.class", "road.iso.seed", "road.track")


# ---- the data: what a models/tyres/*.toml file holds ----------------------------------------

#: unit spellings a file may use, by dimension, with the factor to SI
FILE_UNITS = {
    "length": {"m": 1.0, "mm": 1e-3},
    "mass": {"kg": 1.0},
    "inertia": {"kg*m^2": 1.0},
    "force": {"N": 1.0},
    "stiffness": {"N/m": 1.0},
    "damping": {"N*s/m": 1.0},
    "velocity": {"m/s": 1.0},
    "dimensionless": {"1": 1.0},
}

#: (section, key, dimension, pair, min, max, why): every number of a tyre file. `pair`: the
#: value is [at pn, at 2 pn]. The limits bound a road vehicle's tyre; the reasons say so.
SCHEMA = (
    ("design", "unloaded_radius", "length", False, 0.1, 2.0, "a road vehicle's tyre radius"),
    ("design", "rim_radius", "length", False, 0.05, 2.0, "a road vehicle's rim radius"),
    ("design", "width", "length", False, 0.02, 2.0, "a road vehicle's tyre width"),
    ("design", "mass", "mass", False, 0.1, 5000.0, "a road vehicle's tyre mass"),
    ("friction", "mu_0", "dimensionless", False, 0.05, 1.5, "a tyre-road friction coefficient"),
    ("load", "pn", "force", False, 10.0, 1e6, "a tyre's nominal load"),
    ("load", "pn_max", "force", False, 10.0, 1e7, "a tyre's largest load"),
    ("vertical", "stiffness", "stiffness", True, 1e3, 1e9, "a tyre's vertical stiffness"),
    ("vertical", "damping", "damping", False, 0.0, 1e7, "a tyre's vertical damping"),
    ("longitudinal", "stiffness", "stiffness", False, 1e3, 1e9, "a tread stiffness"),
    ("longitudinal", "damping", "damping", False, 1.0, 1e7,
     "a tread damping; above 0: the tread dynamics divide by it"),
    ("longitudinal", "dF0", "force", True, 1.0, 1e8, "an initial slope dF/ds"),
    ("longitudinal", "FM", "force", True, 1.0, 1e7, "a peak force"),
    ("longitudinal", "sM", "dimensionless", True, 1e-3, 10.0, "a slip at the peak"),
    ("longitudinal", "FS", "force", True, 1.0, 1e7, "a sliding force"),
    ("longitudinal", "sS", "dimensionless", True, 1e-3, 100.0, "a slip where sliding begins"),
    ("lateral", "stiffness", "stiffness", False, 1e3, 1e9, "a tread stiffness"),
    ("lateral", "damping", "damping", False, 1.0, 1e7,
     "a tread damping; above 0: the tread dynamics divide by it"),
    ("lateral", "dF0", "force", True, 1.0, 1e8, "an initial slope dF/ds"),
    ("lateral", "FM", "force", True, 1.0, 1e7, "a peak force"),
    ("lateral", "sM", "dimensionless", True, 1e-3, 10.0, "a slip at the peak"),
    ("lateral", "FS", "force", True, 1.0, 1e7, "a sliding force"),
    ("lateral", "sS", "dimensionless", True, 1e-3, 100.0, "a slip where sliding begins"),
    ("aligning", "nL0", "dimensionless", True, 0.0, 1.0, "a trail / contact length at zero slip"),
    ("aligning", "sq0", "dimensionless", True, 1e-3, 10.0, "a slip where the trail changes sign"),
    ("aligning", "sqe", "dimensionless", True, 1e-3, 100.0, "a slip where the trail ends"),
    ("rolling", "dynamic_radius_weights", "dimensionless", True, 0.0, 1.0,
     "a weight between r0 and r_S"),
    ("rolling", "resistance", "dimensionless", False, 0.0, 0.5, "a rolling resistance coefficient"),
    ("low_speed", "transport_velocity", "velocity", False, 1e-5, 1.0,
     "a small velocity that keeps the slips finite at standstill"),
    ("low_speed", "rolling_speed", "velocity", False, 1e-3, 10.0,
     "a speed over which rolling resistance and trail turn on"),
    ("wheel", "spin_inertia", "inertia", False, 0.01, 1000.0, "a road wheel's spin inertia"),
)


def _fail(where, key, value, rule):
    raise BlockError(f"{where}: [{key}]: {value!r}: {rule}")


def load_tyre(path):
    """Read and check a tyre file (TOML, Python 3.11+); return the data as a JSON-able dict.

    The dict has one sub-dict per section of SCHEMA with SI numbers (a pair as a 2-list), plus
    "name", "description" and "file". A bad file raises BlockError "file: [section.key]: value:
    rule".
    """
    import tomllib  # only here: the block itself runs on Python 3.9 from the dict

    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise BlockError(f"{path}: cannot read a tyre file: {exc}") from None
    header = raw.get("tyre", {})
    if not isinstance(header, dict) or not isinstance(header.get("name"), str):
        _fail(path, "tyre.name", header.get("name") if isinstance(header, dict) else header,
              "the file needs [tyre] name = \"...\"")
    data = {"name": header["name"], "description": str(header.get("description", "")),
            "file": path.name}
    known = {}
    for section, key, dimension, pair, _, _, _ in SCHEMA:
        known.setdefault(section, set()).add(key)
        entry = raw.get(section, {}).get(key) if isinstance(raw.get(section), dict) else None
        data.setdefault(section, {})[key] = _quantity(entry, dimension, pair, path, f"{section}.{key}")
    for section, table in raw.items():
        if section == "tyre":
            continue
        if section not in known or not isinstance(table, dict):
            _fail(path, section, "...", f"not a section of a tyre file (known: {sorted(known)})")
        for key in table:
            if key not in known[section]:
                _fail(path, f"{section}.{key}", table[key],
                      f"not a key of [{section}] (known: {sorted(known[section])})")
    return check_tyre_data(data, path)


def _quantity(entry, dimension, pair, path, key):
    """The SI value of one `{ value, unit, source }` entry of a file."""
    if entry is None:
        _fail(path, key, None, "missing")
    if not isinstance(entry, dict) or set(entry) != {"value", "unit", "source"}:
        _fail(path, key, entry, "must be { value = ..., unit = \"...\", source = \"...\" } and nothing else")
    if not isinstance(entry["source"], str) or not entry["source"].strip():
        _fail(path, f"{key}.source", entry["source"], "must be a non-empty text")
    units = FILE_UNITS[dimension]
    if entry["unit"] not in units:
        _fail(path, f"{key}.unit", entry["unit"], f"a {dimension} takes one of {sorted(units)}")
    factor = units[entry["unit"]]
    value = entry["value"]
    values = value if pair else [value]
    if (not isinstance(values, list) or len(values) != (2 if pair else 1)
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
        _fail(path, key, value, "must be a list of 2 numbers [at pn, at 2 pn]" if pair
              else "must be a number")
    si = [float(v) * factor for v in values]
    return si if pair else si[0]


def check_tyre_data(data, where="tyre data"):
    """Check the ranges and the couplings of a tyre data dict; return it. BlockError names the
    key, the value and the rule (`where`: the file, or what the dict is)."""
    for section, key, _, pair, low, high, why in SCHEMA:
        try:
            value = data[section][key]
        except (KeyError, TypeError):
            _fail(where, f"{section}.{key}", None, "missing")
        values = value if pair else [value]
        if not isinstance(values, (list, tuple)) or len(values) != (2 if pair else 1):
            _fail(where, f"{section}.{key}", value, "must be a list of 2 numbers" if pair
                  else "must be a number")
        for v in values:
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and low <= v <= high):
                _fail(where, f"{section}.{key}", value, f"must be within [{low}, {high}] SI ({why})")
    design, load, vertical = data["design"], data["load"], data["vertical"]
    if design["rim_radius"] >= design["unloaded_radius"]:
        _fail(where, "design.rim_radius", design["rim_radius"],
              f"must be below unloaded_radius = {design['unloaded_radius']}")
    if load["pn_max"] <= load["pn"]:
        _fail(where, "load.pn_max", load["pn_max"], f"must exceed pn = {load['pn']}")
    for section in ("longitudinal", "lateral"):
        c, d = data[section]["stiffness"], data[section]["damping"]
        if c / d > 1000.0:
            _fail(where, f"{section}.damping", d, f"the tread's time constant damping / stiffness "
                  f"= {d / c:.3g} s must be at least 1 ms (the spin integration resolves it)")
    c1, c2 = vertical["stiffness"]
    if c2 * c2 >= 2.0 * c1 * c1:
        _fail(where, "vertical.stiffness", vertical["stiffness"],
              "the stiffness at 2 pn must stay below sqrt(2) times the one at pn (else the "
              "quadratic vertical force has no positive initial slope)")
    # The interpolated curves must stay sensible at every load the model evaluates them at.
    q_max = load["pn_max"] / load["pn"]
    for i in range(0, 101):
        q = max(q_max * i / 100.0, 1e-3)
        for section in ("longitudinal", "lateral"):
            c = data[section]
            dF0, FM, FS = (interp_quadratic(q, c[k]) for k in ("dF0", "FM", "FS"))
            sM, sS = (interp_linear(q, c[k]) for k in ("sM", "sS"))
            at = f"at Fz = {q * load['pn']:.6g} N (interpolated)"
            for name, x in (("dF0", dF0), ("FM", FM), ("FS", FS), ("sM", sM)):
                if x <= 0.0:
                    _fail(where, f"{section}.{name}", c[name], f"{at} it is {x:.6g}: must stay > 0")
            if sS <= sM:
                _fail(where, f"{section}.sS", c["sS"], f"{at} sS = {sS:.6g} must exceed sM = {sM:.6g}")
            if FS > FM:
                _fail(where, f"{section}.FS", c["FS"], f"{at} FS = {FS:.6g} must not exceed FM = {FM:.6g}")
        a = data["aligning"]
        nL0, sq0 = interp_linear(q, a["nL0"]), interp_linear(q, a["sq0"])
        if nL0 < 0.0 or sq0 <= 0.0:
            _fail(where, "aligning", a, f"at Fz = {q * load['pn']:.6g} N nL0 = {nL0:.6g}, "
                  f"sq0 = {sq0:.6g}: must stay >= 0 and > 0")
    return data


# ---- pure functions: the TMeasy equations ---------------------------------------------------

def interp_linear(q, pair):
    """Rill's linear load interpolation: X1 at q = Fz/pn = 1, X2 at q = 2, extrapolated."""
    x1, x2 = pair
    return x1 + (x2 - x1) * (q - 1.0)


def interp_quadratic(q, pair):
    """Rill's quadratic load interpolation through (0, 0), (1, X1), (2, X2), q = Fz / pn."""
    x1, x2 = pair
    return q * (2.0 * x1 - 0.5 * x2 - (x1 - 0.5 * x2) * q)


def vertical_coefficients(stiffness_pair, pn):
    """(a1, a2) of F_el = a1 delta + a2 delta^2 with slope c1 at F_el = pn and c2 at 2 pn."""
    c1, c2 = stiffness_pair
    return math.sqrt(2.0 * c1 * c1 - c2 * c2), (c2 * c2 - c1 * c1) / (4.0 * pn)


def slip_curve(s, dF0, sM, FM, sS, FS):
    """TMeasy's force F(s) of a slip s >= 0 and its secant F/s (the 'global derivative').

    0..sM: F = dF0 s / (1 + sigma (sigma + dF0 sM / FM - 2)), sigma = s / sM (slope dF0 at 0,
    maximum FM at sM); sM..sS: two parabolas, the first with the rational function's curvature
    at sM, the second flat at sS, joined with a common slope (a cubic if they cannot join);
    beyond sS: FS. As Chrono, dF0 is raised to 2 FM / sM if below, which keeps the rational
    part free of an inflection (not the case for the HMMWV data at any load).
    """
    dF0 = max(dF0, 2.0 * FM / sM)
    if s <= 0.0:
        return 0.0, dF0
    if s < sM:
        sigma = s / sM
        den = 1.0 + sigma * (sigma + dF0 * sM / FM - 2.0)
        return dF0 * s / den, dF0 / den
    if s >= sS:
        return FS, FS / s
    a = (FM / sM) ** 2 / (dF0 * sM)  # -F''(sM) / 2 of the rational part
    s_join = sM + (FM - FS) / (a * (sS - sM))
    if s_join <= sS:
        if s <= s_join:
            f = FM - a * (s - sM) ** 2
        else:
            b = a * (s_join - sM) / (sS - s_join)
            f = FS + b * (sS - s) ** 2
    else:
        u = (s - sM) / (sS - sM)
        f = FM - (FM - FS) * u * u * (3.0 - 2.0 * u)
    return f, f / s


def normalized_trail(sy, nL0, sq0, sqe):
    """Rill's pneumatic trail / contact length n_L(s_y): nL0 at 0, 0 at sq0 (then negative),
    back to 0 from sqe on; a blend of a linear and a cubic fall, weighted by sq0 / sqe."""
    a = abs(sy)
    sqe = max(sqe, sq0)
    if a >= sqe:
        return 0.0
    w = sq0 / sqe
    if a <= sq0:
        u = a / sq0
        return nL0 * ((1.0 - w) * (1.0 - u) + w * (1.0 - (3.0 - 2.0 * u) * u * u))
    u = (sqe - a) / (sqe - sq0)
    return -nL0 * (1.0 - w) * (a - sq0) / sq0 * u * u


def curve_parameters(data, Fz, mu_scale=1.0):
    """The load-dependent curve parameters at the load Fz (> 0): a dict of (x, y) pairs for
    dF0, FM, sM, FS, sS and the trail's nL0, sq0, sqe. Fz is clamped to pn_max (as Chrono:
    the data do not reach beyond); mu_scale = mu / mu_0 scales FM, FS, sM, sS."""
    q = min(Fz, data["load"]["pn_max"]) / data["load"]["pn"]
    lon, lat, al = data["longitudinal"], data["lateral"], data["aligning"]
    m = mu_scale
    return {
        "dF0": (interp_quadratic(q, lon["dF0"]), interp_quadratic(q, lat["dF0"])),
        "FM": (m * interp_quadratic(q, lon["FM"]), m * interp_quadratic(q, lat["FM"])),
        "FS": (m * interp_quadratic(q, lon["FS"]), m * interp_quadratic(q, lat["FS"])),
        "sM": (m * interp_linear(q, lon["sM"]), m * interp_linear(q, lat["sM"])),
        "sS": (m * interp_linear(q, lon["sS"]), m * interp_linear(q, lat["sS"])),
        "nL0": interp_linear(q, al["nL0"]),
        "sq0": interp_linear(q, al["sq0"]),
        "sqe": interp_linear(q, al["sqe"]),
    }


def combined_forces(sx, sy, p):
    """Steady-state (Fx, Fy, F/s) of the slips (s_x, s_y) with curve parameters p.

    The combined curve is TMeasy's: its parameters are the ellipse sqrt((X_x cos phi)^2 +
    (X_y sin phi)^2) of the pure-slip ones at the slip direction phi; the force lies along the
    slip, i.e. opposite to the slip velocity. F/s (the slip damping times v_T) is returned for
    the tread dynamics; at s = 0 it is the initial slope at 45 degrees, as Chrono.
    """
    s = math.hypot(sx, sy)
    if s > 0.0:
        c, n = sx / s, sy / s
    else:
        c = n = math.sqrt(0.5)

    def ellipse(pair):
        return math.hypot(pair[0] * c, pair[1] * n)

    f, f_over_s = slip_curve(s, ellipse(p["dF0"]), ellipse(p["sM"]), ellipse(p["FM"]),
                             ellipse(p["sS"]), ellipse(p["FS"]))
    if s == 0.0:
        return 0.0, 0.0, f_over_s
    return f * c, f * n, f_over_s


def steady_state_forces(sx, sy, Fz, data, mu=None):
    """(Fx, Fy) of TMeasy in steady state at slips (s_x, s_y) and load Fz (no tread dynamics)."""
    if Fz <= 0.0:
        return 0.0, 0.0
    mu_0 = data["friction"]["mu_0"]
    fx, fy, _ = combined_forces(sx, sy, curve_parameters(data, Fz, (mu if mu is not None else mu_0) / mu_0))
    return fx, fy


def rolling_radius_weight(F_el, data):
    """lambda of r_D = lambda r0 + (1 - lambda) r_S at the elastic load F_el.

    Linear in the load (Rill), held at its value at the load F_crit where (1 - lambda) F_el,
    and so r0 - r_D, peaks: beyond it r_D would grow with the load (Chrono 5.0's m_fz_rdynco_crit,
    exact for a linear vertical stiffness)."""
    pn = data["load"]["pn"]
    l1, l2 = data["rolling"]["dynamic_radius_weights"]
    if l2 > l1:
        F_el = min(F_el, pn * (l2 - 2.0 * l1 + 1.0) / (2.0 * (l2 - l1)))
    return min(max(interp_linear(F_el / pn, (l1, l2)), 0.0), 1.0)


# ---- small vector helpers (3-tuples: cheaper than numpy at this size) ------------------------

def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _add(a, b, s=1.0):
    """a + s b"""
    return (a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2])


def _scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


def _norm(a):
    return math.sqrt(_dot(a, a))


def contact_geometry(road, centre):
    """(n, Q, d, z_below) of a wheel centre over the road.

    n: the road's unit normal, Q: the foot of the normal from the centre on the road's tangent
    plane, d: the centre's height above that plane along n, z_below: the road height straight
    below the centre. Two passes: the plane under the centre gives a first Q; the plane under
    that Q gives the result (on a slope the contact point is not below the centre).
    """
    x, y = float(centre[0]), float(centre[1])
    z_below, zx, zy = road.height_and_slope(x, y)
    z = z_below
    for second in (False, True):
        n = _scale((-zx, -zy, 1.0), 1.0 / math.sqrt(zx * zx + zy * zy + 1.0))
        d = _dot((centre[0] - x, centre[1] - y, centre[2] - z), n)
        q = _add(centre, n, -d)
        if second or (q[0] == x and q[1] == y):
            break  # done, or a level plane: the second pass would ask the same point
        x, y = q[0], q[1]
        z, zx, zy = road.height_and_slope(x, y)
    return n, q, d, z_below


# ---- the block -------------------------------------------------------------------------------

#: The fixed signals that carry a number of the data: signal -> (section, key, index in a pair).
DATA_SIGNALS = {
    "tyre.radius": ("design", "unloaded_radius", None),
    "tyre.rim_radius": ("design", "rim_radius", None),
    "tyre.load.nominal": ("load", "pn", None),
    "tyre.load.max": ("load", "pn_max", None),
    "tyre.vertical.stiffness": ("vertical", "stiffness", 0),
    "tyre.vertical.stiffness_2pn": ("vertical", "stiffness", 1),
    "tyre.vertical.damping": ("vertical", "damping", None),
    "tyre.longitudinal.stiffness": ("longitudinal", "stiffness", None),
    "tyre.longitudinal.damping": ("longitudinal", "damping", None),
    "tyre.lateral.stiffness": ("lateral", "stiffness", None),
    "tyre.lateral.damping": ("lateral", "damping", None),
    "tyre.rolling_resistance": ("rolling", "resistance", None),
    "tyre.transport_velocity": ("low_speed", "transport_velocity", None),
}


def _with_fixed_values(data, values):
    """The data with the numbers the fixed signals hold put in, checked; a refusal names the
    signal besides the data key."""
    d = {k: (dict(s) if isinstance(s, dict) else s) for k, s in data.items()}
    for name, (section, key, i) in DATA_SIGNALS.items():
        if i is None:
            d[section][key] = values[name]
        else:
            pair = list(d[section][key])
            pair[i] = values[name]
            d[section][key] = pair
    try:
        return check_tyre_data(d, "tyre parameters")
    except BlockError as exc:
        message = str(exc)
        for section, key in {(s, k) for s, k, _ in DATA_SIGNALS.values()}:
            names = [n for n, (s, k, _) in DATA_SIGNALS.items() if (s, k) == (section, key)]
            message = message.replace(f"[{section}.{key}]", f"[{section}.{key}] (signal {', '.join(names)})")
        raise BlockError(message) from None


class _Params:
    """The fixed numbers of a run, from the block's fixed signals and the data (initialize)."""

    def __init__(self, values, data):
        self.data = d = _with_fixed_values(data, values)
        self.r0 = d["design"]["unloaded_radius"]
        self.rim = d["design"]["rim_radius"]
        self.pn = d["load"]["pn"]
        self.a1, self.a2 = vertical_coefficients(d["vertical"]["stiffness"], self.pn)
        self.dz = d["vertical"]["damping"]
        self.cx, self.dx = d["longitudinal"]["stiffness"], d["longitudinal"]["damping"]
        self.cy, self.dy = d["lateral"]["stiffness"], d["lateral"]["damping"]
        self.fr = d["rolling"]["resistance"]
        self.vN = d["low_speed"]["transport_velocity"]
        self.rolling_speed = d["low_speed"]["rolling_speed"]
        self.mu_0 = d["friction"]["mu_0"]
        self.max_step = values["solver.max_step"]
        self.initial_spin = values["initial.spin"]


class _Contact:
    """What the tyre sees at one instant, independent of the state (omega, x_e, y_e)."""

    __slots__ = ("centre", "n", "q", "deflection", "z_below", "x_t", "y_t", "kappa", "en",
                 "r_s", "F_el", "Fz", "vx", "vy", "r_dyn", "rho", "length", "curves")


#: a unit vector's components from another model carry its rounding: |e_i| may pass 1 by an ulp
AXIS_LIMIT = 1.001


def _signals(data):
    """The block's signals; starts from the data (a fresh block is a wheel at rest at load pn)."""
    d = data
    r0, pn = d["design"]["unloaded_radius"], d["load"]["pn"]
    a1, a2 = vertical_coefficients(d["vertical"]["stiffness"], pn)
    static = (-a1 + math.sqrt(a1 * a1 + 4.0 * a2 * pn)) / (2.0 * a2) if a2 else pn / a1
    S = Signal
    pos = "within +-1e5 m of the world origin: beyond, a double resolves the contact to worse than 1e-11 m"
    vel = "+-100 m/s: beyond any road vehicle (the HMMWV's top speed is about 31 m/s)"
    axis = "a unit vector's component; the three must form a unit vector (within 1e-3)"
    angvel = "+-500 rad/s: a 0.47 m wheel at 100 m/s spins at 213 rad/s"
    signals = [
        S("wheel.pos.x", "m", f"wheel centre, world X; {pos}", "input", 0.0, -1e5, 1e5),
        S("wheel.pos.y", "m", f"wheel centre, world Y; {pos}", "input", 0.0, -1e5, 1e5),
        S("wheel.pos.z", "m", f"wheel centre, world Z (start: at rest under load pn on a road at 0); {pos}",
          "input", r0 - static, -1e5, 1e5),
        S("wheel.vel.x", "m/s", f"wheel-centre velocity, world X; {vel}", "input", 0.0, -100.0, 100.0),
        S("wheel.vel.y", "m/s", f"wheel-centre velocity, world Y; {vel}", "input", 0.0, -100.0, 100.0),
        S("wheel.vel.z", "m/s", f"wheel-centre velocity, world Z; {vel}", "input", 0.0, -100.0, 100.0),
        S("wheel.axis.x", "1", f"unit spin axis (to the vehicle's left on both sides), world X; {axis}",
          "input", 0.0, -AXIS_LIMIT, AXIS_LIMIT),
        S("wheel.axis.y", "1", f"unit spin axis, world Y; {axis}", "input", 1.0, -AXIS_LIMIT, AXIS_LIMIT),
        S("wheel.axis.z", "1", f"unit spin axis, world Z; {axis}", "input", 0.0, -AXIS_LIMIT, AXIS_LIMIT),
        S("wheel.angvel.x", "rad/s", "absolute angular velocity of the wheel, spin included: the "
          "corner's, computed with this block's wheel.spin (the tyre takes the carrier's as "
          "angvel - wheel.spin * axis, so an angvel held while the spin changes reads as a "
          f"carrier turning the other way), world X; {angvel}", "input", 0.0, -500.0, 500.0),
        S("wheel.angvel.y", "rad/s", f"absolute angular velocity of the wheel, world Y; {angvel}",
          "input", 0.0, -500.0, 500.0),
        S("wheel.angvel.z", "rad/s", f"absolute angular velocity of the wheel, world Z; {angvel}",
          "input", 0.0, -500.0, 500.0),
        S("drive.torque", "N.m", "driveline torque on the wheel about the spin axis, positive drives "
          "forward; +-20000 N.m: beyond the HMMWV's driveline", "input", 0.0, -20000.0, 20000.0),
        S("brake.torque", "N.m", "brake torque limit (a magnitude, opposes the spin, holds a stopped "
          "wheel up to it); 0 to 20000 N.m: beyond the HMMWV's brakes", "input", 0.0, 0.0, 20000.0),
        # tunable parameters
        S("tyre.friction", "1", "road friction coefficient mu; the curves scale by mu / mu_0 (data: "
          f"mu_0 = {d['friction']['mu_0']}); 0.05 (wet ice) to 1.5 (beyond any road)", "parameter",
          d["friction"]["mu_0"], 0.05, 1.5),
        S("tyre.vertical.stiffness_scale", "1", "factor on the vertical stiffness; 0.1 to 10: a "
          "tyre from flat to solid", "parameter", 1.0, 0.1, 10.0),
        S("tyre.vertical.damping_scale", "1", "factor on the vertical damping; 0 to 10 (10x is "
          "beyond critical for the wheel mass)", "parameter", 1.0, 0.0, 10.0),
        S("wheel.inertia", "kg.m2", "the wheel's spin inertia J (spindle + wheel + tyre; must "
          "equal the corner's); 0.1 to 100 kg.m2: a road wheel", "parameter",
          d["wheel"]["spin_inertia"], 0.1, 100.0),
        # fixed parameters
        S("initial.spin", "rad/s", f"spin at initialization; {angvel}", "fixed", 0.0, -500.0, 500.0),
        S("solver.max_step", "s", "longest internal step of the spin and tread integration; "
          "1e-5 to 0.01 s (the tread-spin dynamics have time constants near 10 ms)", "fixed",
          1e-3, 1e-5, 0.01),
        S("tyre.radius", "m", "unloaded radius r0; 0.1 to 2 m: a road vehicle's tyre", "fixed",
          r0, 0.1, 2.0),
        S("tyre.rim_radius", "m", "rim radius: the deflection may not reach r0 - rim radius; 0.05 "
          "to 2 m", "fixed", d["design"]["rim_radius"], 0.05, 2.0),
        S("tyre.load.nominal", "N", "nominal load pn of the curve data; 10 N to 1 MN", "fixed",
          pn, 10.0, 1e6),
        S("tyre.load.max", "N", "largest load the curves are evaluated at (pn_max); 10 N to 10 MN",
          "fixed", d["load"]["pn_max"], 10.0, 1e7),
        S("tyre.vertical.stiffness", "N/m", "vertical stiffness at load pn; 1e3 to 1e9 N/m",
          "fixed", d["vertical"]["stiffness"][0], 1e3, 1e9),
        S("tyre.vertical.stiffness_2pn", "N/m", "vertical stiffness at load 2 pn (below sqrt(2) "
          "times the one at pn); 1e3 to 1e9 N/m", "fixed", d["vertical"]["stiffness"][1], 1e3, 1e9),
        S("tyre.vertical.damping", "N.s/m", "vertical damping; 0 to 1e7 N.s/m", "fixed",
          d["vertical"]["damping"], 0.0, 1e7),
        S("tyre.longitudinal.stiffness", "N/m", "tread stiffness c_x of the first-order tyre "
          "dynamics; 1e3 to 1e9 N/m", "fixed", d["longitudinal"]["stiffness"], 1e3, 1e9),
        S("tyre.longitudinal.damping", "N.s/m", "tread damping d_x; 1 to 1e7 N.s/m (above 0: the "
          "tread dynamics divide by it)", "fixed", d["longitudinal"]["damping"], 1.0, 1e7),
        S("tyre.lateral.stiffness", "N/m", "tread stiffness c_y; 1e3 to 1e9 N/m", "fixed",
          d["lateral"]["stiffness"], 1e3, 1e9),
        S("tyre.lateral.damping", "N.s/m", "tread damping d_y; 1 to 1e7 N.s/m", "fixed",
          d["lateral"]["damping"], 1.0, 1e7),
        S("tyre.rolling_resistance", "1", "rolling resistance coefficient f_r; 0 to 0.5 (a tyre "
          "in deep sand)", "fixed", d["rolling"]["resistance"], 0.0, 0.5),
        S("tyre.transport_velocity", "m/s", "v_N added to r_D |omega| in the slips' denominator; "
          "1e-5 to 1 m/s", "fixed", d["low_speed"]["transport_velocity"], 1e-5, 1.0),
        # the road (fixed)
        S("road.type", "1", "road: 0 flat, 1 cosine bump, 2 ISO 8608 random road", "fixed",
          ROAD_DEFAULTS["road.type"], 0.0, 2.0),
        S("road.bump.height", "m", "bump height h (negative: a dip); +-0.5 m: the tyre's "
          "sidewall is 0.26 m", "fixed", ROAD_DEFAULTS["road.bump.height"], -0.5, 0.5),
        S("road.bump.length", "m", "bump length L along world X; 0.05 to 100 m", "fixed",
          ROAD_DEFAULTS["road.bump.length"], 0.05, 100.0),
        S("road.bump.start", "m", "world X where the bump starts; within +-1e5 m", "fixed",
          ROAD_DEFAULTS["road.bump.start"], -1e5, 1e5),
        S("road.bump.tracks", "1", "tracks with the bump: 1 left, 2 both, 3 right", "fixed",
          ROAD_DEFAULTS["road.bump.tracks"], 1.0, 3.0),
        S("road.iso.class", "1", "ISO 8608 class 1..8 (A..H)", "fixed",
          ROAD_DEFAULTS["road.iso.class"], 1.0, 8.0),
        S("road.iso.seed", "1", "seed of the random road (an integer; the tracks derive their "
          "own from it)", "fixed", ROAD_DEFAULTS["road.iso.seed"], 0.0, 2147483647.0),
        S("road.iso.start", "m", "world X where the random road starts (flat before, 5 m fade-in); "
          "within +-1e5 m", "fixed", ROAD_DEFAULTS["road.iso.start"], -1e5, 1e5),
        S("road.iso.length", "m", "length of the random road (flat after, 5 m fade-out); 10 m to "
          "1e5 m", "fixed", ROAD_DEFAULTS["road.iso.length"], 10.0, 1e5),
        S("road.track", "1", "the track this tyre runs on: +1 left, -1 right", "fixed",
          ROAD_DEFAULTS["road.track"], -1.0, 1.0),
    ]
    outputs = [
        ("wheel_load.force.x", "N", "force of the road on the wheel, at the wheel centre, world X"),
        ("wheel_load.force.y", "N", "force of the road on the wheel, world Y"),
        ("wheel_load.force.z", "N", "force of the road on the wheel, world Z"),
        ("wheel_load.moment.x", "N.m", "moment of the road on the wheel about the wheel centre, world X"),
        ("wheel_load.moment.y", "N.m", "moment of the road on the wheel about the wheel centre, world Y"),
        ("wheel_load.moment.z", "N.m", "moment of the road on the wheel about the wheel centre, world Z"),
        ("wheel.spin", "rad/s", "spin relative to the wheel carrier, positive rolling forward, about wheel.axis"),
        ("wheel.spin_acc", "rad/s2", "its rate at the current state and inputs"),
        ("tyre.Fx", "N", "longitudinal force along x_t = unit(e x n), at the contact point"),
        ("tyre.Fy", "N", "lateral force along y_t = n x x_t"),
        ("tyre.Fz", "N", "normal force along the road normal n (>= 0)"),
        ("tyre.Mz", "N.m", "aligning moment about n"),
        ("tyre.My", "N.m", "rolling resistance moment about y_t"),
        ("tyre.slip_long", "1", "longitudinal slip s_x = -(v_x - r_D omega) / (r_D |omega| + v_N)"),
        ("tyre.slip_lat", "1", "lateral slip s_y = -v_y / (r_D |omega| + v_N)"),
        ("tyre.slip_angle", "rad", "atan2(-v_y, |v_x|): positive for a wheel yawed left of its path"),
        ("tyre.deflection", "m", "r0 - height of the wheel centre above the road plane (negative: off the road)"),
        ("tyre.rolling_radius", "m", "dynamic rolling radius r_D"),
        ("tyre.contact.x", "m", "contact point, world X"),
        ("tyre.contact.y", "m", "contact point, world Y"),
        ("tyre.contact.z", "m", "contact point, world Z"),
        ("road.z", "m", "road height straight below the wheel centre"),
    ]
    signals += [S(name, unit, text, "output") for name, unit, text in outputs]
    return tuple(signals)


class Tyre(Block):
    """TMeasy tyre and wheel spin of one corner (see the module docstring for every definition).

    `data`: the dict of `load_tyre` (or its JSON round trip): checked again here.
    """

    def __init__(self, data):
        self.data = check_tyre_data(data)
        self.signals = _signals(self.data)
        super().__init__()
        self._p = None  # the run's fixed numbers and road, from the fixed signals (_prepare)
        self._road = None
        self._prepared_from = None
        self._initialized = False
        self.time = 0.0
        self.spin = 0.0
        self.xe = 0.0  # tread deflections (m), longitudinal and lateral
        self.ye = 0.0

    # -- Block protocol ------------------------------------------------------------------

    def set(self, name, value):
        # The road's choices are Reals holding integers: refuse anything else when it is set.
        if name in INTEGER_SIGNALS:
            v = float(value)
            if not (math.isfinite(v) and v == int(v)) or (name == "road.track" and v not in (-1.0, 1.0)):
                raise BlockError(f"{name} = {value!r}: must be " +
                                 ("+1 or -1" if name == "road.track" else "an integer"))
        super().set(name, value)

    def initialize(self, t0=0.0):
        self._prepare()
        self._initialized = True
        self.time = float(t0)
        self.spin = self._p.initial_spin
        self.xe = self.ye = 0.0

    def step(self, t, h):
        if not self._initialized:
            raise BlockError("step: the tyre is not initialized")
        if not (math.isfinite(t) and math.isfinite(h) and h > 0.0):
            raise BlockError(f"step(t = {t!r}, h = {h!r}): needs a finite t and a step h > 0")
        p = self._p
        n = max(1, math.ceil(h / p.max_step - 1e-9))
        if n > MAX_SUBSTEPS:
            raise BlockError(f"step h = {h} s needs {n} internal steps of solver.max_step = "
                             f"{p.max_step} s (at most {MAX_SUBSTEPS}): take a shorter step or "
                             "a larger solver.max_step")
        held = self._held()
        hs = h / n
        y = (self.spin, self.xe, self.ye)
        for k in range(1, n + 1):
            c = self._contact(held, (k - 0.5) * hs)  # mid-step: second order in the inputs' motion
            if c.deflection > p.r0 - p.rim:
                raise BlockError(f"step at t = {t + k * hs:.9g} s: tyre.deflection = "
                                 f"{c.deflection:.6g} m reaches the rim (at most tyre.radius - "
                                 f"tyre.rim_radius = {p.r0 - p.rim:.6g} m)")
            y = self._substep(c, y, hs, held)
            if not all(math.isfinite(v) for v in y):
                raise BlockError(f"step at t = {t + k * hs:.9g} s: the spin integration diverged "
                                 f"(spin {y[0]!r} rad/s)")
        # Commit only now: a BlockError above leaves the state as it was.
        self.spin, self.xe, self.ye = y
        self.time = t + h

    def outputs(self):
        self._ensure_prepared()
        held = self._held()
        c = self._contact(held, 0.0)
        y = (self.spin, self.xe, self.ye)
        r = self._rates(c, y, held)
        force, moment = self._wheel_load(c, r)
        # Spin acceleration with the brake as Coulomb friction: a stopped wheel stays stopped
        # while the other torques are within the brake's limit.
        free = held["drive"] + r["Me"]
        brake = held["brake"]
        if self.spin == 0.0 and abs(free) <= brake:
            acc = 0.0
        else:
            sign = math.copysign(1.0, self.spin) if self.spin != 0.0 else math.copysign(1.0, free)
            acc = (free - brake * sign) / held["J"]
        out = {
            "wheel.spin": self.spin, "wheel.spin_acc": acc,
            "tyre.Fx": r["Fx"], "tyre.Fy": r["Fy"], "tyre.Fz": c.Fz, "tyre.Mz": r["Mz"],
            "tyre.My": r["My"], "tyre.slip_long": r["sx"], "tyre.slip_lat": r["sy"],
            "tyre.slip_angle": math.atan2(-c.vy, abs(c.vx)), "tyre.deflection": c.deflection,
            "tyre.rolling_radius": c.r_dyn, "road.z": c.z_below,
        }
        for i, axis in enumerate("xyz"):
            out[f"wheel_load.force.{axis}"] = force[i]
            out[f"wheel_load.moment.{axis}"] = moment[i]
            out[f"tyre.contact.{axis}"] = c.q[i]
        return out

    def state(self):
        return {"time": self.time, "spin": self.spin, "xe": self.xe, "ye": self.ye}

    def restore(self, state):
        try:
            values = {k: float(state[k]) for k in ("time", "spin", "xe", "ye")}
        except (KeyError, TypeError, ValueError) as exc:
            raise BlockError(f"restore: not a tyre state ({exc!r}): needs time, spin, xe, ye") from None
        for k, v in values.items():
            if not math.isfinite(v):
                raise BlockError(f"restore: {k} = {v!r}: must be finite")
        if not self._initialized:  # a state is complete: a fresh block can step from it
            self._prepare()
            self._initialized = True
        self.time, self.spin, self.xe, self.ye = (values[k] for k in ("time", "spin", "xe", "ye"))

    # -- statics, for the vehicle's equilibrium ----------------------------------------------

    def vertical_force(self, deflection):
        """Elastic normal force (N) at a deflection (m), with the stiffness scale; 0 below 0."""
        self._ensure_prepared()
        return self._elastic(self._p, deflection)

    def static_wheel_load(self, pos, axis):
        """(force, moment) on the wheel at rest with its centre at `pos` and spin axis `axis`
        (world), as numpy 3-vectors: the elastic normal force along the road normal, no slip,
        no tread deflection; the moment about the centre is zero (the force passes through it).
        The axis is only checked (unit, not tipped over): the load does not depend on it. On a
        slope the vehicle's equilibrium also needs the tread forces, which this does not give."""
        self._ensure_prepared()
        e = tuple(float(x) for x in axis)
        if abs(_norm(e) - 1.0) > 1e-3:
            raise BlockError(f"static_wheel_load: axis = {e}: must be a unit vector (within 1e-3)")
        n, q, d, _ = contact_geometry(self._road, tuple(float(x) for x in pos))
        if _norm(_cross(e, n)) < 0.5:
            raise BlockError(f"static_wheel_load: axis = {e}: tipped more than 60 deg from the road plane")
        Fz = self._elastic(self._p, self._p.r0 - d)
        return np.array(_scale(n, Fz)), np.zeros(3)

    # -- internals -----------------------------------------------------------------------------

    def _ensure_prepared(self):
        """Before initialize, the helpers and outputs follow the fixed signals as they are set;
        from initialize on, the run keeps the numbers it was initialized with."""
        if self._initialized:
            return
        key = tuple(self.values[s.name] for s in self.signals if s.kind == "fixed")
        if key != self._prepared_from:
            self._prepare()
            self._prepared_from = key

    def _prepare(self):
        """Build the run's fixed numbers and the road from the signals (BlockError if bad)."""
        p = _Params(self.values, self.data)
        try:
            road = Road(self.values)
        except ValueError as exc:
            raise BlockError(str(exc)) from None
        self._p, self._road = p, road

    def _held(self):
        """The inputs held over a step (and the tunables), checked for their couplings."""
        v = self.values
        e = (v["wheel.axis.x"], v["wheel.axis.y"], v["wheel.axis.z"])
        norm = _norm(e)
        if abs(norm - 1.0) > 1e-3:
            raise BlockError(f"wheel.axis = {e}: |axis| = {norm:.6g}: must be a unit vector (within 1e-3)")
        e = _scale(e, 1.0 / norm)
        angvel = (v["wheel.angvel.x"], v["wheel.angvel.y"], v["wheel.angvel.z"])
        return {
            "pos": (v["wheel.pos.x"], v["wheel.pos.y"], v["wheel.pos.z"]),
            "vel": (v["wheel.vel.x"], v["wheel.vel.y"], v["wheel.vel.z"]),
            "e": e,
            # The carrier's angular velocity: the wheel's without the spin the corner was given.
            "w_c": _add(angvel, e, -self.spin),
            "drive": v["drive.torque"], "brake": v["brake.torque"],
            "J": v["wheel.inertia"], "mu_scale": v["tyre.friction"] / self._p.mu_0,
            "k_scale": v["tyre.vertical.stiffness_scale"], "d_scale": v["tyre.vertical.damping_scale"],
        }

    def _elastic(self, p, deflection, k_scale=None):
        if deflection <= 0.0:
            return 0.0
        if k_scale is None:
            k_scale = self.values["tyre.vertical.stiffness_scale"]
        return k_scale * (p.a1 + p.a2 * deflection) * deflection

    def _contact(self, held, tau):
        """The contact at time tau into the step (wheel centre at pos + vel tau)."""
        p = self._p
        c = _Contact()
        c.centre = _add(held["pos"], held["vel"], tau)
        c.n, c.q, d, c.z_below = contact_geometry(self._road, c.centre)
        e, n = held["e"], c.n
        c.deflection = p.r0 - d
        c.r_s = d
        heading = _cross(e, n)
        c.kappa = _norm(heading)
        if c.kappa < 0.5:
            raise BlockError(f"wheel.axis = {e}: the wheel is tipped {math.degrees(math.acos(c.kappa)):.1f} "
                             "deg out of the road's normal plane (at most 60 deg)")
        c.x_t = _scale(heading, 1.0 / c.kappa)
        c.y_t = _cross(n, c.x_t)
        c.en = _dot(e, n)
        if c.deflection > 0.0:
            c.F_el = self._elastic(p, c.deflection, held["k_scale"])
            c.Fz = max(0.0, c.F_el - held["d_scale"] * p.dz * _dot(held["vel"], n))
        else:
            c.F_el = c.Fz = 0.0
        v_p = _add(held["vel"], _cross(held["w_c"], _add(c.q, c.centre, -1.0)))
        c.vx, c.vy = _dot(v_p, c.x_t), _dot(v_p, c.y_t)
        lam = rolling_radius_weight(c.F_el, p.data)
        r_static = p.r0 - max(c.deflection, 0.0)
        c.r_dyn = lam * p.r0 + (1.0 - lam) * r_static
        c.rho = c.r_dyn * c.kappa
        c.length = 2.0 * math.sqrt(p.r0 * c.deflection) if c.deflection > 0.0 else 0.0
        c.curves = curve_parameters(p.data, c.Fz, held["mu_scale"]) if c.Fz > 0.0 else None
        return c

    def _rates(self, c, y, held):
        """Rates of (omega, x_e, y_e) without the brake, the forces, and the partial
        derivatives of the rates by x_e and y_e (exact: the rates are linear in them)."""
        p = self._p
        omega, xe, ye = y
        v_r = c.rho * omega  # rolling speed
        v_t = abs(v_r) + p.vN  # transport velocity
        vsx, vsy = c.vx - v_r, c.vy
        sx, sy = -vsx / v_t, -vsy / v_t
        if c.curves is not None:
            k = combined_forces(sx, sy, c.curves)[2] / v_t  # slip damping, N.s/m
            trail = normalized_trail(sy, c.curves["nL0"], c.curves["sq0"], c.curves["sqe"])
        else:
            k, trail = 0.0, 0.0
        gx, gy = 1.0 / (p.dx + k), 1.0 / (p.dy + k)
        xe_dot = -(p.cx * xe + k * vsx) * gx
        ye_dot = -(p.cy * ye + k * vsy) * gy
        fx = k * (p.cx * xe - p.dx * vsx) * gx
        fy = k * (p.cy * ye - p.dy * vsy) * gy
        on = math.tanh(v_r / p.rolling_speed)  # rolling direction, faded out at standstill
        my = -p.fr * c.Fz * c.r_s * on
        lever_z = -c.length * trail * on  # Mz = lever_z * Fy
        mz = lever_z * fy
        me = -c.r_s * c.kappa * fx + c.kappa * my + c.en * mz  # e . (moment about the centre)
        J = held["J"]
        return {
            "f": ((held["drive"] + me) / J, xe_dot, ye_dot),
            "Fx": fx, "Fy": fy, "Mz": mz, "My": my, "Me": me, "sx": sx, "sy": sy,
            # d(omega_dot)/dx_e, d(x_e_dot)/dx_e, d(omega_dot)/dy_e, d(y_e_dot)/dy_e
            "d_xe": (-c.r_s * c.kappa * k * p.cx * gx / J, -p.cx * gx),
            "d_ye": (c.en * lever_z * k * p.cy * gy / J, -p.cy * gy),
        }

    def _substep(self, c, y, h, held):
        """One linearly implicit trapezoidal step of (omega, x_e, y_e), the brake solved in it.

        (I - h/2 A) dy = h f, with f and the Jacobian A at the sub-step's middle (c): second
        order, A-stable (the modes are not stiff for the data: |lambda| h < 0.3 at h = 1 ms).
        A's omega column is a difference quotient, its x_e and y_e columns exact; A has the
        arrow shape [[a, b, c], [d, e, 0], [g, 0, i]] (x_e and y_e couple only through omega),
        so the system is solved by elimination.
        """
        r = self._rates(c, y, held)
        f = r["f"]
        h_j = THETA * h  # the Jacobian's weight
        eps = 1e-6 * max(1.0, abs(y[0]))
        f_eps = self._rates(c, (y[0] + eps, y[1], y[2]), held)["f"]
        a_w = [(fe - f0) / eps for fe, f0 in zip(f_eps, f)]
        b0 = 1.0 - h_j * a_w[0]
        c1, c2 = -h_j * r["d_xe"][0], -h_j * r["d_ye"][0]
        d1, d2 = -h_j * a_w[1], -h_j * a_w[2]
        b1, b2 = 1.0 - h_j * r["d_xe"][1], 1.0 - h_j * r["d_ye"][1]
        schur = b0 - c1 * d1 / b1 - c2 * d2 / b2
        if not schur > 0.0:
            raise BlockError(f"the implicit spin step failed (pivot {schur!r}); take a smaller solver.max_step")

        def solve(r0, r1, r2):
            z0 = (r0 - c1 * r1 / b1 - c2 * r2 / b2) / schur
            return z0, (r1 - d1 * z0) / b1, (r2 - d2 * z0) / b2

        dy = solve(h * f[0], h * f[1], h * f[2])
        brake = held["brake"]
        if brake > 0.0:
            # The brake torque u (|u| <= brake) enters the omega row only: it moves the new
            # state by g u, g the solution for a unit torque.
            g = solve(h / held["J"], 0.0, 0.0)
            w_free = y[0] + dy[0]
            if abs(w_free) <= g[0] * brake:
                # It can stop the wheel: omega ends at exactly 0, and the tread rows follow
                # from that omega change (no rounding of u leaks into them).
                d0 = -y[0]
                return 0.0, y[1] + (h * f[1] - d1 * d0) / b1, y[2] + (h * f[2] - d2 * d0) / b2
            u = -math.copysign(brake, w_free)
            dy = (dy[0] + g[0] * u, dy[1] + g[1] * u, dy[2] + g[2] * u)
        return y[0] + dy[0], y[1] + dy[1], y[2] + dy[2]

    def _wheel_load(self, c, r):
        """Force and moment of the road on the wheel, at and about the wheel centre, world."""
        f_road = _add(_add(_scale(c.x_t, r["Fx"]), c.y_t, r["Fy"]), c.n, c.Fz)
        arm = _add(c.q, c.centre, -1.0)
        moment = _add(_add(_cross(arm, f_road), c.n, r["Mz"]), c.y_t, r["My"])
        return f_road, moment
