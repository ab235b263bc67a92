"""Gymnasium environments of minerail.

``import minerail`` registers ``minerail/MineLoco-v0`` (the class is imported only when an env
is made). Its registered time limit is the paper preset's run time (150 s = 15000 steps of
10 ms); :func:`make` sets ``max_episode_steps`` from the config's own ``[mdp] run_time_s``:

>>> import minerail.envs
>>> env = minerail.envs.make("paper-45s")   # TimeLimit of 4500 steps
>>> env.spec.max_episode_steps
4500
"""

from __future__ import annotations

from typing import Any

ENV_ID = "minerail/MineLoco-v0"
ENTRY_POINT = "minerail.envs.mine_loco:MineLocoEnv"
VECTOR_ENTRY_POINT = "minerail.envs.vector:MineLocoVectorEnv"
PAPER_EPISODE_STEPS = 15000  # paper preset: run_time_s 150 / dt_control_s 0.01

__all__ = ["ENV_ID", "MineLocoEnv", "MineLocoVectorEnv", "make", "make_vec",
           "max_episode_steps", "register_envs"]


def register_envs() -> None:
    """Register the environments with Gymnasium (idempotent). Also the target of the
    ``gymnasium.envs`` entry point for Gymnasium versions that load plugins."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT,
                 max_episode_steps=PAPER_EPISODE_STEPS, kwargs={"config": "paper"})


def max_episode_steps(config: Any = "paper") -> int:
    """The time limit in steps for a config: ceil(run_time_s / dt_control_s)."""
    from minerail.config import resolve
    from minerail.envs.mine_loco import episode_steps

    return episode_steps(resolve(config))


def make(config: Any = "paper", **kwargs: Any):
    """``gymnasium.make(ENV_ID, config=config, **kwargs)`` with ``max_episode_steps`` set from
    the config's run time (unless given)."""
    import gymnasium

    register_envs()
    kwargs.setdefault("max_episode_steps", max_episode_steps(config))
    return gymnasium.make(ENV_ID, config=config, **kwargs)


def make_vec(num_envs: int, config: Any = "paper", **kwargs: Any):
    """``gymnasium.make_vec(ENV_ID, num_envs, config=config, **kwargs)`` (the native
    :class:`~minerail.envs.vector.MineLocoVectorEnv`) with ``max_episode_steps`` set from the
    config's run time (unless given)."""
    import gymnasium

    register_envs()
    kwargs.setdefault("max_episode_steps", max_episode_steps(config))
    return gymnasium.make_vec(ENV_ID, num_envs=num_envs, config=config, **kwargs)


def __getattr__(name: str):
    if name == "MineLocoEnv":
        from minerail.envs.mine_loco import MineLocoEnv

        return MineLocoEnv
    if name == "MineLocoVectorEnv":
        from minerail.envs.vector import MineLocoVectorEnv

        return MineLocoVectorEnv
    raise AttributeError(f"module 'minerail.envs' has no attribute {name!r}")
