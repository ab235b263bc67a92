"""Traces of the physics core as tables and figures (data in, frame or Figure out).

A trace is the array of recorded states of :meth:`minerail.physics.stepper.Locomotive.run`:
one row per recorded control step, columns ``STATE_FIELDS``. Each row is the state at its
``time_s``; ``torque_nm`` and ``brake_nm`` are the commands of the control step that ended there,
``motor_torque_nm`` and ``brake_applied_nm`` what the traction envelope and the brake build-up
applied of them (docs/model.md section 3); all four are zero in the first row, the initial state.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from minerail.errors import ConfigError
from minerail.io import atomic_save_figure, pyplot
from minerail.physics import dynamics as dyn

TRACE_SUFFIXES = (".csv", ".parquet")
_BOOL_FIELDS = ("spin", "slide")


def trace_frame(states: np.ndarray, wheel_radius_m: float,
                track_array: np.ndarray | None = None) -> pd.DataFrame:
    """The recorded states as a table: every state field, the wheels' circumferential speeds
    and slip velocities, and (given the packed track) the speed limit of the current section."""
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2 or states.shape[1] != dyn.N_STATE:
        raise ValueError(f"states must have shape (n, {dyn.N_STATE}), not {states.shape}.")
    frame = pd.DataFrame(states, columns=list(dyn.STATE_FIELDS))
    for name in _BOOL_FIELDS:
        frame[name] = frame[name] > 0.0
    frame["section"] = frame["section"].astype(np.int64)
    for i in (1, 2):
        wheel = frame[f"omega{i}_radps"] * wheel_radius_m
        frame[f"wheel{i}_speed_mps"] = wheel
        frame[f"slip{i}_mps"] = wheel - frame["speed_mps"]
    if track_array is not None:
        frame["speed_limit_mps"] = track_array[frame["section"].to_numpy()]["limit"]
    return frame


def check_trace_path(path: str | Path, option: str = "--out") -> Path:
    """Validate a trace destination before any work: a known suffix, not a directory, and a
    parent that is (or can become) a directory."""
    path = Path(path)
    if path.suffix.lower() not in TRACE_SUFFIXES:
        raise ConfigError(f"{option} {str(path)!r} has an unknown suffix; allowed: "
                          f"{', '.join(TRACE_SUFFIXES)}.")
    _check_writable(path, option)
    return path


def check_png_path(path: str | Path, option: str = "--plot") -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ConfigError(f"{option} {str(path)!r} must end in .png.")
    _check_writable(path, option)
    return path


def _check_writable(path: Path, option: str) -> None:
    if path.is_dir():
        raise ConfigError(f"{option} {str(path)!r} is a directory; give a file name.")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"{option} {str(path)!r}: {str(parent)!r} is not a directory.")
            break


def write_trace(frame: pd.DataFrame, path: str | Path) -> Path:
    """Write the trace as CSV or Parquet (by suffix), atomically: readers never see a part."""
    from minerail.io import atomic_write, write_parquet

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        atomic_write(path, frame.to_csv(index=False, float_format="%.10g").encode())
    elif suffix == ".parquet":
        write_parquet(path, frame)
    else:
        raise ConfigError(f"unknown trace suffix {suffix!r}; allowed: {', '.join(TRACE_SUFFIXES)}.")
    return path


def read_trace(path: str | Path) -> pd.DataFrame:
    path = Path(path)
    if path.suffix.lower() == ".parquet":
        return pd.read_parquet(path)
    return pd.read_csv(path)


def trace_figure(frame: pd.DataFrame, title: str = ""):
    """Speed (body and wheels, with the section's limit), the torques the envelope and the
    brake applied (dotted: the commands, where they differ), and creep against time: the
    figure of ``minerail simulate --plot``."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True,
                             gridspec_kw={"height_ratios": [3, 1.2, 1.2]})
    t = frame["time_s"]
    ax = axes[0]
    ax.plot(t, frame["speed_mps"], color="k", lw=1.6, label="vehicle")
    ax.plot(t, frame["wheel1_speed_mps"], color="tab:red", lw=0.9, alpha=0.8,
            label="wheel 1 (omega r)")
    ax.plot(t, frame["wheel2_speed_mps"], color="tab:blue", lw=0.9, alpha=0.8, ls="--",
            label="wheel 2 (omega r)")
    if "speed_limit_mps" in frame:
        ax.step(t, frame["speed_limit_mps"], where="post", color="0.5", lw=0.8, ls=":",
                label="limit")
    spin = frame["spin"].to_numpy(bool) | frame["slide"].to_numpy(bool)
    if spin.any():
        ax.fill_between(t, 0, 1, where=spin, transform=ax.get_xaxis_transform(),
                        color="tab:orange", alpha=0.15, lw=0, label="spin / slide")
    vmax = max(float(frame["speed_mps"].abs().max()), 0.1)
    wheel_max = float(np.nanmax(np.abs(frame[["wheel1_speed_mps", "wheel2_speed_mps"]].to_numpy())))
    if wheel_max > 3.0 * vmax:  # a spinning wheel would flatten the vehicle's curve
        ax.set_ylim(-1.6 * vmax, 1.6 * vmax)
    ax.set_ylabel("speed (m/s)")
    ax.axhline(0.0, color="0.8", lw=0.6)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    ax = axes[1]
    applied = frame["motor_torque_nm"] if "motor_torque_nm" in frame else frame["torque_nm"]
    ax.step(t, applied, where="pre", color="tab:green", lw=1.2, label="motor torque applied")
    if not np.array_equal(applied.to_numpy(), frame["torque_nm"].to_numpy()):
        ax.step(t, frame["torque_nm"], where="pre", color="tab:green", lw=0.8, ls=":",
                label="commanded")
    brake = frame["brake_applied_nm"] if "brake_applied_nm" in frame else frame["brake_nm"]
    if (brake != 0).any() or (frame["brake_nm"] != 0).any():
        ax.step(t, -brake, where="pre", color="tab:purple", lw=1.2,
                label="hydraulic brake applied (shown negative)")
        if not np.array_equal(brake.to_numpy(), frame["brake_nm"].to_numpy()):
            ax.step(t, -frame["brake_nm"], where="pre", color="tab:purple", lw=0.8, ls=":",
                    label="brake commanded")
    ax.set_ylabel("torque per\naxle (N m)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[2]
    ax.plot(t, 100 * frame["creep1"], color="tab:red", lw=0.9, label="axle 1")
    ax.plot(t, 100 * frame["creep2"], color="tab:blue", lw=0.9, ls="--", label="axle 2")
    c = float(np.nanmax(np.abs(frame[["creep1", "creep2"]].to_numpy()))) * 100
    if c > 20:
        ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylabel("creep (%)")
    ax.set_xlabel("time (s)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def speed_time_axes(ax, curves: Iterable[tuple[str, np.ndarray, np.ndarray, dict]],
                    limit_mps: float | None = None, title: str = "",
                    xlim: Sequence[float] | None = None) -> None:
    """Speed against time on ``ax``: ``curves`` of (label, time, speed, line style keywords),
    the speed limit dotted: the panels of the torque study's Figs. 4 and 5."""
    for label, t, v, style in curves:
        ax.plot(t, v, label=label, **style)
    if limit_mps is not None:
        ax.axhline(limit_mps, color="0.5", lw=0.8, ls=":")
    ax.axhline(0.0, color="0.8", lw=0.6)
    if xlim is not None:
        ax.set_xlim(*xlim)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (m/s)")
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save a figure as PNG atomically and close it."""
    atomic_save_figure(path, fig, dpi=dpi)
    pyplot().close(fig)
    return Path(path)
