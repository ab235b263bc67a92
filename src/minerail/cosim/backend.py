"""The backend protocol: what the task needs from a vehicle simulator, and the built-in one.

The task (obstacle, state, reward, episode end) only needs time, position and speed after each
control step, and whether the step succeeded. The built-in backend is the compiled physics
core; :mod:`minerail.cosim.fmu` couples an external FMU through the same protocol. The
``[backend]`` table's records are in :mod:`minerail.cosim.params`, its checks against an FMU in
:mod:`minerail.cosim.validate`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from minerail.cosim.setup import CosimSetup
from minerail.physics.stepper import Locomotive


@runtime_checkable
class Backend(Protocol):
    """A vehicle simulator stepped at the control rate."""

    control_dt_s: float

    def reset(self, position_m: float, speed_mps: float, mu0: float) -> None: ...

    def step(self, torque_nm: float, brake_nm: float) -> tuple[float, float, float, bool]:
        """Apply the torques for one control step; return (time s, position m, speed m/s, ok)."""
        ...

    def close(self) -> None: ...


class BuiltinBackend:
    """The compiled CTY1.5/6 model of :mod:`minerail.physics`."""

    kind = "builtin"

    def __init__(self, loco: Locomotive):
        self.loco = loco
        self.control_dt_s = loco.control_dt_s

    @property
    def state(self) -> np.ndarray:
        return self.loco.state

    def reset(self, position_m: float, speed_mps: float, mu0: float) -> None:
        self.loco.set_mu0(mu0)
        self.loco.reset(position_m, speed_mps)

    def step(self, torque_nm: float, brake_nm: float) -> tuple[float, float, float, bool]:
        s = self.loco.step(torque_nm, brake_nm)
        return s.time_s, s.position_m, s.speed_mps, self.loco.ok

    def close(self) -> None:
        pass


def backend_from_config(cfg: CosimSetup) -> Backend | None:
    """The backend a config's ``[backend]`` table asks for; None means the built-in physics."""
    if cfg.backend.kind == "builtin":
        return None
    from minerail.cosim.fmu import FMUBackend  # optional extra: FMPy

    return FMUBackend.from_config(cfg)
