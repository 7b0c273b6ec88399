"""How far the blocks of a tower's top moved along their length, from their end edges.

Tracked features cannot measure this. A top block's texture (its grain, its seams with its
level-mates) runs along its length, so a feature there pins a Lucas-Kanade track across the
block and lets it slide along it (the aperture problem); and a renderer that does not
anti-alias draws a seam a few degrees off the pixel grid as a staircase, whose steps slide
along the seam by the across motion over the slope. Measured on a ``combined`` game's pull
(seed 2, attempt 18, the top level slanted about 4 degrees in the overhead frame): the top
moved 0.12 mm across its blocks, the tracks followed that across, and 49 of their 50 slid
1.2-2.2 mm along, which read as a 1.7 mm movement and stopped the pull.

What does measure it is where a block ends: the top square's outline across the blocks' ends,
a long straight edge against what lies beyond the tower. Here each end of each block is
sampled on lines along the block (:func:`end_profiles`, through the region's homography, so
in millimetres on the top's plane), the lines of one end averaged into one profile (a staircase
steps at a different place on every line, and the average is a straight ramp), and the
profile's shift between two frames is found with a one-dimensional Lucas-Kanade
(:func:`profile_shift_mm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from jenga_vision.errors import JengaError
from jenga_vision.motion import TowerRegion

__all__ = [
    "EndProfiles",
    "EndSampler",
    "block_along_mm",
    "end_profiles",
    "pooled",
    "profile_shift_mm",
]


@dataclass(frozen=True)
class EndSampler:
    """Where the end profiles are sampled, as image maps for ``cv2.remap``.

    Build it with :meth:`for_top` once per reference; apply it with :func:`end_profiles`.

    Attributes
    ----------
    map_x, map_y : numpy.ndarray
        float32 (2, n_blocks, n_lines, n_samples) image coordinates of the samples: end 0 is
        the blocks' negative end, end 1 the positive; along the last axis the samples go
        outward, ``step_mm`` apart, from ``span_mm`` inside the end to ``span_mm`` beyond it.
    step_mm : float
        Sample spacing along the block.
    """

    map_x: np.ndarray
    map_y: np.ndarray
    step_mm: float

    @property
    def phases(self) -> np.ndarray:
        """(2,) how many pixel phases each end's edge takes over its lines, all blocks pooled.

        An edge on a pixel row or column moves in whole pixels (a renderer that does not
        anti-alias draws it so); one slanted across ``n`` rows or columns steps at ``n``
        places, and the average of its lines moves in ``1/n`` pixel steps. The count is the
        edge's extent across the nearer pixel axis.
        """
        mid = self.map_x.shape[-1] // 2
        out = np.zeros(2)
        for end in range(2):
            xs = self.map_x[end, :, :, mid].reshape(-1)
            ys = self.map_y[end, :, :, mid].reshape(-1)
            out[end] = min(float(np.ptp(xs)), float(np.ptp(ys)))
        return out

    @classmethod
    def for_top(
        cls,
        region: TowerRegion,
        *,
        along_axis: int,
        half_length_mm: float,
        block_centres_mm,
        block_half_width_mm: float,
        span_mm: float = 4.0,
        step_mm: float = 0.1,
        line_step_mm: float = 0.5,
    ) -> EndSampler:
        """The samples across both ends of each block of a top region.

        Parameters
        ----------
        region : TowerRegion
            The top square (plane in mm, origin at the tower's axis).
        along_axis : {0, 1}
            The plane axis the top blocks' length lies along.
        half_length_mm : float
            Where the ends are, from the axis.
        block_centres_mm : sequence of float
            Each block's centre across its length (the other plane axis).
        block_half_width_mm : float
            Lines are laid within this of each block's centre (keep it clear of the seams).
        span_mm, step_mm, line_step_mm : float
            The profile's half length, its sample spacing, and the spacing of the lines.
        """
        if along_axis not in (0, 1):
            raise JengaError(f"along_axis must be 0 or 1, got {along_axis!r}")
        if not (0 < step_mm < span_mm and line_step_mm > 0 and block_half_width_mm > 0):
            raise JengaError("the end sampler needs 0 < step_mm < span_mm and positive widths")
        outward = np.arange(-span_mm, span_mm + step_mm / 2, step_mm)
        half = block_half_width_mm
        lines = np.arange(-half, half + line_step_mm / 2, line_step_mm)
        centres = np.asarray(block_centres_mm, float).reshape(-1)
        shape = (2, len(centres), len(lines), len(outward))
        plane = np.zeros((*shape, 2))
        for end, sign in enumerate((-1.0, 1.0)):
            plane[end, ..., along_axis] = sign * (half_length_mm + outward)
            plane[end, ..., 1 - along_axis] = (centres[:, None] + lines[None, :])[..., None]
        to_image = np.linalg.inv(region.image_to_plane)
        pts = cv2.perspectiveTransform(plane.reshape(-1, 1, 2), to_image).reshape((*shape, 2))
        pts = pts.astype(np.float32)
        return cls(np.ascontiguousarray(pts[..., 0]), np.ascontiguousarray(pts[..., 1]), step_mm)


@dataclass(frozen=True)
class EndProfiles:
    """Each end's profile: the mean grey level along the block, outward.

    Attributes
    ----------
    values : numpy.ndarray
        float (2, n_blocks, n_samples).
    contrast : numpy.ndarray
        float (2, n_blocks), the profile's largest grey-level step per mm (how clear the
        edge is; a missing block or a hidden end has little).
    """

    values: np.ndarray
    contrast: np.ndarray


def end_profiles(gray: np.ndarray, sampler: EndSampler) -> EndProfiles:
    """Sample a grey frame (float32 or uint8, (H, W)) at a sampler's lines and average them.

    Samples that fall outside the frame read as its border value (replicated), which has no
    edge.
    """
    g = np.asarray(gray)
    if g.ndim != 2 or g.size == 0:
        raise JengaError(f"end_profiles needs a grey (H, W) image, got shape {g.shape}")
    g = g.astype(np.float32, copy=False)
    mx, my = sampler.map_x, sampler.map_y
    flat = cv2.remap(
        g, mx.reshape(-1, mx.shape[-1]), my.reshape(-1, my.shape[-1]),
        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE,
    )  # fmt: skip
    values = flat.reshape(mx.shape).mean(axis=2, dtype=np.float64)
    return EndProfiles(values, _contrast(values, sampler.step_mm))


def _contrast(values: np.ndarray, step_mm: float) -> np.ndarray:
    """A profile's largest grey-level step per mm, over its last axis."""
    return np.abs(np.diff(values, axis=-1)).max(axis=-1) / step_mm


