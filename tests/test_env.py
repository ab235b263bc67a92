"""The Gymnasium environment: registration, Gymnasium's checker, spaces, info, episode ends,
scenarios, determinism, seeding, pickling and bad input."""

import hashlib
import json
import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import minerail  # noqa: F401  (registers the env)
import minerail.envs as menvs
from minerail.config import load_config
from minerail.control import states as st
from minerail.control.limits import permitted_speed
from minerail.control.sim import Command, TaskSim
from minerail.control.task import END_NAMES
from minerail.envs.features import FEATURE_NAMES
from minerail.envs.mine_loco import MineLocoEnv
from minerail.errors import ConfigError
from minerail.physics.dynamics import S_BRAKE

ID = "minerail/MineLoco-v2"
INFO_KEYS = {"state", "state_name", "terms", "torque_nm", "action_applied", "gap_m",
             "min_gap_m", "spin", "slide", "end_reason", "time_s", "position_m", "speed_mps",
             "mu0", "scenario", "cost", "cost_terms"}


def rollout(env, seed, n, policy_seed=None, options=None):
    """(observations, rewards, ends, infos) of n steps with seeded random actions."""
    env.action_space.seed(seed if policy_seed is None else policy_seed)
    obs, info = env.reset(seed=seed, options=options)
    out = [(np.asarray(obs).tolist(), 0.0, False, info)]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        out.append((np.asarray(obs).tolist(), r, term, info))
        if term or trunc:
            obs, info = env.reset()
    return out


# --- registration and the checker --------------------------------------------------------------

def test_registered_on_import_with_the_config_time_limit():
    spec = gym.spec(ID)
    assert spec.max_episode_steps is None  # the config's run time, applied by the entry point
    assert spec.entry_point == "minerail.envs.mine_loco:make_env"
    env = gym.make(ID)
    assert env.spec.max_episode_steps == 15000
    assert isinstance(env.unwrapped, MineLocoEnv)
    assert gym.make("minerail:" + ID).unwrapped.cfg.name == "paper"


def test_gymnasium_entry_point_plugin():
    from importlib.metadata import entry_points

    (ep,) = [e for e in entry_points(group="gymnasium.envs") if e.value.startswith("minerail")]
    assert ep.name == "__root__"
    gym.registry.pop(ID)
    ep.load()()  # what Gymnasium < 1.0 does on import
    assert gym.make(ID, config="paper-45s").spec.max_episode_steps == 4500


def test_make_sets_the_time_limit_from_the_config():
    assert menvs.max_episode_steps("paper") == 15000
    assert menvs.max_episode_steps("paper-45s") == 4500
    env = menvs.make("paper-45s")
    assert env.spec.max_episode_steps == 4500
    assert env.unwrapped.max_episode_steps == 4500
    short = menvs.make("paper", max_episode_steps=7)
    assert short.spec.max_episode_steps == 7 == short.unwrapped.max_episode_steps


@pytest.mark.parametrize("via", ["gym.make", "minerail.envs.make"])
def test_gym_make_honours_the_config_run_time(via):
    make = (lambda **kw: gym.make(ID, **kw)) if via == "gym.make" else menvs.make
    env = make(config="paper-45s")
    assert env.spec.max_episode_steps == 4500
    env.reset(seed=0, options={"scenario": "none"})
    steps = 0
    while True:
        *_, term, trunc, info = env.step(300)
        steps += 1
        if term or trunc:
            break
    assert (steps, trunc, term) == (4500, True, False)
    assert info["end_reason"] == "truncated" and info["time_s"] == pytest.approx(45.0)
    # a step after a truncation raises as after a termination (the env's own check, also
    # without Gymnasium's wrappers)
    for e in (env, env.unwrapped):
        with pytest.raises(RuntimeError, match=r"after the episode ended \(truncated\)"):
            e.step(300)
    env.reset(seed=1)
    env.step(300)  # a reset starts a new episode


def test_gym_make_vec_honours_the_config_run_time():
    venv = gym.make_vec(ID, 2, config="paper-45s")
    assert venv.max_episode_steps == 4500
    venv.close()
    venv = gym.make_vec(ID, 2, config="paper-45s", max_episode_steps=3, info="full")
    venv.reset(seed=0)
    for _ in range(3):
        *_, term, trunc, info = venv.step(np.full(2, 300))
    assert trunc.all() and not term.any()
    assert info["end_reason"].tolist() == ["truncated", "truncated"]
    assert info["end_code"].tolist() == [END_NAMES.index("truncated")] * 2
    venv.close()


def test_time_limit_steps_is_checked():
    for bad in (0, -3, 2.5, True, "10"):
        with pytest.raises(ConfigError, match="time_limit_steps"):
            MineLocoEnv(time_limit_steps=bad)


