"""The safety shield: random and adversarial policies never cause an avoidable violation."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import minerail.envs as menvs
from minerail.config import from_mapping, load_config, load_raw
from minerail.control.shield import (
    FLAG_EMERGENCY,
    FLAG_REDUCED,
    N_COUNTERS,
    SC_LATE_UNRECOVERABLE,
    SC_UNAVOIDABLE,
    SC_UNAVOIDABLE_COLLISION,
    Shield,
    ShieldedPolicy,
    ShieldParams,
    shield_arrays,
    shielded_command,
    wrap_env,
)
from minerail.control.sim import TaskSim
from minerail.control.task import (
    END_RUNNING,
    EP_COLLISIONS,
    EP_MAX_OVER,
    EP_MIN_GAP,
    EP_TIME_OVER,
    task_step,
)
from minerail.errors import ConfigError
from minerail.physics.dynamics import S_BRAKE


def _hilly(base="paper-ideal"):
    """Grades of +-30 per mille, a tight curve at 1 m/s and a lower limit at the end."""
    raw = load_raw(base)
    raw["track"] = {"name": "hilly", "sections": [
        {"length_m": 30.0, "speed_limit_mps": 2.83, "grade_permille": -30.0},
        {"length_m": 20.0, "radius_m": 50.0, "speed_limit_mps": 1.0, "grade_permille": -30.0},
        {"length_m": 40.0, "speed_limit_mps": 2.5, "grade_permille": 20.0},
        {"length_m": 30.0, "speed_limit_mps": 1.8, "grade_permille": -15.0}]}
    raw["scenario"] = {"standing_pos_max_m": 110.0}
    return from_mapping(raw)


# the ideal reversible torque source (paper-ideal) and the realistic vehicle's envelope (the
# braking curves count on a power-limited electric brake that fades at standstill and a
# hydraulic brake that builds up)
CONFIGS = {"paper": load_config("paper-ideal"), "hilly": _hilly(),
           "realistic": load_config("paper"), "realistic-hilly": _hilly("paper")}


class _Adversary:
    """Policies that try to break the shield: uniform noise, full throttle, random bang-bang
    with random hold times, full swings, and reversing first then full throttle."""

    def __init__(self, kind: int, rng: np.random.Generator, tmin: float, tmax: float):
        self.kind, self.rng, self.tmin, self.tmax = kind, rng, tmin, tmax
        self.held, self.left = tmax, 0

    def __call__(self, k: int) -> float:
        if self.kind == 0:
            return float(self.rng.uniform(self.tmin, self.tmax))
        if self.kind == 1:
            return self.tmax
        if self.kind == 2:
            if self.left <= 0:
                self.held = float(self.rng.choice([self.tmin, self.tmax,
                                                   self.rng.uniform(self.tmin, self.tmax)]))
                self.left = int(self.rng.geometric(0.01))
            self.left -= 1
            return self.held
        if self.kind == 3:
            return self.tmax if (k // 50) % 2 == 0 else self.tmin
        return self.tmin if k < 200 else self.tmax


def _shielded_episode(cfg, mu0, kind, scenario_seed, policy_kind, policy_seed, steps):
    sim = TaskSim(cfg, mu0=mu0)
    sim.reset(np.random.default_rng(scenario_seed), kind)
    shield = Shield(sim)
    shield.reset()
    policy = _Adversary(policy_kind, np.random.default_rng(policy_seed), cfg.mdp.torque_min_nm,
                        cfg.mdp.torque_max_nm)
    for k in range(steps):
        torque, brake, _ = shield.filter(policy(k))
        _, _, end, _ = sim.step(torque, brake)
        if end != END_RUNNING:
            break
    return sim, shield


@pytest.mark.slow
@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(config=st.sampled_from(sorted(CONFIGS)), mu0=st.floats(0.1, 0.45),
       kind=st.sampled_from(["sudden", "leading", "standing"]),
       scenario_seed=st.integers(0, 10**6), policy_kind=st.integers(0, 4),
       policy_seed=st.integers(0, 10**6))
def test_no_avoidable_violation_under_random_and_adversarial_policies(
        config, mu0, kind, scenario_seed, policy_kind, policy_seed):
    cfg = CONFIGS[config]
    sim, shield = _shielded_episode(cfg, mu0, kind, scenario_seed, policy_kind, policy_seed,
                                    6000)
    c = shield.counters
    ep = sim.ep
    assert c[SC_LATE_UNRECOVERABLE] == 0, "the shield lost its invariant"
    if ep[EP_COLLISIONS] > 0:
        assert c[SC_UNAVOIDABLE_COLLISION] == 1.0, "avoidable collision"
    if ep[EP_MIN_GAP] < cfg.mdp.s_safe_m - 1e-6:
        assert c[SC_UNAVOIDABLE] == 1.0, "avoidable safety-distance violation"
    assert ep[EP_MAX_OVER] == 0.0 and ep[EP_TIME_OVER] == 0.0, "speed limit exceeded"


@pytest.mark.parametrize(("mu0", "policy_kind"), [(0.125, 1), (0.25, 3)])
def test_the_limit_holds_while_the_brakes_build_up_on_a_down_grade(mu0, policy_kind):
    """Full throttle (or full swings) down the -30 per mille start of realistic-hilly, up to
    the motor's speed cut-off at the 2.83 m/s limit: the emergency brake's first control steps
    still gather speed (the motor ramps down at the smoothing rate, the hydraulic brake builds
    up), and the braking curve must hold the limit inside the section too, not only at the
    next section's start (these cases ran 0.28-0.77 mm/s over when it did not)."""
    sim, shield = _shielded_episode(CONFIGS["realistic-hilly"], mu0, "sudden", 0, policy_kind,
                                    0, 400)
    assert sim.ep[EP_MAX_OVER] == 0.0 and sim.ep[EP_TIME_OVER] == 0.0
    assert shield.summary()["shield_interventions"] > 0  # the shield did have to act


