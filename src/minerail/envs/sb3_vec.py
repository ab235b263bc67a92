"""Stable-Baselines3 on the native vector env, without subprocesses (the ``deep`` extra).

:class:`MineLocoSB3VecEnv` presents a :class:`~minerail.envs.vector.MineLocoVectorEnv` (run in
Gymnasium's same-step autoreset mode) through SB3's ``VecEnv`` interface: ``reset()`` returns
the observations only, ``step_wait()`` returns (obs, rewards, dones, infos) with ``dones`` =
terminated or truncated, and for each lane that ended, ``infos[i]`` holds SB3's
``terminal_observation`` and ``TimeLimit.truncated`` plus the episode's ``end_reason`` name,
while ``obs[i]`` is already the next episode's first observation. Seeds given through
``seed()`` apply at the next ``reset()``, lane ``i`` of an int seed ``s`` getting ``s + i``.

>>> from minerail.envs.sb3_vec import MineLocoSB3VecEnv          # doctest: +SKIP
>>> venv = MineLocoSB3VecEnv(16, "paper", observation="continuous", action="continuous",
...                          action_repeat=10, scale_observation=True)      # doctest: +SKIP
>>> model = stable_baselines3.PPO("MlpPolicy", venv)                        # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, cast

import numba as nb
import numpy as np

from minerail.control.baselines import planning_deceleration
from minerail.control.limits import braking_curve_speed, stopping_curve_speed
from minerail.envs.features import (
    F_DEST_DIST,
    F_GAP,
    F_LIMIT,
    F_NEXT_DIST,
    F_NEXT_LIMIT,
    F_OBS_PRESENT,
    F_SPEED,
)
from minerail.envs.vector import MineLocoVectorEnv
from minerail.errors import ConfigError

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ModuleNotFoundError as exc:  # the optional extra
    raise ConfigError("the SB3 vector env needs the 'deep' extra: pip install "
                      f"'minerail[deep]' (missing: {exc.name}).") from None

if TYPE_CHECKING:
    import gymnasium as gym
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

    from minerail.control.task import MDPParams


NEAR_FEATURE_NAMES = ("dest_5m", "dest_25m", "brake_need", "gap_excess_5m", "next_limit_5m",
                      "speed_over_next_limit", "speed_over_limit", "speed_fine",
                      "speed_over_target", "speed_over_target_coarse")
# the feature sets by version: a run folder's manifest names the one its policy was trained on
# (``near_features``: false, true = 1 from before version 2 existed, or the version number)
NEAR_VERSIONS = {1: 6, 2: 8, 3: 10, 4: 10}
NEAR_VERSION = 4


def near_version(value: Any) -> int:
    """The feature-set version of a ``near`` argument or manifest entry: False or 0 none, True
    the first set (what manifests written before version 2 mean by it), a version number that
    set."""
    if value is True:
        return 1
    if value is False or value is None:
        return 0
    if isinstance(value, int | np.integer) and (value == 0 or int(value) in NEAR_VERSIONS):
        return int(value)
    raise ConfigError(f"near_features = {value!r} is not allowed; choose false, true (version 1) "
                      f"or a version in {sorted(NEAR_VERSIONS)}.")


def near_features(obs: np.ndarray, lo: np.ndarray, scale: np.ndarray, mdp: MDPParams,
                  version: int = NEAR_VERSION, plan_decel: Any = None) -> np.ndarray:
    """``obs`` (the continuous observation scaled to [-1, 1], one row per lane) with columns
    appended that resolve what matters near a stop and near a limit, all in [-1, 1]. Version 1
    (six): the distance to the destination as tanh(d / 5 m) and tanh(d / 25 m), the
    deceleration needed to stop there, v^2 / (2 d), over 1.5 m/s^2 (clipped, mapped from
    [0, 3] m/s^2), the gap beyond s_safe as tanh((gap - s_safe) / 5 m) (1 with no obstacle),
    the distance to the next limit as tanh(d / 5 m) and the speed over it as
    tanh((v - v_next) / 0.5 m/s). Version 2 adds the speed over the current limit in units of
    the "max" speed band, tanh((v - limit) / ``mdp.max_band_mps``), and the speed over the
    highest limit, clipped to [-1, 1]. Version 3 adds the speed over the target speed of the
    objective's potential as seen from the observation (:func:`observed_target_speed`: the
    current limit, the braking curve at ``mdp.plan_decel_mps2`` to ``mdp.approach_margin_m``
    before the next lower limit, the stopping curves to the arrival zone's near edge and to
    s_safe short of the obstacle) as tanh((v - v_target) / ``mdp.max_band_mps``) and
    tanh((v - v_target) / 0.5 m/s). Version 4 plans those curves on ``plan_decel`` (per row
    or one number; m/s^2), the deceleration the PI plans on at the episode's mu0
    (:func:`minerail.control.baselines.planning_deceleration`: a driver is told the rail's
    condition, as the PI is), instead of the fixed ``mdp.plan_decel_mps2``, and ends the
    stopping curve at the destination, the arrival zone's centre (ended at the zone's near
    edge, as the potential's does, a policy stood 0.4 mm short of the zone in 99 of 100 runs
    at mu0 0.1); the columns are version 3's. (The deceleration itself as an input was tried
    and dropped: trained at one mu0 it is a constant, and at another mu0 it shifted the
    policy's output, 51 s per trip over a limit at mu0 0.1, docs/learning.md.) ``mdp``: the
    task's settings (``cfg.mdp``; ``s_safe_m`` for the gap feature). :class:`NearMap` applies
    them to a vector env's lanes.

    The fixed affine scaling maps 5 m of a 600 m distance range onto 0.017 of the input and
    the 0.15 m/s band onto 0.0075 (speed bounds +-20 m/s), which a small network cannot
    resolve: a stop within 0.5 m of the destination and a speed held within the band are what
    the task asks. Computed from the observation alone, so evaluation applies the same map."""
    if version not in NEAR_VERSIONS:
        raise ConfigError(f"near feature version {version!r} is not one of "
                          f"{sorted(NEAR_VERSIONS)}.")
    o = np.asarray(obs, dtype=np.float64)
    safe = np.where(scale > 0.0, scale, 1.0)
    si = (o + 1.0) / safe + lo
    d = si[:, F_DEST_DIST]
    v = si[:, F_SPEED]
    need = np.where(d > 0.0, np.maximum(v, 0.0) ** 2 / (2.0 * np.maximum(d, 0.05)), 3.0)
    band_mps = mdp.max_band_mps
    gap = np.where(si[:, F_OBS_PRESENT] > 0.5, np.tanh((si[:, F_GAP] - mdp.s_safe_m) / 5.0),
                   1.0)
    cols = [np.tanh(d / 5.0), np.tanh(d / 25.0), np.clip(need, 0.0, 3.0) / 1.5 - 1.0, gap,
            np.tanh(si[:, F_NEXT_DIST] / 5.0), np.tanh((v - si[:, F_NEXT_LIMIT]) / 0.5)]
    if version >= 2:
        v_top = 2.0 / safe[F_LIMIT] + lo[F_LIMIT]  # the highest limit: the feature's bound
        cols += [np.tanh((v - si[:, F_LIMIT]) / band_mps), np.clip(v / v_top, -1.0, 1.0)]
    if version >= 4 and plan_decel is None:
        raise ConfigError("near features version 4 need the planning deceleration per lane "
                          "(plan_decel).")
    if version >= 3:  # version 3 plans on mdp.plan_decel_mps2, the potential's
        over = v - observed_target_speed(si, mdp, plan_decel if version >= 4 else None,
                                         stop_at_centre=version >= 4)
        cols += [np.tanh(over / band_mps), np.tanh(over / 0.5)]
    return np.concatenate([o, np.stack(cols, axis=1)], axis=1).astype(np.float32)


def observed_target_speed(si: np.ndarray, mdp: MDPParams, decel: Any = None,
                          stop_at_centre: bool = False) -> np.ndarray:
    """Per row of the continuous observation ``si`` (SI units, unscaled), the target speed of
    the objective's potential (:func:`minerail.control.rewards.target_speed`) as far as the
    observation shows the route, with the margin a driver keeps before a curve: the lowest of
    the current limit, the braking curve at ``decel`` (m/s^2, per row or one number; None:
    ``mdp.plan_decel_mps2``, the potential's) to the next lower limit
    ``mdp.approach_margin_m`` before it begins (the observation names only the next section
    whose limit differs; the potential's curve ends where the limit begins, the PI's 1 m
    before, so that a lag of the brake does not carry the speed over the lower limit), the
    stopping curve to the arrival zone's near edge (destination - ``mdp.dest_tolerance_m``;
    with ``stop_at_centre``, to the destination itself) and, with an obstacle on the track,
    the stopping curve to ``mdp.s_safe_m`` short of it.
    The curves are :mod:`minerail.control.limits`' own."""
    rows = np.ascontiguousarray(si, dtype=np.float64)
    out = np.empty(rows.shape[0])
    per_row = np.ascontiguousarray(np.broadcast_to(np.asarray(
        mdp.plan_decel_mps2 if decel is None else decel, dtype=np.float64), out.shape))
    _observed_targets(rows, per_row, np.array([mdp.approach_margin_m,
                                               0.0 if stop_at_centre else mdp.dest_tolerance_m,
                                               mdp.s_safe_m]), out)
    return out


