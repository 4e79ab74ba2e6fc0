"""Design studies of a suspension corner on dask.distributed (`suspension-fmu study FILE`).

    spec.py     the study file (TOML) and its design points (full factorial, Latin hypercube, list)
    tables.py   the kinematic tables of moved hardpoints, cached by content on each machine
    point.py    one design point: parameters -> model -> a run (core or FMU) -> metrics, timed
    metrics.py  what a run is reduced to: joint peak forces, tyre-load RMS, travel, camber, toe,
                wheel hop
    runner.py   the points serially or on a Dask cluster, each written to disk as it finishes
    plots.py    each metric against each parameter, and the sensitivity ranking
    cli.py      the `study` subcommand of suspension-fmu
"""
