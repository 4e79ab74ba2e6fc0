"""FMI 2.0 co-simulation FMUs of the Modelica Reference FMUs, built here from their sources.

    python benchmarks/reference_fmus.py [--reference-src DIR] [--wide N_PAR N_IN N_OUT] [NAME ...]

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
are FMI 3 only); and Wide, below. Default: VanDerPol Feedthrough Wide.

Wide: a synthetic model of a corner's variable count, written here in the Reference FMUs' own
framework (their include/model.h conventions; built with their src/fmi2Functions.c and
src/cosimulation.c exactly as the models above). The largest FMI 2 Reference FMU, Feedthrough,
has 15 variables; a Python-free corner has 135-139 (about 11 parameters, 33 inputs, 95 outputs),
and what a master pays per step grows with the count. Wide has N_PAR Real parameters p[j]
(fixed), N_IN Real inputs u[i] and N_OUT Real outputs y[k] (default 11 / 33 / 95, with time 140
variables; `--wide N_PAR N_IN N_OUT` or build(wide=...) to change them). Output k is a first-order
lag, time constant 20 ms, towards a few inputs times a parameter,

    target[k] = p[k mod N_PAR] * (u[3k mod N_IN] + u[(3k+1) mod N_IN] + u[(3k+2) mod N_IN])
    dy[k]/dt = (target[k] - y[k]) / 0.02,      y[k] = target[k] at initialization,

its N_OUT states integrated by the framework's forward Euler at a fixed 1 ms (its
doFixedStep), so every doStep of 1 ms recomputes every output and every getReal reads fresh
values through the framework's per-variable getFloat64. Co-simulation only (its states are
internal). Its model folder (config.h, model.c, FMI2.xml, as the Reference FMUs' model folders
are made) is generated from Python at build time into the cache folder beside its .fmu, never
into this repository; the hash covers the generated files, so other sizes build apart.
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
import uuid
import zipfile

ENV = "REFERENCE_FMUS_SRC"
DEFAULT = ["VanDerPol", "Feedthrough", "Wide"]
WIDE = "Wide"
WIDE_SIZE = (11, 33, 95)  # parameters, inputs, outputs: a Python-free corner's counts
WIDE_TAU = 0.02  # s, the outputs' time constant
WIDE_STEP = 1e-3  # s, the framework's fixed solver step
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


MODEL_FILES = ["model.c", "config.h", "FMI2.xml"]


def model_files(src, name):
    """{file name: bytes} of a Reference FMU's model folder."""
    missing = [f for f in MODEL_FILES if not (src / name / f).is_file()]
    if missing:
        have = sorted(p.parent.name for p in src.glob("*/FMI2.xml"))
        raise SystemExit(f"error: {src} has no FMI 2 model {name!r} (no {name}/{missing[0]}); "
                         f"FMI 2 models there: {', '.join(have)}, and {WIDE} (generated here)")
    return {f: (src / name / f).read_bytes() for f in MODEL_FILES}


def digest(src, name, files, cc_version):
    """Hash of everything that makes one FMU: the framework's sources and headers, the model's
    files, the flags, the compiler."""
    h = hashlib.sha256()
    h.update(" ".join(DEFINES + FLAGS + [cc_version, fmi2_platform()]).encode())
    for path in SOURCES + HEADERS:
        h.update(path.encode() + b"\0" + (src / path).read_bytes())
    for path in MODEL_FILES:
        h.update(f"{name}/{path}".encode() + b"\0" + files[path])
    return h.hexdigest()[:16]


def cache_root():
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "suspension-fmu" / "reference-fmus"


def compile_fmu(src, name, model, folder, cc):
    """Compiles one model (its folder `model`: model.c, config.h, FMI2.xml) with the framework
    of `src` and zips it as folder/<name>.fmu."""
    plat = fmi2_platform()
    ext = ".dylib" if plat.startswith("darwin") else ".so"
    with tempfile.TemporaryDirectory(prefix=f"{name}_", dir=folder) as tmp:
        tmp = pathlib.Path(tmp)
        library = tmp / f"{name}{ext}"
        command = ([cc] + FLAGS + DEFINES + ["-I", str(src / "include"), "-I", str(model),
                                             str(model / "model.c")]
                   + [str(src / s) for s in SOURCES] + ["-o", str(library), "-lm"])
        proc = subprocess.run(command, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"error: compiling the Reference FMU {name} failed:\n"
                             f"{' '.join(command)}\n{proc.stderr}")
        part = tmp / f"{name}.fmu"
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.write(model / "FMI2.xml", "modelDescription.xml")
            archive.write(library, f"binaries/{plat}/{name}{ext}")
        fmu = folder / f"{name}.fmu"
        part.replace(fmu)  # whole or not at all: a reader never sees half an archive
    return fmu


