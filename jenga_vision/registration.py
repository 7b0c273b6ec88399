"""Face registration: find the tower's face where it is, not where its corners say it is.

The face corners a frame comes with are a prior: a robot computes them from its calibrated
camera, its turntable's encoder and the nominal tower, and a person clicks them by hand. A
tower that has crept on its base, or one that was never centred on it, stands a few millimetres
aside from them, and then every cell of the face is tested a few millimetres off its block: at
4 mm, the end of a side block that lies partly outside its cell reads as a hole (measured: a
23-level tower moved 4 / 6 mm sideways read 2 / 8 of its 69 cells wrong; its blocks drift about
0.1 mm per attempt in simulated play, and 6 mm after 60 attempts).

The registration reads the face's vertical block boundaries: on a level that shows block ends
(even face levels) at 0, 1/3, 2/3 and the whole of the face's width, on a level that shows a
block's long side at its two ends. It rectifies a strip wider than the face by the search range,
sums the horizontal gradient along each level's middle rows, and finds the sideways shift of the
face at which the expected boundaries collect the most gradient. The shift is searched within
``search_mm`` (less than a third of the width, so the ends' period cannot alias) and refined to
a fraction of a pixel. It is one shift for the whole face: what moves in a tower is everything
above the level that slid, and a per-level fit on a level with holes has too little to go on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from jenga_vision.errors import JengaError
from jenga_vision.homography import FaceFrame, face_homography, face_to_image, rectify_face

__all__ = ["RegisterConfig", "face_level_shifts_mm", "face_shift_mm", "shift_face_corners"]


@dataclass(frozen=True)
class RegisterConfig:
    """Settings of the face registration.

    Parameters
    ----------
    search_mm : float
        The largest sideways shift looked for (mm); 0 turns registration off (the corners are
        taken as they are).
    mm_per_px : float
        Scale of the strip the boundaries are read on.
    band : float
        Share of each level's height read (its middle; the joints between levels are left out).
    """

    search_mm: float = 0.0
    mm_per_px: float = 0.5
    band: float = 0.6

    def __post_init__(self) -> None:
        if not (math.isfinite(self.search_mm) and 0.0 <= self.search_mm <= 20.0):
            raise JengaError(f"search_mm must be in [0, 20], got {self.search_mm!r}")
        if not (math.isfinite(self.mm_per_px) and 0.1 <= self.mm_per_px <= 2.0):
            raise JengaError(f"mm_per_px must be in [0.1, 2], got {self.mm_per_px!r}")
        if not (math.isfinite(self.band) and 0.1 <= self.band <= 1.0):
            raise JengaError(f"band must be in [0.1, 1], got {self.band!r}")


def _level_scores(
    image: np.ndarray,
    corners_px: np.ndarray,
    face: FaceFrame,
    *,
    search_mm: float,
    mm_per_px: float,
    band: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``(shifts_px, scores)``: each face level's boundary gradient at each shift, (L, n)."""
    strip = FaceFrame(
        face.width_mm, face.height_mm, face.levels, mm_per_px=mm_per_px, margin_mm=search_mm + 2.0
    )
    h_img, w_img = image.shape[:2]
    H = face_homography(corners_px, strip, image_size=(w_img, h_img))
    rect = rectify_face(image, H, strip, interpolation=cv2.INTER_AREA)
    gray = rect if rect.ndim == 2 else cv2.cvtColor(rect, cv2.COLOR_BGR2GRAY)
    gray = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    gx = np.abs(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3))

    w, lh = face.width_mm, face.level_height_mm
    max_shift = math.floor(search_mm / mm_per_px)
    shifts = np.arange(-max_shift, max_shift + 1)
    scores = np.zeros((face.levels, len(shifts)))
    for level in range(face.levels):
        v_mid = (level + 0.5) * lh
        v0, v1 = v_mid - 0.5 * band * lh, v_mid + 0.5 * band * lh
        y0 = max(0, int(np.rint(strip.mm_to_px(np.array([0.0, v1]))[1])))
        y1 = max(0, int(np.rint(strip.mm_to_px(np.array([0.0, v0]))[1])) + 1)
        if y1 <= y0:
            continue
        profile = gx[y0:y1].mean(axis=0)
        bounds = (0.0, w / 3.0, 2.0 * w / 3.0, w) if level % 2 == 0 else (0.0, w)
        for u in bounds:
            col = int(np.rint(strip.mm_to_px(np.array([u, 0.0]))[0]))
            scores[level] += profile[np.clip(col + shifts, 0, len(profile) - 1)]
    return shifts, scores


