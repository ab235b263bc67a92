"""The paper's torque study (section II.D, Figs. 4 and 5) on our physics core.

Constant torques of +-18.5, 100, 200, 300 and 388 N m per axle, on the ``straight`` and
``curve`` presets, at mu0 0.2 and 0.4. Protocol (the paper's, as far as it is stated):

* driving (T > 0): from rest, with the speed hold: the torque is cut at the section's limit
  (2.83 m/s) and re-applied below it, for ``DRIVE_DURATION_S``;
* braking (T < 0): from the maximum speed (the limit), the torque held until the vehicle
  stands, then cut (the speed hold's lower end), for ``BRAKE_DURATION_S``; the same run with
  the torque held throughout is recorded as ``reverses_if_held``.

Each of the paper's eight claims (as docs/model.md lists them) is then decided by
:func:`decide_claims` from the table's numbers, with the thresholds below; nothing in the model
is tuned to make a claim hold. The study runs under the default (realistic) vehicle and under
``paper-ideal`` (the ideal reversible torque source the paper's set-up applied), and
:func:`sensitivity` re-decides the claims with each spin-critical model option changed
(:data:`OPTIONS`).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from minerail.config import Config
from minerail.physics.params import EARLIER_CONTACT_N, GRAVITY_MPS2, HERTZ_CONTACT_N

TORQUES_NM = (18.5, 100.0, 200.0, 300.0, 388.0)
TRACKS = ("straight", "curve")
MU0S = (0.2, 0.4)
REFERENCE_MU0 = 0.4  # the paper's Fig. 5 is at mu0 0.4
LARGE_NM = (300.0, 388.0)  # claim 1's "larger torques"
PAPER_RANGE_NM = 300.0  # claim 8: the paper's best range, -300 to 300 N m
DRIVE_DURATION_S = 80.0  # 18.5 N m on the curve needs ~66 s to reach 2.83 m/s
BRAKE_DURATION_S = 30.0
HOLD_WINDOW_S = (2.0, 12.0)  # after reaching the limit: where holding and ripple are measured
REVERSE_SPEED_MPS = 0.05  # moving backwards faster than this after the stop is a reversal
HOLD_TOL = 0.02  # claim 2: overshoot and mean speed within 2 % of the limit
KEEPS_ACCELERATING_S = 0.1  # claim 3: speed still rising > 0.1 s (10 samples) after the cut
OVERSHOOT_TOL = 0.01  # claim 3: ... and more than 1 % above the limit
SIGNIFICANT = 0.05  # claim 6: "significantly longer" read as more than 5 % longer
FLUCTUATES = 2.0  # claim 7: ripple on the curve more than twice the straight's
LOW_SPEED = 0.5  # claim 5: "low speed" read as below half the limit
TRACE_EVERY = 5  # saved traces: every 5th control step (0.05 s)
MODEL_NOTES = {"paper-ideal": "the ideal reversible torque source",
               "simpack-like": "the realistic vehicle without straight-track running resistance"}
# the vehicles the study runs under: name -> overrides of both track presets; paper-ideal and
# simpack-like are the [vehicle] sections of configs/paper-ideal.toml and
# configs/simpack-like.toml (tests/test_torque_study.py checks that they agree)
MODELS = {"default": (), "paper-ideal": ("vehicle.model='ideal'",
                                         f"vehicle.contact_stiffness_n={EARLIER_CONTACT_N:g}"),
          "simpack-like": ("vehicle.davis_a=0.0", "vehicle.davis_b_spm=0.0",
                           "vehicle.davis_c_s2pm2=0.0")}
# spin-critical model options (docs/model.md section 8): name -> overrides of both presets
OPTIONS = {
    "chain-coupled axles": ("vehicle.chain_coupled=true",),
    "contact stiffness 1e6 N (the earlier value)": (
        f"vehicle.contact_stiffness_n={EARLIER_CONTACT_N:g}",),
    "contact stiffness x0.3 of Hertz (6.8e5 N)": (
        f"vehicle.contact_stiffness_n={0.3 * HERTZ_CONTACT_N:.4g}",),
    "contact stiffness x3 of Hertz (6.8e6 N)": (
        f"vehicle.contact_stiffness_n={3.0 * HERTZ_CONTACT_N:.4g}",),
    "CG height 0.3 m": ("vehicle.cg_height_m=0.3",),
    "CG height 0.5 m": ("vehicle.cg_height_m=0.5",),
    "creep fall-off B x0.5": ("adhesion.b_spm=@half",),
    "creep fall-off B x2": ("adhesion.b_spm=@double",),
}


@dataclass(frozen=True)
class Case:
    track: str
    mu0: float
    torque_nm: float

    @property
    def kind(self) -> str:
        return "drive" if self.torque_nm > 0 else "brake"


def cases() -> list[Case]:
    return [Case(tr, mu, s * t) for tr in TRACKS for mu in MU0S for s in (1.0, -1.0)
            for t in TORQUES_NM]


def _configs(overrides: tuple[str, ...] = ()) -> dict:
    from minerail.config import load_config

    return {tr: load_config(tr, list(overrides)) for tr in TRACKS}


def _b_fall(mu0: float) -> float:
    """Polach's B of the fit in mu0 (physics.params.polach_coefficients)."""
    from minerail.physics.params import polach_coefficients

    return float(polach_coefficients(mu0)[0]["b"])


