"""The FMU's slave: a thin adapter between FMI calls and the dynamics core.

The generated script inside each FMU subclasses `SuspensionSlave` and sets `core` to the FMU's
own vendored copy of the `suspension` package, so two FMUs in one process never share modules.
The base class is the FMU's own `fmi2slave.Fmi2Slave` (the protocol of pythonfmu's binary), so
nothing here needs the pythonfmu package; the variables are `interface.variables`, which the
build also writes into modelDescription.xml.

No callback raises. A Python exception that reaches pythonfmu's C++ comes back as fmi2Fatal,
and a second one in the same instance crashes the host (pythonfmu 0.7.0 releases its objects
twice). So every callback catches its own errors: a refused call is logged with status
fmi2Error (the FMU's native shim turns that into the fmi2Error return code) and changes
nothing. The shim checks the calling sequence (the FMI 2.0 state table), value references and
types before a call gets here; this module checks values, times and states.
"""

import dataclasses
import functools
import json
import math
import sys
from pathlib import Path

from . import hot, interface
from .guards import GuardedSlave, Refused, checked, is_number, never_raises

MODEL_FILE = "model.json"  # the parsed model file (model.toml beside it is for people)
TABLES_FILE = "tables.npz"
VARIANT_FILE = "variant.json"
STATE_FORMAT = 2  # version of the JSON the FMU state serializes to (2: 6-DOF chassis, rack, wheel load)
HOT_MODULE = "_suspension_fmu_hot"  # where the shim (native/python_hot.c) looks for its slave


