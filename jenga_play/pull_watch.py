"""Watching the tower move while a block is pulled: the overhead camera and the motion monitor.

Wang et al. aborted a pull when their camera saw the tower move. The simulated robot does the
same with pixels only: every ``every_s`` of the pull the overhead camera (which the arm, working
at the side of the tower, does not hide) renders the tower's top, and
:class:`jenga_vision.motion.MotionMonitor` (Shi-Tomasi features, pyramidal Lucas-Kanade flow)
measures how far the top has moved since the pull began, in millimetres on the top's plane.
Across the top blocks that is the tracks' reading; along them, where tracks slide with the
blocks' grain and seams, it is the top's end edges' (:mod:`jenga_vision.top_edges`). Above the
choice's threshold the pull is aborted.

The top square's corners come from the camera's calibration and the turntable's angle (what a
real rig knows), not from the simulator's block poses.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from jenga_vision.motion import MotionConfig, MotionMonitor, MotionResult, TowerRegion
from jenga_vision.top_edges import EndProfiles, EndSampler, block_along_mm, end_profiles, pooled
from render.appearance import apply_sensor
from render.camera import make_camera, overhead_camera_config
from render.physics_client import pybullet
from render.turntable import rotate_z
from render.world import JengaWorld

__all__ = ["AnyWatch", "PullWatch", "PullWatchConfig", "TruthWatch", "render_top"]

#: Fewer tracks than this on a block and its own median is not taken.
_MIN_BLOCK_TRACKS = 5

#: The monitor's settings for the top: features at least a tracking window's half inside the
#: top's outline, so that no window sees past it (what lies beside and below the top: a
#: block of a lower level sliding out, measured reading 0.4 mm for a still top), and more of
#: them, since the blocks' grain has few corners.
_TOP_MOTION = MotionConfig(inset_px=8, max_features=150)

#: An end whose reference profile steps by less than this (grey levels per mm) shows no edge
#: (a slot of the top level without its block, an end the hand hides). Measured: 45-77 for
#: the ends of a textured 18-level game's top at 0.46 mm a pixel.
_MIN_END_CONTRAST = 15.0

#: Fewer pixel phases than this on an end's edge (:attr:`EndSampler.phases`) and its
#: average still moves in steps too coarse to read the top's movement along its blocks.
_MIN_END_PHASES = 4.0

#: The end profiles' lines stay this far inside a block's side (the seams, 2.5 mm wide
#: aliased lines, stay out of them).
_END_LINE_HALF_WIDTH_MM = 9.0


@dataclass(frozen=True)
class PullWatchConfig:
    """How often and how large the overhead camera looks during a pull.

    Parameters
    ----------
    every_s : float
        Simulated time between two frames.
    width_px, height_px : int
        Frame size (320 x 240 renders in about 30 ms without shadows).
    noise_sd : float
        Sensor noise (8-bit grey levels).
    fov_deg : float
        Vertical field of view. The camera looks down from 0.35 m above the top of a tower
        three levels taller than now; at 16 degrees the top's 75 mm span about 160 of the
        240 rows (0.46 mm a pixel) with room around it for the top to move. At the scene
        cameras' 40 degrees a pixel is 1.2 mm, and TinyRenderer, which does not
        anti-alias, moves an edge in whole pixels: a top block shifted 1.0 mm read 1.3 mm.
    """

    every_s: float = 0.1
    width_px: int = 320
    height_px: int = 240
    noise_sd: float = 1.5
    fov_deg: float = 16.0


def _camera(world: JengaWorld, config: PullWatchConfig):
    # Framed for a tower three levels taller than now, so that the top is never clipped.
    spec = replace(world.spec, levels=max(world.levels, 1) + 3)
    camera = overhead_camera_config(spec, width_px=config.width_px, height_px=config.height_px)
    return make_camera(replace(camera, fov_deg=config.fov_deg))


def render_top(
    world: JengaWorld, camera, *, rng: np.random.Generator, noise_sd: float
) -> np.ndarray:
    """Render the overhead camera (BGR uint8), no shadows, with sensor noise."""
    w, h = camera.size
    _, _, rgba, _, _ = world.client.getCameraImage(
        w,
        h,
        viewMatrix=camera.view_matrix(),
        projectionMatrix=camera.projection_matrix(),
        shadow=0,
        renderer=pybullet.ER_TINY_RENDERER,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]
    clean = np.ascontiguousarray(rgb[:, :, ::-1])
    return apply_sensor(clean, noise_sd=noise_sd, blur_sigma_px=0.0, rng=rng)


def top_corners_px(world: JengaWorld, camera) -> np.ndarray:
    """The tower top's corners in the image: front-left, front-right, back-right, back-left.

    The top is at the tower's nominal height; the square turns with the turntable.
    """
    spec = world.spec
    half = spec.face_width_m / 2.0
    z = world.levels * spec.block_height_m
    square = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    rot = rotate_z(world.tower_yaw_rad())
    return camera.project(square @ rot.T)


class _TopWatch:
    """What every pull watch shares: a look every ``every_s``, the threshold, the record.

    Subclasses implement :meth:`_measure` (the first call takes the reference and its value
    is ignored; later ones return the top's movement in mm, or None for a lost frame).
    """

    #: Appended to the abort reason (where the eyes came from).
    source = ""

    def __init__(self, world: JengaWorld, threshold_mm: float, config: PullWatchConfig) -> None:
        self.world = world
        self.threshold_mm = float(threshold_mm)
        self.config = config
        self._next_t: float | None = None
        self.max_movement_mm = 0.0
        self.triggered = False
        self.reason = ""
        self.frames = 0
        self.lost = 0
        self.series: list[tuple[float, float | None]] = []
        self.last: MotionResult | None = None
        self.last_image: np.ndarray | None = None
        self._offset_mm = 0.0
        self._last_mm = 0.0

    def _measure(self) -> float | None:
        raise NotImplementedError

    def _forget(self) -> None:
        """Drop the reference (subclasses: their camera, region and tracks)."""
        raise NotImplementedError

    def restart(self) -> None:
        """Take a new reference at the next call (the table is about to turn).

        What was measured before carries over: later readings add the last one (the two
        spans' movements cannot be compared across a turn, and their sum is the cautious
        reading).
        """
        if self._next_t is not None:
            self._offset_mm += self._last_mm
        self._last_mm = 0.0
        self._next_t = None
        self._forget()

    def __call__(self, t_s: float, force_N: float, robot=None) -> bool:
        """Look when a frame is due; True when the tower moved past the threshold."""
        if self._next_t is None:
            self._measure()  # the reference
            self.frames += 1
            self._next_t = t_s + self.config.every_s
            return False
        if t_s + 1e-9 < self._next_t:
            return False
        self._next_t += self.config.every_s
        movement = self._measure()
        self.frames += 1
        if movement is not None:
            self._last_mm = movement
            movement += self._offset_mm
        self.series.append((t_s, movement))
        if movement is None:
            self.lost += 1
            return False
        self.max_movement_mm = max(self.max_movement_mm, movement)
        if movement > self.threshold_mm:
            self.triggered = True
            self.reason = (
                f"{self._what_moved(movement)} (threshold {self.threshold_mm:.2f} mm{self.source})"
            )
            return True
        return False

    def _what_moved(self, movement_mm: float) -> str:
        """The abort reason's first half: what moved how far."""
        return f"the tower's top moved {movement_mm:.2f} mm"


class PullWatch(_TopWatch):
    """An abort check for a pull (``should_abort(t_s, force_N, robot)`` of the skills).

    Parameters
    ----------
    world : JengaWorld
        A world built with visual meshes.
    threshold_mm : float
        Abort when the top has moved more than this since the first frame.
    config : PullWatchConfig
        Frame rate and size.
    rng : numpy.random.Generator
        Sensor noise.
    motion : MotionConfig, optional
        The monitor's settings.
    """

    def __init__(
        self,
        world: JengaWorld,
        threshold_mm: float,
        *,
        config: PullWatchConfig = PullWatchConfig(),
        rng: np.random.Generator,
        motion: MotionConfig | None = None,
    ) -> None:
        super().__init__(world, threshold_mm, config)
        self.rng = rng
        self.camera = _camera(world, config)
        self.motion_config = motion
        self.region: TowerRegion | None = None
        self.monitor: MotionMonitor | None = None
        self._top_level = 0
        # Each top block's reading across its length (mm), and what re-selections carried.
        self._block_last_mm = np.zeros(3)
        self._block_carry_mm = np.zeros(3)
        # The end sampler (None where the top lies on the pixel grid: the tracks read along
        # it there), which ends of the reference show an edge, and their pooled reference.
        self._ends: EndSampler | None = None
        self._ends_clear: np.ndarray | None = None
        self._ends_ref: EndProfiles | None = None

    def _start(self) -> None:
        # The skill turns the table to bring the block to the arm after the watch is made:
        # a square taken then is the top turned by that angle, its plane's axes with it
        # (measured: a quarter turn put a top block's centre at plane (-1.6, 24.7) mm, its
        # true tower-frame position (-25.1, 0.0)), and the block strips below would cut the
        # wrong way. The top is taken with the reference frame.
        self.region = TowerRegion.from_top_corners(
            top_corners_px(self.world, self.camera), self.world.spec.face_width_m * 1000.0
        )
        self.monitor = MotionMonitor(self.region, self.motion_config or _TOP_MOTION)
        self._top_level = max(self.world.levels - 1, 0)
        spec = self.world.spec
        ends = EndSampler.for_top(
            self.region,
            along_axis=self._along_axis,
            half_length_mm=spec.block_length_m * 500.0,
            block_centres_mm=[spec.slot_offset_m(s) * 1000.0 for s in range(3)],
            block_half_width_mm=_END_LINE_HALF_WIDTH_MM,
        )
        self._ends = ends if np.min(ends.phases) >= _MIN_END_PHASES else None
        self._ends_clear, self._ends_ref = None, None

    @property
    def _along_axis(self) -> int:
        """The top plane's axis along the top blocks (even levels lie along the tower's y)."""
        return 1 if self._top_level % 2 == 0 else 0

    def _forget(self) -> None:
        self.region, self.monitor = None, None
        self._block_last_mm = np.zeros(3)
        self._block_carry_mm = np.zeros(3)
        self._ends, self._ends_clear, self._ends_ref = None, None, None

    def _measure(self) -> float | None:
        if self.monitor is None:
            self._start()
        image = render_top(self.world, self.camera, rng=self.rng, noise_sd=self.config.noise_sd)
        result = self.monitor.update(image)
        self.last, self.last_image = result, image
        ends = self._pooled_ends(image) if self._ends is not None else None
        if result.movement_mm is None:
            if result.reselected:
                # A lost frame that re-selected: the blocks' last readings carry over.
                self._block_carry_mm = self._block_last_mm.copy()
            return None
        return max(self._top_motion_mm(result, ends), self._block_motion_mm(result))

    def _pooled_ends(self, image: np.ndarray) -> EndProfiles:
        """A frame's end profiles, pooled over the ends the reference shows an edge at.

        The first frame is the reference: its profiles are kept, and which of its ends show
        an edge decides the pooling of every later frame.
        """
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
        sigma = self.monitor.config.smooth_sigma_px
        if sigma > 0:
            gray = cv2.GaussianBlur(gray, (0, 0), sigma)
        ends = end_profiles(gray, self._ends)
        if self._ends_clear is None:
            self._ends_clear = ends.contrast >= _MIN_END_CONTRAST
        pooled_ends = pooled(ends, self._ends_clear, step_mm=self._ends.step_mm)
        if self._ends_ref is None:
            self._ends_ref = pooled_ends
        return pooled_ends

    def _top_motion_mm(self, result: MotionResult, ends: EndProfiles | None) -> float:
        """The whole top's movement: across its blocks from the tracks, along from the ends.

        The tracks' median (the monitor's dominant motion) holds across the blocks. Along
        them a slanted top's tracks slide with the seams' staircase
        (:mod:`jenga_vision.top_edges`), and the ends' edges, averaged over their lines,
        read it instead (the two ends' profiles over every block whose end shows an edge).
        A top square on the pixel grid has no staircase to slide on, and its ends move in
        whole pixels (0.46 mm: a 0.12 mm shift read 0 or 0.46 mm); there, and where no end
        shows an edge, the tracks' along stays.
        """
        disp = np.asarray(result.displacement_mm, float)
        if ends is None:
            return float(np.hypot(*disp))
        along = block_along_mm(
            self._ends_ref, ends, step_mm=self._ends.step_mm, min_contrast_per_mm=_MIN_END_CONTRAST
        )[0]
        if not np.isfinite(along):
            return float(np.hypot(*disp))
        return float(np.hypot(disp[1 - self._along_axis], along))

    def _block_motion_mm(self, result: MotionResult) -> float:
        """How far the most moved block of the top level went across its length (mm).

        The monitor's movement is the dominant (median) motion: the whole top. A pull that
        drags one of the top level's three blocks moves a third of the features and leaves
        the median still. Each block is measured apart: the median, over the tracks that
        started on it (its strip of the top square), of their displacement across the
        block's long axis. The largest of the three is the movement.

        Only the across component: a block's grain and its seams with its level-mates run
        along its length, so its features are edges that pin a track across the block and
        let it slide along (the aperture problem). Measured on wang2009's seed 0 while L1S2
        was pulled (the top truly moved 0.02-0.04 mm): 4 of the 7 tracks of a block, on its
        seam, slid 0.45-1.3 mm along it, and the 80th percentile of all tracks' lengths
        (used before) read 0.4-0.75 mm; across the blocks the tracks moved under 0.11 mm.
        A block dragged along its length drags the whole top, which the median sees.

        When the monitor re-selects its features, the tracks of the next frames start
        there: each block's reading at that frame is carried over, as the monitor carries
        the whole top's.
        """
        spec = self.world.spec
        ref, now = np.asarray(result.reference_xy, float), np.asarray(result.points_xy, float)
        measured = np.full(3, np.nan)
        if len(ref) >= _MIN_BLOCK_TRACKS and ref.shape == now.shape:
            start = self.region.to_plane(ref)
            moved = self.region.to_plane(now) - start
            # Even levels' blocks lie along the tower's y (their slots along x), odd along x.
            k = 0 if self._top_level % 2 == 0 else 1
            across = start[:, k]
            half_pitch_mm = spec.slot_pitch_m * 500.0
            for slot in range(3):
                on = np.abs(across - spec.slot_offset_m(slot) * 1000.0) < half_pitch_mm
                if np.count_nonzero(on) >= _MIN_BLOCK_TRACKS:
                    measured[slot] = float(np.median(moved[on, k]))
        seen = np.isfinite(measured)
        now_mm = np.where(seen, measured + self._block_carry_mm, self._block_last_mm)
        self._block_last_mm = now_mm
        if result.reselected:
            self._block_carry_mm = now_mm.copy()
        return float(np.max(np.abs(now_mm[seen]))) if np.any(seen) else 0.0


class TruthWatch(_TopWatch):
    """The same abort check with the simulator's truth for the eyes (labelled runs only).

    The movement is the largest displacement of a top-level block since the pull began.
    """

    source = ", truth"

    def __init__(
        self, world: JengaWorld, threshold_mm: float, *, config: PullWatchConfig = PullWatchConfig()
    ) -> None:
        super().__init__(world, threshold_mm, config)
        self._start: dict[str, np.ndarray] = {}

    def _forget(self) -> None:
        self._start = {}

    def _measure(self) -> float:
        if not self._start:
            top = self.world.levels - 1
            self._start = {
                n: self.world.block_pose(n)[0]
                for n in self.world.present
                if n.startswith(f"L{top}S")
            }
            return 0.0
        moved = [
            float(np.linalg.norm(self.world.block_pose(n)[0] - p)) * 1000
            for n, p in self._start.items()
            if n in self.world.present
        ]
        return max(moved, default=0.0)


class AnyWatch:
    """Several watches as one abort check: every one looks at every frame, any one stops.

    Parameters
    ----------
    *watches : callable
        Watches (``watch(t_s, force_N, robot) -> bool``, with ``triggered``, ``reason`` and
        ``restart``).
    """

    def __init__(self, *watches) -> None:
        self.watches = watches

    def __call__(self, t_s: float, force_N: float, robot=None) -> bool:
        """True when any watch saw its threshold passed (all of them look)."""
        return any([w(t_s, force_N, robot) for w in self.watches])

    def restart(self) -> None:
        """Restart every watch (see :meth:`_TopWatch.restart`)."""
        for w in self.watches:
            w.restart()
