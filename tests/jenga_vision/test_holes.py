import cv2
import numpy as np
import pytest

from jenga_vision.assignment import cue_inputs
from jenga_vision.errors import JengaError
from jenga_vision.holes import (
    FACE_FRONT,
    FACE_SIDE,
    FACE_TOP,
    hole_evidence,
    trace_face_rays,
    trace_hole_rays,
)
from jenga_vision.homography import FaceFrame
from jenga_vision.layout import face_cells

FACE = FaceFrame(75.2, 270.0, 18)
CELLS = face_cells(FACE)
GEOM = dict(width_mm=CELLS.width_mm, level_height_mm=CELLS.height_mm, pitch_mm=CELLS.pitch_mm)
# The renderer's front camera, from the right and above the lower levels.
CAMERA = np.array([263.5, 253.8, -531.3])


def _points_in(level, slot, n=200, seed=0):
    i = CELLS.index(level, slot)
    u0, v0, u1, v1 = CELLS.rect_mm[i]
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(u0 + 0.5, u1 - 0.5, n), rng.uniform(v0 + 0.5, v1 - 0.5, n)])


@pytest.mark.parametrize("camera", [CAMERA, np.array([-180.0, 120.0, -600.0])])
def test_closed_form_hole_rays_match_the_general_tracer(camera):
    full = np.ones((18, 3), bool)
    for level in range(18):
        for slot in range(3) if level % 2 == 0 else [0]:
            pts = _points_in(level, slot, 150, seed=level * 3 + slot)
            removed = np.full(len(pts), level * 3 + slot)
            general = trace_face_rays(pts, camera, full, removed=removed, **GEOM)
            closed = trace_hole_rays(
                pts, camera, np.full(len(pts), level), np.full(len(pts), slot), levels=18, **GEOM
            )
            np.testing.assert_array_equal(closed, general)


def test_an_odd_level_hole_shows_its_recessed_centre_floor_and_background():
    pts = _points_in(5, 0, 2000)
    labels = trace_hole_rays(pts, CAMERA, np.full(2000, 5), np.zeros(2000, int), levels=18, **GEOM)
    kinds = set(labels.tolist())
    assert (5 * 3 + 1) * 3 + FACE_FRONT in kinds  # the centre block, recessed
    assert any(k >= 0 and k // 9 == 4 and k % 3 == FACE_TOP for k in kinds)  # level 4's tops
    assert -1 in kinds  # through the open left end: background
    # The camera is to the right: the background shows on the left, the centre on the right.
    left = pts[:, 0] < 5
    assert np.mean(labels[left] == -1) > 0.5
    right = pts[:, 0] > 40
    assert np.all(labels[right] != -1)


def test_an_even_hole_shows_its_left_neighbours_side_when_the_camera_is_on_the_right():
    pts = _points_in(14, 1, 500)
    labels = trace_hole_rays(pts, CAMERA, np.full(500, 14), np.ones(500, int), levels=18, **GEOM)
    wall = (14 * 3 + 0) * 3 + FACE_SIDE
    assert np.mean(labels == wall) > 0.5
    # Slot 0's hole has no left neighbour: background instead.
    pts0 = _points_in(14, 0, 500)
    lab0 = trace_hole_rays(pts0, CAMERA, np.full(500, 14), np.zeros(500, int), levels=18, **GEOM)
    assert np.mean(lab0 == -1) > 0.5


def test_a_full_tower_shows_its_front_faces():
    pts = _points_in(3, 0, 100)
    labels = trace_face_rays(pts, CAMERA, np.ones((18, 3), bool), **GEOM)
    assert np.all(labels == (3 * 3 + 0) * 3 + FACE_FRONT)


def test_a_hole_level_outside_the_tower_is_a_clear_error():
    pts = _points_in(3, 0, 10)
    with pytest.raises(JengaError, match=r"hole levels must lie in 0\.\.17"):
        trace_hole_rays(pts, CAMERA, np.full(10, 18), np.zeros(10, int), levels=18, **GEOM)


def _evidence(image, camera=CAMERA):
    rect = cv2.resize(image, FACE.size_px, interpolation=cv2.INTER_NEAREST)
    return hole_evidence(rect, FACE, CELLS, camera)


def test_a_one_surface_partition_applies_no_r2_and_the_layout_cache_changes_nothing():
    rng = np.random.default_rng(0)
    image = rng.integers(60, 200, (40, 16, 3), dtype=np.uint8)
    first, again = _evidence(image), _evidence(image)
    for name in ("partition_r2", "partition_minor", "wall_error", "interior_error", "albedo"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    minor = first.partition_minor
    visible = ~CELLS.recessed
    assert np.all(np.isnan(minor[~visible])) and np.all(
        (minor[visible] >= 0) & (minor[visible] < 1)
    )
    one = visible & (minor == 0)
    assert one.any() and (visible & (minor > 0.05)).any()
    # Level 16 is at the camera's height: a hole there is a level tunnel whose rays meet no
    # floor or ceiling, and L16S1's sees its left neighbour's side only (the camera is right).
    assert minor[CELLS.index(16, 1)] == 0 and minor[CELLS.index(14, 1)] > 0.05
    values, applies = cue_inputs(first)
    assert not applies[0, one].any() and applies[0, visible & (minor >= 0.05)].all()
    assert np.isnan(values[0, one]).all()
    # Another camera, another partition, on the same cached grid.
    other = _evidence(image, np.array([-180.0, 120.0, -600.0]))
    assert not np.array_equal(other.partition_minor, minor, equal_nan=True)


def test_the_step_past_the_outer_edge_tells_a_camera_side_hole_from_its_block():
    """On the committed sample frames (camera on the right): a hole in a slot at the face's
    edge shows its neighbour's side on both sides of the edge, so no step (measured 0.04-0.35
    of a block's), while a block shows its end against its own side (0.67-1.43)."""
    import json
    from pathlib import Path

    from jenga_vision.pipeline import BlockPipeline

    sample = Path(__file__).resolve().parents[2] / "datasets" / "sample-front"
    manifest = json.loads((sample / "manifest.json").read_text())
    holes, blocks = [], []
    for f in manifest["frames"]:
        image = cv2.imread(str(sample / f["image"]), cv2.IMREAD_COLOR)
        debug = BlockPipeline().process(image, f, debug=True).debug
        cells, step = debug.cells, debug.evidence.side_step
        occ = f["truth"]["occupancy"]
        applies = np.flatnonzero(np.isfinite(step))
        assert len(applies) >= 15, f["image"]
        for i in applies:
            present = occ[cells.level[i]][cells.slot[i]]
            (blocks if present else holes).append(step[i])
    assert len(holes) >= 10 and len(blocks) >= 40
    assert max(holes) < 0.45 < 0.6 < min(blocks)
