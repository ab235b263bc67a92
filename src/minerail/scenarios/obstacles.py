"""Obstacles and leading vehicles (paper section III; docs/mdp.md "Obstacles and scenarios"):
sampled per episode, advanced by a compiled update.

Families (``[scenario] kind``):

- ``sudden``: a sudden obstacle (the paper's). It appears at a random time
  ``appear_time_s`` in [appear_time_min_s, appear_time_max_s], ``appear_ahead_m`` (5 m) in front
  of the locomotive, moves away at ``obstacle_speed_mps`` (0.01 m/s) and clears the track after a
  random time in [clear_after_min_s, clear_after_max_s] (the paper gives no rule; without one the
  route could never be completed).
- ``standing``: pedestrians or debris that stand still at a random position in
  [standing_pos_min_m, standing_pos_max_m] from the start and clear after a random time.
- ``leading``: a vehicle ahead (car following). It starts ``lead_gap0_m`` ahead, accelerates at
  ``lead_accel_mps2`` to a random cruise speed in [lead_speed_min_mps, lead_speed_max_mps], may
  stop once at a random position for a random time, then leaves past the destination.
- ``none``: a clear track.
- ``mixed``: one of the four above per episode, uniformly.

Friction: when ``mu0_min`` and ``mu0_max`` are set, mu0 is drawn uniformly per episode.
Positions are those of the locomotive's front and the obstacle's rear; the gap is their
difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from minerail.errors import ConfigError
from minerail.records import param

KINDS = ("none", "sudden", "leading", "standing")
KIND_NONE, KIND_SUDDEN, KIND_LEADING, KIND_STANDING = range(4)

# packed obstacle state
(
    O_KIND,
    O_ACTIVE,  # 1 while on the track
    O_DONE,  # 1 once it has cleared for good
    O_POS,
    O_SPEED,
    O_T_APPEAR,
    O_T_CLEAR,  # absolute time it clears (sudden, standing); inf for leading
    O_AHEAD,
    O_V_TARGET,
    O_ACCEL,
    O_STOP_POS,  # leading: where it stops once (inf: never)
    O_STOP_DUR,
    O_STOP_T0,  # leading: time the stop began (nan: not yet)
    O_EXIT_POS,  # leading: leaves the track beyond this position
) = range(14)
N_OBSTACLE = 14


@dataclass(frozen=True)
class ScenarioParams:
    """What stands in the locomotive's way, and the rail condition, per episode."""

    kind: str = param("sudden", choices=(*KINDS, "mixed"), doc="obstacle family")
    appear_time_min_s: float = param(5.0, 0.0, 1e4, "sudden: earliest appearance")
    appear_time_max_s: float = param(40.0, 0.0, 1e4, "sudden: latest appearance")
    appear_ahead_m: float = param(5.0, 0.0, 1e3, "sudden: distance ahead at appearance (paper)")
    obstacle_speed_mps: float = param(0.01, 0.0, 10.0, "sudden: its speed away (paper)")
    clear_after_min_s: float = param(3.0, 0.0, 1e4, "sudden/standing: shortest stay")
    clear_after_max_s: float = param(10.0, 0.0, 1e4, "sudden/standing: longest stay")
    standing_pos_min_m: float = param(20.0, 0.0, 1e5, "standing: nearest position")
    standing_pos_max_m: float = param(130.0, 0.0, 1e5, "standing: farthest position")
    lead_gap0_m: float = param(15.0, 0.0, 1e4, "leading: initial gap")
    lead_speed_min_mps: float = param(0.8, 0.0, 20.0, "leading: slowest cruise speed")
    lead_speed_max_mps: float = param(2.0, 0.0, 20.0, "leading: fastest cruise speed")
    lead_accel_mps2: float = param(0.3, 0.01, 10.0, "leading: its acceleration and braking")
    lead_stop_probability: float = param(0.5, 0.0, 1.0, "leading: chance it stops once")
    lead_stop_min_s: float = param(2.0, 0.0, 1e4, "leading: shortest stop")
    lead_stop_max_s: float = param(8.0, 0.0, 1e4, "leading: longest stop")
    mu0_min: float = param(math.nan, 0.01, 1.0, "lowest random mu0 (nan: use adhesion.mu0)")
    mu0_max: float = param(math.nan, 0.01, 1.0, "highest random mu0 (nan: use adhesion.mu0)")

    def validate(self, where: str) -> None:
        pairs = [
            ("appear_time_min_s", "appear_time_max_s"),
            ("clear_after_min_s", "clear_after_max_s"),
            ("standing_pos_min_m", "standing_pos_max_m"),
            ("lead_speed_min_mps", "lead_speed_max_mps"),
            ("lead_stop_min_s", "lead_stop_max_s"),
        ]
        for lo, hi in pairs:
            if getattr(self, lo) > getattr(self, hi):
                raise ConfigError(
                    f"{where}.{lo} = {getattr(self, lo)} must not exceed {where}.{hi} = "
                    f"{getattr(self, hi)}."
                )
        if math.isnan(self.mu0_min) != math.isnan(self.mu0_max):
            raise ConfigError(f"{where}.mu0_min and {where}.mu0_max must be set together.")
        if not math.isnan(self.mu0_min) and self.mu0_min > self.mu0_max:
            raise ConfigError(
                f"{where}.mu0_min = {self.mu0_min} must not exceed {where}.mu0_max = "
                f"{self.mu0_max}."
            )

    def check_route(self, destination_m: float, kind: str | None = None,
                    where: str = "scenario") -> None:
        """Reject obstacles that could only be placed beyond the route, for the families that
        ``kind`` (default: ``self.kind``; ``mixed`` means all) can draw. ``destination_m`` comes
        from the caller: the route's end is the control task's (``[mdp]``), above this layer."""
        kind = self.kind if kind is None else kind
        kinds = KINDS if kind == "mixed" else (kind,)
        d = destination_m
        if "standing" in kinds and self.standing_pos_max_m > d:
            raise ConfigError(
                f"{where}.standing_pos_max_m = {self.standing_pos_max_m:g} lies beyond the "
                f"destination at {d:g} m; allowed [standing_pos_min_m, {d:g}].")
        if "leading" in kinds and self.lead_gap0_m >= d:
            raise ConfigError(
                f"{where}.lead_gap0_m = {self.lead_gap0_m:g} puts the leading vehicle beyond the "
                f"destination at {d:g} m; allowed [0, {d:g}).")
        if "sudden" in kinds and self.appear_ahead_m >= d:
            raise ConfigError(
                f"{where}.appear_ahead_m = {self.appear_ahead_m:g} is not shorter than the route "
                f"({d:g} m); allowed [0, {d:g}).")

    @property
    def random_friction(self) -> bool:
        return not math.isnan(self.mu0_min)


