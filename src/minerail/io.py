"""Files: the one place minerail writes and reads them (the bottom floor, beside records and
errors; it imports nothing of minerail but :mod:`minerail.errors`).

- atomic, durable writes (:func:`atomic_write`; :func:`atomic_output` for writers that need a
  file name): readers see the old file or the new one,
  never a part, and a written file survives a power cut;
- JSON (:func:`json_text`, :func:`atomic_write_json`, :func:`read_manifest`): sorted keys,
  NumPy scalars and arrays as numbers and lists, strict (RFC 8259: NaN and infinities are
  null, so JavaScript's ``JSON.parse``, jq and other strict readers read every file);
- Parquet (:func:`parquet_bytes`, :func:`write_parquet`, :func:`read_table`): zstd, without
  the frame's index, so the same frame gives the same bytes;
- NPZ (:func:`npz_bytes`, :func:`load_npz`): uncompressed, fixed timestamps, never pickles;
- PNG figures (:func:`pyplot`, :func:`atomic_save_figure`): matplotlib's headless backend;
- names and places (:func:`safe_name`, :func:`inside`, :func:`check_folder`) and file records
  (:func:`file_record`, :func:`verify_files`) of the folders minerail writes.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import sys
import tempfile
import zipfile
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

from minerail.errors import ConfigError

# ---- atomic writes ---------------------------------------------------------------------------


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def _fsync_folder(folder: Path) -> None:
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


@contextlib.contextmanager
def atomic_output(path: str | Path, keep_name: bool = False) -> Iterator[Path]:
    """A temporary file beside ``path`` (same folder, hidden name) for a writer that needs a
    file name (a zip, a GIF, an FMU); when the block ends it is fsynced and renamed over
    ``path``, then the folder fsynced; on any error it is removed and ``path`` is untouched.
    ``path`` is never opened: a link there is replaced by the new file, never written
    through. With ``keep_name`` the temporary file has ``path``'s own name, in a hidden
    temporary folder beside it, for a writer that records the file's name in the file
    (``torch.save`` names its archive after the file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix = f".{path.name[:200]}."
    folder = None
    if keep_name:
        folder = tempfile.mkdtemp(dir=path.parent, prefix=prefix, suffix=".tmp")
        tmp = os.path.join(folder, path.name)
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    else:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
        os.close(fd)
    try:
        try:
            yield Path(tmp)
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file normal permissions
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    finally:
        if folder is not None:
            with contextlib.suppress(OSError):
                os.rmdir(folder)
    _fsync_folder(path.parent)


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably (:func:`atomic_output`): readers see
    the old file or the new one, never a part."""
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, text.encode("utf-8"))


# ---- JSON ------------------------------------------------------------------------------------


def json_default(obj: Any) -> Any:
    """JSON for numpy scalars and arrays and paths (``json.dumps(default=...)``)."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


#: what a null stands for in the files minerail writes; a JSON object that had a value that is
#: not a finite number carries it as ``null_note`` (:func:`atomic_write_json`)
NULL_NOTE = ("null stands for a value that is not a finite number: in a config, a value left "
             "unset (NaN, so the rule its parameter names applies, e.g. mdp.destination_m "
             "null: the end of the track); elsewhere an infinity or a mean over nothing (e.g. "
             "the safety index of episodes that met no obstacle)")


def strict_json(data: Any) -> tuple[Any, int]:
    """``data`` with NumPy values as plain Python ones and every float that is not finite
    (NaN, +-inf) as None: (the copy, how many were replaced). Standard JSON has no NaN or
    infinity; Python's ``json`` would write the bare words ``NaN`` and ``Infinity``."""
    count = 0

    def walk(obj: Any) -> Any:
        nonlocal count
        if isinstance(obj, dict):
            return {k: walk(v) for k, v in obj.items()}
        if isinstance(obj, list | tuple):
            return [walk(v) for v in obj]
        if isinstance(obj, np.ndarray):
            return walk(obj.tolist())
        if isinstance(obj, np.generic):
            obj = obj.item()
        if isinstance(obj, float) and not math.isfinite(obj):
            count += 1
            return None
        return obj

    return walk(data), count


def json_text(data: Any, indent: int = 2) -> str:
    """``data`` as strict JSON text (:func:`strict_json`): sorted keys, NumPy values as plain
    numbers, a final newline."""
    return json.dumps(strict_json(data)[0], indent=indent, sort_keys=True,
                      default=json_default, allow_nan=False) + "\n"


def print_json(data: Any) -> None:
    """``data`` as JSON text on standard output."""
    sys.stdout.write(json_text(data))


def atomic_write_json(path: str | Path, data: Any, indent: int = 2) -> None:
    """Write ``data`` as strict JSON (:func:`json_text`) atomically; an object that had a
    value that is not a finite number gets the key ``null_note`` (:data:`NULL_NOTE`)."""
    if isinstance(data, dict) and strict_json(data)[1]:
        data = {**data, "null_note": NULL_NOTE}
    atomic_write(path, json_text(data, indent).encode("utf-8"))



MANIFEST = "manifest.json"


def read_manifest(folder: str | Path, name: str = MANIFEST) -> dict[str, Any] | None:
    """The JSON object ``folder/name`` (a run's manifest), None if there is none; a damaged
    one is a ConfigError."""
    path = Path(folder) / name
    if not path.exists() and not path.is_symlink():
        return None
    try:
        if path.is_symlink() or not path.is_file():
            raise ValueError("not a regular file")
        if path.stat().st_size > 64 * 2**20:
            raise ValueError("larger than 64 MiB")
        data = json.loads(path.read_text())
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{str(path)!r} is damaged ({exc}); delete the run folder or choose "
                          "another --out.") from None
    return data


