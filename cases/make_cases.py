"""Write the road and spin cases: fmpy input files (CSV) with a JSON sidecar beside each.

    python cases/make_cases.py             # rewrites cases/*.csv and cases/*.json
    python cases/make_cases.py --seed 7    # the random roads of another seed

fmpy's CSV reader takes the first line as the names and every later line as numbers, so each
case's units, settings and stop time are in `<case>.json` (summarised in cases/README.md).

**Rates.** A suspension FMU holds its inputs over a communication step as value + rate x time
(README, "The interface"). Every rate column here is the forward difference of its value
column, the slope of the piecewise-linear signal between two rows:

    dz[k] = (z[k+1] - z[k]) / (t[k+1] - t[k]),    0 on the last row,

so the road the corner sees at the end of a step, z[k] + dz[k] * (t[k+1] - t[k]), is the next
row's z[k+1] (to round-off): the held road is continuous. That holds when every row is a
communication point (communication step = the rows' spacing, `output_interval` in the
sidecar). The last row's rate is 0 because fmpy holds the last row's values after the end of
the file. The rates are computed from the values as written (rounded to 1e-9), so they agree
with what fmpy reads.

Every case is a function of its settings and, for the random roads, of a seed: the same
command writes the same files on every machine (the ISO 8608 generator of `vehicle.road`
draws from `random.Random` seeded by text).
"""

import argparse
import json
import math
import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT / "fmu_src"))

from suspension.model import load_model  # noqa: E402
from vehicle import road as iso_road  # noqa: E402

DT = 1e-3  # s: row spacing of the road cases (the FMUs' default communication step)
SPIN_DT = 1e-2  # s: row spacing of the spin cases (a flat road; the spin is piecewise linear)
DIGITS = 9  # values are written rounded to 1e-9 (m, rad/s): far below anything that matters
SEED = 1  # default seed of the random roads (road.iso.seed)

# The road sweep: log sweep, small enough that every corner's tyre stays on the road.
SWEEP = {"f0": 0.5, "f1": 25.0, "duration": 10.0, "amplitude": 0.002}
# The ISO 8608 roads: the wheel runs along x = V t over the road's whole length.
ISO = {"speed": 20.0, "length": 100.0, "classes": "ABCDE"}
# The smallest static tyre deflection of the shipped models (m): hmmwv_rear's (swing_arm 18.2,
# double_wishbone 19.3, hmmwv_front 15.8 mm). tests/test_cases.py checks it against the core.
LEAST_DEFLECTION = 0.0149
SPEED_100 = 100.0 / 3.6  # m/s

COLUMNS = {
    "time": ("s", "time"),
    "road.z": ("m", "road height under the tyre, world Z"),
    "road.dz": ("m/s", "forward difference of road.z to the next row (0 on the last row)"),
    "wheel.spin": ("rad/s", "wheel spin relative to the upright, positive rolling forward"),
    "wheel.spin_acc": ("rad/s2", "forward difference of wheel.spin to the next row (0 on the last row)"),
}


# -- signals ------------------------------------------------------------------------------

def time_grid(duration, dt):
    """Row times 0, dt, ..., duration (rounded to 1e-9 s so that they print as written)."""
    n = int(round(duration / dt))
    return np.round(np.arange(n + 1) * dt, 9)


def rounded(values):
    """Values as written in the file: rounded to 1e-9, without negative zeros."""
    return np.round(np.asarray(values, dtype=float), DIGITS) + 0.0


def forward_rate(t, y):
    """Slope of the piecewise-linear y(t) from each row to the next; 0 on the last row."""
    rate = np.zeros_like(y)
    rate[:-1] = np.diff(y) / np.diff(t)
    return rate


def half_cosine(t, height, start, length):
    """A half-cosine bump (negative height: a pothole) of `length` seconds from `start`."""
    phase = np.clip((t - start) / length, 0.0, 1.0)
    return height * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))


def log_sweep(t, amplitude, f0, f1, duration):
    """A * sin(phi(t)), the frequency rising exponentially from f0 to f1 over `duration`:
    f(t) = f0 (f1/f0)^(t/T), phi(t) = 2 pi f0 T / ln(f1/f0) ((f1/f0)^(t/T) - 1)."""
    rate = math.log(f1 / f0) / duration
    return amplitude * np.sin(2.0 * np.pi * f0 / rate * np.expm1(rate * t))


def sweep_frequency(t, f0=SWEEP["f0"], f1=SWEEP["f1"], duration=SWEEP["duration"]):
    """Instantaneous frequency (Hz) of the sweep case at time t."""
    return f0 * (f1 / f0) ** (np.asarray(t) / duration)


def iso_road_height(t, road_class, seed, speed, length):
    """Height of the ISO 8608 road of vehicle.road (left track) under a wheel at x = V t; the
    road starts at x = 0, fades in and out over vehicle.road.FADE and is flat outside."""
    road = iso_road.Road({"road.type": iso_road.ISO, "road.iso.class": float(road_class),
                          "road.iso.seed": float(seed), "road.iso.start": 0.0,
                          "road.iso.length": float(length), "road.track": float(iso_road.LEFT)})
    return road.height(speed * t, 0.0)


