"""Perceive: the tower's occupancy from the front camera's pixels (the game loop's first step).

The robot reads the tower the way Wang et al. (2009) did, with the block pipeline
(:class:`jenga_vision.pipeline.BlockPipeline`) on camera frames, and turns the turntable
(Kimura et al., 2010) to bring other faces in front of the camera where one face cannot show
every slot. Nothing here reads the simulator's truth except the fields that score the result
(:attr:`Perception.truth_occupancy`, :attr:`Perception.cell_errors` and the per-view errors).

What one face shows
-------------------
The front face shows every slot of the levels whose blocks run toward the camera (three block
ends), but only the front block's long side on the levels that run across it: the slots behind
are hidden (the pipeline reports ``None`` there, or infers the centre where the front block is
gone). A quarter turn swaps the two: the levels that ran across now show their ends. So the
default looks from 0 and 90 degrees see every slot of every level end-on once; the other
faces (180, 270 degrees) add a second look at the same cells, not new ones.

Geometry of a turned view
-------------------------
At a table angle of ``k`` quarter turns the tower stands in a *view frame* that is the tower
frame turned by ``k * 90`` degrees, and the camera sees that frame's front face exactly as it
sees an unturned tower's. For odd ``k`` the tower's level 0 shows its long side, while the
pipeline's level parity is fixed (its level 0 shows block ends), so the face handed to it
starts one nominal level *below* the table: view level ``j`` is tower level ``j - 1`` and view
level 0, the turntable's rim, is ignored. Starting one level up instead (view level ``j`` is
tower level ``j + 1``, ``PerceptionConfig.odd_face="above"``) puts a block level under the
face's bottom row where the pipeline's hole model expects the table: a hole there shows the
top of a block, and holes in tower level 1 read as blocks (measured: 3 of 30 such cells
wrong on ten 9-level towers; none starting below). A view cell's tower slot is found by
geometry, not by a table: the nominal centre of the view cell, turned back into the tower
frame, lies on one tower slot (:func:`view_to_tower_cell`). At 90 degrees that mirrors the
odd levels (view slot 0 on the left is tower slot 2, the back of the tower) and puts the even
levels' tower slot 0 (smallest x) in front.

Face corners come from what the robot knows without looking: its calibrated camera, the
turntable's encoder and the nominal tower (levels times the block height), not from the
simulated blocks' poses. The dispersed tower's real top differs from the nominal by about a
millimetre (measured 0.5-1.4 mm low on 9-30 levels), a tenth of a level.
The tower does not stay where it was built, though: in play it slides a little on its bottom
level with every attempt (about 0.1 mm, so 6 mm after 60 attempts of an 18-level game), and
at 4-6 mm off the nominal corners the camera read side blocks of the bottom levels as holes (5
to 10 such cells by the end of every ``combined`` game of seeds 0-3, which the game then
believed for good). So the pipeline registers each view's face sideways from the image
(:mod:`jenga_vision.registration`, up to 12 mm, the bottom levels at a shift of their own
where they slid apart) before it reads the cells. It looks for no lean: a lean line took up
part of a 2 mm slide on level 0 in a side view, and then the split was not found.

Merging views
-------------
Each cell takes its value from the views that see it end-on (a block end, or the hole where
it was); the views that see it from the side (the front block's long side, the centre
inferred behind a missing front block) decide only cells that no end-on view saw. Two end-on
views that disagree (with four view angles) are settled by the sum of their hole log-odds.
The top level is the exception. With no block above it, a gap there shows no hole: it shows
the side face of the block next to it, which the camera sees where the gap is on the camera's
side, and the pipeline reads that side face as the missing block's end (measured: a 19-level
tower whose new top held its centre and slot 0 read as full from 0 degrees, in both looks of
a turn; the robot then started level 19 on two blocks and the next placement knocked it off).
From the opposite face the same gap is on the camera's far side and shows the backdrop. So
the robot also looks at the top level's other end-on face
(:attr:`PerceptionConfig.read_top_from_both_sides`), and a top-level side cell goes by the
views where it lies on the camera's far side (:attr:`PerceivedView.near_slot`).
Cells that no view decided are ``unknown`` and take :attr:`PerceptionConfig.unknown_prior`
(present: holes are the minority, the pipeline's own prior). Cells whose views disagree are
listed in :attr:`Perception.conflicts`.

The arm
-------
The arm's home pose is clear of the camera's view up to about 20 levels; above that its
height is capped in front of the face. :func:`arm_hides_tower` tells from the arm's own model
(link boxes and joint state) whether it hides the tower, and then the arm is moved aside
(``PerceptionConfig.aside_offset_m``) first. It is left there: the next skill starts with a
free move from wherever the arm is.
"""

