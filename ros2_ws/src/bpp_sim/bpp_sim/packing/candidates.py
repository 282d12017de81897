"""Where can the next box go? Candidate placements with a feasibility mask.

Generators (per container and orientation):
- `corners`: the paper's point list, read off the heightmap at every step: the corners of the
  height plateaus (every grid vertex where plateau edges turn or meet), as the cell whose min
  corner each is, in the paper's order per box ((x, y), (x+dx, y), (x, y+dy), (x+dx, y+dy):
  by y, then x). Where the paper's remembered list is right (each box's top in view, its
  neighbours at other heights) these are its points; they follow boxes that land off plan.
- `corners-remembered`: the paper's list as the paper keeps it: (0, 0), then each placed box
  appends (x+dx, y), (x, y+dy), (x+dx, y+dy); points whose column is full are dropped.
- `grid`: every position where the footprint fits (exhaustive; for masks and small bins).
- `extreme`: the event points of the heightmap: positions where the box, at its drop height,
  is blocked toward -x and toward -y (by a wall or a higher neighbour), i.e. the bottom-left
  corners a box can slide into. Computed from the heightmap alone, for all positions at once.

Feasibility: inside the container, z + dz <= H (z = max height under the footprint, from a
separable sliding-window max), and the stability rule, with height steps of up to
`tolerance` cells under the footprint counted as level (the box rests on the highest cell).
`snap` adds, for each position, the footprint moved up to that many cells onto the observed
edge of a higher neighbour toward -x / -y (`snap_positions`; for observed maps). Everything
is vectorised per (container, orientation); only `com`'s hull test and `stack`'s recursion run
per candidate, and only for raised candidates that passed the cheap tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence as Seq

import numpy as np

from bpp_sim.packing.stability import (HEIGHTMAP_RULES, check_rule, heightmap_stable,
                                       window_reduce)

ORIENTATIONS: dict[str, tuple[tuple[int, int, int], ...]] = {
    'none': ((0, 1, 2),),
    'yaw': ((0, 1, 2), (1, 0, 2)),
    'all': ((0, 1, 2), (1, 0, 2), (0, 2, 1), (2, 0, 1), (1, 2, 0), (2, 1, 0)),
}
GENERATORS = ('corners', 'grid', 'extreme', 'corners-remembered')

# (container, x, y, z, dx, dy, dz) -> stable? Called for `stack` only on raised candidates that
# already passed the box's own `com` test (the structure lives in the env).
StackCheck = Callable[[int, int, int, int, int, int, int], bool]


def check_orientations(mode: str) -> str:
    if mode not in ORIENTATIONS:
        raise ValueError(f'unknown orientations {mode!r}; choose from {", ".join(ORIENTATIONS)}')
    return mode


def check_generator(name: str) -> str:
    if name not in GENERATORS:
        raise ValueError(f'unknown candidate generator {name!r}; '
                         f'choose from {", ".join(GENERATORS)}')
    return name


def oriented_sizes(box: Seq[int], mode: str) -> list[tuple[int, tuple[int, int, int]]]:
    """(orientation index, (dx, dy, dz)) for each distinct rotation allowed by mode."""
    seen = set()
    out = []
    for i, perm in enumerate(ORIENTATIONS[check_orientations(mode)]):
        size = (int(box[perm[0]]), int(box[perm[1]]), int(box[perm[2]]))
        if size not in seen:
            seen.add(size)
            out.append((i, size))
    return out


@dataclass
class Candidates:
    """Candidate placements, arrays of length max_candidates (the first `count` are real)."""

    container: np.ndarray   # int (N,)
    x: np.ndarray           # int (N,) min corner, cells
    y: np.ndarray
    z: np.ndarray           # drop height (bottom of the box)
    orientation: np.ndarray  # index into ORIENTATIONS[mode]
    size: np.ndarray        # int (N, 3) extents along x, y, z after rotation
    count: int = 0
    # float (N, 2) or None: where the suction cup holds the box, from its top-face centre in
    # the container's frame (m); None, the centre (bpp_sim.robot_packable.reach_mask sets it).
    grasp: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.x)

    @classmethod
    def empty(cls, n: int) -> 'Candidates':
        z = np.zeros(n, dtype=np.int32)
        return cls(z.copy(), z.copy(), z.copy(), z.copy(), z.copy(),
                   np.zeros((n, 3), dtype=np.int32), 0)

    def at(self, i: int) -> dict:
        """One candidate as plain ints."""
        return {'container': int(self.container[i]), 'x': int(self.x[i]),
                'y': int(self.y[i]), 'z': int(self.z[i]),
                'orientation': int(self.orientation[i]),
                'size': tuple(int(s) for s in self.size[i]),
                'grasp': (0.0, 0.0) if self.grasp is None else
                tuple(float(v) for v in self.grasp[i])}

    def take(self, rows: np.ndarray, n: int | None = None) -> 'Candidates':
        """The candidates at `rows` in that order, padded to n (default len(rows))."""
        rows = np.asarray(rows, dtype=np.intp)
        out = Candidates.empty(len(rows) if n is None else n)
        for name in ('container', 'x', 'y', 'z', 'orientation', 'size'):
            getattr(out, name)[:len(rows)] = getattr(self, name)[rows]
        if self.grasp is not None:
            out.grasp = np.zeros((len(out), 2))
            out.grasp[:len(rows)] = self.grasp[rows]
        out.count = len(rows)
        return out


def drop_heights(heightmap: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """z at which a (dx, dy) footprint comes to rest, for every position: (L-dx+1, W-dy+1)."""
    return window_reduce(heightmap, dx, dy)


def extreme_positions(zmap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions blocked toward -x and -y at their drop height (see module docstring)."""
    blocked_x = np.ones(zmap.shape, dtype=bool)
    blocked_x[1:] = zmap[:-1] > zmap[1:]
    blocked_y = np.ones(zmap.shape, dtype=bool)
    blocked_y[:, 1:] = zmap[:, :-1] > zmap[:, 1:]
    return np.nonzero(blocked_x & blocked_y)


