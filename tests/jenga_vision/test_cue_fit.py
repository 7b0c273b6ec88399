"""The logistic hole model's fit: it recovers known weights and reads the sample set."""

from pathlib import Path

import numpy as np
import pytest

from jenga_vision.assignment import AssignmentConfig
from jenga_vision.cue_fit import CueTable, cue_table, fit_cue_weights, log_odds_of, main
from jenga_vision.errors import JengaError

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample-front"
OCCLUSION = Path(__file__).resolve().parents[2] / "datasets" / "sample-occlusion"


def synthetic(n: int, seed: int) -> tuple[CueTable, np.ndarray]:
    rng = np.random.default_rng(seed)
    scores = np.clip(rng.normal(0, 2.5, (n, 4)), -4, 4)
    scores[rng.random((n, 4)) < 0.3] = 0.0  # cues that do not apply
    has = rng.random(n) < 0.6
    w = np.array([1.2, 0.8, 1.5, 0.4, -2.0, 0.5])
    t = np.column_stack([scores, has, np.ones(n)]) @ w
    hole = rng.random(n) < 1 / (1 + np.exp(-t))
    return CueTable(scores, has, hole, np.zeros(n, dtype=np.int64)), w


def test_the_fit_recovers_known_weights():
    table, w = synthetic(20000, 0)
    got = fit_cue_weights(table, l2=0.0)
    fitted = [
        got["r2_weight"],
        got["background_weight"],
        got["wall_weight"],
        got["interior_weight"],
        -got["candidate_weight"],
        got["hole_bias"],
    ]
    np.testing.assert_allclose(fitted, w, atol=0.12)
    cfg = AssignmentConfig(**got)
    odds = log_odds_of(table, cfg)
    t = np.column_stack([table.design(), np.ones(len(odds))]) @ w
    assert np.corrcoef(odds, t)[0, 1] > 0.999


def test_one_class_only_is_a_clear_error():
    table, _ = synthetic(100, 1)
    only = CueTable(table.scores, table.has_candidate, np.ones(100, bool), table.group)
    with pytest.raises(JengaError, match="only holes or only blocks"):
        fit_cue_weights(only)


def test_the_sample_set_reads_with_the_default_weights():
    table = cue_table([SAMPLE])
    assert len(table.hole) > 100 and 0.15 < table.hole.mean() < 0.5
    wrong = (log_odds_of(table, AssignmentConfig()) > 0) != table.hole
    assert wrong.mean() < 0.02, wrong.sum()


def test_occluder_sets_are_skipped_and_the_cli_says_so(capsys):
    with pytest.raises(JengaError, match="no frame with truth"):
        cue_table([OCCLUSION])
    assert main([str(OCCLUSION)]) == 2
    assert "occluder sets are skipped" in capsys.readouterr().err
