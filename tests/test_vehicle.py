"""The whole vehicle (models/vehicles/hmmwv.toml) as an SSP system in libcosim and fmpy, checked
against results computed by hand (vehicle.reference) and against itself.

The vehicle is built once per module (its corners' tables cached in dist/vehicle/.tables);
every manoeuvre runs once in libcosim, two at a time (each in its own child process). The
figures each check prints are in the README ("The whole vehicle").
"""

import dataclasses
import math
import pathlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy.optimize import curve_fit

from vehicle import engines, reference, ssp
from vehicle.build import build_vehicle
from vehicle.data import CORNERS
from vehicle.system import MANOEUVRES, Manoeuvre, ride_release, system

ROOT = pathlib.Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "models/vehicles/hmmwv.toml"
CACHE = ROOT / "dist/vehicle/.tables"
G = 9.80665

pytest.importorskip("libcosimpy", reason="libcosimpy is needed to run the vehicle in libcosim")

CHASSIS = ["cg.pos.x", "cg.pos.z", "roll", "pitch", "yaw", "speed", "lateral_acc",
           "longitudinal_acc", "angacc.x", "angacc.y", "angacc.z", "cg.acc.z"]
TYRE = ["tyre.Fx", "tyre.Fy", "tyre.Fz", "road.z", "wheel.spin"]
CORNER = ["travel", "chassis.force.z"]


def outputs(build):
    joints = [v.name for v in ssp.read_fmu_interface(build.fmus["fl"]).variables.values()
              if v.causality == "output" and (".force." in v.name or ".moment." in v.name)
              and not v.name.startswith(("chassis.", "wheel_load."))]
    out = {"chassis": CHASSIS, "driver": ["steering.rack"]}
    for c in CORNERS:
        out[c] = CORNER + joints
        out[f"tyre_{c}"] = TYRE
    return out


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    return build_vehicle(VEHICLE, tmp_path_factory.mktemp("vehicle"), progress=lambda *a: None, cache=CACHE)


@pytest.fixture(scope="module")
def ref(build):
    return reference.vehicle_reference(
        build.vehicle, _corners(build), tyre_stiffness=build.tyre_data["vertical"]["stiffness"][0],
        tyre_damping=build.tyre_data["vertical"]["damping"], tyre_load=_tyre_load(build),
        rolling_radius=build.statics["rolling_radius"])


def _corners(build):
    from suspension.mechanism import Mechanism
    from suspension.tables import Tables
    from vehicle import equilibrium
    from vehicle.build import corner_nodes
    tables = {n: Tables(Mechanism(c.model), corner_nodes(c.model, CACHE)) for n, c in build.vehicle.corners.items()}
    return equilibrium.build_corners(build.vehicle, tables)


def _tyre_load(build):
    from vehicle.build import wheel_load_function
    from vehicle.tyre import Tyre
    return wheel_load_function(Tyre(build.tyre_data))


def releases(ref):
    """Ride releases along the reference's bounce and pitch mode shapes: the sprung mass centre
    10 mm down (bounce) or the body pitched 5 mrad nose down (pitch), in the mode's proportion.
    The chassis offsets are of its reference origin: the sprung mass centre at x_s moves by
    dz - x_s dpitch."""
    out = {}
    x_s = ref["vehicle"]["sprung_com"][0]
    for mode in ref["bounce_pitch"]["modes"]:
        z, theta = mode["shape"]
        scale = -0.01 / z if mode["mode"] == "bounce" else 0.005 / theta
        z, theta = z * scale, theta * scale
        for damped in (True, False):
            name = f"ride_{mode['mode']}" + ("" if damped else "_undamped")
            out[name] = ride_release(name, dz=z + x_s * theta, dpitch=theta,
                                     stop_time=2.0 if damped else 3.0, damped=damped)
    return out


