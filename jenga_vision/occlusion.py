"""Stage 5: when to stop tracking a block, by Wang et al.'s (2009, III-B-2) two tests.

Tracking of a block is suspended while something (the manipulator) covers it, when either

- *area*: its outline's area ``a_b`` differs from the expected ``a_e``:
  ``|a_b - a_e| > theta_a`` (here relative to ``a_e``), or
- *cross-ratio*: the cross-ratio of its four corners differs from the block's true one,
  ``|CR(b1..b4) - CR(i1..i4)| > theta_CR`` (relative), with the paper's eq. (1)
  ``CR(C1, C2, C3, C4) = (C1 - C3)(C2 - C4) / ((C1 - C4)(C2 - C3))`` on the corners as
  complex numbers.

The outlines are compared in the rectified face, where a block's true shape is its nominal
rectangle. A suspended block is reported ``occluded``: never missing, never a detection.

A third test is added to the paper's two: *appearance*, the share of a block's face whose
colour changed from the block's last clear view (:func:`changed_pixels`,
:func:`appearance_change`). A snake over a uniform dark gripper has no edge to follow and may
keep its shape and size; its colours do not. A shadow changes the colours too, but only in
brightness, by the same factor in every channel: a pixel counts as changed where its colour's
channels changed by different factors (its chromaticity moved), or its brightness changed by
more than a shadow's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jenga_vision.errors import JengaError

__all__ = [
    "OcclusionConfig",
    "OcclusionTester",
    "OcclusionTests",
    "appearance_change",
    "changed_pixels",
    "cross_ratio",
    "occlusion_tests",
    "quad_area",
]


def cross_ratio(corners: np.ndarray) -> np.ndarray:
    """The cross-ratio of eq. (1) of four corners ``(..., 4, 2)``, as complex numbers."""
    c = np.asarray(corners, dtype=np.float64)
    z = c[..., 0] + 1j * c[..., 1]
    z1, z2, z3, z4 = z[..., 0], z[..., 1], z[..., 2], z[..., 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        den = (z1 - z4) * (z2 - z3)
        den = np.where(np.abs(den) < 1e-12, 1e-12, den)
        return (z1 - z3) * (z2 - z4) / den


def quad_area(corners: np.ndarray) -> np.ndarray:
    """Area of quadrilaterals ``(..., 4, 2)`` (shoelace, absolute)."""
    c = np.asarray(corners, dtype=np.float64)
    x, y = c[..., 0], c[..., 1]
    return 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=-1) - y * np.roll(x, -1, axis=-1), axis=-1))


@dataclass(frozen=True)
class OcclusionConfig:
    """Thresholds of the two tests.

    Parameters
    ----------
    area_tolerance : float
        ``theta_a`` as a share of the expected area.
    cross_ratio_tolerance : float
        ``theta_CR`` as a share of the expected cross-ratio's modulus.
    change_tolerance : float
        A pixel changed when its channels' ``log(now / before)`` differ by more than this
        (its chromaticity moved).
    shade_tolerance : float
        ... or when ``|log(now / before)|`` exceeds this in any channel (more than a
        shadow or a light's flicker: a factor of 2 at 0.7).
    max_changed_fraction : float
        A block whose changed share exceeds this is suspended.
    min_shape_change : float
        The area and cross-ratio tests count where at least this share changed.
    refresh_changed_fraction : float
        A clear block's last clear view is refreshed only where at most this share changed.
        Kept below ``max_changed_fraction`` so that an occluder that comes in slowly is not
        learnt, frame by frame, into the view it is compared with.
    """

    area_tolerance: float = 0.2
    cross_ratio_tolerance: float = 0.3
    change_tolerance: float = 0.15
    shade_tolerance: float = 0.7
    max_changed_fraction: float = 0.12
    min_shape_change: float = 0.02
    refresh_changed_fraction: float = 0.03

    def __post_init__(self) -> None:
        for name in ("area_tolerance", "cross_ratio_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise JengaError(f"{name} must be positive, got {value!r}")


@dataclass(frozen=True, eq=False)
class OcclusionTests:
    """Outcome of the tests for a batch of blocks.

    Attributes
    ----------
    area_error, cross_ratio_error : numpy.ndarray
        Relative deviations of area and cross-ratio.
    area_failed, cross_ratio_failed : numpy.ndarray of bool
        Which test each block fails.
    """

    area_error: np.ndarray
    cross_ratio_error: np.ndarray
    area_failed: np.ndarray
    cross_ratio_failed: np.ndarray

    @property
    def suspended(self) -> np.ndarray:
        """Blocks whose tracking is suspended: either test failed."""
        return self.area_failed | self.cross_ratio_failed


def occlusion_tests(
    quads: np.ndarray,
    expected_quads: np.ndarray,
    *,
    area_tolerance: float = 0.15,
    cross_ratio_tolerance: float = 0.15,
) -> OcclusionTests:
    """Apply the area and cross-ratio tests to measured outlines.

    Parameters
    ----------
    quads : numpy.ndarray, shape (B, 4, 2)
        Measured corners (BL, BR, TR, TL), any planar unit.
    expected_quads : numpy.ndarray, shape (B, 4, 2)
        The blocks' true corners in the same unit and order (their nominal rectangles).
    area_tolerance, cross_ratio_tolerance : float
        As in :class:`OcclusionConfig`.
    """
    q = np.asarray(quads, dtype=np.float64)
    e = np.asarray(expected_quads, dtype=np.float64)
    a_b, a_e = quad_area(q), quad_area(e)
    area_err = np.abs(a_b - a_e) / np.maximum(a_e, 1e-12)
    cr_b, cr_e = cross_ratio(q), cross_ratio(e)
    cr_err = np.abs(cr_b - cr_e) / np.maximum(np.abs(cr_e), 1e-12)
    bad = ~np.all(np.isfinite(q), axis=(-1, -2))
    area_err = np.where(bad, np.inf, area_err)
    cr_err = np.where(bad, np.inf, cr_err)
    return OcclusionTests(
        area_err, cr_err, area_err > area_tolerance, cr_err > cross_ratio_tolerance
    )


def changed_pixels(
    now: np.ndarray,
    before: np.ndarray,
    *,
    change_tolerance: float = 0.15,
    shade_tolerance: float = 0.7,
) -> np.ndarray:
    """Which pixels' colour changed, beyond what a shadow does.

    Parameters
    ----------
    now, before : numpy.ndarray, shape (..., 3)
        The same pixels now and in their last clear view, float and positive (blurred colour
        + 1).
    change_tolerance : float
        Changed where the channels' log ratios ``log(now / before)`` spread (max - min) more
        than this.
    shade_tolerance : float
        Changed where any channel's ``|log(now / before)|`` exceeds this.

    Returns
    -------
    numpy.ndarray of bool, shape (...)
    """
    r = np.log(np.asarray(now, dtype=np.float32) / np.asarray(before, dtype=np.float32))
    hi, lo = r.max(axis=-1), r.min(axis=-1)
    return (hi - lo > change_tolerance) | (hi > shade_tolerance) | (lo < -shade_tolerance)


def appearance_change(
    now: np.ndarray,
    before: np.ndarray,
    *,
    change_tolerance: float = 0.15,
    shade_tolerance: float = 0.7,
) -> np.ndarray:
    """Share of pixels whose colour changed (:func:`changed_pixels`), per patch.

    Parameters
    ----------
    now, before : numpy.ndarray, shape (B, h, w, 3)
        Patches of the same blocks in the current frame and in their last clear view, float
        and positive (blurred colour + 1).
    change_tolerance, shade_tolerance : float
        As in :func:`changed_pixels`.
    """
    a = np.asarray(now, dtype=np.float32)
    if a.size == 0:
        return np.zeros(len(a))
    diff = changed_pixels(
        a, before, change_tolerance=change_tolerance, shade_tolerance=shade_tolerance
    )
    return diff.reshape(len(a), -1).mean(axis=1)


class OcclusionTester:
    """Stage 5 as an object: holds an :class:`OcclusionConfig`."""

    def __init__(self, config: OcclusionConfig = OcclusionConfig()) -> None:
        self.config = config

    def __call__(self, quads: np.ndarray, expected_quads: np.ndarray) -> OcclusionTests:
        """Run :func:`occlusion_tests` with this stage's thresholds."""
        c = self.config
        return occlusion_tests(
            quads,
            expected_quads,
            area_tolerance=c.area_tolerance,
            cross_ratio_tolerance=c.cross_ratio_tolerance,
        )
