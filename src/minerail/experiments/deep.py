"""Training and evaluation runs of the Stable-Baselines3 agents of :mod:`minerail.agents.sb3`
(the optional ``deep`` extra): a run folder with the policy's weights, the learning curve,
the greedy evaluation's metrics and a ``manifest.json``. Evaluation uses the task's
per-episode metrics (:func:`minerail.analysis.metrics.episode_metrics`), the same as every
other controller's."""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from minerail.agents.sb3 import (
    ALGOS,
    DQN_GRID_NM,
    MANIFEST,
    MODEL_FILE,
    POLICY_FILE,
    action_kind,
    algo_class,
    default_action_repeat,
    default_reward_scale,
    default_start_spread,
    default_timesteps,
    hyperparameters,
    load_agent,
    make_vec_env,
    save_policy,
)
from minerail.analysis.metrics import CODES, episode_metrics, summarize
from minerail.config import Config
from minerail.control.rewards import N_TERMS
from minerail.envs.mine_loco import check_start_spread, episode_steps
from minerail.envs.vector import MineLocoVectorEnv
from minerail.errors import ConfigError
from minerail.experiments.runio import environment_record
from minerail.io import (
    atomic_output,
    atomic_save_figure,
    atomic_write_json,
    file_sha256,
    pyplot,
    write_parquet,
)

EVAL_EPISODES = 5
METRICS = "metrics.parquet"
CURVE = "learning_curve.parquet"
CURVE_PNG = "learning_curve.png"
CURVE_SCENARIOS = 10
KEEP_RULES = ("best", "last")


def _curve_point(model, cfg: Config, manifest, rngs, env_steps: int,
                 wall_s: float) -> dict[str, Any]:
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


@dataclass(frozen=True)
class DeepSpec:
    """One deep RL run of ``minerail train --algo``, resolved (:func:`deep_spec`): the agent,
    its seed and run folder, the budget in environment steps, the share of training episodes
    started along the route, the policy kept (``"best"`` or ``"last"``), the action
    (``"grid"`` or ``"continuous"``) and whether it trains behind the shield."""

    cfg: Config
    algo: str
    seed: int
    out: Path
    timesteps: int
    start_spread: float
    keep: str
    action: str
    shield: bool = False


def deep_spec(cfg: Config, algo: str, out: str | Path, seed: int | None = None, *,
              timesteps: int | None = None, start_spread: float | None = None,
              keep: str | None = None, action: str | None = None,
              shield: bool = False) -> DeepSpec:
    """The :class:`DeepSpec` of a run, checked and with the algorithm's defaults filled in
    (None: ``training.seed``; :func:`~minerail.agents.sb3.default_timesteps`,
    :func:`~minerail.agents.sb3.default_start_spread`, ``"best"``,
    :func:`~minerail.agents.sb3.action_kind`)."""
    if algo not in ALGOS:
        raise ConfigError(f"--algo {algo!r} is not allowed here; choose one of "
                          f"{', '.join(ALGOS)}.")
    steps = default_timesteps(algo) if timesteps is None else int(timesteps)
    if steps < 1:
        raise ConfigError(f"--timesteps = {steps} must be at least 1.")
    keep = keep or "best"
    if keep not in KEEP_RULES:
        raise ConfigError(f"keep = {keep!r} is not allowed; choose one of "
                          f"{', '.join(KEEP_RULES)}.")
    spread = check_start_spread(default_start_spread(algo) if start_spread is None
                                else start_spread)
    return DeepSpec(cfg, algo, cfg.training.seed if seed is None else int(seed), Path(out),
                    steps, spread, keep, action_kind(algo, action), bool(shield))


def train_deep(spec: DeepSpec, *, quiet: bool = False) -> dict[str, Any]:
    """The deep learners' entry of ``minerail train``: :func:`train_sb3` of ``spec`` with the
    other settings at their defaults. Returns the run's record."""
    return train_sb3(spec.cfg, spec.algo, spec.seed, spec.out, spec.timesteps, quiet,
                     shield=spec.shield, start_spread=spec.start_spread, keep=spec.keep,
                     action=spec.action)


