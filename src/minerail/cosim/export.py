"""Build FMUs with pythonfmu: the built-in locomotive for other tools, and test FMUs.

:func:`export_fmu` stages the slave class of :mod:`minerail.cosim.fmu_model`, the physics
parameters of a config (JSON) and the minerail sources (``.py`` and ``.toml`` only), then lets
pythonfmu zip them with its FMI 2.0 wrapper library. :func:`build_fmu` builds any pythonfmu
script (the fault-injection FMUs of the tests use it).

The compiled physics goes along: at export the FMU's numba code is compiled once from the
staged sources into numba's cache beside them (``__pycache__``, keyed by each source file's
modification time and size, not by its path), the cache is added to the FMU, and the sources'
modification times are recorded (``minerail_sources.json``); the FMU restores them after the
host extracted it, so that it loads the machine code at instantiation instead of compiling it
(docs/cosim.md section 6: seconds instead of a minute). A host with another CPU or numba
version compiles as before.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

from minerail.errors import ConfigError
from minerail.io import atomic_output, atomic_write_text
from minerail.physics.setup import PhysicsSetup
from minerail.records import to_dict

MODEL_SCRIPT = Path(__file__).with_name("fmu_model.py")


def _require_pythonfmu():
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError:  # pragma: no cover - depends on the environment
        raise ConfigError("building an FMU needs pythonfmu: pip install 'minerail[fmu]'.") \
            from None
    return FmuBuilder


def physics_mapping(cfg: PhysicsSetup) -> dict:
    """The physics part of a config (vehicle, adhesion, integrator, consist, track) as plain
    JSON data."""

    def finite(record) -> dict:  # nan means "use the default rule": leave it out
        return {k: v for k, v in to_dict(record).items() if not (isinstance(v, float) and v != v)}

    return {"vehicle": finite(cfg.vehicle), "adhesion": finite(cfg.adhesion),
            "integrator": finite(cfg.integrator), "consist": finite(cfg.consist),
            "track": cfg.track.to_mapping()}


def _copy_sources(dest: Path) -> None:
    """The minerail package's sources (no caches, no binaries) into ``dest/minerail``."""
    root = Path(__file__).parent.parent  # the minerail package (not imported: it sits above)
    for src in root.rglob("*"):
        if src.is_file() and src.suffix in (".py", ".toml") and "__pycache__" not in src.parts:
            target = dest / "minerail" / src.relative_to(root)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


SOURCES_FILE = "minerail_sources.json"
_COMPILE = """
import sys
sys.path.insert(0, sys.argv[1])
from minerail.cosim.fmu_model import MinerailLocomotive
m = MinerailLocomotive(instance_name="export", resources=sys.argv[1])
m.exit_initialization_mode()
m.do_step(0.0, 0.01)
"""


