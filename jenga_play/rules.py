"""The game's rules: which blocks a player may take, and where a taken block goes.

Jenga's rules (Hasbro's, as the papers' games were played): a block may come from any level
but the top one; the level below the top may be played only once the top level is complete
(three blocks). A removal must also leave its level able to carry what is above it (its centre
or both sides, :func:`jenga_vision.tower.level_pattern_is_stable`): no game reaches a tower
that cannot stand. A taken block goes on top, the centre of a new level first, then the
sides (Kimura et al.'s protocol; :func:`place_slot`).
"""

from __future__ import annotations

from collections.abc import Sequence

from jenga_vision.errors import JengaError
from jenga_vision.tower import SLOTS, block_name, level_pattern_is_stable

__all__ = ["legal_moves", "move_is_legal", "place_slot", "top_level"]


def _rows(occupancy: Sequence[Sequence[int]]) -> list[list[int]]:
    rows = [[int(v) for v in row] for row in occupancy]
    if any(len(r) != SLOTS for r in rows):
        raise JengaError("occupancy rows must have three slots")
    return rows


def top_level(occupancy: Sequence[Sequence[int]]) -> int:
    """The highest level with a block (-1 for an empty tower)."""
    return max((lv for lv, row in enumerate(occupancy) if any(row)), default=-1)


def move_is_legal(occupancy: Sequence[Sequence[int]], level: int, slot: int) -> bool:
    """Whether the rules allow taking the block at ``(level, slot)``.

    Parameters
    ----------
    occupancy : sequence of sequences of int
        ``occupancy[level][slot]``, level 0 on the table.
    level, slot : int
        The block.
    """
    rows = _rows(occupancy)
    if not (0 <= slot < SLOTS):
        raise JengaError(f"slot must be 0, 1 or 2, got {slot!r}")
    if not (0 <= level < len(rows)) or not rows[level][slot]:
        return False
    top = top_level(rows)
    if level >= top:
        return False
    if level == top - 1 and not all(rows[top]):
        return False
    after = list(rows[level])
    after[slot] = 0
    return level_pattern_is_stable(after)


def legal_moves(occupancy: Sequence[Sequence[int]]) -> list[str]:
    """Names of the blocks the rules allow taking, from the bottom up."""
    rows = _rows(occupancy)
    return [
        block_name(lv, s)
        for lv in range(len(rows))
        for s in range(SLOTS)
        if move_is_legal(rows, lv, s)
    ]


def place_slot(occupancy: Sequence[Sequence[int]]) -> tuple[int, int]:
    """Where the next block goes on top: a new level's centre first, then slot 0, then slot 2."""
    rows = _rows(occupancy)
    top = top_level(rows)
    if top < 0:
        return 0, 1
    row = rows[top]
    if all(row):
        return top + 1, 1
    if not row[1]:
        return top, 1
    return top, 0 if not row[0] else 2
