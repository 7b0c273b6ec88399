"""What a hole would look like: evidence that a cell of the face is empty.

A present block shows one wooden face in its cell, flat on the face plane. A missing block
leaves a hole through which the camera sees whatever lies behind: the top of the level below
(the hole's floor), the side of a neighbouring block (its wall), a recessed block further in,
or the background beyond the tower. Which of these shows where follows from geometry alone:
the camera centre in face coordinates (:mod:`jenga_vision.camera_geometry`) and the tower's
grid. :func:`trace_face_rays` casts the ray of each sample point through a box model of the
tower and returns which surface it hits, so each cell gets the *partition* a hole would show.

Measurements then test the hole hypothesis against the image, each invariant to the
blocks' own colours:

``partition_r2``
    The share of the cell's colour variance that the hole's partition explains. A present
    block is one material (grain aside): the partition explains little. A hole shows several
    surfaces, lit differently, with edges where the partition puts them.
``background_step``
    Where the hole would show the background at the tower's outer edge, the colour step across
    that edge: a hole continues the background without a step; a block ends in one.
``wall_error``
    Where the hole would show the side of a neighbouring block, how far the cell's colour is
    from that block's front colour times the side-to-front shading ratio, which is measured on
    the tower's own sides beside the face.
``side_step``
    Where the hole would show one surface on both sides of the tower's outer edge (the side of
    the neighbour behind it, seen through the hole and past the edge), the colour step across
    that edge over the step a block shows there (its end against its own side, the tower's
    side-to-front shading ratio): about 0.1 for a hole, about 1 for a block, whatever the
    blocks' colours (measured on the development sets: holes' median 0.13 and 95th percentile
    0.49, blocks' median 0.99 and 1st percentile 0.68).

All are computed for every cell at once, in arrays.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from jenga_vision.errors import JengaError
from jenga_vision.filters import gaussian
from jenga_vision.homography import FaceFrame, rectify_face
from jenga_vision.layout import FaceCells

__all__ = [
    "FACE_FRONT",
    "FACE_SIDE",
    "FACE_TOP",
    "HoleConfig",
    "HoleEvidence",
    "HoleEvidenceStage",
    "hole_evidence",
    "trace_face_rays",
    "trace_hole_rays",
]

FACE_FRONT = 0
FACE_TOP = 1
FACE_SIDE = 2
_KIND_U, _KIND_D, _KIND_V = 2, 0, 1


def trace_face_rays(
    points_uv_mm: np.ndarray,
    camera_uvd_mm: np.ndarray,
    occupied: np.ndarray,
    *,
    width_mm: float,
    level_height_mm: float,
    pitch_mm: float,
    removed: np.ndarray | None = None,
) -> np.ndarray:
    """Cast the camera ray through each face point into a box model of the tower.

    Parameters
    ----------
    points_uv_mm : numpy.ndarray, shape (n, 2)
        Points on the face plane (they may lie beside the face), in face mm.
    camera_uvd_mm : numpy.ndarray, shape (3,)
        The camera centre ``(u, v, d)``; d < 0 (in front of the face).
    occupied : numpy.ndarray of bool, shape (levels, 3)
        Which blocks the model holds.
    width_mm : float
        Face width and footprint depth (the tower is square).
    level_height_mm : float
        Height of a level.
    pitch_mm : float
        Slot pitch: slot boundaries lie half a pitch either side of the middle slot's centre.
    removed : numpy.ndarray of int, shape (n,), optional
        Per point, a block index ``level * 3 + slot`` taken out of the model for that ray
        alone (-1 for none): one hole hypothesis per point.

    Returns
    -------
    numpy.ndarray of int, shape (n,)
        ``-1`` where the ray leaves without hitting a block, else
        ``(level * 3 + slot) * 3 + face`` with face ``FACE_FRONT``, ``FACE_TOP`` or
        ``FACE_SIDE``: the face of the block through which the ray enters it.
    """
    F = np.asarray(points_uv_mm, dtype=np.float64).reshape(-1, 2)
    C = np.asarray(camera_uvd_mm, dtype=np.float64)
    occ = np.asarray(occupied, dtype=bool)
    levels = occ.shape[0]
    n = len(F)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if not (C[2] < 0):
        raise JengaError("the camera must be in front of the face")
    step = (F - C[:2]) / -C[2]  # face-plane displacement per mm of depth
    mid = width_mm / 2.0
    u_planes = np.array([0.0, mid - pitch_mm / 2, mid + pitch_mm / 2, width_mm])
    d_planes = np.array([mid - pitch_mm / 2, mid + pitch_mm / 2, width_mm])
    # Level planes the ray can reach within the footprint's depth, in its direction of travel.
    reach = int(np.ceil(np.max(np.abs(step[:, 1])) * width_mm / level_height_mm)) + 1
    j0 = np.floor(F[:, 1:2] / level_height_mm)
    down = step[:, 1:2] < 0
    k = np.arange(reach)[None, :]
    v_planes = np.where(down, j0 - k, j0 + 1 + k) * level_height_mm
    with np.errstate(divide="ignore", invalid="ignore"):
        du = (u_planes[None, :] - F[:, :1]) / step[:, :1]
        dv = (v_planes - F[:, 1:2]) / step[:, 1:2]
    dd = np.broadcast_to(d_planes, (n, len(d_planes)))
    cross = np.concatenate([du, dd, dv], axis=1)
    cross = np.where(np.isfinite(cross) & (cross > 1e-9) & (cross < width_mm + 1.0), cross, np.inf)
    kinds = np.concatenate(
        [
            np.full(len(u_planes), _KIND_U),
            np.full(len(d_planes), _KIND_D),
            np.full(reach, _KIND_V),
        ]
    )
    order = np.argsort(cross, axis=1)
    ends = np.take_along_axis(cross, order, axis=1)
    start = np.concatenate([np.zeros((n, 1)), ends[:, :-1]], axis=1)
    start_kind = np.concatenate([np.full((n, 1), -1), kinds[order][:, :-1]], axis=1)
    finite = np.isfinite(start)
    depth = np.where(finite, np.where(np.isfinite(ends), 0.5 * (start + ends), start + 1.0), 0.0)
    u = F[:, :1] + depth * step[:, :1]
    v = F[:, 1:2] + depth * step[:, 1:2]
    inside = (
        finite
        & (u >= 0.0)
        & (u <= width_mm)
        & (v >= 0.0)
        & (v < levels * level_height_mm)
        & (depth <= width_mm)
    )
    lv = np.clip(np.floor(v / level_height_mm), 0, levels - 1).astype(np.int64)
    along = np.where(lv % 2 == 0, u, depth)
    slot = np.clip(np.floor((along - (mid - 1.5 * pitch_mm)) / pitch_mm), 0, 2).astype(np.int64)
    block = lv * 3 + slot
    hit = inside & occ[lv, slot]
    if removed is not None:
        hit &= block != np.asarray(removed, dtype=np.int64)[:, None]
    first = np.argmax(hit, axis=1)
    rows = np.arange(n)
    sk = start_kind[rows, first]
    face = np.where(sk == _KIND_V, FACE_TOP, np.where(sk == _KIND_U, FACE_SIDE, FACE_FRONT))
    label = block[rows, first] * 3 + face
    return np.where(hit.any(axis=1), label, -1)


def trace_hole_rays(
    points_uv_mm: np.ndarray,
    camera_uvd_mm: np.ndarray,
    level: np.ndarray,
    slot: np.ndarray,
    *,
    levels: int,
    width_mm: float,
    level_height_mm: float,
    pitch_mm: float,
) -> np.ndarray:
    """:func:`trace_face_rays` for rays that start in a hole of an otherwise full tower.

    Each point lies in the face cell of block ``(level, slot)`` (per point), which is taken
    out; every other block is there, as are the centre blocks of odd levels. The ray leaves the
    empty box of the hole through one of its walls, and what lies beyond that wall is what it
    sees: a neighbour's side, the top of the block below, the recessed centre block of an odd
    level, or nothing (the background). In closed form, this is a few array operations.

    Parameters
    ----------
    points_uv_mm : numpy.ndarray, shape (n, 2)
        Points in the face cells of the holes.
    camera_uvd_mm : numpy.ndarray, shape (3,)
        The camera centre, d < 0.
    level, slot : numpy.ndarray of int, shape (n,)
        The removed block of each point's cell (odd levels: slot 0).
    levels, width_mm, level_height_mm, pitch_mm
        The tower's grid, as for :func:`trace_face_rays`.

    Returns
    -------
    numpy.ndarray of int
        Labels as :func:`trace_face_rays` gives them.
    """
    if len(points_uv_mm) == 0:
        return np.zeros(0, dtype=np.int64)
    rays = _HoleRays.of(
        points_uv_mm,
        level,
        slot,
        levels=levels,
        width_mm=width_mm,
        level_height_mm=level_height_mm,
        pitch_mm=pitch_mm,
    )
    return rays.trace(camera_uvd_mm)


@dataclass(frozen=True, eq=False)
class _HoleRays:
    """What :func:`trace_hole_rays` needs of its points before it knows the camera.

    A face layout's sample points and holes are the same in every frame; only the camera
    moves, so the layout keeps these and each frame pays for the camera's part alone.
    """

    fu: np.ndarray
    fv: np.ndarray
    level: np.ndarray
    slot: np.ndarray
    even: np.ndarray
    wall_pos: np.ndarray  # the hole box's wall on the +u side, and on the -u side
    wall_neg: np.ndarray
    d_hi: np.ndarray
    v_lo: np.ndarray
    levels: int
    width_mm: float
    level_height_mm: float
    pitch_mm: float

    @classmethod
    def of(
        cls,
        F: np.ndarray,
        level: np.ndarray,
        slot: np.ndarray,
        *,
        levels: int,
        width_mm: float,
        level_height_mm: float,
        pitch_mm: float,
    ) -> _HoleRays:
        """The camera-free part of the rays through points ``F`` in the holes of blocks.

        ``level`` and ``slot`` name each point's removed block; a level outside the tower
        raises :class:`JengaError`.
        """
        F = np.asarray(F, dtype=np.float64).reshape(-1, 2)
        level = np.asarray(level, dtype=np.int64)
        slot = np.asarray(slot, dtype=np.int64)
        if len(level) and (level.min() < 0 or level.max() >= levels):
            raise JengaError(f"hole levels must lie in 0..{levels - 1}")
        mid = width_mm / 2.0
        bounds = np.array([0.0, mid - pitch_mm / 2, mid + pitch_mm / 2, width_mm])
        # The hole's box: even levels one slot wide and the full depth; odd levels (their
        # front slot) the full width and one slot deep.
        even = level % 2 == 0
        slot_c = np.clip(slot, 0, 2)
        return cls(
            F[:, 0].copy(),
            F[:, 1].copy(),
            level,
            slot,
            even,
            np.where(even, bounds[slot_c + 1], width_mm),
            np.where(even, bounds[slot_c], 0.0),
            np.where(even, width_mm, bounds[1]),
            level * level_height_mm,
            levels,
            width_mm,
            level_height_mm,
            pitch_mm,
        )

    def trace(self, camera_uvd_mm: np.ndarray) -> np.ndarray:
        """The labels of :func:`trace_hole_rays` for a camera at ``camera_uvd_mm``."""
        C = np.asarray(camera_uvd_mm, dtype=np.float64)
        if not (C[2] < 0):
            raise JengaError("the camera must be in front of the face")
        fu, fv, level, slot = self.fu, self.fv, self.level, self.slot
        width_mm, pitch_mm, levels = self.width_mm, self.pitch_mm, self.levels
        su = (fu - C[0]) / -C[2]
        sv = (fv - C[1]) / -C[2]
        mid = width_mm / 2.0
        pos_u = su > 0
        pos_v = sv > 0
        u_wall = np.where(pos_u, self.wall_pos, self.wall_neg)
        d_hi = self.d_hi
        v_lo = self.v_lo
        with np.errstate(divide="ignore", invalid="ignore"):
            t_u = (u_wall - fu) / su
            t_v = (np.where(pos_v, v_lo + self.level_height_mm, v_lo) - fv) / sv
        t_u = np.where(su != 0, np.maximum(t_u, 0.0), np.inf)
        t_v = np.where(sv != 0, np.maximum(t_v, 0.0), np.inf)
        t = np.minimum(np.minimum(t_u, t_v), d_hi)
        via_u = (t_u <= t_v) & (t_u <= d_hi)
        via_v = ~via_u & (t_v <= d_hi)
        u_e = fu + su * t
        # Through a side wall: a neighbour of the same (even) level, unless it is the tower's
        # edge.
        nb = np.where(pos_u, slot + 1, slot - 1)
        side = via_u & self.even & (nb >= 0) & (nb <= 2)
        # Through the floor (or the ceiling): the block below (above) where the ray crosses.
        nl = np.where(pos_v, level + 1, level - 1)
        along = np.where(nl % 2 == 0, u_e, t)
        ns = np.clip(np.floor((along - (mid - 1.5 * pitch_mm)) / pitch_mm), 0, 2).astype(np.int64)
        vert = via_v & (nl >= 0) & (nl < levels) & (u_e >= 0) & (u_e <= width_mm) & (t <= width_mm)
        # Through the back: an odd level's centre block (recessed front face); an even level's
        # hole opens at the back of the tower.
        back = ~via_u & ~via_v & ~self.even
        return np.where(
            side,
            (level * 3 + nb) * 3 + FACE_SIDE,
            np.where(
                vert,
                (nl * 3 + ns) * 3 + FACE_TOP,
                np.where(back, (level * 3 + 1) * 3 + FACE_FRONT, -1),
            ),
        )


@dataclass(frozen=True)
class HoleConfig:
    """Settings of the hole evidence.

    Parameters
    ----------
    work_mm_per_px : float
        Scale of the face image the evidence is measured on (the stage rectifies the frame
        again at this scale: colour statistics need no finer image).
    sample_step_mm : float
        Spacing of the sample points in a cell.
    inset_mm : float
        Cells are sampled this far inside their edges (edges straddle two surfaces).
    blur_sigma_mm : float
        Gaussian blur of the colour image before sampling (against grain and noise).
    min_region_fraction : float
        Partition regions smaller than this share of a cell join the cell's largest region.
    min_wall_fraction : float
        Least share of a cell a neighbour's side must cover for ``wall_error``.
    edge_inside_mm, edge_outside_mm : float
        Where the two samples of ``background_step`` lie, inside and outside the outer edge.
    min_background_share : float
        Least share of the edge samples the hole must show as background.
    min_interior_fraction : float
        Least share of a cell a floor or wall region needs for ``interior_error``.
    min_interior_cover : float
        Least share of a cell its floor and wall regions must cover for ``interior_error``.
    clear_hole_r2 : float
        Cells with at least this ``partition_r2`` teach the frame's inner shading factors.
    min_side_gap : float
        ``side_step`` needs the tower's side and front to differ by at least this (max over
        channels of ``|log(side_ratio)|``): a block shows no step to compare with otherwise.
    """

    work_mm_per_px: float = 0.5
    sample_step_mm: float = 1.0
    inset_mm: float = 0.75
    blur_sigma_mm: float = 1.0
    min_region_fraction: float = 0.08
    min_wall_fraction: float = 0.25
    edge_inside_mm: float = 2.5
    edge_outside_mm: float = 1.5
    min_background_share: float = 0.3
    min_interior_fraction: float = 0.15
    min_interior_cover: float = 0.3
    clear_hole_r2: float = 0.6
    min_side_gap: float = 0.08

    def __post_init__(self) -> None:
        for name in (
            "work_mm_per_px",
            "sample_step_mm",
            "blur_sigma_mm",
            "edge_inside_mm",
            "edge_outside_mm",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise JengaError(f"{name} must be positive, got {value!r}")


@dataclass(frozen=True, eq=False)
class HoleEvidence:
    """Per-cell measurements of the hole hypothesis (NaN where a test does not apply).

    Attributes
    ----------
    partition_r2 : numpy.ndarray
        Variance share the hole's partition explains, in [0, 1].
    background_step : numpy.ndarray
        Median colour step (max over channels of ``|log(inside / outside)|``) across the
        tower's outer edge where the hole would show background.
    wall_error : numpy.ndarray
        ``|log(observed / predicted)|`` (max over channels) of the best wall region.
    wall_grain_deg : numpy.ndarray
        Angle between that wall region's dominant gradient and the one a neighbour's side
        grain would give (its grain runs along the block, away from the face).
    wall_coherence : numpy.ndarray
        Coherence of the structure tensor over that wall region, in [0, 1].
    interior_error : numpy.ndarray
        Mean ``|log(observed / predicted)|`` (max over channels) over the hole's floor and
        wall regions, each predicted as its block's front colour times the frame's shading
        factor of its orientation (learnt from the frame's clear holes).
    albedo : numpy.ndarray, shape (n, 3)
        Mean colour of each cell (BGR, the blurred image).
    side_ratio : numpy.ndarray or None
        The side-to-front shading ratio (BGR), where the tower's sides showed it.
    blurred : numpy.ndarray or None
        The blurred face (BGR uint8) the measurements were taken on, at the scale of the face
        they were measured on (the stage's working scale); the colours measured are its
        values plus one, so that log-ratios of dark pixels stay finite.
    partition_minor : numpy.ndarray or None
        Share of each cell's samples outside the hole partition's largest region (after small
        regions are merged), in [0, 1) (NaN for a cell without samples): 0 where a hole would
        show one surface only, and ``partition_r2`` then carries no evidence.
    side_step : numpy.ndarray or None
        Median colour step (max over channels of ``|log(inside / outside)|``) across the
        tower's outer edge where the hole would show one surface on both sides, over the
        step of the tower's side-to-front shading ratio (NaN where that does not apply).
    """

    partition_r2: np.ndarray
    background_step: np.ndarray
    wall_error: np.ndarray
    wall_grain_deg: np.ndarray
    wall_coherence: np.ndarray
    interior_error: np.ndarray
    albedo: np.ndarray
    side_ratio: np.ndarray | None
    blurred: np.ndarray | None = None
    partition_minor: np.ndarray | None = None
    side_step: np.ndarray | None = None


def _flat_index(face: FaceFrame, uv_mm: np.ndarray, shape: tuple) -> np.ndarray:
    """Row-major pixel index of the nearest pixel to each face point (clipped to the image)."""
    px = face.mm_to_px(uv_mm)
    h, w = shape[:2]
    x = np.clip(np.rint(px[:, 0]).astype(np.int64), 0, w - 1)
    y = np.clip(np.rint(px[:, 1]).astype(np.int64), 0, h - 1)
    return y * w + x


def _take(image: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """The pixels at row-major indices ``flat``, as float64 (one row per index)."""
    h, w = image.shape[:2]
    return image.reshape(h * w, -1)[flat].astype(np.float64)


def _grid_axes(width: float, height: float, step: float, inset: float):
    us = np.arange(inset, width - inset + 1e-9, step)
    vs = np.arange(inset, height - inset + 1e-9, step)
    if len(us) == 0 or len(vs) == 0:
        us, vs = np.array([width / 2]), np.array([height / 2])
    return us, vs


def _grid_points(
    rects: np.ndarray, step: float, inset: float, select: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Sample points of rectangles ``(u0, v0, u1, v1)``; returns points and their owner.

    Rectangles of one size share one grid of offsets, so this is a few array operations.
    """
    idx = np.arange(len(rects)) if select is None else np.flatnonzero(select)
    sizes = np.round(rects[idx, 2:] - rects[idx, :2], 6)
    pts, owner = [], []
    for size in np.unique(sizes, axis=0):
        these = idx[np.all(sizes == size, axis=1)]
        us, vs = _grid_axes(size[0], size[1], step, inset)
        uu, vv = np.meshgrid(us, vs)
        off = np.column_stack([uu.ravel(), vv.ravel()])
        pts.append((rects[these, None, :2] + off[None]).reshape(-1, 2))
        owner.append(np.repeat(these, len(off)))
    if not pts:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(owner)


@dataclass(frozen=True, eq=False)
class _FaceLayout:
    """The sample points of one face layout and their pixels: the same in all its frames."""

    pts: np.ndarray  # cell samples (visible cells)
    owner: np.ndarray  # their cells
    flat: np.ndarray  # their pixels (row-major indices)
    strips: dict  # camera on the right -> side-strip samples beside the face (or None)
    edges: tuple | None  # _edge_samples(...), or None without outer edges
    flat_in: np.ndarray | None  # pixels of the edges' inner samples
    flat_out: np.ndarray | None  # pixels of the edges' outer samples
    rays: _HoleRays  # the cell samples' hole rays, all but the camera
    edge_rays: _HoleRays | None  # the edges' inner samples' hole rays
    strip_flat: dict  # camera on the right -> pixels of the side-strip samples (or None)


_LAYOUTS: dict = {}


def _face_layout(
    face: FaceFrame, cells: FaceCells, config: HoleConfig, shape: tuple
) -> _FaceLayout:
    """:class:`_FaceLayout` of ``face``, built once per layout (a sequence shares one)."""
    key = (
        face,
        cells.rect_mm.tobytes(),
        cells.level.tobytes(),
        cells.slot.tobytes(),
        cells.recessed.tobytes(),
        config,
        shape[:2],
    )
    hit = _LAYOUTS.get(key)
    if hit is None:
        if len(_LAYOUTS) > 32:
            _LAYOUTS.clear()
        hit = _LAYOUTS[key] = _build_layout(face, cells, config, shape)
    return hit


def _build_layout(
    face: FaceFrame, cells: FaceCells, config: HoleConfig, shape: tuple
) -> _FaceLayout:
    visible = ~cells.recessed
    pts, owner = _grid_points(cells.rect_mm, config.sample_step_mm, config.inset_mm, visible)
    # Strips of the tower's side beside the face, on the camera's side.
    strips: dict = {True: None, False: None}
    lo, hi = 0.8, face.margin_mm - 0.5
    if hi - lo >= 1.0:
        lv = np.arange(cells.levels)
        for right, (u_lo, u_hi) in (
            (True, (cells.width_mm + lo, cells.width_mm + hi)),
            (False, (-hi, -lo)),
        ):
            rects = np.column_stack(
                [
                    np.full(cells.levels, u_lo),
                    lv * cells.height_mm,
                    np.full(cells.levels, u_hi),
                    (lv + 1) * cells.height_mm,
                ]
            )
            strips[right] = _grid_points(rects, 1.0, 1.0)[0]
    edges = _edge_samples(cells, np.flatnonzero(visible), config)
    geom = dict(
        levels=cells.levels,
        width_mm=cells.width_mm,
        level_height_mm=cells.height_mm,
        pitch_mm=cells.pitch_mm,
    )
    flat_in = flat_out = edge_rays = None
    if edges is not None:
        flat_in = _flat_index(face, edges[0], shape)
        flat_out = _flat_index(face, edges[1], shape)
        ec = edges[2]
        edge_rays = _HoleRays.of(edges[0], cells.level[ec], cells.slot[ec], **geom)
    rays = _HoleRays.of(pts, cells.level[owner], cells.slot[owner], **geom)
    strip_flat = {k: None if v is None else _flat_index(face, v, shape) for k, v in strips.items()}
    layout = _FaceLayout(
        pts,
        owner,
        _flat_index(face, pts, shape),
        strips,
        edges,
        flat_in,
        flat_out,
        rays,
        edge_rays,
        strip_flat,
    )
    arrays = [layout.pts, layout.owner, layout.flat, flat_in, flat_out, *strips.values()]
    arrays += [*strip_flat.values(), *vars(rays).values()]
    arrays += [*vars(edge_rays).values()] if edge_rays is not None else []
    for a in [*arrays, *(edges or ())]:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False  # shared by every frame of the layout
    return layout


def _sums(keys: np.ndarray, values: np.ndarray, n_keys: int) -> np.ndarray:
    """Per-key sums of the columns of ``values``, shape (n_keys, columns)."""
    # One bincount per column: the same sums, in the same order, as one over interleaved
    # keys, without building the interleaved index (a third of a frame's hole evidence went
    # into these sums).
    out = np.empty((n_keys, values.shape[1]))
    for j in range(values.shape[1]):
        out[:, j] = np.bincount(keys, weights=values[:, j], minlength=n_keys)
    return out


def _group_median(groups: np.ndarray, values: np.ndarray, n_groups: int) -> np.ndarray:
    """Median of ``values`` per group (NaN for empty groups)."""
    out = np.full(n_groups, np.nan)
    if len(values) == 0:
        return out
    order = np.lexsort((values, groups))
    g, v = groups[order], values[order]
    count = np.bincount(g, minlength=n_groups)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    has = count > 0
    lo = first[has] + (count[has] - 1) // 2
    hi = first[has] + count[has] // 2
    out[has] = 0.5 * (v[lo] + v[hi])
    return out


def hole_evidence(
    face_bgr: np.ndarray,
    face: FaceFrame,
    cells: FaceCells,
    camera_uvd_mm: np.ndarray,
    *,
    occupied: np.ndarray | None = None,
    config: HoleConfig = HoleConfig(),
) -> HoleEvidence:
    """Measure, for every cell, how well a hole there would explain the image.

    The hole hypothesis of a cell is the tower with every other block in place (and the
    centre blocks of odd levels, which the rules keep when a front block goes), unless
    ``occupied`` gives the tower around the holes: then the cells with an empty neighbour (a
    level above, at or below theirs) are traced through that tower instead, the rest as before.

    Parameters
    ----------
    face_bgr : numpy.ndarray
        The rectified face, BGR uint8 (:func:`~jenga_vision.homography.rectify_face`).
    face : FaceFrame
        Its geometry.
    cells : FaceCells
        The cells to test (recessed cells get NaN).
    camera_uvd_mm : numpy.ndarray
        Camera centre in face coordinates.
    occupied : numpy.ndarray, shape (levels, 3), optional
        A first estimate of the tower (1 present, 0 empty; hidden slots present).
    config : HoleConfig
        Settings.

    Returns
    -------
    HoleEvidence
    """
    n = len(cells)
    levels = cells.levels
    cam = np.asarray(camera_uvd_mm, dtype=np.float64)
    full = np.ones((levels, 3), bool)
    sigma_px = config.blur_sigma_mm / face.mm_per_px
    blurred = gaussian(face_bgr, sigma_px)
    geom = dict(width_mm=cells.width_mm, level_height_mm=cells.height_mm, pitch_mm=cells.pitch_mm)
    block_of_cell = cells.level * 3 + cells.slot
    visible = ~cells.recessed
    cell_of_block = np.full(levels * 3, -1)
    vis_idx = np.flatnonzero(visible)
    cell_of_block[block_of_cell[vis_idx]] = vis_idx

    # Cell samples; each cell's rays see the tower without its own block. The points are the
    # same in every frame of a layout, and so are their pixels.
    layout = _face_layout(face, cells, config, blurred.shape)
    pts, owner, flat = layout.pts, layout.owner, layout.flat
    col = _take(blurred, flat) + 1.0
    labels = layout.rays.trace(cam)
    model = None
    near = np.zeros(n, dtype=bool)
    if occupied is not None:
        model = np.asarray(occupied, dtype=bool).copy()
        model[1::2, 1] |= ~model[1::2, 0]  # the rules keep an odd level's centre
        empty_levels = np.flatnonzero(~model.all(axis=1))
        for lv in empty_levels:
            near |= np.abs(cells.level - lv) <= 1
        near &= visible
        redo = near[owner]
        if redo.any():
            labels[redo] = trace_face_rays(
                pts[redo], cam, model, removed=block_of_cell[owner[redo]], **geom
            )
    cnt_c = np.bincount(owner, minlength=n).astype(np.float64)
    sum_c = _sums(owner, col, n)
    col_sq = (col * col).sum(axis=1)
    sq_c = np.bincount(owner, weights=col_sq, minlength=n)
    albedo = sum_c / np.maximum(cnt_c, 1)[:, None]

    # Regions: dense (cell, label) table; small regions join their cell's largest region.
    n_lab = levels * 9 + 1
    key = owner * n_lab + (labels + 1)
    cnt_g = np.bincount(key, minlength=n * n_lab).astype(np.float64)
    table = cnt_g.reshape(n, n_lab)
    frac = table / np.maximum(cnt_c, 1)[:, None]
    dominant = np.argmax(table, axis=1)
    small = frac.reshape(-1)[key] < config.min_region_fraction
    merged = np.where(small, owner * n_lab + dominant[owner], key)
    cnt_m = np.bincount(merged, minlength=n * n_lab).astype(np.float64)
    sum_m = _sums(merged, col, n * n_lab)
    sq_m = np.bincount(merged, weights=col_sq, minlength=n * n_lab)
    within_m = sq_m - (sum_m * sum_m).sum(axis=1) / np.maximum(cnt_m, 1)
    within = within_m.reshape(n, n_lab).sum(axis=1)
    total = sq_c - (sum_c * sum_c).sum(axis=1) / np.maximum(cnt_c, 1)
    r2 = np.clip(np.where(total > 1e-9, 1.0 - within / np.maximum(total, 1e-9), 0.0), 0.0, 1.0)
    r2[~visible] = np.nan
    # How much of the cell lies outside the partition's largest region: a partition of one
    # region explains nothing whatever the cell shows, so partition_r2 says nothing there.
    minor = np.where(
        cnt_c > 0, 1.0 - cnt_m.reshape(n, n_lab).max(axis=1) / np.maximum(cnt_c, 1), np.nan
    )
    minor[~visible] = np.nan

    # Side-to-front shading, measured on the tower's own side beside the face (the camera's
    # side): each block's side against its front cell.
    camera_right = bool(cam[0] > cells.width_mm / 2)
    spts = layout.strips[camera_right]
    side_ratio = None
    if spts is not None:
        slab = trace_face_rays(spts, cam, full, **geom)
        is_side = (slab >= 0) & (slab % 3 == FACE_SIDE)
        scell = np.where(is_side, cell_of_block[np.where(is_side, slab // 3, 0)], -1)
        ok = scell >= 0
        if ok.sum() >= 30:
            scol = _take(blurred, layout.strip_flat[camera_right][ok]) + 1.0
            s_cnt = np.bincount(scell[ok], minlength=n)
            s_sum = _sums(scell[ok], scol, n)
            has = s_cnt >= 10
            if has.sum() >= 3:
                ratios = (s_sum[has] / s_cnt[has, None]) / albedo[has]
                side_ratio = np.median(ratios, axis=0)

    # Interior colours: each floor (a top face) and wall (a side face) region of a hole shows
    # a block whose front is in view, so its colour is that front's times a shading factor of
    # its orientation. The factors are learnt from this frame's clear holes (a large
    # partition_r2), which share the light and shade inside the tower.
    lab_of = np.arange(n_lab) - 1
    w_block = np.where(lab_of >= 0, lab_of // 3, 0)
    sum_raw = _sums(key, col, n * n_lab).reshape(n, n_lab, 3)
    g_face = np.where(lab_of >= 0, lab_of % 3, -1)
    g_src = np.where(g_face >= 0, cell_of_block[w_block], -1)
    known = (g_src[None, :] >= 0) & (g_src[None, :] != np.arange(n)[:, None])
    known &= (g_face[None, :] == FACE_TOP) | (g_face[None, :] == FACE_SIDE)
    known &= frac >= config.min_interior_fraction
    interior_error = np.full(n, np.nan)
    rows_k, cols_k = np.nonzero(known)
    if len(rows_k):
        mean_k = sum_raw[rows_k, cols_k] / table[rows_k, cols_k, None]
        ratio_k = mean_k / albedo[g_src[cols_k]]
        face_k = g_face[cols_k]
        clear_hole = np.nan_to_num(r2, nan=0.0) >= config.clear_hole_r2
        factors = {}
        for fk in (FACE_TOP, FACE_SIDE):
            sel = (face_k == fk) & clear_hole[rows_k]
            if sel.sum() >= 3:
                factors[fk] = np.median(ratio_k[sel], axis=0)
            elif fk == FACE_SIDE and side_ratio is not None:
                factors[fk] = side_ratio
        has_f = np.array([fk in factors for fk in face_k])
        if has_f.any():
            fac = np.stack([factors.get(fk, np.ones(3)) for fk in face_k])
            err_k = np.max(np.abs(np.log(ratio_k / fac)), axis=1)
            w_k = np.where(has_f, table[rows_k, cols_k], 0.0)
            num = np.bincount(rows_k, weights=w_k * np.where(has_f, err_k, 0.0), minlength=n)
            den = np.bincount(rows_k, weights=w_k, minlength=n)
            cover = den / np.maximum(cnt_c, 1)
            ok = cover >= config.min_interior_cover
            interior_error[ok] = num[ok] / den[ok]

    # Wall test: the largest region showing a visible neighbour's side, per cell.
    wall_error = np.full(n, np.nan)
    wall_grain = np.full(n, np.nan)
    wall_coh = np.full(n, np.nan)
    w_src = np.where((lab_of >= 0) & (lab_of % 3 == FACE_SIDE), cell_of_block[w_block], -1)
    cand = (w_src[None, :] >= 0) & (w_src[None, :] != np.arange(n)[:, None])
    cand &= frac >= config.min_wall_fraction
    if side_ratio is not None and cand.any():
        sum_g = sum_raw
        best = np.argmax(np.where(cand, table, -1.0), axis=1)
        has = cand[np.arange(n), best]
        rows = np.flatnonzero(has)
        j = best[rows]
        mean = sum_g[rows, j] / table[rows, j, None]
        pred = albedo[w_src[j]] * side_ratio
        wall_error[rows] = np.max(np.abs(np.log(mean / pred)), axis=1)
        # The gradient at the cell samples alone (the wall's grain and coherence).
        gray = cv2.cvtColor(blurred, cv2.COLOR_BGR2GRAY)
        gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3).reshape(-1)[flat].astype(np.float64)
        gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3).reshape(-1)[flat].astype(np.float64)
        tens = np.column_stack([gx * gx, gy * gy, gx * gy])
        t_sum = _sums(key, tens, n * n_lab).reshape(n, n_lab, 3)[rows, j]
        jxx, jyy, jxy = t_sum[:, 0], t_sum[:, 1], t_sum[:, 2]
        wall_coh[rows] = np.sqrt((jxx - jyy) ** 2 + 4 * jxy**2) / np.maximum(jxx + jyy, 1e-9)
        grad_angle = 0.5 * np.arctan2(2 * jxy, jxx - jyy)
        # The side's grain runs along the block, away from the face: in the rectified image
        # along (F - C) (v up, so y flips). Its gradient is perpendicular to that.
        centre = cells.center_mm[rows]
        run = np.arctan2(-(centre[:, 1] - cam[1]), centre[:, 0] - cam[0])
        diff = (grad_angle - run - np.pi / 2 + np.pi / 2) % np.pi - np.pi / 2
        wall_grain[rows] = np.degrees(np.abs(diff))

    # Background step across the tower's outer edges (its sides, and the table line under
    # level 0), where the hole would show background.
    background_step = np.full(n, np.nan)
    side_step = np.full(n, np.nan)
    if layout.edges is not None:
        inner, outer, ec, group, n_groups, g_cell = layout.edges
        flat_in, flat_out = layout.flat_in, layout.flat_out
        lab_in = layout.edge_rays.trace(cam)
        redo = near[ec]
        if model is not None and redo.any():
            lab_in[redo] = trace_face_rays(
                inner[redo], cam, model, removed=block_of_cell[ec[redo]], **geom
            )
        # Outside points whose rays head away from the tower see the background; trace the rest.
        step_o = outer - cam[:2]
        away = ((outer[:, 0] < 0) & (step_o[:, 0] <= 0)) | (
            (outer[:, 0] > cells.width_mm) & (step_o[:, 0] >= 0)
        )
        away |= (outer[:, 1] < 0) & (step_o[:, 1] <= 0)
        lab_out = np.full(len(outer), -1, dtype=np.int64)
        if (~away).any():
            lab_out[~away] = trace_face_rays(outer[~away], cam, full, **geom)
        use = (lab_in < 0) & (lab_out < 0)
        share = np.bincount(group, weights=use, minlength=n_groups) / np.maximum(
            np.bincount(group, minlength=n_groups), 1
        )
        step = np.max(
            np.abs(
                np.log((_take(blurred, flat_in[use]) + 1.0) / (_take(blurred, flat_out[use]) + 1.0))
            ),
            axis=1,
        )
        med = _group_median(group[use], step, n_groups)
        med[share < config.min_background_share] = np.nan
        # A cell with several outer edges keeps its smallest step.
        np.fmin.at(background_step, g_cell, med)
        # Where the hole would show one surface on both sides of the outer edge (the side of
        # the neighbour behind it, seen through the hole and past the tower's edge), it shows
        # no step there; a block shows its end against its own side, whose shading ratio the
        # tower's sides gave.
        if side_ratio is not None:
            gap = float(np.max(np.abs(np.log(side_ratio))))
            lab_oh = np.full(len(outer), -1, dtype=np.int64)
            if (~away).any():
                hole_model = full if model is None else model
                lab_oh[~away] = trace_face_rays(
                    outer[~away], cam, hole_model, removed=block_of_cell[ec[~away]], **geom
                )
            same = (lab_in >= 0) & (lab_in == lab_oh)
            share_s = np.bincount(group, weights=same, minlength=n_groups) / np.maximum(
                np.bincount(group, minlength=n_groups), 1
            )
            if same.any() and gap >= config.min_side_gap:
                step_s = np.max(
                    np.abs(
                        np.log(
                            (_take(blurred, flat_in[same]) + 1.0)
                            / (_take(blurred, flat_out[same]) + 1.0)
                        )
                    ),
                    axis=1,
                )
                med_s = _group_median(group[same], step_s, n_groups) / gap
                med_s[share_s < config.min_background_share] = np.nan
                np.fmin.at(side_step, g_cell, med_s)
    return HoleEvidence(
        r2,
        background_step,
        wall_error,
        wall_grain,
        wall_coh,
        interior_error,
        albedo,
        side_ratio,
        blurred,
        minor,
        side_step,
    )


def _edge_samples(cells: FaceCells, vis_idx: np.ndarray, config: HoleConfig):
    """Sample pairs across the tower's outer edges (its sides, the table line under level 0).

    Returns ``(inner, outer, cell, group, n_groups, group_cell)``, or None without edges: one
    group per (cell, edge).
    """
    d_in, d_out = config.edge_inside_mm, config.edge_outside_mm
    inner_l, outer_l, cell_l = [], [], []
    vs = np.arange(config.inset_mm + 0.25, cells.height_mm - config.inset_mm, 1.0)
    for i in vis_idx:
        u0, v0, u1, _ = cells.rect_mm[i]
        v = v0 + vs
        for edge_u, sign in ((0.0, 1.0), (cells.width_mm, -1.0)):
            if abs((u0 if sign > 0 else u1) - edge_u) < 1.0:
                inner_l.append(np.column_stack([np.full(len(v), edge_u + sign * d_in), v]))
                outer_l.append(np.column_stack([np.full(len(v), edge_u - sign * d_out), v]))
                cell_l.append(np.full(len(v), i))
        if cells.level[i] == 0:
            us = np.arange(u0 + config.inset_mm + 0.25, u1 - config.inset_mm, 1.0)
            inner_l.append(np.column_stack([us, np.full(len(us), d_in)]))
            outer_l.append(np.column_stack([us, np.full(len(us), -d_out)]))
            cell_l.append(np.full(len(us), i))
    if not cell_l:
        return None
    group = np.concatenate([np.full(len(c), g) for g, c in enumerate(cell_l)])
    g_cell = np.array([c[0] for c in cell_l])
    return (
        np.concatenate(inner_l),
        np.concatenate(outer_l),
        np.concatenate(cell_l),
        group,
        len(cell_l),
        g_cell,
    )


class HoleEvidenceStage:
    """The hole evidence as a stage: holds a :class:`HoleConfig`."""

    def __init__(self, config: HoleConfig = HoleConfig()) -> None:
        self.config = config

    def work_face(
        self, image: np.ndarray, H: np.ndarray, face: FaceFrame, rectified: np.ndarray | None
    ) -> tuple[np.ndarray, FaceFrame]:
        """The frame rectified at the stage's working scale, and that scale's geometry.

        ``rectified`` (the face at ``face``'s scale) is used as it is where the scales agree.
        """
        if rectified is not None and abs(face.mm_per_px - self.config.work_mm_per_px) < 1e-9:
            return rectified, face
        work = dataclasses.replace(face, mm_per_px=self.config.work_mm_per_px)
        k = face.mm_per_px / work.mm_per_px
        scale = np.diag([k, k, 1.0])
        return rectify_face(image, scale @ H, work), work

    def __call__(
        self,
        image: np.ndarray,
        H: np.ndarray,
        face: FaceFrame,
        cells: FaceCells,
        camera_uvd_mm: np.ndarray,
        occupied: np.ndarray | None = None,
        rectified: np.ndarray | None = None,
    ) -> HoleEvidence:
        """Run :func:`hole_evidence` on ``image`` rectified at the working scale.

        ``H`` is the face homography of ``face``; ``rectified``, the face at that scale, is
        reused where the scales agree.
        """
        small, work = self.work_face(image, H, face, rectified)
        return hole_evidence(
            small, work, cells, camera_uvd_mm, occupied=occupied, config=self.config
        )
