"""Progress of long work on standard error, the same way in every command (the bottom floor,
beside :mod:`minerail.io`; it imports nothing of minerail).

Use it as ``bar = progress.bar(total, "reproduce 20 runs", unit="ep", initial=done,
quiet=quiet)``, then ``bar.update(n)`` as work finishes, ``bar.set_postfix_str(text)`` for a
note at the end of the line and ``bar.close()`` (or ``with progress.bar(...) as bar:``). With
``quiet`` it returns a :class:`Silent` bar of the same methods that prints nothing, so callers
need no ``if``. ``initial`` is the work already done (a resume): the bar then shows done of all
and its rate and ETA count only the work of this process. Work in named steps (building a
report) is a bar of ``unit="step"`` whose postfix names the step under way (:func:`step`) and
whose total grows as the work learns its own size (:func:`more`). It
wraps tqdm on stderr and reads the terminal's size itself: a terminal that reports 0 columns or
rows (some CI runners, serial consoles and containers do) makes tqdm trim every line to nothing,
so there the bar prints its counts, rate and ETA without the drawn bar; a stream that is not a
terminal (a log file, a pipe) gets the full line at most every ``mininterval`` seconds.
"""

from __future__ import annotations

import os
import sys
from typing import Any

#: rows assumed when the terminal reports none (tqdm hides bars below its last row)
_ROWS = 20


def terminal_shape(stream) -> tuple[int | None, int]:
    """(columns for tqdm, rows) of ``stream``: None columns if it is not a terminal (tqdm then
    prints its full line), 0 if the terminal reports no usable width (the line without the
    drawn bar, never trimmed to nothing)."""
    try:
        cols, rows = os.get_terminal_size(stream.fileno())
    except (AttributeError, OSError, ValueError):
        return None, _ROWS
    return (cols - 1 if cols > 1 else 0), (rows - 1 if rows > 1 else _ROWS)


class Silent:
    """A bar that shows nothing (``quiet``): the methods of tqdm the project calls."""

    def __init__(self, total: float | None = None):
        self.n: float = 0
        self.total = total

    def update(self, n: float = 1) -> None:
        self.n += n

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        pass

    def set_description_str(self, desc: str | None = None, refresh: bool = True) -> None:
        pass

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> Silent:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def bar(total: float | None, desc: str, *, unit: str = "ep", initial: float = 0,
        quiet: bool = False, file=None, mininterval: float = 0.5, leave: bool = True):
    """A progress bar on ``file`` (default: stderr) counting ``initial`` to ``total`` in
    ``unit``; a :class:`Silent` one if ``quiet``."""
    if quiet:
        return Silent(total)
    from tqdm import tqdm

    stream = sys.stderr if file is None else file
    ncols, nrows = terminal_shape(stream)
    t = tqdm(total=total, initial=initial, desc=desc, unit=unit, file=stream, ncols=ncols,
             nrows=nrows, dynamic_ncols=False, mininterval=mininterval, leave=leave)
    # re-read the size at each refresh (a resized window), through the same guard
    t.dynamic_ncols = terminal_shape
    return t


def more(b, n: int) -> None:
    """Add ``n`` steps to the total of ``b`` (work that learns its size as it goes)."""
    b.total = (b.total or 0) + n
    b.refresh()


def step(b, name: str) -> None:
    """Name the step of ``b`` (a ``unit="step"`` bar) under way; call before the step's work,
    then ``b.update()`` after it."""
    b.set_postfix_str(name)
