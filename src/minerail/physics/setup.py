"""What the physics reads of a scenario: the typed view the physics layer declares for itself.

Functions of the physics that build a vehicle from a scenario (:meth:`Locomotive.from_config`,
:func:`minerail.physics.braking.braking_distance`, ...) take a :class:`PhysicsSetup`: any object
with these typed sections. :class:`minerail.config.Config` is one (it composes the layers'
parameters, docs/model.md section 4); the physics never imports it, so the configuration sits
above the layers that use it (README, Layout).
"""

from __future__ import annotations

from typing import Protocol

from minerail.physics.params import (
    AdhesionParams,
    ConsistParams,
    IntegratorParams,
    VehicleParams,
)
from minerail.physics.track import Track


class PhysicsSetup(Protocol):
    """The sections a physics function may read: the name of the scenario (for labels), the
    vehicle, the consist behind it, the adhesion, the integrator and the track."""

    @property
    def name(self) -> str: ...

    @property
    def vehicle(self) -> VehicleParams: ...

    @property
    def consist(self) -> ConsistParams: ...

    @property
    def adhesion(self) -> AdhesionParams: ...

    @property
    def integrator(self) -> IntegratorParams: ...

    @property
    def track(self) -> Track: ...
