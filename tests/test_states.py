"""The 16-state classifier (paper Table 3, docs/mdp.md): every state from a hand-made
situation, the priority order, configurable thresholds, and a few states reached through the
environment."""

import math

import numpy as np
import pytest

from minerail.config import load_config
from minerail.control import states as st
from minerail.control.task import task_params

INF = math.inf
CFG = load_config("paper")  # 0-50 m straight 2.83 m/s, 50-100 m curve 1.42 m/s, 100-150 m straight
TRACK = CFG.track.bundle()
CLS = task_params(CFG)["classifier"]


def classify(x, v, gap=INF, cls=CLS, cfg=CFG):
    return st.STATE_NAMES[st.classify(x, v, gap, cfg.track.bundle(), cfg.track.section_at(x),
                                      cls)]


# (position m, speed m/s, gap m, expected state, why)
SITUATIONS = [
    (0.2, 0.1, INF, "begin", "inside the 0.5 m begin zone, nothing else applies"),
    (149.8, 0.01, INF, "to_the_end", "0.2 m from the destination, stopped"),
    (20.0, 0.0, 6.0, "obstacle_stop", "stopped 6 m behind an obstacle (< 5 + 2 m)"),
    (70.0, 1.0, 6.0, "c_within_obstacle", "on the curve, 6 m < 5 + 0.625 + 2 m"),
    (70.0, 1.35, INF, "max_spd_c_no_obstacle", "curve, 1.27 <= v <= 1.42"),
    (70.0, 1.6, INF, "over_spd_c_no_obstacle", "curve, v > 1.42"),
    (70.0, 0.8, INF, "below_spd_c_no_obstacle", "curve, v < 1.27"),
    (20.0, 1.0, 6.0, "l_within_obstacle", "straight, 6 m < 5 + 0.625 + 2 m"),
    (148.0, 2.0, INF, "near_to_the_end_brake", "2 m to go, above sqrt(1.6 * 1.5) = 1.55 m/s"),
    (149.4, 0.2, INF, "near_to_the_end_drive", "0.6 m to go, creeping (0.2 < 0.3 m/s)"),
    (49.5, 1.35, INF, "max_spd_l_to_c", "0.5 m before the curve, at the curve's max"),
    (47.0, 2.5, INF, "over_spd_l_to_c", "3 m before the curve <= 2.65 + 1 m braking to 1.42"),
    (49.5, 1.0, INF, "below_spd_l_to_c", "0.5 m before the curve, below its limit"),
    (20.0, 2.8, INF, "max_spd_l_no_obstacle", "straight, 2.68 <= v <= 2.83, curve far"),
    (20.0, 3.0, INF, "over_spd_l_no_obstacle", "straight, v > 2.83"),
    (20.0, 1.0, INF, "below_spd_l_no_obstacle", "straight, v < 2.68"),
]


def test_situations_cover_all_16_states():
    assert sorted(s[3] for s in SITUATIONS) == sorted(st.STATE_NAMES)
    assert len(st.STATE_NAMES) == st.N_STATES == 16


@pytest.mark.parametrize("x, v, gap, expected, why", SITUATIONS, ids=[s[3] for s in SITUATIONS])
def test_each_state_from_a_hand_made_situation(x, v, gap, expected, why):
    assert classify(x, v, gap) == expected, why


def test_second_straight_has_no_lower_limit_ahead():
    # 110 m: straight with nothing slower ahead, so never *_l_to_c
    assert classify(110.0, 2.75) == "max_spd_l_no_obstacle"
    assert classify(110.0, 1.0) == "below_spd_l_no_obstacle"


@pytest.mark.parametrize(
    "x, v, gap, expected, why",
    [
        (149.8, 0.0, 3.0, "to_the_end", "arrival beats a near obstacle"),
        (0.2, 0.0, 6.0, "obstacle_stop", "an obstacle beats the begin zone"),
        (148.0, 2.0, 6.0, "l_within_obstacle", "an obstacle beats the destination ahead"),
        (0.2, 0.3, INF, "begin", "begin beats the speed classes"),
        (49.5, 1.0, 6.0, "l_within_obstacle", "an obstacle beats the curve ahead"),
        (70.0, 0.0, 3.0, "obstacle_stop", "stopped at an obstacle on a curve"),
        (150.4, 0.2, INF, "near_to_the_end_brake", "just past, within tolerance: stop here"),
        (151.0, 0.0, INF, "near_to_the_end_brake", "beyond the tolerance past the destination"),
        (20.0, 1.0, 20.0, "below_spd_l_no_obstacle", "an obstacle far ahead is not near"),
        (148.0, 0.0, INF, "begin", "at rest short of the arrival zone: a start (mine)"),
        (60.0, 0.02, INF, "begin", "at rest on the curve, track clear: a start (mine)"),
        (60.0, 0.0, 6.0, "obstacle_stop", "at rest behind an obstacle stays obstacle_stop"),
        (149.6, 0.0, INF, "to_the_end", "at rest inside the arrival zone is the arrival"),
        (148.0, 0.06, INF, "near_to_the_end_drive", "moving (> 0.05 m/s) below the curve"),
    ],
)
def test_priority_order(x, v, gap, expected, why):
    assert classify(x, v, gap) == expected, why


