"""The CTY1.5/6's traction envelope and brakes: how a torque and brake command become the
torques the wheels receive, once per control step.

Realistic vehicle (``vehicle.model = "realistic"``, every preset but ``paper-ideal``):

* Motoring (a command in the reverser's direction): ``|T| <= min(T_max, P / |omega|)`` per axle,
  ``T_max`` from the paper's maximum tractive force 4.65 kN and ``P`` from its hourly rating
  3.2 kN x 6.5 km/h (Table 1); times a speed cut-off that tapers the torque linearly to zero
  between ``max_speed_mps - speed_taper_mps`` and the maximum speed (10.2 km/h, Table 1) in the
  forward direction, or the shunting speed ``reverse_speed_mps`` in reverse. ``omega`` is the
  faster axle's: one motor drives both axles through gears and chains (paper section II).
* Electric braking (a command against the reverser's direction): a brake torque of the
  magnitude the same envelope allows at the faster axle, fading linearly to zero below
  ``electric_brake_fade_mps`` wheel speed. It is recorded against the reverser (negative when
  forward) and acts as a brake: on each axle against that axle's own rotation, holding a wheel
  that stops, together with the hydraulic brake (``dynamics._brakes``), so that it never motors
  and never turns a wheel backwards, whatever the other axle does.
* The reverser (``S_REVERSER`` in the state, +1 forward, -1 reverse; 0 counts as forward)
  changes only at standstill (:func:`set_reverser`).
* The motor's thermal budget (``vehicle.thermal_time_constant_s``, 0 = off): the hourly rating
  as an I^2 t limit (:func:`_heat_after`, :func:`_thermal_limit`); the state's ``motor_heat``
  rises with the square of the torque and, at its limit, holds the torque to the continuous
  rating, so long runs at high force derate.
* The hydraulic brake's applied torque (``S_BRAKE_APPLIED``) ramps towards the command at
  ``hydraulic_brake_max_nm / brake_build_up_s`` (both ways); 0 s is instantaneous.

Ideal vehicle (``model = "ideal"``, preset ``paper-ideal``): the command clipped to
``+-T_max`` (a reversible ideal torque source, as the paper's torque study applied it) and the
brake to ``[0, B_max]``, instantaneously; exactly the numbers of the model before the envelope.

All functions here are compiled; :func:`traction_limit` and :func:`electric_brake_limit` are
the envelope's magnitudes for other compiled code (the shield, the minimum-time profile).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba as nb

from minerail.physics.adhesion import FASTMATH, JIT

CORE = dict(fastmath=FASTMATH, **JIT)

# The inline bodies below take the vehicle record ``veh`` (row 0 of the vehicle bundle,
# :meth:`minerail.physics.params.VehicleParams.bundle`); the public functions at the end take
# the bundle itself.

# The drive's state at the start of a control step, as the motor's envelope reads it
# (:func:`motor_torque`): values, not an array, so that inlined into the core they stay in
# registers (``dynamics.form_commands`` fills them from the state vector).
Drive = namedtuple("Drive", (
    "omega1",  # wheelset 1's angular speed, rad/s
    "omega2",  # wheelset 2's, rad/s
    "speed_mps",  # the vehicle's speed along +x, m/s
    "reverser",  # +1 forward, -1 reverse (0 counts as forward)
    "force1",  # creep force on wheelset 1 along +x in the step before, N
    "force2",  # on wheelset 2, N
), defaults=(0.0, 0.0))


@nb.njit(inline="always", **CORE)
def _direction_of(reverser):
    """+1 (forward) unless the reverser field says reverse (< 0)."""
    return -1.0 if reverser < 0.0 else 1.0


@nb.njit(inline="always", **CORE)
def _speed_taper(veh, speed_along_mps, direction):
    """Factor in [0, 1] of the speed cut-off at ``speed_along_mps`` (the vehicle speed in the
    driving direction): 1 below the limit minus the taper band, 0 at and above the limit."""
    vlim = veh.vmax if direction > 0.0 else veh.vrev
    band = veh.taper
    if band <= 0.0:
        return 1.0 if speed_along_mps < vlim else 0.0
    f = (vlim - speed_along_mps) / band
    if f >= 1.0:
        return 1.0
    if f <= 0.0:
        return 0.0
    return f


@nb.njit(inline="always", **CORE)
def _motor_limit(veh, aw):
    """min(T_max, P / |omega|) at |omega| = ``aw`` (T_max at standstill)."""
    tmax = veh.torque_max
    if aw * tmax > veh.power:
        return veh.power / aw
    return tmax


@nb.njit(inline="always", **CORE)
def _traction_limit(veh, omega_radps, speed_mps, direction):
    """Largest motoring torque per axle (N m, >= 0) of the realistic vehicle with the wheels at
    ``omega_radps`` (the faster axle), the vehicle at ``speed_mps`` and the reverser at
    ``direction`` (+1 / -1): min(T_max, P / |omega|) times the speed cut-off. The ideal
    vehicle: T_max."""
    if veh.ideal != 0.0:
        return veh.torque_max
    aw = abs(omega_radps)
    along = max(speed_mps * direction, aw * veh.radius)  # the vehicle's or the rim's speed
    return _motor_limit(veh, aw) * _speed_taper(veh, along, direction)


@nb.njit(inline="always", **CORE)
def _power_over_step(veh, torque, omega, creep_force, direction, dt_control_s):
    """The largest torque (N m, >= 0) of at most ``torque`` that keeps the shaft power of one
    axle within the rating P to the end of a control step ``dt_control_s``: the axle at
    ``omega`` accelerates along ``direction`` at (T - r F) / J under the creep force
    ``creep_force`` (along +x) of the step before, so T (u + (T - r F_d) dt / J) <= P, u the
    wheel speed along the direction; the positive root of that quadratic where the wheel
    accelerates, P / u where it does not."""
    u = max(omega * direction, 0.0)
    rf = veh.radius * creep_force * direction
    p = veh.power
    if torque * (u + max(torque - rf, 0.0) * dt_control_s / veh.inertia) <= p:
        return torque
    if rf * u >= p:
        return p / u
    c = dt_control_s / veh.inertia
    b = u - c * rf
    return min(torque, 2.0 * p / (b + math.sqrt(b * b + 4.0 * c * p)))


@nb.njit(inline="always", **CORE)
def _electric_brake_limit(veh, omega_radps, dt_control_s):
    """Largest electric braking torque per axle (N m, >= 0) at wheel speed ``omega_radps``:
    the motor's envelope min(T_max, P / |omega|), faded linearly to zero below the fade speed,
    and at most the torque that stops the axle's share of the vehicle within ``dt_control_s``
    (so it never reverses it). The ideal vehicle: T_max."""
    if veh.ideal != 0.0:
        return veh.torque_max
    aw = abs(omega_radps)
    t = _motor_limit(veh, aw)
    r = veh.radius
    wheel_speed = aw * r
    fade = veh.fade
    if fade > 0.0 and wheel_speed < fade:
        t = t * (wheel_speed / fade)
    # half the vehicle's effective inertia at the axle: (M r^2 / 2 + J) |omega| / dt
    stop = (0.5 * veh.mass * r * r + veh.inertia) * aw / dt_control_s
    return min(t, stop)


@nb.njit(inline="always", **CORE)
def _motor_torque(veh, torque_cmd, drive, dt_control_s):
    """The torque per axle the motor applies for a command ``torque_cmd`` (N m, signed along
    +x) over a control step ``dt_control_s`` with the drive at ``drive`` (:data:`Drive`) at its
    start: the wheels at ``omega1``, ``omega2``, the vehicle at ``speed_mps``, under the creep
    forces ``force1``, ``force2`` of the step before (motoring: the power limit holds to the
    end of the step, :func:`_power_over_step`). A NaN command gives NaN (the step then fails
    visibly)."""
    omega1, omega2, speed_mps = drive.omega1, drive.omega2, drive.speed_mps
    reverser, force1, force2 = drive.reverser, drive.force1, drive.force2
    tmax = veh.torque_max
    if veh.ideal != 0.0 or torque_cmd != torque_cmd:
        tq = torque_cmd
        if tq > tmax:
            tq = tmax
        elif tq < -tmax:
            tq = -tmax
        return tq
    om = omega1 if abs(omega1) >= abs(omega2) else omega2
    d = _direction_of(reverser)
    if torque_cmd * d > 0.0:  # motoring in the reverser's direction
        lim = _traction_limit(veh, om, speed_mps, d)
        mag = min(abs(torque_cmd), lim)
        mag = _power_over_step(veh, mag, omega1, force1, d, dt_control_s)
        mag = _power_over_step(veh, mag, omega2, force2, d, dt_control_s)
        return d * mag
    if torque_cmd == 0.0 or om == 0.0:
        return 0.0
    lim = _electric_brake_limit(veh, om, dt_control_s)
    mag = min(abs(torque_cmd), lim)
    return -d * mag  # the brake's magnitude, signed against the reverser (see above)


@nb.njit(inline="always", **CORE)
def _heat_after(veh, heat, torque_before, dt_control_s):
    """The motor's thermal state after a control step ``dt_control_s`` at ``torque_before`` per
    axle (motoring or braking electrically): the one-state I^2 t model
    tau dH/dt = (I / I_h)^2 - H with the current proportional to the torque, I / I_h = T / T_h,
    T_h the hourly torque (paper Table 1: 3.2 kN at the rim over two axles). H = 1 is the
    equilibrium at the hourly current; the hourly rating reaches the limit H_lim = 1 -
    exp(-3600 s / tau) from cold in one hour (explicit step: dt / tau is about 3e-6)."""
    x = torque_before / veh.torque_hourly
    return heat + (x * x - heat) * (dt_control_s / veh.tau_heat)


@nb.njit(inline="always", **CORE)
def _thermal_limit(veh, heat, dt_control_s):
    """The largest torque per axle that keeps the thermal state within H_lim over the next
    control step: T_h sqrt(H + (H_lim - H) tau / dt); far below the limit it does not bind, at
    the limit it is the continuous rating T_h sqrt(H_lim)."""
    room = heat + (veh.heat_limit - heat) * (veh.tau_heat / dt_control_s)
    return veh.torque_hourly * math.sqrt(room) if room > 0.0 else 0.0


@nb.njit(inline="always", **CORE)
def _hydraulic_brake(veh, brake_cmd, applied_before, dt_control_s):
    """The hydraulic brake torque per axle applied during the control step: the command clipped
    to [0, B_max], approached from the torque applied before at B_max / build-up time (at once
    if the build-up time is 0 or the vehicle is ideal). NaN stays NaN."""
    bmax = veh.brake_max
    b = brake_cmd
    if b > bmax:
        b = bmax
    elif b < 0.0:
        b = 0.0
    build = veh.brake_build
    if veh.ideal != 0.0 or build <= 0.0 or b != b:
        return b
    step = bmax * dt_control_s / build
    prev = applied_before if applied_before == applied_before else 0.0
    if b > prev + step:
        return prev + step
    if b < prev - step:
        return prev - step
    return b


@nb.njit(inline="always", **CORE)
def _at_standstill(veh, speed_mps, omega1, omega2):
    """True if the vehicle and both wheels stand (within the stop speed)."""
    eps = veh.stop_speed
    r = veh.radius
    return abs(speed_mps) <= eps and abs(omega1 * r) <= eps and abs(omega2 * r) <= eps


# The public functions, compiled as calls, on the vehicle bundle; the core
# (``dynamics.form_commands``) inlines the bodies above instead: a call passing the bundle costs
# two atomic reference-count updates, more than the envelope itself (same operations, same
# flags, so the same numbers either way).
direction_of = nb.njit(**CORE)(_direction_of.py_func)


@nb.njit(**CORE)
def speed_taper(vehicle, speed_along_mps, direction):
    """:func:`_speed_taper` of the vehicle bundle."""
    return _speed_taper(vehicle[0], speed_along_mps, direction)


@nb.njit(**CORE)
def traction_limit(vehicle, omega_radps, speed_mps, direction):
    """:func:`_traction_limit` of the vehicle bundle."""
    return _traction_limit(vehicle[0], omega_radps, speed_mps, direction)


@nb.njit(**CORE)
def electric_brake_limit(vehicle, omega_radps, dt_control_s):
    """:func:`_electric_brake_limit` of the vehicle bundle."""
    return _electric_brake_limit(vehicle[0], omega_radps, dt_control_s)


@nb.njit(**CORE)
def motor_torque(vehicle, torque_cmd, drive, dt_control_s):
    """:func:`_motor_torque` of the vehicle bundle (``drive``: a :data:`Drive`)."""
    return _motor_torque(vehicle[0], torque_cmd, drive, dt_control_s)


@nb.njit(**CORE)
def hydraulic_brake(vehicle, brake_cmd, applied_before, dt_control_s):
    """:func:`_hydraulic_brake` of the vehicle bundle."""
    return _hydraulic_brake(vehicle[0], brake_cmd, applied_before, dt_control_s)


@nb.njit(**CORE)
def at_standstill(vehicle, speed_mps, omega1, omega2):
    """:func:`_at_standstill` of the vehicle bundle."""
    return _at_standstill(vehicle[0], speed_mps, omega1, omega2)


def envelope_curve(p, speeds_mps, direction: float = 1.0):
    """(motoring torque limit, electric brake limit) per axle of the vehicle bundle ``p`` at
    each rolling speed (a
    magnitude, moving in the reverser's ``direction``), for plots and tables (control step
    0.01 s)."""
    import numpy as np

    r = p[0]["radius"]
    tr = np.array([traction_limit(p, v / r, direction * v, direction) for v in speeds_mps])
    br = np.array([electric_brake_limit(p, v / r, 0.01) for v in speeds_mps])
    return tr, br


__all__ = ["Drive", "traction_limit", "electric_brake_limit", "motor_torque", "hydraulic_brake",
           "speed_taper", "direction_of", "at_standstill", "envelope_curve"]


def envelope_figure(vehicle=None):
    """Torque per axle and tractive force (both axles) against rolling speed: the motoring
    envelope forward and in reverse, the electric brake's, and paper Table 1's points (maximum
    tractive force, hourly rating, maximum speed)."""
    import numpy as np

    from minerail.io import pyplot as _plt
    from minerail.physics.params import VehicleParams

    v = vehicle or VehicleParams()
    p = v.bundle()
    r = v.wheel_radius_m
    plt = _plt()
    speeds = np.linspace(0.0, 3.2, 641)
    fwd, brk = envelope_curve(p, speeds, 1.0)
    rev, _ = envelope_curve(p, speeds, -1.0)
    fig, (ax_t, ax_f) = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, k, unit in ((ax_t, 1.0, "torque per axle (N m)"),
                        (ax_f, 2.0 / r / 1000.0, "tractive force, both axles (kN)")):
        ax.plot(speeds, k * fwd, lw=1.8, label="motoring, forward")
        ax.plot(speeds, k * rev, lw=1.2, ls="--", label="motoring, reverse (shunting)")
        ax.plot(speeds, k * brk, lw=1.2, ls=":", color="k", label="electric brake (fades at 0)")
        ax.set_xlabel("rolling speed (m/s)")
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
    vh = 6.5 / 3.6
    pts = [(0.0, 4.65, "max. tractive force 4.65 kN"), (vh, 3.2, "hourly 3.2 kN at 6.5 km/h"),
           (10.2 / 3.6, 0.0, "max. speed 10.2 km/h")]
    for x, f, text in pts:
        ax_f.plot([x], [f], "o", color="tab:red", ms=6)
        ax_f.annotate(text, (x, f), textcoords="offset points", xytext=(6, 6), fontsize=8,
                      color="tab:red")
        ax_t.plot([x], [f * 1000.0 * r / 2.0], "o", color="tab:red", ms=6)
    ax_t.legend(fontsize=8, loc="center right")
    ax_t.set_title("|T| <= min(T_max, P / |omega|), speed cut-off", fontsize=9)
    ax_f.set_title("paper Table 1 points in red", fontsize=9)
    fig.suptitle(f"CTY1.5/6 traction envelope: T_max {v.motor_torque_max_nm:g} N m, "
                 f"P {v.motor_power_w:.0f} W per axle", fontsize=10)
    fig.tight_layout()
    return fig
