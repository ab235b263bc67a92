"""Throughput of the minimum-time profile, the controllers and the safety shield.

    python benchmarks/bench_baselines.py

Prints one table: the time per call (or per episode) of each piece, measured after a warm-up
(so numba's compilation is not counted), on the paper's route.
"""

from __future__ import annotations

import time

import numpy as np

from minerail.config import load_config
from minerail.control.baselines import PIController, controller_command
from minerail.control.min_time import minimum_time_profile
from minerail.control.shield import Shield, shield_step
from minerail.control.sim import TaskSim
from minerail.experiments import matrix as mx


def _per_call(fn, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def main() -> None:
    cfg = load_config("paper")
    rows = []
    for mu in (0.1, 0.4):
        t = _per_call(lambda mu=mu: minimum_time_profile(cfg, mu), 3)
        rows.append((f"minimum-time profile, 0.05 m grid, mu0 {mu:g}", t * 1e3, "ms/call"))
    sim = TaskSim(cfg, mu0=0.4)
    sim.reset(np.random.default_rng(0), "standing")
    shield = Shield(sim)
    shield.reset()
    for _ in range(300):  # cruise at speed
        sim.step(*shield.filter(300.0)[:2])
    lo = sim.loco
    rows.append(("shield_step, torque passes (cruising, obstacle ahead)",
                 _per_call(lambda: shield_step(lo.state, sim.obs, lo.track_array, lo.p, lo.adh,
                                               shield.sa, 11.0, 0.0), 5000) * 1e6, "us/call"))
    rows.append(("shield_step, torque reduced (full throttle at the limit)",
                 _per_call(lambda: shield_step(lo.state, sim.obs, lo.track_array, lo.p, lo.adh,
                                               shield.sa, 300.0, 0.0), 5000) * 1e6, "us/call"))
    pi = PIController(cfg, mu0=0.4)
    rows.append(("PI controller_command", _per_call(
        lambda: controller_command(pi.cp, pi.cs, pi.sched, pi.track, pi.p, 10.0, 2.0, 30.0),
        20000) * 1e6, "us/call"))
    q = np.zeros((16, cfg.mdp.action_grid().shape[0]))
    for name, table in (("pi", None), ("car_following", None), ("q_ieg", q),
                        ("q_ieg+shield", q)):
        n = 10
        mx.run_cell(cfg, name, 0.4, "sudden", 1, 0, 72.0, table)
        t0 = time.perf_counter()
        res = mx.run_cell(cfg, name, 0.4, "sudden", n, 0, 72.0, table)
        dt = (time.perf_counter() - t0) / n
        steps = np.mean([r["steps"] for r in res])
        rows.append((f"matrix episode, {name} (sudden, {steps:.0f} steps)", dt * 1e3,
                     f"ms/episode ({dt / steps * 1e6:.2f} us/step)"))
    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'time':>10}  unit")
    for what, value, unit in rows:
        print(f"{what:<{width}}  {value:>10.2f}  {unit}")


if __name__ == "__main__":
    main()
