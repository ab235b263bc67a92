"""The fused trainer: a whole episode of the paper's MDP in one compiled call.

Per episode, Python resets the task through :meth:`TaskSim.reset` with the scenario generator
(so the scenario draws are exactly those the environment would make), then
:func:`fused_episode` runs every step without returning to Python: epsilon-greedy selection
(the same compiled function and generator as :class:`~minerail.agents.qlearning.QLearningAgent`),
the pieces of :func:`~minerail.control.task.task_step` (smoothing, physics, obstacle, state,
reward, episode end: the environment's own step, with the proposed and applied actions kept
apart for the trace and the update), the Q update with the action actually applied, the reward-term
sums, the optional trace, and truncation at the run time. Nothing is allocated per step.

An episode whose simulation failed (``sim_error``), or whose reward is non-finite or beyond
``extreme_reward``, ends at once, is recorded as failed, and its Q updates are rolled back to
the table at the episode's start (Algorithm 2's elimination of extreme values).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from minerail.agents.qlearning import q_update, select_action, tree_build
from minerail.config import Config
from minerail.control import rewards as rw
from minerail.control import states as st
from minerail.control.limits import GRID_HALF_UP, grid_action
from minerail.control.sim import TaskSim
from minerail.control.task import (
    END_RUNNING,
    END_SIM_ERROR,
    END_TIME_LIMIT,
    EPISODE_DTYPE,
    Outcome,
    task_post,
    task_pre,
)
from minerail.errors import ConfigError
from minerail.physics.dynamics import S_SEC, S_T, S_V, S_X, advance, integrate_rows, lane_scratch

TRACE_FIELDS = ("step", "time_s", "position_m", "speed_mps", "torque_nm", "proposed_torque_nm",
                "action", "state", "reward", "gap_m")
(TR_STEP, TR_TIME, TR_POS, TR_SPEED, TR_TORQUE, TR_PROPOSED, TR_ACTION, TR_STATE, TR_REWARD,
 TR_GAP) = range(len(TRACE_FIELDS))
N_TRACE = len(TRACE_FIELDS)

# --- the bundles the compiled loops take ---------------------------------------------------
# Scalars travel as records (0-d structured arrays: a compiled call takes one as fast as any
# array, a NamedTuple of floats costs some microseconds per call to type), arrays as
# NamedTuples of arrays (references; typed once per episode).

# How the run learns: shared by every lane of a LaneTrainer.
LEARNER_DTYPE = np.dtype([
    ("alpha", np.float64),
    ("gamma", np.float64),
    ("bootstrap_on_terminal", np.bool_),  # bootstrap also on a true termination
    ("learn", np.bool_),  # False: act greedily or exploring, but leave the table alone
    ("extreme_reward", np.float64),  # a step's |reward| beyond it fails the episode
    ("grid_min", np.float64),  # the torque of action 0
    ("grid_step", np.float64),  # the torque grid spacing
])

# One episode of one run (a lane): its settings, and its progress and result.
RUN_DTYPE = np.dtype([
    ("epsilon", np.float64),
    ("state", np.int64),  # the task state the next step starts from
    ("max_steps", np.int64),  # the run time (truncation), in control steps
    ("capture", np.bool_),  # write the trace
    ("running", np.bool_),  # lanes: the episode is under way
    ("steps", np.int64),
    ("end", np.int64),  # end code (minerail.control.ends), END_TIME_LIMIT on truncation
    ("failed", np.bool_),  # simulation failure or extreme reward: updates rolled back
    ("proposed", np.float64),  # lanes' scratch: this step's grid torque
    ("v_record", np.float64),  # lanes' scratch: the speed before this step
])


class Physics(NamedTuple):
    """The physics an episode loop steps: the state (``physics.dynamics``' S_* slots) and the
    adhesion state it writes (one row per lane for lanes), the vehicle's parameters and the
    packed track it reads, and the substeps per control step and the substep (s)."""

    loco: np.ndarray
    adh: np.ndarray
    p: np.ndarray
    track: np.ndarray
    n_sub: int
    dt: float


def physics_of(loco, rows: np.ndarray | None = None, adh: np.ndarray | None = None) -> Physics:
    """The :class:`Physics` of a task simulation's ``loco``; for lanes, their ``rows`` and
    ``adh`` in place of its own."""
    return Physics(loco.state if rows is None else rows, loco.adh if adh is None else adh,
                   loco.p, loco.track_array, loco.n_sub, loco.dt)


class Episode(NamedTuple):
    """The task's mutable state of a run (one row per lane for lanes): the obstacle
    (``scenarios.obstacles``), the accumulators (``control.task.EPISODE_DTYPE``) and the
    reward terms of the last step (``control.rewards.TERM_NAMES``)."""

    obs: np.ndarray
    ep: np.ndarray
    terms: np.ndarray


class Table(NamedTuple):
    """The learner's state: the Q-table, its max tree (``agents.qlearning``), the table at the
    episode's start (for the roll back) and the agent's generator (rows per lane for lanes)."""

    q: np.ndarray
    tmax: np.ndarray
    tcnt: np.ndarray
    q_start: np.ndarray
    rng: np.ndarray


class Outputs(NamedTuple):
    """What an episode writes besides the table: the reward-term sums (row per lane) and the
    trace (``TRACE_FIELDS``; rows ``k * T`` to ``(k + 1) * T`` for lane ``k``)."""

    term_sums: np.ndarray
    trace: np.ndarray


class LaneScratch(NamedTuple):
    """Per-lane scratch of :func:`fused_lanes`: the running rows, the torques and brakes (zeros)
    handed to the batched physics, its success flags and its own scratch
    (:func:`~minerail.physics.dynamics.lane_scratch`)."""

    rows: np.ndarray
    torques: np.ndarray
    brakes: np.ndarray
    ok: np.ndarray
    physics: np.ndarray


class _Learner(NamedTuple):
    """The learner record's values, copied into one value at a loop's entry (compiled code):
    the record's fields would be reloaded from memory after every store the loop makes."""

    alpha: float
    gamma: float
    bootstrap_on_terminal: bool
    learn: bool
    extreme_reward: float
    grid_min: float
    grid_step: float


@nb.njit(cache=True, inline="always")
def _learner(learner):
    a = learner[()]
    return _Learner(a.alpha, a.gamma, a.bootstrap_on_terminal, a.learn, a.extreme_reward,
                    a.grid_min, a.grid_step)


def learner_params(agent, learn: bool, extreme_reward: float, grid_min: float,
                   grid_step: float) -> np.ndarray:
    """The learner record (a 0-d array of :data:`LEARNER_DTYPE`) of ``agent``."""
    a = np.zeros((), LEARNER_DTYPE)
    a["alpha"] = float(agent.alpha)
    a["gamma"] = float(agent.gamma)
    a["bootstrap_on_terminal"] = bool(agent.bootstrap_on_terminal)
    a["learn"] = bool(learn)
    a["extreme_reward"] = float(extreme_reward)
    a["grid_min"] = float(grid_min)
    a["grid_step"] = float(grid_step)
    return a


@nb.njit(cache=True, inline="always")
def applied_action_index(applied_nm, grid_min, grid_step, n_actions):
    """The grid action nearest to the torque actually applied (smoothing may move it)."""
    return grid_action(applied_nm, grid_min, grid_step, n_actions, GRID_HALF_UP)


@nb.njit(cache=True, inline="always")
def _act(tb, row, epsilon, rng, ep, task, lr):
    """The step's action: epsilon-greedy on the grid in row ``row`` of the table, then the
    torque the task applies. Returns (grid torque, applied torque)."""
    a = select_action(tb.q, tb.tmax, tb.tcnt, row, epsilon, rng)
    proposed = lr.grid_min + lr.grid_step * a
    return proposed, task_pre(ep, task, proposed)


@nb.njit(cache=True, inline="always")
def _post(outcome, track, task, lane, sums, lr, n_actions):
    """After the physics of a step (``outcome``, a :class:`~minerail.control.task.Outcome`):
    the task's obstacle, state, reward and end (:func:`task_post` on ``lane`` = (obstacle,
    accumulators, terms), as in :func:`task_step`), the reward-term sums (``sums`` = (sums,
    row)) and the grid action applied. Returns (next state, reward, end code, applied
    action)."""
    s_next, r, end = task_post(outcome, track, task, lane)
    terms = lane[2]
    term_sums, sums_row = sums
    for k in range(terms.shape[0]):
        term_sums[sums_row, k] += terms[k]
    return s_next, r, end, applied_action_index(outcome.applied, lr.grid_min, lr.grid_step,
                                                n_actions)


@nb.njit(cache=True, inline="always")
def _record(trace, row, outcome, step):
    """Row ``row`` of the trace: ``step`` = (step from 0, proposed torque, applied action, next
    state, reward, gap) after the physics' ``outcome``."""
    k, proposed, ai, s_next, r, gap = step
    trace[row, TR_STEP] = k + 1
    trace[row, TR_TIME] = outcome.t
    trace[row, TR_POS] = outcome.x
    trace[row, TR_SPEED] = outcome.v
    trace[row, TR_TORQUE] = outcome.applied
    trace[row, TR_PROPOSED] = proposed
    trace[row, TR_ACTION] = ai
    trace[row, TR_STATE] = s_next
    trace[row, TR_REWARD] = r
    trace[row, TR_GAP] = gap


@nb.njit(cache=True, inline="always")
def _learn(tb, row0, state, ai, r, s_next, end, lr):
    """The step's end: a failed step (the simulation, or a non-finite or extreme reward) ends
    the episode without an update; otherwise the Q update with the action applied. The run's
    Q-table is rows ``row0`` to ``row0 + n_states`` of ``tb.q`` (and of its max tree), so that
    lanes need no array views per step. Returns (end code, failed)."""
    if end == END_SIM_ERROR or not math.isfinite(r) or abs(r) > lr.extreme_reward:
        return END_SIM_ERROR, True
    if lr.learn:
        q_update(tb.q, tb.tmax, tb.tcnt, row0 + state, ai, r, row0 + s_next,
                 (lr.alpha, lr.gamma, lr.bootstrap_on_terminal or end == END_RUNNING))
    return end, False


@nb.njit(cache=True, inline="always")
def _close(q, tmax, tcnt, q_start, end, failed, learn):
    """The episode's end code (the run time if it did not end) and the roll back of a failed
    episode's updates (Algorithm 2's elimination of extreme values)."""
    if end == END_RUNNING:
        end = END_TIME_LIMIT
    if failed and learn:
        _copy(q, q_start)
        tree_build(q, tmax, tcnt)
    return end


@nb.njit(cache=True, inline="always")
def _copy(dst, src):
    """dst[:, :] = src, written out (no temporary: :func:`fused_lanes` runs without NRT)."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = src[i, j]


@nb.njit(cache=True, _nrt=False)
def fused_episode(physics, task, episode, learner, table, run, out):
    """Run one episode from ``run.state`` (after the task's reset) on ``physics``
    (:class:`Physics`): ``task`` (a 0-d array of
    ``control.task.TASK_DTYPE``), ``episode`` (:class:`Episode`), ``learner`` (a 0-d array of
    :data:`LEARNER_DTYPE`), ``table`` (:class:`Table`), ``run`` (a 0-d array of
    :data:`RUN_DTYPE`: ``epsilon``, ``state``, ``max_steps``, ``capture`` in; ``steps``,
    ``end``, ``failed`` out), ``out`` (:class:`Outputs`, row 0). Returns (steps, end, failed)."""
    loco, adh, p, track, n_sub, dt = physics
    tk = task[()]
    lr = _learner(learner)
    rn = run[()]
    obs, terms = episode.obs, episode.terms
    ep = episode.ep[()]
    lane = (obs, ep, terms)
    sums = (out.term_sums, 0)
    q, tmax, tcnt, q_start, rng = table
    if lr.learn:
        _copy(q_start, q)
    term_sums = out.term_sums
    for k in range(term_sums.shape[1]):
        term_sums[0, k] = 0.0
    end = END_RUNNING
    failed = False
    steps = 0
    state = rn.state
    epsilon = rn.epsilon
    max_steps = rn.max_steps
    capture = rn.capture
    ctrl_dt = dt * n_sub
    while steps < max_steps:
        proposed, applied = _act(table, state, epsilon, rng, ep, tk, lr)
        v_record = loco[S_V]
        ok = advance(loco, p, adh, track, applied, 0.0, n_sub, dt)
        outcome = Outcome(loco[S_T], loco[S_X], loco[S_V], v_record, ok, ctrl_dt, applied,
                          int(loco[S_SEC]))
        s_next, r, end, ai = _post(outcome, track, tk, lane, sums, lr, q.shape[1])
        if capture:
            _record(out.trace, steps, outcome, (steps, proposed, ai, s_next, r, ep.last_gap))
        end, failed = _learn(table, 0, state, ai, r, s_next, end, lr)
        state = s_next
        steps += 1
        if end != END_RUNNING:
            break
    end = _close(q, tmax, tcnt, q_start, end, failed, lr.learn)
    rn.state = state
    rn.steps = steps
    rn.end = end
    rn.failed = failed
    return steps, end, failed


@nb.njit(cache=True, inline="always")
def _lanes_begin(lanes, table, term_sums, n_states, learn):
    """Lanes that start an episode (``steps == 0``): their table copied for a roll back, their
    sums cleared."""
    for k in range(lanes.shape[0]):
        ln = lanes[k]
        if ln.running and ln.steps == 0:
            r0 = k * n_states
            if learn:
                _copy(table.q_start[r0:r0 + n_states], table.q[r0:r0 + n_states])
            for i in range(term_sums.shape[1]):
                term_sums[k, i] = 0.0
            ln.end = END_RUNNING
            ln.failed = False


@nb.njit(cache=True, inline="always")
def _lanes_running(lanes, rows):
    """The running lanes into ``rows``; a lane at its run time is truncated. Returns (number of
    running lanes, number of lanes just truncated)."""
    n_rows = 0
    finished = 0
    for k in range(lanes.shape[0]):
        ln = lanes[k]
        if ln.running:
            if ln.steps >= ln.max_steps:  # the run time truncates the episode
                ln.running = False
                ln.end = END_TIME_LIMIT
                finished += 1
            else:
                rows[n_rows] = k
                n_rows += 1
    return n_rows, finished


@nb.njit(cache=True, _nrt=False)
def fused_lanes(physics, task, episode, learner, table, lanes, out, scratch):
    """:func:`fused_episode` for every lane ``k`` with ``lanes[k].running``, all stepped
    together: the physics of the running lanes is one
    :func:`~minerail.physics.dynamics.integrate_rows` step per control step (vectorised across
    lanes, byte for byte :func:`advance` on each).

    Lane ``k`` owns row ``k`` of ``physics.loco``, ``physics.adh``, ``episode``'s arrays,
    ``table.rng``, ``out.term_sums`` and ``lanes`` (:data:`RUN_DTYPE` records), rows
    ``k * n_states`` to ``(k + 1) * n_states`` of the table's arrays (``n_states =
    q.shape[0] // len(locos)``) and rows ``k * T`` to ``(k + 1) * T`` of ``out.trace``
    (``T = trace.shape[0] // len(locos)``).
    A lane starts an episode with ``steps = 0`` after the task's reset. ``scratch`` is a
    :class:`LaneScratch`. Compiled without reference counting (it allocates nothing): the
    per-lane row views would otherwise cost more than the learning.

    Returns the number of lanes whose episode ended in this call (their ``running`` cleared,
    ``end``, ``failed`` and ``steps`` final): it returns as soon as one has, or at once if none
    is running. The other lanes pause mid-episode and continue on the next call exactly where
    they were."""
    locos, adh, p, track, n_sub, dt = physics
    tk = task[()]
    lr = _learner(learner)
    obs, eps, terms = episode
    q, tmax, tcnt, q_start, rng = table
    term_sums, trace = out
    rows, torques = scratch.rows, scratch.torques
    n_lanes = locos.shape[0]
    n_states = q.shape[0] // n_lanes
    trace_len = trace.shape[0] // n_lanes
    ctrl_dt = dt * n_sub
    _lanes_begin(lanes, table, term_sums, n_states, lr.learn)
    finished = 0
    while True:
        n_rows, truncated = _lanes_running(lanes, rows)
        finished += truncated
        if finished > 0 or n_rows == 0:
            return finished
        for i in range(n_rows):
            k = rows[i]
            ln = lanes[k]
            proposed, applied = _act(table, k * n_states + ln.state, ln.epsilon, rng[k], eps[k],
                                     tk, lr)
            ln.proposed = proposed
            torques[k] = applied
            ln.v_record = locos[k, S_V]
        integrate_rows((locos, adh, scratch.ok), p, track, (torques, scratch.brakes, rows[:n_rows]),
                       n_sub, dt, scratch.physics)
        for i in range(n_rows):
            k = rows[i]
            ln = lanes[k]
            r0 = k * n_states
            outcome = Outcome(locos[k, S_T], locos[k, S_X], locos[k, S_V], ln.v_record,
                              scratch.ok[k], ctrl_dt, torques[k], int(locos[k, S_SEC]))
            s_next, r, e, ai = _post(outcome, track, tk, (obs[k], eps[k], terms[k]),
                                     (term_sums, k), lr, q.shape[1])
            if ln.capture:
                _record(trace, k * trace_len + ln.steps, outcome,
                        (ln.steps, ln.proposed, ai, s_next, r, eps[k].last_gap))
            e, f = _learn(table, r0, ln.state, ai, r, s_next, e, lr)
            ln.state = s_next
            ln.steps += 1
            if e != END_RUNNING:
                ln.running = False
                ln.failed = f
                ln.end = _close(q[r0:r0 + n_states], tmax[r0:r0 + n_states],
                                tcnt[r0:r0 + n_states], q_start[r0:r0 + n_states], e, f,
                                lr.learn)
                finished += 1


def _check_agent(agent, n_actions: int) -> None:
    """The compiled loops index the table by the task's states and actions without bounds
    checks: an agent of another shape is refused here."""
    want = (st.N_STATES, n_actions)
    for name in ("q", "tmax", "tcnt"):
        arr = getattr(agent, name)
        if arr.ndim != 2 or arr.shape[0] != want[0]:
            raise ConfigError(f"the agent's {name} has shape {arr.shape}; the paper's MDP needs "
                              f"{want[0]} states.")
    if agent.q.shape != want or agent.tmax.shape[1] < 2 * n_actions:
        raise ConfigError(f"the agent's Q-table has shape {agent.q.shape}, the task needs {want} "
                          "(states x actions).")
    if agent.rng.shape != (4,):
        raise ConfigError("the agent's generator state must be four uint64 words.")


class FusedTrainer:
    """Episodes of the paper's MDP on the built-in physics, each one compiled call.

    The task is the :class:`~minerail.envs.MineLocoEnv`'s own (its resolved config, its
    :class:`TaskSim`, its time limit), so this path and the environment cannot drift apart.
    ``run(agent, env_rng, epsilon)`` resets the task from ``env_rng`` (the scenario generator,
    ``default_rng(seed)`` like the environment's) and runs the episode with the agent's Q-table
    and generator, updating both in place."""

    path = "fused"

    def __init__(self, cfg: Config, mu0: float | None = None, extreme_reward: float = math.inf):
        from minerail.envs.mine_loco import MineLocoEnv

        self.env = MineLocoEnv(config=cfg, mu0=mu0)
        self.sim: TaskSim = self.env.sim
        if not self.sim.builtin:
            raise ConfigError("the fused trainer runs the built-in physics only; use the "
                              "Gymnasium path (training.path = 'gym') for an external backend.")
        self.cfg = self.env.cfg
        m = self.cfg.mdp
        self.grid_min = float(m.torque_min_nm)
        self.grid_step = float(m.torque_step_nm)
        from gymnasium import spaces

        space = self.env.action_space
        assert isinstance(space, spaces.Discrete)  # the paper's torque grid
        self.n_actions = int(space.n)
        self.max_steps = int(self.env.max_episode_steps)
        self.extreme_reward = float(extreme_reward)
        self.trace = np.zeros((self.max_steps, N_TRACE))
        self.term_sums = np.zeros(rw.N_TERMS)
        self._term_sums_2d = self.term_sums.reshape(1, -1)  # the kernel's layout, same memory
        self.shield_summary = None  # the fused path runs without the shield
        self._q_start = np.zeros((0, 0))
        self._run = np.zeros((), RUN_DTYPE)

    def run(self, agent, env_rng: np.random.Generator, epsilon: float, learn: bool = True,
            capture: bool = False, scenario=None, mu0: float | None = None,
            max_steps: int | None = None):
        """One episode. Returns (end code, failed, steps, trace rows or None)."""
        _check_agent(agent, self.n_actions)
        sim = self.sim
        state = sim.reset(env_rng, scenario, mu0)
        if self._q_start.shape != agent.q.shape:
            self._q_start = np.empty_like(agent.q)
        run = self._run
        run["epsilon"] = float(epsilon)
        run["state"] = state
        run["max_steps"] = self.max_steps if max_steps is None else min(int(max_steps),
                                                                        self.max_steps)
        run["capture"] = bool(capture)
        lo = sim.loco
        steps, end, failed = fused_episode(
            physics_of(lo), sim.task,
            Episode(sim.obs, sim.ep, sim.terms),
            learner_params(agent, learn, self.extreme_reward, self.grid_min, self.grid_step),
            Table(agent.q, agent.tmax, agent.tcnt, self._q_start, agent.rng), run,
            Outputs(self._term_sums_2d, self.trace))
        sim.time_s, sim.position_m, sim.speed_mps = (float(lo.state[S_T]), float(lo.state[S_X]),
                                                     float(lo.state[S_V]))
        rows = self.trace[:steps].copy() if capture else None
        return int(end), bool(failed), int(steps), rows

    def close(self) -> None:
        self.env.close()


class LaneTrainer:
    """Episodes of several independent runs of the paper's MDP, stepped together: one lane per
    run, each lane its own task (a :class:`FusedTrainer`'s), Q-table, generators and episode,
    all lanes' physics vectorised in one call per control step (:func:`fused_lanes`). Each
    lane computes exactly what :class:`FusedTrainer` computes for its run alone.

    ``adopt(lane, agent)`` moves an agent's table, max tree and generator into the lane's rows
    (the agent keeps working on them as views); ``start(lane, env_rng, epsilon, capture)``
    resets the lane's task and begins an episode; ``step()`` runs the running lanes until at
    least one episode ends and returns those lanes as (lane, end, failed, steps, trace rows or
    None), with the lane's ``sim`` and ``term_sums`` holding the episode's final values."""

    path = "fused"

    def __init__(self, cfg: Config, n_lanes: int, mu0: float | None = None,
                 extreme_reward: float = math.inf):
        if n_lanes < 1:
            raise ConfigError(f"lanes = {n_lanes} must be >= 1.")
        self.lanes = [FusedTrainer(cfg, mu0=mu0, extreme_reward=extreme_reward)
                      for _ in range(n_lanes)]
        first = self.lanes[0]
        self.cfg = first.cfg
        self.n_actions = first.n_actions
        self.max_steps = first.max_steps
        self.extreme_reward = first.extreme_reward
        self.grid_min, self.grid_step = first.grid_min, first.grid_step
        lo = first.sim.loco
        n = n_lanes
        self.locos = np.zeros((n, lo.state.size))
        self.adh = np.zeros(n, lo.adh.dtype)
        self.episode = Episode(np.zeros((n, first.sim.obs.size)), np.zeros(n, EPISODE_DTYPE),
                               np.zeros((n, rw.N_TERMS)))
        self.table = Table(np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0), np.int64),
                           np.zeros((0, 0)), np.zeros((n, 4), np.uint64))
        self.n_states = 0  # lane k: rows k * n_states to (k + 1) * n_states of the table
        self.status = np.zeros(n, RUN_DTYPE)  # lane k's episode: settings, progress, result
        self.status["max_steps"] = self.max_steps
        self.out = Outputs(np.zeros((n, rw.N_TERMS)),
                           np.zeros((n * self.max_steps, N_TRACE)))  # lane k: rows k * max_steps
        self._scratch = LaneScratch(np.zeros(n, np.int64), np.zeros(n), np.zeros(n),
                                    np.ones(n, np.bool_), lane_scratch())
        self.agents: list = [None] * n
        self._live = np.zeros(n, np.bool_)  # started and not yet returned by step()
        self._learning: tuple[float, float, bool] | None = None
        self._learner = np.zeros((), LEARNER_DTYPE)

    def adopt(self, lane: int, agent) -> None:
        """Lane ``lane`` trains ``agent`` from now on: its arrays become views of the lane's."""
        if not 0 <= lane < len(self.lanes):
            raise ConfigError(f"lane {lane} is not one of 0..{len(self.lanes) - 1}.")
        _check_agent(agent, self.n_actions)
        learning = (float(agent.alpha), float(agent.gamma), bool(agent.bootstrap_on_terminal))
        if self._learning is not None and learning != self._learning:
            raise ConfigError(f"lane {lane}: alpha, gamma and bootstrap_on_terminal "
                              f"{learning} differ from the other lanes' {self._learning}; "
                              "lanes share them.")
        self._learning = learning
        self._learner = learner_params(agent, True, self.extreme_reward, self.grid_min,
                                       self.grid_step)
        if self.n_states != agent.q.shape[0]:
            n, ns = len(self.lanes), agent.q.shape[0]
            self.n_states = ns
            q = np.zeros((n * ns, agent.q.shape[1]))
            self.table = Table(q, np.zeros((n * ns, agent.tmax.shape[1])),
                               np.zeros((n * ns, agent.tcnt.shape[1]), np.int64),
                               np.zeros_like(q), self.table.rng)
        tb = self.table
        rows = slice(lane * self.n_states, (lane + 1) * self.n_states)
        tb.q[rows] = agent.q
        tb.tmax[rows] = agent.tmax
        tb.tcnt[rows] = agent.tcnt
        tb.rng[lane] = agent.rng
        agent.q, agent.tmax, agent.tcnt = tb.q[rows], tb.tmax[rows], tb.tcnt[rows]
        agent.rng = tb.rng[lane]
        self.agents[lane] = agent

    def start(self, lane: int, env_rng: np.random.Generator, epsilon: float,
              capture: bool = False, max_steps: int | None = None) -> None:
        """Reset lane ``lane``'s task from ``env_rng`` and begin an episode (at most
        ``max_steps`` steps; None: the task's run time)."""
        agent = self.agents[lane]
        if agent is None:
            raise ConfigError(f"lane {lane} has no agent; adopt one first.")
        sim = self.lanes[lane].sim
        status = self.status[lane]
        status["state"] = sim.reset(env_rng)
        self.locos[lane] = sim.loco.state
        self.adh[lane] = sim.loco.adh[0]
        self.episode.obs[lane] = sim.obs
        self.episode.ep[lane] = sim.ep
        self.episode.terms[lane] = sim.terms
        status["epsilon"] = float(epsilon)
        status["capture"] = bool(capture)
        status["max_steps"] = (self.max_steps if max_steps is None
                               else min(int(max_steps), self.max_steps))
        status["steps"] = 0
        status["running"] = True
        self._live[lane] = True

    def step(self) -> list[tuple[int, int, bool, int, np.ndarray | None]]:
        """Run the started lanes until at least one episode ends; [] if none is running."""
        if not self._live.any():
            return []
        first = self.lanes[0].sim  # its physics parameters, track and task serve every lane
        lo = first.loco
        fused_lanes(physics_of(lo, self.locos, self.adh), first.task, self.episode,
                    self._learner, self.table, self.status, self.out, self._scratch)
        done = []
        for lane_ in np.flatnonzero(self._live & ~self.status["running"]):
            lane = int(lane_)
            self._live[lane] = False
            trainer = self.lanes[lane]
            sim = trainer.sim
            sim.loco.state[:] = self.locos[lane]
            sim.obs[:] = self.episode.obs[lane]
            sim.ep[...] = self.episode.ep[lane]
            sim.terms[:] = self.episode.terms[lane]
            trainer.term_sums[:] = self.out.term_sums[lane]
            st_ = sim.loco.state
            sim.time_s, sim.position_m, sim.speed_mps = (float(st_[S_T]), float(st_[S_X]),
                                                         float(st_[S_V]))
            status = self.status[lane]
            steps = int(status["steps"])
            t0 = lane * self.max_steps
            rows = self.out.trace[t0:t0 + steps].copy() if status["capture"] else None
            done.append((lane, int(status["end"]), bool(status["failed"]), steps, rows))
        return done

    def close(self) -> None:
        for trainer in self.lanes:
            trainer.close()