@pytest.mark.parametrize("observation", ["paper", "continuous"])
@pytest.mark.parametrize("action", ["paper", 10, "continuous"])
@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_check_env_passes_without_warnings(observation, action, render_mode):
    env = gym.make(ID, observation=observation, action=action, render_mode=render_mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_paper_spaces():
    env = MineLocoEnv()
    assert env.observation_space == gym.spaces.Discrete(16)
    assert env.action_space == gym.spaces.Discrete(601)
    assert env.torque_of(0) == -300.0 and env.torque_of(300) == 0.0
    assert env.torque_of(600) == 300.0 and env.torque_of(np.int64(451)) == 151.0
    coarse = MineLocoEnv(action=10)
    assert coarse.action_space == gym.spaces.Discrete(61)
    assert coarse.torque_of(31) == 10.0


def test_continuous_spaces_and_features():
    env = MineLocoEnv(observation="continuous", action="continuous")
    assert env.observation_space.shape == (len(FEATURE_NAMES),) == (10,)
    assert env.observation_space.dtype == np.float32
    assert np.isfinite(env.observation_space.low).all()
    assert np.isfinite(env.observation_space.high).all()
    assert env.torque_of(np.array([1.0], np.float32)) == 300.0
    assert env.torque_of(np.array([-0.5], np.float32)) == -150.0
    obs, info = env.reset(seed=0, options={"scenario": {"kind": "standing",
                                                        "standing_pos_min_m": 30.0,
                                                        "standing_pos_max_m": 30.0}})
    f = dict(zip(FEATURE_NAMES, obs.tolist(), strict=True))
    assert f["position_m"] == 0.0 and f["speed_mps"] == 0.0
    assert f["limit_mps"] == pytest.approx(2.83) and f["next_limit_mps"] == pytest.approx(1.42)
    assert f["next_limit_distance_m"] == pytest.approx(50.0)
    assert f["obstacle_gap_m"] == pytest.approx(30.0) and f["obstacle_present"] == 1.0
    assert f["destination_distance_m"] == pytest.approx(150.0)
    for _ in range(60):
        obs, *_ , info = env.step(np.array([1.0], np.float32))
    f = dict(zip(FEATURE_NAMES, obs.tolist(), strict=True))
    assert f["previous_torque_nm"] == pytest.approx(info["torque_nm"]) == 300.0
    assert f["position_m"] == pytest.approx(info["position_m"], rel=1e-6)
    assert f["speed_mps"] == pytest.approx(info["speed_mps"], rel=1e-6) and f["speed_mps"] > 0
    env.reset(seed=0, options={"scenario": "none"})
    obs, *_ = env.step(np.array([0.0], np.float32))
    f = dict(zip(FEATURE_NAMES, obs.tolist(), strict=True))
    assert f["obstacle_present"] == 0.0
    assert f["obstacle_gap_m"] == env.observation_space.high[5]


def test_info_carries_the_named_terms():
    env = MineLocoEnv()
    obs, info = env.reset(seed=1)
    assert set(info) == INFO_KEYS
    for _ in range(50):
        obs, r, term, trunc, info = env.step(600)
    assert set(info) == INFO_KEYS
    assert set(info["terms"]) == {"speed", "overspeed", "gap", "terminal", "progress", "time",
                                  "reverse", "shaping"}
    assert r == pytest.approx(sum(info["terms"].values()))
    assert info["state"] == obs and info["state_name"] == st.STATE_NAMES[obs]
    assert info["end_reason"] == "running" and info["scenario"] == "sudden"
    assert isinstance(info["spin"], bool) and isinstance(info["slide"], bool)
    assert info["time_s"] == pytest.approx(0.5)


def test_spin_and_slide_flags():
    env = MineLocoEnv(config="clear", mu0=0.1, smoothing=False)  # 300 Nm > adhesion at 0.1
    env.reset(seed=0)
    infos = _run(env, 50, 600)
    assert all(i["spin"] and not i["slide"] for i in infos)
    env.reset(seed=0)
    infos = _run(env, 800, 330)  # 30 Nm: rolls without spinning
    assert not infos[-1]["spin"] and infos[-1]["speed_mps"] > 0.5
    infos = _run(env, 20, 0)  # -300 Nm while moving: the wheels slide
    assert all(i["slide"] and not i["spin"] for i in infos)


def test_reward_is_zero_in_the_first_five_steps_of_the_eq7_readings():
    env = MineLocoEnv(config=load_config("clear", ["mdp.reading='mine'"]))
    env.reset(seed=0)
    rewards, terms = [], []
    for _ in range(8):
        _, r, _, _, info = env.step(600)
        rewards.append(r)
        terms.append(info["terms"])
    assert rewards[:5] == [0.0] * 5
    assert all(all(v == 0.0 for v in t.values()) for t in terms[:5])
    assert rewards[5] > 0.0 and terms[5]["speed"] > 0.0  # speeding up from rest is rewarded
    # the objective pays from the first step
    env = MineLocoEnv(config="clear")
    env.reset(seed=0)
    _, r, _, _, info = env.step(600)
    assert r != 0.0 and info["terms"]["time"] == pytest.approx(-0.01)


# --- smoothing --------------------------------------------------------------------------------

def _applied(env, action, n):
    env.reset(seed=0, options={"scenario": "none"})
    out = []
    for _ in range(n):
        *_, info = env.step(action)
        out.append((info["torque_nm"], info["action_applied"]))
    return out


def test_smoothing_limits_the_torque_change():
    env = MineLocoEnv()
    got = _applied(env, 600, 16)
    assert [t for t, _ in got] == [20.0 * k for k in range(1, 16)] + [300.0]
    assert [a for _, a in got] == [300 + int(t) for t, _ in got]
    # and back down: the applied torque moves by the threshold only
    *_, info = env.step(300)
    assert info["torque_nm"] == 280.0


def test_smoothing_off_and_threshold_override():
    assert _applied(MineLocoEnv(smoothing=False), 600, 2)[0][0] == 300.0
    assert [t for t, _ in _applied(MineLocoEnv(smoothing_threshold_nm=50), 600, 3)] == [
        50.0, 100.0, 150.0]
    assert MineLocoEnv(smoothing=False).cfg.mdp.smoothing is False


def test_smoothing_threshold_snaps_to_the_grid():
    env = MineLocoEnv(action=30)  # threshold 20 Nm -> one grid step of 30 Nm
    assert env.cfg.mdp.smoothing_threshold_nm == 30.0
    got = _applied(env, 20, 4)  # 20 * 30 - 300 = 300 Nm
    assert got == [(30.0, 11), (60.0, 12), (90.0, 13), (120.0, 14)]
    env = MineLocoEnv(action=10, smoothing_threshold_nm=25)  # down to 20 Nm
    assert env.cfg.mdp.smoothing_threshold_nm == 20.0
    for torque, index in _applied(env, 0, 12):
        assert env.torque_of(index) == torque  # on the grid


def test_continuous_action_is_smoothed_and_reported():
    env = MineLocoEnv(action="continuous")
    got = _applied(env, np.array([1.0], np.float32), 3)
    assert [t for t, _ in got] == [20.0, 40.0, 60.0]
    assert got[0][1] == pytest.approx(20.0 / 300.0)


# --- episode ends -----------------------------------------------------------------------------

def test_end_destination():
    env = MineLocoEnv(config=load_config(
        "clear", ["mdp.initial_position_m=149.8"]))
    obs, info = env.reset(seed=0)
    assert info["state_name"] == "to_the_end"
    obs, r, term, trunc, info = env.step(300)
    assert term and not trunc and info["end_reason"] == "destination"
    r = load_config("clear").reward  # the bonus less the stopping error
    assert info["terms"]["terminal"] == pytest.approx(
        r.arrival_bonus - r.stop_error_cost_per_m * abs(info["position_m"] - 150.0))


def _drive_route(env, seed):
    """A braking-curve speed controller over the whole route; returns the last info."""
    obs, info = env.reset(seed=seed, options={"scenario": "none"})
    dest = env.sim.destination_m
    for _ in range(20000):
        x, v = env.sim.position_m, env.sim.speed_mps
        limit = 1.3 if 49.0 < x < 100.0 else 2.6
        if x < 49.0:  # brake in time for the curve
            limit = min(limit, math.sqrt(1.3 ** 2 + 2 * 0.5 * (49.0 - x)))
        to_go = dest - x
        target = min(limit, math.sqrt(max(2 * 0.5 * (to_go - 0.1), 0.0)) + 0.05)
        torque = float(np.clip(600.0 * (target - v), -300.0, 300.0))
        if to_go < 0.15:
            torque = float(np.clip(-2000.0 * v, -300.0, 300.0))
        obs, r, term, trunc, info = env.step(env.action_of(round(torque)))
        if term:
            return info
    return info


def test_end_destination_over_the_whole_route():
    info = _drive_route(MineLocoEnv(config="clear"), 0)
    assert info["end_reason"] == "destination", info
    assert abs(info["position_m"] - 150.0) <= 0.5 and abs(info["speed_mps"]) <= 0.05
    r = load_config("clear").reward
    assert info["terms"]["terminal"] == pytest.approx(
        r.arrival_bonus - r.stop_error_cost_per_m * abs(info["position_m"] - 150.0))
    assert info["time_s"] < 150.0  # the paper preset's run time is long enough


def test_end_rollback():
    # the ideal reversible torque source (paper-ideal): -300 Nm from rest drives backwards
    env = MineLocoEnv(config=load_config("clear", ["vehicle.model='ideal'"]))
    env.reset(seed=0)
    for _ in range(1000):
        obs, r, term, trunc, info = env.step(0)
        if term:
            break
    assert info["end_reason"] == "rollback" and info["position_m"] < -0.05
    cfg = load_config("clear")
    # the cost by its distance, and the time cost of the run time the failure leaves unused
    from minerail.control.task import EP_REV_DIST

    unused = cfg.mdp.run_time_s - info["time_s"]
    r = cfg.reward
    back = float(env.sim.ep[EP_REV_DIST])
    assert back == pytest.approx(-info["position_m"], abs=1e-12)
    assert info["terms"]["terminal"] == pytest.approx(
        -r.failure_cost - r.failure_cost_per_m * back - r.time_cost_per_s * unused)


def test_end_collision():
    env = MineLocoEnv(config="standing")
    scen = {"standing_pos_min_m": 10.0, "standing_pos_max_m": 10.0,
            "clear_after_min_s": 500.0, "clear_after_max_s": 500.0}
    env.reset(seed=0, options={"scenario": scen})
    for _ in range(2000):
        obs, r, term, trunc, info = env.step(600)
        if term:
            break
    assert info["end_reason"] == "collision" and info["gap_m"] <= 0.0
    assert info["min_gap_m"] <= 0.0
    cfg = load_config("standing")
    unused = cfg.mdp.run_time_s - info["time_s"]
    r = cfg.reward  # the cost by the kinetic energy at impact (a standing obstacle)
    energy_kj = 0.5 * cfg.vehicle.mass_kg * info["speed_mps"] ** 2 / 1000.0
    assert info["terms"]["terminal"] == pytest.approx(
        -r.failure_cost - r.impact_cost_per_kj * energy_kj - r.time_cost_per_s * unused)


class FailingBackend:
    """An external simulator that moves at constant speed, then crashes."""

    control_dt_s = 0.01

    def __init__(self, fail_at: int, exc: bool):
        self.fail_at, self.exc = fail_at, exc

    def reset(self, position_m, speed_mps, mu0):
        self.n, self.x, self.t = 0, position_m, 0.0

    def step(self, torque_nm, brake_nm):
        self.n += 1
        self.t += self.control_dt_s
        if self.n >= self.fail_at:
            if self.exc:
                raise RuntimeError("solver diverged")
            return self.t, math.nan, math.nan, False
        self.x += 0.01 * self.control_dt_s
        return self.t, self.x, 1.0, True

    def close(self):
        pass


@pytest.mark.parametrize("exc", [False, True])
def test_end_sim_error(exc):
    env = MineLocoEnv(config="clear", backend=FailingBackend(10, exc))
    env.reset(seed=0)
    steps = 0
    while steps < 20:
        obs, r, term, trunc, info = env.step(400)
        steps += 1
        if term:
            break
    assert steps == 10 and info["end_reason"] == "sim_error"
    assert r == 0.0 and all(v == 0.0 for v in info["terms"].values())  # no absurd rewards
    assert math.isfinite(info["position_m"]) and info["spin"] is False


def test_starts_off_the_route_need_the_builtin_physics():
    env = MineLocoEnv(config="clear", backend=FailingBackend(10, False))
    env.reset(seed=0, options={"start": "route"})
    for start in ("spread", (20.0, 1.0)):
        with pytest.raises(ConfigError, match="built-in physics"):
            env.reset(seed=0, options={"start": start})
    with pytest.raises(ConfigError, match="start_spread > 0 needs the built-in physics"):
        MineLocoEnv(config="clear", backend=FailingBackend(10, False), start_spread=0.5)


def test_end_run_time_is_a_truncation():
    env = menvs.make("paper-45s")
    env.reset(seed=0, options={"scenario": "none"})
    steps = 0
    while True:
        obs, r, term, trunc, info = env.step(300)  # 0 Nm: stays at the start
        steps += 1
        if term or trunc:
            break
    assert trunc and not term and steps == 4500
    assert info["time_s"] == pytest.approx(45.0) and info["end_reason"] == "truncated"
    assert set(END_NAMES) >= {"destination", "rollback", "collision", "sim_error", "truncated"}


# --- scenarios ---------------------------------------------------------------------------------

def _run(env, n, action=300):
    infos = []
    for _ in range(n):
        *_, info = env.step(action)
        infos.append(info)
    return infos


def test_scenario_none():
    env = MineLocoEnv(config="clear")
    env.reset(seed=0)
    infos = _run(env, 500, 450)
    assert all(i["gap_m"] == math.inf and i["scenario"] == "none" for i in infos)


def test_scenario_sudden_obstacle():
    env = MineLocoEnv()  # paper: sudden, 5 m ahead, 0.01 m/s, clears after 3 to 10 s
    sp = env.cfg.scenario
    env.reset(seed=4)
    infos = _run(env, 6000)  # standing still at x = 0
    gaps = np.array([i["gap_m"] for i in infos])
    t = np.array([i["time_s"] for i in infos])
    on = np.isfinite(gaps)
    t_on, t_off = t[on][0], t[on][-1]
    assert sp.appear_time_min_s <= t_on <= sp.appear_time_max_s
    assert gaps[on][0] == pytest.approx(5.0, abs=0.011)
    assert sp.clear_after_min_s - 0.02 <= t_off - t_on <= sp.clear_after_max_s
    speed = (gaps[on][-1] - gaps[on][0]) / (t_off - t_on)
    assert speed == pytest.approx(0.01, rel=1e-3)
    assert not np.isfinite(gaps[-1])  # it left the track


def test_scenario_standing_obstacle():
    env = MineLocoEnv(config="standing")
    env.reset(seed=2)
    infos = _run(env, 300)
    gaps = [i["gap_m"] for i in infos]
    assert 20.0 <= gaps[0] <= 130.0 and len(set(gaps)) == 1


def test_scenario_leading_vehicle():
    env = MineLocoEnv(config="car-following")
    obs, info = env.reset(seed=2)
    assert info["gap_m"] == pytest.approx(15.0)
    infos = _run(env, 1000)
    gaps = np.array([i["gap_m"] for i in infos])
    assert gaps[-1] > gaps[0] > 15.0  # it drives away from a standing locomotive
    assert np.all(np.diff(gaps) >= -1e-12)


def test_scenario_mixed_and_random_friction():
    env = MineLocoEnv(config="mixed")
    env.reset(seed=0)
    kinds, mus = set(), []
    for _ in range(40):
        _, info = env.reset()
        kinds.add(info["scenario"])
        mus.append(info["mu0"])
    assert kinds == {"none", "sudden", "leading", "standing"}
    assert 0.2 <= min(mus) < max(mus) <= 0.4 and len(set(mus)) == 40
    assert env.sim.loco.mu0 == mus[-1]  # the physics uses the drawn friction
    fixed = MineLocoEnv(config="mixed", mu0=0.3)
    assert {fixed.reset()[1]["mu0"] for _ in range(5)} == {0.3}


def test_reset_options_fix_the_scenario():
    env = MineLocoEnv(config="mixed")
    for kind in ("none", "sudden", "leading", "standing"):
        _, info = env.reset(seed=0, options={"scenario": kind, "mu0": 0.25})
        assert info["scenario"] == kind and info["mu0"] == 0.25
    _, info = env.reset(options={"scenario": {"kind": "standing", "standing_pos_min_m": 40.0,
                                              "standing_pos_max_m": 40.0}})
    assert info["gap_m"] == pytest.approx(40.0)
    _, info = env.reset()  # options apply to that episode only
    assert 0.2 <= info["mu0"] <= 0.4


def test_spread_starts_lie_short_of_the_zone_and_below_the_braking_curves():
    env = MineLocoEnv(config="mixed", observation="continuous", action="continuous")
    m, track = env.cfg.mdp, env.sim.loco.track_array
    dest = env.sim.destination_m
    starts = []
    for kind in ("none", "sudden", "leading", "standing"):
        for seed in range(40):
            _, info = env.reset(seed=seed, options={"scenario": kind, "start": "spread"})
            x, v = info["position_m"], info["speed_mps"]
            starts.append((x, v))
            assert m.initial_position_m <= x <= dest - m.dest_tolerance_m
            stop_at = np.inf
            if math.isfinite(info["gap_m"]):  # standing obstacle or leading vehicle at reset
                assert kind in ("leading", "standing")
                assert info["gap_m"] >= m.s_safe_m + 1.0 - 1e-9
                stop_at = x + info["gap_m"] - m.s_safe_m - 1.0
            assert 0.0 <= v <= permitted_speed(track, x, dest, stop_at, m.plan_decel_mps2) + 1e-12
            assert info["state_name"] != "to_the_end"
    xs = np.array(starts)
    assert xs[:, 0].max() > 100.0 and xs[:, 1].max() > 1.0  # spread along the route
    # an episode from a spread start runs: a braking-curve speed at 120 m stops in the zone
    ob, info = env.reset(seed=1, options={"scenario": "none", "start": (120.0, 2.0)})
    assert (info["position_m"], info["speed_mps"]) == (120.0, 2.0)
    assert ob[0] == pytest.approx(120.0) and ob[1] == pytest.approx(2.0)


def test_start_spread_draws_one_coin_before_the_scenario():
    spread = MineLocoEnv(config="mixed", start_spread=0.5)
    kinds = {"route": 0, "spread": 0}
    for seed in range(30):
        spread.reset(seed=seed)
        rng = np.random.default_rng(seed)
        start = "spread" if rng.random() < 0.5 else "route"
        sim = TaskSim(spread.cfg)
        sim.reset(rng, start=start)
        assert spread.np_random.bit_generator.state == rng.bit_generator.state
        assert sim.position_m == spread.sim.position_m and sim.speed_mps == spread.sim.speed_mps
        kinds[start] += 1
    assert min(kinds.values()) >= 5
    always = MineLocoEnv(config="mixed", start_spread=1.0)
    _, info = always.reset(seed=2, options={"start": "route"})  # the option wins
    assert info["position_m"] == 0.0 and info["speed_mps"] == 0.0


@pytest.mark.parametrize("preset", ["paper", "paper-45s", "clear", "standing", "car-following",
                                    "wet", "mixed"])
def test_presets_run(preset):
    env = menvs.make(preset)
    obs, info = env.reset(seed=0)
    for _ in range(200):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert math.isfinite(r)
        if term or trunc:
            env.reset()
    assert env.unwrapped.cfg.name == preset


# --- determinism, seeding, pickling -------------------------------------------------------------

@pytest.mark.parametrize("observation, action", [("paper", "paper"),
                                                 ("continuous", "continuous")])
def test_same_seed_same_rollout_different_seed_differs(observation, action):
    def make():
        return MineLocoEnv(config="mixed", observation=observation, action=action)

    a = rollout(make(), 7, 3000)
    b = rollout(make(), 7, 3000)
    assert a == b
    c = rollout(make(), 8, 3000, policy_seed=7)  # same actions, another scenario
    assert a != c
    assert [x[3]["scenario"] for x in a[:1]] + [x[3]["mu0"] for x in a[:1]] != \
        [x[3]["scenario"] for x in c[:1]] + [x[3]["mu0"] for x in c[:1]]


def _digest(rows):
    return hashlib.sha256(json.dumps(rows, default=str).encode()).hexdigest()


def test_same_seed_same_bytes_in_a_new_process():
    code = (
        "import json, hashlib, numpy as np\n"
        "from minerail.envs.mine_loco import MineLocoEnv\n"
        "import tests.test_env as t\n"
        "print(t._digest(t.rollout(MineLocoEnv(config='mixed'), 11, 2000)))\n"
    )
    here = _digest(rollout(MineLocoEnv(config="mixed"), 11, 2000))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=str(__import__("pathlib").Path(__file__).parents[1]))
    assert out.stdout.strip() == here


