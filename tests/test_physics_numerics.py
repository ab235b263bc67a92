"""Numerics of the core: energy balance, step-size convergence, no NaN anywhere (fuzzed),
NaN detection, and the batched kernel giving the single-vehicle numbers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minerail.config import load_config
from minerail.physics import dynamics as dyn
from minerail.physics.params import IntegratorParams, adhesion_rows, polach_coefficients
from minerail.physics.stepper import Locomotive
from minerail.physics.track import Section, Track

CFG = load_config("paper")
VEH = CFG.vehicle
HILLY = Track(sections=(Section(length_m=30.0, grade_permille=15.0),
                        Section(length_m=40.0, radius_m=30.0, grade_permille=-25.0),
                        Section(length_m=30.0, radius_m=220.48, superelevation_m=0.0038),
                        Section(length_m=100.0, grade_permille=40.0)), name="hilly")


IDEAL = dataclasses.replace(VEH, model="ideal")
MODELS = {"realistic": VEH, "ideal": IDEAL}


def _loco(mu0=0.4, track=None, dt_physics=0.001, model="realistic"):
    return Locomotive(vehicle=MODELS[model], track=track or CFG.track, mu0=mu0,
                      integrator=IntegratorParams(dt_physics_s=dt_physics, dt_control_s=0.01))


def _energy_residual(states: np.ndarray, v0: float) -> tuple[float, float]:
    """(motor work - kinetic - rotational - potential - dissipation, scale) at the end."""
    s = states[-1]
    j = VEH.wheelset_inertia_kgm2
    w0 = v0 / VEH.wheel_radius_m
    ke = 0.5 * VEH.mass_kg * (s[dyn.S_V] ** 2 - v0**2)
    rot = 0.5 * j * (s[dyn.S_W1] ** 2 + s[dyn.S_W2] ** 2 - 2 * w0**2)
    work = s[dyn.S_E_TRAC] - s[dyn.S_E_REGEN]
    lost = s[dyn.S_E_CREEP] + s[dyn.S_E_RES] + s[dyn.S_E_BRAKE]
    residual = work - (ke + rot + s[dyn.S_E_POT] + lost)
    scale = s[dyn.S_E_TRAC] + s[dyn.S_E_REGEN] + lost + abs(ke) + abs(rot) + abs(s[dyn.S_E_POT])
    return residual, scale


SCENARIOS = [  # torque schedule, brake, mu0, v0
    ("traction", lambda n: np.full(n, 200.0), 0.0, 0.4, 0.0),
    ("spin", lambda n: np.full(n, 388.0), 0.0, 0.2, 0.0),
    ("slide and reverse", lambda n: np.full(n, -388.0), 0.0, 0.2, 2.83),
    ("hydraulic brake", lambda n: np.zeros(n), 400.0, 0.3, 2.5),
    ("mixed", lambda n: 300.0 * np.sin(np.arange(n) * 0.01), 0.0, 0.25, 1.0),
]


@pytest.mark.parametrize("model", ["realistic", "ideal"])
@pytest.mark.parametrize("name,schedule,brake,mu0,v0", SCENARIOS, ids=[s[0] for s in SCENARIOS])
def test_energy_balance_closes(name, schedule, brake, mu0, v0, model):
    loco = _loco(mu0, HILLY, model=model)
    loco.reset(0.0, v0)
    states, s = loco.run(schedule(3000), brake)
    residual, scale = _energy_residual(states, v0)
    assert scale > 0
    assert abs(residual) < 1e-2 * scale  # the criterion: within 1 %
    assert abs(residual) < 1e-9 * scale  # and in fact to rounding, by construction
    for f in (dyn.S_E_CREEP, dyn.S_E_RES, dyn.S_E_BRAKE):
        assert states[-1, f] >= -1e-9 * scale, dyn.STATE_FIELDS[f]


@pytest.mark.parametrize("name,schedule,brake,mu0,v0", SCENARIOS + [
    ("lubricated rail spin", lambda n: np.full(n, 150.0), 0.0, 0.05, 0.0),
], ids=[s[0] for s in SCENARIOS] + ["lubricated rail spin"])
@pytest.mark.parametrize("model", ["realistic", "ideal"])
def test_halving_the_physics_step_changes_a_10_s_trajectory_by_under_0_1_percent(
        name, schedule, brake, mu0, v0, model):
    ends = []
    for dt in (0.001, 0.0005):
        loco = _loco(mu0, CFG.track, dt, model)
        loco.reset(0.0, v0)
        states, _ = loco.run(schedule(1000), brake)
        ends.append(states[:, dyn.S_X])
    x1, x2 = ends
    scale = max(np.abs(x2).max(), 1.0)
    assert abs(x1[-1] - x2[-1]) < 1e-3 * max(abs(x2[-1]), 1.0)
    assert np.abs(x1 - x2).max() < 1e-3 * scale


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(torques=st.lists(st.floats(-450.0, 450.0), min_size=1, max_size=6),
       mu0=st.floats(0.05, 0.6), v0=st.floats(-5.0, 5.0), brake=st.floats(0.0, 600.0),
       braking=st.booleans(), start=st.floats(0.0, 190.0),
       model=st.sampled_from(["realistic", "ideal"]))
def test_fuzzed_commands_never_produce_nan(torques, mu0, v0, brake, braking, start, model):
    loco = _loco(mu0, HILLY, model=model)
    loco.reset(start, v0)
    n = 40  # 0.4 s per command: stops, reversals and spin onsets happen within
    schedule = np.repeat(np.asarray(torques), n)
    brakes = np.repeat(np.where(np.arange(len(torques)) % 2 == 1, brake if braking else 0.0,
                                0.0), n)
    states, s = loco.run(schedule, brakes)
    assert s["ok"] == 1.0
    assert np.isfinite(states).all()


@pytest.mark.parametrize("mu0", [0.05, 0.6])
def test_standstill_and_reversal_stay_finite(mu0):
    loco = _loco(mu0, model="ideal")  # the realistic vehicle cannot reverse on its own
    loco.reset(0.0, 0.0)
    cmds = np.concatenate([np.zeros(100), np.full(100, 450.0), np.full(200, -450.0),
                           np.zeros(300), np.full(100, 30.0), np.zeros(100)])
    brakes = np.concatenate([np.zeros(600), np.full(300, 600.0)])
    states, s = loco.run(cmds, brakes)
    assert s["ok"] == 1.0 and s["reversed"] == 1.0
    assert np.isfinite(states).all()


def test_nan_is_detected_not_hidden():
    loco = _loco()
    for torque, brake in ((math.nan, 0.0), (0.0, math.nan)):
        loco.reset(0.0, 1.0)
        assert not dyn.advance(loco.state, loco.p, loco.adh, loco.track_array, torque, brake,
                               loco.n_sub, loco.dt)
        assert math.isnan(loco.state[dyn.S_V])
    loco.reset(0.0, 1.0)
    loco.state[dyn.S_W1] = math.nan
    assert not dyn.advance(loco.state, loco.p, loco.adh, loco.track_array, 0.0, 0.0,
                           loco.n_sub, loco.dt)


@pytest.mark.parametrize("model", ["realistic", "ideal"])
def test_a_torque_beyond_the_motor_is_clipped(model):
    a, b = _loco(model=model), _loco(model=model)
    a.reset(0.0, 1.0)
    b.reset(0.0, 1.0)
    sa = a.step(10 * VEH.motor_torque_max_nm)
    sb = b.step(VEH.motor_torque_max_nm)
    assert sa.position_m == sb.position_m and sa.speed_mps == sb.speed_mps


def test_time_advances_by_whole_control_steps():
    loco = _loco()
    loco.reset(0.0, 0.0)
    states, _ = loco.run(np.full(6000, 100.0))
    assert states[-1, dyn.S_T] == pytest.approx(60.0, abs=1e-9)


@pytest.mark.parametrize("model", ["realistic", "ideal"])
def test_batched_kernel_gives_the_single_vehicle_numbers_byte_for_byte(model):
    rng = np.random.default_rng(7)
    n = 150
    track = HILLY.bundle()
    p = MODELS[model].bundle()
    states = np.zeros((n, dyn.N_STATE))
    adh = adhesion_rows(n)
    for j in range(n):
        dyn.init_state(states[j], rng.uniform(0, 150), rng.uniform(-3, 3), VEH.wheel_radius_m,
                       track)
        adh[j] = polach_coefficients(rng.uniform(0.05, 0.6))[0]
    single = states.copy()
    ok = np.zeros(n, np.bool_)
    for step in range(200):
        if step % 40 == 0:
            torques = rng.uniform(-450, 450, n)
            brakes = np.where(rng.random(n) < 0.2, rng.uniform(0, 600, n), 0.0)
        dyn.advance_batch((states, adh, ok), p, track, (torques, brakes), 10, 0.001)
        for j in range(n):
            dyn.advance(single[j], p, adh[j:j + 1], track, torques[j], brakes[j], 10, 0.001)
        assert ok.all()
        assert states.tobytes() == single.tobytes(), f"control step {step}"
    assert single[:, dyn.S_SPIN_TIME].max() > 0.0  # the careful pass was exercised
    assert single[:, dyn.S_E_BRAKE].max() > 0.0  # and the hydraulic brake


@pytest.mark.parametrize("model", ["realistic", "ideal"])
def test_batched_rows_step_only_the_given_rows_exactly(model):
    rng = np.random.default_rng(3)
    n = 70  # more than one block of lanes
    track = HILLY.bundle()
    p = MODELS[model].bundle()
    states = np.zeros((n, dyn.N_STATE))
    adh = adhesion_rows(n)
    for j in range(n):
        dyn.init_state(states[j], rng.uniform(0, 150), rng.uniform(0.5, 3), VEH.wheel_radius_m,
                       track)
        adh[j] = polach_coefficients(rng.uniform(0.1, 0.5))[0]
    single = states.copy()
    ok = np.ones(n, np.bool_)
    scratch = dyn.lane_scratch()
    for step in range(300):
        rows = np.sort(rng.choice(n, size=rng.integers(1, n + 1), replace=False))
        buf = np.full(n, -1, np.int64)
        buf[:rows.size] = rows
        torques = np.clip(rng.normal(60.0, 120.0, n), -300, 300)
        brakes = np.zeros(n)
        dyn.advance_rows((states, adh, ok), p, track, (torques, brakes, buf[:rows.size]), 10,
                         0.001, scratch)
        for j in rows:
            dyn.advance(single[j], p, adh[j:j + 1], track, torques[j], brakes[j], 10, 0.001)
        assert states.tobytes() == single.tobytes(), f"control step {step}"


def test_batched_rows_refuse_bad_arguments():
    track = HILLY.bundle()
    p = VEH.bundle()
    n = 4
    states = np.zeros((n, dyn.N_STATE))
    adh = np.repeat(polach_coefficients(0.3), n)
    for j in range(n):
        dyn.init_state(states[j], 10.0, 1.0, VEH.wheel_radius_m, track)
    before = states.copy()
    tq, br, ok = np.zeros(n), np.zeros(n), np.ones(n, np.bool_)
    scratch = dyn.lane_scratch()
    cases = [(np.array([0, 0]), scratch, "twice"),
             (np.array([0, 4]), scratch, "outside"),
             (np.array([0, 1]), np.zeros(10), "scratch")]
    for rows, scr, fragment in cases:
        with pytest.raises(ValueError, match=fragment):
            dyn.advance_rows((states, adh, ok), p, track, (tq, br, rows), 10, 0.001, scr)
        assert states.tobytes() == before.tobytes()
    with pytest.raises(ValueError, match="one entry per state row"):
        dyn.advance_batch((states, adh[:2], ok), p, track, (tq, br), 10, 0.001)
