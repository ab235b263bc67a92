"""``minerail compare RUN_A RUN_B``: differences of two runs with confidence intervals."""

from __future__ import annotations

from minerail.commands._common import subparser
from minerail.io import print_json


def register(sub) -> None:
    p = subparser(sub, "compare", "compare two reproduce runs: per schedule, the final-window "
                  "reward, safety index and arrival of B against A with bootstrap CIs "
                  "(paired by seed when both runs have the same seeds); refuses runs of "
                  "different episode counts (their windows differ) unless "
                  "--allow-different-episodes, and says which config keys differ",
                  "  minerail compare runs/dry runs/wet\n"
                  "  minerail compare runs/a runs/b --json")
    p.add_argument("run_a")
    p.add_argument("run_b")
    p.add_argument("--allow-different-episodes", action="store_true",
                   help="compare runs of different lengths anyway (each on its own windows)")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.set_defaults(func=run)


def differences(ma, mb, man_a: dict, man_b: dict, allow_episodes: bool) -> list[str]:
    """What differs between the two runs besides what is being compared: raises on a
    different episode count (unless allowed), returns the warnings to print."""
    from minerail.analysis.report import paper_windows
    from minerail.errors import ConfigError

    notes = []
    ea, eb = int(ma["episode"].max()), int(mb["episode"].max())
    if ea != eb:
        wa, wb = paper_windows(ea), paper_windows(eb)
        msg = (f"RUN_A has {ea} episodes (windows {wa[0][0]}-{wa[0][1]}, {wa[1][0]}-{wa[1][1]}), "
               f"RUN_B {eb} (windows {wb[0][0]}-{wb[0][1]}, {wb[1][0]}-{wb[1][1]}): their final "
               "windows measure different stages of learning")
        if not allow_episodes:
            raise ConfigError(msg + "; pass --allow-different-episodes to compare them anyway.")
        notes.append("WARNING: " + msg + ".")
    sa, sb = sorted(set(ma["seed"])), sorted(set(mb["seed"]))
    if sa != sb:
        notes.append(f"WARNING: the runs have different seeds (A: {len(sa)} {sa[:10]}, B: "
                     f"{len(sb)} {sb[:10]}): the comparison is unpaired (independent "
                     "bootstrap, label permutation test), and weaker.")
    from minerail.config import flat_keys

    ca, cb = flat_keys(man_a.get("config", {})), flat_keys(man_b.get("config", {}))
    changed = sorted(k for k in set(ca) | set(cb) if k != "config_hash" and
                     repr(ca.get(k)) != repr(cb.get(k)))
    if changed:
        shown = ", ".join(f"{k}: {ca.get(k)!r} -> {cb.get(k)!r}" for k in changed[:12])
        more = f" and {len(changed) - 12} more" if len(changed) > 12 else ""
        notes.append(f"NOTE: the configs differ in {len(changed)} keys: {shown}{more}; every "
                     "difference below is the effect of all of them together.")
    return notes


def compare_runs(run_a, run_b, allow_episodes: bool = False) -> tuple[list[dict], list[str]]:
    from pathlib import Path

    from minerail.analysis import figures as figs
    from minerail.analysis.report import (
        MET_COL,
        REWARD_COL,
        SAFETY_COL,
        load_records,
        paper_windows,
        per_seed,
    )
    from minerail.analysis.stats import compare, compare_paired, decide

    ma, _, man_a = load_records(Path(run_a))
    mb, _, man_b = load_records(Path(run_b))
    notes = differences(ma, mb, man_a, man_b, allow_episodes)
    paired = sorted(set(ma["seed"])) == sorted(set(mb["seed"]))
    wa = paper_windows(int(ma["episode"].max()))  # each run's own final windows
    wb = paper_windows(int(mb["episode"].max()))
    rows = []
    for sched in sorted(set(ma["schedule"]) & set(mb["schedule"])):
        a = ma[ma["schedule"] == sched]
        b = mb[mb["schedule"] == sched]
        for col, k, only_met in ((REWARD_COL, 0, False), (SAFETY_COL, 1, True),
                                 ("destination_reached", 0, False)):
            if col not in a or col not in b:
                continue
            aa = a[a[MET_COL].astype(bool)] if only_met and MET_COL in a else a
            bb = b[b[MET_COL].astype(bool)] if only_met and MET_COL in b else b
            va = figs.window_mean(aa.astype({col: float}), col, wa[k])
            vb = figs.window_mean(bb.astype({col: float}), col, wb[k])
            name = f"{sched} {col} ({wa[k][0]}-{wa[k][1]} vs {wb[k][0]}-{wb[k][1]})" \
                if wa != wb else f"{sched} {col} ({wa[k][0]}-{wa[k][1]})"
            if paired:
                c = compare_paired(name, *per_seed(vb, sched, col),
                                   *per_seed(va, sched, col)).as_dict()
            else:
                c = compare(name, vb[col].to_numpy(), va[col].to_numpy()).as_dict()
                lo, hi, p = c["ci_low"], c["ci_high"], c["p_value"]
                p_, lo_, hi_ = (float("nan") if x is None else x for x in (p, lo, hi))
                c["decision"] = decide(p_, lo_, hi_, 0.0)
            rows.append(c)
    return rows, notes


def run(args) -> int:
    rows, notes = compare_runs(args.run_a, args.run_b, args.allow_different_episodes)
    if args.json:
        print_json({"notes": notes, "rows": rows})
        return 0
    for note in notes:
        print(note)
    print(f"B = {args.run_b} against A = {args.run_a} (per-seed window means)")
    print(f"{'metric':44s} {'mean A':>10s} {'mean B':>10s} {'B vs A':>9s} {'95 % CI':>20s} "
          f"{'p':>7s}  decision")
    for c in rows:
        rel = c["relative_difference"]
        lo, hi, p = c["ci_low"], c["ci_high"], c["p_value"]
        ci = "n/a" if lo is None else f"[{lo:+.1%}, {hi:+.1%}]"
        print(f"{c['metric']:44s} {_g(c['mean_b'])} {_g(c['mean_a'])} "
              f"{'n/a' if rel is None else f'{rel:+.1%}':>9s} {ci:>20s} "
              f"{'n/a' if p is None else f'{p:.3g}':>7s}  {c['decision']}")
    return 0


def _g(x) -> str:
    return f"{'n/a':>10s}" if x is None else f"{x:10.4g}"
