"""The placement error model of `direct` mode: where a real robot actually lets go of a box.

The defaults are a realistic pick chain, not the arm alone (a UR10 repeats to 0.1 mm): the
suction grasp's offset on the box and the box pose estimate dominate, a few millimetres and
about a degree, and the box is released a little above its resting height.

`bias` is a deliberate horizontal offset of the release (a robot leaning the box into its
corner: the compliant descent then slides it flush against the neighbour or wall it meets).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bpp_sim.robot_packable import RELEASE_CLEARANCE


@dataclass(frozen=True)
class PlacementErrorModel:
    position_sigma: float = 0.005   # m, per horizontal axis
    yaw_sigma: float = np.deg2rad(1.0)  # rad
    release_height: float = 0.01    # m above the planned resting height
    bias: tuple[float, float] = (0.0, 0.0)  # m, added to the sampled horizontal offset

    def __post_init__(self) -> None:
        if self.position_sigma < 0 or self.yaw_sigma < 0:
            raise ValueError('placement error sigmas must be >= 0')
        if self.release_height < 0:
            raise ValueError(f'release_height must be >= 0 m, got {self.release_height}')
        if len(self.bias) != 2 or not all(np.isfinite(self.bias)):
            raise ValueError(f'bias must be two finite offsets (m), got {self.bias!r}')

    @classmethod
    def exact(cls) -> 'PlacementErrorModel':
        """No error: the box is released where it was planned, 1 mm above its resting height."""
        return cls(position_sigma=0.0, yaw_sigma=0.0, release_height=0.001)

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """(dx, dy, dz) offset of the release point from the planned centre, and a yaw error."""
        dxy = rng.normal(0.0, self.position_sigma, 2) if self.position_sigma > 0 else np.zeros(2)
        dyaw = float(rng.normal(0.0, self.yaw_sigma)) if self.yaw_sigma > 0 else 0.0
        return np.array([dxy[0] + self.bias[0], dxy[1] + self.bias[1],
                         self.release_height]), dyaw


def resting_bottom(observed_m: np.ndarray, cells: np.ndarray, x: int, y: int, dx: int, dy: int,
                   z: int, cell_size: float) -> float:
    """Where a box planned on cells [x, x + dx) x [y, y + dy) at height z (cells) comes to
    rest (m): the highest observed point (`observed_m`, the (L, W) metres of the map whose
    cells are `cells`) under the footprint's cells at or below z. Cells above z are a
    neighbour's edge cells the footprint was snapped onto; with none at or below z, z itself."""
    under = cells[x:x + dx, y:y + dy] <= z
    return float(observed_m[x:x + dx, y:y + dy][under].max()) if under.any() \
        else z * cell_size


def release_lean(observed_m: np.ndarray, x: int, y: int, dx: int, dy: int, bottom: float,
                 cell_size: float, corner_push: float, slide_any_side: bool = True
                 ) -> tuple[float, float]:
    """(bx, by) m: how far to lean the release of a box planned on cells [x, x + dx) x
    [y, y + dy) with its bottom at `bottom` (m), so that the compliant descent leaves it flush
    against what it is planned against.

    Per axis: -corner_push where the box is planned against a wall or against a neighbour
    standing more than half a cell above its bottom on the -x (-y) side of `observed_m` (the
    (L, W) observed heights, m); else, with `slide_any_side`, +corner_push where it touches
    something on the +x (+y) side only; else 0 (open floor: released as planned).
    corner_push 0: no lean."""
    if corner_push == 0:
        return 0.0, 0.0
    length, width = observed_m.shape
    above = bottom + 0.5 * cell_size
    bias = []
    for lo, hi in (((x == 0) or bool((observed_m[x - 1, y:y + dy] > above).any()),
                    (x + dx >= length) or bool((observed_m[x + dx, y:y + dy] > above).any())),
                   ((y == 0) or bool((observed_m[x:x + dx, y - 1] > above).any()),
                    (y + dy >= width) or bool((observed_m[x:x + dx, y + dy] > above).any()))):
        if lo:
            bias.append(-corner_push)
        elif hi and slide_any_side:
            bias.append(corner_push)
        else:
            bias.append(0.0)
    return bias[0], bias[1]


