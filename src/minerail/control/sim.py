"""The task simulation: a backend, the task record, the obstacle and the episode
accumulators, reset and stepped together. The Gymnasium environment wraps it; the fused trainer
resets episodes through it and then runs its compiled loop on the same arrays."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from minerail.control import rewards as rw
from minerail.control import states as st
from minerail.control.task import (
    END_NAMES,
    EP_STATE,
    TaskSetup,
    new_episode,
    task_params,
    task_post,
    task_pre,
    task_reset,
    task_step,
)
from minerail.cosim.backend import Backend, BuiltinBackend
from minerail.errors import ConfigError
from minerail.physics.stepper import Locomotive
from minerail.records import build
from minerail.scenarios.obstacles import (
    KINDS,
    ScenarioParams,
    empty_obstacle,
    sample_scenario,
)

SCENARIO_KINDS = (*KINDS, "mixed")


class Command(NamedTuple):
    """One control step's command to an environment: ``action``, an element of its action space
    (the motor torque), together with ``brake_nm``, the hydraulic brake per axle (N m, >= 0;
    the vehicle applies at most ``vehicle.hydraulic_brake_max_nm``, built up at its rate, see
    docs/model.md section 3). ``env.step(Command(a, b))`` is ``env.step(a)`` with that brake
    for this step only; a plain action brakes with nothing. The shield, the classical
    controllers and :func:`~minerail.control.baselines.run_policy` step the env this way.
    Wrappers that leave the action alone (TimeLimit, OrderEnforcing, the env checker, the
    shield) pass it through unchanged; wrappers that transform the action (RescaleAction,
    ClipAction) take a plain action only, so to brake through them, transform the action
    yourself and step the env below them with a Command."""

    action: Any
    brake_nm: float = 0.0


class TaskSim:
    """One locomotive on one scenario.

    ``mu0`` fixes the friction for every episode (otherwise the scenario's random range, or
    ``adhesion.mu0``). ``backend`` replaces the built-in physics (see :mod:`minerail.cosim`)."""

    def __init__(self, cfg: TaskSetup, mu0: float | None = None, backend: Backend | None = None,
                 smoothing_threshold_nm: float | None = None):
        self.cfg = cfg
        self.fixed_mu0 = mu0
        self.task = task_params(cfg, smoothing_threshold_nm)
        self.loco = Locomotive.from_config(cfg, mu0)
        self.backend: Backend = backend if backend is not None else BuiltinBackend(self.loco)
        self.builtin = isinstance(self.backend, BuiltinBackend)
        self.control_dt_s = self.backend.control_dt_s
        self.obs = empty_obstacle()
        self.ep = new_episode()
        self.terms = np.zeros(rw.N_TERMS)
        self.scenario_kind = "none"
        self.mu0 = self.loco.mu0
        self.backend_counts_at_reset = (0, 0)
        self.time_s = 0.0
        self.position_m = 0.0
        self.speed_mps = 0.0

    FAULT_KEYS = ("crashes", "timeouts", "fmi_errors", "nonfinite", "implausible",
                  "reset_failures")

    def backend_counts(self) -> tuple[int, int]:
        """(faults, worker restarts) so far of an external backend; (0, 0) for the built-in."""
        stats = getattr(self.backend, "stats", None)
        if not stats:
            return 0, 0
        return sum(int(stats.get(k, 0)) for k in self.FAULT_KEYS), int(stats.get("restarts", 0))

    def backend_counts_this_episode(self) -> tuple[int, int]:
        now = self.backend_counts()
        then = self.backend_counts_at_reset
        return now[0] - then[0], now[1] - then[1]

    @property
    def destination_m(self) -> float:
        return float(self.task["destination_m"])

    def scenario_params(self, scenario: str | Mapping[str, Any] | None) -> tuple[ScenarioParams,
                                                                                  str | None]:
        if scenario is None:
            return self.cfg.scenario, None
        if isinstance(scenario, str):
            if scenario not in SCENARIO_KINDS:
                raise ConfigError(f"scenario {scenario!r} is not allowed; choose one of "
                                  f"{', '.join(SCENARIO_KINDS)}.")
            self.cfg.scenario.check_route(self.destination_m, scenario)
            return self.cfg.scenario, scenario
        if not isinstance(scenario, Mapping):
            raise ConfigError(f"scenario = {scenario!r} must be a kind "
                              f"({', '.join(SCENARIO_KINDS)}) or a table of [scenario] keys.")
        merged = {**self.cfg.raw.get("scenario", {}), **dict(scenario)}
        sp = build(ScenarioParams, merged, "scenario")
        sp.check_route(self.destination_m)
        return sp, None

    def reset(self, rng: np.random.Generator, scenario=None, mu0: float | None = None) -> int:
        """Draw a scenario from ``rng`` and restart the episode. Returns the state index."""
        sp, kind = self.scenario_params(scenario)
        obs, mu0_drawn, self.scenario_kind = sample_scenario(
            rng, sp, self.destination_m, self.cfg.adhesion.mu0, kind)
        if mu0 is None:
            mu0 = self.fixed_mu0 if self.fixed_mu0 is not None else mu0_drawn
        self.mu0 = float(mu0)
        m = self.cfg.mdp
        self.backend_counts_at_reset = self.backend_counts()
        self.backend.reset(m.initial_position_m, m.initial_speed_mps, self.mu0)
        if not self.builtin:  # the task's bookkeeping still reads the built-in state layout
            self.loco.reset(m.initial_position_m, m.initial_speed_mps)
        self.obs[:] = obs
        self.terms[:] = 0.0
        self.time_s, self.position_m, self.speed_mps = 0.0, m.initial_position_m, \
            m.initial_speed_mps
        return int(task_reset(self.loco.state, self.loco.track_array, self.obs, self.ep,
                              self.task))

    def step(self, torque_nm: float, brake_nm: float = 0.0) -> tuple[int, float, int, float]:
        """One control step. Returns (state index, reward, end code, torque applied)."""
        t = self.task
        if self.builtin:
            lo = self.loco
            state, reward, end, applied = task_step(
                lo.state, lo.p, lo.adh, lo.track_array, lo.n_sub, lo.dt, t, self.obs, self.ep,
                float(torque_nm), float(brake_nm), self.terms)
            self.time_s, self.position_m, self.speed_mps = lo.state[0], lo.state[1], lo.state[2]
        else:
            applied = task_pre(self.ep, t, float(torque_nm))
            v_record = self.speed_mps
            try:
                time_s, x, v, ok = self.backend.step(applied, float(brake_nm))
            except Exception:  # a crashed external simulator ends the episode as sim_error
                time_s, x, v, ok = self.time_s, self.position_m, self.speed_mps, False
            state, reward, end = task_post(
                time_s, x, v, v_record, ok, self.control_dt_s, applied, self.loco.track_array,
                0, self.obs, self.ep, t, self.terms)
            if ok:
                self.time_s, self.position_m, self.speed_mps = time_s, x, v
        return int(state), float(reward), int(end), float(applied)

    @property
    def state_name(self) -> str:
        return st.STATE_NAMES[int(self.ep[EP_STATE])]

    @staticmethod
    def end_name(code: int) -> str:
        return END_NAMES[code]

    def close(self) -> None:
        self.backend.close()
