"""The minimum-time speed profile: the fastest run the physics allows on a clear track.

For a route without moving obstacles, the fastest feasible profile v(x) obeys the section speed
limits, the largest acceleration and deceleration available at each position and speed, and
stops at the destination. It is the classical forward-backward integration on a position grid
(the "braking curve" method of train-control and lap-time planning): a forward pass at maximum
acceleration from the start, a backward pass at maximum deceleration from the stop at the
destination, each capped by the limit, and the profile is the pointwise minimum.

The bounds come from the same force laws as the physics core (:func:`track_forces`,
:func:`axle_loads` and Polach's :func:`creep_force`), for a vehicle rolling without slip:

- torque-limited:   M_eff a = 2 T / r - R(v, x) - G(x),    M_eff = M + 2 J / r^2;
- adhesion-limited: M a = 2 F_peak(v, Q_light) - R(v, x) - G(x),

with M the train's mass (locomotive and cars) and the normal loads the locomotive's own. The
torque is bounded by the action range and by the traction envelope of the realistic vehicle
(:func:`minerail.physics.envelope.traction_limit`: min(T_max, P / omega) and the speed cut-off;
its electric brake :func:`~minerail.physics.envelope.electric_brake_limit` fades at standstill),

where F_peak is the peak of Polach's creep force over the slip velocity at the body speed v,
at the load of the lighter axle after the quasi-static load transfer M a h / wheelbase (both
axles receive the same torque, so the lighter axle bounds both), found by a bracketing search on
the creep curve of the physics core. T is bounded by the action range ``[mdp] torque_min_nm,
torque_max_nm``; optionally the hydraulic brake adds up to ``hydraulic_brake_max_nm`` per axle
of braking torque. The profile ignores the torque-rate (smoothing) limit, the hydraulic brake's
build-up time and the creep transients, so T_min is a lower bound on every controller's trip
time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from minerail.control.limits import node_limits
from minerail.control.task import TaskSetup
from minerail.errors import ConfigError
from minerail.physics.dynamics import section_index, track_forces
from minerail.physics.envelope import electric_brake_limit, traction_limit
from minerail.physics.limits import adhesion_limit_secant, effective_mass

_END_NODES = 64  # geometric grid nodes in the last grid interval before the destination
_FINE_STEPS = 32  # integration steps per grid interval at low speed (the electric brake's fade)
# feasibility codes of forward_backward
FEASIBLE, STALLS, CANNOT_STOP = range(3)
# forward_backward's settings, one record (a 0-d array): the speeds at the ends, the torques
# per axle the passes may use and the control step (the electric brake's envelope)
PROFILE_DTYPE = np.dtype([
    ("v_start", np.float64),  # speed at the first grid node, m/s
    ("v_end", np.float64),  # ... and at the last
    ("torque_max_nm", np.float64),  # largest motor torque (the forward pass)
    ("electric_nm", np.float64),  # largest electric braking torque (the backward pass)
    ("hydraulic_nm", np.float64),  # hydraulic brake added to it (0: none)
    ("dt_control_s", np.float64),
])


@nb.njit(cache=True)
def max_acceleration(p, adh, track, sec, v, torque_max_nm):
    """Largest body acceleration (m/s^2, may be negative) at speed ``v`` on section ``sec``,
    with at most ``torque_max_nm`` per axle and within the traction envelope and the adhesion
    (:func:`~minerail.physics.limits.adhesion_limit_secant`)."""
    q_total, grade, _, res = track_forces(p, track, sec, v)
    m_eff = effective_mass(p)
    tq = min(torque_max_nm, traction_limit(p, v / p[0].radius, v, 1.0))
    a_torque = (2.0 * tq / p[0].radius - res - grade) / m_eff
    return adhesion_limit_secant(p, adh, q_total, v, res, grade, a_torque, False)


@nb.njit(cache=True)
def max_deceleration(p, adh, track, sec, v, electric_nm, hydraulic_nm, dt_control_s):
    """Largest body deceleration (m/s^2, positive slows down) at speed ``v`` on section ``sec``
    with up to ``electric_nm`` of electric braking per axle (within the envelope, which fades
    at standstill) plus ``hydraulic_nm`` of hydraulic brake per axle, within the adhesion."""
    q_total, grade, _, res = track_forces(p, track, sec, v)
    m_eff = effective_mass(p)
    brake_torque_nm = min(electric_nm, electric_brake_limit(p, v / p[0].radius, dt_control_s))
    brake_torque_nm += hydraulic_nm
    d_torque = (2.0 * brake_torque_nm / p[0].radius + res + grade) / m_eff
    # below the creep floor speed v_eps the model's braking creep force fades linearly with v
    # (a creep-model artefact that would make the last millimetre take forever): count the
    # adhesion available at v_eps there
    v = max(v, p[0].veps)
    return adhesion_limit_secant(p, adh, q_total, v, res, grade, d_torque, True)


@nb.njit(cache=True)
def forward_backward(p, adh, track, xs, settings):
    """Squared speeds of the minimum-time profile on grid ``xs`` and a feasibility code
    (``FEASIBLE``; ``STALLS``: cannot move on; ``CANNOT_STOP``: braking is too weak), from
    ``settings`` (a 0-d array of :data:`PROFILE_DTYPE`: the end speeds, the torques and the
    control step)."""
    s = settings[()]
    v_start, v_end, torque_max_nm = s.v_start, s.v_end, s.torque_max_nm
    electric_nm, hydraulic_nm, dt_control_s = s.electric_nm, s.hydraulic_nm, s.dt_control_s
    n = xs.shape[0]
    ulim = node_limits(track, xs)
    for i in range(n):
        ulim[i] = ulim[i] * ulim[i]
    fwd = np.empty(n)
    fwd[0] = min(v_start * v_start, ulim[0])
    code = FEASIBLE
    # below this squared speed the electric brake fades: finer steps (none for the ideal source)
    slow = 0.0 if p[0].ideal != 0.0 else (2.0 * p[0].fade) ** 2
    for i in range(n - 1):
        dx = xs[i + 1] - xs[i]
        sec = section_index(track, 0.5 * (xs[i] + xs[i + 1]), 0)
        u = fwd[i]
        m = _FINE_STEPS if u < slow else 1
        h = dx / m
        un = u
        for _ in range(m):
            k1 = 2.0 * max_acceleration(p, adh, track, sec, math.sqrt(un), torque_max_nm)
            up = max(un + h * k1, 0.0)
            k2 = 2.0 * max_acceleration(p, adh, track, sec, math.sqrt(up), torque_max_nm)
            un = max(un + 0.5 * h * (k1 + k2), 0.0) if m > 1 else un + 0.5 * h * (k1 + k2)
        if un <= 0.0:
            code = STALLS
            un = 0.0
        fwd[i + 1] = min(un, ulim[i + 1])
    bwd = np.empty(n)
    bwd[n - 1] = min(v_end * v_end, ulim[n - 1])
    for i in range(n - 2, -1, -1):
        dx = xs[i + 1] - xs[i]
        sec = section_index(track, 0.5 * (xs[i] + xs[i + 1]), 0)
        u = bwd[i + 1]
        m = _FINE_STEPS if u < slow else 1
        h = dx / m
        un = u
        for _ in range(m):
            k1 = 2.0 * max_deceleration(p, adh, track, sec, math.sqrt(un), electric_nm,
                                        hydraulic_nm, dt_control_s)
            up = max(un + h * k1, 0.0)
            k2 = 2.0 * max_deceleration(p, adh, track, sec, math.sqrt(up), electric_nm,
                                        hydraulic_nm, dt_control_s)
            un = un + 0.5 * h * (k1 + k2)
        if un <= 0.0 and i > 0:
            code = CANNOT_STOP
            un = 0.0
        bwd[i] = min(un, ulim[i])
    out = np.minimum(fwd, bwd)
    if code == FEASIBLE:
        for i in range(1, n - 1):
            if out[i] <= 0.0:
                code = STALLS
                break
    return out, code


# --- the profile as a record -------------------------------------------------------------------
@dataclass(frozen=True)
class MinTimeProfile:
    """The minimum-time profile on a position grid, with what it takes to drive it.

    ``position_m``, ``speed_mps``, ``time_s`` and ``limit_mps`` are per grid node;
    ``accel_mps2``, ``torque_nm`` (motor, per axle) and ``brake_nm`` (hydraulic, per axle) are
    per grid interval. ``t_min_s`` is the trip time; inf when the route is infeasible."""

    position_m: np.ndarray
    speed_mps: np.ndarray
    time_s: np.ndarray
    limit_mps: np.ndarray
    accel_mps2: np.ndarray
    torque_nm: np.ndarray
    brake_nm: np.ndarray
    t_min_s: float
    mu0: float
    feasible: bool
    reason: str
    use_brake: bool

    def normalise(self, trip_time_s):
        """trip_time / T_min (nan when T_min is not finite)."""
        if not math.isfinite(self.t_min_s) or self.t_min_s <= 0.0:
            return np.full_like(np.asarray(trip_time_s, dtype=float), np.nan)
        return np.asarray(trip_time_s, dtype=float) / self.t_min_s

    def speed_at(self, position_m):
        """Profile speed at a position (v^2 interpolated linearly: exact at constant force)."""
        return np.sqrt(np.interp(position_m, self.position_m, self.speed_mps ** 2))

    def time_series(self, dt_s: float) -> dict[str, np.ndarray]:
        """The profile sampled in time every ``dt_s``: time, position, speed, torque, brake."""
        t = np.arange(0.0, self.time_s[-1] + dt_s, dt_s)
        x = np.interp(t, self.time_s, self.position_m)
        v = np.interp(t, self.time_s, self.speed_mps)
        mid = 0.5 * (self.time_s[1:] + self.time_s[:-1])
        tq = np.interp(t, mid, self.torque_nm)
        br = np.interp(t, mid, self.brake_nm)
        return {"time_s": t, "position_m": x, "speed_mps": v, "torque_nm": tq, "brake_nm": br}

    def summary(self) -> dict:
        return {"t_min_s": self.t_min_s, "mu0": self.mu0, "feasible": self.feasible,
                "reason": self.reason, "use_brake": self.use_brake,
                "distance_m": float(self.position_m[-1] - self.position_m[0]),
                "top_speed_mps": float(self.speed_mps.max())}

    def plot(self, ax=None, label: str | None = None):
        """Speed against position with the limits; returns the matplotlib Axes."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(7, 3.2))
        ax.step(self.position_m, self.limit_mps, where="post", color="0.5", lw=1.0, ls="--",
                label="speed limit")
        ax.plot(self.position_m, self.speed_mps, lw=1.6,
                label=label or f"minimum time, mu0 {self.mu0:g}: T_min {self.t_min_s:.2f} s")
        ax.set_xlabel("position (m)")
        ax.set_ylabel("speed (m/s)")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower center", fontsize=8)
        return ax