def run_case(cfg: Config, case: Case) -> tuple[dict, pd.DataFrame]:
    """One run: its row of the table and its trace (time, position, speed, applied torque)."""
    from minerail.physics import dynamics as dyn
    from minerail.physics.stepper import Locomotive

    loco = Locomotive.from_config(cfg, mu0=case.mu0)
    limit = float(cfg.track.sections[0].speed_limit_mps)
    dtc = loco.control_dt_s
    row: dict = {"track": case.track, "mu0": case.mu0, "torque_nm": case.torque_nm,
                 "kind": case.kind, "speed_limit_mps": limit}
    if case.kind == "drive":
        n = int(round(DRIVE_DURATION_S / dtc))
        loco.reset(0.0, 0.0)
        states, s = loco.run(np.full(n, case.torque_nm), speed_hold=True)
        t = states[:, dyn.S_T]
        v = states[:, dyn.S_V]
        applied = states[:, dyn.S_TORQUE]
        row["time_to_max_s"] = s["limit_time_s"]
        row["distance_to_max_m"] = s["limit_position_m"]
        row["max_speed_mps"] = s["max_speed_mps"]
        row["overshoot_mps"] = s["max_speed_mps"] - limit
        cut = np.flatnonzero((applied == 0.0) & (np.arange(len(t)) > 0))
        row["accelerating_after_cut_s"] = 0.0  # never cut: it never accelerated after a cut
        if len(cut):
            i0 = cut[0] - 1  # the last sample before the first zero command: torque removed
            falling = np.flatnonzero(np.diff(v[i0:]) < -1e-9)
            # the first speed peak after the cut; if the speed never falls, until the end
            end = i0 + falling[0] if len(falling) else len(t) - 1
            row["accelerating_after_cut_s"] = float(t[end] - t[i0])
        if math.isfinite(s["limit_time_s"]):
            lo, hi = s["limit_time_s"] + HOLD_WINDOW_S[0], s["limit_time_s"] + HOLD_WINDOW_S[1]
            w = (t >= lo) & (t <= hi)
            if w.any():
                row["hold_mean_mps"] = float(v[w].mean())
                row["hold_ripple_mps"] = float(v[w].max() - v[w].min())
                row["hold_std_mps"] = float(v[w].std())
        for key in ("braking_time_s", "braking_distance_m"):
            row[key] = math.nan
    else:
        n = int(round(BRAKE_DURATION_S / dtc))
        loco.reset(0.0, limit)
        states, s = loco.run(np.full(n, case.torque_nm), speed_hold=True)
        t = states[:, dyn.S_T]
        v = states[:, dyn.S_V]
        row["braking_time_s"] = s["stop_time_s"]
        row["braking_distance_m"] = s["stop_position_m"]
        after = s["min_speed_after_stop_mps"]
        row["min_speed_after_stop_mps"] = after
        row["reverses"] = bool(math.isfinite(after) and after < -REVERSE_SPEED_MPS)
        row["reverse_speed_mps"] = max(0.0, -after) if math.isfinite(after) else math.nan
        if math.isfinite(s["stop_time_s"]):
            x = states[:, dyn.S_X]
            after_stop = t >= s["stop_time_s"]
            row["reverse_distance_m"] = float(s["stop_position_m"] - x[after_stop].min())
            moving_back = after_stop & (v < -REVERSE_SPEED_MPS)
            row["reversing_time_s"] = float(moving_back.sum() * dtc)
        loco.reset(0.0, limit)
        _, held = loco.run(np.full(n, case.torque_nm), speed_hold=False)
        row["reverses_if_held"] = bool(held["min_speed_after_stop_mps"] < -REVERSE_SPEED_MPS)
        for key in ("time_to_max_s", "distance_to_max_m", "overshoot_mps"):
            row[key] = math.nan
        row["max_speed_mps"] = s["max_speed_mps"]
    row["spin"] = bool(s["spin"])
    row["slide"] = bool(s["slide"])
    row["spin_time_s"] = float(states[-1, dyn.S_SPIN_TIME])
    row["slide_time_s"] = float(states[-1, dyn.S_SLIDE_TIME])
    row["peak_abs_creep"] = s["peak_abs_creep"]
    row["ok"] = bool(s["ok"])
    keep = slice(None, None, TRACE_EVERY)
    trace = pd.DataFrame({"time_s": states[keep, dyn.S_T], "position_m": states[keep, dyn.S_X],
                          "speed_mps": states[keep, dyn.S_V],
                          "torque_nm": states[keep, dyn.S_TORQUE]})
    trace.insert(0, "torque_case_nm", case.torque_nm)
    trace.insert(0, "mu0", case.mu0)
    trace.insert(0, "track", case.track)
    return row, trace


TABLE_COLUMNS = [
    "track", "mu0", "torque_nm", "kind", "speed_limit_mps", "time_to_max_s", "distance_to_max_m",
    "max_speed_mps", "overshoot_mps", "accelerating_after_cut_s", "hold_mean_mps",
    "hold_ripple_mps", "hold_std_mps", "braking_time_s", "braking_distance_m",
    "min_speed_after_stop_mps", "reverses", "reverse_speed_mps", "reverse_distance_m",
    "reversing_time_s", "reverses_if_held", "spin", "slide", "spin_time_s", "slide_time_s",
    "peak_abs_creep", "ok",
]


