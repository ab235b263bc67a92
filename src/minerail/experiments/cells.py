"""The robustness matrix's compiled episode and its cells: one controller (a greedy Q-table, a
classical controller of :mod:`minerail.control.baselines`, or a saved Stable-Baselines3 agent)
at one mu0 on one obstacle family, over seeded scenarios (scenario ``i`` of a family is drawn
from ``default_rng([seed, family, i])`` for every controller, so comparisons are paired),
optionally behind the safety shield.

Used by the matrix job (:mod:`minerail.experiments.matrix`), the greedy evaluations during
training (:mod:`minerail.experiments.greedy`) and the oracle search
(:mod:`minerail.experiments.oracle`); it imports none of them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import numba as nb
import numpy as np

from minerail.agents.qlearning import greedy_action
from minerail.config import Config
from minerail.control.baselines import (
    CONTROLLERS,
    controller_command,
    controller_reset,
)
from minerail.control.limits import GRID_FLOOR, grid_action
from minerail.control.shield import (
    N_COUNTERS,
    counters_dict,
    reset_counters,
    shield_arrays,
    shielded_command,
)
from minerail.control.task import END_LABELS, END_RUNNING, END_TIME_LIMIT, EP_LAST_GAP, task_step
from minerail.errors import ConfigError
from minerail.experiments.fused import Episode, physics_of
from minerail.physics.dynamics import S_T, S_V, S_X

FAMILIES = ("none", "sudden", "leading", "standing")
MU0_DEFAULT = (0.1, 0.2, 0.3, 0.4)
Q_CONTROLLERS = ("q_ieg", "q_linear", "q_ieg+shield", "q_linear+shield", "q_oracle")
CLASSICAL = ("pi", "car_following", "min_time_open_loop", "min_time_tracking")
DEFAULT_CONTROLLERS = (*Q_CONTROLLERS, *CLASSICAL)
VIOLATION_TOL_M = 1e-6  # a gap this close to s_safe counts as kept (floating-point round-off)

MODE_CONTROLLER, MODE_QTABLE = 0, 1

# --- the compiled episode ------------------------------------------------------------------
class Policy(NamedTuple):
    """What chooses the commands: a controller (``mode`` :data:`MODE_CONTROLLER`, its packed
    parameters, state and schedule of :mod:`minerail.control.baselines`) or a greedy Q-table
    (``mode`` :data:`MODE_QTABLE`: the table, its max tree, the generator breaking ties and the
    torque grid)."""

    mode: int
    cp: np.ndarray
    cs: np.ndarray
    sched: np.ndarray
    q: np.ndarray
    tmax: np.ndarray
    tcnt: np.ndarray
    rng: np.ndarray
    grid_min: float
    grid_step: float


class Shield(NamedTuple):
    """The safety shield between the policy and the task: on or off, its packed parameters
    (:func:`minerail.control.shield.shield_arrays`) and its counters."""

    on: bool
    params: np.ndarray
    counters: np.ndarray


@nb.njit(cache=True)
def run_episode(policy, shield, physics, task, episode, start):
    """One episode of ``policy`` (:class:`Policy`), optionally behind ``shield``
    (:class:`Shield`), on ``physics`` (:class:`~minerail.experiments.fused.Physics`) from the
    task's reset: ``task`` a 0-d array of :data:`~minerail.control.task.TASK_DTYPE`,
    ``episode`` the task's :class:`~minerail.experiments.fused.Episode`, ``start`` = (the
    reset's state, the run time in control steps). Returns (end code, steps)."""
    loco, adh, p, track, n_sub, dt = physics
    state, max_steps = start
    obs, ep, terms = episode
    e = ep[()]
    # the rows task_step and the shield take, built once (a tuple of arrays built per step
    # costs a reference count per array each time)
    lane = (loco, adh, obs, e, terms)
    guard = (shield.params, shield.counters)
    end = END_RUNNING
    steps = 0
    qtable = policy.mode == MODE_QTABLE
    n_actions = policy.q.shape[1]
    while steps < max_steps:
        if qtable:
            a = greedy_action(policy.q, policy.tmax, policy.tcnt, state, policy.rng)
            torque = policy.grid_min + policy.grid_step * a
            brake = 0.0
        else:
            torque, brake = controller_command(policy.cp, policy.cs, policy.sched, track, p,
                                               loco[S_X], loco[S_V], e[EP_LAST_GAP])
        if shield.on:
            torque, brake, _ = shielded_command(loco, obs, track, p, adh, guard, torque, brake)
            if qtable:  # on the agent's grid, rounded down (the safe side)
                torque = policy.grid_min + policy.grid_step * grid_action(
                    torque, policy.grid_min, policy.grid_step, n_actions, GRID_FLOOR)
        state, _, end, _ = task_step(lane, p, track, n_sub, dt, task, torque, brake)
        steps += 1
        if end != END_RUNNING:
            break
    if end == END_RUNNING:
        end = END_TIME_LIMIT
    return end, steps


# --- one cell: a controller at one mu0 on one family ---------------------------------------
def scenario_rng(seed: int, family: str, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), FAMILIES.index(family), int(index)])


