"""The driver block (fmu_src/vehicle/driver.py), against finite differences, hand-computed
feed-forwards, and toy vehicles written here: a point mass m v̇ = F and a linear bicycle model."""

import json
import math

import numpy as np
import pytest

from vehicle.block import BlockError
from vehicle.driver import WHEELS, Driver, quintic

MASS = 2579.9  # the driver's default vehicle.mass (HMMWV)
RADIUS = 0.4699


def driver(**values):
    block = Driver()
    for name, value in values.items():
        block.set(name.replace("__", "."), value)
    return block


def net_force(out, radius=RADIUS, brake_efficiency=1.0):
    """The point-mass vehicle's longitudinal force from the wheel torques."""
    drive = sum(out[f"{w}.drive_torque"] for w in WHEELS)
    brake = sum(out[f"{w}.brake_torque"] for w in WHEELS)
    return (drive - brake_efficiency * brake) / radius


def assert_torques_valid(out):
    for w in WHEELS:
        assert out[f"{w}.drive_torque"] >= 0.0 and out[f"{w}.brake_torque"] >= 0.0, (w, out)


def test_signals_have_ranges_and_the_listed_names():
    names = {s.name for s in Driver().signals}
    assert {"speed", "yaw_rate", "lateral_acc", "longitudinal_acc", "steering.rack", "steering.rack_v",
            "steering.rack_a", "manoeuvre", "target.speed", "brake.start", "brake.decel",
            "brake.front_share", "drive.front_share", "circle.lateral_acc", "step.start", "step.rack",
            "step.duration", "vehicle.mass", "wheel.radius", "wheelbase", "steering.ratio",
            "rack.limit"} <= names
    assert {f"{w}.{k}_torque" for w in WHEELS for k in ("drive", "brake")} <= names
    for s in Driver().signals:
        assert s.description
        if s.kind == "output":
            assert s.min is None and s.max is None
        else:
            assert s.min is not None and s.max is not None and s.min <= s.start <= s.max, s.name
    limit = next(s for s in Driver().signals if s.name == "rack.limit")
    assert limit.max == 0.0645 and "0.0645" in limit.description


# --- step steer -----------------------------------------------------------------------------

def _fd1(f, d):
    return (f[0] - 8.0 * f[1] + 8.0 * f[3] - f[4]) / (12.0 * d)


def test_step_steer_rate_and_acceleration_are_the_derivatives():
    start, duration, amplitude = 0.5, 0.3, -0.03
    block = driver(manoeuvre=3, step__start=start, step__duration=duration, step__rack=amplitude)
    block.initialize(0.0)
    d = 0.001
    outs = [block.outputs()]
    for k in range(1200):
        block.step(k * d, d)
        outs.append(block.outputs())
    x = np.array([o["steering.rack"] for o in outs])
    v = np.array([o["steering.rack_v"] for o in outs])
    a = np.array([o["steering.rack_a"] for o in outs])
    peak_v, peak_a = 1.875 * abs(amplitude) / duration, 5.7735 * abs(amplitude) / duration ** 2
    assert np.abs(v).max() == pytest.approx(peak_v, rel=1e-3)  # the quintic's 15/8 A/D
    assert np.abs(a).max() == pytest.approx(peak_a, rel=1e-3)  # and 10/sqrt(3) A/D²
    first, last = int(round(start / d)), int(round((start + duration) / d))
    # The stencil's own error on a quintic: d^4/30 times its fifth derivative, 720 A / D^5 (on the
    # quartic rate it is exact, up to rounding).
    stencil = d ** 4 / 30.0 * 720.0 * abs(amplitude) / duration ** 5
    for i in range(2, len(outs) - 2):
        if abs(i - first) <= 2 or abs(i - last) <= 2:
            continue  # the stencil would straddle an end, where the third derivative jumps
        assert _fd1(x[i - 2:i + 3], d) == pytest.approx(v[i], abs=1.01 * stencil + 1e-15), i
        assert _fd1(v[i - 2:i + 3], d) == pytest.approx(a[i], abs=1e-10 * peak_a), i
    # Rest to rest: nothing before the start, the amplitude after, rate and acceleration 0 at both ends.
    assert x[:first + 1].tolist() == [0.0] * (first + 1) and x[last:].tolist() == [amplitude] * (len(x) - last)
    assert v[first] == a[first] == v[last] == a[last] == 0.0
    # Across the ends the acceleration itself is continuous (it starts and ends at zero slope of the rate).
    assert abs(a[first + 1]) < 60.0 * abs(amplitude) / duration ** 3 * d * 1.01