def run_study(overrides: tuple[str, ...] = (), bar=None
              ) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """All 40 runs. Returns (table, traces, info). An override ``adhesion.b_spm=@half`` (or
    ``@double``) scales Polach's B of each run's mu0 fit. ``bar`` (a
    :func:`minerail.progress.bar`) counts the runs."""
    t0 = time.perf_counter()
    scale = {"@half": 0.5, "@double": 2.0}
    fixed = tuple(o for o in overrides if o.split("=", 1)[-1] not in scale)
    b_scale = [scale[o.split("=", 1)[1]] for o in overrides if o.split("=", 1)[-1] in scale]
    cfgs = _configs(fixed)
    rows, traces = [], []
    for case in cases():
        cfg = cfgs[case.track]
        if b_scale:
            cfg = cfg.replace(**{"adhesion.b_spm": b_scale[0] * _b_fall(case.mu0)})
        row, trace = run_case(cfg, case)
        rows.append(row)
        traces.append(trace)
        if bar is not None:
            bar.update(1)
    table = pd.DataFrame(rows).reindex(columns=TABLE_COLUMNS)
    info = {"runs": len(rows), "simulate_s": time.perf_counter() - t0,
            "vehicle_model": cfgs["straight"].vehicle.model,
            "config_hash": {k: c.hash() for k, c in cfgs.items()},
            "dt_physics_s": cfgs["straight"].integrator.dt_physics_s,
            "dt_control_s": cfgs["straight"].integrator.dt_control_s}
    return table, pd.concat(traces, ignore_index=True), info


# --- claims ------------------------------------------------------------------------------
CLAIMS = (
    "at large torques, driving and braking take longer and further at mu0 0.2 than at 0.4",
    "on straight track, 18.5, 100 and 200 Nm let the vehicle hold the set maximum speed",
    "at 300 and 388 Nm the vehicle keeps accelerating for a while after the torque is removed",
    "braking at -18.5 to -300 Nm stops the vehicle near the end point",
    "at -388 Nm the vehicle reverses at a low speed after it stops",
    "on the curve, reaching the maximum speed takes longer (time and distance) than on straight",
    "on the curve, coasting speed fluctuates and does not stay uniform",
    "conclusion: the best torque range is -300 to 300 Nm",
)


def _get(table: pd.DataFrame, track: str, mu0: float, torque: float) -> pd.Series:
    sel = table[(table.track == track) & np.isclose(table.mu0, mu0)
                & np.isclose(table.torque_nm, torque)]
    if len(sel) != 1:
        raise KeyError(f"no unique run for {track}, mu0 {mu0}, {torque} N m")
    return sel.iloc[0]


def _r(x: float, nd: int = 3):
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else round(float(x), nd)


def recommended_range(table: pd.DataFrame, mu0s=MU0S) -> dict:
    """The widest tested torque range in which, on every track and at every mu0 in ``mu0s``,
    no driving torque spins a wheel or overshoots the limit by more than 2 %, and no braking
    torque slides a wheel or reverses the vehicle."""
    drive_ok, brake_ok = [], []
    for t in TORQUES_NM:
        d = [_get(table, tr, mu, t) for tr in TRACKS for mu in mu0s]
        b = [_get(table, tr, mu, -t) for tr in TRACKS for mu in mu0s]
        drive_ok.append(all((not r.spin) and r.overshoot_mps <= HOLD_TOL * r.speed_limit_mps
                            for r in d))
        brake_ok.append(all((not r.slide) and (not r.reverses) for r in b))
    def widest(ok):
        best = None
        for t, good in zip(TORQUES_NM, ok, strict=True):
            if not good:
                break
            best = t
        return best
    return {"drive_max_nm": widest(drive_ok), "brake_max_nm": widest(brake_ok)}


