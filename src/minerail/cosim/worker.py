"""The worker process that runs an FMU, so that a crash, a hang or a corrupt heap in the FMU
never reaches the trainer.

Started by :class:`minerail.cosim.fmu.FMUBackend` as ``python -m minerail.cosim.worker SHM WAKE
CMD REPLY`` with four inherited file descriptors: a 4 KiB shared-memory page and three pipes.
Commands (load, reset, quit) carry JSON over the command pipe; a control step is the fast path:
the parent writes the inputs into the page and bumps ``REQ``; the worker steps the FMU
``n_comm`` times, writes the outputs and a status, and sets ``REP``. Each side busy-waits a
short while (``spin_us``) and then sleeps on its pipe (wake, reply), so a cheap FMU costs about a
microsecond of messaging per step and an idle worker costs no CPU. The parent also sees the
worker die as end-of-file on the reply pipe. Nothing is pickled: JSON and packed doubles only.
"""

from __future__ import annotations

import ctypes
import json
import math
import mmap
import os
import select
import struct
import sys
import threading
import time
import traceback
from array import array
from typing import Any

PAGE = 4096
# int64 slots of ``slots(page)`` (indices, not byte offsets)
REQ, REP, CODE, STATUS, WORKER_SLEEPING, PARENT_SLEEPING, SPIN_NS = range(7)
INPUTS = 8  # double slots of ``reals(page)``: torque, brake
OUTPUTS = 16  # double slots: position, speed, others...
MAX_OUTPUTS = 100
ERROR = 1024  # byte offset: int32 length + utf-8 text
ERROR_MAX = PAGE - ERROR - 4


_FENCE = threading.Lock()


def fence() -> None:
    """A full memory barrier (a lock's atomic read-modify-write). Between "I am going to
    sleep" and "is there work?" it keeps the other process from missing the flag (a store
    followed by a load may otherwise be reordered), so no wake-up is lost."""
    _FENCE.acquire()
    _FENCE.release()


def slots(page) -> memoryview[int]:
    """The page as int64s. Item assignment through a memoryview is one 8-byte store, so the
    other process never sees a half-written request number (``struct.pack_into`` zero-fills
    its target first, which made a reader see a transient 0)."""
    return memoryview(page).cast("q")


def reals(page) -> memoryview[float]:
    return memoryview(page).cast("d")

CODE_STEP, CODE_COMMAND, CODE_QUIT = 1, 2, 3
ST_OK, ST_FMI_ERROR, ST_NONFINITE, ST_EXCEPTION = 0, 1, 2, 3
STATUS_NAMES = {ST_OK: "ok", ST_FMI_ERROR: "fmi_error", ST_NONFINITE: "nonfinite",
                ST_EXCEPTION: "exception"}



def set_error(page, text: str) -> None:
    data = text.encode("utf-8", "replace")[:ERROR_MAX]
    struct.pack_into("i", page, ERROR, len(data))
    page[ERROR + 4:ERROR + 4 + len(data)] = data


def get_error(page) -> str:
    (n,) = struct.unpack_from("i", page, ERROR)
    n = max(0, min(n, ERROR_MAX))
    return bytes(page[ERROR + 4:ERROR + 4 + n]).decode("utf-8", "replace")


def read_message(fd: int) -> dict | None:
    """One length-prefixed JSON message from ``fd`` (None at end of file)."""
    head = _read_exact(fd, 4)
    if head is None:
        return None
    (n,) = struct.unpack("I", head)
    body = _read_exact(fd, n)
    return None if body is None else json.loads(body.decode("utf-8"))


def write_message(fd: int, message: dict) -> None:
    body = json.dumps(message).encode("utf-8")
    data = struct.pack("I", len(body)) + body
    while data:
        data = data[os.write(fd, data):]


def _read_exact(fd: int, n: int) -> bytes | None:
    chunks = []
    while n:
        b = os.read(fd, n)
        if not b:
            return None
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


