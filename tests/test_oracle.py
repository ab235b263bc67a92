"""The oracle table (issue 11 item 7): a cross-entropy search over one torque per state,
scored by the compiled matrix loop, written as a Q-table the matrix runs as ``q_oracle``."""

import numpy as np
import pytest

from minerail.agents.qtable import load_qtable
from minerail.config import load_config
from minerail.control import states as st
from minerail.errors import ConfigError
from minerail.experiments.cells import run_cell
from minerail.experiments.oracle import (
    TableScorer,
    mode_table,
    one_hot_table,
    save_oracle,
    search_oracle,
    table_torques,
)

CFG = load_config("paper-45s")


def test_one_hot_tables_round_trip_on_the_grid():
    grid = CFG.mdp.action_grid()
    torques = np.linspace(-300.0, 300.0, st.N_STATES).round()
    q = one_hot_table(torques, grid)
    assert q.shape == (st.N_STATES, grid.shape[0]) and (q.sum(axis=1) == 1.0).all()
    assert np.array_equal(table_torques(q, grid), torques)


def test_the_search_finds_a_table_better_than_its_start_and_standing_still(tmp_path):
    res = search_oracle(CFG, mu0=0.4, family="none", scenarios=1, iterations=2,
                        population=6, elite=2, seed=0)
    grid = CFG.mdp.action_grid()
    scorer = TableScorer(CFG, 0.4, "none", 1, 0)
    idle = scorer.score(one_hot_table(np.zeros(st.N_STATES), grid))
    start = scorer.score(one_hot_table(mode_table(CFG), grid))
    assert res["score"] >= max(idle, start)
    assert res["score"] == pytest.approx(scorer.score(res["q"]))  # same scenarios, same score
    path = save_oracle(tmp_path / "oracle.npz", res, CFG)
    q, meta = load_qtable(path)
    assert meta["kind"] == "oracle" and meta["torques_nm"] == res["torques_nm"]
    rows = run_cell(CFG, "q_oracle", 0.4, "none", 2, 0, 72.6, qtable=q)
    assert len(rows) == 2 and all(r["controller"] == "q_oracle" for r in rows)


def test_the_search_is_deterministic():
    kw = dict(mu0=0.4, family="none", scenarios=1, iterations=1, population=3, elite=1, seed=3)
    assert search_oracle(CFG, **kw)["torques_nm"] == search_oracle(CFG, **kw)["torques_nm"]


def test_bad_search_settings_are_refused():
    with pytest.raises(ConfigError, match="elite"):
        search_oracle(CFG, population=4, elite=4)
