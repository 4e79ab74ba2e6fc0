"""Speed of a design study: the 50-point study on 1 and 2 Dask workers, and a point's cost.

    python benchmarks/bench_study.py [--points N] [--no-serial] [--no-fmu] [--out DIR]

1. The study studies/double_wishbone_lhs50.toml (50 points of the double wishbone on the 5 s
   ISO 8608 class C road) into a fresh folder each time (nothing resumed): in this process
   without Dask (serial), then on a local cluster of 1 and of 2 worker processes. Wall clock of
   run_study, cluster start-up included; the speed-up is 1 worker / 2 workers. The tables are in
   the cache before (solved in step 3), so the runs compare the points' work.
2. The cost per point, split (medians of the rows' run.* columns of the 2-worker run): tables
   (the cache), start-up (corner and start equilibrium), simulation, metrics; and the same point
   run through the FMU with fmpy (`run = "fmu"`), whose start-up is instantiation and
   initialization; and the core with its compiled step (`native = true`), where it builds.
3. The tables: a re-solve of moved hardpoints for the steered double wishbone (travel x rack
   tables) and the unsteered swing arm (travel only), then the same tables read from the
   machine's cache and from the process's memory; and the FMU's start-up with a moved hardpoint
   (it re-solves inside fmi2ExitInitializationMode: it cannot be handed the cached tables).

All figures come from one run on this machine (2 cores here, shared): compare the ratios.
"""

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fmu_src"))

from study import tables as table_cache  # noqa: E402
from study.point import run_point  # noqa: E402
from study.runner import run_study  # noqa: E402
from study.spec import load_study  # noqa: E402

STUDY = ROOT / "studies" / "double_wishbone_lhs50.toml"


def quiet(*_):
    pass


def timed_study(study, out, **options):
    outcome = run_study(study, out, log=quiet, **options)
    assert outcome.computed == len(study.points), "a fresh folder: nothing resumed"
    bad = [r for r in outcome.rows if r["status"] != "ok"]
    return outcome, bad


def _spin(n):
    start = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - start


