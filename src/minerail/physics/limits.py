"""The vehicle's physical limits, each written once: what the locomotive can transmit, whoever
asks.

- the effective mass M_eff = M + 2 J / r^2 of a vehicle rolling without slip, and the normal
  load on the driven axles;
- the adhesion-limited creep force under quasi-static load transfer (the lighter axle's peak
  of Polach's curve), and three ways the callers solve or bound it.

The controllers (:mod:`minerail.control.baselines`), the safety shield
(:mod:`minerail.control.shield`) and the minimum-time profile (:mod:`minerail.control.min_time`)
plan with these; the wheel-slide-protected stop of :mod:`minerail.physics.braking` takes its
peak from :func:`lighter_axle_peak` too. The route's limits and the planning curves are
:mod:`minerail.control.limits`. The force laws are the physics core's
(:func:`~minerail.physics.dynamics.axle_loads`, :func:`~minerail.physics.adhesion.peak_creep`);
the equations are docs/model.md section 2 and docs/baselines.md sections 1 to 3.

Everything here is compiled with numba's defaults (no fast-math), like the control code that
calls it; the inlined functions take their caller's flags, so a value is bit for bit what the
caller computed before these functions were shared. Where the callers answer a question with
different methods (the load-transfer fixed point), each method stands here under its own name
with the reason it is kept: changing one would change the callers' numbers.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from minerail.physics.adhesion import peak_creep
from minerail.physics.dynamics import axle_loads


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
def lighter_axle_peak(p, adh, q1, q2, speed_mps, braking):
    """(peak creep force N, its slip velocity m/s) of the lighter of two axles with normal loads
    ``q1``, ``q2`` at body speed ``speed_mps`` (:func:`~minerail.physics.adhesion.peak_creep`;
    ``braking`` selects the braking side). Both axles get the same motor torque, so the lighter
    one bounds the creep force of both."""
    return peak_creep(speed_mps, min(q1, q2), adh, p[0].contact, p[0].veps, braking)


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
    at the lighter axle's load after the load transfer (:func:`lighter_axle_peak`,
    :func:`lighter_axle_load`)."""
    q1, q2 = axle_loads(p, q_total, accel_mps2)
    f, _ = lighter_axle_peak(p, adh, q1, q2, speed_mps, braking)
    return f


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
