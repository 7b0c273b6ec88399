"""Tests of the pybullet world: true inertia, effective friction, independence, loads, standing,
reversible removal, snapshots, the negative controls and pulling.

The default set uses 6- and 8-level towers and short simulated times; the full 18-level tower
is in the ``slow`` set. Every physics threshold below sits next to the number it was measured
at (pybullet 3.2.7, DIRECT mode, fixed seeds, so the runs are deterministic).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jenga_vision.errors import ImpossibleTowerError, JengaError
from jenga_vision.tower import DispersionConfig, TowerSpec, full_occupancy, parse_block_name
from render.physics_client import pybullet
from render.world import (
    CollapseCriteria,
    JengaWorld,
    PhysicsConfig,
    PhysicsDivergedError,
    PullResult,
    WorldState,
)

SMALL = TowerSpec(levels=6)
MEDIUM = TowerSpec(levels=8)
FULL = TowerSpec()


def _world(spec=SMALL, *, seed=0, dispersion=None, **kwargs) -> JengaWorld:
    return JengaWorld(spec, seed=seed, dispersion=dispersion, visual=False, **kwargs)


def _max_motion(world: JengaWorld) -> tuple[float, float]:
    motion = world.motion_from_reference().values()
    return max(d for d, _ in motion), max(t for _, t in motion)


def _max_motion_over(world: JengaWorld, seconds: float, sample_s: float = 0.1):
    """Step ``seconds``, sampling the drift and tilt every ``sample_s``: the largest of each."""
    drift = tilt = 0.0
    for _ in range(round(seconds / sample_s)):
        world.step(sample_s)
        d, t = _max_motion(world)
        drift, tilt = max(drift, d), max(tilt, t)
    return drift, tilt


# ----------------------------------------------------------------------------- bodies
@pytest.mark.parametrize("dispersion", [None, DispersionConfig()], ids=["nominal", "dispersed"])
def test_pybullet_inertia_and_mass_are_the_true_box_values(dispersion):
    """Guards against pybullet_data's jenga.urdf trap (1 kg m^2, ~70,000x too large)."""
    with _world(dispersion=dispersion) as world:
        assert len(world.block_ids) == 18
        for name, body in world.block_ids.items():
            dims = world.placements[name].dims
            info = world.client.getDynamicsInfo(body, -1)
            assert info[0] == pytest.approx(dims.mass_kg, rel=1e-12), name
            assert info[2] == pytest.approx(dims.inertia_diag_kgm2, rel=1e-9), name
            assert max(info[2]) < 1e-5  # 6.7e-6 kg m^2 at most for a 12.8 g block
        if dispersion is not None:
            masses = {world.client.getDynamicsInfo(b, -1)[0] for b in world.block_ids.values()}
            assert len(masses) == 18  # each block its own mass, not one shared value


@pytest.mark.parametrize(("mu", "mu_ground"), [(0.213, 0.5), (0.4, 0.3), (0.09, 0.6)])
def test_friction_is_set_per_body_as_sqrt_mu(mu, mu_ground):
    """pybullet multiplies the two bodies' coefficients: sqrt(mu) each gives mu per pair."""
    physics = PhysicsConfig(mu=mu, mu_ground=mu_ground)
    with _world(physics=physics) as world:
        c = world.client
        for name, body in world.block_ids.items():
            lateral = c.getDynamicsInfo(body, -1)[1]
            assert lateral == pytest.approx(math.sqrt(mu), rel=1e-9), name
            assert lateral * lateral == pytest.approx(mu, rel=1e-9)
        table = c.getDynamicsInfo(world.scene_ids["table"], -1)[1]
        assert table * math.sqrt(mu) == pytest.approx(mu_ground, rel=1e-9)


def _slide_under_tilted_gravity(spec, physics, ratio, level):
    """Tilt gravity along +x to tan(angle) = ratio and return how far each block of ``level``
    slides along x in 0.5 s, in m."""
    with _world(spec, physics=physics) as world:
        world.step(0.1)
        world.set_reference()
        angle = math.atan(ratio)
        g = physics.gravity_mps2
        world.client.setGravity(g * math.sin(angle), 0, -g * math.cos(angle))
        world.step(0.5)
        return [
            world.block_pose(f"L{level}S{s}")[0][0] - world.reference[f"L{level}S{s}"][0][0]
            for s in range(3)
        ]