def train_sb3(cfg: Config, algo: str, seed: int = 0, out_dir: str | Path = "runs/sb3",
              timesteps: int | None = None, quiet: bool = False,
              action_repeat: int | None = None,
              eval_episodes: int = EVAL_EPISODES, shield: bool = False,
              n_envs: int | None = None, curve_points: int = 10,
              curve_scenarios: int = CURVE_SCENARIOS,
              hyper: dict[str, Any] | None = None,
              reward_scale: float | None = None, near: bool | int = True,
              start_spread: float | None = None, keep: str = "best",
              action: str | None = None) -> dict[str, Any]:
    """Train ``algo`` on ``cfg``'s task for ``timesteps`` environment steps (10 ms control
    steps, summed over the lanes; each decision of the agent is ``action_repeat`` of them) on
    the native vector env, behind the shield if ``shield``; write ``model.zip``,
    ``learning_curve.parquet`` and ``.png`` (greedy outcomes on ``curve_scenarios`` fixed
    scenarios at ``curve_points`` points of the training), ``metrics.parquet`` (greedy
    evaluation on ``eval_episodes`` new scenarios) and ``manifest.json`` into ``out_dir``.
    ``start_spread`` of the training episodes start along the route (None:
    :func:`~minerail.agents.sb3.default_start_spread`); ``near``: the feature set of
    :func:`~minerail.envs.sb3_vec.near_features` (True the current one). ``keep``: which
    policy ``policy.pt`` holds and the evaluation runs, ``"best"`` (the curve point that
    arrived most often net of collisions, then with the highest mean return; the last policy
    without curve points) or ``"last"``; ``model.zip`` always holds the end of the training
    (to resume it). ``action``: ``"grid"`` or ``"continuous"`` (None: DQN the grid, PPO and
    SAC continuous; :func:`~minerail.agents.sb3.action_kind`)."""
    import torch

    cls = algo_class(algo)
    steps = default_timesteps(algo) if timesteps is None else int(timesteps)
    if action_repeat is None:
        action_repeat = default_action_repeat(algo)
    if steps < 1:
        raise ConfigError(f"--timesteps = {steps} must be at least 1.")
    if curve_points < 0 or curve_scenarios < 1:
        raise ConfigError("curve_points must be >= 0 and curve_scenarios >= 1.")
    action = action_kind(algo, action)
    if keep not in KEEP_RULES:
        raise ConfigError(f"keep = {keep!r} is not allowed; choose one of "
                          f"{', '.join(KEEP_RULES)}.")
    hyper = {**hyperparameters(algo), **(hyper or {})}
    sb3_kwargs = sb3_arguments(hyper)  # checked before anything is written
    start_spread = check_start_spread(default_start_spread(algo) if start_spread is None
                                      else start_spread)
    out = Path(out_dir)
    if (out / MANIFEST).exists():
        raise ConfigError(f"--out {str(out)!r} already holds a run; choose another --out.")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # one core per run: runs are parallel, not threads
    scale = default_reward_scale(algo) if reward_scale is None else float(reward_scale)
    venv = make_vec_env(cfg, algo, n_envs, action_repeat=action_repeat, shield=shield,
                        reward_scale=scale, near=near, start_spread=start_spread,
                        action=action)
    venv.seed(int(seed))
    venv.action_space.seed(int(seed))
    model = cls("MlpPolicy", venv, seed=int(seed), device="cpu", verbose=0, **sb3_kwargs)
    manifest = {
        "kind": "minerail-sb3", "complete": False, "algo": algo, "seed": int(seed),
        "timesteps": steps, "timesteps_unit": "environment steps (10 ms control steps)",
        "action_repeat": int(action_repeat), "n_envs": venv.num_envs, "shield": bool(shield),
        "reward_scale": scale,
        "action": action,
        "dqn_grid_nm": DQN_GRID_NM if action == "grid" else None,  # the grid step, any algo
        "observation": "continuous, scaled to [-1, 1] from the feature bounds",
        "near_features": venv.near, "start_spread": venv.venv.start_spread,
        "hyperparameters": hyper, "config": cfg.to_dict(), "config_hash": cfg.hash(),
        "files": {"model": MODEL_FILE, "metrics": METRICS, "learning_curve": CURVE},
        "created_unix": time.time(), **environment_record(cfg),
    }
    curve_rng = np.random.default_rng(int(seed) + 2 * 10**6)
    curve_seeds = [int(curve_rng.integers(2**63)) for _ in range(curve_scenarios)]
    curve: list[dict[str, Any]] = []
    every = steps / curve_points if curve_points else math.inf
    t0 = time.perf_counter()

    ends: dict[str, int] = {}  # training episodes' ends since the last curve point
    best: dict[str, Any] = {}  # the kept curve point: its score, index and weights

    def point() -> None:
        rngs = [np.random.default_rng(s) for s in curve_seeds]
        curve.append(_curve_point(model, cfg, manifest, rngs, venv.venv.env_steps,
                                  time.perf_counter() - t0))
        done = sum(ends.values())
        curve[-1]["train_episodes"] = done
        curve[-1]["train_arrival_rate"] = ends.get("destination", 0) / done if done else math.nan
        curve[-1]["train_ends"] = json.dumps(dict(sorted(ends.items())))
        ends.clear()
        c = curve[-1]
        score = (c["arrival_rate"] - c["collision_rate"], c["mean_return"])
        if keep == "best" and ("score" not in best or score > best["score"]):
            best.update(score=score, index=len(curve) - 1, env_steps=c["env_steps"],
                        weights={k: v.detach().clone()
                                 for k, v in model.policy.state_dict().items()})
        if not quiet:
            print(f"{algo}: {c['env_steps']:,} env steps, {c['wall_s']:.0f} s: greedy arrival "
                  f"{c['arrival_rate']:.0%}, collisions {c['collision_rate']:.0%}, return "
                  f"{c['mean_return']:.1f}; training episodes {c['train_ends']}",
                  file=sys.stderr)

    callback = _budget_callback(venv.venv, steps, every, point, ends)
    model.learn(total_timesteps=steps, progress_bar=False, callback=callback)
    if curve_points and (not curve or curve[-1]["env_steps"] != venv.venv.env_steps):
        point()
    train_s = time.perf_counter() - t0
    with atomic_output(out / MODEL_FILE) as tmp:
        model.save(tmp)  # SB3's format, to resume with SB3; never loaded here
    manifest["kept"] = {"rule": keep, "curve_point": None, "env_steps": venv.venv.env_steps}
    if best:
        model.policy.load_state_dict(best["weights"])
        manifest["kept"].update(curve_point=best["index"], env_steps=best["env_steps"])
    for i, c in enumerate(curve):
        c["kept"] = best.get("index", len(curve) - 1) == i
    save_policy(model, out / POLICY_FILE)
    manifest["files"]["policy"] = POLICY_FILE
    manifest["files"]["policy_sha256"] = file_sha256(out / POLICY_FILE)
    import pandas as pd

    write_parquet(out / CURVE, pd.DataFrame(curve))
    if curve:
        curve_figure(pd.DataFrame(curve), out / CURVE_PNG, f"{algo.upper()} seed {seed}"
                     + (" (shield)" if shield else ""))
    manifest["complete"] = True
    manifest["env_steps"] = int(venv.venv.env_steps)
    manifest["timings"] = {"train_s": train_s}
    atomic_write_json(out / MANIFEST, manifest)  # evaluation below loads the run through it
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
    atomic_write_json(out / MANIFEST, manifest)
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


