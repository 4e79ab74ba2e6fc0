"""FMI 2.0 co-simulation call sequences: the file format, a replayer on fmpy, child-process runs.

    python tests/fuzz_calls.py SEQUENCE_FILE FMU_DIR

replays SEQUENCE_FILE on the unzipped FMU in FMU_DIR through fmpy's FMU2Slave (its ctypes
bindings of the FMU's binaries/linux64/<id>.so, every status seen, none turned into an
exception) and prints the transcript, exactly as

    tests/host/fmi_host --replay SEQUENCE_FILE FMU_DIR MODEL_IDENTIFIER

does for a plain C master. The format of both files is documented at the top of
tests/host/fmi_host.c; in short: one call per line (`instantiate NAME TYPE GUID LOGGER`,
`setup_experiment ...`, `do_step T H NOSETPRIOR`, `set_real N VR VALUE ...`, `get_state SLOT`,
`serialize SLOT BLOB`, `corrupt BLOB OFFSET BYTE`, ...), transcript lines
`<index> <call> <result> [values]` on stdout, "TIME <index> <seconds>" and the log on stderr.

The rest of the module is what tests/test_fuzz.py needs around it: write a sequence, run it in a
child process on either host (in parallel), parse what came back.
"""

from __future__ import annotations

import ctypes
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

STATUS_NAMES = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")
SLOTS = 8  # FMU-state slots and blobs
DRIVER = Path(__file__).resolve()

# Calls that need no instance (every other one is "skipped" while there is none).
NO_INSTANCE = {"instantiate", "corrupt", "get_types_platform", "get_version"}
CALLS = {
    "instantiate", "setup_experiment", "enter_init", "exit_init", "terminate", "reset",
    "cancel_step", "do_step", "set_real", "set_integer", "set_boolean", "set_string",
    "get_real", "get_integer", "get_boolean", "get_string", "get_state", "set_state",
    "free_state", "serialize", "deserialize", "corrupt", "free_instance", "set_debug_logging",
    "get_status", "get_real_status", "get_integer_status", "get_boolean_status",
    "get_string_status", "set_real_input_derivatives", "get_real_output_derivatives",
    "get_directional_derivative", "get_types_platform", "get_version",
}


# -- the text format ----------------------------------------------------------------------------

def real(x: float) -> str:
    """A real as a sequence token: repr (reads back bit-identically in C's strtod)."""
    return repr(float(x))


def fmt_real(x: float) -> str:
    """A real as a transcript value: C's "%.17g", NaN as "nan"."""
    return "nan" if math.isnan(x) else "%.17g" % x


def decode_token(token: str) -> bytes | None:
    if token == "-":
        return None
    if token == '""':
        return b""
    raw, out, i = token.encode(), bytearray(), 0
    while i < len(raw):
        c = raw[i]
        if c == ord("%") and i + 2 < len(raw) and _hex(raw[i + 1:i + 3]):
            out.append(int(raw[i + 1:i + 3], 16))
            i += 3
        else:
            out.append(c)
            i += 1
    return bytes(out)


def _hex(two: bytes) -> bool:
    return len(two) == 2 and all(chr(c) in "0123456789abcdefABCDEF" for c in two)


def encode_token(value: bytes | None) -> str:
    if value is None:
        return "-"
    if value == b"":
        return '""'
    if value == b"-":
        return "%2D"
    return "".join(f"%{c:02X}" if c <= 0x20 or c >= 0x7F or c in b'%"' else chr(c) for c in value)


def parse(line: str) -> tuple[str, list[str]] | None:
    """(call, fields) of a sequence line, None for a comment or empty line."""
    words = line.split()
    if not words or words[0].startswith("#"):
        return None
    return words[0], words[1:]


def calls_of(lines) -> list[str]:
    """The call lines of a sequence (comments and empty lines dropped): index k is call k."""
    return [line for line in lines if parse(line) is not None]


# -- the replayer on fmpy -----------------------------------------------------------------------

