"""Reports of results folders: statistics, the papers' tables, plots, attempts logs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import pytest

from jenga_play import report
from jenga_vision.errors import JengaError


def _trial(seed, attempts, extracted, *, motion=0, force=0, collapsed=False, levels=9, **kw):
    t = {
        "seed": seed,
        "attempts": attempts,
        "extracted": extracted,
        "aborts": motion + force,
        "aborts_motion": motion,
        "aborts_force": force,
        "collapsed": collapsed,
        "final_levels": levels,
    }
    t.update(kw)
    return t


def _wang(strategy="table"):
    return {
        "protocol": "wang2009",
        "strategy": strategy,
        "opponent": None,
        "perception": "vision",
        "trials": [
            _trial(0, 10, 7, motion=2, force=1, wall_s=100.0, end_reason="all tried"),
            _trial(1, 8, 8, wall_s=60.0, placed=8),
            _trial(2, 12, 6, motion=3, force=1, collapsed=True, levels=8, wall_s=80.0),
        ],
        "config": {"possible_extractions": 8},
    }


def _kimura(strategy="margin", extracted=(14, 12, 20)):
    return {
        "protocol": "kimura2010",
        "strategy": strategy,
        "perception": "truth",
        "trials": [
            _trial(s, n + 2, n, force=2, collapsed=True, levels=18 + n // 3, placed=n)
            for s, n in enumerate(extracted)
        ],
    }


def _versus():
    return {
        "protocol": "versus",
        "strategy": "margin",
        "opponent": "random",
        "trials": [
            _trial(0, 10, 9, collapsed=True, levels=21, loser="opponent"),
            _trial(1, 6, 5, collapsed=True, levels=19),  # loser from the attempts log
            _trial(2, 4, 4, collapsed=True, levels=19, loser="robot"),
            _trial(3, 30, 30, collapsed=False, levels=28),
        ],
    }


def _attempts(n=6, trial=0):
    out = []
    outcomes = ["extracted", "aborted_motion", "aborted_force", "failed", "rejected_feasibility"]
    for i in range(n):
        t = [0.1 * k for k in range(20)]
        out.append(
            {
                "trial": trial,
                "attempt": i + 1,
                "mover": "robot" if i % 2 == 0 else "opponent",
                "block": f"L{i + 1}S0",
                "outcome": outcomes[i % len(outcomes)],
                "peak_force_N": 0.1 * (i + 1),
                "threshold_N": 0.5 if i % 2 else None,
                "model_force_N": 0.3,
                "movement_mm": None,
                "collapsed": False,
                "wall_s": 2.0,
                "profile": {
                    "t_s": [5.0 + x for x in t],
                    "force_N": [0.02 * k * (i + 1) / 3 for k in range(20)],
                    "model_force_N": [0.3] * 20,
                },
            }
        )
    return out


def _write_run(d: Path, summary, attempts=None) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary.json").write_text(json.dumps(summary))
    if attempts is not None:
        (d / "attempts.jsonl").write_text("".join(json.dumps(a) + "\n" for a in attempts))
    return d


def _assert_png(path: Path):
    assert path.is_file() and path.stat().st_size > 1000
    img = cv2.imread(str(path))
    assert img is not None and img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100


# --------------------------------------------------------------------------- stats


def test_trial_stats_hand_computed():
    s = report.trial_stats(_wang())
    assert s["n_trials"] == 3
    e = s["extracted"]
    assert e["mean"] == pytest.approx(7.0)
    assert e["median"] == 7
    assert (e["min"], e["max"]) == (6, 8)
    assert e["std"] == pytest.approx(1.0)  # sample sd of 6, 7, 8
    assert s["attempts"]["mean"] == pytest.approx(10.0)
    # success: 70 %, 100 %, 50 %
    assert s["success_pct"]["mean"] == pytest.approx(220 / 3)
    assert s["success_pct"]["median"] == pytest.approx(70.0)
    assert s["success_pct_pooled"] == pytest.approx(100 * 21 / 30)
    assert s["collapsed"] == 1
    assert s["collapse_rate"] == pytest.approx(1 / 3)
    assert s["wall_s"]["sum"] == pytest.approx(240.0)
    assert s["wall_s_per_attempt"] == pytest.approx(8.0)
    assert s["aborts_motion"]["sum"] == 5
    assert s["placed"]["n"] == 1  # only one trial reports it
    assert s["losers"] == {"robot": 0, "opponent": 0, "none": 2, "unknown": 1}


def test_trial_stats_single_and_empty():
    one = _wang()
    one["trials"] = one["trials"][:1]
    s = report.trial_stats(one)
    assert s["extracted"]["std"] is None and s["extracted"]["mean"] == 7.0
    none = _wang()
    none["trials"] = []
    s = report.trial_stats(none)
    assert s["n_trials"] == 0 and s["extracted"]["mean"] is None and s["collapse_rate"] is None
    assert "Per trial" in report.paper_table(none)


def test_zero_attempt_trial_has_no_success():
    summ = _wang()
    summ["trials"].append(_trial(3, 0, 0))
    s = report.trial_stats(summ)
    assert s["success_pct"]["n"] == 3


def test_attempt_stats():
    a = report.attempt_stats(_attempts(5))
    assert a["n_attempts"] == 5
    assert a["by_outcome"]["extracted"] == 1
    assert a["by_mover"] == {"robot": 3, "opponent": 2}
    assert a["peak_force_N"]["max"] == pytest.approx(0.5)
    assert a["movement_mm"]["n"] == 0
    assert a["with_profile"] == 5


# --------------------------------------------------------------------------- tables


def test_wang_table_has_paper_and_ours():
    md = report.paper_table(_wang())
    assert "| Paper |" in md and "Ours (table)" in md
    assert "| Blocks extracted per trial, max | 5 | 8 |" in md
    assert "| Blocks extracted per trial, mean ± sd | 2.7 | 7.00 ± 1.00 (median 7.00) |" in md
    assert "| Possible extractions per trial | 8 | 8 |" in md
    assert "1/3 (33 %)" in md
    # per-trial table
    assert "### Per trial" in md
    assert "| 0 | 10 | 7 | 3 (2/1) | 70.0 |" in md
    assert "all tried" in md


def test_kimura_table_with_baseline():
    base = _kimura("random", extracted=(3, 5, 2))
    md = report.paper_table(_kimura(), baseline_summary=base)
    assert "more than 12 (bar: 13)" in md
    assert "29" in md and "40 2/3" in md and "68" in md
    assert "Ours (margin)" in md and "Baseline (random)" in md
    assert "| Trials removing at least 13 blocks | — | 2/3 (67 %) | 0/3 (0 %) |" in md
    assert "| Blocks removed per trial, max | more than 12 (bar: 13) | 20 | 5 |" in md
    assert "Baseline (random) extracted" in md  # per seed in the per-trial table


def test_baseline_other_protocol_or_seeds():
    with pytest.raises(JengaError, match="protocol"):
        report.paper_table(_kimura(), baseline_summary=_wang())
    base = _kimura("random")
    base["trials"][0]["seed"] = 99
    md = report.paper_table(_kimura(), baseline_summary=base)
    assert "other seeds" in md and "2 in common" in md


def test_versus_table_uses_attempts_for_loser():
    attempts = [
        {"trial": 1, "attempt": 1, "mover": "robot", "outcome": "extracted"},
        {"trial": 1, "attempt": 2, "mover": "opponent", "outcome": "failed", "collapsed": True},
    ]
    md = report.paper_table(_versus(), attempts)
    assert "Fig. 18" in md
    # robot made it fall once (seed 2), opponent twice (seed 0, seed 1 from the log), one stood
    assert "| Ours (margin) | random | 4 | 1/4 (25 %) | 2/4 (50 %) | 1/4 (25 %) | 0 | 67 % |" in md
    md_no_log = report.paper_table(_versus())
    assert "| 1/4 (25 %) | 1/4 (25 %) | 1/4 (25 %) | 1 |" in md_no_log


def test_markdown_escapes_pipes():
    summ = _wang()
    summ["trials"][0]["end_reason"] = "a|b\nc"
    md = report.paper_table(summ)
    assert "a\\|b c" in md


def test_stats_markdown():
    md = report.stats_markdown(report.trial_stats(_wang()), title="x")
    assert md.startswith("### x")
    assert "| extracted | 3 | 7.00 | 7.00 | 6 | 8 | 1.00 |" in md
    assert "collapse rate: 0.333" in md
    assert "losers" not in md  # a versus figure only
    assert "losers: robot: 1, opponent: 1, none: 1, unknown: 1" in report.stats_markdown(
        report.trial_stats(_versus())
    )


# --------------------------------------------------------------------------- plots


def test_every_plot_writes_a_png(tmp_path):
    _assert_png(report.plot_wang_trials(_wang(), tmp_path / "a.png"))
    _assert_png(report.plot_success(_wang(), tmp_path / "b.png"))
    _assert_png(
        report.plot_blocks_histogram(
            _kimura(), tmp_path / "c.png", baseline_summary=_kimura("random", (3, 40, 1))
        )
    )
    _assert_png(report.plot_versus(_versus(), tmp_path / "d.png"))
    other = _versus()
    other["opponent"] = "greedy"
    _assert_png(report.plot_versus([_versus(), other], tmp_path / "e.png"))
    _assert_png(report.plot_force_profiles(_attempts(60), tmp_path / "sub" / "f.png"))
    _assert_png(report.plot_force_profiles([], tmp_path / "g.png"))


def test_plots_survive_empty_and_sparse_summaries(tmp_path):
    empty = _wang()
    empty["trials"] = []
    _assert_png(report.plot_wang_trials(empty, tmp_path / "a.png"))
    _assert_png(report.plot_success(empty, tmp_path / "b.png"))
    _assert_png(report.plot_blocks_histogram(empty, tmp_path / "c.png"))
    sparse = {
        "protocol": "demo",
        "trials": [
            {k: v for k, v in _trial(0, 0, 0).items() if k not in ("aborts_motion", "aborts_force")}
        ],
    }
    _assert_png(report.plot_wang_trials(sparse, tmp_path / "d.png"))
    _assert_png(report.plot_success(sparse, tmp_path / "e.png"))
    bad = _attempts(2)
    bad[0]["profile"] = {"t_s": [0, 1], "force_N": [0.1]}  # mismatched: skipped
    bad[1]["profile"]["force_N"][3] = None  # a gap
    _assert_png(report.plot_force_profiles(bad, tmp_path / "f.png"))


# --------------------------------------------------------------------------- attempts log


def test_read_attempts_tolerates_truncated_last_line(tmp_path):
    p = tmp_path / "attempts.jsonl"
    lines = [json.dumps(a) for a in _attempts(3)]
    p.write_text("\n".join(lines) + "\n\n" + lines[0][:25])
    with pytest.warns(UserWarning, match="truncated"):
        got = report.read_attempts(p)
    assert [a["attempt"] for a in got] == [1, 2, 3]
    with pytest.warns(UserWarning, match=r"attempts\.jsonl:5"):
        assert report.read_attempts(tmp_path) == got  # a folder works too


def test_read_attempts_complete_last_line_without_newline(tmp_path):
    p = tmp_path / "attempts.jsonl"
    p.write_text(json.dumps({"trial": 0, "attempt": 1, "peak_force_N": float("nan")}))
    got = report.read_attempts(p)
    assert len(got) == 1 and math.isnan(got[0]["peak_force_N"])


def test_read_attempts_rejects_malformed_middle_line(tmp_path):
    p = tmp_path / "attempts.jsonl"
    lines = [json.dumps(a) for a in _attempts(3)]
    lines[1] = lines[1][:-5]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(JengaError, match=r"attempts\.jsonl:2: malformed") as err:
        report.read_attempts(p)
    assert "\n" not in str(err.value)
    p.write_text("[1, 2]\n" + lines[0] + "\n")
    with pytest.raises(JengaError, match=r":1: .*JSON object"):
        report.read_attempts(p)
    with pytest.raises(JengaError, match="cannot read"):
        report.read_attempts(tmp_path / "missing.jsonl")


# --------------------------------------------------------------------------- write_report


@pytest.mark.parametrize(
    ("summary", "figures"),
    [
        (_wang(), ["fig5_trials.png", "fig6_success.png"]),
        (_kimura(), ["fig17_blocks_removed.png", "fig5_trials.png"]),
        (_versus(), ["fig18_versus.png", "fig17_blocks_removed.png"]),
        ({**_wang(), "protocol": "demo"}, ["fig5_trials.png", "fig6_success.png"]),
    ],
)
def test_write_report_each_protocol(tmp_path, summary, figures):
    run = _write_run(tmp_path / "run", summary, _attempts(4))
    out = report.write_report(run)
    assert out == run / "report.md"
    md = out.read_text()
    assert md.startswith(f"# Report: {summary['protocol']}")
    assert "## Statistics" in md and "### Per trial" in md and "Per attempt" in md
    for name in [*figures, "force_profiles.png"]:
        assert f"]({name})" in md
        _assert_png(run / name)


def test_write_report_with_baseline_and_without_attempts(tmp_path):
    run = _write_run(tmp_path / "run", _kimura())
    base = _write_run(tmp_path / "base", _kimura("random", (1, 2, 3)))
    md = report.write_report(run, baseline_dir=base).read_text()
    assert "Baseline (random)" in md and "Per attempt" not in md
    assert "force_profiles.png" not in md and not (run / "force_profiles.png").exists()
    assert "| Blocks removed per trial, max | more than 12 (bar: 13) | 20 | 3 |" in md


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", "not valid JSON"),
        ("[]", "JSON object"),
        (json.dumps({"protocol": "chess", "trials": []}), "unknown protocol 'chess'"),
        (json.dumps({"protocol": "wang2009"}), "'trials' must be a list"),
        (json.dumps({"protocol": "wang2009", "trials": [{"seed": 0}]}), r"trials\[0\] lacks"),
        (
            json.dumps({"protocol": "wang2009", "trials": [{**_trial(0, 1, 1), "collapsed": 1}]}),
            "collapsed must be true or false",
        ),
        (
            json.dumps({"protocol": "wang2009", "trials": [_trial(0, "3", 1)]}),
            "attempts must be an integer",
        ),
    ],
)
def test_write_report_bad_summary(tmp_path, text, match):
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(text)
    with pytest.raises(JengaError, match=match) as err:
        report.write_report(run)
    assert "summary.json" in str(err.value) and "\n" not in str(err.value)


def test_write_report_missing(tmp_path):
    with pytest.raises(JengaError, match="not a results folder"):
        report.write_report(tmp_path / "nope")
    with pytest.raises(JengaError, match="cannot read the summary"):
        report.write_report(tmp_path)