@pytest.fixture(scope="module")
def runs(build, ref, tmp_path_factory):
    """name -> libcosim Result: every manoeuvre, the two ride releases, the bump at other steps."""
    folder = tmp_path_factory.mktemp("ssp")
    jobs = {name: (m, 1e-3, None) for name, m in MANOEUVRES.items()}
    jobs.update({name: (m, 1e-3, None) for name, m in releases(ref).items()})
    for h in (2e-3, 0.5e-3, 0.25e-3):
        jobs[f"bump_{h * 1e3:g}ms"] = (MANOEUVRES["bump"], h, 1.0)
    jobs["bump_plain_lag"] = (MANOEUVRES["bump"], 1e-3, 1.0)
    rec = outputs(build)

    def run(item):
        name, (m, h, stop) = item
        path = ssp.write_ssp(system(build, m, step_size=h, apparent_mass=name != "bump_plain_lag"),
                             folder / f"{name}.ssp")
        return name, engines.run_libcosim(path, stop_time=stop, outputs=rec, check=False)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(run, jobs.items()))


def weight(build):
    return build.statics["total_mass"] * next(iter(build.vehicle.corners.values())).model.gravity


def fz_total(result):
    return sum(result[f"tyre_{c}", "tyre.Fz"] for c in CORNERS)


# -- at rest ----------------------------------------------------------------------------------

def test_at_rest_the_tyre_loads_sum_to_the_weight(build, runs):
    r = runs["rest"]
    w = weight(build)
    worst = np.max(np.abs(fz_total(r) / w - 1.0))
    print(f"\nat rest: tyre loads sum {fz_total(r)[0]:.4f} N, weight {w:.4f} N; worst relative "
          f"difference over 2 s {worst:.2e}")
    assert worst < 1e-6


def test_at_rest_the_loads_split_by_the_mass_centre(build, runs):
    """Moment balance about the rear contact line, with the whole vehicle's mass centre from the
    masses at their design positions (the corners rest at design travel, within 0.02 mm)."""
    v = build.vehicle
    pitch = build.statics["pitch"]  # the chassis at rest pitches by 0.26 mrad: world X of a point

    def x_world(x, z):
        return x * math.cos(pitch) + z * math.sin(pitch)

    mass, moment = v.mass, v.mass * x_world(v.com[0], v.com[2])
    for c in v.corners.values():
        for body in c.model.bodies.values():
            mass += body.mass
            moment += body.mass * x_world(c.mount[0] + body.com[0], c.mount[2] + body.com[2])
    x_cg = moment / mass
    xs = build.statics["contact_x"]
    x_f, x_r = (xs["fl"] + xs["fr"]) / 2, (xs["rl"] + xs["rr"]) / 2
    expected = (x_cg - x_r) / (x_f - x_r)
    r = runs["rest"]
    front = (r["tyre_fl", "tyre.Fz"][0] + r["tyre_fr", "tyre.Fz"][0]) / fz_total(r)[0]
    print(f"\nfront share of the load: simulated {front:.6f}, by the mass centre {expected:.6f}")
    assert abs(front - expected) < 1e-5


def test_at_rest_nothing_moves(runs):
    r = runs["rest"]
    moved = {
        "speed (m/s)": np.max(np.abs(r["chassis", "speed"])),
        "heave (m)": np.ptp(r["chassis", "cg.pos.z"]),
        "pitch (rad)": np.ptp(r["chassis", "pitch"]),
        "roll (rad)": np.ptp(r["chassis", "roll"]),
        "travel (m)": max(np.ptp(r[c, "travel"]) for c in CORNERS),
    }
    print("\nat rest, largest motion over 2 s: " + ", ".join(f"{k} {v:.2e}" for k, v in moved.items()))
    assert moved["speed (m/s)"] < 1e-5
    assert moved["heave (m)"] < 1e-6 and moved["travel (m)"] < 1e-6
    assert moved["pitch (rad)"] < 1e-6 and moved["roll (rad)"] < 1e-9


# -- bump ---------------------------------------------------------------------------------------

def arrival(result, component, threshold=1e-4):
    z = result[component, "road.z"]
    k = int(np.argmax(z > threshold))
    assert z[k] > threshold, f"{component} never met the bump"
    # linear interpolation between the samples around the crossing
    t0, t1, z0, z1 = result.time[k - 1], result.time[k], z[k - 1], z[k]
    return t0 + (threshold - z0) / (z1 - z0) * (t1 - t0)