class _Fields:
    def __init__(self, fields):
        self.fields, self.k = fields, 0

    def token(self):
        if self.k >= len(self.fields):
            raise ValueError("missing field")
        self.k += 1
        return self.fields[self.k - 1]

    def unsigned(self, top):
        t = self.token()
        if not t.isdigit() or int(t) > top:
            raise ValueError(f"bad unsigned number {t!r}")
        return int(t)

    def integer(self):
        v = int(self.token())
        if not -2**31 <= v < 2**31:
            raise ValueError("bad integer")
        return v

    def real(self):
        return float(self.token())

    def n(self):
        return self.unsigned(100000)

    def vr(self):
        return self.unsigned(2**32 - 1)

    def done(self):
        if self.k != len(self.fields):
            raise ValueError("extra fields")


def replay(seq_path: str, fmu_dir: str) -> int:
    """The fmpy twin of `fmi_host --replay`: same calls, same transcript."""
    from ctypes import byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p

    from fmpy import calloc, free, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions)

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fmu_helpers import Logger

    class StderrLogger(Logger):
        """tests/fmu_helpers.py's logger (no fmpy logger proxy: see there), printing to stderr."""

        def _log(self, env, instance, status, category, message, text):
            message = text if message == b"%s" else message
            name = STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else f"status({status})"
            sys.stderr.write(f"LOG {instance.decode() if instance else '?'} {name} "
                             f"[{category.decode() if category else ''}] "
                             f"{message.decode('utf-8', 'replace') if message else ''}\n")

    fmu_dir = str(Path(fmu_dir).resolve())
    md = read_model_description(fmu_dir)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=fmu_dir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fuzz")
    uri = Path(fmu_dir, "resources").as_uri().encode()
    with_logger = StderrLogger()
    without_logger = fmi2CallbackFunctions()  # logger NULL
    without_logger.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    without_logger.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    def call(name, *args):
        """fmpy's binding of an FMI function; its FMICallException is just the status."""
        try:
            return getattr(slave, name)(*args)
        except FMICallException as e:
            return e.status

    out = sys.stdout
    c = None
    slots = [c_void_p(None) for _ in range(SLOTS)]
    blobs: list[bytes | None] = [None] * SLOTS
    index = 0

    def status_text(s):
        return STATUS_NAMES[s] if 0 <= s < len(STATUS_NAMES) else f"status({s})"

    def valid(s):
        return s in (0, 1)

    def slot_text(k):
        return "ptr" if slots[k].value else "null"

    with open(seq_path) as f:
        lines = f.read().splitlines()
    for line in lines:
        parsed = parse(line)
        if parsed is None:
            continue
        cmd, words = parsed
        a = _Fields(words)
        if cmd not in CALLS:
            raise ValueError(f"{seq_path}: unknown call {cmd!r}")
        if cmd not in NO_INSTANCE and not c:
            out.write(f"{index} {cmd} skipped\n")
            out.flush()
            index += 1
            continue
        values: list[str] = []
        result = None
        t0 = None

        def tic():
            nonlocal t0
            t0 = time.perf_counter()

        def toc():
            sys.stderr.write(f"TIME {index} {time.perf_counter() - t0:.6f}\n")
            sys.stderr.flush()

        if cmd == "instantiate":
            name = decode_token(a.token())
            kind = a.unsigned(1)
            g = a.token()
            guid = md.guid.encode() if g == "GUID" else decode_token(g)
            logged = a.unsigned(1)
            if c:
                result = "skipped"
            else:
                tic()
                c = slave.fmi2Instantiate(name, kind, guid, uri,
                                          byref(with_logger.callbacks if logged else without_logger),
                                          0, 0)
                toc()
                result = "ok-ptr" if c else "NULL"
        elif cmd == "setup_experiment":
            tol_def, tol, start, stop_def, stop = (a.unsigned(1), a.real(), a.real(),
                                                   a.unsigned(1), a.real())
            tic()
            s = call("fmi2SetupExperiment", c, tol_def, tol, start, stop_def, stop)
            toc()
        elif cmd in ("enter_init", "exit_init", "terminate", "reset", "cancel_step"):
            fn = {"enter_init": "fmi2EnterInitializationMode",
                  "exit_init": "fmi2ExitInitializationMode", "terminate": "fmi2Terminate",
                  "reset": "fmi2Reset", "cancel_step": "fmi2CancelStep"}[cmd]
            tic()
            s = call(fn, c)
            toc()
        elif cmd == "do_step":
            t, h, prior = a.real(), a.real(), a.unsigned(1)
            tic()
            s = call("fmi2DoStep", c, t, h, prior)
            toc()
        elif cmd in ("set_real", "set_integer", "set_boolean", "set_string"):
            n = a.n()
            vrs, vals = [], []
            for _ in range(n):
                vrs.append(a.vr())
                if cmd == "set_real":
                    vals.append(a.real())
                elif cmd == "set_integer":
                    vals.append(a.integer())
                elif cmd == "set_boolean":
                    vals.append(a.unsigned(1))
                else:
                    vals.append(decode_token(a.token()))
            ctype = {"set_real": c_double, "set_integer": c_int, "set_boolean": c_int,
                     "set_string": c_char_p}[cmd]
            vr_array = (c_uint * max(n, 1))(*vrs)
            value_array = (ctype * max(n, 1))(*vals)
            fn = {"set_real": "fmi2SetReal", "set_integer": "fmi2SetInteger",
                  "set_boolean": "fmi2SetBoolean", "set_string": "fmi2SetString"}[cmd]
            tic()
            s = call(fn, c, vr_array, n, value_array)
            toc()
        elif cmd in ("get_real", "get_integer", "get_boolean", "get_string"):
            n = a.n()
            vrs = [a.vr() for _ in range(n)]
            ctype = {"get_real": c_double, "get_integer": c_int, "get_boolean": c_int,
                     "get_string": c_char_p}[cmd]
            vr_array = (c_uint * max(n, 1))(*vrs)
            value_array = (ctype * max(n, 1))()
            fn = {"get_real": "fmi2GetReal", "get_integer": "fmi2GetInteger",
                  "get_boolean": "fmi2GetBoolean", "get_string": "fmi2GetString"}[cmd]
            tic()
            s = call(fn, c, vr_array, n, value_array)
            toc()
            if valid(s):
                for v in value_array[:n]:
                    values.append(fmt_real(v) if cmd == "get_real" else
                                  encode_token(v) if cmd == "get_string" else str(v))
        elif cmd in ("get_state", "set_state", "free_state"):
            k = a.unsigned(SLOTS - 1)
            tic()
            if cmd == "get_state":
                s = call("fmi2GetFMUstate", c, byref(slots[k]))
            elif cmd == "set_state":
                s = call("fmi2SetFMUstate", c, slots[k])
            else:
                s = call("fmi2FreeFMUstate", c, byref(slots[k]))
            toc()
            if cmd != "set_state":
                values.append(slot_text(k))
        elif cmd == "serialize":
            k, b = a.unsigned(SLOTS - 1), a.unsigned(SLOTS - 1)
            size = c_size_t(0)
            tic()
            s = call("fmi2SerializedFMUstateSize", c, slots[k], byref(size))
            if valid(s) and size.value <= 1 << 30:
                buffer = ctypes.create_string_buffer(max(size.value, 1))
                s = call("fmi2SerializeFMUstate", c, slots[k], buffer, size.value)
                toc()
                values.append(str(size.value))
                if valid(s):
                    blobs[b] = buffer.raw[:size.value]
            else:
                toc()
                if valid(s):
                    result = "toolarge"
                    values.append(str(size.value))
        elif cmd == "deserialize":
            b, k = a.unsigned(SLOTS - 1), a.unsigned(SLOTS - 1)
            blob = blobs[b]
            data = ctypes.create_string_buffer(blob, max(len(blob), 1)) if blob is not None else None
            tic()
            s = call("fmi2DeSerializeFMUstate", c, data, len(blob) if blob is not None else 0,
                     byref(slots[k]))
            toc()
            values.append(slot_text(k))
        elif cmd == "corrupt":
            b, offset, byte = a.unsigned(SLOTS - 1), a.unsigned(2**64 - 1), a.unsigned(255)
            if blobs[b]:
                blob = bytearray(blobs[b])
                blob[offset % len(blob)] = byte
                blobs[b] = bytes(blob)
                result = "ok"
            else:
                result = "empty"
        elif cmd == "free_instance":
            tic()
            slave.fmi2FreeInstance(c)
            toc()
            c = None
            slots = [c_void_p(None) for _ in range(SLOTS)]
            result = "void"
        elif cmd == "set_debug_logging":
            on, n = a.unsigned(1), a.n()
            cats = (c_char_p * max(n, 1))(*[decode_token(a.token()) for _ in range(n)])
            tic()
            s = call("fmi2SetDebugLogging", c, on, n, cats)
            toc()
        elif cmd.endswith("_status") and cmd.startswith("get_"):
            kind = a.unsigned(3)
            which = cmd[4:-7] or "status"
            ctype, fn = {"status": (c_int, "fmi2GetStatus"), "real": (c_double, "fmi2GetRealStatus"),
                         "integer": (c_int, "fmi2GetIntegerStatus"),
                         "boolean": (c_int, "fmi2GetBooleanStatus"),
                         "string": (c_char_p, "fmi2GetStringStatus")}[which]
            value = ctype()
            tic()
            s = call(fn, c, kind, byref(value))
            toc()
            if valid(s):
                values.append(fmt_real(value.value) if which == "real" else
                              encode_token(value.value) if which == "string" else str(value.value))
        elif cmd in ("set_real_input_derivatives", "get_real_output_derivatives"):
            setting = cmd.startswith("set")
            n = a.n()
            vrs, orders, vals = [], [], []
            for _ in range(n):
                vrs.append(a.vr())
                orders.append(a.integer())
                if setting:
                    vals.append(a.real())
            vr_array = (c_uint * max(n, 1))(*vrs)
            order_array = (c_int * max(n, 1))(*orders)
            value_array = (c_double * max(n, 1))(*vals)
            tic()
            s = call("fmi2SetRealInputDerivatives" if setting else "fmi2GetRealOutputDerivatives",
                     c, vr_array, n, order_array, value_array)
            toc()
            if not setting and valid(s):
                values += [fmt_real(v) for v in value_array[:n]]
        elif cmd == "get_directional_derivative":
            nu = a.n()
            vu = [a.vr() for _ in range(nu)]
            nk = a.n()
            vk = [a.vr() for _ in range(nk)]
            dk = [a.real() for _ in range(nk)]
            du = (c_double * max(nu, 1))()
            tic()
            s = call("fmi2GetDirectionalDerivative", c, (c_uint * max(nu, 1))(*vu), nu,
                     (c_uint * max(nk, 1))(*vk), nk, (c_double * max(nk, 1))(*dk), du)
            toc()
            if valid(s):
                values += [fmt_real(v) for v in du[:nu]]
        elif cmd in ("get_types_platform", "get_version"):
            tic()
            text = slave.fmi2GetTypesPlatform() if cmd == "get_types_platform" else slave.fmi2GetVersion()
            toc()
            result = encode_token(text)
        a.done()
        if result is None:
            result = status_text(s)
        out.write(" ".join([str(index), cmd, result] + values) + "\n")
        out.flush()
        index += 1
    if c:
        slave.fmi2FreeInstance(c)
    out.write("end\n")
    out.flush()
    return 0


