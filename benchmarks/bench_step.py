"""Cost of one 1 ms communication step, core and FMU, against an empty pythonfmu FMU.

    python benchmarks/bench_step.py [--steps N] [--models swing_arm ...]

All figures come from one run on this machine: compare the ratios, not the absolute times.
Core: one `Corner.advance` of 1 ms (and the internal steps it took), one `evaluate` (all
reactions). Three motions: `heave` (a road step on a level chassis that only translates: the
case of the heave-only interface before the 6-DOF one), `6dof` (a chassis turning at 0.5 rad/s
with centripetal acceleration and rolling sinusoidally, a spinning wheel), `steer` (steered
models: the 6dof motion plus a rack sine). FMU: `fmpy.simulate_fmu` with 1 ms steps recording every output, and a bare
co-simulation loop (fmpy's FMU2Slave: doStep, then getReal of all outputs, or of the six
chassis coupling outputs). The empty FMU is a pythonfmu slave with one output and a do_step
that does nothing, packaged the same way (pythonfmu, the project's shim).
"""

import argparse
import contextlib
import faulthandler
import os
import pathlib
import shutil
import sys
import tempfile
import time
import zipfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fmu_src"))

import fmpy  # noqa: E402
import numpy as np  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

from suspension import Corner, load_model  # noqa: E402
from suspension_fmu import native  # noqa: E402
from suspension_fmu.build import build_fmu  # noqa: E402

