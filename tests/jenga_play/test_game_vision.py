"""A short real game with perception in the loop: cameras, pipeline, arm, judge, report."""

import json

from jenga_play import cli
from jenga_play.game import _majority
from jenga_play.report import read_attempts


def test_memory_and_two_looks_vote_cell_by_cell():
    look1 = [[1, 1, 1], [1, 0, 1], [0, 1, 0]]
    look2 = [[1, 1, 1], [1, 0, 1], [1, 1, 0]]
    memory = [[1, 1, 1], [1, 1, 1], [1, 1, 0]]
    # L1S1 was taken by someone else (both looks agree); L2S0 was misread once.
    assert _majority(look1, look2, memory) == [[1, 1, 1], [1, 0, 1], [1, 1, 0]]
    assert _majority([[1, 1, 1]], [[1, 1, 1], [0, 1, 0]], [[1, 1, 1]]) == [[1, 1, 1]]


def test_the_demo_plays_with_its_eyes_and_writes_report_figures_and_recording(tmp_path, capsys):
    out = tmp_path / "demo"
    status = cli.main(["demo", "--out", str(out), "--levels", "6", "--moves", "1", "--quiet"])
    assert status == 0
    line = capsys.readouterr().out
    assert "demo: 1 block(s) out and 1 placed on top" in line, line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol"] == "demo" and summary["perception"] == "vision"
    trial = summary["trials"][0]
    assert trial["extracted"] == 1 and trial["placed"] == 1 and not trial["collapsed"]
    assert trial["final_levels"] == 7
    assert trial["perception_looks"] >= 1
    assert trial["perception_cell_errors"] == 0  # every cell of every look that was used
    attempts = read_attempts(out)
    assert attempts[-1]["outcome"] == "extracted" and attempts[-1]["placed"]
    assert attempts[-1]["movement_mm"] is not None  # the overhead motion monitor watched
    assert attempts[-1]["movement_mm"] < 1.0
    # The side camera watched the levels beside the block (combined's drag limit).
    assert attempts[-1]["drag_threshold_mm"] == 1.0
    assert attempts[-1]["drag_mm"] is not None and attempts[-1]["drag_mm"] < 1.0
    report = (out / "report.md").read_text()
    assert "### Attempts" in report and attempts[-1]["block"] in report
    for name in ("fig5_trials.png", "force_profiles.png"):
        assert (out / name).stat().st_size > 10_000
    assert (out / "demo.rrd").stat().st_size > 100_000


def test_demo_refuses_bad_input(tmp_path, capsys):
    bad = tmp_path / "file"
    bad.write_text("x")
    assert cli.main(["demo", "--out", str(bad), "--quiet"]) == 2
    assert "is a file" in capsys.readouterr().err
    assert cli.main(["demo", "--levels", "40", "--out", str(tmp_path / "d"), "--quiet"]) == 2
    assert cli.main(["trials", "--protocol", "kimura2010", "--strategy", "x", "--out", "o"]) == 2
    err = capsys.readouterr().err
    assert "invalid choice" in err and err.count("\n") == 2