def test_the_bump_reaches_the_rear_wheels_wheelbase_over_speed_later(build, runs):
    r = runs["bump"]
    front, rear = arrival(r, "tyre_fl"), arrival(r, "tyre_rl")
    assert np.max(np.abs(r["tyre_fr", "road.z"])) == 0.0 and np.max(np.abs(r["tyre_rr", "road.z"])) == 0.0
    xs = build.statics["contact_x"]
    speed = np.mean(r["chassis", "speed"][(r.time > front) & (r.time < rear)])
    expected = (xs["fl"] - xs["rl"]) / speed
    print(f"\nbump: front wheel at {front:.4f} s, rear at {rear:.4f} s: delay {rear - front:.4f} s; "
          f"wheelbase over speed {expected:.4f} s")
    assert abs((rear - front) - expected) < 2e-3


# -- ride ---------------------------------------------------------------------------------------

def two_modes(t, p, n_signals):
    """Signals sharing two damped modes: p = (sigma1, omega1, sigma2, omega2, then per signal
    a1, b1, a2, b2, offset), y = sum_k e^(-sigma_k t) (a_k cos omega_k t + b_k sin omega_k t) + c."""
    out = []
    for j in range(n_signals):
        a1, b1, a2, b2, c = p[4 + 5 * j: 9 + 5 * j]
        y = c
        for (sigma, omega), (a, b) in zip(((p[0], p[1]), (p[2], p[3])), ((a1, b1), (a2, b2))):
            y = y + np.exp(-sigma * t) * (a * np.cos(omega * t) + b * np.sin(omega * t))
        out.append(y)
    return out


def fitted_modes(t, signals, guess_hz):
    """Natural frequencies |lambda| / 2 pi (Hz) and damping ratios of the two modes that all
    `signals` (each normalised by its range) share, by least squares from t > 0.05 s (past the
    wheel hop the release also starts)."""
    from scipy.optimize import least_squares
    sel = t > 0.05
    t = t[sel] - t[sel][0]
    ys = [s[sel] / np.ptp(s[sel]) for s in signals]
    p0 = []
    for f, zeta in guess_hz:
        p0 += [zeta * 2 * np.pi * f, 2 * np.pi * f * math.sqrt(1 - zeta ** 2)]
    for y in ys:
        p0 += [y[0] - y[-1], 0.0, 0.0, 0.0, y[-1]]

    def residual(p):
        return np.concatenate([m - y for m, y in zip(two_modes(t, p, len(ys)), ys)])

    lower = [0.0, 0.1, 0.0, 0.1] + [-np.inf] * (len(p0) - 4)  # decaying modes only: no overflow
    p = least_squares(residual, p0, bounds=(lower, np.inf)).x
    modes = []
    for sigma, omega in ((p[0], p[1]), (p[2], p[3])):
        natural = math.hypot(sigma, omega)
        modes.append((natural / (2 * np.pi), sigma / natural))
    return modes


def test_bounce_and_pitch_frequencies_agree_with_the_two_degree_of_freedom_model(ref, runs):
    """Released at 20 m/s along each mode of the reference model, dampers off: both modes
    fitted jointly to the heave and pitch of both releases (shared frequencies and decay
    rates); each natural frequency within 5 % of the 2-DOF model's (undamped, from the ride
    rates). The same fit on the releases with the dampers on gives the damping ratios, reported
    against the model's (dampers linearised at the mean of their bump and rebound rates): with
    damping this heavy (zeta 0.3-0.45) and two modes 0.6 Hz apart, a fitted frequency is not a
    sharp measure, so only the undamped ones are held to 5 %."""
    modes = ref["bounce_pitch"]["modes"]
    guess = [(m["frequency_hz"], 0.05) for m in modes]
    fits = {}
    for label in ("_undamped", ""):
        t = runs[f"ride_bounce{label}"].time
        signals = [runs[f"ride_{m['mode']}{label}"]["chassis", v] for m in modes for v in ("cg.pos.z", "pitch")]
        fits[label] = fitted_modes(t, signals, guess if label else [(m["frequency_hz"], m["zeta"]) for m in modes])
    lines = [f"{m['mode']}: dampers off {f:.3f} Hz (zeta {z0:.3f}), 2-DOF model {m['frequency_hz']:.3f} Hz; "
             f"dampers on: {fd:.3f} Hz, zeta {zd:.3f}, model zeta {m['zeta']:.3f}"
             for m, (f, z0), (fd, zd) in zip(modes, fits["_undamped"], fits[""])]
    print("\n" + "\n".join(lines))
    for m, (f, _) in zip(modes, fits["_undamped"]):
        assert abs(f / m["frequency_hz"] - 1.0) < 0.05, lines


