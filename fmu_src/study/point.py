"""One design point: its parameter values -> the model -> a run of the case -> the metrics.

`run_point(task)` is what a Dask worker runs. It never raises for the point's own faults: a
value beyond an FMU parameter's limits ("refused"), a model those values break (hardpoints that
do not assemble, a spring that lifts the wheel off the road, no static equilibrium) or a run that
goes beyond the mechanism's reach ("infeasible") is a row with its message; an unexpected
exception is a row with status "error" and the exception's type and message.

**The run: the core, by default** (`run = "core"`): suspension.corner.Corner, the code every FMU
vendors, driven as fmpy drives an FMU (tests/test_cases.py checks that the two agree to 1e-12 of
each output's peak): the case's inputs interpolated by fmpy's own Input.interpolate at every
communication point, set before the step, the start at rest in equilibrium with the inputs at
t = 0. Why not the FMU: an FMU solves its kinematic tables for moved hardpoints inside
fmi2ExitInitializationMode, from its fixed parameters, and nothing in FMI lets a master hand it
tables solved before; so every point with a moved hardpoint would pay the re-solve (0.6 s for
swing_arm, 11-16 s for double_wishbone's travel x rack tables here) in every instance, and a
study could not share them between points or workers. The core takes the tables as an argument,
so they come from the machine's cache (study.tables). `run = "fmu"` runs the FMU through fmpy
instead (the parameters as start values), for a check of the FMU itself; its metrics that need
the model (stops, wheel hop) still use the core.

The core steps in Python (the reference) unless the study sets `native = true` (see _corner).

The parameter values become a model with the FMU's own code (SuspensionSlave._model, with the
FMU's parameter list from suspension_fmu.interface), so a study's `spring.stiffness` or
`hardpoints.E.z` means exactly what the FMU parameter of that name means, and a value outside
the FMU's limits is refused with the FMU's message.

Timing columns (`run.*`, seconds, wall clock on the worker): tables (the cache, or a solve),
start (the corner built and its equilibrium solved; with the FMU: instantiation and
initialization, up to the first step), simulate (the steps), metrics, total.
"""

import contextlib
import functools
import io
import math
import os
import socket
import time
import types
from pathlib import Path

import numpy as np

from . import metrics as metric_mod
from .tables import tables_for

STATUSES = ("ok", "refused", "infeasible", "error")


@functools.lru_cache(maxsize=4)
def _base(model_path):
    """(model, FMU parameter variables, index) of a model file, once per process."""
    from suspension.model import load_model
    from suspension_fmu import interface

    model = load_model(model_path)
    spec = interface.parameters(model)
    return model, spec, {v.name: i for i, v in enumerate(spec)}


def ride_height(model_path, cache=None):
    """The start of the FMU's chassis.pos.z: the height at which the model file's corner rests
    at design travel (suspension_fmu.build records Corner(model).ride_height). The FMU keeps it
    when parameters change, so the study does too: a softer spring sinks the corner."""
    key = (model_path, cache)
    if key not in _RIDE:
        from suspension.corner import Corner

        base = _base(model_path)[0]
        _RIDE[key] = Corner(base, tables=tables_for(base, base, cache)[0], native=False).ride_height
    return _RIDE[key]


_RIDE = {}


@functools.lru_cache(maxsize=4)
def _case(case_path):
    from fmpy.util import read_csv

    return read_csv(case_path)


def parameter_values(base, spec, index, values):
    """The FMU parameter vector with the point's values, each checked against the FMU's limits
    (suspension_fmu.guards.checked: the message fmi2SetReal gives); raises Refused."""
    from suspension_fmu.guards import checked

    vector = [v.start for v in spec]
    for name, value in values.items():
        vector[index[name]] = checked(spec[index[name]], value, "parameter")
    return vector


def model_of(base, index, vector):
    """(model, rebuild) for the FMU parameter vector: SuspensionSlave._model itself, on a
    stand-in that holds what it reads (the core, the base model, the value index)."""
    import suspension
    from suspension_fmu.slave import SuspensionSlave

    slave = types.SimpleNamespace(core=suspension, base_model=base, index=index,
                                  _springs=SuspensionSlave._springs, _dampers=SuspensionSlave._dampers)
    slave._value = functools.partial(SuspensionSlave._value, slave)
    return SuspensionSlave._model(slave, vector)


def run_point(task, cache=None):
    """The row of one point: `task` from Study.task. Never raises for the point's faults."""
    from suspension.quantities import ModelError
    from suspension_fmu.guards import Refused

    start = time.perf_counter()
    row = {"index": task["index"], "id": task["id"], **task["values"], "status": "ok", "error": ""}
    timing = {"run.tables": 0.0, "run.start": 0.0, "run.simulate": 0.0, "run.metrics": 0.0,
              "run.tables_from": "", "run.worker": f"{socket.gethostname()}:{os.getpid()}"}
    groups = task["metrics"]
    try:
        base, spec, index = _base(task["model"])
        for name in metric_mod.names(base, groups):
            row[name] = math.nan
        vector = parameter_values(base, spec, index, task["values"])
        model, _ = model_of(base, index, vector)
        tables, how, t_tables = tables_for(base, model, cache)
        timing["run.tables"], timing["run.tables_from"] = t_tables, how
        if task["run"] == "fmu":
            column, corner, s0 = _run_fmu(task, model, tables, vector, spec, groups, timing, cache)
        else:
            column, corner, s0 = _run_core(task, model, tables, vector, index, groups, timing, cache)
        t = time.perf_counter()
        row.update(metric_mod.from_run(model, groups, column, corner, s0))
        timing["run.metrics"] = time.perf_counter() - t
    except Refused as exc:
        row["status"], row["error"] = "refused", str(exc)
    except (ModelError, ValueError) as exc:  # InputError, TravelError, AssemblyError are ValueErrors
        row["status"], row["error"] = "infeasible", " ".join(str(exc).split())
    except Exception as exc:  # noqa: BLE001 - a row, never a crashed study
        row["status"], row["error"] = "error", f"{type(exc).__name__}: {' '.join(str(exc).split())}"
    timing["run.total"] = time.perf_counter() - start
    row.update(timing)
    return row


