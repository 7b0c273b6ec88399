"""Stage 6: each block's pose on the face, and its outline in the image.

Blocks are attached to the face (Wang et al. 2009, III-B-3), so a pose is a position on the
face plane: the centre in face mm (the paper's ``world = image x cm / pixels``, here exact
through the homography) and the four image corners.

Positions come from a fit of each block's nominal rectangle to the face's edges, using what the
tower's structure says (measured on rendered sets, this beats reading the centre off each
block's own snake, whose sides latch onto wood grain where two blocks share a tone):

- *heights*: the blocks of a level share its top and bottom, so each level boundary is found
  once, as the strongest horizontal edge across the whole face width near its nominal height
  (a row profile of the vertical gradient), within ``level_search_mm``;
- *odd levels* (one long side): the block slides along its axis, so its horizontal position is
  its own, found from its two ends (a column profile of the horizontal gradient);
- *even levels* (three ends): the blocks stand a clearance apart and can slide only along
  their axis, i.e. *out of* the face plane, which shifts where their face appears by the
  parallax (depth times the camera's obliqueness) but not where the block is. Their position
  is the level's common offset: the median of the blocks' measured offsets and zero.

:func:`outline_quads` turns a refined snake into a measured quadrilateral (lines fitted to its
four sides, their rounded ends left out), which the occlusion tests judge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from jenga_vision.errors import JengaError
from jenga_vision.filters import gaussian
from jenga_vision.homography import FaceFrame
from jenga_vision.layout import FaceCells

__all__ = [
    "PoseConfig",
    "PoseEstimator",
    "StructureFit",
    "column_offsets_mm",
    "edge_profiles",
    "fit_positions",
    "level_boundaries_mm",
    "outline_quads",
]


@dataclass(frozen=True)
class PoseConfig:
    """Settings of the pose fit.

    Parameters
    ----------
    blur_sigma_mm : float
        Gaussian blur before the gradients.
    level_search_mm : float
        How far a level boundary may lie from its nominal height.
    column_search_mm : float
        How far a block's ends may lie from their nominal place.
    margin : float
        Share of a side left out at either end when profiling it.
    trim : float
        Share of each snake side's points left out at either end (rounded corners).
    """

    blur_sigma_mm: float = 0.4
    level_search_mm: float = 1.0
    column_search_mm: float = 4.0
    margin: float = 0.15
    trim: float = 0.2

    def __post_init__(self) -> None:
        for name in ("blur_sigma_mm", "level_search_mm", "column_search_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise JengaError(f"{name} must be >= 0, got {value!r}")
        if not (0 <= self.margin < 0.5 and 0 <= self.trim < 0.5):
            raise JengaError("margin and trim must be in [0, 0.5)")


@dataclass(frozen=True, eq=False)
class StructureFit:
    """Fitted positions of a batch of blocks.

    Attributes
    ----------
    center_mm : numpy.ndarray, shape (B, 2)
        Where each block is: centre in face mm.
    rect_px : numpy.ndarray, shape (B, 4)
        ``(x0, y0, x1, y1)`` where each block's face appears in the rectified image.
    level_offset_mm : numpy.ndarray, shape (levels + 1,)
        Fitted offset of each level boundary from its nominal height.
    """

    center_mm: np.ndarray
    rect_px: np.ndarray
    level_offset_mm: np.ndarray


def edge_profiles(face_gray: np.ndarray, *, sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Absolute horizontal and vertical gradients of the blurred face, float32."""
    g = face_gray.astype(np.float32)
    if sigma_px > 0:
        g = gaussian(g, sigma_px)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    return np.abs(gx, out=gx), np.abs(gy, out=gy)


def _interp(profile: np.ndarray, pos: np.ndarray) -> np.ndarray:
    n = profile.shape[-1]
    p0 = np.clip(np.floor(pos).astype(np.int64), 0, n - 2)
    f = np.clip(pos - p0, 0.0, 1.0)
    return profile[..., p0] * (1 - f) + profile[..., p0 + 1] * f


