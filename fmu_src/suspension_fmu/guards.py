"""Guards every slave of this project shares: no callback raises, every value is checked.

A Python exception that reaches pythonfmu's C++ comes back as fmi2Fatal, and a second one in the
same instance crashes the host (pythonfmu 0.7.0 releases its objects twice). So every callback
catches its own errors: a refused call is logged with status fmi2Error (the native shim turns
that into the fmi2Error return code) and changes nothing.

A slave using these defines `_error(text)` (log it) and `_refused_result(name, args)` (what a
refused callback returns to pythonfmu's binary). Python 3.9 standard library only.
"""

import functools
import math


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