def test_reset_draws_only_the_scenario_from_np_random():
    """The fused trainer replicates episodes with np.random.default_rng(seed) and
    TaskSim.reset: the env must make exactly the same draws and no others."""
    env = MineLocoEnv(config="mixed")
    sim = TaskSim(env.cfg)
    rng = np.random.default_rng(123)
    obs, info = env.reset(seed=123)
    assert sim.reset(rng) == obs
    assert env.np_random.bit_generator.state == rng.bit_generator.state
    np.testing.assert_array_equal(env.sim.obs, sim.obs)
    for _ in range(3):  # further episodes continue from the same generator
        for _ in range(100):
            env.step(450)
        assert env.np_random.bit_generator.state == rng.bit_generator.state  # steps draw none
        obs, info = env.reset()
        assert sim.reset(rng) == obs and info["mu0"] == sim.mu0
        assert info["scenario"] == sim.scenario_kind
        np.testing.assert_array_equal(env.sim.obs, sim.obs)
    assert env.np_random.bit_generator.state == rng.bit_generator.state
    # with options: still one call, same draws
    env.reset(seed=5, options={"scenario": "standing", "mu0": 0.3})
    rng = np.random.default_rng(5)
    sim.reset(rng, "standing", 0.3)
    assert env.np_random.bit_generator.state == rng.bit_generator.state
    np.testing.assert_array_equal(env.sim.obs, sim.obs)


