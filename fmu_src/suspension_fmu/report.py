"""`suspension-fmu report`: every road case through every corner FMU with fmpy, the checks, and
one page to look at: out/report/index.html, with its PNG figures beside it (no network needed).

What it does, in order:

1. plans the runs as `./run simulate` does: every case of cases/ on every FMU (a spin case on its
   own model only); the long cases (more than 2000 rows: the sine sweep, the random roads) on
   one FMU only, `--full-fmu` (default double_wishbone), to keep the report to a few minutes;
2. runs each with fmpy (the FMU unzipped once), the sidecar's stop time and output interval;
   a road the FMU refuses (beyond its reach) is kept as a failed run with the FMU's message;
3. computes the checks (report_checks.py): the book's eqs 4.336-4.338, the gyroscopic moment,
   statics, energy, convergence, FMU = core for every run, wheel hop, the sweep, the random roads;
4. draws the figures (report_plots.py) and writes the page.

Exit status 0 when every check passed or failed as its case announces (a road beyond reach),
1 otherwise; the page is written either way.
"""

import contextlib
import dataclasses
import html
import io
import json
import tempfile
import time
from pathlib import Path

from . import cli, report_checks, report_plots
from .case_checks import core_of_fmu
from .report_checks import guarded
from .cli import ROOT, UserError

CASES = ROOT / "cases"
LONG_CASE_ROWS = 2000  # more rows than this: a long case, run on --full-fmu only
FULL_FMU = "double_wishbone"
FIGURES = ("case_*.png", "kinematics_*.png", "transmissibility_*.png")  # report_plots' file names
# the order of the groups in the table of checks
GROUPS = ("book", "gyroscopic", "statics", "energy", "convergence", "fmu = core", "wheel hop", "sweep",
          "random roads", "runs")


@dataclasses.dataclass
class Run:
    """One case through one FMU: its inputs, and the result or the FMU's refusal."""

    fmu_name: str
    case: str
    rows: object
    stop_time: float
    interval: float
    beyond_reach: bool
    result: object = None
    reached: float = 0.0  # the last communication point fmpy finished
    message: str = ""


def add_parser(commands):
    """Register `suspension-fmu report` with its options."""
    parser = commands.add_parser(
        "report", help="run every case through every FMU, check them, write out/report/index.html",
        description="Run every road case of cases/ through every corner FMU of dist/ with fmpy "
        "(the long cases, the sine sweep and the random roads, through --full-fmu only), compute "
        "the checks (the book's eqs 4.336-4.338, the gyroscopic moment, statics, energy, "
        "convergence, FMU = core, wheel hop, the sweep) and write a page with the plots and the "
        "table of checks: out/report/index.html, its PNGs beside it. Exit status 1 if a check "
        "failed that its case does not announce (a road beyond reach is a reported failure).")
    parser.add_argument("fmus", nargs="*", type=Path, metavar="FMU",
                        help="corner FMUs (default: every dist/*.fmu, `python build_fmu.py` builds them)")
    parser.add_argument("--cases", nargs="+", metavar="CASE",
                        help="case names of cases/ (default: all), e.g. bump_50mm step_5mm")
    parser.add_argument("--full-fmu", default=FULL_FMU, metavar="NAME",
                        help=f"the FMU that also runs the long cases (default: {FULL_FMU}; the first "
                        "FMU if it is not among them)")
    parser.add_argument("--convergence", nargs="*", metavar="NAME",
                        help="the FMUs whose convergence against a converged solution is checked "
                        "(default: all; each takes 5-30 s; none with no NAME)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "report",
                        help="the report folder (default: out/report/)")
    parser.set_defaults(command=report)
    return parser


# -- the plan -----------------------------------------------------------------------------------

def sidecars(names):
    """name -> sidecar of the cases (all of cases/ if `names` is None), or UserError."""
    found = {p.stem: p for p in sorted(CASES.glob("*.json"))}
    if not found:
        raise UserError(f"{CASES}: no cases (<case>.json): write them with `suspension-fmu cases`")
    for name in names or ():
        if name not in found:
            raise UserError(f"--cases {name}: no cases/{name}.json: give one of {', '.join(found)}")
    return {name: cli.case_settings(found[name]) for name in (names or found)}


def plan(fmus, cases, full):
    """[(fmu path, case name)] in order: a case for certain models only on those, a long case
    only on the FMU named `full`."""
    out = []
    for fmu in fmus:
        for name, side in cases.items():
            if side.get("models") is not None and fmu.stem not in side["models"]:
                continue
            if side["stop_time"] / side["row_spacing"] > LONG_CASE_ROWS and fmu.stem != full:
                continue
            out.append((fmu, name))
    return out


