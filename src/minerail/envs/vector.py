"""N locomotives stepped together: a native Gymnasium ``VectorEnv`` on the batched physics.

``gymnasium.make_vec("minerail/MineLoco-v2", num_envs=N)`` builds :class:`MineLocoVectorEnv`
(the id's ``vector_entry_point``); :func:`minerail.envs.make_vec` does the same with the time
limit taken from the config's run time, as :func:`minerail.envs.make` does for one env.

Each lane is one :class:`~minerail.envs.mine_loco.MineLocoEnv`'s task: its own
:class:`~minerail.control.sim.TaskSim` draws the lane's scenarios from the lane's own generator
(seeded ``seed + i`` by ``reset(seed=seed)``, as Gymnasium's ``SyncVectorEnv`` seeds its
sub-environments), and one compiled call per step runs every lane's smoothing, physics
(:func:`~minerail.physics.dynamics.integrate_rows`, vectorised across lanes and byte for byte
:func:`~minerail.physics.dynamics.advance` on each), obstacle, state, reward and episode end
(:func:`~minerail.control.task.task_pre` and :func:`~minerail.control.task.task_post`, the
single env's own). So lane ``i`` gives exactly the observations, rewards and ends of a single
``MineLocoEnv`` reset with seed ``seed + i`` and fed the same actions (tested).

Autoreset follows Gymnasium 1.x: ``autoreset_mode="next_step"`` (default; the step after an
episode ended resets that lane, ignores its action and returns reward 0),
``"same_step"`` (the lane is reset in the step that ended it; the final observation is in
``info["final_obs"]``) or ``"disabled"`` (reset lanes with ``reset(options={"reset_mask":
mask})``).

``info`` is lean by default: ``end_reason``, the episode end of each lane as a string array
(``running``, ``destination``, ..., ``truncated`` at the time limit: the names of
:data:`~minerail.control.task.END_LABELS`), and ``end_code``, the same as int codes (indices
into it). ``cost`` (each lane's safety cost of the step, Safety-Gymnasium's convention) is always
there. ``info="full"`` adds per lane the cost terms (``cost_terms``, an array (N, 4) with
``cost_names``), the reward terms (``terms``: an array (N, terms) with
``term_names``), time, position, speed, applied torque, gap, state and mu0, as arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numba as nb
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.lib.recfunctions import structured_to_unstructured

from minerail.config import Config, resolve
from minerail.control import rewards as rw
from minerail.control.ends import END_LABELS, END_RUNNING, END_TIME_LIMIT
from minerail.control.limits import (
    ACTION_GRID_DTYPE,
    GRID_FLOOR,
    continuous_action,
    grid_action,
)
from minerail.control.shield import (
    N_COUNTERS,
    ShieldParams,
    counters_dict,
    reset_counters,
    shield_arrays,
    shielded_command,
)
from minerail.control.task import (
    COST_STEP_FIELDS,
    EP_LAST_GAP,
    EPISODE_DTYPE,
    Outcome,
    task_post,
    task_pre,
)
from minerail.envs.features import N_FEATURES, features
from minerail.envs.mine_loco import (
    MineLocoEnv,
    check_start_spread,
    episode_steps,
    reset_options,
)
from minerail.errors import ConfigError
from minerail.physics.dynamics import S_SEC, S_T, S_V, S_X, integrate_rows, lane_scratch

if TYPE_CHECKING:
    import numpy.typing as npt

    from minerail.control.sim import TaskSim

INFO_MODES = ("lean", "full")
_AUTORESET = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP,
              "disabled": AutoresetMode.DISABLED}
MAX_ENVS = 65536
_END_STRINGS = np.array(END_LABELS)


# What lanes_step takes besides the physics' and the task's bundles: records (structured
# arrays: a 0-d one for the settings, one record per lane for the lanes' commands and results)
# and plain tuples of arrays, which a compiled call types in C (a NamedTuple costs about a
# microsecond of Python at each call).

LANES_PARAMS_DTYPE = np.dtype([
    ("n_sub", np.int64),  # physics substeps per control step
    ("dt", np.float64),  # the substep (s)
    ("max_steps", np.int64),  # the truncation, in control steps
    ("repeat", np.int64),  # control steps per action (action_repeat)
    ("continuous", np.bool_),  # the continuous observation: fill the feature rows
    ("shield_on", np.bool_),  # every control step through the lane's shield
    ("destination_m", np.float64),
    ("feature_lo", np.float32, (N_FEATURES,)),  # the features' bounds (envs.features)
    ("feature_hi", np.float32, (N_FEATURES,)),
    ("grid", ACTION_GRID_DTYPE),  # the action space's torques (ActionGrid.record)
], align=True)
"""The settings of :func:`lanes_step` shared by every lane, one record (a 0-d array)."""

LANE_DTYPE = np.dtype([
    ("torque", np.float64),  # the action's torque (Nm)
    ("brake", np.float64),  # the hydraulic brake the shield asked for (Nm; 0 without it)
    ("applied", np.float64),  # the torque applied at the last control step (Nm)
    ("v_record", np.float64),  # scratch: the speed before the control step
    ("ok", np.bool_),  # scratch: the physics' success flag of the control step
    ("state", np.int64),  # the paper's state after the step
    ("reward", np.float64),  # the step's reward, summed over the action repeat
    ("end", np.int64),  # the episode end code (minerail.control.ends)
    ("step", np.int64),  # control steps taken in the episode
], align=True)
"""A lane's command, results and scratch in :func:`lanes_step` (one record per lane)."""

