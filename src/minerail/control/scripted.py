"""Scripted controllers the reward must rank as a mine would (issue 11, docs/mdp.md "Ranking").

Each is a :class:`~minerail.control.baselines.Policy` (``reset(info)``, ``act(obs, info)``)
reading only the environment's ``info``, so it runs in any observation mode:

- ``pi``: the PI baseline of :mod:`minerail.control.baselines`;
- ``timid``: the same PI controller planning on half of every speed limit;
- ``stop_midway``: the PI controller with its destination halfway along the route (it stops
  there and holds with the brake);
- ``idle``: no torque at all;
- ``full_throttle``: the highest torque of the action range, always;
- ``reverser``: the PI controller for ``reverse_after_s`` (10 s), then the lowest torque of
  the action range for good: it brakes electrically to a stop, and at standstill the driver
  throws the reverser (:func:`~minerail.physics.dynamics.set_reverser`, which the realistic
  vehicle accepts only at standstill), so the same command now drives it backwards; the ideal
  reversible motor of ``paper-ideal`` runs backwards without the reverser.

The ranking a mine wants, and the test of the reward (tests/test_ranking.py): pi > timid >
idle, and idle above full_throttle and reverser; stop_midway lies between pi and idle.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from minerail.control.baselines import PIController
from minerail.control.task import TaskSetup
from minerail.errors import ConfigError

SCRIPTED = ("pi", "timid", "stop_midway", "idle", "full_throttle", "reverser")


def _half_limits(cfg: TaskSetup):
    track = cfg.track.to_mapping()
    for sec in track["sections"]:
        sec["speed_limit_mps"] = 0.5 * float(sec["speed_limit_mps"])
    return cfg.with_track(track)


class ConstantTorque:
    """The same torque every step."""

    def __init__(self, torque_nm: float, name: str):
        self.torque = float(torque_nm)
        self.name = name

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        pass

    def act(self, obs, info: Mapping[str, Any]) -> tuple[float, float]:
        return self.torque, 0.0


class Reverser:
    """The PI controller until ``reverse_after_s``, then the lowest torque for good."""

    name = "reverser"

    def __init__(self, cfg: TaskSetup, mu0: float | None = None, reverse_after_s: float = 10.0):
        self.pi = PIController(cfg, mu0)
        self.after = float(reverse_after_s)
        self.tmin = float(cfg.mdp.torque_min_nm)
        self.loco = None

    def bind(self, env) -> None:
        """The locomotive whose reverser this driver throws (``env`` a MineLocoEnv, possibly
        wrapped)."""
        self.loco = env.unwrapped.sim.loco

    def reset(self, info: Mapping[str, Any] | None = None) -> None:
        self.pi.reset(info)

    def act(self, obs, info: Mapping[str, Any]) -> tuple[float, float]:
        if float(info["time_s"]) < self.after:
            return self.pi.act(obs, info)
        if self.loco is not None:
            from minerail.physics.dynamics import set_reverser

            set_reverser(self.loco.state, self.loco.p, -1.0)  # refused unless standing
        return self.tmin, 0.0


def make_scripted(name: str, cfg: TaskSetup, mu0: float | None = None):
    """The scripted controller ``name`` (one of :data:`SCRIPTED`) for ``cfg``."""
    if name == "pi":
        return PIController(cfg, mu0)
    if name == "timid":
        policy = PIController(_half_limits(cfg), mu0)
        policy.name = "timid"
        return policy
    if name == "stop_midway":
        dest = cfg.mdp.destination(cfg.track)
        # the controller's own view of the route ends halfway (its scenario is irrelevant)
        view = cfg.replace(**{"mdp.destination_m": 0.5 * dest, "scenario.kind": "none"})
        policy = PIController(view, mu0)
        policy.name = "stop_midway"
        return policy
    if name == "idle":
        return ConstantTorque(0.0, "idle")
    if name == "full_throttle":
        return ConstantTorque(cfg.mdp.torque_max_nm, "full_throttle")
    if name == "reverser":
        return Reverser(cfg, mu0)
    raise ConfigError(f"scripted controller {name!r} is not known; choose one of "
                      f"{', '.join(SCRIPTED)}.")