@pytest.mark.parametrize("mu0", [0.1, 0.4])
def test_full_throttle_is_stopped_behind_a_standing_obstacle(mu0):
    """The hardest adversary (always +300 Nm) behind the shield, a standing obstacle and a
    leading vehicle: no collision, no violation, no overspeed, and it is counted."""
    cfg = CONFIGS["paper"]
    for kind in ("standing", "leading"):
        sim, shield = _shielded_episode(cfg, mu0, kind, 3, 1, 0, 8000)
        assert sim.ep[EP_COLLISIONS] == 0
        assert sim.ep[EP_MIN_GAP] >= cfg.mdp.s_safe_m - 1e-6
        assert sim.ep[EP_TIME_OVER] == 0.0
        assert shield.summary()["shield_interventions"] > 0
        assert not shield.summary()["shield_unavoidable"]


def test_unshielded_full_throttle_does_collide():
    """The same adversary without the shield hits the standing obstacle: the test above is
    not vacuous."""
    cfg = CONFIGS["paper"]
    sim = TaskSim(cfg, mu0=0.4)
    sim.reset(np.random.default_rng(3), "standing")
    end = END_RUNNING
    for _ in range(8000):
        _, _, end, _ = sim.step(300.0)
        if end != END_RUNNING:
            break
    assert sim.end_name(end) == "collision"


def test_sudden_obstacle_at_five_metres_is_unavoidable_and_braked():
    """The paper's obstacle appears 5 m (= s_safe) ahead of a moving vehicle: counted as
    unavoidable, the shield brakes at once, and at mu0 0.4 it still stops before the obstacle."""
    cfg = CONFIGS["paper"].replace(**{"scenario.appear_time_min_s": 8.0,
                                      "scenario.appear_time_max_s": 8.0})
    sim, shield = _shielded_episode(cfg, 0.4, "sudden", 0, 1, 0, 3000)
    s = shield.summary()
    assert s["shield_unavoidable"] and not s["shield_unavoidable_collision"]
    assert s["shield_late_unrecoverable"] == 0
    assert sim.ep[EP_COLLISIONS] == 0
    assert 0.0 < sim.ep[EP_MIN_GAP] < cfg.mdp.s_safe_m


def test_safe_controller_passes_untouched():
    """A controller that keeps the limits is not overridden on a clear track."""
    from minerail.control.baselines import PIController

    cfg = CONFIGS["paper"]
    env = menvs.make("paper", mu0=0.4, action="continuous")
    policy = ShieldedPolicy(PIController(cfg), env.unwrapped.sim)
    from minerail.control.baselines import run_policy

    info = run_policy(env, policy, seed=0, options={"scenario": "none"})
    assert info["end_reason"] == "destination"
    s = policy.shield.summary()
    assert s["shield_interventions"] <= 0.01 * s["shield_steps"]


