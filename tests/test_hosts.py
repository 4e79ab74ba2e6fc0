"""The FMUs where their users are: the C-host side of the host matrix.

Each model's FMU (the shared ``fmus`` session fixture) is copied to a temporary folder with the
build interpreter recorded in resources/python_env.txt pointing nowhere, as on a machine that
never had the build environment, and run with the plain C master tests/host/fmi_host.c:

- under ``env -i PATH=<a folder whose python3 has numpy>``, and with a foreign PYTHONHOME and
  PYTHONPATH on top: the same numbers as the build environment's run (1e-12 of each output's
  peak);
- with SUSPENSION_FMU_PYTHON naming an interpreter: that one is chosen, and the log says so;
- with no usable Python: fmi2Instantiate logs every candidate and the fix, every call returns
  fmi2Error, the host exits cleanly;
- every Python 3.9 ... 3.13 on the machine with a shared libpython, each in its own venv with
  numpy from PyPI, chosen through SUSPENSION_FMU_PYTHON. By default only one or two of them
  (venvs cached, see ``venv_cache``); all of them, on every model, with
  ``SUSPENSION_FMU_HOST_MATRIX=full`` (``./run hosts``). The interpreters covered and skipped
  are printed at the end of the session (``-rA`` or ``-s`` shows them).
- libcosimpy (a Python host: it uses its own interpreter): a one-FMU simulation runs, and an
  FMU whose slave cannot be imported is reported without a crash.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import MODEL_NAMES
from fmu_helpers import held_motion

ROOT = Path(__file__).resolve().parents[1]
HOST_SOURCE = ROOT / "tests" / "host" / "fmi_host.c"
CC = os.environ.get("CC", "cc")
if shutil.which(CC) is None:
    pytest.skip(f"no C compiler ('{CC}') for the C host", allow_module_level=True)

FULL = os.environ.get("SUSPENSION_FMU_HOST_MATRIX", "") == "full"
STOP, H = 0.2, 1e-3
# Released out of equilibrium (a transient) with the whole interface held with its rates
# (fmu_helpers.held_motion: a turning chassis whose roll and pitch rates grow, a rising road, a
# wheel spinning up, a tyre force, a wheel load, a moving rack): the 6-DOF frames and the
# travel x rack tables run on every interpreter of the matrix.
START = {"road.z": 0.01, "initial.equilibrium": 0.0}


def start_values(fmu) -> dict:
    return {**START, **held_motion(fmu)}


NOWHERE = "/nonexistent/suspension-fmu-build-venv/bin/python"
PYTHON_VAR = "SUSPENSION_FMU_PYTHON"

# Every interpreter the matrix looks for; the default run takes the DEFAULT_MATRIX ones.
PYENV = Path(os.environ.get("PYENV_ROOT", "/root/.pyenv")) / "versions"
DEFAULT_MATRIX = ("3.9", "debian")
COVERED: dict[str, str] = {}
SKIPPED: dict[str, str] = {}

# A master that instantiates with loggingOn = fmi2True (fmi_host passes fmi2False, so the
# shim's fmi2OK message naming the chosen interpreter is only seen here), then calls
# fmi2SetupExperiment once and frees the instance.
LOG_HOST = r'''
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
typedef void (*Logger)(void *, const char *, int, const char *, const char *, ...);
typedef struct { Logger logger; void *(*alloc)(size_t, size_t); void (*free)(void *);
                 void *step; void *env; } Callbacks;
static void logger(void *env, const char *name, int status, const char *cat, const char *fmt,
                   ...)
{
    va_list ap;
    (void)env;
    va_start(ap, fmt);
    printf("LOG %s %d [%s] ", name, status, cat);
    vprintf(fmt, ap);
    printf("\n");
    va_end(ap);
}
#include <stdlib.h>
int main(int argc, char **argv)
{
    char path[4096], uri[4200];
    if (argc != 4) return 1;
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) { printf("dlopen: %s\n", dlerror()); return 1; }
    void *(*inst)(const char *, int, const char *, const char *, const Callbacks *, int, int) =
        (void *(*)(const char *, int, const char *, const char *, const Callbacks *, int, int))
            dlsym(h, "fmi2Instantiate");
    int (*setup)(void *, int, double, double, int, double) =
        (int (*)(void *, int, double, double, int, double))dlsym(h, "fmi2SetupExperiment");
    void (*freei)(void *) = (void (*)(void *))dlsym(h, "fmi2FreeInstance");
    static Callbacks cb = {logger, calloc, free, NULL, NULL};
    void *c = inst("probe", 1, argv[3], uri, &cb, 0, 1);
    printf("INSTANCE %s\n", c ? "non-NULL" : "NULL");
    if (c) {
        printf("SETUP %d\n", setup(c, 0, 0.0, 0.0, 0, 0.0));
        freei(c);
    }
    fflush(stdout);
    return 0;
}
'''


# -- fixtures --------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def hosts(tmp_path_factory):
    """The compiled C hosts: fmi_host (tests/host/fmi_host.c) and the logging one above."""
    folder = tmp_path_factory.mktemp("hosts")
    fmi_host, log_host = folder / "fmi_host", folder / "log_host"
    subprocess.run([CC, "-std=c11", "-O2", "-Wall", "-o", str(fmi_host), str(HOST_SOURCE),
                    "-ldl"], check=True)
    (folder / "log_host.c").write_text(LOG_HOST)
    subprocess.run([CC, "-std=c11", "-O2", "-o", str(log_host), str(folder / "log_host.c"),
                    "-ldl"], check=True)
    return {"fmi_host": fmi_host, "log_host": log_host}


def unreachable_copy(fmu, folder: Path) -> Path:
    """A copy of the unzipped FMU whose recorded build interpreter points nowhere."""
    copy = folder / fmu.id
    if not copy.exists():
        shutil.copytree(fmu.dir, copy)
        env = copy / "resources" / "python_env.txt"
        lines = [f"executable={NOWHERE}" if line.startswith("executable=") else line
                 for line in env.read_text().splitlines()]
        assert f"executable={NOWHERE}" in lines
        env.write_text("\n".join(lines) + "\n")
    return copy


@pytest.fixture(scope="session")
def copies(fmus, tmp_path_factory):
    folder = tmp_path_factory.mktemp("unreachable")
    return {name: unreachable_copy(fmus[name], folder) for name in MODEL_NAMES}


def wrapper_dir(folder: Path, python: str) -> Path:
    """A folder holding only `python3`, a script that runs `python` (a venv's python is not
    symlinked: a symlink elsewhere would lose the venv)."""
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / "python3"
    script.write_text(f'#!/bin/sh\nexec "{python}" "$@"\n')
    script.chmod(0o755)
    return folder


@pytest.fixture(scope="session")
def numpy_path(tmp_path_factory):
    """A PATH folder whose python3 is this test run's interpreter (it has numpy)."""
    return wrapper_dir(tmp_path_factory.mktemp("numpy_path"), sys.executable)


