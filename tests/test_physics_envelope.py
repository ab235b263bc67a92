"""The realistic vehicle (default): the traction envelope of paper Table 1, an electric brake
that stops but never reverses, the reverser, the hydraulic brake's build-up, the consist, and
the physics API refusing absurd commands. The open-loop targets of issue 12 are checked here
with the same runs ``minerail simulate`` makes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from minerail.config import load_config
from minerail.errors import ConfigError
from minerail.physics import dynamics as dyn
from minerail.physics import envelope as env
from minerail.physics.params import GRAVITY_MPS2, ConsistParams
from minerail.physics.stepper import Locomotive

CFG = load_config("straight")
VEH = CFG.vehicle
R = VEH.wheel_radius_m
P = VEH.bundle()


def _loco(mu0=0.4, cfg=CFG, **vehicle):
    veh = dataclasses.replace(cfg.vehicle, **vehicle)
    return Locomotive(vehicle=veh, track=cfg.track, mu0=mu0, integrator=cfg.integrator,
                      consist=cfg.consist)


def _run(torque, seconds, v0=0.0, mu0=0.4, brake=0.0, **kw):
    loco = _loco(mu0, **kw)
    loco.reset(0.0, v0)
    n = int(round(seconds / 0.01))
    return loco.run(np.full(n, float(torque)), brake)


def test_envelope_follows_table_1():
    # maximum tractive force 4.65 kN over two axles at low speed
    assert env.traction_limit(P, 0.5, 0.1, 1.0) == pytest.approx(4650.0 * R / 2, rel=3e-3)
    # the hourly point: 3.2 kN at 6.5 km/h lies on the power hyperbola
    v_h = 6.5 / 3.6
    t_h = env.traction_limit(P, v_h / R, v_h, 1.0)
    assert 2 * t_h / R == pytest.approx(3200.0, rel=1e-9)
    # nothing at and beyond the maximum speed 10.2 km/h, full torque below the taper band
    vmax = VEH.max_speed_mps
    assert vmax == pytest.approx(10.2 / 3.6)
    assert env.traction_limit(P, vmax / R, vmax, 1.0) == 0.0
    assert env.traction_limit(P, 3.0 / R, 3.0, 1.0) == 0.0
    below = vmax - VEH.speed_taper_mps - 1e-6
    assert env.traction_limit(P, below / R, below, 1.0) == pytest.approx(
        VEH.motor_power_w * R / below, rel=1e-6)


def test_electric_brake_fades_to_zero_at_standstill():
    assert env.electric_brake_limit(P, 0.0, 0.01) == 0.0
    fade = VEH.electric_brake_fade_mps
    full = env.electric_brake_limit(P, fade / R, 0.01)
    half = env.electric_brake_limit(P, 0.5 * fade / R, 0.01)
    assert half == pytest.approx(0.5 * full, rel=1e-9)
    # the brake's magnitude is recorded against the reverser, whichever way the wheels turn
    # (the core applies it against each wheel's own rotation)
    assert env.motor_torque(P, -300.0, env.Drive(5.0, 5.0, 1.0, 1.0), 0.01) < 0.0
    assert env.motor_torque(P, -300.0, env.Drive(-5.0, -5.0, -1.0, 1.0), 0.01) < 0.0
    assert env.motor_torque(P, -300.0, env.Drive(0.0, 0.0, 0.0, 1.0), 0.01) == 0.0


@pytest.mark.parametrize("torque,mu0,held", [(-388.0, 0.4, False), (-300.0, 0.2, False),
                                             (-388.0, 0.4, True), (-300.0, 0.2, True)])
def test_the_electric_brake_opposes_each_wheels_own_rotation_and_never_motors(torque, mu0,
                                                                              held):
    # a sliding axle once took the faster axle's sign: the trailing wheel ran backwards (dry
    # -388 N m, -0.49 m/s at the rim; wet -300 N m, -1.64 m/s) and was motored
    loco = _loco(mu0)
    loco.reset(0.0, 2.83)
    states, s = loco.run(np.full(1500, torque), speed_hold=not held)
    assert s["slide"] == 1.0  # the case that matters: an axle slides
    v = states[:, dyn.S_V]
    moving = v > VEH.stop_speed_mps
    for w in (dyn.S_W1, dyn.S_W2):
        assert states[moving, w].min() >= 0.0  # no wheel turns backwards while moving forward
    assert states[-1, dyn.S_E_TRAC] == 0.0  # no substep with positive shaft power
    assert np.all(states[:, dyn.S_POWER] <= 0.0)
    assert states[-1, dyn.S_E_REGEN] > 0.0  # and it does brake electrically
    assert v.min() >= -1e-6  # it stops the vehicle and never drives it backwards


def test_the_wet_stop_at_300_nm_matches_each_wheel_braking_on_its_own():
    # an independent model with each wheel's brake opposing its own rotation: 2.53 m
    _, s = _run(-300.0, 10.0, v0=2.83, mu0=0.2)
    assert s["stop_position_m"] == pytest.approx(2.53, rel=0.02)


def test_wet_rail_388_nm_stays_below_the_maximum_speed():
    # issue 12: held at +388 N m on wet rail the ideal source reached 7.6 m/s, 467 rad/s
    states, s = _run(388.0, 20.0, mu0=0.2)
    assert s["ok"] == 1.0
    assert s["max_speed_mps"] <= 2.9
    w = np.maximum(np.abs(states[:, dyn.S_W1]), np.abs(states[:, dyn.S_W2])) * R
    assert w.max() < 3.1  # the wheels never run away
    over = w > 2.0 * np.abs(states[:, dyn.S_V]) + VEH.spin_slip_mps
    assert over[200:].sum() == 0  # overspeed only while starting (the first 2 s)
    assert s["wheel_overspeed_s"] < 1.5


def test_dry_minus_388_from_the_limit_stops_and_stays_stopped():
    states, s = _run(-388.0, 20.0, v0=2.83)
    assert math.isfinite(s["stop_time_s"])
    assert s["min_speed_mps"] >= -0.05
    assert s["reversed"] == 0.0
    assert states[-1, dyn.S_V] == pytest.approx(0.0, abs=1e-6)


def test_dry_stop_and_start_at_300_nm_lie_in_the_target_ranges():
    _, stop = _run(-300.0, 10.0, v0=2.83)
    assert 1.9 <= stop["stop_position_m"] <= 2.8
    _, start = _run(300.0, 5.0)
    assert 1.5 <= start["limit_time_s"] <= 2.2


@pytest.mark.parametrize("torque,mu0,v0", [(388.0, 0.2, 0.0), (300.0, 0.2, 0.0),
                                           (-388.0, 0.4, 2.83), (-388.0, 0.2, 2.83)])
def test_energy_drawn_never_exceeds_work_plus_losses(torque, mu0, v0):
    states, _ = _run(torque, 20.0, v0=v0, mu0=mu0)
    s = states[-1]
    ke = 0.5 * VEH.mass_kg * (s[dyn.S_V] ** 2 - v0 ** 2) + 0.5 * VEH.wheelset_inertia_kgm2 * (
        s[dyn.S_W1] ** 2 + s[dyn.S_W2] ** 2 - 2 * (v0 / R) ** 2)
    drawn = s[dyn.S_E_TRAC] - s[dyn.S_E_REGEN]
    into = ke + s[dyn.S_E_POT] + s[dyn.S_E_CREEP] + s[dyn.S_E_RES] + s[dyn.S_E_BRAKE]
    assert abs(drawn - into) < 1e-9 * (abs(drawn) + abs(into) + 1.0)
    # no more power than the motors have
    assert np.all(np.abs(states[:, dyn.S_POWER]) <= 2 * VEH.motor_power_w * 1.0001)


def test_reverser_changes_only_at_standstill_and_reverse_is_a_shunting_speed():
    loco = _loco()
    loco.reset(0.0, 1.0)
    assert not loco.set_reverser(-1)  # moving: refused
    assert loco.state[dyn.S_REVERSER] == 1.0
    loco.reset(0.0, 0.0)
    assert loco.set_reverser(-1)
    states, s = loco.run(np.full(1500, -300.0))
    assert s["min_speed_mps"] < -0.9
    assert s["min_speed_mps"] >= -VEH.reverse_speed_mps - 0.01
    # in reverse a positive command brakes electrically and stops without driving forwards
    states, s = loco.run(np.full(1000, 300.0))
    assert states[-1, dyn.S_V] == pytest.approx(0.0, abs=1e-6)
    assert states[:, dyn.S_V].max() <= 1e-6
    with pytest.raises(ValueError, match="direction"):
        loco.set_reverser(0)


def test_hydraulic_brake_builds_up_over_its_build_up_time():
    loco = _loco()
    loco.reset(0.0, 2.0)
    applied = []
    for _ in range(80):
        applied.append(loco.step(0.0, 600.0).brake_applied_nm)
    rate = VEH.hydraulic_brake_max_nm * 0.01 / VEH.brake_build_up_s
    assert applied[0] == pytest.approx(rate)
    assert applied[int(VEH.brake_build_up_s / 0.01) - 1] == pytest.approx(600.0)
    assert np.all(np.diff(applied) >= 0.0)
    ideal = _loco(model="ideal")
    ideal.reset(0.0, 2.0)
    assert ideal.step(0.0, 600.0).brake_applied_nm == 600.0


def test_consist_adds_mass_but_not_adhesive_weight():
    cfg = load_config("haulage")
    assert cfg.consist.cars == 5 and cfg.consist.car_mass == 1610.0
    loco = Locomotive.from_config(cfg)
    assert loco.mass_kg == pytest.approx(1500.0 + 5 * 1610.0)
    loco.reset(0.0, 1.0)
    s = loco.step(0.0)
    w_loco = 1500.0 * GRAVITY_MPS2
    assert s.load1_n + s.load2_n == pytest.approx(w_loco, rel=1e-6)  # level section
    empty = ConsistParams(cars=3, car_load="empty")
    assert empty.total_mass_kg == 3 * 610.0
    with pytest.raises(ConfigError, match="consist.car_load"):
        load_config("paper", ["consist.car_load='full'"])


def test_a_heavier_train_accelerates_more_slowly_under_the_same_torque():
    base = load_config("straight")
    heavy = load_config("straight", ["consist.cars=4"])
    _, a = _run(150.0, 10.0, cfg=base)
    _, b = _run(150.0, 10.0, cfg=heavy)
    assert b["max_speed_mps"] < 0.5 * a["max_speed_mps"]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e308, -1e308])
def test_the_physics_api_refuses_non_finite_or_absurd_commands(bad):
    loco = _loco()
    loco.reset(0.0, 1.0)
    before = loco.state.copy()
    with pytest.raises(ValueError, match="torque_nm"):
        loco.step(bad)
    with pytest.raises(ValueError, match="brake_nm"):
        loco.step(0.0, bad)
    with pytest.raises(ValueError, match=r"torque_nm\[3\]"):
        loco.run(np.array([0.0, 1.0, 2.0, bad]))
    with pytest.raises(ValueError, match="brake_nm"):
        loco.run(np.zeros(4), bad)
    assert loco.state.tobytes() == before.tobytes()


def test_paper_ideal_keeps_the_reversible_torque_source():
    ideal = load_config("paper-ideal")
    assert ideal.vehicle.model == "ideal"
    _, s = _run(-388.0, 20.0, v0=2.83, cfg=load_config("straight", ["vehicle.model='ideal'"]))
    assert s["reversed"] == 1.0 and s["min_speed_mps"] < -1.0


@pytest.mark.parametrize("model", ["realistic", "ideal"])
@pytest.mark.parametrize("torque,mu0,v0,brake", [(388.0, 0.2, 0.0, 0.0), (-388.0, 0.4, 2.83, 0.0),
                                                 (0.0, 0.3, 2.5, 400.0), (150.0, 0.4, 1.0, 0.0)])
def test_chain_coupled_axles_turn_together_and_conserve_energy(model, torque, mu0, v0, brake):
    states, s = _run(torque, 8.0, v0=v0, mu0=mu0, brake=brake, chain_coupled=True, model=model)
    assert s["ok"] == 1.0
    assert np.array_equal(states[:, dyn.S_W1], states[:, dyn.S_W2])
    last = states[-1]
    ke = 0.5 * VEH.mass_kg * (last[dyn.S_V] ** 2 - v0 ** 2) + VEH.wheelset_inertia_kgm2 * (
        last[dyn.S_W1] ** 2 - (v0 / R) ** 2)
    drawn = last[dyn.S_E_TRAC] - last[dyn.S_E_REGEN]
    into = ke + last[dyn.S_E_POT] + last[dyn.S_E_CREEP] + last[dyn.S_E_RES] + last[dyn.S_E_BRAKE]
    assert abs(drawn - into) < 1e-8 * (abs(drawn) + abs(into) + 1.0)
    if brake:
        assert states[:, dyn.S_V].min() > -1e-4 and math.isfinite(s["stop_time_s"])


def test_chain_coupling_keeps_the_leading_axle_from_spinning_alone():
    # accelerating unloads the leading axle; coupled, it cannot run ahead of the trailing one
    free, _ = _run(300.0, 3.0, mu0=0.2)
    chain, _ = _run(300.0, 3.0, mu0=0.2, chain_coupled=True)
    assert np.abs(free[:, dyn.S_W1] - free[:, dyn.S_W2]).max() > 0.1
    # the heavier axle's grip is shared: faster while the free axle spins (before both reach
    # the cut-off, where both hold the maximum speed)
    assert chain[150, dyn.S_V] > free[150, dyn.S_V] + 0.1


def _shaft_power_ratios(loco, torque, steps):
    """(largest per-step, largest per-substep shaft power over the rating 2 P) of a run, and
    whether a step began with a rim above the cut-off and still got motor torque."""
    rated = 2.0 * loco.vehicle.motor_power_w
    r = loco.vehicle.wheel_radius_m
    vmax = loco.vehicle.max_speed_mps
    per_step = per_sub = 0.0
    torque_past_cut_off = False
    for _ in range(steps):
        prev = loco.state.copy()
        loco.step(torque)
        s = loco.state
        per_step = max(per_step, (s[dyn.S_E_TRAC] - prev[dyn.S_E_TRAC]) / loco.control_dt_s
                       / rated)
        rim = max(prev[dyn.S_W1], prev[dyn.S_W2]) * r
        torque_past_cut_off |= rim >= vmax and s[dyn.S_MOTOR_TORQUE] != 0.0
        tmp = prev.copy()
        for _ in range(loco.n_sub):  # the control step again, substep by substep
            dyn.substep(tmp, loco.p, loco.adh, loco.track_array, s[dyn.S_MOTOR_TORQUE],
                        s[dyn.S_BRAKE_APPLIED], loco.dt)
            per_sub = max(per_sub, tmp[dyn.S_POWER] / rated)
    return per_step, per_sub, torque_past_cut_off


@pytest.mark.parametrize("mu0,cars,grade", [(0.4, 0, 0.0), (0.2, 0, 0.0), (0.4, 5, 0.0),
                                            (0.2, 0, -20.0), (0.4, 0, -20.0)])
def test_shaft_power_never_exceeds_the_rating_and_the_cut_off_sees_the_rims(mu0, cars, grade):
    from minerail.physics.track import Section, Track

    track = Track(sections=(Section(length_m=500.0, grade_permille=grade,
                                    speed_limit_mps=20.0),))
    loco = Locomotive(vehicle=VEH, track=track, mu0=mu0, integrator=CFG.integrator,
                      consist=ConsistParams(cars=cars))
    loco.reset(0.0, 0.0)
    per_step, per_sub, past = _shaft_power_ratios(loco, 450.0, 1000)
    assert 0.97 < per_step <= 1.005  # full command reaches the rating, never more than 0.5 %
    assert per_sub <= 1.005
    assert not past  # a rim at the cut-off gets no motor torque


def _train(coupler_height_m, cars=5, grade=-10.0):
    from minerail.physics.track import Section, Track

    track = Track(sections=(Section(length_m=500.0, grade_permille=grade,
                                    speed_limit_mps=20.0),))
    return Locomotive(vehicle=VEH, track=track, mu0=0.4, integrator=CFG.integrator,
                      consist=ConsistParams(cars=cars, coupler_height_m=coupler_height_m))


def test_the_coupler_force_at_coupler_height_transfers_load():
    # braking, the cars push the locomotive at the coupler: load moves onto the leading axle
    hi, lo = _train(0.32), _train(0.0)
    for loco in (hi, lo):
        loco.reset(0.0, 2.0)
    b_hi, _ = hi.run(np.full(100, 0.0), 600.0)
    b_lo, _ = lo.run(np.full(100, 0.0), 600.0)
    k = 80  # braking, not yet stopped
    assert b_hi[k, dyn.S_ACC] < -0.1 and b_hi[k, dyn.S_V] > 0.1
    q1, q2 = b_hi[k, dyn.S_Q1], b_hi[k, dyn.S_Q2]
    assert q2 < b_lo[k, dyn.S_Q2] - 500.0 and q1 + q2 == pytest.approx(
        b_lo[k, dyn.S_Q1] + b_lo[k, dyn.S_Q2])
    # the loads are the documented ones: inertia of the locomotive and the cars' coupler force
    p, sec = hi.p[0], 0
    v, acc = 1.0, -0.3
    m_c = p["car_mass"]
    w_c = m_c * p["g"]
    sin = hi.track_array[sec]["sin"]
    f_c = -(m_c * acc + w_c * sin + w_c * (p["car_davis_a"] + p["car_davis_b"] * v))
    dq = (p["adh_mass"] * acc * p["cg_height"] - f_c * p["coupler_height"]) / p["wheelbase"]
    q_total = p["adh_mass"] * p["g"] * hi.track_array[sec]["cos"]
    got = dyn.axle_loads_on(hi.p, hi.track_array, sec, v, acc)
    assert got[0] == pytest.approx(0.5 * q_total - dq, rel=1e-12)
    assert got[1] == pytest.approx(0.5 * q_total + dq, rel=1e-12)
    # pulling, the coupler pulls the locomotive back at its height: the leading axle unloads
    for loco in (hi, lo):
        loco.reset(0.0, 0.5)
    d_hi, _ = hi.run(np.full(50, 300.0))
    d_lo, _ = lo.run(np.full(50, 300.0))
    assert d_hi[-1, dyn.S_Q1] < d_lo[-1, dyn.S_Q1] - 100.0


def test_without_cars_the_coupler_height_changes_nothing():
    a, b = _train(0.32, cars=0), _train(0.8, cars=0)
    for loco in (a, b):
        loco.reset(0.0, 1.0)
    sa, _ = a.run(np.full(300, 300.0), 0.0)
    sb, _ = b.run(np.full(300, 300.0), 0.0)
    assert np.array_equal(sa, sb)


@pytest.mark.parametrize("tau", [120.0, 0.0])
def test_the_hourly_rating_is_a_thermal_budget(tau):
    # ten loaded cars creeping up a 19 per mille grade at full torque: the motor heats as
    # (T / T_h)^2 and, at its limit, derates to the continuous rating; off with tau 0
    veh = dataclasses.replace(VEH, thermal_time_constant_s=tau)
    from minerail.physics.track import Section, Track

    track = Track(sections=(Section(length_m=2000.0, grade_permille=19.0,
                                    speed_limit_mps=20.0),))
    # mu0 0.8: the coupler's pull unloads the leading axle to F/Q = 0.47 at full torque
    loco = Locomotive(vehicle=veh, track=track, mu0=0.8, integrator=CFG.integrator,
                      consist=ConsistParams(cars=10))
    loco.reset(0.0, 0.0)
    states, s = loco.run(np.full(15000, 450.0))
    assert s["ok"] == 1.0
    t_hourly = 3200.0 * R / 2.0
    applied = states[:, dyn.S_MOTOR_TORQUE]
    # slow: below the envelope's corner (P / T_max), where the power limit binds
    assert states[:, dyn.S_V].max() < VEH.motor_power_w / 450.0 * R
    if tau == 0.0:
        assert np.all(applied[1:] == 450.0) and np.all(states[:, dyn.S_HEAT] == 0.0)
        return
    limit = 1.0 - math.exp(-3600.0 / tau)
    heat = states[:, dyn.S_HEAT]
    assert heat.max() <= limit * (1.0 + 1e-9)
    assert np.all(applied[1:3000] == 450.0)  # cold: the full torque for the first 30 s
    t_reach = -tau * math.log(1.0 - limit / (450.0 / t_hourly) ** 2)  # H = (T/T_h)^2 (1-e^-t/tau)
    k = int(t_reach / 0.01)
    assert np.all(applied[k + 200:] <= t_hourly * math.sqrt(limit) * (1.0 + 1e-6))
    assert applied[-1] == pytest.approx(t_hourly * math.sqrt(limit), rel=1e-3)


def test_the_thermal_budget_is_off_for_the_ideal_source_and_long_for_the_default():
    assert P[0]["heat_limit"] == pytest.approx(1.0 - math.exp(-1.0))  # tau = 1 h
    ideal = dataclasses.replace(VEH, model="ideal", thermal_time_constant_s=1.0)
    loco = Locomotive(vehicle=ideal, track=CFG.track, mu0=0.4, integrator=CFG.integrator)
    loco.reset(0.0, 0.0)
    states, _ = loco.run(np.full(500, 300.0))
    assert np.all(states[:, dyn.S_HEAT] == 0.0) and np.all(states[1:, dyn.S_MOTOR_TORQUE] == 300.0)
