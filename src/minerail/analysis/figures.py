"""The paper's evaluation figures, from saved records only (data in, Figure out).

Inputs are long tables: per-episode metrics with columns ``schedule``, ``seed``, ``episode``
(1-based) and the metric, and per-step traces with ``schedule``, ``seed``, ``episode``,
``position_m``, ``speed_mps``, ``gap_m``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from minerail.analysis.stats import bootstrap_mean_band
from minerail.io import pyplot

COLORS = {"ieg": "#d62728", "linear": "#1f77b4", "constant": "#2ca02c", "exponential": "#9467bd"}
LABELS = {"ieg": "IEG", "linear": "linear epsilon", "constant": "constant epsilon",
          "exponential": "exponential epsilon"}


def _per_episode_matrix(metrics: pd.DataFrame, schedule: str, column: str) -> tuple[np.ndarray,
                                                                                   np.ndarray]:
    sub = metrics[metrics["schedule"] == schedule]
    table = sub.pivot_table(index="episode", columns="seed", values=column, aggfunc="first")
    return table.index.to_numpy(), table.to_numpy(dtype=float)


def _draw_bands(ax, metrics: pd.DataFrame, column: str, smooth: int = 1) -> None:
    for schedule in sorted(metrics["schedule"].unique()):
        episodes, values = _per_episode_matrix(metrics, schedule, column)
        if smooth > 1:  # a trailing moving average per seed, before the band across seeds
            values = pd.DataFrame(values).rolling(smooth, min_periods=1).mean().to_numpy()
        mean, lo, hi = bootstrap_mean_band(values, axis=1)
        color = COLORS.get(schedule)
        n = values.shape[1]
        ax.plot(episodes, mean, color=color, lw=1.1,
                label=f"{LABELS.get(schedule, schedule)}: mean of {n} seeds")
        ax.fill_between(episodes, lo, hi, color=color, alpha=0.22, lw=0,
                        label=f"{LABELS.get(schedule, schedule)}: 95 % bootstrap band of the mean")


def _window(ax, window: tuple[int, int] | None, scaled: bool) -> None:
    if window is not None:
        what = "scaled window" if scaled else "paper's window"
        ax.axvspan(window[0], window[1], color="0.85", alpha=0.6, lw=0, zorder=0,
                   label=f"{what} {window[0]}-{window[1]}")


def band_figure(metrics: pd.DataFrame, column: str, ylabel: str, title: str,
                window: tuple[int, int] | None = None, zero_line: bool = False,
                smooth: int = 1, scaled: bool = False):
    """Mean over seeds and its 95 % percentile-bootstrap band per schedule against the
    episode (the band is an interval of the mean: it stays inside the data's range)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 4.5), dpi=120)
    _draw_bands(ax, metrics, column, smooth)
    _window(ax, window, scaled)
    if zero_line:
        ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0)
    fig.tight_layout()
    return fig


def family_band_figure(metrics: pd.DataFrame, column: str, ylabel: str, title: str,
                       window: tuple[int, int] | None = None, zero_line: bool = False,
                       scaled: bool = False, family_col: str = "scenario_kind"):
    """:func:`band_figure` with one panel per obstacle family present in ``metrics`` (rows
    whose ``column`` is NaN are left out before the families are found)."""
    plt = pyplot()
    data = metrics[np.isfinite(metrics[column].to_numpy(float))]
    families = sorted(data[family_col].astype(str).unique()) if family_col in data else []
    families = families or ["all"]
    fig, axes = plt.subplots(len(families), 1, figsize=(10, 3.6 * len(families) + 0.6),
                             dpi=120, squeeze=False, sharex=True)
    for ax, fam in zip(axes[:, 0], families, strict=True):
        sub = data if fam == "all" else data[data[family_col].astype(str) == fam]
        _draw_bands(ax, sub, column)
        _window(ax, window, scaled)
        if zero_line:
            ax.axhline(0.0, color="k", lw=0.8, ls="--")
        n_ep = len(sub)
        ax.set_title(f"obstacle family: {fam} ({n_ep} episodes with an obstacle met)",
                     fontsize=9)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0)
    axes[-1, 0].set_xlabel("episode")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def speed_position_figure(traces: pd.DataFrame, track, schedule: str, seed: int,
                          s_safe_m: float | None = None, ends: dict[int, str] | None = None):
    """Paper Fig. 10: speed against position for the traced episodes of one run, with the
    speed limits and where the obstacle appeared (``ends``: episode -> how it ended, shown in
    the legend). The speed axis spans the limits with a margin; traces that leave it (a fast
    reversal, say) are clipped at the frame and counted in the title."""
    plt = pyplot()
    sub = traces[(traces["schedule"] == schedule) & (traces["seed"] == seed)]
    episodes = sorted(sub["episode"].unique())
    fig, ax = plt.subplots(figsize=(11.5, 5.0), dpi=120)
    cmap = plt.get_cmap("viridis")
    b = track.bounds_m
    vlim = max(sec.speed_limit_mps for sec in track.sections)
    y_lo, y_hi = -0.25 * vlim, 1.3 * vlim
    outside = 0
    first_mark = True
    for i, ep in enumerate(episodes):
        e = sub[sub["episode"] == ep]
        color = cmap(i / max(1, len(episodes) - 1))
        v = e["speed_mps"].to_numpy()
        outside += bool(np.any((v < y_lo) | (v > y_hi)))
        end = f", {ends[int(ep)].replace('_', ' ')}" if ends and int(ep) in ends else ""
        ax.plot(e["position_m"], v, lw=0.9, color=color, label=f"episode {ep}{end}")
        gap = e["gap_m"].to_numpy()
        met = np.isfinite(gap)
        if met.any():
            first = int(np.argmax(met))
            x0 = float(e["position_m"].iloc[first])
            ax.plot(x0, float(np.clip(v[first], y_lo, y_hi)), marker="v", ms=9, color=color,
                    markeredgecolor="k", markeredgewidth=0.8, ls="none",
                    label="obstacle appears (locomotive here)" if first_mark else None)
            first_mark = False
    for i, sec in enumerate(track.sections):
        ax.hlines(sec.speed_limit_mps, b[i], b[i + 1], colors="k", linestyles="--", lw=1.4,
                  label="speed limit" if i == 0 else None)
        if sec.is_curve:
            ax.axvspan(b[i], b[i + 1], color="0.92", zorder=0,
                       label="curve" if not any(s.is_curve for s in track.sections[:i]) else None)
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.axvline(b[-1], color="0.4", lw=0.8, ls=":", label="destination")
    x_lo = min(0.0, float(sub["position_m"].min()) if len(sub) else 0.0)
    ax.set_xlim(x_lo, b[-1] * 1.02)
    ax.set_ylim(y_lo, y_hi)
    ax.set_xlabel("position (m)")
    ax.set_ylabel("speed (m/s)")
    note = f"; {outside} of {len(episodes)} traces leave the range shown" if outside else ""
    ax.set_title(f"Speed against position, {LABELS.get(schedule, schedule)}, seed {seed}{note}",
                 fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0)
    fig.tight_layout()
    return fig


def window_mean(metrics: pd.DataFrame, column: str, window: tuple[int, int],
                where: pd.Series | None = None) -> pd.DataFrame:
    """Per (schedule, seed) mean of ``column`` over episodes window[0]..window[1] inclusive."""
    m = metrics[(metrics["episode"] >= window[0]) & (metrics["episode"] <= window[1])]
    if where is not None:
        m = m[where.loc[m.index]]
    return m.groupby(["schedule", "seed"], as_index=False)[column].mean()