def level_boundaries_mm(
    gy_abs: np.ndarray, face: FaceFrame, cells: FaceCells, *, search_mm: float = 1.0
) -> np.ndarray:
    """Offsets (mm, v up) of each level boundary, ``levels + 1`` of them, bottom first.

    Each is the strongest horizontal edge across the face (a row profile of ``|d/dy|`` over
    the face's width) within ``search_mm`` of its nominal height, to a quarter pixel.
    """
    s = face.mm_per_px
    w = gy_abs.shape[1]
    ends = face.mm_to_px(np.array([[0.03 * cells.width_mm, 0], [0.97 * cells.width_mm, 0]]))
    xa = int(np.clip(round(ends[0, 0]), 0, w - 1))
    xb = int(np.clip(round(ends[1, 0]), xa + 1, w))
    prof = gy_abs[:, xa:xb].mean(axis=1)
    v = np.arange(cells.levels + 1) * cells.height_mm
    y = face.mm_to_px(np.column_stack([np.zeros_like(v), v]))[:, 1]
    steps = np.arange(-search_mm / s, search_mm / s + 1e-9, 0.25)
    if len(steps) <= 1:
        return np.zeros(len(v))
    values = _interp(prof, y[:, None] + steps[None, :])
    return -steps[np.argmax(values, axis=1)] * s


def column_offsets_mm(
    gx_abs: np.ndarray,
    face: FaceFrame,
    rects_px: np.ndarray,
    *,
    search_mm: float = 4.0,
    margin: float = 0.15,
) -> np.ndarray:
    """Horizontal offsets (mm) that put each rectangle's two vertical sides on edges.

    For each rectangle, the column profiles of ``|d/dx|`` over its rows (less ``margin`` at
    either end) at its left and right sides are summed for every shift within ``search_mm``
    (quarter-pixel steps); the best shift wins.
    """
    r = np.asarray(rects_px, dtype=np.float64)
    if len(r) == 0:
        return np.zeros(0)
    s = face.mm_per_px
    h, w = gx_abs.shape
    cum = np.empty((h + 1, w))
    cum[0] = 0.0
    np.cumsum(gx_abs, axis=0, dtype=np.float64, out=cum[1:])
    height = r[:, 3] - r[:, 1]
    ya = np.clip(np.rint(r[:, 1] + margin * height).astype(np.int64), 0, h)
    yb = np.clip(np.rint(r[:, 3] - margin * height).astype(np.int64), 0, h)
    yb = np.maximum(yb, np.minimum(ya + 1, h))
    steps = np.arange(-search_mm / s, search_mm / s + 1e-9, 0.25)

    def profile(x: np.ndarray) -> np.ndarray:
        x0 = np.clip(np.floor(x).astype(np.int64), 0, w - 2)
        f = np.clip(x - x0, 0.0, 1.0)
        rows = np.maximum(yb - ya, 1)[:, None]

        def col(xi: np.ndarray) -> np.ndarray:
            return (cum[yb[:, None], xi] - cum[ya[:, None], xi]) / rows

        return col(x0) * (1 - f) + col(x0 + 1) * f

    score = profile(r[:, 0:1] + steps) + profile(r[:, 2:3] + steps)
    return steps[np.argmax(score, axis=1)] * s


