"""The ranking guarantee (docs/mdp.md, "Ranking"): over seeded scenarios, the objective return
(the default reading) orders the scripted drivers of :mod:`minerail.control.scripted` as a mine
would, on every preset and obstacle family, in both observation and action modes, over four
seeds:

- among the PI drivers that do not collide, the return falls strictly as the margin under the
  limits grows;
- every arrival scores above every non-arrival, every safe non-arrival above every failure
  (collision, overrun, rollback, reverse);
- the PI that runs 5 s at 0.2 m/s over a limit scores below the same PI without it;
- no cliff: PI drivers 0.01 m/s apart in margin differ by less than 5 % of the spread between
  the best arrival and idle.

Classes are taken from each episode's end, not from the driver's name: where physics makes an
outcome unavoidable, the test says so and orders what remains. On ``haulage`` the 8 t train's
unbraked cars cannot stop within the sudden obstacle's 5 m from the PI's speeds, so the faster
PI drivers collide there (failures, ranked below every safe episode), and at half the limits
the route takes longer than the run time on most presets (a safe non-arrival).

The episodes run in one compiled loop per episode on the environment's own task
(``scripted_returns(..., fast=True)``), which gives the returns of ``env.step`` exactly (the
first test).
"""

from functools import cache

import pytest

from minerail.config import load_config
from minerail.control.scripted import MARGINS, SCRIPTED
from minerail.experiments.ranking import FAILURE_ENDS, SEEDS, ranking_cells, scripted_returns

NEIGHBOURS = ((0.01, 0.02), (0.05, 0.06), (0.10, 0.11), (0.14, 0.15), (0.15, 0.16),
              (0.29, 0.30))
ALL_MARGINS = sorted({*MARGINS, *(m for pair in NEIGHBOURS for m in pair)})
DRIVERS = tuple(dict.fromkeys((*SCRIPTED, *(f"pi_m{m:.2f}" for m in ALL_MARGINS))))
CELLS = ranking_cells()
MODES = ("paper", "continuous")


@cache
def _cell(preset, family, mode):
    return scripted_returns(load_config(preset), names=DRIVERS, seeds=SEEDS, scenario=family,
                            observation=mode, action=mode, fast=True)


def _pi(m):
    return f"pi_m{m:.2f}"


def test_the_compiled_bench_gives_the_returns_of_env_step():
    cfg = load_config("paper")
    names = ("pi_m0.05", "short_1m", "ignore_obstacle", "reverser", "pi_overspeed",
             "full_throttle")
    for mode in MODES:
        slow = scripted_returns(cfg, names=names, seeds=(0, 1), scenario="sudden",
                                observation=mode, action=mode)
        fast = scripted_returns(cfg, names=names, seeds=(0, 1), scenario="sudden",
                                observation=mode, action=mode, fast=True)
        for k in names:
            assert fast[k]["ends"] == slow[k]["ends"], (mode, k)
            assert fast[k]["returns"] == pytest.approx(slow[k]["returns"], abs=1e-9), (mode, k)
            assert fast[k]["cost"] == pytest.approx(slow[k]["cost"], abs=1e-12), (mode, k)


