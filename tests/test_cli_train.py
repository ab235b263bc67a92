"""``minerail train`` and ``minerail evaluate`` end to end, and their errors."""

import importlib.util
import json

import numpy as np
import pandas as pd
import pytest

from minerail.agents import QTablePolicy, load_qtable
from minerail.cli import main

SMALL = ["--episodes", "6", "--seed", "2", "--set", "mdp.run_time_s=6"]


def test_train_writes_the_run_folder_and_summary(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--schedule", "linear", *SMALL, "--out", str(out)]) == 0
    text = capsys.readouterr()
    assert "trained linear seed 2: 6 episodes on the fused path" in text.out
    assert "ep" in text.err  # the progress bar is on stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["schedule"] == "linear" and manifest["seed"] == 2
    assert manifest["env_id"] == "minerail/MineLoco-v2"  # the reward the run used
    assert manifest["config"]["mdp"]["run_time_s"] == 6.0
    assert manifest["config"]["training"]["episodes"] == 6
    assert {"versions", "git_commit", "timings", "summary"} <= set(manifest)
    metrics = pd.read_parquet(out / "metrics.parquet")
    assert list(metrics["episode"]) == [1, 2, 3, 4, 5, 6]
    assert {"schedule", "seed", "return", "mean_reward", "steps", "end_reason",
            "destination_reached", "trip_time_s", "safety_index_m", "obstacle_met",
            "collisions", "time_over_limit_s", "max_overspeed_mps", "traction_energy_j",
            "regen_energy_j", "spin_time_s", "slide_time_s", "max_jerk_mps3",
            "failed"} <= set(metrics.columns)
    assert not metrics["safety_index_m"].isna().any()
    met = metrics["obstacle_met"]
    assert np.isinf(metrics.loc[~met, "safety_index_m"]).all()
    traces = pd.read_parquet(out / "traces.parquet")
    assert sorted(traces["episode"].unique()) == [1, 6]
    assert {"time_s", "position_m", "speed_mps", "torque_nm", "state", "reward", "gap_m",
            "mu0"} <= set(traces.columns)
    q, meta = load_qtable(out / "q_table.npz")
    assert q.shape == (16, 601) and meta["state_names"][0] == "begin"
    assert meta["action_grid"] == {"torque_min_nm": -300.0, "torque_max_nm": 300.0,
                                   "torque_step_nm": 1.0}
    policy = QTablePolicy.load(out / "q_table.npz")
    assert -300.0 <= policy.torque_nm(13) <= 300.0


def test_resume_and_existing_folders(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *SMALL, "--out", str(out), "--quiet"]) == 0
    assert main(["train", *SMALL, "--out", str(out), "--quiet"]) == 2
    assert "already holds a finished run" in capsys.readouterr().err
    assert main(["train", *SMALL, "--out", str(out), "--resume", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 6


def test_evaluate_runs_the_greedy_policy(tmp_path, capsys):
    out = tmp_path / "run"
    main(["train", *SMALL, "--out", str(out), "--quiet"])
    capsys.readouterr()
    rc = main(["evaluate", "--qtable", str(out / "q_table.npz"), "--episodes", "3",
               "--set", "mdp.run_time_s=6", "--json", "--out", str(tmp_path / "ev.parquet")])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["summary"]["episodes"] == 3 and doc["notes"] == []
    frame = pd.read_parquet(tmp_path / "ev.parquet")
    assert (frame["epsilon"] == 0.0).all() and len(frame) == 3
    # the same evaluation through the Gymnasium env gives the same metrics
    main(["evaluate", "--qtable", str(out / "q_table.npz"), "--episodes", "3", "--set",
          "mdp.run_time_s=6", "--path", "gym", "--quiet", "--out", str(tmp_path / "g.parquet")])
    assert (tmp_path / "g.parquet").read_bytes() == (tmp_path / "ev.parquet").read_bytes()
    # another task: a note, not an error
    assert main(["evaluate", "--qtable", str(out / "q_table.npz"), "--episodes", "1",
                 "--set", "mdp.run_time_s=3", "--set", "adhesion.mu0=0.2"]) == 0
    assert "note: the evaluation task differs" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["train", "--schedule", "cosine"], "invalid choice"),
    (["train", "--episodes", "0"], "--episodes = 0"),
    (["train", "--set", "training.alpha=0"], "training.alpha"),
    (["train", "--set", "training.checkpoint_every=-1"], "training.checkpoint_every"),
    (["train", "--set", "training.path='warp'"], "training.path"),
    (["train", "--timesteps", "10"], "--timesteps is for the deep RL agents"),
    (["train", "--start-spread", "0.5"], "--start-spread is for the deep RL agents"),
    (["train", "--keep", "last"], "--keep is for the deep RL agents"),
    (["train", "--action", "grid"], "--action is for the deep RL agents"),
    (["evaluate", "--qtable", "/nonexistent/q.npz"], "does not exist"),
    (["evaluate"], "--qtable FILE is required"),
])
def test_bad_input_one_line_exit_2(argv, message, capsys, tmp_path):
    argv = [*argv, "--out", str(tmp_path / "x")] if argv[0] == "train" else argv
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()  # refused before any work


