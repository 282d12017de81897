"""The observed heightmap: depth image -> points in the container frame -> maximum per cell.

Cells that no valid pixel lands in are blind (hidden behind a box or a wall, or dropped out by
the sensor). They are filled conservatively (never lower than what may be there) and counted,
so a policy never plans into a place the camera could not see.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from bpp_sim.packing.stability import window_reduce

# How blind cells are filled: 'ray-bound' (the height of the sight line grazing the nearest
# seen cell toward the camera: the tightest value that can still hide), 'neighbour-max' (their
# seen neighbours' maximum) or 'full' (the container height: nothing may be placed there).
OCCLUSION_MODES = ('ray-bound', 'neighbour-max', 'full')
# Points near the walls this close (m) to the wall top are the rim (its corners blur), not a
# box.
_RIM_TOLERANCE = 0.05
_ON_WALL = 2e-4
# How much an edge pixel counts in a cell's coverage beside the pixels inside a surface.
_EDGE_WEIGHT = 1e-3
# Points this close (m) to a cell's boundary lines are on them: the rendering's and the
# settled poses' precision (a face flush with the grid stands within 0.1 mm of its line).
_ON_BOUNDARY = 2.5e-4


@dataclass(frozen=True)
class ObservedHeightmap:
    heights: np.ndarray      # (L, W) float32 metres above the container floor
    seen: np.ndarray         # (L, W) bool: at least one valid pixel landed in the cell
    occluded_cells: int      # cells not seen (filled conservatively)
    valid_pixels: int        # pixels that landed inside the container footprint
    # (L, W) bool: seen cells part of which lies half a cell or more below the cell's height
    # (the edge of a box that covers the cell only in part). None: not measured.
    partial: np.ndarray | None = None
    # (N, 3) float32: every valid point over the container's floor up to the walls' height
    # (container frame, m), box sides and edges included, the walls' rim left out: where faces
    # really stand, finer than the cells (`clear_release`). None: not kept.
    points: np.ndarray | None = None


@lru_cache(maxsize=8)
def _pixel_rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float
                ) -> np.ndarray:
    """Per-pixel ray directions (H*W, 3) in the optical frame, scaled to unit depth."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    return rays.reshape(-1, 3)


def deproject(depth: np.ndarray, k: list[float] | np.ndarray) -> np.ndarray:
    """Depth image (H, W) metres along z + CameraInfo k (9) -> points (H*W, 3) in the optical
    frame; invalid pixels (NaN, inf, <= 0) give NaN rows."""
    k = np.asarray(k, dtype=float).reshape(3, 3)
    h, w = depth.shape
    rays = _pixel_rays(w, h, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))
    d = depth.reshape(-1).astype(np.float32)
    d = np.where(np.isfinite(d) & (d > 0), d, np.nan)
    return rays * d[:, None]


