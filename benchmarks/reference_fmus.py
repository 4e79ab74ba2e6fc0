"""FMI 2.0 co-simulation FMUs of the Modelica Reference FMUs, built here from their sources.

    python benchmarks/reference_fmus.py [--reference-src DIR] [NAME ...]

The C floor of the speed figures (benchmarks/bench_cosim.py, issue 10): what a plain C FMU
costs a master per step. Their code stays out of this repository: give the folder of a copy of
https://github.com/modelica/Reference-FMUs (BSD 2-clause) with `--reference-src DIR` or the
environment variable REFERENCE_FMUS_SRC. Any of these gives one:

    git clone --depth 1 https://github.com/modelica/Reference-FMUs ~/src/Reference-FMUs
    # or, from a git directory that holds it (e.g. a bare mirror), no network:
    mkdir -p ~/src/Reference-FMUs && git --git-dir=PATH/TO/Reference-FMUs.git archive HEAD | tar -x -C ~/src/Reference-FMUs
    # or a release's source archive, unpacked

The build needs gcc only (no cmake, no network). It does what their CMakeLists.txt does for
FMI_VERSION=2 in a Release build: model.c, src/fmi2Functions.c and src/cosimulation.c compiled
into one shared library with -DFMI_VERSION=2 -DDISABLE_PREFIX (the plain fmi2 names of a binary
FMU), -I include -I <model>, -O3 -DNDEBUG -fvisibility=hidden, -static-libgcc; zipped with the
model's FMI2.xml as modelDescription.xml. The FMUs go to
~/.cache/suspension-fmu/reference-fmus/<hash>/<name>.fmu ($XDG_CACHE_HOME if set), the hash
taken over the sources, the flags and the compiler's version, so a second run reuses them.

Linux and macOS with gcc (or a gcc-compatible cc in $CC). Models with an FMI2.xml:
BouncingBall, Dahlquist, Feedthrough, Resource, Stair, VanDerPol (Clocks, Roberts and StateSpace
are FMI 3 only).
"""

import argparse
import hashlib
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile

ENV = "REFERENCE_FMUS_SRC"
DEFAULT = ["VanDerPol", "Feedthrough"]
DEFINES = ["-DFMI_VERSION=2", "-DDISABLE_PREFIX", "-DNDEBUG"]
FLAGS = ["-O3", "-fPIC", "-fvisibility=hidden", "-shared", "-static-libgcc"]
SOURCES = ["src/fmi2Functions.c", "src/cosimulation.c"]
HEADERS = ["include/model.h", "include/cosimulation.h", "include/fmi2Functions.h",
           "include/fmi2FunctionTypes.h", "include/fmi2TypesPlatform.h"]
HOW = (f"give a copy of https://github.com/modelica/Reference-FMUs with --reference-src DIR "
       f"or {ENV}=DIR (see benchmarks/reference_fmus.py's docstring)")


def source_folder(given=None):
    """The Reference-FMUs folder from the argument or the environment, or None if neither is
    set. A folder given but not holding the sources is an error, not a skip."""
    folder = given or os.environ.get(ENV)
    if not folder:
        return None
    folder = pathlib.Path(folder).expanduser().resolve()
    missing = [p for p in SOURCES + HEADERS if not (folder / p).is_file()]
    if missing:
        raise SystemExit(f"error: {folder} is not a Reference-FMUs source folder "
                         f"(no {missing[0]}); {HOW}")
    return folder


def fmi2_platform():
    """The FMI 2 binaries folder name of this machine (linux64, darwin64)."""
    system = {"Linux": "linux", "Darwin": "darwin"}.get(platform.system())
    if system is None or sys.maxsize <= 2**32:
        raise SystemExit(f"error: building the Reference FMUs here is for 64-bit Linux and macOS "
                         f"(this is {platform.system()} {platform.machine()})")
    return system + "64"


def compiler():
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise SystemExit(f"error: no C compiler {cc!r} on PATH (install gcc, or set CC)")
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    return cc, version.splitlines()[0] if version else cc


def model_files(src, name):
    files = [f"{name}/model.c", f"{name}/config.h", f"{name}/FMI2.xml"]
    missing = [f for f in files if not (src / f).is_file()]
    if missing:
        have = sorted(p.parent.name for p in src.glob("*/FMI2.xml"))
        raise SystemExit(f"error: {src} has no FMI 2 model {name!r} (no {missing[0]}); "
                         f"FMI 2 models there: {', '.join(have)}")
    return files


def digest(src, name, cc_version):
    """Hash of everything that makes one FMU: its sources and headers, the flags, the compiler."""
    h = hashlib.sha256()
    h.update(" ".join(DEFINES + FLAGS + [cc_version, fmi2_platform()]).encode())
    for path in SOURCES + HEADERS + model_files(src, name):
        h.update(path.encode() + b"\0" + (src / path).read_bytes())
    return h.hexdigest()[:16]


def cache_root():
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "suspension-fmu" / "reference-fmus"


def compile_fmu(src, name, folder, cc):
    """Compiles one model and zips it as folder/<name>.fmu."""
    plat = fmi2_platform()
    ext = ".dylib" if plat.startswith("darwin") else ".so"
    with tempfile.TemporaryDirectory(prefix=f"{name}_", dir=folder) as tmp:
        tmp = pathlib.Path(tmp)
        library = tmp / f"{name}{ext}"
        command = ([cc] + FLAGS + DEFINES + ["-I", str(src / "include"), "-I", str(src / name),
                                             str(src / name / "model.c")]
                   + [str(src / s) for s in SOURCES] + ["-o", str(library), "-lm"])
        proc = subprocess.run(command, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"error: compiling the Reference FMU {name} failed:\n"
                             f"{' '.join(command)}\n{proc.stderr}")
        part = tmp / f"{name}.fmu"
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.write(src / name / "FMI2.xml", "modelDescription.xml")
            archive.write(library, f"binaries/{plat}/{name}{ext}")
        fmu = folder / f"{name}.fmu"
        part.replace(fmu)  # whole or not at all: a reader never sees half an archive
    return fmu


def build(names=DEFAULT, src=None, progress=print):
    """{name: path of its .fmu} for the Reference FMUs `names`, built from `src` (a folder, or
    None: REFERENCE_FMUS_SRC) into the cache, or reused from it. None if no source folder is
    given: the caller skips the C floor."""
    src = source_folder(src)
    if src is None:
        return None
    cc, cc_version = compiler()
    fmus = {}
    for name in names:
        folder = cache_root() / digest(src, name, cc_version)
        folder.mkdir(parents=True, exist_ok=True)
        fmu = folder / f"{name}.fmu"
        if not fmu.is_file():
            progress(f"compiling the Reference FMU {name} ({cc_version})")
            compile_fmu(src, name, folder, cc)
        fmus[name] = fmu
    return fmus


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", default=DEFAULT, help=f"models (default: {' '.join(DEFAULT)})")
    parser.add_argument("--reference-src", metavar="DIR", help=f"the Reference-FMUs sources (default: ${ENV})")
    args = parser.parse_args()
    fmus = build(args.names, args.reference_src)
    if fmus is None:
        print(f"skipped: no Reference-FMUs source folder; {HOW}")
        return
    for name, path in fmus.items():
        print(f"{name}: {path}")


if __name__ == "__main__":
    main()