def decide_claims(table: pd.DataFrame, ideal: bool | None = None) -> list[dict]:
    """Each of the eight claims decided from the table: verdict, evidence and, where it does not
    hold (or holds only in part), why. ``ideal`` (the vehicle model the table was made with)
    only changes the explanations; by default it is read from the table's reversals."""
    out = []
    ref = REFERENCE_MU0
    if ideal is None:
        ideal = bool(table[table.kind == "brake"].reverses_if_held.any())

    # 1 ------------------------------------------------------------------------------------
    ev: list[dict[str, Any]] = []
    ok = True
    for tr in TRACKS:
        for t in LARGE_NM:
            a, b = _get(table, tr, 0.2, t), _get(table, tr, 0.4, t)
            c = (a.time_to_max_s > b.time_to_max_s and a.distance_to_max_m > b.distance_to_max_m)
            ok &= bool(c)
            ev.append({"track": tr, "torque_nm": t, "time_to_max_s": [_r(a.time_to_max_s),
                       _r(b.time_to_max_s)], "distance_to_max_m": [_r(a.distance_to_max_m),
                       _r(b.distance_to_max_m)], "longer_at_0.2": bool(c)})
            a, b = _get(table, tr, 0.2, -t), _get(table, tr, 0.4, -t)
            c = (a.braking_time_s > b.braking_time_s
                 and a.braking_distance_m > b.braking_distance_m)
            ok &= bool(c)
            ev.append({"track": tr, "torque_nm": -t, "braking_time_s": [_r(a.braking_time_s),
                       _r(b.braking_time_s)], "braking_distance_m": [_r(a.braking_distance_m),
                       _r(b.braking_distance_m)], "longer_at_0.2": bool(c)})
    small = _get(table, "straight", 0.2, 100.0), _get(table, "straight", 0.4, 100.0)
    why = ("Pairs are [mu0 0.2, mu0 0.4]. Above the adhesion limit the creep force, not the "
           "torque, sets the acceleration, and it is lower on wet rail. Below it the friction "
           f"does not matter: 100 N m reaches the limit in {_r(small[0].time_to_max_s)} s at "
           f"0.2 and {_r(small[1].time_to_max_s)} s at 0.4.")
    out.append(_claim(1, ok, ev, why))

    # 2 ------------------------------------------------------------------------------------
    ev, ok = [], True
    for t in (18.5, 100.0, 200.0):
        for mu in (ref, 0.2):
            r = _get(table, "straight", mu, t)
            lim = r.speed_limit_mps
            c = (math.isfinite(r.time_to_max_s) and r.overshoot_mps <= HOLD_TOL * lim
                 and abs(r.hold_mean_mps - lim) <= HOLD_TOL * lim)
            if mu == ref:
                ok &= bool(c)
            ev.append({"mu0": mu, "torque_nm": t, "time_to_max_s": _r(r.time_to_max_s),
                       "max_speed_mps": _r(r.max_speed_mps, 4),
                       "hold_mean_mps": _r(r.hold_mean_mps, 4),
                       "hold_ripple_mps": _r(r.hold_ripple_mps, 4), "holds_limit": bool(c)})
    why = (f"Decided at mu0 {ref} (the paper's Fig. 5); held means overshoot and mean speed in "
           f"the {HOLD_WINDOW_S[0]:g}-{HOLD_WINDOW_S[1]:g} s after reaching the limit within "
           f"{100 * HOLD_TOL:g} % of it. Below adhesion the wheel torque follows the hold "
           "switch at once; the residual ripple is the 10 ms sampling of the hold.")
    out.append(_claim(2, ok, ev, why))

    # 3 ------------------------------------------------------------------------------------
    ev, ok = [], True
    for t in LARGE_NM:
        for mu in (ref, 0.2):
            r = _get(table, "straight", mu, t)
            lim = r.speed_limit_mps
            c = (r.accelerating_after_cut_s > KEEPS_ACCELERATING_S
                 and r.overshoot_mps > OVERSHOOT_TOL * lim)
            ok &= bool(c)  # decided at both frictions
            ev.append({"mu0": mu, "torque_nm": t, "spin": bool(r.spin),
                       "accelerating_after_cut_s": _r(r.accelerating_after_cut_s),
                       "max_speed_mps": _r(r.max_speed_mps, 4),
                       "overshoot_mps": _r(r.overshoot_mps, 4), "keeps_accelerating": bool(c)})

    def cases_where(key):
        got = [f"{e['torque_nm']:g} N m at mu0 {e['mu0']:g}" for e in ev if e[key]]
        return ", ".join(got) if got else "none"

    why = (f"Decided at mu0 {ref} and 0.2 (both runs of each torque). Keeps accelerating (for "
           f"more than {KEEPS_ACCELERATING_S:g} s after the cut, over {100 * OVERSHOOT_TOL:g} % "
           f"above the limit): {cases_where('keeps_accelerating')}. A wheel spins: "
           f"{cases_where('spin')}. In this model the vehicle can keep accelerating after the "
           "torque is cut only while a wheel spins: the wheelset's excess rotation keeps "
           "pushing through the creep force until its slip is gone. A wheel that adheres has no "
           "such store (its slip relaxes in about 0.1 ms), so the speed stops rising within one "
           "control step. "
           + ("The motor is an ideal torque source (no speed or power limit), as in the paper's "
              "set-up, so a spinning wheel stores a lot of energy at mu0 0.2." if ideal else
              "The traction envelope (P / omega, a cut-off at 10.2 km/h on the vehicle's and "
              "the rims' speed) bounds how fast a spinning wheel can turn, so little rotation "
              "is stored and a spin need not carry the vehicle past the limit."))
    out.append(_claim(3, ok, ev, why))

    # 4 ------------------------------------------------------------------------------------
    ev, ok = [], True
    for t in (-18.5, -100.0, -200.0, -300.0):
        for mu in (ref, 0.2):
            r = _get(table, "straight", mu, t)
            c = math.isfinite(r.braking_time_s) and not r.reverses
            ok &= bool(c)  # decided at both frictions
            ev.append({"mu0": mu, "torque_nm": t, "braking_time_s": _r(r.braking_time_s),
                       "braking_distance_m": _r(r.braking_distance_m),
                       "min_speed_after_stop_mps": _r(r.min_speed_after_stop_mps, 4),
                       "slide": bool(r.slide), "stops_and_stays": bool(c),
                       "reverses_if_held": bool(r.reverses_if_held)})
    held = [e["torque_nm"] for e in ev if e["reverses_if_held"]]
    why = ("Decided at mu0 0.4 and 0.2: the vehicle comes to a standstill and does not move "
           f"back faster than {REVERSE_SPEED_MPS} m/s once the braking torque is cut at "
           "standstill (\"near the end point\" cannot be placed: the runs start at the limit "
           "and stop within a few metres, or 21 m at -18.5 N m). "
           + ("Were the torque held after the stop, every one of them would drive the vehicle "
              "backwards, since any torque above about 10 N m beats the static resistance of "
              "7 N/kN: the paper's description fits only a torque cut at standstill."
              if ideal else
              "Held after the stop the torque does nothing: the electric brake fades to zero "
              "at standstill and cannot drive backwards"
              + (f" (yet {', '.join(f'{t:g}' for t in held)} N m moved back)." if held
                 else ".")))
    out.append(_claim(4, ok, ev, why))

    # 5 ------------------------------------------------------------------------------------
    ev = []
    r = _get(table, "straight", ref, -388.0)
    lim = r.speed_limit_mps
    ok = bool(r.reverses and r.reverse_speed_mps < LOW_SPEED * lim)
    for mu in (ref, 0.2):
        q = _get(table, "straight", mu, -388.0)
        ev.append({"mu0": mu, "torque_nm": -388.0, "braking_time_s": _r(q.braking_time_s),
                   "slide": bool(q.slide), "reverses": bool(q.reverses),
                   "reverse_speed_mps": _r(q.reverse_speed_mps, 4),
                   "reverse_distance_m": _r(q.reverse_distance_m),
                   "reversing_time_s": _r(q.reversing_time_s)})
    if ideal:
        why = ("The wheels slide at -388 N m and, driven by the reversible motor, turn "
               "backwards while the vehicle is still moving forwards; when the torque is cut at "
               "standstill their backward rotation pulls the vehicle back through the creep "
               "force. The backward motion is slow but not at constant speed: the running "
               f"resistance brings it to rest again after {_r(r.reversing_time_s)} s. At -300 "
               "N m (no slide at mu0 0.4) the vehicle stays put.")
    else:
        why = ("A real locomotive's electric brake opposes the wheels' rotation and fades to "
               "zero at standstill; driving backwards takes the reverser, accepted only at "
               "standstill. So the vehicle stops at -388 N m and stays: the paper's reversal "
               "is a property of the ideal reversible torque source its set-up applied "
               "(preset paper-ideal reproduces it).")
    out.append(_claim(5, ok, ev, why))

    # 6 ------------------------------------------------------------------------------------
    ev, ok, sig = [], True, []
    for t in TORQUES_NM:
        for mu in (ref, 0.2):
            a, b = _get(table, "curve", mu, t), _get(table, "straight", mu, t)
            dt_rel = a.time_to_max_s / b.time_to_max_s - 1.0
            dx_rel = a.distance_to_max_m / b.distance_to_max_m - 1.0
            longer = dt_rel > 0 and dx_rel > 0
            significant = dt_rel > SIGNIFICANT and dx_rel > SIGNIFICANT
            if mu == ref:
                ok &= bool(significant)
                if significant:
                    sig.append(t)
            ev.append({"mu0": mu, "torque_nm": t, "time_to_max_s": [_r(a.time_to_max_s),
                       _r(b.time_to_max_s)], "distance_to_max_m": [_r(a.distance_to_max_m),
                       _r(b.distance_to_max_m)], "time_longer_pct": _r(100 * dt_rel, 2),
                       "distance_longer_pct": _r(100 * dx_rel, 2), "longer": bool(longer),
                       "significantly_longer": bool(significant)})
    veh, radius = _study_vehicle()
    res_curve = _curve_resistance_n(veh, radius)
    r = veh.wheel_radius_m
    lo, mid = TORQUES_NM[0], TORQUES_NM[1]
    why = (f"Pairs are [curve, straight]. \"Significantly\" read as more than "
           f"{100 * SIGNIFICANT:g} % longer, decided at mu0 {ref}. In a 1-D model the curve "
           f"only adds the curve resistance, {res_curve:.1f} N at R = {radius:g} m "
           f"({veh.curve_a_npkn_m:g}/(R - {veh.curve_b_m:g}) N/kN): "
           + f"{100 * res_curve / (2 * lo / r):.0f} % of the tractive force at {lo:g} N m"
           + f" but {100 * res_curve / (2 * mid / r):.1f} % at {mid:g} N m. "
           + ("Significantly longer only at " + ", ".join(f"{t:g}" for t in sig) + " N m. "
              if sig and not ok else "")
           + "The paper's multibody model adds flange contact and lateral creep forces that a "
           "1-D model does not have.")
    out.append(_claim(6, ok, ev, why))

    # 7 ------------------------------------------------------------------------------------
    ev, ok = [], True
    for t in (18.5, 100.0, 200.0):
        a, b = _get(table, "curve", ref, t), _get(table, "straight", ref, t)
        ratio = a.hold_ripple_mps / b.hold_ripple_mps if b.hold_ripple_mps > 0 else math.inf
        c = ratio > FLUCTUATES
        ok &= bool(c)
        ev.append({"mu0": ref, "torque_nm": t, "hold_ripple_mps": [_r(a.hold_ripple_mps, 4),
                   _r(b.hold_ripple_mps, 4)], "hold_std_mps": [_r(a.hold_std_mps, 5),
                   _r(b.hold_std_mps, 5)], "ripple_ratio": _r(ratio), "fluctuates_more": bool(c)})
    largest = max(e["hold_ripple_mps"][0] for e in ev)
    straight = max(e["hold_ripple_mps"][1] for e in ev)
    why = (f"Pairs are [curve, straight]; ripple is the peak-to-peak speed in the hold window, "
           f"\"fluctuates\" read as more than {FLUCTUATES:g} times the straight's. The 1-D model "
           "has a constant curve resistance and no lateral dynamics (no hunting, flange "
           "contact or curving creep forces), so "
           + (f"the curve's ripple (at most {largest:g} m/s) is only the speed hold switching "
              "against the curve resistance; the straight's is "
              + ("none (it has no resistance to switch against)" if straight == 0.0 else
                 f"at most {straight:g} m/s")
              + ": the ratio holds, but the effect is not the multibody model's. "
              if ok else
              "the coasting speed on the curve is as smooth as on straight track: the effect "
              "belongs to the multibody model. ")
           + "Nor can the curve's lower braking speed follow, as our braking runs start "
           "at the limit on both tracks.")
    out.append(_claim(7, ok, ev, why))

    # 8 ------------------------------------------------------------------------------------
    both = recommended_range(table, MU0S)
    per_mu = {f"{mu:g}": recommended_range(table, (mu,)) for mu in MU0S}
    paper = PAPER_RANGE_NM
    ok = both["drive_max_nm"] == paper and both["brake_max_nm"] == paper
    veh, _ = _study_vehicle()
    limit = _study_limit_mps()
    # the envelope's torque at the limit, and the adhesion the paper's torque needs on a
    # statically loaded locomotive: F / Q = 2 T / r / (M g)
    envelope_nm = veh.motor_power_w / (limit / veh.wheel_radius_m)
    need = 2 * paper / veh.wheel_radius_m / (veh.mass_kg * GRAVITY_MPS2)
    ev = [{"mu0": "0.2 and 0.4", **both}] + [{"mu0": k, **v} for k, v in per_mu.items()]
    why = ("Derived as the widest tested range with no spin, no overshoot above 2 %, no slide "
           "and no reversal on both tracks"
           + ("" if ideal else f" (the envelope gives at most P / omega = {envelope_nm:.0f} N m "
              f"at {limit:g} m/s, so the larger commands differ from 200 N m only at low speed)")
           + ". "
           f"At mu0 0.4 it is -{per_mu['0.4']['brake_max_nm']:g} to "
           f"{per_mu['0.4']['drive_max_nm']:g} N m, at mu0 0.2 -{per_mu['0.2']['brake_max_nm']:g}"
           f" to {per_mu['0.2']['drive_max_nm']:g} N m: {paper:g} N m per axle needs F/Q = "
           f"{need:.2f}, above what wet rail (mu0 0.2) can "
           "transmit in any friction model, so the paper's range is right for dry rail only.")
    out.append(_claim(8, ok, ev, why))
    return out


