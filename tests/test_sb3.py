"""Deep RL through Stable-Baselines3 (skipped without the 'deep' extra). Training is tiny."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from stable_baselines3.common.env_checker import check_env  # noqa: E402

from minerail.agents import sb3 as deep  # noqa: E402
from minerail.analysis.metrics import COLUMN_NAMES  # noqa: E402
from minerail.cli import main as cli  # noqa: E402
from minerail.config import load_config  # noqa: E402
from minerail.errors import ConfigError  # noqa: E402
from minerail.experiments.deep import evaluate_batch, seeds_figure, train_sb3  # noqa: E402


@pytest.mark.parametrize("algo", deep.ALGOS)
def test_sb3_env_checker_passes(algo):
    env = deep.make_env(load_config("paper"), algo)
    check_env(env, warn=True, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs.min() >= -1.0 and obs.max() <= 1.0


def test_sb3_checker_on_the_plain_continuous_mode():
    import minerail.envs as menvs

    check_env(menvs.make("paper", observation="continuous", action="continuous"), warn=True,
              skip_render_check=True)


def test_action_repeat_sums_rewards_and_stops_at_the_end():
    import minerail.envs as menvs

    base = menvs.make("paper", observation="continuous", action="continuous")
    rep = deep.ActionRepeat(menvs.make("paper", observation="continuous",
                                       action="continuous"), 5)
    base.reset(seed=3)
    rep.reset(seed=3)
    a = np.array([0.5], np.float32)
    total = sum(base.step(a)[1] for _ in range(5))
    _, r, _, _, info = rep.step(a)
    assert r == pytest.approx(total)
    assert info["time_s"] == pytest.approx(0.05)


@pytest.mark.slow
@pytest.mark.parametrize("algo", deep.ALGOS)
def test_tiny_training_saves_and_evaluates(algo, tmp_path):
    cfg = load_config("paper")
    res = train_sb3(cfg, algo, seed=1, out_dir=tmp_path / algo, timesteps=300,
                         quiet=True, eval_episodes=2)
    run = tmp_path / algo
    assert (run / "model.zip").exists() and res["files"]["model"].endswith("model.zip")
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["algo"] == algo and manifest["timesteps"] == 300
    assert manifest["start_spread"] == 0.5 and manifest["near_features"] == 4
    assert manifest["kept"]["rule"] == "best"
    policy, _ = deep.load_agent(run)
    assert type(policy).__name__ == {"dqn": "DQNPolicy", "ppo": "ActorCriticPolicy",
                                     "sac": "SACPolicy"}[algo]
    assert manifest["files"]["policy_sha256"]
    # written atomically (minerail.io.atomic_output), the weights' archive still named after
    # the file as by a torch.save to it, no temporary left behind
    import zipfile

    assert zipfile.ZipFile(run / "policy.pt").namelist()[0].startswith("policy/")
    assert not [p.name for p in run.iterdir() if p.name.startswith(".")]
    rngs = [np.random.default_rng(s) for s in (5, 6)]
    rows = evaluate_batch(run, cfg, rngs, "standing", 0.3)
    assert len(rows) == 2
    for row, shield in rows:
        assert shield is None
        assert set(COLUMN_NAMES) <= set(row)
        assert row["mu0"] == 0.3 and row["steps"] > 0
    # the same scenarios and weights give the same episodes
    again = evaluate_batch(run, cfg, [np.random.default_rng(s) for s in (5, 6)],
                                "standing", 0.3)
    assert [r for r, _ in rows] == [r for r, _ in again]


@pytest.mark.slow
def test_same_seed_same_weights(tmp_path):
    import torch

    cfg = load_config("paper")
    for name in ("a", "b"):
        train_sb3(cfg, "ppo", seed=4, out_dir=tmp_path / name, timesteps=256, quiet=True,
                       eval_episodes=1)
    ma, _ = deep.load_agent(tmp_path / "a")
    mb, _ = deep.load_agent(tmp_path / "b")
    for pa, pb in zip(ma.parameters(), mb.parameters(), strict=True):
        assert torch.equal(pa, pb)


@pytest.mark.slow
def test_loading_is_weights_only_and_refuses_foreign_folders(tmp_path, monkeypatch):
    import torch
    from stable_baselines3 import PPO

    cfg = load_config("paper")
    run = tmp_path / "run"
    train_sb3(cfg, "ppo", seed=2, out_dir=run, timesteps=256, quiet=True, keep="last",
                   eval_episodes=1, hyper={"policy_kwargs": {"net_arch": [16, 16]}})
    sb3_model = PPO.load(run / "model.zip", device="cpu")  # the reference: SB3's own loader
    (run / "model.zip").unlink()  # never needed to load a run
    calls = []
    real = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs.get("weights_only"))
        return real(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    policy, manifest = deep.load_agent(run)
    assert calls == [True]
    assert policy.observation_space.shape == (20,)  # near features, version 3
    obs = np.random.default_rng(0).uniform(-1, 1, (8, 20)).astype(np.float32)
    assert np.array_equal(policy.predict(obs, deterministic=True)[0],
                          sb3_model.predict(obs, deterministic=True)[0])
    # tampered weights, an unfinished run or someone else's folder are refused
    (run / "policy.pt").write_bytes((run / "policy.pt").read_bytes() + b"x")
    with pytest.raises(ConfigError, match="SHA-256"):
        deep.load_agent(run)
    manifest["complete"] = False
    (run / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ConfigError, match="did not finish"):
        deep.load_agent(run)
    (run / "manifest.json").write_text(json.dumps({"kind": "other"}))
    with pytest.raises(ConfigError, match="does not describe"):
        deep.load_agent(run)


@pytest.mark.slow
def test_cli_dispatch(tmp_path):
    out = tmp_path / "ppo"
    assert cli(["train", "--algo", "ppo", "--timesteps", "128", "--out", str(out),
                "--quiet"]) == 0
    assert (out / "policy.pt").exists()
    assert cli(["train", "--algo", "ppo", "--timesteps", "128", "--out", str(out),
                "--quiet"]) == 2  # refuses to overwrite a run


def test_worker_pools_spawn_once_torch_is_loaded():
    # a forked child using torch after its parent did can hang in torch's thread pool (the
    # matrix with --sb3 and --jobs 2 did): with torch loaded the local pool spawns
    import sys

    from minerail.experiments.parallel import _pool_context

    assert "torch" in sys.modules
    assert _pool_context().get_start_method() == "spawn"


def test_the_best_curve_point_is_kept(tmp_path):
    import pandas as pd
    import torch

    cfg = load_config("paper")
    kw = dict(seed=5, timesteps=3000, quiet=True, eval_episodes=1, curve_points=4,
              curve_scenarios=2, n_envs=2,
              hyper={"learning_rate": 3e-3, "n_steps": 16, "batch_size": 32})
    train_sb3(cfg, "ppo", out_dir=tmp_path / "best", **kw)
    train_sb3(cfg, "ppo", out_dir=tmp_path / "last", keep="last", **kw)
    curve = pd.read_parquet(tmp_path / "best" / "learning_curve.parquet")
    other = pd.read_parquet(tmp_path / "last" / "learning_curve.parquet")
    drop = ["wall_s", "kept"]  # the same training either way
    assert curve.drop(columns=drop).equals(other.drop(columns=drop))
    score = list(zip(curve["arrival_rate"] - curve["collision_rate"], curve["mean_return"],
                     strict=True))
    i = max(range(len(score)), key=lambda j: (score[j], -j))  # the first of the best
    best = json.loads((tmp_path / "best" / "manifest.json").read_text())["kept"]
    last = json.loads((tmp_path / "last" / "manifest.json").read_text())["kept"]
    assert best["curve_point"] == i and curve["kept"].tolist() == [j == i for j in
                                                                     range(len(curve))]
    assert best["env_steps"] == curve["env_steps"][i] and last["curve_point"] is None
    a = torch.load(tmp_path / "best" / "policy.pt", weights_only=True)
    b = torch.load(tmp_path / "last" / "policy.pt", weights_only=True)
    same = all(torch.equal(a[k], b[k]) for k in a)
    assert same == (i == len(curve) - 1)
    with pytest.raises(ConfigError, match="keep"):
        train_sb3(cfg, "ppo", out_dir=tmp_path / "bad", keep="median", **kw)
    assert not (tmp_path / "bad").exists()


def test_ppo_on_the_torque_grid(tmp_path):
    import gymnasium as gym

    cfg = load_config("paper")
    run = tmp_path / "grid"
    train_sb3(cfg, "ppo", seed=1, out_dir=run, timesteps=400, quiet=True, eval_episodes=1,
              action="grid")
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["action"] == "grid" and manifest["dqn_grid_nm"] == deep.DQN_GRID_NM
    policy, _ = deep.load_agent(run)
    assert policy.action_space == gym.spaces.Discrete(61)
    row, _ = evaluate_batch(run, cfg, [np.random.default_rng(2)])[0]
    assert row["steps"] > 0
    for algo, action in (("sac", "grid"), ("dqn", "continuous"), ("ppo", "pixels")):
        with pytest.raises(ConfigError, match="--action"):
            train_sb3(cfg, algo, out_dir=tmp_path / algo, timesteps=10, action=action)
        assert not (tmp_path / algo).exists()


def test_a_version_1_run_loads_with_its_own_features(tmp_path):
    cfg = load_config("paper")
    run = tmp_path / "v1"
    train_sb3(cfg, "ppo", seed=3, out_dir=run, timesteps=256, quiet=True, eval_episodes=1,
              near=1, start_spread=0.0)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["near_features"] == 1 and manifest["start_spread"] == 0.0
    manifest["near_features"] = True  # what the manifests before version 2 hold
    (run / "manifest.json").write_text(json.dumps(manifest))
    policy, _ = deep.load_agent(run)
    assert policy.observation_space.shape == (16,)
    rows = evaluate_batch(run, cfg, [np.random.default_rng(1)])
    assert rows[0][0]["steps"] > 0


def test_report_draws_the_curves_of_several_runs(tmp_path):
    cfg = load_config("paper")
    for seed in (0, 1):
        train_sb3(cfg, "ppo", seed=seed, out_dir=tmp_path / f"s{seed}", timesteps=600,
                  quiet=True, eval_episodes=1, curve_points=2, curve_scenarios=2)
    png = tmp_path / "curves.png"
    assert cli(["report", str(tmp_path / "s0"), str(tmp_path / "s1"), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    drawn = seeds_figure([tmp_path / "s0", tmp_path / "s1"], tmp_path / "again.png")
    assert [(r["seed"], r["points"]) for r in drawn["runs"]] == [(0, 2), (1, 2)]
    assert [r["label"] for r in drawn["runs"]] == ["ppo seed 0", "ppo seed 1"]
    twice = seeds_figure([tmp_path / "s0", tmp_path / "s0"], tmp_path / "twice.png")
    assert [r["label"] for r in twice["runs"]] == ["s0: ppo seed 0"] * 2
    (tmp_path / "empty").mkdir()
    assert cli(["report", str(tmp_path / "s0"), str(tmp_path / "empty"),
                "--out", str(tmp_path / "x.png")]) == 2
    assert cli(["report", str(tmp_path / "s0"), "--out", str(tmp_path / "x.txt")]) == 2
    assert not (tmp_path / "x.png").exists()
    # in the matrix each run folder is a row of its own, named by the folder
    m = tmp_path / "m"
    assert cli(["evaluate", "--matrix", "--controllers", "pi", "--sb3", str(tmp_path / "s0"),
                "--sb3", str(tmp_path / "s1"), "--mu0-list", "0.4", "--families", "none",
                "--scenarios", "2", "--jobs", "2", "--quiet", "--out", str(m)]) == 0
    import pandas as pd

    rows = sorted(pd.read_parquet(m / "summary.parquet")["controller"])
    assert rows == ["pi", "sb3_ppo[s0]", "sb3_ppo[s1]"]
    other = tmp_path / "other" / "s0"
    other.parent.mkdir()
    __import__("shutil").copytree(tmp_path / "s0", other)
    assert cli(["evaluate", "--matrix", "--controllers", "pi", "--sb3", str(tmp_path / "s0"),
                "--sb3", str(other), "--out", str(tmp_path / "m2")]) == 2


def test_bad_input(tmp_path):
    cfg = load_config("paper")
    with pytest.raises(ConfigError, match="learning_rate"):
        train_sb3(cfg, "ppo", out_dir=tmp_path / "lr", timesteps=10,
                  hyper={"learning_rate": "cosine:3e-4"})
    with pytest.raises(ConfigError, match="start_spread"):
        train_sb3(cfg, "ppo", out_dir=tmp_path / "sp", timesteps=10, start_spread=1.5)
    assert not (tmp_path / "lr").exists() and not (tmp_path / "sp").exists()
    with pytest.raises(ConfigError, match="algo"):
        deep.make_env(cfg, "a2c")
    with pytest.raises(ConfigError, match="timesteps"):
        train_sb3(cfg, "ppo", out_dir=tmp_path / "x", timesteps=0)
    with pytest.raises(ConfigError, match="not a deep RL run"):
        deep.load_agent(tmp_path)


def test_near_features_and_reward_scale_in_the_adapter():
    from minerail.control.baselines import planning_deceleration
    from minerail.envs.sb3_vec import (
        NEAR_FEATURE_NAMES,
        NEAR_VERSION,
        NEAR_VERSIONS,
        MineLocoSB3VecEnv,
        near_features,
        near_version,
    )
    from minerail.envs.vector import MineLocoVectorEnv

    kw = dict(observation="continuous", action="continuous", action_repeat=5,
              scale_observation=True)
    plain = MineLocoVectorEnv(3, "paper", autoreset_mode="same_step", **kw)
    near = MineLocoSB3VecEnv(3, "paper", reward_scale=0.1, near=True, **kw)
    assert near.observation_space.shape == (10 + NEAR_VERSIONS[NEAR_VERSION],)
    assert len(NEAR_FEATURE_NAMES) == max(NEAR_VERSIONS.values())
    o_plain, _ = plain.reset(seed=7)
    near.seed(7)
    o_near = near.reset()
    a = np.full((3, 1), 0.8)
    for _ in range(40):
        o_plain, r_plain, *_ = plain.step(a)
        near.step_async(a)
        o_near, r_near, _, _ = near.step_wait()
    assert np.array_equal(o_near[:, :10], o_plain)
    assert np.allclose(r_near, 0.1 * r_plain, rtol=1e-6)
    # version 4 plans the target's curves on the PI's deceleration at the lanes' mu0 (0.4)
    assert np.array_equal(plain.lane_mu0, [0.4] * 3)
    decel = planning_deceleration(plain.cfg, 0.4)
    assert np.array_equal(o_near, near_features(o_plain, plain._scale_lo, plain._scale,
                                                plain.cfg.mdp, plan_decel=decel))
    assert near.observation_space.contains(o_near[0])
    # the features in SI: 40 x 5 steps of 10 ms from rest at +240 Nm
    lo, scale = plain._scale_lo, plain._scale
    si = (o_plain.astype(np.float64) + 1.0) / scale + lo
    d, v = si[:, 8], si[:, 1]
    assert np.allclose(o_near[:, 10], np.tanh(d / 5.0), atol=1e-6)
    assert np.allclose(o_near[:, 12], np.clip(v**2 / (2 * d), 0, 3) / 1.5 - 1.0, atol=1e-6)
    # version 2: the speed over the current limit in max bands, the speed over the top limit
    assert np.allclose(o_near[:, 16], np.tanh((v - si[:, 2]) / 0.15), atol=1e-6)
    assert np.allclose(o_near[:, 17], v / 2.83, atol=1e-6)
    # just under the limit: a difference the scaled speed shows 100 times smaller
    under = si[:, 2] - v
    assert np.all((under > 0.0) & (under < 0.05))
    assert np.all(-o_near[:, 16] > 100 * under / 20.0)
    # version 1 (manifests written before version 2: near_features true) is the first 6
    v1 = near_features(o_plain, plain._scale_lo, plain._scale, plain.cfg.mdp, version=1)
    assert np.array_equal(v1, o_near[:, :16])
    # version 3: the same columns with the target's curves at mdp.plan_decel_mps2
    v3 = near_features(o_plain, plain._scale_lo, plain._scale, plain.cfg.mdp, version=3)
    assert np.array_equal(v3[:, :18], o_near[:, :18]) and v3.shape == (3, 20)
    assert np.array_equal(v3, near_features(o_plain, plain._scale_lo, plain._scale,
                                            plain.cfg.mdp, 4, plain.cfg.mdp.plan_decel_mps2))
    with pytest.raises(ConfigError, match="plan_decel"):
        near_features(o_plain, plain._scale_lo, plain._scale, plain.cfg.mdp, version=4)
    assert (near_version(True), near_version(False), near_version(2)) == (1, 0, 2)
    for bad in (5, "yes", 1.5):
        with pytest.raises(ConfigError, match="near_features"):
            near_version(bad)
    with pytest.raises(ConfigError, match="reward_scale"):
        MineLocoSB3VecEnv(1, "paper", reward_scale=0.0, **kw)
    with pytest.raises(ConfigError, match="near features"):
        MineLocoSB3VecEnv(1, "paper", near=True, observation="continuous",
                          action="continuous")


@pytest.mark.parametrize("family", ["sudden", "none", "standing", "leading"])
def test_near_features_v3_see_the_objective_potentials_target_speed(family):
    """Version 3's speed over the target: on the paper route (one lower limit at a time, so
    the observation shows every curve the potential walks) the target computed from the
    observation without the approach margin is the potential's, 40 |v_target - v| = -Phi -
    |destination - x|, to the observation's float32 rounding, along a PI episode of each
    obstacle family; with the margin (the default, 1 m) its curve reaches the lower limit 1 m
    before the limit begins."""
    import dataclasses

    from minerail.control.baselines import command_of
    from minerail.control.scripted import make_scripted
    from minerail.control.sim import Command
    from minerail.control.task import EP_PHI
    from minerail.envs import make
    from minerail.envs.sb3_vec import near_features, observed_target_speed

    cfg = load_config("paper")
    exact = dataclasses.replace(cfg.mdp, approach_margin_m=0.0)
    env = make(cfg, observation="continuous", action="continuous")
    base = env.unwrapped
    pol = make_scripted("pi_m0.05", cfg)
    obs, info = env.reset(seed=1, options={"scenario": family})
    pol.reset(info)
    got, want, steps = [], [], 0
    while True:
        torque, brake = command_of(pol.act(obs, info))
        torque = min(max(torque, base.grid.min_nm), base.grid.max_nm)
        obs, _, terminated, truncated, info = env.step(Command(base.action_of(torque),
                                                               max(brake, 0.0)))
        if terminated or truncated:
            break
        si = obs.astype(np.float64)[None]
        vt = observed_target_speed(si, exact)[0]
        got.append(cfg.reward.shaping_speed_c * abs(vt - si[0, 1]))
        want.append(-base.sim.ep[EP_PHI] - abs(si[0, 8]))
        steps += 1
    assert info["end_reason"] == "destination" and steps > 5000
    assert np.max(np.abs(np.array(got) - np.array(want))) < 1e-4
    assert np.ptp(got) > 10.0  # the target moved away from the speed and back
    # the default margin: 3 m before the curve (limit 1.42 m/s) the curve asks for
    # sqrt(1.42^2 + 2 x 0.8 x 2) m/s, and the straight's limit 10 m before it
    row = np.zeros((2, 10))
    row[:, 2], row[:, 3], row[:, 4], row[:, 8] = 2.83, 1.42, [3.0, 10.0], 100.0
    assert cfg.mdp.approach_margin_m == 1.0
    assert np.allclose(observed_target_speed(row, cfg.mdp),
                       [np.sqrt(1.42**2 + 2 * 0.8 * 2.0), 2.83])
    # the features: tanh of the speed over the target in max bands and in 0.5 m/s
    lo = np.zeros(10)
    scale = np.ones(10)
    si = obs.astype(np.float64)[None]
    f = near_features(si - 1.0, lo, scale, cfg.mdp, version=3)
    over = si[0, 1] - observed_target_speed(si, cfg.mdp)[0]
    assert f.shape == (1, 20)
    assert np.allclose(f[0, 18:], [np.tanh(over / 0.15), np.tanh(over / 0.5)], atol=1e-6)


def test_near_features_v4_plan_on_the_pis_deceleration_at_each_lanes_mu0():
    """Version 4's target brakes at the deceleration the PI plans on at the episode's mu0
    (below the fixed 0.8 m/s^2 on wet rail, twice it on dry), lane by lane."""
    from minerail.control.baselines import CP_DECEL, make_controller
    from minerail.envs.features import feature_bounds
    from minerail.envs.sb3_vec import NearMap, observed_target_speed

    cfg = load_config("paper")
    mus = np.array([0.1, 0.2, 0.4])
    decel = NearMap(cfg, (np.zeros(10), np.ones(10)), 4).plan_decel(mus)
    assert np.array_equal(decel, [make_controller("pi", cfg, m).cp[CP_DECEL] for m in mus])
    assert decel[0] < 0.8 < decel[1] < decel[2] <= 1.6
    row = np.zeros((3, 10))
    row[:, 2], row[:, 3], row[:, 4], row[:, 8] = 2.83, 1.42, 3.0, 100.0
    assert np.allclose(observed_target_speed(row, cfg.mdp, decel),
                       np.minimum(np.sqrt(1.42**2 + 2 * decel * 2.0), 2.83))
    # one lane's features follow its own mu0: the map of a lane alone is its row of all
    lo, hi = feature_bounds(cfg)
    factor = 2.0 / (hi.astype(np.float64) - lo)
    near = NearMap(cfg, (lo.astype(np.float64), factor), 4)
    obs = (row - lo) * factor - 1.0
    both = near(obs, mus)
    assert np.allclose(both[1], near(obs[1:2], mus[1:2])[0])
    assert not np.allclose(both[0, 18:], both[2, 18:])
    # its stopping curve ends at the destination (the arrival zone's centre), version 3's at
    # the zone's near edge, 0.5 m before
    row[:, 8] = [0.5, 0.2, 0.0]
    assert np.allclose(observed_target_speed(row, cfg.mdp), 0.0)
    assert np.allclose(observed_target_speed(row, cfg.mdp, decel, stop_at_centre=True),
                       np.sqrt(2.0 * decel * row[:, 8]))


class _Payload:
    """Unpickling this touches a marker file: stands in for a crafted model's code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


