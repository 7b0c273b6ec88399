"""The overhead motion monitor of a pull against the simulator's truth.

A rendered 9-level tower (Wang et al.'s nominal blocks, textured): the watch must read a
still top as still, after the table turned under it as a skill turns it, and must read a
known shift of the top, or of one top block, as that shift.
"""

import math

import numpy as np
import pytest

from jenga_play.perception import PerceptionConfig
from jenga_play.pull_watch import PullWatch
from jenga_play.skills import Robot
from jenga_vision.tower import TowerSpec
from render.appearance import draw_look
from render.frames import apply_look
from render.world import PhysicsConfig


@pytest.fixture(scope="module")
def robot():
    r = Robot.build(TowerSpec(levels=9), seed=0, dispersion=None, visual=True, settle_s=0.3)
    apply_look(r.world, draw_look(np.random.default_rng(0), len(r.world.block_ids)))
    yield r
    r.close()


def _frames(watch: PullWatch, robot: Robot, n: int, move=None) -> list[float]:
    """Feed the watch ``n`` frames (the first one the reference); ``move`` runs after it."""
    w = robot.world
    t = w.time_s
    watch(t, 0.0, robot)
    if move is not None:
        move()
    out = []
    for i in range(1, n):
        watch(t + i * watch.config.every_s, 0.0, robot)
        out.append(watch.series[-1][1])
    return out


def _shift(robot: Robot, names, delta_tower_m) -> None:
    """Move blocks by a tower-frame offset, without stepping the physics (a render only)."""
    w = robot.world
    rot = robot.turntable.rotation()
    for n in names:
        pos, orn = w.block_pose(n)
        w.client.resetBasePositionAndOrientation(
            w.block_ids[n], (pos + rot @ np.asarray(delta_tower_m)).tolist(), orn
        )


def test_a_still_top_reads_still_after_a_quarter_turn(robot):
    watch = PullWatch(robot.world, 1.0, rng=np.random.default_rng(1))
    # The skill turns the tower to the arm after the game made the watch.
    robot.turn_to(robot.turntable.angle_rad() + math.pi / 2)
    robot.world.settle(0.2)
    readings = _frames(watch, robot, 8)
    # Wang et al.'s default threshold is 1 mm; the blocks' texture noise is a tenth of it.
    assert max(readings) < 0.1, readings
    assert not watch.triggered


@pytest.mark.parametrize(
    ("names", "delta_mm", "expected_mm", "tolerance_mm"),
    [
        # One top block dragged across its length (level 8 lies along y): its own median.
        # (The 80th percentile of all tracks read 0.1 mm for this, at 1.2 mm a pixel.)
        (["L8S0"], (1.0, 0.0, 0.0), 1.0, 0.1),
        (["L8S2"], (1.0, 0.0, 0.0), 1.0, 0.1),
        # The whole top dragged across and along its blocks' length: the whole top's median
        # (along the grain the tracks are the block ends' only: measured 0.88-0.99 mm).
        (["L8S0", "L8S1", "L8S2"], (1.0, 0.0, 0.0), 1.0, 0.1),
        (["L8S0", "L8S1", "L8S2"], (0.0, 1.2, 0.0), 1.2, 0.35),
    ],
)
def test_a_shifted_top_reads_its_shift(robot, names, delta_mm, expected_mm, tolerance_mm):
    w = robot.world
    saved = {n: w.block_pose(n) for n in names}
    watch = PullWatch(w, 5.0, rng=np.random.default_rng(2))
    try:
        readings = _frames(
            watch, robot, 5, move=lambda: _shift(robot, names, np.asarray(delta_mm) / 1000)
        )
    finally:
        for n, (pos, orn) in saved.items():
            w.client.resetBasePositionAndOrientation(w.block_ids[n], pos.tolist(), orn)
    assert readings == pytest.approx([expected_mm] * len(readings), abs=tolerance_mm)


@pytest.fixture(scope="module")
def game_robot():
    """A game's tower: 18 dispersed levels, in the look the game's perception gives it."""
    r = Robot.build(
        TowerSpec(levels=18), seed=2, visual=True, settle_s=0.5,
        physics=PhysicsConfig(solver_iterations=100),
    )  # fmt: skip
    appearance = PerceptionConfig().appearance
    look = draw_look(np.random.default_rng(2), len(r.world.block_ids), appearance)
    apply_look(r.world, look)
    yield r
    r.close()


# Level 17 lies along x: a shift along y is across its blocks.
_ACROSS, _ALONG = (0, 0.12e-3, 0), (1.2e-3, 0, 0)


@pytest.mark.parametrize(
    ("angle_deg", "delta_m", "expected_mm", "tolerance_mm"),
    [
        (-5.0, _ACROSS, 0.12, 0.06),
        (-4.0, _ACROSS, 0.12, 0.06),
        (5.0, _ACROSS, 0.12, 0.06),
        (6.0, _ACROSS, 0.12, 0.06),
        # Along, the end the top leaves uncovers a sliver of the level below (the camera
        # looks 1 degree off the vertical): that end reads 0.8-0.9 mm, the other 1.2.
        (-4.0, _ALONG, 1.2, 0.25),
        (5.0, _ALONG, 1.2, 0.25),
    ],
)
def test_a_slanted_top_reads_its_shift(game_robot, angle_deg, delta_m, expected_mm, tolerance_mm):
    """A side pull turns the table some 4 degrees: the top's seams slant off the pixel grid.

    Their staircase steps slide along them by the across motion over the slope, and tracks
    there read a motion along the blocks that is not there (the tracks' median read 0.29-0.42
    mm here; in a game, 1.7 mm for a top that moved 0.12 mm); the ends read the along motion.
    """
    robot = game_robot
    w = robot.world
    names = ["L17S0", "L17S1", "L17S2"]
    saved = {n: w.block_pose(n) for n in names}
    start = robot.turntable.angle_rad()
    robot.turn_to(start + math.radians(angle_deg))
    robot.world.settle(0.1)
    watch = PullWatch(w, 5.0, rng=np.random.default_rng(3))
    try:
        readings = _frames(watch, robot, 3, move=lambda: _shift(robot, names, delta_m))
    finally:
        robot.turn_to(start)
        for n, (pos, orn) in saved.items():
            w.client.resetBasePositionAndOrientation(w.block_ids[n], pos.tolist(), orn)
    assert readings == pytest.approx([expected_mm] * len(readings), abs=tolerance_mm)