def _study_vehicle():
    """(the vehicle, the curve radius in m) of the study's ``curve`` preset."""
    cfg = _preset("curve")
    radius = next(s.radius_m for s in cfg.track.sections if s.radius_m > 0.0)
    return cfg.vehicle, radius


def _study_limit_mps() -> float:
    """The speed limit of the study's tracks (the driving runs' cut, the braking runs' start)."""
    return float(_preset("straight").track.sections[0].speed_limit_mps)


@functools.cache
def _preset(name: str):
    from minerail.config import load_config

    return load_config(name)


def _curve_resistance_n(v, radius_m: float) -> float:
    """The curve resistance W 1e-3 A / (R - B) in N of vehicle ``v`` on radius ``radius_m``
    (docs/model.md section 2, Curve)."""
    return v.mass_kg * GRAVITY_MPS2 * 1e-3 * v.curve_a_npkn_m / (radius_m - v.curve_b_m)


def run_models(overrides: tuple[str, ...] = (), bar=None) -> dict:
    """The study under each vehicle of :data:`MODELS`: {name: (table, traces, info)}."""
    return {name: run_study(tuple(extra) + tuple(overrides), bar)
            for name, extra in MODELS.items()}


N_RUNS = 40  # runs of one study: len(cases())


def study_runs(sensitivity_too: bool) -> int:
    """Runs :func:`run_models` (and :func:`sensitivity` after it) simulate: the progress
    bar's total."""
    return N_RUNS * len(MODELS) * (1 + (len(OPTIONS) if sensitivity_too else 0))


