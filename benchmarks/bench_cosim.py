"""The corners against a floor of C FMUs, side by side in one run (issue 10's speed goals).

    python benchmarks/bench_cosim.py [--steps N] [--seconds S] [--reference-src DIR] [--wide N_PAR N_IN N_OUT]

All figures come from one run on this machine: compare the ratios, not the absolute times.
The C floor of both goals is Wide: a C FMU of a Python-free corner's variable count (11
parameters, 33 inputs, 95 outputs, 140 variables; --wide N_PAR N_IN N_OUT to change), written
in the Modelica Reference FMUs' framework, whose every doStep updates all its outputs (see
benchmarks/reference_fmus.py). Beside it, the Reference FMUs VanDerPol and Feedthrough (at
most 15 variables: the floor before Wide). All are compiled by benchmarks/reference_fmus.py
with the framework of a source folder given with --reference-src or REFERENCE_FMUS_SRC;
without one the corners' figures are printed and the floor is skipped.

- Master loop: fmpy's FMU2Slave, per 1 ms step doStep then getReal of what a vehicle master
  reads (the corner's chassis resultant and wheel state, 30 values; of Wide 30 of its outputs;
  of a Reference FMU its Real variables, outputs first, at most 30, and again repeated up to 30).
  Best of three runs of --steps steps.
- Four corners in libcosim (libcosimpy, as fmu_src/vehicle/engines.py uses it): one execution,
  four slaves, 1 ms fixed step, --seconds of simulated time after the first step (in which
  libcosim initializes); a time-series observer on the values the master loop reads, so
  libcosim gets them from every slave after every step. Real-time factor = simulated time /
  wall time; per corner step = wall time / (steps x 4). Each execution runs in a child process
  (an abort of the engine cannot end the benchmark) with its own TMPDIR, where libcosim
  unpacks the FMUs (libcosim_<uuid>/ folders): removed with it.

Corners: the HMMWV's four (models/vehicles/hmmwv.toml: hmmwv_front left and mirrored,
hmmwv_rear left and mirrored), at rest at their ride height with a 10 mm road step at t = 0
(road.z = 0.01 m before initialization), in four variants: the Python step
(build_fmu(compiled_step=False)); the default build with its hot path off
(SUSPENSION_FMU_HOT=0: the slave's core calls the compiled step through ctypes, the FMU as it
stood before the hot path); the default build as it ships, on its hot path (doStep, setReal of
inputs and getReal in the shim's compiled model side, no Python); and the Python-free native
variant (build_fmu(runtime="native")) where the build offers it.

Goals (issue 10): the master loop of the native variant within 3x the C floor; four corners in
libcosim at 30x real time or within 2x of four C floor FMUs, whichever is slower. The floor of
both is Wide (the ratios to Feedthrough, reading 30, are printed beside).
"""

import argparse
import contextlib
import io
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fmu_src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import fmpy  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

import reference_fmus  # noqa: E402
from bench_native import MASTER  # noqa: E402
from bench_step import best, environment  # noqa: E402
from suspension_fmu.build import build_fmu  # noqa: E402
from vehicle.build import corner_nodes  # noqa: E402
from vehicle.data import CORNERS, load_vehicle  # noqa: E402

STEP_NS = 1_000_000  # 1 ms, on libcosim's integer-nanosecond time base
STEP = STEP_NS / 1e9
CORNER_START = {"road.z": 0.01}  # a 10 mm road step at t = 0
VEHICLE = ROOT / "models" / "vehicles" / "hmmwv.toml"
# variant: (build options, environment at instantiate); variants with the same options share a build
VARIANTS = {"python step": ({"compiled_step": False}, {}),
            "compiled, no hot": ({}, {"SUSPENSION_FMU_HOT": "0"}),
            "hot path": ({}, {}),
            "native": ({"runtime": "native"}, {})}
LOOP_CORNERS = ("fl", "rl")  # the master loop on one front and one rear corner (a mirror costs the same)
GOAL_LOOP, GOAL_RTF, GOAL_COSIM = 3.0, 30.0, 2.0
US = 1e6
WIDE = reference_fmus.WIDE  # the C floor of both goals


