"""Bad model files stop with the file, the key, the value and the rule named."""

import re

import pytest

from conftest import MODELS
from suspension.model import Steering, load_model, load_model_json, mirror, model_to_json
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


def assert_rejected(path, text, label, patterns):
    """Loading `text` from `path` stops with a ModelError naming the file and every pattern."""
    path.write_text(text)
    with pytest.raises(ModelError) as info:
        load_model(path)
    message = str(info.value)
    assert str(path) in message
    for pattern in patterns:
        assert re.search(pattern, message), f"{label}: {pattern!r} not in {message!r}"


@pytest.mark.parametrize("label, change, patterns", CASES, ids=[c[0] for c in CASES])
def test_bad_model_is_rejected_with_its_rule(tmp_path, label, change, patterns):
    assert_rejected(tmp_path / "bad_model.toml", change(BASE), label, patterns)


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
    text = text.split("\n[steering]")[0]  # else [steering] (the rack needs a link) stops it first
    path.write_text(text)
    with pytest.raises(ModelError) as info:
        load_model(path)
    assert str(path) in str(info.value) and "joints" in str(info.value)


# ---- [steering] and [model].mount ------------------------------------------------------------

DW = (MODELS / "double_wishbone.toml").read_text()
DW_AXIS = 'axis  = { value = [0.0, 1.0, 0.0], unit = "1", source = "assumed: a transverse steering rack'
DW_MIN = 'min   = { value = -0.055, unit = "m",'
DW_MOUNT = 'mount = { value = [0.0, 0.0, 0.2907], unit = "m",'

STEERING_CASES = [
    ("rack joint unknown",
     lambda t: edit(t, 'joint = "tierod"', 'joint = "tie_rod"'),
     [r"\[steering\]\.joint", "'tie_rod'", "not a joint of \\[joints\\]"]),
    ("rack joint not a link",
     lambda t: edit(t, 'joint = "tierod"', 'joint = "G"'),
     [r"\[steering\]\.joint", "'G'", r"\[joints\.G\] is a spherical joint", "'link'"]),
    ("rack joint given as a number",
     lambda t: edit(t, 'joint = "tierod"', 'joint = 3'),
     [r"\[steering\]\.joint", "= 3", "not a joint"]),
    ("rack link not ending on the chassis",
     lambda t: edit(t, 'point = "tierod_upright"\nother = "chassis"', 'point = "tierod_upright"\nother = "lower_arm"'),
     [r"\[steering\]\.joint", "'tierod'", r"\[joints\.tierod\]\.other = 'lower_arm'", "must be 'chassis'"]),
    ("rack axis of zero length",
     lambda t: edit(t, DW_AXIS, DW_AXIS.replace("[0.0, 1.0, 0.0]", "[0.0, 0.0, 0.0]")),
     [r"\[steering\]\.axis", r"\[0\.0, 0\.0, 0\.0\]", "zero length"]),
    ("rack axis with a unit",
     lambda t: edit(t, DW_AXIS, DW_AXIS.replace('unit = "1"', 'unit = "m"')),
     [r"steering\.axis\]\.unit", "'m'", "a dimensionless takes one of"]),
    ("rack axis not a 3-vector",
     lambda t: edit(t, DW_AXIS, DW_AXIS.replace("[0.0, 1.0, 0.0]", "[0.0, 1.0]")),
     [r"steering\.axis\]\.value", "list of 3"]),
    ("rack axis missing",
     lambda t: edit(t, DW_AXIS, "# " + DW_AXIS),
     [r"steering\.axis\]", "None"]),
    ("rack range not below zero",
     lambda t: edit(t, DW_MIN, 'min   = { value = 0.0, unit = "m",'),
     [r"\[steering\] = \(0\.0, 0\.055\)", "min < 0 < max"]),
    ("rack range upside down",
     lambda t: edit(t, 'max   = { value =  0.055,', 'max   = { value = -0.08,'),
     [r"\[steering\] = \(-0\.055, -0\.08\)", "min < 0 < max"]),
    ("rack range in degrees",
     lambda t: edit(t, DW_MIN, 'min   = { value = -0.055, unit = "deg",'),
     [r"steering\.min\]\.unit", "'deg'", "a length takes one of"]),
    ("rack range without a source",
     lambda t: edit(t, 'max   = { value =  0.055, unit = "m", source = "assumed: the same stroke',
                    'max   = { value =  0.055, unit = "m", sauce = "assumed: the same stroke'),
     [r"steering\.max\]", "'source' is missing"]),
    ("mount in the wrong unit",
     lambda t: edit(t, DW_MOUNT, DW_MOUNT.replace('"m"', '"1"')),
     [r"model\.mount\]\.unit", "'1'", "a length takes one of"]),
    ("mount not a 3-vector",
     lambda t: edit(t, DW_MOUNT, DW_MOUNT.replace("[0.0, 0.0, 0.2907]", "[0.0, 0.2907]")),
     [r"model\.mount\]\.value", "list of 3"]),
]


