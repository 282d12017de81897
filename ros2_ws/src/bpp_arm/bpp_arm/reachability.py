"""Which placements the arm can make without a collision: a precomputed reachability map of
each container, refined by the planner's full, swept check for the few placements a policy
wants.

`ReachabilityMap` holds, per container, per node of a grid over its floor (every 5 cm from one
node inside the walls to one node inside, and every 5 mm between a wall's first two nodes,
where a wrist's few millimetres decide) and per yaw (0 and pi/2 in the container frame), the
lowest TCP height (the parcel's top above the container's floor, m) from which the straight
descend from above the walls is free of collisions of the arm's links and the tool with the
cell (every container, the conveyor, the pedestal; no stack), per IK branch of MAP_BRANCHES
(the ready pose's and its wrist flip, which between them reach the arm-side strip and the far
side low) and either way round (the suction cup is symmetric). Below the lower of the two
heights, or at a node never reached, the place is masked. Built once per layout and collision
settings with the planning scene's queries, and cached on disk (BPP_CACHE_DIR, else
~/.cache/bpp_cell).

`PlaceChecker` is what the agent uses: `mask(...)` (a vectorised map look-up for every
candidate), `tool_clear(...)` (the suction tool's straight descend against the observed
stacks, grown as the planning scene grows them, for every candidate at once),
`descend_check(...)` (a quick look at one choice's straight descend against the stacks on a
few branches) and `plan(...)` (the full pick-and-place against the scene with the observed
stacks, bpp_arm.planning, the plans descending on the branch that reaches first).
bpp_sim.robot_packable's `select` is the refine loop.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

from bpp_arm.collision import CollisionConfig, dilate, NOISE_FLOOR, PlanningScene
from bpp_arm.kinematics import inverse_batch
from bpp_arm.layout import CellLayout, READY_BRANCH
from bpp_arm.planning import (_tool0_pose, grasp_in_parcel, PickPlaceConfig, PickPlacePlan,
                              plan_pick_and_place, WRIST_BIT)

YAWS = (0.0, math.pi / 2)
# How many of the planner's alternatives the refine check tries (the arm node tries them
# all, so what the check accepts, the arm node plans too).
CHECK_ALTERNATIVES = 10
# IK branches the map counts: the ready pose's and its wrist flip (same shoulder and elbow),
# whose forearm comes down on the container's side of the arm-side wall where the ready
# branch's passes through its top. A map over every branch offered places (by the arm-side
# wall near the container's ends, elbow or shoulder flipped) that the refine check then
# refused after all its alternatives.
MAP_BRANCHES = (READY_BRANCH, READY_BRANCH ^ WRIST_BIT)
# The agent's checks keep this much more clearance (m) than the arm node's 1 cm: the arm node
# plans the same goal again from the measured joints (a few mrad from the ready pose), and a
# plan the check passed by a hair must still pass there.
CHECK_MARGIN = 0.005
# Spacing (m) of the postures `PlaceChecker.descend_check` looks at along a descend, and the
# IK branches it tries, in order: the map's, then the shoulder turned over (5: elbow and wrist
# as the ready branch sees them from the other side; 7), which reaches past a stack standing
# between the base and the place.
DESCEND_STEP = 0.1
DESCEND_BRANCHES = MAP_BRANCHES + (READY_BRANCH ^ 7, READY_BRANCH ^ 5)


def map_nodes(length: float, cell: float = 0.05, band_step: float = 0.005) -> np.ndarray:
    """Node coordinates (m) along a container side of this length: every `cell` from one cell
    inside each wall, and every `band_step` between each wall's first two nodes."""
    grid = cell * np.arange(1, int(round(length / cell)))
    band = np.arange(cell + band_step, 2 * cell - 1e-9, band_step) if band_step > 0 else []
    nodes = np.concatenate([grid, band, length - np.asarray(band)])
    return np.unique(np.round(nodes, 9))


