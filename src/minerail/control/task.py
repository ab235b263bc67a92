"""One step of the paper's control task, compiled: smoothing, physics, obstacle, state, reward,
episode end. The Gymnasium environment and the fused trainer both call :func:`task_step`, so
the MDP exists once.

Episode ends (docs/mdp.md, "Episode End"): ``destination`` (state ``to_the_end``), ``rollback``
(x < rollback_m), ``sim_error`` (non-finite physics), ``collision`` (gap <= 0) and, in the
default ``mine`` reading, ``overrun`` (past the destination by more than ``overrun_m``, or at
the buffer stop at the end of the track) and ``reverse`` (reverse travel beyond
``reverse_end_m``). The run time is a truncation that belongs to the environment's
registration (``max_episode_steps``), not to this module; trainers record it as
``time_limit``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from minerail.control import rewards as rw
from minerail.control import states as st
from minerail.control.smoothing import smooth
from minerail.errors import ConfigError
from minerail.physics.dynamics import S_SEC, S_T, S_V, S_X, advance, section_index
from minerail.records import param
from minerail.scenarios.obstacles import gap_ahead, obstacle_step

# every code keeps its number: new ends are appended (time_limit, 5, is what trainers record
# when the run time truncates an episode; the task itself never returns it)
END_NAMES = ("running", "destination", "rollback", "sim_error", "collision", "time_limit",
             "overrun", "reverse")
(END_RUNNING, END_DESTINATION, END_ROLLBACK, END_SIM_ERROR, END_COLLISION, END_TIME_LIMIT,
 END_OVERRUN, END_REVERSE) = range(8)
END_LABELS = END_NAMES
assert (rw._DESTINATION, rw._ROLLBACK, rw._COLLISION, rw._OVERRUN, rw._REVERSE) == (
    END_DESTINATION, END_ROLLBACK, END_COLLISION, END_OVERRUN, END_REVERSE)

READINGS = ("mine", "paper-literal")

# packed task settings
(K_SMOOTH_ON, K_SMOOTH_THR, K_TMIN, K_TMAX, K_ROLLBACK, K_REWARD_FREE, K_OVERRUN_X,
 K_REVERSE_END, K_RUN_TIME) = range(9)
N_TASK = 9

# per-episode accumulators
(
    EP_STEP,
    EP_PREV_TORQUE,
    EP_STATE,
    EP_END,
    EP_RETURN,
    EP_MIN_GAP,  # min over the episode of the gap to an obstacle on the track (inf: none met)
    EP_MET_OBSTACLE,
    EP_COLLISIONS,
    EP_TIME_OVER,
    EP_MAX_OVER,
    EP_PREV_ACC,
    EP_MAX_JERK,
    EP_LAST_GAP,
    EP_V_RECORD,
    EP_PREV_X,  # position after the last step
    EP_REV_DIST,  # distance travelled backwards this episode
    EP_MAX_REV_SPEED,  # largest reverse speed (a positive number)
    EP_OVERRUN,  # largest distance past the destination
    EP_TIME_OVER_ABS,  # time with |v| above the section's limit (either direction)
) = range(19)
N_EPISODE = 19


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
    reading: str = param("mine", doc="the states, reward and ends: 'mine' (forward closing "
                         "speed, no reward for running backwards; the default) or "
                         "'paper-literal' (the first implementation's reading)",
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

    def check_against(self, cfg) -> None:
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

    def destination(self, track) -> float:
        return track.length_m if math.isnan(self.destination_m) else self.destination_m

    def action_grid(self, step_nm: float | None = None) -> np.ndarray:
        step = self.torque_step_nm if step_nm is None else step_nm
        n = int(round((self.torque_max_nm - self.torque_min_nm) / step)) + 1
        return self.torque_min_nm + step * np.arange(n, dtype=np.float64)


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


@dataclass(frozen=True)
class TaskArrays:
    """Everything the compiled task step reads besides the physics, packed."""

    classifier: np.ndarray
    reward: np.ndarray
    task: np.ndarray
    modes: np.ndarray
    destination_m: float

    @classmethod
    def from_config(cls, cfg, smoothing_threshold_nm: float | None = None) -> TaskArrays:
        m: MDPParams = cfg.mdp
        r: RewardParams = cfg.reward
        dest = m.destination(cfg.track)
        c = np.zeros(st.N_CLASSIFIER)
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
        literal = m.reading == "paper-literal"
        c[st.C_LITERAL] = 1.0 if literal else 0.0
        rc = np.zeros(rw.N_REWARD_COEFS)
        rc[rw.RC_SPEED] = r.speed_c
        rc[rw.RC_OVERSPEED] = r.overspeed_c
        rc[rw.RC_GAP] = r.gap_c
        rc[rw.RC_ARRIVAL] = r.arrival
        rc[rw.RC_COLLISION] = r.collision
        rc[rw.RC_ROLLBACK] = r.rollback
        rc[rw.RC_S_SAFE] = m.s_safe_m
        rc[rw.RC_OVERRUN] = r.overrun
        rc[rw.RC_REVERSE_END] = r.reverse_end
        rc[rw.RC_PROGRESS] = r.progress_c
        rc[rw.RC_TIME] = r.time_c
        rc[rw.RC_REVERSE] = r.reverse_c
        rc[rw.RC_DEST] = dest
        rc[rw.RC_LITERAL] = 1.0 if literal else 0.0
        rc[rw.RC_HOLD_ACCEL] = r.hold_accel_mps2
        k = np.zeros(N_TASK)
        k[K_SMOOTH_ON] = 1.0 if m.smoothing else 0.0
        k[K_SMOOTH_THR] = (m.smoothing_threshold_nm if smoothing_threshold_nm is None
                           else smoothing_threshold_nm)
        k[K_TMIN] = m.torque_min_nm
        k[K_TMAX] = m.torque_max_nm
        k[K_ROLLBACK] = m.rollback_m
        k[K_REWARD_FREE] = m.reward_free_steps
        # the literal reading has neither end (the paper lists none)
        k[K_OVERRUN_X] = math.inf if literal else dest + m.overrun_m
        k[K_REVERSE_END] = math.inf if literal else m.reverse_end_m
        k[K_RUN_TIME] = m.run_time_s
        return cls(c, rc, k, rw.SPEED_MODE.copy(), dest)


def new_episode() -> np.ndarray:
    ep = np.zeros(N_EPISODE)
    ep[EP_MIN_GAP] = math.inf
    ep[EP_LAST_GAP] = math.inf
    return ep


@nb.njit(cache=True)
def task_reset(loco, track, obs, ep, cls):
    """Initialise the episode accumulators and return the state index at the start."""
    ep[:] = 0.0
    ep[EP_MIN_GAP] = math.inf
    x = loco[S_X]
    sec = section_index(track, x, int(loco[S_SEC]))
    gap = gap_ahead(obs, x)
    ep[EP_LAST_GAP] = gap
    if math.isfinite(gap):
        ep[EP_MET_OBSTACLE] = 1.0
        ep[EP_MIN_GAP] = gap
    ep[EP_V_RECORD] = loco[S_V]
    ep[EP_PREV_X] = x
    s = st.classify(x, loco[S_V], gap, track, sec, cls)
    ep[EP_STATE] = s
    return s


@nb.njit(cache=True, inline="always")
def task_pre(ep, kp, torque_nm):
    """The torque actually applied this step: clipped to the action range, then smoothed."""
    proposed = min(max(torque_nm, kp[K_TMIN]), kp[K_TMAX])
    if kp[K_SMOOTH_ON] > 0.0:
        return smooth(ep[EP_PREV_TORQUE], proposed, kp[K_SMOOTH_THR])
    return proposed


@nb.njit(cache=True, inline="always")
def task_post(t, x, v, v_record, ok, ctrl_dt, applied, track, sec_hint, obs, ep, cls, rc, kp,
              modes, terms):
    """Everything after the physics of one step, for any backend: obstacle, state, reward,
    episode end and metrics. Returns (state index, reward, end code)."""
    ep[EP_STEP] += 1.0
    ep[EP_PREV_TORQUE] = applied
    ep[EP_V_RECORD] = v_record
    if not ok or not (math.isfinite(x) and math.isfinite(v) and math.isfinite(t)):
        ep[EP_END] = END_SIM_ERROR
        for i in range(terms.shape[0]):
            terms[i] = 0.0
        return int(ep[EP_STATE]), 0.0, END_SIM_ERROR
    obstacle_step(obs, t, ctrl_dt, x)
    gap = gap_ahead(obs, x)
    sec = section_index(track, x, sec_hint)
    state = st.classify(x, v, gap, track, sec, cls)
    x_prev = ep[EP_PREV_X]
    if x < x_prev:
        ep[EP_REV_DIST] += x_prev - x
    if -v > ep[EP_MAX_REV_SPEED]:
        ep[EP_MAX_REV_SPEED] = -v
    past = x - cls[st.C_DEST]
    if past > ep[EP_OVERRUN]:
        ep[EP_OVERRUN] = past
    end = END_RUNNING
    if gap <= 0.0:
        end = END_COLLISION
        ep[EP_COLLISIONS] += 1.0
    elif state == st.TO_THE_END:
        end = END_DESTINATION
    elif x < kp[K_ROLLBACK]:
        end = END_ROLLBACK
    elif x > kp[K_OVERRUN_X]:
        end = END_OVERRUN
    elif ep[EP_REV_DIST] > kp[K_REVERSE_END]:
        end = END_REVERSE
    limit = track[sec].limit
    if ep[EP_STEP] <= kp[K_REWARD_FREE]:
        for i in range(terms.shape[0]):
            terms[i] = 0.0
        r = 0.0
    else:
        r = rw.reward_terms(state, x_prev, x, v_record, v, limit, ep[EP_LAST_GAP], gap, ctrl_dt,
                            end, rc, modes, terms, max(kp[K_RUN_TIME] - t, 0.0))
    if math.isfinite(gap):
        ep[EP_MET_OBSTACLE] = 1.0
        if gap < ep[EP_MIN_GAP]:
            ep[EP_MIN_GAP] = gap
    if v > limit:  # forward overspeed (what the shield guarantees)
        ep[EP_TIME_OVER] += ctrl_dt
        if v - limit > ep[EP_MAX_OVER]:
            ep[EP_MAX_OVER] = v - limit
    if abs(v) > limit:
        ep[EP_TIME_OVER_ABS] += ctrl_dt
    acc = (v - v_record) / ctrl_dt
    if ep[EP_STEP] > 1.0:
        jerk = abs(acc - ep[EP_PREV_ACC]) / ctrl_dt
        if jerk > ep[EP_MAX_JERK]:
            ep[EP_MAX_JERK] = jerk
    ep[EP_PREV_ACC] = acc
    ep[EP_RETURN] += r
    ep[EP_STATE] = state
    ep[EP_END] = end
    ep[EP_LAST_GAP] = gap
    ep[EP_PREV_X] = x
    return state, r, end


@nb.njit(cache=True)
def task_step(loco, p, adh, track, n_sub, dt, obs, ep, cls, rc, kp, modes, torque_nm, brake_nm,
              terms):
    """One control step on the built-in physics. Returns (state, reward, end code, applied)."""
    applied = task_pre(ep, kp, torque_nm)
    v_record = loco[S_V]
    ok = advance(loco, p, adh, track, applied, brake_nm, n_sub, dt)
    state, r, end = task_post(loco[S_T], loco[S_X], loco[S_V], v_record, ok, dt * n_sub, applied,
                              track, int(loco[S_SEC]), obs, ep, cls, rc, kp, modes, terms)
    return state, r, end, applied
