"""The run folder of a training run: its files, Parquet tables and manifest.

::

    DIR/metrics.parquet    one row per episode (columns: analysis.metrics.COLUMNS, plus
                           schedule and seed)
    DIR/traces.parquet     per-step rows of the traced episodes (schedule, seed, episode,
                           step, time_s, position_m, speed_mps, torque_nm, proposed_torque_nm,
                           action, state, reward, gap_m, mu0)
    DIR/q_table.npz        the final Q-table (q, actions_nm); DIR/q_table.json its metadata
    DIR/manifest.json      resolved config, seed, schedule, versions, git commit, timings,
                           summary; written last: a run is complete when it says so
    DIR/checkpoint/        while the run is unfinished (see experiments.checkpoint)
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import sys
from pathlib import Path
from typing import Any

from minerail.agents.qtable import atomic_write
from minerail.errors import ConfigError

METRICS = "metrics.parquet"
TRACES = "traces.parquet"
QTABLE = "q_table.npz"
QTABLE_META = "q_table.json"
MANIFEST = "manifest.json"
RUN_KIND = "minerail-train"


def parquet_bytes(frame) -> bytes:
    """Parquet of a DataFrame without its index; the same frame gives the same bytes."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def write_parquet(path: str | Path, frame) -> dict[str, Any]:
    """Write ``frame``; returns the file's record (:func:`file_record`)."""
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


# ---- containment: names from records, paths inside the run folder, links -------------------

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


#: every file a training run writes into its folder (nothing else is ever removed)
RUN_FILES = (METRICS, TRACES, QTABLE, QTABLE_META, MANIFEST, "done.json", "fmu-worker.log")


def clear_run(run_dir: str | Path) -> None:
    """Remove the files a training run wrote (a damaged run before it is trained again):
    only the project's own names, links unlinked and never followed, other files kept."""
    from minerail.experiments import checkpoint as ck

    run_dir = check_folder(run_dir, "run folder")
    for name in RUN_FILES:
        f = run_dir / name
        if f.is_symlink() or f.is_file():
            f.unlink()
    ck.remove_checkpoint(run_dir)


# ---- verification of finished runs ----------------------------------------------------------


def file_record(path: str | Path, rows: int | None = None) -> dict[str, Any]:
    blob = Path(path).read_bytes()
    rec: dict[str, Any] = {"sha256": hashlib.sha256(blob).hexdigest(), "bytes": len(blob)}
    if rows is not None:
        rec["rows"] = rows
    return rec


def parquet_rows(path: str | Path) -> int:
    import pyarrow.parquet as pq

    return pq.ParquetFile(path).metadata.num_rows


def verify_files(run_dir: str | Path, records: dict[str, dict[str, Any]]) -> str | None:
    """None if every file in ``records`` ({name: file_record}) exists as a regular file with
    the recorded size, SHA-256 and row count; else what is wrong, in a few words."""
    run_dir = Path(run_dir)
    for name, rec in sorted(records.items()):
        if safe_name(name) != name:
            return f"the record names an unsafe file {name!r}"
        f = run_dir / name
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


def verify_run(run_dir: str | Path, manifest: dict[str, Any] | None = None) -> str | None:
    """None if the finished training run in ``run_dir`` is intact (its manifest complete, every
    file it names present with the recorded hash and rows, ``episodes`` metric rows); else
    what is wrong."""
    run_dir = Path(run_dir)
    if manifest is None:
        try:
            manifest = read_manifest(run_dir)
        except (OSError, ValueError):
            return f"{MANIFEST} cannot be read"
    if not isinstance(manifest, dict) or manifest.get("complete") is not True:
        return f"{MANIFEST} is missing or does not say the run is complete"
    records = manifest.get("file_records")
    if not isinstance(records, dict) or not records:
        return f"{MANIFEST} has no file hashes (written by an older minerail)"
    bad = verify_files(run_dir, records)
    if bad:
        return bad
    rows = records.get(METRICS, {}).get("rows")
    if manifest.get("episodes") is not None and rows != manifest.get("episodes"):
        return f"{METRICS} has {rows} rows for {manifest.get('episodes')} episodes"
    return None


def write_json(path: str | Path, data: Any) -> None:
    text = json.dumps(data, indent=2, sort_keys=True, default=_json_default)
    atomic_write(path, (text + "\n").encode())


def read_manifest(run_dir: str | Path) -> dict[str, Any] | None:
    """The run's manifest, None if it has none; a damaged one is a ConfigError."""
    path = Path(run_dir) / MANIFEST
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


def task_hash(cfg) -> str:
    """Hash of everything but ``[training]``: the task a Q-table was trained on."""
    d = cfg.to_dict()
    d.pop("training", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def identity_hash(cfg) -> str:
    """Hash of what determines a run's results (the training path and the checkpoint interval
    do not: the fused and Gymnasium paths give identical results)."""
    d = cfg.to_dict()
    training = dict(d.get("training", {}))
    training.pop("path", None)
    training.pop("checkpoint_every", None)
    d["training"] = training
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def environment_record() -> dict[str, Any]:
    """Package versions and the git commit (from the shared manifest helpers)."""
    from minerail.experiments.manifest import git_commit, package_versions

    return {"versions": package_versions(), "git_commit": git_commit(),
            "command": " ".join(sys.argv)}


def _json_default(obj: Any) -> Any:
    from minerail.experiments.manifest import json_default

    return json_default(obj)

