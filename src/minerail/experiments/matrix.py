"""The robustness matrix: every controller x friction x obstacle family x seeded scenarios.

``minerail evaluate --matrix`` (see :func:`add_arguments` for its options) runs

- the paper's tabular Q-learning with the IEG and the linear schedule (trained here with
  :func:`minerail.experiments.train.train_run` on the ``--config`` scenario, or loaded from
  ``--qtable-ieg`` / ``--qtable-linear``), greedily;
- the same two Q-tables behind the safety shield (:mod:`minerail.control.shield`);
- the oracle table (``q_oracle``, :mod:`minerail.experiments.oracle`): the best one torque per
  state a cross-entropy search finds on the ``--config`` scenario, the reference for what the
  paper's 16-state space allows (searched here, or loaded from ``--qtable-oracle``);
- the PI and car-following controllers and the minimum-time profile, replayed open loop and
  tracked (:mod:`minerail.control.baselines`);
- Stable-Baselines3 agents given with ``--sb3 DIR`` (:mod:`minerail.agents.sb3`),

each on the same seeded scenarios (scenario ``i`` of a family is drawn from
``default_rng([seed, family, i])`` for every controller: paired comparisons), at each mu0 of
``--mu0-list`` and each family of ``--families``. Trip times are normalised by the
minimum-time limit T_min at that mu0 (:mod:`minerail.control.min_time`, the action range
without the hydraulic brake). Cells run in parallel on ``--jobs`` processes; the Q-tables and
the classical controllers run in one compiled loop per episode.

Outputs in ``--out``: ``episodes.parquet`` (one row per episode), ``summary.parquet``,
``summary.csv`` and ``summary.md`` (one row per controller, mu0 and family), ``matrix.png``,
``min_time.png`` (the minimum-time profiles), ``t_min.json`` and ``manifest.json``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from minerail.errors import ConfigError
from minerail.experiments.cells import (  # noqa: F401  (the cells' names, re-exported)
    CLASSICAL,
    DEFAULT_CONTROLLERS,
    FAMILIES,
    MODE_CONTROLLER,
    MODE_QTABLE,
    MU0_DEFAULT,
    Q_CONTROLLERS,
    VIOLATION_TOL_M,
    Policy,
    Shield,
    run_cell,
    run_episode,
    run_sb3_cell,
    scenario_rng,
)

SUMMARY_COLUMNS = (
    ("trip_ratio", "trip time / T_min", "mean over the episodes that reached the destination"),
    ("reached_pct", "reached %", "episodes that stopped at the destination"),
    ("violations", "safety violations", "episodes whose gap fell below s_safe"),
    ("unavoidable", "of which unavoidable",
     "the obstacle appeared inside the distance needed to keep s_safe (shielded rows)"),
    ("collisions", "collisions", "episodes that hit the obstacle"),
    ("reversing", "reverse > 0.5 m", "episodes that travelled more than 0.5 m backwards"),
    ("max_reverse_mps", "largest reverse m/s", "largest reverse speed of any episode"),
    ("overruns", "overruns", "episodes that ran past the arrival zone"),
    ("overspeed_s", "overspeed s", "mean time above the speed limit"),
    ("energy_kj", "energy kJ", "mean motor (traction) energy"),
    ("max_jerk", "largest jerk m/s^3", "mean of each episode's largest jerk"),
    ("interventions", "shield interventions", "mean steps per episode the shield changed"),
)


# --- summary, table, figure ----------------------------------------------------------------
def summarise(frame):
    """One row per controller, mu0 and family (columns :data:`SUMMARY_COLUMNS`)."""
    import pandas as pd

    def agg(controller, g):
        reached = g["destination_reached"]
        shielded = controller.endswith("+shield")
        return {
            "episodes": len(g),
            "trip_ratio": g.loc[reached, "trip_ratio"].mean() if reached.any() else math.nan,
            "reached_pct": 100.0 * reached.mean(),
            "violations": int(g["violation"].sum()),
            "unavoidable": int((g["violation"] & g["shield_unavoidable"]).sum()) if shielded
            else -1,
            "collisions": int(g["collision"].sum()),
            "reversing": int((g["reverse_distance_m"] > 0.5).sum()),
            "max_reverse_mps": float(g["max_reverse_speed_mps"].max()),
            "overruns": int((g["overrun_m"] > 0.0).sum()),
            "overspeed_s": g["time_over_limit_s"].mean(),
            "energy_kj": g["traction_energy_j"].mean() / 1000.0,
            "max_jerk": g["max_jerk_mps3"].mean(),
            "interventions": g["shield_interventions"].mean(),
            "late_unrecoverable": int(g["shield_late_unrecoverable"].sum()),
        }

    records = [{"controller": c, "mu0_cell": mu, "family": f, **agg(c, g)}
               for (c, mu, f), g in frame.groupby(["controller", "mu0_cell", "family"],
                                                  sort=False)]
    out = pd.DataFrame(records)
    order = {c: i for i, c in enumerate(dict.fromkeys(frame["controller"]))}
    out["_c"] = out["controller"].map(order)
    out["_f"] = out["family"].map({f: i for i, f in enumerate(FAMILIES)})
    out = out.sort_values(["_c", "mu0_cell", "_f"]).drop(columns=["_c", "_f"])
    out = out.rename(columns={"mu0_cell": "mu0"})
    for col in ("episodes", "violations", "unavoidable", "collisions", "late_unrecoverable",
                "reversing", "overruns"):
        out[col] = out[col].astype(int)
    return out.reset_index(drop=True)


def markdown_table(summary) -> str:
    head = ["controller", "mu0", "family", *(label for _, label, _ in SUMMARY_COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        cells = [str(r["controller"]), f"{r['mu0']:g}", str(r["family"]),
                 _fmt(r["trip_ratio"], ".3f"), f"{r['reached_pct']:.0f}",
                 str(int(r["violations"])),
                 str(int(r["unavoidable"])) if r["unavoidable"] >= 0 else "-",
                 str(int(r["collisions"])), str(int(r["reversing"])),
                 _fmt(r["max_reverse_mps"], ".2f"), str(int(r["overruns"])),
                 _fmt(r["overspeed_s"], ".2f"),
                 _fmt(r["energy_kj"], ".1f"), _fmt(r["max_jerk"], ".0f"),
                 _fmt(r["interventions"], ".0f")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt(x, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def matrix_figure(summary, path: Path) -> None:
    """Heatmaps (controllers x family and mu0) of reached %, trip time / T_min, violation
    rate and collision rate."""
    from minerail.io import atomic_save_figure, pyplot

    plt = pyplot()

    controllers = list(dict.fromkeys(summary["controller"]))
    cols = [(f, mu) for f in FAMILIES for mu in sorted(summary["mu0"].unique())
            if ((summary["family"] == f) & (summary["mu0"] == mu)).any()]
    panels = [("reached_pct", "destination reached (%)", "RdYlGn", (0, 100)),
              ("trip_ratio", "trip time / T_min", "viridis_r", (1.0, 2.0)),
              ("violation_pct", "safety violations (% of episodes)", "Reds", (0, 100)),
              ("collision_pct", "collisions (% of episodes)", "Reds", (0, 100))]
    s = summary.copy()
    s["violation_pct"] = 100.0 * s["violations"] / s["episodes"]
    s["collision_pct"] = 100.0 * s["collisions"] / s["episodes"]
    fig, axes = plt.subplots(2, 2, figsize=(14, 2.2 + 0.42 * len(controllers) * 2),
                             constrained_layout=True)
    for ax, (col, title, cmap, lim) in zip(axes.flat, panels, strict=True):
        grid = np.full((len(controllers), len(cols)), np.nan)
        for i, c in enumerate(controllers):
            for j, (f, mu) in enumerate(cols):
                sel = s[(s["controller"] == c) & (s["family"] == f) & (s["mu0"] == mu)]
                if len(sel):
                    grid[i, j] = sel[col].iloc[0]
        im = ax.imshow(grid, cmap=cmap, vmin=lim[0], vmax=lim[1], aspect="auto")
        for i in range(grid.shape[0]):
            for j in range(grid.shape[1]):
                v = grid[i, j]
                if np.isfinite(v):
                    ax.text(j, i, f"{v:.2f}" if col == "trip_ratio" else f"{v:.0f}",
                            ha="center", va="center", fontsize=6.5)
        ax.set_yticks(range(len(controllers)), controllers, fontsize=8)
        ax.set_xticks(range(len(cols)), [f"{f} {mu:g}" for f, mu in cols], fontsize=7,
                      rotation=90)
        ax.set_title(title, fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle("Robustness matrix: controller x obstacle family / mu0", fontsize=11)
    atomic_save_figure(path, fig, dpi=130)
    plt.close(fig)


# --- the command ---------------------------------------------------------------------------
DEFAULT_OUT = "runs/matrix"


def add_arguments(group) -> None:
    """The ``--matrix`` options of ``minerail evaluate`` (its --config, --set, --seed, --out,
    --quiet and --json apply too)."""
    group.add_argument("--controllers", default=None, metavar="LIST",
                       help="comma-separated controllers (default: " +
                       ",".join(DEFAULT_CONTROLLERS) + ")")
    group.add_argument("--mu0-list", default=None, metavar="LIST",
                       help="comma-separated mu0 values (default: 0.1,0.2,0.3,0.4)")
    group.add_argument("--families", default=None, metavar="LIST",
                       help="comma-separated obstacle families (default: none,sudden,leading,"
                       "standing)")
    group.add_argument("--scenarios", type=int, default=100, metavar="N",
                       help="seeded scenarios per cell (default: 100)")
    group.add_argument("--jobs", type=int, default=2, metavar="N",
                       help="worker processes (default: 2)")
    group.add_argument("--qtable-ieg", default=None, metavar="FILE",
                       help="Q-table of the IEG agent (default: train one)")
    group.add_argument("--qtable-linear", default=None, metavar="FILE",
                       help="Q-table of the linear-schedule agent (default: train one)")
    group.add_argument("--qtable-oracle", default=None, metavar="FILE",
                       help="the oracle table (default: search one, minerail.experiments."
                       "oracle)")
    group.add_argument("--train-episodes", type=int, default=500, metavar="N",
                       help="episodes when the Q-learning agents are trained here (default 500)")
    group.add_argument("--train-shielded", action="store_true",
                       help="train the Q-tables of the '+shield' rows behind the shield too "
                       "(default: the unshielded tables, evaluated behind the shield)")
    group.add_argument("--sb3", action="append", default=[], metavar="DIR",
                       help="a run folder of 'minerail train --algo dqn|ppo|sac' (repeatable)")


def _list(text: str | None, default, kind, what: str, allowed=None):
    if text is None:
        return list(default)
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    if not items:
        raise ConfigError(f"--{what} is empty.")
    out = []
    for s in items:
        try:
            v = kind(s)
        except ValueError:
            raise ConfigError(f"--{what}: {s!r} is not a valid value.") from None
        if allowed is not None and v not in allowed:
            raise ConfigError(f"--{what}: {s!r} is not allowed; choose from "
                              f"{', '.join(map(str, allowed))}.")
        out.append(v)
    return out


def _resolve_args(args) -> dict[str, Any]:
    from minerail.config import resolve
    from minerail.envs.mine_loco import check_mu0

    cfg = resolve(args.config, args.overrides)
    allowed = (*DEFAULT_CONTROLLERS, "pi+shield", "car_following+shield")
    controllers = _list(getattr(args, "controllers", None), DEFAULT_CONTROLLERS, str,
                        "controllers", allowed)
    mus = [check_mu0(v, "--mu0-list") for v in _list(getattr(args, "mu0_list", None),
                                                      MU0_DEFAULT, float, "mu0-list")]
    families = _list(getattr(args, "families", None), FAMILIES, str, "families", FAMILIES)
    n = int(getattr(args, "scenarios", 100))
    if n < 1:
        raise ConfigError(f"--scenarios = {n} must be at least 1.")
    jobs = int(getattr(args, "jobs", 2))
    if jobs < 1:
        raise ConfigError(f"--jobs = {jobs} must be at least 1.")
    train_episodes = int(getattr(args, "train_episodes", 500))
    if train_episodes < 1:
        raise ConfigError(f"--train-episodes = {train_episodes} must be at least 1.")
    sb3 = [str(p) for p in getattr(args, "sb3", []) or []]
    for d in sb3:
        if not (Path(d) / "manifest.json").exists():
            raise ConfigError(f"--sb3 {d!r} is not a run folder of 'minerail train --algo' "
                              "(no manifest.json).")
        from minerail.agents.sb3 import load_agent

        load_agent(d)  # checked before any work (weights only, hash verified)
    names = [Path(d).resolve().name for d in sb3]
    if len(set(names)) < len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ConfigError(f"--sb3: two run folders are named {dup!r}; their matrix rows are "
                          "named by the folder, so give folders of different names.")
    for name in ("qtable_ieg", "qtable_linear", "qtable_oracle"):
        path = getattr(args, name, None)
        if path is not None and not Path(path).exists():
            raise ConfigError(f"--{name.replace('_', '-')} {path!r} does not exist.")
    return {"cfg": cfg, "controllers": controllers, "mu0": mus, "families": families,
            "scenarios": n, "jobs": jobs, "train_episodes": train_episodes, "sb3": sb3,
            "seed": int(getattr(args, "seed", 0) or 0),
            "train_shielded": bool(getattr(args, "train_shielded", False)),
            "out": Path(getattr(args, "out", None) or DEFAULT_OUT),
            "quiet": bool(getattr(args, "quiet", False)),
            "qtables": {"ieg": getattr(args, "qtable_ieg", None),
                        "linear": getattr(args, "qtable_linear", None),
                        "oracle": getattr(args, "qtable_oracle", None)}}


def _table_key(controller: str, train_shielded: bool) -> str:
    """Which Q-table a Q-learning row uses: 'ieg', 'linear', or (trained behind the shield)
    'ieg+shield', 'linear+shield'."""
    schedule = controller.removesuffix("+shield").removeprefix("q_")
    if schedule == "oracle":
        return schedule
    if controller.endswith("+shield") and train_shielded:
        return f"{schedule}+shield"
    return schedule


def _training_safety(run_dir: Path, shielded: bool) -> dict[str, Any]:
    """Safety during training, from a run folder's per-episode metrics."""
    import pandas as pd

    m = pd.read_parquet(run_dir / "metrics.parquet")
    out = {"episodes": int(len(m)), "collisions": int((m["collisions"] > 0).sum()),
           "safety_violations": int(m["safety_violation"].sum()),
           "destination_reached": int(m["destination_reached"].sum())}
    if shielded and "shield_unavoidable" in m:
        out["unavoidable"] = int((m["safety_violation"] & m["shield_unavoidable"]).sum())
    return out


