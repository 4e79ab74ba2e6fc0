"""suspension-fmu: build, simulate and check the suspension corner FMUs, and write road cases.

    suspension-fmu build                                    every models/*.toml into dist/
    suspension-fmu build models/hmmwv_front.toml --mirror   its right-hand corner
    suspension-fmu build --vehicle models/vehicles/hmmwv.toml
    suspension-fmu simulate dist/swing_arm.fmu cases/bump_50mm.csv --plot
    suspension-fmu cases                                    cases/make_cases.py
    suspension-fmu check dist/*.fmu                         fmpy validate, VDMCheck2, the C host
    suspension-fmu report                                   every case on every FMU, checked: out/report/index.html

A user's mistake (a missing file, a bad model file, an FMU fmpy cannot read, a case column that
is not an input, an FMU that fails during a run) ends in one line "error: ..." on stderr and
exit status 1; a usage error exits with 2, as argparse does. `suspension-fmu COMMAND --help`
tells more.

The commands use the project's source tree beside the package (models/, cases/, tools/,
tests/host/): an editable install (`pip install -e .`, as ./run does) has it.
"""

import argparse
import contextlib
import difflib
import functools
import importlib.util
import io
import math
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the source tree: fmu_src/suspension_fmu/cli.py
MODELS = ROOT / "models"
MAKE_CASES = ROOT / "cases" / "make_cases.py"
PLOT_RESULT = ROOT / "tools" / "plot_result.py"
VDMCHECK = ROOT / "tools" / "vdmcheck.sh"
HOST_SOURCE = ROOT / "tests" / "host" / "fmi_host.c"

#: what fmpy prints for every input of the FMU that the input file leaves out: a case drives a
#: few of a corner's thirty inputs, the others keep their start values, as they should.
MISSING_INPUT = "Warning: missing input for variable"


class UserError(Exception):
    """A mistake of the user's (or a failure of the FMU they run): shown as one line, no
    traceback. The message names the file, the variable and the fix."""


# -- progress --------------------------------------------------------------------------------

class _NoBar:
    """Stands in for a tqdm bar where tqdm is not installed: does nothing."""

    n = 0
    total = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n=1):
        self.n += n

    def set_description(self, text):
        pass

    @staticmethod
    def write(line, file=None):
        print(line, file=file)

    def close(self):
        pass


def progress_bar(**options):
    """A progress bar on stderr that shows only on a terminal, and only once the job has taken
    a second: short jobs, pipes and CI logs stay as they were. Without tqdm: no bar."""
    try:
        from tqdm import tqdm
    except ImportError:  # an environment installed before tqdm was a dependency
        return _NoBar()
    return tqdm(file=sys.stderr, disable=not sys.stderr.isatty(), delay=1.0, leave=False,
                dynamic_ncols=True, **options)


# -- files -----------------------------------------------------------------------------------

def need_file(path, what, fix):
    """Raise UserError unless `path` is a file; `what` names it, `fix` says what to do."""
    path = Path(path)
    if not path.is_file():
        state = "is a folder, not a file" if path.is_dir() else "does not exist"
        raise UserError(f"{path}: {what} {state}: {fix}")
    return path


def source_file(path):
    """A file of the project's source tree (scripts, the C host), or UserError."""
    return need_file(path, "project file", "the command needs the project's source tree "
                     "(run it from a clone, installed with `pip install -e .`)")


def import_script(path, name):
    """Import a script of the source tree (cases/make_cases.py, tools/plot_result.py) by path:
    they are not part of the package."""
    spec = importlib.util.spec_from_file_location(name, source_file(path))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# -- build -----------------------------------------------------------------------------------

