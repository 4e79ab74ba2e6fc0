"""The native FMU's win64 binary (cross-compiled with mingw-w64) against its linux64 one.

The same C sources are compiled twice by `build_fmu(runtime="native")` when Debian's
gcc-mingw-w64-x86-64 is installed. Checked here: the DLL imports nothing but the Windows C
runtime and KERNEL32 and exports the same FMI functions as the .so; under Wine, the plain C
host (tests/host/fmi_host.c, cross-compiled too) drives it through a bump, a moving rack and a
refused road, and gets the Linux build's numbers (to the last bits the two C runtimes' sin,
cos, asin and atan2 differ by: 1e-12 of each output's peak, the project's agreement rule) and
the very same messages.

Skipped without mingw-w64 or Wine unless REQUIRE_WIN64=1 (CI installs both).
"""

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import MODELS, ROOT, _tables
from fmu_helpers import unpack

REQUIRED = os.environ.get("REQUIRE_WIN64") == "1"
MINGW = shutil.which("x86_64-w64-mingw32-gcc")
WINE = next((p for p in ("/usr/lib/wine/wine64", shutil.which("wine64") or "", shutil.which("wine") or "")
             if p and os.access(p, os.X_OK)), None)
HOST = ROOT / "tests" / "host" / "fmi_host.c"


def need(tool, what):
    if tool is None:
        if REQUIRED:
            pytest.fail(f"{what} is not installed and REQUIRE_WIN64=1")
        pytest.skip(f"{what} is not installed")


@pytest.fixture(scope="module")
def native(tmp_path_factory):
    need(MINGW, "mingw-w64 (x86_64-w64-mingw32-gcc)")
    from suspension_fmu.build import build_fmu
    out = tmp_path_factory.mktemp("win64")
    result = {}
    for name in ("swing_arm", "hmmwv_front"):
        fmu = build_fmu(MODELS / f"{name}.toml", out / "dist", progress=lambda *a: None,
                        nodes=_tables(name).nodes, runtime="native")
        result[name] = unpack(fmu, out / "unzipped" / name)
    return result


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    """(linux host, win64 host .exe) compiled from the one source."""
    need(MINGW, "mingw-w64 (x86_64-w64-mingw32-gcc)")
    out = tmp_path_factory.mktemp("hosts")
    linux, exe = out / "fmi_host", out / "fmi_host.exe"
    subprocess.run(["cc", "-std=c11", "-O2", "-o", str(linux), str(HOST), "-ldl", "-lm"], check=True)
    subprocess.run([MINGW, "-std=c11", "-O2", "-D__USE_MINGW_ANSI_STDIO=1", "-o", str(exe), str(HOST),
                    "-static", "-lm", "-lpthread"], check=True)
    return linux, exe


def test_the_dll_needs_only_the_windows_c_runtime_and_exports_the_fmi_api(native):
    for fmu in native.values():
        dll = fmu.dir / "binaries" / "win64" / f"{fmu.id}.dll"
        so = fmu.dir / "binaries" / "linux64" / f"{fmu.id}.so"
        dump = subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(dll)], capture_output=True,
                              text=True, check=True).stdout
        imports = set(re.findall(r"DLL Name: (\S+)", dump))
        assert imports == {"KERNEL32.dll", "msvcrt.dll"}, imports
        exported = set(re.findall(r"\]\s+(fmi2\w+)", dump))
        symbols = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True,
                                 text=True, check=True).stdout
        linux = {line.split()[-1] for line in symbols.splitlines() if " T " in line}
        assert exported == linux and len(exported) == 34


def _inputs(fmu, path, columns, n, h):
    """An fmi_host input file: `columns` {name: f(t)} per step."""
    vrs = [fmu.vr[name] for name in columns]
    t = np.arange(n) * h
    with open(path, "w") as f:
        f.write("time," + ",".join(map(str, vrs)) + "\n")
        for k, tk in enumerate(t):
            f.write(f"{float(tk)!r}," + ",".join(repr(float(fn(tk))) for fn in columns.values()) + "\n")


