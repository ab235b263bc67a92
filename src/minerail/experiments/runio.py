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
import json
import sys
from pathlib import Path
from typing import Any

from minerail.config import Config
from minerail.experiments import checkpoint as ck
from minerail.experiments.manifest import git_commit, package_versions
from minerail.io import MANIFEST, check_folder, read_manifest, verify_files

METRICS = "metrics.parquet"
TRACES = "traces.parquet"
QTABLE = "q_table.npz"
QTABLE_META = "q_table.json"
RUN_KIND = "minerail-train"


#: every file a training run writes into its folder (nothing else is ever removed)
RUN_FILES = (METRICS, TRACES, QTABLE, QTABLE_META, MANIFEST, "done.json", "fmu-worker.log")


def clear_run(run_dir: str | Path) -> None:
    """Remove the files a training run wrote (a damaged run before it is trained again):
    only the project's own names, links unlinked and never followed, other files kept."""
    run_dir = check_folder(run_dir, "run folder")
    for name in RUN_FILES:
        f = run_dir / name
        if f.is_symlink() or f.is_file():
            f.unlink()
    ck.remove_checkpoint(run_dir)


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


def task_hash(cfg: Config) -> str:
    """Hash of everything but ``[training]``: the task a Q-table was trained on."""
    d = cfg.to_dict()
    d.pop("training", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def identity_hash(cfg: Config) -> str:
    """Hash of what determines a run's results (the training path and the checkpoint interval
    do not: the fused and Gymnasium paths give identical results)."""
    d = cfg.to_dict()
    training = dict(d.get("training", {}))
    training.pop("path", None)
    training.pop("checkpoint_every", None)
    d["training"] = training
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def run_identity(cfg: Config, shield: bool) -> dict[str, Any]:
    """What identifies a tabular training run (its manifest and checkpoint hold it; a resume
    or a reuse of the folder must match it): the kind, schedule, seed, episodes, the
    :func:`identity_hash` of the config and whether it trained behind the shield."""
    t = cfg.training
    return {"kind": RUN_KIND, "schedule": t.schedule, "seed": t.seed, "episodes": t.episodes,
            "identity_hash": identity_hash(cfg), "shield": bool(shield)}


def environment_record(cfg=None) -> dict[str, Any]:
    """Package versions and the git commit (from the shared manifest helpers), and with a
    config the env id whose reward the run used (``minerail.envs.env_id_of``)."""
    out = {"versions": package_versions(), "git_commit": git_commit(),
           "command": " ".join(sys.argv)}
    if cfg is not None:
        from minerail.envs import env_id_of

        out["env_id"] = env_id_of(cfg)
    return out