def sensitivity(base: dict[str, list[dict]] | None = None,
                overrides: tuple[str, ...] = (), bar=None) -> pd.DataFrame:
    """Each claim's verdict under each vehicle of :data:`MODELS` with every option of
    :data:`OPTIONS` applied in turn: one row per (vehicle, option), a column per claim ("H" holds,
    "-" does not). ``bar`` counts the runs."""
    rows = []
    for model, extra in MODELS.items():
        runs = [("as configured", ())] + list(OPTIONS.items())
        for name, opt in runs:
            if name == "as configured" and base is not None and model in base:
                claims = base[model]
            else:
                table, _, _ = run_study(tuple(extra) + tuple(opt) + tuple(overrides), bar)
                claims = decide_claims(table, ideal=model == "paper-ideal")
            row = {"vehicle": model, "option": name}
            for c in claims:
                row[f"claim {c['id']}"] = "H" if c["verdict"] == "holds" else "-"
            rows.append(row)
    return pd.DataFrame(rows)


def _claim(n: int, ok: bool, evidence: list, why: str) -> dict:
    return {"id": n, "claim": CLAIMS[n - 1], "verdict": "holds" if ok else "does not hold",
            "evidence": evidence, "why": why}


# --- figures -----------------------------------------------------------------------------
_COLORS = {18.5: "tab:blue", 100.0: "tab:orange", 200.0: "tab:green", 300.0: "tab:red",
           388.0: "tab:purple"}


def _curve(traces: pd.DataFrame, track: str, mu0: float, torque: float):
    sel = traces[(traces.track == track) & np.isclose(traces.mu0, mu0)
                 & np.isclose(traces.torque_case_nm, torque)]
    return sel.time_s.to_numpy(), sel.speed_mps.to_numpy()


