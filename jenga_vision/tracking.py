"""Stage 5: tracking blocks across the frames of a sequence (Wang et al. 2009, III-B-2).

Each block's snake starts from its outline in the previous frame. Tracking of a block is
suspended while the occlusion tests (:mod:`jenga_vision.occlusion`) fail; a suspended block
keeps its block and its last good pose and is reported ``occluded``, never missing and never
a detection. The tower's occupancy is carried from frame to frame: each clear cell's hole
log-odds are averaged over the frames (an exponential average with weight ``odds_weight``
for the newest), so a slot changes (a block pulled out, one put back) after a few frames of
steady evidence; a cell that something covers, or that lies next to one, keeps its state; a
recessed odd-level centre seen through a front hole is occluded when that hole's view
changes.

The appearance test compares each cell with its last clear view. The views are kept as one
reference image of the face, each cell's region refreshed whenever that cell is clear, and
the changed share of every cell is one pass over the face image.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from jenga_vision.errors import JengaError
from jenga_vision.filters import gaussian
from jenga_vision.homography import FaceFrame
from jenga_vision.layout import FaceCells
from jenga_vision.occlusion import OcclusionConfig, changed_pixels, occlusion_tests

__all__ = [
    "BlockTracker",
    "Track",
    "TrackerConfig",
    "TrackingStep",
    "blurred_face",
    "cell_index_map",
    "half_view",
    "recessed_view_rects",
]


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of the tracker.

    Parameters
    ----------
    occlusion : OcclusionConfig
        Thresholds of the occlusion tests.
    odds_weight : float
        Weight of the newest frame in each cell's running average of hole log-odds.
    patch_inset_mm : float
        The appearance test looks at each cell this far inside its edges.
    patch_blur_mm : float
        Blur of the face before it is compared (against sensor noise).
    near_mm : float
        A cell within this distance of a suspended or changed cell does not change state.
    """

    occlusion: OcclusionConfig = field(default_factory=OcclusionConfig)
    odds_weight: float = 0.3
    patch_inset_mm: float = 1.5
    patch_blur_mm: float = 1.0
    near_mm: float = 15.0

    def __post_init__(self) -> None:
        if not (0.0 < self.odds_weight <= 1.0):
            raise JengaError("odds_weight must be in (0, 1]")


@dataclass
class Track:
    """What the tracker remembers of one cell of the face."""

    occupied: int
    outline: np.ndarray | None = None
    odds: float = 0.0
    block: object | None = None


@dataclass(frozen=True, eq=False)
class TrackingStep:
    """The tracker's judgement of one frame.

    Attributes
    ----------
    suspended : numpy.ndarray of bool
        Per block on the face (the order of ``on_face``): tracking suspended.
    area_failed, cross_ratio_failed, appearance_failed : numpy.ndarray of bool
        Which test suspended it.
    changed : numpy.ndarray
        Per cell: the share of its view that changed since its last clear view.
    off_shape : numpy.ndarray of bool
        Per block on the face: its outline fails the area or cross-ratio test, whether or
        not its view changed.
    """

    suspended: np.ndarray
    area_failed: np.ndarray
    cross_ratio_failed: np.ndarray
    appearance_failed: np.ndarray
    changed: np.ndarray
    off_shape: np.ndarray


def blurred_face(face_bgr: np.ndarray, face: FaceFrame, *, blur_mm: float) -> np.ndarray:
    """The face blurred and as float32 colour + 1 (positive, for log ratios)."""
    return gaussian(face_bgr, blur_mm / face.mm_per_px).astype(np.float32) + 1.0


def half_view(view: np.ndarray, face: FaceFrame) -> tuple[np.ndarray, FaceFrame]:
    """A blurred view at half resolution (it is blurred over more than a pixel anyway)."""
    half = dataclasses.replace(face, mm_per_px=2 * face.mm_per_px)
    w, h = half.size_px
    return cv2.resize(view, (w, h), interpolation=cv2.INTER_AREA), half


