"""Off-screen frames of a world with exact ground truth.

A frame is the BGR image a camera would deliver, its metric depth, a per-pixel block label
image, and the truth the image-set contract carries: for each block face the camera sees, its
name, level, slot, image corners, centre in face millimetres and visible fraction; the
occupancy; and the image position of the front face's corners.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from jenga_vision.tower import SLOTS, block_name, parse_block_name
from render.appearance import SceneLook, apply_sensor
from render.camera import Camera
from render.physics_client import pybullet
from render.turntable import rotate_z
from render.world import JengaWorld

__all__ = [
    "LABEL_NONE",
    "LABEL_OCCLUDER",
    "LABEL_SCENE",
    "Frame",
    "apply_look",
    "face_corners_world",
    "quarter_turn_residual",
    "render_frame",
]

LABEL_NONE = -1
LABEL_SCENE = 0
LABEL_OCCLUDER = -2

# Outward normals of a block's six faces in its own frame (x is the long axis).
_FACE_NORMALS = {
    "+x": np.array([1.0, 0, 0]),
    "-x": np.array([-1.0, 0, 0]),
    "+y": np.array([0, 1.0, 0]),
    "-y": np.array([0, -1.0, 0]),
    "+z": np.array([0, 0, 1.0]),
    "-z": np.array([0, 0, -1.0]),
}


@dataclass(frozen=True)
class Frame:
    """One rendered view.

    Attributes
    ----------
    image : numpy.ndarray
        BGR uint8, shape (H, W, 3), with sensor noise and defocus applied.
    depth_m : numpy.ndarray
        float32 metric z-depth, shape (H, W); the far plane where nothing was hit.
    labels : numpy.ndarray
        int16, shape (H, W): ``LABEL_NONE`` for empty space, ``LABEL_SCENE`` for the table
        and backdrop, ``LABEL_OCCLUDER`` for an occluder, ``level * 3 + slot + 1`` for a
        block.
    camera : Camera
        The camera it was taken with.
    truth : dict
        Ground truth in the ``jenga-imageset/1`` layout.
    """

    image: np.ndarray
    depth_m: np.ndarray
    labels: np.ndarray
    camera: Camera
    truth: dict
    face_corners_px: np.ndarray
    face_levels: int
    face_size_m: tuple[float, float]
    top_corners_px: np.ndarray

    def manifest_entry(
        self, image: str, camera_name: str, look: SceneLook, **extra: object
    ) -> dict:
        """The frame's entry in a ``jenga-imageset/1`` manifest; ``extra`` goes before truth."""
        return {
            "image": image,
            "camera": camera_name,
            "camera_model": self.camera.to_dict(),
            "face_corners_px": np.round(self.face_corners_px, 3).tolist(),
            "face_levels": self.face_levels,
            # The true size of the face those corners span (a dispersed tower is not exactly
            # levels x 15 mm tall): what maps the corners to face millimetres.
            "face_size_mm": [round(v * 1000, 4) for v in self.face_size_m],
            "top_corners_px": np.round(self.top_corners_px, 3).tolist(),
            "look": look.describe(),
            **extra,
            "truth": self.truth,
        }


def block_label(name: str) -> int:
    """The label value of a block in :attr:`Frame.labels`."""
    level, slot = parse_block_name(name)
    return level * SLOTS + slot + 1


def apply_look(world: JengaWorld, look: SceneLook) -> None:
    """Give the world's blocks, table and backdrop the textures of ``look``.

    Raises
    ------
    ValueError
        If the world was built without visual meshes.
    """
    if world._mesh_path is None:
        raise ValueError("this world was built with visual=False and cannot be rendered")
    c = world.client
    names = sorted(world.block_ids, key=block_label)
    for i, name in enumerate(names):
        tex = _load_texture(
            world, f"block_{i}.png", look.block_textures[i % len(look.block_textures)]
        )
        c.changeVisualShape(world.block_ids[name], -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1])
    for key, img in (("table", look.table_texture), ("backdrop", look.backdrop_texture)):
        tex = _load_texture(world, f"{key}.png", img)
        c.changeVisualShape(world.scene_ids[key], -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1])


def _load_texture(world: JengaWorld, filename: str, image_bgr: np.ndarray) -> int:
    path = Path(world.asset_dir) / filename
    # pybullet reads textures as RGB files.
    if not cv2.imwrite(str(path), image_bgr):
        raise OSError(f"could not write texture {path}")
    return world.client.loadTexture(str(path))


def quarter_turn_residual(turn_rad: float) -> tuple[int, float]:
    """Split a turn of the tower into whole quarter turns (0-3) and the residual angle.

    A quarter-turned square tower shows the camera another of its faces in the very place the
    front face stood; the residual (within +-45 degrees) turns that face about the vertical.
    """
    quarters = round(turn_rad / (math.pi / 2.0))
    return quarters % 4, float(turn_rad - quarters * math.pi / 2.0)


