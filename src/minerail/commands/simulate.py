"""``minerail simulate``: open-loop runs of the physics core under a torque schedule."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from minerail.commands._common import add_config_options, add_quiet, subparser
from minerail.errors import ConfigError
from minerail.io import print_json

MAX_DURATION_S = 86400.0
MAX_TRACE_ROWS = 5_000_000
MAX_INITIAL_SPEED_MPS = 20.0


def register(sub) -> None:
    p = subparser(
        sub, "simulate", "open-loop run of the locomotive model under a torque schedule",
        "  minerail simulate --torque 200 --json\n"
        "  minerail simulate --track straight --torque 388 --mu0 0.2 --speed-hold --duration 20 "
        "--plot spin.png\n"
        "  minerail simulate --track straight --initial-speed 2.83 --torque -300 --json\n"
        "  minerail simulate --torque 0 --brake 300 --initial-speed 2 --out stop.parquet\n"
        "  minerail simulate --torque-csv profile.csv --out trace.csv   (columns time,torque"
        "[,brake])\n"
        "exit status: 0 done, 1 the simulation failed (non-finite state), 2 bad input.")
    add_config_options(p)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--torque", type=float, default=None, metavar="NM",
                     help="constant motor torque command per axle, N m (default 0); against "
                     "the reverser's direction it brakes electrically (realistic vehicle: "
                     "fading to 0 at standstill; vehicle.model = ideal: a reversible drive)")
    src.add_argument("--torque-csv", default=None, metavar="FILE",
                     help="torque against time: a CSV with header columns time (s) and torque "
                     "(N m per axle), optionally brake (N m); times non-decreasing, a repeated "
                     "time makes a step")
    p.add_argument("--torque-interp", choices=("linear", "step"), default="linear",
                   help="between CSV rows: linear interpolation (default) or hold the last "
                   "row's value; the first and last values hold outside the table")
    p.add_argument("--brake", type=float, default=0.0, metavar="NM",
                   help="constant hydraulic brake torque per axle, N m >= 0 (stops wheels, never "
                   "reverses them; default 0)")
    p.add_argument("--mu0", type=float, default=None,
                   help="wheel/rail friction coefficient (default: the config's adhesion.mu0)")
    p.add_argument("--track", default=None, metavar="PRESET|FILE",
                   help="track preset or TOML file with [[track.sections]] (default: the "
                   "config's track)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="simulated time, s (default 60)")
    p.add_argument("--initial-speed", type=float, default=0.0, metavar="MPS",
                   help="initial speed, m/s, wheels rolling without slip (default 0)")
    p.add_argument("--reverser", choices=("forward", "reverse"), default=None,
                   help="initial reverser position (default: along --initial-speed, forward "
                   "at rest); in reverse a negative torque drives backwards, up to "
                   "vehicle.reverse_speed_mps")
    p.add_argument("--initial-position", type=float, default=0.0, metavar="M",
                   help="initial position along the track, m (default 0)")
    p.add_argument("--dt-physics", type=float, default=None, metavar="S",
                   help="physics substep, s (default: the config's, 0.001)")
    p.add_argument("--dt-control", type=float, default=None, metavar="S",
                   help="control step at which torque and hold are sampled, s (default 0.01)")
    p.add_argument("--speed-hold", action="store_true",
                   help="cut a driving torque at the section's speed limit and re-apply it "
                   "below; cut a braking torque at standstill (the paper's torque study)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="write the trace (one row per recorded control step) as .csv or .parquet")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="record every N-th control step in --out and --plot (default 1)")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="speed, the applied motor torque (and the command where the envelope "
                   "cut it) and creep against time as a PNG")
    p.add_argument("--json", action="store_true", help="print the summary as JSON to stdout")
    add_quiet(p)
    p.set_defaults(func=_run)


def _finite(name: str, value: float, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    if not math.isfinite(value):
        raise ConfigError(f"{name} = {value!r} must be a finite number.")
    bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
    if bad_lo or (hi is not None and value > hi):
        left = "(" if lo_open else "["
        raise ConfigError(f"{name} = {value:g} is out of range; allowed {left}{lo:g}, {hi:g}].")
    return value


def read_torque_csv(path: str | Path, tmax: float, bmax: float):
    """(time, torque, brake or None) arrays of a torque CSV, validated line by line."""
    import csv

    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--torque-csv {str(path)!r} does not exist or is not a file.")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:  # a byte-order mark is fine
            lines_read = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--torque-csv {str(path)!r} cannot be read ({exc}).") from None
    rows = [(n, r) for n, r in enumerate(lines_read, start=1)
            if r and any(c.strip() for c in r)]
    if not rows:
        raise ConfigError(f"--torque-csv {str(path)!r} is empty; it needs a header 'time,torque' "
                          "and at least one row.")
    header = [c.strip().lower() for c in rows[0][1]]
    names = {"time": ("time", "time_s", "t"), "torque": ("torque", "torque_nm"),
             "brake": ("brake", "brake_nm")}
    col = {}
    for key, options in names.items():
        for i, h in enumerate(header):
            if h in options:
                col[key] = i
                break
    if "time" not in col or "torque" not in col:
        raise ConfigError(f"--torque-csv {str(path)!r}: the header must name the columns time "
                          f"and torque (optionally brake); found {','.join(header)!r}.")
    if len(rows) < 2:
        raise ConfigError(f"--torque-csv {str(path)!r} has a header but no data rows.")
    data: dict[str, list[float]] = {k: [] for k in col}
    lines = [n for n, _ in rows[1:]]
    for lineno, row in rows[1:]:
        for key, i in col.items():
            try:
                value = float(row[i])
            except (IndexError, ValueError):
                cell = row[i] if i < len(row) else ""
                raise ConfigError(f"--torque-csv {str(path)!r} line {lineno}: {key} {cell!r} is "
                                  "not a number.") from None
            if not math.isfinite(value):
                raise ConfigError(f"--torque-csv {str(path)!r} line {lineno}: {key} must be "
                                  "finite.")
            data[key].append(value)
    t = np.asarray(data["time"])
    tq = np.asarray(data["torque"])
    if (np.diff(t) < 0).any():
        i = lines[int(np.argmax(np.diff(t) < 0)) + 1]
        raise ConfigError(f"--torque-csv {str(path)!r} line {i}: times must not decrease.")
    if (t < 0).any():
        raise ConfigError(f"--torque-csv {str(path)!r}: times must be >= 0 s.")
    bad = np.abs(tq) > tmax
    if bad.any():
        i = int(np.argmax(bad))
        raise ConfigError(f"--torque-csv {str(path)!r} line {lines[i]}: torque {tq[i]:g} is out of "
                          f"range; allowed [{-tmax:g}, {tmax:g}] (vehicle.motor_torque_max_nm).")
    br = None
    if "brake" in data:
        br = np.asarray(data["brake"])
        bad = (br < 0) | (br > bmax)
        if bad.any():
            i = int(np.argmax(bad))
            raise ConfigError(f"--torque-csv {str(path)!r} line {lines[i]}: brake {br[i]:g} is out "
                              f"of range; allowed [0, {bmax:g}] (vehicle.hydraulic_brake_max_nm).")
    return t, tq, br


def schedule(times, values, t_steps, interp: str):
    """Values at the control-step start times ``t_steps``: linear or previous-row hold."""
    import numpy as np

    if interp == "linear":
        return np.interp(t_steps, times, values)
    idx = np.searchsorted(times, t_steps, side="right") - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def _prepare(args: argparse.Namespace) -> dict:
    """Everything validated and built before any simulation work (ConfigError otherwise)."""
    import dataclasses

    import numpy as np

    from minerail.analysis.traces import check_png_path, check_trace_path
    from minerail.config import resolve, track_from
    from minerail.physics.params import AdhesionParams, IntegratorParams
    from minerail.physics.stepper import trace_rows
    from minerail.records import build, check_value

    cfg = resolve(args.config, args.overrides)
    track = cfg.track
    if args.track is not None:
        try:
            track = track_from(args.track)
        except ConfigError as exc:
            text = str(exc)
            raise ConfigError(text if text.startswith("--track") else
                              f"--track {args.track!r}: {text}") from None
    veh = cfg.vehicle
    integ = {"dt_physics_s": cfg.integrator.dt_physics_s,
             "dt_control_s": cfg.integrator.dt_control_s}
    if args.dt_physics is not None:
        integ["dt_physics_s"] = args.dt_physics
    if args.dt_control is not None:
        integ["dt_control_s"] = args.dt_control
    for key, opt in (("dt_physics_s", "--dt-physics"), ("dt_control_s", "--dt-control")):
        if not math.isfinite(integ[key]):
            raise ConfigError(f"{opt} = {integ[key]!r} must be a finite number.")
    try:
        integrator = build(IntegratorParams, integ, "integrator")
    except ConfigError as exc:
        msg = str(exc).replace("integrator.dt_physics_s", "--dt-physics").replace(
            "integrator.dt_control_s", "--dt-control")
        raise ConfigError(msg) from None
    mu0 = cfg.adhesion.mu0 if args.mu0 is None else args.mu0
    if args.mu0 is not None:
        meta = {f.name: f.metadata for f in dataclasses.fields(AdhesionParams)}["mu0"]
        check_value("--mu0", float(args.mu0), meta, float)
    duration = _finite("--duration", args.duration, 0.0, MAX_DURATION_S, lo_open=True)
    v0 = _finite("--initial-speed", args.initial_speed, -MAX_INITIAL_SPEED_MPS,
                 MAX_INITIAL_SPEED_MPS)
    x0 = _finite("--initial-position", args.initial_position, -1e6, 1e6)
    tmax = veh.motor_torque_max_nm
    bmax = veh.hydraulic_brake_max_nm
    _finite("--brake", args.brake, 0.0, bmax)
    if args.every < 1:
        raise ConfigError(f"--every = {args.every} must be >= 1.")
    dtc = integrator.dt_control_s
    n_steps = int(math.ceil(duration / dtc - 1e-9))
    t_steps = np.arange(n_steps) * dtc
    if args.torque_csv is not None:
        times, values, brakes = read_torque_csv(args.torque_csv, tmax, bmax)
        torque = schedule(times, values, t_steps, args.torque_interp)
        brake = (schedule(times, brakes, t_steps, args.torque_interp) if brakes is not None
                 else np.full(n_steps, float(args.brake)))
        if brakes is not None and args.brake:
            raise ConfigError("--brake and a brake column in --torque-csv are exclusive; "
                              "use one of them.")
        source = str(args.torque_csv)
    else:
        tq = 0.0 if args.torque is None else args.torque
        _finite("--torque", tq, -tmax, tmax)  # the core would clip beyond the motor's maximum
        torque = np.full(n_steps, float(tq))
        brake = np.full(n_steps, float(args.brake))
        source = f"constant {tq:g} N m"
    from minerail.commands._common import check_out_file

    if args.out is not None:  # the shared rule first (links, name lengths), then the suffix
        check_out_file(args.out, "--out")
    if args.plot is not None:
        check_out_file(args.plot, "--plot")
    out = check_trace_path(args.out) if args.out is not None else None
    plot = check_png_path(args.plot) if args.plot is not None else None
    every = args.every if (out or plot) else max(n_steps, 1)
    if out or plot:
        rows = trace_rows(n_steps, every)
        if rows > MAX_TRACE_ROWS:
            need = math.ceil(n_steps / MAX_TRACE_ROWS)
            raise ConfigError(f"the trace would have {rows} rows (more than {MAX_TRACE_ROWS}); "
                              f"use --every {need} or more, or a shorter --duration.")
    reverser = getattr(args, "reverser", None)
    if reverser == "reverse" and v0 > 0.0:
        raise ConfigError(f"--reverser reverse with --initial-speed {v0:g} > 0: the reverser "
                          "points along the motion; start at rest or moving backwards.")
    if reverser == "forward" and v0 < 0.0:
        raise ConfigError(f"--reverser forward with --initial-speed {v0:g} < 0: the reverser "
                          "points along the motion; start at rest or moving forwards.")
    rev = None if reverser is None else (1 if reverser == "forward" else -1)
    return dict(cfg=cfg, track=track, integrator=integrator, mu0=float(mu0), duration=duration,
                v0=v0, x0=x0, torque=torque, brake=brake, source=source, out=out, plot=plot,
                every=every, n_steps=n_steps, reverser=rev)


def simulate(job: dict):
    """Run a prepared job; returns (trace frame, summary dict)."""
    from minerail.analysis.traces import trace_frame
    from minerail.physics.stepper import Locomotive

    cfg = job["cfg"]
    loco = Locomotive(vehicle=cfg.vehicle, track=job["track"], mu0=job["mu0"],
                      integrator=job["integrator"], adhesion=cfg.adhesion,
                      consist=getattr(cfg, "consist", None))
    loco.reset(job["x0"], job["v0"], reverser=job.get("reverser"))
    states, summ = loco.run(job["torque"], job["brake"], speed_hold=job["speed_hold"],
                            every=job["every"])
    final = states[-1]
    frame = trace_frame(states, cfg.vehicle.wheel_radius_m, loco.track_array)
    from minerail.physics import dynamics as dyn

    def opt(x: float):
        return None if math.isnan(x) else float(x)

    kinetic, residual = energy_balance(states[0], final, loco.mass_kg,
                                       cfg.vehicle.wheelset_inertia_kgm2)

    summary = {
        "final_time_s": float(final[dyn.S_T]),
        "final_position_m": float(final[dyn.S_X]),
        "final_speed_mps": float(final[dyn.S_V]),
        "max_speed_mps": summ["max_speed_mps"],
        "min_speed_mps": summ["min_speed_mps"],
        "stop_time_s": opt(summ["stop_time_s"]),
        "stop_position_m": opt(summ["stop_position_m"]),
        "limit_time_s": opt(summ["limit_time_s"]),
        "limit_position_m": opt(summ["limit_position_m"]),
        "spin": bool(summ["spin"]),
        "slide": bool(summ["slide"]),
        "reversed": bool(summ["reversed"]),
        "spin_time_s": float(final[dyn.S_SPIN_TIME]),
        "slide_time_s": float(final[dyn.S_SLIDE_TIME]),
        "peak_abs_creep": summ["peak_abs_creep"],
        "max_wheel_speed_mps": summ["max_wheel_speed_mps"],
        "wheel_overspeed_s": summ["wheel_overspeed_s"],
        "traction_energy_j": float(final[dyn.S_E_TRAC]),
        "regen_energy_j": float(final[dyn.S_E_REGEN]),
        "creep_loss_j": float(final[dyn.S_E_CREEP]),
        "resistance_loss_j": float(final[dyn.S_E_RES]),
        "brake_loss_j": float(final[dyn.S_E_BRAKE]),
        "potential_energy_j": float(final[dyn.S_E_POT]),
        "kinetic_energy_j": kinetic,
        "energy_balance_residual_j": residual,
        "steps": int(summ["steps"]),
        "ok": bool(summ["ok"]),
        "mu0": job["mu0"],
        "track": job["track"].name,
        "track_length_m": job["track"].length_m,
        "config": cfg.name,
        "torque": job["source"],
        "speed_hold": job["speed_hold"],
        "dt_physics_s": job["integrator"].dt_physics_s,
        "dt_control_s": job["integrator"].dt_control_s,
    }
    return frame, summary


def energy_balance(first, last, mass_kg: float, inertia_kgm2: float) -> tuple[float, float]:
    """(kinetic + rotational energy gained, energy drawn - regenerated - everything it went
    into) between two states: the residual of the balance, ~0 when it closes."""
    from minerail.physics import dynamics as dyn

    ke = (0.5 * mass_kg * (last[dyn.S_V] ** 2 - first[dyn.S_V] ** 2)
          + 0.5 * inertia_kgm2 * (last[dyn.S_W1] ** 2 + last[dyn.S_W2] ** 2
                                  - first[dyn.S_W1] ** 2 - first[dyn.S_W2] ** 2))
    work = (last[dyn.S_E_TRAC] - first[dyn.S_E_TRAC]) - (last[dyn.S_E_REGEN]
                                                         - first[dyn.S_E_REGEN])
    into = ke + sum(last[i] - first[i] for i in (dyn.S_E_POT, dyn.S_E_CREEP, dyn.S_E_RES,
                                                 dyn.S_E_BRAKE))
    return float(ke), float(work - into)


def _run(args: argparse.Namespace) -> int:
    import sys

    job = _prepare(args)
    job["speed_hold"] = bool(args.speed_hold)
    frame, summary = simulate(job)
    if job["out"] is not None:
        from minerail.analysis.traces import write_trace

        write_trace(frame, job["out"])
        summary["out"] = str(job["out"])
    if job["plot"] is not None:
        from minerail.analysis.traces import save_figure, trace_figure

        title = (f"{job['source']}, mu0 {job['mu0']:g}, track {job['track'].name}"
                 + (", speed hold" if job["speed_hold"] else ""))
        save_figure(trace_figure(frame, title), job["plot"])
        summary["plot"] = str(job["plot"])
    if args.json:
        print_json(summary)
    elif not args.quiet:
        _print_human(summary)
    if not summary["ok"]:
        sys.stderr.write("minerail: error: the simulation produced a non-finite state at step "
                         f"{summary['steps']}; see the trace.\n")
        return 1
    return 0


def _print_human(s: dict) -> None:
    def f(x, unit, fmt=".3f"):
        return "-" if x is None else f"{x:{fmt}} {unit}"

    print(f"{s['torque']} on track {s['track']} ({s['track_length_m']:g} m), mu0 {s['mu0']:g}"
          + (", speed hold" if s["speed_hold"] else ""))
    print(f"  final: t {s['final_time_s']:.2f} s, x {s['final_position_m']:.3f} m, "
          f"v {s['final_speed_mps']:.4f} m/s")
    print(f"  speed: max {s['max_speed_mps']:.4f} m/s, min {s['min_speed_mps']:.4f} m/s; "
          f"limit reached at {f(s['limit_time_s'], 's')}")
    print(f"  first stop: {f(s['stop_time_s'], 's')} at {f(s['stop_position_m'], 'm')}; "
          f"reversed: {s['reversed']}")
    print(f"  spin: {s['spin']} ({s['spin_time_s']:.2f} s), slide: {s['slide']} "
          f"({s['slide_time_s']:.2f} s), peak |creep| {100 * s['peak_abs_creep']:.2f} %")
    print(f"  traction energy {s['traction_energy_j'] / 1e3:.2f} kJ, regenerated "
          f"{s['regen_energy_j'] / 1e3:.2f} kJ")
    for key in ("out", "plot"):
        if key in s:
            print(f"  wrote {s[key]}")