# -- running ------------------------------------------------------------------------------------

def simulate(folder, description, run):
    """fmpy.simulate_fmu of the run's case on the unzipped FMU; fills run.result, or on a
    refusal run.message (fmpy's exception and the FMU's log, one line)."""
    from fmpy import simulate_fmu

    outputs = [v.name for v in description.modelVariables if v.causality == "output"]
    printed = io.StringIO()

    def step_finished(t, recorder):
        run.reached = t
        return True

    try:
        with contextlib.redirect_stdout(printed):
            result = simulate_fmu(str(folder), input=run.rows, stop_time=run.stop_time,
                                  output_interval=run.interval, output=outputs,
                                  model_description=description, step_finished=step_finished)
    except Exception as exc:  # a refusal (FMICallException) or any other failure of the run
        run.message = cli.failure(f"{run.fmu_name} with {run.case}", exc, run.reached, printed.getvalue())
        return run
    run.result = cli.with_case(result, run.rows)
    return run


def corner_core(fmu, folder, description):
    """The core of a corner FMU (case_checks.FmuCore), or UserError for another FMU."""
    try:
        return core_of_fmu(folder, description)
    except (OSError, KeyError, ValueError) as exc:
        raise UserError(f"{fmu}: not a corner FMU of this project ({cli.one_line(exc)}): give the "
                        "FMUs `python build_fmu.py` writes into dist/") from None


def unzip(fmu, folder):
    """The FMU unzipped into `folder` and its model description (UserError if not an FMU)."""
    from fmpy import extract

    description = cli.read_description(fmu)
    extract(str(fmu), str(folder))
    return description


# -- the report ---------------------------------------------------------------------------------

def report(args):
    """Plan, run, check, plot and write the page; the exit status."""
    start = time.monotonic()
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise UserError("the report needs matplotlib: pip install 'suspension-fmu[plot]'") from None
    fmus = args.fmus or sorted((ROOT / "dist").glob("*.fmu"))
    if not fmus:
        raise UserError(f"{ROOT / 'dist'}: no FMUs: build them with `python build_fmu.py` "
                        "(or `suspension-fmu build`), or name them")
    for fmu in fmus:
        cli.need_file(fmu, "FMU", "give a built FMU such as dist/swing_arm.fmu")
    names = [f.stem for f in fmus]
    if len(set(names)) < len(names):
        raise UserError(f"FMUs of the same name ({', '.join(str(f) for f in fmus)}): give each model once")
    full = args.full_fmu if args.full_fmu in names else names[0]
    for name in args.convergence or ():
        if name not in names:
            raise UserError(f"--convergence {name}: not one of the report's FMUs ({', '.join(names)})")
    cases = sidecars(args.cases)
    planned = plan(fmus, cases, full)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    for pattern in FIGURES:  # the figures of an earlier report
        for old in out.glob(pattern):
            old.unlink()
    with tempfile.TemporaryDirectory(prefix="suspension_report_") as tmp, \
            cli.progress_bar(total=len(planned) * 2 + len(fmus) * 3 + 2, unit="task") as bar:
        @contextlib.contextmanager
        def stage(text):  # one task of the bar: its name shown while it runs
            bar.set_description(text)
            yield
            bar.update()

        cores, runs = {}, []
        for fmu in fmus:
            folder = Path(tmp) / fmu.stem
            description = unzip(fmu, folder)
            cores[fmu.stem] = (corner_core(fmu, folder, description), folder, description)
        for fmu, case in planned:
            with stage(f"{fmu.stem}: {case}"):
                side = cases[case]
                _, folder, description = cores[fmu.stem]
                rows = cli.read_case(CASES / side["file"], description, fmu)
                run = Run(fmu.stem, case, rows, float(side["stop_time"]), float(side["output_interval"]),
                          fmu.stem in side["settings"].get("beyond_reach", []))
                runs.append(simulate(folder, description, run))
        convergence = names if args.convergence is None else args.convergence
        checks, figures = compute(runs, cores, cases, full, convergence, out, stage)
    checks.sort(key=lambda c: GROUPS.index(c.group) if c.group in GROUPS else len(GROUPS))
    elapsed = time.monotonic() - start
    page = write_page(out, runs, checks, figures, fmus, full, elapsed)
    failed = [c for c in checks if not c.passed and not c.expected]
    expected = [c for c in checks if not c.passed and c.expected]
    print(f"{len(checks)} checks: {len(checks) - len(failed) - len(expected)} passed, "
          f"{len(expected)} failed as their case announces (beyond reach), {len(failed)} failed")
    for c in failed:
        print(f"FAIL {c.subject}: {c.name}: {c.measured}")
    print(f"wrote {page} in {elapsed:.0f} s")
    return 1 if failed else 0


