"""The fused trainer: a whole episode of the paper's MDP in one compiled call.

Per episode, Python resets the task through :meth:`TaskSim.reset` with the scenario generator
(so the scenario draws are exactly those the environment would make), then
:func:`fused_episode` runs every step without returning to Python: epsilon-greedy selection
(the same compiled function and generator as :class:`~minerail.agents.qlearning.QLearningAgent`),
:func:`~minerail.control.task.task_step` (smoothing, physics, obstacle, state, reward, episode
end: the environment's own step), the Q update with the action actually applied, the reward-term
sums, the optional trace, and truncation at the run time. Nothing is allocated per step.

An episode whose simulation failed (``sim_error``), or whose reward is non-finite or beyond
``extreme_reward``, ends at once, is recorded as failed, and its Q updates are rolled back to
the table at the episode's start (Algorithm 2's elimination of extreme values).
"""

from __future__ import annotations

import math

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
    EP_LAST_GAP,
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


@nb.njit(cache=True)
def applied_action_index(applied_nm, grid_min, grid_step, n_actions):
    """The grid action nearest to the torque actually applied (smoothing may move it)."""
    return grid_action(applied_nm, grid_min, grid_step, n_actions, GRID_HALF_UP)


@nb.njit(cache=True, inline="always")
def _act(q, tmax, tcnt, state, epsilon, rng, ep, kp, grid_min, grid_step):
    """The step's action: epsilon-greedy on the grid, then the torque the task applies."""
    a = select_action(q, tmax, tcnt, state, epsilon, rng)
    proposed = grid_min + grid_step * a
    return proposed, task_pre(ep, kp, proposed)


@nb.njit(cache=True, inline="always")
def _post(t, x, v, sec_hint, v_record, ok, ctrl_dt, applied, track, obs, ep, cls, rc, kp, modes,
          terms, term_sums, sums_row, grid_min, grid_step, n_actions):
    """After the physics of a step that ended at time ``t``, position ``x``, speed ``v``: the
    task's obstacle, state, reward and end (:func:`task_post`, as in :func:`task_step`), the
    reward-term sums (row ``sums_row`` of ``term_sums``) and the grid action applied.
    Returns (next state, reward, end code, applied action)."""
    s_next, r, end = task_post(t, x, v, v_record, ok, ctrl_dt, applied, track, sec_hint, obs, ep,
                               cls, rc, kp, modes, terms)
    for k in range(terms.shape[0]):
        term_sums[sums_row, k] += terms[k]
    return s_next, r, end, applied_action_index(applied, grid_min, grid_step, n_actions)


@nb.njit(cache=True, inline="always")
def _record(trace, row, step, t, x, v, applied, proposed, ai, s_next, r, gap):
    """Row ``row`` of the trace: step ``step`` (from 0)."""
    trace[row, TR_STEP] = step + 1
    trace[row, TR_TIME] = t
    trace[row, TR_POS] = x
    trace[row, TR_SPEED] = v
    trace[row, TR_TORQUE] = applied
    trace[row, TR_PROPOSED] = proposed
    trace[row, TR_ACTION] = ai
    trace[row, TR_STATE] = s_next
    trace[row, TR_REWARD] = r
    trace[row, TR_GAP] = gap


