"""One step of the paper's control task, compiled: smoothing, physics, obstacle, state, reward,
episode end. The Gymnasium environment and the fused trainer both call :func:`task_step`, so
the MDP exists once.

Episode ends (docs/mdp.md, "Episode End"): ``destination`` (state ``to_the_end``), ``rollback``
(x < rollback_m), ``sim_error`` (non-finite physics), ``collision`` (gap <= 0) and, in the
default ``objective`` reading and the ``mine`` reading, ``overrun`` (past the destination by
more than ``overrun_m``, or at the buffer stop at the end of the track) and ``reverse``
(reverse travel beyond ``reverse_end_m``). The run time is a truncation that belongs to the
environment (``max_episode_steps``), not to this module; the environment and the trainers
report it as ``truncated``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numba as nb
import numpy as np
from numba import literal_unroll
from numba.core import types
from numba.extending import overload

from minerail.control import rewards as rw
from minerail.control import states as st
from minerail.control.ends import (  # noqa: F401 (re-exported: the task's end codes)
    END_COLLISION,
    END_DESTINATION,
    END_LABELS,
    END_NAMES,
    END_OVERRUN,
    END_REVERSE,
    END_ROLLBACK,
    END_RUNNING,
    END_SIM_ERROR,
    END_TIME_LIMIT,
)
from minerail.control.limits import ActionGrid
from minerail.control.smoothing import smooth
from minerail.errors import ConfigError
from minerail.physics.dynamics import S_SEC, S_T, S_V, S_X, advance, section_index
from minerail.physics.setup import PhysicsSetup
from minerail.records import param
from minerail.scenarios.obstacles import O_SPEED, ScenarioParams, gap_ahead, obstacle_step

READINGS = ("objective", "mine", "paper-literal")

# The task's settings, one record (a 0-d array of TASK_DTYPE; see task_params): the
# classifier's thresholds (control.states, C_*), the reward's coefficients (a record of
# rewards.REWARD_DTYPE), the speed term's mode per state, the action range and smoothing, and
# the episode's ends.
TASK_DTYPE = np.dtype([
    ("classifier", np.float64, (st.N_CLASSIFIER,)),
    ("reward", rw.REWARD_DTYPE),
    ("modes", np.int64, (st.N_STATES,)),
    ("smoothing", np.bool_),
    ("smoothing_threshold_nm", np.float64),
    ("torque_min_nm", np.float64),
    ("torque_max_nm", np.float64),
    ("rollback_m", np.float64),  # the episode ends 'rollback' below it
    ("reward_free_steps", np.int64),
    ("overrun_x_m", np.float64),  # ends 'overrun' beyond it (inf: never)
    ("reverse_end_m", np.float64),  # ends 'reverse' after this much reverse travel (inf: never)
    ("run_time_s", np.float64),
    ("destination_m", np.float64),
])

# The episode's accumulators, one record (EPISODE_DTYPE; a 0-d array for one task, one row per
# lane for several). The EP_* names are its field names: ``ep[EP_MIN_GAP]`` reads a field from
# Python and from compiled code alike.
EPISODE_FIELDS = (
    "step",
    "prev_torque",
    "state",
    "end",
    "return_",
    "min_gap",  # min over the episode of the gap to an obstacle on the track (inf: none met)
    "met_obstacle",
    "collisions",
    "time_over",
    "max_over",
    "prev_acc",
    "max_jerk",
    "last_gap",
    "v_record",
    "prev_x",  # position after the last step
    "rev_dist",  # distance travelled backwards this episode
    "max_rev_speed",  # largest reverse speed (a positive number)
    "overrun",  # largest distance past the destination
    "time_over_abs",  # time with |v| above the section's limit (either direction)
    "phi",  # the objective's shaping potential at the last state (rewards.potential)
    "cost",  # the safety cost summed over the episode (rewards.COST_NAMES)
    "cost_step",  # the safety cost of the last step
    "cost_overspeed",  # the cost's terms summed over the episode ...
    "cost_intrusion",
    "cost_collision",
    "cost_overrun",
    "step_cost_overspeed",  # ... and of the last step
    "step_cost_intrusion",
    "step_cost_collision",
    "step_cost_overrun",
)
EPISODE_DTYPE = np.dtype([(name, np.float64) for name in EPISODE_FIELDS])
(EP_STEP, EP_PREV_TORQUE, EP_STATE, EP_END, EP_RETURN, EP_MIN_GAP, EP_MET_OBSTACLE,
 EP_COLLISIONS, EP_TIME_OVER, EP_MAX_OVER, EP_PREV_ACC, EP_MAX_JERK, EP_LAST_GAP, EP_V_RECORD,
 EP_PREV_X, EP_REV_DIST, EP_MAX_REV_SPEED, EP_OVERRUN, EP_TIME_OVER_ABS, EP_PHI, EP_COST,
 EP_COST_STEP) = EPISODE_FIELDS[:22]
COST_SUM_FIELDS = tuple(f"cost_{name}" for name in rw.COST_NAMES)  # the episode's sums
COST_STEP_FIELDS = tuple(f"step_cost_{name}" for name in rw.COST_NAMES)  # the last step's


class Outcome(NamedTuple):
    """What the physics made of one control step, as :func:`task_post` reads it: the time,
    position and speed at its end, the speed at its start, whether it succeeded, its length,
    the torque applied and a section index near ``x`` to start the search from. Compiled code
    builds one per step (a value: registers after inlining; the trainers' kernels run without
    reference counting and cannot build a record array)."""

    t: float  # time at the end of the step, s
    x: float  # position, m
    v: float  # speed, m/s
    v_record: float  # the speed at the start of the step, m/s
    ok: bool  # the physics succeeded (finite)
    ctrl_dt: float  # the control step, s
    applied: float  # the torque applied (after clipping and smoothing), N m
    sec_hint: int  # a section index near x (0: search from the start)


# The rows the task step reads and writes, as plain tuples (a compiled call types one in C; a
# NamedTuple costs about a microsecond of Python at each call from Python, which only the
# external backend's step pays, for its Outcome):
# - task_post's (obs, ep, terms): the obstacle (scenarios.obstacles, N_OBS), the episode
#   accumulators (a record or 0-d array of EPISODE_DTYPE) and the reward terms of the step
#   (rewards.TERM_NAMES);
# - task_step's lane (loco, adh, obs, ep, terms): the physics state (N_STATE) and the adhesion
#   row before those (envs.vector's LaneRows begin with the same five, a row per lane).


@dataclass(frozen=True)
class MDPParams:
    """Thresholds of the 16-state classifier, the action space and the episode (``[mdp]``)."""

    s_safe_m: float = param(5.0, 0.0, 1000.0, "safety distance to an obstacle (paper: 5 m)")
    max_band_mps: float = param(0.15, 0.0, 5.0, "'max' speed band below the limit")
    plan_decel_mps2: float = param(0.8, 0.05, 10.0, "deceleration of the planning braking curve")
    obstacle_margin_m: float = param(2.0, 0.0, 1000.0, "margin beyond s_safe + braking distance")
    obstacle_stop_speed_mps: float = param(0.05, 0.0, 5.0, "speed counted as stopped at obstacle")
    approach_margin_m: float = param(1.0, 0.0, 1000.0, "margin before a lower limit ahead")
    end_margin_m: float = param(0.5, 0.0, 1000.0, "margin before the destination")
    end_creep_speed_mps: float = param(0.3, 0.0, 5.0, "below it near the end: drive, not brake")
    begin_zone_m: float = param(0.5, 0.0, 1000.0, "the 'begin' state's zone after the start")
    destination_m: float = param(math.nan, 0.0, 1e6, "destination (nan: end of the track)")
    dest_tolerance_m: float = param(0.5, 0.0, 100.0, "arrival tolerance around the destination")
    arrive_speed_mps: float = param(0.05, 0.0, 5.0, "speed counted as stopped at the destination")
    rollback_m: float = param(-0.05, -1000.0, 0.0, "episode ends when x falls below this")
    reading: str = param("objective", doc="the reward, states and ends: 'objective' (what "
                         "the mine pays for, plus potential-based shaping; the default), "
                         "'mine' (the paper's eq. 7 per-state terms, forward closing speed, no "
                         "reward for running backwards; the env's v0) or 'paper-literal' (the "
                         "first implementation's reading)",
                         choices=READINGS)
    overrun_m: float = param(0.5, 0.0, 1000.0, "episode ends 'overrun' this far past the "
                             "destination (mine reading; also at the end of the track)")
    reverse_end_m: float = param(1.0, 0.0, 1000.0, "episode ends 'reverse' after this much "
                                 "reverse travel (mine reading)")
    reward_free_steps: int = param(5, 0, 10000, "steps at the start with reward 0 (paper: 5)")
    smoothing: bool = param(True, doc="action smoothing of Fig. 7b")
    smoothing_threshold_nm: float = param(20.0, 0.0, 1000.0, "largest torque change per step",
                                          lo_open=True)
    torque_min_nm: float = param(-300.0, -1e5, 0.0, "lowest torque action (paper: -300)")
    torque_max_nm: float = param(300.0, 0.0, 1e5, "highest torque action (paper: 300)")
    torque_step_nm: float = param(1.0, 0.0, 1e4, "torque grid spacing (paper: 1 Nm)",
                                  lo_open=True)
    run_time_s: float = param(150.0, 0.01, 1e6, "episode time limit (paper Table 5: 45 s)")
    initial_speed_mps: float = param(0.0, -20.0, 20.0, "speed at reset")
    initial_position_m: float = param(0.0, -1e5, 1e5, "position at reset")

    def check_against(self, cfg: TaskSetup) -> None:
        length = cfg.track.length_m
        if not math.isnan(self.destination_m) and self.destination_m > length:
            raise ConfigError(f"mdp.destination_m = {self.destination_m} lies beyond the end "
                              f"of the track at {length:g} m; allowed [0, {length:g}].")
        span = self.torque_max_nm - self.torque_min_nm
        if span <= 0:
            raise ConfigError("mdp.torque_max_nm must exceed mdp.torque_min_nm.")
        n = span / self.torque_step_nm
        if abs(n - round(n)) > 1e-9:
            raise ConfigError(f"mdp.torque_step_nm = {self.torque_step_nm} must divide the "
                              f"torque range [{self.torque_min_nm}, {self.torque_max_nm}] evenly.")
        tmax = cfg.vehicle.motor_torque_max_nm
        if max(abs(self.torque_min_nm), self.torque_max_nm) > tmax:
            raise ConfigError(f"mdp torque range exceeds vehicle.motor_torque_max_nm = {tmax}.")
        if self.reading == "objective":
            r = cfg.reward
            bound = r.failure_bound(length, max(s.speed_limit_mps for s in cfg.track.sections))
            if not r.failure_cost > bound:
                raise ConfigError(
                    f"reward.failure_cost = {r.failure_cost:g} must exceed {bound:g} "
                    "(arrival_bonus + shaping_distance_c x track length + 2 shaping_speed_c x "
                    "the highest limit), so that every failure ranks below every safe episode; "
                    "raise it or lower those terms.")

    def destination(self, track) -> float:
        return track.length_m if math.isnan(self.destination_m) else self.destination_m

    @property
    def grid(self) -> ActionGrid:
        """The discrete torque grid: ``torque_min_nm`` to ``torque_max_nm`` in steps of
        ``torque_step_nm``."""
        return ActionGrid(float(self.torque_min_nm), float(self.torque_max_nm),
                          float(self.torque_step_nm))

    def action_grid(self, step_nm: float | None = None) -> np.ndarray:
        """The grid's torques (of :attr:`grid`, or with the step ``step_nm``)."""
        g = self.grid if step_nm is None else ActionGrid(
            float(self.torque_min_nm), float(self.torque_max_nm), float(step_nm))
        return g.min_nm + g.step_nm * np.arange(g.n, dtype=np.float64)