# lanes_step's per-lane state rows (row k: lane k), in this order: the physics states (N,
# N_STATE), the adhesion rows (ADHESION_DTYPE), the obstacles (N, N_OBS), the episode
# accumulators (EPISODE_DTYPE), the reward terms (N, N_TERMS), the feature rows (N,
# N_FEATURES; float32), the shield's arrays and its counters (N, N_COUNTERS).
LaneRows = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                 np.ndarray, np.ndarray]


@nb.njit(cache=True, inline="always")
def _on_action_space(torque: float, grid: Any) -> float:
    """The torque the env applies for the action the shield wrapper would send for
    ``torque``: the grid torque below it, or the continuous action just below it (float32).
    ``grid``: a record of :data:`~minerail.control.limits.ACTION_GRID_DTYPE`
    (:meth:`~minerail.control.limits.ActionGrid.record`)."""
    grid_min: float = grid.grid_min
    grid_step: float = grid.grid_step
    grid_max: float = grid.grid_max
    if grid.discrete:
        # numba's register_jitable leaves grid_action untyped (Any), and this body is compiled
        return grid_min + grid_action(  # type: ignore[no-any-return]
            torque, grid_min, grid_step, grid.n, GRID_FLOOR) * grid_step
    span = grid_max - grid_min
    u: float = continuous_action(torque, grid_min, grid_max)
    u = min(max(u, -1.0), 1.0)
    return grid_min + 0.5 * (u + 1.0) * span