def clean_env(**extra) -> dict:
    """The environment of the build run: this one without Python variables."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "LD_LIBRARY_PATH", PYTHON_VAR)}
    env.update(extra)
    return env


def run_host(hosts, fmu, folder: Path, env: dict, vrs, tag: str):
    """fmi_host on `folder` (an unzipped FMU of `fmu`), start_values(fmu), outputs `vrs` (<= 64)."""
    out = folder.parent / f"{folder.name}.{tag}.csv"
    assignments = [f"{fmu.vr[name]}={value!r}" for name, value in start_values(fmu).items()]
    return subprocess.run(
        [str(hosts["fmi_host"]), "-q", "-o", ",".join(map(str, vrs)), str(folder), fmu.id,
         fmu.guid, str(STOP), str(H), str(out), *assignments],
        env=env, capture_output=True, text=True, timeout=180), out


def results(hosts, fmu, folder: Path, env: dict, tag: str, all_outputs=True) -> np.ndarray:
    """Every output (or the first 64) of a C-host run, as rows time, outputs..."""
    vrs = fmu.output_vrs if all_outputs else fmu.output_vrs[:64]
    columns, time = [], None
    for i in range(0, len(vrs), 64):  # the host reads at most 64 value references
        proc, out = run_host(hosts, fmu, folder, env, vrs[i:i + 64], f"{tag}{i}")
        assert proc.returncode == 0, proc.stderr
        lines = out.read_text().splitlines()
        data = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
        time = data[:, 0]
        columns.append(data[:, 1:])
    return np.column_stack([time, *columns])


def assert_same(got: np.ndarray, ref: np.ndarray):
    assert got.shape == ref.shape
    np.testing.assert_allclose(got[:, 0], ref[:, 0], rtol=0, atol=1e-12)
    peak = np.max(np.abs(ref[:, 1:]), axis=0)
    diff = np.abs(got[:, 1:] - ref[:, 1:])
    assert np.all(diff <= 1e-12 * np.maximum(peak, 1e-300)), \
        np.max(diff / np.maximum(peak, 1e-300))


_REFERENCES: dict = {}


def reference(hosts, fmus, name, all_outputs=True) -> np.ndarray:
    """The build environment's run: the FMU as built, the C host in this environment."""
    key = (name, all_outputs)
    if key not in _REFERENCES:
        fmu = fmus[name]
        _REFERENCES[key] = results(hosts, fmu, fmu.dir, clean_env(), "ref", all_outputs)
        travel = _REFERENCES[key][:, 1 + fmu.outputs.index("travel")] \
            if "travel" in fmu.outputs[:64] else None
        if travel is not None:
            assert np.ptp(travel) > 1e-4  # a transient, not a constant
    return _REFERENCES[key]