def minimum_time_profile(cfg: TaskSetup, mu0: float | None = None, use_brake: bool = False,
                         grid_m: float = 0.05, torque_min_nm: float | None = None,
                         torque_max_nm: float | None = None) -> MinTimeProfile:
    """The minimum-time profile of ``cfg``'s route from ``[mdp] initial_position_m`` (at
    ``initial_speed_mps``) to the destination at rest, at friction ``mu0`` (default
    ``adhesion.mu0``). ``use_brake`` lets the hydraulic brake add to the motor's braking."""
    if not (0.0 < grid_m <= 1.0):
        raise ConfigError(f"grid_m = {grid_m!r} is out of range; allowed (0, 1] m.")
    m = cfg.mdp
    v = cfg.vehicle
    mu0 = cfg.adhesion.mu0 if mu0 is None else float(mu0)
    adh = cfg.adhesion.bundle(mu0)
    p = v.bundle(getattr(cfg, "consist", None))
    track = cfg.track.bundle()
    tmax = m.torque_max_nm if torque_max_nm is None else float(torque_max_nm)
    tmin = m.torque_min_nm if torque_min_nm is None else float(torque_min_nm)
    if tmax <= 0.0 or tmin >= 0.0:
        raise ConfigError("the minimum-time profile needs torque_max_nm > 0 > torque_min_nm.")
    hydraulic = v.hydraulic_brake_max_nm if use_brake else 0.0
    x0 = m.initial_position_m
    dest = m.destination(cfg.track)
    if dest <= x0:
        raise ConfigError(f"the destination {dest:g} m must lie ahead of mdp.initial_position_m "
                          f"= {x0:g} m.")
    n = max(2, int(math.ceil((dest - x0) / grid_m - 1e-9)) + 1)
    xs = np.linspace(x0, dest, n)
    if not v.ideal:
        # the electric brake fades at standstill: the last centimetres of the stop take a
        # time that a uniform grid does not resolve; geometric nodes towards the destination
        near = dest - np.geomspace(1e-7, min(grid_m, 0.5 * (dest - x0)), _END_NODES)
        xs = np.unique(np.concatenate([xs, near[near > x0]]))
        n = xs.shape[0]
    settings = np.zeros((), PROFILE_DTYPE)
    settings["v_start"] = max(m.initial_speed_mps, 0.0)
    settings["v_end"] = 0.0
    settings["torque_max_nm"] = tmax
    settings["electric_nm"] = -tmin
    settings["hydraulic_nm"] = hydraulic
    settings["dt_control_s"] = cfg.integrator.dt_control_s
    u, code = forward_backward(p, adh, track, xs, settings)
    speed = np.sqrt(np.maximum(u, 0.0))
    dx = np.diff(xs)
    vsum = speed[1:] + speed[:-1]
    with np.errstate(divide="ignore"):
        dts = np.where(vsum > 0.0, 2.0 * dx / np.where(vsum > 0.0, vsum, 1.0), np.inf)
    time = np.concatenate([[0.0], np.cumsum(dts)])
    accel = (u[1:] - u[:-1]) / (2.0 * dx)
    vmid = 0.5 * vsum
    mids = 0.5 * (xs[1:] + xs[:-1])
    torque = np.empty(n - 1)
    brake = np.zeros(n - 1)
    m_eff = effective_mass(p)
    r = v.wheel_radius_m
    dtc = cfg.integrator.dt_control_s
    for i in range(n - 1):
        sec = section_index(track, mids[i], 0)
        _, grade, _, res = track_forces(p, track, sec, vmid[i])
        need = r * (m_eff * accel[i] + res + grade) / 2.0
        lo = max(tmin, -electric_brake_limit(p, vmid[i] / r, dtc))
        torque[i] = min(max(need, lo), tmax)
        if use_brake and need < lo:
            brake[i] = min(lo - need, v.hydraulic_brake_max_nm)
    feasible = code == FEASIBLE and bool(np.isfinite(time[-1]))
    reason = ("" if feasible else
              "the vehicle cannot move on (stalls) at this friction and torque"
              if code == STALLS else "the vehicle cannot brake to a stop (braking too weak)")
    return MinTimeProfile(
        position_m=xs, speed_mps=speed, time_s=time, limit_mps=node_limits(track, xs),
        accel_mps2=accel, torque_nm=torque, brake_nm=brake,
        t_min_s=float(time[-1]) if feasible else math.inf, mu0=mu0, feasible=feasible,
        reason=reason, use_brake=use_brake)