def _peak_mm(shifts: np.ndarray, score: np.ndarray, mm_per_px: float) -> float:
    """The best shift of a score curve (mm), refined between pixels by a parabola."""
    if not np.any(score > 0):
        return 0.0
    i = int(np.argmax(score))
    offset = 0.0
    if 0 < i < len(score) - 1:
        a, b, c = score[i - 1], score[i], score[i + 1]
        den = a - 2.0 * b + c
        if den < 0:
            offset = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
    return float((shifts[i] + offset) * mm_per_px)


def face_shift_mm(
    image: np.ndarray,
    corners_px: np.ndarray,
    face: FaceFrame,
    *,
    search_mm: float = 8.0,
    mm_per_px: float = 0.5,
    band: float = 0.6,
) -> float:
    """How far the face stands to the right (mm, along its width) of where its corners put it.

    Parameters
    ----------
    image : numpy.ndarray
        The frame, BGR or grayscale, uint8.
    corners_px : array_like, shape (4, 2)
        The face's corners in the image (bottom-left, bottom-right, top-right, top-left).
    face : FaceFrame
        The face's size and levels (its scale and margin are not used).
    search_mm, mm_per_px, band : float
        See :class:`RegisterConfig`.

    Returns
    -------
    float
        The shift in mm (positive: the tower stands to the right of the corners' face); 0 when
        the image shows no boundary at all.
    """
    if search_mm <= 0:
        return 0.0
    shifts, scores = _level_scores(
        image, corners_px, face, search_mm=search_mm, mm_per_px=mm_per_px, band=band
    )
    return _peak_mm(shifts, scores.sum(axis=0), mm_per_px)


def face_level_shifts_mm(
    image: np.ndarray,
    corners_px: np.ndarray,
    face: FaceFrame,
    *,
    search_mm: float = 8.0,
    mm_per_px: float = 0.5,
    band: float = 0.6,
    min_step_mm: float = 2.0,
    min_preference: float = 1.2,
) -> np.ndarray:
    """Each face level's sideways shift (mm): one for the face, or one below a slide and one above.

    A tower slides as two pieces: the levels above the interface that slid and the ones below
    (in play, everything above level 0: the bottom interface carries the whole tower). The face
    is split at the level of its lower half where two shifts explain the boundaries best, if
    each piece prefers its own shift to the other's by ``min_preference`` (summed gradient)
    and the shifts differ by ``min_step_mm``; otherwise every level gets
    :func:`face_shift_mm`'s shift. (Splits higher up were spurious: an incomplete top level,
    whose boundaries are not the full level's, preferred a shift of its own.)

    Parameters
    ----------
    image, corners_px, face, search_mm, mm_per_px, band
        As for :func:`face_shift_mm`.
    min_step_mm, min_preference : float
        How different the two pieces' shifts must be, and how clearly each must prefer its own.

    Returns
    -------
    numpy.ndarray
        ``(face.levels,)``: each face level's shift in mm.
    """
    if search_mm <= 0:
        return np.zeros(face.levels)
    shifts, scores = _level_scores(
        image, corners_px, face, search_mm=search_mm, mm_per_px=mm_per_px, band=band
    )
    out = np.full(face.levels, _peak_mm(shifts, scores.sum(axis=0), mm_per_px))
    below = np.cumsum(scores, axis=0)
    best = None
    for split in range(1, face.levels // 2 + 1):
        low, high = below[split - 1], below[-1] - below[split - 1]
        i, j = int(np.argmax(low)), int(np.argmax(high))
        if abs(shifts[i] - shifts[j]) * mm_per_px < min_step_mm:
            continue
        if low[i] < min_preference * low[j] or high[j] < min_preference * high[i]:
            continue
        total = low[i] + high[j]
        if best is None or total > best[0]:
            best = (total, split, low, high)
    if best is not None:
        _, split, low, high = best
        out[:split] = _peak_mm(shifts, low, mm_per_px)
        out[split:] = _peak_mm(shifts, high, mm_per_px)
    return out


def shift_face_corners(corners_px: np.ndarray, face: FaceFrame, shift_mm: float) -> np.ndarray:
    """The image corners of the face moved ``shift_mm`` along its width (on its plane)."""
    pts = np.asarray(corners_px, dtype=np.float64)
    if shift_mm == 0.0:
        return pts.copy()
    H = face_homography(pts, face)
    return face_to_image(H, face, face.corners_mm() + np.array([shift_mm, 0.0]))
