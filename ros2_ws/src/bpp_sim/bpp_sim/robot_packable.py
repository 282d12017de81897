"""Robot-packable placements: every policy chooses only among placements the arm can make.

Two layers, both from bpp_arm.reachability:

1. `reach_mask`: the precomputed reachability map, looked up for every candidate at once (the
   TCP at the candidate's top-face centre, its yaw, in its container), and the suction tool's
   straight descend against the observed stacks as the planning scene grows them: candidates
   the arm cannot reach without a link or tool collision with the cell, or whose tool would
   meet a neighbour, are masked before the policy sees them.
   When the mask leaves none of the generator's candidates, `reachable_extremes` offers the
   extreme points of the region the arm reaches instead: every position the rules allow and
   the arm reaches, kept where it is blocked toward -x and -y (by a higher neighbour, a wall,
   or a position the arm cannot reach). The generator's points assume a robot that reaches
   everywhere; these are its points for this arm (an empty container's origin corner may be
   out of the arm's reach low, the place beside it a few centimetres in is not).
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

from bpp_sim.packing.candidates import Candidates, heightmap_candidates, ORIENTATIONS

# The parcel's bottom this far above its rest when the cup lets go (m): the agent node's
# release_height default, which the physics env's arm mode and the masks plan with.
RELEASE_HEIGHT = 0.01
# How far (m) the release keeps the box from the walls and from every observed point above its
# bottom (bpp_sim.physics.placement.clear_release): the agent node's release_clearance default,
# which the physics env's arm mode releases with too.
RELEASE_CLEARANCE = 0.004
# At most this many reachable extreme points are offered (the lowest kept): the policy scores
# them like any candidate set.
MAX_REACHABLE_EXTREMES = 256
# Where the suction cup may hold a parcel on its top face, as fractions of the room it has
# there along the container's x and y (grasp_room): the centre first, then the middles of the
# sides, then the corners. Off its centre, the cup keeps the wrist and the tool clear of a
# wall or a taller neighbour that a narrow parcel's centre is too close to.
GRASPS = ((0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0),
          (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))
# The farthest (m, per axis) the cup holds a parcel off its top-face centre: the grip's lever
# on the parcel's weight stays short.
MAX_GRASP_OFFSET = 0.10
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


def grasp_room(box_lw: tuple[float, float], yaw: np.ndarray,
               cup_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """How far (m, container x and y) the cup's centre may move off the top-face centre of
    each candidate (yaw: its yaw index) with the whole cup on the face: half the parcel's
    extent there less the cup's radius, at most MAX_GRASP_OFFSET."""
    length, width = (float(v) for v in box_lw)
    ext_x = np.where(yaw == 1, width, length)
    ext_y = np.where(yaw == 1, length, width)
    room = [np.clip(e / 2.0 - cup_radius, 0.0, MAX_GRASP_OFFSET) for e in (ext_x, ext_y)]
    return room[0], room[1]


def reach_mask(checker, cands: Candidates, mask: np.ndarray, cell: float,
               box_height: float, release: float, orientations: str,
               heightmaps_m=None, box_lw: tuple[float, float] | None = None) -> np.ndarray:
    """mask AND the reachability map AND (heightmaps_m given: every container's observed
    heights, m) the suction tool's descend clear of the grown stacks (checker:
    bpp_arm.reachability.PlaceChecker). A few array look-ups for all candidates.

    box_lw (the parcel's length and width as it arrives, m): the cup may also hold the parcel
    off its centre, at the GRASPS points of its top face, the centre first; a candidate is
    kept when one of them passes, and that grasp is written to cands.grasp (the cup's point
    from the top-face centre, container frame, m). Without it, the centre only."""
    out = np.asarray(mask, dtype=bool).copy()
    cands.grasp = np.zeros((len(cands), 2))
    idx = np.flatnonzero(out)
    if idx.size == 0:
        return out
    x, y, top, yaw = candidate_tcp(cands, cell, box_height, release, orientations)
    k, x, y, top, yaw = cands.container[idx], x[idx], y[idx], top[idx], yaw[idx]
    columns = None if heightmaps_m is None else checker.tool_columns(heightmaps_m)
    # Without the parcel's footprint the cup has no room off the centre: the centre only.
    room_x, room_y = (np.zeros(idx.size), np.zeros(idx.size)) if box_lw is None else \
        grasp_room(box_lw, yaw, checker.scene.config.tool_radius)
    ok = np.zeros(idx.size, dtype=bool)
    for fx, fy in GRASPS:
        todo = ~ok
        if (fx or fy) and not ((room_x[todo] > 0) | (room_y[todo] > 0)).any():
            break
        gx, gy = fx * room_x[todo], fy * room_y[todo]
        k_, x_, y_, top_ = k[todo], x[todo] + gx, y[todo] + gy, top[todo]
        passed = checker.mask(k_, x_, y_, top_, yaw[todo])
        if columns is not None:
            passed &= checker.tool_clear(columns, k_, x_, y_, top_)
        sel = np.flatnonzero(todo)[passed]
        cands.grasp[idx[sel]] = np.stack([gx[passed], gy[passed]], axis=1)
        ok[sel] = True
        if ok.all():
            break
    out[idx] = ok
    return out


