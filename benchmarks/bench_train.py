"""Training throughput (issue 4 item 9), printed as a table.

1. the paper's run: one schedule, 500 episodes, one seed, the default scenario, through
   ``train_run`` (checkpoints, traces and the run folder included) and as the bare fused loop;
   wall time after compilation (target <= 5 s) and control steps per second (target >= 2 M,
   each step ten 1 ms physics substeps);
2. the lanes: the runs of ``minerail reproduce`` (``--lanes`` runs: seeds 0.. x linear and
   IEG, 500 episodes each) stepped together on one core through ``train_group``, the way each
   reproduce worker trains its share; control steps of all runs per second of wall time;
3. the Gymnasium path's steps per second (the same agent functions, env.step per step);
4. for scale, the same run's episodes replayed with the torques it applied: the compiled
   physics alone (``advance``) and the task step (``task_step``: smoothing, physics, obstacle,
   state, reward), so that fused = physics + task + learning can be read off the table.

    python benchmarks/bench_train.py [--episodes 500] [--schedule ieg] [--seed 0] [--lanes 20]
                                      [--cpu]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numba as nb
import numpy as np

from minerail.agents.qlearning import QLearningAgent
from minerail.agents.schedules import exploration
from minerail.config import load_config
from minerail.control.task import task_step
from minerail.experiments.fused import TR_TORQUE, FusedTrainer, LaneTrainer
from minerail.experiments.train import GymTrainer, train_group, train_run
from minerail.physics.dynamics import advance

# the clock of the bare loops and replays: wall time, or (--cpu) this thread's CPU time, which a
# machine shared with other work inflates far less (train_run and train_group time themselves)
CLOCK = time.perf_counter


@nb.njit(cache=True)
def _physics_only(loco, p, adh, track, n_sub, dt, torques):
    for i in range(torques.shape[0]):
        advance(loco, p, adh, track, torques[i], 0.0, n_sub, dt)


@nb.njit(cache=True)
def _task_only(loco, p, adh, track, n_sub, dt, task, obs, ep, terms, torques):
    total = 0.0
    lane = (loco, adh, obs, ep, terms)
    for i in range(torques.shape[0]):
        total += task_step(lane, p, track, n_sub, dt, task, torques[i], 0.0)[1]
    return total


def bare_fused(cfg, schedule: str, episodes: int, seed: int) -> tuple[float, int]:
    trainer = FusedTrainer(cfg)
    scratch = QLearningAgent(16, trainer.n_actions, seed=0)
    trainer.run(scratch, np.random.default_rng(0), 0.5, max_steps=2)  # compile / load cache
    agent = QLearningAgent(16, trainer.n_actions, seed=seed)
    rng = np.random.default_rng(seed)
    steps = 0
    t0 = CLOCK()
    for k in range(episodes):
        steps += trainer.run(agent, rng, exploration(schedule, k, episodes))[2]
    return CLOCK() - t0, steps


def lanes_rate(cfg, n_runs: int, episodes: int, out: Path) -> tuple[float, int]:
    """Wall time (after compilation) and control steps of ``n_runs`` runs trained together."""
    runs = [(("linear", "ieg")[k % 2], k // 2, out / f"lane{k}") for k in range(n_runs)]
    train_group(cfg, [("ieg", 0, out / "warm")], 2, quiet=True)  # compile or load the kernel
    res = train_group(cfg, runs, episodes, quiet=True)
    return (max(r["timings"]["train_s"] for r in res),
            sum(int(r["timings"]["steps"]) for r in res))


def bare_lanes(cfg, n_runs: int, episodes: int) -> tuple[float, int]:
    """The lanes loop alone (no metrics, traces or files), ``n_runs`` runs as in lanes_rate."""
    lt = LaneTrainer(cfg, n_runs)
    runs = [(("linear", "ieg")[k % 2], k // 2) for k in range(n_runs)]
    lt.adopt(0, QLearningAgent(16, lt.n_actions, seed=99))  # a throwaway agent and episode
    lt.start(0, np.random.default_rng(99), 0.5, max_steps=2)  # compile or load the kernel
    lt.step()
    rngs = []
    for lane, (_, seed) in enumerate(runs):
        lt.adopt(lane, QLearningAgent(16, lt.n_actions, seed=seed))
        rngs.append(np.random.default_rng(seed))
    done = [0] * n_runs
    t0 = CLOCK()
    for lane, (sched, _) in enumerate(runs):
        lt.start(lane, rngs[lane], exploration(sched, 0, episodes))
    steps = 0
    while finished := lt.step():
        for lane, _end, _failed, n, _rows in finished:
            steps += n
            done[lane] += 1
            if done[lane] < episodes:
                lt.start(lane, rngs[lane], exploration(runs[lane][0], done[lane], episodes))
    return CLOCK() - t0, steps


def gym_rate(cfg, episodes: int, seed: int) -> tuple[float, int]:
    trainer = GymTrainer(cfg)
    agent = QLearningAgent(16, trainer.n_actions, seed=seed)
    rng = np.random.default_rng(seed)
    trainer.run(QLearningAgent(16, trainer.n_actions), np.random.default_rng(1), 0.5)  # warm
    steps = 0
    t0 = CLOCK()
    for k in range(episodes):
        steps += trainer.run(agent, rng, exploration("ieg", k, 500))[2]
    return CLOCK() - t0, steps


def kernel_rates(cfg, schedule: str, episodes: int, seed: int) -> tuple[float, float, int]:
    """The run once more, recording the torque each episode applied; then every episode
    replayed from the same reset with those torques, through ``advance`` and ``task_step``."""
    trainer = FusedTrainer(cfg)
    sim = trainer.sim
    lo = sim.loco
    agent = QLearningAgent(16, trainer.n_actions, seed=seed)
    rng = np.random.default_rng(seed)
    torques = [trainer.run(agent, rng, exploration(schedule, k, episodes), capture=True)[3]
               [:, TR_TORQUE].copy() for k in range(episodes)]
    steps = sum(len(tq) for tq in torques)
    rates = []
    for which in ("physics", "task"):
        rng = np.random.default_rng(seed)  # the same scenario draws as the run
        elapsed = 0.0
        for k in range(-1, episodes):  # episode -1 compiles or loads the kernel
            tq = torques[max(k, 0)][:2] if k < 0 else torques[k]
            sim.reset(np.random.default_rng(0) if k < 0 else rng)
            t0 = CLOCK()
            if which == "physics":
                _physics_only(lo.state, lo.p, lo.adh, lo.track_array, lo.n_sub, lo.dt, tq)
            else:
                _task_only(lo.state, lo.p, lo.adh, lo.track_array, lo.n_sub, lo.dt, sim.task,
                           sim.obs, sim.ep, sim.terms, tq)
            if k >= 0:
                elapsed += CLOCK() - t0
        rates.append(steps / elapsed)
    return rates[0], rates[1], steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--schedule", default="ieg")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gym-episodes", type=int, default=20)
    ap.add_argument("--lanes", type=int, default=20,
                    help="runs trained together in the lanes row (0: skip it)")
    ap.add_argument("--cpu", action="store_true",
                    help="time the bare loops and replays by this thread's CPU time, not wall "
                    "time (for a machine busy with other work)")
    args = ap.parse_args()
    global CLOCK
    if args.cpu:
        CLOCK = time.thread_time
    cfg = load_config("paper")
    rows = []

    out = Path(tempfile.mkdtemp(prefix="bench_train_"))
    try:
        train_run(cfg, args.schedule, 3, args.seed, out / "warm", quiet=True)  # compile/cache
        res = train_run(cfg, args.schedule, args.episodes, args.seed, out / "run", quiet=True)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    tm = res["timings"]
    rows.append((f"train_run, {args.episodes} episodes ({args.schedule}, seed {args.seed}), "
                 "all I/O", tm["wall_s"], tm["steps"], tm["steps"] / tm["train_s"], "<= 5 s"))

    wall, steps = bare_fused(cfg, args.schedule, args.episodes, args.seed)
    rows.append((f"fused loop alone, {args.episodes} episodes", wall, steps, steps / wall,
                 ">= 2 M steps/s"))
    if steps != tm["steps"]:
        raise SystemExit(f"bare loop took {steps} steps, train_run {tm['steps']}: not the same "
                         "run")

    if args.lanes:
        out = Path(tempfile.mkdtemp(prefix="bench_lanes_"))
        try:
            wall, steps = lanes_rate(cfg, args.lanes, args.episodes, out)
        finally:
            shutil.rmtree(out, ignore_errors=True)
        rows.append((f"train_group, {args.lanes} runs in lanes, {args.episodes} ep. each, I/O",
                     wall, steps, steps / wall, ""))
        group_steps = steps
        wall, steps = bare_lanes(cfg, args.lanes, args.episodes)
        if steps != group_steps:
            raise SystemExit(f"bare lanes took {steps} steps, train_group {group_steps}: not "
                             "the same runs")
        rows.append((f"lanes loop alone, {args.lanes} runs x {args.episodes} episodes", wall,
                     steps, steps / wall, ">= 2 M steps/s"))

    wall, steps = gym_rate(cfg, args.gym_episodes, args.seed)
    rows.append((f"Gymnasium path, first {args.gym_episodes} episodes", wall, steps,
                 steps / wall, ""))

    phys, task, steps = kernel_rates(cfg, args.schedule, args.episodes, args.seed)
    rows.append(("the run replayed: physics advance() alone", steps / phys, steps, phys,
                 "(scale)"))
    rows.append(("the run replayed: task_step() alone", steps / task, steps, task, "(scale)"))

    print(f"{'what':58s} {'time s':>8s} {'steps':>10s} {'steps/s':>12s}  target")
    for what, wall, steps, rate, target in rows:
        w = "" if wall != wall else f"{wall:8.2f}"
        print(f"{what:58s} {w:>8s} {steps:10,d} {rate:12,.0f}  {target}")
    print("(control steps of 10 ms, each ten 1 ms physics substeps; one core; the loops and "
          f"replays timed by {'thread CPU' if args.cpu else 'wall'} time)")


if __name__ == "__main__":
    main()
