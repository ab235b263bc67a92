"""The compiled task step: smoothing, the named reward terms per state, the reward-free start,
episode ends, and the external-backend path agreeing with the built-in one."""

import math

import numpy as np
import pytest

from minerail.config import load_config
from minerail.control import rewards as rw
from minerail.control import states as st
from minerail.control.sim import TaskSim
from minerail.control.smoothing import smooth
from minerail.control.task import (
    END_COLLISION,
    END_DESTINATION,
    END_NAMES,
    END_OVERRUN,
    END_REVERSE,
    END_ROLLBACK,
    END_RUNNING,
    END_SIM_ERROR,
    EP_STEP,
    EPISODE_DTYPE,
    Outcome,
    new_episode,
    task_params,
    task_post,
    task_pre,
)
from minerail.cosim.backend import BuiltinBackend
from minerail.physics.stepper import Locomotive
from minerail.scenarios.obstacles import empty_obstacle

CFG = load_config("paper")  # the objective reading (the default)
TA = task_params(CFG)
MINE = CFG.replace(**{"mdp.reading": "mine"})  # the eq. 7 reading (v0)
TM = task_params(MINE)


@pytest.mark.parametrize("prev, proposed, thr, expected", [
    (0.0, 300.0, 20.0, 20.0), (0.0, -300.0, 20.0, -20.0), (100.0, 110.0, 20.0, 110.0),
    (100.0, 80.0, 20.0, 80.0), (100.0, 79.0, 20.0, 80.0), (-50.0, 50.0, 30.0, -20.0),
])
def test_smooth(prev, proposed, thr, expected):
    assert smooth(prev, proposed, thr) == expected


def test_task_pre_clips_then_smooths():
    ep = new_episode()
    kp = TA.copy()
    assert task_pre(ep, kp, 1e6) == 20.0  # clipped to 300, then smoothed from 0
    kp["smoothing"] = False
    assert task_pre(ep, kp, 1e6) == 300.0 and task_pre(ep, kp, -1e6) == -300.0


def _rc(task):
    """The reward record of a task record."""
    return task["reward"][()]


LIT = load_config("paper-literal")
TL = task_params(LIT)
DT = 0.01


def _terms(state, v_rec, v, limit=2.83, gap=math.inf, end=END_RUNNING, rc=None, x_prev=20.0, x=20.0,
           gap_prev=math.inf):
    out = np.zeros(rw.N_TERMS)
    step = rw.Step(x_prev, x, v_rec, v, gap_prev, gap, limit, DT, end, 0.0, 0.0, 0.0)
    total = rw.reward_terms(st.STATE_NAMES.index(state), step, _rc(TA if rc is None else rc),
                            rw.SPEED_MODE, out)
    return total, dict(zip(rw.TERM_NAMES, out.tolist(), strict=True))


@pytest.mark.parametrize("state", st.STATE_NAMES)
def test_speed_term_sign_per_state(state):
    c = CFG.reward.speed_c
    hold = CFG.reward.hold_accel_mps2 * DT
    mode = rw.SPEED_MODE[st.STATE_NAMES.index(state)]
    _, up = _terms(state, 1.0, 1.01)
    _, down = _terms(state, 1.0, 0.99)
    expected_up = {rw.ACCELERATE: c * 0.01, rw.DECELERATE: -c * 0.01,
                   rw.HOLD: c * (hold - 0.01), rw.NONE: 0.0}[mode]
    expected_down = {rw.ACCELERATE: -c * 0.01, rw.DECELERATE: c * 0.01,
                     rw.HOLD: c * (hold - 0.01), rw.NONE: 0.0}[mode]
    assert up["speed"] == pytest.approx(expected_up)
    assert down["speed"] == pytest.approx(expected_down)
    # the literal reading: hold is -c |dv|
    if mode == rw.HOLD:
        c_lit = LIT.reward.speed_c  # the paper's c, 10
        assert _terms(state, 1.0, 1.01, rc=TL)[1]["speed"] == pytest.approx(-c_lit * 0.01)


@pytest.mark.parametrize("state", [n for n, m in zip(st.STATE_NAMES, rw.SPEED_MODE.tolist(),
                                                      strict=True) if m == rw.DECELERATE])