def _corner(model, tables, vector, index, native=False):
    """The core corner of the point. Stepped in Python (the reference) unless the study asks for
    the compiled step (`native = true`), which is then required: a worker without it gives a
    row with the reason, never results of the other stepper mixed into the table (the two agree
    to 1e-12 of each output's peak, tests/test_kernel.py, not to the last bit)."""
    from suspension.corner import Corner

    return Corner(model, tables=tables, max_step=vector[index["solver.max_step"]],
                  native="required" if native else False)


def _run_core(task, model, tables, vector, index, groups, timing, cache):
    """The corner driven as fmpy drives the FMU (tests/test_cases.py core_run), from the FMU's
    start values: chassis.pos.z at the model file's ride height, every other input 0."""
    from fmpy.simulation import Input
    from suspension_fmu.interface import INPUTS

    t = time.perf_counter()
    case = _case(task["case"])
    names = list(case.dtype.names[1:])
    table = np.stack([np.asarray(case[n], dtype=float) for n in names])
    keys = [INPUTS[n] for n in names]
    corner = _corner(model, tables, vector, index, task.get("native", False))
    corner.set_inputs({"pos_z": ride_height(task["model"], cache)})

    def apply(time_, after_event):
        values, _ = Input.interpolate(time=time_, t=case["time"], table=table, after_event=after_event)
        corner.set_inputs(dict(zip(keys, values.tolist())))

    apply(0.0, False)
    corner.set_state(t=0.0, travel=0.0, rate=0.0)
    s0 = corner.equilibrium()
    corner.set_state(travel=s0)
    wanted = metric_mod.outputs_needed(model, groups)
    positions = [corner.output_names.index(n) for n in wanted]
    out = [[corner.output_values()[k] for k in positions]]
    timing["run.start"] = time.perf_counter() - t
    t = time.perf_counter()
    stop, interval = task["stop_time"], task["output_interval"]
    now, n = 0.0, 0
    while not (now > stop or math.isclose(now, stop)):
        t_next = (n + 1) * interval
        if t_next > stop and not math.isclose(t_next, stop):
            t_next = stop
        apply(now, True)
        corner.advance(corner.t + (t_next - now))
        now, n = t_next, n + 1
        values = corner.output_values()
        out.append([values[k] for k in positions])
    timing["run.simulate"] = time.perf_counter() - t
    data = np.array(out)
    return (lambda name: data[:, wanted.index(name)]), corner, s0


@functools.lru_cache(maxsize=4)
def _unzipped(fmu):
    """The FMU extracted once per process (fmpy would extract it for every run), removed when
    the process ends."""
    import atexit
    import shutil
    import tempfile
    from fmpy import extract

    folder = tempfile.mkdtemp(prefix="study_fmu_")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return extract(fmu, folder)


def _run_fmu(task, model, tables, vector, spec, groups, timing, cache):
    """fmpy.simulate_fmu with the point's parameters as start values. Start-up is the time to
    the first communication point's callback (instantiation, initialization: the FMU's own
    re-solve of moved hardpoints' tables included, one step), simulation the rest."""
    from fmpy import simulate_fmu
    from suspension_fmu.cli import failure

    index = {v.name: i for i, v in enumerate(spec)}
    t0 = time.perf_counter()
    folder = _unzipped(task["fmu"])
    changed = {v.name: vector[i] for i, v in enumerate(spec) if vector[i] != v.start}
    wanted = metric_mod.outputs_needed(model, groups)
    first = []
    printed = io.StringIO()
    reached = [0.0]

    def step_finished(time_, recorder):
        if not first:
            first.append(time.perf_counter())
        reached[0] = time_
        return True

    try:
        with contextlib.redirect_stdout(printed):
            result = simulate_fmu(folder, input=_case(task["case"]), stop_time=task["stop_time"],
                                  output_interval=task["output_interval"], output=wanted,
                                  start_values=changed, step_finished=step_finished)
    except Exception as exc:  # noqa: BLE001 - fmpy raises FMICallException for a refused call
        raise ValueError(failure(f"fmpy on {Path(task['fmu']).name}", exc, reached[0], printed.getvalue())) from None
    end = time.perf_counter()
    t_first = first[0] if first else end
    timing["run.start"], timing["run.simulate"] = t_first - t0, end - t_first
    corner = _corner(model, tables, vector, index)
    case = _case(task["case"])
    start = {"pos_z": ride_height(task["model"], cache)}
    if "road.z" in case.dtype.names:
        start["road_z"] = float(case["road.z"][0])
    corner.set_inputs(start)
    s0 = corner.equilibrium()
    return (lambda name: np.asarray(result[name], float)), corner, s0
