"""The game loop, the feasibility planner, opponents and the trial runner, in the real world.

Fast ones use small towers and the simulator's truth for the robot's eyes (the vision loop is
in ``test_game_vision.py``); each builds real pybullet worlds and runs the real arm.
"""

import dataclasses
import json
import types

import numpy as np
import pytest

from jenga_play.feasibility import FeasibilityConfig, FeasibilityPlanner
from jenga_play.game import (
    GAME_PHYSICS,
    Game,
    GameConfig,
    _holes_stay,
    _left_out_stay,
    _standing,
    build_robot,
    fallen_blocks,
    play,
)
from jenga_play.opponents import make_opponent, place_exactly
from jenga_play.rules import legal_moves
from jenga_play.skills import Robot
from jenga_play.strategies import Choice, Strategy, View
from jenga_play.trials import protocol_config, run_trials
from jenga_vision.errors import JengaError
from jenga_vision.tower import TowerSpec, full_occupancy, parse_block_name
from render.frames import occupancy_of


def test_feasibility_planner_rejects_removals_that_fell_the_copy():
    occ = full_occupancy(8)
    occ[3] = [1, 1, 0]  # one side gone: the centre must stay
    with FeasibilityPlanner(TowerSpec()) as planner:
        ok = planner.check(occ, "L3S0")
        assert ok.feasible, ok.reason  # the centre still carries the tower
        bad = planner.check(occ, "L3S1")
        assert not bad.feasible, bad.reason  # centre and side gone: the tower falls
        assert planner.checks == 2
        assert planner.check(occ, "L3S1") is bad  # cached
        missing = planner.check(occ, "L3S2")
        assert not missing.feasible and "not in the perceived tower" in missing.reason
        impossible = [[1, 1, 1], [0, 0, 0], [1, 1, 1]]
        assert "cannot stand" in planner.check(impossible, "L2S0").reason


def test_feasibility_planner_rejects_a_removal_whose_copy_stands_but_moves_too_much():
    # Copies that stood but drifted 2-5 mm foretold falls and motion aborts in games; the
    # limit is a setting: a removal that moves the copy 0.07 mm passes the default 2 mm and
    # fails a 0.02 mm limit.
    occ = full_occupancy(12)
    occ[3] = [1, 0, 1]
    with FeasibilityPlanner(TowerSpec()) as planner:
        ok = planner.check(occ, "L5S0")
        assert ok.feasible, ok.reason
    drift_mm = float(ok.reason.split("drift ")[1].split(" mm")[0])
    assert 0.02 < drift_mm < 2.0
    with FeasibilityPlanner(TowerSpec(), FeasibilityConfig(max_drift_m=2e-5)) as strict:
        bad = strict.check(occ, "L5S0")
    assert not bad.feasible and "too much" in bad.reason, bad.reason
    with pytest.raises(JengaError, match="max_drift_m"):
        FeasibilityConfig(max_drift_m=0.0)


def test_feasibility_planner_copies_the_tower_with_the_games_solver_settings():
    # A tall perceived tower (20 levels, one side gone from levels 1-13) at the world's 50
    # iterations creeps 2.0 mm in the watch with nothing removed, and a harmless side removal
    # is rejected (2.41 mm); at a game's 100 iterations the copy stands still (0.41 mm).
    rng = np.random.default_rng(1)
    occ = full_occupancy(20)
    for level in range(1, 14):
        occ[level][rng.choice([0, 2])] = 0
    occ[19] = [0, 1, 0]
    with FeasibilityPlanner(TowerSpec()) as planner:
        at_50 = planner.check(occ, "L16S0")
    with FeasibilityPlanner(TowerSpec(), physics=GAME_PHYSICS) as planner:
        at_100 = planner.check(occ, "L16S0")
        fell = planner.check(occ, "L5S1")  # a side and the centre gone: it still falls
    assert not at_50.feasible and "too much" in at_50.reason, at_50.reason
    assert at_100.feasible, at_100.reason
    assert not fell.feasible and "falls" in fell.reason, fell.reason