def log_host(hosts, fmu, folder: Path, env: dict) -> str:
    proc = subprocess.run([str(hosts["log_host"]), str(folder), fmu.id, fmu.guid], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr)  # no crash
    return proc.stdout


# -- without the build environment -----------------------------------------------------------

@pytest.mark.parametrize("name", MODEL_NAMES)
def test_runs_with_python3_on_path_only(hosts, fmus, copies, numpy_path, name):
    """env -i PATH=<numpy_path>: nothing of the build environment, the same numbers."""
    got = results(hosts, fmus[name], copies[name], {"PATH": str(numpy_path)}, "path")
    assert_same(got, reference(hosts, fmus, name))


def foreign_python_home() -> str:
    """The prefix of a Python other than this one, if the machine has one."""
    mine = os.path.realpath(sys.base_prefix)
    for prefix in sorted(glob.glob(str(PYENV / "*"))) + ["/usr"]:
        if os.path.realpath(prefix) != mine and glob.glob(f"{prefix}/lib/python3*"):
            return prefix
    return "/nonexistent"


@pytest.mark.parametrize("home", ["other-python", "/nonexistent"])
def test_foreign_pythonhome_and_pythonpath_change_nothing(hosts, fmus, copies, numpy_path, home,
                                                           tmp_path):
    """A PYTHONHOME of another installation (which aborted the host: "Fatal Python error:
    init_fs_encoding") or of none, and a PYTHONPATH full of another Python's modules: the
    embedded interpreter ignores both, the host keeps them."""
    name = "double_wishbone"
    home = foreign_python_home() if home == "other-python" else home
    poison = tmp_path / "poison"
    poison.mkdir()
    (poison / "numpy.py").write_text("raise ImportError('PYTHONPATH leaked into the FMU')\n")
    stdlib = sorted(glob.glob(f"{home}/lib/python3*"))
    pythonpath = os.pathsep.join([str(poison), *stdlib, "/nonexistent/site-packages"])
    env = {"PATH": str(numpy_path), "PYTHONHOME": home, "PYTHONPATH": pythonpath}
    got = results(hosts, fmus[name], copies[name], env, "foreign")
    assert_same(got, reference(hosts, fmus, name))


def test_two_models_in_one_process_share_the_interpreter(hosts, fmus, copies, numpy_path):
    """The first FMU's shim finds and starts Python; the second one's uses it (one process,
    one interpreter): each model gives what it gives alone."""
    vrs = list(range(8))  # value references every model has (all Real)
    env = {"PATH": str(numpy_path)}

    def run(*names):
        first = fmus[names[0]]
        out = copies[names[0]].parent / f"two.{'+'.join(names)}.csv"
        extra = [arg for n in names[1:]
                 for arg in ("-f", f"{copies[n]}:{fmus[n].id}:{fmus[n].guid}")]
        proc = subprocess.run([str(hosts["fmi_host"]), "-q", "-o", ",".join(map(str, vrs)),
                               *extra, str(copies[names[0]]), first.id, first.guid, str(STOP),
                               str(H), str(out)], env=env, capture_output=True, text=True,
                              timeout=180)
        assert proc.returncode == 0, proc.stderr
        assert "fmi_host: done, exit status 0" in proc.stderr
        lines = out.read_text().splitlines()
        return np.array([[float(x) for x in line.split(",")] for line in lines[1:]])

    both = run("swing_arm", "double_wishbone")
    alone_a, alone_b = run("swing_arm"), run("double_wishbone")
    np.testing.assert_array_equal(both[:, 1:1 + len(vrs)], alone_a[:, 1:])
    np.testing.assert_array_equal(both[:, 1 + len(vrs):], alone_b[:, 1:])