@dataclass
class ReachabilityMap:
    """Lowest reachable TCP height per container, map node and container yaw (inf: none)."""

    xs: np.ndarray              # (nx,) node x (m, container frame), increasing
    ys: np.ndarray              # (ny,) node y
    min_top: np.ndarray         # (n_containers, nx, ny, 2) m above each container's floor
    height_step: float          # m between the heights checked
    cell: float = 0.05          # the regular grid's spacing (m)
    # Per branch of `branches` (MAP_BRANCHES): (n_containers, nx, ny, 2, len(branches)); its
    # minimum over the branches is min_top.
    branch_top: np.ndarray | None = None
    branches: tuple[int, ...] = ()

    def nodes(self) -> tuple[np.ndarray, np.ndarray]:
        """x and y (m, container frame) of the map's nodes."""
        return self.xs, self.ys

    def lookup(self, container: np.ndarray, x: np.ndarray, y: np.ndarray, top: np.ndarray,
               yaw_index: np.ndarray) -> np.ndarray:
        """Whether TCP positions (x, y container frame, top above its floor, m) at yaw index
        0 / 1 are reachable: at or above the map's height at each of the (up to four) nodes
        around the position (a position between nodes is as hard as the harder; the swept
        check of the chosen placement refines it). Vectorised: a few array look-ups for any
        number of positions."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        k = np.asarray(container, int)
        w = np.asarray(yaw_index, int)
        return np.asarray(top, float) >= self._need(self.min_top, k, x, y, w) - 1e-9

    def _need(self, m: np.ndarray, k, x, y, w) -> np.ndarray:
        """The hardest of the (up to four) nodes around each position in table m."""
        nx, ny = len(self.xs), len(self.ys)
        # The nodes at or just below and at or just above each position (one node when it is
        # on one), clipped to the outermost nodes.
        xl = np.clip(np.searchsorted(self.xs, x + 1e-9, 'right') - 1, 0, nx - 1)
        xh = np.clip(np.searchsorted(self.xs, x - 1e-9, 'left'), 0, nx - 1)
        yl = np.clip(np.searchsorted(self.ys, y + 1e-9, 'right') - 1, 0, ny - 1)
        yh = np.clip(np.searchsorted(self.ys, y - 1e-9, 'left'), 0, ny - 1)
        return np.maximum(np.maximum(m[k, xl, yl, w], m[k, xl, yh, w]),
                          np.maximum(m[k, xh, yl, w], m[k, xh, yh, w]))

    def place_branch(self, container: int, x: float, y: float, top: float,
                     yaw_index: int) -> int | None:
        """The first of `branches` that reaches the TCP position (as `lookup` judges it), or
        None (none does, or the map has no per-branch table)."""
        if self.branch_top is None:
            return None
        for i, b in enumerate(self.branches):
            need = self._need(self.branch_top[..., i], np.array([int(container)]),
                              np.array([float(x)]), np.array([float(y)]),
                              np.array([int(yaw_index)]))
            if float(top) >= float(need[0]) - 1e-9:
                return int(b)
        return None

    def coverage(self, container: int, heights: np.ndarray) -> np.ndarray:
        """(len(heights), 2) share of a container's regular-grid nodes reachable at each TCP
        height, per yaw."""
        h = np.asarray(heights, float)
        on_x = np.isclose(np.mod(self.xs / self.cell + 0.5, 1.0), 0.5)
        on_y = np.isclose(np.mod(self.ys / self.cell + 0.5, 1.0), 0.5)
        grid = self.min_top[container][np.ix_(on_x, on_y)]
        return (h[:, None, None, None] >= grid[None]).mean(axis=(1, 2))


def disc_max(grid: np.ndarray, radius: int) -> np.ndarray:
    """Each cell the highest of the cells within `radius` cells of it (a disc; edges
    clamped), vectorised."""
    g = np.asarray(grid, dtype=float)
    if radius <= 0:
        return g.copy()
    p = np.pad(g, radius, mode='edge')
    n, m = g.shape
    out = g.copy()
    for dx in range(-radius, radius + 1):
        for dy in range(-radius, radius + 1):
            if dx * dx + dy * dy <= radius * radius:
                np.maximum(out, p[radius + dx:radius + dx + n, radius + dy:radius + dy + m],
                           out=out)
    return out


def _stacks_key(heightmaps_m) -> tuple:
    """What set_stacks built from: every heightmap's shape and bytes (None for none)."""
    return tuple(None if hm is None else (np.shape(hm), hashlib.sha1(
        np.ascontiguousarray(hm, dtype=float).tobytes()).hexdigest())
        for hm in (heightmaps_m or []))


