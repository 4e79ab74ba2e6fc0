"""Numbers with units and sources, as model files write them, converted to SI."""

import math

# unit string -> (dimension, factor to SI)
UNITS = {
    "m": ("length", 1.0),
    "mm": ("length", 1e-3),
    "kg": ("mass", 1.0),
    "kg*m^2": ("inertia", 1.0),
    "N": ("force", 1.0),
    "N/m": ("stiffness", 1.0),
    "N*s/m": ("damping", 1.0),
    "N*m": ("torque", 1.0),
    "m/s": ("velocity", 1.0),
    "m/s^2": ("acceleration", 1.0),
    "rad": ("angle", 1.0),
    "deg": ("angle", math.pi / 180.0),
    "rad/s": ("angular_velocity", 1.0),
    "1": ("dimensionless", 1.0),
}


class ModelError(ValueError):
    """A model file breaks a rule: the message names the file, the key, the value and the rule."""


def where(path, key):
    return f"{path}: [{key}]" if path else f"[{key}]"


def _number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def quantity(raw, dimension, path, key, shape=None):
    """Return the SI value of a `{value, unit, source}` table.

    `shape` is None for a scalar, 3 for a vector, (3, 3) for a matrix. Raises ModelError naming
    the key when the unit, source or value is missing or wrong.
    """
    at = where(path, key)
    if not isinstance(raw, dict):
        raise ModelError(f"{at} = {raw!r}: a number must be written as "
                         "{ value = ..., unit = \"...\", source = \"...\" }")
    for field in ("value", "unit", "source"):
        if field not in raw:
            raise ModelError(f"{at} = {raw!r}: '{field}' is missing (every number carries "
                             "its value, unit and source)")
    source = raw["source"]
    if not isinstance(source, str) or not source.strip():
        raise ModelError(f"{at}.source = {source!r}: the source must be a non-empty text")
    unit = raw["unit"]
    if unit not in UNITS or UNITS[unit][0] != dimension:
        allowed = sorted(u for u, (d, _) in UNITS.items() if d == dimension)
        raise ModelError(f"{at}.unit = {unit!r}: a {dimension} takes one of {allowed}")
    factor = UNITS[unit][1]
    return _scaled(raw["value"], factor, shape, f"{at}.value")


def _scaled(value, factor, shape, at):
    if shape is None:
        if not _number(value):
            raise ModelError(f"{at} = {value!r}: must be a finite number")
        return float(value) * factor
    if isinstance(shape, int):
        shape = (shape,)
    n = shape[0]
    if not isinstance(value, list) or len(value) != n:
        raise ModelError(f"{at} = {value!r}: must be a list of {n} "
                         f"{'numbers' if len(shape) == 1 else 'lists'}")
    rest = shape[1:] if len(shape) > 1 else None
    return [_scaled(v, factor, rest, at) for v in value]


def table(raw, x_dimension, y_dimension, path, key):
    """Return (x, y) SI lists of a `{x, y, x_unit, y_unit, source}` table, x strictly increasing."""
    at = where(path, key)
    if not isinstance(raw, dict):
        raise ModelError(f"{at} = {raw!r}: a table is {{ x = [...], y = [...], x_unit, y_unit, source }}")
    for field in ("x", "y", "x_unit", "y_unit", "source"):
        if field not in raw:
            raise ModelError(f"{at}: '{field}' is missing from the table")
    x = quantity({"value": raw["x"], "unit": raw["x_unit"], "source": raw["source"]},
                 x_dimension, path, f"{key}.x", shape=len(raw["x"]) if isinstance(raw["x"], list) else 0)
    y = quantity({"value": raw["y"], "unit": raw["y_unit"], "source": raw["source"]},
                 y_dimension, path, f"{key}.y", shape=len(x))
    if len(x) < 2:
        raise ModelError(f"{at}.x = {raw['x']!r}: a table needs at least 2 rows")
    for a, b in zip(x, x[1:]):
        if not b > a:
            raise ModelError(f"{at}.x = {raw['x']!r}: x must be strictly increasing ({a} then {b})")
    return x, y
