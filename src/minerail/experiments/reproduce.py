"""``minerail reproduce``: the paper's evaluation (Figs. 9 to 11) over many seeds.

Trains every schedule (linear and IEG by default) for every seed with the fused Q-learning
trainer, one job per (schedule, seed), in parallel on the local cores or on Ray; then gathers
the per-episode metrics and traces into the run folder and builds the figures and reports from
those saved records (:mod:`minerail.analysis.report`).

Run folder::

    manifest.json            resolved config, seeds, versions, git commit, timings
    runs/<schedule>-seed<k>/ one training run each (metrics, traces, Q-table, checkpoint)
    metrics.parquet          all per-episode metrics (schedule, seed, episode, ...)
    traces.parquet           all sampled per-step traces
    figures/*.png, summary.json, summary.md, report.html
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from minerail import progress
from minerail.config import Config
from minerail.envs import env_id_of
from minerail.errors import ConfigError
from minerail.experiments import runio
from minerail.experiments.checkpoint import checkpoint_episode
from minerail.experiments.greedy import GreedySpec
from minerail.experiments.manifest import command_line, git_commit, package_versions
from minerail.experiments.parallel import Job, default_workers, run_jobs
from minerail.io import (
    atomic_output,
    atomic_write_json,
    check_folder,
    read_manifest,
    strict_json,
    write_parquet,
)

DONE_MARK = "done.json"


@dataclass(frozen=True)
class ReproduceOptions:
    seeds: int = 10
    first_seed: int = 0
    episodes: int = 500
    schedules: tuple[str, ...] = ("linear", "ieg")
    backend: str = "local"
    address: str | None = None
    workers: int | None = None
    lanes: int = 0  # runs stepped together per job; 0: the pending runs split over the workers
    resume: bool = False
    quiet: bool = False
    greedy_every: int = 100  # greedy evaluation of the tables every K episodes (0: none)
    greedy_scenarios: int = 10  # fixed seeded scenarios per family of each evaluation

    def validate(self) -> None:
        if self.seeds < 2:
            raise ConfigError(f"--seeds = {self.seeds} is too few for confidence intervals; "
                              "allowed >= 2.")
        if self.episodes < 1:
            raise ConfigError(f"--episodes = {self.episodes} must be >= 1.")
        if self.first_seed < 0:
            raise ConfigError(f"--first-seed = {self.first_seed} must be >= 0.")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"--workers = {self.workers} must be >= 1.")
        if self.lanes < 0:
            raise ConfigError(f"--lanes = {self.lanes} must be >= 0 (0: automatic).")
        from minerail.agents.schedules import KINDS

        for s in self.schedules:
            if s not in KINDS:
                raise ConfigError(f"--schedules: {s!r} is not a schedule; choose from "
                                  f"{', '.join(KINDS)}.")
        if self.greedy_every < 0:
            raise ConfigError(f"--greedy-every = {self.greedy_every} must be >= 0 (0: no "
                              "greedy evaluation).")
        if self.greedy_scenarios < 1:
            raise ConfigError(f"--greedy-scenarios = {self.greedy_scenarios} must be >= 1.")
        if self.backend not in ("local", "ray"):
            raise ConfigError(f"--backend = {self.backend!r}; choose local or ray.")


#: the settings that make a reproduce run what it is, by option field and flag: a resume takes
#: each from the run's manifest when the command line omits it and refuses a different one
#: (``--backend``, ``--workers`` and ``--lanes`` change where and how the runs execute, not
#: their results, so a resume may change them)
RUN_SETTINGS = {"seeds": "--seeds", "first_seed": "--first-seed", "episodes": "--episodes",
                "schedules": "--schedules", "greedy_every": "--greedy-every",
                "greedy_scenarios": "--greedy-scenarios"}


def recorded_settings(manifest: dict[str, Any]) -> dict[str, Any]:
    """The :data:`RUN_SETTINGS` of a reproduce run, read from its manifest (one written before
    the manifest recorded its greedy options: read from its greedy evaluation)."""
    seeds = [int(s) for s in manifest["seeds"]]
    spec = manifest.get("greedy") or {}
    options = manifest.get("options") or {}
    default = ReproduceOptions()
    return {"seeds": len(seeds), "first_seed": seeds[0] if seeds else default.first_seed,
            "episodes": int(manifest["episodes"]),
            "schedules": tuple(str(s) for s in manifest["schedules"]),
            "greedy_every": int(options.get("greedy_every", spec.get("every", 0))),
            "greedy_scenarios": int(options.get("greedy_scenarios", spec.get(
                "scenarios", default.greedy_scenarios)))}


def _shown(key: str, value: Any) -> str:
    if isinstance(value, dict):  # a sweep's grid
        return " ".join(f"{k}={','.join(str(v) for v in vs)}" for k, vs in value.items())
    return ",".join(str(v) for v in value) if isinstance(value, list | tuple) else str(value)


def resume_settings(out: Path, given: dict[str, Any], config: str | None,
                    overrides: list[str]) -> tuple[Config, dict[str, Any]]:
    """The config and :data:`RUN_SETTINGS` with which ``minerail reproduce --resume``
    continues the run in ``out``: a setting the command line omits (None in ``given``) is the
    run's own, one it gives must be the run's, else a ConfigError names it. ``config`` None
    is the run's config; ``overrides`` (``--set``) apply on top of it and must leave it as it
    was. With no run in ``out`` the resume starts one: the defaults fill what is omitted."""
    from minerail.config import resolve

    manifest = read_manifest(out)
    if manifest is None:
        defaults = dataclasses.asdict(ReproduceOptions())
        return (resolve(config, overrides),
                {k: defaults[k] if given.get(k) is None else given[k] for k in RUN_SETTINGS})
    if "seeds" not in manifest or "schedules" not in manifest or "config_raw" not in manifest:
        raise ConfigError(f"--resume: {str(out)!r} does not hold a 'minerail reproduce' run; "
                          "choose another --out.")
    settings = take_recorded(out, given, recorded_settings(manifest), RUN_SETTINGS,
                             {"schedules": set})
    return resumed_config(out, config, overrides, manifest["config_raw"],
                          manifest.get("config_hash")), settings


def take_recorded(out: Path, given: dict[str, Any], recorded: dict[str, Any],
                  flags: dict[str, str], compare_as: dict[str, Callable] | None = None
                  ) -> dict[str, Any]:
    """A resume's settings: each of ``flags`` ({key: flag}) the command line omits (None in
    ``given``) is the run's (``recorded``); one it gives must equal the run's (both seen
    through ``compare_as[key]`` if given, e.g. ``set`` where order does not matter), else a
    ConfigError names the flag and both values."""
    compare_as = compare_as or {}
    settings = {}
    for key, flag in flags.items():
        value, was = given.get(key), recorded[key]
        seen = compare_as.get(key, lambda v: v)
        if value is not None and seen(value) != seen(was):
            raise ConfigError(f"--resume: {flag} {_shown(key, value)} differs from the run in "
                              f"{str(out)!r} ({flag} {_shown(key, was)}); omit {flag} to "
                              "continue that run, or choose another --out for a new one.")
        settings[key] = was
    return settings


def resumed_config(out: Path, config: str | Config | None, overrides: list[str],
                   raw: dict[str, Any],
                   config_hash: str | None, hash_of: Callable[[Config], str] | None = None,
                   prepare: Callable[[Config], Config] | None = None) -> Config:
    """A resume's config: the run's (``raw``) when ``config`` is None, with ``overrides``
    (``--set``) on top; it must be the run's (``config_hash``, of ``hash_of``: default
    :meth:`Config.hash`; ``prepare`` applies the run's other settings before both the hash and
    the comparison), else a ConfigError names the first value that differs."""
    from minerail.config import flat_keys, from_mapping, resolve

    hash_of = hash_of or Config.hash
    prepare = prepare or (lambda c: c)
    was = from_mapping(raw)
    cfg = resolve(was if config is None else config, overrides)
    if hash_of(prepare(cfg)) != config_hash:
        a, b = (flat_keys(strict_json(prepare(c).to_dict())[0]) for c in (cfg, was))
        keys = sorted(set(a) | set(b), key=lambda k: (k in ("name", "description"), k))
        key = next((k for k in keys if a.get(k) != b.get(k)), None)  # a value before a name
        what = "another config or version" if key is None else \
            f"{key} = {a.get(key)!r} here, {b.get(key)!r} in the run"
        raise ConfigError(f"--resume: the config differs from the run in {str(out)!r} "
                          f"({what}); omit --config and --set to continue that run with its "
                          "own config, or choose another --out for a new one.")
    return cfg


def run_name(schedule: str, seed: int) -> str:
    return f"{schedule}-seed{seed}"


def train_job(cfg: Config, schedule: str, episodes: int, seed: int, out_dir: str,
              progress=None, greedy: GreedySpec | None = None) -> dict[str, Any]:
    """One (schedule, seed) training run of ``cfg``; importable top-level so workers can run
    it."""
    from minerail.experiments.train import train_run

    out = Path(out_dir)
    started = time.perf_counter()
    train_run(cfg, schedule=schedule, episodes=episodes, seed=seed, out_dir=out, resume=True,
              quiet=True, progress=progress, greedy=greedy)
    record = {"schedule": schedule, "seed": seed, "episodes": episodes,
              "wall_s": time.perf_counter() - started}
    atomic_write_json(out / DONE_MARK, record)
    return record


def group_job(cfg: Config, runs: list[dict[str, Any]], episodes: int,
              progress=None, greedy: GreedySpec | None = None) -> dict[str, Any]:
    """Several (schedule, seed) runs of ``cfg`` stepped together (:func:`train_group`), each
    marked done as it finishes; importable top-level so workers can run it."""
    from minerail.experiments.train import train_group

    started = time.perf_counter()
    records: dict[str, Any] = {}

    def mark(res: dict[str, Any]) -> None:
        record = {"schedule": res["schedule"], "seed": res["seed"], "episodes": episodes,
                  "wall_s": time.perf_counter() - started, "lanes": len(runs)}
        atomic_write_json(Path(res["out_dir"]) / DONE_MARK, record)
        records[run_name(res["schedule"], res["seed"])] = record

    train_group(cfg, [(r["schedule"], r["seed"], r["out_dir"]) for r in runs], episodes,
                resume=True, quiet=True, progress=progress, on_run_done=mark, greedy=greedy)
    return {"runs": records}


def warm_up(cfg: Config, schedule: str, jobs: list[Job], greedy: bool = False) -> None:
    """Compile the kernels ``jobs`` will run (the single-run fused trainer for a
    :func:`train_job`, the lanes kernel for a :func:`group_job`) once in this process before
    the workers start: forked workers inherit the compiled code and Ray workers load it from
    the on-disk cache of compiled code, instead of each compiling it again."""
    import tempfile

    from minerail.experiments.train import train_group, train_run

    short = cfg.replace(**{"mdp.run_time_s": 0.1})
    with tempfile.TemporaryDirectory(prefix="minerail-warmup-") as tmp:
        if any(job.func is group_job for job in jobs):
            train_group(short, [(schedule, 0, Path(tmp) / "lanes")], 1, quiet=True)
        if any(job.func is train_job for job in jobs):
            train_run(short, schedule=schedule, episodes=1, seed=0, out_dir=Path(tmp) / "run",
                      quiet=True)
    if greedy and jobs:
        from minerail.experiments.greedy import warm_up as greedy_warm_up

        greedy_warm_up(cfg, cfg.mdp.action_grid().shape[0])


def training_jobs(pending: list[tuple[str, int, Path]], cfg: Config, episodes: int,
                  lanes: int, workers: int, backend: str, name: Callable[[str, int], str],
                  prefix: str = "", greedy: GreedySpec | None = None) -> list[Job]:
    """The jobs that train ``pending`` runs [(schedule, seed, run dir)] of ``cfg`` (the workers
    receive the Config itself): groups of
    ``lanes`` runs stepped together (0: the runs split as evenly as possible over ``workers``
    jobs; on Ray, whose cluster size is not known here, one run per task), round robin so
    that a group mixes schedules. A group of one run is a :func:`train_job` named
    ``name(schedule, seed)``, a larger one a :func:`group_job` named ``prefix + "group<g>"``;
    ``greedy`` (a GreedySpec) adds the greedy evaluation to every run. A job's units are
    the episodes its runs have left (a resumed run continues from its checkpoint), so a
    progress count of done + units is the whole run."""
    if not pending:
        return []
    if lanes == 0 and backend == "ray":
        lanes = 1
    n_jobs = (max(1, min(workers, len(pending))) if lanes == 0
              else math.ceil(len(pending) / lanes))
    jobs = []
    for g in range(n_jobs):
        group = pending[g::n_jobs]
        # the episodes left: a run continues from its checkpoint
        units = sum(episodes - min(episodes, checkpoint_episode(d)) for _, _, d in group)
        if len(group) == 1:
            sc, sd, d = group[0]
            jobs.append(Job(name(sc, sd), train_job,
                            {"cfg": cfg, "schedule": sc, "episodes": episodes,
                             "seed": sd, "out_dir": str(d), "greedy": greedy}, units=units))
        else:
            jobs.append(Job(f"{prefix}group{g}", group_job,
                            {"cfg": cfg, "episodes": episodes,
                             "runs": [{"schedule": sc, "seed": sd, "out_dir": str(d)}
                                      for sc, sd, d in group], "greedy": greedy},
                            units=units))
    return jobs


def reproduce(cfg: Config, opts: ReproduceOptions, out: Path) -> dict[str, Any]:
    """Train, gather, report. Returns the summary."""
    opts.validate()
    out = Path(out)
    manifest_path = out / "manifest.json"
    seeds = list(range(opts.first_seed, opts.first_seed + opts.seeds))
    resumed: dict[str, Any] = {}  # a resume keeps the run's start time and adds its own
    check_folder(out, "--out")
    if manifest_path.exists() or manifest_path.is_symlink():
        if not opts.resume:
            raise ConfigError(f"--out {str(out)!r} already holds a run; pass --resume to "
                              "continue it or choose another --out.")
        old = read_manifest(out) or {}
        if old.get("started"):
            resumed = {"started": old["started"],
                       "resumed": [*old.get("resumed", []),
                                   time.strftime("%Y-%m-%dT%H:%M:%S%z")]}
        if "seeds" not in old or "schedules" not in old:
            raise ConfigError(f"--resume: {str(out)!r} does not hold a 'minerail reproduce' "
                              "run; choose another --out.")
        if old.get("config_hash") != cfg.hash() or old.get("episodes") != opts.episodes:
            raise ConfigError(f"--resume: the run in {str(out)!r} used another config or "
                              "episode count; resume it with the same --config/--set/--episodes.")
    spec = greedy_spec_of(cfg, opts)
    spec_record = None if spec is None else spec.as_dict()
    if manifest_path.exists() and (read_manifest(out) or {}).get("greedy") != spec_record:
        raise ConfigError(f"--resume: the run in {str(out)!r} used another greedy evaluation; "
                          "resume it with the same --greedy-every/--greedy-scenarios.")
    for sub in ("runs", "figures"):
        check_folder(out / sub)
    pending_runs = _verified_runs(cfg, opts, out, seeds)
    out.mkdir(parents=True, exist_ok=True)
    manifest: dict[str, Any] = {
        "command": command_line(),
        "config_name": cfg.name,
        "config_hash": cfg.hash(),
        "config": cfg.to_dict(),
        "config_raw": cfg.raw,
        "seeds": seeds,
        "schedules": list(opts.schedules),
        "episodes": opts.episodes,
        "backend": opts.backend,
        "lanes": opts.lanes,
        "greedy": spec_record,
        "options": {"greedy_every": opts.greedy_every,
                    "greedy_scenarios": opts.greedy_scenarios},
        "env_id": env_id_of(cfg),
        "versions": package_versions(),
        "git_commit": git_commit(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **resumed,
    }
    fresh = not (manifest_path.exists() or manifest_path.is_symlink())
    atomic_write_json(manifest_path, manifest)

    done, pending = pending_runs
    jobs = training_jobs(pending, cfg, opts.episodes, opts.lanes,
                         opts.workers or default_workers(), opts.backend, run_name,
                         greedy=spec)
    lanes = any(job.func is group_job for job in jobs)
    t0 = time.perf_counter()
    warm_up(cfg, opts.schedules[0], jobs, greedy=spec is not None)
    how = f", {len(jobs)} jobs of lanes" if lanes else ""
    n_runs = len(opts.schedules) * len(seeds)
    total = n_runs * opts.episodes  # the bar counts the whole run: done + what is left
    bar = progress.bar(total, f"reproduce {n_runs} runs ({len(done)} already done{how})",
                       initial=total - sum(job.units for job in jobs),
                       quiet=opts.quiet or not jobs)

    finished: list[str] = []

    def on_done(key: str, res: dict) -> None:
        done.update(res["runs"] if "runs" in res else {key: res})
        finished.append(key)
        bar.set_postfix_str(f"finished {len(done)}/{n_runs}")

    try:
        run_jobs(jobs, backend=opts.backend, workers=opts.workers, address=opts.address,
                 on_progress=None if opts.quiet else bar.update, on_done=on_done)
    except ConfigError:
        if fresh and not finished:  # refused before any run (Ray would not start): the folder
            manifest_path.unlink(missing_ok=True)  # is left so that a plain retry works
        raise
    finally:
        bar.close()
    train_wall = time.perf_counter() - t0

    # the report: gathering the records and building it take seconds to tens of seconds
    report = progress.bar(3, "report", unit="step", quiet=opts.quiet)  # 2 + build_report's 1
    progress.step(report, "gathering the runs' metrics and traces")
    write_parquet(out / "metrics.parquet", gather(out, opts.schedules, seeds))
    report.update()
    progress.step(report, "gathering the greedy evaluations")
    gather_greedy(out, opts.schedules, seeds)
    report.update()
    from minerail.analysis.report import build_report

    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    manifest["timings"] = {"train_wall_s": train_wall,
                           "runs": {k: v.get("wall_s") for k, v in sorted(done.items())}}
    atomic_write_json(manifest_path, manifest)
    try:
        summary = build_report(out, cfg, report)
    finally:
        report.close()
    manifest["timings"]["total_wall_s"] = time.perf_counter() - t0
    atomic_write_json(manifest_path, manifest)
    return summary


def greedy_spec_of(cfg: Config, opts: ReproduceOptions) -> GreedySpec | None:
    """The run's greedy evaluation (None: off, or an external simulator, which the compiled
    greedy loop cannot step)."""
    from minerail.experiments.greedy import greedy_spec

    if cfg.backend.kind != "builtin":
        return None
    return greedy_spec(cfg, opts.greedy_every, opts.greedy_scenarios)


def gather_greedy(out: Path, schedules, seeds) -> None:
    """The runs' greedy evaluations into ``greedy.parquet`` (none: no file)."""
    from minerail.analysis.report import GREEDY_FILE
    from minerail.experiments import greedy

    frames = []
    for schedule in schedules:
        for seed in seeds:
            g = greedy.load_run(out / "runs" / run_name(schedule, seed))
            if g is not None:
                frames.append(_tagged(g, schedule, seed))
    if frames:
        write_parquet(out / GREEDY_FILE, pd.concat(frames, ignore_index=True))


