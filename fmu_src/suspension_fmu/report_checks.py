"""The report's table of checks: each a figure measured now, an independent reference, the rule
and pass/fail.

The computations are shared with the tests (suspension_fmu.book, .physics_checks,
.case_checks); the rules here are the tests' asserts: tests/test_book.py, test_statics.py,
test_conservation.py, test_convergence.py, test_cases.py. A check that cannot be computed
(an exception) is a failed row with the reason, not an aborted report.
"""

import dataclasses
import math

import numpy as np

from . import book, case_checks, physics_checks


@dataclasses.dataclass
class Check:
    """One row of the table. `measured` and `reference` are text with units; `expected` marks
    a failure the case itself announces (a road beyond the corner's reach)."""

    group: str
    name: str
    subject: str
    measured: str
    reference: str
    rule: str
    passed: bool
    expected: bool = False

    def __post_init__(self):
        self.passed, self.expected = bool(self.passed), bool(self.expected)  # not numpy's bool

    @property
    def status(self):
        return "pass" if self.passed else ("FAIL (expected)" if self.expected else "FAIL")


def guarded(group, name, subject, compute, many=False):
    """compute() -> a Check (a list of them if `many`), or a failed Check that says what went
    wrong (in a list if `many`)."""
    try:
        return compute()
    except Exception as exc:  # a check that cannot be computed fails, the report goes on
        failed = Check(group, name, subject, f"not computed: {type(exc).__name__}: {exc}", "", "", False)
        return [failed] if many else failed


# -- the book -----------------------------------------------------------------------------------

def book_checks(model, corner):
    """Eqs 4.336-4.338 of Blundell & Harty on the double wishbone's lower arm (1e-9 of a
    typical moment of the joint forces, as tests/test_book.py)."""
    b = book.lower_wishbone_balance(model, corner)
    rows = []
    for eq, value, expected in zip(book.EQUATIONS, b["moments"], b["book"]):
        error = abs(value - expected)
        rows.append(Check(
            "book", f"eq {eq}: moment balance of the lower wishbone about G2", model.name,
            f"{value:.9f} N·m (w2 = {book.W2} rad/s, a2 = {book.A2} rad/s²)",
            f"{expected:.6f} N·m (the book: " + ("0" if expected == 0 else "I_zz a2 = 38e-3 × 10.642") + ")",
            f"|error| {error:.2g} ≤ 1e-9 × {b['scale']:.4g} N·m", error <= 1e-9 * b["scale"] and b["scale"] > 1.0))
    return rows


def gyroscopic_checks(model, corner, spins=(50.0, -80.0), omega=10.0):
    """The swing arm's pivot moment with the wheel spinning, against dH/dt by hand; its
    component at right angles to both axes against I_spin ω_spin Ω + the arm's own part."""
    rows = []
    for spin in spins:
        r = book.swing_arm_gyroscopic_moment(model, corner, spin, omega)
        along = float(r["moment"] @ r["normal"])
        hand = r["gyroscopic"] + r["arm_only"]
        vector_error = float(np.abs(r["moment"] - r["expected"]).max())
        limit = 1e-9 * max(1.0, float(np.abs(r["expected"]).max()))
        rows.append(Check(
            "gyroscopic", f"gyroscopic moment, spin {spin:g} rad/s, arm {omega:g} rad/s", model.name,
            f"pivot moment about n = {along:.6f} N·m",
            f"I_spin ω Ω + arm = {r['gyroscopic']:.6f} + {r['arm_only']:.6f} = {hand:.6f} N·m (dH/dt by hand)",
            f"vector |error| {vector_error:.2g} ≤ {limit:.2g} N·m; about n {abs(along - hand):.2g}",
            vector_error <= limit and abs(along - hand) <= 1e-9 * (1 + abs(r["gyroscopic"]))
            and abs(r["axes_dot"]) < 1e-12))
    return rows


# -- statics, energy, convergence -------------------------------------------------------------

def statics_checks(model, out, source):
    """Balance and virtual work at rest, from `out` (the FMU's outputs at t = 0; `source` says
    which run), against the weight and the exact mechanism (tests/test_statics.py's rules)."""
    s = physics_checks.statics_at_rest(model, out)
    balance = abs(s["tyre_load"] / s["carried"] - 1.0)
    work = abs(s["work"]) / s["tyre_load"]
    spring = abs(s["spring_force"] / s["spring_expected"] - 1.0)
    ratio = abs(s["motion_ratio"] / s["motion_ratio_exact"] - 1.0)
    return [
        Check("statics", "tyre load = chassis load + the corner's weight", model.name,
              f"tyre.force.z {s['tyre_load']:.6f} N ({source}); travel_acc {s['travel_acc']:.2g} m/s²",
              f"chassis.force.z + Σm g = {s['carried']:.6f} N",
              f"relative {balance:.2g} ≤ 1e-9; |travel_acc| ≤ 1e-9",
              balance <= 1e-9 and abs(s["travel_acc"]) <= 1e-9),
        Check("statics", "virtual work at rest (exact mechanism)", model.name,
              f"Σ F·dq/ds = {s['work']:.3g} N; {s['spring']}.force {s['spring_force']:.3f} N, "
              f"motion ratio {s['motion_ratio']:.6f}",
              f"0 N; (F_tyre − weight share)/MR = {s['spring_expected']:.3f} N; −dL/ds = {s['motion_ratio_exact']:.6f}",
              f"{work:.2g} of the load ≤ 1e-6; spring {spring:.2g}, MR {ratio:.2g} ≤ 1e-6",
              work <= 1e-6 and spring <= 1e-6 and ratio <= 1e-6)]