def face_corners_world(
    world: JengaWorld,
    face_levels: int | None = None,
    *,
    turn_rad: float = 0.0,
    bottom_level: int = 0,
) -> np.ndarray:
    """The corners of the face in front of the camera: BL, BR, TR, TL (bottom-left first).

    The top is the top of level ``face_levels - 1`` as it stands now (the mean top of that
    level's blocks), so the face homography matches the real, dispersed tower.

    Parameters
    ----------
    world : JengaWorld
        The world.
    face_levels : int, optional
        The level whose top is the face's top, plus one; the tower's height by default.
    turn_rad : float
        How far the tower has been turned about the vertical (a turntable's angle). The face
        in front is the tower face nearest to facing the camera (-y); its corners are the
        unturned front face's turned by the residual from the nearest quarter turn, since
        the tower's footprint is square (to the 0.1 mm of lateral clearance).
    bottom_level : int
        The face starts on top of level ``bottom_level - 1`` (its mean top), at the table for
        0, and ``-bottom_level`` block heights below the table for a negative one. A view
        turned by an odd number of quarter turns shows its level 0's long side, so a face
        whose lowest level must show block ends starts one level up or down there.
    """
    spec = world.spec
    levels = world.levels if face_levels is None else face_levels
    z_top = _level_top_z(world, levels - 1)
    # Below the table a face can only be nominal: so many block heights down.
    z_bottom = (
        _level_top_z(world, bottom_level - 1)
        if bottom_level > 0
        else bottom_level * spec.block_height_m
    )
    half = spec.face_width_m / 2.0
    y = spec.front_face_y_m
    corners = np.array(
        [[-half, y, z_bottom], [half, y, z_bottom], [half, y, z_top], [-half, y, z_top]]
    )
    _, residual = quarter_turn_residual(turn_rad)
    return corners @ rotate_z(residual).T


def _level_top_z(world: JengaWorld, level: int) -> float:
    """The mean top of a level's present blocks (nominal where none is present)."""
    tops = []
    for name in world.present:
        lv, _ = parse_block_name(name)
        if lv == level:
            pos, _ = world.block_pose(name)
            tops.append(pos[2] + world.placements[name].dims.height_m / 2.0)
    return float(np.mean(tops)) if tops else (level + 1) * world.spec.block_height_m


def render_frame(
    world: JengaWorld,
    camera: Camera,
    look: SceneLook,
    *,
    rng: np.random.Generator,
    face: str | None = None,
    turn_rad: float = 0.0,
    bottom_level: int = 0,
    truth: bool = True,
) -> Frame:
    """Render one frame of ``world`` through ``camera`` with ``look`` and compute its truth.

    Parameters
    ----------
    world : JengaWorld
        A world built with ``visual=True`` whose looks were set with :func:`apply_look`.
    camera : Camera
        The camera.
    look : SceneLook
        Light and sensor settings (textures must already be applied).
    rng : numpy.random.Generator
        Draws the sensor noise.
    face : {"front", "top"}, optional
        Which block faces the truth describes; ``"top"`` for an overhead camera, ``"front"``
        otherwise (the default follows the camera's name).
    turn_rad : float
        How far the tower stands turned (a turntable's angle): the face corners are those of
        the tower face in front of the camera (see :func:`face_corners_world`).
    bottom_level : int
        The lowest level of the face the corners span (see :func:`face_corners_world`);
        :attr:`Frame.face_levels` counts the levels from there to the top.
    truth : bool
        Compute the per-block truth (``truth["blocks"]``: a second, occluder-free render when
        the world has occluders, and a mask per block). Without it ``truth`` has only the
        occupancy, which is all a perception that scores itself needs.
    """
    w, h = camera.size
    _, _, rgba, depth_buf, seg = world.client.getCameraImage(
        w,
        h,
        viewMatrix=camera.view_matrix(),
        projectionMatrix=camera.projection_matrix(),
        lightDirection=list(look.light_direction),
        lightColor=list(look.light_color),
        lightDistance=2.0,
        shadow=1 if look.shadows else 0,
        lightAmbientCoeff=look.ambient,
        lightDiffuseCoeff=look.diffuse,
        lightSpecularCoeff=look.specular,
        renderer=pybullet.ER_TINY_RENDERER,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]
    clean = np.ascontiguousarray(rgb[:, :, ::-1])
    image = apply_sensor(clean, noise_sd=look.noise_sd, blur_sigma_px=look.blur_sigma_px, rng=rng)
    near, far = camera.config.near_m, camera.config.far_m
    d = np.asarray(depth_buf, dtype=np.float64).reshape(h, w)
    depth = (far * near / (far - (far - near) * d)).astype(np.float32)
    labels = _labels(world, np.asarray(seg).reshape(h, w))
    face = face or ("top" if camera.config.name == "overhead" else "front")
    corners_world = face_corners_world(world, turn_rad=turn_rad, bottom_level=bottom_level)
    corners = camera.project(corners_world)
    _, residual = quarter_turn_residual(turn_rad)
    # Sizes in the face's own plane: the residual turn undone.
    in_plane = corners_world @ rotate_z(residual)
    z_bottom, z_top = float(corners_world[0, 2]), float(corners_world[2, 2])
    face_size = (float(in_plane[1, 0] - in_plane[0, 0]), z_top - z_bottom)
    # The top of the tower's footprint (front-left, front-right, back-right, back-left): where
    # an overhead camera sees the tower.
    half = world.spec.face_width_m / 2
    top = np.array(
        [[-half, -half, z_top], [half, -half, z_top], [half, half, z_top], [-half, half, z_top]]
    )
    top = top @ rotate_z(residual).T
    top_px = camera.project(top)
    truth_dict: dict = {"occupancy": occupancy_of(world)}
    if truth:
        # Which faces the tower itself hides must not depend on the occluder: with one in the
        # scene, the labels are rendered once more without it (segmentation only, no shadows).
        unoccluded = _labels_without_occluders(world, camera) if world.occluder_ids else labels
        truth_dict["blocks"] = block_truth(
            world,
            camera,
            labels,
            face=face,
            unoccluded=unoccluded,
            turn_rad=turn_rad,
            v0_m=z_bottom if face == "front" else 0.0,
        )
    levels = world.levels - bottom_level
    return Frame(image, depth, labels, camera, truth_dict, corners, levels, face_size, top_px)


