"""Perception on rendered pixels: the block pipeline on two turned views, merged in the tower frame.

Every occupancy here is read from the rendered images; the truth only scores it. Figures next to
thresholds were measured with pybullet 3.2.7 on the default look (seed 0), 640x480.
"""

from __future__ import annotations

import json
import math
import types

import numpy as np
import pytest

from jenga_play.opponents import place_exactly
from jenga_play.perception import (
    PerceivedView,
    PerceptionConfig,
    PerceptionError,
    arm_hides_tower,
    merge_views,
    perceive,
    view_to_tower_cell,
)
from jenga_play.skills import Robot
from jenga_vision.errors import JengaError
from jenga_vision.tower import SLOTS, TowerSpec, parse_block_name
from render.camera import front_camera_config, make_camera
from render.frames import LABEL_OCCLUDER, block_label, face_corners_world
from render.world import DispersionConfig

# Side and centre holes on even and odd levels: L1S1 and L3S2 only the turned view shows (an
# odd level's centre and back block), L5S0 both views (its front block, the centre behind it).
HOLES = ("L1S1", "L2S0", "L3S2", "L4S1", "L5S0", "L6S2")


@pytest.fixture(scope="module")
def holed():
    robot = Robot.build(TowerSpec(levels=9), seed=0, visual=True)
    for name in HOLES:
        robot.world.remove_block(name)
    robot.world.settle(0.5)
    config = PerceptionConfig(frame_truth=True)
    perception = perceive(robot, config=config, rng=np.random.default_rng(0))
    yield robot, perception
    robot.close()


def _view(perception, quarter_turns):
    return next(v for v in perception.frames if v.quarter_turns == quarter_turns)


def test_every_cell_of_a_holed_tower_is_read_right(holed):
    robot, p = holed
    assert p.levels == 9
    assert p.truth_occupancy == [
        [1 if f"L{lv}S{s}" in robot.world.present else 0 for s in range(SLOTS)] for lv in range(9)
    ]
    assert p.occupancy == p.truth_occupancy, p.wrong_cells
    assert p.cell_errors == 0 and p.accuracy == 1.0
    assert p.unknown == [] and p.conflicts == []
    # Three views, each a real pipeline run on its own pixels: 0 and 90 degrees see every
    # cell end-on, 180 the top level's ends from its other side.
    assert [v.quarter_turns for v in p.frames] == [0, 1, 2]
    for v in p.frames:
        assert v.image.shape == (480, 640, 3) and v.image.dtype == np.uint8
        assert v.errors == 0
        assert "truth" not in v.manifest_entry
        assert v.result.blocks


def test_the_front_view_alone_cannot_see_the_odd_levels_hidden_slots(holed):
    _, p = holed
    front = _view(p, 0).occupancy_tower
    for level in (1, 3, 7):  # odd levels whose front block stands: slots 1 and 2 are hidden
        assert front[level][0] == 1 and front[level][1:] == [None, None]
    assert front[5] == [0, 1, None]  # front block gone: the centre shows, recessed
    turned = _view(p, 1).occupancy_tower
    assert turned[1] == [1, 0, 1] and turned[3] == [1, 1, 0]


def test_the_turned_view_is_mirrored_not_copied(holed):
    """At 90 degrees view slot 0 (left) is the tower's back block (slot 2) on odd levels."""
    _, p = holed
    view = _view(p, 1)
    assert view.bottom_level == -1  # the face starts one level below the table
    # L3S2 is gone: the pipeline sees the hole on its left, at view level 3 + 1.
    assert view.result.occupancy[4] == [0, 1, 1]
    assert view.cell_map[4] == [(3, 2), (3, 1), (3, 0)]
    assert view.occupancy_tower[3] == [1, 1, 0]
    # The even levels' front long side is tower slot 0 (the smallest x).
    assert view.cell_map[3][0] == (2, 0) and view.occupancy_tower[2][0] == 0
    assert view.cell_map[0] == [None] * SLOTS  # the turntable's rim, ignored
    names = {b["name"] for b in view.tower_blocks()}
    assert "L3S0" in names and "L3S2" not in names


