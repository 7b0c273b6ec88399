"""A pybullet world holding one Jenga tower on a table.

The physics recipe follows physics-notes.md (measured here): rigid maximal-coordinate boxes with
their true inertia, friction set to ``sqrt(mu)`` per body because pybullet multiplies the two
bodies' coefficients, friction anchors, 480 Hz with 50 solver iterations, warm starting 0.5
(physics-notes has 0.85; see :class:`PhysicsConfig`), contact ERP 0.4, and sleeping disabled so
that a settled tower still reacts to a removal.

Every world owns its own physics client, so several worlds can live in one process.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import math
import tempfile
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jenga_vision.errors import ImpossibleTowerError, JengaError
from jenga_vision.tower import (
    BlockDims,
    BlockPlacement,
    DispersionConfig,
    TowerSpec,
    draw_block_dims,
    parse_block_name,
    stack_tower,
    validate_occupancy,
)
from render.block_mesh import write_block_mesh
from render.physics_client import PhysicsClient, pybullet

__all__ = [
    "CollapseCriteria",
    "Contact",
    "JengaWorld",
    "PhysicsConfig",
    "PhysicsDivergedError",
    "PullResult",
    "Verdict",
    "WorldState",
]

_COLLIDES_GROUP = 1
_COLLIDES_MASK = 0xFFFF
_PARK_Z_M = -10.0
_RAMP_S = 0.1


class PhysicsDivergedError(JengaError):
    """The simulation produced NaN or exploding velocities."""


@dataclass(frozen=True)
class PhysicsConfig:
    """Solver settings and material constants.

    ``mu`` and ``mu_ground`` are the effective pairwise coefficients (block-block, block-table);
    the world converts them to pybullet's per-body values.

    ``warm_starting_factor`` is 0.5, not physics-notes' 0.85. At 0.85 a tower standing on thin
    legs (the low centres pulled, as in a game) rocks in a solver limit cycle at about 7 Hz
    that never dies down (L17S1 0.18-0.5 mm peak to peak after a quarter turn of the table; a
    block placed on that top landed 1.25 mm and 0.93 deg off), and a loose low centre can
    creep out. Measured on seed 0 with L1S1, L2S1 and L3S2 gone, over the second after each
    of two quarter turns: 0.85 0.18-0.5 mm, 0.8 0.033/0.012, 0.7 0.014/0.002, 0.5
    0.0014/0.0012. Seed 3's full tower over 5 s from the as-built pose: its L1S1 creeps to
    0.46 mm at 0.85 and 1.2 mm at 0.65-0.7, growing; at 0.5-0.6 nothing creeps (0.24 mm,
    the first sag). Full towers (seeds 0-2) sag 0.21-0.32 mm in the first second (0.15-0.23
    at 0.85) and then stand within 0.03 mm; 0.1 creeps 1.1 mm.

    ``rest_window_s`` and ``rest_drift_m``: inside :meth:`JengaWorld.left_alone`, a tower
    is frozen (see there) when no block's mean position over the second half of the last
    ``rest_window_s`` is more than ``rest_drift_m`` from its mean over the first half.
    """

    time_step_s: float = 1.0 / 480.0
    solver_iterations: int = 50
    warm_starting_factor: float = 0.5
    contact_erp: float = 0.4
    mu: float = 0.213
    mu_ground: float = 0.5
    gravity_mps2: float = 9.81
    max_speed_mps: float = 20.0
    build_overlap_m: float = 1.0e-5
    rest_window_s: float = 0.25
    rest_drift_m: float = 2.0e-5

    def __post_init__(self) -> None:
        if not (0 < self.time_step_s <= 0.01):
            raise JengaError(f"time_step_s must be in (0, 0.01], got {self.time_step_s}")
        if not (isinstance(self.solver_iterations, int) and self.solver_iterations >= 1):
            raise JengaError(f"solver_iterations must be >= 1, got {self.solver_iterations!r}")
        for name in ("mu", "mu_ground"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 2):
                raise JengaError(f"{name} must be in [0, 2], got {value!r}")
        if not (self.rest_window_s > 0 and self.rest_drift_m > 0):
            raise JengaError("rest_window_s and rest_drift_m must be positive")


@dataclass(frozen=True)
class CollapseCriteria:
    """When a tower counts as fallen, and when it counts as at rest.

    A tower has collapsed when, at rest (or at the end of the watch), some present block is
    more than ``drift_m`` from, or turned more than ``tilt_deg`` against, its reference pose;
    or at once, when a block is beyond ``fall_drift_m`` or ``fall_tilt_deg``, which no
    standing tower reaches. Rotation matters: near the top a toppling level first only tilts
    (physics-notes.md). A tower that wobbles past 5 mm and comes back to rest within the
    limits stands: a dispersed tower re-levelling onto a thinner centre block overshoots to
    ~6 mm and rests at ~3 mm (measured). At rest means every block slower than the speed
    limits for ``rest_window_s`` in a row.
    """

    drift_m: float = 0.005
    tilt_deg: float = 5.0
    fall_drift_m: float = 0.02
    fall_tilt_deg: float = 15.0
    rest_speed_mps: float = 0.002
    rest_angular_radps: float = 0.05
    rest_window_s: float = 0.1


@dataclass(frozen=True)
class Contact:
    """One contact point between two bodies after the last step.

    ``normal`` points from ``body_b`` to ``body_a``; ``friction_N`` holds the two lateral
    friction force magnitudes along ``friction_dirs``. Names are block names, ``"table"`` or
    another scene body's name.
    """

    body_a: str
    body_b: str
    position_m: tuple[float, float, float]
    normal: tuple[float, float, float]
    normal_force_N: float
    friction_N: tuple[float, float]
    friction_dirs: tuple[tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class WorldState:
    """A snapshot taken by hand (``p.saveState`` fails for maximal-coordinate bodies)."""

    time_s: float
    present: frozenset[str]
    bodies: dict[str, tuple[tuple, tuple, tuple, tuple]] = field(repr=False)


@dataclass(frozen=True)
class Verdict:
    """The outcome of watching the tower for a while."""

    collapsed: bool
    at_rest: bool
    max_drift_m: float
    max_tilt_deg: float
    watched_s: float
    worst_block: str | None


@dataclass(frozen=True)
class PullResult:
    """What happened while a block was pulled out along its long axis."""

    name: str
    outcome: str
    reason: str
    times_s: np.ndarray = field(repr=False)
    pull_force_N: np.ndarray = field(repr=False)
    travel_m: np.ndarray = field(repr=False)
    peak_force_N: float = 0.0
    others_max_displacement_m: float = 0.0
    collapsed: bool = False


class JengaWorld:
    """A table, a backdrop and a tower of blocks in a private pybullet client.

    Parameters
    ----------
    spec : TowerSpec
        The nominal tower.
    seed : int or numpy.random.Generator
        Draws the block dispersion: the same seed builds the same tower.
    dispersion : DispersionConfig or None
        Block-to-block variation; ``None`` for exact nominal blocks.
    occupancy : sequence of sequences of int, optional
        Blocks to build (``occupancy[level][slot]``); all when omitted.
    physics : PhysicsConfig
        Solver settings.
    visual : bool
        Give blocks a textured mesh for rendering (off for physics-only worlds).
    """

    def __init__(
        self,
        spec: TowerSpec = TowerSpec(),
        *,
        seed: int | np.random.Generator | None = 0,
        dispersion: DispersionConfig | None = DispersionConfig(),
        occupancy: Sequence[Sequence[int]] | None = None,
        physics: PhysicsConfig = PhysicsConfig(),
        visual: bool = True,
    ) -> None:
        self.spec = spec
        self.physics = physics
        if occupancy is not None:
            validate_occupancy(occupancy, levels=spec.levels)
        drawn = draw_block_dims(spec, seed=seed, dispersion=dispersion)
        self.placements: dict[str, BlockPlacement] = {
            p.name: p for p in stack_tower(spec, drawn, occupancy=occupancy)
        }
        self._tmp = tempfile.TemporaryDirectory(prefix="jenga-world-")
        self.asset_dir = Path(self._tmp.name)
        self.client = PhysicsClient()
        self.time_s = 0.0
        self._closed = False
        self._configure_engine()
        self.scene_ids: dict[str, int] = {}
        self.occluder_ids: dict[str, int] = {}
        # Bodies that level 0 stands on (a turntable adds itself); see load_under_level_N.
        self.ground_names: set[str] = {"table"}
        # Called before every physics step (an arm's sensor springs apply their forces there).
        self.step_hooks: list[Callable[[], None]] = []
        # The tower frame's yaw in the world (rad): a turntable under the tower sets this, so
        # that pulls and faces follow the tower as it turns.
        self.tower_yaw_rad: Callable[[], float] = lambda: 0.0
        self._build_scene()
        self.block_ids: dict[str, int] = {}
        self._mesh_path = write_block_mesh(self.asset_dir / "block.obj") if visual else None
        for placement in self.placements.values():
            self.block_ids[placement.name] = self._create_block(placement)
        self.present: set[str] = set(self.block_ids)
        self._name_of = {v: k for k, v in self.block_ids.items()}
        self._name_of.update({v: k for k, v in self.scene_ids.items()})
        self.reference: dict[str, tuple[np.ndarray, np.ndarray]] = self.block_poses()
        # The freeze of a tower at rest (left_alone): how deep the spans nest, the frozen
        # bodies' (mass, inertia), and the recent positions the rest test reads.
        self._alone_depth = 0
        self._frozen: dict[int, tuple[float, tuple]] = {}
        self._kept: set[int] = set()  # blocks on the turntable, left dynamic under a freeze
        self._links: dict[int, tuple[int, ...]] = {}
        self._rest_samples: collections.deque = collections.deque()
        self._rest_names: tuple[str, ...] = ()
        # Blocks held static for a span of a skill's work (pinned), with their (mass, inertia).
        self._pinned: dict[int, tuple[float, tuple]] = {}
        # (body, link, block) pairs whose collisions are off (set_pair_collision).
        self._ghost_pairs: set[tuple[int, int, int]] = set()
        self.frozen_s = 0.0
        self._alone_steps = 0
        self._steps = 0

    # ----------------------------------------------------------------- construction
    def _configure_engine(self) -> None:
        c, ph = self.client, self.physics
        c.setGravity(0, 0, -ph.gravity_mps2)
        c.setPhysicsEngineParameter(
            fixedTimeStep=ph.time_step_s,
            numSolverIterations=ph.solver_iterations,
            warmStartingFactor=ph.warm_starting_factor,
            contactERP=ph.contact_erp,
            deterministicOverlappingPairs=1,
            numSubSteps=0,
        )

    def _build_scene(self) -> None:
        c = self.client
        sqrt_mu = math.sqrt(max(self.physics.mu, 1e-9))
        table_half = (1.5, 1.5, 0.02)
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=table_half)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=table_half)
        table = c.createMultiBody(0, col, vis, [0, 0, -table_half[2]])
        c.changeDynamics(table, -1, lateralFriction=self.physics.mu_ground / sqrt_mu, restitution=0)
        c.setCollisionFilterGroupMask(table, -1, _COLLIDES_GROUP, _COLLIDES_MASK)
        self.scene_ids["table"] = table
        # A backdrop behind the tower so that the camera never sees the renderer's flat clear
        # colour; it does not take part in the physics.
        back_half = (3.0, 0.01, 1.5)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=back_half)
        backdrop = c.createMultiBody(0, -1, vis, [0, 0.6, back_half[2] - 0.04])
        self.scene_ids["backdrop"] = backdrop

    def _create_block(self, placement: BlockPlacement) -> int:
        c, d = self.client, placement.dims
        half = d.half_extents_m
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        if self._mesh_path is not None:
            vis = c.createVisualShape(
                pybullet.GEOM_MESH,
                fileName=str(self._mesh_path),
                meshScale=[d.length_m, d.width_m, d.height_m],
            )
        else:
            vis = -1
        orn = c.getQuaternionFromEuler(placement.euler_rad)
        # pybullet's box-box test reports no contact for boxes that exactly touch, so a tower
        # built touching free-falls until the boxes overlap and is then kicked apart. A few
        # micrometres of overlap per level give every contact from the first step on.
        x, y, z = placement.center_m
        z -= (placement.dims.level + 1) * self.physics.build_overlap_m
        body = c.createMultiBody(
            baseMass=d.mass_kg,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=(x, y, z),
            baseOrientation=orn,
            baseInertialFramePosition=[0, 0, 0],
            useMaximalCoordinates=True,
        )
        c.changeDynamics(
            body,
            -1,
            lateralFriction=math.sqrt(self.physics.mu),
            restitution=0.0,
            frictionAnchor=1,
            linearDamping=0.0,
            angularDamping=0.0,
            activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING,
        )
        c.setCollisionFilterGroupMask(body, -1, _COLLIDES_GROUP, _COLLIDES_MASK)
        return body

    def add_occluder(
        self,
        name: str,
        half_extents_m: Sequence[float],
        position_m: Sequence[float],
        *,
        rgba: Sequence[float] = (0.25, 0.25, 0.28, 1.0),
    ) -> int:
        """Add a visual-only box (a gripper, a hand) that hides blocks but touches nothing.

        It is labelled as an occluder in rendered frames; move it with
        :meth:`move_occluder`.
        """
        if name in self.occluder_ids:
            raise JengaError(f"occluder {name!r} already exists")
        c = self.client
        vis = c.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=list(half_extents_m), rgbaColor=list(rgba)
        )
        body = c.createMultiBody(0, -1, vis, list(position_m))
        self.occluder_ids[name] = body
        self._name_of[body] = name
        return body

    def add_body(self, name: str, body_id: int, *, occluder: bool = False) -> None:
        """Register a body made elsewhere in this client (an arm, a turntable) by name.

        Contacts then name it, and rendered frames label it as an occluder (``occluder=True``)
        or as scenery. The body must already exist in :attr:`client`.
        """
        if name in self.scene_ids or name in self.occluder_ids or name in self.block_ids:
            raise JengaError(f"a body named {name!r} already exists")
        (self.occluder_ids if occluder else self.scene_ids)[name] = body_id
        self._name_of[body_id] = name

    def move_occluder(self, name: str, position_m: Sequence[float]) -> None:
        """Put an occluder at ``position_m`` (its centre, world frame)."""
        if name not in self.occluder_ids:
            raise JengaError(f"no occluder named {name!r}")
        self.client.resetBasePositionAndOrientation(
            self.occluder_ids[name], list(position_m), [0, 0, 0, 1]
        )

    # ----------------------------------------------------------------- life cycle
    def close(self) -> None:
        """Disconnect the physics client and delete the world's temporary assets."""
        if not self._closed:
            self._closed = True
            try:
                self.client.disconnect()
            finally:
                self._tmp.cleanup()

    def __enter__(self) -> JengaWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # At interpreter shutdown pybullet may already be gone; nothing is left to free then.
        with contextlib.suppress(Exception):
            self.close()

    # ----------------------------------------------------------------- queries
    @property
    def dims(self) -> list[BlockDims]:
        """Every block's size and mass, named by the slot it stands in now."""
        return [p.dims for p in self.placements.values()]

    @property
    def levels(self) -> int:
        """How many levels the tower has now: the built ones plus any placed on top.

        ``spec.levels`` stays the height the tower was built with.
        """
        return max((parse_block_name(n)[0] for n in self.present), default=-1) + 1

    def rename_block(self, old: str, new: str) -> None:
        """Name a block after the slot it stands in now (a block placed on top).

        A block is known by its slot, ``L{level}S{slot}``: frames label it by that name,
        ground truth and the force model read its level and slot from it. When the robot
        puts an extracted block on top, the block takes the name of its new slot.

        A block that held the name before and is gone from the tower (it was taken out, or
        fell off and was removed) takes ``old`` in exchange, the name of the slot the renamed
        block left, which is empty too. (Refused, a kimura2010 game ended in an error: a block
        misplaced at L20S2, where one had fallen off before.)

        Raises
        ------
        JengaError
            If ``new`` names a block in the tower.
        """
        self.thaw()
        body = self._check_block(old)
        parse_block_name(new)
        if new in self.present:
            raise JengaError(f"cannot rename {old} to {new}: {new} is another block")
        gone = self.block_ids.get(new)
        gone_entry = None
        if gone is not None:
            gone_entry = (self.placements.pop(new), self.reference.pop(new, None))
            del self.block_ids[new]
        self._take_name(old, new, body, self.placements.pop(old))
        if gone is not None and gone_entry is not None:
            placement, ref = gone_entry
            self.block_ids[old] = gone
            self._name_of[gone] = old
            lv, sl = parse_block_name(old)
            dims = dataclasses.replace(placement.dims, name=old, level=lv, slot=sl)
            self.placements[old] = dataclasses.replace(placement, dims=dims)
            if ref is not None:
                self.reference[old] = ref

    def _take_name(self, old: str, new: str, body: int, placement: BlockPlacement) -> None:
        level, slot = parse_block_name(new)
        del self.block_ids[old]
        self.block_ids[new] = body
        self._name_of[body] = new
        dims = dataclasses.replace(placement.dims, name=new, level=level, slot=slot)
        # Where it stands now becomes its built pose (what restore_block puts it back to).
        pos, orn = self.client.getBasePositionAndOrientation(body)
        yaw = self.client.getEulerFromQuaternion(orn)[2]
        self.placements[new] = BlockPlacement(dims, tuple(map(float, pos)), float(yaw))
        if old in self.present:
            self.present.discard(old)
            self.present.add(new)
        if old in self.reference:
            self.reference[new] = self.reference.pop(old)

    def name_of(self, body_id: int) -> str | None:
        """The block or scene name of a pybullet body id."""
        return self._name_of.get(body_id)

    def _check_block(self, name: str) -> int:
        parse_block_name(name)
        if name not in self.block_ids:
            raise JengaError(f"block {name} is not in this tower")
        return self.block_ids[name]

    def block_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Position (m) and quaternion (x, y, z, w) of a block in the world frame."""
        pos, orn = self.client.getBasePositionAndOrientation(self._check_block(name))
        return np.array(pos), np.array(orn)

    def block_poses(
        self, names: Iterable[str] | None = None
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Poses of the present blocks (or of ``names``)."""
        names = sorted(self.present) if names is None else names
        return {n: self.block_pose(n) for n in names}

    def block_velocity(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m/s) and angular (rad/s) velocity of a block."""
        lin, ang = self.client.getBaseVelocity(self._check_block(name))
        return np.array(lin), np.array(ang)

    def contacts(self) -> list[Contact]:
        """Every contact point that involves a present block, after the last step.

        Each pair of bodies is reported once.
        """
        out: list[Contact] = []
        for name in sorted(self.present):
            body = self.block_ids[name]
            for cp in self.client.getContactPoints(bodyA=body):
                other = cp[2]
                if self._name_of.get(other) in self.present and other < body:
                    continue  # a block-block pair is reported from both sides; keep one
                out.append(
                    Contact(
                        body_a=name,
                        body_b=self._name_of.get(other, str(other)),
                        position_m=tuple(cp[6]),
                        normal=tuple(cp[7]),
                        normal_force_N=float(cp[9]),
                        friction_N=(float(cp[10]), float(cp[12])),
                        friction_dirs=(tuple(cp[11]), tuple(cp[13])),
                    )
                )
        return out

    def load_under_level_N(self) -> np.ndarray:
        """Vertical force through the contacts under each level, level 0 first.

        For a tower at rest, entry k equals the weight of levels k and above.
        """
        loads = np.zeros(self.spec.levels)
        for ct in self.contacts():
            la, lb = _level_of(ct.body_a), _level_of(ct.body_b)
            vertical = ct.normal_force_N * abs(ct.normal[2])
            if la is not None and (lb is None and ct.body_b in self.ground_names):
                loads[la] += vertical
            elif la is not None and lb is not None and la != lb:
                loads[max(la, lb)] += vertical
        return loads

    def block_loads_N(self) -> dict[str, float]:
        """Vertical force each present block receives from the level above it."""
        loads = dict.fromkeys(self.present, 0.0)
        for ct in self.contacts():
            la, lb = _level_of(ct.body_a), _level_of(ct.body_b)
            if la is None or lb is None or la == lb:
                continue
            lower = ct.body_a if la < lb else ct.body_b
            loads[lower] += ct.normal_force_N * abs(ct.normal[2])
        return loads

    def weight_above_N(self, level: int) -> float:
        """Weight of the present blocks on and above ``level``."""
        g = self.physics.gravity_mps2
        return g * sum(
            self.placements[n].dims.mass_kg for n in self.present if _level_of(n) >= level
        )

    def motion_from_reference(self) -> dict[str, tuple[float, float]]:
        """Each present block's drift (m) and rotation (deg) against the reference pose."""
        out = {}
        for name in self.present:
            pos, orn = self.block_pose(name)
            ref_pos, ref_orn = self.reference[name]
            out[name] = (float(np.linalg.norm(pos - ref_pos)), _angle_between_deg(orn, ref_orn))
        return out

    def set_reference(self) -> None:
        """Take the current poses as the reference that drift and collapse are measured from."""
        self.reference.update(self.block_poses())

    # ----------------------------------------------------------------- state
    def save_state(self) -> WorldState:
        """Snapshot every block's pose and velocity and which blocks are present."""
        bodies = {}
        for name, body in self.block_ids.items():
            pos, orn = self.client.getBasePositionAndOrientation(body)
            lin, ang = self.client.getBaseVelocity(body)
            bodies[name] = (pos, orn, lin, ang)
        return WorldState(self.time_s, frozenset(self.present), bodies)

    def restore_state(self, state: WorldState) -> None:
        """Return to a snapshot taken by :meth:`save_state` of this world."""
        self.thaw()
        self._unpin(list(self._pinned))
        if set(state.bodies) != set(self.block_ids):
            raise JengaError("that state was saved from a different tower")
        for name in set(self.block_ids) - state.present:
            if name in self.present:
                self._park(name)
        for name in state.present - self.present:
            self._unpark(name)
        for name, (pos, orn, lin, ang) in state.bodies.items():
            body = self.block_ids[name]
            self.client.resetBasePositionAndOrientation(body, pos, orn)
            self.client.resetBaseVelocity(body, lin, ang)
        self.time_s = state.time_s

    # ----------------------------------------------------------------- acting
    def step(self, seconds: float) -> None:
        """Advance the simulation by ``seconds`` (rounded to whole steps).

        Raises
        ------
        PhysicsDivergedError
            If a block's pose or velocity becomes NaN or faster than ``max_speed_mps``.
        """
        if not (math.isfinite(seconds) and seconds >= 0):
            raise JengaError(f"cannot step for {seconds!r} s")
        steps = round(seconds / self.physics.time_step_s)
        for _ in range(steps):
            for hook in self.step_hooks:
                hook()
            self.client.stepSimulation()
            self.time_s += self.physics.time_step_s
            if self._frozen:
                self.frozen_s += self.physics.time_step_s
                if self._frozen_touched():
                    self.thaw()
            elif self._alone_depth:
                self._alone_steps += 1
                if self._alone_steps % 8 == 0:
                    self._freeze_if_at_rest()
            # Every 0.1 s at 480 Hz: a diverging solver is caught long before it matters, and
            # checking every block more often cost a tenth of a game's wall time.
            self._steps += 1
            if self._steps % 48 == 0:
                self._check_divergence()

    # ----------------------------------------------------------------- a tower left alone
    @contextlib.contextmanager
    def left_alone(self) -> Iterator[None]:
        """A span in which nothing is meant to touch the tower (an arm's free moves).

        Inside it, once no block that is clear of other bodies (the arm, a held block) has
        crept more than ``PhysicsConfig.rest_drift_m`` over the last ``rest_window_s``, those
        blocks (but the ones on the turntable's plate) are frozen: made static, so the solver
        no longer spends 50 iterations a step on a tower that does not move (a game spent
        most of its wall time there; a frozen tower's step costs an eighth). A rigid tower at
        rest with nothing touching it stays at rest, so this changes nothing but the solver's
        jitter. Anything coming within 2 mm of a frozen block (the arm, a held block) thaws
        the tower at once, before the next step, and the span's end thaws it; so do the
        world's own changes (removing, restoring, renaming, pulling a block, restoring a
        state). Sleeping cannot do this: pybullet's sleeping tower does not wake when a block
        is taken out (physics-notes.md), and forcing it to sleep saved nothing here.

        Contact forces between frozen blocks are not computed: read them outside the span.
        """
        self._alone_depth += 1
        try:
            yield
        finally:
            self._alone_depth -= 1
            if not self._alone_depth:
                self.thaw()

    @property
    def frozen(self) -> bool:
        """Whether the tower is frozen at rest (see :meth:`left_alone`)."""
        return bool(self._frozen)

    def freeze_blocks(self, names: Iterable[str]) -> None:
        """Make present blocks static now, whatever they are doing, until :meth:`thaw`.

        For a caller that sets these blocks' poses itself every tick (a rigid turn of the
        turntable), so that the physics between its ticks is wasted on them. Anything
        within 2 mm of them thaws them, as in :meth:`left_alone`.
        """
        self._kept |= self._make_static(names, self._frozen)

    def _make_static(self, names: Iterable[str], store: dict[int, tuple[float, tuple]]) -> set[int]:
        """Make the present ``names`` static, their (mass, inertia) kept in ``store``.

        Blocks already static (frozen or pinned) are left as they are. Blocks on a body with
        moving links (the turntable's plate) stay dynamic: static blocks on the plate left the
        arm's servos 0.8 mm off their targets (pybullet solves the two multibodies together),
        as if held by a spring. Returns those blocks.
        """
        c = self.client
        moving = [b for b in self.scene_ids.values() if c.getNumJoints(b) > 0]
        on_moving = self.blocks_near(moving)
        for name in names:
            body = self.block_ids[name]
            if (
                name in self.present
                and body not in store
                and body not in self._frozen
                and body not in self._pinned
                and body not in on_moving
            ):
                info = c.getDynamicsInfo(body, -1)
                store[body] = (info[0], tuple(info[2]))
                c.changeDynamics(body, -1, mass=0.0)
        return on_moving

    def _restore_masses(self, entries: Iterable[tuple[int, tuple[float, tuple]]]) -> None:
        """Give static blocks their (mass, inertia) back, at rest."""
        c = self.client
        for body, (mass, inertia) in entries:
            c.changeDynamics(body, -1, mass=mass, localInertiaDiagonal=inertia)
            c.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    @contextlib.contextmanager
    def pinned(self, names: Iterable[str]) -> Iterator[None]:
        """Hold present blocks static for a span: the far field of a skill's work.

        A placement moves the blocks near it; the levels far below it carry the load and do
        not move, but each of their contacts costs the solver as much as one that matters
        (the step of an 18-level tower costs about linearly in its dynamic blocks: 2.69 ms
        whole, 1.55 ms with levels 1-8 static). Pinned blocks are static
        bodies the others rest on, as on the table; unlike :meth:`left_alone`'s freeze,
        nothing coming near them thaws them, and :meth:`thaw` leaves them. Blocks on the
        turntable's plate stay dynamic (see :meth:`freeze_blocks`). The span's end gives
        them their masses back at rest; a pinned block taken out of the tower, or a
        restored state, ends its pin.
        """
        self.thaw()
        added: dict[int, tuple[float, tuple]] = {}
        self._make_static(names, added)
        self._pinned.update(added)
        try:
            yield
        finally:
            self.thaw()
            self._unpin(added)

    @property
    def pinned_names(self) -> frozenset[str]:
        """The blocks :meth:`pinned` holds static now."""
        return frozenset(self._name_of[b] for b in self._pinned)

    def _unpin(self, bodies: Iterable[int]) -> None:
        # A pinned block taken out since (parked) is no longer in _pinned: it stays massless.
        self._restore_masses([(b, self._pinned.pop(b)) for b in list(bodies) if b in self._pinned])

    def thaw(self) -> None:
        """Give frozen blocks their masses back (see :meth:`left_alone`); idempotent."""
        self._restore_masses(self._frozen.items())
        self._frozen = {}
        self._kept = set()
        self._rest_samples.clear()

    def set_pair_collision(self, body: int, link: int, block: int, enabled: bool) -> None:
        """Let one link of a body collide with a block, or pass through it.

        A link that passes through a block cannot touch it, so it does not count as near it
        in :meth:`blocks_near` either (fingers thin enough for the gaps between blocks slide
        round a block's end without waking the tower).
        """
        self.client.setCollisionFilterPair(body, block, link, -1, 1 if enabled else 0)
        if enabled:
            self._ghost_pairs.discard((body, link, block))
        else:
            self._ghost_pairs.add((body, link, block))

    def blocks_near(self, bodies: Collection[int], margin_m: float = 0.002) -> set[int]:
        """Present blocks within ``margin_m`` of ``bodies``.

        Closest points, not contacts: pybullet reports a contact only once the shapes touch,
        and a frozen block must be thawed before anything does. The broadphase's (inflated)
        boxes pick the candidates. A link that passes through a block
        (:meth:`set_pair_collision`) is never near it.
        """
        c = self.client
        out = set()
        for body in bodies:
            if body not in self._links:
                self._links[body] = (-1, *range(c.getNumJoints(body)))
            for link in self._links[body]:
                lo, hi = c.getAABB(body, link)
                near = c.getOverlappingObjects(
                    [v - margin_m for v in lo], [v + margin_m for v in hi]
                )
                for other, _ in near or ():
                    if (
                        other != body
                        and other not in out
                        and self._name_of.get(other) in self.present
                        and (body, link, other) not in self._ghost_pairs
                        and c.getClosestPoints(body, other, margin_m, linkIndexA=link)
                    ):
                        out.add(other)
        return out

    def touched_from_outside(self, group: Collection[int], margin_m: float = 0.002) -> bool:
        """Whether something outside ``group`` comes within ``margin_m`` of its blocks.

        Something: an occluder (the arm) or a present block not in ``group`` (a held one);
        the distances are :meth:`blocks_near`'s.
        """
        movers = list(self.occluder_ids.values())
        # Pinned blocks are static: they cannot come near anything.
        movers += [
            b
            for n in self.present
            if (b := self.block_ids[n]) not in group and b not in self._pinned
        ]
        return bool(self.blocks_near(movers, margin_m) & set(group))

    def _frozen_touched(self) -> bool:
        return self.touched_from_outside(self._frozen.keys() | self._kept)

    def _freeze_if_at_rest(self) -> None:
        names = tuple(sorted(self.present))
        if names != self._rest_names:
            self._rest_names = names
            self._rest_samples.clear()
        c = self.client
        pos = np.array([c.getBasePositionAndOrientation(self.block_ids[n])[0] for n in names])
        samples = self._rest_samples
        samples.append((self.time_s, pos))
        window = self.physics.rest_window_s
        while len(samples) > 1 and self.time_s - samples[1][0] >= window - 1e-9:
            samples.popleft()
        if self.time_s - samples[0][0] < window - 1e-9:
            return
        # Blocks touching the arm (a held block) stay dynamic; one against the tower means
        # the tower is not alone.
        movers = self.blocks_near(self.occluder_ids.values())
        if self.blocks_near(movers) - movers:
            return
        # Creep, not jitter: the shift between the window's two halves' mean positions (a
        # standing tower's solver rocks its top blocks 50-120 um peak to peak at ~7 Hz).
        track = np.array([p for _, p in samples])
        half = len(track) // 2
        drift = np.linalg.norm(track[half:].mean(axis=0) - track[:half].mean(axis=0), axis=1)
        still = [
            (i, self.block_ids[n]) for i, n in enumerate(names) if self.block_ids[n] not in movers
        ]
        if not still or max(drift[i] for i, _ in still) >= self.physics.rest_drift_m:
            return
        self.freeze_blocks(self._name_of[body] for _, body in still)

    # ----------------------------------------------------------------- time
    def pass_time(self, seconds: float) -> None:
        """Advance the clock by ``seconds`` (whole steps) without stepping the physics.

        For spans in which the caller has set every moving body's pose itself (a rigid turn
        of the turntable with nothing touching the tower): neither the step hooks nor the
        solver run.
        """
        if not (math.isfinite(seconds) and seconds >= 0):
            raise JengaError(f"cannot pass {seconds!r} s")
        self.time_s += round(seconds / self.physics.time_step_s) * self.physics.time_step_s

    def _check_divergence(self) -> None:
        limit = self.physics.max_speed_mps
        for name in self.present:
            body = self.block_ids[name]
            lin, _ = self.client.getBaseVelocity(body)
            pos, _ = self.client.getBasePositionAndOrientation(body)
            speed = math.sqrt(lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2)
            if not (math.isfinite(speed) and all(math.isfinite(v) for v in pos)) or speed > limit:
                raise PhysicsDivergedError(
                    f"physics diverged at t={self.time_s:.3f} s: block {name} moves at "
                    f"{speed:.3g} m/s (limit {limit} m/s)"
                )

    def max_speeds(self) -> tuple[float, float]:
        """The largest linear (m/s) and angular (rad/s) speed of any present block."""
        lin_max = ang_max = 0.0
        for name in self.present:
            lin, ang = self.client.getBaseVelocity(self.block_ids[name])
            lin_max = max(lin_max, math.hypot(*lin))
            ang_max = max(ang_max, math.hypot(*ang))
        return lin_max, ang_max

    def watch(
        self,
        seconds: float,
        *,
        criteria: CollapseCriteria = CollapseCriteria(),
        stop_at_rest: bool = True,
        check_every_s: float = 1.0 / 60.0,
        exclude: Collection[str] = (),
    ) -> Verdict:
        """Simulate up to ``seconds`` and judge whether the tower fell.

        The watch ends at once when a block is beyond the fall limits (collapsed), or, with
        ``stop_at_rest``, once every block has stayed slower than the rest limits for
        ``criteria.rest_window_s``; the tower is then judged by how far its blocks rest from
        their reference poses. At the end of ``seconds`` the same judgment is made on the
        blocks as they are; a tower still moving then is reported not at rest. Blocks in
        ``exclude`` are not judged (the block a player is moving: Jenga's rules do not count
        it falling), though they still count for being at rest.
        """
        start = self.time_s
        rest_since: float | None = None
        max_drift = max_tilt = 0.0
        while True:
            displaced: tuple[float, str] | None = None
            for name, (drift, tilt) in self.motion_from_reference().items():
                if name in exclude:
                    continue
                max_drift = max(max_drift, drift)
                max_tilt = max(max_tilt, tilt)
                if drift > criteria.fall_drift_m or tilt > criteria.fall_tilt_deg:
                    return Verdict(True, False, max_drift, max_tilt, self.time_s - start, name)
                beyond = drift > criteria.drift_m or tilt > criteria.tilt_deg
                if beyond and (displaced is None or drift > displaced[0]):
                    displaced = (drift, name)
            lin, ang = self.max_speeds()
            if lin < criteria.rest_speed_mps and ang < criteria.rest_angular_radps:
                rest_since = self.time_s if rest_since is None else rest_since
            else:
                rest_since = None
            at_rest = rest_since is not None and self.time_s - rest_since >= criteria.rest_window_s
            elapsed = self.time_s - start
            if (at_rest and stop_at_rest) or elapsed >= seconds - 1e-9:
                worst = None if displaced is None else displaced[1]
                return Verdict(displaced is not None, at_rest, max_drift, max_tilt, elapsed, worst)
            self.step(min(check_every_s, seconds - elapsed))

    def settle(
        self, seconds: float = 1.0, *, criteria: CollapseCriteria = CollapseCriteria()
    ) -> Verdict:
        """Let the tower come to rest, then take its poses as the new reference.

        Raises
        ------
        ImpossibleTowerError
            If the tower falls while settling.
        """
        verdict = self.watch(seconds, criteria=criteria)
        if verdict.collapsed:
            raise ImpossibleTowerError(
                f"the tower fell while settling (block {verdict.worst_block} moved "
                f"{verdict.max_drift_m * 1000:.1f} mm, turned {verdict.max_tilt_deg:.1f} deg)"
            )
        self.set_reference()
        return verdict

    def _park(self, name: str) -> None:
        self.thaw()
        body = self.block_ids[name]
        self._pinned.pop(body, None)
        c = self.client
        # Collision off, mass zero (static, so gravity cannot accelerate it forever) and far
        # away: the removal is reversible, which feasibility checks need.
        c.setCollisionFilterGroupMask(body, -1, 0, 0)
        c.changeDynamics(body, -1, mass=0.0)
        index = sorted(self.block_ids).index(name)
        c.resetBasePositionAndOrientation(body, [5.0 + 0.1 * index, 5.0, _PARK_Z_M], [0, 0, 0, 1])
        c.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])
        self.present.discard(name)

    def _unpark(self, name: str) -> None:
        self.thaw()
        body = self.block_ids[name]
        d = self.placements[name].dims
        self.client.changeDynamics(
            body, -1, mass=d.mass_kg, localInertiaDiagonal=d.inertia_diag_kgm2
        )
        self.client.setCollisionFilterGroupMask(body, -1, _COLLIDES_GROUP, _COLLIDES_MASK)
        self.present.add(name)

    def remove_block(self, name: str) -> None:
        """Take a block out of the tower instantly (teleported away, reversibly)."""
        self._check_block(name)
        if name not in self.present:
            raise JengaError(f"block {name} was already removed")
        self._park(name)

    def restore_block(
        self, name: str, pose: tuple[Sequence[float], Sequence[float]] | None = None
    ) -> None:
        """Put a removed block back, at ``pose`` or at its built pose."""
        self._check_block(name)
        if name in self.present:
            raise JengaError(f"block {name} is already in the tower")
        self._unpark(name)
        if pose is None:
            p = self.placements[name]
            pose = (p.center_m, self.client.getQuaternionFromEuler(p.euler_rad))
        self.client.resetBasePositionAndOrientation(self.block_ids[name], pose[0], pose[1])
        self.client.resetBaseVelocity(self.block_ids[name], [0, 0, 0], [0, 0, 0])
        self.reference[name] = (np.asarray(pose[0], float), np.asarray(pose[1], float))

    def pull_block(
        self,
        name: str,
        *,
        speed_mps: float = 0.03,
        direction: int = -1,
        across: bool = False,
        distance_m: float | None = None,
        hold_s: float = 0.5,
        max_force_N: float = math.inf,
        kp_N_per_m: float = 300.0,
        kd_Ns_per_m: float = 3.0,
        should_abort: Callable[[float, float, JengaWorld], bool] | None = None,
        criteria: CollapseCriteria = CollapseCriteria(),
        solver_iterations: int | None = 100,
    ) -> PullResult:
        """Pull a block out along its long axis at a constant speed, as fingers would.

        A PD force along the axis tracks a target moving at ``speed_mps`` and a weak lateral PD
        holds the block's line (physics-notes.md: velocity resets do nothing under friction,
        and constraints carry tower load); the orientation is held rigidly, as gripping
        fingers would. The applied
        axial force is the measured pull force. Once the block has travelled ``distance_m``
        (default: its length plus 5 mm, fully out) it is taken away and the tower is watched
        for ``hold_s``.

        Parameters
        ----------
        name : str
            The block to pull.
        speed_mps : float
            Pull speed.
        direction : {-1, 1}
            Along -axis or +axis: -1 pulls even-level blocks out of the front face and
            odd-level blocks to the left (in the tower frame: on a turned turntable the
            pull turns with the tower).
        across : bool
            Slide a side block out sideways, across its long axis and away from the centre
            (Kimura et al.'s direction B, which puts no turning moment on the blocks above);
            ``direction`` is then ignored. Centre blocks cannot go that way.
        distance_m : float, optional
            Travel before the block counts as out (default: its length, or its width when
            ``across``, plus 5 mm).
        hold_s : float
            Time the tower is watched after the block is out.
        max_force_N : float
            Abort when the PD force exceeds this (a force-threshold judgment).
        kp_N_per_m, kd_Ns_per_m : float
            Axial PD gains.
        should_abort : callable, optional
            ``should_abort(t_s, force_N, world)``, checked every step; True aborts.
        criteria : CollapseCriteria
            What counts as the tower falling, for others and for the verdict.
        solver_iterations : int or None
            Solver iterations while the block slides (the world's own setting is restored
            after). 50 iterations, enough for a standing tower, let a sliding block drag its
            neighbours several millimetres along (physics-notes.md: 6.7 mm at 50, 2.1 mm at
            100 for a side block of level 7 of 18); ``None`` keeps the world's setting.

        Returns
        -------
        PullResult
            Outcome ``"extracted"``, ``"aborted"`` or ``"failed"`` (the tower fell), the force
            profile, the peak force and the other blocks' largest displacement.
        """
        self.thaw()
        self._check_block(name)
        if name not in self.present:
            raise JengaError(f"block {name} was already removed")
        if direction not in (-1, 1):
            raise JengaError("direction must be -1 or 1")
        if not (math.isfinite(speed_mps) and speed_mps > 0):
            raise JengaError(f"speed_mps must be positive, got {speed_mps!r}")
        level, slot = parse_block_name(name)
        placement = self.placements[name]
        along = np.array([0.0, 1.0, 0.0]) if level % 2 == 0 else np.array([1.0, 0.0, 0.0])
        if across:
            if slot == 1:
                raise JengaError(f"{name} is a centre block: it can only leave along its length")
            axis = np.array([along[1], along[0], 0.0]) * (slot - 1)
            travel = placement.dims.width_m
        else:
            axis = along * direction
            travel = placement.dims.length_m
        yaw = self.tower_yaw_rad()
        if yaw:
            c, s_ = math.cos(yaw), math.sin(yaw)
            axis = np.array([c * axis[0] - s_ * axis[1], s_ * axis[0] + c * axis[1], 0.0])
        if distance_m is None:
            distance_m = travel + 0.005
        with self._solver_iterations(solver_iterations):
            return self._pull_loop(
                name,
                axis=axis,
                speed_mps=speed_mps,
                distance_m=distance_m,
                hold_s=hold_s,
                max_force_N=max_force_N,
                kp_N_per_m=kp_N_per_m,
                kd_Ns_per_m=kd_Ns_per_m,
                should_abort=should_abort,
                criteria=criteria,
            )

    @contextlib.contextmanager
    def _solver_iterations(self, iterations: int | None):
        if iterations is None:
            yield
            return
        self.client.setPhysicsEngineParameter(numSolverIterations=iterations)
        try:
            yield
        finally:
            self.client.setPhysicsEngineParameter(
                numSolverIterations=self.physics.solver_iterations
            )

    def _pull_loop(
        self,
        name: str,
        *,
        axis: np.ndarray,
        speed_mps: float,
        distance_m: float,
        hold_s: float,
        max_force_N: float,
        kp_N_per_m: float,
        kd_Ns_per_m: float,
        should_abort: Callable[[float, float, JengaWorld], bool] | None,
        criteria: CollapseCriteria,
    ) -> PullResult:
        body = self.block_ids[name]
        start_pos, start_orn = self.block_pose(name)
        c, dt = self.client, self.physics.time_step_s
        others = {n: self.block_pose(n)[0] for n in self.present if n != name}
        kp_lat, kd_lat = 60.0, 0.6
        times, forces, travels = [], [], []
        others_max = 0.0
        outcome, reason = "extracted", f"pulled {distance_m * 1000:.0f} mm"
        t = 0.0
        n_steps = math.ceil(distance_m / speed_mps / dt) + round(0.3 / dt)
        for i in range(n_steps):
            pos = np.array(c.getBasePositionAndOrientation(body)[0])
            lin = np.array(c.getBaseVelocity(body)[0])
            offset = pos - start_pos
            s = float(offset @ axis)
            # The target speeds up over _RAMP_S, as fingers would, and does not stop until the
            # block is out: a step in speed at either end would add a damping spike (kd * v =
            # 0.09 N at 3 cm/s) to the measured pull force.
            if t < _RAMP_S:
                target, v_target = speed_mps * t * t / (2 * _RAMP_S), speed_mps * t / _RAMP_S
            else:
                target, v_target = speed_mps * (t - _RAMP_S / 2), speed_mps
            f_axis = kp_N_per_m * (target - s) + kd_Ns_per_m * (v_target - float(lin @ axis))
            lateral = offset - s * axis
            v_lat = lin - float(lin @ axis) * axis
            # The grip also holds the block's height, so once it is out it does not drop
            # onto the table (that impact read as a 0.1 N spike in the pull force). Inside
            # the tower the contacts fix the height and this term stays near zero.
            gains = np.array([kp_lat, kp_lat, kp_N_per_m]), np.array([kd_lat, kd_lat, kd_Ns_per_m])
            force = f_axis * axis - gains[0] * lateral - gains[1] * v_lat
            # Fingers grip the block: its orientation is held rigidly (reset every step, spin
            # zeroed) while its translation stays dynamic under the PD force and friction. A
            # PD torque cannot hold it: the roll inertia (9e-7 kg m^2) caps stable explicit
            # gains far below what stops the block tipping ~55 mm out and levering the level
            # above off (measured: 9 of 12 side pulls of 8-level towers failed that way).
            c.resetBasePositionAndOrientation(body, pos.tolist(), start_orn.tolist())
            c.resetBaseVelocity(body, lin.tolist(), [0.0, 0.0, 0.0])
            c.applyExternalForce(body, -1, force.tolist(), pos.tolist(), pybullet.WORLD_FRAME)
            for hook in self.step_hooks:
                hook()
            c.stepSimulation()
            self.time_s += dt
            t += dt
            times.append(t)
            forces.append(f_axis)
            travels.append(s)
            if i % 8 == 0:
                self._check_divergence()
                for other, p0 in others.items():
                    d = float(
                        np.linalg.norm(
                            np.array(c.getBasePositionAndOrientation(self.block_ids[other])[0]) - p0
                        )
                    )
                    others_max = max(others_max, d)
                if others_max > criteria.drift_m:
                    outcome, reason = (
                        "failed",
                        f"other blocks moved more than {criteria.drift_m * 1000:.0f} mm",
                    )
                    break
            if abs(f_axis) > max_force_N:
                outcome, reason = (
                    "aborted",
                    f"pull force {abs(f_axis):.2f} N above {max_force_N:.2f} N",
                )
                break
            if should_abort is not None and should_abort(t, f_axis, self):
                outcome, reason = "aborted", "stopped on command"
                break
            if s >= distance_m - 5e-4:
                break
        else:
            if outcome == "extracted":
                outcome, reason = "failed", f"the block moved only {travels[-1] * 1000:.1f} mm"
        self._check_divergence()
        if outcome == "extracted":
            self._park(name)
        collapsed = outcome == "failed"
        if outcome != "failed":
            verdict = self.watch(hold_s, criteria=criteria, stop_at_rest=False)
            collapsed = verdict.collapsed
            for other, p0 in others.items():
                if other in self.present:
                    d = float(np.linalg.norm(self.block_pose(other)[0] - p0))
                    others_max = max(others_max, d)
            if collapsed:
                outcome, reason = "failed", f"the tower fell ({verdict.worst_block} moved)"
        forces_arr = np.asarray(forces)
        return PullResult(
            name=name,
            outcome=outcome,
            reason=reason,
            times_s=np.asarray(times),
            pull_force_N=forces_arr,
            travel_m=np.asarray(travels),
            peak_force_N=float(np.max(np.abs(forces_arr))) if forces_arr.size else 0.0,
            others_max_displacement_m=others_max,
            collapsed=collapsed,
        )


def _level_of(name: str) -> int | None:
    if name.startswith("L") and "S" in name:
        try:
            return parse_block_name(name)[0]
        except JengaError:
            return None
    return None


def _angle_between_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    dot = abs(float(np.dot(q1, q2)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))