class _Scripted(Strategy):
    """Tries the given blocks in order with the given limits, once each."""

    name = "scripted"

    def __init__(self, choices):
        self._choices = list(choices)
        self.seen = []

    def choices(self, view, rng):
        return [c for c in self._choices if c.name in view.legal]

    def record(self, choice, outcome, *, movement_mm, peak_force_N):
        self.seen.append((choice.name, outcome))
        self._choices = [c for c in self._choices if c.name != choice.name]


def test_a_short_game_extracts_places_aborts_and_logs_every_attempt():
    # A 6-level tower: a tight side block with a tiny force limit is aborted; a loose centre
    # block (seed 1's L2S1 is thinner than its sides) comes out and goes on top.
    records = []
    strategy = _Scripted([Choice("L2S0", max_force_N=0.02), Choice("L2S1", max_force_N=0.5)])
    config = GameConfig(levels=6, perception="truth", max_turns=1)
    result = play(strategy, config, seed=1, on_attempt=records.append)
    assert [r["outcome"] for r in records] == ["aborted_force", "extracted"], records
    assert strategy.seen == [("L2S0", "aborted_force"), ("L2S1", "extracted")]
    assert result.attempts == 2 and result.extracted == 1 and result.aborts_force == 1
    assert result.placed == 1 and records[1]["placed"]
    assert not result.collapsed and result.final_levels == 7  # a new level on top
    assert result.end_reason.startswith("turn limit")
    for r in records:
        assert r["trial"] == 1 and r["mover"] == "robot"
        assert r["wall_s"] > 0 and r["sim_s"] > 0
        assert len(r["profile"]["t_s"]) == len(r["profile"]["force_N"]) > 10
    assert records[0]["peak_force_N"] <= 0.02 + 0.01
    json.dumps(records)  # every record is JSON


def test_a_game_starts_no_attempt_it_has_not_the_time_left_to_finish(monkeypatch):
    """Checked only between attempts, the wall-time limit let trials end past it (910 s of a
    900 s limit): an attempt starts only while as much time is left as the longest took."""
    from jenga_play import game as game_mod

    now = [0.0]
    monkeypatch.setattr(game_mod, "time", types.SimpleNamespace(perf_counter=lambda: now[0]))
    took = iter([30.0, 40.0, 10.0, 10.0])

    def attempt(self, choice, view):
        self.result.attempts += 1
        now[0] += next(took)
        return "aborted_force", False

    monkeypatch.setattr(Game, "_attempt", attempt)
    config = GameConfig(levels=6, perception="truth", max_wall_s=100.0)
    strategy = _Scripted([Choice(f"L{lv}S0", max_force_N=0.1) for lv in (1, 2, 3, 4)])
    game = Game(build_robot(config, 1), strategy, config, seed=1)
    result = game.play()
    # 30 s, then 40 s (30 s left at 70 s): a third attempt as long as the second would end
    # at 110 s, past the limit, so it is not started.
    assert result.attempts == 2, result.end_reason
    assert result.wall_s == pytest.approx(70.0)
    assert result.end_reason.startswith("wall-time limit (100 s) reached: 30 s left")
    assert not result.collapsed


