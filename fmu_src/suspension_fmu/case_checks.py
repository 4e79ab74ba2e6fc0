"""What the road cases of cases/ show, and the core they are checked against.

- `core_of_fmu`: the Python core (`suspension.Corner`) of a built FMU, with the FMU's own model
  and tables, and `core_run`: that core driven as fmpy drives the FMU (FMU = core);
- `wheel_hop_prediction`: the wheel-hop mode from the core at rest, without a time simulation;
  `half_cycle_fits`: the 5 mm step's ring fitted one half-cycle at a time;
- `sweep_transmissibility`: the sine sweep's response at the sweep frequency (lock-in).

The computations of tests/test_cases.py in importable form, for the report (`suspension-fmu
report`); the tests hold the tolerances.
"""

import json
import math
from pathlib import Path

import numpy as np

from suspension.corner import Corner, InputError
from suspension.forces import SpringLaw
from suspension.mechanism import Mechanism
from suspension.model import load_model_json, mirror
from suspension.tables import Nodes, Tables

# -- the core of an FMU -------------------------------------------------------------------------


class FmuCore:
    """The model and tables an FMU carries (its resources/), read by the source tree's core:
    `corner()` makes a fresh `Corner` as the FMU's slave does at its start values, stepping in
    Python (the reference); `native=True` with the compiled step where its library is available,
    as the slave does."""

    def __init__(self, folder, max_step):
        resources = Path(folder) / "resources"
        self.model = load_model_json(resources / "model.json", check_equations=False)
        variant = json.loads((resources / "variant.json").read_text())
        if variant.get("mirror"):
            self.model = mirror(self.model, name=variant["name"])
        self.tables = Tables(Mechanism(self.model), Nodes.load(resources / "tables.npz"))
        self.max_step = max_step

    def corner(self, external_tyre=False, native=False):
        return Corner(self.model, tables=self.tables, max_step=self.max_step, external_tyre=external_tyre,
                      native=native)


def core_of_fmu(folder, description):
    """`FmuCore` of an unzipped FMU, its internal step the start of `solver.max_step`."""
    starts = {v.name: v.start for v in description.modelVariables}
    return FmuCore(folder, float(starts["solver.max_step"]))


def core_run(core, rows, stop_time, interval):
    """`core` (a fresh Corner) driven as fmpy drives the FMU: the inputs of the case `rows`
    (fmpy's input array) interpolated by fmpy's own Input.interpolate at every communication
    point (k times `interval`), set before the step; the start in equilibrium with the inputs
    at t = 0. Returns (rows of outputs in `core.output_names` order, the time of a refused
    input or None)."""
    from fmpy.simulation import Input

    from .interface import INPUTS

    names = list(rows.dtype.names[1:])
    table = np.stack([np.asarray(rows[n], dtype=float) for n in names])
    keys = [INPUTS[n] for n in names]

    def apply(time, after_event):
        values, _ = Input.interpolate(time=time, t=rows["time"], table=table, after_event=after_event)
        core.set_inputs(dict(zip(keys, values.tolist())))

    apply(0.0, False)
    core.set_state(t=0.0, travel=0.0, rate=0.0)
    core.set_state(travel=core.equilibrium())
    out = [core.output_values()]
    time, n = 0.0, 0
    while not (time > stop_time or math.isclose(time, stop_time)):
        t_next = (n + 1) * interval
        if t_next > stop_time and not math.isclose(t_next, stop_time):
            t_next = stop_time
        try:
            apply(time, True)
        except InputError:
            return np.array(out), time
        core.advance(core.t + (t_next - time))
        time, n = t_next, n + 1
        out.append(core.output_values())
    return np.array(out), None


def unit_floors(corner):
    """The model's own scales of length, speed, acceleration and angle (its travel range, the
    speed of a fall through it, gravity, 1 rad; 1 for a dimensionless output): the least scale
    an output of that unit is judged by."""
    reach = corner.s_max - corner.s_min
    return {"m": reach, "m/s": (corner.g * reach) ** 0.5, "m/s2": corner.g, "rad": 1.0, "1": 1.0}


