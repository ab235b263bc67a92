"""The task simulation: a backend, the task record, the obstacle and the episode
accumulators, reset and stepped together. The Gymnasium environment wraps it; the fused trainer
resets episodes through it and then runs its compiled loop on the same arrays."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from minerail.control import rewards as rw
from minerail.control import states as st
from minerail.control.limits import permitted_speed
from minerail.control.task import (
    END_NAMES,
    EP_STATE,
    Outcome,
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
    O_ACTIVE,
    O_POS,
    ScenarioParams,
    empty_obstacle,
    sample_scenario,
)

SCENARIO_KINDS = (*KINDS, "mixed")
START_MODES = ("route", "spread")


def spread_start(rng: np.random.Generator, track, obstacle: np.ndarray, x_start: float,
                 destination_m: float, dest_tolerance_m: float, s_safe_m: float,
                 decel: float) -> tuple[float, float]:
    """A start drawn along the route (for training only, docs/learning.md section 10): the
    position uniform between ``x_start`` and the near edge of the arrival zone (and short of
    an obstacle standing on the track at reset by ``s_safe_m`` plus a metre), the speed uniform
    between 0 and :func:`permitted_speed` there. Two draws from ``rng``, always."""
    u_x, u_v = rng.random(), rng.random()
    x_hi = destination_m - dest_tolerance_m
    stop_at = np.inf
    if obstacle[O_ACTIVE] > 0.0:
        stop_at = float(obstacle[O_POS]) - s_safe_m - 1.0
        x_hi = min(x_hi, stop_at)
    if x_hi <= x_start:
        return x_start, 0.0
    x = x_start + u_x * (x_hi - x_start)
    return x, u_v * permitted_speed(track, x, destination_m, stop_at, decel)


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

    def reset(self, rng: np.random.Generator, scenario=None, mu0: float | None = None,
              start: str | tuple[float, float] | None = None, spread: float = 0.0) -> int:
        """Draw a scenario from ``rng`` and restart the episode. Returns the state index.

        ``start``: ``"route"`` (``mdp.initial_position_m`` and ``initial_speed_mps``, the
        task's start), ``"spread"`` (:func:`spread_start`, two more draws from ``rng`` after
        the scenario's) or a (position m, speed m/s) pair; None: ``"spread"`` with probability
        ``spread`` (one draw from ``rng`` before the scenario's when ``spread`` > 0), else
        ``"route"``."""
        if start is None:
            start = "route"
            if spread > 0.0 and rng.random() < spread:
                start = "spread"
        sp, kind = self.scenario_params(scenario)
        obs, mu0_drawn, self.scenario_kind = sample_scenario(
            rng, sp, self.destination_m, self.cfg.adhesion.mu0, kind)
        if mu0 is None:
            mu0 = self.fixed_mu0 if self.fixed_mu0 is not None else mu0_drawn
        self.mu0 = float(mu0)
        x0, v0 = self.start_of(start, rng, obs)
        self.backend_counts_at_reset = self.backend_counts()
        self.backend.reset(x0, v0, self.mu0)
        if not self.builtin:  # the task's bookkeeping still reads the built-in state layout
            self.loco.reset(x0, v0)
        self.obs[:] = obs
        self.terms[:] = 0.0
        self.time_s, self.position_m, self.speed_mps = 0.0, x0, v0
        return int(task_reset(self.loco.state, self.loco.track_array, self.obs, self.ep,
                              self.task))

    def start_of(self, start, rng: np.random.Generator, obstacle: np.ndarray
                 ) -> tuple[float, float]:
        """(position, speed) of a reset's ``start`` (see :meth:`reset`), checked."""
        m = self.cfg.mdp
        if not (isinstance(start, str) and start == "route") and not self.builtin:
            # an FMU's start is checked against the task's reset when the config loads
            # (BackendParams.check_start); another start could fail inside the FMU's reset
            raise ConfigError(f"start = {start!r}: starts other than 'route' need the built-in "
                              "physics (backend.kind = 'builtin').")
        if isinstance(start, str):
            if start == "route":
                return float(m.initial_position_m), float(m.initial_speed_mps)
            if start == "spread":
                return spread_start(rng, self.loco.track_array, obstacle, m.initial_position_m,
                                    self.destination_m, m.dest_tolerance_m, m.s_safe_m,
                                    m.plan_decel_mps2)
            raise ConfigError(f"start = {start!r} is not allowed; choose one of "
                              f"{', '.join(START_MODES)} or a (position_m, speed_mps) pair.")
        try:
            x0, v0 = (float(v) for v in start)
        except (TypeError, ValueError):
            raise ConfigError(f"start = {start!r} must be one of {', '.join(START_MODES)} or "
                              "a (position_m, speed_mps) pair of numbers.") from None
        track = self.loco.track_array
        lo, hi = float(track["start"][0]), float(track["end"][-1])
        if not (lo <= x0 <= hi) or not abs(v0) <= 20.0:
            raise ConfigError(f"start = ({x0}, {v0}): the position must lie on the track "
                              f"[{lo}, {hi}] m and the speed within [-20, 20] m/s.")
        return x0, v0

    def step(self, torque_nm: float, brake_nm: float = 0.0) -> tuple[int, float, int, float]:
        """One control step. Returns (state index, reward, end code, torque applied)."""
        t = self.task
        if self.builtin:
            lo = self.loco
            state, reward, end, applied = task_step(
                (lo.state, lo.adh, self.obs, self.ep, self.terms), lo.p, lo.track_array,
                lo.n_sub, lo.dt, t, float(torque_nm), float(brake_nm))
            self.time_s, self.position_m, self.speed_mps = lo.state[0], lo.state[1], lo.state[2]
        else:
            applied = task_pre(self.ep, t, float(torque_nm))
            v_record = self.speed_mps
            try:
                time_s, x, v, ok = self.backend.step(applied, float(brake_nm))
            except Exception:  # a crashed external simulator ends the episode as sim_error
                time_s, x, v, ok = self.time_s, self.position_m, self.speed_mps, False
            state, reward, end = task_post(
                Outcome(time_s, x, v, v_record, ok, self.control_dt_s, applied, 0),
                self.loco.track_array, t, (self.obs, self.ep, self.terms))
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
