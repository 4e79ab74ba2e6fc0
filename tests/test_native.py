"""Tests of the native shim (suspension_fmu.native) with throwaway pythonfmu slaves.

The slaves are generated here, not the project's suspension slave. The plain C master
tests/host/fmi_host.c is compiled into a temporary folder and run without LD_PRELOAD or
PYTHONPATH; fmpy runs the same FMUs inside this Python process.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

CC = os.environ.get("CC", "cc")
if shutil.which(CC) is None:
    pytest.skip(f"no C compiler ('{CC}') to build the FMU shim and the C host",
                allow_module_level=True)

try:
    import suspension_fmu.native  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fmu_src"))

from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from pythonfmu import FmuBuilder  # noqa: E402

from suspension_fmu.native import ENV_FILE_NAME, install_shim  # noqa: E402

HOST_SOURCE = Path(__file__).resolve().parent / "host" / "fmi_host.c"

# A slave with an input u, a parameter k and an output y; numpy in every step; an fmi2Error
# log (with '%' characters, which must not be taken as a format) when u is NaN.
SLAVE_TEMPLATE = '''
import math

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class {name}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.k = 2.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(
            Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        )
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if math.isnan(self.u):
            self.log(f"{name}: input u is NaN at t={{current_time}} (100% invalid, %s %d)",
                     Fmi2Status.error)
            return True
        self.y = float(self.y + step_size * {expression})
        return True
'''

SLAVES = {
    "A": ("NativeTestA", "native_test_slave_a", "np.tanh(self.k * self.u - self.y)"),
    "B": ("NativeTestB", "native_test_slave_b", "np.sin(self.k * self.u + self.y)"),
}

U, K = 0.7, 1.5
STOP, STEP = 0.5, 0.01
VR_U, VR_K, VR_Y = 0, 1, 2


class Fmu:
    """An unzipped FMU with the shim installed."""

    def __init__(self, directory: Path, model_identifier: str):
        self.dir = directory
        self.id = model_identifier
        self.guid = read_model_description(str(directory)).guid


def shim_interface(directory: Path) -> dict:
    """install_shim's guid and real_variables of a pythonfmu FMU (only Real variables here)."""
    md = read_model_description(str(directory))
    return {"guid": md.guid, "real_variables": len(md.modelVariables)}


def build_fmu(workdir: Path, key: str) -> Fmu:
    """Build one throwaway slave with pythonfmu, unzip it, install the shim."""
    name, module, expression = SLAVES[key]
    src = workdir / "src" / key
    src.mkdir(parents=True)
    script = src / f"{module}.py"
    script.write_text(SLAVE_TEMPLATE.format(name=name, expression=expression))
    saved_path = list(sys.path)
    try:
        fmu_file = FmuBuilder.build_FMU(script, dest=workdir)
    finally:
        sys.path[:] = saved_path
        sys.modules.pop(module, None)
    directory = workdir / name
    with zipfile.ZipFile(fmu_file) as archive:
        archive.extractall(directory)
    install_shim(directory, name, **shim_interface(directory))
    return Fmu(directory, name)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """Two FMUs, the C host, and a clean environment for it."""
    workdir = tmp_path_factory.mktemp("native")
    fmus = {key: build_fmu(workdir, key) for key in SLAVES}
    host = workdir / "fmi_host"
    subprocess.run(
        [CC, "-std=c11", "-O2", "-Wall", "-o", str(host),
         str(HOST_SOURCE), "-ldl"],
        check=True,
    )
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "LD_LIBRARY_PATH")}
    return {"dir": workdir, "fmus": fmus, "host": host, "env": env}


def run_host(work, fmu: Fmu, out: Path, *args: str, options=()):
    """Run the C host on `fmu`; return the CompletedProcess."""
    command = [str(work["host"]), *options, str(fmu.dir), fmu.id, fmu.guid, str(STOP), str(STEP),
               str(out), *args]
    return subprocess.run(command, env=work["env"], capture_output=True, text=True, timeout=60)


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.array([[float(v) for v in line.split(",")] for line in lines[1:]])