@pytest.mark.parametrize(("factor", "slides"), [(0.85, False), (1.15, True)])
def test_effective_block_block_friction_is_mu(factor, slides):
    """Level 1 slides over level 0 once the slope passes mu (0.213), not mu^2 (0.045).

    Measured: 0.04 mm of creep at 0.85 mu, 22-25 mm of sliding at 1.15 mu in 0.5 s.
    """
    physics = PhysicsConfig()
    moved = _slide_under_tilted_gravity(TowerSpec(levels=2), physics, factor * physics.mu, 1)
    if slides:
        assert min(moved) > 0.005
    else:
        assert max(abs(m) for m in moved) < 0.0005


@pytest.mark.parametrize(("factor", "slides"), [(0.85, False), (1.15, True)])
def test_effective_block_table_friction_is_mu_ground(factor, slides):
    """Measured: 0.001 mm at 0.85 mu_ground, 52 mm at 1.15 mu_ground in 0.5 s."""
    physics = PhysicsConfig(mu_ground=0.3)
    moved = _slide_under_tilted_gravity(TowerSpec(levels=1), physics, factor * 0.3, 0)
    if slides:
        assert min(moved) > 0.005
    else:
        assert max(abs(m) for m in moved) < 0.0005


def test_physics_config_rejects_bad_values():
    for kwargs in (
        {"time_step_s": 0.0},
        {"time_step_s": 0.02},
        {"solver_iterations": 0},
        {"mu": -0.1},
        {"mu_ground": math.nan},
    ):
        with pytest.raises(JengaError):
            PhysicsConfig(**kwargs)


def test_world_rejects_an_impossible_occupancy():
    occ = full_occupancy(6)
    occ[2] = [1, 0, 0]
    with pytest.raises(ImpossibleTowerError):
        _world(occupancy=occ)


# ----------------------------------------------------------------------------- independence
def test_two_worlds_are_independent_and_seeded():
    disp = DispersionConfig()
    with (
        _world(seed=3, dispersion=disp) as a,
        _world(seed=3, dispersion=disp) as b,
        _world(seed=4, dispersion=disp) as c,
    ):
        assert a.client.id != b.client.id
        assert a.dims == b.dims
        assert a.dims != c.dims
        b_before = b.block_poses()
        # Stepping a does not move b, even by a bit.
        a.client.resetBaseVelocity(a.block_ids["L5S1"], [0, 0, 2.0], [0, 0, 0])
        a.step(0.2)
        assert a.time_s == pytest.approx(0.2)
        assert b.time_s == 0.0
        assert _max_motion(a)[0] > 0.01  # the kicked block flew
        for name, (pos, orn) in b.block_poses().items():
            np.testing.assert_array_equal(pos, b_before[name][0])
            np.testing.assert_array_equal(orn, b_before[name][1])
        # The same seed and the same steps give the same poses, to the bit.
        with _world(seed=3, dispersion=disp) as d:
            b.step(0.2)
            d.step(0.2)
            assert max(_max_motion(b)) > 0  # the tower did settle a little
            for name, (pos, orn) in b.block_poses().items():
                other_pos, other_orn = d.block_pose(name)
                np.testing.assert_array_equal(pos, other_pos)
                np.testing.assert_array_equal(orn, other_orn)


def test_closed_world_can_be_closed_again():
    world = _world()
    world.close()
    world.close()


# ----------------------------------------------------------------------------- loads
def test_load_under_each_level_is_the_weight_above():
    with _world() as world:
        world.step(0.5)
        loads = world.load_under_level_N()
        assert loads.shape == (6,)
        for level in range(6):
            weight = world.weight_above_N(level)
            # Measured: within 6e-5 relative at every level.
            assert loads[level] == pytest.approx(weight, rel=0.02), level
        # Hand-computed: 18 blocks of 12.8 g on the table, 3 on the top level.
        assert world.weight_above_N(0) == pytest.approx(18 * 0.0128 * 9.81, rel=1e-12)
        assert world.weight_above_N(5) == pytest.approx(3 * 0.0128 * 9.81, rel=1e-12)


