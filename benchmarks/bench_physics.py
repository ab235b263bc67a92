"""Throughput of the physics core, printed as a table (not part of the tests).

    python benchmarks/bench_physics.py            # about half a minute
    python benchmarks/bench_physics.py --quick    # fewer repetitions
    python benchmarks/bench_physics.py --ideal    # the ideal torque source (paper-ideal)

Rows:
* physics substeps/s of the compiled core on one core, single vehicle (``dynamics.advance``,
  called from a compiled loop, 10 substeps of 1 ms per control step), for five workloads;
* the same for the batched kernel (``dynamics.advance_batch``: many independent vehicles of
  the same type on the same track, each with its own friction and commands, stepped together
  so that the common case is vectorised across vehicles);
* control steps/s through the Python stepper ``Locomotive.step`` (one Python call per 10 ms).

Times are the best of several repetitions of thread CPU time (robust against other processes
on a shared machine); targets (issue 2): >= 20 M substeps/s, >= 200 k control steps/s.
"""

from __future__ import annotations

import argparse
import platform
import time

import numba as nb
import numpy as np

from minerail.config import load_config
from minerail.physics import dynamics as dyn
from minerail.physics.params import polach_coefficients
from minerail.physics.stepper import Locomotive

N_SUB = 10
DT = 0.001


# not cached: numba's cache would keep the compiled core inside these drivers after the core
# changed (it checks only this file), and the table would time the old core
@nb.njit
def _drive(state, p, adh, track, torques, brakes, n_sub, dt):
    ok = True
    for k in range(torques.shape[0]):
        ok = dyn.advance(state, p, adh, track, torques[k], brakes[k], n_sub, dt) and ok
    return ok


@nb.njit
def _drive_batch(states, p, adh, track, torques, brakes, n_sub, dt, ok):
    for k in range(torques.shape[0]):
        dyn.advance_batch(states, p, adh, track, torques[k], brakes[k], n_sub, dt, ok)


def _best(fn, args: tuple, reps: int) -> float:
    """Best thread CPU time of ``fn(*args)`` over ``reps`` calls, after one warm-up call."""
    fn(*args)
    best = float("inf")
    for _ in range(reps):
        t0 = time.thread_time()
        fn(*args)
        best = min(best, time.thread_time() - t0)
    return best


def _single_run(state, p, adh, track, tq, br, v0, radius):
    dyn.init_state(state, 0.0, v0, radius, track)
    assert _drive(state, p, adh, track, tq, br, N_SUB, DT)


def _batch_run(states, p, adh, track, torques, brakes, v0, radius, ok):
    for j in range(states.shape[0]):
        dyn.init_state(states[j], 0.0, v0, radius, track)
    _drive_batch(states, p, adh, track, torques, brakes, N_SUB, DT, ok)
    assert ok.all()


def _stepper_run(loco, steps):
    loco.reset(0.0, 1.0)
    step = loco.step
    for _ in range(steps):
        step(150.0)


def workloads(steps: int) -> dict[str, tuple[float, float, np.ndarray, np.ndarray]]:
    """name -> (mu0, initial speed, torque per control step, brake per control step)."""
    t = np.arange(steps) * N_SUB * DT
    zeros = np.zeros(steps)
    return {
        "traction below adhesion (150 N m, mu0 0.4)": (0.4, 1.0, np.full(steps, 150.0), zeros),
        "coasting (0 N m from 2.83 m/s)": (0.4, 2.83, zeros, zeros),
        "hydraulic brake, then standing": (0.4, 2.83, zeros, np.full(steps, 300.0)),
        "wheel spin (388 N m, mu0 0.2)": (0.2, 0.0, np.full(steps, 388.0), zeros),
        "mixed: 300 sin(2 pi t / 10 s), mu0 0.3": (0.3, 0.0, 300.0 * np.sin(2 * np.pi * t / 10),
                                                    zeros),
    }


def bench_single(cfg, reps: int, steps: int) -> list[tuple[str, float]]:
    p = cfg.vehicle.bundle()
    track = cfg.track.bundle()
    rows = []
    for name, (mu0, v0, tq, br) in workloads(steps).items():
        args = (dyn.new_state(), p, polach_coefficients(mu0), track, tq, br, v0,
                cfg.vehicle.wheel_radius_m)
        rows.append((name, steps * N_SUB / _best(_single_run, args, reps)))
    return rows


def bench_batch(cfg, reps: int, steps: int, sizes) -> list[tuple[str, int, float]]:
    p = cfg.vehicle.bundle()
    track = cfg.track.bundle()
    rng = np.random.default_rng(0)
    rows = []
    for name, (_mu0, v0, tq, br) in workloads(steps).items():
        if name.startswith("coasting") or name.startswith("hydraulic"):
            continue
        for n in sizes:
            mu = rng.uniform(0.25, 0.6, n) if "spin" not in name else np.full(n, 0.2)
            adh = np.concatenate([polach_coefficients(m) for m in mu])
            scale = rng.uniform(0.8, 1.2, n)  # each vehicle its own torque
            torques = np.ascontiguousarray(tq[:, None] * scale[None, :])
            brakes = np.ascontiguousarray(np.repeat(br[:, None], n, axis=1))
            args = (np.zeros((n, dyn.N_STATE)), p, adh, track, torques, brakes, v0,
                    cfg.vehicle.wheel_radius_m, np.zeros(n, np.bool_))
            rows.append((name, n, steps * N_SUB * n / _best(_batch_run, args, reps)))
    return rows


def bench_stepper(cfg, reps: int, steps: int) -> float:
    loco = Locomotive.from_config(cfg, mu0=0.4)
    return steps / _best(_stepper_run, (loco, steps), reps)


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--ideal", action="store_true",
                    help="the ideal reversible torque source (vehicle.model = ideal, as "
                    "paper-ideal) instead of the realistic vehicle")
    args = ap.parse_args()
    reps = 3 if args.quick else 7
    cfg = load_config("straight", ["vehicle.model='ideal'"] if args.ideal else [])
    print(f"minerail physics benchmark: {_cpu_name()}, "
          f"Python {platform.python_version()}, numba {nb.__version__}, one thread, "
          f"vehicle model {cfg.vehicle.model}")
    print(f"dt = {DT * 1e3:g} ms, {N_SUB} substeps per control step; best of {reps} "
          "(thread CPU time)\n")
    single = bench_single(cfg, reps, 2000)
    batch = bench_batch(cfg, reps, 200, (64, 1024, 8192))
    stepper = bench_stepper(cfg, reps, 50_000 if args.quick else 200_000)
    w = max(len(n) for n, _ in single) + 10
    print(f"{'compiled core, single vehicle':{w}s}  {'M substeps/s':>12s}")
    for name, rate in single:
        print(f"  {name:{w - 2}s}  {rate / 1e6:12.1f}")
    print(f"\n{'compiled core, batched (vehicles)':{w}s}  {'M substeps/s':>12s}")
    for name, n, rate in batch:
        print(f"  {name + f' x {n}':{w - 2}s}  {rate / 1e6:12.1f}")
    print(f"\n{'Python stepper Locomotive.step':{w}s}  {'k steps/s':>12s}")
    print(f"  {'traction, 10 substeps per step':{w - 2}s}  {stepper / 1e3:12.0f}")
    print("\ntargets: >= 20 M substeps/s on one core; >= 200 k control steps/s")


if __name__ == "__main__":
    main()