def fmpy_result(fmu: Fmu, fmu_dir: Path | None = None) -> np.ndarray:
    result = simulate_fmu(str(fmu_dir or fmu.dir), start_values={"u": U, "k": K}, output=["y"],
                          output_interval=STEP, stop_time=STOP)
    return np.column_stack([result["time"], result["y"]])


def test_install_shim_layout(work):
    fmu = work["fmus"]["A"]
    linux64 = fmu.dir / "binaries" / "linux64"
    assert (linux64 / f"{fmu.id}_pythonfmu.so").is_file()
    assert (fmu.dir / "binaries" / "win64" / f"{fmu.id}.dll").is_file()
    nm = subprocess.run(["nm", "-D", "--defined-only", str(linux64 / f"{fmu.id}.so")],
                        capture_output=True, text=True)
    if nm.returncode == 0:
        exported = {line.split()[-1] for line in nm.stdout.splitlines()}
        assert {"fmi2Instantiate", "fmi2DoStep", "fmi2GetStringStatus"} <= exported
        assert not any(s.startswith("Py") for s in exported)
    env = (fmu.dir / "resources" / ENV_FILE_NAME).read_text().splitlines()
    assert f"real_binary=binaries/linux64/{fmu.id}_pythonfmu.so" in env
    assert "format=2" in env
    assert f"executable={sys.executable}" in env  # the second Python the shim tries
    assert any(line.startswith("libpython=") for line in env)
    assert not any(line.startswith(("path=", "site=", "home=")) for line in env)  # format 1


def test_install_shim_is_reproducible(work, tmp_path):
    fmu = work["fmus"]["A"]
    copy = tmp_path / "copy"
    shutil.copytree(fmu.dir, copy)
    install_shim(copy, fmu.id, **shim_interface(copy))  # again, on an already shimmed folder
    linux64 = "binaries/linux64"
    assert (copy / linux64 / f"{fmu.id}.so").read_bytes() == \
        (fmu.dir / linux64 / f"{fmu.id}.so").read_bytes()
    assert (copy / linux64 / f"{fmu.id}_pythonfmu.so").read_bytes() == \
        (fmu.dir / linux64 / f"{fmu.id}_pythonfmu.so").read_bytes()


def test_install_shim_without_compiler(work, tmp_path, monkeypatch):
    copy = tmp_path / "copy"
    shutil.copytree(work["fmus"]["A"].dir, copy)
    monkeypatch.setenv("CC", "no-such-compiler-h1")
    with pytest.raises(RuntimeError, match="C compiler 'no-such-compiler-h1' not found"):
        install_shim(copy, work["fmus"]["A"].id, **shim_interface(copy))


def test_install_shim_without_libpython(work, tmp_path, monkeypatch):
    """A build interpreter without a shared libpython is no obstacle: it is only one of the
    Pythons the shim tries on the target (it says so then, see tests/test_hosts.py)."""
    import suspension_fmu.native as native

    copy = tmp_path / "copy"
    shutil.copytree(work["fmus"]["A"].dir, copy)
    monkeypatch.setattr(native.sysconfig, "get_config_var", lambda name: None)
    monkeypatch.setattr(native.sys, "base_prefix", str(tmp_path / "nowhere"))
    with pytest.raises(RuntimeError, match="no shared libpython"):
        native.find_libpython()
    install_shim(copy, work["fmus"]["A"].id, **shim_interface(copy))
    env = (copy / "resources" / ENV_FILE_NAME).read_text().splitlines()
    assert "libpython=" in env