def test_nominal_small_tower_stands_still():
    with _world() as world:
        verdict = world.watch(1.0, stop_at_rest=False)
        assert not verdict.collapsed
        assert verdict.watched_s == pytest.approx(1.0)
        # Measured: 0.011 mm and 0.023 deg; the bar is 0.5 mm.
        assert verdict.max_drift_m < 0.0005
        assert verdict.max_tilt_deg < 0.5


# ----------------------------------------------------------------------------- removal
def test_remove_and_restore_block_are_reversible():
    name = "L2S0"
    with _world() as world:
        world.step(0.2)
        body = world.block_ids[name]
        dims = world.placements[name].dims
        built_z = world.placements[name].center_m[2]
        load_before = world.block_loads_N()[name]
        assert load_before > 0.01  # a nominal tower clamps every block

        world.remove_block(name)
        assert name not in world.present
        assert name not in world.block_poses()
        assert world.block_pose(name)[0][2] < -1.0  # parked far away
        with pytest.raises(JengaError, match="already removed"):
            world.remove_block(name)
        world.step(0.2)
        assert world.block_pose(name)[0][2] < -1.0  # stays parked, does not fall forever
        assert name not in world.block_loads_N()

        world.restore_block(name)
        assert name in world.present
        info = world.client.getDynamicsInfo(body, -1)
        assert info[0] == pytest.approx(dims.mass_kg, rel=1e-12)
        assert info[2] == pytest.approx(dims.inertia_diag_kgm2, rel=1e-9)
        with pytest.raises(JengaError, match="already in the tower"):
            world.restore_block(name)
        world.step(0.3)
        # It collides again: it neither falls through the level below (a free fall would take
        # it 0.44 m down in 0.3 s) nor lets the level above sink onto it; it carries load.
        assert world.block_pose(name)[0][2] == pytest.approx(built_z, abs=1e-4)
        assert world.block_loads_N()[name] > 0.01
        for level in range(6):
            assert world.load_under_level_N()[level] == pytest.approx(
                world.weight_above_N(level), rel=0.02
            )
        assert world.weight_above_N(0) == pytest.approx(18 * 0.0128 * 9.81, rel=1e-12)


def test_a_block_takes_the_name_of_a_top_slot_whose_block_fell_off():
    with _world() as world:
        top = world.levels
        first, second = world.block_ids["L1S0"], world.block_ids["L2S0"]
        for name in ("L1S0", "L2S0"):
            world.remove_block(name)
        above = world.placements["L5S1"].center_m
        pose = ([above[0], above[1], above[2] + world.spec.block_height_m], [0, 0, 0, 1])
        world.restore_block("L1S0", pose)
        world.rename_block("L1S0", f"L{top}S1")
        world.remove_block(f"L{top}S1")  # it fell off the top
        world.restore_block("L2S0", pose)
        world.rename_block("L2S0", f"L{top}S1")
        # The one that fell off took the name of the slot the new one left (empty too).
        assert world.block_ids[f"L{top}S1"] == second
        assert world.block_ids["L2S0"] == first
        assert f"L{top}S1" in world.present and "L2S0" not in world.present
        assert world.name_of(first) == "L2S0" and world.name_of(second) == f"L{top}S1"
        assert world.placements["L2S0"].dims.level == 2
        assert world.placements[f"L{top}S1"].dims.slot == 1
        with pytest.raises(JengaError, match="is another block"):
            world.rename_block("L3S1", f"L{top}S1")


@pytest.mark.parametrize("bad", ["L9S0", "L6S0", "L2S3", "nope", "table"])
def test_unknown_block_names_raise(bad):
    with _world() as world:
        for call in (world.remove_block, world.restore_block, world.block_pose, world.pull_block):
            with pytest.raises(JengaError):
                call(bad)


