"""Assemble one FMU from a model file: vendored code, data, tables, metadata, native shim.

Steps: solve the kinematic tables; copy the core and the adapter under names unique to this
build (so FMUs of different models or versions never share a Python module in one process);
generate the slave script; copy pythonfmu's binaries; write the model description from the
variable list; put the native shim in front of the linux64 binary; zip reproducibly.

pythonfmu is a build dependency for its binaries only. Its builder (FmuBuilder) is not used: it
needs a subclass of pythonfmu's Fmi2Slave and imports the slave script into the building
process. This build never imports the script, and the FMU's slave derives from its own
`fmi2slave.Fmi2Slave`, so at run time the FMU needs Python and numpy, not pythonfmu.

The FMU's files (what pythonfmu's builder would write, less its vendored copy of pythonfmu,
plus the shim's):

    modelDescription.xml                      model_description.describe
    binaries/linux64/<id>.so                  the native shim (native.install_shim)
    binaries/linux64/<id>_pythonfmu.so        pythonfmu's linux64 binary, renamed
    binaries/win64/<id>.dll                   pythonfmu's win64 binary
    resources/slavemodule.txt                 the script's module name (read by the binary)
    resources/<id>_<tag>.py                   the generated slave script (SCRIPT)
    resources/suspension_<tag>/               the dynamics core, with its compiled step
                                              (_corner_step.so, linux64; suspension/kernel.py)
    resources/suspension_fmu_<tag>/           the adapter (ADAPTER_FILES), with native/corner_fmu.h:
                                              the layout of the corner it hands to the shim
    resources/model.json, model.toml          the model file: parsed (read at run time), as written
    resources/variant.json, tables.npz        mirroring, the kinematic tables
    resources/requirements.txt                RUN_TIME_REQUIREMENTS
    resources/python_env.txt, fmu_interface.txt   for the shim (native.install_shim)
"""

import hashlib
import importlib.metadata
import json
import shutil
import tempfile
from pathlib import Path

import suspension
from suspension import kernel
from suspension.corner import INPUTS, Corner
from suspension.mechanism import Mechanism, check_mechanism
from suspension.model import load_model, mirror, model_to_json
from suspension.tables import Nodes, Tables

from . import hot, interface, model_description, native, packaging
from .fmi2slave import LOG_CATEGORIES

ADAPTER_FILES = ("__init__.py", "fmi2slave.py", "guards.py", "slave.py", "interface.py", "variables.py",
                 "hot.py")
DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 1.0, "stepSize": 1e-3, "tolerance": 1e-6}
CAPABILITIES = {
    "canHandleVariableCommunicationStepSize": True,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
    "canInterpolateInputs": False,
    "needsExecutionTool": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canNotUseMemoryManagementFunctions": True,  # pythonfmu's binary allocates on its own
}
CORE_DIR = Path(suspension.__file__).parent
ADAPTER_DIR = Path(__file__).parent

#: pythonfmu's binaries an FMU carries: (platform folder, file extension). pythonfmu ships them
#: in its package as resources/binaries/<platform>/<one library>; its builder copies each to
#: binaries/<platform>/<modelIdentifier><extension>.
PYTHONFMU_BINARIES = (("linux64", ".so"), ("win64", ".dll"))


def pythonfmu_version():
    """The installed pythonfmu's version (without importing it)."""
    return importlib.metadata.version("pythonfmu")


def pythonfmu_binaries():
    """[(platform, path)] of the installed pythonfmu's binaries, one per PYTHONFMU_BINARIES entry.

    Raises RuntimeError if pythonfmu is not installed or lacks one of them.
    """
    # The installed distribution's files, not whatever `pythonfmu` imports as: in a process that
    # has run a pythonfmu-built FMU, that FMU's vendored copy (without binaries) is on sys.path.
    try:
        distribution = importlib.metadata.distribution("pythonfmu")
    except importlib.metadata.PackageNotFoundError:
        raise RuntimeError("pythonfmu is not installed: the build takes the FMU's binaries from it "
                           "(pip install pythonfmu)") from None
    root = Path(distribution.locate_file("pythonfmu")) / "resources" / "binaries"
    found = []
    for platform, extension in PYTHONFMU_BINARIES:
        files = sorted((root / platform).glob(f"*{extension}"))
        if len(files) != 1:
            raise RuntimeError(f"pythonfmu {pythonfmu_version()}: expected one {extension} binary in "
                               f"{root / platform}, found {[f.name for f in files]}")
        found.append((platform, files[0]))
    return found


