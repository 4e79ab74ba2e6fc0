"""Cost of one 1 ms communication step, core and FMU, against an empty pythonfmu FMU.

    python benchmarks/bench_step.py [--steps N] [--models swing_arm ...]

All figures come from one run on this machine: compare the ratios, not the absolute times.
Core: one `Corner.advance` of 1 ms (and the internal steps it took), one `evaluate` (all
reactions). FMU: `fmpy.simulate_fmu` with 1 ms steps recording every output, and a bare
co-simulation loop (fmpy's FMU2Slave: doStep, then getReal of all outputs, or of the six
chassis coupling outputs). The empty FMU is a pythonfmu slave with one output and a do_step
that does nothing, packaged the same way (pythonfmu, the project's shim).
"""

import argparse
import faulthandler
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


def best(fn, repeats=3):
    """Smallest of a few timings: the least disturbed by other load."""
    return min(fn() for _ in range(repeats))


def core_figures(path, steps):
    corner = Corner(load_model(path))
    corner.set_input("road_z", 0.01)
    internal = []

    def advance():
        t0 = time.perf_counter()
        for _ in range(steps):
            internal.append(corner.advance(corner.t + 1e-3))
        return (time.perf_counter() - t0) / steps

    def evaluate():
        t0 = time.perf_counter()
        for _ in range(steps):
            corner.set_state(rate=corner.sd)  # forget the cached outputs
            corner.output_values()
        return (time.perf_counter() - t0) / steps

    return best(advance), best(evaluate), float(np.mean(internal))


def build_empty(folder):
    script = folder / "empty.py"
    script.write_text(EMPTY)
    from pythonfmu import FmuBuilder
    raw = FmuBuilder.build_FMU(script, dest=folder / "raw")
    sys.path.remove(str(folder))  # the builder leaves the script's folder on sys.path
    sys.modules.pop("empty", None)
    unpacked = folder / "empty"
    with zipfile.ZipFile(raw) as z:
        z.extractall(unpacked)
    native.install_shim(unpacked, "empty", guid=fmpy.read_model_description(str(unpacked)).guid,
                        real_variables=1)
    fmu = folder / "empty.fmu"
    shutil.make_archive(str(fmu.with_suffix("")), "zip", unpacked)
    fmu.with_suffix(".zip").rename(fmu)
    return fmu


def simulate_figure(fmu, steps):
    """Per-step cost of simulate_fmu without its start-up: (T(2N) - T(N)) / N; and the start-up."""
    def run(n):
        def timed():
            t0 = time.perf_counter()
            fmpy.simulate_fmu(fmu, stop_time=n * 1e-3, step_size=1e-3, output_interval=1e-3)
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
        header = (f"{'model':16} {'core step':>10} {'internal':>8} {'reactions':>10} "
                  f"{'simulate_fmu':>13} {'start-up':>9} {'x empty':>8} {'x realtime':>10} "
                  f"{'loop all':>9} {'loop 6':>8} {'x empty':>8} {'outputs':>7}")
        print(header)
        print("-" * len(header))
        for name in args.models:
            path = ROOT / "models" / f"{name}.toml"
            core_step, core_eval, internal = core_figures(path, args.steps)
            fmu = fmus[name]
            sim, start = simulate_figure(fmu, args.steps)
            loop_all, loop_couple, n_out = loop_figures(fmu, args.steps)
            print(f"{name:16} {core_step * us:8.1f}us {internal:8.1f} {core_eval * us:8.1f}us "
                  f"{sim * us:11.1f}us {start * 1e3:7.0f}ms {sim / e_sim:8.2f} {1e-3 / sim:10.1f} "
                  f"{loop_all * us:7.1f}us {loop_couple * us:6.1f}us {loop_couple / e_all:8.2f} {n_out:7d}",
                  flush=True)
    print("\ncore step: Corner.advance by 1 ms; internal: Runge-Kutta steps per 1 ms; reactions: "
          "Corner.output_values (all outputs).\nsimulate_fmu: fmpy, 1 ms steps, every output recorded, "
          "start-up (extract, instantiate, initialize) apart; x realtime: simulated seconds per "
          "wall-clock second.\nloop all / loop 6: doStep + getReal "
          "of all outputs / of the 6 chassis coupling outputs; x empty: loop 6 over the empty FMU's loop.")


if __name__ == "__main__":
    main()
