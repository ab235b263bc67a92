"""The continuous observation: what a deep agent needs to see, as a float32 vector.

The features are read from the task simulation's state (position, speed, the packed track, the
obstacle and the episode accumulators); nothing here changes the MDP. All values are in SI
units and clipped to the finite bounds of :func:`feature_bounds`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba as nb
import numpy as np

from minerail.config import Config
from minerail.control.limits import next_limit_section
from minerail.control.task import EP_PREV_TORQUE
from minerail.physics.dynamics import section_index
from minerail.scenarios.obstacles import O_ACTIVE, O_POS, O_SPEED

if TYPE_CHECKING:
    import numpy.typing as npt

FEATURE_NAMES = (
    "position_m",  # front of the locomotive along the route
    "speed_mps",
    "limit_mps",  # speed limit of the current section
    "next_limit_mps",  # limit of the next section whose limit differs (current one if none)
    "next_limit_distance_m",  # distance to where it starts (to the end of the track if none)
    "obstacle_gap_m",  # gap to the obstacle ahead, clipped; the upper bound when none
    "obstacle_speed_mps",  # its speed along +x; 0 when none
    "obstacle_present",  # 1 when an obstacle or leading vehicle is on the track
    "destination_distance_m",  # destination - position (negative once past it)
    "previous_torque_nm",  # torque applied in the last step (after smoothing)
)
N_FEATURES = len(FEATURE_NAMES)
(
    F_POSITION,
    F_SPEED,
    F_LIMIT,
    F_NEXT_LIMIT,
    F_NEXT_DIST,
    F_GAP,
    F_OBS_SPEED,
    F_OBS_PRESENT,
    F_DEST_DIST,
    F_PREV_TORQUE,
) = range(N_FEATURES)

SPEED_BOUND_MPS = 20.0  # the range of mdp.initial_speed_mps; far above any limit
GAP_BELOW_M = 10.0  # gaps below -GAP_BELOW_M are clipped (a collision ends the episode at 0)


def feature_bounds(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 bounds of the continuous observation for a config."""
    length = cfg.track.length_m
    vmax = max(s.speed_limit_mps for s in cfg.track.sections)
    m = cfg.mdp
    lo = np.zeros(N_FEATURES)
    hi = np.zeros(N_FEATURES)
    lo[F_POSITION], hi[F_POSITION] = -length, 2.0 * length
    lo[F_SPEED], hi[F_SPEED] = -SPEED_BOUND_MPS, SPEED_BOUND_MPS
    lo[F_LIMIT], hi[F_LIMIT] = 0.0, vmax
    lo[F_NEXT_LIMIT], hi[F_NEXT_LIMIT] = 0.0, vmax
    lo[F_NEXT_DIST], hi[F_NEXT_DIST] = 0.0, 2.0 * length
    lo[F_GAP], hi[F_GAP] = -GAP_BELOW_M, length
    lo[F_OBS_SPEED], hi[F_OBS_SPEED] = -SPEED_BOUND_MPS, SPEED_BOUND_MPS
    lo[F_OBS_PRESENT], hi[F_OBS_PRESENT] = 0.0, 1.0
    lo[F_DEST_DIST], hi[F_DEST_DIST] = -2.0 * length, 2.0 * length
    lo[F_PREV_TORQUE], hi[F_PREV_TORQUE] = m.torque_min_nm, m.torque_max_nm
    return lo.astype(np.float32), hi.astype(np.float32)


@nb.njit(cache=True)
def features(x: float, v: float, track: np.ndarray, obs: np.ndarray, ep: np.ndarray | np.void,
             dest: float, lo: np.ndarray, hi: np.ndarray) -> npt.NDArray[np.float32]:
    """The continuous observation at position ``x`` and speed ``v``, a new float32 array."""
    out = np.empty(N_FEATURES, dtype=np.float32)
    sec = section_index(track, x, 0)
    lim = track[sec].limit
    nxt = lim
    nxt_dist = track[track.shape[0] - 1].end - x
    j = next_limit_section(track, sec, lim, False)  # the next different limit
    if j >= 0:
        nxt = track[j].limit
        nxt_dist = track[j].start - x
    raw = np.empty(N_FEATURES)
    raw[F_POSITION] = x
    raw[F_SPEED] = v
    raw[F_LIMIT] = lim
    raw[F_NEXT_LIMIT] = nxt
    raw[F_NEXT_DIST] = nxt_dist
    if obs[O_ACTIVE] > 0.0:
        raw[F_GAP] = obs[O_POS] - x
        raw[F_OBS_SPEED] = obs[O_SPEED]
        raw[F_OBS_PRESENT] = 1.0
    else:
        raw[F_GAP] = hi[F_GAP]
        raw[F_OBS_SPEED] = 0.0
        raw[F_OBS_PRESENT] = 0.0
    raw[F_DEST_DIST] = dest - x
    raw[F_PREV_TORQUE] = ep[EP_PREV_TORQUE]
    for i in range(N_FEATURES):
        r = raw[i]
        if not math.isfinite(r):  # a failed step: report the bound it went towards
            r = lo[i] if r < 0.0 else hi[i]
        out[i] = min(max(r, lo[i]), hi[i])
    return out
