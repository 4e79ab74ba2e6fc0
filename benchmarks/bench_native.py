"""The compiled step against the Python step, side by side in one run (issue 10's figures).

    python benchmarks/bench_native.py [--steps N] [--models swing_arm ...]

All figures come from one run on this machine: compare the ratios, not the absolute times.
For each model and motion (`heave`, `6dof`, `steer`: benchmarks/bench_step.py's), both paths:

- core: one `Corner.advance` of 1 ms and one `output_values` (all outputs);
- FMU, `fmpy.simulate_fmu` with 1 ms steps recording every output, per step;
- FMU, the master loop: doStep, then getReal of what a vehicle master reads (the chassis
  resultant and the wheel state, 30 values), per step;
- the empty pythonfmu FMU (bench_step.py's) in the same loop, and an empty FMU with as many
  outputs as the model in simulate_fmu: the floors the issue's goals are ratios to;
- threads: two corners (core) and two FMU instances, each stepped on its own thread, against
  one alone (ratio of wall times; 1.0 is perfect parallelism, 2.0 none): from Python threads
  through fmpy (whose wrapper holds the GIL around every call, so this is fmpy's floor too),
  and from C threads (benchmarks/thread_host.c, compiled here with cc: a master as libcosim or
  a commercial tool is, the goal's figure).

Four builds or setups per model (the `step` column):

- `py`: the Python step, the same build without the compiled step (build_fmu(compiled_step=
  False)): what every FMU was before issue 10;
- `C`: the default Python FMU with its hot path switched off (SUSPENSION_FMU_HOT=0 at
  instantiate): pythonfmu calls the slave, whose core calls the compiled step through ctypes
  (the FMU as it stood before the hot path);
- `hot`: the default Python FMU as it ships: once initialized, doStep, setReal of inputs and
  getReal run in the shim's compiled model side without Python (native/python_hot.c); its core
  is `C`'s, so no core figures;
- `native`: the Python-free FMU (build_fmu(runtime="native")): no core figures (its core is
  the compiled step), the FMU figures as for the others, and its first instantiate +
  initialize in a fresh process (tools/startup_time.py). Its floor, a C Reference FMU, is
  benchmarks/bench_cosim.py's (it needs the Reference FMUs' source).

The goals (issue 10) are printed last, each with its figure: the master loop of the Python FMU
within 3x the empty pythonfmu FMU's, simulate_fmu within 1.5x an empty FMU with as many
outputs, two FMU instances on two threads within 1.3x one alone, the native start-up below
50 ms.
"""

import argparse
import contextlib
import io
import pathlib
import shutil
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fmu_src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import fmpy  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

import bench_step  # noqa: E402
from suspension import Corner, load_model  # noqa: E402
from suspension_fmu.build import build_fmu  # noqa: E402

MASTER = ([f"chassis.{q}.{c}" for q in ("force", "moment") for c in "xyz"]
          + [f"wheel.{q}.{c}" for q in ("pos", "vel", "angvel", "axis") for c in "xyz"]
          + [f"wheel.rotation.{r}{c}" for r in "xyz" for c in "xyz"]
          + [f"tyre.contact.{c}" for c in "xyz"])
US = 1e6
HOT_OFF = {bench_step.HOT_SWITCH: "0"}
# (label, build, core: Corner(native=...) or None for no core figures, environment at instantiate)
VARIANTS = (("py", "py", False, {}), ("C", "C", True, HOT_OFF), ("hot", "C", None, {}),
            ("native", "native", None, {}))
GOAL_LOOP, GOAL_SIMULATE, GOAL_THREADS, GOAL_STARTUP = 3.0, 1.5, 1.3, 50e-3

EMPTY_N = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {name}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
{registers}

    def do_step(self, current_time, step_size):
        return True