from __future__ import annotations

import dataclasses
import math
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from jenga_play.skills import Robot
from jenga_vision.errors import JengaError
from jenga_vision.pipeline import BlockPipeline, FrameResult, PipelineConfig
from jenga_vision.registration import RegisterConfig
from jenga_vision.tower import SLOTS, TowerSpec, block_name
from render.appearance import AppearanceConfig, SceneLook, draw_look
from render.camera import Camera, CameraConfig, front_camera_config, make_camera
from render.frames import Frame, apply_look, occupancy_of, quarter_turn_residual, render_frame
from render.turntable import rotate_z
from render.world import JengaWorld

__all__ = [
    "PerceivedView",
    "Perception",
    "PerceptionConfig",
    "PerceptionError",
    "arm_hides_tower",
    "merge_views",
    "perceive",
    "view_manifest",
    "view_to_tower_cell",
]

_QUARTER = math.pi / 2.0


class PerceptionError(JengaError):
    """The tower cannot be perceived as asked (a world without visuals, no tower, bad angles)."""


@dataclass(frozen=True)
class PerceptionConfig:
    """How the robot looks at its tower.

    Parameters
    ----------
    width_px, height_px : int
        Image size of the front camera.
    view_angles_deg : tuple of float
        Table angles (tower frame against the world, degrees) to look from, each a multiple
        of 90. The default 0 and 90 see every slot end-on once (see the module notes).
    return_to_start : bool
        Turn the table back to the angle it had before perceiving.
    look_seed : int
        Seeds the scene's look (block textures, table, backdrop, light, sensor), drawn once
        per world from ``appearance``: one tower keeps its textures through a game.
    appearance : AppearanceConfig
        The ranges the look is drawn from.
    camera : CameraConfig, optional
        A fixed front camera; by default :func:`render.camera.front_camera_config` for the
        tower's current height, so that a tower grown by placements stays in the frame.
    clear_arm : bool
        Move the arm aside first when it would hide the tower from the camera
        (:func:`arm_hides_tower`). The home pose is clear up to about 20 levels; above that
        it is capped in front of the face.
    aside_offset_m : tuple of float
        Where the arm's TCP goes to clear the view: ``(dx, dy)`` from its base and the height
        ``z``. The default points the arm to the left of the tower (the camera stands to its
        right) and clears the view of 9- to 30-level towers.
    unknown_prior : int
        The value a cell that no view decided takes (1: a block).
    frame_truth : bool
        Compute each frame's per-block truth (image corners, visible fraction) for a
        recording; it costs a second render of each view. The scoring does not need it.
    debug : bool
        Keep the pipeline's intermediate images in each :class:`FrameResult`.
    odd_face : {"below", "above"}
        Where the face of a view turned by an odd number of quarter turns starts: one level
        below the table (the default) or on top of level 0 (see the module notes).
    read_top_from_both_sides : bool
        Also look from the angles that show the top level's block ends from both sides (one
        more view with the default angles), and read a top-level side cell from the view
        where it lies on the camera's far side (see the module notes).
    pipeline : PipelineConfig
        The block pipeline's settings (its tower becomes the world's). By default it registers
        the face sideways within 12 mm and looks for a slide (see the module notes).
    """

    width_px: int = 640
    height_px: int = 480
    view_angles_deg: tuple[float, ...] = (0.0, 90.0)
    return_to_start: bool = True
    look_seed: int = 0
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    camera: CameraConfig | None = None
    clear_arm: bool = True
    aside_offset_m: tuple[float, float, float] = (-0.26, 0.15, 0.15)
    unknown_prior: int = 1
    frame_truth: bool = False
    debug: bool = False
    odd_face: str = "below"
    read_top_from_both_sides: bool = True
    pipeline: PipelineConfig = field(
        default_factory=lambda: PipelineConfig(
            register=RegisterConfig(search_mm=12.0, max_lean_mm=0.0, split=True)
        )
    )

    def __post_init__(self) -> None:
        if not self.view_angles_deg:
            raise PerceptionError("PerceptionConfig.view_angles_deg needs at least one angle")
        for a in self.view_angles_deg:
            if not (isinstance(a, int | float) and math.isfinite(a)):
                raise PerceptionError(f"view angle must be a finite number, got {a!r}")
            if abs(a / 90.0 - round(a / 90.0)) > 1e-6:
                raise PerceptionError(
                    f"view angle {a} deg is not a multiple of 90: the pipeline reads a face "
                    "square to the camera"
                )
        if self.odd_face not in ("below", "above"):
            raise PerceptionError(f"odd_face must be 'below' or 'above', got {self.odd_face!r}")
        if self.unknown_prior not in (0, 1):
            raise PerceptionError(f"unknown_prior must be 0 or 1, got {self.unknown_prior!r}")
        # The camera config checks the image size; fail here, where it was given.
        CameraConfig(width_px=self.width_px, height_px=self.height_px)