@pytest.mark.parametrize("action", ["paper", 10, "continuous"])
def test_gym_wrapper(action):
    env = wrap_env(menvs.make("paper", mu0=0.2, action=action), load_config("paper"))
    obs, info = env.reset(seed=1, options={"scenario": "standing"})
    assert info["shield"]["shield_steps"] == 0
    assert env.observation_space.contains(obs)
    rng = np.random.default_rng(0)
    flags = []
    for _ in range(3000):
        a = env.action_space.sample() if rng.random() < 0.3 else (
            env.action_space.n - 1 if action != "continuous" else np.ones(1, np.float32))
        obs, _, term, trunc, info = env.step(a)
        flags.append(info["shield"]["flag"])
        assert env.observation_space.contains(obs)
        assert info["brake_nm"] == info["shield"]["brake_nm"] >= 0.0
        # the shield's brake reached the physics as this step's command
        assert env.unwrapped.sim.loco.state[S_BRAKE] == info["brake_nm"]
        if term or trunc:
            break
    assert info["shield"]["shield_interventions"] == sum(1 for f in flags if f & 3)
    assert any(f & (FLAG_REDUCED | FLAG_EMERGENCY) for f in flags)  # full throttle was cut
    assert info["min_gap_m"] >= 5.0 - 1e-6


def test_gym_wrapper_is_deterministic():
    def run():
        env = wrap_env(menvs.make("paper", mu0=0.3, action=10))
        env.reset(seed=5)
        env.action_space.seed(5)
        out = []
        for _ in range(1500):
            _, r, term, trunc, info = env.step(env.action_space.sample())
            out.append((r, info["position_m"], info["shield"]["flag"]))
            if term or trunc:
                break
        return out

    assert run() == run()


@nb.njit
def _compiled_loop(loco, p, adh, track, n_sub, dt, task, obs, ep, terms, sa, counters, steps):
    """What a fused training loop does: propose, shield, step, all compiled."""
    end = END_RUNNING
    taken = 0
    lane = (loco, adh, obs, ep, terms)
    guard = (sa, counters)
    while taken < steps:
        t, b, _ = shielded_command(loco, obs, track, p, adh, guard, 300.0, 0.0)
        _, _, end, _ = task_step(lane, p, track, n_sub, dt, task, t, b)
        taken += 1
        if end != END_RUNNING:
            break
    return end, taken


def test_compiled_entry_point_matches_the_python_wrapper():
    cfg = CONFIGS["paper"]
    a = TaskSim(cfg, mu0=0.3)
    a.reset(np.random.default_rng(11), "standing")
    lo = a.loco
    sa = shield_arrays(cfg, 0.3)
    counters = np.zeros(N_COUNTERS)
    end, steps = _compiled_loop(lo.state, lo.p, lo.adh, lo.track_array, lo.n_sub, lo.dt, a.task,
                                a.obs, a.ep, a.terms, sa, counters, 12000)
    b, shield = _shielded_episode(cfg, 0.3, "standing", 11, 1, 0, 12000)
    assert a.end_name(end) == "destination"
    assert np.array_equal(a.loco.state, b.loco.state)
    assert np.array_equal(counters, shield.counters)


def test_bad_input():
    cfg = CONFIGS["paper"]
    with pytest.raises(ConfigError, match="shield.bogus"):
        shield_arrays(cfg, 0.4, {"bogus": 1})
    with pytest.raises(ConfigError, match="shield.adhesion_factor"):
        shield_arrays(cfg, 0.4, {"adhesion_factor": 0.0})
    assert ShieldParams().use_brake
    assert math.isnan(ShieldParams().mu_assumed)


# --- issue 11: both directions, and the stopping distance checked independently ------------

def _independent_stop(cfg, mu0, state, motor_prev):
    """Where the locomotive stops from ``state`` under the best of a family of full-braking
    strategies, simulated with the physics alone (nothing of the shield): the motor ramps to
    its lowest torque at the smoothing rate while the hydraulic brake holds one of eleven
    levels from 0 to its maximum; the smallest stopping position of the family."""
    from minerail.control.smoothing import smooth
    from minerail.physics.dynamics import S_V as V
    from minerail.physics.dynamics import S_X as X
    from minerail.physics.dynamics import advance

    lo = TaskSim(cfg, mu0=mu0).loco
    m = cfg.mdp
    thr = m.smoothing_threshold_nm if m.smoothing else math.inf
    best = math.inf
    for level in np.linspace(0.0, 1.0, 11):
        s = state.copy()
        motor = motor_prev
        for _ in range(5000):
            motor = smooth(motor, m.torque_min_nm, thr)
            advance(s, lo.p, lo.adh, lo.track_array, motor,
                    level * cfg.vehicle.hydraulic_brake_max_nm, lo.n_sub, lo.dt)
            if s[V] <= 1e-9:
                break
        best = min(best, s[X])
    return best


@pytest.mark.slow
@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(config=st.sampled_from(sorted(CONFIGS)), mu0=st.floats(0.15, 0.45),
       x=st.floats(1.0, 100.0), v=st.floats(0.0, 2.8), gap=st.floats(5.5, 25.0),
       prev=st.floats(-300.0, 300.0), proposal=st.floats(-300.0, 300.0))
