"""Stage 3: which slots hold a block, from the candidates, the hole evidence and the rules.

Each candidate region was assigned to a cell (level and slot) by its face coordinates
(:mod:`jenga_vision.candidates`). A cell's log-odds of being a hole combine the hole evidence
(:mod:`jenga_vision.holes`) and whether a candidate was found in it. The paper's heuristic,
"infer the location of missing blocks from the even-odd level structure of the tower and the
presence of other tracked blocks on a given level", becomes a choice per level among the
patterns a standing tower can have (Kimura et al.'s Fig. 2: all three, the centre with one
side, both sides, or the centre alone), the one the evidence favours most.

What a front view can decide: every slot of an even level; the front slot (0) of an odd
level; and its centre (slot 1) where the front block is gone, since the rules keep the centre
then (it shows, recessed, in the hole). The others are hidden: ``None``.

States: a present block with a candidate is ``detected``; present without one (the pattern
or the hole evidence said so), or an odd level's centre behind a missing front, ``inferred``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jenga_vision.errors import JengaError
from jenga_vision.holes import HoleEvidence
from jenga_vision.layout import FaceCells
from jenga_vision.tower import SLOTS

__all__ = [
    "CUES",
    "STABLE_PATTERNS",
    "AssignmentConfig",
    "LevelAssigner",
    "Occupancy",
    "cell_candidates",
    "cue_scores",
    "decide_occupancy",
    "hole_log_odds",
]

# The level patterns that can carry the tower above them (slot 0, 1, 2).
STABLE_PATTERNS = ((1, 1, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (0, 1, 0))
_ALL_PATTERNS = tuple((a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1) if a or b or c)


@dataclass(frozen=True)
class AssignmentConfig:
    """How the evidence turns into log-odds of a hole, and the priors of the choice.

    Each cue gives a score (positive: a hole) that is linear in its measurement between two
    anchors and clipped (0 where the cue does not apply). A cell's log-odds are a weighted sum
    of the scores, less ``candidate_weight`` where a candidate was found in it, plus
    ``hole_bias``: a logistic model of the cues, whose weights were fitted on the development
    sets (``datasets/eval/make_dev_sets.sh``; :mod:`jenga_vision.cue_fit`), never on the
    evaluation sets. With ``combine="max"`` the log-odds are the strongest cue's score less
    ``candidate_weight`` (one cue alone decides; the weights are then unused).

    Parameters
    ----------
    r2_hole, r2_scale : float
        ``partition_r2`` above ``r2_hole`` speaks for a hole, per ``r2_scale``.
    background_hole, background_scale : float
        ``background_step`` below ``background_hole`` speaks for a hole.
    wall_hole, wall_scale : float
        ``wall_error`` below ``wall_hole`` speaks for a hole.
    grain_hole_deg, grain_scale_deg, grain_weight : float
        ``wall_grain_deg`` below ``grain_hole_deg`` speaks for a hole (weighted by coherence).
    grain_penalty : float
        Most the grain cue can speak against a hole (a wall's grain can be hidden by shade).
    interior_hole, interior_scale : float
        ``interior_error`` below ``interior_hole`` speaks for a hole.
    coherence_floor, coherence_full : float
        Wall coherence at which the grain cue starts to count, and counts fully.
    clip : float
        Largest magnitude of one cue's score.
    combine : str
        ``"sum"`` (the logistic model) or ``"max"``.
    r2_weight, background_weight, wall_weight, interior_weight : float
        Weights of the cues' scores in the sum.
    hole_bias : float
        The sum's constant.
    candidate_weight : float
        Log-odds against a hole where a candidate was found.
    present_prior : float
        Log-odds for a block, per block of a pattern (holes are the minority).
    top_full_prior : float
        Extra log-odds for a full top level (blocks are removed below it).
    """

    r2_hole: float = 0.4
    r2_scale: float = 0.08
    background_hole: float = 0.06
    background_scale: float = 0.01
    wall_hole: float = 0.05
    wall_scale: float = 0.015
    grain_hole_deg: float = 15.0
    grain_scale_deg: float = 7.5
    grain_weight: float = 1.5
    grain_penalty: float = 1.0
    interior_hole: float = 0.03
    interior_scale: float = 0.005
    coherence_floor: float = 0.15
    coherence_full: float = 0.5
    clip: float = 4.0
    combine: str = "sum"
    r2_weight: float = 1.263
    background_weight: float = 1.465
    wall_weight: float = 1.008
    interior_weight: float = 0.593
    hole_bias: float = 5.493
    candidate_weight: float = 2.517
    present_prior: float = 0.25
    top_full_prior: float = 2.0

    def __post_init__(self) -> None:
        for name in ("r2_scale", "background_scale", "wall_scale", "grain_scale_deg", "clip"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise JengaError(f"{name} must be positive, got {value!r}")
        if self.combine not in ("sum", "max"):
            raise JengaError(f"combine must be 'sum' or 'max', got {self.combine!r}")


@dataclass(frozen=True, eq=False)
class Occupancy:
    """The decision for one face.

    Attributes
    ----------
    occupancy : list of list
        ``occupancy[level][slot]``: 1, 0, or None where the view cannot decide.
    present : numpy.ndarray of bool
        Per cell: a block is reported there (visible cells, and recessed centres inferred).
    state : list of str or None
        Per cell: ``"detected"``, ``"inferred"`` or None (no block reported).
    log_odds : numpy.ndarray
        Per cell: the hole log-odds the choice used (NaN for recessed cells).
    """

    occupancy: list
    present: np.ndarray
    state: list
    log_odds: np.ndarray


def cell_candidates(cand_cell: np.ndarray, n_cells: int) -> np.ndarray:
    """Per cell, whether at least one candidate was assigned to it."""
    has = np.zeros(n_cells, dtype=bool)
    c = np.asarray(cand_cell, dtype=np.int64)
    has[c[c >= 0]] = True
    return has


def _score(x: np.ndarray, anchor: float, scale: float, clip: float, below: bool) -> np.ndarray:
    s = (anchor - x) / scale if below else (x - anchor) / scale
    return np.clip(np.nan_to_num(s, nan=-np.inf), -clip, clip)


CUES = ("partition_r2", "background_step", "wall_error", "interior_error")


def cue_scores(
    evidence: HoleEvidence, config: AssignmentConfig = AssignmentConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Each cue's clipped score per cell (positive: a hole), and where the cue applies.

    Returns
    -------
    scores, applies : numpy.ndarray, shape (4, n)
        In the order of :data:`CUES`; a score is ``-clip`` where its cue does not apply.
    """
    c = config
    r2 = _score(evidence.partition_r2, c.r2_hole, c.r2_scale, c.clip, below=False)
    bg = _score(evidence.background_step, c.background_hole, c.background_scale, c.clip, True)
    colour = _score(evidence.wall_error, c.wall_hole, c.wall_scale, c.clip, below=True)
    grain = _score(evidence.wall_grain_deg, c.grain_hole_deg, c.grain_scale_deg, c.clip, True)
    coh = np.nan_to_num(evidence.wall_coherence, nan=0.0)
    weight = np.clip((coh - c.coherence_floor) / (c.coherence_full - c.coherence_floor), 0, 1)
    grain = np.maximum(np.where(np.isfinite(grain), grain, 0.0), -c.grain_penalty) * weight
    wall = np.where(np.isfinite(evidence.wall_error), colour + c.grain_weight * grain, -np.inf)
    wall = np.clip(wall, -c.clip, c.clip)
    interior = _score(evidence.interior_error, c.interior_hole, c.interior_scale, c.clip, True)
    applies = np.stack([np.isfinite(getattr(evidence, name)) for name in CUES])
    return np.stack([r2, bg, wall, interior]), applies


def hole_log_odds(
    evidence: HoleEvidence, has_candidate: np.ndarray, config: AssignmentConfig = AssignmentConfig()
) -> np.ndarray:
    """Log-odds that each cell is a hole (NaN for cells without a visible face)."""
    c = config
    cues, applies = cue_scores(evidence, c)
    if c.combine == "max":
        score = np.max(cues, axis=0)
    else:
        # A cue that does not apply adds nothing.
        w = np.array([c.r2_weight, c.background_weight, c.wall_weight, c.interior_weight])
        score = c.hole_bias + np.sum(w[:, None] * np.where(applies, cues, 0.0), axis=0)
    score = score - c.candidate_weight * np.asarray(has_candidate, dtype=np.float64)
    return np.where(np.isnan(evidence.partition_r2), np.nan, score)


def decide_occupancy(
    cells: FaceCells,
    log_odds: np.ndarray,
    has_candidate: np.ndarray,
    *,
    config: AssignmentConfig = AssignmentConfig(),
    fixed: dict | None = None,
) -> Occupancy:
    """Choose each level's pattern from the cells' hole log-odds and the tower's rules.

    Parameters
    ----------
    cells : FaceCells
        The face's cells.
    log_odds : numpy.ndarray
        Per cell, log-odds of a hole (:func:`hole_log_odds`).
    has_candidate : numpy.ndarray of bool
        Per cell, whether a candidate was found.
    config : AssignmentConfig
        Priors.
    fixed : dict, optional
        ``{cell index: 0 or 1}`` for cells whose state is known (a tracked or occluded block
        keeps its block); the patterns must agree with them.

    Returns
    -------
    Occupancy
    """
    fixed = fixed or {}
    n = len(cells)
    levels = cells.levels
    occupancy: list[list] = [[None] * SLOTS for _ in range(levels)]
    present = np.zeros(n, dtype=bool)
    state: list = [None] * n
    for lv in range(levels):
        idx = np.flatnonzero(cells.level == lv)
        front = [i for i in idx if not cells.recessed[i]]
        if lv % 2 == 0:
            slots = [int(cells.slot[i]) for i in front]
            if sorted(slots) != [0, 1, 2]:
                continue
            by_slot = {int(cells.slot[i]): int(i) for i in front}
            allowed = _ALL_PATTERNS if lv == levels - 1 else STABLE_PATTERNS
            best, best_score = None, -np.inf
            for pattern in allowed:
                score = 0.0
                ok = True
                for s in range(SLOTS):
                    i = by_slot[s]
                    if i in fixed and fixed[i] != pattern[s]:
                        ok = False
                        break
                    h = log_odds[i]
                    score += (-h if pattern[s] else h) / 2.0 + config.present_prior * pattern[s]
                if not ok:
                    continue
                if lv == levels - 1 and pattern == (1, 1, 1):
                    score += config.top_full_prior
                if score > best_score:
                    best, best_score = pattern, score
            if best is None:
                best = tuple(fixed.get(by_slot[s], 1) for s in range(SLOTS))
            for s in range(SLOTS):
                i = by_slot[s]
                occupancy[lv][s] = int(best[s])
                if best[s]:
                    present[i] = True
                    state[i] = "detected" if has_candidate[i] else "inferred"
        else:
            i0 = next((i for i in front if cells.slot[i] == 0), None)
            if i0 is None:
                continue
            h = log_odds[i0] - config.present_prior
            if lv == levels - 1:
                h -= config.top_full_prior
            there = int(fixed[i0]) if i0 in fixed else int(not (h > 0))
            occupancy[lv][0] = there
            if there:
                present[i0] = True
                state[i0] = "detected" if has_candidate[i0] else "inferred"
            else:
                occupancy[lv][1] = 1
                i1 = next((i for i in idx if cells.recessed[i]), None)
                if i1 is not None:
                    present[i1] = True
                    state[i1] = "inferred"
    return Occupancy(occupancy, present, state, np.asarray(log_odds, dtype=np.float64))


class LevelAssigner:
    """Stage 3 as an object: holds an :class:`AssignmentConfig`."""

    def __init__(self, config: AssignmentConfig = AssignmentConfig()) -> None:
        self.config = config

    def __call__(
        self,
        cells: FaceCells,
        evidence: HoleEvidence,
        cand_cell: np.ndarray,
        fixed: dict | None = None,
    ) -> Occupancy:
        """Decide the occupancy of a face from its evidence and candidates."""
        has = cell_candidates(cand_cell, len(cells))
        odds = hole_log_odds(evidence, has, self.config)
        return decide_occupancy(cells, odds, has, config=self.config, fixed=fixed)
