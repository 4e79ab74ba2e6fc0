"""Design studies on dask.distributed (fmu_src/study, `suspension-fmu study`).

- the same 20-point study on a 2-worker local cluster and serially gives identical tables
  (timing columns aside), and the cluster solved the shared tables once;
- a study with refused and infeasible points finishes and reports each with its message;
- a worker killed during a study is replaced and the study finishes with every point;
- a study stopped half-way resumes without recomputing its finished points (counted);
- a point run through the FMU with fmpy gives the core's metrics (a moved hardpoint).

The studies are short (swing_arm, 0.3 s of the 50 mm bump: about 0.1 s a point) so that the
file stays well inside the CI budget on two cores.
"""

import csv
import os
import signal
import time

import pytest

pytest.importorskip("distributed")

from conftest import ROOT  # noqa: E402
from study import runner  # noqa: E402
from study.spec import StudyError, load_study  # noqa: E402

POINTS = 20
STUDY = f"""
[study]
name = "lhs20"
model = "{ROOT / 'models' / 'swing_arm.toml'}"
case = "{ROOT / 'cases' / 'bump_50mm.csv'}"
stop_time = {{ value = 0.3, unit = "s", reason = "the bump (0.2 to 0.28 s) and 20 ms after: short, for the tests" }}

[parameters."spring.stiffness"]
min = 45000.0
max = 75000.0
unit = "N/m"
reason = "design 59500 N/m +-25 %"

[parameters."damper.bump"]
min = 2000.0
max = 3200.0
unit = "N.s/m"
reason = "design 2600 N.s/m +-23 %"

[parameters."tyre.stiffness"]
min = 160000.0
max = 240000.0
unit = "N/m"
reason = "design 200000 N/m +-20 %"

[design]
type = "latin_hypercube"
points = {{ value = {POINTS}, unit = "1", reason = "the issue's 20 points" }}
seed = {{ value = 7, unit = "1", reason = "fixed design" }}
"""


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "lhs20.toml"
    path.write_text(STUDY)
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("tables"))


def results(folder):
    with open(folder / "results.csv", newline="") as f:
        return list(csv.reader(f))


def without_timing(table):
    keep = [k for k, name in enumerate(table[0]) if not name.startswith("run.")]
    return [[row[k] for k in keep] for row in table]


def quiet(*_):
    pass


@pytest.fixture(scope="module")
def serial_and_cluster(study_file, tmp_path_factory):
    """The study on a 2-worker local cluster (first, on an empty table cache of its own), then
    serially (the tables in the cache)."""
    study = load_study(study_file)
    out = tmp_path_factory.mktemp("out")
    cache = str(tmp_path_factory.mktemp("fresh_tables"))
    cluster = runner.run_study(study, out / "cluster", workers=2, cache=cache, log=quiet)
    serial = runner.run_study(study, out / "serial", serial=True, cache=cache, log=quiet)
    return study, cluster, serial


def test_serial_and_two_workers_give_identical_tables(serial_and_cluster):
    study, cluster, serial = serial_and_cluster
    assert cluster.workers == 2 and serial.workers == 0
    a, b = results(cluster.folder), results(serial.folder)
    assert len(a) == len(b) == POINTS + 1
    assert without_timing(a) == without_timing(b)  # the CSV text: every number to the last digit
    assert all(r["status"] == "ok" for r in serial.rows), [r["error"] for r in serial.rows]
    workers = {r["run.worker"] for r in cluster.rows}
    assert len(workers) == 2, workers  # both workers ran points
    # one geometry: its tables solved once on the machine, though both workers needed them
    assert [r["run.tables_from"] for r in cluster.rows].count("solved") == 1
    assert all(r["run.tables_from"] != "solved" for r in serial.rows)
    # the metrics vary with the parameters as they must: a stiffer tyre, a higher wheel hop
    rows = sorted(serial.rows, key=lambda r: r["tyre.stiffness"])
    assert rows[-1]["wheel_hop_frequency"] > rows[0]["wheel_hop_frequency"]


