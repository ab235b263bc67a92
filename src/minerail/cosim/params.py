"""The co-simulation backend's parameters: the ``[backend]`` table and its ``[backend.mapping]``.

A leaf of the co-simulation layer (it imports only the records and errors below it), so that
:mod:`minerail.cosim.setup`, :mod:`minerail.cosim.validate`, :mod:`minerail.cosim.fmu` and
:mod:`minerail.cosim.backend` can all name :class:`BackendParams` without importing each other
back. The checks that need an FMU's model description live in :mod:`minerail.cosim.validate`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from minerail.errors import ConfigError
from minerail.records import param


def _names(where: str, value: Any) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(f"{where} = {value!r} must be a list of FMU variable names.")
    if len(set(value)) != len(value):
        raise ConfigError(f"{where} = {value!r} names a variable twice.")
    return value


def _scalars(where: str, value: Any) -> None:
    if not isinstance(value, dict):
        raise ConfigError(f"{where} must be a table of FMU variable = value.")
    for k, v in value.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"{where}.{k} = {v!r} must be finite.")
        if not isinstance(v, bool | int | float | str):
            raise ConfigError(f"{where}.{k} = {v!r} must be a number, true/false or a string.")


@dataclass(frozen=True)
class MappingParams:
    """Which FMU variables play which role (``[backend.mapping]``). The defaults are the names
    of the FMU that ``minerail fmu export`` writes; an empty name or list switches an optional
    role off. Every torque input receives the per-axle motor torque; every brake input the
    hydraulic brake command per axle."""

    torque_inputs: list[str] = param(["torque_nm"], doc="input(s) for the motor torque, N.m")
    brake_inputs: list[str] = param(["brake_nm"], doc="input(s) for the brake torque, N.m "
                                    "([] if the FMU has none: brake commands are dropped)")
    position_output: str = param("position_m", doc="output: position along the track, m")
    speed_output: str = param("speed_mps", doc="output: body speed, m/s")
    mu0_parameter: str = param("mu0", doc="parameter set to the episode's mu0 ('' if none)")
    position_start: str = param("position0_m", doc="parameter/start value: initial position")
    speed_start: str = param("speed0_mps", doc="parameter/start value: initial speed")
    fmu_step_parameter: str = param("physics_step_s", doc="parameter set to fmu_step_s")
    others: dict[str, str] = param({}, doc="extra outputs to record: label = FMU variable")

    def validate(self, where: str) -> None:
        object.__setattr__(self, "torque_inputs",
                           _names(f"{where}.torque_inputs", self.torque_inputs))
        if not self.torque_inputs:
            raise ConfigError(f"{where}.torque_inputs must name at least one FMU input.")
        object.__setattr__(self, "brake_inputs",
                           _names(f"{where}.brake_inputs", self.brake_inputs))
        for name in ("position_output", "speed_output"):
            if not getattr(self, name):
                raise ConfigError(f"{where}.{name} must name an FMU output.")
        if not isinstance(self.others, dict) or not all(
                isinstance(k, str) and isinstance(v, str) and v for k, v in self.others.items()):
            raise ConfigError(f"{where}.others must be a table of label = \"FMU variable\".")


@dataclass(frozen=True)
class BackendParams:
    """The vehicle simulator (``[backend]``): the built-in physics or an FMU (see
    docs/cosim.md). The control step ``integrator.dt_control_s`` must be a whole number of
    communication steps, and a communication step a whole number of the FMU's own steps."""

    kind: str = param("builtin", doc="builtin | fmu", choices=("builtin", "fmu"))
    fmu_path: str = param("", doc="the FMU file (relative to the working directory)")
    fmu_step_s: float = param(math.nan, 0.0, 100.0, "the FMU's own step (nan: its "
                              "DefaultExperiment stepSize, or unchecked)", lo_open=True)
    communication_step_s: float = param(math.nan, 0.0, 100.0, "doStep size (nan: the "
                                        "control step)", lo_open=True)
    step_timeout_s: float = param(10.0, 0.0, 3600.0, "a control step taking longer is a hang",
                                  lo_open=True)
    load_timeout_s: float = param(120.0, 0.0, 3600.0, "starting the worker process and "
                                  "instantiating the FMU", lo_open=True)
    init_timeout_s: float = param(60.0, 0.0, 3600.0, "initialising the FMU at each reset "
                                  "(and its first step after a restart)", lo_open=True)
    max_failed_resets: int = param(3, 1, 1000, "consecutive episodes that cannot start "
                                   "before the run stops with SimulationError")
    max_speed_mps: float = param(50.0, 0.0, 1e4, "a larger |speed| (or position jump) from "
                                 "the FMU is implausible: sim_error", lo_open=True)
    check_units: bool = param(True, doc="reject declared units that do not match")
    spin_us: float = param(200.0, 0.0, 1e6, "busy-wait this long for a reply before "
                           "sleeping (0: always sleep; lower CPU, higher latency)")
    memory_limit_mb: float = param(4096.0, 0.0, 1e7, "a worker whose resident memory grows "
                                   "beyond this (MiB) is flagged like a crash and restarted "
                                   "(0: no limit)")
    freeze_steps: int = param(200, 0, 10_000_000, "this many control steps in a row with every "
                              "output bit-identical while |speed| > freeze_speed_mps is a "
                              "frozen FMU: sim_error (0: off)")
    freeze_speed_mps: float = param(0.01, 0.0, 1e4, "the speed above which outputs must change")
    max_failed_episodes: int = param(20, 1, 1_000_000, "consecutive episodes ending in a "
                                     "simulator failure before the run stops with "
                                     "SimulationError")
    mapping: MappingParams = dataclasses.field(default_factory=MappingParams,
                                               metadata={"doc": "variable roles"})
    parameters: dict[str, Any] = param({}, doc="FMU parameters set before initialisation")
    start_values: dict[str, Any] = param({}, doc="start values set before initialisation")

    def validate(self, where: str) -> None:
        _scalars(f"{where}.parameters", self.parameters)
        _scalars(f"{where}.start_values", self.start_values)

    def check_start(self, position: tuple[str, float], speed: tuple[str, float]) -> None:
        """An FMU starts where the task resets it: a start ``position`` or ``speed`` other than
        0 needs the FMU variable that sets it (``mapping.position_start`` / ``speed_start``).
        Each is ``(the field that sets it, its value)``, given by the caller: the reset belongs
        to the task above this layer. Nothing to check for the built-in physics."""
        if self.kind == "builtin":
            return
        for (where, value), var, key in (
                (position, self.mapping.position_start, "position_start"),
                (speed, self.mapping.speed_start, "speed_start")):
            if not var and value != 0.0:
                raise ConfigError(f"{where} = {value:g} needs backend.mapping.{key}: the FMU "
                                  "variable that sets it (the FMU must start there).")
