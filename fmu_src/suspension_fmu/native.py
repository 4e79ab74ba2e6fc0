"""Put the project's native shim into an unzipped pythonfmu FMU (Linux x86_64).

pythonfmu's ``binaries/linux64/<modelIdentifier>.so`` only works inside a Python process: it
leaves the Python C-API undefined, sees no virtual environment, aborts the process at exit and
never returns fmi2Error for a Python error, and it crashes the process on a second Python exception
or a bad argument. :func:`install_shim` compiles the small C library in ``native/`` (fmi2_shim.c:
loading; fmi2_calls.c: the FMI state table and argument checks) and puts it in front of that binary:

``binaries/linux64/<id>.so``
    the shim: exports the FMI 2.0 co-simulation API, checks every call and forwards it;
``binaries/linux64/<id>_pythonfmu.so``
    pythonfmu's binary, renamed, unchanged;
``resources/python_env.txt``
    pythonfmu's binary, and the interpreter that built the FMU: one of the Pythons the shim
    tries in a host that is not Python (see :func:`python_environment` and below);
``resources/fmu_interface.txt``
    what the shim checks calls against: the GUID (fmi2Instantiate, serialized states) and the
    number of Real variables (value references), see :func:`fmu_interface`.

``binaries/win64`` is left untouched.

Which Python runs the FMU (the shim, ``native/fmi2_shim.c``, says the same in more detail):

- In a Python host (fmpy, libcosimpy, ...) the host's own interpreter, as it is.
- In any other host the shim tries, in this order, and takes the first that works:
  1. the Python executable named by the environment variable ``SUSPENSION_FMU_PYTHON``;
  2. the interpreter that built the FMU (``executable`` below), if it still exists: a
     convenience, never a requirement;
  3. ``python3`` on ``PATH``.

  Each is probed in a child process first (``-E``, without the host's PYTHONHOME and
  PYTHONPATH, 10 s at most); it must be Python 3.9 or newer, have a shared libpython and
  import numpy. The chosen one is loaded and initialised with its own ``sys.base_prefix`` as
  home and its own ``sys.path`` (site directories and ``.pth`` files processed); the host's
  PYTHON* variables (PYTHONHOME, PYTHONPATH, ...) are ignored by the embedded interpreter and
  left unchanged for the host. If none works, fmi2Instantiate returns a "broken" instance that
  answers every call with fmi2Error and the list of what was tried and why it was rejected.

The file format of ``python_env.txt`` (UTF-8, one ``key=value`` per line, ``#`` comments).
Format 2 (this version) records only the build interpreter; format 1 also recorded its
libpython, home, ``sys.path`` and site directories, which the shim then used as the only way to
run the FMU outside Python; they are gone (the shim asks the interpreter it runs instead):

=================  ========================================================================
``format``         ``2``
``real_binary``    pythonfmu's binary, relative to the FMU root
``executable``     ``sys.executable`` of the build: the second Python the shim tries
``python_version`` ``platform.python_version()`` of the build (information only)
``libpython``      its shared libpython, empty if it has none (information only)
=================  ========================================================================

``fmu_interface.txt`` has the same syntax:

====================  =====================================================================
``format``            ``1``
``guid``              the FMU's GUID, as in modelDescription.xml (no blanks)
``model_identifier``  the co-simulation model identifier
``real_variables``    N: the value references are 0..N-1, all Real (the FMU has no Integer,
                      Boolean or String variables)
====================  =====================================================================
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from suspension import kernel  # the compiled step, which the shim's hot path steps with

NATIVE_DIR = Path(__file__).with_name("native")
"""Folder of the shim's C sources (shipped as package data)."""

SHIM_SOURCES = ("fmi2_shim.c", "python_hot.c", "corner_fmu.c", "fmi2_common.c", "fmi2_calls.c")
SHIM_HEADERS = ("fmi2_abi.h", "shim.h", "corner_fmu.h")
ENV_FILE_NAME = "python_env.txt"
INTERFACE_FILE_NAME = "fmu_interface.txt"
GUID_MAX = 255  # bytes; the shim's limit (fmi2_shim.c, shim.h)
REAL_BINARY_SUFFIX = "_pythonfmu"

# Fixed flags: the same sources and compiler give the same bytes. The sources are compiled
# from a temporary directory under relative names, without debug information and with that
# directory mapped away (-ffile-prefix-map), so no temporary path ends up in the binary; -s
# drops the static symbol table; the build id is a hash of the contents.
CFLAGS = ("-std=c11", "-O2", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra", "-fno-math-errno",
          "-DCORNER_API=")
