"""Stability rules: when may a box rest where it dropped?

- `none`: always.
- `flat`: every cell under the footprint at the drop height (the paper's rule).
- `support-ratio`: at least `support_ratio` of the base rests on something at the drop height.
- `com`: the footprint's centre strictly inside the convex hull of the contact area, the hull
  shrunk by 10% toward the mean of its vertices (a point on an edge counts as outside).
- `stack`: PCT's "setting 1" (see ../shared/anchors.md): the `com` test on the centre of mass of
  the box with everything stacked on it, and its load passed down to its supports (all to one
  if the centre lies over that support's contact rectangle, lever rule between two, least
  squares among more), each support passing the same test, recursively, down to the floor.
  It needs the box structure, kept by `StackStructure`.
- `cdrl`: CDRL's (Zhao et al., AAAI 2021) rule. The box rests on the highest cell under it;
  with f the share of footprint cells at that height and k the number of the footprint's four
  corner cells at it, it is accepted if f > 0.95, or k = 3 and f > 0.85, or k = 4 and f > 0.5.
  (A footprint one cell wide has two corner cells, each counted twice.)
- `pct`: another name for `stack` (PCT's setting 1), resolved by `check_rule`.

A box on the floor (z = 0) is stable under every rule. The heightmap-only rules are evaluated
for a batch of positions at once (`heightmap_stable`); `stack` one candidate at a time.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

RULES = ('flat', 'com', 'stack', 'support-ratio', 'cdrl', 'none')
HEIGHTMAP_RULES = ('flat', 'com', 'support-ratio', 'cdrl', 'none')
# Other names of a rule: the paper that defines it. check_rule is the one place they resolve.
ALIASES: dict[str, str] = {'pct': 'stack'}
RULE_NAMES = RULES + tuple(ALIASES)  # what a user may type (CLI choices)
HULL_SHRINK = 0.1
_EPS = 1e-9
_MATERIALISE_CELLS = 4000  # contact cells below which the com prefilter is not worth it
_VECTOR_MIN = 6  # filled contacts below which the scalar hull test is cheaper


def window_reduce(a: np.ndarray, dx: int, dy: int, op=np.maximum) -> np.ndarray:
    """op (np.maximum or np.minimum) over every (dx, dy) window of a 2-D array:
    (L-dx+1, W-dy+1). By doubling: log2 of the window's size numpy calls per axis, where a
    reduce over a strided window view walks every cell of every window."""
    return _reduce_axis0(_reduce_axis0(a, dx, op).T, dy, op).T


def _reduce_axis0(a: np.ndarray, w: int, op) -> np.ndarray:
    n = a.shape[0] - w + 1
    out, span = a, 1
    while 2 * span <= w:
        out = op(out[:-span], out[span:])  # windows of 2 * span
        span *= 2
    if span < w:
        out = op(out[:n], out[w - span:w - span + n])
    return out[:n]


def check_rule(rule: str) -> str:
    """The rule's own name (an alias resolved); ValueError naming the choices if unknown."""
    name = ALIASES.get(rule, rule)
    if name not in RULES:
        raise ValueError(f'unknown stability rule {rule!r}; choose from '
                         f'{", ".join(RULE_NAMES)}')
    return name


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _hull_list(pts: list) -> list:
    """Andrew's monotone chain on a few points: plain Python beats numpy at this size."""
    pts = sorted(set(pts))
    if len(pts) <= 2:
        return pts

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and _cross(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return lower[:-1] + upper[:-1]


def convex_hull(points) -> np.ndarray:
    """Counter-clockwise hull vertices (collinear and repeated points dropped)."""
    pts = [(float(p[0]), float(p[1])) for p in np.asarray(points, dtype=float).tolist()]
    return np.array(_hull_list(pts), dtype=float)


def _shrunk(hull: list) -> list:
    n = len(hull)
    mx = sum(p[0] for p in hull) / n
    my = sum(p[1] for p in hull) / n
    k = 1.0 - HULL_SHRINK
    return [(mx + (p[0] - mx) * k, my + (p[1] - my) * k) for p in hull]


def support_polygon(points) -> list:
    """The hull of the contact corners shrunk by HULL_SHRINK toward its vertices' mean
    (CCW list of (x, y))."""
    pts = points if isinstance(points, list) else \
        [(float(p[0]), float(p[1])) for p in np.asarray(points, dtype=float).tolist()]
    hull = _hull_list(pts)
    return _shrunk(hull) if hull else hull


def strictly_inside(point, polygon, margin: float = 0.0) -> bool:
    """True when point is inside the CCW convex polygon and on none of its edges; with a
    margin (cells), at least that far from every edge."""
    n = len(polygon)
    if n < 3:
        return False
    px, py = float(point[0]), float(point[1])
    ax, ay = polygon[-1]
    for bx, by in polygon:
        limit = _EPS if margin <= 0 else max(_EPS, margin * math.hypot(bx - ax, by - ay))
        if not (bx - ax) * (py - ay) - (by - ay) * (px - ax) > limit:  # NaN is outside too
            return False
        ax, ay = bx, by
    return True


def contact_hull_points(contact: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> list:
    """For each candidate's contact cells (bool (N, dx, dy), window corners xs, ys), the
    corner points that can be hull vertices, as a list of [(x, y), ...].

    Vectorised over all candidates: at every grid line x = k only the lowest and the highest
    contact corner can be on the hull, and inside a run of equal values only the run's ends."""
    n, dx, dy = contact.shape
    big = 1 << 30
    rows = contact.any(axis=2)
    first = np.where(rows, contact.argmax(axis=2), big)
    end = np.where(rows, dy - contact[:, :, ::-1].argmax(axis=2), -big)
    low = np.empty((n, dx + 1), dtype=first.dtype)     # grid lines k = 0..dx
    low[:, 0], low[:, dx] = first[:, 0], first[:, -1]
    np.minimum(first[:, :-1], first[:, 1:], out=low[:, 1:dx])
    high = np.empty((n, dx + 1), dtype=end.dtype)
    high[:, 0], high[:, dx] = end[:, 0], end[:, -1]
    np.maximum(end[:, :-1], end[:, 1:], out=high[:, 1:dx])
    keep = []
    for line, missing in ((low, big), (high, -big)):
        mask = line != missing
        mask[:, 1:dx] &= (line[:, 1:dx] != line[:, :dx - 1]) | (line[:, 1:dx] != line[:, 2:])
        keep.append(mask)
    points: list = [[] for _ in range(n)]
    for line, mask in ((low, keep[0]), (high, keep[1])):
        ci, k = np.nonzero(mask)
        px = (k + xs[ci]).tolist()
        py = (line[ci, k] + ys[ci]).tolist()
        for c, a, b in zip(ci.tolist(), px, py):
            points[c].append((a, b))
    return points


def heightmap_stable(rule: str, heightmap: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                     zs: np.ndarray, dx: int, dy: int,
                     support_ratio: float = 0.8, tolerance: int = 0,
                     margin: float = 0.0) -> np.ndarray:
    """Stability of a (dx, dy) footprint dropped at each (xs[i], ys[i]) to zs[i], judged from
    the heightmap alone (rules flat, com, support-ratio, cdrl, none). Returns bool (N,).

    tolerance (cells): a cell up to this much below the drop height counts as contact, so a
    step that small is level for flat, support-ratio and com (cdrl stays CDRL's exact rule).
    margin (cells): com's centre must lie at least this far inside the support polygon, as a
    placement that many cells off its plan would still stand (0: the rule as published)."""
    n = len(xs)
    if rule == 'none' or n == 0:
        return np.ones(n, dtype=bool)
    if rule not in HEIGHTMAP_RULES:
        raise ValueError(f'rule {rule!r} needs the box structure, not only a heightmap')
    xs, ys, zs = np.asarray(xs), np.asarray(ys), np.asarray(zs)
    tol = 0 if rule == 'cdrl' else int(tolerance)
    out = zs == 0  # on the floor
    # Level under the whole footprint (min == drop height, within the tolerance).
    lowest = window_reduce(heightmap, dx, dy, np.minimum)[xs, ys]
    level = (lowest >= zs - tol) & (lowest <= zs)
    out |= level
    if rule == 'flat':
        return out
    raised = np.flatnonzero(~out)
    if len(raised) == 0:
        return out
    rx, ry, rz = xs[raised], ys[raised], zs[raised]
    windows = sliding_window_view(heightmap, (dx, dy))
    low, high = (rz - tol)[:, None, None], rz[:, None, None]  # contact: within tolerance
    if rule == 'support-ratio':
        win = windows[rx, ry]
        contact = (win >= low) & (win <= high)
        out[raised] = contact.sum(axis=(1, 2)) >= support_ratio * dx * dy - _EPS
        return out
    if rule == 'cdrl':
        contact = windows[rx, ry] == rz[:, None, None]
        f = contact.sum(axis=(1, 2)) / (dx * dy)
        k = (contact[:, 0, 0].astype(int) + contact[:, -1, 0] + contact[:, 0, -1]
             + contact[:, -1, -1])
        out[raised] = (f > 0.95) | ((k == 3) & (f > 0.85)) | ((k == 4) & (f > 0.5))
        return out
    # com (a level footprint holds its centre). The shrunk hull lies inside the contact's
    # bounding box: a centre not strictly inside that box fails without building the hull.
    # For a drop height (z = the window's max) "some contact cell before / after the centre
    # line" is "that part of the window reaches z": four window maxima over all positions,
    # so only the candidates left need their contact cells materialised.
    maybe = np.ones(len(raised), dtype=bool)
    # (Below a few thousand cells materialising costs less than the ten numpy calls.)
    at_max = window_reduce(heightmap, dx, dy)[rx, ry] == rz if \
        len(raised) * dx * dy > _MATERIALISE_CELLS else np.zeros(len(raised), dtype=bool)
    for size, along in ((dx, 0), (dy, 1)) if at_max.any() else ():
        first, second = (size + 1) // 2, size // 2  # cells before / from the centre line
        part = (first, dy) if along == 0 else (dx, first)
        maybe &= ~at_max | (window_reduce(heightmap, *part)[rx, ry] >= rz - tol)
        part = (size - second, dy) if along == 0 else (dx, size - second)
        ox, oy = (second, 0) if along == 0 else (0, second)
        maybe &= ~at_max | (window_reduce(heightmap, *part)[rx + ox, ry + oy] >= rz - tol)
    maybe = np.flatnonzero(maybe)  # the rest stay False
    if len(maybe) == 0:
        return out
    rx, ry, rz, raised = rx[maybe], ry[maybe], rz[maybe], raised[maybe]
    win = windows[rx, ry]
    contact = (win >= (rz - tol)[:, None, None]) & (win <= rz[:, None, None])
    rows_any, cols_any = contact.any(axis=2), contact.any(axis=1)
    lo_x, hi_x = rows_any.argmax(axis=1), dx - rows_any[:, ::-1].argmax(axis=1)
    lo_y, hi_y = cols_any.argmax(axis=1), dy - cols_any[:, ::-1].argmax(axis=1)
    in_x = (lo_x < dx / 2) & (dx / 2 < hi_x)
    inside = in_x & (lo_y < dy / 2) & (dy / 2 < hi_y)
    # A contact that fills its bounding box (one box top under the window, the usual case)
    # has that box as its hull: the same float test as strictly_inside(support_polygon),
    # vectorised. Only the other shapes need a hull each.
    filled = inside & (contact.sum(axis=(1, 2)) == (hi_x - lo_x) * (hi_y - lo_y))
    if filled.sum() > _VECTOR_MIN:
        f = np.flatnonzero(filled)
        out[raised[f]] = _inside_shrunk_box(rx[f] + dx / 2, ry[f] + dy / 2, rx[f] + lo_x[f],
                                            ry[f] + lo_y[f], rx[f] + hi_x[f], ry[f] + hi_y[f],
                                            margin)
    else:
        filled[:] = False
    inside = np.flatnonzero(inside & ~filled)
    if len(inside):
        tx, ty = rx[inside], ry[inside]
        for i, x0, y0, pts in zip(raised[inside].tolist(), tx.tolist(), ty.tolist(),
                                  contact_hull_points(contact[inside], tx, ty)):
            out[i] = strictly_inside((x0 + dx / 2, y0 + dy / 2), support_polygon(pts), margin)
    return out


def _inside_shrunk_box(px: np.ndarray, py: np.ndarray, x1: np.ndarray, y1: np.ndarray,
                       x2: np.ndarray, y2: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """strictly_inside((px, py), support_polygon(corners of [x1, x2] x [y1, y2])) for arrays
    of integer boxes, with the same float operations in the same order as the scalar path
    (so the same answer for a point on an edge)."""
    k = 1.0 - HULL_SHRINK
    mx, my = (x1 + x2 + x2 + x1) / 4, (y1 + y1 + y2 + y2) / 4  # the hull vertices' mean
    sx1, sx2 = mx + (x1 - mx) * k, mx + (x2 - mx) * k
    sy1, sy2 = my + (y1 - my) * k, my + (y2 - my) * k
    ok = np.ones(len(px), dtype=bool)
    # _hull_list's order, CCW from the lowest corner; edge a -> b from the last vertex on.
    ring = ((sx1, sy1), (sx2, sy1), (sx2, sy2), (sx1, sy2))
    for (ax, ay), (bx, by) in zip(ring[-1:] + ring[:-1], ring):
        limit = _EPS if margin <= 0 else np.maximum(_EPS, margin * np.hypot(bx - ax, by - ay))
        ok &= (bx - ax) * (py - ay) - (by - ay) * (px - ax) > limit
    return ok


class StackStructure:
    """The boxes of one container as PCT's setting 1 sees them: who rests on whom, and the
    load each passes down. `check` tests a candidate without changing anything, `add`
    commits a placed box (its loads stay on its supports)."""

    def __init__(self, shape: tuple[int, int], tolerance: int = 0, margin: float = 0.0) -> None:
        self.tolerance = int(tolerance)  # cells: a top this far below z still supports
        self.margin = float(margin)  # cells: how far inside its support each centre must lie
        self.owner = np.full(shape, -1, dtype=np.int32)  # box whose top is the surface, -1 floor
        self.top = np.zeros(shape, dtype=np.int32)
        self.centre: list[tuple[float, float, float]] = []
        self.half: list[tuple[float, float]] = []  # half extents of each footprint
        self.mass: list[float] = []
        self.supports: list[list[tuple[int, tuple[int, int, int, int]]]] = []
        self.polygon: list[list | None] = []
        # loads[s][upper] = ((x, y, z), mass): the share of upper's stack that s carries
        self.loads: list[dict[int, tuple[tuple[float, float, float], float]]] = []
        self.all_stable = True  # every committed box passed: unchanged stacks need no recheck
        # Cells whose surface box rests on other boxes, as an integral image (nested lists:
        # a scalar lookup per corner): a window without one has only floor-standing supports.
        self._raised = np.zeros(shape, dtype=bool)
        self._raised_sum = np.zeros((shape[0] + 1, shape[1] + 1), dtype=np.int64).tolist()

    def _contacts(self, x: int, y: int, z: int, dx: int, dy: int):
        """Supports of a footprint at height z and their contact rectangles (x1, y1, x2, y2)."""
        if z == 0:
            return []
        win_top = self.top[x:x + dx, y:y + dy]
        touch = (win_top >= z - self.tolerance) & (win_top <= z)
        ids = sorted(set(self.owner[x:x + dx, y:y + dy][touch].tolist()) - {-1})
        out = []
        for s in ids:
            sx, sy = self.centre[s][0], self.centre[s][1]
            hx, hy = self.half[s]
            rect = (max(x, sx - hx), max(y, sy - hy), min(x + dx, sx + hx), min(y + dy, sy + hy))
            out.append((s, rect))
        return out

    @staticmethod
    def _polygon_of(supports) -> list:
        corners = []
        for _, r in supports:
            corners += [(r[0], r[1]), (r[0], r[3]), (r[2], r[1]), (r[2], r[3])]
        return support_polygon(corners)

    def _stack_of(self, s: int, pending: dict) -> tuple[tuple[float, float, float], float]:
        """Centre of mass and mass of box s with everything it carries (pending included).
        Plain floats: these are 3-vectors, where numpy's per-call cost dominates."""
        loads = self.loads[s]
        extra = pending.get(s)
        if extra:
            loads = {**loads, **extra}
        mass = self.mass[s]
        cx, cy, cz = self.centre[s]
        mx, my, mz = cx * mass, cy * mass, cz * mass
        for (lx, ly, lz), m in loads.values():
            mx += lx * m
            my += ly * m
            mz += lz * m
            mass += m
        if not mass > 0:
            return (mx, my, mz), mass
        return (mx / mass, my / mass, mz / mass), mass

    @staticmethod
    def _distribute(centre: tuple[float, float, float], mass: float, supports) -> list:
        """Share ((x, y, z), mass) each support carries, as PCT passes it down."""
        if len(supports) == 1:
            return [(centre, mass)]
        cx, cy, cz = centre
        for i, (_, r) in enumerate(supports):
            if r[0] < cx < r[2] and r[1] < cy < r[3]:
                return [(centre, mass if j == i else 0.0) for j in range(len(supports))]
        mids = [((r[0] + r[2]) / 2, (r[1] + r[3]) / 2) for _, r in supports]
        if len(supports) == 2:
            (ax, ay), (bx, by) = mids
            ux, uy = ax - bx, ay - by
            norm = ux * ux + uy * uy
            ux, uy = ux / norm, uy / norm
            ratios = [abs((cx - bx) * ux + (cy - by) * uy), abs((cx - ax) * ux + (cy - ay) * uy)]
        else:
            n = len(supports)
            rows = []
            for i in range(n - 1):
                for j in range(i + 1, n):
                    row = np.zeros(n)
                    lx, ly = mids[i][0] - mids[j][0], mids[i][1] - mids[j][1]
                    num = (cx - mids[i][0]) * lx + (cy - mids[i][1]) * ly
                    if num != 0:
                        row[i] = 1.0
                        row[j] = -abs((cx - mids[j][0]) * lx + (cy - mids[j][1]) * ly) / num
                    rows.append(row)
            rows.append(np.ones(n))
            value = np.zeros(len(rows))
            value[-1] = 1.0
            ratios = np.linalg.lstsq(np.array(rows), value, rcond=None)[0].tolist()
        return [((mx, my, cz), mass * k) for (mx, my), k in zip(mids, ratios)]

    def _passes(self, upper: int, supports, polygon, centre, mass, pending: dict,
                own_checked: bool = False) -> bool:
        if not supports:
            return True
        if not own_checked and not strictly_inside(centre, polygon, self.margin):
            return False
        shares = self._distribute(centre, mass, supports)
        for (s, _), share in zip(supports, shares):
            pending.setdefault(s, {})[upper] = share
        for (s, _), (_, added) in zip(supports, shares):
            if not self.supports[s]:
                continue  # on the floor: stable whatever it carries
            if added == 0.0 and self.all_stable and \
                    self.loads[s].get(upper, (None, 0.0))[1] == 0.0:
                continue  # its load is unchanged, and every committed stack passed
            c, m = self._stack_of(s, pending)
            if not m > 0:
                return False  # least squares can hand out negative shares: no real support
            if not self._passes(s, self.supports[s], self.polygon[s], c, m, pending):
                return False
        return True

    def check(self, x: int, y: int, z: int, dx: int, dy: int, dz: int, mass: float,
              pending: dict | None = None, own_checked: bool = False) -> bool:
        """Would a box placed here (its bottom at z) and every box under it stay stable?
        own_checked: the box's own support test already passed (the heightmap `com` test
        is the same test), so only the load passed down remains."""
        if own_checked:
            acc = self._raised_sum
            if acc[x + dx][y + dy] - acc[x][y + dy] - acc[x + dx][y] + acc[x][y] == 0:
                return True  # every support stands on the floor: stable whatever it carries
        supports = self._contacts(x, y, z, dx, dy)
        if not supports:
            return True
        centre = (x + dx / 2, y + dy / 2, z + dz / 2)
        polygon = None if own_checked else self._polygon_of(supports)
        return self._passes(len(self.mass), supports, polygon, centre, mass,
                            {} if pending is None else pending, own_checked)

    def add(self, x: int, y: int, z: int, dx: int, dy: int, dz: int, mass: float) -> bool:
        """Commit a placed box; returns whether it passed the rule (it is recorded anyway)."""
        supports = self._contacts(x, y, z, dx, dy)
        pending: dict = {}
        stable = self.check(x, y, z, dx, dy, dz, mass, pending)
        for s, shares in pending.items():
            self.loads[s].update(shares)
        self.centre.append((x + dx / 2, y + dy / 2, z + dz / 2))
        self.half.append((dx / 2, dy / 2))
        self.mass.append(float(mass))
        self.supports.append(supports)
        self.polygon.append(self._polygon_of(supports) if supports else None)
        self.loads.append({})
        self.owner[x:x + dx, y:y + dy] = len(self.mass) - 1
        self.top[x:x + dx, y:y + dy] = z + dz
        self._raised[x:x + dx, y:y + dy] = bool(supports)
        acc = np.zeros((self._raised.shape[0] + 1, self._raised.shape[1] + 1), dtype=np.int64)
        np.cumsum(np.cumsum(self._raised, axis=0), axis=1, out=acc[1:, 1:])
        self._raised_sum = acc.tolist()
        self.all_stable = self.all_stable and stable
        return stable
