"""The compiled step of the locomotive: the only place the equations of motion live.

Body:      M dv/dt      = F1 + F2 - R_basic(v) - R_curve(x) - M g sin(theta(x))
Wheelset:  J domega_i/dt = T_i + T_brake,i - r F_i
Creep:     w_i = omega_i r - v,  s_i = w_i / max(|v|, |omega_i r|, v_eps),
           F_i = Polach(s_i, w_i, Q_i)
Loads:     Q_{1,2} = M g cos(theta) / 2 -/+ M a h / wheelbase (axle 1 leads in +x)

Numerics. The slip dynamics are stiff (time constant ~1e-4 s, down to 1e-6 s near standstill),
so each substep is linearly implicit (Rosenbrock-Euler): the creep forces are linearised in the
new slip velocities, F_i(new) ~ F_i + k_i (r dω_i - dv), and the 3x3 linear system for
(dω_1, dω_2, dv) is solved in closed form. Stiction of the running resistance and the hydraulic
brake (which can stop a wheel but never reverse it) are complementarity conditions: a body or
wheel at rest stays at rest while the force needed to hold it is within the available
resistance or brake torque; a body or wheel that would cross zero speed in a substep is stopped
at zero. Work terms use mid-step speeds and the forces actually applied, so the discrete energy
balance (motor work = kinetic + rotational + potential + dissipation) holds to rounding.

The substep is written once, as inline pieces (:func:`_section_at`, :func:`_forces`,
:func:`_substep`, which solves and updates it in the mode its driver picks at compile time,
:func:`_accumulate`, :func:`_disagree`, :func:`_end_forces`), and three drivers run them:
:func:`_fast_pass` (one step of ``dt`` per substep, the state in registers), :func:`_careful_pass`
(the same pieces with refined step lengths where a linearisation check fails) and
:func:`_lane_substep` (the fast pass's substep on one lane of the batched kernel).
:func:`advance` steps one vehicle; :func:`advance_batch` and :func:`advance_rows` step many
independent vehicles (same vehicle and track parameters, own friction and commands) lane by
lane, so that the compiler vectorises the fast pass across vehicles; a lane that leaves the
fast pass is integrated by the single-vehicle code. Both give the same numbers, byte for byte
(tested). Speeds: ``benchmarks/bench_physics.py``.

The vehicle, the adhesion and the track are named bundles, record arrays read by field name
(:mod:`minerail.physics.params`, :mod:`minerail.physics.track`): the public functions take the
bundles, the inline pieces inside take the vehicle's and the adhesion's record (row 0, or a
vehicle's row of the batched adhesion). The state is a float64 vector with the indices ``S_*``
below (docs/model.md, "Data layout", says why).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba as nb
import numpy as np

from minerail.physics.adhesion import FASTMATH, JIT, Coefficients, coefficients, polach
from minerail.physics.envelope import (
    Drive,
    _at_standstill,
    _direction_of,
    _heat_after,
    _hydraulic_brake,
    _motor_torque,
    _thermal_limit,
)

# --- the state vector --------------------------------------------------------------------
STATE_FIELDS = (
    "time_s",
    "position_m",
    "speed_mps",
    "omega1_radps",
    "omega2_radps",
    "accel_mps2",  # low-pass filtered body acceleration (drives the load transfer)
    "creep_force1_n",
    "creep_force2_n",
    "creep1",
    "creep2",
    "load1_n",
    "load2_n",
    "traction_power_w",  # motor shaft power, both axles; negative when regenerating
    "traction_energy_j",  # integral of positive shaft power
    "regen_energy_j",  # integral of negative shaft power, as a positive number
    "creep_loss_j",
    "resistance_loss_j",
    "brake_loss_j",
    "potential_energy_j",
    "spin",  # 1 if any axle spun during the last control step
    "slide",  # 1 if any axle slid during the last control step
    "spin_time_s",
    "slide_time_s",
    "section",  # index of the current track section
    "torque_nm",  # motor torque per axle applied in the last control step
    "brake_nm",  # hydraulic brake command per axle in the last control step
    "reverser",  # +1 forward, -1 reverse (0 counts as forward); changes only at standstill
    "motor_torque_nm",  # motor torque per axle the envelope let through in the last step
    "brake_applied_nm",  # hydraulic brake torque per axle applied in the last step
    "motor_heat",  # the motor's thermal state (I/I_hourly)^2 low-passed; 0 cold (envelope.py)
)
(
    S_T,
    S_X,
    S_V,
    S_W1,
    S_W2,
    S_ACC,
    S_F1,
    S_F2,
    S_CREEP1,
    S_CREEP2,
    S_Q1,
    S_Q2,
    S_POWER,
    S_E_TRAC,
    S_E_REGEN,
    S_E_CREEP,
    S_E_RES,
    S_E_BRAKE,
    S_E_POT,
    S_SPIN,
    S_SLIDE,
    S_SPIN_TIME,
    S_SLIDE_TIME,
    S_SEC,
    S_TORQUE,
    S_BRAKE,
    S_REVERSER,
    S_MOTOR_TORQUE,
    S_BRAKE_APPLIED,
    S_HEAT,
) = range(len(STATE_FIELDS))
N_STATE = len(STATE_FIELDS)

ACCEL_FILTER_S = 0.02  # time constant of the acceleration used for quasi-static load transfer
TINY = 1e-30  # speeds and accelerations below this are zero
MAX_SWEEPS = 8  # passes of the complementarity loop; 3 fixed/free switches at most are needed
# Refinement where the linearised creep force is visibly wrong (a wheel breaking away over the
# peak of the creep curve, or being caught again): a substep whose slip change moves Polach's
# gradient e by more than LIN_DE is checked against the creep force at its end; if they differ
# by more than FORCE_TOL * mu0 * Q the step is retried with a quarter of the step, down to
# dt / REFINE_TICKS. The check reuses the end forces as the next step's start forces, so it
# costs nothing where it accepts.
LIN_DE = 0.05
FORCE_TOL = 0.01
REFINE_TICKS = 64


# every compiled piece of the core: IEEE division (no Python zero-division checks) and fast-math
# without nnan/ninf, so that a NaN or inf still shows up in the state and is detected
CORE = dict(fastmath=FASTMATH, **JIT)


@nb.njit(inline="always", **CORE)
def _sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@nb.njit(inline="always", **CORE)
def _flush(x):
    return 0.0 if abs(x) < TINY else x


@nb.njit(inline="always", **CORE)
def form_commands(state, veh, torque_nm, brake_nm, dt_control_s):
    """The torques of one control step from the commands and the state at its start: the motor
    torque through the traction envelope and the hydraulic brake through its build-up
    (:mod:`minerail.physics.envelope`). Records commands and applied torques in the state and
    returns (motor torque per axle, hydraulic brake per axle). The ideal vehicle: the commands
    clipped to +-T_max and [0, B_max]; a NaN brake makes the torque NaN. ``veh`` is the
    vehicle record (row 0 of the vehicle bundle). Inlined, with the envelope's bodies, into
    :func:`advance` and the batched kernel."""
    state[S_TORQUE] = torque_nm
    state[S_BRAKE] = brake_nm
    tq = _motor_torque(veh, torque_nm, Drive(state[S_W1], state[S_W2], state[S_V],
                                             state[S_REVERSER], state[S_F1], state[S_F2]),
                       dt_control_s)
    if veh.ideal == 0.0 and veh.tau_heat > 0.0:
        heat = _heat_after(veh, state[S_HEAT], state[S_MOTOR_TORQUE], dt_control_s)
        state[S_HEAT] = heat
        lim = _thermal_limit(veh, heat, dt_control_s)
        if tq > lim:
            tq = lim
        elif tq < -lim:
            tq = -lim
    b = _hydraulic_brake(veh, brake_nm, state[S_BRAKE_APPLIED], dt_control_s)
    if b != b:
        tq = b
        b = 0.0
    state[S_MOTOR_TORQUE] = tq
    state[S_BRAKE_APPLIED] = b
    return tq, b


@nb.njit(**JIT)
def set_reverser(state, vehicle, direction):
    """Set the reverser to ``direction`` (+1 forward, -1 reverse). Accepted only at standstill
    (vehicle and wheels within the stop speed) or if it is already set so; returns whether the
    reverser now points that way."""
    d = -1.0 if direction < 0.0 else 1.0
    now = -1.0 if state[S_REVERSER] < 0.0 else 1.0
    if d == now:
        state[S_REVERSER] = d
        return True
    if _at_standstill(vehicle[0], state[S_V], state[S_W1], state[S_W2]):
        state[S_REVERSER] = d
        return True
    return False


@nb.njit(**JIT)
def section_index(track, x, hint):
    """Index of the section containing ``x``; before the start the first, past the end the last."""
    n = track.shape[0]
    i = min(max(hint, 0), n - 1)
    while i > 0 and x < track[i].start:
        i -= 1
    while i < n - 1 and x >= track[i].end:
        i += 1
    return i


@nb.njit(inline="always", **CORE)
def _track_consts(track, sec, weights, curve_a, curve_b, davis_a):
    """Normal load, grade force along +x and static (breakaway) resistance on section ``sec``:
    basic resistance plus the curve resistance A/(R - B) N/kN. ``weights`` = (weight of the
    train, weight on the driven axles)."""
    weight, adh_weight = weights
    q_total = adh_weight * track[sec].cos
    grade_force = weight * track[sec].sin
    radius = track[sec].radius
    res_curve = 0.0
    if radius > 0.0:
        res_curve = weight * 1e-3 * curve_a / max(radius - curve_b, 1.0)
    return q_total, grade_force, weight * davis_a + res_curve


@nb.njit(inline="always", **CORE)
def _running_resistance(res_static, res_b, res_c, v):
    """Davis form: static part plus (b |v| + c v^2) times the weight (in ``res_b``, ``res_c``)."""
    av = abs(v)
    return res_static + (res_b + res_c * av) * av


@nb.njit(inline="always", **CORE)
def _axle_loads(q_total, dq):
    """Leading (1) and trailing (2) axle loads with the load transfer ``dq`` = M a h / wheelbase,
    each kept within 5 % to 95 % of the total."""
    q1 = min(max(0.5 * q_total - dq, 0.05 * q_total), 0.95 * q_total)
    return q1, q_total - q1


@nb.njit(inline="always", **CORE)
def track_forces(vehicle, track, sec, v):
    """Forces from the track on section ``sec`` at speed ``v``: (total normal load, grade force
    along +x, static resistance, running resistance), all in N and all >= 0 but the grade.
    ``vehicle`` and ``track`` are the bundles."""
    veh = vehicle[0]
    weight = veh.mass * veh.g
    q_total, grade_force, res_static = _track_consts(track, sec, (weight, veh.adh_mass * veh.g),
                                                     veh.curve_a, veh.curve_b, veh.davis_a)
    res_run = _running_resistance(res_static, weight * veh.davis_b, weight * veh.davis_c, v)
    return q_total, grade_force, res_static, res_run


@nb.njit(inline="always", **CORE)
def _transfer(mh, hc_l, car_weight, car_a, car_b, car_grade, v, acc):
    """The load transfer dq (N) off the leading axle: the locomotive's inertia at its centre of
    gravity, M_L a h / l (``mh`` a), and the coupler force of the cars at coupler height h_c,
    F_c = -(M_c a + R_c), whose moment moves F_c h_c / l onto the leading axle; R_c is the
    cars' grade force ``car_grade`` and running resistance W_c (a_c + b_c |v|) sign(v).
    ``mh`` is (M_L h + M_c h_c) / l, ``hc_l`` h_c / l."""
    av = abs(v)
    res = car_weight * (car_a + car_b * av)
    if v < 0.0:
        res = -res
    elif v == 0.0:
        res = 0.0
    return mh * acc + hc_l * (car_grade + res)


@nb.njit(inline="always", **CORE)
def axle_loads(vehicle, q_total, accel_mps2):
    """Normal loads (leading axle 1, trailing axle 2) with quasi-static load transfer: the
    locomotive's inertia and the cars' at coupler height (their grade force and running
    resistance are left out here; :func:`axle_loads_on` has them)."""
    veh = vehicle[0]
    mh = (veh.adh_mass * veh.cg_height + veh.car_mass * veh.coupler_height) / veh.wheelbase
    return _axle_loads(q_total, mh * accel_mps2)


@nb.njit(inline="always", **CORE)
def axle_loads_on(vehicle, track, sec, v, accel_mps2):
    """The normal loads the physics core gives on section ``sec`` at speed ``v`` and body
    acceleration ``accel_mps2``: the locomotive's inertia and the cars' coupler force with
    their grade force and running resistance (:func:`_transfer`)."""
    veh = vehicle[0]
    q_total, _grade, _rs, _res = track_forces(vehicle, track, sec, v)
    hc_l = veh.coupler_height / veh.wheelbase
    mh = (veh.adh_mass * veh.cg_height + veh.car_mass * veh.coupler_height) / veh.wheelbase
    car_weight = veh.car_mass * veh.g
    return _axle_loads(q_total, _transfer(mh, hc_l, car_weight, veh.car_davis_a,
                                          veh.car_davis_b, car_weight * track[sec].sin, v,
                                          accel_mps2))


# --- the quantities of a substep, as named tuples ----------------------------------------
# Values, not arrays: after inlining they live in registers, and the pieces below read them by
# name. The single-vehicle passes build them in :func:`_vehicle`, :func:`_grip`,
# :func:`_section`, :func:`_load`, :func:`_forces`, :func:`_update` and :func:`_accumulate`;
# the lanes kernel fills the same tuples from its scratch rows (``_lane_*``).
_Vehicle = namedtuple("_Vehicle", (
    "mass",  # the mass the body equation accelerates, kg
    "inertia",  # one wheelset, kg m^2
    "r",  # wheel radius, m
    "weight",  # of the train, N
    "adh_weight",  # on the driven axles, N
    "mh",  # load-transfer factor (M_loco h + M_cars h_c) / wheelbase, kg
    "hc_l",  # coupler height over wheelbase
    "car_weight", "car_a", "car_b",  # the cars' weight, N, and running resistance per weight
    "res_b",  # Davis b times the weight, N s/m
    "res_c",  # Davis c times the weight, N s^2/m^2
    "davis_a", "curve_a", "curve_b", "veps",
    "c_eps",  # pi G a b c11 / 4, N
    "spin_creep", "spin_vel",
    "dt",  # the substep, s
    "alpha",  # weight of the acceleration filter over one substep dt
    "inv_dt",
    "chain",  # the axles are chain-coupled (the careful pass only)
))
_Grip = namedtuple("_Grip", ("coef",  # Polach's Coefficients (adhesion.py)
                             "tol"))  # FORCE_TOL mu0, N per N of axle load
_Section = namedtuple("_Section", ("sec", "lo", "hi", "q_total", "grade_force", "res_static",
                                   "car_grade"))  # the cars' grade force, N
_Body = namedtuple("_Body", ("x", "v", "w1", "w2", "acc"))
_Forces = namedtuple("_Forces", ("res_run", "q1", "q2", "f1", "k1", "e1", "f2", "k2", "e2"))
_Work = namedtuple("_Work", ("fe1", "fe2", "power", "d_creep", "d_brake", "d_res", "d_pot",
                             "spin", "slide"))
_Tally = namedtuple("_Tally", ("fe1", "fe2", "power", "e_trac", "e_regen", "e_creep", "e_res",
                               "e_brake", "e_pot", "spin_time", "slide_time", "spun", "slid"))
# The solver's groups: a control step's commands, a substep's length, the masses a solution
# accelerates, what drives them, which of them are held at rest, and the solved increments.
_Control = namedtuple("_Control", (
    "tq",  # motor torque per axle, N m (0 while the electric brake acts)
    "bcmd",  # brake torque per axle, N m: hydraulic plus electric (:func:`_brakes`)
    "braking",  # bcmd > 0
    "esh",  # the electric brake's share of bcmd (its work is regenerated)
    "n_sub",  # substeps of the control step
))
_Step = namedtuple("_Step", ("h",  # the step, s
                             "inv_h",  # 1 / h, 1/s
                             "alpha_h"))  # weight of the acceleration filter over h
_Masses = namedtuple("_Masses", ("inertia",  # of a wheel (of the pair when chained), kg m^2
                                 "r",  # wheel radius, m
                                 "mass"))  # the body's, kg
_Drive = namedtuple("_Drive", ("t1", "t2",  # torque on wheelset 1 and 2, N m
                               "e_body"))  # force on the body besides the creep forces, N
_Fixed = namedtuple("_Fixed", ("w1", "w2", "v"))  # wheel 1, wheel 2, the body held at rest
_Delta = namedtuple("_Delta", ("dw1", "dw2", "dv"))  # the increments, rad/s and m/s


@nb.njit(inline="always", **CORE)
def _vehicle(veh, dt):
    """The vehicle's constants of a substep ``dt`` from its record (both integrators)."""
    mass = veh.mass
    weight = mass * veh.g
    adh_mass = veh.adh_mass
    return _Vehicle(mass, veh.inertia, veh.radius, weight, adh_mass * veh.g,
                    (adh_mass * veh.cg_height + veh.car_mass * veh.coupler_height)
                    / veh.wheelbase, veh.coupler_height / veh.wheelbase,
                    veh.car_mass * veh.g, veh.car_davis_a, veh.car_davis_b,
                    weight * veh.davis_b, weight * veh.davis_c, veh.davis_a, veh.curve_a,
                    veh.curve_b, veh.veps, 0.25 * math.pi * veh.contact, veh.spin_creep,
                    veh.spin_vel, dt, min(1.0, dt / ACCEL_FILTER_S), 1.0 / dt,
                    veh.chain != 0.0)


