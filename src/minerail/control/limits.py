"""The route's limits and the planning curves the controllers use, each written once.

The minimum-time profile (:mod:`minerail.control.min_time`), the safety shield
(:mod:`minerail.control.shield`), the classical controllers (:mod:`minerail.control.baselines`),
the 16-state classifier (:mod:`minerail.control.states`), the objective's potential
(:mod:`minerail.control.rewards`) and the continuous observation (:mod:`minerail.envs.features`)
read from here:

- braking curves at a constant deceleration: distances and speeds (the deceleration is the
  planner's choice: what the vehicle can give is :mod:`minerail.physics.limits`);
- the speed limits ahead of a position;
- torques on the action grid: :class:`ActionGrid`, the one description of the discrete torque
  grid (its size, the rounding of a torque onto it, its record for compiled code) and
  :func:`continuous_action`, a torque's action on the continuous action space.

The vehicle's own limits (the effective mass, the adhesion-limited creep force under load
transfer) are :mod:`minerail.physics.limits`. The braking curves of the classifier are
docs/mdp.md ("The 16 states"), of the controllers and of the shield docs/baselines.md sections 2
and 3; the paper's control problem is its section III.

Everything here is compiled with numba's defaults (no fast-math), like the control code that
calls it, so a value is bit for bit what the caller computed before it called these functions.
Where the callers answer a question with different methods (the rounding to the torque grid),
each method stands here under its own name with the reason it is kept: changing one would
change the callers' numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numba as nb
import numpy as np
from numba.extending import register_jitable

from minerail.physics.dynamics import section_index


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


ACTION_GRID_DTYPE = np.dtype([
    ("discrete", np.bool_),
    ("grid_min", np.float64),
    ("grid_step", np.float64),
    ("grid_max", np.float64),
    ("n", np.int64),
], align=True)
"""The torque grid's description, one record (:meth:`ActionGrid.record`): ``discrete`` (True:
an action is an index into the grid; False: a torque in [-1, 1] of the range), the grid's
lowest torque, spacing and highest torque (Nm) and its number of actions (:attr:`ActionGrid.n`).
The vector env's compiled ``_on_action_space`` reads it."""

CONTINUOUS_MARGIN_NM = 1e-3  # how far below the torque continuous_action aims (see there)


@register_jitable(inline="always")
def continuous_action(torque, grid_min, grid_max):
    """The continuous action (in [-1, 1], a float32 value returned as a float) whose torque
    ``grid_min + 0.5 * (u + 1) * (grid_max - grid_min)`` does not exceed ``torque`` (within the
    range): the action of ``torque - CONTINUOUS_MARGIN_NM``, clamped to [-1, 1] and rounded to
    float32. A hair below, because the float32 rounding may round up by up to half a float32
    ulp of the action (about 3e-8 of it, 1e-5 Nm on a 600 Nm range), and the shield's torque
    must not be exceeded.

    The one version of what the shield wrapper (:class:`~minerail.control.shield.ShieldWrapper`,
    which sends it as the float32 action) and the vector env (its compiled
    ``_on_action_space``, which maps it back to the torque the env applies) both computed:
    ``2.0 * (torque - 1e-3 - grid_min) / (grid_max - grid_min) - 1.0``, clamped, through
    float32, the same operations in the same order for both (the wrapper's went through the
    env's ``action_of(torque - 1e-3)``, which is this expression), so both callers' numbers
    are unchanged. A plain Python function that compiled code can call too."""
    u = 2.0 * (torque - CONTINUOUS_MARGIN_NM - grid_min) / (grid_max - grid_min) - 1.0
    return np.float64(np.float32(min(max(u, -1.0), 1.0)))


@dataclass(frozen=True)
class ActionGrid:
    """The discrete torque grid ``min_nm + i * step_nm``, i = 0 ... ``n - 1`` (Nm per axle), the
    one description of it: its size :attr:`n`, the rounding of a torque onto it
    (:meth:`index`, :meth:`action`), the torque of an index (:meth:`torque`) and its record for
    compiled code (:meth:`record`). ``MDPParams.grid`` is the task's."""

    min_nm: float
    max_nm: float
    step_nm: float

    @cached_property
    def n(self) -> int:
        """The number of grid actions, ``min_nm`` to ``max_nm``: the nearest index of
        ``max_nm`` (halves to even), plus one."""
        n: int = grid_index(self.max_nm, self.min_nm, self.step_nm, GRID_HALF_EVEN) + 1
        return n

    def index(self, torque: float, rounding: int) -> int:
        """:func:`grid_index` of ``torque`` on this grid (not clamped)."""
        i: int = grid_index(torque, self.min_nm, self.step_nm, rounding)
        return i

    def action(self, torque: float, rounding: int) -> int:
        """:func:`grid_action` of ``torque``: its index clamped to the ``n`` actions."""
        i: int = grid_action(torque, self.min_nm, self.step_nm, self.n, rounding)
        return i

    def torque(self, i: Any) -> Any:
        """The torque of index ``i`` (an int, or an array of them as float64):
        ``min_nm + i * step_nm``."""
        return self.min_nm + i * self.step_nm

    def record(self, discrete: bool) -> np.ndarray:
        """The grid as a 0-d :data:`ACTION_GRID_DTYPE` array; ``discrete``: whether an action
        is an index into it (False: the continuous action over [min_nm, max_nm])."""
        return np.array((discrete, self.min_nm, self.step_nm, self.max_nm, self.n),
                        dtype=ACTION_GRID_DTYPE)