@dataclass
class PerceivedView:
    """One look at the tower: the frame, what the pipeline read, and where that lies.

    Attributes
    ----------
    angle_rad : float
        The turntable's angle when the frame was taken (its encoder).
    quarter_turns : int
        The view: ``k`` in 0-3, the table's nearest quarter turn.
    bottom_level : int
        The tower level the face's level 0 stands for: 0, or for odd ``k`` -1 (below the
        table, the default) or 1 (see the module notes).
    image : numpy.ndarray
        The camera frame, BGR uint8.
    manifest_entry : dict
        What the pipeline read with it (``jenga-imageset/1`` frame, without truth): the
        nominal face corners, ``face_levels``, ``face_size_mm``, ``camera_model``.
    result : FrameResult
        The pipeline's answer, in the view's own levels and slots.
    frame : Frame
        The rendered frame (labels, depth, truth for the recording; not read by perception).
    cell_map : list of list
        ``cell_map[view_level][view_slot]``: the tower ``(level, slot)`` of that view cell,
        None for a face level below the table.
    occupancy_tower : list of list
        This view's reading in the tower frame: 1, 0 or None where it saw nothing.
    hole_log_odds : list of list
        ``[view_level][view_slot]``: the pipeline's log-odds that the cell is a hole (None
        where the view has no such cell or no evidence).
    errors : int
        Decided cells of this view that disagree with the truth (scoring only).
    near_slot : int or None
        The view slot (0 left, 2 right) on the camera's side of the face, where a top-level
        gap shows its neighbour's side face; None for a camera square to the face.
    """

    angle_rad: float
    quarter_turns: int
    bottom_level: int
    image: np.ndarray
    manifest_entry: dict
    result: FrameResult
    frame: Frame
    cell_map: list
    occupancy_tower: list
    hole_log_odds: list
    errors: int = 0
    near_slot: int | None = None

    def tower_blocks(self) -> list[dict]:
        """The pipeline's blocks under their tower names, with the view's own name beside."""
        out = []
        for b in self.result.blocks:
            if self.cell_map[b.level][b.slot] is None:
                continue  # a level of the face below the table (see PerceptionConfig.odd_face)
            level, slot = self.cell_map[b.level][b.slot]
            out.append(
                {
                    **b.to_dict(),
                    "name": block_name(level, slot),
                    "view_name": b.name,
                    "recessed": b.recessed,
                }
            )
        return out

    def to_dict(self) -> dict:
        """A JSON summary (no images)."""
        return {
            "angle_deg": round(math.degrees(self.angle_rad), 6),
            "quarter_turns": self.quarter_turns,
            "bottom_level": self.bottom_level,
            "face_levels": self.manifest_entry["face_levels"],
            "occupancy": self.result.occupancy,
            "occupancy_tower": self.occupancy_tower,
            "blocks": len(self.result.blocks),
            "timing_ms": {k: round(v, 3) for k, v in self.result.timing_ms.items()},
            "errors": self.errors,
            "face_shift_mm": round(self.result.face_shift_mm, 3),
        }


