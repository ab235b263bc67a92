"""Throughput of the physics core, printed as a table (not part of the tests).

    python benchmarks/bench_physics.py            # about half a minute
    python benchmarks/bench_physics.py --quick    # fewer repetitions
    python benchmarks/bench_physics.py --ideal    # the ideal torque source (paper-ideal)
    python benchmarks/bench_physics.py --bundles  # only the parameter-bundle forms compared

Rows:
* physics substeps/s of the compiled core on one core, single vehicle (``dynamics.advance``,
  called from a compiled loop, 10 substeps of 1 ms per control step), for five workloads;
* the same for the batched kernel (``dynamics.advance_batch``: many independent vehicles of
  the same type on the same track, each with its own friction and commands, stepped together
  so that the common case is vectorised across vehicles);
* control steps/s through the Python stepper ``Locomotive.step`` (one Python call per 10 ms);
* with ``--bundles``: the forms the parameter bundles could take (float arrays, record arrays,
  namedtuples, record scalars, structrefs): per call of a kernel that reads 20 vehicle
  parameters, 5 adhesion coefficients and a track section by name and runs 10 dependent
  substeps, from a compiled driver; and per call from Python of a compiled function taking the
  same arguments and doing nothing (what typing and unboxing the arguments costs at the Python
  boundary). Why the core reads record arrays.

Times are the best of several repetitions of thread CPU time (robust against other processes
on a shared machine); targets (issue 16): >= 20 M substeps/s for one vehicle, >= 30 M batched.
"""

from __future__ import annotations

import argparse
import platform
import time

import numba as nb
import numpy as np

from minerail.config import load_config
from minerail.physics import dynamics as dyn
from minerail.physics.params import VEHICLE_FIELDS, polach_coefficients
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
        dyn.advance_batch((states, adh, ok), p, track, (torques[k], brakes[k]), n_sub, dt)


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


# --- the bundle forms (--bundles) --------------------------------------------------------
_N_VEH = len(VEHICLE_FIELDS)  # fields of the vehicle bundle
_ADH = ("mu0", "a", "b", "ka", "ks")
_SEC = ("start", "end", "radius", "sin", "cos")


def _accessor(name: str, fields, prefix: str):
    """A compiled getter ``f(bundle, i)`` of field ``i`` by name (``prefix`` picks the record)."""
    src = f"def {name}(p, i):\n    r = {prefix}\n" + "".join(
        f"    if i == {i}:\n        return r.{f}\n" for i, f in enumerate(fields)) \
        + f"    return r.{fields[0]}\n"
    ns: dict = {}
    exec(src, ns)  # noqa: S102 - generated from the field names above
    return nb.njit(inline="always")(ns[name])


def _bundle_kernel(get_v, get_a, get_s, nrt=False):
    """(kernel, compiled driver) of the stand-in substep loop over the given accessors."""
    jit = dict(fastmath={"nsz", "arcp", "afn"}, error_model="numpy")

    @nb.njit(inline="always", **jit)
    def body(state, p, a, t, tq):
        m, j, r, g = get_v(p, 0), get_v(p, 1), get_v(p, 2), get_v(p, 3)
        h, wb, da, db = get_v(p, 4), get_v(p, 5), get_v(p, 6), get_v(p, 7)
        c, ve, tmax, ca, cb = get_v(p, 9), get_v(p, 10), get_v(p, 12), get_v(p, 15), get_v(p, 16)
        pw, vm = get_v(p, 20), get_v(p, 21)
        mu0, aa, bb, ka, ks = get_a(a, 0), get_a(a, 1), get_a(a, 2), get_a(a, 3), get_a(a, 4)
        x, v, w = state[1], state[2], state[3]
        tq = min(tq, tmax, pw / max(abs(w), 1e-3)) * (1.0 if v < vm else 0.5)
        sec = 0
        while sec < 5 and x >= get_s(t, sec, 1):
            sec += 1
        sn, cs, rad = get_s(t, sec, 3), get_s(t, sec, 4), get_s(t, sec, 2)
        q = m * g * cs
        res = m * g * (da + 1e-3 * ca / max(rad - cb, 1.0))
        for _ in range(10):
            s = (w * r - v) / max(abs(v), abs(w * r), ve)
            mu = mu0 * ((1 - aa) / (1 + bb * abs(s)) + aa)
            e = c * s / (q * mu)
            f = q * mu * (ka * e / (1 + ka * ka * e * e) + ks * e / (1 + abs(ks * e)))
            v += 0.001 * (2 * f - res - m * g * sn - db * v * m * g) / m
            w += 0.001 * (tq - r * f) / j
            x += 0.001 * v + 1e-9 * h / wb
        state[1], state[2], state[3] = x, v, w
        return True

    @nb.njit(_nrt=nrt, **jit)
    def kernel(state, p, a, t, tq):
        return body(state, p, a, t, tq)

    @nb.njit(**jit)
    def drive(state, p, a, t, n):
        ok = True
        for k in range(n):
            ok = kernel(state, p, a, t, 10.0 + 1e-3 * (k % 7)) and ok
        return ok

    return kernel, drive


