"""Classical controllers: what an engineer would build without learning.

Every controller is a :class:`Policy`: ``reset(info)`` at the start of an episode and
``act(obs, info) -> torque`` (or ``(torque, brake)``) each step, reading only what the
environment's ``info`` reports (time, position, speed, gap to the obstacle ahead, mu0). The
control laws are compiled (:func:`controller_command`), so the Python classes, the Gymnasium
environment and the compiled evaluation loops of :mod:`minerail.experiments.cells` run the same
code.

- :class:`PIController`: a PI speed controller with a torque feedforward (the inverse of the
  rolling-vehicle model M_eff a = 2 T / r - R - G) tracking a braking-curve-aware target speed:
  the lowest of the section limit less a band, the braking curves (at the planning deceleration)
  to each lower limit ahead, to a stop at the destination, and to a stop s_safe behind the
  obstacle ahead. Adhesion-aware torque bounds (a share of the Polach peak at mu0: traction
  control) keep it from spinning or sliding the wheels; it holds with the hydraulic brake at
  standstill. Its commands respect the traction envelope (:mod:`minerail.physics.envelope`),
  and where the electric brake fades near standstill the hydraulic brake tops it up (blended
  braking) to the braking force asked for.
- :class:`CarFollowingController`: a constant-time-gap (CTG) car follower for obstacles and
  leading vehicles: the acceleration command is the least of the speed tracker's, the spacing
  law k_g (gap - s0 - h v) + k_r (v_lead - v), and a safe-speed law (the speed from which it
  can still stop s0 behind a leader that brakes as hard as it can, Gipps 1981); the leader's
  speed is estimated from the change of the gap. The same feedforward and bounds as the PI.
- :class:`MinTimeOpenLoop`: the minimum-time profile's torque schedule replayed open loop in
  time (:func:`minerail.control.min_time.replay_schedule`); it ignores obstacles.
- :class:`MinTimeTracker`: the profile as feedforward by position plus speed feedback toward
  the profile's speed; it ignores obstacles.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numba as nb
import numpy as np

from minerail.control.limits import (
    GRID_FLOOR,
    braking_curve_speed,
    next_limit_section,
    stopping_curve_speed,
)
from minerail.control.min_time import minimum_time_profile, replay_schedule
from minerail.control.sim import Command
from minerail.control.task import TaskSetup
from minerail.errors import ConfigError
from minerail.physics.dynamics import section_index, track_forces
from minerail.physics.envelope import electric_brake_limit, traction_limit
from minerail.physics.limits import (
    effective_mass,
    lowest_axle_adhesion_force,
    normal_load,
    steepest_grade_cos,
)
from minerail.physics.params import GRAVITY_MPS2


@runtime_checkable
class Policy(Protocol):
    """A controller the environment can run: ``act`` returns the motor torque per axle in Nm,
    or a pair (torque, hydraulic brake per axle)."""

    def reset(self, info: Mapping[str, Any] | None = None) -> None: ...

    def act(self, obs: Any, info: Mapping[str, Any]) -> float | tuple[float, float]: ...


def command_of(out) -> tuple[float, float]:
    """(torque, brake) from what a policy's ``act`` returned."""
    if isinstance(out, tuple | list):
        if len(out) != 2:
            raise ValueError(f"a policy returned {out!r}; expected a torque or (torque, brake)")
        return float(out[0]), float(out[1])
    return float(out), 0.0


