"""Stage 1: the face homography, from image pixels to a fronto-parallel image of the front face.

Wang et al. (2009, III-B) transform the camera image "using planar homography so that one tower
side appears from the manipulator's reference frame", and then read positions off it with a
constant ratio of pixels to real units. Here that ratio is explicit: the rectified face image
has ``mm_per_px`` millimetres per pixel and a margin of ``margin_mm`` around the face, so that
the face's outer edges and a strip of what lies beside the tower are in view.

Coordinates
-----------
Face coordinates ``(u, v)`` in mm: u to the right from the tower's left edge as the front camera
sees it, v up from the table (DESIGN.md). Rectified pixels ``(x, y)``: x right, y down, with
pixel centres on integers, so ``x = (u + margin) / s`` and ``y = (height + margin - v) / s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from jenga_vision.errors import JengaError
from jenga_vision.tower import TowerSpec

__all__ = [
    "DegenerateCornersError",
    "FaceFrame",
    "FaceRectifier",
    "RectifyConfig",
    "check_face_corners",
    "face_frame_for",
    "face_homography",
    "face_to_image",
    "image_to_face",
    "rectify_face",
]


class DegenerateCornersError(JengaError):
    """Face corners that cannot define a face homography (collinear, crossed, off the image)."""


@dataclass(frozen=True)
class FaceFrame:
    """The geometry of one rectified face image.

    Parameters
    ----------
    width_mm, height_mm : float
        The size the face corners span (``face_size_mm`` of a manifest frame).
    levels : int
        Levels between the bottom and top corners (``face_levels``).
    mm_per_px : float
        Scale of the rectified image (the paper's "cm / pixels").
    margin_mm : float
        Border shown around the face on every side.
    """

    width_mm: float
    height_mm: float
    levels: int
    mm_per_px: float = 0.5
    margin_mm: float = 5.0

    def __post_init__(self) -> None:
        for name in ("width_mm", "height_mm", "mm_per_px"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise JengaError(f"{name} must be a positive number, got {value!r}")
        if not (math.isfinite(self.margin_mm) and self.margin_mm >= 0):
            raise JengaError(f"margin_mm must be >= 0, got {self.margin_mm!r}")
        if isinstance(self.levels, bool) or not isinstance(self.levels, int) or self.levels < 1:
            raise JengaError(f"levels must be a positive integer, got {self.levels!r}")

    @property
    def level_height_mm(self) -> float:
        """Height of one level on this face (the corners' height over the levels)."""
        return self.height_mm / self.levels

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the rectified image in pixels."""
        s = self.mm_per_px
        w = math.ceil((self.width_mm + 2 * self.margin_mm) / s) + 1
        h = math.ceil((self.height_mm + 2 * self.margin_mm) / s) + 1
        return w, h

    def mm_to_px(self, uv_mm: np.ndarray) -> np.ndarray:
        """Face mm ``(..., 2)`` to rectified pixels ``(..., 2)``."""
        uv = np.asarray(uv_mm, dtype=np.float64)
        s, m = self.mm_per_px, self.margin_mm
        out = np.empty_like(uv)
        out[..., 0] = (uv[..., 0] + m) / s
        out[..., 1] = (self.height_mm + m - uv[..., 1]) / s
        return out

    def px_to_mm(self, xy_px: np.ndarray) -> np.ndarray:
        """Rectified pixels ``(..., 2)`` to face mm ``(..., 2)``."""
        xy = np.asarray(xy_px, dtype=np.float64)
        s, m = self.mm_per_px, self.margin_mm
        out = np.empty_like(xy)
        out[..., 0] = xy[..., 0] * s - m
        out[..., 1] = self.height_mm + m - xy[..., 1] * s
        return out

    def corners_mm(self) -> np.ndarray:
        """The face's corners (BL, BR, TR, TL) in face mm, shape (4, 2)."""
        w, h = self.width_mm, self.height_mm
        return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])

    def corners_px(self) -> np.ndarray:
        """The face's corners (BL, BR, TR, TL) in rectified pixels, shape (4, 2)."""
        return self.mm_to_px(self.corners_mm())


def face_frame_for(
    frame: dict,
    *,
    spec: TowerSpec | None = None,
    mm_per_px: float = 0.5,
    margin_mm: float = 5.0,
) -> FaceFrame:
    """The :class:`FaceFrame` of a manifest frame.

    Uses ``face_size_mm`` where the frame has it; a real photo without it falls back to the
    nominal face: ``spec.face_width_m`` wide and ``face_levels`` block heights tall.
    """
    spec = spec or TowerSpec()
    levels = frame.get("face_levels")
    if isinstance(levels, bool) or not isinstance(levels, int) or levels < 1:
        raise JengaError(f"face_levels must be a positive integer, got {levels!r}")
    size = frame.get("face_size_mm")
    if size is not None:
        if not (
            isinstance(size, list | tuple)
            and len(size) == 2
            and all(isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in size)
        ):
            raise JengaError(f"face_size_mm must be [width, height] in mm, got {size!r}")
        width, height = float(size[0]), float(size[1])
    else:
        width = spec.face_width_m * 1000.0
        height = levels * spec.block_height_m * 1000.0
    return FaceFrame(width, height, levels, mm_per_px=mm_per_px, margin_mm=margin_mm)