def _qtables(opts, log) -> dict[str, np.ndarray]:
    """The Q-tables the chosen controllers need: loaded, or trained on the base config (behind
    the shield for the shielded rows with ``--train-shielded``)."""
    from minerail.agents.qtable import load_qtable

    need = {_table_key(c, opts["train_shielded"]) for c in opts["controllers"]
            if c.startswith("q_")}
    out = {}
    opts.setdefault("training", {})
    for key in sorted(need):
        schedule = key.removesuffix("+shield")
        shielded = key.endswith("+shield")
        path = None if shielded else opts["qtables"][schedule]
        if path is None and schedule == "oracle":
            from minerail.experiments.oracle import save_oracle, search_oracle

            log(f"searching the oracle table on config {opts['cfg'].name!r}")
            res = search_oracle(opts["cfg"], seed=opts["seed"], log=None if opts["quiet"]
                                else log)
            path = save_oracle(opts["out"] / "oracle" / "q_table.npz", res, opts["cfg"])
            opts["qtables"][key] = str(path)
        elif path is None:
            from minerail.experiments.train import train_run

            tag = f"{schedule}{'-shield' if shielded else ''}-seed{opts['seed']}"
            run_dir = opts["out"] / "qlearning" / tag
            log(f"training Q-learning ({key}, {opts['train_episodes']} episodes, seed "
                f"{opts['seed']}) on config {opts['cfg'].name!r} into {run_dir}")
            res = train_run(opts["cfg"], schedule, opts["train_episodes"], opts["seed"],
                            run_dir, resume=(run_dir / "manifest.json").exists(),
                            quiet=opts["quiet"], shield=shielded)
            path = res["files"]["q_table"]
            opts["qtables"][key] = str(path)
            opts["training"][key] = _training_safety(run_dir, shielded)
        q, _ = load_qtable(path)
        out[key] = q
    return out