@dataclass(frozen=True)
class RewardParams:
    """Coefficients of the named reward terms (``[reward]``), see ``control.rewards``."""

    speed_c: float = param(40.0, 0.0, 1e6, "c of paper eq. 7, per m/s of speed change "
                           "(paper-literal: 10)")
    overspeed_c: float = param(1.0, 0.0, 1e6, "penalty per m/s over the limit, per step")
    gap_c: float = param(2.0, 0.0, 1e6, "penalty per m closed on the obstacle inside s_safe "
                         "(paper-literal: per m inside s_safe per step, 1)")
    arrival: float = param(10.0, 0.0, 1e6, "bonus on reaching the destination "
                           "(paper-literal: 10)")
    collision: float = param(400.0, 0.0, 1e6, "penalty on hitting the obstacle "
                             "(paper-literal: 100)")
    rollback: float = param(400.0, 0.0, 1e6, "penalty on rolling back behind the start "
                            "(paper-literal: 10)")
    overrun: float = param(400.0, 0.0, 1e6, "penalty on running past the destination")
    reverse_end: float = param(400.0, 0.0, 1e6, "penalty on the 'reverse' end")
    progress_c: float = param(1.0, 0.0, 1e6, "reward per metre gained toward the destination")
    time_c: float = param(0.5, 0.0, 1e6, "penalty per second of the episode; a failure "
                         "(collision, rollback, overrun, reverse) also pays it for the run "
                         "time it leaves unused")
    reverse_c: float = param(1.0, 0.0, 1e6, "penalty per m/s of reverse speed, per step")
    hold_accel_mps2: float = param(0.2, 0.0, 100.0, "'hold' states: the speed term is "
                                   "positive below this |acceleration| (mine reading)")
    # the objective reading (docs/mdp.md, "The objective"); the fields above are the eq. 7
    # readings' ('mine', 'paper-literal') and the objective ignores them
    time_cost_per_s: float = param(1.0, 0.0, 1e6, "objective: cost per second of the run")
    overspeed_cost: float = param(20.0, 0.0, 1e6, "objective: cost per m/s over a limit, per "
                                  "second (both directions)")
    overspeed_cost_per_s: float = param(10.0, 0.0, 1e6, "objective: cost per second over a "
                                        "limit once the excess reaches overspeed_ramp_mps "
                                        "(rising linearly from 0 at the limit; 0: off, "
                                        "MineLoco-v1's reward; below 12 the ranking holds, "
                                        "docs/mdp.md)")
    overspeed_ramp_mps: float = param(0.05, 1e-6, 10.0, "objective: the excess at which the "
                                      "per-second overspeed cost is reached")
    arrival_bonus: float = param(10.0, 0.0, 1e6, "objective: bonus on stopping in the "
                                 "arrival zone (every arrival already outranks every "
                                 "non-arrival by the run time it saves; a larger bonus, "
                                 "credited to whichever torque made the last step, is noise "
                                 "to a 16-state table)")
    stop_error_cost_per_m: float = param(10.0, 0.0, 1e6, "objective: cost per metre of "
                                         "stopping error at the arrival")
    failure_cost: float = param(1000.0, 0.0, 1e7, "objective: base cost of a failure "
                                "(collision, overrun, rollback, reverse), which also pays "
                                "time_cost_per_s for the run time it leaves unused")
    impact_cost_per_kj: float = param(20.0, 0.0, 1e6, "objective: cost per kJ of kinetic "
                                      "energy at a collision (closing speed) or an overrun")
    failure_cost_per_m: float = param(100.0, 0.0, 1e6, "objective: cost per metre travelled "
                                      "backwards at a rollback or reverse end")
    shaping_speed_c: float = param(40.0, 0.0, 1e6, "objective shaping: potential per m/s "
                                   "between the speed and the target speed")
    shaping_distance_c: float = param(1.0, 0.0, 1e6, "objective shaping: potential per metre "
                                      "to the destination")

    def failure_bound(self, track_length_m: float, v_max_mps: float) -> float:
        """What a failure's base cost must exceed in the objective reading: the arrival bonus
        plus the largest shaping gain a failure collects (Phi(terminal) = 0)."""
        return (self.arrival_bonus + self.shaping_distance_c * track_length_m
                + 2.0 * self.shaping_speed_c * v_max_mps)


