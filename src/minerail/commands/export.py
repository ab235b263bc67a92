"""``minerail export RUN --xlsx FILE``: the paper-style Excel workbook of a run.

Every record goes in: the per-episode metrics (sheet ``episodes``), every traced step of
every run (sheets ``traces``, ``traces-2``, ... with ``schedule``, ``seed`` and ``episode``
columns, a new sheet when one reaches Excel's row limit; ``--no-traces`` leaves them out), the
greedy evaluations (``greedy``) and the manifest. Numbers are written as numbers; +inf, -inf
and NaN, which Excel cannot hold, as empty cells, counted per column in the ``notes`` sheet and
noted on the column's header.

How, and why so: the records are checked first (every column of the types minerail writes,
every page decoded, the non-finite cells counted), so a damaged run is refused in a second or
two, before anything is written. openpyxl then writes the workbook's frame (styles, the
header rows with their notes, the manifest and notes sheets); the rows of the table sheets are
written straight from Parquet record batches as sheet XML, formatted column by column by
pyarrow (numbers in their shortest form that reads back to the same float), into a copy of
that frame, and memory stays within a record batch. Measured back to back on one run folder
(160 episodes, 749,017 trace rows; ``/usr/bin/time minerail export RUN --xlsx X``, load
average about 7 on two cores): every cell through openpyxl took 846 s (193 s of CPU), this
path 37 s (8 s of CPU), 23 times faster; the cells read back equal. The workbook is written
to a temporary file beside ``FILE`` and renamed over it only when complete
(:func:`minerail.io.atomic_output`).
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable, Iterator
from io import BytesIO
from pathlib import Path
from typing import Any

from minerail.commands._common import add_quiet, subparser

EXCEL_MAX_ROWS = 1_048_576  # rows of a sheet, the header included
BATCH_ROWS = 65_536
_MAIN_NS = "http://schemas.openxmlformats.org/spreadsheetml/2006/main"
_REL_NS = "http://schemas.openxmlformats.org/officeDocument/2006/relationships"
_PKG_REL_NS = "http://schemas.openxmlformats.org/package/2006/relationships"


def register(sub) -> None:
    p = subparser(sub, "export", "write a run's records as a paper-style Excel workbook "
                  "(the paper logged to Excel through openpyxl): every episode, every traced "
                  "step, the greedy evaluations and the manifest",
                  "  minerail export runs/reproduce --xlsx runs/reproduce/paper.xlsx\n"
                  "  minerail export runs/reproduce --xlsx summary.xlsx --no-traces")
    p.add_argument("run", help="a 'minerail reproduce' or 'minerail train' run folder")
    p.add_argument("--xlsx", required=True, help="output workbook (.xlsx)")
    p.add_argument("--no-traces", action="store_true",
                   help="leave the per-step traces out (a small workbook of the episodes, "
                   "greedy evaluations and manifest)")
    add_quiet(p)
    p.set_defaults(func=run)


NOTES = {
    "safety_index_m": "empty: +inf, no obstacle met in the episode (eq. 9 over an empty set)",
    "min_gap_m": "empty: +inf, no obstacle met in the episode",
    "gap_m": "empty: no obstacle ahead at this step (+inf)",
    "trip_time_s": "empty: NaN, the destination was not reached",
    "trip_ratio": "empty: NaN, the destination was not reached",
}


class _Table:
    """One Parquet table bound for one or more sheets (``base``, ``base-2``, ...)."""

    def __init__(self, base: str, path: Path):
        import pyarrow.parquet as pq

        self.base = base
        self.path = path
        self.file = pq.ParquetFile(path)
        self.schema = self.file.schema_arrow
        self.columns = list(self.schema.names)
        self.rows = self.file.metadata.num_rows
        per = EXCEL_MAX_ROWS - 1
        n = max(1, -(-self.rows // per))
        self.sheets = [base if i == 0 else f"{base}-{i + 1}" for i in range(n)]
        self.sheet_rows = {s: min(per, self.rows - i * per) if self.rows else 0
                           for i, s in enumerate(self.sheets)}

    def batches(self) -> Iterator:
        """Record batches of at most BATCH_ROWS rows, none across a sheet's end."""
        per = EXCEL_MAX_ROWS - 1
        done = 0
        for batch in self.file.iter_batches(batch_size=BATCH_ROWS):
            while batch.num_rows:
                room = per - done % per
                part, batch = batch.slice(0, room), batch.slice(room)
                yield done // per, part
                done += part.num_rows


def _damaged(path: Path, exc: Exception):
    from minerail.errors import ConfigError

    first = (str(exc).splitlines() or [type(exc).__name__])[0][:120]
    return ConfigError(f"{str(path)!r} is damaged or not a minerail Parquet table ({first}); "
                       "rebuild the run.")


