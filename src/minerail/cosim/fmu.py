"""The FMU backend: an FMI 2.0 / 3.0 co-simulation FMU, run by FMPy in a worker process.

The FMU never runs in the trainer's process. Each control step is one request to the worker
(:mod:`minerail.cosim.worker`) with a deadline (``backend.step_timeout_s``). A worker that dies
(segfault, ``os._exit``, SIGKILL), hangs past the deadline, returns an FMI error status, or
answers with a non-finite or implausible value ends the step with ``ok = False`` (the task ends
the episode as ``sim_error``); the worker is killed and a fresh one is started at the next
reset. Counts of every kind of failure are in :attr:`FMUBackend.stats` for the metrics.

>>> backend = FMUBackend.from_config(cfg)            # doctest: +SKIP
>>> sim = TaskSim(cfg, backend=backend)              # doctest: +SKIP
"""

from __future__ import annotations

import mmap
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import weakref
from dataclasses import dataclass

from minerail.cosim import worker as W
from minerail.cosim.params import BackendParams
from minerail.cosim.setup import CosimSetup
from minerail.cosim.validate import Plan, plan_from_config
from minerail.errors import SimulationError

STAT_KEYS = ("steps", "episodes", "sim_errors", "crashes", "timeouts", "fmi_errors",
             "nonfinite", "implausible", "reset_failures", "worker_starts", "restarts",
             "brake_dropped_steps", "memory", "frozen", "failed_episodes")
MEMORY_CHECK_EVERY = 256  # control steps between two reads of the worker's resident size


WINDOW = 256  # requests per measuring window of the wait mode (see FMUBackend._learn)
PROBE_MIN = 32  # requests after which busy-waiting at twice the sleeping cycle is given up
BACKOFF_MAX = 256  # most sleeping windows between two tries of busy-waiting


class _Failure(Exception):
    def __init__(self, kind: str, text: str):
        super().__init__(text)
        self.kind = kind


@dataclass
class _Worker:
    proc: subprocess.Popen
    page: mmap.mmap
    q: memoryview[int]  # int64 slots
    r: memoryview[float]  # double slots
    wake_w: int
    cmd_w: int
    reply_r: int
    poller: select.poll
    seq: int = 0
    fresh: bool = True  # no step yet (FMUs often load code or compile in their first doStep)
    def close_fds(self) -> None:
        for fd in (self.wake_w, self.cmd_w, self.reply_r):
            try:
                os.close(fd)
            except OSError:
                pass
        self.q.release()
        self.r.release()
        try:
            self.page.close()
        except (BufferError, ValueError):
            pass


def kill_group(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGKILL the worker's whole process group (it leads its own session, so the group is
    the worker and every process the FMU started), then reap the worker."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        try:
            proc.kill()
        except OSError:
            pass
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pass


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid`` in MiB (0 if it cannot be read)."""
    try:
        with open(f"/proc/{pid}/statm", "rb") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


@dataclass
class _Owned:
    """What the finaliser cleans up: the worker, and the extracted FMU's folder if ours."""
    workdir: str
    owns_workdir: bool
    worker: _Worker | None = None


def _kill(state: _Owned) -> None:
    """Finaliser: stop the worker and remove the extracted FMU (also at interpreter exit)."""
    w = state.worker
    if w is not None:
        try:
            kill_group(w.proc, 5.0)
        except Exception:  # noqa: BLE001 - best effort at exit
            pass
        w.close_fds()
        state.worker = None
    if state.workdir and state.owns_workdir:
        shutil.rmtree(state.workdir, ignore_errors=True)