def empty_obstacle() -> np.ndarray:
    o = np.zeros(N_OBSTACLE)
    o[O_T_CLEAR] = math.inf
    o[O_STOP_POS] = math.inf
    o[O_STOP_T0] = math.nan
    o[O_EXIT_POS] = math.inf
    o[O_T_APPEAR] = math.inf
    return o


def sample_scenario(
    rng: np.random.Generator, sp: ScenarioParams, destination_m: float, default_mu0: float,
    kind: str | None = None,
) -> tuple[np.ndarray, float, str]:
    """Draw one episode's obstacle and mu0 from ``rng``. Returns (obstacle array, mu0, kind).

    The number and order of draws is fixed per family, so the same generator state always gives
    the same scenario whichever code path (environment or fused trainer) asks."""
    kind = sp.kind if kind is None else kind
    if kind == "mixed":
        kind = KINDS[int(rng.integers(0, len(KINDS)))]
    if kind not in KINDS:
        raise ConfigError(f"scenario kind {kind!r} is not allowed; choose one of "
                          f"{', '.join(KINDS)}, mixed.")
    o = empty_obstacle()
    if kind == "sudden":
        o[O_KIND] = KIND_SUDDEN
        o[O_T_APPEAR] = rng.uniform(sp.appear_time_min_s, sp.appear_time_max_s)
        o[O_T_CLEAR] = o[O_T_APPEAR] + rng.uniform(sp.clear_after_min_s, sp.clear_after_max_s)
        o[O_AHEAD] = sp.appear_ahead_m
        o[O_SPEED] = sp.obstacle_speed_mps
    elif kind == "standing":
        o[O_KIND] = KIND_STANDING
        o[O_T_APPEAR] = 0.0
        o[O_POS] = rng.uniform(sp.standing_pos_min_m, sp.standing_pos_max_m)
        o[O_T_CLEAR] = rng.uniform(sp.clear_after_min_s, sp.clear_after_max_s) + rng.uniform(
            0.0, sp.appear_time_max_s)
        o[O_ACTIVE] = 1.0
    elif kind == "leading":
        o[O_KIND] = KIND_LEADING
        o[O_T_APPEAR] = 0.0
        o[O_ACTIVE] = 1.0
        o[O_POS] = sp.lead_gap0_m
        o[O_V_TARGET] = rng.uniform(sp.lead_speed_min_mps, sp.lead_speed_max_mps)
        o[O_ACCEL] = sp.lead_accel_mps2
        stops = rng.random() < sp.lead_stop_probability
        stop_pos = rng.uniform(sp.lead_gap0_m, max(sp.lead_gap0_m, destination_m))
        stop_dur = rng.uniform(sp.lead_stop_min_s, sp.lead_stop_max_s)
        if stops:
            o[O_STOP_POS] = stop_pos
            o[O_STOP_DUR] = stop_dur
        o[O_EXIT_POS] = destination_m + sp.lead_gap0_m
    mu0 = default_mu0
    if sp.random_friction:
        mu0 = float(rng.uniform(sp.mu0_min, sp.mu0_max))
    return o, mu0, kind


