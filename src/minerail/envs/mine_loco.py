"""The paper's control problem as a Gymnasium environment: glue around ``control.sim.TaskSim``.

The physics, the 16-state classifier, the reward, smoothing and the episode ends all live in the
compiled task step (:mod:`minerail.control.task`); this module only maps actions to torques,
encodes observations, fills ``info`` and draws frames.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from minerail.config import Config, resolve
from minerail.control import rewards as rw
from minerail.control import states as st
from minerail.control.ends import END_NAMES, END_RUNNING, END_TIME_LIMIT
from minerail.control.limits import GRID_FLOOR, GRID_HALF_EVEN, ActionGrid
from minerail.control.sim import Command, TaskSim
from minerail.control.task import (
    COST_STEP_FIELDS,
    EP_COST_STEP,
    EP_END,
    EP_LAST_GAP,
    EP_MIN_GAP,
    EP_PREV_TORQUE,
    EP_STEP,
)
from minerail.envs import features as ft
from minerail.errors import ConfigError
from minerail.physics.dynamics import S_SLIDE, S_SPIN
from minerail.physics.params import AdhesionParams
from minerail.records import check_value

if TYPE_CHECKING:
    import numpy.typing as npt

    from minerail.cosim.backend import Backend
    from minerail.envs.render import Renderer

    #: an observation: a state index (``observation="paper"``) or the float32 feature vector
    Observation = int | npt.NDArray[np.float32]

OBSERVATION_MODES = ("paper", "continuous")
ACTION_MODES = ("paper", "continuous", "an integer grid step in Nm")
_MU0_META = {f.name: f for f in dataclasses.fields(AdhesionParams)}["mu0"].metadata
_BOOLS = (bool, np.bool_)
_COST_STEP_IDX = list(COST_STEP_FIELDS)
_REALS = (int, float, np.integer, np.floating)


def check_mu0(mu0: Any, where: str = "mu0") -> float:
    """``mu0`` validated against ``adhesion.mu0``'s range."""
    return cast(float, check_value(where, mu0, _MU0_META, float))


def reset_options(options: Mapping[str, Any] | None, extra: tuple[str, ...] = ()
                  ) -> tuple[Any, float | None]:
    """(scenario, mu0) of a reset's ``options`` (either None when absent), checked; the keys in
    ``extra`` are also allowed (and left to the caller)."""
    if not options:
        return None, None
    allowed = ("scenario", "mu0", *extra)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"unknown reset option {unknown[0]!r}; allowed options are: "
                          f"{', '.join(allowed)}.")
    mu0 = options.get("mu0")
    if mu0 is not None:
        mu0 = check_mu0(mu0, "options['mu0']")
    return options.get("scenario"), mu0


def check_start_spread(value: Any) -> float:
    """``start_spread`` checked: a number in [0, 1]."""
    if isinstance(value, bool) or not isinstance(
            value, int | float | np.integer | np.floating) or not 0.0 <= float(value) <= 1.0:
        raise ConfigError(f"start_spread = {value!r} must be a number in [0, 1] (the share of "
                          "episodes started along the route).")
    return float(value)


def episode_steps(cfg: Config) -> int:
    """Control steps in the run time ``mdp.run_time_s`` (the registration's time limit)."""
    dt = cfg.integrator.dt_control_s
    return max(1, math.ceil(cfg.mdp.run_time_s / dt - 1e-9))