def test_infeasible_and_refused_points_are_rows_with_their_message(cache, tmp_path, capsys):
    """studies/swing_arm_faults.toml through the command line: it finishes (exit 0) and every
    fault is a row with the message of the FMU or the core; the plots are written."""
    from suspension_fmu.cli import main

    status = main(["study", str(ROOT / "studies" / "swing_arm_faults.toml"), "--serial",
                   "--out", str(tmp_path), "--cache", cache])
    printed = capsys.readouterr().out
    assert status == 0, printed
    rows = runner.read_table(tmp_path / "swing_arm_faults" / "results.csv")
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "refused", "infeasible", "infeasible",
                                           "infeasible", "ok"]
    errors = [r["error"] for r in rows]
    assert "spring.stiffness = 2e+07 N/m: above its maximum 1e+07 N/m" in errors[3]
    assert "the springs lift the wheel off the road" in errors[4]
    assert "no static equilibrium within travel" in errors[5]
    assert "beyond the reach of the mechanism" in errors[6]
    assert all(r["tyre_load_rms"] != r["tyre_load_rms"] for r in rows[3:7])  # NaN, not a number
    assert rows[7]["bump_stop_margin"] < 0 < rows[0]["bump_stop_margin"]  # the soft spring hits the stop
    # the moved pivot's tables were solved for point 1 and reused by point 2
    assert rows[1]["run.tables_from"] == "solved" and rows[2]["run.tables_from"] in ("memory", "cached")
    assert rows[1]["peak_force.pivot"] != rows[0]["peak_force.pivot"]
    assert "4 ok, 1 refused, 3 infeasible" in printed
    for name in ("scatter.png", "sensitivity.png", "sensitivity.csv"):
        assert (tmp_path / "swing_arm_faults" / name).stat().st_size > 0


def test_a_killed_worker_is_replaced_and_the_study_finishes(study_file, cache, tmp_path):
    from distributed import Client, LocalCluster

    study = load_study(study_file)
    killed = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=40) as cluster, Client(cluster) as client:
        before = set(client.run(os.getpid).values())

        def kill_one(row):
            if not killed:  # at the first finished point, 19 still to run
                victim = next(p for p in before if row["run.worker"].rsplit(":", 1)[1] != str(p))
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

        outcome = runner.run_study(study, tmp_path, scheduler=cluster.scheduler_address,
                                   cache=cache, on_point=kill_one, log=quiet)
        deadline = time.time() + 30
        while len(client.nthreads()) < 2 and time.time() < deadline:
            time.sleep(0.2)
        after = set(client.run(os.getpid).values())
    assert killed and killed[0] not in after  # the killed process is gone, a new one in its place
    assert len(after - before) == 1, (before, after)
    assert len(outcome.rows) == POINTS and outcome.computed == POINTS
    assert all(r["status"] == "ok" for r in outcome.rows), [r["error"] for r in outcome.rows]
    assert len(list((tmp_path / "lhs20" / "points").glob("*.json"))) == POINTS


def test_a_stopped_study_resumes_without_recomputing_finished_points(study_file, cache, tmp_path,
                                                                     serial_and_cluster, monkeypatch):
    study = load_study(study_file)
    computed = []
    run_point = runner.run_point

    def counting(task, cache=None):
        computed.append(task["index"])
        return run_point(task, cache)

    monkeypatch.setattr(runner, "run_point", counting)

    def stop_half_way(row):
        if len(computed) == POINTS // 2:
            raise KeyboardInterrupt  # as Ctrl-C does: what is written stays

    with pytest.raises(KeyboardInterrupt):
        runner.run_study(study, tmp_path, serial=True, cache=cache, on_point=stop_half_way, log=quiet)
    files = sorted((tmp_path / "lhs20" / "points").glob("*.json"))
    assert len(files) == POINTS // 2 and not (tmp_path / "lhs20" / "results.csv").exists()
    stamps = {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in files}
    first = list(computed)
    computed.clear()
    outcome = runner.run_study(study, tmp_path, serial=True, cache=cache, log=quiet)
    assert outcome.reused == POINTS // 2 and outcome.computed == POINTS // 2
    assert sorted(computed) == sorted(set(range(POINTS)) - set(first))  # only the unfinished ones
    for f in files:  # the finished points' files were neither rewritten nor changed
        assert (f.stat().st_mtime_ns, f.read_bytes()) == stamps[f.name]
    # and the resumed table is the uninterrupted one
    assert without_timing(results(outcome.folder)) == without_timing(results(serial_and_cluster[2].folder))