def test_slowing_down_pays_only_for_a_smaller_speed(state):
    c = CFG.reward.speed_c
    # running backwards faster is a larger speed: the mine reading penalises it ...
    assert _terms(state, -1.0, -1.01)[1]["speed"] == pytest.approx(-c * 0.01)
    # ... slowing a reverse run pays, and passing through zero pays only for the net decrease
    assert _terms(state, -1.0, -0.99)[1]["speed"] == pytest.approx(c * 0.01)
    assert _terms(state, 0.1, -0.05)[1]["speed"] == pytest.approx(c * 0.05)
    # the literal reading pays for any dv < 0, also for speeding up backwards
    assert _terms(state, -1.0, -1.01, rc=TL)[1]["speed"] == pytest.approx(
        LIT.reward.speed_c * 0.01)


def test_speed_modes_follow_the_paper():
    # paper section III: speeding up rewarded below the limit / driving to the end; slowing
    # down rewarded over the limit, near an obstacle, braking for the end
    m = dict(zip(st.STATE_NAMES, rw.SPEED_MODE.tolist(), strict=True))
    for name in ("below_spd_c_no_obstacle", "below_spd_l_to_c", "below_spd_l_no_obstacle",
                 "near_to_the_end_drive", "begin"):
        assert m[name] == rw.ACCELERATE, name
    for name in ("over_spd_c_no_obstacle", "over_spd_l_to_c", "over_spd_l_no_obstacle",
                 "c_within_obstacle", "l_within_obstacle", "near_to_the_end_brake"):
        assert m[name] == rw.DECELERATE, name
    for name in ("max_spd_c_no_obstacle", "max_spd_l_to_c", "max_spd_l_no_obstacle",
                 "obstacle_stop"):
        assert m[name] == rw.HOLD, name


def test_overspeed_gap_and_terminal_terms():
    r = CFG.reward
    total, t = _terms("over_spd_l_no_obstacle", 3.0, 3.0, limit=2.83)
    assert t["overspeed"] == pytest.approx(-r.overspeed_c * 0.17) and t["speed"] == 0.0
    # the limit holds in both directions (mine); the literal reading counts forward speed only
    assert _terms("below_spd_l_no_obstacle", -3.0, -3.0)[1]["overspeed"] == pytest.approx(
        -r.overspeed_c * 0.17)
    assert _terms("below_spd_l_no_obstacle", -3.0, -3.0, rc=TL)[1]["overspeed"] == 0.0
    # gap: per metre closed inside s_safe; backing off or standing earns nothing
    t = _terms("l_within_obstacle", 1.0, 1.0, gap=3.0, gap_prev=3.01)[1]
    assert t["gap"] == pytest.approx(-r.gap_c * 0.01)
    assert _terms("l_within_obstacle", -1.0, -1.0, gap=3.0, gap_prev=2.99)[1]["gap"] == 0.0
    assert _terms("obstacle_stop", 0.0, 0.0, gap=3.0, gap_prev=3.0)[1]["gap"] == 0.0
    assert _terms("l_within_obstacle", 1.0, 1.0, gap=3.0, gap_prev=math.inf)[1]["gap"] == 0.0
    assert _terms("l_within_obstacle", 1.0, 1.0, gap=3.0, rc=TL)[1]["gap"] == (
        pytest.approx(-LIT.reward.gap_c * 2.0))
    assert _terms("to_the_end", 0.0, 0.0, end=END_DESTINATION)[1]["terminal"] == r.arrival
    assert _terms("obstacle_stop", 0.0, 0.0, gap=-0.1,
                  end=END_COLLISION)[1]["terminal"] == -r.collision
    assert _terms("begin", 0.0, -0.1, end=END_ROLLBACK)[1]["terminal"] == -r.rollback
    assert _terms("near_to_the_end_brake", 0.5, 0.5, end=END_OVERRUN)[1]["terminal"] == (
        -r.overrun)
    assert _terms("begin", -0.5, -0.5, end=END_REVERSE)[1]["terminal"] == -r.reverse_end
    total, t = _terms("l_within_obstacle", 1.0, 0.9, limit=0.5, gap=2.0, end=END_COLLISION)
    assert total == pytest.approx(sum(t.values()))


def test_rollback_reverse_and_overrun_are_at_least_as_bad_as_a_collision():
    for cfg in (CFG, load_config("wet"), load_config("mixed")):
        r = cfg.reward
        assert min(r.rollback, r.reverse_end, r.overrun) >= r.collision