def fmu_core_difference(result, core_rows, names, units, floors):
    """(worst error / scale, that output's name) of an fmpy result against the core's rows
    (columns `names`), on the outputs both have. The scale of an output is the largest peak
    among the outputs of its unit (`units`: name -> unit), or `floors[unit]` if larger, as
    tests/test_kernel.py judges the compiled step: an output that is zero in exact arithmetic
    (a wheel velocity at rest) has a peak of round-off, and its error is the round-off of the
    metres and newtons it is computed from."""
    common = [n for n in names if n in result.dtype.names]
    core = core_rows[:, [names.index(n) for n in common]]
    fmu = np.column_stack([np.asarray(result[n], dtype=float) for n in common])
    if fmu.shape != core.shape:
        return math.inf, f"{fmu.shape[0]} rows against the core's {core.shape[0]}"
    largest = dict(floors)
    for name, p in zip(common, np.max(np.abs(core), axis=0)):
        largest[units[name]] = max(largest.get(units[name], 0.0), float(p))
    scale = np.array([largest[units[n]] for n in common])
    ratio = np.abs(fmu - core).max(axis=0) / np.maximum(scale, 1e-300)
    worst = int(np.argmax(ratio))
    return float(ratio[worst]), common[worst]


# -- wheel hop ----------------------------------------------------------------------------------

def static_wheel_load(ext, travel):
    """(F_s, b) of the external-tyre corner at `travel`, at rest: the corner's reduced equation
    is s'' = a(s) + b(s) F in the vertical wheel load F (wheel_load.force.z), so F_s = -a / b is
    the load that holds the wheel there and b = ds''/dF."""
    ext.set_state(travel=travel, rate=0.0)
    ext.set_inputs({"load_fz": 0.0})
    a = ext.evaluate()["travel_acc"]
    ext.set_inputs({"load_fz": 1000.0})
    b = (ext.evaluate()["travel_acc"] - a) / 1000.0
    return -a / b, b


def wheel_hop_prediction(make_corner, road_z, delta=1e-4):
    """What the core says of the wheel-hop mode at the static travel on a road at `road_z`
    (chassis fixed at its start pose, built-in tyre), without a time simulation.
    `make_corner(external_tyre=...)` gives a fresh Corner of the model.

    - the static travel: the corner's equilibrium (`Corner.equilibrium`);
    - m_eff = dF / ds'': the vertical force at the wheel per unit travel acceleration, at rest,
      of the external-tyre corner (`wheel_load.force.z` acts at the wheel centre, on the same
      vertical line as the built-in tyre's force at the contact point, so it is the same
      generalised force); the inverse of the reduced equation's coefficient of that force;
    - k_w = dF_s/ds: the change of the static wheel load between travels s +- delta (the
      linearised wheel rate: k_spring MR^2 and the change of the motion ratio under load);
    - k_spring MR^2 from the spring's rate and motion ratio there, for comparison;
    - f_n = sqrt((k_tyre + k_w) / m_eff) / 2 pi;
    - the wheel damping in bump and rebound, c MR_damper^2 + c_tyre (the damper's motion
      ratio = damper velocity / travel rate), and their damping ratios.
    """
    rest = make_corner(external_tyre=False)
    m = rest.model
    rest.set_inputs({"road_z": road_z})
    s = rest.equilibrium()
    ext = make_corner(external_tyre=True)
    f_plus, _ = static_wheel_load(ext, s + delta)
    f_minus, _ = static_wheel_load(ext, s - delta)
    _, b = static_wheel_load(ext, s)
    k_w, m_eff = (f_plus - f_minus) / (2.0 * delta), 1.0 / b
    ext.set_inputs({"load_fz": 0.0})
    ext.set_state(travel=s, rate=0.01)
    out = ext.evaluate()
    (spring_name, spring), = m.springs.items()
    (damper_name, damper), = m.dampers.items()
    law, length = SpringLaw(spring), out[f"{spring_name}.length"]
    k_spring = (law(length - 1e-6) - law(length + 1e-6)) / 2e-6
    mr_damper = out[f"{damper_name}.velocity"] / 0.01
    k_t, c_t = m.tyre.stiffness, m.tyre.damping
    w_n = math.sqrt((k_t + k_w) / m_eff)
    c_bump = damper.bump * mr_damper ** 2 + c_t
    c_rebound = damper.rebound * mr_damper ** 2 + c_t
    return {"travel": s, "k_w": k_w, "m_eff": m_eff, "k_t": k_t, "c_t": c_t,
            "k_spring_mr2": k_spring * out[f"{spring_name}.motion_ratio"] ** 2,
            "w_n": w_n, "f_n": w_n / (2.0 * math.pi), "c_bump": c_bump, "c_rebound": c_rebound,
            "zeta_bump": c_bump / (2.0 * m_eff * w_n), "zeta_rebound": c_rebound / (2.0 * m_eff * w_n),
            "stops": (spring.bump_stop, spring.rebound_stop), "spring": spring_name}