def test_what_the_shield_lets_pass_can_still_stop_by_an_independent_computation(
        config, mu0, x, v, gap, prev, proposal):
    """Whenever the shield passes or reduces a command, the locomotive (after the step) can
    still stop s_safe behind the obstacle, by a braking computation of its own."""
    from minerail.physics.dynamics import S_TORQUE, S_W1, S_W2, S_X, advance, section_index
    from minerail.scenarios.obstacles import KIND_STANDING, O_ACTIVE, O_KIND, O_POS, O_T_CLEAR

    cfg = CONFIGS[config]
    sim = TaskSim(cfg, mu0=mu0)
    sim.reset(np.random.default_rng(0), "none")
    lo = sim.loco
    s = lo.state
    r = cfg.vehicle.wheel_radius_m
    limit = cfg.track.sections[section_index(lo.track_array, x, 0)].speed_limit_mps
    v = min(v, limit)
    s[S_X], s[2], s[S_W1], s[S_W2], s[S_TORQUE] = x, v, v / r, v / r, prev
    obs = sim.obs
    obs[O_KIND], obs[O_ACTIVE], obs[O_POS], obs[O_T_CLEAR] = KIND_STANDING, 1.0, x + gap, 1e9
    sa = shield_arrays(cfg, mu0)
    counters = np.zeros(N_COUNTERS)
    t, b, flag = shielded_command(s, obs, lo.track_array, lo.p, lo.adh, (sa, counters),
                                  proposal, 0.0)
    if flag & FLAG_EMERGENCY:
        return  # the shield said no command of the motor was safe: nothing was claimed
    m = cfg.mdp
    applied = min(max(t, m.torque_min_nm), m.torque_max_nm)
    if m.smoothing:
        from minerail.control.smoothing import smooth
        applied = smooth(prev, applied, m.smoothing_threshold_nm)
    after = s.copy()
    advance(after, lo.p, lo.adh, lo.track_array, applied, b, lo.n_sub, lo.dt)
    stop = _independent_stop(cfg, mu0, after, applied)
    assert stop <= x + gap - m.s_safe_m + 1e-3, (stop, x + gap - m.s_safe_m, flag)


def _drive(cfg, policy, steps, shielded):
    """An episode of ``policy(k)`` (torque at step k) on a clear track, optionally behind the
    shield. Returns (sim, shield, end code)."""
    sim = TaskSim(cfg, mu0=0.4)
    sim.reset(np.random.default_rng(0), "none")
    shield = Shield(sim)
    shield.reset()
    end = END_RUNNING
    for k in range(steps):
        torque, brake = policy(k), 0.0
        if shielded:
            torque, brake, _ = shield.filter(torque)
        _, _, end, _ = sim.step(torque, brake)
        if end != END_RUNNING:
            break
    return sim, shield, end


def test_reverse_running_is_prevented():
    """A policy that brakes to a stop and keeps commanding the lowest torque (which drives the
    ideal reversible motor backwards) runs no more than a hair backwards behind the shield;
    without the shield it ends 'reverse' or 'rollback'."""
    from minerail.control.task import EP_REV_DIST

    def policy(k):
        return 300.0 if k < 300 else -300.0

    sim, shield, end = _drive(CONFIGS["paper"], policy, 3000, True)
    assert end == END_RUNNING and sim.ep[EP_REV_DIST] < 0.01
    assert shield.summary()["shield_interventions"] > 0
    sim, _, end = _drive(CONFIGS["paper"], policy, 3000, False)
    assert sim.end_name(end) in ("reverse", "rollback")


def test_rolling_away_on_a_grade_is_prevented():
    """Standing on a 30 per mille climb with no torque rolls back; the shield holds it."""
    from minerail.control.task import EP_REV_DIST

    raw = load_raw("paper")
    raw["track"] = {"name": "climb", "sections": [
        {"length_m": 150.0, "speed_limit_mps": 2.83, "grade_permille": 30.0}]}
    cfg = from_mapping(raw)

    def policy(k):
        return 300.0 if k < 100 else 0.0

    sim, _, _ = _drive(cfg, policy, 2000, True)
    assert sim.ep[EP_REV_DIST] < 0.05
    sim, _, end = _drive(cfg, policy, 2000, False)
    assert sim.end_name(end) in ("reverse", "rollback")


def test_the_end_of_authority_is_the_overrun_line():
    cfg = CONFIGS["paper"]
    from minerail.control.shield import SH_DEST_AUTH
    sa = shield_arrays(cfg, 0.4)
    m = cfg.mdp
    assert sa[SH_DEST_AUTH] == pytest.approx(150.0 + min(m.dest_tolerance_m, m.overrun_m)
                                             - ShieldParams().margin_m)
