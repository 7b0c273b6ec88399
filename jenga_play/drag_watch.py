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
``every_s``. Each block end of the levels above and below is watched on its own, two ways:
its side edges, followed as 1-D features in the band rectified to the face plane
(:mod:`jenga_vision.end_edges`; a blank end has nothing else to hold), and its own
Shi-Tomasi features tracked with pyramidal Lucas-Kanade flow
(:class:`jenga_vision.motion.MotionMonitor`, one per end). By its edges an end reads the one
that moved less (both move with it; one that hops to the hand beside the silhouette, or to a
gap's far side, made false drags in games), by its tracks their median; the end reads the
larger of the two, the face its largest end; above the choice's threshold the pull is
aborted. Ends of slots the robot believes empty are not watched, and a table turned since
the reference (a centre block's half turn) is watched afresh. One set of tracks for the
whole band (as it was) put its features where the texture was strongest, on the near face
the pulled block's own side, left out, and a blank end has no features worth the name. A
block of the levels beside a pull turned 1.5 mm by its end nearer the pulled block (48
cases per tower: four pulls, six blocks, two ways; ``tools/drag_turn_probe.py``): the band's
tracks read under the 1 mm threshold in 20 cases on seed 0's tower and 32 on seed 3's; each
end on its own, 4 and 5 (among them an outer end on the arm's side dragged off its
neighbour alone: its inner edge is lost in a gap of its own shade).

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
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from jenga_play.pull_watch import PullWatchConfig, _TopWatch, render_top
from jenga_play.skills import block_axis_3d
from jenga_vision.end_edges import EndEdges, find_end_edges, gradient_profile, track_end_edges
from jenga_vision.errors import JengaError
from jenga_vision.motion import FeaturelessError, MotionConfig, MotionMonitor, TowerRegion
from jenga_vision.tower import parse_block_name
from render.camera import CameraConfig, make_camera
from render.turntable import rotate_z
from render.world import JengaWorld

__all__ = ["DragWatch", "DragWatchConfig", "FaceTracks", "TruthDragWatch", "side_face"]

#: Each watched block end has its own tracks: features half a tracking window inside the
#: end (a window on the seam between two ends sees both). One set of features for the whole
#: band went where the texture was strongest, and on the near face that was the pulled
#: block's own side, left out: the outer ends of the level above kept fewer than four tracks
#: and were never read (measured on seed 0's L9S0: L10S0 and L10S2 turned 1.5 mm by their
#: near ends read 0.03 and 0.01 mm; kimura2010 seeds 2 and 6 fell when a pull of L22S0
#: turned L23S2 5 mm while the watch read 0.37 mm).
_END_MOTION = MotionConfig(inset_px=6, max_features=40, min_features=4, roi_margin_px=24)

#: A blank end has nothing for point tracks but its side edges, and a drag moves exactly
#: those (:mod:`jenga_vision.end_edges`): the band is rectified at this scale ...
_STRIP_PX_PER_MM = 4.0
#: ... each end's rows, less this at top and bottom (the horizontal gaps), make its profile;
_EDGE_ROW_INSET_MM = 1.5
#: its edges are looked for this far from the face's thirds (a dispersed tower's ends sit
#: within a few millimetres of them: measured spread of block offsets, 1-2 mm) ...
_EDGE_SEARCH_MM = 4.0
#: ... and followed this far between frames (a drag moves ~0.7 mm per 0.1 s frame).
_EDGE_STEP_MM = 2.0
#: Weaker edges are not followed (grey levels per strip pixel): a faint step between two
#: ends of a like shade sits among wood-grain peaks of 1-2.5, and a 4.1 one hopped 0.5 mm
#: to a grain peak for a frame (seed 0's L10S0 pull, far face); gaps and the silhouette
#: measure 10-50.
_EDGE_MIN_STRENGTH = 8.0

#: Tracks that start this close to the pulled block's band are left out (on the face where it
#: is the pulled level's visible block, a side block's own side): the gaps between
#: levels give the strongest corners, and a tracking window there also sees the pulled block,
#: which on the near face moves with the pull (measured in games: 1.0-1.2 mm read on the near
#: face while no block beside the pulled one moved more than 0.26 mm).
_PULLED_MARGIN_MM = 3.0


@dataclass(frozen=True)
class FaceTracks:
    """A face's tracks in one frame, every watched end's together (what a recording draws)."""

    reference_xy: np.ndarray
    points_xy: np.ndarray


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


def _slot_at(world: JengaWorld, level: int, column: int, toward: np.ndarray, rot) -> int:
    """The slot of ``level`` whose end is the face's ``column`` (thirds, u toward the arm)."""
    spec = world.spec
    for slot in range(3):
        centre = rot @ np.array([*spec.slot_center_xy_m(level, slot), 0.0])
        u_m = float(centre @ toward) + spec.face_width_m / 2.0
        if min(int(u_m // (spec.face_width_m / 3.0)), 2) == column:
            return slot
    raise JengaError(f"no slot of level {level} at column {column} of the face")


class _Face:
    """One side face's camera, and a watch on each block end of the watched levels.

    An end is read by its side edges (:mod:`jenga_vision.end_edges`) where the reference
    frame shows them, else by its own point tracks.
    """

    def __init__(
        self,
        world: JengaWorld,
        name: str,
        near: bool,
        config: DragWatchConfig,
        occupancy: Sequence[Sequence[int | None]] | None = None,
    ):
        level, slot = parse_block_name(name)
        lo, hi = max(level - 1, 0), min(level + 1, world.levels - 1)
        self.label = "near" if near else "far"
        # On a side block's own side, the pulled level's band is the pulled block itself.
        margin_mm = _PULLED_MARGIN_MM if near and slot != 1 else 0.0
        centre, normal, axis = side_face(world, name, near=near)
        self.camera = _camera(centre, normal, config)
        corners = self.camera.project(_band_corners(world, centre, axis, level, lo, hi))
        h_mm = world.spec.block_height_m * 1000.0
        width_mm = world.spec.face_width_m * 1000.0
        band = TowerRegion.from_face_corners(corners, (width_mm, (hi - lo + 1) * h_mm))
        to_image = np.linalg.inv(band.image_to_plane)
        # The strip reaches past the face's sides: the outer ends' edges are the tower's
        # silhouette, and a dragged end goes beyond it. On the arm's side the hand is beside
        # the silhouette and goes away with the pull: an end reads the edge that moved less.
        s, pad = _STRIP_PX_PER_MM, _EDGE_SEARCH_MM
        scale = np.array([[s, 0.0, s * pad], [0.0, s, 0.0], [0.0, 0.0, 1.0]])
        self.to_strip = scale @ band.image_to_plane
        self.strip_to_image = to_image @ np.linalg.inv(scale)
        self.strip_size = (round((width_mm + 2 * pad) * s), round((hi - lo + 1) * h_mm * s))
        toward = axis if axis[1] < 0 else -axis  # u grows toward the arm (_band_corners)
        rot = rotate_z(world.tower_yaw_rad())
        self.monitors: dict[tuple[int, int], MotionMonitor] = {}
        self.rows: dict[tuple[int, int], tuple[int, int]] = {}
        self.sides_px: dict[tuple[int, int], tuple[float, float]] = {}
        for lv in (lo, hi):
            if lv == level:
                continue
            v0, v1 = (lv - lo) * h_mm, (lv - lo + 1) * h_mm
            v0 += margin_mm if lv > level else 0.0
            v1 -= margin_mm if lv < level else 0.0
            for c in range(3):
                # An empty slot is no block end: through it the far side shows, and the
                # hole's walls in perspective (seed 0's L2S1 over its taken L1S1 read 2.1 mm).
                slot_there = _slot_at(world, lv, c, toward, rot)
                if occupancy is not None and occupancy[lv][slot_there] == 0:
                    continue
                u0, u1 = c * width_mm / 3.0, (c + 1) * width_mm / 3.0
                rect = np.float32([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
                polygon = cv2.perspectiveTransform(rect[None], to_image)[0]
                # The end's plane coordinates are the band's: u along the pull.
                region = TowerRegion(polygon.astype(np.float32), band.image_to_plane, "face")
                self.monitors[(lv, c)] = MotionMonitor(region, _END_MOTION)
                inset = _EDGE_ROW_INSET_MM
                self.rows[(lv, c)] = (round((v0 + inset) * s), round((v1 - inset) * s))
                self.sides_px[(lv, c)] = ((u0 + pad) * s, (u1 + pad) * s)
        self.edges: dict[tuple[int, int], EndEdges] = {}
        self.edge_ref_px: dict[tuple[int, int], tuple[float, ...]] = {}
        self.edge_last_px: dict[tuple[int, int], tuple[float, ...]] = {}
        self.edge_mm: dict[tuple[int, int], float] = {}
        self.point_mm: dict[tuple[int, int], float] = {}
        self.end_mm: dict[tuple[int, int], float] = {}
        self.last: FaceTracks | None = None
        self.image: np.ndarray | None = None
        self.worst = ""

    def measure(self, world: JengaWorld, rng: np.random.Generator, noise_sd: float):
        """The drag seen from this face now (mm), or None when every end lost its tracks.

        Each block end reads its displacement along the pull since the first frame two
        ways: the smaller shift of its side edges and its point tracks' median; the larger
        of the two is the end's. A reading lost this frame keeps its last value; an end
        with neither edges nor features at the first frame is not watched.
        """
        self.image = render_top(world, self.camera, rng=rng, noise_sd=noise_sd)
        gray = self.image if self.image.ndim == 2 else cv2.cvtColor(self.image, cv2.COLOR_RGB2GRAY)
        strip = cv2.warpPerspective(gray, self.to_strip, self.strip_size, flags=cv2.INTER_LINEAR)
        first = self.last is None
        seen, refs, nows = False, [], []
        for key, (r0, r1) in self.rows.items():
            g = gradient_profile(strip[r0:r1], sigma_px=1.0)
            if first:
                left, right = self.sides_px[key]
                found = find_end_edges(
                    g,
                    left_px=left,
                    right_px=right,
                    search_px=_EDGE_SEARCH_MM * _STRIP_PX_PER_MM,
                    min_strength=_EDGE_MIN_STRENGTH,
                )
                if found.positions_px:
                    self.edges[key] = found
                    self.edge_ref_px[key] = self.edge_last_px[key] = found.positions_px
                    self.edge_mm[key] = 0.0
                    seen = True
                continue
            if key not in self.edges:
                continue
            now = track_end_edges(
                g,
                self.edges[key],
                last_px=self.edge_last_px[key],
                search_px=_EDGE_STEP_MM * _STRIP_PX_PER_MM,
            )
            if all(p is None for p in now):
                continue
            before = self.edge_last_px[key]
            last = tuple(p if p is not None else q for p, q in zip(now, before, strict=True))
            self.edge_last_px[key] = last
            # Both edges of a block end move with it: the one that moved less is the end's
            # (an edge that hops to something else beside it, the hand or a gap's far side,
            # does not make a drag on its own).
            shifts = np.subtract(last, self.edge_ref_px[key]) / _STRIP_PX_PER_MM
            self.edge_mm[key] = float(shifts[np.argmin(np.abs(shifts))])
            seen = True
        for key in self.edges:
            middle = 0.5 * sum(self.rows[key])
            refs.append([(u, middle) for u in self.edge_ref_px[key]])
            nows.append([(u, middle) for u in self.edge_last_px[key]])
        for key, monitor in list(self.monitors.items()):
            try:
                result = monitor.update(self.image)
            except FeaturelessError:
                del self.monitors[key]
                continue
            if result.state == "reference":
                self.point_mm.setdefault(key, 0.0)
                seen = True
            elif result.displacement_mm is not None:
                self.point_mm[key] = float(result.displacement_mm[0])
                seen = True
            refs.append(np.asarray(result.reference_xy, float).reshape(-1, 2))
            nows.append(np.asarray(result.points_xy, float).reshape(-1, 2))
        if refs:
            self.last = self._tracks(refs, nows, len(self.edges))
        # Edges and point tracks each fail by reading too little (a shared edge left
        # behind, a blank end's tracks lost), seldom by reading too much: the larger wins.
        self.end_mm = {
            k: max(self.edge_mm.get(k, 0.0), self.point_mm.get(k, 0.0), key=abs)
            for k in self.edge_mm.keys() | self.point_mm.keys()
        }
        if not seen:
            return None
        if not self.end_mm:
            return 0.0
        key = max(self.end_mm, key=lambda k: abs(self.end_mm[k]))
        self.worst = f"level {key[0]}"
        return abs(self.end_mm[key])

    def _tracks(self, refs: list, nows: list, n_edge_ends: int) -> FaceTracks:
        """All ends' tracks in image pixels (edges at the middle row of their end)."""

        def image_xy(parts: list) -> np.ndarray:
            pts = [np.asarray(p, np.float64).reshape(-1, 2) for p in parts]
            edge = np.vstack(pts[:n_edge_ends]) if n_edge_ends else np.zeros((0, 2))
            if len(edge):
                edge = cv2.perspectiveTransform(edge[None], self.strip_to_image)[0]
            rest = np.vstack(pts[n_edge_ends:]) if len(pts) > n_edge_ends else np.zeros((0, 2))
            return np.vstack([edge, rest])

        return FaceTracks(image_xy(refs), image_xy(nows))


def _turned(world: JengaWorld, yaw_rad: float) -> bool:
    """Whether the table has turned since it stood at ``yaw_rad``.

    The cameras are aimed with the reference frame; a centre block's skill turns the table
    half a turn between push and pull, after the watch's ``restart``, and a reference taken
    before the turn compared the pull's frames with another view (seed 1's L10S1 read
    1.06 mm in the first frame after the turn and was stopped).
    """
    return abs(math.remainder(world.tower_yaw_rad() - yaw_rad, math.tau)) > 1e-3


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
    occupancy : sequence of sequences of int, optional
        What the robot believes of the tower (levels x 3, 0 for an empty slot, as a game's
        perception gives it): the ends of slots it believes empty are not watched. None
        watches every end.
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
        occupancy: Sequence[Sequence[int | None]] | None = None,
    ) -> None:
        super().__init__(world, threshold_mm, PullWatchConfig(every_s=config.every_s))
        self.name = name
        self.drag_config = config
        self.rng = rng
        self.occupancy = occupancy
        self._yaw_rad = 0.0
        self.faces: list[_Face] = []
        self.worst = ""

    def __call__(self, t_s: float, force_N: float, robot=None) -> bool:
        """Look when a frame is due (afresh if the table turned since the reference)."""
        if self.faces and _turned(self.world, self._yaw_rad):
            self.restart()
        return super().__call__(t_s, force_N, robot)

    def _start(self) -> None:
        # The skill turns the table to the block after the watch is made: the cameras are
        # aimed with the reference frame, when the pull begins.
        self._yaw_rad = self.world.tower_yaw_rad()
        self.faces = [
            _Face(self.world, self.name, f == "near", self.drag_config, self.occupancy)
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
        self._yaw_rad = 0.0
        self._axis = np.zeros(3)
        self.worst = ""

    def _forget(self) -> None:
        self._start = {}

    def __call__(self, t_s: float, force_N: float, robot=None) -> bool:
        """Look when a frame is due (afresh if the table turned since the reference)."""
        if self._start and _turned(self.world, self._yaw_rad):
            self.restart()
        return super().__call__(t_s, force_N, robot)

    def _measure(self) -> float:
        w = self.world
        if not self._start:
            self._yaw_rad = w.tower_yaw_rad()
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
