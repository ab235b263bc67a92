"""Agents: exploration schedules, tabular Q-learning and greedy Q-table policies.

Public API (imported lazily)::

    from minerail.agents import exploration, QLearningAgent, train_q_learning
    from minerail.agents import save_qtable, load_qtable, QTablePolicy
"""

from __future__ import annotations

from typing import Any

_EXPORTS = {
    "exploration": "minerail.agents.schedules",
    "schedule_array": "minerail.agents.schedules",
    "plot_schedules": "minerail.agents.schedules",
    "QLearningAgent": "minerail.agents.qlearning",
    "train_q_learning": "minerail.agents.qlearning",
    "run_episode": "minerail.agents.qlearning",
    "save_qtable": "minerail.agents.qtable",
    "load_qtable": "minerail.agents.qtable",
    "QTablePolicy": "minerail.agents.qtable",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # plain imports, function-local (the package loads its submodules on first use), so that
    # the import graph (import-linter) sees them
    module = _EXPORTS.get(name)
    if module == "minerail.agents.schedules":
        from minerail.agents import schedules

        return getattr(schedules, name)
    if module == "minerail.agents.qlearning":
        from minerail.agents import qlearning

        return getattr(qlearning, name)
    if module == "minerail.agents.qtable":
        from minerail.agents import qtable

        return getattr(qtable, name)
    raise AttributeError(f"module 'minerail.agents' has no attribute {name!r}")
