"""`suspension-fmu study STUDY`: a design study, on a local Dask cluster or an existing one.

    suspension-fmu study studies/double_wishbone_lhs50.toml              # local cluster, all cores
    suspension-fmu study studies/swing_arm_faults.toml --workers 2
    suspension-fmu study FILE --scheduler tcp://host:8786                # an existing cluster
    suspension-fmu study FILE --serial                                   # no Dask: in this process

Registered on suspension_fmu.cli's subcommands by `add_parser(commands)`; a user's mistake is a
UserError there (one "error:" line, no traceback).
"""

import sys
from pathlib import Path

from suspension_fmu import cli as _cli
from suspension_fmu.cli import ROOT, progress_bar


def _user_error_class():
    """The UserError that the running command line catches: `python -m suspension_fmu.cli`
    runs that file as __main__, a module apart from suspension_fmu.cli, with its own class."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name == "suspension_fmu.cli" and hasattr(main, "UserError"):
        return main.UserError
    return _cli.UserError


def UserError(message):  # noqa: N802 - raised like the class it returns
    return _user_error_class()(message)


def add_parser(commands):
    """Add the `study` subcommand to the argparse subparsers `commands` (make_parser's)."""
    parser = commands.add_parser(
        "study", help="run a design study (a study file: model, case, parameters, design, metrics) on Dask",
        description="Run a design study: every point of the study file's design (full factorial, "
        "Latin hypercube or a list) through the core of the model (or its FMU), on a local Dask "
        "cluster (default: this machine's cores) or an existing scheduler. Writes "
        "<out>/<name>/results.csv (one row per point: inputs, metrics, status, error, timing), "
        "results.json (units), the plots, and one file per finished point in points/: run the "
        "same command again to resume a stopped study. See studies/README.md.")
    parser.add_argument("file", type=Path, metavar="STUDY", help="the study file, e.g. studies/double_wishbone_lhs50.toml")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="address of a running dask scheduler (tcp://host:8786); its workers need "
                        "this project installed. Default: a local cluster")
    parser.add_argument("--workers", type=int, metavar="N",
                        help="worker processes of the local cluster (default: the machine's cores)")
    parser.add_argument("--serial", action="store_true", help="run the points in this process, without Dask")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "study",
                        help="output folder (default: out/study/); the study writes <out>/<name>/")
    parser.add_argument("--cache", type=Path, metavar="DIR",
                        help="kinematic-table cache shared by the workers of each machine (default: "
                        "$SUSPENSION_FMU_CACHE or ~/.cache/suspension-fmu/tables on each worker's machine)")
    parser.add_argument("--no-plots", action="store_true", help="write the table only")
    parser.set_defaults(command=study)


def study(args):
    from .runner import _finished, run_study
    from .spec import StudyError, load_study

    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: give at least 1 (or --serial)")
    if args.serial and args.scheduler:
        raise UserError("--serial and --scheduler: give one of them")
    try:
        spec = load_study(args.file)
    except StudyError as exc:
        raise UserError(str(exc)) from None
    cache = str(args.cache.resolve()) if args.cache else None
    out = args.out.resolve()
    done = len(_finished(out / spec.name / "points", spec)) if (out / spec.name / "points").is_dir() else 0
    print(f"{spec.name}: {len(spec.points)} points ({spec.design['type']}), {spec.model.name}, "
          f"{spec.case.name} to {spec.stop_time:g} s, run: {spec.run}", flush=True)
    finished = [done]
    try:
        with progress_bar(total=len(spec.points), initial=done, unit="point", desc=spec.name) as bar:
            def tick(row):
                finished[0] += 1
                bar.update()
                if row["status"] != "ok":
                    bar.write(f"point {row['index']}: {row['status']}: {row['error']}", file=sys.stdout)

            outcome = run_study(spec, out, scheduler=args.scheduler, workers=args.workers,
                                serial=args.serial, cache=cache, on_point=tick,
                                log=lambda line: bar.write(line, file=sys.stdout))
    except StudyError as exc:
        raise UserError(str(exc)) from None
    except KeyboardInterrupt:
        print(f"stopped: {finished[0]} of {len(spec.points)} points are in {out / spec.name / 'points'}; "
              "run the same command again to go on from there", file=sys.stderr)
        raise
    rows = outcome.rows
    counts = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    summary = ", ".join(f"{n} {s}" for s, n in counts.items())
    where = "serially" if args.serial else f"on {outcome.workers} Dask worker(s)"
    ran = f"{outcome.computed} computed {where}" if outcome.computed else "nothing to compute"
    print(f"wrote {outcome.table}: {len(rows)} points ({summary}); {ran} in {outcome.seconds:.1f} s, "
          f"{outcome.reused} read back")
    if not args.no_plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("plots skipped: they need matplotlib (pip install 'suspension-fmu[plot]')")
            return 0
        from . import metrics
        from .plots import plot_study
        from suspension.model import load_model

        names = metrics.names(load_model(spec.model), spec.metrics)
        units = {p.name: p.unit for p in spec.parameters}
        for path in plot_study(rows, list(units), names, units, outcome.folder, spec.name):
            print(f"wrote {path}")
    return 0
