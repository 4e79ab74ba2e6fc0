"""A study's points, serially or on a Dask cluster, each written to disk as it finishes.

    <out>/<study name>/points/<id>.json   one file per finished point (written atomically by
                                          the client as the point's result arrives)
    <out>/<study name>/results.csv        one row per point, in design order
    <out>/<study name>/results.json       the columns' units and meanings, the counts, the times

A point's id is its index and a hash of the study's inputs (model, case, FMU files, stop time,
interval, run, metrics) and of its values: on a second run every point whose file is there is
read back, not computed again, so a stopped study resumes where it stopped, and a changed study
never reuses another's results.

On Dask each point is one task (`point-<study>-<id>`). A point's own faults come back as rows
(study.point); a worker that dies while running points is replaced by its nanny and the
scheduler runs its points again elsewhere; a point that kills every worker it is given
(distributed.scheduler.allowed-failures, 3 by default) becomes a row with status "error".
"""

import csv
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

from . import metrics as metric_mod
from .point import run_point

TIMING = ("run.tables", "run.start", "run.simulate", "run.metrics", "run.total", "run.tables_from",
          "run.worker")
COLUMN_NOTES = {
    "index": ("1", "the point's position in the design"),
    "id": ("", "index and hash of the study's inputs and the point's values: the name of its file in points/"),
    "status": ("", "ok; refused (a value beyond the FMU parameter's limits); infeasible (the model "
               "or the run fails: no equilibrium, beyond the mechanism's reach, hardpoints that do "
               "not assemble); error (anything else: a bug, or a point that killed its workers)"),
    "error": ("", "why the point failed, as the FMU or the core says it"),
    "run.tables": ("s", "kinematic tables: from this process's memory, the machine's cache, or solved"),
    "run.start": ("s", "corner built and its start equilibrium solved (FMU: instantiation and initialization)"),
    "run.simulate": ("s", "the case's communication steps"),
    "run.metrics": ("s", "the metrics from the run"),
    "run.total": ("s", "the point on its worker, wall clock"),
    "run.tables_from": ("", "memory, cached or solved"),
    "run.worker": ("", "host:pid of the process that ran the point"),
}


@dataclass
class Outcome:
    rows: list  # one dict per point, design order
    columns: list
    computed: int  # points run now
    reused: int  # points read back from points/
    folder: Path
    table: Path
    seconds: float
    workers: int  # 0: serial


def columns(study):
    from suspension.model import load_model

    model = load_model(study.model)
    return (["index", "id"] + [p.name for p in study.parameters] + ["status", "error"]
            + metric_mod.names(model, study.metrics) + list(TIMING))


def _write_json(path, data):
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def _finished(points, study):
    """index -> row of the points whose files are there and read back."""
    done = {}
    for i in range(len(study.points)):
        f = points / f"{study.point_id(i)}.json"
        if f.is_file():
            try:
                done[i] = json.loads(f.read_text())
            except ValueError:  # a file cut short by a crash: run the point again
                continue
    return done