def run_cell(cfg: Config, controller: str, mu0: float, family: str, scenarios: int,
             seed: int, t_min_s: float, qtable: np.ndarray | None = None,
             progress=None) -> list[dict[str, Any]]:
    """The episodes of one matrix cell on ``cfg``'s task (a job of
    :func:`minerail.experiments.parallel`)."""
    from minerail.agents import prng
    from minerail.agents.qlearning import new_tree, tree_build
    from minerail.analysis.metrics import episode_metrics
    from minerail.control.sim import TaskSim
    from minerail.envs.mine_loco import episode_steps
    from minerail.scenarios.obstacles import KINDS

    sim = TaskSim(cfg, mu0=mu0)
    lo = sim.loco
    shield_on = controller.endswith("+shield")
    base = controller.removesuffix("+shield")
    m = cfg.mdp
    if base in ("q_ieg", "q_linear", "q_oracle"):
        if qtable is None:
            raise ConfigError(f"controller {controller!r} needs a Q-table.")
        mode = MODE_QTABLE
        q = np.ascontiguousarray(qtable, dtype=np.float64)
        tmax, tcnt = new_tree(*q.shape)
        tree_build(q, tmax, tcnt)
        cp = np.zeros(1)
        cs = np.zeros(1)
        sched = np.zeros((1, 3))
        grid_min, grid_step = m.torque_min_nm, m.torque_step_nm
        if q.shape[1] != m.grid.n:
            raise ConfigError(f"the {base} Q-table has {q.shape[1]} actions; the config's grid "
                              f"has {m.grid.n}.")
    else:
        mode = MODE_CONTROLLER
        ctrl = CONTROLLERS[base](cfg, mu0=mu0)
        cp, cs, sched = ctrl.cp, ctrl.cs, ctrl.sched
        q = np.zeros((1, 1))
        tmax, tcnt = new_tree(1, 1)
        grid_min, grid_step = 0.0, 1.0
    sa = shield_arrays(cfg, mu0) if shield_on else np.zeros(1)
    counters = np.zeros(N_COUNTERS)
    max_steps = episode_steps(cfg)
    rows = []
    for i in range(scenarios):
        state0 = sim.reset(scenario_rng(seed, family, i), family, mu0)
        controller_reset(cs)
        reset_counters(counters)
        qrng = prng.seed_state(np.random.SeedSequence([int(seed), 7919, int(i)]))
        policy = Policy(mode, cp, cs, sched, q, tmax, tcnt, qrng, float(grid_min),
                        float(grid_step))
        end, _ = run_episode(policy, Shield(shield_on, sa, counters), physics_of(lo), sim.task,
                             Episode(sim.obs, sim.ep, sim.terms), (state0, max_steps))
        st = lo.state  # the compiled loop stepped the arrays; bring TaskSim's view along
        sim.time_s, sim.position_m, sim.speed_mps = float(st[S_T]), float(st[S_X]), float(st[S_V])
        shield = counters_dict(counters) if shield_on else None
        row = episode_metrics(sim, i, 0.0, int(end), False, np.zeros(sim.terms.shape[0]),
                              shield)
        rows.append(_finish_row(row, controller, mu0, family, i, t_min_s, m.s_safe_m, shield,
                                KINDS))
        if progress is not None:
            progress(1)
    return rows


def _finish_row(row, controller, mu0, family, i, t_min_s, s_safe, shield, kinds):
    row = {k: v for k, v in row.items() if not k.startswith("reward_")}
    row["end_reason"] = END_LABELS[row["end_reason"]]
    row["scenario_kind"] = kinds[row["scenario_kind"]]
    row.pop("epsilon", None)
    row.pop("episode", None)
    out = {"controller": controller, "mu0_cell": float(mu0), "family": family, "scenario": i}
    out.update(row)
    out["t_min_s"] = t_min_s
    out["trip_ratio"] = row["trip_time_s"] / t_min_s if row["destination_reached"] else math.nan
    out["violation"] = bool(row["obstacle_met"] and row["min_gap_m"] < s_safe - VIOLATION_TOL_M)
    out["collision"] = bool(row["collisions"] > 0)
    sh = shield or {}
    for key in ("shield_interventions", "shield_emergencies", "shield_late_unrecoverable"):
        out[key] = int(sh.get(key, 0))
    for key in ("shield_unavoidable", "shield_unavoidable_collision"):
        out[key] = bool(sh.get(key, False))
    return out


def run_sb3_cell(cfg: Config, model_dir: str, mu0: float, family: str, scenarios: int,
                 seed: int, t_min_s: float, progress=None) -> list[dict[str, Any]]:
    """The episodes of one cell for a saved Stable-Baselines3 agent, stepped in lockstep so
    that one network call serves every scenario of the cell."""
    from minerail.experiments.deep import evaluate_batch
    from minerail.scenarios.obstacles import KINDS

    rngs = [scenario_rng(seed, family, i) for i in range(scenarios)]
    results = evaluate_batch(model_dir, cfg, rngs, family, mu0)
    rows = []
    run = json.loads((Path(model_dir) / "manifest.json").read_text())
    # one row per run folder (seeds apart), behind its shield if trained behind it
    name = (f"sb3_{run['algo']}[{Path(model_dir).resolve().name}]"
            + ("+shield" if run.get("shield") else ""))
    for i, (row, shield) in enumerate(results):
        rows.append(_finish_row(row, name, mu0, family, i, t_min_s, cfg.mdp.s_safe_m, shield,
                                KINDS))
    if progress is not None:
        progress(scenarios)
    return rows