# --- the FMU, FMI 2.0 or 3.0, through FMPy ---------------------------------------------------

class FMIError(Exception):
    """An FMI call returned discard, error, fatal or pending."""

    LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")

    def __init__(self, function: str, status: int):
        label = self.LABELS[status] if 0 <= status < len(self.LABELS) else "illegal"
        super().__init__(f"{function} failed with status {status} ({label})")

# --- the FMU's own log -----------------------------------------------------------------------

LOG_BUDGET = 8 * 2**20  # bytes of FMU log messages written to the worker's log, then dropped
_LOG: dict = {"left": LOG_BUDGET, "last": []}  # "last": the latest warnings and errors


def fmu_message(status: int, category, message) -> None:
    """An FMU log message: into the worker's log (stdout, a file), within ``LOG_BUDGET``;
    the last warning or error is kept for the failure report (``last_fmu_message``)."""
    def text(b):
        return b.decode("utf-8", "replace") if isinstance(b, bytes) else str(b or "")

    label = FMIError.LABELS[status] if 0 <= status < len(FMIError.LABELS) else str(status)
    line = f"[fmu {label}] {text(category)}: {text(message)}"
    if status >= 1:
        _LOG["last"] = [*_LOG["last"][-2:], " ".join(line.split())[:300]]
    if _LOG["left"] > 0:
        _LOG["left"] -= len(line) + 1
        sys.stdout.write(line + "\n")
        if _LOG["left"] <= 0:
            sys.stdout.write(f"[minerail] FMU log truncated after {LOG_BUDGET} bytes\n")


def last_fmu_message() -> str:
    """The FMU's latest (up to three) warnings and errors, oldest first."""
    return " | ".join(_LOG["last"])


def _fmi2_callbacks():
    """FMI 2.0 callbacks whose logger is :func:`fmu_message` (FMPy's varargs proxy formats
    the message first); FMPy's own allocator."""
    from ctypes import byref

    from fmpy.fmi2 import defaultCallbacks as default
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    def logger(_component, _instance, status, category, message):
        fmu_message(status, category, message)

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = default.allocateMemory
    cb.freeMemory = default.freeMemory
    try:
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(byref(cb))
    except (ImportError, OSError, AttributeError):  # no proxy: messages unformatted
        pass
    return cb


