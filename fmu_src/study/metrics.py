"""What one run of a design point is reduced to: the metrics, one number each.

    peak_force.<joint>   N    largest magnitude of the force the joint applies (model file's
                              `body`), over the run: max_t |(fx, fy, fz)|
    tyre_load_rms        N    RMS variation of the built-in tyre's load about its mean: std(tyre.force.z)
                              (as README's table of the random roads)
    tyre_load_min        N    smallest tyre load (0: the wheel left the road)
    travel_used          m    max - min of the travel over the run
    bump_stop_margin     m    of travel, from the highest travel reached to where a bump stop starts
                              to touch (the travel table's end where the spring has no stop);
                              negative: the stop was compressed by that much travel
    rebound_stop_margin  m    the same for the lowest travel and the rebound stops
    camber_change_peak   rad  max_t |camber - camber at t = 0|
    toe_change_peak      rad  max_t |toe - toe at t = 0|
    wheel_hop_frequency  Hz   undamped wheel-hop frequency at the static travel at t = 0:
                              sqrt((k_tyre + k_w) / m_eff) / 2 pi, k_w the wheel rate (change of
                              the static wheel load with travel), m_eff the corner's effective
                              mass at the wheel (the procedure of tests/test_cases.py's
                              wheel_hop_prediction, which matches the wheel hop fitted to the 5 mm
                              step to 0.03 %)
"""

import math

import numpy as np

UNITS = {"tyre_load_rms": "N", "tyre_load_min": "N", "travel_used": "m", "bump_stop_margin": "m",
         "rebound_stop_margin": "m", "camber_change_peak": "rad", "toe_change_peak": "rad",
         "wheel_hop_frequency": "Hz"}
GROUPS = {"tyre_load": ("tyre_load_rms", "tyre_load_min"),
          "travel": ("travel_used", "bump_stop_margin", "rebound_stop_margin"),
          "camber_toe": ("camber_change_peak", "toe_change_peak"),
          "wheel_hop": ("wheel_hop_frequency",)}
WHEEL_HOP_DELTA = 1e-4  # m: travel step of the wheel rate's central difference (as tests/test_cases.py)


def names(model, groups):
    """The metric columns of `groups` for `model`, in table order."""
    out = []
    for g in groups:
        if g == "peak_force":
            out += [f"peak_force.{j}" for j in model.joints]
        else:
            out += list(GROUPS[g])
    return out


def unit(name):
    return "N" if name.startswith("peak_force.") else UNITS[name]


def outputs_needed(model, groups):
    """The outputs a run must record for `groups`."""
    out = []
    if "peak_force" in groups:
        out += [f"{j}.force.{c}" for j in model.joints for c in "xyz"]
    if "tyre_load" in groups:
        out.append("tyre.force.z")
    if "travel" in groups:
        out.append("travel")
    if "camber_toe" in groups:
        out += ["camber", "toe"]
    return out


def from_run(model, groups, column, corner, s0):
    """The metrics of a run: `column(name)` the output's values over the run (from t = 0),
    `corner` a core corner of the point (for the stops and the wheel hop; its state is used
    and left changed), `s0` the static travel at t = 0."""
    m = {}
    if "peak_force" in groups:
        for j in model.joints:
            f = np.stack([column(f"{j}.force.{c}") for c in "xyz"])
            m[f"peak_force.{j}"] = float(np.sqrt((f * f).sum(axis=0)).max())
    if "tyre_load" in groups:
        fz = column("tyre.force.z")
        m["tyre_load_rms"] = float(np.std(fz))
        m["tyre_load_min"] = float(fz.min())
    if "travel" in groups:
        s = column("travel")
        bump, rebound = stop_travels(corner)
        m["travel_used"] = float(np.ptp(s))
        m["bump_stop_margin"] = bump - float(s.max())
        m["rebound_stop_margin"] = float(s.min()) - rebound
    if "camber_toe" in groups:
        for name in ("camber", "toe"):
            v = column(name)
            m[f"{name}_change_peak"] = float(np.abs(v - v[0]).max())
    if "wheel_hop" in groups:
        m["wheel_hop_frequency"] = wheel_hop_frequency(corner, s0)
    return m


def stop_travels(corner):
    """(bump, rebound): the travels (m) at which the first bump stop and the first rebound stop
    touch, at rest; a spring without a stop counts the travel table's end. With
    vehicle.build._stop_travel, as the vehicle's statics report their margins."""
    from vehicle.build import _stop_travel

    lo, hi = corner.tables.travel
    saved = corner.snapshot()
    corner.set_inputs({"rack": 0.0} if corner.steered else {})
    bump, rebound = hi, lo
    try:
        for key, spring in corner.model.springs.items():
            if spring.bump_stop:
                bump = min(bump, _stop_travel(corner, key, spring.bump_stop.length, lo, hi))
            if spring.rebound_stop:
                rebound = max(rebound, _stop_travel(corner, key, spring.rebound_stop.length, lo, hi))
    finally:
        corner.restore(saved)
    return bump, rebound


def wheel_hop_frequency(corner, s0, delta=WHEEL_HOP_DELTA):
    """sqrt((k_tyre + k_w) / m_eff) / 2 pi at travel s0 (Hz), from an external-tyre corner of
    the same model and tables at rest: its reduced equation is s'' = a(s) + b(s) F in the
    vertical wheel load F, so the static load is F_s = -a / b, k_w = dF_s/ds and m_eff = 1 / b."""
    from suspension.corner import Corner
    from suspension_fmu.case_checks import static_wheel_load

    ext = Corner(corner.model, tables=corner.tables, external_tyre=True, native=False)  # no steps
    f_plus, _ = static_wheel_load(ext, s0 + delta)
    f_minus, _ = static_wheel_load(ext, s0 - delta)
    _, b = static_wheel_load(ext, s0)
    k_w, m_eff = (f_plus - f_minus) / (2.0 * delta), 1.0 / b
    return math.sqrt((corner.k_t + k_w) / m_eff) / (2.0 * math.pi)
