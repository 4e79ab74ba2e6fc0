"""The built FMUs run where Python and numpy are: no pythonfmu, no scipy, no project installed.

The fmpy side of the target matrix (tests/test_hosts.py is the C-host side). Each FMU is
simulated by `fmpy.simulate_fmu` over a 20 mm road step for 0.3 s, the chassis turning and the
rack moving (START_VALUES), in a child process:

- of the build's own environment (the reference);
- of a fresh venv of the same Python with only fmpy and numpy from PyPI: the child checks that
  pythonfmu and scipy cannot be imported there, before and after simulating, and its outputs
  must equal the reference's to 1e-12 of each output's peak;
- of a fresh venv of the oldest Python 3.9/3.10 on this machine with fmpy and numpy (another
  numpy and fmpy there: 2.0.2 and 0.3.21 for Python 3.9; measured 4e-14 of the peak, asserted
  to 1e-12 too).

And what the FMU carries for that: no copy of pythonfmu, a slave script that does not import
it, run-time requirements of numpy only, and a base class that speaks the binary's protocol.

The venvs are made once per session (pip needs PyPI; without it the tests skip and say why).
"""

import json
import os
import re
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

from conftest import MODEL_NAMES, ROOT
from test_portable_core import oldest_python

STOP_TIME = 0.3
# The road: 0 until STEP_TIME, STEP_HEIGHT from one 1 ms output step later. The FMU holds each
# input over a communication step, so it sees a step. The input's points lie on the 1 ms grid
# and are not a discontinuity, because fmpy versions treat those differently: 0.3.21 takes the
# left value at a time on a step, 0.3.32 the right one, and 0.3.32 adds a communication point at
# an input point off the grid.
STEP_TIME = 0.05
STEP_HEIGHT = 0.02  # m
# and the rest of the interface held with its rates from the start: a turning chassis whose
# roll rate grows, a wheel spinning up, a tyre force, a wheel load, a moving rack (steered)
START_VALUES = {"wheel.spin": 40.0, "wheel.spin_acc": 10.0, "chassis.vel.x": 12.0,
                "chassis.acc.y": 4.0, "chassis.angvel.z": 0.4, "chassis.angacc.x": 0.5,
                "chassis.pitch": -0.01, "tyre.Fx": 600.0, "wheel_load.force.y": 100.0}
START_STEERED = {"steering.rack_v": 0.05}

CHILD = textwrap.dedent('''
    """Simulate FMUs with fmpy over a road step; save the results; report what was importable."""
    import importlib.util
    import json
    import sys
    from pathlib import Path

    import fmpy
    import numpy as np

    job = json.loads(sys.argv[1])
    absent = ("pythonfmu", "scipy")

    def importable():
        return {name: importlib.util.find_spec(name) is not None for name in absent}

    report = {"python": list(sys.version_info[:3]), "numpy": np.__version__,
              "fmpy": fmpy.__version__, "importable_before": importable(), "results": {}}
    t, z = job["step_time"], job["step_height"]
    road = np.array([(0.0, 0.0), (t, 0.0), (t + 1e-3, z), (job["stop_time"], z)],
                    dtype=[("time", float), ("road.z", float)])
    out = Path(job["out"])
    for name, path in job["fmus"].items():
        result = fmpy.simulate_fmu(path, stop_time=job["stop_time"], output_interval=1e-3,
                                   input=road, start_values=job["start_values"][name])
        np.save(out / f"{name}.npy", result)
        report["results"][name] = str(out / f"{name}.npy")
    report["importable_after"] = importable()
    report["imported"] = sorted(m for m in sys.modules if m.split(".")[0] in absent)
    print(json.dumps(report))
''')


def run_child(python, fmus, out):
    """Run CHILD with `python` (isolated: no PYTHONPATH, no user site, not the current folder)."""
    out.mkdir(parents=True, exist_ok=True)
    job = {"fmus": {name: str(fmus[name].path) for name in MODEL_NAMES}, "out": str(out),
           "stop_time": STOP_TIME, "step_time": STEP_TIME, "step_height": STEP_HEIGHT,
           "start_values": {name: {**START_VALUES,
                                   **(START_STEERED if "steering.rack" in fmus[name].vr else {})}
                            for name in MODEL_NAMES}}
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    done = subprocess.run([str(python), "-I", "-c", CHILD, json.dumps(job)], capture_output=True,
                          text=True, timeout=300, cwd=out, env=env)
    assert done.returncode == 0, f"{python} exited with {done.returncode}:\n{done.stderr[-3000:]}"
    report = json.loads(done.stdout.strip().splitlines()[-1])
    report["results"] = {name: np.load(path) for name, path in report["results"].items()}
    return report