def quiet(*args):
    pass


# -- the FMUs ------------------------------------------------------------------------------

def build_corners(dist, progress=print):
    """{variant: {corner: .fmu}} of the HMMWV's four corners; a variant the build does not
    offer (the native one, while it is being written) maps to the reason."""
    vehicle = load_vehicle(VEHICLE)
    tables = reference_fmus.cache_root().parent / "bench-tables"
    nodes = {name: corner_nodes(vehicle.corners[name].model, tables, progress) for name in CORNERS}
    built, by_options = {}, {}
    for variant, (options, _) in VARIANTS.items():
        key = repr(sorted(options.items()))
        if key in by_options:
            built[variant] = by_options[key]
            continue
        progress(f"building the four corners, {variant} ...")
        try:
            built[variant] = {name: build_fmu(c.path, dist / variant.replace(" ", "_").replace(",", ""),
                                              progress=quiet, mirrored=c.mirrored, nodes=nodes[name], **options)
                              for name, c in vehicle.corners.items()}
        except (TypeError, NotImplementedError) as exc:
            built[variant] = f"{type(exc).__name__}: {exc}"
        by_options[key] = built[variant]
    return vehicle, built


def model_of(fmu):
    md = fmpy.read_model_description(fmu)
    return md, {v.name: v for v in md.modelVariables}


def reads(fmu, pad=False):
    """Value references a master reads after each step: a corner's 30 MASTER outputs; of any
    other FMU its Real variables, outputs first, at most as many (pad: repeated up to as many,
    so that the master does the same getReal work: fmpy's cost grows with the count)."""
    md, variables = model_of(fmu)
    if all(n in variables for n in MASTER):
        return [variables[n].valueReference for n in MASTER]
    reals = sorted((v for v in md.modelVariables if v.type == "Real"), key=lambda v: v.causality != "output")
    vrs = [v.valueReference for v in reals[:len(MASTER)]]
    return (vrs * len(MASTER))[:len(MASTER)] if pad else vrs


def start_values(fmu):
    """{value reference: start} set before initialization: the corners' road step."""
    _, variables = model_of(fmu)
    return {variables[n].valueReference: value for n, value in CORNER_START.items() if n in variables}


def variable_count(fmu):
    return len(model_of(fmu)[0].modelVariables)


# -- the master loop -----------------------------------------------------------------------

def master_loop(fmu, steps, pad=False, env=None):
    """Seconds per step of doStep(1 ms) + getReal(reads), best of three runs on one instance."""
    md, _ = model_of(fmu)
    folder = fmpy.extract(fmu)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=folder,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    try:
        with environment(env or {}):
            slave.instantiate()
        start = start_values(fmu)
        if start:
            slave.setReal(list(start), list(start.values()))
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        vrs = reads(fmu, pad)
        t = [0.0]

        def run():
            t0 = time.perf_counter()
            for _ in range(steps):
                slave.doStep(t[0], STEP)
                t[0] += STEP
                slave.getReal(vrs)
            return (time.perf_counter() - t0) / steps

        figure = best(run)
        slave.terminate()
        slave.freeInstance()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return figure


# -- libcosim, in a child process ----------------------------------------------------------