def t_min(cfg: TaskSetup, mu0: float | None = None, use_brake: bool = False) -> float:
    """T_min in seconds (inf if infeasible)."""
    return minimum_time_profile(cfg, mu0, use_brake).t_min_s


# --- replaying the profile ---------------------------------------------------------------------
_FINE = 16  # sub-samples per control step used to centre the ramps


def replay_schedule(profile: MinTimeProfile, dt_s: float, smoothing_nm: float | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An open-loop command schedule (time, motor command, brake) at the control rate that
    drives the profile through the torque-rate (smoothing) limit.

    The profile's torque jumps; the applied torque can move only ``smoothing_nm`` per step. Each
    jump becomes a ramp of that slope centred on the jump, which applies the same impulse, so
    the speed matches the profile again at the end of every ramp and the position error stays
    of second order (the speed runs a little below the profile before a ramp and above after
    it: at a drop of the limit, a brief overspeed of a few cm/s). The torque starts from 0, so
    the first ramp cannot be centred on t = 0: the whole profile is delayed by half of it, and
    the replay arrives that much later. Ramps are built on a fine time grid and averaged over
    each control step, so the impulses match to a fraction of a step."""
    h = dt_s / _FINE
    t_end = profile.time_s[-1]
    tf = (np.arange(int(math.ceil(t_end / h)) + 1) + 0.5) * h
    seg = np.clip(np.searchsorted(profile.time_s, tf, side="right") - 1, 0,
                  profile.torque_nm.shape[0] - 1)
    u = profile.torque_nm[seg]
    b = profile.brake_nm[seg]
    if smoothing_nm is not None and smoothing_nm > 0.0:
        rate = smoothing_nm / _FINE
        lead = int(round(0.5 * abs(u[0]) / rate))
        u = np.concatenate([[0.0], np.full(lead, u[0]), u])
        b = np.concatenate([[0.0], np.full(lead, b[0]), b])
        u = centred_ramps(u, rate)[1:]
        b = b[1:]
    n = int(math.ceil(u.shape[0] / _FINE))
    pad = n * _FINE - u.shape[0]
    u = np.concatenate([u, np.full(pad, u[-1])]).reshape(n, _FINE).mean(axis=1)
    b = np.concatenate([b, np.full(pad, b[-1])]).reshape(n, _FINE).mean(axis=1)
    if smoothing_nm is not None and smoothing_nm > 0.0:
        prev = 0.0
        for k in range(n):  # guard the rate exactly against rounding
            u[k] = min(max(u[k], prev - smoothing_nm), prev + smoothing_nm)
            prev = u[k]
    return dt_s * np.arange(n), u, b


def centred_ramps(u: np.ndarray, rate: float) -> np.ndarray:
    """``u`` with every change larger than ``rate`` per sample replaced by a linear ramp of
    slope ``rate`` centred on it (a change spread over consecutive samples counts as one)."""
    out = u.copy()
    n = u.shape[0]
    tol = rate * (1.0 + 1e-9)
    k = 1
    while k < n:
        if abs(u[k] - u[k - 1]) <= tol:
            k += 1
            continue
        j = k
        while j + 1 < n and abs(u[j + 1] - u[j]) > tol:
            j += 1
        u0, u1 = u[k - 1], u[j]
        steps = max(1, int(round(abs(u1 - u0) / rate)))
        start = max(1, int(round(0.5 * (k + j) - 0.5 * steps)))
        for m in range(steps):
            idx = start + m
            if idx < n:
                out[idx] = u0 + (u1 - u0) * (m + 1) / steps
        k = max(j + 1, start + steps)
    return out


def profiles_figure(cfg: TaskSetup, mus, path, use_brake: bool = False) -> dict[float, float]:
    """Plot the minimum-time profiles of ``cfg`` at each mu0 in ``mus`` into ``path`` (PNG);
    returns {mu0: T_min}."""
    from minerail.io import atomic_save_figure, pyplot

    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    out = {}
    for k, mu in enumerate(mus):
        prof = minimum_time_profile(cfg, mu, use_brake=use_brake)
        out[float(mu)] = prof.t_min_s
        label = f"mu0 {mu:g}: T_min {prof.t_min_s:.2f} s"
        if k == 0:
            prof.plot(ax, label=label)
        else:
            ax.plot(prof.position_m, prof.speed_mps, lw=1.2, label=label)
    ax.legend(fontsize=7, loc="lower center")
    brake = "with" if use_brake else "no"
    ax.set_title(f"Minimum-time profiles, {cfg.name} route (action range, {brake} hydraulic "
                 "brake)", fontsize=9)
    fig.tight_layout()
    atomic_save_figure(path, fig, dpi=130)
    plt.close(fig)
    return out
