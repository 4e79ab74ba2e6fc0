"""A right-hand corner FMU built from left-hand data (`build_fmu.py --mirror`)."""

import pathlib
import subprocess
import sys

import fmpy
from fmpy.validation import validate_fmu
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]


def build(tmp_path, *args):
    # Through the command line, as users build it.
    subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--dist", str(tmp_path), *args,
                    str(ROOT / "models" / "double_wishbone.toml")], check=True, capture_output=True)


def test_mirrored_fmu_gives_the_mirrored_corner(tmp_path):
    build(tmp_path)
    build(tmp_path, "--mirror")
    left, right = tmp_path / "double_wishbone.fmu", tmp_path / "double_wishbone_right.fmu"
    assert validate_fmu(str(right)) == []
    md = fmpy.read_model_description(str(right))
    assert md.coSimulation.modelIdentifier == "double_wishbone_right"
    start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None}
    left_md = fmpy.read_model_description(str(left))
    left_start = {v.name: float(v.start) for v in left_md.modelVariables if v.start is not None}
    assert start["hardpoints.G.y"] == -left_start["hardpoints.G.y"] != 0.0
    t = np.array([0.0, 0.1, 0.1001, 0.4])
    z = np.array([0.0, 0.0, 0.03, 0.03])
    def road(fy):
        return np.array(list(zip(t, z, [fy] * 4, [30.0] * 4)),
                        dtype=[("time", float), ("road.z", float), ("tyre.Fy", float), ("wheel.spin", float)])
    a = fmpy.simulate_fmu(str(left), stop_time=0.4, input=road(300.0))
    b = fmpy.simulate_fmu(str(right), stop_time=0.4, input=road(-300.0))
    peak = np.abs(a["G.force.z"]).max()
    assert peak > 1000.0
    for name, sign in (("G.force.x", 1), ("G.force.y", -1), ("G.force.z", 1), ("hub.moment.x", -1),
                       ("hub.moment.y", 1), ("chassis.moment.z", -1), ("camber", 1), ("toe", 1),
                       ("travel", 1)):
        assert np.abs(b[name] - sign * a[name]).max() <= 1e-9 * max(1.0, np.abs(a[name]).max()), name