def test_save_and_restore_state_round_trip():
    with _world(dispersion=DispersionConfig()) as world:
        world.step(0.1)
        world.remove_block("L3S1")
        state = world.save_state()
        assert isinstance(state, WorldState)
        assert state.present == frozenset(world.block_ids) - {"L3S1"}
        saved = world.block_poses()

        world.restore_block("L3S1")
        world.remove_block("L2S0")
        world.client.resetBaseVelocity(world.block_ids["L5S2"], [0, 0, 2.0], [0, 0, 0])
        world.step(0.2)
        assert _max_motion(world)[0] > 0.05  # things did move

        world.restore_state(state)
        assert world.present == set(state.present)
        assert world.time_s == state.time_s
        assert sorted(world.block_poses()) == sorted(saved)
        for name, (pos, orn) in world.block_poses().items():
            np.testing.assert_allclose(pos, saved[name][0], atol=1e-9, rtol=0)
            np.testing.assert_allclose(orn, saved[name][1], atol=1e-9, rtol=0)
            lin, ang = world.block_velocity(name)
            np.testing.assert_allclose(lin, state.bodies[name][2], atol=1e-9, rtol=0)
            np.testing.assert_allclose(ang, state.bodies[name][3], atol=1e-9, rtol=0)
        # L2S0 is back with its mass, L3S1 parked again without.
        c = world.client
        assert c.getDynamicsInfo(world.block_ids["L2S0"], -1)[0] > 0.01
        assert c.getDynamicsInfo(world.block_ids["L3S1"], -1)[0] == 0.0
        # And the restored tower stands again.
        world.set_reference()
        assert not world.watch(0.3, stop_at_rest=False).collapsed


def test_restore_state_rejects_a_state_of_another_tower():
    with (
        _world() as small,
        _world(MEDIUM) as medium,
        pytest.raises(JengaError, match="different tower"),
    ):
        small.restore_state(medium.save_state())


# ----------------------------------------------------------------------------- verdicts
def test_a_settled_tower_still_falls_when_undermined():
    """Sleeping must not fake stability: a sleeping tower ignores a removal.

    Bullet puts bodies to sleep after 2 s at rest, so the tower first stands for 2.5 s (with
    sleeping enabled, measured: the same removal then reads as standing, drift 0).
    """
    with _world() as world:
        world.step(2.5)
        world.set_reference()
        world.remove_block("L2S1")
        world.remove_block("L2S0")
        verdict = world.watch(0.5)
        assert verdict.collapsed
        # Measured: detected at 0.05 s, the level above tilted ~10 deg.
        assert verdict.watched_s <= 0.5
        assert verdict.worst_block is not None
        assert int(verdict.worst_block[1:].split("S")[0]) >= 3  # above the removed pair


@pytest.mark.parametrize(
    ("spec", "removed"),
    [
        (SMALL, ["L2S0"]),
        (SMALL, ["L2S2"]),
        (SMALL, ["L2S1"]),
        (SMALL, ["L2S0", "L2S2"]),
        (MEDIUM, ["L3S0"]),
        (MEDIUM, ["L3S0", "L3S2"]),
    ],
    ids=lambda v: "-".join(v) if isinstance(v, list) else f"{v.levels}lv",
)
def test_negative_control_legal_removals_stand(spec, removed):
    with _world(spec) as world:
        world.settle(1.0)
        for name in removed:
            world.remove_block(name)
        verdict = world.watch(1.0, stop_at_rest=False)
        assert not verdict.collapsed
        # Measured: <= 0.015 mm and <= 0.016 deg (physics-notes: others < 1 mm).
        assert verdict.max_drift_m < 0.001
        assert verdict.max_tilt_deg < 1.0


@pytest.mark.parametrize(
    ("spec", "removed"),
    [(SMALL, ["L2S1", "L2S0"]), (SMALL, ["L2S1", "L2S2"]), (MEDIUM, ["L3S1", "L3S0"])],
    ids=lambda v: "-".join(v) if isinstance(v, list) else f"{v.levels}lv",
)
def test_negative_control_centre_and_side_topples(spec, removed):
    with _world(spec) as world:
        world.settle(1.0)
        for name in removed:
            world.remove_block(name)
        verdict = world.watch(0.5)
        assert verdict.collapsed
        assert verdict.watched_s < 0.2  # measured 0.05 s (drift 5.9-6.9 mm, tilt 8-10 deg)
        # It really falls, not just jitters past the limit: 0.5 s later blocks have moved
        # 110-250 mm (measured), where the legal removals above stay under 0.02 mm.
        world.step(0.5)
        assert _max_motion(world)[0] > 0.02