def add_build_arguments(parser):
    """The options of `suspension-fmu build`, also those of build_fmu.py."""
    parser.add_argument("models", nargs="*", type=Path, metavar="MODEL",
                        help="model files (default: models/*.toml)")
    parser.add_argument("--dist", type=Path, default=ROOT / "dist",
                        help="output folder (default: dist/)")
    parser.add_argument("--mirror", action="store_true",
                        help="build the right-hand corner of each (left-hand) model: <name>_right.fmu")
    parser.add_argument("--runtime", choices=("python", "native"), default="python",
                        help="python (default): the FMU runs the Python core (needs Python and numpy "
                        "where it runs; every parameter tunable); native: the Python-free FMU, "
                        "<dist>/native/<name>.fmu (C only; hardpoints and masses fixed at build)")
    parser.add_argument("--vehicle", type=Path, metavar="FILE",
                        help="a vehicle data file (models/vehicles/): build its corner, chassis, tyre and "
                        "driver FMUs and write one SSP per manoeuvre into <dist>/vehicle")
    parser.set_defaults(command=build)


def build(args):
    """Build the FMUs of `args.models` (or every models/*.toml), or the vehicle's systems."""
    from suspension.quantities import ModelError

    try:
        if args.vehicle:
            return build_vehicle_systems(args.vehicle, args.dist / "vehicle")
        models = args.models or sorted(MODELS.glob("*.toml"))
        for path in models:
            need_file(path, "model file", f"give a model file such as {MODELS / 'swing_arm.toml'}")
        for path in models:
            build_model(path, args.dist, args.mirror, getattr(args, "runtime", "python"))
    except ModelError as exc:  # its message names the file, the key, the value and the rule
        raise UserError(str(exc)) from None
    return 0


def build_model(path, dist, mirrored, runtime="python"):
    """One FMU: its kinematic tables solved here under a progress bar (the slow part of a
    build), then suspension_fmu.build.build_fmu with them, which prints its stages."""
    from suspension_fmu.build import build_fmu

    nodes = solve_tables(path, mirrored)
    return build_fmu(path, dist, progress=print_flush, mirrored=mirrored, nodes=nodes, runtime=runtime)


def solve_tables(path, mirrored):
    """The model's kinematic tables (suspension.tables.Nodes) as build_fmu solves them: the
    same model (mirrored as it mirrors it), the same solve; with a bar over the nodes."""
    from suspension.mechanism import Mechanism, check_mechanism
    from suspension.model import load_model, mirror
    from suspension.tables import Nodes

    model = load_model(path)
    if mirrored:
        model = mirror(model, name=f"{model.name}_right")
        check_mechanism(model)
    print_flush(f"{model.name}: solving kinematic tables")
    with progress_bar(desc=f"{model.name}: kinematic tables", unit="node") as bar:
        def tick(done, total):
            bar.total = total
            bar.update(done - bar.n)
        return Nodes.solve(Mechanism(model), progress=tick)


def build_vehicle_systems(path, dist):
    """The whole vehicle's FMUs and one SSP per manoeuvre into `dist`."""
    from suspension.quantities import ModelError
    from vehicle.build import build_vehicle
    from vehicle.run import write_systems
    from vehicle.system import MANOEUVRES

    need_file(path, "vehicle file", f"give a vehicle data file such as {MODELS / 'vehicles' / 'hmmwv.toml'}")
    try:
        built = build_vehicle(path, dist, progress=print_flush)
    except (ModelError, ValueError) as exc:
        raise UserError(str(exc)) from None
    for name, ssp_path in write_systems(built, dist, list(MANOEUVRES)).items():
        print(f"{name}: wrote {ssp_path}")
    return 0


def print_flush(message):
    """The build's progress lines: flushed, so that they come out in order with a bar's."""
    print(message, flush=True)


# -- simulate --------------------------------------------------------------------------------

def add_simulate_arguments(parser):
    parser.add_argument("fmu", type=Path, metavar="FMU", help="the FMU, e.g. dist/swing_arm.fmu")
    parser.add_argument("case", type=Path, metavar="CASE",
                        help="an fmpy input file: a CSV with time and FMU input columns, e.g. "
                        "cases/bump_50mm.csv")
    parser.add_argument("--stop-time", type=float, metavar="T",
                        help="end of the simulation in s (default: the stop time in the case's "
                        "sidecar <case>.json, else the case's last time)")
    parser.add_argument("--output-interval", type=float, metavar="H",
                        help="communication step and output interval in s (default: the sidecar's "
                        "output_interval, else the FMU's default experiment step); the held road is "
                        "continuous when every row of the case is a communication point")
    parser.add_argument("--output-file", type=Path, metavar="CSV",
                        help="the result (default: out/<fmu>_<case>.csv); it has every output and "
                        "the inputs the case drives")
    parser.add_argument("--plot", action="store_true",
                        help="also plot the result (tools/plot_result.py) into a PNG beside the CSV")
    parser.set_defaults(command=simulate)


