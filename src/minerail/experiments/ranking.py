"""The reward's ranking test bench: the scripted controllers of
:mod:`minerail.control.scripted` run in the environment (issue 11, docs/mdp.md "Ranking")."""

from __future__ import annotations

from typing import Any

from minerail.config import Config
from minerail.control.baselines import run_policy
from minerail.control.scripted import SCRIPTED, make_scripted
from minerail.envs import make


def scripted_returns(cfg: Config, names=SCRIPTED, seeds=(0, 1, 2), scenario: str | None = None,
                     mu0: float | None = None, observation: str = "paper",
                     action: str = "paper") -> dict[str, dict[str, Any]]:
    """Mean return and end reasons of each scripted controller over the seeded episodes of
    the environment made from ``cfg`` (``reset(seed=s)`` for each seed; ``scenario`` fixes
    the obstacle family)."""
    out: dict[str, dict[str, Any]] = {}
    env = make(cfg, observation=observation, action=action, mu0=mu0)
    try:
        for name in names:
            policy = make_scripted(name, cfg, mu0)
            if hasattr(policy, "bind"):
                policy.bind(env)
            returns, ends = [], []
            for s in seeds:
                options = {"scenario": scenario} if scenario is not None else None
                res = run_policy(env, policy, seed=int(s), options=options)
                returns.append(float(res["return"]))
                ends.append(str(res["end_reason"]))
            out[name] = {"mean_return": sum(returns) / len(returns), "returns": returns,
                         "ends": ends}
    finally:
        env.close()
    return out