def test_step_steer_is_clamped_to_the_rack_limit():
    block = driver(manoeuvre=3, step__start=0.0, step__duration=0.1, step__rack=0.0645, rack__limit=0.05)
    block.initialize(0.0)
    for k in range(200):
        block.step(k * 0.001, 0.001)
    assert block.outputs()["steering.rack"] == 0.05


def test_quintic_against_its_polynomial():
    for sigma in np.linspace(0.0, 1.0, 11):
        x, v, a = quintic(2.0 + 0.5 * sigma, 2.0, 0.5, 0.04)
        assert x == pytest.approx(0.04 * (10 * sigma ** 3 - 15 * sigma ** 4 + 6 * sigma ** 5), abs=1e-16)
        assert v == pytest.approx(0.04 * (30 * sigma ** 2 - 60 * sigma ** 3 + 30 * sigma ** 4) / 0.5, abs=1e-15)
        assert a == pytest.approx(0.04 * (60 * sigma - 180 * sigma ** 2 + 120 * sigma ** 3) / 0.25, abs=1e-14)


# --- speed ----------------------------------------------------------------------------------

@pytest.mark.parametrize("v0", [0.0, 28.0])
def test_speed_pi_drives_a_point_mass_to_the_target(v0):
    """m v̇ = F_wheels − resistance (a resistance the driver is not told of: the integral removes
    it), from rest and from above the target (then it brakes)."""
    target, resistance = 20.0, 400.0
    block = driver(manoeuvre=0, target__speed=target, drive__front_share=0.3)
    block.initialize(0.0)
    speed, h = v0, 0.01
    used_brakes = False
    for k in range(3000):  # 30 s
        block.set("speed", speed)
        out = block.outputs()
        assert_torques_valid(out)
        used_brakes |= out["fl.brake_torque"] > 0.0
        # The front share of the drive: 0.3, split left/right.
        drive = sum(out[f"{w}.drive_torque"] for w in WHEELS)
        if drive > 0.0:
            assert out["fl.drive_torque"] == pytest.approx(0.15 * drive, rel=1e-12)
            assert out["rr.drive_torque"] == pytest.approx(0.35 * drive, rel=1e-12)
        block.step(k * h, h)
        speed += h * (net_force(out) - resistance) / MASS
    assert speed == pytest.approx(target, abs=1e-3)
    if v0 > target:
        assert used_brakes  # too fast: the negative force demand becomes brake torque


# --- braking ----------------------------------------------------------------------------------

def test_brake_feedforward_is_m_a_r_split_exactly():
    decel, share = 6.0, 0.6
    block = driver(manoeuvre=1, brake__start=0.0, brake__decel=decel, brake__front_share=share,
                   speed=20.0, longitudinal_acc=-decel)  # on target: the PI adds nothing
    block.initialize(0.0)
    out = block.outputs()
    total = MASS * decel * RADIUS
    assert out["fl.brake_torque"] == out["fr.brake_torque"] == pytest.approx(total * share / 2, rel=1e-15)
    assert out["rl.brake_torque"] == out["rr.brake_torque"] == pytest.approx(total * (1 - share) / 2, rel=1e-15)
    assert sum(out[f"{w}.brake_torque"] for w in WHEELS) == pytest.approx(total, rel=1e-15)
    assert all(out[f"{w}.drive_torque"] == 0.0 for w in WHEELS)
    # With the PI off, whatever the measurement.
    block = driver(manoeuvre=1, brake__start=0.0, brake__decel=decel, brake__kp=0.0, speed=20.0,
                   longitudinal_acc=3.0)
    block.initialize(0.0)
    assert block.outputs()["rl.brake_torque"] == pytest.approx(total * 0.4 / 2, rel=1e-15)


