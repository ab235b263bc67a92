"""An FMI 3.0 co-simulation test FMU (pythonfmu3) around minerail's compiled step.

Built by tests/test_cosim.py into a temporary folder with the physics JSON of a config in its
resources; it checks the FMI 3.0 path of the worker (fmi3SetFloat64, fmi3DoStep, ...).
Variable names differ from the FMI 2.0 export on purpose (``tau``, ``x``, ``v``), so that
the test exercises a non-default mapping.
"""

import json
import os
import sys

from pythonfmu3 import Float64, Fmi3Causality, Fmi3Slave, Fmi3Variability


class MinerailLocomotive3(Fmi3Slave):
    """minerail's locomotive, FMI 3.0."""

    description = "minerail locomotive (FMI 3.0 test FMU)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        res = self.resources or os.path.dirname(os.path.abspath(__file__))
        if res not in sys.path:
            sys.path.append(res)
        from minerail.physics import dynamics
        from minerail.physics.params import AdhesionParams, VehicleParams
        from minerail.physics.track import Track
        from minerail.records import build

        with open(os.path.join(res, "minerail_physics.json")) as fh:
            ph = json.load(fh)
        self._dyn = dynamics
        self._vehicle = build(VehicleParams, ph.get("vehicle"), "vehicle")
        self._adhesion = build(AdhesionParams, ph.get("adhesion"), "adhesion")
        self._p = self._vehicle.bundle()
        self._track = Track.from_mapping(ph["track"], "track").bundle()
        self.time = 0.0
        self.tau = 0.0
        self.mu = 0.4
        self.x0 = 0.0
        self.v0 = 0.0
        self.h_phys = float(ph.get("integrator", {}).get("dt_physics_s", 0.001))
        self._state = dynamics.new_state()
        self._init()
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("tau", causality=Fmi3Causality.input,
                                       variability=Fmi3Variability.continuous))
        for name in ("mu", "x0", "v0", "h_phys"):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.fixed))
        for name, index in (("x", dynamics.S_X), ("v", dynamics.S_V)):
            self.register_variable(Float64(name, causality=Fmi3Causality.output,
                                           variability=Fmi3Variability.continuous,
                                           getter=lambda i=index: float(self._state[i])))

    def _init(self):
        self._adh = self._adhesion.bundle(float(self.mu))
        self._dyn.init_state(self._state, float(self.x0), float(self.v0),
                             self._vehicle.wheel_radius_m, self._track)

    def exit_initialization_mode(self):
        self._init()

    def do_step(self, current_time, step_size):
        n = int(round(step_size / self.h_phys))
        ok = self._dyn.advance(self._state, self._p, self._adh, self._track, float(self.tau),
                               0.0, n, self.h_phys)
        self.time = current_time + step_size
        return bool(ok)