def energy_check(model, tables):
    """The undamped corner released 10 mm: energy constant (tests/test_conservation.py)."""
    e = physics_checks.energy_drift(model, tables)
    return Check("energy", f"energy without damping over {e['duration']:g} s (released 10 mm)", model.name,
                 f"largest change {e['drift']:.2g} of the released {e['released']:.4g} J",
                 "kinetic + gravity + spring (∫ law) + tyre energy from the exact analysis: constant",
                 "≤ 1e-6; tyre loaded, no stop touched, still moving",
                 e["drift"] < 1e-6 and e["clean"] and e["moving"])


def convergence_check(model, tables, max_step):
    """Joint forces over the 50 mm bump against the converged solution (DOP853 on tables four
    times finer, reactions from the exact analysis), and the change when the step is halved."""
    c = physics_checks.bump_convergence(model, tables, max_step)
    return Check("convergence", "joint forces over a 50 mm bump against the converged solution", model.name,
                 f"{c['error']:.2g} of peak ({c['peak']:.0f} N); halving the internal step changes them {c['halved']:.2g}",
                 "scipy DOP853 rtol 1e-10 on 4× finer tables, exact-analysis reactions",
                 "both ≤ 1e-5 of peak (the issue asked 1e-3)",
                 c["error"] < 1e-5 and c["halved"] < 1e-5 and c["peak"] > 1000.0 and c["travel"] > 0.02)


# -- the runs -----------------------------------------------------------------------------------

def run_check(run):
    """A case through an FMU: it ran, or the FMU refused it (a failure; expected when the case's
    sidecar lists the model under settings.beyond_reach)."""
    expected = "refused (beyond reach)" if run.beyond_reach else "runs"
    if run.result is not None:
        t = run.result["time"]
        fz = np.asarray(run.result["tyre.force.z"])
        return Check("runs", f"{run.case}: fmpy run", run.fmu_name,
                     f"ran to {t[-1]:g} s, {len(t)} points; tyre load {fz.min():.0f} … {fz.max():.0f} N",
                     f"{expected} (sidecar)", "ran", not run.beyond_reach)
    return Check("runs", f"{run.case}: fmpy run", run.fmu_name, f"refused after t = {run.reached:.6g} s: {run.message}",
                 f"{expected} (sidecar)", "ran", False, expected=run.beyond_reach)


def fmu_core_check(run, core, units):
    """FMU = core: the fmpy result against the core driven with the same inputs and the same
    hold (1e-12 of the peak of the outputs of each unit); a road beyond reach refused by both at
    the same communication point. `units`: output name -> unit (the FMU's)."""
    corner = core.corner(native=True)  # as the FMU's slave builds it
    rows, refused_at = case_checks.core_run(corner, run.rows, run.stop_time, run.interval)
    names = corner.output_names
    name = f"{run.case}: FMU = core"
    if run.result is None or refused_at is not None:
        both = run.result is None and refused_at is not None and math.isclose(run.reached, refused_at)
        core_text = "ran" if refused_at is None else f"refused at t = {refused_at:.6g} s"
        fmu_text = "ran" if run.result is not None else f"refused at t = {run.reached:.6g} s"
        return Check("fmu = core", name, run.fmu_name, f"FMU {fmu_text}", f"core {core_text}",
                     "both refuse at the same communication point", both)
    worst, output = case_checks.fmu_core_difference(run.result, rows, names, units,
                                                    case_checks.unit_floors(corner))
    measured = f"largest difference {worst:.2g} of peak " + ("(bit-identical)" if worst == 0 else f"({output})")
    step = "compiled" if corner.native else "Python"
    return Check("fmu = core", name, run.fmu_name, measured,
                 f"suspension.Corner ({step} step) driven directly, {len(rows)} points",
                 "≤ 1e-12 of the peak of the outputs of each unit", worst <= 1e-12)


