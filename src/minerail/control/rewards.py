"""The reward (paper eq. 7) as named terms, in two readings (``[mdp] reading``).

The default reading, ``"mine"`` (docs/mdp.md, "Two readings"):

``speed``      the paper's per-state term on the speed change dv = v - v_record: where speeding
               up is wanted (``ACCELERATE``) +c dv; where slowing down is wanted
               (``DECELERATE``) +c (|v_record| - |v|), so only a smaller speed in either
               direction pays, never speeding up backwards; where the speed should stay
               (``HOLD``) c (hold_accel dt - |dv|): positive while the speed changes by less
               than ``hold_accel_mps2`` (so that holding is worth more than doing nothing
               else, and a table started at zero prefers what held the speed), negative
               otherwise. See ``SPEED_MODE``.
``overspeed``  -overspeed_c * (|v| - limit of the current section), when positive: the limit
               holds in both directions.
``gap``        -gap_c per metre closed on the obstacle while it is closer than s_safe (backing
               off earns nothing; standing still inside s_safe costs nothing more).
``terminal``   +arrival at the destination; -collision, -rollback (behind the start),
               -overrun (past the destination or at the buffer stop), -reverse (reverse travel
               beyond its limit), each failure also -time_c x the run time it leaves unused.
``progress``   +progress_c per metre gained toward the destination (negative when moving
               away from it, either way).
``time``       -time_c per second: an idle locomotive pays for the time it stands.
``reverse``    -reverse_c * |v| per step while the locomotive runs backwards.

The paper's literal reading, ``"paper-literal"`` (the first implementation): ``speed`` is
-c dv where slowing down is wanted (so speeding up backwards pays), ``overspeed`` counts the
forward speed only, ``HOLD`` is -c |dv|, ``gap`` is -gap_c (s_safe - gap) per step, and the
coefficients of the last three terms are 0 in ``configs/paper-literal.toml``.

All terms are 0 during the first ``reward_free_steps`` steps of an episode (Algorithm 2).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from minerail.control import states as st
from minerail.control.ends import (
    END_COLLISION,
    END_DESTINATION,
    END_OVERRUN,
    END_REVERSE,
    END_ROLLBACK,
)

TERM_NAMES = ("speed", "overspeed", "gap", "terminal", "progress", "time", "reverse")
N_TERMS = len(TERM_NAMES)
R_SPEED, R_OVERSPEED, R_GAP, R_TERMINAL, R_PROGRESS, R_TIME, R_REVERSE = range(N_TERMS)

ACCELERATE, DECELERATE, HOLD, NONE = 1, -1, 0, 2

_MODES = {
    "begin": ACCELERATE,
    "to_the_end": NONE,
    "obstacle_stop": HOLD,
    "c_within_obstacle": DECELERATE,
    "max_spd_c_no_obstacle": HOLD,
    "over_spd_c_no_obstacle": DECELERATE,
    "below_spd_c_no_obstacle": ACCELERATE,
    "l_within_obstacle": DECELERATE,
    "near_to_the_end_brake": DECELERATE,
    "near_to_the_end_drive": ACCELERATE,
    "max_spd_l_to_c": HOLD,
    "over_spd_l_to_c": DECELERATE,
    "below_spd_l_to_c": ACCELERATE,
    "max_spd_l_no_obstacle": HOLD,
    "over_spd_l_no_obstacle": DECELERATE,
    "below_spd_l_no_obstacle": ACCELERATE,
}
SPEED_MODE = np.array([_MODES[name] for name in st.STATE_NAMES], dtype=np.int64)
MODE_TEXT = {ACCELERATE: "reward speeding up", DECELERATE: "reward slowing down",
             HOLD: "penalise any speed change", NONE: "no speed term"}

# the reward's coefficients (the [reward] table fills them; see task.task_params): one record
REWARD_DTYPE = np.dtype([
    ("speed_c", np.float64),
    ("overspeed_c", np.float64),
    ("gap_c", np.float64),
    ("arrival", np.float64),
    ("collision", np.float64),
    ("rollback", np.float64),
    ("s_safe_m", np.float64),
    ("overrun", np.float64),
    ("reverse_end", np.float64),
    ("progress_c", np.float64),
    ("time_c", np.float64),
    ("reverse_c", np.float64),
    ("destination_m", np.float64),
    ("literal", np.bool_),  # the paper's literal reading of the speed, overspeed and gap terms
    ("hold_accel_mps2", np.float64),
])


@nb.njit(cache=True, inline="always")
def speed_term(state, v_record, v_current, c, modes, literal, hold_dv):
    mode = modes[state]
    dv = v_current - v_record
    if mode == ACCELERATE:
        return c * dv
    if mode == DECELERATE:
        if literal:
            return -c * dv
        return c * (abs(v_record) - abs(v_current))
    if mode == HOLD:
        if literal:
            return -c * abs(dv)
        return c * (hold_dv - abs(dv))
    return 0.0


@nb.njit(cache=True, inline="always")
def reward_terms(state, x_prev, x, v_record, v_current, limit, gap_prev, gap, dt, end_code, rc,
                 modes, out, remaining_s=0.0):
    """Fill ``out`` (``R_*``) with the reward terms of a step from (``x_prev``, ``v_record``)
    to (``x``, ``v_current``) lasting ``dt``, and return their sum. ``gap_prev`` and ``gap``
    are the obstacle gaps before and after (inf: none); ``end_code`` is the episode end this
    step caused (:mod:`minerail.control.ends`); ``rc`` the coefficients (a record of
    :data:`REWARD_DTYPE`), ``modes`` the speed term's mode per state (:data:`SPEED_MODE`); a
    failure also pays the ``time`` term's rate for ``remaining_s``, the run time it leaves
    unused (so that failing early never saves the time an idle locomotive pays)."""
    literal = rc.literal
    out[R_SPEED] = speed_term(state, v_record, v_current, rc.speed_c, modes, literal,
                              rc.hold_accel_mps2 * dt)
    over = (v_current if literal else abs(v_current)) - limit
    out[R_OVERSPEED] = -rc.overspeed_c * over if over > 0.0 else 0.0
    short = rc.s_safe_m - gap
    g = 0.0
    if short > 0.0:
        if literal:
            g = -rc.gap_c * short
        elif gap < gap_prev and math.isfinite(gap_prev):
            g = -rc.gap_c * (gap_prev - gap)
    out[R_GAP] = g
    term = 0.0
    if end_code == END_DESTINATION:
        term = rc.arrival
    elif end_code == END_COLLISION:
        term = -rc.collision
    elif end_code == END_ROLLBACK:
        term = -rc.rollback
    elif end_code == END_OVERRUN:
        term = -rc.overrun
    elif end_code == END_REVERSE:
        term = -rc.reverse_end
    if term < 0.0:
        term -= rc.time_c * remaining_s
    out[R_TERMINAL] = term
    dest = rc.destination_m
    out[R_PROGRESS] = rc.progress_c * (abs(dest - x_prev) - abs(dest - x))
    out[R_TIME] = -rc.time_c * dt
    out[R_REVERSE] = rc.reverse_c * v_current if v_current < 0.0 else 0.0
    total = 0.0
    for i in range(N_TERMS):
        total += out[i]
    return total
