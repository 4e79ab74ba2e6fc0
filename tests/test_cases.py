"""The road and spin cases of cases/ (written by cases/make_cases.py) as users run them, and the
physics they show.

- the files: what the generator writes (reproducible from the seed), a sidecar for each, rates
  that are forward differences;
- the road the corner sees is continuous (it was not with the old central differences);
- wheel hop: the 5 mm step rings at sqrt((k_tyre + k_w) / m_eff), k_w and m_eff from the core
  at rest, without a time simulation;
- the sine sweep: the same frequency from the transmissibility;
- the ISO 8608 roads: tyre-load variation and travel used grow with the class, and a road
  beyond a corner's reach is refused with fmi2Error naming the limit;
- FMU = core: every case through fmpy against the core driven directly (swing_arm);
- `fmpy simulate` on the command line for every FMU and case, its output read back.

The FMUs are the session's (conftest.py `fmus`); each (FMU, case) is simulated once by fmpy and
shared by the tests that look at it.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.util import read_csv

from conftest import MODEL_NAMES, corner, model
from suspension_fmu import case_checks
from suspension_fmu.case_checks import (fit_damped_cosine, half_cycle_fits, lock_in, peak,
                                        wheel_hop_prediction)

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
FMPY = str(Path(sys.executable).with_name("fmpy"))
ISO_CLASSES = "ABCD"
CLI_STOP = 0.5  # s: --stop-time of the long cases on the command line


def generator():
    """cases/make_cases.py as a module (cases/ is not a package)."""
    spec = importlib.util.spec_from_file_location("make_cases", CASES / "make_cases.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def sidecar(name):
    return json.loads((CASES / f"{name}.json").read_text())


_ROWS = {}


def rows(name):
    """The case's rows as fmpy reads them (a structured array: time, then the inputs)."""
    if name not in _ROWS:
        _ROWS[name] = read_csv(str(CASES / f"{name}.csv"))
    return _ROWS[name]


def case_names(model_name=None):
    """Every case, or those that apply to a model (a spin case names its model)."""
    names = sorted(p.stem for p in CASES.glob("*.json"))
    return [n for n in names if model_name is None or sidecar(n)["models"] in (None, [model_name])]


def column(result, name):
    return np.asarray(result[name], dtype=float)


_RESULTS = {}


@pytest.fixture(autouse=True, scope="module")
def _forget_results():
    """The cached simulations live as long as this module's tests (a few hundred MB)."""
    yield
    _RESULTS.clear()
    _ROWS.clear()


def fmu_run(fmu, name, stop_time=None):
    """fmpy.simulate_fmu of a case as `fmpy simulate` runs it: the case as input, its stop
    time, output interval = the rows' spacing (every row a communication point). Cached."""
    side = sidecar(name)
    stop = side["stop_time"] if stop_time is None else stop_time
    key = (str(fmu.dir), name, stop)
    if key not in _RESULTS:
        _RESULTS[key] = simulate_fmu(str(fmu.dir), input=rows(name), stop_time=stop,
                                     output_interval=side["output_interval"])
    return _RESULTS[key]


# -- the files ------------------------------------------------------------------------------

def test_case_files_are_what_the_generator_writes(tmp_path):
    """`python cases/make_cases.py` reproduces every shipped file byte for byte (the random
    roads from their seed), and every CSV has its sidecar."""
    generator().main(["--out", str(tmp_path)])
    written = sorted(p.name for p in tmp_path.iterdir())
    shipped = sorted(p.name for p in CASES.iterdir() if p.suffix in (".csv", ".json"))
    assert written == shipped
    for name in written:
        assert (tmp_path / name).read_bytes() == (CASES / name).read_bytes(), name
    for name in case_names():
        side = sidecar(name)
        assert side["file"] == f"{name}.csv"
        assert list(rows(name).dtype.names) == list(side["columns"])
        assert rows(name)["time"][-1] == side["stop_time"]
        assert np.allclose(np.diff(rows(name)["time"]), side["row_spacing"], rtol=1e-9, atol=0)


@pytest.mark.parametrize("value, rate", [("road.z", "road.dz"), ("wheel.spin", "wheel.spin_acc")])
def test_rates_are_forward_differences_of_the_values(value, rate):
    """value[k] + rate[k] (t[k+1] - t[k]) = value[k+1] to round-off, rate 0 on the last row."""
    seen = 0
    for name in case_names():
        r = rows(name)
        if value not in r.dtype.names:
            continue
        seen += 1
        t, v, d = r["time"], r[value], r[rate]
        end = v[:-1] + d[:-1] * np.diff(t)
        assert np.max(np.abs(end - v[1:])) <= 1e-12 * max(1.0, np.max(np.abs(v))), name
        assert d[-1] == 0.0
    assert seen >= 2


