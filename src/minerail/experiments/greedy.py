"""Greedy evaluation during training: every K episodes the run's current Q-table is run
greedily (no exploration, no learning) on a fixed set of seeded scenarios.

The scenarios are the same for every run, schedule, seed and evaluation point (scenario ``i``
of a family is drawn from ``default_rng([EVAL_SEED, family, i])``, the robustness matrix's
generator, :func:`minerail.experiments.cells.scenario_rng`), so two evaluations differ only
in the table. The episodes run on the matrix's compiled greedy loop
(:func:`minerail.experiments.cells.run_cell`); each evaluation is saved in the run folder
as ``greedy/e<episode>.parquet`` (one row per scenario) and ``minerail reproduce`` gathers them
into ``greedy.parquet``. Resume-safe: an evaluation depends only on the table at its episode,
so one redone after a resume writes the same rows.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from minerail.config import Config
from minerail.errors import ConfigError

EVAL_SEED = 99991  # the evaluation scenarios' seed: not a training seed's stream
GREEDY_DIR = "greedy"


@dataclass(frozen=True)
class GreedySpec:
    """What to evaluate: every ``every`` episodes (and after the last), ``scenarios`` per
    family, at ``mu0``; ``t_min_s`` normalises trip times (the minimum-time limit)."""

    every: int
    scenarios: int
    families: tuple[str, ...]
    mu0: float
    t_min_s: float
    seed: int = EVAL_SEED

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["families"] = list(self.families)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GreedySpec:
        return cls(int(d["every"]), int(d["scenarios"]), tuple(d["families"]), float(d["mu0"]),
                   float(d["t_min_s"]), int(d.get("seed", EVAL_SEED)))

    def due(self, episode: int, n_episodes: int) -> bool:
        return self.every > 0 and (episode % self.every == 0 or episode == n_episodes)


def greedy_spec(cfg: Config, every: int, scenarios: int) -> GreedySpec | None:
    """The evaluation of ``cfg``'s task (its obstacle family; ``mixed``: each family), None
    when ``every`` is 0. Checks the options first."""
    if every < 0:
        raise ConfigError(f"--greedy-every = {every} must be >= 0 (0: no greedy evaluation).")
    if scenarios < 1:
        raise ConfigError(f"--greedy-scenarios = {scenarios} must be >= 1.")
    if every == 0:
        return None
    from minerail.control.min_time import t_min
    from minerail.experiments.cells import FAMILIES

    kind = cfg.scenario.kind
    families = FAMILIES if kind == "mixed" else (kind,)
    mu0 = float(cfg.adhesion.mu0)
    return GreedySpec(int(every), int(scenarios), tuple(families), mu0, float(t_min(cfg, mu0)))


def evaluate(cfg: Config, q: np.ndarray, spec: GreedySpec, episode: int) -> pd.DataFrame:
    """The greedy episodes of table ``q`` on ``cfg``'s task on the fixed scenarios, one row per
    scenario."""
    from minerail.experiments.cells import run_cell

    rows = []
    for family in spec.families:  # "q_ieg": run_cell's name for a greedy Q-table, any schedule
        rows += run_cell(cfg, "q_ieg", spec.mu0, family, spec.scenarios, spec.seed,
                         spec.t_min_s, qtable=q)
    frame = pd.DataFrame(rows).drop(columns=["controller", "mu0_cell"], errors="ignore")
    frame.insert(0, "episode", int(episode))
    return frame


def save(out_dir: Path, frame: pd.DataFrame) -> None:
    from minerail.io import write_parquet

    episode = int(frame["episode"].iloc[0])
    write_parquet(Path(out_dir) / GREEDY_DIR / f"e{episode:06d}.parquet", frame)


def load_run(out_dir: Path) -> pd.DataFrame | None:
    """A run folder's greedy evaluations in episode order, None if it has none."""
    parts = sorted((Path(out_dir) / GREEDY_DIR).glob("e*.parquet"))
    if not parts:
        return None
    return pd.concat([pd.read_parquet(p) for p in parts], ignore_index=True)


def warm_up(cfg: Config, n_actions: int) -> None:
    """Compile (or load) the greedy loop once in this process, before workers fork."""
    from minerail.control.states import N_STATES
    from minerail.experiments.cells import run_cell

    short = cfg.replace(**{"mdp.run_time_s": 0.1})

    run_cell(short, "q_ieg", 0.4, "none", 1, 0, 1.0, qtable=np.zeros((N_STATES, n_actions)))
