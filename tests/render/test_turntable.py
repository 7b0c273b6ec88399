"""The turntable: the tower stands on it, turns with it rigidly, and the world keeps its frame.

Small towers, short simulated times (pybullet 3.2.7, fixed seeds: deterministic).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jenga_vision.errors import JengaError
from jenga_vision.tower import TowerSpec
from render.turntable import Turntable, TurntableConfig, rotate_z
from render.world import JengaWorld


def _world(levels=6, seed=1, **kwargs):
    world = JengaWorld(TowerSpec(levels=levels), seed=seed, visual=False)
    table = Turntable(world, TurntableConfig(**kwargs))
    world.settle(0.5)
    return world, table


def _tower_frame_motion(world, table, before):
    rot = rotate_z(-table.angle_rad())
    return max(float(np.linalg.norm(rot @ world.block_pose(n)[0] - p)) for n, p in before.items())


def test_the_tower_stands_on_the_plate_and_the_table_is_lowered():
    world, table = _world()
    try:
        c = world.client
        pos, _ = c.getBasePositionAndOrientation(world.scene_ids["table"])
        assert pos[2] == pytest.approx(-0.02 - table.config.height_m)
        assert table.floor_z_m == pytest.approx(-table.config.height_m)
        # Level 0 stands on the plate: the load under it is the tower's weight.
        loads = world.load_under_level_N()
        assert loads[0] == pytest.approx(world.weight_above_N(0), rel=1e-3)
        assert world.name_of(table.body) == "turntable"
        assert "turntable" in world.ground_names
        # The plate's friction is the ground's (pybullet multiplies: mu_ground / sqrt(mu)).
        lateral = c.getDynamicsInfo(table.body, table.joint)[1]
        assert lateral * math.sqrt(world.physics.mu) == pytest.approx(world.physics.mu_ground)
    finally:
        world.close()


def test_a_half_turn_carries_the_tower_rigidly():
    world, table = _world()
    try:
        before = {n: world.block_pose(n)[0] for n in world.present}
        turned = table.turn_to(math.pi)
        assert turned == pytest.approx(math.pi, abs=1e-6)
        assert table.angle_rad() == pytest.approx(math.pi, abs=1e-6)
        assert _tower_frame_motion(world, table, before) < 1e-4  # measured 0.03 mm
        # The world's reference turned with it: the tower is not seen as fallen.
        verdict = world.watch(0.3)
        assert not verdict.collapsed
        assert verdict.max_drift_m < 1e-4
        # A block's world pose did turn.
        name = "L3S0"
        assert np.linalg.norm(world.block_pose(name)[0][:2] + before[name][:2]) < 1e-4
    finally:
        world.close()


def test_a_turn_with_nothing_near_the_tower_runs_the_clock_but_not_the_physics():
    """A rigid turn resets the tower every tick: stepping it between ticks was wasted."""
    world, table = _world()
    try:
        before = {n: world.block_pose(n)[0] for n in world.present}
        steps: list[int] = []
        world.step_hooks.append(lambda: steps.append(1))
        t0 = world.time_s
        angles, _ = table.profile(0.0, math.pi / 2)
        table.turn_to(math.pi / 2, settle_s=0.0)
        assert not steps
        assert world.time_s - t0 == pytest.approx(len(angles) * table.config.tick_s, abs=1e-6)
        assert _tower_frame_motion(world, table, before) < 1e-7  # float rounding only
        # The settle after it is physics again, for the table (and an arm): the tower, block
        # for block as before the turn, stays frozen through it and is thawed after (left
        # live, eight turns of an 18-level tower cost 2.86 s of wall time, frozen 0.92 s).
        frozen_before = world.frozen_s
        table.turn_to(0.0, settle_s=0.1)
        assert len(steps) == round(0.1 / world.physics.time_step_s)
        assert world.frozen_s - frozen_before == pytest.approx(0.1, abs=1e-6)
        assert not world.frozen
    finally:
        world.close()


def test_a_turn_with_a_block_held_beside_the_tower_steps_only_what_it_does_not_carry():
    world, table = _world(levels=3)
    try:
        held = "L2S1"
        others = {n: world.block_pose(n)[0] for n in world.present if n != held}
        steps: list[int] = []
        world.step_hooks.append(lambda: steps.append(1))
        table.turn_to(0.5, exclude=(held,), settle_s=0.0)
        assert steps  # the held block is simulated
        assert not world.frozen  # and the tower is given back its masses
        motion = max(
            float(np.linalg.norm(rotate_z(-0.5) @ world.block_pose(n)[0] - p))
            for n, p in others.items()
        )
        assert motion < 1e-7
    finally:
        world.close()


def test_the_physics_drive_lets_friction_carry_the_tower_and_it_creeps():
    """The negative control for the rigid drive: friction alone twists the levels."""
    world, table = _world(drive="physics")
    try:
        before = {n: world.block_pose(n)[0] for n in world.present}
        table.turn_to(math.pi)
        assert table.angle_rad() == pytest.approx(math.pi, abs=1e-3)
        assert _tower_frame_motion(world, table, before) > 1e-4  # measured ~1 mm
    finally:
        world.close()


def test_the_profile_respects_the_speed_and_acceleration_limits():
    world, table = _world(levels=2)
    try:
        cfg = table.config
        angles, speeds = table.profile(0.0, 2.0)
        assert angles[-1] == pytest.approx(2.0)
        assert np.all(np.abs(speeds) <= cfg.max_speed_radps + 1e-9)
        accel = np.diff(speeds) / cfg.tick_s
        assert np.all(np.abs(accel) <= cfg.max_accel_radps2 * 1.01)
        a, s = table.profile(0.3, 0.3)
        assert a.tolist() == [0.3] and s.tolist() == [0.0]
    finally:
        world.close()


def test_a_turn_stops_when_asked_and_leaves_blocks_it_excludes():
    world, table = _world(levels=3)
    try:
        ticks = []
        held = "L2S1"
        pos0 = world.block_pose(held)[0]

        def stop_after_ten() -> bool:
            ticks.append(1)
            return len(ticks) >= 10

        turned = table.turn_to(math.pi, on_tick=stop_after_ten, exclude=(held,), settle_s=0.0)
        assert len(ticks) == 10
        assert 0 < turned < 0.2
        # The excluded block was not carried round rigidly (it may be dragged by friction).
        assert np.linalg.norm(world.block_pose(held)[0] - rotate_z(turned) @ pos0) > 1e-7
    finally:
        world.close()


def test_tower_frame_conversions_invert_each_other():
    world, table = _world(levels=2)
    try:
        table.turn_to(0.7, settle_s=0.0)
        p = np.array([0.01, -0.02, 0.03])
        assert np.allclose(table.to_world(table.to_tower(p)), p)
        assert np.allclose(table.rotation(), rotate_z(table.angle_rad()))
    finally:
        world.close()


@pytest.mark.parametrize(
    "bad", [{"half_size_m": 0.0}, {"max_speed_radps": -1.0}, {"drive": "magic"}]
)
def test_bad_configs_are_refused(bad):
    with pytest.raises(JengaError):
        TurntableConfig(**bad)


def test_a_non_finite_angle_is_refused():
    world, table = _world(levels=2)
    try:
        with pytest.raises(JengaError, match="finite"):
            table.turn_to(float("nan"))
    finally:
        world.close()


@pytest.mark.slow
def test_a_tower_on_thin_legs_stands_still_after_a_quarter_turn():
    # The seed-0 tower with the centres of levels 1 and 2 and L3S2 gone, as in a kimura2010
    # game, where with warm starting 0.85 its top rocked 0.4-0.9 mm peak to peak after turns
    # and a block lowered on it landed 1.25 mm and 0.93 deg off its slot. Measured here: L17S1
    # sways 0.0014 mm over the second after a quarter turn (0.18 mm at 0.85, which fails this);
    # a full tower 0.002-0.007 mm.
    world, table = _world(levels=18, seed=0)
    try:
        for name in ("L1S1", "L2S1", "L3S2"):
            world.remove_block(name)
        world.step(0.5)
        table.turn_to(math.pi / 2)
        world.step(0.5)
        rot = rotate_z(-table.angle_rad())
        path = []
        for _ in range(240):
            world.step(1 / 240)
            path.append(rot @ world.block_pose("L17S1")[0])
        sway = np.ptp(np.array(path)[:, :2], axis=0).max()
        assert sway < 0.05e-3, f"L17S1 sways {sway * 1000:.3f} mm"
    finally:
        world.close()
