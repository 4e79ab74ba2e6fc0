"""Bad values, times and states through fmpy: one regression test for each finding of the issue
"An FMU that survives a careless or hostile master" that concerns values (the calling-sequence
findings, crashes and value references are in tests/test_fmi_calls.py).

Every refused call must return fmi2Error with a message naming the thing, the value and the
limit, and leave the instance exactly as it was: the outputs afterwards are bit-identical to
those of an instance that never received the call.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from fmu_helpers import FMI2_ERROR, Logger, initialize, instantiate, outputs, road_step, run

H = 1e-3
ROAD = road_step(5, 0.02)


@pytest.fixture(params=("swing_arm", "double_wishbone", "hmmwv_front"))
def fmu(request, fmus):
    return fmus[request.param]


@pytest.fixture
def dw(fmus):
    return fmus["double_wishbone"]


def var(fmu, name):
    (v,) = [v for v in fmu.md.modelVariables if v.name == name]
    return v


def refused(logger, call, *words):
    """`call` returns fmi2Error and logs exactly one error containing every word."""
    logger.clear()
    with pytest.raises(FMICallException) as info:
        call()
    assert info.value.status == FMI2_ERROR
    errors = logger.errors()
    assert len(errors) == 1, logger.messages
    for word in words:
        assert word in errors[0], (word, errors[0])
    return errors[0]


class Pair:
    """An instance that gets the bad calls and a shadow that never does: equal outputs after."""

    def __init__(self, fmu, start_values=None, name="pair"):
        self.fmu = fmu
        self.logger = Logger()
        self.main = instantiate(fmu, f"{name}_main", self.logger)
        self.shadow = instantiate(fmu, f"{name}_shadow")
        for s in (self.main, self.shadow):
            initialize(s, fmu, start_values)

    def both(self, h, n, road=ROAD, k0=0):
        a = run(self.main, self.fmu, h, n, road, k0)
        b = run(self.shadow, self.fmu, h, n, road, k0)
        assert a.tobytes() == b.tobytes()
        return a

    def free(self):
        for s in (self.main, self.shadow):
            s.freeInstance()


@pytest.fixture
def pair(fmu):
    p = Pair(fmu)
    yield p
    p.free()


# -- absurd but finite values ------------------------------------------------------------------

@pytest.mark.parametrize("name, value", [("wheel.spin", 1e300), ("tyre.Fx", 1.797e308),
                                         ("chassis.vel.z", 1e307), ("road.dz", -1e300),
                                         ("wheel.spin_acc", 1e20), ("tyre.Fy", -1e9),
                                         ("chassis.angvel.z", 150.0), ("chassis.angvel.x", -1e3),
                                         ("chassis.pitch", 1.6), ("chassis.pitch", -1.6),
                                         ("chassis.angacc.y", 2e4), ("chassis.acc.x", -1e5),
                                         ("chassis.pos.z", 1e5), ("wheel_load.force.z", 1e6),
                                         ("wheel_load.moment.y", -1e300)])
def test_absurd_input_is_refused_and_changes_nothing(pair, name, value):
    fmu = pair.fmu
    pair.both(H, 10)
    limit = var(fmu, name).max if value > 0 else var(fmu, name).min
    side = "maximum" if value > 0 else "minimum"
    refused(pair.logger, lambda: pair.main.setReal([fmu.vr[name]], [value]),
            name, f"{value:.6g}", f"{side} {float(limit):.6g}")
    rows = pair.both(H, 20, k0=10)
    assert np.all(np.isfinite(rows))


@pytest.mark.parametrize("name, value", [("chassis.angvel.z", math.nan),
                                         ("chassis.angvel.z", -math.inf),
                                         ("chassis.pitch", math.nan), ("chassis.yaw", math.inf),
                                         ("wheel_load.force.x", math.nan)])
def test_non_finite_chassis_input_is_refused_and_changes_nothing(pair, name, value):
    fmu = pair.fmu
    pair.both(H, 10)
    refused(pair.logger, lambda: pair.main.setReal([fmu.vr[name]], [value]), name, str(value),
            "finite")
    pair.both(H, 20, k0=10)


STEERED = ("double_wishbone", "hmmwv_front")


@pytest.fixture(params=STEERED)
def steered_fmu(request, fmus):
    return fmus[request.param]


@pytest.mark.parametrize("side", ["min", "max"])
def test_rack_beyond_the_models_range_is_refused_before_and_after_initialization(steered_fmu, side):
    """steering.rack's range is the model file's [steering] range: beyond it, fmi2Error naming
    the variable, the value and the limit; before initialization the start stands, after it
    nothing changes."""
    fmu = steered_fmu
    limit = float(getattr(var(fmu, "steering.rack"), side))
    bad = limit + (0.001 if side == "max" else -0.001)
    words = ["steering.rack", f"{bad:.6g} m",
             f"{'maximum' if side == 'max' else 'minimum'} {limit:.6g} m"]
    logger = Logger()
    early = instantiate(fmu, "rack_early", logger)
    try:
        refused(logger, lambda: early.setReal([fmu.vr["steering.rack"]], [bad]), *words)
        early.setReal([fmu.vr["steering.rack"]], [limit])  # the limit itself is in range
        initialize(early, fmu)
        assert early.getReal([fmu.vr["steering.rack"]]) == [limit]
    finally:
        early.freeInstance()
    pair = Pair(fmu, {"steering.rack": 0.5 * limit}, name="rack")
    try:
        pair.both(H, 10)
        refused(pair.logger, lambda: pair.main.setReal([fmu.vr["steering.rack"]], [bad]), *words)
        vrs = [fmu.vr["road.z"], fmu.vr["steering.rack"]]  # all or nothing: no road.z either
        refused(pair.logger, lambda: pair.main.setReal(vrs, [0.01, bad]), *words)
        pair.both(H, 20, k0=10)
    finally:
        pair.free()


def test_rack_driven_out_of_range_by_a_step_is_refused_and_changes_nothing(steered_fmu):
    """The rack held with its velocity (0.8 m/s from 5 mm inside the range) leaves the range
    in the step from 6 ms: fmi2Error naming the rack, its value and the limit; the state and
    the outputs are as before the step, the master slows the rack and goes on exactly as an
    instance that never tried, and after fmi2Reset the instance runs as a fresh one."""
    fmu = steered_fmu
    hi = float(var(fmu, "steering.rack").max)
    start = {"steering.rack": hi - 0.005, "steering.rack_v": 0.8}
    pair = Pair(fmu, start, name="rack_step")
    fresh = None
    try:
        pair.both(H, 6)
        before = outputs(pair.main, fmu)
        refused(pair.logger,
                lambda: pair.main.doStep(currentCommunicationPoint=6 * H, communicationStepSize=H),
                "fmi2DoStep", "t = 0.006 s", f"rack {hi:+.6g}", "beyond the rack range",
                f"{hi:+.6g} m)")
        assert outputs(pair.main, fmu).tobytes() == before.tobytes()
        for s in (pair.main, pair.shadow):
            s.setReal([fmu.vr["steering.rack_v"]], [0.0])
        rows = pair.both(H, 20, k0=6)
        assert np.all(np.isfinite(rows))
        pair.main.reset()
        fresh = instantiate(fmu, "rack_step_fresh")
        for s in (pair.main, fresh):
            initialize(s, fmu, start)
        a, b = run(pair.main, fmu, H, 6, ROAD), run(fresh, fmu, H, 6, ROAD)
        assert a.tobytes() == b.tobytes()
        for s in (pair.main, fresh):  # the same refusal again
            with pytest.raises(FMICallException):
                s.doStep(currentCommunicationPoint=6 * H, communicationStepSize=H)
        assert outputs(pair.main, fmu).tobytes() == outputs(fresh, fmu).tobytes()
    finally:
        pair.free()
        if fresh is not None:
            fresh.freeInstance()


def test_rack_inputs_do_not_exist_on_an_unsteered_corner(fmus):
    fmu = fmus["swing_arm"]
    assert not [name for name in fmu.vr if name.startswith("steering.")]


def test_every_input_and_parameter_declares_a_range(fmu):
    for v in fmu.md.modelVariables:
        if v.causality in ("input", "parameter"):
            assert v.min is not None and v.max is not None, v.name
            assert float(v.min) <= float(v.start) <= float(v.max), v.name


def test_absurd_free_length_is_refused(dw):
    logger = Logger()
    slave = instantiate(dw, "free_length", logger)
    try:
        refused(logger, lambda: slave.setReal([dw.vr["spring.free_length"]], [1.797e308]),
                "spring.free_length", "maximum")
        initialize(slave, dw)  # the start value stands
        assert slave.getReal([dw.vr["spring.free_length"]]) == [dw.start("spring.free_length")]
    finally:
        slave.freeInstance()


# -- parameters that break the model -----------------------------------------------------------

def test_zero_tyre_stiffness_is_refused_when_set(dw):
    logger = Logger()
    slave = instantiate(dw, "k0", logger)
    try:
        refused(logger, lambda: slave.setReal([dw.vr["tyre.stiffness"]], [0.0]),
                "tyre.stiffness", "below its minimum")
        initialize(slave, dw)
        assert np.all(np.isfinite(run(slave, dw, H, 10, ROAD)))
    finally:
        slave.freeInstance()


def test_parameter_that_breaks_initialization_is_an_error_and_the_master_can_retry(dw):
    """A free length in range that makes the spring pull the wheel off the road: the exit of
    initialization says so with fmi2Error; the master sets a sensible value and initializes."""
    logger = Logger()
    slave = instantiate(dw, "retry", logger)
    shadow = instantiate(dw, "retry_shadow")
    try:
        low = float(var(dw, "spring.free_length").min)
        slave.setupExperiment(startTime=0.0)
        slave.setReal([dw.vr["spring.free_length"]], [low])
        slave.enterInitializationMode()
        refused(logger, slave.exitInitializationMode, "fmi2ExitInitializationMode", "initialization failed")
        slave.setReal([dw.vr["spring.free_length"]], [dw.start("spring.free_length")])
        slave.exitInitializationMode()
        initialize(shadow, dw)
        a, b = run(slave, dw, H, 30, ROAD), run(shadow, dw, H, 30, ROAD)
        assert a.tobytes() == b.tobytes()
    finally:
        slave.freeInstance()
        shadow.freeInstance()


# -- atomic calls --------------------------------------------------------------------------------

def test_refused_multi_value_set_changes_nothing(pair):
    fmu = pair.fmu
    pair.both(H, 10)
    refused(pair.logger, lambda: pair.main.setReal([fmu.vr["tyre.Fx"], fmu.vr["road.z"]], [500.0, math.nan]),
            "road.z", "nan", "finite")
    assert pair.main.getReal([fmu.vr["tyre.Fx"]]) == [0.0]
    refused(pair.logger, lambda: pair.main.setReal([fmu.vr["tyre.stiffness"], fmu.vr["gravity"]],
                                                   [2 * fmu.start("tyre.stiffness"), 9.0]),
            "gravity", "fixed parameter")
    assert pair.main.getReal([fmu.vr["tyre.stiffness"]]) == [fmu.start("tyre.stiffness")]
    pair.both(H, 20, k0=10)


def test_road_reach_is_judged_on_the_whole_call(pair):
    """Road height and chassis height (chassis.pos.z, the heave input before the 6-DOF
    interface) set together: the reach depends on both, not on their order."""
    fmu = pair.fmu
    s_max = float(var(fmu, "initial.travel").max)
    # the road alone is beyond reach, with the chassis 0.1 m higher it is not
    road, height = s_max + 0.05, fmu.start("chassis.pos.z") + 0.1
    vr_road, vr_height = fmu.vr["road.z"], fmu.vr["chassis.pos.z"]
    refused(pair.logger, lambda: pair.main.setReal([vr_road], [road]), "road.z", f"{s_max:.6g}")
    for s, order in ((pair.main, [(vr_road, road), (vr_height, height)]),
                     (pair.shadow, [(vr_height, height), (vr_road, road)])):
        s.setReal([vr for vr, _ in order], [v for _, v in order])
    a = run(pair.main, fmu, H, 5)
    b = run(pair.shadow, fmu, H, 5)
    assert a.tobytes() == b.tobytes()


def test_road_beyond_reach_is_refused_before_initialization(dw):
    logger = Logger()
    slave = instantiate(dw, "early", logger)
    try:
        s_max = float(var(dw, "initial.travel").max)
        refused(logger, lambda: slave.setReal([dw.vr["road.z"]], [s_max + 0.01]),
                "road.z", "reach", f"{s_max:.6g}")
        initialize(slave, dw)
        assert slave.getReal([dw.vr["road.z"]]) == [0.0]
    finally:
        slave.freeInstance()


# -- times and steps -----------------------------------------------------------------------------

@pytest.mark.parametrize("t, h, words", [(math.nan, H, ["t = nan", "finite"]),
                                         (0.01, math.nan, ["nan", "finite"]),
                                         (0.01, math.inf, ["inf", "finite"]),
                                         (math.inf, H, ["inf", "finite"])])
def test_non_finite_step_time_is_refused(pair, t, h, words):
    pair.both(H, 10)
    refused(pair.logger, lambda: pair.main.doStep(currentCommunicationPoint=t, communicationStepSize=h),
            "fmi2DoStep", *words)
    pair.both(H, 10, k0=10)


def test_step_needing_too_many_internal_steps_is_refused_at_once(dw):
    """solver.max_step at its minimum and one 99.9 s step took 27 minutes: now refused before
    the step starts, naming the bound and the two ways out."""
    logger = Logger()
    slave = instantiate(dw, "hang", logger)
    try:
        initialize(slave, dw, {"solver.max_step": float(var(dw, "solver.max_step").min)})
        started = time.perf_counter()
        refused(logger, lambda: slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=99.9),
                "99.9 s", "100000", "shorter communication step", "larger solver.max_step")
        assert time.perf_counter() - started < 1.0
        slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)  # still usable
    finally:
        slave.freeInstance()


@pytest.mark.parametrize("start, stop, words", [(math.nan, 1.0, ["startTime = nan"]),
                                                (math.inf, None, ["startTime = inf"]),
                                                (1.0, 0.5, ["stopTime = 0.5", "before startTime"]),
                                                (0.0, math.nan, ["stopTime = nan"])])
def test_bad_experiment_is_refused(dw, start, stop, words):
    logger = Logger()
    slave = instantiate(dw, "experiment", logger)
    try:
        refused(logger, lambda: slave.setupExperiment(startTime=start, stopTime=stop), *words)
        initialize(slave, dw)  # the defaults stand: start at 0
        slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
    finally:
        slave.freeInstance()


def test_step_past_the_stop_time_is_refused(dw):
    logger = Logger()
    slave = instantiate(dw, "stop", logger)
    try:
        slave.setupExperiment(startTime=0.0, stopTime=0.01)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        for k in range(10):
            slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        refused(logger, lambda: slave.doStep(currentCommunicationPoint=10 * H, communicationStepSize=H),
                "past the stop time", "0.01")
    finally:
        slave.freeInstance()


# -- the FMU state is the whole state ------------------------------------------------------------

def test_restore_brings_back_tunable_parameters(fmu):
    """Save, change tyre.stiffness, restore: the replay is bit-identical (it was 1745.00 N
    against 1716.69 N in a joint force)."""
    slave = instantiate(fmu, "tunable")
    try:
        initialize(slave, fmu)
        run(slave, fmu, H, 20, ROAD)
        state = slave.getFMUstate()
        first = run(slave, fmu, H, 30, ROAD, k0=20)
        slave.setReal([fmu.vr["tyre.stiffness"]], [1.5 * fmu.start("tyre.stiffness")])
        slave.setFMUstate(state)
        assert slave.getReal([fmu.vr["tyre.stiffness"]]) == [fmu.start("tyre.stiffness")]
        again = run(slave, fmu, H, 30, ROAD, k0=20)
        assert first.tobytes() == again.tobytes()
        slave.freeFMUstate(state)
    finally:
        slave.freeInstance()


def test_state_with_changed_parameters_restores_on_a_reset_instance(fmu):
    """A state taken after tunable and fixed parameter changes and a road step, serialized,
    restored on a reset instance (never re-solving its equilibrium): the same continuation."""
    changes = {"tyre.stiffness": 1.2 * fmu.start("tyre.stiffness"), "gravity": 9.5}
    slave = instantiate(fmu, "reset_restore")
    try:
        initialize(slave, fmu, {"gravity": 9.5})
        run(slave, fmu, H, 20, ROAD)
        slave.setReal([fmu.vr["tyre.stiffness"]], [changes["tyre.stiffness"]])
        run(slave, fmu, H, 10, ROAD, k0=20)
        state = slave.getFMUstate()
        blob = slave.serializeFMUstate(state)
        first = run(slave, fmu, H, 30, ROAD, k0=30)
        slave.reset()
        restored = slave.deSerializeFMUstate(blob)
        slave.setFMUstate(restored)
        assert slave.getReal([fmu.vr[n] for n in changes]) == list(changes.values())
        again = run(slave, fmu, H, 30, ROAD, k0=30)
        assert first.tobytes() == again.tobytes()
    finally:
        slave.freeInstance()


def _payload(blob):
    """The JSON part of a serialized state (after the shim's header line)."""
    header, _, payload = bytes(blob).partition(b"\n")
    assert header.startswith(b"suspension-fmu-state ")
    return header + b"\n", json.loads(payload)


@pytest.mark.parametrize("edit, words", [
    (lambda s: s["values"].__setitem__(0, float("nan")), ["values[0]", "nan", "finite"]),
    (lambda s: s["corner"].__setitem__(1, float("inf")), ["corner[1]", "inf"]),
    (lambda s: s.__setitem__("format", 99), ["format = 99"]),
    (lambda s: s["values"].pop(), ["values", "list of"]),
])
def test_edited_serialized_state_is_refused_naming_the_field(dw, edit, words):
    logger = Logger()
    slave = instantiate(dw, "edited", logger)
    try:
        initialize(slave, dw)
        run(slave, dw, H, 10, ROAD)
        state = slave.getFMUstate()
        header, content = _payload(slave.serializeFMUstate(state))
        edit(content)
        blob = header + json.dumps(content).encode()
        before = outputs(slave, dw)
        refused(logger, lambda: slave.deSerializeFMUstate(blob), *words)
        after = outputs(slave, dw)
        assert before.tobytes() == after.tobytes()
        slave.setFMUstate(state)  # the good state still restores
    finally:
        slave.freeInstance()


def test_state_holds_every_variable(dw):
    slave = instantiate(dw, "whole")
    try:
        initialize(slave, dw)
        header, content = _payload(slave.serializeFMUstate(slave.getFMUstate()))
        assert len(content["values"]) == len(dw.md.modelVariables)
        assert content["format"] == 2  # 2: the 6-DOF chassis, the rack and the wheel load
        assert content["corner"] is not None and content["ride_height"] is not None
        assert content["ride_height"] == dw.start("chassis.pos.z")  # built-in tyre as shipped
    finally:
        slave.freeInstance()


def test_state_with_a_tunable_that_would_fail_initialization_restores(fmus):
    """A tunable accepted while stepping (a free length that lifts the wheel off the road at
    rest) cannot initialize a corner, but a state taken with it restores on a reset instance:
    restoring builds no start (found by the fuzz test: the static tyre load check refused it)."""
    fmu = fmus["swing_arm"]
    slave = instantiate(fmu, "lifted")
    try:
        initialize(slave, fmu)
        run(slave, fmu, H, 5, ROAD)
        low = float(var(fmu, "spring.free_length").min)
        slave.setReal([fmu.vr["spring.free_length"]], [low])
        state = slave.getFMUstate()
        blob = slave.serializeFMUstate(state)
        first = run(slave, fmu, H, 3, ROAD, k0=5)
        slave.reset()
        slave.setReal([fmu.vr["spring.free_length"]], [low])
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        with pytest.raises(FMICallException):  # the same value cannot start a corner ...
            slave.exitInitializationMode()
        slave.setFMUstate(slave.deSerializeFMUstate(blob))  # ... but its state restores
        again = run(slave, fmu, H, 3, ROAD, k0=5)
        assert first.tobytes() == again.tobytes()
    finally:
        slave.freeInstance()
