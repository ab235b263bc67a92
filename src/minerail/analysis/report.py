"""Figures, summary and reports of a reproduce run, rebuilt from its saved records alone.

``build_report(run_dir)`` reads ``metrics.parquet`` and ``traces.parquet`` (and
``manifest.json``) and writes ``figures/*.png``, ``summary.json``, ``summary.md`` and
``report.html`` (figures embedded, self-contained).
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from minerail.analysis import figures as figs
from minerail.analysis.stats import compare, mean_band
from minerail.errors import ConfigError
from minerail.experiments.manifest import atomic_save_figure, atomic_write_json, atomic_write_text

REWARD_COL = "return"
SAFETY_COL = "safety_index_m"
MET_COL = "obstacle_met"
PAPER_REWARD_GAIN = 0.243  # paper: IEG about 24.3 % higher reward over episodes 460-500
PAPER_SAFETY_GAIN = 0.1901  # paper: IEG about 19.01 % better safety index over 441-500


def paper_windows(episodes: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """The paper's final windows (460-500 for the reward, 441-500 for the safety index) for a
    500-episode run; shorter runs use windows of the same length ending at their last episode."""
    reward = (max(1, episodes - 40), episodes)
    safety = (max(1, episodes - 59), episodes)
    return reward, safety


def verdict(comp: dict[str, Any], paper_gain: float, what: str) -> str:
    rel, lo, hi, p = (comp.get("relative_difference"), comp.get("ci_low"), comp.get("ci_high"),
                      comp.get("p_value"))
    if rel is None or p is None or lo is None or hi is None:
        return f"undecided: too few seeds with a finite {what} to test"
    paper = f"{paper_gain:+.1%}"
    ci = f"95 % CI [{lo:+.1%}, {hi:+.1%}]"
    if p >= 0.05:
        return (f"not confirmed here: IEG vs linear {rel:+.1%} ({ci}) is not significant "
                f"(p = {p:.3f}); the paper reports {paper}")
    if rel < 0:
        return (f"does not hold here: reversed, IEG is lower by {rel:+.1%} ({ci}, p = {p:.3g}); "
                f"the paper reports {paper}")
    if lo <= paper_gain <= hi:
        return (f"holds: IEG higher by {rel:+.1%} ({ci}, p = {p:.3g}), consistent with the "
                f"paper's {paper}")
    return (f"direction holds, size differs: IEG higher by {rel:+.1%} ({ci}, p = {p:.3g}); the "
            f"paper's {paper} lies outside the interval")


def load_records(run_dir: Path, all_traces: bool = False) -> tuple[pd.DataFrame, pd.DataFrame,
                                                                    dict[str, Any]]:
    run_dir = Path(run_dir)
    mpath = run_dir / "metrics.parquet"
    if not mpath.exists():
        raise ConfigError(f"RUN {str(run_dir)!r} has no metrics.parquet; is it a finished "
                          "'minerail reproduce' run folder?")
    from minerail.experiments.runio import read_manifest, read_table

    metrics = read_table(mpath)
    for col in ("schedule", "seed", "episode"):
        if col not in metrics:
            raise ConfigError(f"{str(mpath)!r} has no column {col!r}; it is not the metrics "
                              "table of a 'minerail reproduce' run.")
    tpath = run_dir / "traces.parquet"
    traces = pd.DataFrame()
    if tpath.exists() and all_traces:
        traces = read_table(tpath)
    elif tpath.exists():
        # Fig. 10 shows one seed per schedule: read only those rows (traces are large)
        first = metrics.groupby("schedule")["seed"].min()
        filters = [[("schedule", "==", s), ("seed", "==", int(k))] for s, k in first.items()]
        traces = read_table(tpath, filters=filters or None)
    manifest = read_manifest(run_dir) or {}
    return metrics, traces, manifest


def summarise(metrics: pd.DataFrame, episodes: int, a: str = "ieg", b: str = "linear") -> dict:
    rwin, swin = paper_windows(episodes)
    ok = metrics["failed"] == False if "failed" in metrics else pd.Series(True, metrics.index)  # noqa: E712
    clean = metrics[ok]
    rmeans = figs.window_mean(clean, REWARD_COL, rwin)
    met = clean[clean[MET_COL].astype(bool)] if MET_COL in clean else clean
    smeans = figs.window_mean(met, SAFETY_COL, swin)
    out: dict[str, Any] = {"episodes": episodes, "reward_window": list(rwin),
                           "safety_window": list(swin), "schedules": {}}
    for sched in sorted(metrics["schedule"].unique()):
        m = metrics[metrics["schedule"] == sched]
        r = rmeans[rmeans["schedule"] == sched][REWARD_COL].to_numpy()
        s = smeans[smeans["schedule"] == sched][SAFETY_COL].to_numpy()
        rm, rlo, rhi = mean_band(r)
        sm, slo, shi = mean_band(s)
        final = m[(m["episode"] >= rwin[0]) & (m["episode"] <= rwin[1])]
        out["schedules"][sched] = {
            "seeds": sorted(int(x) for x in m["seed"].unique()),
            "reward_window_mean": _f(rm), "reward_window_ci95": [_f(rlo), _f(rhi)],
            "safety_window_mean": _f(sm), "safety_window_ci95": [_f(slo), _f(shi)],
            "destination_rate_final": _f(final["destination_reached"].mean()),
            "collisions_total": int(m["collisions"].sum()) if "collisions" in m else None,
            "failed_episodes": int(m["failed"].sum()) if "failed" in m else None,
        }
    if a in out["schedules"] and b in out["schedules"]:
        ra = rmeans[rmeans["schedule"] == a][REWARD_COL].to_numpy()
        rb = rmeans[rmeans["schedule"] == b][REWARD_COL].to_numpy()
        sa = smeans[smeans["schedule"] == a][SAFETY_COL].to_numpy()
        sb = smeans[smeans["schedule"] == b][SAFETY_COL].to_numpy()
        rc = compare(f"reward {rwin[0]}-{rwin[1]}", ra, rb).as_dict()
        sc = compare(f"safety index {swin[0]}-{swin[1]}", sa, sb).as_dict()
        rc["paper"] = PAPER_REWARD_GAIN
        sc["paper"] = PAPER_SAFETY_GAIN
        rc["verdict"] = verdict(rc, PAPER_REWARD_GAIN, "reward")
        sc["verdict"] = verdict(sc, PAPER_SAFETY_GAIN, "safety index")
        out["reward_ieg_vs_linear"] = rc
        out["safety_ieg_vs_linear"] = sc
    return out


def _f(x) -> float | None:
    if x is None or np.size(x) == 0:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def build_figures(metrics: pd.DataFrame, traces: pd.DataFrame, cfg, episodes: int,
                  out_dir: Path) -> dict[str, Path]:
    import matplotlib.pyplot as plt

    from minerail.experiments.runio import check_folder, safe_name

    check_folder(out_dir)  # a link here would write the figures elsewhere
    out_dir.mkdir(parents=True, exist_ok=True)
    rwin, swin = paper_windows(episodes)
    paths: dict[str, Path] = {}
    fig = figs.band_figure(metrics, REWARD_COL, "reward per episode",
                           "Fig. 9: reward per episode (mean and 95 % band over seeds)", rwin)
    paths["fig9"] = out_dir / "fig9_reward.png"
    atomic_save_figure(paths["fig9"], fig)
    plt.close(fig)
    safety = metrics.copy()
    if MET_COL in safety:
        safety.loc[~safety[MET_COL].astype(bool), SAFETY_COL] = np.nan
    fig = figs.band_figure(safety, SAFETY_COL, "safety index (m): min gap - s_safe",
                           "Fig. 11: safety index per episode (episodes with an obstacle met)",
                           swin, zero_line=True)
    paths["fig11"] = out_dir / "fig11_safety_index.png"
    atomic_save_figure(paths["fig11"], fig)
    plt.close(fig)
    if len(traces):
        for sched in sorted(traces["schedule"].unique()):
            seed = int(sorted(traces[traces["schedule"] == sched]["seed"].unique())[0])
            fig = figs.speed_position_figure(traces, cfg.track, sched, seed)
            key = f"fig10_{sched}"
            paths[key] = out_dir / f"fig10_speed_position_{safe_name(sched)}.png"
            atomic_save_figure(paths[key], fig)
            plt.close(fig)
    from minerail.agents.schedules import plot_schedules

    t = cfg.training
    fig = plot_schedules(episodes, t.eps_initial, t.eps_final,
                         kinds=tuple(sorted(metrics["schedule"].unique())))
    paths["schedules"] = out_dir / "schedules.png"
    atomic_save_figure(paths["schedules"], fig)
    plt.close(fig)
    return paths


def _markdown(summary: dict, figures: dict[str, Path], run_dir: Path, manifest: dict) -> str:
    lines = ["# minerail reproduce: the paper's evaluation over seeds", ""]
    if manifest:
        lines += [f"- command: `{manifest.get('command', '')}`",
                  f"- config: `{manifest.get('config_name', '')}` (hash "
                  f"`{manifest.get('config_hash', '')}`), git `{manifest.get('git_commit')}`",
                  f"- seeds: {manifest.get('seeds')}, episodes: {summary['episodes']}",
                  ""]
    lines += ["## The paper's claims", "",
              "| claim | paper | here: IEG vs linear | 95 % CI | p | verdict |",
              "|---|---|---|---|---|---|"]
    for key, label in (("reward_ieg_vs_linear",
                        f"reward, episodes {summary['reward_window'][0]}-"
                        f"{summary['reward_window'][1]}"),
                       ("safety_ieg_vs_linear",
                        f"safety index, episodes {summary['safety_window'][0]}-"
                        f"{summary['safety_window'][1]}")):
        c = summary.get(key)
        if not c:
            continue
        rel = c.get("relative_difference")
        lo, hi, p = c.get("ci_low"), c.get("ci_high"), c.get("p_value")
        lines.append(
            f"| {label} | {c['paper']:+.1%} | {_pct(rel)} | [{_pct(lo)}, {_pct(hi)}] | "
            f"{'n/a' if p is None else f'{p:.3g}'} | {c['verdict']} |")
    lines += ["", "## Per schedule", "",
              "| schedule | seeds | reward (window mean, 95 % CI) | safety index (m, 95 % CI) | "
              "destination reached (final window) | collisions | failed episodes |",
              "|---|---|---|---|---|---|---|"]
    for sched, s in summary["schedules"].items():
        lines.append(
            f"| {sched} | {len(s['seeds'])} | {_num(s['reward_window_mean'])} "
            f"[{_num(s['reward_window_ci95'][0])}, {_num(s['reward_window_ci95'][1])}] | "
            f"{_num(s['safety_window_mean'])} [{_num(s['safety_window_ci95'][0])}, "
            f"{_num(s['safety_window_ci95'][1])}] | {_rate(s['destination_rate_final'])} | "
            f"{s['collisions_total']} | {s['failed_episodes']} |")
    lines += ["", "## Figures", ""]
    for key, path in figures.items():
        lines.append(f"![{key}]({path.relative_to(run_dir).as_posix()})")
        lines.append("")
    return "\n".join(lines) + "\n"


def _pct(x) -> str:
    return "n/a" if x is None else f"{x:+.1%}"


def _rate(x) -> str:
    return "n/a" if x is None else f"{x:.1%}"


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def _html(markdown_text: str, figures: dict[str, Path]) -> str:
    body = []
    in_table = False
    for line in markdown_text.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= set("-"):
                continue
            tag = "th" if not in_table else "td"
            if not in_table:
                body.append("<table>")
                in_table = True
            body.append("<tr>" + "".join(f"<{tag}>{html.escape(c)}</{tag}>" for c in cells)
                        + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("# "):
            body.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line.startswith("## "):
            body.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("- "):
            body.append(f"<p>{html.escape(line[2:])}</p>")
        elif line.startswith("!["):
            key = line[2:line.index("]")]
            data = base64.b64encode(figures[key].read_bytes()).decode()
            body.append(f'<figure><img alt="{key}" src="data:image/png;base64,{data}"/>'
                        f"<figcaption>{html.escape(key)}</figcaption></figure>")
        elif line.strip():
            body.append(f"<p>{html.escape(line)}</p>")
    if in_table:
        body.append("</table>")
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;}"
             "table{border-collapse:collapse;margin:1em 0;}td,th{border:1px solid #bbb;"
             "padding:4px 8px;font-size:13px;}img{max-width:100%;}")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>minerail reproduce</title>"
            f"<style>{style}</style></head><body>" + "\n".join(body) + "</body></html>\n")


def build_report(run_dir: Path, cfg=None) -> dict:
    """Rebuild figures, summary.json, summary.md and report.html of ``run_dir``."""
    from minerail.config import from_mapping

    run_dir = Path(run_dir)
    metrics, traces, manifest = load_records(run_dir)
    if cfg is None:
        if "config" not in manifest:
            raise ConfigError(f"RUN {str(run_dir)!r} has no manifest.json with the config.")
        cfg = from_mapping(manifest["config_raw"] if "config_raw" in manifest
                           else manifest["config"])
    episodes = int(metrics["episode"].max())
    summary = summarise(metrics, episodes)
    figures = build_figures(metrics, traces, cfg, episodes, run_dir / "figures")
    atomic_write_json(run_dir / "summary.json", summary)
    md = _markdown(summary, figures, run_dir, manifest)
    atomic_write_text(run_dir / "summary.md", md)
    atomic_write_text(run_dir / "report.html", _html(md, figures))
    return summary
