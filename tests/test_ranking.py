"""The ranking guarantee (issue 11 item 4, docs/mdp.md "Ranking"): over seeded scenarios, the
mean return orders scripted controllers (:mod:`minerail.control.scripted`) driven through the
environment as a mine would: the PI baseline above a timid controller (half the limits) above
standing still; stopping midway between the PI baseline and standing still; full throttle and
a controller that reverses or rolls back below standing still. On every preset and obstacle
family, in both observation modes; the paper's literal reading ranks them the other way, which
is why it is not the default."""

from functools import cache

import pytest

from minerail.config import load_config, preset_names
from minerail.experiments.ranking import scripted_returns

SEEDS = (0, 1)
PRESETS = [p for p in preset_names() if p != "paper-literal"]
FAMILIES = ("none", "sudden", "leading", "standing", "mixed")


@cache
def _family_returns(family):
    # the same episodes (paper, SEEDS, every scripted controller) feed the family ranking and
    # the PI arrival check: run once per module, read by both (they only read it)
    return scripted_returns(load_config("paper"), seeds=SEEDS, scenario=family)


def _assert_ranked(r, where):
    ret = {k: v["mean_return"] for k, v in r.items()}
    table = ", ".join(f"{k} {v:.1f}" for k, v in ret.items())
    collides = {k for k in ("pi", "timid", "stop_midway") if "collision" in r[k]["ends"]}
    # a controller that hits the obstacle ranks below standing still (the haulage preset's
    # 8 t of unbraked cars cannot stop from the PI's speed within the sudden obstacle's 5 m)
    for k in collides:
        assert ret[k] < ret["idle"], f"{where}: {k} collides; {table}"
    safe = [k for k in ("pi", "timid") if k not in collides]
    assert [ret[k] for k in safe] == sorted((ret[k] for k in safe), reverse=True), \
        f"{where}: {table}"
    for k in safe:
        assert ret[k] > ret["idle"], f"{where}: {table}"
    if "stop_midway" not in collides:
        assert ret["stop_midway"] > ret["idle"], f"{where}: {table}"
        if "pi" not in collides:
            assert ret["pi"] > ret["stop_midway"], f"{where}: {table}"
    assert ret["idle"] > ret["full_throttle"], f"{where}: {table}"
    assert ret["idle"] > ret["reverser"], f"{where}: {table}"
    # the reverser really reverses or rolls back, full throttle really fails
    assert set(r["reverser"]["ends"]) <= {"reverse", "rollback", "collision"}, \
        f"{where}: {r['reverser']}"
    assert set(r["full_throttle"]["ends"]) <= {"collision", "overrun"}, \
        f"{where}: {r['full_throttle']}"
    assert all(e != "destination" for e in r["idle"]["ends"])
    return collides


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_ranks_controllers_as_a_mine_would(preset):
    cfg = load_config(preset)
    collides = _assert_ranked(scripted_returns(cfg, seeds=SEEDS), preset)
    assert not collides or preset == "haulage", f"{preset}: {collides} collide"


@pytest.mark.parametrize("family", FAMILIES)
def test_every_obstacle_family_ranks_controllers_as_a_mine_would(family):
    _assert_ranked(_family_returns(family), f"paper/{family}")


@pytest.mark.parametrize("family", FAMILIES)
def test_the_continuous_modes_rank_the_same(family):
    cfg = load_config("paper")
    r = scripted_returns(cfg, seeds=SEEDS, scenario=family, observation="continuous",
                         action="continuous")
    _assert_ranked(r, f"paper/{family} continuous")


def test_pi_arrives_where_the_scripted_failures_do_not():
    r = _family_returns("sudden")
    assert r["pi"]["ends"] == ["destination"] * len(SEEDS)


def test_the_literal_reading_ranks_backwards():
    # why the paper's literal reading is not the default: standing still beats the PI baseline
    r = scripted_returns(load_config("paper-literal"), seeds=SEEDS,
                         names=("pi", "idle", "reverser"))
    assert r["idle"]["mean_return"] > r["pi"]["mean_return"]
    assert r["reverser"]["mean_return"] > r["pi"]["mean_return"]