def _labels(world: JengaWorld, seg: np.ndarray) -> np.ndarray:
    """Map pybullet body ids (-1 for nothing) to frame labels through a lookup table."""
    ids = [*world.block_ids.values(), *world.scene_ids.values(), *world.occluder_ids.values()]
    # Sized for every id in the image, so a body nobody registered reads as nothing rather
    # than as whichever registered body had the largest id.
    lut = np.full(max(*ids, int(seg.max())) + 2, LABEL_NONE, np.int16)
    for body in world.scene_ids.values():
        lut[body + 1] = LABEL_SCENE
    for body in world.occluder_ids.values():
        lut[body + 1] = LABEL_OCCLUDER
    for name, body in world.block_ids.items():
        lut[body + 1] = block_label(name)
    return lut[seg.astype(np.int64) + 1]


def _labels_without_occluders(world: JengaWorld, camera: Camera) -> np.ndarray:
    c = world.client
    saved = {b: c.getBasePositionAndOrientation(b) for b in world.occluder_ids.values()}
    for i, b in enumerate(saved):
        c.resetBasePositionAndOrientation(b, [50.0 + i, 50.0, -50.0], [0, 0, 0, 1])
    try:
        w, h = camera.size
        seg = c.getCameraImage(
            w,
            h,
            viewMatrix=camera.view_matrix(),
            projectionMatrix=camera.projection_matrix(),
            shadow=0,
            renderer=pybullet.ER_TINY_RENDERER,
        )[4]
    finally:
        for b, (pos, orn) in saved.items():
            c.resetBasePositionAndOrientation(b, pos, orn)
    return _labels(world, np.asarray(seg).reshape(h, w))


def occupancy_of(world: JengaWorld) -> list[list[int]]:
    """The true occupancy matrix, ``occupancy[level][slot]``."""
    return [
        [1 if block_name(level, slot) in world.present else 0 for slot in range(SLOTS)]
        for level in range(world.levels)
    ]


def _block_rotation(quat: np.ndarray) -> np.ndarray:
    return np.asarray(pybullet.getMatrixFromQuaternion(quat.tolist())).reshape(3, 3)


