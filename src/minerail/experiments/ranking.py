"""The return's ranking test bench: the scripted drivers of :mod:`minerail.control.scripted`
driven through the Gymnasium environment (docs/mdp.md, "Ranking").

``fast=True`` runs each episode in one compiled loop on the environment's own task
(``env.unwrapped.sim``: after ``env.reset``, the compiled task step ``env.step`` calls), each
step the driver's compiled control law (:func:`~minerail.control.baselines.controller_command`
on the driver's view of the route) and the torque ``env.step`` applies for the action
:func:`~minerail.control.baselines.run_policy` sends: the same rewards and ends as
``run_policy`` through ``env.step`` (tested), about ten times faster."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, cast

import numba as nb
import numpy as np

from minerail.config import Config
from minerail.control.baselines import CP_BAND as CP_BAND_INDEX
from minerail.control.baselines import PIController, controller_command, run_policy
from minerail.control.limits import GRID_FLOOR, grid_action
from minerail.control.scripted import (
    OVERSPEED_MPS,
    OVERSPEED_S,
    SCRIPTED,
    ConstantTorque,
    IgnoreObstacle,
    OverspeedPI,
    Reverser,
    make_scripted,
)
from minerail.control.task import END_NAMES, END_RUNNING, EP_COST, EP_TIME_OVER_ABS, task_step
from minerail.envs import make
from minerail.physics.dynamics import S_T, S_V, S_X, set_reverser

if TYPE_CHECKING:
    from minerail.envs.mine_loco import MineLocoEnv


def scripted_returns(cfg: Config, names=SCRIPTED, seeds=(0, 1, 2, 3), scenario: str | None = None,
                     mu0: float | None = None, observation: str = "paper",
                     action: str = "paper", fast: bool = False) -> dict[str, dict[str, Any]]:
    """Per scripted driver, over the seeded episodes of the environment made from ``cfg``
    (``reset(seed=s)`` for each seed; ``scenario`` fixes the obstacle family): the mean
    return, and per episode the return, the end reason, the time with |v| over the limit and
    the safety cost, and the time and position at the end."""
    out: dict[str, dict[str, Any]] = {}
    env = make(cfg, observation=observation, action=action, mu0=mu0)
    try:
        ep = cast("MineLocoEnv", env.unwrapped).sim.ep
        for name in names:
            policy = make_scripted(name, cfg, mu0)
            if hasattr(policy, "bind"):
                policy.bind(env)
            returns, ends, over, cost, times, pos = [], [], [], [], [], []
            for s in seeds:
                options = {"scenario": scenario} if scenario is not None else None
                res = (_run_fast if fast else run_policy)(env, policy, seed=int(s),
                                                          options=options)
                returns.append(float(res["return"]))
                ends.append(str(res["end_reason"]))
                times.append(float(res["time_s"]))
                pos.append(float(res["position_m"]))
                over.append(float(ep[EP_TIME_OVER_ABS]))
                cost.append(float(ep[EP_COST]))
            out[name] = {"mean_return": sum(returns) / len(returns), "returns": returns,
                         "ends": ends, "time_s": times, "position_m": pos,
                         "time_over_s": over, "cost": cost}
    finally:
        env.close()
    return out


KIND_PI, KIND_CONST, KIND_REVERSER = range(3)


@nb.njit(cache=True)
def _driver_episode(kind, cp, cs, sched, view, p, const_torque, reverse_after_s, ignore_gap,
                    spans, top, band, loco, adh, track, n_sub, dt, task, obs, ep, terms,
                    max_steps, continuous, tmin, tmax, tstep, n_actions):
    """One episode of a scripted driver from the task's reset: (return, steps, end code).
    ``kind``: the PI on the route ``view`` (``cp``, ``cs``, ``sched``; ``ignore_gap``: never
    told of the obstacle; ``spans`` (k, 2), ``top``, ``band``: the overspeed window of
    :class:`~minerail.control.scripted.OverspeedPI` when ``spans`` has a row or ``top`` > 0),
    a constant torque, or the reverser (the PI until ``reverse_after_s``)."""
    e = ep[()]
    total = 0.0
    end = END_RUNNING
    steps = 0
    window = -1.0
    overspeed = spans.shape[0] > 0 or top > 0.0
    while steps < max_steps:
        t, x, v = loco[S_T], loco[S_X], loco[S_V]
        brake = 0.0
        if kind == KIND_CONST:
            torque = const_torque
        elif kind == KIND_REVERSER and t >= reverse_after_s:
            set_reverser(loco, p, -1.0)
            torque = tmin
        else:
            if overspeed:
                if window < 0.0:
                    start = False
                    if spans.shape[0] > 0:
                        for k in range(spans.shape[0]):
                            if spans[k, 0] + 2.0 <= x < spans[k, 1] - 10.0:
                                start = True
                    else:
                        start = v >= top - band - 0.02
                    if start:
                        window = t
                on = window >= 0.0 and t < window + OVERSPEED_S
                cp[CP_BAND_INDEX] = -OVERSPEED_MPS if on else band
            gap = math.inf if ignore_gap else e.last_gap
            torque, brake = controller_command(cp, cs, sched, view, p, x, v, gap)
        torque = min(max(torque, tmin), tmax)
        if continuous:  # action_of, then torque_of
            u = 2.0 * (torque - tmin) / (tmax - tmin) - 1.0
            u = min(max(u, -1.0), 1.0)
            applied = tmin + 0.5 * (u + 1.0) * (tmax - tmin)
        else:
            applied = tmin + grid_action(torque, tmin, tstep, n_actions, GRID_FLOOR) * tstep
        _, r, end, _ = task_step(loco, p, adh, track, n_sub, dt, task, obs, e, applied,
                                 max(brake, 0.0), terms)
        total += r
        steps += 1
        if end != END_RUNNING:
            break
    return total, steps, end


def _driver_args(policy):
    """The compiled loop's description of a scripted driver (see :func:`_driver_episode`)."""
    none = np.zeros((0, 2))
    if isinstance(policy, ConstantTorque):
        return KIND_CONST, None, policy.torque, 0.0, False, none, 0.0, 0.0
    if isinstance(policy, Reverser):
        return KIND_REVERSER, policy.pi, 0.0, policy.after, False, none, 0.0, 0.0
    if isinstance(policy, IgnoreObstacle):
        return KIND_PI, policy.policy, 0.0, 0.0, True, none, 0.0, 0.0
    if isinstance(policy, OverspeedPI):
        spans = np.array(policy._spans, dtype=np.float64).reshape(-1, 2)
        top = 0.0 if spans.shape[0] else policy._top
        return KIND_PI, policy, 0.0, 0.0, False, spans, top, policy.band
    if isinstance(policy, PIController):
        return KIND_PI, policy, 0.0, 0.0, False, none, 0.0, 0.0
    raise TypeError(f"no compiled path for the driver {policy!r}")