def test_reset_calls_sim_reset_exactly_once(monkeypatch):
    env = MineLocoEnv()
    calls = []
    real = env.sim.reset

    def spy(rng, scenario=None, mu0=None, start=None, spread=0.0):
        calls.append((rng, scenario, mu0))
        return real(rng, scenario, mu0, start, spread)

    monkeypatch.setattr(env.sim, "reset", spy)
    env.reset(seed=3, options={"scenario": "leading", "mu0": 0.35})
    assert len(calls) == 1
    assert calls[0][0] is env.np_random and calls[0][1:] == ("leading", 0.35)


def test_step_matches_the_sim_directly():
    env = MineLocoEnv(config="mixed")
    sim = TaskSim(env.cfg)
    env.reset(seed=9)
    sim.reset(np.random.default_rng(9))
    actions = np.random.default_rng(0).integers(0, 601, 500)
    for a in actions:
        obs, r, term, _, info = env.step(int(a))
        s, r2, end, applied = sim.step(env.torque_of(int(a)))
        assert (obs, r, info["torque_nm"], info["end_reason"]) == (s, r2, applied,
                                                                   END_NAMES[end])
        if term:
            break


def test_a_command_carries_the_hydraulic_brake_for_one_step():
    env = menvs.make("paper", mu0=0.4)  # through Gymnasium's wrappers
    base = env.unwrapped
    sim = TaskSim(base.cfg, mu0=0.4)
    env.reset(seed=2, options={"scenario": "none"})
    sim.reset(np.random.default_rng(2), "none")
    drive = base.action_of(150.0)
    for action, brake in ((drive, 0.0), (drive, 0.0), (Command(drive, 250.0), 250.0),
                          (Command(drive), 0.0), (Command(drive, 10**4), 10**4), (drive, 0.0)):
        obs, r, _, _, info = env.step(action)
        assert base.sim.loco.state[S_BRAKE] == brake  # the command of this step only
        s, r2, _, applied = sim.step(base.torque_of(drive), brake)
        assert (obs, r, info["torque_nm"]) == (s, r2, applied)
    for bad in (-1.0, math.nan, "5", True):
        with pytest.raises(ValueError, match="brake_nm"):
            env.step(Command(drive, bad))
    with pytest.raises(ValueError, match="not in"):
        env.step(Command(Command(drive, 1.0), 1.0))


