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

# packed reward coefficients (the [reward] table fills them)
(
    RC_SPEED,
    RC_OVERSPEED,
    RC_GAP,
    RC_ARRIVAL,
    RC_COLLISION,
    RC_ROLLBACK,
    RC_S_SAFE,
    RC_OVERRUN,
    RC_REVERSE_END,
    RC_PROGRESS,
    RC_TIME,
    RC_REVERSE,
    RC_DEST,
    RC_LITERAL,  # 1: the paper's literal reading of the speed, overspeed and gap terms
    RC_HOLD_ACCEL,
) = range(15)
N_REWARD_COEFS = 15

# episode end codes the terminal term reads (minerail.control.task.END_NAMES; asserted there)
_DESTINATION, _ROLLBACK, _COLLISION, _OVERRUN, _REVERSE = 1, 2, 4, 6, 7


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
    step caused (see :mod:`minerail.control.task`); a failure also pays the ``time`` term's
    rate for ``remaining_s``, the run time it leaves unused (so that failing early never saves
    the time an idle locomotive pays)."""
    literal = rc[RC_LITERAL] > 0.0
    out[R_SPEED] = speed_term(state, v_record, v_current, rc[RC_SPEED], modes, literal,
                              rc[RC_HOLD_ACCEL] * dt)
    over = (v_current if literal else abs(v_current)) - limit
    out[R_OVERSPEED] = -rc[RC_OVERSPEED] * over if over > 0.0 else 0.0
    short = rc[RC_S_SAFE] - gap
    g = 0.0
    if short > 0.0:
        if literal:
            g = -rc[RC_GAP] * short
        elif gap < gap_prev and math.isfinite(gap_prev):
            g = -rc[RC_GAP] * (gap_prev - gap)
    out[R_GAP] = g
    term = 0.0
    if end_code == _DESTINATION:
        term = rc[RC_ARRIVAL]
    elif end_code == _COLLISION:
        term = -rc[RC_COLLISION]
    elif end_code == _ROLLBACK:
        term = -rc[RC_ROLLBACK]
    elif end_code == _OVERRUN:
        term = -rc[RC_OVERRUN]
    elif end_code == _REVERSE:
        term = -rc[RC_REVERSE_END]
    if term < 0.0:
        term -= rc[RC_TIME] * remaining_s
    out[R_TERMINAL] = term
    dest = rc[RC_DEST]
    out[R_PROGRESS] = rc[RC_PROGRESS] * (abs(dest - x_prev) - abs(dest - x))
    out[R_TIME] = -rc[RC_TIME] * dt
    out[R_REVERSE] = rc[RC_REVERSE] * v_current if v_current < 0.0 else 0.0
    total = 0.0
    for i in range(N_TERMS):
        total += out[i]
    return total