def _run_fast(env, policy, seed: int, options=None) -> dict[str, Any]:
    """:func:`~minerail.control.baselines.run_policy` in one compiled loop (see the module
    docstring): the last step's time and end reason, and the return."""
    base = env.unwrapped
    sim = base.sim
    kind, pi, const, after, ignore, spans, top, band = _driver_args(policy)
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(info)
    if pi is None:
        pi = PIController(base.cfg)  # unused: the arrays the loop's signature takes
    lo = sim.loco
    total, steps, end = _driver_episode(
        kind, pi.cp, pi.cs, pi.sched, pi.track, pi.p, const, after, ignore, spans, top, band,
        lo.state, lo.adh, lo.track_array, lo.n_sub, lo.dt, sim.task, sim.obs, sim.ep, sim.terms,
        base.max_episode_steps, base.continuous_action, base.torque_min_nm, base.torque_max_nm,
        base.torque_step_nm, base.n_actions)
    s = lo.state
    sim.time_s, sim.position_m, sim.speed_mps = float(s[S_T]), float(s[S_X]), float(s[S_V])
    return {"time_s": sim.time_s, "position_m": sim.position_m, "steps": int(steps),
            "return": float(total),
            "end_reason": END_NAMES[end] if end != END_RUNNING else "truncated"}