def test_progress_time_and_reverse_terms():
    r = CFG.reward
    t = _terms("below_spd_l_no_obstacle", 1.0, 1.0, x_prev=20.0, x=20.01)[1]
    assert t["progress"] == pytest.approx(r.progress_c * 0.01)
    assert t["time"] == pytest.approx(-r.time_c * DT) and t["reverse"] == 0.0
    t = _terms("below_spd_l_no_obstacle", -1.0, -1.0, x_prev=20.0, x=19.99)[1]
    assert t["progress"] == pytest.approx(-r.progress_c * 0.01)
    assert t["reverse"] == pytest.approx(-r.reverse_c * 1.0)
    # past the destination, moving on is moving away
    t = _terms("near_to_the_end_brake", 0.3, 0.3, x_prev=150.2, x=150.21)[1]
    assert t["progress"] == pytest.approx(-r.progress_c * 0.01)
    # the literal preset has none of the three
    t = _terms("below_spd_l_no_obstacle", -1.0, -1.0, x_prev=20.0, x=19.99, rc=TL)[1]
    assert t["progress"] == 0.0 and t["time"] == 0.0 and t["reverse"] == 0.0


def test_coefficients_come_from_config():
    cfg = CFG.replace(**{"reward.speed_c": 3.0, "reward.collision": 7.0})
    ta = task_params(cfg)
    assert _terms("begin", 1.0, 1.5, rc=ta)[1]["speed"] == pytest.approx(1.5)
    assert _terms("begin", 1.0, 1.0, gap=-1, end=END_COLLISION,
                  rc=ta)[1]["terminal"] == -7.0


def _post(x, v, v_rec, ok=True, step=10, obs=None, kp=None):
    ep = new_episode()
    ep[EP_STEP] = step
    terms = np.zeros(rw.N_TERMS)
    o = empty_obstacle() if obs is None else obs
    s, r, end = task_post(Outcome(1.0, x, v, v_rec, ok, 0.01, 50.0, 0), CFG.track.bundle(),
                          TA if kp is None else kp, (o, ep, terms))
    return s, r, end, terms


def test_task_post_end_codes():
    assert _post(20.0, 1.0, 0.99)[2] == END_RUNNING
    assert _post(149.9, 0.0, 0.01)[2] == END_DESTINATION
    assert _post(-0.06, -0.1, -0.09)[2] == END_ROLLBACK
    assert _post(-0.04, -0.1, -0.09)[2] == END_RUNNING
    s, r, end, terms = _post(math.nan, 1.0, 0.9)
    assert end == END_SIM_ERROR and r == 0.0 and not terms.any()
    s, r, end, terms = _post(10.0, 1.0, 0.9, ok=False)
    assert end == END_SIM_ERROR and r == 0.0
    from minerail.scenarios.obstacles import KIND_STANDING, O_ACTIVE, O_KIND, O_POS, O_T_CLEAR
    o = empty_obstacle()
    o[O_KIND], o[O_ACTIVE], o[O_POS], o[O_T_CLEAR] = KIND_STANDING, 1.0, 10.0, 100.0
    assert _post(10.01, 1.0, 1.0, obs=o)[2] == END_COLLISION
    # overrun: more than overrun_m past the destination (150 m); none in the literal reading
    assert _post(150.49, 0.3, 0.3)[2] == END_RUNNING
    assert _post(150.51, 0.3, 0.3)[2] == END_OVERRUN
    assert _post(150.51, 0.3, 0.3, kp=TL)[2] == END_RUNNING


def test_end_codes_keep_their_numbers():
    assert END_NAMES[:6] == ("running", "destination", "rollback", "sim_error", "collision",
                             "truncated")
    assert END_NAMES[END_OVERRUN] == "overrun" and END_NAMES[END_REVERSE] == "reverse"


def test_reverse_end_counts_the_distance_travelled_backwards():
    from minerail.control.task import EP_MAX_REV_SPEED, EP_PREV_X, EP_REV_DIST
    ep = new_episode()
    ep[EP_STEP] = 10
    ep[EP_PREV_X] = 20.0
    terms = np.zeros(rw.N_TERMS)
    track = CFG.track.bundle()
    o = empty_obstacle()
    x, end = 20.0, END_RUNNING
    n = 0
    while end == END_RUNNING:
        x -= 0.02
        _, _, end = task_post(Outcome(1.0, x, -2.0, -2.0, True, DT, -50.0, 0), track, TA,
                              (o, ep, terms))
        n += 1
    assert end == END_REVERSE
    assert ep[EP_REV_DIST] == pytest.approx(CFG.mdp.reverse_end_m, abs=0.021)
    assert ep[EP_MAX_REV_SPEED] == 2.0 and n == 51


