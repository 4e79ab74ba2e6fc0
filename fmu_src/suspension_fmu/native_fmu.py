"""The Python-free corner FMU: `build_fmu.py --runtime native`.

Its binary is the corner's compiled step (suspension/native/corner_step.c, the very source the
Python FMU's core steps with), the FMI glue the Python FMU's shim uses (native/fmi2_calls.c,
fmi2_common.c) and the model side in C (native/corner_fmu.c: what slave.py does). It needs no
Python, numpy or pythonfmu where it runs: libc and libm only.

What is fixed at build time: the hardpoints and the body masses (the kinematic tables depend
on them; the Python FMU re-solves the tables when they change). Every other variable of the
Python FMU is here, with the same name, unit, range, start and checks, the tunables (spring,
damper and tyre rates, free lengths, table scales) tunable. Value references differ (the
fixed ones are left out and the rest numbered 0..N-1): masters couple by name.

The FMU's files:

    modelDescription.xml                 model_description.describe, as the Python FMU's
    binaries/linux64/<id>.so             corner_native.c + corner_fmu.c + fmi2_calls.c + fmi2_common.c
                                         + corner_step.c
    binaries/win64/<id>.dll              the same, cross-compiled with mingw-w64 when it is installed
    resources/corner_fmu.bin             the variables, tables and laws (native/corner_fmu.h)
    resources/fmu_interface.txt          GUID and variable count (native.fmu_interface)
    resources/model.toml                 the model file as written, for people
    sources/                             the C sources and headers the binary was built from

Its FMU state serializes to a header line (fmi2_calls.c) and a block of doubles
(corner_fmu.h, corner_saved): not interchangeable with the Python FMU's JSON state, and each
refuses the other's with a message (the GUIDs differ).
"""

import dataclasses
import importlib.metadata
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from suspension import kernel
from suspension.corner import INPUTS, MAX_ADVANCE, MAX_INTERNAL_STEPS, Corner
from suspension.mechanism import Mechanism, check_mechanism
from suspension.model import load_model, mirror
from suspension.tables import Nodes, Tables

from . import hot, interface, model_description, native, packaging
from .build import CAPABILITIES, DEFAULT_EXPERIMENT  # the Python FMU's: the same capabilities
from .fmi2slave import LOG_CATEGORIES

NATIVE_DIR = Path(__file__).with_name("native")
HEADER = NATIVE_DIR / "corner_fmu.h"
SOURCES = (NATIVE_DIR / "corner_native.c", NATIVE_DIR / "corner_fmu.c", NATIVE_DIR / "fmi2_common.c",
           NATIVE_DIR / "fmi2_calls.c", kernel.SOURCE)
HEADERS = (HEADER, NATIVE_DIR / "shim.h", NATIVE_DIR / "fmi2_abi.h", kernel.HEADER)
DATA_FILE = "corner_fmu.bin"
CFLAGS = ("-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-DCORNER_API=",
          "-Wall", "-Wextra", "-fno-math-errno", "-s", "-Wl,-Bsymbolic", "-Wl,--hash-style=gnu",
          "-Wl,--build-id=sha1")
LIBS = ("-lm", "-Wl,--no-as-needed", "-l:libdl.so.2", "-l:libpthread.so.0")  # shim.h: the old symbol versions are there
# win64 with mingw-w64 (Debian's gcc-mingw-w64-x86-64), when it is installed: C99 printf (%zu),
# the C runtime and winpthreads linked in (the DLL needs only KERNEL32 and msvcrt), no time stamp.
WIN64_COMPILER = "x86_64-w64-mingw32-gcc"
WIN64_CFLAGS = ("-std=c11", "-O2", "-shared", "-D__USE_MINGW_ANSI_STDIO=1", "-DCORNER_API=", "-Wall",
                "-Wextra", "-fno-math-errno", "-s", "-static", "-Wl,--no-insert-timestamp")
WIN64_LIBS = ("-lm", "-lpthread")


def fixed_by_build(model):
    """Names of the Python FMU's variables this variant fixes: they need the kinematic solver."""
    names = [f"{body}.mass" for body in model.bodies]
    names += [f"hardpoints.{p}.{c}" for p in model.points for c in "xyz"]
    return names