def test_the_slot_mapping_agrees_with_where_the_renderer_put_each_block(holed):
    """Each visible block face's true position on the view's face gives its view cell."""
    robot, p = holed
    spec = robot.world.spec
    h_mm, pitch_mm = spec.block_height_m * 1000, spec.slot_pitch_m * 1000
    checked = 0
    for view in p.frames:
        for b in view.frame.truth["blocks"]:
            if b["visible_fraction"] < 0.5 or b["recess_mm"] > 1.0:
                continue
            u, v = b["center_face_mm"]
            view_level = int(v // h_mm)
            if view_level % 2 == 0:  # block ends: the slot is where the end is
                view_slot = round((u - spec.face_width_m * 500) / pitch_mm) + 1
            else:  # a long side in front: slot 0
                view_slot = 0
            assert view.cell_map[view_level][view_slot] == parse_block_name(b["name"]), (
                view.quarter_turns,
                b["name"],
            )
            checked += 1
    assert checked >= 24  # 28: every end and front side that shows on the face plane


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_view_cells_map_one_to_one_onto_tower_cells(k):
    spec = TowerSpec(levels=6)
    for view_level in range(1, 7):
        cells = [view_to_tower_cell(view_level, s, k, spec) for s in range(SLOTS)]
        levels = {c[0] for c in cells}
        assert len(levels) == 1 and sorted(c[1] for c in cells) == [0, 1, 2]
        # The level parity the pipeline reads (even: ends) matches the tower level's.
        (level,) = levels
        assert level == view_level - (k % 2)
    # A half turn mirrors every level; three quarters mirror the even levels only.
    assert view_to_tower_cell(2, 0, 2, spec) == (2, 2)
    assert view_to_tower_cell(1, 0, 2, spec) == (1, 2)
    assert view_to_tower_cell(2, 0, 3, spec) == (1, 0)
    assert view_to_tower_cell(1, 0, 3, spec) == (0, 2)


def test_nominal_face_corners_match_the_true_face_of_each_view(holed):
    """The corners the pipeline reads (no truth) are within 3 px of the dispersed tower's."""
    _, p = holed
    for view in p.frames:
        nominal = np.asarray(view.manifest_entry["face_corners_px"])
        # Measured 2.2 px at the top: the settled tower stands 1.4 mm below nominal.
        assert np.abs(nominal - view.frame.face_corners_px).max() < 3.0
        assert view.manifest_entry["face_levels"] == view.frame.face_levels


def test_truth_corners_of_the_turned_view_land_on_their_blocks(holed):
    """render.frames' truth for a turned tower: a point inside each corner shows that block."""
    _, p = holed
    frame = _view(p, 1).frame
    checked = 0
    for b in frame.truth["blocks"]:
        if b["visible_fraction"] < 0.99 or b["recess_mm"] > 1.0:
            continue
        corners = np.array(b["corners_px"])
        for i, c in enumerate(corners):
            a, d = corners[(i + 1) % 4] - c, corners[(i - 1) % 4] - c
            inside = c + 2.0 * a / np.linalg.norm(a) + 2.0 * d / np.linalg.norm(d)
            x, y = np.round(inside).astype(int)
            assert frame.labels[y, x] == block_label(b["name"]), b["name"]
            checked += 1
    assert checked >= 4 * 12


def test_a_quarter_turned_face_is_the_unturned_one_in_place():
    """The tower is square: after a quarter turn the face in front stands where the front did."""
    robot = Robot.build(TowerSpec(levels=4), seed=1, visual=True, settle_s=0.2)
    try:
        before = face_corners_world(robot.world)
        robot.turn_to(math.pi / 2)
        after = face_corners_world(robot.world, turn_rad=robot.turntable.angle_rad())
        assert np.abs(after - before).max() < 1e-3
        # A residual turn turns the face about the vertical.
        turned = face_corners_world(robot.world, turn_rad=math.pi / 2 + 0.1)
        assert turned[1, 1] > turned[0, 1]
        lowered = face_corners_world(robot.world, turn_rad=math.pi / 2, bottom_level=-1)
        assert lowered[0, 2] == pytest.approx(-robot.world.spec.block_height_m)
    finally:
        robot.close()


def test_the_summary_is_json_without_images(holed):
    _, p = holed
    d = json.loads(json.dumps(p.to_dict()))
    assert d["occupancy"] == p.occupancy and d["cell_errors"] == 0
    assert [v["angle_deg"] for v in d["views"]] == pytest.approx([0.0, 90.0, 180.0], abs=1e-3)
    assert d["end_angle_deg"] == pytest.approx(0.0, abs=1e-4)
    assert 0 < d["wall_s"] < 20  # measured 4.5 s on 2 cores (three views)


def test_a_grown_tower_is_read_with_its_new_levels():
    """Blocks taken out and put on top (named by their new slot) make a tenth level.

    Measured on tower seeds 0-4 with look seeds 0-5: 9 wrong cells in 900. The default look
    (0) misreads L8S1 on tower seeds 1-4 (its end's colour matches a shaded neighbour's side
    and no contour separates them, so the hole evidence wins); seed 0 reads every cell.
    """
    robot = Robot.build(TowerSpec(levels=9), seed=0, visual=True)
    try:
        w = robot.world
        h = w.spec.block_height_m
        moves = (("L2S0", "L9S1"), ("L4S2", "L9S0"))
        for old, _ in moves:
            w.remove_block(old)
        w.settle(0.3)
        z = robot.tower_top_z() + h / 2 + 1e-4
        for old, new in moves:
            _, slot = parse_block_name(new)
            x, y = w.spec.slot_center_xy_m(9, slot)
            w.restore_block(old, ((x, y, z), (0.0, 0.0, 0.0, 1.0)))  # odd level: along x
            w.rename_block(old, new)
        w.settle(0.5)
        assert w.levels == 10
        robot.turn_to(0.4)  # perceive from wherever the table stands, and come back there
        p = perceive(robot, rng=np.random.default_rng(0))
        assert p.levels == 10 and len(p.occupancy) == 10
        assert p.occupancy[9] == [1, 1, 0]
        assert p.occupancy == p.truth_occupancy, p.wrong_cells
        angles = [math.degrees(v.angle_rad) for v in p.frames]
        # The odd top level shows its ends at 90 and 270 degrees.
        assert angles == pytest.approx([0.0, 90.0, 270.0], abs=1e-3)  # the servo holds 5e-6
        assert p.end_angle_rad == pytest.approx(0.4, abs=1e-6)
    finally:
        robot.close()


def test_the_arm_is_moved_out_of_the_view_of_a_tall_tower():
    """On 24 levels home is capped in front of the face; perceive moves the arm aside first."""
    robot = Robot.build(TowerSpec(levels=24), seed=3, visual=True, settle_s=0.5)
    try:
        for name in ("L10S1", "L15S0"):
            robot.world.remove_block(name)
        robot.world.settle(0.3)
        camera = make_camera(front_camera_config(TowerSpec(levels=24)))
        assert arm_hides_tower(robot, camera, 24)
        p = perceive(robot, config=PerceptionConfig(frame_truth=True), rng=np.random.default_rng(3))
        assert p.arm_moved and not arm_hides_tower(robot, camera, 24)
        for view in p.frames:
            labels = view.frame.labels
            ys, xs = np.nonzero(labels > 0)
            window = labels[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
            assert not np.any(window == LABEL_OCCLUDER)
        assert p.occupancy == p.truth_occupancy, p.wrong_cells
    finally:
        robot.close()


def test_home_does_not_hide_a_nine_level_tower(holed):
    _, p = holed
    assert not p.arm_moved
    for view in p.frames:
        assert not np.any(view.frame.labels == LABEL_OCCLUDER)


def test_a_world_without_visuals_is_refused():
    robot = Robot.build(TowerSpec(levels=3), seed=0, visual=False, settle_s=0.1)
    try:
        with pytest.raises(PerceptionError, match="visual=True") as err:
            perceive(robot, rng=np.random.default_rng(0))
        assert isinstance(err.value, JengaError)
    finally:
        robot.close()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"view_angles_deg": ()},
        {"view_angles_deg": (0.0, 45.0)},
        {"view_angles_deg": (math.inf,)},
        {"odd_face": "sideways"},
        {"unknown_prior": 2},
        {"width_px": 10},
    ],
)
def test_bad_configs_are_refused(kwargs):
    with pytest.raises(JengaError):
        PerceptionConfig(**kwargs)