class MineLocoEnv(gym.Env):
    """A CTY1.5/6 mining electric locomotive driven by axle torque along a mine roadway.

    ## Description

    The control problem of Li et al., "When Mining Electric Locomotives Meet Reinforcement
    Learning" (section III): drive a 1.5 t battery locomotive from the start of the route to the
    destination (paper route: 50 m straight, 50 m curve of radius 220.48 m, 50 m straight),
    keeping to the speed limits (2.83 m/s straight, 1.42 m/s curve), stopping short of sudden
    obstacles and leading vehicles, and stopping at the destination. Each step lasts 10 ms and
    integrates ten 1 ms substeps of the wheel-rail model (Polach adhesion, spin and slide).

    ## Action Space

    - ``action="paper"``: ``Discrete(601)``; action ``i`` is the torque
      ``torque_min_nm + i * torque_step_nm`` per axle, -300 ... 300 Nm in 1 Nm steps.
    - ``action=<step>`` (a number of Nm, e.g. ``10``): the same range on a coarser grid,
      ``Discrete(600 / step + 1)``.
    - ``action="continuous"``: ``Box(-1, 1, (1,), float32)``, mapped affinely onto
      [torque_min_nm, torque_max_nm] (-1 -> -300 Nm, 0 -> 0 Nm, 1 -> 300 Nm). Wrap with
      ``gymnasium.wrappers.RescaleAction(env, np.float32(-300), np.float32(300))`` to act in
      Nm directly.

    ``step(Command(action, brake_nm))`` (``minerail.control.sim.Command``) steps with the
    action and a hydraulic brake command of ``brake_nm`` per axle (N m, >= 0) for that step; a
    plain action applies no hydraulic brake (an action-transforming wrapper such as
    ``RescaleAction`` takes plain actions only: see ``Command``). The grid is public as
    ``grid`` (a :class:`~minerail.control.limits.ActionGrid`) and, read from it,
    ``torque_min_nm``, ``torque_max_nm``, ``torque_step_nm`` and ``n_actions``.

    A positive torque drives, a negative one brakes electrically (and, held at standstill,
    reverses). With smoothing on (default), the applied torque moves from the previous one
    toward the proposal by at most ``smoothing_threshold_nm`` (20 Nm) per step; on a grid the
    threshold is snapped down to a multiple of the step (at least one step) so that applied
    torques stay on the grid.
    ``info["torque_nm"]`` and ``info["action_applied"]`` report what was applied.

    ## Observation Space

    - ``observation="paper"``: ``Discrete(16)``, the index of the state of paper Table 3 (names
      in ``minerail.control.states.STATE_NAMES``; thresholds and priority in docs/mdp.md).
    - ``observation="continuous"``: ``Box(low, high, (10,), float32)`` with the features of
      ``minerail.envs.features.FEATURE_NAMES``: position, speed, current limit, next different
      limit and the distance to it, gap to and speed of the obstacle ahead (gap clipped to the
      route length), an obstacle-present flag, distance to the destination, previous torque.

    ## Rewards

    The sum of named terms (``info["terms"]``, coefficients in ``[reward]``, names in
    ``minerail.control.rewards.TERM_NAMES``). ``minerail/MineLoco-v2`` (``[mdp] reading =
    "objective"``, the default): what the mine pays for, ``time`` (1 per second),
    ``overspeed`` (per second over a limit, either direction: 20 per m/s of excess plus 10,
    reached linearly over the first 0.05 m/s of excess) and ``terminal`` (arrival bonus 10
    less 10 per metre of stopping error; a failure costs 1000 plus its
    severity, the kinetic energy at a collision or an overrun, the distance run backwards at a
    rollback or reverse end, plus the run time it leaves unused), and ``shaping``, the
    potential-based F = Phi(s') - Phi(s) with Phi(terminal) = 0, Phi = -40 |v_target - v| -
    1 x metres to go, which telescopes: it sums to -Phi(s_0) over any terminated episode.
    ``minerail/MineLoco-v0`` (``reading = "mine"``): the paper's eq. 7 per-state ``speed``
    term, ``overspeed``, ``gap``, ``terminal``, ``progress``, ``time`` and ``reverse``, the first
    5 steps earning 0 (paper Algorithm 2); ``reading = "paper-literal"`` (preset
    ``paper-literal``) the first implementation's reading. Tables in docs/mdp.md.

    ``info["cost"]`` is the step's safety cost (Safety-Gymnasium's convention), the sum of
    ``info["cost_terms"]`` (``minerail.control.rewards.COST_NAMES``): ``overspeed`` (m/s over
    the limit x seconds), ``intrusion`` (metres closed on the obstacle inside s_safe),
    ``collision`` and ``overrun`` (1 at that end). Every reading reports it.

    ## Starting State

    At rest at position 0 (``[mdp] initial_position_m``, ``initial_speed_mps``), torque 0. Each
    reset draws the episode's scenario from the env's generator: an obstacle family (``sudden``
    obstacle 5 m ahead at a random time, ``leading`` vehicle, ``standing`` obstacle, ``none``;
    or ``mixed``) with its random times and positions, and mu0 when ``[scenario] mu0_min``,
    ``mu0_max`` are set. ``reset(options={"scenario": kind or {key: value}, "mu0": x})`` fixes
    them for evaluation. ``options={"start": "spread"}`` starts the episode along the route
    instead, at a random position short of the arrival zone and a random speed below the
    braking curves there (a training aid, docs/learning.md section 10);
    ``{"start": (position_m, speed_mps)}`` starts it where given; ``"route"`` at the start.
    Without the option, ``start_spread`` (default 0) is the share of episodes started along
    the route (one draw from the env's generator before the scenario's, when above 0).

    ## Episode End

    Terminated: the destination is reached (within ``dest_tolerance_m`` and stopped), the
    locomotive rolls back behind ``rollback_m`` (-0.05 m), it hits the obstacle (gap <= 0), it
    runs more than ``overrun_m`` past the destination (``overrun``), it has travelled more than
    ``reverse_end_m`` backwards (``reverse``), or the simulator fails (non-finite state, or an
    external backend's error); the last two ends do not exist in the ``paper-literal`` reading.
    ``info["end_reason"]`` names it. Truncated: the run time ``[mdp] run_time_s`` (paper: 150 s =
    15000 steps; paper-45s: 4500), which ``gymnasium.make`` and ``gymnasium.make_vec`` apply
    for each config (``env.spec.max_episode_steps``); ``info["end_reason"]`` is then
    ``"truncated"``, and ``step`` raises until the next ``reset``, as after a termination.

    ## Arguments

    ```python
    import gymnasium as gym
    import minerail
    env = gym.make("minerail/MineLoco-v2", config="paper", mu0=None, observation="paper",
                   action="paper", render_mode=None, render_every=1, smoothing=None,
                   smoothing_threshold_nm=None, backend=None, start_spread=0.0,
                   time_limit_steps=None)
    ```

    - ``config``: a preset name (``paper``, ``paper-45s``, ``clear``, ...), a TOML path or a
      ``minerail.config.Config``.
    - ``mu0``: fix the friction for every episode (default: the scenario's range or
      ``adhesion.mu0``).
    - ``observation``, ``action``: see above. ``render_mode``: ``None`` or ``"rgb_array"``;
      ``render_every=k``: a new frame every k control steps (``minerail.envs.render``).
    - ``smoothing`` (bool), ``smoothing_threshold_nm``: override ``[mdp]``.
    - ``backend``: a ``minerail.cosim.backend.Backend`` replacing the built-in physics
      (default: the config's ``[backend]``, else the built-in model).
    - ``time_limit_steps``: the truncation in control steps (default: the config's run time).

    ## Version History

    - v2: the objective also prices the time over a limit: 10 per second once the excess
      reaches 0.05 m/s, rising linearly from 0 at the limit (``reward.overspeed_cost_per_s``,
      ``reward.overspeed_ramp_mps``), so that a learner holding the limits pays for every
      second it spends over them, not only for the few hundredths of a m/s of excess.
    - v1: the objective reading is the default: a return of what the mine pays for (time,
      overspeed as a continuous cost of the excess, the arrival, failures priced by severity)
      plus a potential-based shaping term, and a safety ``cost`` in ``info``; the time limit
      is each config's run time, and a truncation reports ``end_reason == "truncated"``.
    - v0: the paper's reward eq. 7 as first built (the ``mine`` reading: per-state speed
      terms, flat failure penalties); a config's ``paper-literal`` reading is kept. Still
      registered, with the v1 time limits, ``end_reason`` and ``cost``. v1 is still
      registered too (the v2 env on :func:`v1_config`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}
    STATE_NAMES = st.STATE_NAMES  # observation="paper": obs -> name
    FEATURE_NAMES = ft.FEATURE_NAMES  # observation="continuous": the vector's entries

    def __init__(
        self,
        config: str | Path | Config | None = "paper",
        mu0: float | None = None,
        observation: str = "paper",
        action: str | int | float = "paper",
        render_mode: str | None = None,
        smoothing: bool | None = None,
        smoothing_threshold_nm: float | None = None,
        backend: Backend | None = None,
        start_spread: float = 0.0,
        time_limit_steps: int | None = None,
        render_every: int = 1,
    ):
        from minerail.envs.render import check_render_every

        self.render_every = check_render_every(render_every)
        cfg = resolve(config)
        self.start_spread = check_start_spread(start_spread)
        if self.start_spread > 0.0 and (backend is not None or cfg.backend.kind != "builtin"):
            raise ConfigError("start_spread > 0 needs the built-in physics (backend.kind = "
                              "'builtin'): an external backend starts where the task does.")
        if observation not in OBSERVATION_MODES:
            raise ConfigError(f"observation = {observation!r} is not allowed; choose one of "
                              f"{', '.join(map(repr, OBSERVATION_MODES))}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode = {render_mode!r} is not allowed; choose None or "
                              "'rgb_array'.")
        if mu0 is not None:
            mu0 = check_mu0(mu0)
        overrides: dict[str, Any] = {}
        if smoothing is not None:
            overrides["mdp.smoothing"] = check_value("smoothing", smoothing, {}, bool)
        if smoothing_threshold_nm is not None:
            overrides["mdp.smoothing_threshold_nm"] = smoothing_threshold_nm
        self.continuous_action = action == "continuous"
        if not self.continuous_action and action != "paper":
            if isinstance(action, bool) or not isinstance(action, int | float):
                raise ConfigError(f"action = {action!r} is not allowed; choose 'paper', "
                                  "'continuous' or a grid step in Nm (a positive number).")
            overrides["mdp.torque_step_nm"] = float(action)
        if overrides:
            cfg = cfg.replace(**overrides)  # validated like --set
        m = cfg.mdp
        self._discrete_action = not self.continuous_action
        self._grid = grid = m.grid
        self._tmin, self._tmax, self._tstep = grid.min_nm, grid.max_nm, grid.step_nm
        self._n_actions = grid.n
        if self._discrete_action and m.smoothing:
            thr = m.smoothing_threshold_nm
            # the threshold in whole steps (at least one), on the grid of the steps from 0 Nm
            steps = ActionGrid(0.0, thr, self._tstep).index(thr, GRID_FLOOR)
            snapped = max(1, steps) * self._tstep
            zero = -self._tmin / self._tstep
            if abs(zero - round(zero)) > 1e-9:
                raise ConfigError(
                    f"torque grid step {self._tstep:g} Nm must divide mdp.torque_min_nm = "
                    f"{self._tmin:g} when smoothing is on, so that the initial torque 0 Nm and "
                    "every smoothed torque lie on the grid.")
            if snapped != thr:
                cfg = cfg.replace(**{"mdp.smoothing_threshold_nm": snapped})
        self.cfg = cfg
        self.observation_mode = observation
        self.action_mode = action
        self.render_mode = render_mode
        if backend is None:
            from minerail.cosim.backend import backend_from_config

            backend = backend_from_config(cfg)
        self.sim = TaskSim(cfg, mu0=mu0, backend=backend)
        if time_limit_steps is None:
            self.max_episode_steps = episode_steps(cfg)
        elif isinstance(time_limit_steps, bool) or not isinstance(
                time_limit_steps, int | np.integer) or time_limit_steps < 1:
            raise ConfigError(f"time_limit_steps = {time_limit_steps!r} must be a positive "
                              "integer (control steps) or None (the config's run time).")
        else:
            self.max_episode_steps = int(time_limit_steps)
        dt = self.sim.control_dt_s
        if abs(dt - 0.01) > 1e-12:
            self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / dt))}

        if self._discrete_action:
            self.action_space = spaces.Discrete(self._n_actions)
        else:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        if observation == "paper":
            self.observation_space = spaces.Discrete(st.N_STATES)
        else:
            lo, hi = ft.feature_bounds(cfg)
            self._flo, self._fhi = lo, hi
            self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self._continuous_obs = observation == "continuous"
        self._spin_state = self.sim.loco.state if self.sim.builtin else None
        self._renderer: Renderer | None = None
        self._trace: list[tuple[float, float]] = []
        self._last = (0, END_NAMES[0], 0.0)

    # --- the action grid, read-only --------------------------------------------------------------
    @property
    def grid(self) -> ActionGrid:
        """The torque grid of the discrete actions (``mdp``'s, with the step ``action``); its
        range is the continuous action's too."""
        return self._grid

    @property
    def torque_min_nm(self) -> float:
        """The torque of action 0 (or of -1, continuous), N m per axle: ``mdp.torque_min_nm``."""
        return self._tmin

    @property
    def torque_max_nm(self) -> float:
        """The torque of the last action (or of 1, continuous): ``mdp.torque_max_nm``."""
        return self._tmax

    @property
    def torque_step_nm(self) -> float:
        """The grid step of the discrete actions (``mdp.torque_step_nm``, or ``action``)."""
        return self._tstep

    @property
    def n_actions(self) -> int:
        """The number of grid torques from ``torque_min_nm`` to ``torque_max_nm``."""
        return self._n_actions

    @property
    def continuous_observation(self) -> bool:
        """True for ``observation="continuous"`` (the feature vector)."""
        return self._continuous_obs

    @property
    def feature_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 bounds of the feature vector (``observation="continuous"``)."""
        if not self._continuous_obs:
            raise AttributeError("feature_bounds: the env observes the paper's states; make it "
                                 "with observation='continuous'.")
        return self._flo, self._fhi

    # --- actions -------------------------------------------------------------------------------
    def torque_of(self, action: Any) -> float:
        """The torque (Nm per axle) an action proposes; raises ValueError outside the space."""
        if self._discrete_action:
            i = action
            if i.__class__ is not int and not isinstance(i, np.integer):
                if isinstance(i, np.ndarray) and i.shape == () and i.dtype.kind in "iu":
                    i = int(i)
                else:
                    raise ValueError(f"action {action!r} is not in {self.action_space}: give an "
                                     f"integer in [0, {self._n_actions - 1}].")
            if i < 0 or i >= self._n_actions:
                raise ValueError(f"action {action!r} is outside {self.action_space}: allowed "
                                 f"integers 0 to {self._n_actions - 1} (torque "
                                 f"{self._tmin:g} + i * {self._tstep:g} Nm).")
            torque: float = self._tmin + i * self._tstep
            return torque
        if action.__class__ is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
            u = action.item(0)
        else:  # one real number: shape (1,) (or a bare number, what action_of returns)
            if isinstance(action, bool | np.bool_):
                a = None
            elif isinstance(action, int | float | np.integer | np.floating):
                a = np.asarray([action])
            else:
                a = np.asarray(action) if isinstance(action, np.ndarray | list | tuple) else None
            if a is None or a.shape != (1,) or a.dtype.kind not in "fiu":
                raise ValueError(f"action {action!r} must be one real number (an array of "
                                 f"shape (1,)) for {self.action_space}.")
            u = float(a.item(0))
        if not (-1.0 - 1e-6 <= u <= 1.0 + 1e-6):  # also rejects nan
            raise ValueError(f"action {action!r} is outside {self.action_space}: allowed "
                             "[-1, 1], mapped onto "
                             f"[{self._tmin:g}, {self._tmax:g}] Nm.")
        u = min(max(u, -1.0), 1.0)
        return self._tmin + 0.5 * (u + 1.0) * (self._tmax - self._tmin)

    def action_of(self, torque_nm: float) -> int | float:
        """The action (grid index, or normalised value) for a torque on the action space."""
        if self._discrete_action:  # the nearest grid torque, halves to even; not clamped
            return self._grid.index(torque_nm, GRID_HALF_EVEN)
        return 2.0 * (torque_nm - self._tmin) / (self._tmax - self._tmin) - 1.0

    @staticmethod
    def brake_of(brake_nm: Any) -> float:
        """The hydraulic brake command of a :class:`Command`, checked: a real number >= 0 (N m
        per axle); raises ValueError otherwise."""
        if brake_nm.__class__ is float and brake_nm >= 0.0:  # the common case, fast
            brake: float = brake_nm
            return brake
        if isinstance(brake_nm, _BOOLS) or not isinstance(brake_nm, _REALS) or not (
                brake_nm >= 0.0):
            raise ValueError(f"Command.brake_nm = {brake_nm!r} must be a real number >= 0 "
                             "(the hydraulic brake per axle in N m; the vehicle applies at "
                             "most vehicle.hydraulic_brake_max_nm).")
        return float(brake_nm)

    # --- the API -------------------------------------------------------------------------------
    _needs_reset = True  # until a reset succeeds (Gymnasium API: reset before step)

    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
              ) -> tuple[Observation, dict[str, Any]]:
        self._needs_reset = True  # cleared when this reset succeeds
        super().reset(seed=seed)
        scenario, mu0 = reset_options(options, ("start",))
        state = self.sim.reset(self.np_random, scenario, mu0, (options or {}).get("start"),
                               self.start_spread)
        self._last = (state, END_NAMES[0], 0.0)
        if self.render_mode is not None:
            self._trace = [(self.sim.position_m, self.sim.speed_mps)]
        self._needs_reset = False
        return self._observe(state), self._info(state, 0, 0.0)

    def step(self, action: Any) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        if self._needs_reset or self.sim.ep[EP_END].item() != END_RUNNING:
            raise RuntimeError("step() " + ("before reset()" if self._needs_reset else
                               f"after the episode ended ({END_NAMES[int(self.sim.ep[EP_END])]})")
                               + ": call reset() to start an episode.")
        if action.__class__ is Command:
            torque = self.torque_of(action.action)
            brake = self.brake_of(action.brake_nm)
        else:
            torque = self.torque_of(action)
            brake = 0.0
        state, reward, end, applied = self.sim.step(torque, brake)
        terminated = end != END_RUNNING
        truncated = not terminated and self.sim.ep[EP_STEP].item() >= self.max_episode_steps
        if truncated:  # the run time: the episode ends here too (step() now raises)
            end = END_TIME_LIMIT
            self.sim.ep[EP_END] = END_TIME_LIMIT
        if self.render_mode is not None:
            self._trace.append((self.sim.position_m, self.sim.speed_mps))
            self._last = (state, END_NAMES[end], applied)
        obs = ft.features(self.sim.position_m, self.sim.speed_mps, self.sim.loco.track_array,
                          self.sim.obs, self.sim.ep, self.sim.destination_m, self._flo,
                          self._fhi) if self._continuous_obs else state
        return obs, reward, terminated, truncated, self._info(state, end, applied)

    def _observe(self, state: int) -> Observation:
        if self._continuous_obs:
            s = self.sim
            obs: npt.NDArray[np.float32] = ft.features(
                s.position_m, s.speed_mps, s.loco.track_array, s.obs, s.ep, s.destination_m,
                self._flo, self._fhi)
            return obs
        return state

    def _info(self, state: int, end: int, applied: float) -> dict[str, Any]:
        # .item() and .tolist() hand out Python scalars: fast, and nothing shares the arrays
        s = self.sim
        ep = s.ep
        t = s.terms.tolist()
        sp = self._spin_state
        return {
            "state": state,
            "state_name": st.STATE_NAMES[state],
            "terms": dict(zip(rw.TERM_NAMES, t, strict=True)),
            "torque_nm": applied,
            "action_applied": (self._grid.index(applied, GRID_HALF_EVEN)
                               if self._discrete_action else self.action_of(applied)),
            "gap_m": ep[EP_LAST_GAP].item(),
            "min_gap_m": ep[EP_MIN_GAP].item(),
            "spin": sp is not None and sp.item(S_SPIN) > 0.0,
            "slide": sp is not None and sp.item(S_SLIDE) > 0.0,
            "end_reason": END_NAMES[end],
            "time_s": float(s.time_s),
            "position_m": float(s.position_m),
            "speed_mps": float(s.speed_mps),
            "mu0": s.mu0,
            "scenario": s.scenario_kind,
            "cost": ep[EP_COST_STEP].item(),
            "cost_terms": dict(zip(rw.COST_NAMES, ep[_COST_STEP_IDX].item(), strict=True)),
        }

    @property
    def previous_torque_nm(self) -> float:
        torque: float = self.sim.ep[EP_PREV_TORQUE].item()
        return torque

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'.")
            return None
        if self._renderer is None:
            from minerail.envs.render import Renderer

            self._renderer = Renderer(self.cfg, self.render_every)
        state, end_name, applied = self._last
        return self._renderer.frame_every(self.sim, self._trace, st.STATE_NAMES[state], end_name,
                                    applied)

    def close(self) -> None:
        self._renderer = None
        self.sim.close()

    def __getstate__(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d["_renderer"] = None  # fonts and cached images are rebuilt on demand
        return d

    def __setstate__(self, d: dict[str, Any]) -> None:
        self.__dict__.update(d)
        if self.sim.builtin:
            self._spin_state = self.sim.loco.state




def v0_config(config: str | Path | Config | None = "paper") -> Config:
    """The config as ``minerail/MineLoco-v0`` reads it: the ``objective`` reading (v1's) is
    replaced by the ``mine`` reading the env had before v1; the other readings stay."""
    cfg = resolve(config)
    if cfg.mdp.reading == "objective":
        cfg = cfg.replace(**{"mdp.reading": "mine"})
    return cfg


def make_env_v0(config: str | Path | Config | None = "paper", **kwargs: Any) -> gym.Env:
    """``minerail/MineLoco-v0``'s entry point: :func:`make_env` on :func:`v0_config`."""
    return make_env(config=v0_config(config), **kwargs)


def v1_config(config: str | Path | Config | None = "paper") -> Config:
    """The config as ``minerail/MineLoco-v1`` reads it: the ``objective`` reading without the
    price per second over a limit (``reward.overspeed_cost_per_s = 0``, the ramp at v1's
    0.01 m/s), as v1 was built; the eq. 7 readings stay."""
    cfg = resolve(config)
    if cfg.mdp.reading == "objective":
        cfg = cfg.replace(**{"reward.overspeed_cost_per_s": 0.0,
                             "reward.overspeed_ramp_mps": 0.01})
    return cfg


def make_env_v1(config: str | Path | Config | None = "paper", **kwargs: Any) -> gym.Env:
    """``minerail/MineLoco-v1``'s entry point: :func:`make_env` on :func:`v1_config`."""
    return make_env(config=v1_config(config), **kwargs)


def make_env(time_limit_steps: int | None = None, **kwargs: Any) -> gym.Env:
    """The registered entry point: a :class:`MineLocoEnv` in a ``TimeLimit`` of its own run
    time (``time_limit_steps``, default the config's ``[mdp] run_time_s``), so that
    ``gymnasium.make(id, config=...)`` truncates where the config says and ``env.spec`` reports
    that limit. The env truncates itself at the same step (``info["end_reason"] ==
    "truncated"``; a further ``step`` raises)."""
    env = MineLocoEnv(time_limit_steps=time_limit_steps, **kwargs)
    return gym.wrappers.TimeLimit(env, env.max_episode_steps)