@dataclass
class Perception:
    """The tower as the robot saw it, and how right that was.

    Attributes
    ----------
    occupancy : list of list of int
        ``occupancy[level][slot]`` in the tower frame, 1 = block; unknown cells hold the prior.
    unknown : list of tuple
        ``(level, slot)`` cells no view decided.
    conflicts : list of tuple
        Cells whose views disagreed (see the module notes for who wins).
    frames : list of PerceivedView
        The views, in the order they were taken.
    levels : int
        How many levels were read.
    truth_occupancy : list of list of int
        The simulator's occupancy, for scoring only.
    cell_errors : int
        Cells of :attr:`occupancy` that differ from the truth.
    wrong_cells : list of tuple
        Which.
    wall_s : float
        Wall time of the whole perception (turns, renders, pipeline).
    start_angle_rad, end_angle_rad : float
        The table's angle before and after.
    arm_moved : bool
        Whether the arm was moved aside to clear the view.
    """

    occupancy: list
    unknown: list
    conflicts: list
    frames: list
    levels: int
    truth_occupancy: list
    cell_errors: int
    wrong_cells: list
    wall_s: float
    start_angle_rad: float
    end_angle_rad: float
    arm_moved: bool

    @property
    def accuracy(self) -> float:
        """Share of cells right."""
        return 1.0 - self.cell_errors / max(1, self.levels * SLOTS)

    def to_dict(self) -> dict:
        """A JSON summary for the game's logs (no images)."""
        return {
            "levels": self.levels,
            "occupancy": self.occupancy,
            "unknown": [list(c) for c in self.unknown],
            "conflicts": [list(c) for c in self.conflicts],
            "views": [v.to_dict() for v in self.frames],
            "truth_occupancy": self.truth_occupancy,
            "cell_errors": self.cell_errors,
            "wrong_cells": [list(c) for c in self.wrong_cells],
            "accuracy": round(self.accuracy, 6),
            "wall_s": round(self.wall_s, 4),
            "start_angle_deg": round(math.degrees(self.start_angle_rad), 6),
            "end_angle_deg": round(math.degrees(self.end_angle_rad), 6),
            "arm_moved": self.arm_moved,
        }


# ----------------------------------------------------------------------------- geometry
def _bottom_level(quarter_turns: int, odd_face: str) -> int:
    if quarter_turns % 2 == 0:
        return 0
    return -1 if odd_face == "below" else 1


def view_to_tower_cell(
    view_level: int, view_slot: int, quarter_turns: int, spec: TowerSpec, odd_face: str = "below"
) -> tuple[int, int]:
    """The tower ``(level, slot)`` of a view cell, for a view ``quarter_turns`` turned.

    The view cell's nominal centre in the view frame (the tower frame turned by
    ``quarter_turns * 90`` degrees) is turned back into the tower frame and matched to the
    nearest slot centre of its tower level. The level is offset by the view's bottom level
    (``odd_face``); a view level below the table gives a negative tower level.
    """
    k = quarter_turns % 4
    level = view_level + _bottom_level(k, odd_face)
    x, y = spec.slot_center_xy_m(view_level, view_slot)
    p = rotate_z(-k * _QUARTER) @ np.array([x, y, 0.0])
    centres = [np.array(spec.slot_center_xy_m(level, s)) for s in range(SLOTS)]
    slot = int(np.argmin([np.hypot(*(p[:2] - c)) for c in centres]))
    return level, slot


def view_manifest(
    camera: Camera,
    spec: TowerSpec,
    levels: int,
    angle_rad: float,
    *,
    image: str = "front.png",
    odd_face: str = "below",
) -> dict:
    """The manifest entry the pipeline reads for a view of a ``levels``-level tower.

    The face corners are the nominal ones (block height times levels) projected through the
    calibrated camera, turned by the table's residual from its nearest quarter turn.
    """
    k, residual = quarter_turn_residual(angle_rad)
    bottom = _bottom_level(k, odd_face)
    if levels - bottom < 1:
        raise PerceptionError(f"a {levels}-level tower shows no face at {k} quarter turns")
    half, y, h = spec.face_width_m / 2.0, spec.front_face_y_m, spec.block_height_m
    z0, z1 = bottom * h, levels * h
    corners = np.array([[-half, y, z0], [half, y, z0], [half, y, z1], [-half, y, z1]])
    corners = corners @ rotate_z(residual).T
    return {
        "image": image,
        "camera": "front",
        "camera_model": camera.to_dict(),
        "face_corners_px": np.round(camera.project(corners), 3).tolist(),
        "face_levels": levels - bottom,
        "face_size_mm": [round(spec.face_width_m * 1000, 4), round((z1 - z0) * 1000, 4)],
        "turntable_deg": round(math.degrees(angle_rad), 6),
        "quarter_turns": k,
        "bottom_level": bottom,
    }


