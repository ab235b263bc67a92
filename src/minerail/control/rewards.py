"""The reward as named terms, in three readings (``[mdp] reading``; docs/mdp.md, "Readings").

The default reading, ``"objective"`` (docs/mdp.md, "The objective"): what the mine pays for,
plus a potential-based shaping term that telescopes (so it cannot change which policy is
optimal):

``time``       -time_cost_per_s per second of the run.
``overspeed``  -(overspeed_cost * e + overspeed_cost_per_s * min(1, e / overspeed_ramp_mps))
               per second, e = max(0, |v| - limit): continuous in the excess, no band edges;
               priced far above the time a second over a limit can save. The second part
               (10 per second at 0.05 m/s over, since MineLoco-v2) prices the time over a
               limit itself, reached over a ramp of overspeed_ramp_mps so that it stays
               continuous.
``terminal``   arrival: +arrival_bonus - stop_error_cost_per_m * |x - destination|;
               a failure: -(failure_cost + severity + time_cost_per_s x the run time it leaves
               unused), the severity impact_cost_per_kj x the kinetic energy at impact
               (``collision``: at the closing speed; ``overrun``: at the speed it passes the
               overrun line) or failure_cost_per_m x the distance travelled backwards
               (``rollback``, ``reverse``).
``shaping``    F = Phi(s') - Phi(s), Phi(terminal) = 0, with the potential
               Phi(s) = -shaping_speed_c |v_target(x) - v| - shaping_distance_c |destination - x|;
               v_target is the lowest of the section's limit, the braking curves (at
               ``plan_decel_mps2``) to each lower limit ahead, to a stop at the arrival zone's
               near edge (destination - ``dest_tolerance_m``, so that inside the zone the
               target is rest) and to a stop s_safe short of the obstacle ahead. Summed over
               an episode it is -Phi(s_0) for a terminated episode (a constant for a given
               start) and Phi(s_T) - Phi(s_0) for a truncated one.
The other terms are 0. The objective pays from the first step (no reward-free steps).

The reading ``"mine"`` (the environment's v0 default, docs/mdp.md, "The mine reading"):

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

In these two readings all terms are 0 during the first ``reward_free_steps`` steps of an
episode (Algorithm 2).

Beside the reward, every reading reports a safety ``cost`` per step (Safety-Gymnasium's
convention; :data:`COST_NAMES`): ``overspeed`` (m/s over the limit x seconds), ``intrusion``
(metres closed on the obstacle inside s_safe), ``collision`` (1 at the collision) and
``overrun`` (1 at the overrun end); the cost is their sum.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from minerail.control import states as st
from minerail.control.ends import (
    END_COLLISION,
    END_DESTINATION,
    END_OVERRUN,
    END_REVERSE,
    END_ROLLBACK,
    END_RUNNING,
)
from minerail.control.limits import braking_curve_speed, next_limit_section, stopping_curve_speed

TERM_NAMES = ("speed", "overspeed", "gap", "terminal", "progress", "time", "reverse",
              "shaping")
N_TERMS = len(TERM_NAMES)
R_SPEED, R_OVERSPEED, R_GAP, R_TERMINAL, R_PROGRESS, R_TIME, R_REVERSE, R_SHAPING = range(
    N_TERMS)
# the objective's terms (the rest are the shaping and the eq. 7 readings' terms)
OBJECTIVE_TERMS = ("time", "overspeed", "terminal")
SHAPING_TERMS = ("shaping",)
COST_NAMES = ("overspeed", "intrusion", "collision", "overrun")
N_COSTS = len(COST_NAMES)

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
    # the objective reading (objective_terms, potential)
    ("objective", np.bool_),
    ("time_cost_per_s", np.float64),
    ("overspeed_cost", np.float64),
    ("overspeed_cost_per_s", np.float64),
    ("overspeed_ramp_mps", np.float64),
    ("arrival_bonus", np.float64),
    ("stop_error_cost_per_m", np.float64),
    ("failure_cost", np.float64),
    ("impact_cost_per_kj", np.float64),
    ("failure_cost_per_m", np.float64),
    ("shaping_speed_c", np.float64),
    ("shaping_distance_c", np.float64),
    ("plan_decel_mps2", np.float64),
    ("dest_tolerance_m", np.float64),  # the arrival zone's half-width (the potential's stop)
    ("mass_kg", np.float64),  # the train's (kinetic energy at impact)
])


class Step(NamedTuple):
    """A control step as the reward reads it: from (``x_prev``, ``v_record``) to (``x``, ``v``)
    on a section with the speed limit ``limit``, lasting ``dt``. Compiled code builds one per
    step (:func:`minerail.control.task.task_post`; a value, registers after inlining: the
    trainers' kernels run without reference counting and cannot build a record array)."""

    x_prev: float  # position before the step, m
    x: float  # ... and after it
    v_record: float  # speed before the step, m/s
    v: float  # ... and after it
    gap_prev: float  # the obstacle gap before the step (inf: none), m
    gap: float  # ... and after it
    limit: float  # the speed limit of the section at x, m/s
    dt: float  # the step's length, s
    end: int  # the episode end the step caused (minerail.control.ends)
    remaining_s: float  # the run time a failure leaves unused, s
    closing_mps: float  # the speed toward the obstacle (a collision's impact speed), >= 0
    rev_dist: float  # the distance travelled backwards this episode, m


class Phi(NamedTuple):
    """The objective's shaping potential (:func:`potential`) before and after a step."""

    before: float
    after: float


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
def reward_terms(state, step, rc, modes, out):
    """Fill ``out`` (``R_*``) with the eq. 7 readings' reward terms of the step ``step``
    (:class:`Step`: from (``x_prev``, ``v_record``) to (``x``, ``v``) lasting ``dt``, the
    obstacle gaps before and after, the section's limit, the episode end it caused) ending in
    the paper's state ``state``, and return their sum. ``rc``: the coefficients (a record of
    :data:`REWARD_DTYPE`); ``modes``: the speed term's mode per state (:data:`SPEED_MODE`). A
    failure also pays the ``time`` term's rate for ``step.remaining_s``, the run time it leaves
    unused (so that failing early never saves the time an idle locomotive pays); the step's
    ``closing_mps`` and ``rev_dist`` are the objective's and unread here."""
    x_prev, x, v_record, v_current = step.x_prev, step.x, step.v_record, step.v
    limit, gap_prev, gap, dt, end_code = step.limit, step.gap_prev, step.gap, step.dt, step.end
    remaining_s = step.remaining_s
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
    out[R_SHAPING] = 0.0
    total = 0.0
    for i in range(N_TERMS):
        total += out[i]
    return total


@nb.njit(cache=True, inline="always")
def target_speed(x, gap, track, sec, rc, s_safe):
    """The speed the objective's potential asks for at ``x`` in section ``sec`` with the
    obstacle ``gap`` ahead (inf: none): the lowest of the section's limit, the braking curves
    at ``rc.plan_decel_mps2`` to each lower limit ahead, to a stop at the arrival zone's near
    edge (``rc.destination_m - rc.dest_tolerance_m``: at rest anywhere in the zone is on
    target) and to a stop ``s_safe`` short of the obstacle."""
    decel = rc.plan_decel_mps2
    lim = track[sec].limit
    vt = lim
    j = next_limit_section(track, sec, lim, True)
    while j >= 0:
        vc = braking_curve_speed(track[j].limit, decel, track[j].start - x)
        if vc < vt:
            vt = vc
        j = next_limit_section(track, j, lim, True)
    vc = stopping_curve_speed(decel, rc.destination_m - rc.dest_tolerance_m - x)
    if vc < vt:
        vt = vc
    if math.isfinite(gap):
        vc = stopping_curve_speed(decel, gap - s_safe)
        if vc < vt:
            vt = vc
    return vt


@nb.njit(cache=True, inline="always")
def potential(x, v, gap, track, sec, rc):
    """The shaping potential Phi(s) = -shaping_speed_c |v_target - v| - shaping_distance_c
    |destination - x| (<= 0; 0 at rest at the destination with the track clear)."""
    vt = target_speed(x, gap, track, sec, rc, rc.s_safe_m)
    return -(rc.shaping_speed_c * abs(vt - v) + rc.shaping_distance_c * abs(rc.destination_m - x))


@nb.njit(cache=True, inline="always")
def objective_terms(step, phi, rc, out):
    """Fill ``out`` (``R_*``) with the objective's terms of the step ``step`` (:class:`Step`:
    to (``x``, ``v``) lasting ``dt`` under the section's ``limit``, the episode end it caused,
    ``closing_mps``: the speed toward the obstacle, a collision's impact speed; ``rev_dist``:
    the distance travelled backwards this episode; ``remaining_s``: the run time a failure
    leaves unused) and return their sum. ``phi``: the potential before and after the step
    (:class:`Phi`; ``phi.after`` is ignored at an episode end: Phi(terminal) = 0). ``rc``: the
    coefficients (a record of :data:`REWARD_DTYPE`)."""
    x, v, limit, dt, end_code = step.x, step.v, step.limit, step.dt, step.end
    remaining_s, closing_mps, rev_dist = step.remaining_s, step.closing_mps, step.rev_dist
    phi_prev = phi.before
    for i in range(N_TERMS):
        out[i] = 0.0
    out[R_TIME] = -rc.time_cost_per_s * dt
    over = abs(v) - limit
    if over > 0.0:
        out[R_OVERSPEED] = -(rc.overspeed_cost_per_s * min(1.0, over / rc.overspeed_ramp_mps)
                             + rc.overspeed_cost * over) * dt
    term = 0.0
    if end_code == END_DESTINATION:
        term = rc.arrival_bonus - rc.stop_error_cost_per_m * abs(x - rc.destination_m)
    elif end_code == END_COLLISION or end_code == END_OVERRUN:
        s = closing_mps if end_code == END_COLLISION else abs(v)
        energy_kj = 0.5e-3 * rc.mass_kg * s * s
        term = -(rc.failure_cost + rc.impact_cost_per_kj * energy_kj)
    elif end_code == END_ROLLBACK or end_code == END_REVERSE:
        term = -(rc.failure_cost + rc.failure_cost_per_m * rev_dist)
    if term < 0.0:
        term -= rc.time_cost_per_s * remaining_s
    out[R_TERMINAL] = term
    if end_code == END_RUNNING:
        out[R_SHAPING] = phi.after - phi_prev
    else:
        out[R_SHAPING] = -phi_prev
    total = 0.0
    for i in range(N_TERMS):
        total += out[i]
    return total