@pytest.mark.parametrize("label, change, patterns", STEERING_CASES, ids=[c[0] for c in STEERING_CASES])
def test_bad_steering_or_mount_is_rejected_with_its_rule(tmp_path, label, change, patterns):
    assert_rejected(tmp_path / "bad_steering.toml", change(DW), label, patterns)


def test_the_shipped_models_steering_and_mount():
    dw = load_model(MODELS / "double_wishbone.toml", check_equations=False)
    assert dw.steering == Steering(joint="tierod", axis=(0.0, 1.0, 0.0), travel=(-0.055, 0.055),
                                   description=dw.steering.description)
    assert dw.joints[dw.steering.joint].other_point == "tierod_chassis"
    assert dw.mount == (0.0, 0.0, 0.2907)
    hmmwv = load_model(MODELS / "hmmwv_front.toml", check_equations=False)
    assert hmmwv.steering.joint == "tierod" and hmmwv.steering.axis == (0.0, 1.0, 0.0)
    assert hmmwv.steering.travel == (-0.0645, 0.0645)
    assert hmmwv.mount == (1.688965, 0.0, 0.0)
    swing = load_model(MODELS / "swing_arm.toml", check_equations=False)
    assert swing.steering is None and swing.mount is None


def test_steering_axis_is_normalised_and_mm_are_converted(tmp_path):
    path = tmp_path / "dw.toml"
    text = edit(DW, DW_AXIS, DW_AXIS.replace("[0.0, 1.0, 0.0]", "[0.0, 3.0, 4.0]"))
    text = edit(text, DW_MIN, 'min   = { value = -50.0, unit = "mm",')
    path.write_text(text)
    steering = load_model(path, check_equations=False).steering
    assert steering.axis == pytest.approx((0.0, 0.6, 0.8), abs=1e-15)
    assert steering.travel == pytest.approx((-0.05, 0.055), abs=1e-15)


def test_unknown_keys_in_steering_are_ignored_like_elsewhere(tmp_path):
    path = tmp_path / "dw.toml"
    path.write_text(edit(DW, 'joint = "tierod"', 'joint = "tierod"\nnote = "free text"'))
    assert load_model(path, check_equations=False).steering.joint == "tierod"


def _steered_off_axis(tmp_path):
    """The double wishbone with a skewed rack axis and an off-centre mount: mirroring shows."""
    path = tmp_path / "dw_skew.toml"
    text = edit(DW, DW_AXIS, DW_AXIS.replace("[0.0, 1.0, 0.0]", "[0.1, 1.0, 0.2]"))
    path.write_text(edit(text, DW_MOUNT, DW_MOUNT.replace("[0.0, 0.0, 0.2907]", "[1.2, 0.3, 0.2907]")))
    return load_model(path, check_equations=False)


def test_mirror_keeps_the_steering_axis_and_mirrors_the_mount(tmp_path):
    model = _steered_off_axis(tmp_path)
    right = mirror(model)
    assert right.steering == model.steering  # axis, joint, range and description unchanged
    assert right.steering.axis[1] > 0.9  # not flipped to -Y
    assert right.mount == (1.2, -0.3, 0.2907)
    assert right.joints[right.steering.joint].other_point == "tierod_chassis"
    assert right.points["tierod_chassis"][1] == -model.points["tierod_chassis"][1]
    assert mirror(right).mount == model.mount
    swing = load_model(MODELS / "swing_arm.toml", check_equations=False)
    assert mirror(swing).steering is None and mirror(swing).mount is None


@pytest.mark.parametrize("name", ["double_wishbone", "hmmwv_front", "swing_arm", "skewed"])
def test_json_round_trip_keeps_steering_and_mount(tmp_path, name):
    if name == "skewed":
        model = _steered_off_axis(tmp_path)
        toml_path = tmp_path / "dw_skew.toml"
    else:
        toml_path = MODELS / f"{name}.toml"
        model = load_model(toml_path, check_equations=False)
    json_path = tmp_path / "model.json"
    json_path.write_text(model_to_json(toml_path), encoding="utf-8")
    back = load_model_json(json_path, check_equations=False)
    assert back == model
    assert back.steering == model.steering and back.mount == model.mount
    assert (back.steering is None) == (name == "swing_arm")
    assert (back.mount is None) == (name == "swing_arm")