def _tower_box(spec: TowerSpec, levels: int) -> np.ndarray:
    """The eight corners of the nominal tower's bounding box (tower axis at the origin)."""
    half, top = spec.face_width_m / 2.0, levels * spec.block_height_m
    return np.array(
        [[sx * half, sy * half, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, top)]
    )


def arm_hides_tower(
    robot: Robot, camera: Camera, levels: int, *, margin_px: float = 3.0, samples: int = 5
) -> bool:
    """Whether any link of the arm stands between the camera and the (nominal) tower.

    From the robot's own model only: each link's box (its pose from the joint state, its size
    from the URDF) is sampled on a ``samples``-cubed grid, and a point that projects into the
    nominal tower's silhouette (grown by ``margin_px``) nearer the camera than the tower's far
    side hides part of it. Links are boxes centred on their inertial frames (render.arm).
    """
    c = robot.world.client
    body = robot.arm.body
    box = _tower_box(robot.world.spec, levels)
    hull = cv2.convexHull(camera.project(box).astype(np.float32))
    far = float(camera.depth_of(box).max())
    grid = np.linspace(-0.5, 0.5, samples)
    unit = np.array([[a, b, d] for a in grid for b in grid for d in grid])
    shapes = {s[1]: s for s in c.getVisualShapeData(body)}
    for link in range(-1, c.getNumJoints(body)):
        shape = shapes.get(link)
        if shape is None or shape[2] != 3:  # 3: GEOM_BOX; the arm has no other shapes
            continue
        if link == -1:
            pos, orn = c.getBasePositionAndOrientation(body)
        else:
            pos, orn = c.getLinkState(body, link, computeForwardKinematics=True)[:2]
        rot = np.asarray(c.getMatrixFromQuaternion(orn)).reshape(3, 3)
        pts = (unit * np.asarray(shape[3])) @ rot.T + np.asarray(pos)
        depth = camera.depth_of(pts)
        near = (depth > camera.config.near_m) & (depth < far)
        if not near.any():
            continue
        px = camera.project(pts[near])
        for x, y in px:
            if cv2.pointPolygonTest(hull, (float(x), float(y)), True) > -margin_px:
                return True
    return False


def merge_views(
    views: Sequence[PerceivedView], levels: int, *, unknown_prior: int = 1
) -> tuple[list[list[int]], list[tuple[int, int]], list[tuple[int, int]]]:
    """Merge views into one tower-frame occupancy: end-on views first, then side views.

    A cell takes the decision of the views that see it end-on; where two of them disagree
    (four views), the sum of their hole log-odds decides (positive: a hole). Side views
    (the long side, an inferred centre) decide only cells no end-on view saw. A side cell of
    the top level goes by the end-on views where it lies on the camera's far side, if any
    (see the module notes). Returns the occupancy, the unknown cells and the cells whose
    views disagreed.
    """
    # Per cell: (decision, hole log-odds or None) of each view that decided it.
    direct: dict[tuple[int, int], list[tuple[int, float | None]]] = {}
    side: dict[tuple[int, int], list[tuple[int, float | None]]] = {}
    near: dict[tuple[int, int], list[tuple[int, float | None]]] = {}
    for view in views:
        for j, row in enumerate(view.result.occupancy):
            for s, value in enumerate(row):
                cell = view.cell_map[j][s]
                if value is None or cell is None:
                    continue
                # The pipeline's even face levels show block ends: that slot itself is seen.
                votes = direct if j % 2 == 0 else side
                if votes is direct and cell[0] == levels - 1 and s == view.near_slot:
                    votes = near
                votes.setdefault(cell, []).append((int(value), view.hole_log_odds[j][s]))
    for cell, votes in near.items():
        if cell not in direct:
            direct[cell] = votes
    occupancy = [[unknown_prior] * SLOTS for _ in range(levels)]
    unknown, conflicts = [], []
    for level in range(levels):
        for slot in range(SLOTS):
            cell = (level, slot)
            votes = direct.get(cell) or side.get(cell)
            if not votes:
                unknown.append(cell)
                continue
            values = {v for v, _ in votes}
            if len(values) == 1:
                occupancy[level][slot] = votes[0][0]
            else:
                evidence = sum(h for _, h in votes if h is not None)
                occupancy[level][slot] = 0 if evidence > 0 else 1
            seen = {v for v, _ in direct.get(cell, []) + side.get(cell, []) + near.get(cell, [])}
            if len(seen) > 1:
                conflicts.append(cell)
    return occupancy, unknown, conflicts


