"""The slave of a block FMU (chassis, tyre, driver): a thin adapter between FMI calls and a
`vehicle.block.Block`.

The generated script inside each block FMU subclasses `BlockSlave` and sets `block_class` to
the block's class from the FMU's own vendored copy of the `vehicle` package. The block's data
(the parsed data file) is `resources/block.json`. Variables are the block's signals, in order:
value reference k is signal k. The fault policy is the corner's (README, "Faults"): every
refused call returns fmi2Error with a message naming the thing, the value and the limit, and
changes nothing.
"""

import json
import math
from pathlib import Path

from .guards import GuardedSlave, Refused, checked, is_number, never_raises
from .variables import FmuVariable

DATA_FILE = "block.json"
STATE_FORMAT = 1  # version of the JSON a block FMU's state serializes to
MAX_STEP = 100.0  # s: the longest communication step accepted (as the corner's)
MAX_INTERNAL_STEPS = 100_000  # per fmi2DoStep, of solver.max_step (as the corner's): no call hangs

_CAUSALITY = {  # signal kind -> (causality, variability, initial)
    "input": ("input", "continuous", None),
    "output": ("output", "continuous", None),
    "parameter": ("parameter", "tunable", "exact"),
    "fixed": ("parameter", "fixed", "exact"),
}


def variables(signals):
    """The FMU variables of a block's signals (value reference = position)."""
    out = []
    for s in signals:
        causality, variability, initial = _CAUSALITY[s.kind]
        is_output = s.kind == "output"
        out.append(FmuVariable(s.name, causality, variability, s.unit, s.description,
                               start=None if is_output else float(s.start), initial=initial,
                               min=None if is_output else s.min, max=None if is_output else s.max))
    return out


