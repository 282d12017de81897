"""Robot-packable placements: every policy chooses only among placements the arm can make.

Two layers, both from bpp_arm.reachability:

1. `reach_mask`: the precomputed reachability map, looked up for every candidate at once (the
   TCP at the candidate's top-face centre, its yaw, in its container), and the suction tool's
   straight descend against the observed stacks as the planning scene grows them: candidates
   the arm cannot reach without a link or tool collision with the cell, or whose tool would
   meet a neighbour, are masked before the policy sees them.
2. `select`: the policy picks among the rest; its choice is first looked at quickly
   (`quick(index)`, optional: the straight descend against the observed stacks), then
   planned in full against them (`check(index)`: None when the plan clears, else the
   reason); a choice that fails is masked and the policy asked again, at most `tries` full
   plans (and `quick_tries` quick refusals, which cost a few ms each).

The agent node uses these (its `robot_packable` parameter).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from bpp_sim.packing.candidates import Candidates, ORIENTATIONS

# How many of the policy's choices are planned in full before the box counts as unplaceable.
REFINE_TRIES = 5
# How many choices a quick look (select's `quick`) may refuse before the rest go to the full
# check without it.
QUICK_TRIES = 20


def candidate_tcp(cands: Candidates, cell: float, box_height: float, release: float,
                  orientations: str
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, top, yaw index) of the TCP (the parcel's top-face centre, its container's frame,
    m) for every candidate: centred on its cells, its bottom on the drop height plus the
    release height, yaw index 1 where the box's length and width are swapped."""
    x = (cands.x + cands.size[:, 0] / 2.0) * cell
    y = (cands.y + cands.size[:, 1] / 2.0) * cell
    top = cands.z * cell + box_height + release
    swapped = np.array([perm[0] == 1 for perm in ORIENTATIONS[orientations]], dtype=bool)
    yaw = swapped[np.clip(cands.orientation, 0, len(swapped) - 1)].astype(int)
    return x, y, top, yaw


def reach_mask(checker, cands: Candidates, mask: np.ndarray, cell: float,
               box_height: float, release: float, orientations: str,
               heightmaps_m=None) -> np.ndarray:
    """mask AND the reachability map AND (heightmaps_m given: every container's observed
    heights, m) the suction tool's descend clear of the grown stacks (checker:
    bpp_arm.reachability.PlaceChecker). A few array look-ups for all candidates."""
    out = np.asarray(mask, dtype=bool).copy()
    idx = np.flatnonzero(out)
    if idx.size == 0:
        return out
    x, y, top, yaw = candidate_tcp(cands, cell, box_height, release, orientations)
    k = cands.container[idx]
    ok = checker.mask(k, x[idx], y[idx], top[idx], yaw[idx])
    if heightmaps_m is not None:
        ok &= checker.tool_clear(checker.tool_columns(heightmaps_m), k, x[idx], y[idx],
                                 top[idx])
    out[idx] = ok
    return out


def select(policy, obs: dict, info: dict, check: Callable[[int], str | None] | None,
           tries: int = REFINE_TRIES, quick: Callable[[int], str | None] | None = None,
           quick_tries: int = QUICK_TRIES) -> tuple[int | None, float, list[str]]:
    """(action, score, reasons of the choices that failed); action None when none of `tries`
    choices could be planned (they are masked in info['action_mask']). quick: a cheap look
    before the swept check (None: go on to it), whose refusals are masked without counting
    toward `tries`, `quick_tries` of them at most."""
    if check is None:
        action, score = policy.select(obs, info)
        return action, score, []
    mask = info['action_mask']
    reasons: list[str] = []
    planned = quick_refused = 0
    while planned < tries and mask.any():
        action, score = policy.select(obs, info)
        if quick is not None and quick_refused < quick_tries:
            why = quick(int(action))
            if why is not None:
                quick_refused += 1
                reasons.append(why)
                mask[int(action)] = False
                continue
        planned += 1
        why = check(int(action))
        if why is None:
            return int(action), float(score), reasons
        reasons.append(why)
        mask[int(action)] = False
    return None, 0.0, reasons