@nb.njit(cache=True)
def lanes_step(lane_rows: LaneRows, lanes: np.ndarray, p: np.ndarray, track: np.ndarray,
               task: np.ndarray, params: np.ndarray, rows: np.ndarray,
               scratch: tuple[np.ndarray, np.ndarray]) -> int:
    """Up to ``repeat`` control steps of the lanes ``rows`` at their torques: the single env's
    task step on each (:func:`task_pre`, the physics, :func:`task_post`), the physics of all of
    them in one vectorised :func:`integrate_rows` call per control step. A lane stops at its
    episode end or when its ``step`` reaches ``max_steps``. Returns the number of control steps
    taken (summed over the lanes).

    - state rows: ``lane_rows`` (:data:`LaneRows`: the physics states, adhesion, obstacles,
      episode accumulators, reward terms, feature rows, shield arrays and shield counters, a
      row per lane) and ``lanes`` (one :data:`LANE_DTYPE` record per lane);
    - parameters: ``p`` and ``track`` (the vehicle and track bundles), ``task`` (the task's
      record, a 0-d array of :data:`~minerail.control.task.TASK_DTYPE`) and ``params`` (a 0-d
      array of :data:`LANES_PARAMS_DTYPE`: ``n_sub``, ``dt``, ``max_steps``, ``repeat``, ...);
    - commands: ``rows`` (the lanes to step, distinct and ascending) and their ``torque``;
    - scratch: ``scratch`` = (``active``, one int per lane; the physics' block,
      :func:`~minerail.physics.dynamics.lane_scratch`).

    Fills the ``applied``, ``state``, ``end``, ``step`` and summed ``reward`` (in step order,
    as :class:`~minerail.agents.sb3.ActionRepeat` sums them) of those lanes and, ``continuous``,
    their feature rows.

    ``shield_on``: each control step's torque first goes through the lane's shield
    (:func:`~minerail.control.shield.shielded_command` with the lane's shield arrays and
    counters), and a changed torque is put back on the action space as
    :class:`~minerail.control.shield.ShieldWrapper` does (rounded down on a grid; a hair below,
    through float32, on the continuous action; ``params``' ``grid``), with the hydraulic
    ``brake`` it asks for."""
    locos, adh, obs, ep, terms, feats, sa, counters = lane_rows
    active, physics = scratch
    tk = task[()]
    pr: Any = params[()]  # the record (its fields read in place)
    n_sub, dt, max_steps = pr.n_sub, pr.dt, pr.max_steps
    ctrl_dt = dt * n_sub
    n_rows = rows.shape[0]
    applied, brakes, ok = lanes["applied"], lanes["brake"], lanes["ok"]
    for i in range(n_rows):
        lanes[rows[i]].reward = 0.0
        active[i] = rows[i]
    n_act = n_rows
    taken = 0
    for _ in range(pr.repeat):
        if n_act == 0:
            break
        taken += n_act
        for i in range(n_act):
            k = active[i]
            ln = lanes[k]
            tq = ln.torque
            if pr.shield_on:
                tq, ln.brake, flag = shielded_command(locos[k], obs[k], track, p, adh[k:k + 1],
                                                      (sa[k], counters[k]), tq, 0.0)
                if flag != 0:
                    tq = _on_action_space(tq, pr.grid)
            ln.applied = task_pre(ep[k], tk, tq)
            ln.v_record = locos[k, S_V]
        integrate_rows((locos, adh, ok), p, track, (applied, brakes, active[:n_act]), n_sub, dt,
                       physics)
        m = 0
        for i in range(n_act):
            k = active[i]
            ln = lanes[k]
            s, r, e = task_post(Outcome(locos[k, S_T], locos[k, S_X], locos[k, S_V], ln.v_record,
                                        ln.ok, ctrl_dt, ln.applied, int(locos[k, S_SEC])),
                                track, tk, (obs[k], ep[k], terms[k]))
            ln.state = s
            ln.reward += r
            ln.end = e
            ln.step += 1
            if e == END_RUNNING and ln.step < max_steps:
                active[m] = k
                m += 1
        n_act = m
    if pr.continuous:
        for i in range(n_rows):
            k = rows[i]
            f = features(locos[k, S_X], locos[k, S_V], track, obs[k], ep[k], pr.destination_m,
                         pr.feature_lo, pr.feature_hi)
            for j in range(f.shape[0]):
                feats[k, j] = f[j]
    return taken


