"""Print the tables of docs/mdp.md, "Ranking": the mean objective return of the scripted drivers
(minerail.control.scripted) over seeds 0 to 3, on every preset (its own obstacle family) and on
`paper` with every family, in both observation and action modes. The cells are the ones
tests/test_ranking.py checks; this prints them.

Usage::

    python docs/figures/ranking_tables.py > /tmp/ranking.md      # about 10 minutes, 2 cores

A bare number: every episode arrived; ``t``: every episode ended at the run time; ``f``: every
episode failed; ``m``: mixed ends.
"""

import sys

from minerail.config import load_config
from minerail.experiments.ranking import FAILURE_ENDS, SEEDS, ranking_cells, scripted_returns

COLUMNS = (("PI 0.01", "pi_m0.01"), ("PI 0.05", "pi_m0.05"), ("PI 0.15", "pi_m0.15"),
           ("PI 0.30", "pi_m0.30"), ("0.7 limits", "limits_0.7"), ("0.5 limits", "limits_0.5"),
           ("1 m short", "short_1m"), ("midway", "stop_midway"), ("idle", "idle"),
           ("overrun", "overrun"), ("no obstacle", "ignore_obstacle"),
           ("full", "full_throttle"), ("reverser", "reverser"), ("roll back", "roll_back"),
           ("PI +0.2", "pi_overspeed"))
CELLS = ranking_cells()


def mark(ends: list[str]) -> str:
    if all(e == "destination" for e in ends):
        return ""
    if all(e == "truncated" for e in ends):
        return " t"
    if all(e in FAILURE_ENDS for e in ends):
        return " f"
    return " m"


def main() -> None:
    names = tuple(n for _, n in COLUMNS)
    for mode in ("paper", "continuous"):
        print(f"`{mode}` observation and action:\n")
        print("| preset | family | " + " | ".join(h for h, _ in COLUMNS) + " |")
        print("|---|---|" + "---|" * len(COLUMNS))
        for preset, family in CELLS:
            res = scripted_returns(load_config(preset), names=names, seeds=SEEDS,
                                   scenario=family, observation=mode, action=mode, fast=True)
            cells = [f"{res[n]['mean_return']:.1f}{mark(res[n]['ends'])}" for n in names]
            print(f"| {preset} | {family or 'default'} | " + " | ".join(cells) + " |",
                  flush=True)
            print(f"{mode} {preset} {family or 'default'} done", file=sys.stderr)
        print()


if __name__ == "__main__":
    main()
