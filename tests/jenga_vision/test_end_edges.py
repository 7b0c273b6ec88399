"""A block end's side edges in a strip: found where they are, followed to where they go."""

import numpy as np
import pytest

from jenga_vision.end_edges import find_end_edges, gradient_profile, track_end_edges
from jenga_vision.errors import JengaError


def _strip(edges_px: list[tuple[float, float]], *, width: int = 120, rows: int = 30, seed=0):
    """A grey strip: background 200, each (left, right) span a block end (a shade of its
    own), drawn with sub-pixel coverage at its sides, plus sensor noise."""
    x = np.arange(width, dtype=float)  # pixel centres, as warpPerspective samples
    profile, background = np.zeros(width), np.ones(width)
    for k, (lo, hi) in enumerate(edges_px):
        cover = np.clip(np.minimum(x + 0.5 - lo, hi - (x - 0.5)), 0.0, 1.0)
        profile += (110.0 + 25.0 * k) * cover
        background -= cover
    profile += 200.0 * background
    rng = np.random.default_rng(seed)
    return np.clip(profile[None, :] + rng.normal(0, 1.5, (rows, width)), 0, 255).astype(np.uint8)


def test_a_blank_end_is_followed_by_its_edges_to_a_fraction_of_a_pixel():
    ref = find_end_edges(
        gradient_profile(_strip([(30.0, 70.0)])), left_px=32, right_px=68, search_px=8
    )
    assert ref.positions_px == pytest.approx((30.0, 70.0), abs=0.15)
    assert ref.sides == (-1, 1) and ref.signs == (-1, 1)
    last = ref.positions_px
    for i, shift in enumerate([0.3, 0.8, 1.6, 2.7], start=1):
        g = gradient_profile(_strip([(30.0 + shift, 70.0 + shift)], seed=i))
        last = track_end_edges(g, ref, last_px=last, search_px=4)
        moved = np.subtract(last, ref.positions_px)
        assert moved == pytest.approx((shift, shift), abs=0.15), (shift, moved)


def test_two_touching_ends_share_an_edge_and_each_keeps_its_own_when_one_is_dragged_off():
    g0 = gradient_profile(_strip([(10.0, 50.0), (50.0, 90.0)]))
    left = find_end_edges(g0, left_px=12, right_px=48, search_px=6)
    right = find_end_edges(g0, left_px=52, right_px=88, search_px=6)
    assert left.positions_px[1] == pytest.approx(50.0, abs=0.2)
    assert right.positions_px[0] == pytest.approx(50.0, abs=0.2)
    # The right end goes 3 px away: a background gap opens between the two.
    g1 = gradient_profile(_strip([(10.0, 50.0), (53.0, 93.0)], seed=1))
    now_left = track_end_edges(g1, left, last_px=left.positions_px, search_px=4)
    now_right = track_end_edges(g1, right, last_px=right.positions_px, search_px=4)
    # The gap's two sides are 3 px apart: the smoothed profile's peaks pull on each other.
    assert np.subtract(now_left, left.positions_px) == pytest.approx((0, 0), abs=0.3)
    assert np.subtract(now_right, right.positions_px) == pytest.approx((3, 3), abs=0.3)


def test_an_edge_that_is_covered_is_lost_not_moved():
    g0 = gradient_profile(_strip([(30.0, 70.0)]))
    ref = find_end_edges(g0, left_px=32, right_px=68, search_px=8)
    blank = gradient_profile(np.full((30, 120), 120, np.uint8))
    assert track_end_edges(blank, ref, last_px=ref.positions_px, search_px=4) == (None, None)
    none = find_end_edges(blank, left_px=32, right_px=68, search_px=8)
    assert none.positions_px == ()


def test_a_strip_that_is_not_an_image_is_a_clear_error():
    with pytest.raises(JengaError, match="strip"):
        gradient_profile(np.zeros(10))
    with pytest.raises(JengaError, match="strip"):
        gradient_profile(np.zeros((4, 2)))
