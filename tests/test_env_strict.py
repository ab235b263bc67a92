"""Gymnasium API strictness of MineLoco (issue 15, item 7): step before reset and after the
episode ended raise; actions of the wrong shape, type or value raise ValueError."""

import numpy as np
import pytest

from minerail.envs.mine_loco import MineLocoEnv


def test_step_before_reset_raises():
    env = MineLocoEnv("paper")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(300)


def test_step_after_termination_raises_and_reset_reopens():
    env = MineLocoEnv("paper-ideal")  # the ideal reversible motor: -300 N m drives backwards
    env.reset(seed=0, options={"scenario": "none"})
    terminated = False
    for _ in range(20000):  # full reverse torque from standstill rolls back within seconds
        _, _, terminated, truncated, info = env.step(0)
        if terminated:
            break
    assert terminated and info["end_reason"] in ("rollback", "reverse")
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(0)
    env.reset(seed=1)
    env.step(300)


@pytest.mark.parametrize("action", [True, 3.0, "300", None, [300], np.array([1, 2]),
                                    np.float64(3.0), -1, 601, 10**30])
def test_bad_discrete_actions_raise_value_error(action):
    env = MineLocoEnv("paper")
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)


@pytest.mark.parametrize("action", [True, "0.5", [[0.5]], np.array([[0.5]]), np.array([0.1, 0.2]),
                                    np.array([np.nan]), np.array([np.inf]), np.array([1.5]),
                                    np.array([True]), [None], np.array(["0.5"]), {0: 0.5}])
def test_bad_continuous_actions_raise_value_error(action):
    env = MineLocoEnv("paper", action="continuous")
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)


def test_good_continuous_actions_step():
    env = MineLocoEnv("paper", action="continuous")
    env.reset(seed=0)
    for a in (np.array([0.5], dtype=np.float32), [0.25], (1,), np.array([-1.0]), 0.5,
              np.float32(-0.5)):
        env.step(a)
