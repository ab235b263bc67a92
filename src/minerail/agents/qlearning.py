"""Tabular Q-learning (paper eq. 2) for any environment with discrete states and actions.

    Q(S_t, A_t) <- Q(S_t, A_t) + alpha [R_{t+1} + gamma max_a Q(S_{t+1}, a) - Q(S_t, A_t)]

Q starts at 0; alpha = 0.2 and gamma = 0.8 by default (paper Table 5). On a true termination
the target is R_{t+1} alone (Q of a terminal state is 0, Sutton and Barto sec. 6.5); on a
truncation (the run time) it bootstraps. The update is made with the action actually applied
(``info["action_applied"]`` when the environment smooths or overrides actions).

Actions are epsilon-greedy, with ties between equal Q values broken uniformly at random. All
draws come from the compiled generator of :mod:`minerail.agents.prng`: one uniform per step,
then one integer if the step explores or if the greedy choice is tied. The same compiled
functions serve :class:`QLearningAgent` (any Gymnasium environment) and the fused trainer
(:mod:`minerail.experiments.fused`), so both make identical draws.

>>> import gymnasium as gym
>>> env = gym.make("FrozenLake-v1", is_slippery=False)
>>> agent, history = train_q_learning(env, episodes=300, schedule="constant", seed=0)
>>> env.close()
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from minerail.agents import prng
from minerail.agents.schedules import exploration
from minerail.errors import ConfigError

# --- the Q-table with a max tree ----------------------------------------------------------
# Each row of Q has a segment tree of (max, count of entries equal to the max) over its
# actions, so that the greedy action, its ties and max_a Q(s', a) cost O(log n) instead of a
# scan of 601 actions per step. The tree changes no result: greedy_action draws exactly as
# greedy_action_scan (the plain scan, kept as the reference) does.


def tree_width(n_actions: int) -> int:
    width = 1
    while width < n_actions:
        width *= 2
    return width


def new_tree(n_states: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    width = tree_width(n_actions)
    return (np.full((n_states, 2 * width), -np.inf), np.zeros((n_states, 2 * width), np.int64))


@nb.njit(cache=True, inline="always")
def _combine(tmax, tcnt, s, node):
    left = 2 * node
    right = left + 1
    a = tmax[s, left]
    b = tmax[s, right]
    if a > b:
        tmax[s, node] = a
        tcnt[s, node] = tcnt[s, left]
    elif a == b:
        tmax[s, node] = a
        tcnt[s, node] = tcnt[s, left] + tcnt[s, right]
    else:
        tmax[s, node] = b
        tcnt[s, node] = tcnt[s, right]


@nb.njit(cache=True)
def tree_build(q, tmax, tcnt):
    """(Re)build every row's tree from ``q``."""
    width = tmax.shape[1] // 2
    n = q.shape[1]
    for s in range(q.shape[0]):
        for a in range(width):
            if a < n:
                tmax[s, width + a] = q[s, a]
                tcnt[s, width + a] = 1
            else:
                tmax[s, width + a] = -np.inf
                tcnt[s, width + a] = 0
        for node in range(width - 1, 0, -1):
            _combine(tmax, tcnt, s, node)


@nb.njit(cache=True, inline="always")
def tree_set(q, tmax, tcnt, s, a, value):
    """q[s, a] = value, keeping the tree in step. The climb stops at the first node whose
    (max, count) it leaves as they were, since no ancestor can change then; a zero max is
    always climbed through, so that the tree holds exactly the bits a full climb would write
    (0.0 == -0.0; for any other value, NaN aside, equal floats have equal bits)."""
    q[s, a] = value
    node = tmax.shape[1] // 2 + a
    tmax[s, node] = value
    node //= 2
    while node >= 1:
        old_max = tmax[s, node]
        old_cnt = tcnt[s, node]
        _combine(tmax, tcnt, s, node)
        if tcnt[s, node] == old_cnt and tmax[s, node] == old_max and old_max != 0.0:
            return
        node //= 2


@nb.njit(cache=True, inline="always")
def _kth_best(tmax, tcnt, s, k):
    """Index of the k-th (from 0, in action order) action whose value equals the row max."""
    width = tmax.shape[1] // 2
    best = tmax[s, 1]
    node = 1
    while node < width:
        left = 2 * node
        if tmax[s, left] == best:
            c = tcnt[s, left]
            if k < c:
                node = left
                continue
            k -= c
        node = left + 1
    return node - width