LDFLAGS = ("-shared", "-s", "-Wl,-Bsymbolic", "-Wl,--hash-style=gnu", "-Wl,--build-id=sha1")
LIBS = ("-lm", "-Wl,--no-as-needed", "-l:libdl.so.2", "-l:libpthread.so.0")  # shim.h pins glibc 2.2.5 symbol versions


def find_compiler() -> str:
    """Return the path of the C compiler: ``$CC`` if set, else ``cc``.

    Raises:
        RuntimeError: if the compiler is not found.
    """
    name = os.environ.get("CC", "cc")
    path = shutil.which(name)
    if path is None:
        raise RuntimeError(
            f"C compiler '{name}' not found: install one (e.g. 'apt-get install gcc') or set CC"
        )
    return path


def find_libpython() -> Path:
    """Return the shared libpython of the running interpreter.

    Raises:
        RuntimeError: if the interpreter was built without a shared libpython.
    """
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    names = [
        sysconfig.get_config_var("INSTSONAME"),
        sysconfig.get_config_var("LDLIBRARY"),
    ]
    names = [n for n in names if n and ".so" in n]  # not a static libpython*.a
    candidates = [Path(libdir, n) for n in names] + [Path(sys.base_prefix, "lib", n) for n in names]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    raise RuntimeError(
        f"no shared libpython for {sys.executable} (Python {platform.python_version()}, "
        f"Py_ENABLE_SHARED={sysconfig.get_config_var('Py_ENABLE_SHARED')}, looked for "
        f"{', '.join(str(c) for c in candidates) or 'nothing'}): the FMU cannot run outside a "
        "Python process without it; use a Python built with --enable-shared (pyenv: "
        "PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install <version>)"
    )


def python_environment(model_identifier: str) -> str:
    """Return the text of ``resources/python_env.txt`` for the running interpreter.

    Args:
        model_identifier: the FMU's co-simulation model identifier.
    """
    try:
        libpython = str(find_libpython())
    except RuntimeError:
        libpython = ""  # the build interpreter cannot be embedded; the shim will say so
    lines = [
        "# Written by suspension_fmu.native.install_shim: pythonfmu's binary and the Python",
        "# that built the FMU (the second Python the native shim in binaries/linux64 tries in",
        "# a host that is not Python; see suspension_fmu/native.py). One key=value per line.",
        "format=2",
        f"real_binary=binaries/linux64/{model_identifier}{REAL_BINARY_SUFFIX}.so",
        f"executable={sys.executable}",
        f"python_version={platform.python_version()}",
        f"libpython={libpython}",
    ]
    for line in lines:
        if "\n" in line or "\r" in line:
            raise RuntimeError(f"a path contains a line break: {line!r}")
    return "\n".join(lines) + "\n"


def fmu_interface(model_identifier: str, guid: str, real_variables: int) -> str:
    """Return the text of ``resources/fmu_interface.txt``.

    Raises:
        ValueError: if the GUID is empty, has a blank or a non-ASCII character, or is longer
            than the shim accepts, or ``real_variables`` is not a count below 2**31.
    """
    if not guid or len(guid) > GUID_MAX or not guid.isascii() or any(
            ch.isspace() or not ch.isprintable() for ch in guid):
        raise ValueError(f"GUID {guid!r}: must be 1 to {GUID_MAX} printable ASCII characters "
                         "without blanks (it is one token of the serialized-state header)")
    if isinstance(real_variables, bool) or not isinstance(real_variables, int) \
            or not 0 <= real_variables < 2**31:
        raise ValueError(f"real_variables = {real_variables!r}: must be an int from 0 to 2**31 - 1 "
                         "(pythonfmu passes value references to Python as a C int)")
    return "\n".join([
        "# Written by suspension_fmu.native.install_shim: what the native shim in binaries/linux64",
        "# checks FMI calls against (one key=value per line).",
        "format=1",
        f"guid={guid}",
        f"model_identifier={model_identifier}",
        f"real_variables={real_variables}",
    ]) + "\n"


def check_model_description(fmu_dir: Path, guid: str, real_variables: int) -> None:
    """Check that modelDescription.xml says what fmu_interface.txt will: its GUID, and Real
    variables with value references exactly 0..real_variables-1 and no others.

    Raises:
        RuntimeError: if it does not (the shim would refuse every instantiation or value).
    """
    path = Path(fmu_dir) / "modelDescription.xml"
    root = ET.parse(path).getroot()
    if root.get("guid") != guid:
        raise RuntimeError(f"{path}: guid {root.get('guid')!r} differs from the GUID given to "
                           f"install_shim, {guid!r}")
    refs, others = [], []
    for var in root.iter("ScalarVariable"):
        if var.find("Real") is None:
            others.append(var.get("name"))
        else:
            refs.append(int(var.get("valueReference")))
    if others:
        raise RuntimeError(f"{path}: variables that are not Real ({', '.join(others[:5])}): the "
                           "shim serves Real variables only")
    if sorted(refs) != list(range(real_variables)):
        raise RuntimeError(f"{path}: the Real value references are not exactly 0.."
                           f"{real_variables - 1} ({len(refs)} variables)")


