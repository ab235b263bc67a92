"""The paper's 16 discrete states (Table 3) and their classifier (docs/mdp.md).

The paper names the states but gives no thresholds. Ours, all in ``[mdp]``:

- a speed is *over* when v > limit, *max* when limit - max_band_mps <= v <= limit, *below*
  otherwise;
- braking distance from v to v_target is (v^2 - v_target^2) / (2 plan_decel_mps2);
- an obstacle is *near* when gap < s_safe_m + braking distance to 0 + obstacle_margin_m, the
  braking distance computed from the forward speed max(v, 0) (``mdp.reading = "mine"``, the
  default: a locomotive running backwards closes on no obstacle ahead and on no destination
  ahead) or from |v| (``"paper-literal"``, the reading of the first implementation);

Priority order (the first rule that matches wins):

1. ``to_the_end``: |x - destination| <= dest_tolerance_m and |v| <= arrive_speed_mps.
2. ``obstacle_stop``: an obstacle is near and |v| <= obstacle_stop_speed_mps.
3. ``c_within_obstacle`` / ``l_within_obstacle``: an obstacle is near, on a curve / straight.
4. ``begin`` (``mine`` only): at rest (|v| <= arrive_speed_mps) short of the arrival zone with
   the track clear: a start from rest, wherever it happens. Without it a table that stopped
   short in the end zone sat in ``near_to_the_end_drive`` holding the braking torque that row
   had learned from arrivals (its value is the arrival bonus bootstrapped onto the braking that
   preceded the arrival zone), and the realistic motor does nothing at rest with a braking
   command; ``begin`` is trained from rest in every episode and drives off.
5. ``near_to_the_end_brake`` / ``near_to_the_end_drive``: ``mine``: the destination is within
   the braking distance from the section's limit plus end_margin_m (a zone fixed in position,
   or behind us); *brake* inside the arrival zone (to go <= dest_tolerance_m, so that every
   arrival follows braking) or above the braking curve to its edge,
   sqrt(2 plan_decel (to_go - dest_tolerance_m)) (at least end_creep_speed_mps), *drive*
   otherwise. ``paper-literal``: within the braking distance from
   the current speed plus end_margin_m; *brake* when v > end_creep_speed_mps or past the
   destination by more than the tolerance, *drive* otherwise.
6. ``begin``: x < begin_zone_m.
7. on a curve: ``over/max/below_spd_c_no_obstacle`` against the curve's limit.
8. on straight with a section of lower limit ahead within the braking distance to that limit
   plus approach_margin_m: ``over/max/below_spd_l_to_c`` against the lower limit ahead.
9. on straight: ``over/max/below_spd_l_no_obstacle`` against the section's limit.
"""

from __future__ import annotations

import numba as nb

from minerail.control.limits import braking_distance, lower_limit_ahead, stopping_curve_speed

STATE_NAMES = (
    "begin",
    "to_the_end",
    "obstacle_stop",
    "c_within_obstacle",
    "max_spd_c_no_obstacle",
    "over_spd_c_no_obstacle",
    "below_spd_c_no_obstacle",
    "l_within_obstacle",
    "near_to_the_end_brake",
    "near_to_the_end_drive",
    "max_spd_l_to_c",
    "over_spd_l_to_c",
    "below_spd_l_to_c",
    "max_spd_l_no_obstacle",
    "over_spd_l_no_obstacle",
    "below_spd_l_no_obstacle",
)
N_STATES = len(STATE_NAMES)
(
    BEGIN,
    TO_THE_END,
    OBSTACLE_STOP,
    C_WITHIN_OBSTACLE,
    MAX_SPD_C,
    OVER_SPD_C,
    BELOW_SPD_C,
    L_WITHIN_OBSTACLE,
    NEAR_END_BRAKE,
    NEAR_END_DRIVE,
    MAX_SPD_L_TO_C,
    OVER_SPD_L_TO_C,
    BELOW_SPD_L_TO_C,
    MAX_SPD_L,
    OVER_SPD_L,
    BELOW_SPD_L,
) = range(N_STATES)