def test_suspension_fmu_python_chooses_the_interpreter(hosts, fmus, copies, tmp_path):
    """SUSPENSION_FMU_PYTHON wins over python3 on PATH; the fmi2OK log (category logAll) names
    it, and the values are those of the build run."""
    name = "swing_arm"
    fmu = fmus[name]
    decoy = wrapper_dir(tmp_path / "decoy", "/bin/false")  # python3 on PATH: not a Python
    env = {"PATH": str(decoy), PYTHON_VAR: sys.executable}
    log = log_host(hosts, fmu, copies[name], env)
    assert "INSTANCE non-NULL" in log and "SETUP 0" in log, log
    version = ".".join(map(str, sys.version_info[:3]))
    assert (f"LOG probe 0 [logAll] fmi2Instantiate: using Python {version}, {sys.executable} "
            f"({PYTHON_VAR}={sys.executable}), libpython ") in log, log
    got = results(hosts, fmu, copies[name], env, "var", all_outputs=False)
    assert_same(got, reference(hosts, fmus, name, all_outputs=False))


def test_rejected_variable_falls_back_with_a_warning(hosts, fmus, copies, numpy_path):
    name = "swing_arm"
    env = {"PATH": str(numpy_path), PYTHON_VAR: "/bin/false"}
    log = log_host(hosts, fmus[name], copies[name], env)
    assert "INSTANCE non-NULL" in log and "SETUP 0" in log, log
    assert (f"[logStatusWarning] fmi2Instantiate: {PYTHON_VAR}=/bin/false was rejected: "
            "/bin/false is not a working Python") in log, log


@pytest.fixture(scope="session")
def python_without_numpy(tmp_path_factory):
    """A venv of this run's base interpreter without numpy (and without pip: quick)."""
    venv = tmp_path_factory.mktemp("no_numpy") / "venv"
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", "--without-pip", str(venv)], check=True, env=clean_env())
    python = venv / "bin" / "python"
    assert subprocess.run([str(python), "-c", "import numpy"], capture_output=True,
                          env=clean_env()).returncode != 0
    return python


@pytest.mark.parametrize("case", ["empty PATH, /bin/false", "empty PATH, python without numpy",
                                  "no PATH, variable unset"])
def test_no_usable_python_is_fmi2error_with_the_reason(hosts, fmus, copies, case,
                                                       python_without_numpy):
    name = "swing_arm"
    fmu = fmus[name]
    env = {"PATH": ""}
    if "/bin/false" in case:
        env[PYTHON_VAR] = "/bin/false"
    elif "numpy" in case:
        env[PYTHON_VAR] = str(python_without_numpy)
    else:
        env = {}
    proc, out = run_host(hosts, fmu, copies[name], env, fmu.output_vrs[:4], "none")
    err = proc.stderr
    assert proc.returncode == 2, err  # an FMI call failed; not a crash (negative), not 1
    assert "CALL fmi2Instantiate inst0 returned NULL" not in err  # a Broken instance
    assert "fmi2Instantiate: no usable Python for this FMU" in err, err
    assert f"2. the build interpreter (resources/python_env.txt): {NOWHERE}: No such file" in err
    assert "3. python3 on PATH: none" in err
    assert "fmi2SetupExperiment refused: this instance could not start: no usable Python" in err
    assert "CALL fmi2SetupExperiment inst0 returned fmi2Error" in err
    assert "fmi_host: done, exit status 2" in err
    if "/bin/false" in case:
        assert (f"1. {PYTHON_VAR}=/bin/false: /bin/false is not a working Python: the probe "
                "`/bin/false -E -c <code>` failed (exit status 1, no message)") in err
    elif "numpy" in case:
        fix = f"{python_without_numpy} -m pip install 'numpy>=1.21'"
        assert f"cannot import numpy (ModuleNotFoundError: No module named 'numpy'). Fix: {fix}" \
            in err
        assert err.count(f"\nFix: {fix}") == 2  # the one fix, at instantiate and at the call
    else:
        assert f"1. {PYTHON_VAR}: not set" in err
        assert "Fix: install a Python 3.9 or newer with numpy and a shared libpython" in err