def compile_shim(output: Path) -> None:
    """Compile the shim's C sources into the shared library ``output``.

    Raises:
        RuntimeError: if no C compiler is found or the compilation fails.
    """
    compiler = find_compiler()
    files = [NATIVE_DIR / name for name in SHIM_SOURCES + SHIM_HEADERS] + [kernel.SOURCE, kernel.HEADER]
    shim = compiled_once((compiler, CFLAGS, LDFLAGS, LIBS), files, lambda: _compile(compiler, files))
    output.write_bytes(shim)
    output.chmod(0o755)


#: compiled binaries by the hash of their compiler, flags and sources
_compiled = {}


def compiled_once(settings, files, compile):
    """The bytes `compile()` returns, called once per process for the same `settings` (compiler,
    flags, libraries) and contents of `files`: with fixed flags the same sources give the same
    bytes, so every FMU a process builds (the shim, a native FMU's binary) shares one compile."""
    key = hashlib.sha256(repr(settings).encode())
    for path in files:
        key.update(path.read_bytes())
    key = key.hexdigest()
    if key not in _compiled:
        _compiled[key] = compile()
    return _compiled[key]


def _compile(compiler, files):
    with tempfile.TemporaryDirectory(prefix="suspension_fmu_shim_") as tmp:
        for path in files:
            shutil.copyfile(path, Path(tmp, path.name))
        command = [compiler, *CFLAGS, f"-ffile-prefix-map={tmp}=.", *LDFLAGS,
                   "-o", "shim.so", *SHIM_SOURCES, kernel.SOURCE.name, *LIBS]
        env = dict(os.environ, LC_ALL="C", SOURCE_DATE_EPOCH="0")
        result = subprocess.run(command, cwd=tmp, env=env, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(
                f"compiling the FMU shim failed ({' '.join(command)}):\n{result.stderr}"
            )
        return Path(tmp, "shim.so").read_bytes()


def install_shim(fmu_dir: Path, model_identifier: str, *, guid: str, real_variables: int) -> None:
    """Put the native shim in front of pythonfmu's linux64 binary of an unzipped FMU.

    ``binaries/linux64/<model_identifier>.so`` (pythonfmu's binary) becomes
    ``<model_identifier>_pythonfmu.so``, the freshly compiled shim takes its name,
    ``resources/python_env.txt`` records the *running* interpreter (one the shim tries), and
    ``resources/fmu_interface.txt`` the GUID and the number of Real variables.
    Running it again on the same folder rebuilds the shim and rewrites the files.

    Args:
        fmu_dir: the unzipped FMU folder (with modelDescription.xml, binaries/, resources/).
        model_identifier: the co-simulation model identifier of the FMU.
        guid: the FMU's GUID (the one in its modelDescription.xml).
        real_variables: the number of variables; their value references are 0..N-1, all Real.

    Raises:
        ValueError: if ``guid`` or ``real_variables`` cannot be written (see :func:`fmu_interface`).
        RuntimeError: if the C compiler is missing, the folder holds no
            linux64 binary for ``model_identifier``, or modelDescription.xml disagrees with
            ``guid`` and ``real_variables``.
    """
    fmu_dir = Path(fmu_dir)
    binaries = fmu_dir / "binaries" / "linux64"
    stock = binaries / f"{model_identifier}.so"
    renamed = binaries / f"{model_identifier}{REAL_BINARY_SUFFIX}.so"
    resources = fmu_dir / "resources"
    if not renamed.is_file() and not stock.is_file():
        raise RuntimeError(f"no linux64 binary {stock} in the FMU folder")
    if not resources.is_dir():
        raise RuntimeError(f"no resources folder in {fmu_dir}")

    interface = fmu_interface(model_identifier, guid, real_variables)
    check_model_description(fmu_dir, guid, real_variables)
    environment = python_environment(model_identifier)
    with tempfile.TemporaryDirectory(prefix="suspension_fmu_shim_out_") as tmp:
        shim = Path(tmp, "shim.so")
        compile_shim(shim)  # fails early if no compiler
        if not renamed.is_file():
            stock.rename(renamed)
        shutil.copyfile(shim, stock)
        stock.chmod(0o755)
    (resources / ENV_FILE_NAME).write_text(environment, encoding="utf-8")
    (resources / INTERFACE_FILE_NAME).write_text(interface, encoding="utf-8")
