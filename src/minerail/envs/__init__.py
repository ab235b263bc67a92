"""Gymnasium environments of minerail.

``import minerail`` registers ``minerail/MineLoco-v2`` (the objective reward, the default),
``minerail/MineLoco-v1`` (the objective as first built, without the price per second over a
limit) and ``minerail/MineLoco-v0`` (the paper's eq. 7 reward in its ``mine`` reading, as first
built); the class is imported only when an env is made. Each env truncates at its config's own run
time (``[mdp] run_time_s``; the paper preset: 150 s = 15000 steps of 10 ms, ``paper-45s``:
4500), through ``gymnasium.make`` and
``gymnasium.make_vec`` alike; :func:`make` and :func:`make_vec` do the same and take
``max_episode_steps`` to change it:

>>> import gymnasium, minerail
>>> gymnasium.make("minerail/MineLoco-v2", config="paper-45s").spec.max_episode_steps
4500
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import gymnasium

ENV_ID = "minerail/MineLoco-v2"
ENV_ID_V1 = "minerail/MineLoco-v1"
ENV_ID_V0 = "minerail/MineLoco-v0"
ENTRY_POINT = "minerail.envs.mine_loco:make_env"
VECTOR_ENTRY_POINT = "minerail.envs.vector:MineLocoVectorEnv"
_ENTRY_POINTS = {ENV_ID: (ENTRY_POINT, VECTOR_ENTRY_POINT),
                 ENV_ID_V1: ("minerail.envs.mine_loco:make_env_v1",
                             "minerail.envs.vector:make_vector_env_v1"),
                 ENV_ID_V0: ("minerail.envs.mine_loco:make_env_v0",
                             "minerail.envs.vector:make_vector_env_v0")}

__all__ = ["ENV_ID", "ENV_ID_V0", "ENV_ID_V1", "MineLocoEnv", "MineLocoVectorEnv", "env_id_of",
           "make", "make_vec", "max_episode_steps", "register_envs"]


def register_envs() -> None:
    """Register the environments with Gymnasium (idempotent). Also the target of the
    ``gymnasium.envs`` entry point for Gymnasium versions that load plugins."""
    from gymnasium.envs.registration import register, registry

    # no registered max_episode_steps: the time limit is the config's run time, which the
    # entry point (a TimeLimit of it) and the vector env apply themselves
    for env_id, (entry, vector_entry) in _ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry, vector_entry_point=vector_entry,
                     kwargs={"config": "paper"})


def env_id_of(config: Any = "paper") -> str:
    """The env id (and version) whose reward a config's runs use: ``minerail/MineLoco-v2`` for
    the ``objective`` reading, ``minerail/MineLoco-v1`` for it without the price per second
    over a limit (``reward.overspeed_cost_per_s = 0``, v1's reward), ``minerail/MineLoco-v0``
    for the eq. 7 readings (``mine``, ``paper-literal``). Commands write it into their
    manifests."""
    from minerail.config import resolve

    cfg = resolve(config)
    if cfg.mdp.reading != "objective":
        return ENV_ID_V0
    return ENV_ID if cfg.reward.overspeed_cost_per_s > 0.0 else ENV_ID_V1


def max_episode_steps(config: Any = "paper") -> int:
    """The time limit in steps for a config: ceil(run_time_s / dt_control_s)."""
    from minerail.config import resolve
    from minerail.envs.mine_loco import episode_steps

    return episode_steps(resolve(config))


def make(config: Any = "paper", max_episode_steps: int | None = None, **kwargs: Any
         ) -> gymnasium.Env:
    """``gymnasium.make(ENV_ID, config=config, **kwargs)``: truncated at the config's run time,
    or after ``max_episode_steps`` control steps when given (the env's own time limit, so
    that ``info["end_reason"]`` says ``truncated`` there too)."""
    import gymnasium

    register_envs()
    return gymnasium.make(ENV_ID, config=config, time_limit_steps=max_episode_steps, **kwargs)


def make_vec(num_envs: int, config: Any = "paper", **kwargs: Any) -> gymnasium.vector.VectorEnv:
    """``gymnasium.make_vec(ENV_ID, num_envs, config=config, **kwargs)`` (the native
    :class:`~minerail.envs.vector.MineLocoVectorEnv`), truncated at the config's run time
    unless ``max_episode_steps`` is given."""
    import gymnasium

    register_envs()
    return gymnasium.make_vec(ENV_ID, num_envs=num_envs, config=config, **kwargs)


def __getattr__(name: str) -> Any:
    if name == "MineLocoEnv":
        from minerail.envs.mine_loco import MineLocoEnv

        return MineLocoEnv
    if name == "MineLocoVectorEnv":
        from minerail.envs.vector import MineLocoVectorEnv

        return MineLocoVectorEnv
    raise AttributeError(f"module 'minerail.envs' has no attribute {name!r}")
