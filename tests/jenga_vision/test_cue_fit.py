"""The logistic hole model's fit: it recovers known weights and reads the sample set."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from jenga_vision.assignment import CUES, AssignmentConfig
from jenga_vision.cue_fit import CueTable, cue_table, fit_cue_curves, log_odds_of, main
from jenga_vision.errors import JengaError

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample-front"
OCCLUSION = Path(__file__).resolve().parents[2] / "datasets" / "sample-occlusion"
SLOPES = np.array([4.0, -3.0, 2.0, 0.0, -1.5, 1.0, -2.5])


def synthetic(n: int, seed: int) -> tuple[CueTable, np.ndarray]:
    """Cues uniform on [0, 1], 30 % missing; true log-odds linear in each cue."""
    rng = np.random.default_rng(seed)
    values = rng.random((n, len(CUES)))
    values[rng.random(values.shape) < 0.3] = np.nan
    has = rng.random(n) < 0.6
    t = -0.5 + np.nansum(values * SLOPES, axis=1) - 2.0 * has
    hole = rng.random(n) < 1 / (1 + np.exp(-t))
    return CueTable(values, has, hole, np.zeros(n, dtype=np.int64)), t


def test_the_fit_recovers_known_curves():
    table, t = synthetic(40000, 0)
    cfg = replace(AssignmentConfig(), **fit_cue_curves(table, l2=0.0))
    assert cfg.candidate_weight == pytest.approx(2.0, abs=0.15)
    for slope, (knots, log_odds) in zip(SLOPES, cfg.curves, strict=True):
        kn, lo = np.asarray(knots), np.asarray(log_odds)
        assert kn[0] == pytest.approx(0.02, abs=0.01) and kn[-1] == pytest.approx(0.98, abs=0.01)
        fitted = np.polyfit(kn, lo, 1)[0]  # each curve is the line it was made from
        assert fitted == pytest.approx(slope, abs=0.35)
    odds = log_odds_of(table, cfg)
    inside = np.all(np.isnan(table.values) | ((table.values > 0.02) & (table.values < 0.98)), 1)
    assert np.corrcoef(odds[inside], t[inside])[0, 1] > 0.995


def test_one_class_only_or_a_silent_cue_is_a_clear_error():
    table, _ = synthetic(100, 1)
    only = CueTable(table.values, table.has_candidate, np.ones(100, bool), table.group)
    with pytest.raises(JengaError, match="only holes or only blocks"):
        fit_cue_curves(only)
    silent = table.values.copy()
    silent[:, 2] = np.nan
    with pytest.raises(JengaError, match="wall_error applies to too few"):
        fit_cue_curves(CueTable(silent, table.has_candidate, table.hole, table.group))


def test_a_malformed_curve_is_a_clear_error():
    with pytest.raises(JengaError, match="one \\(knots, log_odds\\) pair per cue"):
        AssignmentConfig(curves=AssignmentConfig().curves[:3])
    bad = list(AssignmentConfig().curves)
    bad[1] = ((0.3, 0.1, 0.5), (1.0, 0.0, -1.0))
    with pytest.raises(JengaError, match="knots of background_step's curve must increase"):
        AssignmentConfig(curves=tuple(bad))
    bad[1] = ((0.1, 0.2), (1.0, 0.0), (3.0,))
    with pytest.raises(JengaError, match="background_step must be a \\(knots, log_odds\\) pair"):
        AssignmentConfig(curves=tuple(bad))
    bad[1] = (("a", "b"), (1.0, 0.0))
    with pytest.raises(JengaError, match="background_step must hold numbers"):
        AssignmentConfig(curves=tuple(bad))
    with pytest.raises(JengaError, match="sequence of"):
        AssignmentConfig(curves=3)
    with pytest.raises(JengaError, match="r2_min_minor must be finite"):
        AssignmentConfig(r2_min_minor=float("nan"))


def test_the_cli_fits_one_set_without_a_held_out_error(capsys):
    assert main([str(SAMPLE)]) == 0
    out = capsys.readouterr().out
    assert "curves: tuple = " in out and "left out of the fit" not in out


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