# --- packed parameters and state ---------------------------------------------------------------
KIND_PI, KIND_FOLLOW, KIND_PROFILE_OPEN, KIND_PROFILE_TRACK = range(4)
KIND_NAMES = ("pi", "car_following", "min_time_open_loop", "min_time_tracking")
(
    CP_KIND,
    CP_KP,  # Nm per m/s
    CP_KI,  # Nm per m
    CP_DECEL,  # planning deceleration of the braking curves
    CP_BAND,  # target this far below a limit
    CP_APPROACH,  # reach a lower limit this far before it starts
    CP_S0,  # stand this far behind an obstacle (s_safe + margin)
    CP_DEST,
    CP_DT,
    CP_TMIN,
    CP_TMAX,
    CP_T_DRIVE,  # adhesion-aware traction torque bound
    CP_T_BRAKE,  # adhesion-aware braking torque bound (positive)
    CP_HOLD_BRAKE,  # hydraulic brake used to hold at standstill
    CP_STOP_SPEED,  # below it with a zero target: hold
    CP_TIME_GAP,  # car following: time gap h
    CP_K_GAP,  # car following: spacing gain, 1/s^2
    CP_K_REL,  # car following: relative-speed gain, 1/s
    CP_K_SPEED,  # car following: speed-tracking gain, 1/s
    CP_LEAD_TAU,  # car following: filter time constant of the leader's speed estimate
    CP_FF_SHARE,  # profile tracking: share of the profile's torque used as feedforward
) = range(21)
N_CP = 21
(CS_INT, CS_PREV_GAP, CS_LEAD_V, CS_STEP, CS_PREV_V) = range(5)
N_CS = 5
# The PI integrates only this close to its target. The feedforward carries the transients and
# the P term alone holds the speed within a few mm/s of it (2.8 mm/s at 2.82 m/s on `paper`);
# integrating over a wider zone (0.1 m/s before) winds the integrator up on the approach from
# below, and the speed overshoots the target by about 12 mm/s: 2.6 mm/s over the limit for 4 s
# per trip at a 0.01 m/s margin, which a price per second over a limit charges.
INTEGRATION_ZONE_MPS = 0.01


@nb.njit(cache=True)
def target_speed(cp, track, x, v, gap, gap_rate, with_obstacle):
    """The braking-curve-aware target speed at ``x`` and its rate of change in time: the lowest
    of (limit - band), the braking curves at CP_DECEL to every lower limit ahead, to the
    destination and (``with_obstacle``) to a stop CP_S0 behind the obstacle. On a curve
    v_c = sqrt(v_t^2 + 2 d s) the rate is -d (ds/dt) / v_c, with ds/dt = -v for a fixed
    point and the gap's rate ``gap_rate`` for the obstacle (a moving leader's curve need not
    fall)."""
    d = cp[CP_DECEL]
    band = cp[CP_BAND]
    sec = section_index(track, x, 0)
    v_ref = max(track[sec].limit - band, 0.0)
    a_ref = 0.0
    lim = track[sec].limit
    vp = max(v, 0.0)
    j = next_limit_section(track, sec, lim, True)
    while j >= 0:  # every lower limit ahead
        dist = track[j].start - cp[CP_APPROACH] - x
        target = max(track[j].limit - band, 0.0)
        vc = braking_curve_speed(target, d, dist)
        if vc < v_ref:
            v_ref = vc
            a_ref = -d * min(vp / max(vc, 1e-3), 1.5) if dist > 0.0 else 0.0
        j = next_limit_section(track, j, lim, True)
    dist = cp[CP_DEST] - x
    vc = stopping_curve_speed(d, dist)
    if vc < v_ref:
        v_ref = vc
        a_ref = -d * min(vp / max(vc, 1e-3), 1.5) if dist > 0.0 else 0.0
    if with_obstacle and math.isfinite(gap):
        dist = gap - cp[CP_S0]
        vc = stopping_curve_speed(d, dist)
        if vc < v_ref:
            v_ref = vc
            rate = min(max(d * gap_rate / max(vc, 1e-3), -1.5 * d), 0.0)
            a_ref = rate if dist > 0.0 else 0.0
    return v_ref, a_ref


@nb.njit(cache=True, inline="always")
def _feedforward(p, track, x, v, accel):
    """Torque per axle that gives body acceleration ``accel`` to a rolling vehicle."""
    sec = section_index(track, x, 0)
    _, grade, _, res = track_forces(p, track, sec, v)
    return 0.5 * p[0].radius * (effective_mass(p) * accel + res + grade)