def test_reward_free_steps_are_configurable():
    kp = task_params(MINE.replace(**{"mdp.reward_free_steps": 12}))
    assert _post(20.0, 1.0, 0.9, step=11, kp=kp)[1] == 0.0
    assert _post(20.0, 1.0, 0.9, step=12, kp=kp)[1] != 0.0
    assert _post(20.0, 1.0, 0.9, step=4, kp=TM)[1] == 0.0  # paper: 5 steps
    assert _post(20.0, 1.0, 0.9, step=5, kp=TM)[1] != 0.0  # EP_STEP is incremented first
    # the objective pays from the first step: the mine's time runs from the start
    assert _post(20.0, 1.0, 0.9, step=0)[1] != 0.0


class PassThrough:
    """The built-in physics behind the external-backend protocol (not a BuiltinBackend)."""

    def __init__(self, cfg):
        self.inner = BuiltinBackend(Locomotive.from_config(cfg))
        self.control_dt_s = self.inner.control_dt_s

    def reset(self, position_m, speed_mps, mu0):
        self.inner.reset(position_m, speed_mps, mu0)

    def step(self, torque_nm, brake_nm):
        return self.inner.step(torque_nm, brake_nm)

    def close(self):
        pass


def test_external_backend_path_matches_the_fused_step():
    cfg = load_config("mixed")
    a, b = TaskSim(cfg), TaskSim(cfg, backend=PassThrough(cfg))
    assert a.builtin and not b.builtin
    torques = np.random.default_rng(1).uniform(-300, 300, 4000)
    for seed in range(3):
        assert a.reset(np.random.default_rng(seed)) == b.reset(np.random.default_rng(seed))
        for tq in torques:
            ra, rb = a.step(tq), b.step(tq)
            assert ra[0] == rb[0] and ra[2] == rb[2] and ra[3] == rb[3]
            assert ra[1] == pytest.approx(rb[1], rel=1e-9, abs=1e-12)
            if ra[2]:
                break
        for name in EPISODE_DTYPE.names:
            np.testing.assert_allclose(a.ep[name], b.ep[name], rtol=1e-9, atol=1e-12)


# --- the objective reading -----------------------------------------------------------------

def _obj(x, v, limit=2.83, end=END_RUNNING, phi_prev=-5.0, phi=-4.0, closing=0.0, rev=0.0,
         remaining=50.0, task=None):
    out = np.zeros(rw.N_TERMS)
    step = rw.Step(x, x, v, v, math.inf, math.inf, limit, DT, end, remaining, closing, rev)
    total = rw.objective_terms(step, rw.Phi(phi_prev, phi), _rc(TA if task is None else task),
                               out)
    return total, dict(zip(rw.TERM_NAMES, out.tolist(), strict=True))