def test_brake_pi_reaches_the_deceleration_despite_weak_brakes():
    """Hold speed until brake.start, then brake: the point mass's brakes give only 70 % of the
    torque asked for; the PI on the measured deceleration makes up the rest. Stopped, the brake
    holds the feed-forward."""
    decel = 4.0
    block = driver(manoeuvre=1, target__speed=25.0, brake__start=2.0, brake__decel=decel)
    block.initialize(0.0)
    speed, acc, h = 25.0, 0.0, 0.005
    trace = []
    for k in range(1600):  # 8 s: stops at about 8.3 s... keep it short of that
        t = k * h
        block.set("speed", speed)
        block.set("longitudinal_acc", acc)
        out = block.outputs()
        assert_torques_valid(out)
        if t < 2.0:
            assert sum(out[f"{w}.brake_torque"] for w in WHEELS) == 0.0
        else:
            assert all(out[f"{w}.drive_torque"] == 0.0 for w in WHEELS)
        block.step(t, h)
        acc = net_force(out, brake_efficiency=0.7) / MASS
        speed += h * acc
        trace.append((t, acc))
    late = [a for t, a in trace if t > 5.0]
    assert np.mean(late) == pytest.approx(-decel, rel=0.01)
    # Stopped: the feed-forward, held.
    block.set("speed", 0.0)
    block.set("longitudinal_acc", 0.0)
    held = block.outputs()
    block.step(8.0, 1.0)
    assert block.outputs() == held
    assert held["fl.brake_torque"] == pytest.approx(MASS * decel * RADIUS * 0.3, rel=1e-12)


def test_torques_are_never_negative():
    rng = np.random.default_rng(7)
    for manoeuvre in range(4):
        block = driver(manoeuvre=manoeuvre, brake__start=0.5, target__speed=10.0, step__start=0.2)
        block.initialize(0.0)
        for k in range(400):
            block.set("speed", rng.uniform(-5.0, 40.0))
            block.set("longitudinal_acc", rng.uniform(-15.0, 15.0))
            block.set("lateral_acc", rng.uniform(-10.0, 10.0))
            block.step(k * 0.01, 0.01)
            out = block.outputs()
            assert_torques_valid(out)
            assert abs(out["steering.rack"]) <= 0.06


# --- steady circle ---------------------------------------------------------------------------

def bicycle_circle(block, cf, cr, steps, speed=15.0, h=0.001):
    """A linear bicycle model at constant speed steered by the driver (HMMWV-like: mass, yaw
    inertia, axle positions); returns the lateral accelerations at each step."""
    m, iz, a, b = MASS, 3900.0, 1.6, 3.37793 - 1.6
    ratio = block.values["steering.ratio"]
    block.initialize(0.0)
    vy = r = 0.0
    history = []

    def rates(vy, r, delta):
        fy_front = cf * (delta - (vy + a * r) / speed)
        fy_rear = cr * (-(vy - b * r) / speed)
        return (fy_front + fy_rear) / m - speed * r, (a * fy_front - b * fy_rear) / iz, (fy_front + fy_rear) / m

    ay = 0.0
    for k in range(steps):
        block.set("speed", speed)
        block.set("lateral_acc", ay)
        block.set("yaw_rate", r)
        delta = ratio * block.outputs()["steering.rack"]  # road-wheel angle, held over the step
        block.step(k * h, h)
        # RK4 of the bicycle over the step.
        k1 = rates(vy, r, delta)
        k2 = rates(vy + 0.5 * h * k1[0], r + 0.5 * h * k1[1], delta)
        k3 = rates(vy + 0.5 * h * k2[0], r + 0.5 * h * k2[1], delta)
        k4 = rates(vy + h * k3[0], r + h * k3[1], delta)
        vy += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        r += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        ay = rates(vy, r, delta)[2]
        history.append(ay)
    return np.array(history)


def test_circle_feedforward_reaches_the_lateral_acceleration_on_a_bicycle():
    """Neutral steer (cf a = cr b): the kinematic feed-forward alone (PI off) is the linear
    model's steady state; an understeering bicycle needs the PI, which gets there."""
    target, cr, a, b = 3.0, 90000.0, 1.6, 3.37793 - 1.6
    neutral = bicycle_circle(driver(manoeuvre=2, circle__lateral_acc=target, circle__kp=0.0), cr * b / a, cr, 8000)
    assert np.mean(neutral[-1000:]) == pytest.approx(target, rel=0.02)
    understeer = 0.6 * cr * b / a  # a weaker front axle
    open_loop = bicycle_circle(driver(manoeuvre=2, circle__lateral_acc=target, circle__kp=0.0), understeer, cr, 8000)
    assert abs(np.mean(open_loop[-1000:]) / target - 1.0) > 0.1  # the feed-forward alone misses
    closed = bicycle_circle(driver(manoeuvre=2, circle__lateral_acc=target), understeer, cr, 10000)
    assert np.mean(closed[-1000:]) == pytest.approx(target, rel=0.02)
    # Right turn, the same.
    right = bicycle_circle(driver(manoeuvre=2, circle__lateral_acc=-target), understeer, cr, 10000)
    assert np.mean(right[-1000:]) == pytest.approx(-target, rel=0.02)


