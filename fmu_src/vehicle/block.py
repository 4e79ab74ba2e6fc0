"""What a vehicle block is: a model with named inputs, parameters and outputs, stepped in time.

The chassis, the tyres and the driver are blocks. Each knows nothing of FMI: the FMU adapter
(`vehicle_fmu`) maps `signals` to FMI variables, checks every value against the signal's range
before it reaches the block, and calls `initialize`, `step` and `outputs`. The vehicle's own
tools (equilibrium, tests) use the same blocks directly.

Python 3.9 standard library and numpy only: a block runs inside an FMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: The units a signal may carry (the FMU's model description declares exactly these).
UNITS = ("1", "m", "m/s", "m/s2", "rad", "rad/s", "rad/s2", "N", "N.m", "N/m", "N.s/m",
         "N.m/rad", "N.m.s/rad", "kg", "kg.m2", "s")

#: What a signal is to the block: set by a master at each step, computed by the block, a
#: parameter a master may change between steps, or a parameter fixed at initialization.
KINDS = ("input", "output", "parameter", "fixed")


@dataclass(frozen=True)
class Signal:
    """One scalar Real of a block: name (structured, dots), unit (one of UNITS), what it is."""

    name: str
    unit: str
    description: str
    kind: str = "input"
    start: float = 0.0
    min: float | None = None  # inputs and parameters: the physical range, with its reason in
    max: float | None = None  # the description; outputs: None


class BlockError(ValueError):
    """A refused value or a failed step. The message names the thing, the value and the limit."""


class Block:
    """Base class: `values` holds every signal's current value, by name, starting at `start`.

    A subclass sets `signals` in `__init__` (it may depend on its data), then calls
    `super().__init__()`. The protocol:

    - `set(name, value)`: the adapter has checked the range; a block may refuse more (a
      coupling of values) by raising BlockError.
    - `initialize(t0)`: once, after parameters and start inputs are set; computes the start state.
    - `step(t, h)`: advance from t to t + h with the inputs as set (held over the step). On
      BlockError the block's state is as before the call.
    - `outputs()`: dict of every output's value at the current state and inputs.
    - `state()` / `restore(state)`: everything beyond `values` that the block needs to go on,
      as JSON-able data (floats, lists, dicts).
    """

    signals: tuple[Signal, ...] = ()

    def __init__(self):
        names = [s.name for s in self.signals]
        if len(set(names)) != len(names):
            raise ValueError(f"{type(self).__name__}: duplicate signal names")
        for s in self.signals:
            if s.unit not in UNITS or s.kind not in KINDS:
                raise ValueError(f"{type(self).__name__}: signal {s.name}: unit {s.unit!r} or kind {s.kind!r}")
        self.values = {s.name: float(s.start) for s in self.signals}

    def set(self, name, value):
        if name not in self.values:
            raise BlockError(f"{type(self).__name__} has no signal {name!r}")
        value = float(value)
        if not math.isfinite(value):
            raise BlockError(f"{name} = {value}: must be a finite number")
        self.values[name] = value

    def initialize(self, t0=0.0):
        raise NotImplementedError

    def step(self, t, h):
        raise NotImplementedError

    def outputs(self):
        raise NotImplementedError

    def state(self):
        return {}

    def restore(self, state):
        pass