def wheel_hop_check(run, core, settings):
    """The 5 mm step's ring, one damped cosine per half-cycle, against the core's f_n and ζ at
    rest (3 % and 5 %, tests/test_cases.py)."""
    h = settings["height"]["value"]
    start = settings["start"]["value"] + settings["rise"]["value"]
    p = case_checks.wheel_hop_prediction(core.corner, h)
    r = run.result
    t, s, rate = (np.asarray(r[n], dtype=float) for n in ("time", "travel", "travel_rate"))
    fits = case_checks.half_cycle_fits(t, s, rate, start, p)
    length = np.asarray(r[f"{p['spring']}.length"])
    bump_stop, rebound_stop = p["stops"]
    clean = np.min(r["tyre.force.z"]) > 0 and np.all(length > bump_stop.length) and np.all(length < rebound_stop.length)
    ok = clean and all(fits.values())
    text = []
    for direction, label in ((1, "bump"), (-1, "rebound")):
        predicted = p["zeta_" + label]
        f = [w / (2 * math.pi) for w, _, _ in fits[direction]]
        z = [zeta for _, zeta, _ in fits[direction]]
        ok &= all(abs(w / p["w_n"] - 1) <= 0.03 for w, _, _ in fits[direction])
        ok &= all(abs(zeta / predicted - 1) <= 0.05 for zeta in z)
        text.append(f"{label} {min(f, default=math.nan):.3f}–{max(f, default=math.nan):.3f} Hz, "
                    f"ζ {min(z, default=math.nan):.3f}–{max(z, default=math.nan):.3f} (predicted {predicted:.3f})")
    return Check("wheel hop", "step_5mm: wheel-hop frequency and damping", run.fmu_name,
                 "fitted per half-cycle: " + "; ".join(text),
                 f"√((k_tyre + k_w)/m_eff)/2π = {p['f_n']:.3f} Hz (m_eff {p['m_eff']:.2f} kg, k_w {p['k_w']:.0f} N/m, "
                 f"k_tyre {p['k_t']:.0f} N/m, from the core at rest)",
                 "f_n within 3 %, ζ within 5 %; tyre loaded, no stop touched", bool(ok))


def sweep_checks(run, core, settings):
    """The sine sweep: Re D = 0 at the predicted wheel-hop frequency (3 %), |X/Z| peaks where
    the linear model puts it (5 %), the tyre stays on the road with a margin above 3. Returns
    (rows, the transmissibility for the plot)."""
    p = case_checks.wheel_hop_prediction(core.corner, 0.0)
    r = run.result
    t, s, fz = (np.asarray(r[n], dtype=float) for n in ("time", "travel", "tyre.force.z"))
    tr = case_checks.sweep_transmissibility(t, s, fz, settings, p)
    tr["prediction"] = p
    zero = tr["f_zero"]
    rows = [
        Check("sweep", "sine_sweep_2mm: dynamic stiffness crosses zero at f_n", run.fmu_name,
              "Re D = 0 at " + (f"{zero:.3f} Hz ({zero / p['f_n'] - 1:+.2%}); Im D/ω {tr['c_measured']:.0f} N·s/m"
                                if zero else "no single crossing"),
              f"f_n {p['f_n']:.3f} Hz (core at rest); mean wheel damping {tr['c_mean']:.0f} N·s/m",
              "within 3 %", zero is not None and abs(zero / p["f_n"] - 1) <= 0.03),
        Check("sweep", "sine_sweep_2mm: transmissibility peak", run.fmu_name,
              f"|X/Z| peaks at {tr['f_peak']:.3f} Hz, {np.abs(tr['X']).max():.3f}",
              f"linear model with the mean damping: {tr['f_peak_linear']:.3f} Hz, {tr['linear'].max():.3f}",
              "within 5 %", abs(tr["f_peak"] / tr["f_peak_linear"] - 1) <= 0.05),
        Check("sweep", "sine_sweep_2mm: the tyre stays on the road", run.fmu_name,
              f"least tyre load {tr['least_load']:.0f} N of {tr['static_load']:.0f} N; margin {tr['margin']:.1f}",
              "static deflection / largest deflection change", "margin > 3, load > 0",
              tr["margin"] > 3 and tr["least_load"] > 0)]
    return rows, tr


def random_road_check(runs):
    """ISO 8608 A-D on one FMU: RMS tyre-load variation and travel used grow with the class."""
    loads = [float(np.std(np.asarray(r.result["tyre.force.z"]))) for r in runs]
    used = [float(np.ptp(np.asarray(r.result["travel"]))) for r in runs]
    letters = "".join(r.case[-1] for r in runs)
    grows = all(b > a for a, b in zip(loads, loads[1:])) and all(b > a for a, b in zip(used, used[1:]))
    return Check("random roads", f"ISO 8608 classes {letters}: grow with the class", runs[0].fmu_name,
                 "; ".join(f"{c} {fz:.0f} N, {u * 1e3:.1f} mm" for c, fz, u in zip(letters, loads, used)),
                 "RMS tyre-load variation, travel used (max − min)", "both increase class by class",
                 grows and len(runs) > 1)