# ----------------------------------------------------------------------------- the look
# One look per world, drawn on first use: textures stay on their bodies, so a block keeps its
# grain when it is moved or renamed, as a real block would.
_LOOKS: weakref.WeakKeyDictionary[JengaWorld, tuple[int, AppearanceConfig, SceneLook]] = (
    weakref.WeakKeyDictionary()
)


def _look_for(world: JengaWorld, config: PerceptionConfig) -> SceneLook:
    cached = _LOOKS.get(world)
    if cached is not None and cached[:2] == (config.look_seed, config.appearance):
        return cached[2]
    look = draw_look(
        np.random.default_rng(config.look_seed), len(world.block_ids), config.appearance
    )
    apply_look(world, look)
    _LOOKS[world] = (config.look_seed, config.appearance, look)
    return look


def _check_world(world: JengaWorld) -> None:
    if getattr(world, "_closed", False):
        raise PerceptionError("the world has been closed")
    # A world built with visual=False has no block meshes and renders blocks untextured.
    if getattr(world, "_mesh_path", None) is None:
        raise PerceptionError(
            "this world was built with visual=False: build it with visual=True "
            "(Robot.build(..., visual=True)) to perceive it with the camera"
        )
    if not world.present:
        raise PerceptionError("there is no tower to perceive: no block is left")


# ----------------------------------------------------------------------------- perceive
def _visit_order(start: float, angles_rad: Sequence[float]) -> list[float]:
    """The view angles as the equivalents nearest the current angle, nearest first."""
    here = start
    left = [float(a) for a in angles_rad]
    order = []
    while left:
        near = [a + 2 * math.pi * round((here - a) / (2 * math.pi)) for a in left]
        i = int(np.argmin([abs(a - here) for a in near]))
        order.append(near[i])
        here = near[i]
        left.pop(i)
    return order