@nb.njit(cache=True, inline="always")
def _learn(q, tmax, tcnt, row0, state, ai, r, s_next, end, alpha, gamma, bootstrap_on_terminal,
           learn, extreme_reward):
    """The step's end: a failed step (the simulation, or a non-finite or extreme reward) ends
    the episode without an update; otherwise the Q update with the action applied. The run's
    Q-table is rows ``row0`` to ``row0 + n_states`` of ``q`` (and of its max tree), so that
    lanes need no array views per step. Returns (end code, failed)."""
    if end == END_SIM_ERROR or not math.isfinite(r) or abs(r) > extreme_reward:
        return END_SIM_ERROR, True
    if learn:
        q_update(q, tmax, tcnt, row0 + state, ai, r, row0 + s_next, alpha, gamma,
                 bootstrap_on_terminal or end == END_RUNNING)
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
def fused_episode(loco, p, adh, track, n_sub, dt, obs, ep, cls, rc, kp, modes, terms,
                  q, tmax, tcnt, q_start, rng, epsilon, alpha, gamma, bootstrap_on_terminal, learn,
                  state, max_steps, grid_min, grid_step, extreme_reward, term_sums, trace,
                  capture):
    """Run one episode from ``state`` (after the task's reset). Returns (steps, end, failed)."""
    if learn:
        _copy(q_start, q)
    for k in range(term_sums.shape[1]):
        term_sums[0, k] = 0.0
    end = END_RUNNING
    failed = False
    steps = 0
    ctrl_dt = dt * n_sub
    while steps < max_steps:
        proposed, applied = _act(q, tmax, tcnt, state, epsilon, rng, ep, kp, grid_min, grid_step)
        v_record = loco[S_V]
        ok = advance(loco, p, adh, track, applied, 0.0, n_sub, dt)
        s_next, r, end, ai = _post(loco[S_T], loco[S_X], loco[S_V], int(loco[S_SEC]), v_record,
                                   ok, ctrl_dt, applied, track, obs, ep, cls, rc, kp, modes,
                                   terms, term_sums, 0, grid_min, grid_step, q.shape[1])
        if capture:
            _record(trace, steps, steps, loco[S_T], loco[S_X], loco[S_V], applied, proposed, ai,
                    s_next, r, ep[EP_LAST_GAP])
        end, failed = _learn(q, tmax, tcnt, 0, state, ai, r, s_next, end, alpha, gamma,
                             bootstrap_on_terminal, learn, extreme_reward)
        state = s_next
        steps += 1
        if end != END_RUNNING:
            break
    return steps, _close(q, tmax, tcnt, q_start, end, failed, learn), failed