def simulate(args):
    """Run the FMU on the case with fmpy, write the CSV and, with --plot, the PNG."""
    from fmpy.util import write_csv

    description = read_description(args.fmu)
    case = read_case(args.case, description, args.fmu)
    settings = case_settings(args.case)
    stop_time = args.stop_time
    if stop_time is None:
        stop_time = float(settings.get("stop_time", case["time"][-1]))
    if not stop_time > 0:
        raise UserError(f"--stop-time {stop_time}: give a stop time after the start (0 s)")
    interval = args.output_interval
    if interval is None:
        interval = settings.get("output_interval")
    if interval is not None and not interval > 0:
        raise UserError(f"--output-interval {interval}: give a positive step in s")
    output_file = args.output_file or Path("out") / f"{args.fmu.stem}_{args.case.stem}.csv"
    result = run_fmu(args.fmu, description, case, stop_time, interval,
                     what=f"simulating {args.fmu} with {args.case}")
    output_file.parent.mkdir(parents=True, exist_ok=True)
    write_csv(str(output_file), result)
    print(f"wrote {output_file}")
    if args.plot:
        print(f"wrote {plot(output_file, args.case)}")
    return 0


def read_description(fmu):
    """fmpy's model description of a co-simulation FMU, or UserError naming the file."""
    from fmpy import read_model_description

    need_file(fmu, "FMU", "give a built FMU such as dist/swing_arm.fmu (`suspension-fmu build` "
              "writes them)")
    try:
        description = read_model_description(str(fmu))
    except Exception as exc:  # not a zip, no modelDescription.xml, invalid XML, ...
        raise UserError(f"{fmu}: fmpy cannot read it as an FMU ({one_line(exc)}): rebuild it with "
                        "`suspension-fmu build`") from None
    if description.coSimulation is None:
        raise UserError(f"{fmu}: not a co-simulation FMU: build it with `suspension-fmu build`")
    return description


