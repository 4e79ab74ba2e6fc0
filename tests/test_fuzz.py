"""An FMU that survives a careless or hostile master: property-based fuzzing of the FMI 2.0 API.

hypothesis builds call sequences over the whole FMI 2.0 co-simulation API, mostly in a plausible
order (instantiate, setup, start values, initialization, steps with input changes, gets, FMU
state save/restore, serialization, terminate, reset) with mutations: calls in the wrong state,
bad value references (N, N+1, 2^31, 2^32-1), the wrong type, bad values (NaN, +-inf, +-1e300,
just outside and exactly at min/max, -0.0), wrong and NaN times, zero, negative and huge steps,
corrupt serialized states, empty FMU-state slots, bad fmi2Instantiate arguments. Each sequence
runs in child processes (tests/fuzz_calls.py: the file format, the fmpy replayer and the runs)
on fmpy's low-level API and on the plain C host (`tests/host/fmi_host --replay`).

Properties:
  1. no process dies (signal or abnormal exit), no call takes longer than CALL_BOUND = 20 s
     (wall time of each call, measured inside the child) and no process longer than its
     timeout, PROCESS_TIMEOUT_BASE + PROCESS_TIMEOUT_PER_CALL x calls = 30 s + 0.5 s per call
     (then it is killed);
  2. no fmi2OK (or fmi2Warning) fmi2GetReal (or fmi2GetRealStatus) result carries a non-finite
     value;
  3. a refused call (fmi2Error) changes nothing: the sequence with every refused call removed
     gives the same transcript (statuses and values, bit for bit) for every other call
     (fmi2Get*Status excepted);
  4. fmi2Reset equals a fresh instance: prefix + reset + suffix and instantiate + suffix give
     the same transcript of the suffix (the suffix uses FMU-state slots and blobs 4..7, the
     prefix 0..3);
  5. restore and replay are bit-identical, tunable parameters changed in between: prefix,
     get_state S, X, change tunables (and step on), set_state S, X again, and X after
     serialize S + reset (or free + instantiate) + deserialize + set_state: the same transcripts;
  6. fmpy and the C host give identical transcripts for the same sequence;
  7. no call returns fmi2Fatal, fmi2Discard or fmi2Pending (fmi2Get*Status may return fmi2Discard,
     as the standard says when a status is not available);
  8. the policy (see `Oracle`): every call that the FMI 2.0 co-simulation state table does not
     allow, every bad value reference, non-finite or out-of-range value, fixed parameter after
     initialization, output set, wrong time, bad or too large step, NULL or corrupt FMU state
     is refused with fmi2Error; bad fmi2Instantiate arguments give NULL; fmi2Reset and calls
     with nvr = 0 on Integer/Boolean/String succeed.

Budget and knobs (environment): FUZZ_EXAMPLES examples per test and model (default 40: about
2 minutes on 2 cores while the properties hold; a failure adds up to 5 minutes of shrinking
per test, FUZZ_SHRINK_SECONDS lowers that), FUZZ_MODELS (default swing_arm; comma separated),
FUZZ_FMUS=a.fmu,b.fmu (fuzz these built FMUs instead of building FUZZ_MODELS). The seed is fixed
(derandomize), there is no example database. `./run fuzz` runs 500 examples of each test on all
three models.

test_known_hostile_sequences replays fixed sequences (the crashes and policy cases found so far)
through the same checks as test_hostile_master_sequences.

A failure message shows the shrunk sequence, numbered as the transcripts are, and the lines
that differ. A memory error does not always crash (address-space randomisation): hypothesis
then reports a FlakyFailure, whose message still holds the sequence. Replay one by hand:
    python tests/fuzz_calls.py SEQ FMU_DIR      tests/host/fmi_host --replay SEQ FMU_DIR ID
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fuzz_calls as fz
from fmu_helpers import unpack

ROOT = Path(__file__).resolve().parents[1]
HOST_SOURCE = ROOT / "tests" / "host" / "fmi_host.c"
CC = os.environ.get("CC", "cc")

CALL_BOUND = 20.0                 # s, wall time of one call
PROCESS_TIMEOUT_BASE = 30.0       # s
PROCESS_TIMEOUT_PER_CALL = 0.5    # s
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "40"))
MODELS = [m for m in os.environ.get("FUZZ_MODELS", "swing_arm").split(",") if m]
# FUZZ_FMUS=a.fmu,b.fmu: fuzz these already built FMUs instead (named by file stem)
PREBUILT = [Path(p) for p in os.environ.get("FUZZ_FMUS", "").split(",") if p]
if PREBUILT:
    MODELS = [p.stem for p in PREBUILT]
STEP_LIMIT = 100000               # internal steps per doStep the FMU documents (about)
if os.environ.get("FUZZ_SHRINK_SECONDS"):  # hypothesis shrinks a failure for at most 300 s
    from hypothesis.internal.conjecture import engine as _engine
    _engine.MAX_SHRINKING_SECONDS = int(os.environ["FUZZ_SHRINK_SECONDS"])

NAN, INF = math.nan, math.inf
BAD_VRS_OVER = (0, 1)             # N + k
BAD_VRS_FIXED = (2**31, 2**32 - 1)
ALL_STATES = {"I", "Init", "S", "T"}

# The FMI 2.0 co-simulation state table (modelica/Reference-FMUs src/fmi2Functions.c) for the
# states a synchronous FMU has: I Instantiated, Init InitializationMode, S StepComplete,
# T Terminated. cancel_step needs StepInProgress, which a synchronous doStep never leaves.
ALLOWED = {
    "setup_experiment": {"I"}, "enter_init": {"I"}, "exit_init": {"Init"}, "terminate": {"S"},
    "reset": ALL_STATES, "free_instance": ALL_STATES, "set_debug_logging": ALL_STATES,
    "get_real": {"Init", "S", "T"}, "get_integer": {"Init", "S", "T"},
    "get_boolean": {"Init", "S", "T"}, "get_string": {"Init", "S", "T"},
    "set_real": {"I", "Init", "S"}, "set_integer": {"I", "Init", "S"},
    "set_boolean": {"I", "Init", "S"}, "set_string": {"I", "Init", "S"},
    "get_state": ALL_STATES, "set_state": ALL_STATES, "free_state": ALL_STATES,
    "serialize": ALL_STATES, "deserialize": ALL_STATES,
    "get_directional_derivative": {"Init", "S", "T"},
    "set_real_input_derivatives": {"I", "Init", "S"},
    "get_real_output_derivatives": {"S", "T"},
    "do_step": {"S"}, "cancel_step": set(),
    "get_status": {"S", "T"}, "get_real_status": {"S", "T"}, "get_integer_status": {"S", "T"},
    "get_boolean_status": {"S", "T"}, "get_string_status": {"S", "T"},
}
STATUS_CALLS = {"get_status", "get_real_status", "get_integer_status", "get_boolean_status",
                "get_string_status"}

FUZZ_SETTINGS = settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
                         print_blob=False,
                         suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                HealthCheck.filter_too_much])


# -- the model as the model description gives it ----------------------------------------------

@dataclass(frozen=True)
class Var:
    vr: int
    name: str
    causality: str
    variability: str
    start: float | None
    min: float | None
    max: float | None
    unit: str


def _float(x):
    return None if x is None else float(x)


class Model:
    """An unzipped FMU and its variables (names, vrs, causality, variability, min/max, start)."""

    def __init__(self, fmu):
        md = fmu.md
        self.fmu, self.dir, self.id, self.guid = fmu, fmu.dir, fmu.id, fmu.guid
        self.name = md.modelName
        self.vars = []
        for v in md.modelVariables:
            unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None) or ""
            self.vars.append(Var(v.valueReference, v.name, v.causality, v.variability,
                                 _float(v.start), _float(v.min), _float(v.max), unit))
        self.vars.sort(key=lambda v: v.vr)
        assert [v.vr for v in self.vars] == list(range(len(self.vars))), "vrs are not 0..N-1"
        self.n = len(self.vars)
        self.by_vr = {v.vr: v for v in self.vars}
        self.by_name = {v.name: v for v in self.vars}
        self.inputs = [v for v in self.vars if v.causality == "input"]
        self.outputs = [v for v in self.vars if v.causality == "output"]
        params = [v for v in self.vars if v.causality == "parameter"]
        self.tunables = [v for v in params if v.variability == "tunable"]
        self.fixed = [v for v in params if v.variability == "fixed"]
        # fixed parameters that need no new kinematic tables (masses and hardpoints do: 1-2 s)
        self.cheap_fixed = [v for v in self.fixed if not v.name.startswith("hardpoints.")
                            and not v.name.endswith(".mass")]
        self.rebuild_fixed = [v for v in self.fixed if v not in self.cheap_fixed]
        self.max_step_vr = self.by_name["solver.max_step"].vr
        self.bad_vrs = [self.n + k for k in BAD_VRS_OVER] + list(BAD_VRS_FIXED)


# -- values -------------------------------------------------------------------------------------

NOMINAL = {"m": 0.01, "m/s": 0.1, "m/s2": 2.0, "rad": 0.05, "rad/s": 30.0, "rad/s2": 50.0,
           "N": 1500.0, "N.m": 50.0}
# inputs whose plausible scale is not their unit's: a chassis turns slower than a wheel spins
NOMINAL_BY_PREFIX = {"chassis.angvel.": 1.0, "chassis.angacc.": 10.0, "chassis.vel.": 10.0}
MAX_STEPS = (1e-3, 5e-4, 2e-3, 1e-2, 2.5e-4)


def _clip(a, b, var):
    if var.min is not None:
        a, b = max(a, var.min), max(b, var.min)
    if var.max is not None:
        a, b = min(a, var.max), min(b, var.max)
    return a, b


def good_value(var: Var):
    """Valid values of a variable (inside min/max; inputs small, parameters near their start)."""
    s = var.start or 0.0
    if var.name == "solver.max_step":
        return st.sampled_from(MAX_STEPS)
    if var.name == "initial.equilibrium":
        return st.sampled_from([1.0, 0.0])
    if var.causality == "input":  # about the start (chassis.pos.z: the ride height, else 0)
        scale = next((x for prefix, x in NOMINAL_BY_PREFIX.items() if var.name.startswith(prefix)),
                     NOMINAL.get(var.unit, 1.0))
        a, b = _clip(s - scale, s + scale, var)
    elif var.name.startswith("hardpoints."):
        a, b = _clip(s - 0.003, s + 0.003, var)
    elif s > 0:
        a, b = _clip(0.5 * s, 2.0 * s, var)
    elif var.min is not None and var.max is not None:
        a, b = var.min, var.max
        if var.name == "initial.travel":
            a, b = 0.25 * a, 0.25 * b
    else:
        a, b = _clip(-0.01, 0.01, var)
    if a == b:
        return st.just(a)
    return st.one_of(st.just(s) if a <= s <= b else st.just(a), st.floats(a, b))


def other_value(var: Var):
    """A valid value that is not the start value."""
    s = var.start or 0.0
    factors = [1.5, 0.75, 1.25, 2.0] if s > 0 else [1.0]
    candidates = [x for x in (_clip(f * s, f * s, var)[0] if s > 0 else s + 0.001 for f in factors)
                  if x != s]
    return st.sampled_from(candidates or [s])


def edge_values(var: Var):
    """Bad or borderline values: non-finite, huge, just outside or exactly at min/max, -0.0."""
    vals = [NAN, INF, -INF, 1e300, -1e300, -0.0]
    for bound, outward in ((var.min, -INF), (var.max, INF)):
        if bound is not None:
            vals += [bound, math.nextafter(bound, outward),
                     bound + math.copysign(max(abs(bound) * 0.01, 1e-3), outward)]
    return st.sampled_from(vals)


# -- sequences ----------------------------------------------------------------------------------

def _line(*words):
    return " ".join(fz.real(w) if isinstance(w, float) else str(w) for w in words)


def set_real_line(pairs):
    return _line("set_real", len(pairs), *[x for vr, v in pairs for x in (vr, float(v))])


def get_real_line(vrs):
    return _line("get_real", len(vrs), *vrs)


class Gen:
    """Draws one sequence, keeping a belief of where the FMU is (assuming that plausible calls
    succeed and mutations are refused) so that most calls come in a plausible order."""

    def __init__(self, draw, model: Model, slots=range(fz.SLOTS), blobs=range(fz.SLOTS),
                 allow_free=True, allow_bad_instantiate=True, allow_huge=True, rebuilds=True):
        self.draw, self.m = draw, model
        self.slots, self.blobs = list(slots), list(blobs)
        self.allow_free, self.allow_bad_instantiate = allow_free, allow_bad_instantiate
        self.allow_huge, self.rebuilds = allow_huge, rebuilds
        self.lines: list[str] = []
        self.phase = None          # None (no instance), "I", "Init", "S", "T"
        self.saved = {}            # slot -> (phase, t) at get_state
        self.blob_of = {}          # blob -> (phase, t)
        self._fresh()

    def _fresh(self):
        self.t = self.start = 0.0
        self.stop = None
        self.max_step = self.m.by_name["solver.max_step"].start

    def emit(self, *lines):
        self.lines.extend(lines)

    def pick(self, options):
        return self.draw(st.sampled_from(options))

    # plausible calls ------------------------------------------------------------------------

    def instantiate(self):
        self.emit("instantiate fuzz 1 GUID 1")
        self.phase = "I"
        self._fresh()

    def instantiate_bad(self):
        self.emit(self.pick(["instantiate - 1 GUID 1", 'instantiate "" 1 GUID 1',
                             "instantiate fuzz 0 GUID 1", "instantiate fuzz 1 - 1",
                             "instantiate fuzz 1 {00000000-0000-0000-0000-000000000000} 1",
                             "instantiate fuzz 1 GUID 0"]))

    def setup(self):
        start = self.pick([0.0, 0.0, 1.5, -2.0, 1e6])
        stop_defined = self.draw(st.integers(0, 7)) == 7
        stop = start + self.pick([0.2, 0.05, 1.0]) if stop_defined else 0.0
        tol_defined = self.draw(st.booleans())
        self.emit(_line("setup_experiment", int(tol_defined), 1e-6 if tol_defined else 0.0,
                        float(start), int(stop_defined), float(stop)))
        self.start = self.t = start
        self.stop = stop if stop_defined else None

    def _pairs(self, pool, k_max=3, other=False):
        chosen = self.draw(st.lists(st.sampled_from(pool), min_size=1, max_size=k_max))
        chosen = list({v.vr: v for v in chosen}.values())  # each variable once
        return [(v.vr, self.draw(other_value(v) if other else good_value(v))) for v in chosen]

    def start_values(self):
        pool = self.m.inputs + self.m.tunables + self.m.cheap_fixed
        if self.rebuilds and self.draw(st.integers(0, 7)) == 7:
            pool = self.m.rebuild_fixed  # a new geometry or mass: kinematic tables re-solved
        pairs = self._pairs(pool)
        self.emit(set_real_line(pairs))
        for vr, value in pairs:
            if vr == self.m.max_step_vr:
                self.max_step = value

    def enter_init(self):
        self.emit("enter_init")
        self.phase = "Init"

    def exit_init(self):
        self.emit("exit_init")
        self.phase = "S"
        self.t = self.start

    def step(self):
        h = self.draw(st.one_of(st.sampled_from([1e-3, 2e-3, 5e-3, 1e-2]), st.floats(1e-3, 1e-2)))
        self.emit(_line("do_step", float(self.t), float(h), int(self.draw(st.booleans()))))
        if self.stop is None or self.t + h <= self.stop:
            self.t = self.t + h

    def set_inputs(self):
        self.emit(set_real_line(self._pairs(self.m.inputs, 2)))

    def set_inputs_step(self):
        self.set_inputs()
        self.step()

    def get_outputs(self):
        if self.draw(st.booleans()):
            vrs = [v.vr for v in self.m.outputs]
        else:
            vrs = self.draw(st.lists(st.sampled_from([v.vr for v in self.m.outputs]),
                                     min_size=1, max_size=6))
        self.emit(get_real_line(vrs))

    def get_some(self):
        self.emit(get_real_line(self.draw(st.lists(st.integers(0, self.m.n - 1), min_size=1,
                                                   max_size=5))))

    def set_tunable(self, other=False):
        self.emit(set_real_line(self._pairs(self.m.tunables, 2, other)))

    def get_state(self):
        k = self.pick(self.slots)
        self.emit(f"get_state {k}")
        self.saved[k] = (self.phase, self.t, self.start, self.stop, self.max_step)

    def set_state(self):
        if not self.saved:
            return self.get_state()  # plausible: save before restoring (empty slots: empty_slot)
        k = self.pick(sorted(self.saved))
        self.emit(f"set_state {k}")
        self.phase, self.t, self.start, self.stop, self.max_step = self.saved[k]

    def free_state(self):
        if not self.saved:
            return self.get_state()
        k = self.pick(sorted(self.saved))
        self.emit(f"free_state {k}")
        self.saved.pop(k, None)

    def serialize(self):
        if not self.saved:
            self.get_state()
        k, b = self.pick(sorted(self.saved)), self.pick(self.blobs)
        self.emit(f"serialize {k} {b}")
        self.blob_of[b] = self.saved[k]

    def deserialize(self):
        if not self.blob_of:
            return self.serialize()
        b, k = self.pick(sorted(self.blob_of)), self.pick(self.slots)
        self.emit(f"deserialize {b} {k}")
        self.saved[k] = self.blob_of[b]
        if self.draw(st.booleans()):
            self.emit(f"set_state {k}")
            self.phase, self.t, self.start, self.stop, self.max_step = self.saved[k]

    def terminate(self):
        self.emit("terminate")
        self.phase = "T"

    def reset(self):
        self.emit("reset")
        self.phase = "I"
        self._fresh()

    def free(self):
        self.emit("free_instance")
        self.phase = None
        self.saved.clear()

    # mutations ------------------------------------------------------------------------------

    def mutation(self):
        options = ["wrong_state_call", "bad_vr", "wrong_type", "bad_value", "wrong_time",
                   "bad_step", "corrupt_blob", "empty_slot", "misc_api", "set_output",
                   "fixed_after_init", "bad_value"]
        if self.allow_huge:
            options.append("huge_step")
        if self.allow_free:
            options.append("free")
        getattr(self, self.pick(options))()

    def _simple_call(self, name):
        m, out, inp = self.m, self.m.outputs[0].vr, self.m.inputs[0].vr
        return {"setup_experiment": "setup_experiment 0 0.0 0.0 0 0.0", "enter_init": "enter_init",
                "exit_init": "exit_init", "terminate": "terminate",
                "do_step": _line("do_step", float(self.t), 1e-3, 1),
                "get_real": f"get_real 1 {out}", "set_real": f"set_real 1 {inp} 0.0",
                "get_integer": "get_integer 0", "set_boolean": "set_boolean 0",
                "get_string": "get_string 0", "set_integer": "set_integer 0",
                "get_status": "get_status 0", "get_real_status": "get_real_status 2",
                "cancel_step": "cancel_step",
                "get_real_output_derivatives": f"get_real_output_derivatives 1 {out} 1",
                "set_real_input_derivatives": f"set_real_input_derivatives 1 {inp} 1 0.5",
                "get_directional_derivative":
                    f"get_directional_derivative 1 {out} 1 {m.inputs[0].vr} 1.0"}[name]

    def wrong_state_call(self):
        phase = self.phase if self.phase in ALL_STATES else "S"
        names = ["setup_experiment", "enter_init", "exit_init", "terminate", "do_step",
                 "get_real", "set_real", "get_integer", "set_integer", "set_boolean",
                 "get_string", "get_status", "get_real_status", "cancel_step",
                 "get_real_output_derivatives", "set_real_input_derivatives",
                 "get_directional_derivative"]
        wrong = [n for n in names if phase not in ALLOWED[n]]
        self.emit(self._simple_call(self.pick(wrong)))

    def bad_vr(self):
        bad = self.pick(self.m.bad_vrs)
        if self.draw(st.booleans()):
            vrs = [bad] if self.draw(st.booleans()) else [self.m.outputs[0].vr, bad]
            self.emit(get_real_line(vrs))
        else:
            good = self._pairs(self.m.inputs, 1)
            pairs = [(bad, 0.0)] if self.draw(st.booleans()) else good + [(bad, 0.0)]
            self.emit(set_real_line(pairs))

    def wrong_type(self):
        kind = self.pick(["get_boolean", "get_integer", "get_string", "set_integer",
                          "set_boolean", "set_string"])
        n = self.pick([1, 0, 2])
        vrs = self.draw(st.lists(st.one_of(st.integers(0, self.m.n - 1),
                                           st.sampled_from(self.m.bad_vrs)),
                                 min_size=n, max_size=n))
        if kind.startswith("get"):
            self.emit(_line(kind, n, *vrs))
        else:
            value = {"set_integer": lambda: self.pick([1, 0, -7, 2**31 - 1]),
                     "set_boolean": lambda: self.pick([1, 0]),
                     "set_string": lambda: self.pick(["abc", "-", '""', "%25s%25n"])}[kind]
            self.emit(_line(kind, n, *[x for vr in vrs for x in (vr, value())]))

    def bad_value(self):
        pool = self.m.inputs + self.m.tunables + self.m.fixed
        var = self.pick(pool)
        pair = (var.vr, self.draw(edge_values(var)))
        if self.draw(st.booleans()):
            self.emit(set_real_line([pair]))
        else:  # with a good value in the same call: all or nothing
            good = self._pairs(self.m.inputs, 1)
            self.emit(set_real_line(good + [pair] if self.draw(st.booleans()) else [pair] + good))
        if self.draw(st.booleans()):
            self.step()

    def set_output(self):
        var = self.pick(self.m.outputs)
        self.emit(set_real_line([(var.vr, self.pick([0.0, 1.0, NAN]))]))

    def fixed_after_init(self):
        var = self.pick(self.m.cheap_fixed)
        self.emit(set_real_line([(var.vr, self.draw(good_value(var)))]))

    def wrong_time(self):
        t = self.pick([self.t + 1e-3, self.t - 1e-3, NAN, INF, -INF, self.t + 1.0, -1.0,
                       self.t * (1 + 1e-15) + 1e-300])
        self.emit(_line("do_step", float(t), 1e-3, 1))

    def bad_step(self):
        h = self.pick([0.0, -0.0, -1e-3, NAN, INF, -INF, 5e-324, 1e-17])
        self.emit(_line("do_step", float(self.t), float(h), 1))
        if math.isfinite(h) and h > 0 and (self.stop is None or self.t + h <= self.stop):
            self.t = self.t + h  # tiny but valid

    def huge_step(self):
        h = self.pick([self.max_step * STEP_LIMIT * 1.02, 1e6, 1e300, 3600.0])
        self.emit(_line("do_step", float(self.t), float(h), 1))

    def corrupt_blob(self):
        b = self.pick(sorted(self.blob_of) or self.blobs)
        offset = self.draw(st.one_of(st.integers(0, 60), st.integers(0, 2**64 - 1)))
        self.emit(f"corrupt {b} {offset} {self.draw(st.integers(0, 255))}")
        k = self.pick(self.slots)
        self.emit(f"deserialize {b} {k}")
        self.saved.pop(k, None)
        if self.draw(st.booleans()):
            self.emit(f"set_state {k}")
            self.phase = "?"

    def empty_slot(self):
        used = set(self.saved)
        empty = [k for k in self.slots if k not in used] or self.slots
        k = self.pick(empty)
        b = self.pick([b for b in self.blobs if b not in self.blob_of] or self.blobs)
        self.emit(self.pick([f"set_state {k}", f"serialize {k} {b}", f"free_state {k}",
                             f"deserialize {b} {k}"]))
        if self.lines[-1].startswith("deserialize"):
            self.saved.pop(k, None)

    def misc_api(self):
        out, inp = self.m.outputs[0].vr, self.m.inputs[0].vr
        kind = self.draw(st.integers(0, 3))
        self.emit(self.pick([
            f"get_status {kind}", f"get_real_status {kind}", f"get_integer_status {kind}",
            f"get_boolean_status {kind}", f"get_string_status {kind}", "cancel_step",
            "set_debug_logging 1 0", "set_debug_logging 1 1 logAll",
            "set_debug_logging 0 1 no-such-category", "get_types_platform", "get_version",
            f"get_real_output_derivatives 1 {out} 1", f"set_real_input_derivatives 1 {inp} 1 0.5",
            f"get_directional_derivative 1 {out} 1 {inp} 1.0"]))

    # the walk -------------------------------------------------------------------------------

    MENUS = {
        None: ["instantiate"] * 6 + ["instantiate_bad", "get_outputs"],
        "I": ["enter_init", "setup", "start_values", "enter_init", "mutation", "start_values",
              "get_state", "enter_init"],
        "Init": ["exit_init", "start_values", "exit_init", "get_outputs", "mutation"],
        "S": ["step", "set_inputs_step", "step", "get_outputs", "step", "set_inputs", "get_some",
              "set_inputs_step", "step", "get_state", "set_state", "serialize", "deserialize",
              "set_tunable", "free_state", "terminate", "reset", "mutation", "mutation",
              "mutation", "mutation", "mutation"],
        "T": ["reset", "get_outputs", "get_state", "set_state", "serialize", "free", "mutation",
              "mutation"],
    }

    def action(self, menu=None):
        phase = self.phase if self.phase in self.MENUS else "S"
        options = menu or self.MENUS[phase]
        if phase is None and not self.allow_bad_instantiate:
            options = ["instantiate"]
        if not self.allow_free:
            options = [o for o in options if o != "free"]
        getattr(self, self.pick(options))()

    def walk(self, max_actions, menu=None, stop_one_in=20):
        """Up to max_actions actions, each with its continue flag one span of choices (the
        shrinker deletes an action whole; a flag shrunk to 0 ends the walk there)."""
        for _ in range(max_actions):
            if not self.draw(_next_action(self, menu, stop_one_in)):
                break
        return self.lines


@st.composite
def _next_action(draw, gen, menu, stop_one_in):
    if draw(st.integers(0, stop_one_in - 1)) == 0:
        return False
    outer, gen.draw = gen.draw, draw
    try:
        gen.action(menu)
    finally:
        gen.draw = outer
    return True


@st.composite
def sequences(draw, model, max_actions=60):
    """Mostly plausible sequences with mutations (property 1, 2, 3, 6, 7, 8)."""
    return Gen(draw, model).walk(max_actions, stop_one_in=30)


@st.composite
def reset_cases(draw, model, max_actions=25):
    """(prefix, suffix): prefix from a fresh instance, slots 0..3; suffix as if just
    instantiated, slots 4..7; no free_instance (property 4)."""
    first = Gen(draw, model, slots=range(4), blobs=range(4), allow_free=False,
                allow_bad_instantiate=False)
    first.instantiate()
    prefix = first.walk(max_actions)
    second = Gen(draw, model, slots=range(4, 8), blobs=range(4, 8), allow_free=False,
                 allow_bad_instantiate=False)
    second.instantiate()
    suffix = second.walk(max_actions)[1:] or ["get_real 1 0"]
    return prefix, suffix


@st.composite
def restore_cases(draw, model):
    """(lines, segments, tail): a sequence that replays the segment X after restoring the state
    S it started from, and the [start, end) call indices of each copy of X (property 5)."""
    gen = Gen(draw, model, slots=[0], blobs=[0], allow_free=False, allow_bad_instantiate=False,
              allow_huge=False, rebuilds=False)
    gen.instantiate()
    gen.walk(3, ["setup", "start_values"], stop_one_in=2)
    gen.enter_init()
    if draw(st.booleans()):
        gen.start_values()
    gen.exit_init()
    gen.walk(12, ["step", "set_inputs_step", "set_tunable", "get_outputs", "bad_value"],
             stop_one_in=6)
    gen.emit("get_state 0")
    t0 = gen.t
    x = Gen(draw, model, allow_free=False, allow_huge=False, rebuilds=False)
    x.phase, x.t, x.start, x.stop, x.max_step = "S", t0, gen.start, gen.stop, gen.max_step
    x.step()
    x.walk(11, ["step", "set_inputs_step", "get_outputs", "set_inputs", "get_some", "set_tunable",
                "bad_value", "bad_vr", "wrong_type", "wrong_time", "bad_step", "set_output",
                "fixed_after_init"], stop_one_in=6)
    x.get_outputs()
    segment = x.lines
    lines = list(gen.lines)
    segments = []

    def put_x():
        segments.append((len(lines), len(lines) + len(segment)))
        lines.extend(segment)

    put_x()
    between = Gen(draw, model, allow_free=False, allow_huge=False, rebuilds=False)
    between.phase, between.t = "S", x.t
    between.set_tunable(other=True)
    between.walk(3, ["set_tunable", "step", "set_inputs_step", "set_inputs"], stop_one_in=2)
    lines += between.lines
    lines.append("set_state 0")
    put_x()
    tail = draw(st.sampled_from(["reset", "instance", "none"]))
    if tail != "none":
        lines.append("serialize 0 0")
        lines += ["reset"] if tail == "reset" else ["free_instance", "instantiate fuzz 1 GUID 1"]
        lines += ["deserialize 0 1", "set_state 1"]
        put_x()
    return lines, segments, tail


# -- fixtures ------------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def fuzz_work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="session")
def fuzz_fmus(fuzz_work):
    """name -> Model: each FUZZ_MODELS model built once by build_fmu.py in a child process (as
    tests/test_fmu.py's modified_core_fmu: the build's imports and sys.path changes stay out of
    this process), unzipped; or the FUZZ_FMUS files, unzipped."""
    result = {}
    for fmu_file in PREBUILT:
        result[fmu_file.stem] = Model(unpack(fmu_file, fuzz_work / "unzipped" / fmu_file.stem))
    for name in MODELS if not PREBUILT else ():
        dist = fuzz_work / "dist"
        proc = subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--dist", str(dist),
                               str(ROOT / "models" / f"{name}.toml")],
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        result[name] = Model(unpack(dist / f"{name}.fmu", fuzz_work / "unzipped" / name))
    return result


@pytest.fixture(scope="session")
def fuzz_host(fuzz_work):
    if shutil.which(CC) is None:
        pytest.skip(f"no C compiler ('{CC}') for the C host")
    host = fuzz_work / "fmi_host"
    subprocess.run([CC, "-std=c11", "-O2", "-Wall", "-o", str(host), str(HOST_SOURCE), "-ldl"],
                   check=True)
    return host


@pytest.fixture(scope="session", params=MODELS)
def model(request, fuzz_fmus):
    return fuzz_fmus[request.param]


@pytest.fixture(scope="session")
def runner(fuzz_host, fuzz_work):
    def run(model, *jobs):
        return fz.run_all(jobs, model.dir, model.id, fuzz_host, timeout=process_timeout,
                          workdir=fuzz_work)
    return run


def process_timeout(n_calls):
    return PROCESS_TIMEOUT_BASE + PROCESS_TIMEOUT_PER_CALL * n_calls


# -- checks -------------------------------------------------------------------------------------

def listing(lines, mark=()):
    calls = fz.calls_of(lines)
    return "\n".join(f"{'>' if k in mark else ' '}{k:4d}  {line}" for k, line in enumerate(calls))


def report(title, lines, detail, mark=()):
    return (f"{title}\n--- the sequence ({len(fz.calls_of(lines))} calls; '>' marks the calls "
            f"concerned) ---\n{listing(lines, mark)}\n--- {detail}")


def survival_problems(run):
    """Property 1 for one run: a text per problem."""
    problems = []
    if run.died:
        problems.append(f"{run.death()}\n    stderr (end): {run.tail(6)}")
    slow = {k: s for k, s in run.times.items() if s > CALL_BOUND}
    for k, s in sorted(slow.items()):
        problems.append(f"{run.host}: call {k} took {s:.1f} s > {CALL_BOUND:g} s: {run.calls[k]}")
    return problems


def assert_survived(lines, *runs):
    problems = [p for run in runs for p in survival_problems(run)]
    mark = {len(r.entries) for r in runs if r.died} | {k for r in runs for k, s in r.times.items()
                                                       if s > CALL_BOUND}
    assert not problems, report("property 1: a process died or a call was too slow", lines,
                                "\n".join(problems), mark)


def assert_statuses(lines, *runs):
    bad = [(r.host, e) for r in runs for e in r.entries
           if e.result in ("fmi2Fatal", "fmi2Pending") or e.result.startswith("status(")
           or (e.result == "fmi2Discard" and e.call not in STATUS_CALLS)]
    assert not bad, report("property 7: fmi2Fatal, fmi2Discard or fmi2Pending returned", lines,
                           "\n".join(f"{h}: {e.index} {e.text}" for h, e in bad),
                           {e.index for _, e in bad})


def assert_finite(lines, *runs):
    bad = [(r.host, e) for r in runs for e in r.entries
           if e.call in ("get_real", "get_real_status") and e.ok
           and any(not math.isfinite(float(v)) for v in e.values)]
    detail = []
    for host, e in bad:
        vrs = fz.parse(fz.calls_of(lines)[e.index])[1][1:]
        named = [f"vr {vr} = {v}" for vr, v in zip(vrs, e.values) if not math.isfinite(float(v))]
        detail.append(f"{host}: call {e.index} {e.call} {e.result}: {', '.join(named)}")
    assert not bad, report("property 2: fmi2GetReal returned fmi2OK with a non-finite value",
                           lines, "\n".join(detail), {e.index for _, e in bad})


def differences(a, b, label_a, label_b, index_a=None, index_b=None, limit=8):
    """Lines that differ between two entry lists compared position by position."""
    out = []
    for k in range(max(len(a), len(b))):
        ta = a[k].text if k < len(a) else "(missing)"
        tb = b[k].text if k < len(b) else "(missing)"
        if ta != tb:
            ia = index_a(k) if index_a else k
            ib = index_b(k) if index_b else k
            out.append(f"  {label_a} call {ia}: {ta}\n  {label_b} call {ib}: {tb}")
    if len(out) > limit:
        out = out[:limit] + [f"  ... {len(out) - limit} more"]
    return out


def assert_same_on_both_hosts(lines, fm, ch):
    diff = differences(fm.entries, ch.entries, "fmpy", "c   ")
    mark = {k for k in range(max(len(fm.entries), len(ch.entries)))
            if k >= min(len(fm.entries), len(ch.entries)) or fm.entries[k].text != ch.entries[k].text}
    assert not diff, report("property 6: fmpy and the C host differ", lines, "\n".join(diff),
                            mark)


# -- the policy oracle (property 8) --------------------------------------------------------------

HEADER = "suspension-fmu-state 1 "


@dataclass(frozen=True)
class Snapshot:
    """What the oracle knows of a saved FMU state (None fields: not known)."""

    mode: str | None
    time: float | None
    start: float | None
    stop: float | None
    max_step: float | None


UNKNOWN = Snapshot(None, None, None, None, None)


@dataclass(frozen=True)
class Blob:
    """A serialized state the host holds: whose state, its size, what corrupt did to it."""

    snap: Snapshot
    size: int
    header_ok: bool = True
    changed: bool = False


class Oracle:
    """Follows the FMU through a transcript and says which calls the policy must refuse.

    It knows only what the transcript shows: the state table position after each successful
    transition, the FMU time, start and stop time, solver.max_step, what each FMU-state slot and
    blob holds. Where it cannot know (a state restored from a corrupted blob), it asserts nothing
    that depends on it. Margins are generous ("about" 100000 internal steps: 1 % more; a wrong
    time: off by more than 1e-6 relative)."""

    def __init__(self, model: Model):
        self.m = model
        self.mode = None           # None: no instance; "I", "Init", "S", "T"; "?" unknown
        self.slots = [None] * fz.SLOTS   # None empty, else Snapshot
        self.blobs = [None] * fz.SLOTS   # None absent, else Blob
        self._fresh()

    def _fresh(self):
        self.time = None
        self.start, self.stop = 0.0, None
        self.max_step = self.m.by_name["solver.max_step"].start

    def snapshot(self):
        return Snapshot(self.mode, self.time, self.start, self.stop, self.max_step)

    def restore(self, snap: Snapshot):
        same = snap.mode == self.mode
        self.mode = snap.mode if snap.mode is not None else "?"
        if not same and self.mode in ("I", "Init", "S", "T"):
            self.mode = "?"  # whether a restore also restores the state-table position: not asserted
        self.time, self.start, self.stop, self.max_step = snap.time, snap.start, snap.stop, snap.max_step

    # what the policy requires of one call
    def requirement(self, cmd, f):
        """("refuse", why) / ("succeed", why) / (None, None)."""
        m, mode = self.m, self.mode
        if cmd == "instantiate":
            name, kind, guid, logger = f
            bad = [why for cond, why in (
                (name in ("-", '""'), "NULL or empty instance name"), (kind != "1", "ModelExchange"),
                (guid != "GUID", "wrong or NULL GUID"), (logger != "1", "no logger"))
                if cond]
            return ("null", "; ".join(bad)) if bad else ("ptr", "valid arguments")
        if mode in ALL_STATES and cmd in ALLOWED and mode not in ALLOWED[cmd]:
            return "refuse", f"not allowed in state {mode}"
        if cmd == "cancel_step":
            return "refuse", "no step in progress"
        if cmd == "reset":
            return "succeed", "fmi2Reset is allowed in every state"
        if cmd in ("set_real", "get_real"):
            n = int(f[0])
            vrs = [int(x) for x in (f[1::2] if cmd == "set_real" else f[1:])][:n]
            values = [float(x) for x in f[2::2]] if cmd == "set_real" else []
            for vr in vrs:
                if vr >= m.n:
                    return "refuse", f"value reference {vr} >= {m.n}"
            for vr, value in zip(vrs, values):
                var = m.by_vr[vr]
                if not math.isfinite(value):
                    return "refuse", f"{var.name} = {value}"
                if var.min is not None and value < var.min:
                    return "refuse", f"{var.name} = {value!r} < min {var.min!r}"
                if var.max is not None and value > var.max:
                    return "refuse", f"{var.name} = {value!r} > max {var.max!r}"
                if var.causality == "output":
                    return "refuse", f"{var.name} is an output"
                if var.variability == "fixed" and mode in ("S", "T"):
                    return "refuse", f"fixed parameter {var.name} after initialization"
            return None, None
        if cmd in ("set_integer", "set_boolean", "set_string", "get_integer", "get_boolean",
                   "get_string"):
            if int(f[0]) > 0:
                return "refuse", "no Integer, Boolean or String variables"
            if mode in ALL_STATES:
                return "succeed", "nvr = 0"
            return None, None
        if cmd in ("set_real_input_derivatives", "get_real_output_derivatives"):
            step = 3 if cmd.startswith("set") else 2
            n = int(f[0])
            if any(int(vr) >= m.n for vr in f[1::step][:n]):
                return "refuse", "bad value reference"
            return None, None
        if cmd == "get_directional_derivative":
            nu = int(f[0])
            nk = int(f[1 + nu])
            if any(int(vr) >= m.n for vr in f[1:1 + nu] + f[2 + nu:2 + nu + nk]):
                return "refuse", "bad value reference"
            return None, None
        if cmd == "setup_experiment":
            start, stop_defined, stop = float(f[2]), f[3] == "1", float(f[4])
            if not math.isfinite(start):
                return "refuse", f"start time {start}"
            if stop_defined and (math.isnan(stop) or stop < start):
                return "refuse", f"stop time {stop} before start {start}"
            return None, None
        if cmd == "do_step":
            t, h = float(f[0]), float(f[1])
            if not math.isfinite(t):
                return "refuse", f"communication point {t}"
            if not (math.isfinite(h) and h > 0):
                return "refuse", f"step {h}"
            if mode == "S" and self.time is not None and \
                    abs(t - self.time) > 1e-6 * max(1.0, abs(self.time)):
                return "refuse", f"t = {t!r} but the FMU is at {self.time!r}"
            if self.max_step and h / self.max_step > STEP_LIMIT * 1.01:
                return "refuse", f"{h!r} s needs {h / self.max_step:.3g} internal steps"
            if mode == "S" and self.stop is not None and self.time is not None and \
                    self.time + h > self.stop + 1e-6 * max(1.0, abs(self.stop)):
                return "refuse", f"past the stop time {self.stop!r}"
            return None, None
        if cmd in ("set_state", "serialize") and self.slots[int(f[0])] is None:
            return "refuse", f"slot {f[0]} holds no state (NULL)"
        if cmd == "deserialize":
            blob = self.blobs[int(f[0])]
            if blob is None:
                return "refuse", f"no blob {f[0]} (NULL, 0 bytes)"
            if not blob.header_ok:
                return "refuse", "corrupted header"
        return None, None

    def follow(self, cmd, f, e):
        """Update from what the call did (e: its entry)."""
        ok = e.ok
        if cmd == "instantiate":
            if e.result == "ok-ptr":
                self.mode = "I"
                self.slots = [None] * fz.SLOTS
                self._fresh()
        elif cmd == "free_instance":
            self.mode = None
            self.slots = [None] * fz.SLOTS
        elif cmd == "corrupt":
            if e.result == "ok":
                blob = self.blobs[int(f[0])]
                offset, byte = int(f[1]) % blob.size, int(f[2])
                header = (HEADER + self.m.guid).encode()
                if offset < len(header):
                    if header[offset] != byte:
                        blob = replace(blob, header_ok=False, changed=True)
                else:
                    blob = replace(blob, changed=True)  # the original byte is not known here
                self.blobs[int(f[0])] = blob
        elif not ok:
            pass
        elif cmd == "setup_experiment":
            self.start = float(f[2])
            self.stop = float(f[4]) if f[3] == "1" else None
        elif cmd == "enter_init":
            self.mode = "Init"
        elif cmd == "exit_init":
            self.mode, self.time = "S", self.start
        elif cmd == "do_step":
            self.mode, self.time = "S", float(f[0]) + float(f[1])
        elif cmd == "terminate":
            self.mode = "T"
        elif cmd == "reset":
            self.mode = "I"
            self._fresh()
        elif cmd == "set_real":
            n = int(f[0])
            for vr, value in list(zip(f[1::2], f[2::2]))[:n]:
                if int(vr) == self.m.max_step_vr:
                    self.max_step = float(value)
        elif cmd == "get_state":
            self.slots[int(f[0])] = self.snapshot()
        elif cmd == "set_state":
            self.restore(self.slots[int(f[0])] or UNKNOWN)
        elif cmd == "free_state":
            self.slots[int(f[0])] = None
        elif cmd == "serialize":
            self.blobs[int(f[1])] = Blob(self.slots[int(f[0])] or UNKNOWN, int(e.values[0]))
        elif cmd == "deserialize":
            blob = self.blobs[int(f[0])]
            self.slots[int(f[1])] = blob.snap if blob and not blob.changed else UNKNOWN
        if cmd in ("get_state", "free_state", "deserialize") and e.values:
            k = int(f[1]) if cmd == "deserialize" else int(f[0])
            if e.values[-1] == "null":
                self.slots[k] = None        # what the host holds now
            elif self.slots[k] is None:
                self.slots[k] = UNKNOWN


def policy_violations(model, lines, entries):
    oracle, out = Oracle(model), []
    for line, e in zip(fz.calls_of(lines), entries):
        cmd, f = fz.parse(line)
        if e.result == "skipped":
            continue
        need, why = oracle.requirement(cmd, f)
        got = e.result
        if need == "refuse" and got != "fmi2Error":
            out.append((e.index, f"call {e.index} {line!r} returned {got}; must be refused: {why}"))
        elif need == "succeed" and not e.ok:
            out.append((e.index, f"call {e.index} {line!r} returned {got}; must succeed: {why}"))
        elif need == "null" and got != "NULL":
            out.append((e.index, f"call {e.index} {line!r} returned {got}; must be NULL: {why}"))
        elif need == "ptr" and got != "ok-ptr":
            out.append((e.index, f"call {e.index} {line!r} returned {got}; must succeed: {why}"))
        elif cmd == "free_state" and e.ok and e.values[-1] != "null":
            out.append((e.index, f"call {e.index} {line!r}: fmi2FreeFMUstate left the pointer"))
        elif cmd in ("get_state", "deserialize") and e.ok and e.values[-1] != "ptr":
            out.append((e.index, f"call {e.index} {line!r} succeeded with a NULL state"))
        oracle.follow(cmd, f, e)
    return out


# -- property 3: the shadow without the refused calls --------------------------------------------

def without_refused(lines, entries):
    """The call lines with every refused call removed, and the original index of each kept."""
    calls = fz.calls_of(lines)
    keep = [k for k, e in enumerate(entries) if not e.refused]
    keep += list(range(len(entries), len(calls)))
    return [calls[k] for k in keep], keep


def assert_refusals_change_nothing(run_fn, model, lines, original):
    if not any(e.refused for e in original.entries):
        return
    shadow_lines, keep = without_refused(lines, original.entries)
    (shadow,) = run_fn(model, ("c", shadow_lines))
    assert_survived(shadow_lines, shadow)
    kept = [original.entries[k] for k in keep]
    diff, where = [], set()
    for a, b in zip(kept, shadow.entries):
        if a.call not in STATUS_CALLS and a.text != b.text:
            diff.append(f"  with the refused calls    call {a.index}: {a.text}\n"
                        f"  shadow without them       call {a.index}: {b.text}")
            where.add(a.index)
    if len(kept) != len(shadow.entries):
        diff.append(f"  {len(kept)} calls kept, the shadow printed {len(shadow.entries)}")
    refused = [e.index for e in original.entries if e.refused]
    more = [f"  ... {len(diff) - 8} more"] if len(diff) > 8 else []
    if where and all(original.entries[k].call == "serialize" for k in where):
        more.append("  (only serialized sizes differ: the refused call left something in the FMU "
                    "state, although every fmi2GetReal agrees)")
    assert not diff, report(
        "property 3: a refused call changed something (the same sequence without the refused "
        f"calls {refused} gives other results)", lines, "\n".join(diff[:8] + more),
        set(refused) | set(sorted(where)[:1]))


# -- the tests ------------------------------------------------------------------------------------

def check_sequence(model, runner, lines):
    """Properties 1, 2, 3, 6, 7 and 8 on one sequence (both hosts, then the shadow)."""
    fm, ch = runner(model, ("fmpy", lines), ("c", lines))
    assert_survived(lines, fm, ch)
    assert_statuses(lines, fm, ch)
    assert_finite(lines, fm, ch)
    assert_same_on_both_hosts(lines, fm, ch)
    assert_refusals_change_nothing(runner, model, lines, ch)
    violations = policy_violations(model, lines, ch.entries)
    assert not violations, report("property 8: the FMU did not do what the policy says", lines,
                                  "\n".join(v for _, v in violations[:8]),
                                  {k for k, _ in violations[:8]})


@FUZZ_SETTINGS
@given(data=st.data())
def test_hostile_master_sequences(model, runner, data):
    """Properties 1, 2, 3, 6, 7 and 8 on random sequences."""
    check_sequence(model, runner, data.draw(sequences(model), label="sequence"))


def _known(m):
    out, road, start = m.outputs[0].vr, m.by_name["road.z"].vr, "instantiate fuzz 1 GUID 1"
    ready = [start, "enter_init", "exit_init"]
    spring = next(v for v in m.vars if v.name.endswith(".free_length"))
    shortest = spring.min if spring.min is not None else 0.0
    return {
        # pythonfmu 0.7.0: two Python exceptions, then any call crashed (SIGSEGV)
        "two_get_boolean_then_step": ready + [f"get_boolean 1 {out}", f"get_boolean 1 {out}",
                                              "do_step 0.0 0.001 1", f"get_real 1 {out}"],
        "null_instance_name": ["instantiate - 1 GUID 1", start, f"get_real 1 {out}"],
        "empty_name_no_logger_wrong_guid": [
            'instantiate "" 1 GUID 1', "instantiate fuzz 1 GUID 0", "instantiate fuzz 0 GUID 1",
            "instantiate fuzz 1 {00000000-0000-0000-0000-000000000000} 1", start],
        "value_reference_n": ready + [f"set_real 2 {road} 0.01 {m.n} 0.0", f"get_real 2 {out} {m.n}",
                                      f"set_real 1 {m.n} 0.0", "do_step 0.0 0.001 1",
                                      f"get_real 1 {out}"],
        "serialize_empty_slot": ready + ["serialize 1 0", "set_state 1", "deserialize 2 3",
                                         "do_step 0.0 0.001 1", f"get_real 1 {out}"],
        "free_state_sets_null": ready + ["get_state 0", "free_state 0", "set_state 0"],
        "nan_time_and_step": ready + ["do_step nan 0.001 1", "do_step 0.0 nan 1",
                                      "do_step 0.0 1e300 1", f"get_real 1 {out}"],
        "get_real_before_init": [start, f"get_real 1 {out}", "enter_init", f"get_real 1 {out}"],
        "nan_input_then_step": ready + [f"set_real 1 {road} nan", "do_step 0.0 0.001 1",
                                        f"get_real 1 {out}"],
        # a valid but unbuildable spring: exitInitializationMode refused, the state unchanged
        "failed_exit_init": [start, "enter_init", _line("set_real", 1, spring.vr, float(shortest)),
                             "exit_init", "get_state 0", "serialize 0 0",
                             _line("set_real", 1, spring.vr, float(spring.start)), "exit_init",
                             "do_step 0.0 0.001 1", f"get_real 1 {out}"],
    }


KNOWN = ["two_get_boolean_then_step", "null_instance_name", "empty_name_no_logger_wrong_guid",
         "value_reference_n", "serialize_empty_slot", "free_state_sets_null", "nan_time_and_step",
         "get_real_before_init", "nan_input_then_step", "failed_exit_init"]


@pytest.mark.parametrize("case", KNOWN)
def test_known_hostile_sequences(model, runner, case):
    """Fixed sequences (crashes and policy cases found before): the checks of the random test."""
    cases = _known(model)
    assert sorted(cases) == sorted(KNOWN)
    check_sequence(model, runner, cases[case])


@FUZZ_SETTINGS
@given(data=st.data())
def test_reset_equals_fresh_instance(model, runner, data):
    """Property 4: prefix + reset + suffix gives the suffix transcript of instantiate + suffix."""
    prefix, suffix = data.draw(reset_cases(model), label="prefix, suffix")
    with_reset = prefix + ["reset"] + suffix
    fresh = [prefix[0]] + suffix
    a, b = runner(model, ("c", with_reset), ("c", fresh))
    assert_survived(with_reset, a)
    assert_survived(fresh, b)
    k = len(fz.calls_of(prefix))
    assert a.entries[k].result == "fmi2OK", report(
        "property 4: fmi2Reset refused", with_reset, a.entries[k].text, {k})
    diff = differences(a.entries[k + 1:], b.entries[1:], "after reset  ", "fresh        ",
                       index_a=lambda j: k + 1 + j, index_b=lambda j: 1 + j)
    assert not diff, report(
        f"property 4: after fmi2Reset (call {k}) the suffix differs from a fresh instance's "
        f"(fresh: call 0 instantiate, then the suffix from call 1)", with_reset,
        "\n".join(diff), {k})


@FUZZ_SETTINGS
@given(data=st.data())
def test_restore_and_replay_bit_identical(model, runner, data):
    """Property 5 (and 1, 2, 6, 7 on both hosts): X after set_state S equals X the first time."""
    lines, segments, tail = data.draw(restore_cases(model), label="sequence")
    fm, ch = runner(model, ("fmpy", lines), ("c", lines))
    assert_survived(lines, fm, ch)
    assert_statuses(lines, fm, ch)
    assert_finite(lines, fm, ch)
    assert_same_on_both_hosts(lines, fm, ch)
    calls = fz.calls_of(lines)
    restores = [k for k, line in enumerate(calls) if line.startswith("set_state")]
    bad = [ch.entries[k] for k in restores if not ch.entries[k].ok]
    assert not bad, report("property 5: fmi2SetFMUstate refused", lines,
                           "\n".join(f"call {e.index}: {e.text}" for e in bad),
                           {e.index for e in bad})
    s0, e0 = segments[0]
    for n, (s, e) in enumerate(segments[1:], 1):
        how = "after set_state S" if n == 1 else f"after serialize S, {tail}, deserialize, set_state"
        diff = differences(ch.entries[s0:e0], ch.entries[s:e], "first X   ", "replayed X",
                           index_a=lambda j: s0 + j, index_b=lambda j, s=s: s + j)
        assert not diff, report(f"property 5: X {how} (calls {s}..{e - 1}) differs from X the "
                                f"first time (calls {s0}..{e0 - 1})", lines, "\n".join(diff),
                                set(range(s, e)))
