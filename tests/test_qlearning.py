"""Tabular Q-learning against independent computations: a hand-computed update, the compiled
generator against a pure-Python reference, the max tree against a plain scan, and convergence
to value-iteration optima on FrozenLake, CliffWalking and a small stochastic MDP."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import example, given, settings
from hypothesis import strategies as hs

from minerail.agents import QLearningAgent, prng, run_episode, train_q_learning
from minerail.agents.qlearning import (
    greedy_action,
    greedy_action_scan,
    new_tree,
    q_update,
    tree_build,
)
from minerail.errors import ConfigError


# --- the generator --------------------------------------------------------------------------
def test_xoshiro_matches_reference_and_known_vector():
    s = np.array([1, 2, 3, 4], dtype=np.uint64)
    # first outputs of xoshiro256** from the state (1, 2, 3, 4) (the reference C code)
    assert [int(prng.next_u64(s)) for _ in range(3)] == [11520, 0, 1509978240]
    s = prng.seed_state(12345)
    words = prng.state_to_json(s)
    for _ in range(1000):
        expect, words = prng.reference_next(words)
        assert int(prng.next_u64(s)) == expect
    assert prng.state_to_json(s) == words


def test_seeding_is_deterministic_and_json_round_trips():
    a, b, c = prng.seed_state(7), prng.seed_state(7), prng.seed_state(8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.array_equal(prng.state_from_json(prng.state_to_json(a)), a)
    with pytest.raises(ValueError):
        prng.state_from_json([1, 2, 3])


def test_uniform_and_below_distributions():
    s = prng.seed_state(0)
    u = np.array([prng.uniform(s) for _ in range(20000)])
    assert u.min() >= 0.0 and u.max() < 1.0 and abs(u.mean() - 0.5) < 0.01
    counts = np.bincount([prng.below(s, 7) for _ in range(70000)], minlength=7)
    assert counts.size == 7
    chi2 = ((counts - 10000) ** 2 / 10000).sum()
    assert chi2 < 30  # 6 dof: p ~ 4e-5
    assert all(prng.below(s, 1) == 0 for _ in range(10))


# --- the update and action selection --------------------------------------------------------
def test_hand_computed_update():
    agent = QLearningAgent(2, 3, alpha=0.2, gamma=0.8)
    q = np.zeros((2, 3))
    q[0, 1] = 0.5
    q[1] = [1.0, 2.0, -1.0]
    agent.set_q(q)
    # target 1 + 0.8 * max(1, 2, -1) = 2.6; td 2.1; new 0.5 + 0.2 * 2.1 = 0.92
    td = agent.update(0, 1, 1.0, 1, terminated=False)
    assert td == pytest.approx(2.1)
    assert agent.q[0, 1] == pytest.approx(0.92)
    # terminated: target is the reward alone: 0.92 + 0.2 * (1 - 0.92)
    agent.update(0, 1, 1.0, 1, terminated=True)
    assert agent.q[0, 1] == pytest.approx(0.92 + 0.2 * 0.08)
    # the max tree follows: state 0's best is now action 1
    assert agent.greedy(0) == 1
    # bootstrap_on_terminal: the paper's eq. 2 applied literally
    lit = QLearningAgent(2, 3, alpha=0.5, gamma=0.5, bootstrap_on_terminal=True, q=q)
    lit.update(0, 0, 0.0, 1, terminated=True)
    assert lit.q[0, 0] == pytest.approx(0.5 * 0.5 * 2.0)


def test_ties_broken_uniformly_among_maxima_only():
    agent = QLearningAgent(1, 6, seed=3)
    q = np.array([[0.0, 1.0, 0.5, 1.0, 1.0, -2.0]])
    agent.set_q(q)
    picks = np.bincount([agent.greedy(0) for _ in range(6000)], minlength=6)
    assert picks[[0, 2, 5]].sum() == 0
    assert all(abs(c - 2000) < 200 for c in picks[[1, 3, 4]])
    # epsilon 1: every action, uniformly
    picks = np.bincount([agent.act(0, 1.0) for _ in range(6000)], minlength=6)
    assert all(abs(c - 1000) < 150 for c in picks)


@settings(max_examples=60, deadline=None)
@given(hs.lists(hs.integers(-2, 2), min_size=1, max_size=40), hs.integers(0, 2**32),
       hs.lists(hs.tuples(hs.integers(0, 39), hs.integers(-2, 2)), max_size=30))
def test_max_tree_equals_plain_scan(row, seed, updates):
    n = len(row)
    q = np.array([row], dtype=np.float64)
    tmax, tcnt = new_tree(1, n)
    tree_build(q, tmax, tcnt)
    r1, r2 = prng.seed_state(seed), prng.seed_state(seed)
    for a, value in updates:
        a %= n
        # an update that lands exactly on value: alpha 1, gamma 0
        q_update(q, tmax, tcnt, 0, a, float(value), 0, (1.0, 0.0, False))
        assert tmax[0, 1] == q[0].max()
        assert tcnt[0, 1] == int((q[0] == q[0].max()).sum())
        assert greedy_action(q, tmax, tcnt, 0, r1) == greedy_action_scan(q, 0, r2)
        assert np.array_equal(r1, r2)


@settings(max_examples=60, deadline=None)
@given(hs.lists(hs.sampled_from([-2.0, -1.0, -0.0, 0.0, 0.5, 1.0]), min_size=1, max_size=40),
       hs.lists(hs.tuples(hs.integers(0, 39), hs.sampled_from([-2.0, -0.0, 0.0, 0.5, 1.0, 3.0])),
                max_size=40))
@example([-0.0, 0.0, -1.0, -1.0], [(0, 0.0)])  # a zero max changes sign only
def test_tree_set_stopping_early_leaves_the_bits_of_a_full_rebuild(row, updates):
    """tree_set stops climbing where nothing changes; the tree must still hold, bit for bit,
    what tree_build writes for the same table (signed zeros included)."""
    n = len(row)
    q = np.array([row], dtype=np.float64)
    tmax, tcnt = new_tree(1, n)
    tree_build(q, tmax, tcnt)
    ref_max, ref_cnt = new_tree(1, n)
    for a, value in updates:
        q_update(q, tmax, tcnt, 0, a % n, value, 0, (1.0, 0.0, False))
        tree_build(q, ref_max, ref_cnt)
        assert tmax.tobytes() == ref_max.tobytes() and np.array_equal(tcnt, ref_cnt)


def test_bad_agents_are_refused():
    with pytest.raises(ConfigError, match="alpha"):
        QLearningAgent(2, 2, alpha=0.0)
    with pytest.raises(ConfigError, match="gamma"):
        QLearningAgent(2, 2, gamma=1.5)
    with pytest.raises(ConfigError, match="shape"):
        QLearningAgent(2, 2, q=np.zeros((3, 2)))
    with pytest.raises(ConfigError, match="Discrete"):
        QLearningAgent.for_env(gym.make("CartPole-v1"))


# --- convergence to value-iteration optima ---------------------------------------------------
def q_star(P, n_states, n_actions, gamma, sweeps=3000):
    """Value iteration on a Gymnasium-style transition table P[s][a] = [(p, s', r, done)]."""
    q = np.zeros((n_states, n_actions))
    for _ in range(sweeps):
        v = q.max(axis=1)
        new = np.zeros_like(q)
        for s in range(n_states):
            for a in range(n_actions):
                for p, s2, r, done in P[s][a]:
                    new[s, a] += p * (r + (0.0 if done else gamma * v[s2]))
        q = new
    return q


def test_frozenlake_deterministic_converges_to_q_star():
    env = gym.make("FrozenLake-v1", is_slippery=False)
    qs = q_star(env.unwrapped.P, 16, 4, 0.9)
    # off-policy: uniformly random behaviour still learns the optimal values
    agent, history = train_q_learning(env, 3000, schedule="constant", seed=0, gamma=0.9,
                                      eps_initial=0.0, eps_final=1.0, constant_level=1.0)
    desc = env.unwrapped.desc.reshape(-1)
    live = np.array([c not in (b"H", b"G") for c in desc])
    assert np.abs(agent.q - qs)[live].max() < 0.01
    # the greedy policy is optimal: every greedy action is in the argmax set of Q*
    for s in np.flatnonzero(live):
        assert qs[s, agent.greedy(int(s))] == pytest.approx(qs[s].max(), abs=1e-9)
    result = run_episode(env, agent, 0.0, learn=False, seed=5)
    assert result.return_ == 1.0 and result.steps == 6
    assert len(history) == 3000


def test_cliffwalking_learns_the_optimal_13_step_path():
    env = gym.make("CliffWalking-v1")
    agent, history = train_q_learning(env, 150, schedule="linear", seed=0, gamma=0.95,
                                      alpha=0.5)
    result = run_episode(env, agent, 0.0, learn=False, seed=1)
    assert result.return_ == -13.0 and result.steps == 13 and result.terminated


class Chain(gym.Env):
    """Five states. Action 1 moves right with probability 0.8 (else stays); reaching state 4
    pays 1 and ends. Action 0 returns to state 0 with reward 0.08. Optimal (gamma 0.9): go
    back at states 0 and 1, go right at 2 and 3."""

    def __init__(self):
        self.observation_space = spaces.Discrete(5)
        self.action_space = spaces.Discrete(2)
        self.P = {s: {0: [(1.0, 0, 0.08, False)],
                      1: [(0.8, s + 1, 1.0 if s == 3 else 0.0, s == 3), (0.2, s, 0.0, False)]}
                  for s in range(4)}
        self.P[4] = {0: [(1.0, 4, 0.0, True)], 1: [(1.0, 4, 0.0, True)]}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return 0, {}

    def step(self, a):
        outs = self.P[self.s][int(a)]
        i = self.np_random.choice(len(outs), p=[o[0] for o in outs])
        _, self.s, r, done = outs[i]
        return self.s, r, done, False, {}


def test_stochastic_chain_reaches_the_value_iteration_policy():
    env = gym.wrappers.TimeLimit(Chain(), 50)
    qs = q_star(env.unwrapped.P, 5, 2, 0.9)
    assert list(qs[:4].argmax(axis=1)) == [0, 0, 1, 1]
    agent, _ = train_q_learning(env, 2000, schedule="linear", seed=0, gamma=0.9, alpha=0.05)
    assert [agent.greedy(s) for s in range(4)] == [0, 0, 1, 1]
    assert np.abs(agent.q[:4] - qs[:4]).max() < 0.03


# --- elimination of extreme values -------------------------------------------------------------
class Failing(gym.Env):
    """Two states; the third step of an episode returns a NaN reward (a crashed simulator)."""

    observation_space = spaces.Discrete(2)
    action_space = spaces.Discrete(2)

    def __init__(self, reason="nan"):
        self.reason = reason

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return 0, {}

    def step(self, a):
        self.t += 1
        if self.t == 3:
            if self.reason == "nan":
                return 1, math.nan, True, False, {}
            return 1, 0.0, True, False, {"end_reason": "sim_error"}
        return 1 - int(a) % 2, 1.0, False, False, {"end_reason": "running"}


@pytest.mark.parametrize("reason", ["nan", "sim_error"])
def test_failed_episode_is_rolled_back(reason):
    agent = QLearningAgent(2, 2, seed=0)
    before = agent.q.copy()
    res = run_episode(Failing(reason), agent, 0.5)
    assert res.failed and res.steps == 3
    assert np.array_equal(agent.q, before)  # two real updates happened, then were discarded
    assert agent.greedy(0) in (0, 1)  # the tree was rebuilt with the table
    ok = run_episode(gym.wrappers.TimeLimit(Failing(reason), 2), agent, 0.5)
    assert not ok.failed and ok.truncated and agent.q.sum() > 0


def test_extreme_reward_threshold_marks_failure():
    agent = QLearningAgent(2, 2, seed=0)
    res = run_episode(gym.wrappers.TimeLimit(Failing(), 2), agent, 0.5, extreme_reward=0.5)
    assert res.failed and res.steps == 1 and not agent.q.any()