def libcosim(fmus, seconds, work, env=None):
    """{"rtf", "per_step", "first", "setup"} of one libcosim execution of `fmus` for `seconds`
    after its first step. The child runs with TMPDIR in `work`, so that the folders libcosim
    unpacks the FMUs into are this run's alone; reports any it left there, then removes them."""
    scratch = pathlib.Path(tempfile.mkdtemp(prefix="tmp_", dir=work))
    request = scratch / "request.json"
    request.write_text(json.dumps({
        "fmus": [str(f) for f in fmus], "reads": [reads(f) for f in fmus],
        "start": [list(start_values(f).items()) for f in fmus],
        "steps": round(seconds / STEP), "step_ns": STEP_NS}))
    before = set(scratch.iterdir())
    proc = subprocess.run([sys.executable, __file__, "--libcosim-child", str(request)],
                          env={**os.environ, **(env or {}), "TMPDIR": str(scratch)}, capture_output=True,
                          text=True)
    left = sorted(p.name for p in set(scratch.iterdir()) - before if p.name.startswith("libcosim_"))
    shutil.rmtree(scratch, ignore_errors=True)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-8:])
        return {"error": f"exit {proc.returncode}: {tail}"}
    figures = json.loads(lines[-1])
    figures["left"] = left
    n = figures["steps"]
    figures["rtf"] = n * STEP / figures["wall"]
    figures["per_step"] = figures["wall"] / (n * len(fmus))
    return figures


def libcosim_child(request_path):
    """The child: one execution, the slaves, their start values, an observer on what they
    read, the first step, then the timed steps. Prints one JSON line."""
    from libcosimpy import CosimLogging
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    CosimLogging.log_output_level(CosimLogging.CosimLogLevel.ERROR)
    request = json.loads(pathlib.Path(request_path).read_text())
    t0 = time.perf_counter()
    execution = CosimExecution.from_step_size(step_size=request["step_ns"])
    observer = CosimObserver.create_time_series(buffer_size=16)  # a ring: a few samples kept
    execution.add_observer(observer)
    slaves = []  # the Python wrappers live as long as the execution
    for k, fmu in enumerate(request["fmus"]):
        slaves.append(CosimLocalSlave(fmu_path=fmu, instance_name=f"c{k}"))
        index = execution.add_local_slave(slaves[-1])
        for vr, value in request["start"][k]:
            execution.real_initial_value(index, vr, value)
        for vr in request["reads"][k]:
            observer.start_time_series(index, vr, CosimVariableType.REAL)
    setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    ok = execution.step(1)  # libcosim initializes at its first step
    first = time.perf_counter() - t1
    n = request["steps"]
    t2 = time.perf_counter()
    ok = ok and execution.step(n)
    wall = time.perf_counter() - t2
    if not ok:
        print(f"libcosim: a step failed ({execution.status()})", file=sys.stderr)
        sys.exit(4)
    print(json.dumps({"setup": setup, "first": first, "wall": wall, "steps": n}))


# -- the report ----------------------------------------------------------------------------

def libcosimpy_version():
    import importlib.metadata
    try:
        return importlib.metadata.version("libcosimpy")
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def verdict(ok):
    return "met" if ok else "NOT met"


def loop_table(rows, bases):
    """rows: (label, fmu, values read, seconds per step); bases: (name, seconds per step) the
    rows are divided by: the floor first (Wide reading 30 outputs), then the largest Reference
    FMU reading 30 (its Reals repeated)."""
    names = " ".join(f"{'x ' + name:>13}" for name, _ in bases)
    print("\nmaster loop: fmpy FMU2Slave, doStep(1 ms) + getReal, per step (best of three); "
          + ", ".join(f"x {name}: against {what}" for name, what in
                      zip([n for n, _ in bases], ["the floor reading 30 outputs",
                                                  "it reading 30 (its Reals repeated)"])))
    print(f"{'FMU':40} {'vars':>5} {'reads':>5} {'us/step':>9} {names} {'x realtime':>10}")
    for label, fmu, count, figure in rows:
        ratio = " ".join(f"{figure / base:13.1f}" for _, base in bases)
        print(f"{label:40} {variable_count(fmu):5d} {count:5d} {figure * US:9.1f} {ratio} "
              f"{STEP / figure:10.1f}", flush=True)


