"""FMI calls the native shim refuses, and what it must never let reach pythonfmu.

pythonfmu 0.7.0 crashes the process (SIGSEGV) on a second Python exception, wraps value
references >= 2^31 to negative list indices, aborts on a NULL instance name and frees any pointer
given to fmi2FreeFMUstate. The shim (fmu_src/suspension_fmu/native/fmi2_calls.c) refuses such
calls itself: fmi2Error, a message naming the function, the value and the rule, and nothing
changed. Every sequence runs in a child Python process, so that a crash is a failed test (a
negative exit code) and not a dead pytest. The FMUs - swing_arm, and a small pythonfmu slave that
can raise or log fmi2Fatal on purpose - are built once, in a child process as well (never build in
a process after pythonfmu FMUs ran in it).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"

OK, ERROR, FATAL = 0, 3, 4
ERROR_CATEGORY = "logStatusError"

BUILD_CHILD = textwrap.dedent('''
    import sys, zipfile
    from pathlib import Path
    root, out = Path(sys.argv[1]), Path(sys.argv[2])
    sys.path.insert(0, str(root / "fmu_src"))
    from fmpy import read_model_description
    from pythonfmu import FmuBuilder
    from suspension_fmu.build import build_fmu
    from suspension_fmu.native import install_shim

    def unzip(fmu, folder):
        with zipfile.ZipFile(fmu) as z:
            z.extractall(folder)
        return folder

    built = build_fmu(root / "models" / "swing_arm.toml", out / "dist", progress=lambda *a: None)
    sa = unzip(built, out / "swing_arm")
    src = out / "toy_src"
    src.mkdir()
    (src / "shim_toy.py").write_text(sys.stdin.read())
    toy = unzip(FmuBuilder.build_FMU(src / "shim_toy.py", dest=out / "toy_raw"), out / "toy")
    md = read_model_description(str(toy))
    install_shim(toy, "ShimToy", guid=md.guid, real_variables=len(md.modelVariables))
    print(sa)
    print(toy)
''')

# u (vr 0), k (vr 1), y (vr 2). Refuses k <= 0 at initialization (logs fmi2Error); do_step
# raises for u > 1 (pythonfmu: fmi2Fatal) and logs fmi2Fatal for u < -1.
TOY_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class ShimToy(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.k, self.y = 0.0, 1.0, 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(
            Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        if self.k <= 0:
            self.log(f"ShimToy: k = {self.k} must be positive", Fmi2Status.error)

    def do_step(self, current_time, step_size):
        if self.u > 1:
            raise ValueError(f"ShimToy: u = {self.u} > 1 raises")
        if self.u < -1:
            self.log(f"ShimToy: u = {self.u} < -1 is fatal", Fmi2Status.fatal)
            return True
        self.y += step_size * self.k * self.u
        return True
'''


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmi_calls")
    proc = subprocess.run([sys.executable, "-c", BUILD_CHILD, str(ROOT), str(out)],
                          input=TOY_SLAVE, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    sa, toy = proc.stdout.strip().splitlines()[-2:]
    return {"swing_arm": Path(sa), "toy": Path(toy)}


@pytest.fixture(scope="module")
def sa(built):
    return built["swing_arm"]


@pytest.fixture(scope="module")
def toy(built):
    return built["toy"]


# Run in every child: an instance wrapper that calls the FMI functions directly (raw status).
PRELUDE = textwrap.dedent('''
    import ctypes, json, sys
    sys.path.insert(0, TESTS)
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmu_helpers import Logger

    FMU_DIR = sys.argv[1]
    MD = read_model_description(FMU_DIR)
    ID = MD.coSimulation.modelIdentifier
    VR = {v.name: v.valueReference for v in MD.modelVariables}
    OUT = [v.valueReference for v in MD.modelVariables if v.causality == "output"]
    N = len(MD.modelVariables)
    H = 1e-3
    result = {}

    def vrs(*refs):
        return (ctypes.c_uint * len(refs))(*refs)

    def reals(*values):
        return (ctypes.c_double * len(values))(*values)

    def bits(values):
        return [float(v).hex() for v in values]

    def road(k):
        return 0.02 if k >= 3 else 0.0

    class Inst:
        def __init__(self, name="inst"):
            self.log = Logger()
            self.s = FMU2Slave(guid=MD.guid, unzipDirectory=FMU_DIR, modelIdentifier=ID,
                               instanceName=name)
            self.s.instantiate(callbacks=self.log.callbacks)
            self.c = self.s.component
            self.f = self.s._functions
            self.k = 0

        def call(self, fn, *args):
            """fmi2<fn>(c, *args): [raw status, [[status, category, text] logged]]."""
            self.log.clear()
            st = self.f["fmi2" + fn](self.c, *args)
            return [st, [[m[1], m[2], m[3]] for m in self.log.messages]]

        def init(self, **start):
            self.s.setupExperiment(startTime=0.0)
            for name, value in start.items():
                self.s.setReal([VR[name]], [value])
            self.s.enterInitializationMode()
            self.s.exitInitializationMode()
            self.k = 0

        def step(self, n=1):
            for _ in range(n):
                if "road.z" in VR:
                    self.s.setReal([VR["road.z"]], [road(self.k)])
                t, t_next = self.k * H, (self.k + 1) * H
                self.s.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
                self.k += 1

        def outputs(self):
            return bits(self.s.getReal(OUT))

        def get(self, vr):
            return float(self.s.getReal([vr])[0]).hex()

        def free(self):
            self.s.freeInstance()

    def lockstep(a, b, n=5):
        """n more steps of both: True if every output row is bit-identical."""
        same = a.outputs() == b.outputs() and a.k == b.k
        for _ in range(n):
            a.step()
            b.step()
            same = same and a.outputs() == b.outputs()
        return same

    def done():
        print("RESULT " + json.dumps(result), flush=True)
''').replace("TESTS", repr(str(TESTS)))


def child(fmu_dir: Path, body: str) -> dict:
    """Run PRELUDE + body in a child Python on fmu_dir; the dict it reports with done()."""
    proc = subprocess.run([sys.executable, "-c", PRELUDE + textwrap.dedent(body), str(fmu_dir)],
                          capture_output=True, text=True, timeout=180)
    # a crash (SIGSEGV -11, SIGABRT -6) is what these tests are about
    assert proc.returncode == 0, (proc.returncode, proc.stdout[-3000:], proc.stderr[-3000:])
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert lines, proc.stdout
    return json.loads(lines[-1][len("RESULT "):])


def assert_refused(call, *words, status=ERROR):
    """call = [status, messages]: refused with one message (fmi2Error, logStatusError) that
    contains every word."""
    st, messages = call
    assert st == status, call
    assert len(messages) == 1, messages
    logged_status, category, text = messages[0]
    assert logged_status == status, messages
    if status == ERROR:
        assert category == ERROR_CATEGORY, messages
    for word in words:
        assert word in text, (word, text)
    return text


def vr_range(n):
    return f"(this FMU has {n} Real variables: 0..{n - 1})"


# -- the file the build writes ------------------------------------------------------------------

def test_fmu_interface_file(sa):
    from fmpy import read_model_description

    md = read_model_description(str(sa))
    lines = (sa / "resources" / "fmu_interface.txt").read_text().splitlines()
    entries = dict(line.split("=", 1) for line in lines if line and not line.startswith("#"))
    assert entries == {"format": "1", "guid": md.guid, "model_identifier": "swing_arm",
                       "real_variables": str(len(md.modelVariables))}
    n = len(md.modelVariables)
    assert sorted(v.valueReference for v in md.modelVariables) == list(range(n))


# -- value references and types that do not exist ---------------------------------------------

def test_get_boolean_of_a_real_twice_then_go_on(sa):
    r = child(sa, '''
        a, ref = Inst("a"), Inst("ref")
        a.init(); ref.init()
        a.step(4); ref.step(4)
        before = a.outputs()
        flag = (ctypes.c_int * 1)(7)
        result["calls"] = [a.call("GetBoolean", vrs(OUT[0]), 1, flag) for _ in range(2)]
        result["untouched"] = flag[0] == 7
        result["more"] = [a.call("GetInteger", vrs(OUT[0]), 1, (ctypes.c_int * 1)()),
                          a.call("GetString", vrs(OUT[0]), 1, (ctypes.c_char_p * 1)())]
        result["unchanged"] = a.outputs() == before
        result["same"] = lockstep(a, ref)
        result["vr"] = OUT[0]
        a.free(); ref.free()
        done()
    ''')
    for call in r["calls"]:
        assert_refused(call, "fmi2GetBoolean", "no Boolean variables", f"value reference {r['vr']}")
    assert_refused(r["more"][0], "fmi2GetInteger", "no Integer variables")
    assert_refused(r["more"][1], "fmi2GetString", "no String variables")
    assert r["untouched"] and r["unchanged"] and r["same"]


def test_get_real_one_past_the_last_twice(sa):
    r = child(sa, '''
        a, ref = Inst("a"), Inst("ref")
        a.init(); ref.init()
        a.step(2); ref.step(2)
        buf = reals(-123.0, -123.0)
        result["calls"] = [a.call("GetReal", vrs(N), 1, buf) for _ in range(2)]
        result["mixed"] = a.call("GetReal", vrs(OUT[0], N), 2, buf)
        result["untouched"] = list(buf) == [-123.0, -123.0]
        result["same"] = lockstep(a, ref)
        result["n"] = N
        a.free(); ref.free()
        done()
    ''')
    n = r["n"]
    for call in r["calls"]:
        text = assert_refused(call, "fmi2GetReal")
        assert text == f"fmi2GetReal: value reference {n} does not exist {vr_range(n)}"
    assert_refused(r["mixed"], "fmi2GetReal", f"value reference {n} (vr[1]) does not exist")
    assert r["untouched"] and r["same"]


def test_value_references_from_2_31_are_refused_not_wrapped(sa):
    """pythonfmu passes vr with Py_BuildValue("i"): 2^32-1 would be -1, Python's last variable."""
    r = child(sa, '''
        a, ref = Inst("a"), Inst("ref")
        a.init(); ref.init()
        a.step(3); ref.step(3)
        last, road_vr = N - 1, VR["road.z"]
        before = [a.get(last), a.get(road_vr)]
        result["set"] = [a.call("SetReal", vrs(vr), 1, reals(0.01)) for vr in (2**32 - 1, 2**31)]
        buf = reals(-5.0)
        result["get"] = [a.call("GetReal", vrs(vr), 1, buf) for vr in (2**32 - 1, 2**31)]
        # all or nothing: the valid road.z in front of a bad vr is not applied either
        result["mixed"] = a.call("SetReal", vrs(road_vr, 2**31), 2, reals(0.015, 0.0))
        result["unchanged"] = [a.get(last), a.get(road_vr)] == before and buf[0] == -5.0
        result["same"] = lockstep(a, ref)
        result["n"] = N
        a.free(); ref.free()
        done()
    ''')
    n = r["n"]
    for call, vr in zip(r["set"], (2**32 - 1, 2**31)):
        text = assert_refused(call)
        assert text == f"fmi2SetReal: value reference {vr} does not exist {vr_range(n)}"
    for call, vr in zip(r["get"], (2**32 - 1, 2**31)):
        assert_refused(call, "fmi2GetReal", f"value reference {vr} does not exist", vr_range(n))
    assert_refused(r["mixed"], "fmi2SetReal", f"value reference {2**31} (vr[1])")
    assert r["unchanged"] and r["same"]


