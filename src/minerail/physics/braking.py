"""The strongest permitted braking to a standstill, and the regulation's braking-distance check.

Braking is simulated with the physics core (:func:`~minerail.physics.dynamics.advance`), not
estimated: every control step the electric brake is commanded at full strength (the envelope
lets through what it can: min(T_max, P / omega), fading at standstill; it acts on each axle
against its own rotation) and the hydraulic brake tops it up, both within the adhesion the
wheels can transmit. That limit is wheel-slide protection (WSP): the braking torque per axle is
the torque that holds the lighter axle's creep force at ``share`` of the peak of Polach's creep
curve (after the load transfer at the current deceleration, at the current speed and mu0) plus
the torque that decelerates the wheelset itself, ``share`` starting at ``WSP_SHARE``. A control
step at whose end an axle's slip has passed the slip velocity of that peak (the unstable side
of the curve) lowers it by 10 % (the WSP releases), and it recovers by 2 % of the peak per
step. The hydraulic brake builds up at its configured rate. Mine cars are unbraked (their mass
and running resistance act through the rigid coupling). :func:`brake_to_stop` measures the share
of the peak the lighter axle's creep force reached.

Coal Mine Safety Regulations (煤矿安全规程, State Administration of Coal Mine Safety, 2016
edition; the article on locomotive haulage): the braking distance of a train shall not exceed
40 m when it hauls material and 20 m when it carries persons (measured at least once a year).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from minerail.physics import brake_test as bt
from minerail.physics import dynamics as dyn
from minerail.physics.adhesion import JIT
from minerail.physics.brake_test import LIMITS_M
from minerail.physics.envelope import electric_brake_limit
from minerail.physics.limits import lighter_axle_peak
from minerail.physics.setup import PhysicsSetup

WSP_SHARE = 0.95  # braking held at this share of the adhesion peak
WSP_RELEASE_AT = 1.0  # an axle whose slip passes this fraction of the peak's slip releases
_WSP_RELEASE = 0.9
_WSP_RECOVER = 0.02
_WSP_FLOOR = 0.3
# brake_to_stop's measurements (its ``meas`` array)
(M_SHARE_SUM, M_SHARE_N, M_SHARE_MIN, M_RELEASES, M_LIMITED_S) = range(5)
N_MEAS = 5

BRAKE_RUN_DTYPE = np.dtype([
    ("n_sub", np.int64),  # physics substeps per control step
    ("dt", np.float64),  # the substep, s
    ("max_steps", np.int64),  # control steps at most before the run counts as not stopping
    ("share0", np.float64),  # the wheel-slide protection's target share of the adhesion peak
    ("t_electric", np.float64),  # the electric brake acts from this time, s (NaN: never)
    ("t_hydraulic", np.float64),  # the hydraulic brake acts from this time, s (NaN: never)
], align=True)
"""The settings of a :func:`brake_to_stop` run, one record (a 0-d array)."""


@nb.njit(**JIT)
def wsp_brake_commands(state, p, adh, track, share, dt_control_s, electric=True,
                       hydraulic=True):
    """(motor torque command, hydraulic brake command, peak creep force N, its slip velocity
    m/s, adhesion-limited target torque N m) of the strongest braking the adhesion allows at
    ``share`` of its peak, for a vehicle moving in +x: the electric brake first (what its
    envelope gives at the wheels' speed), the hydraulic brake for the rest. The peak is that of
    the lighter axle (after the load transfer at the current deceleration), at the current
    speed and mu0. ``electric`` and ``hydraulic`` say which brakes act (both by default)."""
    v = state[dyn.S_V]
    sec = dyn.section_index(track, state[dyn.S_X], int(state[dyn.S_SEC]))
    q1, q2 = dyn.axle_loads_on(p, track, sec, v, state[dyn.S_ACC])
    f_peak, w_peak = lighter_axle_peak(p, adh, q1, q2, max(abs(v), p[0].veps), True)
    # the torque that brings the creep force to the target, plus the torque that decelerates
    # the wheelset itself (J a / r at the current deceleration a)
    r = p[0].radius
    t_adh = share * r * f_peak + p[0].inertia * max(-state[dyn.S_ACC], 0.0) / r
    om = max(abs(state[dyn.S_W1]), abs(state[dyn.S_W2]))
    elec = 0.0
    if electric:
        elec = min(p[0].torque_max, electric_brake_limit(p, om, dt_control_s), t_adh)
    hyd = min(max(t_adh - elec, 0.0), p[0].brake_max) if hydraulic else 0.0
    return -elec, hyd, f_peak, w_peak, t_adh


@nb.njit(inline="always", **JIT)
def _past_peak(state, r, w_peak):
    """An axle's slide passed the slip velocity of the adhesion peak (times WSP_RELEASE_AT):
    the unstable side of the creep curve, where the wheel-slide protection releases."""
    v = state[dyn.S_V]
    lim = WSP_RELEASE_AT * w_peak
    return v - state[dyn.S_W1] * r > lim or v - state[dyn.S_W2] * r > lim


@nb.njit(inline="always", **JIT)
def _lighter_share(state, f_peak):
    """The lighter axle's creep force as a share of the peak ``f_peak`` (braking: > 0)."""
    if state[dyn.S_Q1] <= state[dyn.S_Q2]:
        f = -state[dyn.S_F1]
    else:
        f = -state[dyn.S_F2]
    return f / f_peak if f_peak > 0.0 else 0.0


@nb.njit(**JIT)
def brake_to_stop(state, p, adh, track, settings, meas):
    """Brake from ``state`` (moving in +x) with :func:`wsp_brake_commands` under wheel-slide
    protection until the vehicle stands, then hold it for one second with the hydraulic brake;
    ``p``, ``adh``, ``track`` are the vehicle, adhesion and track bundles, ``settings`` a 0-d
    array of :data:`BRAKE_RUN_DTYPE` (``n_sub`` substeps of ``dt`` per control step,
    ``max_steps``, ``share0``, ``t_electric``, ``t_hydraulic``).

    The electric brake acts from ``t_electric`` s, the hydraulic brake from ``t_hydraulic`` s
    after the start (the driver's action; NaN: that brake is not used); before either acts the
    train runs on without traction.

    The protection: the target starts at ``share0`` of the lighter axle's adhesion peak; a
    control step at whose end an axle slides beyond the peak's slip velocity
    (:func:`_past_peak`) lowers it by 10 % (the protection releases), and every other step
    raises it back by 2 % of the peak, up to ``share0``.

    Returns (braking distance m, stop time s, ok, slid, largest backward speed after the stop):
    the stop at the first substep at which |v| <= the stop speed (found by replaying the
    control step); ``ok`` False if the state became non-finite or it did not stop within
    ``max_steps`` control steps; ``slid``: an axle slid (|creep| > the spin creep). ``meas``
    (N_MEAS entries) gets the share of the peak the lighter axle's creep force reached, summed
    (M_SHARE_SUM) and counted (M_SHARE_N) over the steps that start after one in which the
    brakes applied the whole adhesion target (not limited by the electric envelope, the
    hydraulic build-up or B_max), its smallest value there (M_SHARE_MIN), the releases and the
    time the braking was adhesion-limited."""
    run = settings[()]
    n_sub, dt, max_steps, share0 = run.n_sub, run.dt, run.max_steps, run.share0
    t_electric, t_hydraulic = run.t_electric, run.t_hydraulic
    x0 = state[dyn.S_X]
    t0 = state[dyn.S_T]
    dtc = n_sub * dt
    eps = p[0].stop_speed
    r = p[0].radius
    share = share0
    slid = False
    meas[:] = 0.0
    meas[M_SHARE_MIN] = math.inf
    prev = state.copy()
    limited = False
    for k in range(max_steps):
        prev[:] = state
        t = k * dtc
        elec_on = t >= t_electric  # False for NaN
        hyd_on = t >= t_hydraulic
        tq, b, f_peak, w_peak, t_adh = wsp_brake_commands(state, p, adh, track, share, dtc,
                                                          elec_on, hyd_on)
        if not (elec_on or hyd_on):
            tq, b, t_adh = 0.0, 0.0, math.inf
        if limited and state[dyn.S_V] > eps:  # the step before applied the whole target
            a = _lighter_share(state, f_peak)
            meas[M_SHARE_SUM] += a
            meas[M_SHARE_N] += 1.0
            meas[M_SHARE_MIN] = min(meas[M_SHARE_MIN], a)
        if not dyn.advance(state, p, adh, track, tq, b, n_sub, dt):
            return math.nan, math.nan, False, slid, math.nan
        applied = -state[dyn.S_MOTOR_TORQUE] + state[dyn.S_BRAKE_APPLIED]
        limited = applied >= t_adh * (1.0 - 1e-9)
        if limited:
            meas[M_LIMITED_S] += dtc
        if state[dyn.S_SLIDE] > 0.0:
            slid = True
        if _past_peak(state, r, w_peak):
            meas[M_RELEASES] += 1.0
            share = max(_WSP_FLOOR, share * _WSP_RELEASE)
        else:
            share = min(share0, share + _WSP_RECOVER)
        if state[dyn.S_V] <= eps:
            tmp = prev.copy()
            for _ in range(n_sub):  # the substep of the stop, at the torques the step applied
                dyn.substep(tmp, p, adh, track, state[dyn.S_MOTOR_TORQUE],
                            state[dyn.S_BRAKE_APPLIED], dt)
                if tmp[dyn.S_V] <= eps:
                    break
            x_stop = tmp[dyn.S_X] - x0
            t_stop = tmp[dyn.S_T] - t0
            back = 0.0
            for _ in range(int(round(1.0 / dtc))):
                dyn.advance(state, p, adh, track, 0.0, p[0].brake_max, n_sub, dt)
                back = max(back, -state[dyn.S_V])
            return x_stop, t_stop, True, slid, back
    return state[dyn.S_X] - x0, math.nan, False, slid, math.nan


def braking_track(grade_permille: float, length_m: float = 1000.0):
    """One straight section of constant grade (negative: down grade in the direction of
    travel) without a speed limit that matters."""
    from minerail.physics.track import Section, Track

    return Track(sections=(Section(length_m=length_m, grade_permille=grade_permille,
                                   speed_limit_mps=20.0),), name=f"grade {grade_permille:g}")


def _run_stop(cfg: PhysicsSetup, consist, speed_mps: float, grade_permille: float, mu0: float,
              share: float, max_time_s: float, t_electric: float, t_hydraulic: float):
    """One braking run: (distance, stop time, ok, slid, roll-back, meas, locomotive)."""
    from minerail.physics.stepper import Locomotive

    loco = Locomotive(vehicle=cfg.vehicle, track=braking_track(grade_permille), mu0=mu0,
                      integrator=cfg.integrator, adhesion=cfg.adhesion, consist=consist)
    loco.reset(0.0, float(speed_mps), reverser=1)
    steps = int(math.ceil(max_time_s / loco.control_dt_s))
    meas = np.zeros(N_MEAS)
    settings = np.zeros((), BRAKE_RUN_DTYPE)
    settings["n_sub"], settings["dt"], settings["max_steps"] = loco.n_sub, loco.dt, steps
    settings["share0"] = float(share)
    settings["t_electric"], settings["t_hydraulic"] = float(t_electric), float(t_hydraulic)
    out = brake_to_stop(loco.state, loco.p, loco.adh, loco.track_array, settings, meas)
    return (*out, meas, loco)


def worst_grade(track) -> float:
    """The steepest down grade of a route (per mille, the most negative), or its least up
    grade if it has none: where a train brakes worst in the direction of travel."""
    return float(min(s.grade_permille for s in track.sections))


def man_riding_consist(consist, cars: int | None = None, car_mass_kg: float | None = None):
    """The man-riding train for ``--load people``: ``cars`` man cars (default: as many as the
    config's consist has cars) of ``car_mass_kg`` each (default: the tare MAN_CAR_TARE_KG and
    MAN_CAR_SEATS persons of PERSON_KG of :mod:`brake_test`), unbraked, with the consist's
    running resistance."""
    import dataclasses

    n = consist.cars if cars is None else int(cars)
    m = car_mass_kg
    if m is None:
        m = bt.MAN_CAR_TARE_KG + bt.MAN_CAR_SEATS * bt.PERSON_KG
    return dataclasses.replace(consist, cars=n, car_mass_kg=float(m))


def sanded_mu0(mu0: float) -> float:
    """mu0 with sanding: times SAND_GAIN, at most SAND_MU0_MAX (never lower than without)."""
    return max(mu0, min(bt.SAND_GAIN * mu0, bt.SAND_MU0_MAX))


def verdict(distance: float | None, band: tuple[float, float] | None, limit: float) -> str:
    """``complies`` if the band (or the distance) lies within the limit, ``does not comply`` if
    it lies beyond it (or the train does not stop), else ``inside the uncertainty``."""
    if distance is None:
        return "does not comply"
    lo, hi = band if band is not None else (distance, distance)
    if hi <= limit:
        return "complies"
    if lo > limit:
        return "does not comply"
    return "inside the uncertainty"


def braking_distance(cfg: PhysicsSetup, speed_mps: float, grade_permille: float | None = None,
                     mu0: float | None = None, load: str = "material", share: float = WSP_SHARE,
                     max_time_s: float = 300.0, brakes: str = "both",
                     reaction_s: float = bt.REACTION_S, idle_s: float = bt.IDLE_S,
                     sanding: bool = False, people_cars: int | None = None,
                     people_car_mass_kg: float | None = None, band: bool = True) -> dict:
    """The regulation's braking test of ``cfg``'s locomotive from ``speed_mps`` on a grade (the
    route's worst by default, :func:`worst_grade`): the driver acts at t = ``reaction_s``, the
    electric brake from the next control step, the hydraulic (friction) brake after its idle
    travel ``idle_s`` and build-up, as ``brakes`` says (both, electric, hydraulic), within the
    wheel-slide protection; with ``sanding`` at :func:`sanded_mu0`. The train is the config's
    consist for ``load`` material, the man-riding cars of :func:`man_riding_consist` for
    people. With ``band``, the same test with each main uncertainty changed in turn
    (BAND_MU0, BAND_STIFFNESS, BAND_CG_M of :mod:`brake_test`) gives the band and the verdict."""
    import dataclasses

    if brakes not in bt.BRAKES:
        raise ValueError(f"brakes = {brakes!r}; allowed: {', '.join(bt.BRAKES)}")
    grade_given = grade_permille is not None
    grade = worst_grade(cfg.track) if grade_permille is None else float(grade_permille)
    mu_dry = cfg.adhesion.mu0 if mu0 is None else float(mu0)
    mu = sanded_mu0(mu_dry) if sanding else mu_dry
    consist = (man_riding_consist(cfg.consist, people_cars, people_car_mass_kg)
               if load == "people" else cfg.consist)
    dtc = cfg.integrator.dt_control_s
    t_e = reaction_s + dtc if brakes in ("both", "electric") else math.nan
    t_h = reaction_s + idle_s if brakes in ("both", "hydraulic") else math.nan
    dist, t_stop, ok, slid, back, meas, loco = _run_stop(cfg, consist, speed_mps, grade, mu,
                                                         share, max_time_s, t_e, t_h)
    limit = LIMITS_M[load]
    stopped = bool(ok and math.isfinite(t_stop))
    d = float(dist) if stopped else None
    runs: dict[str, float | None] = {}
    lo_hi: tuple[float, float] | None = None
    if band and stopped:
        veh = cfg.vehicle

        def with_vehicle(**kw):
            return dataclasses.replace(cfg, vehicle=dataclasses.replace(veh, **kw))

        variants = [(f"mu0 x{f:g}", cfg, mu * f) for f in bt.BAND_MU0]
        variants += [(f"contact stiffness x{f:g}",
                      with_vehicle(contact_stiffness_n=veh.contact_stiffness_n * f), mu)
                     for f in bt.BAND_STIFFNESS]
        variants += [(f"cg height {h:g} m", with_vehicle(cg_height_m=h), mu)
                     for h in bt.BAND_CG_M]
        for name, c, m in variants:
            x, tx, okx, *_ = _run_stop(c, consist, speed_mps, grade, min(m, 1.0), share,
                                       max_time_s, t_e, t_h)
            runs[name] = float(x) if okx and math.isfinite(tx) else None
        got = [x for x in runs.values() if x is not None]
        dd = float(dist)  # stopped: d is this
        lo_hi = (min([dd, *got]), max([dd, *got])) if len(got) == len(runs) else (dd, math.inf)
    verdict_ = verdict(d, lo_hi, limit)
    return {"braking_distance_m": d,
            "stop_time_s": float(t_stop) if stopped else None,
            "limit_m": limit, "margin_m": (limit - d) if d is not None else None,
            "band_m": [lo_hi[0], lo_hi[1] if math.isfinite(lo_hi[1]) else None]
            if lo_hi is not None else None,
            "band_runs_m": runs if band else None,
            "verdict": verdict_, "complies": verdict_ == "complies",
            "stops": stopped, "speed_mps": float(speed_mps),
            "grade_permille": grade, "grade_from": "given" if grade_given else "route's worst",
            "load": load, "mu0": loco.mu0, "mu0_unsanded": mu_dry, "sanding": bool(sanding),
            "brakes": brakes, "reaction_s": float(reaction_s),
            "hydraulic_idle_s": float(idle_s) if brakes != "electric" else None,
            "hydraulic_build_up_s": (float(cfg.vehicle.brake_build_up_s)
                                     if brakes != "electric" else None),
            "cars": int(consist.cars), "car_mass_kg": float(consist.car_mass),
            "cars_kind": "man-riding cars" if load == "people" else "mine cars",
            "train_mass_kg": loco.mass_kg,
            "adhesive_mass_kg": float(cfg.vehicle.mass_kg), "wheel_slide": bool(slid),
            "rolls_back_mps": float(back) if stopped else None,
            "wsp_share_target": float(share),
            "adhesion_share_reached": (float(meas[M_SHARE_SUM] / meas[M_SHARE_N])
                                       if meas[M_SHARE_N] > 0 else None),
            "adhesion_share_min": (float(meas[M_SHARE_MIN]) if meas[M_SHARE_N] > 0
                                   else None),
            "adhesion_limited_s": float(meas[M_LIMITED_S]),
            "wsp_releases": int(meas[M_RELEASES]),
            "vehicle_model": cfg.vehicle.model, "config": cfg.name}


def braking_sweep(cfg: PhysicsSetup, speeds=(1.0, 2.0, 2.83), grades=(0.0, -5.0, -10.0),
                  cars=(0, 5, 10), mus=(0.2, 0.4)):
    """:func:`braking_distance` over speeds, grades (per mille), car counts and mu0: a table."""
    import dataclasses

    import pandas as pd

    rows = []
    for n in cars:
        c = dataclasses.replace(cfg,  # type: ignore[type-var]  # a Config: a dataclass
                                consist=dataclasses.replace(cfg.consist, cars=int(n)))
        for mu in mus:
            for g in grades:
                for v in speeds:
                    rows.append(braking_distance(c, v, g, mu, band=False))
    return pd.DataFrame(rows)


def sweep_figure(table):
    """Braking distance against speed for each car count and mu0 (columns: grade), with the
    regulation's limits."""
    from minerail.io import pyplot as _plt

    plt = _plt()
    grades = sorted(table.grade_permille.unique(), reverse=True)
    fig, axes = plt.subplots(1, len(grades), figsize=(4.2 * len(grades), 3.8), sharey=True)
    axes = np.atleast_1d(axes)
    colors = {0: "tab:blue", 5: "tab:orange", 10: "tab:red"}
    for ax, g in zip(axes, grades, strict=True):
        sel = table[table.grade_permille == g]
        for (n, mu), grp in sel.groupby(["cars", "mu0"]):
            grp = grp.sort_values("speed_mps")
            ax.plot(grp.speed_mps, grp.braking_distance_m, marker="o", ms=3,
                    color=colors.get(n, None), ls="-" if mu >= 0.3 else "--",
                    label=f"{n} cars, mu0 {mu:g}")
        for name, lim in LIMITS_M.items():
            ax.axhline(lim, color="k", lw=0.8, ls=":")
            ax.text(sel.speed_mps.min(), lim, f" {name} limit {lim:g} m", va="bottom",
                    fontsize=7)
        ax.set_title(f"grade {g:g} per mille (down < 0)", fontsize=9)
        ax.set_xlabel("initial speed (m/s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("braking distance (m)")
    axes[0].legend(fontsize=7, loc="center left", bbox_to_anchor=(0.0, 0.76))  # empty there
    fig.suptitle("Strongest permitted braking (electric + hydraulic, wheel-slide protection), "
                 "loaded 1-t mine cars", fontsize=10)
    fig.tight_layout()
    return fig
