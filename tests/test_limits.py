"""The vehicle's limits (physics/limits.py) and the route's limits and planning curves
(control/limits.py): each against its definition."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest

from minerail.config import load_config
from minerail.control import limits as lm
from minerail.physics import limits as pl
from minerail.physics.dynamics import axle_loads, track_forces
from minerail.physics.params import GRAVITY_MPS2

CFG = load_config("paper")  # 0-50 m 2.83 m/s, 50-100 m 1.42 m/s (curve), 100-150 m 2.83 m/s
P = CFG.vehicle.bundle()
TRACK = CFG.track.bundle()


def test_effective_mass_is_the_vehicles_and_the_trains():
    assert pl.effective_mass(P) == pytest.approx(CFG.vehicle.effective_mass_kg, rel=1e-15)
    cfg = load_config("haulage")
    p = cfg.vehicle.bundle(cfg.consist)
    assert pl.effective_mass(p) == pytest.approx(
        cfg.vehicle.effective_mass_kg + cfg.consist.total_mass_kg, rel=1e-15)
    # the normal load is the locomotive's own weight, cars or not
    assert pl.normal_load(p, 1.0) == cfg.vehicle.mass_kg * GRAVITY_MPS2


def test_the_lighter_axle_bounds_the_adhesion_force():
    adh = CFG.adhesion.bundle(0.3)
    q = pl.normal_load(P, 1.0)
    for a in (-1.5, 0.0, 1.5):
        q1, q2 = axle_loads(P, q, a)
        assert pl.lighter_axle_load(P, q, a) == min(q1, q2)
    # accelerating unloads the leading axle: less force than at rest, and twice one axle's
    f0 = pl.axle_adhesion_force(P, adh, q, 0.0, 1.0, False)
    f1 = pl.axle_adhesion_force(P, adh, q, 1.5, 1.0, False)
    assert f1 < f0
    assert pl.adhesion_force(P, adh, q, 1.5, 1.0, False) == 2.0 * f1


@pytest.mark.parametrize("mu0", [0.1, 0.2])
@pytest.mark.parametrize("braking", [False, True])
def test_secant_solves_the_load_transfer_fixed_point(mu0, braking):
    adh = CFG.adhesion.bundle(mu0)
    v = 1.5
    q, grade, _, res = track_forces(P, TRACK, 0, v)
    x = pl.adhesion_limit_secant(P, adh, q, v, res, grade, 10.0, braking)
    assert x < 10.0  # adhesion-bound at a 10 m/s^2 torque bound
    if braking:
        rhs = (pl.adhesion_force(P, adh, q, -x, v, True) + res + grade) / P[0]["mass"]
    else:
        rhs = (pl.adhesion_force(P, adh, q, x, v, False) - res - grade) / P[0]["mass"]
    assert x == pytest.approx(rhs, abs=1e-9)
    # below the adhesion the torque's bound comes back unchanged
    assert pl.adhesion_limit_secant(P, adh, q, v, res, grade, 0.05, braking) == 0.05


def test_fixed_point_braking_force_is_consistent_with_its_deceleration():
    adh = CFG.adhesion.bundle(0.25)
    q = pl.normal_load(P, 1.0)
    fc = pl.adhesion_decel_fixed_point(P, adh, q, 2.0, 0.8)
    d = 2.0 * fc / P[0]["mass"]
    assert fc == pytest.approx(0.8 * pl.axle_adhesion_force(P, adh, q, -d, 2.0, True), rel=1e-6)


def test_lowest_force_over_speeds_is_a_lower_bound():
    adh = CFG.adhesion.bundle(0.3)
    q = pl.normal_load(P, 1.0)
    low = pl.lowest_axle_adhesion_force(P, adh, q, 1.0, 3.0, False)
    speeds = np.linspace(0.01, 3.0, 17)
    forces = [pl.axle_adhesion_force(P, adh, q, 1.0, v, False) for v in speeds]
    assert low == pytest.approx(min(forces), rel=1e-12)


def test_braking_curves_are_each_others_inverse():
    d = 0.8
    for v_target, dist in ((0.0, 5.0), (1.42, 3.0), (1.0, 0.0)):
        v = lm.braking_curve_speed(v_target, d, dist)
        assert lm.braking_distance(v, v_target, d) == pytest.approx(dist, abs=1e-12)
        assert lm.speed_after_braking(v, d, dist) == pytest.approx(v_target, abs=1e-6)
    assert lm.stopping_curve_speed(d, 2.5) == lm.braking_curve_speed(0.0, d, 2.5)
    assert lm.braking_curve_speed(1.0, d, -4.0) == 1.0  # behind the point: the target
    assert lm.braking_distance(-2.0, 0.0, d) == pytest.approx(2.5)  # from |v|
    assert lm.braking_distance(1.0, 1.42, d) == 0.0
    assert lm.speed_after_braking(1.0, d, 10.0) == 0.0


def test_limits_ahead_and_at_the_nodes():
    assert lm.next_limit_section(TRACK, 0, 2.83, True) == 1
    assert lm.next_limit_section(TRACK, 1, 1.42, True) == -1
    assert lm.next_limit_section(TRACK, 1, 1.42, False) == 2  # differs: higher again
    assert lm.lower_limit_ahead(TRACK, 0) == (50.0, pytest.approx(1.42))
    assert lm.lower_limit_ahead(TRACK, 2) == (math.inf, pytest.approx(2.83))
    got = lm.node_limits(TRACK, np.array([-1.0, 10.0, 50.0, 75.0, 100.0, 160.0]))
    assert got.tolist() == pytest.approx([2.83, 2.83, 1.42, 1.42, 1.42, 2.83])


@nb.njit(cache=True)
def _compiled_index(torque, rounding):
    return lm.grid_index(torque, -300.0, 10.0, rounding)


@nb.njit(cache=True)
def _compiled_action(torque, rounding):
    return lm.grid_action(torque, -300.0, 10.0, 61, rounding)


def test_grid_rounding_modes():
    floor, up, even = lm.GRID_FLOOR, lm.GRID_HALF_UP, lm.GRID_HALF_EVEN
    # the floor counts a torque a hair below a grid point as on it
    assert lm.grid_index(19.99999999999, -300.0, 10.0, floor) == 32
    assert lm.grid_index(19.9, -300.0, 10.0, floor) == 31
    # halves: up, or to the even index
    assert lm.grid_index(-295.0, -300.0, 10.0, up) == 1
    assert lm.grid_index(-295.0, -300.0, 10.0, even) == 0
    assert lm.grid_index(-285.0, -300.0, 10.0, even) == 2
    assert lm.grid_action(1000.0, -300.0, 10.0, 61, floor) == 60
    assert lm.grid_action(-1000.0, -300.0, 10.0, 61, up) == 0
    assert lm.grid_index(1000.0, -300.0, 10.0, even) == 130  # not clamped
    # the compiled callers get the same integers
    for t in np.linspace(-320.0, 320.0, 1281):
        for mode in (floor, up, even):
            assert _compiled_index(t, mode) == lm.grid_index(float(t), -300.0, 10.0, mode)
            assert _compiled_action(t, mode) == lm.grid_action(float(t), -300.0, 10.0, 61, mode)


@nb.njit(cache=True)
def _compiled_continuous(torque, grid_min, grid_max):
    return lm.continuous_action(torque, grid_min, grid_max)


def test_action_grid():
    g = lm.ActionGrid(-300.0, 300.0, 10.0)
    assert g.n == 61 == len(CFG.mdp.action_grid(10.0))
    assert CFG.mdp.grid == lm.ActionGrid(-300.0, 300.0, 1.0) and CFG.mdp.grid.n == 601
    assert lm.ActionGrid(-300.0, 300.0, 25.0).n == 25
    floor, up, even = lm.GRID_FLOOR, lm.GRID_HALF_UP, lm.GRID_HALF_EVEN
    for t in np.linspace(-320.0, 320.0, 641):
        for mode in (floor, up, even):
            assert g.index(t, mode) == lm.grid_index(t, -300.0, 10.0, mode)
            assert g.action(t, mode) == lm.grid_action(t, -300.0, 10.0, 61, mode)
    assert (g.index(-295.0, floor), g.index(-295.0, up), g.index(-295.0, even)) == (0, 1, 0)
    assert (g.action(1000.0, even), g.action(-1000.0, floor)) == (60, 0)
    assert g.torque(60) == 300.0 and g.torque(np.arange(3.0)).tolist() == [-300.0, -290.0, -280.0]
    rec = g.record(True)
    assert rec.shape == () and rec.dtype == lm.ACTION_GRID_DTYPE
    assert rec.item() == (True, -300.0, 10.0, 300.0, 61)
    assert not g.record(False)["discrete"]


def test_continuous_action_never_exceeds_its_torque():
    rng = np.random.default_rng(0)
    for lo, hi in ((-300.0, 300.0), (-250.0, 120.0)):
        torques = np.concatenate([np.linspace(lo + 1e-3, hi, 2001),
                                  rng.uniform(lo + 1e-3, hi, 2000)])
        for t in torques.tolist():
            u = lm.continuous_action(t, lo, hi)
            assert u == np.float32(u) and -1.0 <= u <= 1.0
            assert u == _compiled_continuous(t, lo, hi)
            applied = lo + 0.5 * (u + 1.0) * (hi - lo)  # the env's torque of the action
            assert applied <= t
            assert t - applied < 2e-3  # a hair below, not more
    assert lm.continuous_action(1e6, -300.0, 300.0) == 1.0
    assert lm.continuous_action(-1e6, -300.0, 300.0) == -1.0


def test_permitted_speed_is_the_lowest_braking_curve_ahead():
    track = load_config("paper").track.bundle()  # 2.83 | curve 1.42 from 50 m | 2.83, to 150 m
    d = 0.8
    assert lm.permitted_speed(track, 49.0, 150.0, math.inf, d) == pytest.approx(
        math.sqrt(1.42**2 + 2 * d * 1.0))  # the curve 1 m ahead binds, not 2.83
    assert lm.permitted_speed(track, 10.0, 150.0, math.inf, d) == pytest.approx(2.83)
    assert lm.permitted_speed(track, 0.0, 150.0, math.inf, d) == pytest.approx(2.83)
    assert lm.permitted_speed(track, 70.0, 150.0, math.inf, d) == pytest.approx(1.42)
    assert lm.permitted_speed(track, 149.0, 150.0, math.inf, d) == pytest.approx(
        math.sqrt(2 * d * 1.0))  # the stop at the destination
    assert lm.permitted_speed(track, 20.0, 150.0, 22.0, d) == pytest.approx(
        math.sqrt(2 * d * 2.0))  # an obstacle's stop point nearer still
    assert lm.permitted_speed(track, 150.0, 150.0, math.inf, d) == 0.0