# ---- Parquet ---------------------------------------------------------------------------------


def parquet_bytes(frame) -> bytes:
    """Parquet (zstd) of a DataFrame without its index; the same frame gives the same bytes."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    buf = BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def write_parquet(path: str | Path, frame) -> dict[str, Any]:
    """Write ``frame`` atomically; returns the file's record (:func:`file_record`)."""
    blob = parquet_bytes(frame)
    atomic_write(path, blob)
    return {"sha256": hashlib.sha256(blob).hexdigest(), "bytes": len(blob), "rows": len(frame)}


def read_table(path: str | Path, **kwargs):
    """A Parquet table the project wrote; a damaged or foreign file is a ConfigError."""
    import pandas as pd

    path = Path(path)
    if path.is_symlink() or not path.is_file():
        raise ConfigError(f"{str(path)!r} is missing or not a regular file.")
    try:
        return pd.read_parquet(path, **kwargs)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds for a bad file
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:120]
        raise ConfigError(f"{str(path)!r} is damaged or not a minerail Parquet table "
                          f"({first}); rebuild the run.") from None


def parquet_rows(path: str | Path) -> int:
    import pyarrow.parquet as pq

    return pq.ParquetFile(path).metadata.num_rows


# ---- NPZ -------------------------------------------------------------------------------------

_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """The bytes of an uncompressed ``.npz`` of ``arrays``, identical for identical arrays
    (sorted names, fixed timestamps). Readable by :func:`numpy.load` with allow_pickle=False."""
    buf = BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            arr = np.asarray(arrays[name])
            if arr.dtype == object:
                raise TypeError(f"array {name!r} has dtype object; refusing to pickle it")
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            member = BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` (never pickles); a file that is not one (a plain ``.npy``,
    text) is a ValueError."""
    if not zipfile.is_zipfile(path):
        raise ValueError("not an .npz archive (a zip of .npy arrays)")
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


# ---- figures ---------------------------------------------------------------------------------


def pyplot():
    """``matplotlib.pyplot`` on the headless Agg backend (figures are files here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def atomic_save_figure(path: str | Path, fig, dpi: float | None = None) -> None:
    """Save ``fig`` as PNG atomically (``dpi``: matplotlib's default if None)."""
    buf = BytesIO()
    fig.savefig(buf, format="png", **({} if dpi is None else {"dpi": dpi}))
    atomic_write(path, buf.getvalue())


# ---- names, places and records of the folders minerail writes -------------------------------

_UNSAFE = re.compile(r"[^A-Za-z0-9._+=-]+")


def safe_name(text: Any, limit: int = 80) -> str:
    """``text`` as one file-name component: letters, digits and ``._+=-`` only, no leading
    dot, at most ``limit`` characters (a schedule name ``../../x`` becomes ``x``)."""
    name = _UNSAFE.sub("_", str(text)).strip("._")
    return (name or "_")[:limit]


def inside(root: str | Path, path: str | Path, what: str = "file") -> Path:
    """``path`` if it resolves (links followed) inside ``root``, else ConfigError."""
    r = Path(root).resolve()
    p = Path(path).resolve()
    if p != r and r not in p.parents:
        raise ConfigError(f"{what} {str(path)!r} lies outside the folder {str(root)!r}; "
                          "refusing to write there.")
    return Path(path)


def check_folder(path: str | Path, what: str = "folder") -> Path:
    """A folder minerail writes into: a real folder (not a link, not a file) or absent."""
    path = Path(path)
    if path.is_symlink():
        raise ConfigError(f"{what} {str(path)!r} is a symbolic link; minerail writes and "
                          "clears only real folders of its own. Remove the link or choose "
                          "another --out.")
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{what} {str(path)!r} exists and is not a folder.")
    return path


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def file_record(path: str | Path, rows: int | None = None) -> dict[str, Any]:
    blob = Path(path).read_bytes()
    rec: dict[str, Any] = {"sha256": hashlib.sha256(blob).hexdigest(), "bytes": len(blob)}
    if rows is not None:
        rec["rows"] = rows
    return rec


def verify_files(folder: str | Path, records: dict[str, dict[str, Any]]) -> str | None:
    """None if every file in ``records`` ({name: file_record}) exists as a regular file with
    the recorded size, SHA-256 and row count; else what is wrong, in a few words."""
    folder = Path(folder)
    for name, rec in sorted(records.items()):
        if safe_name(name) != name:
            return f"the record names an unsafe file {name!r}"
        f = folder / name
        if f.is_symlink() or not f.is_file():
            return f"{name} is missing"
        if f.stat().st_size != rec.get("bytes"):
            return f"{name} has {f.stat().st_size} bytes, not the {rec.get('bytes')} recorded"
        if file_record(f)["sha256"] != rec.get("sha256"):
            return f"{name} does not match the SHA-256 recorded"
        if "rows" in rec and name.endswith(".parquet"):
            try:
                n = parquet_rows(f)
            except Exception as exc:  # noqa: BLE001 - any unreadable file is damage
                return f"{name} cannot be read ({type(exc).__name__})"
            if n != rec["rows"]:
                return f"{name} has {n} rows, not the {rec['rows']} recorded"
    return None