# -- steady circle ------------------------------------------------------------------------------

def steady(result, name, t0):
    c, v = name
    return float(np.mean(result[c, v][result.time >= t0]))


def test_the_roll_gradient_agrees_with_the_roll_centre_model(ref, runs):
    """Against the spring and roll-centre model with the tyres under the whole lateral load
    transfer and the wheels' gyroscopic moment (vehicle.reference, 'roll, in full'); the
    textbook series form, which leaves both out, is printed beside it."""
    r = runs["circle"]
    roll, ay = steady(r, ("chassis", "roll"), 6.0), steady(r, ("chassis", "lateral_acc"), 6.0)
    gradient = math.degrees(roll) / (ay / G)
    expected = ref["roll"]["gradient_full_deg_per_g"]
    print(f"\nsteady circle at {ay / G:.3f} g: roll {math.degrees(roll):.4f} deg, gradient "
          f"{gradient:.3f} deg/g; roll-centre model {expected:.3f} deg/g (series form "
          f"{ref['roll']['gradient_deg_per_g']:.3f} deg/g)")
    assert abs(ay / (0.3 * G) - 1.0) < 0.02  # the driver held the circle
    assert abs(gradient / expected - 1.0) < 0.10


# -- braking ------------------------------------------------------------------------------------

def test_braking_load_transfer_and_pitch(build, ref, runs):
    r = runs["braking"]
    t0 = 1.5
    a = -steady(r, ("chassis", "longitudinal_acc"), t0)
    static_front = r["tyre_fl", "tyre.Fz"][0] + r["tyre_fr", "tyre.Fz"][0]
    front = steady(r, ("tyre_fl", "tyre.Fz"), t0) + steady(r, ("tyre_fr", "tyre.Fz"), t0)
    v = ref["vehicle"]
    expected = v["mass"] * a * v["com_height"] / v["wheelbase"]
    pitch = steady(r, ("chassis", "pitch"), t0) - r["chassis", "pitch"][0]
    expected_pitch = ref["braking"]["pitch"] * a / ref["braking"]["deceleration"]
    print(f"\nbraking at {a / G:.3f} g (front share {ref['braking']['front_share']}): front load "
          f"+{front - static_front:.1f} N, m a h / L = {expected:.1f} N; pitch "
          f"{math.degrees(pitch):.4f} deg nose down, from the ride rates and anti-dive/anti-lift "
          f"{math.degrees(expected_pitch):.4f} deg (without them "
          f"{ref['braking']['pitch_no_anti_deg'] * a / ref['braking']['deceleration']:.4f} deg)")
    assert abs(a / (0.5 * G) - 1.0) < 0.02  # the driver held the deceleration
    assert abs((front - static_front) / expected - 1.0) < 0.05
    assert abs(pitch / expected_pitch - 1.0) < 0.15


# -- every corner, every manoeuvre ----------------------------------------------------------------

