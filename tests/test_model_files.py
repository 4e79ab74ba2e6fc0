"""Bad model files stop with the file, the key, the value and the rule named."""

import re

import pytest

from conftest import MODELS
from suspension.model import load_model
from suspension.quantities import ModelError

BASE = (MODELS / "swing_arm.toml").read_text()


def edit(text, old, new):
    assert old in text, f"test fixture out of date: {old!r} not in swing_arm.toml"
    return text.replace(old, new, 1)


CASES = [
    ("non-positive mass",
     lambda t: edit(t, 'mass    = { value = 6.0,', 'mass    = { value = -6.0,'),
     [r"bodies\.arm\]\.mass", r"-6\.0 kg", "must be positive"]),
    ("inertia not positive definite",
     lambda t: edit(t, "[0.10125, 0.004, 0.10125, 0.0, 0.0, 0.0]", "[0.10125, 0.004, 0.10125, 0.5, 0.0, 0.0]"),
     [r"bodies\.arm\]\.inertia", "not positive definite"]),
    ("triangle inequality",
     lambda t: edit(t, "[0.45, 0.80, 0.45, 0.0, 0.0, 0.0]", "[0.3, 0.80, 0.3, 0.0, 0.0, 0.0]"),
     [r"bodies\.wheel\]\.inertia", "triangle inequality", r"0\.8 > 0\.3 \+ 0\.3"]),
    ("unknown body",
     lambda t: edit(t, 'body  = "arm"\nother = "chassis"', 'body  = "swingarm"\nother = "chassis"'),
     [r"joints\.pivot\.body\]", "'swingarm'", "unknown body"]),
    ("unknown point",
     lambda t: edit(t, 'point = "pivot"', 'point = "pivot_rear"'),
     [r"joints\.pivot\.point\]", "'pivot_rear'", "not a point"]),
    ("revolute axis of zero length",
     lambda t: edit(t, 'axis  = "pivot_front"', 'axis  = "pivot"'),
     [r"joints\.pivot\.axis\]", "zero length"]),
    ("missing unit",
     lambda t: edit(t, 'mass    = { value = 18.0, unit = "kg",', 'mass    = { value = 18.0,'),
     [r"bodies\.wheel\.mass\]", "'unit' is missing"]),
    ("wrong unit",
     lambda t: edit(t, 'mass    = { value = 18.0, unit = "kg",', 'mass    = { value = 18.0, unit = "N",'),
     [r"bodies\.wheel\.mass\]\.unit", "'N'", "a mass takes one of"]),
    ("missing source",
     lambda t: edit(t, 'source = "standard gravity"', 'source = ""'),
     [r"gravity\.g\]\.source", "non-empty"]),
    ("wheel mass centre off its spin axis",
     lambda t: edit(t, 'wheel_centre   = { value = [0.0, 0.45, 0.0]', 'wheel_centre   = { value = [0.0, 0.45, 0.02]')
     .replace('com     = "wheel_centre"', 'com     = { value = [0.0, 0.45, 0.0], unit = "m", source = "test" }'),
     [r"bodies\.wheel\]\.com", "off the spin axis"]),
    ("wrong number of degrees of freedom",
     lambda t: edit(t, 'type  = "revolute"', 'type  = "universal"\nother_axis = { value = [0.0, 0.0, 1.0], unit = "1", source = "test" }'),
     [r"\[joints\]", "2 degrees of freedom", "exactly 1"]),
    ("redundant constraints",
     lambda t: t + '\n[joints.pivot2]\ntype = "spherical"\nbody = "arm"\nother = "chassis"\npoint = "pivot_front"\n',
     [r"\[joints\]", "redundant constraint"]),
    ("travel beyond reach",
     lambda t: edit(t, 'max = { value =  0.12,', 'max = { value =  0.5,'),
     [r"\[travel\]", "cannot reach travel"]),
    ("travel limits out of order",
     lambda t: edit(t, 'min = { value = -0.12,', 'min = { value = 0.01,'),
     [r"\[travel\]", "min < 0 < max"]),
    ("bad TOML",
     lambda t: t + "\n[bodies.arm\n",
     ["not valid TOML"]),
]


@pytest.mark.parametrize("label, change, patterns", CASES, ids=[c[0] for c in CASES])
def test_bad_model_is_rejected_with_its_rule(tmp_path, label, change, patterns):
    path = tmp_path / "bad_model.toml"
    path.write_text(change(BASE))
    with pytest.raises(ModelError) as info:
        load_model(path)
    message = str(info.value)
    assert str(path) in message
    for pattern in patterns:
        assert re.search(pattern, message), f"{label}: {pattern!r} not in {message!r}"


def test_the_base_model_itself_loads(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(BASE)
    assert load_model(path).name == "swing_arm"


def dw_with(tmp_path, joint, extra):
    text = (MODELS / "double_wishbone.toml").read_text()
    header = f"[joints.{joint}]"
    assert header in text
    path = tmp_path / "dw.toml"
    path.write_text(text.replace(header, header + "\n" + extra, 1))
    return path


def test_a_mechanism_that_cannot_be_assembled_at_design_is_rejected(tmp_path):
    path = dw_with(tmp_path, "tierod", 'length = { value = 0.9, unit = "m", source = "test: far too long" }')
    with pytest.raises(ModelError) as info:
        load_model(path)
    message = str(info.value)
    assert str(path) in message and "joints.tierod" in message and "cannot be assembled" in message


def test_a_tie_rod_adjusted_for_toe_reassembles(tmp_path):
    """A slightly longer tie rod is not an error: the upright steers to fit it (toe changes)."""
    from conftest import corner
    base = corner("double_wishbone").evaluate()["toe"]
    path = dw_with(tmp_path, "tierod", 'length = { value = 0.2523, unit = "m", source = "test: 2 mm longer than design" }')
    from suspension.corner import Corner
    toe = Corner(load_model(path)).evaluate()["toe"]
    assert abs(toe - base) > 1e-3  # about a few tenths of a degree


def test_a_locked_mechanism_is_rejected(tmp_path):
    """A fixed joint between the upright and the chassis: the wheel cannot travel."""
    path = dw_with(tmp_path, "tierod", "")
    text = path.read_text().replace('[joints.tierod]\n\ntype  = "link"', '[joints.tierod]\ntype  = "fixed"', 1)
    path.write_text(text)
    with pytest.raises(ModelError) as info:
        load_model(path)
    assert str(path) in str(info.value) and "joints" in str(info.value)
