"""The resolved configuration of a run: presets, TOML files and ``--set key=value`` overrides.

A scenario file (``configs/*.toml``) has tables ``[vehicle]``, ``[adhesion]``, ``[integrator]``,
``[track]`` (with ``[[track.sections]]``), ``[mdp]``, ``[reward]``, ``[scenario]``,
``[training]`` and ``[backend]``. Every table is optional and defaults to the paper's values;
unknown keys are rejected by name. A file may start from another preset with ``base = "paper"``.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from minerail.errors import ConfigError
from minerail.physics.params import (
    AdhesionParams,
    ConsistParams,
    IntegratorParams,
    VehicleParams,
)
from minerail.physics.track import Track
from minerail.records import build

SECTION_TYPES: dict[str, type] = {
    "vehicle": VehicleParams,
    "adhesion": AdhesionParams,
    "integrator": IntegratorParams,
    "consist": ConsistParams,
}


def _extra_sections() -> dict[str, type]:
    """Tables defined by higher layers (the MDP, scenarios, training, co-simulation), imported
    here lazily so that the physics can be used alone. Add a new table here."""
    from minerail.control.task import MDPParams, RewardParams
    from minerail.cosim.backend import BackendParams
    from minerail.experiments.settings import TrainingParams
    from minerail.scenarios.obstacles import ScenarioParams

    return {"mdp": MDPParams, "reward": RewardParams, "scenario": ScenarioParams,
            "training": TrainingParams, "backend": BackendParams}


@dataclass(frozen=True)
class Config:
    """A whole scenario: every section built and validated."""

    name: str
    description: str
    track: Track
    sections: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)

    def __getattr__(self, item: str) -> Any:
        sections = object.__getattribute__(self, "sections")
        if item in sections:
            return sections[item]
        raise AttributeError(item)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for key, rec in self.sections.items():
            out[key] = dataclasses.asdict(rec)
        out["track"] = self.track.to_mapping()
        return out

    def hash(self) -> str:
        blob = json.dumps(self.to_dict(), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def replace(self, **overrides: Any) -> Config:
        """A new config with ``section.key`` overrides applied (validated like ``--set``)."""
        raw = copy.deepcopy(self.raw)
        for key, value in overrides.items():
            _set_path(raw, key.replace("__", "."), value)
        return from_mapping(raw, name=self.name)


def preset_names() -> list[str]:
    root = resources.files("minerail") / "configs"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _read_toml(path: Path, where: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{where}: file {str(path)!r} does not exist.") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: {str(path)!r} is not valid TOML ({exc}).") from None


def load_raw(source: str | Path, where: str = "--config") -> dict[str, Any]:
    """The merged mapping of a preset name or a TOML file (following ``base = ...``)."""
    text = str(source)
    if text.endswith(".toml") or "/" in text or Path(text).exists():
        data = _read_toml(Path(text), where)
        name = Path(text).stem
    else:
        if text not in preset_names():
            raise ConfigError(
                f"{where} = {text!r} is neither a TOML file nor a preset; presets are: "
                f"{', '.join(preset_names())}."
            )
        path = resources.files("minerail") / "configs" / f"{text}.toml"
        data = tomllib.loads(path.read_text())
        name = text
    base = data.pop("base", None)
    if base is not None:
        merged = load_raw(base, where=f"{where} base")
        merged.pop("name", None)
        _deep_merge(merged, data)
        data = merged
    data.setdefault("name", name)
    return data


def _deep_merge(into: dict, new: dict) -> None:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _deep_merge(into[k], v)
        else:
            into[k] = copy.deepcopy(v)


def _set_path(raw: dict, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = raw
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {dotted}: {p} is not a table.")
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` with the value read as TOML (numbers, booleans, strings, lists)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r} must look like section.key=value.")
    key, value = text.split("=", 1)
    key = key.strip()
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key, parsed


def from_mapping(raw: dict[str, Any], name: str | None = None) -> Config:
    raw = copy.deepcopy(raw)
    keep = copy.deepcopy(raw)
    name = str(raw.pop("name", name or "custom"))
    description = str(raw.pop("description", ""))
    track_raw = raw.pop("track", None)
    if track_raw is None:
        track_raw = load_raw("paper")["track"]
    track = Track.from_mapping(track_raw, "track", name=name)
    types = dict(SECTION_TYPES)
    types.update(_extra_sections())
    unknown = sorted(set(raw) - set(types))
    if unknown:
        allowed = ", ".join(["description", "track", *sorted(types)])
        raise ConfigError(f"unknown table [{unknown[0]}]; allowed tables are: {allowed}.")
    sections = {key: build(cls, raw.get(key), key) for key, cls in types.items()}
    cfg = Config(name=name, description=description, track=track, sections=sections, raw=keep)
    for rec in sections.values():
        check = getattr(rec, "check_against", None)
        if check is not None:
            check(cfg)
    return cfg


def load_config(
    source: str | Path | None = "paper", overrides: list[str] | tuple[str, ...] = ()
) -> Config:
    """Resolve a preset name or TOML file plus ``key=value`` overrides into a validated Config."""
    raw = load_raw(source if source is not None else "paper")
    for text in overrides:
        key, value = parse_override(text)
        _set_path(raw, key, value)
    return from_mapping(raw)


def track_from(source: str | Path) -> Track:
    """Only the track of a preset or TOML file (``--track``)."""
    raw = load_raw(source, where="--track")
    if "track" not in raw:
        raise ConfigError(f"--track {source!r} has no [track] table with [[track.sections]].")
    return Track.from_mapping(raw["track"], "track", name=str(raw.get("name", "custom")))
