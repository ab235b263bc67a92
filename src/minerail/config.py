"""The resolved configuration of a run: presets, TOML files and ``--set key=value`` overrides.

A scenario file (``configs/*.toml``) has tables ``[vehicle]``, ``[adhesion]``, ``[integrator]``,
``[consist]``, ``[track]`` (with ``[[track.sections]]``), ``[mdp]``, ``[reward]``,
``[scenario]``, ``[training]`` and ``[backend]``. Every table is optional and defaults to the
paper's values; unknown keys are rejected by name. A file may start from another preset with
``base = "paper"``.

The configuration sits above the layers whose parameters it composes (physics, scenarios,
co-simulation backends, the control task) and below the environments, agents, experiments and
commands that read it: each table is the typed record its layer defines, and a :class:`Config`
holds one of each as a typed field. A command resolves it once (:func:`resolve`, from
``--config`` and ``--set``) and passes the :class:`Config` down.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from minerail.control.task import MDPParams, RewardParams
from minerail.cosim.params import BackendParams
from minerail.cosim.validate import check_backend
from minerail.errors import ConfigError
from minerail.physics.params import (
    AdhesionParams,
    ConsistParams,
    IntegratorParams,
    VehicleParams,
)
from minerail.physics.track import Track
from minerail.records import build, param
from minerail.scenarios.obstacles import ScenarioParams

#: exploration schedules (docs/learning.md; the paper's eqs. 4 to 6 and two for comparison)
SCHEDULES = ("ieg", "linear", "constant", "exponential")
#: the training loops: the fused compiled loop, the Gymnasium env, or auto
TRAINING_PATHS = ("auto", "fused", "gym")


@dataclass(frozen=True)
class TrainingParams:
    """Tabular Q-learning settings (``[training]``, paper Table 5); the CLI's options override
    them."""

    schedule: str = param("ieg", choices=SCHEDULES, doc="exploration schedule (paper eqs. 4 "
                          "to 6; docs/learning.md)")
    episodes: int = param(500, 1, 10_000_000, "episodes per run (paper: 500)")
    seed: int = param(0, 0, 2**63 - 1, "run seed: scenarios and the agent's draws")
    alpha: float = param(0.2, 0.0, 1.0, "learning rate (paper: 0.2)", lo_open=True)
    gamma: float = param(0.8, 0.0, 1.0, "discount factor (paper: 0.8)")
    eps_initial: float = param(0.01, 0.0, 1.0, "paper's initial_epsilon (an exploitation "
                               "probability in our reading)")
    eps_final: float = param(1.0, 0.0, 1.0, "paper's final_epsilon")
    eps_constant_level: float = param(0.5, 0.0, 1.0, "constant schedule: g(x)")
    eps_decay_rate: float = param(5.0, 0.0, 1000.0, "exponential schedule: g = exp(-rate x)")
    bootstrap_on_terminal: bool = param(False, doc="bootstrap from the state after a "
                                        "termination too (off: Q(terminal) = 0)")
    extreme_reward: float = param(1e6, 0.0, 1e300, "a step reward beyond +-this marks the "
                                  "episode failed (Algorithm 2's extreme values)", lo_open=True)
    checkpoint_every: int = param(25, 0, 10_000_000, "episodes between checkpoints (0: only "
                                  "at the end)")
    trace_every: int = param(50, 0, 10_000_000, "keep the per-step trace of every Nth "
                             "episode (0: none)")
    trace_last: bool = param(True, doc="also keep the last episode's trace")
    path: str = param("auto", choices=TRAINING_PATHS, doc="fused compiled loop, Gymnasium "
                      "env, or auto (fused for the built-in backend)")


#: every table of a scenario file and the record it builds (the typed fields of Config)
SECTIONS: dict[str, type] = {
    "vehicle": VehicleParams,
    "adhesion": AdhesionParams,
    "integrator": IntegratorParams,
    "consist": ConsistParams,
    "mdp": MDPParams,
    "reward": RewardParams,
    "scenario": ScenarioParams,
    "training": TrainingParams,
    "backend": BackendParams,
}


@dataclass(frozen=True)
class Config:
    """A whole scenario: every table built and validated, each a typed field."""

    name: str
    description: str
    track: Track
    vehicle: VehicleParams
    adhesion: AdhesionParams
    integrator: IntegratorParams
    consist: ConsistParams
    mdp: MDPParams
    reward: RewardParams
    scenario: ScenarioParams
    training: TrainingParams
    backend: BackendParams
    raw: dict[str, Any] = field(default_factory=dict)

    @property
    def sections(self) -> dict[str, Any]:
        """The tables' records by table name (in :data:`SECTIONS` order)."""
        return {key: getattr(self, key) for key in SECTIONS}

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for key, rec in self.sections.items():
            out[key] = dataclasses.asdict(rec)
        out["track"] = self.track.to_mapping()
        return out

    def hash(self) -> str:
        blob = json.dumps(self.to_dict(), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def __eq__(self, other: object) -> bool:
        """The same tables, values and source mapping. The records' NaN fields ("derive it")
        count as equal, so that a Config equals its copy through pickle (a worker's); the
        dataclass' field-wise comparison would not (NaN != NaN)."""
        if not isinstance(other, Config):
            return NotImplemented

        def blob(c: Config) -> str:
            return json.dumps([c.to_dict(), c.raw], sort_keys=True, default=str)

        return self is other or blob(self) == blob(other)

    def replace(self, **overrides: Any) -> Config:
        """A new config with ``section.key`` overrides applied (validated like ``--set``)."""
        raw = copy.deepcopy(self.raw)
        for key, value in overrides.items():
            set_path(raw, key.replace("__", "."), value)
        return from_mapping(raw, name=self.name)

    def with_track(self, track: Mapping[str, Any]) -> Config:
        """A new config with the ``[track]`` table ``track`` (validated like a file's)."""
        raw = copy.deepcopy(self.raw)
        raw["track"] = copy.deepcopy(dict(track))
        return from_mapping(raw, name=self.name)


#: what :func:`resolve` accepts
ConfigSource = Config | str | Path | Mapping[str, Any] | None


def preset_names() -> list[str]:
    root = resources.files("minerail") / "configs"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _read_toml(path: Path, where: str) -> dict[str, Any]:
    if path.is_dir():
        raise ConfigError(f"{where}: {str(path)!r} is a folder; give a TOML file or a preset.")
    try:
        if path.exists() and not path.is_file():  # a FIFO or a device: read at most a bit
            raise ConfigError(f"{where}: {str(path)!r} is not a regular file.")
        with open(path, "rb") as fh:
            blob = fh.read(MAX_CONFIG_BYTES + 1)
        if len(blob) > MAX_CONFIG_BYTES:
            raise ConfigError(f"{where}: {str(path)!r} is larger than {MAX_CONFIG_BYTES:,} bytes; "
                              "a scenario file is a few kB.")
        return tomllib.loads(blob.decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{where}: file {str(path)!r} does not exist.") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ConfigError(f"{where}: {str(path)!r} is not valid TOML ({exc}).") from None
    except OSError as exc:
        raise ConfigError(f"{where}: {str(path)!r} cannot be read ({exc.strerror or exc}).") \
            from None


def load_raw(source: str | Path, where: str = "--config",
             _seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """The merged mapping of a preset name or a TOML file (following ``base = ...``)."""
    if not isinstance(source, str | Path):
        raise ConfigError(f"{where} = {source!r} must be a preset name or a TOML file name.")
    text = str(source)
    if not text.strip():
        raise ConfigError(f"{where} must not be empty; give a preset name or a TOML file.")
    if text in _seen or len(_seen) >= MAX_BASE_DEPTH:
        raise ConfigError(f"{where} = {text!r}: 'base' files refer to each other in a loop or "
                          f"nest deeper than {MAX_BASE_DEPTH}.")
    try:
        exists = Path(text).exists()
    except (OSError, ValueError):  # a name too long or with a NUL byte: not a file
        exists = False
    if text.endswith(".toml") or "/" in text or exists:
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
        merged = load_raw(base, where=f"{where} base", _seen=(*_seen, text))
        merged.pop("name", None)
        _deep_merge(merged, data)
        data = merged
    data.setdefault("name", name)
    return data


MAX_CONFIG_BYTES = 1_000_000
MAX_BASE_DEPTH = 16
#: the most torque actions an action grid may have (its Q-table is 16 x this x 8 bytes)
MAX_ACTIONS = 100_001


def _deep_merge(into: dict[str, Any], new: dict[str, Any]) -> None:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _deep_merge(into[k], v)
        else:
            into[k] = copy.deepcopy(v)


def set_path(raw: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``raw[a][b]... = value`` for the dotted key ``a.b...`` (the tables made as needed)."""
    parts = dotted.split(".")
    if not all(p.strip() and p.replace("_", "").replace("-", "").isalnum() for p in parts):
        raise ConfigError(f"--set {dotted!r}: the key must look like section.key (letters, "
                          "digits and _ between the dots).")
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
    bad = [c for c in text if ord(c) < 32 and c != "\t" or ord(c) == 127]
    if bad:
        raise ConfigError(f"--set {text!r} contains a control character ({bad[0]!r}); one "
                          "key=value on one line is allowed.")
    key, value = text.split("=", 1)
    key = key.strip()
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key, parsed


def flat_keys(d: Any, prefix: str = "") -> dict[str, Any]:
    """A nested record (a config's :meth:`Config.to_dict`) as {"section.key": value}."""
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(flat_keys(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def from_record(record: dict[str, Any]) -> Config:
    """A Config from its :meth:`Config.to_dict` record as a manifest holds it: strict JSON
    writes an unset value (NaN) as null (:func:`minerail.io.strict_json`), so a null is the
    parameter left unset again."""
    def unset(d: Any) -> Any:
        if isinstance(d, dict):
            return {k: unset(v) for k, v in d.items() if v is not None}
        if isinstance(d, list):
            return [unset(v) for v in d]
        return d

    return from_mapping(unset(record))


def _check_track_name(name: Any) -> None:
    """``track.name``: one line of text (a list or table there is a mistake, not a name)."""
    if not isinstance(name, str):
        kind = {dict: "table", list: "list", bool: "boolean", int: "number", float: "number"}.get(
            type(name), type(name).__name__)
        raise ConfigError(f"track.name = {str(name)[:40]} must be a string (the track's "
                          f"name), not a {kind}.")
    if any(ord(c) < 32 or ord(c) == 127 for c in name) or len(name) > 200:
        raise ConfigError(f"track.name = {name[:40]!r} must be one line of printable text of "
                          "at most 200 characters.")


def from_mapping(raw: dict[str, Any], name: str | None = None) -> Config:
    if not isinstance(raw, dict):
        raise ConfigError(f"a config must be a table of tables, not {type(raw).__name__}.")
    raw = copy.deepcopy(raw)
    keep = copy.deepcopy(raw)
    name = raw.pop("name", name or "custom")
    description = raw.pop("description", "")
    if not isinstance(name, str) or not isinstance(description, str):
        raise ConfigError("name and description must be strings.")
    track_raw = raw.pop("track", None)
    if track_raw is None:
        track_raw = load_raw("paper")["track"]
    if not isinstance(track_raw, dict):
        raise ConfigError("track must be a table with [[track.sections]].")
    _check_track_name(track_raw.get("name", ""))
    track = Track.from_mapping(track_raw, "track", name=name)
    types = SECTIONS
    unknown = sorted(set(raw) - set(types))
    if unknown:
        allowed = ", ".join(["description", "track", *sorted(types)])
        raise ConfigError(f"unknown table [{unknown[0]}]; allowed tables are: {allowed}.")
    for key in types:
        if key in raw and not isinstance(raw[key], dict):
            raise ConfigError(f"[{key}] must be a table of keys, not {raw[key]!r}.")
    sections: dict[str, Any] = {key: build(cls, raw.get(key), key)
                                for key, cls in types.items()}
    cfg = Config(name=name, description=description, track=track, raw=keep, **sections)
    for rec in sections.values():
        check = getattr(rec, "check_against", None)
        if check is not None:
            check(cfg)
    _check_scenario_and_backend(cfg)
    _check_sizes(cfg)
    return cfg


def _check_scenario_and_backend(cfg: Config) -> None:
    """The checks of ``[scenario]`` and ``[backend]`` that their records cannot run: the route's
    end and the reset are the control task's, passed down (nothing below the control layer
    reads ``[mdp]``), and the backend's check against its FMU lives in ``cosim.validate``, above
    the record. Run after the ``check_against`` loop, in the tables' order as before (the first
    problem is the one reported)."""
    m = cfg.mdp
    cfg.scenario.check_route(m.destination(cfg.track))
    check_backend(cfg)
    cfg.backend.check_start(("mdp.initial_position_m", m.initial_position_m),
                            ("mdp.initial_speed_mps", m.initial_speed_mps))


def _check_sizes(cfg: Config) -> None:
    """Sizes that must fit in memory, refused before any array is made."""
    m = cfg.mdp
    n = m.grid.n
    if n > MAX_ACTIONS:
        raise ConfigError(f"mdp.torque_step_nm = {m.torque_step_nm:g} makes {n:,.0f} torque "
                          f"actions over [{m.torque_min_nm:g}, {m.torque_max_nm:g}] N m; "
                          f"allowed at most {MAX_ACTIONS:,} (a step of at least "
                          f"{(m.torque_max_nm - m.torque_min_nm) / (MAX_ACTIONS - 1):.3g}).")


def load_config(source: str | Path | None = "paper", overrides: Sequence[str] = ()) -> Config:
    """Resolve a preset name or TOML file plus ``key=value`` overrides into a validated Config."""
    raw = load_raw(source if source is not None else "paper")
    for text in overrides:
        key, value = parse_override(text)
        set_path(raw, key, value)
    return from_mapping(raw)


def resolve(config: ConfigSource = "paper", overrides: Sequence[str] = ()) -> Config:
    """The one resolver: a Config from a Config, a preset name, a TOML file or a raw mapping
    (None: ``paper``), with ``key=value`` overrides (``--set``) applied. Commands call it once
    with ``--config`` and ``--set``; everything below takes the Config it returns."""
    if isinstance(config, Config):
        return config.replace(**dict(parse_override(t) for t in overrides)) if overrides \
            else config
    if config is None or isinstance(config, str | Path):
        return load_config(config, overrides)
    if isinstance(config, Mapping):
        raw = copy.deepcopy(dict(config))
        for text in overrides:
            set_path(raw, *parse_override(text))
        return from_mapping(raw)
    raise ConfigError(f"config = {config!r} must be a preset name, a TOML file, a mapping or a "
                      "Config.")


def track_from(source: str | Path) -> Track:
    """Only the track of a preset or TOML file (``--track``)."""
    raw = load_raw(source, where="--track")
    if not isinstance(raw.get("track"), dict):
        raise ConfigError(f"--track {source!r} has no [track] table with [[track.sections]].")
    return Track.from_mapping(raw["track"], "track", name=str(raw.get("name", "custom")))
