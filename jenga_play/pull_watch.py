"""Watching the tower move while a block is pulled: the overhead camera and the motion monitor.

Wang et al. aborted a pull when their camera saw the tower move. The simulated robot does the
same with pixels only: every ``every_s`` of the pull the overhead camera (which the arm, working
at the side of the tower, does not hide) renders the tower's top, and
:class:`jenga_vision.motion.MotionMonitor` (Shi-Tomasi features, pyramidal Lucas-Kanade flow)
measures how far the top has moved since the pull began, in millimetres on the top's plane.
Above the choice's threshold the pull is aborted.

The top square's corners come from the camera's calibration and the turntable's angle (what a
real rig knows), not from the simulator's block poses.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from jenga_vision.motion import MotionConfig, MotionMonitor, MotionResult, TowerRegion
from render.appearance import apply_sensor
from render.camera import make_camera, overhead_camera_config
from render.physics_client import pybullet
from render.turntable import rotate_z
from render.world import JengaWorld

__all__ = ["PullWatch", "PullWatchConfig", "render_top"]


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
    """

    every_s: float = 0.1
    width_px: int = 320
    height_px: int = 240
    noise_sd: float = 1.5


def _camera(world: JengaWorld, config: PullWatchConfig):
    # Framed for a tower three levels taller than now, so that the top is never clipped.
    spec = replace(world.spec, levels=max(world.levels, 1) + 3)
    return make_camera(
        overhead_camera_config(spec, width_px=config.width_px, height_px=config.height_px)
    )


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

    def _measure(self) -> float | None:
        raise NotImplementedError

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
        self.series.append((t_s, movement))
        if movement is None:
            self.lost += 1
            return False
        self.max_movement_mm = max(self.max_movement_mm, movement)
        if movement > self.threshold_mm:
            self.triggered = True
            self.reason = (
                f"the tower's top moved {movement:.2f} mm (threshold {self.threshold_mm:.2f} mm"
                f"{self.source})"
            )
            return True
        return False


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
        self.region = TowerRegion.from_top_corners(
            top_corners_px(world, self.camera), world.spec.face_width_m * 1000.0
        )
        self.monitor = MotionMonitor(self.region, motion)

    def _measure(self) -> float | None:
        image = render_top(self.world, self.camera, rng=self.rng, noise_sd=self.config.noise_sd)
        result = self.monitor.update(image)
        self.last, self.last_image = result, image
        if result.movement_mm is None:
            return None
        return max(float(result.movement_mm), self._block_motion_mm(result))

    def _block_motion_mm(self, result: MotionResult) -> float:
        """How far the features of the most moved part of the top went (mm on the top).

        The monitor's movement is the dominant (median) motion: the whole top. A pull that
        drags one of the top level's three blocks moves a third of the features and leaves
        the median still; the 80th percentile of the tracks' displacements sees it.
        """
        ref, now = np.asarray(result.reference_xy, float), np.asarray(result.points_xy, float)
        if len(ref) < 5 or ref.shape != now.shape:
            return 0.0
        H = self.region.image_to_plane

        def plane(p: np.ndarray) -> np.ndarray:
            q = np.c_[p, np.ones(len(p))] @ H.T
            return q[:, :2] / q[:, 2:3]

        d = np.linalg.norm(plane(now) - plane(ref), axis=1)
        return float(np.percentile(d, 80))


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
