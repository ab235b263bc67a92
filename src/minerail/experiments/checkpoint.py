"""Checkpoints of a training run: atomic, pickle-free, and enough to continue bit for bit.

Layout inside the run folder::

    checkpoint/checkpoint.json         what to resume: the run's identity, the episode counter,
                                       the scenario generator's state (NumPy bit_generator
                                       state dict), the agent's generator state (four integers),
                                       the name and SHA-256 of the arrays file
    checkpoint/state-00000125.npz      Q-table and the metrics of the episodes done so far
    checkpoint/trace-00000050.npz      each captured trace, written when it is captured

Every file is written to a temporary file in the same folder, flushed, fsynced and moved into
place with ``os.replace``, and the folder is fsynced. The arrays file of a checkpoint is
written before the JSON that names it, and the previous arrays file is deleted only after, so
a SIGKILL at any moment leaves either the old or the new checkpoint complete.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from minerail.errors import ConfigError
from minerail.io import atomic_write, atomic_write_json, check_folder, load_npz, npz_bytes

DIRNAME = "checkpoint"
STATE_JSON = "checkpoint.json"
FORMAT = "minerail-checkpoint"
VERSION = 1


_STATE_NAME = re.compile(r"state-[0-9]{8}\.npz")
_TRACE_NAME = re.compile(r"trace-[0-9]{8}\.npz")
_TMP_NAME = re.compile(r"\.(checkpoint\.json|state-[0-9]{8}\.npz|trace-[0-9]{8}\.npz)\..*\.tmp")
MAX_STATE_BYTES = 2**20


def checkpoint_dir(run_dir: str | Path) -> Path:
    """The run's checkpoint folder; a link or a file there is refused (ConfigError), so that
    nothing is written or deleted outside the run folder."""
    return check_folder(Path(run_dir) / DIRNAME, "checkpoint folder")


def _ours(name: str) -> bool:
    """A file name this module writes (only these are ever deleted)."""
    return (name == STATE_JSON or bool(_STATE_NAME.fullmatch(name))
            or bool(_TRACE_NAME.fullmatch(name)) or bool(_TMP_NAME.fullmatch(name)))


def save_checkpoint(run_dir: str | Path, state: dict[str, Any],
                    arrays: dict[str, np.ndarray]) -> Path:
    """Write one checkpoint (``state`` must be JSON-able and hold ``episode``)."""
    ck = checkpoint_dir(run_dir)
    ck.mkdir(parents=True, exist_ok=True)
    name = f"state-{int(state['episode']):08d}.npz"
    blob = npz_bytes(arrays)
    atomic_write(ck / name, blob)
    doc = {"format": FORMAT, "version": VERSION, **state, "npz_file": name,
           "npz_sha256": hashlib.sha256(blob).hexdigest()}
    atomic_write_json(ck / STATE_JSON, doc, indent=1)
    for old in ck.glob("state-*.npz"):
        if old.name != name and _ours(old.name):
            old.unlink(missing_ok=True)
    return ck / name


def load_checkpoint(run_dir: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
    """The last complete checkpoint, or None if the run has none. Stale temporaries of a
    killed write are removed."""
    ck = checkpoint_dir(run_dir)
    if not ck.is_dir():
        return None
    for tmp in ck.glob(".*.tmp"):
        if _ours(tmp.name):
            tmp.unlink(missing_ok=True)
    path = ck / STATE_JSON
    if not path.exists():
        return None
    damaged = f"the checkpoint in {str(ck)!r} is damaged"
    try:
        if path.is_symlink() or path.stat().st_size > MAX_STATE_BYTES:
            raise ValueError(f"{STATE_JSON} is a link or too large")
        state = json.loads(path.read_text())
    except (OSError, ValueError) as exc:  # cannot happen with atomic writes; say so if it does
        raise ConfigError(f"{damaged} ({exc}); start a new run.") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ConfigError(f"{str(path)!r} is not a minerail checkpoint.")
    name = state.get("npz_file")
    episode = state.get("episode")
    if not isinstance(name, str) or not _STATE_NAME.fullmatch(name):
        raise ConfigError(f"{damaged}: npz_file = {name!r} is not a file name of the form "
                          "state-NNNNNNNN.npz inside the checkpoint folder; start a new run.")
    if isinstance(episode, bool) or not isinstance(episode, int) or episode < 0 \
            or name != f"state-{episode:08d}.npz":
        raise ConfigError(f"{damaged}: episode = {episode!r} does not match {name!r}; start a "
                          "new run.")
    npz = ck / name
    blob = npz.read_bytes() if npz.is_file() and not npz.is_symlink() else b""
    if hashlib.sha256(blob).hexdigest() != state.get("npz_sha256"):
        raise ConfigError(f"checkpoint arrays {str(npz)!r} are missing or do not match "
                          f"{STATE_JSON}; the checkpoint is damaged, start a new run.")
    for old in ck.glob("state-*.npz"):
        if old.name != npz.name and _ours(old.name):
            old.unlink(missing_ok=True)
    try:
        arrays = load_npz(npz)
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"{damaged}: {name} cannot be read ({exc}); start a new run.") \
            from None
    return state, arrays


def checkpoint_state(run_dir: str | Path) -> dict[str, Any] | None:
    """The run's checkpoint.json as it stands (None: none, or not readable). For what a
    resume shows or takes before it starts (its progress count, its settings): nothing is
    checked or loaded here; :func:`load_checkpoint` checks all before a run continues."""
    path = Path(run_dir) / DIRNAME / STATE_JSON
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > MAX_STATE_BYTES:
            return None
        state = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) else None


def checkpoint_episode(run_dir: str | Path) -> int:
    """The episodes the run's last checkpoint holds, as its checkpoint.json says (0: none,
    or not readable; :func:`checkpoint_state`)."""
    episode = (checkpoint_state(run_dir) or {}).get("episode")
    return episode if isinstance(episode, int) and not isinstance(episode, bool) \
        and episode > 0 else 0


def trace_path(run_dir: str | Path, episode: int) -> Path:
    return checkpoint_dir(run_dir) / f"trace-{int(episode):08d}.npz"


def save_trace_part(run_dir: str | Path, episode: int, arrays: dict[str, np.ndarray]) -> None:
    atomic_write(trace_path(run_dir, episode), npz_bytes(arrays))


def load_trace_part(run_dir: str | Path, episode: int) -> dict[str, np.ndarray]:
    path = trace_path(run_dir, episode)
    if path.is_symlink() or not path.is_file():
        raise ConfigError(f"trace of episode {episode} ({str(path)!r}) is missing from the "
                          "checkpoint folder; the run cannot be completed, start a new run.")
    try:
        return load_npz(path)
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"trace of episode {episode} ({str(path)!r}) is damaged ({exc}); "
                          "start a new run.") from None


def remove_checkpoint(run_dir: str | Path) -> None:
    """Delete the checkpoint folder of a finished run (its results are in the run folder):
    only the files this module writes; a link is never followed; a folder holding anything
    else is kept."""
    ck = Path(run_dir) / DIRNAME
    if ck.is_symlink() or not ck.is_dir():
        return
    for f in ck.iterdir():
        if _ours(f.name) and (f.is_symlink() or f.is_file()):
            f.unlink(missing_ok=True)
    try:
        ck.rmdir()
    except OSError:
        pass  # something that is not ours is in it: leave it


def generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """A NumPy generator's state as JSON-able data."""
    return json.loads(json.dumps(rng.bit_generator.state))


