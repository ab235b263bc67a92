"""``minerail report RUN``: rebuild figures and reports from a run's saved records."""

from __future__ import annotations

from minerail.commands._common import subparser


def register(sub) -> None:
    p = subparser(sub, "report", "rebuild the figures, summary and HTML report of a reproduce "
                  "run from its saved records alone",
                  "  minerail report runs/reproduce")
    p.add_argument("run", help="a 'minerail reproduce' run folder")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from minerail.analysis.report import build_report
    from minerail.commands._common import check_out_dir

    check_out_dir(args.run, "RUN")
    summary = build_report(Path(args.run))
    for key in ("reward_ieg_vs_linear", "safety_ieg_vs_linear"):
        if key in summary:
            print(f"{summary[key]['metric']}: {summary[key]['verdict']}")
    print(f"wrote {args.run}/report.html, summary.md, summary.json, figures/")
    return 0
