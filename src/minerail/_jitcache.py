"""Keep numba's on-disk cache consistent with the source.

numba's ``cache=True`` keys a cached function on its own file only: when a function it calls,
defined in another module, changes, the stale machine code is still loaded (numba 0.68). All
our compiled code forms one call graph (the physics inside the task step inside the fused
trainer), so on import we hash every source file of the package that uses numba and, when the
hash differs
from the one recorded beside the cache, delete the package's cached machine code; numba then
recompiles what is used.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_ROOT = Path(__file__).resolve().parent
_STAMP = "minerail-jit-source.sha256"


def source_digest(root: Path | None = None) -> str:
    """Hash of every source file that uses numba (the rest cannot change compiled code)."""
    root = _ROOT if root is None else root
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        data = path.read_bytes()
        if b"numba" in data and path.name != "_jitcache.py":
            h.update(path.relative_to(root).as_posix().encode())
            h.update(data)
    return h.hexdigest()


def _cache_dirs() -> list[Path]:
    dirs = [p for p in _ROOT.rglob("__pycache__") if p.is_dir()]
    extra = os.environ.get("NUMBA_CACHE_DIR")
    if extra:
        dirs += [p for p in Path(extra).rglob("*") if p.is_dir() and "minerail" in str(p)]
    return dirs


def ensure_fresh_cache() -> bool:
    """Drop cached machine code if the source changed. Returns True if it dropped anything."""
    try:
        digest = source_digest()
        stamp = _ROOT / "__pycache__" / _STAMP
        if stamp.exists() and stamp.read_text().strip() == digest:
            return False
        dropped = False
        for d in _cache_dirs():
            for f in list(d.glob("*.nbi")) + list(d.glob("*.nbc")):
                try:
                    f.unlink()
                    dropped = True
                except OSError:
                    pass
        from minerail.io import atomic_write_text  # only here: most imports never write

        atomic_write_text(stamp, digest)
        return dropped
    except OSError:  # a read-only install: numba falls back to its own cache rules
        return False


_STDERR_LISTENER = None  # the command line's listener, once installed
COMPILING_NOTICE = ("minerail: compiling the simulator's kernels (numba; a minute or two the "
                    "first time, cached for later runs) ...")


def announce_compiling(stream=None, only_tty: bool = True):
    """Write :data:`COMPILING_NOTICE` to ``stream`` (stderr) the first time numba compiles in
    this process, so that a cold cache does not look like a hang. numba's compile event fires
    only when it compiles, never when it loads the on-disk cache. With ``only_tty`` (the
    command line's choice) it is written only to a terminal: redirected output and captured
    streams keep their exact lines. On stderr it is installed once per process. Returns the
    installed listener (for ``numba.core.event.unregister("numba:compile", ...)``), or None."""
    import sys

    global _STDERR_LISTENER
    default = stream is None
    stream = sys.stderr if default else stream
    if only_tty and not getattr(stream, "isatty", lambda: False)():
        return None
    if default and _STDERR_LISTENER is not None:  # one per process for the command line
        return _STDERR_LISTENER
    from numba.core import event

    class _Once(event.Listener):
        done = False

        def on_start(self, ev) -> None:
            if not self.done:
                self.done = True
                stream.write(COMPILING_NOTICE + "\n")
                stream.flush()

        def on_end(self, ev) -> None:
            pass

    listener = _Once()
    event.register("numba:compile", listener)
    if default:
        _STDERR_LISTENER = listener
    return listener