@nb.njit(cache=True, inline="always")
def _bounds(cp, p, v):
    """(braking, traction) torque bounds per axle at speed ``v``: the action range, the
    adhesion-aware bounds and the motor's traction envelope."""
    hi = min(cp[CP_TMAX], cp[CP_T_DRIVE], traction_limit(p, v / p[0].radius, v, 1.0))
    return max(cp[CP_TMIN], -cp[CP_T_BRAKE]), hi


@nb.njit(cache=True, inline="always")
def _blend(cp, p, v, u):
    """(motor torque, hydraulic brake) for a torque request ``u`` already within the bounds:
    a braking request the electric brake cannot give (it fades near standstill) is topped up
    by the hydraulic brake, if the controller may use it."""
    e_lim = electric_brake_limit(p, v / p[0].radius, cp[CP_DT])
    if u >= -e_lim:
        return u, 0.0
    if cp[CP_HOLD_BRAKE] <= 0.0:
        return -e_lim, 0.0
    return -e_lim, min(-e_lim - u, cp[CP_HOLD_BRAKE])


@nb.njit(cache=True)
def controller_reset(cs):
    cs[:] = 0.0
    cs[CS_PREV_GAP] = math.inf


@nb.njit(cache=True, inline="always")
def _gap_rate(cp, cs, v, gap):
    """The gap's rate of change from its last value (first sight: a standing obstacle)."""
    if math.isfinite(gap) and math.isfinite(cs[CS_PREV_GAP]):
        return (gap - cs[CS_PREV_GAP]) / cp[CP_DT]
    return -v


@nb.njit(cache=True)
def _pi(cp, cs, track, p, x, v, gap):
    rate = _gap_rate(cp, cs, v, gap)
    cs[CS_PREV_GAP] = gap
    v_ref, a_ref = target_speed(cp, track, x, v, gap, rate, True)
    if v_ref <= cp[CP_STOP_SPEED] and abs(v) <= cp[CP_STOP_SPEED]:
        cs[CS_INT] = 0.0
        return 0.0, cp[CP_HOLD_BRAKE]
    e = v_ref - v
    lo, hi = _bounds(cp, p, v)
    u = _feedforward(p, track, x, v, a_ref) + cp[CP_KP] * e + cp[CP_KI] * cs[CS_INT]
    # conditional integration (anti-windup): only near the target (the feedforward carries the
    # transients) and not while saturated and pushing further
    if abs(e) < INTEGRATION_ZONE_MPS and ((lo < u < hi) or (u >= hi and e < 0.0)
                                          or (u <= lo and e > 0.0)):
        cs[CS_INT] += e * cp[CP_DT]
    return _blend(cp, p, v, min(max(u, lo), hi))


@nb.njit(cache=True)
def _follow(cp, cs, track, p, x, v, gap):
    dt = cp[CP_DT]
    v_ref, a_ref = target_speed(cp, track, x, v, gap, 0.0, False)
    a_cmd = a_ref + cp[CP_K_SPEED] * (v_ref - v)
    if math.isfinite(gap):
        if math.isfinite(cs[CS_PREV_GAP]):
            # the leader's speed from the gap's change over the last step and our mean speed
            raw = 0.5 * (v + cs[CS_PREV_V]) + (gap - cs[CS_PREV_GAP]) / dt
            w = min(1.0, dt / cp[CP_LEAD_TAU])
            cs[CS_LEAD_V] += w * (max(raw, 0.0) - cs[CS_LEAD_V])
        else:
            cs[CS_LEAD_V] = 0.0  # first sight: assume it stands
        vl = cs[CS_LEAD_V]
        s0 = cp[CP_S0]
        a_gap = cp[CP_K_GAP] * (gap - s0 - cp[CP_TIME_GAP] * v) + cp[CP_K_REL] * (vl - v)
        d = cp[CP_DECEL]
        room = max(gap - s0, 0.0)
        v_safe = braking_curve_speed(vl, d, room)  # stop s0 behind a leader braking at d
        a_safe = (-d if room > 0.0 else 0.0) + cp[CP_K_SPEED] * (v_safe - v)
        a_cmd = min(a_cmd, a_gap, a_safe)
        if room <= 0.0:
            a_cmd = min(a_cmd, -d)
    cs[CS_PREV_GAP] = gap
    cs[CS_PREV_V] = v
    if a_cmd <= 0.0 and abs(v) <= cp[CP_STOP_SPEED]:
        return 0.0, cp[CP_HOLD_BRAKE]
    lo, hi = _bounds(cp, p, v)
    return _blend(cp, p, v, min(max(_feedforward(p, track, x, v, a_cmd), lo), hi))