def run_study(study, out, scheduler=None, workers=None, serial=False, cache=None, on_point=None,
              log=print):
    """Run every point of `study` not already in `<out>/<name>/points/`; write the table.
    `on_point(row)` after each point written (a progress bar; raising stops the study: what
    is written stays). `workers`: of the local cluster (default: this machine's cores)."""
    start = time.perf_counter()
    folder = Path(out) / study.name
    points = folder / "points"
    points.mkdir(parents=True, exist_ok=True)
    done = _finished(points, study)
    todo = [i for i in range(len(study.points)) if i not in done]
    if done:
        log(f"{study.name}: {len(done)} of {len(study.points)} points already finished in {points}; "
            f"running the other {len(todo)}")

    def finish(row):
        _write_json(points / f"{row['id']}.json", row)
        done[row["index"]] = row
        if on_point:
            on_point(row)

    n_workers = 0
    if todo and serial:
        for i in todo:
            finish(run_point(study.task(i), cache))
    elif todo:
        n_workers = _run_dask(study, todo, finish, scheduler, workers, cache, log)
    rows = [done[i] for i in range(len(study.points))]
    cols = columns(study)
    table = write_table(folder / "results.csv", rows, cols)
    seconds = time.perf_counter() - start
    counts = {s: sum(r["status"] == s for r in rows) for s in ("ok", "refused", "infeasible", "error")}
    notes = {c: COLUMN_NOTES.get(c) or _note(study, c) for c in cols}
    _write_json(folder / "results.json", {
        "study": str(study.path), "name": study.name, "description": study.description,
        "model": str(study.model), "case": str(study.case), "run": study.run, "native": study.native,
        "stop_time": study.stop_time, "output_interval": study.output_interval,
        "points": len(rows), "counts": counts, "computed": len(todo), "reused": len(rows) - len(todo),
        "workers": n_workers or ("serial" if serial else 0), "seconds": seconds,
        "columns": {c: {"unit": u, "meaning": m} for c, (u, m) in notes.items()}})
    return Outcome(rows, cols, len(todo), len(rows) - len(todo), folder, table, seconds, n_workers)


def _note(study, column):
    for p in study.parameters:
        if p.name == column:
            return p.unit, f"parameter: {p.reason}"
    doc = metric_mod.__doc__
    return metric_mod.unit(column), next((" ".join(line.split()[2:]) for line in doc.splitlines()
                                          if line.strip().startswith(column.split(".")[0] + " ")
                                          or line.strip().startswith(column.split(".")[0] + ".")), "")


def _run_dask(study, todo, finish, scheduler, workers, cache, log):
    """The points on a Dask cluster: an existing scheduler, or a local cluster of processes
    (one thread each: a point is pure-Python numerics that holds the GIL). Returns the number
    of workers."""
    from concurrent.futures import CancelledError

    from distributed import Client, LocalCluster, as_completed
    from distributed.scheduler import KilledWorker

    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                from .spec import StudyError
                raise StudyError(f"--scheduler {scheduler}: cannot connect ({exc}): give the address "
                                 "of a running dask scheduler, e.g. tcp://host:8786") from None
        else:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
        with client:
            n = len(client.nthreads())
            log(f"{study.name}: {len(todo)} points on {n} Dask worker(s) "
                f"({'scheduler ' + scheduler if scheduler else 'a local cluster'})")
            futures = {client.submit(run_point, study.task(i), cache,
                                     key=f"point-{study.name}-{study.point_id(i)}", pure=False): i
                       for i in todo}
            try:
                for future in as_completed(futures):
                    try:
                        row = future.result()
                    except KilledWorker as exc:
                        row = _error_row(study, futures[future], f"the point killed every worker it "
                                         f"was given (KilledWorker: {exc})")
                    except CancelledError:  # distributed's FutureCancelledError is one
                        continue
                    except Exception as exc:  # noqa: BLE001 - e.g. a worker that cannot import the project
                        row = _error_row(study, futures[future], f"{type(exc).__name__}: {exc}")
                    finish(row)
            except BaseException:  # stopped (Ctrl-C, a callback): what is written stays
                client.cancel(list(futures))
                raise
            return n
    finally:
        if cluster is not None:
            cluster.close()


def _error_row(study, index, message):
    from suspension.model import load_model

    row = {"index": index, "id": study.point_id(index), **study.points[index], "status": "error",
           "error": message}
    for name in metric_mod.names(load_model(study.model), study.metrics):
        row[name] = math.nan
    row.update({k: math.nan for k in TIMING[:5]})
    row.update({"run.tables_from": "", "run.worker": ""})
    return row


def write_table(path, rows, cols):
    """The CSV: floats as the shortest text that reads back as the same number."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in rows:
            w.writerow([repr(v) if isinstance(v, float) else v for v in (row.get(c, "") for c in cols)])
    os.replace(tmp, path)
    return path


def read_table(path):
    """The CSV back as a list of dicts (numbers as floats)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for k, v in row.items():
            try:
                row[k] = float(v)
            except ValueError:
                pass
    return rows
