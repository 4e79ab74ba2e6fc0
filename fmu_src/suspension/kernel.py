"""The compiled step of a corner: the blocks its C code reads, and the call that runs it.

`native/corner_step.c` integrates one communication step as `Corner.advance` does, without
Python and without the GIL (ctypes releases it for the call). `native/corner_layout.h` is the
one description of the data: this module reads its enums, so a slot has one definition.

- `tables_block(corner)`: the read-only tables of a model (one array, shared by instances);
- `laws_block(corner)`: tyre, spring and damper laws (per instance, rewritten on a tunable
  parameter change);
- `Kernel`: a corner's state block and `advance`.

The library is found, in this order: `SUSPENSION_KERNEL` (a path), `_corner_step.so` beside
this file (an FMU ships it there, compiled at build), or compiled on first use into a cache
folder when a C compiler is present. Without any, `load()` returns None and the corner steps
in Python, which stays the reference (tests/test_kernel.py compares the two).
"""

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

NATIVE = Path(__file__).with_name("native")
HEADER = NATIVE / "corner_layout.h"
SOURCE = NATIVE / "corner_step.c"
LIBRARY_NAME = "_corner_step.so"
# As the shim's (suspension_fmu/native.py): the same source and compiler give the same bytes.
CFLAGS = ("-std=c11", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-fno-math-errno", "-s",
          "-Wl,--build-id=sha1", "-Wl,--hash-style=gnu")


def read_enums(text):
    """{enum name: {slot: value}} of a C header whose enums count up from 0 (comments ignored)."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    enums = {}
    for name, body in re.findall(r"enum\s+(\w+)\s*\{(.*?)\}", text, flags=re.S):
        slots = {}
        value = 0
        for item in (part.strip() for part in body.split(",")):
            if not item:
                continue
            if "=" in item:
                item, expr = (p.strip() for p in item.split("="))
                value = int(expr)
            slots[item] = value
            value += 1
        enums[name] = slots
    return enums


def read_defines(text):
    return {k: float(v) for k, v in re.findall(r"#define\s+(\w+)\s+([-+0-9.eE]+)", text)}


_HEADER_TEXT = HEADER.read_text()
LAYOUT = read_enums(_HEADER_TEXT)
DEFINES = read_defines(_HEADER_TEXT)
T, L = LAYOUT["corner_tables"], LAYOUT["corner_laws"]
SP, DP, CV = LAYOUT["spring_record"], LAYOUT["damper_record"], LAYOUT["curve_record"]
S, W, STATUS = LAYOUT["corner_state"], LAYOUT["corner_work"], LAYOUT["corner_status"]


LAYOUT_TERMS, RACK_TERMS = 28, 7  # corner_step.c's BASE_TERMS, RACK_TERMS


_S, _SD, _INPUTS = S["S_S"], S["S_SD"], slice(S["S_ROAD_Z"], S["S_SIZE"])


# -- the blocks ---------------------------------------------------------------------------------

def tables_block(corner):
    """The read-only tables of `corner`'s model as one float64 array (corner_tables)."""
    tables = corner.tables
    spline = tables.scalar_spline
    coef = np.ascontiguousarray(spline.c, dtype=float)  # (4, intervals, rack nodes, scalars)
    weights = spline.weights
    header = np.zeros(T["T_HEADER"])
    pieces = [header]
    offset = len(header)

    def put(array):
        nonlocal offset
        array = np.ascontiguousarray(array, dtype=float).ravel()
        pieces.append(array)
        start, offset = offset, offset + len(array)
        return start

    values = {
        "T_MAGIC": DEFINES["CORNER_TABLES_MAGIC"], "T_VERSION": DEFINES["CORNER_LAYOUT_VERSION"],
        "T_NA": corner.na, "T_NE": corner.ne, "T_NS": corner.ns, "T_ND": len(corner.dampers),
        "T_NSC": coef.shape[3], "T_NI": coef.shape[1], "T_NU": coef.shape[2],
        "T_STEERED": float(corner.steered), "T_S0": spline.s0, "T_H": spline.h,
        "T_S_MIN": corner.s_min, "T_S_MAX": corner.s_max, "T_U_MIN": corner.u_min,
        "T_U_MAX": corner.u_max, "T_Z_WC0": corner.z_wc0,
        "T_SPIN_SIGN": corner.spin_sign,
        "T_OFF_COEF": put(coef), "T_OFF_RACK": put(weights.nodes), "T_OFF_LAM": put(weights.lam),
        "T_NR": len(tables.row_names), "T_OFF_ROWS_Y": put(tables.rows.y),
        "T_OFF_ROWS_D": put(tables.rows.d), "T_OUTBOARD": corner.outboard,
        "T_NO": len(corner.output_names),
    }
    first = 1 + LAYOUT_TERMS + (RACK_TERMS if corner.steered else 0)
    if corner._element_terms != list(range(first, first + corner.ne)):
        raise RuntimeError("the load basis has its element forces elsewhere than corner_step.c expects")
    block = np.concatenate(pieces)
    for name, value in values.items():
        block[T[name]] = value
    block[T["T_SIZE"]] = len(block)
    # The Python tables read the reaction rows from the block from now on: one copy in memory.
    shape = tables.rows.y.shape
    for name, slot in (("y", "T_OFF_ROWS_Y"), ("d", "T_OFF_ROWS_D")):
        start = int(block[T[slot]])
        setattr(tables.rows, name, block[start:start + int(np.prod(shape))].reshape(shape))
    return block