def sb3_arguments(hyper: dict[str, Any]) -> dict[str, Any]:
    """SB3's keyword arguments from the JSON settings ``hyper``: a ``learning_rate`` written
    ``"linear:X"`` is X falling linearly to 0 over the training (SB3 calls the schedule with
    the share of the training still to come, 1 -> 0)."""
    out = dict(hyper)
    lr = out.get("learning_rate")
    if isinstance(lr, str):
        kind, _, value = lr.partition(":")
        try:
            lr0 = float(value)
        except ValueError:
            lr0 = math.nan
        if kind != "linear" or not (math.isfinite(lr0) and lr0 > 0.0):
            raise ConfigError(f"learning_rate = {lr!r} is not allowed; give a positive number "
                              "or 'linear:X' (X falling linearly to 0).")
        out["learning_rate"] = lambda remaining: lr0 * remaining
    return out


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
    atomic_save_figure(path, fig, dpi=110)
    plt.close(fig)


def seeds_figure(run_dirs: Sequence[str | Path], path: str | Path) -> dict[str, Any]:
    """The learning curves of several runs of one algorithm (e.g. seeds) in one figure:
    greedy arrival (solid) and the training episodes' arrival (dashed), greedy collisions and
    the greedy mean return, against environment steps. Reads each run's manifest and
    ``learning_curve.parquet``; returns what was drawn (run, label, algo, seed, shield,
    points). Runs of the same algorithm and seed are labelled with their folder's name too."""

    from minerail.io import read_manifest, read_table

    runs = []
    for d in run_dirs:
        folder = Path(d)
        manifest = read_manifest(folder) if (folder / MANIFEST).exists() else None
        if not isinstance(manifest, dict) or manifest.get("kind") != "minerail-sb3":
            raise ConfigError(f"{str(folder)!r} is not a run folder of 'minerail train --algo' "
                              f"(no {MANIFEST} of a deep RL run).")
        if not (folder / CURVE).exists():
            raise ConfigError(f"{str(folder)!r} has no {CURVE} (trained with curve_points 0 "
                              "or unfinished).")
        runs.append((folder, manifest, read_table(folder / CURVE)))
    if not runs:
        raise ConfigError("no run folders given.")
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), constrained_layout=True)
    drawn = []
    labels = [f"{m['algo']} seed {m['seed']}" + (" (shield)" if m.get("shield") else "")
              for _, m, _ in runs]
    for i, (folder, m, frame) in enumerate(runs):
        x = frame["env_steps"] / 1e6
        # two runs of one algorithm and seed (other settings) are told apart by their folders
        label = labels[i] if labels.count(labels[i]) == 1 else f"{folder.name}: {labels[i]}"
        c = f"C{i}"
        axes[0].plot(x, 100 * frame["arrival_rate"], "o-", color=c, label=label)
        if "train_arrival_rate" in frame:
            axes[0].plot(x, 100 * frame["train_arrival_rate"], "--", color=c, alpha=0.6)
        axes[1].plot(x, 100 * frame["collision_rate"], "s-", color=c, label=label)
        axes[2].plot(x, frame["mean_return"], "o-", color=c, label=label)
        if "kept" in frame and frame["kept"].any():  # the policy the run folder holds
            k = frame["kept"].to_numpy()
            axes[2].plot(x[k], frame["mean_return"][k], "*", color="k", markersize=13,
                         zorder=5, label="kept" if i == 0 else None)
        drawn.append({"run": str(folder), "label": label, "algo": m["algo"], "seed": m["seed"],
                      "shield": bool(m.get("shield")), "points": len(frame)})
    n = int(runs[0][2]["episodes"].iloc[0])
    axes[0].set(xlabel="environment steps (millions)", ylim=(-3, 103),
                ylabel="% arriving",
                title=f"arrival: greedy, {n} fixed scenarios (solid);\ntraining episodes, "
                "spread starts included (dashed)")
    axes[1].set(xlabel="environment steps (millions)", ylabel="% of greedy episodes",
                ylim=(-3, 103), title="greedy collisions")
    axes[2].set(xlabel="environment steps (millions)", ylabel="mean return (greedy)",
                title="greedy return")
    axes[0].title.set_fontsize(10)
    axes[2].legend(loc="lower right", fontsize=8)
    atomic_save_figure(Path(path), fig, dpi=110)
    plt.close(fig)
    return {"figure": str(path), "runs": drawn}