@nb.njit(cache=True, inline="always")
def greedy_action(q, tmax, tcnt, s, rng):
    """argmax_a q[s, a], ties broken uniformly at random (one draw only if tied)."""
    count = tcnt[s, 1]
    if count == 1:
        return _kth_best(tmax, tcnt, s, 0)
    return _kth_best(tmax, tcnt, s, prng.below(rng, count))


@nb.njit(cache=True, inline="always")
def select_action(q, tmax, tcnt, s, epsilon, rng):
    """Epsilon-greedy: a uniform action with probability ``epsilon``, else greedy. Draws one
    uniform, then one integer if it explores or if the greedy choice is tied."""
    if prng.uniform(rng) < epsilon:
        return prng.below(rng, q.shape[1])
    return greedy_action(q, tmax, tcnt, s, rng)


@nb.njit(cache=True, inline="always")
def q_update(q, tmax, tcnt, s, a, reward, s_next, learning):
    """One Q-learning update in place (paper eq. 2) of the table ``q`` and its max tree
    (``tmax``, ``tcnt``) from the transition (``s``, ``a``, ``reward``, ``s_next``);
    ``learning`` = (``alpha``, ``gamma``, ``bootstrap``): the learning rate, the discount and
    whether the target bootstraps from ``s_next`` (not at a true termination, by default). A
    plain tuple of numbers: from Python it types in C, about 20 ns a call (the table's arrays
    as a tuple would cost some 130 ns: :meth:`QLearningAgent.update` calls it every step).
    Returns the TD error."""
    alpha, gamma, bootstrap = learning
    target = reward
    if bootstrap:
        target += gamma * tmax[s_next, 1]
    td = target - q[s, a]
    tree_set(q, tmax, tcnt, s, a, q[s, a] + alpha * td)
    return td


@nb.njit(cache=True)
def greedy_action_scan(q, s, rng):
    """Reference greedy choice by a plain scan (tests check the tree against it)."""
    n = q.shape[1]
    best = q[s, 0]
    first = 0
    count = 1
    for a in range(1, n):
        v = q[s, a]
        if v > best:
            best = v
            first = a
            count = 1
        elif v == best:
            count += 1
    if count == 1:
        return first
    k = prng.below(rng, count)
    for a in range(first, n):
        if q[s, a] == best:
            if k == 0:
                return a
            k -= 1
    return first  # unreachable


@dataclass
class QLearningAgent:
    """A Q-table and its generator. ``act`` explores, ``greedy`` exploits, ``update`` learns.

    ``seed`` seeds the agent's own generator (child 0 of ``SeedSequence(seed)``), separate from
    any environment's. Change the table only through ``update`` or ``set_q`` (which keep the
    max tree in step); ``q`` is for reading."""

    n_states: int
    n_actions: int
    alpha: float = 0.2
    gamma: float = 0.8
    seed: int = 0
    bootstrap_on_terminal: bool = False
    q: np.ndarray = field(default=None, repr=False)  # type: ignore[arg-type]  # __post_init__
    rng: np.ndarray = field(default=None, repr=False)  # type: ignore[arg-type]  # __post_init__

    def __post_init__(self) -> None:
        if self.n_states < 1 or self.n_actions < 1:
            raise ConfigError("a Q-table needs at least one state and one action.")
        if not 0.0 < self.alpha <= 1.0:
            raise ConfigError(f"alpha = {self.alpha} must lie in (0, 1].")
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"gamma = {self.gamma} must lie in [0, 1].")
        q = np.zeros((self.n_states, self.n_actions)) if self.q is None else self.q
        self.tmax, self.tcnt = new_tree(self.n_states, self.n_actions)
        self.q = np.zeros((self.n_states, self.n_actions))
        self.set_q(q)
        if self.rng is None:
            self.rng = prng.seed_state(self.seed)
        self.rng = np.ascontiguousarray(self.rng, dtype=np.uint64)
        if self.rng.shape != (4,):
            raise ConfigError("the agent's generator state must be four uint64 words.")

    @classmethod
    def for_env(cls, env, **kwargs) -> QLearningAgent:
        """An agent sized for a Gymnasium environment with Discrete spaces."""
        import gymnasium as gym

        obs, act = env.observation_space, env.action_space
        if not isinstance(obs, gym.spaces.Discrete) or not isinstance(act, gym.spaces.Discrete):
            raise ConfigError("tabular Q-learning needs Discrete observation and action spaces; "
                              f"got {obs} and {act}.")
        if obs.start != 0 or act.start != 0:
            raise ConfigError("tabular Q-learning needs Discrete spaces starting at 0.")
        return cls(int(obs.n), int(act.n), **kwargs)

    def set_q(self, q: np.ndarray) -> None:
        """Replace the table's values (shape kept), rebuilding the max tree."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.n_states, self.n_actions):
            raise ConfigError(f"Q-table shape {q.shape} is not "
                              f"({self.n_states}, {self.n_actions}).")
        if not np.isfinite(q).all():
            raise ConfigError("a Q-table must hold finite values only.")
        self.q[...] = q
        tree_build(self.q, self.tmax, self.tcnt)

    def act(self, state: int, epsilon: float) -> int:
        return int(select_action(self.q, self.tmax, self.tcnt, int(state), float(epsilon),
                                 self.rng))

    def greedy(self, state: int) -> int:
        return int(greedy_action(self.q, self.tmax, self.tcnt, int(state), self.rng))

    def update(self, state: int, action: int, reward: float, next_state: int,
               terminated: bool) -> float:
        bootstrap = self.bootstrap_on_terminal or not terminated
        return float(q_update(self.q, self.tmax, self.tcnt, int(state), int(action),
                              float(reward), int(next_state),
                              (self.alpha, self.gamma, bootstrap)))


@dataclass
class EpisodeResult:
    """What one episode through a Gymnasium environment did."""

    return_: float
    steps: int
    terminated: bool
    truncated: bool
    failed: bool
    info: dict[str, Any]


def is_failed(reward: float, info: dict[str, Any], extreme_reward: float) -> bool:
    """Algorithm 2's 'extreme values': a failed simulator or a non-finite or absurd reward."""
    return (info.get("end_reason") == "sim_error" or not math.isfinite(reward)
            or abs(reward) > extreme_reward)