def test_the_smallest_static_tyre_deflection_is_the_one_the_sweep_amplitude_is_set_against():
    """make_cases.LEAST_DEFLECTION (the sweep amplitude's argument) is no larger than any
    model's static tyre deflection (static tyre load / tyre rate, from the core), and is the
    smallest of them to 0.1 mm."""
    least = generator().LEAST_DEFLECTION
    deflections = {path.stem: corner(path.stem).static_tyre_load / model(path.stem).tyre.stiffness
                   for path in sorted((ROOT / "models").glob("*.toml"))}
    assert min(deflections.values()) >= least, deflections
    assert min(deflections.values()) - least < 1e-4, deflections


# -- the road the corner sees ---------------------------------------------------------------

def central_difference_case(name):
    """The case with road.dz as the old files had it (numpy's central difference)."""
    r = rows(name)
    old = np.array(r, copy=True)
    old["road.dz"] = np.gradient(r["road.z"], r["time"], edge_order=2)
    return old


def road_jumps(result, r):
    """|road the corner holds at the end of each step - the next row's road|, m: the FMU's
    tyre.contact.z after a step is where value + rate x step took the road."""
    seen = column(result, "tyre.contact.z")
    return np.abs(seen[1:] - r["road.z"][1:len(seen)])


@pytest.mark.parametrize("name", ["bump_50mm", "pothole_30mm"])
def test_the_road_the_corner_sees_is_continuous(fmus, name):
    """Through the FMU (fmpy, output interval = the rows' spacing): at the end of every step
    the held road z + dz h is the next row's z (1e-12 m). With the old central differences the
    same road jumps at every step (77 um on the 50 mm bump), so this test can fail. (The
    command-line test checks the same for every case and model.)"""
    fmu = fmus["swing_arm"]
    stop = sidecar(name)["stop_time"]
    jumps = road_jumps(fmu_run(fmu, name), rows(name))
    assert jumps.max() <= 1e-12, jumps.max()
    old = central_difference_case(name)
    old_result = simulate_fmu(str(fmu.dir), input=old, stop_time=stop,
                              output_interval=sidecar(name)["output_interval"])
    old_jumps = road_jumps(old_result, old)
    print(f"\n{name}: largest road jump per step {jumps.max():.2e} m (forward differences), "
          f"{old_jumps.max():.2e} m (central differences)")
    assert old_jumps.max() > 1e-6


# -- wheel hop --------------------------------------------------------------------------------