def greedy_lanes(model, manifest: dict[str, Any], cfg: Config, n: int, shield: bool = False):
    """``n`` lanes of the native vector env wrapped as ``model`` was trained (``manifest``: its
    action, repeat, near features; the config's run time), and ``act(obs)``: the greedy
    actions of ``model`` for an observation of those lanes, shaped for their ``step``. The one
    place a saved agent meets the env (the evaluation, the learning curve, the figures)."""
    import torch

    torch.set_num_threads(1)
    grid = action_kind(manifest["algo"], manifest.get("action")) == "grid"
    venv = MineLocoVectorEnv(n, cfg, observation="continuous",
                             action=DQN_GRID_NM if grid else "continuous",
                             action_repeat=int(manifest["action_repeat"]),
                             scale_observation=True, shield=shield,
                             max_episode_steps=episode_steps(cfg))
    from minerail.envs.sb3_vec import NearMap, near_version

    near = near_version(manifest.get("near_features", False))
    scaling = venv.observation_scaling
    assert scaling is not None  # made with scale_observation=True above
    near_map = NearMap(cfg, scaling, near)

    def act(obs: np.ndarray) -> np.ndarray:
        if near:
            obs = near_map(obs, venv.lane_mu0)
        actions, _ = model.predict(obs, deterministic=True)
        if grid:
            return np.asarray(actions).reshape(n).astype(np.int64)
        return np.asarray(actions, dtype=np.float64).reshape(n, 1)

    return venv, act


def evaluate_batch(run_dir: str | Path, cfg: Config, rngs: Sequence[np.random.Generator],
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


def evaluate_model(model, manifest: dict[str, Any], cfg: Config,
                   rngs: Sequence[np.random.Generator], scenario: str | None = None,
                   mu0: float | None = None, shield: bool = False
                   ) -> list[tuple[dict[str, Any], dict[str, Any] | None]]:
    """Greedy episodes of ``model`` (trained as ``manifest`` says), one per generator, all
    stepped together as lanes of the native vector env so that one network call per decision
    serves every scenario; each lane's metrics are taken the step its episode ends."""
    n = len(rngs)
    if n == 0:
        return []
    venv, act = greedy_lanes(model, manifest, cfg, n, shield)
    for env, rng in zip(venv.envs, rngs, strict=True):
        env.np_random = rng
    options = {k: v for k, v in (("scenario", scenario), ("mu0", mu0)) if v is not None}
    obs, _ = venv.reset(options=options or None)
    rows: list[tuple[dict[str, Any], dict[str, Any] | None] | None] = [None] * n
    zeros = np.zeros(N_TERMS)
    while any(r is None for r in rows):
        obs, _, terminated, truncated, info = venv.step(act(obs))
        for k in np.flatnonzero(terminated | truncated).tolist():
            if rows[k] is None:
                summary = venv.shield_summary(k) if shield else None
                rows[k] = (episode_metrics(venv.lane_sim(k), k + 1, 0.0,
                                           int(info["end_code"][k]), False, zeros, summary),
                           summary)
    venv.close()
    return rows  # type: ignore[return-value]