def _fake_view(k, occupancy, log_odds, spec, near_slot=2):
    """A view with only what merge_views reads: the pipeline's occupancy and the cell map."""
    levels = len(occupancy)
    cell_map = [[view_to_tower_cell(j, s, k, spec) for s in range(SLOTS)] for j in range(levels)]
    result = types.SimpleNamespace(occupancy=occupancy)
    return PerceivedView(
        k * math.pi / 2, k, 0, None, {}, result, None, cell_map, [], log_odds, 0, near_slot
    )


def test_a_top_side_cell_goes_by_the_view_where_it_lies_on_the_cameras_far_side():
    """A top-level gap on the camera's side shows its neighbour's side face and reads as a
    block (measured: L18S2 of a 19-level tower, from 0 degrees); from the opposite face the
    gap is on the far side. The far-side view wins even against confident hole log-odds; a
    lower level's disagreement is still settled by the log-odds."""
    spec = TowerSpec(levels=3)
    full = [1, 1, 1]
    none3 = [None] * SLOTS
    # Truth: level 2 (the top) holds slots 0 and 1; level 0 slot 1 is a hole.
    front = _fake_view(
        0,
        [[1, 0, 1], [1, None, None], full],
        [[-3.0, 0.5, -3.0], none3, [-3.0, -3.0, -5.0]],
        spec,
    )
    back = _fake_view(  # mirrored: view slot 0 is tower slot 2, on the camera's far side
        2,
        [[1, 1, 1], [1, None, None], [0, 1, 1]],
        [[-3.0, -0.2, -3.0], none3, [1.0, -3.0, -3.0]],
        spec,
    )
    occupancy, unknown, conflicts = merge_views([front, back], 3)
    assert unknown == [(1, 1)]  # an odd level's centre shows only from a quarter turn
    assert occupancy[2] == [1, 1, 0]
    assert occupancy[0] == [1, 0, 1]  # log-odds 0.5 - 0.2 > 0: a hole
    assert (2, 2) in conflicts and (0, 1) in conflicts
    # Without a camera side (a camera square to the face) the log-odds decide the top too.
    front.near_slot = back.near_slot = None
    assert merge_views([front, back], 3)[0][2] == [1, 1, 1]


