"""Issue 7's acceptance bars: the papers' experiments, 20 seeded trials with perception.

Marked ``long`` (the Wang protocol takes about a minute a trial on one core, 12 minutes for
the 20 with two workers; a Kimura trial up to fifteen), and ``bar`` where the bar is not met
yet (see the closing note). Run with ``pytest -m long tests/jenga_play/test_experiment_bars.py``;
each writes its run folder under pytest's tmp_path, with the report.
"""

import statistics

import pytest

from jenga_play.report import write_report
from jenga_play.trials import run_trials


@pytest.mark.bar
@pytest.mark.long
@pytest.mark.timeout(6 * 3600)
def test_wang_protocol_with_wang_strategy_extracts_seven_of_eight_on_average(tmp_path):
    # Measured: mean 6.70 on c5bf657 (7.45 on 8406fd7, before the game's 100 solver iterations).
    summary = run_trials("wang2009", "wang2009", trials=20, out=tmp_path / "w", workers=2)
    write_report(tmp_path / "w")
    extracted = [t["extracted"] for t in summary["trials"]]
    assert statistics.mean(extracted) >= 7


def _kimura(tmp_path, strategy: str) -> list[dict]:
    # Each trial within 15 minutes: the game starts no turn it has not the time left for.
    summary = run_trials(
        "kimura2010",
        strategy,
        trials=20,
        out=tmp_path / strategy,
        workers=2,
        overrides={"max_wall_s": 15 * 60},
    )
    write_report(tmp_path / strategy)
    assert max(t["wall_s"] for t in summary["trials"]) <= 15 * 60
    return summary["trials"]


@pytest.mark.long
@pytest.mark.timeout(6 * 3600)
def test_kimura_protocol_with_kimura_strategy_has_a_median_of_13(tmp_path):
    # Measured: median 16.5 over seeds 0-19 (see the README).
    assert statistics.median(t["extracted"] for t in _kimura(tmp_path, "kimura2010")) >= 13


@pytest.mark.long
@pytest.mark.timeout(6 * 3600)
def test_kimura_protocol_with_combined_strategy_has_a_median_of_30(tmp_path):
    # Measured: median 30.0 over seeds 0-19, at the bar with no margin; under the 15-minute
    # cap a count moves with the machine's load (see the README).
    assert statistics.median(t["extracted"] for t in _kimura(tmp_path, "combined")) >= 30