def block_face_world(world: JengaWorld, name: str, face: str) -> tuple[np.ndarray, str]:
    """The 3D corners of a block's face that looks toward ``face`` ("front": -y, "top": +z).

    Returns the corners ordered bottom-left, bottom-right, top-right, top-left as the front
    camera sees them (for "top": front-left, front-right, back-right, back-left), and the
    name of the face in the block's own frame.
    """
    pos, quat = world.block_pose(name)
    rot = _block_rotation(quat)
    want = np.array([0.0, -1.0, 0.0]) if face == "front" else np.array([0.0, 0.0, 1.0])
    local = max(_FACE_NORMALS, key=lambda k: float(rot @ _FACE_NORMALS[k] @ want))
    n = _FACE_NORMALS[local]
    half = np.asarray(world.placements[name].dims.half_extents_m)
    axes = [i for i in range(3) if n[i] == 0]
    pts = []
    for sa in (-1, 1):
        for sb in (-1, 1):
            p = n * half
            p = p.copy()
            p[axes[0]] = sa * half[axes[0]]
            p[axes[1]] = sb * half[axes[1]]
            pts.append(rot @ p + pos)
    pts = np.array(pts)
    # Order in the face's own plane coordinates: (x, z) for the front face, (x, y) for the
    # top. Counter-clockwise from the corner nearest bottom-left, by angle about the centre,
    # which stays defined for a block that has fallen and turned.
    plane = pts[:, [0, 2 if face == "front" else 1]]
    rel = plane - plane.mean(axis=0)
    angles = np.arctan2(rel[:, 1], rel[:, 0])
    order = np.argsort(angles)
    start = int(np.argmin(np.abs(np.angle(np.exp(1j * (angles[order] + 0.75 * np.pi))))))
    return pts[np.roll(order, -start)], local


def block_truth(
    world: JengaWorld,
    camera: Camera,
    labels: np.ndarray,
    *,
    face: str,
    unoccluded: np.ndarray | None = None,
    turn_rad: float = 0.0,
    v0_m: float = 0.0,
) -> list[dict]:
    """Truth for every block face that shows, or that only an occluder hides.

    The visible fraction is the share of the face's projected area (less a one-pixel rim,
    where pixels straddle edges) whose pixels show that block; the occluded fraction the
    share that shows an occluder instead. A face hidden by other blocks is left out.
    ``unoccluded`` are the labels of the same view without occluders, which tell a face
    the tower hides from one only an occluder covers.

    For a turned tower (``turn_rad``, see :func:`face_corners_world`) the face coordinates
    are those of the face in front of the camera, ``v`` from ``v0_m`` up (the bottom of that
    face); names, levels and slots stay the blocks' own (the tower frame's).
    """
    _, residual = quarter_turn_residual(turn_rad)
    # World to the frame of the face in front: the residual turn undone.
    unturn = rotate_z(residual)
    unoccluded = labels if unoccluded is None else unoccluded
    spec = world.spec
    h, w = labels.shape
    out = []
    kernel = np.ones((3, 3), np.uint8)
    for name in sorted(world.present, key=block_label):
        corners3d, _ = block_face_world(world, name, face)
        try:
            px = camera.project(corners3d)
        except ValueError:
            continue
        if (
            np.all(px[:, 0] < 0)
            or np.all(px[:, 0] >= w)
            or np.all(px[:, 1] < 0)
            or np.all(px[:, 1] >= h)
        ):
            continue
        # Rasterize in the face's bounding box only: 54 full-frame masks would dominate.
        x0, y0 = np.maximum(np.floor(px.min(axis=0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(px.max(axis=0)).astype(int) + 3, [w, h])
        if x1 <= x0 or y1 <= y0:
            continue
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        local = np.round((px - [x0, y0]) * 16).astype(np.int32)
        cv2.fillConvexPoly(mask, local, 1, lineType=cv2.LINE_8, shift=4)
        inner = cv2.erode(mask, kernel)
        area = int(inner.sum())
        if area == 0:
            continue
        window = labels[y0:y1, x0:x1]
        mine = inner.astype(bool) & (unoccluded[y0:y1, x0:x1] == block_label(name))
        if not mine.any():
            continue  # hidden by the tower itself (or outside the image)
        seen = int(np.count_nonzero(inner & (window == block_label(name))))
        covered = int(np.count_nonzero(mine & (window == LABEL_OCCLUDER)))
        fraction = seen / area
        level, slot = parse_block_name(name)
        centre = corners3d.mean(axis=0) @ unturn
        if face == "front":
            centre_mm = [(centre[0] + spec.face_width_m / 2) * 1000, (centre[2] - v0_m) * 1000]
            recess_mm = (centre[1] - spec.front_face_y_m) * 1000
        else:
            centre_mm = [
                (centre[0] + spec.face_width_m / 2) * 1000,
                (centre[1] - spec.front_face_y_m) * 1000,
            ]
            recess_mm = (spec.nominal_height_m - centre[2]) * 1000
        out.append(
            {
                "name": name,
                "level": level,
                "slot": slot,
                "face": face,
                "center_face_mm": [round(v, 4) for v in centre_mm],
                "corners_px": np.round(px, 3).tolist(),
                "visible_fraction": round(fraction, 4),
                "occluded_fraction": round(covered / area, 4),
                "recess_mm": round(recess_mm, 4),
            }
        )
    return out