def bench_bundles(reps: int) -> list[tuple[str, float, float]]:
    """(form, ns per call from a compiled driver, ns per call from Python) of each form."""
    from collections import namedtuple

    from numba.core import types
    from numba.experimental import structref

    rng = np.random.default_rng(0)
    pv, av = rng.uniform(0.5, 1.5, _N_VEH), rng.uniform(0.2, 0.6, 5)
    vf = tuple(f"f{i}" for i in range(_N_VEH))
    tr = np.zeros((6, 8))
    tr[:, 0] = np.arange(6) * 50.0
    tr[:, 1], tr[:, 2], tr[:, 6], tr[:, 7] = tr[:, 0] + 50.0, 30.0, 0.01, 0.99995
    cols = (0, 1, 2, 6, 7)

    # one dtype object per bundle, as the package's VEHICLE_DTYPE etc.: numba's dispatcher
    # types a record array through a cache keyed on its dtype, and equal but distinct dtype
    # objects make that lookup slower (up to several us per argument)
    dtypes = {}

    def records(fields, values, n=1, align=True):
        key = (fields, align)
        if key not in dtypes:
            dtypes[key] = np.dtype([(f, np.float64) for f in fields], align=align)
        out = np.zeros(n, dtypes[key])
        for i, f in enumerate(fields):
            out[f] = values[:, i] if n > 1 else values[i]
        return out

    trec = records(_SEC, tr[:, cols], 6)
    tnt = namedtuple("TrackColumns", _SEC)(*(tr[:, c].copy() for c in cols))
    vnt = namedtuple("VehicleFloats", vf)(*pv)
    ant = namedtuple("AdhesionFloats", _ADH)(*av)

    @structref.register
    class _VT(types.StructRef):
        pass

    @structref.register
    class _AT(types.StructRef):
        pass

    class _V(structref.StructRefProxy):
        pass

    class _A(structref.StructRefProxy):
        pass

    structref.define_proxy(_V, _VT, list(vf))
    structref.define_proxy(_A, _AT, list(_ADH))

    @nb.njit(inline="always")
    def by_index(p, i):
        return p[i]

    @nb.njit(inline="always")
    def sec_2d(t, s, c):
        return t[s, (0, 1, 2, 6, 7)[c]]

    @nb.njit(inline="always")
    def sec_columns(t, s, c):
        if c == 1:
            return t.end[s]
        if c == 2:
            return t.radius[s]
        if c == 3:
            return t.sin[s]
        if c == 4:
            return t.cos[s]
        return t.start[s]

    @nb.njit(inline="always")
    def sec_records(t, s, c):
        row = t[s]
        if c == 1:
            return row.end
        if c == 2:
            return row.radius
        if c == 3:
            return row.sin
        if c == 4:
            return row.cos
        return row.start

    v_row, a_row = _accessor("v_row", vf, "p[0]"), _accessor("a_row", _ADH, "p[0]")
    v_rec, a_rec = _accessor("v_rec", vf, "p"), _accessor("a_rec", _ADH, "p")
    forms = [
        ("float arrays, 2-D track", (by_index, by_index, sec_2d, False), (pv, av, tr)),
        ("record arrays, 2-D track", (v_row, a_row, sec_2d, False),
         (records(vf, pv), records(_ADH, av), tr)),
        ("record arrays, record-array track (chosen)", (v_row, a_row, sec_records, False),
         (records(vf, pv), records(_ADH, av), trec)),
        ("record arrays unaligned, 2-D track", (v_row, a_row, sec_2d, False),
         (records(vf, pv, align=False), records(_ADH, av, align=False), tr)),
        ("namedtuples of floats, namedtuple of columns", (by_index, by_index, sec_columns, False),
         (vnt, ant, tnt)),
        ("namedtuples of floats, 2-D track", (by_index, by_index, sec_2d, False), (vnt, ant, tr)),
        ("record scalars, record-array track", (v_rec, a_rec, sec_records, False),
         (records(vf, pv)[0], records(_ADH, av)[0], trec)),
        ("structrefs (need reference counting), namedtuple of columns",
         (_accessor("v_sr", vf, "p"), _accessor("a_sr", _ADH, "p"), sec_columns, True),
         (_V(*pv), _A(*av), tnt)),
    ]
    rows = []
    n_compiled, n_python = 200_000, 50_000
    for name, (gv, ga, gs, nrt), (p, a, t) in forms:
        _kernel, drive = _bundle_kernel(gv, ga, gs, nrt)
        state = np.array([0.0, 0.0, 1.0, 5.18])

        @nb.njit
        def arguments_only(state, p, a, t, tq):  # one signature, as an entry point sees
            return True

        def python_calls(fn=arguments_only, state=state, p=p, a=a, t=t):
            for _ in range(n_python):
                fn(state, p, a, t, 10.0)

        compiled = _best(drive, (state, p, a, t, n_compiled), reps) / n_compiled
        rows.append((name, compiled * 1e9, _best(python_calls, (), reps) / n_python * 1e9))
    return rows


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
    ap.add_argument("--bundles", action="store_true",
                    help="only the table of the parameter-bundle forms")
    args = ap.parse_args()
    reps = 3 if args.quick else 7
    if args.bundles:
        print(f"parameter-bundle forms: {_cpu_name()}, numba {nb.__version__}; best of {reps}")
        print(f"{'form':62s} {'ns/call compiled':>17s} {'ns/call Python':>15s}")
        print(f"{'':62s} {'(the kernel)':>17s} {'(arguments)':>15s}")
        for name, compiled, python in bench_bundles(reps):
            print(f"{name:62s} {compiled:17.1f} {python:15.0f}")
        return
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
    print("\ntargets (issue 16, one core): >= 20 M substeps/s for one vehicle, >= 30 M "
          "batched")


if __name__ == "__main__":
    main()
