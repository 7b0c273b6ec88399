"""One game of Jenga: perceive, decide, act, judge, until the tower falls or no move is left.

The loop (issue 7):

1. **Perceive** — the robot looks at the tower with its cameras and the localization pipeline
   (:mod:`jenga_play.perception`) and builds the tower's occupancy from what it saw. With
   ``perception="truth"`` the simulator's occupancy is used instead (a labelled comparison,
   never the headline result).
2. **Decide** — the strategy (:mod:`jenga_play.strategies`) ranks blocks on the perceived
   tower and gives each the force and motion limits its pull is aborted at; strategies that
   use it ask the Removal Feasibility Planner (:mod:`jenga_play.feasibility`) first.
3. **Act** — the arm's skill (:mod:`jenga_play.skills`) extracts the block while the wrist's
   force sensor and the overhead camera's motion monitor (:mod:`jenga_play.pull_watch`) watch;
   an abort goes back to the strategy, which tries the next block. An extracted block is put
   on top (or dropped aside, as the protocol says).
4. **Judge** — the world's collapse test after every attempt (a block past the fall limits or
   resting displaced, or a block fallen from its level); the game ends when the tower has
   collapsed, when no candidate is left, or at the protocol's limits.

In ``versus`` games an opponent (:mod:`jenga_play.opponents`) takes every other turn with a
hand: a physics pull and an exact placement on top.

Every attempt is reported to ``on_attempt`` as a JSON-able dict (the ``attempts.jsonl``
record) the moment it ends, so a runner can write it before the next one starts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import numpy as np

from jenga_play import skills
from jenga_play.drag_watch import DragWatch, DragWatchConfig, TruthDragWatch
from jenga_play.feasibility import FeasibilityConfig, FeasibilityPlanner
from jenga_play.kinematics import UnreachableError
from jenga_play.pull_watch import AnyWatch, PullWatch, PullWatchConfig, TruthWatch
from jenga_play.rules import place_slot, top_level
from jenga_play.skills import GripBlockedError, Robot, SkillConfig, SkillError
from jenga_play.strategies import Choice, Strategy, View, make_strategy
from jenga_vision.errors import JengaError
from jenga_vision.tower import (
    DispersionConfig,
    TowerSpec,
    level_pattern_is_stable,
    parse_block_name,
)
from render.frames import occupancy_of
from render.turntable import rotate_z
from render.world import PhysicsConfig

__all__ = ["GAME_PHYSICS", "Game", "GameConfig", "TrialResult", "play"]

#: A game's world: 100 solver iterations between pulls, not the world's 50. A tower that has
#: lost blocks low down slides on its bottom level and creeps at 50 (measured: 1.3 mm after
#: 16 attempts of a combined game, 0.5 mm at 100), and its falls came from that more than from
#: the robot: combined on seeds 0-3 took 21, 15, 10 and 18 (three falls) at 50, and 18, 22, 25
#: and 22 (no fall, every game still going at the 15-minute cap) at 100, about 1.4x the wall
#: time an attempt.
GAME_PHYSICS = PhysicsConfig(solver_iterations=100)

_PROFILE_POINTS = 80
# An aborted pull that moved its block this far has left it out of its slot: the camera may
# read it as a hole from then on (Wang et al.'s blocks pre-pulled 5 mm already read wrong).
_LEFT_OUT_M = 0.003
# Left out this far, a block no longer holds up the level above over its inner end: its
# level-mates are not pulled (see Game._hanging_beside); this far, nor the level above.
_HANGING_LEVEL_M = 0.025
_HANGING_ABOVE_M = 0.0375
# The next attempt's wall time is judged from the pace of this many recent ones, with this
# margin (see Game._need_s).
_PACE_TURNS = 10
_PACE_MARGIN = 1.2


@dataclass(frozen=True)
class GameConfig:
    """One game's tower, rules and limits.

    Parameters
    ----------
    levels : int
        Levels of the tower as built.
    dispersion : bool
        Realistic block dispersion (heights, masses, sizes); False builds nominal blocks.
    prepull : int
        Wang et al.'s protocol: one side block of each of the ``prepull`` lowest levels (their
        levels 1-8 of 9, counted from 1) is pulled out ``prepull_m`` before the game (0:
        none); the side is drawn per level from the seed.
    prepull_m : float
        How far those blocks stick out.
    only_prepulled : bool
        The robot may take only the pre-pulled blocks (Wang et al.'s trials).
    place_on_top : bool
        Put each extracted block on top (Kimura et al.) or drop it aside (Wang et al.).
    perception : {"vision", "truth"}
        Where the robot's view of the tower comes from.
    perceive_every_turn : bool
        Look again at the start of every turn (otherwise after every change the robot did
        not make itself, i.e. after an opponent's move, and at the start).
    max_attempts, max_turns : int
        Limits of one game (a turn is one block out, by either player).
    max_wall_s : float
        Wall-time limit of one game; the game ends (not collapsed) when it is reached. An
        attempt, or a look and an attempt, is started only while as much time is left as
        the longest of its kind has taken in this game, so that a game ends within the limit
        rather than past it.
    judge_s : float
        How long the tower is watched after each attempt before it is judged.
    max_rounds : int
        At most this many relaxations of a strategy's limits in one turn.
    belief : {"vote", "memory"}
        How the robot's memory (the set-up it is told, and its own moves) and its looks make
        the state it plans on (see :meth:`Game.perceive`).
    lowest_level : int
        The robot plays no level below this one. Level 0 stands on the turntable's plate,
        whose friction the static model does not know; pushing its loaded centre drags the
        level's sides along (measured: a level-0 centre push felled the 18-level tower).
    pull_watch : PullWatchConfig
        The overhead camera during pulls.
    drag_watch : DragWatchConfig
        The side camera during pulls whose choice has a drag threshold.
    feasibility : FeasibilityConfig
        The Removal Feasibility Planner.
    skills : SkillConfig
        The arm's skills.
    physics : PhysicsConfig
        The world's solver settings and materials: :data:`GAME_PHYSICS` by default
        (``jenga-play trials --solver-iterations`` changes its iterations; the pulls keep
        ``skills.pull_solver_iterations``).
    opponent : str or None
        ``"random"`` or ``"greedy"`` for a versus game (the opponent moves second).
    """

    levels: int = 18
    dispersion: bool = True
    prepull: int = 0
    prepull_m: float = 0.005
    only_prepulled: bool = False
    place_on_top: bool = True
    perception: str = "vision"
    perceive_every_turn: bool = True
    max_attempts: int = 400
    max_turns: int = 200
    max_wall_s: float = math.inf
    judge_s: float = 0.5
    max_rounds: int = 6
    lowest_level: int = 1
    belief: str = "vote"
    pull_watch: PullWatchConfig = field(default_factory=PullWatchConfig)
    drag_watch: DragWatchConfig = field(default_factory=DragWatchConfig)
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)
    skills: SkillConfig = field(default_factory=SkillConfig)
    physics: PhysicsConfig = GAME_PHYSICS
    opponent: str | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.levels, int) and 3 <= self.levels <= 18):
            raise JengaError(f"levels must be between 3 and 18, got {self.levels!r}")
        if not (0 <= self.prepull <= self.levels - 1):
            raise JengaError(f"prepull must be between 0 and {self.levels - 1}")
        if self.perception not in ("vision", "truth"):
            raise JengaError(f"perception must be 'vision' or 'truth', got {self.perception!r}")
        if self.belief not in ("vote", "memory"):
            raise JengaError(f"belief must be 'vote' or 'memory', got {self.belief!r}")
        if self.opponent not in (None, "random", "greedy"):
            raise JengaError(f"opponent must be 'random' or 'greedy', got {self.opponent!r}")
        if self.max_attempts < 1 or self.max_turns < 1 or not self.max_wall_s > 0:
            raise JengaError("max_attempts, max_turns and max_wall_s must be positive")

    def to_dict(self) -> dict:
        """JSON form (for summary.json)."""
        out = asdict(self)
        out["max_wall_s"] = None if math.isinf(self.max_wall_s) else self.max_wall_s
        sk = out["skills"]
        sk["max_force_N"] = None if math.isinf(self.skills.max_force_N) else sk["max_force_N"]
        return out


@dataclass
class TrialResult:
    """What one game came to (a ``trials`` entry of summary.json)."""

    seed: int
    attempts: int = 0
    extracted: int = 0
    aborts: int = 0
    aborts_motion: int = 0
    aborts_force: int = 0
    rejected_feasibility: int = 0
    failed: int = 0
    skipped_blocked: int = 0
    collapsed: bool = False
    final_levels: int = 0
    placed: int = 0
    end_reason: str = ""
    wall_s: float = 0.0
    sim_s: float = 0.0
    loser: str | None = None
    opponent_moves: int = 0
    perception_cell_errors: int = 0
    perception_raw_cell_errors: int = 0
    perception_looks: int = 0
    perception_second_looks: int = 0
    perception_conflicts: int = 0
    perception_failed_looks: int = 0
    perception_restored_levels: int = 0
    perception_holes_withdrawn: int = 0
    notes: list = field(default_factory=list)
    strategy_state: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON form: the DESIGN.md keys first."""
        d = asdict(self)
        d["wall_s"] = round(self.wall_s, 2)
        d["sim_s"] = round(self.sim_s, 2)
        return d


def _downsample(t: np.ndarray, *series: np.ndarray, n: int = _PROFILE_POINTS) -> dict:
    if len(t) == 0:
        return {"t_s": [], "force_N": [], "model_force_N": []}
    idx = np.unique(np.linspace(0, len(t) - 1, min(n, len(t))).round().astype(int))
    keys = ("force_N", "model_force_N")
    out = {"t_s": [round(float(v), 4) for v in t[idx]]}
    for k, s in zip(keys, series, strict=True):
        out[k] = [round(float(v), 5) for v in s[idx]]
    return out


def _grid(occ: list[list[int]]) -> list[list[int]]:
    """The occupancy without empty levels on top."""
    rows = [list(r) for r in occ]
    while rows and not any(rows[-1]):
        rows.pop()
    return rows


def _majority(*grids: list[list[int]]) -> list[list[int]]:
    """Cell by cell, what most of the grids say (missing levels read empty)."""
    levels = max(len(g) for g in grids)
    out = []
    for lv in range(levels):
        row = []
        for s in range(3):
            votes = sum(g[lv][s] if lv < len(g) else 0 for g in grids)
            row.append(1 if 2 * votes > len(grids) else 0)
        out.append(row)
    return _grid(out)


def _holes_stay(occ: list[list[int]], holes: Iterable[tuple[int, int]]) -> list[list[int]]:
    """``occ`` with the holes the robot knows for sure (``(level, slot)`` cells) kept empty.

    By Jenga's rules blocks are only ever put on the top, so a slot the robot emptied itself
    (or found empty with its hand, or saw emptied by an opponent's move) stays empty whoever
    moves: a look that sees a block there misread the hole. (Measured in kimura2010 games:
    holes read as blocks twice in a row became phantom blocks the model leaned on, and the
    robot reached for them again and again.) A hole only seen, with no move to explain it, is
    not kept: see :meth:`Game.perceive`.
    """
    out = [list(r) for r in occ]
    for lv, s in holes:
        if lv < len(out):
            out[lv][s] = 0
    return out


def _left_out_stay(
    occ: list[list[int]], memory: list[list[int]], left_out: Iterable[str]
) -> list[list[int]]:
    """``occ`` with the blocks the robot itself left partly pulled out kept where memory has them.

    An aborted pull can leave its block far out of its slot (measured in ``combined`` games: a
    force abort 27 mm out, a motion abort 55 mm out). The camera then sees the block's end away
    from the face, or the slot's mouth empty behind it, and reads a hole, view after view; the
    vote made it a hole for good, and the robot never touched the block or its level's pattern
    again. The robot knows better: its hand let the block go there. It does not pull such a
    block again (see :meth:`Game.robot_turn`); should an opponent take it, the belief keeps a
    block that is not there.
    """
    out = [list(r) for r in occ]
    for name in left_out:
        lv, sl = parse_block_name(name)
        if lv < len(out) and lv < len(memory) and memory[lv][sl]:
            out[lv][sl] = 1
    return out


def _blocks_stay(occ: list[list[int]], cells: Iterable[tuple[int, int]]) -> list[list[int]]:
    """``occ`` with a block in each of ``cells`` (the slots the robot put its blocks in).

    The robot knows where it put them: it saw each come to rest in its slot. The pipeline
    reads the placed levels high on the face less surely (seed 5 of stop 29: L25S2, L26S2,
    placed by the robot, read as gone by two looks, back two looks later, gone again; the
    game ended with no candidate left at 698 s of 900, believing L25S2 gone). A misread block
    hides its level's candidates; a hole believed a block costs one attempt, whose hand finds
    the slot empty.
    """
    out = [list(r) for r in occ]
    for lv, sl in cells:
        while len(out) <= lv:
            out.append([0, 0, 0])
        out[lv][sl] = 1
    return out


def _standing(occ: list[list[int]], memory: list[list[int]]) -> tuple[list[list[int]], int]:
    """``occ`` with every level that could not carry the levels above it taken from memory.

    The robot sees the tower standing, so a belief in which a level below the top has
    neither its centre nor both sides misread that level; the memory's row stood. Returns
    the belief and how many levels were restored.
    """
    out = [list(r) for r in occ]
    restored = 0
    for lv in range(min(top_level(occ), len(memory))):
        if not level_pattern_is_stable(out[lv]) and level_pattern_is_stable(memory[lv]):
            out[lv] = list(memory[lv])
            restored += 1
    return out, restored


def _cell_errors(occ: list[list[int]], truth: list[list[int]]) -> int:
    levels = max(len(occ), len(truth))
    return sum(
        (occ[lv][s] if lv < len(occ) else 0) != (truth[lv][s] if lv < len(truth) else 0)
        for lv in range(levels)
        for s in range(3)
    )


def fallen_blocks(
    robot: Robot, *, drop_m: float | None = None, tilt_deg: float = 15.0
) -> list[str]:
    """Blocks that have left their level: dropped by half a block or tipped past ``tilt_deg``.

    The world's collapse test measures motion against the poses at the start of an attempt;
    this one measures against where a block of that level belongs, so a tower that creeps
    over several moves is still caught.
    """
    w = robot.world
    h = w.spec.block_height_m
    drop = h / 2.0 if drop_m is None else drop_m
    out = []
    for name in w.present:
        level, _ = parse_block_name(name)
        pos, orn = robot.block_pose_tower(name)
        z_axis = np.asarray(w.client.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
        tilt = math.degrees(math.acos(min(1.0, abs(float(z_axis[2])))))
        if pos[2] < (level + 0.5) * h - drop or tilt > tilt_deg:
            out.append(name)
    return sorted(out)


class Game:
    """A game on a robot's world (see the module docstring).

    Parameters
    ----------
    robot : Robot
        Built with ``visual=True`` when perception is ``"vision"``.
    strategy : Strategy
        The robot's strategy (fresh: strategies learn during a game).
    config : GameConfig
        Rules and limits.
    seed : int
        The trial's seed (the tower was built from it; the game's own draws come from it too).
    on_attempt : callable, optional
        Called with each attempt's record as soon as it ends.
    observer : object, optional
        A recorder with ``perceived(perception)``, ``choice(choice, view)``,
        ``attempt(record, result, watch)`` and ``finish(trial)`` methods (all optional).
    """

    def __init__(
        self,
        robot: Robot,
        strategy: Strategy,
        config: GameConfig,
        *,
        seed: int,
        on_attempt: Callable[[dict], None] | None = None,
        observer=None,
        allowed: frozenset[str] | None = None,
        exit_ends: dict[str, int] | None = None,
    ) -> None:
        self.robot = robot
        self.strategy = strategy
        self.config = config
        self.seed = seed
        self.rng = np.random.default_rng([seed, 7])
        self.on_attempt = on_attempt
        self.observer = observer
        self.allowed = allowed
        self.exit_ends = dict(exit_ends or {})
        self.result = TrialResult(seed=seed)
        self.planner = FeasibilityPlanner(
            robot.world.spec, config.feasibility, physics=robot.world.physics
        )
        self.occupancy: list[list[int]] | None = None
        # What the robot believes from its own moves (None before the first look).
        self.expected: list[list[int]] | None = None
        # The holes the robot can explain (its own moves, its hand finding a slot empty, an
        # opponent's move): they stay holes whatever a look says. A hole only seen may be a
        # misread and is looked at again (see perceive).
        self._sure_holes: set[tuple[int, int]] = set()
        # The slots the robot put its blocks in: blocks whatever a look says, until it takes
        # one out again or an opponent may have (see perceive).
        self._placed: set[tuple[int, int]] = set()
        # Whether the opponent moved since the last look (its move explains one new hole).
        self._opponent_moved = False
        self._placed_at: tuple[int, int] | None = None
        # Why the game must end after this attempt (the arm could not place its block).
        self._reach_end: str | None = None
        # Blocks the jaws could not reach (a level-mate sticks out), with how many attempts
        # their level had seen then: not offered again until one of its blocks is moved.
        self._blocked: dict[str, int] = {}
        # Blocks an aborted pull left partly out of their slots (m): still there, whatever a
        # look makes of them (see _left_out_stay).
        self._left_out: dict[str, float] = {}
        self._level_attempts: dict[int, int] = {}
        self._look_rng = np.random.default_rng([seed, 11])
        self._perception_config = None
        if config.perception == "vision":
            from jenga_play.perception import PerceptionConfig

            # Each trial its own look (wood, light, table); the table is not turned back
            # after a look: the next skill turns it where it needs it anyway.
            self._perception_config = PerceptionConfig(look_seed=seed, return_to_start=False)
        self._started = 0.0
        # Each look's and attempt's wall and simulated seconds: what the next one must have
        # left to start (_need_s).
        self._turns: dict[str, list[tuple[float, float]]] = {"look": [], "attempt": []}
        self._opponent = None
        if config.opponent is not None:
            from jenga_play.opponents import make_opponent

            self._opponent = make_opponent(config.opponent)

    # ------------------------------------------------------------------ helpers
    def _notify(self, method: str, *args) -> None:
        fn = getattr(self.observer, method, None) if self.observer is not None else None
        if fn is not None:
            fn(*args)

    def _look(self):
        from jenga_play.perception import perceive

        seen = perceive(self.robot, config=self._perception_config, rng=self._look_rng)
        self.result.perception_looks += 1
        self._notify("perceived", seen)
        return seen

    def perceive(self) -> list[list[int]]:
        """Look at the tower and set :attr:`occupancy` (perceived, or true with ``truth``).

        The robot's memory (:attr:`expected`: the protocol's set-up, then its own moves) and
        its eyes are combined by ``GameConfig.belief``: with ``"vote"``, where a look
        disagrees with the memory the robot looks once more and each cell is what two of the
        three (two looks, memory) say, so a block an opponent took, seen gone twice, wins
        over the memory and a single misread does not; with ``"memory"``, the memory is the
        state and the looks are scored and logged (for protocols whose set-up the pipeline
        misreads: Wang et al.'s protruding blocks).

        Holes the robot can explain (its own moves, its hand finding a slot empty, the one new
        hole after an opponent's move) stay holes. A hole it only saw, with no move to explain
        it, stays open to the eyes: a later look that sees the block again starts the vote
        again, and two looks that agree bring the block back (counted in
        ``perception_holes_withdrawn``). Measured in kimura2010 games, where only the robot
        moves: two looks in a row misread the same 1-3 blocks as gone, the later looks saw
        them again, but the memory kept them gone for good, and with them the candidates of
        their levels (every game that ended with no candidate left believed 1-3 such holes).
        """
        truth = occupancy_of(self.robot.world)
        if self.config.perception == "truth":
            self.occupancy = truth
            self.expected = [list(r) for r in truth]
            return truth
        opponent_moved, self._opponent_moved = self._opponent_moved, False
        try:
            first = self._look()
        except JengaError as exc:
            # The arm could not get out of the camera's way, or the look failed: the robot
            # goes on with what it remembers (logged as a failed look).
            self.result.perception_failed_looks += 1
            self.result.notes.append(f"look failed: {exc}")
            if self.expected is None:
                raise
            self._opponent_moved = opponent_moved
            self.occupancy = [list(r) for r in self.expected]
            return self.occupancy
        occ = [list(map(int, row)) for row in first.occupancy]
        self.result.perception_raw_cell_errors += int(first.cell_errors)
        memory = self.expected
        looks = [occ]

        def kept(look: list[list[int]]) -> list[list[int]]:
            # What the robot knows overrides a look: known-empty cells, and blocks it left
            # pulled out, which read as holes in every look (measured: one such block cost 20
            # second looks of a game before they were kept here, ahead of the comparison).
            known = self._known_empty(memory, len(look), opponent_moved=opponent_moved)
            out = _left_out_stay(_grid(_holes_stay(look, known)), memory, self._left_out)
            return out if opponent_moved else _blocks_stay(out, self._placed)

        if memory is not None:
            occ = kept(occ)
        if memory is not None and _grid(occ) != _grid(memory):
            self.result.perception_conflicts += 1
            if self.config.belief == "memory":
                occ = [list(r) for r in memory]
            else:
                second = self._look()
                self.result.perception_raw_cell_errors += int(second.cell_errors)
                self.result.perception_second_looks += 1
                again = [list(map(int, r)) for r in second.occupancy]
                looks.append(again)
                occ = _majority(occ, kept(again), memory)
        if memory is not None:
            occ, restored = _standing(occ, memory)
            self.result.perception_restored_levels += restored
            below_top = min(top_level(memory), len(occ))
            cells = [(lv, s) for lv in range(below_top) for s in range(3)]
            self.result.perception_holes_withdrawn += sum(
                not memory[lv][s] and occ[lv][s] for lv, s in cells
            )
            new_holes = [(lv, s) for lv, s in cells if memory[lv][s] and not occ[lv][s]]
            if opponent_moved and len(new_holes) == 1:
                self._sure_holes.update(new_holes)
            # An opponent may have taken a block the robot placed: the looks decided.
            self._placed = {(lv, sl) for lv, sl in self._placed if lv < len(occ) and occ[lv][sl]}
            self._log_look(memory, looks, occ)
        self.result.perception_cell_errors += _cell_errors(occ, truth)
        self.occupancy = occ
        self.expected = [list(r) for r in occ]
        return occ

    def _known_empty(
        self, memory: list[list[int]], levels: int, *, opponent_moved: bool
    ) -> set[tuple[int, int]]:
        """The cells the robot knows are empty.

        Its sure holes, and, unless an opponent moved since its last look, every gap of the
        top level and every cell above it. Blocks only ever go on the top, and the robot
        knows where it put its own: a look that sees a block in a top slot the robot left
        open, or a level above its top, misread it (a phantom centre in the top level lets
        the level below it be pulled, which the rules forbid while the top level is
        incomplete).
        """
        known = set(self._sure_holes)
        if not opponent_moved:
            top = max(top_level(memory), 0)
            for lv in range(top, levels):
                for s in range(3):
                    if lv >= len(memory) or not memory[lv][s]:
                        known.add((lv, s))
        return known

    def _log_look(
        self, memory: list[list[int]], looks: list[list[list[int]]], belief: list[list[int]]
    ) -> None:
        """A note of every cell where a look or the belief differs from the memory."""

        def cell(grid, lv, s):
            return grid[lv][s] if lv < len(grid) else 0

        grids = [memory, *looks, belief]
        levels = max(len(g) for g in grids)
        diffs = [
            f"L{lv}S{s} {cell(memory, lv, s)}>{''.join(str(cell(g, lv, s)) for g in looks)}"
            f">{cell(belief, lv, s)}"
            for lv in range(levels)
            for s in range(3)
            if len({cell(g, lv, s) for g in grids}) > 1
        ]
        if diffs:
            self.result.notes.append(
                f"look {self.result.perception_looks} before attempt {self.result.attempts + 1}"
                f" (memory>looks>belief): {', '.join(diffs)}"
            )

    def _elapsed(self) -> float:
        return time.perf_counter() - self._started

    def _out_of_budget(self, *, reserve_s: float = 0.0) -> str | None:
        """Why the game must end now, or None; ``reserve_s`` is what the next step needs."""
        r, c = self.result, self.config
        if r.attempts >= c.max_attempts:
            return f"attempt limit ({c.max_attempts}) reached"
        if r.extracted + r.opponent_moves >= c.max_turns:
            return f"turn limit ({c.max_turns}) reached"
        left_s = c.max_wall_s - self._elapsed()
        if left_s <= 0:
            return f"wall-time limit ({c.max_wall_s:.0f} s) reached"
        if left_s <= reserve_s:
            # Checked only between attempts, the limit let two kimura2010 trials run 4 and
            # 10 s past 15 minutes (an extraction with its placement takes about 25 s).
            return (
                f"wall-time limit ({c.max_wall_s:.0f} s) reached: {left_s:.0f} s left, "
                f"less than the {reserve_s:.0f} s the next turn may take"
            )
        return None

    def _timed(self, kind: str, fn, *args):
        """Run ``fn(*args)`` and keep its wall and simulated time with its ``kind``'s."""
        t0, sim0 = time.perf_counter(), self.robot.world.time_s
        try:
            return fn(*args)
        finally:
            self._turns[kind].append((time.perf_counter() - t0, self.robot.world.time_s - sim0))

    def _need_s(self, kind: str) -> float:
        """The wall time the next ``kind`` may take.

        An attempt's: the game's longest in simulated time, at the wall time per simulated
        second of the last ten attempts, and a fifth more. The longest wall time itself
        carried a slow spell of this shared machine to the end of a game (seed 0 of stop
        29: its fourth attempt took 40 s in a slow minute, and the game stopped with 39 s
        left, when an extraction took a median 17 s). A look, mostly rendering and vision
        rather than physics: the longest wall time.
        """
        turns = self._turns[kind]
        if not turns:
            return 0.0
        recent = turns[-_PACE_TURNS:]
        sim_s = sum(s for _, s in recent)
        if kind == "look" or sim_s <= 0:
            return max(w for w, _ in turns)
        pace = sum(w for w, _ in recent) / sim_s
        return _PACE_MARGIN * pace * max(s for _, s in turns)

    def _judge(self, result_collapsed: bool, own: str | None = None) -> tuple[bool, str, bool]:
        """Watch the tower and say whether it has collapsed, why, and whether ``own`` fell.

        ``own`` is the block the attempt moved: left in the tower, it is not judged (Jenga's
        rules do not count the block a player is moving). If it has left its level and the
        tower stands, it is taken away (it is gone from the tower) and the third value is True.
        """
        w = self.robot.world
        if result_collapsed:
            return True, "the tower fell during the attempt", False
        exclude = (own,) if own is not None and own in w.present else ()
        verdict = w.watch(self.config.judge_s, exclude=exclude)
        if verdict.collapsed:
            return (
                True,
                f"the tower fell after the attempt ({verdict.worst_block} moved "
                f"{verdict.max_drift_m * 1000:.1f} mm)",
                False,
            )
        fallen = fallen_blocks(self.robot)
        others = [n for n in fallen if n not in exclude]
        if others:
            return True, f"blocks left their levels: {', '.join(others[:4])}", False
        own_fell = bool(exclude) and own in fallen
        if own_fell:
            w.remove_block(own)
        w.set_reference()
        return False, "", own_fell

    def _record(self, rec: dict) -> None:
        rec.setdefault("trial", self.seed)
        rec.setdefault("strategy", self.strategy.name)
        rec["levels_after"] = self.robot.world.levels
        if self.on_attempt is not None:
            self.on_attempt(rec)

    # ------------------------------------------------------------------ the robot's turn
    def _attempt(self, choice: Choice, view: View) -> tuple[str, bool]:
        """Try one choice; returns (outcome, collapsed)."""
        robot, cfg, r = self.robot, self.config, self.result
        w = robot.world
        wall0, sim0 = time.perf_counter(), w.time_s
        r.attempts += 1
        self._placed_at = None
        rec: dict = {
            "attempt": r.attempts,
            "mover": "robot",
            "block": choice.name,
            "threshold_N": None if math.isinf(choice.max_force_N) else choice.max_force_N,
            "motion_threshold_mm": (
                None if math.isinf(choice.max_motion_mm) else choice.max_motion_mm
            ),
            "drag_threshold_mm": None if math.isinf(choice.max_drag_mm) else choice.max_drag_mm,
            "model_force_N": choice.model_force_N,
            "why": choice.why,
            "placed": False,
            "collapsed": False,
            "perception_cell_errors": None,
        }
        self._notify("choice", choice, view)
        if self.strategy.uses_feasibility:
            f = self.planner.check(view.occupancy, choice.name)
            rec["feasibility"] = f.to_dict()
            if not f.feasible:
                rec.update(
                    outcome="rejected_feasibility",
                    reason=f"Removal Feasibility Planner: {f.reason}",
                    peak_force_N=0.0,
                    movement_mm=None,
                    others_max_displacement_mm=0.0,
                    wall_s=round(time.perf_counter() - wall0, 3),
                    sim_s=0.0,
                )
                r.rejected_feasibility += 1
                self.strategy.record(
                    choice, "rejected_feasibility", movement_mm=None, peak_force_N=0.0
                )
                self._record(rec)
                return "rejected_feasibility", False
        w.set_reference()
        # The motion monitor watches every pull (its figures are logged); it aborts only
        # where the choice has a motion threshold.
        if cfg.perception == "vision":
            watch = PullWatch(
                w,
                choice.max_motion_mm,
                config=cfg.pull_watch,
                rng=np.random.default_rng([self.seed, r.attempts, 3]),
            )
        else:
            watch = TruthWatch(w, choice.max_motion_mm, config=cfg.pull_watch)
        drag = None
        should_abort = watch
        if math.isfinite(choice.max_drag_mm):
            if cfg.perception == "vision":
                drag = DragWatch(
                    w,
                    choice.name,
                    choice.max_drag_mm,
                    config=cfg.drag_watch,
                    rng=np.random.default_rng([self.seed, r.attempts, 5]),
                )
            else:
                drag = TruthDragWatch(w, choice.name, choice.max_drag_mm, config=cfg.drag_watch)
            should_abort = AnyWatch(watch, drag)

        # Where the block was, in the tower frame (the table turns during a skill): the hand
        # knows where it let the block go (see _left_out_stay).
        start_pos = robot.block_pose_tower(choice.name)[0] if choice.name in w.present else None
        try:
            result = skills.extract(
                robot,
                choice.name,
                max_force_N=choice.max_force_N,
                should_abort=should_abort,
                # A push drags the levels beside it as a pull does: where the choice has a
                # motion or drag limit, the watches watch it too.
                watch_push=drag is not None or math.isfinite(choice.max_motion_mm),
                **({"end": self.exit_ends[choice.name]} if choice.name in self.exit_ends else {}),
            )
        except GripBlockedError:
            # The hand feels the block in its way before it moves (no time spent, nothing
            # touched): not an attempt. The robot remembers it until that level changes
            # (measured: kimura2010 seed 13 counted 41 such failed attempts, up to 12 of one
            # block, re-offered every turn).
            lv = parse_block_name(choice.name)[0]
            self._blocked[choice.name] = self._level_attempts.get(lv, 0)
            r.attempts -= 1
            r.skipped_blocked += 1
            return "blocked", False
        except (SkillError, JengaError) as exc:
            # The robot's view was wrong (no block there), or the arm cannot do what the skill
            # asks (a target out of reach): a failed attempt, the game goes on.
            rec.update(
                outcome="failed",
                reason=f"the skill could not run: {exc}",
                peak_force_N=0.0,
                movement_mm=None,
                others_max_displacement_mm=0.0,
                wall_s=round(time.perf_counter() - wall0, 3),
                sim_s=round(w.time_s - sim0, 3),
            )
            r.failed += 1
            if choice.name not in w.present:
                # The jaws closed on nothing: the robot now knows the slot is empty (before,
                # it kept the phantom block and reached for it again every turn).
                self._own_move(choice.name)
            self.strategy.record(choice, "failed", movement_mm=None, peak_force_N=0.0)
            self._record(rec)
            return "failed", False
        self._moved_in_level(choice.name)
        movement = None if watch is None or watch.frames < 2 else round(watch.max_movement_mm, 4)
        dragged = None if drag is None or drag.frames < 2 else round(drag.max_movement_mm, 4)
        seen = [x for x in (watch, drag) if x is not None and x.triggered]
        if result.outcome == "extracted":
            outcome = "extracted"
        elif result.outcome == "aborted":
            outcome = "aborted_motion" if seen else "aborted_force"
        else:
            outcome = "failed"
        reason = seen[0].reason if outcome == "aborted_motion" else result.reason
        left_out_m = 0.0
        if start_pos is not None and choice.name in w.present:
            left_out_m = float(np.linalg.norm(robot.block_pose_tower(choice.name)[0] - start_pos))
        if outcome.startswith("aborted") and left_out_m >= _LEFT_OUT_M:
            self._left_out[choice.name] = left_out_m
        if choice.name in w.present:
            w.reference[choice.name] = w.block_pose(choice.name)
        collapsed, why, own_fell = self._judge(result.collapsed, own=choice.name)
        if own_fell:
            # The block the robot was moving fell out of the tower and the tower stands:
            # by Jenga's rules that is not a fall. The block is gone from the tower, not
            # extracted (measured: two of two `combined` games ended this way).
            self._placed_at = None
            self._own_move(choice.name)
            why = "it fell out of the tower, which stands"
        placed = None
        if outcome == "extracted" and not collapsed and cfg.place_on_top:
            placed = self._place(choice.name)
            collapsed, why = placed[1], placed[2]
        rec.update(
            outcome=outcome,
            reason=reason + (f"; {why}" if why else ""),
            peak_force_N=round(float(result.peak_force_N), 5),
            peak_model_force_N=round(float(result.peak_model_force_N), 5),
            movement_mm=movement,
            drag_mm=dragged,
            others_max_displacement_mm=round(result.others_max_displacement_m * 1000, 4),
            others_moved_most=_moved_most(result.others_displacement_m),
            left_out_mm=round(left_out_m * 1000, 1) if outcome.startswith("aborted") else None,
            placed=bool(placed and placed[0]),
            place=None if placed is None else placed[3],
            collapsed=collapsed,
            wall_s=round(time.perf_counter() - wall0, 3),
            sim_s=round(w.time_s - sim0, 3),
            profile=_downsample(result.times_s, result.force_N, result.model_force_N),
        )
        if outcome == "extracted":
            r.extracted += 1
            r.placed += int(bool(placed and placed[0]))
        elif outcome.startswith("aborted"):
            r.aborts += 1
            r.aborts_motion += outcome == "aborted_motion"
            r.aborts_force += outcome == "aborted_force"
        else:
            r.failed += 1
        self.strategy.record(
            choice, outcome, movement_mm=movement, peak_force_N=float(result.peak_force_N)
        )
        self._notify("attempt", rec, result, watch, drag)
        self._record(rec)
        return outcome, collapsed

    def _moved_in_level(self, name: str) -> None:
        """Count a move of a block of ``name``'s level (it may clear a blocked block's way)."""
        lv = parse_block_name(name)[0]
        self._level_attempts[lv] = self._level_attempts.get(lv, 0) + 1

    def _hanging_beside(self, name: str) -> str | None:
        """A block the robot left hanging far out that ``name``'s pull would leave unsupported.

        A block left ``d`` out of its slot no longer lies under what crosses its inner end:
        from ``_HANGING_LEVEL_M`` out, a block of the level above rests on only the two
        level-mates, and pulling either (one is all that holds that end) felled a tower
        (``combined`` seed 0: L24S0 left 27 mm out by the side camera's abort, then L24S2);
        from ``_HANGING_ABOVE_M`` out, half of it is out from under the level above, and
        pulling a block over it dragged it out (twice, L17S2 over L16S2 left 54 mm out). Over
        33 ``combined`` games of stops 24-26, such pulls gave 5 extractions, 8 aborts and 4
        of the games' falls; pulls of level-mates of blocks left less far out, and of blocks
        above them, 189 with no fall. A block out by its length has left the tower.
        """
        level, _ = parse_block_name(name)
        length_m = self.robot.world.spec.block_length_m
        for other, out_m in self._left_out.items():
            if other == name or out_m >= length_m:
                continue
            lv = parse_block_name(other)[0]
            if (lv == level and out_m >= _HANGING_LEVEL_M) or (
                lv == level - 1 and out_m >= _HANGING_ABOVE_M
            ):
                return other
        return None

    def _still_blocked(self, name: str) -> bool:
        """Whether ``name`` was found blocked and nothing in its level has moved since."""
        seen = self._blocked.get(name)
        return seen is not None and seen == self._level_attempts.get(parse_block_name(name)[0], 0)

    def _place(self, name: str) -> tuple[bool, bool, str, dict]:
        """Put the extracted block on top; (placed, collapsed, why, details)."""
        robot = self.robot
        occ = self.occupancy if self.occupancy is not None else occupancy_of(self.robot.world)
        # The robot's own bookkeeping: the block it just took is gone from where it was.
        occ = [list(row) for row in occ]
        lv, sl = parse_block_name(name)
        if lv < len(occ):
            occ[lv][sl] = 0
        level, slot = place_slot(occ)
        try:
            try:
                res = skills.place_on_top(robot, name, level=level, slot=slot)
            except SkillError:
                # The perceived top was wrong: the hand finds the top where it really is.
                level, slot = skills.next_place_slot(robot.world)
                res = skills.place_on_top(robot, name, level=level, slot=slot)
        except UnreachableError as exc:
            # A tower taller than the turn's check allowed for: the block stays in the hand
            # and the game ends (the protocol puts every block on top).
            self._reach_end = f"the arm cannot reach the top: {exc}"
            self._placed_at = None
            why = f"placing failed: {exc}"
            return (
                False,
                False,
                why,
                {
                    "outcome": "failed",
                    "reason": str(exc),
                    "alignment": None,
                    "wall_slot": None,
                },
            )
        # A block misplaced by more than the skill accepts still lies in its slot (the skill
        # names it after the slot, skills.place_on_top): the robot remembers it there.
        here = f"L{level}S{slot}" in robot.world.present
        self._placed_at = (level, slot) if res.outcome == "placed" or here else None
        details = {
            "outcome": res.outcome,
            "reason": res.reason,
            "alignment": res.alignment,
            "wall_slot": None,
        }
        # The block being moved, which Jenga's rules do not judge: under its slot's name
        # where it came to lie there (misplaced or not), else under its old one. (Judged
        # under the old name, a block misplaced 4 mm at L20S2 that then slid off ended a
        # kimura2010 game as a collapse.)
        own = f"L{level}S{slot}" if here else name
        collapsed, why, own_fell = self._judge(res.collapsed, own=own)
        if own_fell:
            why = "it fell off the top, which stands"
            self._placed_at = None  # it is gone, not on top
        if res.outcome != "placed" and not collapsed:
            why = f"placing failed: {res.reason}" + (f"; {why}" if why else "")
        return res.outcome == "placed", collapsed, why, details

    def robot_turn(self) -> str | None:
        """One turn of the robot: a block out (None) or why the game ends."""
        cfg = self.config
        if cfg.perceive_every_turn or self.occupancy is None:
            self._timed("look", self.perceive)
        assert self.occupancy is not None
        view = View(
            tuple(tuple(row) for row in self.occupancy),
            spec=self.robot.world.spec,
            mu=self.robot.world.physics.mu,
            allowed=self.allowed,
            lowest_level=cfg.lowest_level,
        )
        if cfg.place_on_top:
            # Kimura et al.'s robot puts every block it takes on top: it takes none that it
            # could not put there (a 5-DOF arm's reach ends some levels over an 18-level
            # tower; the block would stay in the hand).
            try:
                skills.check_place_reach(self.robot, *place_slot(self.occupancy))
            except UnreachableError as exc:
                return f"the arm cannot reach the top: {exc}"
        tried: set[str] = set()
        # The planner's verdict does not depend on the force threshold: a block it rejected is
        # not asked about again in this turn's later rounds (the tower is the same).
        rejected: set[str] = set()
        rounds = 0
        while True:
            stop = self._out_of_budget(reserve_s=self._need_s("attempt"))
            if stop:
                return stop
            # A block the robot left partly out is not pulled again: its stuck part drags its
            # level-mates (measured: seed 0's L9S2, left 27 mm out by a force abort, retried,
            # pulled its centre 5 mm and felled the tower).
            skip = tried | rejected | self._left_out.keys()
            choices = [
                c
                for c in self.strategy.choices(view, self.rng)
                if c.name not in skip
                and not self._still_blocked(c.name)
                and self._hanging_beside(c.name) is None
            ]
            if not choices:
                if rounds < cfg.max_rounds and self.strategy.next_round():
                    rounds += 1
                    tried.clear()
                    continue
                return "no candidate left"
            choice = choices[0]
            tried.add(choice.name)
            outcome, collapsed = self._timed("attempt", self._attempt, choice, view)
            if outcome == "rejected_feasibility":
                rejected.add(choice.name)
            if collapsed:
                self.result.collapsed = True
                self.result.loser = "robot"
                return "the tower collapsed"
            if self._reach_end is not None:
                return self._reach_end
            if outcome == "extracted":
                self._own_move(choice.name)
                return None

    def _own_move(self, name: str) -> None:
        """Update what the robot believes by what it did itself."""
        lv, sl = parse_block_name(name)
        self._left_out.pop(name, None)
        self._sure_holes.add((lv, sl))
        self._placed.discard((lv, sl))
        if self.config.place_on_top and self._placed_at is not None:
            self._placed.add(self._placed_at)
            self._sure_holes.discard(self._placed_at)
        for grid in (self.occupancy, self.expected):
            if grid is None:
                continue
            if lv < len(grid):
                grid[lv][sl] = 0
            if self.config.place_on_top and self._placed_at is not None:
                level, slot = self._placed_at
                while len(grid) <= level:
                    grid.append([0, 0, 0])
                grid[level][slot] = 1

    def opponent_turn(self) -> str | None:
        """One turn of the opponent; None or why the game ends."""
        assert self._opponent is not None
        robot, r = self.robot, self.result
        wall0, sim0 = time.perf_counter(), robot.world.time_s
        robot.world.set_reference()
        move = self._opponent.move(robot, self.rng)
        if move is None:
            r.loser = "opponent"
            return "the opponent has no move left"
        r.opponent_moves += 1
        if move.block:
            self._moved_in_level(move.block)
        collapsed, why, _ = self._judge(move.collapsed)
        rec = {
            "attempt": r.attempts + r.opponent_moves,
            "mover": "opponent",
            "strategy": self._opponent.name,
            "block": move.block,
            "outcome": move.outcome,
            "reason": move.reason + (f"; {why}" if why else ""),
            "peak_force_N": round(move.peak_force_N, 5),
            "movement_mm": None,
            "others_max_displacement_mm": round(move.others_max_displacement_mm, 4),
            "placed": move.placed,
            "collapsed": collapsed,
            "wall_s": round(time.perf_counter() - wall0, 3),
            "sim_s": round(robot.world.time_s - sim0, 3),
        }
        self._record(rec)
        # The robot did not see that move: it must look before its next turn.
        self.occupancy = None
        self._opponent_moved = True
        if collapsed:
            r.collapsed = True
            r.loser = "opponent"
            return "the tower collapsed"
        return None

    # ------------------------------------------------------------------ the game
    def play(self) -> TrialResult:
        """Play until the tower falls, no move is left or a limit is reached."""
        self._started = time.perf_counter()
        if self.expected is None:
            # The robot is told the set-up: a complete tower of the protocol's height.
            self.expected = [[1, 1, 1] for _ in range(self.robot.world.levels)]
        sim0 = self.robot.world.time_s
        r = self.result
        try:
            self.robot.world.set_reference()
            end = None
            robot_moves = True
            while end is None:
                if robot_moves or self._opponent is None:
                    end = self.robot_turn()
                else:
                    end = self.opponent_turn()
                if self._opponent is not None:
                    robot_moves = not robot_moves
                if end is None:
                    look_s = self._need_s("look") if self.config.perceive_every_turn else 0.0
                    end = self._out_of_budget(reserve_s=look_s + self._need_s("attempt"))
            if end == "no candidate left" and self._opponent is not None and r.loser is None:
                r.loser = "robot"
            if end == "no candidate left" and self.occupancy is not None:
                # What the robot believed when it gave up, and where that was wrong (the
                # world's truth scores perception only).
                rows = "/".join("".join(map(str, row)) for row in self.occupancy)
                truth = occupancy_of(self.robot.world)
                wrong = [
                    f"L{lv}S{sl}"
                    for lv in range(max(len(self.occupancy), len(truth)))
                    for sl in range(3)
                    if (self.occupancy[lv][sl] if lv < len(self.occupancy) else 0)
                    != (truth[lv][sl] if lv < len(truth) else 0)
                ]
                r.notes.append(f"belief at the end: {rows}; wrong cells: {wrong or 'none'}")
            r.end_reason = end
        finally:
            self.planner.close()
        r.final_levels = self.robot.world.levels
        r.wall_s = time.perf_counter() - self._started
        r.sim_s = self.robot.world.time_s - sim0
        r.strategy_state = self.strategy.state()
        self._notify("finish", r)
        return r


# ----------------------------------------------------------------------------- set-up
def prepull_blocks(
    robot: Robot, levels: int, distance_m: float, rng: np.random.Generator
) -> dict[str, int]:
    """Wang et al.'s set-up: one side block of each of the ``levels`` lowest levels pulled out.

    The side is drawn per level. Each block sticks out ``distance_m`` on the face the
    robot's camera reads its level from (the front, -y, for even levels; the -x face, which
    the 90-degree view shows, for odd ones), as Wang et al.'s blocks stuck out toward their
    robot and camera; the arm grips that end. The tower is settled. Returns each block's
    exit end for the skill.
    """
    w = robot.world
    ends: dict[str, int] = {}
    rot = rotate_z(robot.turntable.angle_rad())
    for level in range(levels):
        name = f"L{level}S{int(rng.choice([0, 2]))}"
        pos, orn = w.block_pose(name)
        axis = skills.block_axis_3d(orn)
        out = rot @ (np.array([0.0, -1.0, 0.0]) if level % 2 == 0 else np.array([-1.0, 0.0, 0.0]))
        # The skill's block leaves moving along -end * its axis.
        end = -1 if float(axis @ out) > 0 else 1
        new = pos + out * distance_m
        w.client.resetBasePositionAndOrientation(w.block_ids[name], new.tolist(), orn)
        ends[name] = end
    w.set_reference()
    w.settle(0.3)
    return ends


def build_robot(config: GameConfig, seed: int) -> Robot:
    """The trial's world: the tower (dispersed or nominal), the turntable and the arm."""
    spec = TowerSpec(levels=config.levels)
    robot = Robot.build(
        spec,
        seed=seed,
        dispersion=DispersionConfig() if config.dispersion else None,
        visual=config.perception == "vision",
        config=config.skills,
        physics=config.physics,
        settle_s=0.5,
    )
    return robot


def _moved_most(moved_m: dict[str, float]) -> str | None:
    """The block that had moved farthest by the end of a skill, as ``"L3S1 0.42 mm"``.

    Truth, for the record only: a tower that creeps a little with every probe (measured: in a
    ``combined`` game's last force aborts some block moved 0.6, 0.9, 1.8, 3.1 and 4.6 mm, and
    then a block of level 1 slid off) shows where in the record.
    """
    if not moved_m:
        return None
    worst = max(moved_m, key=moved_m.get)
    return f"{worst} {moved_m[worst] * 1000:.2f} mm"


def play(
    strategy: str | Strategy,
    config: GameConfig = GameConfig(),
    *,
    seed: int = 0,
    on_attempt: Callable[[dict], None] | None = None,
    observer=None,
) -> TrialResult:
    """Build the trial's tower and play one game on it.

    Parameters
    ----------
    strategy : str or Strategy
        A strategy name (``wang2009``, ``kimura2010``, ``combined``, ``random``) or a fresh
        strategy object.
    config : GameConfig
        The protocol's tower, rules and limits.
    seed : int
        Builds the tower and drives every draw of the game.
    on_attempt : callable, optional
        Receives every attempt's record as it ends.
    observer : object, optional
        A recorder (see :class:`Game`).
    """
    strat = make_strategy(strategy) if isinstance(strategy, str) else strategy
    robot = build_robot(config, seed)
    try:
        if observer is not None and hasattr(observer, "attach"):
            observer.attach(robot)
        ends: dict[str, int] = {}
        allowed = None
        if config.prepull:
            ends = prepull_blocks(
                robot, config.prepull, config.prepull_m, np.random.default_rng([seed, 13])
            )
            if config.only_prepulled:
                allowed = frozenset(ends)
        game = Game(
            robot,
            strat,
            config,
            seed=seed,
            on_attempt=on_attempt,
            observer=observer,
            allowed=allowed,
            exit_ends=ends,
        )
        return game.play()
    finally:
        robot.close()