def _count_non_finite(table: _Table, empty: dict, tick: Callable[[int], None]) -> None:
    """Decode every page of ``table`` (damage shows here, before anything is written) and
    count its +inf, -inf and NaN cells per sheet and column into ``empty``."""
    import pyarrow as pa
    import pyarrow.compute as pc

    floats = [i for i, f in enumerate(table.schema) if pa.types.is_floating(f.type)]
    try:
        for sheet, batch in table.batches():
            for i in floats:
                col = batch.column(i)
                nan = pc.sum(pc.is_nan(col)).as_py() or 0
                pos = pc.sum(pc.equal(col, float("inf"))).as_py() or 0
                neg = pc.sum(pc.equal(col, float("-inf"))).as_py() or 0
                if nan or pos or neg:
                    counts = empty.setdefault((table.sheets[sheet], table.columns[i]), {})
                    for kind, n in (("nan", nan), ("+inf", pos), ("-inf", neg)):
                        if n:
                            counts[kind] = counts.get(kind, 0) + n
            tick(batch.num_rows)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds for a bad page
        raise _damaged(table.path, exc) from None


def _xml_text(col):
    """Text cells: XML-escaped, without the control characters XML cannot hold."""
    import pyarrow.compute as pc

    col = pc.replace_substring_regex(col, "[\\x00-\\x08\\x0b\\x0c\\x0e-\\x1f]", "")
    for a, b in (("&", "&amp;"), ("<", "&lt;"), (">", "&gt;")):
        col = pc.replace_substring(col, a, b)
    return col


def _cells(col):
    """One column of a record batch as sheet XML cells (a string array): numbers as numbers,
    non-finite and missing values as empty cells, booleans as booleans, text inline."""
    import pyarrow as pa
    import pyarrow.compute as pc

    t = col.type
    if pa.types.is_dictionary(t):
        col = col.dictionary_decode()
        t = col.type
    empty = "<c/>"
    if pa.types.is_boolean(t):
        out = pc.if_else(col, '<c t="b"><v>1</v></c>', '<c t="b"><v>0</v></c>')
    elif pa.types.is_integer(t) or pa.types.is_floating(t):
        text = pc.binary_join_element_wise("<c><v>", pc.cast(col, pa.string()), "</v></c>",
                                           "")
        if pa.types.is_floating(t):
            text = pc.if_else(pc.is_finite(col), text, empty)
        out = text
    else:
        if not pa.types.is_string(t):  # large_string too: one batch fits a string array
            col = pc.cast(col, pa.string())
        out = pc.binary_join_element_wise('<c t="inlineStr"><is><t xml:space="preserve">',
                                          _xml_text(col), "</t></is></c>", "")
    return pc.fill_null(out, empty)