def test_set_integer_twice_and_empty_calls(sa):
    r = child(sa, '''
        a, ref = Inst("a"), Inst("ref")
        a.init(); ref.init()
        a.step(2); ref.step(2)
        result["calls"] = [a.call("SetInteger", vrs(0), 1, (ctypes.c_int * 1)(1)) for _ in range(2)]
        result["others"] = [a.call("SetBoolean", vrs(3), 1, (ctypes.c_int * 1)(1)),
                            a.call("SetString", vrs(4), 1, (ctypes.c_char_p * 1)(b"x"))]
        # nvr = 0: nothing to do, fmi2OK (fmpy's simulate_fmu makes such calls)
        result["empty"] = [a.call(fn, None, 0, None)[0] for fn in (
            "GetInteger", "GetBoolean", "GetString", "SetInteger", "SetBoolean", "SetString",
            "GetReal", "SetReal")]
        result["null"] = a.call("GetReal", None, 2, reals(0.0, 0.0))
        result["same"] = lockstep(a, ref)
        a.free(); ref.free()
        done()
    ''')
    for call in r["calls"]:
        text = assert_refused(call)
        assert text == "fmi2SetInteger: this FMU has no Integer variables (value reference 0)"
    assert_refused(r["others"][0], "fmi2SetBoolean", "no Boolean variables (value reference 3)")
    assert_refused(r["others"][1], "fmi2SetString", "no String variables (value reference 4)")
    assert r["empty"] == [OK] * 8
    assert_refused(r["null"], "fmi2GetReal: vr is NULL with nvr = 2")
    assert r["same"]