def fresh_venv(base_python, folder, packages):
    """A venv of `base_python` with `packages` from PyPI; skips the test if that fails."""
    made = subprocess.run([str(base_python), "-m", "venv", str(folder)], capture_output=True,
                          text=True, timeout=120)
    if made.returncode != 0:
        pytest.skip(f"{base_python} -m venv failed: {made.stderr.strip()[-500:]}")
    python = folder / "bin" / "python"
    env = dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1")
    try:
        pip = subprocess.run([str(python), "-m", "pip", "install", "-q", "--only-binary=:all:", *packages],
                             capture_output=True, text=True, timeout=300, env=env)
    except subprocess.TimeoutExpired:
        pytest.skip(f"pip install {' '.join(packages)} into a {base_python} venv took over 300 s")
    if pip.returncode != 0:
        pytest.skip(f"pip cannot install {' '.join(packages)} for {base_python}: {pip.stderr.strip()[-500:]}")
    return python


def base_python():
    """The interpreter the build venv was made from (a venv of a venv would be one of it anyway)."""
    name = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    for folder in (sys.base_prefix, sys.base_exec_prefix):
        candidate = os.path.join(folder, "bin", name)
        if os.path.exists(candidate):
            return candidate
    return sys.executable


@pytest.fixture(scope="session")
def reference(fmus, tmp_path_factory):
    """The results in the build's own environment."""
    return run_child(sys.executable, fmus, tmp_path_factory.mktemp("portable_reference"))


@pytest.fixture(scope="session")
def fresh_python(tmp_path_factory):
    """A venv of the build's Python with fmpy (the build's version, so that only the FMU's
    environment differs) and numpy, nothing else."""
    import fmpy

    folder = tmp_path_factory.mktemp("fresh_venv")
    return fresh_venv(base_python(), folder, [f"fmpy=={fmpy.__version__}", "numpy>=1.21"])


@pytest.fixture(scope="session")
def oldest_fresh_python(tmp_path_factory):
    exe, version = oldest_python()
    if exe is None:
        pytest.skip(f"no Python 3.9 or 3.10 interpreter on this machine (found {version})")
    folder = tmp_path_factory.mktemp(f"fresh_venv_python{version[0]}.{version[1]}")
    return fresh_venv(exe, folder, ["fmpy", "numpy>=1.21"]), version


def assert_same_outputs(results, reference, rtol):
    for name in MODEL_NAMES:
        got, ref = results[name], reference[name]
        assert got.dtype.names == ref.dtype.names, name
        assert len(got) == len(ref) and np.array_equal(got["time"], ref["time"]), name
        travel = ref["travel"]
        assert travel.max() - travel.min() > 1e-3, f"{name}: the road step did not move the wheel"
        for column in ref.dtype.names[1:]:
            peak = np.abs(ref[column]).max()
            error = np.abs(got[column] - ref[column]).max()
            assert error <= rtol * peak, f"{name} {column}: {error:.3g} off, peak {peak:.3g}"


def assert_without_pythonfmu_and_scipy(report):
    for key in ("importable_before", "importable_after"):
        assert report[key] == {"pythonfmu": False, "scipy": False}, f"{key}: {report[key]}"
    assert report["imported"] == []


def test_the_reference_has_every_output(reference, fmus):
    for name in MODEL_NAMES:
        names = set(reference["results"][name].dtype.names)
        assert set(fmus[name].outputs) <= names, name


def test_fmus_run_with_fmpy_and_numpy_only(fresh_python, reference, fmus):
    report = run_child(fresh_python, fmus, fresh_python.parents[1] / "results")
    assert report["python"][:2] == list(sys.version_info[:2])
    assert_without_pythonfmu_and_scipy(report)
    assert_same_outputs(report["results"], reference["results"], rtol=1e-12)


def test_fmus_run_on_the_oldest_python(oldest_fresh_python, reference, fmus):
    python, version = oldest_fresh_python
    report = run_child(python, fmus, python.parents[1] / "results")
    assert tuple(report["python"][:2]) == version
    assert_without_pythonfmu_and_scipy(report)
    assert_same_outputs(report["results"], reference["results"], rtol=1e-12)


# -- what the FMU carries ----------------------------------------------------------------------

def test_the_fmu_carries_no_pythonfmu_and_requires_numpy_only(fmus):
    for name in MODEL_NAMES:
        with zipfile.ZipFile(fmus[name].path) as archive:
            files = archive.namelist()
            module = archive.read("resources/slavemodule.txt").decode()
            script = archive.read(f"resources/{module}.py").decode()
            requirements = archive.read("resources/requirements.txt").decode()
        assert not [f for f in files if "pythonfmu/" in f], name
        assert re.fullmatch(rf"{name}_[0-9a-f]{{10}}", module), module
        assert "pythonfmu" not in script, name
        assert requirements.split() == ["numpy>=1.21,<3"], requirements
        adapter = [f for f in files if f.endswith("/fmi2slave.py")]
        assert len(adapter) == 1 and adapter[0].startswith("resources/suspension_fmu_"), adapter
        for binary in ("binaries/linux64/%s.so", "binaries/linux64/%s_pythonfmu.so",
                       "binaries/win64/%s.dll"):
            assert binary % fmus[name].id in files, (name, binary)