# -- runs in child processes --------------------------------------------------------------------

CLEAN_ENV = {k: v for k, v in os.environ.items()
             if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "LD_LIBRARY_PATH")}


@dataclass
class Entry:
    """One transcript line."""

    index: int
    call: str
    result: str
    values: tuple[str, ...]

    @property
    def text(self):
        """The line without its index (what two transcripts compare)."""
        return " ".join((self.call, self.result) + self.values)

    @property
    def ok(self):
        return self.result in ("fmi2OK", "fmi2Warning")

    @property
    def refused(self):
        return self.result == "fmi2Error"


@dataclass
class Run:
    """What one child process gave back."""

    host: str
    calls: list[str]
    entries: list[Entry] = field(default_factory=list)
    ended: bool = False             # printed "end": every call made, the instance freed
    returncode: int | None = None
    timed_out: bool = False
    times: dict[int, float] = field(default_factory=dict)
    stdout: str = ""
    stderr: str = ""
    wall: float = 0.0

    @property
    def died(self):
        """Killed by a signal, a non-zero exit, or no "end": the process did not survive."""
        return self.timed_out or self.returncode != 0 or not self.ended

    def death(self):
        """Why and where the process died, in words (None if it did not)."""
        if not self.died:
            return None
        if self.timed_out:
            how = "was killed after the per-process timeout"
        elif self.returncode is not None and self.returncode < 0:
            try:
                how = f"died by signal {signal.Signals(-self.returncode).name}"
            except ValueError:
                how = f"died by signal {-self.returncode}"
        elif self.returncode != 0:
            how = f"exited with status {self.returncode}"
        else:
            how = "exited without finishing"
        k = len(self.entries)
        if k < len(self.calls):
            where = f"in call {k}: {self.calls[k]}"
        else:
            where = "after the last call (freeing the instance or at exit)"
        return f"{self.host} {how} {where}"

    def tail(self, lines=12):
        return "\n".join(self.stderr.splitlines()[-lines:])


