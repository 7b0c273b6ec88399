"""``jenga-vision run`` and ``bench``: output, summary, bad input, exit codes."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from jenga_vision.cli import main

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample-front"


@pytest.fixture
def sample_copy(tmp_path):
    dst = tmp_path / "set"
    dst.mkdir()
    manifest = json.loads((SAMPLE / "manifest.json").read_text())
    for f in manifest["frames"]:
        shutil.copy(SAMPLE / f["image"], dst / f["image"])
    return dst, manifest


def _write(folder, manifest):
    (folder / "manifest.json").write_text(json.dumps(manifest))


def test_run_writes_detections_and_prints_summary_and_metrics(tmp_path, capsys):
    out = tmp_path / "det.json"
    rrd = tmp_path / "run.rrd"
    rc = main(["run", str(SAMPLE), "--out", str(out), "--rrd", str(rrd), "--quiet"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("4 frames (4 processed, 0 failed)")
    assert any(line.startswith("block recall") for line in lines)
    assert any(line.startswith("occupancy") for line in lines)
    doc = json.loads(out.read_text())
    assert doc["format"] == "jenga-detections/1" and len(doc["frames"]) == 4
    assert {"block_recall", "block_precision", "center_error_mm_median"} <= set(doc["metrics"])
    block = doc["frames"][0]["blocks"][0]
    assert set(block) == {"name", "center_face_mm", "corners_px", "state", "score"}
    assert rrd.exists() and rrd.stat().st_size > 10_000


def test_run_json_summary(capsys):
    assert main(["run", str(SAMPLE), "--json", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["processed"] == 4 and summary["metrics"]["occupancy_accuracy"] > 0.9


def test_register_reads_faces_whose_corners_are_5_mm_off(sample_copy, capsys):
    folder, manifest = sample_copy
    from jenga_vision.homography import face_frame_for
    from jenga_vision.registration import shift_face_corners

    for f in manifest["frames"]:
        moved = shift_face_corners(np.array(f["face_corners_px"]), face_frame_for(f), 5.0)
        f["face_corners_px"] = moved.tolist()
        # Centres are reported in the face of the corners given: the blocks stand 5 mm left.
        for b in f["truth"]["blocks"]:
            b["center_face_mm"][0] -= 5.0
    _write(folder, manifest)
    assert main(["run", str(folder), "--json", "--quiet", "--register-mm", "0"]) == 0
    off = json.loads(capsys.readouterr().out)["metrics"]
    assert main(["run", str(folder), "--json", "--quiet"]) == 0  # registers by default
    registered = json.loads(capsys.readouterr().out)["metrics"]
    # Measured: recall 0.77 and occupancy 0.78 as given, 1.0 and 1.0 registered.
    assert off["occupancy_accuracy"] < 0.9 and off["block_recall"] < 0.9
    assert registered["occupancy_accuracy"] == 1.0 and registered["block_recall"] == 1.0
    assert registered["center_error_mm_median"] < 0.5
    assert main(["run", str(folder), "--register-mm", "30"]) == 2
    assert "search_mm must be in [0, 20]" in capsys.readouterr().err


def test_bad_frames_get_errors_and_the_rest_is_processed(sample_copy, capsys, tmp_path):
    folder, manifest = sample_copy
    frames = manifest["frames"]
    good = frames[3]
    (folder / frames[0]["image"]).unlink()  # missing
    data = (folder / frames[1]["image"]).read_bytes()
    (folder / frames[1]["image"]).write_bytes(data[: len(data) // 3])  # truncated
    img = cv2.imread(str(folder / frames[2]["image"]))
    cv2.imwrite(str(folder / frames[2]["image"]), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    extra = []
    cv2.imwrite(str(folder / "deep.png"), (img.astype(np.uint16) * 256))  # 16-bit colour
    extra.append({**good, "image": "deep.png"})
    (folder / "empty.png").write_bytes(b"")
    extra.append({**good, "image": "empty.png"})
    (folder / "text.png").write_text("not an image")
    extra.append({**good, "image": "text.png"})
    line = [[100.0, 400.0], [150.0, 400.0], [200.0, 400.0], [250.0, 400.0]]
    extra.append({**good, "face_corners_px": line})  # degenerate corners
    off = [[600.0, 400.0], [900.0, 400.0], [900.0, 40.0], [600.0, 40.0]]
    extra.append({**good, "face_corners_px": off})  # off the image
    extra.append({k: v for k, v in good.items() if k != "face_levels"})  # malformed entry
    manifest["frames"] = frames + extra
    _write(folder, manifest)
    out = tmp_path / "det.json"
    rc = main(["run", str(folder), "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert rc == 0
    assert "Traceback" not in captured.err
    doc = json.loads(out.read_text())
    errors = {i: f.get("error") for i, f in enumerate(doc["frames"])}
    expect = {
        0: "not found",
        1: "not a readable image",
        2: "grayscale",
        4: "8-bit",
        5: "empty",
        6: "not a readable image",
        7: "collinear",
        8: "outside",
        9: "face_levels",
    }
    for i, text in expect.items():
        assert errors[i] and text in errors[i], (i, errors[i])
        assert f"frame {i} " in captured.err
    assert errors[3] is None and doc["frames"][3]["blocks"]
    assert captured.out.startswith("10 frames (1 processed, 9 failed)")


def test_no_processable_frame_exits_non_zero(sample_copy, capsys):
    folder, manifest = sample_copy
    for f in manifest["frames"]:
        (folder / f["image"]).unlink()
    _write(folder, manifest)
    assert main(["run", str(folder), "--quiet"]) == 1
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize(
    "text",
    ["{not json", json.dumps({"format": "other"}), json.dumps({"format": "jenga-imageset/1"})],
)
def test_a_broken_manifest_is_one_line_and_status_2(tmp_path, capsys, text):
    (tmp_path / "manifest.json").write_text(text)
    assert main(["run", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jenga-vision: error: ")
    assert main(["run", str(tmp_path / "absent")]) == 2


def test_bench_prints_frames_per_second(capsys):
    assert main(["bench", "--frames", "1", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    assert "640x480" in out and "1280x720" in out
    assert out.count("pipeline") >= 2 and "frames/s" in out
    assert "pipeline / (primitives + snakes)" in out
