import numpy as np
import pytest

from jenga_vision.occlusion import (
    appearance_change,
    changed_pixels,
    cross_ratio,
    occlusion_tests,
    quad_area,
)


def _rect(x0, y0, x1, y1):
    # BL, BR, TR, TL with y down.
    return np.array([[x0, y1], [x1, y1], [x1, y0], [x0, y0]], float)


def test_cross_ratio_of_a_rectangle_is_one_plus_aspect_squared():
    for w, h in ((50, 30), (150, 30), (20, 20)):
        cr = cross_ratio(_rect(0, 0, w, h))
        assert cr.real == pytest.approx(1 + (w / h) ** 2) and abs(cr.imag) < 1e-9
        # It does not change with translation or scale.
        assert cross_ratio(_rect(7, 9, 7 + 3 * w, 9 + 3 * h)) == pytest.approx(cr)


def test_area_and_cross_ratio_tests():
    block = _rect(0, 0, 50, 30)
    same = occlusion_tests(block[None] + 0.3, block[None])
    assert not same.suspended[0]
    half = occlusion_tests(_rect(0, 0, 25, 30)[None], block[None], area_tolerance=0.2)
    assert half.area_failed[0] and half.area_error[0] == pytest.approx(0.5)
    skew = block.copy()
    skew[2] += [0, 12]  # TR dragged down: a gripper edge
    t = occlusion_tests(skew[None], block[None], cross_ratio_tolerance=0.15)
    assert t.cross_ratio_failed[0]
    assert quad_area(block) == pytest.approx(1500.0)
    bad = occlusion_tests(np.full((1, 4, 2), np.nan), block[None])
    assert bad.suspended[0]


def test_appearance_change_counts_the_covered_share():
    rng = np.random.default_rng(0)
    before = 120 + rng.normal(0, 2, (1, 20, 40, 3))
    now = before + rng.normal(0, 2, before.shape)  # sensor noise only
    assert appearance_change(now, before)[0] == 0.0
    covered = now.copy()
    covered[0, :, :10] = 20.0  # a dark gripper over a quarter
    assert appearance_change(covered, before)[0] == pytest.approx(0.25)


def test_a_shadow_is_no_change_but_a_grey_gripper_over_wood_is():
    wood = np.array([[200.0, 160.0, 120.0]])  # BGR-ish order does not matter here
    shade = wood * 0.6  # the same factor in every channel: a shadow
    assert not changed_pixels(shade, wood)[0]
    assert changed_pixels(wood * 0.45, wood)[0]  # darker than a shadow
    grey = np.array([[60.0, 60.0, 70.0]])  # a dark gripper: its chromaticity differs
    assert changed_pixels(grey, wood)[0]
    # on pale, nearly grey wood the gripper is told by its brightness alone
    pale = np.array([[210.0, 205.0, 200.0]])
    assert changed_pixels(grey, pale)[0]
    tint = wood * np.array([1.0, 1.0, 1.2])  # a colour change of 18 %
    assert changed_pixels(tint, wood)[0]
