"""The accuracy bars of issue 3 on freshly rendered sets (slow: pytest -m slow).

Sets are rendered here, with seeds no tuning saw, in the default look and in one the pipeline
was never tuned on, 20-40 % of the blocks removed. The bars: recall and precision >= 99.5 %
over blocks with visible fraction >= 0.9, centre error median <= 0.5 mm and p95 <= 1.5 mm,
occupancy >= 99.5 % of decidable slots, >= 99 % of occluded blocks flagged and none called a
hole.
"""

import pytest

from jenga_vision.runner import run_imageset
from render.appearance import AppearanceConfig
from render.dataset import DatasetConfig, write_dataset

# The accuracy bars of issue 3, met on all five sets with the face registered (its lean found)
# and the side_step cue; they guard it under `pytest -m slow` (before both, default-r21 and
# default-r16-1280 missed precision, 98.9 and 98.8 %, and occupancy, 99.4 and 99.2 %).
pytestmark = pytest.mark.slow

UNSEEN = AppearanceConfig(
    wood_hue=(6.0, 28.0),
    wood_saturation=(25.0, 150.0),
    wood_value=(110.0, 245.0),
    grain_contrast=(0.05, 0.2),
    ambient=(0.35, 0.85),
    diffuse=(0.15, 0.65),
    noise_sd=(1.5, 6.0),
    blur_probability=0.5,
)

CASES = {
    "default-r11": DatasetConfig(frames=20, seed=901, removed=11, aux=False),
    "default-r21": DatasetConfig(frames=20, seed=902, removed=21, aux=False),
    "unseen-r16": DatasetConfig(frames=20, seed=903, removed=16, aux=False, appearance=UNSEEN),
    "default-r16-1280": DatasetConfig(
        frames=10, seed=904, removed=16, aux=False, width_px=1280, height_px=720
    ),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def report(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param) / "set"
    write_dataset(out, CASES[request.param])
    return request.param, run_imageset(out)


def test_detection_and_occupancy_bars(report):
    name, r = report
    m = r.document["metrics"]
    assert m["block_recall"] >= 0.995, (name, m)
    assert m["block_precision"] >= 0.995, (name, m)
    assert m["occupancy_accuracy"] >= 0.995, (name, m)


def test_centre_error_bars(report):
    name, r = report
    m = r.document["metrics"]
    assert m["center_error_mm_median"] <= 0.5, (name, m)
    assert m["center_error_mm_p95"] <= 1.5, (name, m)


@pytest.fixture(scope="module")
def occlusion_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("occ") / "seq"
    write_dataset(out, DatasetConfig(frames=30, seed=905, removed=16, aux=False, occluder=True))
    return run_imageset(out)


def test_occlusion_bars(occlusion_report):
    m = occlusion_report.document["metrics"]
    assert m["occlusion_flag_rate"] >= 0.99, m
    assert m["occluded_reported_as_hole"] == 0, m
    assert m["occluded_reported_as_detection"] == 0, m