def _run(host, fmu, inputs, outputs, stop, h, wine=False, extra=()):
    folder, csv = fmu.dir, fmu.dir.parent / f"{fmu.id}_{'win' if wine else 'linux'}.csv"
    z = (lambda p: "Z:" + str(p)) if wine else str
    command = [str(host), "-i", z(inputs), "-o", ",".join(str(fmu.vr[n]) for n in outputs),
               z(folder), fmu.id, fmu.guid, repr(stop), repr(h), z(csv), *extra]
    env = dict(os.environ, WINEPREFIX=str(folder.parent / "wineprefix"), WINEDEBUG="-all")
    result = subprocess.run(([WINE] if wine else []) + command, capture_output=True, text=True,
                            env=env, timeout=600)
    logs = [line.strip() for line in result.stderr.splitlines() if line.startswith(("LOG", "CALL"))]
    return np.genfromtxt(csv, delimiter=",", skip_header=1), logs


CASES = {
    "swing_arm": {"road.z": lambda t: 0.05 * np.sin(np.pi * (t - 0.1) / 0.1) ** 2 if 0.1 < t < 0.2 else 0.0},
    "hmmwv_front": {"road.z": lambda t: 0.03 * np.sin(np.pi * (t - 0.1) / 0.1) ** 2 if 0.1 < t < 0.2 else 0.0,
                    "steering.rack": lambda t: 0.02 * np.sin(2 * np.pi * t),
                    "steering.rack_v": lambda t: 0.04 * np.pi * np.cos(2 * np.pi * t),
                    "wheel.spin": lambda t: 30.0},
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_under_wine_the_dll_gives_the_linux_numbers(native, hosts, name, tmp_path):
    need(WINE, "Wine (wine64)")
    fmu = native[name]
    inputs = tmp_path / "inputs.csv"
    h, stop = 1e-3, 0.4
    _inputs(fmu, inputs, CASES[name], int(stop / h) + 1, h)
    outputs = [n for n in fmu.outputs if n.endswith((".force.z", ".moment.x"))] + ["travel", "toe", "camber",
                                                                                      "wheel.pos.z"]
    linux, linux_log = _run(hosts[0], fmu, inputs, outputs, stop, h)
    win, win_log = _run(hosts[1], fmu, inputs, outputs, stop, h, wine=True)
    assert linux.shape == win.shape == (int(stop / h) + 1, len(outputs) + 1)
    peak = np.maximum(np.abs(linux).max(axis=0), 1e-300)
    relative = (np.abs(win - linux).max(axis=0) / peak)[1:]
    print(f"\n{name}: {len(outputs)} outputs x {len(linux)} rows, win64 under Wine against linux64: "
          f"largest difference {relative.max():.1e} of peak, {np.mean(win == linux):.4f} of the values "
          "bit-identical")
    assert np.ptp(linux[:, 1 + outputs.index("travel")]) > 0.01  # the bump moved the wheel
    assert np.array_equal(linux[:, 0], win[:, 0])
    assert relative.max() < 1e-12, dict(zip(outputs, relative))
    assert linux_log == win_log == []


def test_under_wine_a_refused_road_gives_the_same_message(native, hosts, tmp_path):
    need(WINE, "Wine (wine64)")
    fmu = native["swing_arm"]
    inputs = tmp_path / "inputs.csv"
    _inputs(fmu, inputs, {"road.z": lambda t: 0.0 if t < 0.05 else 0.6}, 101, 1e-3)
    _, linux_log = _run(hosts[0], fmu, inputs, ["travel"], 0.1, 1e-3)
    _, win_log = _run(hosts[1], fmu, inputs, ["travel"], 0.1, 1e-3, wine=True)
    refused = [line for line in linux_log if "fmi2Error" in line]
    assert refused and "beyond the reach of the mechanism" in refused[0], linux_log
    assert win_log == linux_log