class TaskSetup(PhysicsSetup, Protocol):
    """What the control layer reads of a scenario: the physics' sections
    (:class:`~minerail.physics.setup.PhysicsSetup`) plus the MDP, the reward and the obstacle
    scenario. ``raw`` is the scenario as its tables were written (the obstacle options a reset
    may override); ``replace`` and ``with_track`` give a variant of the same scenario (the
    scripted controllers' views). The task step, :class:`minerail.control.sim.TaskSim`, the
    minimum-time profile, the baselines, the shield and the scripted controllers take one;
    :class:`minerail.config.Config` is one, and the control layer never imports it."""

    @property
    def mdp(self) -> MDPParams: ...

    @property
    def reward(self) -> RewardParams: ...

    @property
    def scenario(self) -> ScenarioParams: ...

    @property
    def raw(self) -> dict[str, Any]: ...

    def replace(self, **overrides: Any) -> TaskSetup: ...

    def with_track(self, track: Mapping[str, Any]) -> TaskSetup: ...


def task_params(cfg: TaskSetup, smoothing_threshold_nm: float | None = None) -> np.ndarray:
    """The task's settings from ``cfg`` (``[mdp]`` and ``[reward]``), one record: a 0-d array
    of :data:`TASK_DTYPE` (an array, so that a compiled call takes it as fast as any array).
    ``smoothing_threshold_nm`` replaces the config's threshold."""
    m: MDPParams = cfg.mdp
    r: RewardParams = cfg.reward
    dest = m.destination(cfg.track)
    literal = m.reading == "paper-literal"
    t = np.zeros((), TASK_DTYPE)
    c = t["classifier"]
    c[st.C_S_SAFE] = m.s_safe_m
    c[st.C_MAX_BAND] = m.max_band_mps
    c[st.C_PLAN_DECEL] = m.plan_decel_mps2
    c[st.C_OBSTACLE_MARGIN] = m.obstacle_margin_m
    c[st.C_OBSTACLE_STOP_SPEED] = m.obstacle_stop_speed_mps
    c[st.C_APPROACH_MARGIN] = m.approach_margin_m
    c[st.C_END_MARGIN] = m.end_margin_m
    c[st.C_END_CREEP_SPEED] = m.end_creep_speed_mps
    c[st.C_BEGIN_ZONE] = m.begin_zone_m
    c[st.C_DEST] = dest
    c[st.C_DEST_TOL] = m.dest_tolerance_m
    c[st.C_ARRIVE_SPEED] = m.arrive_speed_mps
    c[st.C_LITERAL] = 1.0 if literal else 0.0
    rc = t["reward"]
    for name, value in (("speed_c", r.speed_c), ("overspeed_c", r.overspeed_c),
                        ("gap_c", r.gap_c), ("arrival", r.arrival),
                        ("collision", r.collision), ("rollback", r.rollback),
                        ("s_safe_m", m.s_safe_m), ("overrun", r.overrun),
                        ("reverse_end", r.reverse_end), ("progress_c", r.progress_c),
                        ("time_c", r.time_c), ("reverse_c", r.reverse_c),
                        ("destination_m", dest), ("literal", literal),
                        ("hold_accel_mps2", r.hold_accel_mps2),
                        ("objective", m.reading == "objective"),
                        ("time_cost_per_s", r.time_cost_per_s),
                        ("overspeed_cost", r.overspeed_cost),
                        ("overspeed_cost_per_s", r.overspeed_cost_per_s),
                        ("overspeed_ramp_mps", r.overspeed_ramp_mps),
                        ("arrival_bonus", r.arrival_bonus),
                        ("stop_error_cost_per_m", r.stop_error_cost_per_m),
                        ("failure_cost", r.failure_cost),
                        ("impact_cost_per_kj", r.impact_cost_per_kj),
                        ("failure_cost_per_m", r.failure_cost_per_m),
                        ("shaping_speed_c", r.shaping_speed_c),
                        ("shaping_distance_c", r.shaping_distance_c),
                        ("plan_decel_mps2", m.plan_decel_mps2),
                        ("dest_tolerance_m", m.dest_tolerance_m),
                        ("mass_kg", float(cfg.vehicle.bundle(
                            getattr(cfg, "consist", None))[0]["mass"]))):
        rc[name] = value
    t["modes"] = rw.SPEED_MODE
    t["smoothing"] = bool(m.smoothing)
    t["smoothing_threshold_nm"] = (m.smoothing_threshold_nm if smoothing_threshold_nm is None
                                   else smoothing_threshold_nm)
    t["torque_min_nm"] = m.torque_min_nm
    t["torque_max_nm"] = m.torque_max_nm
    t["rollback_m"] = m.rollback_m
    t["reward_free_steps"] = m.reward_free_steps
    # the literal reading has neither end (the paper lists none)
    t["overrun_x_m"] = math.inf if literal else dest + m.overrun_m
    t["reverse_end_m"] = math.inf if literal else m.reverse_end_m
    t["run_time_s"] = m.run_time_s
    t["destination_m"] = dest
    return t