def test_evaluate_refuses_a_table_of_another_grid(tmp_path, capsys):
    out = tmp_path / "run"
    main(["train", *SMALL, "--set", "mdp.torque_step_nm=50", "--out", str(out), "--quiet"])
    capsys.readouterr()
    assert main(["evaluate", "--qtable", str(out / "q_table.npz"), "--episodes", "1"]) == 2
    assert "shape (16, 13)" in capsys.readouterr().err


@pytest.mark.skipif(importlib.util.find_spec("minerail.control.shield") is None,
                    reason="no shield module")
def test_training_behind_the_shield_uses_the_gym_path(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["train", "--shield", *SMALL, "--out", str(out), "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["path"] == "gym" and manifest["shield"] is True
    metrics = pd.read_parquet(out / "metrics.parquet")
    assert (metrics["shield_interventions"] >= 0).all()
    assert main(["train", "--shield", "--path", "fused", *SMALL, "--out",
                 str(tmp_path / "f")]) == 2
    assert "fused trainer" in capsys.readouterr().err


def test_the_closing_summary_of_a_deep_rl_run_names_its_steps_and_its_files(tmp_path):
    import json

    from minerail.commands.train import closing_summary

    for name in ("model.zip", "policy.pt", "metrics.parquet", "learning_curve.parquet"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "manifest.json").write_text(json.dumps({"env_steps": 6_000_019}))
    text = closing_summary({"out_dir": str(tmp_path), "schedule": "ppo", "seed": 0,
                            "episodes": 100, "path": "sb3", "timings": {"train_s": 505.4}})
    assert "6,000,019 environment steps; greedy evaluation on 100 new scenarios" in text
    assert "policy.pt" in text and "q_table" not in text and "traces" not in text
    assert "compile/load" not in text and "0 steps" not in text


def test_the_command_resolves_a_frozen_spec_per_learner(tmp_path):
    import dataclasses

    from minerail.agents.sb3 import default_start_spread, default_timesteps
    from minerail.config import load_config
    from minerail.errors import ConfigError
    from minerail.experiments.deep import deep_spec
    from minerail.experiments.train import tabular_spec

    cfg = load_config("paper")
    spec = tabular_spec(cfg, tmp_path / "q", "linear", 7, 3)
    assert spec.path == "fused" and not spec.shield and not spec.resume
    t = spec.cfg.training
    assert (t.schedule, t.episodes, t.seed) == ("linear", 7, 3)
    assert tabular_spec(cfg, tmp_path / "q", shield=True).path == "gym"
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.path = "gym"  # type: ignore[misc]
    with pytest.raises(ConfigError, match="--schedule 'cosine'"):
        tabular_spec(cfg, tmp_path / "q", "cosine")
    with pytest.raises(ConfigError, match="fused trainer"):
        tabular_spec(cfg, tmp_path / "q", path="fused", shield=True)
    deep = deep_spec(cfg, "ppo", tmp_path / "p")  # the defaults filled in
    assert (deep.seed, deep.timesteps, deep.start_spread, deep.keep, deep.action) == (
        0, default_timesteps("ppo"), default_start_spread("ppo"), "best", "continuous")
    assert deep_spec(cfg, "dqn", tmp_path / "d", 4).action == "grid"
    for kw, message in (({"timesteps": 0}, "--timesteps = 0"), ({"keep": "median"}, "keep"),
                        ({"action": "grid"}, "--action"), ({"start_spread": 2.0}, "start_")):
        with pytest.raises(ConfigError, match=message):
            deep_spec(cfg, "sac", tmp_path / "s", **kw)
    assert not (tmp_path / "q").exists() and not (tmp_path / "s").exists()