def fig5(traces: pd.DataFrame, mu0: float = REFERENCE_MU0):
    """Like the paper's Fig. 5: speed against time at one mu0, straight (top) and curve
    (bottom): (a) small and (b) large driving torques, (c) small and (d) large braking."""
    from minerail.analysis.traces import speed_time_axes
    from minerail.io import pyplot as _plt

    plt = _plt()
    groups = [((18.5, 100.0, 200.0), (0, 80)), ((300.0, 388.0), (0, 12)),
              ((-18.5, -100.0, -200.0), (0, 20)), ((-300.0, -388.0), (0, 12))]
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), sharey=True)
    for row, track in enumerate(TRACKS):
        for col, (torques, xlim) in enumerate(groups):
            curves = []
            for t in torques:
                tt, vv = _curve(traces, track, mu0, t)
                curves.append((f"{t:g} N m", tt, vv, {"color": _COLORS[abs(t)], "lw": 1.3}))
            tag = "abcd"[col] + str(row + 1)
            speed_time_axes(axes[row, col], curves, 2.83, f"({tag}) {track}, mu0 {mu0:g}",
                            xlim)
            if col:
                axes[row, col].set_ylabel("")
    fig.suptitle(f"Speed of the CTY1.5/6 model under constant axle torques (mu0 {mu0:g}); "
                 "driving with the speed hold from rest, braking from 2.83 m/s", fontsize=11)
    fig.tight_layout()
    return fig


def fig4(traces: pd.DataFrame):
    """Like the paper's Fig. 4: the large torques at mu0 0.2 (dashed) and 0.4 (solid)."""
    from minerail.analysis.traces import speed_time_axes
    from minerail.io import pyplot as _plt

    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharey="row")
    for col, track in enumerate(TRACKS):
        for row, sign in enumerate((1.0, -1.0)):
            curves = []
            for t in LARGE_NM:
                for mu, ls in ((0.4, "-"), (0.2, "--")):
                    tt, vv = _curve(traces, track, mu, sign * t)
                    curves.append((f"{sign * t:g} N m, mu0 {mu:g}", tt, vv,
                                   {"color": _COLORS[t], "ls": ls, "lw": 1.3}))
            kind = "driving from rest" if sign > 0 else "braking from 2.83 m/s"
            speed_time_axes(axes[row, col], curves, 2.83, f"{track}: {kind}",
                            (0, 14) if sign > 0 else (0, 10))
    fig.suptitle("Wet (mu0 0.2, dashed) against dry (mu0 0.4, solid) rail at the large torques",
                 fontsize=11)
    fig.tight_layout()
    return fig


def adhesion_figure(speed_mps: float = 2.0):
    """Polach's adhesion curves at mu0 0.2 and 0.4 with the adhesion each study torque needs
    on a statically loaded axle."""
    from minerail.io import pyplot as _plt
    from minerail.physics.adhesion import creep_curve
    from minerail.physics.params import GRAVITY_MPS2, VehicleParams, polach_coefficients

    plt = _plt()
    v = VehicleParams()
    q = 0.5 * v.mass_kg * GRAVITY_MPS2
    creep = np.geomspace(1e-5, 1.0, 400)
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for mu, ls in ((0.4, "-"), (0.2, "--")):
        f = creep_curve(creep, speed_mps, q, polach_coefficients(mu), v.contact_stiffness_n)
        ax.plot(100 * creep, f, color="k", ls=ls, label=f"Polach, mu0 {mu:g}")
    for t in TORQUES_NM:
        need = t / v.wheel_radius_m / q
        ax.axhline(need, color=_COLORS[t], lw=0.9, ls=":", label=f"{t:g} N m needs {need:.3f}")
    ax.set_xscale("log")
    ax.set_xlabel("creep (%)")
    ax.set_ylabel("adhesion coefficient F/Q")
    ax.set_title(f"Creep-force curves at {speed_mps:g} m/s, static axle load {q:.0f} N")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return fig


# --- writing -----------------------------------------------------------------------------
def write_study(out_dir: Path, table: pd.DataFrame, traces: pd.DataFrame, claims: list[dict],
                info: dict, figures: bool = True, models: dict | None = None,
                sens: pd.DataFrame | None = None) -> dict:
    """table.csv, traces.parquet, claims.json, summary.md and the figures, atomically each;
    with ``models`` = {name: (table, claims)} of the other vehicles (paper-ideal, simpack-like)
    also table_<name>.csv (table_paper_ideal.csv, table_simpack_like.csv) and their claims,
    with ``sens`` the sensitivity table (sensitivity.csv)."""
    from minerail.analysis.traces import save_figure
    from minerail.io import (
        atomic_write,
        atomic_write_json,
        atomic_write_text,
        write_parquet,
    )

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(out_dir / "table.csv",
                       table.to_csv(index=False, float_format="%.6g").encode())
    write_parquet(out_dir / "traces.parquet", traces)
    rec = {**recommended_range(table), "per_mu0": {f"{m:g}": recommended_range(table, (m,))
                                                     for m in MU0S}}
    files = {}
    t0 = time.perf_counter()
    if figures:
        files["fig4"] = save_figure(fig4(traces), out_dir / "fig4_friction.png").name
        for mu in MU0S:
            files[f"fig5_mu{mu:g}"] = save_figure(
                fig5(traces, mu), out_dir / f"fig5_speed_time_mu{mu:g}.png").name
        files["adhesion"] = save_figure(adhesion_figure(), out_dir / "adhesion.png").name
    info = {**info, "figures_s": time.perf_counter() - t0}
    doc = {"claims": claims, "recommended_range_nm": rec, "settings": _settings(), "info": info}
    extra = []
    for name, (m_table, m_claims) in (models or {}).items():
        key = name.replace("-", "_")
        atomic_write(out_dir / f"table_{key}.csv",
                     m_table.to_csv(index=False, float_format="%.6g").encode())
        doc[key] = {"claims": m_claims, "recommended_range_nm": recommended_range(m_table)}
        extra += ["", f"## Claims under {name} ({MODEL_NOTES.get(name, name)})", ""]
        extra += [f"{c['id']}. **{c['verdict']}**: {c['claim']}. {c['why']}" for c in m_claims]
    if sens is not None:
        atomic_write(out_dir / "sensitivity.csv", sens.to_csv(index=False).encode())
        doc["sensitivity"] = sens.to_dict(orient="records")
        extra += ["", "## Sensitivity of the verdicts to the spin-critical options", "",
                  "H: holds, -: does not hold.", "", sensitivity_markdown(sens)]
    atomic_write_json(out_dir / "claims.json", doc)
    atomic_write_text(out_dir / "summary.md",
                      summary_markdown(table, claims, rec, files, info) + "\n".join(extra)
                      + ("\n" if extra else ""))
    return {"recommended": rec, "files": files, "info": info}


