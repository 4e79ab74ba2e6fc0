"""The pythonfmu slave: a thin adapter between FMI calls and the dynamics core.

The generated script inside each FMU subclasses `SuspensionSlave` and sets `core` to the FMU's
own vendored copy of the `suspension` package, so two FMUs in one process never share modules.
No callback raises: bad inputs, parameters and steps are logged with fmi2Error status (the
FMU's native shim turns that into the fmi2Error return code) and leave the instance usable.
"""

import dataclasses
import json
import math
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from . import interface

MODEL_FILE = "model.toml"
TABLES_FILE = "tables.npz"
VARIANT_FILE = "variant.json"


class SuspensionSlave(Fmi2Slave):
    """One suspension corner as an FMI 2.0 co-simulation slave."""

    core = None  # the vendored `suspension` package, set by the generated script

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        core = self.core
        folder = Path(self.resources)
        # The build checked the equations and solved the tables: only the data checks here.
        self.base_model = core.model.load_model(folder / MODEL_FILE, check_equations=False)
        variant = json.loads((folder / VARIANT_FILE).read_text())
        if variant.get("mirror"):  # a right-hand corner built from left-hand data
            self.base_model = core.model.mirror(self.base_model, name=variant["name"])
        self.tables_file = folder / TABLES_FILE
        self.spec = interface.variables(self.base_model, core.corner.INPUTS)
        self.names = [v.name for v in self.spec]
        self.index = {name: i for i, name in enumerate(self.names)}
        self.values = [v.start if v.start is not None else 0.0 for v in self.spec]
        self.outputs = [i for i, v in enumerate(self.spec) if v.causality == "output"]
        self.output_names = [self.names[i] for i in self.outputs]
        self.corner = None
        self.fresh = False  # output values match the corner's state and inputs
        self.start_time = 0.0
        self.failed = None  # text of the error that leaves the instance unable to step
        for vr, var in enumerate(self.spec):
            self.register_variable(Real(
                var.name, causality=Fmi2Causality[var.causality],
                variability=Fmi2Variability[var.variability],
                initial=Fmi2Initial[var.initial] if var.initial else None,
                description=var.description, start=var.start,
                getter=lambda vr=vr: self.values[vr], setter=lambda x, vr=vr: self._set(vr, x)))

    # -- errors -----------------------------------------------------------------------------

    def _error(self, text):
        self.log(text, Fmi2Status.error)

    # -- setting values ---------------------------------------------------------------------

    def set_real(self, vrs, values):
        for vr, value in zip(vrs, values):
            self._set(vr, value)

    def _set(self, vr, value):
        var = self.spec[vr]
        try:
            value = float(value)
        except (TypeError, ValueError):
            return self._error(f"{var.name} = {value!r}: not a number")
        if not math.isfinite(value):
            return self._error(f"{var.name} = {value}: must be a finite number")
        if var.min is not None and value < var.min:
            return self._error(f"{var.name} = {value:.6g} {var.unit}: below its minimum {var.min:.6g} {var.unit}")
        if var.max is not None and value > var.max:
            return self._error(f"{var.name} = {value:.6g} {var.unit}: above its maximum {var.max:.6g} {var.unit}")
        if var.causality == "input":
            if self.corner is not None:
                try:
                    self.corner.set_input(interface.INPUTS[var.name], value)
                except self.core.corner.InputError as exc:
                    return self._error(f"{var.name}: {exc}")
            self.values[vr] = value
            self.fresh = False
        elif var.causality == "parameter":
            if var.variability == "fixed" and self.corner is not None:
                return self._error(f"{var.name} = {value:.6g} {var.unit} refused: a fixed parameter "
                                   "is set before initialization (or after fmi2Reset) only")
            old = self.values[vr]
            self.values[vr] = value
            if self.corner is not None:
                try:
                    self._apply_tunable()
                except (ValueError, self.core.model.ModelError) as exc:
                    self.values[vr] = old
                    return self._error(f"{var.name} = {value:.6g} {var.unit}: {exc}")
        else:
            self._error(f"{var.name} is an output and cannot be set")

    # -- building the corner ----------------------------------------------------------------

    def _model(self):
        """The model data with the parameter values applied (dataclass replace: data is frozen)."""
        core, base, v = self.core, self.base_model, self._named
        points = {p: tuple(v(f"hardpoints.{p}.{c}") for c in "xyz") for p in base.points}
        bodies = {name: dataclasses.replace(body, mass=v(f"{name}.mass"))
                  for name, body in base.bodies.items()}
        model = base.replace(points=points, bodies=bodies, gravity=v("gravity"),
                             springs=self._springs(base), dampers=self._dampers(base),
                             tyre=dataclasses.replace(base.tyre, stiffness=v("tyre.stiffness"),
                                                      damping=v("tyre.damping")))
        rebuild = points != base.points or bodies != base.bodies
        if rebuild:
            core.mechanism.check_mechanism(model)
        return model, rebuild

    def _named(self, name):
        return self.values[self.index[name]]

    def _springs(self, base):
        out = {}
        for name, spring in base.springs.items():
            changes = {"free_length": self._named(f"{name}.free_length")}
            if spring.stiffness is not None:
                changes["stiffness"] = self._named(f"{name}.stiffness")
            else:
                changes["table_scale"] = self._named(f"{name}.table_scale")
            out[name] = dataclasses.replace(spring, **changes)
        return out

    def _dampers(self, base):
        out = {}
        for name, damper in base.dampers.items():
            changes = {side: self._named(f"{name}.{side}") for side in ("bump", "rebound")
                       if not isinstance(getattr(damper, side), tuple)}
            out[name] = dataclasses.replace(damper, **changes)
        return out

    def _build(self):
        core = self.core
        model, rebuild = self._model()
        if rebuild:
            self.log("geometry or masses changed: solving the kinematic tables (one to two seconds)")
            tables = core.tables.Tables.build(model)
        else:
            tables = core.tables.Tables(core.mechanism.Mechanism(model), core.tables.Nodes.load(self.tables_file))
        corner = core.corner.Corner(model, tables=tables, max_step=self._named("solver.max_step"))
        for name, key in interface.INPUTS.items():
            corner.set_input(key, self._named(name))
        corner.set_state(t=self.start_time, travel=self._named("initial.travel"), rate=0.0)
        if self._named("initial.equilibrium") >= 0.5:
            corner.set_state(travel=corner.equilibrium())
        return corner

    def _apply_tunable(self):
        """Tunable parameters change force laws only: swap them in without touching the state."""
        model, _ = self._model()
        self.corner.set_force_laws(model)
        self.fresh = False

    # -- FMI calls --------------------------------------------------------------------------

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.start_time = float(start_time)

    def exit_initialization_mode(self):
        try:
            self._install(self._build())
            self.failed = None
        except (ValueError, self.core.model.ModelError) as exc:
            self.failed = str(exc)
            self._error(f"initialization failed: {exc}")

    def do_step(self, current_time, step_size):
        if self.corner is None:
            self._error(f"cannot step: {self.failed or 'the FMU is not initialized'}")
            return False
        corner = self.corner
        if abs(current_time - corner.t) > 1e-9 * max(1.0, abs(corner.t)):
            self._error(f"fmi2DoStep at t = {current_time!r} s, but the FMU is at t = {corner.t!r} s "
                        "(restore a state to step from another time)")
            return False
        if not (step_size > 0.0 and math.isfinite(step_size)):
            self._error(f"communication step {step_size!r} s: must be positive and finite")
            return False
        try:
            corner.advance(corner.t + step_size)
        except self.core.corner.InputError as exc:
            self._error(f"step from t = {current_time:.6g} s by {step_size:.6g} s refused: {exc}")
            return False
        self.fresh = False
        return True

    def get_real(self, vrs):
        if not self.fresh and self.corner is not None:
            self._refresh()
        values = self.values
        return [values[vr] for vr in vrs]

    def _refresh(self):
        try:
            out = self.corner.output_values()
        except self.core.corner.InputError as exc:
            self._error(f"outputs not available: {exc}")
            return
        values = self.values
        for vr0, vr1, k0, k1 in self.runs:
            values[vr0:vr1] = out[k0:k1]
        self.fresh = True

    def _install(self, corner):
        self.corner = corner
        self.runs = self._runs()

    def _runs(self):
        """Output value references and the core's output positions as contiguous runs
        (vr0, vr1, k0, k1): a refresh is then a few slice copies, not one per output."""
        positions = [self.corner.output_names.index(n) for n in self.output_names]
        runs = []
        for vr, k in zip(self.outputs, positions):
            if runs and runs[-1][1] == vr and runs[-1][3] == k:
                vr0, _, k0, _ = runs[-1]
                runs[-1] = (vr0, vr + 1, k0, k + 1)
            else:
                runs.append((vr, vr + 1, k, k + 1))
        return runs

    # -- FMU state: the whole state, so that restore and replay is bit-identical --------------

    def _get_fmu_state(self):
        return {"values": list(self.values), "start_time": self.start_time, "failed": self.failed,
                "corner": None if self.corner is None else list(self.corner.snapshot())}

    def _set_fmu_state(self, state):
        self.values = list(state["values"])
        self.start_time = state["start_time"]
        self.failed = state["failed"]
        if state["corner"] is None:
            self.corner = None
        else:
            if self.corner is None:
                self._install(self._build())
            self.corner.restore(tuple(state["corner"]))
        self.fresh = False

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data):
        return json.loads(data.decode("utf-8"))