@nb.njit(cache=True)
def _profile_open(cp, cs, sched):
    k = int(cs[CS_STEP])
    if k >= sched.shape[0]:
        return 0.0, cp[CP_HOLD_BRAKE]
    return sched[k, 1], sched[k, 2]


@nb.njit(cache=True)
def _profile_track(cp, cs, sched, track, p, x, v):
    if x >= cp[CP_DEST] - 0.05 and abs(v) <= cp[CP_STOP_SPEED]:
        return 0.0, cp[CP_HOLD_BRAKE]
    u2 = np.interp(x, sched[:, 0], sched[:, 1])
    v_p = math.sqrt(max(u2, 0.0))
    ff = np.interp(x, sched[:, 0], sched[:, 2])
    e = max(v_p - cp[CP_BAND], 0.0) - v
    lo, hi = _bounds(cp, p, v)
    u = cp[CP_FF_SHARE] * ff + cp[CP_KP] * e
    return _blend(cp, p, v, min(max(u, lo), hi))


@nb.njit(cache=True)
def controller_command(cp, cs, sched, track, p, x, v, gap):
    """One step of the controller ``cp[CP_KIND]`` at position ``x``, speed ``v`` and gap
    ``gap`` (inf: no obstacle): returns (torque, brake) per axle and advances its state."""
    kind = int(cp[CP_KIND])
    if kind == KIND_PI:
        out = _pi(cp, cs, track, p, x, v, gap)
    elif kind == KIND_FOLLOW:
        out = _follow(cp, cs, track, p, x, v, gap)
    elif kind == KIND_PROFILE_OPEN:
        out = _profile_open(cp, cs, sched)
    else:
        out = _profile_track(cp, cs, sched, track, p, x, v)
    cs[CS_STEP] += 1.0
    return out


@nb.njit(cache=True)
def adhesion_torques(p, adh, share, v_max, q_total, a_drive, a_brake):
    """Traction and braking torque per axle a wheel can transmit up to ``v_max``: ``share`` of
    the Polach peak at the lighter axle (load transfer at ``a_drive`` / ``a_brake``), the
    lowest over the speed range, plus the wheel's own inertia at that acceleration."""
    r = p[0].radius
    j = effective_mass(p) - p[0].mass  # 2 J / r^2
    fd = lowest_axle_adhesion_force(p, adh, q_total, a_drive, v_max, False)
    fb = lowest_axle_adhesion_force(p, adh, q_total, -a_brake, v_max, True)
    # torque = r F + J a / r per axle, J a / r = (j / 2) r a
    return share * r * fd + 0.5 * j * r * a_drive, share * r * fb + 0.5 * j * r * a_brake


# --- the Python side ----------------------------------------------------------------------------
ADHESION_SHARE = 0.85  # the share of the adhesion peak the controllers plan their torques on
DECEL_SHARE = 0.8  # the share of the braking deceleration their braking curves plan on
DECEL_MAX_MPS2 = 1.6  # and its cap


