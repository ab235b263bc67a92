"""Deep RL through Stable-Baselines3 (the optional ``deep`` extra; imported lazily).

- DQN on a discrete torque grid (``DQN_GRID_NM``: 10 Nm, 61 actions over -300 ... 300 Nm; the
  paper's 601-action grid is far too fine for a Q-network's output layer);
- PPO and SAC on continuous torque (``Box(-1, 1)`` mapped onto the action range), PPO on the
  grid too (``action="grid"``);

all on the environment's continuous observation (:mod:`minerail.envs.features`), scaled
affinely from its fixed bounds to [-1, 1] (no running statistics, so a saved model is complete),
with the near features of :func:`minerail.envs.sb3_vec.near_features`, and with an action
repeat (default 20, :func:`default_action_repeat`: one decision per 0.2 s; the physics and the
task still step every 10 ms, and the rewards of the repeated steps are summed). The repeat
shortens the horizon from 15 000 to 750 decisions, which is what makes a 150 s episode
learnable at all.

A run folder holds the policy network's weights (``policy.pt``, tensors only), a
``manifest.json`` (JSON: algorithm, hyperparameters, config, how the environment was wrapped,
the weights' SHA-256) and SB3's own ``model.zip`` (for resuming with SB3; it holds pickled
objects and is never read here). :func:`load_agent` rebuilds the policy from the manifest and
loads the weights with ``torch.load(weights_only=True)``. The runs themselves (training,
learning curve, greedy evaluation) are :mod:`minerail.experiments.deep`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from minerail.config import Config
from minerail.errors import ConfigError

ALGOS = ("dqn", "ppo", "sac")
DQN_GRID_NM = 10.0  # the torque grid of the discrete action (DQN's, and PPO's with "grid")
ACTIONS = ("grid", "continuous")
MODEL_FILE = "model.zip"
POLICY_FILE = "policy.pt"
MANIFEST = "manifest.json"


def _sb3():
    try:
        import stable_baselines3 as sb3
    except ModuleNotFoundError as exc:
        raise ConfigError("deep RL needs the 'deep' extra: pip install 'minerail[deep]' "
                          f"(missing: {exc.name}).") from None
    return sb3


def algo_class(algo: str):
    if algo not in ALGOS:
        raise ConfigError(f"--algo {algo!r} is not allowed here; choose one of "
                          f"{', '.join(ALGOS)}.")
    sb3 = _sb3()
    return {"dqn": sb3.DQN, "ppo": sb3.PPO, "sac": sb3.SAC}[algo]


class ScaledObservation(gym.ObservationWrapper):
    """The continuous observation mapped affinely from its fixed bounds onto [-1, 1]."""

    def __init__(self, env):
        super().__init__(env)
        box = env.observation_space
        self._lo = box.low.astype(np.float64)
        span = box.high.astype(np.float64) - self._lo
        self._scale = np.where(span > 0.0, 2.0 / np.where(span > 0.0, span, 1.0), 0.0)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=box.shape, dtype=np.float32)

    def observation(self, observation):
        out = (np.asarray(observation, dtype=np.float64) - self._lo) * self._scale - 1.0
        return np.clip(out, -1.0, 1.0).astype(np.float32)


class ActionRepeat(gym.Wrapper):
    """Each action held for ``repeat`` environment steps (rewards summed, the episode ends
    inside a repeat if the environment's does)."""

    def __init__(self, env, repeat: int):
        super().__init__(env)
        if repeat < 1:
            raise ConfigError(f"action_repeat = {repeat} must be at least 1.")
        self.repeat = int(repeat)

    def step(self, action):
        total = 0.0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info


def action_kind(algo: str, action: str | None = None) -> str:
    """The action of ``algo``, checked: ``"grid"`` (the ``DQN_GRID_NM`` torque grid) or
    ``"continuous"``; None: DQN the grid, PPO and SAC continuous. DQN takes the grid only,
    SAC continuous only, PPO either."""
    if algo not in ALGOS:
        raise ConfigError(f"--algo {algo!r} is not allowed here; choose one of "
                          f"{', '.join(ALGOS)}.")
    if action is None:
        return "grid" if algo == "dqn" else "continuous"
    allowed = {"dqn": ("grid",), "sac": ("continuous",), "ppo": ACTIONS}[algo]
    if action not in allowed:
        raise ConfigError(f"--action {action!r} is not allowed with --algo {algo}; choose "
                          f"{' or '.join(allowed)}.")
    return action


def env_action(kind: str) -> str | float:
    """The env's ``action`` argument of an action kind: the grid step, or "continuous"."""
    return DQN_GRID_NM if kind == "grid" else "continuous"


def make_env(cfg: Config, algo: str, mu0: float | None = None, action_repeat: int | None = None,
             action: str | None = None):
    """The training and evaluation environment of ``algo`` (time limit from the config)."""
    import minerail.envs as menvs

    act = env_action(action_kind(algo, action))
    env = menvs.make(cfg, observation="continuous", action=act, mu0=mu0)
    repeat = default_action_repeat(algo) if action_repeat is None else action_repeat
    return ScaledObservation(ActionRepeat(env, repeat))


def hyperparameters(algo: str) -> dict[str, Any]:
    """SB3 settings used here (SB3's defaults where not listed), tuned for PPO on ``paper``
    (sudden obstacle, mu0 0.4; the runs are in docs/learning.md, "Deep RL"):

    - ``gamma`` 0.995: with the action repeat of 20 a decision lasts 0.2 s, so the
      discount's horizon 1 / (1 - gamma) = 200 decisions is 40 s, which spans a braking
      manoeuvre and the wait behind a sudden obstacle; 0.99 and 0.995 behaved alike without
      the shield (both overran the destination), behind it 0.995 arrives.
    - networks: SB3's defaults (64 x 64 for PPO, 256 x 256 for SAC and DQN); 18 inputs, and
      the runs' limit was never the network's size.
    - PPO: the learning rate falls linearly from 3e-4 to 0 (``"linear:3e-4"``) and the
      policy's initial log standard deviation is -1.5 (a torque noise of 0.22 x 300 N m):
      with SB3's constant rate and log std 0, unshielded greedy policies crept at 1 m/s
      (300 N m of noise per decision makes holding a speed within 0.15 m/s of the limit
      impossible, and the eq. 7 reading of those runs priced overspeed at 100 per m/s per
      second), and with the constant rate the greedy arrival of the learning curve flipped
      between 0 and 100 % from one point to the next; with both, three seeds arrived on
      every new scenario (docs/learning.md).
    - SAC and DQN share the discount, reward scale, repeat, features and spread starts; SAC
      arrived with SB3's other defaults; DQN's settings are below.
    """
    if algo == "dqn":
        # one gradient step per vector step (8 lanes: 8 decisions), learning rate 1e-4, the
        # target network renewed every 10 000 decisions, epsilon falling to 0.05 over the
        # first 20 % of the budget. With SB3-like settings (5e-4, a gradient step per 32
        # decisions, target every 2000, epsilon to 0.02 over 30 %) one seed of three never
        # arrived and two arrived in 93 to 100 %; with these all three arrive on every new
        # scenario at mu0 0.2 to 0.4 (docs/learning.md, "Deep RL", runs O). Its greedy policy
        # is best soon after epsilon has fallen and then oscillates (the kept point matters)
        return {"learning_rate": 1e-4, "buffer_size": 300_000, "learning_starts": 2000,
                "batch_size": 256, "gamma": 0.995, "train_freq": 1,
                "target_update_interval": 10_000, "exploration_fraction": 0.2,
                "exploration_final_eps": 0.05}
    if algo == "ppo":
        # 16 lanes x 256 decisions = 4096 decisions (82 k env steps) per update, ten epochs of
        # 256-sample minibatches (an update every ~2 s of wall time); ent_coef 0.001: a
        # little entropy; with 0 (and repeat 10) the greedy policy braked to a standstill at
        # the curve and stayed there, with 0.01 (and gamma 0.999) its return stayed flat
        return {"learning_rate": "linear:3e-4", "n_steps": 256, "batch_size": 256,
                "n_epochs": 10, "gamma": 0.995, "gae_lambda": 0.95, "ent_coef": 0.001,
                "policy_kwargs": {"log_std_init": -1.5}}
    # one gradient step per vector step (8 lanes: 8 decisions = 160 env steps)
    return {"learning_rate": 3e-4, "buffer_size": 300_000, "learning_starts": 2000,
            "batch_size": 256, "gamma": 0.995, "tau": 0.005, "train_freq": 1,
            "gradient_steps": 1}


def default_action_repeat(algo: str) -> int:
    """Control steps each decision is held for: 20 (0.2 s). A 75 to 110 s trip is then 375
    to 550 decisions; with 10 PPO's greedy policy stopped at the curve after 3 M steps, with
    20 it drove the whole route within 4 M; behind the shield it stops within the 0.5 m
    arrival zone at that resolution."""
    return 20


def default_timesteps(algo: str) -> int:
    """The environment-step budget (10 ms control steps, summed over the lanes) of
    ``minerail train --algo`` without ``--timesteps``. PPO: 30 M, 225 to 430 s unshielded on
    this project's 2-core machine (two or three runs at a time); its greedy policy arrived on
    every curve scenario from 7.5 to 11 M on (docs/learning.md, "Deep RL"). SAC: 6 M, about
    10 minutes on a core of its own (its greedy policy arrived on every curve scenario at
    4.5 M). DQN: 6 M, 80 s on a core of its own; its best curve point came at 1.5 M in
    each of three seeds, and 12 M found no better one."""
    return {"ppo": 30_000_000, "sac": 6_000_000, "dqn": 6_000_000}[algo]


def default_start_spread(algo: str) -> float:
    """The share of training episodes started along the route (``start_spread`` of the vector
    env; evaluation always starts at the route's start): 0.5. Without it no unshielded agent
    stopped in the arrival zone: the destination is 75 to 100 s of driving away, and a policy
    that has never stopped there learns to crawl, or stops 0.5 to 11 m short and stands.
    With spread starts many episodes begin somewhere before the arrival zone at a speed below
    the braking curves, so stopping in the zone is met from the first updates. PPO, 30 M
    steps, three seeds, the last policies, greedy on 100 new sudden-obstacle scenarios at mu0
    0.4: with 0.5 two seeds arrived in all 100 with no collision and the third stopped 7 cm
    short of the zone and stood (keeping the best curve point, all three arrive); with 0.8
    two arrived in all 100 and the third, the fastest (1.10 T_min), collided in 27 (a spread
    episode that starts near the destination arrives before the sudden obstacle appears, so
    fewer episodes meet it). 0.5 keeps every seed collision-free.
    SAC arrived with 0.5 (seed 0, 6 M), and so did DQN with its settings here (three seeds;
    docs/learning.md, "Deep RL")."""
    if algo not in ALGOS:
        raise ConfigError(f"--algo {algo!r} is not allowed here; choose one of "
                          f"{', '.join(ALGOS)}.")
    return 0.5


def default_reward_scale(algo: str) -> float:
    """The fixed factor on the rewards the learner sees: 0.1 brings a decision's reward
    (~0.2 to 0.5 while driving) and the terminal ones (+50, -100 and more) to where SB3's
    default learning rates and value losses work. A fixed factor, not VecNormalize's running
    statistics, so that the saved policy is complete; evaluation reports unscaled returns."""
    return 0.1


def default_envs(algo: str) -> int:
    """Lanes of the vector env an algorithm trains on: PPO 16 (on-policy, it wants many
    episodes per update), SAC and DQN 8 (one gradient step per vector step)."""
    return {"ppo": 16, "sac": 8, "dqn": 8}[algo]


def make_vec_env(cfg: Config, algo: str, n_envs: int | None = None, mu0: float | None = None,
                 action_repeat: int | None = None, shield: bool = False,
                 max_episode_steps: int | None = None, reward_scale: float = 1.0,
                 near: bool | int = True, start_spread: float = 0.0,
                 action: str | None = None):
    """The training env of ``algo``: ``n_envs`` lanes of the native vector env
    (:class:`~minerail.envs.sb3_vec.MineLocoSB3VecEnv`, one process), with the same action
    grid, action repeat and observation scaling as :func:`make_env`, behind the shield if
    asked, with ``start_spread`` of its episodes started along the route."""
    from minerail.envs.sb3_vec import MineLocoSB3VecEnv

    act = env_action(action_kind(algo, action))
    n = default_envs(algo) if n_envs is None else n_envs
    repeat = default_action_repeat(algo) if action_repeat is None else action_repeat
    return MineLocoSB3VecEnv(n, cfg, observation="continuous", action=act, mu0=mu0,
                             action_repeat=repeat, scale_observation=True,
                             shield=shield, max_episode_steps=max_episode_steps,
                             reward_scale=reward_scale, near=near,
                             start_spread=start_spread)


def _policy_spaces(cfg: Config, algo: str, near: int, action: str | None = None):
    """(observation space, action space) of the policy of ``algo`` on ``cfg``'s task."""
    from minerail.envs.vector import MineLocoVectorEnv

    act = env_action(action_kind(algo, action))
    venv = MineLocoVectorEnv(1, cfg, observation="continuous", action=act,
                             scale_observation=True)
    obs_space = venv.single_observation_space
    if near:
        from minerail.envs.sb3_vec import near_space

        obs_space = near_space(obs_space, near)
    spaces = obs_space, venv.single_action_space
    venv.close()
    return spaces


def save_policy(model, path: str | Path) -> None:
    """The policy network's weights alone (a ``state_dict`` of tensors, ``torch.save``),
    written atomically; the temporary file has the file's own name, which ``torch.save``
    names its archive after (``policy/data.pkl`` ...), so the bytes are those of a save to
    ``path`` itself."""
    import torch

    from minerail.io import atomic_output

    with atomic_output(path, keep_name=True) as tmp:
        torch.save({k: v.detach().cpu() for k, v in model.policy.state_dict().items()}, tmp)


def load_agent(run_dir: str | Path):
    """(policy, manifest) of a run folder written by
    :func:`minerail.experiments.deep.train_sb3`, loaded without
    unpickling anything: the manifest is JSON, the policy network is rebuilt from the
    manifest's algorithm, config and ``policy_kwargs`` and filled with the weights of
    ``policy.pt`` read by ``torch.load(weights_only=True)`` (tensors only), after its SHA-256
    matched the manifest's. SB3's own ``model.zip`` (which holds pickled objects) is never
    read here. The policy's ``predict(obs, deterministic=True)`` is SB3's."""
    import torch

    from minerail.config import from_record
    from minerail.io import file_sha256, read_manifest

    run = Path(run_dir)
    mpath = run / MANIFEST
    if not mpath.exists():
        raise ConfigError(f"{str(run)!r} has no {MANIFEST}; it is not a deep RL run folder.")
    manifest = read_manifest(run)  # a damaged one is one clear error
    if not isinstance(manifest, dict) or manifest.get("kind") != "minerail-sb3":
        raise ConfigError(f"{str(mpath)!r} does not describe a Stable-Baselines3 run of "
                          "'minerail train --algo'.")
    if not manifest.get("complete"):
        raise ConfigError(f"{str(run)!r}: the run did not finish (manifest 'complete' is "
                          "false).")
    wpath = run / POLICY_FILE
    digest = manifest.get("files", {}).get("policy_sha256")
    if not wpath.exists() or not digest:
        raise ConfigError(f"{str(run)!r} has no {POLICY_FILE} recorded in its manifest; "
                          "only run folders written by 'minerail train --algo' load.")
    if file_sha256(wpath) != digest:
        raise ConfigError(f"{str(wpath)!r} does not match the SHA-256 in its manifest.")
    algo = str(manifest.get("algo"))
    cls = algo_class(algo)
    kwargs = dict(manifest.get("hyperparameters", {}).get("policy_kwargs") or {})
    allowed = {"net_arch", "log_std_init"}
    if not set(kwargs) <= allowed:
        raise ConfigError(f"manifest policy_kwargs {sorted(set(kwargs) - allowed)} are not "
                          f"supported; allowed: {sorted(allowed)}.")
    from minerail.envs.sb3_vec import near_version

    obs_space, act_space = _policy_spaces(from_record(manifest["config"]), algo,
                                          near_version(manifest.get("near_features", False)),
                                          manifest.get("action"))
    policy = cls.policy_aliases["MlpPolicy"](obs_space, act_space, lambda _: 0.0, **kwargs)
    try:
        state = torch.load(wpath, map_location="cpu", weights_only=True)
        policy.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - a foreign or crafted file: refuse it, run nothing
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:160]
        raise ConfigError(f"{str(wpath)!r} is not a policy of this run's network "
                          f"({first}).") from None
    policy.set_training_mode(False)
    return policy, manifest