@nb.njit(inline="always", **CORE)
def _masses(k):
    """The masses of the vehicle constants ``k`` that a substep's solution accelerates."""
    return _Masses(k.inertia, k.r, k.mass)


@nb.njit(inline="always", **CORE)
def _grip(adh):
    """Polach's coefficients of one vehicle's adhesion record, unpacked for :func:`polach`, and
    the force tolerance of the linearisation checks."""
    return _Grip(coefficients(adh), FORCE_TOL * adh.mu0)


@nb.njit(inline="always", **CORE)
def _section(track, sec, k):
    """Constants of section ``sec``: the interval [lo, hi) that maps to it (open towards the
    ends of the track) and :func:`_track_consts`."""
    n = track.shape[0]
    lo = -math.inf if sec == 0 else track[sec].start
    hi = math.inf if sec == n - 1 else track[sec].end
    q_total, grade_force, res_static = _track_consts(track, sec, (k.weight, k.adh_weight),
                                                     k.curve_a, k.curve_b, k.davis_a)
    return _Section(sec, lo, hi, q_total, grade_force, res_static,
                    k.car_weight * track[sec].sin)


@nb.njit(inline="always", **CORE)
def _section_at(track, x, sc, k):
    """The section at ``x``: ``sc`` while ``x`` lies in it, else looked up from there."""
    if x < sc.lo or x >= sc.hi:
        return _section(track, section_index(track, x, sc.sec), k)
    return sc