@pytest.mark.parametrize("keep_loaded", [False, True], ids=["dlclose", "no-dlclose"])
def test_c_host_matches_fmpy(work, tmp_path, keep_loaded):
    fmu = work["fmus"]["A"]
    out = tmp_path / "out.csv"
    options = ["-o", str(VR_Y)] + (["-k"] if keep_loaded else [])
    proc = run_host(work, fmu, out, f"{VR_U}={U}", f"{VR_K}={K}", options=options)
    assert proc.returncode == 0, proc.stderr
    header, values = read_csv(out)
    assert header == ["time", str(VR_Y)]
    expected = fmpy_result(fmu)
    assert values.shape == expected.shape
    np.testing.assert_allclose(values[:, 0], expected[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(values[:, 1], expected[:, 1])
    assert values[-1, 1] != 0.0


def test_fmpy_shim_matches_stock_binary(work, tmp_path):
    """Inside a Python host the shim changes nothing: same results as pythonfmu's binary."""
    fmu = work["fmus"]["A"]
    stock = tmp_path / "stock"
    shutil.copytree(fmu.dir, stock)
    linux64 = stock / "binaries" / "linux64"
    (linux64 / f"{fmu.id}.so").unlink()
    (linux64 / f"{fmu.id}_pythonfmu.so").rename(linux64 / f"{fmu.id}.so")
    np.testing.assert_array_equal(fmpy_result(fmu), fmpy_result(fmu, stock))


def test_nan_input_is_fmi2error_in_fmpy_then_reset(work, capfd):
    fmu = work["fmus"]["A"]
    slave = FMU2Slave(guid=fmu.guid, unzipDirectory=str(fmu.dir), modelIdentifier=fmu.id,
                      instanceName="nan_test")
    slave.instantiate()

    def initialize(u):
        slave.setupExperiment(startTime=0.0)
        slave.setReal([VR_U, VR_K], [u, K])
        slave.enterInitializationMode()
        slave.exitInitializationMode()

    initialize(math.nan)
    with pytest.raises(FMICallException) as info:
        slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP)
    assert info.value.status == 3  # fmi2Error
    assert "fmi2DoStep" in str(info.value)
    assert "NativeTestA: input u is NaN at t=0.0 (100% invalid, %s %d)" in capfd.readouterr().out

    slave.reset()
    initialize(U)
    n = round(STOP / STEP)
    for i in range(n):
        t, t_next = i * STEP, (i + 1) * STEP
        slave.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
    y = slave.getReal([VR_Y])[0]
    slave.terminate()
    slave.freeInstance()
    assert y == fmpy_result(fmu)[-1, 1]


def test_nan_input_is_fmi2error_in_c_host_then_reset(work, tmp_path):
    fmu = work["fmus"]["A"]
    out = tmp_path / "out.csv"
    proc = run_host(work, fmu, out, f"{VR_U}=nan", f"{VR_K}={K}", options=["-o", str(VR_Y)])
    assert proc.returncode == 2, proc.stderr  # no re-run requested: the error is the result
    assert "CALL fmi2DoStep inst0 returned fmi2Error" in proc.stderr

    proc = run_host(work, fmu, out, f"{VR_U}=nan", f"{VR_K}={K}",
                    options=["-o", str(VR_Y), "-r", f"{VR_U}={U}"])
    assert proc.returncode == 0, proc.stderr
    assert ("LOG inst0 fmi2Error [logStatusError] NativeTestA: input u is NaN at t=0.0 "
            "(100% invalid, %s %d)") in proc.stderr
    assert "CALL fmi2DoStep inst0 returned fmi2Error" in proc.stderr
    assert "RESET all instances" in proc.stderr
    _, values = read_csv(out)
    np.testing.assert_array_equal(values[:, 1], fmpy_result(fmu)[:, 1])


@pytest.mark.parametrize("keep_loaded", [False, True], ids=["dlclose", "no-dlclose"])
def test_two_fmus_two_instances_in_one_c_process(work, tmp_path, keep_loaded):
    a, b = work["fmus"]["A"], work["fmus"]["B"]
    out = tmp_path / "out.csv"
    options = ["-o", str(VR_Y), "-n", "2", "-f", f"{b.dir}:{b.id}:{b.guid}"]
    proc = run_host(work, a, out, f"{VR_U}={U}", f"{VR_K}={K}",
                    options=options + (["-k"] if keep_loaded else []))
    assert proc.returncode == 0, proc.stderr
    header, values = read_csv(out)
    assert header == ["time", "0:2", "1:2", "2:2", "3:2"]
    ya, yb = fmpy_result(a)[:, 1], fmpy_result(b)[:, 1]
    assert not np.array_equal(ya, yb)
    for column, expected in zip(range(1, 5), (ya, ya, yb, yb)):
        np.testing.assert_array_equal(values[:, column], expected)


def test_two_fmus_two_instances_in_fmpy(work):
    a, b = work["fmus"]["A"], work["fmus"]["B"]
    slaves = []
    for fmu, name in ((a, "a0"), (a, "a1"), (b, "b0")):
        slave = FMU2Slave(guid=fmu.guid, unzipDirectory=str(fmu.dir), modelIdentifier=fmu.id,
                          instanceName=name)
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        slave.setReal([VR_U, VR_K], [U, K])
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slaves.append(slave)
    for i in range(round(STOP / STEP)):
        t, t_next = i * STEP, (i + 1) * STEP  # the communication points fmpy uses
        for slave in slaves:
            slave.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
    y = [slave.getReal([VR_Y])[0] for slave in slaves]
    for slave in slaves:
        slave.terminate()
        slave.freeInstance()
    assert y == [fmpy_result(a)[-1, 1]] * 2 + [fmpy_result(b)[-1, 1]]


def test_missing_module_gives_clear_message_and_broken_instance(work, tmp_path):
    """A slave that cannot be imported: fmi2Instantiate logs why and returns a Broken instance
    (not NULL: masters that do not check for NULL stay alive), whose every call is fmi2Error
    with the same reason."""
    fmu = work["fmus"]["A"]
    broken = tmp_path / "broken"
    shutil.copytree(fmu.dir, broken)
    script = broken / "resources" / f"{SLAVES['A'][1]}.py"
    script.write_text("import missing_module_h1_xyz.sub\n" + script.read_text())
    proc = run_host(work, Fmu(broken, fmu.id), tmp_path / "out.csv", options=["-o", str(VR_Y)])
    assert proc.returncode == 2, proc.stderr  # an fmi2Error, not a crash
    assert "LOG inst0 fmi2Error [logStatusError] fmi2Instantiate: Python module " \
        "'missing_module_h1_xyz' cannot be imported" in proc.stderr
    assert "-m pip install missing_module_h1_xyz " in proc.stderr
    assert "CALL fmi2Instantiate inst0 returned NULL" not in proc.stderr
    assert ("fmi2SetupExperiment refused: this instance could not start: Python module "
            "'missing_module_h1_xyz' cannot be imported") in proc.stderr
    assert "CALL fmi2SetupExperiment inst0 returned fmi2Error" in proc.stderr
    assert "fmi_host: done, exit status 2" in proc.stderr


# -- Regression: pythonfmu 0.7.0 drops a reference to the slave module's __dict__ ---------------
#
# Its fmi2Instantiate Py_DECREFs the borrowed PyModule_GetDict() of the module named in
# resources/slavemodule.txt. A script that defines no function (like the project's generated
# slave script) leaves the module as the dict's only owner, so the dict was freed at the first
# fmi2Instantiate: a second instance crashed, and NaN -> fmi2Error -> fmi2Reset -> init ended in
# SIGSEGV at interpreter exit. The shim gives pythonfmu the reference it releases
# (pin_slave_globals in fmi2_shim.c).

THIN_SCRIPT = '''"""No function here: only the module refers to this module's globals."""

from pythonfmu import Fmi2Slave

from native_test_thin_impl import ThinBase


class NativeTestThin(ThinBase, Fmi2Slave):
    """A slave whose code lives in another module (as in build.py's generated script)."""
'''

THIN_IMPL = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class ThinBase(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.k = 2.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(
            Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        )
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if math.isnan(self.u):
            self.log(f"thin: input u is NaN at t={current_time}", Fmi2Status.error)
            return True
        self.y = float(self.y + step_size * math.tanh(self.k * self.u - self.y))
        return True
'''

# Run in a child process: the failure is a crash at interpreter exit.
THIN_CHILD = '''
import math, sys
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

fmu_dir, U, K, STOP, STEP = sys.argv[1], *map(float, sys.argv[2:6])
md = read_model_description(fmu_dir)
module = open(fmu_dir + "/resources/slavemodule.txt").readline().strip()
slaves, results = [], []
for name in ("thin0", "thin1"):  # two instances of one FMU, both alive
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmu_dir,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    s.instantiate()
    slaves.append(s)
for s in slaves:
    s.setupExperiment(startTime=0.0)
    s.setReal([0, 1], [math.nan, K])
    s.enterInitializationMode()
    s.exitInitializationMode()
    try:
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP)
        sys.exit("no fmi2Error for u = NaN")
    except FMICallException as e:
        assert e.status == 3, e.status
    s.reset()
    s.setupExperiment(startTime=0.0)
    s.setReal([0, 1], [U, K])
    s.enterInitializationMode()
    s.exitInitializationMode()
    for i in range(round(STOP / STEP)):
        s.doStep(currentCommunicationPoint=i * STEP, communicationStepSize=STEP)
    results.append(s.getReal([2])[0])
    s.terminate()
for s in slaves:
    s.freeInstance()
# the module alone owns its globals: getrefcount = module + argument
print("refcount", sys.getrefcount(sys.modules[module].__dict__))
print("y", *results, flush=True)
'''


@pytest.fixture(scope="module")
def thin_fmu(work):
    """An FMU whose slave script defines no function (the project's layout)."""
    src = work["dir"] / "src" / "thin"
    src.mkdir(parents=True)
    script = src / "native_test_thin.py"
    script.write_text(THIN_SCRIPT)
    impl = src / "native_test_thin_impl.py"
    impl.write_text(THIN_IMPL)
    saved_path = list(sys.path)
    try:
        sys.path.insert(0, str(src))
        fmu_file = FmuBuilder.build_FMU(script, dest=work["dir"], project_files=[impl])
    finally:
        sys.path[:] = saved_path
        for module in ("native_test_thin", "native_test_thin_impl"):
            sys.modules.pop(module, None)
    directory = work["dir"] / "NativeTestThin"
    with zipfile.ZipFile(fmu_file) as archive:
        archive.extractall(directory)
    install_shim(directory, "NativeTestThin", **shim_interface(directory))
    return Fmu(directory, "NativeTestThin")


def test_module_globals_survive_instantiate_reset_and_exit_in_python(work, thin_fmu, tmp_path):
    child = tmp_path / "child.py"
    child.write_text(THIN_CHILD)
    proc = subprocess.run([sys.executable, str(child), str(thin_fmu.dir), str(U), str(K),
                           str(STOP), str(STEP)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr)  # -11: SIGSEGV
    lines = dict(line.split(" ", 1) for line in proc.stdout.splitlines() if " " in line)
    assert lines["refcount"] == "2", proc.stdout
    y0, y1 = map(float, lines["y"].split())
    assert y0 == y1 != 0.0


def test_module_globals_survive_instantiate_reset_and_exit_in_c_host(work, thin_fmu, tmp_path):
    """The same in a host without Python: the shim initialised Python, pins the globals and
    runs Py_FinalizeEx at exit. (Without the fix this run happened to survive: the freed dict's
    memory was reused by another dict; the Python-host test above is the one that crashed.)"""
    out = tmp_path / "out.csv"
    proc = run_host(work, thin_fmu, out, f"{VR_U}=nan", f"{VR_K}={K}",
                    options=["-o", str(VR_Y), "-n", "2", "-r", f"{VR_U}={U}"])
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    assert "RESET all instances" in proc.stderr
    assert "fmi_host: done, exit status 0" in proc.stderr
    _, values = read_csv(out)
    np.testing.assert_array_equal(values[:, 1], values[:, 2])
    assert values[-1, 1] != 0.0
