"""``minerail braking-distance``: the regulation's braking check by simulation."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from minerail.commands._common import add_config_options, add_quiet, subparser
from minerail.errors import ConfigError
from minerail.io import print_json

MAX_SPEED_MPS = 20.0
MAX_GRADE_PERMILLE = 100.0


def register(sub) -> None:
    p = subparser(
        sub, "braking-distance",
        "braking distance with the strongest permitted braking against the Coal Mine Safety "
        "Regulations' limit (40 m material, 20 m people)",
        "  minerail braking-distance --config haulage --speed 2.83 --grade -5 --load material "
        "--json\n"
        "  minerail braking-distance --speed 2.83 --grade 0 --load people --mu0 0.2\n"
        "  minerail braking-distance --config haulage --speed 2.83 --grade -5 --sweep-out "
        "runs/braking   (table.csv and figure.png over speeds, grades, cars and mu0)\n"
        "The electric brake and the hydraulic brake act together within the adhesion (wheel-"
        "slide protection) on a straight section of constant grade (negative: down grade);\n"
        "the consist is the config's [consist]. exit status: 0 done (complying or not), 2 bad "
        "input.")
    add_config_options(p)
    p.add_argument("--speed", type=float, required=True, metavar="MPS",
                   help="initial speed, m/s (> 0)")
    p.add_argument("--grade", type=float, default=0.0, metavar="PERMILLE",
                   help="grade in the direction of travel, per mille; negative is down grade "
                   "(default 0)")
    p.add_argument("--load", choices=sorted(["material", "people"]), default="material",
                   help="what the train carries: the regulation's limit is 40 m for material, "
                   "20 m for people (default material)")
    p.add_argument("--mu0", type=float, default=None,
                   help="wheel/rail friction (default: the config's adhesion.mu0)")
    p.add_argument("--cars", type=int, default=None,
                   help="number of mine cars (default: the config's consist.cars)")
    p.add_argument("--sweep-out", default=None, metavar="DIR",
                   help="also write the table over speeds 1, 2, 2.83 m/s, grades 0, -5, -10, "
                   "0/5/10 cars and mu0 0.2/0.4 (table.csv, figure.png) to DIR")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_quiet(p)
    p.set_defaults(func=_run)


def _prepare(args: argparse.Namespace):
    import dataclasses

    from minerail.config import resolve
    from minerail.physics.params import AdhesionParams
    from minerail.records import check_value

    overrides = list(args.overrides)
    if args.cars is not None:
        if not 0 <= args.cars <= 60:
            raise ConfigError(f"--cars = {args.cars} is out of range; allowed [0, 60].")
        overrides.append(f"consist.cars={int(args.cars)}")
    cfg = resolve(args.config, overrides)
    if not math.isfinite(args.speed) or not 0.0 < args.speed <= MAX_SPEED_MPS:
        raise ConfigError(f"--speed = {args.speed!r} is out of range; allowed (0, "
                          f"{MAX_SPEED_MPS:g}] m/s.")
    if not math.isfinite(args.grade) or abs(args.grade) > MAX_GRADE_PERMILLE:
        raise ConfigError(f"--grade = {args.grade!r} is out of range; allowed "
                          f"[-{MAX_GRADE_PERMILLE:g}, {MAX_GRADE_PERMILLE:g}] per mille.")
    if args.mu0 is not None:
        meta = {f.name: f.metadata for f in dataclasses.fields(AdhesionParams)}["mu0"]
        check_value("--mu0", float(args.mu0), meta, float)
    out = None
    if args.sweep_out is not None:
        out = Path(args.sweep_out)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--sweep-out {str(out)!r} exists and is not a directory.")
    return cfg, out


def _run(args: argparse.Namespace) -> int:
    cfg, out = _prepare(args)
    from minerail.physics.braking import braking_distance, braking_sweep, sweep_figure

    res = braking_distance(cfg, args.speed, args.grade, args.mu0, args.load)
    if out is not None:
        from minerail.analysis.traces import save_figure
        from minerail.io import atomic_write

        out.mkdir(parents=True, exist_ok=True)
        table = braking_sweep(cfg)
        atomic_write(out / "table.csv",
                           table.to_csv(index=False, float_format="%.6g").encode())
        save_figure(sweep_figure(table), out / "figure.png")
        res["sweep_out"] = str(out)
    if args.json:
        print_json(res)
    elif not args.quiet:
        d = res["braking_distance_m"]
        verdict = "complies" if res["complies"] else "does NOT comply"
        what = (f"{d:.2f} m in {res['stop_time_s']:.2f} s" if d is not None
                else "does not stop")
        print(f"braking from {res['speed_mps']:g} m/s on {res['grade_permille']:g} per mille, "
              f"{res['cars']} cars ({res['train_mass_kg'] / 1000:.2f} t), mu0 {res['mu0']:g}: "
              f"{what}; limit {res['limit_m']:g} m ({res['load']}): {verdict}")
    return 0