def run_episode(env, agent: QLearningAgent, epsilon: float, learn: bool = True,
                seed: int | None = None, options: dict | None = None,
                extreme_reward: float = math.inf,
                on_step: Callable[[int, int, int, float, dict], None] | None = None,
                ) -> EpisodeResult:
    """One episode of epsilon-greedy Q-learning through ``env`` (reset included).

    A failed episode (see :func:`is_failed`) ends at once and its Q updates are rolled back to
    the table at the episode's start. ``on_step(step, action, next_state, reward, info)`` sees
    every step (``step`` from 1, ``action`` the one chosen).
    """
    state, info = env.reset(seed=seed, options=options)
    start = agent.q.copy() if learn else None
    total, steps = 0.0, 0
    terminated = truncated = failed = False
    while True:
        action = agent.act(state, epsilon)
        next_state, reward, terminated, truncated, info = env.step(action)
        steps += 1
        reward = float(reward)
        applied = int(info.get("action_applied", action))
        if on_step is not None:
            on_step(steps, action, int(next_state), reward, info)
        if is_failed(reward, info, extreme_reward):
            failed = True
            break
        total += reward
        if learn:
            agent.update(state, applied, reward, next_state, terminated)
        state = next_state
        if terminated or truncated:
            break
    if failed and start is not None:
        agent.set_q(start)
    return EpisodeResult(total, steps, bool(terminated), bool(truncated), failed, info)


def train_q_learning(env, episodes: int, schedule: str = "ieg", seed: int = 0,
                     alpha: float = 0.2, gamma: float = 0.8, eps_initial: float = 0.01,
                     eps_final: float = 1.0, agent: QLearningAgent | None = None,
                     **schedule_kwargs) -> tuple[QLearningAgent, list[EpisodeResult]]:
    """Train tabular Q-learning on any Gymnasium environment with Discrete spaces.

    The environment is seeded once with ``seed`` at the first reset; the agent's generator
    with child 0 of ``SeedSequence(seed)``. Returns the agent and one result per episode."""
    if episodes < 1:
        raise ConfigError(f"episodes = {episodes} must be at least 1.")
    if agent is None:
        agent = QLearningAgent.for_env(env, alpha=alpha, gamma=gamma, seed=seed)
    history = []
    for k in range(episodes):
        eps = exploration(schedule, k, episodes, eps_initial, eps_final, **schedule_kwargs)
        history.append(run_episode(env, agent, eps, seed=seed if k == 0 else None))
    return agent, history