def variables(model, ride_height):
    """The Python FMU's variables less `fixed_by_build`, in the same order."""
    dropped = set(fixed_by_build(model))
    return [v for v in interface.variables(model, INPUTS, ride_height) if v.name not in dropped]


def _unit_model(model):
    """`model` with every spring table unscaled: the laws block carries the curve at scale 1 and
    the factor in SP_SCALE, so table_scale stays tunable in C."""
    springs = {name: dataclasses.replace(s, table_scale=1.0) if s.table is not None else s
               for name, s in model.springs.items()}
    return model.replace(springs=springs)


def _targets(model, corner, laws):
    """{parameter name: laws slot} of every parameter the laws block takes as it is."""
    SP, DP, L = kernel.SP, kernel.DP, kernel.L
    off_springs, off_dampers = int(laws[L["L_OFF_SPRINGS"]]), int(laws[L["L_OFF_DAMPERS"]])
    out = {"gravity": L["L_GRAVITY"], "tyre.stiffness": L["L_K_TYRE"], "tyre.damping": L["L_C_TYRE"]}
    for j, name in enumerate(model.springs):
        base = off_springs + j * SP["SP_SIZE"]
        out[f"{name}.free_length"] = base + SP["SP_FREE_LENGTH"]
        out[f"{name}.stiffness"] = base + SP["SP_RATE"]
        out[f"{name}.table_scale"] = base + SP["SP_SCALE"]
    for j, name in enumerate(model.dampers):
        base = off_dampers + j * DP["DP_SIZE"]
        out[f"{name}.bump"] = base + DP["DP_BUMP_RATE"]
        out[f"{name}.rebound"] = base + DP["DP_REBOUND_RATE"]
    return out


def data_file(model, tables, variables, ride_height, static_deflection, source_file):
    """The bytes of resources/corner_fmu.bin (native/corner_fmu.h)."""
    unit = Corner(_unit_model(model), tables=tables, native=False)
    tables_block = kernel.tables_block(unit)
    laws = kernel.laws_block(unit)
    for j, spring in enumerate(model.springs.values()):  # the design factor on the unscaled curve
        if spring.table is not None:
            slot = int(laws[kernel.L["L_OFF_SPRINGS"]]) + j * kernel.SP["SP_SIZE"] + kernel.SP["SP_SCALE"]
            laws[slot] = spring.table_scale
    targets = _targets(model, unit, laws)
    text = hot.Text()
    special = hot.special_roles()

    def role_of(var):
        if var.causality == "input":
            return "R_INPUT", kernel.S["S_" + interface.INPUTS[var.name].upper()]
        if var.causality == "output":
            return "R_OUTPUT", unit.output_names.index(var.name)
        if var.name in special:
            return special[var.name], 0
        if var.name not in targets:
            raise RuntimeError(f"{var.name}: a parameter the native FMU does not know how to apply")
        target = targets[var.name]
        if not laws[target] == var.start:
            raise RuntimeError(f"{var.name}: start {var.start!r} but the laws block holds "
                               f"{laws[target]!r}: native_fmu and kernel disagree")
        return "R_LAW", target

    records = hot.records(kernel, variables, role_of, text)
    header = {"F_RIDE_HEIGHT": ride_height, "F_STATIC_DEFLECTION": static_deflection,
              "F_SOURCE_FILE": text.put(source_file), "F_MAX_ADVANCE": MAX_ADVANCE,
              "F_MAX_INTERNAL_STEPS": MAX_INTERNAL_STEPS}
    return hot.blob(kernel, header, records, tables_block, laws, text)


def compile_library(output, platform="linux64"):
    """Compile the native FMU's binary for `platform` (linux64, or win64 with mingw-w64) into
    `output`; RuntimeError if it fails."""
    if platform == "win64":
        compiler, flags, libs = shutil.which(WIN64_COMPILER), WIN64_CFLAGS, WIN64_LIBS
        if compiler is None:
            raise RuntimeError(f"no {WIN64_COMPILER} (apt-get install gcc-mingw-w64-x86-64)")
    else:
        compiler, flags, libs = native.find_compiler(), CFLAGS, LIBS
    # the model is in the data file: every native FMU has the same binary per platform
    binary = native.compiled_once((compiler, flags, libs), SOURCES + HEADERS,
                                  lambda: _compile(compiler, flags, libs))
    Path(output).write_bytes(binary)
    Path(output).chmod(0o755)