@nb.njit(cache=True, _nrt=False)
def fused_lanes(locos, p, adh, track, n_sub, dt, obs, ep, cls, rc, kp, modes, terms, q, tmax,
                tcnt, q_start, rng, epsilon, alpha, gamma, bootstrap_on_terminal, learn, state,
                max_steps, grid_min, grid_step, extreme_reward, term_sums, trace, capture,
                running, steps, end, failed, rows, proposed, torques, brakes, v_record, ok,
                scratch):
    """:func:`fused_episode` for every lane ``k`` with ``running[k]``, all stepped together: the
    physics of the running lanes is one :func:`~minerail.physics.dynamics.advance_rows` step
    per control step (vectorised across lanes, byte for byte :func:`advance` on each).

    Lane ``k`` owns row ``k`` of ``locos``, ``adh``, ``obs``, ``ep``, ``terms``, ``rng`` and
    ``term_sums``, rows ``k * n_states`` to ``(k + 1) * n_states`` of ``q``, ``tmax``,
    ``tcnt`` and ``q_start`` (``n_states = q.shape[0] // len(locos)``), rows ``k * T`` to
    ``(k + 1) * T`` of ``trace`` (``T = trace.shape[0] // len(locos)``), and entry ``k`` of
    ``epsilon``, ``state``, ``max_steps``, ``capture``, ``steps``, ``end``, ``failed``. A lane
    starts an episode with ``steps[k] = 0`` after the task's reset. ``rows``, ``proposed``,
    ``torques``, ``brakes`` (zeros), ``v_record`` and ``ok`` are scratch, one entry per lane,
    and ``scratch`` the physics' (:func:`~minerail.physics.dynamics.lane_scratch`). Compiled
    without reference counting (it allocates nothing): the per-lane row views would otherwise
    cost more than the learning.

    Returns the number of lanes whose episode ended in this call (their ``running[k]``
    cleared, ``end[k]``, ``failed[k]`` and ``steps[k]`` final): it returns as soon as one has,
    or at once if none is running. The other lanes pause mid-episode and continue on the next
    call exactly where they were."""
    n_lanes = locos.shape[0]
    n_states = q.shape[0] // n_lanes
    trace_len = trace.shape[0] // n_lanes
    ctrl_dt = dt * n_sub
    for k in range(n_lanes):
        if running[k] and steps[k] == 0:
            r0 = k * n_states
            if learn:
                _copy(q_start[r0:r0 + n_states], q[r0:r0 + n_states])
            for i in range(term_sums.shape[1]):
                term_sums[k, i] = 0.0
            end[k] = END_RUNNING
            failed[k] = False
    finished = 0
    while True:
        n_rows = 0
        for k in range(n_lanes):
            if running[k]:
                if steps[k] >= max_steps[k]:  # the run time truncates the episode
                    running[k] = False
                    end[k] = END_TIME_LIMIT
                    finished += 1
                else:
                    rows[n_rows] = k
                    n_rows += 1
        if finished > 0 or n_rows == 0:
            return finished
        for i in range(n_rows):
            k = rows[i]
            proposed[k], torques[k] = _act(q, tmax, tcnt, k * n_states + state[k], epsilon[k],
                                           rng[k], ep[k], kp, grid_min, grid_step)
            v_record[k] = locos[k, S_V]
        integrate_rows(locos, p, adh, track, torques, brakes, rows, n_rows, n_sub, dt, ok,
                       scratch)
        for i in range(n_rows):
            k = rows[i]
            r0 = k * n_states
            t, x, v = locos[k, S_T], locos[k, S_X], locos[k, S_V]
            s_next, r, e, ai = _post(t, x, v, int(locos[k, S_SEC]), v_record[k], ok[k], ctrl_dt,
                                     torques[k], track, obs[k], ep[k], cls, rc, kp, modes,
                                     terms[k], term_sums, k, grid_min, grid_step, q.shape[1])
            if capture[k]:
                _record(trace, k * trace_len + steps[k], steps[k], t, x, v, torques[k],
                        proposed[k], ai, s_next, r, ep[k, EP_LAST_GAP])
            e, f = _learn(q, tmax, tcnt, r0, state[k], ai, r, s_next, e, alpha, gamma,
                          bootstrap_on_terminal, learn, extreme_reward)
            state[k] = s_next
            steps[k] += 1
            if e != END_RUNNING:
                running[k] = False
                failed[k] = f
                end[k] = _close(q[r0:r0 + n_states], tmax[r0:r0 + n_states],
                                tcnt[r0:r0 + n_states], q_start[r0:r0 + n_states], e, f, learn)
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
        self.n_actions = int(self.env.action_space.n)
        self.max_steps = int(self.env.max_episode_steps)
        self.extreme_reward = float(extreme_reward)
        self.trace = np.zeros((self.max_steps, N_TRACE))
        self.term_sums = np.zeros(rw.N_TERMS)
        self._term_sums_2d = self.term_sums.reshape(1, -1)  # the kernel's layout, same memory
        self.shield_summary = None  # the fused path runs without the shield
        self._q_start = np.zeros((0, 0))

    def run(self, agent, env_rng: np.random.Generator, epsilon: float, learn: bool = True,
            capture: bool = False, scenario=None, mu0: float | None = None,
            max_steps: int | None = None):
        """One episode. Returns (end code, failed, steps, trace rows or None)."""
        _check_agent(agent, self.n_actions)
        sim = self.sim
        state = sim.reset(env_rng, scenario, mu0)
        if self._q_start.shape != agent.q.shape:
            self._q_start = np.empty_like(agent.q)
        limit = self.max_steps if max_steps is None else min(int(max_steps), self.max_steps)
        lo, t = sim.loco, sim.task
        steps, end, failed = fused_episode(
            lo.state, lo.p, lo.adh, lo.track_array, lo.n_sub, lo.dt, sim.obs, sim.ep,
            t.classifier, t.reward, t.task, t.modes, sim.terms,
            agent.q, agent.tmax, agent.tcnt, self._q_start, agent.rng, float(epsilon),
            float(agent.alpha), float(agent.gamma),
            bool(agent.bootstrap_on_terminal), learn, state, limit,
            self.grid_min, self.grid_step, self.extreme_reward, self._term_sums_2d, self.trace,
            capture)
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
        self.obs = np.zeros((n, first.sim.obs.size))
        self.ep = np.zeros((n, first.sim.ep.size))
        self.terms = np.zeros((n, rw.N_TERMS))
        self.term_sums = np.zeros((n, rw.N_TERMS))
        self.q = np.zeros((0, 0))  # lane k: rows k * n_states to (k + 1) * n_states
        self.tmax = np.zeros((0, 0))
        self.tcnt = np.zeros((0, 0), np.int64)
        self.q_start = np.zeros((0, 0))
        self.n_states = 0
        self.rng = np.zeros((n, 4), np.uint64)
        self.epsilon = np.zeros(n)
        self.state = np.zeros(n, np.int64)
        self.limit = np.full(n, self.max_steps, np.int64)
        self.capture = np.zeros(n, np.bool_)
        self.running = np.zeros(n, np.bool_)
        self.steps = np.zeros(n, np.int64)
        self.end = np.zeros(n, np.int64)
        self.failed = np.zeros(n, np.bool_)
        self._rows = np.zeros(n, np.int64)
        self._proposed = np.zeros(n)
        self._torques = np.zeros(n)
        self._brakes = np.zeros(n)
        self._v_record = np.zeros(n)
        self._ok = np.ones(n, np.bool_)
        self._scratch = lane_scratch()
        self.trace = np.zeros((n * self.max_steps, N_TRACE))  # lane k: rows k * max_steps...
        self.agents: list = [None] * n
        self._live = np.zeros(n, np.bool_)  # started and not yet returned by step()
        self._learning: tuple[float, float, bool] | None = None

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
        if self.n_states != agent.q.shape[0]:
            n, ns = len(self.lanes), agent.q.shape[0]
            self.n_states = ns
            self.q = np.zeros((n * ns, agent.q.shape[1]))
            self.q_start = np.zeros_like(self.q)
            self.tmax = np.zeros((n * ns, agent.tmax.shape[1]))
            self.tcnt = np.zeros((n * ns, agent.tcnt.shape[1]), np.int64)
        rows = slice(lane * self.n_states, (lane + 1) * self.n_states)
        self.q[rows] = agent.q
        self.tmax[rows] = agent.tmax
        self.tcnt[rows] = agent.tcnt
        self.rng[lane] = agent.rng
        agent.q, agent.tmax, agent.tcnt = self.q[rows], self.tmax[rows], self.tcnt[rows]
        agent.rng = self.rng[lane]
        self.agents[lane] = agent

    def start(self, lane: int, env_rng: np.random.Generator, epsilon: float,
              capture: bool = False, max_steps: int | None = None) -> None:
        """Reset lane ``lane``'s task from ``env_rng`` and begin an episode (at most
        ``max_steps`` steps; None: the task's run time)."""
        agent = self.agents[lane]
        if agent is None:
            raise ConfigError(f"lane {lane} has no agent; adopt one first.")
        sim = self.lanes[lane].sim
        self.state[lane] = sim.reset(env_rng)
        self.locos[lane] = sim.loco.state
        self.adh[lane] = sim.loco.adh[0]
        self.obs[lane] = sim.obs
        self.ep[lane] = sim.ep
        self.terms[lane] = sim.terms
        self.epsilon[lane] = float(epsilon)
        self.capture[lane] = bool(capture)
        self.limit[lane] = (self.max_steps if max_steps is None
                            else min(int(max_steps), self.max_steps))
        self.steps[lane] = 0
        self.running[lane] = True
        self._live[lane] = True

    def step(self) -> list[tuple[int, int, bool, int, np.ndarray | None]]:
        """Run the started lanes until at least one episode ends; [] if none is running."""
        if not self._live.any():
            return []
        a = self._learning
        lo, t = self.lanes[0].sim.loco, self.lanes[0].sim.task  # shared by every lane
        fused_lanes(
            self.locos, lo.p, self.adh, lo.track_array, lo.n_sub, lo.dt, self.obs, self.ep,
            t.classifier, t.reward, t.task, t.modes, self.terms, self.q, self.tmax, self.tcnt,
            self.q_start, self.rng, self.epsilon, a[0], a[1], a[2], True, self.state,
            self.limit, self.grid_min, self.grid_step, self.extreme_reward, self.term_sums,
            self.trace, self.capture, self.running, self.steps, self.end, self.failed,
            self._rows, self._proposed, self._torques, self._brakes, self._v_record, self._ok,
            self._scratch)
        done = []
        for lane in np.flatnonzero(self._live & ~self.running):
            lane = int(lane)
            self._live[lane] = False
            trainer = self.lanes[lane]
            sim = trainer.sim
            sim.loco.state[:] = self.locos[lane]
            sim.obs[:] = self.obs[lane]
            sim.ep[:] = self.ep[lane]
            sim.terms[:] = self.terms[lane]
            trainer.term_sums[:] = self.term_sums[lane]
            st_ = sim.loco.state
            sim.time_s, sim.position_m, sim.speed_mps = (float(st_[S_T]), float(st_[S_X]),
                                                         float(st_[S_V]))
            steps = int(self.steps[lane])
            t0 = lane * self.max_steps
            rows = self.trace[t0:t0 + steps].copy() if self.capture[lane] else None
            done.append((lane, int(self.end[lane]), bool(self.failed[lane]), steps, rows))
        return done

    def close(self) -> None:
        for trainer in self.lanes:
            trainer.close()
