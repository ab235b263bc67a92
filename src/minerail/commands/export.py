"""``minerail export RUN --xlsx FILE``: the paper-style Excel workbook of a run.

Every record goes in: the per-episode metrics (sheet ``episodes``), every traced step of
every run (sheets ``traces``, ``traces-2``, ... with ``schedule``, ``seed`` and ``episode``
columns, a new sheet when one reaches Excel's row limit), the greedy evaluations (``greedy``)
and the manifest. Numbers are written as numbers; +inf, -inf and NaN, which Excel cannot hold,
as empty cells, counted per column in the ``notes`` sheet and noted on the column's header.
The workbook is written in openpyxl's write-only mode from Parquet record batches, so memory
stays within a batch and a row buffer whatever the run's size.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from minerail.commands._common import subparser

EXCEL_MAX_ROWS = 1_048_576  # rows of a sheet, the header included
BATCH_ROWS = 65_536


def register(sub) -> None:
    p = subparser(sub, "export", "write a run's records as a paper-style Excel workbook "
                  "(the paper logged to Excel through openpyxl): every episode, every traced "
                  "step, the greedy evaluations and the manifest",
                  "  minerail export runs/reproduce --xlsx runs/reproduce/paper.xlsx")
    p.add_argument("run", help="a 'minerail reproduce' run folder")
    p.add_argument("--xlsx", required=True, help="output workbook (.xlsx)")
    p.set_defaults(func=run)


class _Sheets:
    """Write-only sheets with a header, +-inf/NaN as empty cells counted per column, and a
    continuation sheet when one is full."""

    def __init__(self, wb):
        self.wb = wb
        self.empty: dict[tuple[str, str], dict[str, int]] = {}
        self.rows: dict[str, int] = {}

    def _header(self, ws, name: str, columns: list[str], notes: dict[str, str]):
        from openpyxl.cell import WriteOnlyCell
        from openpyxl.comments import Comment

        cells = []
        for col in columns:
            cell = WriteOnlyCell(ws, value=col)
            if col in notes:
                cell.comment = Comment(notes[col], "minerail")
            cells.append(cell)
        ws.append(cells)

    def write(self, base: str, columns: list[str], rows: Iterator[tuple],
              notes: dict[str, str] | None = None) -> list[str]:
        """Write ``rows`` under ``columns`` to sheet ``base`` (and ``base-2``, ... when
        full); returns the sheet names."""
        notes = notes or {}
        names: list[str] = []
        ws = None
        n = EXCEL_MAX_ROWS
        for row in rows:
            if n >= EXCEL_MAX_ROWS:
                name = base if not names else f"{base}-{len(names) + 1}"
                ws = self.wb.create_sheet(name)
                self._header(ws, name, columns, notes)
                names.append(name)
                self.rows[name] = 0
                n = 1
            ws.append([self._cell(name, columns[i], v) for i, v in enumerate(row)])
            n += 1
            self.rows[name] += 1
        if not names:
            ws = self.wb.create_sheet(base)
            self._header(ws, base, columns, notes)
            names.append(base)
            self.rows[base] = 0
        return names

    def _cell(self, sheet: str, col: str, v: Any):
        if isinstance(v, float) and not math.isfinite(v):
            kind = "nan" if math.isnan(v) else ("+inf" if v > 0 else "-inf")
            counts = self.empty.setdefault((sheet, col), {})
            counts[kind] = counts.get(kind, 0) + 1
            return None
        return v


def _damaged(path: Path, exc: Exception):
    from minerail.errors import ConfigError

    first = (str(exc).splitlines() or [type(exc).__name__])[0][:120]
    return ConfigError(f"{str(path)!r} is damaged or not a minerail Parquet table ({first}); "
                       "rebuild the run.")


def _batches(path: Path, drop: tuple[str, ...] = ()) -> tuple[list[str], Iterator[tuple]]:
    """The columns of a Parquet file and its rows as Python tuples, one record batch at a
    time (numbers stay numbers: ints, floats, bools; text stays text). A damaged or foreign
    file is a ConfigError, also when the damage shows only in a later batch."""
    import pyarrow.parquet as pq

    from minerail.errors import ConfigError

    if path.is_symlink() or not path.is_file():
        raise ConfigError(f"{str(path)!r} is missing or not a regular file.")
    try:
        f = pq.ParquetFile(path)
        columns = [c for c in f.schema_arrow.names if c not in drop]
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds for a bad file
        raise _damaged(path, exc) from None

    def rows() -> Iterator[tuple]:
        try:
            for batch in f.iter_batches(batch_size=BATCH_ROWS, columns=columns):
                yield from zip(*(batch.column(i).to_pylist()
                                 for i in range(batch.num_columns)), strict=True)
        except Exception as exc:  # noqa: BLE001
            raise _damaged(path, exc) from None

    return columns, rows()


NOTES = {
    "safety_index_m": "empty: +inf, no obstacle met in the episode (eq. 9 over an empty set)",
    "min_gap_m": "empty: +inf, no obstacle met in the episode",
    "gap_m": "empty: no obstacle ahead at this step (+inf)",
    "trip_time_s": "empty: NaN, the destination was not reached",
    "trip_ratio": "empty: NaN, the destination was not reached",
}


def export_workbook(run_dir: Path, out: Path) -> dict[str, Any]:
    """Write the workbook; returns what went where (sheet names and row counts)."""
    import json

    from openpyxl import Workbook

    from minerail.analysis.report import GREEDY_FILE
    from minerail.errors import ConfigError
    from minerail.io import atomic_write, read_manifest

    run_dir = Path(run_dir)
    if not (run_dir / "metrics.parquet").exists():
        raise ConfigError(f"RUN {str(run_dir)!r} has no metrics.parquet; is it a finished "
                          "'minerail reproduce' run folder?")
    wb = Workbook(write_only=True)
    sheets = _Sheets(wb)
    written: dict[str, list[str]] = {}
    cols, rows = _batches(run_dir / "metrics.parquet")
    written["episodes"] = sheets.write("episodes", cols, rows, NOTES)
    if (run_dir / "traces.parquet").exists():
        cols, rows = _batches(run_dir / "traces.parquet")
        written["traces"] = sheets.write("traces", cols, rows, NOTES)
    if (run_dir / GREEDY_FILE).exists():
        cols, rows = _batches(run_dir / GREEDY_FILE)
        written["greedy"] = sheets.write("greedy", cols, rows, NOTES)
    manifest = read_manifest(run_dir) or {}
    sheets.write("manifest", ["key", "value"],
                 iter(sorted((k, v if isinstance(v, str | int | float) and not
                              isinstance(v, bool) else json.dumps(v, sort_keys=True))
                             for k, v in manifest.items() if k != "config")))
    notes = [("sheet", "column", "+inf cells", "-inf cells", "NaN cells", "meaning")]
    for (sheet, col), counts in sorted(sheets.empty.items()):
        notes.append((sheet, col, counts.get("+inf", 0), counts.get("-inf", 0),
                      counts.get("nan", 0), NOTES.get(col, "empty cells: not a finite number")))
    ws = wb.create_sheet("notes")
    ws.append(["Excel has no infinity or NaN: such values are written as empty cells, "
               "counted here per column."])
    for row in notes:
        ws.append(list(row))
    tmp = out.with_name(f".{out.name}.tmp")
    wb.save(tmp)
    atomic_write(out, tmp.read_bytes())
    tmp.unlink()
    return {"sheets": written, "rows": dict(sheets.rows),
            "empty_cells": sum(sum(c.values()) for c in sheets.empty.values())}


def run(args) -> int:
    from minerail.commands._common import check_out_file
    from minerail.errors import ConfigError

    out = check_out_file(args.xlsx, "--xlsx", (".xlsx",))
    try:
        import openpyxl  # noqa: F401
    except ImportError:
        raise ConfigError("export needs openpyxl: pip install 'minerail[excel]'.") from None
    res = export_workbook(Path(args.run), out)
    parts = []
    for what, names in res["sheets"].items():
        rows = sum(res["rows"][n] for n in names)
        where = names[0] if len(names) == 1 else f"{names[0]} .. {names[-1]}"
        parts.append(f"{what}: {rows} rows in sheet{'s' if len(names) > 1 else ''} {where}")
    print(f"wrote {out}: " + "; ".join(parts) + f"; {res['empty_cells']} non-finite values as "
          "empty cells (counted in sheet 'notes')")
    return 0