@pytest.mark.parametrize("name", MODEL_NAMES)
def test_wheel_hop_frequency_and_damping_from_the_5mm_step(fmus, name):
    """The 5 mm road step (cases/step_5mm) through the FMU, chassis fixed, built-in tyre: the
    tyre stays on the road and no stop is touched; the wheel rings at f_n =
    sqrt((k_tyre + k_w) / m_eff) / 2 pi of the core at the static travel, within 3 %.

    The damper is asymmetric (rebound about twice bump): its rate switches at every extremum of
    the travel, where the travel rate changes sign. Between two extrema the corner is a linear
    damped oscillator, so each half-cycle is fitted with its own damped cosine (the end value
    is the core's static travel); its w_n = sqrt(w_d^2 + sigma^2) is the undamped frequency of
    the same mode and zeta = sigma / w_n that direction's damping ratio. One damped cosine over
    the whole decay misfits both (printed: its w_n is 6-9 % low)."""
    side = sidecar("step_5mm")
    h = side["settings"]["height"]["value"]
    start = side["settings"]["start"]["value"] + side["settings"]["rise"]["value"]
    p = wheel_hop_prediction(lambda **kw: corner(name, **kw), h)
    r = fmu_run(fmus[name], "step_5mm")
    t, s, rate = column(r, "time"), column(r, "travel"), column(r, "travel_rate")
    assert np.min(column(r, "tyre.force.z")) > 0.0, "the tyre left the road"
    bump_stop, rebound_stop = p["stops"]
    length = column(r, f"{p['spring']}.length")
    assert np.all(length > bump_stop.length) and np.all(length < rebound_stop.length), "a stop was touched"

    fits = half_cycle_fits(t, s, rate, start, p)
    after = t >= start
    whole = fit_damped_cosine(t[after], s[after], p["travel"], p["w_n"], 0.4 * p["w_n"])

    print(f"\n{name}: static travel {p['travel'] * 1e3:.3f} mm, m_eff {p['m_eff']:.3f} kg, "
          f"k_w {p['k_w']:.0f} N/m (k_spring MR^2 {p['k_spring_mr2']:.0f}), k_tyre {p['k_t']:.0f} N/m: "
          f"predicted f_n {p['f_n']:.3f} Hz")
    for direction, label in ((1, "bump"), (-1, "rebound")):
        for w_n, z, rms in fits[direction]:
            print(f"  {label:8s} half-cycle: f_n {w_n / (2 * math.pi):.3f} Hz ({w_n / p['w_n'] - 1:+.2%}), "
                  f"zeta {z:.3f} (predicted {p['zeta_' + label]:.3f}), rms residual {rms * 1e6:.2f} um")
    print(f"  one damped cosine over the whole decay: f_n {whole[0] / (2 * math.pi):.3f} Hz "
          f"({whole[0] / p['w_n'] - 1:+.2%}), zeta {whole[1]:.3f}")
    print(f"  bump/rebound damping ratio {p['zeta_bump']:.3f} / {p['zeta_rebound']:.3f} "
          f"(rebound {p['c_rebound'] / p['c_bump']:.2f}x bump at the wheel, tyre damping included)")
    for direction in (1, -1):
        assert fits[direction], f"no {'bump' if direction > 0 else 'rebound'} half-cycle"
        for w_n, z, _ in fits[direction]:
            assert abs(w_n / p["w_n"] - 1.0) <= 0.03, (direction, w_n / (2 * math.pi), p["f_n"])
            predicted = p["zeta_bump"] if direction > 0 else p["zeta_rebound"]
            assert abs(z / predicted - 1.0) <= 0.05, (direction, z, predicted)


# -- the sine sweep ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", MODEL_NAMES)
def test_sweep_transmissibility_shows_the_wheel_hop_frequency(fmus, name):
    """The road sine sweep (cases/sine_sweep_2mm) through the FMU, chassis fixed. From the
    travel X and the road Z at the sweep frequency (lock-in over 6 cycles):

    - the tyre stays on the road, with the margin the case's amplitude is argued from: the
      static tyre deflection is more than 3x the largest change of tyre load / k_tyre;
    - the dynamic stiffness D = (k_tyre + i w c_tyre) Z / X = k_tyre + k_w - m_eff w^2 + i w c of
      the wheel-hop mode: Re D = 0 at the predicted f_n within 3 % (independent of the damping;
      the lock-in averages over a window in which the frequency changes by about 15 %);
    - |X / Z| peaks where the linear model with the mean of bump and rebound damping (the
      fundamental of an asymmetric damper) puts its peak, within 5 %. The peak lies 15-30 %
      below f_n (about f_n sqrt(1 - 2 zeta^2) with zeta 0.4-0.5: the wheel-hop mode is heavily
      damped), and it is flat: the linear |X / Z| changes by less than 1 % within +-5 % of its
      frequency, so small amplitude errors of the lock-in move it that far: hence the wider
      tolerance."""
    gen = generator()
    side = sidecar("sine_sweep_2mm")
    A = side["settings"]["amplitude"]["value"]
    f0, f1, duration = (side["settings"][k]["value"] for k in ("f0", "f1", "duration"))
    p = wheel_hop_prediction(lambda **kw: corner(name, **kw), 0.0)
    r = fmu_run(fmus[name], "sine_sweep_2mm")
    t, s, fz = column(r, "time"), column(r, "travel"), column(r, "tyre.force.z")
    rate = math.log(f1 / f0) / duration
    phase = 2.0 * np.pi * f0 / rate * np.expm1(rate * t)
    frequency = gen.sweep_frequency(t, f0, f1, duration)

    static = fz[0]
    margin = static / np.max(np.abs(fz - static))  # static deflection / largest change of it
    assert np.min(fz) > 0.0 and margin > 3.0, (np.min(fz), margin)

    centres = np.exp(np.linspace(math.log(1.0), math.log(24.0), 400))
    X = lock_in(t, s - p["travel"], phase, frequency, centres) / A
    F = lock_in(t, fz, phase, frequency, centres) / (p["k_t"] * A)
    w = 2.0 * np.pi * centres
    D = (p["k_t"] + 1j * w * p["c_t"]) / X
    k = np.nonzero((D.real[:-1] > 0) & (D.real[1:] <= 0))[0]
    assert len(k) == 1, "Re D should cross zero once"
    k = k[0]
    f_zero = centres[k] - D.real[k] * (centres[k + 1] - centres[k]) / (D.real[k + 1] - D.real[k])
    c_measured = float(np.interp(f_zero, centres, D.imag / w))

    c_mean = 0.5 * (p["c_bump"] + p["c_rebound"])
    wf = 2.0 * np.pi * np.exp(np.linspace(math.log(1.0), math.log(24.0), 4000))
    linear = np.abs((p["k_t"] + 1j * wf * p["c_t"]) / (p["k_t"] + p["k_w"] - p["m_eff"] * wf ** 2 + 1j * wf * c_mean))
    f_peak_linear = float(wf[np.argmax(linear)] / (2 * np.pi))
    f_peak = peak(centres, np.abs(X))

    print(f"\n{name}: predicted f_n {p['f_n']:.3f} Hz; Re D = 0 at {f_zero:.3f} Hz "
          f"({f_zero / p['f_n'] - 1:+.2%}); damping there Im D / w = {c_measured:.0f} N s/m "
          f"(mean of bump and rebound, tyre included: {c_mean:.0f})")
    print(f"  |X/Z| peaks at {f_peak:.3f} Hz, {np.abs(X).max():.3f} (linear model: {f_peak_linear:.3f} Hz, "
          f"{linear.max():.3f}); tyre load |dF| / (k_tyre A) at most {np.abs(F).max():.3f} "
          f"(at {centres[np.argmax(np.abs(F))]:.2f} Hz); least tyre load {np.min(fz):.0f} N of "
          f"{static:.0f} N static: deflection margin {margin:.1f}")
    assert abs(f_zero / p["f_n"] - 1.0) <= 0.03
    assert abs(f_peak / f_peak_linear - 1.0) <= 0.05


