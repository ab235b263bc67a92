"""Build FMUs with pythonfmu: the built-in locomotive for other tools, and test FMUs.

:func:`export_fmu` stages the slave class of :mod:`minerail.cosim.fmu_model`, the physics
parameters of a config (JSON) and the minerail sources (``.py`` and ``.toml`` only), then lets
pythonfmu zip them with its FMI 2.0 wrapper library. :func:`build_fmu` builds any pythonfmu
script (the fault-injection FMUs of the tests use it).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from minerail.errors import ConfigError

MODEL_SCRIPT = Path(__file__).with_name("fmu_model.py")


def _require_pythonfmu():
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError:  # pragma: no cover - depends on the environment
        raise ConfigError("building an FMU needs pythonfmu: pip install 'minerail[fmu]'.") \
            from None
    return FmuBuilder


def physics_mapping(cfg) -> dict:
    """The physics part of a config (vehicle, adhesion, integrator, consist, track) as plain
    JSON data."""
    out = cfg.to_dict()

    def finite(table: dict) -> dict:  # nan means "use the default rule": leave it out
        return {k: v for k, v in table.items() if not (isinstance(v, float) and v != v)}

    return {"vehicle": finite(out["vehicle"]), "adhesion": finite(out["adhesion"]),
            "integrator": finite(out["integrator"]), "consist": finite(out["consist"]),
            "track": out["track"]}


def _copy_sources(dest: Path) -> None:
    """The minerail package's sources (no caches, no binaries) into ``dest/minerail``."""
    import minerail

    root = Path(minerail.__file__).parent
    for src in root.rglob("*"):
        if src.is_file() and src.suffix in (".py", ".toml") and "__pycache__" not in src.parts:
            target = dest / "minerail" / src.relative_to(root)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


def build_fmu(script: str | Path, dest: str | Path, project_files: list[Path] = (),
              class_name: str | None = None) -> Path:
    """Build the pythonfmu ``script`` into ``dest`` (a ``.fmu`` path); returns the path."""
    builder = _require_pythonfmu()
    script = Path(script)
    dest = Path(dest)
    if dest.suffix != ".fmu":
        raise ConfigError(f"FMU path {str(dest)!r} must end in .fmu.")
    dest.parent.mkdir(parents=True, exist_ok=True)
    import sys

    before = set(sys.modules)
    try:
        out = builder.build_FMU(script, dest=dest, project_files=list(project_files))
    finally:  # pythonfmu imports the script; forget it so the next build sees a fresh copy
        for name in set(sys.modules) - before:
            if name == script.stem:
                sys.modules.pop(name, None)
        sys.modules.pop(script.stem, None)
        if str(script.parent) in sys.path:
            sys.path.remove(str(script.parent))
    return Path(out)


def export_fmu(cfg, dest: str | Path, script: str | Path | None = None,
               bundle_sources: bool = True) -> Path:
    """The built-in locomotive of ``cfg`` as an FMI 2.0 co-simulation FMU at ``dest``.

    ``script`` replaces the slave script (a subclass of ``MinerailLocomotive``, e.g. a
    fault-injection FMU); the config's physics goes along in either case."""
    from minerail.cosim.fmu_model import CONFIG_FILE

    script = Path(script) if script is not None else MODEL_SCRIPT
    with tempfile.TemporaryDirectory(prefix="minerail_fmu_") as tmp:
        stage = Path(tmp)
        name = script.name if script != MODEL_SCRIPT else "minerail_locomotive.py"
        staged = stage / name
        shutil.copy2(script, staged)
        extra = stage / "extra"
        extra.mkdir()
        (extra / CONFIG_FILE).write_text(json.dumps(physics_mapping(cfg), indent=1))
        files = [extra / CONFIG_FILE]
        if bundle_sources:
            _copy_sources(extra)
            files.append(extra / "minerail")
        return build_fmu(staged, dest, files)