class Runner:
    """One FMU instance stepped at the communication step with preallocated ctypes buffers."""

    def __init__(self, plan: dict, unzip_dir: str):
        self.plan = plan
        self.v2 = plan["fmi_version"].startswith("2")
        self.unzip_dir = unzip_dir
        self.fmu: Any = None  # FMPy's FMU2Slave or FMU3Slave, once loaded
        self.fresh = False
        self.h = float(plan["communication_step_s"])
        self.n_comm = int(plan["n_comm"])
        self.t = 0.0
        self.k = 0
        torque, brake = plan["torque"], plan["brake"]
        outs = [plan["position"], plan["speed"], *plan["others"].values()]
        self.n_in = len(torque) + len(brake)
        self.n_torque = len(torque)
        self.in_vr = (ctypes.c_uint * self.n_in)(*[v["vr"] for v in (*torque, *brake)])
        self.in_val = (ctypes.c_double * self.n_in)()
        self.in_gain = [(1.0 / v["factor"], v["offset"]) for v in (*torque, *brake)]
        self.out_vr = (ctypes.c_uint * len(outs))(*[v["vr"] for v in outs])
        self.out_val = (ctypes.c_double * len(outs))()
        self.out_conv = [(v["factor"], v["offset"]) for v in outs]
        self.n_out = len(outs)
        self.plain_in = all(g == (1.0, 0.0) for g in self.in_gain)
        self.plain_out = all(c == (1.0, 0.0) for c in self.out_conv)
        self.out_mv = memoryview(self.out_val).cast("B").cast("d")

    def load(self) -> None:
        if self.v2:
            from fmpy.fmi2 import FMU2Slave

            self.fmu = FMU2Slave(guid=self.plan["guid"], unzipDirectory=self.unzip_dir,
                                 modelIdentifier=self.plan["model_identifier"],
                                 instanceName="minerail")
            self._callbacks = _fmi2_callbacks()  # kept alive as long as the FMU
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        else:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(guid=self.plan["guid"], unzipDirectory=self.unzip_dir,
                                 modelIdentifier=self.plan["model_identifier"],
                                 instanceName="minerail")

            def log3(_env, status, category, message):
                fmu_message(status, category, message)

            self.fmu.instantiate(loggingOn=True, logMessage=log3)
        self.fresh = True
        c = self.fmu.component
        f = self.fmu
        # FMPy's ctypes functions, called directly with preallocated buffers (FMPy's own
        # wrappers build the arrays anew on every call); statuses are checked here
        fn = f._functions
        if self.v2:
            set_, do_, get_ = fn["fmi2SetReal"], fn["fmi2DoStep"], fn["fmi2GetReal"]
            in_vr, in_val, n_in = self.in_vr, self.in_val, self.n_in
            out_vr, out_val, n_out = self.out_vr, self.out_val, self.n_out

            def _set():
                status = set_(c, in_vr, n_in, in_val)
                if status > 1:
                    raise FMIError("fmi2SetReal", status)

            def _get():
                status = get_(c, out_vr, n_out, out_val)
                if status > 1:
                    raise FMIError("fmi2GetReal", status)

            def _do(t, h):
                status = do_(c, t, h, 1)
                if status > 1:
                    raise FMIError("fmi2DoStep", status)
        else:
            set_, do_, get_ = fn["fmi3SetFloat64"], fn["fmi3DoStep"], fn["fmi3GetFloat64"]
            event = ctypes.c_bool()
            term = ctypes.c_bool()
            early = ctypes.c_bool()
            last = ctypes.c_double()
            refs = (ctypes.byref(event), ctypes.byref(term), ctypes.byref(early),
                    ctypes.byref(last))

            def _set():
                status = set_(c, self.in_vr, self.n_in, self.in_val, self.n_in)
                if status > 1:
                    raise FMIError("fmi3SetFloat64", status)

            def _get():
                status = get_(c, self.out_vr, self.n_out, self.out_val, self.n_out)
                if status > 1:
                    raise FMIError("fmi3GetFloat64", status)

            def _do(t, h):
                status = do_(c, t, h, True, *refs)
                if status > 1:
                    raise FMIError("fmi3DoStep", status)
                if term.value or early.value:
                    raise RuntimeError(f"fmi3DoStep at t = {t:g} s ended early "
                                       f"(terminateSimulation={term.value}, "
                                       f"earlyReturn={early.value}).")

        self._set, self._get, self._do = _set, _get, _do

    def _set_value(self, var: dict, value) -> None:
        f, vr, t = self.fmu, [var["vr"]], var["type"]
        if self.v2:
            if t == "Real":
                f.setReal(vr, [float(value)])
            elif t == "Boolean":
                f.setBoolean(vr, [bool(value)])
            elif t == "String":
                f.setString(vr, [str(value)])
            else:
                f.setInteger(vr, [int(value)])
        else:
            name = {"Real": "Float64", "Enumeration": "Int64"}.get(t, t)
            if name in ("Float64", "Float32"):
                getattr(f, f"set{name}")(vr, [float(value)])
            elif name == "Boolean":
                f.setBoolean(vr, [bool(value)])
            elif name == "String":
                f.setString(vr, [str(value)])
            else:
                getattr(f, f"set{name}")(vr, [int(value)])

    def reset(self, position_m: float, speed_mps: float, mu0: float) -> list[float]:
        """Back to the start: parameters and start values set, initialised at t = 0."""
        if not self.fresh:
            self.fmu.reset()
        self.fresh = False
        p = self.plan
        for var, value in p["settings"]:
            self._set_value(var, value)
        if p["fmu_step"] is not None:
            self._set_value(p["fmu_step"], p["fmu_step_s"])
        if p["mu0"] is not None:
            self._set_value(p["mu0"], mu0)
        for key, value in (("position_start", position_m), ("speed_start", speed_mps)):
            var = p[key]
            if var is not None:
                self._set_value(var, (value - var["offset"]) / var["factor"])
        self.t = 0.0
        self.k = 0
        if self.v2:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
            self.fmu.exitInitializationMode()
        self._get()
        return self.outputs()

    def outputs(self) -> list[float]:
        return [fac * self.out_val[i] + off for i, (fac, off) in enumerate(self.out_conv)]

    def step_into(self, r: memoryview[float]) -> bool:
        """One control step with the inputs of the page ``r``; outputs (SI) written back.
        Inputs hold between communication points (FMI), so they are set once per control
        step. False if an output is not finite."""
        torque, brake = r[INPUTS], r[INPUTS + 1]
        in_val = self.in_val
        if self.plain_in:
            for i in range(self.n_torque):
                in_val[i] = torque
            for i in range(self.n_torque, self.n_in):
                in_val[i] = brake
        else:
            for i in range(self.n_in):
                inv, off = self.in_gain[i]
                in_val[i] = ((torque if i < self.n_torque else brake) - off) * inv
        self._set()
        do, h = self._do, self.h
        for _ in range(self.n_comm):
            do(self.t, h)
            self.k += 1
            self.t = self.k * h
        self._get()
        n = self.n_out
        if self.plain_out:
            r[OUTPUTS:OUTPUTS + n] = self.out_mv
        else:
            r[OUTPUTS:OUTPUTS + n] = array("d", self.outputs())
        isfinite = math.isfinite
        for i in range(OUTPUTS, OUTPUTS + n):
            if not isfinite(r[i]):
                return False
        return True