def test_the_fmu_through_fmpy_gives_the_cores_metrics(cache, tmp_path):
    """One point with a moved hardpoint and a changed spring, `run = "fmu"` (fmpy, the FMU
    solving its own tables in initialization) against `run = "core"` (cached tables): the same
    metrics to 1e-9 of each (the FMU vendors the core; tests/test_cases.py checks outputs to 1e-12)."""
    from suspension_fmu.build import build_fmu
    from study.point import run_point

    fmu = build_fmu(ROOT / "models" / "swing_arm.toml", tmp_path, progress=quiet)
    task = {"study": "check", "index": 0, "id": "0000_check", "model": str(ROOT / "models" / "swing_arm.toml"),
            "case": str(ROOT / "cases" / "bump_50mm.csv"), "run": "core", "fmu": None, "stop_time": 0.3,
            "output_interval": 0.001, "values": {"spring.stiffness": 52000.0, "hardpoints.pivot.z": 0.015},
            "metrics": ["peak_force", "tyre_load", "travel", "camber_toe", "wheel_hop"]}
    core = run_point(task, cache)
    through_fmu = run_point({**task, "run": "fmu", "fmu": str(fmu)}, cache)
    assert core["status"] == through_fmu["status"] == "ok", (core["error"], through_fmu["error"])
    from study.metrics import names as metric_names
    from suspension.model import load_model

    names = metric_names(load_model(ROOT / "models" / "swing_arm.toml"), task["metrics"])
    assert len(names) == 10
    for k in names:
        assert abs(core[k] - through_fmu[k]) <= 1e-9 * max(abs(core[k]), 1e-9), (k, core[k], through_fmu[k])
    assert through_fmu["run.start"] > core["run.start"]  # the FMU's start-up includes its table solve


def test_the_compiled_step_gives_the_python_cores_metrics(cache):
    """`native = true`: the core's compiled step (suspension.kernel, required on the worker)
    against its Python step on one point. The kernel agrees to 1e-12 of each output's peak
    (tests/test_kernel.py); a metric is at least 1 % of its output's peak here, so 1e-10 of it."""
    from suspension import kernel
    from study.point import run_point

    if kernel.load() is None:
        pytest.skip("no compiled step (no C compiler)")
    task = {"study": "check", "index": 0, "id": "0000_check", "model": str(ROOT / "models" / "swing_arm.toml"),
            "case": str(ROOT / "cases" / "bump_50mm.csv"), "run": "core", "fmu": None, "stop_time": 0.3,
            "output_interval": 0.001, "values": {"spring.stiffness": 52000.0},
            "metrics": ["peak_force", "tyre_load", "travel", "camber_toe"]}
    python, native = run_point(task, cache), run_point({**task, "native": True}, cache)
    assert python["status"] == native["status"] == "ok", (python["error"], native["error"])
    for k in ("peak_force.pivot", "peak_force.axle", "tyre_load_rms", "travel_used", "camber_change_peak"):
        assert abs(python[k] - native[k]) <= 1e-10 * abs(python[k]), (k, python[k], native[k])


def test_a_mistake_in_a_study_file_is_one_error_line(tmp_path, capsys):
    from suspension_fmu.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(STUDY.replace('"damper.bump"', '"damper.bmp"'))
    assert main(["study", str(bad), "--serial", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "did you mean 'damper.bump'?" in err[0], err
    bad.write_text(STUDY.replace('unit = "N/m"\nreason = "design 59500', 'unit = "kN/m"\nreason = "design 59500'))
    with pytest.raises(StudyError, match="the FMU's unit of spring.stiffness is 'N/m'"):
        load_study(bad)
