"""The FMU's run-time core (fmu_src/suspension) needs numpy and the Python 3.9 standard library only.

- The JSON form of a model file (`model_to_json`, what a build can store in the FMU) loads as
  the same Model as the TOML file, with the same errors naming the same .toml file.
- A child Python in which scipy and tomllib (and tomli) cannot be imported loads a model from
  JSON, builds corners from saved tables and from a fresh kinematic solve (a hardpoint change
  at initialization does that), finds the equilibrium, steps and reads the outputs: the
  numbers of this process.
- Every module compiles and imports with the oldest Python 3.9+ on this machine, in a fresh
  venv with numpy only, and runs the same scenario there.
"""

import inspect
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import MODEL_NAMES, MODELS, ROOT, corner
from suspension.model import load_model, load_model_json, mirror, model_to_json
from suspension.quantities import ModelError

FMU_SRC = ROOT / "fmu_src"
CORE = FMU_SRC / "suspension"
MODEL_FILES = sorted(MODELS.glob("*.toml"))


def write_json(toml_path, folder):
    path = Path(folder) / (Path(toml_path).stem + ".json")
    path.write_text(model_to_json(toml_path), encoding="utf-8")
    return path


# -- the JSON form of a model file ------------------------------------------------------------

@pytest.mark.parametrize("toml_path", MODEL_FILES, ids=[p.name for p in MODEL_FILES])
def test_json_gives_the_same_model_as_toml(toml_path, tmp_path):
    from_toml = load_model(toml_path, check_equations=False)
    from_json = load_model_json(write_json(toml_path, tmp_path), check_equations=False)
    assert from_json == from_toml
    assert from_json.source_file == str(toml_path) and from_json.text == toml_path.read_text()
    assert mirror(from_json) == mirror(from_toml)
    assert mirror(from_json, name="right") == mirror(from_toml, name="right")


def test_json_with_equation_checks_is_the_checked_model(tmp_path):
    toml_path = MODELS / "swing_arm.toml"
    assert load_model_json(write_json(toml_path, tmp_path)) == load_model(toml_path)


def test_json_keeps_every_toml_value(tmp_path):
    """Dates, times, inf, -0.0 and tables that look like the JSON tags come back as TOML gave them."""
    from suspension.model import _from_json, _to_json
    tomllib = pytest.importorskip("tomllib")
    text = (MODELS / "swing_arm.toml").read_text() + (
        '\n[extra]\nwhen = 1979-05-27T00:32:00.999999-07:00\nday = 1979-05-27\nlocal = 1979-05-27T07:32:00\n'
        'at = 07:32:00.5\nbig = inf\nneg_zero = -0.0\nhuge = 9223372036854775807\n'
        'tag1 = { "$date" = "not a date" }\ntag2 = { "$table" = { x = 1 } }\nunicode = "Ünïcode ✓"\n')
    document = tomllib.loads(text)
    again = _from_json(json.loads(json.dumps(_to_json(document))))
    assert again == document and repr(again) == repr(document)
    path = tmp_path / "extra.toml"
    path.write_text(text, encoding="utf-8")
    assert load_model_json(write_json(path, tmp_path), check_equations=False) == load_model(path, check_equations=False)


def bad_cases():
    """Rules of tests/test_model_files.py: data rules (no equations) and one equation rule."""
    from test_model_files import CASES
    wanted = {"non-positive mass": False, "triangle inequality": False, "unknown point": False,
              "wrong unit": False, "wheel mass centre off its spin axis": False,
              "travel limits out of order": False, "wrong number of degrees of freedom": True}
    return [(label, change, wanted[label]) for label, change, _ in CASES if label in wanted]


BAD = bad_cases()


@pytest.mark.parametrize("label, change, equations", BAD, ids=[c[0] for c in BAD])
def test_json_rejects_a_bad_model_with_the_toml_message(label, change, equations, tmp_path):
    from test_model_files import BASE
    toml_path = tmp_path / "bad_model.toml"
    toml_path.write_text(change(BASE))
    resources = tmp_path / "fmu" / "resources"  # elsewhere: the message must name the .toml
    resources.mkdir(parents=True)
    json_path = write_json(toml_path, resources)
    with pytest.raises(ModelError) as from_toml:
        load_model(toml_path, check_equations=equations)
    with pytest.raises(ModelError) as from_json:
        load_model_json(json_path, check_equations=equations)
    assert str(from_json.value) == str(from_toml.value)
    assert str(toml_path) in str(from_json.value) and str(json_path) not in str(from_json.value)


def test_bad_toml_is_refused_when_the_json_is_written(tmp_path):
    from test_model_files import BASE
    path = tmp_path / "bad.toml"
    path.write_text(BASE + "\n[bodies.arm\n")
    with pytest.raises(ModelError) as from_toml:
        load_model(path)
    with pytest.raises(ModelError) as to_json:
        model_to_json(path)
    assert str(to_json.value) == str(from_toml.value) and "not valid TOML" in str(to_json.value)