def check_face_corners(
    corners_px: np.ndarray,
    image_size: tuple[int, int] | None = None,
    *,
    min_area_px: float = 400.0,
    tolerance_px: float = 2.0,
) -> np.ndarray:
    """Check four face corners (BL, BR, TR, TL) and return them as a (4, 2) float array.

    Parameters
    ----------
    corners_px : array_like
        Image positions ``(x, y)`` of the face's bottom-left, bottom-right, top-right and
        top-left corners.
    image_size : (width, height), optional
        When given, every corner must lie in the image (within ``tolerance_px``).
    min_area_px : float
        Smallest quadrilateral area accepted.
    tolerance_px : float
        How far outside the image a corner may lie.

    Raises
    ------
    DegenerateCornersError
        If the corners are not finite, are collinear or crossed (not a convex quadrilateral in
        BL, BR, TR, TL order), enclose less than ``min_area_px`` or lie off the image.
    """
    try:
        pts = np.asarray(corners_px, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DegenerateCornersError(f"face corners are not numbers: {exc}") from None
    if pts.shape != (4, 2) or not np.all(np.isfinite(pts)):
        raise DegenerateCornersError("face corners must be four finite (x, y) points")
    # Signed area of each corner's turn; in image coordinates (y down) BL, BR, TR, TL turns
    # counter-clockwise on screen, which is a negative cross product.
    d1 = np.roll(pts, -1, axis=0) - pts
    d2 = np.roll(pts, -2, axis=0) - np.roll(pts, -1, axis=0)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    area = 0.5 * abs(
        float(np.dot(pts[:, 0], np.roll(pts[:, 1], -1)) - np.dot(pts[:, 1], np.roll(pts[:, 0], -1)))
    )
    scale = max(float(np.ptp(pts[:, 0])), float(np.ptp(pts[:, 1])), 1e-9)
    if np.any(np.abs(cross) < 1e-3 * scale * scale):
        raise DegenerateCornersError("face corners are degenerate (three of them collinear)")
    if not (np.all(cross < 0) or np.all(cross > 0)):
        raise DegenerateCornersError("face corners do not form a convex quadrilateral")
    if area < min_area_px:
        raise DegenerateCornersError(
            f"face corners are degenerate (they enclose {area:.1f} px^2, fewer than "
            f"{min_area_px:.0f})"
        )
    if np.all(cross > 0):
        raise DegenerateCornersError(
            "face corners are in the wrong order (expected bottom-left, bottom-right, "
            "top-right, top-left as the image shows them)"
        )
    if image_size is not None:
        w, h = image_size
        t = tolerance_px
        outside = (
            (pts[:, 0] < -t - 0.5)
            | (pts[:, 0] > w - 0.5 + t)
            | (pts[:, 1] < -t - 0.5)
            | (pts[:, 1] > h - 0.5 + t)
        )
        if np.any(outside):
            i = int(np.flatnonzero(outside)[0])
            raise DegenerateCornersError(
                f"face corner {['BL', 'BR', 'TR', 'TL'][i]} at ({pts[i, 0]:.1f}, {pts[i, 1]:.1f})"
                f" lies outside the {w}x{h} image"
            )
    return pts


def face_homography(
    corners_px: np.ndarray, face: FaceFrame, *, image_size: tuple[int, int] | None = None
) -> np.ndarray:
    """The homography from image pixels to rectified-face pixels.

    Parameters
    ----------
    corners_px : array_like, shape (4, 2)
        The face's corners in the image: bottom-left, bottom-right, top-right, top-left.
    face : FaceFrame
        The rectified image's geometry.
    image_size : (width, height), optional
        The image's size, to check that the corners lie in it.

    Returns
    -------
    numpy.ndarray
        3x3 matrix ``H`` with ``[x', y', 1] ~ H @ [x, y, 1]``.

    Raises
    ------
    DegenerateCornersError
        If the corners cannot define a face (see :func:`check_face_corners`).
    """
    src = check_face_corners(corners_px, image_size)
    dst = face.corners_px()
    H = _four_point_homography(src, dst)
    if not np.all(np.isfinite(H)) or abs(np.linalg.det(H)) < 1e-12:
        raise DegenerateCornersError("face corners give a singular homography")
    return H


def _four_point_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The homography taking four points to four others, in double precision.

    (``cv2.getPerspectiveTransform`` takes float32 points, which costs 1e-5 of precision.)
    """
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i, ((x, y), (u, v)) in enumerate(zip(src, dst, strict=True)):
        a[2 * i] = [x, y, 1, 0, 0, 0, -u * x, -u * y]
        a[2 * i + 1] = [0, 0, 0, x, y, 1, -v * x, -v * y]
        b[2 * i], b[2 * i + 1] = u, v
    try:
        h = np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        raise DegenerateCornersError("face corners give a singular homography") from None
    return np.append(h, 1.0).reshape(3, 3)


def _apply(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    pts = np.asarray(xy, dtype=np.float64)
    flat = pts.reshape(-1, 2)
    q = flat @ H[:, :2].T + H[:, 2]
    return (q[:, :2] / q[:, 2:3]).reshape(pts.shape)


def image_to_face(H: np.ndarray, face: FaceFrame, xy_px: np.ndarray) -> np.ndarray:
    """Image pixels ``(..., 2)`` to face mm ``(..., 2)`` through the face homography ``H``."""
    return face.px_to_mm(_apply(H, xy_px))


def face_to_image(H: np.ndarray, face: FaceFrame, uv_mm: np.ndarray) -> np.ndarray:
    """Face mm ``(..., 2)`` to image pixels ``(..., 2)`` (the inverse of :func:`image_to_face`)."""
    return _apply(np.linalg.inv(H), face.mm_to_px(uv_mm))


def rectify_face(
    image: np.ndarray,
    H: np.ndarray,
    face: FaceFrame,
    *,
    interpolation: int = cv2.INTER_LINEAR,
) -> np.ndarray:
    """Warp an image to the fronto-parallel face image.

    Parameters
    ----------
    image : numpy.ndarray
        uint8 image, (H, W) or (H, W, C).
    H : numpy.ndarray
        Image-to-face homography from :func:`face_homography`.
    face : FaceFrame
        The rectified image's geometry.
    interpolation : int
        OpenCV interpolation flag.

    Returns
    -------
    numpy.ndarray
        The rectified face, shape ``face.size_px[::-1]`` (+ channels); pixels that fall off
        the source image are replicated from its border.
    """
    return cv2.warpPerspective(
        image, H, face.size_px, flags=interpolation, borderMode=cv2.BORDER_REPLICATE
    )


@dataclass(frozen=True)
class RectifyConfig:
    """Settings of the rectified face image.

    Parameters
    ----------
    mm_per_px : float
        Scale of the rectified face image.
    margin_mm : float
        Border around the face.
    corner_offset_px : (float, float)
        Added to ``face_corners_px`` before the homography: for corners annotated with another
        pixel convention than the image's (e.g. (0.5, 0.5) where a tool puts the origin at a
        pixel's corner rather than its centre). Zero for corners in OpenCV's convention.
    """

    mm_per_px: float = 0.5
    margin_mm: float = 5.0
    corner_offset_px: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mm_per_px) and 0.05 <= self.mm_per_px <= 5.0):
            raise JengaError(f"mm_per_px must be in [0.05, 5], got {self.mm_per_px!r}")
        if not (math.isfinite(self.margin_mm) and 0.0 <= self.margin_mm <= 50.0):
            raise JengaError(f"margin_mm must be in [0, 50], got {self.margin_mm!r}")
        off = self.corner_offset_px
        if not (len(off) == 2 and all(math.isfinite(v) and abs(v) <= 2.0 for v in off)):
            raise JengaError(f"corner_offset_px must be two numbers within +-2 px, got {off!r}")


class FaceRectifier:
    """Stage 1 as an object: holds a :class:`RectifyConfig` and rectifies frames."""

    def __init__(self, config: RectifyConfig = RectifyConfig()) -> None:
        self.config = config

    def face_frame(self, frame: dict, spec: TowerSpec | None = None) -> FaceFrame:
        """The rectified geometry of a manifest frame."""
        c = self.config
        return face_frame_for(frame, spec=spec, mm_per_px=c.mm_per_px, margin_mm=c.margin_mm)

    def __call__(
        self, image: np.ndarray, corners_px: np.ndarray, face: FaceFrame
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(rectified, H)`` for ``image`` whose face has corners ``corners_px``."""
        h, w = image.shape[:2]
        H = face_homography(self.corners(corners_px), face, image_size=(w, h))
        return rectify_face(image, H, face), H

    def corners(self, corners_px: np.ndarray) -> np.ndarray:
        """The face corners with :attr:`RectifyConfig.corner_offset_px` applied."""
        pts = check_face_corners(corners_px)
        return pts + np.asarray(self.config.corner_offset_px, dtype=np.float64)