# -- Wide: a corner's variable count in the Reference FMUs' framework -----------------------

WIDE_CONFIG = """\
#ifndef config_h
#define config_h

// @WIDE@: @SIZE@ (generated by benchmarks/reference_fmus.py)

// define class name and unique id
#define MODEL_IDENTIFIER @WIDE@
#define INSTANTIATION_TOKEN "@TOKEN@"

#define CO_SIMULATION

#define N_PAR @N_PAR@
#define N_IN @N_IN@
#define N_OUT @N_OUT@

// the outputs are the continuous states (internal ones: co-simulation only)
#define MAX_CONTINUOUS_STATES N_OUT

#define SET_FLOAT64

#define FIXED_SOLVER_STEP @STEP@
#define DEFAULT_STOP_TIME 1

#define TAU @TAU@

typedef enum {
    vr_time = 0,
    vr_p = @VR_P@,  // p[1] .. p[N_PAR]
    vr_u = @VR_U@,  // u[1] .. u[N_IN]
    vr_y = @VR_Y@   // y[1] .. y[N_OUT]
} ValueReference;

typedef struct {

    double p[N_PAR];
    double u[N_IN];
    double y[N_OUT];
    double der_y[N_OUT];

} ModelData;

#endif /* config_h */
"""

WIDE_MODEL = """\
#include "config.h"
#include "model.h"

// @WIDE@: @SIZE@ (generated by benchmarks/reference_fmus.py)
// y[k] is a first-order lag (TAU) towards p[k mod N_PAR] times the sum of three inputs,
// started at that target in initialization mode.

Status setStartValues(ModelInstance *comp) {
    ASSERT_NOT_NULL2(comp);

@START@

    for (size_t k = 0; k < N_OUT; k++) {
        M(y)[k] = 0;
        M(der_y)[k] = 0;
    }

    comp->isDirtyValues = true;

    return OK;
}

Status calculateValues(ModelInstance *comp) {
    ASSERT_NOT_NULL2(comp);

    const bool init = comp->state == InitializationMode;
    double t;

@TARGETS@

    comp->isDirtyValues = false;

    return OK;
}

Status getFloat64(ModelInstance* comp, ValueReference vr, double values[], size_t nValues, size_t* index) {
    ASSERT_NOT_NULL2(comp);
    ASSERT_NOT_NULL2(values);
    ASSERT_NOT_NULL2(index);

    // fmi2GetReal has brought the values up to date (Feedthrough and VanDerPol recompute here,
    // per variable: for N_OUT outputs that would cost N_OUT times over)
    if (comp->isDirtyValues) {
        calculateValues(comp);
    }

    ASSERT_NVALUES(1);

    if (vr == vr_time) {
        values[(*index)++] = comp->time;
    } else if (vr >= vr_p && vr < vr_p + N_PAR) {
        values[(*index)++] = M(p)[vr - vr_p];
    } else if (vr >= vr_u && vr < vr_u + N_IN) {
        values[(*index)++] = M(u)[vr - vr_u];
    } else if (vr >= vr_y && vr < vr_y + N_OUT) {
        values[(*index)++] = M(y)[vr - vr_y];
    } else {
        logError(comp, "Get Float64 is not allowed for value reference %u.", vr);
        return Error;
    }

    return OK;
}

Status setFloat64(ModelInstance* comp, ValueReference vr, const double values[], size_t nValues, size_t* index) {
    ASSERT_NOT_NULL2(comp);
    ASSERT_NOT_NULL2(values);
    ASSERT_NOT_NULL2(index);

    ASSERT_NVALUES(1);

    if (vr >= vr_p && vr < vr_p + N_PAR) {
        if (comp->state != Instantiated && comp->state != InitializationMode) {
            logError(comp, "Variable p[%u] can only be set after instantiation or in initialization mode.",
                     vr - vr_p + 1);
            return Error;
        }
        M(p)[vr - vr_p] = values[(*index)++];
    } else if (vr >= vr_u && vr < vr_u + N_IN) {
        M(u)[vr - vr_u] = values[(*index)++];
    } else {
        logError(comp, "Set Float64 is not allowed for value reference %u.", vr);
        return Error;
    }

    comp->isDirtyValues = true;

    return OK;
}

size_t getNumberOfContinuousStates(ModelInstance* comp) {
    UNUSED(comp);
    return N_OUT;
}

Status getContinuousStates(ModelInstance *comp, double x[], size_t nx) {
    ASSERT_NOT_NULL2(comp);
    ASSERT_NOT_NULL2(x);
    ASSERT_SIZE_T(nx, (size_t)N_OUT);

    for (size_t k = 0; k < N_OUT; k++) {
        x[k] = M(y)[k];
    }

    return OK;
}

Status getNominalsOfContinuousStates(ModelInstance* comp, double nominals[], size_t nx) {
    ASSERT_NOT_NULL2(comp);
    ASSERT_NOT_NULL2(nominals);
    ASSERT_SIZE_T(nx, (size_t)N_OUT);

    for (size_t k = 0; k < N_OUT; k++) {
        nominals[k] = 1.0;
    }

    return OK;
}

Status setContinuousStates(ModelInstance *comp, const double x[], size_t nx) {
    ASSERT_NOT_NULL2(comp);
    ASSERT_NOT_NULL2(x);
    ASSERT_SIZE_T(nx, (size_t)N_OUT);

    for (size_t k = 0; k < N_OUT; k++) {
        M(y)[k] = x[k];
    }

    comp->isDirtyValues = true;

    return OK;
}

Status getDerivatives(ModelInstance *comp, double dx[], size_t nx) {
    ASSERT_NOT_NULL2(comp);
    ASSERT_NOT_NULL2(dx);
    ASSERT_SIZE_T(nx, (size_t)N_OUT);

    calculateValues(comp);

    for (size_t k = 0; k < N_OUT; k++) {
        dx[k] = M(der_y)[k];
    }

    return OK;
}
"""