def new_episode() -> np.ndarray:
    """Fresh episode accumulators: a 0-d array of :data:`EPISODE_DTYPE`."""
    ep = np.zeros((), EPISODE_DTYPE)
    ep[EP_MIN_GAP] = math.inf
    ep[EP_LAST_GAP] = math.inf
    return ep


def as_record(x):
    """The record of a 0-d structured array (compiled code; a record is returned as it is)."""
    raise TypeError("as_record is for compiled code only")


@overload(as_record, inline="always")
def _as_record(x):
    if isinstance(x, types.Array):
        return lambda x: x[()]
    return lambda x: x


@nb.njit(cache=True)
def task_reset(loco, track, obs, ep, task):
    """Initialise the episode accumulators ``ep`` and return the state index at the start.
    ``ep`` and ``task`` are records or 0-d arrays of :data:`EPISODE_DTYPE` and
    :data:`TASK_DTYPE`."""
    e = as_record(ep)
    tk = as_record(task)
    for name in literal_unroll(EPISODE_FIELDS):
        e[name] = 0.0
    e.min_gap = math.inf
    x = loco[S_X]
    sec = section_index(track, x, int(loco[S_SEC]))
    gap = gap_ahead(obs, x)
    e.last_gap = gap
    if math.isfinite(gap):
        e.met_obstacle = 1.0
        e.min_gap = gap
    e.v_record = loco[S_V]
    e.prev_x = x
    e.phi = rw.potential(x, loco[S_V], gap, track, sec, tk.reward)
    s = st.classify(x, loco[S_V], gap, track, sec, tk.classifier)
    e.state = s
    return s


