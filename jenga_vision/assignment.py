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
    "cue_inputs",
    "curve_log_odds",
    "curve_terms",
    "decide_occupancy",
    "hole_log_odds",
]

# The level patterns that can carry the tower above them (slot 0, 1, 2).
STABLE_PATTERNS = ((1, 1, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (0, 1, 0))
_ALL_PATTERNS = tuple((a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1) if a or b or c)


# The cues of the hole model, in the order of AssignmentConfig.curves.
CUES = (
    "partition_r2",
    "background_step",
    "wall_error",
    "wall_grain_deg",
    "wall_coherence",
    "interior_error",
    "side_step",
)

# Fitted on the development sets (python -m jenga_vision.cue_fit datasets/generated/dev/*):
# per cue, knots (the 2-98 % quantiles of the cue there) and the log-odds at each knot.
DEFAULT_CURVES = (
    (
        (0.0011, 0.0212, 0.0571, 0.1555, 0.7418, 0.9151),
        (-1.481, -1.957, -1.958, -0.228, 4.717, 3.513),
    ),
    ((0.0, 0.0164, 0.2185, 0.4149, 0.6211, 1.2034), (5.478, 5.735, -4.444, -2.645, -2.928, -1.725)),
    (
        (0.0079, 0.044, 0.1562, 0.2994, 0.4725, 0.9723),
        (2.55, 1.158, -1.408, -1.117, -1.496, -0.826),
    ),
    (
        (0.2683, 5.0303, 22.4001, 44.4947, 65.4637, 87.66),
        (1.843, 1.407, 0.4, -0.918, -1.749, -2.123),
    ),
    (
        (0.0733, 0.3051, 0.4792, 0.6462, 0.8037, 0.9561),
        (-1.174, -1.532, -0.492, -0.132, 1.137, 1.053),
    ),
    (
        (0.0077, 0.0684, 0.1792, 0.2767, 0.4041, 0.8015),
        (3.367, 0.161, -1.197, -1.235, -1.113, -0.994),
    ),
    (
        (0.0383, 0.1674, 0.8496, 0.9637, 1.0405, 1.7552),
        (1.574, 2.504, -0.499, -1.367, -1.412, -0.449),
    ),
)


@dataclass(frozen=True)
class AssignmentConfig:
    """How the evidence turns into log-odds of a hole, and the priors of the choice.

    A cell's log-odds of a hole are an additive logistic model: ``hole_bias``, plus for each
    cue of :data:`CUES` that applies to the cell a response curve of its measurement
    (piecewise linear between knots, flat beyond the end knots), less ``candidate_weight``
    where a candidate was found in the cell. The curves and constants are fitted on the
    development sets (``datasets/eval/make_dev_sets.sh``; :mod:`jenga_vision.cue_fit`), never
    on the evaluation sets; a cue that does not apply adds nothing.

    Parameters
    ----------
    r2_min_minor : float
        ``partition_r2`` applies only where at least this share of the cell lies outside the
        hole partition's largest region (``HoleEvidence.partition_minor``): a hole that would
        show one surface gives the cue nothing to explain.
    curves : tuple
        Per cue of :data:`CUES`, ``(knots, log_odds)``: two equal-length tuples, the knots
        increasing.
    hole_bias : float
        The model's constant.
    candidate_weight : float
        Log-odds against a hole where a candidate was found.
    present_prior : float
        Log-odds for a block, per block of a pattern (holes are the minority).
    top_full_prior : float
        Extra log-odds for a full top level (blocks are removed below it).
    """

    r2_min_minor: float = 0.05
    curves: tuple = DEFAULT_CURVES
    hole_bias: float = -1.343
    candidate_weight: float = 1.365
    present_prior: float = 0.25
    top_full_prior: float = 2.0

    def __post_init__(self) -> None:
        try:
            curves = [tuple(c) for c in self.curves]
        except TypeError:
            raise JengaError("curves must be a sequence of (knots, log_odds) pairs") from None
        if len(curves) != len(CUES):
            raise JengaError(f"curves needs one (knots, log_odds) pair per cue of {CUES}")
        for name, curve in zip(CUES, curves, strict=True):
            if len(curve) != 2:
                raise JengaError(f"the curve of {name} must be a (knots, log_odds) pair")
            try:
                knots, values = (np.asarray(c, dtype=np.float64) for c in curve)
            except (TypeError, ValueError):
                raise JengaError(f"the curve of {name} must hold numbers") from None
            if knots.ndim != 1 or knots.shape != values.shape or len(knots) < 2:
                raise JengaError(f"the curve of {name} needs two equal-length lists of knots")
            if not (np.all(np.isfinite(knots)) and np.all(np.isfinite(values))):
                raise JengaError(f"the curve of {name} holds a non-finite number")
            if np.any(np.diff(knots) <= 0):
                raise JengaError(f"the knots of {name}'s curve must increase")
        for name in (
            "r2_min_minor",
            "hole_bias",
            "candidate_weight",
            "present_prior",
            "top_full_prior",
        ):
            if not math.isfinite(getattr(self, name)):
                raise JengaError(f"{name} must be finite, got {getattr(self, name)!r}")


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


def cue_inputs(
    evidence: HoleEvidence, config: AssignmentConfig = AssignmentConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Each cue's measurement per cell, and where the cue applies.

    Returns
    -------
    values, applies : numpy.ndarray, shape (len(CUES), n)
        In the order of :data:`CUES`; values are NaN where a cue does not apply.
    """
    n = len(evidence.partition_r2)
    values = np.stack(
        [
            np.full(n, np.nan)
            if getattr(evidence, name) is None
            else np.asarray(getattr(evidence, name), dtype=np.float64)
            for name in CUES
        ]
    )
    applies = np.isfinite(values)
    if evidence.partition_minor is not None:
        applies[0] &= np.nan_to_num(evidence.partition_minor, nan=0.0) >= config.r2_min_minor
    return np.where(applies, values, np.nan), applies


def curve_terms(values: np.ndarray, applies: np.ndarray, curves: tuple) -> np.ndarray:
    """The response curves at ``values`` (shape (len(CUES), n)), 0 where a cue does not apply."""
    out = np.zeros(values.shape, dtype=np.float64)
    for k, (knots, log_odds) in enumerate(curves):
        a = applies[k]
        out[k, a] = np.interp(values[k, a], knots, log_odds)
    return out


def curve_log_odds(
    values: np.ndarray,
    applies: np.ndarray,
    has_candidate: np.ndarray,
    config: AssignmentConfig = AssignmentConfig(),
) -> np.ndarray:
    """The model's log-odds of a hole from the cues' values (shape (len(CUES), n))."""
    terms = curve_terms(values, applies, config.curves).sum(axis=0)
    cand = config.candidate_weight * np.asarray(has_candidate, dtype=np.float64)
    return config.hole_bias + terms - cand


def hole_log_odds(
    evidence: HoleEvidence, has_candidate: np.ndarray, config: AssignmentConfig = AssignmentConfig()
) -> np.ndarray:
    """Log-odds that each cell is a hole (NaN for cells without a visible face)."""
    score = curve_log_odds(*cue_inputs(evidence, config), has_candidate, config)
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