def test_interpreter_without_shared_libpython_is_named_with_the_fix(hosts, fmus, copies,
                                                                   tmp_path):
    """No Python here lacks a shared libpython, so a stand-in answers the probe as one would
    (Py_ENABLE_SHARED=0, nothing found)."""
    name = "swing_arm"
    fake = tmp_path / "python3.12"
    fake.write_text(textwrap.dedent("""\
        #!/bin/sh
        echo version=3.12.1
        echo executable=/opt/static/bin/python3.12
        echo prefix=/opt/static
        echo base_prefix=/opt/static
        echo shared=0
        echo libpython=
        echo looked=nothing: sysconfig names no shared library
        echo numpy=2.0.0
        echo end=ok
        """))
    fake.chmod(0o755)
    proc, _ = run_host(hosts, fmus[name], copies[name], {"PATH": "", PYTHON_VAR: str(fake)},
                       fmus[name].output_vrs[:4], "static")
    assert proc.returncode == 2, proc.stderr
    assert (f"1. {PYTHON_VAR}={fake}: {fake} has no shared libpython (Py_ENABLE_SHARED=0, looked "
            "for nothing: sysconfig names no shared library), so it cannot be embedded in a host "
            "that is not Python. Fix: Debian/Ubuntu: apt-get install libpython3.12; pyenv: "
            "PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install --force 3.12.1") in proc.stderr
    assert "\nFix: apt-get install libpython3.12" in proc.stderr


def test_old_python_is_rejected(hosts, fmus, copies):
    old = sorted(glob.glob(str(PYENV / "3.[0-8].*" / "bin" / "python3")))
    if not old:
        pytest.skip("no Python older than 3.9 on this machine")
    name = "swing_arm"
    proc, _ = run_host(hosts, fmus[name], copies[name], {"PATH": "", PYTHON_VAR: old[-1]},
                       fmus[name].output_vrs[:4], "old")
    assert proc.returncode == 2, proc.stderr
    assert re.search(r"is Python 3\.[0-8]\.\d+, older than 3\.9 \(the FMU needs Python 3\.9 or "
                     r"newer\)", proc.stderr), proc.stderr


CTYPES_HOST = r"""
import ctypes, sys
fmu_dir, model_id, guid = sys.argv[1:4]
lib = ctypes.CDLL(f"{fmu_dir}/binaries/linux64/{model_id}.so")
# logger(env, instance, status, category, "%s", text): the sixth argument is the text (x86-64)
Logger = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_char_p, ctypes.c_char_p)
def log(env, name, status, category, fmt, text):
    print("LOG", status, category.decode(), text.decode(), flush=True)
logger = Logger(log)
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", Logger), ("allocate", ctypes.c_void_p), ("free", ctypes.c_void_p),
                ("step", ctypes.c_void_p), ("env", ctypes.c_void_p)]
libc = ctypes.CDLL(None)
cb = Callbacks(logger, ctypes.cast(libc.calloc, ctypes.c_void_p).value,
               ctypes.cast(libc.free, ctypes.c_void_p).value, None, None)
lib.fmi2Instantiate.restype = ctypes.c_void_p
c = lib.fmi2Instantiate(b"py", 1, guid.encode(), f"file://{fmu_dir}/resources".encode(),
                        ctypes.byref(cb), 0, 1)
print("INSTANCE", "non-NULL" if c else "NULL", flush=True)
if c:
    lib.fmi2SetupExperiment.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double,
                                        ctypes.c_double, ctypes.c_int, ctypes.c_double]
    print("SETUP", lib.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), flush=True)
    lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
    lib.fmi2FreeInstance(c)
print("done", flush=True)
"""


