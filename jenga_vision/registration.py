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
a fraction of a pixel. A tower leans, too (a rendered one settles with its top up to 3.3 mm
aside of its bottom): :func:`register_face` finds the levels' shifts as a line up the face,
within ``max_lean_mm`` of lean, and moves the face's bottom and top edges each by its own
(:func:`shift_face_corners` with a pair). A line, not a shift per level: a level with holes
has too little to go on alone, and what moves in a tower moves together. It can also split
off the bottom levels where they slid apart (in play, everything above level 0 slides).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from jenga_vision.errors import JengaError
from jenga_vision.homography import FaceFrame, face_homography, face_to_image, rectify_face

__all__ = [
    "FaceRegistration",
    "RegisterConfig",
    "face_level_shifts_mm",
    "face_shift_mm",
    "register_face",
    "shift_face_corners",
]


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
    max_lean_mm : float
        The largest lean looked for (the top's shift less the bottom's, mm); 0: one shift.
    split : bool
        Look for a slide: levels at the bottom that stand at a shift of their own. Off by
        default: on still towers it found slides that were not there (the rendered
        development sets: 23 cells wrong with it, 14 without), while the robot's towers do
        slide on their bottom level, and its perception turns it on.
    """

    search_mm: float = 8.0
    mm_per_px: float = 0.5
    band: float = 0.6
    max_lean_mm: float = 6.0
    split: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.search_mm) and 0.0 <= self.search_mm <= 20.0):
            raise JengaError(f"search_mm must be in [0, 20], got {self.search_mm!r}")
        if not (math.isfinite(self.mm_per_px) and 0.1 <= self.mm_per_px <= 2.0):
            raise JengaError(f"mm_per_px must be in [0.1, 2], got {self.mm_per_px!r}")
        if not (math.isfinite(self.band) and 0.1 <= self.band <= 1.0):
            raise JengaError(f"band must be in [0.1, 1], got {self.band!r}")
        if not (math.isfinite(self.max_lean_mm) and 0.0 <= self.max_lean_mm <= 20.0):
            raise JengaError(f"max_lean_mm must be in [0, 20], got {self.max_lean_mm!r}")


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
    v_mid = (np.arange(face.levels) + 0.5) * lh
    zero = np.zeros(face.levels)
    rows_top = strip.mm_to_px(np.column_stack([zero, v_mid + 0.5 * band * lh]))[:, 1]
    rows_bottom = strip.mm_to_px(np.column_stack([zero, v_mid - 0.5 * band * lh]))[:, 1]
    y0s = np.maximum(0, np.rint(rows_top).astype(np.int64))
    y1s = np.maximum(0, np.rint(rows_bottom).astype(np.int64) + 1)
    # The profile's columns at each boundary of an even (three blocks) and an odd level, at
    # every shift: one gather per level.
    last = gx.shape[1] - 1
    taps = []
    for bounds in ((0.0, w / 3.0, 2.0 * w / 3.0, w), (0.0, w)):
        b = np.asarray(bounds)
        cols = np.rint(strip.mm_to_px(np.column_stack([b, np.zeros_like(b)]))[:, 0])
        taps.append(np.clip(cols.astype(np.int64)[:, None] + shifts[None, :], 0, last))
    for level in range(face.levels):
        y0, y1 = int(y0s[level]), int(y1s[level])
        if y1 <= y0:
            continue
        profile = gx[y0:y1].mean(axis=0)
        scores[level] = profile[taps[level % 2]].sum(axis=0, dtype=np.float64)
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


def _line_totals(
    shifts_mm: np.ndarray,
    scores: np.ndarray,
    v: np.ndarray,
    bottoms_mm: np.ndarray,
    leans_mm: np.ndarray,
    limit_mm: float,
) -> np.ndarray:
    """Summed score of levels along the shift lines ``bottom + lean * v``, (leans, bottoms).

    ``scores`` (levels, shifts) is sampled between its shifts linearly; a line that takes any
    level beyond ``limit_mm`` gets -inf.
    """
    step = shifts_mm[1] - shifts_mm[0] if len(shifts_mm) > 1 else 1.0
    s = bottoms_mm[None, :, None] + leans_mm[:, None, None] * v[None, None, :]
    x = (s - shifts_mm[0]) / step
    i = np.clip(np.floor(x).astype(np.int64), 0, scores.shape[1] - 2)
    f = np.clip(x - i, 0.0, 1.0)
    rows = np.arange(scores.shape[0])[None, None, :]
    vals = (1.0 - f) * scores[rows, i] + f * scores[rows, i + 1]
    total = vals.sum(axis=2)
    bad = np.any(np.abs(s) > limit_mm + 1e-9, axis=2)
    return np.where(bad, -np.inf, total)


def _best_line(
    shifts_mm: np.ndarray,
    scores: np.ndarray,
    v: np.ndarray,
    limit_mm: float,
    max_lean_mm: float,
    step_mm: float,
) -> tuple[float, float, float]:
    """``(bottom_mm, lean_mm, total)`` of the best shift line through the levels' scores.

    A grid of ``step_mm``, then a second one a quarter as fine around its best.
    """
    bottoms = np.arange(-limit_mm, limit_mm + 1e-9, step_mm)
    leans = np.arange(-max_lean_mm, max_lean_mm + 1e-9, step_mm) if max_lean_mm > 0 else [0.0]
    leans = np.asarray(leans, dtype=np.float64)
    total = _line_totals(shifts_mm, scores, v, bottoms, leans, limit_mm)
    t, a = np.unravel_index(int(np.argmax(total)), total.shape)
    fine = np.arange(-1.0, 1.0 + 1e-9, 0.25) * step_mm
    b2 = bottoms[a] + fine
    l2 = leans[t] + fine if max_lean_mm > 0 else leans
    l2 = l2[np.abs(l2) <= max_lean_mm + 1e-9]
    total2 = _line_totals(shifts_mm, scores, v, b2, l2, limit_mm)
    t2, a2 = np.unravel_index(int(np.argmax(total2)), total2.shape)
    if total2[t2, a2] >= total[t, a]:
        return float(b2[a2]), float(l2[t2]), float(total2[t2, a2])
    return float(bottoms[a]), float(leans[t]), float(total[t, a])


@dataclass(frozen=True)
class FaceRegistration:
    """Where a face stands against its corners: a line of shifts, below a slide a shift of its own.

    Attributes
    ----------
    line_mm : tuple of float
        The sideways shift (mm, to the right) of the face's bottom edge and of its top edge:
        between them the shift goes linearly with height (a leaning tower).
    split : int
        The first level on the line; the levels below it (none if 0) slid apart and stand at
        ``lower_mm``.
    lower_mm : float
        The shift of the levels below ``split``.
    """

    line_mm: tuple[float, float] = (0.0, 0.0)
    split: int = 0
    lower_mm: float = 0.0

    def level_shifts_mm(self, levels: int) -> np.ndarray:
        """Each of ``levels`` face levels' shift (mm) at its middle."""
        v = (np.arange(levels) + 0.5) / levels
        out = self.line_mm[0] + (self.line_mm[1] - self.line_mm[0]) * v
        out[: self.split] = self.lower_mm
        return out


