"""Instructions per step of the native FMU, counted by valgrind (callgrind): a figure that does
not depend on what else the machine is doing, for comparing two versions of the C.

    python benchmarks/instructions.py [--steps N] [--models swing_arm ...]

Each model's Python-free FMU (build_fmu(runtime="native")) is driven by benchmarks/thread_host.c,
a plain C master, with doStep(1 ms) and getReal of every output each step, on a road step
(bench_cosim's start values). thread_host runs one instance alone three times and two at once
three times: fmi2DoStep and fmi2GetReal are called 9 x N times each; their inclusive
instruction counts over that many calls are printed per step. Needs valgrind and cc.
"""

import argparse
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fmu_src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import fmpy  # noqa: E402

from bench_cosim import start_values  # noqa: E402
from bench_native import compile_thread_host  # noqa: E402
from suspension_fmu.build import build_fmu  # noqa: E402

CALLS_PER_STEP = 9  # thread_host: three runs alone, three runs of two instances


def counts(exe, fmu, steps, folder):
    """{"fmi2DoStep": instructions per call, "fmi2GetReal": ...} of `fmu` under callgrind."""
    md = fmpy.read_model_description(fmu)
    unpacked = fmpy.extract(fmu, unzipdir=str(folder / md.modelName))
    outputs = ",".join(str(v.valueReference) for v in md.modelVariables if v.causality == "output")
    starts = [f"{vr}={value!r}" for vr, value in start_values(fmu).items()]
    out_file = folder / f"{md.modelName}.callgrind"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out_file}", str(exe), unpacked,
                    md.coSimulation.modelIdentifier, md.guid, str(steps), outputs, *starts],
                   check=True, capture_output=True, text=True)
    report = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(out_file)], check=True,
                            capture_output=True, text=True).stdout
    figures = {}
    for name in ("fmi2DoStep", "fmi2GetReal"):
        match = re.search(rf"^\s*([\d,]+) \([^)]*\)\s+\S*:{name} \[", report, re.MULTILINE)
        figures[name] = int(match.group(1).replace(",", "")) / (CALLS_PER_STEP * steps) if match else None
    return figures, len(outputs.split(","))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--models", nargs="*", default=["swing_arm", "double_wishbone", "hmmwv_front"])
    args = parser.parse_args()
    if not shutil.which("valgrind") or not shutil.which("callgrind_annotate"):
        sys.exit("instructions.py needs valgrind (apt-get install valgrind)")
    with tempfile.TemporaryDirectory(prefix="bench_instructions_") as tmp:
        tmp = pathlib.Path(tmp)
        exe = compile_thread_host(tmp)
        if exe is None:
            sys.exit("instructions.py needs a C compiler (cc)")
        print(f"instructions per step under callgrind, {args.steps} steps of 1 ms, doStep + getReal of every output")
        print(f"{'model':16} {'outputs':>7} {'fmi2DoStep':>11} {'fmi2GetReal':>12} {'total':>9}")
        for name in args.models:
            fmu = build_fmu(ROOT / "models" / f"{name}.toml", tmp / "dist", progress=lambda *a: None,
                            runtime="native")
            figures, n_out = counts(exe, fmu, args.steps, tmp)
            step, get = figures["fmi2DoStep"], figures["fmi2GetReal"]
            total = f"{step + get:9.0f}" if step and get else f"{'-':>9}"
            print(f"{name:16} {n_out:7d} {step or 0:11.0f} {get or 0:12.0f} {total}", flush=True)


if __name__ == "__main__":
    main()
