"""Which block to try next, and when to give up on it: the players' strategies.

A strategy sees the tower as the robot perceived it (:class:`View`) and proposes, for one turn,
an ordered list of :class:`Choice` s: a block and the limits its pull is aborted at (a force
threshold, a tower-motion threshold). The game tries them in order; after each attempt it
tells the strategy what happened (:meth:`Strategy.record`). When every choice of a turn was
aborted, :meth:`Strategy.next_round` may relax the limits and the turn starts again from the
first choice; when it cannot, no candidate is left and the game is over.

- :class:`Wang2009` — Wang et al.'s Block Removal Planner: a decision table of the side blocks,
  each with a movement threshold (initialised to a default, updated with the movement seen
  on the block's last attempt) the blocks are ranked by; an aborted block is marked
  unremovable until a neighbour of it comes out. Its Removal Feasibility Planner (a physics
  check of the removal on a copy of the perceived tower) is run by the game
  (``uses_feasibility``).
- :class:`Kimura2010` — Kimura et al.'s static model: candidates ranked by the integrated
  stability margin; a pull is aborted when the measured force exceeds the threshold (a
  fraction of the model's expected pull force); when no candidate is below it the threshold is
  raised slightly and the turn starts again (their section V-C).
- :class:`Combined` — ours: the margins and the feasibility check rank, force and motion abort,
  and what the probes felt (a loose or tight block) is carried over to the block's
  level-mates.
- :class:`RandomLegal` — Kröger et al.'s baseline: random legal blocks, with force and motion
  aborts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from jenga_play.margins import MarginReport, rank_candidates
from jenga_play.rules import legal_moves
from jenga_play.tower_state import TowerState
from jenga_vision.errors import JengaError
from jenga_vision.tower import TowerSpec, parse_block_name

__all__ = [
    "STRATEGIES",
    "Choice",
    "Combined",
    "Kimura2010",
    "RandomLegal",
    "Strategy",
    "View",
    "Wang2009",
    "make_strategy",
]

#: Block-block friction of the default world (PhysicsConfig.mu); the model's mu.
_MU = 0.213


@dataclass(frozen=True)
class View:
    """The tower as a player sees it at the start of a turn.

    Attributes
    ----------
    occupancy : tuple of tuple of int
        ``occupancy[level][slot]``, perceived (or true, for a player that is given the truth).
    spec : TowerSpec
        The nominal block (perception cannot measure a block's height to micrometres, so the
        model works with nominal blocks).
    mu : float
        The friction coefficient the model assumes.
    allowed : frozenset of str or None
        Blocks the protocol lets the player try (Wang et al.'s pre-pulled blocks); None: any.
    lowest_level : int
        Levels below this are not played (the bottom level stands on the turntable, whose
        friction the model does not know).
    """

    occupancy: tuple[tuple[int, ...], ...]
    spec: TowerSpec = field(default_factory=TowerSpec)
    mu: float = _MU
    allowed: frozenset[str] | None = None
    lowest_level: int = 0

    @cached_property
    def legal(self) -> list[str]:
        """The legal moves (rules) from ``lowest_level`` up, restricted to ``allowed``."""
        moves = [
            m for m in legal_moves(self.occupancy) if parse_block_name(m)[0] >= self.lowest_level
        ]
        if self.allowed is not None:
            moves = [m for m in moves if m in self.allowed]
        return moves

    @cached_property
    def margins(self) -> MarginReport | None:
        """The static model's margins on the perceived tower (None if it cannot be solved)."""
        try:
            state = TowerState(
                occupancy=[list(r) for r in self.occupancy],
                block_length_m=self.spec.block_length_m,
                block_width_m=self.spec.block_width_m,
                block_height_m=self.spec.block_height_m,
                mass_kg=self.spec.block_mass_kg,
                mu=self.mu,
                lateral_clearance_m=self.spec.lateral_clearance_m,
            )
            return rank_candidates(state)
        except JengaError:
            return None

    @property
    def loose_force_N(self) -> float:
        """``mu m g``: the friction a block carrying nothing but itself pulls with."""
        return self.mu * self.spec.block_mass_kg * 9.81


@dataclass(frozen=True)
class Choice:
    """A block to try and the limits its pull is aborted at.

    ``max_motion_mm`` is the tower top's movement (the overhead camera), ``max_drag_mm`` a
    block of the levels beside the pulled one moving along the pull (the side camera,
    :mod:`jenga_play.drag_watch`).
    """

    name: str
    max_force_N: float = math.inf
    max_motion_mm: float = math.inf
    max_drag_mm: float = math.inf
    model_force_N: float | None = None
    why: str = ""

    def to_dict(self) -> dict:
        """JSON form (infinite limits as null)."""
        return {
            "name": self.name,
            "max_force_N": None if math.isinf(self.max_force_N) else round(self.max_force_N, 5),
            "max_motion_mm": (
                None if math.isinf(self.max_motion_mm) else round(self.max_motion_mm, 4)
            ),
            "max_drag_mm": None if math.isinf(self.max_drag_mm) else round(self.max_drag_mm, 4),
            "model_force_N": (None if self.model_force_N is None else round(self.model_force_N, 5)),
            "why": self.why,
        }


class Strategy:
    """The interface every strategy implements (see the module docstring)."""

    name = "strategy"
    #: Whether the game runs the Removal Feasibility Planner on each choice.
    uses_feasibility = False

    def choices(self, view: View, rng: np.random.Generator) -> list[Choice]:
        """The blocks to try this turn, best first."""
        raise NotImplementedError

    def record(
        self,
        choice: Choice,
        outcome: str,
        *,
        movement_mm: float | None,
        peak_force_N: float,
    ) -> None:
        """Learn from an attempt (``outcome`` as in ``attempts.jsonl``)."""

    def next_round(self) -> bool:
        """Every choice of the turn was aborted: relax and try again (True) or give up."""
        return False

    def state(self) -> dict:
        """What the strategy believes now (logged with each turn)."""
        return {}


def _neighbours(name: str) -> list[str]:
    """The blocks of the same level and of the levels just above and below."""
    level, slot = parse_block_name(name)
    out = []
    for lv in (level - 1, level, level + 1):
        if lv < 0:
            continue
        for s in range(3):
            if (lv, s) != (level, slot):
                out.append(f"L{lv}S{s}")
    return out


# ----------------------------------------------------------------------------- Wang et al.
@dataclass
class _Entry:
    threshold_mm: float
    removable: bool = True
    attempts: int = 0
    last_movement_mm: float | None = None


@dataclass
class Wang2009(Strategy):
    """Wang et al.'s Block Removal Planner (a decision table of side blocks).

    Parameters
    ----------
    default_threshold_mm : float
        The movement threshold a block starts with: the pull is aborted when the tower moves
        more than this (measured by the vision motion monitor on the tower's top).
    relax : float
        After an abort the block's threshold becomes the movement seen times ``1 + relax``
        (the movement was the block's own doing; the next attempt, after a neighbour came
        out, allows that much).
    max_threshold_mm : float
        Thresholds never grow past this (the world calls 5 mm a collapse).
    max_force_N : float
        A safety limit on the pull force (Wang et al.'s servo arm had no force sensing; ours
        keeps its hardware limit).
    order : {"bottom_up", "top_down"}
        Among blocks the table ranks alike (untried ones: all start at the default): from
        level 1 up with level 0 last, or from the top down. A block's load is the tower's
        above it: taken from the bottom up, every block is pulled under the load the tower
        was built with, while each side block taken above first moves the load of the
        levels below onto their blocks on the other side, which then drag the tower as they
        slide (measured on wang2009's seed 6 after L7S2, L6S2 and L5S2 came out: L4S0's pull
        moved the top 1.9 mm within 0.2 s; pulled first, L4S0 of that tower moved no block
        more than 0.18 mm). Level 0's side blocks drag the level above them even from a full
        tower (measured: seed 0's L0S2 pulled first slid level 1 4.3 mm along): it comes
        last, when nothing else is left to lose.
    """

    default_threshold_mm: float = 1.0
    relax: float = 0.5
    max_threshold_mm: float = 3.0
    max_force_N: float = 1.5
    order: str = "bottom_up"
    table: dict[str, _Entry] = field(default_factory=dict)
    name: str = "wang2009"
    uses_feasibility: bool = True

    def __post_init__(self) -> None:
        if self.order not in ("bottom_up", "top_down"):
            raise JengaError(f"order must be 'bottom_up' or 'top_down', got {self.order!r}")

    def _level_rank(self, name: str) -> tuple[bool, int]:
        level = parse_block_name(name)[0]
        return (level == 0, level) if self.order == "bottom_up" else (False, -level)

    def choices(self, view: View, rng: np.random.Generator) -> list[Choice]:
        """Removable side blocks, least movement seen first (then in ``order``)."""
        sides = [m for m in view.legal if parse_block_name(m)[1] != 1]
        for m in sides:
            self.table.setdefault(m, _Entry(self.default_threshold_mm))
        ready = [m for m in sides if self.table[m].removable]
        ready.sort(
            key=lambda m: (
                self.table[m].last_movement_mm or 0.0,
                self.table[m].attempts,
                self._level_rank(m),
                m,
            )
        )
        return [
            Choice(
                m,
                max_force_N=self.max_force_N,
                max_motion_mm=self.table[m].threshold_mm,
                why=f"decision table: threshold {self.table[m].threshold_mm:.2f} mm",
            )
            for m in ready
        ]

    def record(self, choice, outcome, *, movement_mm, peak_force_N) -> None:
        """Update the table: aborted blocks wait for a neighbour; removals free neighbours."""
        entry = self.table.setdefault(choice.name, _Entry(self.default_threshold_mm))
        entry.attempts += 1
        if movement_mm is not None:
            entry.last_movement_mm = movement_mm
        if outcome == "extracted":
            self.table.pop(choice.name, None)
            for n in _neighbours(choice.name):
                if n in self.table:
                    self.table[n].removable = True
        elif outcome.startswith("aborted") or outcome == "rejected_feasibility":
            entry.removable = False
            if movement_mm is not None:
                entry.threshold_mm = min(
                    self.max_threshold_mm,
                    max(entry.threshold_mm, movement_mm * (1.0 + self.relax)),
                )

    def next_round(self) -> bool:
        """Try the blocks marked unremovable again, with their raised thresholds.

        Only while some threshold can still grow; otherwise no candidate is left.
        """
        waiting = [e for e in self.table.values() if not e.removable]
        if not any(e.threshold_mm < self.max_threshold_mm - 1e-9 for e in waiting):
            return False
        for e in waiting:
            e.removable = True
        return True

    def state(self) -> dict:
        """The decision table."""
        return {
            n: {
                "threshold_mm": round(e.threshold_mm, 4),
                "removable": e.removable,
                "attempts": e.attempts,
                "last_movement_mm": (
                    None if e.last_movement_mm is None else round(e.last_movement_mm, 4)
                ),
            }
            for n, e in sorted(self.table.items())
        }


# ----------------------------------------------------------------------------- Kimura et al.
def _neighbourhood(view: View, name: str) -> tuple:
    """The holes of a block's level and of the levels just above and below it.

    A removal there changes what holds the block and what it holds up; further up, a
    removal or a block placed on top changes its load, and its model force with it.
    """
    occ = view.occupancy

    def hole(n: str) -> bool:
        lv, s = parse_block_name(n)
        return lv < len(occ) and not occ[lv][s]

    return tuple(n for n in _neighbours(name) if hole(n))


def _known_tight(
    felt_tight: dict[str, tuple[float, tuple]],
    name: str,
    threshold_N: float,
    view: View,
    *,
    any_hold: bool = False,
) -> bool:
    """Whether a pull of ``name`` at ``threshold_N`` is known to be stopped.

    It is when the block was stopped at a threshold as high (5 % allowed) with its
    neighbourhood as it is: the same block under the same hold, whose load the model does not
    see grown. Probing it anyway costs a whole attempt and tells nothing (measured on
    kimura2010's seeds 0-1: 149 of 182 attempts were force aborts, 111 of them of a block
    already stopped in that game, mostly at the same threshold after a success elsewhere had
    set the scale back). A raised threshold, a model force grown by a heavier load, or a
    removal beside the block give it its chance again; with ``any_hold`` a removal does not.
    """
    felt = felt_tight.get(name)
    if felt is None:
        return False
    felt_N, hold = felt
    return threshold_N <= 1.05 * felt_N and (any_hold or hold == _neighbourhood(view, name))


def _ranked(view: View) -> list[tuple[str, float, float]]:
    """Legal blocks the model finds stable after removal: (name, margin, f_pull), best first."""
    report = view.margins
    legal = set(view.legal)
    if report is None:
        return [(m, 0.0, view.loose_force_N) for m in sorted(legal)]
    rows = []
    for b in report.blocks:
        if b.name in legal and b.stable_after_removal:
            margin = b.margin_N if math.isfinite(b.margin_N) else 1e9
            rows.append((b.name, margin, float(b.pull_force_N)))
    rows.sort(key=lambda r: (-r[1], r[0]))
    return rows


def full_level_pull_force_N(view: View, name: str) -> float:
    """Eq. (7) for a block carrying a third of the load above its level, plus its own weight.

    ``mu (N_above + N_below)`` with ``N_above`` a third of the weight of the blocks above the
    block's level and ``N_below = N_above + m g``: the model's ``f_pull`` of a block of a
    full level of a nominal tower (the model's solution of such a level is this split).
    """
    level, _ = parse_block_name(name)
    above = sum(sum(row) for row in view.occupancy[level + 1 :])
    return view.loose_force_N * (2.0 * above / 3.0 + 1.0)


@dataclass
class _ForceJudgment(Strategy):
    """Kimura et al.'s force threshold and its raises, with the memory of stopped blocks.

    What :class:`Kimura2010` and :class:`Combined` share: a pull is aborted above
    ``max(floor, scale * f_pull)``, the floor ``floor_factor * mu m g`` raised with the scale;
    when every candidate of a turn was aborted the scale grows by ``raise_factor`` up to
    ``max_scale``, and a success sets it back. A block the force judgment stopped is left out
    while :func:`_known_tight` holds for it.
    """

    threshold_scale: float = 0.5
    floor_factor: float = 2.5
    raise_factor: float = 1.2
    max_scale: float = 1.2
    scale: float = field(default=math.nan, init=False)
    # Blocks the force judgment stopped: at which threshold, with which neighbourhood.
    felt_tight: dict[str, tuple[float, tuple]] = field(default_factory=dict, init=False)
    _view: View | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.scale = self.threshold_scale

    def _thresholds(self, view: View, rows: Iterable[tuple]) -> Iterator[tuple[tuple, float]]:
        """``(row, threshold)`` for each ``(name, margin, f_pull, ...)`` row not known to stop.

        A raise lifts the whole threshold, the floor too: a block the model calls loose but
        the world loads a little (measured in kimura2010 games: pulls of 0.068-0.094 N against
        the 0.067 N floor, retried after every success) gets its chance in a later round.
        """
        self._view = view
        raised = self.scale / self.threshold_scale
        floor = self.floor_factor * view.loose_force_N * raised
        for row in rows:
            threshold = max(floor, self.scale * row[2])
            if not self._stopped(row[0], threshold, view):
                yield row, threshold

    def _stopped(self, name: str, threshold_N: float, view: View) -> bool:
        """Whether the memory of stopped blocks leaves ``name`` out at ``threshold_N``."""
        return _known_tight(self.felt_tight, name, threshold_N, view)

    def _remember(self, choice: Choice, outcome: str) -> None:
        """Learn from an attempt's outcome.

        A success sets the scale back and forgets the block; a force abort is remembered
        with the threshold and the neighbourhood it came under. A motion abort is remembered
        as stopped at any threshold: the tower moved under a force below the threshold, so a
        higher one changes nothing (measured: a ``combined`` game retried a block that had
        moved the top 1.57 mm at a threshold 3 % higher, and the tower fell).
        """
        if outcome == "extracted":
            self.scale = self.threshold_scale
            self.felt_tight.pop(choice.name, None)
        elif outcome in ("aborted_force", "aborted_motion") and self._view is not None:
            hold = _neighbourhood(self._view, choice.name)
            felt = choice.max_force_N if outcome == "aborted_force" else math.inf
            self.felt_tight[choice.name] = (felt, hold)

    def next_round(self) -> bool:
        """Raise the threshold slightly (Kimura et al.'s section V-C), up to ``max_scale``."""
        if self.scale >= self.max_scale - 1e-9:
            return False
        self.scale = min(self.max_scale, self.scale * self.raise_factor)
        return True

    def state(self) -> dict:
        """The threshold scale, and the thresholds blocks were stopped at (N)."""
        return {
            "threshold_scale": round(self.scale, 4),
            "felt_tight": {
                n: round(t, 4) if math.isfinite(t) else "moved the tower"
                for n, (t, _) in sorted(self.felt_tight.items())
            },
        }


@dataclass
class Kimura2010(_ForceJudgment):
    """Kimura et al.'s force-threshold judgment on the static model's ranked candidates.

    Parameters
    ----------
    threshold_scale : float
        The pull is aborted when the measured force exceeds this times the model's
        expected pull force ``f_pull`` (eq. 7) of the block.
    floor_factor : float
        The threshold is never below this times ``mu m g`` (a block carrying nothing).
    raise_factor : float
        When every candidate of a turn was aborted, the scale is multiplied by this.
    max_scale : float
        The scale is never raised beyond this; then no candidate is left.
    """

    name: str = "kimura2010"
    uses_feasibility: bool = False

    def choices(self, view: View, rng: np.random.Generator) -> list[Choice]:
        """The model's ranking, with the current force threshold."""
        return [
            Choice(
                m,
                max_force_N=threshold,
                model_force_N=f_pull,
                why=f"margin {margin:.4f} N, f_pull {f_pull:.3f} N x {self.scale:.2f}",
            )
            for (m, margin, f_pull), threshold in self._thresholds(view, _ranked(view))
        ]

    def record(self, choice, outcome, *, movement_mm, peak_force_N) -> None:
        """Start again from the initial threshold after a success; remember a force abort."""
        self._remember(choice, outcome)


# ----------------------------------------------------------------------------- ours
@dataclass
class Combined(_ForceJudgment):
    """Margins and feasibility rank; force and motion abort; probes teach the level-mates.

    In a real (dispersed) tower a level's load goes through its thickest blocks: either the
    centre carries the level above and the sides are loose, or the sides carry it and the
    centre is loose. A probe that felt a block tight says the other kind of block of that
    level is probably loose, and one that came out easily says its same-kind mate is too;
    the ranking puts those first.

    Parameters
    ----------
    threshold_scale : float
        The pull is aborted above this times the model's expected pull force ``f_pull``
        (nominal blocks: a third of the load above each block of a full level). A probe
        reads ``mu (N_above + N_below)``, so the scale caps the share of its level's load
        the block may carry: a loose block pulls at a small fraction, a carrying one at
        about the whole ``f_pull`` (measured: 0.07 N for a side carrying 0.36 N of an
        18-level tower's level 3, 0.35 N for its mate carrying 1.1 N).
    floor_factor : float
        The threshold is never below this times ``mu m g`` (what a block carrying nothing
        pulls with, plus the hand's start-up transient), raised with the scale.
    raise_factor, max_scale : float
        When every candidate was aborted, the scale grows by ``raise_factor`` up to
        ``max_scale``. A block the force judgment stopped is not offered again while its
        threshold is no higher and the holes around it are as they were (as Kimura2010).
        One raise goes straight to ``max_scale``: every rung of a ladder probes every
        stopped block again (with Kimura et al.'s 1.2x rungs, four games on seeds 0-3 spent
        144 of their 526 attempts on blocks already felt tight, and 3 of those came out),
        and a block that comes out under a rung of the ladder comes out under its top.
    final_scale : float
        When no candidate is left at ``max_scale``, one last round at this scale (>=
        ``max_scale``; equal turns it off). A game with no candidate left is over (a
        ``kimura2010`` trial keeps the blocks it has, a ``versus`` game is lost), so pulling
        harder then can only add blocks. 1.0 is the force of a block carrying a third of
        the load above it.
    reference : {"full_level", "model"}
        What the scale multiplies. ``"model"`` is the model's ``f_pull``; ``"full_level"``
        (the default) is the larger of it and the block's pull force were its level full
        (a third of the load above on it, :func:`full_level_pull_force_N`). The two differ
        for a side block beside its centre once the other side is gone: the rigid model puts
        the whole level above on the centre (the load's line runs through it) and leaves the
        side a few hundredths of a newton, but the stack above is not a free body and the
        side carries a share (measured on seed 0's tower: L3S0, L5S0, L8S0, L9S0 with their
        mate S2 out pulled at 0.56, 0.46, 0.15, 0.21 N, 0.29-0.72 of the full-level force,
        every other block moving under 0.5 mm; the model's ``f_pull`` gave them 0.08-0.18 N
        thresholds that stopped them in every round).
    motion_mm : float
        Abort when the tower's top moves more than this.
    drag_mm : float
        Abort when a block of the level above or below moves more than this along the pull
        (the side camera). Drags of the level above ended most of its falling games: 5 mm of
        a block ten levels below the top while the top moved under 0.5 mm.
    learn_sides : bool
        Learn, in this tower, which side of a level comes out more often, and probe that
        side of a level first. A tower's load need not split evenly between a level's two
        sides (a lean, a warped table, blocks of uneven height loading one side); the first
        probes of the levels tell, for each side of each of the two level orientations, how
        often it came out (Laplace's rule, from first probes of levels nothing was known
        of). Where that differs, a level's two sides swap places in the ranking; nothing
        else moves. Off by default: in eight kimura2010 games it cut the force aborts of the
        simulated tower's loaded side (S0, 183 -> 117) and the attempts per block out (2.73 ->
        2.56 in the first 18 levels, 1.98 -> 1.67 above), but the side that comes out first
        makes its mate a likely-loose block of the same kind, and pulling both leaves the
        level on its centre: upper towers of centre-only levels, and 3 of those 8 games and
        1 more fell (none of the 8 before).
    """

    threshold_scale: float = 0.35
    floor_factor: float = 3.0
    raise_factor: float = 2.2
    max_scale: float = 0.75
    final_scale: float = 1.0
    motion_mm: float = 1.5
    drag_mm: float = 1.0
    reference: str = "full_level"
    learn_sides: bool = False
    name: str = "combined"
    uses_feasibility: bool = True
    felt: dict[str, str] = field(default_factory=dict, init=False)
    # (level parity, side slot) -> [came out, probed] over first probes of unknown levels.
    sides: dict[tuple[int, int], list[int]] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.final_scale >= self.max_scale:
            raise JengaError(
                f"Combined.final_scale ({self.final_scale}) must be >= max_scale ({self.max_scale})"
            )
        if self.reference not in ("full_level", "model"):
            raise JengaError(
                f"Combined.reference must be 'full_level' or 'model', got {self.reference!r}"
            )

    def _stopped(self, name: str, threshold_N: float, view: View) -> bool:
        """As Kimura2010's memory, but a stopped block whose hold changed waits for the top.

        A changed hold gives a block stopped at a threshold its chance again only at the top
        of the scale: a removal beside a stopped block seldom loosens it (in four games,
        seeds 0-3, 39 such blocks were pulled again at no higher a threshold and 1 came out),
        and at the top of the scale what it felt says nothing yet.
        """
        below_top = self.scale < self.max_scale
        return _known_tight(self.felt_tight, name, threshold_N, view, any_hold=below_top)

    def next_round(self) -> bool:
        """The ladder up to ``max_scale``, then one last round at ``final_scale``."""
        if super().next_round():
            return True
        if self.scale < self.final_scale - 1e-9:
            self.scale = self.final_scale
            return True
        return False

    def _prior(self, name: str) -> int:
        """0: known or inferred loose, 1: no evidence, 2: inferred tight, 3: felt tight."""
        level, slot = parse_block_name(name)
        if self.felt.get(name) == "tight":
            return 3
        mates = {s: self.felt.get(f"L{level}S{s}") for s in range(3) if s != slot}
        same_kind = [v for s, v in mates.items() if (s == 1) == (slot == 1)]
        other_kind = [v for s, v in mates.items() if (s == 1) != (slot == 1)]
        if "loose" in same_kind or "tight" in other_kind:
            return 0
        if "tight" in same_kind or "loose" in other_kind:
            return 2
        return 1

    def side_loose_rate(self, level: int, slot: int) -> float:
        """How often side ``slot`` of levels like ``level`` came out at a first probe."""
        out, probed = self.sides.get((level % 2, slot), (0, 0))
        return (out + 1.0) / (probed + 2.0)

    def _sides_learned(self, rows: list) -> list:
        """``rows`` with each level's two sides swapped where the other came out more often."""
        if not self.learn_sides:
            return rows
        rows = list(rows)
        where = {r[0]: i for i, r in enumerate(rows)}
        pairs = [
            (where[f"L{lv}S0"], where[f"L{lv}S2"], lv)
            for lv in {parse_block_name(name)[0] for name in where}
            if f"L{lv}S0" in where and f"L{lv}S2" in where
        ]
        for i, j, level in pairs:
            if self._prior(rows[i][0]) != self._prior(rows[j][0]):
                continue
            first, second = min(i, j), max(i, j)
            s_first = parse_block_name(rows[first][0])[1]
            s_second = parse_block_name(rows[second][0])[1]
            if self.side_loose_rate(level, s_second) > self.side_loose_rate(level, s_first):
                rows[first], rows[second] = rows[second], rows[first]
        return rows

    def choices(self, view: View, rng: np.random.Generator) -> list[Choice]:
        """Evidence first, then the model's margin; blocks known to stop are left out.

        The threshold is Kimura et al.'s (a raise lifts the floor too), but the motion
        monitor aborts as well.
        """
        ranked = _ranked(view)
        ref = "f_pull"
        if self.reference == "full_level":
            ref = "f_ref"
            ranked = [
                (m, margin, max(f, full_level_pull_force_N(view, m))) for m, margin, f in ranked
            ]
        order = {m: i for i, (m, _, _) in enumerate(ranked)}
        # Among blocks nothing is known of, sides before centres: a tight side's pull stops
        # at the force threshold with the tower unmoved (measured: 0.46 mm), and then says
        # its centre is probably loose; a tight centre's push drags its sides before the
        # threshold is reached (measured: 4.3 mm, a fall).
        rows = sorted(
            ranked,
            key=lambda r: (self._prior(r[0]), parse_block_name(r[0])[1] == 1, order[r[0]]),
        )
        rows = self._sides_learned(rows)
        return [
            Choice(
                m,
                max_force_N=threshold,
                max_motion_mm=self.motion_mm,
                max_drag_mm=self.drag_mm,
                model_force_N=f_ref,
                why=f"prior {self._prior(m)}, margin {margin:.4f} N, {ref} x {self.scale:.2f}",
            )
            for (m, margin, f_ref), threshold in self._thresholds(view, rows)
        ]

    def record(self, choice, outcome, *, movement_mm, peak_force_N) -> None:
        """Remember what the probe felt, and where the force judgment stopped it."""
        level, slot = parse_block_name(choice.name)
        first_of_level = all(f"L{level}S{s}" not in self.felt for s in range(3))
        if slot != 1 and first_of_level and outcome in ("extracted", "aborted_force"):
            counts = self.sides.setdefault((level % 2, slot), [0, 0])
            counts[0] += outcome == "extracted"
            counts[1] += 1
        if outcome == "extracted":
            self.felt[choice.name] = "loose"
        elif outcome in ("aborted_force", "aborted_motion"):
            # Stopped for dragging the tower: it is pinched, as a block the force stopped.
            self.felt[choice.name] = "tight"
        self._remember(choice, outcome)

    def state(self) -> dict:
        """The force scale, what the probes felt, and the thresholds blocks stopped at (N)."""
        sides = {
            f"{'even' if parity == 0 else 'odd'} levels S{slot}": f"{out} of {probed} out"
            for (parity, slot), (out, probed) in sorted(self.sides.items())
        }
        return {**super().state(), "felt": dict(sorted(self.felt.items())), "sides": sides}


# ----------------------------------------------------------------------------- baseline
@dataclass
class RandomLegal(Strategy):
    """Kröger et al.'s baseline: random legal blocks, with force and motion aborts.

    Parameters
    ----------
    force_factor : float
        Abort above this times ``mu m g``.
    motion_mm : float
        Abort when the tower's top moves more than this.
    """

    force_factor: float = 4.0
    motion_mm: float = 1.5
    name: str = "random"
    uses_feasibility: bool = False

    def choices(self, view: View, rng: np.random.Generator) -> list[Choice]:
        """The legal blocks in a random order."""
        moves = list(view.legal)
        rng.shuffle(moves)
        limit = self.force_factor * view.loose_force_N
        return [
            Choice(m, max_force_N=limit, max_motion_mm=self.motion_mm, why="random") for m in moves
        ]


STRATEGIES = {
    "wang2009": Wang2009,
    "kimura2010": Kimura2010,
    "combined": Combined,
    "random": RandomLegal,
}


def make_strategy(name: str) -> Strategy:
    """A fresh strategy by name (one per trial: strategies learn)."""
    try:
        return STRATEGIES[name]()
    except KeyError:
        raise JengaError(
            f"unknown strategy {name!r}: choose one of {', '.join(sorted(STRATEGIES))}"
        ) from None
