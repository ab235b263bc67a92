"""The oracle table: the best controller the paper's 16-state space can hold (issue 11 item 7).

A tabular policy on the paper's MDP is one torque per state. The oracle is the table found by a
cross-entropy search over those 16 torques, each candidate run greedily through the compiled
evaluation loop of :mod:`minerail.experiments.cells` (exactly as a learned Q-table is
evaluated: :func:`~minerail.experiments.cells.run_episode` in Q-table mode, smoothing and
physics included) on seeded scenarios, scored by the task's own mean return:

1. a Gaussian per state over the torque range, its mean at the table the reward's speed modes
   suggest (:func:`mode_table`: the highest torque where speeding up is rewarded, the lowest
   where slowing down is, 0 where the speed should hold; a start from 0 everywhere, tried
   first, converged to standing still), standard deviation half the range;
2. each iteration draws ``population`` tables (torques clipped to the range, snapped to the
   action grid), scores each on the same ``scenarios`` seeded scenarios (common random
   numbers: the comparison between tables is paired), keeps the ``elite`` best, and refits
   the Gaussians to them (with a floor of ``min_std_nm`` on the standard deviation, so that
   the search does not collapse before the last iteration);
3. the best table ever scored is the oracle.

The table is written as a Q-table (one-hot rows: 1 at the state's torque, 0 elsewhere), so that
``minerail evaluate --qtable`` and ``--matrix`` run it like any learned table. States the
search never visits keep their mean torque. Defaults: 12 iterations of 32 tables on 16
scenarios, about two minutes on one core for the paper preset.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from minerail.config import Config
from minerail.control import states as st
from minerail.errors import ConfigError, SimulationError

ORACLE_SEED_STREAM = 1103  # scenarios of the search: default_rng([seed, 1103, i])


def one_hot_table(torques_nm: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """A Q-table whose greedy action in state ``s`` is the grid torque nearest to
    ``torques_nm[s]``."""
    q = np.zeros((st.N_STATES, grid.shape[0]))
    for s in range(st.N_STATES):
        q[s, int(np.argmin(np.abs(grid - torques_nm[s])))] = 1.0
    return q


def mode_table(cfg: Config) -> np.ndarray:
    """The torque per state that the speed term's mode asks for (the search's start)."""
    from minerail.control import rewards as rw

    m = cfg.mdp
    by_mode = {rw.ACCELERATE: m.torque_max_nm, rw.DECELERATE: m.torque_min_nm, rw.HOLD: 0.0,
               rw.NONE: 0.0}
    return np.array([by_mode[int(k)] for k in rw.SPEED_MODE], dtype=np.float64)


def table_torques(q: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return grid[np.argmax(q, axis=1)]


class TableScorer:
    """Scores tables greedily on fixed seeded scenarios with the compiled matrix loop."""

    def __init__(self, cfg: Config, mu0: float, family: str | None, scenarios: int, seed: int):
        from minerail.agents.qlearning import new_tree
        from minerail.control.sim import TaskSim
        from minerail.envs.mine_loco import episode_steps

        self.cfg = cfg
        self.sim = TaskSim(cfg, mu0=mu0)
        self.mu0 = float(mu0)
        self.family = family
        self.scenarios = int(scenarios)
        self.seed = int(seed)
        self.grid = cfg.mdp.action_grid()
        self.max_steps = episode_steps(cfg)
        self.tmax, self.tcnt = new_tree(st.N_STATES, self.grid.shape[0])

    def episodes(self, q: np.ndarray) -> list[dict[str, Any]]:
        """Per scenario: return, end code, steps, trip time."""
        from minerail.agents import prng
        from minerail.agents.qlearning import tree_build
        from minerail.control.shield import N_COUNTERS
        from minerail.control.task import EP_RETURN
        from minerail.experiments.cells import MODE_QTABLE, Policy, Shield, run_episode
        from minerail.experiments.fused import Episode, physics_of

        sim, lo = self.sim, self.sim.loco
        tree_build(q, self.tmax, self.tcnt)
        m = self.cfg.mdp
        out = []
        for i in range(self.scenarios):
            rng = np.random.default_rng([self.seed, ORACLE_SEED_STREAM, i])
            state0 = sim.reset(rng, self.family, self.mu0)
            qrng = prng.seed_state(np.random.SeedSequence([self.seed, 7919, i]))
            policy = Policy(MODE_QTABLE, np.zeros(1), np.zeros(1), np.zeros((1, 3)), q,
                            self.tmax, self.tcnt, qrng, float(m.torque_min_nm),
                            float(m.torque_step_nm))
            end, steps = run_episode(policy, Shield(False, np.zeros(1), np.zeros(N_COUNTERS)),
                                     physics_of(lo), sim.task,
                                     Episode(sim.obs, sim.ep, sim.terms),
                                     (state0, self.max_steps))
            out.append({"return": float(sim.ep[EP_RETURN]), "end": int(end),
                        "steps": int(steps), "time_s": float(lo.state[0])})
        return out

    def score(self, q: np.ndarray) -> float:
        return float(np.mean([e["return"] for e in self.episodes(q)]))


def search_oracle(cfg: Config, mu0: float | None = None, family: str | None = None,
                  scenarios: int = 16, iterations: int = 12, population: int = 32,
                  elite: int = 6, min_std_nm: float = 10.0, seed: int = 0,
                  log=None) -> dict[str, Any]:
    """The cross-entropy search of the module docstring. Returns the table, its torques, the
    score history and the settings."""
    if scenarios < 1 or iterations < 1 or population < 2 or not 1 <= elite < population:
        raise ConfigError("the oracle search needs scenarios >= 1, iterations >= 1, "
                          "population >= 2 and 1 <= elite < population.")
    mu0 = cfg.adhesion.mu0 if mu0 is None else float(mu0)
    scorer = TableScorer(cfg, mu0, family, scenarios, seed)
    m = cfg.mdp
    lo_t, hi_t = m.torque_min_nm, m.torque_max_nm
    rng = np.random.default_rng([seed, 4243])
    mean = mode_table(cfg)
    std = np.full(st.N_STATES, 0.5 * (hi_t - lo_t))
    best_q, best_score = None, -math.inf
    history = []
    t0 = time.perf_counter()
    for it in range(iterations):
        cand = np.clip(mean + std * rng.standard_normal((population, st.N_STATES)), lo_t, hi_t)
        if it == 0:
            cand[0] = mean  # the start itself and standing still are candidates
            cand[1] = 0.0
        scores = np.empty(population)
        tables = []
        for k in range(population):
            q = one_hot_table(cand[k], scorer.grid)
            tables.append(q)
            scores[k] = scorer.score(q)
            if scores[k] > best_score:
                best_score, best_q = float(scores[k]), q
        order = np.argsort(-scores, kind="stable")[:elite]
        elite_t = np.array([table_torques(tables[k], scorer.grid) for k in order])
        mean = elite_t.mean(axis=0)
        std = np.maximum(elite_t.std(axis=0), min_std_nm)
        history.append({"iteration": it + 1, "best": float(scores.max()),
                        "elite_mean": float(scores[order].mean()), "best_so_far": best_score})
        if log is not None:
            log(f"oracle search {it + 1}/{iterations}: best {scores.max():.1f}, elite mean "
                f"{scores[order].mean():.1f}, best so far {best_score:.1f}")
    if best_q is None:  # every candidate scored nan
        raise SimulationError("the oracle search scored no candidate table (every score was "
                              "not a number)")
    return {"q": best_q, "torques_nm": table_torques(best_q, scorer.grid).tolist(),
            "score": best_score, "history": history, "seconds": time.perf_counter() - t0,
            "settings": {"mu0": mu0, "family": family, "scenarios": scenarios,
                         "iterations": iterations, "population": population, "elite": elite,
                         "min_std_nm": min_std_nm, "seed": seed}}


def save_oracle(path: str | Path, res: dict[str, Any], cfg: Config) -> Path:
    """Write the oracle as a Q-table file (with its search record in the metadata)."""
    from minerail.agents.qtable import save_qtable

    meta = {"kind": "oracle", "config_hash": cfg.hash(), "score": res["score"],
            "torques_nm": res["torques_nm"], "history": res["history"],
            "settings": res["settings"], "seconds": res["seconds"],
            "states": list(st.STATE_NAMES)}
    p, _ = save_qtable(path, res["q"], meta, cfg.mdp.action_grid())
    return p