@pytest.mark.parametrize("dispersion", [None, DispersionConfig()], ids=["nominal", "dispersed"])
def test_settle_raises_when_the_tower_cannot_stand(dispersion):
    with _world(dispersion=dispersion) as world:
        world.remove_block("L2S1")
        world.remove_block("L2S2")
        with pytest.raises(ImpossibleTowerError, match="fell while settling"):
            world.settle(0.5)


def test_watch_stops_early_at_rest():
    with _world() as world:
        world.step(0.3)
        verdict = world.watch(2.0, criteria=CollapseCriteria(rest_window_s=0.1))
        assert verdict.at_rest
        assert not verdict.collapsed
        assert verdict.watched_s < 0.5


def test_watch_does_not_judge_an_excluded_block():
    """A block taken off the top and dropped beside the tower is a fall, unless it is the
    block being moved (Jenga's rules), which ``exclude`` names."""
    with _world() as world:
        world.step(0.2)
        world.set_reference()
        top = f"L{world.levels - 1}S0"
        pos, orn = world.block_pose(top)
        world.client.resetBasePositionAndOrientation(
            world.block_ids[top], [pos[0] + 0.2, pos[1], 0.0075], orn
        )
        assert world.watch(0.2).collapsed
        verdict = world.watch(0.2, exclude=(top,))
        assert not verdict.collapsed and verdict.worst_block is None


# ----------------------------------------------------------------------------- left alone
def test_a_tower_left_alone_at_rest_freezes_and_thaws_with_its_masses_back():
    with _world(MEDIUM) as world:
        world.settle(0.5)
        masses = {b: world.client.getDynamicsInfo(b, -1)[:3] for b in world.block_ids.values()}
        before = world.block_poses()
        with world.left_alone():
            world.step(1.0)
            assert world.frozen
            # Static: the solver no longer moves them at all.
            frozen_at = world.block_poses()
            world.step(0.2)
            assert all(
                np.array_equal(world.block_poses()[n][0], frozen_at[n][0]) for n in frozen_at
            )
        assert not world.frozen
        assert 0.5 < world.frozen_s < 0.95
        for body, info in masses.items():
            assert world.client.getDynamicsInfo(body, -1)[:3] == info
        # It froze where it rested: within the solver's jitter of where it stood.
        moved = max(np.linalg.norm(world.block_poses()[n][0] - before[n][0]) for n in before)
        assert moved < 5e-5
        # And the thawed tower is a tower again: a legal removal stands, an illegal one falls.
        world.remove_block("L3S0")
        assert not world.watch(0.5, stop_at_rest=False).collapsed
        world.remove_block("L3S1")
        assert world.watch(0.5).collapsed


def test_a_removal_while_frozen_thaws_the_tower_and_it_falls():
    """Sleeping's trap (physics-notes.md): a frozen tower must still react to a removal."""
    with _world(SMALL) as world:
        world.settle(0.5)
        with world.left_alone():
            world.step(0.5)
            assert world.frozen
            world.remove_block("L2S1")
            world.remove_block("L2S0")
            assert not world.frozen
            verdict = world.watch(0.5)
        assert verdict.collapsed and verdict.watched_s < 0.2


def test_a_moving_tower_is_not_frozen():
    with _world(SMALL) as world:
        world.settle(0.5)
        world.remove_block("L2S1")
        world.remove_block("L2S0")
        with world.left_alone():
            world.step(0.5)
            assert not world.frozen
        assert _max_motion(world)[0] > 0.02