@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(("preset", "family"), CELLS)
def test_the_objective_ranks_drivers_as_a_mine_would(preset, family, mode):
    r = _cell(preset, family, mode)
    where = f"{preset}/{family or 'default'}/{mode}"
    episodes = [(k, s, r[k]["returns"][i], r[k]["ends"][i])
                for k in DRIVERS for i, s in enumerate(SEEDS)]
    arrivals = [e for e in episodes if e[3] == "destination"]
    failures = [e for e in episodes if e[3] in FAILURE_ENDS]
    safe_non = [e for e in episodes if e[3] not in FAILURE_ENDS and e[3] != "destination"]
    assert failures and safe_non, where
    # paper-45s: the 45 s run is too short to reach the destination at all (T_min is about
    # 70 s), so no driver arrives or overruns there
    assert arrivals or preset == "paper-45s", where

    # every arrival above every non-arrival, every safe non-arrival above every failure
    if arrivals:
        worst_arrival = min(arrivals, key=lambda e: e[2])
        best_non = max(safe_non, key=lambda e: e[2])
        assert worst_arrival[2] > best_non[2], f"{where}: {worst_arrival} <= {best_non}"
    worst_safe = min(safe_non, key=lambda e: e[2])
    best_failure = max(failures, key=lambda e: e[2])
    assert worst_safe[2] > best_failure[2], f"{where}: {worst_safe} <= {best_failure}"

    # the drivers that must fail do, and idle never arrives
    assert set(r["idle"]["ends"]) == {"truncated"}, where
    assert set(r["roll_back"]["ends"]) == {"rollback"}, where
    assert set(r["reverser"]["ends"]) <= {"reverse", "rollback", "collision"}, where
    assert set(r["full_throttle"]["ends"]) <= {"collision", "overrun"}, where
    # the overrun driver fails, or behind a slow leading vehicle runs out of time first
    assert set(r["overrun"]["ends"]) <= {"overrun", "collision", "truncated"}, where
    assert set(r["overrun"]["ends"]) & {"overrun", "collision"} or not arrivals, where

    mean = {k: v["mean_return"] for k, v in r.items()}
    best = max(e[2] for e in (arrivals or safe_non))  # paper-45s: no driver can arrive
    spread = best - mean["idle"]

    # the margin sweep, per seed (the same scenario), where collision-free: the return falls
    # strictly as the margin grows wherever the larger margin arrives later (or, at the time
    # limit, gets less far); where the margin does not change the trip (a leading vehicle
    # sets the pace), more time over the limit scores less and equal driving scores equal
    # (within 0.001 % of the spread)
    for i, s in enumerate(SEEDS):
        safe = [m for m in ALL_MARGINS if r[_pi(m)]["ends"][i] not in FAILURE_ENDS]
        for a, b in zip(safe, safe[1:], strict=False):
            ra, rb = r[_pi(a)], r[_pi(b)]
            ya, yb = ra["returns"][i], rb["returns"][i]
            text = f"{where} seed {s}: margin {a} {ya:.4f}, {b} {yb:.4f}"
            later = rb["time_s"][i] > ra["time_s"][i] + 1e-6 or (
                ra["ends"][i] == rb["ends"][i] == "truncated"
                and rb["position_m"][i] < ra["position_m"][i] - 1e-6)
            if later or ra["ends"][i] != rb["ends"][i]:
                assert ya > yb, text
            else:
                oa, ob = ra["time_over_s"][i], rb["time_over_s"][i]
                if oa != ob:
                    assert (ya < yb) == (oa > ob), f"{text}; over {oa:.2f} s, {ob:.2f} s"
                else:
                    assert abs(ya - yb) < 1e-5 * spread, text

    # no cliff between neighbours 0.01 m/s apart (mean returns over the seeds)
    for a, b in NEIGHBOURS:
        if all(e not in FAILURE_ENDS for m in (a, b) for e in r[_pi(m)]["ends"]):
            assert abs(mean[_pi(a)] - mean[_pi(b)]) < 0.05 * spread, \
                f"{where}: {a} {mean[_pi(a)]:.2f}, {b} {mean[_pi(b)]:.2f}, spread {spread:.2f}"

    # the overspeeding PI below the same PI, wherever it overspeeds and neither collides
    over, base = r["pi_overspeed"], r[_pi(0.05)]
    for i, s in enumerate(SEEDS):
        if over["time_over_s"][i] > 0.0 and FAILURE_ENDS.isdisjoint(
                (over["ends"][i], base["ends"][i])):
            assert over["returns"][i] < base["returns"][i], f"{where} seed {s}"


def test_the_overspeeding_pi_does_overspeed_and_the_pi_arrives():
    r = _cell("paper", None, "paper")
    assert all(t >= 2.0 for t in r["pi_overspeed"]["time_over_s"])
    assert r["pi_m0.05"]["ends"] == ["destination"] * len(SEEDS)
    assert r["pi_m0.05"]["time_over_s"] == [0.0] * len(SEEDS)


def test_haulage_collisions_are_the_physics_not_the_reward():
    # the 8 t train's unbraked cars cannot stop within the sudden obstacle's 5 m from any of
    # the PI's speeds (every margin collides on every seed); at 0.7 of the limits it can, and
    # that driver arrives and ranks above every one of them
    r = _cell("haulage", None, "paper")
    for m in ALL_MARGINS:
        assert r[_pi(m)]["ends"] == ["collision"] * len(SEEDS), m
    assert r["limits_0.7"]["ends"] == ["destination"] * len(SEEDS)
    assert r["limits_0.7"]["mean_return"] > max(r[_pi(m)]["mean_return"] for m in ALL_MARGINS)


def test_the_literal_reading_ranks_backwards():
    # why the paper's literal reading is not the default: standing still beats the PI baseline
    r = scripted_returns(load_config("paper-literal"), seeds=(0, 1),
                         names=("pi_m0.05", "idle", "reverser"), fast=True)
    assert r["idle"]["mean_return"] > r["pi_m0.05"]["mean_return"]
    assert r["reverser"]["mean_return"] > r["pi_m0.05"]["mean_return"]
