"""The robustness matrix: compiled cells equal the environment path; a tiny run end to end."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import minerail.envs as menvs
from minerail.agents.qtable import save_qtable
from minerail.cli import main as cli
from minerail.config import load_config
from minerail.control.baselines import PIController, run_policy
from minerail.experiments import matrix as mx


def test_compiled_cell_equals_the_environment_path():
    """A matrix cell (compiled loop) and the same controller through the Gymnasium env on the
    same scenario give the same episode."""
    cfg = load_config("paper")
    rows = mx.run_cell(cfg, "pi", 0.3, "standing", 2, seed=9, t_min_s=72.0)
    env = menvs.make(cfg, mu0=0.3, action="continuous")
    for i, row in enumerate(rows):
        # reset(seed=None) keeps the generator set here: the cell's scenario i
        env.unwrapped.np_random = mx.scenario_rng(9, "standing", i)
        info = run_policy(env, PIController(cfg, mu0=0.3), seed=None,
                          options={"scenario": "standing", "mu0": 0.3})
        assert row["end_reason"] == info["end_reason"] == "destination"
        assert row["duration_s"] == pytest.approx(info["time_s"], abs=1e-9)
        assert row["min_gap_m"] == pytest.approx(info["min_gap_m"], abs=1e-9)
        assert row["trip_ratio"] == pytest.approx(info["time_s"] / 72.0)


def test_cells_are_deterministic_and_paired():
    cfg = load_config("paper")
    a = mx.run_cell(cfg, "car_following", 0.2, "leading", 2, seed=3, t_min_s=73.0)
    b = mx.run_cell(cfg, "car_following", 0.2, "leading", 2, seed=3, t_min_s=73.0)
    assert a == b
    c = mx.run_cell(cfg, "pi", 0.2, "leading", 2, seed=3, t_min_s=73.0)
    # same scenarios for every controller: an open-loop replay meets the same leader
    assert [r["scenario"] for r in a] == [r["scenario"] for r in c] == [0, 1]


@pytest.fixture
def qtable(tmp_path):
    """A hand-made Q-table (drive in every state but brake where an obstacle is near or the
    end is close), saved the way the trainer saves them."""
    from minerail.control import states as st

    cfg = load_config("paper")
    grid = cfg.mdp.action_grid()
    q = np.zeros((st.N_STATES, grid.shape[0]))
    drive = int(np.argmin(np.abs(grid - 150.0)))
    brake = int(np.argmin(np.abs(grid + 200.0)))
    hold = int(np.argmin(np.abs(grid - 10.0)))
    for s, name in enumerate(st.STATE_NAMES):
        a = brake if ("obstacle" in name or "brake" in name or "over" in name) else (
            hold if "max" in name else drive)
        q[s, a] = 1.0
    path = tmp_path / "q.npz"
    save_qtable(path, q, {"action_grid": {"torque_min_nm": -300.0, "torque_max_nm": 300.0,
                                          "torque_step_nm": 1.0}}, actions_nm=grid)
    return path


def test_tiny_matrix_end_to_end(tmp_path, qtable):
    out = tmp_path / "m"
    rc = cli(["evaluate", "--matrix", "--scenarios", "2", "--mu0-list", "0.2,0.4",
              "--families", "none,standing", "--controllers",
              "q_ieg,q_ieg+shield,pi,car_following,min_time_tracking",
              "--qtable-ieg", str(qtable), "--jobs", "2", "--seed", "1", "--out", str(out),
              "--quiet"])
    assert rc == 0
    for name in ("episodes.parquet", "summary.parquet", "summary.csv", "summary.md",
                 "matrix.png", "manifest.json", "t_min.json"):
        assert (out / name).exists(), name
    summary = pd.read_parquet(out / "summary.parquet")
    assert len(summary) == 5 * 2 * 2
    episodes = pd.read_parquet(out / "episodes.parquet")
    assert len(episodes) == 5 * 2 * 2 * 2
    t_min = json.loads((out / "t_min.json").read_text())
    assert set(t_min) == {"0.2", "0.4"}
    pi = summary[summary["controller"] == "pi"]
    assert (pi["reached_pct"] == 100).all()
    assert (pi["trip_ratio"] > 1.0).all()
    assert (pi.loc[pi["family"] == "none", "trip_ratio"] < 1.10).all()
    shielded = summary[summary["controller"] == "q_ieg+shield"]
    assert (shielded["collisions"] == 0).all() and (shielded["violations"] == 0).all()
    assert (shielded["late_unrecoverable"] == 0).all()
    md = (out / "summary.md").read_text()
    assert md.startswith("| controller | mu0 | family | trip time / T_min")
    # one job or two: the same numbers
    out1 = tmp_path / "m1"
    assert cli(["evaluate", "--matrix", "--scenarios", "2", "--mu0-list", "0.2,0.4",
                "--families", "none,standing", "--controllers",
                "q_ieg,q_ieg+shield,pi,car_following,min_time_tracking",
                "--qtable-ieg", str(qtable), "--jobs", "1", "--seed", "1", "--out", str(out1),
                "--quiet"]) == 0
    pd.testing.assert_frame_equal(summary, pd.read_parquet(out1 / "summary.parquet"))


@pytest.mark.slow
def test_matrix_trains_q_learning_when_no_table_is_given(tmp_path):
    out = tmp_path / "m"
    assert cli(["evaluate", "--matrix", "--scenarios", "1", "--mu0-list", "0.4",
                "--families", "sudden", "--controllers", "q_linear,q_linear+shield",
                "--train-episodes", "3", "--jobs", "1", "--out", str(out), "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["qtables"]["linear"].endswith("q_table.npz")
    assert (out / "qlearning" / "linear-seed0" / "manifest.json").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["--families", "none,teleport"], "--families"),
    (["--mu0-list", "0.2,1.5"], "mu0"),
    (["--controllers", "pi,nope"], "--controllers"),
    (["--scenarios", "0"], "--scenarios"),
    (["--sb3", "/nonexistent"], "--sb3"),
    (["--qtable-ieg", "/nonexistent.npz"], "--qtable-ieg"),
])
def test_bad_input(argv, fragment, capsys, tmp_path):
    rc = cli(["evaluate", "--matrix", "--out", str(tmp_path / "x"), *argv])
    assert rc == 2
    assert fragment in capsys.readouterr().err