def heightmap_from_depth(depth: np.ndarray, k: list[float] | np.ndarray,
                         container_from_optical: np.ndarray, grid_shape: tuple[int, int],
                         cell_size: float, max_height: float,
                         occlusion: str = 'ray-bound', wall_inset: float | None = None,
                         max_slope_deg: float | None = 45.0,
                         min_coverage: float = 0.3) -> ObservedHeightmap:
    """The maximum height per container cell seen in one depth image.

    container_from_optical: 4x4 transform of the camera's optical frame in the container frame.
    Cell (i, j) spans x in [i, i+1) * cell_size and y in [j, j+1) * cell_size. Points within
    `wall_inset` of the grid's outer edges that read as high as the walls are dropped: they
    are the rim, drawn a pixel or two too far inwards, and would read as wall-high boxes in the
    border cells (None: two pixels at the rim's depth, less than a cell). Pixels on surfaces
    steeper than `max_slope_deg` (box sides, mixed pixels across an edge) are dropped too: a side
    lying on a cell boundary would otherwise spill its lower heights into the next cell.

    min_coverage: a cell reads the highest height that more than this share of its pixels reach
    (0: the plain maximum; 0.3 is what PhysicsPacking plans on). A sliver of a neighbouring box
    a few millimetres into the cell (a placement error) then does not make the whole cell that
    box's height.
    """
    if not 0.0 <= min_coverage < 1.0:
        raise ValueError(f'min_coverage must be in [0, 1), got {min_coverage}')
    if occlusion not in OCCLUSION_MODES:
        raise ValueError(f'occlusion must be one of {OCCLUSION_MODES}, got {occlusion!r}')
    if depth.ndim != 2:
        raise ValueError(f'depth must be a 2-D image, got shape {depth.shape}')
    n_x, n_y = grid_shape
    t = np.asarray(container_from_optical, dtype=np.float32)
    if wall_inset is None:
        rim_pixel = max(float(t[2, 3]) - max_height, 0.0) / float(np.asarray(k).ravel()[0])
        wall_inset = min(0.9 * cell_size, max(1e-3, 2.0 * rim_pixel))
    pts = deproject(depth, k) @ t[:3, :3].T + t[:3, 3]
    x, y = pts[:, 0], pts[:, 1]
    ext_x, ext_y = n_x * cell_size, n_y * cell_size
    # NaN compares False: invalid pixels are dropped here too.
    ok = (x >= 0) & (x <= ext_x) & (y >= 0) & (y <= ext_y)
    in_band = (x < wall_inset) | (x > ext_x - wall_inset)
    in_band |= (y < wall_inset) | (y > ext_y - wall_inset)
    ok &= ~(in_band & (pts[:, 2] >= max_height - _RIM_TOLERANCE))
    # Points on the walls' inner planes are wall (the slope test misses the corners).
    on_wall = (x < _ON_WALL) | (x > ext_x - _ON_WALL) | (y < _ON_WALL) | (y > ext_y - _ON_WALL)
    ok &= ~on_wall
    # The points kept before the slope filter (sides are where faces stand). Above the walls
    # stands nothing packed: what is there (the arm at rest beside the container, seen over
    # its edge) is no box's neighbour.
    surface = pts[ok & (pts[:, 2] <= max_height)]
    edge = None
    if max_slope_deg is not None:
        if abs(t[2, 2]) > 0.999:  # looking straight down: slopes from depth differences
            steep, edge = _steep_pixels_top_down(depth, float(np.asarray(k).ravel()[0]),
                                                 max_slope_deg)
        else:
            steep, edge = _steep_pixels(pts.reshape(depth.shape + (3,)), max_slope_deg)
        ok &= ~steep.reshape(-1)
        edge = edge.reshape(-1)
    # Points on a cell's boundary lines (a face flush with the grid, or a top edge settled a
    # hundredth of a millimetre over it) belong to neither cell for sure: left out.
    fx, fy = x / cell_size, y / cell_size
    with np.errstate(invalid='ignore'):
        near_x = np.abs(fx - np.rint(fx)) * cell_size < _ON_BOUNDARY
        near_y = np.abs(fy - np.rint(fy)) * cell_size < _ON_BOUNDARY
    ok &= ~(near_x | near_y)
    i = np.minimum(np.floor(fx[ok]), n_x - 1)
    j = np.minimum(np.floor(fy[ok]), n_y - 1)
    flat = (i * n_y + j).astype(np.intp)
    z = pts[ok, 2]
    heights = np.full(n_x * n_y, -np.inf, dtype=np.float32)
    if min_coverage > 0.0 and len(z):
        # Pixels at an edge (steep toward one side: a top's last pixel, a side face's first
        # under the top) straddle it and stand for little of either surface: they count in a
        # cell's share only where it has no other pixels.
        weight = None if edge is None else np.where(edge[ok], _EDGE_WEIGHT, 1.0)
        _coverage_heights(heights, flat, z, min_coverage, weight)
    else:
        np.maximum.at(heights, flat, z)
    # Partly free: some point half a cell below the cell's height.
    lower = z <= heights[flat] - 0.5 * cell_size
    partial = (np.bincount(flat[lower], minlength=n_x * n_y) > 0).reshape(n_x, n_y)
    heights = heights.reshape(n_x, n_y)
    seen = np.isfinite(heights)
    heights = np.clip(np.where(seen, heights, np.nan), 0.0, max_height)
    if occlusion == 'ray-bound':
        filled = _ray_bound(heights, seen, cell_size, t[:3, 3].astype(float), max_height)
    else:
        filled = _fill_blind(heights, seen, max_height, occlusion)
    return ObservedHeightmap(filled.astype(np.float32), seen, int((~seen).sum()), int(ok.sum()),
                             partial & seen, surface.astype(np.float32))


def _coverage_heights(out: np.ndarray, flat: np.ndarray, z: np.ndarray, min_coverage: float,
                      weight: np.ndarray | None = None, surface_tolerance: float = 0.005,
                      passes: int = 4) -> None:
    """out[c] = the highest surface (heights within surface_tolerance) that more than
    min_coverage of cell c's points lie on (each point counted with its `weight`; None: 1).
    Peels thin top layers off, a few passes (a cell still thin after them keeps its maximum:
    conservative)."""
    if weight is None:
        weight = np.ones(len(z))
    counts = np.bincount(flat, weight, minlength=len(out))
    np.maximum.at(out, flat, z)
    for _ in range(passes):
        on_top = z >= out[flat] - surface_tolerance
        share = np.bincount(flat[on_top], weight[on_top], minlength=len(out)) \
            / np.maximum(counts, 1e-12)
        thin = (share <= min_coverage) & (counts > 0)
        drop = on_top & thin[flat]
        if not drop.any():
            return
        keep = ~drop
        flat, z, weight = flat[keep], z[keep], weight[keep]
        rest = np.full_like(out, -np.inf)
        np.maximum.at(rest, flat, z)
        # A cell whose every point was on the thin top layer keeps it.
        out[thin] = np.where(np.isfinite(rest[thin]), rest[thin], out[thin])