def test_an_incomplete_top_of_a_tall_tower_is_read_from_both_sides():
    """The 19th level holds its centre and slot 0 (Kimura et al.'s placing order).

    Measured: from 0 and 90 degrees only, L18S2 reads as a block (the gap shows L18S1's side
    face); with the look from 180 degrees every cell is right."""
    robot = Robot.build(
        TowerSpec(), seed=0, visual=True, dispersion=DispersionConfig(), settle_s=0.5
    )
    try:
        for name in ("L1S1", "L2S1"):
            robot.world.remove_block(name)
            place_exactly(robot, name)
        p = perceive(robot, rng=np.random.default_rng(0))
        assert p.levels == 19 and p.truth_occupancy[18] == [1, 1, 0]
        assert [v.quarter_turns for v in p.frames] == [0, 1, 2]
        assert p.occupancy == p.truth_occupancy, p.wrong_cells
    finally:
        robot.close()


def test_a_tower_that_slid_6_mm_on_its_bottom_level_is_read_right_by_registering_the_face():
    """Play slides the tower on level 0 (about 0.1 mm an attempt; 6 mm by attempt 60).

    Measured on this 12-level tower moved (-6, -5) mm in the tower frame above level 0: the
    nominal corners read 6 cells wrong (side blocks of the moved levels as holes); registered,
    the front view found its face -8.4 mm off (the depth shift shows sideways too) and level 0
    at +0.2 mm, and every cell was read right."""
    robot = Robot.build(TowerSpec(levels=12), seed=1, visual=True, settle_s=0.2)
    try:
        for name in ("L2S1", "L5S0", "L7S1", "L8S2"):
            robot.world.remove_block(name)
        c = robot.world.client
        for name in robot.world.present:
            if parse_block_name(name)[0] >= 1:
                body = robot.world.block_ids[name]
                pos, orn = c.getBasePositionAndOrientation(body)
                c.resetBasePositionAndOrientation(
                    body, [pos[0] - 0.006, pos[1] - 0.005, pos[2]], orn
                )
        from jenga_vision.pipeline import PipelineConfig
        from jenga_vision.registration import RegisterConfig

        rng = np.random.default_rng(0)
        off = PipelineConfig(register=RegisterConfig(search_mm=0.0))
        nominal = PerceptionConfig(pipeline=off, return_to_start=True)
        unregistered = perceive(robot, config=nominal, rng=rng)
        registered = perceive(robot, rng=rng)
        assert len(unregistered.wrong_cells) >= 2
        assert registered.wrong_cells == []
        front = registered.frames[0].result
        assert front.face_shift_mm < -5.0
        # Level 0 did not move, and was read at its own shift.
        assert front.level_shifts_mm is not None and abs(front.level_shifts_mm[0]) < 1.0
    finally:
        robot.close()
