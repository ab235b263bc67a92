"""``minerail sensitivity``: how the IEG-against-linear comparison depends on the choices a
reader of the paper has to make.

One factor at a time around a base (the ``--config`` scenario, ``--episodes``, ``--seeds``):

- ``window``: the reward window compared (analysis only: the base runs, other windows; given in
  the paper's 500-episode coordinates and scaled to the run's length like the final windows);
- ``seeds``: the base comparison on disjoint blocks of the seeds (analysis only);
- ``episodes``: runs of another length (the schedules stretch with it), final windows scaled;
- ``smoothing``: the action-smoothing threshold (``off`` or N m);
- ``reward``: the reward reading, a preset or TOML file (``default`` is the ``--config``);
- ``action_step``: the torque grid's step (N m).

Every level trains linear and IEG for the same seeds (:func:`minerail.experiments.reproduce
.reproduce`, one run folder per level under ``OUT/levels/``, resumable), and compares them
paired by seed (:func:`minerail.analysis.stats.compare_paired`) on the reward over the final
window (and the safety index). Outputs in ``OUT``: ``sensitivity.json``, ``sensitivity.csv``,
``sensitivity.md`` and ``sensitivity.png`` (a forest plot: one row per level, the relative
difference and its paired 95 % interval). Written into a reproduce run folder as
``RUN/sensitivity``, the run is the base level when it matches (config, seeds, episodes), and
``minerail report RUN`` shows the study.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from minerail.analysis.report import sensitivity_markdown
from minerail.config import Config
from minerail.errors import ConfigError

FACTORS = ("window", "seeds", "episodes", "smoothing", "reward", "action_step")
DEFAULT_WINDOWS = ("460-500", "420-460", "340-420", "250-500", "1-250")


@dataclass(frozen=True)
class Level:
    factor: str
    label: str
    overrides: tuple[str, ...] = ()
    config: str | None = None  # another preset/file (the reward reading), else the base's
    episodes: int | None = None  # None: the base's
    window: tuple[int, int] | None = None  # in the paper's 500-episode coordinates
    seeds: tuple[int, ...] | None = None  # a subset of the base seeds

    @property
    def trains(self) -> bool:
        return self.factor in ("episodes", "smoothing", "reward", "action_step")


@dataclass
class SensitivityOptions:
    config: str = "paper"
    overrides: tuple[str, ...] = ()
    seeds: int = 10
    episodes: int = 500
    windows: tuple[str, ...] = DEFAULT_WINDOWS
    episode_counts: tuple[int, ...] = (200,)
    smoothing: tuple[str, ...] = ("off", "50")
    readings: tuple[str, ...] = ("paper-literal",)
    action_steps: tuple[float, ...] = (10.0,)
    seed_blocks: int = 2
    workers: int | None = None
    lanes: int = 0
    quiet: bool = False
    notes: list[str] = field(default_factory=list)


def parse_window(text: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split("-"))
    except ValueError:
        raise ConfigError(f"--windows: {text!r} is not a window A-B (episodes, e.g. "
                          "460-500).") from None
    if not 1 <= a <= b:
        raise ConfigError(f"--windows: {text!r} needs 1 <= A <= B.")
    return a, b


def scale_window(window: tuple[int, int], episodes: int) -> tuple[int, int]:
    """A window given for the paper's 500 episodes, on a run of ``episodes``."""
    from minerail.analysis.report import PAPER_EPISODES

    def s(e: int) -> int:
        return max(1, min(episodes, (e * episodes + PAPER_EPISODES // 2) // PAPER_EPISODES))

    return s(window[0]), max(s(window[0]), s(window[1]))


def plan(opts: SensitivityOptions) -> list[tuple[Level, Config | None]]:
    """The levels to run, each with its Config (the base's and every training level's; None:
    a level of analysis only), checked before any training: every config is loaded here,
    once."""
    from minerail.config import load_config, preset_names

    if opts.seeds < 2:
        raise ConfigError(f"--seeds = {opts.seeds} is too few to pair; allowed >= 2.")
    if opts.episodes < 2:
        raise ConfigError(f"--episodes = {opts.episodes} must be >= 2.")
    if opts.seed_blocks < 1 or opts.seed_blocks > opts.seeds:
        raise ConfigError(f"--seed-blocks = {opts.seed_blocks} must be in 1..--seeds.")
    base = load_config(opts.config, list(opts.overrides))
    levels = [Level("base", "base")]
    for w in opts.windows:
        levels.append(Level("window", w, window=parse_window(w)))
    seeds = list(range(opts.seeds))
    if opts.seed_blocks > 1:
        for block in np.array_split(np.array(seeds), opts.seed_blocks):
            levels.append(Level("seeds", f"seeds {block[0]}-{block[-1]}",
                                seeds=tuple(int(s) for s in block)))
    for n in opts.episode_counts:
        if n < 2:
            raise ConfigError(f"--episode-counts: {n} must be >= 2.")
        if n != opts.episodes:
            levels.append(Level("episodes", f"{n} episodes", episodes=int(n)))
    for sm in opts.smoothing:
        if sm == "off":
            levels.append(Level("smoothing", "off", ("mdp.smoothing=false",)))
        else:
            try:
                value = float(sm)
            except ValueError:
                raise ConfigError(f"--smoothing: {sm!r} is not 'off' or a threshold in "
                                  "N m.") from None
            levels.append(Level("smoothing", f"{value:g} N m",
                                ("mdp.smoothing=true", f"mdp.smoothing_threshold_nm={value}")))
    for reading in opts.readings:
        if reading == "default":
            continue
        if not (reading.endswith(".toml") or "/" in reading) and \
                reading not in preset_names():
            opts.notes.append(f"reward reading {reading!r} is not a preset of this install "
                              f"(presets: {', '.join(preset_names())}); skipped.")
            continue
        levels.append(Level("reward", reading, config=reading))
    for step in opts.action_steps:
        levels.append(Level("action_step", f"{step:g} N m", (f"mdp.torque_step_nm={step}",)))
    # every config loads (and is valid) before any work starts
    return [(lv, base if lv.factor == "base" else
             load_config(lv.config or opts.config, [*opts.overrides, *lv.overrides])
             if lv.trains else None) for lv in levels]


def level_dir(out: Path, lv: Level) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in lv.label)
    return out / "levels" / f"{lv.factor}-{safe}"


def run_sensitivity(opts: SensitivityOptions, out: Path) -> dict[str, Any]:
    from minerail.experiments.reproduce import ReproduceOptions, reproduce
    from minerail.io import check_folder

    planned = plan(opts)
    levels = [lv for lv, _ in planned]
    out = check_folder(Path(out), "--out")
    check_folder(out / "levels", "the levels folder")
    for lv in levels:
        check_folder(level_dir(out, lv), "a level's folder")
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    runs: dict[tuple[str, str], Path] = {}
    for lv, cfg in planned:
        if cfg is None:  # analysis only
            continue
        d = level_dir(out, lv)
        ro = ReproduceOptions(seeds=opts.seeds, episodes=lv.episodes or opts.episodes,
                              workers=opts.workers, lanes=opts.lanes, quiet=opts.quiet,
                              resume=(d / "manifest.json").exists(), greedy_every=0)
        if not opts.quiet:
            print(f"sensitivity: {lv.factor} = {lv.label} ({ro.seeds} seeds x {ro.episodes} "
                  "episodes, linear and IEG)", flush=True)
        if lv.factor == "base" and _same_run(out.parent, cfg, ro):
            d = out.parent  # written into a reproduce run of the base: its runs are the base
        elif not _finished(d, ro.seeds):  # a level already run is reused (same config checked)
            reproduce(cfg, ro, d)
        runs[(lv.factor, lv.label)] = d
    rows = [evaluate_level(lv, runs[(lv.factor, lv.label)] if lv.trains else
                           runs[("base", "base")], lv.episodes or opts.episodes)
            for lv in levels]
    result = {"options": {"config": opts.config, "overrides": list(opts.overrides),
                          "seeds": opts.seeds, "episodes": opts.episodes},
              "notes": list(opts.notes), "rows": rows,
              "wall_s": time.perf_counter() - started}
    write_outputs(result, out)
    return result


def _same_run(d: Path, cfg: Config, ro) -> bool:
    """Is ``d`` a finished reproduce run of ``cfg`` with these seeds and episodes?"""
    from minerail.io import read_manifest

    if not (d / "metrics.parquet").exists():
        return False
    try:
        man = read_manifest(d)
    except ConfigError:
        return False  # a damaged folder above is not the base run
    if man is None:
        return False
    return (man.get("config_hash") == cfg.hash() and man.get("episodes") == ro.episodes
            and man.get("seeds") == list(range(ro.seeds))
            and set(man.get("schedules", ())) >= {"ieg", "linear"})


def _finished(d: Path, seeds: int) -> bool:
    from minerail.io import read_manifest

    man = read_manifest(d) if (d / "summary.json").exists() else None
    return man is not None and man.get("seeds") == list(range(seeds))


def evaluate_level(lv: Level, run_dir: Path, episodes: int) -> dict[str, Any]:
    """IEG against linear on one level's run folder: reward over the level's window (the
    scaled final window unless the level is a window), safety index over the final one."""
    from minerail.analysis import figures as figs
    from minerail.analysis.report import (
        MET_COL,
        REWARD_COL,
        SAFETY_COL,
        paper_windows,
        per_seed,
    )
    from minerail.analysis.stats import compare_paired

    metrics = pd.read_parquet(Path(run_dir) / "metrics.parquet")
    if lv.seeds is not None:
        metrics = metrics[metrics["seed"].isin(lv.seeds)]
    clean = metrics[~metrics["failed"].astype(bool)] if "failed" in metrics else metrics
    rwin, swin = paper_windows(episodes)
    if lv.window is not None:
        rwin = scale_window(lv.window, episodes)
    row: dict[str, Any] = {"factor": lv.factor, "level": lv.label, "episodes": episodes,
                           "reward_window": f"{rwin[0]}-{rwin[1]}",
                           "safety_window": f"{swin[0]}-{swin[1]}"}
    rmeans = figs.window_mean(clean, REWARD_COL, rwin)
    met = clean[clean[MET_COL].astype(bool)] if MET_COL in clean else clean
    smeans = figs.window_mean(met, SAFETY_COL, swin)
    for prefix, means, col in (("reward", rmeans, REWARD_COL), ("safety", smeans, SAFETY_COL)):
        c = compare_paired(prefix, *per_seed(means, "ieg", col), *per_seed(means, "linear", col))
        d = c.as_dict()
        row.update({f"{prefix}_ieg": d["mean_a"], f"{prefix}_linear": d["mean_b"],
                    f"{prefix}_rel": d["relative_difference"], f"{prefix}_ci_low": d["ci_low"],
                    f"{prefix}_ci_high": d["ci_high"], f"{prefix}_p": d["p_value"],
                    f"{prefix}_decision": d["decision"]})
        row["n_pairs"] = d["n_pairs"]
    final = clean[(clean["episode"] >= rwin[0]) & (clean["episode"] <= rwin[1])]
    for sched in ("ieg", "linear"):
        f = final[final["schedule"] == sched]
        row[f"arrival_{sched}"] = float(f["destination_reached"].mean()) if len(f) else None
    return row


OFF_SCALE = 300.0  # per cent: relative differences beyond it are drawn at the axis edge


def forest_figure(result: dict[str, Any]):
    from minerail.analysis.report import PAPER_REWARD_GAIN
    from minerail.io import pyplot

    plt = pyplot()
    rows = result["rows"]
    fig, ax = plt.subplots(figsize=(11, 0.42 * len(rows) + 1.6), dpi=120)
    colors = {"base": "k", "window": "#1f77b4", "seeds": "#7f7f7f", "episodes": "#2ca02c",
              "smoothing": "#9467bd", "reward": "#d62728", "action_step": "#ff7f0e"}
    ys = np.arange(len(rows))[::-1]
    # the axis spans the paper's value and the levels' estimates up to OFF_SCALE: a window whose
    # linear mean is near zero gives a relative difference of thousands of per cent, which
    # would flatten every other level; such a level is drawn at the edge with its value written
    vals = [100 * v for r in rows for v in (r["reward_rel"], r["reward_ci_low"],
                                            r["reward_ci_high"])
            if v is not None and abs(100 * v) <= OFF_SCALE]
    vals += [0.0, 100 * PAPER_REWARD_GAIN]
    span = max(vals) - min(vals)
    x_lo, x_hi = min(vals) - 0.08 * span, max(vals) + 0.08 * span

    def at(v):
        return min(max(100 * v, x_lo), x_hi)

    for y, r in zip(ys, rows, strict=True):
        rel, lo, hi = r["reward_rel"], r["reward_ci_low"], r["reward_ci_high"]
        c = colors.get(r["factor"], "k")
        if rel is None:
            ax.text(0, y, "n/a", va="center", fontsize=8)
            continue
        if lo is not None and hi is not None:
            ax.hlines(y, at(lo), at(hi), color=c, lw=2)
        decided = r["reward_decision"] in ("higher", "lower")
        ax.plot(at(rel), y, "o", color=c, ms=6, mfc=c if decided else "white")
        if not x_lo <= 100 * rel <= x_hi:
            left = 100 * rel < x_lo
            ax.annotate(f"off scale: {rel:+.0%}", (at(rel), y), xytext=(5 if left else -5, 7),
                        textcoords="offset points", ha="left" if left else "right",
                        fontsize=7, color=c)
    ax.set_xlim(x_lo, x_hi)
    ax.axvline(0, color="k", lw=0.8)
    ax.axvline(100 * PAPER_REWARD_GAIN, color="#d62728", lw=0.8, ls="--",
               label=f"paper: {PAPER_REWARD_GAIN:+.1%}")
    ax.set_yticks(ys)
    ax.set_yticklabels([f"{r['factor']}: {r['level']} (ep. {r['reward_window']})"
                        for r in rows], fontsize=8)
    ax.plot([], [], "o", color="k", label="decided at 5 % (test and interval agree)")
    ax.plot([], [], "o", color="k", mfc="white", label="not decided")
    ax.set_xlabel("IEG vs linear, final-window reward (%), paired 95 % bootstrap interval")
    o = result["options"]
    ax.set_title(f"Sensitivity of IEG against linear ({o['config']}, {o['seeds']} seeds, "
                 f"base {o['episodes']} episodes)", fontsize=10)
    ax.grid(alpha=0.3, axis="x")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0)
    fig.tight_layout()
    return fig


def write_outputs(result: dict[str, Any], out: Path) -> None:
    import matplotlib.pyplot as plt

    from minerail.io import (
        atomic_save_figure,
        atomic_write,
        atomic_write_json,
        atomic_write_text,
    )

    atomic_write_json(out / "sensitivity.json", result)
    frame = pd.DataFrame(result["rows"])
    atomic_write(out / "sensitivity.csv", frame.to_csv(index=False).encode())
    atomic_write_text(out / "sensitivity.md", "# IEG against linear: sensitivity\n\n"
                      + sensitivity_markdown(result) + "\n")
    fig = forest_figure(result)
    atomic_save_figure(out / "sensitivity.png", fig)
    plt.close(fig)


def load(out: Path) -> dict[str, Any]:
    return json.loads((Path(out) / "sensitivity.json").read_text())
