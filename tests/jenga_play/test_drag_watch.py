"""The side camera that watches the levels beside a pulled block, against the simulator's truth.

A rendered 18-level tower with dispersion (textured, as a game's): the watch must read a still
tower as still, a block of the level above shifted along the pull by a known distance as that
distance, and must stop the centre push that, unwatched, drags the level above 5 mm (a fall).
"""

import numpy as np
import pybullet
import pytest

from jenga_play import skills
from jenga_play.drag_watch import DragWatch, DragWatchConfig, TruthDragWatch, side_face
from jenga_play.game import GameConfig, build_robot
from jenga_play.pull_watch import AnyWatch, PullWatch
from jenga_vision.errors import JengaError
from render.appearance import draw_look
from render.frames import apply_look


def _robot(seed: int = 0):
    r = build_robot(GameConfig(), seed)
    apply_look(r.world, draw_look(np.random.default_rng(seed), len(r.world.block_ids)))
    r.world.set_reference()
    return r


@pytest.fixture(scope="module")
def robot():
    r = _robot()
    yield r
    r.close()


def test_the_side_camera_reads_a_still_tower_as_still_and_a_dragged_block_as_its_drag(robot):
    w, name = robot.world, "L9S1"
    robot.face_block(name)
    watch = DragWatch(w, name, 1.0, rng=np.random.default_rng(0))
    truth = TruthDragWatch(w, name, 1.0)
    t = w.time_s
    assert not watch(t, 0.0) and not truth(t, 0.0)  # the references
    axis = side_face(w, name)[2]
    body = w.block_ids["L10S0"]
    start, orn = w.block_pose("L10S0")
    read = []
    for i, shift_mm in enumerate([0.0, 0.0, 0.5, 1.0, 1.5], start=1):
        w.client.resetBasePositionAndOrientation(
            body, (np.asarray(start) + axis * shift_mm / 1000).tolist(), orn
        )
        stop = watch(t + 0.1 * i, 0.0)
        truth(t + 0.1 * i, 0.0)
        read.append((shift_mm, watch.series[-1][1], truth.series[-1][1], stop))
    w.client.resetBasePositionAndOrientation(body, list(start), orn)
    for shift_mm, seen, true, stop in read:
        assert true == pytest.approx(shift_mm, abs=1e-6)
        assert seen == pytest.approx(shift_mm, abs=0.15), read  # measured: 0.01, 0.48, 0.95, 1.46
        assert stop == (seen > 1.0)
    assert read[-1][3] and "level 10" in watch.reason and "side camera" in watch.reason


def test_the_side_camera_stops_a_centre_push_that_drags_the_level_above_into_a_fall():
    # Seed 0's L9S1 pushed unwatched: the nail drags L10S0 0.7, 1.3, 1.9 ... 5.0 mm at 0.1 s
    # intervals and the tower falls ("L10S0 moved 5.1 mm"); the force stays under the
    # skill's default limit.
    r = _robot()
    try:
        w = r.world
        top = PullWatch(w, 1.5, rng=np.random.default_rng(1))
        drag = DragWatch(w, "L9S1", 1.0, rng=np.random.default_rng(2))
        res = skills.extract(r, "L9S1", should_abort=AnyWatch(top, drag), watch_push=True)
        assert res.outcome == "aborted" and drag.triggered and not top.triggered, res.reason
        assert 1.0 < drag.max_movement_mm < 2.0  # measured: 1.49 (truth 1.43)
        assert res.others_max_displacement_m < 0.002 and not res.collapsed
        assert not w.watch(0.5).collapsed
    finally:
        r.close()
    r = _robot()
    try:
        res = skills.extract(r, "L9S1", watch_push=True)
        assert res.collapsed and "L10S0 moved" in res.reason, res.reason
    finally:
        r.close()


def test_the_near_side_camera_sees_a_block_above_turned_by_its_end_the_far_one_cannot(robot):
    # A side block's pull drags the end of each block above that lies over it: the block turns
    # about its other end (seed 1's L17S2 pull turned L18S0 until its near end had gone 5 mm
    # while the far face read 0.46 mm, and the tower fell).
    w, name = robot.world, "L9S0"
    robot.face_block(name)
    both = DragWatch(w, name, 1.0, rng=np.random.default_rng(0))
    far = DragWatch(
        w, name, 1.0, config=DragWatchConfig(faces=("far",)), rng=np.random.default_rng(0)
    )
    truth = TruthDragWatch(w, name, 1.0)
    t = w.time_s
    assert not both(t, 0.0) and not far(t, 0.0) and not truth(t, 0.0)
    axis = side_face(w, name)[2]
    body = w.block_ids["L10S1"]
    start, orn = w.block_pose("L10S1")
    along = skills.block_axis_3d(orn)
    ends = [np.asarray(start) + k * along * w.spec.block_length_m / 2 for k in (-1, 1)]
    block = np.asarray(w.block_pose(name)[0])
    pivot = max(ends, key=lambda e: np.linalg.norm((e - block)[:2]))  # the far end
    read = []
    for i, shift_mm in enumerate([0.0, 0.0, 0.5, 1.0, 1.5], start=1):
        # Turn about the far end until the near end has gone shift_mm along the pull.
        turn = np.sign(np.cross(start - pivot, axis)[2]) * shift_mm / 75.0
        yaw = pybullet.getQuaternionFromEuler([0.0, 0.0, turn])
        pos = pivot + np.asarray(pybullet.rotateVector(yaw, (np.asarray(start) - pivot).tolist()))
        w.client.resetBasePositionAndOrientation(
            body, pos.tolist(), pybullet.multiplyTransforms([0, 0, 0], yaw, [0, 0, 0], orn)[1]
        )
        stops = both(t + 0.1 * i, 0.0), far(t + 0.1 * i, 0.0), truth(t + 0.1 * i, 0.0)
        read.append((shift_mm, both.series[-1][1], far.series[-1][1], truth.series[-1][1], stops))
    w.client.resetBasePositionAndOrientation(body, list(start), orn)
    for shift_mm, seen, seen_far, true, stops in read:
        assert true == pytest.approx(shift_mm, abs=0.02), read
        assert seen == pytest.approx(shift_mm, abs=0.2), read  # measured: 0.50, 1.01, 1.50
        assert seen_far < 0.3, read  # measured: 0.01-0.04
        assert stops[0] == (seen > 1.0) and not stops[1]
    assert "level 10 (near face)" in both.reason, both.reason


