"""``minerail torque-study``: the paper's torque study (section II.D) with its claims decided."""

from __future__ import annotations

import argparse

from minerail.commands._common import add_quiet, subparser
from minerail.errors import ConfigError


def register(sub) -> None:
    p = subparser(
        sub, "torque-study",
        "the paper's torque study: +-18.5 to 388 N m, straight and curve, mu0 0.2 and 0.4",
        "  minerail torque-study --out runs/torque\n"
        "  minerail torque-study --out runs/torque-h03 --set vehicle.cg_height_m=0.3\n"
        "writes table.csv, traces.parquet, claims.json (each of the paper's eight claims: holds /\n"
        "does not hold, with the evidence, under the default vehicle and under paper-ideal),\n"
        "table_paper_ideal.csv, sensitivity.csv (the verdicts with each spin-critical option\n"
        "changed), summary.md and the figures (fig4_friction.png, fig5_speed_time_mu0.4.png,\n"
        "fig5_speed_time_mu0.2.png, adhesion.png) to DIR.")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a vehicle, adhesion or integrator value of both track presets, "
                   "e.g. --set vehicle.wheelset_inertia_kgm2=3 (repeatable)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-sensitivity", action="store_true",
                   help="skip the sensitivity runs (12 more studies of 40 runs)")
    add_quiet(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from minerail.commands._common import check_out_dir

    out = check_out_dir(args.out)
    for text in args.overrides:
        key = text.split("=", 1)[0].strip()
        if key.split(".")[0] not in ("vehicle", "adhesion", "integrator"):
            raise ConfigError(f"--set {key}: the torque study takes vehicle.*, adhesion.* and "
                              "integrator.* overrides only (tracks, torques and mu0 are the "
                              "paper's).")
    from minerail.config import resolve
    from minerail.experiments import torque_study as ts

    for track in ts.TRACKS:  # validate the overrides on every track before any work
        resolve(track, args.overrides)
    runs = ts.run_models(tuple(args.overrides))
    table, traces, info = runs["default"]
    claims = ts.decide_claims(table)
    i_table = runs["paper-ideal"][0]
    i_claims = ts.decide_claims(i_table, ideal=True)
    sens = None
    if not args.no_sensitivity:
        sens = ts.sensitivity({"default": claims, "paper-ideal": i_claims},
                              tuple(args.overrides))
    res = ts.write_study(out, table, traces, claims, info, figures=not args.no_figures,
                         ideal=(i_table, i_claims), sens=sens)
    if not args.quiet:
        print(f"torque study: {info['runs']} runs in {info['simulate_s']:.2f} s, figures in "
              f"{res['info']['figures_s']:.2f} s -> {out}/")
        for c, ci in zip(claims, i_claims, strict=True):
            print(f"  claim {c['id']}: {c['verdict']:13s} (paper-ideal: {ci['verdict']:13s}) "
                  f"{c['claim']}")
        rec = res["recommended"]
        print(f"  recommended torque range (both tracks, mu0 0.2 and 0.4): "
              f"-{rec['brake_max_nm']:g} to {rec['drive_max_nm']:g} N m; at mu0 0.4: "
              f"-{rec['per_mu0']['0.4']['brake_max_nm']:g} to "
              f"{rec['per_mu0']['0.4']['drive_max_nm']:g} N m")
    return 0
