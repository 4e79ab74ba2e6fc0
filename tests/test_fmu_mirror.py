"""A right-hand corner FMU built from left-hand data (`build_fmu.py --mirror`).

The left corner is the session's double_wishbone FMU (tests/conftest.py `fmus`); the right one
is built once here through the command line, as users build it.
"""

import pathlib
import subprocess
import sys

import fmpy
from fmpy.validation import validate_fmu
import numpy as np
import pytest

from fmu_helpers import (MIRROR_INPUT_SIGNS, chassis_motion, drive_alone,
                         mirror_inputs, mirror_output_sign, unpack, vdmcheck)

ROOT = pathlib.Path(__file__).resolve().parents[1]
H = 1e-3


def build(tmp_path, *args):
    # Through the command line, as users build it.
    subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--dist", str(tmp_path), *args,
                    str(ROOT / "models" / "double_wishbone.toml")], check=True, capture_output=True)


@pytest.fixture(scope="module")
def right(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mirror")
    build(folder, "--mirror")
    return unpack(folder / "double_wishbone_right.fmu", folder / "unzipped")


@pytest.fixture(scope="module")
def left(fmus):
    return fmus["double_wishbone"]


def test_mirrored_fmu_gives_the_mirrored_corner(left, right):
    assert validate_fmu(str(right.path)) == []
    md = fmpy.read_model_description(str(right.path))
    assert md.coSimulation.modelIdentifier == "double_wishbone_right"
    start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None}
    left_md = fmpy.read_model_description(str(left.path))
    left_start = {v.name: float(v.start) for v in left_md.modelVariables if v.start is not None}
    assert start["hardpoints.G.y"] == -left_start["hardpoints.G.y"] != 0.0
    # the rack is not mirrored: the same range; the same ride height
    for name in ("steering.rack", "chassis.pos.z"):
        (a,) = [v for v in md.modelVariables if v.name == name]
        (b,) = [v for v in left_md.modelVariables if v.name == name]
        assert (a.min, a.max, a.start) == (b.min, b.max, b.start), name
    t = np.array([0.0, 0.1, 0.1001, 0.4])
    z = np.array([0.0, 0.0, 0.03, 0.03])
    def road(fy):
        return np.array(list(zip(t, z, [fy] * 4, [30.0] * 4)),
                        dtype=[("time", float), ("road.z", float), ("tyre.Fy", float), ("wheel.spin", float)])
    a = fmpy.simulate_fmu(str(left.path), stop_time=0.4, input=road(300.0))
    b = fmpy.simulate_fmu(str(right.path), stop_time=0.4, input=road(-300.0))
    peak = np.abs(a["G.force.z"]).max()
    assert peak > 1000.0
    for name, sign in (("G.force.x", 1), ("G.force.y", -1), ("G.force.z", 1), ("hub.moment.x", -1),
                       ("hub.moment.y", 1), ("chassis.moment.z", -1), ("camber", 1), ("toe", 1),
                       ("travel", 1)):
        assert np.abs(b[name] - sign * a[name]).max() <= 1e-9 * max(1.0, np.abs(a[name]).max()), name


def test_mirrored_fmu_under_mirrored_chassis_motion(left, right):
    """The left corner in full motion (fmu_helpers.chassis_motion: turning, rolling, pitching,
    heaving, a bump, spin, a steering sweep, tyre forces and a wheel load) and the right one
    under its mirror image in the vehicle's XZ plane (fmu_helpers.MIRROR_INPUT_SIGNS; the rack
    -> -rack, since one rack value moves both rack ends the same way): every output of the
    right corner is the left one's mirrored (fmu_helpers.mirror_output_sign: Fy, Mx, Mz of
    every reaction, the Y of positions and velocities, X and Z of the angular velocity and
    the spin axis, M R M of the orientation, the rack force) to 1e-9 of its peak + 1e-10."""
    n = 400
    motion = chassis_motion(left, H)
    assert set(MIRROR_INPUT_SIGNS) <= set(motion(0))
    assert left.outputs == right.outputs

    def simulate(fmu, inputs):
        return drive_alone(fmu, H, n, inputs, "mirror")

    a = simulate(left, motion)
    b = simulate(right, lambda k: mirror_inputs(motion(k)))
    signs = np.array([mirror_output_sign(name) for name in left.outputs])
    assert (signs < 0).sum() >= 30
    column = {name: i for i, name in enumerate(left.outputs)}
    for name in ("travel", "toe", "steering.rack_force", "wheel.pos.y", "wheel.angvel.z"):
        assert np.ptp(a[:, column[name]]) > 1e-3, name  # a motion that means something
    assert np.max(np.abs(a[:, column["wheel.pos.y"]])) > 0.5  # the wheel is off the mirror plane
    peak = np.max(np.abs(a), axis=0)
    error = np.abs(b - signs * a)
    bound = 1e-9 * peak + 1e-10
    worst = int(np.argmax(error.max(axis=0) / bound))
    assert np.all(error <= bound), (left.outputs[worst], error.max(axis=0)[worst], peak[worst])
    # not the unmirrored comparison: the signs matter
    flipped = signs < 0
    assert np.all(np.max(np.abs(b - a)[:, flipped], axis=0)[peak[flipped] > 1.0] > 1e-3)


def test_vdmcheck_finds_no_error_in_the_mirrored_fmu(right):
    assert "No errors found." in vdmcheck(right.path)
