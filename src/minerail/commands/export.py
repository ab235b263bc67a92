"""``minerail export RUN --xlsx FILE``: the paper-style Excel workbook of a run."""

from __future__ import annotations

from minerail.commands._common import subparser

MAX_TRACE_SHEETS = 60


def register(sub) -> None:
    p = subparser(sub, "export", "write a run's records as a paper-style Excel workbook "
                  "(the paper logged to Excel through openpyxl)",
                  "  minerail export runs/reproduce --xlsx runs/reproduce/paper.xlsx")
    p.add_argument("run", help="a 'minerail reproduce' run folder")
    p.add_argument("--xlsx", required=True, help="output workbook (.xlsx)")
    p.set_defaults(func=run)


def run(args) -> int:
    import io
    from pathlib import Path

    from minerail.analysis.report import load_records
    from minerail.commands._common import check_out_file
    from minerail.errors import ConfigError
    from minerail.experiments.manifest import atomic_write_bytes

    out = check_out_file(args.xlsx, "--xlsx", (".xlsx",))
    try:
        import openpyxl  # noqa: F401
    except ImportError:
        raise ConfigError("export needs openpyxl: pip install 'minerail[excel]'.") from None
    import pandas as pd

    metrics, traces, manifest = load_records(Path(args.run), all_traces=True)
    buf = io.BytesIO()
    with pd.ExcelWriter(buf, engine="openpyxl") as xl:
        metrics.to_excel(xl, sheet_name="episodes", index=False)
        n = 0
        if len(traces):
            for (sched, seed, ep), t in traces.groupby(["schedule", "seed", "episode"]):
                if n >= MAX_TRACE_SHEETS:
                    break
                t.drop(columns=["schedule", "seed", "episode"]).to_excel(
                    xl, sheet_name=f"{sched[:6]}-s{seed}-e{ep}"[:31], index=False)
                n += 1
        pd.DataFrame(sorted((k, str(v)) for k, v in manifest.items() if k != "config"),
                     columns=["key", "value"]).to_excel(xl, sheet_name="manifest", index=False)
    atomic_write_bytes(out, buf.getvalue())
    print(f"wrote {out}: sheet 'episodes' ({len(metrics)} rows) and {n} trace sheets")
    return 0
