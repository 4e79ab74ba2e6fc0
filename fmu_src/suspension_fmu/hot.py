"""The corner as the compiled model side reads it: the native FMU's data file, and the Python
FMU's hot path.

Both are the layout of `native/corner_fmu.h`: a header, one record per FMU variable, the tables
block, the laws block, then the names. The native FMU ships it as resources/corner_fmu.bin
(`native_fmu.data_file`). The Python FMU hands it over at run time (`image`): once initialized,
its shim (native/python_hot.c) takes the slave's corner as an image whose tables are the
slave's own tables block (its address, not a copy) and an exchange block that holds the
instance's whole state (corner_saved). From then on fmi2DoStep, fmi2SetReal of inputs and
fmi2GetReal run in native/corner_fmu.c without Python and without the GIL; any other call
first hands the state back (`pull`), runs in Python, and the shim asks for a new image.
"""

import math
from pathlib import Path

import numpy as np

HEADER = Path(__file__).with_name("native") / "corner_fmu.h"
# Read at import: a second extraction of the same FMU in one process reuses this module, and
# the folder it was imported from may be gone by then (fmpy's simulate_fmu removes its own).
_TEXT = HEADER.read_text()
_layout = None


def layout(kernel):
    """(enums, defines) of corner_fmu.h, parsed with the core's `kernel` reader (once)."""
    global _layout
    if _layout is None:
        _layout = kernel.read_enums(_TEXT), kernel.read_defines(_TEXT)
    return _layout


class Text:
    """The names block: NUL-terminated UTF-8, addressed by byte offset."""

    def __init__(self):
        self.data = bytearray()

    def put(self, string):
        start = len(self.data)
        self.data.extend(string.encode("utf-8") + b"\0")
        return start


def records(kernel, variables, role_of, text):
    """The variable records ([N, V_SIZE]): `role_of(var)` gives (role name, target)."""
    enums, _ = layout(kernel)
    V, CAUSALITY = enums["variable_record"], enums["corner_causality"]
    VARIABILITY, ROLE = enums["corner_variability"], enums["corner_role"]
    out = np.zeros((len(variables), V["V_SIZE"]))
    for r, var in zip(out, variables):
        role, target = role_of(var)
        r[V["V_CAUSALITY"]] = CAUSALITY["C_" + var.causality.upper()]
        r[V["V_VARIABILITY"]] = VARIABILITY["VY_" + var.variability.upper()]
        r[V["V_ROLE"]], r[V["V_TARGET"]] = ROLE[role], target
        r[V["V_MIN"]] = math.nan if var.min is None else var.min
        r[V["V_MAX"]] = math.nan if var.max is None else var.max
        r[V["V_START"]] = 0.0 if var.start is None else var.start
        r[V["V_NAME"]], r[V["V_UNIT"]] = text.put(var.name), text.put(var.unit or "")
    return out


def blob(kernel, header, records, tables, laws, text):
    """The bytes of the layout. `header`: {F_* name: value} beyond the offsets and sizes;
    `tables` None for an image whose tables are elsewhere (F_TABLES_AT)."""
    enums, defines = layout(kernel)
    F = enums["corner_fmu"]
    head = np.zeros(F["F_HEADER"])
    off_vars = F["F_HEADER"]
    off_tables = off_vars + records.size
    off_laws = off_tables + (0 if tables is None else len(tables))
    values = dict(header, F_MAGIC=defines["CORNER_FMU_MAGIC"], F_VERSION=defines["CORNER_FMU_VERSION"],
                  F_SIZE=off_laws + len(laws), F_NV=len(records), F_OFF_VARS=off_vars,
                  F_OFF_TABLES=0 if tables is None else off_tables, F_OFF_LAWS=off_laws,
                  F_LAWS_SIZE=len(laws), F_TEXT_SIZE=len(text.data))
    for name, value in values.items():
        head[F[name]] = value
    pieces = [head, records.ravel()] + ([] if tables is None else [tables]) + [laws]
    return np.concatenate(pieces).astype("<f8").tobytes() + bytes(text.data)


def special_roles():
    """{parameter name: role} of the parameters the model side reads by role."""
    return {"initial.travel": "R_INITIAL_TRAVEL", "initial.equilibrium": "R_INITIAL_EQUILIBRIUM",
            "solver.max_step": "R_MAX_STEP", "tyre.external": "R_TYRE_EXTERNAL"}


# -- the Python FMU's hand-over ------------------------------------------------------------------

def image(slave):
    """The bytes the shim builds its hot corner from, or None when the slave has no corner yet
    (or it steps in Python only: no compiled step loaded). Writes the exchange block."""
    corner = slave.corner
    if corner is None or corner._kernel is None:
        return None
    kernel = slave.core.kernel  # imported with the corner's compiled step
    enums, _ = layout(kernel)
    S, Z = kernel.S, enums["corner_saved"]
    cache = getattr(slave, "_hot", None)
    if cache is None or cache[0] is not corner:
        text = Text()
        special = special_roles()

        def role_of(var):
            if var.causality == "input":
                return "R_INPUT", S["S_" + slave.input_vrs[slave.index[var.name]].upper()]
            if var.causality == "output":
                return "R_OUTPUT", corner.output_names.index(var.name)
            return special.get(var.name, "R_VALUE"), 0

        recs = records(kernel, slave.spec, role_of, text)
        source = text.put(corner.model.source_file)
        exchange = np.zeros(Z["Z_HEADER"] + S["S_SIZE"] + len(slave.spec))
        cache = slave._hot = (corner, recs, text, source, exchange)
    _, recs, text, source, exchange = cache
    from_core = corner._kernel
    header = {"F_RIDE_HEIGHT": slave.ride_height, "F_STATIC_DEFLECTION": slave.static_deflection,
              "F_SOURCE_FILE": source, "F_MAX_ADVANCE": slave.core.corner.MAX_ADVANCE,
              "F_MAX_INTERNAL_STEPS": slave.core.corner.MAX_INTERNAL_STEPS,
              "F_TABLES_AT": from_core.tables.ctypes.data, "F_EXCHANGE_AT": exchange.ctypes.data}
    _, defines = layout(kernel)
    head = {"Z_MAGIC": defines["CORNER_STATE_MAGIC"], "Z_VERSION": defines["CORNER_STATE_VERSION"],
            "Z_NV": len(slave.spec), "Z_NS": S["S_SIZE"], "Z_START_TIME": slave.start_time,
            "Z_HAS_STOP": float(slave.stop_time is not None),
            "Z_STOP_TIME": 0.0 if slave.stop_time is None else slave.stop_time, "Z_INITIALIZED": 1.0,
            "Z_RIDE_HEIGHT": corner.ride_height, "Z_STATIC_LOAD": corner.static_tyre_load}
    for name, value in head.items():
        exchange[Z[name]] = value
    n = Z["Z_HEADER"]
    exchange[n:n + S["S_SIZE"]] = corner.snapshot()
    exchange[n + S["S_SIZE"]:] = slave.values
    return blob(kernel, header, recs, None, from_core.laws, text)


def pull(slave):
    """Take the state back from the exchange block after compiled steps (the shim calls this
    before any call that runs in Python)."""
    corner, cache = slave.corner, getattr(slave, "_hot", None)
    if corner is None or cache is None or cache[0] is not corner:
        return
    kernel = slave.core.kernel
    enums, _ = layout(kernel)
    n, ns = enums["corner_saved"]["Z_HEADER"], kernel.S["S_SIZE"]
    values = cache[4].tolist()
    corner.restore(tuple(values[n:n + ns]))
    slave.values = values[n + ns:]
    slave.fresh = False
