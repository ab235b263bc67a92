"""The physics core against closed-form answers of the same equations (docs/model.md section 2).

Below adhesion both wheelsets roll (up to a creep of a few per mille), so the body moves as one
mass M + 2 J / r^2 under the tractive force 2 T / r and the Davis resistance
W (a + b |v| + c v^2); on a grade of angle theta the weight adds W sin(theta) and stiction holds
the vehicle while W sin(theta) <= W a (the static resistance).

The closed forms are those of the ideal torque source (``vehicle.model = "ideal"``, preset
paper-ideal): the command is the torque. The envelope of the realistic vehicle is tested in
``test_physics_envelope.py``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from minerail.config import load_config
from minerail.physics import dynamics as dyn
from minerail.physics.params import GRAVITY_MPS2
from minerail.physics.stepper import Locomotive
from minerail.physics.track import Section, Track

CFG = load_config("straight")
VEH = CFG.vehicle
R = VEH.wheel_radius_m
M_EFF = VEH.mass_kg + 2.0 * VEH.wheelset_inertia_kgm2 / R**2
W = VEH.mass_kg * GRAVITY_MPS2


def _loco(mu0=0.4, track=None, **vehicle):
    vehicle.setdefault("model", "ideal")
    veh = dataclasses.replace(VEH, **vehicle)
    return Locomotive(vehicle=veh, track=track or CFG.track, mu0=mu0), veh


def _grade_track(permille: float) -> Track:
    return Track(sections=(Section(length_m=1000.0, grade_permille=permille),), name="grade")


def test_effective_mass_includes_both_wheelsets():
    assert VEH.effective_mass_kg == pytest.approx(M_EFF)
    assert M_EFF == pytest.approx(1500.0 + 2 * 2.0 / 0.193**2)


@pytest.mark.parametrize("torque,mu0", [(50.0, 0.2), (150.0, 0.2), (50.0, 0.4), (150.0, 0.4),
                                        (250.0, 0.4), (-150.0, 0.4)])
def test_acceleration_below_adhesion_is_net_force_over_effective_mass(torque, mu0):
    loco, veh = _loco(mu0)
    loco.reset(0.0, 2.5)
    states, _ = loco.run(np.full(300, torque))
    t, v = states[:, dyn.S_T], states[:, dyn.S_V]
    i, j = 50, 200  # after the slip has settled (a few ms), before a braked vehicle stops
    a_sim = (v[j] - v[i]) / (t[j] - t[i])
    v_mid = 0.5 * (v[i] + v[j])
    a_closed = (2 * torque / R - W * (veh.davis_a + veh.davis_b_spm * v_mid)) / M_EFF
    assert a_sim == pytest.approx(a_closed, rel=1e-3)
    assert not states[:, dyn.S_SPIN].any() and not states[:, dyn.S_SLIDE].any()


@pytest.mark.parametrize("torque,brake", [(-150.0, 0.0), (0.0, 150.0), (-100.0, 100.0)])
def test_constant_deceleration_stops_in_v2_over_2a(torque, brake):
    loco, veh = _loco(0.4, davis_b_spm=0.0)  # constant resistance: constant deceleration
    v0 = 2.5
    loco.reset(0.0, v0)
    _, s = loco.run(np.full(500, torque), brake)
    a = (2 * abs(torque) / R + 2 * brake / R + W * veh.davis_a) / M_EFF
    assert s["stop_position_m"] == pytest.approx(v0**2 / (2 * a), rel=1e-3)
    assert s["stop_time_s"] == pytest.approx(v0 / a, abs=2e-3)


def test_coasting_deceleration_is_resistance_over_effective_mass():
    loco, veh = _loco(0.4, davis_c_s2pm2=0.002)  # all three Davis terms
    loco.reset(0.0, 2.0)
    states, _ = loco.run(np.zeros(100))
    t, v = states[:, dyn.S_T], states[:, dyn.S_V]
    i, j = 20, 100
    a_sim = (v[j] - v[i]) / (t[j] - t[i])
    vm = 0.5 * (v[i] + v[j])
    res = W * (veh.davis_a + veh.davis_b_spm * vm + veh.davis_c_s2pm2 * vm * vm)
    assert a_sim == pytest.approx(-res / M_EFF, rel=1e-3)


def test_curve_resistance_adds_a_over_r_minus_b():
    radius = 50.0
    track = Track(sections=(Section(length_m=1000.0, radius_m=radius),), name="curve")
    loco, veh = _loco(0.4, track=track)
    loco.reset(0.0, 2.0)
    states, _ = loco.run(np.zeros(100))
    t, v = states[:, dyn.S_T], states[:, dyn.S_V]
    a_sim = (v[100] - v[20]) / (t[100] - t[20])
    vm = 0.5 * (v[100] + v[20])
    res = W * (veh.davis_a + veh.davis_b_spm * vm) + W * 1e-3 * 200.0 / (radius - 5.0)
    assert a_sim == pytest.approx(-res / M_EFF, rel=1e-3)


def test_standstill_on_a_grade_below_the_static_resistance_is_held_by_stiction():
    grade = 5.0  # per mille: W sin < W a = 7 per mille
    loco, _ = _loco(0.4, track=_grade_track(grade))
    loco.reset(0.0, 0.0)
    states, _ = loco.run(np.zeros(1000))  # 10 s
    assert np.all(states[:, dyn.S_V] == 0.0)
    assert np.all(states[:, dyn.S_X] == 0.0)


def test_standstill_on_a_steeper_grade_rolls_back_at_the_closed_form_rate():
    grade = 20.0
    loco, veh = _loco(0.4, track=_grade_track(grade))
    loco.reset(0.0, 0.0)
    states, s = loco.run(np.zeros(200))
    t, v = states[:, dyn.S_T], states[:, dyn.S_V]
    sin = math.sin(math.atan(grade * 1e-3))
    a_sim = (v[200] - v[50]) / (t[200] - t[50])
    vm = 0.5 * (v[200] + v[50])
    # rolling backwards: resistance acts forwards (towards +x)
    a_closed = (-W * sin + W * (veh.davis_a + veh.davis_b_spm * abs(vm))) / M_EFF
    assert a_closed < 0
    assert a_sim == pytest.approx(a_closed, rel=2e-3)
    assert states[-1, dyn.S_X] < 0.0


def test_hydraulic_brake_holds_the_vehicle_on_a_grade():
    loco, _ = _loco(0.4, track=_grade_track(20.0))
    loco.reset(0.0, 0.0)
    states, _ = loco.run(np.zeros(1000), 300.0)  # 10 s, 300 N m per axle
    # the locked wheels hold the body through the creep force: micrometres per second
    assert np.abs(states[:, dyn.S_V]).max() < 1e-4
    assert abs(states[-1, dyn.S_X]) < 1e-3
    assert np.all(states[:, dyn.S_W1] == 0.0) and np.all(states[:, dyn.S_W2] == 0.0)


def test_a_weak_hydraulic_brake_cannot_hold_a_steep_grade():
    loco, _ = _loco(0.4, track=_grade_track(40.0))
    loco.reset(0.0, 0.0)
    states, _ = loco.run(np.zeros(500), 5.0)  # 2 x 5 N m / r = 52 N < 588 - 103 N
    assert states[-1, dyn.S_V] < -0.1


@pytest.mark.parametrize("grade", [0.0, 20.0, -20.0])
def test_hydraulic_brake_stops_but_never_reverses(grade):
    loco, _ = _loco(0.4, track=_grade_track(grade))
    loco.reset(0.0, 2.0)
    states, s = loco.run(np.zeros(1500), 600.0)
    assert math.isfinite(s["stop_time_s"])
    assert states[:, dyn.S_V].min() > -1e-4  # no motion backwards beyond creep
    assert states[:, dyn.S_W1].min() >= 0.0 and states[:, dyn.S_W2].min() >= 0.0
    assert states[-1, dyn.S_E_BRAKE] > 0.0


def test_a_negative_motor_torque_held_after_the_stop_drives_backwards():
    # the ideal torque source is reversible (paper-ideal), the hydraulic brake is not
    loco, _ = _loco(0.4)
    loco.reset(0.0, 1.0)
    states, s = loco.run(np.full(500, -100.0))
    assert s["reversed"] == 1.0
    assert states[-1, dyn.S_V] < -0.5


def test_standing_vehicle_with_a_small_torque_is_held():
    # 2 T / r below the static resistance W a: no motion
    torque = 0.5 * W * VEH.davis_a * R / 2
    loco, _ = _loco(0.4)
    loco.reset(0.0, 0.0)
    states, _ = loco.run(np.full(300, torque))
    assert np.all(states[:, dyn.S_V] == 0.0)


def test_load_transfer_unloads_the_leading_axle_when_accelerating():
    loco, veh = _loco(0.4)
    loco.reset(0.0, 1.0)
    states, _ = loco.run(np.full(200, 250.0))
    q1, q2, acc = states[-1, dyn.S_Q1], states[-1, dyn.S_Q2], states[-1, dyn.S_ACC]
    dq = veh.mass_kg * acc * veh.cg_height_m / veh.wheelbase_m
    assert q1 + q2 == pytest.approx(W)
    assert q1 == pytest.approx(0.5 * W - dq, rel=1e-5)  # q1 of the last substep's start