@nb.njit(inline="always", **CORE)
def _forces(b, sc, k, g):
    """Running resistance, axle loads and creep forces (with slopes and de/dw) at a state."""
    v = b.v
    res_run = _running_resistance(sc.res_static, k.res_b, k.res_c, v)
    q1, q2 = _axle_loads(sc.q_total, _transfer(k.mh, k.hc_l, k.car_weight, k.car_a, k.car_b,
                                               sc.car_grade, v, b.acc))
    av = abs(v)
    wr1 = b.w1 * k.r
    wr2 = b.w2 * k.r
    f1, k1, e1 = polach(wr1 - v, max(av, abs(wr1), k.veps), q1, g.coef, k.c_eps)
    f2, k2, e2 = polach(wr2 - v, max(av, abs(wr2), k.veps), q2, g.coef, k.c_eps)
    return _Forces(res_run, q1, q2, f1, k1, e1, f2, k2, e2)


@nb.njit(inline="always", **CORE)
def _no_forces(q1, q2):
    """Forces not evaluated yet: only the axle loads (as recorded in the state) are known."""
    return _Forces(0.0, q1, q2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@nb.njit(inline="always", **CORE)
def _disagree(f, fe1, fe2, tol):
    """The linearised creep forces ``fe1``, ``fe2`` of a substep differ from the creep forces
    ``f`` at its end by more than ``tol`` (FORCE_TOL mu0) times the axle load."""
    return abs(f.f1 - fe1) > tol * f.q1 or abs(f.f2 - fe2) > tol * f.q2


@nb.njit(inline="always", **CORE)
def _far(f, r, d):
    """The substep's increments ``d`` moved a wheel's slip far along the creep curve (Polach's
    gradient e by more than LIN_DE): its linearisation is to be checked against the forces at
    its end."""
    return f.e1 * abs(r * d.dw1 - d.dv) > LIN_DE or f.e2 * abs(r * d.dw2 - d.dv) > LIN_DE


@nb.njit(inline="always", **CORE)
def _solve(dt, m, drive, f, b, fixed):
    """Closed-form solution of the linearly implicit substep ``dt`` for (dω1, dω2, dv): the
    masses ``m`` (:data:`_Masses`) under ``drive`` (:data:`_Drive`) and the creep forces and
    slopes of ``f``; a wheel or the body held (``fixed``, :data:`_Fixed`) stops from its speed
    in ``b``."""
    inertia, r, mass = m.inertia, m.r, m.mass
    t1, t2, e_body = drive.t1, drive.t2, drive.e_body
    f1, k1, f2, k2 = f.f1, f.k1, f.f2, f.k2
    if fixed.w1:
        a1 = -b.w1
        b1 = 0.0
    else:
        inv = 1.0 / (inertia + dt * r * r * k1)
        a1 = dt * (t1 - r * f1) * inv
        b1 = dt * r * k1 * inv
    if fixed.w2:
        a2 = -b.w2
        b2 = 0.0
    else:
        inv = 1.0 / (inertia + dt * r * r * k2)
        a2 = dt * (t2 - r * f2) * inv
        b2 = dt * r * k2 * inv
    if fixed.v:
        dv = -b.v
    else:
        num = f1 + f2 + k1 * r * a1 + k2 * r * a2 + e_body
        dv = dt * num / (mass - dt * (k1 * (r * b1 - 1.0) + k2 * (r * b2 - 1.0)))
    return a1 + b1 * dv, a2 + b2 * dv, dv


@nb.njit(inline="always", **CORE)
def _solve_free(dt, m, drive, f):
    """:func:`_solve` with nothing fixed (the common case), multiplied through by both wheel
    denominators so that only one division lies on the dependency chain."""
    inertia, r, mass = m.inertia, m.r, m.mass
    t1, t2, e_body = drive.t1, drive.t2, drive.e_body
    f1, k1, f2, k2 = f.f1, f.k1, f.f2, f.k2
    d1 = inertia + dt * r * r * k1
    d2 = inertia + dt * r * r * k2
    inv1 = 1.0 / d1  # off the dependency chain: ready before dv
    inv2 = 1.0 / d2
    g1 = dt * (t1 - r * f1)
    g2 = dt * (t2 - r * f2)
    num = dt * ((f1 + f2 + e_body) * (d1 * d2) + k1 * r * g1 * d2 + k2 * r * g2 * d1)
    dv = num / (mass * (d1 * d2) + dt * inertia * (k1 * d2 + k2 * d1))
    return (g1 + dt * r * k1 * dv) * inv1, (g2 + dt * r * k2 * dv) * inv2, dv


@nb.njit(inline="always", **CORE)
def _complementarity(st, m, cmd, b, f, sc):
    """The substep's solution with stiction of the body and the hydraulic brake on each wheel as
    complementarity conditions (fixed/free switching, at most a few sweeps): the step ``st``
    (:data:`_Step`), the masses ``m`` (:data:`_Masses`), the commands ``cmd``
    (:data:`_Control`), the body ``b``, its forces ``f`` and the section ``sc``."""
    dt, inv_dt = st.h, st.inv_h
    inertia, r, mass = m.inertia, m.r, m.mass
    tq, bcmd, braking = cmd.tq, cmd.bcmd, cmd.braking
    v, w1, w2 = b.v, b.w1, b.w2
    f1, k1, f2, k2 = f.f1, f.k1, f.f2, f.k2
    grade_force, res_run, res_static = sc.grade_force, f.res_run, sc.res_static
    # Complementarity: a braked wheel at rest starts fixed (held by the brake), a body at
    # rest starts fixed (held by stiction); each is released if the holding force exceeds
    # what is available. Anything crossing zero within the substep stops at zero.
    dir1 = _sign(w1)
    dir2 = _sign(w2)
    dirv = _sign(v)
    fix1 = braking and dir1 == 0.0
    fix2 = braking and dir2 == 0.0
    fixv = dirv == 0.0
    hold1 = fix1
    hold2 = fix2
    holdv = fixv
    dw1 = 0.0
    dw2 = 0.0
    dv = 0.0
    for _sweep in range(MAX_SWEEPS):
        t1 = tq if fix1 else tq - bcmd * dir1
        t2 = tq if fix2 else tq - bcmd * dir2
        e_body = -grade_force if fixv else -grade_force - dirv * res_run
        if fix1 or fix2 or fixv:
            dw1, dw2, dv = _solve(dt, m, _Drive(t1, t2, e_body), f, b, _Fixed(fix1, fix2, fixv))
        else:
            dw1, dw2, dv = _solve_free(dt, m, _Drive(t1, t2, e_body), f)
        changed = False
        if hold1:
            need = inertia * dw1 * inv_dt - tq + r * (f1 + k1 * (r * dw1 - dv))
            if abs(need) > bcmd:
                fix1 = False
                hold1 = False
                dir1 = -_sign(need)
                changed = True
        elif braking and not fix1 and (w1 + dw1) * dir1 < 0.0:
            fix1 = True
            changed = True
        if hold2:
            need = inertia * dw2 * inv_dt - tq + r * (f2 + k2 * (r * dw2 - dv))
            if abs(need) > bcmd:
                fix2 = False
                hold2 = False
                dir2 = -_sign(need)
                changed = True
        elif braking and not fix2 and (w2 + dw2) * dir2 < 0.0:
            fix2 = True
            changed = True
        if holdv:
            need = (mass * dv * inv_dt - (f1 + k1 * (r * dw1 - dv))
                    - (f2 + k2 * (r * dw2 - dv)) + grade_force)
            if abs(need) > res_static:
                fixv = False
                holdv = False
                dirv = -_sign(need)
                res_run = res_static
                changed = True
        elif not fixv and (v + dv) * dirv < 0.0:
            fixv = True
            changed = True
        if not changed:
            break
    return dw1, dw2, dv


@nb.njit(inline="always", **CORE)
def _free_step(h, k, tq, b, f, sc):
    """The free solution of a substep ``h`` (no brake, no stiction) and whether it holds: the
    body moves and does not cross zero speed."""
    dirv = _sign(b.v)
    dw1, dw2, dv = _solve_free(h, _masses(k), _Drive(tq, tq, -sc.grade_force - dirv * f.res_run),
                               f)
    return dw1, dw2, dv, dirv != 0.0 and (b.v + dv) * dirv >= 0.0


@nb.njit(inline="always", **CORE)
def _solve_step(st, k, cmd, b, f, sc, complementarity):
    """The increments (:data:`_Delta`) of a substep ``st`` (:data:`_Step`) under ``cmd``
    (:data:`_Control`): the free solution where it holds (moving, no brake), else
    ``complementarity`` (:func:`_complementarity`, inlined in the fast pass, or its compiled
    call in the careful pass)."""
    if not cmd.braking and _sign(b.v) != 0.0:
        dw1, dw2, dv, free = _free_step(st.h, k, cmd.tq, b, f, sc)
        if free:
            return _Delta(dw1, dw2, dv)
    dw1, dw2, dv = complementarity(st, _masses(k), cmd, b, f, sc)
    return _Delta(dw1, dw2, dv)


@nb.njit(inline="always", **CORE)
def _flags(om, v_new, av, r, veps, spin_creep, spin_vel):
    """(spin, slide) of one axle at the new state: |creep| > spin_creep and |slip| > spin_vel,
    written without the division of the creep."""
    slip = om * r - v_new
    aslip = abs(slip)
    den = max(av, abs(om * r), veps)
    if aslip > spin_creep * den and aslip > spin_vel:
        direction = _sign(v_new) if av > veps else _sign(om)
        d = slip * direction
        return d > 0.0, d < 0.0
    return False, False


@nb.njit(inline="always", **CORE)
def _slipping(b, k):
    """A wheel spins or slides at the state ``b`` (its slip keeps moving: the careful pass)."""
    av = abs(b.v)
    s1, l1 = _flags(b.w1, b.v, av, k.r, k.veps, k.spin_creep, k.spin_vel)
    s2, l2 = _flags(b.w2, b.v, av, k.r, k.veps, k.spin_creep, k.spin_vel)
    return s1 or l1 or s2 or l2


@nb.njit(inline="always", **CORE)
def _update(st, k, cmd, b, f, d, grade_force):
    """The new state from the solved increments ``d`` (:data:`_Delta`) of the substep ``st``
    (:data:`_Step`) under ``cmd`` (:data:`_Control`), and the work of each force over it.

    The brake torque and the resistance force are what the solution actually applied (impulse
    minus the other forces' impulse), so the energy balance closes to rounding; the share
    ``esh`` of the brake's work is the electric brake's (regenerated: negative shaft power),
    the rest the hydraulic brake's (dissipated). Returns the
    new body (position, speeds, filtered acceleration) and the :class:`_Work`: the applied
    creep forces, the motor power, the dissipated creep, brake and resistance work, the
    potential energy gained and the spin/slide flags at the new state."""
    h, inv_h, alpha_h = st.h, st.inv_h, st.alpha_h
    tq, braking, esh = cmd.tq, cmd.braking, cmd.esh
    dw1, dw2, dv = d.dw1, d.dw2, d.dv
    r = k.r
    fe1 = f.f1 + f.k1 * (r * dw1 - dv)
    fe2 = f.f2 + f.k2 * (r * dw2 - dv)
    v_mid = b.v + 0.5 * dv
    w1_mid = b.w1 + 0.5 * dw1
    w2_mid = b.w2 + 0.5 * dw2
    power = tq * (w1_mid + w2_mid)
    d_creep = (fe1 * (r * w1_mid - v_mid) + fe2 * (r * w2_mid - v_mid)) * h
    d_brake = 0.0
    if braking:
        d_brake = -((k.inertia * dw1 - (tq - r * fe1) * h) * w1_mid
                    + (k.inertia * dw2 - (tq - r * fe2) * h) * w2_mid)
        if esh != 0.0:
            power -= esh * d_brake * inv_h
            d_brake -= esh * d_brake
    d_res = -(k.mass * dv - (fe1 + fe2 - grade_force) * h) * v_mid
    dx = v_mid * h
    d_pot = grade_force * dx
    v_new = b.v + dv
    w1_new = b.w1 + dw1
    w2_new = b.w2 + dw2
    acc_new = b.acc + (dv * inv_h - b.acc) * alpha_h
    av = abs(v_new)
    s1, l1 = _flags(w1_new, v_new, av, r, k.veps, k.spin_creep, k.spin_vel)
    s2, l2 = _flags(w2_new, v_new, av, r, k.veps, k.spin_creep, k.spin_vel)
    return (_Body(b.x + dx, v_new, w1_new, w2_new, acc_new),
            _Work(fe1, fe2, power, d_creep, d_brake, d_res, d_pot, s1 or s2, l1 or l2))


@nb.njit(inline="always", **CORE)
def _accumulate(h, t, w):
    """A substep of length ``h`` with work ``w`` added to the tally: the applied forces and
    power, the energy integrals (traction and regeneration split by the sign of the shaft
    power) and the spin/slide records."""
    e_trac = t.e_trac
    e_regen = t.e_regen
    if w.power >= 0.0:
        e_trac += w.power * h
    else:
        e_regen -= w.power * h
    spun = t.spun
    spin_time = t.spin_time
    if w.spin:
        spun = True
        spin_time += h
    slid = t.slid
    slide_time = t.slide_time
    if w.slide:
        slid = True
        slide_time += h
    return _Tally(w.fe1, w.fe2, w.power, e_trac, e_regen, t.e_creep + w.d_creep,
                  t.e_res + w.d_res, t.e_brake + w.d_brake, t.e_pot + w.d_pot, spin_time,
                  slide_time, spun, slid)


@nb.njit(**CORE)
def _chain_solve(st, k, cmd, b, f, sc):
    """The substep of chain-coupled axles (one rotation for both wheelsets, that of wheel 1 in
    ``b``): the two-wheel solution with the pair as one wheel of inertia 2 J under both torques,
    brakes and creep forces (linearised with the summed slope) and the second wheel absent.
    Returns the increments (dω, dω, dv) (:data:`_Delta`)."""
    v = b.v
    pair = _Masses(2.0 * k.inertia, k.r, k.mass)
    one = _Forces(f.res_run, f.q1, f.q2, f.f1 + f.f2, f.k1 + f.k2, 0.0, 0.0, 0.0, 0.0)
    dirv = _sign(v)
    if not cmd.braking and dirv != 0.0:
        dw, _dw2, dv = _solve_free(st.h, pair,
                                   _Drive(2.0 * cmd.tq, 0.0, -sc.grade_force - dirv * f.res_run),
                                   one)
        if (v + dv) * dirv >= 0.0:
            return _Delta(dw, dw, dv)
    dw, _dw2, dv = _complementarity(st, pair, _Control(2.0 * cmd.tq, 2.0 * cmd.bcmd, cmd.braking,
                                                       cmd.esh, cmd.n_sub),
                                    _Body(b.x, v, b.w1, 0.0, b.acc), one, sc)
    return _Delta(dw, dw, dv)


# The careful pass calls these as functions (not inlined): it is the slow path, and inlining
# the creep forces four more times into the core would triple its compile time. (It inlines
# :func:`_update`: as a call passing some 50 values it cost the spinning workloads 5-13 %.)
_forces_call = nb.njit(**CORE)(_forces.py_func)
_complementarity_call = nb.njit(**CORE)(_complementarity.py_func)


# The substep's solution and update, written once (:func:`_substep`); the mode is the driver's
# compile-time choice of ``solve`` (a compiled function as an argument, each driver compiled
# for its own): the fast pass inlines the complementarity, the careful pass calls it (and
# solves chain-coupled axles), a lane of the batched kernel takes the free solution only.
@nb.njit(inline="always", **CORE)
def _solve_fast(st, k, cmd, b, f, sc):
    """The fast pass's solution: :func:`_solve_step` with :func:`_complementarity` inlined.
    Returns (increments, True)."""
    return _solve_step(st, k, cmd, b, f, sc, _complementarity), True


@nb.njit(inline="always", **CORE)
def _solve_careful(st, k, cmd, b, f, sc):
    """The careful pass's solution: :func:`_chain_solve` for chain-coupled axles, else
    :func:`_solve_step` with the complementarity's compiled call. Returns (increments,
    True)."""
    if k.chain:
        return _chain_solve(st, k, cmd, b, f, sc), True
    return _solve_step(st, k, cmd, b, f, sc, _complementarity_call), True


@nb.njit(inline="always", **CORE)
def _solve_lane(st, k, cmd, b, f, sc):
    """A lane's solution: the free one (:func:`_free_step`, no brake) and whether it holds."""
    dw1, dw2, dv, free = _free_step(st.h, k, cmd.tq, b, f, sc)
    return _Delta(dw1, dw2, dv), free


@nb.njit(inline="always", **CORE)
def _substep(st, k, cmd, b, f, sc, solve):
    """One substep ``st`` (:data:`_Step`) under ``cmd`` (:data:`_Control`) from the body ``b``
    with the forces ``f`` on section ``sc`` at its start, in the mode ``solve``
    (:func:`_solve_fast`, :func:`_solve_careful` or :func:`_solve_lane`), and its update
    (:func:`_update`): (the solution holds, the step is to be checked against the forces at its
    end (:func:`_far`), the new body, the work). The drivers evaluate the forces, check the
    linearisation and accumulate the work where each needs them."""
    d, free = solve(st, k, cmd, b, f, sc)
    b_n, w = _update(st, k, cmd, b, f, d, sc.grade_force)
    return free, _far(f, k.r, d), b_n, w


@nb.njit(inline="always", **CORE)
def _end_forces(track, b, sc, k, g):
    """The section and the creep forces at the end ``b`` of a checked substep (a call: rare)."""
    sc_n = _section_at(track, b.x, sc, k)
    return sc_n, _forces_call(b, sc_n, k, g)


@nb.njit(inline="always", **CORE)
def _creep(om, v, r, veps):
    return (om * r - v) / max(abs(v), abs(om * r), veps)


@nb.njit(inline="always", **CORE)
def _store(state, b, t, f, sc, n_sub, dt, k):
    """Write the integrated state back after ``n_sub`` substeps: the body ``b``, the tally
    ``t``, the axle loads of the forces ``f`` last evaluated, the section ``sc`` and the creep
    of each axle at the end."""
    state[S_T] = state[S_T] + n_sub * dt  # one rounding per control step, not one per substep
    state[S_X] = b.x
    state[S_V] = b.v
    state[S_W1] = b.w1
    state[S_W2] = b.w2
    state[S_ACC] = b.acc
    state[S_F1] = t.fe1
    state[S_F2] = t.fe2
    state[S_Q1] = f.q1
    state[S_Q2] = f.q2
    state[S_POWER] = t.power
    state[S_E_TRAC] = t.e_trac
    state[S_E_REGEN] = t.e_regen
    state[S_E_CREEP] = t.e_creep
    state[S_E_RES] = t.e_res
    state[S_E_BRAKE] = t.e_brake
    state[S_E_POT] = t.e_pot
    state[S_SPIN] = 1.0 if t.spun else 0.0
    state[S_SLIDE] = 1.0 if t.slid else 0.0
    state[S_SPIN_TIME] = t.spin_time
    state[S_SLIDE_TIME] = t.slide_time
    state[S_SEC] = sc.sec
    state[S_CREEP1] = _creep(b.w1, b.v, k.r, k.veps)
    state[S_CREEP2] = _creep(b.w2, b.v, k.r, k.veps)


@nb.njit(inline="always", **CORE)
def _load(state):
    """The state vector's integrated quantities: (body, tally, recorded axle loads). Values
    that decay geometrically at standstill would become subnormal (and slow); below TINY they
    are zero. Once per control step is enough: a substep shrinks them by 1e-3 at most."""
    b = _Body(state[S_X], _flush(state[S_V]), _flush(state[S_W1]), _flush(state[S_W2]),
              _flush(state[S_ACC]))
    t = _Tally(state[S_F1], state[S_F2], state[S_POWER], state[S_E_TRAC], state[S_E_REGEN],
               state[S_E_CREEP], state[S_E_RES], state[S_E_BRAKE], state[S_E_POT],
               state[S_SPIN_TIME], state[S_SLIDE_TIME], state[S_SPIN] > 0.0,
               state[S_SLIDE] > 0.0)
    return b, t, _no_forces(state[S_Q1], state[S_Q2])


@nb.njit(inline="always", **CORE)
def _fast_pass(track, k, g, cmd, b, t, f, sc):
    """All ``cmd.n_sub`` substeps of ``k.dt`` with one linearly implicit step each and no calls
    (so the state stays in registers). A substep that moved a wheel's slip far along the creep
    curve (:func:`_far`) is checked: its linearised creep forces must agree with the creep
    forces at its end, which are the next substep's start forces, so the check costs one
    creep-force evaluation after the last substep only. Returns (every check passed, body,
    tally, forces, section); where every check passes, the careful pass would accept every
    substep as this pass made it, so its result is the careful one."""
    st = _Step(k.dt, k.inv_dt, k.alpha)
    check = False
    failed = False
    for _ in range(cmd.n_sub):
        sc = _section_at(track, b.x, sc, k)
        f = _forces(b, sc, k, g)
        if check and _disagree(f, t.fe1, t.fe2, g.tol):
            failed = True  # finish the pass (cheaper than leaving the loop), then redo
        _free, check, b, w = _substep(st, k, cmd, b, f, sc, _solve_fast)
        t = _accumulate(k.dt, t, w)
    if check and not failed:  # the last substep's end forces (the careful pass's check)
        sc_n, f_n = _end_forces(track, b, sc, k, g)
        if _disagree(f_n, t.fe1, t.fe2, g.tol):
            failed = True
        else:  # what the careful pass records after a checked last substep
            sc, f = sc_n, f_n
    return not failed, b, t, f, sc


@nb.njit(_nrt=False, **CORE)
def _careful_pass(state, k, g, track, cmd):
    """The control step from the state at its start again, with every check of the fast pass,
    integrating a substep whose check fails in shorter steps: a quarter each time, down to
    dt / REFINE_TICKS, growing back after. A call of its own: it is the rare, slow path."""
    dt = k.dt
    n_sub = cmd.n_sub
    b, t, f = _load(state)
    if k.chain:  # the chain keeps both wheelsets at one speed
        w = 0.5 * (b.w1 + b.w2)
        b = _Body(b.x, b.v, w, w, b.acc)
    sc = _section(track, section_index(track, b.x, int(state[S_SEC])), k)
    tick = dt / REFINE_TICKS
    have = False  # the forces at the current state are known (from a checked substep's end)
    for _ in range(n_sub):
        left = REFINE_TICKS  # ticks of this substep still to integrate
        ticks = REFINE_TICKS
        h = dt
        inv_h = 1.0 / dt
        alpha_h = min(1.0, dt / ACCEL_FILTER_S)
        while True:
            if not have:
                sc = _section_at(track, b.x, sc, k)
                f = _forces_call(b, sc, k, g)
            _free, checked, b_n, w = _substep(_Step(h, inv_h, alpha_h), k, cmd, b, f, sc,
                                              _solve_careful)
            if checked:
                sc_n, f_n = _end_forces(track, b_n, sc, k, g)
                if ticks > 1 and _disagree(f_n, w.fe1, w.fe2, g.tol):
                    ticks = max(ticks // 4, 1)
                    h = ticks * tick
                    inv_h = 1.0 / h
                    alpha_h = min(1.0, h / ACCEL_FILTER_S)
                    have = True  # the forces at the (unchanged) current state are still valid
                    continue
            b = b_n
            t = _accumulate(h, t, w)
            have = checked
            if checked:
                sc, f = sc_n, f_n
            left -= ticks
            if left <= 0:
                break
            ticks = min(ticks * 4, left)  # after a refinement, grow back towards dt
            h = ticks * tick
            inv_h = 1.0 / h
            alpha_h = min(1.0, h / ACCEL_FILTER_S)
    _store(state, b, t, f, sc, n_sub, dt, k)


@nb.njit(inline="always", **CORE)
def _electric_braking(veh, tq, reverser):
    """The formed motor torque ``tq`` is the realistic vehicle's electric brake: a torque
    against the reverser's direction (:func:`minerail.physics.envelope._motor_torque` records
    the brake's magnitude with that sign)."""
    return veh.ideal == 0.0 and tq * _direction_of(reverser) < 0.0


@nb.njit(inline="always", **CORE)
def _brakes(veh, tq, bcmd, reverser):
    """(motor torque, brake torque per axle, electric share of the brake) of a control step.

    The realistic vehicle's electric brake acts like the hydraulic brake: on each axle against
    that axle's own rotation, holding a wheel that stops (the complementarity of
    :func:`_complementarity`), so that it can never motor or turn a wheel backwards; its
    magnitude |tq| joins the hydraulic brake's, and ``esh`` = |tq| / (|tq| + B) is the share of
    the brake work it regenerates. Otherwise ``tq`` drives both axles and esh is 0."""
    if _electric_braking(veh, tq, reverser):
        e = abs(tq)
        total = e + bcmd
        return 0.0, total, e / total
    return tq, bcmd, 0.0


@nb.njit(_nrt=False, **CORE)
def _integrate(state, veh, adh, track, tq, bcmd, n_sub, dt):
    """``n_sub`` substeps of ``dt`` at the constant motor torque ``tq`` and hydraulic brake
    ``bcmd`` per axle (as :func:`form_commands` formed them), for the vehicle and adhesion
    records ``veh`` and ``adh``: the fast pass (:func:`_fast_pass`), and where one of its
    checks fails the careful pass (:func:`_careful_pass`). A control step that starts with a
    wheel spinning or sliding, or with chain-coupled axles, goes to the careful pass
    directly."""
    tq, bcmd, esh = _brakes(veh, tq, bcmd, state[S_REVERSER])
    cmd = _Control(tq, bcmd, bcmd > 0.0, esh, n_sub)
    k = _vehicle(veh, dt)
    g = _grip(adh)
    b, t, f = _load(state)
    if not (k.chain or _slipping(b, k)):
        sc = _section(track, section_index(track, b.x, int(state[S_SEC])), k)
        ok, b, t, f, sc = _fast_pass(track, k, g, cmd, b, t, f, sc)
        if ok:
            _store(state, b, t, f, sc, n_sub, dt, k)
            return
    _careful_pass(state, k, g, track, cmd)


@nb.njit(**JIT)
def is_finite_state(state):
    for i in range(state.shape[0]):
        if not math.isfinite(state[i]):
            return False
    return True


# advance and _integrate keep no reference counts (they allocate nothing; the caller holds the
# arrays): each count is an atomic update, and with form_commands a call of its own they cost a
# control step some 30 ns, 5 % of the single-vehicle speed (docs/model.md, speed).
@nb.njit(_nrt=False, **CORE)
def advance(state, vehicle, adhesion, track, torque_nm, brake_nm, n_sub, dt):
    """One control step: ``n_sub`` physics substeps of ``dt`` at constant torque commands, for
    the vehicle, adhesion and track bundles (:mod:`minerail.physics.params`,
    :mod:`minerail.physics.track`).

    Returns False (and leaves the non-finite state for inspection) if the step failed."""
    veh = vehicle[0]
    state[S_SPIN] = 0.0
    state[S_SLIDE] = 0.0
    tq, b = form_commands(state, veh, torque_nm, brake_nm, n_sub * dt)
    _integrate(state, veh, adhesion[0], track, tq, b, n_sub, dt)
    return is_finite_state(state)


@nb.njit(**JIT)
def substep(state, vehicle, adhesion, track, motor_torque_nm, brake_applied_nm, dt):
    """One physics step ``dt`` at an already formed motor torque and hydraulic brake (the
    ``S_MOTOR_TORQUE`` and ``S_BRAKE_APPLIED`` of the control step it replays); spin/slide
    flags accumulate (they are reset by :func:`advance`)."""
    _integrate(state, vehicle[0], adhesion[0], track, motor_torque_nm, brake_applied_nm,
               np.int64(1), dt)


# Lanes of the batched kernel: vehicles are stepped LANES at a time in a scratch block of
# structure-of-arrays rows with compile-time offsets, so that the compiler can prove the rows
# independent and vectorise the common case without run-time alias checks.
LANES = 64
(_L_TQ, _L_TOL, _L_MU_INF, _L_MU_FALL, _L_B_FALL, _L_KA, _L_KS, _L_X, _L_V, _L_W1, _L_W2,
 _L_ACC, _L_FE1, _L_FE2, _L_Q1, _L_Q2, _L_POWER, _L_E_TRAC, _L_E_REGEN, _L_E_CREEP, _L_E_RES,
 _L_E_BRAKE, _L_E_POT, _L_SPIN_TIME, _L_SLIDE_TIME, _L_SPUN, _L_SLID, _L_LO, _L_HI, _L_Q_TOTAL,
 _L_GRADE_FORCE, _L_RES_STATIC, _L_SEC, _L_CHECK, _L_REDO, _L_ROW, _L_CAR_GRADE) = [
    k * LANES for k in range(37)]
_N_LANE_FIELDS = 37


@nb.njit(inline="always", **CORE)
def _lane_put_section(lane, i, sc):
    lane[_L_SEC + i] = sc.sec
    lane[_L_LO + i] = sc.lo
    lane[_L_HI + i] = sc.hi
    lane[_L_Q_TOTAL + i] = sc.q_total
    lane[_L_GRADE_FORCE + i] = sc.grade_force
    lane[_L_RES_STATIC + i] = sc.res_static
    lane[_L_CAR_GRADE + i] = sc.car_grade


@nb.njit(inline="always", **CORE)
def _lane_section(lane, i):
    return _Section(int(lane[_L_SEC + i]), lane[_L_LO + i], lane[_L_HI + i],
                    lane[_L_Q_TOTAL + i], lane[_L_GRADE_FORCE + i], lane[_L_RES_STATIC + i],
                    lane[_L_CAR_GRADE + i])


@nb.njit(inline="always", **CORE)
def _lane_grip(lane, i):
    return _Grip(Coefficients(lane[_L_MU_INF + i], lane[_L_MU_FALL + i], lane[_L_B_FALL + i],
                              lane[_L_KA + i], lane[_L_KS + i]), lane[_L_TOL + i])


@nb.njit(inline="always", **CORE)
def _lane_body(lane, i):
    return _Body(lane[_L_X + i], lane[_L_V + i], lane[_L_W1 + i], lane[_L_W2 + i],
                 lane[_L_ACC + i])


@nb.njit(inline="always", **CORE)
def _lane_tally(lane, i):
    return _Tally(lane[_L_FE1 + i], lane[_L_FE2 + i], lane[_L_POWER + i], lane[_L_E_TRAC + i],
                  lane[_L_E_REGEN + i], lane[_L_E_CREEP + i], lane[_L_E_RES + i],
                  lane[_L_E_BRAKE + i], lane[_L_E_POT + i], lane[_L_SPIN_TIME + i],
                  lane[_L_SLIDE_TIME + i], lane[_L_SPUN + i] != 0.0, lane[_L_SLID + i] != 0.0)


@nb.njit(inline="always", **CORE)
def _lane_put(lane, i, b, t, f):
    """Body, tally and the axle loads of the forces ``f`` into lane ``i``."""
    lane[_L_X + i] = b.x
    lane[_L_V + i] = b.v
    lane[_L_W1 + i] = b.w1
    lane[_L_W2 + i] = b.w2
    lane[_L_ACC + i] = b.acc
    lane[_L_FE1 + i] = t.fe1
    lane[_L_FE2 + i] = t.fe2
    lane[_L_POWER + i] = t.power
    lane[_L_E_TRAC + i] = t.e_trac
    lane[_L_E_REGEN + i] = t.e_regen
    lane[_L_E_CREEP + i] = t.e_creep
    lane[_L_E_RES + i] = t.e_res
    lane[_L_E_BRAKE + i] = t.e_brake
    lane[_L_E_POT + i] = t.e_pot
    lane[_L_SPIN_TIME + i] = t.spin_time
    lane[_L_SLIDE_TIME + i] = t.slide_time
    lane[_L_SPUN + i] = 1.0 if t.spun else 0.0
    lane[_L_SLID + i] = 1.0 if t.slid else 0.0
    lane[_L_Q1 + i] = f.q1
    lane[_L_Q2 + i] = f.q2


@nb.njit(inline="always", **CORE)
def _lane_load(lane, i, j, tq, g):
    """Lane ``i`` from state row ``j`` as :func:`_integrate` starts it: the motor torque, the
    grip and no check pending (the body, the tally, the loads and the section:
    :func:`_lane_put`, :func:`_lane_put_section`)."""
    lane[_L_ROW + i] = j
    lane[_L_TQ + i] = tq
    lane[_L_TOL + i] = g.tol
    c = g.coef
    lane[_L_MU_INF + i] = c.mu_inf
    lane[_L_MU_FALL + i] = c.mu_fall
    lane[_L_B_FALL + i] = c.b_fall
    lane[_L_KA + i] = c.ka
    lane[_L_KS + i] = c.ks
    lane[_L_CHECK + i] = 0.0
    lane[_L_REDO + i] = 0.0


@nb.njit(inline="always", **CORE)
def _lane_fill(lane, fleet, veh, track, commands, r, n_sub, k):
    """Fill the lanes from ``rows[r:]`` of ``commands`` as :func:`advance` starts each row
    (:func:`integrate_rows`' ``fleet`` and ``commands``; the vehicle record ``veh`` and its
    constants ``k``), with the rows the free fast pass can take; a row it cannot (a wheel
    spinning or sliding, the hydraulic brake commanded, or chain-coupled axles) is integrated
    at once by the single-vehicle integrator. Returns (lanes filled, next row)."""
    states, adh, ok = fleet
    torques, brakes, rows = commands
    n_rows = rows.shape[0]
    dt = k.dt
    m = 0
    while m < LANES and r < n_rows:
        j = rows[r]
        r += 1
        s = states[j]
        s[S_SPIN] = 0.0
        s[S_SLIDE] = 0.0
        tq, bcmd = form_commands(s, veh, torques[j], brakes[j], n_sub * dt)
        b, t, f = _load(s)
        if k.chain or bcmd > 0.0 or _electric_braking(veh, tq, s[S_REVERSER]) or _slipping(b, k):
            _integrate(s, veh, adh[j], track, tq, bcmd, n_sub, dt)
            ok[j] = is_finite_state(s)
        else:
            sc = _section(track, section_index(track, b.x, int(s[S_SEC])), k)
            _lane_load(lane, m, j, tq, _grip(adh[j]))
            _lane_put(lane, m, b, t, f)
            _lane_put_section(lane, m, sc)
            m += 1
    return m, r


@nb.njit(inline="always", **CORE)
def _lane_substep(lane, i, k, dt):
    """One substep of :func:`_fast_pass` on lane ``i``, written without calls or early exits
    so that the compiler vectorises it across the lanes: the free solution (no brake), its
    check of the previous substep and its own linearisation flag; a lane where the free
    solution does not hold or a check fails is marked for redoing."""
    b = _lane_body(lane, i)
    t = _lane_tally(lane, i)
    sc = _lane_section(lane, i)
    g = _lane_grip(lane, i)
    tq = lane[_L_TQ + i]
    f = _forces(b, sc, k, g)
    failed = lane[_L_CHECK + i] != 0.0 and _disagree(f, t.fe1, t.fe2, g.tol)
    free, check, b, w = _substep(_Step(dt, k.inv_dt, k.alpha), k, _Control(tq, 0.0, False, 0.0, 1),
                                 b, f, sc, _solve_lane)
    redo = lane[_L_REDO + i] != 0.0 or failed or not free
    lane[_L_REDO + i] = 1.0 if redo else 0.0
    lane[_L_CHECK + i] = 1.0 if check else 0.0
    _lane_put(lane, i, b, _accumulate(dt, t, w), f)


@nb.njit(inline="always", **CORE)
def _lane_end_check(lane, i, track, k):
    """The check of the last substep against the creep forces at its end (as in
    :func:`_fast_pass`); marks the lane for redoing if it fails, else records the end
    section and loads as the careful pass would."""
    sc_n, f_n = _end_forces(track, _lane_body(lane, i), _lane_section(lane, i), k,
                            _lane_grip(lane, i))
    if _disagree(f_n, lane[_L_FE1 + i], lane[_L_FE2 + i], lane[_L_TOL + i]):
        lane[_L_REDO + i] = 1.0
    else:
        lane[_L_SEC + i] = sc_n.sec
        lane[_L_Q1 + i] = f_n.q1
        lane[_L_Q2 + i] = f_n.q2


@nb.njit(_nrt=False, **CORE)
def integrate_rows(fleet, vehicle, track, commands, n_sub, dt, scratch):
    """:func:`advance` on each row ``rows`` of ``states``, byte for byte, with the vehicles in
    the inner loop so that the compiler vectorises the fast pass across them.

    - state rows: ``fleet`` = (``states``, shape (n, N_STATE); ``adh``, one adhesion record per
      row, ``ADHESION_DTYPE``; ``ok``, one flag per row, set False where the state became
      non-finite);
    - parameters: the vehicle and track bundles, ``n_sub`` substeps of ``dt`` per control step;
    - commands: ``commands`` = (``torques``, ``brakes``: the torque and hydraulic brake
      commands, one entry per state row; ``rows``: the rows to step, distinct indices);
    - scratch: ``scratch``, :func:`lane_scratch`'s block.

    The fast pass (:func:`_fast_pass`) runs for every lane at once (:func:`_lane_substep`),
    as the same operations in the same order (its branches as selects), with no brake, no
    stop and every linearisation check passing. A row that starts spinning or sliding, or
    braking, never enters a lane (:func:`_lane_fill`); a lane where a check fails or the
    body stops is left as it was and integrated afterwards by :func:`_integrate` itself,
    which takes the same decisions on it. Nothing here computes a number the single-vehicle
    path would not.

    Unchecked and compiled without reference counting: the caller guarantees what
    :func:`advance_rows` checks (distinct rows in range, one entry per row in every array,
    ``scratch`` of N_LANE_SCRATCH entries)."""
    states, adh, ok = fleet
    n_rows = commands[2].shape[0]
    lane = scratch
    veh = vehicle[0]
    k = _vehicle(veh, dt)
    r = 0
    while r < n_rows:
        m, r = _lane_fill(lane, fleet, veh, track, commands, r, n_sub, k)
        for _ in range(n_sub):
            for i in range(m):  # the section at the start of the substep, as in _fast_pass
                x = lane[_L_X + i]
                if x < lane[_L_LO + i] or x >= lane[_L_HI + i]:
                    _lane_put_section(lane, i, _section_at(track, x, _lane_section(lane, i), k))
            for i in range(m):  # the free fast pass, all lanes at once
                _lane_substep(lane, i, k, dt)
        for i in range(m):
            j = int(lane[_L_ROW + i])
            if lane[_L_REDO + i] == 0.0 and lane[_L_CHECK + i] != 0.0:
                _lane_end_check(lane, i, track, k)
            if lane[_L_REDO + i] != 0.0:
                sj = states[j]
                _integrate(sj, veh, adh[j], track, sj[S_MOTOR_TORQUE], sj[S_BRAKE_APPLIED], n_sub,
                           dt)
            else:
                _store(states[j], _lane_body(lane, i), _lane_tally(lane, i),
                       _no_forces(lane[_L_Q1 + i], lane[_L_Q2 + i]), _lane_section(lane, i),
                       n_sub, dt, k)
            ok[j] = is_finite_state(states[j])


N_LANE_SCRATCH = _N_LANE_FIELDS * LANES


def lane_scratch() -> np.ndarray:
    """The scratch block :func:`advance_rows` needs (one per caller, reused every call)."""
    return np.empty(N_LANE_SCRATCH)


@nb.njit(**JIT)
def advance_batch(fleet, vehicle, track, commands, n_sub, dt):
    """One control step for each of ``len(states)`` independent vehicles, ``fleet`` =
    (``states``, ``adh``, ``ok``): row ``j`` of ``states`` (shape (n, N_STATE)) under
    ``torques[j]``, ``brakes[j]`` of ``commands`` = (``torques``, ``brakes``) and the adhesion
    row ``adh[j]`` (a record array of ``ADHESION_DTYPE``, one row per vehicle:
    :func:`minerail.physics.params.adhesion_rows`); the vehicle and track bundles are shared.
    Exactly :func:`advance` on each row, byte for byte (tested). ``ok[j]`` is False where the
    state became non-finite."""
    torques, brakes = commands
    rows = np.arange(fleet[0].shape[0])
    advance_rows(fleet, vehicle, track, (torques, brakes, rows), n_sub, dt,
                 np.empty(N_LANE_SCRATCH))


@nb.njit(**JIT)
def advance_rows(fleet, vehicle, track, commands, n_sub, dt, scratch):
    """:func:`advance_batch` on the rows ``rows`` of ``commands`` = (``torques``, ``brakes``,
    ``rows``) only (distinct indices into ``states``; the other rows, and their ``torques``,
    ``brakes`` and ``ok`` entries, are left alone): :func:`integrate_rows` with its arguments
    checked, since that kernel keeps no reference counts and checks no bounds; ``scratch`` is
    :func:`lane_scratch`'s block."""
    states, adh, ok = fleet
    torques, brakes, rows = commands
    n = states.shape[0]
    n_rows = rows.shape[0]
    if scratch.shape[0] < N_LANE_SCRATCH:
        raise ValueError("advance_rows: scratch is shorter than lane_scratch()'s block")
    if adh.shape[0] < n or torques.shape[0] < n or brakes.shape[0] < n or ok.shape[0] < n:
        raise ValueError("advance_rows: adh, torques, brakes and ok need one entry per state row")
    seen = np.zeros(n, np.bool_)
    for i in range(n_rows):
        j = rows[i]
        if j < 0 or j >= n:
            raise ValueError("advance_rows: a row index lies outside the states")
        if seen[j]:
            raise ValueError("advance_rows: a row is given twice")
        seen[j] = True
    integrate_rows(fleet, vehicle, track, commands, n_sub, dt, scratch)


@nb.njit(**JIT)
def init_state(state, position_m, speed_mps, wheel_radius_m, track):
    """Rest the state at ``position_m`` rolling without slip at ``speed_mps``."""
    state[:] = 0.0
    state[S_X] = position_m
    state[S_V] = speed_mps
    state[S_W1] = speed_mps / wheel_radius_m
    state[S_W2] = speed_mps / wheel_radius_m
    state[S_SEC] = section_index(track, position_m, 0)
    state[S_REVERSER] = 1.0 if speed_mps >= 0.0 else -1.0


def new_state() -> np.ndarray:
    return np.zeros(N_STATE)