@pytest.mark.parametrize("content, message", [
    ("{not json", "not valid JSON"),
    ('{"format": "something else", "version": 1}', "not a model JSON document"),
    ('[1, 2]', "not a model JSON document"),
])
def test_a_file_that_is_not_model_json_is_refused(content, message, tmp_path):
    path = tmp_path / "model.json"
    path.write_text(content)
    with pytest.raises(ModelError, match=re.escape(str(path)) + ".*" + message):
        load_model_json(path)


# -- run without scipy and tomllib, and on the oldest Python ----------------------------------

def scenario(model_jsons, tables_npzs):
    """What an FMU does with the core, as plain numbers: load each model from JSON, a corner from
    its saved tables; for the first model also a corner with a chassis-side hardpoint moved
    (tables solved again). Equilibrium, a road step held for 100 steps, all outputs.
    Runs in the test process and, as source text, in child processes (Python 3.9 syntax)."""
    from suspension.corner import Corner
    from suspension.mechanism import Mechanism
    from suspension.model import load_model_json
    from suspension.tables import Nodes, Tables

    def run(model, tables):
        c = Corner(model, tables=tables)
        c.set_inputs({"road_z": 0.0, "spin": 0.0})
        travel = c.equilibrium()
        c.set_state(t=0.0, travel=travel, rate=0.0)
        c.set_inputs({"road_z": 0.01, "spin": 30.0, "tyre_fx": 500.0})
        outputs = []
        for k in range(1, 101):
            c.advance(k * 1e-3)
            if k % 10 == 0:
                outputs.append(c.output_values())
        return {"equilibrium": travel, "names": c.output_names, "outputs": outputs,
                "scalars": tables.scalars(0.5 * tables.travel[1])}

    results = {}
    for i, (model_json, tables_npz) in enumerate(zip(model_jsons, tables_npzs)):
        model = load_model_json(model_json, check_equations=False)
        results[model.name] = run(model, Tables(Mechanism(model), Nodes.load(tables_npz)))
        if i == 0:
            spring = next(iter(model.springs.values()))
            x, y, z = model.points[spring.other_point]
            moved = model.replace(points=dict(model.points, **{spring.other_point: (x, y, z + 0.002)}))
            results[model.name + " (moved)"] = run(moved, Tables.build(moved))
    return results


BLOCKED = ("scipy", "tomllib", "tomli")
CHILD = '''
import importlib, importlib.abc, json, sys

BLOCKED = {blocked!r}


class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ImportError(name + " is blocked: the FMU core must run without it")
        return None


preloaded = sorted(m for m in sys.modules if m.partition(".")[0] in BLOCKED)
sys.meta_path.insert(0, Blocker())
try:
    import scipy  # noqa: F401
    blocker_works = False
except ImportError:
    blocker_works = True
sys.path.insert(0, {fmu_src!r})
compiled = []
for name, path in {modules!r}:
    with open(path, encoding="utf-8") as f:
        compile(f.read(), path, "exec")
    importlib.import_module("suspension." + name)
    compiled.append(name)

{scenario}

results = scenario({jsons!r}, {npzs!r})
print(json.dumps({{"python": list(sys.version_info[:3]), "preloaded": preloaded,
                  "blocker_works": blocker_works, "modules": compiled, "results": results,
                  "imported": sorted(m for m in sys.modules if m.partition(".")[0] in BLOCKED)}}))
'''


@pytest.fixture(scope="session")
def run_files(tmp_path_factory):
    """Model JSON files and tables.npz files solved here (normal toolset), and this process's numbers."""
    folder = tmp_path_factory.mktemp("portable")
    order = ("double_wishbone",) + tuple(n for n in MODEL_NAMES if n != "double_wishbone")
    jsons, npzs = [], []
    for name in order:
        jsons.append(str(write_json(MODELS / f"{name}.toml", folder)))
        npz = folder / f"{name}_tables.npz"
        corner(name).tables.nodes.save(npz)
        npzs.append(str(npz))
    return jsons, npzs, scenario(jsons, npzs)


def run_child(python, jsons, npzs, timeout=120):
    modules = [(p.stem, str(p)) for p in sorted(CORE.glob("*.py")) if p.stem != "__init__"]
    script = CHILD.format(blocked=BLOCKED, fmu_src=str(FMU_SRC), modules=modules,
                          scenario=inspect.getsource(scenario), jsons=jsons, npzs=npzs)
    # -I: no PYTHONPATH, user site or script folder; -B: no bytecode written into the repository
    done = subprocess.run([str(python), "-I", "-B", "-c", script], capture_output=True, text=True,
                          timeout=timeout, cwd=str(FMU_SRC.parent))
    assert done.returncode == 0, f"{python} failed:\n{done.stderr[-4000:]}"
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["blocker_works"] and not report["preloaded"] and not report["imported"], report
    assert sorted(report["modules"]) == sorted(name for name, _ in modules)
    return report