class FMUBackend:
    """A co-simulation FMU behind the :class:`~minerail.cosim.backend.Backend` protocol."""

    kind = "fmu"

    def __init__(self, plan: Plan, params: BackendParams, workdir: str | None = None):
        from fmpy import extract

        self.plan = plan
        self.params = params
        self.control_dt_s = plan.control_dt_s
        self._stats: dict[str, int] = dict.fromkeys(STAT_KEYS, 0)
        self.last_error = ""
        self.last_outputs: dict[str, float] = {}
        self._state = _Owned(workdir or tempfile.mkdtemp(prefix="minerail_fmu_"),
                             workdir is None)
        self._finalizer = weakref.finalize(self, _kill, self._state)
        self.workdir = self._state.workdir
        self.unzip_dir = os.path.join(self.workdir, "fmu")
        extract(plan.fmu_path, self.unzip_dir)
        self.log_path = os.path.join(self.workdir, "worker.log")
        self._plan_json = plan.to_json()
        self._n_out = len(plan.output_vars)
        self._other_labels = list(plan.others)
        self._broken = True  # no episode started yet
        self._failed_resets = 0
        self._k = 0
        self._x = 0.0
        self._v = 0.0
        self._spin_s = params.spin_us * 1e-6
        self._spin_on = False  # start by sleeping (robust on a busy machine); try spinning soon
        # wait-mode choice (see _learn): the measuring window's sum and count of cycles
        self._backoff = 4  # sleeping windows before the next try of busy-waiting
        self._windows = 0
        self._trying = False
        self._sleep_mean = 0.0
        self._lat_sum = 0.0
        self._lat_n = 0
        self._last_reply: float | None = None
        # the first step of a new worker may load code; it gets the initialisation's deadline
        self._first_timeout = max(params.step_timeout_s, params.init_timeout_s)
        self._max_speed = params.max_speed_mps
        self._max_jump = params.max_speed_mps * plan.control_dt_s
        self._steps = 0  # successful steps, folded into stats["steps"] when stats are read
        self._mem_limit = float(getattr(params, "memory_limit_mb", 0.0))
        self._freeze_n = int(getattr(params, "freeze_steps", 0))
        self._freeze_v = float(getattr(params, "freeze_speed_mps", 0.01))
        self._max_failed_eps = int(getattr(params, "max_failed_episodes", 10**9))
        self._frozen = 0  # control steps in a row with identical outputs while moving
        self._prev_out: tuple = ()
        self._episode_failed = False  # the current episode has had a simulator failure
        self._failed_eps = 0  # consecutive episodes that did

    def keep_log_in(self, folder: str | os.PathLike) -> str:
        """Write the worker's log (the FMU's own messages, errors and tracebacks) to
        ``folder/fmu-worker.log`` from now on, so that it outlives the temporary folder;
        what was logged so far is copied there. Returns the path."""
        os.makedirs(folder, exist_ok=True)
        path = os.path.join(os.fspath(folder), "fmu-worker.log")
        if os.path.abspath(path) != os.path.abspath(self.log_path):
            try:
                with open(self.log_path, "rb") as src, open(path, "ab") as dst:
                    shutil.copyfileobj(src, dst)
            except OSError:
                pass
            self.log_path = path
        return path
    @classmethod
    def from_config(cls, cfg: CosimSetup) -> FMUBackend:
        """Validate ``cfg.backend`` against the FMU (ConfigError on any mismatch) and open it."""
        return cls(plan_from_config(cfg), cfg.backend)

    # --- the worker ------------------------------------------------------------------------
    @property
    def worker_pid(self) -> int | None:
        w = self._state.worker
        return None if w is None else w.proc.pid

    def _live(self) -> _Worker:
        """The running worker: every request, step and check runs between a start and a stop."""
        w = self._state.worker
        if w is None:
            raise RuntimeError("no FMU worker is running")
        return w

    def _start(self) -> _Worker:
        shm = tempfile.TemporaryFile(dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        shm.truncate(W.PAGE)
        page = mmap.mmap(shm.fileno(), W.PAGE)
        q, r = W.slots(page), W.reals(page)
        q[W.SPIN_NS] = int(self._spin_s * 1e9)
        wake_r, wake_w = os.pipe()
        cmd_r, cmd_w = os.pipe()
        reply_r, reply_w = os.pipe()
        child = (shm.fileno(), wake_r, cmd_r, reply_w)
        log = open(self.log_path, "ab")
        cap = 0.0 if self._mem_limit <= 0 else max(4.0 * self._mem_limit,
                                                    self._mem_limit + 8192.0)
        try:
            proc = subprocess.Popen(
                [sys.executable, "-u", "-m", "minerail.cosim.worker", *map(str, child),
                 str(os.getpid()), str(cap)],
                pass_fds=child, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True, close_fds=True)
        finally:
            log.close()
            shm.close()
            for fd in (wake_r, cmd_r, reply_w):
                os.close(fd)
        w = _Worker(proc, page, q, r, wake_w, cmd_w, reply_r, select.poll())
        w.poller.register(reply_r, select.POLLIN)
        self._state.worker = w
        self._set_spin(w, self._spin_on)  # a new worker keeps the mode chosen so far
        self.stats["worker_starts"] += 1
        if self.stats["worker_starts"] > 1:
            self.stats["restarts"] += 1
        return w

    def _stop(self) -> None:
        w = self._state.worker
        if w is None:
            return
        self._state.worker = None
        kill_group(w.proc, 10.0)
        w.close_fds()

    def _log_tail(self, n: int = 600) -> str:
        try:
            with open(self.log_path, "rb") as fh:
                fh.seek(0, os.SEEK_END)
                fh.seek(max(0, fh.tell() - n))
                text = fh.read().decode("utf-8", "replace")
        except OSError:
            return ""
        return " ".join(text.split())[-n:]

    def _dead(self, w: _Worker, what: str) -> _Failure:
        code = w.proc.poll()
        if code is None:
            try:
                code = w.proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                code = None
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        tail = self._log_tail()
        return _Failure("crashes", f"the FMU worker died ({how}) during {what}"
                        + (f"; its log ends: {tail}" if tail else ""))

    def _set_spin(self, w: _Worker, on: bool) -> None:
        self._spin_on = on and self._spin_s > 0.0
        w.q[W.SPIN_NS] = int(self._spin_s * 1e9) if self._spin_on else 0

    def _learn(self, w: _Worker) -> None:
        """Choose between busy-waiting and sleeping by the mean step cycle each gives.

        Busy-waiting on both sides answers a cheap FMU within microseconds while each process
        has a core. When other processes want the cores it backfires badly: the spinning
        processes are preempted for whole scheduler slices (milliseconds), and sleeping on
        the pipes is much faster on average. So: sleep, measuring the mean cycle (reply to
        reply, the caller's own work included) over windows of ``WINDOW`` requests; every
        ``backoff`` windows try busy-waiting for a window. Keep it only while its windows stay
        below 0.9 x the sleeping mean; a window above that (or, after ``PROBE_MIN`` requests,
        one running at twice the sleeping mean) goes back to sleeping at once. Each failed
        try doubles ``backoff`` (up to ``BACKOFF_MAX`` windows)."""
        if self._spin_s <= 0.0:
            return
        now = time.perf_counter()
        last, self._last_reply = self._last_reply, now
        if last is None:  # the first reply after a reset: no cycle to measure
            return
        self._lat_sum += now - last
        n = self._lat_n = self._lat_n + 1
        if self._spin_on:
            losing = (n >= PROBE_MIN and self._lat_sum > 2.0 * self._sleep_mean * n)
            if n < WINDOW and not losing:
                return
            mean = self._lat_sum / n
            self._lat_sum, self._lat_n = 0.0, 0
            if losing or mean > 0.9 * self._sleep_mean:
                self._set_spin(w, False)
                if self._trying:
                    self._backoff = min(2 * self._backoff, BACKOFF_MAX)
                self._windows = 0
            self._trying = False
        elif n >= WINDOW:
            self._sleep_mean = self._lat_sum / n
            self._lat_sum, self._lat_n = 0.0, 0
            self._windows += 1
            if self._windows >= self._backoff:
                self._windows = 0
                self._trying = True
                self._set_spin(w, True)

    def _send(self, w: _Worker, code: int, what: str, message: dict | None = None) -> int:
        """Post one request; its number. A command's JSON goes down the pipe first."""
        try:
            if message is not None:
                W.write_message(w.cmd_w, message)
            w.seq += 1
            q = w.q
            q[W.CODE] = code
            q[W.REQ] = w.seq
            W.fence()
            if q[W.WORKER_SLEEPING]:
                os.write(w.wake_w, b"w")
        except OSError:  # BrokenPipeError: the worker is gone
            raise self._dead(w, what) from None
        return w.seq

    def _wait(self, w: _Worker, seq: int, timeout_s: float, what: str) -> int:
        """The status of request ``seq``: busy-wait up to ``spin_us``, then sleep on the reply
        pipe until the deadline. Raises _Failure on a dead worker or a timeout."""
        q = w.q
        rep = W.REP
        start = time.perf_counter()
        if self._spin_on:
            spin_end = start + min(self._spin_s, timeout_s)
            while True:
                for _ in range(32):
                    if q[rep] == seq:
                        self._learn(w)
                        return q[W.STATUS]
                if time.perf_counter() > spin_end:
                    break
                os.sched_yield()  # on a busy machine, let the worker (or others) have the core
        deadline = start + timeout_s
        try:
            while True:
                q[W.PARENT_SLEEPING] = 1
                W.fence()
                if q[rep] == seq:
                    self._learn(w)
                    return q[W.STATUS]
                left = deadline - time.perf_counter()
                if left <= 0.0:
                    tail = self._log_tail()
                    raise _Failure("timeouts", f"the FMU did not answer within "
                                   f"{timeout_s:g} s during {what} (hang); worker killed"
                                   + (f"; its log ends: {tail}" if tail else ""))
                if w.poller.poll(min(left, 0.05) * 1000.0):
                    if not os.read(w.reply_r, 4096):  # end of file: the worker is gone
                        if q[rep] == seq:
                            self._learn(w)
                            return q[W.STATUS]
                        raise self._dead(w, what)
                elif w.proc.poll() is not None and q[rep] != seq:
                    raise self._dead(w, what)
        finally:
            q[W.PARENT_SLEEPING] = 0

    def _request(self, code: int, timeout_s: float, what: str, message: dict | None = None):
        w = self._live()
        return self._wait(w, self._send(w, code, what, message), timeout_s, what)

    def _check_status(self, status: int, what: str) -> None:
        if status == W.ST_OK:
            return
        text = W.get_error(self._live().page)
        kind = {W.ST_NONFINITE: "nonfinite"}.get(status, "fmi_errors")
        raise _Failure(kind, f"{what}: {text}")

    def _check_memory(self, w: _Worker, what: str) -> None:
        if self._mem_limit > 0.0:
            used = rss_mb(w.proc.pid)
            if used > self._mem_limit:
                raise _Failure("memory", f"the FMU worker uses {used:.0f} MiB during {what}, "
                               f"beyond backend.memory_limit_mb = {self._mem_limit:g}; worker "
                               "killed (a leak or a runaway FMU)")

    def _check_frozen(self, x: float, v: float) -> None:
        if self._freeze_n <= 0:
            return
        out = (x, v, *self.last_outputs.values()) if self.last_outputs else (x, v)
        if out == self._prev_out and abs(v) > self._freeze_v:
            self._frozen += 1
            if self._frozen >= self._freeze_n:
                raise _Failure("frozen", f"step {self._k + 1}: every output of the FMU stayed "
                               f"the same for {self._frozen} steps while the speed is {v:g} "
                               f"m/s (frozen time or outputs; backend.freeze_steps = "
                               f"{self._freeze_n})")
        else:
            self._frozen = 0
        self._prev_out = out

    def _fail(self, exc: _Failure) -> None:
        self.stats[exc.kind] += 1
        self._episode_failed = True
        self.last_error = str(exc)
        self._stop()  # a fresh worker at the next reset; never reuse a faulted FMU
        self._broken = True

    @property
    def stats(self) -> dict[str, int]:
        """Counts since the backend was made: steps, episodes, sim_errors, crashes (worker
        died), timeouts (hangs), fmi_errors (error status or exception in the FMU), nonfinite
        and implausible outputs, reset_failures, worker_starts, restarts, and steps whose
        brake command was dropped because the FMU has no brake input."""
        self._stats["steps"] = self._steps
        return self._stats

    @property
    def ready(self) -> bool:
        """True after a successful reset, until a step fails."""
        return not self._broken

    # --- the Backend protocol --------------------------------------------------------------
    def reset(self, position_m: float, speed_mps: float, mu0: float) -> None:
        """Initialise the FMU at the start of an episode (restarting a faulted worker).

        If the FMU cannot be started twice in a row, the episode's first step fails (the
        episode ends as ``sim_error``); after ``max_failed_resets`` such episodes in a row,
        :class:`~minerail.errors.SimulationError` stops the run with the last error."""
        if self.stats["episodes"] and self._episode_failed:
            self._failed_eps += 1
            self.stats["failed_episodes"] += 1
        elif self.stats["episodes"]:
            self._failed_eps = 0
        if self._failed_eps >= self._max_failed_eps:
            raise SimulationError(
                f"the FMU {self.plan.fmu_path!r} failed in {self._failed_eps} episodes in a "
                f"row (backend.max_failed_episodes = {self._max_failed_eps}); last error: "
                f"{self.last_error}")
        self._episode_failed = False
        self.stats["episodes"] += 1
        self._k = 0
        self._frozen = 0
        self._prev_out = ()
        self._last_reply = None
        self.last_outputs = {}
        message = {"op": "reset", "position_m": float(position_m),
                   "speed_mps": float(speed_mps), "mu0": float(mu0)}
        for _attempt in range(2):
            try:
                w = self._state.worker
                if w is not None:
                    try:  # a reused worker that has grown too big is restarted
                        self._check_memory(w, "the previous episode")
                    except _Failure as exc:
                        self._fail(exc)
                        self._episode_failed = False  # flagged; this episode starts afresh
                if self._state.worker is None:
                    self._start()
                    self._check_status(self._request(
                        W.CODE_COMMAND, self.params.load_timeout_s, "loading the FMU",
                        {"op": "load", "plan": self._plan_json, "unzip_dir": self.unzip_dir,
                         "cleanup_dir": self.workdir if self._state.owns_workdir else ""}),
                        "loading the FMU")
                status = self._request(W.CODE_COMMAND, self.params.init_timeout_s,
                                       "initialisation", message)
                self._check_status(status, "initialisation")
                r = self._live().r
                x, v = r[W.OUTPUTS], r[W.OUTPUTS + 1]
                tol = 1e-6 * max(1.0, abs(position_m))
                if abs(x - position_m) > tol or abs(v - speed_mps) > 1e-6 * max(1.0, speed_mps):
                    raise _Failure("implausible", f"after initialisation the FMU is at x = "
                                   f"{x:g} m, v = {v:g} m/s instead of x = {position_m:g} m, "
                                   f"v = {speed_mps:g} m/s (map backend.mapping.position_start"
                                   " / speed_start)")
            except _Failure as exc:
                self.stats["reset_failures"] += 1
                self._fail(exc)
                continue
            self._x, self._v = x, v
            self._broken = False
            self._failed_resets = 0
            return
        self._failed_resets += 1
        if self._failed_resets >= self.params.max_failed_resets:
            raise SimulationError(
                f"the FMU {self.plan.fmu_path!r} could not be started for "
                f"{self._failed_resets} episodes in a row; last error: {self.last_error}")

    def step(self, torque_nm: float, brake_nm: float) -> tuple[float, float, float, bool]:
        """One control step: ``n_comm`` doSteps in the worker. Never raises for FMU faults."""
        if self._broken:
            self.stats["sim_errors"] += 1
            return self._k * self.control_dt_s, self._x, self._v, False
        w = self._live()
        r = w.r
        r[W.INPUTS] = torque_nm
        r[W.INPUTS + 1] = brake_nm
        if brake_nm > 0.0 and not self.plan.brake:
            self.stats["brake_dropped_steps"] += 1
        try:
            status = self._wait(w, self._send(w, W.CODE_STEP, "a step"),
                                self._first_timeout if w.fresh else self.params.step_timeout_s,
                                f"step {self._k + 1}")
            w.fresh = False
            if status != W.ST_OK:
                self._check_status(status, f"step {self._k + 1}")
            x = r[W.OUTPUTS]
            v = r[W.OUTPUTS + 1]
            if abs(v) > self._max_speed or abs(x - self._x) > self._max_jump:
                raise _Failure("implausible", f"step {self._k + 1}: the FMU reports x = {x:g} "
                               f"m, v = {v:g} m/s after x = {self._x:g} m; beyond "
                               f"backend.max_speed_mps = {self._max_speed:g}")
            if self._other_labels:
                base = W.OUTPUTS + 2
                self.last_outputs = {k: r[base + i] for i, k in enumerate(self._other_labels)}
            self._check_frozen(x, v)
            if (self._k + 1) % MEMORY_CHECK_EVERY == 0:
                self._check_memory(w, f"step {self._k + 1}")
        except _Failure as exc:
            self.stats["sim_errors"] += 1
            self._fail(exc)
            return self._k * self.control_dt_s, self._x, self._v, False
        self._steps += 1
        self._k += 1
        self._x = x
        self._v = v
        return self._k * self.control_dt_s, x, v, True

    def close(self) -> None:
        """Stop the worker (politely, then by force) and remove the extracted FMU."""
        w = self._state.worker
        if w is not None:
            try:
                w.q[W.CODE] = W.CODE_QUIT
                w.seq += 1
                w.q[W.REQ] = w.seq
                os.write(w.wake_w, b"q")
                w.proc.wait(timeout=2.0)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                pass
        self._stop()
        self._finalizer()

    def __enter__(self) -> FMUBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self):
        raise TypeError("an FMUBackend owns a worker process and cannot be pickled; build one "
                        "per process with backend_from_config(cfg).")


def describe_stats(stats: dict[str, int]) -> str:
    """One line for progress output, e.g. ``fmu: 2 crashes, 1 timeout, 3 restarts``."""
    parts = [f"{stats[k]} {k.replace('_', ' ')}" for k in STAT_KEYS[3:] if stats.get(k)]
    return "fmu: " + (", ".join(parts) if parts else "no faults")