@nb.njit(cache=True)
def _observed_targets(si: np.ndarray, decel: np.ndarray, settings: np.ndarray,
                      out: np.ndarray) -> None:
    """:func:`observed_target_speed` of each row into ``out``; ``decel``: the planning
    deceleration per row; ``settings``: the approach margin, how far short of the destination
    the stopping curve ends, s_safe."""
    margin, tol, s_safe = settings[0], settings[1], settings[2]
    for i in range(si.shape[0]):
        limit = si[i, F_LIMIT]
        vt = limit
        if si[i, F_NEXT_LIMIT] < limit:
            vt = min(vt, braking_curve_speed(si[i, F_NEXT_LIMIT], decel[i],
                                             si[i, F_NEXT_DIST] - margin))
        vt = min(vt, stopping_curve_speed(decel[i], si[i, F_DEST_DIST] - tol))
        if si[i, F_OBS_PRESENT] > 0.5:
            vt = min(vt, stopping_curve_speed(decel[i], si[i, F_GAP] - s_safe))
        out[i] = vt


class NearMap:
    """The near features (:func:`near_features`) of a vector env's lanes: ``cfg`` the lanes'
    config, ``scaling`` their observation's (lo, factor), ``version`` the set. Called with
    the scaled observations and each lane's mu0; keeps the planning deceleration per mu0."""

    def __init__(self, cfg: Any, scaling: tuple[np.ndarray, np.ndarray], version: int):
        self.cfg, self.version = cfg, near_version(version)
        self.lo, self.factor = scaling
        self._decel: dict[float, float] = {}

    def plan_decel(self, mu0: np.ndarray) -> np.ndarray:
        """:func:`~minerail.control.baselines.planning_deceleration` of each lane's mu0."""
        out = np.empty(len(mu0))
        for i, mu in enumerate(np.asarray(mu0, dtype=np.float64).tolist()):
            d = self._decel.get(mu)
            if d is None:
                d = self._decel[mu] = planning_deceleration(self.cfg, mu)
            out[i] = d
        return out

    def __call__(self, obs: np.ndarray, mu0: np.ndarray) -> np.ndarray:
        decel = self.plan_decel(mu0) if self.version >= 4 else None
        return near_features(obs, self.lo, self.factor, self.cfg.mdp, self.version, decel)