def test_near_obstacle_grows_with_speed():
    # near = gap < s_safe + v^2 / (2 * 0.8) + margin 2
    assert classify(20.0, 2.0, 9.4) == "l_within_obstacle"  # 5 + 2.5 + 2 = 9.5
    assert classify(20.0, 2.0, 9.6) == "below_spd_l_no_obstacle"
    assert classify(20.0, 0.5, 7.1) == "l_within_obstacle"  # 5 + 0.156 + 2 = 7.156
    assert classify(20.0, 0.5, 7.2) == "below_spd_l_no_obstacle"


def test_thresholds_are_configurable():
    cfg = CFG.replace(**{"mdp.max_band_mps": 0.5, "mdp.s_safe_m": 10.0,
                         "mdp.begin_zone_m": 5.0, "mdp.plan_decel_mps2": 0.2})
    cls = task_params(cfg)["classifier"]
    assert classify(20.0, 2.5, cls=cls, cfg=cfg) == "max_spd_l_no_obstacle"  # band 0.5
    assert classify(20.0, 2.5) == "below_spd_l_no_obstacle"
    assert classify(20.0, 1.0, 12.0, cls=cls, cfg=cfg) == "l_within_obstacle"  # s_safe 10
    assert classify(3.0, 0.5, cls=cls, cfg=cfg) == "begin"  # begin zone 5 m
    # braking curve from 2 to 1.42 m/s: 4.96 m at 0.2 m/s^2 (2.48 m at 0.8) + 1 m margin
    assert classify(45.0, 2.0, cls=cls, cfg=cfg) == "over_spd_l_to_c"
    assert classify(45.0, 2.0) == "below_spd_l_no_obstacle"


def test_classify_handles_reverse_and_nonfinite_gap():
    assert classify(20.0, -1.0) == "below_spd_l_no_obstacle"
    assert classify(20.0, 0.0, -0.5) == "obstacle_stop"  # touching: still near


LIT = task_params(load_config("paper-literal"))["classifier"]


def test_running_backwards_closes_on_nothing_ahead():
    # 48 m behind an obstacle at -12 m/s: the literal reading's braking distance from |v|
    # (90 m) made it "near"; running backwards closes on no obstacle ahead
    assert classify(20.0, -12.0, 48.0) == "below_spd_l_no_obstacle"
    assert classify(20.0, -12.0, 48.0, cls=LIT) == "l_within_obstacle"
    # still near when really close, whatever the direction, and stopping there is a stop
    assert classify(20.0, -1.0, 6.0) == "l_within_obstacle"
    assert classify(20.0, 0.0, 6.0) == "obstacle_stop"
    # forward, the braking distance counts: 2 m/s needs 2.5 m at 0.8 m/s^2
    assert classify(20.0, 2.0, 9.4) == "l_within_obstacle"
    # near the destination, running away from it is a reason to speed up (forward)
    assert classify(148.0, -2.0) == "near_to_the_end_drive"
    assert classify(147.0, -2.0, cls=LIT) == "near_to_the_end_drive"


def test_the_end_zone_is_fixed_and_braking_follows_a_curve():
    # the zone: 2.83^2 / 1.6 + 0.5 = 5.5 m before the destination, whatever the speed
    assert classify(144.4, 0.2) == "below_spd_l_no_obstacle"
    assert classify(144.6, 0.2) == "near_to_the_end_drive"
    assert classify(144.6, 0.2, cls=LIT) == "below_spd_l_no_obstacle"  # literal: from v
    # inside, the braking curve to the arrival zone's edge: at 2 m to go sqrt(1.6 * 1.5)
    assert classify(148.0, 1.5) == "near_to_the_end_drive"
    assert classify(148.0, 1.6) == "near_to_the_end_brake"
    assert classify(149.1, 0.2) == "near_to_the_end_drive"  # below the creep speed
    assert classify(149.6, 0.1) == "near_to_the_end_brake"  # inside the arrival zone
    # the literal reading: a zone from the braking distance at the current speed
    assert classify(148.0, 2.0, cls=LIT) == "near_to_the_end_brake"
    assert classify(149.6, 0.2, cls=LIT) == "near_to_the_end_drive"


