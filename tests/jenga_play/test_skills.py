"""The robot's skills on simulated towers: side and centre extraction, placing on top, aborts.

The default set uses small towers (5 to 8 levels); the full 18-level bars (every side block of
levels 2-15 on fresh towers; nine blocks placed into three levels) are ``slow``. Figures next
to thresholds were measured with pybullet 3.2.7 (deterministic for a seed).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from jenga_play import skills
from jenga_play.kinematics import UnreachableError
from jenga_play.margins import rank_candidates
from jenga_play.opponents import place_exactly
from jenga_play.perception import PerceptionConfig
from jenga_play.skills import Robot, SkillError, extract, extract_side, place_on_top
from jenga_play.tower_state import TowerState
from jenga_vision.tower import TowerSpec, parse_block_name
from render.world import DispersionConfig


def _model(world):
    occ = [
        [1 if f"L{lv}S{s}" in world.present else 0 for s in range(3)]
        for lv in range(world.spec.levels)
    ]
    state = TowerState.from_block_dims(world.dims, occ, spec=world.spec, mu=world.physics.mu)
    return rank_candidates(state)


LOOSE = "L5S2"


@pytest.fixture(scope="module")
def loose_side():
    """L5S2 of an 8-level tower (seed 1): loose by the model and in the world (0.000 N).

    (It was L4S0 before warm starting went from 0.85 to 0.5; the world now puts 0.095 N on
    L4S0 from above.)"""
    robot = Robot.build(TowerSpec(levels=8), seed=1)
    assert robot.world.block_loads_N()[LOOSE] < 0.01
    ticks = []  # (phase, the tower frozen?) at every tick of the skill
    robot.observers.append(lambda r: ticks.append((r.arm.log.events[-1][1], r.world.frozen)))
    result = extract(robot, LOOSE)
    robot.ticks = ticks
    yield robot, result
    robot.close()


def test_a_loose_side_block_comes_out_and_the_others_stay(loose_side):
    robot, r = loose_side
    assert r.outcome == "extracted", r.reason
    assert r.status == "done"
    assert r.skill == "extract_side"
    assert LOOSE not in robot.world.present
    assert r.others_max_displacement_m < 0.002  # measured 0.19 mm
    assert not r.collapsed
    # The block travelled its length and more, along its axis.
    assert r.travel_m.max() > robot.world.placements[LOOSE].dims.length_m


def test_the_jaws_slide_round_a_side_block_with_the_tower_frozen_and_it_wakes_to_the_grip(
    loose_side,
):
    # The open jaws touch nothing until they close (the fingers pass through the block's
    # neighbours and stand 5 mm off its sides), so the tower stays frozen up to the grip; it
    # thaws a tick before the jaws close and stays live through the pull.
    robot, _ = loose_side
    phases = [p for p, _ in robot.ticks]
    grip = phases.index("grip")
    assert robot.ticks[grip - 2] == ("approach", True)
    assert not any(frozen for p, frozen in robot.ticks[grip - 1 :] if p in ("grip", "pull"))


def test_the_pull_force_is_mu_times_the_normal_load(loose_side):
    _, r = loose_side
    # Measured +18 %: the start's stiction (L4S0 read +28 % with warm starting 0.85 and the
    # 33 ms sensor window).
    assert r.peak_force_N == pytest.approx(r.peak_model_force_N, rel=0.3)
    starts = {p: t for t, p in r.phases}
    sliding = (r.times_s > starts["pull"] + 0.5) & (r.times_s < starts["lift"] - 0.3)
    # Out past the level's blocks, the block has no contact left and mu N is zero.
    sliding &= r.model_force_N > 0
    assert sliding.sum() > 100
    ratio = np.median(r.force_N[sliding] / r.model_force_N[sliding])
    assert ratio == pytest.approx(1.0, abs=0.05)  # measured 1.02 while sliding


def test_the_result_carries_the_contract_fields_and_the_profile(loose_side):
    _, r = loose_side
    d = r.to_dict(profile=True)
    for key in ("outcome", "reason", "peak_force_N", "others_max_displacement_mm"):
        assert key in d
    assert d["outcome"] == "extracted"
    assert d["others_max_displacement_mm"] == pytest.approx(
        r.others_max_displacement_m * 1000, abs=1e-4
    )
    assert len(d["profile"]["force_N"]) == r.times_s.size
    assert [p["phase"] for p in d["phases"]][:2] == ["turn", "approach"]
    json.dumps(d, allow_nan=False)
    assert r.wrist_force_N.shape == (r.times_s.size, 3)
    assert r.jaw_force_N.shape == (r.times_s.size, 2)
    # The jaws squeezed during the pull.
    pull = r.times_s > dict((p, t) for t, p in r.phases)["pull"]
    assert np.median(r.jaw_force_N[pull].min(axis=1)) > 3.0


def test_the_pull_keeps_its_pace_where_aborts_come_and_speeds_up_after(loose_side):
    robot, r = loose_side
    cfg = robot.config
    phases = {p: t for t, p in r.phases}
    pull = (r.times_s > phases["pull"]) & (r.times_s < phases["lift"])
    t, travel = r.times_s[pull], r.travel_m[pull]
    speed = np.gradient(travel, t)
    assert travel.max() > 0.075
    # The measured pace over the first 35 mm (where every force abort of 19 games came),
    # twice it over the rest of the 80 mm.
    assert cfg.pull_fast_speed_mps == pytest.approx(2 * cfg.pull_speed_mps)
    slow = travel < cfg.pull_fast_after_m - 0.002
    assert speed[slow].max() < cfg.pull_speed_mps * 1.15
    assert speed.max() > cfg.pull_speed_mps * 1.5
    assert speed.max() < cfg.pull_fast_speed_mps * 1.15
    one = robot._profile(0.085, cfg.pull_speed_mps, cfg.pull_accel_mps2)
    two = robot._profile(0.085, 0.03, 0.05, (0.035, 0.06, 0.2))
    assert two[-1] == pytest.approx(0.085) and np.all(np.diff(two) >= 0)
    step = np.diff(two, prepend=0.0) / cfg.tick_s
    assert step.max() <= 0.06 + 1e-9
    assert step[two < 0.035].max() <= 0.03 + 1e-9
    # Hand-computed: one pace 0.6 + 2.23 + 0.6 s; two 0.6 s up to 3 cm/s, 0.87 s at it,
    # 0.15 s up to 6 cm/s, 0.57 s at it and 0.3 s braking (2.49 s; the ticks run ahead of
    # the integral by half a tick's speed step).
    assert one.size * cfg.tick_s == pytest.approx(3.43, abs=0.02)
    assert two.size * cfg.tick_s == pytest.approx(2.47, abs=0.03)


def test_the_arm_and_the_world_are_clean_after_a_skill(loose_side):
    robot, _ = loose_side
    assert not robot.busy
    assert robot.held is None
    assert robot._clear(robot.tcp(), robot._reach_m(None))


def test_a_free_move_from_the_parking_pose_reaches_the_far_side_of_the_tower():
    # The perception's parking pose (left of the tower, 15 cm before the base): the leg to
    # the corner at the target's x passes 0.17-0.22 m from the base, where the arm folds past
    # its elbow limit ("needs elbow = -149.0 deg"); the move goes by the home point instead.
    robot = Robot.build(TowerSpec(levels=9), seed=0, settle_s=0.2)
    try:
        bx, by = robot.arm.config.base_xy_m
        dx, dy, z = PerceptionConfig().aside_offset_m
        robot.move_clear(np.array([bx + dx, by + dy, z]))
        before = robot.tower_positions()
        touched: list[dict] = []
        robot.observers.append(lambda r: touched.append(r.arm.contacts_with_blocks()))
        for target in ([0.12, -0.05, 0.03], [0.08, -0.07, 0.03]):
            robot.move_clear(np.array(target))
            assert np.linalg.norm(robot.arm.tcp_pose()[0] - target) < 0.001
            robot.move_clear(np.array([bx + dx, by + dy, z]))
        assert not any(touched)
        after = robot.tower_positions()
        assert max(np.linalg.norm(after[n] - p) for n, p in before.items()) < 0.0005
    finally:
        robot.close()


def test_a_pulled_side_block_is_held_on_its_line_clear_of_its_level_mate():
    # Seed 139's L13S0 lies 30 um from L13S1. pybullet's two friction directions push a
    # sliding block sideways with up to mu N; the servos alone left the hand 30-60 um off the
    # line and the block pressed on L13S1 for 12 mm: 0.03-0.05 N, and the pull read 0.056 N
    # against mu N = 0.032 N (+75 %; measured with the 17 ms sensor window and a 0.1 m/s^2
    # start). With warm starting 0.5 and the 50 ms sensor window, without the loop the block
    # still presses on L13S1 with up to 0.12 N for 250 ticks (+23 %). Held on its line:
    # 0.026 N for 58 ticks, as the start's acceleration ends (+12 %).
    robot = Robot.build(TowerSpec(), seed=139)
    try:
        w = robot.world
        a, b = w.block_ids["L13S0"], w.block_ids["L13S1"]
        touch: list[float] = []
        robot.observers.append(
            lambda r: touch.append(
                sum(cp[9] for cp in w.client.getContactPoints(bodyA=a, bodyB=b))
                if "L13S0" in w.present
                else 0.0
            )
        )
        r = extract_side(robot, "L13S0")
        assert r.outcome == "extracted", r.reason
        assert max(touch) < 0.06
        assert sum(t > 0.005 for t in touch) < 125
        assert r.peak_force_N == pytest.approx(r.peak_model_force_N, rel=0.3)
    finally:
        robot.close()


@pytest.mark.parametrize("end", [1, -1])
def test_a_side_block_of_a_nominal_tower_comes_out_as_cleanly_as_the_worlds_own_pull(end):
    """Without dispersion every block is clamped, and a pull that rocks or shifts the block by
    micrometres drags the blocks above: the stalled finger motors' unequal squeeze slid L6S0
    0.2 mm into its level-mate, and the flat jaws' four-corner contacts rocked it; both
    pulls failed with L8S0 dragged 5 mm. JengaWorld.pull_block moves the others 0.02 and
    0.23 mm; the arm now 0.06 (end -1) and 0.30 mm (end 1)."""
    robot = Robot.build(TowerSpec(levels=9), seed=0, dispersion=None, settle_s=0.5)
    try:
        r = extract_side(robot, "L6S0", end=end)
        assert r.outcome == "extracted", r.reason
        assert r.others_max_displacement_m < 0.0005
        # The pull force is still the wrist's reading, and mu times the load while sliding.
        starts = {p: t for t, p in r.phases}
        sliding = (r.times_s > starts["pull"] + 0.5) & (r.times_s < starts["lift"] - 0.3)
        sliding &= r.model_force_N > 0  # out past its level's blocks it has no contact left
        assert sliding.sum() > 100
        assert np.median(r.force_N[sliding] / r.model_force_N[sliding]) == pytest.approx(
            1.0, abs=0.1
        )
    finally:
        robot.close()


def test_a_tight_block_pulls_harder_and_the_force_threshold_aborts_it():
    robot = Robot.build(TowerSpec(levels=8), seed=1)
    try:
        assert robot.world.block_loads_N()["L2S0"] > 0.5  # 0.93 N from above
        model = _model(robot.world)["L2S0"]
        r = extract_side(robot, "L2S0", max_force_N=0.1)
        assert r.outcome == "aborted"
        assert "above 0.100 N" in r.reason
        # Clearly above what a loose block takes (0.03 N) and near the model's f_pull.
        assert max(r.force_N) > 0.1
        assert model.pull_force_N > 0.3
        assert "L2S0" in robot.world.present  # left in the tower, the jaws opened
        assert robot.arm.opening_m() > robot.world.placements["L2S0"].dims.width_m
        assert r.others_max_displacement_m < 0.002
    finally:
        robot.close()


def test_a_stop_on_command_backs_off_without_knocking_the_tower():
    robot = Robot.build(TowerSpec(levels=6), seed=3)
    try:
        pulled = []

        def stop_soon(t_s, force_N, rob):
            pulled.append(t_s)
            return len(pulled) > 60  # a quarter of a second into the pull

        # A loose block by the model, so the pull itself is harmless.
        name = next(
            b.name
            for b in _model(robot.world).blocks
            if b.slot != 1 and 1 <= b.level <= 3 and b.pull_force_N < 0.05
        )
        r = extract_side(robot, name, should_abort=stop_soon)
        assert r.outcome == "aborted"
        assert r.reason == "stopped by the abort check"
        assert name in robot.world.present
        assert robot.arm.opening_m() > robot.world.placements[name].dims.width_m
        assert robot._clear(robot.tcp(), robot._reach_m(None))
        assert r.others_max_displacement_m < 0.002
        # The same through request_stop (the server's stop command), during the approach.
        calls = []

        def stopper(rob):
            calls.append(1)
            if len(calls) == 100:
                rob.request_stop()

        robot.observers.append(stopper)
        r2 = extract_side(robot, name)
        robot.observers.remove(stopper)
        assert r2.outcome == "aborted" and r2.reason == "stopped on command"
        assert not robot.stop_requested
    finally:
        robot.close()


def test_skills_refuse_what_they_cannot_do():
    robot = Robot.build(TowerSpec(levels=5), seed=0, settle_s=0.1, parked=["L4S1"])
    try:
        with pytest.raises(SkillError, match="centre block"):
            skills.extract_side(robot, "L2S1")
        with pytest.raises(SkillError, match="side block"):
            skills.extract_centre(robot, "L2S0")
        with pytest.raises(SkillError, match="already removed"):
            skills.extract_centre(robot, "L4S1")
        with pytest.raises(SkillError, match="not in this tower"):
            extract(robot, "L9S0")
        with pytest.raises(SkillError, match="in the tower"):
            place_on_top(robot, "L2S0")
        with pytest.raises(SkillError, match="end must be"):
            extract_side(robot, "L2S0", end=2)
        robot.busy = True
        with pytest.raises(SkillError, match="another skill"):
            extract(robot, "L2S0")
        robot.busy = False
    finally:
        robot.close()


def test_next_place_slot_follows_kimuras_protocol():
    robot = Robot.build(TowerSpec(levels=5), seed=0, settle_s=0.1, parked=["L4S0", "L4S1", "L4S2"])
    try:
        w = robot.world
        assert skills.next_place_slot(w) == (4, 1)  # a new level: the centre first
        w.restore_block("L4S1")
        assert skills.next_place_slot(w) == (4, 0)
        w.restore_block("L4S0")
        assert skills.next_place_slot(w) == (4, 2)
        w.restore_block("L4S2")
        assert skills.next_place_slot(w) == (5, 1)
    finally:
        robot.close()


def test_placing_a_level_on_top_aligns_each_block_within_a_millimetre_and_a_degree():
    spares = ["L4S1", "L4S0", "L4S2"]
    robot = Robot.build(TowerSpec(levels=5), seed=2, parked=spares)
    try:
        for name in spares:
            r = place_on_top(robot, name)
            assert r.outcome == "placed", r.reason
            assert r.alignment["error_mm"] < 1.0  # measured 0.06-0.39 mm
            assert r.alignment["yaw_deg"] < 1.0  # measured 0.08-0.14 deg
            assert r.others_max_displacement_m < 0.001
            # A side block is carried over its level's centre, 21 mm above its slot, and
            # comes down fast to 4 mm over it: 1.20 s of lowering (at the touch-down speed
            # all the way, 2.27 s).
            phases = {p: t for t, p in r.phases}
            assert phases["release"] - phases["lower"] < 1.5
        assert skills.next_place_slot(robot.world) == (5, 1)
        verdict = robot.world.watch(0.5)
        assert not verdict.collapsed
    finally:
        robot.close()


def test_a_block_sitting_off_in_the_jaws_is_still_placed_on_its_slot(monkeypatch):
    """The handed-over block is placed where it really is in the jaws, not where it should be
    (here 1.5 mm further out along the approach and 3 mm low, as a block that slipped)."""
    robot = Robot.build(TowerSpec(levels=5), seed=2, parked=["L4S1"])
    handed = robot.hand_over

    def slipped(name):
        handed(name)
        w = robot.world
        pos, orn = w.block_pose(name)
        approach = robot.arm.tcp_pose()[1][:, 0]
        moved = pos + 0.0015 * approach - np.array([0.0, 0.0, 0.003])
        w.client.resetBasePositionAndOrientation(w.block_ids[name], moved.tolist(), orn)
        robot.hold_still(0.05)

    monkeypatch.setattr(robot, "hand_over", slipped)
    try:
        r = place_on_top(robot, "L4S1")
        assert r.outcome == "placed", r.reason
        assert r.alignment["error_mm"] < 0.5  # measured 0.04 mm (1.5 mm off without the fix)
        assert r.others_max_displacement_m < 0.001
    finally:
        robot.close()


@pytest.mark.parametrize("guarded", [True, False])
def test_a_block_that_slips_on_in_the_jaws_while_carried_is_lifted_clear_of_the_top(
    monkeypatch, guarded
):
    """The block sinks 7 mm in the jaws just as the hand starts across a full top (seed 11's
    53rd attempt: it slipped 6.3 mm after the climbs and swept a 26-level top's centre 6 mm
    off, a fall). The hand stops, climbs back to the clearance and places it; without the
    guard the block goes across under the top and knocks the top level (measured: L4S0 moved
    6 mm, a failed placement)."""
    if not guarded:
        monkeypatch.setattr(skills, "_CARRY_GUARD_M", -1.0)
    robot = Robot.build(TowerSpec(levels=5), seed=2)
    robot.world.remove_block("L2S1")
    # Home beside a tall tower is below its top: the hand climbs to 6 mm over it to carry.
    home = skills.home_position
    monkeypatch.setattr(
        skills, "home_position", lambda cfg, spec: home(cfg, spec) - np.array([0.0, 0.0, 0.05])
    )
    moves = robot.move_line
    under = []

    def move_line(target, speed, **kw):
        w = robot.world
        body = w.block_ids["L2S1"]
        if speed == robot.config.carry_speed_mps and not under:
            pos, orn = w.block_pose("L2S1")
            low = (pos - np.array([0.0, 0.0, 0.007])).tolist()
            w.client.resetBasePositionAndOrientation(body, low, orn)
            under.append(robot.tower_top_z() - skills._underside_z(w, body))
        return moves(target, speed, **kw)

    monkeypatch.setattr(robot, "move_line", move_line)
    try:
        r = place_on_top(robot, "L2S1")
        assert 0 < under[0] < 0.002, under  # the block hung just under the top going across
        if guarded:
            assert r.outcome == "placed", r.reason  # measured: 0.01 mm from the slot
            assert r.alignment["error_mm"] < 0.5
            assert r.others_max_displacement_m < 0.0005  # measured: 0.04 mm
        else:
            assert r.outcome == "failed" or r.others_max_displacement_m > 0.002, r.reason
    finally:
        robot.close()


def test_a_block_goes_down_onto_the_top_with_the_levels_far_below_pinned():
    """While a block is lowered and let go, levels 1 to (new level - 3) are static
    (``SkillConfig.place_live_levels``); the block lands as it does on a tower all live."""
    placed = {}
    for live in (2, None):
        config = skills.SkillConfig(place_live_levels=live)
        robot = Robot.build(TowerSpec(levels=7), seed=3, parked=["L6S1"], config=config)
        pins = {}
        robot.observers.append(
            lambda r, pins=pins: pins.setdefault(r.arm.log.events[-1][1], set()).update(
                r.world.pinned_names
            )
        )
        try:
            r = place_on_top(robot, "L6S1")
            assert r.outcome == "placed", r.reason
            assert robot.world.pinned_names == frozenset()
            placed[live] = (r.alignment, robot.block_pose_tower("L6S1")[0])
        finally:
            robot.close()
        if live is None:
            assert not any(pins.values())
        else:
            low = {f"L{lv}S{s}" for lv in (1, 2, 3) for s in range(3)}
            assert pins["lower"] == pins["release"] == low
            assert not pins["carry"] and not pins["hand over"]
    for live in (2, None):
        assert placed[live][0]["error_mm"] < 0.5, placed
    assert np.linalg.norm(placed[2][1] - placed[None][1]) < 1e-4, placed


def test_a_misplaced_block_takes_the_name_of_the_slot_it_lies_in():
    """A placement judged misplaced (here: any error counts) leaves the block on the top
    level; it is known by that slot, not by the level it came from."""
    robot = Robot.build(TowerSpec(levels=5), seed=2, config=skills.SkillConfig(place_fail_mm=1e-6))
    try:
        robot.world.remove_block("L2S1")
        r = place_on_top(robot, "L2S1")
        assert r.outcome == "failed" and r.reason.startswith("misplaced"), r.reason
        assert "L5S1" in robot.world.present and "L2S1" not in robot.world.present
    finally:
        robot.close()


def test_a_side_block_goes_on_beside_the_centre_above_the_home_height():
    """A tower grown to 20 levels stands above the arm's (capped) home: the block is lifted
    over the top before it is carried in (carried at home height, it knocked L19S1 off)."""
    robot = Robot.build(TowerSpec(), seed=0, dispersion=DispersionConfig(), settle_s=0.5)
    try:
        for name in ("L1S1", "L2S1", "L3S1", "L4S1"):
            robot.world.remove_block(name)
            place_exactly(robot, name)
        assert robot.world.levels == 20
        # A block held at home hangs half its height below the TCP: below the tower's top.
        home_z = skills.home_position(robot.arm.config, robot.world.spec)[2]
        assert home_z - robot.world.spec.block_height_m / 2 < robot.tower_top_z()
        robot.world.remove_block("L5S1")
        r = place_on_top(robot, "L5S1")
        assert r.outcome == "placed", r.reason
        assert "L19S0" in robot.world.present
        assert r.alignment["error_mm"] < 1.0  # measured 0.39 mm
        assert r.others_max_displacement_m < 0.001  # measured 0.53 mm
    finally:
        robot.close()


def test_the_arm_places_on_the_highest_level_its_reach_check_allows_and_no_higher():
    """The reach check and the arm agree: on a 31-level tower (0.465 m) the block goes on
    L31, the last level the check allows; L32 it refuses, naming the slot and the reach.
    (The arm's old 0.15 m shoulder ended every game near 27 levels: "puts the wrist 340.2 mm
    from the shoulder; the arm reaches 20-340 mm".)"""
    occupancy = [[1, 1, 1]] * 31 + [[1, 0, 0]]
    robot = Robot.build(
        TowerSpec(levels=32),
        seed=0,
        dispersion=None,
        occupancy=occupancy,
        parked=["L31S0"],
        settle_s=0.3,
    )
    try:
        skills.check_place_reach(robot, 31, 1)
        with pytest.raises(UnreachableError, match=r"over L32S1 \(\d+ mm up\).*the arm reaches"):
            skills.check_place_reach(robot, 32, 1)
        r = place_on_top(robot, "L31S0", level=31, slot=1)
        assert r.outcome == "placed", r.reason
        assert r.alignment["error_mm"] < 1.0  # measured 0.03 mm
    finally:
        robot.close()


def test_a_block_that_slips_in_the_jaws_while_the_hand_climbs_is_still_carried_over_the_top():
    """In a kimura2010 game the block slipped 6.6 mm down in the jaws while the hand climbed
    over a 22-level top, and was carried into the top level (5-7 mm: a fall). Here it is made
    to slip 7 mm once the climb has begun: the hand climbs again from where it really hangs."""
    robot = Robot.build(TowerSpec(levels=22), seed=0, dispersion=None, parked=["L19S1"])
    w = robot.world
    slipped = []

    def slip() -> None:
        if robot.held is None or slipped:
            return
        z = robot.arm.tcp_pose()[0][2]
        if not hasattr(slip, "z0"):
            slip.z0 = z
        elif z > slip.z0 + 0.01:
            body = w.block_ids["L19S1"]
            pos, orn = w.client.getBasePositionAndOrientation(body)
            w.client.resetBasePositionAndOrientation(body, [pos[0], pos[1], pos[2] - 0.007], orn)
            slipped.append(z)

    w.step_hooks.append(slip)
    try:
        w.set_reference()
        r = place_on_top(robot, "L19S1", level=22, slot=1)
        assert slipped
        assert r.outcome == "placed", r.reason
        moved = max(
            np.linalg.norm(w.block_pose(n)[0] - w.reference[n][0])
            for n in w.present
            if parse_block_name(n)[0] == 21
        )
        assert moved < 0.001  # measured 0.43 mm (7 mm, knocked, before the second climb)
    finally:
        robot.close()


def test_a_block_left_sticking_out_turns_its_neighbours_grip_to_their_other_end():
    """L2S1 left 20 mm out (an aborted centre pull) is in the jaws' way at L2S0's end there."""
    robot = Robot.build(TowerSpec(levels=5), seed=0)
    try:
        w = robot.world
        pos, orn = w.block_pose("L2S1")
        axis = skills._block_axis(orn)
        w.remove_block("L2S1")
        w.restore_block("L2S1", (pos + 0.02 * axis, orn))
        assert skills._neighbour_protrusion_m(robot, "L2S0", 1) == pytest.approx(0.02, abs=1e-3)
        assert abs(skills._neighbour_protrusion_m(robot, "L2S0", -1)) < 0.001  # L2S2, flush
        # The jaws go to the end opposite the one the block leaves by (end -1 grips at +1).
        assert skills._clear_end(robot, "L2S0", None, -1) == 1
        assert skills._clear_end(robot, "L2S0", None, 1) == 1
        with pytest.raises(SkillError, match="sticks out"):
            skills._clear_end(robot, "L2S0", -1, -1)
        # A centre is gripped at its far end after the push: the same test, for L3's blocks.
        assert skills._clear_end(robot, "L3S1", None, -1) == -1
    finally:
        robot.close()


def test_a_centre_block_is_pushed_through_turned_and_pulled_out():
    robot = Robot.build(TowerSpec(levels=5), seed=4)
    try:
        name = "L2S1"
        r = extract(robot, name)
        assert r.skill == "extract_centre"
        assert r.outcome == "extracted", r.reason
        phases = [p for _, p in r.phases]
        assert phases[:3] == ["turn", "approach", "push"]
        assert phases.count("turn") == 2 and "grip" in phases and "pull" in phases
        assert r.others_max_displacement_m < 0.002
        # The table turned the tower half a turn (and the alignment before it).
        assert abs(abs(robot.turntable.angle_rad()) - np.pi) < 0.2
    finally:
        robot.close()


# ----------------------------------------------------------------------------- slow bars
@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    """Every side block of levels 2-15, one attempt per fresh 18-level tower (seeded).

    A block is *loose* when the static model (:mod:`jenga_play.statics`) gives it no load
    from above. Takes about 5 minutes (28 towers at ~11 s each). The records are written to
    ``survey.json`` in a pytest temporary folder.
    """
    records = []
    for level in range(2, 16):
        for slot in (0, 2):
            name = f"L{level}S{slot}"
            robot = Robot.build(TowerSpec(), seed=100 + 3 * level + slot)
            try:
                m = _model(robot.world)
                load = float(m.forces.load_above_N[level, slot])
                world_load = robot.world.block_loads_N()[name]
                r = extract_side(robot, name)
                records.append(
                    {
                        "name": name,
                        "loose": load < 0.05,
                        "model_load_above_N": load,
                        "world_load_above_N": world_load,
                        "outcome": r.outcome,
                        "reason": r.reason,
                        "others_mm": r.others_max_displacement_m * 1000,
                        "peak_N": r.peak_force_N,
                        "model_N": r.peak_model_force_N,
                        "f_pull_N": m[name].pull_force_N,
                    }
                )
            finally:
                robot.close()
    out = tmp_path_factory.mktemp("survey") / "survey.json"
    out.write_text(json.dumps(records, indent=1))
    return records


def _clean(records):
    loose = [r for r in records if r["loose"]]
    good = [r for r in loose if r["outcome"] == "extracted" and r["others_mm"] < 2.0]
    return loose, good


@pytest.mark.long
@pytest.mark.timeout(3600)
def test_full_tower_loose_side_blocks_come_out_without_moving_the_others(survey):
    """Measured: all 15 loose blocks out with the others within 2 mm (max 0.91 mm).

    Sessions before the line-held pull measured 13 of 15: two dragged a loose block of the
    level above 5 mm along (Kimura et al. Fig. 7). The issue's 95 % bar is the test below."""
    loose, good = _clean(survey)
    assert len(loose) >= 12
    assert len(good) >= 0.8 * len(loose), survey
    assert max(r["others_mm"] for r in good) < 2.0


@pytest.mark.long
@pytest.mark.bar  # the bar: 15 of 15 measured
def test_full_tower_loose_side_blocks_come_out_in_95_percent_of_attempts(survey):
    loose, good = _clean(survey)
    assert len(good) >= 0.95 * len(loose)


@pytest.mark.long
def test_full_tower_peak_pull_force_is_mu_times_the_normal_load(survey):
    """The peak against mu (N_above + N_below) averaged over the sensor's window.

    Measured: all 28 within 30 %, median |error| 9 %, the largest +25 % (L14S2, 0.041 N
    against 0.033 N, its breakaway: the sensor's 50 ms window reads part of it; with warm
    starting 0.6-0.7 and a 33 ms window, +37-39 %); every block loaded above 0.15 N within
    18 %. The loosest blocks read
    high while the hand accelerates: the reading exceeds the tower's friction on the block by
    the block's own inertia and what the hand's inertia compensation leaves (0.004 N at
    0.1 m/s^2, where L12S2 read +32 %; the pull now starts at 0.05 m/s^2). Before the pull
    held its line (Robot.move_line's hold_line) and the sensor averaged over 33 ms (was
    17 ms): 21 of 28, median 13 %; the block pressed on its centre neighbour and the
    breakaway's transient added 0.01-0.02 N.
    """
    errors = np.array([r["peak_N"] / r["model_N"] - 1 for r in survey if r["model_N"] > 0])
    assert np.median(np.abs(errors)) < 0.15
    assert np.all(np.abs(errors) < 0.3)
    loaded = [r for r in survey if r["model_N"] > 0.15]
    assert all(abs(r["peak_N"] / r["model_N"] - 1) < 0.3 for r in loaded)


@pytest.mark.long
def test_full_tower_tight_side_blocks_pull_with_the_models_force(survey):
    """Tight blocks pull with about the model's f_pull, far above any loose block's, and drag
    the blocks above along: the model's upper margin for them is zero (Kimura et al. eq. 5).

    Measured: median 13 % off f_pull, 13 of 13 within 30 % (before warm starting 0.5 and
    the 50 ms sensor window, 12 of 13: L14S0 pulled 0.18 N against 0.26 N, -33 %). The
    world splits a level's load between two supports its own way, not
    the model's equal stresses (indeterminate, up to 38 % off: issue 5's notes); against the
    world's own mu N every tight block is within 12 %. The lightest tight block (L15S2)
    pulls 4.9 times the largest loose block's f_pull. A tight pull stops
    when the tower moves 5 mm, before it slides, so its peak varies between sessions with the
    arm's control (median 7 % before the line-held pull).
    """
    loose, _ = _clean(survey)
    tight = [r for r in survey if not r["loose"]]
    assert len(tight) >= 8
    errors = []
    for r in tight:
        assert r["peak_N"] > 4 * max(x["f_pull_N"] for x in loose)
        errors.append(abs(r["peak_N"] / r["f_pull_N"] - 1))
    assert np.median(errors) < 0.15
    assert np.mean(np.array(errors) < 0.3) >= 0.8
    assert max(errors) < 0.45


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_nine_blocks_placed_on_top_build_three_aligned_levels_that_stand():
    spares = [f"L{lv}S{s}" for lv in (6, 7, 8) for s in (1, 0, 2)]
    robot = Robot.build(TowerSpec(levels=9), seed=5, parked=spares)
    try:
        for name in spares:
            level, slot = skills.next_place_slot(robot.world)
            assert name == f"L{level}S{slot}"
            r = place_on_top(robot, name)
            assert r.outcome == "placed", r.reason
            assert r.alignment["error_mm"] < 1.0
            assert r.alignment["yaw_deg"] < 1.0
        verdict = robot.world.watch(2.0, stop_at_rest=False)
        assert not verdict.collapsed
        for name in spares:
            pos_t, _ = robot.block_pose_tower(name)
            level, slot = parse_block_name(name)
            nx, ny = robot.world.spec.slot_center_xy_m(level, slot)
            assert np.hypot(pos_t[0] - nx, pos_t[1] - ny) < 1e-3
    finally:
        robot.close()


# ----------------------------------------------------------------------------- the command
def _extract_command(argv):
    import argparse

    from jenga_play import cli_extract

    parser = argparse.ArgumentParser(prog="jenga-play")
    sub = parser.add_subparsers(dest="command")
    cli_extract.register(sub)
    args = parser.parse_args(["extract", *argv])
    return args.func(args)


def test_the_extract_command_prints_the_contract(capsys, tmp_path):
    rrd = tmp_path / "run.rrd"
    status = _extract_command(
        ["L2S0", "--levels", "5", "--seed", "4", "--json", "--quiet", "--rrd", str(rrd)]
    )
    assert status == 0
    out = json.loads(capsys.readouterr().out)
    assert out["outcome"] in ("extracted", "aborted", "failed")
    for key in ("reason", "peak_force_N", "others_max_displacement_mm"):
        assert key in out
    assert rrd.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["L9S0", "--levels", "5"], "not in a tower of 5"),
        (["L2S0", "--levels", "2"], "between 3 and 18"),
        (["nope"], "not a block name"),
        (["L2S0", "--max-force", "-1"], "--max-force"),
        (["L2S0", "--rrd", "/no/such/dir/x.rrd"], "cannot write"),
    ],
)
def test_the_extract_command_refuses_bad_input(argv, message):
    from jenga_vision.errors import JengaError

    with pytest.raises(JengaError, match=message):
        _extract_command(argv)