@nb.njit(cache=True, inline="always")
def task_pre(ep, task, torque_nm):
    """The torque actually applied this step: clipped to the action range, then smoothed."""
    e = as_record(ep)
    tk = as_record(task)
    proposed = min(max(torque_nm, tk.torque_min_nm), tk.torque_max_nm)
    if tk.smoothing:
        return smooth(e.prev_torque, proposed, tk.smoothing_threshold_nm)
    return proposed


@nb.njit(cache=True, inline="always")
def _zero(terms):
    for i in range(terms.shape[0]):
        terms[i] = 0.0


@nb.njit(cache=True, inline="always")
def _end_code(e, tk, x, state, gap):
    """The episode end a step to position ``x``, state ``state``, gap ``gap`` caused."""
    if gap <= 0.0:
        return END_COLLISION
    if state == st.TO_THE_END:
        return END_DESTINATION
    if x < tk.rollback_m:
        return END_ROLLBACK
    if x > tk.overrun_x_m:
        return END_OVERRUN
    if e.rev_dist > tk.reverse_end_m:
        return END_REVERSE
    return END_RUNNING


@nb.njit(cache=True, inline="always")
def _track_metrics(e, x, v, v_record, gap, limit, ctrl_dt):
    """The episode's safety and comfort metrics after a step (except the reverse travel,
    which the end check reads first)."""
    if math.isfinite(gap):
        e.met_obstacle = 1.0
        if gap < e.min_gap:
            e.min_gap = gap
    if v > limit:  # forward overspeed (what the shield guarantees)
        e.time_over += ctrl_dt
        if v - limit > e.max_over:
            e.max_over = v - limit
    if abs(v) > limit:
        e.time_over_abs += ctrl_dt
    acc = (v - v_record) / ctrl_dt
    if e.step > 1.0:
        jerk = abs(acc - e.prev_acc) / ctrl_dt
        if jerk > e.max_jerk:
            e.max_jerk = jerk
    e.prev_acc = acc