def _key(layout: CellLayout, robot: str, config: CollisionConfig, cell: float,
         height_step: float, band_step: float) -> str:
    # The map has no stack: only what the links and the tool clear matters. The last item is
    # the map's format version (7: built with every part of a cell of more than 16 parts).
    scene = {k: v for k, v in asdict(config).items() if not k.startswith('stack')}
    text = json.dumps([asdict(layout), robot, scene, cell, height_step, band_step,
                       list(MAP_BRANCHES), 7],
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _cache_path(key: str) -> Path:
    base = os.environ.get('BPP_CACHE_DIR') or os.path.join(
        os.environ.get('XDG_CACHE_HOME') or os.path.expanduser('~/.cache'), 'bpp_cell')
    return Path(base) / 'reach' / f'reach_{key}.npz'


def build_map(scene: PlanningScene, cell: float = 0.05, height_step: float = 0.05,
              cache: bool = True, band_step: float = 0.005) -> ReachabilityMap:
    """The reachability map of every container of the scene's layout (walls, no stack)."""
    lay = scene.layout
    key = _key(lay, scene.robot, scene.config, cell, height_step, band_step)
    path = _cache_path(key)
    if cache and path.is_file():
        data = np.load(path)
        return ReachabilityMap(data['xs'], data['ys'], data['min_top'],
                               float(data['height_step']), float(data['cell']),
                               data['branch_top'], tuple(int(b) for b in data['branches']))
    length, width, height = lay.container_size
    xs = map_nodes(length, cell, band_step)
    ys = map_nodes(width, cell, band_step)
    # From above the walls down to the floor, top first.
    tops = np.arange(height + height_step, -1e-9, -height_step)
    branch_top = np.full((lay.n_containers, len(xs), len(ys), len(YAWS), len(MAP_BRANCHES)),
                         np.inf)
    scene.set_stacks(None)
    for c in range(lay.n_containers):
        for k, yaw in enumerate(YAWS):
            place_yaw = lay.place_yaw(yaw, c)
            for i, x in enumerate(xs):
                for j, y in enumerate(ys):
                    points = lay.container_to_base(np.stack([np.full_like(tops, x),
                                                             np.full_like(tops, y), tops], 1),
                                                   c)
                    branch_top[c, i, j, k] = _lowest_clear(scene, points, tops, place_yaw)
    min_top = branch_top.min(axis=-1)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f'.{os.getpid()}.tmp.npz')
        np.savez(tmp, xs=xs, ys=ys, cell=cell, min_top=min_top, height_step=height_step,
                 branch_top=branch_top, branches=np.array(MAP_BRANCHES))
        os.replace(tmp, path)
    return ReachabilityMap(xs, ys, min_top, height_step, cell, branch_top, MAP_BRANCHES)


def _lowest_clear(scene: PlanningScene, points: np.ndarray, tops: np.ndarray,
                  place_yaw: float) -> np.ndarray:
    """Per branch of MAP_BRANCHES, the lowest top reached along the vertical line (points
    from the top down) without a collision of the links or the tool, either way round; inf
    when not even the top is clear."""
    best = np.full(len(MAP_BRANCHES), math.inf)
    tcp = scene.layout.tcp_offset
    for yaw in (place_yaw, place_yaw + math.pi):
        poses = np.stack([_tool0_pose(p, yaw, tcp) for p in points])
        sols, valid = inverse_batch(poses, scene.robot)
        for i, b in enumerate(MAP_BRANCHES):
            if best[i] <= tops[-1] + 1e-9:
                continue
            lowest = math.inf
            for n in range(len(points)):
                if not valid[n, b] or scene.check(sols[n, b][None], every=True) is not None:
                    break
                lowest = tops[n]
            best[i] = min(best[i], lowest)
    return best