def register_face(
    image: np.ndarray,
    corners_px: np.ndarray,
    face: FaceFrame,
    *,
    search_mm: float = 8.0,
    mm_per_px: float = 0.5,
    band: float = 0.6,
    max_lean_mm: float = 0.0,
    split: bool = True,
    min_step_mm: float = 2.0,
    min_preference: float = 1.2,
) -> FaceRegistration:
    """Find the face's levels: a line of shifts up the face, or a slide below and a line above.

    A tower leans: a rendered tower settles with its top up to 3.3 mm aside of its bottom, and
    a real one stands no straighter. Its levels' shifts then lie on a line, found with its lean
    (the top's shift less the bottom's) within ``max_lean_mm``; 0 gives every level one shift.
    A tower also slides as two pieces: the levels above the interface that slid and the ones
    below (in play, everything above level 0: the bottom interface carries the whole tower).
    The face is split at the level of its lower half where a shift below and a line above
    explain the boundaries best, if each piece prefers its own fit to the other's by
    ``min_preference`` (summed gradient) and the two differ by ``min_step_mm`` at the split;
    otherwise every level lies on one line. (Splits higher up were spurious: an incomplete top
    level, whose boundaries are not the full level's, preferred a shift of its own.)

    Parameters
    ----------
    image, corners_px, face, search_mm, mm_per_px, band
        As for :func:`face_shift_mm`.
    max_lean_mm : float
        The largest lean looked for; every level's shift stays within ``search_mm``.
    split : bool
        Look for a slide (False: one line for the whole face).
    min_step_mm, min_preference : float
        How different the two pieces' fits must be, and how clearly each must prefer its own.

    Returns
    -------
    FaceRegistration
    """
    if search_mm <= 0:
        return FaceRegistration()
    shifts, scores = _level_scores(
        image, corners_px, face, search_mm=search_mm, mm_per_px=mm_per_px, band=band
    )
    if len(shifts) < 2:
        return FaceRegistration()  # a search narrower than a pixel of the strip: no room
    shifts_mm = shifts * mm_per_px
    v = (np.arange(face.levels) + 0.5) / face.levels
    if max_lean_mm > 0:
        a, lean, _ = _best_line(shifts_mm, scores, v, search_mm, max_lean_mm, mm_per_px)
        result = FaceRegistration((a, a + lean))
    else:
        one = _peak_mm(shifts, scores.sum(axis=0), mm_per_px)
        result = FaceRegistration((one, one))
    below = np.cumsum(scores, axis=0)
    best = None
    for level in range(1, face.levels // 2 + 1 if split else 1):
        low = below[level - 1]
        i = int(np.argmax(low))
        a, lean, high_total = _best_line(
            shifts_mm, scores[level:], v[level:], search_mm, max_lean_mm, mm_per_px
        )
        if abs(shifts_mm[i] - (a + lean * v[level])) < min_step_mm:
            continue
        # Each piece scored on the other's fit: the low levels on the line, the high ones at
        # the low shift.
        low_on_line = _line_totals(
            shifts_mm, scores[:level], v[:level], np.array([a]), np.array([lean]), np.inf
        )[0, 0]
        high_at_low = below[-1][i] - low[i]
        if low[i] < min_preference * low_on_line or high_total < min_preference * high_at_low:
            continue
        total = low[i] + high_total
        if best is None or total > best[0]:
            best = (total, level, low, (a, a + lean))
    if best is not None:
        _, level, low, line = best
        result = FaceRegistration(line, level, _peak_mm(shifts, low, mm_per_px))
    return result


def face_level_shifts_mm(
    image: np.ndarray, corners_px: np.ndarray, face: FaceFrame, **options
) -> np.ndarray:
    """Each face level's sideways shift (mm, at its middle), as :func:`register_face` finds it.

    ``options`` are :func:`register_face`'s keywords.
    """
    return register_face(image, corners_px, face, **options).level_shifts_mm(face.levels)


def shift_face_corners(
    corners_px: np.ndarray, face: FaceFrame, shift_mm: float | tuple[float, float]
) -> np.ndarray:
    """The image corners of the face moved ``shift_mm`` along its width (on its plane).

    ``shift_mm`` may be a pair: the bottom edge's shift and the top edge's (a leaning face).
    """
    pts = np.asarray(corners_px, dtype=np.float64)
    bottom, top = (shift_mm, shift_mm) if np.isscalar(shift_mm) else shift_mm
    if bottom == 0.0 and top == 0.0:
        return pts.copy()
    H = face_homography(pts, face)
    moved = face.corners_mm() + np.array([[bottom, 0.0], [bottom, 0.0], [top, 0.0], [top, 0.0]])
    return face_to_image(H, face, moved)
