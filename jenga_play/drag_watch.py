"""Watching the levels beside a pulled block: a side camera sees them being dragged out.

A pull or a push drags the blocks that pinch the moving one: the level above (and below)
slides along with it, 5 mm of it a fall, while the tower's top, ten levels higher, does not
move (measured in ``combined`` games: the top moved 0.17-0.45 mm while a block of the level
above went 5.1 mm) and the force stays under the threshold. The overhead watch
(:mod:`jenga_play.pull_watch`) cannot see that. A side camera can: it looks at the tower's
side face parallel to the pull, where the levels above and below show their block ends, and
a drag moves them sideways in the image, across the camera's view.

During the pull the camera (on a pan-tilt head, aimed at the pulled level from the
turntable's angle and the block's level, what a real rig knows) renders the face every
``every_s``; :class:`jenga_vision.motion.MotionMonitor` tracks Shi-Tomasi features on the
band of the levels above and below with pyramidal Lucas-Kanade flow, and each block end of
those levels reads the median of its tracks' displacement along the pull. The largest is the
drag; above the choice's threshold the pull is aborted.

Both side faces are watched: a side block's pull drags the end of each block above it that
lies over it, which turns that block about its other end (measured: kimura2010 seed 1's L17S2
pull turned L18S0 until its near end had gone 5 mm while the far face read 0.46 mm). The face
on the pulled block's side sees those ends; the jaws there stay within the pulled level's band
(10 mm fingers on a 15 mm block), whose tracks are left out.

Measured before it was built (``runs/tools/drag_series.py``, a centre push of L9S1 of seed 0's
18-level tower): the block above (L10S0) went 0.7, 1.3, 1.9, 2.4, 3.2, 4.1 and 5.0 mm at
0.1 s intervals after the nail met the block: a drag builds over a second, which a 10 frames/s
watch with a 1 mm threshold stops well short of 5 mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jenga_play.pull_watch import PullWatchConfig, _TopWatch, render_top
from jenga_play.skills import block_axis_3d
from jenga_vision.errors import JengaError
from jenga_vision.motion import MotionConfig, MotionMonitor, MotionResult, TowerRegion
from jenga_vision.tower import parse_block_name
from render.camera import CameraConfig, make_camera
from render.turntable import rotate_z
from render.world import JengaWorld

__all__ = ["DragWatch", "DragWatchConfig", "TruthDragWatch", "side_face"]

#: Fewer tracks than this on a block end and its own median is not taken.
_MIN_END_TRACKS = 4

#: Features half a tracking window inside the band, so that none sees the pulled level.
_BAND_MOTION = MotionConfig(inset_px=6, max_features=200, min_features=8)

#: Tracks that start this close to the pulled block's band are left out (on the face where it
#: is the pulled level's visible block, a side block's own side): the gaps between
#: levels give the strongest corners, and a tracking window there also sees the pulled block,
#: which on the near face moves with the pull (measured in games: 1.0-1.2 mm read on the near
#: face while no block beside the pulled one moved more than 0.26 mm).
_PULLED_MARGIN_MM = 3.0


@dataclass(frozen=True)
class DragWatchConfig:
    """The side camera of the drag watch.

    Parameters
    ----------
    every_s : float
        Simulated time between two frames.
    width_px, height_px : int
        Frame size: the band of three levels and the face's width with 4.1-4.8 mm to spare
        (13-16 pixels). pybullet's TinyRenderer costs in proportion to the pixels whatever
        they show (measured on the overhead camera: 62, 27 and 15 ms at 320 x 240 with the
        scene, 320 x 240 with all of it beyond the far plane, and 160 x 120).
    noise_sd : float
        Sensor noise (8-bit grey levels).
    distance_m : float
        The camera's distance from the side face.
    fov_deg : float
        Vertical field of view: at 0.35 m, 8.815 degrees span 54 mm (three levels and
        room), 0.31 mm a pixel at 176 rows (12 degrees at the 240 rows of a 320 x 240 frame
        before).
    faces : tuple of str
        The side faces watched: ``"far"`` (away from the pulled block) and ``"near"`` (on its
        side; for a centre block, the other face).
    """

    every_s: float = 0.1
    width_px: int = 272
    height_px: int = 176
    noise_sd: float = 1.5
    distance_m: float = 0.35
    fov_deg: float = 8.815
    faces: tuple[str, ...] = ("far", "near")

    def __post_init__(self) -> None:
        if not self.faces or any(f not in ("far", "near") for f in self.faces):
            raise JengaError(f"DragWatchConfig.faces: 'far' and/or 'near', got {self.faces!r}")
        if len(set(self.faces)) != len(self.faces):
            raise JengaError(f"DragWatchConfig.faces names a face twice: {self.faces!r}")


def side_face(
    world: JengaWorld, name: str, *, near: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A side face the drag watch looks at while ``name`` is pulled (world frame).

    Returns the face's centre, its outward normal and the pull axis (unit, horizontal). The
    face is parallel to the block's axis, on the side of the tower away from the block, or
    with ``near`` on the block's side (where the ends of the blocks above and below that lie
    over it show).
    """
    level, _ = parse_block_name(name)
    spec = world.spec
    rot = rotate_z(world.tower_yaw_rad())
    # Tower frame: even levels' blocks lie along y, odd levels' along x.
    axis_t = np.array([0.0, 1.0, 0.0]) if level % 2 == 0 else np.array([1.0, 0.0, 0.0])
    normal_t = np.array([axis_t[1], -axis_t[0], 0.0])
    pos_t = rot.T @ world.block_pose(name)[0] if name in world.present else np.zeros(3)
    if float(pos_t @ normal_t) > 1e-4:
        normal_t = -normal_t
    if near:
        normal_t = -normal_t
    h = spec.block_height_m
    centre_t = normal_t * spec.face_width_m / 2.0 + np.array([0.0, 0.0, (level + 0.5) * h])
    return rot @ centre_t, rot @ normal_t, rot @ axis_t


