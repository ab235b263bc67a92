"""``minerail train``: one run of the paper's tabular Q-learning (or a deep RL agent)."""

from __future__ import annotations

import argparse
from pathlib import Path

from minerail.commands._common import add_config_options, add_quiet, subparser
from minerail.io import print_json, read_manifest


def register(sub) -> None:
    p = subparser(sub, "train", "train tabular Q-learning on the paper's task (Algorithm 2)",
                  "  minerail train --schedule ieg --episodes 500 --seed 0 --out runs/ieg0\n"
                  "  minerail train --schedule linear --config paper-45s --out runs/lin45\n"
                  "  minerail train --out runs/ieg0 --resume          continue a killed run\n"
                  "  minerail train --set training.alpha=0.1 --set adhesion.mu0=0.2 --out r\n"
                  "  minerail train --algo ppo --seed 0 --out runs/ppo0     (30 M env steps)\n"
                  "  minerail train --algo ppo --config deep-mixed-mu0 --out r   (mu0 0.1-0.4)\n"
                  "  minerail train --algo dqn --seed 0 --out runs/dqn0     (6 M env steps)\n"
                  "  minerail train --algo sac --timesteps 3000000 --start-spread 0 --out r")
    p.add_argument("--schedule", choices=("ieg", "linear", "constant", "exponential"),
                   default=None, help="exploration schedule (default: training.schedule, ieg)")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes (default: training.episodes, 500)")
    p.add_argument("--seed", type=int, default=None, help="run seed (default: training.seed, 0)")
    add_config_options(p)
    p.set_defaults(config=None)  # None: paper, or on --resume the run's own config
    p.add_argument("--scenario", dest="config", metavar="PRESET|FILE",
                   help="same as --config (a scenario preset or TOML file)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="run folder (default: runs/train-SCHEDULE-seedSEED)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint, with its own "
                        "config, schedule, seed and episodes (a different one given: "
                        "refused)")
    p.add_argument("--algo", choices=("qlearning", "dqn", "ppo", "sac"), default="qlearning",
                   help="qlearning (the paper's) or a Stable-Baselines3 agent (extra 'deep')")
    p.add_argument("--timesteps", type=int, default=None,
                   help="deep RL only: environment steps (10 ms control steps, summed over "
                        "the vector env's lanes) to train (default per algorithm: "
                        "minerail.agents.sb3.default_timesteps)")
    p.add_argument("--start-spread", type=float, default=None, metavar="P",
                   help="deep RL only: the share of training episodes started along the "
                        "route, in [0, 1] (default: minerail.agents.sb3.default_start_spread, "
                        "0.5); evaluation starts at the route's start")
    p.add_argument("--action", choices=("grid", "continuous"), default=None,
                   help="deep RL only: the 10 N m torque grid or continuous torque (default: "
                        "DQN the grid, PPO and SAC continuous; PPO takes either)")
    p.add_argument("--keep", choices=("best", "last"), default=None,
                   help="deep RL only: the policy the run folder keeps, the best point of "
                        "the learning curve (default) or the last")
    p.add_argument("--shield", action="store_true",
                   help="train behind the safety shield (minerail.control.shield)")
    p.add_argument("--path", choices=("auto", "fused", "gym"), default=None,
                   help="fused compiled loop or the Gymnasium env (default: training.path, auto)")
    p.add_argument("--checkpoint-every", type=int, default=None, metavar="N",
                   help="episodes between checkpoints (default: training.checkpoint_every)")
    p.add_argument("--trace-every", type=int, default=None, metavar="N",
                   help="keep the trace of every Nth episode (default: training.trace_every)")
    p.add_argument("--json", action="store_true", help="print the run record as JSON")
    add_quiet(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from minerail.commands._common import (
        MAX_EPISODES,
        check_count,
        check_out_dir,
    )
    from minerail.config import resolve
    from minerail.errors import ConfigError

    for name in ("episodes", "checkpoint_every", "trace_every", "timesteps"):
        value = getattr(args, name)
        if value is not None and value < (1 if name in ("episodes", "timesteps") else 0):
            flag = "--" + name.replace("_", "-")
            raise ConfigError(f"{flag} = {value} must be at least "
                              f"{1 if name in ('episodes', 'timesteps') else 0}.")
    check_count("--episodes", args.episodes, 1, MAX_EPISODES)
    check_count("--timesteps", args.timesteps, 1, 10_000_000_000)
    if args.start_spread is not None and not 0.0 <= args.start_spread <= 1.0:
        raise ConfigError(f"--start-spread = {args.start_spread} must be in [0, 1].")
    tabular = args.algo == "qlearning"  # the learner, picked once
    if tabular:
        _refuse_deep_flags(args)
    overrides = list(args.overrides)
    if args.checkpoint_every is not None:
        overrides.append(f"training.checkpoint_every={args.checkpoint_every}")
    if args.trace_every is not None:
        overrides.append(f"training.trace_every={args.trace_every}")
    args.overrides = overrides
    cfg = resolve(args.config, args.overrides)
    t = cfg.training
    schedule = args.schedule or t.schedule
    seed = t.seed if args.seed is None else args.seed
    out = args.out if args.out is not None else f"runs/train-{schedule}-seed{seed}"
    check_out_dir(out)
    result = (_train_tabular(args, cfg, Path(out), schedule, seed) if tabular
              else _train_deep(args, cfg, Path(out), schedule, seed))
    if args.json:
        print_json(result)
    elif not args.quiet:
        print(closing_summary(result))
    failed = (result.get("summary") or {}).get("failed_episodes") or 0
    if failed and failed >= (result.get("episodes") or 0):
        import sys

        said = result.get("backend_error")
        said = f"; the simulator said: {said}" if said else ""
        sys.stderr.write(f"minerail: error: all {failed} episodes failed in the simulator "
                         f"(sim_error{said}; see fmu-worker.log in the run folder); nothing "
                         "was learned.\n")
        return 1
    return 0


#: the deep RL agents' own flags, by attribute, and what the tabular learner does instead
DEEP_ONLY = {
    "timesteps": ("--timesteps", "the paper's Q-learning trains for --episodes episodes."),
    "start_spread": ("--start-spread", "the paper's Q-learning starts every episode at the "
                     "route's start."),
    "keep": ("--keep", "a Q-table run keeps its last table."),
    "action": ("--action", "the paper's Q-learning acts on its grid (mdp.torque_step_nm)."),
}


def _refuse_deep_flags(args: argparse.Namespace) -> None:
    from minerail.errors import ConfigError

    for name, (flag, instead) in DEEP_ONLY.items():
        if getattr(args, name) is not None:
            raise ConfigError(f"{flag} is for the deep RL agents (--algo dqn|ppo|sac); "
                              f"{instead}")


def _train_tabular(args: argparse.Namespace, cfg, out: Path, schedule: str | None,
                   seed: int | None) -> dict:
    """The tabular learner: its spec resolved here (on ``--resume`` the settings and config
    omitted are the run's in ``out``), then trained."""
    from minerail.experiments.train import tabular_spec, train_tabular

    if args.resume:
        cfg = _resumed(out, args) or cfg
        schedule, seed = args.schedule, args.seed
    spec = tabular_spec(cfg, out, schedule, args.episodes, seed, path=args.path,
                        shield=args.shield, resume=args.resume)
    return train_tabular(spec, quiet=args.quiet)


def _train_deep(args: argparse.Namespace, cfg, out: Path, schedule: str, seed: int) -> dict:
    """A deep learner: its spec resolved here (the algorithm's defaults filled in), then
    trained."""
    from minerail.errors import ConfigError
    from minerail.experiments.train import effective_config

    try:
        from minerail.experiments import deep
    except ModuleNotFoundError as exc:
        raise ConfigError(f"--algo {args.algo} needs minerail.experiments.deep and the 'deep' "
                          f"extra (pip install 'minerail[deep]'); missing: {exc.name}.") from None
    cfg = effective_config(cfg, schedule, args.episodes, seed)
    spec = deep.deep_spec(cfg, args.algo, out, timesteps=args.timesteps,
                          start_spread=args.start_spread, keep=args.keep, action=args.action,
                          shield=args.shield)
    return deep.train_deep(spec, quiet=args.quiet)


def _resumed(out: Path, args: argparse.Namespace):
    """``--resume`` of the Q-learning run in ``out``: its schedule, seed and episodes fill
    ``args`` where omitted, and its config is returned (None: nothing to take, the command
    line's config stands); a setting given and different is a ConfigError naming it."""
    from minerail.experiments.reproduce import resumed_config, take_recorded
    from minerail.experiments.runio import identity_hash
    from minerail.experiments.train import RUN_SETTINGS, effective_config, recorded_run

    rec = recorded_run(out)
    if rec is None:
        return None
    given = {k: getattr(args, k) for k in RUN_SETTINGS}
    vars(args).update(take_recorded(out, given, rec, RUN_SETTINGS))
    was = rec["config"]
    if was is None:
        return None

    def prepare(c):
        return effective_config(c, args.schedule, args.episodes, args.seed)

    return resumed_config(out, args.config, args.overrides, was.raw, identity_hash(was),
                          hash_of=identity_hash, prepare=prepare)


def closing_summary(result: dict) -> str:
    s = result.get("summary") or {}
    tm = result.get("timings") or {}
    if result.get("path") == "sb3":  # deep RL: the budget in environment steps, then a test
        steps = (read_manifest(Path(str(result.get("out_dir")))) or {}).get("env_steps", 0)
        lines = [f"trained {result.get('schedule')} seed {result.get('seed')}: {steps:,} "
                 f"environment steps; greedy evaluation on {result.get('episodes')} new "
                 "scenarios"]
    else:
        lines = [f"trained {result.get('schedule')} seed {result.get('seed')}: "
                 f"{result.get('episodes')} episodes on the {result.get('path')} path"]
    if tm:
        parts = [f"{tm.get('train_s', 0):.2f} s training"]
        if "compile_s" in tm:  # the tabular paths; a deep RL run reports its steps itself
            rate = tm.get("steps_per_s")
            parts[0] += (f" + {tm['compile_s']:.2f} s compile/load, {tm.get('steps', 0):,} "
                         "steps" + (f" ({rate / 1e6:.2f} M steps/s)" if rate else ""))
        if tm.get("resumed_from_episode"):
            parts.append(f"resumed at episode {tm['resumed_from_episode']}")
        lines.append("  time: " + ", ".join(parts))
    if s:
        w = s.get("window") or ["?", "?"]

        def fmt(v, spec):
            return "n/a" if v is None else format(v, spec)

        lines.append(f"  episodes {w[0]}-{w[1]}: mean return "
                     f"{fmt(s.get('window_mean_return'), '.2f')}, destination reached "
                     f"{fmt(s.get('window_destination_rate'), '.0%')}, collisions "
                     f"{s.get('window_collisions')}, safety index "
                     f"{fmt(s.get('window_safety_index_m'), '.2f')} m over "
                     f"{s.get('window_episodes_with_obstacle')} episodes with an obstacle")
        ends = ", ".join(f"{k} {v}" for k, v in sorted(s.get("end_reasons", {}).items()))
        lines.append(f"  all episodes: {ends}; failed (rolled back) "
                     f"{s.get('failed_episodes', 0)}")
    out = Path(str(result.get("out_dir")))
    if result.get("backend_error"):
        lines.append(f"  the simulator's last error: {result['backend_error']} (its worker's "
                     f"log: {out / 'fmu-worker.log'})")
    names = sorted(f.name for f in out.iterdir() if f.is_file()) if out.is_dir() else []
    lines.append(f"  wrote {out}/ ({', '.join(names)})")
    return "\n".join(lines)
