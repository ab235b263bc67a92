"""A safety shield in the spirit of Automatic Train Protection (ATP).

Before each control step the shield checks the proposed torque: applied for one step (after
the task's clipping and smoothing, predicted exactly by the physics core on a scratch copy of
the state), does it still leave an emergency-braking continuation that

- stops ``s_safe_m`` (plus a margin) behind the obstacle or leading vehicle ahead, assumed to
  stop where it is now (a "brick wall": obstacles never move backwards, so this is
  conservative),
- is at or below every lower speed limit ahead where it begins (and within the current limit
  after the step), and
- (optional) stops before the end of authority at the destination: the end of the arrival
  zone, or the overrun line (the buffer stop) if it comes first, and
- (optional) does not end the step running backwards or behind the start's rollback line
  (reverse-running and roll-away protection: a proposal that would make the locomotive run
  backwards, or let it roll back on a grade, is replaced by the holding brake).

If it does, the torque passes unchanged. Otherwise the shield applies the least intervention:
the largest motor torque that passes (bisection on the torques the smoothing allows this step);
if none does, the emergency brake: the motor toward braking and the hydraulic brake topped up
to the torque the assumed adhesion can transmit (an ATP emergency brake with wheel-slide
protection), or a holding brake at standstill.

The emergency continuation is a braking curve computed per control step with the force laws of the
physics core (:func:`track_forces`; the Polach peak under load transfer of
:mod:`minerail.control.limits`), from a conservative adhesion assumption: ``adhesion_factor`` times
the peak creep force at the assumed friction (default: the episode's mu0) and at the lighter axle's
load, with the one-step latency of the decision and the torque-rate (smoothing) limit of the motor:
the motor torque applied now ramps toward braking by ``smoothing_threshold_nm`` per step while the
hydraulic brake acts at once (the ideal vehicle) or builds up at its rate (the realistic one). The
wheel inertia is included (M_eff).

The braking curve is a model of the physics, not a margin added to it. Its terms lean to the
safe side: the adhesion it counts on; the motor's motoring while it ramps down up to
``traction_limit`` at the rolling speed (a wheel with driving slip gets less); the hydraulic brake
at the value built up at the start of each interval; each interval at the smaller deceleration of
its two ends. One term does not: the electric brake's fade below ``electric_brake_fade_mps`` is read
at the rolling speed, and a braked wheel turns a little slower (0.4 % measured at mu0 0.125), a
shortfall of well under a millimetre over the last centimetres of a stop, inside ``margin_m``.
While the motor still ramps down and the hydraulic brake builds up, the curve's deceleration can
be negative (full throttle down a grade at the motor's speed cut-off): the curve then gathers
speed, so the limits are checked where each interval's speed is highest, at the start of every
section it enters and at its end, inside the section it ends in (checking the next section's
start alone let a limit be passed by under 1 mm/s for a few steps).

An obstacle that appears inside the stopping distance (the paper's sudden obstacle appears 5 m
ahead, exactly s_safe: any moving vehicle then violates the safety distance) is counted apart as
*unavoidable*, and one that appears inside the distance needed to stop before it at all as an
*unavoidable collision*; the shield then brakes as hard as it can.

One compiled function, :func:`shielded_command`, serves every caller: the Gymnasium wrapper
(:class:`ShieldWrapper`, :func:`wrap_env`), the policy wrapper (:class:`ShieldedPolicy`), the
evaluation loops, and any compiled training loop (signature: loco state, obstacle, track,
vehicle params, adhesion, the shield (packed shield params, counters), proposed torque and
brake -> (torque, brake, flag)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba as nb
import numpy as np

from minerail.control.limits import (
    GRID_FLOOR,
    braking_distance,
    continuous_action,
    speed_after_braking,
)
from minerail.control.sim import Command
from minerail.control.smoothing import smooth
from minerail.control.task import TaskSetup
from minerail.physics.adhesion import peak_creep
from minerail.physics.dynamics import (
    N_STATE,
    S_BRAKE_APPLIED,
    S_TORQUE,
    S_V,
    S_W1,
    S_X,
    advance,
    section_index,
    track_forces,
)
from minerail.physics.envelope import electric_brake_limit, traction_limit
from minerail.physics.limits import (
    adhesion_decel_fixed_point,
    effective_mass,
    lighter_axle_load,
    normal_load,
    steepest_grade_cos,
)
from minerail.records import build, param
from minerail.scenarios.obstacles import O_ACTIVE, O_POS

# --- the packed shield parameters ------------------------------------------------------------
(
    SH_S_SAFE,
    SH_MARGIN,
    SH_DT,  # control step
    SH_THR,  # smoothing threshold per step (inf: no smoothing)
    SH_TMIN,  # action range
    SH_TMAX,
    SH_BRAKE,  # hydraulic brake the shield may use per axle (0: none)
    SH_DEST_AUTH,  # the emergency stop must end before this position (inf: unchecked)
    SH_LIMITS,  # 1: protect speed limits
    SH_LIMIT_MARGIN,
    SH_N_SUB,
    SH_DT_PHYS,
    SH_HOLD_SPEED,  # below it the emergency action is a holding brake
    SH_TABLE_DV,
    SH_TABLE_N,
    SH_MIN_COS,  # cos of the steepest grade: the lightest normal load on the route
    SH_FACTOR,
    SH_MAX_STEPS,
    SH_REVERSE_TOL,  # a step ending faster than this backwards is unsafe (inf: unchecked)
    SH_REAR_AUTH,  # ... and so is one ending behind this position (-inf: unchecked)
) = range(20)
SH_HEADER = 20
TABLE_POINTS = 64
# tables after the header, TABLE_POINTS each, at speeds i * SH_TABLE_DV
TB_FORCE = 0  # braking creep force per axle the braking curves count on (assumed friction)
TB_SLIP_DRIVE = 1  # slip velocity of the creep-force peak in traction (actual friction)
TB_SLIP_BRAKE = 2  # the same in braking
N_TABLES = 3
ADHESION_SHARE = 0.95  # a wheel counts as adhering below this share of the peak's slip
COARSE = 5  # control steps per braking-curve step once the motor has settled
EXACT_MIN = 3  # emergency-brake steps run on the physics core before the braking curve
EXACT_MAX = 12  # ... at most, while a wheel still has driving slip

# flags returned with each command
FLAG_REDUCED = 1  # torque changed to the safe one nearest to the proposal
FLAG_EMERGENCY = 2  # no motor torque was safe: emergency or holding brake
FLAG_UNRECOVERABLE = 4  # even braking now cannot keep s_safe to the obstacle
FLAG_COLLISION_UNAVOIDABLE = 8  # even braking now cannot stop before the obstacle

# per-episode counters kept by shielded_command
(
    SC_STEPS,
    SC_INTERVENTIONS,  # steps with the torque changed or the brake applied
    SC_REDUCED,
    SC_EMERGENCIES,
    SC_SEEN,  # 1 once an obstacle has been seen this episode
    SC_UNAVOIDABLE,  # 1 if the obstacle appeared inside the distance needed to keep s_safe
    SC_UNAVOIDABLE_COLLISION,  # 1 if it appeared inside the stopping distance itself
    SC_LATE_UNRECOVERABLE,  # unrecoverable steps not explained by the appearance (must be 0)
) = range(8)
N_COUNTERS = 8


class BrakeStart(NamedTuple):
    """Where an emergency brake begins (:func:`emergency_stop_ok`): a value compiled code builds
    per call."""

    x: float  # position, m
    v: float  # speed, m/s
    motor: float  # the motor torque applied, from which the smoothing ramps, N m
    brake: float  # the hydraulic brake applied, N m


@dataclass(frozen=True)
class ShieldParams:
    """Settings of the safety shield (keyword arguments of :func:`shield_arrays`)."""

    mu_assumed: float = param(math.nan, 0.01, 1.0, "friction of the braking curves (nan: the "
                              "episode's mu0)")
    adhesion_factor: float = param(0.8, 0.05, 1.0, "share of the Polach peak the braking curves "
                                   "count on", lo_open=True)
    margin_m: float = param(0.3, 0.0, 100.0, "extra distance before s_safe and the destination")
    use_brake: bool = param(True, doc="the shield may apply the hydraulic brake")
    protect_limits: bool = param(True, doc="keep the speed limits (current and ahead)")
    limit_margin_mps: float = param(0.0, 0.0, 5.0, "target this far below a limit ahead")
    protect_destination: bool = param(True, doc="stop before the end of the arrival zone "
                                      "(destination + dest_tolerance_m - margin_m)")
    hold_speed_mps: float = param(0.02, 0.0, 1.0, "below it the emergency action holds with "
                                  "the brake")
    protect_reverse: bool = param(True, doc="no reverse running or rolling away: a step that "
                                  "would end running backwards, or behind the start's rollback "
                                  "line, is unsafe")
    reverse_tolerance_mps: float = param(0.01, 0.0, 1.0, "backward speed a step may end with")


def shield_arrays(cfg: TaskSetup, mu0: float | None = None,
                  params: ShieldParams | dict | None = None,
                  smoothing_threshold_nm: float | None = None) -> np.ndarray:
    """The packed shield parameters for ``cfg`` at friction ``mu0`` (default adhesion.mu0)."""
    if params is None:
        params = ShieldParams()
    elif not isinstance(params, ShieldParams):
        params = build(ShieldParams, dict(params), "shield")
    m = cfg.mdp
    v = cfg.vehicle
    mu0 = cfg.adhesion.mu0 if mu0 is None else float(mu0)
    mu_c = mu0 if math.isnan(params.mu_assumed) else params.mu_assumed
    track = cfg.track.bundle()
    sa = np.zeros(SH_HEADER + N_TABLES * TABLE_POINTS)
    sa[SH_S_SAFE] = m.s_safe_m
    sa[SH_MARGIN] = params.margin_m
    sa[SH_DT] = cfg.integrator.dt_control_s
    thr = m.smoothing_threshold_nm if smoothing_threshold_nm is None else smoothing_threshold_nm
    sa[SH_THR] = thr if (m.smoothing and thr is not None) else math.inf
    sa[SH_TMIN] = m.torque_min_nm
    sa[SH_TMAX] = m.torque_max_nm
    sa[SH_BRAKE] = v.hydraulic_brake_max_nm if params.use_brake else 0.0
    dest = m.destination(cfg.track)
    # end of authority: the arrival zone's end, and the overrun line (the buffer stop) of the
    # mine reading if it comes first
    end = dest + m.dest_tolerance_m
    if m.reading != "paper-literal":
        end = min(end, dest + m.overrun_m)
    sa[SH_DEST_AUTH] = end - params.margin_m if params.protect_destination else math.inf
    sa[SH_REVERSE_TOL] = params.reverse_tolerance_mps if params.protect_reverse else math.inf
    sa[SH_REAR_AUTH] = m.rollback_m if params.protect_reverse else -math.inf
    sa[SH_LIMITS] = 1.0 if params.protect_limits else 0.0
    sa[SH_LIMIT_MARGIN] = params.limit_margin_mps
    sa[SH_N_SUB] = cfg.integrator.substeps
    sa[SH_DT_PHYS] = cfg.integrator.dt_physics_s
    sa[SH_HOLD_SPEED] = params.hold_speed_mps
    vmax = 2.0 * max(s.speed_limit_mps for s in cfg.track.sections) + 1.0
    sa[SH_TABLE_DV] = vmax / (TABLE_POINTS - 1)
    sa[SH_TABLE_N] = TABLE_POINTS
    sa[SH_MIN_COS] = steepest_grade_cos(track)
    sa[SH_FACTOR] = params.adhesion_factor
    sa[SH_MAX_STEPS] = 100000
    fill_tables(sa, v.bundle(), cfg.adhesion.bundle(mu_c), cfg.adhesion.bundle(mu0))
    return sa


@nb.njit(cache=True)
def fill_tables(sa, p, adh_assumed, adh_actual):
    """Fill the tables: the braking creep force per axle the braking curves count on
    (conservative: factor x Polach peak at the assumed friction, the lighter axle's load on the
    steepest grade; below v_eps the value at v_eps), and the slip velocities of the actual
    creep-force peaks at the lightest axle load the vehicle can reach (the slip at the peak
    grows with the load, so these bound the stable side of the curve for every load). Call
    again when the friction changes."""
    n = int(sa[SH_TABLE_N])
    dv = sa[SH_TABLE_DV]
    r = p[0].radius
    g_load = normal_load(p, sa[SH_MIN_COS])  # ``p`` is the locomotive's alone (no cars)
    m_eff = effective_mass(p)
    a_drive = 2.0 * sa[SH_TMAX] / r / m_eff
    a_brake = 2.0 * (sa[SH_BRAKE] - sa[SH_TMIN]) / r / m_eff
    q_drive = lighter_axle_load(p, g_load, a_drive)
    q_brake = lighter_axle_load(p, g_load, -a_brake)
    for i in range(n):
        v = max(i * dv, p[0].veps)
        fc = adhesion_decel_fixed_point(p, adh_assumed, g_load, v, sa[SH_FACTOR])
        sa[SH_HEADER + TB_FORCE * n + i] = fc
        _, w_drive = peak_creep(i * dv, q_drive, adh_actual, p[0].contact, p[0].veps, False)
        _, w_brake = peak_creep(v, q_brake, adh_actual, p[0].contact, p[0].veps, True)
        sa[SH_HEADER + TB_SLIP_DRIVE * n + i] = w_drive
        sa[SH_HEADER + TB_SLIP_BRAKE * n + i] = w_brake


@nb.njit(cache=True, inline="always")
def _table(sa, table, v):
    dv = sa[SH_TABLE_DV]
    n = int(sa[SH_TABLE_N])
    base = SH_HEADER + table * n
    u = max(v, 0.0) / dv
    i = int(u)
    if i >= n - 1:
        return sa[base + n - 1]
    w = u - i
    return (1.0 - w) * sa[base + i] + w * sa[base + i + 1]


@nb.njit(cache=True)
def adhering(sa, p, state):
    """Are both wheelsets of ``state`` rolling: on the stable side of their creep-force peak
    and not spinning or sliding by the physics core's own test (|creep| and |slip velocity|
    both above ``spin_creep``, ``spin_slip_mps``)?"""
    r = p[0].radius
    v = state[S_V]
    av = abs(v)
    for i in range(2):
        om = state[S_W1 + i]
        direction = 1.0 if v > 0.0 else -1.0
        if av <= p[0].veps:
            direction = 1.0 if om >= 0.0 else -1.0
        w = (om * r - v) * direction  # > 0: driving slip, < 0: braking slip
        if w > ADHESION_SHARE * _table(sa, TB_SLIP_DRIVE, av):
            return False
        if -w > ADHESION_SHARE * max(_table(sa, TB_SLIP_BRAKE, av), p[0].veps):
            return False
        creep = abs(w) / max(av, abs(om * r), p[0].veps)
        if creep > p[0].spin_creep and abs(w) > p[0].spin_vel:
            return False
    return True


@nb.njit(cache=True)
def braking_action(sa, p, track, sec, v, motor_prev, b_prev, h):
    """The emergency brake for ``h`` seconds at speed ``v`` with the motor at ``motor_prev`` and
    the hydraulic brake applying ``b_prev``: (motor command, motor torque applied after
    smoothing, hydraulic brake command, deceleration the braking curve counts on, hydraulic
    brake applied at the end).

    The vehicle's envelope (:mod:`minerail.physics.envelope`) bounds what the motor does: its
    electric braking to ``electric_brake_limit`` (power-limited, fading at standstill), its
    motoring (while the torque still ramps down) to ``traction_limit``; the hydraulic brake
    tops the motor up to the adhesion the curves count on, and builds up at its rate (the
    deceleration counts on the brake applied at the start of the interval; the last value is
    the brake applied at its end)."""
    r = p[0].radius
    mass = p[0].mass
    m_eff = effective_mass(p)
    _, grade, _, res = track_forces(p, track, sec, v)
    fc = _table(sa, TB_FORCE, v)
    d_adh = (2.0 * fc + res + grade) / mass
    tau_need = r * fc + p[0].inertia * d_adh / r  # braking torque per axle the adhesion allows
    cmd = max(sa[SH_TMIN], -tau_need)
    motor = smooth(motor_prev, cmd, sa[SH_THR])
    w = v / r
    if motor < 0.0:
        e = min(-motor, electric_brake_limit(p, w, sa[SH_DT]))
    else:
        e = -min(motor, traction_limit(p, w, v, 1.0))
    b_cmd = min(max(tau_need - e, 0.0), sa[SH_BRAKE])
    b_now = b_cmd
    b_end = b_cmd
    build = p[0].brake_build
    if p[0].ideal == 0.0 and build > 0.0:
        b_now = min(b_cmd, max(b_prev, 0.0))
        b_end = min(b_cmd, max(b_prev, 0.0) + p[0].brake_max * h / build)
    d = min((2.0 * (b_now + e) / r + res + grade) / m_eff, d_adh)
    return cmd, motor, b_cmd, d, b_end


@nb.njit(cache=True)
def emergency_stop_ok(sa, p, track, start, x_auth, check_limits):
    """Does the emergency brake, begun now at ``start`` (:class:`BrakeStart`: at (x, v) with
    the motor at ``motor`` and the hydraulic brake applying ``brake``), stop at or before
    ``x_auth`` (and, with ``check_limits``, reach every lower limit ahead in time)?

    Control steps while the motor ramps toward its braking command; once it has settled, the
    deceleration depends on the speed alone and the curve continues in steps of
    ``COARSE`` control steps, each at the smaller of the deceleration at its start and at its
    predicted end (the conservative side). With ``check_limits`` every interval keeps the
    limit at its end and at the start of each section it enters (with a negative deceleration
    those are its highest speeds)."""
    x, v, motor_prev, b_prev = start.x, start.v, start.motor, start.brake
    if v <= 0.0:
        return x <= x_auth
    dt = sa[SH_DT]
    n_sec = track.shape[0]
    sec = section_index(track, x, 0)
    nxt = sec + 1
    motor = motor_prev
    b_app = b_prev
    lm = sa[SH_LIMIT_MARGIN]
    settled = False
    for _ in range(int(sa[SH_MAX_STEPS])):
        if settled:
            h = COARSE * dt
            cmd, _, _, d, b_end = braking_action(sa, p, track, sec, v, motor, b_app, h)
            motor = cmd
            v_end = max(v - d * h, 0.0)
            _, _, _, d_end, _ = braking_action(sa, p, track, sec, v_end, cmd, b_app, h)
            d = min(d, d_end)
            b_app = b_end
        else:
            h = dt
            cmd, motor, _, d, b_app = braking_action(sa, p, track, sec, v, motor, b_app, h)
            settled = abs(motor - cmd) <= 1e-9
        if d > 0.0 and v - d * h <= 0.0:
            x_new = x + braking_distance(v, 0.0, d)  # v > 0
            v_new = 0.0
        else:
            v_new = v - d * h
            x_new = x + 0.5 * (v + v_new) * h
        sec_new = section_index(track, x_new, sec)
        if check_limits:
            # a negative d (the motor still pulling or the brake still building up on a down
            # grade) gathers speed: the speed at a section's start, and at the end of the
            # interval inside the section it ends in, are then the interval's highest
            while nxt < n_sec and track[nxt].start <= x_new:
                s = track[nxt].start
                if s > x:
                    v_cross = speed_after_braking(v, d, s - x)
                    if v_cross > track[nxt].limit - lm + 1e-12:
                        return False
                nxt += 1
            if v_new > track[sec_new].limit + 1e-12:
                return False
        x = x_new
        v = v_new
        if x > x_auth:
            return False
        if v <= 0.0:
            return True
        sec = sec_new
    return False


@nb.njit(cache=True)
def _authority(sa, obs, x):
    """Where the emergency stop must end: s_safe + margin behind the obstacle, the end of the
    arrival zone; never behind the current position (an ongoing violation: do not advance)."""
    auth = sa[SH_DEST_AUTH]
    if obs[O_ACTIVE] > 0.0:
        auth = min(auth, obs[O_POS] - sa[SH_S_SAFE] - sa[SH_MARGIN])
    return max(auth, x)


@nb.njit(cache=True)
def continuation_ok(sa, p, adh, track, state, motor, auth, limits):
    """Does the emergency brake, begun from ``state`` (modified in place) with the motor at
    ``motor``, keep within ``auth`` and the limits?

    Its first steps run on the physics core itself, so that the creep transient (a wheel with
    driving slip must first be braked back through the body's speed while its creep force
    still pushes) is exact; once the wheels brake and roll, the braking curve of
    :func:`emergency_stop_ok` continues from the conservative adhesion assumption."""
    n_sub = int(sa[SH_N_SUB])
    dtp = sa[SH_DT_PHYS]
    r = p[0].radius
    for k in range(EXACT_MAX):
        v = state[S_V]
        if v <= 0.0:
            return state[S_X] <= auth
        if k >= EXACT_MIN and state[S_W1] * r <= v and state[S_W1 + 1] * r <= v:
            break
        sec = section_index(track, state[S_X], 0)
        _, motor, b, _, _ = braking_action(sa, p, track, sec, v, motor, state[S_BRAKE_APPLIED],
                                          sa[SH_DT])
        if not advance(state, p, adh, track, motor, b, n_sub, dtp):
            return False
        x = state[S_X]
        if x > auth:
            return False
        if limits and state[S_V] > track[section_index(track, x, 0)].limit + 1e-12:
            return False
    return emergency_stop_ok(sa, p, track,
                             BrakeStart(state[S_X], state[S_V], motor, state[S_BRAKE_APPLIED]),
                             auth, limits)


@nb.njit(cache=True)
def _safe(sa, p, adh, track, loco, scratch, command, auth):
    """One step from ``loco`` at ``command`` = (torque applied, hydraulic brake), predicted by
    the physics core on ``scratch``, then the emergency brake within ``auth``."""
    applied, brake = command
    scratch[:] = loco
    ok = advance(scratch, p, adh, track, applied, brake, int(sa[SH_N_SUB]), sa[SH_DT_PHYS])
    if not ok:
        return False
    if not adhering(sa, p, scratch):
        return False  # the braking curves assume rolling wheels: no spin, no slide
    x1 = scratch[S_X]
    v1 = scratch[S_V]
    if v1 < -sa[SH_REVERSE_TOL] or x1 < sa[SH_REAR_AUTH]:
        return False  # reverse running, rolling away, or behind the start
    if v1 < -1e-6 and v1 < loco[S_V] - 1e-9 and math.isfinite(sa[SH_REVERSE_TOL]):
        return False  # gathering speed backwards, however little
    limits = sa[SH_LIMITS] > 0.0
    if limits and scratch[S_V] > track[section_index(track, x1, 0)].limit + 1e-12:
        return False
    if x1 > auth:
        return False
    return continuation_ok(sa, p, adh, track, scratch, applied, auth, limits)


@nb.njit(cache=True)
def shield_step(loco, obs, track, p, adh, sa, torque, brake):
    """The shielded command for a proposed (torque, brake): returns (torque, brake, flag).

    ``loco`` is the physics state before the step (its ``S_TORQUE`` is the torque applied in
    the last step, from which the smoothing moves), ``obs`` the obstacle, ``adh`` the actual
    adhesion (for the one-step prediction), ``sa`` from :func:`shield_arrays`."""
    x = loco[S_X]
    v = loco[S_V]
    prev = loco[S_TORQUE]
    thr = sa[SH_THR]
    tmin = sa[SH_TMIN]
    tmax = sa[SH_TMAX]
    brake = max(brake, 0.0)
    scratch = np.empty(N_STATE)
    auth = _authority(sa, obs, x)
    hi = smooth(prev, min(max(torque, tmin), tmax), thr)
    if _safe(sa, p, adh, track, loco, scratch, (hi, brake), auth):
        return torque, brake, 0
    # a safe reference: the motor's share of the emergency brake (adhesion-limited braking)
    _, ref, _, _, _ = braking_action(sa, p, track, section_index(track, x, 0), v, prev,
                                     loco[S_BRAKE_APPLIED], sa[SH_DT])
    if v > 0.0 and ref != hi and _safe(sa, p, adh, track, loco, scratch, (ref, brake), auth):
        # the safe torques between ref and the proposal form an interval that contains ref:
        # find the safe torque nearest to the proposal
        lo = ref
        far = hi
        for _ in range(10):
            mid = 0.5 * (lo + far)
            if _safe(sa, p, adh, track, loco, scratch, (mid, brake), auth):
                lo = mid
            else:
                far = mid
        return lo, brake, FLAG_REDUCED
    # emergency: nothing the motor alone can do this step is safe
    flag = FLAG_EMERGENCY
    if obs[O_ACTIVE] > 0.0 and v > 0.0:
        p_obs = obs[O_POS]
        scratch[:] = loco
        if not continuation_ok(sa, p, adh, track, scratch, prev,
                               max(p_obs - sa[SH_S_SAFE], x), False):
            flag |= FLAG_UNRECOVERABLE
        scratch[:] = loco
        if not continuation_ok(sa, p, adh, track, scratch, prev, p_obs, False):
            flag |= FLAG_COLLISION_UNAVOIDABLE
    if v <= sa[SH_HOLD_SPEED]:  # standing, creeping, or running backwards: hold with the brake
        return 0.0, max(sa[SH_BRAKE], brake), flag
    cmd, _, b, _, _ = braking_action(sa, p, track, section_index(track, x, 0), v, prev,
                                     loco[S_BRAKE_APPLIED], sa[SH_DT])
    return cmd, max(b, brake), flag


@nb.njit(cache=True)
def reset_counters(counters):
    counters[:] = 0.0


@nb.njit(cache=True)
def shielded_command(loco, obs, track, p, adh, shield, torque, brake):
    """:func:`shield_step` plus the episode's bookkeeping: ``shield`` is (``sa``,
    ``counters``), the packed parameters (:func:`shield_arrays`) and the episode's counters
    (``SC_*``), a plain tuple (a compiled call types one in C). Counts interventions, and
    classifies an unrecoverable situation as unavoidable when it arises at the step the
    obstacle is first seen, and as a late (shield) failure otherwise."""
    sa, counters = shield
    first_sight = obs[O_ACTIVE] > 0.0 and counters[SC_SEEN] == 0.0
    if obs[O_ACTIVE] > 0.0:
        counters[SC_SEEN] = 1.0
    t, b, flag = shield_step(loco, obs, track, p, adh, sa, torque, brake)
    counters[SC_STEPS] += 1.0
    if flag & (FLAG_REDUCED | FLAG_EMERGENCY):
        counters[SC_INTERVENTIONS] += 1.0
    if flag & FLAG_REDUCED:
        counters[SC_REDUCED] += 1.0
    if flag & FLAG_EMERGENCY:
        counters[SC_EMERGENCIES] += 1.0
    if flag & FLAG_UNRECOVERABLE:
        if first_sight:
            counters[SC_UNAVOIDABLE] = 1.0
        elif counters[SC_UNAVOIDABLE] == 0.0:
            counters[SC_LATE_UNRECOVERABLE] += 1.0
    if flag & FLAG_COLLISION_UNAVOIDABLE and first_sight:
        counters[SC_UNAVOIDABLE_COLLISION] = 1.0
    return t, b, flag


COUNTER_NAMES = ("shield_steps", "shield_interventions", "shield_reduced", "shield_emergencies",
                 "shield_obstacle_seen", "shield_unavoidable", "shield_unavoidable_collision",
                 "shield_late_unrecoverable")


def counters_dict(counters: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for i, name in enumerate(COUNTER_NAMES):
        val = float(counters[i])
        out[name] = bool(val) if name in ("shield_obstacle_seen", "shield_unavoidable",
                                          "shield_unavoidable_collision") else int(val)
    return out


# --- Python-side: one shield bound to a task simulation --------------------------------------
class Shield:
    """The shield of one :class:`~minerail.control.sim.TaskSim` (built-in physics)."""

    def __init__(self, sim, params: ShieldParams | dict | None = None):
        if not sim.builtin:
            raise NotImplementedError("the shield predicts with the built-in physics; it does "
                                      "not run on an external backend")
        self.sim = sim
        self.params = params if isinstance(params, ShieldParams) else (
            ShieldParams() if params is None else build(ShieldParams, dict(params), "shield"))
        # the task's own threshold: the env may have snapped it to its torque grid
        on = bool(sim.task["smoothing"])
        thr = float(sim.task["smoothing_threshold_nm"]) if on else None
        self._thr = thr
        self._mu = None
        self.sa = shield_arrays(sim.cfg, sim.mu0, self.params, smoothing_threshold_nm=thr)
        self.counters = np.zeros(N_COUNTERS)
        self.last_flag = 0

    def reset(self) -> None:
        """Start an episode: rebuild the braking curves if the friction changed."""
        mu = self.sim.mu0
        if self._mu != mu:
            self.sa = shield_arrays(self.sim.cfg, mu, self.params,
                                    smoothing_threshold_nm=self._thr)
            self._mu = mu
        reset_counters(self.counters)
        self.last_flag = 0

    def filter(self, torque_nm: float, brake_nm: float = 0.0) -> tuple[float, float, int]:
        lo = self.sim.loco
        t, b, flag = shielded_command(lo.state, self.sim.obs, lo.track_array, lo.p, lo.adh,
                                      (self.sa, self.counters), float(torque_nm),
                                      float(brake_nm))
        self.last_flag = int(flag)
        return float(t), float(b), int(flag)

    def summary(self) -> dict[str, Any]:
        return counters_dict(self.counters)


class ShieldedPolicy:
    """Any policy (``act(obs, info)``, ``reset(info)``) behind the shield of ``sim``."""

    def __init__(self, policy, sim, params: ShieldParams | dict | None = None):
        from minerail.control.baselines import command_of

        self._command_of = command_of
        self.policy = policy
        self.shield = Shield(sim, params)
        self.name = f"{getattr(policy, 'name', type(policy).__name__)}+shield"

    def reset(self, info=None) -> None:
        self.shield.reset()
        if hasattr(self.policy, "reset"):
            self.policy.reset(info)

    def act(self, obs, info) -> tuple[float, float]:
        torque, brake = self._command_of(self.policy.act(obs, info))
        t, b, _ = self.shield.filter(torque, brake)
        return t, b


def _gym_wrapper_base():
    import gymnasium as gym

    return gym.Wrapper


class ShieldWrapper(_gym_wrapper_base()):  # type: ignore[misc]  # gymnasium imported late
    """A Gymnasium wrapper that puts :class:`Shield` between the agent and the environment.

    The action goes through the shield; on a discrete grid the shielded torque is rounded down
    to the grid (down is the safe side). The env inside is stepped with a
    :class:`~minerail.control.sim.Command` carrying the shield's hydraulic brake; an action given
    as a ``Command`` proposes its brake to the shield. ``info["shield"]`` has the step's flag,
    the proposed and commanded torque, the hydraulic brake and the episode's counters;
    ``info["action_applied"]`` stays the action actually applied, which is what a learner should
    credit."""

    def __init__(self, env, cfg: TaskSetup | None = None,
                 params: ShieldParams | dict | None = None):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "sim"):
            raise TypeError("ShieldWrapper needs a minerail MineLocoEnv inside")
        self.shield = Shield(base.sim, params)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.shield.reset()
        info["shield"] = {"flag": 0, **self.shield.summary()}
        return obs, info

    def _action_for(self, base, torque: float):
        grid = base.grid
        if base.continuous_action:  # a hair below: float32 rounding must not exceed it
            return np.array([continuous_action(torque, grid.min_nm, grid.max_nm)],
                            dtype=np.float32)
        return grid.action(torque, GRID_FLOOR)

    def step(self, action):
        base = self.env.unwrapped
        brake = 0.0
        if action.__class__ is Command:
            action, brake = action.action, base.brake_of(action.brake_nm)
        proposed = base.torque_of(action)
        t, b, flag = self.shield.filter(proposed, brake)
        out = action if flag == 0 else self._action_for(base, t)
        obs, reward, terminated, truncated, info = self.env.step(Command(out, b))
        info["shield"] = {"flag": flag, "proposed_nm": proposed, "command_nm": t,
                          "brake_nm": b, **self.shield.summary()}
        info["brake_nm"] = b
        return obs, reward, terminated, truncated, info


def wrap_env(env, cfg: TaskSetup | None = None, params: ShieldParams | dict | None = None):
    """``env`` behind the shield (the hook ``minerail train/evaluate --shield`` calls)."""
    return ShieldWrapper(env, cfg, params)
