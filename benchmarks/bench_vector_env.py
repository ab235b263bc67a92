"""Environment steps per second of the native vector env beside Gymnasium's own vector envs.

Rows: ``gymnasium.make_vec("minerail/MineLoco-v0", N)`` (the native
:class:`~minerail.envs.vector.MineLocoVectorEnv`, one compiled call per step for all lanes) in
the paper mode (601 grid actions, 16 states) and the continuous mode; the same env through
Gymnasium's ``SyncVectorEnv`` (one Python ``step`` per lane, 15-key info merged); and
Gymnasium's ``CartPole-v1`` vector entry point (NumPy, vectorised across lanes), the reference
of the target. Actions are drawn beforehand; the autoreset steps are counted. An environment
step is one lane advancing one control step (10 ms, ten 1 ms physics substeps). Rates are per
second of this process's CPU time (``time.process_time``), so other load on a shared machine
does not inflate them; the best of ``--repeats`` rounds is shown.

    python benchmarks/bench_vector_env.py [--envs 64] [--steps 2000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np

import minerail.envs as menvs


def timed(venv, actions) -> float:
    """Environment steps per CPU second over ``actions`` (shape (steps, N, ...))."""
    venv.reset(seed=0)
    step = venv.step
    c0 = time.process_time()
    for a in actions:
        step(a)
    return actions.shape[0] * actions.shape[1] / max(time.process_time() - c0, 1e-9)


def grid_actions(steps: int, n: int, rng) -> np.ndarray:
    """Torque random walks on the paper grid, biased forward so the lanes cover the route."""
    walk = np.clip(np.cumsum(rng.integers(-25, 26, (steps, n)), axis=0), -300, 300)
    return (walk + 380).clip(0, 600).astype(np.int64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, default=64, help="lanes (num_envs)")
    ap.add_argument("--steps", type=int, default=2000, help="vector steps per timed pass")
    ap.add_argument("--repeats", type=int, default=3, help="timed rounds (best shown)")
    ap.add_argument("--sync-envs", type=int, default=8,
                    help="lanes of the SyncVectorEnv row (slow: one Python step per lane)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n, steps = args.envs, args.steps
    grid = grid_actions(steps, n, rng)
    cont = (grid[..., None] / 300.0 - 1.0).astype(np.float32)
    print("compiling (a minute on a cold numba cache) ...", flush=True)
    cases = {
        f"MineLoco native, paper mode, {n} envs":
            (menvs.make_vec(n, "paper"), grid),
        f"MineLoco native, continuous mode, {n} envs":
            (menvs.make_vec(n, "paper", observation="continuous", action="continuous"), cont),
        f"MineLoco SyncVectorEnv, paper mode, {args.sync_envs} envs":
            (gym.make_vec(menvs.ENV_ID, num_envs=args.sync_envs, vectorization_mode="sync"),
             grid[: max(1, steps // 4), : args.sync_envs]),
        f"CartPole-v1 vector entry point, {n} envs":
            (gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point"),
             rng.integers(0, 2, (steps * 4, n))),
    }
    for venv, acts in cases.values():  # warm-up: compile and touch every path once
        timed(venv, acts[:50])
    best = dict.fromkeys(cases, 0.0)
    for _ in range(args.repeats):
        for name, (venv, acts) in cases.items():
            best[name] = max(best[name], timed(venv, acts))
    cpu = platform.processor() or platform.machine()
    print(f"\nenv steps per CPU second (best of {args.repeats}; {cpu}, {os.cpu_count()} cores, "
          "one process)\n")
    width = max(map(len, cases))
    print(f"{'case':<{width}}  {'steps/s':>12}  {'vs CartPole':>11}")
    ref = best[f"CartPole-v1 vector entry point, {n} envs"]
    for name, rate in best.items():
        print(f"{name:<{width}}  {rate:>12,.0f}  {rate / ref:>10.2f}x")
    for venv, _ in cases.values():
        venv.close()


if __name__ == "__main__":
    main()