@nb.njit(cache=True, inline="always")
def _step_costs(e, overspeed, intrusion, collision, overrun):
    """Record a step's safety cost terms (rewards.COST_NAMES) and add them to the episode's."""
    e.step_cost_overspeed = overspeed
    e.step_cost_intrusion = intrusion
    e.step_cost_collision = collision
    e.step_cost_overrun = overrun
    e.cost_overspeed += overspeed
    e.cost_intrusion += intrusion
    e.cost_collision += collision
    e.cost_overrun += overrun
    c = overspeed + intrusion + collision + overrun
    e.cost_step = c
    e.cost += c


@nb.njit(cache=True, inline="always")
def task_post(outcome, track, task, rows):
    """Everything after the physics of one step, for any backend: obstacle, state, reward,
    episode end and metrics. ``outcome``: the step's :class:`Outcome`; ``track``: the track's
    bundle; ``task``: a record or 0-d array of :data:`TASK_DTYPE`; ``rows``: (``obs``, ``ep``,
    ``terms``), the obstacle, the episode accumulators (a record or 0-d array of
    :data:`EPISODE_DTYPE`) and the reward terms, all updated. Returns (state index, reward, end
    code)."""
    t, x, v, v_record, ok = outcome.t, outcome.x, outcome.v, outcome.v_record, outcome.ok
    ctrl_dt, applied, sec_hint = outcome.ctrl_dt, outcome.applied, outcome.sec_hint
    obs, ep, terms = rows
    e = as_record(ep)
    tk = as_record(task)
    e.step += 1.0
    e.prev_torque = applied
    e.v_record = v_record
    if not ok or not (math.isfinite(x) and math.isfinite(v) and math.isfinite(t)):
        e.end = END_SIM_ERROR
        _zero(terms)
        _step_costs(e, 0.0, 0.0, 0.0, 0.0)
        return int(e.state), 0.0, END_SIM_ERROR
    obstacle_step(obs, t, ctrl_dt, x)
    gap = gap_ahead(obs, x)
    sec = section_index(track, x, sec_hint)
    state = st.classify(x, v, gap, track, sec, tk.classifier)
    x_prev = e.prev_x
    if x < x_prev:
        e.rev_dist += x_prev - x
    if -v > e.max_rev_speed:
        e.max_rev_speed = -v
    past = x - tk.destination_m
    if past > e.overrun:
        e.overrun = past
    end = _end_code(e, tk, x, state, gap)
    if end == END_COLLISION:
        e.collisions += 1.0
    limit = track[sec].limit
    rc = tk.reward
    closing = v - obs[O_SPEED] if math.isfinite(gap) else v
    step = rw.Step(x_prev, x, v_record, v, e.last_gap, gap, limit, ctrl_dt, end,
                   max(tk.run_time_s - t, 0.0), max(closing, 0.0), e.rev_dist)
    if rc.objective:
        phi = rw.potential(x, v, gap, track, sec, rc)
        r = rw.objective_terms(step, rw.Phi(e.phi, phi), rc, terms)
        e.phi = phi
    elif e.step <= tk.reward_free_steps:
        _zero(terms)
        r = 0.0
    else:
        r = rw.reward_terms(state, step, rc, tk.modes, terms)
    # the safety cost (every reading): overspeed excess x dt, metres closed on the obstacle
    # inside s_safe, the collision, the overrun
    over = abs(v) - limit
    intrusion = 0.0
    if gap < rc.s_safe_m and math.isfinite(e.last_gap) and gap < e.last_gap:
        intrusion = e.last_gap - gap
    _step_costs(e, over * ctrl_dt if over > 0.0 else 0.0, intrusion,
                1.0 if end == END_COLLISION else 0.0, 1.0 if end == END_OVERRUN else 0.0)
    _track_metrics(e, x, v, v_record, gap, limit, ctrl_dt)
    e.return_ += r
    e.state = state
    e.end = end
    e.last_gap = gap
    e.prev_x = x
    return state, r, end