def test_the_time_an_attempt_needs_follows_the_machines_recent_pace_not_its_slowest_minute(
    monkeypatch,
):
    """A slow spell early in a game (here the first attempt: 40 s for 20 s of simulation)
    does not decide the end: the next attempt is judged at the recent wall time per
    simulated second (stop 29's seed 0 stopped with 39 s left, its extractions taking 17 s)."""
    from jenga_play import game as game_mod

    now = [0.0]
    monkeypatch.setattr(game_mod, "time", types.SimpleNamespace(perf_counter=lambda: now[0]))
    took = iter([40.0] + [10.0] * 9)

    def attempt(self, choice, view):
        self.result.attempts += 1
        now[0] += next(took)
        self.robot.world.time_s += 20.0
        return "aborted_force", False

    monkeypatch.setattr(Game, "_attempt", attempt)
    config = GameConfig(levels=6, perception="truth", max_wall_s=100.0)
    strategy = _Scripted(
        [Choice(f"L{lv}S{sl}", max_force_N=0.1) for lv in (1, 2, 3, 4) for sl in (0, 2)]
    )
    game = Game(build_robot(config, 1), strategy, config, seed=1)
    result = game.play()
    # At 70 s (30 left) the old rule wanted 40 s; the pace of the four is 70/80 s per
    # simulated second: 1.2 x 0.875 x 20 = 21 s. At 80 s (0.8): 19.2 s, 20 left, one more;
    # at 90 s (0.75): 18 s, 10 left, none.
    assert result.attempts == 6, result.end_reason
    assert result.wall_s == pytest.approx(90.0)
    assert result.end_reason.startswith("wall-time limit (100 s) reached: 10 s left")
    assert "18 s the next turn may take" in result.end_reason


@pytest.mark.parametrize("renamed", [False, True], ids=["old-name", "slot-name"])
def test_a_block_that_falls_off_while_being_placed_is_not_the_tower_falling(monkeypatch, renamed):
    """Jenga's rules do not judge the block being moved: the hand lets it drop beside the
    tower (a stand-in for a placement that tipped off), the tower stands, the game goes on.

    A block misplaced within its slot takes the slot's name (skills.place_on_top); judged
    under its old name, one that then slid off ended a kimura2010 game as a collapse.
    """
    from jenga_play import skills

    def drop_it(robot, name, *, level, slot, **_):
        w = robot.world
        if renamed:
            w.rename_block(name, f"L{level}S{slot}")
            name = f"L{level}S{slot}"
        w.restore_block(name, ([0.25, 0.0, 0.0075], [0.0, 0.0, 0.0, 1.0]))
        w.step(0.3)  # it lands on the table
        return types.SimpleNamespace(
            outcome="failed", reason="misplaced: dropped", alignment=None, collapsed=False
        )

    monkeypatch.setattr(skills, "place_on_top", drop_it)
    records = []
    strategy = _Scripted([Choice("L2S1", max_force_N=0.5)])
    config = GameConfig(levels=6, perception="truth", max_turns=1)
    result = play(strategy, config, seed=1, on_attempt=records.append)
    assert [r["outcome"] for r in records] == ["extracted"], records
    assert "fell off the top, which stands" in records[0]["reason"]
    assert not result.collapsed and result.extracted == 1 and result.placed == 0
    assert result.final_levels == 6


def test_a_game_takes_no_block_its_arm_could_not_put_on_top():
    """Kimura et al.'s robot puts every block it takes on top: on a 32-level tower the next
    block would go on L32, beyond the arm's reach, so the game ends before it pulls one (it
    ended in an error with the block in the hand, random seed 7)."""
    robot = Robot.build(TowerSpec(levels=32), seed=0, dispersion=None, settle_s=0.3)
    config = GameConfig(perception="truth")
    strategy = _Scripted([Choice("L10S0", max_force_N=0.5)])
    try:
        result = Game(robot, strategy, config, seed=0).play()
    finally:
        robot.close()
    assert result.attempts == 0 and not result.collapsed
    assert result.end_reason.startswith("the arm cannot reach the top: "), result.end_reason
    assert "L32S1" in result.end_reason


def test_a_game_ends_when_its_arm_cannot_reach_where_the_block_goes(monkeypatch):
    """A tower taller than the turn's check allowed for: the block stays in the hand, the
    attempt says so, and the game ends (not a collapse, not an error)."""
    from jenga_play import skills
    from jenga_play.kinematics import UnreachableError

    def out_of_reach(robot, name, *, level, slot, **_):
        raise UnreachableError(f"target for L{level}S{slot}: the arm reaches 20-340 mm")

    monkeypatch.setattr(skills, "place_on_top", out_of_reach)
    records = []
    strategy = _Scripted([Choice("L2S1", max_force_N=0.5), Choice("L3S1", max_force_N=0.5)])
    config = GameConfig(levels=6, perception="truth", max_turns=3)
    result = play(strategy, config, seed=1, on_attempt=records.append)
    assert [r["outcome"] for r in records] == ["extracted"], records
    assert not records[0]["placed"] and "placing failed: target for L6S1" in records[0]["reason"]
    assert (
        result.end_reason
        == "the arm cannot reach the top: target for L6S1: the arm reaches 20-340 mm"
    )
    assert not result.collapsed and result.extracted == 1 and result.placed == 0


