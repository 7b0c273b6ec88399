"""The block pipeline against ground truth: committed samples and small freshly rendered sets."""

from pathlib import Path

import pytest

from jenga_vision.runner import run_imageset
from render.appearance import AppearanceConfig
from render.dataset import DatasetConfig, write_dataset

DATASETS = Path(__file__).resolve().parents[2] / "datasets"


@pytest.fixture(scope="module")
def sample_front():
    return run_imageset(DATASETS / "sample-front")


@pytest.fixture(scope="module")
def unseen_look(tmp_path_factory):
    """Three frames in a look the pipeline was not tuned on: pale, shadowless, dim, noisy."""
    look = AppearanceConfig(
        wood_value=(180.0, 240.0),
        wood_saturation=(30.0, 80.0),
        shadows=False,
        ambient=(0.35, 0.55),
        diffuse=(0.4, 0.7),
        noise_sd=(2.0, 5.0),
        blur_probability=0.0,
    )
    out = tmp_path_factory.mktemp("unseen") / "set"
    write_dataset(out, DatasetConfig(frames=3, seed=77, removed=18, aux=False, appearance=look))
    return run_imageset(out)


@pytest.fixture(scope="module")
def occlusion_sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("occ") / "seq"
    write_dataset(out, DatasetConfig(frames=7, seed=5, removed=12, aux=False, occluder=True))
    return run_imageset(out)


def _check_accuracy(report, *, recall, precision, occupancy, median_mm, p95_mm):
    m = report.document["metrics"]
    assert report.failed == 0
    assert m["block_recall"] >= recall, m
    assert m["block_precision"] >= precision, m
    assert m["occupancy_accuracy"] >= occupancy, m
    assert m["center_error_mm_median"] <= median_mm, m
    assert m["center_error_mm_p95"] <= p95_mm, m


def test_sample_set_blocks_holes_and_poses(sample_front):
    _check_accuracy(
        sample_front, recall=0.98, precision=0.98, occupancy=0.98, median_mm=0.8, p95_mm=2.0
    )


def test_unseen_look(unseen_look):
    _check_accuracy(
        unseen_look, recall=0.97, precision=0.97, occupancy=0.97, median_mm=0.8, p95_mm=2.0
    )


def test_output_follows_the_contract_and_the_rules(sample_front):
    doc = sample_front.document
    assert doc["format"] == "jenga-detections/1"
    for frame in doc["frames"]:
        occ = frame["occupancy"]
        assert len(occ) == 18 and all(len(row) == 3 for row in occ)
        names = {b["name"]: b for b in frame["blocks"]}
        for level, row in enumerate(occ):
            if level % 2 == 0:
                assert None not in row  # every slot of an even level shows
                assert row in ([1, 1, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1], [0, 1, 0])
            elif row[0] == 0:
                # An odd level without its front block keeps its centre, seen recessed.
                assert row[1] == 1 and names[f"L{level}S1"]["state"] == "inferred"
            else:
                assert row[1] is None and row[2] is None  # hidden behind the front block
        for b in frame["blocks"]:
            assert b["state"] in ("detected", "inferred")
            assert len(b["corners_px"]) == 4 and len(b["center_face_mm"]) == 2
            assert 0.0 <= b["score"] <= 1.0
        assert frame["timing_ms"]["total"] > 0


def test_sequence_tracks_and_flags_the_occluded(occlusion_sequence):
    m = occlusion_sequence.document["metrics"]
    states = occlusion_sequence.states
    assert states.get("tracked", 0) > 0 and states.get("occluded", 0) > 0
    assert m["occluded_blocks"] > 0
    assert m["occlusion_flag_rate"] >= 0.95, m
    assert m["occluded_reported_as_hole"] == 0
    assert m["occluded_reported_as_detection"] == 0
    # Blocks the gripper covers less than a tenth of, or only shades, are still tracked
    # (before the shade-blind change test and the slow reference: 4 such, recall 0.977).
    assert m["visible_reported_occluded"] == 0
    assert m["block_recall"] >= 0.995
    assert m["block_recall"] >= 0.97 and m["block_precision"] >= 0.97, m
    assert m["occupancy_accuracy"] >= 0.97, m
