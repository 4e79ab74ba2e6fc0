"""Statics, energy and convergence of a corner, each against a reference that does not share
the tables or the integrator: the exact assembled mechanism, closed-form energy, scipy's DOP853.

These are the computations of tests/test_statics.py, tests/test_conservation.py and
tests/test_convergence.py in importable form, so that the report (`suspension-fmu report`)
measures the same figures at report time; the tests hold the tolerances.
"""

import dataclasses

import numpy as np

from suspension.corner import Corner
from suspension.forces import SpringLaw
from suspension.mechanism import Mechanism
from suspension.tables import DEFAULT_SPACING, STEERED_SPACING, Nodes, Tables

# -- statics ------------------------------------------------------------------------------------


def statics_at_rest(model, out):
    """Force balance and virtual work of a corner at rest on a level road.

    `out`: its outputs at rest (a dict name -> value: the core's `evaluate()`, or an FMU's first
    output row). The virtual-work reference differentiates the heights of the mass centres and
    the element lengths of the exact assembled mechanism by central differences (not the tables).
    Returns a dict of figures:

    - `tyre_load`, `carried`: the tyre load and chassis.force.z + the corner's weight;
    - `work`: the virtual work of tyre, gravity and element forces per metre of travel (0);
    - `spring_force`, `spring_expected`: the spring's force and (load - weight share) / MR;
    - `motion_ratio`, `motion_ratio_exact`: the spring's motion ratio and -dL/ds;
    - `travel_acc`: the travel acceleration (0 at rest)."""
    mech = Mechanism(model)
    h = 1e-5
    plus, minus = mech.solve(h), mech.solve(-h)
    dz = (plus.r[:-1, 2] - minus.r[:-1, 2]) / (2 * h)  # d(height of each mass centre)/ds

    def length(pose, element):
        a = pose.r[element.a] + pose.R[element.a] @ element.ua
        b = pose.r[element.b] + pose.R[element.b] @ element.ub if element.b >= 0 else element.ub
        return np.linalg.norm(a - b)

    weight_share = model.gravity * float(mech.mass @ dz)
    work = out["tyre.force.z"] - weight_share
    rates = {}
    for element in mech.elements:
        rates[element.name] = (length(plus, element) - length(minus, element)) / (2 * h)
        work += out[f"{element.name}.force"] * rates[element.name]
    spring = next(iter(model.springs))
    ratio = out[f"{spring}.motion_ratio"]
    unsprung_weight = sum(b.mass for b in model.bodies.values()) * model.gravity
    return {"tyre_load": out["tyre.force.z"], "carried": out["chassis.force.z"] + unsprung_weight,
            "work": work, "spring": spring, "spring_force": out[f"{spring}.force"],
            "spring_expected": (out["tyre.force.z"] - weight_share) / ratio,
            "motion_ratio": ratio, "motion_ratio_exact": -rates[spring],
            "travel_acc": out["travel_acc"]}


# -- energy -------------------------------------------------------------------------------------

def undamped(m):
    """The model with its dampers and the tyre's damping set to zero."""
    dampers = {k: dataclasses.replace(d, bump=0.0, rebound=0.0) for k, d in m.dampers.items()}
    return m.replace(dampers=dampers, tyre=dataclasses.replace(m.tyre, damping=0.0))


def energy(mech, c, s, sd, laws):
    """Kinetic + gravity + spring + tyre energy at (s, sd), from the exact analysis at s; the
    spring energy is the integral of each spring's law (scipy's quad, kinks given)."""
    from scipy.integrate import quad

    st = mech.analyse(s)
    v = st.jv * sd
    w = st.jw * sd
    kinetic = 0.5 * sum(mech.mass[i] * v[i] @ v[i] + w[i] @ st.inertia[i] @ w[i] for i in range(mech.n))
    gravity = c.g * float(mech.mass @ st.pose.r[:-1, 2])
    springs = 0.0
    for el, law in zip(mech.elements, laws):
        length = st.element_geometry(el)[3]
        lo, hi = sorted((law.free_length, length))
        kinks = [law.free_length - x for x in (law.curve.x if law.curve else ())]
        kinks += [stop.length for stop in (law.bump, law.rebound) if stop is not None]
        points = [k for k in kinks if lo < k < hi] or None
        sign = 1.0 if length >= law.free_length else -1.0
        springs -= sign * quad(law, lo, hi, points=points, epsabs=1e-12, epsrel=1e-13, limit=200)[0]
    # road and chassis-origin heights are world Z (level chassis at rest: chassis Z = world Z)
    pen = c.inputs["road_z"] - (c.inputs["pos_z"] + c.z_wc0 + s - c.radius)
    tyre = 0.5 * c.k_t * pen * pen if pen > 0 else 0.0
    return kinetic + gravity + springs + tyre


def energy_drift(model, tables, release=0.01, duration=5.0, every=100, step=1e-3):
    """The undamped corner released `release` m above equilibrium, stepped for `duration` s at
    `step`: the largest change of its energy (read every `every` steps) over the released
    energy. Also whether the tyre stayed loaded and no stop was touched (else it is not a pure
    spring system) and the end state (it still moves: nothing dissipates)."""
    m = undamped(model)
    c = Corner(m, tables=tables)
    mech = tables.mech
    laws = [SpringLaw(s) for s in m.springs.values()]
    c.set_state(travel=release, rate=0.0)
    e_eq = energy(mech, c, 0.0, 0.0, laws)
    e0 = energy(mech, c, release, 0.0, laws)
    drift, clean = 0.0, True
    for k in range(int(round(duration / (step * every)))):
        for j in range(every):
            c.advance(c.t + step)
            out = c.evaluate()
            clean &= out["tyre.force.z"] > 0.0
            for name in m.springs:
                clean &= not any(c.springs[0].regime(out[f"{name}.length"]))
        drift = max(drift, abs(energy(mech, c, c.s, c.sd, laws) - e0) / (e0 - e_eq))
    return {"drift": drift, "released": e0 - e_eq, "clean": bool(clean),
            "moving": abs(c.s) > 1e-4 or abs(c.sd) > 1e-3, "duration": duration}