def sensitivity_markdown(sens: pd.DataFrame) -> str:
    cols = list(sens.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in sens.iterrows():
        lines.append("| " + " | ".join(str(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def _settings() -> dict:
    return {"torques_nm": list(TORQUES_NM), "tracks": list(TRACKS), "mu0": list(MU0S),
            "reference_mu0": REFERENCE_MU0, "drive_duration_s": DRIVE_DURATION_S,
            "brake_duration_s": BRAKE_DURATION_S, "hold_window_s": list(HOLD_WINDOW_S),
            "reverse_speed_mps": REVERSE_SPEED_MPS, "hold_tolerance": HOLD_TOL,
            "keeps_accelerating_s": KEEPS_ACCELERATING_S, "overshoot_tolerance": OVERSHOOT_TOL,
            "significant": SIGNIFICANT, "fluctuates_ratio": FLUCTUATES,
            "low_speed_fraction": LOW_SPEED}


def _fmt(x, nd=2):
    if isinstance(x, bool | np.bool_):
        return "yes" if x else "no"
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{nd}f}"


def summary_markdown(table: pd.DataFrame, claims: list[dict], rec: dict, files: dict,
                     info: dict) -> str:
    lines = ["# Torque study (paper section II.D) on the minerail CTY1.5/6 model", "",
             "Constant axle torques on the `straight` and `curve` presets at mu0 0.2 and 0.4. "
             "Driving runs start from rest under the speed hold (torque cut at 2.83 m/s, "
             "re-applied below); braking runs start at 2.83 m/s and the torque is cut at "
             "standstill. `reverses_if_held`: the same braking run with the torque held after "
             "the stop. Every verdict below is computed from `table.csv` by "
             "`minerail.experiments.torque_study.decide_claims`.", "",
             f"Physics step {info['dt_physics_s']:g} s, control step {info['dt_control_s']:g} "
             f"s; {info['runs']} runs simulated in {info['simulate_s']:.2f} s.", "",
             f"Vehicle: {info.get('vehicle_model', 'realistic')}.", "",
             "## Claims", ""]
    for c in claims:
        lines.append(f"{c['id']}. **{c['verdict']}**: {c['claim']}. {c['why']}")
    lines += ["", "## Recommended torque range", "",
              f"On both tracks and at both frictions: -{_fmt(rec['brake_max_nm'], 1)} to "
              f"{_fmt(rec['drive_max_nm'], 1)} N m per axle (no spin, slide, overshoot above 2 % "
              "or reversal)."]
    for mu, r in rec["per_mu0"].items():
        lines.append(f"At mu0 {mu} alone: -{_fmt(r['brake_max_nm'], 1)} to "
                     f"{_fmt(r['drive_max_nm'], 1)} N m.")
    lines += ["", "## Driving (from rest, speed hold)", "",
              "| track | mu0 | torque N m | time to max s | distance to max m | max speed m/s | "
              "still accelerating after cut s | hold ripple m/s | spin | peak creep % |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for _, r in table[table.kind == "drive"].iterrows():
        lines.append(f"| {r.track} | {r.mu0:g} | {r.torque_nm:g} | {_fmt(r.time_to_max_s)} | "
                     f"{_fmt(r.distance_to_max_m)} | {_fmt(r.max_speed_mps, 3)} | "
                     f"{_fmt(r.accelerating_after_cut_s)} | {_fmt(r.hold_ripple_mps, 4)} | "
                     f"{_fmt(r.spin)} | {_fmt(100 * r.peak_abs_creep, 2)} |")
    lines += ["", "## Braking (from 2.83 m/s, torque cut at standstill)", "",
              "| track | mu0 | torque N m | braking time s | braking distance m | slide | "
              "reverses | reverse speed m/s | reverses if held | peak creep % |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for _, r in table[table.kind == "brake"].iterrows():
        lines.append(f"| {r.track} | {r.mu0:g} | {r.torque_nm:g} | {_fmt(r.braking_time_s)} | "
                     f"{_fmt(r.braking_distance_m)} | {_fmt(r.slide)} | {_fmt(r.reverses)} | "
                     f"{_fmt(r.reverse_speed_mps, 3)} | {_fmt(r.reverses_if_held)} | "
                     f"{_fmt(100 * r.peak_abs_creep, 2)} |")
    if files:
        lines += ["", "## Figures", ""]
        for name in files.values():
            lines.append(f"![{name}]({name})")
    lines.append("")
    return "\n".join(lines)