@pytest.mark.slow
def test_crafted_files_never_run_their_code(tmp_path):
    import hashlib
    import pickle
    import shutil

    run = tmp_path / "run"
    train_sb3(load_config("paper"), "ppo", seed=2, out_dir=run, timesteps=128, quiet=True,
                   eval_episodes=1, hyper={"policy_kwargs": {"net_arch": [8]}})
    marker = tmp_path / "payload-ran"
    crafted = tmp_path / "crafted"
    shutil.copytree(run, crafted)
    # a model.zip full of code is never opened: the run still loads from its weights
    (crafted / "model.zip").write_bytes(pickle.dumps(_Payload(marker)))
    deep.load_agent(crafted)
    assert not marker.exists()
    # a policy.pt that is a pickle with code, even with a matching hash, is refused unrun
    payload = pickle.dumps(_Payload(marker))
    (crafted / "policy.pt").write_bytes(payload)
    manifest = json.loads((crafted / "manifest.json").read_text())
    manifest["files"]["policy_sha256"] = hashlib.sha256(payload).hexdigest()
    (crafted / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ConfigError, match="policy"):
        deep.load_agent(crafted)
    assert not marker.exists()
    code = cli(["evaluate", "--matrix", "--sb3", str(crafted), "--out", str(tmp_path / "m")])
    assert code == 2 and not marker.exists()
    # a damaged manifest is one clear error
    (crafted / "manifest.json").write_text("[1, 2")
    with pytest.raises(ConfigError, match="damaged"):
        deep.load_agent(crafted)