def cpu_ceiling(n=6_000_000):
    """The speed-up two processes can get on this machine now (its other load included): the
    same pure-Python loop in one process, then in two at once; 2 t_one / t_two."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2) as pool:
        list(pool.map(_spin, [1000, 1000]))  # both started
        start = time.perf_counter()
        pool.submit(_spin, n).result()
        one = time.perf_counter() - start
        start = time.perf_counter()
        list(pool.map(_spin, [n, n]))
        two = time.perf_counter() - start
    return 2 * one / two


def split(rows, what):
    keys = ("run.tables", "run.start", "run.simulate", "run.metrics", "run.total")
    med = {k: statistics.median(r[k] for r in rows) for k in keys}
    print(f"  {what:<38s}" + "  ".join(f"{k[4:]} {1e3 * v:8.1f} ms" for k, v in med.items()))
    return med


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=None, help="first N points of the design (default: all 50)")
    parser.add_argument("--no-serial", action="store_true", help="leave out the run without Dask")
    parser.add_argument("--no-fmu", action="store_true", help="leave out the FMU's figures")
    parser.add_argument("--out", type=Path, default=Path(tempfile.mkdtemp(prefix="bench_study_")))
    args = parser.parse_args(argv)
    cache = str(args.out / "tables")
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the start; out {args.out}")
    print(f"  two processes of a pure-Python loop run {cpu_ceiling():.2f}x as fast as one (2.00: two free cores)")

    # 3 first: the tables (and the cache the studies then use)
    from suspension.model import load_model

    print("\nkinematic tables of a moved hardpoint (solve, then the machine's cache, then memory):")
    for name, point in (("double_wishbone", "hardpoints.E.z"), ("swing_arm", "hardpoints.pivot.z")):
        path = ROOT / "models" / f"{name}.toml"
        base = load_model(path)
        moved = base.replace(points={**base.points, point.split(".")[1]:
                                     tuple(v + (0.01 if k == 2 else 0.0) for k, v in enumerate(base.points[point.split(".")[1]]))})
        figures = []
        for m in (base, moved):
            _, how, solve = table_cache.tables_for(base, m, cache)
            table_cache._MEMORY.clear()
            _, how2, read = table_cache.tables_for(base, m, cache)
            _, how3, memory = table_cache.tables_for(base, m, cache)
            figures.append((how, solve, how2, read, how3, memory))
        tables = table_cache._MEMORY[next(reversed(table_cache._MEMORY))]
        shape = f"{len(tables.nodes.s)} travel x {len(tables.nodes.u)} rack nodes"
        how, solve, how2, read, how3, memory = figures[1]
        print(f"  {name:<16s} ({shape}): {point} +10 mm: {how} {solve:6.2f} s, {how2} {1e3 * read:6.1f} ms, "
              f"{how3} {1e6 * memory:6.1f} us (the model file's geometry: {figures[0][0]} {figures[0][1]:.2f} s)")

    study = load_study(STUDY)
    if args.points:
        study.points = study.points[:args.points]
    n = len(study.points)
    print(f"\n{study.name}: {n} points, {study.case.name} to {study.stop_time:g} s, run: {study.run}")
    runs = {}
    if not args.no_serial:
        outcome, bad = timed_study(study, args.out / "serial", serial=True, cache=cache)
        runs["serial"] = outcome
        print(f"  serial (no Dask)   {outcome.seconds:7.1f} s   {outcome.seconds / n:6.2f} s a point   failed {len(bad)}")
    for workers in (1, 2):
        outcome, bad = timed_study(study, args.out / f"w{workers}", workers=workers, cache=cache)
        runs[workers] = outcome
        busy = sum(r["run.total"] for r in outcome.rows)
        print(f"  {workers} worker(s)        {outcome.seconds:7.1f} s   {outcome.seconds / n:6.2f} s a point   "
              f"failed {len(bad)}   points' own time {busy:6.1f} s")
    speedup = runs[1].seconds / runs[2].seconds
    busy = sum(r["run.total"] for r in runs[2].rows) / runs[2].seconds
    print(f"  speed-up 1 -> 2 workers: {speedup:.2f}x (wall clock, local cluster start-up included); "
          f"points running at once on 2 workers: {busy:.2f} on average")
    print(f"  the speed-up two processes of a pure-Python loop get on this machine now: {cpu_ceiling():.2f}x "
          "(the ceiling its other load leaves)")

    print("\ncost per point (medians):")
    split(runs[2].rows, "core, 2-worker run")
    if not args.no_fmu:
        from suspension_fmu.build import build_fmu

        nodes = table_cache.tables_for(load_model(study.model), load_model(study.model), cache)[0].nodes
        fmu = build_fmu(study.model, args.out / "dist", progress=quiet, nodes=nodes)
        sample = range(0, n, max(1, n // 5))  # 5 points of the design
        fmu_rows = []
        for i in sample:
            task = study.task(i)
            fmu_rows.append(run_point({**task, "run": "fmu", "fmu": str(fmu)}, cache))
        split(fmu_rows, f"FMU through fmpy ({len(fmu_rows)} points)")
        core_rows = [run_point(study.task(i), cache) for i in sample]
        split(core_rows, f"core, same {len(core_rows)} points, this process")
        from suspension import kernel

        if kernel.load() is not None:
            native_rows = [run_point({**study.task(i), "native": True}, cache) for i in sample]
            if all(r["status"] == "ok" for r in native_rows):
                split(native_rows, "core, compiled step (native = true)")
            else:
                print(f"  core, compiled step: {native_rows[0]['error']}")
        worst = max(abs(a[k] - b[k]) / max(abs(a[k]), 1e-12) for a, b in zip(fmu_rows, core_rows)
                    for k in a if k.startswith(("peak_force", "tyre_load", "travel", "camber", "toe",
                                                    "wheel_hop", "bump", "rebound")))
        print(f"  FMU and core metrics agree to {worst:.1e} (relative, worst of the points)")
        task = study.task(0)
        moved = {**task, "values": {**task["values"], "hardpoints.E.z": load_model(study.model).points["E"][2] + 0.01}}
        row = run_point({**moved, "run": "fmu", "fmu": str(fmu)}, cache)
        print(f"  FMU, hardpoints.E.z +10 mm: start-up {row['run.start']:.2f} s (its own re-solve inside "
              f"initialization), simulation {row['run.simulate']:.2f} s; the core takes those tables from the "
              f"cache in {1e3 * run_point(moved, cache)['run.tables']:.1f} ms")
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