# --- the loop --------------------------------------------------------------------------------

class ParentGone(BaseException):
    """The parent closed its end of a pipe (it exited or was killed). Not an Exception, so
    that the handler of FMU failures does not catch it."""


_CLEANUP: list[str] = []  # the parent's temporary folder, removed if the parent dies first


def _wait_request(q: memoryview, wake_fd: int, last: int, spin_s: float, poller) -> int:
    """The next request number; spins ``spin_s``, then sleeps on the wake pipe."""
    deadline = time.perf_counter() + spin_s
    while time.perf_counter() < deadline:
        for _ in range(64):
            seq = q[REQ]
            if seq != last:
                return seq
    while True:
        q[WORKER_SLEEPING] = 1
        fence()
        seq = q[REQ]
        if seq != last:
            q[WORKER_SLEEPING] = 0
            return seq
        if poller.poll(10.0):  # 10 ms: a lost wake-up costs at most that
            b = os.read(wake_fd, 4096)
            if not b:  # the parent is gone
                raise ParentGone
        q[WORKER_SLEEPING] = 0


def serve(page, wake_fd: int, cmd_fd: int, reply_fd: int) -> None:
    runner: Runner | None = None
    q = slots(page)
    r = reals(page)
    poller = select.poll()
    poller.register(wake_fd, select.POLLIN)
    last = 0
    while True:
        spin_s = q[SPIN_NS] * 1e-9
        seq = _wait_request(q, wake_fd, last, spin_s, poller)
        last = seq
        code = q[CODE]
        status = ST_OK
        try:
            if code == CODE_STEP:
                if runner is None:
                    raise RuntimeError("a step before the FMU was loaded")
                if not runner.step_into(r):
                    status = ST_NONFINITE
                    set_error(page, f"non-finite output at t = {runner.t:g} s: "
                              f"{list(r[OUTPUTS:OUTPUTS + runner.n_out])}")
            elif code == CODE_COMMAND:
                msg = read_message(cmd_fd)
                if msg is None:
                    raise ParentGone
                if msg["op"] == "load":
                    if msg.get("cleanup_dir"):
                        _CLEANUP.append(msg["cleanup_dir"])
                    runner = Runner(msg["plan"], msg["unzip_dir"])
                    runner.load()
                elif msg["op"] == "reset":
                    if runner is None:
                        raise RuntimeError("a reset before the FMU was loaded")
                    out = runner.reset(msg["position_m"], msg["speed_mps"], msg["mu0"])
                    r[OUTPUTS:OUTPUTS + len(out)] = array("d", out)
                    if not all(math.isfinite(x) for x in out):
                        status = ST_NONFINITE
                        set_error(page, f"non-finite output after initialisation: {out}")
            elif code == CODE_QUIT:
                _finish(runner)
                q[REP] = seq
                return
        except Exception as exc:  # noqa: BLE001 - every FMU failure is reported, not raised
            from fmpy.fmi1 import FMICallException

            fmi = isinstance(exc, FMICallException | FMIError)
            status = ST_FMI_ERROR if fmi else ST_EXCEPTION
            where = f" at t = {runner.t:g} s" if runner is not None else ""
            said = last_fmu_message()
            set_error(page, f"{type(exc).__name__}{where}: {exc}"
                      + (f"; the FMU's last messages: {said}" if said else ""))
            traceback.print_exc()
            sys.stdout.flush()
        q[STATUS] = status
        q[REP] = seq
        fence()
        if q[PARENT_SLEEPING]:
            os.write(reply_fd, b"r")