# -- fmi2Instantiate -----------------------------------------------------------------------------

INSTANTIATE = '''
    import pathlib
    log = Logger()
    probe = FMU2Slave(guid=MD.guid, unzipDirectory=FMU_DIR, modelIdentifier=ID)
    uri = pathlib.Path(FMU_DIR, "resources").as_uri().encode()

    def instantiate(name, kind=1, guid=MD.guid.encode(), functions=True):
        log.clear()
        c = probe._functions["fmi2Instantiate"](
            name, kind, guid, uri, ctypes.byref(log.callbacks) if functions else None, 0, 0)
        if c:
            probe._functions["fmi2FreeInstance"](c)
        return [c is not None, [[m[1], m[2], m[3]] for m in log.messages]]
'''


def test_instantiate_arguments(sa):
    r = child(sa, INSTANTIATE + '''
    result["null_name"] = [instantiate(None) for _ in range(2)]
    result["empty_name"] = instantiate(b"")
    result["wrong_guid"] = instantiate(b"i", guid=b"{00000000-0000-0000-0000-000000000000}")
    result["null_guid"] = instantiate(b"i", guid=None)
    result["model_exchange"] = instantiate(b"i", kind=0)
    result["no_callbacks"] = instantiate(b"i", functions=False)
    result["ok"] = instantiate(b"fine")
    result["guid"] = MD.guid
    done()
    ''')
    for created, messages in r["null_name"]:
        assert not created
        assert [m[2] for m in messages] == [
            "fmi2Instantiate: instanceName is NULL (FMI 2.0 requires a non-empty name)"]
        assert messages[0][:2] == [ERROR, ERROR_CATEGORY]
    assert r["empty_name"][0] is False and "instanceName is empty" in r["empty_name"][1][0][2]
    created, messages = r["wrong_guid"]
    assert not created and len(messages) == 1
    assert messages[0][2].startswith(
        "fmi2Instantiate: fmuGUID {00000000-0000-0000-0000-000000000000} does not match this "
        f"FMU's GUID {r['guid']}")
    assert r["null_guid"][0] is False
    assert r["null_guid"][1][0][2] == \
        f"fmi2Instantiate: fmuGUID is NULL (this FMU's GUID is {r['guid']})"
    created, messages = r["model_exchange"]
    assert not created and "fmuType fmi2ModelExchange (0) refused" in messages[0][2]
    assert "co-simulation only" in messages[0][2]
    assert r["no_callbacks"] == [False, []]
    assert r["ok"][0] is True