def clear_release(points: np.ndarray | None, centre: tuple[float, float],
                  half: tuple[float, float], bottom: float, lean: tuple[float, float],
                  inner: tuple[float, float], reach: float,
                  clearance: float = RELEASE_CLEARANCE,
                  above: float = 0.005, step: float = 0.001) -> tuple[float, float, bool]:
    """(bx, by, clear): the release offset (m) nearest `lean` that keeps the box's footprint
    (centre + offset +- half, container frame) `clearance` away from the walls (0..inner) and
    from every observed point standing more than `above` over its bottom, searched every `step`
    within +-reach per axis. A robot lowering a box straight down needs this: the cells round a
    neighbour's face to the grid, and a box planned a millimetre into it brushes its side all the
    way down. clear: False when no offset in reach is clear (the one with the fewest points in
    the way is returned).

    points: (N, 3) observed points (ObservedHeightmap.points); None: walls only."""
    if reach < 0 or clearance < 0 or step <= 0:
        raise ValueError(f'reach and clearance must be >= 0 and step > 0 m, got {reach}, '
                         f'{clearance}, {step}')
    n = int(round(reach / step))
    offsets = np.arange(-n, n + 1) * step
    c = np.asarray(centre, float)
    h = np.asarray(half, float) + clearance
    bounds = np.asarray(inner, float)
    want = np.asarray(lean, float)
    # Per axis: which offsets keep the footprint inside the walls.
    inside = [(c[a] + offsets - h[a] >= -1e-9) & (c[a] + offsets + h[a] <= bounds[a] + 1e-9)
              for a in (0, 1)]
    blocked = np.zeros((2 * n + 2, 2 * n + 2))
    if points is not None and len(points):
        p = np.asarray(points)
        near = (p[:, 2] > bottom + above) \
            & (np.abs(p[:, 0] - c[0]) < h[0] + reach) & (np.abs(p[:, 1] - c[1]) < h[1] + reach)
        p = p[near].astype(float)
        # Point k is in the way of the offsets o with |p - (c + o)| < h on both axes: a
        # rectangle of offset indices; their count per offset by a 2-D difference array.
        lo = np.ceil((p[:, :2] - c - h) / step + n + 1e-9).astype(int)
        hi = np.floor((p[:, :2] - c + h) / step + n - 1e-9).astype(int)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, 2 * n)
        keep = (lo <= hi).all(axis=1)
        lo, hi = lo[keep], hi[keep] + 1
        side = 2 * n + 2
        corners = np.concatenate([lo[:, 0] * side + lo[:, 1], hi[:, 0] * side + hi[:, 1],
                                  hi[:, 0] * side + lo[:, 1], lo[:, 0] * side + hi[:, 1]])
        signs = np.repeat([1.0, 1.0, -1.0, -1.0], len(lo))
        blocked += np.bincount(corners, signs, minlength=side * side).reshape(side, side)
    blocked = np.cumsum(np.cumsum(blocked, axis=0), axis=1)[:2 * n + 1, :2 * n + 1]
    blocked[~inside[0], :] = np.inf
    blocked[:, ~inside[1]] = np.inf
    distance = np.hypot(offsets[:, None] - want[0], offsets[None, :] - want[1])
    fewest = blocked.min()
    if not np.isfinite(fewest):    # wider than the container with the clearance: as planned
        return float(want[0]), float(want[1]), False
    i, j = np.unravel_index(np.argmin(np.where(blocked == fewest, distance, np.inf)),
                            blocked.shape)
    return float(offsets[i]), float(offsets[j]), bool(fewest == 0)


def release_offset(observed_m: np.ndarray, points: np.ndarray | None, x: int, y: int, dx: int,
                   dy: int, bottom: float, cell_size: float, half: tuple[float, float],
                   corner_push: float, slide_any_side: bool, margin: float,
                   clearance: float | None) -> tuple[float, float]:
    """(bx, by) m added to the centre of a box planned on cells (x, y, dx, dy) resting at
    `bottom` (m, its resting_bottom), whose real half extents are `half` (m): leaned by
    corner_push toward what it is planned against (release_lean); then, with a clearance
    (None: not cleared), moved to the nearest offset within corner_push + margin / 2 +
    clearance that keeps it that far from the walls of the grid and from the observed points
    above its bottom (clear_release). The agent node sends the arm there; the physics env
    releases there."""
    lean = release_lean(observed_m, x, y, dx, dy, bottom, cell_size, corner_push,
                        slide_any_side)
    if clearance is None:
        return lean
    grid = observed_m.shape
    bx, by, _ = clear_release(points, ((x + dx / 2) * cell_size, (y + dy / 2) * cell_size),
                              half, bottom, lean, (grid[0] * cell_size, grid[1] * cell_size),
                              corner_push + margin / 2 + clearance, clearance)
    return bx, by