def test_a_loose_centre_block_is_pushed_and_pulled_at_about_its_own_friction():
    # Seed 0's L2S1 carries nothing (thinner than its sides). Before the pushed block's
    # orientation was held, the flat nail turned it as it slid and the pull read 0.98 N.
    robot = Robot.build(TowerSpec(levels=18), seed=0, settle_s=0.5)
    try:
        assert robot.world.block_loads_N()["L2S1"] < 0.05
        r = extract(robot, "L2S1")
        assert r.outcome == "extracted", r.reason
        assert r.peak_force_N < 0.1  # measured 0.045 N (mu m g = 0.027 N)
        assert r.others_max_displacement_m < 0.001  # measured 0.25 mm
    finally:
        robot.close()


def test_a_loaded_centre_push_stops_at_the_force_threshold_without_moving_the_tower():
    # Seed 0's L3S1 carries 3.8 N. The nail used to push its side mates' ends too: L3S2
    # slid 4.3 mm out below the threshold and the tower fell.
    robot = Robot.build(TowerSpec(levels=18), seed=0, settle_s=0.5)
    try:
        r = extract(robot, "L3S1", max_force_N=0.41)
        assert r.outcome == "aborted", r.reason
        assert "push force" in r.reason
        # The push's peak is the result's (it read 0 N: only a pull's window was looked at).
        assert 0.41 < r.peak_force_N < 0.5, r.peak_force_N
        assert f"{r.peak_force_N:.3f} N above" in r.reason
        assert r.others_max_displacement_m < 0.001  # measured 0.42 mm
        assert not r.collapsed
    finally:
        robot.close()
