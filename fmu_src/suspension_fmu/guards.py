"""Guards every slave of this project shares: no callback raises, every value is checked.

A Python exception that reaches pythonfmu's C++ comes back as fmi2Fatal, and a second one in the
same instance crashes the host (pythonfmu 0.7.0 releases its objects twice). So every callback
catches its own errors: a refused call is logged with status fmi2Error (the native shim turns
that into the fmi2Error return code) and changes nothing.

A slave using these defines `_error(text)` (log it) and `_refused_result(name, args)` (what a
refused callback returns to pythonfmu's binary). Python 3.9 standard library only.
"""

import functools
import json
import math

from .fmi2slave import ERROR, Fmi2Slave


class Refused(Exception):
    """A call refused for a bad value: the text names the thing, the value and the limit."""


def never_raises(function):
    """Callbacks end here: a refusal is logged as fmi2Error, so is any bug (with its type)."""
    @functools.wraps(function)
    def call(self, *args):
        try:
            return function(self, *args)
        except Refused as exc:
            self._error(str(exc))
        except Exception as exc:  # noqa: BLE001 - pythonfmu must never see an exception
            self._error(f"{function.__name__}: internal error {type(exc).__name__}: {exc}")
        return self._refused_result(function.__name__, args)
    return call


def checked(var, value, function, ranged=True):
    """`value` as a float within the variable's range, else Refused naming all three."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise Refused(f"{function}: {var.name} = {value!r}: not a number") from None
    if not math.isfinite(value):
        raise Refused(f"{function}: {var.name} = {value}: must be a finite number")
    if ranged and var.min is not None and value < var.min:
        raise Refused(f"{function}: {var.name} = {value:.6g} {var.unit}: below its minimum "
                      f"{var.min:.6g} {var.unit}")
    if ranged and var.max is not None and value > var.max:
        raise Refused(f"{function}: {var.name} = {value:.6g} {var.unit}: above its maximum "
                      f"{var.max:.6g} {var.unit}")
    return value


def no_variables(name, function, kind):
    """The callback `name` of a variable type the FMU does not have: always refused."""
    def refuse(self, vrs, values=None):
        raise Refused(f"{function}: this FMU has no {kind} variables (value references {list(vrs)})")
    refuse.__name__ = refuse.__qualname__ = name  # never_raises picks the refused result by name
    return never_raises(refuse)


def is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


class GuardedSlave(Fmi2Slave):
    """What every slave of this project shares: errors logged as fmi2Error, the results a
    refused callback returns, value references checked, Real variables only, the experiment's
    times checked, the FMU state written as JSON. A subclass sets `spec` (its variables)."""

    spec = ()

    def _error(self, text):
        self.log(text, ERROR)

    def _refused_result(self, name, args):
        """What a refused callback returns: what pythonfmu's C++ can convert without error."""
        if name.startswith("get_"):
            n = len(args[0]) if args else 0
            return {"get_real": [0.0] * n, "get_integer": [0] * n, "get_boolean": [False] * n,
                    "get_string": [""] * n}[name]
        if name == "do_step":
            return False
        if name == "_get_fmu_state":
            return {"error": "the FMU state could not be taken"}
        return None

    def _variable(self, vr, function):
        if not (isinstance(vr, int) and 0 <= vr < len(self.spec)):
            raise Refused(f"{function}: value reference {vr} does not exist (Real variables: "
                          f"0..{len(self.spec) - 1})")
        return self.spec[vr]

    # These FMUs have Real variables only (the shim refuses these calls before they get here).
    get_integer = no_variables("get_integer", "fmi2GetInteger", "Integer")
    get_boolean = no_variables("get_boolean", "fmi2GetBoolean", "Boolean")
    get_string = no_variables("get_string", "fmi2GetString", "String")
    set_integer = no_variables("set_integer", "fmi2SetInteger", "Integer")
    set_boolean = no_variables("set_boolean", "fmi2SetBoolean", "Boolean")
    set_string = no_variables("set_string", "fmi2SetString", "String")

    def _set_experiment(self, start_time, stop_time, tolerance):
        """fmi2SetupExperiment's arguments checked, then kept as start_time, stop_time."""
        if not math.isfinite(start_time):
            raise Refused(f"fmi2SetupExperiment: startTime = {start_time}: must be a finite number")
        if stop_time is not None and not (math.isfinite(stop_time) and stop_time >= start_time):
            raise Refused(f"fmi2SetupExperiment: stopTime = {stop_time}: must be finite and not "
                          f"before startTime = {start_time!r} s")
        if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0.0):
            raise Refused(f"fmi2SetupExperiment: tolerance = {tolerance}: must be positive and finite")
        self.start_time, self.stop_time = float(start_time), stop_time

    @staticmethod
    def _fmu_state_to_bytes(state):
        try:
            return json.dumps(state, allow_nan=False).encode("utf-8")
        except Exception as exc:  # noqa: BLE001 - a state that cannot be written reads back as an error
            return json.dumps({"error": f"the FMU state could not be serialized: {exc}"}).encode("utf-8")
