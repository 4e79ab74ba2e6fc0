"""The kinematic tables of a design point, cached by content on each machine.

The tables (suspension.tables.Nodes) depend on the geometry and the masses only: on the model's
points and bodies, as the FMU's slave decides when it re-solves them (`SuspensionSlave._model`:
`rebuild = points != base.points or bodies != base.bodies`). A point that moves a hardpoint gets
its own tables; every other point uses those of the model file's geometry. They are cached by
vehicle.build.corner_nodes, the cache the vehicle build uses for its corners (a file
`<model>_<hash>.npz`, the hash of the model data and of the core's source), in a folder shared by
all workers of one machine. A lock file per table makes a second worker that asks for tables
being solved wait for them instead of solving them again: a repeated point never solves twice on
one machine. Each worker process also keeps the last tables it built (Tables, the splines) in
memory.
"""

import fcntl
import os
import time
from collections import OrderedDict
from pathlib import Path

DEFAULT_CACHE = "~/.cache/suspension-fmu/tables"  # per user and machine; $SUSPENSION_FMU_CACHE overrides
_MEMORY = OrderedDict()  # cache file -> Tables, in this process
_MEMORY_SIZE = 8


def cache_dir(cache=None):
    """The folder of the cache on this machine: `cache`, else $SUSPENSION_FMU_CACHE, else
    ~/.cache/suspension-fmu/tables. Resolved on the worker, so that each machine has its own."""
    return Path(os.path.expanduser(cache or os.environ.get("SUSPENSION_FMU_CACHE") or DEFAULT_CACHE))


def geometry(base, model):
    """The model the tables are solved for: the base model with `model`'s points and bodies
    (spring, damper and tyre data do not enter the tables, and would only split the cache)."""
    return base.replace(points=model.points, bodies=model.bodies)


def tables_for(base, model, cache=None):
    """(Tables, how, seconds): the tables of `model`'s geometry, `how` = "memory" (this process
    had them), "cached" (read from the machine's cache) or "solved" (solved here and cached)."""
    from suspension.mechanism import Mechanism
    from suspension.tables import Tables
    from vehicle.build import _nodes_key, corner_nodes

    start = time.perf_counter()
    key_model = geometry(base, model)
    folder = cache_dir(cache)
    file = folder / f"{key_model.name}_{_nodes_key(key_model)}.npz"
    tables = _MEMORY.get(file)
    if tables is not None:
        _MEMORY.move_to_end(file)
        return tables, "memory", time.perf_counter() - start
    folder.mkdir(parents=True, exist_ok=True)
    with open(file.with_suffix(".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when closed, also if the process dies
        try:
            how = "cached" if file.is_file() else "solved"
            nodes = corner_nodes(key_model, folder, progress=lambda message: None)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    tables = Tables(Mechanism(key_model), nodes)
    _MEMORY[file] = tables
    while len(_MEMORY) > _MEMORY_SIZE:
        _MEMORY.popitem(last=False)
    return tables, how, time.perf_counter() - start