def near_space(space: gym.spaces.Space[Any], version: int = NEAR_VERSION) -> gym.spaces.Box:
    """The observation space of :func:`near_features` on a scaled observation ``space``."""
    import gymnasium as gym

    n = cast("tuple[int, ...]", space.shape)[0] + NEAR_VERSIONS[version]
    return gym.spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)


class MineLocoSB3VecEnv(VecEnv):
    """``num_envs`` lanes of the native vector env as an SB3 ``VecEnv``; the keyword arguments
    are :class:`MineLocoVectorEnv`'s (``autoreset_mode`` is fixed to same-step, SB3's).
    ``reward_scale`` multiplies every reward the learner sees (a fixed factor, so a saved
    model needs no running statistics; episode metrics are not affected). ``near`` appends
    :func:`near_features`: False none, True the current set (``NEAR_VERSION``), or a set's
    version number (``self.near`` holds the version, 0 for none)."""

    def __init__(self, num_envs: int, config: Any = "paper", reward_scale: float = 1.0,
                 near: bool | int = False, **kwargs: Any):
        if "autoreset_mode" in kwargs:
            raise ConfigError("autoreset_mode: SB3 resets a lane in the step that ended it; "
                              "the adapter sets it.")
        if not (np.isfinite(reward_scale) and reward_scale > 0.0):
            raise ConfigError(f"reward_scale = {reward_scale!r} must be a positive number.")
        self.reward_scale = float(reward_scale)
        self.venv = MineLocoVectorEnv(num_envs, config, autoreset_mode="same_step", **kwargs)
        self.render_mode = None
        obs_space = self.venv.single_observation_space
        self.near = NEAR_VERSION if near is True else near_version(near)
        if self.near:
            if self.venv.observation_scaling is None:
                raise ConfigError("near features need observation='continuous' and "
                                  "scale_observation=True.")
            obs_space = near_space(obs_space, self.near)
            scaling = self.venv.observation_scaling
            assert scaling is not None  # checked above
            self._near_map = NearMap(self.venv.cfg, scaling, self.near)
        super().__init__(self.venv.num_envs, obs_space, self.venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._discrete = self.venv.discrete_action

    def _obs(self, obs: np.ndarray, mu0: np.ndarray | None = None) -> np.ndarray:
        """The learner's view of ``obs``: with the near features at each lane's mu0 (``mu0``:
        of the episodes ``obs`` belongs to; None: the lanes' current ones)."""
        if not self.near:
            return obs
        return self._near_map(obs, self.venv.lane_mu0 if mu0 is None else mu0)

    # --- the VecEnv interface ----------------------------------------------------------------
    def reset(self) -> np.ndarray:
        seeds = self._seeds
        seed = None if all(s is None for s in seeds) else list(seeds)
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return self._obs(obs)

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        if seed is None:
            seed = int(np.random.randint(0, 2**31 - 1))
        self._seeds = [int(seed) + i for i in range(self.num_envs)]
        return self._seeds

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions)
        if self._discrete:
            a = a.reshape(self.num_envs).astype(np.int64, copy=False)
        else:
            a = a.reshape(self.num_envs, 1).astype(np.float64, copy=False)
        self._actions = a

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async().")
        ended_mu0 = self.venv.lane_mu0.copy()  # a lane that ends is reset to a new episode
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final = info["final_obs"]
            names = info["end_reason"]
            for k in np.flatnonzero(dones).tolist():
                infos[k] = {"terminal_observation": self._obs(final[k][None],
                                                              ended_mu0[k:k + 1])[0],
                            "TimeLimit.truncated": bool(truncated[k] and not terminated[k]),
                            "end_reason": str(names[k])}
        return self._obs(obs), (rewards * self.reward_scale).astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None for _ in self._indices(indices)]
        return [getattr(self.venv.envs[i], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"set_attr({attr_name!r}): the lanes' settings are fixed at "
                             "construction; make a new MineLocoSB3VecEnv.")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        raise AttributeError(f"env_method({method_name!r}): the lanes are stepped together "
                             "and have no per-lane methods to call.")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
                       ) -> list[bool]:
        return [False for _ in self._indices(indices)]