@pytest.mark.parametrize("action", ["paper", 10, "continuous"])
def test_the_action_grid_is_public_and_read_only(action):
    env = MineLocoEnv(action=action, observation="continuous")
    m = env.cfg.mdp
    assert (env.torque_min_nm, env.torque_max_nm, env.torque_step_nm) == (
        m.torque_min_nm, m.torque_max_nm, m.torque_step_nm)
    assert env.n_actions == len(m.action_grid())
    if action != "continuous":
        assert env.n_actions == env.action_space.n
        assert env.torque_of(env.n_actions - 1) == env.torque_max_nm
    assert env.continuous_observation
    lo, hi = env.feature_bounds
    assert np.array_equal(lo, env.observation_space.low)
    with pytest.raises(AttributeError):
        env.torque_min_nm = 0.0
    with pytest.raises(AttributeError, match="continuous"):
        _ = MineLocoEnv().feature_bounds


def test_pickle_round_trip_continues_identically():
    env = MineLocoEnv(config="mixed", observation="continuous", render_mode="rgb_array")
    env.reset(seed=1)
    for _ in range(200):
        env.step(520)
    env.render()
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(300):
        a = env.step(560)
        b = clone.step(560)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == b[1:]
    np.testing.assert_array_equal(env.render(), clone.render())
    assert clone.reset(seed=3)[1] == env.reset(seed=3)[1]
    wrapped = pickle.loads(pickle.dumps(gym.make(ID)))
    assert wrapped.reset(seed=0)[0] == 0


