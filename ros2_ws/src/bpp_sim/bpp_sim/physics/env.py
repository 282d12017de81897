"""`PhysicsPacking`: the structured environment's API on the PyBullet cell, closed loop.

Same observation, action and info as `StructuredPacking`. A chosen candidate is executed in
`direct` mode (the box is released just above its target with the placement error model) and
settled; the heightmap the policy sees next, and plans on, is the depth camera's after settling.
The believed heightmap (the observation before the step plus the box as planned) is kept
beside it and the gap between the two is reported in `info['physics']` every step.

In `arm` mode (PhysicsOptions.arm) the simulated UR10 places each box instead: it waits at the
pick station, the pick-and-place is planned by bpp_arm against the observed stacks (links, tool
and held parcel collision-checked) and followed at the physics step, as the node graph's cell
does, without ROS. The action mask then holds only what the arm can reach
(PackingConfig.robot_packable, on by default in arm mode), and `quick_check` and
`check_action` look at a candidate, then plan it in full, before it is chosen (the agent
node's refine step; `bpp_agent.runner.pack_sequence` uses them).

Every box ends in the episode record once: `placements` (upright, inside; settled pose),
`toppled`, `fallen`, `unplaced` or (arm mode) `arm_failed`. A box that is knocked over later
is re-filed: the record holds its final state. `utilization` counts only the boxes of `placements`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from bpp_sim.packing.candidates import ORIENTATIONS
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.physics.camera import CameraParams
from bpp_sim.physics.cell import Cell, CellConfig, RELEASE_SLACK
from bpp_sim.physics.containers import ContainerGeometry
from bpp_sim.physics.observer import HEIGHT_ROUNDING, HeightmapObserver, release_reach_cells
from bpp_sim.physics.parcels import DEFAULT_DENSITY, ParcelSpec
from bpp_sim.physics.placement import PlacementErrorModel, release_offset, resting_bottom
from bpp_sim.physics.settling import FALLEN, PLACED, TOPPLED, OutcomeParams, SettleParams
from bpp_sim.physics.transforms import permutation_rotation, world_extents
from bpp_sim.physics.world import PhysicsParams
from bpp_sim.robot_packable import RELEASE_CLEARANCE, RELEASE_HEIGHT

ARM_FAILED = 'arm_failed'


@dataclass(frozen=True)
class PhysicsOptions:
    """What the physics env adds to PackingConfig. Also read from config.extra['physics'] (a
    dict of these field names; nested dataclasses as dicts)."""

    # Metres per cell for sequences in cells (RS-125 and the AAAI sets): 10 cells -> 0.8 m.
    unit_cell_size: float = 0.08
    placement_error: PlacementErrorModel = field(default_factory=PlacementErrorModel)
    camera: CameraParams = field(default_factory=CameraParams)
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    settle: SettleParams = field(default_factory=SettleParams)
    outcome: OutcomeParams = field(default_factory=OutcomeParams)
    occlusion: str = 'ray-bound'
    # Lean each box this far (m) toward the -x / -y neighbour or wall it is planned against
    # (a corner-seeking release): the compliant descent slides it flush there, so the placement
    # error does not leave a sliver of a gap that costs the next exact-fit box a cell.
    corner_push: float = 0.01
    # Also lean toward a +x / +y neighbour or wall when the box touches one there and nothing
    # on the opposite side: the release slides against whichever neighbour the plan touches.
    slide_any_side: bool = True
    # Release as the cell's agent node sends the arm (bpp_sim.physics.placement.release_offset):
    # the lean, then moved to the nearest offset this far (m) from the walls and from what the
    # camera sees above the box's bottom. None: the lean alone.
    release_clearance: float | None = None
    # Blind cells keep the camera's earlier view of them (capped by the ray bound) unless it
    # saw an unexpected change within a box's reach (heightmap.remembered_blind). False: the
    # ray bound alone.
    remember_blind: bool = True
    # A cell's observed height is one that more than this share of it reaches: a box nudged a
    # few mm into a cell does not claim it (the next box released there slides off it).
    min_coverage: float = 0.3
    # Observed metres -> cells: 'nearest' (a top tilted by a few mm stays on its level; the
    # release height is taken from the metric map, so nothing collides) or 'up' (never below).
    height_rounding: str = 'nearest'
    density: float = DEFAULT_DENSITY  # kg/m^3 for boxes without a mass (cells: volume in m^3)
    friction: float = 0.5
    restitution: float = 0.0
    wall_thickness: float = 0.02
    gui: bool = False
    # Draw the floor (pictures) and load the UR10 and conveyor (pictures; direct mode does not
    # use them).
    floor_visual: bool = False
    with_arm: bool = False
    # Place every box with the simulated UR10 (links and tool colliding): planned by bpp_arm
    # against the observed stacks from the arm's joint state, picked at the pick station,
    # released at the agent node's release centre (the lean, clear of walls and neighbours by
    # release_clearance, default the node's), followed at the physics step. The placement
    # error is then the arm's own: its tracking, the cup's release, the neighbours it slides
    # against. Yaw turns only (the cup holds the parcel's top). Implies with_arm.
    arm: bool = False
    # Arm mode: each plan followed as the arm node follows it (bpp_arm.execution's
    # ExecutionSettings, its defaults), checked against the plan at the cell node's
    # joint-state rate (Cell.follow): a parcel that touches down early (a neighbour's edge, a
    # surface higher than observed) let go there and the arm retreating, a tracking error past
    # the tolerance stopping the arm. False: every plan followed to its end, whatever the arm
    # meets.
    tracked: bool = True

    def __post_init__(self) -> None:
        if not self.unit_cell_size > 0:
            raise ValueError(f'unit_cell_size must be > 0 m, got {self.unit_cell_size}')
        if self.height_rounding not in HEIGHT_ROUNDING:
            raise ValueError(f'height_rounding must be one of {HEIGHT_ROUNDING}, '
                             f'got {self.height_rounding!r}')
        if not self.corner_push >= 0:
            raise ValueError(f'corner_push must be >= 0 m, got {self.corner_push}')
        if not self.density > 0:
            raise ValueError(f'density must be > 0 kg/m^3, got {self.density}')

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> 'PhysicsOptions':
        nested = {'placement_error': PlacementErrorModel, 'camera': CameraParams,
                  'physics': PhysicsParams, 'settle': SettleParams, 'outcome': OutcomeParams}
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f'unknown physics option(s) {", ".join(unknown)}; '
                             f'choose from {", ".join(sorted(known))}')
        kw = {}
        for key, value in data.items():
            if key in nested and isinstance(value, dict):
                sub = nested[key]
                bad = sorted(set(value) - {f.name for f in fields(sub)})
                if bad:
                    raise ValueError(f'unknown {key} option(s) {", ".join(bad)}')
                value = sub(**value)
            kw[key] = value
        return cls(**kw)


class PhysicsPacking(StructuredPacking):
    """StructuredPacking whose placements are simulated and whose state is seen by camera."""

    OUTCOMES = ('placed', 'unplaced', 'fallen', 'toppled', ARM_FAILED)

    def __init__(self, config: PackingConfig | None = None,
                 physics: PhysicsOptions | None = None) -> None:
        super().__init__(config)
        if self.config.on_unplaceable == 'close':
            # Closing swaps a full container for an empty one; the simulated cell has no
            # container exchange (yet), so the stream protocol is the structured env's only.
            raise ValueError("on_unplaceable='close' is not available in the physics env")
        if physics is None:
            physics = PhysicsOptions.from_dict(dict(self.config.extra.get('physics', {})))
        self.physics = physics
        if physics.arm and self.config.orientations not in ('none', 'yaw'):
            raise ValueError(f"arm mode turns parcels about z only: orientations must be 'none' "
                             f"or 'yaw', got {self.config.orientations!r}")
        self.cell: Cell | None = None
        # Arm mode or robot_packable: bpp_arm.reachability.PlaceChecker of the cell.
        self.checker = None
        self._cell_key: tuple | None = None

    # ----------------------------------------------------------------- set-up

    def _load_sequence(self, seq) -> None:
        super()._load_sequence(seq)
        self.cell_size = self.config.resolution if seq.metric else self.physics.unit_cell_size
        scale = 1.0 if seq.metric else self.cell_size
        self.metric_sizes = np.array([b.size for b in seq.boxes], dtype=float).reshape(-1, 3)
        self.metric_sizes *= scale
        length, width, height = self.config.container_size
        inner = tuple(float(v) * scale for v in seq.container) if seq.metric else \
            (length * scale, width * scale, height * scale)
        self._build_cell(inner)
        self.parcel_specs = []
        for box, size in zip(seq.boxes, self.metric_sizes):
            self.parcel_specs.append(ParcelSpec.from_size(
                box.id, tuple(size), mass=box.mass if seq.metric else None,
                density=self.physics.density, friction=self.physics.friction,
                restitution=self.physics.restitution))

    def _build_cell(self, inner: tuple[float, float, float]) -> None:
        key = (inner, self.config.n_containers)
        if self.cell is not None and self._cell_key == key:
            return
        self._close_cell()
        p = self.physics
        geom = ContainerGeometry(*inner, wall_thickness=p.wall_thickness)
        cfg = CellConfig(n_containers=self.config.n_containers, container=geom,
                         camera=p.camera, physics=p.physics, settle=p.settle,
                         outcome=p.outcome, placement_error=p.placement_error,
                         floor_visual=p.floor_visual, with_arm=p.with_arm or p.arm)
        self.cell = Cell(cfg, gui=p.gui)
        if p.arm or self._robot_packable():
            from bpp_arm.layout import CellLayout
            from bpp_arm.reachability import PlaceChecker
            self.checker = PlaceChecker(CellLayout.for_cell(
                self.config.n_containers, inner, wall_thickness=p.wall_thickness))
        self._cell_key = key

    def _close_cell(self) -> None:
        if self.cell is not None:
            self.cell.close()
            self.cell = None
        if self.checker is not None:
            self.checker.close()
            self.checker = None

    def _reset_state(self) -> None:
        super()._reset_state()
        self.cell.reset()
        n = self.config.n_containers
        self.believed = self.heightmaps.copy()
        self.box_ids: dict[str, int] = {}
        self.physical: dict[int, dict] = {}
        self.last_physics: dict[str, Any] = {}
        self._noise_rng = np.random.default_rng(self.np_random.integers(2**63))
        self._plans: dict[tuple, Any] = {}   # arm mode: (box, candidate) -> plan or why not
        self.arm_contacts: list[dict] = []
        self.touchdowns: list[str] = []      # arm mode: parcels let go on an early touch-down
        self.arm_stops: list[dict] = []      # arm mode: where the arm stopped, and why
        self.arm_failures: list[dict] = []   # arm mode: each box the arm could not place, why
        # How far a box the camera sees move may have gone into hidden cells: the release's
        # slack (the lean plus the sideways slide of Cell.place_direct), not a whole box.
        self._reach_cells = release_reach_cells(self.cell_size, self.physics.corner_push,
                                                RELEASE_SLACK)
        self.observer = HeightmapObserver(
            n, self.spec_grid.shape, self.cell_size, self.config.container_size[2],
            self._reach_cells, int(self.cells.min()) if len(self.cells) else 1,
            remember_blind=self.physics.remember_blind,
            height_rounding=self.physics.height_rounding, top_slack_cells=self.tolerance)
        self.points: list[np.ndarray | None] = [None] * n   # each view's points
        for c in range(n):
            self._observe_container(c)

    def close(self) -> None:
        self._close_cell()
        super().close()

    # ------------------------------------------------------------- execution

    def _place(self, index: int, cand: dict) -> dict:
        c, x, y = cand['container'], cand['x'], cand['y']
        dx, dy, dz = (int(s) for s in cand['size'])
        perm = ORIENTATIONS[self.config.orientations][cand['orientation']]
        rotation = permutation_rotation(perm)
        ext = np.abs(rotation) @ self.metric_sizes[index]
        # Planned rest: centred on its cells (a box smaller than its rounded-up cells keeps
        # slack on every side), bottom on the observed surface under it (a footprint snapped
        # onto a neighbour's edge cells leaves them out: they stand above its z).
        bottom = resting_bottom(self.observed_m[c], self.heightmaps[c], x, y, dx, dy,
                                cand['z'], self.cell_size)
        centre = np.array([(x + dx / 2) * self.cell_size, (y + dy / 2) * self.cell_size,
                           bottom + ext[2] / 2])
        believed = self.heightmaps[c].copy()
        believed[x:x + dx, y:y + dy] = cand['z'] + dz
        spec = self.parcel_specs[index]
        if self.physics.arm:
            plan = self._arm_plan(index, cand)
            if isinstance(plan, str):
                return self._arm_failed(index, c, plan)
            # Where the camera may see the new box's top: the plan grown by the release slack.
            self.observer.expect(c, x, y, dx, dy, bottom + float(ext[2]))
            self.cell.spawn_at_pick(spec)
            from bpp_arm.execution import ExecutionSettings
            yaw = np.pi / 2 * self._yaw_index(cand)
            run = self.cell.execute_plan(spec.id, plan, c, self._release_centre(index, cand),
                                         yaw, ExecutionSettings() if self.physics.tracked
                                         else None, self.checker.config)
            report = run['settle']
            contacts = [f'{link} - {obstacle}' for link, obstacle in run['arm_contacts']]
            if contacts:
                self.arm_contacts.append({'id': spec.id, 'contacts': contacts})
            if run['touchdown']:
                self.touchdowns.append(spec.id)
            if run['failure']:
                self.arm_stops.append({'id': spec.id, 'reason': run['failure']})
            if report is None:   # the arm stopped holding it: taken out, as the cell does
                self.cell.remove_parcel(spec.id)
                self.cell.settle()
                return self._arm_failed(index, c, f'the arm stopped: {run["failure"]}')
            if run['grasped'] != spec.id:
                self.cell.remove_parcel(spec.id)
                return self._arm_failed(index, c, f'the cup did not grasp {spec.id}')
        else:
            # Where the camera may see the new box's top: the plan grown by the release slack.
            self.observer.expect(c, x, y, dx, dy, bottom + float(ext[2]))
            self.cell.place_direct(spec, c, centre, rotation, self.np_random,
                                   error=self._leaning_error(c, x, y, dx, dy, bottom,
                                                             (ext[0] / 2, ext[1] / 2)))
            report = self.cell.settle()
        self.box_ids[spec.id] = index
        changed = self._refresh_outcomes()
        status = self.physical[index]['status']
        if status == PLACED:
            # Stack structure and corner points follow the settled footprint (to the nearest
            # cell); the heightmap is then replaced by what the camera sees.
            fx, fy, fdx, fdy = self._settled_footprint(index)
            z = self._update_belief(c, fx, fy, (fdx, fdy, dz), index)
            rec = self._record(index, 'placed', c, (x, y, z), (dx, dy, dz), cand['orientation'])
        else:
            rec = self._record(index, status)
        self._observe_container(c)
        self.believed[c] = believed
        self.last_physics = self._step_report(c, index, report, changed)
        return rec

    # -------------------------------------------------------------- arm mode

    def _compute_candidates(self) -> None:
        self._plans = {}
        super()._compute_candidates()   # the robot-packable mask on the observed stacks

    def _robot_packable(self) -> bool:
        """PackingConfig.robot_packable; None: on in arm mode, off in direct mode."""
        if self.config.robot_packable is None:
            return self.physics.arm
        return bool(self.config.robot_packable)

    def _ensure_checker(self, container_m) -> None:
        pass   # _build_cell makes the checker with the cell (its wall thickness)

    def _reach_heights(self) -> list[np.ndarray]:
        return list(self.observed_m)   # what the camera sees, as the agent node plans

    def _box_size_m(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self.metric_sizes[self.index])

    def _cell_m(self) -> float:
        return self.cell_size

    def check_action(self, action: int) -> str | None:
        """Arm mode: None when the pick-and-place to candidate `action` of the current box
        plans clear of the cell and the observed stacks, from the arm's joint state; else
        why not. The plan is kept for `step`."""
        if not self.physics.arm:
            return None
        plan = self._arm_plan(self.index, self._cands.at(int(action)))
        return plan if isinstance(plan, str) else None

    def quick_check(self, action: int) -> str | None:
        """Arm mode: the agent node's quick look before the full plan (the straight descend to
        candidate `action` against the observed stacks on the map's branches): None when one
        clears, else why not."""
        if not self.physics.arm:
            return None
        cand = self._cands.at(int(action))
        return self.checker.descend_check(
            int(cand['container']), self._release_centre(self.index, cand),
            tuple(float(v) for v in self.metric_sizes[self.index]), self._yaw_index(cand),
            list(self.observed_m), RELEASE_HEIGHT, grasp=cand['grasp'])

    def _yaw_index(self, cand: dict) -> int:
        """The cup's turn for a candidate: 1 (a quarter turn about z) when its footprint is
        the box's swapped, else 0. The permutation's own rotation would turn the box over,
        which its shape allows and the cup does not."""
        return int(ORIENTATIONS[self.config.orientations][cand['orientation']][0] == 1)

    def _release_centre(self, index: int, cand: dict) -> np.ndarray:
        """Where the arm sends the box centre (container frame, m): centred on its cells,
        leaned and cleared as the agent node sends it, resting on the observed surface."""
        c, x, y = cand['container'], cand['x'], cand['y']
        dx, dy, _ = (int(s) for s in cand['size'])
        perm = ORIENTATIONS[self.config.orientations][cand['orientation']]
        ext = np.abs(permutation_rotation(perm)) @ self.metric_sizes[index]
        bottom = resting_bottom(self.observed_m[c], self.heightmaps[c], x, y, dx, dy,
                                cand['z'], self.cell_size)
        clearance = self.physics.release_clearance
        bx, by = self._release_bias(c, x, y, dx, dy, bottom, (ext[0] / 2, ext[1] / 2),
                                    RELEASE_CLEARANCE if clearance is None else clearance)
        return np.array([(x + dx / 2) * self.cell_size + bx, (y + dy / 2) * self.cell_size + by,
                         bottom + ext[2] / 2])

    def _arm_plan(self, index: int, cand: dict):
        """The PickPlacePlan for box `index` to `cand` (cached per box and candidate), or the
        PlanningError's message."""
        from bpp_arm.planning import PlanningError
        key = (index, int(cand['x']), int(cand['y']), int(cand['z']), int(cand['container']),
               int(cand['orientation']), cand['grasp'])
        if key not in self._plans:
            _, q, _ = self.cell.joint_states()
            try:
                self._plans[key] = self.checker.plan(
                    int(cand['container']), self._release_centre(index, cand),
                    tuple(float(v) for v in self.metric_sizes[index]), self._yaw_index(cand),
                    list(self.observed_m), RELEASE_HEIGHT, q_start=np.asarray(q),
                    grasp=cand['grasp'])
            except PlanningError as exc:
                self._plans[key] = str(exc)
        return self._plans[key]

    def _arm_failed(self, index: int, container: int, why: str) -> dict:
        self.last_physics = {'status': ARM_FAILED, 'reason': why}
        self.arm_failures.append({'id': self.sequence.boxes[index].id, 'reason': why})
        self._observe_container(container)
        return self._record(index, ARM_FAILED)

    def _snap_cells(self) -> int:
        """The observed map's edge cells may be partly free: snap within the tolerance."""
        return self.config.tolerance_cells(self.sequence.metric, self.config.snap)

    def _snap_onto(self) -> np.ndarray:
        """Only onto cells the camera saw partly free: a neighbour that fills its edge cell
        (it stands where it was planned) leaves nothing to slide into."""
        return self.observer.partial

    def _leaning_error(self, c: int, x: int, y: int, dx: int, dy: int, bottom: float,
                       half: tuple[float, float]) -> PlacementErrorModel:
        """The error model with the release leaned toward each of -x, -y where the box is
        planned against a wall or against a neighbour standing above its bottom (seen by the
        camera); with `slide_any_side`, toward +x / +y where it touches something only on that
        side; toward open floor it is released as planned (`release_offset`, which the agent
        node uses too). A box leaned into a face squares against it (a corner touching first
        turns the pushed box until its face meets the face): no yaw error then. With
        release_clearance, released where the agent node sends the arm (the lean, then clear
        of the walls and the observed points), the error model's yaw kept."""
        push, clearance = self.physics.corner_push, self.physics.release_clearance
        model = self.physics.placement_error
        if push == 0 and clearance is None:
            return model
        bias = self._release_bias(c, x, y, dx, dy, bottom, half, clearance)
        if bias == (0.0, 0.0):
            return model
        return replace(model, bias=bias) if clearance is not None else \
            replace(model, bias=bias, yaw_sigma=0.0)

    def _release_bias(self, c: int, x: int, y: int, dx: int, dy: int, bottom: float,
                      half: tuple[float, float], clearance: float | None
                      ) -> tuple[float, float]:
        """The release's (bx, by) offset (m) from the planned centre, as the agent node sends
        the arm (`release_offset` on the observed map and points)."""
        return release_offset(self.observed_m[c], self.points[c], x, y, dx, dy, bottom,
                              self.cell_size, half, self.physics.corner_push,
                              self.physics.slide_any_side, self.config.placement_margin,
                              clearance)

    def _settled_footprint(self, index: int) -> tuple[int, int, int, int]:
        """(x, y, dx, dy) cells of a settled box's footprint: the cells it covers more than
        min_coverage of, as the observed heightmap counts them (so its corner points land on
        the first free cell)."""
        phys = self.physical[index]
        ext = world_extents(self.metric_sizes[index], phys['quat'])[0]
        cover = self.physics.min_coverage
        lo = np.floor((phys['centre'][:2] - ext[:2] / 2) / self.cell_size + cover).astype(int)
        hi = np.ceil((phys['centre'][:2] + ext[:2] / 2) / self.cell_size - cover).astype(int)
        shape = np.array(self.spec_grid.shape)
        lo = np.clip(lo, 0, shape - 1)
        hi = np.clip(np.maximum(hi, lo + 1), 1, shape)
        return int(lo[0]), int(lo[1]), int(hi[0] - lo[0]), int(hi[1] - lo[1])

    def _refresh_outcomes(self) -> list[str]:
        """Re-classify every box in the cell; returns ids whose status changed."""
        changed = []
        for box_id, out in self.cell.outcomes().items():
            i = self.box_ids[box_id]
            old = self.physical.get(i)
            if old is not None and old['status'] != out['status']:
                changed.append(box_id)
            self.physical[i] = out
        return changed

    def _observe_container(self, c: int) -> None:
        obs = self.cell.observe(c, self.spec_grid.shape, self.cell_size, rng=self._noise_rng,
                                occlusion=self.physics.occlusion,
                                min_coverage=self.physics.min_coverage)
        self.points[c] = obs.points
        self.heightmaps[c] = self.observer.update(c, obs)

    @property
    def observed_m(self) -> np.ndarray:
        """(n, L, W) metres: what the planner sees of each container (the observer's)."""
        return self.observer.observed_m

    @property
    def occluded(self) -> np.ndarray:
        return self.observer.occluded

    def _step_report(self, c: int, index: int, report, changed: list[str]) -> dict:
        gap = self.observed_m[c] / self.cell_size - self.believed[c]
        out = self.physical[index]
        return {
            'status': out['status'], 'displaced': out['displaced'],
            'displacement_m': out['displacement'], 'tilt_rad': out['tilt'],
            'settled': report.settled, 'settle_steps': report.steps,
            'changed': changed, 'occluded_cells': int(self.occluded[c]),
            'gap_mean_abs': float(np.abs(gap).mean()), 'gap_max_abs': float(np.abs(gap).max()),
            'cells_differ': int((np.abs(gap) >= 1.0).sum()),
        }

    # ----------------------------------------------------------------- views

    def _observe(self) -> dict:
        """The camera's heightmaps (cells) after settling; self.heightmaps holds them."""
        return super()._observe()

    def _info(self) -> dict:
        info = super()._info()
        info['physics'] = dict(getattr(self, 'last_physics', {}))
        if hasattr(self, 'believed'):
            info['believed_heightmaps'] = self.believed.astype(np.float32)
        return info

    def step(self, action: int):
        self.last_physics = {}
        return super().step(action)

    def utilization(self) -> float:
        """Volume of the boxes resting upright inside their container / containers used."""
        if self.sequence is None or not hasattr(self, 'physical'):
            return 0.0
        packed = sum(self.sequence.boxes[i].volume for i, o in self.physical.items()
                     if o['status'] == PLACED)
        return packed / (self._real_volume * self.containers_used())

    def episode_record(self) -> dict:
        """The placements format with the settled result, plus `physics` (planned and settled
        pose of every simulated box, counts)."""
        out = super().episode_record()
        seq = self.sequence
        unit = 1.0 if seq.metric else self.cell_size
        placements, lists = [], {FALLEN: [], TOPPLED: []}
        boxes = []
        ids, _, quats = self.cell.box_poses()
        quat_of = dict(zip(ids, quats))
        for i, box in enumerate(seq.boxes):
            phys = self.physical.get(i)
            if phys is None:
                continue
            rec = self.cell.parcels[box.id]
            centre = phys['centre'] / unit
            pose = {'position': _rounded(centre), 'quaternion': _rounded(quat_of[box.id])}
            if phys['status'] == PLACED:
                ext = world_extents(self.metric_sizes[i], quat_of[box.id])[0] / unit
                placements.append({'id': box.id, 'container': phys['container'],
                                   'position': _rounded(centre - ext / 2),
                                   'size': _rounded(ext)})
            else:
                lists[phys['status']].append({'id': box.id, 'pose': pose})
            boxes.append({'id': box.id, 'container': phys['container'],
                          'status': phys['status'], 'displaced': phys['displaced'],
                          'planned': {'position': _rounded(rec.planned_centre / unit),
                                      'quaternion': _rounded(rec.planned_quat)},
                          'settled': pose,
                          'displacement_m': round(phys['displacement'], 6),
                          'tilt_deg': round(float(np.rad2deg(phys['tilt'])), 3)})
        out['placements'] = placements
        out['fallen'] = lists[FALLEN]
        out['toppled'] = lists[TOPPLED]
        out['unplaced'] = [b.id for i, b in enumerate(seq.boxes)
                           if self.outcomes.get(i, {}).get('status') == 'unplaced']
        out['utilization'] = self.utilization()
        out['physics'] = {'env': 'physics', 'mode': 'arm' if self.physics.arm else 'direct',
                          'cell_size_m': self.cell_size,
                          'pose_frame': 'container (box centre)', 'boxes': boxes,
                          'counts': {s: sum(b['status'] == s for b in boxes)
                                     for s in (PLACED, TOPPLED, FALLEN)},
                          'displaced': sum(b['displaced'] for b in boxes)}
        if self.physics.arm:
            # Each contact of an arm link or the tool with the cell or a parcel, per box.
            out['physics']['arm_contacts'] = list(self.arm_contacts)
            out['physics']['touchdowns'] = list(self.touchdowns)
            out['physics']['arm_stops'] = list(self.arm_stops)
            out['physics']['arm_failures'] = list(self.arm_failures)
            out['physics']['counts'][ARM_FAILED] = len(out.get(ARM_FAILED, []))
        return out


def _rounded(values: np.ndarray, digits: int = 6) -> list[float]:
    return [round(float(v), digits) for v in values]
