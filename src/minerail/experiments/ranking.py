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
from typing import TYPE_CHECKING, Any, NamedTuple, cast

import numba as nb
import numpy as np

from minerail.config import Config, preset_names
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


SEEDS = (0, 1, 2, 3)  # the ranking guarantee's seeds (docs/mdp.md, "Ranking")
FAILURE_ENDS = frozenset({"collision", "overrun", "rollback", "reverse"})
FAMILIES = ("none", "leading", "standing", "mixed")  # paper's other obstacle families


def ranking_cells() -> list[tuple[str, str | None]]:
    """The cells of the ranking guarantee (tests/test_ranking.py, docs/mdp.md "Ranking"): every
    preset but ``paper-literal`` on its own obstacle family (None), and ``paper`` with each of
    the other families."""
    return [(p, None) for p in preset_names() if p != "paper-literal"] + [
        ("paper", f) for f in FAMILIES]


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

# What the compiled loop takes besides the physics' and the task's bundles: records for the
# scalars (0-d structured arrays) and NamedTuples for the arrays (typed once per episode).

# A scripted driver's settings, one record (see _driver_args).
DRIVER_DTYPE = np.dtype([
    ("kind", np.int64),  # KIND_*
    ("const_torque", np.float64),  # KIND_CONST: the torque (Nm)
    ("reverse_after_s", np.float64),  # KIND_REVERSER: the PI until then
    ("ignore_gap", np.bool_),  # the PI is never told of the obstacle
    ("top", np.float64),  # OverspeedPI on a route of one limit: its window opens near it
    ("band", np.float64),  # OverspeedPI: the PI's band outside the window
], align=True)

# The environment's stepping and action space, one record (see _run_fast).
STEPPING_DTYPE = np.dtype([
    ("n_sub", np.int64),  # physics substeps per control step
    ("dt", np.float64),  # the substep (s)
    ("max_steps", np.int64),  # the truncation, in control steps
    ("continuous", np.bool_),  # a continuous action, else an index into the torque grid
    ("torque_min_nm", np.float64),
    ("torque_max_nm", np.float64),
    ("torque_step_nm", np.float64),
    ("n_actions", np.int64),  # the grid's actions
], align=True)


class TaskState(NamedTuple):
    """The task's state the loop steps (``env.unwrapped.sim``'s): the locomotive's state and
    adhesion, the obstacle, the episode's accumulators (a 0-d array of
    :data:`~minerail.control.task.EPISODE_DTYPE`) and the reward terms."""

    loco: np.ndarray
    adh: np.ndarray
    obs: np.ndarray
    ep: np.ndarray
    terms: np.ndarray


class DriverLaw(NamedTuple):
    """The PI's arrays (:class:`~minerail.control.baselines.PIController`'s ``cp``, ``cs``,
    ``sched``, its view of the route and its vehicle bundle) and the overspeed windows of
    :class:`~minerail.control.scripted.OverspeedPI` (``spans``, (k, 2); no row: none)."""

    cp: np.ndarray
    cs: np.ndarray
    sched: np.ndarray
    view: np.ndarray
    p: np.ndarray
    spans: np.ndarray