def test_a_body_coming_near_a_frozen_tower_thaws_it_before_it_touches():
    with _world(SMALL) as world:
        world.settle(0.5)
        pos, _ = world.block_pose("L2S1")  # its end faces -y: slots lie along y on even levels
        half_y = world.placements["L2S1"].dims.length_m / 2
        c = world.client
        # A solid cube driven toward the block's end, 0.1 mm a step (an arm's fingertip).
        shape = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[0.005] * 3)
        start = [pos[0], pos[1] - half_y - 0.02, pos[2]]
        probe = c.createMultiBody(0.0, shape, -1, start)
        world.add_body("probe", probe, occluder=True)
        with world.left_alone():
            world.step(0.5)
            assert world.frozen
            gap_at_thaw = None
            for k in range(200):
                y = start[1] + 1e-4 * k
                c.resetBasePositionAndOrientation(probe, [pos[0], y, pos[2]], [0, 0, 0, 1])
                world.step(world.physics.time_step_s)
                if not world.frozen:
                    gap_at_thaw = (pos[1] - half_y) - (y + 0.005)
                    break
        assert gap_at_thaw is not None and 0 < gap_at_thaw <= 0.0021


def test_pinned_blocks_hold_still_under_a_load_and_get_their_masses_back():
    """The far field of a skill's work: static while pinned, the tower whole again after."""
    with _world(MEDIUM) as world:
        world.settle(0.5)
        masses = {b: world.client.getDynamicsInfo(b, -1)[:3] for b in world.block_ids.values()}
        low = [n for n in world.present if parse_block_name(n)[0] in (1, 2)]
        with world.pinned(low):
            # Level 0 lies on the turntable's plate: it stays dynamic (freeze_blocks).
            assert world.pinned_names == frozenset(low)
            held = {n: world.block_pose(n)[0] for n in low}
            # A side block of level 2 pushed hard along its axis does not move; a free one does.
            push = [0.0, -0.3, 0.0]
            for _ in range(24):
                for name in ("L2S0", "L5S0"):
                    world.client.applyExternalForce(
                        world.block_ids[name],
                        -1,
                        push,
                        world.block_pose(name)[0],
                        pybullet.WORLD_FRAME,
                    )
                world.step(world.physics.time_step_s)
            assert all(np.array_equal(world.block_pose(n)[0], held[n]) for n in low)
            assert np.linalg.norm(world.block_pose("L5S0")[0] - world.reference["L5S0"][0]) > 0.005
            # A freeze inside the span leaves the pins to the span; thawing does not unpin.
            world.thaw()
            assert world.pinned_names == frozenset(low)
            # A pinned block taken out is no longer pinned, and comes back with its mass.
            world.remove_block("L1S1")
            assert "L1S1" not in world.pinned_names
            world.restore_block("L1S1", world.reference["L1S1"])
        assert world.pinned_names == frozenset()
        for body, info in masses.items():
            assert world.client.getDynamicsInfo(body, -1)[:3] == info, world._name_of[body]


def test_a_link_that_passes_through_a_block_is_not_near_it():
    with _world(SMALL) as world:
        world.settle(0.5)
        c = world.client
        shape = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[0.002] * 3)
        pos, _ = world.block_pose("L2S1")
        probe = c.createMultiBody(0.0, shape, -1, list(pos))  # inside the block
        world.add_body("probe", probe, occluder=True)
        body = world.block_ids["L2S1"]
        assert body in world.blocks_near([probe])
        world.set_pair_collision(probe, -1, body, False)
        assert body not in world.blocks_near([probe])
        with world.left_alone():
            world.step(0.5)
            assert world.frozen  # the probe inside L2S1 does not wake the tower
        world.set_pair_collision(probe, -1, body, True)
        assert body in world.blocks_near([probe])


# ----------------------------------------------------------------------------- divergence
def test_exploding_block_raises_physics_diverged():
    with _world() as world:
        world.step(0.05)
        world.client.resetBaseVelocity(world.block_ids["L5S1"], [0, 0, 100.0], [0, 0, 0])
        with pytest.raises(PhysicsDivergedError, match=r"diverged.*L5S1.*m/s") as info:
            world.step(0.1)
        assert isinstance(info.value, JengaError)
        assert "limit" in str(info.value)


def test_nan_step_request_is_refused():
    with _world() as world:
        for bad in (math.nan, -1.0, math.inf):
            with pytest.raises(JengaError):
                world.step(bad)


