"""Physical limits the controllers plan with, each written once.

The minimum-time profile (:mod:`minerail.control.min_time`), the safety shield
(:mod:`minerail.control.shield`), the classical controllers (:mod:`minerail.control.baselines`),
the 16-state classifier (:mod:`minerail.control.states`) and the continuous observation
(:mod:`minerail.envs.features`) read the vehicle's and the route's limits from here:

- the effective mass M_eff = M + 2 J / r^2 of a vehicle rolling without slip;
- the adhesion-limited creep force under quasi-static load transfer (the lighter axle's peak
  of Polach's curve), and three ways the callers solve or bound it;
- braking curves at a constant deceleration: distances and speeds;
- the speed limits ahead of a position;
- torques on the action grid.

The force laws are the physics core's (:func:`~minerail.physics.dynamics.axle_loads`,
:func:`~minerail.physics.adhesion.peak_creep_force`); the equations are docs/model.md section 2,
the minimum-time bounds docs/baselines.md section 1, the braking curves of the classifier
docs/mdp.md ("The 16 states"), of the controllers and of the shield docs/baselines.md sections 2
and 3; the paper's control problem is its section III.

Everything here is compiled with numba's defaults (no fast-math), like the control code that
calls it, so a value is bit for bit what the caller computed before it called these functions.
Where the callers answer a question with different methods (the load-transfer fixed point, the
rounding to the torque grid), each method stands here under its own name with the reason it is
kept: changing one would change the callers' numbers.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba.extending import register_jitable

from minerail.physics.adhesion import peak_creep_force
from minerail.physics.dynamics import axle_loads, section_index


# --- mass and normal load ------------------------------------------------------------------------
@nb.njit(cache=True, inline="always")
def effective_mass(p):
    """M_eff = M + 2 J / r^2 (kg): the train's mass plus the equivalent mass of the two
    wheelsets' polar inertia J at rolling radius r, the mass a torque accelerates when the wheels
    roll without slip (docs/model.md section 2: M dv/dt = F_1 + F_2 - R and J domega/dt = T - r F
    per wheelset; with omega r = v, M_eff dv/dt = 2 T / r - R). 1607 kg for the CTY1.5/6 alone
    (docs/baselines.md section 1)."""
    return p[0].mass + 2.0 * p[0].inertia / (p[0].radius * p[0].radius)


@nb.njit(cache=True, inline="always")
def normal_load(p, cos_grade):
    """Total normal load (N) on the driven axles on a grade of cosine ``cos_grade``: the
    locomotive's own weight W_L cos(theta) (docs/model.md section 2, Loads; cars add none)."""
    return p[0].adh_mass * p[0].g * cos_grade


def steepest_grade_cos(track) -> float:
    """The cosine of the steepest grade of a track bundle: where the normal load, and with it
    the adhesion, is lowest."""
    return float(np.min(track["cos"]))


# --- the adhesion-limited creep force under load transfer ----------------------------------------
@nb.njit(cache=True, inline="always")
def lighter_axle_load(p, q_total, accel_mps2):
    """Normal load (N) of the lighter axle at body acceleration ``accel_mps2`` after the
    quasi-static load transfer M_L a h / l (docs/model.md section 2, Loads). Both axles get the
    same motor torque, so the lighter one bounds the creep force of both."""
    q1, q2 = axle_loads(p, q_total, accel_mps2)
    return min(q1, q2)


@nb.njit(cache=True)
def axle_adhesion_force(p, adh, q_total, accel_mps2, speed_mps, braking):
    """The largest creep force (N) one axle transmits at body speed ``speed_mps`` and body
    acceleration ``accel_mps2``: the peak of Polach's creep-force curve over the slip velocity
    (:func:`~minerail.physics.adhesion.peak_creep_force`; ``braking`` selects the braking side)
    at the lighter axle's load after the load transfer (:func:`lighter_axle_load`)."""
    return peak_creep_force(speed_mps, lighter_axle_load(p, q_total, accel_mps2), adh,
                            p[0].contact, p[0].veps, braking)


@nb.njit(cache=True)
def adhesion_force(p, adh, q_total, accel_mps2, speed_mps, braking):
    """Total creep force (N, both axles) available with equal torques on both axles: twice
    :func:`axle_adhesion_force`."""
    return 2.0 * axle_adhesion_force(p, adh, q_total, accel_mps2, speed_mps, braking)