class BlockSlave(GuardedSlave):
    """One block as an FMI 2.0 co-simulation slave."""

    block_class = None  # set by the generated script: the vendored block class
    _spec = _data = None  # the variables and the data, kept on the class for `_fmu_state_from_bytes`

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.data = json.loads((Path(self.resources) / DATA_FILE).read_text())
        self.block = self.block_class(self.data)
        self.spec = variables(self.block.signals)
        type(self)._spec, type(self)._data = self.spec, self.data
        self.names = [v.name for v in self.spec]
        self.outputs = [i for i, v in enumerate(self.spec) if v.causality == "output"]
        self.values = [0.0 if v.start is None else v.start for v in self.spec]
        self.initialized = False  # fmi2ExitInitializationMode succeeded
        self.fresh = False  # output values match the block's state and inputs
        self.time = 0.0
        self.start_time, self.stop_time = 0.0, None

    # -- errors -------------------------------------------------------------------------------

    # -- values -------------------------------------------------------------------------------

    @never_raises
    def set_real(self, vrs, values):
        """All or nothing: every value is checked before the block sees any."""
        changes = {}
        for vr, value in zip(vrs, values):
            var = self._variable(vr, "fmi2SetReal")
            if var.causality == "output":
                raise Refused(f"fmi2SetReal: {var.name} is an output and cannot be set")
            value = checked(var, value, "fmi2SetReal")
            if var.variability == "fixed" and self.initialized:
                raise Refused(f"fmi2SetReal: {var.name} = {value:.6g} {var.unit} refused: a fixed "
                              "parameter is set before initialization (or after fmi2Reset) only")
            changes[vr] = value
        before = {vr: self.block.values[self.names[vr]] for vr in changes}
        try:
            for vr, value in changes.items():
                self.block.set(self.names[vr], value)
        except ValueError as exc:
            for vr, value in before.items():
                self.block.values[self.names[vr]] = value
            raise Refused(f"fmi2SetReal: {exc}") from None
        for vr, value in changes.items():
            self.values[vr] = value
        self.fresh = False

    @never_raises
    def get_real(self, vrs):
        for vr in vrs:
            self._variable(vr, "fmi2GetReal")
        if not self.fresh:
            self._refresh()
        result = [self.values[vr] for vr in vrs]
        for vr, value in zip(vrs, result):
            if not math.isfinite(value):
                raise Refused(f"fmi2GetReal: {self.names[vr]} = {value} is not finite: the "
                              "model left its valid range")
        return result

    def _refresh(self):
        """Outputs from the block; before initialization from a start computed on the spot
        (masters read outputs in initialization mode to propagate them)."""
        if not self.initialized:
            # Initialization mode: outputs of the start the present values give. Where they do
            # not make one yet (other FMUs' outputs still at their starts, e.g. a zero wheel
            # axis), the outputs keep their values and the reason is logged: not an error while
            # the master propagates; fmi2ExitInitializationMode judges the final values.
            try:
                self.block.initialize(self.start_time)
                out = self.block.outputs()
            except ValueError as exc:
                self.log(f"fmi2GetReal in initialization mode: the outputs keep their start "
                         f"values until the inputs and parameters make a start: {exc}")
                return
        else:
            try:
                out = self.block.outputs()
            except ValueError as exc:  # inputs set since that make no outputs (the step refuses them too)
                raise Refused(f"fmi2GetReal: the outputs cannot be computed: {exc}") from None
        for vr in self.outputs:
            self.values[vr] = float(out[self.names[vr]])
        self.fresh = True

    # -- FMI calls ----------------------------------------------------------------------------

    @never_raises
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._set_experiment(start_time, stop_time, tolerance)
        self.time = self.start_time
        self.fresh = False

    @never_raises
    def enter_initialization_mode(self):
        pass

    @never_raises
    def exit_initialization_mode(self):
        try:
            self.block.initialize(self.start_time)
            self.block.outputs()  # the final values must make outputs (e.g. a unit wheel axis)
        except ValueError as exc:  # the instance stays in initialization mode
            raise Refused(f"fmi2ExitInitializationMode: initialization failed: {exc}") from None
        self.time = self.start_time
        self.initialized = True
        self.fresh = False

    @never_raises
    def terminate(self):
        pass

    @never_raises
    def do_step(self, current_time, step_size):
        if not self.initialized:
            raise Refused("fmi2DoStep: cannot step: the FMU is not initialized")
        if not (math.isfinite(current_time) and math.isfinite(step_size)):
            raise Refused(f"fmi2DoStep at t = {current_time!r} s by {step_size!r} s: time and step "
                          "must be finite numbers")
        if abs(current_time - self.time) > 1e-9 * max(1.0, abs(self.time)):
            raise Refused(f"fmi2DoStep at t = {current_time!r} s, but the FMU is at t = {self.time!r} s "
                          "(restore a state to step from another time)")
        if not 0.0 < step_size <= MAX_STEP:
            raise Refused(f"fmi2DoStep: communication step {step_size!r} s: must be positive and at "
                          f"most {MAX_STEP:g} s")
        end = self.time + step_size
        if self.stop_time is not None and end > self.stop_time * (1 + 1e-12) + 1e-12:
            raise Refused(f"fmi2DoStep: a step to t = {end!r} s goes past the stop time "
                          f"{self.stop_time!r} s given to fmi2SetupExperiment")
        max_step = self.block.values.get("solver.max_step")  # every block has one
        n = math.ceil(step_size / max_step - 1e-9) if max_step else 1
        if n > MAX_INTERNAL_STEPS:
            raise Refused(f"fmi2DoStep: communication step {step_size:.6g} s needs {n} internal steps "
                          f"of at most {max_step:.6g} s (solver.max_step), more than the bound "
                          f"{MAX_INTERNAL_STEPS}: take a shorter communication step (at most "
                          f"{MAX_INTERNAL_STEPS * max_step:.6g} s) or a larger solver.max_step")
        try:
            self.block.step(self.time, step_size)
        except ValueError as exc:
            raise Refused(f"fmi2DoStep: step from t = {current_time:.6g} s by {step_size:.6g} s "
                          f"refused: {exc}") from None
        self.time = end
        self.fresh = False
        return True

    # -- FMU state: every value, the times and the block's own state ---------------------------

    @never_raises
    def _get_fmu_state(self):
        return {"format": STATE_FORMAT, "values": list(self.values), "time": self.time,
                "start_time": self.start_time, "stop_time": self.stop_time,
                "initialized": self.initialized,
                "block": self.block.state() if self.initialized else None}

    @never_raises
    def _set_fmu_state(self, state):
        problem = self.state_problem(self.spec, state)
        if problem:
            raise Refused(f"fmi2SetFMUstate: {problem}")
        problem, block = self._block_from_state(state)
        if problem:
            raise Refused(f"fmi2SetFMUstate: {problem}")
        self.block, self.values = block, [float(v) for v in state["values"]]
        self.time, self.start_time = float(state["time"]), float(state["start_time"])
        self.stop_time, self.initialized = state["stop_time"], bool(state["initialized"])
        self.fresh = False

    @classmethod
    def _block_from_state(cls, state):
        """('', a fresh block in the (checked) state) or (what does not fit, None): nothing of
        an old block survives a restore."""
        block = cls.block_class(cls._data)
        try:
            for var, value in zip(cls._spec, state["values"]):
                if var.causality != "output":
                    block.set(var.name, float(value))
            if state["initialized"]:
                block.initialize(float(state["start_time"]))
                block.restore(state["block"])
        except (ValueError, KeyError, TypeError) as exc:
            return f"the state does not fit this FMU: {exc}", None
        return "", block

    @staticmethod
    def state_problem(spec, state):
        """What is wrong with a (deserialized) FMU state, naming the field; '' if nothing."""
        if not isinstance(state, dict):
            return f"the state is a {type(state).__name__}, not a JSON object"
        if "error" in state:
            return str(state["error"])
        if state.get("format") != STATE_FORMAT:
            return f"format = {state.get('format')!r}: this FMU reads state format {STATE_FORMAT}"
        missing = {"values", "time", "start_time", "stop_time", "initialized", "block"} - set(state)
        if missing:
            return f"fields missing: {sorted(missing)}"
        values = state["values"]
        if not (isinstance(values, list) and len(values) == len(spec)):
            return f"values: a list of {len(spec)} numbers expected"
        for i, (var, value) in enumerate(zip(spec, values)):
            if not is_number(value):
                return f"values[{i}] ({var.name}) = {value!r}: must be a finite number"
            try:
                checked(var, value, f"values[{i}]", ranged=var.causality != "output")
            except Refused as exc:
                return str(exc)
        for key in ("time", "start_time") + (("stop_time",) if state["stop_time"] is not None else ()):
            if not (is_number(state[key]) and math.isfinite(state[key])):
                return f"{key} = {state[key]!r}: must be a finite number"
        return ""

    @classmethod
    def _fmu_state_from_bytes(cls, data):
        """The state, or {"error": text}: the shim refuses the deserialization with that text."""
        try:
            state = json.loads(bytes(data).decode("utf-8"))
        except Exception as exc:  # noqa: BLE001 - never raise into pythonfmu
            return {"error": f"the serialized FMU state is not UTF-8 JSON: {type(exc).__name__}: {exc}"}
        if cls._spec is None:
            return state  # no instance yet: fmi2SetFMUstate checks it
        # The block's own part too (a NaN in its state is refused here, not first when set).
        try:
            problem = cls.state_problem(cls._spec, state) or cls._block_from_state(state)[0]
        except Exception as exc:  # noqa: BLE001 - never raise into pythonfmu
            problem = f"the state does not fit this FMU: {type(exc).__name__}: {exc}"
        return {"error": problem} if problem else state