def build_jit_cache(extra: Path, timeout_s: float = 1800.0) -> list[Path]:
    """Compile the FMU's numba code from the staged sources in ``extra/minerail`` into their
    own ``__pycache__`` folders, in a fresh process, and record the sources' modification
    times in ``extra/SOURCES_FILE``. Returns the cache files (to be added to the FMU)."""
    root = extra / "minerail"
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR",
                                                              "NUMBA_DISABLE_JIT")}
    env["PYTHONPATH"] = str(extra)
    try:
        res = subprocess.run([sys.executable, "-c", _COMPILE, str(extra)], env=env,
                             cwd=str(extra), capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise ConfigError(f"compiling the FMU's physics took longer than {timeout_s:g} s.") \
            from None
    if res.returncode != 0:
        tail = " ".join(res.stderr.split())[-400:]
        raise ConfigError(f"compiling the FMU's physics failed: {tail}")
    times = {p.relative_to(root).as_posix(): [p.stat().st_mtime_ns, p.stat().st_size]
             for p in sorted(root.rglob("*.py")) if "__pycache__" not in p.parts}
    atomic_write_text(extra / SOURCES_FILE, json.dumps(times, indent=0, sort_keys=True))
    return sorted(p for p in root.rglob("__pycache__/*")
                  if p.suffix in (".nbi", ".nbc") or p.name.endswith(".sha256"))


def _add_to_fmu(fmu: Path, files: list[Path], extra: Path) -> None:
    """Add ``files`` (under ``extra``) to the FMU's resources (pythonfmu leaves out every
    ``__pycache__``)."""
    with zipfile.ZipFile(fmu, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        have = set(zf.namelist())
        for f in files:
            name = "resources/" + f.relative_to(extra).as_posix()
            if name not in have:
                zf.write(f, arcname=name)


def _build(script: Path, fmu: Path, project_files: list[Path]) -> Path:
    """pythonfmu's build of ``script`` into the file ``fmu`` (a scratch path)."""
    builder = _require_pythonfmu()
    before = set(sys.modules)
    try:
        out = builder.build_FMU(script, dest=fmu, project_files=list(project_files))
    finally:  # pythonfmu imports the script; forget it so the next build sees a fresh copy
        for name in set(sys.modules) - before:
            if name == script.stem:
                sys.modules.pop(name, None)
        sys.modules.pop(script.stem, None)
        if str(script.parent) in sys.path:
            sys.path.remove(str(script.parent))
    return Path(out)


def _publish(built: Path, dest: Path) -> Path:
    """Put the finished FMU ``built`` at ``dest`` atomically: a copy beside ``dest``, renamed
    over it, so a valid FMU there stays whole on a full disk and a link there is replaced,
    never written through."""
    with atomic_output(dest) as tmp:
        shutil.copyfile(built, tmp)
    return dest


def _check_dest(dest: str | Path) -> Path:
    dest = Path(dest)
    if dest.suffix != ".fmu":
        raise ConfigError(f"FMU path {str(dest)!r} must end in .fmu.")
    return dest


def build_fmu(script: str | Path, dest: str | Path, project_files: Sequence[Path] = (),
              class_name: str | None = None) -> Path:
    """Build the pythonfmu ``script`` into ``dest`` (a ``.fmu`` path, written atomically);
    returns the path."""
    dest = _check_dest(dest)
    with tempfile.TemporaryDirectory(prefix="minerail_fmu_") as tmp:
        return _publish(_build(Path(script), Path(tmp) / dest.name, list(project_files)),
                        dest)


def export_fmu(cfg: PhysicsSetup, dest: str | Path, script: str | Path | None = None,
               bundle_sources: bool = True, precompile: bool = True,
               quiet: bool = True) -> Path:
    """The built-in locomotive of ``cfg`` as an FMI 2.0 co-simulation FMU at ``dest``
    (written atomically: a file beside it, renamed when complete).

    ``script`` replaces the slave script (a subclass of ``MinerailLocomotive``, e.g. a
    fault-injection FMU); the config's physics goes along in either case. With the sources
    bundled and ``precompile``, the compiled physics is built and shipped too
    (:func:`build_jit_cache`). Progress by step on stderr unless ``quiet``."""
    from minerail import progress
    from minerail.cosim.fmu_model import CONFIG_FILE

    dest = _check_dest(dest)
    script = Path(script) if script is not None else MODEL_SCRIPT
    steps = ["stage the model and sources"]
    if bundle_sources and precompile:
        steps.append("compile the physics for the FMU (a minute or two on a cold cache)")
    steps += ["build the FMU (pythonfmu)", f"write {dest.name}"]
    with tempfile.TemporaryDirectory(prefix="minerail_fmu_") as tmp, \
            progress.bar(len(steps), "fmu export", unit="step", quiet=quiet) as bar:
        todo = iter(steps)
        progress.step(bar, next(todo))
        stage = Path(tmp)
        name = script.name if script != MODEL_SCRIPT else "minerail_locomotive.py"
        staged = stage / name
        shutil.copy2(script, staged)
        extra = stage / "extra"
        extra.mkdir()
        atomic_write_text(extra / CONFIG_FILE, json.dumps(physics_mapping(cfg), indent=1))
        files = [extra / CONFIG_FILE]
        cache: list[Path] = []
        if bundle_sources:
            _copy_sources(extra)
            files.append(extra / "minerail")
        bar.update()
        if bundle_sources and precompile:
            progress.step(bar, next(todo))
            cache = build_jit_cache(extra)
            files.append(extra / SOURCES_FILE)
            bar.update()
        progress.step(bar, next(todo))
        built = _build(staged, stage / "out" / dest.name, files)
        if cache:
            _add_to_fmu(built, cache, extra)
        bar.update()
        progress.step(bar, next(todo))
        _publish(built, dest)
        bar.update()
        return dest