# ----------------------------------------------------------------------------- pulling
def test_pull_side_block_extracts_it():
    """A loaded side block of a low level of an 8-level tower comes out cleanly.

    Seed 7's L1S0 carries 0.34 N from above. Measured: extracted, peak 0.14 N, others 0.11 mm
    (before the grip held the block's orientation, it tipped ~55 mm out and dragged the level
    above 5 mm: outcome "failed").
    """
    name = "L1S0"
    with _world(MEDIUM, seed=7, dispersion=DispersionConfig()) as world:
        world.step(0.3)
        world.set_reference()
        assert world.block_loads_N()[name] > 0.1  # a loaded block, not a loose one
        result = world.pull_block(name)
        assert isinstance(result, PullResult)
        assert result.outcome == "extracted", result.reason
        assert not result.collapsed
        assert world.present == set(world.block_ids) - {name}
        assert 0.0 < result.peak_force_N < 2.0
        assert result.others_max_displacement_m < 0.002
        assert result.travel_m[-1] >= 0.075  # a block length out
        assert len(result.times_s) == len(result.pull_force_N) == len(result.travel_m)
        assert world.block_pose(name)[0][2] < -1.0  # taken away


def test_pull_with_tiny_force_limit_aborts():
    name = "L3S0"
    with _world(MEDIUM) as world:
        world.step(0.3)
        world.set_reference()
        result = world.pull_block(name, max_force_N=0.01)
        assert result.outcome == "aborted"
        assert "above 0.01 N" in result.reason
        assert name in world.present
        assert not result.collapsed
        # The target speeds up smoothly, so the force crosses the limit early and barely:
        # no step-change spike (before the ramp the first step alone read kd * v = 0.09 N).
        assert 0.01 < result.peak_force_N < 0.02
        assert result.travel_m[-1] < 0.001
        assert world.block_pose(name)[0] == pytest.approx(world.reference[name][0], abs=1e-4)


def test_pull_refuses_bad_requests():
    with _world(MEDIUM) as world:
        world.remove_block("L3S0")
        with pytest.raises(JengaError, match="already removed"):
            world.pull_block("L3S0")
        with pytest.raises(JengaError):
            world.pull_block("L3S2", direction=0)
        with pytest.raises(JengaError):
            world.pull_block("L3S2", speed_mps=0.0)


@pytest.mark.parametrize(
    ("seed", "dispersion", "name"),
    [
        (0, None, "L2S0"),  # measured: PhysicsDivergedError at 157 m/s, t = 2.9 s
        (5, DispersionConfig(), "L3S0"),  # measured: "extracted" with a 5676 N peak force
    ],
    ids=["nominal-L2S0", "seed5-L3S0"],
)
def test_pull_does_not_diverge_when_the_block_comes_free(seed, dispersion, name):
    with _world(MEDIUM, seed=seed, dispersion=dispersion) as world:
        world.step(0.3)
        world.set_reference()
        result = world.pull_block(name)
        assert result.peak_force_N < 2.0, result.peak_force_N


# ----------------------------------------------------------------------------- slow: full tower
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_full_dispersed_tower_stands_from_the_as_built_pose(seed):
    with _world(FULL, seed=seed, dispersion=DispersionConfig()) as world:
        drift, tilt = _max_motion_over(world, 5.0, sample_s=0.1)
        # Measured (seeds 0-3), warm starting 0.5: drift 0.21, 0.34, 0.24, 0.24 mm, all of it
        # the first sag. At 0.85: 0.17, 0.30, 0.29, 0.46 mm (seed 3's L1S1 creeping); at 0.7
        # seed 3 fails, 1.2 mm and growing. Tilt at 0.85: 0.05-0.12 deg.
        assert drift <= 0.001
        assert tilt < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("removed", [["L7S0"], ["L7S2"], ["L7S1"], ["L7S0", "L7S2"]], ids="-".join)
def test_full_tower_negative_control_legal_removals_stand(removed):
    with _world(FULL, dispersion=DispersionConfig()) as world:
        world.settle(1.0)
        for name in removed:
            world.remove_block(name)
        verdict = world.watch(2.0, stop_at_rest=False)
        assert not verdict.collapsed
        # Measured: 0.04-0.23 mm and 0.10-0.11 deg over 2 s.
        assert verdict.max_drift_m < 0.001
        assert verdict.max_tilt_deg < 1.0