def adhesion_plan(cfg: TaskSetup, mu0: float, adhesion_share: float = ADHESION_SHARE
                  ) -> tuple[float, float, float]:
    """What a driver told the rail's ``mu0`` can plan on: (drive torque, brake torque) per
    wheelset at ``adhesion_share`` of the Polach peak at the highest limit (the load transfer
    planned within 0.95 mu0 g), and the deceleration that brake torque (within the electric
    brake's) and the running resistance give the train."""
    v, m = cfg.vehicle, cfg.mdp
    p = v.bundle(getattr(cfg, "consist", None))
    adh = cfg.adhesion.bundle(float(mu0))
    r = v.wheel_radius_m
    m_eff = effective_mass(p)  # the train's
    a_drive = 2.0 * m.torque_max_nm / r / m_eff
    a_brake = 2.0 * -m.torque_min_nm / r / m_eff
    vmax = max(s.speed_limit_mps for s in cfg.track.sections)
    q_total = normal_load(p, steepest_grade_cos(cfg.track.bundle()))  # the locomotive's weight
    a_adh = 0.95 * float(mu0) * GRAVITY_MPS2  # plan the load transfer within the adhesion
    t_drive, t_brake = adhesion_torques(p, adh, adhesion_share, vmax, q_total,
                                        min(a_drive, a_adh), min(a_brake, a_adh))
    t_brake_eff = min(t_brake, -m.torque_min_nm)
    decel = (2.0 * t_brake_eff / r + p[0]["mass"] * p[0]["g"] * p[0]["davis_a"]) / m_eff
    return float(t_drive), float(t_brake), float(decel)


def planning_deceleration(cfg: TaskSetup, mu0: float) -> float:
    """The deceleration the controllers' braking curves plan on at ``mu0`` (their defaults:
    ``DECEL_SHARE`` of :func:`adhesion_plan`'s, at most ``DECEL_MAX_MPS2``)."""
    return min(DECEL_MAX_MPS2, DECEL_SHARE * adhesion_plan(cfg, mu0)[2])


class CompiledPolicy:
    """Base of the controllers: packed parameters ``cp`` (retuned per mu0), state ``cs``."""

    kind = KIND_PI
    name = "controller"

    def __init__(self, cfg: TaskSetup, mu0: float | None = None,
                 adhesion_share: float = ADHESION_SHARE, decel_share: float = DECEL_SHARE,
                 decel_max_mps2: float = DECEL_MAX_MPS2,
                 band_mps: float = 0.05, approach_m: float = 0.5, obstacle_margin_m: float = 1.0,
                 hold_brake: bool = True):
        if not 0.0 < adhesion_share <= 1.0:
            raise ConfigError(f"adhesion_share = {adhesion_share} must lie in (0, 1].")
        if not 0.0 < decel_share <= 1.0:
            raise ConfigError(f"decel_share = {decel_share} must lie in (0, 1].")
        self.cfg = cfg
        self.fixed_mu0 = mu0
        self.adhesion_share = adhesion_share
        self.decel_share = decel_share
        self.decel_max = decel_max_mps2
        self.band = band_mps
        self.approach = approach_m
        self.obstacle_margin = obstacle_margin_m
        self.hold_brake = hold_brake
        self.p = cfg.vehicle.bundle(getattr(cfg, "consist", None))
        self.track = cfg.track.bundle()
        self.cs = np.zeros(N_CS)
        self.sched = np.zeros((1, 3))
        self.mu0: float | None = None
        self.cp = np.zeros(N_CP)
        self.tune(cfg.adhesion.mu0 if mu0 is None else mu0)
        controller_reset(self.cs)

    # the controller's view of the rail: the episode's mu0 (a driver is told the condition)
    def tune(self, mu0: float) -> None:
        if self.mu0 == mu0:
            return
        cfg, p = self.cfg, self.p
        v, m = cfg.vehicle, cfg.mdp
        self.mu0 = float(mu0)
        r = v.wheel_radius_m
        m_eff = effective_mass(p)  # the train's
        t_drive, t_brake, decel = adhesion_plan(cfg, self.mu0, self.adhesion_share)
        cp = self.cp
        cp[:] = 0.0
        cp[CP_KIND] = self.kind
        cp[CP_DECEL] = min(self.decel_max, self.decel_share * decel)
        cp[CP_BAND] = self.band
        cp[CP_APPROACH] = self.approach
        cp[CP_S0] = m.s_safe_m + self.obstacle_margin
        cp[CP_DEST] = m.destination(cfg.track)
        cp[CP_DT] = cfg.integrator.dt_control_s
        cp[CP_TMIN] = m.torque_min_nm
        cp[CP_TMAX] = m.torque_max_nm
        cp[CP_T_DRIVE] = t_drive
        cp[CP_T_BRAKE] = t_brake
        cp[CP_HOLD_BRAKE] = v.hydraulic_brake_max_nm if self.hold_brake else 0.0
        cp[CP_STOP_SPEED] = m.arrive_speed_mps
        self._tune_more(cp, m_eff, r)

    def _tune_more(self, cp, m_eff: float, r: float) -> None:
        pass

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        if self.fixed_mu0 is None and info is not None and info.get("mu0") is not None:
            self.tune(float(info["mu0"]))
        controller_reset(self.cs)

    def act(self, obs, info: Mapping[str, Any]) -> tuple[float, float]:
        t, b = controller_command(self.cp, self.cs, self.sched, self.track, self.p,
                                  float(info["position_m"]), float(info["speed_mps"]),
                                  float(info.get("gap_m", math.inf)))
        return float(t), float(b)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(mu0={self.mu0})"


