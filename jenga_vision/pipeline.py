"""The whole block pipeline of Wang et al. (2009, III-B) on one frame or a sequence.

Stages, each a pure function with a thin stage object holding its config:

1. face homography and rectification (:mod:`jenga_vision.homography`);
2. candidates: grayscale, Gaussian blur, Canny, dilation, ``findContours``, area and shape
   filter (:mod:`jenga_vision.candidates`);
3. assignment to levels and slots, hole evidence, inference from the tower's structure
   (:mod:`jenga_vision.holes`, :mod:`jenga_vision.assignment`);
4. batched active-contour refinement (:mod:`jenga_vision.snakes`);
5. tracking across a sequence with the area and cross-ratio occlusion tests
   (:mod:`jenga_vision.occlusion`);
6. pose: centre in face mm, four image corners (:mod:`jenga_vision.pose`).

:class:`BlockPipeline` runs them on a frame (an image and its manifest entry) and returns a
:class:`FrameResult`; with ``track=True`` it carries each block from frame to frame, its snake
starting from its last outline.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from jenga_vision.assignment import (
    AssignmentConfig,
    cell_candidates,
    decide_occupancy,
    hole_log_odds,
)
from jenga_vision.camera_geometry import (
    camera_center_face_mm,
    face_to_image_homography,
    intrinsics_of,
    project_face_points,
)
from jenga_vision.candidates import CandidateConfig, CandidateLocator, Candidates
from jenga_vision.errors import JengaError
from jenga_vision.holes import HoleConfig, HoleEvidence, HoleEvidenceStage
from jenga_vision.homography import (
    FaceFrame,
    FaceRectifier,
    RectifyConfig,
    face_homography,
    face_to_image,
    rectify_face,
)
from jenga_vision.layout import FaceCells, face_cells
from jenga_vision.pose import PoseConfig, PoseEstimator
from jenga_vision.registration import (
    RegisterConfig,
    register_face,
    shift_face_corners,
)
from jenga_vision.snakes import SnakeConfig, SnakeRefiner, rectangle_snakes
from jenga_vision.tower import TowerSpec, block_name
from jenga_vision.tracking import (
    BlockTracker,
    TrackerConfig,
    TrackingStep,
    blurred_face,
    half_view,
)

__all__ = [
    "STAGES",
    "BadImageError",
    "BlockPipeline",
    "BlockResult",
    "FrameDebug",
    "FrameResult",
    "PipelineConfig",
    "check_image",
]

STAGES = ("rectify", "candidates", "holes", "assignment", "pose", "snakes", "tracking", "report")


class BadImageError(JengaError):
    """An image the pipeline cannot read: not 8-bit, not colour, empty."""


def check_image(image: object) -> np.ndarray:
    """Return ``image`` as a BGR uint8 array, or raise :class:`BadImageError` saying why.

    Colour images with an alpha channel lose it; grayscale and 16-bit images are refused
    (the pipeline's thresholds are for 8-bit colour, and a silent conversion would hide a
    camera set up wrong).
    """
    if not isinstance(image, np.ndarray) or image.size == 0:
        raise BadImageError("the image is empty")
    if image.dtype != np.uint8:
        raise BadImageError(f"the image is {image.dtype}, not 8-bit (uint8); convert it first")
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        raise BadImageError("the image is grayscale; the pipeline needs a colour (BGR) image")
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise BadImageError(f"the image has shape {image.shape}, not (H, W, 3)")
    if image.shape[0] < 16 or image.shape[1] < 16:
        raise BadImageError(f"the image is too small ({image.shape[1]}x{image.shape[0]})")
    return image[:, :, :3] if image.shape[2] == 4 else image


@dataclass(frozen=True)
class PipelineConfig:
    """Every stage's settings, and the tower the face belongs to."""

    rectify: RectifyConfig = field(default_factory=RectifyConfig)
    register: RegisterConfig = field(default_factory=RegisterConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    holes: HoleConfig = field(default_factory=HoleConfig)
    assignment: AssignmentConfig = field(default_factory=AssignmentConfig)
    snakes: SnakeConfig = field(default_factory=SnakeConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    tracking: TrackerConfig = field(default_factory=TrackerConfig)
    tower: TowerSpec = field(default_factory=TowerSpec)
    second_look: bool = False


@dataclass(frozen=True)
class BlockResult:
    """One reported block (the ``blocks`` entries of ``jenga-detections/1``)."""

    name: str
    level: int
    slot: int
    state: str
    score: float
    center_face_mm: tuple[float, float]
    corners_px: tuple[tuple[float, float], ...]
    recessed: bool = False

    def to_dict(self) -> dict:
        """The contract's JSON object."""
        return {
            "name": self.name,
            "center_face_mm": [round(v, 3) for v in self.center_face_mm],
            "corners_px": [[round(x, 3), round(y, 3)] for x, y in self.corners_px],
            "state": self.state,
            "score": round(self.score, 4),
        }


@dataclass(frozen=True, eq=False)
class FrameDebug:
    """What a recording shows of a frame: the intermediate images and decisions."""

    face: FaceFrame
    homography: np.ndarray
    rectified: np.ndarray
    edges: np.ndarray
    candidates: Candidates
    cells: FaceCells
    log_odds: np.ndarray
    outlines_px: np.ndarray
    outline_names: list
    tracking: TrackingStep | None
    evidence: HoleEvidence | None = None
    has_candidate: np.ndarray | None = None


@dataclass
class FrameResult:
    """The pipeline's answer for one frame."""

    occupancy: list
    blocks: list
    timing_ms: dict
    debug: FrameDebug | None = None
    # How far registration moved the face from its given corners (mm, to the right, at the
    # face's middle height), its lean (the top's shift less the bottom's), and each level's
    # shift (the levels below a slide were read at their own).
    face_shift_mm: float = 0.0
    face_lean_mm: float = 0.0
    level_shifts_mm: tuple[float, ...] | None = None

    def to_dict(self, image: str) -> dict:
        """The contract's frame object."""
        return {
            "image": image,
            "occupancy": self.occupancy,
            "blocks": [b.to_dict() for b in self.blocks],
            "timing_ms": {k: round(v, 3) for k, v in self.timing_ms.items()},
        }


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -30, 30)))