def fit_positions(
    face_gray: np.ndarray,
    face: FaceFrame,
    cells: FaceCells,
    on_face: np.ndarray,
    *,
    blur_sigma_mm: float = 0.4,
    level_search_mm: float = 1.0,
    column_search_mm: float = 4.0,
    margin: float = 0.15,
) -> StructureFit:
    """Fit the blocks in cells ``on_face`` to the face's edges (see the module docstring).

    Parameters
    ----------
    face_gray : numpy.ndarray
        The rectified face, grayscale.
    face : FaceFrame
        Its geometry.
    cells : FaceCells
        The face's cells.
    on_face : numpy.ndarray of int
        Indices of the cells holding a block on the face plane.
    blur_sigma_mm, level_search_mm, column_search_mm, margin
        As in :class:`PoseConfig`.

    Returns
    -------
    StructureFit
    """
    idx = np.asarray(on_face, dtype=np.int64)
    s = face.mm_per_px
    gx, gy = edge_profiles(face_gray, sigma_px=blur_sigma_mm / s)
    dv = level_boundaries_mm(gy, face, cells, search_mm=level_search_mm)
    rects_mm = cells.rect_mm[idx].copy()
    lv = cells.level[idx]
    rects_mm[:, 1] += dv[lv]
    rects_mm[:, 3] += dv[lv + 1]
    tl = face.mm_to_px(rects_mm[:, [0, 3]])
    br = face.mm_to_px(rects_mm[:, [2, 1]])
    rect_px = np.column_stack([tl, br])
    du = column_offsets_mm(gx, face, rect_px, search_mm=column_search_mm, margin=margin)
    structural = du.copy()
    even = lv % 2 == 0
    for level in np.unique(lv[even]):
        sel = lv == level
        structural[sel] = np.median(np.concatenate([[0.0], du[sel]]))
    centre = np.column_stack(
        [
            (rects_mm[:, 0] + rects_mm[:, 2]) / 2 + structural,
            (rects_mm[:, 1] + rects_mm[:, 3]) / 2,
        ]
    )
    rect_px = rect_px + np.column_stack([du / s, np.zeros_like(du), du / s, np.zeros_like(du)])
    return StructureFit(centre, rect_px, dv)


def outline_quads(snakes_xy: np.ndarray, side: np.ndarray, *, trim: float = 0.2) -> np.ndarray:
    """Measured corners (BL, BR, TR, TL) of refined rectangle snakes, shape (B, 4, 2).

    In the rectified face a block is an axis-aligned rectangle; its measured outline is the
    rectangle through the median position of each of its four sides (the median ignores the
    few points that latch onto wood grain; the ends of each side, ``trim``, which the snake's
    internal energy rounds, are left out).
    """
    s = np.asarray(snakes_xy, dtype=np.float64)
    if len(s) == 0:
        return np.zeros((0, 4, 2))
    k = int(np.sum(side == 0))
    lo = math.floor(trim * k)
    hi = max(lo + 1, k - lo)
    pos = []
    for sd in range(4):
        pts = s[:, side == sd][:, lo:hi]
        pos.append(np.median(pts[..., 1] if sd in (0, 2) else pts[..., 0], axis=1))
    bottom, right, top, left = pos
    return np.stack(
        [
            np.column_stack([left, bottom]),
            np.column_stack([right, bottom]),
            np.column_stack([right, top]),
            np.column_stack([left, top]),
        ],
        axis=1,
    )


class PoseEstimator:
    """Stage 6 as an object: holds a :class:`PoseConfig`."""

    def __init__(self, config: PoseConfig = PoseConfig()) -> None:
        self.config = config

    def fit(
        self, face_gray: np.ndarray, face: FaceFrame, cells: FaceCells, on_face: np.ndarray
    ) -> StructureFit:
        """Run :func:`fit_positions` with this stage's config."""
        c = self.config
        return fit_positions(
            face_gray,
            face,
            cells,
            on_face,
            blur_sigma_mm=c.blur_sigma_mm,
            level_search_mm=c.level_search_mm,
            column_search_mm=c.column_search_mm,
            margin=c.margin,
        )

    def outlines(self, snakes_xy: np.ndarray, side: np.ndarray) -> np.ndarray:
        """Run :func:`outline_quads` with this stage's trim."""
        return outline_quads(snakes_xy, side, trim=self.config.trim)