def _rows_xml(batch, first_row: int) -> bytes:
    """The ``<row>`` elements of ``batch``, numbered from ``first_row`` (1-based)."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc

    numbers = pa.array(np.arange(first_row, first_row + batch.num_rows, dtype=np.int64))
    start = pc.binary_join_element_wise('<row r="', pc.cast(numbers, pa.string()), '">', "")
    rows = pc.binary_join_element_wise(start, *(_cells(batch.column(i))
                                                for i in range(batch.num_columns)),
                                       "</row>", "")
    return "".join(rows.to_pylist()).encode("utf-8")


def _sheet_parts(frame: bytes) -> dict[str, str]:
    """{sheet name: its part in the zip} of the workbook openpyxl wrote."""
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(BytesIO(frame)) as zf:
        book = ET.fromstring(zf.read("xl/workbook.xml"))
        rels = ET.fromstring(zf.read("xl/_rels/workbook.xml.rels"))
    target = {r.get("Id", ""): r.get("Target", "")
              for r in rels.iter(f"{{{_PKG_REL_NS}}}Relationship")}
    parts = {}
    for sheet in book.iter(f"{{{_MAIN_NS}}}sheet"):
        t = target[sheet.get(f"{{{_REL_NS}}}id", "")]
        parts[sheet.get("name", "")] = t.lstrip("/") if t.startswith("/") else f"xl/{t}"
    return parts


def _frame(tables: list[_Table], manifest: dict, empty: dict) -> bytes:
    """The workbook without the table rows (a few kB, in memory): every sheet, the tables'
    headers (with the notes of their columns), the manifest and the notes."""
    import json

    from openpyxl import Workbook
    from openpyxl.cell import WriteOnlyCell
    from openpyxl.comments import Comment

    wb = Workbook(write_only=True)
    for table in tables:
        for name in table.sheets:
            ws = wb.create_sheet(name)
            cells = []
            for col in table.columns:
                cell = WriteOnlyCell(ws, value=col)
                if col in NOTES:
                    cell.comment = Comment(NOTES[col], "minerail")
                cells.append(cell)
            ws.append(cells)
    ws = wb.create_sheet("manifest")
    ws.append(["key", "value"])
    for k, v in sorted(manifest.items()):
        if k == "config":
            continue
        plain = isinstance(v, str | int | float) and not isinstance(v, bool)
        if isinstance(v, float) and v != v:
            plain = False
        ws.append([k, v if plain else json.dumps(v, sort_keys=True, allow_nan=True)])
    ws = wb.create_sheet("notes")
    ws.append(["Excel has no infinity or NaN: such values are written as empty cells, "
               "counted here per column."])
    ws.append(["sheet", "column", "+inf cells", "-inf cells", "NaN cells", "meaning"])
    for (sheet, col), counts in sorted(empty.items()):
        ws.append([sheet, col, counts.get("+inf", 0), counts.get("-inf", 0),
                   counts.get("nan", 0), NOTES.get(col, "empty cells: not a finite number")])
    buf = BytesIO()
    wb.save(buf)
    return buf.getvalue()


def _fill(frame: bytes, out: zipfile.ZipFile, tables: list[_Table],
          tick: Callable[[int], None]) -> None:
    """Copy the workbook ``frame`` into the zip ``out`` with the rows of ``tables`` in their
    sheets."""
    parts = _sheet_parts(frame)
    by_part = {parts[name]: (table, i) for table in tables
               for i, name in enumerate(table.sheets)}
    with zipfile.ZipFile(BytesIO(frame)) as src:
        batches = {id(t): t.batches() for t in tables}
        pending: dict[int, tuple[int, Any] | None] = {}
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename not in by_part:
                out.writestr(info.filename, data)
                continue
            table, index = by_part[info.filename]
            xml = data.decode("utf-8")
            cut = xml.index("</sheetData>")
            with out.open(info.filename, "w", force_zip64=True) as fh:
                fh.write(xml[:cut].encode("utf-8"))
                row = 2
                while True:
                    nxt = pending.pop(id(table), None) or next(batches[id(table)], None)
                    if nxt is None:
                        break
                    sheet, batch = nxt
                    if sheet != index:  # the next sheet's rows: keep them for it
                        pending[id(table)] = nxt
                        break
                    fh.write(_rows_xml(batch, row))
                    row += batch.num_rows
                    tick(batch.num_rows)
                fh.write(xml[cut:].encode("utf-8"))


def export_workbook(run_dir: Path, out: Path, traces: bool = True,
                    quiet: bool = True) -> dict[str, Any]:
    """Write the workbook of ``run_dir`` to ``out``; returns what went where (sheet names and
    row counts). The records are checked before anything is written; progress (rows checked
    and written) on stderr unless ``quiet``."""
    from minerail import progress
    from minerail.analysis import checks
    from minerail.analysis.report import GREEDY_FILE
    from minerail.errors import ConfigError
    from minerail.io import atomic_output

    run_dir = Path(run_dir)
    manifest = checks.check_run_records(run_dir, metrics=True, traces=None if traces else False)
    paths = [("episodes", run_dir / checks.METRICS)]
    if traces and (run_dir / checks.TRACES).exists():
        paths.append(("traces", run_dir / checks.TRACES))
    if (run_dir / GREEDY_FILE).exists() or (run_dir / GREEDY_FILE).is_symlink():
        paths.append(("greedy", run_dir / GREEDY_FILE))
    tables = []
    for base, path in paths:
        if path.is_symlink() or not path.is_file():
            raise ConfigError(f"{str(path)!r} is missing or not a regular file.")
        try:
            tables.append(_Table(base, path))
        except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds for a bad file
            raise _damaged(path, exc) from None
    total = sum(t.rows for t in tables)
    empty: dict[tuple[str, str], dict[str, int]] = {}
    with progress.bar(2 * total, f"export {out.name}: check and write {total:,} rows",
                      unit="row", quiet=quiet) as bar:
        for table in tables:
            _count_non_finite(table, empty, bar.update)
        frame = _frame(tables, manifest, empty)
        with atomic_output(out) as tmp, \
                zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as book:
            _fill(frame, book, tables, bar.update)
    sheets = {t.base: t.sheets for t in tables}
    sheets["manifest"] = ["manifest"]
    rows = {s: n for t in tables for s, n in t.sheet_rows.items()}
    rows["manifest"] = sum(1 for k in manifest if k != "config")
    return {"sheets": sheets, "rows": rows,
            "empty_cells": sum(sum(c.values()) for c in empty.values())}


def run(args) -> int:
    from minerail.commands._common import check_out_file
    from minerail.errors import ConfigError

    out = check_out_file(args.xlsx, "--xlsx", (".xlsx",))
    if not Path(args.run).is_dir():
        raise ConfigError(f"RUN {str(args.run)!r} is not a folder; give a run folder.")
    try:
        import openpyxl  # noqa: F401
    except ImportError:
        raise ConfigError("export needs openpyxl: pip install 'minerail[excel]'.") from None
    res = export_workbook(Path(args.run), out, traces=not args.no_traces, quiet=args.quiet)
    parts = []
    for what, names in res["sheets"].items():
        rows = sum(res["rows"][n] for n in names)
        where = names[0] if len(names) == 1 else f"{names[0]} .. {names[-1]}"
        parts.append(f"{what}: {rows} rows in sheet{'s' if len(names) > 1 else ''} {where}")
    print(f"wrote {out}: " + "; ".join(parts) + f"; {res['empty_cells']} non-finite values as "
          "empty cells (counted in sheet 'notes')")
    return 0