def _camera(centre: np.ndarray, normal: np.ndarray, config: DragWatchConfig):
    azimuth = math.degrees(math.atan2(normal[0], -normal[1]))
    return make_camera(
        CameraConfig(
            name="drag",
            width_px=config.width_px,
            height_px=config.height_px,
            fov_deg=config.fov_deg,
            azimuth_deg=azimuth,
            elevation_deg=0.0,
            distance_m=config.distance_m,
            target_m=tuple(float(v) for v in centre),
        )
    )


def _band_corners(
    world: JengaWorld,
    centre: np.ndarray,
    axis: np.ndarray,
    level: int,
    lo_level: int,
    hi_level: int,
) -> np.ndarray:
    """3-D corners (world) of the band from ``lo_level`` to ``hi_level`` of the side face.

    ``centre`` and ``axis`` are :func:`side_face`'s for a block of ``level``. Ordered bottom at
    the pull's far end, bottom at its near end, top near, top far, so that the face plane's u
    grows along the pull (toward the arm) and v upward.
    """
    h = world.spec.block_height_m
    half = world.spec.face_width_m / 2.0
    base = centre - np.array([0.0, 0.0, (level + 0.5) * h])
    z0, z1 = lo_level * h, (hi_level + 1) * h
    # The arm stands on the -y side: "near" is the end of the axis that points toward it.
    toward = axis if axis[1] < 0 else -axis
    far, near = base - toward * half, base + toward * half
    up = np.array([0.0, 0.0, 1.0])
    return np.array([far + up * z0, near + up * z0, near + up * z1, far + up * z1])


class _Face:
    """One side face's camera, band and tracks, and each watched block end's drag."""

    def __init__(self, world: JengaWorld, name: str, near: bool, config: DragWatchConfig):
        level, slot = parse_block_name(name)
        lo, hi = max(level - 1, 0), min(level + 1, world.levels - 1)
        self.label = "near" if near else "far"
        self.lowest = lo
        self.level = level
        # On a side block's own side, the pulled level's band is the pulled block itself.
        self.margin_mm = _PULLED_MARGIN_MM if near and slot != 1 else 0.0
        self.watched = tuple(lv for lv in (lo, hi) if lv != level)
        centre, normal, axis = side_face(world, name, near=near)
        self.camera = _camera(centre, normal, config)
        corners = self.camera.project(_band_corners(world, centre, axis, level, lo, hi))
        size_mm = (
            world.spec.face_width_m * 1000.0,
            (hi - lo + 1) * world.spec.block_height_m * 1000.0,
        )
        self.region = TowerRegion.from_face_corners(corners, size_mm)
        self.monitor = MotionMonitor(self.region, _BAND_MOTION)
        self.end_last_mm: dict[tuple[int, int], float] = {}
        self.end_carry_mm: dict[tuple[int, int], float] = {}
        self.last: MotionResult | None = None
        self.image: np.ndarray | None = None
        self.worst = ""

    def measure(self, world: JengaWorld, rng: np.random.Generator, noise_sd: float):
        """The drag seen from this face now (mm), or None for a lost frame."""
        self.image = render_top(world, self.camera, rng=rng, noise_sd=noise_sd)
        result = self.monitor.update(self.image)
        self.last = result
        if result.movement_mm is None:
            if result.reselected:
                self.end_carry_mm = dict(self.end_last_mm)
            return None
        return self._end_drag_mm(world, result)

    def _end_drag_mm(self, world: JengaWorld, result: MotionResult) -> float:
        """The largest median displacement along the pull of one block end (mm).

        Tracks on the pulled level's band are left out (its outer block's side face; the
        pulled block itself may be behind it). Of the levels above and below, each block end
        (a third of the face's width) reads the median of the tracks that started on it.
        """
        spec = world.spec
        ref, now = np.asarray(result.reference_xy, float), np.asarray(result.points_xy, float)
        h_mm, third_mm = spec.block_height_m * 1000.0, spec.face_width_m * 1000.0 / 3.0
        measured: dict[tuple[int, int], float] = {}
        if len(ref) >= _MIN_END_TRACKS and ref.shape == now.shape:
            start = self.region.to_plane(ref)
            moved = self.region.to_plane(now) - start
            row = self.lowest + np.floor(start[:, 1] / h_mm).astype(int)
            col = np.clip(np.floor(start[:, 0] / third_mm).astype(int), 0, 2)
            pulled_lo = (self.level - self.lowest) * h_mm
            clear = (start[:, 1] < pulled_lo - self.margin_mm) | (
                start[:, 1] > pulled_lo + h_mm + self.margin_mm
            )
            for lv in self.watched:
                for c in range(3):
                    on = (row == lv) & (col == c) & clear
                    if np.count_nonzero(on) >= _MIN_END_TRACKS:
                        measured[(lv, c)] = float(np.median(moved[on, 0]))
        now_mm = dict(self.end_last_mm)
        for key, value in measured.items():
            now_mm[key] = value + self.end_carry_mm.get(key, 0.0)
        self.end_last_mm = now_mm
        if result.reselected:
            self.end_carry_mm = dict(now_mm)
        if not now_mm:
            return 0.0
        key = max(now_mm, key=lambda k: abs(now_mm[k]))
        self.worst = f"level {key[0]}"
        return abs(now_mm[key])