def test_python_host_without_numpy_is_warned_then_broken(fmus, copies, python_without_numpy,
                                                          tmp_path):
    """A Python host keeps its own interpreter; one without numpy gets the warning at
    fmi2Instantiate, then a Broken instance naming the requirement to install."""
    name = "swing_arm"
    fmu = fmus[name]
    script = tmp_path / "ctypes_host.py"
    script.write_text(CTYPES_HOST)
    proc = subprocess.run([str(python_without_numpy), str(script), str(copies[name]), fmu.id,
                           fmu.guid], env=clean_env(), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr)
    out = proc.stdout
    assert "LOG 0 logAll fmi2Instantiate: using Python " in out and "(the host's)" in out, out
    assert ("LOG 1 logStatusWarning fmi2Instantiate: this process already runs Python "
            in out), out
    assert ("one process holds one interpreter, so the FMU uses it, but numpy cannot be imported "
            "there (ModuleNotFoundError: No module named 'numpy'). Fix: "
            f"{python_without_numpy} -m pip install 'numpy>=1.21'") in out, out
    assert "INSTANCE non-NULL" in out and "SETUP 3" in out, out  # Broken: fmi2Error
    assert "Python module 'numpy' cannot be imported by the Python this FMU runs in" in out
    assert f"{python_without_numpy} -m pip install 'numpy" in out


# -- every Python on the machine -------------------------------------------------------------

def machine_pythons() -> list[tuple[str, str]]:
    """(key, executable) of the Pythons 3.9 ... 3.13 found: pyenv's and Debian's."""
    found = []
    for exe in sorted(glob.glob(str(PYENV / "3.*" / "bin" / "python3"))):
        version = Path(exe).parents[1].name
        if re.fullmatch(r"3\.(9|1[0-3])\.\d+", version):
            found.append((f"pyenv-{version}", exe))
    if os.path.exists("/usr/bin/python3"):
        found.append(("debian-/usr/bin/python3", "/usr/bin/python3"))
    return found


def matrix_params():
    pythons = machine_pythons()
    if not FULL:
        chosen = []
        for want in DEFAULT_MATRIX:
            for key, exe in pythons:
                if (want == "debian" and key.startswith("debian")) or \
                        key.startswith(f"pyenv-{want}."):
                    chosen.append((key, exe))
                    break
        pythons = chosen
    if not pythons:
        return [pytest.param(None, None, id="none")]
    return [pytest.param(key, exe, id=key) for key, exe in pythons]


def venv_cache() -> Path:
    """Where the matrix keeps its venvs: $SUSPENSION_FMU_HOSTS_CACHE, else .pytest_cache."""
    if os.environ.get("SUSPENSION_FMU_HOSTS_CACHE"):
        return Path(os.environ["SUSPENSION_FMU_HOSTS_CACHE"])
    return ROOT / ".pytest_cache" / "host-venvs"