def test_a_block_the_jaws_cannot_reach_is_no_attempt_and_is_not_offered_again():
    """L2S2's level-mates stick out 20 mm beside both its ends: the hand refuses it before it
    moves. That is not an attempt, and the robot does not reach for it again while nothing in
    its level moves (kimura2010 seed 13 counted 41 such failed attempts)."""
    config = GameConfig(levels=6, perception="truth", max_turns=2)
    robot = build_robot(config, 1)
    w = robot.world
    for name, dy in (("L2S1", 0.02), ("L2S0", -0.02)):
        pos, orn = w.block_pose(name)
        w.remove_block(name)
        w.restore_block(name, (np.asarray(pos) + np.array([0.0, dy, 0.0]), orn))
    w.settle(0.3)
    records = []
    strategy = _Scripted([Choice(n, max_force_N=0.5) for n in ("L2S2", "L3S1", "L2S2", "L4S0")])
    try:
        result = Game(robot, strategy, config, seed=1, on_attempt=records.append).play()
    finally:
        robot.close()
    assert [r["block"] for r in records] == ["L3S1", "L4S0"], records
    assert [r["attempt"] for r in records] == [1, 2]
    assert result.attempts == 2 and result.failed == 0 and result.skipped_blocked == 1
    assert ("L2S2", "blocked") not in strategy.seen


def test_holes_the_robot_knows_stay_holes_whatever_a_look_says():
    look = [[1, 1, 1], [1, 1, 1], [1, 0, 1], [1, 1, 0]]
    # Blocks only ever go on the top: a slot the robot emptied stays empty.
    assert _holes_stay(look, {(0, 1), (1, 0), (2, 1)}) == [
        [1, 0, 1],
        [0, 1, 1],
        [1, 0, 1],
        [1, 1, 0],
    ]
    assert _holes_stay(look, set()) == look
    assert _holes_stay(look, {(7, 0)}) == look  # a level the look did not read