def _curve(curve):
    n = len(curve.x)
    record = np.zeros(CV["CV_X"] + n + 4 * (n - 1))
    record[CV["CV_N"]], record[CV["CV_Y0"]], record[CV["CV_Y1"]] = n, curve.y0, curve.y1
    record[CV["CV_SLOPE0"]], record[CV["CV_SLOPE1"]] = curve.slope0, curve.slope1
    record[CV["CV_X"]:CV["CV_X"] + n] = curve.x
    record[CV["CV_X"] + n:] = np.array(curve.coef, float).ravel()
    return record


def laws_block(corner):
    """Tyre, spring and damper laws of `corner` (corner_laws), as they are now."""
    ns, nd = len(corner.springs), len(corner.dampers)
    off_springs = L["L_HEADER"]
    off_dampers = off_springs + ns * SP["SP_SIZE"]
    curves = []
    offset = off_dampers + nd * DP["DP_SIZE"]

    def add(curve):
        nonlocal offset
        record = _curve(curve)
        curves.append(record)
        start, offset = offset, offset + len(record)
        return start

    springs = np.zeros((ns, SP["SP_SIZE"]))
    for j, law in enumerate(corner.springs):
        r = springs[j]
        r[SP["SP_FREE_LENGTH"]], r[SP["SP_RATE"]] = law.free_length, law.k
        r[SP["SP_CURVE"]] = -1.0 if law.curve is None else add(law.curve)
        r[SP["SP_SCALE"]] = 1.0  # law.curve is scaled already
        if law.bump is not None:
            r[SP["SP_HAS_BUMP"]], r[SP["SP_BUMP_LENGTH"]], r[SP["SP_BUMP_RATE"]] = 1.0, law.bump.length, law.bump.stiffness
        if law.rebound is not None:
            r[SP["SP_HAS_REBOUND"]], r[SP["SP_REBOUND_LENGTH"]], r[SP["SP_REBOUND_RATE"]] = (
                1.0, law.rebound.length, law.rebound.stiffness)
    dampers = np.zeros((nd, DP["DP_SIZE"]))
    for j, law in enumerate(corner.dampers):
        for side, direction in (("BUMP", law.bump), ("REBOUND", law.rebound)):
            curve = getattr(direction, "coef", None) is not None
            dampers[j, DP[f"DP_{side}_CURVE"]] = add(direction) if curve else -1.0
            dampers[j, DP[f"DP_{side}_RATE"]] = 0.0 if curve else direction.rate
    header = np.zeros(L["L_HEADER"])
    header[L["L_MAGIC"]] = DEFINES["CORNER_LAWS_MAGIC"]
    header[L["L_K_TYRE"]], header[L["L_C_TYRE"]] = corner.k_t, corner.c_t
    header[L["L_RADIUS"]], header[L["L_EXTERNAL_TYRE"]] = corner.radius, float(corner.external_tyre)
    header[L["L_GRAVITY"]] = corner.g
    header[L["L_NS"]], header[L["L_ND"]] = ns, nd
    header[L["L_OFF_SPRINGS"]], header[L["L_OFF_DAMPERS"]] = off_springs, off_dampers
    block = np.concatenate([header, springs.ravel(), dampers.ravel()] + curves)
    block[L["L_SIZE"]] = len(block)
    return block


# -- the library --------------------------------------------------------------------------------

def _cache_dir():
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "suspension-fmu"


def source_hash():
    digest = hashlib.sha256()
    for path in (HEADER, SOURCE):
        digest.update(path.read_bytes())
    digest.update(" ".join(CFLAGS).encode())
    return digest.hexdigest()[:16]


def compile_library(output, flags=()):
    """Compile corner_step.c into the shared library `output` (raises RuntimeError); `flags`
    are added to CFLAGS (a test builds the baseline-only variant with -DCORNER_NO_ISA_CLONES)."""
    compiler = shutil.which(os.environ.get("CC", "cc"))
    if compiler is None:
        raise RuntimeError("no C compiler (cc, or $CC) to build the corner's compiled step")
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="corner_step_") as tmp:
        for path in (HEADER, SOURCE):
            shutil.copyfile(path, Path(tmp, path.name))
        command = [compiler, *CFLAGS, *flags, f"-ffile-prefix-map={tmp}=.", "-o", "lib.so", SOURCE.name,
                   "-lm"]
        result = subprocess.run(command, cwd=tmp, capture_output=True, text=True,
                                env=dict(os.environ, LC_ALL="C", SOURCE_DATE_EPOCH="0"))
        if result.returncode != 0:
            raise RuntimeError(f"compiling {SOURCE.name} failed ({' '.join(command)}):\n{result.stderr}")
        partial = output.with_name(output.name + f".{os.getpid()}.tmp")
        shutil.copyfile(Path(tmp, "lib.so"), partial)
        os.replace(partial, output)  # atomic: parallel workers never load half a file
    return output