def test_every_corner_stays_within_its_stops_and_the_peak_joint_forces(build, runs):
    margins = build.statics["margins"]
    lines, worst = [], []
    for name in MANOEUVRES:
        r = runs[name]
        for c in CORNERS:
            s = r[c, "travel"] - margins[c]["travel"]
            worst.append((name, c, s.min(), s.max()))
            assert s.max() < margins[c]["to_bump_stop"], (name, c, s.max())
            assert -s.min() < margins[c]["to_rebound_stop"], (name, c, s.min())
    joints = sorted({v.rsplit(".", 2)[0] for v in runs["rest"].values["fl"]
                     if ".force." in v and not v.startswith(("chassis.", "tyre."))})
    header = f"{'peak |F| of fl (N)':24}" + "".join(f"{j:>11}" for j in joints)
    lines.append(header)
    for name in MANOEUVRES:
        r = runs[name]
        row = []
        for j in joints:
            f = np.sqrt(sum(r["fl", f"{j}.force.{x}"] ** 2 for x in "xyz"))
            row.append(f.max())
        lines.append(f"{name:24}" + "".join(f"{v:11.0f}" for v in row))
    print("\ntravel used (from static, m): " + "; ".join(f"{n}/{c} {lo:+.4f}..{hi:+.4f}" for n, c, lo, hi in worst if c == "fl"))
    print("\n".join(lines))


# -- coupling, convergence, engines -----------------------------------------------------------------

def test_the_apparent_mass_makes_the_coupling_contract(build, runs):
    """The chassis-corner loop under a Jacobi master (libcosim). Plain lag: the loop gain per
    step is rho(M_rb^-1 M_a), the corners' apparent mass against the body's. With the correction
    (coupling.delay = 1, Jacobi) the linear loop is cancelled. Measured: the step-to-step
    (Nyquist-frequency) oscillation of the chassis accelerations over the bump, |a[n+1] - 2 a[n]
    + a[n-1]| / 4 averaged, with and without the correction."""
    v = build.vehicle
    M_rb = np.zeros((6, 6))
    M_rb[:3, :3] = v.mass * np.eye(3)
    ixx, iyy, izz, ixy, ixz, iyz = v.inertia
    M_rb[3:, 3:] = [[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]
    M_a = np.array(build.statics["apparent_mass"])
    plain = max(abs(np.linalg.eigvals(np.linalg.solve(M_rb, M_a))))

    def nyquist(result, name):
        a = result["chassis", name][result.time <= 1.0 + 1e-9]
        return float(np.mean(np.abs(a[2:] - 2 * a[1:-1] + a[:-2])) / 4)

    names = ("cg.acc.z", "angacc.x", "angacc.y", "angacc.z")
    with_correction = {n: nyquist(runs["bump"], n) for n in names}
    without = {n: nyquist(runs["bump_plain_lag"], n) for n in names}
    print(f"\ncoupling: plain-lag loop gain per step {plain:.3f} (stable: below 1); step-to-step "
          "oscillation over the bump with / without the apparent mass: "
          + ", ".join(f"{n} {with_correction[n]:.3g} / {without[n]:.3g}" for n in names))
    assert plain < 1.0
    for n in names:
        assert with_correction[n] < without[n], n


def errors(result, reference_result, columns):
    """Largest difference at the reference's times (common grid), as a fraction of the peak."""
    t = result.time
    keep = np.isin(np.round(reference_result.time * 1e6), np.round(t * 1e6))
    out = []
    for c, v in columns:
        a = result[c, v]
        b = reference_result[c, v][keep][: len(a)]
        out.append(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12))
    return max(out)


# Smooth signals: the bump throws the front-left wheel off the road, and where it lands the
# tyre forces spike within a few steps, so their peaks differ by the step (they are printed).
CONVERGENCE = [("chassis", "cg.pos.z"), ("chassis", "pitch"), ("chassis", "roll"), ("fl", "travel")]