def test_a_hole_only_seen_comes_back_when_two_looks_see_the_block_but_a_hole_with_a_cause_stays():
    """Two misreading looks in a row made a block a hole for good (kimura2010 games, where
    only the robot moves, ended with no candidate left over 1-3 such holes): a hole no move
    explains must come back when the eyes see the block again; one the robot made itself, or
    the one an opponent's move explains, must not."""
    robot = build_robot(GameConfig(levels=6, perception="truth"), 1)
    looks = []

    def scripted_look(self):
        self.result.perception_looks += 1
        return types.SimpleNamespace(occupancy=looks.pop(0), cell_errors=0)

    def seen(*gone):
        occ = [[1, 1, 1] for _ in range(6)]
        for lv, sl in gone:
            occ[lv][sl] = 0
        return occ

    try:
        game = Game(robot, _Scripted([]), GameConfig(levels=6, perception="vision"), seed=1)
        game.expected = seen()
        game.__class__ = type("ScriptedEyes", (Game,), {"_look": scripted_look})
        game._own_move("L2S1")  # the robot took L2S1 (placed nowhere: no placement known)
        # Two looks misread L1S0 as gone, and L2S1 as there: L1S0 becomes a hole, L2S1 stays one.
        looks += [seen((1, 0)), seen((1, 0))]
        assert game.perceive() == seen((1, 0), (2, 1))
        assert game.result.perception_second_looks == 1
        # The next looks see L1S0 again: it is a block again; the robot's own hole is not.
        looks += [seen(), seen()]
        assert game.perceive() == seen((2, 1))
        assert game.result.perception_holes_withdrawn == 1
        assert game.result.perception_second_looks == 2
        # An opponent moved: the one new hole both looks see is its move, and stays.
        game._opponent_moved = True
        looks += [seen((3, 0), (2, 1)), seen((3, 0))]
        assert game.perceive() == seen((2, 1), (3, 0))
        looks += [seen()]
        assert game.perceive() == seen((2, 1), (3, 0))
        assert game.result.perception_second_looks == 3 and not looks  # no conflict: no look
        assert game.result.perception_holes_withdrawn == 1
        # The robot put two blocks on a new top level, L6 (S0, S2): its gap, and any level
        # above it, only an opponent could fill. A look that sees a centre there, or a block
        # on L7, misread them (a phantom centre would free L5 for the rules).
        for grid in (game.expected, game.occupancy):
            grid.append([1, 0, 1])
        phantom = [*seen((2, 1), (3, 0)), [1, 1, 1], [0, 1, 0]]
        looks += [phantom]
        belief = [*seen((2, 1), (3, 0)), [1, 0, 1]]
        assert game.perceive() == belief and not looks
        assert game.result.perception_second_looks == 3
        assert "L6S1 0>1>0" in game.result.notes[-1] and "L7S1 0>1>0" in game.result.notes[-1]
        game._opponent_moved = True  # an opponent's block may go there: two looks decide
        looks += [phantom[:7], phantom[:7]]
        assert game.perceive() == [*seen((2, 1), (3, 0)), [1, 1, 1]]
        # A block the robot left 30 mm out reads as a hole: known, it costs no second look.
        game._left_out["L4S0"] = 0.03
        before = game.result.perception_second_looks
        looks += [[*seen((2, 1), (3, 0), (4, 0)), [1, 1, 1]]]
        assert game.perceive() == [*seen((2, 1), (3, 0)), [1, 1, 1]] and not looks
        assert game.result.perception_second_looks == before
    finally:
        robot.close()


def test_a_block_the_robot_placed_stays_a_block_until_an_opponent_may_have_taken_it():
    """Seed 5 of stop 29 ended with no candidate left at 698 s of 900, believing L25S2 gone:
    a block the robot had put there itself, read as a hole by two looks (and back, and gone
    again, in later ones). The robot knows where it put its blocks."""
    robot = build_robot(GameConfig(levels=6, perception="truth"), 1)
    looks = []

    def scripted_look(self):
        self.result.perception_looks += 1
        return types.SimpleNamespace(occupancy=looks.pop(0), cell_errors=0)

    full = [[1, 1, 1] for _ in range(6)]
    try:
        game = Game(robot, _Scripted([]), GameConfig(levels=6, perception="vision"), seed=1)
        game.expected = [list(r) for r in full]
        game.__class__ = type("ScriptedEyes", (Game,), {"_look": scripted_look})
        game._placed_at = (6, 0)
        game._own_move("L2S1")  # out of L2, onto the new top level, L6S0
        belief = [[1, 1, 1], [1, 1, 1], [1, 0, 1], [1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 0, 0]]
        assert game.expected == belief
        # Every look misses it: the robot keeps it, and needs no second look.
        looks += [belief[:6], belief[:6]]
        assert game.perceive() == belief
        assert game.result.perception_second_looks == 0 and len(looks) == 1
        assert "L6S0 1>0>1" in game.result.notes[-1]
        looks.clear()
        # An opponent moved: two looks that see it gone win (it may have taken it) ...
        game._opponent_moved = True
        looks += [belief[:6], belief[:6]]
        assert game.perceive() == belief[:6]
        # ... and the slot is no longer one the robot keeps.
        assert (6, 0) not in game._placed
    finally:
        robot.close()