class SuspensionSlave(GuardedSlave):
    """One suspension corner as an FMI 2.0 co-simulation slave."""

    core = None  # the vendored `suspension` package, set by the generated script
    _spec = None  # the variables, kept on the class for `_fmu_state_from_bytes`

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        core = self.core
        folder = Path(self.resources)
        # The build checked the equations and solved the tables: only the data checks here.
        self.base_model = core.model.load_model_json(folder / MODEL_FILE, check_equations=False)
        variant = json.loads((folder / VARIANT_FILE).read_text())
        if variant.get("mirror"):  # a right-hand corner built from left-hand data
            self.base_model = core.model.mirror(self.base_model, name=variant["name"])
        self.tables_file = folder / TABLES_FILE
        # Solved by the build for the model as shipped: the start of chassis.pos.z, and the
        # static tyre deflection that bounds the road's reach before the corner is built.
        self.ride_height = float(variant["ride_height"])
        self.static_deflection = float(variant["static_deflection"])
        self.spec = interface.variables(self.base_model, core.corner.INPUTS, self.ride_height)
        type(self)._spec = self.spec
        self.names = [v.name for v in self.spec]
        self.index = {name: i for i, name in enumerate(self.names)}
        self.input_vrs = {vr: interface.INPUTS[v.name] for vr, v in enumerate(self.spec) if v.causality == "input"}
        self.values = [v.start if v.start is not None else 0.0 for v in self.spec]
        self.outputs = [i for i, v in enumerate(self.spec) if v.causality == "output"]
        self.output_set = frozenset(self.outputs)
        self._shipped = None  # the tables of the shipped geometry, once loaded
        self.output_names = [self.names[i] for i in self.outputs]
        self.fixed = [i for i, v in enumerate(self.spec) if v.variability == "fixed"]
        self.s_max = self.base_model.travel[1]  # the tables' reach, known before they are built
        self.z_wc0 = float(self.base_model.point(self.base_model.wheel_joint.point)[2])
        self.corner = None
        self.built_with = None  # fixed-parameter values the corner was built with
        self.fresh = False  # output values match the corner's state and inputs
        self.start_time, self.stop_time = 0.0, None
        registry = sys.modules.get(HOT_MODULE)  # the shim's: it steps the corner once initialized
        if registry is not None:
            registry.claimed = self

    # -- the hot path: the shim steps the initialized corner in C (suspension_fmu/hot.py) -----

    # Neither logs: pythonfmu 0.7.0 forwards its log queue only inside its own calls, and an
    # entry queued between them (the shim calls these outside pythonfmu) crashes its
    # fmi2FreeInstance. A refusal comes back as a string, which the shim logs itself.

    def _hot_image(self):
        """The corner for the shim's compiled model side: bytes, None while there is none, or
        why it cannot be handed over (a str; the instance then steps in Python)."""
        try:
            return hot.image(self)
        except Exception as exc:  # noqa: BLE001 - never raise into the shim
            return f"{type(exc).__name__}: {exc}"

    def _hot_pull(self):
        """Take back the state the compiled steps left in the exchange block: None, or why not."""
        try:
            hot.pull(self)
            return None
        except Exception as exc:  # noqa: BLE001
            return f"{type(exc).__name__}: {exc}"

    # -- errors -----------------------------------------------------------------------------

    # -- values -------------------------------------------------------------------------------

    @never_raises
    def set_real(self, vrs, values):
        """All or nothing: every value is checked, then the couplings on the result."""
        changes, inputs, tunables = {}, {}, False
        for vr, value in zip(vrs, values):
            var = self._variable(vr, "fmi2SetReal")
            if var.causality == "output":
                raise Refused(f"fmi2SetReal: {var.name} is an output and cannot be set")
            value = checked(var, value, "fmi2SetReal")
            if var.causality == "input":
                inputs[interface.INPUTS[var.name]] = value
            elif var.variability == "fixed" and self.corner is not None:
                raise Refused(f"fmi2SetReal: {var.name} = {value:.6g} {var.unit} refused: a fixed "
                              "parameter is set before initialization (or after fmi2Reset) only")
            else:
                tunables = True
            changes[vr] = value
        current = self.values
        try:
            if self.corner is not None:
                # only a tunable change needs the whole new parameter set (rare, not per step)
                model = self._model([changes.get(i, v) for i, v in enumerate(current)])[0] if tunables else None
                if inputs:
                    self.corner.set_inputs(inputs)  # all or none; judges the road's reach
                if model is not None:
                    self.corner.set_force_laws(model)
            elif self._value([changes.get(i, v) for i, v in enumerate(current)], "tyre.external") < 0.5:
                self._check_road_before_init(changes)
        except (ValueError, self.core.model.ModelError) as exc:
            names = ", ".join(f"{self.names[vr]} = {float(v):.6g}" for vr, v in zip(vrs, values))
            raise Refused(f"fmi2SetReal({names}): {exc}") from None
        for vr, value in changes.items():
            current[vr] = value
        self.fresh = False

    @never_raises
    def get_real(self, vrs):
        if vrs and not (min(vrs) >= 0 and max(vrs) < len(self.spec)):  # per step: the cheap test
            for vr in vrs:
                self._variable(vr, "fmi2GetReal")
        if not self.fresh:
            if self.corner is not None:
                self._refresh()
            elif any(vr in self.output_set for vr in vrs):
                self._refresh_initial()
        values = self.values
        result = [values[vr] for vr in vrs]
        total = sum(result)
        if total - total != 0.0:  # NaN or inf somewhere (or an overflowing sum): never fmi2OK
            for vr, value in zip(vrs, result):
                if not math.isfinite(value):
                    raise Refused(f"fmi2GetReal: {self.names[vr]} = {value} is not finite: the "
                                  "model left its valid range")
        return result

    def _refresh(self):
        out = self.corner.output_values()
        values = self.values
        for vr0, vr1, k0, k1 in self.runs:
            values[vr0:vr1] = out[k0:k1]
        self.fresh = True

    def _refresh_initial(self):
        """Outputs in initialization mode (before fmi2ExitInitializationMode): those of the
        corner that the present values would start, so that a master propagating outputs in
        initialization mode (libcosim does) hands on a real wheel state and chassis resultant.
        Where the values do not make a corner yet (other FMUs' outputs still at their starts),
        the outputs keep their present values and the reason is logged (not an error: the
        master is still initializing; fmi2ExitInitializationMode judges the final values)."""
        try:
            corner = self._build(self.values)
        except (ValueError, self.core.model.ModelError) as exc:
            self.log(f"fmi2GetReal in initialization mode: the outputs keep their start values "
                     f"until the inputs and parameters make a corner: {exc}")
            return
        out = corner.output_values()
        values = self.values
        for vr0, vr1, k0, k1 in self._runs(corner):
            values[vr0:vr1] = out[k0:k1]
        self.fresh = True

    # -- building the corner ----------------------------------------------------------------

    def _value(self, values, name):
        return values[self.index[name]]

    def _core_inputs(self, values):
        """The core's inputs (all of them, unsteered corners' rack at 0) from FMU values."""
        inputs = dict.fromkeys(self.core.corner.INPUTS, 0.0)
        for vr, key in self.input_vrs.items():
            inputs[key] = values[vr]
        return inputs

    def _check_road_before_init(self, changes):
        """The road's reach before the corner exists: from the model's design data and the
        build's static deflection (the corner judges it exactly once built)."""
        inputs = self._core_inputs([changes.get(i, v) for i, v in enumerate(self.values)])
        radius = self.base_model.tyre.radius
        self.core.corner.check_road(inputs, self.z_wc0, self.s_max, radius, self.static_deflection)

    def _model(self, values):
        """The model data with the parameter values applied (dataclass replace: data is frozen)."""
        core, base = self.core, self.base_model
        v = functools.partial(self._value, values)
        points = {p: tuple(v(f"hardpoints.{p}.{c}") for c in "xyz") for p in base.points}
        bodies = {name: dataclasses.replace(body, mass=v(f"{name}.mass"))
                  for name, body in base.bodies.items()}
        model = base.replace(points=points, bodies=bodies, gravity=v("gravity"),
                             springs=self._springs(base, v), dampers=self._dampers(base, v),
                             tyre=dataclasses.replace(base.tyre, stiffness=v("tyre.stiffness"),
                                                      damping=v("tyre.damping")))
        rebuild = points != base.points or bodies != base.bodies
        if rebuild:
            core.mechanism.check_mechanism(model)
        return model, rebuild

    @staticmethod
    def _springs(base, v):
        out = {}
        for name, spring in base.springs.items():
            changes = {"free_length": v(f"{name}.free_length")}
            if spring.stiffness is not None:
                changes["stiffness"] = v(f"{name}.stiffness")
            else:
                changes["table_scale"] = v(f"{name}.table_scale")
            out[name] = dataclasses.replace(spring, **changes)
        return out

    @staticmethod
    def _dampers(base, v):
        out = {}
        for name, damper in base.dampers.items():
            changes = {side: v(f"{name}.{side}") for side in ("bump", "rebound")
                       if not isinstance(getattr(damper, side), tuple)}
            out[name] = dataclasses.replace(damper, **changes)
        return out

    def _build(self, values, ride_height=None):
        """A corner for `values`: at the start, or (`ride_height` given: that of a saved state)
        to restore a state into. Raises ValueError/ModelError if they break it."""
        core = self.core
        model, rebuild = self._model(values)
        if rebuild:
            self.log("geometry or masses changed: solving the kinematic tables (seconds; a steered "
                     "corner's travel x rack tables take longer)")
            tables = core.tables.Tables.build(model)
        else:  # the shipped tables, loaded once per instance
            if self._shipped is None:
                self._shipped = core.tables.Tables(core.mechanism.Mechanism(model),
                                                   core.tables.Nodes.load(self.tables_file))
            tables = self._shipped
        corner = core.corner.Corner(model, tables=tables, max_step=self._value(values, "solver.max_step"),
                                    ride_height=ride_height,
                                    external_tyre=self._value(values, "tyre.external") >= 0.5)
        if ride_height is not None:
            return corner  # the state restores time, travel and inputs; no start to solve
        corner.set_inputs(self._core_inputs(values))
        corner.set_state(t=self.start_time, travel=self._value(values, "initial.travel"), rate=0.0)
        if self._value(values, "initial.equilibrium") >= 0.5:
            corner.set_state(travel=corner.equilibrium())
        return corner

    def _install(self, corner, values):
        self.corner = corner
        self.built_with = [values[i] for i in self.fixed]
        self.runs = self._runs(corner)
        self.fresh = False

    def _runs(self, corner):
        """Output value references and the core's output positions as contiguous runs
        (vr0, vr1, k0, k1): a refresh is then a few slice copies, not one per output."""
        positions = [corner.output_names.index(n) for n in self.output_names]
        runs = []
        for vr, k in zip(self.outputs, positions):
            if runs and runs[-1][1] == vr and runs[-1][3] == k:
                vr0, _, k0, _ = runs[-1]
                runs[-1] = (vr0, vr + 1, k0, k + 1)
            else:
                runs.append((vr, vr + 1, k, k + 1))
        return runs

    # -- FMI calls --------------------------------------------------------------------------

    @never_raises
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._set_experiment(start_time, stop_time, tolerance)

    @never_raises
    def enter_initialization_mode(self):
        pass

    @never_raises
    def exit_initialization_mode(self):
        try:
            corner = self._build(self.values)
        except (ValueError, self.core.model.ModelError) as exc:  # the instance stays uninitialized
            raise Refused(f"fmi2ExitInitializationMode: initialization failed: {exc}") from None
        self._install(corner, self.values)

    @never_raises
    def terminate(self):
        pass

    @never_raises
    def do_step(self, current_time, step_size):
        corner = self.corner
        if corner is None:
            raise Refused("fmi2DoStep: cannot step: the FMU is not initialized")
        if not (math.isfinite(current_time) and math.isfinite(step_size)):
            raise Refused(f"fmi2DoStep at t = {current_time!r} s by {step_size!r} s: time and step "
                          "must be finite numbers")
        if abs(current_time - corner.t) > 1e-9 * max(1.0, abs(corner.t)):
            raise Refused(f"fmi2DoStep at t = {current_time!r} s, but the FMU is at t = {corner.t!r} s "
                          "(restore a state to step from another time)")
        if not step_size > 0.0:
            raise Refused(f"fmi2DoStep: communication step {step_size!r} s: must be positive and finite")
        end = corner.t + step_size
        if self.stop_time is not None and end > self.stop_time * (1 + 1e-12) + 1e-12:
            raise Refused(f"fmi2DoStep: a step to t = {end!r} s goes past the stop time "
                          f"{self.stop_time!r} s given to fmi2SetupExperiment")
        try:
            corner.advance(end)
        except self.core.corner.InputError as exc:
            raise Refused(f"fmi2DoStep: step from t = {current_time:.6g} s by {step_size:.6g} s "
                          f"refused: {exc}") from None
        self.fresh = False
        return True

    # -- FMU state: the whole state, so that restore and replay is bit-identical --------------
    #
    # Every variable's value (inputs, tunable and fixed parameters), the experiment's times,
    # the corner's time, travel, rate and held inputs, and the road reference it was built
    # with. The FMI calling-sequence state (Instantiated, StepComplete, ...) is kept by the
    # shim beside it.

    @never_raises
    def _get_fmu_state(self):
        corner = self.corner
        return {"format": STATE_FORMAT, "values": list(self.values), "start_time": self.start_time,
                "stop_time": self.stop_time,
                "corner": None if corner is None else list(corner.snapshot()),
                "ride_height": None if corner is None else corner.ride_height}

    @never_raises
    def _set_fmu_state(self, state):
        problem = self.state_problem(self.spec, self.core, state)
        if problem:
            raise Refused(f"fmi2SetFMUstate: {problem}")
        values = [float(v) for v in state["values"]]
        corner = None
        if state["corner"] is not None:
            fixed = [values[i] for i in self.fixed]
            if self.corner is not None and fixed == self.built_with:
                corner = self.corner
                model = self._model(values)[0]
            else:  # another geometry, or a reset instance: build, but never re-solve the start
                try:
                    corner = self._build(values, ride_height=float(state["ride_height"]))
                except (ValueError, self.core.model.ModelError) as exc:
                    raise Refused(f"fmi2SetFMUstate: the state's parameters do not make a corner: {exc}") from None
                model = None
            saved = corner.snapshot(), corner.ride_height
            try:
                if model is not None:
                    corner.set_force_laws(model)
                corner.restore(tuple(float(v) for v in state["corner"]))
                corner.ride_height = float(state["ride_height"])
            except (ValueError, self.core.model.ModelError) as exc:
                corner.restore(saved[0])
                corner.ride_height = saved[1]
                raise Refused(f"fmi2SetFMUstate: {exc}") from None
        self.values = values
        self.start_time, self.stop_time = float(state["start_time"]), state["stop_time"]
        if corner is None:
            self.corner = None
        elif corner is not self.corner:
            self._install(corner, values)
        self.fresh = False

    @staticmethod
    def state_problem(spec, core, state):
        """What is wrong with a (deserialized) FMU state, naming the field; '' if nothing."""
        if not isinstance(state, dict):
            return f"the state is a {type(state).__name__}, not a JSON object"
        if "error" in state:
            return str(state["error"])
        if state.get("format") != STATE_FORMAT:
            return f"format = {state.get('format')!r}: this FMU reads state format {STATE_FORMAT}"
        missing = {"values", "start_time", "stop_time", "corner", "ride_height"} - set(state)
        if missing:
            return f"fields missing: {sorted(missing)}"
        values = state["values"]
        if not (isinstance(values, list) and len(values) == len(spec)):
            return f"values: a list of {len(spec)} numbers expected"
        for i, (var, value) in enumerate(zip(spec, values)):
            if not is_number(value):
                return f"values[{i}] ({var.name}) = {value!r}: must be a finite number"
            try:  # validated like a set value; outputs are recomputed, so finite is enough
                checked(var, value, f"values[{i}]", ranged=var.causality != "output")
            except Refused as exc:
                return str(exc)
        for key in ("start_time",) + (("stop_time",) if state["stop_time"] is not None else ()):
            if not (is_number(state[key]) and math.isfinite(state[key])):
                return f"{key} = {state[key]!r}: must be a finite number"
        snap = state["corner"]
        if snap is not None:
            n = 3 + len(core.corner.INPUTS)
            if not (isinstance(snap, list) and len(snap) == n):
                return f"corner: a list of {n} numbers expected (time, travel, rate, inputs)"
            for k, value in enumerate(snap):
                if not (is_number(value) and math.isfinite(value)):
                    return f"corner[{k}] = {value!r}: must be a finite number"
            if not (is_number(state["ride_height"]) and math.isfinite(state["ride_height"])):
                return f"ride_height = {state['ride_height']!r}: must be a finite number"
        return ""

    @classmethod
    def _fmu_state_from_bytes(cls, data):
        """The state, or {"error": text}: the shim refuses the deserialization with that text."""
        try:
            state = json.loads(bytes(data).decode("utf-8"))
        except Exception as exc:  # noqa: BLE001 - never raise into pythonfmu
            return {"error": f"the serialized FMU state is not UTF-8 JSON: {type(exc).__name__}: {exc}"}
        try:
            problem = cls.state_problem(cls._spec, cls.core, state) if cls._spec else ""
        except Exception as exc:  # noqa: BLE001
            problem = f"the serialized FMU state cannot be read: {type(exc).__name__}: {exc}"
        return {"error": problem} if problem else state