# packed classifier thresholds (the [mdp] table fills them)
(
    C_S_SAFE,
    C_MAX_BAND,
    C_PLAN_DECEL,
    C_OBSTACLE_MARGIN,
    C_OBSTACLE_STOP_SPEED,
    C_APPROACH_MARGIN,
    C_END_MARGIN,
    C_END_CREEP_SPEED,
    C_BEGIN_ZONE,
    C_DEST,
    C_DEST_TOL,
    C_ARRIVE_SPEED,
    C_LITERAL,  # 1: the paper's literal reading (braking distances from |v|), 0: forward speed
) = range(13)
N_CLASSIFIER = 13


@nb.njit(cache=True, inline="always")
def _speed_class(v, limit, band, over, at_max, below):
    if v > limit:
        return over
    if v >= limit - band:
        return at_max
    return below


@nb.njit(cache=True, inline="always")
def classify(x, v, gap, track, sec, c):
    """The state index for position ``x``, speed ``v``, obstacle gap ``gap`` (inf if none) in
    track section ``sec``, with thresholds ``c`` (``C_*``)."""
    dest = c[C_DEST]
    av = abs(v)
    if abs(x - dest) <= c[C_DEST_TOL] and av <= c[C_ARRIVE_SPEED]:
        return TO_THE_END
    curve = track[sec].radius > 0.0
    decel = c[C_PLAN_DECEL]
    # the speed toward the obstacle and the destination: forward speed (running backwards
    # closes on neither), or |v| in the paper's literal reading
    vf = av if c[C_LITERAL] > 0.0 else max(v, 0.0)
    d_stop = braking_distance(vf, 0.0, decel)
    if gap < c[C_S_SAFE] + d_stop + c[C_OBSTACLE_MARGIN]:
        if av <= c[C_OBSTACLE_STOP_SPEED]:
            return OBSTACLE_STOP
        return C_WITHIN_OBSTACLE if curve else L_WITHIN_OBSTACLE
    to_go = dest - x
    if c[C_LITERAL] == 0.0 and av <= c[C_ARRIVE_SPEED] and to_go > c[C_DEST_TOL]:
        # mine reading: at rest short of the destination with the track clear is a start
        # (the paper's 'begin'): the row every episode trains from rest, so a table that
        # stopped short drives on instead of holding the torque that stopped it
        return BEGIN
    if c[C_LITERAL] > 0.0:
        if to_go <= d_stop + c[C_END_MARGIN]:
            if v > c[C_END_CREEP_SPEED] or to_go < -c[C_DEST_TOL]:
                return NEAR_END_BRAKE
            return NEAR_END_DRIVE
    elif to_go <= braking_distance(track[sec].limit, 0.0, decel) + c[C_END_MARGIN]:
        # mine reading: the end zone is fixed (the braking distance from the section's limit
        # plus end_margin_m), so braking inside it does not leave it; inside, brake within the
        # arrival zone (every arrival then follows braking) or above the braking curve to its
        # edge, sqrt(2 plan_decel (to_go - dest_tolerance_m)) (at least the creep speed), drive
        # below it
        tol = c[C_DEST_TOL]
        if to_go <= tol:
            return NEAR_END_BRAKE
        if v > max(stopping_curve_speed(decel, to_go - tol), c[C_END_CREEP_SPEED]):
            return NEAR_END_BRAKE
        return NEAR_END_DRIVE
    if x < c[C_BEGIN_ZONE]:
        return BEGIN
    lim = track[sec].limit
    band = c[C_MAX_BAND]
    if curve:
        return _speed_class(v, lim, band, OVER_SPD_C, MAX_SPD_C, BELOW_SPD_C)
    start, lim_ahead = lower_limit_ahead(track, sec)
    if start - x <= braking_distance(vf, lim_ahead, decel) + c[C_APPROACH_MARGIN]:
        return _speed_class(v, lim_ahead, band, OVER_SPD_L_TO_C, MAX_SPD_L_TO_C, BELOW_SPD_L_TO_C)
    return _speed_class(v, lim, band, OVER_SPD_L, MAX_SPD_L, BELOW_SPD_L)

