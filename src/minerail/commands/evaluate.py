"""``minerail evaluate``: run a saved Q-table's greedy policy (or the robustness matrix)."""

from __future__ import annotations

import argparse

from minerail.commands._common import add_config_options, add_quiet, subparser
from minerail.io import print_json


def register(sub) -> None:
    p = subparser(sub, "evaluate", "evaluate a trained Q-table greedily on new scenarios",
                  "  minerail evaluate --qtable runs/ieg0/q_table.npz\n"
                  "  minerail evaluate --qtable runs/ieg0/q_table.npz --episodes 100 --seed 7\n"
                  "  minerail evaluate --qtable q.npz --set adhesion.mu0=0.2 --json\n"
                  "  minerail evaluate --matrix --out runs/matrix")
    p.add_argument("--qtable", metavar="FILE", help="a q_table.npz written by minerail train")
    add_config_options(p)
    p.add_argument("--episodes", type=int, default=10, help="episodes (default: 10)")
    p.add_argument("--seed", type=int, default=0, help="scenario and tie-break seed (default 0)")
    p.add_argument("--scenario-kind", default=None,
                   choices=("none", "sudden", "leading", "standing", "mixed"),
                   help="fix the obstacle family of every episode")
    p.add_argument("--mu0", type=float, default=None, help="fix the friction coefficient")
    p.add_argument("--path", choices=("auto", "fused", "gym"), default=None,
                   help="fused compiled loop or the Gymnasium env (default: auto)")
    p.add_argument("--shield", action="store_true", help="run behind the safety shield")
    p.add_argument("--out", default=None, metavar="FILE|DIR",
                   help="write the per-episode metrics (Parquet file; a folder for --matrix)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--matrix", action="store_true",
                   help="the robustness matrix: every controller x mu0 x scenario family "
                   "(minerail.experiments.matrix)")
    add_quiet(p)
    _matrix_arguments(p)
    p.set_defaults(func=_run)


def _matrix_arguments(p: argparse.ArgumentParser) -> None:
    """The matrix module's own options."""
    from minerail.experiments.matrix import add_arguments

    add_arguments(p.add_argument_group("--matrix options"))


def _run(args: argparse.Namespace) -> int:
    from minerail.commands._common import MAX_EPISODES, check_count, check_out_dir, check_out_file
    from minerail.errors import ConfigError

    if args.matrix:
        from minerail.experiments import matrix

        check_out_dir(args.out if args.out is not None else matrix.DEFAULT_OUT)
    elif args.out is not None:
        check_out_file(args.out, "--out", (".parquet",))
    check_count("--episodes", args.episodes, 1, MAX_EPISODES)
    check_count("--seed", args.seed, 0, 2**63 - 1)
    if args.matrix:
        from minerail.experiments import matrix

        return int(matrix.main(args) or 0)
    if not args.qtable:
        raise ConfigError("--qtable FILE is required (or --matrix).")
    if args.episodes < 1:
        raise ConfigError(f"--episodes = {args.episodes} must be at least 1.")
    from minerail.config import resolve
    from minerail.experiments.train import evaluate_qtable

    cfg = resolve(args.config, args.overrides)
    frame, notes = evaluate_qtable(cfg, args.qtable, args.episodes, args.seed, args.path,
                                   args.scenario_kind, args.mu0, args.shield)
    if args.out:
        from minerail.io import write_parquet

        write_parquet(args.out, frame)
    summary = evaluation_summary(frame)
    if args.json:
        from minerail.envs import env_id_of

        print_json({"qtable": args.qtable, "env_id": env_id_of(cfg), "notes": notes,
                    "summary": summary})
        return 0
    if not args.quiet:
        from minerail.analysis.metrics import REVERSE_TOL_M

        for note in notes:
            print(f"note: {note}")
        print(evaluation_table(frame))
        print(f"mean return {summary['mean_return']:.2f}, destination reached "
              f"{summary['destination_rate']:.0%}, collisions {summary['collisions']}, "
              f"safety violations {summary['safety_violations']} of "
              f"{summary['episodes_with_obstacle']} episodes with an obstacle, "
              f"reverse travel > {REVERSE_TOL_M:g} m in {summary['reverse_episodes']}, "
              f"overrun in {summary['overrun_episodes']}, failed {summary['failed']}")
    return 0


def evaluation_summary(frame) -> dict:
    from minerail.analysis.metrics import REVERSE_TOL_M

    met = frame[frame["obstacle_met"]]
    reached = frame[frame["destination_reached"]]
    return {
        "episodes": int(len(frame)),
        "mean_return": float(frame["return"].mean()),
        "destination_rate": float(frame["destination_reached"].mean()),
        "mean_trip_time_s": float(reached["trip_time_s"].mean()) if len(reached) else None,
        "collisions": int(frame["collisions"].sum()),
        "episodes_with_obstacle": int(len(met)),
        "mean_safety_index_m": float(met["safety_index_m"].mean()) if len(met) else None,
        "safety_violations": int(met["safety_violation"].sum()),
        "mean_time_over_limit_s": float(frame["time_over_limit_s"].mean()),
        "mean_time_over_limit_abs_s": float(frame["time_over_limit_abs_s"].mean()),
        "reverse_episodes": int((frame["reverse_distance_m"] > REVERSE_TOL_M).sum()),
        "max_reverse_distance_m": float(frame["reverse_distance_m"].max()),
        "max_reverse_speed_mps": float(frame["max_reverse_speed_mps"].max()),
        "overrun_episodes": int((frame["overrun_m"] > 0.0).sum()),
        "max_overrun_m": float(frame["overrun_m"].max()),
        "failed": int(frame["failed"].sum()),
        "end_reasons": {str(k): int(v) for k, v in frame["end_reason"].value_counts().items()},
    }


def evaluation_table(frame) -> str:
    cols = ["episode", "return", "steps", "end_reason", "duration_s", "safety_index_m",
            "collisions", "time_over_limit_s", "reverse_distance_m", "max_reverse_speed_mps",
            "overrun_m", "mu0", "scenario_kind"]
    return frame[cols].to_string(index=False, float_format=lambda v: f"{v:.2f}")