def sources_digest(model_path, variant=b""):
    """Hash of everything that makes the FMU: model file, variant, core and adapter code,
    pythonfmu's version and binaries."""
    h = hashlib.sha256()
    parts = [Path(model_path).read_bytes(), variant]  # the variant names what the build leaves out
    parts += [p.read_bytes() for p in sorted(CORE_DIR.glob("*.py"))]
    parts += [p.read_bytes() for p in sorted((CORE_DIR / "native").glob("*"))]
    parts += [(ADAPTER_DIR / f).read_bytes() for f in ADAPTER_FILES]
    parts += [p.read_bytes() for p in sorted((ADAPTER_DIR / "native").glob("*"))]
    parts.append(pythonfmu_version().encode())
    parts += [path.read_bytes() for _, path in pythonfmu_binaries()]
    for part in parts:
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    return h.hexdigest()


SCRIPT = '''"""Slave of FMU {name} (build {tag}), generated by build_fmu.py: do not edit."""

import {core} as core
from {core} import corner, forces, frames, mechanism, model, tables  # noqa: F401 (submodules used via core)
from {adapter}.slave import SuspensionSlave


class {name}(SuspensionSlave):
    """{description}"""

    core = core
'''


def build_fmu(model_path, dist, progress=print, mirrored=False, nodes=None, compiled_step=True,
              runtime="python"):
    """Build `dist/<model name>.fmu` from a model file and return its path.

    `runtime="native"` builds the Python-free variant instead, `dist/native/<name>.fmu`
    (suspension_fmu.native_fmu: hardpoints and masses fixed, no Python where it runs).

    `mirrored` builds the right-hand corner of a left-hand model file as `<name>_right.fmu`
    (the FMU carries the left data and a variant.json that tells the slave to mirror it).
    The slave script is written, never imported: building in a process that runs FMUs is safe.
    `nodes`: the model's kinematic tables (tables.Nodes) if already solved, e.g. cached by the
    vehicle build; solved here otherwise. `compiled_step=False` leaves the compiled step out:
    the FMU steps in Python (the benchmarks' baseline, and what a win64 host gets).
    """
    if runtime == "native":
        from . import native_fmu
        return native_fmu.build(model_path, dist, progress=progress, mirrored=mirrored, nodes=nodes)
    if runtime != "python":
        raise ValueError(f"runtime {runtime!r}: 'python' (the default) or 'native'")
    model_path = Path(model_path)
    model = load_model(model_path)
    variant = {}
    if mirrored:
        model = mirror(model, name=f"{model.name}_right")
        check_mechanism(model)
        variant = {"mirror": True, "name": model.name}
    mech = Mechanism(model)
    if nodes is None:
        progress(f"{model.name}: solving kinematic tables")
        nodes = Nodes.solve(mech)
    # The corner at rest on a road at world Z = 0: the start of chassis.pos.z, and the static
    # deflection that bounds the road's reach before an instance has built its corner.
    corner = Corner(model, tables=Tables(mech, nodes))
    variant["ride_height"] = corner.ride_height
    variant["static_deflection"] = corner.static_tyre_load / corner.k_t
    if not compiled_step:
        variant["compiled_step"] = False
    variant_text = json.dumps(variant, sort_keys=True)
    digest = sources_digest(model_path, variant_text.encode())
    tag = digest[:10]
    core_name, adapter_name = f"suspension_{tag}", f"suspension_fmu_{tag}"
    identifier = model.name  # the co-simulation modelIdentifier: names the binaries
    version = pythonfmu_version()
    dist = Path(dist)
    dist.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="suspension_build_") as tmp:
        fmu = Path(tmp) / "fmu"
        resources = fmu / "resources"
        resources.mkdir(parents=True)
        nodes.save(resources / "tables.npz", compressed=False)  # the FMU's zip compresses it
        shutil.copy(model_path, resources / "model.toml")  # for people: the data as written
        # for the FMU: the parsed file, read at run time without a TOML reader (Python < 3.11)
        (resources / "model.json").write_text(model_to_json(model_path, source_file=model_path.name))
        (resources / "variant.json").write_text(variant_text + "\n")
        _copy_package(CORE_DIR, resources / core_name, [p.name for p in CORE_DIR.glob("*.py")])
        _copy_compiled_step(resources / core_name, progress, model.name, compiled_step)
        _copy_package(ADAPTER_DIR, resources / adapter_name, ADAPTER_FILES)
        (resources / adapter_name / "native").mkdir()  # hot.py reads the hand-over's layout there
        shutil.copy(hot.HEADER, resources / adapter_name / "native" / hot.HEADER.name)
        (resources / "requirements.txt").write_text(_requirements())
        script = f"{identifier}_{tag}"
        (resources / f"{script}.py").write_text(SCRIPT.format(
            name=model.name, tag=tag, core=core_name, adapter=adapter_name,
            description=model.description.replace('"""', "'''")))
        # pythonfmu's binary imports this module (no line end: pythonfmu's builder writes none)
        (resources / "slavemodule.txt").write_text(script)
        progress(f"{model.name}: binaries of pythonfmu {version}")
        for platform, binary in pythonfmu_binaries():
            (fmu / "binaries" / platform).mkdir(parents=True)
            shutil.copyfile(binary, fmu / "binaries" / platform / f"{identifier}{binary.suffix}")
        variables = interface.variables(model, INPUTS, variant["ride_height"])
        guid = model_description.guid_for(digest.encode())
        xml = model_description.describe(
            variables, model_name=model.name, model_identifier=identifier,
            description=model.description, guid=guid, default_experiment=DEFAULT_EXPERIMENT,
            generation_tool=f"suspension-fmu build_fmu.py (pythonfmu {version})",
            version=importlib.metadata.version("suspension-fmu"), capabilities=CAPABILITIES,
            log_categories=LOG_CATEGORIES)
        (fmu / packaging.MODEL_DESCRIPTION).write_bytes(xml)
        progress(f"{model.name}: compiling the native shim")
        native.install_shim(fmu, identifier, guid=guid, real_variables=len(variables))
        target = dist / f"{model.name}.fmu"
        packaging.write_reproducible_zip(fmu, target)
    progress(f"{model.name}: wrote {target}")
    return target