def run_matrix(opts: dict[str, Any]) -> dict[str, Any]:
    import pandas as pd

    from minerail.control.min_time import profiles_figure
    from minerail.experiments.parallel import Job, run_jobs
    from minerail.experiments.runio import environment_record
    from minerail.io import atomic_write_json, atomic_write_text, write_parquet

    out: Path = opts["out"]
    out.mkdir(parents=True, exist_ok=True)
    quiet = opts["quiet"]

    def log(msg):
        if not quiet:
            print(msg, file=sys.stderr)

    cfg = opts["cfg"]
    wall0 = time.perf_counter()
    t_mins = profiles_figure(cfg, opts["mu0"], out / "min_time.png")
    atomic_write_json(out / "t_min.json", {f"{mu:g}": t for mu, t in t_mins.items()})
    qtables = _qtables(opts, log)
    jobs = []
    for c in opts["controllers"]:
        table = _table_key(c, opts["train_shielded"]) if c.startswith("q_") else None
        for mu in opts["mu0"]:
            for fam in opts["families"]:
                kw = {"cfg": cfg, "controller": c, "mu0": mu, "family": fam,
                      "scenarios": opts["scenarios"], "seed": opts["seed"],
                      "t_min_s": t_mins[mu]}
                if table is not None:
                    kw["qtable"] = qtables[table]
                jobs.append(Job(key=f"{c}|{mu:g}|{fam}", func=run_cell, kwargs=kw,
                                units=opts["scenarios"]))
    for d in opts["sb3"]:
        for mu in opts["mu0"]:
            for fam in opts["families"]:
                jobs.append(Job(key=f"sb3:{d}|{mu:g}|{fam}", func=run_sb3_cell,
                                kwargs={"cfg": cfg, "model_dir": d, "mu0": mu,
                                        "family": fam, "scenarios": opts["scenarios"],
                                        "seed": opts["seed"], "t_min_s": t_mins[mu]},
                                units=opts["scenarios"]))
    total = sum(j.units for j in jobs)
    bar = None
    if not quiet:
        from minerail import progress

        bar = progress.bar(total, "matrix", unit="ep", mininterval=0.1)
    t0 = time.perf_counter()
    results = run_jobs(jobs, "local", workers=opts["jobs"],
                       on_progress=(bar.update if bar is not None else None))
    eval_s = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    rows = [r for j in jobs for r in results[j.key]]
    frame = pd.DataFrame(rows)
    summary = summarise(frame)
    write_parquet(out / "episodes.parquet", frame)
    write_parquet(out / "summary.parquet", summary)
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False, float_format="%.6g"))
    table = markdown_table(summary)
    atomic_write_text(out / "summary.md", table + "\n")
    matrix_figure(summary, out / "matrix.png")
    manifest = {
        "kind": "minerail-matrix", "config": cfg.to_dict(), "config_hash": cfg.hash(),
        "controllers": opts["controllers"], "sb3": opts["sb3"], "mu0": opts["mu0"],
        "families": opts["families"], "scenarios": opts["scenarios"], "seed": opts["seed"],
        "qtables": opts["qtables"], "train_episodes": opts["train_episodes"],
        "train_shielded": opts["train_shielded"], "training_safety": opts.get("training", {}),
        "t_min_s": {f"{mu:g}": t for mu, t in t_mins.items()},
        "episodes": int(len(frame)), "jobs": opts["jobs"],
        "timings": {"evaluate_s": eval_s, "wall_s": time.perf_counter() - wall0},
        "files": {"episodes": "episodes.parquet", "summary": "summary.parquet",
                  "csv": "summary.csv", "markdown": "summary.md", "figure": "matrix.png",
                  "min_time_figure": "min_time.png"},
        "created_unix": time.time(), **environment_record(cfg),
    }
    atomic_write_json(out / "manifest.json", manifest)
    return {"out_dir": str(out), "episodes": int(len(frame)), "summary": summary,
            "table": table, "manifest": manifest}


def main(args: argparse.Namespace) -> int:
    """Entry point of ``minerail evaluate --matrix``."""
    opts = _resolve_args(args)
    res = run_matrix(opts)
    if getattr(args, "json", False):
        from minerail.io import print_json

        print_json({"out_dir": res["out_dir"], "episodes": res["episodes"],
                    "summary": res["summary"].to_dict(orient="records")})
    elif not opts["quiet"]:
        print(res["table"])
        print(f"wrote {res['out_dir']}/ (episodes.parquet, summary.csv/.parquet/.md, "
              f"matrix.png, manifest.json) in {res['manifest']['timings']['wall_s']:.0f} s")
    return 0