Reach = Callable[[Candidates, np.ndarray], np.ndarray]


def reachable_extremes(heightmaps: np.ndarray, box: tuple[int, int, int],
                       container_height: int, reach: Reach,
                       limit: int = MAX_REACHABLE_EXTREMES, **setting
                       ) -> tuple[Candidates, np.ndarray]:
    """Candidates at the extreme points of the region the arm reaches, with their mask.

    Every grid position of `box` (cells) the rules of `setting` (heightmap_candidates'
    keywords, the generator's own ignored) allow is passed to `reach` (candidates, mask ->
    mask: what the arm reaches, e.g. `reach_mask`); of those it keeps, the ones blocked toward
    -x and toward -y (the neighbour there is a wall, rests higher, or is not kept) are
    returned in generation order: at most `limit` of them, the lowest kept."""
    setting = {k: v for k, v in setting.items()
               if k not in ('generator', 'max_candidates', 'snap', 'snap_onto')}
    grid, mask = heightmap_candidates(heightmaps, box, container_height, generator='grid',
                                      **setting)
    n = grid.count
    if n == 0 or not mask[:n].any():
        return Candidates.empty(0), np.zeros(0, dtype=bool)
    ok = np.zeros(len(mask), dtype=bool)
    ok[:n] = np.asarray(reach(grid, mask), dtype=bool)[:n] & mask[:n]
    keep = np.zeros(n, dtype=bool)
    hms = np.asarray(heightmaps)
    shape = hms.shape[-2:]
    # One (container, orientation) at a time: its positions on the container's grid.
    part = grid.container[:n].astype(np.int64) * 64 + grid.orientation[:n]
    for key in np.unique(part[ok[:n]]):
        idx = np.flatnonzero(part == key)
        x, y, z = grid.x[idx], grid.y[idx], grid.z[idx]
        reached = np.zeros(shape, dtype=bool)
        zmap = np.full(shape, np.iinfo(np.int32).max, dtype=np.int64)
        reached[x, y] = ok[idx]
        zmap[x, y] = z
        px, py = np.maximum(x - 1, 0), np.maximum(y - 1, 0)
        blocked_x = (x == 0) | ~reached[px, y] | (zmap[px, y] > z)
        blocked_y = (y == 0) | ~reached[x, py] | (zmap[x, py] > z)
        keep[idx] = ok[idx] & blocked_x & blocked_y
    chosen = np.flatnonzero(keep)
    chosen = chosen[np.argsort(grid.z[chosen], kind='stable')][:limit]
    chosen.sort()
    return grid.take(chosen), np.ones(len(chosen), dtype=bool)


def packable_candidates(cands: Candidates, mask: np.ndarray, reach: Reach,
                        heightmaps: np.ndarray, box: tuple[int, int, int],
                        container_height: int, extremes: bool = True,
                        limit: int = MAX_REACHABLE_EXTREMES, **setting
                        ) -> tuple[Candidates, np.ndarray, bool]:
    """(candidates, mask, whether the region's extreme points were offered): `reach` applied
    to the generator's candidates; when it leaves none (and `extremes`), the region's extreme
    points instead (`reachable_extremes`, the rules of `setting`)."""
    mask = reach(cands, mask)
    if mask.any() or not extremes:
        return cands, mask, False
    cands, mask = reachable_extremes(heightmaps, box, container_height, reach, limit,
                                     **setting)
    return cands, mask, True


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
