"""``minerail sweep``: a grid of configurations times seeds, into one results table and figure.

Each cell of the grid is the base config with ``key=value`` overrides; each (cell, seed) is one
training run (the same job as ``reproduce``), run locally in parallel or on Ray. The table has
one row per run with the final-window metrics, and ``summary.csv`` one row per cell with means
and 95 % intervals over seeds.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from minerail import progress
from minerail.analysis.report import MET_COL, REWARD_COL, SAFETY_COL, paper_windows
from minerail.analysis.stats import RATE, mean_band
from minerail.config import Config, from_mapping, parse_override, set_path
from minerail.envs import env_id_of
from minerail.errors import ConfigError
from minerail.experiments.manifest import command_line, git_commit, package_versions
from minerail.experiments.parallel import Job, default_workers, run_jobs
from minerail.experiments.reproduce import (
    resumed_config,
    take_recorded,
    training_jobs,
    verified_runs,
    warm_up,
)
from minerail.io import (
    atomic_save_figure,
    atomic_write_json,
    atomic_write_text,
    check_folder,
    pyplot,
    read_manifest,
    write_parquet,
)

SHORTCUTS = {
    "alpha": "training.alpha",
    "gamma": "training.gamma",
    "schedule": "training.schedule",
    "smoothing": "mdp.smoothing_threshold_nm",
    "mu0": "adhesion.mu0",
    "action_step": "mdp.torque_step_nm",
}


MAX_SWEEP_RUNS = 100_000  # runs (cells x seeds): every cell's config is built before any work

#: what makes a sweep what it is, by setting and flag: a resume takes each from the sweep's
#: manifest when the command line omits it and refuses a different one (``--backend``,
#: ``--workers`` and ``--lanes`` change where the runs execute, not their results)
SWEEP_SETTINGS = {"grid": "--grid", "seeds": "--seeds", "first_seed": "--first-seed",
                  "episodes": "--episodes"}
SWEEP_DEFAULTS = {"seeds": 3, "first_seed": 0, "episodes": 500}


def _grid_text(grid: dict[str, list[Any]]) -> str:
    """A grid as text that compares keys in order and values by value (1 and 1.0 differ)."""
    return json.dumps([[k, [[type(v).__name__, v] for v in vs]] for k, vs in grid.items()])


def recorded_grid(manifest: dict[str, Any]) -> dict[str, list[Any]]:
    """The sweep's grid in the order its cells were named (the manifest's JSON keys are
    sorted; ``grid_keys`` keeps the order given)."""
    grid = manifest["grid"]
    order = manifest.get("grid_keys") or sorted(grid)
    return {k: list(grid[k]) for k in order}


def resume_sweep(out: Path, given: dict[str, Any], config: str | None,
                 overrides: list[str]) -> tuple[Config, dict[str, Any]]:
    """The config and :data:`SWEEP_SETTINGS` with which ``minerail sweep --resume``
    continues the sweep in ``out``: what the command line omits (None in ``given``) is the
    sweep's own, what it gives must be the sweep's, else a ConfigError names it; with no
    sweep in ``out`` the defaults fill what is omitted."""
    from minerail.config import resolve

    manifest = read_manifest(out)
    if manifest is None:
        return resolve(config, overrides), {
            k: SWEEP_DEFAULTS.get(k) if given.get(k) is None else given[k]
            for k in SWEEP_SETTINGS}
    if "grid" not in manifest or "base_config" not in manifest:
        raise ConfigError(f"--resume: {str(out)!r} does not hold a 'minerail sweep'; choose "
                          "another --out.")
    seeds = [int(s) for s in manifest["seeds"]]
    recorded = {"grid": recorded_grid(manifest), "seeds": len(seeds),
                "first_seed": seeds[0] if seeds else 0, "episodes": int(manifest["episodes"])}
    settings = take_recorded(out, given, recorded, SWEEP_SETTINGS, {"grid": _grid_text})
    return resumed_config(out, config, overrides, manifest["base_config"],
                          manifest.get("base_config_hash")), settings


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``key=v1,v2,...`` strings into {key: [values]} (values read as TOML scalars)."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--grid {item!r} must look like section.key=v1,v2,...")
        key, values = item.split("=", 1)
        key = SHORTCUTS.get(key.strip(), key.strip())
        parsed = [parse_override(f"{key}={v.strip()}")[1] for v in values.split(",") if
                  v.strip()]
        if not parsed:
            raise ConfigError(f"--grid {key} has no values.")
        seen = [json.dumps(v, sort_keys=True, default=str) for v in parsed]
        if len(set(seen)) != len(seen):
            raise ConfigError(f"--grid {key} repeats a value ({values.strip()!r}); give each "
                              "value once.")
        if key in grid:
            raise ConfigError(f"--grid {key} is given twice; give its values once.")
        if len(parsed) > 10_000:
            raise ConfigError(f"--grid {key} has {len(parsed)} values; allowed at most 10,000.")
        grid[key] = parsed
    return grid


def cells(base_raw: dict, grid: dict[str, list[Any]]) -> list[tuple[dict[str, Any], Any]]:
    """Every combination as (overrides, validated Config); invalid values fail here, before
    any training starts."""
    keys = list(grid)
    out = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        overrides = dict(zip(keys, combo, strict=True))
        raw = copy.deepcopy(base_raw)
        for k, v in overrides.items():
            set_path(raw, k, v)
        try:
            cfg = from_mapping(raw)
        except ConfigError as exc:
            raise ConfigError(f"sweep cell {overrides}: {exc}") from None
        out.append((overrides, cfg))
    return out


def _run_label(cell: str, _schedule: str, seed: int) -> str:
    """A training run's label in the sweep's progress: its cell and seed."""
    return f"{cell}/seed{seed}"


def cell_name(overrides: dict[str, Any]) -> str:
    text = ",".join(f"{k.split('.')[-1]}={v}" for k, v in overrides.items())
    digest = hashlib.sha256(json.dumps(overrides, sort_keys=True).encode()).hexdigest()[:8]
    safe = "".join(c if c.isalnum() or c in "=.,-_" else "_" for c in text)
    return f"{safe[:60]}-{digest}"


def _jobs(pending_cells, episodes: int, lanes: int, workers: int | None,
          backend: str) -> list[Job]:
    """The training jobs of every cell (a cell's runs share everything but the seed, so its
    seeds can be stepped together in lanes); ``lanes`` 0 splits each cell's seeds so that
    there are about as many jobs as workers."""
    n_workers = workers or default_workers()
    share = max(1, math.ceil(n_workers / max(len(pending_cells), 1)))
    jobs = []
    for overrides, cfg, pending in pending_cells:
        name = cell_name(overrides)
        jobs += training_jobs(pending, cfg, episodes, lanes, share, backend,
                              functools.partial(_run_label, name), prefix=f"{name}/")
    return jobs


def run_sweep(base_cfg: Config, grid: dict[str, list[Any]], seeds: list[int], episodes: int,
              out: Path, backend: str = "local", address: str | None = None,
              workers: int | None = None, quiet: bool = False,
              lanes: int = 0, resume: bool = False) -> pd.DataFrame:
    if not grid:
        raise ConfigError("sweep needs at least one --grid KEY=V1,V2 (or --alpha, --mu0, ...).")
    if episodes < 1 or not seeds:
        raise ConfigError("sweep needs --episodes >= 1 and --seeds >= 1.")
    if lanes < 0:
        raise ConfigError(f"--lanes = {lanes} must be >= 0 (0: automatic).")
    n_cells = math.prod(len(v) for v in grid.values())
    if n_cells * len(seeds) > MAX_SWEEP_RUNS:
        raise ConfigError(f"the sweep would train {n_cells:,} cells x {len(seeds)} seeds = "
                          f"{n_cells * len(seeds):,} runs; allowed at most {MAX_SWEEP_RUNS:,}.")
    grid_cells = cells(base_cfg.raw, grid)
    out = Path(out)
    check_folder(out, "--out")
    old = read_manifest(out)
    if old is not None and "grid" not in old:
        raise ConfigError(f"--out {str(out)!r} holds something other than a sweep; choose "
                          "another --out.")
    if old is not None and not resume:
        raise ConfigError(f"--out {str(out)!r} already holds a sweep; pass --resume to "
                          "continue it or choose another --out.")
    if old is not None:  # the sweep continues as it was, or not at all
        seeds_were = [int(s) for s in old.get("seeds", [])]
        take_recorded(out, {"grid": grid, "seeds": len(seeds), "first_seed": seeds[0],
                            "episodes": episodes},
                      {"grid": recorded_grid(old), "seeds": len(seeds_were),
                       "first_seed": seeds_were[0] if seeds_were else None,
                       "episodes": old.get("episodes")}, SWEEP_SETTINGS,
                      {"grid": _grid_text})
        if base_cfg.hash() != old.get("base_config_hash"):
            resumed_config(out, base_cfg, [], old["base_config"], old.get("base_config_hash"))
    check_folder(out / "runs")
    runs = []
    for overrides, cfg in grid_cells:
        check_folder(out / "runs" / cell_name(overrides), "cell folder")
        runs += [(cfg, cfg.training.schedule, seed, out / "runs" / cell_name(overrides) /
                  f"seed{seed}") for seed in seeds]
    _, verified, _ = verified_runs(runs, episodes, quiet, "sweep")  # before any work
    verified_dirs = {p[2] for p in verified}
    out.mkdir(parents=True, exist_ok=True)
    manifest = {"command": command_line(), "grid": grid, "grid_keys": list(grid),
                "seeds": seeds, "episodes": episodes,
                "base_config": base_cfg.raw, "base_config_hash": base_cfg.hash(),
                "env_id": env_id_of(base_cfg),
                "versions": package_versions(), "git_commit": git_commit(),
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    atomic_write_json(out / "manifest.json", manifest)
    pending_cells = []
    for overrides, cfg in grid_cells:
        cell_dir = out / "runs" / cell_name(overrides)
        pending = [(cfg.training.schedule, seed, cell_dir / f"seed{seed}") for seed in seeds]
        pending = [p for p in pending if p[2] in verified_dirs]
        if pending:
            pending_cells.append((overrides, cfg, pending))
    jobs = _jobs(pending_cells, episodes, lanes, workers, backend)
    if jobs:  # compile once in this process, before the workers fork
        first = pending_cells[0]
        warm_up(first[1], first[2][0][0], jobs)
    total = len(grid_cells) * len(seeds) * episodes  # the bar counts done + what is left
    bar = progress.bar(total, f"sweep {len(grid_cells)} cells x {len(seeds)} seeds",
                       initial=total - sum(job.units for job in jobs), quiet=quiet or not jobs)
    try:
        run_jobs(jobs, backend=backend, workers=workers, address=address,
                 on_progress=None if quiet else bar.update)
    finally:
        bar.close()
    rwin, swin = paper_windows(episodes)
    rows = []
    for overrides, _cfg in grid_cells:
        for seed in seeds:
            run_dir = out / "runs" / cell_name(overrides) / f"seed{seed}"
            m = pd.read_parquet(run_dir / "metrics.parquet")
            ok = ~m["failed"].astype(bool)
            rw = m[ok & m["episode"].between(*rwin)]
            sw = m[ok & m["episode"].between(*swin) & m[MET_COL].astype(bool)]
            rows.append({**{k: v for k, v in overrides.items()}, "seed": seed,
                         "final_reward": float(rw[REWARD_COL].mean()),
                         "final_safety_index_m": float(sw[SAFETY_COL].mean())
                         if len(sw) else np.nan,
                         "final_destination_rate": float(rw["destination_reached"].mean()),
                         "collisions": int(m["collisions"].sum()),
                         "failed_episodes": int(m["failed"].sum())})
    results = pd.DataFrame(rows)
    write_parquet(out / "results.parquet", results)
    atomic_write_text(out / "results.csv", results.to_csv(index=False))
    summary = summarise(results, list(grid))
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False))
    fig = sweep_figure(results, list(grid))
    atomic_save_figure(out / "sweep.png", fig)
    import matplotlib.pyplot as plt

    plt.close(fig)
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    atomic_write_json(out / "manifest.json", manifest)
    return summary


def summarise(results: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    rows = []
    for values, g in results.groupby(keys, sort=True, dropna=False):
        values = values if isinstance(values, tuple) else (values,)
        row = dict(zip(keys, values, strict=True))
        row["seeds"] = len(g)
        for col, bounds in (("final_reward", None), ("final_safety_index_m", None),
                            ("final_destination_rate", RATE)):
            m, lo, hi = mean_band(g[col].to_numpy(), bounds=bounds)
            row[col] = float(m)
            row[f"{col}_ci_low"] = float(lo)
            row[f"{col}_ci_high"] = float(hi)
        row["collisions"] = int(g["collisions"].sum())
        row["failed_episodes"] = int(g["failed_episodes"].sum())
        rows.append(row)
    return pd.DataFrame(rows)


def sweep_figure(results: pd.DataFrame, keys: list[str]):
    """One panel per swept key: final reward (mean and 95 % CI over seeds and the other keys'
    values) against the key's values."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), dpi=120,
                             squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        groups = list(results.groupby(key, sort=True))
        labels = [str(v) for v, _ in groups]
        means, los, his = [], [], []
        for _, g in groups:
            m, lo, hi = mean_band(g["final_reward"].to_numpy())
            means.append(float(m))
            los.append(float(m - lo) if np.isfinite(lo) else 0.0)
            his.append(float(hi - m) if np.isfinite(hi) else 0.0)
        x = np.arange(len(labels))
        ax.errorbar(x, means, yerr=[los, his], fmt="o-", capsize=4)
        ax.set_xticks(x, labels)
        ax.set_xlabel(key)
        ax.set_ylabel("final-window reward")
        ax.grid(alpha=0.3)
    fig.suptitle("sweep: final-window reward, mean and 95 % CI over seeds")
    fig.tight_layout()
    return fig