def compute(runs, cores, cases, full, convergence, out, stage):
    """The checks and the figures: ([Check], {fmu name: [(title, png)]}). `stage(text)`: a
    context manager around each task (the progress bar)."""
    checks, figures = [], {name: [] for name in cores}
    with stage("the book, the gyroscopic moment"):
        checks += hand_checks(cores)
    for name, (core, _, _) in cores.items():
        mine = [r for r in runs if r.fmu_name == name]
        with stage(f"{name}: statics, energy"):
            checks += statics_energy_checks(name, core, mine)
        with stage(f"{name}: convergence"):
            if name in convergence:
                checks.append(guarded("convergence", "convergence", name,
                                      lambda: report_checks.convergence_check(core.model, core.tables, core.max_step)))
        with stage(f"{name}: kinematics"):
            try:
                spring = next(iter(core.model.springs))
                figures[name].append(("camber, toe and motion ratio",
                                      report_plots.kinematics_figure(out, name, core.corner(), spring, mine)))
            except Exception as exc:  # a figure that cannot be drawn is a failure, not the end
                checks.append(report_checks.Check("runs", "kinematics figure", name,
                                                  f"not drawn: {type(exc).__name__}: {exc}", "", "", False))
    for run in runs:
        with stage(f"{run.fmu_name}: checking {run.case}"):
            core, _, description = cores[run.fmu_name]
            rows, more = case_checks_of(run, core, description, cases[run.case]["settings"], out)
            checks += rows
            figures[run.fmu_name] += more
    with stage("random roads"):
        iso = [r for r in runs if r.fmu_name == full and r.case[:-1] == "iso8608_class_" and r.result is not None]
        if len(iso) > 1:
            checks.append(guarded("random roads", "random roads", full, lambda: report_checks.random_road_check(iso)))
    return checks, figures


def hand_checks(cores):
    """The book's eqs 4.336-4.338 (double wishbone) and the gyroscopic moment (swing arm): the
    core with the model file's data, on the FMU's tables where that FMU is in the report, else
    on tables solved here (a few seconds)."""
    from suspension.corner import Corner
    from suspension.model import load_model
    from suspension.tables import Tables

    def rows(name, build):
        model = load_model(ROOT / "models" / f"{name}.toml")
        tables = cores[name][0].tables if name in cores else Tables.build(model)
        return build(model, Corner(model, tables=tables, native=False))  # inverse dynamics: no steps

    checks = []
    for group, name, build in (("book", "double_wishbone", report_checks.book_checks),
                               ("gyroscopic", "swing_arm", report_checks.gyroscopic_checks)):
        checks += guarded(group, f"{group}: hand calculation", name, lambda: rows(name, build), many=True)
    return checks


def statics_energy_checks(name, core, runs):
    """Statics (the FMU's outputs at t = 0 of a run on a level road, else the core's at rest)
    and energy of one corner."""
    at_rest = next((r for r in runs if r.result is not None and "road.z" in r.result.dtype.names
                    and r.result["road.z"][0] == 0.0), None)
    if at_rest is not None:
        row0 = {n: float(at_rest.result[n][0]) for n in at_rest.result.dtype.names}
        source = f"FMU, {at_rest.case} at t = 0"
    else:
        row0, source = core.corner().evaluate(), "core at rest"
    checks = guarded("statics", "statics", name, lambda: report_checks.statics_checks(core.model, row0, source),
                     many=True)
    checks.append(guarded("energy", "energy", name, lambda: report_checks.energy_check(core.model, core.tables)))
    return checks