# --- bad input ----------------------------------------------------------------------------------

@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"config": "no-such-preset"}, "presets are"),
        ({"mu0": 1.5}, "mu0"),
        ({"mu0": -0.1}, "mu0"),
        ({"observation": "pixels"}, "observation"),
        ({"action": "discrete"}, "action"),
        ({"action": 7}, "torque_step_nm"),
        ({"action": -10}, "torque_step_nm"),
        ({"action": 40}, "must divide mdp.torque_min_nm"),
        ({"smoothing_threshold_nm": 0}, "smoothing_threshold_nm"),
        ({"smoothing": "yes"}, "smoothing"),
        ({"render_mode": "human"}, "render_mode"),
        ({"start_spread": 1.5}, "start_spread"),
        ({"start_spread": True}, "start_spread"),
    ],
)
def test_bad_arguments_name_the_problem(kwargs, fragment):
    with pytest.raises(ConfigError, match=fragment):
        MineLocoEnv(**kwargs)


def test_bad_config_files(tmp_path):
    neg = tmp_path / "neg.toml"
    neg.write_text("[track]\n[[track.sections]]\nlength_m = -5\n")
    with pytest.raises(ConfigError, match="length_m"):
        MineLocoEnv(config=str(neg))
    far = tmp_path / "far.toml"
    far.write_text('base = "paper"\n[scenario]\nkind = "standing"\nstanding_pos_max_m = 180\n')
    with pytest.raises(ConfigError, match="standing_pos_max_m.*beyond the destination"):
        MineLocoEnv(config=str(far))
    lead = tmp_path / "lead.toml"
    lead.write_text('base = "paper"\n[scenario]\nkind = "leading"\nlead_gap0_m = 150\n')
    with pytest.raises(ConfigError, match="lead_gap0_m"):
        MineLocoEnv(config=str(lead))