def test_a_block_the_robot_left_pulled_out_stays_a_block_whatever_a_look_says():
    memory = [[1, 1, 1], [1, 1, 1], [1, 0, 1]]
    look = [[1, 1, 1], [0, 1, 0], [1, 0, 1]]
    # L1S0 was left 27 mm out by an aborted pull; L1S2 the look saw gone (an opponent's move);
    # a hole in memory stays the look's business.
    assert _left_out_stay(look, memory, ["L1S0", "L2S1"]) == [[1, 1, 1], [1, 1, 0], [1, 0, 1]]


def test_an_aborted_pull_that_leaves_its_block_out_is_remembered(monkeypatch):
    """The hand lets a block go 27 mm out of its slot: the robot keeps it as a block, records
    how far out it is, does not pull it or its level-mates again, and forgets it once the
    block is gone."""
    from jenga_play import skills as game_skills

    config = GameConfig(levels=6, perception="truth", max_turns=1)
    robot = build_robot(config, 1)

    def pull_and_stop(robot, name, **kwargs):
        result = real_extract(robot, name, max_force_N=1e-6)
        # ... and the hand had drawn the block 27 mm along its axis before it let go.
        w = robot.world
        pos, orn = w.block_pose(name)
        axis = game_skills.block_axis_3d(orn)
        w.remove_block(name)
        w.restore_block(name, (np.asarray(pos) + 0.027 * axis, orn))
        return result

    real_extract = game_skills.extract
    monkeypatch.setattr(game_skills, "extract", pull_and_stop)
    records = []
    try:
        game = Game(robot, _Scripted([]), config, seed=1, on_attempt=records.append)
        game.perceive()
        view = View(
            tuple(tuple(r) for r in game.occupancy),
            spec=robot.world.spec,
            mu=robot.world.physics.mu,
            lowest_level=config.lowest_level,
        )
        outcome, _ = game._attempt(Choice("L2S0", max_force_N=1e-6), view)
        assert outcome == "aborted_force"
        assert game._left_out["L2S0"] == pytest.approx(0.027, abs=0.002)
        assert records[-1]["left_out_mm"] == pytest.approx(27.0, abs=2.0)
        # It is not pulled again, nor its level-mates (it no longer holds up the level
        # above over its inner end): a turn offered them and the next block goes to L3S0.
        game.strategy = _Scripted(
            [
                Choice("L2S0", max_force_N=1e-6),
                Choice("L2S2", max_force_N=1e-6),
                Choice("L2S1", max_force_N=1e-6),
                Choice("L3S0", max_force_N=1e-6),
            ]
        )
        game.robot_turn()
        assert [r["block"] for r in records] == ["L2S0", "L3S0"]
        # The level above waits only for a block out by half its length or more, and a block
        # out by all of it has left the tower (L3S0 went 27 mm out too: forgotten here).
        game._left_out.pop("L3S0")
        assert game._hanging_beside("L3S1") is None
        for out_m, expected in ((0.02, None), (0.04, "L2S0"), (0.08, None)):
            game._left_out["L2S0"] = out_m
            assert game._hanging_beside("L3S1") == expected
        game._left_out["L2S0"] = 0.02
        assert game._hanging_beside("L2S2") is None
        game._left_out["L2S0"] = 0.027
        game._own_move("L2S0")
        assert "L2S0" not in game._left_out
    finally:
        robot.close()


def test_a_belief_in_which_the_standing_tower_could_not_stand_keeps_the_memorys_level():
    memory = [[1, 1, 1], [0, 1, 1], [1, 1, 1], [0, 1, 0]]
    look = [[1, 1, 1], [0, 0, 1], [1, 0, 1], [0, 1, 0]]
    # Level 1 read with its centre gone too: it could not carry the tower, which stands.
    fixed, restored = _standing(look, memory)
    assert fixed == [[1, 1, 1], [0, 1, 1], [1, 0, 1], [0, 1, 0]] and restored == 1
    top_alone = [[1, 1, 1], [1, 1, 1], [1, 0, 0]]  # a lone side block on top carries nothing
    assert _standing(top_alone, top_alone) == (top_alone, 0)