class PlaceChecker:
    """The reachability mask and the swept check, in the container frames of the layout."""

    def __init__(self, layout: CellLayout | None = None, robot: str = 'ur10',
                 collision: CollisionConfig | None = None,
                 config: PickPlaceConfig | None = None, map_cell: float = 0.05) -> None:
        self.layout = layout or CellLayout()
        self.robot = robot
        if collision is None:
            collision = CollisionConfig(clearance=CollisionConfig().clearance + CHECK_MARGIN)
        self.scene = PlanningScene(self.layout, robot, collision)
        self.config = config or PickPlaceConfig(robot=robot, tcp_offset=self.layout.tcp_offset)
        self.map = build_map(self.scene, cell=map_cell)
        self.ready = self.layout.ready_q(robot)
        self._stacks_key: tuple | None = None
        self._last_descend: tuple | None = None

    def close(self) -> None:
        self.scene.close()

    def pick_in_base(self, frame_id: str, position, yaw: float
                     ) -> tuple[np.ndarray, float] | None:
        """A pick pose stamped in `world`, `container_k` or base -> (TCP in base, yaw); None
        for a frame the layout does not know."""
        frames = {'base': (0.0, 0.0, 0.0, 0.0), '': (0.0, 0.0, 0.0, 0.0),
                  **self.layout.frames()}
        if frame_id not in frames:
            return None
        from bpp_arm.layout import pose_matrix
        t = pose_matrix(*frames[frame_id])
        p = t[:3, :3] @ np.asarray(position, float) + t[:3, 3]
        return p, float(yaw + frames[frame_id][3])

    def mask(self, container: np.ndarray, x_m: np.ndarray, y_m: np.ndarray,
             top_m: np.ndarray, yaw_index: np.ndarray) -> np.ndarray:
        """Reachable per candidate: TCP (the parcel's top-face centre) at x, y, top (m, its
        container's frame), yaw index 0 (along the container) or 1 (turned by pi/2)."""
        return self.map.lookup(container, x_m, y_m, top_m, yaw_index)

    def tool_columns(self, heightmaps_m) -> list[np.ndarray | None]:
        """Per container, the highest grown stack (m) within the suction tool's radius plus
        the clearance of each cell: the stack as the planning scene builds it (edge cells
        left out, grown by stack_dilation cells, raised by stack_margin), its maximum over a
        disc. None for an empty container. Once per decision: `tool_clear` looks it up."""
        cfg = self.scene.config
        out: list[np.ndarray | None] = []
        for hm in (heightmaps_m or []):
            if hm is None or np.size(hm) == 0:
                out.append(None)
                continue
            h = np.array(hm, dtype=float)
            cell = self.layout.container_size[0] / h.shape[0]
            h[:1, :] = h[-1:, :] = 0.0
            h[:, :1] = h[:, -1:] = 0.0
            grown = dilate(h, cfg.stack_dilation)
            grown = np.where(grown > NOISE_FLOOR, grown + cfg.stack_margin, 0.0)
            r = int(math.floor((cfg.tool_radius + cfg.clearance) / cell + 0.5))
            out.append(disc_max(grown, r))
        return out

    def tool_clear(self, columns, container: np.ndarray, x_m: np.ndarray, y_m: np.ndarray,
                   top_m: np.ndarray) -> np.ndarray:
        """Per candidate: the suction tool comes straight down to its TCP (x, y, top, m, its
        container's frame) clear of the grown stack (columns: `tool_columns`)."""
        k = np.asarray(container, int)
        ok = np.ones(np.shape(k), dtype=bool)
        clearance = self.scene.config.clearance
        for c, col in enumerate(columns):
            sel = k == c
            if col is None or not sel.any():
                continue
            cell = self.layout.container_size[0] / col.shape[0]
            i = np.clip((np.asarray(x_m, float)[sel] / cell).astype(int), 0, col.shape[0] - 1)
            j = np.clip((np.asarray(y_m, float)[sel] / cell).astype(int), 0, col.shape[1] - 1)
            # The cup face keeps the clearance above what is under the tool's disc too.
            ok[sel] = col[i, j] <= np.asarray(top_m, float)[sel] - clearance + 1e-9
        return ok

    def _set_stacks(self, heightmaps_m) -> None:
        # The refine loop checks several choices against the same heightmaps: the stacks are
        # built once for them.
        key = _stacks_key(heightmaps_m)
        if key != self._stacks_key:
            self.scene.set_stacks(heightmaps_m)
            self._stacks_key = key

    def descend_check(self, container: int, centre: np.ndarray,
                      size: tuple[float, float, float], yaw_index: int, heightmaps_m,
                      release: float = 0.01, grasp: tuple[float, float] = (0.0, 0.0)
                      ) -> str | None:
        """A quick look before the full plan: the straight descend to the place (its
        postures every DESCEND_STEP from the place up to above the walls) on each of
        DESCEND_BRANCHES, either way round, against the scene with every container's stack;
        grasp: the cup's point from the parcel's top-face centre in the container's frame
        (m, robot_packable's). None when one of them clears (the full plan may still fail;
        `plan` then tries the plans descending on that branch first), else why not."""
        return self._descend(container, centre, size, yaw_index, heightmaps_m, release,
                             grasp)[1]

    def _descend(self, container: int, centre: np.ndarray, size: tuple[float, float, float],
                 yaw_index: int, heightmaps_m, release: float,
                 grasp: tuple[float, float] = (0.0, 0.0)) -> tuple[int | None, str | None]:
        """(the first of DESCEND_BRANCHES whose straight descend clears, None) or (None, why
        not); the last answer is kept for `plan` (the same choice is looked at, then
        planned)."""
        key = (int(container), tuple(np.round(np.asarray(centre, float), 6)),
               tuple(float(v) for v in size), int(yaw_index), float(release),
               tuple(round(float(v), 6) for v in grasp), _stacks_key(heightmaps_m))
        if self._last_descend is not None and self._last_descend[0] == key:
            return self._last_descend[1]
        answer = self._descend_uncached(container, centre, size, yaw_index, heightmaps_m,
                                        release, grasp)
        self._last_descend = (key, answer)
        return answer

    def _descend_uncached(self, container, centre, size, yaw_index, heightmaps_m, release,
                          grasp):
        lay = self.layout
        self._set_stacks(heightmaps_m)
        h = float(size[2])
        top = float(centre[2]) + h / 2 + release
        tops = np.arange(top, lay.container_size[2] + self.config.approach_height + 1e-9,
                         DESCEND_STEP)
        gx, gy = (float(v) for v in grasp)
        pts = lay.container_to_base(np.stack([np.full_like(tops, centre[0] + gx),
                                              np.full_like(tops, centre[1] + gy), tops], 1),
                                    container)
        yaw = lay.place_yaw(YAWS[yaw_index], container)
        # Every branch of both ways round in one IK call (the same branches, one by one).
        turns = (0.0, math.pi)
        poses = np.stack([_tool0_pose(p, yaw + turn, lay.tcp_offset)
                          for turn in turns for p in pts])
        every, reached = inverse_batch(poses, self.robot)
        every = every.reshape(len(turns), len(pts), 8, 6)
        reached = reached.reshape(len(turns), len(pts), 8).all(axis=1)
        first = None
        for b in DESCEND_BRANCHES:
            for t, turn in enumerate(turns):
                if not reached[t, b]:
                    continue
                q = np.unwrap(every[t, :, b], axis=0)
                hit = self.scene.check(q, tuple(float(v) for v in size),
                                       np.full(len(q), 2, np.int8), every=True,
                                       grasp_offset=grasp_in_parcel(
                                           grasp, YAWS[yaw_index] + turn))
                if hit is None:
                    return int(b), None
                first = first or f'the descend on IK branch {b}: {hit.describe()}'
        return None, first or 'no IK branch reaches the descend'

    def plan(self, container: int, centre: np.ndarray, size: tuple[float, float, float],
             yaw_index: int, heightmaps_m, release: float = 0.01,
             q_start: np.ndarray | None = None,
             max_alternatives: int = CHECK_ALTERNATIVES,
             pick: tuple[np.ndarray, float] | None = None,
             grasp: tuple[float, float] = (0.0, 0.0)) -> PickPlacePlan:
        """The full pick-and-place of a parcel (size l, w, h as it arrives, m) to a box centre
        (container frame) at yaw index, against the cell and every container's stack
        (heightmaps_m[k], m, or None), as the arm node plans it; pick: the parcel's top-face
        centre (base, m) and yaw where it waits (default the layout's pick station); grasp:
        the cup's point from the top-face centre in the container's frame (m). Raises
        PlanningError."""
        lay = self.layout
        h = float(size[2])
        pick_tcp, pick_yaw = (lay.pick_tcp(h), lay.pick_yaw) if pick is None else pick
        self._set_stacks(heightmaps_m)
        top_z, obstacles = lay.transfer_obstacles(container, heightmaps_m)
        top = np.asarray(centre, float) + np.array([0.0, 0.0, h / 2 + release])
        # The branch whose descend clears the stacks (the ready one first), else the one the
        # map reaches the place on: its plans first.
        branch = self._descend(container, centre, size, yaw_index, heightmaps_m, release,
                               grasp)[0]
        if branch is None:
            branch = self.map.place_branch(container, top[0] + grasp[0], top[1] + grasp[1],
                                           top[2], yaw_index)
        yaw = lay.place_yaw(YAWS[yaw_index], container)
        return plan_pick_and_place(
            np.asarray(pick_tcp, float), lay.container_to_base(top, container),
            yaw, pick_yaw=float(pick_yaw), box_height=h,
            obstacle_top_z=top_z, obstacles=obstacles,
            parcel_radius=0.5 * math.hypot(size[0], size[1]),
            q_start=self.ready if q_start is None else q_start, config=self.config,
            scene=self.scene, box_size=tuple(float(s) for s in size),
            max_alternatives=max_alternatives, place_branch=branch,
            grasp_offset=grasp_in_parcel(grasp, YAWS[yaw_index]))
