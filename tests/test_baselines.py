"""Classical controllers as policies of the environment."""

from __future__ import annotations

import math

import numpy as np
import pytest

import minerail.envs as menvs
from minerail.control.baselines import (
    CarFollowingController,
    MinTimeOpenLoop,
    MinTimeTracker,
    PIController,
    Policy,
    command_of,
    make_controller,
    run_policy,
)
from minerail.control.min_time import t_min
from minerail.control.sim import Command
from minerail.control.task import EP_COLLISIONS, EP_TIME_OVER
from minerail.errors import ConfigError
from minerail.physics.dynamics import S_SLIDE_TIME, S_SPIN_TIME


def _env(mu0, action="continuous", config="paper"):
    return menvs.make(config, mu0=mu0, action=action)


def _run(env, policy, kind, seed=0):
    info = run_policy(env, policy, seed=seed, options={"scenario": kind})
    return info, env.unwrapped.sim


def test_pi_reaches_the_destination_within_ten_percent_of_t_min():
    env = _env(0.4)
    cfg = env.unwrapped.cfg
    info, sim = _run(env, PIController(cfg), "none")
    assert info["end_reason"] == "destination"
    ratio = info["time_s"] / t_min(cfg, 0.4)
    assert 1.0 < ratio < 1.10
    assert sim.ep[EP_TIME_OVER] == 0.0
    assert sim.loco.state[S_SPIN_TIME] == 0.0 and sim.loco.state[S_SLIDE_TIME] == 0.0


@pytest.mark.parametrize("mu0", [0.1, 0.2, 0.3])
def test_pi_on_wet_rail_arrives_without_spin_or_overspeed(mu0):
    env = _env(mu0)
    cfg = env.unwrapped.cfg
    info, sim = _run(env, PIController(cfg), "none")
    assert info["end_reason"] == "destination"
    assert info["time_s"] / t_min(cfg, mu0) < 1.10
    assert sim.ep[EP_TIME_OVER] == 0.0
    assert sim.loco.state[S_SPIN_TIME] == 0.0 and sim.loco.state[S_SLIDE_TIME] == 0.0


@pytest.mark.parametrize("cls", [PIController, CarFollowingController])
@pytest.mark.parametrize("mu0", [0.1, 0.4])
def test_controllers_stop_for_obstacles_and_arrive(cls, mu0):
    env = _env(mu0)
    cfg = env.unwrapped.cfg
    policy = cls(cfg)
    for kind in ("standing", "leading", "sudden"):
        for seed in range(2):
            info, sim = _run(env, policy, kind, seed)
            assert info["end_reason"] == "destination", (kind, seed, info["end_reason"])
            assert sim.ep[EP_COLLISIONS] == 0.0
            if kind != "sudden":  # visible from the start: the safety distance holds
                assert info["min_gap_m"] >= cfg.mdp.s_safe_m


def test_car_following_keeps_a_time_gap_behind_a_leader():
    env = _env(0.4)
    cfg = env.unwrapped.cfg
    base = env.unwrapped
    policy = CarFollowingController(cfg, time_gap_s=1.0)
    obs, info = env.reset(seed=4, options={"scenario": "leading"})
    policy.reset(info)
    gaps, speeds = [], []
    while True:
        t, b = command_of(policy.act(obs, info))
        obs, _, term, trunc, info = env.step(Command(base.action_of(t), b))
        if math.isfinite(info["gap_m"]):
            gaps.append(info["gap_m"])
            speeds.append(info["speed_mps"])
        if term or trunc:
            break
    gaps, speeds = np.array(gaps), np.array(speeds)
    assert info["end_reason"] == "destination"
    assert gaps.min() >= cfg.mdp.s_safe_m
    # while it follows at speed, the gap is near s0 + h v (it may trail further behind)
    moving = speeds > 1.0
    assert np.all(gaps[moving] >= cfg.mdp.s_safe_m + 1.0 + 0.8 * speeds[moving] - 0.5)


def test_profile_controllers():
    for mu0 in (0.1, 0.4):
        env = _env(mu0)
        cfg = env.unwrapped.cfg
        info, _ = _run(env, MinTimeTracker(cfg), "none")
        assert info["end_reason"] == "destination"
        assert info["time_s"] / t_min(cfg, mu0) < 1.06
    # open loop ignores obstacles: it hits the leading vehicle
    env = _env(0.4)
    info, _ = _run(env, MinTimeOpenLoop(env.unwrapped.cfg), "leading")
    assert info["end_reason"] == "collision"


def test_policy_protocol_and_retuning():
    env = _env(0.2)
    cfg = env.unwrapped.cfg
    pi = PIController(cfg)
    assert isinstance(pi, Policy)
    _, info = env.reset(seed=0, options={"mu0": 0.1})
    pi.reset(info)
    assert pi.mu0 == 0.1
    fixed = PIController(cfg, mu0=0.3)
    fixed.reset(info)
    assert fixed.mu0 == 0.3
    assert command_of(3.0) == (3.0, 0.0) and command_of((1.0, 2.0)) == (1.0, 2.0)


def test_discrete_action_env_and_determinism():
    env = _env(0.3, action=10)
    cfg = env.unwrapped.cfg
    a, _ = _run(env, PIController(cfg), "standing", seed=3)
    b, _ = _run(env, PIController(cfg), "standing", seed=3)
    assert a["end_reason"] == "destination"
    assert a == b


def test_bad_input():
    cfg = _env(0.4).unwrapped.cfg
    with pytest.raises(ConfigError, match="controller 'nope'"):
        make_controller("nope", cfg)
    with pytest.raises(ConfigError, match="bandwidth"):
        PIController(cfg, bandwidth_radps=0.0)
    with pytest.raises(ConfigError, match="adhesion_share"):
        PIController(cfg, adhesion_share=1.5)
