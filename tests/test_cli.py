"""The command line `suspension-fmu` (fmu_src/suspension_fmu/cli.py), run as users run it: in a
child process (`python -m suspension_fmu.cli`, what the console script calls), reading only
its exit status, its output and the files it writes.

One swing_arm FMU is built through the CLI and once more through build_fmu.py (the same bytes),
simulated on cases/bump_50mm.csv and checked; a copy with a wrong GUID in its
modelDescription.xml must fail the check. A user's mistake gives one "error:" line, exit
status 1 and no traceback.
"""

import math
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "swing_arm.toml"
CASE = ROOT / "cases" / "bump_50mm.csv"
COMMANDS = ("build", "simulate", "cases", "check", "report")


def cli(*args, cwd=None, timeout=300):
    """`suspension-fmu ARGS` in a child process: the CompletedProcess (text output)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT / "fmu_src"), *filter(None, [os.environ.get("PYTHONPATH")])]))
    return subprocess.run([sys.executable, "-m", "suspension_fmu.cli", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=timeout)


def assert_user_error(proc, *words):
    """Exit status 1, one line "error: ..." on stderr naming `words`, no traceback."""
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def fmu(work):
    """swing_arm.fmu built by `suspension-fmu build`."""
    proc = cli("build", MODEL, "--dist", work / "dist")
    assert proc.returncode == 0, proc.stderr
    assert "swing_arm: solving kinematic tables" in proc.stdout
    path = work / "dist" / "swing_arm.fmu"
    assert f"swing_arm: wrote {path}" in proc.stdout
    return path


@pytest.fixture(scope="module")
def broken(fmu, work):
    """A copy of the FMU whose modelDescription.xml has another GUID than its binary expects."""
    path = work / "broken" / "swing_arm.fmu"
    path.parent.mkdir()
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as copy:
        for info in source.infolist():
            data = source.read(info)
            if info.filename == "modelDescription.xml":
                data, n = re.subn(rb'guid="[^"]*"', b'guid="{00000000-0000-0000-0000-000000000000}"',
                                  data, count=1)
                assert n == 1
            copy.writestr(info, data)
    return path


@pytest.mark.parametrize("command", (None, *COMMANDS))
def test_help(command):
    proc = cli(*([command] if command else []), "--help")
    assert proc.returncode == 0, proc.stderr
    usage = "usage: suspension-fmu" + (f" {command}" if command else "")
    assert proc.stdout.startswith(usage), proc.stdout[:200]
    if command is None:
        for name in COMMANDS:
            assert name in proc.stdout


def test_usage_errors_exit_2():
    assert cli().returncode == 2
    assert cli("no-such-command").returncode == 2
    proc = cli("simulate", "only-an-fmu.fmu")
    assert proc.returncode == 2 and "required: CASE" in proc.stderr


def test_build_fmu_py_builds_the_same_bytes(fmu, work):
    """build_fmu.py is the thin script over `suspension-fmu build`: same options, same FMU."""
    proc = subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--dist",
                           str(work / "script"), str(MODEL)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (work / "script" / "swing_arm.fmu").read_bytes() == fmu.read_bytes()


def test_simulate_writes_csv_and_plot(fmu, work):
    out = work / "sim" / "bump.csv"
    proc = cli("simulate", fmu, CASE, "--output-file", out, "--plot", cwd=work)
    assert proc.returncode == 0, proc.stderr
    assert "missing input" not in proc.stdout + proc.stderr
    assert f"wrote {out}" in proc.stdout
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result, case = read_csv(out), read_csv(CASE)
    assert result["time"][-1] == pytest.approx(case["time"][-1])
    assert len(result) == len(case)  # the case's rows are the communication points (1 ms)
    np.testing.assert_allclose(result["road.z"], case["road.z"], rtol=0, atol=1e-12)
    for name in result.dtype.names:
        assert np.all(np.isfinite(result[name])), name
    assert np.ptp(result["travel"]) > 0.01  # the bump moved the wheel


def test_simulate_stop_time(fmu, work):
    out = work / "sim" / "short.csv"
    proc = cli("simulate", fmu, CASE, "--stop-time", "0.05", "--output-interval", "0.01",
               "--output-file", out)
    assert proc.returncode == 0, proc.stderr
    assert read_csv(out)["time"].tolist() == pytest.approx([0.01 * k for k in range(6)])


def test_check_passes_on_a_good_fmu(fmu):
    proc = cli("check", fmu, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.startswith(f"{fmu}: ")]
    checks = {line.split(": ")[1]: line.split(": ")[2] for line in lines}
    assert set(checks) == {"fmpy validate", "fmpy simulate", "VDMCheck2", "C host"}, proc.stdout
    assert checks["fmpy validate"] == checks["fmpy simulate"] == "pass"
    assert checks["VDMCheck2"] in ("pass", "skipped")
    assert checks["C host"] in ("pass", "skipped")
    assert "every check passed" in proc.stdout


def test_check_fails_on_a_wrong_guid(broken):
    proc = cli("check", "--no-vdmcheck", broken)
    assert proc.returncode == 1, proc.stdout
    assert "Traceback" not in proc.stdout + proc.stderr
    failed = [line for line in proc.stdout.splitlines() if ": FAIL" in line]
    assert any(line.startswith(f"{broken}: fmpy simulate: FAIL") and "GUID" in line
               for line in failed), proc.stdout
    assert "check(s) failed" in proc.stdout


def test_missing_files(fmu, work):
    assert_user_error(cli("simulate", work / "nope.fmu", CASE), "nope.fmu", "suspension-fmu build")
    assert_user_error(cli("simulate", fmu, work / "nope.csv"), "nope.csv", "case file")
    assert_user_error(cli("build", work / "nope.toml", "--dist", work / "x"), "nope.toml",
                      "model file")
    assert_user_error(cli("check", work / "nope.fmu"), "nope.fmu")


def test_bad_model_file(work):
    bad = work / "bad.toml"
    bad.write_text("[model\nname = 'x'\n")
    assert_user_error(cli("build", bad, "--dist", work / "x"), str(bad), "not valid TOML")
    negative = work / "negative_mass.toml"
    text = MODEL.read_text()
    negative.write_text(text.replace('mass    = { value = 6.0', 'mass    = { value = -6.0', 1))
    assert_user_error(cli("build", negative, "--dist", work / "x"), str(negative),
                      "[bodies.arm].mass", "must be positive")
    assert not (work / "x" / "swing_arm.fmu").exists()


def test_case_column_not_an_input(fmu, work):
    case = work / "typo.csv"
    case.write_text("time,road.zz\n0,0\n0.1,0.01\n")
    assert_user_error(cli("simulate", fmu, case), str(case), "'road.zz'", "did you mean 'road.z'")


def test_case_that_is_not_numbers(fmu, work):
    case = work / "words.csv"
    case.write_text("time,road.z\n0,0\n0.1,high\n")
    assert_user_error(cli("simulate", fmu, case), str(case), "not an fmpy input file")


def test_file_that_is_not_an_fmu(work):
    junk = work / "junk.fmu"
    junk.write_text("not a zip")
    assert_user_error(cli("simulate", junk, CASE), str(junk), "fmpy cannot read it")


def test_fmu_error_during_the_run(fmu, work):
    """A road beyond the corner's reach: the FMU refuses it with fmi2Error and says why; the
    message carries fmpy's FMICallException and the FMU's log, naming the input."""
    case = work / "too_high.csv"
    case.write_text("time,road.z\n0,0\n0.5,1\n1,1\n")
    line = assert_user_error(cli("simulate", fmu, case, "--output-file", work / "th.csv"),
                             "fmi2SetReal failed", "road.z", "beyond the reach")
    time = float(re.search(r"after t = ([0-9.e+-]+) s", line).group(1))
    assert 0 < time < 0.5 and math.isfinite(time)


def test_cases_passes_arguments_on():
    """`suspension-fmu cases --help` is cases/make_cases.py's own help, under this prog name."""
    proc = cli("cases", "--help")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: suspension-fmu cases")