@nb.njit(cache=True)
def task_step(lane, p, track, n_sub, dt, task, torque_nm, brake_nm):
    """One control step on the built-in physics at the commanded ``torque_nm`` and
    ``brake_nm``. ``lane``: (``loco``, ``adh``, ``obs``, ``ep``, ``terms``), the physics state,
    the adhesion row, the obstacle, the episode accumulators (a record or 0-d array of
    :data:`EPISODE_DTYPE`) and the reward terms, all updated; ``p``, ``track``, ``n_sub``,
    ``dt``: the vehicle and track bundles, the physics substeps and substep; ``task``: a record
    or 0-d array of :data:`TASK_DTYPE`. A compiled loop builds the lane once, before it: a tuple
    of arrays built at every step costs a reference count per array each time (some 3 % of a
    control step, measured). The command stays two numbers: a tuple of floats costs a call from
    Python typing time at every step. Returns (state, reward, end code, applied)."""
    loco, adh, obs, ep, terms = lane
    e = as_record(ep)
    tk = as_record(task)
    applied = task_pre(e, tk, torque_nm)
    v_record = loco[S_V]
    ok = advance(loco, p, adh, track, applied, brake_nm, n_sub, dt)
    state, r, end = task_post(Outcome(loco[S_T], loco[S_X], loco[S_V], v_record, ok, dt * n_sub,
                                      applied, int(loco[S_SEC])), track, tk, (obs, e, terms))
    return state, r, end, applied