class PIController(CompiledPolicy):
    """PI speed control on a braking-curve-aware target speed (see the module docstring).

    ``bandwidth_radps`` sets the gains: Kp = w M_eff r / 2 (Nm per m/s), Ki = Kp w / 4."""

    kind = KIND_PI
    name = "pi"

    def __init__(self, cfg: TaskSetup, mu0: float | None = None, bandwidth_radps: float = 2.0,
                 **kw):
        if not 0.0 < bandwidth_radps <= 50.0:
            raise ConfigError(f"bandwidth_radps = {bandwidth_radps} must lie in (0, 50].")
        self.bandwidth = bandwidth_radps
        super().__init__(cfg, mu0, **kw)

    def _tune_more(self, cp, m_eff: float, r: float) -> None:
        w = self.bandwidth
        cp[CP_KP] = w * m_eff * r / 2.0
        cp[CP_KI] = cp[CP_KP] * w / 4.0


class CarFollowingController(CompiledPolicy):
    """Constant-time-gap car following with a safe-speed bound (see the module docstring)."""

    kind = KIND_FOLLOW
    name = "car_following"

    def __init__(self, cfg: TaskSetup, mu0: float | None = None, time_gap_s: float = 1.0,
                 k_gap: float = 0.3, k_rel: float = 0.9, k_speed: float = 1.5,
                 lead_filter_s: float = 0.2, **kw):
        if time_gap_s < 0.0 or k_gap <= 0.0 or k_rel < 0.0 or k_speed <= 0.0:
            raise ConfigError("car following needs time_gap_s >= 0, k_gap > 0, k_rel >= 0 and "
                              "k_speed > 0.")
        self.gains = (time_gap_s, k_gap, k_rel, k_speed, lead_filter_s)
        super().__init__(cfg, mu0, **kw)

    def _tune_more(self, cp, m_eff: float, r: float) -> None:
        h, kg, kr, kv, tau = self.gains
        cp[CP_TIME_GAP] = h
        cp[CP_K_GAP] = kg
        cp[CP_K_REL] = kr
        cp[CP_K_SPEED] = kv
        cp[CP_LEAD_TAU] = max(tau, cp[CP_DT])