def corner_positions(heightmap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corners of the height plateaus of a heightmap: every grid vertex (a, b) where
    the edges between cells of different height (and the walls) turn or meet, given as the
    cell (a, b) (vertices on the +x / +y walls have no cell and are left out). Ordered by y,
    then x: for one box at (x, y) the paper's order (x, y), (x+dx, y), (x, y+dy), (x+dx, y+dy).
    """
    h = np.asarray(heightmap)
    length, width = h.shape
    pad = np.full((length + 2, width + 2), np.iinfo(np.int64).min, dtype=np.int64)
    pad[1:-1, 1:-1] = h  # outside the walls: one value no cell has
    q00, q10, q01, q11 = pad[:-1, :-1], pad[1:, :-1], pad[:-1, 1:], pad[1:, 1:]
    v_low, v_high = q00 != q10, q01 != q11   # the vertical line x = a, below / above b
    h_low, h_high = q00 != q01, q10 != q11   # the horizontal line y = b, left / right of a
    vertical = v_low & v_high & ~h_low & ~h_high
    horizontal = h_low & h_high & ~v_low & ~v_high
    corner = (v_low | v_high | h_low | h_high) & ~vertical & ~horizontal
    ys, xs = np.nonzero(corner[:length, :width].T)
    return xs, ys


def snap_positions(heightmap: np.ndarray, xs: np.ndarray, ys: np.ndarray, dx: int, dy: int,
                   snap: int, onto: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Footprints snapped onto the observed edge of a higher neighbour toward -x or -y: for
    each position (x, y) and k <= snap, the position k cells further toward -x (or -y) whose
    first k columns (rows) hold a higher neighbour's last cells, resting at the height of the
    rest of the footprint. A camera claims a cell a box covers only in part (a few millimetres
    of placement or yaw error); a compliant release slides the box against the neighbour, so
    the box fits where the observed map says it is a cell short. The neighbour must go on
    beyond those cells (a thin spike is no edge). `onto` (L, W) bool: the cells the camera saw
    partly free (part of the cell lower than its height); every strip cell above the rest must
    be one of them, since a neighbour that fills its edge cell leaves nothing to slide into
    (None: every cell). Returns (x, y, z) of the snapped positions, which the caller adds to
    its own (z as candidates' z: the bottom of the box)."""
    out_x, out_y, out_z = [], [], []
    # Heights of the cells a footprint may not snap onto (partly free ones read as -1).
    solid = np.full_like(heightmap, -1) if onto is None else np.where(onto, -1, heightmap)
    for along in (0, 1):
        size = dx if along == 0 else dy
        for k in range(1, min(snap, size - 1) + 1):
            keep = (xs >= k + 1) if along == 0 else (ys >= k + 1)
            px, py = xs[keep], ys[keep]
            if along == 0:
                rest = window_reduce(heightmap, dx - k, dy)[px, py]
                strip = window_reduce(heightmap, k, dy)[px - k, py]
                solid_strip = window_reduce(solid, k, dy)[px - k, py]
                beyond = window_reduce(heightmap, 1, dy)[px - k - 1, py]
                qx, qy = px - k, py
            else:
                rest = window_reduce(heightmap, dx, dy - k)[px, py]
                strip = window_reduce(heightmap, dx, k)[px, py - k]
                solid_strip = window_reduce(solid, dx, k)[px, py - k]
                beyond = window_reduce(heightmap, dx, 1)[px, py - k - 1]
                qx, qy = px, py - k
            ok = (strip > rest) & (beyond >= strip) & (solid_strip <= rest)
            out_x.append(qx[ok])
            out_y.append(qy[ok])
            out_z.append(rest[ok])
    if not out_x:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty, empty
    return np.concatenate(out_x), np.concatenate(out_y), np.concatenate(out_z)


def _positions(generator: str, zmap: np.ndarray, points: np.ndarray | None,
               heightmap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if generator == 'grid':
        xs, ys = np.indices(zmap.shape)
        return xs.ravel(), ys.ravel()
    if generator == 'extreme':
        return extreme_positions(zmap)
    if generator == 'corners':
        xs, ys = corner_positions(heightmap)
        inside = (xs < zmap.shape[0]) & (ys < zmap.shape[1])
        return xs[inside], ys[inside]
    if points is None or len(points) == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    pts = np.asarray(points)
    inside = (pts[:, 0] < zmap.shape[0]) & (pts[:, 1] < zmap.shape[1])
    return pts[inside, 0], pts[inside, 1]


def candidates_for_box(heightmaps: np.ndarray, box: Seq[int], container_height: int, *,
                       orientations: str = 'yaw', rule: str = 'flat',
                       generator: str = 'extreme', support_ratio: float = 0.8,
                       max_candidates: int | None = None,
                       containers: Seq[int] | None = None,
                       corner_points: Seq[np.ndarray] | None = None,
                       stack_check: StackCheck | None = None,
                       tolerance: int = 0, snap: int = 0,
                       snap_onto: np.ndarray | None = None, support_margin: float = 0.0,
                       ) -> tuple[Candidates, np.ndarray]:
    """Candidates for one box (l, w, h cells) over the given containers, and their mask.

    heightmaps: (n, L, W) or (L, W) integer cells. corner_points: per container an (M, 2)
    array (generator `corners-remembered`). rule `stack` needs stack_check (which applies its
    own tolerance). tolerance: height steps of up to this many cells under a footprint count
    as level (flat, support-ratio, com). snap: also offer footprints moved up to this many
    cells onto a higher neighbour's observed edge (`snap_positions`), onto the cells of
    `snap_onto` ((n, L, W) or (L, W) bool, the camera's partly free cells) only.
    support_margin (cells): com's centre at least this far inside its support (stack_check
    applies its own). With more
    candidates than max_candidates the feasible ones are kept first, in generation order."""
    hms = np.asarray(heightmaps)
    if hms.ndim == 2:
        hms = hms[None]
    rule = check_rule(rule)
    check_generator(generator)
    if rule == 'stack' and stack_check is None:
        raise ValueError("rule 'stack' needs the box structure: use StructuredPacking")
    if generator == 'corners-remembered' and corner_points is None:
        raise ValueError("generator 'corners-remembered' needs the environment's point list")
    if tolerance < 0 or snap < 0:
        raise ValueError(f'tolerance and snap must be >= 0 cells, got {tolerance}, {snap}')
    if not support_margin >= 0:
        raise ValueError(f'support_margin must be >= 0 cells, got {support_margin}')
    if containers is None:
        containers = range(hms.shape[0])
    length, width = hms.shape[1:]
    if snap_onto is not None:
        snap_onto = np.asarray(snap_onto, dtype=bool).reshape(hms.shape)
    parts = []
    for c in containers:
        hm = hms[c]
        for orient, (dx, dy, dz) in oriented_sizes(box, orientations):
            if dx > length or dy > width or dz > container_height:
                continue
            zmap = drop_heights(hm, dx, dy)
            xs, ys = _positions(generator, zmap,
                                None if corner_points is None else corner_points[c], hm)
            zs = zmap[xs, ys]
            if snap:
                sx, sy, sz = snap_positions(hm, xs, ys, dx, dy, snap,
                                            None if snap_onto is None else snap_onto[c])
                xs, ys, zs = (np.concatenate(v) for v in ((xs, sx), (ys, sy), (zs, sz)))
            if len(xs) == 0:
                continue
            ok = zs + dz <= container_height
            idx = np.flatnonzero(ok)
            base_rule = 'com' if rule == 'stack' else rule
            ok[idx] = heightmap_stable(base_rule, hm, xs[idx], ys[idx], zs[idx], dx, dy,
                                       support_ratio, tolerance, support_margin)
            if rule == 'stack':
                for i in np.flatnonzero(ok & (zs > 0)):
                    ok[i] = stack_check(c, int(xs[i]), int(ys[i]), int(zs[i]), dx, dy, dz)
            parts.append((c, orient, (dx, dy, dz), xs, ys, zs, ok))
    return _assemble(parts, max_candidates)


def _assemble(parts: list, max_candidates: int | None) -> tuple[Candidates, np.ndarray]:
    total = sum(len(p[3]) for p in parts)
    n = total if max_candidates is None else max_candidates
    cands = Candidates.empty(n)
    mask = np.zeros(n, dtype=bool)
    if total == 0:
        return cands, mask
    container = np.concatenate([np.full(len(p[3]), p[0]) for p in parts])
    orient = np.concatenate([np.full(len(p[3]), p[1]) for p in parts])
    size = np.concatenate([np.tile(p[2], (len(p[3]), 1)) for p in parts])
    xs = np.concatenate([p[3] for p in parts])
    ys = np.concatenate([p[4] for p in parts])
    zs = np.concatenate([p[5] for p in parts])
    ok = np.concatenate([p[6] for p in parts])
    order = np.arange(total)
    if total > n:
        order = np.argsort(~ok, kind='stable')[:n]
        order.sort()
    k = len(order)
    cands.container[:k] = container[order]
    cands.x[:k] = xs[order]
    cands.y[:k] = ys[order]
    cands.z[:k] = zs[order]
    cands.orientation[:k] = orient[order]
    cands.size[:k] = size[order]
    cands.count = k
    mask[:k] = ok[order]
    return cands, mask


def heightmap_candidates(heightmaps: np.ndarray, box: Seq[int], container_height: int, *,
                         orientations: str = 'yaw', rule: str = 'com',
                         generator: str = 'extreme', support_ratio: float = 0.8,
                         max_candidates: int | None = None,
                         tolerance: int = 0, snap: int = 0,
                         snap_onto: np.ndarray | None = None, support_margin: float = 0.0,
                         ) -> tuple[Candidates, np.ndarray]:
    """Stateless candidates + mask from an observed heightmap and a box alone (for the ROS
    agent node): heightmap-only rules (flat, com, support-ratio, cdrl, none), generators
    extreme, corners (read off the heightmap) or grid; tolerance, snap, snap_onto and
    support_margin as for candidates_for_box."""
    if rule not in HEIGHTMAP_RULES:
        raise ValueError(f'rule {rule!r} cannot be judged from a heightmap alone; '
                         f'use one of {", ".join(HEIGHTMAP_RULES)}')
    if generator == 'corners-remembered':
        raise ValueError("generator 'corners-remembered' needs the placement history; use "
                         "corners, extreme or grid")
    return candidates_for_box(np.asarray(heightmaps).astype(np.int32, copy=False), box,
                              container_height, orientations=orientations, rule=rule,
                              generator=generator, support_ratio=support_ratio,
                              max_candidates=max_candidates, tolerance=tolerance, snap=snap,
                              snap_onto=snap_onto, support_margin=support_margin)


def heightmaps_after(heightmap: np.ndarray, candidates: Candidates) -> np.ndarray:
    """The believed heightmap after each candidate placement: (N, L, W), one per candidate
    (the candidate's container; padding rows get the unchanged container-0 map)."""
    hms = np.asarray(heightmap)
    if hms.ndim == 2:
        hms = hms[None]
    length, width = hms.shape[1:]
    cands = candidates
    valid = np.arange(len(cands)) < cands.count
    top = np.where(valid, cands.z + cands.size[:, 2], 0)
    x0, y0 = cands.x[:, None], cands.y[:, None]
    in_x = (np.arange(length)[None] >= x0) & (np.arange(length)[None] < x0 + cands.size[:, :1])
    in_y = (np.arange(width)[None] >= y0) & (np.arange(width)[None] < y0 + cands.size[:, 1:2])
    window = in_x[:, :, None] & in_y[:, None, :] & valid[:, None, None]
    base = hms[np.where(valid, cands.container, 0)]
    return np.where(window, top[:, None, None].astype(hms.dtype), base)