def case_checks_of(run, core, description, settings, out):
    """The checks of one run (it ran, FMU = core; wheel hop on the step, the sweep's) and its
    figures: ([Check], [(title, png)])."""
    units = {v.name: v.unit for v in description.modelVariables}
    checks = [report_checks.run_check(run),
              guarded("fmu = core", f"{run.case}: FMU = core", run.fmu_name,
                      lambda: report_checks.fmu_core_check(run, core, units))]
    if run.result is None:
        return checks, []
    figures = []
    if run.case == "step_5mm":
        checks.append(guarded("wheel hop", "step_5mm: wheel hop", run.fmu_name,
                              lambda: report_checks.wheel_hop_check(run, core, settings)))
    if run.case == "sine_sweep_2mm":
        def sweep():
            rows, tr = report_checks.sweep_checks(run, core, settings)
            figures.append(("transmissibility", report_plots.transmissibility_figure(out, run.fmu_name, tr)))
            return rows
        checks += guarded("sweep", "sine_sweep_2mm", run.fmu_name, sweep, many=True)
    elements = list(core.model.springs) + list(core.model.dampers)
    try:
        figures.append((run.case, report_plots.case_figure(out, run, elements)))
    except Exception as exc:  # a figure that cannot be drawn is a failure, not the end
        checks.append(report_checks.Check("runs", f"{run.case}: figure", run.fmu_name,
                                          f"not drawn: {type(exc).__name__}: {exc}", "", "", False))
    return checks, figures


# -- the page -----------------------------------------------------------------------------------

STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #eee; }
tr.pass td.status { color: #070; font-weight: bold; }
tr.fail td.status { color: #b00; font-weight: bold; }
tr.expected td.status { color: #a60; font-weight: bold; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.3em 0; }
code { background: #f4f4f4; padding: 0 3px; }
"""


def write_page(out, runs, checks, figures, fmus, full, elapsed):
    """<out>/index.html (and checks.json, the table as data): the summary, the table of checks,
    the figures per FMU."""
    e = html.escape
    failed = sum(not c.passed and not c.expected for c in checks)
    expected = sum(not c.passed and c.expected for c in checks)
    lines = ["<!DOCTYPE html>", "<html lang='en'><head><meta charset='utf-8'>",
             "<title>suspension-fmu report</title>", f"<style>{STYLE}</style></head><body>",
             "<h1>suspension-fmu report</h1>",
             f"<p>{len(runs)} runs of {len({r.case for r in runs})} cases on {len(fmus)} FMUs "
             f"({', '.join(e(f.name) for f in fmus)}) with fmpy, written by <code>suspension-fmu report</code> "
             f"in {elapsed:.0f} s. The long cases (more than {LONG_CASE_ROWS} rows: the sine sweep and "
             f"the ISO 8608 random roads) ran on <b>{e(full)}</b> only, as <code>./run simulate</code> "
             "does; every run's stop time and output interval are its sidecar's (cases/&lt;case&gt;.json).</p>",
             f"<p id='summary'><b>{len(checks)} checks: {len(checks) - failed - expected} passed, "
             f"{expected} failed as their case announces (a road beyond the corner's reach), "
             f"{failed} failed.</b></p>",
             "<p>Contents: <a href='#checks'>the table of checks</a>; the figures of "
             + ", ".join(f"<a href='#fmu-{e(name)}'>{e(name)}</a>" for name in figures) + ".</p>",
             "<h2>Checks</h2>",
             "<p>Every figure is computed now, from the FMUs in the report (through fmpy) or from the "
             "core with their own tables, against an independent reference.</p>",
             "<table id='checks'><tr><th>check</th><th>model</th><th>measured</th><th>reference</th>"
             "<th>rule</th><th>status</th></tr>"]
    for c in checks:
        css = "pass" if c.passed else ("expected" if c.expected else "fail")
        lines.append(f"<tr class='{css}' data-group='{e(c.group)}'><td>{e(c.name)}</td><td>{e(c.subject)}</td>"
                     f"<td>{e(c.measured)}</td><td>{e(c.reference)}</td><td>{e(c.rule)}</td>"
                     f"<td class='status'>{e(c.status)}</td></tr>")
    lines.append("</table>")
    for name, items in figures.items():
        lines.append(f"<h2 id='fmu-{e(name)}'>{e(name)}</h2>")
        refused = [r for r in runs if r.fmu_name == name and r.result is None]
        for r in refused:
            lines.append(f"<p class='refused'><b>{e(r.case)}: refused</b> — {e(r.message)}</p>")
        for title, png in items:
            lines.append(f"<h3>{e(title)}</h3><img src='{e(png)}' alt='{e(name)}: {e(title)}'>")
    lines.append("</body></html>")
    page = out / "index.html"
    page.write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out / "checks.json").write_text(json.dumps([dataclasses.asdict(c) | {"status": c.status} for c in checks],
                                                indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    return page
