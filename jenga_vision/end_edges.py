"""A block end's side edges in a rectified strip, found once and followed frame by frame.

A block end seen square-on is often nearly blank: end grain rendered (or lit) flat has no
corners a point tracker can hold (measured on seed 0's tower: a side camera's Shi-Tomasi
features on L10S0's end were noise, and at 0.5 mm of motion 25 of 40 failed the
forward-backward check; at 1.5 mm all had). What every end does have is its two side edges
against the gaps (or the background) beside it, and a drag along the face moves exactly
those. So the edges are measured as 1-D features: the column profile of the end's rows
(averaged over them, which beats the sensor noise down), its derivative, and the sub-pixel
peak of that derivative near each side of the end, of the sign found in the reference.

The functions work on a strip already rectified to the face plane (columns along the pull,
a known number of pixels per millimetre), as :func:`cv2.warpPerspective` gives it. Stop 31's
drag watch of each block end on its own used them (commit 41830e5, not the default: its games
had false drags; see the README).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from jenga_vision.errors import JengaError

__all__ = ["EndEdges", "find_end_edges", "gradient_profile", "track_end_edges"]


@dataclass(frozen=True)
class EndEdges:
    """The side edges of one block end in a profile (pixels of the rectified strip).

    Attributes
    ----------
    positions_px : tuple of float
        Sub-pixel column of each edge found (left and/or right side).
    signs : tuple of int
        The sign of the profile's derivative at each edge (+1 rising, -1 falling).
    strengths : tuple of float
        The derivative's magnitude at each edge in the reference (grey levels per pixel).
    sides : tuple of int
        Which side of the end each edge is: -1 left (lower columns), +1 right.
    """

    positions_px: tuple[float, ...]
    signs: tuple[int, ...]
    strengths: tuple[float, ...]
    sides: tuple[int, ...]


def gradient_profile(strip: np.ndarray, *, sigma_px: float = 1.0) -> np.ndarray:
    """The derivative along the columns of a strip's column means.

    Parameters
    ----------
    strip : numpy.ndarray
        (H, W) grey (or (H, W, 3) colour, converted) image, columns along the pull.
    sigma_px : float
        Gaussian smoothing of the profile before differentiating (0 for none).

    Returns
    -------
    numpy.ndarray
        float64 (W,) derivative, grey levels per pixel (central differences).
    """
    a = np.asarray(strip)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a[..., :3].astype(np.uint8), cv2.COLOR_RGB2GRAY)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 3:
        raise JengaError(f"gradient_profile: a (H, W>=3) strip is needed, got {a.shape}")
    profile = a.astype(np.float64).mean(axis=0)
    if sigma_px > 0:
        radius = max(1, round(3 * sigma_px))
        x = np.arange(-radius, radius + 1)
        kernel = np.exp(-0.5 * (x / sigma_px) ** 2)
        profile = np.convolve(np.pad(profile, radius, mode="edge"), kernel / kernel.sum(), "valid")
    return np.gradient(profile)


def _peaks(values: np.ndarray, lo: int, hi: int) -> list[int]:
    """Indices of local maxima of ``values`` in [lo, hi] (ends excluded)."""
    lo, hi = max(lo, 1), min(hi, len(values) - 2)
    v = values
    return [i for i in range(lo, hi + 1) if v[i] >= v[i - 1] and v[i] > v[i + 1]]


def _subpixel(values: np.ndarray, i: int) -> float:
    """The parabola vertex through ``values[i-1:i+2]``."""
    a, b, c = values[i - 1], values[i], values[i + 1]
    den = a - 2 * b + c
    return float(i) if den == 0 else float(i) + 0.5 * (a - c) / den


def find_end_edges(
    gradient: np.ndarray,
    *,
    left_px: float,
    right_px: float,
    search_px: float,
    min_strength: float = 4.0,
    keep_fraction: float = 0.5,
) -> EndEdges:
    """Find a block end's side edges near where they should be.

    Near each nominal side, the strong derivative peaks (at least ``keep_fraction`` of the
    strongest there and ``min_strength``) are the candidates; a gap between two ends shows
    two (its two sides, of opposite sign), and the end's own is the one nearer its middle.

    Parameters
    ----------
    gradient : numpy.ndarray
        (W,) :func:`gradient_profile` of the strip.
    left_px, right_px : float
        The nominal columns of the end's sides (the face's thirds: a dispersed tower's ends
        sit within a few millimetres of them).
    search_px : float
        How far from a nominal side an edge is looked for.
    min_strength : float
        Weaker peaks are not edges (grey levels per pixel).
    keep_fraction : float
        Of the strongest peak near a side, the fraction a peak needs to be a candidate.

    Returns
    -------
    EndEdges
        The edges found (none, one or both sides).
    """
    g = np.asarray(gradient, dtype=np.float64)
    mag = np.abs(g)
    found: list[tuple[float, int, float, int]] = []
    middle = 0.5 * (left_px + right_px)
    for side in (left_px, right_px):
        lo, hi = int(np.floor(side - search_px)), int(np.ceil(side + search_px))
        # Never past the middle of the end: the other side's edges are not this side's.
        lo, hi = (lo, min(hi, int(middle))) if side < middle else (max(lo, int(middle)), hi)
        peaks = _peaks(mag, lo, hi)
        if not peaks:
            continue
        best = max(mag[i] for i in peaks)
        strong = [i for i in peaks if mag[i] >= max(min_strength, keep_fraction * best)]
        if not strong:
            continue
        i = max(strong) if side < middle else min(strong)
        side_sign = -1 if side < middle else 1
        found.append((_subpixel(mag, i), int(np.sign(g[i])), float(mag[i]), side_sign))
    return EndEdges(*(tuple(f[k] for f in found) for k in range(4)))


def track_end_edges(
    gradient: np.ndarray,
    edges: EndEdges,
    *,
    last_px: tuple[float, ...],
    search_px: float,
    min_fraction: float = 0.5,
) -> tuple[float | None, ...]:
    """Follow a block end's edges into a new frame.

    Each edge is, of the strong derivative peaks (either sign) within ``search_px`` of where
    it was last, the one nearest the end's middle: where two ends touch they share one edge,
    and when one is dragged off the other a gap opens with an edge on each side; each end's
    own is its inner one. An edge with no peak there of at least ``min_fraction`` of its
    reference strength (covered, or gone out of the strip) is lost for this frame.

    Parameters
    ----------
    gradient : numpy.ndarray
        (W,) :func:`gradient_profile` of the new frame's strip.
    edges : EndEdges
        The reference edges (:func:`find_end_edges`).
    last_px : tuple of float
        Each edge's last position.
    search_px : float
        The largest motion of an edge between two frames.
    min_fraction : float
        Of its reference strength, what an edge must keep.

    Returns
    -------
    tuple of float or None
        Each edge's new position, None where lost.
    """
    mag = np.abs(np.asarray(gradient, dtype=np.float64))
    out: list[float | None] = []
    for last, strength, side in zip(last_px, edges.strengths, edges.sides, strict=True):
        peaks = _peaks(mag, int(np.floor(last - search_px)), int(np.ceil(last + search_px)))
        peaks = [i for i in peaks if mag[i] >= min_fraction * strength]
        if not peaks:
            out.append(None)
            continue
        out.append(_subpixel(mag, max(peaks) if side < 0 else min(peaks)))
    return tuple(out)