@pytest.mark.parametrize(
    "options, fragment",
    [
        ({"scenario": "teleport"}, "scenario 'teleport' is not allowed"),
        ({"scenario": {"kind": "standing", "standing_pos_max_m": 200.0}}, "standing_pos_max_m"),
        ({"scenario": {"bogus": 1}}, "unknown key scenario.bogus"),
        ({"scenario": 3}, "must be a kind"),
        ({"mu0": 0.0}, "mu0"),
        ({"mu0": 2.0}, "mu0"),
        ({"seed": 3}, "unknown reset option 'seed'"),
        ({"start": "middle"}, "start = 'middle' is not allowed"),
        ({"start": (500.0, 0.0)}, "must lie on the track"),
        ({"start": (10.0, 30.0)}, "speed within"),
        ({"start": (1.0,)}, "pair of numbers"),
    ],
)
def test_bad_reset_options(options, fragment):
    env = MineLocoEnv()
    with pytest.raises(ConfigError, match=fragment):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize("action", [601, -1, 3.5, "a", None, np.array([3])])
def test_discrete_action_outside_the_space(action):
    env = MineLocoEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


@pytest.mark.parametrize("action", [np.array([1.5], np.float32), np.array([np.nan]),
                                    np.array([0.1, 0.2]), 2.0])
def test_continuous_action_outside_the_space(action):
    env = MineLocoEnv(action="continuous")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


# --- the objective (v1), its shaping, the safety cost and the versions ----------------------

def _drive(env, name, seed, scenario):
    """Step the scripted driver ``name`` through ``env``: (infos, rewards, phi at reset)."""
    from minerail.control.baselines import command_of
    from minerail.control.limits import GRID_FLOOR, grid_action
    from minerail.control.scripted import make_scripted
    from minerail.control.task import EP_PHI

    base = env.unwrapped
    policy = make_scripted(name, base.cfg)
    if hasattr(policy, "bind"):
        policy.bind(env)
    obs, info = env.reset(seed=seed, options={"scenario": scenario})
    phi0 = float(base.sim.ep[EP_PHI])
    policy.reset(info)
    infos, rewards = [], []
    while True:
        torque, brake = command_of(policy.act(obs, info))
        a = grid_action(min(max(torque, -300.0), 300.0), -300.0, 1.0, 601, GRID_FLOOR)
        obs, r, term, trunc, info = env.step(Command(a, max(brake, 0.0)))
        infos.append(info)
        rewards.append(r)
        if term or trunc:
            return infos, rewards, phi0, float(base.sim.ep[EP_PHI])