def test_circle_rack_rate_and_acceleration_are_the_derivatives():
    """Held measurements: the command is the feed-forward plus a growing integral; the filter's
    rack, rate and acceleration agree with finite differences of the rack output."""
    block = driver(manoeuvre=2, circle__lateral_acc=4.0, speed=12.0, lateral_acc=3.5)
    block.initialize(0.0)
    d = 0.001
    outs = [block.outputs()]
    for k in range(3000):
        block.step(k * d, d)
        outs.append(block.outputs())
    x = np.array([o["steering.rack"] for o in outs])
    v = np.array([o["steering.rack_v"] for o in outs])
    a = np.array([o["steering.rack_a"] for o in outs])
    assert 0.01 < np.abs(x).max() < 0.05  # it moves, and stays off the clamp (where the command kinks)
    for i in range(2, len(outs) - 2):
        # The stencil's error, d^4/30 times the fifth derivative (about 5 w^5 times the command's
        # jump at the start), is below 1e-8 of the peaks here.
        assert _fd1(x[i - 2:i + 3], d) == pytest.approx(v[i], abs=1e-7 * np.abs(v).max()), i
        assert _fd1(v[i - 2:i + 3], d) == pytest.approx(a[i], abs=1e-7 * np.abs(a).max()), i
    assert v[0] == 0.0 and x[0] == 0.0  # it starts at rest and moves smoothly from there


# --- state, faults ---------------------------------------------------------------------------

@pytest.mark.parametrize("manoeuvre", [1, 2])
def test_state_restore_is_bit_identical(manoeuvre):
    def feed(block, k):
        block.set("speed", 15.0 + math.sin(0.01 * k))
        block.set("lateral_acc", 2.0 * math.cos(0.02 * k))
        block.set("longitudinal_acc", -3.0 + math.sin(0.03 * k))

    block = driver(manoeuvre=manoeuvre, brake__start=0.3)
    block.initialize(0.0)
    h = 0.004
    for k in range(100):
        feed(block, k)
        block.step(k * h, h)
    saved = json.loads(json.dumps(block.state()))
    values = dict(block.values)
    expected = []
    for k in range(100, 300):
        feed(block, k)
        block.step(k * h, h)
        expected.append(block.outputs())
    other = Driver()
    other.values.update(values)
    other.restore(saved)
    for k, out in zip(range(100, 300), expected):
        feed(other, k)
        other.step(k * h, h)
        assert other.outputs() == out


def test_data_sets_the_defaults():
    block = Driver({"vehicle.mass": 3000.0, "wheelbase": 3.0, "manoeuvre": 2})
    assert block.values["vehicle.mass"] == 3000.0 and block.values["manoeuvre"] == 2.0
    assert next(s for s in block.signals if s.name == "wheelbase").start == 3.0
    assert Driver({}).values == Driver().values
    for data, words in (({"mass": 3.0}, "'mass' is not a parameter"),
                        ({"speed": 3.0}, "'speed' is not a parameter"),
                        ({"wheel.radius": 5.0}, r"wheel.radius = 5.0 m: outside 0.1 .. 2.0"),
                        ({"wheel.radius": "big"}, "must be a number"),
                        ({"manoeuvre": 4.0}, "outside 0.0 .. 3.0"),
                        ({"manoeuvre": 2.5}, "must be one of")):
        with pytest.raises(BlockError, match=words):
            Driver(data)


def test_bad_values_are_named():
    block = Driver()
    with pytest.raises(BlockError, match=r"manoeuvre = 1.5: must be one of \[0, 1, 2, 3\]"):
        block.set("manoeuvre", 1.5)
    with pytest.raises(BlockError, match=r"steering.ratio = 0.01 rad/m.*at least 0.1"):
        block.set("steering.ratio", 0.01)
    with pytest.raises(BlockError, match="before initialize"):
        block.step(0.0, 0.01)
    block.initialize(0.0)
    with pytest.raises(BlockError, match="h = 0.0"):
        block.step(0.0, 0.0)
    with pytest.raises(BlockError, match="'state' must be 5"):
        block.restore({"ready": True, "time": 0.0, "state": [0.0] * 4})