def restore_generator(state: Any) -> np.random.Generator:
    """The generator of :func:`generator_state` (NumPy's PCG64); a malformed or degenerate
    state (zero, an even increment) is refused, since it would repeat one number forever."""
    name = state.get("bit_generator") if isinstance(state, dict) else None
    inner = state.get("state") if isinstance(state, dict) else None
    if name != "PCG64" or not isinstance(inner, dict):
        raise ConfigError(f"the checkpoint's scenario generator state names {name!r}; only "
                          "NumPy's PCG64 (what minerail writes) is allowed; start a new run.")
    s, inc = inner.get("state"), inner.get("inc")
    if not (isinstance(s, int) and isinstance(inc, int)) or not all(
            not isinstance(v, bool) and 0 <= v < 2**128 for v in (s, inc)) \
            or inc % 2 == 0 or s == 0:
        raise ConfigError("the checkpoint's scenario generator state is degenerate or "
                          "malformed (PCG64 needs a non-zero state and an odd increment below "
                          "2**128); start a new run.")
    gen = np.random.Generator(np.random.PCG64())
    try:
        gen.bit_generator.state = state
    except (TypeError, ValueError, KeyError) as exc:
        raise ConfigError(f"the checkpoint's scenario generator state is malformed ({exc}); "
                          "start a new run.") from None
    return gen


def restore_agent_words(words: Any) -> np.ndarray:
    """The agent's xoshiro256** state from a checkpoint; all zeros (a generator that returns
    0 forever) or malformed is refused."""
    from minerail.agents import prng

    try:
        state = prng.state_from_json(words)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"the checkpoint's agent generator state is malformed ({exc}); "
                          "start a new run.") from None
    if not state.any():
        raise ConfigError("the checkpoint's agent generator state is all zeros (xoshiro256** "
                          "would return 0 forever); start a new run.")
    return state