def _turn_read(robot, name: str, other: str, shift_mm: float = 1.5):
    """Turn ``other`` about its end farther from ``name`` until its nearer end has gone
    ``shift_mm`` toward the arm; the drag watch's and the truth's last readings, and the
    watch's verdict."""
    w = robot.world
    axis = side_face(w, name)[2]
    toward = axis if axis[1] < 0 else -axis
    block = np.asarray(w.block_pose(name)[0])
    body = w.block_ids[other]
    start, orn = w.block_pose(other)
    along = skills.block_axis_3d(orn)
    ends = [np.asarray(start) + k * along * w.spec.block_length_m / 2 for k in (-1, 1)]
    pivot = max(ends, key=lambda e: np.linalg.norm((e - block)[:2]))
    watch = DragWatch(w, name, 1.0, rng=np.random.default_rng(0))
    truth = TruthDragWatch(w, name, 1.0)
    t = w.time_s
    watch(t, 0.0), truth(t, 0.0)
    for i, mm in enumerate([shift_mm / 2, shift_mm], start=1):
        turn = np.sign(np.cross(start - pivot, toward)[2]) * mm / 75.0
        yaw = pybullet.getQuaternionFromEuler([0.0, 0.0, turn])
        pos = pivot + np.asarray(pybullet.rotateVector(yaw, (start - pivot).tolist()))
        w.client.resetBasePositionAndOrientation(
            body, pos.tolist(), pybullet.multiplyTransforms([0, 0, 0], yaw, [0, 0, 0], orn)[1]
        )
        stop = watch(t + 0.1 * i, 0.0)
        truth(t + 0.1 * i, 0.0)
    w.client.resetBasePositionAndOrientation(body, list(start), orn)
    return watch.series[-1][1], truth.series[-1][1], stop


_BLIND = pytest.mark.xfail(strict=True, reason="known blind spot of the band's one set of tracks")


@pytest.mark.parametrize(
    "other",
    [
        pytest.param("L8S0", marks=_BLIND),
        "L8S1",
        "L8S2",
        pytest.param("L10S0", marks=_BLIND),
        "L10S1",
        pytest.param("L10S2", marks=_BLIND),
    ],
)
def test_every_block_end_beside_a_side_pull_is_read_when_it_turns(robot, other):
    # Each block of the levels above and below a side block, turned about its far end until
    # its near end has gone 1.5 mm toward the arm. The watch has one set of tracks for the
    # whole band, most of them on the pulled block's own side (left out): the outer ends
    # keep too few and L8S0, L10S0 and L10S2 read 0.03, 0.03 and 0.01 mm (kimura2010 seeds 2
    # and 6 fell when a pull of L22S0 turned L23S2 5 mm while the watch read 0.37 mm). Stop
    # 31 watched each end on its own (edges and tracks, jenga_vision.end_edges): every case
    # read, but games had false drags; see the README.
    robot.face_block("L9S0")
    seen, true, stop = _turn_read(robot, "L9S0", other)
    assert true == pytest.approx(1.5, abs=0.02)
    assert seen == pytest.approx(1.5, abs=0.3)
    assert stop


def test_a_drag_watch_watches_named_faces_only():
    with pytest.raises(JengaError, match="faces"):
        DragWatchConfig(faces=("top",))
    with pytest.raises(JengaError, match="twice"):
        DragWatchConfig(faces=("near", "near"))


def test_the_near_side_camera_does_not_read_the_pulled_block_as_a_drag():
    # On a side block's own side the pulled level's band is the pulled block: tracks on the
    # gaps beside it moved with it (seed 0's L10S0 came out with the level above still, truth
    # 0.08 mm, while the near face read 1.14 mm and would have stopped it; now 0.22 mm).
    r = _robot()
    try:
        w, name = r.world, "L10S0"
        drag = DragWatch(w, name, 1.0, rng=np.random.default_rng(0))
        truth = TruthDragWatch(w, name, 99.0)
        res = skills.extract(r, name, should_abort=AnyWatch(drag, truth))
        assert res.outcome == "extracted", res.reason
        assert truth.max_movement_mm < 0.2 and not drag.triggered
        assert drag.max_movement_mm < 0.5, drag.max_movement_mm
    finally:
        r.close()