def damped_cosine(t, s_inf, a, b, sigma, w_d):
    return s_inf + np.exp(-sigma * t) * (a * np.cos(w_d * t) + b * np.sin(w_d * t))


def fit_damped_cosine(t, x, s_inf, w_guess, sigma_guess):
    """(w_n, zeta, rms residual) of x(t) ~ s_inf + e^(-sigma t) (a cos w_d t + b sin w_d t),
    least squares over (a, b, sigma, w_d) with the end value s_inf given; w_n^2 = w_d^2 + sigma^2."""
    from scipy.optimize import curve_fit

    tau = t - t[0]
    f = lambda tt, a, b, sigma, w_d: damped_cosine(tt, s_inf, a, b, sigma, w_d)
    a0 = x[0] - s_inf
    p, _ = curve_fit(f, tau, x, p0=[a0, 0.0, sigma_guess, w_guess], maxfev=20000)
    a, b, sigma, w_d = p
    w_n = math.hypot(w_d, sigma)
    return w_n, sigma / w_n, float(np.sqrt(np.mean((x - f(tau, *p)) ** 2)))


def half_cycles(t, rate, start):
    """(t0, t1, direction) of the motions between the zero crossings of the travel rate after
    `start`: in each the damper keeps its direction (+1 bump, -1 rebound)."""
    k = np.nonzero(t >= start)[0][0]
    ts, r = t[k:], rate[k:]
    i = np.nonzero(np.sign(r[1:]) != np.sign(r[:-1]))[0]
    crossings = ts[i] - r[i] * (ts[i + 1] - ts[i]) / (r[i + 1] - r[i])
    edges = [start] + list(crossings)
    return [(a, b, 1 if r[np.searchsorted(ts, 0.5 * (a + b))] > 0 else -1)
            for a, b in zip(edges[:-1], edges[1:])]


def half_cycle_fits(t, travel, rate, start, p, count=4):
    """Each of the first `count` half-cycles of the ring after `start` fitted with its own
    damped cosine (end value: the predicted static travel): {+1: [(w_n, zeta, rms)], -1: [...]}
    for bump and rebound. Between two extrema the damper keeps its direction, so each
    half-cycle is a linear damped motion."""
    fits = {1: [], -1: []}
    for t0, t1, direction in half_cycles(t, rate, start)[:count]:
        inside = (t >= t0) & (t <= t1)
        zeta = p["zeta_bump"] if direction > 0 else p["zeta_rebound"]
        fits[direction].append(fit_damped_cosine(t[inside], travel[inside], p["travel"],
                                                 p["w_n"] * math.sqrt(1 - zeta ** 2), zeta * p["w_n"]))
    return fits


# -- the sine sweep -----------------------------------------------------------------------------

