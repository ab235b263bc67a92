"""``minerail fmu export`` and ``minerail fmu check``: FMUs in and out."""

from __future__ import annotations

from minerail.commands._common import add_config_options, add_quiet, help_and_usage_error, subparser
from minerail.io import print_json


def register(sub) -> None:
    p = subparser(sub, "fmu", "export the built-in locomotive as an FMU; check an FMU",
                  "  minerail fmu export loco.fmu\n"
                  "  minerail fmu export wet.fmu --config wet\n"
                  "  minerail fmu check loco.fmu\n"
                  "  minerail fmu check simpack_loco.fmu --config my_mine.toml --torque 100")
    fsub = p.add_subparsers(dest="fmu_command", metavar="ACTION")

    ex = fsub.add_parser("export", help="write the built-in model of a config as an FMI 2.0 "
                         "co-simulation FMU (pythonfmu)",
                         description="Write the built-in locomotive (vehicle, adhesion, "
                         "integrator and track of --config) as an FMI 2.0 co-simulation FMU. "
                         "Inputs torque_nm, brake_nm; parameters mu0, position0_m, "
                         "speed0_mps, physics_step_s; outputs time_s, position_m, speed_mps, "
                         "wheel speeds, creeps, forces, power, energy, spin, slide.")
    ex.add_argument("file", metavar="FILE.fmu", help="the FMU to write")
    ex.add_argument("--no-sources", action="store_true",
                    help="do not bundle the minerail sources (the host then needs minerail "
                    "installed)")
    add_config_options(ex)
    add_quiet(ex)
    ex.set_defaults(func=_export)

    ck = fsub.add_parser("check", help="validate an FMU against the [backend] mapping and "
                         "step it once",
                         description="Validate FILE.fmu against the [backend] table of "
                         "--config (variables, causality, units, FMI version, step sizes), "
                         "then run it in a worker process: initialise and step it once.")
    ck.add_argument("file", metavar="FILE.fmu", help="the FMU to check")
    ck.add_argument("--torque", type=float, default=0.0, metavar="NM",
                    help="torque per axle for the test step (default 0)")
    ck.add_argument("--steps", type=int, default=1, metavar="N",
                    help="control steps to run (default 1)")
    ck.add_argument("--json", action="store_true", help="print the result as JSON")
    add_config_options(ck)
    ck.set_defaults(func=_check)
    p.set_defaults(func=lambda args: help_and_usage_error(p))


def _export(args) -> int:
    from minerail.commands._common import check_out_file
    from minerail.config import resolve
    from minerail.cosim.export import export_fmu

    check_out_file(args.file, "FILE", (".fmu",))
    cfg = resolve(args.config, args.overrides)
    path = export_fmu(cfg, args.file, bundle_sources=not args.no_sources, quiet=args.quiet)
    print(f"wrote {path} (config {cfg.name}, FMI 2.0 co-simulation, "
          f"physics step {cfg.integrator.dt_physics_s:g} s)")
    return 0


def _check(args) -> int:
    from minerail.commands._common import check_count
    from minerail.config import resolve
    from minerail.cosim.fmu import FMUBackend
    from minerail.cosim.validate import plan_from_config
    from minerail.errors import ConfigError, SimulationError

    if args.steps < 1:
        raise ConfigError(f"--steps {args.steps} must be at least 1.")
    check_count("--steps", args.steps, 1, 10_000_000)
    cfg = resolve(args.config, [*args.overrides, 'backend.kind="fmu"',
                                    f"backend.fmu_path={_toml_string(args.file)}"])
    plan = plan_from_config(cfg)
    m = cfg.mdp
    result = {"fmu": plan.fmu_path, "fmi_version": plan.fmi_version,
              "model_name": plan.model_name, "communication_step_s": plan.communication_step_s,
              "doSteps_per_control_step": plan.n_comm, "control_step_s": plan.control_dt_s,
              "fmu_step_s": plan.fmu_step_s or None,
              "mapping": _mapping_rows(plan), "validation": "ok"}
    with FMUBackend(plan, cfg.backend) as backend:
        try:
            backend.reset(m.initial_position_m, m.initial_speed_mps, cfg.adhesion.mu0)
        except SimulationError:
            pass  # reported below from last_error
        steps = []
        ok = backend.ready
        for _ in range(args.steps if ok else 0):
            t, x, v, ok = backend.step(args.torque, 0.0)
            steps.append({"time_s": t, "position_m": x, "speed_mps": v, "ok": ok,
                          **backend.last_outputs})
            if not ok:
                break
        result.update(steps=steps, ok=bool(ok and steps), error=backend.last_error or None,
                      stats={k: v for k, v in backend.stats.items() if v})
    if args.json:
        print_json(result)
    else:
        _print_check(result)
    return 0 if result["ok"] else 1


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _mapping_rows(plan) -> list[dict]:
    rows = []

    def add(role, var):
        if var is not None:
            rows.append({"role": role, "variable": var.name, "value_reference": var.vr,
                         "type": var.type, "to_si_factor": var.factor})

    for var in plan.torque:
        add("torque input", var)
    for var in plan.brake:
        add("brake input", var)
    add("position output", plan.position)
    add("speed output", plan.speed)
    for label, var in plan.others.items():
        add(f"other output {label}", var)
    add("mu0 parameter", plan.mu0)
    add("position start", plan.position_start)
    add("speed start", plan.speed_start)
    add("fmu step parameter", plan.fmu_step)
    for var, value in plan.settings:
        rows.append({"role": f"set = {value!r}", "variable": var.name,
                     "value_reference": var.vr, "type": var.type, "to_si_factor": 1.0})
    return rows


def _print_check(r: dict) -> None:
    print(f"{r['fmu']}: FMI {r['fmi_version']} co-simulation, model {r['model_name']!r}")
    print(f"  communication step {r['communication_step_s']:g} s x {r['doSteps_per_control_step']}"
          f" = control step {r['control_step_s']:g} s"
          + (f"; FMU step {r['fmu_step_s']:g} s" if r["fmu_step_s"] else ""))
    print("  mapping (validated):")
    for row in r["mapping"]:
        conv = "" if row["to_si_factor"] == 1.0 else f"  (x{row['to_si_factor']:g} to SI)"
        print(f"    {row['role']:<24} {row['variable']:<28} vr {row['value_reference']:<6} "
              f"{row['type']}{conv}")
    for s in r["steps"]:
        print(f"  step: t = {s['time_s']:g} s, x = {s['position_m']:.6g} m, "
              f"v = {s['speed_mps']:.6g} m/s, ok = {s['ok']}")
    if r["error"]:
        print(f"  error: {r['error']}")
    print("OK" if r["ok"] else "FAILED")
