"""Action smoothing (paper Fig. 7b, steps 1 to 3; docs/mdp.md "Action smoothing").

If the proposed torque differs from the last applied one by more than the threshold, the
vehicle moves from the last torque toward the proposal by the threshold only, in the direction
step 1 chose. The paper gives no threshold; ours is ``[mdp] smoothing_threshold_nm`` (20 Nm per
10 ms control step: a full swing from -300 to +300 Nm takes 0.3 s).
"""

from __future__ import annotations

import numba as nb


@nb.njit(cache=True, inline="always")
def smooth(previous_nm, proposed_nm, threshold_nm):
    """The torque actually applied after smoothing."""
    delta = proposed_nm - previous_nm
    if delta > threshold_nm:
        return previous_nm + threshold_nm
    if delta < -threshold_nm:
        return previous_nm - threshold_nm
    return proposed_nm