def test_objective_terms():
    r = CFG.reward
    total, t = _obj(20.0, 1.0)
    assert t["time"] == pytest.approx(-r.time_cost_per_s * DT) and t["overspeed"] == 0.0
    assert t["shaping"] == pytest.approx(1.0) and total == pytest.approx(sum(t.values()))
    assert {k for k, v in t.items() if v != 0.0} == {"time", "shaping"}
    # overspeed: continuous in the excess, either direction, per second
    for v in (2.93, -2.93):  # past the ramp: the price of the excess plus the price per second
        assert _obj(20.0, v)[1]["overspeed"] == pytest.approx(
            -(r.overspeed_cost * 0.1 + r.overspeed_cost_per_s) * DT)
    assert _obj(20.0, 2.83)[1]["overspeed"] == 0.0
    a, b = (_obj(20.0, 2.83 + e)[1]["overspeed"] for e in (1e-3, 2e-3))  # on the ramp: linear
    assert b == pytest.approx(2 * a) and a < 0.0
    assert (r.overspeed_cost_per_s, r.overspeed_ramp_mps) == (10.0, 0.05)  # MineLoco-v2
    # the price per second over a limit: rises linearly over the ramp, then flat (besides the
    # price of the excess), so that riding a hair over a limit is not free
    ramp = task_params(load_config("paper", overrides=["reward.overspeed_cost_per_s=20",
                                                       "reward.overspeed_ramp_mps=0.01"]))
    per_s = [-_obj(20.0, 2.83 + e, task=ramp)[1]["overspeed"] / DT for e in
             (0.0, 0.0025, 0.005, 0.01, 0.1)]
    assert per_s == pytest.approx([0.0, 5.0 + 20 * 0.0025, 10.0 + 20 * 0.005, 20.0 + 20 * 0.01,
                                   20.0 + 20 * 0.1])
    # arrival: the bonus less the stopping error; the shaping ends at Phi(terminal) = 0
    t = _obj(149.8, 0.0, end=END_DESTINATION)[1]
    assert t["terminal"] == pytest.approx(r.arrival_bonus - r.stop_error_cost_per_m * 0.2)
    assert t["shaping"] == pytest.approx(5.0)
    # failures: the base cost, the severity, and the run time they leave unused
    m = CFG.vehicle.mass_kg
    t = _obj(60.0, 1.37, end=END_COLLISION, closing=1.37)[1]
    energy_kj = 0.5 * m * 1.37**2 / 1000.0
    assert t["terminal"] == pytest.approx(-(r.failure_cost + r.impact_cost_per_kj * energy_kj
                                            + r.time_cost_per_s * 50.0))
    slow = _obj(60.0, 0.3, end=END_COLLISION, closing=0.3)[1]["terminal"]
    assert slow > t["terminal"]  # a harder impact costs more
    t = _obj(-0.06, -0.2, end=END_ROLLBACK, rev=0.06)[1]
    assert t["terminal"] == pytest.approx(-(r.failure_cost + r.failure_cost_per_m * 0.06
                                            + r.time_cost_per_s * 50.0))
    assert _obj(19.0, -0.5, end=END_REVERSE, rev=1.2)[1]["terminal"] < t["terminal"]
    t = _obj(150.51, 0.3, end=END_OVERRUN)[1]
    assert t["terminal"] == pytest.approx(-(r.failure_cost + r.impact_cost_per_kj * 0.5 * m
                                            * 0.09 / 1000.0 + r.time_cost_per_s * 50.0))


def test_potential_is_the_distance_and_the_speed_error_to_the_target():
    r = CFG.reward
    track = CFG.track.bundle()
    rc = _rc(TA)
    # at rest at the start: the target is the limit (the curve is far ahead)
    phi0 = rw.potential(0.0, 0.0, math.inf, track, 0, rc)
    assert phi0 == pytest.approx(-(r.shaping_speed_c * 2.83 + r.shaping_distance_c * 150.0))
    # on the target speed at the braking curve to the arrival zone's near edge: only the
    # distance is left; inside the zone the target is rest
    tol = CFG.mdp.dest_tolerance_m
    vt = math.sqrt(2 * CFG.mdp.plan_decel_mps2 * (2.0 - tol))
    assert rw.potential(148.0, vt, math.inf, track, 2, rc) == pytest.approx(
        -r.shaping_distance_c * 2.0)
    assert rw.target_speed(150.0 - 0.9 * tol, math.inf, track, 2, rc, CFG.mdp.s_safe_m) == 0.0
    assert rw.potential(150.0 - 0.9 * tol, 0.0, math.inf, track, 2, rc) == pytest.approx(
        -r.shaping_distance_c * 0.9 * tol)
    # an obstacle closer than s_safe asks for a stop
    assert rw.target_speed(20.0, 4.0, track, 0, rc, CFG.mdp.s_safe_m) == 0.0
    assert rw.potential(20.0, 0.0, 4.0, track, 0, rc) == pytest.approx(
        -r.shaping_distance_c * 130.0)
    assert rw.potential(150.0, 0.0, math.inf, track, 2, rc) == 0.0


def test_the_failure_cost_must_exceed_what_a_failure_can_collect():
    from minerail.errors import ConfigError

    with pytest.raises(ConfigError, match="reward.failure_cost = 300 must exceed"):
        CFG.replace(**{"reward.failure_cost": 300.0})
    MINE.replace(**{"reward.failure_cost": 300.0})  # the eq. 7 readings do not read it