WIDE_XML = """\
<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="@WIDE@"
  description="Synthetic model of a suspension corner's variable count: @SIZE@; output k is a first-order lag (@TAU@ s) towards a parameter times three inputs"
  generationTool="benchmarks/reference_fmus.py (Modelica Reference FMUs framework)"
  guid="@TOKEN@"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">

  <CoSimulation
    modelIdentifier="@WIDE@"
    canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"/>

  <LogCategories>
    <Category name="logEvents" description="Log events"/>
    <Category name="logStatusError" description="Log error messages"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="1" stepSize="@STEP@"/>

  <ModelVariables>
    <ScalarVariable name="time" valueReference="0" causality="independent" variability="continuous">
      <Real/>
    </ScalarVariable>
@VARIABLES@
  </ModelVariables>

  <ModelStructure>
    <Outputs>
@OUTPUTS@
    </Outputs>
    <InitialUnknowns>
@INITIAL@
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
"""

VARIABLE = """\
    <ScalarVariable name="{name}" valueReference="{vr}" causality="{causality}"{extra} description="{description}">
      <Real{start}/>
    </ScalarVariable>"""


def fill(template, **values):
    for key, value in values.items():
        template = template.replace(f"@{key}@", str(value))
    assert "@" not in template.replace("@{", ""), template  # every placeholder filled
    return template


def wide_layout(n_par, n_in, n_out):
    """Value references of p, u, y (time is 0), and of each output k its parameter j and
    three inputs: p[k mod N_PAR], u[3k mod N_IN], u[(3k+1) mod N_IN], u[(3k+2) mod N_IN]."""
    vr_p, vr_u = 1, 1 + n_par
    vr_y = vr_u + n_in
    terms = [(k % n_par, [(3 * k + m) % n_in for m in range(3)]) for k in range(n_out)]
    return vr_p, vr_u, vr_y, terms