def test_the_result_converges_as_the_communication_step_shrinks(runs):
    ref_run = runs["bump_0.25ms"]
    first = runs["bump"]
    keep = first.time <= 1.0 + 1e-9
    cut = dataclasses.replace(first, time=first.time[keep],
                              values={c: {v: x[keep] for v, x in d.items()} for c, d in first.values.items()})
    e = {h: errors(r, ref_run, CONVERGENCE) for h, r in ((2.0, runs["bump_2ms"]), (1.0, cut), (0.5, runs["bump_0.5ms"]))}
    orders = [math.log2(e[2.0] / e[1.0]), math.log2(e[1.0] / e[0.5])]
    print("\nbump, against 0.25 ms (fraction of each signal's peak, worst of heave, pitch, roll and "
          "fl travel): " + ", ".join(f"{h} ms {v:.2e}" for h, v in e.items())
          + f"; observed order {orders[0]:.2f}, {orders[1]:.2f}")
    tyre = {h: errors(r, ref_run, [("tyre_fl", "tyre.Fz")]) for h, r in ((2.0, runs["bump_2ms"]), (1.0, cut), (0.5, runs["bump_0.5ms"]))}
    print("fl tyre load (lands after the bump; its peak is a spike): " + ", ".join(f"{h} ms {v:.2e}" for h, v in tyre.items()))
    assert e[2.0] > e[1.0] > e[0.5]
    assert min(orders) > 0.8  # Jacobi coupling: first order


def test_libcosim_and_fmpy_agree(build, runs, tmp_path):
    """Same algorithm (Jacobi), same result; Gauss-Seidel differs at O(h) and converges to it."""
    path = ssp.write_ssp(system(build, MANOEUVRES["bump"]), tmp_path / "bump.ssp")
    rec = outputs(build)
    jacobi = engines.run_fmpy(path, stop_time=0.5, outputs=rec)
    lib = runs["bump"]
    n = len(jacobi.time)
    worst = 0.0
    for c, d in jacobi.values.items():
        for v, x in d.items():
            y = lib[c, v][:n]
            worst = max(worst, np.max(np.abs(x - y)) / max(np.max(np.abs(y)), 1e-12))
    gs = {}
    for h in (1e-3, 0.5e-3):
        p = ssp.write_ssp(system(build, MANOEUVRES["bump"], step_size=h), tmp_path / f"bump_gs_{h}.ssp")
        gs[h] = engines.run_fmpy(p, stop_time=0.5, outputs={k: rec[k] for k in ("chassis", "tyre_fl", "fl")},
                                 algorithm="gauss-seidel")
    diff = {h: errors(gs[h], runs["bump" if h == 1e-3 else "bump_0.5ms"], CONVERGENCE) for h in gs}
    print(f"\nengines: fmpy Jacobi against libcosim, largest difference {worst:.1e} of peak; "
          f"fmpy Gauss-Seidel against libcosim (Jacobi): {diff[1e-3]:.2e} at 1 ms, {diff[0.5e-3]:.2e} at "
          f"0.5 ms (ratio {diff[1e-3] / diff[0.5e-3]:.2f}); real-time factors at 1 ms: libcosim "
          f"{lib.real_time_factor:.3f}, fmpy {jacobi.real_time_factor:.3f}")
    assert worst < 1e-12
    assert 1.4 < diff[1e-3] / diff[0.5e-3] < 2.8


def test_native_corners_give_the_same_vehicle(build, runs, tmp_path):
    """The vehicle with the Python-free corner FMUs (build_vehicle(runtime="native")) runs the
    step steer as with the Python corners: the corners are the same equations compiled, so
    every recorded output agrees to round-off carried through the closed loop."""
    native = build_vehicle(VEHICLE, tmp_path / "vehicle", progress=lambda *a: None, cache=CACHE,
                           runtime="native")
    assert all("/native/" in str(native.fmus[c]) for c in CORNERS)
    path = ssp.write_ssp(system(native, MANOEUVRES["step_steer"]), tmp_path / "step_steer.ssp")
    result = engines.run_libcosim(path, outputs=outputs(build), check=False)
    python = runs["step_steer"]
    worst, where = 0.0, None
    for c, names in outputs(build).items():
        for v in names:
            x, y = result[c, v], python[c, v]
            d = np.max(np.abs(x - y)) / max(np.max(np.abs(y)), 1e-9)
            if d > worst:
                worst, where = d, f"{c}.{v}"
    print(f"\nnative corners against Python corners, step steer in libcosim: largest difference "
          f"{worst:.1e} of peak ({where}); real-time factor {result.real_time_factor:.3f} against "
          f"{python.real_time_factor:.3f}")
    assert worst < 1e-9
