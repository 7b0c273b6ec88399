"""Throughput of Kimura et al.'s force model: rank every candidate of an 18-level tower.

Issue 5 asks for <= 5 ms single-threaded. Each round builds a fresh ``TowerState`` (outside
the timing), so nothing cached on a state carries over between rounds; the timing covers the
contact geometry, the tower's forces, the re-solve after each of the 54 (or fewer) removals,
both margins, the integrated margin and the ranked list.

Run with ``pytest tests/bench -m bench -n 0``.
"""

from __future__ import annotations

import numpy as np
import pytest

from jenga_play.margins import rank_candidates
from jenga_play.tower_state import TowerState
from jenga_vision.tower import DispersionConfig, TowerSpec, draw_block_dims, full_occupancy

pytestmark = pytest.mark.bench

SPEC = TowerSpec(levels=18)
LIMIT_S = 5e-3


def _nominal() -> TowerState:
    return TowerState.full(18)


def _game_like() -> TowerState:
    # A mid-game tower with block dispersion: a dozen legal removals spread over the levels.
    occ = full_occupancy(18)
    for lv, s in [
        (1, 0),
        (2, 1),
        (3, 2),
        (4, 0),
        (4, 2),
        (6, 1),
        (7, 0),
        (9, 2),
        (10, 1),
        (11, 0),
        (12, 2),
        (13, 1),
    ]:
        occ[lv][s] = 0
    dims = draw_block_dims(SPEC, seed=7, dispersion=DispersionConfig())
    return TowerState.from_block_dims(dims, occ, spec=SPEC, mu=0.213)


@pytest.mark.parametrize("make", [_nominal, _game_like], ids=["full-nominal", "game-dispersed"])
def test_rank_all_candidates_of_an_18_level_tower(benchmark, make):
    report = benchmark.pedantic(
        rank_candidates, setup=lambda: ((make(),), {}), rounds=300, warmup_rounds=5
    )
    assert len(report.blocks) == int(make().present.sum())
    assert report.candidates()
    median = benchmark.stats.stats.median
    assert median <= LIMIT_S, f"median {median * 1e3:.2f} ms > {LIMIT_S * 1e3:.0f} ms"
    assert np.isfinite(report.candidates()[0].margin_N)
