"""Deep RL through Stable-Baselines3 (the optional ``deep`` extra; imported lazily).

- DQN on a discrete torque grid (``DQN_GRID_NM``: 10 Nm, 61 actions over -300 ... 300 Nm; the
  paper's 601-action grid is far too fine for a Q-network's output layer);
- PPO and SAC on continuous torque (``Box(-1, 1)`` mapped onto the action range);

all on the environment's continuous observation (:mod:`minerail.envs.features`), scaled
affinely from its fixed bounds to [-1, 1] (no running statistics, so a saved model is complete),
and with an action repeat (default 10: one decision per 0.1 s; the physics and the task still
step every 10 ms, and the rewards of the repeated steps are summed). The repeat shortens the
horizon from 15 000 to 1 500 decisions, which is what makes a 150 s episode learnable at all.

A run folder holds the policy network's weights (``policy.pt``, tensors only), a
``manifest.json`` (JSON: algorithm, hyperparameters, config, how the environment was wrapped,
the weights' SHA-256) and SB3's own ``model.zip`` (for resuming with SB3; it holds pickled
objects and is never read here). :func:`load_agent` rebuilds the policy from the manifest and
loads the weights with ``torch.load(weights_only=True)``. Evaluation uses the
task's per-episode metrics (:func:`minerail.analysis.metrics.episode_metrics`), the same as every
other controller's.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from minerail.errors import ConfigError

ALGOS = ("dqn", "ppo", "sac")
DQN_GRID_NM = 10.0
EVAL_EPISODES = 5
MODEL_FILE = "model.zip"
POLICY_FILE = "policy.pt"
MANIFEST = "manifest.json"
METRICS = "metrics.parquet"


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


def make_env(cfg, algo: str, mu0: float | None = None, action_repeat: int | None = None):
    """The training and evaluation environment of ``algo`` (time limit from the config)."""
    import minerail.envs as menvs

    if algo not in ALGOS:
        raise ConfigError(f"--algo {algo!r} is not allowed here; choose one of "
                          f"{', '.join(ALGOS)}.")
    action = DQN_GRID_NM if algo == "dqn" else "continuous"
    env = menvs.make(cfg, observation="continuous", action=action, mu0=mu0)
    repeat = default_action_repeat(algo) if action_repeat is None else action_repeat
    return ScaledObservation(ActionRepeat(env, repeat))


def hyperparameters(algo: str) -> dict[str, Any]:
    """SB3 settings used here (SB3's defaults where not listed), tuned for PPO on ``paper``
    (sudden obstacle, mu0 0.4; the runs are in docs/learning.md, "Deep RL"):

    - ``gamma`` 0.995: with the action repeat of 20 a decision lasts 0.2 s, so the
      discount's horizon 1 / (1 - gamma) = 200 decisions is 40 s, which spans a braking
      manoeuvre and the wait behind a sudden obstacle; 0.99 and 0.995 behaved alike without
      the shield (both overran the destination), behind it 0.995 arrives.
    - networks: SB3's defaults (64 x 64 for PPO, 256 x 256 for SAC and DQN); 16 inputs, and
      the runs' limit was never the network's size.
    - SAC and DQN share the discount, reward scale, repeat and features; they were not
      tuned (see the docs).
    """
    if algo == "dqn":
        # one gradient step per 4 vector steps (8 lanes: 32 decisions); epsilon falls over the
        # first 30 % of the budget, the 61-action grid needs the exploration
        return {"learning_rate": 5e-4, "buffer_size": 300_000, "learning_starts": 2000,
                "batch_size": 256, "gamma": 0.995, "train_freq": 4,
                "target_update_interval": 2000, "exploration_fraction": 0.3,
                "exploration_final_eps": 0.02}
    if algo == "ppo":
        # 16 lanes x 256 decisions = 4096 decisions (82 k env steps) per update, ten epochs of
        # 256-sample minibatches (an update every ~2 s of wall time); ent_coef 0.001: a
        # little entropy; with 0 (and repeat 10) the greedy policy braked to a standstill at
        # the curve and stayed there, with 0.01 (and gamma 0.999) its return stayed flat
        return {"learning_rate": 3e-4, "n_steps": 256, "batch_size": 256, "n_epochs": 10,
                "gamma": 0.995, "gae_lambda": 0.95, "ent_coef": 0.001}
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
    ``minerail train --algo`` without ``--timesteps``. PPO: 20 M, about 14 minutes behind the
    shield at the 24 k env steps/s measured on this project's loaded 2-core machine (its
    training episodes arrived 96 % of the time after 2 M and 100 % from 4 M;
    docs/learning.md, "Deep RL"). SAC: 6 M, about 9 minutes at its unshielded 11 k env
    steps/s. DQN: 6 M, about a minute at its 110 k env steps/s; 12 M made it worse (its greedy
    return fell from 35 at 3 M to -2406). Neither was seen to learn the task untuned."""
    return {"ppo": 20_000_000, "sac": 6_000_000, "dqn": 6_000_000}[algo]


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


def make_vec_env(cfg, algo: str, n_envs: int | None = None, mu0: float | None = None,
                 action_repeat: int | None = None, shield: bool = False,
                 max_episode_steps: int | None = None, reward_scale: float = 1.0,
                 near: bool = True):
    """The training env of ``algo``: ``n_envs`` lanes of the native vector env
    (:class:`~minerail.envs.sb3_vec.MineLocoSB3VecEnv`, one process), with the same action
    grid, action repeat and observation scaling as :func:`make_env`, behind the shield if
    asked."""
    from minerail.envs.sb3_vec import MineLocoSB3VecEnv

    if algo not in ALGOS:
        raise ConfigError(f"--algo {algo!r} is not allowed here; choose one of "
                          f"{', '.join(ALGOS)}.")
    n = default_envs(algo) if n_envs is None else n_envs
    repeat = default_action_repeat(algo) if action_repeat is None else action_repeat
    action = DQN_GRID_NM if algo == "dqn" else "continuous"
    return MineLocoSB3VecEnv(n, cfg, observation="continuous", action=action, mu0=mu0,
                             action_repeat=repeat, scale_observation=True,
                             shield=shield, max_episode_steps=max_episode_steps,
                             reward_scale=reward_scale, near=near)


CURVE = "learning_curve.parquet"
CURVE_PNG = "learning_curve.png"
CURVE_SCENARIOS = 10


def _curve_point(model, cfg, manifest, rngs, env_steps: int, wall_s: float) -> dict[str, Any]:
    """Greedy outcomes of ``model`` on the fixed curve scenarios (one per generator), behind
    the shield if it was trained behind it (the controller it learned to be)."""
    rows = [r for r, _ in evaluate_model(model, manifest, cfg, rngs,
                                         shield=bool(manifest["shield"]))]
    arrived = [r for r in rows if r["destination_reached"]]
    return {"env_steps": int(env_steps), "wall_s": float(wall_s),
            "arrival_rate": len(arrived) / len(rows),
            "collision_rate": sum(r["collisions"] > 0 for r in rows) / len(rows),
            "mean_return": float(np.mean([r["return"] for r in rows])),
            "mean_trip_time_s": (float(np.mean([r["trip_time_s"] for r in arrived]))
                                 if arrived else math.nan),
            "episodes": len(rows)}


def train_sb3(cfg, algo: str, seed: int = 0, out_dir: str | Path = "runs/sb3",
              timesteps: int | None = None, quiet: bool = False,
              action_repeat: int | None = None,
              eval_episodes: int = EVAL_EPISODES, shield: bool = False,
              n_envs: int | None = None, curve_points: int = 10,
              curve_scenarios: int = CURVE_SCENARIOS,
              hyper: dict[str, Any] | None = None,
              reward_scale: float | None = None, near: bool = True) -> dict[str, Any]:
    """Train ``algo`` on ``cfg``'s task for ``timesteps`` environment steps (10 ms control
    steps, summed over the lanes; each decision of the agent is ``action_repeat`` of them) on
    the native vector env, behind the shield if ``shield``; write ``model.zip``,
    ``learning_curve.parquet`` and ``.png`` (greedy outcomes on ``curve_scenarios`` fixed
    scenarios at ``curve_points`` points of the training), ``metrics.parquet`` (greedy
    evaluation on ``eval_episodes`` new scenarios) and ``manifest.json`` into ``out_dir``."""
    import torch

    from minerail.analysis.metrics import summarize
    from minerail.experiments.runio import environment_record
    from minerail.io import write_json, write_parquet

    cls = algo_class(algo)
    steps = default_timesteps(algo) if timesteps is None else int(timesteps)
    if action_repeat is None:
        action_repeat = default_action_repeat(algo)
    if steps < 1:
        raise ConfigError(f"--timesteps = {steps} must be at least 1.")
    if curve_points < 0 or curve_scenarios < 1:
        raise ConfigError("curve_points must be >= 0 and curve_scenarios >= 1.")
    out = Path(out_dir)
    if (out / MANIFEST).exists():
        raise ConfigError(f"--out {str(out)!r} already holds a run; choose another --out.")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # one core per run: runs are parallel, not threads
    scale = default_reward_scale(algo) if reward_scale is None else float(reward_scale)
    venv = make_vec_env(cfg, algo, n_envs, action_repeat=action_repeat, shield=shield,
                        reward_scale=scale, near=near)
    venv.seed(int(seed))
    venv.action_space.seed(int(seed))
    hyper = {**hyperparameters(algo), **(hyper or {})}
    model = cls("MlpPolicy", venv, seed=int(seed), device="cpu", verbose=0, **hyper)
    manifest = {
        "kind": "minerail-sb3", "complete": False, "algo": algo, "seed": int(seed),
        "timesteps": steps, "timesteps_unit": "environment steps (10 ms control steps)",
        "action_repeat": int(action_repeat), "n_envs": venv.num_envs, "shield": bool(shield),
        "reward_scale": scale,
        "action": "grid" if algo == "dqn" else "continuous",
        "dqn_grid_nm": DQN_GRID_NM if algo == "dqn" else None,
        "observation": "continuous, scaled to [-1, 1] from the feature bounds",
        "near_features": bool(near),
        "hyperparameters": hyper, "config": cfg.to_dict(), "config_hash": cfg.hash(),
        "files": {"model": MODEL_FILE, "metrics": METRICS, "learning_curve": CURVE},
        "created_unix": time.time(), **environment_record(),
    }
    curve_rng = np.random.default_rng(int(seed) + 2 * 10**6)
    curve_seeds = [int(curve_rng.integers(2**63)) for _ in range(curve_scenarios)]
    curve: list[dict[str, Any]] = []
    every = steps / curve_points if curve_points else math.inf
    t0 = time.perf_counter()

    ends: dict[str, int] = {}  # training episodes' ends since the last curve point

    def point() -> None:
        rngs = [np.random.default_rng(s) for s in curve_seeds]
        curve.append(_curve_point(model, cfg, manifest, rngs, venv.venv.env_steps,
                                  time.perf_counter() - t0))
        done = sum(ends.values())
        curve[-1]["train_episodes"] = done
        curve[-1]["train_arrival_rate"] = ends.get("destination", 0) / done if done else math.nan
        curve[-1]["train_ends"] = json.dumps(dict(sorted(ends.items())))
        ends.clear()
        if not quiet:
            c = curve[-1]
            print(f"{algo}: {c['env_steps']:,} env steps, {c['wall_s']:.0f} s: greedy arrival "
                  f"{c['arrival_rate']:.0%}, collisions {c['collision_rate']:.0%}, return "
                  f"{c['mean_return']:.1f}; training episodes {c['train_ends']}",
                  file=sys.stderr)

    callback = _budget_callback(venv.venv, steps, every, point, ends)
    model.learn(total_timesteps=steps, progress_bar=False, callback=callback)
    if curve_points and (not curve or curve[-1]["env_steps"] != venv.venv.env_steps):
        point()
    train_s = time.perf_counter() - t0
    model.save(out / MODEL_FILE)  # SB3's format, to resume with SB3; never loaded here
    save_policy(model, out / POLICY_FILE)
    manifest["files"]["policy"] = POLICY_FILE
    manifest["files"]["policy_sha256"] = _file_sha256(out / POLICY_FILE)
    import pandas as pd

    from minerail.analysis.metrics import CODES

    write_parquet(out / CURVE, pd.DataFrame(curve))
    if curve:
        curve_figure(pd.DataFrame(curve), out / CURVE_PNG, f"{algo.upper()} seed {seed}"
                     + (" (shield)" if shield else ""))
    manifest["complete"] = True
    manifest["env_steps"] = int(venv.venv.env_steps)
    manifest["timings"] = {"train_s": train_s}
    write_json(out / MANIFEST, manifest)  # evaluation below loads the run through it
    rng = np.random.default_rng(int(seed) + 10**6)  # scenarios not seen in training
    rngs = [np.random.default_rng(rng.integers(2**63)) for _ in range(eval_episodes)]
    results = evaluate_batch(out, cfg, rngs, shield=shield)
    frame = pd.DataFrame([r for r, _ in results])
    for name, labels in CODES.items():
        frame[name] = [labels[i] for i in frame[name]]
    write_parquet(out / METRICS, frame)
    summary = summarize(frame, last=len(frame))
    manifest["summary"] = summary
    manifest["timings"]["wall_s"] = time.perf_counter() - t0
    write_json(out / MANIFEST, manifest)
    venv.close()
    if not quiet:
        print(f"{algo}: {venv.venv.env_steps:,} environment steps in {train_s:.0f} s; greedy "
              f"evaluation on {eval_episodes} new scenarios: destination reached "
              f"{frame['destination_reached'].mean():.0%}, collisions "
              f"{int(frame['collisions'].sum())}", file=sys.stderr)
    return {"out_dir": str(out), "schedule": algo, "seed": int(seed),
            "episodes": eval_episodes, "path": "sb3", "summary": summary,
            "timings": manifest["timings"],
            "files": {"model": str(out / MODEL_FILE), "metrics": str(out / METRICS),
                      "learning_curve": str(out / CURVE), "manifest": str(out / MANIFEST)}}


def _budget_callback(venv, budget: int, every: float, point, ends: dict[str, int]):
    """An SB3 callback that stops training once the vector env has taken ``budget`` control
    steps, calls ``point()`` each time another ``every`` of them have passed and counts the
    training episodes' end reasons into ``ends``."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Budget(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next_point = every

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                if "end_reason" in info:
                    ends[info["end_reason"]] = ends.get(info["end_reason"], 0) + 1
            if venv.env_steps >= self.next_point and venv.env_steps < budget:
                point()
                while self.next_point <= venv.env_steps:
                    self.next_point += every
            return venv.env_steps < budget

    return Budget()


def curve_figure(frame, path: str | Path, title: str) -> None:
    """Greedy arrival and collision rates and the mean return against environment steps."""
    from minerail.io import pyplot

    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    x = frame["env_steps"] / 1e6
    a1.plot(x, 100 * frame["arrival_rate"], "o-", label="arrival")
    a1.plot(x, 100 * frame["collision_rate"], "s-", label="collision")
    a1.set(xlabel="environment steps (millions)", ylabel="% of greedy episodes", ylim=(-3, 103),
           title=title)
    a1.legend(loc="center right")
    a2.plot(x, frame["mean_return"], "o-", color="C2")
    a2.set(xlabel="environment steps (millions)", ylabel="mean return (greedy)",
           title=f"{int(frame['episodes'].iloc[0])} fixed scenarios")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _policy_spaces(cfg, algo: str, near: bool):
    """(observation space, action space) of the policy of ``algo`` on ``cfg``'s task."""
    from minerail.envs.vector import MineLocoVectorEnv

    action = DQN_GRID_NM if algo == "dqn" else "continuous"
    venv = MineLocoVectorEnv(1, cfg, observation="continuous", action=action,
                             scale_observation=True)
    obs_space = venv.single_observation_space
    if near:
        from minerail.envs.sb3_vec import near_space

        obs_space = near_space(obs_space)
    spaces = obs_space, venv.single_action_space
    venv.close()
    return spaces


def _file_sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_policy(model, path: str | Path) -> None:
    """The policy network's weights alone (a ``state_dict`` of tensors, ``torch.save``)."""
    import torch

    torch.save({k: v.detach().cpu() for k, v in model.policy.state_dict().items()}, path)


def load_agent(run_dir: str | Path):
    """(policy, manifest) of a run folder written by :func:`train_sb3`, loaded without
    unpickling anything: the manifest is JSON, the policy network is rebuilt from the
    manifest's algorithm, config and ``policy_kwargs`` and filled with the weights of
    ``policy.pt`` read by ``torch.load(weights_only=True)`` (tensors only), after its SHA-256
    matched the manifest's. SB3's own ``model.zip`` (which holds pickled objects) is never
    read here. The policy's ``predict(obs, deterministic=True)`` is SB3's."""
    import torch

    from minerail.config import from_mapping
    from minerail.io import read_manifest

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
    if _file_sha256(wpath) != digest:
        raise ConfigError(f"{str(wpath)!r} does not match the SHA-256 in its manifest.")
    algo = manifest.get("algo")
    cls = algo_class(algo)
    kwargs = dict(manifest.get("hyperparameters", {}).get("policy_kwargs") or {})
    allowed = {"net_arch", "log_std_init"}
    if not set(kwargs) <= allowed:
        raise ConfigError(f"manifest policy_kwargs {sorted(set(kwargs) - allowed)} are not "
                          f"supported; allowed: {sorted(allowed)}.")
    obs_space, act_space = _policy_spaces(from_mapping(manifest["config"]), algo,
                                          bool(manifest.get("near_features", False)))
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


def evaluate_batch(run_dir: str | Path, cfg, rngs: Sequence[np.random.Generator],
                   scenario: str | None = None, mu0: float | None = None,
                   shield: bool | None = None
                   ) -> list[tuple[dict[str, Any], dict[str, Any] | None]]:
    """Greedy episodes of a saved agent, one per generator in ``rngs`` (each draws its
    scenario), behind the shield if ``shield`` (None: if the agent was trained behind it).
    Returns (metrics row, shield summary or None) per episode."""
    model, manifest = load_agent(run_dir)
    if shield is None:
        shield = bool(manifest.get("shield", False))
    return evaluate_model(model, manifest, cfg, rngs, scenario, mu0, shield)


def evaluate_model(model, manifest: dict[str, Any], cfg, rngs: Sequence[np.random.Generator],
                   scenario: str | None = None, mu0: float | None = None,
                   shield: bool = False) -> list[tuple[dict[str, Any], dict[str, Any] | None]]:
    """Greedy episodes of ``model`` (trained as ``manifest`` says), one per generator, all
    stepped together as lanes of the native vector env so that one network call per decision
    serves every scenario; each lane's metrics are taken the step its episode ends."""
    import torch

    from minerail.analysis.metrics import episode_metrics
    from minerail.control.rewards import N_TERMS
    from minerail.envs.mine_loco import episode_steps
    from minerail.envs.vector import MineLocoVectorEnv

    torch.set_num_threads(1)
    n = len(rngs)
    if n == 0:
        return []
    algo = manifest["algo"]
    action = DQN_GRID_NM if algo == "dqn" else "continuous"
    venv = MineLocoVectorEnv(n, cfg, observation="continuous", action=action,
                             action_repeat=int(manifest["action_repeat"]),
                             scale_observation=True, shield=shield,
                             max_episode_steps=episode_steps(cfg))
    for env, rng in zip(venv.envs, rngs, strict=True):
        env.np_random = rng
    options = {k: v for k, v in (("scenario", scenario), ("mu0", mu0)) if v is not None}
    near = bool(manifest.get("near_features", False))
    if near:
        from minerail.envs.sb3_vec import near_features

    def observe(o):
        return (near_features(o, venv._scale_lo, venv._scale, cfg.mdp.s_safe_m) if near
                else o)

    obs, _ = venv.reset(options=options or None)
    obs = observe(obs)
    rows: list[tuple[dict[str, Any], dict[str, Any] | None] | None] = [None] * n
    zeros = np.zeros(N_TERMS)
    while any(r is None for r in rows):
        actions, _ = model.predict(obs, deterministic=True)
        a = (np.asarray(actions).reshape(n).astype(np.int64) if algo == "dqn"
             else np.asarray(actions, dtype=np.float64).reshape(n, 1))
        obs, _, terminated, truncated, info = venv.step(a)
        obs = observe(obs)
        for k in np.flatnonzero(terminated | truncated).tolist():
            if rows[k] is None:
                summary = venv.shield_summary(k) if shield else None
                rows[k] = (episode_metrics(venv.lane_sim(k), k + 1, 0.0,
                                           int(info["end_reason"][k]), False, zeros, summary),
                           summary)
    venv.close()
    return rows  # type: ignore[return-value]