def profile_shift_mm(
    reference: np.ndarray,
    current: np.ndarray,
    *,
    step_mm: float,
    window_mm: float = 1.5,
    iterations: int = 10,
) -> float:
    """How far ``current`` is ``reference`` shifted toward larger sample indices (mm).

    One-dimensional Lucas-Kanade, iterated: the shift ``d`` that makes ``current(s + d)``
    match ``reference(s)`` in least squares, the current profile resampled linearly, each
    sample weighted by a Gaussian of ``window_mm`` around the reference's steepest step (the
    edge), so that what lies a few millimetres beyond it, and stays, does not hold it back
    (unweighted, the ends of a top shifted 1.2 mm read 0.91-1.22 mm).
    """
    ref = np.asarray(reference, float)
    cur = np.asarray(current, float)
    s = np.arange(len(ref)) * step_mm
    edge = s[int(np.argmax(np.abs(np.gradient(ref, step_mm))))]
    weight = np.exp(-0.5 * ((s - edge) / window_mm) ** 2)
    d = 0.0
    for _ in range(iterations):
        moved = np.interp(s + d, s, cur)
        grad = np.gradient(moved, step_mm)
        den = float(np.dot(weight * grad, grad))
        if den <= 1e-12:
            break
        update = float(np.dot(weight * grad, ref - moved)) / den
        # A step past the profile's half length is no edge this profile holds.
        if not np.isfinite(update) or abs(d + update) > s[-1] / 2:
            return float("nan")
        d += update
        if abs(update) < 1e-4:
            break
    return d


def block_along_mm(
    reference: EndProfiles,
    current: EndProfiles,
    *,
    step_mm: float,
    min_contrast_per_mm: float,
    agree_mm: float = 0.5,
) -> np.ndarray:
    """Each block's movement along its length (mm, toward its positive end), NaN if unseen.

    Each end with a clear edge in the reference gives a reading (the negative end's outward
    shift counts backward). A rigid block moves both its ends alike; what lies beyond one end
    can move without it (a block sliding out of a level below, the hand), so of two readings
    that differ by more than ``agree_mm`` the smaller is kept; two that agree give their mean
    (a slanted end's staircase is averaged over only a few pixels' phases along one block:
    ends of a top shifted 1.2 mm read 0.91-1.22 mm), and two of opposite signs (no rigid
    motion does that) their mean too.
    """
    n = reference.values.shape[1]
    out = np.full(n, np.nan)
    for b in range(n):
        reads = []
        for end, sign in enumerate((-1.0, 1.0)):
            if reference.contrast[end, b] < min_contrast_per_mm:
                continue
            d = profile_shift_mm(reference.values[end, b], current.values[end, b], step_mm=step_mm)
            if np.isfinite(d):
                reads.append(sign * d)
        if len(reads) == 1:
            out[b] = reads[0]
        elif len(reads) == 2:
            a, c = reads
            if a * c > 0 and abs(a - c) > agree_mm:
                out[b] = a if abs(a) < abs(c) else c
            else:
                out[b] = (a + c) / 2.0
    return out


def pooled(profiles: EndProfiles, clear: np.ndarray, *, step_mm: float) -> EndProfiles:
    """Each end's profile averaged over the blocks ``clear`` marks: shape (2, 1, n_samples).

    Parameters
    ----------
    profiles : EndProfiles
        Per-block profiles.
    clear : numpy.ndarray
        bool (2, n_blocks): the ends to pool (take them from the reference frame, so that
        every frame pools the same lines). An end with none has zero contrast.
    step_mm : float
        The profiles' sample spacing.
    """
    v = profiles.values
    out = np.zeros((2, 1, v.shape[-1]))
    contrast = np.zeros((2, 1))
    for end in range(2):
        if np.any(clear[end]):
            out[end, 0] = v[end, clear[end]].mean(axis=0)
            contrast[end, 0] = _contrast(out[end, 0], step_mm)
    return EndProfiles(out, contrast)