def test_instantiate_without_fmu_interface_file(sa, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(sa, broken)
    (broken / "resources" / "fmu_interface.txt").unlink()
    r = child(broken, INSTANTIATE + '''
    result["missing"] = instantiate(b"i")
    done()
    ''')
    created, messages = r["missing"]
    assert not created
    assert "fmi2Instantiate: cannot read" in messages[0][2]
    assert "fmu_interface.txt" in messages[0][2] and "rebuild" in messages[0][2]


# -- the state table -----------------------------------------------------------------------------

def test_after_terminate_steps_and_sets_are_refused_gets_allowed(sa):
    r = child(sa, '''
        a, ref = Inst("a"), Inst("ref")
        a.init(); ref.init()
        a.step(5); ref.step(5)
        before = a.outputs()
        result["terminate"] = a.call("Terminate")[0]
        result["step"] = a.call("DoStep", a.k * H, H, 1)
        result["set"] = a.call("SetReal", vrs(VR["road.z"]), 1, reals(0.01))
        result["terminate_again"] = a.call("Terminate")
        buf = (ctypes.c_double * len(OUT))()
        result["get"] = a.call("GetReal", vrs(*OUT), len(OUT), buf)[0]
        result["unchanged"] = bits(buf) == before
        state = ctypes.c_void_p()
        result["get_state"] = a.call("GetFMUstate", ctypes.byref(state))[0]
        result["free_state"] = a.call("FreeFMUstate", ctypes.byref(state))[0]
        result["reset"] = a.call("Reset")[0]
        a.init(); ref.free(); ref = Inst("fresh"); ref.init()
        result["same_after_reset"] = lockstep(a, ref, 8)
        a.free(); ref.free()
        done()
    ''')
    assert r["terminate"] == OK
    text = assert_refused(r["step"])
    assert text == "fmi2DoStep refused: not allowed in state Terminated (allowed in: StepComplete)"
    assert_refused(r["set"], "fmi2SetReal refused: not allowed in state Terminated",
                   "(allowed in: Instantiated, InitializationMode, StepComplete)")
    assert_refused(r["terminate_again"], "fmi2Terminate refused: not allowed in state Terminated")
    assert r["get"] == OK and r["unchanged"]
    assert r["get_state"] == r["free_state"] == r["reset"] == OK
    assert r["same_after_reset"]


def test_second_exit_initialization_is_refused(sa):
    r = child(sa, '''
        a, ref = Inst("a"), Inst("ref")
        a.init(); ref.init()
        a.step(6); ref.step(6)
        before = a.outputs()
        result["exit"] = [a.call("ExitInitializationMode") for _ in range(2)]
        result["unchanged"] = a.outputs() == before
        t = ctypes.c_double()
        a.call("GetRealStatus", 2, ctypes.byref(t))  # fmi2LastSuccessfulTime
        result["time"] = [t.value, a.k * H]
        result["same"] = lockstep(a, ref)  # the step from the same time is accepted
        a.free(); ref.free()
        done()
    ''')
    for call in r["exit"]:
        text = assert_refused(call)
        assert text == ("fmi2ExitInitializationMode refused: not allowed in state StepComplete "
                        "(allowed in: InitializationMode)")
    assert r["unchanged"] and r["same"]
    assert r["time"][0] == pytest.approx(r["time"][1], abs=1e-15)


def test_phase_calls_in_the_wrong_state(sa):
    r = child(sa, '''
        a, ref = Inst("a"), Inst("ref")
        calls = {}
        calls["exit_instantiated"] = a.call("ExitInitializationMode")
        calls["terminate_instantiated"] = a.call("Terminate")
        calls["step_instantiated"] = a.call("DoStep", 0.0, H, 1)
        calls["get_instantiated"] = a.call("GetReal", vrs(OUT[0]), 1, reals(0.0))
        a.s.setupExperiment(startTime=0.0)
        a.s.enterInitializationMode()
        calls["setup_initialization"] = a.call("SetupExperiment", 0, 0.0, 0.0, 0, 0.0)
        calls["enter_initialization"] = a.call("EnterInitializationMode")
        calls["step_initialization"] = a.call("DoStep", 0.0, H, 1)
        a.s.exitInitializationMode()
        calls["setup_stepping"] = a.call("SetupExperiment", 0, 0.0, 0.0, 0, 0.0)
        calls["enter_stepping"] = a.call("EnterInitializationMode")
        ref.init()
        result["calls"] = calls
        result["same"] = lockstep(a, ref, 8)
        a.free(); ref.free()
        done()
    ''')
    c = r["calls"]
    expected = {
        "exit_instantiated": ("fmi2ExitInitializationMode", "Instantiated", "InitializationMode"),
        "terminate_instantiated": ("fmi2Terminate", "Instantiated", "StepComplete"),
        "step_instantiated": ("fmi2DoStep", "Instantiated", "StepComplete"),
        "get_instantiated": ("fmi2GetReal", "Instantiated",
                             "InitializationMode, StepComplete, Terminated"),
        "setup_initialization": ("fmi2SetupExperiment", "InitializationMode", "Instantiated"),
        "enter_initialization": ("fmi2EnterInitializationMode", "InitializationMode",
                                 "Instantiated"),
        "step_initialization": ("fmi2DoStep", "InitializationMode", "StepComplete"),
        "setup_stepping": ("fmi2SetupExperiment", "StepComplete", "Instantiated"),
        "enter_stepping": ("fmi2EnterInitializationMode", "StepComplete", "Instantiated"),
    }
    for key, (fn, state, allowed) in expected.items():
        text = assert_refused(c[key])
        assert text == f"{fn} refused: not allowed in state {state} (allowed in: {allowed})", key
    assert r["same"]


def test_unsupported_capabilities_are_answered_by_the_shim(sa):
    r = child(sa, '''
        a = Inst("a")
        a.init()
        order = (ctypes.c_int * 1)(1)
        result["calls"] = {
            "dd": a.call("GetDirectionalDerivative", vrs(OUT[0]), 1, vrs(0), 1, reals(1.0),
                         reals(0.0)),
            "input_der": a.call("SetRealInputDerivatives", vrs(0), 1, order, reals(1.0)),
            "output_der": a.call("GetRealOutputDerivatives", vrs(OUT[0]), 1, order, reals(0.0)),
            "cancel": a.call("CancelStep"),
            "status_null": a.call("GetBooleanStatus", 3, None),
        }
        flag = ctypes.c_int(7)
        result["terminated_status"] = a.call("GetBooleanStatus", 3, ctypes.byref(flag))[0]
        a.step(2)
        result["stepped"] = a.k
        a.free()
        done()
    ''')
    c = r["calls"]
    assert_refused(c["dd"], "fmi2GetDirectionalDerivative: not supported",
                   "providesDirectionalDerivative")
    assert_refused(c["input_der"], "fmi2SetRealInputDerivatives: not supported",
                   "canInterpolateInputs")
    assert_refused(c["output_der"], "fmi2GetRealOutputDerivatives: not supported",
                   "maxOutputDerivativeOrder")
    assert_refused(c["cancel"], "fmi2CancelStep refused: not allowed in state StepComplete",
                   "StepInProgress")
    assert_refused(c["status_null"], "fmi2GetBooleanStatus: value is NULL")
    assert r["terminated_status"] == OK and r["stepped"] == 2


# -- FMU states ----------------------------------------------------------------------------------

def test_free_fmu_state_nulls_the_pointer_and_a_second_free_is_a_no_op(sa):
    r = child(sa, '''
        a, ref = Inst("a"), Inst("ref")
        a.init(); ref.init()
        a.step(3); ref.step(3)
        state = ctypes.c_void_p()
        result["get"] = a.call("GetFMUstate", ctypes.byref(state))[0]
        stale = state.value
        result["free"] = [a.call("FreeFMUstate", ctypes.byref(state))[0] for _ in range(2)]
        result["nulled"] = state.value is None
        result["null_arg"] = a.call("FreeFMUstate", None)[0]
        result["stale_set"] = a.call("SetFMUstate", ctypes.c_void_p(stale))
        result["garbage_free"] = a.call("FreeFMUstate", ctypes.byref(ctypes.c_void_p(0x1234)))
        result["garbage_get"] = a.call("GetFMUstate", ctypes.byref(ctypes.c_void_p(0x1234)))
        result["same"] = lockstep(a, ref)
        a.free(); ref.free()
        done()
    ''')
    assert r["get"] == OK and r["free"] == [OK, OK] and r["nulled"] and r["null_arg"] == OK
    assert_refused(r["stale_set"], "fmi2SetFMUstate: FMUstate",
                   "is not an FMU state of this instance")
    assert_refused(r["garbage_free"], "fmi2FreeFMUstate: FMUstate 0x1234 is not an FMU state of "
                   "this instance")
    assert_refused(r["garbage_get"], "fmi2GetFMUstate: FMUstate 0x1234 is not an FMU state")
    assert r["same"]


def test_state_saved_while_stepping_restores_step_complete_on_a_reset_instance(sa):
    r = child(sa, '''
        a = Inst("a")
        a.init()
        a.step(20)
        k = a.k
        state = ctypes.c_void_p()
        a.call("GetFMUstate", ctypes.byref(state))
        a.step(10)
        first = a.outputs()
        result["reset"] = a.call("Reset")[0]
        result["step_after_reset"] = a.call("DoStep", k * H, H, 1)
        result["set"] = a.call("SetFMUstate", state)[0]
        a.k = k
        a.step(10)  # no initialization: the state put the instance back in StepComplete
        result["replay"] = a.outputs() == first
        # and the other way: a state taken before initialization brings Instantiated back
        b = Inst("b")
        early = ctypes.c_void_p()
        b.call("GetFMUstate", ctypes.byref(early))
        b.init()
        b.step(2)
        result["set_early"] = b.call("SetFMUstate", early)[0]
        result["step_early"] = b.call("DoStep", b.k * H, H, 1)
        b.init()
        b.step(2)
        result["b_steps"] = b.k
        a.call("FreeFMUstate", ctypes.byref(state)); b.call("FreeFMUstate", ctypes.byref(early))
        a.free(); b.free()
        done()
    ''')
    assert r["reset"] == OK
    assert_refused(r["step_after_reset"], "fmi2DoStep refused: not allowed in state Instantiated")
    assert r["set"] == OK and r["replay"]
    assert r["set_early"] == OK
    assert_refused(r["step_early"], "fmi2DoStep refused: not allowed in state Instantiated")
    assert r["b_steps"] == 2


def test_get_fmu_state_into_an_existing_state_replaces_it(sa):
    r = child(sa, '''
        a = Inst("a")
        a.init()
        a.step(5)
        state = ctypes.c_void_p()
        a.call("GetFMUstate", ctypes.byref(state))
        first = state.value
        a.step(5)
        at10 = a.outputs()
        result["again"] = a.call("GetFMUstate", ctypes.byref(state))[0]
        result["same_pointer"] = state.value == first
        a.step(5)
        a.call("SetFMUstate", state)
        result["at10"] = a.outputs() == at10
        a.call("FreeFMUstate", ctypes.byref(state))
        a.free()
        done()
    ''')
    assert r["again"] == OK and r["same_pointer"] and r["at10"]


def test_state_of_instance_a_is_refused_on_instance_b(sa):
    r = child(sa, '''
        a, b, ref = Inst("a"), Inst("b"), Inst("ref")
        for x in (a, b, ref):
            x.init()
            x.step(4)
        sa_ = ctypes.c_void_p()
        a.call("GetFMUstate", ctypes.byref(sa_))
        kept, at4 = sa_.value, a.outputs()
        result["set"] = b.call("SetFMUstate", sa_)
        result["get_into"] = b.call("GetFMUstate", ctypes.byref(sa_))
        result["free"] = b.call("FreeFMUstate", ctypes.byref(sa_))
        size = ctypes.c_size_t()
        result["size"] = b.call("SerializedFMUstateSize", sa_, ctypes.byref(size))
        result["kept"] = sa_.value == kept
        result["b_same"] = lockstep(b, ref)
        a.step(3)
        result["a_set"] = a.call("SetFMUstate", sa_)[0]  # still A's, still valid
        result["a_back"] = a.outputs() == at4
        a.call("FreeFMUstate", ctypes.byref(sa_))
        for x in (a, b, ref):
            x.free()
        done()
    ''')
    assert_refused(r["set"], "fmi2SetFMUstate", "is not an FMU state of this instance",
                   "instance 'b'")
    assert_refused(r["get_into"], "fmi2GetFMUstate", "is not an FMU state of this instance")
    assert_refused(r["free"], "fmi2FreeFMUstate", "is not an FMU state of this instance")
    assert_refused(r["size"], "fmi2SerializedFMUstateSize", "is not an FMU state")
    assert r["kept"] and r["b_same"] and r["a_set"] == OK and r["a_back"]


# -- serialized states ---------------------------------------------------------------------------

SERIALIZE = '''
    def serialize(inst, state):
        size = ctypes.c_size_t()
        assert inst.call("SerializedFMUstateSize", state, ctypes.byref(size))[0] == 0
        buf = ctypes.create_string_buffer(size.value)
        assert inst.call("SerializeFMUstate", state, buf, size)[0] == 0
        return buf.raw

    def deserialize(inst, blob, state=None):
        state = state if state is not None else ctypes.c_void_p()
        buf = ctypes.create_string_buffer(blob, len(blob))
        return inst.call("DeSerializeFMUstate", buf, len(blob), ctypes.byref(state)), state
'''


def test_deserializing_bytes_without_header_twice(sa):
    r = child(sa, SERIALIZE + '''
    a, ref = Inst("a"), Inst("ref")
    a.init(); ref.init()
    a.step(3); ref.step(3)
    calls = []
    for blob in (b"not json at all", b"\\x00\\x01binary"):
        call, state = deserialize(a, blob)
        calls.append(call + [state.value])
    result["calls"] = calls
    result["same"] = lockstep(a, ref)
    a.free(); ref.free()
    done()
    ''')
    first, second = r["calls"]
    assert first[2] is None and second[2] is None  # *FMUstate untouched
    assert_refused(first[:2], "fmi2DeSerializeFMUstate: the 15 bytes are not a serialized state "
                   "of this FMU", "'suspension-fmu-state 1 <GUID> <mode>'",
                   "(they start with 'not json at all')")
    assert_refused(second[:2], "fmi2DeSerializeFMUstate", "\\x00\\x01binary")
    assert r["same"]


def test_serialized_header_is_checked(sa):
    r = child(sa, SERIALIZE + '''
    a, ref = Inst("a"), Inst("ref")
    a.init(); ref.init()
    a.step(3); ref.step(3)
    state = ctypes.c_void_p()
    a.call("GetFMUstate", ctypes.byref(state))
    blob = serialize(a, state)
    a_before = a.outputs()
    head, payload = blob.split(b"\\n", 1)
    result["head"] = head.decode()
    other = b"{11111111-2222-3333-4444-555555555555}"
    calls = {}
    calls["guid"] = deserialize(a, head.replace(MD.guid.encode(), other) + b"\\n" + payload)[0]
    calls["version"] = deserialize(a, head.replace(b"state 1 ", b"state 2 ") + b"\\n" + payload)[0]
    calls["mode"] = deserialize(a, head.replace(b"StepComplete", b"Running") + b"\\n" + payload)[0]
    calls["fatal"] = deserialize(a, head.replace(b"StepComplete", b"Fatal") + b"\\n" + payload)[0]
    calls["fields"] = deserialize(a, b"suspension-fmu-state 1 StepComplete\\n" + payload)[0]
    calls["no_end"] = deserialize(a, head)[0]
    size = ctypes.c_size_t()
    a.call("SerializedFMUstateSize", state, ctypes.byref(size))
    small = ctypes.create_string_buffer(size.value)
    calls["small"] = a.call("SerializeFMUstate", state, small, size.value - 1)
    calls["null_buffer"] = a.call("SerializeFMUstate", state, None, size.value)
    result["calls"] = calls
    result["size"] = size.value
    result["len"] = len(blob)
    # the genuine bytes, into a fresh instance, put it in StepComplete at the saved point
    b = Inst("b")
    call, restored = deserialize(b, blob)
    result["ok"] = call[0]
    result["set"] = b.call("SetFMUstate", restored)[0]
    b.k = a.k
    result["same"] = a.outputs() == a_before and lockstep(b, ref)
    a.call("FreeFMUstate", ctypes.byref(state)); b.call("FreeFMUstate", ctypes.byref(restored))
    a.free(); b.free(); ref.free()
    done()
    ''')
    from fmpy import read_model_description

    guid = read_model_description(str(sa)).guid
    assert r["head"] == f"suspension-fmu-state 1 {guid} StepComplete"
    c = r["calls"]
    assert_refused(c["guid"], "fmi2DeSerializeFMUstate: the state was saved by an FMU with GUID "
                   "{11111111-2222-3333-4444-555555555555}, not by this FMU", f"(GUID {guid})")
    assert_refused(c["version"], "state format version '2' is not supported (this FMU reads "
                   "version 1)")
    assert_refused(c["mode"], "unknown mode 'Running'", "Instantiated, InitializationMode, "
                   "StepComplete or Terminated")
    assert_refused(c["fatal"], "unknown mode 'Fatal'")
    assert_refused(c["fields"], "is malformed")
    assert_refused(c["no_end"], "has no end")
    assert_refused(c["small"], f"fmi2SerializeFMUstate: size {r['size'] - 1} is smaller than the "
                   f"serialized state ({r['size']} bytes")
    assert_refused(c["null_buffer"], "fmi2SerializeFMUstate: serializedState is NULL")
    assert r["size"] == r["len"]
    assert r["ok"] == OK and r["set"] == OK and r["same"]


def slave_refuses_bad_states(fmu_dir: Path) -> bool:
    """Whether the FMU's slave has the protocol: _fmu_state_from_bytes returns {"error": ...}."""
    slaves = list((fmu_dir / "resources").glob("suspension_fmu_*/slave.py"))
    return bool(slaves) and '{"error"' in slaves[0].read_text()


def test_deserializing_a_valid_header_with_a_non_json_payload_twice(sa):
    """NEEDS THE SLAVE SIDE: its _fmu_state_from_bytes must return {"error": text} instead of
    raising (before it did, the first call made the instance Fatal: contained, no crash)."""
    r = child(sa, SERIALIZE + '''
    a, ref = Inst("a"), Inst("ref")
    a.init(); ref.init()
    a.step(3); ref.step(3)
    head = ("suspension-fmu-state 1 %s StepComplete\\n" % MD.guid).encode()
    calls = []
    for payload in (b"not json", b"{\\"values\\": 1}"):
        call, state = deserialize(a, head + payload)
        calls.append(call + [state.value])
    # into an existing state: its content stays on failure
    good = ctypes.c_void_p()
    a.call("GetFMUstate", ctypes.byref(good))
    kept = good.value
    result["into"] = deserialize(a, head + b"[1, 2", good)[0][0]
    result["kept"] = good.value == kept and a.call("SetFMUstate", good)[0] == 0
    result["calls"] = calls
    result["same"] = lockstep(a, ref)
    a.free(); ref.free()
    done()
    ''')
    first, second = r["calls"]
    if not slave_refuses_bad_states(sa):
        assert first[0] == FATAL  # the shim contained pythonfmu's exception (exit code 0)
        pytest.xfail("the slave's _fmu_state_from_bytes still raises (slave rewrite pending)")
    assert first[2] is None and second[2] is None
    assert_refused(first[:2], "fmi2DeSerializeFMUstate: ", "JSON")
    assert assert_refused(second[:2]).startswith("fmi2DeSerializeFMUstate: ")
    assert r["into"] == ERROR and r["kept"] and r["same"]


# -- refused calls change nothing ----------------------------------------------------------------

def test_every_refused_call_leaves_the_instance_as_it_was(sa):
    """One refused call before each step, all kinds in turn: outputs bit-identical to a twin."""
    r = child(sa, SERIALIZE + '''
    a, ref = Inst("a"), Inst("ref")
    a.init(); ref.init()
    other = Inst("other")
    foreign = ctypes.c_void_p()
    other.call("GetFMUstate", ctypes.byref(foreign))
    i = ctypes.c_int
    refused = [
        lambda: a.call("GetBoolean", vrs(0), 1, (i * 1)()),
        lambda: a.call("GetInteger", vrs(1), 1, (i * 1)()),
        lambda: a.call("GetString", vrs(2), 1, (ctypes.c_char_p * 1)()),
        lambda: a.call("SetBoolean", vrs(0), 1, (i * 1)(1)),
        lambda: a.call("SetInteger", vrs(0), 1, (i * 1)(1)),
        lambda: a.call("SetString", vrs(0), 1, (ctypes.c_char_p * 1)(b"x")),
        lambda: a.call("GetReal", vrs(N), 1, reals(0.0)),
        lambda: a.call("SetReal", vrs(2**32 - 1), 1, reals(0.05)),
        lambda: a.call("SetReal", vrs(VR["road.z"], 2**31), 2, reals(0.05, 0.0)),
        lambda: a.call("SetReal", None, 1, reals(0.05)),
        lambda: a.call("ExitInitializationMode"),
        lambda: a.call("EnterInitializationMode"),
        lambda: a.call("SetupExperiment", 0, 0.0, 0.0, 0, 0.0),
        lambda: a.call("CancelStep"),
        lambda: a.call("GetDirectionalDerivative", vrs(OUT[0]), 1, vrs(0), 1, reals(1.0),
                       reals(0.0)),
        lambda: a.call("SetFMUstate", foreign),
        lambda: a.call("GetFMUstate", ctypes.byref(ctypes.c_void_p(foreign.value))),
        lambda: a.call("FreeFMUstate", ctypes.byref(ctypes.c_void_p(0xdead))),
        lambda: a.call("GetFMUstate", None),
        lambda: deserialize(a, b"garbage")[0],
        lambda: deserialize(a, b"suspension-fmu-state 1 {x} StepComplete\\n{}")[0],
        lambda: a.call("SetDebugLogging", 1, 2, None),
    ]
    statuses, same = [], True
    for k in range(2 * len(refused)):
        statuses.append(refused[k % len(refused)]()[0])
        same = same and lockstep(a, ref, 1)
    result["statuses"] = statuses
    result["same"] = same
    result["steps"] = a.k
    other.call("FreeFMUstate", ctypes.byref(foreign))
    for x in (a, ref, other):
        x.free()
    done()
    ''')
    assert set(r["statuses"]) == {ERROR}, r["statuses"]
    assert r["same"] and r["steps"] == len(r["statuses"])


# -- fmi2Fatal: contained, never a crash ---------------------------------------------------------

def test_python_exception_makes_the_instance_fatal_not_the_process(toy):
    r = child(toy, '''
        a, b = Inst("a"), Inst("b")
        for x in (a, b):
            x.init()
            x.step(2)
        state = ctypes.c_void_p()
        a.call("GetFMUstate", ctypes.byref(state))
        a.s.setReal([VR["u"]], [2.0])
        result["raise"] = a.call("DoStep", a.k * H, H, 1)
        result["again"] = a.call("DoStep", a.k * H, H, 1)
        result["get"] = a.call("GetReal", vrs(VR["y"]), 1, reals(0.0))
        result["reset"] = a.call("Reset")[0]
        result["free_state"] = a.call("FreeFMUstate", ctypes.byref(state))[0]
        result["logging"] = a.call("SetDebugLogging", 0, 0, None)[0]
        a.free()  # pythonfmu's instance is leaked on purpose: freeing it would crash
        b.s.setReal([VR["u"]], [0.5])
        b.step(3)  # another instance of the same FMU goes on
        result["b"] = b.s.getReal([VR["y"]])[0]
        b.free()
        done()
    ''')
    st, messages = r["raise"]
    assert st == FATAL
    texts = [m[2] for m in messages]
    assert any("ShimToy: u = 2.0 > 1 raises" in t for t in texts), texts
    assert texts[-1].startswith("fmi2DoStep: the instance is unusable from now on")
    text = assert_refused(r["again"], "fmi2DoStep: this instance is unusable since fmi2DoStep "
                          "ended in fmi2Fatal", "only fmi2FreeInstance is allowed", status=FATAL)
    assert "u = 2.0 > 1 raises" in text
    assert_refused(r["get"], "fmi2GetReal: this instance is unusable", status=FATAL)
    assert r["reset"] == r["free_state"] == r["logging"] == FATAL
    assert r["b"] == pytest.approx(3 * 1e-3 * 0.5)


def test_fatal_log_of_the_slave_makes_the_instance_fatal(toy):
    r = child(toy, '''
        a = Inst("a")
        a.init()
        a.s.setReal([VR["u"]], [-2.0])
        result["fatal"] = a.call("DoStep", 0.0, H, 1)
        result["after"] = a.call("SetReal", vrs(VR["u"]), 1, reals(0.0))
        a.free()
        done()
    ''')
    st, messages = r["fatal"]
    assert st == FATAL and "ShimToy: u = -2.0 < -1 is fatal" in messages[0][2]
    assert_refused(r["after"], "fmi2SetReal: this instance is unusable since fmi2DoStep ended in "
                   "fmi2Fatal (ShimToy: u = -2.0 < -1 is fatal)", status=FATAL)


def test_failed_exit_initialization_stays_in_initialization_mode(toy):
    r = child(toy, '''
        a = Inst("a")
        a.s.setupExperiment(startTime=0.0)
        a.s.setReal([VR["k"]], [-1.0])
        a.s.enterInitializationMode()
        result["exit"] = a.call("ExitInitializationMode")
        result["step"] = a.call("DoStep", 0.0, H, 1)
        result["fix"] = a.call("SetReal", vrs(VR["k"]), 1, reals(2.0))[0]
        result["retry"] = a.call("ExitInitializationMode")[0]
        a.s.setReal([VR["u"]], [0.5])
        result["steps"] = [a.call("DoStep", k * H, H, 1)[0] for k in range(2)]
        a.free()
        done()
    ''')
    st, messages = r["exit"]
    assert st == ERROR and messages[0][2] == "ShimToy: k = -1.0 must be positive"
    assert_refused(r["step"], "fmi2DoStep refused: not allowed in state InitializationMode")
    assert r["fix"] == r["retry"] == OK and r["steps"] == [OK, OK]