'''


def build_empty_outputs(folder, n):
    """A pythonfmu FMU with n Real outputs and a do_step that does nothing (the project's shim
    in front, as bench_step.build_empty)."""
    name = f"empty{n}"
    lines = [f"        self.y{k} = 0.0\n        self.register_variable(Real('y{k}', causality=Fmi2Causality.output))"
             for k in range(n)]
    sub = folder / name
    sub.mkdir()
    return bench_step.build_empty(sub, EMPTY_N.format(name=name, registers="\n".join(lines)), n, name)


def core_step(model, case, steps, native):
    corner = Corner(model, native=native)
    advance, outputs, _ = bench_step.core_figures(corner, case, steps)
    return advance, outputs


def open_slave(fmu, name="bench", env=None):
    md = fmpy.read_model_description(fmu)
    folder = fmpy.extract(fmu)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=folder,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    with bench_step.environment(env or {}):
        slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    refs = {v.name: v.valueReference for v in md.modelVariables}
    return slave, folder, refs


def master_loop(fmu, steps, names, env=None):
    """Per-step cost of doStep + getReal(names) (those the FMU has), best of three."""
    slave, folder, refs = open_slave(fmu, env=env)
    vrs = [refs[n] for n in names if n in refs] or [0]
    t = [0.0]

    def run():
        t0 = time.perf_counter()
        for _ in range(steps):
            slave.doStep(t[0], 1e-3)
            t[0] += 1e-3
            slave.getReal(vrs)
        return (time.perf_counter() - t0) / steps

    figure = bench_step.best(run)
    slave.terminate()
    slave.freeInstance()
    shutil.rmtree(folder, ignore_errors=True)
    return figure


def threaded(make_work, steps):
    """Wall time of two works on two threads over one alone (each work: `steps` steps)."""
    def alone():
        work = make_work()
        t0 = time.perf_counter()
        work(steps)
        return time.perf_counter() - t0

    def pair():
        works = [make_work() for _ in range(2)]
        threads = [threading.Thread(target=w, args=(steps,)) for w in works]
        t0 = time.perf_counter()
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        return time.perf_counter() - t0

    return bench_step.best(pair) / bench_step.best(alone)


def kernel_work(model):
    """One ctypes call of the compiled step doing 100 x `steps` internal steps of 1 ms (100 s
    of heave for 1000 steps, some 0.2 s of work: thread start-up is noise against it): the
    kernel's own parallelism, without Python between the steps."""
    def make():
        corner = Corner(model, native="required")
        corner.set_inputs({"road_z": 0.01, "spin": 30.0, "angvel_z": 0.3})
        kernel = corner._kernel

        def work(steps):
            code, *_ = kernel.advance(corner.s, corner.sd, list(corner.inputs.values()), steps * 0.1, steps * 100)
            assert code == 0
        return work
    return make


def kernel_cost(model):
    """Seconds per 1 ms internal step of the compiled step, no Python between the steps."""
    corner = Corner(model, native="required")
    corner.set_inputs({"road_z": 0.01, "spin": 30.0, "angvel_z": 0.3})
    kernel = corner._kernel

    def run():
        t0 = time.perf_counter()
        code, *_ = kernel.advance(corner.s, corner.sd, list(corner.inputs.values()), 50.0, 50000)
        assert code == 0
        return (time.perf_counter() - t0) / 50000
    return bench_step.best(run)


def core_work(model, native):
    def make():
        corner = Corner(model, native=native)
        corner.set_inputs({"road_z": 0.01, "spin": 30.0, "angvel_z": 0.3})

        def work(steps):
            for _ in range(steps):
                corner.advance(corner.t + 1e-3)
        return work
    return make


def fmu_work(fmu, opened, env):
    def make():
        slave, folder, refs = open_slave(fmu, name=f"thread{len(opened)}", env=env)
        opened.append((slave, folder))
        vrs = [refs[n] for n in MASTER if n in refs]
        t = [0.0]

        def work(steps):
            for _ in range(steps):
                slave.doStep(t[0], 1e-3)
                t[0] += 1e-3
                slave.getReal(vrs)
        return work
    return make


THREAD_HOST = ROOT / "benchmarks" / "thread_host.c"
FMI_HEADERS = ROOT / "fmu_src" / "suspension_fmu" / "native"


def compile_thread_host(folder):
    """benchmarks/thread_host.c built with cc into `folder`, or None without a compiler."""
    import subprocess
    exe = folder / "thread_host"
    cc = shutil.which("cc")
    if cc is None:
        return None
    subprocess.run([cc, "-O2", "-I", str(FMI_HEADERS), "-o", str(exe), str(THREAD_HOST), "-lpthread", "-ldl"],
                   check=True)
    return exe


def c_threads(exe, fmu, steps, env):
    """Two instances on two C threads over one alone (thread_host's best of three each). The
    Python FMU loads this interpreter (SUSPENSION_FMU_PYTHON), whose environment has numpy."""
    import os
    import subprocess
    md = fmpy.read_model_description(fmu)
    folder = fmpy.extract(fmu)
    try:
        refs = {v.name: v.valueReference for v in md.modelVariables}
        vrs = ",".join(str(refs[n]) for n in MASTER if n in refs)
        out = subprocess.run([str(exe), folder, md.coSimulation.modelIdentifier, md.guid, str(steps), vrs],
                             env={**os.environ, "SUSPENSION_FMU_PYTHON": sys.executable, **env},
                             capture_output=True, text=True, timeout=600)
        if out.returncode != 0:
            return None
        return float(out.stdout.split("ratio")[1].split()[0])
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def startup_time(fmu):
    """Seconds of the first instantiate + initialize, in a fresh process (tools/startup_time.py)."""
    import subprocess
    sys.path.insert(0, str(ROOT / "tools"))
    import startup_time as tool
    out = subprocess.run([sys.executable, "-c", tool.CHILD, str(fmu)], check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--models", nargs="*", default=["swing_arm", "double_wishbone", "hmmwv_front"])
    args = parser.parse_args()
    n = args.steps
    with tempfile.TemporaryDirectory(prefix="bench_native_") as tmp:
        tmp = pathlib.Path(tmp)
        print("building the FMUs (each model with and without the compiled step) ...", flush=True)
        empty = bench_step.build_empty(tmp)
        fmus = {}
        for name in args.models:
            path = ROOT / "models" / f"{name}.toml"
            fmus[name, "C"] = build_fmu(path, tmp / "c", progress=lambda *a: None)
            fmus[name, "py"] = build_fmu(path, tmp / "py", progress=lambda *a: None, compiled_step=False)
            fmus[name, "native"] = build_fmu(path, tmp / "n", progress=lambda *a: None, runtime="native")
        outputs = {name: sum(1 for v in fmpy.read_model_description(fmus[name, "C"]).modelVariables
                             if v.causality == "output") for name in args.models}
        empties = {k: build_empty_outputs(tmp, k) for k in sorted(set(outputs.values()))}
        e_loop = master_loop(empty, n, ["y"])
        e_sim = {k: bench_step.simulate_figure(fmu, n)[0] for k, fmu in empties.items()}
        print(f"\nempty pythonfmu FMU, master loop (doStep + getReal of 1): {e_loop * US:.1f} us/step")
        for k, v in e_sim.items():
            print(f"empty pythonfmu FMU with {k} outputs, simulate_fmu: {v * US:.1f} us/step")
        header = (f"\n{'model':16} {'case':6} {'step':6} {'core adv':>9} {'core out':>9} "
                  f"{'simulate':>9} {'x empty-N':>9} {'loop 30':>8} {'x empty':>8} {'x realtime':>10}")
        print(header)
        print("-" * (len(header) - 1))
        goals = {"loop": [], "simulate": [], "threads": [], "c_threads": [], "startup": []}
        for name in args.models:
            model = load_model(ROOT / "models" / f"{name}.toml")
            cases = ["heave", "6dof"] + (["steer"] if model.steering else [])
            for case in cases:
                for step, build, native, env in VARIANTS:
                    if native is None:  # the same core as another row's, or none of its own
                        core_text = f"{'-':>9} {'-':>9}"
                    else:
                        advance, out = core_step(model, case, n, native)
                        core_text = f"{advance * US:8.1f}u {out * US:8.1f}u"
                    with contextlib.redirect_stdout(io.StringIO()), bench_step.environment(env):
                        sim = bench_step.simulate_figure(fmus[name, build], n, case)[0]  # fmpy prints "missing input" lines
                    loop = master_loop(fmus[name, build], n, MASTER, env) if case == "heave" else None
                    loop_text = f"{loop * US:7.1f}u {loop / e_loop:8.2f}" if loop else f"{'':8} {'':8}"
                    print(f"{name:16} {case:6} {step:6} {core_text} "
                          f"{sim * US:8.1f}u {sim / e_sim[outputs[name]]:9.2f} {loop_text} "
                          f"{1e-3 / sim:10.1f}", flush=True)
                    if step in ("hot", "native"):
                        goals["simulate"].append((f"{name} {case} {step}", sim / e_sim[outputs[name]]))
                        if loop and step == "hot":
                            goals["loop"].append((f"{name} {step}", loop / e_loop))
        print("\nthe compiled step alone: 50 s of 1 ms internal steps in one call (chassis yawing at 0.3 rad/s, "
              "wheel spinning at 30 rad/s), best of three")
        for name in args.models:
            print(f"{name:16} {kernel_cost(load_model(ROOT / 'models' / f'{name}.toml')) * US:.2f} us per internal step")
        print("\nthreads: wall time of two instances on two threads / one alone (1.0 = parallel, 2.0 = serial);"
              "\n  'kernel': the compiled step alone, 100 s of 1 ms steps in one call (no Python between steps)")
        for name in args.models:
            model = load_model(ROOT / "models" / f"{name}.toml")
            figures = []
            for step, build, native, env in VARIANTS:
                core_ratio = threaded(core_work(model, native), n) if native is not None else None
                opened = []
                fmu_ratio = threaded(fmu_work(fmus[name, build], opened, env), n)
                for slave, folder in opened:
                    slave.terminate()
                    slave.freeInstance()
                    shutil.rmtree(folder, ignore_errors=True)
                core_text = f"core {core_ratio:.2f}, " if core_ratio is not None else ""
                figures.append(f"{step}: {core_text}FMU loop {fmu_ratio:.2f}")
                if step in ("hot", "native"):
                    goals["threads"].append((f"{name} {step}", fmu_ratio))
            figures.append(f"kernel {threaded(kernel_work(model), n):.2f}")
            print(f"{name:16} " + "; ".join(figures), flush=True)
        exe = compile_thread_host(tmp)
        print("\nthreads from a C master (benchmarks/thread_host.c): two instances on two C threads / one alone, "
              f"{10 * n} steps of doStep + getReal of 30 each, best of three"
              + ("" if exe else ": no C compiler, not measured"))
        for name in args.models if exe else []:
            figures = []
            for step, build, _, env in VARIANTS:
                ratio = c_threads(exe, fmus[name, build], 10 * n, env)
                figures.append(f"{step}: {'failed' if ratio is None else f'{ratio:.2f}'}")
                if step in ("hot", "native") and ratio is not None:
                    goals["c_threads"].append((f"{name} {step}", ratio))
            print(f"{name:16} " + "; ".join(figures), flush=True)
        print("\nfirst instantiate + initialize in a fresh process (fmpy FMU2Slave; goal for native: below 50 ms)")
        for name in args.models:
            for step in ("C", "native"):
                seconds = startup_time(fmus[name, step])
                print(f"{name:16} {step:6} {seconds * 1e3:8.1f} ms", flush=True)
                if step == "native":
                    goals["startup"].append((name, seconds))
        print_goals(goals)


def print_goals(goals):
    """Each goal of issue 10 this benchmark measures, with its worst figure and the verdict."""
    lines = (("loop", f"master loop of the Python FMU (hot) within {GOAL_LOOP:g}x the empty pythonfmu FMU's",
              GOAL_LOOP, "x"),
             ("simulate", f"simulate_fmu within {GOAL_SIMULATE:g}x an empty FMU with as many outputs",
              GOAL_SIMULATE, "x"),
             ("c_threads", f"two FMU instances on two C threads within {GOAL_THREADS:g}x one alone",
              GOAL_THREADS, "x"),
             ("threads", f"the same from Python threads through fmpy (its wrapper holds the GIL)",
              GOAL_THREADS, "x"),
             ("startup", f"native first instantiate + initialize below {GOAL_STARTUP * 1e3:g} ms",
              GOAL_STARTUP, "s"))
    print("\ngoals (issue 10): the worst figure of each, and every figure")
    for key, text, limit, unit in lines:
        figures = goals[key]
        if not figures:
            continue
        worst_label, worst = max(figures, key=lambda f: f[1])
        shown = (lambda v: f"{v * 1e3:.1f} ms") if unit == "s" else (lambda v: f"{v:.2f}x")
        print(f"{text}: worst {shown(worst)} ({worst_label}): {'met' if worst <= limit else 'NOT met'}")
        print("  " + ", ".join(f"{label} {shown(v)}" for label, v in figures))

if __name__ == "__main__":
    main()
