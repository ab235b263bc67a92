"""The track as data: consecutive sections with curve radius, superelevation, grade and limit.

A track is a list of sections laid end to end from position 0. ``radius_m = 0`` means straight
track. Grades are in per mille, positive uphill in the direction of travel (+x). The compiled
core reads the track bundle of :meth:`Track.bundle`: a record array of ``TRACK_DTYPE``, one row
per section, read by name (``track[i].start``, or the column ``track["limit"]`` in Python).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from minerail.errors import ConfigError
from minerail.records import build, param

# One record per section; the last two fields are derived: sin and cos of the grade angle.
TRACK_DTYPE = np.dtype([("start", np.float64), ("end", np.float64), ("radius", np.float64),
                        ("superelevation", np.float64), ("grade", np.float64),
                        ("limit", np.float64), ("sin", np.float64), ("cos", np.float64)],
                       align=True)

MIN_RADIUS_M = 4.0  # paper Table 1: minimum curve radius of the CTY1.5/6


@dataclass(frozen=True)
class Section:
    """One stretch of track."""

    length_m: float = param(50.0, 0.0, 1.0e5, "section length", lo_open=True)
    radius_m: float = param(0.0, 0.0, 1.0e6, "curve radius; 0 for straight track")
    superelevation_m: float = param(0.0, 0.0, 0.2, "cant of the outer rail")
    grade_permille: float = param(0.0, -100.0, 100.0, "grade, positive uphill along +x")
    speed_limit_mps: float = param(2.83, 0.0, 20.0, "speed limit", lo_open=True)
    name: str = param("", doc="optional label")

    def validate(self, where: str) -> None:
        if 0.0 < self.radius_m < MIN_RADIUS_M:
            raise ConfigError(
                f"{where}.radius_m = {self.radius_m} is below the locomotive's minimum curve "
                f"radius; allowed 0 (straight) or >= {MIN_RADIUS_M} m."
            )

    @property
    def is_curve(self) -> bool:
        return self.radius_m > 0.0


@dataclass(frozen=True)
class Track:
    """Sections from position 0 to the destination at the end of the last one."""

    sections: tuple[Section, ...] = field(default_factory=tuple)
    name: str = "custom"

    @property
    def length_m(self) -> float:
        return float(sum(s.length_m for s in self.sections))

    @property
    def bounds_m(self) -> np.ndarray:
        """Section boundaries, ``len(sections) + 1`` entries starting at 0."""
        return np.concatenate([[0.0], np.cumsum([s.length_m for s in self.sections])])

    def bundle(self) -> np.ndarray:
        """The track bundle: a record array of ``TRACK_DTYPE``, one row per section (start,
        end, radius, superelevation, grade in per mille, speed limit, sin and cos of the
        grade angle)."""
        arr = np.zeros(len(self.sections), TRACK_DTYPE)
        b = self.bounds_m
        for i, s in enumerate(self.sections):
            theta = np.arctan(s.grade_permille * 1e-3)
            arr[i] = (b[i], b[i + 1], s.radius_m, s.superelevation_m, s.grade_permille,
                      s.speed_limit_mps, np.sin(theta), np.cos(theta))
        return arr

    def section_at(self, position_m: float) -> int:
        b = self.bounds_m
        return int(np.clip(np.searchsorted(b, position_m, side="right") - 1, 0,
                           len(self.sections) - 1))

    @staticmethod
    def from_mapping(data: dict, where: str = "track", name: str = "custom") -> Track:
        data = dict(data)
        sections = data.pop("sections", None)
        name = data.pop("name", name)
        if data:
            raise ConfigError(
                f"unknown key {where}.{sorted(data)[0]}; allowed keys in [{where}] are: "
                "name, sections."
            )
        if not isinstance(sections, list) or not sections:
            raise ConfigError(
                f"{where}.sections must be a non-empty list of [[{where}.sections]] tables."
            )
        built = []
        for i, sec in enumerate(sections):
            if not isinstance(sec, dict):
                raise ConfigError(f"{where}.sections[{i}] must be a table of keys.")
            built.append(build(Section, sec, f"{where}.sections[{i}]"))
        return Track(sections=tuple(built), name=str(name))

    def to_mapping(self) -> dict:
        from dataclasses import asdict

        return {"name": self.name, "sections": [asdict(s) for s in self.sections]}