def case_settings(path):
    """The case's sidecar `<case>.json` (cases/make_cases.py writes one beside each case: its
    stop time, output interval, units), or {} if it has none."""
    import json

    sidecar = Path(path).with_suffix(".json")
    if not sidecar.is_file():
        return {}
    try:
        settings = json.loads(sidecar.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise UserError(f"{sidecar}: not valid JSON ({one_line(exc)}): fix it, or write the "
                        "cases again with `suspension-fmu cases`") from None
    return settings if isinstance(settings, dict) else {}


def read_case(path, description, fmu):
    """The case file as fmpy's input array, checked against the FMU: a first column `time`,
    increasing, every other column an input of the FMU, every value finite."""
    import numpy as np
    from fmpy.util import read_csv

    need_file(path, "case file", "give an fmpy input file such as cases/bump_50mm.csv "
              "(`suspension-fmu cases` writes them)")
    try:
        case = read_csv(str(path))
    except (ValueError, IndexError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not an fmpy input file ({one_line(exc)}): the first line names "
                        "the columns (time, then FMU inputs), every later line is numbers") from None
    names = case.dtype.names
    if names[0] != "time":
        raise UserError(f"{path}: the first column is {names[0]!r}: it must be 'time' (s)")
    inputs = [v.name for v in description.modelVariables
              if v.causality == "input" or v.variability == "tunable"]
    for name in names[1:]:
        if name not in inputs:
            close = difflib.get_close_matches(name, inputs, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise UserError(f"{path}: column {name!r} is not an input of {fmu}: {hint}rename or "
                            f"remove the column (`fmpy info {fmu}` lists the inputs)")
    for name in names:
        bad = np.flatnonzero(~np.isfinite(case[name]))
        if bad.size:
            raise UserError(f"{path}: column {name!r} has the value {case[name][bad[0]]} on data "
                            f"line {bad[0] + 1}: every value must be a finite number")
    if np.any(np.diff(case["time"]) < 0):
        raise UserError(f"{path}: column 'time' decreases: sort the rows by time")
    return case


def run_fmu(fmu, description, case, stop_time, output_interval, what):
    """fmpy.simulate_fmu with the case as input: every output, then the case's columns (see
    with_case); a bar over simulated time. fmpy's prints (its "missing input" warnings and the
    FMU's log) are captured: the warnings dropped, the log shown, and in the message of a failure."""
    from fmpy import simulate_fmu

    outputs = [v.name for v in description.modelVariables if v.causality == "output"]
    printed = io.StringIO()
    reached = [0.0]  # the last communication point (a disabled bar does not count)
    with progress_bar(total=stop_time, unit="s", desc=Path(fmu).stem,
                      bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s [{elapsed}<{remaining}]") as bar:
        def step_finished(time, recorder):
            bar.update(min(time, stop_time) - reached[0])
            reached[0] = min(time, stop_time)
            return True

        try:
            with contextlib.redirect_stdout(printed):
                result = simulate_fmu(str(fmu), input=case, stop_time=stop_time,
                                      output_interval=output_interval, output=outputs,
                                      step_finished=step_finished)
        except Exception as exc:  # anything fmpy raises here is about the FMU or its inputs
            raise UserError(failure(what, exc, reached[0], printed.getvalue())) from None
    for line in printed.getvalue().splitlines():
        if line.strip() and not line.startswith(MISSING_INPUT):
            print(line)
    return result if case is None else with_case(result, case)


def with_case(result, case):
    """The result with the case's columns after time, at the result's times (linear between the
    case's rows, as fmpy applies them): what the FMU was given from each communication point on.
    (Read back from the FMU after a step, an input is the one set at the step's start.)"""
    import numpy as np

    names = [n for n in case.dtype.names[1:] if n not in result.dtype.names]
    dtype = [("time", float)] + [(n, float) for n in names] + \
        [(n, result.dtype[n]) for n in result.dtype.names[1:]]
    table = np.empty(len(result), dtype=dtype)
    for name in result.dtype.names:
        table[name] = result[name]
    for name in names:
        table[name] = np.interp(result["time"], case["time"], case[name])
    return table


def failure(what, exc, time, printed):
    """The message of a run that failed: fmpy's exception, where, the FMU's log, the fix. A
    failed FMI call during the run (fmpy's FMICallException) is about the values the FMU was
    given; a failure to load or instantiate is about the FMU itself."""
    from fmpy.fmi1 import FMICallException

    log = fmu_log(printed)
    message = f"{what}: {one_line(exc).rstrip('.')}"
    if isinstance(exc, FMICallException):
        message += f" after t = {time:.6g} s"
        fix = "change the input or parameter that the FMU names"
    else:
        fix = "rebuild the FMU with `suspension-fmu build`"
    return message + (f"; the FMU says: {log}" if log else "") + f": {fix}"


def fmu_log(text):
    """The FMU's log lines (fmpy prints them as "[STATUS] message") of captured fmpy output,
    joined into one line."""
    lines = [line.strip() for line in text.splitlines()
             if line.strip() and not line.startswith(MISSING_INPUT)]
    return " | ".join(lines)


def one_line(exc):
    """An exception's message on one line (fmpy's validation errors span several)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def plot(result_file, case_file):
    """tools/plot_result.py's figure of a corner's result: the PNG's path."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise UserError("--plot needs matplotlib: pip install 'suspension-fmu[plot]'") from None
    plot_result = import_script(PLOT_RESULT, "suspension_fmu_plot_result")
    try:
        return plot_result.plot(result_file, case_file)
    except (KeyError, ValueError) as exc:  # a result without a corner's columns
        raise UserError(f"{result_file}: cannot plot it ({one_line(exc)}): the plot is for a "
                        "corner FMU's result (travel, tyre.force.z, camber, toe)") from None


# -- cases -----------------------------------------------------------------------------------

def cases(args):
    """cases/make_cases.py's main with the arguments after `cases` (its --help tells them)."""
    make_cases = import_script(MAKE_CASES, "suspension_fmu_make_cases")
    argv0 = sys.argv[0]
    sys.argv[0] = "suspension-fmu cases"  # argparse's prog in the script's usage lines
    try:
        return make_cases.main(args.args) or 0
    finally:
        sys.argv[0] = argv0


# -- check -----------------------------------------------------------------------------------

CHECKS = ("fmpy validate", "fmpy simulate", "VDMCheck2", "C host")
SHORT_RUN = 0.1  # s: the simulations of `check`


def add_check_arguments(parser):
    parser.add_argument("fmus", nargs="+", type=Path, metavar="FMU", help="FMUs to check")
    parser.add_argument("--no-vdmcheck", action="store_true",
                        help="leave out VDMCheck2 (a JVM start, ~10 s an FMU)")
    parser.set_defaults(command=check)


def check(args):
    """Every check on every FMU, one line each: "<fmu>: <check>: pass|FAIL|skipped ...".
    Exit status 1 if any failed."""
    for fmu in args.fmus:
        need_file(fmu, "FMU", "give a built FMU such as dist/swing_arm.fmu")
    checks = [c for c in CHECKS if not (args.no_vdmcheck and c == "VDMCheck2")]
    failed = 0
    with tempfile.TemporaryDirectory(prefix="suspension_check_") as tmp, \
            progress_bar(total=len(args.fmus) * len(checks), unit="check") as bar:
        host = functools.cache(lambda: compile_host(Path(tmp)))  # compiled once, if needed
        for k, fmu in enumerate(args.fmus):
            for name in checks:
                bar.set_description(f"{fmu.name}: {name}")
                status, detail = run_check(name, fmu, Path(tmp) / f"fmu{k}", host)
                failed += status == "FAIL"
                line = f"{fmu}: {name}: {status}" + (f": {detail}" if detail else "")
                bar.write(line, file=sys.stdout)  # above the bar
                bar.update()
    print(f"{len(args.fmus)} FMU(s): " + (f"{failed} check(s) failed" if failed else "every check passed"))
    return 1 if failed else 0


def run_check(name, fmu, workdir, host):
    """(status, detail) of one check: status "pass", "FAIL" or "skipped"."""
    try:
        if name == "fmpy validate":
            return check_validate(fmu)
        if name == "fmpy simulate":
            return check_simulate(fmu)
        if name == "VDMCheck2":
            return check_vdmcheck(fmu)
        return check_host(fmu, workdir, host)
    except UserError as exc:
        return "FAIL", str(exc)


def check_validate(fmu):
    from fmpy.validation import validate_fmu

    try:
        problems = validate_fmu(str(fmu))
    except Exception as exc:  # a file fmpy cannot open at all
        return "FAIL", one_line(exc)
    if problems:
        return "FAIL", f"{len(problems)} problem(s): " + "; ".join(one_line(p) for p in problems[:3])
    return "pass", ""


def check_simulate(fmu):
    """A short fmpy run from the start values: instantiation (the GUID), initialization, steps."""
    description = read_description(fmu)
    result = run_fmu(fmu, description, None, SHORT_RUN, None, what=f"fmpy on {fmu}")
    return "pass", f"{len(result)} points to t = {result['time'][-1]:g} s"


def check_vdmcheck(fmu):
    """tools/vdmcheck.sh: exit 0 no errors, 1 errors, 2 the tool could not be fetched or run."""
    if shutil.which("java") is None:
        return "skipped", "no java"
    if shutil.which("bash") is None:
        return "skipped", "no bash"
    proc = subprocess.run(["bash", str(source_file(VDMCHECK)), str(fmu)], capture_output=True,
                          text=True, timeout=900)
    if proc.returncode == 0:
        return "pass", ""
    findings = [line.strip() for line in (proc.stdout + proc.stderr).splitlines()
                if line.strip() and not line.startswith("==")]
    detail = "; ".join(findings[-5:])[:600]
    if proc.returncode == 2:
        return "skipped", f"VDMCheck2 could not be fetched or run: {detail}"
    return "FAIL", detail


def compile_host(folder):
    """tests/host/fmi_host.c compiled as the tests compile it: its path, or None and why."""
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        return None, f"no C compiler ('{cc}')"
    host = folder / "fmi_host"
    proc = subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-o", str(host),
                           str(source_file(HOST_SOURCE)), "-ldl"], capture_output=True, text=True)
    if proc.returncode != 0:
        return None, f"{HOST_SOURCE} did not compile: {one_line(proc.stderr)[:300]}"
    return host, ""


def check_host(fmu, workdir, host):
    """The plain C master (tests/host/fmi_host.c) on the unzipped FMU: a short run from the
    start values, with no PYTHONPATH or LD_PRELOAD, as any C tool runs it."""
    executable, why = host()
    if executable is None:
        return "skipped", why
    description = read_description(fmu)
    try:
        with zipfile.ZipFile(fmu) as archive:
            archive.extractall(workdir)
    except zipfile.BadZipFile as exc:
        return "FAIL", f"not a zip file: {exc}"
    step = (description.defaultExperiment.stepSize if description.defaultExperiment
            and description.defaultExperiment.stepSize else 1e-3)
    vrs = [v.valueReference for v in description.modelVariables if v.causality == "output"][:64]
    out = workdir / "host.csv"
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "LD_LIBRARY_PATH")}
    proc = subprocess.run([str(executable), "-q", "-o", ",".join(map(str, vrs)), str(workdir),
                           description.coSimulation.modelIdentifier, description.guid,
                           str(SHORT_RUN), repr(float(step)), str(out)],
                          env=env, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        messages = [line for line in proc.stderr.splitlines()
                    if line.startswith(("LOG", "CALL", "fmi_host"))] or proc.stderr.splitlines()
        return "FAIL", f"exit status {proc.returncode}: " + " | ".join(messages[:4])[:600]
    rows = out.read_text().splitlines()[1:]
    values = [float(x) for row in rows for x in row.split(",")]
    if not all(math.isfinite(x) for x in values):
        return "FAIL", f"non-finite outputs in {len(rows)} rows"
    return "pass", f"{len(rows)} rows of {len(vrs)} outputs to t = {SHORT_RUN:g} s"


# -- the command line ------------------------------------------------------------------------

def make_parser():
    parser = argparse.ArgumentParser(prog="suspension-fmu", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)
    add_build_arguments(commands.add_parser(
        "build", help="build corner FMUs from model files (or a whole vehicle)",
        description="Build FMI 2.0 co-simulation FMUs from suspension model files (models/*.toml) "
        "into dist/, or with --vehicle a whole vehicle's FMUs and SSP systems."))
    add_simulate_arguments(commands.add_parser(
        "simulate", help="simulate an FMU on a road case with fmpy, to CSV (and a plot)",
        description="Simulate an FMU with fmpy, a road case (fmpy input file) as its input; write "
        "the result as CSV and, with --plot, a PNG beside it. Inputs the case does not drive keep "
        "their start values."))
    cases_parser = commands.add_parser(
        "cases", help="write the road cases (cases/make_cases.py)", add_help=False,
        usage="suspension-fmu cases [ARGS ...]",
        description="Run cases/make_cases.py with ARGS (its --help lists them).")
    cases_parser.set_defaults(command=cases, passes_arguments_on=True)
    add_check_arguments(commands.add_parser(
        "check", help="check FMUs: fmpy validate and simulate, VDMCheck2, the plain C host",
        description="Check FMUs: fmpy's validation, a short fmpy run, VDMCheck2 (tools/vdmcheck.sh, "
        "when java is installed) and a short run in the plain C host tests/host/fmi_host.c. One "
        "line per check; exit status 1 if any check failed."))
    from study.cli import add_parser as add_study_parser  # fmu_src/study: design studies on Dask
    add_study_parser(commands)
    from . import report  # fmu_src/suspension_fmu/report.py imports this module: registered here

    report.add_parser(commands)
    return parser


def run(args):
    """Run a parsed command; a UserError becomes one "error:" line and exit status 1."""
    try:
        return args.command(args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def main(argv=None):
    """The console entry point `suspension-fmu`: its exit status."""
    parser = make_parser()
    # `cases` hands every argument after it, --help included, to cases/make_cases.py
    args, rest = parser.parse_known_args(argv)
    if getattr(args, "passes_arguments_on", False):
        args.args = rest
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