def lock_in(t, y, phase, frequency, centres, cycles=6.0):
    """Complex amplitude of y at the sweep's frequency, per centre frequency: least squares of
    y ~ c + a sin(phase) + b cos(phase) over `cycles` cycles around the time the sweep passes
    the centre; returns a + i b (the response to sin(phase) is Im((a + i b) e^(i phase)))."""
    out = []
    for f in centres:
        tc = np.interp(f, frequency, t)
        inside = np.abs(t - tc) < 0.5 * cycles / f
        basis = np.column_stack([np.ones(inside.sum()), np.sin(phase[inside]), np.cos(phase[inside])])
        c = np.linalg.lstsq(basis, y[inside], rcond=None)[0]
        out.append(complex(c[1], c[2]))
    return np.array(out)


def peak(f, magnitude):
    """Frequency of the largest value, refined by a parabola through it and its neighbours
    (in log f)."""
    i = int(np.argmax(magnitude))
    if i == 0 or i == len(f) - 1:
        return float(f[i])
    x, y = np.log(f[i - 1:i + 2]), magnitude[i - 1:i + 2]
    a, b, _ = np.polyfit(x, y, 2)
    return float(np.exp(-b / (2 * a)))


def sweep_transmissibility(t, travel, tyre_force, settings, p, count=400):
    """The sine sweep's response, chassis fixed, from the travel X and the road Z at the sweep
    frequency (lock-in over 6 cycles), against the wheel-hop prediction `p`:

    - `X`, `F`: travel / A and tyre-load change / (k_tyre A) at the frequencies `f`;
    - `f_zero`: where the dynamic stiffness D = (k_tyre + i w c_tyre) Z / X crosses zero (the
      undamped wheel-hop frequency, independent of the damping), None unless it crosses once;
    - `c_measured`: Im D / w there, the wheel damping;
    - `f_peak`, `f_peak_linear`: where |X/Z| peaks, and where the linear model with the mean of
      bump and rebound damping puts its peak (`linear` at `f_linear`);
    - `margin`: static tyre load / the largest change of it (the tyre stays on the road)."""
    A = settings["amplitude"]["value"]
    f0, f1, duration = (settings[k]["value"] for k in ("f0", "f1", "duration"))
    rate = math.log(f1 / f0) / duration
    phase = 2.0 * np.pi * f0 / rate * np.expm1(rate * t)
    frequency = f0 * (f1 / f0) ** (t / duration)
    static = tyre_force[0]
    margin = static / np.max(np.abs(tyre_force - static))
    centres = np.exp(np.linspace(math.log(1.0), math.log(24.0), count))
    X = lock_in(t, travel - p["travel"], phase, frequency, centres) / A
    F = lock_in(t, tyre_force, phase, frequency, centres) / (p["k_t"] * A)
    w = 2.0 * np.pi * centres
    D = (p["k_t"] + 1j * w * p["c_t"]) / X
    k = np.nonzero((D.real[:-1] > 0) & (D.real[1:] <= 0))[0]
    f_zero = c_measured = None
    if len(k) == 1:
        k = k[0]
        f_zero = float(centres[k] - D.real[k] * (centres[k + 1] - centres[k]) / (D.real[k + 1] - D.real[k]))
        c_measured = float(np.interp(f_zero, centres, D.imag / w))
    c_mean = 0.5 * (p["c_bump"] + p["c_rebound"])
    f_linear = np.exp(np.linspace(math.log(1.0), math.log(24.0), 4000))
    wf = 2.0 * np.pi * f_linear
    linear = np.abs((p["k_t"] + 1j * wf * p["c_t"]) / (p["k_t"] + p["k_w"] - p["m_eff"] * wf ** 2 + 1j * wf * c_mean))
    return {"f": centres, "X": X, "F": F, "f_zero": f_zero, "c_measured": c_measured, "c_mean": c_mean,
            "f_peak": peak(centres, np.abs(X)), "f_peak_linear": float(f_linear[np.argmax(linear)]),
            "f_linear": f_linear, "linear": linear, "margin": float(margin),
            "least_load": float(np.min(tyre_force)), "static_load": float(static)}