def wide_files(n_par, n_in, n_out):
    """{file name: bytes} of the Wide model folder: config.h, model.c and FMI2.xml, written as
    the Reference FMUs' model folders are (config.h: identifier, token, capabilities, value
    references, ModelData; model.c: the functions of include/model.h the framework calls)."""
    if min(n_par, n_in, n_out) < 1:
        raise SystemExit(f"error: {WIDE} needs at least one parameter, input and output "
                         f"(got {n_par} / {n_in} / {n_out})")
    vr_p, vr_u, vr_y, terms = wide_layout(n_par, n_in, n_out)
    p0 = [round(1.0 + 0.1 * j, 12) for j in range(n_par)]
    u0 = [round(0.01 * (i + 1), 12) for i in range(n_in)]
    common = dict(WIDE=WIDE, SIZE=f"{n_par} parameters, {n_in} inputs, {n_out} outputs",
                  TOKEN="{%s}" % uuid.uuid5(uuid.NAMESPACE_URL, f"suspension-fmu/{WIDE}/{n_par}/{n_in}/{n_out}"),
                  STEP=repr(WIDE_STEP), TAU=repr(WIDE_TAU))
    config = fill(WIDE_CONFIG, N_PAR=n_par, N_IN=n_in, N_OUT=n_out, VR_P=vr_p, VR_U=vr_u, VR_Y=vr_y,
                  **common)
    start = "\n".join([f"    M(p)[{j}] = {v!r};" for j, v in enumerate(p0)]
                      + [f"    M(u)[{i}] = {v!r};" for i, v in enumerate(u0)])
    targets = "\n".join(f"    t = M(p)[{j}] * (M(u)[{a}] + M(u)[{b}] + M(u)[{c}]);\n"
                        f"    if (init) M(y)[{k}] = t;\n"
                        f"    M(der_y)[{k}] = (t - M(y)[{k}]) / TAU;"
                        for k, (j, (a, b, c)) in enumerate(terms))
    model = fill(WIDE_MODEL, START=start, TARGETS=targets, **common)
    variables = [VARIABLE.format(name=f"p[{j + 1}]", vr=vr_p + j, causality="parameter",
                                 extra=' variability="fixed"', start=f' start="{v!r}"',
                                 description=f"gain of the outputs y[k] with (k - 1) mod {n_par} = {j}")
                 for j, v in enumerate(p0)]
    variables += [VARIABLE.format(name=f"u[{i + 1}]", vr=vr_u + i, causality="input", extra="",
                                  start=f' start="{v!r}"', description="input")
                  for i, v in enumerate(u0)]
    variables += [VARIABLE.format(name=f"y[{k + 1}]", vr=vr_y + k, causality="output",
                                  extra=' initial="calculated"', start="",
                                  description=f"lag of p[{j + 1}] * (u[{a + 1}] + u[{b + 1}] + u[{c + 1}])")
                  for k, (j, (a, b, c)) in enumerate(terms)]
    index_p, index_u, index_y = 2, 2 + n_par, 2 + n_par + n_in  # 1-based, in ModelVariables
    outputs = "\n".join(f'      <Unknown index="{index_y + k}" dependencies=""/>' for k in range(n_out))
    initial = "\n".join(
        f'      <Unknown index="{index_y + k}" dependencies="'
        + " ".join(map(str, sorted({index_p + j} | {index_u + i for i in inputs}))) + '"/>'
        for k, (j, inputs) in enumerate(terms))
    xml = fill(WIDE_XML, VARIABLES="\n".join(variables), OUTPUTS=outputs, INITIAL=initial, **common)
    return {"model.c": model.encode(), "config.h": config.encode(), "FMI2.xml": xml.encode()}


def build(names=DEFAULT, src=None, progress=print, wide=WIDE_SIZE):
    """{name: path of its .fmu} for the Reference FMUs `names` (and Wide, of `wide` =
    (parameters, inputs, outputs)), built with the framework of `src` (a folder, or None:
    REFERENCE_FMUS_SRC) into the cache, or reused from it. None if no source folder is given:
    the caller skips the C floor."""
    src = source_folder(src)
    if src is None:
        return None
    cc, cc_version = compiler()
    fmus = {}
    for name in names:
        files = wide_files(*wide) if name == WIDE else model_files(src, name)
        folder = cache_root() / digest(src, name, files, cc_version)
        folder.mkdir(parents=True, exist_ok=True)
        fmu = folder / f"{name}.fmu"
        if not fmu.is_file():
            if name == WIDE:  # its model folder, generated into the cache beside its .fmu
                model = folder / name
                model.mkdir(exist_ok=True)
                for file, text in files.items():
                    (model / file).write_bytes(text)
                what = f"the model {name} ({' / '.join(map(str, wide))}) in the Reference FMUs' framework"
            else:
                model = src / name
                what = f"the Reference FMU {name}"
            progress(f"compiling {what} ({cc_version})")
            compile_fmu(src, name, model, folder, cc)
        fmus[name] = fmu
    return fmus


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", default=DEFAULT, help=f"models, {WIDE} among them (default: {' '.join(DEFAULT)})")
    parser.add_argument("--reference-src", metavar="DIR", help=f"the Reference-FMUs sources (default: ${ENV})")
    parser.add_argument("--wide", nargs=3, type=int, metavar=("N_PAR", "N_IN", "N_OUT"), default=WIDE_SIZE,
                        help=f"{WIDE}'s parameters, inputs and outputs (default: {' '.join(map(str, WIDE_SIZE))})")
    args = parser.parse_args()
    fmus = build(args.names, args.reference_src, wide=tuple(args.wide))
    if fmus is None:
        print(f"skipped: no Reference-FMUs source folder; {HOW}")
        return
    for name, path in fmus.items():
        print(f"{name}: {path}")


if __name__ == "__main__":
    main()