EMPTY = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class empty(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''
COUPLING = [f"chassis.{q}.{c}" for q in ("force", "moment") for c in "xyz"]


HOT_SWITCH = "SUSPENSION_FMU_HOT"  # "0" at fmi2Instantiate: a Python FMU without its hot path


@contextlib.contextmanager
def environment(values):
    """os.environ with `values` set (FMUs read SUSPENSION_FMU_HOT when instantiated)."""
    before = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def best(fn, repeats=3):
    """Smallest of a few timings: the least disturbed by other load."""
    return min(fn() for _ in range(repeats))


def motion(case, t):
    """Core inputs of a benchmark case at time t (the FMU gets the same through an input file)."""
    if case == "heave":
        return {"road_z": 0.01}
    w = 2.0 * np.pi * 1.5
    values = {"road_z": 0.01, "spin": 60.0, "vel_x": 20.0, "acc_y": 10.0, "angvel_z": 0.5,
              "roll": 0.02 * np.sin(w * t), "angvel_x": 0.02 * w * np.cos(w * t),
              "angacc_x": -0.02 * w * w * np.sin(w * t)}
    if case == "steer":
        ws = 2.0 * np.pi * 0.5
        values.update(rack=0.02 * np.sin(ws * t), rack_v=0.02 * ws * np.cos(ws * t),
                      rack_a=-0.02 * ws * ws * np.sin(ws * t))
    return values


FMU_NAMES = {"road_z": "road.z", "spin": "wheel.spin", "vel_x": "chassis.vel.x", "acc_y": "chassis.acc.y",
             "angvel_z": "chassis.angvel.z", "roll": "chassis.roll", "angvel_x": "chassis.angvel.x",
             "angacc_x": "chassis.angacc.x", "rack": "steering.rack", "rack_v": "steering.rack_v",
             "rack_a": "steering.rack_a"}


def input_signals(case, steps):
    """fmpy input: one row per 1 ms communication point."""
    t = np.arange(2 * steps + 2) * 1e-3
    rows = [motion(case, tk) for tk in t]
    names = list(rows[0])
    data = np.zeros(len(t), dtype=[("time", float)] + [(FMU_NAMES[n], float) for n in names])
    data["time"] = t
    for n in names:
        data[FMU_NAMES[n]] = [r[n] for r in rows]
    return data


def core_figures(corner, case, steps):
    internal = []

    def advance():
        t0 = time.perf_counter()
        for _ in range(steps):
            corner.set_inputs(motion(case, corner.t))
            internal.append(corner.advance(corner.t + 1e-3))
        return (time.perf_counter() - t0) / steps

    def evaluate():
        t0 = time.perf_counter()
        for _ in range(steps):
            corner.set_state(rate=corner.sd)  # forget the cached outputs
            corner.output_values()
        return (time.perf_counter() - t0) / steps

    return best(advance), best(evaluate), float(np.mean(internal))


def build_empty(folder, source=EMPTY, outputs=1, name="empty"):
    """The empty pythonfmu FMU (`source`: its slave script, class `name`, with `outputs` Real
    variables). Each empty FMU of one process needs its own name: pythonfmu imports the slave
    module by that name, and a second import would find the first."""
    script = folder / f"{name}.py"
    script.write_text(source)
    from pythonfmu import FmuBuilder
    raw = FmuBuilder.build_FMU(script, dest=folder / "raw")
    sys.path.remove(str(folder))  # the builder leaves the script's folder on sys.path
    sys.modules.pop(name, None)
    unpacked = folder / name
    with zipfile.ZipFile(raw) as z:
        z.extractall(unpacked)
    native.install_shim(unpacked, name, guid=fmpy.read_model_description(str(unpacked)).guid,
                        real_variables=outputs)
    fmu = folder / f"{name}.fmu"
    shutil.make_archive(str(fmu.with_suffix("")), "zip", unpacked)
    fmu.with_suffix(".zip").rename(fmu)
    return fmu


def simulate_figure(fmu, steps, case=None):
    """Per-step cost of simulate_fmu without its start-up: (T(2N) - T(N)) / N; and the start-up."""
    signals = input_signals(case, steps) if case else None

    def run(n):
        def timed():
            t0 = time.perf_counter()
            fmpy.simulate_fmu(fmu, stop_time=n * 1e-3, step_size=1e-3, output_interval=1e-3, input=signals)
            return time.perf_counter() - t0
        return best(timed)
    short, long = run(steps), run(2 * steps)
    per_step = (long - short) / steps
    return per_step, short - steps * per_step


def loop_figures(fmu, steps):
    md = fmpy.read_model_description(fmu)
    folder = fmpy.extract(fmu)
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    names = {v.name: v.valueReference for v in md.modelVariables}
    coupling = [names[n] for n in COUPLING if n in names] or outputs[:1]
    slave = FMU2Slave(guid=md.guid, unzipDirectory=folder,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    t = [0.0]

    def loop(vrs):
        def run():
            t0 = time.perf_counter()
            for _ in range(steps):
                slave.doStep(t[0], 1e-3)
                t[0] += 1e-3
                slave.getReal(vrs)
            return (time.perf_counter() - t0) / steps
        return run

    figures = best(loop(outputs)), best(loop(coupling)), len(outputs)
    slave.terminate()
    slave.freeInstance()
    shutil.rmtree(folder, ignore_errors=True)
    return figures


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--models", nargs="*", default=["swing_arm", "double_wishbone", "hmmwv_front"])
    args = parser.parse_args()
    us = 1e6
    with tempfile.TemporaryDirectory(prefix="bench_") as tmp:
        tmp = pathlib.Path(tmp)
        print("building the FMUs ...", flush=True)
        # Build everything first (the empty FMU with pythonfmu's builder, which imports its
        # slave script into this process: not while a pythonfmu instance is live).
        empty = build_empty(tmp)
        fmus = {name: build_fmu(ROOT / "models" / f"{name}.toml", tmp, progress=lambda *a: None)
                for name in args.models}
        e_sim, e_start = simulate_figure(empty, args.steps)
        e_all, e_couple, _ = loop_figures(empty, args.steps)
        print(f"\nempty pythonfmu FMU: simulate_fmu {e_sim * us:7.1f} us/step (start-up {e_start * 1e3:.0f} ms), "
              f"bare loop {e_all * us:6.1f} us/step (doStep + getReal of its 1 output)\n")
        header = (f"{'model':16} {'case':6} {'core step':>10} {'internal':>8} {'reactions':>10} "
                  f"{'simulate_fmu':>13} {'start-up':>9} {'x empty':>8} {'x realtime':>10} "
                  f"{'loop all':>9} {'loop 6':>8} {'x empty':>8} {'outputs':>7}")
        print(header)
        print("-" * len(header))
        for name in args.models:
            model = load_model(ROOT / "models" / f"{name}.toml")
            corner = Corner(model)
            fmu = fmus[name]
            loop_all, loop_couple, n_out = loop_figures(fmu, args.steps)
            cases = ["heave", "6dof"] + (["steer"] if corner.steered else [])
            base = None
            for case in cases:
                corner = Corner(model, tables=corner.tables)
                core_step, core_eval, internal = core_figures(corner, case, args.steps)
                sim, start = simulate_figure(fmu, args.steps, case)
                base = base or sim
                loops = (f"{loop_all * us:7.1f}us {loop_couple * us:6.1f}us {loop_couple / e_all:8.2f} {n_out:7d}"
                         if case == "heave" else f"{'x heave ' + format(sim / base, '.2f'):>34}")
                print(f"{name:16} {case:6} {core_step * us:8.1f}us {internal:8.1f} {core_eval * us:8.1f}us "
                      f"{sim * us:11.1f}us {start * 1e3:7.0f}ms {sim / e_sim:8.2f} {1e-3 / sim:10.1f} {loops}",
                      flush=True)
    print("\ncore step: Corner.advance by 1 ms; internal: Runge-Kutta steps per 1 ms; reactions: "
          "Corner.output_values (all outputs).\nsimulate_fmu: fmpy, 1 ms steps, every output recorded, "
          "start-up (extract, instantiate, initialize) apart; x realtime: simulated seconds per "
          "wall-clock second.\nloop all / loop 6: doStep + getReal "
          "of all outputs / of the 6 chassis coupling outputs; x empty: loop 6 over the empty FMU's loop;\n"
          "x heave: simulate_fmu per step of the case over the heave case's (the cost of the chassis-motion "
          "and steering terms).")


if __name__ == "__main__":
    main()