def cosim_row(label, figures, bases):
    """bases: (name, figures) the per-step time is divided by: the floor first."""
    if "error" in figures:
        print(f"{label:40} failed: {figures['error']}")
        return
    ratio = " ".join(f"{figures['per_step'] / base['per_step']:13.1f}" if base else f"{'-':>13}"
                     for _, base in bases)
    print(f"{label:40} {figures['rtf']:10.1f} {figures['per_step'] * US:12.1f} {ratio} "
          f"{figures['first'] * 1e3:9.1f} {figures['setup']:8.2f}", flush=True)
    if figures["left"]:
        print(f"  (libcosim left {len(figures['left'])} folder(s) in its TMPDIR: removed)")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1000, help="master-loop steps per run (default 1000)")
    parser.add_argument("--seconds", type=float, default=10.0,
                        help="simulated seconds of each libcosim run (default 10)")
    parser.add_argument("--reference-src", metavar="DIR",
                        help=f"Reference-FMUs sources (default: ${reference_fmus.ENV})")
    parser.add_argument("--wide", nargs=3, type=int, metavar=("N_PAR", "N_IN", "N_OUT"),
                        default=reference_fmus.WIDE_SIZE,
                        help=f"the floor {WIDE}'s parameters, inputs and outputs (default: "
                             f"{' '.join(map(str, reference_fmus.WIDE_SIZE))}, a Python-free corner's)")
    parser.add_argument("--libcosim-child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.libcosim_child:
        return libcosim_child(args.libcosim_child)

    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; Python {sys.version.split()[0]}, "
          f"fmpy {fmpy.__version__}, libcosimpy {libcosimpy_version()}")
    wide = tuple(args.wide)
    references = reference_fmus.build(reference_fmus.DEFAULT, args.reference_src, wide=wide)
    with tempfile.TemporaryDirectory(prefix="bench_cosim_") as tmp:
        tmp = pathlib.Path(tmp)
        vehicle, corners = build_corners(tmp)
        available = {v: fmus for v, fmus in corners.items() if isinstance(fmus, dict)}
        print(f"\nfour corners: {vehicle.name} " + ", ".join(
            f"{n} = {c.path.stem}{' mirrored' if c.mirrored else ''}" for n, c in vehicle.corners.items())
            + f"; road.z = {CORNER_START['road.z']} m from t = 0")
        for variant, fmus in corners.items():
            if not isinstance(fmus, dict):
                print(f"{variant} variant: not available ({fmus})")
        counts = sorted(variable_count(f) for fmus in available.values() for f in fmus.values())
        native = sorted(variable_count(f) for f in available.get("native", {}).values())
        labels = {}
        if references is None:
            print(f"C floor skipped: no Reference-FMUs source folder; {reference_fmus.HOW}")
            small = None
        else:
            small = max((n for n in references if n != WIDE), key=lambda n: variable_count(references[n]))
            print(f"C floor of both goals: {WIDE}, {wide[0]} parameters, {wide[1]} inputs, {wide[2]} outputs "
                  f"({variable_count(references[WIDE])} variables; the corners have {counts[0]}-{counts[-1]}"
                  + (f", the native ones {native[0]}-{native[-1]}" if native else "")
                  + f"), C in the Reference FMUs' framework (generated by benchmarks/reference_fmus.py)")
            print(f"beside it: the Reference FMUs " + ", ".join(
                f"{n} ({variable_count(f)} variables)" for n, f in references.items() if n != WIDE)
                + f", built from {reference_fmus.source_folder(args.reference_src)}")
            labels[WIDE] = f"{WIDE} {'/'.join(map(str, wide))} (C, Ref.-FMU framework)"

        rows, loop_base = [], {}
        for name, fmu in (references or {}).items():
            if name == WIDE:  # reads 30 of its outputs: the same getReal work as a corner
                rows.append((labels[WIDE], fmu, len(reads(fmu)), master_loop(fmu, args.steps)))
                loop_base[WIDE] = rows[-1][3]
                continue
            rows.append((f"{name} (C Reference FMU)", fmu, len(reads(fmu)), master_loop(fmu, args.steps)))
            rows.append((f"{name}, its Reals repeated", fmu, len(MASTER), master_loop(fmu, args.steps, pad=True)))
            if name == small:
                loop_base[small] = rows[-1][3]
        with contextlib.redirect_stdout(io.StringIO()):  # pythonfmu FMUs may print on start-up
            rows += [(f"{name} {vehicle.corners[name].path.stem} {variant}", fmus[name], len(MASTER),
                      master_loop(fmus[name], args.steps, env=VARIANTS[variant][1]))
                     for variant, fmus in available.items() for name in LOOP_CORNERS]
        loop_base = {n: loop_base[n] for n in sorted(loop_base, key=lambda n: n != WIDE)}  # the floor first
        loop_table(rows, list(loop_base.items()))

        print(f"\nfour slaves in libcosim, 1 ms steps, {args.seconds:g} s after the first step "
              f"(its libcosim initialization); per step: wall / (steps x 4); x {WIDE}: against the floor")
        cosim = {name: libcosim([fmu] * 4, args.seconds, tmp) for name, fmu in (references or {}).items()}
        bases = [(name, cosim[name] if "error" not in cosim[name] else None) for name in loop_base]
        floor = dict(bases).get(WIDE)
        names = " ".join(f"{'x ' + name:>13}" for name, _ in bases)
        print(f"{'slaves':40} {'x realtime':>10} {'us/slave-step':>12} {names} {'first ms':>9} {'setup s':>8}")
        for name in references or {}:
            cosim_row(f"4 x {labels.get(name, f'{name} (C Reference FMU)')}", cosim[name], bases)
        for variant, fmus in available.items():
            cosim[variant] = libcosim([fmus[n] for n in CORNERS], args.seconds, tmp, env=VARIANTS[variant][1])
            cosim_row(f"4 corners, {variant}", cosim[variant], bases)

        print("\ngoals (issue 10)")
        if WIDE in loop_base:
            print(f"master loop within {GOAL_LOOP:g}x the C floor: {WIDE} ({variable_count(references[WIDE])} "
                  f"variables) reading 30 outputs, {loop_base[WIDE] * US:.1f} us/step (beside it: {small} "
                  f"reading 30, {loop_base[small] * US:.1f} us/step):")
        else:
            print(f"master loop within {GOAL_LOOP:g}x the C floor (not measured):")
        for variant in VARIANTS:
            if variant not in available:
                print(f"  {variant:16} not available")
            elif WIDE not in loop_base:
                print(f"  {variant:16} floor not measured")
            else:
                worst = max(f for label, _, _, f in rows if label.endswith(" " + variant))
                ratio = worst / loop_base[WIDE]
                print(f"  {variant:16} {ratio:5.1f}x {WIDE}: {verdict(ratio <= GOAL_LOOP)}  "
                      f"({worst / loop_base[small]:.1f}x {small})"
                      + ("  (the goal's variant)" if variant == "native" else ""))
        target = GOAL_RTF if floor is None else min(GOAL_RTF, floor["rtf"] / GOAL_COSIM)
        why = (f"{GOAL_RTF:g}x real time (floor not measured)" if floor is None else
               f"the slower of {GOAL_RTF:g}x real time and {GOAL_COSIM:g}x the floor's step "
               f"({floor['rtf'] / GOAL_COSIM:.1f}x real time)")
        print(f"four corners in libcosim, the C floor 4 x {WIDE}"
              + (f" ({floor['rtf']:.1f}x real time, {floor['per_step'] * US:.1f} us/slave-step)" if floor
                 else " (not measured)")
              + f": at least {target:.1f}x real time, {why}:")
        small_figures = dict(bases).get(small)
        for variant in VARIANTS:
            if variant not in available:
                print(f"  {variant:16} not available")
                continue
            figures = cosim[variant]
            if "error" not in figures:
                extra = f", {figures['per_step'] / floor['per_step']:.1f}x the floor's step" if floor else ""
                beside = (f"  ({figures['per_step'] / small_figures['per_step']:.1f}x {small}'s)"
                          if small_figures else "")
                print(f"  {variant:16} {figures['rtf']:6.1f}x real time{extra}: "
                      f"{verdict(figures['rtf'] >= target)}{beside}")
            else:
                print(f"  {variant:16} failed")


if __name__ == "__main__":
    main()