def perceive(
    robot: Robot,
    *,
    config: PerceptionConfig = PerceptionConfig(),
    rng: np.random.Generator,
    levels: int | None = None,
) -> Perception:
    """Look at the tower from the configured table angles and read its occupancy.

    Moves the arm aside if it would hide the tower, turns the table to each view angle (the
    equivalent nearest the current angle, nearest first), renders the front camera, runs the
    block pipeline on the pixels, merges the views into the tower frame and turns the table
    back if configured.

    Parameters
    ----------
    robot : Robot
        The robot and its world, built with ``visual=True``.
    config : PerceptionConfig
        Views, image size, look, camera.
    rng : numpy.random.Generator
        Draws the sensor noise of the frames.
    levels : int, optional
        How many levels to read; the tower's current height (``robot.world.levels``, what
        the game has built and placed) by default.

    Returns
    -------
    Perception

    Raises
    ------
    PerceptionError
        For a world built without visuals, a closed world, or no tower.
    """
    t0 = time.perf_counter()
    world = robot.world
    _check_world(world)
    levels = world.levels if levels is None else int(levels)
    if levels < 1:
        raise PerceptionError(f"levels must be at least 1, got {levels}")
    spec = dataclasses.replace(world.spec, levels=levels)
    look = _look_for(world, config)
    cam_cfg = config.camera or front_camera_config(
        spec, width_px=config.width_px, height_px=config.height_px
    )
    camera = make_camera(cam_cfg)
    arm_moved = False
    if config.clear_arm and arm_hides_tower(robot, camera, levels):
        dx, dy, z = config.aside_offset_m
        bx, by = robot.arm.config.base_xy_m
        robot.move_clear(np.array([bx + dx, by + dy, z]), holding=robot.held)
        arm_moved = True
    pipeline = BlockPipeline(dataclasses.replace(config.pipeline, tower=spec))
    start = robot.turntable.angle_rad()
    exclude = (robot.held,) if robot.held else ()
    # Views that show no face (a one-level tower turned a quarter) add nothing: skip them.
    wanted = [math.radians(a) for a in config.view_angles_deg]
    if config.read_top_from_both_sides:
        wanted += _top_end_on_angles(levels - 1, wanted, config.odd_face)
    wanted = [
        a
        for a in wanted
        if levels - _bottom_level(quarter_turn_residual(a)[0], config.odd_face) >= 1
    ]
    views: list[PerceivedView] = []
    truth = occupancy_of(world)
    near_slot = _near_slot(camera, spec)
    for target in _visit_order(start, wanted):
        if abs(robot.turntable.angle_rad() - target) > 1e-9:
            robot.turn_to(target, exclude=exclude)
        angle = robot.turntable.angle_rad()
        k, _ = quarter_turn_residual(angle)
        bottom = _bottom_level(k, config.odd_face)
        entry = view_manifest(
            camera, spec, levels, angle, image=f"front_{k * 90:03d}.png", odd_face=config.odd_face
        )
        frame = render_frame(
            world,
            camera,
            look,
            rng=rng,
            turn_rad=angle,
            bottom_level=bottom,
            truth=config.frame_truth,
        )
        # The debug record carries each cell's hole log-odds, which settle disagreements
        # between views; the images in it are dropped unless asked for.
        result = pipeline.process(frame.image, entry, debug=True)
        odds = _view_log_odds(result, levels - bottom)
        if not config.debug:
            result.debug = None
        cell_map = [
            [
                view_to_tower_cell(j, s, k, spec, config.odd_face) if j + bottom >= 0 else None
                for s in range(SLOTS)
            ]
            for j in range(levels - bottom)
        ]
        occ_t: list[list[int | None]] = [[None] * SLOTS for _ in range(levels)]
        errors = 0
        for j, row in enumerate(result.occupancy):
            for s, value in enumerate(row):
                if value is not None and cell_map[j][s] is not None:
                    lv, sl = cell_map[j][s]
                    occ_t[lv][sl] = int(value)
                    errors += int(value != _truth_at(truth, lv, sl))
        views.append(
            PerceivedView(
                angle,
                k,
                bottom,
                frame.image,
                entry,
                result,
                frame,
                cell_map,
                occ_t,
                odds,
                errors,
                near_slot,
            )
        )
    if config.return_to_start and abs(robot.turntable.angle_rad() - start) > 1e-9:
        robot.turn_to(start, exclude=exclude)
    occupancy, unknown, conflicts = merge_views(views, levels, unknown_prior=config.unknown_prior)
    wrong = [
        (lv, sl)
        for lv in range(levels)
        for sl in range(SLOTS)
        if occupancy[lv][sl] != _truth_at(truth, lv, sl)
    ]
    return Perception(
        occupancy=occupancy,
        unknown=unknown,
        conflicts=conflicts,
        frames=views,
        levels=levels,
        truth_occupancy=[[_truth_at(truth, lv, sl) for sl in range(SLOTS)] for lv in range(levels)],
        cell_errors=len(wrong),
        wrong_cells=wrong,
        wall_s=time.perf_counter() - t0,
        start_angle_rad=start,
        end_angle_rad=robot.turntable.angle_rad(),
        arm_moved=arm_moved,
    )


def _top_end_on_angles(top: int, angles_rad: Sequence[float], odd_face: str) -> list[float]:
    """The quarter turns that show level ``top`` end-on and are not among ``angles_rad``."""
    have = {quarter_turn_residual(a)[0] for a in angles_rad}
    return [
        k * _QUARTER
        for k in range(4)
        if k not in have and (top - _bottom_level(k, odd_face)) % 2 == 0
    ]


def _near_slot(camera: Camera, spec: TowerSpec) -> int | None:
    """The view slot on the camera's side of the face (None for a camera square to it)."""
    eye_x = float(camera.T_world_camera[0, 3])
    if abs(eye_x) < 0.25 * spec.face_width_m:
        return None
    return next(s for s in (0, 2) if spec.slot_center_xy_m(0, s)[0] * eye_x > 0)


def _view_log_odds(result: FrameResult, face_levels: int) -> list[list[float | None]]:
    """Per view cell, the pipeline's hole log-odds (None where it has none)."""
    out: list[list[float | None]] = [[None] * SLOTS for _ in range(face_levels)]
    dbg = result.debug
    if dbg is None:
        return out
    cells = dbg.cells
    for i in range(len(cells)):
        value = float(dbg.log_odds[i])
        if math.isfinite(value) and not cells.recessed[i]:
            out[int(cells.level[i])][int(cells.slot[i])] = value
    return out


def _truth_at(truth: list[list[int]], level: int, slot: int) -> int:
    """The true occupancy of a cell; levels above the tower are empty."""
    return truth[level][slot] if level < len(truth) else 0