class _ProfilePolicy(CompiledPolicy):
    use_brake = False
    derated = False  # plan within the adhesion-aware torque bounds (the tracker can follow it)

    def _tune_more(self, cp, m_eff: float, r: float) -> None:
        m = self.cfg.mdp
        lo, hi = m.torque_min_nm, m.torque_max_nm
        if self.derated:
            lo, hi = max(lo, -cp[CP_T_BRAKE]), min(hi, cp[CP_T_DRIVE])
        self.profile = minimum_time_profile(self.cfg, self.mu0, use_brake=self.use_brake,
                                            torque_min_nm=lo, torque_max_nm=hi)
        if not self.profile.feasible:
            raise ConfigError(f"no minimum-time profile at mu0 = {self.mu0}: "
                              f"{self.profile.reason}.")
        cp[CP_KP] = 2.0 * m_eff * r / 2.0
        cp[CP_FF_SHARE] = 1.0
        self.sched = self._schedule()

    def _schedule(self) -> np.ndarray:
        raise NotImplementedError


class MinTimeOpenLoop(_ProfilePolicy):
    """The minimum-time profile's torque schedule replayed open loop in time."""

    kind = KIND_PROFILE_OPEN
    name = "min_time_open_loop"

    def _schedule(self) -> np.ndarray:
        m = self.cfg.mdp
        thr = m.smoothing_threshold_nm if m.smoothing else None
        t, u, b = replay_schedule(self.profile, self.cfg.integrator.dt_control_s, thr)
        return np.ascontiguousarray(np.column_stack([t, u, b]))


class MinTimeTracker(_ProfilePolicy):
    """The minimum-time profile by position as feedforward, plus speed feedback toward it
    (``band_mps`` below it). The profile it tracks is planned within the adhesion-aware torque
    bounds of the PI (a share of the Polach peak), so its T_min is a little above the true
    one's at low friction."""

    kind = KIND_PROFILE_TRACK
    name = "min_time_tracking"
    derated = True

    def _schedule(self) -> np.ndarray:
        pr = self.profile
        mids = 0.5 * (pr.position_m[1:] + pr.position_m[:-1])
        u2 = np.interp(mids, pr.position_m, pr.speed_mps ** 2)
        return np.ascontiguousarray(np.column_stack([mids, u2, pr.torque_nm]))


CONTROLLERS = {"pi": PIController, "car_following": CarFollowingController,
               "min_time_open_loop": MinTimeOpenLoop, "min_time_tracking": MinTimeTracker}


def make_controller(name: str, cfg: TaskSetup, mu0: float | None = None,
                    **kwargs) -> CompiledPolicy:
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ConfigError(f"controller {name!r} is not known; choose one of "
                          f"{', '.join(CONTROLLERS)}.") from None
    return cls(cfg, mu0, **kwargs)


def run_policy(env, policy, seed: int | None = None, options: Mapping[str, Any] | None = None,
               max_steps: int | None = None) -> dict[str, Any]:
    """One episode of ``policy`` in a :class:`~minerail.envs.MineLocoEnv` (possibly wrapped).
    Each step is a :class:`~minerail.control.sim.Command`: the policy's torque as the action
    (on a grid the grid torque at or below it) with its hydraulic brake. Returns the last info
    plus the steps taken and the return."""
    base = env.unwrapped
    grid = base.grid
    tmin, tmax = grid.min_nm, grid.max_nm
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(info)
    total, steps = 0.0, 0
    limit = max_steps if max_steps is not None else 10**9
    while steps < limit:
        torque, brake = command_of(policy.act(obs, info))
        torque = min(max(torque, tmin), tmax)
        action = (base.action_of(torque) if base.continuous_action
                  else grid.action(torque, GRID_FLOOR))
        obs, reward, terminated, truncated, info = env.step(Command(action, max(brake, 0.0)))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            break
    return {**info, "steps": steps, "return": total}
