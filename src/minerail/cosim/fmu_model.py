"""The built-in locomotive as an FMI 2.0 co-simulation slave (built into an FMU by pythonfmu).

``minerail fmu export`` packs this file, the physics parameters of a config (as JSON in the
FMU's resources) and the minerail sources into an FMU. Its ``do_step`` calls the one compiled
step, :func:`minerail.physics.dynamics.advance`, with as many physics substeps of
``physics_step_s`` as fit in the communication step, so the FMU reproduces the built-in backend.

Variables (SI units, declared in the model description):

================  ==========  ============================================================
name              causality   meaning
================  ==========  ============================================================
torque_nm         input       motor torque per axle, N.m (both axles)
brake_nm          input       hydraulic brake torque command per axle, N.m (>= 0)
mu0               parameter   static friction coefficient of Polach's model
position0_m       parameter   position at initialisation, m
speed0_mps        parameter   speed at initialisation, m/s (rolling without slip)
physics_step_s    parameter   the FMU's own (physics) step, s
time_s            output      simulated time, s
position_m        output      position along the track, m
speed_mps         output      body speed, m/s
omega1_radps ...  output      wheelset speeds, creeps, creep forces, power, energy, flags
================  ==========  ============================================================

The host needs Python with numpy and numba; pythonfmu embeds the host's Python (on Linux a
non-Python host must preload ``libpython3.X.so``).
"""

from __future__ import annotations

import json
import math
import os
import sys
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real

CONFIG_FILE = "minerail_physics.json"
SOURCES_FILE = "minerail_sources.json"  # written by minerail.cosim.export.build_jit_cache

# (FMU name, state field, unit); the state indices come from minerail.physics.dynamics
OUTPUTS = (
    ("time_s", "time_s", "s"),
    ("position_m", "position_m", "m"),
    ("speed_mps", "speed_mps", "m/s"),
    ("omega1_radps", "omega1_radps", "rad/s"),
    ("omega2_radps", "omega2_radps", "rad/s"),
    ("creep1", "creep1", ""),
    ("creep2", "creep2", ""),
    ("creep_force1_n", "creep_force1_n", "N"),
    ("creep_force2_n", "creep_force2_n", "N"),
    ("traction_power_w", "traction_power_w", "W"),
    ("traction_energy_j", "traction_energy_j", "J"),
    ("spin", "spin", ""),
    ("slide", "slide", ""),
)
UNITS = {
    "torque_nm": "N.m",
    "brake_nm": "N.m",
    "position0_m": "m",
    "speed0_mps": "m/s",
    "physics_step_s": "s",
    **{name: unit for name, _, unit in OUTPUTS if unit},
}
# base-unit exponents (kg, m, s, rad) of each unit, for the UnitDefinitions block
BASE_UNITS = {"N.m": (1, 2, -2, 0), "m": (0, 1, 0, 0), "m/s": (0, 1, -1, 0), "s": (0, 0, 1, 0),
              "rad/s": (0, 0, -1, 1), "N": (1, 1, -2, 0), "W": (1, 2, -3, 0), "J": (1, 2, -2, 0)}


def _find_resources(resources: str | None) -> str:
    """The FMU's resources folder (pythonfmu passes a path; some hosts pass a file URI)."""
    if resources and resources.startswith("file:"):
        from urllib.parse import unquote, urlparse

        resources = unquote(urlparse(resources).path)
    return resources or os.path.dirname(os.path.abspath(__file__))


def _restore_source_times(resources: str) -> None:
    """Give the bundled sources back the modification times they had when the FMU was
    exported (unzipping sets them to now), so numba finds the machine code shipped in their
    ``__pycache__`` instead of compiling again (see minerail.cosim.export)."""
    path = os.path.join(resources, SOURCES_FILE)
    try:
        with open(path) as fh:
            table = json.load(fh)
    except (OSError, ValueError):
        return
    root = os.path.join(resources, "minerail")
    for rel, (mtime_ns, size) in table.items():
        f = os.path.join(root, rel)
        try:
            if os.path.getsize(f) == size:
                os.utime(f, ns=(int(mtime_ns), int(mtime_ns)))
        except (OSError, TypeError, ValueError):
            pass


def _import_dynamics(resources: str):
    """:mod:`minerail.physics.dynamics`, from the bundled sources with the machine code shipped
    beside them whatever the host's ``NUMBA_CACHE_DIR``: numba would otherwise look for (and
    write) its cache there only, miss, and compile the physics again (a minute). numba reads
    the variable when it is imported and picks a function's cache folder when the function is
    decorated, so both are covered: the variable is hidden while numba and the physics are
    imported, and the setting of a numba the host imported already is blanked meanwhile. A
    minerail the host has installed (found first) keeps the host's settings.

    The (empty) physics package is imported first, to see where minerail comes from; that
    imports no numba (minerail's ``__init__`` checks the stamp of the numba cache and
    registers the environments)."""
    imported = "minerail" in sys.modules
    import minerail.physics as package

    bundled = not imported and package.__file__ is not None \
        and os.path.abspath(package.__file__).startswith(os.path.abspath(resources) + os.sep)
    if not bundled:
        from minerail.physics import dynamics

        return dynamics
    saved = os.environ.pop("NUMBA_CACHE_DIR", None)
    try:
        from numba.core import config as numba_config

        before = numba_config.CACHE_DIR
        numba_config.CACHE_DIR = ""
        try:
            from minerail.physics import dynamics, params, track  # noqa: F401 - all it compiles
        finally:
            numba_config.CACHE_DIR = before
    finally:
        if saved is not None:
            os.environ["NUMBA_CACHE_DIR"] = saved
    return dynamics