def test_a_block_the_hand_finds_missing_becomes_a_hole_in_the_robots_belief():
    # The robot believes in a block that is not there (a hole its eyes misread): the skill
    # finds nothing to grip, and the robot must not reach for it again.
    config = GameConfig(levels=6, perception="truth", max_turns=1)
    robot = build_robot(config, 1)
    try:
        game = Game(robot, _Scripted([]), config, seed=1)
        game.perceive()
        robot.world.remove_block("L2S0")
        view = View(
            tuple(tuple(r) for r in game.occupancy),
            spec=robot.world.spec,
            mu=robot.world.physics.mu,
            lowest_level=config.lowest_level,
        )
        outcome, collapsed = game._attempt(Choice("L2S0", max_force_N=0.5), view)
        assert outcome == "failed" and not collapsed
        assert game.occupancy[2][0] == 0 and game.expected[2][0] == 0
    finally:
        robot.close()


def test_fallen_blocks_sees_a_block_that_left_its_level():
    robot = Robot.build(TowerSpec(levels=4), seed=0, settle_s=0.2, dispersion=None)
    try:
        assert fallen_blocks(robot) == []
        w = robot.world
        w.client.resetBasePositionAndOrientation(
            w.block_ids["L3S0"], [0.3, 0.0, 0.0125], w.client.getQuaternionFromEuler([1.57, 0, 0])
        )
        assert fallen_blocks(robot) == ["L3S0"]
    finally:
        robot.close()


def test_an_opponents_block_goes_on_top_exactly_and_takes_its_slot_name():
    robot = Robot.build(TowerSpec(levels=5), seed=0, settle_s=0.2)
    try:
        w = robot.world
        w.remove_block("L1S1")
        name = place_exactly(robot, "L1S1")
        assert name == "L5S1" and "L5S1" in w.present and "L1S1" not in w.present
        assert w.levels == 6
        pos, _ = robot.block_pose_tower("L5S1")
        assert np.hypot(pos[0], pos[1]) < 1e-3
        assert not w.watch(0.5).collapsed
    finally:
        robot.close()


def test_the_greedy_opponent_takes_the_least_loaded_legal_block_and_puts_it_on_top():
    robot = Robot.build(TowerSpec(levels=6), seed=1, settle_s=0.2)
    try:
        w = robot.world
        moves = legal_moves(occupancy_of(w))
        loads = w.block_loads_N()
        loosest = min(moves, key=lambda m: (round(loads[m], 3), parse_block_name(m)))
        # A centre thinner than its sides carries (almost) nothing: that is what a finger finds.
        assert loads[loosest] < 0.2 * max(loads[m] for m in moves)
        move = make_opponent("greedy").move(robot, np.random.default_rng(0))
        assert move is not None and move.block == loosest
        assert move.outcome == "extracted" and move.placed and not move.collapsed
        level, slot = parse_block_name(loosest)
        assert occupancy_of(w)[level][slot] == 0 and w.levels == 7
        assert not w.watch(0.5).collapsed
    finally:
        robot.close()


def test_a_versus_game_alternates_robot_and_opponent_and_says_who_felled_the_tower():
    # Seed 1's 6-level tower: the robot takes the loose centre L2S1; the random opponent's
    # hand then pulls L1S2, with the whole tower on it and no force limit, and fells it.
    records = []
    strategy = _Scripted([Choice("L2S1", max_force_N=0.5)])
    config = GameConfig(levels=6, perception="truth", max_turns=4, opponent="random")
    result = play(strategy, config, seed=1, on_attempt=records.append)
    moves = [(r["mover"], r["block"], r["outcome"], r["collapsed"]) for r in records]
    assert moves == [
        ("robot", "L2S1", "extracted", False),
        ("opponent", "L1S2", "failed", True),
    ], moves
    assert records[1]["strategy"] == "random" and "fell" in records[1]["reason"]
    assert result.extracted == 1 and result.opponent_moves == 1 and result.collapsed
    assert result.loser == "opponent" and result.end_reason == "the tower collapsed"
    json.dumps(records)