@nb.njit(cache=True, inline="always")
def obstacle_step(o, t, dt, loco_x):
    """Advance the obstacle to time ``t`` (end of a control step of length ``dt``)."""
    kind = int(o[O_KIND])
    if kind == KIND_NONE or o[O_DONE] > 0.0:
        return
    if kind == KIND_SUDDEN:
        if o[O_ACTIVE] == 0.0:
            if t >= o[O_T_APPEAR]:
                o[O_ACTIVE] = 1.0
                o[O_POS] = loco_x + o[O_AHEAD]
        else:
            o[O_POS] += o[O_SPEED] * dt
        if o[O_ACTIVE] > 0.0 and t >= o[O_T_CLEAR]:
            o[O_ACTIVE] = 0.0
            o[O_DONE] = 1.0
    elif kind == KIND_STANDING:
        if t >= o[O_T_CLEAR]:
            o[O_ACTIVE] = 0.0
            o[O_DONE] = 1.0
    elif kind == KIND_LEADING:
        v = o[O_SPEED]
        a = o[O_ACCEL]
        target = o[O_V_TARGET]
        if math.isfinite(o[O_STOP_POS]):
            if math.isnan(o[O_STOP_T0]):
                # brake so as to stop at the stop position
                dist = o[O_STOP_POS] - o[O_POS]
                if dist <= 0.0 or v * v >= 2.0 * a * dist:
                    target = 0.0
                if dist <= 1e-3 or (target == 0.0 and v <= a * dt):
                    v = 0.0
                    o[O_STOP_T0] = t
            elif t - o[O_STOP_T0] < o[O_STOP_DUR]:
                target = 0.0
                v = 0.0
            else:
                o[O_STOP_POS] = math.inf
        if v < target:
            v = min(target, v + a * dt)
        elif v > target:
            v = max(target, v - a * dt)
        o[O_POS] += v * dt
        o[O_SPEED] = v
        if o[O_POS] > o[O_EXIT_POS]:
            o[O_ACTIVE] = 0.0
            o[O_DONE] = 1.0


@nb.njit(cache=True, inline="always")
def gap_ahead(o, loco_x):
    """Distance from the locomotive to the obstacle ahead; inf if none is on the track."""
    if o[O_ACTIVE] > 0.0:
        return o[O_POS] - loco_x
    return math.inf
