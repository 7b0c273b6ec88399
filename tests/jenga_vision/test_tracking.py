"""Where a recessed centre shows, and whose change counts for it."""

import numpy as np
import pytest

from jenga_vision.errors import JengaError
from jenga_vision.homography import FaceFrame
from jenga_vision.layout import face_cells
from jenga_vision.tracking import BlockTracker, half_view, recessed_view_rects

FACE = FaceFrame(75.2, 270.0, 18)


def test_a_recessed_centre_shows_scaled_toward_the_camera_within_its_front_hole():
    cells = face_cells(FACE)
    i = cells.index(5, 1)
    assert cells.recessed[i] and cells.depth_mm[i] > 20
    u0, v0, u1, v1 = cells.rect_mm[i]
    ahead = np.array([(u0 + u1) / 2, (v0 + v1) / 2, -500.0])  # straight in front of it
    r = recessed_view_rects(cells, ahead)[i]
    k = 500.0 / (500.0 + cells.depth_mm[i])
    assert r[2] - r[0] == pytest.approx((u1 - u0) * k)
    assert (r[0] + r[2]) / 2 == pytest.approx((u0 + u1) / 2)
    right = np.array([300.0, (v0 + v1) / 2, -500.0])  # far to the right: it slides right
    rr = recessed_view_rects(cells, right)[i]
    assert rr[0] == pytest.approx(300 + (u0 - 300) * k) and rr[0] > r[0] + 10
    front = cells.rect_mm[cells.index(5, 0)]
    assert front[0] <= rr[0] and rr[2] <= front[2]  # seen through the hole only
    assert np.isnan(recessed_view_rects(cells, right)[cells.index(4, 1)]).all()


def test_a_recessed_centre_counts_its_own_change_not_its_front_holes():
    cells = face_cells(FACE)
    camera = np.array([300.0, 80.0, -500.0])
    rng = np.random.default_rng(0)
    w, h = FACE.size_px
    view0, half = half_view(120.0 + rng.normal(0, 1, (h, w, 3)).astype(np.float32), FACE)
    tracker = BlockTracker()
    tracker.reference = view0.copy()
    i, front = cells.index(5, 1), cells.index(5, 0)
    u0, v0, u1, v1 = recessed_view_rects(cells, camera)[i]
    fu0 = cells.rect_mm[front][0]

    def covered(a: float, b: float) -> np.ndarray:
        """The view with the face between u = a and u = b (level 5's height) turned dark."""
        view = view0.copy()
        (xa, yb), (xb, ya) = half.mm_to_px(np.array([[a, v0], [b, v1]]))
        view[int(ya) : int(yb), int(xa) : int(xb)] = 20.0
        return view

    # An odd level's centre runs along the face like its front block: through the front
    # hole it shows across most of it, slid toward the camera's side by parallax.
    assert u0 - fu0 > 10.0
    on_it = tracker.changed_share(covered(u0, u1), half, cells, camera)
    assert on_it[i] > 0.95
    beside = tracker.changed_share(covered(fu0, u0 - 2.0), half, cells, camera)
    assert beside[i] == pytest.approx(0.0) and beside[front] > 0.1
    assert np.isnan(tracker.changed_share(view0, half, cells)[i])  # no camera, no view of it


def test_a_camera_behind_the_face_is_a_clear_error():
    cells = face_cells(FACE)
    for bad in ([40.0, 100.0, 500.0], [40.0, np.nan, -500.0], [1.0, 2.0]):
        with pytest.raises(JengaError, match="camera centre must be finite and in front"):
            recessed_view_rects(cells, np.array(bad))