def cell_index_map(face: FaceFrame, cells: FaceCells, *, inset_mm: float) -> np.ndarray:
    """An int image of the face: each pixel's visible cell index (inset), -1 elsewhere."""
    w, h = face.size_px
    out = np.full((h, w), -1, dtype=np.int64)
    for i in np.flatnonzero(~cells.recessed):
        ya, yb, xa, xb = _pixel_box(face, cells.rect_mm[i], inset_mm, (h, w))
        out[ya : max(yb, ya + 1), xa : max(xb, xa + 1)] = i
    return out


def _pixel_box(
    face: FaceFrame, rect_mm: np.ndarray, inset_mm: float, shape: tuple
) -> tuple[int, int, int, int]:
    """Rows ``ya:yb`` and columns ``xa:xb`` of a face rectangle ``(u0, v0, u1, v1)``, inset.

    Clipped to an image of ``shape``; the slices may be empty.
    """
    u0, v0, u1, v1 = rect_mm
    (xa, ya), (xb, yb) = face.mm_to_px(
        np.array([[u0 + inset_mm, v1 - inset_mm], [u1 - inset_mm, v0 + inset_mm]])
    )
    h, w = shape[:2]
    return (
        int(np.clip(round(ya), 0, h - 1)),
        int(np.clip(round(yb), 0, h)),
        int(np.clip(round(xa), 0, w - 1)),
        int(np.clip(round(xb), 0, w)),
    )


def recessed_view_rects(cells: FaceCells, camera_uvd_mm: np.ndarray) -> np.ndarray:
    """Where each recessed centre shows on the face plane, ``(u0, v0, u1, v1)`` in face mm.

    Its front face lies ``depth_mm`` behind the face plane: seen from the camera centre it
    lands scaled toward the camera's foot point, and shows only through its level's front
    hole (the front cell's rectangle). NaN rows for cells that are not recessed.
    """
    C = np.asarray(camera_uvd_mm, dtype=np.float64).reshape(-1)
    if C.shape != (3,) or not (np.all(np.isfinite(C)) and C[2] < 0):
        raise JengaError("the camera centre must be finite and in front of the face (d < 0)")
    out = np.full((len(cells), 4), np.nan)
    for i in np.flatnonzero(cells.recessed):
        u0, v0, u1, v1 = cells.rect_mm[i]
        k = -C[2] / (float(cells.depth_mm[i]) - C[2])  # the face plane over the block's plane
        a = C[:2] + (np.array([u0, v0]) - C[:2]) * k
        b = C[:2] + (np.array([u1, v1]) - C[:2]) * k
        front = cells.index(int(cells.level[i]), 0)
        f = cells.rect_mm[front] if front >= 0 else np.array([a[0], a[1], b[0], b[1]])
        out[i] = [max(a[0], f[0]), max(a[1], f[1]), min(b[0], f[2]), min(b[1], f[3])]
    return out


