"""The top's end edges against drawn squares whose shift is known to a hundredth of a pixel.

The square is drawn 16 times finer and averaged down (an anti-aliased edge), at 0.5 mm a
pixel, so that a shift in millimetres is exact.
"""

import math

import cv2
import numpy as np
import pytest

from jenga_vision.errors import JengaError
from jenga_vision.motion import TowerRegion
from jenga_vision.top_edges import (
    EndSampler,
    block_along_mm,
    end_profiles,
    pooled,
    profile_shift_mm,
)

MM_PER_PX = 0.5
SIDE_MM = 75.0
FINE = 16


def _square_corners_px(angle_deg: float, shift_mm=(0.0, 0.0)) -> np.ndarray:
    """Image corners of the top square (plane x right, y down in the image), turned."""
    h = SIDE_MM / 2.0
    plane = np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) + np.asarray(shift_mm)
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return plane @ rot.T / MM_PER_PX + [110.0, 110.0]


def _draw(corners_px: np.ndarray, *, seams: bool = True) -> np.ndarray:
    """A bright square on a dark ground with two darker seams along plane y, anti-aliased."""
    fine = np.full((220 * FINE, 220 * FINE), 40, np.uint8)
    pts = np.round(corners_px * FINE).astype(np.int32)
    cv2.fillPoly(fine, [pts], 170)
    if seams:
        for frac in (1 / 3, 2 / 3):
            a = corners_px[0] + frac * (corners_px[1] - corners_px[0])
            b = corners_px[3] + frac * (corners_px[2] - corners_px[3])
            cv2.line(fine, tuple(np.round(a * FINE).astype(int)),
                     tuple(np.round(b * FINE).astype(int)), 110, FINE)  # fmt: skip
    return cv2.resize(fine, (220, 220), interpolation=cv2.INTER_AREA).astype(np.float32)


def _sampler(angle_deg: float, along_axis: int) -> EndSampler:
    region = TowerRegion.from_top_corners(_square_corners_px(angle_deg), SIDE_MM)
    return EndSampler.for_top(
        region,
        along_axis=along_axis,
        half_length_mm=SIDE_MM / 2.0,
        block_centres_mm=[-25.0, 0.0, 25.0],
        block_half_width_mm=9.0,
    )


def _along(sampler, reference, current) -> float:
    ref, cur = end_profiles(reference, sampler), end_profiles(current, sampler)
    clear = ref.contrast >= 15.0
    step = sampler.step_mm
    out = block_along_mm(
        pooled(ref, clear, step_mm=step),
        pooled(cur, clear, step_mm=step),
        step_mm=step,
        min_contrast_per_mm=15.0,
    )
    return float(out[0])


@pytest.mark.parametrize("shift_mm", [-1.5, -0.4, 0.1, 0.25, 1.2])
def test_a_profile_shift_is_recovered(shift_mm):
    s = np.arange(81) * 0.1
    edge = lambda x: 40 + 130 / (1 + np.exp((x - 4.0) / 0.4))  # noqa: E731
    assert profile_shift_mm(edge(s), edge(s - shift_mm), step_mm=0.1) == pytest.approx(
        shift_mm, abs=0.005
    )


@pytest.mark.parametrize("angle_deg", [-4.0, 5.0, 33.0])
@pytest.mark.parametrize("shift_mm", [0.12, 0.5, -1.2])
def test_the_ends_read_a_shift_along_the_blocks(angle_deg, shift_mm):
    """Along plane x (the blocks' length when they lie along x): both ends move alike."""
    sampler = _sampler(angle_deg, along_axis=0)
    reference = _draw(_square_corners_px(angle_deg))
    current = _draw(_square_corners_px(angle_deg, (shift_mm, 0.0)))
    assert _along(sampler, reference, current) == pytest.approx(shift_mm, abs=0.03)


@pytest.mark.parametrize("angle_deg", [-4.0, 5.0])
def test_a_shift_across_the_blocks_moves_no_end(angle_deg):
    """Across the blocks the ends only slide along themselves: they read no motion."""
    sampler = _sampler(angle_deg, along_axis=0)
    reference = _draw(_square_corners_px(angle_deg))
    current = _draw(_square_corners_px(angle_deg, (0.0, 0.3)))
    assert abs(_along(sampler, reference, current)) < 0.03


def test_the_phases_count_how_far_an_end_slants_off_the_pixel_grid():
    # Each end's lines span -34 to 34 mm (the blocks at -25, 0, 25, 9 mm each way of
    # them), at 0.5 mm a pixel 136 px of edge.
    assert np.all(_sampler(0.0, along_axis=0).phases < 0.5)
    slanted = _sampler(4.0, along_axis=0).phases
    assert slanted == pytest.approx([136 * math.sin(math.radians(4.0))] * 2, rel=0.02)


def test_an_end_without_an_edge_is_not_read():
    """A missing block (no bright end there) leaves its end out; the others still read."""
    sampler = _sampler(5.0, along_axis=0)
    reference = _draw(_square_corners_px(5.0))
    blank = np.full_like(reference, 40.0)
    profiles = end_profiles(blank, sampler)
    assert np.all(profiles.contrast < 15.0)
    ref = end_profiles(reference, sampler)
    cur = end_profiles(_draw(_square_corners_px(5.0, (0.5, 0.0))), sampler)
    # Both ends of block 0 hidden in the reference: it is unseen, the others read 0.5 mm.
    ref.contrast[:, 0] = 0.0
    reading = block_along_mm(ref, cur, step_mm=sampler.step_mm, min_contrast_per_mm=15.0)
    assert np.isnan(reading[0])
    assert reading[1:] == pytest.approx([0.5, 0.5], abs=0.05)


def test_of_two_ends_that_disagree_the_smaller_is_kept():
    """What lies beyond one end may move (a block sliding out below): the cautious reading."""
    sampler = _sampler(5.0, along_axis=0)
    reference = _draw(_square_corners_px(5.0))
    ref = end_profiles(reference, sampler)
    cur = end_profiles(_draw(_square_corners_px(5.0, (0.3, 0.0))), sampler)
    # The positive end's profile of every block is replaced by one 1.5 mm out.
    far = end_profiles(_draw(_square_corners_px(5.0, (1.5, 0.0))), sampler)
    cur.values[1] = far.values[1]
    reading = block_along_mm(ref, cur, step_mm=sampler.step_mm, min_contrast_per_mm=15.0)
    assert reading == pytest.approx([0.3, 0.3, 0.3], abs=0.05)


def test_bad_input_is_a_clear_error():
    region = TowerRegion.from_top_corners(_square_corners_px(0.0), SIDE_MM)
    with pytest.raises(JengaError, match="along_axis"):
        EndSampler.for_top(
            region, along_axis=2, half_length_mm=37.5, block_centres_mm=[0.0],
            block_half_width_mm=9.0,
        )  # fmt: skip
    with pytest.raises(JengaError, match="grey"):
        end_profiles(np.zeros((4, 4, 3), np.uint8), _sampler(0.0, along_axis=0))