def test_at_rest_short_of_the_destination_is_a_start():
    # mine reading: stopped short in the end zone or anywhere on a clear track is "begin", the
    # row trained from rest in every episode (a stopped-short table otherwise held the braking
    # torque its near_to_the_end_drive row had learned from arrivals)
    for x in (20.0, 60.0, 120.0, 146.0, 149.4):
        assert classify(x, 0.0) == "begin", x
        assert classify(x, -0.04) == "begin", x
    assert classify(149.4, 0.0, 3.0) == "obstacle_stop"
    assert classify(151.0, 0.0) == "near_to_the_end_brake"  # past the zone: not a start
    # the literal reading is unchanged
    assert classify(148.0, 0.0, cls=LIT) == "below_spd_l_no_obstacle"
    assert classify(20.0, 0.0, cls=LIT) == "below_spd_l_no_obstacle"


def test_creeping_into_the_arrival_zone_brakes():
    # within half the tolerance (0.25 m) before the destination: brake to stop in the zone
    assert classify(149.8, 0.2) == "near_to_the_end_brake"
    assert classify(149.8, 0.2, cls=LIT) == "near_to_the_end_drive"
    assert classify(149.4, 0.2) == "near_to_the_end_drive"
    assert classify(150.4, 0.2, cls=LIT) == "near_to_the_end_drive"  # literal: creep on


def test_lower_limit_ahead():
    assert st.lower_limit_ahead(TRACK, 0) == (50.0, pytest.approx(1.42))
    start, lim = st.lower_limit_ahead(TRACK, 2)
    assert start == INF and lim == pytest.approx(2.83)


def test_braking_distance():
    assert st.braking_distance(2.0, 0.0, 0.8) == pytest.approx(2.5)
    assert st.braking_distance(-2.0, 0.0, 0.8) == pytest.approx(2.5)
    assert st.braking_distance(1.0, 1.42, 0.8) == 0.0


# --- through the environment -------------------------------------------------------------------

def _env(config="paper", **kw):
    from minerail.envs.mine_loco import MineLocoEnv

    return MineLocoEnv(config=config, **kw)


def test_states_through_the_env():
    env = _env()
    obs, info = env.reset(seed=0, options={"scenario": "none"})
    assert obs == st.BEGIN and info["state_name"] == "begin"
    seen = set()
    zero = env.action_of(0.0)
    for _ in range(6000):  # 1.2 m/s on the first straight
        torque = float(np.clip(400.0 * (1.2 - env.sim.speed_mps), -300, 300))
        obs, r, term, trunc, info = env.step(env.action_of(round(torque)))
        seen.add(info["state_name"])
        assert info["state"] == obs
        assert info["state_name"] == st.STATE_NAMES[obs]
        if env.sim.position_m > 49.8:
            break
    assert {"begin", "below_spd_l_no_obstacle", "below_spd_l_to_c"} <= seen
    assert zero == 300


def test_obstacle_stop_through_the_env():
    env = _env(config="standing")
    scen = {"kind": "standing", "standing_pos_min_m": 12.0, "standing_pos_max_m": 12.0,
            "clear_after_min_s": 500.0, "clear_after_max_s": 500.0, "appear_time_max_s": 0.0,
            "appear_time_min_s": 0.0}
    obs, info = env.reset(seed=0, options={"scenario": scen})
    assert info["gap_m"] == pytest.approx(12.0)
    names = []
    for _ in range(4000):  # creep forward, brake hard once the obstacle is near
        near = info["state_name"] in ("l_within_obstacle", "obstacle_stop")
        torque = float(np.clip(-1500.0 * env.sim.speed_mps, -300, 300)) if near else 60.0
        obs, r, term, trunc, info = env.step(env.action_of(round(torque)))
        names.append(info["state_name"])
        assert not term, info["end_reason"]
    assert "l_within_obstacle" in names and names[-1] == "obstacle_stop"
    assert info["min_gap_m"] > 0.0
