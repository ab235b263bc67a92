"""The reward (paper eq. 7, SPEC 4.4) as named terms.

``speed``      c * (v_current - v_record) * mode(state): the paper's term. mode is +1 where
               speeding up is rewarded (below the limit, begin, driving to the end), -1 where
               slowing down is (over the limit, near an obstacle, braking for the end), and
               "hold" (-|dv|) where the speed should stay (at the maximum, stopped at an
               obstacle). See ``SPEED_MODE``.
``overspeed``  -overspeed_c * (v - limit of the current section), when positive.
``gap``        -gap_c * (s_safe - gap), when the obstacle is closer than s_safe.
``terminal``   arrival on reaching the destination, collision on hitting the obstacle,
               rollback on rolling back behind the start.

All terms are 0 during the first ``reward_free_steps`` steps of an episode (Algorithm 2).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from minerail.control import states as st

TERM_NAMES = ("speed", "overspeed", "gap", "terminal")
N_TERMS = len(TERM_NAMES)
R_SPEED, R_OVERSPEED, R_GAP, R_TERMINAL = range(N_TERMS)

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
) = range(7)
N_REWARD_COEFS = 7


@nb.njit(cache=True, inline="always")
def speed_term(state, v_record, v_current, c, modes):
    mode = modes[state]
    dv = v_current - v_record
    if mode == ACCELERATE:
        return c * dv
    if mode == DECELERATE:
        return -c * dv
    if mode == HOLD:
        return -c * abs(dv)
    return 0.0


@nb.njit(cache=True, inline="always")
def reward_terms(state, v_record, v_current, limit, gap, end_code, rc, modes, out):
    """Fill ``out`` (``R_*``) with the reward terms and return their sum. ``end_code`` is the
    episode end this step caused (see :mod:`minerail.control.task`)."""
    out[R_SPEED] = speed_term(state, v_record, v_current, rc[RC_SPEED], modes)
    over = v_current - limit
    out[R_OVERSPEED] = -rc[RC_OVERSPEED] * over if over > 0.0 else 0.0
    short = rc[RC_S_SAFE] - gap
    out[R_GAP] = -rc[RC_GAP] * short if short > 0.0 else 0.0
    term = 0.0
    if end_code == 1:
        term = rc[RC_ARRIVAL]
    elif end_code == 4:
        term = -rc[RC_COLLISION]
    elif end_code == 2:
        term = -rc[RC_ROLLBACK]
    out[R_TERMINAL] = term
    return out[R_SPEED] + out[R_OVERSPEED] + out[R_GAP] + out[R_TERMINAL]
