"""An FMU's model description checked against ``[backend]``, before any work starts.

:func:`plan_from_config` reads ``modelDescription.xml`` (FMPy, no FMU code runs), checks the FMI
version, co-simulation support, a binary for this platform, every mapped variable (exists,
causality, type, variability, unit) and the step sizes, and returns a :class:`Plan`: plain
value references, types and unit conversions that the worker process needs (JSON, no pickles).
Any problem is one :class:`~minerail.errors.ConfigError` naming the field, the variable and
what is allowed. :func:`check_backend` runs these checks when a scenario is loaded. Both read
a :class:`~minerail.cosim.setup.CosimSetup` (the physics' tables and ``[backend]``), never the
control task's.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import asdict, dataclass, field
from typing import Any

from minerail.cosim.setup import CosimSetup
from minerail.errors import ConfigError

REAL_TYPES = ("Real", "Float64", "Float32")
INT_TYPES = ("Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
             "Int64", "UInt64")

# SI dimensions (kg, m, s, A, K, mol, cd) of each role, and unit names we understand without a
# UnitDefinitions entry: name -> (dimensions, factor, offset), SI value = factor * value + offset
_TORQUE = (1, 2, -2, 0, 0, 0, 0)
_LENGTH = (0, 1, 0, 0, 0, 0, 0)
_SPEED = (0, 1, -1, 0, 0, 0, 0)
_TIME = (0, 0, 1, 0, 0, 0, 0)
_ONE = (0, 0, 0, 0, 0, 0, 0)
KNOWN_UNITS: dict[str, tuple[tuple[int, ...], float, float]] = {
    "N.m": (_TORQUE, 1.0, 0.0), "Nm": (_TORQUE, 1.0, 0.0), "N*m": (_TORQUE, 1.0, 0.0),
    "N·m": (_TORQUE, 1.0, 0.0), "kN.m": (_TORQUE, 1e3, 0.0), "kNm": (_TORQUE, 1e3, 0.0),
    "kN*m": (_TORQUE, 1e3, 0.0),
    "m": (_LENGTH, 1.0, 0.0), "mm": (_LENGTH, 1e-3, 0.0), "cm": (_LENGTH, 1e-2, 0.0),
    "km": (_LENGTH, 1e3, 0.0),
    "m/s": (_SPEED, 1.0, 0.0), "km/h": (_SPEED, 1.0 / 3.6, 0.0), "mm/s": (_SPEED, 1e-3, 0.0),
    "s": (_TIME, 1.0, 0.0), "ms": (_TIME, 1e-3, 0.0),
    "1": (_ONE, 1.0, 0.0), "": (_ONE, 1.0, 0.0),
}
ROLE_UNITS = {"torque": ("N.m", _TORQUE), "length": ("m", _LENGTH), "speed": ("m/s", _SPEED),
              "time": ("s", _TIME), "one": ("1", _ONE)}


@dataclass
class Var:
    """One mapped FMU variable: value reference, FMI type and SI conversion."""

    name: str
    vr: int
    type: str
    factor: float = 1.0
    offset: float = 0.0


@dataclass
class Plan:
    """What the worker needs to run the FMU, all plain data."""

    fmu_path: str
    fmi_version: str
    guid: str
    model_identifier: str
    model_name: str
    communication_step_s: float
    n_comm: int
    control_dt_s: float
    fmu_step_s: float
    torque: list[Var]
    brake: list[Var]
    position: Var
    speed: Var
    others: dict[str, Var] = field(default_factory=dict)
    mu0: Var | None = None
    position_start: Var | None = None
    speed_start: Var | None = None
    fmu_step: Var | None = None
    settings: list[tuple[Var, Any]] = field(default_factory=list)  # parameters, start values

    def to_json(self) -> dict:
        return asdict(self)

    @property
    def output_vars(self) -> list[Var]:
        return [self.position, self.speed, *self.others.values()]


def _require_fmpy():
    try:
        import fmpy  # noqa: F401
        from fmpy import read_model_description
    except ImportError:  # pragma: no cover - depends on the environment
        raise ConfigError("backend.kind = \"fmu\" needs FMPy: pip install 'minerail[fmu]'.") \
            from None
    return read_model_description


def read_description(path: str, where: str = "backend.fmu_path"):
    """The parsed model description of the FMU at ``path`` (ConfigError if unusable)."""
    import zipfile

    read_model_description = _require_fmpy()
    if not os.path.isfile(path):
        raise ConfigError(f"{where} = {path!r}: no such file ({os.path.abspath(path)}).")
    if not zipfile.is_zipfile(path):
        raise ConfigError(f"{where} = {path!r} is not an FMU (not a ZIP archive).")
    try:
        return read_model_description(path, validate=True)
    except KeyError:
        raise ConfigError(f"{where} = {path!r} has no modelDescription.xml.") from None
    except Exception as exc:  # FMPy's ValidationError, lxml's XMLSyntaxError, ...
        text = " ".join(str(exc).split())[:400]
        raise ConfigError(f"{where} = {path!r}: invalid modelDescription.xml ({text}).") \
            from None


def _variables(md) -> dict[str, Any]:
    return {v.name: v for v in md.modelVariables}


def _closest(name: str, candidates: list[str], n: int = 8) -> str:
    import difflib

    near = difflib.get_close_matches(name, candidates, n=3, cutoff=0.5)
    shown = near or candidates[:n]
    more = "" if near or len(candidates) <= n else f" (and {len(candidates) - n} more)"
    return ", ".join(shown) + more if shown else "none"


class _Checker:
    def __init__(self, md, check_units: bool):
        self.md = md
        self.vars = _variables(md)
        self.check_units = check_units
        self.units = {u.name: u for u in md.unitDefinitions}

    def names(self, causalities: tuple[str, ...]) -> list[str]:
        return [n for n, v in self.vars.items() if v.causality in causalities]

    def unit_of(self, v) -> str | None:
        unit = v.unit
        if unit is None and v.declaredType is not None:
            unit = v.declaredType.unit
        return unit

    def conversion(self, where: str, v, role: str) -> tuple[float, float]:
        unit = self.unit_of(v)
        si_name, dims = ROLE_UNITS[role]
        if unit is None or not self.check_units:
            return 1.0, 0.0
        base = self.units.get(unit)
        if base is not None and base.baseUnit is not None:
            b = base.baseUnit
            got: tuple[int, ...] = (b.kg, b.m, b.s, b.A, b.K, b.mol, b.cd)
            factor, offset = b.factor, b.offset
        elif unit in KNOWN_UNITS:
            got, factor, offset = KNOWN_UNITS[unit]
        else:
            raise ConfigError(
                f"{where}: variable {v.name!r} has unit {unit!r}, which the FMU does not define "
                f"in UnitDefinitions and minerail does not know; expected {si_name} (or set "
                f"backend.check_units = false).")
        if tuple(got) != dims:
            allowed = ", ".join(k for k, (d, _, _) in KNOWN_UNITS.items() if d == dims and k)
            raise ConfigError(
                f"{where}: variable {v.name!r} has unit {unit!r}, which does not match its role; "
                f"allowed units: {allowed or si_name}.")
        return float(factor), float(offset)

    def var(self, where: str, name: str, causalities: tuple[str, ...], role: str | None,
            real: bool = True, settable_start: bool = False) -> Var:
        v = self.vars.get(name)
        if v is None:
            choices = self.names(causalities)
            raise ConfigError(
                f"{where} = {name!r}: the FMU has no variable of that name; its "
                f"{'/'.join(causalities)} variables are: {_closest(name, choices)}.")
        ok_causality = v.causality in causalities
        if settable_start and not ok_causality:
            ok_causality = (v.initial in ("exact", "approx") and v.variability != "constant"
                            and v.causality not in ("independent", "calculatedParameter"))
        if not ok_causality:
            choices = self.names(causalities)
            extra = " or a variable with initial exact/approx" if settable_start else ""
            raise ConfigError(
                f"{where} = {name!r} has causality {v.causality!r}; allowed: "
                f"{' or '.join(causalities)}{extra} (e.g. {_closest(name, choices)}).")
        if "input" in causalities and v.causality == "input" and v.variability in (
                "constant", "fixed", "tunable"):
            raise ConfigError(f"{where} = {name!r} has variability {v.variability!r}; an input "
                              "stepped every communication step must be continuous or discrete.")
        if real and v.type not in ("Real", "Float64"):
            raise ConfigError(f"{where} = {name!r} is of type {v.type}; allowed: a real of "
                              "double precision (Real in FMI 2.0, Float64 in FMI 3.0).")
        factor, offset = self.conversion(where, v, role) if role else (1.0, 0.0)
        return Var(name=v.name, vr=int(v.valueReference), type=v.type, factor=factor,
                   offset=offset)

    def setting(self, where: str, name: str, value: Any, parameter: bool) -> tuple[Var, Any]:
        causalities = ("parameter",) if parameter else ("parameter", "input")
        var = self.var(where, name, causalities, None, real=False,
                       settable_start=not parameter)
        v = self.vars[name]
        if parameter and v.variability not in ("fixed", "tunable"):
            raise ConfigError(f"{where}: parameter {name!r} has variability {v.variability!r}; "
                              "only fixed or tunable parameters can be set.")
        t = v.type
        if t in REAL_TYPES and isinstance(value, int | float) and not isinstance(value, bool):
            return var, float(value)
        if t in INT_TYPES and isinstance(value, int) and not isinstance(value, bool):
            return var, int(value)
        if t == "Boolean" and isinstance(value, bool):
            return var, bool(value)
        if t == "String" and isinstance(value, str):
            return var, value
        want = {"Boolean": "true or false", "String": "a string"}.get(
            t, "a whole number" if t in INT_TYPES else "a number")
        if t not in (*REAL_TYPES, *INT_TYPES, "Boolean", "String"):
            raise ConfigError(f"{where}: variable {name!r} is of type {t}, which minerail "
                              "cannot set; allowed: real, integer, boolean or string variables.")
        raise ConfigError(f"{where} = {value!r}: variable {name!r} is of type {t}; give {want}.")


def _multiple(a: float, b: float) -> int | None:
    """``a / b`` if it is a whole number (to 1e-9 relative), else None."""
    n = round(a / b)
    if n >= 1 and abs(n * b - a) <= 1e-9 * max(a, b):
        return int(n)
    return None


def _platform_binary(path: str, md) -> None:
    import zipfile

    from fmpy import platform, platform_tuple

    ident = md.coSimulation.modelIdentifier
    folder = platform if md.fmiVersion.startswith("2") else platform_tuple
    ext = {"linux": ".so", "darwin": ".dylib", "win32": ".dll"}.get(sys.platform, ".so")
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
    want = f"binaries/{folder}/{ident}{ext}"
    if want not in names:
        have = sorted({n.split("/")[1] for n in names
                       if n.startswith("binaries/") and n.count("/") >= 2 and n.split("/")[1]})
        raise ConfigError(
            f"backend.fmu_path = {path!r} has no binary for this platform ({want}); it has "
            f"binaries for: {', '.join(have) or 'none'}. Export it for {folder}, or as C "
            "source and compile it.")


def plan_from_config(cfg: CosimSetup) -> Plan:
    """Validate ``cfg.backend`` (kind = fmu) against its FMU and the control step
    ``cfg.integrator.dt_control_s``; the worker's plan."""
    b = cfg.backend
    ctrl = cfg.integrator.dt_control_s
    path = b.fmu_path
    md = read_description(path)
    version = md.fmiVersion or "?"
    if not (version.startswith("2.") or version.startswith("3.")):
        raise ConfigError(f"backend.fmu_path = {path!r} is FMI {version}; allowed: FMI 2.0 or "
                          "3.0 co-simulation FMUs.")
    if md.coSimulation is None:
        raise ConfigError(f"backend.fmu_path = {path!r} supports Model Exchange only; minerail "
                          "needs a Co-Simulation FMU (export it with a solver, 'co-simulation' "
                          "in the exporting tool).")
    _platform_binary(path, md)

    comm = b.communication_step_s if math.isfinite(b.communication_step_s) else ctrl
    n_comm = _multiple(ctrl, comm)
    if n_comm is None:
        raise ConfigError(
            f"the control step integrator.dt_control_s = {ctrl:g} s is not an integer multiple "
            f"of backend.communication_step_s = {comm:g} s; allowed: {ctrl:g} s divided by a "
            f"whole number (e.g. {ctrl:g}, {ctrl / 2:g}, {ctrl / 10:g}).")
    fmu_step = b.fmu_step_s
    where_step = "backend.fmu_step_s"
    if not math.isfinite(fmu_step):
        fixed = getattr(md.coSimulation, "fixedInternalStepSize", None)
        de = md.defaultExperiment
        if fixed:
            fmu_step, where_step = float(fixed), "the FMU's fixedInternalStepSize"
        elif de is not None and de.stepSize:
            fmu_step, where_step = float(de.stepSize), "the FMU's DefaultExperiment stepSize"
    if math.isfinite(fmu_step) and _multiple(comm, fmu_step) is None:
        raise ConfigError(
            f"backend.communication_step_s = {comm:g} s is not an integer multiple of "
            f"{where_step} = {fmu_step:g} s; allowed: a whole number of FMU steps.")
    if (not getattr(md.coSimulation, "canHandleVariableCommunicationStepSize", True)
            and md.defaultExperiment is not None and md.defaultExperiment.stepSize
            and _multiple(comm, float(md.defaultExperiment.stepSize)) != 1):
        raise ConfigError(
            f"the FMU cannot vary its communication step and expects "
            f"{md.defaultExperiment.stepSize} s; set backend.communication_step_s to it.")

    ck = _Checker(md, b.check_units)
    m = b.mapping
    w = "backend.mapping"
    outs = ("output",)
    plan = Plan(
        fmu_path=os.path.abspath(path), fmi_version=version,
        guid=md.guid or md.instantiationToken or "",
        model_identifier=md.coSimulation.modelIdentifier, model_name=md.modelName or "",
        communication_step_s=comm, n_comm=n_comm, control_dt_s=ctrl,
        fmu_step_s=fmu_step if math.isfinite(fmu_step) else 0.0,
        torque=[ck.var(f"{w}.torque_inputs", n, ("input",), "torque") for n in m.torque_inputs],
        brake=[ck.var(f"{w}.brake_inputs", n, ("input",), "torque") for n in m.brake_inputs],
        position=ck.var(f"{w}.position_output", m.position_output, outs, "length"),
        speed=ck.var(f"{w}.speed_output", m.speed_output, outs, "speed"),
        others={label: ck.var(f"{w}.others.{label}", n, ("output", "local"), None)
                for label, n in m.others.items()},
    )
    if m.mu0_parameter:
        plan.mu0 = ck.var(f"{w}.mu0_parameter", m.mu0_parameter, ("parameter", "input"), "one")
    if m.position_start:
        plan.position_start = ck.var(f"{w}.position_start", m.position_start, ("parameter",),
                                     "length", settable_start=True)
    if m.speed_start:
        plan.speed_start = ck.var(f"{w}.speed_start", m.speed_start, ("parameter",), "speed",
                                  settable_start=True)
    if m.fmu_step_parameter:
        if not math.isfinite(b.fmu_step_s):
            plan.fmu_step = None  # nothing to set: the FMU keeps its own step
        else:
            plan.fmu_step = ck.var(f"{w}.fmu_step_parameter", m.fmu_step_parameter,
                                   ("parameter",), "time")
    for name, value in b.parameters.items():
        plan.settings.append(ck.setting(f"backend.parameters.{name}", name, value, True))
    for name, value in b.start_values.items():
        plan.settings.append(ck.setting(f"backend.start_values.{name}", name, value, False))
    return plan


def check_backend(cfg: CosimSetup) -> None:
    """The ``[backend]`` table against the scenario's control step and, for an FMU, the FMU's
    model description against the mapping: one ConfigError naming the field, before any work
    starts (the configuration runs it when a scenario is loaded). Whether the FMU can start
    where the task resets it is :meth:`~minerail.cosim.params.BackendParams.check_start`."""
    b = cfg.backend
    if b.kind == "builtin":
        return
    if not b.fmu_path:
        raise ConfigError("backend.fmu_path must name the FMU file when backend.kind = "
                          "\"fmu\".")
    plan_from_config(cfg)