def parse_transcript(text: str) -> tuple[list[Entry], bool]:
    entries, ended = [], False
    for line in text.splitlines():
        if line == "end":
            ended = True
            continue
        words = line.split(" ")
        if len(words) < 3 or not words[0].isdigit():
            continue
        entries.append(Entry(int(words[0]), words[1], words[2], tuple(words[3:])))
    return entries, ended


def parse_times(stderr: str) -> dict[int, float]:
    times = {}
    for line in stderr.splitlines():
        if line.startswith("TIME "):
            _, k, seconds = line.split()
            times[int(k)] = times.get(int(k), 0.0) + float(seconds)
    return times


def command(host: str, seq_file: Path, fmu_dir: Path, model_identifier: str, c_host=None):
    if host == "c":
        return [str(c_host), "--replay", str(seq_file), str(fmu_dir), model_identifier]
    if host == "fmpy":
        return [sys.executable, str(DRIVER), str(seq_file), str(fmu_dir)]
    raise ValueError(host)


def run_all(jobs, fmu_dir, model_identifier, c_host, timeout, workdir=None):
    """Run every (host, lines) job in its own child process, all at once; a Run per job.

    `timeout` is the per-process timeout in seconds (a function of the number of calls)."""
    workdir = Path(workdir or tempfile.gettempdir())
    procs = []
    with tempfile.TemporaryDirectory(dir=workdir, prefix="seq-") as tmp:
        for k, (host, lines) in enumerate(jobs):
            seq_file = Path(tmp) / f"seq{k}.txt"
            seq_file.write_text("\n".join(lines) + "\n")
            out = open(Path(tmp) / f"out{k}.txt", "w+")
            err = open(Path(tmp) / f"err{k}.txt", "w+")
            p = subprocess.Popen(command(host, seq_file, fmu_dir, model_identifier, c_host),
                                 stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                 env=CLEAN_ENV, start_new_session=True)
            procs.append((host, calls_of(lines), p, out, err, time.perf_counter()))
        runs = []
        for host, calls, p, out, err, t0 in procs:
            run = Run(host, calls)
            limit = timeout(len(calls)) if callable(timeout) else timeout
            try:
                p.wait(timeout=max(0.1, limit - (time.perf_counter() - t0)))
            except subprocess.TimeoutExpired:
                run.timed_out = True
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            run.wall = time.perf_counter() - t0
            run.returncode = p.returncode
            for stream in (out, err):
                stream.flush()
                stream.seek(0)
            run.stdout, run.stderr = out.read(), err.read()
            out.close()
            err.close()
            run.entries, run.ended = parse_transcript(run.stdout)
            run.times = parse_times(run.stderr)
            runs.append(run)
    return runs


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print("usage: python tests/fuzz_calls.py SEQUENCE_FILE FMU_DIR", file=sys.stderr)
        sys.exit(1)
    sys.exit(replay(sys.argv[1], sys.argv[2]))