def read_done(run_dir: Path, schedule: str, seed: int, episodes: int) -> dict[str, Any] | None:
    """The run's done mark if it is intact and names this run, else None."""
    mark = run_dir / DONE_MARK
    try:
        if mark.is_symlink() or not mark.is_file() or mark.stat().st_size > 2**16:
            return None
        record = json.loads(mark.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or (record.get("schedule"), record.get("seed"),
                                        record.get("episodes")) != (schedule, seed, episodes):
        return None
    return record


def verified_runs(runs: list[tuple[Any, str, int, Path]], episodes: int, quiet: bool,
                  where: str) -> tuple[dict[str, Any], list[tuple[str, int, Path]], list[int]]:
    """Sort runs [(config, schedule, seed, run dir)] of a reproduce or sweep folder into done
    ones (their done marks, by run name) and pending ones, trusting no file: a run counts as
    done only if its done mark names it and its manifest, hashes and row counts check out
    (:func:`minerail.experiments.train.run_status`). A damaged run is cleared (the project's
    files only) and trained again; a run of other settings is refused. Returns (done,
    pending [(schedule, seed, dir)], indices of the pending runs)."""
    import sys

    from minerail.experiments.train import run_status

    done: dict[str, Any] = {}
    pending: list[tuple[str, int, Path]] = []
    index: list[int] = []
    for i, (cfg, schedule, seed, run_dir) in enumerate(runs):
        check_folder(run_dir, "run folder")
        status, why = run_status(cfg, schedule, episodes, seed, run_dir)
        if status == "other":
            raise ConfigError(f"{where}: the run folder {str(run_dir)!r} holds a run of other "
                              f"settings ({why}); choose another --out.")
        record = read_done(run_dir, schedule, seed, episodes) if status == "ok" else None
        if record is not None:
            done[run_dir.name] = record
            continue
        if status == "damaged":
            if not quiet:
                sys.stderr.write(f"minerail: note: {run_dir} is damaged ({why}); training it "
                                 "again.\n")
            runio.clear_run(run_dir)
        pending.append((schedule, seed, run_dir))
        index.append(i)
    return done, pending, index


def _verified_runs(cfg: Config, opts: ReproduceOptions, out: Path, seeds: list[int]):
    runs = [(cfg, sc, sd, out / "runs" / run_name(sc, sd)) for sc in opts.schedules
            for sd in seeds]
    done, pending, _ = verified_runs(runs, opts.episodes, opts.quiet, "--resume")
    return done, pending


def gather(out: Path, schedules, seeds) -> pd.DataFrame:
    """Concatenate the runs' metrics (returned) and stream their traces into
    ``traces.parquet`` one run at a time (traces are large; memory stays flat), written
    atomically (:func:`minerail.io.atomic_output`: on an error, e.g. a full disk, no partial
    file is left behind); no file if no run has traces."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    runs = [(schedule, seed, out / "runs" / run_name(schedule, seed)) for schedule in schedules
            for seed in seeds]
    mframes = [_tagged(pd.read_parquet(run_dir / "metrics.parquet"), schedule, seed)
               for schedule, seed, run_dir in runs]
    traced = [(schedule, seed, run_dir / "traces.parquet") for schedule, seed, run_dir in runs
              if (run_dir / "traces.parquet").exists()]
    if traced:
        with atomic_output(out / "traces.parquet") as tmp:
            writer = None
            try:
                for schedule, seed, tp in traced:
                    table = pa.Table.from_pandas(_tagged(pd.read_parquet(tp), schedule, seed),
                                                 preserve_index=False)
                    if writer is None:
                        writer = pq.ParquetWriter(tmp, table.schema)
                    writer.write_table(table.cast(writer.schema))
            except BaseException:
                if writer is not None:
                    with contextlib.suppress(OSError):
                        writer.close()
                raise
            if writer is not None:
                writer.close()
    return pd.concat(mframes, ignore_index=True)


def _tagged(frame: pd.DataFrame, schedule: str, seed: int) -> pd.DataFrame:
    for col, value in (("seed", seed), ("schedule", schedule)):
        if col in frame:
            frame = frame.drop(columns=[col])
        frame.insert(0, col, value)
    return frame