def runtime_requirements(fmu) -> list[str]:
    """What the FMU needs at run time: its requirements.txt (and pythonfmu, for as long as the
    slave it carries imports it)."""
    reqs = [line.strip() for line in
            (fmu.dir / "resources" / "requirements.txt").read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    imports_pythonfmu = any(
        re.search(r"^\s*(from|import) pythonfmu\b", p.read_text(errors="replace"), re.M)
        for p in (fmu.dir / "resources").rglob("*.py"))
    if imports_pythonfmu and not any(r.startswith("pythonfmu") for r in reqs):
        import pythonfmu
        reqs.append(f"pythonfmu=={pythonfmu.__version__}")
    return reqs


def make_venv(key: str, exe: str, reqs: list[str]) -> Path:
    """A venv of `exe` with `reqs` from PyPI, cached by interpreter, version and requirements."""
    env = clean_env()
    probe = subprocess.run([exe, "-E", "-c", "import sys, sysconfig; print(sys.version.split()[0]);"
                            "print(sysconfig.get_config_var('Py_ENABLE_SHARED'))"],
                           capture_output=True, text=True, env=env, timeout=60)
    if probe.returncode != 0:
        pytest.skip(f"{key}: {exe} does not run ({probe.stderr.strip()[-200:]})")
    version, shared = probe.stdout.split()
    if shared != "1":
        SKIPPED[key] = f"{exe} (Python {version}) has no shared libpython"
        pytest.skip(SKIPPED[key])
    digest = hashlib.sha256(json.dumps([exe, version, reqs]).encode()).hexdigest()[:12]
    venv = venv_cache() / f"{key.replace('/', '_')}-{digest}"
    python = venv / "bin" / "python"
    ok = venv / ".complete"
    if not ok.exists():
        shutil.rmtree(venv, ignore_errors=True)
        created = subprocess.run([exe, "-m", "venv", str(venv)], capture_output=True, text=True,
                                 env=env, timeout=300)
        if created.returncode != 0:
            SKIPPED[key] = f"{exe} cannot make a venv: {created.stderr.strip()[-300:]}"
            pytest.skip(SKIPPED[key])
        pip = subprocess.run([str(python), "-m", "pip", "install", "--quiet", *reqs],
                             capture_output=True, text=True, env=env, timeout=600)
        if pip.returncode != 0:
            message = f"{key}: pip install {reqs} failed:\n{pip.stderr[-2000:]}"
            shutil.rmtree(venv, ignore_errors=True)
            if FULL:
                pytest.fail(message)
            SKIPPED[key] = message  # e.g. no network: the short matrix does not fail for it
            pytest.skip(message)
        ok.write_text(version + "\n")
    return python


@pytest.mark.parametrize("key, exe", matrix_params())
def test_every_python_on_the_machine(hosts, fmus, copies, key, exe, tmp_path):
    if key is None:
        pytest.skip("no Python 3.9 ... 3.13 found on this machine")
    python = make_venv(key, exe, runtime_requirements(fmus["swing_arm"]))
    numpy_version = subprocess.run([str(python), "-c", "import numpy; print(numpy.__version__)"],
                                   capture_output=True, text=True, env=clean_env()).stdout.strip()
    env = {"PATH": "", PYTHON_VAR: str(python)}
    for name in (MODEL_NAMES if FULL else ("double_wishbone",)):
        log = log_host(hosts, fmus[name], copies[name], env)
        assert "[logAll] fmi2Instantiate: using Python " in log and \
            f"{python} ({PYTHON_VAR}={python})" in log, log
        assert "SETUP 0" in log, log
        got = results(hosts, fmus[name], copies[name], env, key.replace("/", "_"),
                      all_outputs=FULL)
        assert_same(got, reference(hosts, fmus, name, all_outputs=FULL))
    COVERED[key] = f"{exe} in {python.parents[1]} with numpy {numpy_version}"


def test_matrix_report():
    """Prints which interpreters the matrix covered and which it skipped (run it last)."""
    lines = [f"covered: {k}: {v}" for k, v in COVERED.items()]
    lines += [f"skipped: {k}: {v}" for k, v in SKIPPED.items()]
    if not FULL:
        lines.append("(the short matrix; SUSPENSION_FMU_HOST_MATRIX=full or ./run hosts runs all)")
    print("\nhost matrix:\n  " + "\n  ".join(lines or ["nothing ran"]))


# -- libcosimpy (a Python host) --------------------------------------------------------------

COSIM_CHILD = '''
import sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimSlave import CosimLocalSlave
from libcosimpy.CosimObserver import CosimObserver

fmu, stop = sys.argv[1], float(sys.argv[2])
ex = CosimExecution.from_step_size(step_size=int(1e6))  # 1 ms, in ns
slave = ex.add_local_slave(CosimLocalSlave(fmu_path=fmu, instance_name="corner"))
print("slave", slave, flush=True)
names = {v.name.decode(): v.reference for v in ex.slave_variables(slave)}
obs = CosimObserver.create_last_value()
ex.add_observer(obs)
ok = ex.simulate_until(target_time=int(stop * 1e9))
print("simulate_until", ok, flush=True)
if ok:
    vr = names["travel"]
    print("travel", obs.last_real_values(slave_index=slave, variable_references=[vr])[0])
print("done", flush=True)
'''


def zip_fmu(folder: Path, out: Path) -> Path:
    with zipfile.ZipFile(out, "w") as archive:
        for path in sorted(folder.rglob("*")):
            if "__pycache__" not in path.parts:
                archive.write(path, path.relative_to(folder).as_posix())
    return out


@pytest.fixture(scope="module")
def libcosimpy():
    try:
        import libcosimpy  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"libcosimpy is not installed ({exc}); 'pip install libcosimpy' where a "
                    "wheel exists")


def run_cosim(fmu_file: Path, tmp_path: Path):
    child = tmp_path / "cosim_child.py"
    child.write_text(COSIM_CHILD)
    return subprocess.run([sys.executable, str(child), str(fmu_file), "0.05"], env=clean_env(),
                          capture_output=True, text=True, timeout=300)