def _copy_compiled_step(core_dir, progress, name, compiled=True):
    """The core's compiled step (suspension/kernel.py), compiled for linux64 beside the core's
    kernel.py (unless `compiled` is False: the FMU then steps in Python), and its sources."""
    (core_dir / "native").mkdir()
    shutil.copy(kernel.HEADER, core_dir / "native" / kernel.HEADER.name)  # kernel.py reads it
    shutil.copy(kernel.SOURCE, core_dir / "native" / kernel.SOURCE.name)  # for people: the code it runs
    if compiled:
        progress(f"{name}: compiling the corner's step")
        kernel.compile_library(core_dir / kernel.LIBRARY_NAME)


def _copy_package(src, dest, files):
    dest.mkdir()
    for name in files:
        shutil.copy(src / name, dest / name)


# What the FMU needs where it runs (Python 3.9 or later): a range, not the build's pin. The
# lower numpy bound is the one tests/test_portable_core.py checks on the oldest Python. No
# pythonfmu: the FMU's slave implements the Python side of pythonfmu's binary itself
# (fmi2slave.py), and the binary is in the FMU.
RUN_TIME_REQUIREMENTS = ("numpy>=1.21,<3",)


def _requirements():
    return "\n".join(RUN_TIME_REQUIREMENTS) + "\n"