@pytest.mark.slow
@pytest.mark.parametrize(
    "removed",
    [["L7S1", "L7S0"], ["L7S1", "L7S2"], ["L14S1", "L14S0"], ["L14S1", "L14S2"]],
    ids="-".join,
)
def test_full_tower_negative_control_centre_and_side_topples(removed):
    with _world(FULL, dispersion=DispersionConfig()) as world:
        world.settle(1.0)
        for name in removed:
            world.remove_block(name)
        verdict = world.watch(1.0)
        assert verdict.collapsed
        # Measured: detected after 0.067 s at level 7 (drift 5.3 mm, tilt 2.3 deg) and after
        # 0.05 s at level 14 (tilt 10.2 deg, drift 7.1 mm).
        assert verdict.watched_s < 0.2
        assert verdict.max_drift_m > 0.005 or verdict.max_tilt_deg > 5.0
        level = int(removed[0][1:].split("S")[0])
        assert int(verdict.worst_block[1:].split("S")[0]) > level
        world.step(0.5)
        assert _max_motion(world)[0] > 0.05  # measured 320-380 mm: it came down


def test_pull_loaded_side_block_of_a_nominal_tower_disturbs_little():
    # Nominal 8-level tower, L3S0 carries 0.52 N. Measured: extracted, peak 0.22 N, others
    # 0.03 mm; without the held grip this pull dragged the level above 5 mm ("failed").
    with _world(MEDIUM, seed=0, dispersion=None) as world:
        world.step(0.3)
        world.set_reference()
        result = world.pull_block("L3S0")
        assert result.outcome == "extracted", result.reason
        assert 0.1 < result.peak_force_N < 0.6
        assert result.others_max_displacement_m < 0.001


@pytest.mark.slow
@pytest.mark.parametrize("name", ["L7S0", "L7S1"])
def test_full_tower_pull_from_level_7(name):
    # physics-notes.md measured 2.1 / 0.4 mm (side / centre) at 100 iterations with a PD
    # orientation hold; with the grip held rigidly: 0.37 / 0.18 mm, peaks 0.50 / 0.32 N.
    with _world(FULL, seed=0, dispersion=None) as world:
        world.settle(0.5)
        result = world.pull_block(name)
        assert result.outcome == "extracted", result.reason
        assert not result.collapsed
        assert result.others_max_displacement_m < 0.001
        assert 0.2 < result.peak_force_N < 1.0


@pytest.mark.parametrize("across", [False, True], ids=["along", "across"])
def test_pull_force_matches_friction_on_the_block(across):
    # The relation the force-threshold judgment relies on: the peak pull force is friction
    # from the faces above and below, mu * (N_above + N_below). Measured on the nominal 8-level
    # tower's L1S0 (0.84 N from above): peak 0.34 N along / 0.43 N across vs 0.385 N predicted.
    with _world(MEDIUM, seed=0, dispersion=None) as world:
        world.step(0.3)
        world.set_reference()
        n_above = world.block_loads_N()["L1S0"]
        n_below = n_above + world.placements["L1S0"].dims.mass_kg * world.physics.gravity_mps2
        result = world.pull_block("L1S0", across=across)
        assert result.outcome == "extracted", result.reason
        predicted = world.physics.mu * (n_above + n_below)
        assert result.peak_force_N == pytest.approx(predicted, rel=0.3)
        assert result.others_max_displacement_m < 0.001


def test_loose_block_pulls_with_its_own_weight_only():
    # Seed 3's L6S0 carries nothing (its level's centre is 10 um thicker): friction is
    # mu * m g = 0.026 N from below; measured peak 0.035 N. No landing spike once it is out.
    # (L3S2 was this test's block until warm starting went from 0.85 to 0.5, which settles
    # 0.05 N onto it.)
    with _world(MEDIUM, seed=3, dispersion=DispersionConfig()) as world:
        world.step(0.3)
        world.set_reference()
        assert world.block_loads_N()["L6S0"] < 0.01
        result = world.pull_block("L6S0", across=True)
        assert result.outcome == "extracted"
        assert result.peak_force_N < 0.06


def test_centre_block_cannot_leave_sideways():
    with _world(SMALL) as world, pytest.raises(JengaError, match="centre block"):
        world.pull_block("L2S1", across=True)