def test_libcosimpy_runs_one_fmu(libcosimpy, fmus, copies, tmp_path):
    fmu_file = zip_fmu(copies["swing_arm"], tmp_path / "swing_arm.fmu")
    proc = run_cosim(fmu_file, tmp_path)
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr)
    assert "simulate_until True" in proc.stdout, (proc.stdout, proc.stderr)
    travel = float(re.search(r"^travel (\S+)$", proc.stdout, re.M).group(1))
    assert np.isfinite(travel)


LIBCOSIM_ABORT = "terminate called after throwing an instance of 'cosim::error'"


def libcosim_abort(proc) -> bool:
    """libcosimpy 0.0.6 turns an fmi2Error during initialization into a cosim::error thrown on
    a worker thread of libcosim that nothing catches: std::terminate, SIGABRT. Any FMU's
    fmi2Error does this (test_libcosimpy_aborts_on_any_fmi2error_in_initialization)."""
    return proc.returncode == -signal.SIGABRT and LIBCOSIM_ABORT in proc.stderr


def test_libcosimpy_reports_a_missing_module(libcosimpy, fmus, tmp_path):
    """The slave's package renamed: the import fails at fmi2Instantiate, which logs the reason
    with the pip line and gives libcosim a Broken instance (on NULL libcosimpy 0.0.6 crashes
    with SIGSEGV in add_local_slave); its first call, fmi2SetupExperiment, is fmi2Error with
    the same reason. libcosim reports both, then aborts itself (see libcosim_abort)."""
    fmu = fmus["swing_arm"]
    copy = tmp_path / "broken"
    shutil.copytree(fmu.dir, copy)
    packages = [p for p in (copy / "resources").iterdir()
                if p.is_dir() and p.name.startswith("suspension_fmu_")]
    assert packages
    for package in packages:
        package.rename(package.with_name(package.name + "_gone"))
    proc = run_cosim(zip_fmu(copy, tmp_path / "broken.fmu"), tmp_path)
    output = proc.stdout + proc.stderr
    assert f"fmi2Instantiate: Python module '{packages[0].name}' cannot be imported by the " \
        "Python this FMU runs in" in output, output
    assert f"-m pip install {packages[0].name}" in output
    assert "fmi2SetupExperiment refused: this instance could not start: Python module" in output
    assert "simulate_until True" not in proc.stdout
    assert proc.returncode != -signal.SIGSEGV, output[-3000:]
    if proc.returncode != 0:
        assert libcosim_abort(proc), (proc.returncode, output[-3000:])
        pytest.xfail("libcosimpy 0.0.6 aborts (std::terminate) on an fmi2Error during "
                     "initialization, after reporting it")


def test_libcosimpy_aborts_on_any_fmi2error_in_initialization(libcosimpy, copies, tmp_path):
    """Not the FMU's doing: a start value the FMU refuses (road.z = 1e9 m, fmi2SetReal ->
    fmi2Error with the limit) ends the same way in libcosimpy 0.0.6."""
    child = tmp_path / "refused.py"
    child.write_text(textwrap.dedent("""\
        import sys
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimSlave import CosimLocalSlave
        ex = CosimExecution.from_step_size(step_size=int(1e6))
        slave = ex.add_local_slave(CosimLocalSlave(fmu_path=sys.argv[1], instance_name="c"))
        names = {v.name.decode(): v.reference for v in ex.slave_variables(slave)}
        ex.real_initial_value(slave, names["road.z"], 1e9)
        print("simulate_until", ex.simulate_until(target_time=int(0.01 * 1e9)), flush=True)
        """))
    fmu_file = zip_fmu(copies["swing_arm"], tmp_path / "swing_arm.fmu")
    proc = subprocess.run([sys.executable, str(child), str(fmu_file)], env=clean_env(),
                          capture_output=True, text=True, timeout=300)
    assert "fmi2SetReal: road.z = 1e+09 m: above its maximum" in proc.stdout + proc.stderr
    if proc.returncode != 0:
        assert libcosim_abort(proc), (proc.returncode, proc.stderr[-3000:])
        pytest.xfail("libcosimpy 0.0.6 aborts on any fmi2Error during initialization")
