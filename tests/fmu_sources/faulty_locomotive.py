"""A test FMU that misbehaves on purpose: minerail's locomotive plus injected faults.

Built by the tests with pythonfmu (``minerail.cosim.export.export_fmu(cfg, dest, script=...)``)
into a temporary folder. Parameters choose the fault:

- ``fault``: 0 none, 1 raise a Python exception (FMI error status), 2 hang forever, 3 report a
  NaN speed with an OK status, 4 ``os._exit(3)``, 5 SIGKILL of its own process, 6 report an
  absurd speed (1e6 m/s) with an OK status, 7 return False from do_step (fmi2Error),
  8 segfault (read address 0), 9 leak 2 MiB per doStep from then on, 10 freeze (time and
  state stop advancing, status OK), 11 start a child process (its pid written to
  ``child_pid_file``) and hang, 12 log an error message of its own, then raise;
- ``fault_step_min`` / ``fault_step_max``: the fault strikes at a doStep drawn uniformly from
  this range (0 = during initialisation);
- ``fault_probability``: the chance that an episode has a fault at all;
- ``fault_seed`` and ``counter_file``: the draw uses ``numpy.random.default_rng([seed,
  episode])``, where the episode number persists in ``counter_file`` across worker restarts
  (empty: every instance counts from 0).
"""

import math
import os
import signal
import time

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Variability, Integer, Real, String

from minerail.cosim.fmu_model import MinerailLocomotive

FAULTS = ("none", "raise", "hang", "nan", "exit", "sigkill", "lie", "false", "segfault",
          "leak", "freeze", "spawn", "log")


class FaultyLocomotive(MinerailLocomotive):
    """The locomotive with an injected fault (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fault = 0
        self.fault_step_min = 1
        self.fault_step_max = 1
        self.fault_seed = 0
        self.fault_probability = 1.0
        self.counter_file = ""
        self.child_pid_file = ""
        for name in ("fault", "fault_step_min", "fault_step_max", "fault_seed"):
            self.register_variable(Integer(name, causality=Fmi2Causality.parameter,
                                           variability=Fmi2Variability.fixed))
        self.register_variable(Real("fault_probability", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(String("counter_file", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed))
        self.register_variable(String("child_pid_file", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed))
        self._hog = []
        self._leak = False
        self._freeze = False
        self._count = 0
        self._fault_at = -1
        self._corrupt = False

    def _episode(self) -> int:
        if not self.counter_file:
            return 0
        n = 0
        if os.path.exists(self.counter_file):
            with open(self.counter_file) as fh:
                n = int(fh.read().strip() or 0)
        with open(self.counter_file, "w") as fh:
            fh.write(str(n + 1))
        return n

    def exit_initialization_mode(self):
        super().exit_initialization_mode()
        rng = np.random.default_rng([int(self.fault_seed), self._episode()])
        hit = rng.random() < float(self.fault_probability)
        at = int(rng.integers(int(self.fault_step_min), int(self.fault_step_max) + 1))
        self._fault_at = at if hit and self.fault else -1
        self._count = 0
        self._corrupt = False
        self._leak = False
        self._freeze = False
        if self._fault_at == 0:
            self._inject()

    def _inject(self):
        kind = FAULTS[int(self.fault)]
        if kind == "raise":
            raise RuntimeError("injected fault: raise")
        if kind == "hang":
            while True:
                time.sleep(0.05)
        if kind == "exit":
            os._exit(3)
        if kind == "sigkill":
            os.kill(os.getpid(), signal.SIGKILL)
        if kind == "segfault":
            import ctypes

            ctypes.string_at(0)
        if kind in ("nan", "lie"):
            self._corrupt = True
        if kind == "leak":
            self._leak = True
        if kind == "freeze":
            self._freeze = True
        if kind == "spawn":
            import subprocess

            child = subprocess.Popen(["sleep", "1000"])
            if self.child_pid_file:
                with open(self.child_pid_file, "w") as fh:
                    fh.write(str(child.pid))
            while True:
                time.sleep(0.05)
        if kind == "log":
            from pythonfmu.enums import Fmi2Status

            self.log("injected fault: the FMU's own error text", status=Fmi2Status.error)
            raise RuntimeError("injected fault: log")
        if kind == "false":
            return False
        return None

    def do_step(self, current_time, step_size):
        self._count += 1
        if self._count == self._fault_at:
            verdict = self._inject()
            if verdict is False:
                return False
        if self._leak:
            self._hog.append(b"x" * (2 * 2**20))
        if self._freeze:
            return True
        ok = super().do_step(current_time, step_size)
        if self._corrupt:
            self._state[2] = math.nan if FAULTS[int(self.fault)] == "nan" else 1e6
        return ok
