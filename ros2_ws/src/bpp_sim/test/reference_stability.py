"""The stack and heightmap rules as they were before the vectorised rewrite (commit fc22b5e),
kept verbatim as the reference the equivalence tests compare the current module with."""


from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

RULES = ('flat', 'com', 'stack', 'support-ratio', 'none')
HEIGHTMAP_RULES = ('flat', 'com', 'support-ratio', 'none')
HULL_SHRINK = 0.1
_EPS = 1e-9


def check_rule(rule: str) -> str:
    if rule not in RULES:
        raise ValueError(f'unknown stability rule {rule!r}; choose from {", ".join(RULES)}')
    return rule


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


def strictly_inside(point, polygon) -> bool:
    """True when point is inside the CCW convex polygon and on none of its edges."""
    n = len(polygon)
    if n < 3:
        return False
    px, py = float(point[0]), float(point[1])
    ax, ay = polygon[-1]
    for bx, by in polygon:
        if not (bx - ax) * (py - ay) - (by - ay) * (px - ax) > _EPS:  # NaN is outside too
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
                     support_ratio: float = 0.8) -> np.ndarray:
    """Stability of a (dx, dy) footprint dropped at each (xs[i], ys[i]) to zs[i], judged from
    the heightmap alone (rules flat, com, support-ratio, none). Returns bool (N,)."""
    n = len(xs)
    if rule == 'none' or n == 0:
        return np.ones(n, dtype=bool)
    if rule not in HEIGHTMAP_RULES:
        raise ValueError(f'rule {rule!r} needs the box structure, not only a heightmap')
    xs, ys, zs = np.asarray(xs), np.asarray(ys), np.asarray(zs)
    out = zs == 0  # on the floor
    # Level under the whole footprint (min == drop height): a separable sliding min.
    rows = sliding_window_view(heightmap, dx, axis=0).min(axis=-1)
    level = sliding_window_view(rows, dy, axis=1).min(axis=-1)[xs, ys] == zs
    out |= level
    if rule == 'flat':
        return out
    raised = np.flatnonzero(~out)
    if len(raised) == 0:
        return out
    rx, ry = xs[raised], ys[raised]
    contact = sliding_window_view(heightmap, (dx, dy))[rx, ry] == zs[raised][:, None, None]
    if rule == 'support-ratio':
        out[raised] = contact.sum(axis=(1, 2)) >= support_ratio * dx * dy - _EPS
        return out
    # com (a level footprint holds its centre). The shrunk hull lies inside the contact's
    # bounding box: a centre not strictly inside that box fails without building the hull.
    rows_any, cols_any = contact.any(axis=2), contact.any(axis=1)
    lo_x, hi_x = rows_any.argmax(axis=1), dx - rows_any[:, ::-1].argmax(axis=1)
    lo_y, hi_y = cols_any.argmax(axis=1), dy - cols_any[:, ::-1].argmax(axis=1)
    in_x = (lo_x < dx / 2) & (dx / 2 < hi_x)
    maybe = np.flatnonzero(in_x & (lo_y < dy / 2) & (dy / 2 < hi_y))
    if len(maybe):
        tx, ty = rx[maybe], ry[maybe]
        for i, x0, y0, pts in zip(raised[maybe].tolist(), tx.tolist(), ty.tolist(),
                                  contact_hull_points(contact[maybe], tx, ty)):
            out[i] = strictly_inside((x0 + dx / 2, y0 + dy / 2), support_polygon(pts))
    return out


class StackStructure:
    """The boxes of one container as PCT's setting 1 sees them: who rests on whom, and the
    load each passes down. `check` tests a candidate without changing anything, `add`
    commits a placed box (its loads stay on its supports)."""

    def __init__(self, shape: tuple[int, int]) -> None:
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

    def _contacts(self, x: int, y: int, z: int, dx: int, dy: int):
        """Supports of a footprint at height z and their contact rectangles (x1, y1, x2, y2)."""
        if z == 0:
            return []
        win_top = self.top[x:x + dx, y:y + dy]
        ids = sorted(set(self.owner[x:x + dx, y:y + dy][win_top == z].tolist()))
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
        if not own_checked and not strictly_inside(centre, polygon):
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
        self.all_stable = self.all_stable and stable
        return stable