@nb.njit(cache=True, inline="always")
def _adhesion_excess(p, adh, q_total, x, v, res, grade, braking):
    """x minus the acceleration (traction) or deceleration (``braking``) that the adhesion
    force at the load transfer of x gives the body against the resistance and the grade."""
    if braking:
        return x - (adhesion_force(p, adh, q_total, -x, v, True) + res + grade) / p[0].mass
    return x - (adhesion_force(p, adh, q_total, x, v, False) - res - grade) / p[0].mass


@nb.njit(cache=True)
def adhesion_limit_secant(p, adh, q_total, v, res, grade, x_torque, braking):
    """The largest body acceleration (traction) or deceleration (``braking``, positive slows
    down), m/s^2, at speed ``v`` that is at most ``x_torque`` (the torque's bound) and within
    the adhesion: M x = 2 F_peak(v, Q_light(x)) -/+ R - G (docs/baselines.md section 1). The
    adhesion bound depends on itself through the load transfer; it is solved by the secant
    method from ``x_torque`` to 1e-11 m/s^2 (F falls slowly with x). If the adhesion allows at
    least ``x_torque``, that is returned at once.

    Used by the minimum-time profile. Its numbers are T_min's: the shield's damped fixed point
    (:func:`adhesion_decel_fixed_point`) solves another equation (no resistance, a share of the
    peak) to another tolerance, and neither can replace the other without changing them."""
    x0 = x_torque
    g0 = _adhesion_excess(p, adh, q_total, x0, v, res, grade, braking)
    if g0 <= 0.0:
        return x_torque
    x1 = x0 - g0
    for _ in range(40):
        g1 = _adhesion_excess(p, adh, q_total, x1, v, res, grade, braking)
        if abs(g1) < 1e-11 or g1 == g0:
            break
        x0, x1, g0 = x1, x1 - g1 * (x1 - x0) / (g1 - g0), g1
    return min(x1, x_torque)


@nb.njit(cache=True)
def adhesion_decel_fixed_point(p, adh, q_total, v, factor):
    """The braking creep force per axle (N) that the shield's braking curves count on at speed
    ``v``: ``factor`` times :func:`axle_adhesion_force` at the load transfer of the
    deceleration d = 2 F / M that this force alone gives (docs/baselines.md section 3),
    solved by a damped fixed-point iteration from d = 0 to 1e-9 m/s^2.

    The shield's tables are built from it; the secant of :func:`adhesion_limit_secant` solves a
    different equation (with resistance and grade, the full peak) and would change them."""
    d = 0.0
    fc = 0.0
    for _ in range(40):
        fc = factor * axle_adhesion_force(p, adh, q_total, -d, v, True)
        d_new = 2.0 * fc / p[0].mass
        if abs(d_new - d) < 1e-9:
            break
        d = 0.5 * (d + d_new)
    return fc


@nb.njit(cache=True)
def lowest_axle_adhesion_force(p, adh, q_total, accel_mps2, v_max, braking):
    """The lowest :func:`axle_adhesion_force` (N) over the speeds 0 ... ``v_max`` (17 points;
    below v_eps the value at v_eps) at the load transfer of a fixed ``accel_mps2``: a bound a
    controller can hold at every speed of the route (the classical controllers' traction
    control, docs/baselines.md section 2). A bound, not a solution of the load-transfer fixed
    point: the acceleration is given (the one the controller plans for)."""
    f = math.inf
    for i in range(17):
        v = max(v_max * i / 16.0, p[0].veps)
        f = min(f, axle_adhesion_force(p, adh, q_total, accel_mps2, v, braking))
    return f


# --- braking curves at a constant deceleration ---------------------------------------------------
@nb.njit(cache=True, inline="always")
def braking_distance(v, v_target, decel):
    """Distance (m) to slow from |v| to ``v_target`` at the constant deceleration ``decel``:
    (v^2 - v_target^2) / (2 decel); 0 if already slower (docs/mdp.md, "The 16 states",
    ``plan_decel_mps2``)."""
    av = abs(v)
    if av <= v_target:
        return 0.0
    return (av * av - v_target * v_target) / (2.0 * decel)


@nb.njit(cache=True, inline="always")
def braking_curve_speed(v_target, decel, dist):
    """The braking curve to ``v_target`` at ``dist`` ahead: the speed from which the constant
    deceleration ``decel`` slows to ``v_target`` within ``dist``, sqrt(v_target^2 + 2 decel
    max(dist, 0))."""
    return math.sqrt(v_target * v_target + 2.0 * decel * max(dist, 0.0))


@nb.njit(cache=True, inline="always")
def stopping_curve_speed(decel, dist):
    """The braking curve to a stop at ``dist`` ahead: sqrt(2 decel max(dist, 0)).
    (:func:`braking_curve_speed` at v_target 0 written without the zero term, so that the sign
    of a zero result is the callers' as before.)"""
    return math.sqrt(2.0 * decel * max(dist, 0.0))