STANDING_30 = {"kind": "standing", "standing_pos_min_m": 30.0, "standing_pos_max_m": 30.0,
               "clear_after_min_s": 500.0, "clear_after_max_s": 500.0}


@pytest.mark.parametrize(("name", "scenario", "end"), [
    ("pi_m0.05", "sudden", "destination"), ("full_throttle", "none", "overrun"),
    ("ignore_obstacle", STANDING_30, "collision"), ("roll_back", "none", "rollback")])
def test_the_shaping_telescopes_over_a_terminated_episode(name, scenario, end):
    env = menvs.make("paper")
    infos, rewards, phi0, _ = _drive(env, name, 0, scenario)
    assert infos[-1]["end_reason"] == end
    shaping = sum(i["terms"]["shaping"] for i in infos)
    assert shaping == pytest.approx(-phi0, abs=1e-9)  # Phi(terminal) = 0
    assert phi0 < 0.0
    # the return is the objective's terms plus that constant
    objective = sum(i["terms"][k] for i in infos for k in ("time", "overspeed", "terminal"))
    assert sum(rewards) == pytest.approx(objective - phi0, abs=1e-9)
    assert all(i["terms"][k] == 0.0 for i in infos for k in ("speed", "gap", "progress",
                                                              "reverse"))


def test_the_shaping_of_a_truncated_episode_is_the_potential_difference():
    env = menvs.make("paper-45s")
    infos, _, phi0, phi_t = _drive(env, "pi_m0.05", 0, "none")
    assert infos[-1]["end_reason"] == "truncated"
    shaping = sum(i["terms"]["shaping"] for i in infos)
    assert shaping == pytest.approx(phi_t - phi0, abs=1e-9)


def test_the_safety_cost_is_in_info_and_summed_per_episode():
    from minerail.control.task import EP_COST

    env = menvs.make("paper")
    infos, _, _, _ = _drive(env, "full_throttle", 0, STANDING_30)
    assert infos[-1]["end_reason"] == "collision"
    assert set(infos[-1]["cost_terms"]) == {"overspeed", "intrusion", "collision", "overrun"}
    assert infos[-1]["cost_terms"]["collision"] == 1.0
    for i in infos:
        assert i["cost"] == pytest.approx(sum(i["cost_terms"].values()), abs=1e-12)
    total = sum(i["cost"] for i in infos)
    assert total == pytest.approx(float(env.unwrapped.sim.ep[EP_COST]), abs=1e-9)
    over = sum(i["cost_terms"]["overspeed"] for i in infos)
    intrusion = sum(i["cost_terms"]["intrusion"] for i in infos)
    assert over > 0.0 and intrusion == pytest.approx(5.0, abs=0.05)  # s_safe, closed at speed
    infos, _, _, _ = _drive(env, "pi_m0.05", 0, "none")
    assert sum(i["cost"] for i in infos) == 0.0  # the PI keeps every limit


def test_v2_is_the_objective_v1_it_without_the_price_per_second_and_v0_the_mine_reading():
    v2 = gym.make("minerail/MineLoco-v2")
    v1 = gym.make("minerail/MineLoco-v1")
    v0 = gym.make("minerail/MineLoco-v0")
    assert menvs.ENV_ID == "minerail/MineLoco-v2"
    assert v2.unwrapped.cfg.mdp.reading == v1.unwrapped.cfg.mdp.reading == "objective"
    assert v2.unwrapped.cfg.reward.overspeed_cost_per_s == 10.0
    assert v2.unwrapped.cfg.reward.overspeed_ramp_mps == 0.05
    assert v1.unwrapped.cfg.reward.overspeed_cost_per_s == 0.0
    assert v1.unwrapped.cfg == menvs.make(
        "paper", max_episode_steps=None).unwrapped.cfg.replace(
        **{"reward.overspeed_cost_per_s": 0.0, "reward.overspeed_ramp_mps": 0.01})
    venv1 = gym.make_vec("minerail/MineLoco-v1", 2)
    assert venv1.cfg.reward.overspeed_cost_per_s == 0.0
    venv1.close()
    assert menvs.env_id_of("paper") == "minerail/MineLoco-v2"
    assert menvs.env_id_of(load_config("paper", overrides=["reward.overspeed_cost_per_s=0"])) \
        == "minerail/MineLoco-v1"
    assert v0.unwrapped.cfg.mdp.reading == "mine"
    assert gym.make("minerail/MineLoco-v0", config="paper-literal").unwrapped.cfg.mdp.reading \
        == "paper-literal"
    assert gym.make("minerail/MineLoco-v0", config="paper-45s").spec.max_episode_steps == 4500
    venv = gym.make_vec("minerail/MineLoco-v0", 2)
    assert venv.cfg.mdp.reading == "mine"
    venv.close()
    assert menvs.env_id_of("paper-literal") == "minerail/MineLoco-v0"
    for env in (v0, v1, v2):
        env.reset(seed=0)
        *_, info = env.step(300)
        assert set(info) >= {"cost", "cost_terms"}