class DragWatch(_TopWatch):
    """An abort check for a pull: the largest drag of a block end of the levels beside it.

    Parameters
    ----------
    world : JengaWorld
        A world built with visual meshes.
    name : str
        The block being pulled.
    threshold_mm : float
        Abort when a block end of the level above or below has moved more than this along
        the pull since the first frame, seen from either watched face.
    config : DragWatchConfig
        The side cameras.
    rng : numpy.random.Generator
        Sensor noise.
    """

    source = ", side camera"

    def __init__(
        self,
        world: JengaWorld,
        name: str,
        threshold_mm: float,
        *,
        config: DragWatchConfig = DragWatchConfig(),
        rng: np.random.Generator,
    ) -> None:
        super().__init__(world, threshold_mm, PullWatchConfig(every_s=config.every_s))
        self.name = name
        self.drag_config = config
        self.rng = rng
        self.faces: list[_Face] = []
        self.worst = ""

    def _start(self) -> None:
        # The skill turns the table to the block after the watch is made: the cameras are
        # aimed with the reference frame, when the pull begins.
        self.faces = [
            _Face(self.world, self.name, f == "near", self.drag_config)
            for f in self.drag_config.faces
        ]

    def _forget(self) -> None:
        self.faces = []

    def _measure(self) -> float | None:
        if not self.faces:
            self._start()
        read = [(f, f.measure(self.world, self.rng, self.drag_config.noise_sd)) for f in self.faces]
        seen = [(f, m) for f, m in read if m is not None]
        # The face that saw most is the one shown (its frame and tracks in the recording).
        face, movement = max(seen, key=lambda fm: fm[1]) if seen else (read[0][0], None)
        self.last, self.last_image = face.last, face.image
        if movement is not None:
            self.worst = f"{face.worst} ({face.label} face)"
        return movement

    def _what_moved(self, movement_mm: float) -> str:
        return f"a block of {self.worst} moved {movement_mm:.2f} mm along the pull"


class TruthDragWatch(_TopWatch):
    """The same abort check with the simulator's truth for the eyes (labelled runs only).

    The drag is the largest displacement along the pull of a block end of the levels above
    and below since the pull began (an end: a block dragged at one end turns about the other).
    """

    source = ", truth"

    def __init__(
        self,
        world: JengaWorld,
        name: str,
        threshold_mm: float,
        *,
        config: DragWatchConfig = DragWatchConfig(),
    ) -> None:
        super().__init__(world, threshold_mm, PullWatchConfig(every_s=config.every_s))
        self.name = name
        self._start: dict[str, np.ndarray] = {}
        self._axis = np.zeros(3)
        self.worst = ""

    def _forget(self) -> None:
        self._start = {}

    def _measure(self) -> float:
        w = self.world
        if not self._start:
            level, _ = parse_block_name(self.name)
            self._axis = side_face(w, self.name)[2]
            self._start = {
                n: self._ends(n) for n in w.present if abs(parse_block_name(n)[0] - level) == 1
            }
            return 0.0
        moved = {
            n: float(np.max(np.abs((self._ends(n) - p) @ self._axis))) * 1000
            for n, p in self._start.items()
            if n in w.present
        }
        if not moved:
            return 0.0
        self.worst = max(moved, key=moved.get)
        return moved[self.worst]

    def _ends(self, name: str) -> np.ndarray:
        """The centres of a block's two end faces (world, (2, 3))."""
        pos, orn = self.world.block_pose(name)
        axis = block_axis_3d(orn) * self.world.spec.block_length_m / 2.0
        return np.array([pos - axis, pos + axis])

    def _what_moved(self, movement_mm: float) -> str:
        return f"a block of {self.worst} moved {movement_mm:.2f} mm along the pull"