# -- the ISO 8608 random roads ----------------------------------------------------------------

@pytest.mark.parametrize("name", MODEL_NAMES)
def test_random_roads_tyre_load_and_travel_grow_with_the_class(fmus, name):
    """Classes A-D through the FMU, chassis fixed: the RMS variation of the tyre load and the
    travel used (max - min) grow with the class; printed per class."""
    rms_load, used = [], []
    print(f"\n{name}: class, road rms (mm), tyre load rms variation (N), travel used (mm), travel rms (mm)")
    for letter in ISO_CLASSES:
        case = f"iso8608_class_{letter}"
        r = fmu_run(fmus[name], case)
        fz, s = column(r, "tyre.force.z"), column(r, "travel")
        assert np.all(np.isfinite(fz)) and np.all(np.isfinite(s))
        rms_load.append(float(np.std(fz)))
        used.append(float(np.ptp(s)))
        print(f"  {letter}  {sidecar(case)['settings']['rms']['value'] * 1e3:6.2f}  {rms_load[-1]:8.1f}  "
              f"{used[-1] * 1e3:7.2f}  {np.std(s) * 1e3:6.2f}")
    assert all(b > a for a, b in zip(rms_load, rms_load[1:])), rms_load
    assert all(b > a for a, b in zip(used, used[1:])), used


@pytest.mark.parametrize("name", [n for n in MODEL_NAMES
                                  if n in sidecar("iso8608_class_E")["settings"]["beyond_reach"]])
def test_a_road_beyond_reach_is_refused_with_the_limit_named(fmus, name, capsys):
    """Class E rises above what swing_arm and double_wishbone reach: fmpy gets fmi2Error from
    fmi2SetReal at the first row beyond reach (no crash, no result past it), and the FMU's
    message names the road, the variable's value and the limit."""
    case = "iso8608_class_E"
    reach = sidecar(case)["settings"]["reach"][name]["value"]
    z = rows(case)["road.z"]
    first = int(np.nonzero(z > reach)[0][0])
    with pytest.raises(FMICallException) as refused:
        simulate_fmu(str(fmus[name].dir), input=rows(case), stop_time=sidecar(case)["stop_time"],
                     output_interval=sidecar(case)["output_interval"])
    assert "fmi2SetReal" in str(refused.value)
    log = capsys.readouterr().out
    assert f"fmi2SetReal(road.z = {z[first]:.6g}" in log, log[-2000:]
    assert f"beyond the reach of the mechanism (max travel {reach:.6g} m)" in log, log[-2000:]


# -- FMU = core -------------------------------------------------------------------------------

