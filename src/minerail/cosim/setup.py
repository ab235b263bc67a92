"""What the co-simulation layer reads of a scenario: the typed view it declares for itself.

Functions of the co-simulation that open or check a backend (:func:`minerail.cosim.validate.
plan_from_config`, :meth:`minerail.cosim.fmu.FMUBackend.from_config`,
:func:`minerail.cosim.backend.backend_from_config`) take a :class:`CosimSetup`: the physics'
sections (:class:`~minerail.physics.setup.PhysicsSetup`; the control step is
``integrator.dt_control_s``) plus the ``[backend]`` table. The FMU export needs the physics
only and takes a :class:`~minerail.physics.setup.PhysicsSetup`. :class:`minerail.config.Config`
is one; the co-simulation never imports it, nor reads the control task's tables above it.
"""

from __future__ import annotations

from typing import Protocol

from minerail.cosim.params import BackendParams
from minerail.physics.setup import PhysicsSetup


class CosimSetup(PhysicsSetup, Protocol):
    """The sections a co-simulation function may read: the physics' and the backend."""

    @property
    def backend(self) -> BackendParams: ...