class MinerailLocomotive(Fmi2Slave):
    """The CTY1.5/6 locomotive of minerail: 1-D body, two wheelsets, Polach adhesion."""

    author = "minerail"
    description = "CTY1.5/6 mining electric locomotive (minerail built-in physics)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        resources = _find_resources(self.resources)
        _restore_source_times(resources)
        if resources not in sys.path:  # the bundled minerail sources, if not installed
            sys.path.append(resources)
        dynamics = self._dyn = _import_dynamics(resources)
        with open(os.path.join(resources, CONFIG_FILE)) as fh:
            self._physics = json.load(fh)
        integ = self._physics.get("integrator", {})
        self.torque_nm = 0.0
        self.brake_nm = 0.0
        self.mu0 = float(self._physics.get("adhesion", {}).get("mu0", 0.4))
        self.position0_m = 0.0
        self.speed0_mps = 0.0
        self.physics_step_s = float(integ.get("dt_physics_s", 0.001))
        self._build()
        self._reset_state()
        # load the compiled step now (from numba's cache), not in the first doStep
        dynamics.advance(self._state.copy(), self._p, self._adh, self._track_array, 0.0, 0.0,
                         1, self.physics_step_s)
        for name, _ in (("torque_nm", 0), ("brake_nm", 0)):
            self.register_variable(Real(name, causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous))
        for name in ("mu0", "position0_m", "speed0_mps", "physics_step_s"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        for name, field, _ in OUTPUTS:
            index = dynamics.STATE_FIELDS.index(field)
            self.register_variable(Real(
                name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.calculated,
                getter=lambda i=index: float(self._state[i])))

    def _build(self) -> None:
        from minerail.physics.params import AdhesionParams, ConsistParams, VehicleParams
        from minerail.physics.track import Track
        from minerail.records import build

        ph = self._physics
        self._vehicle = build(VehicleParams, ph.get("vehicle"), "vehicle")
        self._adhesion = build(AdhesionParams, ph.get("adhesion"), "adhesion")
        self._track = Track.from_mapping(ph["track"], "track")
        self._consist = build(ConsistParams, ph.get("consist"), "consist")
        self._p = self._vehicle.bundle(self._consist)
        self._track_array = self._track.bundle()

    def _reset_state(self) -> None:
        self._adh = self._adhesion.bundle(self.mu0)
        self._state = self._dyn.new_state()
        self._dyn.init_state(self._state, float(self.position0_m), float(self.speed0_mps),
                             self._vehicle.wheel_radius_m, self._track_array)

    def exit_initialization_mode(self):
        self._reset_state()

    def do_step(self, current_time: float, step_size: float) -> bool:
        dt = float(self.physics_step_s)
        if not (dt > 0.0 and step_size > 0.0):
            return False
        n = int(round(step_size / dt))
        if n < 1 or abs(n * dt - step_size) > 1e-9 * max(1.0, step_size):
            self.log(f"communication step {step_size} is not a multiple of physics_step_s {dt}")
            return False
        ok = self._dyn.advance(self._state, self._p, self._adh, self._track_array,
                               float(self.torque_nm), float(self.brake_nm), n, dt)
        return bool(ok) and math.isfinite(self._state[1])

    def to_xml(self, model_options=None) -> Element:
        """pythonfmu's description plus declared units (so hosts can check them)."""
        root = super().to_xml(model_options or {})
        used = sorted(set(UNITS.values()))
        defs = Element("UnitDefinitions")
        for unit in used:
            u = SubElement(defs, "Unit", {"name": unit})
            kg, m, s, rad = BASE_UNITS[unit]
            attrs = {k: str(v) for k, v in (("kg", kg), ("m", m), ("s", s), ("rad", rad)) if v}
            SubElement(u, "BaseUnit", attrs)
        children = list(root)
        cosim = next(i for i, c in enumerate(children) if c.tag == "CoSimulation")
        root.insert(cosim + 1, defs)
        de = root.find("DefaultExperiment")
        if de is None:
            de = Element("DefaultExperiment")
            mv = next(i for i, c in enumerate(list(root)) if c.tag == "ModelVariables")
            root.insert(mv, de)
        de.set("stepSize", repr(float(self.physics_step_s)))
        for sv in root.iter("ScalarVariable"):
            var_unit = UNITS.get(sv.get("name", ""))
            real = sv.find("Real")
            if var_unit and real is not None:
                real.set("unit", var_unit)
        return root