def core_run(name, case, stop_time):
    """`suspension.corner.Corner` driven as fmpy drives the FMU (case_checks.core_run). Returns
    (rows of outputs, the time of a refused input or None)."""
    return case_checks.core_run(corner(name), rows(case), stop_time, sidecar(case)["output_interval"])


@pytest.mark.parametrize("case", case_names("swing_arm"))
def test_fmu_gives_the_cores_outputs_for_every_case(fmus, case):
    """swing_arm, every case: fmpy through the FMU and the core driven directly with the same
    inputs and the same hold agree to 1e-12 of each output's peak; a road beyond reach is
    refused by both at the same communication point."""
    fmu = fmus["swing_arm"]
    stop = sidecar(case)["stop_time"]
    core_rows, refused_at = core_run("swing_arm", case, stop)
    positions = [corner("swing_arm").output_names.index(n) for n in fmu.outputs]
    core_rows = core_rows[:, positions]
    if refused_at is not None:
        assert "swing_arm" in sidecar(case)["settings"].get("beyond_reach", [])
        finished = []
        with pytest.raises(FMICallException):
            simulate_fmu(str(fmu.dir), input=rows(case), stop_time=stop,
                         output_interval=sidecar(case)["output_interval"],
                         step_finished=lambda time, recorder: finished.append(time) or True)
        assert math.isclose(finished[-1], refused_at), (finished[-1], refused_at)
        return
    r = fmu_run(fmu, case)
    fmu_rows = np.column_stack([column(r, n) for n in fmu.outputs])
    assert fmu_rows.shape == core_rows.shape
    peak_values = np.max(np.abs(core_rows), axis=0)
    error = np.abs(fmu_rows - core_rows)
    worst = int(np.argmax(error.max(axis=0) / np.maximum(peak_values, 1e-300)))
    assert np.all(error <= 1e-12 * peak_values), (fmu.outputs[worst], error.max(axis=0)[worst], peak_values[worst])


# -- the command line users take --------------------------------------------------------------

def cli_run(fmu, case, folder):
    """`fmpy simulate <fmu> --input-file <case> ...` in a child process: the short cases for
    their whole stop time, the long ones (more than 2000 rows) for CLI_STOP; a case expected to
    be refused up to just past its first row beyond reach. Returns (case, stop, process, output file)."""
    side = sidecar(case)
    stop = side["stop_time"]
    if stop / side["row_spacing"] > 2000:
        stop = CLI_STOP
    name = fmu.name
    if name in side["settings"].get("beyond_reach", []):
        reach = side["settings"]["reach"][name]["value"]
        stop = float(rows(case)["time"][np.nonzero(rows(case)["road.z"] > reach)[0][0]]) + 0.01
    out = folder / f"{name}_{case}.csv"
    process = subprocess.run([FMPY, "simulate", str(fmu.path), "--input-file", str(CASES / f"{case}.csv"),
                              "--stop-time", repr(stop), "--output-interval", repr(side["output_interval"]),
                              "--output-file", str(out)], capture_output=True, text=True, timeout=300)
    return case, stop, process, out


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_fmpy_command_line_simulates_every_case(fmus, name, tmp_path):
    """What users type (README, "Using an FMU"), for every case of the model, two at a time:
    the output CSV has the time and every output, all finite, the expected number of rows, and
    the road the corner saw (tyre.contact.z) equal to the case's road.z at those times (1e-12 m).
    A road beyond reach ends with a non-zero exit and the FMU's message naming the limit."""
    fmu = fmus[name]
    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(lambda case: cli_run(fmu, case, tmp_path), case_names(name)))
    for case, stop, process, out in runs:
        side = sidecar(case)
        if name in side["settings"].get("beyond_reach", []):
            assert process.returncode != 0 and not out.exists(), case
            assert "[ERROR] fmi2SetReal(road.z = " in process.stdout, process.stdout[-2000:]
            assert "beyond the reach of the mechanism (max travel" in process.stdout
            continue
        assert process.returncode == 0, (case, process.stdout[-2000:], process.stderr[-2000:])
        result = read_csv(str(out))
        assert list(result.dtype.names) == ["time"] + fmu.outputs, case
        assert len(result) == round(stop / side["output_interval"]) + 1, case
        for n in result.dtype.names:
            assert np.all(np.isfinite(result[n])), (case, n)
        road = np.interp(result["time"], rows(case)["time"], rows(case)["road.z"])
        assert np.max(np.abs(result["tyre.contact.z"] - road)) <= 1e-12, case