# -- cases --------------------------------------------------------------------------------

class Case:
    """One case: rows of inputs and its sidecar (units, settings, stop time, which models)."""

    def __init__(self, name, description, t, road, spin=None, settings=None, models=None, seed=None):
        self.name, self.description, self.t = name, description, t
        self.columns = {"time": t, "road.z": rounded(road)}
        self.columns["road.dz"] = forward_rate(t, self.columns["road.z"])
        if spin is not None:
            self.columns["wheel.spin"] = rounded(spin)
            self.columns["wheel.spin_acc"] = forward_rate(t, self.columns["wheel.spin"])
        self.settings = settings or {}
        self.models = models
        self.seed = seed

    def sidecar(self):
        dt = float(self.t[1] - self.t[0])
        return {
            "name": self.name,
            "file": f"{self.name}.csv",
            "description": self.description,
            "stop_time": float(self.t[-1]),
            "row_spacing": dt,
            "output_interval": dt,
            "models": self.models,
            "seed": self.seed,
            "columns": {name: {"unit": COLUMNS[name][0], "meaning": COLUMNS[name][1]} for name in self.columns},
            "rates": ("forward differences of the piecewise-linear signal between rows: "
                      "rate[k] = (value[k+1] - value[k]) / (t[k+1] - t[k]), 0 on the last row; the "
                      "held input is continuous when every row is a communication point"),
            "settings": self.settings,
        }

    def write(self, folder=HERE):
        """Write <name>.csv (names, then numbers, each as the shortest text that reads back
        as the same float) and <name>.json."""
        names = list(self.columns)
        rows = np.column_stack([self.columns[n] for n in names])
        lines = [",".join(f'"{n}"' for n in names)]
        lines += [",".join(repr(float(v)) for v in row) for row in rows]
        (folder / f"{self.name}.csv").write_text("\n".join(lines) + "\n")
        (folder / f"{self.name}.json").write_text(json.dumps(self.sidecar(), indent=2) + "\n")


def setting(value, unit, meaning=None):
    return {"value": value, "unit": unit, **({"meaning": meaning} if meaning else {})}


def bump():
    t = time_grid(1.0, DT)
    return Case("bump_50mm", "50 mm half-cosine bump, 80 ms long from t = 0.2 s (a 0.8 m bump at "
                "36 km/h); wheel not spinning", t, half_cosine(t, 0.05, 0.2, 0.08),
                settings={"height": setting(0.05, "m"), "start": setting(0.2, "s"),
                          "length": setting(0.08, "s")})


def pothole():
    t = time_grid(1.0, DT)
    return Case("pothole_30mm", "30 mm half-cosine pothole, 60 ms long from t = 0.2 s, the wheel "
                "spinning at 36 km/h on a 0.3 m wheel", t, -half_cosine(t, 0.03, 0.2, 0.06),
                spin=np.full_like(t, 10.0 / 0.3),
                settings={"depth": setting(0.03, "m"), "start": setting(0.2, "s"),
                          "length": setting(0.06, "s"), "spin": setting(10.0 / 0.3, "rad/s", "10 m/s on 0.3 m")})


def step():
    t = time_grid(0.5, DT)
    z = np.where(t >= 0.1 + DT / 2, 0.005, 0.0)  # rises over the row interval 0.100 .. 0.101 s
    return Case("step_5mm", "5 mm road step at t = 0.1 s (a ramp over one row, 0.100 .. 0.101 s): "
                "with the chassis fixed the corner rings at its wheel-hop frequency; the tyre stays "
                "on the road (every static tyre deflection is above 14 mm) and no stop is touched",
                t, z, settings={"height": setting(0.005, "m"), "start": setting(0.1, "s"),
                                "rise": setting(DT, "s")})


def sweep():
    t = time_grid(SWEEP["duration"], DT)
    why = ("the tyre leaves the road only when its dynamic deflection exceeds the static one; the "
           f"smallest static tyre deflection of the models is {LEAST_DEFLECTION * 1e3:g} mm "
           "(hmmwv_rear: 6144 N on 411 kN/m), and over the sweep a fixed-chassis corner's tyre "
           "load varies by at most about 2 k_tyre A (near and above wheel hop), i.e. a deflection "
           "change of 4 mm: a margin above 3 (tests/test_cases.py measures it for every model and "
           "asserts that the tyre never leaves the road)")
    return Case("sine_sweep_2mm", f"road sine sweep {SWEEP['f0']:g} -> {SWEEP['f1']:g} Hz (exponential) "
                f"over {SWEEP['duration']:g} s, amplitude {SWEEP['amplitude'] * 1e3:g} mm",
                t, log_sweep(t, **SWEEP),
                settings={"amplitude": setting(SWEEP["amplitude"], "m", why),
                          "f0": setting(SWEEP["f0"], "Hz"), "f1": setting(SWEEP["f1"], "Hz"),
                          "duration": setting(SWEEP["duration"], "s"),
                          "frequency": "f(t) = f0 (f1/f0)^(t/duration); road.z = A sin(2 pi f0 duration "
                                       "/ ln(f1/f0) ((f1/f0)^(t/duration) - 1))"})