def _steep_pixels_top_down(depth: np.ndarray, focal: float, max_slope_deg: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """_steep_pixels for a camera looking straight down: a horizontal surface has constant
    depth, so the slope to a neighbour is the depth step over the pixel's footprint."""
    d = np.pad(depth.astype(np.float32), 1, constant_values=np.nan)
    centre = d[1:-1, 1:-1]
    limit = np.float32(np.tan(np.deg2rad(max_slope_deg)) / focal) * centre
    with np.errstate(invalid='ignore'):
        forward = ~((np.abs(d[1:-1, 2:] - centre) <= limit)
                    & (np.abs(d[2:, 1:-1] - centre) <= limit))
        backward = ~((np.abs(d[1:-1, :-2] - centre) <= limit)
                     & (np.abs(d[:-2, 1:-1] - centre) <= limit))
    return forward & backward, forward ^ backward


def _steep_pixels(points: np.ndarray, max_slope_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) bool masks: pixels whose surface, from both their forward and their backward
    image neighbours, is steeper than max_slope_deg (a top face's own rim pixel keeps one flat
    side), and edge pixels, steep from one side only."""
    p = np.pad(points, ((1, 1), (1, 1), (0, 0)), constant_values=np.nan)
    centre = p[1:-1, 1:-1]
    cos_max = np.cos(np.deg2rad(max_slope_deg))

    def steep(du: np.ndarray, dv: np.ndarray) -> np.ndarray:
        n = np.cross(du, dv)
        norm = np.linalg.norm(n, axis=-1)
        with np.errstate(invalid='ignore'):
            # NaN (no neighbour) compares False: such a side counts as not flat.
            flat = np.abs(n[..., 2]) >= cos_max * norm
        return ~flat

    forward = steep(p[1:-1, 2:] - centre, p[2:, 1:-1] - centre)
    backward = steep(p[1:-1, :-2] - centre, p[:-2, 1:-1] - centre)
    return forward & backward, forward ^ backward


def _ray_bound(heights: np.ndarray, seen: np.ndarray, cell_size: float, camera: np.ndarray,
               max_height: float) -> np.ndarray:
    """Blind cells filled with the highest surface that could hide there: below the sight
    line from the camera over the edge of the nearest seen cell toward the camera's nadir.
    (Anything above that line would be in view: the line clears every cell nearer the camera,
    since the seen cell's own sight line does.) Rounded to be conservative by half a cell
    diagonal at both ends; cells with no seen cell toward the nadir fall back to
    neighbour-max."""
    blind = np.argwhere(~seen)
    if not len(blind) or not seen.any():
        return _fill_blind(heights, seen, max_height, 'neighbour-max')
    n_x, n_y = seen.shape
    centres = (blind + 0.5) * cell_size
    nadir = camera[:2]
    towards = nadir - centres
    dist = np.linalg.norm(towards, axis=1)
    unit = towards / np.maximum(dist, 1e-9)[:, None]
    steps = np.arange(1, int(np.ceil(dist.max() / (0.5 * cell_size))) + 1) * 0.5 * cell_size
    # Samples along each line toward the nadir (B, S); beyond the nadir they are invalid.
    px = centres[:, None, 0] + unit[:, None, 0] * steps
    py = centres[:, None, 1] + unit[:, None, 1] * steps
    si = np.clip(np.floor(px / cell_size).astype(int), 0, n_x - 1)
    sj = np.clip(np.floor(py / cell_size).astype(int), 0, n_y - 1)
    hit = seen[si, sj] & (steps[None, :] <= dist[:, None] + cell_size)
    has = hit.any(axis=1)
    first = np.argmax(hit, axis=1)
    rows = np.arange(len(blind))
    qi, qj = si[rows, first], sj[rows, first]
    h_q = heights[qi, qj]
    half_diag = 0.7072 * cell_size
    q_centre = (np.stack([qi, qj], axis=1) + 0.5) * cell_size
    r_q = np.linalg.norm(q_centre - nadir, axis=1) + half_diag
    r_p = np.maximum(dist - half_diag, 0.0)
    cam_h = float(camera[2])
    bound = cam_h - (cam_h - h_q) * r_p / np.maximum(r_q, 1e-9)
    bound = np.clip(bound, 0.0, h_q)
    out = _fill_blind(heights, seen, max_height, 'neighbour-max')
    out[blind[has, 0], blind[has, 1]] = bound[has]
    return out


def _fill_blind(heights: np.ndarray, seen: np.ndarray, max_height: float,
                mode: str) -> np.ndarray:
    if seen.all():
        return heights
    if mode == 'full' or not seen.any():
        return np.where(seen, heights, max_height)
    # Grow the seen region one ring per pass; a blind cell takes the maximum of its seen
    # 8-neighbours: a shadow lies next to the box that casts it, which is at least as high.
    h = np.where(seen, heights, -np.inf)
    known = seen.copy()
    while not known.all():
        padded = np.pad(h, 1, constant_values=-np.inf)
        n_x, n_y = h.shape
        neigh = np.max([padded[a:a + n_x, b:b + n_y] for a in range(3) for b in range(3)],
                       axis=0)
        grow = ~known & np.isfinite(neigh)
        h = np.where(grow, neigh, h)
        known |= grow
    return h


def remembered_blind(observed: ObservedHeightmap, memory: np.ndarray,
                     memory_seen: np.ndarray, expected: np.ndarray | None,
                     expected_top: float, expected_cells: int, cell_size: float,
                     reach_cells: int, edge_cells: int = 1,
                     min_top_share: float = 0.8,
                     footprint: np.ndarray | None = None,
                     top_slack: float = 0.0) -> np.ndarray:
    """Blind cells filled from the camera's own earlier view of them, where nothing can have
    changed there since (temporal fusion, not the planner's belief). Returns heights (m).

    A cell hidden now (behind a box placed since) keeps its last observed height `memory`,
    capped by the ray bound (the camera rules out anything higher), unless a change the camera
    did not expect happened within `reach_cells` (how far a moved box may have gone) of it:
    a cell seen in both views (`memory_seen`: the earlier one) whose height moved by half a
    cell or more outside `expected` (the cells the new box may cover: its planned footprint
    grown by the placement slack, where its top at `expected_top` m is expected).
    If that top is seen on fewer than `min_top_share` of the box's `expected_cells`, the box
    itself is the unexpected change (tilted or partly hidden, it may reach the hidden cells).
    A box that moved changes at least a side's worth of cells: changes fewer than `edge_cells`
    (the smallest box side) within an edge_cells-wide square are a cell's coverage flickering
    at a box edge, not a box moving.

    `footprint` (bool, the new box's planned cells, inside `expected`): where its top is seen
    on enough of them, the box stands as planned, and its hidden planned cells are its top
    (capped by the ray bound), not the floor the camera saw there before it came.
    `top_slack` (m): the top may be seen this much lower than `expected_top` and still be
    where it was planned (a box on a step within the level tolerance tilts onto it)."""
    heights, seen = observed.heights, observed.seen
    if seen.all():
        return heights
    tol = 0.5 * cell_size
    changed = seen & memory_seen & (np.abs(heights - memory) >= tol)
    top_seen = False
    if expected is not None:
        top = seen & expected & (heights > expected_top - tol - top_slack) \
            & (heights < expected_top + tol)
        top_seen = top.sum() >= min_top_share * expected_cells
        if not top_seen:
            changed |= expected
        changed &= ~top
    if edge_cells > 1:
        changed &= _window_count(changed, edge_cells) >= edge_cells
    trusted = ~seen & ~_dilate(changed, reach_cells)
    out = np.where(trusted, np.minimum(heights, memory), heights)
    if top_seen and footprint is not None:
        under_top = ~seen & footprint
        out = np.where(under_top, np.minimum(heights, np.maximum(memory, expected_top)), out)
    return out.astype(np.float32)


def _window_count(mask: np.ndarray, size: int) -> np.ndarray:
    """True cells in the size x size square centred on each cell (clipped at the edges)."""
    half = size // 2
    acc = np.pad(mask.astype(np.int32), ((1, 0), (1, 0))).cumsum(axis=0).cumsum(axis=1)
    n_x, n_y = mask.shape
    lo_x = np.clip(np.arange(n_x) - half, 0, n_x)
    hi_x = np.clip(np.arange(n_x) + size - half, 0, n_x)
    lo_y = np.clip(np.arange(n_y) - half, 0, n_y)
    hi_y = np.clip(np.arange(n_y) + size - half, 0, n_y)
    return (acc[hi_x][:, hi_y] - acc[lo_x][:, hi_y] - acc[hi_x][:, lo_y]
            + acc[lo_x][:, lo_y])


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """Cells within `radius` (Chebyshev) of a True cell: a separable window max."""
    if not mask.any() or radius <= 0:
        return mask.copy()
    padded = np.pad(mask, radius).astype(np.uint8)
    return window_reduce(padded, 2 * radius + 1, 2 * radius + 1).astype(bool)