class MineLocoVectorEnv(VectorEnv):
    """``num_envs`` CTY1.5/6 locomotives on the task of :class:`MineLocoEnv`, stepped together.

    Arguments are those of :class:`MineLocoEnv` (``config``, ``mu0``, ``observation``,
    ``action``, ``smoothing``, ``smoothing_threshold_nm``; the built-in physics only) plus
    ``num_envs``, ``max_episode_steps`` (the truncation, in control steps; default the
    config's run time), ``action_repeat`` (each action held for that many control steps, the
    rewards summed, a lane stopping inside the repeat at its episode end: one decision per
    ``action_repeat`` x 10 ms), ``scale_observation`` (the continuous observation mapped from
    its bounds onto [-1, 1], as :class:`~minerail.agents.sb3.ScaledObservation` does),
    ``shield`` (True, or :class:`~minerail.control.shield.ShieldParams` or a dict of them: every
    control step filtered by the safety shield, as
    :class:`~minerail.control.shield.ShieldWrapper` inside the action repeat does; the agent
    is credited with the action applied),
    ``start_spread`` (the share of episodes, drawn per reset from the lane's generator before
    its scenario, that start along the route: ``reset(options={"start": "spread"})`` of
    :class:`MineLocoEnv`; a training aid, 0 by default),
    ``autoreset_mode`` (``"next_step"``, ``"same_step"``, ``"disabled"`` or an
    ``AutoresetMode``) and ``info`` (``"lean"`` or ``"full"``). Spaces are the single env's,
    batched: ``MultiDiscrete`` for the grid actions and the paper's states, ``Box`` of shape
    (N, ...) for the continuous ones."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, config: str | Path | Config | None = "paper",
                 mu0: float | None = None, observation: str = "paper",
                 action: str | int | float = "paper", smoothing: bool | None = None,
                 smoothing_threshold_nm: float | None = None,
                 max_episode_steps: int | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 info: str = "lean", action_repeat: int = 1, scale_observation: bool = False,
                 shield: bool | Mapping[str, Any] | ShieldParams = False,
                 render_mode: str | None = None, start_spread: float = 0.0):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or not (
                1 <= num_envs <= MAX_ENVS):
            raise ConfigError(f"num_envs = {num_envs!r} must be an integer in [1, {MAX_ENVS}].")
        if isinstance(action_repeat, bool) or not isinstance(action_repeat, int | np.integer) \
                or not 1 <= action_repeat <= 10_000:
            raise ConfigError(f"action_repeat = {action_repeat!r} must be an integer in "
                              "[1, 10000].")
        if not isinstance(scale_observation, bool | np.bool_):
            raise ConfigError(f"scale_observation = {scale_observation!r} must be True or "
                              "False.")
        if info not in INFO_MODES:
            raise ConfigError(f"info = {info!r} is not allowed; choose 'lean' or 'full'.")
        self.start_spread = check_start_spread(start_spread)
        if render_mode is not None:
            raise ConfigError("render_mode: the vector env does not render; render a single "
                              "MineLocoEnv (render_mode='rgb_array') instead.")
        if isinstance(autoreset_mode, str):
            if autoreset_mode.lower() not in _AUTORESET and autoreset_mode not in [
                    m.value for m in AutoresetMode]:
                raise ConfigError(f"autoreset_mode = {autoreset_mode!r} is not allowed; choose "
                                  f"one of {', '.join(_AUTORESET)}.")
            autoreset_mode = _AUTORESET.get(autoreset_mode.lower(), None) or AutoresetMode(
                autoreset_mode)
        elif not isinstance(autoreset_mode, AutoresetMode):
            raise ConfigError(f"autoreset_mode = {autoreset_mode!r} is not allowed; choose "
                              f"one of {', '.join(_AUTORESET)}.")
        cfg = resolve(config)
        if cfg.backend.kind != "builtin":
            raise ConfigError(f"backend.kind = {cfg.backend.kind!r}: the vector env steps the "
                              "built-in physics only; use gymnasium.vector.SyncVectorEnv over "
                              "MineLocoEnv for an external backend.")
        first = MineLocoEnv(config=cfg, mu0=mu0, observation=observation, action=action,
                            smoothing=smoothing, smoothing_threshold_nm=smoothing_threshold_nm)
        # the other lanes take the first lane's resolved config (already overridden)
        self.envs = [first] + [MineLocoEnv(config=first.cfg, mu0=mu0, observation=observation,
                                           action=action) for _ in range(int(num_envs) - 1)]
        self.cfg = first.cfg
        self.num_envs = int(num_envs)
        if max_episode_steps is None:
            max_episode_steps = episode_steps(self.cfg)
        if isinstance(max_episode_steps, bool) or not isinstance(
                max_episode_steps, int | np.integer) or max_episode_steps < 1:
            raise ConfigError(f"max_episode_steps = {max_episode_steps!r} must be a positive "
                              "integer.")
        self._params = np.zeros((), LANES_PARAMS_DTYPE)
        self.max_episode_steps = int(max_episode_steps)
        self.autoreset_mode = autoreset_mode
        self.metadata = {**self.metadata, "autoreset_mode": autoreset_mode}
        self.info_mode = info
        self.action_repeat = int(action_repeat)
        self.single_action_space = first.action_space
        self.single_observation_space = first.observation_space
        self._scale = None
        if scale_observation:
            if not first.continuous_observation:
                raise ConfigError("scale_observation = True needs observation='continuous'.")
            box = first.observation_space
            assert isinstance(box, spaces.Box)
            self._scale_lo = box.low.astype(np.float64)
            span = box.high.astype(np.float64) - self._scale_lo
            self._scale = np.where(span > 0.0, 2.0 / np.where(span > 0.0, span, 1.0), 0.0)
            self.single_observation_space = spaces.Box(-1.0, 1.0, shape=box.shape,
                                                       dtype=np.float32)
        self.action_space = batch_space(first.action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._continuous_obs = first.continuous_observation
        self._discrete_action = not first.continuous_action
        self._grid = grid = first.grid

        sim0 = first.sim
        lo = sim0.loco
        n = self.num_envs
        self._p, self._track = lo.p, lo.track_array
        t = sim0.task
        self._task = t
        prm = self._params
        prm["n_sub"], prm["dt"], prm["continuous"] = lo.n_sub, lo.dt, self._continuous_obs
        prm["destination_m"] = self._dest = float(sim0.destination_m)
        if self._continuous_obs:
            prm["feature_lo"], prm["feature_hi"] = first.feature_bounds
        # views of the record's bounds (zeros without the continuous observation)
        self._flo, self._fhi = prm["feature_lo"], prm["feature_hi"]
        prm["grid"] = grid.record(self._discrete_action)
        self.locos = np.zeros((n, lo.state.size))
        self.adh = np.zeros(n, lo.adh.dtype)
        self.obs = np.zeros((n, sim0.obs.size))
        self.ep = np.zeros(n, EPISODE_DTYPE)
        self.terms = np.zeros((n, rw.N_TERMS))
        self._lanes = np.zeros(n, LANE_DTYPE)  # what lanes_step takes and gives per lane
        self._lanes["ok"] = True
        # views of its fields, per lane
        self._torques = self._lanes["torque"]
        self._brakes = self._lanes["brake"]
        self._applied = self._lanes["applied"]
        self._states = self._lanes["state"]
        self._rewards = self._lanes["reward"]
        self._ends = self._lanes["end"]
        self._steps = self._lanes["step"]
        self._feats = np.zeros((n, N_FEATURES), np.float32)
        self._work = (np.zeros(n, np.int64), lane_scratch())  # lanes_step's scratch
        self._done = np.zeros(n, np.bool_)  # next_step: the lane ended in the last step
        self._started = False
        self._mu0 = np.zeros(n)
        self.env_steps = 0  # control steps taken by all lanes since construction
        self._params["shield_on"] = shield is not False and shield is not None
        if isinstance(shield, bool | np.bool_) or shield is None:
            self.shield_params = ShieldParams()
        elif isinstance(shield, ShieldParams):
            self.shield_params = shield
        elif isinstance(shield, Mapping):
            from minerail.records import build

            self.shield_params = build(ShieldParams, dict(shield), "shield")
        else:
            raise ConfigError(f"shield = {shield!r} must be True, False, a ShieldParams or a "
                              "dict of its fields.")
        on = bool(t["smoothing"])  # the task's threshold (snapped to the grid)
        self._shield_thr = float(t["smoothing_threshold_nm"]) if on else None
        self._sa_by_mu: dict[float, np.ndarray] = {}
        self._sa = np.zeros((n, self._shield_arrays(float(sim0.mu0)).size if self.shield_on
                             else 1))
        self._counters = np.zeros((n, N_COUNTERS))

    # --- lanes ---------------------------------------------------------------------------------
    def _reset_lane(self, k: int, seed: int | None, scenario: str | Mapping[str, Any] | None,
                    mu0: float | None, start: str | tuple[float, float] | None = None) -> None:
        env = self.envs[k]
        if seed is not None:
            env._np_random, env._np_random_seed = gym.utils.seeding.np_random(seed)
        sim = env.sim
        state = sim.reset(env.np_random, scenario, mu0, start, self.start_spread)
        self.locos[k] = sim.loco.state
        self.adh[k] = sim.loco.adh[0]
        self.obs[k] = sim.obs
        self.ep[k] = sim.ep
        self.terms[k] = 0.0
        self._states[k] = state
        self._rewards[k] = 0.0
        self._ends[k] = END_RUNNING
        self._steps[k] = 0
        self._done[k] = False
        self._mu0[k] = sim.mu0
        if self.shield_on:
            self._sa[k] = self._shield_arrays(float(sim.mu0))
            reset_counters(self._counters[k])
        if self._continuous_obs:
            self._feats[k] = features(self.locos[k, S_X], self.locos[k, S_V], self._track,
                                      self.obs[k], self.ep[k], self._dest, self._flo, self._fhi)

    def _shield_arrays(self, mu0: float) -> np.ndarray:
        """The shield's packed parameters at friction ``mu0`` (built once per friction)."""
        sa = self._sa_by_mu.get(mu0)
        if sa is None:
            sa = shield_arrays(self.cfg, mu0, self.shield_params,
                               smoothing_threshold_nm=self._shield_thr)
            if len(self._sa_by_mu) < 4096:
                self._sa_by_mu[mu0] = sa
        return sa

    def lane_sim(self, lane: int) -> TaskSim:
        """Lane ``lane``'s :class:`~minerail.control.sim.TaskSim` holding the lane's current
        state (copied from the batched arrays), e.g. for
        :func:`minerail.analysis.metrics.episode_metrics` right after the lane's episode ended
        (before the next step resets it)."""
        sim = self.envs[lane].sim
        sim.loco.state[:] = self.locos[lane]
        sim.loco.adh[:] = self.adh[lane]
        sim.obs[:] = self.obs[lane]
        sim.ep[...] = self.ep[lane]
        sim.terms[:] = self.terms[lane]
        sim.mu0 = float(self._mu0[lane])
        s = sim.loco.state
        sim.time_s, sim.position_m, sim.speed_mps = float(s[S_T]), float(s[S_X]), float(s[S_V])
        return sim

    def shield_summary(self, lane: int) -> dict[str, Any]:
        """The shield's counters of lane ``lane``'s current (or just ended) episode."""
        if not self.shield_on:
            raise ConfigError("shield_summary: this vector env runs without the shield.")
        return counters_dict(self._counters[lane])

    def _observations(self) -> np.ndarray:
        if not self._continuous_obs:
            return self._states.copy()
        if self._scale is None:
            return self._feats.copy()
        # the affine map of agents.sb3.ScaledObservation, elementwise: the same bits
        out = (self._feats.astype(np.float64) - self._scale_lo) * self._scale - 1.0
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: Mapping[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the lanes (all, or ``options["reset_mask"]``'s). ``seed``: an int seeds lane
        ``i`` with ``seed + i``; a list gives one seed (or None) per lane; a lane without a seed
        draws from its generator as it stands (``envs[i].np_random``, which a caller may set to
        a generator of its own first). ``options`` may fix ``scenario``, ``mu0`` and ``start``
        for the lanes reset, as in :meth:`MineLocoEnv.reset`."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        elif isinstance(seed, list | tuple) and len(seed) == n:
            seeds = list(seed)
        else:
            raise ValueError(f"seed = {seed!r} must be None, an int or a list of {n} seeds.")
        scenario, mu0 = reset_options(options, ("reset_mask", "start"))
        start = (options or {}).get("start")
        mask = (options or {}).get("reset_mask")
        if mask is None:
            lanes: Sequence[int] = range(n)
        else:
            m = np.asarray(mask)
            if m.shape != (n,) or m.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},).")
            if not self._started and not m.all():
                raise ValueError("the first reset must reset every lane (no reset_mask).")
            lanes = np.flatnonzero(m).tolist()
        for k in lanes:
            self._reset_lane(k, seeds[k], scenario, mu0, start)
        self._started = True
        info = self._info(np.zeros(n, np.int64))
        return self._observations(), info

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        if not self._started:
            raise RuntimeError("step() called before reset(); call reset() first.")
        n = self.num_envs
        torques = self._torques_of(actions)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            waiting = np.flatnonzero(self._done)
            for k in waiting.tolist():
                self._reset_lane(k, None, None, None)
        else:
            waiting = np.zeros(0, np.int64)
            if self.autoreset_mode == AutoresetMode.DISABLED and self._done.any():
                k = int(np.flatnonzero(self._done)[0])
                raise RuntimeError(f"lane {k}'s episode has ended; reset it with "
                                   "reset(options={'reset_mask': mask}) before stepping.")
        run = np.ones(n, np.bool_)
        run[waiting] = False
        rows = np.flatnonzero(run)
        self._torques[:] = torques
        self._rewards[waiting] = 0.0
        self.env_steps += lanes_step(
            (self.locos, self.adh, self.obs, self.ep, self.terms, self._feats, self._sa,
             self._counters),
            self._lanes, self._p, self._track, self._task, self._params, rows, self._work)
        terminated = np.zeros(n, np.bool_)
        terminated[rows] = self._ends[rows] != END_RUNNING
        truncated = np.zeros(n, np.bool_)
        truncated[rows] = ~terminated[rows] & (self._steps[rows] >= self.max_episode_steps)
        ended = terminated | truncated
        codes = np.where(truncated, END_TIME_LIMIT, self._ends)
        codes[waiting] = END_RUNNING
        rewards = self._rewards.copy()
        info = self._info(codes)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            final = self._observations()
            info["final_obs"] = np.where(ended[:, None], final, 0) if self._continuous_obs \
                else np.where(ended, final, 0)
            info["_final_obs"] = ended
            for k in np.flatnonzero(ended).tolist():
                self._reset_lane(k, None, None, None)
        else:
            self._done[:] = ended
        return self._observations(), rewards, terminated, truncated, info

    def _torques_of(self, actions: Any) -> npt.NDArray[np.float64]:
        n = self.num_envs
        if self._discrete_action:
            a = np.asarray(actions)
            if a.shape != (n,) or a.dtype.kind not in "iu":
                raise ValueError(f"actions must be an integer array of shape ({n},) in "
                                 f"{self.action_space}; got {type(actions).__name__} "
                                 f"{getattr(a, 'shape', '')} {a.dtype}.")
            g = self._grid
            if a.min() < 0 or a.max() >= g.n:
                raise ValueError(f"actions must lie in [0, {g.n - 1}] "
                                 f"(torque {g.min_nm:g} + i * {g.step_nm:g} Nm).")
            torques: npt.NDArray[np.float64] = self._grid.torque(a.astype(np.float64))
            return torques
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be a float array of shape ({n}, 1) in "
                             f"{self.action_space}.") from None
        if a.shape == (n,):
            a = a[:, None]
        if a.shape != (n, 1):
            raise ValueError(f"actions must be a float array of shape ({n}, 1) in "
                             f"{self.action_space}; got shape {a.shape}.")
        u: npt.NDArray[np.float64] = a[:, 0]
        if not np.all((u >= -1.0 - 1e-6) & (u <= 1.0 + 1e-6)):  # also rejects nan
            raise ValueError(f"actions must lie in [-1, 1] (mapped onto [{self._grid.min_nm:g}, "
                             f"{self._grid.max_nm:g}] Nm).")
        u = np.clip(u, -1.0, 1.0)
        lo, hi = self._grid.min_nm, self._grid.max_nm
        return lo + 0.5 * (u + 1.0) * (hi - lo)

    def _info(self, codes: np.ndarray) -> dict[str, Any]:
        codes = codes.astype(np.int64)
        info: dict[str, Any] = {"end_reason": _END_STRINGS[codes], "end_code": codes,
                                "cost": self.ep["cost_step"].copy()}
        if self.info_mode == "full":
            info.update({
                "terms": self.terms.copy(),
                "state": self._states.copy(),
                "time_s": self.locos[:, S_T].copy(),
                "position_m": self.locos[:, S_X].copy(),
                "speed_mps": self.locos[:, S_V].copy(),
                "torque_nm": self._applied.copy(),
                "gap_m": self.ep[EP_LAST_GAP].copy(),
                "mu0": self._mu0.copy(),
                "brake_nm": self._brakes.copy(),
                "cost_terms": structured_to_unstructured(self.ep[list(COST_STEP_FIELDS)]),
                "cost_names": rw.COST_NAMES,
            })
        return info

    @property
    def lane_mu0(self) -> npt.NDArray[np.float64]:
        """Each lane's adhesion coefficient mu0 of its current episode (read-only view)."""
        view = self._mu0.view()
        view.flags.writeable = False
        return view

    # the settings lanes_step reads from its parameters' record
    @property
    def max_episode_steps(self) -> int:
        """The truncation, in control steps."""
        return int(self._params["max_steps"])

    @max_episode_steps.setter
    def max_episode_steps(self, steps: int) -> None:
        self._params["max_steps"] = steps

    @property
    def action_repeat(self) -> int:
        """Control steps per action (the rewards summed)."""
        return int(self._params["repeat"])

    @action_repeat.setter
    def action_repeat(self, repeat: int) -> None:
        self._params["repeat"] = repeat

    @property
    def shield_on(self) -> bool:
        """True if every control step goes through the safety shield (fixed at construction:
        the lanes' shield arrays are built for it)."""
        return bool(self._params["shield_on"])

    @property
    def term_names(self) -> tuple[str, ...]:
        return rw.TERM_NAMES

    @property
    def observation_scaling(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(low, factor) of the affine map ``scale_observation`` applies to the continuous
        observation, ``scaled = (obs - low) * factor - 1`` onto [-1, 1]; None without it."""
        return None if self._scale is None else (self._scale_lo, self._scale)

    @property
    def discrete_action(self) -> bool:
        """True if an action is an index into the torque grid (paper mode), False if it is a
        torque in [-1, 1] of the torque range."""
        return self._discrete_action

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()



def make_vector_env_v0(num_envs: int = 1, config: str | Path | Config | None = "paper",
                       **kwargs: Any) -> MineLocoVectorEnv:
    """``minerail/MineLoco-v0``'s vector entry point: the vector env on
    :func:`~minerail.envs.mine_loco.v0_config`."""
    from minerail.envs.mine_loco import v0_config

    return MineLocoVectorEnv(num_envs, v0_config(config), **kwargs)


def make_vector_env_v1(num_envs: int = 1, config: str | Path | Config | None = "paper",
                       **kwargs: Any) -> MineLocoVectorEnv:
    """``minerail/MineLoco-v1``'s vector entry point: the vector env on
    :func:`~minerail.envs.mine_loco.v1_config`."""
    from minerail.envs.mine_loco import v1_config

    return MineLocoVectorEnv(num_envs, v1_config(config), **kwargs)