def _finish(runner: Runner | None) -> None:
    if runner is None or runner.fmu is None:
        return
    try:
        runner.fmu.terminate()
        runner.fmu.freeInstance()
    except Exception:  # noqa: BLE001 - quitting anyway
        pass


def _orphaned() -> None:
    """The parent is gone: remove the extracted FMU (nobody else will) and kill this
    worker's whole process group (the FMU's own child processes too)."""
    import shutil
    import signal

    for folder in _CLEANUP:
        shutil.rmtree(folder, ignore_errors=True)
    try:
        sys.stdout.write("[minerail] the trainer is gone: worker exits\n")
        sys.stdout.flush()
    except (OSError, ValueError):
        pass
    try:
        os.killpg(os.getpgrp(), signal.SIGKILL)
    finally:
        os._exit(1)


def watch_parent(parent_pid: int, interval_s: float = 0.2) -> threading.Thread:
    """A daemon thread that ends the worker when its parent dies, even while the FMU hangs in
    a step (ctypes releases the GIL; a Python FMU yields it every few ms): the parent's
    death shows as a new parent process id (the worker is re-parented)."""
    def run():
        while True:
            if os.getppid() != parent_pid:
                _orphaned()
            time.sleep(interval_s)

    thread = threading.Thread(target=run, name="minerail-parent-watch", daemon=True)
    thread.start()
    return thread


def _limit_memory(limit_mb: float) -> None:
    """A hard cap on the worker's address space at ``limit_mb`` MiB (the parent flags a
    resident size beyond its limit first; this stops a runaway allocation from taking the
    machine down meanwhile)."""
    if limit_mb <= 0:
        return
    try:
        import resource

        cap = int(limit_mb * 2**20)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    except (ImportError, ValueError, OSError):
        pass


def main(argv: list[str]) -> int:
    shm_fd, wake_fd, cmd_fd, reply_fd = (int(a) for a in argv[:4])
    if len(argv) > 4:  # the parent's pid: it may already be gone
        parent = int(argv[4])
        if os.getppid() != parent:
            os._exit(1)
        watch_parent(parent)
    if len(argv) > 5:
        _limit_memory(float(argv[5]))
    page = mmap.mmap(shm_fd, PAGE)
    os.close(shm_fd)
    try:
        serve(page, wake_fd, cmd_fd, reply_fd)
    except ParentGone:  # nobody will remove the extracted FMU: do it here
        _orphaned()
    finally:
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