def _compile(compiler, flags, libs):
    with tempfile.TemporaryDirectory(prefix="corner_fmu_") as tmp:
        for path in SOURCES + HEADERS:
            shutil.copyfile(path, Path(tmp, path.name))
        command = [compiler, *flags, f"-ffile-prefix-map={tmp}=.", "-o", "fmu.so",
                   *(p.name for p in SOURCES), *libs]
        result = subprocess.run(command, cwd=tmp, capture_output=True, text=True,
                                env=dict(os.environ, LC_ALL="C", SOURCE_DATE_EPOCH="0"))
        if result.returncode != 0:
            raise RuntimeError(f"compiling the native FMU failed ({' '.join(command)}):\n{result.stderr}")
        return Path(tmp, "fmu.so").read_bytes()


def sources_digest(model_path, variant):
    parts = [Path(model_path).read_bytes(), variant] + [p.read_bytes() for p in SOURCES + HEADERS]
    parts += [Path(__file__).read_bytes(), Path(interface.__file__).read_bytes()]
    return model_description.guid_for(*parts)


def build(model_path, dist, progress=print, mirrored=False, nodes=None):
    """Build `dist/native/<name>.fmu`, the Python-free FMU of a model file; return its path."""
    model_path = Path(model_path)
    model = load_model(model_path)
    if mirrored:
        model = mirror(model, name=f"{model.name}_right")
        check_mechanism(model)
    mech = Mechanism(model)
    if nodes is None:
        progress(f"{model.name}: solving kinematic tables")
        nodes = Nodes.solve(mech)
    tables = Tables(mech, nodes)
    corner = Corner(model, tables=tables, native=False)
    ride_height = corner.ride_height
    deflection = corner.static_tyre_load / corner.k_t
    spec = variables(model, ride_height)
    source_file = model_path.name
    blob = data_file(model, tables, spec, ride_height, deflection, source_file)
    guid = sources_digest(model_path, blob)
    identifier = model.name
    dist = Path(dist) / "native"
    dist.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="suspension_native_build_") as tmp:
        fmu = Path(tmp) / "fmu"
        resources = fmu / "resources"
        resources.mkdir(parents=True)
        (resources / DATA_FILE).write_bytes(blob)
        shutil.copy(model_path, resources / "model.toml")
        (resources / native.INTERFACE_FILE_NAME).write_text(
            native.fmu_interface(identifier, guid, len(spec)), encoding="utf-8")
        (fmu / "sources").mkdir()
        for path in SOURCES + HEADERS:
            shutil.copy(path, fmu / "sources" / path.name)
        (fmu / "binaries" / "linux64").mkdir(parents=True)
        progress(f"{model.name}: compiling the native FMU")
        compile_library(fmu / "binaries" / "linux64" / f"{identifier}.so")
        if shutil.which(WIN64_COMPILER):  # cross-compiled: the same sources (README says what is tested)
            (fmu / "binaries" / "win64").mkdir()
            compile_library(fmu / "binaries" / "win64" / f"{identifier}.dll", platform="win64")
        xml = model_description.describe(
            spec, model_name=model.name, model_identifier=identifier,
            description=model.description + " (native runtime: no Python; hardpoints and masses "
            "fixed at build)", guid=guid, default_experiment=DEFAULT_EXPERIMENT,
            generation_tool="suspension-fmu build_fmu.py --runtime native",
            version=importlib.metadata.version("suspension-fmu"), capabilities=CAPABILITIES,
            log_categories=LOG_CATEGORIES)
        (fmu / packaging.MODEL_DESCRIPTION).write_bytes(xml)
        native.check_model_description(fmu, guid, len(spec))
        target = dist / f"{model.name}.fmu"
        packaging.write_reproducible_zip(fmu, target)
    progress(f"{model.name}: wrote {target}")
    return target