@nb.njit(cache=True)
def _driver_episode(state, p, track, task, stepping, driver, law):
    """One episode of a scripted driver from the task's reset: (return, steps, end code).
    State: ``state`` (:class:`TaskState`); parameters: ``p``, ``track`` and ``task`` (the
    physics' and the task's bundles) and ``stepping`` (a 0-d array of
    :data:`STEPPING_DTYPE`); the driver: ``driver`` (a 0-d array of :data:`DRIVER_DTYPE`) and
    ``law`` (:class:`DriverLaw`). ``kind``: the PI on the route ``view`` (``cp``, ``cs``,
    ``sched``; ``ignore_gap``: never told of the obstacle; ``spans``, ``top``, ``band``: the
    overspeed window of :class:`~minerail.control.scripted.OverspeedPI` when ``spans`` has a
    row or ``top`` > 0), a constant torque, or the reverser (the PI until
    ``reverse_after_s``)."""
    loco, adh, obs, ep, terms = state
    cp, cs, sched, view, pi_p, spans = law
    d = driver[()]
    st = stepping[()]
    n_sub, dt, max_steps, continuous = st.n_sub, st.dt, st.max_steps, st.continuous
    tmin, tmax, tstep, n_actions = (st.torque_min_nm, st.torque_max_nm, st.torque_step_nm,
                                    st.n_actions)
    kind, top, band = d.kind, d.top, d.band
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
            torque = d.const_torque
        elif kind == KIND_REVERSER and t >= d.reverse_after_s:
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
            gap = math.inf if d.ignore_gap else e.last_gap
            torque, brake = controller_command(cp, cs, sched, view, pi_p, x, v, gap)
        torque = min(max(torque, tmin), tmax)
        if continuous:  # action_of, then torque_of
            u = 2.0 * (torque - tmin) / (tmax - tmin) - 1.0
            u = min(max(u, -1.0), 1.0)
            applied = tmin + 0.5 * (u + 1.0) * (tmax - tmin)
        else:
            applied = tmin + grid_action(torque, tmin, tstep, n_actions, GRID_FLOOR) * tstep
        _, r, end, _ = task_step(state, p, track, n_sub, dt, task, applied, max(brake, 0.0))
        total += r
        steps += 1
        if end != END_RUNNING:
            break
    return total, steps, end


def _driver_args(policy):
    """The compiled loop's description of a scripted driver (see :func:`_driver_episode`): its
    record (a 0-d array of :data:`DRIVER_DTYPE`), the PI it runs (None: none) and its overspeed
    windows (``spans``, (k, 2))."""
    none = np.zeros((0, 2))
    driver = np.zeros((), DRIVER_DTYPE)  # the fields not set below stay 0 and False
    if isinstance(policy, ConstantTorque):
        driver["kind"], driver["const_torque"] = KIND_CONST, policy.torque
        return driver, None, none
    if isinstance(policy, Reverser):
        driver["kind"], driver["reverse_after_s"] = KIND_REVERSER, policy.after
        return driver, policy.pi, none
    if isinstance(policy, IgnoreObstacle):
        driver["kind"], driver["ignore_gap"] = KIND_PI, True
        return driver, policy.policy, none
    if isinstance(policy, OverspeedPI):
        spans = np.array(policy._spans, dtype=np.float64).reshape(-1, 2)
        driver["kind"], driver["band"] = KIND_PI, policy.band
        driver["top"] = 0.0 if spans.shape[0] else policy._top
        return driver, policy, spans
    if isinstance(policy, PIController):
        driver["kind"] = KIND_PI
        return driver, policy, none
    raise TypeError(f"no compiled path for the driver {policy!r}")


def _run_fast(env, policy, seed: int, options=None) -> dict[str, Any]:
    """:func:`~minerail.control.baselines.run_policy` in one compiled loop (see the module
    docstring): the last step's time and end reason, and the return."""
    base = env.unwrapped
    sim = base.sim
    driver, pi, spans = _driver_args(policy)
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(info)
    if pi is None:
        pi = PIController(base.cfg)  # unused: the arrays the loop's signature takes
    lo = sim.loco
    stepping = np.zeros((), STEPPING_DTYPE)
    stepping[()] = (lo.n_sub, lo.dt, base.max_episode_steps, base.continuous_action,
                    base.torque_min_nm, base.torque_max_nm, base.torque_step_nm, base.n_actions)
    total, steps, end = _driver_episode(
        TaskState(lo.state, lo.adh, sim.obs, sim.ep, sim.terms), lo.p, lo.track_array, sim.task,
        stepping, driver, DriverLaw(pi.cp, pi.cs, pi.sched, pi.track, pi.p, spans))
    s = lo.state
    sim.time_s, sim.position_m, sim.speed_mps = float(s[S_T]), float(s[S_X]), float(s[S_V])
    return {"time_s": sim.time_s, "position_m": sim.position_m, "steps": int(steps),
            "return": float(total),
            "end_reason": END_NAMES[end] if end != END_RUNNING else "truncated"}
