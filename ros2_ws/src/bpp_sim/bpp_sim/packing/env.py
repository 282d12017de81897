"""`PackingConfig` and `StructuredPacking`: the paper's structured-array environment (IV.A),
a Gymnasium env over heightmaps, made general for the literature's benchmarks.

Contract (docs/architecture.md): obs = {'heightmaps' (n, L, W), 'box' (3,), 'next_boxes'
(k, 3)} float32 in cells; action = index into info['candidates']; info['action_mask'].
Default protocol: one bin, the episode ends at the first box that cannot be placed.

Subclass hooks (bpp_sim.physics.env.PhysicsPacking overrides them):
- `_observe()` builds the observation from the believed state (physics: the depth camera).
- `_place(index, candidate)` executes a chosen placement and records its outcome; the
  structured env believes the plan exactly. Physics simulates, then calls
  `_update_belief(...)` with what settled (or `_record(index, 'fallen')` / 'toppled').
- `_update_belief(container, x, y, size, index)` is the one place the believed state changes
  (heightmap, stack structure, corner points); it returns the box's bottom z.
- `_record(index, status, ...)` files a box as placed / unplaced / fallen / toppled.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import time
from typing import Any

import gymnasium as gym
import numpy as np

from bpp_sim.packing import datasets
from bpp_sim.packing.candidates import (ORIENTATIONS, Candidates, candidates_for_box,
                                        check_generator, check_orientations)
from bpp_sim.packing.container import ContainerSpec
from bpp_sim.packing.reward import (DEFAULT_BETAS, DEFAULT_STD_FLOOR, reward_terms,
                                    shaped_reward)
from bpp_sim.packing.sequence import Sequence
from bpp_sim.packing.stability import StackStructure, check_rule

MULTI_MODES = ('off', 'parallel', 'sequential', 'on-demand')
ON_UNPLACEABLE = ('end', 'skip', 'close')
DEFAULT_MAX_CANDIDATES = 256


@dataclass
class PackingConfig:
    """Every knob of the packing environments (the physics env extends this dataclass).

    container_size: (L, W, H) in cells; `for_sequence` derives it from a sequence.
    resolution: metres per cell for metric sequences (`"unit": "m"`).
    placement_margin: metres added to a metric box's length and width before it is rounded up
    to cells (the clearance a real arm places with; the agent node's parameter of that name).
    stability: flat | com | stack (alias pct) | support-ratio | cdrl | none (`support_ratio`
    for support-ratio).
    level_tolerance: metres; height steps up to this under a footprint count as level for
    flat, support-ratio, com and stack (the box rests on the highest cell). It applies to metric
    sequences, as whole cells (0.01 m at 1 cm: one cell); sequences in cells use none.
    support_margin: cells; for com and stack, every centre of mass must lie at least this far
    inside its support polygon (0: the rules as published; 0.5 at 1 cm cells keeps 5 mm, the
    default placement error of the physics env, for a box released off its plan).
    snap: metres; on an observed heightmap (the physics env), footprints may also reach this
    far (whole cells) onto a higher neighbour's edge toward -x / -y (the camera claims a cell a
    box covers in part); metric sequences only, 0 = off.
    orientations: none | yaw | all.  lookahead: k boxes visible after the current one.
    candidates: corners (the paper's points, read off the heightmap) | corners-remembered (the
    paper's list as remembered) | grid | extreme.  max_candidates: action-space size
    (None: every grid position for `grid`, else min(that, 256)).
    n_containers / multi_container: 'off' (one bin, the literature), 'parallel' (all n open,
    the paper), 'sequential' (open the next when nothing fits), 'on-demand' (sequential, and
    the next empty container is always offered too, so bin-next-fit / worst-fit can open it).
    on_unplaceable: 'end' (the literature), 'skip' (reject the box, go on with the next) or
    'close' (a stream: close the fullest open container, open an empty one in its slot and try
    the box again; a box no empty container takes is skipped). Closed containers are in
    `closed_containers()`; info['container_ids'] names the container in each slot (ids grow
    with age, so the smallest is the oldest).
    reward_betas (b1..b4), std_floor: see bpp_sim.packing.reward.
    dataset / sequence_length: what reset() generates when no sequence is given.
    robot_packable: the mask keeps only the placements the cell's UR10 reaches without a
    collision (bpp_sim.robot_packable: the reachability map and the tool's descend against the
    heightmap the env plans on; when that leaves none, the reachable region's extreme points),
    as the agent node offers them. None: as the env places, on in the physics env's arm mode
    and off elsewhere. Metric sequences in the cell's layout only (the reach is in metres).
    """

    container_size: tuple[int, int, int] = (10, 10, 10)
    resolution: float = 0.01
    placement_margin: float = 0.0
    stability: str = 'flat'
    support_ratio: float = 0.8
    level_tolerance: float = 0.01
    support_margin: float = 0.0
    snap: float = 0.01
    orientations: str = 'yaw'
    lookahead: int = 1
    candidates: str = 'corners'
    max_candidates: int | None = None
    n_containers: int = 1
    multi_container: str = 'off'
    on_unplaceable: str = 'end'
    reward_betas: tuple[float, float, float, float] = DEFAULT_BETAS
    std_floor: float = DEFAULT_STD_FLOOR
    dataset: str = 'rs125'
    sequence_length: int = 150
    robot_packable: bool | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.container_size = tuple(int(v) for v in self.container_size)
        if len(self.container_size) != 3 or min(self.container_size) <= 0:
            raise ValueError(f'container_size must be three positive cell counts, '
                             f'got {self.container_size}')
        self.stability = check_rule(self.stability)  # an alias (pct) becomes its rule
        check_orientations(self.orientations)
        check_generator(self.candidates)
        if not 0.0 < self.support_ratio <= 1.0:
            raise ValueError(f'support_ratio must be in (0, 1], got {self.support_ratio}')
        if self.lookahead < 0:
            raise ValueError(f'lookahead must be >= 0, got {self.lookahead}')
        if self.multi_container not in MULTI_MODES:
            raise ValueError(f'multi_container must be one of {MULTI_MODES}, '
                             f'got {self.multi_container!r}')
        if self.n_containers < 1:
            raise ValueError(f'n_containers must be >= 1, got {self.n_containers}')
        if self.multi_container == 'off' and self.n_containers != 1:
            raise ValueError("n_containers > 1 needs multi_container parallel, sequential "
                             "or on-demand")
        if self.on_unplaceable not in ON_UNPLACEABLE:
            raise ValueError(f'on_unplaceable must be one of {ON_UNPLACEABLE}, '
                             f'got {self.on_unplaceable!r}')
        if len(self.reward_betas) != 4:
            raise ValueError('reward_betas must be four numbers (b1, b2, b3, b4)')
        if self.max_candidates is not None and self.max_candidates < 1:
            raise ValueError(f'max_candidates must be >= 1, got {self.max_candidates}')
        if not self.resolution > 0:
            raise ValueError(f'resolution must be positive, got {self.resolution}')
        for name in ('level_tolerance', 'snap'):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f'{name} must be in [0, 1) m, got {getattr(self, name)}')
        if not 0.0 <= self.support_margin < 100.0:
            raise ValueError(f'support_margin must be in [0, 100) cells, got '
                             f'{self.support_margin}')
        if not 0.0 <= self.placement_margin < 1.0:
            raise ValueError(f'placement_margin must be in [0, 1) m, got '
                             f'{self.placement_margin}')

    def tolerance_cells(self, metric: bool, metres: float | None = None) -> int:
        """level_tolerance (or `metres`) in whole cells; 0 for sequences in cells."""
        if not metric:
            return 0
        value = self.level_tolerance if metres is None else metres
        return int(np.floor(value / self.resolution + 1e-9))

    @property
    def spec(self) -> ContainerSpec:
        return ContainerSpec(*self.container_size)

    @property
    def action_size(self) -> int:
        """Length of the candidate list and the mask."""
        length, width, _ = self.container_size
        grid = len(ORIENTATIONS[self.orientations]) * length * width * self.n_containers
        if self.max_candidates is not None:
            return self.max_candidates
        return grid if self.candidates == 'grid' else min(grid, DEFAULT_MAX_CANDIDATES)

    def for_sequence(self, seq: Sequence) -> 'PackingConfig':
        """This config with container_size taken from a sequence (cells, or metres at
        `resolution`)."""
        return replace(self, container_size=container_spec(seq, self.resolution).size)


def container_spec(seq: Sequence, resolution: float = 0.01) -> ContainerSpec:
    """The grid of a sequence's container: integer cells, or metres at resolution."""
    if seq.metric:
        return ContainerSpec.from_metres(seq.container, resolution)
    return ContainerSpec(*(int(v) for v in seq.container))


class StructuredPacking(gym.Env):
    """Boxes dropped onto heightmaps, exactly as planned. See the module docstring."""

    metadata = {'render_modes': []}
    OUTCOMES: tuple[str, ...] = ('placed', 'unplaced')

    def __init__(self, config: PackingConfig | None = None) -> None:
        super().__init__()
        self.config = config or PackingConfig()
        cfg = self.config
        self.spec_grid = cfg.spec
        length, width, height = cfg.container_size
        self.n_actions = cfg.action_size
        big = float(max(cfg.container_size))
        self.observation_space = gym.spaces.Dict({
            'heightmaps': gym.spaces.Box(0.0, float(height), (cfg.n_containers, length, width),
                                         np.float32),
            'box': gym.spaces.Box(0.0, big, (3,), np.float32),
            'next_boxes': gym.spaces.Box(0.0, big, (cfg.lookahead, 3), np.float32),
        })
        self.action_space = gym.spaces.Discrete(self.n_actions)
        self.sequence: Sequence | None = None
        self._done = True
        # robot_packable: bpp_arm.reachability.PlaceChecker of the cell (built on first use).
        self.checker = None
        self._checker_key = None

    # ----------------------------------------------------------------- episode

    def reset(self, *, seed: int | None = None,
              options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        options = options or {}
        seq = options.get('sequence')
        if seq is None:
            seq = datasets.generate(self.config.dataset, self.np_random,
                                    n=self.config.sequence_length)
        self._load_sequence(seq)
        self._reset_state()
        self._advance_to_placeable()
        # An episode over before its first decision (no box placeable) still takes one step,
        # any action, which reports the end: the loop every caller runs needs no special case.
        self._ended_at_reset = self._done
        return self._observe(), self._info()

    def _load_sequence(self, seq: Sequence) -> None:
        spec = container_spec(seq, self.config.resolution)
        if spec.size != self.config.container_size:
            raise ValueError(f'sequence container {list(seq.container)} {seq.unit} is '
                             f'{list(spec.size)} cells; this env is '
                             f'{list(self.config.container_size)} (use '
                             f'PackingConfig.for_sequence)')
        self.sequence = seq
        margin = self.config.placement_margin
        if margin and not seq.metric:
            raise ValueError(f'placement_margin ({margin} m) needs a metric sequence; this one '
                             f'is in {seq.unit}')
        self.tolerance = self.config.tolerance_cells(seq.metric)
        self.cells = np.array([spec.box_cells(b.size, margin) for b in seq.boxes],
                              dtype=np.int32).reshape(-1, 3)
        # The stack rule weighs boxes by mass when every box has one, else by volume.
        if seq.boxes and all(b.mass is not None for b in seq.boxes):
            self.masses = np.array([b.mass for b in seq.boxes], dtype=float)
        else:
            self.masses = self.cells.prod(axis=1).astype(float)
        if seq.metric:
            self._real_volume = float(np.prod(seq.container))
        else:
            self._real_volume = float(self.spec_grid.volume)
        if self._robot_packable():
            if not seq.metric:
                raise ValueError(f'robot_packable needs a metric sequence (the arm\'s reach is '
                                 f'in metres); this one is in {seq.unit}')
            self._ensure_checker(tuple(float(v) for v in seq.container))

    def _reset_state(self) -> None:
        cfg = self.config
        n = cfg.n_containers
        self.heightmaps = np.zeros((n, *self.spec_grid.shape), dtype=np.int32)
        self.structures = [StackStructure(self.spec_grid.shape, self.tolerance,
                                          cfg.support_margin) for _ in range(n)]
        self.corner_points: list[list[tuple[int, int]]] = [[(0, 0)] for _ in range(n)]
        self.n_open = n if cfg.multi_container == 'parallel' else 1
        # Slot -> container id: a closed container's slot gets the next id (ids grow with age).
        self.slot_ids = list(range(n))
        self._next_id = n
        self.slot_volume = [0.0] * n   # real packed volume per slot
        self.slot_boxes = [0] * n
        self.closed: list[dict] = []
        self.outcomes: dict[int, dict] = {}
        self.index = 0
        self.packed_real_volume = 0.0
        self._done = False
        self._ended_at_reset = False
        self._cands = Candidates.empty(self.n_actions)
        self._mask = np.zeros(self.n_actions, dtype=bool)
        self._candidates_ms = 0.0

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        if self._done:
            if self._ended_at_reset:   # nothing placeable for the first box: report the end
                self._ended_at_reset = False
                return self._observe(), 0.0, True, False, self._info()
            raise RuntimeError('the episode is over; call reset()')
        action = int(action)
        if not 0 <= action < self.n_actions or not self._mask[action]:
            raise ValueError(f'action {action} is not a feasible candidate (see '
                             f'info["action_mask"])')
        cand = self._cands.at(action)
        c = cand['container']
        before = self.heightmaps[c].copy()
        outcome = self._place(self.index, cand)
        terms = reward_terms(before, self.heightmaps[c], cand['x'], cand['y'],
                             outcome.get('z', cand['z']), *cand['size'],
                             self.config.container_size[2], self.config.std_floor) \
            if outcome['status'] == 'placed' else None
        reward = shaped_reward(terms, self.config.reward_betas) if terms else 0.0
        self.index += 1
        self._advance_to_placeable()
        info = self._info()
        info['reward_terms'] = terms
        info['outcome'] = outcome
        return self._observe(), float(reward), self._done, False, info

    def _advance_to_placeable(self) -> None:
        """Compute the current box's candidates; open containers / skip / end as configured.

        info['candidates_ms'] is the time spent on the current box's candidates and masks
        (every container tried for it): the part of a decision the policy does not see."""
        cfg = self.config
        spent = 0.0
        while self.index < len(self.cells):
            start = time.perf_counter()
            self._compute_candidates()
            spent += time.perf_counter() - start
            self._candidates_ms = spent * 1e3
            if self._mask.any():
                return
            if cfg.multi_container in ('sequential', 'on-demand') and \
                    self.n_open < cfg.n_containers:
                self.n_open += 1
                continue
            if cfg.on_unplaceable == 'close' and self._close_fullest():
                continue
            if cfg.on_unplaceable in ('skip', 'close'):
                self._record(self.index, 'unplaced')
                self.index += 1
                spent = 0.0  # a rejected box is no decision
                continue
            break
        self._finish()

    def _close_fullest(self) -> bool:
        """Close the open container with the most packed volume (ties: the oldest) and put an
        empty one in its slot; False when every open container is empty (nothing to close).

        The fullest, because it has the least room left for the boxes still to come."""
        used = [s for s in range(self.n_open) if self.slot_boxes[s]]
        if not used:
            return False
        slot = max(used, key=lambda s: (self.slot_volume[s], -self.slot_ids[s]))
        self.closed.append({'container': self.slot_ids[slot],
                            'utilization': self.slot_volume[slot] / self._real_volume,
                            'boxes': self.slot_boxes[slot]})
        self._clear_slot(slot)
        return True

    def _clear_slot(self, slot: int) -> None:
        """An empty container in `slot` (hook: the physics env would also clear its world)."""
        self.heightmaps[slot] = 0
        self.structures[slot] = StackStructure(self.spec_grid.shape, self.tolerance,
                                               self.config.support_margin)
        self.corner_points[slot] = [(0, 0)]
        self.slot_volume[slot] = 0.0
        self.slot_boxes[slot] = 0
        self.slot_ids[slot] = self._next_id
        self._next_id += 1

    def _finish(self) -> None:
        for i in range(len(self.cells)):
            if i not in self.outcomes:
                self._record(i, 'unplaced')
        self._done = True
        self._cands = Candidates.empty(self.n_actions)
        self._mask = np.zeros(self.n_actions, dtype=bool)

    # ------------------------------------------------------------- candidates

    def _open_containers(self) -> list[int]:
        n = self.n_open
        if self.config.multi_container == 'on-demand':
            n = min(self.config.n_containers, self.n_open + 1)
        return list(range(n))

    def _compute_candidates(self) -> None:
        cfg = self.config
        mass = float(self.masses[self.index])

        def stack_check(c, x, y, z, dx, dy, dz):
            # candidates_for_box has already applied the box's own (com) support test.
            return self.structures[c].check(x, y, z, dx, dy, dz, mass, own_checked=True)

        points = None
        if cfg.candidates == 'corners-remembered':
            points = [np.array(p, dtype=np.intp).reshape(-1, 2) for p in self.corner_points]
        self._cands, self._mask = candidates_for_box(
            self.heightmaps, self.cells[self.index], cfg.container_size[2],
            orientations=cfg.orientations, rule=cfg.stability, generator=cfg.candidates,
            support_ratio=cfg.support_ratio, max_candidates=self.n_actions,
            containers=self._open_containers(), corner_points=points,
            stack_check=stack_check, tolerance=self.tolerance, snap=self._snap_cells(),
            snap_onto=self._snap_onto(), support_margin=cfg.support_margin)
        if self._robot_packable() and self._mask.any():
            self._keep_robot_packable()

    # ------------------------------------------------------- robot_packable

    def _robot_packable(self) -> bool:
        """Whether the mask keeps only what the arm reaches (PackingConfig.robot_packable)."""
        return bool(self.config.robot_packable)

    def _ensure_checker(self, container_m: tuple[float, float, float]) -> None:
        """The cell's PlaceChecker for this container size (built once per size)."""
        key = (self.config.n_containers, container_m)
        if self.checker is not None and self._checker_key == key:
            return
        from bpp_arm.layout import CellLayout
        from bpp_arm.reachability import PlaceChecker
        if self.checker is not None:
            self.checker.close()
        self.checker = PlaceChecker(CellLayout.for_cell(self.config.n_containers, container_m))
        self._checker_key = key

    def _reach_heights(self) -> list[np.ndarray]:
        """Each open container's heightmap (m) the arm's reach is judged on: the env's own."""
        return [h.astype(float) * self.config.resolution
                for h in self.heightmaps[:len(self._open_containers())]]

    def _box_size_m(self) -> tuple[float, float, float]:
        """The current box's length, width and height as it arrives (m): the cup holds its
        top, yaw only."""
        return tuple(float(v) for v in self.sequence.boxes[self.index].size)

    def _keep_robot_packable(self) -> None:
        """Mask what the arm cannot reach; when nothing is left, offer the extreme points of
        the region it reaches (padded to the action space)."""
        from bpp_sim.packing.candidates import HEIGHTMAP_RULES
        from bpp_sim.robot_packable import packable_candidates, reach_mask, RELEASE_HEIGHT
        cfg = self.config
        heights, size, cell = self._reach_heights(), self._box_size_m(), self._cell_m()

        def reach(cands, mask):
            return reach_mask(self.checker, cands, mask, cell, size[2], RELEASE_HEIGHT,
                              cfg.orientations, heights, box_lw=size[:2])
        # The region's extreme points are judged on the heightmap alone: not for `stack`.
        cands, mask, _ = packable_candidates(
            self._cands, self._mask, reach, self.heightmaps[:len(self._open_containers())],
            self.cells[self.index], cfg.container_size[2],
            extremes=cfg.stability in HEIGHTMAP_RULES, limit=self.n_actions,
            orientations=cfg.orientations, rule=cfg.stability, support_ratio=cfg.support_ratio,
            tolerance=self.tolerance, support_margin=cfg.support_margin)
        if len(cands) != self.n_actions:   # the region's extreme points: padded to the space
            padded = cands.take(np.arange(len(cands)), self.n_actions)
            padded.count = cands.count
            full = np.zeros(self.n_actions, dtype=bool)
            full[:len(mask)] = mask
            cands, mask = padded, full
        self._cands, self._mask = cands, mask

    def _cell_m(self) -> float:
        """Metres per cell of the current sequence."""
        return self.config.resolution

    def check_action(self, action: int) -> str | None:
        """Why candidate `action` of the current box cannot be made (None: it can). Boxes
        land here exactly as planned, so there is nothing to check; where an arm executes
        (the physics env's arm mode) the pick-and-place is planned in full."""
        return None

    def quick_check(self, action: int) -> str | None:
        """A cheaper look before check_action (None: nothing against it)."""
        return None

    def close(self) -> None:
        if self.checker is not None:
            self.checker.close()
            self.checker = None
        super().close()

    def _snap_cells(self) -> int:
        """Cells a footprint may snap onto a neighbour's edge: none on an exact heightmap
        (the edge is really there); the physics env's observed map overrides this."""
        return 0

    def _snap_onto(self) -> np.ndarray | None:
        """(n, L, W) cells a footprint may snap onto (None: any); see _snap_cells."""
        return None

    # ------------------------------------------------------------------ hooks

    def _place(self, index: int, cand: dict) -> dict:
        """Execute a chosen candidate (hook). Structured: exactly as planned."""
        z = self._update_belief(cand['container'], cand['x'], cand['y'], cand['size'], index)
        return self._record(index, 'placed', cand['container'], (cand['x'], cand['y'], z),
                            cand['size'], cand['orientation'])

    def _update_belief(self, container: int, x: int, y: int, size: tuple[int, int, int],
                       index: int) -> int:
        """Drop a box into the believed state (heightmap, stack structure, the remembered
        corner list); returns its bottom z. The only place the believed state changes."""
        dx, dy, dz = (int(s) for s in size)
        hm = self.heightmaps[container]
        self.n_open = max(self.n_open, container + 1)
        z = int(hm[x:x + dx, y:y + dy].max())
        hm[x:x + dx, y:y + dy] = z + dz
        self.structures[container].add(x, y, z, dx, dy, dz, float(self.masses[index]))
        length, width, height = self.config.container_size
        points = self.corner_points[container]
        seen = set(points)
        for p in ((x + dx, y), (x, y + dy), (x + dx, y + dy)):
            if p[0] < length and p[1] < width and p not in seen:
                points.append(p)
                seen.add(p)
        # Drop the points that can take nothing any more: their column is full.
        self.corner_points[container] = [p for p in points if hm[p] < height]
        return z

    def _record(self, index: int, status: str, container: int | None = None,
                position: tuple[int, int, int] | None = None,
                size: tuple[int, int, int] | None = None,
                orientation: int | None = None) -> dict:
        """File box `index` as placed / unplaced / fallen / toppled (once per box)."""
        if index in self.outcomes:
            raise RuntimeError(f'box {index} already recorded as '
                               f'{self.outcomes[index]["status"]}')
        rec: dict[str, Any] = {'status': status}
        if status == 'placed':
            # The record names the container (its id), the slot is where it stood.
            rec.update(container=self.slot_ids[container], slot=int(container),
                       x=int(position[0]), y=int(position[1]), z=int(position[2]),
                       size=tuple(int(s) for s in size), orientation=int(orientation))
            volume = self.sequence.boxes[index].volume
            self.packed_real_volume += volume
            self.slot_volume[container] += volume
            self.slot_boxes[container] += 1
        self.outcomes[index] = rec
        return rec

    def _observe(self) -> dict:
        """The observation from the believed state (hook; physics: the camera heightmap)."""
        k = self.config.lookahead
        box = np.zeros(3, dtype=np.float32)
        nxt = np.zeros((k, 3), dtype=np.float32)
        if not self._done and self.index < len(self.cells):
            box[:] = self.cells[self.index]
            ahead = self.cells[self.index + 1:self.index + 1 + k]
            nxt[:len(ahead)] = ahead
        return {'heightmaps': self.heightmaps.astype(np.float32), 'box': box,
                'next_boxes': nxt}

    def _info(self) -> dict:
        info = {'action_mask': self._mask.copy(), 'candidates': self._cands,
                'candidates_ms': self._candidates_ms, 'box_index': self.index,
                'utilization': self.utilization(), 'containers_used': self.containers_used(),
                'container_ids': np.array(getattr(self, 'slot_ids', [0]), dtype=np.int64)}
        if self._done:
            info['terminal_reward'] = info['utilization']
        return info

    # ---------------------------------------------------------------- results

    def containers_used(self) -> int:
        used = {o['container'] for o in getattr(self, 'outcomes', {}).values()
                if o['status'] == 'placed'}
        return max(1, len(used))

    def closed_containers(self) -> list[dict]:
        """The containers closed so far (on_unplaceable='close'), in closing order: id,
        utilization (real packed volume / container volume) and boxes."""
        return [dict(c) for c in getattr(self, 'closed', [])]

    def open_containers(self) -> list[dict]:
        """The containers open now with at least one box, by slot (same fields)."""
        return [{'container': self.slot_ids[s],
                 'utilization': self.slot_volume[s] / self._real_volume,
                 'boxes': self.slot_boxes[s]}
                for s in range(len(self.slot_ids)) if self.slot_boxes[s]]

    def utilization(self) -> float:
        """Packed volume / volume of the containers used (real units): also T."""
        if self.sequence is None:
            return 0.0
        return self.packed_real_volume / (self._real_volume * self.containers_used())

    def episode_record(self) -> dict:
        """The episode in the placements file format (units of the sequence)."""
        seq = self.sequence
        if seq is None:
            raise RuntimeError('no episode yet; call reset()')
        scale = self.config.resolution if seq.metric else 1
        placements, lists = [], {s: [] for s in self.OUTCOMES if s != 'placed'}
        for i, box in enumerate(seq.boxes):
            rec = self.outcomes.get(i)
            if rec is None:
                continue  # still to come (the episode is not over)
            if rec['status'] == 'placed':
                perm = ORIENTATIONS[self.config.orientations][rec['orientation']]
                size = [box.size[p] for p in perm]
                pos = [rec['x'] * scale, rec['y'] * scale, rec['z'] * scale]
                if seq.metric:
                    pos = [round(v, 9) for v in pos]
                placements.append({'id': box.id, 'container': rec['container'],
                                   'position': pos, 'size': size})
            else:
                lists.setdefault(rec['status'], []).append(box.id)
        out = {'container': {'size': list(seq.container)}, 'placements': placements}
        if seq.metric:
            out['unit'] = 'm'
        out.update(lists)
        out['utilization'] = self.utilization()
        out['containers_used'] = self.containers_used()
        if self.config.on_unplaceable == 'close':
            out['closed_containers'] = self.closed_containers()
            out['open_containers'] = self.open_containers()
        return out