class BlockPipeline:
    """Stages 1-6 on frames; holds the stage objects and, for sequences, the tracks.

    Parameters
    ----------
    config : PipelineConfig
        Settings of every stage.
    """

    def __init__(self, config: PipelineConfig = PipelineConfig()) -> None:
        self.config = config
        self.rectifier = FaceRectifier(config.rectify)
        self.locator = CandidateLocator(config.candidates)
        self.holes = HoleEvidenceStage(config.holes)
        self.refiner = SnakeRefiner(config.snakes)
        self.poser = PoseEstimator(config.pose)
        self.tracker = BlockTracker(config.tracking)
        self._cells_key: FaceFrame | None = None
        self._cells: FaceCells | None = None
        self._sequence_line: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget all tracks (a new sequence starts)."""
        self.tracker.reset()
        self._sequence_line = None

    def cells_for(self, face: FaceFrame) -> FaceCells:
        """The cells of ``face`` (cached while the geometry stays the same)."""
        if face != self._cells_key:
            self._cells = face_cells(face, self.config.tower)
            self._cells_key = face
        assert self._cells is not None
        return self._cells

    def process(
        self, image: np.ndarray, frame: dict, *, track: bool = False, debug: bool = False
    ) -> FrameResult:
        """Run the pipeline on one frame.

        Parameters
        ----------
        image : numpy.ndarray
            The frame, BGR uint8.
        frame : dict
            Its manifest entry: ``face_corners_px``, ``face_levels``, optionally
            ``face_size_mm`` and ``camera_model``.
        track : bool
            Carry blocks over from the previous frame (a sequence); the first frame of a
            sequence, or any frame without tracks, is detected from scratch.
        debug : bool
            Keep the intermediate images in :attr:`FrameResult.debug`.

        Raises
        ------
        JengaError
            For a bad image or degenerate face corners (one line, saying why).
        """
        cfg = self.config
        clock = time.perf_counter
        t_start = clock()
        image = check_image(image)
        corners = frame.get("face_corners_px")
        if corners is None:
            raise JengaError("the frame has no face_corners_px")
        camera_name = frame.get("camera", "front")
        if isinstance(camera_name, str) and camera_name != "front":
            raise JengaError(
                f"the frame is from the {camera_name!r} camera; the block pipeline reads the "
                "front face"
            )
        face = self.rectifier.face_frame(frame, cfg.tower)
        corners = self.rectifier.corners(corners)
        if cfg.register.search_mm <= 0:
            return self._read(image, frame, face, corners, (0.0, 0.0), track, debug, t_start)
        reg = cfg.register
        options = {"search_mm": reg.search_mm, "mm_per_px": reg.mm_per_px, "band": reg.band}
        options["max_lean_mm"] = reg.max_lean_mm
        if track:
            # A sequence's tracks live on one face, registered on its first frame: later ones
            # may hold an occluder, whose edges the boundaries' gradient would follow.
            if self._sequence_line is None:
                found = register_face(image, corners, face, split=False, **options)
                self._sequence_line = found.line_mm
            line = self._sequence_line
            return self._read(image, frame, face, corners, line, track, debug, t_start)
        found = register_face(image, corners, face, split=reg.split, **options)
        upper = self._read(image, frame, face, corners, found.line_mm, False, debug, t_start)
        upper.level_shifts_mm = tuple(float(v) for v in found.level_shifts_mm(face.levels))
        if not found.split:
            return upper
        # The tower slid: the levels below the slide are read at their own shift.
        low = (found.lower_mm, found.lower_mm)
        lower = self._read(image, frame, face, corners, low, False, False, clock())
        split = found.split
        upper.occupancy[:split] = lower.occupancy[:split]
        upper.blocks = [b for b in lower.blocks if b.level < split] + [
            b for b in upper.blocks if b.level >= split
        ]
        for key, ms in lower.timing_ms.items():
            upper.timing_ms[key] = upper.timing_ms.get(key, 0.0) + ms
        return upper

    def _read(
        self,
        image: np.ndarray,
        frame: dict,
        face: FaceFrame,
        corners: np.ndarray,
        shift: tuple[float, float],
        track: bool,
        debug: bool,
        t_start: float,
    ) -> FrameResult:
        """Stages 1-6 on a frame whose face has ``corners``, moved sideways by ``shift``.

        ``shift`` is the move of the face's bottom edge and of its top edge (mm); the centres
        reported are in the face of the given corners all the same.
        """
        cfg = self.config
        clock = time.perf_counter
        timing: dict[str, float] = {}
        h_img, w_img = image.shape[:2]
        corners = shift_face_corners(corners, face, shift)
        H = face_homography(corners, face, image_size=(w_img, h_img))
        rect = rectify_face(image, H, face)
        gray = cv2.cvtColor(rect, cv2.COLOR_BGR2GRAY)
        cells = self.cells_for(face)
        t1 = clock()
        timing["rectify"] = t1 - t_start

        maps, cands = self.locator(gray, face, cells)
        t2 = clock()
        timing["candidates"] = t2 - t1

        G = face_to_image_homography(H, face)
        K = intrinsics_of(frame, G, (w_img, h_img))
        camera = camera_center_face_mm(G, K)
        if not (camera[2] < 0 and np.all(np.isfinite(camera))):
            raise JengaError("the camera does not face the front face (corners mirrored?)")
        evidence = self.holes(image, H, face, cells, camera, rectified=rect)
        t3 = clock()
        timing["holes"] = t3 - t2

        n = len(cells)
        has = cell_candidates(cands.cell, n)
        odds = hole_log_odds(evidence, has, cfg.assignment)
        if cfg.second_look:
            # Look again with the first decision as the tower around each hole: neighbouring
            # holes change what a hole shows.
            first = decide_occupancy(cells, odds, has, config=cfg.assignment)
            model = np.array([[1 if v is None else v for v in row] for row in first.occupancy])
            if not model.all():
                evidence = self.holes(image, H, face, cells, camera, occupied=model, rectified=rect)
                odds = hole_log_odds(evidence, has, cfg.assignment)
        tracking = track and self.tracker.active
        view = view_face = changed = None
        t_track = clock()
        if track:
            tc = cfg.tracking
            if evidence.blurred is None or abs(tc.patch_blur_mm - cfg.holes.blur_sigma_mm) > 1e-9:
                full_view = blurred_face(rect, face, blur_mm=tc.patch_blur_mm)
            else:
                full_view = evidence.blurred.astype(np.float32) + 1.0  # as blurred_face gives it
            view, view_face = half_view(full_view, face)
        if tracking:
            # In a sequence the evidence of the frames adds up (a running average of each
            # clear cell's log-odds); cells something covers keep their state.
            changed = self.tracker.changed_share(view, view_face, cells, camera)
            odds, fixed = self.tracker.evidence(cells, odds, changed)
        else:
            fixed = None
        tracking_s = clock() - t_track
        decision = decide_occupancy(cells, odds, has, config=cfg.assignment, fixed=fixed)
        t4 = clock()
        timing["assignment"] = t4 - t3

        # Positions of the blocks on the face plane, then their snakes from there (or, in a
        # sequence, from their last outline).
        s = face.mm_per_px
        on_face = np.flatnonzero(decision.present & ~cells.recessed)
        fit = self.poser.fit(gray, face, cells, on_face)
        t5 = clock()
        timing["pose"] = t5 - t4

        fitted, side = rectangle_snakes(fit.rect_px, cfg.snakes.points_per_side)
        start = self.tracker.starts(on_face, fitted) if tracking else fitted
        # Edges attract only near where the blocks were fitted, whatever the starts.
        forces = self.refiner.forces(maps.edges, s, fitted)
        refined = self.refiner(start, forces)
        quads = self.poser.outlines(refined, side)
        t6 = clock()
        timing["snakes"] = t6 - t5

        step = None
        occluded_recessed = np.zeros(n, dtype=bool)
        if tracking:
            r = fit.rect_px
            expected = np.stack([r[:, [0, 3]], r[:, [2, 3]], r[:, [2, 1]], r[:, [0, 1]]], axis=1)
            step = self.tracker.assess(cells, changed, on_face, quads, expected)
            occluded_recessed = self.tracker.recessed_occluded(cells, step)
        suspended = step.suspended if step is not None else np.zeros(len(on_face), bool)
        t_report = clock()
        blocks = self._report(
            face,
            H,
            G,
            K,
            cells,
            decision,
            odds,
            on_face,
            fit,
            suspended,
            tracking,
            occluded_recessed,
            shift,
        )
        report_s = clock() - t_report
        if track:
            by_cell = {cells.index(b.level, b.slot): b for b in blocks if not b.recessed}
            self.tracker.update(
                cells,
                view_face,
                decision.present,
                on_face,
                refined,
                step,
                view,
                by_cell,
                odds,
                fitted=fitted,
            )
        t7 = clock()
        timing["assignment"] -= tracking_s
        timing["tracking"] = tracking_s + (t7 - t6) - report_s
        timing["report"] = report_s
        timing["total"] = t7 - t_start
        timing_ms = {key: v * 1000.0 for key, v in timing.items()}
        dbg = None
        if debug:
            dbg = FrameDebug(
                face,
                H,
                rect,
                maps.edges,
                cands,
                cells,
                odds,
                refined,
                [block_name(int(cells.level[i]), int(cells.slot[i])) for i in on_face],
                step,
                evidence,
                has,
            )
        return FrameResult(
            decision.occupancy,
            blocks,
            timing_ms,
            dbg,
            face_shift_mm=0.5 * (shift[0] + shift[1]),
            face_lean_mm=shift[1] - shift[0],
        )

    @staticmethod
    def _rects_px(face: FaceFrame, rects_mm: np.ndarray) -> np.ndarray:
        """Cell rectangles (u0, v0, u1, v1) mm to (x0, y0, x1, y1) rectified pixels."""
        tl = face.mm_to_px(rects_mm[:, [0, 3]])
        br = face.mm_to_px(rects_mm[:, [2, 1]])
        return np.column_stack([tl, br])

    def _report(
        self,
        face: FaceFrame,
        H: np.ndarray,
        G: np.ndarray,
        K: np.ndarray,
        cells: FaceCells,
        decision,
        odds: np.ndarray,
        on_face: np.ndarray,
        fit,
        suspended: np.ndarray,
        tracking: bool,
        occluded_recessed: np.ndarray,
        shift: tuple[float, float],
    ) -> list[BlockResult]:
        out: list[BlockResult] = []

        def given(uv: np.ndarray) -> np.ndarray:
            # Face mm of the registered face back to the face of the given corners.
            uv = np.array(uv, dtype=np.float64)
            uv[..., 0] += shift[0] + (shift[1] - shift[0]) * uv[..., 1] / face.height_mm
            return uv

        r = fit.rect_px
        quad = np.stack([r[:, [0, 3]], r[:, [2, 3]], r[:, [2, 1]], r[:, [0, 1]]], axis=1)
        corners_img = face_to_image(H, face, face.px_to_mm(quad)) if len(quad) else quad
        score = _sigmoid(-np.nan_to_num(odds, nan=0.0))
        for j, i in enumerate(on_face):
            lv, sl = int(cells.level[i]), int(cells.slot[i])
            u, v = given(fit.center_mm[j])
            centre = (float(u), float(v))
            corners = tuple((float(x), float(y)) for x, y in corners_img[j])
            sc = float(score[i])
            if tracking:
                state = "occluded" if suspended[j] else "tracked"
                tr = self.tracker.tracks.get(int(i))
                if suspended[j] and tr is not None and isinstance(tr.block, BlockResult):
                    last = tr.block
                    centre, corners, sc = last.center_face_mm, last.corners_px, last.score
            else:
                state = decision.state[i] or "inferred"
            out.append(BlockResult(block_name(lv, sl), lv, sl, state, sc, centre, corners))
        rec = np.flatnonzero(decision.present & cells.recessed)
        if len(rec):
            rmm = cells.rect_mm[rec]
            depth = cells.depth_mm[rec]
            pts = np.stack(
                [
                    np.column_stack([rmm[:, 0], rmm[:, 1], depth]),
                    np.column_stack([rmm[:, 2], rmm[:, 1], depth]),
                    np.column_stack([rmm[:, 2], rmm[:, 3], depth]),
                    np.column_stack([rmm[:, 0], rmm[:, 3], depth]),
                ],
                axis=1,
            )
            img_pts = project_face_points(G, K, pts)
            centres = given(cells.center_mm[rec])
            for j, i in enumerate(rec):
                lv, sl = int(cells.level[i]), int(cells.slot[i])
                front = cells.index(lv, 0)
                sc = float(score[front]) if front >= 0 else 1.0
                out.append(
                    BlockResult(
                        block_name(lv, sl),
                        lv,
                        sl,
                        "occluded" if occluded_recessed[i] else "inferred",
                        sc,
                        (float(centres[j, 0]), float(centres[j, 1])),
                        tuple((float(x), float(y)) for x, y in img_pts[j]),
                        recessed=True,
                    )
                )
        out.sort(key=lambda b: (b.level, b.slot))
        return out