def assert_same_numbers(child, parent, rtol):
    """Each output within rtol of its largest magnitude over the run (floor 1e-9 in its unit);
    outputs zero in theory (the travel actuator in free motion, a spherical joint's moment, any
    force or moment whose peak is below 1e-9 of the largest of its kind) against the largest
    joint force or moment."""
    assert child.keys() == parent.keys()
    for key, ref in parent.items():
        got = child[key]
        assert got["names"] == ref["names"], key
        assert abs(got["equilibrium"] - ref["equilibrium"]) <= 1e-12, (key, got["equilibrium"], ref["equilibrium"])
        for what in ("outputs", "scalars"):
            rows_got = got[what] if what == "outputs" else [got[what]]
            rows_ref = ref[what] if what == "outputs" else [ref[what]]
            scale = [max(1e-9, max(abs(r[j]) for r in rows_ref)) for j in range(len(rows_ref[0]))]
            if what == "outputs":  # zero-in-theory outputs against the largest of their kind
                names = ref["names"]
                largest = {kind: max(scale[k] for k, n in enumerate(names) if kind in n)
                           for kind in (".force.", ".moment.")}
                for j, name in enumerate(names):
                    kind = next((k for k in largest if k in name), None)
                    # the travel actuator in free motion, a spherical joint's moment: rounding
                    # noise, which numpy versions sum in different orders
                    if name == "travel_actuator.force" or (kind and scale[j] < 1e-9 * largest[kind]):
                        scale[j] = largest[kind or ".force."]
            for row_got, row_ref in zip(rows_got, rows_ref):
                for j, (a, b) in enumerate(zip(row_got, row_ref)):
                    name = ref["names"][j] if what == "outputs" else f"scalar {j}"
                    assert abs(a - b) <= rtol * scale[j], f"{key} {name}: {a!r} here, {b!r} in the test process"


def test_the_core_runs_without_scipy_and_tomllib(run_files):
    jsons, npzs, parent = run_files
    report = run_child(sys.executable, jsons, npzs)
    assert_same_numbers(report["results"], parent, rtol=1e-12)


def oldest_python():
    """The oldest Python 3.9 or 3.10 here (pyenv versions, or python3.9/3.10 on PATH), or None."""
    candidates = []
    for root in {Path.home() / ".pyenv" / "versions", Path("/root/.pyenv/versions")}:
        candidates += sorted(root.glob("3.*/bin/python3"))
    candidates += [found for found in map(shutil.which, ("python3.9", "python3.10")) if found]
    versions = {}
    for exe in candidates:
        try:
            done = subprocess.run([str(exe), "-c", "import sys; print(*sys.version_info[:2])"],
                                  capture_output=True, text=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            continue  # e.g. a pyenv shim for a version that is not selected
        if done.returncode == 0:
            versions.setdefault(tuple(map(int, done.stdout.split())), str(exe))
    supported = sorted(v for v in versions if (3, 9) <= v < (3, 11))
    return (versions[supported[0]], supported[0]) if supported else (None, sorted(versions))


def _oldest_numpy():
    """numpy==<lower bound>.* from the FMU's run-time requirements ("numpy>=1.21,<3")."""
    from suspension_fmu.build import RUN_TIME_REQUIREMENTS

    (spec,) = [r for r in RUN_TIME_REQUIREMENTS if r.startswith("numpy>=")]
    return f"numpy=={spec[len('numpy>='):].split(',')[0]}.*"


OLDEST_NUMPY = _oldest_numpy()


@pytest.fixture(scope="session")
def old_python(tmp_path_factory):
    """A venv of the oldest Python 3.9/3.10 with the oldest admitted numpy only (from PyPI),
    made once per session."""
    exe, version = oldest_python()
    if exe is None:
        pytest.skip(f"no Python 3.9 or 3.10 interpreter on this machine (found {version})")
    venv = tmp_path_factory.mktemp(f"python{version[0]}.{version[1]}_venv")
    made = subprocess.run([exe, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=120)
    if made.returncode != 0:
        pytest.skip(f"{exe} -m venv failed: {made.stderr[-500:]}")
    python = venv / "bin" / "python"
    env = dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1")
    try:
        # The oldest numpy the FMU's requirements.txt admits (build.RUN_TIME_REQUIREMENTS).
        pip = subprocess.run([str(python), "-m", "pip", "install", "-q", "--only-binary=:all:", OLDEST_NUMPY],
                             capture_output=True, text=True, timeout=300, env=env)
    except subprocess.TimeoutExpired:
        pytest.skip(f"pip install numpy into a {exe} venv took over 300 s")
    if pip.returncode != 0:
        pytest.skip(f"pip cannot install numpy for {exe}: {pip.stderr.strip()[-500:]}")
    return python, version


def test_the_core_compiles_imports_and_runs_on_the_oldest_python(old_python, run_files):
    python, version = old_python
    jsons, npzs, parent = run_files
    report = run_child(python, jsons, npzs)
    assert tuple(report["python"][:2]) == version
    # Another numpy version (its own linear algebra and summation order): rounding differs.
    assert_same_numbers(report["results"], parent, rtol=1e-9)