@nb.njit(cache=True, inline="always")
def speed_after_braking(v, decel, dist):
    """The speed left after braking from ``v`` over ``dist`` at the constant deceleration
    ``decel``: sqrt(v^2 - 2 decel dist), 0 if it stops within ``dist``."""
    v2 = v * v - 2.0 * decel * dist
    return math.sqrt(v2) if v2 > 0.0 else 0.0


# --- the speed limits ahead ----------------------------------------------------------------------
@nb.njit(cache=True, inline="always")
def next_limit_section(track, after, limit, lower_only):
    """Index of the first section after section ``after`` whose speed limit is below ``limit``
    (``lower_only``) or differs from it; -1 if there is none."""
    for j in range(after + 1, track.shape[0]):
        lj = track[j].limit
        if lower_only:
            if lj < limit:
                return j
        elif lj != limit:
            return j
    return -1


@nb.njit(cache=True, inline="always")
def lower_limit_ahead(track, sec):
    """(start position, limit) of the nearest section ahead with a lower limit than ``sec``;
    (inf, limit of sec) if none."""
    lim = track[sec].limit
    j = next_limit_section(track, sec, lim, True)
    if j < 0:
        return math.inf, lim
    return track[j].start, track[j].limit


@nb.njit(cache=True)
def node_limits(track, xs):
    """The limit in force at each position of ``xs``: the lowest limit of the sections that
    touch it (1e-9 m tolerance, so a boundary takes the lower side); off the track the limit of
    the section the physics puts it in (:func:`~minerail.physics.dynamics.section_index`)."""
    out = np.empty(xs.shape[0])
    for i in range(xs.shape[0]):
        x = xs[i]
        lim = math.inf
        for j in range(track.shape[0]):
            if track[j].start - 1e-9 <= x <= track[j].end + 1e-9:
                lim = min(lim, track[j].limit)
        if not math.isfinite(lim):
            lim = track[section_index(track, x, 0)].limit
        out[i] = lim
    return out


def permitted_speed(track, x: float, destination_m: float, stop_at_m: float,
                    decel: float) -> float:
    """The highest speed at ``x`` on the track bundle ``track`` from which braking at
    ``decel`` keeps every limit ahead and stops by ``destination_m`` and by ``stop_at_m`` (an
    obstacle's safe distance, inf if none): the lowest of the braking curves to the limit in
    force at ``x``, to each section ahead and to a stop at the two points. Plain Python, for
    resets and checks (the spread starts of :mod:`minerail.control.sim`)."""
    v = stopping_curve_speed(decel, min(destination_m, stop_at_m) - x)
    for start, end, limit in zip(track["start"], track["end"], track["limit"], strict=True):
        if end >= x - 1e-9:
            v = min(v, braking_curve_speed(float(limit), decel, float(start) - x))
    return v


# --- torques on the action grid ------------------------------------------------------------------
# How a torque becomes a grid index. The callers round differently and keep doing so, because
# each choice is part of what they mean (and of their numbers):
GRID_FLOOR = 0  # the grid torque at or below (1e-9 of a step tolerance): the safe side for the
#                 shield's command, and the torque the agent's grid can carry
GRID_HALF_UP = 1  # the nearest grid torque, halves up: floor(u + 0.5) (the fused trainer's
#                   applied action)
GRID_HALF_EVEN = 2  # the nearest grid torque, halves to even: Python's round (the env's
#                     action_of and its info["action_applied"])
GRID_TOLERANCE = 1e-9  # steps: a torque this close below a grid point counts as on it


@register_jitable(inline="always")
def grid_index(torque, grid_min, grid_step, rounding):
    """The index (int, not clamped) of ``torque`` on the grid ``grid_min + i * grid_step``,
    rounded by ``rounding`` (``GRID_FLOOR``, ``GRID_HALF_UP`` or ``GRID_HALF_EVEN``). A plain
    Python function that compiled code can call too (the same operations either way)."""
    u = (torque - grid_min) / grid_step
    if rounding == GRID_FLOOR:
        return math.floor(u + GRID_TOLERANCE)
    if rounding == GRID_HALF_UP:
        return math.floor(u + 0.5)
    return round(u)


@register_jitable(inline="always")
def grid_action(torque, grid_min, grid_step, n, rounding):
    """:func:`grid_index` clamped to the ``n`` actions of the grid."""
    return min(max(grid_index(torque, grid_min, grid_step, rounding), 0), n - 1)