_library = None


def library_path():
    """Where the library is, compiling it into the cache if needed; None if it cannot be had."""
    named = os.environ.get("SUSPENSION_KERNEL")
    if named:
        return Path(named)
    beside = Path(__file__).with_name(LIBRARY_NAME)
    if beside.is_file():
        return beside if sys.platform == "linux" else None
    if not SOURCE.is_file() or sys.platform != "linux" or Path(__file__).parent.name != "suspension":
        return None  # an FMU's copy of the core (suspension_<tag>) never compiles where it runs
    cached = _cache_dir() / f"corner_step-{source_hash()}.so"
    if not cached.is_file():
        try:
            compile_library(cached)
        except (RuntimeError, OSError):
            return None
    return cached


load_error = None  # why the library could not be loaded, if it could not


def load():
    """The ctypes library, or None when there is none for this platform, or it does not load
    here (an FMU built on a newer system than its host: `load_error` says why); Python steps
    then."""
    global _library, load_error
    if _library is None:
        path = library_path()
        if path is None:
            _library = False
        else:
            try:
                _library = open_library(path)
            except OSError as exc:
                load_error = f"{path}: {exc}"
                _library = False
                return None
    return _library or None


def open_library(path):
    """The library at `path` through ctypes, its three entry points typed (raises OSError)."""
    lib = ctypes.CDLL(str(path))
    pointer = ctypes.POINTER(ctypes.c_double)
    lib.corner_advance.argtypes = [pointer, pointer, pointer, pointer, ctypes.c_double,
                                   ctypes.c_int, pointer]
    lib.corner_advance.restype = ctypes.c_int
    lib.corner_outputs.argtypes = [pointer, pointer, pointer, pointer, pointer, pointer]
    lib.corner_outputs.restype = ctypes.c_int
    lib.corner_check_layout.argtypes = [pointer, pointer, pointer]
    lib.corner_check_layout.restype = ctypes.c_int
    return lib


def _pointer(array):
    return array.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class Kernel:
    """The compiled step of one corner: its blocks and the call.

    `tables` may be shared between corners of one model (`tables_block` once). The state block
    is this kernel's; `Corner` copies its state in and out around a step.
    """

    BEYOND_TRAVEL = STATUS["CORNER_BEYOND_TRAVEL"]
    DIVERGED = STATUS["CORNER_DIVERGED"]
    BEYOND_RACK = STATUS["CORNER_BEYOND_RACK"]

    def __init__(self, corner, library, tables=None):
        self.lib = library
        self.tables = tables_block(corner) if tables is None else tables
        self.laws = laws_block(corner)
        self.state = np.zeros(S["S_SIZE"])
        nsc, nr, nb = (int(self.tables[T[k]]) for k in ("T_NSC", "T_NR", "T_NA"))
        self.work = np.zeros(W["W_BLOCK"] + 4 * nsc + 4 * nr * (nb + 1))
        self.out = np.zeros(int(self.tables[T["T_NO"]]))
        self.err = np.zeros(4)
        self._args = (_pointer(self.tables), _pointer(self.laws), _pointer(self.state),
                      _pointer(self.work))
        self._err = _pointer(self.err)
        self._out = _pointer(self.out)
        code = library.corner_check_layout(self._args[0], self._args[1], self._err)
        if code:
            raise RuntimeError(f"the corner's compiled step refuses its data (check {self.err[0]:g}, "
                               f"status {code}): {HEADER.name} and kernel.py disagree")

    def update_laws(self, corner):
        """Rewrite the laws block after a tunable parameter change (same size: same laws)."""
        laws = laws_block(corner)
        if len(laws) != len(self.laws):
            self.laws = laws
            self._args = (self._args[0], _pointer(self.laws), *self._args[2:])
        else:
            self.laws[:] = laws

    def _put(self, s, sd, inputs):
        st = self.state
        st[_S], st[_SD] = s, sd
        st[_INPUTS] = inputs

    def advance(self, s, sd, inputs, step, internal_steps):
        """(status, s, sd, new inputs or None): one step from (s, sd) with `inputs` (the values
        of suspension.corner.INPUTS, a list in that order). Status 0 or a corner_status with
        `err` set."""
        self._put(s, sd, inputs)
        code = self.lib.corner_advance(*self._args, step, internal_steps, self._err)
        if code:
            return code, s, sd, None
        values = self.state.tolist()
        return code, values[_S], values[_SD], values[_INPUTS]

    def outputs(self, s, sd, inputs):
        """(status, the outputs in Corner.output_names order as a list, or None)."""
        self._put(s, sd, inputs)
        code = self.lib.corner_outputs(*self._args, self._out, self._err)
        return code, (None if code else self.out.tolist())