# -- convergence --------------------------------------------------------------------------------

H = 1e-3  # communication step, s
DURATION = 0.35
BUMP = (0.05, 0.05, 0.08)  # height m, start s, length s


def bump(t):
    """The 50 mm half-cosine bump of the convergence test, m."""
    height, start, length = BUMP
    phase = np.clip((t - start) / length, 0.0, 1.0)
    return height * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))


def road_holds(times):
    """(values, slopes) of the bump as a piecewise-linear signal at `times`."""
    z = bump(times)
    return z[:-1], np.diff(z) / np.diff(times)


def bump_times():
    return np.round(np.arange(0.0, DURATION + H / 2, H), 12)


def run_corner(c, times, z, dz):
    """Drive as an FMI master does: set the inputs at t_k, read the outputs, step."""
    out = []
    for k in range(len(times) - 1):
        c.set_input("road_z", z[k])
        c.set_input("road_dz", dz[k])
        out.append(c.evaluate())
        c.advance(times[k + 1])
    c.set_input("road_dz", 0.0)
    out.append(c.evaluate())
    return out


def reference_tables(mech):
    """Tables four times finer in travel than a corner's own; the rack (steered corners) held
    at 0, which is a Chebyshev-Lobatto node of any odd count: three rack nodes do."""
    spacing = (STEERED_SPACING if mech.steering else DEFAULT_SPACING) / 4
    return Tables(mech, Nodes.solve(mech, spacing, rack_count=3))


def run_reference(model, tables, times, z, dz):
    """scipy's DOP853 at rtol 1e-10 on `tables`, the same road holds: (corner, [(s, sd)])."""
    from scipy.integrate import solve_ivp

    ref = Corner(model, tables=tables)
    y = np.array([0.0, 0.0])
    states = [y]
    for k in range(len(times) - 1):
        ref.set_inputs({"road_z": z[k], "road_dz": dz[k]})
        hold = ref._hold()
        t0 = times[k]
        sol = solve_ivp(lambda t, y: [y[1], ref._rhs(y[0], y[1], t - t0, hold)[0]],
                        (t0, times[k + 1]), y, method="DOP853", rtol=1e-10, atol=1e-12)
        if not sol.success:
            raise RuntimeError(f"the reference integration failed at t = {t0}: {sol.message}")
        y = sol.y[:, -1]
        states.append(y)
    return ref, states


def exact_joint_forces(ref, times, z, dz, states):
    """Reactions from the exact analysis (no tables) at the reference states."""
    mech = ref.tables.mech
    rows = []
    guess = None
    for k, (s, sd) in enumerate(states):
        st = mech.analyse(float(s), guess)
        guess = st.pose
        ref.set_state(travel=float(s), rate=float(sd))
        last = k == len(z)
        ref.set_input("road_z", bump(times[k]))
        ref.set_input("road_dz", 0.0 if last else dz[k])
        _, x = ref.load_vector()
        x = np.array(x)
        x[0] = st.eom[1:] @ x[1:] / -st.eom[0]  # s'' from the exact equation of motion
        lam = st.lam @ x
        forces = []
        for joint in ref.model.joints:
            WF, WM, _, _ = st.joint_maps(joint)
            forces += list(WF @ lam) + list(WM @ lam)
        rows.append(forces)
    return np.array(rows)


def joint_rows(out, m):
    """Every joint's force and moment components, one row per output dict."""
    return np.array([[o[f"{j}.{q}.{c}"] for j in m.joints for q in ("force", "moment") for c in "xyz"]
                     for o in out])


def relative_error(got, exact):
    """The largest error of any column over that column's peak (floored at 1e-6 of the
    largest peak, so that a column that stays near zero is not measured against itself)."""
    peak = np.abs(exact).max(axis=0)
    floor = 1e-6 * peak.max()
    return (np.abs(got - exact).max(axis=0) / np.maximum(peak, floor)).max()


def bump_convergence(model, tables, max_step):
    """The corner (its `tables`, internal step `max_step`) over the bump against the converged
    reference: DOP853 on tables four times finer, reactions from the exact analysis. Returns
    the joint forces' error over their peak, the change when the internal step is halved, the
    peak joint force and the largest travel."""
    times = bump_times()
    z, dz = road_holds(times)
    ref, states = run_reference(model, reference_tables(tables.mech), times, z, dz)
    exact = exact_joint_forces(ref, times, z, dz, states)
    got = joint_rows(run_corner(Corner(model, tables=tables, max_step=max_step), times, z, dz), model)
    half = joint_rows(run_corner(Corner(model, tables=tables, max_step=max_step / 2), times, z, dz), model)
    return {"error": float(relative_error(got, exact)), "halved": float(relative_error(half, got)),
            "peak": float(np.abs(exact).max()), "travel": float(max(s for s, _ in states))}
