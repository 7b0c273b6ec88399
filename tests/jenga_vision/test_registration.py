"""Face registration against known shifts of the face corners, on the committed sample frames."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from jenga_vision.errors import JengaError
from jenga_vision.homography import face_frame_for
from jenga_vision.pipeline import BlockPipeline, PipelineConfig
from jenga_vision.registration import (
    RegisterConfig,
    face_level_shifts_mm,
    face_shift_mm,
    register_face,
    shift_face_corners,
)

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample-front"


@pytest.fixture(scope="module")
def frames():
    manifest = json.loads((SAMPLE / "manifest.json").read_text())
    out = []
    for f in manifest["frames"][:3]:
        image = cv2.imread(str(SAMPLE / f["image"]), cv2.IMREAD_COLOR)
        out.append((image, f, face_frame_for(f)))
    return out


def _true_offset_mm(f: dict) -> float:
    """The median sideways offset of the visible block ends from their nominal slots (truth)."""
    w = f["face_size_mm"][0]
    return float(
        np.median(
            [
                b["center_face_mm"][0] - (b["slot"] + 0.5) * w / 3.0
                for b in f["truth"]["blocks"]
                if b["level"] % 2 == 0 and b["visible_fraction"] > 0.9 and abs(b["recess_mm"]) < 1
            ]
        )
    )


def test_the_shift_of_a_rendered_face_is_its_blocks_offset(frames):
    # The dispersed blocks stand -0.17 to +0.19 mm off their slots on these frames.
    for image, f, face in frames:
        shift = face_shift_mm(image, np.array(f["face_corners_px"]), face, search_mm=12.0)
        assert shift == pytest.approx(_true_offset_mm(f), abs=0.6), f["image"]


@pytest.mark.parametrize("offset_mm", [-9.0, -5.0, -2.0, 3.0, 7.0])
def test_corners_moved_along_the_face_are_found_back(frames, offset_mm):
    for image, f, face in frames:
        given = np.array(f["face_corners_px"])
        base = face_shift_mm(image, given, face, search_mm=12.0)
        moved = face_shift_mm(
            image, shift_face_corners(given, face, offset_mm), face, search_mm=12.0
        )
        # The tower stands -offset from the moved corners.
        assert moved - base == pytest.approx(-offset_mm, abs=0.3), f["image"]


def test_off_turns_it_off_and_bad_settings_are_refused(frames):
    image, f, face = frames[0]
    corners = shift_face_corners(np.array(f["face_corners_px"]), face, 5.0)
    assert face_shift_mm(image, corners, face, search_mm=0.0) == 0.0
    with pytest.raises(JengaError, match="search_mm"):
        RegisterConfig(search_mm=-1.0)
    with pytest.raises(JengaError, match="band"):
        RegisterConfig(search_mm=5.0, band=0.0)


def _wrong_cells(occupancy, truth) -> list[tuple[int, int]]:
    """The decided cells of ``occupancy`` that ``truth`` disagrees with."""
    return [
        (lv, s)
        for lv, row in enumerate(occupancy)
        for s, v in enumerate(row)
        if v is not None and v != truth[lv][s]
    ]


def test_the_pipeline_reads_a_face_its_corners_miss_by_6_mm_only_when_it_registers(frames):
    image, f, face = frames[0]
    truth = f["truth"]["occupancy"]
    moved = {**f, "face_corners_px": shift_face_corners(np.array(f["face_corners_px"]), face, 6.0)}

    def wrong(config: PipelineConfig) -> tuple[int, float]:
        result = BlockPipeline(config).process(image, moved)
        return len(_wrong_cells(result.occupancy, truth)), result.face_shift_mm

    registered, shift = wrong(PipelineConfig(register=RegisterConfig(search_mm=12.0)))
    unregistered, none = wrong(PipelineConfig(register=RegisterConfig(search_mm=0.0)))
    assert shift == pytest.approx(-6.0 + _true_offset_mm(f), abs=0.6) and none == 0.0
    assert registered == 0
    assert unregistered >= 3


@pytest.mark.parametrize("bottom_mm, top_mm", [(-3.0, 3.0), (2.0, -2.5), (0.0, 5.0)])
def test_a_leaning_face_is_found_back_as_its_line(frames, bottom_mm, top_mm):
    for image, f, face in frames:
        given = np.array(f["face_corners_px"])
        base = register_face(image, given, face, search_mm=8.0, max_lean_mm=6.0)
        leaned = shift_face_corners(given, face, (bottom_mm, top_mm))
        found = register_face(image, leaned, face, search_mm=8.0, max_lean_mm=6.0)
        # The tower stands -shift from the moved corners, at both ends.
        assert found.split == 0
        got = np.subtract(found.line_mm, base.line_mm)
        np.testing.assert_allclose(got, [-bottom_mm, -top_mm], atol=0.4, err_msg=f["image"])


def test_without_a_lean_every_level_gets_one_shift(frames):
    image, f, face = frames[0]
    leaned = shift_face_corners(np.array(f["face_corners_px"]), face, (-3.0, 3.0))
    found = register_face(image, leaned, face, search_mm=8.0, max_lean_mm=0.0)
    assert found.line_mm[0] == found.line_mm[1]
    shifts = face_level_shifts_mm(image, leaned, face, search_mm=8.0, max_lean_mm=6.0)
    # Per level, the line at the level's middle: +3 at the bottom to -3 at the top.
    assert shifts[0] == pytest.approx(3.0 - 6.0 * 0.5 / face.levels, abs=0.5)
    assert np.all(np.diff(shifts) < 0)
    with pytest.raises(JengaError, match="max_lean_mm"):
        RegisterConfig(max_lean_mm=-1.0)
    # A search narrower than a pixel of the strip has nothing to choose from.
    assert register_face(image, leaned, face, search_mm=0.3, max_lean_mm=6.0).line_mm == (0, 0)


def test_a_face_leaning_3_mm_each_way_is_read_right_only_with_the_lean(frames):
    """Corners 3 mm off the other way at the top than at the bottom: one shift fits neither
    end (measured: 2 cells wrong with one shift, 1 as given, none with the lean). Centres are
    reported in the face of the corners given."""
    image, f, face = frames[0]
    truth = f["truth"]["occupancy"]
    leaned = {
        **f,
        "face_corners_px": shift_face_corners(np.array(f["face_corners_px"]), face, (-3.0, 3.0)),
    }

    def read(config: PipelineConfig):
        result = BlockPipeline(config).process(image, leaned)
        return _wrong_cells(result.occupancy, truth), result

    wrong_lean, lean = read(PipelineConfig())
    wrong_one, _ = read(PipelineConfig(register=RegisterConfig(max_lean_mm=0.0)))
    assert wrong_lean == [] and len(wrong_one) >= 2
    assert lean.face_lean_mm < -4.5
    by_name = {b["name"]: b for b in f["truth"]["blocks"]}
    errors = []
    for b in lean.blocks:
        t = by_name.get(b.name)
        if t is None or b.recessed or t["visible_fraction"] < 0.9:
            continue
        u_true, v_true = t["center_face_mm"]
        # The given face stands 3 mm right of the true one at the bottom, 3 mm left at the top.
        u_given = u_true + 3.0 - 6.0 * v_true / face.height_mm
        errors.append(np.hypot(b.center_face_mm[0] - u_given, b.center_face_mm[1] - v_true))
    assert np.median(errors) < 0.6