class BlockTracker:
    """Tracks of one sequence: a :class:`Track` per visible cell and the reference view.

    Parameters
    ----------
    config : TrackerConfig
        Settings.
    """

    def __init__(self, config: TrackerConfig = TrackerConfig()) -> None:
        self.config = config
        self.tracks: dict[int, Track] = {}
        self.reference: np.ndarray | None = None
        self._map_key: tuple | None = None
        self._map: np.ndarray | None = None

    def reset(self) -> None:
        """Forget every track."""
        self.tracks = {}
        self.reference = None

    @property
    def active(self) -> bool:
        """Whether a sequence is being tracked."""
        return bool(self.tracks)

    def cell_map(self, face: FaceFrame, cells: FaceCells) -> np.ndarray:
        """:func:`cell_index_map` of this face (cached while the geometry holds)."""
        key = (face, cells.levels, round(cells.height_mm, 6))
        if key != self._map_key:
            self._map = cell_index_map(face, cells, inset_mm=self.config.patch_inset_mm)
            self._map_key = key
        assert self._map is not None
        return self._map

    def busy_near(self, cells: FaceCells, busy: np.ndarray) -> np.ndarray:
        """Cells within ``near_mm`` of a busy (covered or suspended) cell, the busy included."""
        near = busy.copy()
        if busy.any():
            r = cells.rect_mm
            g = self.config.near_mm
            for u0, v0, u1, v1 in r[busy]:
                near |= (
                    (r[:, 0] < u1 + g)
                    & (r[:, 2] > u0 - g)
                    & (r[:, 1] < v1 + g)
                    & (r[:, 3] > v0 - g)
                )
        return near

    def evidence(
        self, cells: FaceCells, odds: np.ndarray, changed: np.ndarray
    ) -> tuple[np.ndarray, dict[int, int]]:
        """Average the frame's log-odds into the tracks'; say which cells keep their state.

        Returns the averaged log-odds (per cell) and ``{cell: state}`` for the cells near a
        changed view, whose state is carried unchanged.
        """
        c = self.config
        busy = np.nan_to_num(changed, nan=0.0) > c.occlusion.max_changed_fraction
        near = self.busy_near(cells, busy)
        out = np.array(odds, dtype=np.float64, copy=True)
        fixed: dict[int, int] = {}
        for i, tr in self.tracks.items():
            if near[i]:
                fixed[i] = tr.occupied
                out[i] = tr.odds
            elif np.isfinite(odds[i]):
                out[i] = (1 - c.odds_weight) * tr.odds + c.odds_weight * odds[i]
        return out, fixed

    def fixed(self) -> dict[int, int]:
        """The carried occupancy, ``{cell: 0 or 1}``."""
        return {i: t.occupied for i, t in self.tracks.items()}

    def starts(self, on_face: np.ndarray, snakes: np.ndarray) -> np.ndarray:
        """Snake starts: each block's last outline where it has one."""
        out = np.array(snakes, copy=True)
        for j, i in enumerate(on_face):
            tr = self.tracks.get(int(i))
            if tr is not None and tr.outline is not None and tr.outline.shape == out[j].shape:
                out[j] = tr.outline
        return out

    def changed_share(
        self,
        view: np.ndarray,
        face: FaceFrame,
        cells: FaceCells,
        camera_uvd_mm: np.ndarray | None = None,
    ) -> np.ndarray:
        """Per cell, the share of its view that changed since its last clear view.

        ``view`` and ``face`` are a :func:`half_view`; what counts as changed is
        :func:`~jenga_vision.occlusion.changed_pixels` (shadows do not). With the camera
        centre (face coordinates), a recessed centre's share is taken where it shows
        (:func:`recessed_view_rects`); without it, recessed cells get NaN. A recessed centre
        that changed counts as busy like any cell: the cells near it keep their state.
        """
        n = len(cells)
        if self.reference is None or self.reference.shape != view.shape:
            return np.full(n, np.nan)
        c = self.config.occlusion
        diff = changed_pixels(
            view,
            self.reference,
            change_tolerance=c.change_tolerance,
            shade_tolerance=c.shade_tolerance,
        )
        cmap = self.cell_map(face, cells)
        inside = cmap >= 0
        idx = cmap[inside]
        count = np.bincount(idx, minlength=n)
        hit = np.bincount(idx, weights=diff[inside], minlength=n)
        share = np.where(count > 0, hit / np.maximum(count, 1), np.nan)
        if camera_uvd_mm is not None:
            inset = self.config.patch_inset_mm
            rects = recessed_view_rects(cells, camera_uvd_mm)
            for i in np.flatnonzero(cells.recessed):
                u0, v0, u1, v1 = rects[i]
                if not (u1 - u0 > 2 * inset and v1 - v0 > 2 * inset):
                    continue
                ya, yb, xa, xb = _pixel_box(face, rects[i], inset, diff.shape)
                if xb > xa and yb > ya:
                    share[i] = float(np.mean(diff[ya:yb, xa:xb]))
        return share

    def assess(
        self,
        cells: FaceCells,
        changed: np.ndarray,
        on_face: np.ndarray,
        quads: np.ndarray,
        expected: np.ndarray,
    ) -> TrackingStep:
        """Run the occlusion tests on the blocks of this frame.

        A block's expected area and cross-ratio are those of its known corners: its nominal
        rectangle where it was fitted in this frame (``expected``). The outline tests count
        only where the block's view changed at least ``min_shape_change`` (a snake's outline
        also wavers with sensor noise on faint edges, where nothing covers the block).
        """
        c = self.config.occlusion
        tests = occlusion_tests(
            quads,
            np.asarray(expected, dtype=np.float64),
            area_tolerance=c.area_tolerance,
            cross_ratio_tolerance=c.cross_ratio_tolerance,
        )
        tracked = np.array([int(i) in self.tracks for i in on_face], dtype=bool)
        change = np.nan_to_num(changed[on_face], nan=0.0)
        appearance = (change > c.max_changed_fraction) & tracked
        moved = change >= c.min_shape_change
        area = tests.area_failed & tracked & moved
        cross = tests.cross_ratio_failed & tracked & moved
        return TrackingStep(
            area | cross | appearance, area, cross, appearance, changed, tests.suspended
        )

    def recessed_occluded(self, cells: FaceCells, step: TrackingStep) -> np.ndarray:
        """Per cell: a recessed centre whose view changed (something covers it).

        Its own share of change where it has one (where it shows through its level's front
        hole), else that front hole's.
        """
        out = np.zeros(len(cells), dtype=bool)
        c = self.config.occlusion
        for i in np.flatnonzero(cells.recessed):
            share = step.changed[i]
            if not np.isfinite(share):
                front = cells.index(int(cells.level[i]), 0)
                share = step.changed[front] if front >= 0 else np.nan
            if np.nan_to_num(share) > c.max_changed_fraction:
                out[i] = True
        return out

    def update(
        self,
        cells: FaceCells,
        face: FaceFrame,
        present: np.ndarray,
        on_face: np.ndarray,
        outlines: np.ndarray,
        step: TrackingStep | None,
        view: np.ndarray,
        blocks: dict,
        odds: np.ndarray,
        fitted: np.ndarray | None = None,
    ) -> None:
        """Carry the frame into the tracks (see the module docstring).

        Parameters
        ----------
        cells : FaceCells
            The face's cells.
        face : FaceFrame
            The geometry of ``view``.
        present : numpy.ndarray of bool
            Per cell, this frame's decision.
        on_face : numpy.ndarray of int
            Cells of the blocks refined this frame.
        outlines : numpy.ndarray
            Their refined snakes.
        step : TrackingStep or None
            This frame's tests (None on a sequence's first frame).
        view : numpy.ndarray
            This frame's :func:`half_view`.
        blocks : dict
            Reported blocks by cell index (their last good pose is kept).
        odds : numpy.ndarray
            The log-odds this frame's decision used (averaged, from :meth:`evidence`).
        fitted : numpy.ndarray, optional
            Their fitted rectangles as snakes. A clear block whose refined outline is off its
            shape keeps this instead, so that the next frame's snake does not start from a
            drifted outline (on faint edges a snake carried from frame to frame creeps).
        """
        keep = np.array(outlines, copy=True)
        if step is not None and fitted is not None and len(keep):
            keep[step.off_shape] = np.asarray(fitted)[step.off_shape]
        outline_of = {int(i): keep[j] for j, i in enumerate(on_face)}
        n = len(cells)
        busy = np.zeros(n, dtype=bool)
        steady = np.ones(n, dtype=bool)
        if step is not None:
            oc = self.config.occlusion
            busy[on_face[step.suspended]] = True
            change = np.nan_to_num(step.changed)
            busy |= change > oc.max_changed_fraction
            # Not while something is near: an occluder coming in has covered a neighbour
            # before it shows in this cell's changed share.
            steady = ~self.busy_near(cells, busy) & (change <= oc.refresh_changed_fraction)
        # The reference view: each steady cell's region takes this frame's view.
        if self.reference is None or self.reference.shape != view.shape:
            self.reference = view.copy()
        else:
            clear = np.append(steady, False)  # index -1 (outside every cell): keep
            refresh = clear[self.cell_map(face, cells)]
            np.copyto(self.reference, view, where=refresh[..., None])
        for i in np.flatnonzero(~cells.recessed):
            i = int(i)
            tr = self.tracks.get(i)
            if tr is None:
                tr = self.tracks[i] = Track(int(present[i]), outline_of.get(i))
            tr.occupied = int(present[i])
            if np.isfinite(odds[i]):
                tr.odds = float(odds[i])
            if busy[i]:
                continue  # keep the last good outline and pose
            tr.outline = outline_of.get(i)
            tr.block = blocks.get(i)