def random_road(letter, seed, reach):
    c = "ABCDEFGH".index(letter) + 1
    speed, length = ISO["speed"], ISO["length"]
    t = time_grid(length / speed, DT)
    z = iso_road_height(t, c, seed, speed, length)
    top = float(np.max(rounded(z)))
    beyond = sorted(name for name, s_max in reach.items() if top > s_max)
    description = (f"ISO 8608 class {letter} random road at {speed * 3.6:g} km/h over {length:g} m "
                   f"(vehicle.road, seed {seed}, left track)")
    if beyond:
        description += (f": rises {top * 1e3:.0f} mm above the design road, beyond the reach of "
                        f"{', '.join(beyond)} (the FMU refuses it with fmi2Error naming the limit)")
    return Case(f"iso8608_class_{letter}", description, t, z, seed=seed, settings={
        "class": letter, "road.iso.class": c,
        "G_d(n0)": setting(iso_road.iso_gd0(c), "m^3", "at n0 = 0.1 cycles/m, waviness w = 2"),
        "band": setting(list(iso_road.ISO_BAND), "cycles/m"),
        "speed": setting(speed, "m/s"), "length": setting(length, "m"),
        "fade": setting(iso_road.FADE, "m", "the road fades in and out over this length"),
        "rms": setting(float(np.std(rounded(z))), "m", "of this sample"),
        "standard rms": setting(math.sqrt(iso_road.iso_band_variance(*iso_road.ISO_BAND, c)), "m",
                                "sqrt of the integral of G_d over the band"),
        "max": setting(top, "m"), "min": setting(float(np.min(rounded(z))), "m"),
        "beyond_reach": beyond,
        "reach": {name: setting(s_max, "m", "the model file's [travel] max: a road higher than "
                                "this above the design road is beyond reach") for name, s_max in sorted(reach.items())},
    })


def spin_constant(name, radius):
    t = time_grid(1.0, SPIN_DT)
    spin = SPEED_100 / radius
    return Case(f"spin_constant_{name}", f"{name}: wheel spinning at 100 km/h on its tyre radius "
                f"{radius:g} m ({spin:.4g} rad/s) on a flat road", t, np.zeros_like(t),
                spin=np.full_like(t, spin), models=[name],
                settings={"speed": setting(SPEED_100, "m/s"), "radius": setting(radius, "m", "the model's unloaded tyre radius"),
                          "spin": setting(spin, "rad/s")})


def spin_accelerating(name, radius, rest=0.5, ramp=10.0, hold=0.5):
    t = time_grid(rest + ramp + hold, SPIN_DT)
    top = SPEED_100 / radius
    spin = top * np.clip((t - rest) / ramp, 0.0, 1.0)
    return Case(f"spin_0_100kmh_{name}", f"{name}: wheel at rest for {rest:g} s, then accelerating "
                f"uniformly to 100 km/h on its tyre radius {radius:g} m in {ramp:g} s "
                f"({SPEED_100 / ramp:.3g} m/s2), then {hold:g} s at that speed; flat road",
                t, np.zeros_like(t), spin=spin, models=[name],
                settings={"radius": setting(radius, "m", "the model's unloaded tyre radius"),
                          "rest": setting(rest, "s"), "ramp": setting(ramp, "s"), "hold": setting(hold, "s"),
                          "top spin": setting(top, "rad/s"), "spin_acc": setting(top / ramp, "rad/s2")})


def models():
    """name -> model of every models/*.toml."""
    return {path.stem: load_model(path) for path in sorted((ROOT / "models").glob("*.toml"))}


def all_cases(seed=SEED, model_data=None):
    """Every case, in the order of cases/README.md."""
    model_data = model_data if model_data is not None else models()
    reach = {name: float(m.travel[1]) for name, m in model_data.items()}
    cases = [bump(), pothole(), step(), sweep()]
    cases += [random_road(letter, seed, reach) for letter in ISO["classes"]]
    for name, m in model_data.items():
        cases += [spin_constant(name, m.tyre.radius), spin_accelerating(name, m.tyre.radius)]
    return cases


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=SEED, help=f"seed of the random roads (default {SEED})")
    parser.add_argument("--out", type=pathlib.Path, default=HERE, help="folder to write to (default: cases/)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for case in all_cases(args.seed):
        case.write(args.out)
        print(f"{args.out / case.name}.csv  {case.sidecar()['stop_time']:g} s  {case.description}")


if __name__ == "__main__":
    main()