def test_the_base_class_speaks_the_binary_protocol():
    """What pythonfmu 0.7.0's binary relies on (src/pythonfmu/PySlaveInstance.cpp)."""
    from suspension_fmu import fmi2slave
    from suspension_fmu.slave import SuspensionSlave

    # findClass(): a class in the MRO whose repr ends in ".Fmi2Slave'", below the chosen class
    pattern = re.compile(r"<class '[^']+\.([^']+)'")
    matches = [pattern.search(repr(c)) for c in SuspensionSlave.__mro__[1:]]
    assert "Fmi2Slave" in [m.group(1) for m in matches if m]

    slave = fmi2slave.Fmi2Slave(instance_name="a", resources="/r", logger=12345, visible=1)
    queue = slave._get_log_queue()
    slave.log("refused", fmi2slave.ERROR)
    slave.log("fine")
    slave.log("odd", fmi2slave.PENDING, category="custom")
    assert queue is slave._get_log_queue()  # the binary keeps the first list it got
    assert [(m.status, m.category, m.msg) for m in queue] == [
        (3, "logStatusError", "refused"), (0, "logAll", "fine"), (5, "custom", "odd")]
    assert all(type(m.status) is int for m in queue)
    for method in ("setup_experiment", "enter_initialization_mode", "exit_initialization_mode",
                   "do_step", "terminate", "get_real", "set_real", "get_integer", "set_integer",
                   "get_boolean", "set_boolean", "get_string", "set_string", "_get_fmu_state",
                   "_set_fmu_state", "_fmu_state_to_bytes", "_fmu_state_from_bytes"):
        assert callable(getattr(SuspensionSlave, method)), method


def test_the_adapter_imports_no_pythonfmu():
    """slave.py and fmi2slave.py, in a child where pythonfmu cannot be imported."""
    code = textwrap.dedent('''
        import sys
        sys.modules["pythonfmu"] = None  # any import of it fails
        sys.path.insert(0, sys.argv[1])
        import suspension_fmu.slave, suspension_fmu.fmi2slave, suspension_fmu.interface
        print("ok")
    ''')
    from conftest import ROOT

    done = subprocess.run([sys.executable, "-c", code, str(ROOT / "fmu_src")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def _glibc_versions(library):
    dump = subprocess.run(["objdump", "-T", str(library)], capture_output=True, text=True, check=True).stdout
    return {tuple(int(p) for p in v.split(".")) for v in re.findall(r"GLIBC_([0-9.]+)\)?\s", dump)}


def test_the_shim_loads_on_glibc_2_17(fmus):
    """A target older than the build machine (the build's glibc 2.36 moved dlopen & co. into
    libc under version 2.34): the shim asks for no glibc symbol version newer than 2.17, and
    names libdl and libpthread, where an old glibc keeps those symbols (shim.h)."""
    for name in ("swing_arm", "hmmwv_front"):
        fmu = fmus[name]
        library = fmu.dir / "binaries" / "linux64" / f"{fmu.id}.so"
        newest = max(_glibc_versions(library))
        needed = set(re.findall(r"\(NEEDED\)\s+Shared library: \[(\S+)\]",
                                subprocess.run(["readelf", "-d", str(library)], capture_output=True,
                                               text=True, check=True).stdout))
        print(f"\n{name}: newest glibc symbol version {'.'.join(map(str, newest))}, needs {sorted(needed)}")
        assert newest <= (2, 17)
        assert {"libdl.so.2", "libpthread.so.0", "libc.so.6"} <= needed


def test_the_build_takes_the_installed_pythonfmu_binaries_when_a_vendored_copy_shadows_it(tmp_path):
    """A process that has run a pythonfmu-built FMU has that FMU's vendored pythonfmu (no
    binaries) first on sys.path; building there must still find the installed binaries."""
    shadow = tmp_path / "resources" / "pythonfmu"
    (shadow / "resources" / "binaries" / "linux64").mkdir(parents=True)
    (shadow / "__init__.py").write_text("")
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(tmp_path / 'resources')!r})
        import pythonfmu
        assert pythonfmu.__file__.startswith({str(shadow)!r}), pythonfmu.__file__
        from suspension_fmu.build import pythonfmu_binaries
        print(pythonfmu_binaries()[0][1])
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT / "fmu_src")))
    assert out.returncode == 0, out.stderr
    assert "site-packages" in out.stdout and str(shadow) not in out.stdout