def test_protocols_are_the_papers_set_ups():
    wang = protocol_config("wang2009")
    assert (wang.levels, wang.prepull, wang.only_prepulled, wang.place_on_top) == (
        9,
        8,
        True,
        False,
    )
    kimura = protocol_config("kimura2010")
    assert (kimura.levels, kimura.dispersion, kimura.place_on_top) == (18, True, True)
    assert protocol_config("versus", opponent="greedy").opponent == "greedy"
    with pytest.raises(JengaError, match="unknown protocol"):
        protocol_config("hasbro")
    with pytest.raises(JengaError, match="levels"):
        protocol_config("demo", levels=40)
    # Games run the world at 100 solver iterations (50 let a played tower slide and creep),
    # and a protocol's physics can be changed.
    assert kimura.physics.solver_iterations == 100
    physics = dataclasses.replace(kimura.physics, solver_iterations=60)
    robot = build_robot(protocol_config("demo", levels=3, physics=physics), seed=0)
    try:
        assert robot.world.physics.solver_iterations == 60
    finally:
        robot.close()


def test_trials_write_as_they_go_and_resume_without_losing_finished_trials(tmp_path):
    out = tmp_path / "run"
    kw = dict(
        trials=2,
        seed=3,
        out=out,
        overrides={"perception": "truth", "max_attempts": 1, "levels": 5},
    )
    summary = run_trials("demo", "random", **kw)
    assert [t["seed"] for t in summary["trials"]] == [3, 4] and summary["complete"]
    attempts = [json.loads(x) for x in (out / "attempts.jsonl").read_text().splitlines()]
    assert sorted(a["trial"] for a in attempts) == [3, 4]
    assert all(t["attempts"] == 1 for t in summary["trials"])
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["trials"] == summary["trials"]
    # Interrupt: trial 4 never finished (its trial line is gone, its attempt half-written).
    lines = (out / "trials.jsonl").read_text().splitlines()
    keep = [x for x in lines if json.loads(x)["seed"] == 3]
    (out / "trials.jsonl").write_text(keep[0] + "\n")
    with (out / "attempts.jsonl").open("a") as f:
        f.write('{"trial": 4, "attempt": 2, "blo')
    with pytest.raises(JengaError, match="--resume"):
        run_trials("demo", "random", **kw)
    resumed = run_trials("demo", "random", resume=True, **kw)

    def same(trials):
        return [{k: v for k, v in t.items() if k != "wall_s"} for t in trials]

    assert same(resumed["trials"]) == same(summary["trials"])  # a game is its seed's
    attempts = [json.loads(x) for x in (out / "attempts.jsonl").read_text().splitlines()]
    assert sorted(a["trial"] for a in attempts) == [3, 4]
    # A different run into the same folder is refused.
    with pytest.raises(JengaError, match="different run"):
        run_trials("demo", "combined", resume=True, **kw)


def test_trials_command_writes_summary_attempts_figures_and_report(tmp_path, capsys):
    from jenga_play import cli

    out = tmp_path / "wang"
    argv = ["trials", "--protocol", "wang2009", "--strategy", "wang2009", "--trials", "1"]
    argv += ["--out", str(out), "--max-attempts", "1", "--perception", "truth", "--quiet"]
    argv += ["--solver-iterations", "60"]
    assert cli.main(argv) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["physics"]["solver_iterations"] == 60
    assert "wang2009 / wang2009 (truth): 1 trials" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol"] == "wang2009" and summary["config"]["possible_extractions"] == 8
    trial = summary["trials"][0]
    for key in ("seed", "attempts", "extracted", "aborts", "collapsed", "final_levels"):
        assert key in trial
    assert trial["attempts"] == 1
    assert (out / "fig5_trials.png").stat().st_size > 10_000
    assert "Wang" in (out / "report.md").read_text()
    # Running into the same folder again needs --resume (and then has nothing to do).
    assert cli.main(argv) == 2
    assert "--resume" in capsys.readouterr().err
    assert cli.main([*argv, "--resume"]) == 0
